//! Inputs the fuzz target `onboard_config` (`onboard/fuzz`, README "Fuzzing") found, kept in
//! `onboard/fuzz/regressions/<target>/`: each must now be handled as the target demands (no
//! panic; a config that is accepted converts every period to a `Duration`).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use cairn_onboard::config::OnboardConfig;

fn regressions(target: &str) -> Vec<(String, Vec<u8>)> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz/regressions")
        .join(target);
    let mut out: Vec<(String, Vec<u8>)> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            (name, std::fs::read(&p).unwrap())
        })
        .collect();
    out.sort();
    out
}

/// What `onboard/fuzz/fuzz_targets/onboard_config.rs` checks of one input: `from_toml`
/// returns (no panic), and an accepted config has every period the agent converts
/// representable, and the conversions run. Returns the error of a refused input.
fn fuzz_property(data: &[u8]) -> Option<String> {
    let text = std::str::from_utf8(data).ok()?;
    let cfg = match OnboardConfig::from_toml(text) {
        Ok(c) => c,
        Err(e) => return Some(e.to_string()),
    };
    if let Some(why) = cfg.unrunnable() {
        panic!("a validated config cannot run the agent: {why}");
    }
    None
}

/// Issue 18: `heartbeat_timeout_s = 1e300` and `[gcs] telemetry_rate_hz = 1e-300` passed
/// `validate()`, then `Duration::from_secs_f64` panicked (`heartbeat_timeout()`, the agent's
/// telemetry interval). Both are now refused at load, naming the field, value and range.
#[test]
fn onboard_config_regressions_are_refused_at_load_naming_field_and_range() {
    let inputs = regressions("onboard_config");
    assert!(inputs.len() >= 2, "{inputs:?}");
    for (name, data) in &inputs {
        let e = fuzz_property(data).unwrap_or_else(|| panic!("{name} was accepted"));
        let expected = match name.as_str() {
            "heartbeat_timeout_too_long.toml" => {
                "`autopilot.heartbeat_timeout_s`: 1e300 is outside [0.1, 3600] s"
            }
            "telemetry_rate_too_low.toml" => {
                "`gcs.telemetry_rate_hz`: 1e-300 is outside [0.01, 100] Hz"
            }
            _ => "is outside [",
        };
        assert!(e.contains(expected), "{name}: {e}");
    }
}

/// The seeds (valid configs) still pass the target's property.
#[test]
fn onboard_config_seeds_are_accepted_and_convert() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fuzz/seeds/onboard_config");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        let data = std::fs::read(&p).unwrap();
        if let Some(err) = fuzz_property(&data) {
            panic!("seed {} refused: {err}", p.display());
        }
        n += 1;
    }
    assert!(n > 0);
}
