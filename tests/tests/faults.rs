//! The CI slice of the fault campaign (`cairn bench faults`, issue 20) over the deployed
//! topology (mosquitto, `cairn-sim`, seven `cairn-onboard`, `cairn-gcs serve`, each its own
//! process, every agent behind its own loopback relay): uav-1 partitioned from the broker
//! for 90 s, mosquitto killed and started again, and a model server that never answers
//! (`faults::CI_SUBSET`). Each fails on any clue report lost or applied twice, any envelope
//! breach, or a missed expectation (the partitioned drone marked lost and its link-loss
//! failsafe taken; every agent back from its link-loss hold and landed when recalled; every
//! model call caught by the deadline and replaced by the deterministic stage; the girl found).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use cairn::bench::faults::{self, CI_SUBSET, FaultConfig};

#[test]
fn partition_broker_restart_and_llm_timeout_lose_nothing() {
    if std::env::var_os("CAIRN_REQUIRE_EXTERNAL").is_none()
        && !std::path::Path::new("/usr/sbin/mosquitto").is_file()
    {
        eprintln!("SKIPPED: mosquitto is not installed (.ci/setup installs it)");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let cfg = FaultConfig {
        cases: CI_SUBSET.iter().map(|s| s.to_string()).collect(),
        seeds: 1,
        out: dir.path().to_path_buf(),
        // No fault-free baseline here (time-to-find deltas are for the full campaign).
        baseline: false,
        // A stranded drone is reported after 5 mission minutes (15 s wall), not 15, and an
        // unfound search ends at 10 (30 s wall): the slice stays under about two minutes.
        recall_timeout_min: 5.0,
        time_limit_min: 10.0,
        ..FaultConfig::default()
    };
    let run = faults::run(&cfg, |r| {
        eprintln!(
            "{} ({:.0} s wall): {} {}",
            r.case,
            r.wall_s,
            if r.passed { "pass" } else { "FAIL" },
            r.observed
        );
    })
    .expect("the campaign runs");
    let md = faults::markdown(&run);
    faults::write(&run, &dir.path().join("report")).unwrap();
    assert_eq!(run.results.len(), CI_SUBSET.len(), "{md}");
    for r in &run.results {
        assert!(r.error.is_none(), "{}: {:?}", r.case, r.error);
        assert!(r.clues_sent > 0, "{}: no clue report sent\n{md}", r.case);
        assert!(
            r.clues_lost.is_empty(),
            "{}: clue reports lost {:?}\n{md}",
            r.case,
            r.clues_lost
        );
        assert_eq!(r.clues_applied_twice, 0, "{}\n{md}", r.case);
        assert!(r.breaches.is_empty(), "{}: {:?}", r.case, r.breaches);
        assert!(r.found, "{}: not found\n{md}", r.case);
        // A link-loss hold clears when the link is back: nobody is stranded at the recall.
        assert!(r.stranded.is_empty(), "{}: {:?}\n{md}", r.case, r.stranded);
        assert!(r.passed, "{}: {:?}\n{md}", r.case, r.problems);
    }
    let llm = run
        .results
        .iter()
        .find(|r| r.case == "llm-timeout")
        .and_then(|r| r.llm.clone())
        .unwrap();
    assert!(llm.attempts > 0 && llm.taken_valid == 0, "{llm:?}");
    assert_eq!(llm.caught, llm.attempts, "{llm:?}");
    let llm_case = run
        .results
        .iter()
        .find(|r| r.case == "llm-timeout")
        .unwrap();
    assert!(llm_case.passed, "{:?}\n{md}", llm_case.problems);
}
