//! The deterministic pipeline on one clue, retrieval included (stages 2-7). Target < 20 ms.

#![allow(clippy::unwrap_used)] // bench fixtures

use cairn_gcs::belief::{Belief, BeliefConfig, BeliefModel};
use cairn_gcs::context::MissionContext;
use cairn_gcs::pipeline::{AssessInput, DroneState, Pipeline, PipelineConfig};
use cairn_kb::{KnowledgeBase, LocationType, RetrieverConfig};
use cairn_proto::MissionTime;
use criterion::{Criterion, criterion_group, criterion_main};

fn benches(c: &mut Criterion) {
    let ctx: MissionContext =
        serde_json::from_str(include_str!("../examples/lost_girl/briefing.json")).unwrap();
    let kb = KnowledgeBase::embedded().unwrap();
    let model = BeliefModel::embedded(BeliefConfig::default()).unwrap();
    let belief = Belief::initial(&model, model.evidence(&ctx).unwrap(), MissionTime::ZERO).unwrap();
    // Hybrid retrieval when the MiniLM model is installed ($CAIRN_MODELS, $ORT_DYLIB_PATH),
    // else BM25 alone (printed on stderr below).
    let dense = std::env::var_os("CAIRN_MODELS").is_some();
    let cfg = PipelineConfig {
        retriever: if dense {
            RetrieverConfig::default().with_paths_from(|k| std::env::var_os(k))
        } else {
            RetrieverConfig::bm25_only()
        },
        ..PipelineConfig::default()
    };
    let p = Pipeline::deterministic(kb.clone(), cfg).unwrap();
    let hat = cairn_gcs::scenario::clue_report(
        &ctx,
        kb.clue("red_hat_in_water").unwrap(),
        LocationType::Water,
        0.85,
        None,
        1,
    );
    let cloth = cairn_gcs::scenario::clue_report(
        &ctx,
        kb.clue("red_cloth_in_tree").unwrap(),
        LocationType::Tree,
        0.35,
        Some(2.0),
        2,
    );
    let drone = DroneState::default();
    // Say which retrieval ran (the retriever's own warning needs a tracing subscriber).
    let mode = p
        .assess(&AssessInput {
            ctx: &ctx,
            clue: &hat,
            belief: &belief,
            active: None,
            drone,
        })
        .unwrap()
        .retrieval;
    eprintln!("pipeline bench: retrieval {mode}");
    let required = std::env::var("CAIRN_REQUIRE_EXTERNAL").is_ok_and(|v| v == "1");
    assert!(
        !(dense && required) || mode == "Hybrid",
        "CAIRN_REQUIRE_EXTERNAL=1 but retrieval is {mode}"
    );
    c.bench_function("pipeline_deterministic_red_hat", |b| {
        b.iter(|| {
            p.assess(&AssessInput {
                ctx: &ctx,
                clue: &hat,
                belief: &belief,
                active: None,
                drone,
            })
            .unwrap()
        })
    });
    c.bench_function("pipeline_deterministic_red_cloth_with_stage2", |b| {
        b.iter(|| {
            p.assess(&AssessInput {
                ctx: &ctx,
                clue: &cloth,
                belief: &belief,
                active: None,
                drone,
            })
            .unwrap()
        })
    });
}

criterion_group!(g, benches);
criterion_main!(g);
