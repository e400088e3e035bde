//! The MAVLink link to the flight controller as a sans-IO protocol core (quinn-proto style):
//! feed it received messages with [`AutopilotLink::handle_message`] and time with
//! [`AutopilotLink::handle_timeout`]; drain [`AutopilotLink::poll_transmit`],
//! [`AutopilotLink::poll_event`] and [`AutopilotLink::poll_timeout`].
//!
//! - Identifies itself as an onboard computer (MAV_TYPE_ONBOARD_CONTROLLER) with a 1 Hz HEARTBEAT.
//! - Detects PX4 vs ArduPilot from the vehicle's HEARTBEAT and uses each one's modes:
//!   ArduPilot GUIDED for targets and for holding (never LOITER to pause: it does not hold
//!   altitude on its own); PX4 OFFBOARD with a setpoint stream above 2 Hz, started before the
//!   mode switch as PX4 requires.
//! - Requests telemetry rates with MAV_CMD_SET_MESSAGE_INTERVAL.
//! - Command protocol like MAVSDK: one COMMAND_LONG in flight, COMMAND_ACK matched by command
//!   id, retries with `confirmation` incremented, IN_PROGRESS extends the wait, timeouts.
//! - Mission upload (MISSION_COUNT / MISSION_REQUEST_INT / MISSION_ITEM_INT / MISSION_ACK).
//! - Link loss: no vehicle HEARTBEAT within the timeout.
//!
//! Flight commands are accepted only as [`ApprovedCommand`]s (principle 3). The `mavlink`
//! crate's types stay at this edge; the rest of the agent sees [`AutopilotEvent`]s.

// MAV_FRAME_GLOBAL_RELATIVE_ALT_INT is "superseded" but still what PX4 and ArduPilot document
// for SET_POSITION_TARGET_GLOBAL_INT; MISSION_REQUEST is still sent by older autopilots.
#![allow(deprecated)]

use crate::field_error::FieldError;
use crate::safety::{Approved, ApprovedCommand, ApprovedMission, FailsafeAction};
use crate::vehicle_state::{
    Attitude, EstimatorFlags, EstimatorSource, Flavour, FlightMode, LandedState, SensorBits,
    TelemetryUpdate,
};
use cairn_proto::{GeoPoint, GpsFix, MissionTime};
use mavlink::dialects::ardupilotmega::{
    COMMAND_LONG_DATA, GpsFixType, HEARTBEAT_DATA, MISSION_COUNT_DATA, MISSION_ITEM_INT_DATA,
    MavAutopilot, MavCmd, MavFrame, MavLandedState, MavMessage, MavMissionResult, MavModeFlag,
    MavResult, MavState, MavType, PositionTargetTypemask, SET_POSITION_TARGET_GLOBAL_INT_DATA,
};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::time::Duration;

/// `[autopilot]`: the MAVLink link to the flight controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AutopilotConfig {
    /// Connection: `udpin:0.0.0.0:14540`, `udpout:host:port`, `tcp:host:port` (client; also
    /// `tcpout:`), `tcpin:addr:port`, or `serial:/dev/ttyTHS1:921600`.
    pub url: String,
    /// Expected firmware; `None` detects it from the HEARTBEAT `autopilot` field.
    pub flavour: Option<Flavour>,
    /// Our MAVLink system id (normally the vehicle's).
    pub system_id: u8,
    /// Our component id (191 = MAV_COMP_ID_ONBOARD_COMPUTER).
    pub component_id: u8,
    /// The link is lost after this long without a vehicle HEARTBEAT, s, in [0.1, 3600].
    pub heartbeat_timeout_s: f64,
    /// Requested rate for position, attitude, battery and GPS messages, Hz, in [0.1, 1000].
    pub telemetry_rate_hz: f64,
    /// Time to wait for COMMAND_ACK before a retry, s (MAVSDK: 0.5 s), in [0.01, 600].
    pub command_timeout_s: f64,
    /// Retries after the first try (MAVSDK: 3).
    pub command_retries: u32,
    /// PX4 OFFBOARD setpoint stream rate, Hz (PX4 requires > 2 Hz), at most 1000.
    pub setpoint_rate_hz: f64,
    /// What to command when the flight-controller link comes back after a loss.
    pub on_link_regained: FailsafeAction,
    /// An envelope approval older than this is refused (approve again), s; unset = one
    /// telemetry interval (`1 / telemetry_rate_hz`), the age of the state it was checked on.
    /// In [0.01, 3600].
    pub approval_max_age_s: Option<f64>,
    /// `[autopilot.signing]`: MAVLink 2 signing of this link (off unless `key_file` is set).
    pub signing: crate::signing::SigningConfig,
}

impl AutopilotConfig {
    /// [`AutopilotConfig::approval_max_age_s`], or one telemetry interval.
    pub fn approval_max_age(&self) -> std::time::Duration {
        match self.approval_max_age_s {
            Some(s) => cairn_proto::time::secs(s),
            None => cairn_proto::time::period(self.telemetry_rate_hz),
        }
    }
}

impl Default for AutopilotConfig {
    fn default() -> Self {
        Self {
            url: "udpin:0.0.0.0:14540".into(),
            flavour: None,
            system_id: 1,
            component_id: 191,
            heartbeat_timeout_s: 3.0,
            telemetry_rate_hz: 10.0,
            command_timeout_s: 1.0,
            command_retries: 3,
            setpoint_rate_hz: 5.0,
            on_link_regained: FailsafeAction::Hold,
            approval_max_age_s: None,
            signing: Default::default(),
        }
    }
}

impl AutopilotConfig {
    /// Checks every field; `prefix` is prepended to field names (e.g. `autopilot`). Returns
    /// the offending field and why.
    pub fn validate(&self, prefix: &str) -> Result<(), FieldError> {
        let f = |name: &str| format!("{prefix}.{name}");
        mavlink_address(&self.url).map_err(|r| FieldError::new(f("url"), r.to_string()))?;
        if self.system_id == 0 {
            return Err(FieldError::new(f("system_id"), "0 is the broadcast id"));
        }
        if self.component_id == 0 {
            return Err(FieldError::new(f("component_id"), "0 is the broadcast id"));
        }
        self.signing.validate(&f("signing"))?;
        if !(self.setpoint_rate_hz.is_finite() && self.setpoint_rate_hz > 2.0) {
            return Err(FieldError::new(
                f("setpoint_rate_hz"),
                format!(
                    "{} must be above 2 Hz (PX4 OFFBOARD)",
                    self.setpoint_rate_hz
                ),
            ));
        }
        // Each of these becomes a `Duration` (issue 18: 1e300 s passed and panicked there).
        let mut ranges = vec![
            (
                "heartbeat_timeout_s",
                self.heartbeat_timeout_s,
                0.1,
                3600.0,
                "s",
            ),
            (
                "telemetry_rate_hz",
                self.telemetry_rate_hz,
                0.1,
                1000.0,
                "Hz",
            ),
            (
                "command_timeout_s",
                self.command_timeout_s,
                0.01,
                600.0,
                "s",
            ),
            ("setpoint_rate_hz", self.setpoint_rate_hz, 2.0, 1000.0, "Hz"),
        ];
        if let Some(age) = self.approval_max_age_s {
            ranges.push(("approval_max_age_s", age, 0.01, 3600.0, "s"));
        }
        for (name, v, lo, hi, unit) in ranges {
            cairn_proto::time::check_range(v, lo, hi, unit)
                .map_err(|r| FieldError::new(f(name), r.to_string()))?;
        }
        Ok(())
    }
}

/// Why a string is not a MAVLink connection address ([`mavlink_address`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AddressError {
    #[error("`{url}` has no scheme (udpin:, udpout:, tcp:, tcpin:, serial:)")]
    NoScheme { url: String },
    #[error("unknown scheme `{scheme}:` (udpin:, udpout:, tcp:, tcpin:, serial:)")]
    UnknownScheme { scheme: String },
    #[error("`{url}` needs HOST:PORT (or DEVICE:BAUD)")]
    NoPort { url: String },
    #[error("`{url}` needs HOST:PORT (or DEVICE:BAUD) with a numeric port")]
    BadPort { url: String },
}

/// Normalises a connection string to the `mavlink` crate's form (`tcp:` means `tcpout:`),
/// or says why it is not one.
pub fn mavlink_address(url: &str) -> Result<String, AddressError> {
    let (scheme, rest) = url.split_once(':').ok_or_else(|| AddressError::NoScheme {
        url: url.to_owned(),
    })?;
    let scheme = match scheme {
        "tcp" | "tcpout" => "tcpout",
        "tcpin" | "udpin" | "udpout" | "udpbcast" | "serial" => scheme,
        other => {
            return Err(AddressError::UnknownScheme {
                scheme: other.to_owned(),
            });
        }
    };
    let (host, port) = rest.rsplit_once(':').ok_or_else(|| AddressError::NoPort {
        url: url.to_owned(),
    })?;
    if host.is_empty() || port.parse::<u32>().is_err() {
        return Err(AddressError::BadPort {
            url: url.to_owned(),
        });
    }
    Ok(format!("{scheme}:{rest}"))
}

/// Why an approved command could not be sent to the flight controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ExecuteError {
    #[error("no vehicle HEARTBEAT yet: flavour unknown")]
    NoHeartbeat,
    #[error("flight-controller link is down")]
    LinkDown,
    #[error("PX4 takeoff needs HOME_POSITION")]
    NoHome,
    /// The approval is older than `[autopilot] approval_max_age_s`: the envelope's check no
    /// longer holds; approve again.
    #[error("approval is {age_ms} ms old (at most {ttl_ms} ms): approve again")]
    Stale { age_ms: u64, ttl_ms: u64 },
}

/// Why a mission upload did not start ([`AutopilotLink::upload_mission`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum UploadError {
    #[error("flight-controller link is down")]
    LinkDown,
    #[error("a mission upload is already in progress")]
    InProgress,
    /// More waypoints than the mission protocol counts (u16).
    #[error("too many mission items")]
    TooManyItems,
}

/// ArduPilot Copter custom modes.
pub mod ardupilot_mode {
    pub const STABILIZE: u32 = 0;
    pub const AUTO: u32 = 3;
    pub const GUIDED: u32 = 4;
    pub const LOITER: u32 = 5;
    pub const RTL: u32 = 6;
    pub const LAND: u32 = 9;
}

/// PX4 main and AUTO sub modes (custom_mode = main << 16 | sub << 24).
pub mod px4_mode {
    pub const MAIN_MANUAL: u8 = 1;
    pub const MAIN_POSCTL: u8 = 3;
    pub const MAIN_AUTO: u8 = 4;
    pub const MAIN_OFFBOARD: u8 = 6;
    pub const AUTO_TAKEOFF: u8 = 2;
    pub const AUTO_LOITER: u8 = 3;
    pub const AUTO_MISSION: u8 = 4;
    pub const AUTO_RTL: u8 = 5;
    pub const AUTO_LAND: u8 = 6;
    pub fn custom(main: u8, sub: u8) -> u32 {
        (u32::from(main) << 16) | (u32::from(sub) << 24)
    }
}

/// Decodes a HEARTBEAT custom mode for the flavour.
pub fn decode_mode(flavour: Flavour, custom_mode: u32) -> FlightMode {
    match flavour {
        Flavour::ArduPilot => match custom_mode {
            ardupilot_mode::GUIDED => FlightMode::Guided,
            ardupilot_mode::LOITER => FlightMode::Loiter,
            ardupilot_mode::RTL => FlightMode::Rtl,
            ardupilot_mode::LAND => FlightMode::Land,
            ardupilot_mode::AUTO => FlightMode::Mission,
            ardupilot_mode::STABILIZE => FlightMode::Manual,
            m => FlightMode::Other(m),
        },
        Flavour::Px4 => {
            let main = ((custom_mode >> 16) & 0xff) as u8;
            let sub = ((custom_mode >> 24) & 0xff) as u8;
            match (main, sub) {
                (px4_mode::MAIN_OFFBOARD, _) => FlightMode::Offboard,
                (px4_mode::MAIN_AUTO, px4_mode::AUTO_LOITER) => FlightMode::Hold,
                (px4_mode::MAIN_AUTO, px4_mode::AUTO_TAKEOFF) => FlightMode::Takeoff,
                (px4_mode::MAIN_AUTO, px4_mode::AUTO_MISSION) => FlightMode::Mission,
                (px4_mode::MAIN_AUTO, px4_mode::AUTO_RTL) => FlightMode::Rtl,
                (px4_mode::MAIN_AUTO, px4_mode::AUTO_LAND) => FlightMode::Land,
                (px4_mode::MAIN_MANUAL | px4_mode::MAIN_POSCTL, _) => FlightMode::Manual,
                _ => FlightMode::Other(custom_mode),
            }
        }
    }
}

/// What the link reports to the agent.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum AutopilotEvent {
    Telemetry(TelemetryUpdate),
    /// The vehicle's HEARTBEAT was (re)gained.
    LinkUp {
        flavour: Flavour,
        system_id: u8,
    },
    /// No HEARTBEAT for the configured timeout.
    LinkLost {
        silent_s: f64,
    },
    /// A command finished: accepted, refused by the vehicle, or timed out after retries.
    CommandDone {
        command: String,
        ok: bool,
        detail: String,
    },
    /// Mission upload finished with the item count or the reason it failed.
    MissionUpload {
        ok: bool,
        detail: String,
    },
    /// An inbound message that was not accepted, and why (logged, never acted on).
    Rejected {
        message: String,
        reason: String,
    },
    StatusText {
        severity: String,
        text: String,
    },
}

#[derive(Debug, Clone)]
struct Command {
    cmd: MavCmd,
    params: [f32; 7],
    label: String,
}

#[derive(Debug, Clone)]
struct InFlight {
    command: Command,
    attempts: u32,
    deadline: MissionTime,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Setpoint {
    lat_e7: i32,
    lon_e7: i32,
    alt_rel_m: f32,
}

#[derive(Debug, Clone)]
struct Upload {
    items: Vec<GeoPoint>,
    deadline: MissionTime,
    attempts: u32,
    last_sent: Option<u16>,
}

/// Telemetry the agent asks for with SET_MESSAGE_INTERVAL: GLOBAL_POSITION_INT, ATTITUDE,
/// SYS_STATUS, GPS_RAW_INT, EXTENDED_SYS_STATE, HOME_POSITION, SYSTEM_TIME (the flight
/// controller's clock) at the slow rate, and the estimator's report (EKF_STATUS_REPORT on
/// ArduPilot, ESTIMATOR_STATUS on PX4), also slow.
const STREAMED: [(u32, bool); 7] = [
    (33, true),
    (30, true),
    (1, false),
    (24, false),
    (245, false),
    (242, false),
    (2, false),
];

/// The message id of the flavour's estimator report.
fn estimator_msg_id(flavour: Flavour) -> u32 {
    match flavour {
        Flavour::ArduPilot => 193,
        Flavour::Px4 => 230,
    }
}

/// The flight controller's boot clock in a message that carries it: SYSTEM_TIME, and the
/// `time_boot_ms` of ATTITUDE and GLOBAL_POSITION_INT.
pub fn fc_boot_ms(msg: &MavMessage) -> Option<u32> {
    match msg {
        MavMessage::SYSTEM_TIME(t) => Some(t.time_boot_ms),
        MavMessage::ATTITUDE(a) => Some(a.time_boot_ms),
        MavMessage::GLOBAL_POSITION_INT(p) => Some(p.time_boot_ms),
        _ => None,
    }
}

/// The sans-IO MAVLink protocol core.
#[derive(Debug)]
pub struct AutopilotLink {
    cfg: AutopilotConfig,
    target: Option<u8>,
    flavour: Option<Flavour>,
    mode: Option<FlightMode>,
    last_heartbeat_rx: Option<MissionTime>,
    link_up: bool,
    next_heartbeat_tx: MissionTime,
    queue: VecDeque<Command>,
    in_flight: Option<InFlight>,
    setpoint: Option<Setpoint>,
    next_setpoint_tx: MissionTime,
    /// PX4: switch to OFFBOARD at this time (after the stream has started).
    offboard_switch_at: Option<MissionTime>,
    speed_m_s: Option<f32>,
    home_amsl_m: Option<f64>,
    upload: Option<Upload>,
    tx: VecDeque<MavMessage>,
    events: VecDeque<AutopilotEvent>,
}

/// `d` seconds, never panicking (the config's ranges keep every `d` here small).
fn ms(d: f64) -> Duration {
    cairn_proto::time::secs(d)
}

impl AutopilotLink {
    pub fn new(cfg: AutopilotConfig) -> Self {
        let flavour = cfg.flavour;
        Self {
            cfg,
            target: None,
            flavour,
            mode: None,
            last_heartbeat_rx: None,
            link_up: false,
            next_heartbeat_tx: MissionTime::ZERO,
            queue: VecDeque::new(),
            in_flight: None,
            setpoint: None,
            next_setpoint_tx: MissionTime::ZERO,
            offboard_switch_at: None,
            speed_m_s: None,
            home_amsl_m: None,
            upload: None,
            tx: VecDeque::new(),
            events: VecDeque::new(),
        }
    }

    pub fn flavour(&self) -> Option<Flavour> {
        self.flavour
    }
    pub fn link_up(&self) -> bool {
        self.link_up
    }
    /// The vehicle's system id once a HEARTBEAT locked it.
    pub fn target_system(&self) -> Option<u8> {
        self.target
    }
    pub fn poll_transmit(&mut self) -> Option<MavMessage> {
        self.tx.pop_front()
    }
    pub fn poll_event(&mut self) -> Option<AutopilotEvent> {
        self.events.pop_front()
    }
    /// Whether the setpoint stream is running (PX4 OFFBOARD / ArduPilot GUIDED targets).
    pub fn streaming(&self) -> bool {
        self.setpoint.is_some()
    }

    /// The next time [`Self::handle_timeout`] must run.
    pub fn poll_timeout(&self) -> MissionTime {
        let mut t = self.next_heartbeat_tx;
        if let Some(f) = &self.in_flight {
            t = t.min(f.deadline);
        }
        if self.setpoint.is_some() {
            t = t.min(self.next_setpoint_tx);
        }
        if let Some(s) = self.offboard_switch_at {
            t = t.min(s);
        }
        if let Some(u) = &self.upload {
            t = t.min(u.deadline);
        }
        if let (true, Some(last)) = (self.link_up, self.last_heartbeat_rx) {
            t = t.min(last + ms(self.cfg.heartbeat_timeout_s));
        }
        t
    }

    fn reject(&mut self, message: &str, reason: impl Into<String>) {
        self.events.push_back(AutopilotEvent::Rejected {
            message: message.to_owned(),
            reason: reason.into(),
        });
    }

    fn target_ids(&self) -> (u8, u8) {
        (self.target.unwrap_or(1), 1)
    }

    /// One message from the flight-controller link, from `system_id`/`component_id`.
    pub fn handle_message(
        &mut self,
        system_id: u32,
        component_id: u8,
        msg: &MavMessage,
        now: MissionTime,
    ) {
        let name = message_name(msg);
        let Ok(sys) = u8::try_from(system_id) else {
            self.reject(&name, format!("system id {system_id} is out of range"));
            return;
        };
        if let MavMessage::HEARTBEAT(hb) = msg {
            self.handle_heartbeat(sys, component_id, hb, now);
            return;
        }
        match self.target {
            None => {
                self.reject(&name, "no vehicle HEARTBEAT yet");
                return;
            }
            Some(t) if t != sys => {
                self.reject(&name, format!("from system {sys}, not our vehicle {t}"));
                return;
            }
            _ => {}
        }
        match msg {
            MavMessage::GLOBAL_POSITION_INT(p) => {
                let (lat, lon) = (f64::from(p.lat) * 1e-7, f64::from(p.lon) * 1e-7);
                let point = GeoPoint::new(
                    lat,
                    lon,
                    f64::from(p.alt) * 1e-3,
                    f64::from(p.relative_alt) * 1e-3,
                );
                if !point.latlon().is_valid() || (p.lat == 0 && p.lon == 0) {
                    self.reject(&name, format!("invalid position {lat}, {lon}"));
                    return;
                }
                let v = [
                    f64::from(p.vx) * 0.01,
                    f64::from(p.vy) * 0.01,
                    f64::from(p.vz) * 0.01,
                ];
                let heading = if p.hdg == u16::MAX {
                    0.0
                } else {
                    f64::from(p.hdg) * 0.01
                };
                self.events
                    .push_back(AutopilotEvent::Telemetry(TelemetryUpdate::Position {
                        position: point,
                        velocity_ned_m_s: v,
                        heading_deg: heading,
                    }));
            }
            MavMessage::ATTITUDE(a) => {
                if !(a.roll.is_finite() && a.pitch.is_finite() && a.yaw.is_finite()) {
                    self.reject(&name, "non-finite attitude");
                    return;
                }
                self.events
                    .push_back(AutopilotEvent::Telemetry(TelemetryUpdate::Attitude(
                        Attitude {
                            roll: f64::from(a.roll),
                            pitch: f64::from(a.pitch),
                            yaw: f64::from(a.yaw),
                        },
                    )));
            }
            MavMessage::SYS_STATUS(s) => {
                let pct = (s.battery_remaining >= 0).then(|| f64::from(s.battery_remaining));
                let volt =
                    (s.voltage_battery != u16::MAX).then(|| f64::from(s.voltage_battery) * 1e-3);
                self.events
                    .push_back(AutopilotEvent::Telemetry(TelemetryUpdate::Battery {
                        remaining_pct: pct,
                        voltage_v: volt,
                    }));
                self.events
                    .push_back(AutopilotEvent::Telemetry(TelemetryUpdate::Sensors(
                        SensorBits {
                            present: s.onboard_control_sensors_present.bits(),
                            enabled: s.onboard_control_sensors_enabled.bits(),
                            health: s.onboard_control_sensors_health.bits(),
                        },
                    )));
            }
            MavMessage::EKF_STATUS_REPORT(e) => {
                self.events
                    .push_back(AutopilotEvent::Telemetry(TelemetryUpdate::Estimator(
                        EstimatorFlags::decode(EstimatorSource::EkfStatusReport, e.flags.bits()),
                    )));
            }
            MavMessage::ESTIMATOR_STATUS(e) => {
                self.events
                    .push_back(AutopilotEvent::Telemetry(TelemetryUpdate::Estimator(
                        EstimatorFlags::decode(EstimatorSource::EstimatorStatus, e.flags.bits()),
                    )));
            }
            MavMessage::SYSTEM_TIME(t) => {
                self.events
                    .push_back(AutopilotEvent::Telemetry(TelemetryUpdate::FcTime {
                        boot_ms: t.time_boot_ms,
                    }));
            }
            MavMessage::BATTERY_STATUS(b) => {
                let pct = (b.battery_remaining >= 0).then(|| f64::from(b.battery_remaining));
                self.events
                    .push_back(AutopilotEvent::Telemetry(TelemetryUpdate::Battery {
                        remaining_pct: pct,
                        voltage_v: None,
                    }));
            }
            MavMessage::GPS_RAW_INT(g) => {
                let fix = match g.fix_type {
                    GpsFixType::GPS_FIX_TYPE_2D_FIX => GpsFix::Fix2d,
                    GpsFixType::GPS_FIX_TYPE_3D_FIX
                    | GpsFixType::GPS_FIX_TYPE_DGPS
                    | GpsFixType::GPS_FIX_TYPE_STATIC => GpsFix::Fix3d,
                    GpsFixType::GPS_FIX_TYPE_RTK_FLOAT | GpsFixType::GPS_FIX_TYPE_RTK_FIXED => {
                        GpsFix::Rtk
                    }
                    _ => GpsFix::NoFix,
                };
                self.events
                    .push_back(AutopilotEvent::Telemetry(TelemetryUpdate::Gps {
                        fix,
                        satellites: g.satellites_visible,
                    }));
            }
            MavMessage::HOME_POSITION(h) => {
                let (lat, lon) = (f64::from(h.latitude) * 1e-7, f64::from(h.longitude) * 1e-7);
                let home = GeoPoint::new(lat, lon, f64::from(h.altitude) * 1e-3, 0.0);
                if !home.latlon().is_valid() || (h.latitude == 0 && h.longitude == 0) {
                    self.reject(&name, format!("invalid home {lat}, {lon}"));
                    return;
                }
                self.home_amsl_m = Some(home.alt_amsl_m);
                self.events
                    .push_back(AutopilotEvent::Telemetry(TelemetryUpdate::Home(home)));
            }
            MavMessage::EXTENDED_SYS_STATE(e) => {
                let l = match e.landed_state {
                    MavLandedState::MAV_LANDED_STATE_ON_GROUND => LandedState::OnGround,
                    MavLandedState::MAV_LANDED_STATE_IN_AIR => LandedState::InAir,
                    MavLandedState::MAV_LANDED_STATE_TAKEOFF => LandedState::Takeoff,
                    MavLandedState::MAV_LANDED_STATE_LANDING => LandedState::Landing,
                    _ => LandedState::Unknown,
                };
                self.events
                    .push_back(AutopilotEvent::Telemetry(TelemetryUpdate::Landed(l)));
            }
            MavMessage::COMMAND_ACK(ack) => self.handle_ack(ack.command, ack.result, now),
            MavMessage::MISSION_REQUEST_INT(r) => self.handle_mission_request(r.seq, now),
            MavMessage::MISSION_REQUEST(r) => self.handle_mission_request(r.seq, now),
            MavMessage::MISSION_ACK(a) => match self.upload.take() {
                Some(u) => {
                    let ok = a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED;
                    let detail = if ok {
                        format!("{} items", u.items.len())
                    } else {
                        format!("{:?}", a.mavtype)
                    };
                    self.events
                        .push_back(AutopilotEvent::MissionUpload { ok, detail });
                }
                None => self.reject(&name, "no mission upload in progress"),
            },
            MavMessage::STATUSTEXT(s) => {
                let text = String::from_utf8_lossy(s.text.as_ref())
                    .trim_end_matches('\0')
                    .to_string();
                self.events.push_back(AutopilotEvent::StatusText {
                    severity: format!("{:?}", s.severity),
                    text,
                });
            }
            MavMessage::COMMAND_LONG(_)
            | MavMessage::COMMAND_INT(_)
            | MavMessage::SET_POSITION_TARGET_GLOBAL_INT(_)
            | MavMessage::SET_MODE(_) => {
                self.reject(
                    &name,
                    "the onboard computer accepts no commands over MAVLink",
                );
            }
            _ => {} // Other telemetry (VFR_HUD, RC_CHANNELS, ...) is not used.
        }
    }

    fn handle_heartbeat(&mut self, sys: u8, comp: u8, hb: &HEARTBEAT_DATA, now: MissionTime) {
        if matches!(
            hb.mavtype,
            MavType::MAV_TYPE_GCS | MavType::MAV_TYPE_ONBOARD_CONTROLLER
        ) || hb.autopilot == MavAutopilot::MAV_AUTOPILOT_INVALID
        {
            return; // another GCS or companion on the link: not a vehicle
        }
        let detected = match hb.autopilot {
            MavAutopilot::MAV_AUTOPILOT_PX4 => Flavour::Px4,
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => Flavour::ArduPilot,
            other => {
                self.reject(
                    "HEARTBEAT",
                    format!("autopilot {other:?} is neither PX4 nor ArduPilot"),
                );
                return;
            }
        };
        if let Some(expected) = self.cfg.flavour
            && expected != detected
        {
            self.reject(
                "HEARTBEAT",
                format!("vehicle runs {detected:?}, config expects {expected:?}"),
            );
            return;
        }
        match self.target {
            Some(t) if t != sys => {
                self.reject(
                    "HEARTBEAT",
                    format!("from system {sys}, not our vehicle {t}"),
                );
                return;
            }
            _ => {}
        }
        if comp != 1 {
            // Autopilot HEARTBEATs come from MAV_COMP_ID_AUTOPILOT1.
            self.reject(
                "HEARTBEAT",
                format!("vehicle heartbeat from component {comp}, expected 1"),
            );
            return;
        }
        self.target = Some(sys);
        self.flavour = Some(detected);
        let mode = decode_mode(detected, hb.custom_mode);
        self.mode = Some(mode);
        self.last_heartbeat_rx = Some(now);
        let armed = hb
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
        if !self.link_up {
            self.link_up = true;
            self.events.push_back(AutopilotEvent::LinkUp {
                flavour: detected,
                system_id: sys,
            });
            self.request_telemetry();
            self.send_next_command(now);
        }
        self.events
            .push_back(AutopilotEvent::Telemetry(TelemetryUpdate::Heartbeat {
                flavour: detected,
                mode,
                armed,
            }));
    }

    fn request_telemetry(&mut self) {
        let fast = 1e6 / self.cfg.telemetry_rate_hz;
        let estimator = self.flavour.map(|f| (estimator_msg_id(f), false));
        for (id, is_fast) in STREAMED.into_iter().chain(estimator) {
            let interval = if is_fast {
                fast
            } else {
                1e6 / self.cfg.telemetry_rate_hz.min(2.0)
            };
            self.queue.push_back(Command {
                cmd: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                params: [id as f32, interval as f32, 0.0, 0.0, 0.0, 0.0, 0.0],
                label: format!("set_message_interval({id})"),
            });
        }
        self.queue.push_back(Command {
            cmd: MavCmd::MAV_CMD_REQUEST_MESSAGE,
            params: [242.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            label: "request_message(HOME_POSITION)".into(),
        });
    }

    fn handle_ack(&mut self, cmd: MavCmd, result: MavResult, now: MissionTime) {
        let Some(f) = self.in_flight.as_mut().filter(|f| f.command.cmd == cmd) else {
            self.reject(
                "COMMAND_ACK",
                format!("unsolicited ack for {cmd:?} ({result:?})"),
            );
            return;
        };
        match result {
            MavResult::MAV_RESULT_IN_PROGRESS => {
                f.deadline = now + ms(self.cfg.command_timeout_s * 3.0);
            }
            MavResult::MAV_RESULT_ACCEPTED => {
                if let Some(f) = self.in_flight.take() {
                    self.events.push_back(AutopilotEvent::CommandDone {
                        command: f.command.label,
                        ok: true,
                        detail: "accepted".into(),
                    });
                }
                self.send_next_command(now);
            }
            other => {
                if let Some(f) = self.in_flight.take() {
                    self.events.push_back(AutopilotEvent::CommandDone {
                        command: f.command.label,
                        ok: false,
                        detail: format!("{other:?}"),
                    });
                }
                self.send_next_command(now);
            }
        }
    }

    fn command_long(&self, c: &Command, confirmation: u8) -> MavMessage {
        let (ts, tc) = self.target_ids();
        let p = c.params;
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command: c.cmd,
            target_system: ts,
            target_component: tc,
            confirmation,
        })
    }

    fn send_next_command(&mut self, now: MissionTime) {
        if self.in_flight.is_some() || !self.link_up {
            return;
        }
        if let Some(c) = self.queue.pop_front() {
            self.tx.push_back(self.command_long(&c, 0));
            self.in_flight = Some(InFlight {
                command: c,
                attempts: 1,
                deadline: now + ms(self.cfg.command_timeout_s),
            });
        }
    }

    fn set_mode_command(&self, mode: FlightMode) -> Option<Command> {
        let flag = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32;
        let (p2, p3) = match (self.flavour?, mode) {
            (Flavour::ArduPilot, FlightMode::Guided) => (ardupilot_mode::GUIDED, 0),
            (Flavour::ArduPilot, FlightMode::Rtl) => (ardupilot_mode::RTL, 0),
            (Flavour::ArduPilot, FlightMode::Land) => (ardupilot_mode::LAND, 0),
            (Flavour::Px4, FlightMode::Offboard) => (u32::from(px4_mode::MAIN_OFFBOARD), 0),
            (Flavour::Px4, FlightMode::Hold) => {
                (u32::from(px4_mode::MAIN_AUTO), px4_mode::AUTO_LOITER)
            }
            (Flavour::Px4, FlightMode::Rtl) => (u32::from(px4_mode::MAIN_AUTO), px4_mode::AUTO_RTL),
            (Flavour::Px4, FlightMode::Land) => {
                (u32::from(px4_mode::MAIN_AUTO), px4_mode::AUTO_LAND)
            }
            _ => return None,
        };
        Some(Command {
            cmd: MavCmd::MAV_CMD_DO_SET_MODE,
            params: [flag, p2 as f32, f32::from(p3), 0.0, 0.0, 0.0, 0.0],
            label: format!("set_mode({})", mode.name()),
        })
    }

    /// Drops queued (not yet sent) flight commands: a new decision supersedes them.
    fn supersede(&mut self) {
        self.queue.retain(|c| {
            matches!(
                c.cmd,
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL | MavCmd::MAV_CMD_REQUEST_MESSAGE
            )
        });
        self.offboard_switch_at = None;
    }

    fn push(&mut self, c: Option<Command>) {
        if let Some(c) = c {
            self.queue.push_back(c);
        }
    }

    /// Carries out an envelope-approved command. Nothing else moves the vehicle.
    pub fn execute(
        &mut self,
        command: ApprovedCommand,
        now: MissionTime,
    ) -> Result<(), ExecuteError> {
        let age = now.since(command.approved_at());
        let max_age = self.cfg.approval_max_age();
        if age > max_age {
            return Err(ExecuteError::Stale {
                age_ms: age.as_millis() as u64,
                ttl_ms: max_age.as_millis() as u64,
            });
        }
        let Some(flavour) = self.flavour else {
            return Err(ExecuteError::NoHeartbeat);
        };
        if !self.link_up {
            return Err(ExecuteError::LinkDown);
        }
        self.supersede();
        match command.action() {
            Approved::Arm => {
                if flavour == Flavour::ArduPilot && self.mode != Some(FlightMode::Guided) {
                    self.push(self.set_mode_command(FlightMode::Guided));
                }
                self.push(Some(arm_command(true)));
            }
            Approved::Disarm => self.push(Some(arm_command(false))),
            Approved::Takeoff { alt_rel_m } => {
                self.setpoint = None;
                let param7 = match flavour {
                    Flavour::ArduPilot => {
                        if self.mode != Some(FlightMode::Guided) {
                            self.push(self.set_mode_command(FlightMode::Guided));
                        }
                        *alt_rel_m
                    }
                    // PX4 takes an AMSL altitude; NaN lat/lon means "here".
                    Flavour::Px4 => self.home_amsl_m.ok_or(ExecuteError::NoHome)? + alt_rel_m,
                };
                let nan = f32::NAN;
                let p = if flavour == Flavour::Px4 {
                    [0.0, 0.0, 0.0, nan, nan, nan, param7 as f32]
                } else {
                    [0.0, 0.0, 0.0, nan, 0.0, 0.0, param7 as f32]
                };
                self.queue.push_back(Command {
                    cmd: MavCmd::MAV_CMD_NAV_TAKEOFF,
                    params: p,
                    label: format!("takeoff({alt_rel_m:.1} m)"),
                });
            }
            Approved::Goto { target, speed_m_s } => {
                self.start_setpoints(target, now);
                let speed = *speed_m_s as f32;
                if self.speed_m_s != Some(speed) {
                    self.speed_m_s = Some(speed);
                    self.queue.push_back(Command {
                        cmd: MavCmd::MAV_CMD_DO_CHANGE_SPEED,
                        params: [1.0, speed, -1.0, 0.0, 0.0, 0.0, 0.0],
                        label: format!("change_speed({speed:.1} m/s)"),
                    });
                }
            }
            Approved::Hold { at } => self.start_setpoints(at, now),
            Approved::ReturnToLaunch => {
                self.setpoint = None;
                self.push(self.set_mode_command(FlightMode::Rtl));
            }
            Approved::Land => {
                self.setpoint = None;
                self.push(self.set_mode_command(FlightMode::Land));
            }
        }
        self.send_next_command(now);
        Ok(())
    }

    /// Points the setpoint stream at `p`; switches to GUIDED (ArduPilot) at once, or to
    /// OFFBOARD (PX4) once a few setpoints have gone out.
    fn start_setpoints(&mut self, p: &GeoPoint, now: MissionTime) {
        let was_streaming = self.setpoint.is_some();
        self.setpoint = Some(Setpoint {
            lat_e7: (p.lat * 1e7).round() as i32,
            lon_e7: (p.lon * 1e7).round() as i32,
            alt_rel_m: p.alt_rel_m as f32,
        });
        self.send_setpoint();
        self.next_setpoint_tx = now + ms(1.0 / self.cfg.setpoint_rate_hz);
        match self.flavour {
            Some(Flavour::ArduPilot) if self.mode != Some(FlightMode::Guided) => {
                self.push(self.set_mode_command(FlightMode::Guided))
            }
            Some(Flavour::Px4) if self.mode != Some(FlightMode::Offboard) => {
                let wait = if was_streaming {
                    0.0
                } else {
                    3.0 / self.cfg.setpoint_rate_hz
                };
                self.offboard_switch_at = Some(now + ms(wait));
            }
            _ => {}
        }
    }

    fn send_setpoint(&mut self) {
        let Some(s) = self.setpoint else { return };
        let (ts, tc) = self.target_ids();
        // Position only: ignore velocity, acceleration, yaw and yaw rate.
        let mask = PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE;
        self.tx
            .push_back(MavMessage::SET_POSITION_TARGET_GLOBAL_INT(
                SET_POSITION_TARGET_GLOBAL_INT_DATA {
                    time_boot_ms: 0,
                    lat_int: s.lat_e7,
                    lon_int: s.lon_e7,
                    alt: s.alt_rel_m,
                    type_mask: mask,
                    target_system: ts,
                    target_component: tc,
                    coordinate_frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    ..Default::default()
                },
            ));
    }

    /// Uploads an approved mission (waypoints, relative altitudes) with the mission protocol.
    pub fn upload_mission(
        &mut self,
        mission: &ApprovedMission,
        now: MissionTime,
    ) -> Result<(), UploadError> {
        if !self.link_up {
            return Err(UploadError::LinkDown);
        }
        if self.upload.is_some() {
            return Err(UploadError::InProgress);
        }
        let items = mission.waypoints().to_vec();
        let count = u16::try_from(items.len()).map_err(|_| UploadError::TooManyItems)?;
        let (ts, tc) = self.target_ids();
        self.tx
            .push_back(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                count,
                target_system: ts,
                target_component: tc,
            }));
        self.upload = Some(Upload {
            items,
            deadline: now + ms(self.cfg.command_timeout_s * 1.5),
            attempts: 1,
            last_sent: None,
        });
        Ok(())
    }

    fn mission_item(&self, items: &[GeoPoint], seq: u16) -> Option<MavMessage> {
        let p = items.get(usize::from(seq))?;
        let (ts, tc) = self.target_ids();
        Some(MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
            param1: 0.0,
            param2: 2.0,
            param3: 0.0,
            param4: f32::NAN,
            x: (p.lat * 1e7).round() as i32,
            y: (p.lon * 1e7).round() as i32,
            z: p.alt_rel_m as f32,
            seq,
            command: MavCmd::MAV_CMD_NAV_WAYPOINT,
            target_system: ts,
            target_component: tc,
            frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            current: u8::from(seq == 0),
            autocontinue: 1,
        }))
    }

    fn handle_mission_request(&mut self, seq: u16, now: MissionTime) {
        let Some(u) = self.upload.as_ref() else {
            self.reject("MISSION_REQUEST_INT", "no mission upload in progress");
            return;
        };
        let Some(item) = self.mission_item(&u.items, seq) else {
            let n = u.items.len();
            self.reject(
                "MISSION_REQUEST_INT",
                format!("item {seq} requested, mission has {n}"),
            );
            return;
        };
        self.tx.push_back(item);
        let timeout = ms(self.cfg.command_timeout_s * 1.5);
        if let Some(u) = self.upload.as_mut() {
            u.last_sent = Some(seq);
            u.deadline = now + timeout;
            u.attempts = 1;
        }
    }

    /// Time passed: heartbeats, setpoint stream, command retries, upload retries, link loss.
    pub fn handle_timeout(&mut self, now: MissionTime) {
        if now >= self.next_heartbeat_tx {
            self.tx.push_back(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }));
            self.next_heartbeat_tx = now + Duration::from_secs(1);
        }
        if let (true, Some(last)) = (self.link_up, self.last_heartbeat_rx)
            && now >= last + ms(self.cfg.heartbeat_timeout_s)
        {
            self.link_up = false;
            self.events.push_back(AutopilotEvent::LinkLost {
                silent_s: now.since(last).as_secs_f64(),
            });
            // Commands cannot complete without a link; the agent re-decides on LinkUp.
            if let Some(f) = self.in_flight.take() {
                self.events.push_back(AutopilotEvent::CommandDone {
                    command: f.command.label,
                    ok: false,
                    detail: "link lost".into(),
                });
            }
            self.queue.clear();
            self.setpoint = None;
            self.offboard_switch_at = None;
            self.speed_m_s = None;
        }
        if self.setpoint.is_some() && now >= self.next_setpoint_tx {
            self.send_setpoint();
            self.next_setpoint_tx = now + ms(1.0 / self.cfg.setpoint_rate_hz);
        }
        if let Some(at) = self.offboard_switch_at
            && now >= at
        {
            self.offboard_switch_at = None;
            if self.mode != Some(FlightMode::Offboard) {
                self.push(self.set_mode_command(FlightMode::Offboard));
            }
        }
        if let Some(f) = self.in_flight.as_ref()
            && now >= f.deadline
        {
            if f.attempts > self.cfg.command_retries {
                if let Some(f) = self.in_flight.take() {
                    let detail = format!("no COMMAND_ACK after {} tries", f.attempts);
                    self.events.push_back(AutopilotEvent::CommandDone {
                        command: f.command.label,
                        ok: false,
                        detail,
                    });
                }
            } else {
                let (c, attempts) = (f.command.clone(), f.attempts);
                self.tx
                    .push_back(self.command_long(&c, attempts.min(255) as u8));
                if let Some(f) = self.in_flight.as_mut() {
                    f.attempts += 1;
                    f.deadline = now + ms(self.cfg.command_timeout_s);
                }
            }
        }
        if let Some(u) = self.upload.as_ref()
            && now >= u.deadline
        {
            if u.attempts > self.cfg.command_retries {
                self.upload = None;
                self.events.push_back(AutopilotEvent::MissionUpload {
                    ok: false,
                    detail: "timed out".into(),
                });
            } else {
                let msg = match u.last_sent {
                    Some(seq) => self.mission_item(&u.items, seq),
                    None => {
                        let (ts, tc) = self.target_ids();
                        Some(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                            count: u.items.len() as u16,
                            target_system: ts,
                            target_component: tc,
                        }))
                    }
                };
                self.tx.extend(msg);
                let timeout = ms(self.cfg.command_timeout_s * 1.5);
                if let Some(u) = self.upload.as_mut() {
                    u.attempts += 1;
                    u.deadline = now + timeout;
                }
            }
        }
        self.send_next_command(now);
    }
}

fn arm_command(arm: bool) -> Command {
    Command {
        cmd: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        params: [if arm { 1.0 } else { 0.0 }, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        label: if arm { "arm".into() } else { "disarm".into() },
    }
}

/// The MAVLink name of a message, e.g. `GLOBAL_POSITION_INT`.
pub fn message_name(msg: &MavMessage) -> String {
    let s = format!("{msg:?}");
    s.split('(').next().unwrap_or("UNKNOWN").to_string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::safety::{SafetyConfig, SafetyEnvelope};
    use crate::vehicle_state::VehicleState;
    use mavlink::dialects::ardupilotmega::{
        COMMAND_ACK_DATA, GLOBAL_POSITION_INT_DATA, MISSION_ACK_DATA, MISSION_REQUEST_INT_DATA,
    };

    const HOME: GeoPoint = GeoPoint::new(47.3977, 8.5456, 488.0, 0.0);

    fn t(ms: u64) -> MissionTime {
        MissionTime::from_millis(ms)
    }
    fn heartbeat(autopilot: MavAutopilot, custom_mode: u32, armed: bool) -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode,
            mavtype: MavType::MAV_TYPE_HEXAROTOR,
            autopilot,
            base_mode: if armed {
                MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                    | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            } else {
                MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            },
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
    }
    fn ack(cmd: MavCmd, result: MavResult) -> MavMessage {
        MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: cmd,
            result,
        })
    }
    fn drain(l: &mut AutopilotLink) -> Vec<MavMessage> {
        std::iter::from_fn(|| l.poll_transmit()).collect()
    }
    fn events(l: &mut AutopilotLink) -> Vec<AutopilotEvent> {
        std::iter::from_fn(|| l.poll_event()).collect()
    }
    /// Acks every queued housekeeping command so the queue is empty.
    fn settle(l: &mut AutopilotLink, now: MissionTime) {
        for _ in 0..20 {
            for m in drain(l) {
                if let MavMessage::COMMAND_LONG(c) = m {
                    l.handle_message(1, 1, &ack(c.command, MavResult::MAV_RESULT_ACCEPTED), now);
                }
            }
        }
        events(l);
    }
    fn envelope() -> SafetyEnvelope {
        SafetyEnvelope::new(SafetyConfig::default(), HOME)
    }
    fn flying_state() -> VehicleState {
        VehicleState {
            position: Some(GeoPoint::new(
                HOME.lat,
                HOME.lon,
                HOME.alt_amsl_m + 20.0,
                20.0,
            )),
            ..VehicleState::default()
        }
    }

    #[test]
    fn the_autopilot_signing_table_parses_and_unknown_fields_are_refused() {
        let a: AutopilotConfig = toml::from_str(
            "url = \"udpin:0.0.0.0:14540\"\n[signing]\nkey_file = \"/etc/cairn/fc.key\"\nlink_id = 3\n",
        )
        .unwrap();
        assert_eq!(
            a.signing.key_file,
            Some(std::path::PathBuf::from("/etc/cairn/fc.key"))
        );
        assert_eq!(a.signing.link_id, 3);
        assert!(a.validate("autopilot").is_ok());
        let e = toml::from_str::<AutopilotConfig>("[signing]\nkey = \"x\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown field `key`"), "{e}");
        let off = AutopilotConfig::default();
        assert_eq!(
            crate::signing::open(&off.signing, 400_000_000_000)
                .unwrap()
                .map(|_| ()),
            None
        );
    }

    #[test]
    fn detects_flavour_and_requests_rates_and_beats_as_onboard_computer() {
        let mut l = AutopilotLink::new(AutopilotConfig::default());
        l.handle_timeout(t(0));
        let first = drain(&mut l);
        assert!(
            matches!(&first[0], MavMessage::HEARTBEAT(h) if h.mavtype == MavType::MAV_TYPE_ONBOARD_CONTROLLER)
        );
        l.handle_message(
            1,
            1,
            &heartbeat(
                MavAutopilot::MAV_AUTOPILOT_PX4,
                px4_mode::custom(px4_mode::MAIN_AUTO, px4_mode::AUTO_LOITER),
                false,
            ),
            t(10),
        );
        let ev = events(&mut l);
        assert!(ev.contains(&AutopilotEvent::LinkUp {
            flavour: Flavour::Px4,
            system_id: 1
        }));
        assert!(ev.iter().any(|e| matches!(
            e,
            AutopilotEvent::Telemetry(TelemetryUpdate::Heartbeat {
                mode: FlightMode::Hold,
                armed: false,
                ..
            })
        )));
        // Rates are requested one command at a time, each waiting for its ACK.
        let mut requested = Vec::new();
        for _ in 0..10 {
            for m in drain(&mut l) {
                if let MavMessage::COMMAND_LONG(c) = m {
                    if c.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL {
                        requested.push((c.param1 as u32, c.param2));
                    }
                    l.handle_message(1, 1, &ack(c.command, MavResult::MAV_RESULT_ACCEPTED), t(20));
                }
            }
        }
        assert!(requested.contains(&(33, 100_000.0)), "{requested:?}");
        // SYSTEM_TIME (the clock) and PX4's ESTIMATOR_STATUS (readiness) at the slow rate.
        assert!(requested.contains(&(2, 500_000.0)), "{requested:?}");
        assert!(requested.contains(&(230, 500_000.0)), "{requested:?}");
        assert_eq!(requested.len(), 8);
    }

    #[test]
    fn ardupilot_holds_in_guided_never_loiter() {
        let mut l = AutopilotLink::new(AutopilotConfig::default());
        l.handle_message(
            1,
            1,
            &heartbeat(
                MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                ardupilot_mode::LOITER,
                true,
            ),
            t(0),
        );
        settle(&mut l, t(0));
        let env = envelope();
        let hold = env.approve_hold(flying_state().position.unwrap(), t(100));
        l.execute(hold, t(100)).unwrap();
        let out = drain(&mut l);
        assert!(out.iter().any(|m| matches!(m, MavMessage::SET_POSITION_TARGET_GLOBAL_INT(s) if s.coordinate_frame == MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT && (s.alt - 20.0).abs() < 1e-3)));
        let modes: Vec<f32> = out
            .iter()
            .filter_map(|m| match m {
                MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_DO_SET_MODE => {
                    Some(c.param2)
                }
                _ => None,
            })
            .collect();
        assert_eq!(modes, vec![ardupilot_mode::GUIDED as f32]);
    }

    #[test]
    fn px4_streams_setpoints_before_switching_to_offboard() {
        let cfg = AutopilotConfig {
            setpoint_rate_hz: 5.0,
            ..AutopilotConfig::default()
        };
        let mut l = AutopilotLink::new(cfg);
        l.handle_message(
            1,
            1,
            &heartbeat(
                MavAutopilot::MAV_AUTOPILOT_PX4,
                px4_mode::custom(px4_mode::MAIN_AUTO, px4_mode::AUTO_LOITER),
                true,
            ),
            t(0),
        );
        settle(&mut l, t(0));
        let env = envelope();
        let mut target = HOME;
        target.lat += 0.001;
        target.alt_rel_m = 30.0;
        let (cmd, _) = env
            .approve_goto(&flying_state(), &target, 6.0, t(0))
            .unwrap();
        l.execute(cmd, t(0)).unwrap();
        let mut setpoints_before_mode = 0;
        let mut mode_at = None;
        let mut n_setpoints = 0;
        for step in 0..20u64 {
            let now = t(step * 100);
            l.handle_timeout(now);
            for m in drain(&mut l) {
                match m {
                    MavMessage::SET_POSITION_TARGET_GLOBAL_INT(_) => {
                        n_setpoints += 1;
                        if mode_at.is_none() {
                            setpoints_before_mode += 1;
                        }
                    }
                    MavMessage::COMMAND_LONG(c) => {
                        if c.command == MavCmd::MAV_CMD_DO_SET_MODE {
                            assert_eq!(c.param2 as u8, px4_mode::MAIN_OFFBOARD);
                            mode_at = Some(now);
                        }
                        l.handle_message(
                            1,
                            1,
                            &ack(c.command, MavResult::MAV_RESULT_ACCEPTED),
                            now,
                        );
                    }
                    _ => {}
                }
            }
        }
        assert!(setpoints_before_mode >= 3, "{setpoints_before_mode}");
        assert!(mode_at.is_some());
        // 2 s at 5 Hz: ~10 setpoints, comfortably above PX4's 2 Hz.
        assert!((9..=12).contains(&n_setpoints), "{n_setpoints}");
    }

    #[test]
    fn commands_retry_with_confirmation_then_time_out() {
        let mut l = AutopilotLink::new(AutopilotConfig::default());
        l.handle_message(
            1,
            1,
            &heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4, 0, false),
            t(0),
        );
        settle(&mut l, t(0));
        let env = envelope();
        l.execute(env.approve_rtl(t(0)), t(0)).unwrap();
        let mut confirmations = Vec::new();
        for step in 0..60u64 {
            // keep the link alive
            l.handle_message(
                1,
                1,
                &heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4, 0, false),
                t(step * 100),
            );
            l.handle_timeout(t(step * 100));
            for m in drain(&mut l) {
                if let MavMessage::COMMAND_LONG(c) = m {
                    confirmations.push(c.confirmation);
                }
            }
        }
        assert_eq!(confirmations, vec![0, 1, 2, 3]);
        let ev = events(&mut l);
        assert!(ev.iter().any(|e| matches!(e, AutopilotEvent::CommandDone { ok: false, detail, .. } if detail.contains("no COMMAND_ACK after 4 tries"))), "{ev:?}");
    }

    #[test]
    fn an_old_approval_is_refused_and_nothing_is_sent() {
        let mut l = AutopilotLink::new(AutopilotConfig::default());
        l.handle_message(
            1,
            1,
            &heartbeat(
                MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                ardupilot_mode::GUIDED,
                true,
            ),
            t(0),
        );
        settle(&mut l, t(0));
        drain(&mut l);
        let env = envelope();
        let old = env.approve_land(t(0));
        let e = l.execute(old, t(5_000)).unwrap_err();
        assert!(
            matches!(e, ExecuteError::Stale { age_ms: 5_000, .. }),
            "{e}"
        );
        assert!(e.to_string().contains("approve again"), "{e}");
        assert!(drain(&mut l).is_empty(), "a stale approval sends nothing");
        // The same command approved now goes out.
        l.execute(env.approve_land(t(5_000)), t(5_000)).unwrap();
        assert!(!drain(&mut l).is_empty());
    }

    #[test]
    fn ack_matching_in_progress_and_denied() {
        let mut l = AutopilotLink::new(AutopilotConfig::default());
        l.handle_message(
            1,
            1,
            &heartbeat(
                MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                ardupilot_mode::GUIDED,
                false,
            ),
            t(0),
        );
        settle(&mut l, t(0));
        let env = envelope();
        l.execute(env.approve_land(t(0)), t(0)).unwrap();
        drain(&mut l);
        // An ACK for a different command is unsolicited and rejected.
        l.handle_message(
            1,
            1,
            &ack(MavCmd::MAV_CMD_NAV_TAKEOFF, MavResult::MAV_RESULT_ACCEPTED),
            t(10),
        );
        assert!(events(&mut l).iter().any(|e| matches!(e, AutopilotEvent::Rejected { reason, .. } if reason.contains("unsolicited"))));
        // IN_PROGRESS extends the wait past the normal timeout: no retry at 1.5 s.
        l.handle_message(
            1,
            1,
            &ack(
                MavCmd::MAV_CMD_DO_SET_MODE,
                MavResult::MAV_RESULT_IN_PROGRESS,
            ),
            t(500),
        );
        l.handle_message(
            1,
            1,
            &heartbeat(
                MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                ardupilot_mode::GUIDED,
                false,
            ),
            t(1500),
        );
        l.handle_timeout(t(1500));
        assert!(
            drain(&mut l)
                .iter()
                .all(|m| !matches!(m, MavMessage::COMMAND_LONG(_)))
        );
        l.handle_message(
            1,
            1,
            &ack(MavCmd::MAV_CMD_DO_SET_MODE, MavResult::MAV_RESULT_DENIED),
            t(1600),
        );
        let ev = events(&mut l);
        assert!(ev.iter().any(|e| matches!(e, AutopilotEvent::CommandDone { ok: false, detail, .. } if detail.contains("DENIED"))), "{ev:?}");
    }

    #[test]
    fn link_loss_after_heartbeat_timeout_and_recovery() {
        let mut l = AutopilotLink::new(AutopilotConfig::default());
        l.handle_message(
            1,
            1,
            &heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4, 0, true),
            t(0),
        );
        events(&mut l);
        assert_eq!(l.poll_timeout(), t(0)); // first own heartbeat due
        l.handle_timeout(t(2900));
        assert!(l.link_up());
        l.handle_timeout(t(3000));
        assert!(!l.link_up());
        assert!(
            events(&mut l)
                .iter()
                .any(|e| matches!(e, AutopilotEvent::LinkLost { .. }))
        );
        let env = envelope();
        assert!(l.execute(env.approve_land(t(3100)), t(3100)).is_err());
        l.handle_message(
            1,
            1,
            &heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4, 0, true),
            t(5000),
        );
        assert!(
            events(&mut l)
                .iter()
                .any(|e| matches!(e, AutopilotEvent::LinkUp { .. }))
        );
    }

    #[test]
    fn unexpected_messages_are_rejected_with_reason() {
        let mut l = AutopilotLink::new(AutopilotConfig {
            flavour: Some(Flavour::Px4),
            ..AutopilotConfig::default()
        });
        let pos = MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            lat: 473977000,
            lon: 85456000,
            ..Default::default()
        });
        l.handle_message(1, 1, &pos, t(0));
        l.handle_message(
            1,
            1,
            &heartbeat(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA, 0, false),
            t(0),
        );
        l.handle_message(
            1,
            1,
            &heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4, 0, false),
            t(0),
        );
        l.handle_message(7, 1, &pos, t(0));
        l.handle_message(
            1,
            1,
            &MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                lat: 999_999_999,
                lon: 0,
                ..Default::default()
            }),
            t(0),
        );
        l.handle_message(
            1,
            1,
            &MavMessage::COMMAND_LONG(COMMAND_LONG_DATA::default()),
            t(0),
        );
        l.handle_message(
            1,
            1,
            &MavMessage::MISSION_ACK(MISSION_ACK_DATA::default()),
            t(0),
        );
        let reasons: Vec<String> = events(&mut l)
            .into_iter()
            .filter_map(|e| {
                if let AutopilotEvent::Rejected { message, reason } = e {
                    Some(format!("{message}: {reason}"))
                } else {
                    None
                }
            })
            .collect();
        assert_eq!(reasons.len(), 6, "{reasons:#?}");
        assert!(reasons[0].contains("no vehicle HEARTBEAT"));
        assert!(reasons[1].contains("config expects Px4"));
        assert!(reasons[2].contains("not our vehicle 1"));
        assert!(reasons[3].contains("invalid position"));
        assert!(reasons[4].contains("accepts no commands"));
        assert!(reasons[5].contains("no mission upload"));
    }

    #[test]
    fn mission_upload_handshake() {
        let mut l = AutopilotLink::new(AutopilotConfig::default());
        l.handle_message(
            1,
            1,
            &heartbeat(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA, 0, false),
            t(0),
        );
        settle(&mut l, t(0));
        let env = envelope();
        let f = env.frame().clone();
        let wps: Vec<GeoPoint> = (1..=3)
            .map(|i| {
                let mut p = f.to_geo(&cairn_proto::Enu::new(50.0 * f64::from(i), 0.0, 30.0));
                p.alt_rel_m = 30.0;
                p
            })
            .collect();
        let m = env.approve_mission(&HOME, &wps, t(0)).unwrap();
        l.upload_mission(&m, t(0)).unwrap();
        assert!(matches!(drain(&mut l).as_slice(), [MavMessage::MISSION_COUNT(c)] if c.count == 3));
        for seq in 0..3u16 {
            l.handle_message(
                1,
                1,
                &MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                    seq,
                    target_system: 1,
                    target_component: 191,
                }),
                t(10),
            );
            let out = drain(&mut l);
            assert!(
                matches!(out.as_slice(), [MavMessage::MISSION_ITEM_INT(i)] if i.seq == seq && i.command == MavCmd::MAV_CMD_NAV_WAYPOINT && i.frame == MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
            );
        }
        // A lost item is re-sent after the timeout.
        l.handle_timeout(t(1600));
        assert!(
            drain(&mut l)
                .iter()
                .any(|m| matches!(m, MavMessage::MISSION_ITEM_INT(i) if i.seq == 2))
        );
        l.handle_message(
            1,
            1,
            &MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                mavtype: MavMissionResult::MAV_MISSION_ACCEPTED,
                ..Default::default()
            }),
            t(1700),
        );
        assert!(events(&mut l).contains(&AutopilotEvent::MissionUpload {
            ok: true,
            detail: "3 items".into()
        }));
    }
}
