//! `cairn-onboard`: the agent that runs on each drone's companion computer.
//!
//! Sans-IO cores (DESIGN.md principle 1), each a state machine that takes inputs and the
//! mission time and returns outputs:
//! - [`safety`]: the hard [`safety::SafetyEnvelope`], the only maker of
//!   [`safety::ApprovedCommand`].
//! - [`vehicle_state`]: typed state from telemetry, with staleness.
//! - [`mission`]: the [`mission::MissionState`] machine and the task executors.
//! - [`autopilot`]: the MAVLink protocol (PX4 / ArduPilot modes, commands, mission upload,
//!   link loss).
//! - [`gcs_link`]: store-and-forward outbox, de-duplication and GCS-link-loss policy.
//! - [`planner`]: the [`planner::LocalPlanner`] (paper stage 1 and the onboard cost-benefit
//!   guardrail): ignore, report, inspect, ask the swarm, or defer to the human.
//! - [`agent`]: wires the cores together.
//! - [`fc_clock`]: the mission clock, following the flight controller's clock (SYSTEM_TIME).
//! - [`detections`]: simulated detections over UDP (the SITL camera shortcut), validated.
//! - [`perception`]: camera frames → detector → geolocated, merged clue reports (stage 1).
//! - [`signing`]: MAVLink 2 signing of the flight-controller link (signer with the
//!   persisted timestamp, verifier with the replay rule; key and timestamp files).
//! - [`field_error`]: [`field_error::FieldError`], the field and reason a core's config
//!   validator returns (a leaf: imports nothing from the crate).
//!
//! Thin shells: [`shell`] (tokio: MAVLink over UDP/TCP/serial, MQTT via rumqttc, the journal
//! file and the flight log), [`flight_log`] (MCAP), [`config`] (TOML).

pub mod agent;
pub mod autopilot;
pub mod config;
pub mod detections;
pub mod fc_clock;
pub mod field_error;
pub mod flight_log;
pub mod gcs_link;
pub mod mission;
pub mod perception;
pub mod planner;
pub mod safety;
pub mod shell;
pub mod signing;
pub mod vehicle_state;
