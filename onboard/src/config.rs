//! The agent's TOML configuration file. Every field is documented here, in the section's
//! owner, and in `onboard/onboard.example.toml`; [`OnboardConfig::validate`] runs at start and
//! names the offending field.
//!
//! Every period, timeout, rate and distance has a documented range (on its field), checked
//! at load with an error that names `section.field`, the value and the range (issue 18: the
//! fuzzer's `heartbeat_timeout_s = 1e300` passed and panicked later in
//! `Duration::from_secs_f64`); the conversions themselves go through
//! [`cairn_proto::time::secs`] / [`cairn_proto::time::period`], which never panic.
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
use crate::field_error::FieldError;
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

impl From<FieldError> for ConfigError {
    fn from(FieldError { field, reason }: FieldError) -> Self {
        ConfigError::Field { field, reason }
    }
}

/// The accepted `clock_speedup` range.
pub const CLOCK_SPEEDUP_RANGE: (f64, f64) = (0.01, 1000.0);

fn in_range(field: &str, v: f64, (lo, hi): (f64, f64), unit: &str) -> Result<(), ConfigError> {
    cairn_proto::time::check_range(v, lo, hi, unit).or_else(|r| field_err(field, r.to_string()))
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
    /// simulator need not be matched here. In [0.01, 1000].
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
    /// MQTT keep-alive, s, in [1, 65535] (MQTT carries it in 16 bits).
    pub keep_alive_s: u64,
    /// Directory of the store-and-forward journal (`outbox.journal`), kept across restarts.
    pub outbox_dir: PathBuf,
    /// Unacknowledged records are re-sent after this long, s, in [0.1, 86400].
    pub resend_after_s: f64,
    /// Telemetry publish rate, Hz, in [0.01, 100].
    pub telemetry_rate_hz: f64,
    /// A GCS envelope stamped further than this behind the GCS's clock is refused as stale
    /// or replayed, mission s, in [1, 86400] (default 600).
    pub stale_after_s: f64,
    pub link_loss: LinkLossPolicy,
    /// `[gcs.tls]`: TLS to the broker with the mission's certificates (`cairn-gcs
    /// provision` writes them and this section: `uav-i/onboard-gcs.toml`): `ca_file` (the
    /// mission CA the broker's certificate is checked against), `cert_file` and `key_file`
    /// (this drone's identity, CN = its id, presented to the broker; its ACL applies).
    /// Unset: plaintext MQTT, for a laptop-only demo. Missing or bad files are refused at
    /// start naming the field and the file.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tls: Option<cairn_proto::mqtt_tls::MqttTlsConfig>,
}

impl GcsConfig {
    /// The agent's part of `[gcs]`.
    pub fn link(&self) -> GcsLinkConfig {
        GcsLinkConfig {
            resend_after_s: self.resend_after_s,
            telemetry_rate_hz: self.telemetry_rate_hz,
            stale_after_s: self.stale_after_s,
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
            stale_after_s: cairn_proto::window::DEFAULT_WINDOW.as_secs_f64(),
            link_loss: LinkLossPolicy::default(),
            tls: None,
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
        in_range(
            "clock_speedup",
            self.clock_speedup,
            CLOCK_SPEEDUP_RANGE,
            "times real time",
        )?;
        let g = &self.gcs;
        if g.host.is_empty() {
            return field_err("gcs.host", "must not be empty");
        }
        if g.port == 0 {
            return field_err("gcs.port", "must not be 0");
        }
        if !(1..=u64::from(u16::MAX)).contains(&g.keep_alive_s) {
            return field_err(
                "gcs.keep_alive_s",
                format!("{} is outside [1, 65535] s", g.keep_alive_s),
            );
        }
        if let Some(tls) = &g.tls {
            tls.client_config("gcs.tls")
                .map_err(|e| ConfigError::Field {
                    field: e.field,
                    reason: format!("`{}`: {}", e.path, e.reason),
                })?;
        }
        self.agent().validate()?;
        self.detections.validate()?;
        self.perception.validate_field()?;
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
        cairn_proto::time::secs(self.autopilot.heartbeat_timeout_s)
    }

    /// Every period, in seconds, the agent turns into a `Duration` (the config's own
    /// conversions and those in agent.rs, gcs_link.rs, planner.rs, mission.rs and
    /// perception/worker.rs), named as the file names it. The fuzz target `onboard_config`
    /// and its regression tests check that a validated config has each one representable.
    pub fn periods_s(&self) -> Vec<(&'static str, f64)> {
        let (a, g) = (&self.autopilot, &self.gcs);
        let mut out = vec![
            ("autopilot.heartbeat_timeout_s", a.heartbeat_timeout_s),
            (
                "autopilot.approval_max_age_s (or 1 / telemetry_rate_hz)",
                a.approval_max_age_s.unwrap_or(1.0 / a.telemetry_rate_hz),
            ),
            ("gcs.resend_after_s", g.resend_after_s),
            ("gcs.stale_after_s", g.stale_after_s),
            ("1 / gcs.telemetry_rate_hz", 1.0 / g.telemetry_rate_hz),
            (
                "gcs.link_loss.continue_s + hold_s",
                g.link_loss.continue_s + g.link_loss.hold_s,
            ),
            ("flight.inspect_hold_s", self.flight.inspect_hold_s),
            ("planner.inspect_timeout_s", self.planner.inspect_timeout_s),
            ("planner.human_timeout_s", self.planner.human_timeout_s),
        ];
        if self.perception.enabled {
            out.push((
                "1 / perception.source.frame_hz",
                1.0 / self.perception.source.frame_hz,
            ));
            out.push(("perception.max_pose_age_s", self.perception.max_pose_age_s));
        }
        out
    }

    /// Why a config that passed `validate()` could not run the agent, if it could not: a
    /// period of [`Self::periods_s`] that is no `Duration`, or an agent part that does not
    /// validate. The conversions themselves run here too (they saturate, never panic). What
    /// the fuzz target `onboard_config` and its regression tests check of every input.
    pub fn unrunnable(&self) -> Option<String> {
        if let Some((field, secs)) = self
            .periods_s()
            .into_iter()
            .find(|(_, secs)| Duration::try_from_secs_f64(*secs).is_err())
        {
            return Some(format!("`{field}` = {secs} s, which is no Duration"));
        }
        let _ = self.heartbeat_timeout();
        let _ = self.autopilot.approval_max_age();
        self.agent()
            .validate()
            .err()
            .map(|FieldError { field, reason }| {
                format!("the agent's part is invalid: `{field}`: {reason}")
            })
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

    /// `drone`/`mission`, `[autopilot]` and `[gcs]` (and `[gcs.link_loss]`), with `key = value`
    /// in `section` (`""`: the top level).
    fn with(section: &str, key: &str, value: &str) -> String {
        let line = |s: &str| {
            if s == section {
                format!("{key} = {value}\n")
            } else {
                String::new()
            }
        };
        let mut t = format!("drone = \"uav-1\"\nmission = \"m\"\n{}", line(""));
        for s in ["autopilot", "gcs", "gcs.link_loss"] {
            t += &format!("[{s}]\n{}", line(s));
        }
        if !["", "autopilot", "gcs", "gcs.link_loss"].contains(&section) {
            t += &format!("[{section}]\n{}", line(section));
        }
        t
    }

    /// Issue 18: every period, rate and distance the agent converts or flies has a range; a
    /// value out of it (1e300 s passed before and panicked in `Duration::from_secs_f64`) is
    /// refused at load naming `section.field`, the value and the range.
    #[test]
    fn every_period_rate_and_distance_is_range_checked_naming_field_value_and_range() {
        assert!(OnboardConfig::from_toml(&with("", "clock_speedup", "1.0")).is_ok());
        let cases: &[(&str, &str, &[&str])] = &[
            ("", "clock_speedup", &["1e300", "1e-300", "nan"]),
            (
                "autopilot",
                "heartbeat_timeout_s",
                &["1e300", "1e-300", "nan", "inf"],
            ),
            (
                "autopilot",
                "telemetry_rate_hz",
                &["1e300", "1e-300", "-1.0"],
            ),
            ("autopilot", "command_timeout_s", &["1e300", "0.0"]),
            ("autopilot", "setpoint_rate_hz", &["1e300"]),
            ("autopilot", "approval_max_age_s", &["1e300", "1e-300"]),
            ("gcs", "resend_after_s", &["1e300", "1e-300", "nan"]),
            ("gcs", "telemetry_rate_hz", &["1e300", "1e-300", "0.0"]),
            ("gcs", "keep_alive_s", &["65536", "0"]),
            ("gcs.link_loss", "continue_s", &["1e300", "-1.0"]),
            ("gcs.link_loss", "hold_s", &["1e300", "inf"]),
            ("flight", "takeoff_alt_m", &["1e300", "1e-300"]),
            ("flight", "cruise_speed_m_s", &["1e300"]),
            ("flight", "acceptance_radius_m", &["1e300", "1e-300"]),
            ("flight", "camera_swath_m", &["1e300", "1e-300"]),
            ("flight", "inspect_hold_s", &["1e300", "1e-300"]),
            ("flight", "preflight_timeout_s", &["1e300"]),
            ("flight", "return_alt_m", &["1e300"]),
            ("safety", "max_range_m", &["1e300"]),
            ("safety", "fence_margin_m", &["1e300"]),
            ("safety", "reaction_time_s", &["1e300"]),
            ("safety", "return_loiter_s", &["1e300"]),
            ("safety", "return_climb_alt_m", &["1e300"]),
            ("safety", "max_speed_m_s", &["1e300"]),
            ("planner", "inspect_timeout_s", &["1e300", "1e-300"]),
            ("planner", "human_timeout_s", &["1e300", "1e-300"]),
            ("planner", "merge_radius_m", &["1e300"]),
            ("planner", "max_autonomous_detour_min", &["1e300"]),
            ("perception.source", "frame_hz", &["1e300", "1e-300"]),
            ("perception", "max_pose_age_s", &["1e300"]),
        ];
        for (section, key, values) in cases {
            let field = if section.is_empty() {
                key.to_string()
            } else {
                format!("{section}.{key}")
            };
            for v in *values {
                let text = with(section, key, v);
                let e = OnboardConfig::from_toml(&text)
                    .expect_err(&text)
                    .to_string();
                assert!(e.contains(&format!("`{field}`")), "{field} = {v}: {e}");
                // The value and the range (a bound that only says "positive" for NaN or 0 in
                // [safety] and [planner] is the older check, which runs first).
                let said = v.replace("nan", "NaN");
                let value_named = e.contains(&said)
                    || e.contains(&format!("{}", v.parse::<f64>().unwrap_or(f64::NAN)));
                assert!(value_named, "{field} = {v}: {e}");
                assert!(
                    e.contains("is outside [") || e.contains("positive") || e.contains("> 0"),
                    "{field} = {v}: {e}"
                );
            }
        }
        // The two fuzz regressions (onboard/fuzz/regressions/onboard_config/).
        let e = OnboardConfig::from_toml(&with("autopilot", "heartbeat_timeout_s", "1e300"))
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "config field `autopilot.heartbeat_timeout_s`: 1e300 is outside [0.1, 3600] s"
        );
        let e = OnboardConfig::from_toml(&with("gcs", "telemetry_rate_hz", "1e-300"))
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "config field `gcs.telemetry_rate_hz`: 1e-300 is outside [0.01, 100] Hz"
        );
    }

    /// The second line: the conversions themselves never panic, even on a config that was
    /// never validated.
    #[test]
    fn duration_conversions_of_an_unvalidated_config_do_not_panic() {
        let mut c =
            OnboardConfig::new(DroneId::new("uav-1").unwrap(), MissionId::new("m").unwrap());
        c.autopilot.heartbeat_timeout_s = 1e300;
        c.autopilot.telemetry_rate_hz = 1e-300;
        assert_eq!(c.heartbeat_timeout(), Duration::MAX);
        assert_eq!(c.autopilot.approval_max_age(), Duration::MAX);
        c.autopilot.heartbeat_timeout_s = f64::NAN;
        c.autopilot.approval_max_age_s = Some(f64::NAN);
        assert_eq!(c.heartbeat_timeout(), Duration::ZERO);
        assert_eq!(c.autopilot.approval_max_age(), Duration::ZERO);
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
