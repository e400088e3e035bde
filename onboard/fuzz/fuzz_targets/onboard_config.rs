//! Any text as `onboard.toml`: `OnboardConfig::from_toml` (parse + `validate()`) returns a
//! config or an error, never panics; and a config it accepts is one the agent can run: every
//! period the agent turns into a `Duration` (the config's own `heartbeat_timeout()` and
//! `approval_max_age()`, and the conversions in agent.rs, gcs_link.rs, planner.rs,
//! mission.rs and perception/worker.rs) is representable, so none of them panics later.
#![no_main]

use std::time::Duration;

use cairn_onboard::config::OnboardConfig;
use libfuzzer_sys::fuzz_target;

fn representable(field: &str, secs: f64) {
    assert!(
        Duration::try_from_secs_f64(secs).is_ok(),
        "validated config has `{field}` = {secs} s, which is no Duration"
    );
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(cfg) = OnboardConfig::from_toml(text) else {
        return;
    };
    let a = &cfg.autopilot;
    representable("autopilot.heartbeat_timeout_s", a.heartbeat_timeout_s);
    representable(
        "autopilot.approval_max_age_s (or 1 / telemetry_rate_hz)",
        a.approval_max_age_s.unwrap_or(1.0 / a.telemetry_rate_hz),
    );
    let _ = cfg.heartbeat_timeout();
    let _ = a.approval_max_age();
    let g = &cfg.gcs;
    representable("gcs.resend_after_s", g.resend_after_s);
    representable("1 / gcs.telemetry_rate_hz", 1.0 / g.telemetry_rate_hz);
    representable(
        "gcs.link_loss.continue_s + hold_s",
        g.link_loss.continue_s + g.link_loss.hold_s,
    );
    representable("flight.inspect_hold_s", cfg.flight.inspect_hold_s);
    representable("planner.inspect_timeout_s", cfg.planner.inspect_timeout_s);
    representable("planner.human_timeout_s", cfg.planner.human_timeout_s);
    if cfg.perception.enabled {
        representable(
            "1 / perception.source.frame_hz",
            1.0 / cfg.perception.source.frame_hz,
        );
        representable("perception.max_pose_age_s", cfg.perception.max_pose_age_s);
    }
    let agent = cfg.agent();
    assert!(
        agent.validate().is_ok(),
        "the agent's part of a valid config is invalid"
    );
});
