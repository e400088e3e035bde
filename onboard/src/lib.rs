pub mod config;
pub mod safety;
pub mod shell;
pub mod vehicle_state;
