//! Typed vehicle state built from flight-controller telemetry, with staleness.
//!
//! Sans-IO: [`VehicleState::apply`] takes one [`TelemetryUpdate`] (decoded by
//! [`crate::autopilot`] from MAVLink) and the time it arrived.

use cairn_proto::{GeoPoint, GpsFix, MissionTime};
use std::time::Duration;

/// Which autopilot firmware the flight controller runs, detected from HEARTBEAT.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Flavour {
    Px4,
    #[serde(rename = "ardupilot")]
    ArduPilot,
}

/// The flight controller's mode, decoded per flavour into the modes the agent cares about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FlightMode {
    /// ArduPilot GUIDED: position targets from the companion computer.
    Guided,
    /// PX4 OFFBOARD: setpoint stream from the companion computer.
    Offboard,
    /// PX4 AUTO.LOITER (HOLD).
    Hold,
    /// ArduPilot LOITER (pilot-assisted; never used by the agent to pause).
    Loiter,
    Takeoff,
    Mission,
    Rtl,
    Land,
    Manual,
    /// Any mode the agent does not use, with the raw custom mode.
    Other(u32),
}

impl FlightMode {
    /// The mode as the flight controller names it: ArduPilot's AUTO and STABILIZE, PX4's
    /// names otherwise (without a flavour: [`FlightMode::name`]).
    pub fn name_for(&self, flavour: Option<Flavour>) -> String {
        match (flavour, self) {
            (Some(Flavour::ArduPilot), FlightMode::Mission) => "AUTO".into(),
            (Some(Flavour::ArduPilot), FlightMode::Manual) => "STABILIZE".into(),
            _ => self.name(),
        }
    }

    pub fn name(&self) -> String {
        match self {
            FlightMode::Guided => "GUIDED".into(),
            FlightMode::Offboard => "OFFBOARD".into(),
            FlightMode::Hold => "HOLD".into(),
            FlightMode::Loiter => "LOITER".into(),
            FlightMode::Takeoff => "TAKEOFF".into(),
            FlightMode::Mission => "MISSION".into(),
            FlightMode::Rtl => "RTL".into(),
            FlightMode::Land => "LAND".into(),
            FlightMode::Manual => "MANUAL".into(),
            FlightMode::Other(m) => format!("MODE_{m}"),
        }
    }
}

/// Whether the vehicle is on the ground or in the air (EXTENDED_SYS_STATE).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LandedState {
    Unknown,
    OnGround,
    InAir,
    Takeoff,
    Landing,
}

/// Roll, pitch, yaw in radians.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Attitude {
    pub roll: f64,
    pub pitch: f64,
    pub yaw: f64,
}

/// SYS_STATUS `onboard_control_sensors_*` bits the agent reads (MAV_SYS_STATUS_SENSOR).
pub mod sensor {
    pub const GPS: u32 = 0x20;
    /// MAV_SYS_STATUS_AHRS: the attitude and heading estimator (the EKF on both flavours).
    pub const AHRS: u32 = 0x20_0000;
    /// MAV_SYS_STATUS_PREARM_CHECK: healthy when the flight controller's pre-arm checks for
    /// the current mode pass (MAVSDK's `is_armable`).
    pub const PREARM_CHECK: u32 = 0x1000_0000;
}

/// SYS_STATUS sensor bitmasks, raw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct SensorBits {
    pub present: u32,
    pub enabled: u32,
    pub health: u32,
}

impl SensorBits {
    /// Whether `bit` is reported and failing: present and enabled, not healthy.
    pub fn failing(&self, bit: u32) -> bool {
        self.present & bit != 0 && self.enabled & bit != 0 && self.health & bit == 0
    }
    /// Whether `bit` is reported (present) and not healthy; for the pre-arm bit, which
    /// PX4 and ArduPilot both mark present and enabled.
    pub fn present_unhealthy(&self, bit: u32) -> bool {
        self.present & bit != 0 && self.health & bit == 0
    }
}

/// Which estimator report the flags came from; they share the low bits but differ above.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EstimatorSource {
    /// ArduPilot's EKF_STATUS_REPORT (EKF_STATUS_FLAGS).
    EkfStatusReport,
    /// PX4's ESTIMATOR_STATUS (ESTIMATOR_STATUS_FLAGS).
    EstimatorStatus,
}

/// The estimator's solution as the flight controller reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct EstimatorFlags {
    pub source: EstimatorSource,
    /// The raw flags.
    pub bits: u16,
    /// An absolute horizontal position (GPS in use).
    pub pos_horiz_abs: bool,
    /// An absolute horizontal position would be available once flying (ArduPilot accepts
    /// this alone while disarmed).
    pub pred_pos_horiz_abs: bool,
    /// Constant-position mode: no position aiding (before GPS, or after losing it).
    pub const_pos_mode: bool,
    pub gps_glitch: bool,
    /// ArduPilot: the EKF has not initialised.
    pub uninitialized: bool,
}

impl EstimatorFlags {
    /// Decodes EKF_STATUS_REPORT (`EkfStatusReport`) or ESTIMATOR_STATUS flags.
    pub fn decode(source: EstimatorSource, bits: u16) -> Self {
        let has = |b: u16| bits & b != 0;
        let (gps_glitch, uninitialized) = match source {
            // EKF_GPS_GLITCHING = 32768, EKF_UNINITIALIZED = 1024.
            EstimatorSource::EkfStatusReport => (has(0x8000), has(0x400)),
            // ESTIMATOR_GPS_GLITCH = 1024.
            EstimatorSource::EstimatorStatus => (has(0x400), false),
        };
        Self {
            source,
            bits,
            pos_horiz_abs: has(0x10),
            pred_pos_horiz_abs: has(0x200),
            const_pos_mode: has(0x80),
            gps_glitch,
            uninitialized,
        }
    }

    fn name(&self) -> &'static str {
        match self.source {
            EstimatorSource::EkfStatusReport => "EKF_STATUS_REPORT",
            EstimatorSource::EstimatorStatus => "ESTIMATOR_STATUS",
        }
    }

    /// Why this solution is not good enough to arm on, if it is not.
    pub fn blocker(&self) -> Option<String> {
        let why = if self.uninitialized {
            "EKF not initialised"
        } else if !self.pos_horiz_abs {
            "no absolute horizontal position estimate"
        } else if self.source == EstimatorSource::EkfStatusReport && !self.pred_pos_horiz_abs {
            "no predicted absolute horizontal position"
        } else if self.const_pos_mode {
            "estimator in constant-position mode"
        } else if self.gps_glitch {
            "estimator reports a GPS glitch"
        } else {
            return None;
        };
        Some(format!("{why} ({} flags {:#06x})", self.name(), self.bits))
    }
}

/// Telemetry older than this does not count as the flight controller's readiness.
pub const HEALTH_MAX_AGE: Duration = Duration::from_secs(5);

/// One decoded piece of telemetry.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum TelemetryUpdate {
    Heartbeat {
        flavour: Flavour,
        mode: FlightMode,
        armed: bool,
    },
    Position {
        position: GeoPoint,
        velocity_ned_m_s: [f64; 3],
        heading_deg: f64,
    },
    Attitude(Attitude),
    Battery {
        remaining_pct: Option<f64>,
        voltage_v: Option<f64>,
    },
    Gps {
        fix: GpsFix,
        satellites: u8,
    },
    Home(GeoPoint),
    Landed(LandedState),
    /// SYS_STATUS sensor bits (present, enabled, health).
    Sensors(SensorBits),
    /// EKF_STATUS_REPORT (ArduPilot) or ESTIMATOR_STATUS (PX4).
    Estimator(EstimatorFlags),
    /// The flight controller's clock: `time_boot_ms` of SYSTEM_TIME.
    FcTime {
        boot_ms: u32,
    },
}

/// Everything the agent knows about its vehicle, each part stamped with when it arrived.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct VehicleState {
    pub flavour: Option<Flavour>,
    pub mode: Option<FlightMode>,
    pub armed: bool,
    pub position: Option<GeoPoint>,
    pub velocity_ned_m_s: [f64; 3],
    pub heading_deg: f64,
    pub attitude: Attitude,
    pub battery_pct: Option<f64>,
    pub battery_voltage_v: Option<f64>,
    /// `NoFix` until a GPS report arrives: `gps_at` tells "not heard yet" from "lost".
    pub gps_fix: GpsFix,
    pub satellites: u8,
    /// When the last GPS report arrived.
    pub gps_at: Option<MissionTime>,
    pub home: Option<GeoPoint>,
    pub landed: LandedState,
    pub heartbeat_at: Option<MissionTime>,
    pub position_at: Option<MissionTime>,
    pub battery_at: Option<MissionTime>,
    /// SYS_STATUS sensor bits and when they arrived.
    pub sensors: Option<SensorBits>,
    pub sensors_at: Option<MissionTime>,
    /// The estimator's last report and when it arrived.
    pub estimator: Option<EstimatorFlags>,
    pub estimator_at: Option<MissionTime>,
    /// The flight controller's `time_boot_ms` at its last SYSTEM_TIME.
    pub fc_boot_ms: Option<u32>,
}

impl Default for VehicleState {
    fn default() -> Self {
        Self {
            flavour: None,
            mode: None,
            armed: false,
            position: None,
            velocity_ned_m_s: [0.0; 3],
            heading_deg: 0.0,
            attitude: Attitude::default(),
            battery_pct: None,
            battery_voltage_v: None,
            gps_fix: GpsFix::NoFix,
            satellites: 0,
            gps_at: None,
            home: None,
            landed: LandedState::Unknown,
            heartbeat_at: None,
            position_at: None,
            battery_at: None,
            sensors: None,
            sensors_at: None,
            estimator: None,
            estimator_at: None,
            fc_boot_ms: None,
        }
    }
}

impl VehicleState {
    pub fn apply(&mut self, update: &TelemetryUpdate, now: MissionTime) {
        match update {
            TelemetryUpdate::Heartbeat {
                flavour,
                mode,
                armed,
            } => {
                self.flavour = Some(*flavour);
                self.mode = Some(*mode);
                self.armed = *armed;
                self.heartbeat_at = Some(now);
            }
            TelemetryUpdate::Position {
                position,
                velocity_ned_m_s,
                heading_deg,
            } => {
                self.position = Some(*position);
                self.velocity_ned_m_s = *velocity_ned_m_s;
                self.heading_deg = *heading_deg;
                self.position_at = Some(now);
            }
            TelemetryUpdate::Attitude(a) => self.attitude = *a,
            TelemetryUpdate::Battery {
                remaining_pct,
                voltage_v,
            } => {
                if remaining_pct.is_some() {
                    self.battery_pct = *remaining_pct;
                    self.battery_at = Some(now);
                }
                if voltage_v.is_some() {
                    self.battery_voltage_v = *voltage_v;
                }
            }
            TelemetryUpdate::Gps { fix, satellites } => {
                self.gps_fix = *fix;
                self.satellites = *satellites;
                self.gps_at = Some(now);
            }
            TelemetryUpdate::Home(h) => self.home = Some(*h),
            TelemetryUpdate::Landed(l) => self.landed = *l,
            TelemetryUpdate::Sensors(b) => {
                self.sensors = Some(*b);
                self.sensors_at = Some(now);
            }
            TelemetryUpdate::Estimator(f) => {
                self.estimator = Some(*f);
                self.estimator_at = Some(now);
            }
            TelemetryUpdate::FcTime { boot_ms } => self.fc_boot_ms = Some(*boot_ms),
        }
    }

    /// Why the flight controller is not ready to arm, by its own reports, or `None` when it
    /// is (MAVSDK's health checks, plus the estimator):
    /// - SYS_STATUS (both flavours, no older than [`HEALTH_MAX_AGE`]): the pre-arm bit
    ///   (`MAV_SYS_STATUS_PREARM_CHECK`) healthy when present, GPS and AHRS not failing;
    /// - ArduPilot: EKF_STATUS_REPORT, required: an absolute horizontal position, actual and
    ///   predicted, not in constant-position mode, no GPS glitch. Its pre-arm bit alone is not
    ///   enough: in STABILIZE (the boot mode) the checks pass before the EKF uses the GPS,
    ///   and ArduPilot reports a home position before that too;
    /// - PX4: the pre-arm bit is the readiness for its current mode (HOLD needs a global
    ///   position); ESTIMATOR_STATUS, when the link carries it, must show an absolute
    ///   horizontal position too.
    pub fn arm_blocker(&self, now: MissionTime) -> Option<String> {
        let fresh = |at: Option<MissionTime>| at.is_some_and(|t| now.since(t) <= HEALTH_MAX_AGE);
        let Some(flavour) = self.flavour else {
            return Some("no flight-controller heartbeat".into());
        };
        let Some(s) = self.sensors.filter(|_| fresh(self.sensors_at)) else {
            return Some(match self.sensors_at {
                None => "no SYS_STATUS from the flight controller yet".into(),
                Some(t) => format!("SYS_STATUS is {:.0} s old", now.since(t).as_secs_f64()),
            });
        };
        if s.present_unhealthy(sensor::PREARM_CHECK) {
            return Some(
                "flight-controller pre-arm checks failing (SYS_STATUS PREARM_CHECK)".into(),
            );
        }
        if s.failing(sensor::GPS) {
            return Some("GPS unhealthy (SYS_STATUS)".into());
        }
        if s.failing(sensor::AHRS) {
            return Some("AHRS/EKF unhealthy (SYS_STATUS)".into());
        }
        let estimator = self.estimator.filter(|_| fresh(self.estimator_at));
        match (flavour, estimator) {
            (_, Some(e)) => e.blocker(),
            (Flavour::ArduPilot, None) => Some(match self.estimator_at {
                None => "no EKF_STATUS_REPORT from the flight controller yet".into(),
                Some(t) => format!(
                    "EKF_STATUS_REPORT is {:.0} s old",
                    now.since(t).as_secs_f64()
                ),
            }),
            (Flavour::Px4, None) => None,
        }
    }

    /// The position if it is no older than `max_age`.
    pub fn fresh_position(&self, now: MissionTime, max_age: Duration) -> Option<GeoPoint> {
        match (self.position, self.position_at) {
            (Some(p), Some(t)) if now.since(t) <= max_age => Some(p),
            _ => None,
        }
    }

    /// Whether position telemetry is missing or older than `max_age`.
    pub fn is_stale(&self, now: MissionTime, max_age: Duration) -> bool {
        self.fresh_position(now, max_age).is_none()
    }

    /// Horizontal ground speed, m/s.
    pub fn ground_speed(&self) -> f64 {
        self.velocity_ned_m_s[0].hypot(self.velocity_ned_m_s[1])
    }

    /// Whether the vehicle is flying (armed and not reported on the ground).
    pub fn airborne(&self) -> bool {
        self.armed && !matches!(self.landed, LandedState::OnGround)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn position_goes_stale() {
        let mut s = VehicleState::default();
        assert!(s.is_stale(MissionTime::ZERO, Duration::from_secs(1)));
        let p = GeoPoint::new(47.0, 8.0, 500.0, 10.0);
        s.apply(
            &TelemetryUpdate::Position {
                position: p,
                velocity_ned_m_s: [3.0, 4.0, 0.0],
                heading_deg: 0.0,
            },
            MissionTime::from_millis(1000),
        );
        assert_eq!(
            s.fresh_position(MissionTime::from_millis(1500), Duration::from_secs(1)),
            Some(p)
        );
        assert!(s.is_stale(MissionTime::from_millis(2500), Duration::from_secs(1)));
        assert!((s.ground_speed() - 5.0).abs() < 1e-12);
    }

    #[test]
    fn heartbeat_sets_mode_and_armed() {
        let mut s = VehicleState::default();
        s.apply(
            &TelemetryUpdate::Heartbeat {
                flavour: Flavour::ArduPilot,
                mode: FlightMode::Guided,
                armed: true,
            },
            MissionTime::ZERO,
        );
        s.apply(
            &TelemetryUpdate::Landed(LandedState::InAir),
            MissionTime::ZERO,
        );
        assert!(s.airborne());
        assert_eq!(s.mode.map(|m| m.name()), Some("GUIDED".to_string()));
        let ap = Some(Flavour::ArduPilot);
        assert_eq!(FlightMode::Manual.name_for(ap), "STABILIZE");
        assert_eq!(FlightMode::Mission.name_for(ap), "AUTO");
        assert_eq!(FlightMode::Manual.name_for(Some(Flavour::Px4)), "MANUAL");
    }
}
