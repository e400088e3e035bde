pub mod autopilot;
pub mod config;
pub mod mission;
pub mod safety;
pub mod shell;
pub mod vehicle_state;
