//! `cairn-sim`: software-in-the-loop flight controllers that speak MAVLink 2 like PX4 and
//! ArduPilot Copter, for flying CAIRN swarm missions without hardware (issue 3).
//!
//! # Layout (sans-IO cores, thin shells; DESIGN.md principle 1)
//! - [`vehicle`]: point-mass hexacopter (limits, wind + seeded gusts, battery Wh model with
//!   voltage curve, GPS noise/dropout). Time is an input.
//! - [`autopilot`]: [`Autopilot`] emulates PX4 or ArduPilot: modes, failsafes, commands and
//!   ACKs, mission and parameter protocols, telemetry streams.
//!   `handle(header, msg, now)`, `tick(now)`, `poll_transmit()`.
//! - [`params`], [`mission`]: parameter table per flavour; mission items and upload protocol.
//! - [`codec`]: never-panicking frame decoder with counters; MAVLink 2 encoder.
//! - [`swarm`]: [`Swarm`], lockstep stepping of all vehicles on a virtual clock.
//! - [`runner`]: real sockets (PX4 UDP, ArduPilot TCP) and a real-time × speed-up clock on
//!   its own thread; [`runner::spawn`] returns a [`SimHandle`].
//! - [`config`]: [`SimConfig`] (TOML, every field defaulted and validated).
//! - [`bench`]: lockstep throughput and real-time telemetry-rate checks.
//! - [`world`]: terrain, lost person, clues and camera model (separate work item).
//! - [`camera_feed`]: the camera model's detections as UDP datagrams to each vehicle's agent.
//! - `camera_frames` (feature `frames`, on by default): the rendered camera view of each
//!   vehicle published into its agent's iceoryx2 frame service, for the real detector; opt-in
//!   per run.
//!
//! # Stable API for harnesses and other crates
//! Over real sockets (the onboard agent's SITL tests):
//! ```no_run
//! use cairn_sim::{SimConfig, runner};
//! let mut cfg = SimConfig::default();
//! cfg.vehicles = 3;
//! cfg.ports.port_offset = 1000; // keep parallel tests apart
//! let sim = runner::spawn(cfg).expect("sim starts");
//! for ep in sim.endpoints() {
//!     println!("sysid {} -> {}", ep.system_id, ep.client_url);
//! }
//! let truth = sim.truth(0).expect("vehicle 0");
//! println!("{:?} armed={} mode={}", truth.position, truth.armed, truth.mode_name);
//! sim.shutdown();
//! ```
//! In process, lockstep, no sockets (benchmarks, randomized missions):
//! ```
//! use cairn_sim::{SimConfig, Swarm};
//! use std::time::Duration;
//! let mut swarm = Swarm::new(SimConfig::default()).unwrap();
//! swarm.step(Duration::from_secs(1));
//! let v = swarm.vehicle_mut(0).unwrap();
//! // v.handle_mavlink(header, &msg, now); then:
//! let sent: Vec<_> = v.drain_outgoing().collect();
//! assert!(!sent.is_empty()); // heartbeats and telemetry
//! ```
//!
//! # Endpoints (defaults; all shifted by `ports.port_offset`)
//! - PX4 vehicle `i` (system id `i+1`): binds UDP `14580+i` and sends to `127.0.0.1:14540+i`,
//!   exactly like PX4 SITL's `mavlink start -u 14580+i -o 14540+i`; MAVSDK connects with
//!   `udpin://0.0.0.0:14540+i`. Once a client sends from elsewhere, replies go to the last
//!   sender (PX4 does the same). A GCS link binds `18570+i` and sends to `14550`.
//! - ArduPilot vehicle `i`: TCP server on `5760+10*i` (SITL's `--instance i`), any number of
//!   clients.

pub mod autopilot;
pub mod bench;
pub mod camera_feed;
#[cfg(feature = "frames")]
pub mod camera_frames;
pub mod codec;
pub mod config;
pub mod mission;
pub mod params;
pub mod runner;
pub mod signing;
mod sim_thread;
pub mod swarm;
pub mod vehicle;
pub mod world;

pub use autopilot::{Autopilot, Failsafe, FlightMode, VehicleTruth};
pub use config::{Flavour, SimConfig};
pub use runner::{SimHandle, VehicleEndpoint};
pub use swarm::{SimVehicle, Swarm};

/// Errors of the simulator library.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// Invalid configuration; the message names the field.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// A socket could not be opened.
    #[error("cannot open {what} on {addr}: {source}")]
    Bind {
        what: &'static str,
        addr: std::net::SocketAddr,
        source: std::io::Error,
    },
    #[error("io error: {0}")]
    Io(#[from] std::io::Error),
    /// The simulation thread panicked or is gone.
    #[error("simulation thread failed: {0}")]
    Thread(String),
}
