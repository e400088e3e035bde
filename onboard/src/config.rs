//! The agent's TOML configuration. Every field is documented here and in
//! `onboard/onboard.example.toml`; [`OnboardConfig::validate`] runs at start and names the
//! offending field.

use crate::planner::LocalPlannerConfig;
use crate::safety::{FailsafeAction, SafetyConfig};
use crate::vehicle_state::Flavour;
use cairn_proto::{DroneId, MissionId};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// A bad configuration value, naming the field (e.g. `gcs.link_loss.hold_s`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config `{path}`: {reason}")]
    Read { path: String, reason: String },
    #[error("config is not valid TOML: {0}")]
    Parse(String),
    #[error("config field `{field}`: {reason}")]
    Field { field: String, reason: String },
}

fn field_err<T>(field: &str, reason: impl Into<String>) -> Result<T, ConfigError> {
    Err(ConfigError::Field {
        field: field.to_owned(),
        reason: reason.into(),
    })
}

fn positive(field: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        field_err(field, format!("{v} must be a positive number"))
    }
}

/// The whole file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OnboardConfig {
    /// This aircraft's id, e.g. `uav-1` (lower-case, digits, `-`, `_`).
    pub drone: DroneId,
    /// The mission this agent serves; part of every MQTT topic.
    pub mission: MissionId,
    pub autopilot: AutopilotConfig,
    pub gcs: GcsConfig,
    #[serde(default)]
    pub safety: SafetyConfig,
    #[serde(default)]
    pub flight: FlightConfig,
    #[serde(default)]
    pub log: LogConfig,
    /// `[planner]`: the Local Planner's decision thresholds.
    #[serde(default)]
    pub planner: LocalPlannerConfig,
    /// `[detections]`: simulated detections over UDP (SITL); off by default.
    #[serde(default)]
    pub detections: crate::detections::DetectionsConfig,
    /// `[perception]`: the onboard detector, geolocation and clue tracking; off by default.
    #[serde(default)]
    pub perception: crate::perception::PerceptionConfig,
    /// Mission-clock speed relative to the monotonic clock (1.0 in flight) until the flight
    /// controller's clock is known: from its first SYSTEM_TIME on, the mission clock runs at
    /// the rate of the flight controller's `time_boot_ms` (`shell::FcClock`), so a sped-up
    /// simulator need not be matched here.
    #[serde(default = "one")]
    pub clock_speedup: f64,
}

fn one() -> f64 {
    1.0
}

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
    /// The link is lost after this long without a vehicle HEARTBEAT, s.
    pub heartbeat_timeout_s: f64,
    /// Requested rate for position, attitude, battery and GPS messages, Hz.
    pub telemetry_rate_hz: f64,
    /// Time to wait for COMMAND_ACK before a retry, s (MAVSDK: 0.5 s).
    pub command_timeout_s: f64,
    /// Retries after the first try (MAVSDK: 3).
    pub command_retries: u32,
    /// PX4 OFFBOARD setpoint stream rate, Hz (PX4 requires > 2 Hz).
    pub setpoint_rate_hz: f64,
    /// What to command when the flight-controller link comes back after a loss.
    pub on_link_regained: FailsafeAction,
    /// An envelope approval older than this is refused (approve again), s; unset = one
    /// telemetry interval (`1 / telemetry_rate_hz`), the age of the state it was checked on.
    pub approval_max_age_s: Option<f64>,
}

impl AutopilotConfig {
    /// [`AutopilotConfig::approval_max_age_s`], or one telemetry interval.
    pub fn approval_max_age(&self) -> std::time::Duration {
        std::time::Duration::from_secs_f64(
            self.approval_max_age_s
                .unwrap_or(1.0 / self.telemetry_rate_hz),
        )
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
        }
    }
}

/// `[gcs]`: the MQTT link to the ground station.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GcsConfig {
    /// MQTT broker host.
    pub host: String,
    /// MQTT broker port.
    pub port: u16,
    /// MQTT keep-alive, s.
    pub keep_alive_s: u64,
    /// Directory of the store-and-forward journal (`outbox.journal`), kept across restarts.
    pub outbox_dir: PathBuf,
    /// Unacknowledged records are re-sent after this long, s.
    pub resend_after_s: f64,
    /// Telemetry publish rate, Hz.
    pub telemetry_rate_hz: f64,
    pub link_loss: LinkLossPolicy,
}

impl Default for GcsConfig {
    fn default() -> Self {
        Self {
            host: "127.0.0.1".into(),
            port: 1883,
            keep_alive_s: 5,
            outbox_dir: PathBuf::from("/var/lib/cairn"),
            resend_after_s: 5.0,
            telemetry_rate_hz: 2.0,
            link_loss: LinkLossPolicy::default(),
        }
    }
}

/// `[gcs.link_loss]`: what to do while the GCS link is down.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkLossPolicy {
    /// Keep flying the current task this long after the link drops, s.
    pub continue_s: f64,
    /// Then hold position this long, s.
    pub hold_s: f64,
    /// Then do this (`rtl` or `land`; `hold` keeps holding).
    pub then: FailsafeAction,
}

impl Default for LinkLossPolicy {
    fn default() -> Self {
        Self {
            continue_s: 30.0,
            hold_s: 60.0,
            then: FailsafeAction::Rtl,
        }
    }
}

/// `[flight]`: how tasks are flown.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FlightConfig {
    /// Takeoff altitude above home, m.
    pub takeoff_alt_m: f64,
    /// Default horizontal speed when a task gives none, m/s.
    pub cruise_speed_m_s: f64,
    /// A waypoint is reached within this horizontal distance, m.
    pub acceptance_radius_m: f64,
    /// Width of ground the camera images, m (for area covered and sweep spacing checks).
    pub camera_swath_m: f64,
    /// Start (preflight, arm, take off) on the first task instead of waiting for `start`.
    pub auto_start: bool,
    /// How long an `Inspect` request hovers over its point, s.
    pub inspect_hold_s: f64,
    /// Preflight waits for the flight controller to report ready (pre-arm checks, EKF
    /// position); still waiting after this long, the agent raises a critical alert with the
    /// missing check and keeps waiting, s.
    pub preflight_timeout_s: f64,
    /// Altitude for the flight home, m above home (clamped by the envelope).
    pub return_alt_m: f64,
}

impl Default for FlightConfig {
    fn default() -> Self {
        Self {
            takeoff_alt_m: 30.0,
            cruise_speed_m_s: 8.0,
            acceptance_radius_m: 3.0,
            camera_swath_m: 30.0,
            auto_start: true,
            inspect_hold_s: 10.0,
            preflight_timeout_s: 180.0,
            return_alt_m: 30.0,
        }
    }
}

/// `[log]`: the MCAP flight log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogConfig {
    /// Directory for flight logs, one `flight-<drone>-<n>.mcap` per flight.
    pub dir: PathBuf,
}

impl Default for LogConfig {
    fn default() -> Self {
        Self {
            dir: PathBuf::from("/var/log/cairn"),
        }
    }
}

impl OnboardConfig {
    /// Reads, parses and validates a file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        Self::from_toml(&text)
    }

    /// Parses and validates TOML text.
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let cfg: OnboardConfig =
            toml::from_str(text).map_err(|e| ConfigError::Parse(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// A config for the given ids with every other field at its default (tests, harness).
    pub fn new(drone: DroneId, mission: MissionId) -> Self {
        Self {
            drone,
            mission,
            autopilot: AutopilotConfig::default(),
            gcs: GcsConfig::default(),
            safety: SafetyConfig::default(),
            flight: FlightConfig::default(),
            log: LogConfig::default(),
            planner: LocalPlannerConfig::default(),
            detections: Default::default(),
            perception: Default::default(),
            clock_speedup: 1.0,
        }
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        positive("clock_speedup", self.clock_speedup)?;
        let a = &self.autopilot;
        crate::shell::mavlink_address(&a.url).map_err(|r| ConfigError::Field {
            field: "autopilot.url".into(),
            reason: r,
        })?;
        if a.system_id == 0 {
            return field_err("autopilot.system_id", "0 is the broadcast id");
        }
        if a.component_id == 0 {
            return field_err("autopilot.component_id", "0 is the broadcast id");
        }
        positive("autopilot.heartbeat_timeout_s", a.heartbeat_timeout_s)?;
        positive("autopilot.telemetry_rate_hz", a.telemetry_rate_hz)?;
        positive("autopilot.command_timeout_s", a.command_timeout_s)?;
        if let Some(age) = a.approval_max_age_s {
            positive("autopilot.approval_max_age_s", age)?;
        }
        if !(a.setpoint_rate_hz.is_finite() && a.setpoint_rate_hz > 2.0) {
            return field_err(
                "autopilot.setpoint_rate_hz",
                format!("{} must be above 2 Hz (PX4 OFFBOARD)", a.setpoint_rate_hz),
            );
        }
        let g = &self.gcs;
        if g.host.is_empty() {
            return field_err("gcs.host", "must not be empty");
        }
        if g.port == 0 {
            return field_err("gcs.port", "must not be 0");
        }
        if g.keep_alive_s < 1 {
            return field_err("gcs.keep_alive_s", "must be at least 1");
        }
        positive("gcs.resend_after_s", g.resend_after_s)?;
        positive("gcs.telemetry_rate_hz", g.telemetry_rate_hz)?;
        for (f, v) in [
            ("gcs.link_loss.continue_s", g.link_loss.continue_s),
            ("gcs.link_loss.hold_s", g.link_loss.hold_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return field_err(f, format!("{v} must be >= 0"));
            }
        }
        self.safety
            .validate("safety")
            .map_err(|e| ConfigError::Field {
                field: e.field,
                reason: e.reason,
            })?;
        let f = &self.flight;
        positive("flight.takeoff_alt_m", f.takeoff_alt_m)?;
        if f.takeoff_alt_m > self.safety.max_alt_rel_m {
            return field_err("flight.takeoff_alt_m", "above safety.max_alt_rel_m");
        }
        positive("flight.cruise_speed_m_s", f.cruise_speed_m_s)?;
        positive("flight.acceptance_radius_m", f.acceptance_radius_m)?;
        positive("flight.camera_swath_m", f.camera_swath_m)?;
        positive("flight.inspect_hold_s", f.inspect_hold_s)?;
        positive("flight.preflight_timeout_s", f.preflight_timeout_s)?;
        positive("flight.return_alt_m", f.return_alt_m)?;
        self.detections
            .validate()
            .map_err(|(field, reason)| ConfigError::Field { field, reason })?;
        self.perception
            .validate_field()
            .map_err(|(field, reason)| ConfigError::Field { field, reason })?;
        self.planner
            .validate("planner")
            .map_err(|e| ConfigError::Field {
                field: e.field,
                reason: e.reason,
            })?;
        Ok(())
    }

    pub fn heartbeat_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.autopilot.heartbeat_timeout_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = include_str!("../onboard.example.toml");

    #[test]
    fn example_config_parses_and_validates() {
        let cfg = OnboardConfig::from_toml(EXAMPLE).unwrap();
        assert_eq!(cfg.drone.as_str(), "uav-1");
        assert_eq!(cfg.safety.max_alt_rel_m, 120.0);
        assert_eq!(cfg.safety.exclusion.len(), 1);
        // Every `[perception]` key is in the example, at its default.
        assert_eq!(
            cfg.perception,
            crate::perception::PerceptionConfig::default()
        );
    }

    #[test]
    fn errors_name_the_field() {
        let bad = EXAMPLE.replace("hold_s = 60.0", "hold_s = -1.0");
        let e = OnboardConfig::from_toml(&bad).unwrap_err();
        assert!(e.to_string().contains("gcs.link_loss.hold_s"), "{e}");
        let bad = EXAMPLE.replace(
            "url = \"udpin:0.0.0.0:14540\"",
            "url = \"carrier-pigeon:1\"",
        );
        let e = OnboardConfig::from_toml(&bad).unwrap_err();
        assert!(e.to_string().contains("autopilot.url"), "{e}");
        let bad = EXAMPLE.replace("max_alt_rel_m = 120.0", "max_alt_rel_m = 0.0");
        let e = OnboardConfig::from_toml(&bad).unwrap_err();
        assert!(e.to_string().contains("safety.max_alt_rel_m"), "{e}");
        let bad = EXAMPLE.replace("drone = \"uav-1\"", "drone = \"UAV 1\"");
        let e = OnboardConfig::from_toml(&bad).unwrap_err();
        assert!(e.to_string().contains("drone"), "{e}");
        // At the top, before any table (appended, it would land in the last section, which
        // may be a free-form map such as `planner.label_values`).
        let bad = format!("unknown_key = 1\n{EXAMPLE}");
        assert!(OnboardConfig::from_toml(&bad).is_err());
    }

    #[test]
    fn planner_section_is_validated() {
        let cfg = OnboardConfig::from_toml(EXAMPLE).unwrap();
        assert_eq!(cfg.planner, crate::planner::LocalPlannerConfig::default());
        let bad = EXAMPLE.replace("confident_c_cv = 0.75", "confident_c_cv = 0.1");
        let e = OnboardConfig::from_toml(&bad).unwrap_err();
        assert!(e.to_string().contains("planner.confident_c_cv"), "{e}");
        let bad = EXAMPLE.replace("hat = 0.6", "hat = 2.0");
        let e = OnboardConfig::from_toml(&bad).unwrap_err();
        assert!(e.to_string().contains("planner.label_values.hat"), "{e}");
    }
}
