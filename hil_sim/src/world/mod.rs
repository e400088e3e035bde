//! The simulated world (issue 6): maps, scenarios with hidden ground truth, spatial queries,
//! the camera model and the seeded scenario generator. Sans-IO except the two file loaders
//! ([`MapData::load`], [`ScenarioFile::load`]), which only read text and hand it to the parsers.
//!
//! - [`map`]: the map format, `cairn_kb::map` (maps are knowledge-base data; the GCS planner
//!   reads the same [`MapData`]).
//! - [`scenario`]: a scenario TOML = map reference + briefing + hidden truth ([`ScenarioFile`]),
//!   `cairn_kb::scenario_file` (the GCS reads the same file's briefing).
//! - [`model`]: [`World`], the map indexed for fast queries (elevation, canopy, water, nearest
//!   trail) plus the objects placed in it.
//! - [`camera`]: [`CameraModel`], which objects a drone's camera sees and with what confidence.
//! - [`render`]: [`Renderer`], the simulated camera image at a drone's pose (for the real detector).
//! - [`generator`]: [`generator::generate`], seeded random missions after the paper's method.

pub mod camera;
pub mod generator;
/// The map format lives in the knowledge base (maps are KB data); re-exported here.
pub use cairn_kb::map;
pub mod model;
pub mod procedural;
pub mod render;
/// The scenario format lives in the knowledge base too; re-exported here.
pub use cairn_kb::scenario_file as scenario;

pub use camera::{
    CameraConfigError, CameraModel, CameraPose, CameraSpec, Detection, DetectionSource, InView,
};
pub use generator::{GeneratedMission, GeneratorConfig, MissionGenerator};
pub use map::{Cover, ElevationGrid, MapData, MapError, MapFeature, StructureCategory};
pub use model::{World, WorldError, WorldObject, WorldObjectKind};
pub use procedural::{MapKind, MapStats};
pub use render::{Renderer, Sprite};
pub use scenario::{ClueTruth, GroundTruth, ScenarioError, ScenarioFile, TrajectoryPoint};
