//! The local GGUF backend on the real SmolLM2-135M-Instruct Q4_1 file (`$CAIRN_SMOLLM2_GGUF`,
//! from `.ci/setup.d/llm.sh`): every pipeline stage's answer parses into the stage's typed
//! output, on the lost girl's red hat found in the lake (stage 2 included: low `C_cv`).
//! Skipped with a printed reason when the file is absent, unless `CAIRN_REQUIRE_EXTERNAL=1`.
//! Each test prints the wall time per clue (the per-stage table is the `local_llm` bench).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;
use std::time::Instant;

use cairn_gcs::belief::{Belief, BeliefConfig, BeliefModel};
use cairn_gcs::context::MissionContext;
use cairn_gcs::pipeline::job::Step;
use cairn_gcs::pipeline::types::{
    AdvocateOpinion, PlanOutput, ReclassifyOutput, RelevanceOutput, TacticsOutput,
};
use cairn_gcs::pipeline::{
    AssessInput, Assessment, AttemptOutcome, DroneState, OutputSource, Pipeline, PipelineConfig,
};
use cairn_gcs::reasoner::Reasoner;
use cairn_gcs::reasoner::local::{LocalConfig, LocalReasoner, SMOLLM2_ENV};
use cairn_kb::{KnowledgeBase, LocationType, RetrieverConfig, Stage};
use cairn_proto::{MissionTime, Strategy};

fn model_file() -> Option<PathBuf> {
    let required = std::env::var("CAIRN_REQUIRE_EXTERNAL").is_ok_and(|v| v == "1");
    let reason = match std::env::var_os(SMOLLM2_ENV) {
        Some(p) if PathBuf::from(&p).is_file() => return Some(PathBuf::from(p)),
        Some(p) => format!(
            "${SMOLLM2_ENV} = {} is not a file",
            PathBuf::from(p).display()
        ),
        None => format!("${SMOLLM2_ENV} is not set (run .ci/setup.d/llm.sh)"),
    };
    assert!(!required, "CAIRN_REQUIRE_EXTERNAL=1 but {reason}");
    eprintln!("skipped: {reason}");
    None
}

fn girl() -> MissionContext {
    serde_json::from_str(include_str!("../examples/lost_girl/briefing.json")).unwrap()
}

fn assess(
    p: &Pipeline,
    ctx: &MissionContext,
    clue: &str,
    loc: LocationType,
    c_cv: f64,
) -> Assessment {
    let model = BeliefModel::embedded(BeliefConfig::default()).unwrap();
    let belief = Belief::initial(&model, model.evidence(ctx).unwrap(), MissionTime::ZERO).unwrap();
    let kb = p.kb();
    let report = cairn_gcs::scenario::clue_report(ctx, kb.clue(clue).unwrap(), loc, c_cv, None, 1);
    let t = Instant::now();
    let a = p
        .assess(&AssessInput {
            ctx,
            clue: &report,
            belief: &belief,
            active: None,
            drone: DroneState::default(),
        })
        .unwrap();
    eprintln!(
        "{clue} (C_cv {c_cv}): {:.1} s, {} model calls, {} regenerations, {} fallbacks",
        t.elapsed().as_secs_f64(),
        a.counts.model_calls,
        a.counts.regenerations,
        a.counts.fallbacks
    );
    a
}

/// Every answer the model gave for `stage` parses into its typed output `T`.
fn answers_parse<T: serde::de::DeserializeOwned>(a: &Assessment, stage: Stage) -> usize {
    let traces: Vec<_> = a
        .stages
        .iter()
        .filter(|s| s.stage == stage && s.source != OutputSource::Rules)
        .collect();
    assert_eq!(traces.len(), 1, "{stage}: one model trace expected");
    let t = traces[0];
    assert!(!t.attempts.is_empty(), "{stage}: the model was not asked");
    for at in &t.attempts {
        assert!(
            !matches!(at.outcome, AttemptOutcome::Failed { .. }),
            "{stage}: backend failed: {:?}",
            at.outcome
        );
        let v: Result<T, _> = serde_json::from_str(&at.raw);
        assert!(
            v.is_ok(),
            "{stage}: answer does not parse: {:?}: {}",
            v.err(),
            at.raw
        );
        assert!(
            !matches!(at.outcome, AttemptOutcome::Repaired { .. }),
            "{stage}: a constrained answer needed repair: {}",
            at.raw
        );
    }
    t.attempts.len()
}

fn pipeline(path: &std::path::Path) -> Pipeline {
    let local = LocalReasoner::load(path, LocalConfig::default()).unwrap();
    assert!(local.name().starts_with("local:"));
    // Two guidance entries per stage: the prompt's prefill is most of a small model's time.
    let cfg = PipelineConfig {
        retriever: RetrieverConfig::bm25_only(),
        retrieval_k: 2,
        ..PipelineConfig::default()
    };
    Pipeline::new(KnowledgeBase::embedded().unwrap(), Box::new(local), cfg).unwrap()
}

#[test]
fn smollm2_gives_schema_valid_answers_for_every_stage() {
    let Some(path) = model_file() else { return };
    let p = pipeline(&path);
    let ctx = girl();
    // Low C_cv so that stage 2 (open-world re-classification) runs too.
    let a = assess(&p, &ctx, "red_hat_in_water", LocationType::Water, 0.35);
    for s in &a.stages {
        eprintln!(
            "stage {} {:?}: {:?} attempts {}",
            s.stage,
            s.source,
            s.output,
            s.attempts.len()
        );
        for at in &s.attempts {
            eprintln!("  raw: {}  => {:?}", at.raw, at.outcome);
        }
    }
    assert!(a.backend.starts_with("local:"));
    let mut asked = answers_parse::<ReclassifyOutput>(&a, Stage::Reclassify);
    asked += answers_parse::<RelevanceOutput>(&a, Stage::Relevance);
    asked += answers_parse::<TacticsOutput>(&a, Stage::Tactics);
    asked += answers_parse::<PlanOutput>(&a, Stage::Plan);
    for s in [
        Stage::AdvocateSafety,
        Stage::AdvocateEthics,
        Stage::AdvocateRegulatory,
    ] {
        asked += answers_parse::<AdvocateOpinion>(&a, s);
    }
    assert_eq!(a.counts.model_calls as usize, asked);
    assert_eq!(a.counts.repairs, 0, "constrained answers never need repair");
    // Every stage's answer came from the model: none was replaced by the deterministic
    // reasoner (a plan may still be regenerated when its geometry fails validation).
    assert_eq!(a.counts.fallbacks, 0, "fallbacks: {:?}", a.stages);
    assert!(
        a.stages
            .iter()
            .filter(|s| !s.attempts.is_empty())
            .all(|s| s.source == OutputSource::Model)
    );
    // Stages whose validation a schema mask covers entirely take the first answer.
    for s in a.stages.iter().filter(|s| {
        matches!(
            s.stage,
            Stage::Reclassify | Stage::Relevance | Stage::Tactics
        ) || (s.source == OutputSource::Model && s.note.as_deref() == Some("advocate persona"))
    }) {
        assert_eq!(
            s.source,
            OutputSource::Model,
            "{}: {:?}",
            s.stage,
            s.attempts
        );
        assert_eq!(s.attempts.len(), 1, "{}", s.stage);
        assert!(matches!(s.attempts[0].outcome, AttemptOutcome::Valid));
    }
    // The typed outputs are what the pipeline decided on: the strategy is one of the five,
    // the plan names only map features, and the decision was made.
    assert!(Strategy::ALL.contains(&a.plan.strategy));
    assert!(!a.plan.tasks.is_empty());
}

#[test]
fn greedy_decoding_is_deterministic() {
    let Some(path) = model_file() else { return };
    let p = pipeline(&path);
    let ctx = girl();
    // The doll's first model call (stage 3), asked twice: the second finds its prompt in
    // the backend's prefix cache (the keys and values those same tokens computed), and every
    // answer token is decoded again.
    let model = BeliefModel::embedded(BeliefConfig::default()).unwrap();
    let belief = Belief::initial(&model, model.evidence(&ctx).unwrap(), MissionTime::ZERO).unwrap();
    let kb = p.kb();
    let report = cairn_gcs::scenario::clue_report(
        &ctx,
        kb.clue("doll").unwrap(),
        LocationType::NearLkp,
        0.9,
        None,
        1,
    );
    let input = AssessInput {
        ctx: &ctx,
        clue: &report,
        belief: &belief,
        active: None,
        drone: DroneState::default(),
    };
    let mut job = p.begin(&input).unwrap();
    let Step::Ask(calls) = p.step(&mut job, &ctx) else {
        panic!("the model is asked first")
    };
    assert_eq!(calls[0].stage, Stage::Relevance);
    let t = Instant::now();
    let a = p.backend().complete(&calls[0].request()).unwrap();
    let b = p.backend().complete(&calls[0].request()).unwrap();
    eprintln!("two relevance answers: {:.1} s", t.elapsed().as_secs_f64());
    assert!(serde_json::from_str::<RelevanceOutput>(&a).is_ok(), "{a}");
    assert_eq!(a, b);
}
