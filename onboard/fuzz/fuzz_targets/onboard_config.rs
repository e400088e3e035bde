//! Any text as `onboard.toml`: `OnboardConfig::from_toml` (parse + `validate()`) returns a
//! config or an error, never panics; and a config it accepts is one the agent can run: every
//! period the agent turns into a `Duration` (`OnboardConfig::periods_s`) is representable,
//! so none of the conversions panics later.
#![no_main]

use std::time::Duration;

use cairn_onboard::config::OnboardConfig;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(cfg) = OnboardConfig::from_toml(text) else {
        return;
    };
    for (field, secs) in cfg.periods_s() {
        assert!(
            Duration::try_from_secs_f64(secs).is_ok(),
            "validated config has `{field}` = {secs} s, which is no Duration"
        );
    }
    let _ = cfg.heartbeat_timeout();
    let _ = cfg.autopilot.approval_max_age();
    let agent = cfg.agent();
    assert!(
        agent.validate().is_ok(),
        "the agent's part of a valid config is invalid"
    );
});
