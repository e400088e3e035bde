//! The README's main command the way a newcomer runs it: the `cairn` binary, output
//! redirected to files (as in CI logs, `| tee` or a journal). A healthy run prints no ERROR or
//! WARN line, prints every key event as a plain line, brings the whole swarm home, and writes
//! a report a SAR coordinator can read.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a panic is a test failure

use std::process::{Command, Stdio};

#[test]
fn the_main_command_runs_clean_with_its_output_in_a_file() {
    let dir = tempfile::tempdir().unwrap();
    let report = dir.path().join("mission-report");
    let stdout_path = dir.path().join("stdout.txt");
    let stderr_path = dir.path().join("stderr.txt");
    let status = Command::new(env!("CARGO_BIN_EXE_cairn"))
        .args([
            "mission",
            "--scenario",
            "lost-girl",
            "--speedup",
            "20",
            "--report",
        ])
        .arg(&report)
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&stdout_path).unwrap())
        .stderr(std::fs::File::create(&stderr_path).unwrap())
        .status()
        .expect("cairn runs");
    let stdout = std::fs::read_to_string(&stdout_path).unwrap();
    let stderr = std::fs::read_to_string(&stderr_path).unwrap();
    assert!(
        status.success(),
        "exit {status:?}\n--- stdout\n{stdout}\n--- stderr\n{stderr}"
    );

    // Nothing alarming on a healthy run, on either stream.
    for (name, text) in [("stdout", &stdout), ("stderr", &stderr)] {
        let alarms: Vec<&str> = text
            .lines()
            .filter(|l| l.contains("ERROR") || l.contains("WARN"))
            .collect();
        assert!(
            alarms.is_empty(),
            "{name} has ERROR/WARN lines:\n{}",
            alarms.join("\n")
        );
    }
    assert!(
        !stdout.contains('\u{1b}'),
        "terminal escapes in a file:\n{stdout}"
    );

    // The key events as plain lines, not only the last two.
    for want in [
        "mission started",
        "clue ",
        "decision on ",
        "approval ",
        "PERSON FOUND",
        "search ended: the person is found",
        "landed",
        "Recall: 7/7 drones landed at home, 0 lost.",
    ] {
        assert!(stdout.contains(want), "stdout lacks {want:?}:\n{stdout}");
    }
    assert!(
        !stdout.contains("LOST"),
        "a drone lost on a normal end:\n{stdout}"
    );

    // The report reads like a coordinator's.
    let timeline = std::fs::read_to_string(report.join("timeline.md")).unwrap();
    assert!(!timeline.contains('{'), "JSON in timeline.md:\n{timeline}");
    assert!(!timeline.contains("drone_lost") && !timeline.contains(" LOST"));
    let summary = std::fs::read_to_string(report.join("summary.md")).unwrap();
    let first = summary
        .lines()
        .find(|l| !l.trim().is_empty() && !l.starts_with('#'))
        .unwrap_or_default();
    assert!(
        first.starts_with("**FOUND** at ") && first.contains("m from the LKP, bearing"),
        "{summary}"
    );
    assert!(
        summary.contains("7/7 drones landed at home, 0 lost"),
        "{summary}"
    );
    assert!(summary.contains("needed a human"), "{summary}");
    assert!(summary.contains("- Safety: "), "{summary}");
    let svg = std::fs::read_to_string(report.join("belief.svg")).unwrap();
    assert!(
        svg.contains("class=\"tick-x\""),
        "belief.svg has its time ticks"
    );
}

/// Issue 19: `cairn mission --map FILE` flies a mission generated on any map in the format
/// (here one `cairn-sim gen-map` would write), with the profile named; the scenario it flew is
/// in the report. A profile that does not exist is refused with the list.
#[test]
fn a_mission_flies_on_a_map_given_by_file() {
    let dir = tempfile::tempdir().unwrap();
    let map = dir.path().join("farm.geojson");
    let data = cairn_sim::world::procedural::generate(
        "farmland-water".parse().unwrap(),
        5,
        cairn_proto::LatLon::new(47.3, 8.5),
        2.0,
    );
    std::fs::write(&map, cairn_sim::world::procedural::to_geojson(&data)).unwrap();
    let report = dir.path().join("report");
    let out = Command::new(env!("CARGO_BIN_EXE_cairn"))
        .args(["mission", "--map"])
        .arg(&map)
        .args(["--profile", "hiker", "--drones", "3", "--speedup", "40"])
        .args(["--time-limit-min", "4", "--report"])
        .arg(&report)
        .stdin(Stdio::null())
        .output()
        .expect("cairn runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    // Found (0) or not within four minutes (2); never a crash or a recall timeout (3).
    assert!(
        matches!(out.status.code(), Some(0 | 2)),
        "exit {:?}\n--- stdout\n{stdout}\n--- stderr\n{stderr}",
        out.status
    );
    let scenario = std::fs::read_to_string(report.join("scenario.toml")).unwrap();
    assert!(scenario.contains("farm.geojson"), "{scenario}");
    assert!(scenario.contains("hiker"), "{scenario}");
    let summary = std::fs::read_to_string(report.join("summary.md")).unwrap();
    assert!(summary.contains("uav-3"), "{summary}");

    let out = Command::new(env!("CARGO_BIN_EXE_cairn"))
        .args(["mission", "--map"])
        .arg(&map)
        .args(["--profile", "astronaut", "--report"])
        .arg(dir.path().join("r2"))
        .output()
        .expect("cairn runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("astronaut") && stderr.contains("hiker"),
        "{stderr}"
    );
}
