//! Belief update (Eq. 2 with γ from Eq. 3) and Eq. 1 inference. Target: update < 10 µs.

#![allow(clippy::unwrap_used)] // bench fixtures

use std::hint::black_box;

use cairn_gcs::belief::{Belief, BeliefConfig, BeliefModel, ClueEvidence, eq2};
use cairn_gcs::context::MissionContext;
use cairn_proto::{Level, MissionTime, Strategy, StrategyDistribution};
use criterion::{BatchSize, Criterion, criterion_group, criterion_main};

fn benches(c: &mut Criterion) {
    let ctx: MissionContext =
        serde_json::from_str(include_str!("../examples/lost_girl/briefing.json")).unwrap();
    let model = BeliefModel::embedded(BeliefConfig::default()).unwrap();
    let evidence = model.evidence(&ctx).unwrap();
    let p = StrategyDistribution::from_array([0.10, 0.08, 0.12, 0.05, 0.65]);
    c.bench_function("eq2_update", |b| {
        b.iter(|| eq2(black_box(&p), Strategy::Waterways, black_box(0.8)))
    });
    let belief = Belief::initial(&model, evidence.clone(), MissionTime::ZERO).unwrap();
    let ev = ClueEvidence {
        clue: None,
        relevance: Level::High,
        c_cv: Level::High,
        c_interp: Level::High,
    };
    c.bench_function("belief_apply_clue_with_history", |b| {
        b.iter_batched(
            || belief.clone(),
            |mut bl| {
                bl.apply_clue(Strategy::Waterways, ev.clone(), MissionTime::from_millis(1))
                    .unwrap();
                bl
            },
            BatchSize::SmallInput,
        )
    });
    c.bench_function("eq1_posterior_variable_elimination", |b| {
        b.iter(|| model.posterior(black_box(&evidence)).unwrap())
    });
}

criterion_group!(g, benches);
criterion_main!(g);
