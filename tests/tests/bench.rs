//! A handful of benchmark missions through the in-process harness (`cairn bench missions`
//! flies 300 per method in release; this checks the harness's behaviour quickly).

use cairn::bench::methods::Method;
use cairn::bench::{self, BenchConfig, report};

#[test]
fn six_missions_per_method_terminate_safely_and_finds_are_timed() {
    let cfg = BenchConfig {
        missions: 6,
        seed: 11,
        drones: 3,
        time_limit_min: 20.0,
        ..BenchConfig::default()
    };
    let run = bench::run(&cfg, |_, _| {}).expect("the benchmark runs");
    assert_eq!(run.results.len(), 6 * Method::ALL.len());
    let limit_s = cfg.time_limit_min * 60.0;
    for r in &run.results {
        // Every mission of every method ends: found, false find, all drones down, or limit.
        assert!(r.sim_s <= limit_s + 1.0, "{r:?}");
        assert!(r.sim_s > 0.0);
        assert_eq!(r.safety_violations, 0, "envelope breach in truth: {r:?}");
        if r.found {
            let t = r.time_to_find_s.expect("a find has a time");
            assert!(t > 0.0 && t <= limit_s + 1.0, "{r:?}");
            // Nobody finds the person before a camera has seen them.
            let seen = r.person_first_seen_s.expect("found means seen");
            assert!(seen <= t, "{r:?}");
        } else {
            assert!(r.time_to_find_s.is_none() || r.false_find, "{r:?}");
        }
        // Drones flew: every method takes off and searches.
        assert!(r.distance_km > 0.5, "{r:?}");
    }
    // CAIRN's clues go through the GCS pipeline: some are reported in six missions.
    let cairn: Vec<_> = run
        .results
        .iter()
        .filter(|r| r.method == Method::Cairn)
        .collect();
    assert!(cairn.iter().map(|r| r.clues_reported).sum::<u64>() > 0);
    assert!(cairn.iter().map(|r| r.detections).sum::<u64>() > 0);
    // The table has a row per method with the counts.
    let md = report::markdown(&run);
    for m in Method::ALL {
        assert!(md.contains(&format!("| {} | 6 |", m.name())), "{md}");
    }
    let svg = report::svg(&run);
    assert!(svg.starts_with("<svg") && svg.contains("cairn"));
}

/// Issue 20: `cairn bench missions --methods cairn --missions 23 --seed 5167` once spun one
/// core forever on mission index 22 (seed 5189). It must end within its time limit, and a
/// hang fails this test after five minutes instead of stalling CI.
#[test]
fn the_mission_that_once_never_ended_ends_within_its_limit() {
    let cfg = BenchConfig {
        missions: 23,
        seed: 5167,
        ..BenchConfig::default()
    };
    let (tx, rx) = std::sync::mpsc::channel();
    let c = cfg.clone();
    std::thread::spawn(move || {
        let kb = cairn_kb::KnowledgeBase::embedded().expect("kb");
        let maps = bench::missions::load_maps().expect("maps");
        let list = bench::missions::generate(&maps, &kb, c.missions, c.seed, &c.generator())
            .expect("missions");
        let m = &list[22];
        assert_eq!(m.seed, 5189, "the generator still makes the same mission");
        let _ = tx.send(bench::fly(&c, &maps, &kb, m, Method::Cairn));
    });
    let r = rx
        .recv_timeout(std::time::Duration::from_secs(300))
        .expect("mission 22 of seed 5167 ends (it hung before)")
        .expect("the mission flies");
    assert!(r.sim_s <= cfg.time_limit_min * 60.0 + 1.0, "{r:?}");
    assert_eq!(r.safety_violations, 0, "{r:?}");
}
