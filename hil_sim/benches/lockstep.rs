//! Lockstep throughput: 7 vehicles at 50 Hz physics flying a survey, every telemetry frame
//! serialised. Target (issue 3): a 60-minute mission in under 2 s (>= 1800x real time).
//! One iteration = 5 simulated minutes, so the 60-minute time is 12x the reported time.

use cairn_sim::SimConfig;
use cairn_sim::bench::lockstep_mission;
use criterion::{Criterion, criterion_group, criterion_main};

fn lockstep(c: &mut Criterion) {
    let cfg = SimConfig {
        vehicles: 7,
        physics_hz: 50.0,
        ..SimConfig::default()
    };
    let mut g = c.benchmark_group("lockstep");
    g.sample_size(10);
    g.bench_function("7_vehicles_50hz_5_sim_minutes_full_telemetry", |b| {
        b.iter(|| lockstep_mission(cfg.clone(), 5.0).expect("bench mission"))
    });
    g.finish();
}

criterion_group!(benches, lockstep);
criterion_main!(benches);
