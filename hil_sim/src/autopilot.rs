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

#![allow(deprecated)] // Several still-used MAVLink ids are marked superseded in the XML.

use std::collections::VecDeque;

use cairn_proto::{Enu, EnuFrame, GeoPoint, MissionTime};
use mavlink::dialects::ardupilotmega::*;
use mavlink::{MavHeader, Message};
use serde::Serialize;

use crate::codec::Frame;
use crate::config::{Flavour, SimConfig, TelemetryRates};
use crate::mission::{self, MissionItem, Upload, UploadStep};
use crate::params::ParamStore;
use crate::signing::{Refusal, SigningStats, VehicleSigning};
use crate::vehicle::{Battery, Gps, Guidance, Multicopter, V3, Wind, wrap_2pi};

/// Component id of the autopilot (MAV_COMP_ID_AUTOPILOT1).
pub const AUTOPILOT_COMPONENT: u8 = 1;
/// Magic `param2` of ARM_DISARM that bypasses checks.
const FORCE_MAGIC: f32 = 21196.0;

/// Flight modes common to both flavours; [`Autopilot::custom_mode`] maps them to numbers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum FlightMode {
    /// PX4 MANUAL / ArduPilot STABILIZE (without RC: holds position).
    Manual,
    /// PX4 ALTCTL / ArduPilot ALT_HOLD.
    AltHold,
    /// PX4 POSCTL / ArduPilot POSHOLD.
    Position,
    /// PX4 AUTO.LOITER ("Hold") / ArduPilot LOITER.
    Hold,
    /// PX4 AUTO.TAKEOFF.
    Takeoff,
    /// PX4 AUTO.MISSION / ArduPilot AUTO.
    Mission,
    /// PX4 AUTO.RTL / ArduPilot RTL.
    Rtl,
    /// PX4 AUTO.LAND / ArduPilot LAND.
    Land,
    /// PX4 OFFBOARD.
    Offboard,
    /// ArduPilot GUIDED.
    Guided,
    /// ArduPilot BRAKE.
    Brake,
}

impl FlightMode {
    /// The name the firmware's GCS would show.
    pub fn name(self, flavour: Flavour) -> &'static str {
        match (flavour, self) {
            (Flavour::Px4, FlightMode::Manual) => "MANUAL",
            (Flavour::Px4, FlightMode::AltHold) => "ALTCTL",
            (Flavour::Px4, FlightMode::Position) => "POSCTL",
            (Flavour::Px4, FlightMode::Hold)
            | (Flavour::Px4, FlightMode::Brake)
            | (Flavour::Px4, FlightMode::Guided) => "HOLD",
            (Flavour::Px4, FlightMode::Takeoff) => "TAKEOFF",
            (Flavour::Px4, FlightMode::Mission) => "MISSION",
            (Flavour::Px4, FlightMode::Rtl) => "RTL",
            (Flavour::Px4, FlightMode::Land) => "LAND",
            (Flavour::Px4, FlightMode::Offboard) => "OFFBOARD",
            (Flavour::ArduPilot, FlightMode::Manual) => "STABILIZE",
            (Flavour::ArduPilot, FlightMode::AltHold) => "ALT_HOLD",
            (Flavour::ArduPilot, FlightMode::Position) => "POSHOLD",
            (Flavour::ArduPilot, FlightMode::Hold) => "LOITER",
            (Flavour::ArduPilot, FlightMode::Mission) => "AUTO",
            (Flavour::ArduPilot, FlightMode::Rtl) => "RTL",
            (Flavour::ArduPilot, FlightMode::Land) => "LAND",
            (Flavour::ArduPilot, FlightMode::Brake) => "BRAKE",
            (Flavour::ArduPilot, FlightMode::Takeoff)
            | (Flavour::ArduPilot, FlightMode::Offboard)
            | (Flavour::ArduPilot, FlightMode::Guided) => "GUIDED",
        }
    }
}

/// PX4 main modes (px4_custom_mode.h).
mod px4 {
    pub const MAIN_MANUAL: u32 = 1;
    pub const MAIN_ALTCTL: u32 = 2;
    pub const MAIN_POSCTL: u32 = 3;
    pub const MAIN_AUTO: u32 = 4;
    pub const MAIN_OFFBOARD: u32 = 6;
    pub const MAIN_STABILIZED: u32 = 7;
    pub const SUB_TAKEOFF: u32 = 2;
    pub const SUB_LOITER: u32 = 3;
    pub const SUB_MISSION: u32 = 4;
    pub const SUB_RTL: u32 = 5;
    pub const SUB_LAND: u32 = 6;
}

/// Which failsafe is (or last was) active.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Failsafe {
    BatteryLow,
    BatteryCritical,
    BatteryEmergency,
    DataLinkLoss,
    Geofence,
    OffboardLoss,
    GpsLoss,
}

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

#[derive(Debug, Clone, Copy, PartialEq)]
enum RtlPhase {
    Climb,
    Return,
    Land,
}

/// What the vehicle is doing right now, from which guidance follows.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Maneuver {
    /// On the ground (motors idle when armed).
    Ground,
    Hold(V3),
    Goto {
        target: V3,
        speed: f64,
        yaw: Option<f64>,
    },
    /// Climb vertically to `target[2]` over `target[0..2]`.
    Takeoff(V3),
    Land([f64; 2]),
    Rtl(RtlPhase),
    Velocity {
        vel: V3,
        yaw_rate: f64,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum ItemState {
    /// Not started yet.
    Pending,
    /// Flying to/at the item; `hold_until` set once reached and holding.
    Active {
        reached: bool,
        hold_until: Option<MissionTime>,
    },
    Finished,
}

#[derive(Debug, Clone)]
struct Stream {
    id: u32,
    default_ms: u64,
    interval_ms: u64,
    next_due: u64,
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

fn px4_custom(main: u32, sub: u32) -> u32 {
    (main << 16) | (sub << 24)
}

fn finite_or(v: f32, d: f64) -> f64 {
    if v.is_finite() { f64::from(v) } else { d }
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

    fn set_rates(&mut self, r: &TelemetryRates) {
        let ms = |hz: f64| {
            if hz > 0.0 {
                (1000.0 / hz).round() as u64
            } else {
                0
            }
        };
        self.streams = [
            (0, r.heartbeat_hz),
            (1, r.sys_status_hz),
            (33, r.global_position_int_hz),
            (32, r.local_position_ned_hz),
            (30, r.attitude_hz),
            (24, r.gps_raw_int_hz),
            (147, r.battery_status_hz),
            (245, r.extended_sys_state_hz),
            (242, r.home_position_hz),
            (2, r.system_time_hz),
            (42, r.mission_current_hz),
            (74, r.vfr_hud_hz),
            (self.estimator_msg_id(), r.estimator_status_hz),
        ]
        .into_iter()
        .map(|(id, hz)| Stream {
            id,
            default_ms: ms(hz),
            interval_ms: ms(hz),
            next_due: self.now.as_millis(),
        })
        .collect();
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

    /// The crew swaps the battery of a vehicle on the ground, disarmed: full charge, and a
    /// battery failsafe is cleared (as a real autopilot's is by the new pack's voltage).
    /// Refused (false) while armed or in the air.
    pub fn swap_battery(&mut self) -> bool {
        if self.is_armed() || !self.truth().landed {
            return false;
        }
        self.model.battery.used_wh = 0.0;
        self.bat_level = 0;
        self.apm_low_volt_since = None;
        if matches!(
            self.failsafe,
            Some(Failsafe::BatteryLow | Failsafe::BatteryCritical | Failsafe::BatteryEmergency)
        ) {
            self.failsafe = None;
        }
        true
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

    /// Turns MAVLink 2 signing on with `key` (link id 0), or off with `None`: from then on
    /// frames are given to [`Self::handle_frame`] and sent with [`Self::encode`].
    pub fn set_signing_key(&mut self, key: Option<[u8; 32]>) {
        self.signing = key.map(|k| VehicleSigning::new(k, 0, 0));
    }

    /// Whether a signing key is set.
    pub fn signing(&self) -> bool {
        self.signing.is_some()
    }

    /// A frame from the link at signing time `now_ts` (10 µs units since 2015,
    /// [`crate::signing::timestamp_from_unix_us`]): with signing on, a frame that fails the
    /// checks of [`crate::signing`] is counted and dropped without an answer, as the
    /// firmwares do; the rest goes to [`Self::handle`]. Returns whether it was taken.
    pub fn handle_frame(&mut self, frame: &Frame, now: MissionTime, now_ts: u64) -> bool {
        if let Some(s) = self.signing.as_mut() {
            let st = &mut self.stats.signing;
            match s.check(frame, now_ts) {
                Ok(()) if frame.signature.is_some() => st.accepted += 1,
                Ok(()) => st.accepted_unsigned += 1,
                Err(r) => {
                    match r {
                        Refusal::Unsigned => st.refused_unsigned += 1,
                        Refusal::BadSignature => st.refused_bad_signature += 1,
                        Refusal::Replayed => st.refused_replayed += 1,
                    }
                    tracing::debug!(
                        sysid = self.sysid,
                        from = frame.header.system_id,
                        msg = frame.msg.message_name(),
                        refusal = ?r,
                        "MAVLink frame refused by signing"
                    );
                    return false;
                }
            }
        }
        self.handle(frame.header, &frame.msg, now);
        true
    }

    /// Appends `msg` to `out` as the next frame with sequence `seq`: signed at signing time
    /// `now_ts` when a key is set, else plain MAVLink 2.
    pub fn encode(&mut self, out: &mut Vec<u8>, seq: u8, msg: &MavMessage, now_ts: u64) {
        let h = self.header(seq);
        match self.signing.as_mut() {
            Some(s) => s.sign(out, h, msg, now_ts),
            None => {
                crate::codec::encode_v2(out, h, msg);
            }
        }
    }

    /// Same as [`Autopilot::handle`].
    pub fn handle_mavlink(&mut self, header: MavHeader, msg: &MavMessage, now: MissionTime) {
        self.handle(header, msg, now);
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

    fn has_fix(&self) -> bool {
        self.model.gps.has_fix(self.t_s())
    }

    /// Whether the estimator has an absolute horizontal position: a fix, held without a
    /// break for the alignment time.
    pub fn position_estimate(&self) -> bool {
        self.has_fix()
            && self
                .gps_fix_since
                .is_some_and(|t| self.now.since(t) >= self.gps_align)
    }

    /// EKF_STATUS_REPORT on ArduPilot, ESTIMATOR_STATUS on PX4.
    fn estimator_msg_id(&self) -> u32 {
        match self.flavour {
            Flavour::Px4 => 230,
            Flavour::ArduPilot => 193,
        }
    }

    /// Whether arming in `mode` needs a position estimate: PX4 outside its manual modes,
    /// ArduPilot in every GPS mode (its mandatory check, whatever ARMING_CHECK says).
    fn mode_needs_position(&self, mode: FlightMode) -> bool {
        match self.flavour {
            Flavour::Px4 => !matches!(mode, FlightMode::Manual | FlightMode::AltHold),
            Flavour::ArduPilot => !matches!(
                mode,
                FlightMode::Manual | FlightMode::AltHold | FlightMode::Land
            ),
        }
    }

    /// The estimator's status flags (EKF_STATUS_FLAGS and ESTIMATOR_STATUS_FLAGS share bits):
    /// aligned, a full solution; before, attitude, velocities and height only, in constant
    /// position mode (0xA7, what ArduPilot sends while it waits for GPS).
    fn estimator_flags(&self) -> u16 {
        if self.position_estimate() {
            0x33f
        } else {
            0xa7
        }
    }

    fn flying(&self) -> bool {
        !self.model.on_ground
    }

    fn pos(&self) -> V3 {
        self.model.pos
    }

    fn cruise(&self) -> f64 {
        let base = match self.flavour {
            Flavour::Px4 => self.params.get("MPC_XY_CRUISE"),
            Flavour::ArduPilot => self.params.get("WPNAV_SPEED") / 100.0,
        };
        self.cruise_override
            .unwrap_or(base)
            .clamp(0.5, self.model.limits.max_horizontal_mps)
    }

    fn up_speed(&self) -> f64 {
        match self.flavour {
            Flavour::Px4 => self.params.get("MPC_Z_VEL_MAX_UP"),
            Flavour::ArduPilot => self.params.get("WPNAV_SPEED_UP") / 100.0,
        }
    }

    fn takeoff_speed(&self) -> f64 {
        match self.flavour {
            Flavour::Px4 => self.params.get("MPC_TKO_SPEED"),
            Flavour::ArduPilot => self.params.get("WPNAV_SPEED_UP") / 100.0,
        }
    }

    fn down_speed(&self) -> f64 {
        match self.flavour {
            Flavour::Px4 => self.params.get("MPC_Z_VEL_MAX_DN"),
            Flavour::ArduPilot => self.params.get("WPNAV_SPEED_DN") / 100.0,
        }
    }

    /// Final-approach landing speed below 10 m (PX4 MPC_LAND_SPEED, ArduPilot LAND_SPEED).
    fn land_speed(&self) -> f64 {
        let low = match self.flavour {
            Flavour::Px4 => self.params.get("MPC_LAND_SPEED"),
            Flavour::ArduPilot => self.params.get("LAND_SPEED") / 100.0,
        };
        if self.pos()[2] > 10.0 {
            self.down_speed()
        } else {
            low.max(0.1)
        }
    }

    fn acceptance_radius(&self, item_radius: f32) -> f64 {
        if item_radius.is_finite() && item_radius > 0.0 {
            return f64::from(item_radius);
        }
        match self.flavour {
            Flavour::Px4 => self.params.get("NAV_ACC_RAD"),
            Flavour::ArduPilot => self.params.get("WPNAV_RADIUS") / 100.0,
        }
        .max(0.5)
    }

    fn rtl_alt(&self) -> f64 {
        match self.flavour {
            Flavour::Px4 => self.params.get("RTL_RETURN_ALT"),
            Flavour::ArduPilot => self.params.get("RTL_ALT") / 100.0,
        }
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

    // ---------------------------------------------------------------- modes

    /// The HEARTBEAT custom_mode for the current mode.
    pub fn custom_mode(&self) -> u32 {
        use px4::*;
        match self.flavour {
            Flavour::Px4 => match self.mode {
                FlightMode::Manual => px4_custom(MAIN_MANUAL, 0),
                FlightMode::AltHold => px4_custom(MAIN_ALTCTL, 0),
                FlightMode::Position => px4_custom(MAIN_POSCTL, 0),
                FlightMode::Hold | FlightMode::Brake | FlightMode::Guided => {
                    px4_custom(MAIN_AUTO, SUB_LOITER)
                }
                FlightMode::Takeoff => px4_custom(MAIN_AUTO, SUB_TAKEOFF),
                FlightMode::Mission => px4_custom(MAIN_AUTO, SUB_MISSION),
                FlightMode::Rtl => px4_custom(MAIN_AUTO, SUB_RTL),
                FlightMode::Land => px4_custom(MAIN_AUTO, SUB_LAND),
                FlightMode::Offboard => px4_custom(MAIN_OFFBOARD, 0),
            },
            Flavour::ArduPilot => match self.mode {
                FlightMode::Manual => 0,
                FlightMode::AltHold => 2,
                FlightMode::Mission => 3,
                FlightMode::Guided | FlightMode::Takeoff | FlightMode::Offboard => 4,
                FlightMode::Hold => 5,
                FlightMode::Rtl => 6,
                FlightMode::Land => 9,
                FlightMode::Position => 16,
                FlightMode::Brake => 17,
            },
        }
    }

    fn base_mode(&self) -> MavModeFlag {
        let mut f = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
        if self.armed {
            f |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        match self.mode {
            FlightMode::Manual | FlightMode::AltHold => {
                f |= MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            }
            FlightMode::Position => {
                f |= MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
                    | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED
            }
            _ => {
                f |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED
                    | MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED
            }
        }
        f
    }

    /// Mode requested by number (DO_SET_MODE / SET_MODE), per flavour.
    fn decode_mode(&self, custom_main: u32, custom_sub: u32) -> Option<FlightMode> {
        use px4::*;
        match self.flavour {
            Flavour::Px4 => match (custom_main, custom_sub) {
                (MAIN_MANUAL, _) | (MAIN_STABILIZED, _) => Some(FlightMode::Manual),
                (MAIN_ALTCTL, _) => Some(FlightMode::AltHold),
                (MAIN_POSCTL, _) => Some(FlightMode::Position),
                (MAIN_OFFBOARD, _) => Some(FlightMode::Offboard),
                (MAIN_AUTO, SUB_TAKEOFF) => Some(FlightMode::Takeoff),
                (MAIN_AUTO, SUB_LOITER) => Some(FlightMode::Hold),
                (MAIN_AUTO, SUB_MISSION) => Some(FlightMode::Mission),
                (MAIN_AUTO, SUB_RTL) => Some(FlightMode::Rtl),
                (MAIN_AUTO, SUB_LAND) => Some(FlightMode::Land),
                _ => None,
            },
            Flavour::ArduPilot => match custom_main {
                0 => Some(FlightMode::Manual),
                2 => Some(FlightMode::AltHold),
                3 => Some(FlightMode::Mission),
                4 => Some(FlightMode::Guided),
                5 => Some(FlightMode::Hold),
                6 => Some(FlightMode::Rtl),
                9 => Some(FlightMode::Land),
                16 => Some(FlightMode::Position),
                17 => Some(FlightMode::Brake),
                _ => None,
            },
        }
    }

    fn offboard_ready(&self) -> bool {
        // PX4 needs a setpoint stream above 2 Hz before it accepts OFFBOARD.
        let recent = self
            .setpoint_times
            .iter()
            .filter(|t| self.now.since(**t).as_millis() <= 1000)
            .count();
        let fresh = self
            .last_setpoint
            .is_some_and(|t| self.now.since(t).as_millis() <= 500);
        recent >= 2 && fresh
    }

    /// Switches mode; the error is the ACK result the firmware would give.
    pub fn set_mode(&mut self, mode: FlightMode) -> Result<(), MavResult> {
        let reject = match self.flavour {
            Flavour::Px4 => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
            Flavour::ArduPilot => MavResult::MAV_RESULT_FAILED,
        };
        let needs_position = !matches!(
            mode,
            FlightMode::Manual | FlightMode::AltHold | FlightMode::Land
        );
        if needs_position && !self.has_fix() {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Mode change denied: no position estimate",
            );
            return Err(reject);
        }
        match mode {
            FlightMode::Offboard if self.flavour == Flavour::Px4 && !self.offboard_ready() => {
                self.statustext(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Switching to Offboard is currently not available",
                );
                return Err(reject);
            }
            FlightMode::Mission if self.mission.is_empty() => {
                self.statustext(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Mission mode unavailable: no mission",
                );
                return Err(reject);
            }
            FlightMode::Takeoff | FlightMode::Offboard if self.flavour == Flavour::ArduPilot => {
                return Err(reject);
            }
            FlightMode::Guided | FlightMode::Brake if self.flavour == Flavour::Px4 => {
                return Err(reject);
            }
            _ => {}
        }
        self.enter_mode(mode);
        Ok(())
    }

    fn enter_mode(&mut self, mode: FlightMode) {
        let was = self.mode;
        self.mode = mode;
        let p = self.pos();
        self.maneuver = match mode {
            _ if !self.flying() && !matches!(mode, FlightMode::Takeoff) => Maneuver::Ground,
            FlightMode::Takeoff => {
                let alt = self.params.get("MIS_TAKEOFF_ALT").max(1.0);
                if self.flying() && p[2] >= alt {
                    Maneuver::Hold(p)
                } else {
                    Maneuver::Takeoff([p[0], p[1], alt])
                }
            }
            FlightMode::Land => Maneuver::Land([p[0], p[1]]),
            FlightMode::Rtl => Maneuver::Rtl(RtlPhase::Climb),
            FlightMode::Brake => Maneuver::Velocity {
                vel: [0.0; 3],
                yaw_rate: 0.0,
            },
            FlightMode::Offboard | FlightMode::Guided
                if matches!(
                    self.maneuver,
                    Maneuver::Goto { .. } | Maneuver::Velocity { .. }
                ) && was == mode =>
            {
                self.maneuver
            }
            _ => Maneuver::Hold(p),
        };
        if mode == FlightMode::Mission {
            if self.item_state == ItemState::Finished {
                self.mission_current = if self.flavour == Flavour::ArduPilot {
                    1
                } else {
                    0
                };
                self.item_state = ItemState::Pending;
                self.reset_jumps();
            }
            self.start_mission_item();
        }
        if was != mode {
            tracing::info!(
                sysid = self.sysid,
                from = was.name(self.flavour),
                to = mode.name(self.flavour),
                "mode change"
            );
        }
    }

    // ---------------------------------------------------------------- input

    /// Processes one received message from `header.system_id`.
    pub fn handle(&mut self, header: MavHeader, msg: &MavMessage, now: MissionTime) {
        if now > self.now {
            // Messages never move physics; they only carry time for timeouts.
            self.now = now;
        }
        if let Some(t) = msg.target_system_id()
            && t != 0
            && t != self.sysid
        {
            self.stats.not_for_us += 1;
            return;
        }
        if let Some(c) = msg.target_component_id()
            && c != 0
            && c != AUTOPILOT_COMPONENT
            && !matches!(msg, MavMessage::HEARTBEAT(_))
        {
            self.stats.not_for_us += 1;
            return;
        }
        let sender = (header.system_id.min(255) as u8, header.component_id);
        self.stats.handled += 1;
        match msg {
            MavMessage::HEARTBEAT(hb) => {
                if hb.mavtype == MavType::MAV_TYPE_GCS {
                    if self.gcs_lost {
                        self.gcs_lost = false;
                        self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Data link regained");
                    }
                    self.gcs_last = Some(self.now);
                }
            }
            MavMessage::COMMAND_LONG(c) => {
                let p = [
                    c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                ];
                let r = self.command(c.command, p, None);
                if let Some(r) = r {
                    self.ack(c.command, r);
                }
            }
            MavMessage::COMMAND_INT(c) => {
                let p = [
                    c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
                ];
                let r = self.command(c.command, p, Some((c.frame, c.x, c.y, c.z)));
                if let Some(r) = r {
                    self.ack(c.command, r);
                }
            }
            MavMessage::SET_MODE(m) => {
                let (main, sub) = match self.flavour {
                    Flavour::Px4 => ((m.custom_mode >> 16) & 0xff, (m.custom_mode >> 24) & 0xff),
                    Flavour::ArduPilot => (m.custom_mode, 0),
                };
                if let Some(mode) = self.decode_mode(main, sub) {
                    let _ = self.set_mode(mode);
                }
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) => self.on_local_setpoint(s),
            MavMessage::SET_POSITION_TARGET_GLOBAL_INT(s) => self.on_global_setpoint(s),
            MavMessage::PARAM_REQUEST_LIST(_) => {
                for i in 0..self.params.len() {
                    self.send_param(i);
                }
            }
            MavMessage::PARAM_REQUEST_READ(r) => {
                let idx = if r.param_index >= 0 {
                    Some(r.param_index as usize).filter(|i| *i < self.params.len())
                } else {
                    r.param_id
                        .to_str()
                        .ok()
                        .and_then(|n| self.params.index_of(n))
                };
                if let Some(i) = idx {
                    self.send_param(i);
                }
            }
            MavMessage::PARAM_SET(s) => {
                if let Some(i) = s
                    .param_id
                    .to_str()
                    .ok()
                    .and_then(|n| self.params.set_from_wire(n, s.param_value))
                {
                    self.send_param(i);
                }
            }
            MavMessage::MISSION_COUNT(c) => self.on_mission_count(sender, c.count),
            MavMessage::MISSION_ITEM_INT(i) => self.on_mission_item(i.clone()),
            MavMessage::MISSION_ITEM(i) => self.on_mission_item(mission::item_from_float(i)),
            MavMessage::MISSION_REQUEST_LIST(_) => {
                let count = self.download_list().len() as u16;
                self.send(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count,
                    target_system: sender.0,
                    target_component: sender.1,
                }));
            }
            MavMessage::MISSION_REQUEST_INT(r) => self.on_mission_request(sender, r.seq, true),
            MavMessage::MISSION_REQUEST(r) => self.on_mission_request(sender, r.seq, false),
            MavMessage::MISSION_CLEAR_ALL(_) => {
                self.mission.clear();
                self.mission_current = if self.flavour == Flavour::ArduPilot {
                    1
                } else {
                    0
                };
                self.item_state = ItemState::Pending;
                if self.mode == FlightMode::Mission {
                    self.enter_mode(FlightMode::Hold);
                }
                self.mission_ack(sender, MavMissionResult::MAV_MISSION_ACCEPTED);
                self.send_mission_current();
            }
            MavMessage::MISSION_SET_CURRENT(s) => {
                if self.set_mission_current(s.seq) {
                    self.send_mission_current();
                }
            }
            MavMessage::MISSION_ACK(_) => {}
            MavMessage::TIMESYNC(t) => {
                if t.tc1 == 0 {
                    let now_ns =
                        i64::try_from(self.now.since(self.boot).as_nanos()).unwrap_or(i64::MAX);
                    self.send(MavMessage::TIMESYNC(TIMESYNC_DATA {
                        tc1: now_ns,
                        ts1: t.ts1,
                    }));
                }
            }
            MavMessage::REQUEST_DATA_STREAM(r) if self.flavour == Flavour::ArduPilot => {
                self.on_request_data_stream(r.req_stream_id, r.req_message_rate, r.start_stop);
            }
            // Both firmwares: a new key and start timestamp; all zeros turns signing off.
            // With signing on this frame has passed the checks (signed with the current key).
            MavMessage::SETUP_SIGNING(k) => {
                if k.secret_key.iter().all(|b| *b == 0) {
                    self.signing = None;
                    self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Signing disabled");
                } else {
                    self.signing = Some(VehicleSigning::new(k.secret_key, 0, k.initial_timestamp));
                    self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Signing key set");
                }
            }
            _ => {
                self.stats.handled -= 1;
                self.stats.ignored += 1;
            }
        }
    }

    fn send_param(&mut self, i: usize) {
        let Some(p) = self.params.by_index(i).cloned() else {
            return;
        };
        let param_type = match p.kind {
            crate::params::ParamKind::Int8 => MavParamType::MAV_PARAM_TYPE_INT8,
            crate::params::ParamKind::Int16 => MavParamType::MAV_PARAM_TYPE_INT16,
            crate::params::ParamKind::Int32 => MavParamType::MAV_PARAM_TYPE_INT32,
            crate::params::ParamKind::Real32 => MavParamType::MAV_PARAM_TYPE_REAL32,
        };
        let v = self.params.encode_value(&p);
        self.send(MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: v,
            param_count: self.params.len() as u16,
            param_index: i as u16,
            param_id: p.name.as_str().into(),
            param_type,
        }));
    }

    fn on_request_data_stream(&mut self, stream: MavDataStream, rate_hz: u16, start: u8) {
        // ArduPilot SRx groups (GCS_MAVLink streams).
        let ids: &[u32] = match stream {
            MavDataStream::MAV_DATA_STREAM_ALL => &[1, 24, 33, 32, 30, 74, 147, 42, 2],
            MavDataStream::MAV_DATA_STREAM_EXTENDED_STATUS => &[1, 24, 42],
            MavDataStream::MAV_DATA_STREAM_POSITION => &[33, 32],
            MavDataStream::MAV_DATA_STREAM_EXTRA1 => &[30],
            MavDataStream::MAV_DATA_STREAM_EXTRA2 => &[74],
            MavDataStream::MAV_DATA_STREAM_EXTRA3 => &[147, 2, 193],
            _ => &[],
        };
        let interval = if start == 0 || rate_hz == 0 {
            0
        } else {
            (1000 / u64::from(rate_hz)).max(1)
        };
        let now = self.now.as_millis();
        for s in self.streams.iter_mut().filter(|s| ids.contains(&s.id)) {
            s.interval_ms = interval;
            s.next_due = now;
        }
    }

    fn fence_allows(&self, target: V3) -> bool {
        let (r, alt) = self.fence_limits();
        !(r > 0.0 && target[0].hypot(target[1]) > r || alt > 0.0 && target[2] > alt)
    }

    fn on_setpoint_common(&mut self) -> bool {
        self.setpoint_times.push_back(self.now);
        while self.setpoint_times.len() > 20 {
            self.setpoint_times.pop_front();
        }
        self.last_setpoint = Some(self.now);
        match self.flavour {
            Flavour::Px4 => self.mode == FlightMode::Offboard,
            Flavour::ArduPilot => self.mode == FlightMode::Guided && self.armed && self.flying(),
        }
    }

    fn apply_setpoint(
        &mut self,
        pos: Option<V3>,
        vel: Option<V3>,
        yaw: Option<f64>,
        yaw_rate: Option<f64>,
    ) {
        if let Some(p) = pos {
            if !self.fence_allows(p) {
                self.statustext(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "Setpoint outside geofence rejected",
                );
                return;
            }
            self.maneuver = Maneuver::Goto {
                target: p,
                speed: self.model.limits.max_horizontal_mps,
                yaw,
            };
        } else if let Some(v) = vel {
            self.maneuver = Maneuver::Velocity {
                vel: v,
                yaw_rate: yaw_rate.unwrap_or(0.0),
            };
        }
    }

    fn on_local_setpoint(&mut self, s: &SET_POSITION_TARGET_LOCAL_NED_DATA) {
        let active = self.on_setpoint_common();
        if !active {
            return;
        }
        let m = s.type_mask;
        let pos_ok = !m.intersects(
            PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE,
        );
        let vel_ok = !m.intersects(
            PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE,
        );
        let yaw = (!m.contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE)
            && s.yaw.is_finite())
        .then_some(f64::from(s.yaw));
        let yaw_rate = (!m
            .contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
            && s.yaw_rate.is_finite())
        .then_some(f64::from(s.yaw_rate));
        let cur = self.pos();
        let finite = [s.x, s.y, s.z, s.vx, s.vy, s.vz]
            .iter()
            .all(|v| v.is_finite());
        if !finite && (pos_ok || vel_ok) {
            return;
        }
        let (x, y, z) = (f64::from(s.x), f64::from(s.y), f64::from(s.z));
        let pos = pos_ok.then(|| match s.coordinate_frame {
            MavFrame::MAV_FRAME_LOCAL_OFFSET_NED => [cur[0] + y, cur[1] + x, cur[2] - z],
            MavFrame::MAV_FRAME_BODY_NED
            | MavFrame::MAV_FRAME_BODY_OFFSET_NED
            | MavFrame::MAV_FRAME_BODY_FRD => {
                let (sy, cy) = self.model.yaw.sin_cos();
                [
                    cur[0] + x * sy + y * cy,
                    cur[1] + x * cy - y * sy,
                    cur[2] - z,
                ]
            }
            _ => [y, x, -z],
        });
        let vel = vel_ok.then(|| [f64::from(s.vy), f64::from(s.vx), -f64::from(s.vz)]);
        self.apply_setpoint(pos, vel, yaw.map(wrap_2pi), yaw_rate);
    }

    fn on_global_setpoint(&mut self, s: &SET_POSITION_TARGET_GLOBAL_INT_DATA) {
        let active = self.on_setpoint_common();
        if !active {
            return;
        }
        let m = s.type_mask;
        let pos_ok = !m.intersects(
            PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE,
        );
        let vel_ok = !m.intersects(
            PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE,
        );
        let yaw = (!m.contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE)
            && s.yaw.is_finite())
        .then_some(f64::from(s.yaw));
        let (lat, lon) = (f64::from(s.lat_int) / 1e7, f64::from(s.lon_int) / 1e7);
        if pos_ok
            && (!(-90.0..=90.0).contains(&lat)
                || !(-180.0..=180.0).contains(&lon)
                || !s.alt.is_finite())
        {
            return;
        }
        let relative = mission::is_relative_alt(s.coordinate_frame);
        let pos = pos_ok.then(|| self.to_local(lat, lon, f64::from(s.alt), relative));
        let vel = (vel_ok && [s.vx, s.vy, s.vz].iter().all(|v| v.is_finite()))
            .then(|| [f64::from(s.vy), f64::from(s.vx), -f64::from(s.vz)]);
        self.apply_setpoint(pos, vel, yaw.map(wrap_2pi), None);
    }

    // ---------------------------------------------------------------- commands

    fn can_arm(&mut self) -> Result<(), MavResult> {
        let reject = match self.flavour {
            Flavour::Px4 => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
            Flavour::ArduPilot => MavResult::MAV_RESULT_FAILED,
        };
        let checks = match self.flavour {
            Flavour::Px4 => true,
            Flavour::ArduPilot => self.params.get("ARMING_CHECK") != 0.0,
        };
        if checks && !self.has_fix() {
            let t = match self.flavour {
                Flavour::Px4 => "Arming denied: GPS fix too low",
                Flavour::ArduPilot => "PreArm: GPS 3D Fix Required",
            };
            self.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, t);
            return Err(reject);
        }
        if self.mode_needs_position(self.mode) && !self.position_estimate() {
            let t = match self.flavour {
                Flavour::Px4 => "Arming denied: no global position estimate",
                Flavour::ArduPilot => "Arm: Need Position Estimate",
            };
            self.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, t);
            return Err(reject);
        }
        if checks && self.bat_level >= 2 {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Arming denied: battery critical",
            );
            return Err(reject);
        }
        let armable = match self.flavour {
            Flavour::Px4 => !matches!(self.mode, FlightMode::Rtl | FlightMode::Land),
            Flavour::ArduPilot => matches!(
                self.mode,
                FlightMode::Manual
                    | FlightMode::AltHold
                    | FlightMode::Position
                    | FlightMode::Hold
                    | FlightMode::Guided
            ),
        };
        if !armable {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Arming denied: mode not armable",
            );
            return Err(reject);
        }
        if self.mode == FlightMode::Offboard && !self.offboard_ready() {
            return Err(reject);
        }
        Ok(())
    }

    fn arm(&mut self) {
        self.armed = true;
        self.armed_idle_since = Some(self.now);
        self.landed_since = None;
        self.failsafe = None;
        self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Armed");
        // Arming in TAKEOFF or (PX4) MISSION starts the climb.
        if self.mode == FlightMode::Takeoff {
            self.enter_mode(FlightMode::Takeoff);
        }
        if self.mode == FlightMode::Mission && self.flavour == Flavour::Px4 {
            self.start_mission_item();
        }
    }

    fn disarm(&mut self, reason: &str) {
        if !self.armed {
            return;
        }
        self.armed = false;
        self.maneuver = Maneuver::Ground;
        self.armed_idle_since = None;
        self.statustext(MavSeverity::MAV_SEVERITY_INFO, reason);
        if self.flavour == Flavour::Px4
            && matches!(
                self.mode,
                FlightMode::Land | FlightMode::Rtl | FlightMode::Takeoff
            )
        {
            // PX4 falls back to Hold after an auto-disarm.
            self.mode = FlightMode::Hold;
        }
        if self.flavour == Flavour::ArduPilot && self.mode == FlightMode::Mission {
            self.mission_current = 1;
            self.item_state = ItemState::Pending;
        }
    }

    /// Executes a command; `None` means send no ACK.
    fn command(
        &mut self,
        cmd: MavCmd,
        p: [f32; 7],
        int: Option<(MavFrame, i32, i32, f32)>,
    ) -> Option<MavResult> {
        use MavResult::*;
        let reject = match self.flavour {
            Flavour::Px4 => MAV_RESULT_TEMPORARILY_REJECTED,
            Flavour::ArduPilot => MAV_RESULT_FAILED,
        };
        // Global position from either COMMAND_INT (x, y in 1e7 deg, z per frame) or
        // COMMAND_LONG (params 5-7, degrees and metres AMSL).
        let global = |ap: &Self| -> Option<V3> {
            let cur = ap.pos();
            match int {
                Some((frame, x, y, z)) => {
                    let relative = mission::is_relative_alt(frame);
                    let (lat, lon) = (f64::from(x) / 1e7, f64::from(y) / 1e7);
                    if x == 0 && y == 0 {
                        return Some([
                            cur[0],
                            cur[1],
                            if z.is_finite() {
                                ap.to_local(0.0, 0.0, f64::from(z), relative)[2]
                            } else {
                                cur[2]
                            },
                        ]);
                    }
                    if !(-90.0..=90.0).contains(&lat) || !(-180.0..=180.0).contains(&lon) {
                        return None;
                    }
                    let alt = if z.is_finite() {
                        f64::from(z)
                    } else if relative {
                        cur[2]
                    } else {
                        cur[2] + ap.home.alt_amsl_m
                    };
                    Some(ap.to_local(lat, lon, alt, relative))
                }
                None => {
                    let (lat, lon, alt) = (p[4], p[5], p[6]);
                    let alt = finite_or(alt, cur[2] + ap.home.alt_amsl_m);
                    if !lat.is_finite() || !lon.is_finite() || (lat == 0.0 && lon == 0.0) {
                        return Some([cur[0], cur[1], ap.to_local(0.0, 0.0, alt, false)[2]]);
                    }
                    if !(-90.0..=90.0).contains(&lat) || !(-180.0..=180.0).contains(&lon) {
                        return None;
                    }
                    Some(ap.to_local(f64::from(lat), f64::from(lon), alt, false))
                }
            }
        };
        let r = match cmd {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                let force = (p[1] - FORCE_MAGIC).abs() < 0.5;
                if p[0] >= 0.5 {
                    if self.armed {
                        MAV_RESULT_ACCEPTED
                    } else {
                        match if force { Ok(()) } else { self.can_arm() } {
                            Ok(()) => {
                                self.arm();
                                MAV_RESULT_ACCEPTED
                            }
                            Err(r) => {
                                self.stats.arm_refused += 1;
                                r
                            }
                        }
                    }
                } else if !self.armed {
                    MAV_RESULT_ACCEPTED
                } else if self.flying() && !force {
                    self.statustext(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "Disarming denied: not landed",
                    );
                    reject
                } else {
                    self.disarm("Disarmed by command");
                    if force && self.flying() {
                        self.maneuver = Maneuver::Ground;
                    }
                    MAV_RESULT_ACCEPTED
                }
            }
            MavCmd::MAV_CMD_NAV_TAKEOFF => match self.flavour {
                Flavour::Px4 => {
                    if !self.has_fix() {
                        reject
                    } else {
                        if p[6].is_finite() {
                            let rel = f64::from(p[6]) - self.home.alt_amsl_m;
                            self.params.set("MIS_TAKEOFF_ALT", rel.max(1.0));
                        }
                        self.enter_mode(FlightMode::Takeoff);
                        MAV_RESULT_ACCEPTED
                    }
                }
                Flavour::ArduPilot => {
                    if self.mode != FlightMode::Guided || !self.armed || self.flying() {
                        MAV_RESULT_FAILED
                    } else {
                        let alt = finite_or(p[6], 0.0).max(1.0);
                        let c = self.pos();
                        self.maneuver = Maneuver::Takeoff([c[0], c[1], alt]);
                        MAV_RESULT_ACCEPTED
                    }
                }
            },
            MavCmd::MAV_CMD_NAV_LAND => {
                self.enter_mode(FlightMode::Land);
                MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => match self.set_mode(FlightMode::Rtl) {
                Ok(()) => MAV_RESULT_ACCEPTED,
                Err(r) => r,
            },
            MavCmd::MAV_CMD_DO_SET_MODE => {
                let base = p[0] as u32;
                if base & 1 == 0 {
                    MAV_RESULT_UNSUPPORTED
                } else {
                    match self.decode_mode(p[1].max(0.0) as u32, p[2].max(0.0) as u32) {
                        Some(m) => match self.set_mode(m) {
                            Ok(()) => MAV_RESULT_ACCEPTED,
                            Err(r) => r,
                        },
                        None => match self.flavour {
                            Flavour::Px4 => MAV_RESULT_UNSUPPORTED,
                            Flavour::ArduPilot => MAV_RESULT_FAILED,
                        },
                    }
                }
            }
            MavCmd::MAV_CMD_DO_REPOSITION => {
                if !self.armed || !self.flying() {
                    reject
                } else {
                    match global(self) {
                        None => MAV_RESULT_DENIED,
                        Some(t) if !self.fence_allows(t) => MAV_RESULT_DENIED,
                        Some(t) => {
                            let speed = if p[0] > 0.0 {
                                f64::from(p[0])
                            } else {
                                self.cruise()
                            };
                            let yaw = p[3]
                                .is_finite()
                                .then(|| wrap_2pi(f64::from(p[3]).to_radians()));
                            let mode = match self.flavour {
                                Flavour::Px4 => FlightMode::Hold,
                                Flavour::ArduPilot => FlightMode::Guided,
                            };
                            self.mode = mode;
                            self.maneuver = Maneuver::Goto {
                                target: t,
                                speed,
                                yaw,
                            };
                            MAV_RESULT_ACCEPTED
                        }
                    }
                }
            }
            MavCmd::MAV_CMD_DO_CHANGE_SPEED => {
                if p[1] > 0.0 && p[1].is_finite() {
                    self.cruise_override = Some(f64::from(p[1]));
                    if let Maneuver::Goto { target, yaw, .. } = self.maneuver {
                        self.maneuver = Maneuver::Goto {
                            target,
                            speed: f64::from(p[1]),
                            yaw,
                        };
                    }
                } else {
                    self.cruise_override = None;
                }
                MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_NAV_LOITER_UNLIM => {
                if !self.flying() {
                    reject
                } else {
                    match global(self) {
                        None => MAV_RESULT_DENIED,
                        Some(t) => {
                            self.mode = match self.flavour {
                                Flavour::Px4 => FlightMode::Hold,
                                Flavour::ArduPilot => FlightMode::Guided,
                            };
                            self.maneuver = Maneuver::Goto {
                                target: t,
                                speed: self.cruise(),
                                yaw: None,
                            };
                            MAV_RESULT_ACCEPTED
                        }
                    }
                }
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                if self.send_by_id(p[0] as u32) {
                    MAV_RESULT_ACCEPTED
                } else {
                    MAV_RESULT_DENIED
                }
            }
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = p[0] as u32;
                let now = self.now.as_millis();
                let stream = if p[1].is_finite() {
                    self.streams.iter_mut().find(|s| s.id == id)
                } else {
                    None
                };
                match stream {
                    Some(s) => {
                        let us = p[1];
                        s.interval_ms = if us < 0.0 {
                            0
                        } else if us == 0.0 {
                            s.default_ms
                        } else {
                            ((f64::from(us) / 1000.0).round() as u64).clamp(1, 3_600_000)
                        };
                        s.next_due = now;
                        MAV_RESULT_ACCEPTED
                    }
                    None => MAV_RESULT_DENIED,
                }
            }
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                self.send_by_id(148);
                MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_GET_HOME_POSITION => {
                self.send_by_id(242);
                MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_MISSION_START => {
                if self.mission.is_empty() || !self.armed {
                    reject
                } else {
                    let first = p[0].max(0.0) as u16;
                    if first > 0 {
                        self.set_mission_current(first);
                    }
                    match self.set_mode(FlightMode::Mission) {
                        Ok(()) => {
                            if !self.flying() {
                                self.start_mission_item();
                            }
                            MAV_RESULT_ACCEPTED
                        }
                        Err(r) => r,
                    }
                }
            }
            MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT => {
                if self.set_mission_current(p[0].max(0.0) as u16) {
                    self.send_mission_current();
                    MAV_RESULT_ACCEPTED
                } else {
                    MAV_RESULT_DENIED
                }
            }
            MavCmd::MAV_CMD_DO_SET_HOME => {
                if p[0] >= 0.5 {
                    let h = self.to_global(self.pos());
                    self.set_home(GeoPoint::new(h.lat, h.lon, h.alt_amsl_m, 0.0));
                    MAV_RESULT_ACCEPTED
                } else if p[4].is_finite()
                    && p[5].is_finite()
                    && p[6].is_finite()
                    && (-90.0..=90.0).contains(&p[4])
                    && (-180.0..=180.0).contains(&p[5])
                {
                    self.set_home(GeoPoint::new(
                        f64::from(p[4]),
                        f64::from(p[5]),
                        f64::from(p[6]),
                        0.0,
                    ));
                    MAV_RESULT_ACCEPTED
                } else {
                    MAV_RESULT_DENIED
                }
            }
            _ => MAV_RESULT_UNSUPPORTED,
        };
        Some(r)
    }

    fn set_home(&mut self, h: GeoPoint) {
        // Keep the vehicle where it is: re-express the ENU state in the new frame.
        let here = self.to_global(self.pos());
        self.home = h;
        self.frame = EnuFrame::new(h);
        let p = self.to_local(here.lat, here.lon, here.alt_amsl_m, false);
        self.model.pos = p;
        self.send_by_id(242);
    }

    /// Sends one message by id (REQUEST_MESSAGE); false if not supported.
    fn send_by_id(&mut self, id: u32) -> bool {
        let m = match id {
            148 => self.autopilot_version(),
            0 | 1 | 2 | 24 | 30 | 32 | 33 | 42 | 74 | 147 | 193 | 230 | 242 | 245 => {
                match self.telemetry_message(id) {
                    Some(m) => m,
                    None => return false,
                }
            }
            _ => return false,
        };
        self.send(m);
        true
    }

    fn autopilot_version(&self) -> MavMessage {
        let caps = MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | match self.flavour {
                Flavour::Px4 => {
                    MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                }
                Flavour::ArduPilot => {
                    MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                }
            };
        // Version encoding: major << 24 | minor << 16 | patch << 8 | type (255 = release).
        let fw = match self.flavour {
            Flavour::Px4 => (1 << 24) | (15 << 16) | (4 << 8) | 255,
            Flavour::ArduPilot => (4 << 24) | (5 << 16) | (7 << 8) | 255,
        };
        MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
            capabilities: caps,
            uid: 0x4341_4952_4e00_0000 | u64::from(self.sysid),
            flight_sw_version: fw,
            middleware_sw_version: fw,
            os_sw_version: 0,
            board_version: 0,
            vendor_id: 0,
            product_id: 0,
            flight_custom_version: *b"cairnsim",
            middleware_custom_version: [0; 8],
            os_custom_version: [0; 8],
        })
    }

    // ---------------------------------------------------------------- mission protocol

    /// Items as a client downloads them (ArduPilot: item 0 is home).
    fn download_list(&self) -> Vec<MissionItem> {
        let mut v = self.mission.clone();
        if self.flavour == Flavour::ArduPilot {
            let home = MISSION_ITEM_INT_DATA {
                seq: 0,
                command: MavCmd::MAV_CMD_NAV_WAYPOINT,
                frame: MavFrame::MAV_FRAME_GLOBAL,
                x: (self.home.lat * 1e7).round() as i32,
                y: (self.home.lon * 1e7).round() as i32,
                z: self.home.alt_amsl_m as f32,
                autocontinue: 1,
                ..Default::default()
            };
            if v.is_empty() {
                v.push(home);
            } else {
                v[0] = home;
            }
        }
        for (i, it) in v.iter_mut().enumerate() {
            it.seq = i as u16;
            it.current = u8::from(i as u16 == self.mission_current);
        }
        v
    }

    fn mission_ack(&mut self, to: (u8, u8), r: MavMissionResult) {
        self.send(MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: to.0,
            target_component: to.1,
            mavtype: r,
        }));
    }

    fn on_mission_count(&mut self, sender: (u8, u8), count: u16) {
        if count > mission::MAX_ITEMS {
            self.mission_ack(sender, MavMissionResult::MAV_MISSION_NO_SPACE);
            return;
        }
        if count == 0 {
            self.mission.clear();
            self.mission_ack(sender, MavMissionResult::MAV_MISSION_ACCEPTED);
            return;
        }
        self.upload = Some(Upload::new(sender, count, self.now));
        self.send(MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq: 0,
            target_system: sender.0,
            target_component: sender.1,
        }));
    }

    fn on_mission_item(&mut self, item: MissionItem) {
        let now = self.now;
        let Some(up) = self.upload.as_mut() else {
            self.stats.ignored += 1;
            return;
        };
        let partner = up.partner;
        match up.on_item(item, now) {
            UploadStep::Request(seq) => {
                self.send(MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                    seq,
                    target_system: partner.0,
                    target_component: partner.1,
                }))
            }
            UploadStep::Done(r) => {
                let up = self.upload.take();
                if r == MavMissionResult::MAV_MISSION_ACCEPTED
                    && let Some(up) = up
                {
                    self.mission = up.items;
                    self.reset_jumps();
                    let first = if self.flavour == Flavour::ArduPilot {
                        1
                    } else {
                        0
                    };
                    self.mission_current = first;
                    self.item_state = ItemState::Pending;
                    if self.mode == FlightMode::Mission {
                        self.start_mission_item();
                    }
                }
                self.mission_ack(partner, r);
                if r == MavMissionResult::MAV_MISSION_ACCEPTED {
                    self.send_mission_current();
                }
            }
        }
    }

    fn on_mission_request(&mut self, sender: (u8, u8), seq: u16, int: bool) {
        let list = self.download_list();
        let Some(mut item) = list.get(usize::from(seq)).cloned() else {
            self.mission_ack(sender, MavMissionResult::MAV_MISSION_INVALID_SEQUENCE);
            return;
        };
        item.target_system = sender.0;
        item.target_component = sender.1;
        if int {
            self.send(MavMessage::MISSION_ITEM_INT(item));
        } else {
            self.send(MavMessage::MISSION_ITEM(mission::item_to_float(&item)));
        }
    }

    fn reset_jumps(&mut self) {
        self.jumps_left = self
            .mission
            .iter()
            .map(|it| {
                if it.command == MavCmd::MAV_CMD_DO_JUMP {
                    if it.param2 < 0.0 {
                        -1
                    } else {
                        it.param2 as i32
                    }
                } else {
                    0
                }
            })
            .collect();
    }

    fn set_mission_current(&mut self, seq: u16) -> bool {
        let min = if self.flavour == Flavour::ArduPilot {
            1
        } else {
            0
        };
        if usize::from(seq) >= self.mission.len() || seq < min {
            return false;
        }
        self.mission_current = seq;
        self.item_state = ItemState::Pending;
        if self.mode == FlightMode::Mission {
            self.start_mission_item();
        }
        true
    }

    fn send_mission_current(&mut self) {
        self.send(MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
            seq: self.mission_current,
        }));
    }

    // ---------------------------------------------------------------- mission execution

    fn item_target(&self, it: &MissionItem) -> V3 {
        let cur = self.pos();
        let (x, y) = (it.x, it.y);
        let relative = mission::is_relative_alt(it.frame);
        let z = if it.z.is_finite() {
            f64::from(it.z)
        } else if relative {
            cur[2]
        } else {
            cur[2] + self.home.alt_amsl_m
        };
        if x == 0 && y == 0 {
            let u = if relative {
                z
            } else {
                z - self.home.alt_amsl_m
            };
            return [cur[0], cur[1], u];
        }
        self.to_local(f64::from(x) / 1e7, f64::from(y) / 1e7, z, relative)
    }

    /// Starts executing `mission_current` (skipping DO items, which take effect at once).
    fn start_mission_item(&mut self) {
        if !self.armed {
            self.item_state = ItemState::Pending;
            self.maneuver = Maneuver::Ground;
            return;
        }
        for _ in 0..self.mission.len() + 1 {
            let Some(it) = self.mission.get(usize::from(self.mission_current)).cloned() else {
                self.mission_finished();
                return;
            };
            let cur = self.pos();
            match it.command {
                MavCmd::MAV_CMD_DO_CHANGE_SPEED => {
                    if it.param2 > 0.0 && it.param2.is_finite() {
                        self.cruise_override = Some(f64::from(it.param2));
                    }
                    // PX4 reports DO items as reached too; ArduPilot only NAV items.
                    self.advance_item(self.flavour == Flavour::Px4);
                    if self.item_state == ItemState::Finished {
                        self.mission_finished();
                        return;
                    }
                    continue;
                }
                MavCmd::MAV_CMD_DO_JUMP => {
                    // param1 = target seq, param2 = repeat count (-1 = forever).
                    let t = it.param1.max(0.0) as u16;
                    let k = usize::from(self.mission_current);
                    let left = self.jumps_left.get(k).copied().unwrap_or(0);
                    if usize::from(t) < self.mission.len() && t != self.mission_current && left != 0
                    {
                        if left > 0 {
                            self.jumps_left[k] = left - 1;
                        }
                        self.mission_current = t;
                        self.send_mission_current();
                    } else {
                        self.advance_item(false);
                        if self.item_state == ItemState::Finished {
                            self.mission_finished();
                            return;
                        }
                    }
                    continue;
                }
                MavCmd::MAV_CMD_NAV_TAKEOFF => {
                    let t = self.item_target(&it);
                    self.maneuver = Maneuver::Takeoff([cur[0], cur[1], t[2].max(1.0)]);
                }
                MavCmd::MAV_CMD_NAV_WAYPOINT
                | MavCmd::MAV_CMD_NAV_LOITER_TIME
                | MavCmd::MAV_CMD_NAV_LOITER_UNLIM => {
                    let t = self.item_target(&it);
                    if !self.flying() {
                        // Taking off into a waypoint mission: climb first (PX4 mission takeoff).
                        let alt = t[2].max(self.params.get("MIS_TAKEOFF_ALT")).max(2.0);
                        self.maneuver = Maneuver::Takeoff([cur[0], cur[1], alt]);
                    } else {
                        self.maneuver = Maneuver::Goto {
                            target: t,
                            speed: self.cruise(),
                            yaw: None,
                        };
                    }
                }
                MavCmd::MAV_CMD_NAV_LAND => {
                    let t = self.item_target(&it);
                    if t[0].hypot(t[1] - 0.0) >= 0.0 && (t[0] - cur[0]).hypot(t[1] - cur[1]) > 1.0 {
                        self.maneuver = Maneuver::Goto {
                            target: [t[0], t[1], cur[2]],
                            speed: self.cruise(),
                            yaw: None,
                        };
                    } else {
                        self.maneuver = Maneuver::Land([t[0], t[1]]);
                    }
                }
                MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => {
                    self.maneuver = Maneuver::Rtl(RtlPhase::Climb)
                }
                _ => {
                    self.advance_item(false);
                    if self.item_state == ItemState::Finished {
                        self.mission_finished();
                        return;
                    }
                    continue;
                }
            }
            self.item_state = ItemState::Active {
                reached: false,
                hold_until: None,
            };
            return;
        }
    }

    fn mission_finished(&mut self) {
        self.item_state = ItemState::Finished;
        let p = self.pos();
        if self.flying() {
            self.maneuver = Maneuver::Hold(p);
            if self.flavour == Flavour::Px4 {
                self.mode = FlightMode::Hold;
            }
        }
        self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Mission finished");
    }

    fn advance_item(&mut self, reached: bool) {
        if reached {
            self.send(MavMessage::MISSION_ITEM_REACHED(
                MISSION_ITEM_REACHED_DATA {
                    seq: self.mission_current,
                },
            ));
        }
        if usize::from(self.mission_current) + 1 < self.mission.len() {
            self.mission_current += 1;
            self.item_state = ItemState::Pending;
            self.send_mission_current();
        } else {
            // MISSION_CURRENT stays on the last item once finished (PX4 and ArduPilot do;
            // MAVSDK's progress relies on it).
            self.item_state = ItemState::Finished;
        }
    }

    fn mission_step(&mut self) {
        if self.item_state == ItemState::Finished {
            return;
        }
        let Some(it) = self.mission.get(usize::from(self.mission_current)).cloned() else {
            if self.item_state != ItemState::Finished {
                self.mission_finished();
            }
            return;
        };
        if self.item_state == ItemState::Pending {
            self.start_mission_item();
            return;
        }
        let ItemState::Active {
            reached,
            hold_until,
        } = self.item_state
        else {
            return;
        };
        let cur = self.pos();
        let done = match (it.command, self.maneuver) {
            (MavCmd::MAV_CMD_NAV_TAKEOFF, Maneuver::Takeoff(t)) => (cur[2] - t[2]).abs() < 0.5,
            // A waypoint mission on the ground: climb finished, now fly to the item.
            (_, Maneuver::Takeoff(t)) => {
                if (cur[2] - t[2]).abs() < 0.5 {
                    self.start_mission_item();
                }
                false
            }
            (MavCmd::MAV_CMD_NAV_LAND, Maneuver::Goto { target, .. }) => {
                if (cur[0] - target[0]).hypot(cur[1] - target[1]) < self.acceptance_radius(0.0) {
                    self.maneuver = Maneuver::Land([target[0], target[1]]);
                }
                false
            }
            (MavCmd::MAV_CMD_NAV_LAND, _) | (MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, _) => {
                !self.armed
            }
            (_, Maneuver::Goto { target, .. }) => {
                let radius = if it.command == MavCmd::MAV_CMD_NAV_WAYPOINT {
                    self.acceptance_radius(it.param2)
                } else {
                    self.acceptance_radius(0.0)
                };
                let at = (cur[0] - target[0]).hypot(cur[1] - target[1]) <= radius
                    && (cur[2] - target[2]).abs() <= 1.0;
                if at && !reached {
                    let hold_s = match it.command {
                        MavCmd::MAV_CMD_NAV_WAYPOINT | MavCmd::MAV_CMD_NAV_LOITER_TIME => {
                            f64::from(it.param1).max(0.0)
                        }
                        _ => f64::INFINITY,
                    };
                    if it.command == MavCmd::MAV_CMD_NAV_LOITER_UNLIM {
                        self.send(MavMessage::MISSION_ITEM_REACHED(
                            MISSION_ITEM_REACHED_DATA {
                                seq: self.mission_current,
                            },
                        ));
                        self.item_state = ItemState::Active {
                            reached: true,
                            hold_until: None,
                        };
                        return;
                    }
                    // `param1` is whatever the link sent (f32::MAX s panicked
                    // `Duration::from_secs_f64`): saturating, a hold that never ends.
                    let until = self.now
                        + cairn_proto::time::secs(if hold_s.is_finite() { hold_s } else { 0.0 });
                    self.item_state = ItemState::Active {
                        reached: true,
                        hold_until: Some(until),
                    };
                    false
                } else {
                    reached && hold_until.is_some_and(|t| self.now >= t)
                }
            }
            _ => false,
        };
        if done {
            self.advance_item(true);
            if self.item_state == ItemState::Finished {
                self.mission_finished();
            } else if self.armed {
                self.start_mission_item();
            }
        }
    }

    // ---------------------------------------------------------------- time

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

    /// The estimator follows the GPS: it aligns again from the start after every outage.
    /// ArduPilot reports the missing estimate every 30 s as a PreArm failure while disarmed
    /// in a mode that needs it (as its pre-arm checks do).
    fn estimator(&mut self) {
        if !self.has_fix() {
            self.gps_fix_since = None;
        } else if self.gps_fix_since.is_none() {
            self.gps_fix_since = Some(self.now);
        }
        if self.flavour == Flavour::ArduPilot
            && !self.armed
            && self.mode_needs_position(self.mode)
            && self.has_fix()
            && !self.position_estimate()
        {
            let due = self
                .prearm_reported
                .is_none_or(|t| self.now.since(t).as_secs() >= 30);
            if due {
                self.prearm_reported = Some(self.now);
                self.statustext(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "PreArm: Need Position Estimate",
                );
            }
        }
    }

    fn poll_upload(&mut self) {
        let now = self.now;
        if let Some(up) = self.upload.as_mut() {
            let partner = up.partner;
            match up.on_tick(now) {
                None => {}
                Some(UploadStep::Request(seq)) => {
                    self.send(MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                        seq,
                        target_system: partner.0,
                        target_component: partner.1,
                    }))
                }
                Some(UploadStep::Done(r)) => {
                    self.upload = None;
                    self.mission_ack(partner, r);
                }
            }
        }
    }

    fn guidance(&self) -> Guidance {
        if !self.armed {
            return Guidance::Idle;
        }
        let cur = self.pos();
        let (up, down) = (self.up_speed(), self.down_speed());
        match self.maneuver {
            Maneuver::Ground => Guidance::Position {
                target: [cur[0], cur[1], 0.0],
                speed: 0.0,
                up,
                down,
                yaw: None,
            },
            Maneuver::Hold(p) => Guidance::Position {
                target: p,
                speed: self.cruise(),
                up,
                down,
                yaw: None,
            },
            Maneuver::Goto { target, speed, yaw } => Guidance::Position {
                target,
                speed,
                up,
                down,
                yaw,
            },
            Maneuver::Takeoff(t) => Guidance::Position {
                target: t,
                speed: 1.0,
                up: self.takeoff_speed(),
                down,
                yaw: None,
            },
            Maneuver::Land(xy) => Guidance::Land {
                xy,
                speed: self.land_speed(),
            },
            Maneuver::Velocity { vel, yaw_rate } => Guidance::Velocity { vel, yaw_rate },
            Maneuver::Rtl(phase) => {
                let alt = self.rtl_alt().max(cur[2]);
                match phase {
                    RtlPhase::Climb => Guidance::Position {
                        target: [cur[0], cur[1], alt],
                        speed: 0.0,
                        up,
                        down,
                        yaw: None,
                    },
                    RtlPhase::Return => Guidance::Position {
                        target: [0.0, 0.0, cur[2]],
                        speed: self.rtl_speed(),
                        up,
                        down,
                        yaw: None,
                    },
                    RtlPhase::Land => Guidance::Land {
                        xy: [0.0, 0.0],
                        speed: self.land_speed(),
                    },
                }
            }
        }
    }

    fn rtl_speed(&self) -> f64 {
        match self.flavour {
            Flavour::ArduPilot if self.params.get("RTL_SPEED") > 0.0 => {
                self.params.get("RTL_SPEED") / 100.0
            }
            _ => self.cruise(),
        }
    }

    /// Mode logic before physics: phases, timeouts, failsafes.
    fn logic(&mut self) {
        let cur = self.pos();
        match self.maneuver {
            Maneuver::Takeoff(t)
                if matches!(self.mode, FlightMode::Takeoff | FlightMode::Guided)
                    && (cur[2] - t[2]).abs() < 0.3 =>
            {
                if self.mode == FlightMode::Takeoff {
                    self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Takeoff complete");
                    self.mode = FlightMode::Hold;
                }
                self.maneuver = Maneuver::Hold(t);
            }
            Maneuver::Rtl(RtlPhase::Climb)
                if cur[2] >= self.rtl_alt() - 0.5 || cur[0].hypot(cur[1]) < 2.0 =>
            {
                self.maneuver = Maneuver::Rtl(RtlPhase::Return);
            }
            Maneuver::Rtl(RtlPhase::Return)
                if cur[0].hypot(cur[1]) < 1.0 && self.model.groundspeed() < 0.5 =>
            {
                self.maneuver = Maneuver::Rtl(RtlPhase::Land);
            }
            _ => {}
        }
        if self.mode == FlightMode::Mission && self.armed {
            self.mission_step();
        }
        // ArduPilot guided velocity commands time out after 3 s.
        if self.flavour == Flavour::ArduPilot
            && self.mode == FlightMode::Guided
            && matches!(self.maneuver, Maneuver::Velocity { .. })
            && self
                .last_setpoint
                .is_none_or(|t| self.now.since(t).as_millis() > 3000)
        {
            self.maneuver = Maneuver::Hold(cur);
        }
        self.failsafes();
    }

    fn fence_limits(&self) -> (f64, f64) {
        match self.flavour {
            Flavour::Px4 => (
                self.params.get("GF_MAX_HOR_DIST"),
                self.params.get("GF_MAX_VER_DIST"),
            ),
            Flavour::ArduPilot => {
                if self.params.get("FENCE_ENABLE") == 0.0 {
                    return (0.0, 0.0);
                }
                let t = self.params.get("FENCE_TYPE") as u32;
                let r = if t & 2 != 0 {
                    self.params.get("FENCE_RADIUS")
                } else {
                    0.0
                };
                let a = if t & 1 != 0 {
                    self.params.get("FENCE_ALT_MAX")
                } else {
                    0.0
                };
                (r, a)
            }
        }
    }

    /// Enters a failsafe mode (`None` = warning only).
    fn trigger(&mut self, fs: Failsafe, mode: Option<FlightMode>, text: &str) {
        self.failsafe = Some(fs);
        self.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, text);
        if let Some(m) = mode
            && self.mode != m
            && !(m == FlightMode::Rtl && self.mode == FlightMode::Land)
        {
            // Failsafes override the RTL-needs-GPS rule only where the firmware would.
            if m == FlightMode::Land || self.has_fix() {
                self.enter_mode(m);
            } else {
                self.enter_mode(FlightMode::Land);
            }
        }
    }

    fn failsafes(&mut self) {
        if !self.armed || !self.flying() {
            return;
        }
        let cur = self.pos();
        // GPS loss: both firmwares land without a position estimate.
        if self.has_fix() {
            self.gps_lost_since = None;
        } else {
            let since = *self.gps_lost_since.get_or_insert(self.now);
            if self.now.since(since).as_millis() >= 1000 && self.mode != FlightMode::Land {
                self.trigger(
                    Failsafe::GpsLoss,
                    Some(FlightMode::Land),
                    "Failsafe: GPS lost, landing",
                );
            }
        }
        // Battery.
        let rem = self.model.battery.remaining();
        match self.flavour {
            Flavour::Px4 => {
                let act = self.params.get("COM_LOW_BAT_ACT") as i32;
                let level = if rem <= self.params.get("BAT_EMERGEN_THR") {
                    3
                } else if rem <= self.params.get("BAT_CRIT_THR") {
                    2
                } else if rem <= self.params.get("BAT_LOW_THR") {
                    1
                } else {
                    0
                };
                if level > self.bat_level {
                    self.bat_level = level;
                    match (level, act) {
                        (1, _) => self.trigger(
                            Failsafe::BatteryLow,
                            None,
                            "Low battery level! Return advised",
                        ),
                        (2, 1) | (2, 3) => self.trigger(
                            Failsafe::BatteryCritical,
                            Some(FlightMode::Rtl),
                            "Critical battery level! Executing RTL",
                        ),
                        (2, 2) => self.trigger(
                            Failsafe::BatteryCritical,
                            Some(FlightMode::Land),
                            "Critical battery level! Landing",
                        ),
                        (2, _) => {
                            self.trigger(Failsafe::BatteryCritical, None, "Critical battery level!")
                        }
                        (_, 0) => self.trigger(
                            Failsafe::BatteryEmergency,
                            None,
                            "Emergency battery level!",
                        ),
                        _ => self.trigger(
                            Failsafe::BatteryEmergency,
                            Some(FlightMode::Land),
                            "Dangerous battery level! Landing",
                        ),
                    }
                }
            }
            Flavour::ArduPilot => {
                let mah_cap = self.params.get("BATT_CAPACITY");
                let mah_left = mah_cap * rem;
                let v = self.model.battery.voltage();
                let timer = self.params.get("BATT_LOW_TIMER").max(0.0);
                let low_v = self.params.get("BATT_LOW_VOLT");
                let crt_v = self.params.get("BATT_CRT_VOLT");
                let under = |thr: f64| thr > 0.0 && v < thr;
                if under(low_v) || under(crt_v) {
                    self.apm_low_volt_since.get_or_insert(self.now);
                } else {
                    self.apm_low_volt_since = None;
                }
                let volt_timed = self
                    .apm_low_volt_since
                    .is_some_and(|t| self.now.since(t).as_secs_f64() >= timer);
                let crt_mah = self.params.get("BATT_CRT_MAH");
                let low_mah = self.params.get("BATT_LOW_MAH");
                let critical =
                    (volt_timed && under(crt_v)) || (crt_mah > 0.0 && mah_left < crt_mah);
                let low = (volt_timed && under(low_v)) || (low_mah > 0.0 && mah_left < low_mah);
                let level = if critical {
                    2
                } else if low {
                    1
                } else {
                    0
                };
                if level > self.bat_level {
                    self.bat_level = level;
                    let act = if level == 2 {
                        self.params.get("BATT_FS_CRT_ACT")
                    } else {
                        self.params.get("BATT_FS_LOW_ACT")
                    } as i32;
                    let fs = if level == 2 {
                        Failsafe::BatteryCritical
                    } else {
                        Failsafe::BatteryLow
                    };
                    let mode = match act {
                        1 | 4 | 5 => Some(FlightMode::Land),
                        2 | 3 => Some(FlightMode::Rtl),
                        _ => None,
                    };
                    let text = if level == 2 {
                        "Battery 1 is critical"
                    } else {
                        "Battery 1 is low"
                    };
                    self.trigger(fs, mode, text);
                }
            }
        }
        // GCS data link.
        if let Some(last) = self.gcs_last
            && !self.gcs_lost
        {
            let (timeout, mode) = match self.flavour {
                Flavour::Px4 => (
                    self.params.get("COM_DL_LOSS_T"),
                    match self.params.get("NAV_DLL_ACT") as i32 {
                        1 => Some(Some(FlightMode::Hold)),
                        2 => Some(Some(FlightMode::Rtl)),
                        3 => Some(Some(FlightMode::Land)),
                        _ => None,
                    },
                ),
                Flavour::ArduPilot => (
                    self.params.get("FS_GCS_TIMEOUT"),
                    match self.params.get("FS_GCS_ENABLE") as i32 {
                        1 | 3 => Some(Some(FlightMode::Rtl)),
                        4 | 5 => Some(Some(FlightMode::Land)),
                        2 => Some(None),
                        _ => None,
                    },
                ),
            };
            if let Some(mode) = mode
                && self.now.since(last).as_secs_f64() >= timeout.max(0.5)
            {
                self.gcs_lost = true;
                self.trigger(Failsafe::DataLinkLoss, mode, "Failsafe: GCS data link lost");
            }
        }
        // PX4 offboard loss.
        if self.flavour == Flavour::Px4 && self.mode == FlightMode::Offboard {
            let timeout = self.params.get("COM_OF_LOSS_T").max(0.1);
            if self
                .last_setpoint
                .is_none_or(|t| self.now.since(t).as_secs_f64() > timeout)
            {
                let mode = match self.params.get("COM_OBL_RC_ACT") as i32 {
                    3 => FlightMode::Rtl,
                    4 | 6 | 7 => FlightMode::Land,
                    _ => FlightMode::Hold,
                };
                self.trigger(
                    Failsafe::OffboardLoss,
                    Some(mode),
                    "Failsafe: offboard control lost",
                );
            }
        }
        // Geofence (circle around home and maximum altitude).
        let (r, alt) = self.fence_limits();
        let outside = (r > 0.0 && cur[0].hypot(cur[1]) > r) || (alt > 0.0 && cur[2] > alt);
        if outside && !self.fence_breached {
            self.fence_breached = true;
            let mode = match self.flavour {
                Flavour::Px4 => match self.params.get("GF_ACTION") as i32 {
                    2 => Some(FlightMode::Hold),
                    3 => Some(FlightMode::Rtl),
                    4 | 5 => Some(FlightMode::Land),
                    _ => None,
                },
                Flavour::ArduPilot => match self.params.get("FENCE_ACTION") as i32 {
                    1 | 3 => Some(FlightMode::Rtl),
                    2 | 5 => Some(FlightMode::Land),
                    4 => Some(FlightMode::Brake),
                    _ => None,
                },
            };
            self.trigger(Failsafe::Geofence, mode, "Geofence breached");
            if mode == Some(FlightMode::Hold) {
                // PX4 holds where the breach happened.
                self.maneuver = Maneuver::Hold(cur);
            }
        } else if !outside && self.fence_breached {
            self.fence_breached = false;
        }
    }

    fn after_physics(&mut self) {
        let landed = self.model.on_ground;
        if !self.armed {
            self.landed_since = None;
            return;
        }
        let cur = self.pos();
        if landed {
            let since = *self.landed_since.get_or_insert(self.now);
            let landing = matches!(
                self.maneuver,
                Maneuver::Land(_) | Maneuver::Rtl(RtlPhase::Land)
            );
            let elapsed = self.now.since(since).as_secs_f64();
            if landing {
                let delay = match self.flavour {
                    Flavour::Px4 => self.params.get("COM_DISARM_LAND"),
                    Flavour::ArduPilot => 1.0,
                };
                if delay >= 0.0 && elapsed >= delay {
                    self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Landing detected");
                    if self.mode == FlightMode::Mission {
                        self.advance_item(true);
                        self.item_state = ItemState::Finished;
                    }
                    self.disarm("Disarmed by auto disarm on land");
                }
            } else if !(matches!(self.maneuver, Maneuver::Takeoff(_))
                || self.mode == FlightMode::Mission && self.item_state != ItemState::Finished)
            {
                // Armed but idle on the ground: auto-disarm (COM_DISARM_PRFLT / DISARM_DELAY).
                let delay = match self.flavour {
                    Flavour::Px4 => self.params.get("COM_DISARM_PRFLT"),
                    Flavour::ArduPilot => self.params.get("DISARM_DELAY"),
                };
                let idle_since = self.armed_idle_since.unwrap_or(since).max(since);
                if delay > 0.0 && self.now.since(idle_since).as_secs_f64() >= delay {
                    self.disarm("Disarmed by auto preflight disarming");
                }
                if !matches!(self.maneuver, Maneuver::Ground) {
                    self.maneuver = Maneuver::Ground;
                }
            }
        } else {
            self.landed_since = None;
            self.armed_idle_since = Some(self.now);
            if matches!(self.maneuver, Maneuver::Ground) {
                self.maneuver = Maneuver::Hold(cur);
            }
        }
    }

    // ---------------------------------------------------------------- telemetry

    fn telemetry(&mut self) {
        let now = self.now.as_millis();
        for k in 0..self.streams.len() {
            let s = &self.streams[k];
            if s.interval_ms == 0 || now < s.next_due {
                continue;
            }
            let id = s.id;
            let interval = s.interval_ms;
            let next = s.next_due.saturating_add(interval);
            self.streams[k].next_due = if next <= now {
                now.saturating_add(interval)
            } else {
                next
            };
            if let Some(m) = self.telemetry_message(id) {
                self.send(m);
            }
        }
    }

    fn landed_state(&self) -> MavLandedState {
        if !self.armed || self.model.on_ground {
            if self.armed && matches!(self.maneuver, Maneuver::Takeoff(_)) {
                MavLandedState::MAV_LANDED_STATE_TAKEOFF
            } else {
                MavLandedState::MAV_LANDED_STATE_ON_GROUND
            }
        } else {
            match self.maneuver {
                Maneuver::Takeoff(_) => MavLandedState::MAV_LANDED_STATE_TAKEOFF,
                Maneuver::Land(_) | Maneuver::Rtl(RtlPhase::Land) => {
                    MavLandedState::MAV_LANDED_STATE_LANDING
                }
                _ => MavLandedState::MAV_LANDED_STATE_IN_AIR,
            }
        }
    }

    /// Builds telemetry message `id` from the current state.
    fn telemetry_message(&self, id: u32) -> Option<MavMessage> {
        let t_ms = self.boot_ms();
        let fix = self.has_fix();
        let meas = self.model.gps.measure(self.pos());
        // Only position messages pay for the ENU -> WGS84 conversion.
        let g = || self.to_global(meas);
        let v = self.model.vel;
        let bat = &self.model.battery;
        let pct = (bat.remaining() * 100.0).round() as i8;
        Some(match id {
            0 => MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: self.custom_mode(),
                mavtype: MavType::MAV_TYPE_HEXAROTOR,
                autopilot: match self.flavour {
                    Flavour::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
                    Flavour::ArduPilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                },
                base_mode: self.base_mode(),
                system_status: if self.failsafe.is_some() && self.armed {
                    MavState::MAV_STATE_CRITICAL
                } else if self.armed {
                    MavState::MAV_STATE_ACTIVE
                } else {
                    MavState::MAV_STATE_STANDBY
                },
                mavlink_version: 3,
            }),
            1 => {
                use MavSysStatusSensor as S;
                let present = S::MAV_SYS_STATUS_SENSOR_3D_GYRO
                    | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
                    | S::MAV_SYS_STATUS_SENSOR_3D_MAG
                    | S::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                    | S::MAV_SYS_STATUS_SENSOR_GPS
                    | S::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                    | S::MAV_SYS_STATUS_SENSOR_YAW_POSITION
                    | S::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                    | S::MAV_SYS_STATUS_AHRS
                    | S::MAV_SYS_STATUS_SENSOR_BATTERY
                    | S::MAV_SYS_STATUS_PREARM_CHECK;
                let mut health = present;
                if !fix {
                    health.remove(S::MAV_SYS_STATUS_SENSOR_GPS | S::MAV_SYS_STATUS_PREARM_CHECK);
                }
                // The pre-arm checks of the current mode: ArduPilot in STABILIZE passes
                // them before its EKF has a position (EKF_STATUS_REPORT tells).
                if self.mode_needs_position(self.mode) && !self.position_estimate() {
                    health.remove(S::MAV_SYS_STATUS_PREARM_CHECK);
                }
                if self.bat_level >= 2 {
                    health
                        .remove(S::MAV_SYS_STATUS_SENSOR_BATTERY | S::MAV_SYS_STATUS_PREARM_CHECK);
                }
                MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                    onboard_control_sensors_present: present,
                    onboard_control_sensors_enabled: present,
                    onboard_control_sensors_health: health,
                    load: 250,
                    voltage_battery: (bat.voltage() * 1000.0).round().clamp(0.0, 65534.0) as u16,
                    current_battery: (bat.current_a * 100.0).round().clamp(0.0, 32767.0) as i16,
                    drop_rate_comm: 0,
                    errors_comm: 0,
                    errors_count1: 0,
                    errors_count2: 0,
                    errors_count3: 0,
                    errors_count4: 0,
                    battery_remaining: pct,
                })
            }
            33 => {
                let g = g();
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms: t_ms,
                    lat: (g.lat * 1e7).round() as i32,
                    lon: (g.lon * 1e7).round() as i32,
                    alt: (g.alt_amsl_m * 1000.0).round() as i32,
                    relative_alt: (g.alt_rel_m * 1000.0).round() as i32,
                    vx: (v[1] * 100.0).round() as i16,
                    vy: (v[0] * 100.0).round() as i16,
                    vz: (-v[2] * 100.0).round() as i16,
                    hdg: ((self.model.yaw.to_degrees() * 100.0).round() as u16) % 36000,
                })
            }
            32 => MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: t_ms,
                x: meas[1] as f32,
                y: meas[0] as f32,
                z: -meas[2] as f32,
                vx: v[1] as f32,
                vy: v[0] as f32,
                vz: -v[2] as f32,
            }),
            30 => {
                let (roll, pitch) = self.model.tilt();
                let yaw = crate::vehicle::wrap_pi(self.model.yaw);
                MavMessage::ATTITUDE(ATTITUDE_DATA {
                    time_boot_ms: t_ms,
                    roll: roll as f32,
                    pitch: pitch as f32,
                    yaw: yaw as f32,
                    rollspeed: 0.0,
                    pitchspeed: 0.0,
                    yawspeed: self.model.yaw_rate as f32,
                })
            }
            24 => {
                let g = g();
                let gs = self.model.groundspeed();
                let cog = v[0].atan2(v[1]).to_degrees().rem_euclid(360.0);
                MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                    time_usec: self.now.since(self.boot).as_micros() as u64,
                    lat: if fix { (g.lat * 1e7).round() as i32 } else { 0 },
                    lon: if fix { (g.lon * 1e7).round() as i32 } else { 0 },
                    alt: if fix {
                        (g.alt_amsl_m * 1000.0).round() as i32
                    } else {
                        0
                    },
                    eph: if fix {
                        (self.model.gps.eph_m() * 100.0) as u16
                    } else {
                        u16::MAX
                    },
                    epv: if fix {
                        (self.model.gps.eph_m() * 150.0) as u16
                    } else {
                        u16::MAX
                    },
                    vel: (gs * 100.0).round() as u16,
                    cog: if gs > 0.2 {
                        (cog * 100.0).round() as u16 % 36000
                    } else {
                        0
                    },
                    fix_type: if fix {
                        GpsFixType::GPS_FIX_TYPE_3D_FIX
                    } else {
                        GpsFixType::GPS_FIX_TYPE_NO_FIX
                    },
                    satellites_visible: self.model.gps.satellites(self.t_s()),
                })
            }
            147 => {
                let cells = bat.cfg.cells.min(10) as usize;
                let mut voltages = [u16::MAX; 10];
                let per = (bat.voltage() / f64::from(bat.cfg.cells) * 1000.0).round() as u16;
                for c in voltages.iter_mut().take(cells) {
                    *c = per;
                }
                let mah = bat.used_wh / bat.open_circuit_voltage().max(1.0) * 1000.0;
                MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
                    current_consumed: mah.round() as i32,
                    energy_consumed: (bat.used_wh * 36.0).round() as i32, // hJ
                    temperature: 2500,
                    voltages,
                    current_battery: (bat.current_a * 100.0).round().clamp(0.0, 32767.0) as i16,
                    id: 0,
                    battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
                    mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
                    battery_remaining: pct,
                })
            }
            245 => MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state: self.landed_state(),
            }),
            242 => MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                latitude: (self.home.lat * 1e7).round() as i32,
                longitude: (self.home.lon * 1e7).round() as i32,
                altitude: (self.home.alt_amsl_m * 1000.0).round() as i32,
                x: 0.0,
                y: 0.0,
                z: 0.0,
                q: [1.0, 0.0, 0.0, 0.0],
                approach_x: 0.0,
                approach_y: 0.0,
                approach_z: 0.0,
            }),
            2 => MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
                time_unix_usec: if self.unix_epoch_us > 0 {
                    self.unix_epoch_us + self.now.since(self.boot).as_micros() as u64
                } else {
                    0
                },
                time_boot_ms: t_ms,
            }),
            42 => MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
                seq: self.mission_current,
            }),
            193 if self.flavour == Flavour::ArduPilot => {
                let ok = self.position_estimate();
                let var = |good: f32| if ok { good } else { 1.0 };
                MavMessage::EKF_STATUS_REPORT(EKF_STATUS_REPORT_DATA {
                    velocity_variance: var(0.05),
                    pos_horiz_variance: var(0.02),
                    pos_vert_variance: 0.03,
                    compass_variance: 0.02,
                    terrain_alt_variance: 0.0,
                    flags: EkfStatusFlags::from_bits_truncate(self.estimator_flags()),
                })
            }
            230 if self.flavour == Flavour::Px4 => {
                let ok = self.position_estimate();
                MavMessage::ESTIMATOR_STATUS(ESTIMATOR_STATUS_DATA {
                    time_usec: self.now.since(self.boot).as_micros() as u64,
                    vel_ratio: 0.1,
                    pos_horiz_ratio: if ok { 0.1 } else { 0.0 },
                    pos_vert_ratio: 0.1,
                    mag_ratio: 0.1,
                    hagl_ratio: 0.0,
                    tas_ratio: 0.0,
                    pos_horiz_accuracy: if ok {
                        self.model.gps.eph_m() as f32
                    } else {
                        f32::MAX
                    },
                    pos_vert_accuracy: (self.model.gps.eph_m() * 1.5) as f32,
                    flags: EstimatorStatusFlags::from_bits_truncate(self.estimator_flags()),
                })
            }
            74 => MavMessage::VFR_HUD(VFR_HUD_DATA {
                airspeed: self.model.airspeed() as f32,
                groundspeed: self.model.groundspeed() as f32,
                alt: (self.home.alt_amsl_m + meas[2]) as f32,
                climb: v[2] as f32,
                heading: (self.model.yaw.to_degrees().round() as i16).rem_euclid(360),
                throttle: if self.armed { 50 } else { 0 },
            }),
            _ => return None,
        })
    }
}
