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

/// Issue 19: the benchmark flies the user's own map files and procedural maps, reports per
/// map group and per map with paired intervals; issue 20: a mission over its budget is a
/// reported failure with its seed, map, profile and last messages, not a stalled run.
#[test]
fn user_and_procedural_maps_are_benchmarked_and_a_mission_over_budget_is_reported() {
    use bench::missions::MapSpec;
    let dir = tempfile::tempdir().expect("tempdir");
    // A user's map: a procedural park-shore map written to a file, read back by path.
    let user = cairn_sim::world::procedural::generate(
        "park-shore".parse().expect("kind"),
        42,
        cairn_proto::LatLon::new(52.0, 5.0),
        2.5,
    );
    let file = dir.path().join("my_park.geojson");
    std::fs::write(&file, cairn_sim::world::procedural::to_geojson(&user)).expect("write");
    let cfg = BenchConfig {
        missions: 4,
        seed: 3,
        drones: 3,
        time_limit_min: 8.0,
        methods: vec![Method::Cairn, Method::Grid],
        maps: vec![
            MapSpec::Path(file.clone()),
            "procedural:mountain-forest:1".parse().expect("spec"),
        ],
        ..BenchConfig::default()
    };
    let run = bench::run(&cfg, |_, _| {}).expect("the benchmark runs");
    assert_eq!(run.results.len(), 8);
    let maps: std::collections::BTreeSet<(&str, &str)> = run
        .results
        .iter()
        .map(|r| (r.map.as_str(), r.map_group.as_str()))
        .collect();
    assert_eq!(
        maps.into_iter().collect::<Vec<_>>(),
        vec![
            ("my_park", "user"),
            ("procedural-mountain-forest-1", "procedural:mountain-forest")
        ]
    );
    for r in &run.results {
        assert_eq!(r.safety_violations, 0, "{r:?}");
        assert!(r.failure.is_none(), "{r:?}");
        assert!(r.distance_km > 0.1, "drones flew on {}: {r:?}", r.map);
    }
    let md = report::markdown(&run);
    for part in [
        "#### Per map group",
        "| my_park | user |",
        "Strongest baseline",
        "95 % CI",
        "Runs with a drone repeating a refused move for more than 60 s:",
    ] {
        assert!(md.contains(part), "{part} missing from\n{md}");
    }
    let out = dir.path().join("report");
    let files = report::write(&run, &out).expect("report");
    assert!(
        files
            .iter()
            .any(|f| f.ends_with("found_over_time_procedural_mountain-forest.svg")),
        "{files:?}"
    );

    // A budget no mission can meet: every mission ends at once and says why.
    let tight = BenchConfig {
        missions: 1,
        methods: vec![Method::Grid],
        maps: vec![MapSpec::Path(file)],
        mission_wall_budget_s: 1e-6,
        ..cfg
    };
    let run = bench::run(&tight, |_, _| {}).expect("the benchmark runs");
    let r = &run.results[0];
    let why = r.failure.as_deref().expect("over budget");
    assert!(
        !r.found && why.contains("wall clock") && why.contains("last messages"),
        "{why}"
    );
    let md = report::markdown(&run);
    assert!(
        md.contains("Missions over budget: 1")
            && md.contains(&format!("seed {}", r.seed))
            && md.contains("my_park"),
        "{md}"
    );

    // A map that is not a map is refused with its name.
    let bad = dir.path().join("broken.geojson");
    std::fs::write(&bad, "{\"type\": \"FeatureCollection\"}").expect("write");
    let err = bench::missions::load(&[MapSpec::Path(bad)])
        .err()
        .expect("refused")
        .to_string();
    assert!(err.contains("broken.geojson"), "{err}");
    assert!(
        "procedural:volcano".parse::<MapSpec>().is_err()
            && "procedural:park-shore:0".parse::<MapSpec>().is_err()
    );
}

/// Issue 19, real operations: a drone back home on a spent battery gets a fresh one from the
/// crew and flies again, so the search goes on past the first battery.
#[test]
fn a_drone_home_on_a_spent_battery_is_swapped_and_searches_again() {
    for method in [
        Method::Cairn,
        Method::Grid,
        Method::ProbGreedy,
        Method::RegionOnly,
    ] {
        // The first mission this method does not find on its first batteries.
        let (a, b) = (7..20)
            .find_map(|seed| {
                let without = BenchConfig {
                    missions: 1,
                    seed,
                    drones: 2,
                    time_limit_min: 50.0,
                    methods: vec![method],
                    battery_swap_min: None,
                    ..BenchConfig::default()
                };
                let b = bench::run(&without, |_, _| {})
                    .expect("runs")
                    .results
                    .remove(0);
                if b.found {
                    return None;
                }
                let with = BenchConfig {
                    battery_swap_min: Some(3.0),
                    ..without
                };
                let a = bench::run(&with, |_, _| {})
                    .expect("runs")
                    .results
                    .remove(0);
                Some((a, b))
            })
            .expect("a mission not found on the first batteries");
        assert!(a.battery_swaps >= 1, "{method}: {a:?}");
        assert_eq!(b.battery_swaps, 0);
        assert_eq!(a.safety_violations, 0, "{method}: {a:?}");
        // Nothing repeats a refused move after the relaunch (the spent battery's failsafe
        // is cleared on the ground by the start command).
        assert!(
            a.longest_refusal.as_ref().is_none_or(|l| l.seconds < 60.0),
            "{method}: {a:?}"
        );
        assert!(
            a.found || a.distance_km > b.distance_km + 1.0,
            "{method}: the relaunched drones fly on: {:.1} vs {:.1} km",
            a.distance_km,
            b.distance_km
        );
    }
}
