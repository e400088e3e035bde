//! Any text as `onboard.toml`: `OnboardConfig::from_toml` (parse + `validate()`) returns a
//! config or an error, never panics; and a config it accepts is one the agent can run: every
//! period the agent turns into a `Duration` (`OnboardConfig::periods_s`) is representable,
//! so none of the conversions panics later.
#![no_main]

use cairn_onboard::config::OnboardConfig;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(cfg) = OnboardConfig::from_toml(text) else {
        return;
    };
    if let Some(why) = cfg.unrunnable() {
        panic!("a validated config cannot run the agent: {why}");
    }
});
