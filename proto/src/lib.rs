//! `cairn-proto`: the shared vocabulary of CAIRN. No IO (except the opt-in `frames` transport).
//!
//! - [`ids`]: drone, mission, clue, task, approval and message identifiers.
//! - [`time`]: the mission clock.
//! - [`geometry`]: WGS84 positions, the local ENU frame, distance and bearing.
//! - [`strategy`]: the five search strategies and distributions over them.
//! - [`sweep`]: lawnmower and expanding-square tracks over an area (the one generator).
//! - [`messages`]: what drones and the GCS say to each other.
//! - [`envelope`]: the header every message travels in.
//! - [`codec`]: JSON encoding with size limits and typed errors.
//! - [`topics`]: the MQTT topic scheme.
//! - [`validate`]: range and consistency checks applied on decode.
//! - [`signing_key`]: the contents of a MAVLink 2 signing key file (32 bytes or 64 hex
//!   digits), for the agent and the simulator.
//! - [`window`]: the receiver's time window, refusing stale or replayed envelopes.
//! - [`frames`]: the camera frame header; with the `frames` feature the iceoryx2 shared-memory
//!   frame publisher and subscriber (the only IO here, opt-in).
//! - [`mqtt_tls`] (feature `mqtt-tls`): reads a node's mission certificates and builds the
//!   rustls client configuration for the broker (opt-in file IO).

pub mod codec;
pub mod envelope;
pub mod frames;
pub mod geometry;
pub mod ids;
pub mod messages;
#[cfg(feature = "mqtt-tls")]
pub mod mqtt_tls;
pub mod signing_key;
pub mod strategy;
pub mod sweep;
pub mod time;
pub mod topics;
pub mod validate;
pub mod window;

pub use codec::{DecodeError, MAX_MESSAGE_BYTES, decode, encode};
pub use envelope::{Envelope, SCHEMA_VERSION};
pub use geometry::{Enu, EnuFrame, GeoPoint, GeoPolygon, LatLon};
pub use ids::{ApprovalId, ClueId, DroneId, MessageId, MissionId, NodeId, TaskId};
pub use messages::*;
pub use strategy::{Level, Strategy, StrategyDistribution};
pub use time::{MissionClock, MissionTime};
pub use window::TimeWindow;
