//! The `cairn-gcs` binary on the example files.

#![allow(clippy::unwrap_used)] // test fixtures

use std::process::Command;

use serde_json::Value;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_cairn-gcs"))
}

fn ex(p: &str) -> String {
    format!("{}/examples/{p}", env!("CARGO_MANIFEST_DIR"))
}

fn json(args: &[&str]) -> Value {
    let out = bin().args(args).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn belief_prints_eq1_for_both_examples() {
    let g = json(&["belief", "--briefing", &ex("lost_girl/briefing.json")]);
    assert_eq!(g["dominant"], "region");
    let sum: f64 = g["belief"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_f64().unwrap())
        .sum();
    assert!((sum - 1.0).abs() < 1e-9);
    assert_eq!(g["evidence"]["category"], "child_4_6");
    let h = json(&["belief", "--briefing", &ex("hiker/briefing.json")]);
    assert_eq!(h["dominant"], "trail");
}

#[test]
fn assess_gives_the_papers_outcomes_for_the_example_clues() {
    let girl = ex("lost_girl/briefing.json");
    for (clue, kind) in [
        ("doll", "act"),
        ("spectacles", "ignore"),
        ("old_adult_boots", "ignore"),
        ("bicycle", "ignore"),
        ("red_cloth_tree", "act"),
        ("red_hat_water", "ask_human"),
        ("sign_injection", "ignore"),
    ] {
        let v = json(&[
            "assess",
            "--briefing",
            &girl,
            "--clue",
            &ex(&format!("lost_girl/{clue}.json")),
        ]);
        assert_eq!(v["assessment"]["decision"]["kind"], kind, "{clue}");
        let autonomous = kind == "act";
        assert_eq!(
            v["belief_updated"],
            autonomous && clue == "doll",
            "{clue}: only the doll updates the belief at once"
        );
    }
    let v = json(&[
        "assess",
        "--briefing",
        &ex("hiker/briefing.json"),
        "--clue",
        &ex("hiker/backpack_trailhead.json"),
        "--active",
        "region",
    ]);
    assert_eq!(v["assessment"]["plan"]["strategy"], "trail");
    assert!(
        v["belief_after"]["trail"].as_f64().unwrap()
            > v["belief_before"]["trail"].as_f64().unwrap()
    );
}

#[test]
fn assess_accepts_a_saved_belief_and_prints_a_readable_trace() {
    let girl = ex("lost_girl/briefing.json");
    // Save the belief after the doll, then assess the red hat from it.
    let v = json(&[
        "assess",
        "--briefing",
        &girl,
        "--clue",
        &ex("lost_girl/doll.json"),
    ]);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("belief.json");
    std::fs::write(&path, serde_json::to_string(&v["belief_state"]).unwrap()).unwrap();
    let out = bin()
        .args([
            "assess",
            "--briefing",
            &girl,
            "--clue",
            &ex("lost_girl/red_hat_water.json"),
            "--belief",
            path.to_str().unwrap(),
            "--pretty",
        ])
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("Decision: AskHuman"), "{text}");
    assert!(text.contains("γ = α = 0.800 on waterways"), "{text}");
    assert!(text.contains("Stage 2 (reclassify) [skipped]"), "{text}");
}

#[test]
fn bad_input_fails_with_a_message_naming_the_problem() {
    let girl = ex("lost_girl/briefing.json");
    let out = bin()
        .args(["assess", "--briefing", &girl, "--clue", &girl])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("clue"));
    let out = bin()
        .args([
            "assess",
            "--briefing",
            &girl,
            "--clue",
            &ex("lost_girl/doll.json"),
            "--reasoner",
            "magic",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr)
            .contains("expected deterministic, openai:URL, local or local:PATH")
    );
}

#[test]
fn the_example_config_is_the_default_and_bad_fields_are_named() {
    let out = bin().arg("default-config").output().unwrap();
    assert!(out.status.success());
    let example = std::fs::read_to_string(ex("../gcs.example.toml")).unwrap();
    assert_eq!(
        String::from_utf8(out.stdout).unwrap(),
        example,
        "regenerate with `cairn-gcs default-config > gcs/gcs.example.toml`"
    );
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[belief]\nlambda = 1.5\n").unwrap();
    let out = bin()
        .args([
            "--config",
            bad.to_str().unwrap(),
            "belief",
            "--briefing",
            &ex("lost_girl/briefing.json"),
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("`lambda`"));
}
