//! The `cairn-onboard` command line: config checking with field-named errors, and
//! `log summarize` on a real MCAP flight log.

use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_cairn-onboard");

#[test]
fn check_config_accepts_the_example_and_names_bad_fields() {
    let example = concat!(env!("CARGO_MANIFEST_DIR"), "/onboard.example.toml");
    let out = Command::new(BIN)
        .args(["--config", example, "check-config"])
        .output()
        .expect("runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("config OK: drone uav-1"));

    let dir = tempfile::tempdir().expect("tempdir");
    let bad = std::fs::read_to_string(example)
        .expect("example")
        .replace("fence_margin_m = 10.0", "fence_margin_m = -3.0");
    let path = dir.path().join("bad.toml");
    std::fs::write(&path, bad).expect("write");
    let out = Command::new(BIN)
        .args(["--config", path.to_str().expect("utf-8"), "check-config"])
        .output()
        .expect("runs");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("safety.fence_margin_m"), "{err}");
}

#[test]
fn log_summarize_reads_a_flight_log() {
    use cairn_onboard::agent::LogRecord;
    use cairn_onboard::flight_log::FlightLog;
    let dir = tempfile::tempdir().expect("tempdir");
    let mut log = FlightLog::create(dir.path(), "uav-1", "cli").expect("create");
    let rec = |ms, topic, data| LogRecord {
        time: cairn_proto::MissionTime(ms),
        topic,
        data,
    };
    log.write(&rec(
        500,
        "/mission/transition",
        serde_json::json!({"from": "idle", "to": "preflight", "cause": "start command"}),
    ))
    .expect("write");
    log.write(&rec(
        900,
        "/envelope/failsafe",
        serde_json::json!({"action": "hold", "reason": "predicted"}),
    ))
    .expect("write");
    let path = log.finish().expect("finish");
    let out = Command::new(BIN)
        .args(["log", "summarize", path.to_str().expect("utf-8")])
        .output()
        .expect("runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("2 records"), "{text}");
    assert!(
        text.contains("start command") && text.contains("failsafes (1)"),
        "{text}"
    );
}
