//! Frame sources behind one trait: image folders (replaying stills), and with the `opencv`
//! feature a live camera or video through `VideoCapture` (V4L2 device, file, or a GStreamer
//! pipeline such as the Jetson CSI camera's `nvarguscamerasrc ! ... ! appsink`). The
//! simulator's camera implements the same trait in the SITL tests (`cairn-sim` renders it;
//! onboard does not depend on the simulator).

use std::path::{Path, PathBuf};

use cairn_proto::MissionTime;

use super::PerceptionError;
use super::image::Image;

/// One camera frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Counts up from 0 per source; gaps mean dropped frames.
    pub seq: u64,
    /// When the frame was captured (the shell's mission clock).
    pub captured_at: MissionTime,
    pub image: Image,
}

/// Anything that yields frames.
pub trait FrameSource {
    /// The next frame, `Ok(None)` at the end of a finite source. `now` stamps the frame.
    fn next_frame(&mut self, now: MissionTime) -> Result<Option<Frame>, PerceptionError>;
}

/// The image files of a folder in name order (PNG always; JPEG and others with `opencv`).
#[derive(Debug, Clone)]
pub struct ImageFolderSource {
    files: Vec<PathBuf>,
    next: usize,
    looping: bool,
    seq: u64,
}

impl ImageFolderSource {
    /// Lists `dir`'s `.png`, `.jpg`, `.jpeg` and `.bmp` files; `looping` restarts at the end.
    pub fn open(dir: &Path, looping: bool) -> Result<ImageFolderSource, PerceptionError> {
        let rd = std::fs::read_dir(dir).map_err(|e| PerceptionError::Io {
            path: dir.to_path_buf(),
            source: e,
        })?;
        let mut files: Vec<PathBuf> = rd
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.extension()
                    .and_then(|x| x.to_str())
                    .map(|x| {
                        matches!(
                            x.to_ascii_lowercase().as_str(),
                            "png" | "jpg" | "jpeg" | "bmp"
                        )
                    })
                    .unwrap_or(false)
            })
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(PerceptionError::Source(format!(
                "{}: no image files",
                dir.display()
            )));
        }
        Ok(ImageFolderSource {
            files,
            next: 0,
            looping,
            seq: 0,
        })
    }

    pub fn len(&self) -> usize {
        self.files.len()
    }

    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }
}

impl FrameSource for ImageFolderSource {
    fn next_frame(&mut self, now: MissionTime) -> Result<Option<Frame>, PerceptionError> {
        if self.next >= self.files.len() {
            if !self.looping {
                return Ok(None);
            }
            self.next = 0;
        }
        let image = Image::load(&self.files[self.next])?;
        self.next += 1;
        let seq = self.seq;
        self.seq += 1;
        Ok(Some(Frame {
            seq,
            captured_at: now,
            image,
        }))
    }
}

/// A camera or video through OpenCV `VideoCapture`.
#[cfg(feature = "opencv")]
pub struct VideoSource {
    cap: opencv::videoio::VideoCapture,
    mat: opencv::core::Mat,
    seq: u64,
    name: String,
}

/// What to open.
#[cfg(feature = "opencv")]
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum VideoInput {
    /// `/dev/videoN` through V4L2.
    Device(i32),
    /// A video file.
    File(PathBuf),
    /// A GStreamer pipeline ending in `appsink`, e.g. for the Jetson CSI camera:
    /// `nvarguscamerasrc ! video/x-raw(memory:NVMM),width=1280,height=720 ! nvvidconv !
    /// video/x-raw,format=BGRx ! videoconvert ! video/x-raw,format=BGR ! appsink drop=true`.
    GStreamer(String),
}

#[cfg(feature = "opencv")]
impl VideoSource {
    pub fn open(input: &VideoInput) -> Result<VideoSource, PerceptionError> {
        use opencv::prelude::*;
        use opencv::videoio;
        let err = |e: opencv::Error| PerceptionError::Source(format!("{input:?}: {e}"));
        let (cap, name) = match input {
            VideoInput::Device(i) => (
                videoio::VideoCapture::new(*i, videoio::CAP_V4L2).map_err(err)?,
                format!("/dev/video{i}"),
            ),
            VideoInput::File(p) => (
                videoio::VideoCapture::from_file(p.as_os_str(), videoio::CAP_ANY).map_err(err)?,
                p.display().to_string(),
            ),
            VideoInput::GStreamer(s) => (
                videoio::VideoCapture::from_file(s, videoio::CAP_GSTREAMER).map_err(err)?,
                "gstreamer".to_owned(),
            ),
        };
        if !cap.is_opened().map_err(err)? {
            return Err(PerceptionError::Source(format!(
                "{name}: could not be opened"
            )));
        }
        Ok(VideoSource {
            cap,
            mat: opencv::core::Mat::default(),
            seq: 0,
            name,
        })
    }
}

#[cfg(feature = "opencv")]
impl FrameSource for VideoSource {
    fn next_frame(&mut self, now: MissionTime) -> Result<Option<Frame>, PerceptionError> {
        use opencv::prelude::*;
        let ok = self
            .cap
            .read(&mut self.mat)
            .map_err(|e| PerceptionError::Source(format!("{}: {e}", self.name)))?;
        if !ok || self.mat.empty() {
            return Ok(None);
        }
        let image = super::cv::mat_to_image(&self.mat)?;
        let seq = self.seq;
        self.seq += 1;
        Ok(Some(Frame {
            seq,
            captured_at: now,
            image,
        }))
    }
}

/// Opens a `[perception.source]` of kind folder, video, device or gstreamer (the camera
/// process's sources; `iceoryx2` is the detector's end, not a source to read).
pub fn open_configured(
    cfg: &super::config::SourceConfig,
) -> Result<Box<dyn FrameSource>, PerceptionError> {
    use super::config::SourceKind;
    let path = cfg.path.clone().unwrap_or_default();
    match cfg.kind {
        SourceKind::Iceoryx2 => Err(PerceptionError::Source(
            "kind `iceoryx2` is the detector's subscription, not a source to read".into(),
        )),
        SourceKind::Folder => Ok(Box::new(ImageFolderSource::open(
            Path::new(&path),
            cfg.looping,
        )?)),
        #[cfg(feature = "opencv")]
        kind => {
            let input = match kind {
                SourceKind::Video => VideoInput::File(path.clone().into()),
                SourceKind::Device => VideoInput::Device(path.trim().parse().map_err(|_| {
                    PerceptionError::Source(format!("device `{path}` is not a number"))
                })?),
                _ => VideoInput::GStreamer(path.clone()),
            };
            Ok(Box::new(VideoSource::open(&input)?))
        }
        #[cfg(not(feature = "opencv"))]
        kind => Err(PerceptionError::Source(format!(
            "kind {kind:?} needs the `opencv` feature"
        ))),
    }
}
