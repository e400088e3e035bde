//! Sans-IO autopilot emulation (PX4 or ArduPilot Copter) around a [`Multicopter`].
//!
//! quinn-proto style: feed frames with [`Autopilot::handle`] (alias
//! [`Autopilot::handle_mavlink`]), advance time with [`Autopilot::tick`], drain MAVLink
//! messages with [`Autopilot::poll_transmit`] / [`Autopilot::drain_outgoing`]. No sockets,
//! clocks or threads inside.
//!
//! Modes, failsafes and parameters follow the real firmwares' documented behaviour:
//! PX4 custom mode = `main << 16 | sub << 24`; ArduCopter mode numbers; battery, data-link,
//! geofence, offboard-loss and GPS-loss failsafes with the real parameter names.
//!
//! This file holds the type, its state, the outbox and the step loop ([`Autopilot::tick`]);
//! each child module below adds one job to it as another `impl Autopilot` block.

#![allow(deprecated)] // Several still-used MAVLink ids are marked superseded in the XML.

/// COMMAND_LONG / COMMAND_INT: arming and its pre-arm checks, every command and its ACK.
mod command;
/// GPS fix and estimator alignment (the position estimate arming and modes need).
mod estimator;
/// Failsafes: battery, GPS loss, GCS data link, PX4 offboard loss, geofence.
mod failsafe;
/// Inbound dispatch: [`Autopilot::handle`] routes each message; parameter protocol.
mod input;
/// Mission upload/download protocol and mission execution (items, DO_JUMP, holds).
mod mission;
/// Flight modes (numbers, switching, per-mode logic) and guidance of the airframe.
mod modes;
/// SET_POSITION_TARGET_* setpoints for PX4 OFFBOARD and ArduPilot GUIDED.
mod setpoints;
/// MAVLink 2 signing at the link edge (checks in [`crate::signing`]).
mod signing;
/// Telemetry streams, their rates (SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM), messages.
mod telemetry;
#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests;

pub use failsafe::Failsafe;
pub use modes::FlightMode;

use std::collections::VecDeque;

use cairn_proto::{Enu, EnuFrame, GeoPoint, MissionTime};
use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::*;
use serde::Serialize;

use crate::config::{Flavour, SimConfig};
use crate::mission::{MissionItem, Upload};
use crate::params::ParamStore;
use crate::signing::{SigningStats, VehicleSigning};
use crate::vehicle::{Battery, Gps, Multicopter, V3, Wind};
use mission::ItemState;
use modes::Maneuver;
use telemetry::Stream;

/// Component id of the autopilot (MAV_COMP_ID_AUTOPILOT1).
pub const AUTOPILOT_COMPONENT: u8 = 1;

/// Counters of what the core did with its input.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct AutopilotStats {
    /// Messages acted upon.
    pub handled: u64,
    /// Messages of a type this autopilot does not process (ignored, as real ones do).
    pub ignored: u64,
    /// Messages addressed to another system.
    pub not_for_us: u64,
    /// Messages sent.
    pub sent: u64,
    /// Arm commands refused (each answered with a COMMAND_ACK that is not ACCEPTED).
    pub arm_refused: u64,
    /// MAVLink 2 signing checks ([`Autopilot::handle_frame`]).
    pub signing: SigningStats,
}

/// Ground truth for tests and harnesses.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VehicleTruth {
    pub system_id: u8,
    pub flavour: Flavour,
    /// True position (not GPS-noisy).
    pub position: GeoPoint,
    /// Position in the vehicle's home ENU frame, m.
    pub enu: Enu,
    /// Ground velocity north, east, down, m/s.
    pub velocity_ned: [f64; 3],
    /// Heading, degrees from north.
    pub yaw_deg: f64,
    pub armed: bool,
    pub mode: FlightMode,
    pub mode_name: &'static str,
    pub landed: bool,
    pub battery_pct: f64,
    pub battery_voltage: f64,
    pub energy_used_wh: f64,
    pub gps_fix: bool,
    /// The estimator reports an absolute horizontal position (arming allowed).
    pub position_estimate: bool,
    pub mission_count: u16,
    pub mission_current: u16,
    /// The last mission item has been completed.
    pub mission_finished: bool,
    pub failsafe: Option<Failsafe>,
    pub home: GeoPoint,
    pub time: MissionTime,
}

/// An emulated flight controller: one vehicle, one system id.
#[derive(Debug, Clone)]
pub struct Autopilot {
    flavour: Flavour,
    sysid: u8,
    pub model: Multicopter,
    frame: EnuFrame,
    home: GeoPoint,
    pub params: ParamStore,
    armed: bool,
    mode: FlightMode,
    maneuver: Maneuver,
    cruise_override: Option<f64>,
    mission: Vec<MissionItem>,
    mission_current: u16,
    item_state: ItemState,
    /// Remaining DO_JUMP repeats per item (-1 = forever), reset when a mission is loaded.
    jumps_left: Vec<i32>,
    upload: Option<Upload>,
    outbox: VecDeque<MavMessage>,
    streams: Vec<Stream>,
    boot: MissionTime,
    now: MissionTime,
    /// Time of the last physics step.
    phys_t: MissionTime,
    step_ms: u64,
    unix_epoch_us: u64,
    gcs_last: Option<MissionTime>,
    gcs_lost: bool,
    setpoint_times: VecDeque<MissionTime>,
    last_setpoint: Option<MissionTime>,
    failsafe: Option<Failsafe>,
    bat_level: u8,
    apm_low_volt_since: Option<MissionTime>,
    fence_breached: bool,
    gps_lost_since: Option<MissionTime>,
    /// Since when the GPS has had a fix without a break (the estimator aligns from then).
    gps_fix_since: Option<MissionTime>,
    /// How long the estimator needs with a fix before it has a position.
    gps_align: std::time::Duration,
    /// When ArduPilot last reported the missing estimate as a PreArm failure.
    prearm_reported: Option<MissionTime>,
    landed_since: Option<MissionTime>,
    armed_idle_since: Option<MissionTime>,
    /// MAVLink 2 signing, when a key is set ([`Autopilot::set_signing_key`], SETUP_SIGNING).
    signing: Option<VehicleSigning>,
    pub stats: AutopilotStats,
}

impl Autopilot {
    /// Vehicle `index` of `cfg` (system id `index + 1`), booted at `now`.
    pub fn new(cfg: &SimConfig, index: usize, now: MissionTime) -> Self {
        let flavour = cfg.flavour_of(index);
        let sysid = u8::try_from(index + 1).unwrap_or(u8::MAX);
        let seed = cfg.seed.wrapping_add(index as u64);
        let home = cfg.home_of(index);
        let model = Multicopter::new(
            cfg.limits.clone(),
            Wind::new(&cfg.wind, seed),
            Battery::new(cfg.battery.clone()),
            Gps::new(cfg.gps.clone(), seed),
        );
        let mut ap = Self {
            flavour,
            sysid,
            model,
            frame: EnuFrame::new(home),
            home,
            params: ParamStore::new(flavour, sysid, &cfg.limits, &cfg.battery),
            armed: false,
            mode: match flavour {
                Flavour::Px4 => FlightMode::Hold,
                Flavour::ArduPilot => FlightMode::Manual,
            },
            maneuver: Maneuver::Ground,
            cruise_override: None,
            mission: Vec::new(),
            mission_current: 0,
            item_state: ItemState::Pending,
            jumps_left: Vec::new(),
            upload: None,
            outbox: VecDeque::new(),
            streams: Vec::new(),
            boot: now,
            now,
            phys_t: now,
            step_ms: cfg.physics_step_ms(),
            unix_epoch_us: 0,
            gcs_last: None,
            gcs_lost: false,
            setpoint_times: VecDeque::new(),
            last_setpoint: None,
            failsafe: None,
            bat_level: 0,
            apm_low_volt_since: None,
            fence_breached: false,
            gps_lost_since: None,
            gps_fix_since: None,
            gps_align: cairn_proto::time::secs(cfg.estimator.gps_align_s(flavour)),
            prearm_reported: None,
            landed_since: None,
            armed_idle_since: None,
            signing: None,
            stats: AutopilotStats::default(),
        };
        ap.set_rates(&cfg.telemetry);
        if ap.has_fix() {
            ap.gps_fix_since = Some(now);
        }
        if flavour == Flavour::ArduPilot {
            ap.mission_current = 1;
        }
        ap
    }

    /// Wall-clock epoch for SYSTEM_TIME (µs since 1970 at `boot`); 0 = unknown.
    pub fn set_unix_epoch_us(&mut self, us: u64) {
        self.unix_epoch_us = us;
    }

    pub fn system_id(&self) -> u8 {
        self.sysid
    }

    pub fn component_id(&self) -> u8 {
        AUTOPILOT_COMPONENT
    }

    pub fn flavour(&self) -> Flavour {
        self.flavour
    }

    pub fn mode(&self) -> FlightMode {
        self.mode
    }

    pub fn is_armed(&self) -> bool {
        self.armed
    }

    pub fn home(&self) -> GeoPoint {
        self.home
    }

    pub fn mission(&self) -> &[MissionItem] {
        &self.mission
    }

    /// Header for the next outgoing frame (the shell owns the sequence number).
    pub fn header(&self, sequence: u8) -> MavHeader {
        MavHeader {
            system_id: u32::from(self.sysid),
            component_id: AUTOPILOT_COMPONENT,
            sequence,
        }
    }

    /// Next message to send, if any.
    pub fn poll_transmit(&mut self) -> Option<MavMessage> {
        self.outbox.pop_front()
    }

    /// All pending outgoing messages.
    pub fn drain_outgoing(&mut self) -> std::collections::vec_deque::Drain<'_, MavMessage> {
        self.outbox.drain(..)
    }

    fn send(&mut self, m: MavMessage) {
        self.stats.sent += 1;
        self.outbox.push_back(m);
    }

    fn statustext(&mut self, severity: MavSeverity, text: &str) {
        tracing::debug!(sysid = self.sysid, "{text}");
        self.send(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: text.into(),
        }));
    }

    fn ack(&mut self, command: MavCmd, result: MavResult) {
        self.send(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command,
            result,
        }));
    }

    fn boot_ms(&self) -> u32 {
        self.now.since(self.boot).as_millis() as u32
    }

    fn t_s(&self) -> f64 {
        self.now.since(self.boot).as_secs_f64()
    }

    fn flying(&self) -> bool {
        !self.model.on_ground
    }

    fn pos(&self) -> V3 {
        self.model.pos
    }

    /// ENU position of a global point; `relative` altitudes are above home.
    fn to_local(&self, lat: f64, lon: f64, alt: f64, relative: bool) -> V3 {
        let rel = if relative {
            alt
        } else {
            alt - self.home.alt_amsl_m
        };
        let e = self
            .frame
            .to_enu(&GeoPoint::new(lat, lon, self.home.alt_amsl_m, 0.0));
        [e.e, e.n, rel]
    }

    /// WGS84 position of an ENU point, altitude above home = `u`.
    fn to_global(&self, p: V3) -> GeoPoint {
        let g = self.frame.to_geo(&Enu::new(p[0], p[1], 0.0));
        GeoPoint::new(g.lat, g.lon, self.home.alt_amsl_m + p[2], p[2])
    }

    /// Ground truth now.
    pub fn truth(&self) -> VehicleTruth {
        let p = self.pos();
        let v = self.model.vel;
        VehicleTruth {
            system_id: self.sysid,
            flavour: self.flavour,
            position: self.to_global(p),
            enu: Enu::new(p[0], p[1], p[2]),
            velocity_ned: [v[1], v[0], -v[2]],
            yaw_deg: self.model.yaw.to_degrees(),
            armed: self.armed,
            mode: self.mode,
            mode_name: self.mode.name(self.flavour),
            landed: self.model.on_ground,
            battery_pct: self.model.battery.remaining() * 100.0,
            battery_voltage: self.model.battery.voltage(),
            energy_used_wh: self.model.battery.used_wh,
            gps_fix: self.has_fix(),
            position_estimate: self.position_estimate(),
            mission_count: self.mission.len() as u16,
            mission_current: self.mission_current,
            mission_finished: self.item_state == ItemState::Finished && !self.mission.is_empty(),
            failsafe: self.failsafe,
            home: self.home,
            time: self.now,
        }
    }

    /// Advances to `now`: physics in fixed steps, autopilot logic, failsafes, telemetry.
    pub fn tick(&mut self, now: MissionTime) {
        // Physics runs on its own fixed grid (`phys_t`); `now` may run ahead of it between
        // steps (messages arrive at any time), but never skips a step.
        while self.phys_t.as_millis() + self.step_ms <= now.as_millis() {
            self.phys_t = MissionTime::from_millis(self.phys_t.as_millis() + self.step_ms);
            self.now = self.now.max(self.phys_t);
            self.step_once();
        }
        if now > self.now {
            // Sub-step remainder: no physics, but time-driven protocol work.
            self.now = now;
        }
        self.poll_upload();
    }

    fn step_once(&mut self) {
        let dt = self.step_ms as f64 / 1000.0;
        self.estimator();
        self.logic();
        let g = self.guidance();
        self.model.step(dt, &g);
        self.after_physics();
        self.telemetry();
        self.poll_upload();
    }
}
