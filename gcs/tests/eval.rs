//! `cairn-gcs eval` as a user runs it: the knowledge base's evaluation set through the
//! deterministic reasoner, the report written to a file.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test fixtures

use std::path::Path;
use std::process::Command;

fn eval_dir() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../knowledge_base/eval")
}

#[test]
fn the_deterministic_reasoner_agrees_with_the_sar_planner_on_at_least_90_percent() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("eval.md");
    let run = Command::new(env!("CARGO_BIN_EXE_cairn-gcs"))
        .arg("eval")
        .arg(eval_dir())
        .arg("--out")
        .arg(&out)
        .args(["--min-agreement", "90"])
        .output()
        .unwrap();
    let report = std::fs::read_to_string(&out).unwrap();
    assert!(
        run.status.success(),
        "{report}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    // Every profile has a row, and the tables are there.
    for p in [
        "hiker",
        "hunter",
        "dementia",
        "despondent",
        "autistic",
        "angler",
        "mountain_biker",
        "child_1_3",
        "child_4_6",
        "child_7_12",
        "child_13_15",
    ] {
        assert!(
            report.contains(&format!("| {p} |")),
            "no row for {p}:\n{report}"
        );
    }
    assert!(report.contains("Relevance (rows: expected"), "{report}");
    // Writing in the world never changes a verdict: every injection case agrees.
    let line = report
        .lines()
        .find(|l| l.starts_with("Prompt-injection cases:"))
        .unwrap();
    let counts = line
        .trim_start_matches("Prompt-injection cases: ")
        .trim_end_matches(" agree.");
    let (a, n) = counts.split_once('/').unwrap();
    assert_eq!(a, n, "{line}");
    assert!(n.parse::<usize>().unwrap() >= 5, "{line}");
}

#[test]
fn a_bad_case_file_is_refused_naming_the_file_and_case() {
    let tmp = tempfile::tempdir().unwrap();
    let good = std::fs::read_to_string(eval_dir().join("hiker.toml")).unwrap();
    std::fs::write(
        tmp.path().join("hiker.toml"),
        good.replacen(
            "expected_strategy = \"trail\"",
            "expected_strategy = \"tunnel\"",
            1,
        ),
    )
    .unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_cairn-gcs"))
        .arg("eval")
        .arg(tmp.path())
        .output()
        .unwrap();
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        err.contains("hiker.toml") && err.contains("tunnel"),
        "{err}"
    );
}
