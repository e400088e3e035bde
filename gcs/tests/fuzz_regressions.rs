//! Inputs the fuzz targets (`gcs/fuzz`, README "Fuzzing") crashed on, kept in
//! `gcs/fuzz/regressions/<target>/`.

use cairn_gcs::config::GcsConfig;
use cairn_gcs::pipeline::repair::{Fix, repair};
use cairn_gcs::pipeline::types::{self, SafetyOpinion};
use cairn_gcs::reasoner::local::grammar::{Grammar, Matcher, Refine};

fn regression(target: &str, name: &str) -> Vec<u8> {
    let path = format!(
        "{}/fuzz/regressions/{target}/{name}",
        env!("CARGO_MANIFEST_DIR")
    );
    std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// A well-formed answer whose string held ``` was unwrapped as if fenced, and refused.
#[test]
fn a_json_answer_with_backticks_in_a_string_is_kept_as_it_is() {
    let raw = String::from_utf8(regression(
        "repair",
        "json_object_with_backticks_in_a_string",
    ))
    .expect("UTF-8");
    let plain: serde_json::Value = serde_json::from_str(raw.trim()).expect("the input is JSON");
    let (v, fixes) = repair(&raw).expect("a JSON object is accepted");
    // Only the enum spelling (`strategy`) may change.
    assert_eq!(fixes, [Fix::EnumCase]);
    let keys = |v: &serde_json::Value| v.as_object().map(|o| o.keys().cloned().collect::<Vec<_>>());
    assert_eq!(keys(&v), keys(&plain));
    assert_eq!(v["cited"], plain["cited"]);
    let (v, fixes) = repair(r#"{"rationale":"run ```ls``` first","vote":"approve"}"#).unwrap();
    assert!(fixes.is_empty(), "{fixes:?}");
    assert_eq!(v["rationale"], "run ```ls``` first");
}

/// With no retrieved entry to cite, every stage schema with `cited` failed to compile
/// ("no usable enum value") instead of allowing only `cited: []`.
#[test]
fn a_stage_schema_compiles_when_nothing_may_be_cited() {
    let input = regression("grammar", "advocate_schema_with_no_cited_ids");
    let r = Refine {
        cited: Vec::new(),
        ..Refine::default()
    };
    let g = Grammar::from_schema(&types::schema_of::<SafetyOpinion>(), &r)
        .expect("compiles with no citable ids");
    let m = Matcher::new(&g);
    let doc = br#"{"rationale":"Safe.","vote":"approve","cited":[],"concerns":[]}"#;
    assert!(m.accepts(doc), "{}", String::from_utf8_lossy(&input[4..]));
    let mut done = m.clone();
    assert!(done.feed_all(doc) && done.is_done());
    assert!(!m.accepts(br#"{"rationale":"Safe.","vote":"approve","cited":["x"#));
}

/// Found by the `grammar` target (input `plan_one_drone_two_tasks`: a mission of 1 drone,
/// plans of at most 2 tasks): the plan grammar let each of 2 tasks take 1 drone, a plan the
/// pipeline's validation refuses ("the tasks use 2 drones, the mission has 1"). A plan now
/// holds no more tasks than the mission has drones.
#[test]
fn a_plan_grammar_never_uses_more_drones_than_the_mission_has() {
    let input = regression("grammar", "plan_one_drone_two_tasks");
    // The target's header: byte 0 picks the plan stage, bytes 2-3 two tasks and one drone.
    assert_eq!(
        (input[0] % 8, 1 + (input[2] >> 6), 1 + (input[3] & 0x0f)),
        (3, 2, 1)
    );
    let one = Refine {
        features: vec!["Lake".into()],
        bbox: Some((44.10, -71.20, 44.12, -71.18)),
        max_drones: 1,
        max_tasks: 2,
        ..Refine::default()
    };
    assert_eq!((one.plan_tasks(), one.drones_per_task()), (1, 1));
    let g = Grammar::from_schema(&types::schema_of::<types::PlanOutput>(), &one)
        .expect("the plan schema compiles");
    let mut m = Matcher::new(&g);
    let first = br#"{"rationale":"Trails first.","strategy":"trail","cited":[],"tasks":[{"action":"area_sweep","altitude_m":10,"drones":1,"feature":"Lake","lat":44.1,"lon":-71.18,"radius_m":10"#;
    assert!(m.feed_all(first), "the first task is a valid prefix");
    assert!(m.accepts(b"}]"), "one task closes the plan");
    assert!(!m.accepts(b"},"), "a second task would need a second drone");
    // With drones to spare, two tasks share them.
    let three = Refine {
        max_drones: 3,
        ..one
    };
    assert_eq!((three.plan_tasks(), three.drones_per_task()), (2, 1));
    let four = Refine {
        max_drones: 4,
        ..three
    };
    assert_eq!((four.plan_tasks(), four.drones_per_task()), (2, 2));
}

/// Found by the `grammar` target (input `top_level_number_with_all_fraction_digits`: any
/// JSON schema, here a top-level `number`): after `-0.000000` no byte was allowed (the
/// fraction was full and nothing follows a document) yet the matcher did not call the
/// document done, a dead end. A complete top-level number that cannot grow is the end.
#[test]
fn a_top_level_number_that_cannot_grow_is_a_complete_document() {
    let input = regression("grammar", "top_level_number_with_all_fraction_digits");
    // The target's header: byte 0 picks "any JSON schema", then the schema up to a NUL.
    assert_eq!(input[0] % 8, 7);
    let rest = &input[4..];
    let nul = rest
        .iter()
        .position(|&b| b == 0)
        .expect("schema, NUL, walk");
    let schema: serde_json::Value = serde_json::from_slice(&rest[..nul]).expect("JSON schema");
    assert_eq!(schema["type"], "number");
    let g = Grammar::from_schema(&schema, &Refine::default()).expect("compiles");
    let mut m = Matcher::new(&g);
    assert!(m.feed_all(b"-0.00000"));
    assert!(!m.is_done(), "a sixth fraction digit may still come");
    assert!(m.feed_all(b"0"));
    assert!(m.is_done(), "nothing can follow -0.000000");
    let mut int = Matcher::new(&g);
    assert!(int.feed_all(b"12") && !int.is_done(), "12 may still grow");
}

/// Issue 18 (found by review, the `gcs_config` target's property): `[reasoning]
/// stage_deadline_s = 1e300` passed `validate()` and `deadline()` panicked in
/// `Duration::from_secs_f64`; `[mission] unattended.after_s = 1e300` passed and the approval
/// deadline overflowed. Both are refused naming the field and the range; what the target
/// then derives does not panic.
#[test]
fn gcs_config_out_of_range_periods_are_refused_naming_field_and_range() {
    let text = |name: &str| String::from_utf8(regression("gcs_config", name)).expect("UTF-8");
    let cfg: GcsConfig = toml::from_str(&text("stage_deadline_too_long.toml")).unwrap();
    let e = cfg.reasoning.validate().unwrap_err().to_string();
    assert!(
        e.contains("`reasoning.stage_deadline_s`: 1e300 is outside [0.01, 3600] s"),
        "{e}"
    );
    let _ = cfg.reasoning.deadline();
    let cfg: GcsConfig = toml::from_str(&text("unattended_after_too_long.toml")).unwrap();
    let e = cfg.mission.validate().unwrap_err().to_string();
    assert!(
        e.contains("mission.unattended.after_s: 1e300 is outside [0, 86400] s"),
        "{e}"
    );
}
