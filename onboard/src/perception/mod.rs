//! Onboard perception (paper stage 1, issue 7): camera frames → YOLO detector → geolocated,
//! calibrated, de-duplicated [`cairn_proto::ClueReport`]s for the Local Planner.
//!
//! ```text
//! FrameSource ──(iceoryx2 shared memory, or in process)──► Detector (ONNX Runtime)
//!   camera / video / folder / simulator                   letterbox → infer → decode + NMS
//!                                                          │ RawDetection (class, score, box)
//!                                                          ▼
//!                               Perception core: class map → C_cv, Geolocator → ground point
//!                               + error radius, thumbnail → ClueTracker → one ClueReport/object
//! ```
//!
//! Always built (pure Rust): [`image`], [`letterbox`] (with a Rust resize fallback),
//! [`decode`], [`classmap`], [`geoloc`], [`track`], [`pipeline`], [`config`], [`source`]
//! (image folders of PNGs), [`pose`] (telemetry pose history). Behind features: [`detector`] (`detector`: `ort`, load-dynamic),
//! OpenCV camera/video sources, `imgproc` letterbox and `imgcodecs` decoding (`opencv`), and
//! [`transport`] (`iceoryx2`), and the agent's detector thread [`worker`] (`detector`).

pub mod classmap;
pub mod config;
#[cfg(feature = "opencv")]
pub mod cv;
pub mod decode;
#[cfg(feature = "detector")]
pub mod detector;
pub mod geoloc;
pub mod image;
pub mod letterbox;
pub mod pipeline;
pub mod pose;
pub mod source;
pub mod track;
#[cfg(feature = "iceoryx2")]
pub mod transport;
#[cfg(feature = "detector")]
pub mod worker;

pub use classmap::{Calibration, ClassMap};
pub use config::{PerceptionConfig, PoseSource, Provider, SourceConfig, SourceKind};
pub use decode::{DecodeParams, RawDetection, Rect};
pub use geoloc::{
    Attitude, CameraIntrinsics, CameraState, FlatGround, Geolocator, Gimbal, GimbalMount,
    GroundFix, Terrain, TerrainGrid, Uncertainty,
};
pub use image::Image;
pub use letterbox::Letterbox;
pub use pipeline::{Perception, PerceptionStats, ThumbnailConfig};
pub use pose::{PoseHistory, PoseSample};
pub use source::{Frame, FrameSource, ImageFolderSource};
pub use track::{ClueTracker, Observation, TrackerConfig};

use std::path::PathBuf;

/// Errors of the perception stack.
#[derive(Debug, thiserror::Error)]
pub enum PerceptionError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("image: {0}")]
    Image(String),
    /// The model does not fit: wrong input or output shape, class count, names.
    #[error("model: {0}")]
    Model(String),
    #[error("class map: {0}")]
    ClassMap(String),
    /// ONNX Runtime failed (loading the library, building the session, running).
    #[error("ONNX Runtime: {0}")]
    Runtime(String),
    #[error(
        "no ONNX Runtime library: set ORT_DYLIB_PATH or perception.ort_dylib_path (see .ci/setup.d/perception.sh)"
    )]
    NoRuntime,
    #[error("frame source: {0}")]
    Source(String),
    #[error("frame transport: {0}")]
    Transport(String),
}

/// A bad `[perception]` value, naming the field (e.g. `perception.tracker.min_frames`).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct PerceptionConfigError {
    pub field: String,
    pub reason: String,
}

fn bad(field: impl Into<String>, reason: impl Into<String>) -> PerceptionConfigError {
    PerceptionConfigError {
        field: field.into(),
        reason: reason.into(),
    }
}

/// Counters of the detector thread, in the agent's status.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct WorkerStats {
    /// The execution provider that runs (`CPU`, `CUDA`, `TensorRT`).
    pub provider: String,
    /// Where frames come from (service name, folder, ...).
    pub source: String,
    pub frames_received: u64,
    /// Frames never processed: sequence gaps at the subscriber (overwritten in its queue or
    /// dropped at the camera) plus queued frames skipped for a newer one.
    pub frames_dropped: u64,
    pub frames_processed: u64,
    /// Frames with no pose within `max_pose_age_s` (not located).
    pub frames_without_pose: u64,
    /// Boxes above the class map's threshold.
    pub detections: u64,
    /// Merged clue reports handed to the agent loop.
    pub reports: u64,
    /// Reports dropped because the agent's queue was full.
    pub reports_dropped: u64,
    /// Frame source or inference errors (logged; the thread keeps going).
    pub errors: u64,
    /// Last and mean wall time of detect (preprocess + inference + postprocess), ms.
    pub last_detect_ms: f64,
    pub mean_detect_ms: f64,
    /// The source ended (a finite folder or video).
    pub source_ended: bool,
}
