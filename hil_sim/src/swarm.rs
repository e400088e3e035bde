//! Lockstep multi-vehicle simulation with a virtual clock: the in-process harness API.
//! Nothing here touches sockets or wall-clock time.

use std::time::Duration;

use cairn_proto::MissionTime;
use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::MavMessage;

use crate::SimError;
use crate::autopilot::{Autopilot, VehicleTruth};
use crate::config::SimConfig;

/// A simulated vehicle: autopilot emulation plus airframe. Exchange MAVLink with it via
/// [`Autopilot::handle_mavlink`] and [`Autopilot::drain_outgoing`].
pub type SimVehicle = Autopilot;

/// All vehicles on one virtual clock.
#[derive(Debug, Clone)]
pub struct Swarm {
    config: SimConfig,
    vehicles: Vec<Autopilot>,
    now: MissionTime,
}

impl Swarm {
    /// Validates `config` and boots its vehicles at time zero.
    pub fn new(config: SimConfig) -> Result<Self, SimError> {
        config.validate()?;
        let vehicles = (0..config.vehicles)
            .map(|i| Autopilot::new(&config, i, MissionTime::ZERO))
            .collect();
        Ok(Self {
            config,
            vehicles,
            now: MissionTime::ZERO,
        })
    }

    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    pub fn now(&self) -> MissionTime {
        self.now
    }

    pub fn len(&self) -> usize {
        self.vehicles.len()
    }

    pub fn is_empty(&self) -> bool {
        self.vehicles.is_empty()
    }

    pub fn vehicle(&self, i: usize) -> Option<&SimVehicle> {
        self.vehicles.get(i)
    }

    pub fn vehicle_mut(&mut self, i: usize) -> Option<&mut SimVehicle> {
        self.vehicles.get_mut(i)
    }

    pub fn vehicles(&self) -> &[SimVehicle] {
        &self.vehicles
    }

    pub fn vehicles_mut(&mut self) -> &mut [SimVehicle] {
        &mut self.vehicles
    }

    /// Index of the vehicle with MAVLink system id `sysid`.
    pub fn index_of_system(&self, sysid: u8) -> Option<usize> {
        self.vehicles.iter().position(|v| v.system_id() == sysid)
    }

    /// Advances the virtual clock by `dt` (physics in fixed steps of `physics_hz`).
    pub fn step(&mut self, dt: Duration) {
        let t = self.now + dt;
        self.advance_to(t);
    }

    /// Advances the virtual clock to `t` (no-op if `t` is not later).
    pub fn advance_to(&mut self, t: MissionTime) {
        if t <= self.now {
            return;
        }
        for v in &mut self.vehicles {
            v.tick(t);
        }
        self.now = t;
    }

    /// Delivers one message to vehicle `i` at the current virtual time.
    pub fn handle_mavlink(&mut self, i: usize, header: MavHeader, msg: &MavMessage) {
        let now = self.now;
        if let Some(v) = self.vehicles.get_mut(i) {
            v.handle_mavlink(header, msg, now);
        }
    }

    /// Ground truth of vehicle `i`.
    pub fn truth(&self, i: usize) -> Option<VehicleTruth> {
        self.vehicles.get(i).map(|v| v.truth())
    }

    pub fn truths(&self) -> Vec<VehicleTruth> {
        self.vehicles.iter().map(|v| v.truth()).collect()
    }
}
