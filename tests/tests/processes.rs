//! The deployed topology end to end (`cairn mission --processes`): Debian's mosquitto,
//! `cairn-sim run --scenario`, seven `cairn-onboard` processes and `cairn-gcs serve`, each
//! its own OS process. The GCS is killed with SIGKILL at mission minute 3 and started again
//! with the same command; the lost girl must still be found, through the Region→Waterways
//! approval, with every clue report applied exactly once and every drone landed. As
//! `cairn mission --processes` does by default, it flies secured: TLS on every MQTT
//! connection, one certificate per node, the broker's ACL, and MAVLink 2 signing with a key
//! per drone between each agent and the simulator (`mission::secure`). Run as root, every
//! part is in a network namespace of its own (`--netns`, `mission::netns`).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeSet;
use std::time::Duration;

use cairn::mission::{self, BrokerChoice, MissionOptions};
use cairn_gcs::mission::{EventKind, UnattendedPolicy};
use cairn_proto::MissionTime;

/// The clue ids an agent's flight logs say it reported.
fn clues_sent(logs: &[std::path::PathBuf]) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for p in logs {
        let bytes = std::fs::read(p).unwrap();
        let Ok(stream) = mcap::MessageStream::new_with_options(
            &bytes,
            enumset::enum_set!(mcap::read::Options::IgnoreEndMagic),
        ) else {
            continue;
        };
        for m in stream.map_while(Result::ok) {
            if m.channel.topic == "/clues" {
                let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
                out.insert(v["clue"].as_str().unwrap().to_owned());
            }
        }
    }
    out
}

/// mosquitto logs at debug level, where it names every publication its ACL denies.
struct BrokerDebugLog;

impl mission::processes::Hooks for BrokerDebugLog {
    fn broker_config(&mut self, conf: &mut String, _dir: &std::path::Path) {
        for t in ["error", "warning", "notice", "information", "debug"] {
            conf.push_str(&format!("log_type {t}\n"));
        }
    }
}

#[test]
fn lost_girl_found_by_separate_processes_through_a_gcs_kill_9() {
    if std::env::var_os("CAIRN_REQUIRE_EXTERNAL").is_none()
        && !std::path::Path::new("/usr/sbin/mosquitto").is_file()
    {
        eprintln!("SKIPPED: mosquitto is not installed (.ci/setup installs it)");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let netns = match mission::netns::unavailable() {
        None => true,
        Some(why) => {
            eprintln!("over loopback, not in network namespaces: {why}");
            false
        }
    };
    let opts = MissionOptions {
        scenario: mission::scenario_path("lost-girl").unwrap(),
        speedup: 20.0,
        drones: None,
        time_limit: Duration::from_secs(60 * 60),
        policy: UnattendedPolicy::ApproveAfter { after_s: 360.0 },
        broker: BrokerChoice::Embedded,
        seed: 1,
        work_dir: dir.path().to_path_buf(),
        kill: None,
        startup_timeout_s: 90.0,
        recall_timeout: Duration::from_secs(15 * 60),
        console: None,
        reasoner: None,
        reasoning: Default::default(),
        // As `cairn mission --processes` by default: TLS, per-node certificates, ACLs.
        secure: Some(mission::secure::Secure::default()),
        // As on separate hosts (`--netns`) where this machine lets the test make network
        // namespaces (root); the same mission over loopback otherwise.
        netns,
    };
    let (o, restarts) = mission::processes::fly_with(
        opts,
        Some(MissionTime::from_secs_f64(180.0)),
        &mut BrokerDebugLog,
        |p| {
            if let mission::Progress::Event(e) = p {
                eprintln!("[{}] {}", e.at, e.sentence());
            }
        },
    )
    .expect("the mission runs");
    mission::report::write(&o, &dir.path().join("report")).unwrap();

    // Found, and the operator's approvals were decided through the restart. (The belief's
    // path depends on real-time coverage here; the in-process `mission_e2e` pins the
    // paper's Region→Waterways switch.)
    assert!(o.found.is_some(), "not found: {}", o.timeline_markdown);
    assert!(
        o.timeline
            .iter()
            .any(|e| matches!(&e.kind, EventKind::ApprovalDecided { .. })),
        "{}",
        o.timeline_markdown
    );

    // The restart: the belief history it had is the one it resumed with.
    assert_eq!(restarts.len(), 1, "{restarts:?}");
    let r = &restarts[0];
    assert!(r.history_kept && r.history_before > 0, "{r:?}");
    // No approval is lost; a clue held by an agent during the outage may add one.
    assert!(
        r.pending_before.iter().all(|p| r.pending_after.contains(p)),
        "{r:?}"
    );

    // Every clue report applied exactly once: what the agents sent is what the GCS has.
    let sent: BTreeSet<String> = o
        .per_drone
        .iter()
        .flat_map(|d| clues_sent(&d.flight_logs))
        .collect();
    let received: BTreeSet<String> = o.clues.iter().map(|c| c.clue.to_string()).collect();
    assert!(!sent.is_empty());
    assert_eq!(sent, received, "clue reports sent vs applied at the GCS");
    let applied = o
        .timeline
        .iter()
        .filter(|e| matches!(e.kind, EventKind::ClueReceived { .. }))
        .count();
    assert_eq!(applied, received.len(), "a clue applied twice");

    // Every drone landed; nothing left the envelope.
    assert!(!o.recall.timed_out, "{:?}", o.recall);
    assert_eq!(
        o.recall.status.landed.len(),
        o.drones.len(),
        "{:?}",
        o.recall
    );
    assert!(o.breaches.is_empty(), "{:?}", o.breaches);

    // The restarted GCS's recording (catch-up included) replays to the same decisions.
    let rec = o.gcs_recording.as_ref().unwrap();
    let kb = cairn_kb::KnowledgeBase::embedded().unwrap();
    let replayed =
        cairn_gcs::replay::replay(&cairn_gcs::recording::read(rec).unwrap(), &kb).unwrap();
    assert!(replayed.identical(), "{replayed}");

    // It flew with TLS and the ACL on: the broker took client certificates only, and every
    // agent and the GCS were given their own (the mission could not have flown otherwise).
    let conf = std::fs::read_to_string(dir.path().join("broker/mosquitto.conf")).unwrap();
    for line in [
        "require_certificate true",
        "use_identity_as_username true",
        "allow_anonymous false",
        "acl_file ",
    ] {
        assert!(conf.contains(line), "{line} not in\n{conf}");
    }
    for d in &o.drones {
        let agent =
            std::fs::read_to_string(dir.path().join(format!("agents/{d}/onboard.toml"))).unwrap();
        assert!(agent.contains(&format!("{d}/{d}.pem")), "{d}: {agent}");
    }
    let gcs = std::fs::read_to_string(dir.path().join("gcs.toml")).unwrap();
    assert!(
        gcs.contains("[mqtt.tls]") && gcs.contains("gcs/gcs.pem"),
        "{gcs}"
    );
    // The ACL let every legitimate message through: the broker denied nothing all mission
    // long (its debug log names each denied PUBLISH or SUBSCRIBE), and it did log them.
    let log = std::fs::read_to_string(dir.path().join("broker/mosquitto.log")).unwrap();
    assert!(log.contains("Received PUBLISH from"), "no debug log");
    let denied: Vec<&str> = log.lines().filter(|l| l.contains("Denied")).collect();
    assert!(denied.is_empty(), "the ACL denied: {denied:#?}");

    // And MAVLink-signed: the simulator was given one key per drone, each agent its own, and
    // every agent kept its signing timestamp (written at start and at its stop).
    let sim = std::fs::read_to_string(dir.path().join("sim/sim.toml")).unwrap();
    for d in &o.drones {
        let key = dir
            .path()
            .canonicalize()
            .unwrap()
            .join(format!("pki/mavlink/{d}.key"));
        assert!(sim.contains(&key.display().to_string()), "{d}: {sim}");
        let agent =
            std::fs::read_to_string(dir.path().join(format!("agents/{d}/onboard.toml"))).unwrap();
        assert!(
            agent.contains("[autopilot.signing]") && agent.contains(&format!("{d}.key")),
            "{d}: {agent}"
        );
        let ts = dir.path().join(format!("pki/mavlink/{d}.key.timestamp"));
        assert!(
            cairn_onboard::signing::read_timestamp(&ts)
                .unwrap()
                .is_some(),
            "{d}: no signing timestamp"
        );
    }
}
