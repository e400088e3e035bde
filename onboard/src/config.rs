//! The agent's TOML configuration file. Every field is documented here, in the section's
//! owner, and in `onboard/onboard.example.toml`; [`OnboardConfig::validate`] runs at start and
//! names the offending field.
//!
//! This module only aggregates: each core owns and validates its section (`[autopilot]`:
//! [`crate::autopilot::AutopilotConfig`], `[flight]`: [`crate::mission::FlightConfig`],
//! `[gcs.link_loss]`: [`crate::gcs_link::LinkLossPolicy`], `[safety]`:
//! [`crate::safety::SafetyConfig`], `[planner]`: [`crate::planner::LocalPlannerConfig`],
//! `[detections]`, `[perception]`), and the agent core gets only its part,
//! [`AgentConfig`] ([`OnboardConfig::agent`]); the log directory, the broker address, the
//! outbox directory, perception and `clock_speedup` stay with the shell.

pub use crate::agent::AgentConfig;
pub use crate::autopilot::AutopilotConfig;
pub use crate::gcs_link::{GcsLinkConfig, LinkLossPolicy};
pub use crate::mission::FlightConfig;
use crate::planner::LocalPlannerConfig;
use crate::safety::SafetyConfig;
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

fn field((field, reason): (String, String)) -> ConfigError {
    ConfigError::Field { field, reason }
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

/// `[gcs]`: the MQTT link to the ground station. The broker, keep-alive and outbox directory
/// are the shell's; `resend_after_s`, `telemetry_rate_hz` and `link_loss` are the agent's
/// ([`GcsConfig::link`]).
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

impl GcsConfig {
    /// The agent's part of `[gcs]`.
    pub fn link(&self) -> GcsLinkConfig {
        GcsLinkConfig {
            resend_after_s: self.resend_after_s,
            telemetry_rate_hz: self.telemetry_rate_hz,
            link_loss: self.link_loss.clone(),
        }
    }
}

impl From<&OnboardConfig> for AgentConfig {
    fn from(c: &OnboardConfig) -> Self {
        c.agent()
    }
}

impl From<OnboardConfig> for AgentConfig {
    fn from(c: OnboardConfig) -> Self {
        c.agent()
    }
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
        self.agent().validate().map_err(field)?;
        self.detections.validate().map_err(field)?;
        self.perception.validate_field().map_err(field)?;
        Ok(())
    }

    /// The agent core's part of the file (no log, broker, perception or clock settings).
    pub fn agent(&self) -> AgentConfig {
        AgentConfig {
            drone: self.drone.clone(),
            mission: self.mission.clone(),
            autopilot: self.autopilot.clone(),
            gcs: self.gcs.link(),
            safety: self.safety.clone(),
            flight: self.flight.clone(),
            planner: self.planner.clone(),
        }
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
