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
    pub gps_fix: GpsFix,
    pub satellites: u8,
    pub home: Option<GeoPoint>,
    pub landed: LandedState,
    pub heartbeat_at: Option<MissionTime>,
    pub position_at: Option<MissionTime>,
    pub battery_at: Option<MissionTime>,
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
            home: None,
            landed: LandedState::Unknown,
            heartbeat_at: None,
            position_at: None,
            battery_at: None,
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
            }
            TelemetryUpdate::Home(h) => self.home = Some(*h),
            TelemetryUpdate::Landed(l) => self.landed = *l,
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
