//! `cairn-gcs serve`'s journal, restart and replay, driven through the library the way the
//! binary runs them (`serve::start` with a state folder), with the lost-girl clue reports.

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use cairn_gcs::mission::{MissionConfig, MissionInput, UnattendedPolicy};
use cairn_gcs::oversight::example::Scenario;
use cairn_gcs::planner::PlannerConfig;
use cairn_gcs::recording::Entry;
use cairn_gcs::serve::{self, ServeError, ServeOptions, ServeSetup, Serving};
use cairn_gcs::shell::MqttConfig;
use cairn_kb::KnowledgeBase;
use cairn_proto::topics::{self, Channel};
use cairn_proto::{
    ClueReport, DroneId, Envelope, Message, MessageId, MissionTime, NodeId, Verdict,
};

fn lost_girl() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../knowledge_base/scenarios/missions/lost_girl_bear_lake.toml")
}

fn setup(drones: Option<usize>) -> ServeSetup {
    let kb = KnowledgeBase::embedded().unwrap();
    ServeSetup::read_scenario(
        &lost_girl(),
        drones,
        PlannerConfig::default(),
        MissionConfig {
            unattended: UnattendedPolicy::AlwaysWait,
            drone_timeout_s: 1e6,
            ..MissionConfig::default()
        },
        &kb,
    )
    .unwrap()
}

/// A broker nobody listens on: the shell retries in the background; inputs come from the test.
fn nowhere() -> MqttConfig {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    MqttConfig {
        port,
        ..MqttConfig::default()
    }
}

async fn start(dir: &Path, drones: Option<usize>) -> Result<Serving, ServeError> {
    let kb = KnowledgeBase::embedded().unwrap();
    serve::start(
        setup(drones),
        ServeOptions {
            state_dir: Some(dir.to_owned()),
            mqtt: nowhere(),
            console: None,
            speedup: 1.0,
            start: MissionTime::ZERO,
            reasoning: Default::default(),
        },
        &kb,
    )
    .await
}

/// A drone's clue report as it arrives off the broker.
fn clue_input(s: &Serving, report: &ClueReport, id: u128) -> MissionInput {
    let mission = s.service.read(|mc| mc.context().briefing.mission.clone());
    let drone = DroneId::new("uav-3").unwrap();
    let env = Envelope::new(
        MessageId::from_u128(id),
        NodeId::Drone(drone.clone()),
        id as u64,
        MissionTime::ZERO,
        Message::ClueReport(report.clone()),
    );
    MissionInput::Envelope {
        topic: topics::drone_topic(&mission, &drone, Channel::Clues),
        payload: String::from_utf8(cairn_proto::encode(&env)).unwrap(),
    }
}

/// What must survive a restart.
fn snapshot(s: &Serving) -> serde_json::Value {
    s.service.read(|mc| {
        serde_json::json!({
            "belief": mc.belief(),
            "pending": mc.pending().map(|p| p.request.approval.to_string()).collect::<Vec<_>>(),
            "clues": mc.clues().keys().collect::<Vec<_>>(),
            "counts": mc.counts(),
            "timeline": mc.timeline(),
            "active": mc.active_strategy(),
        })
    })
}

const DOLL: usize = 0;
const RED_HAT: usize = 5;

#[test]
fn a_killed_gcs_resumes_the_same_mission_and_replays_identically() {
    let dir = tempfile::tempdir().unwrap();
    let clues = Scenario::named("lost-girl").unwrap().clues;
    // First run: two clues, one approval left pending. The runtime is dropped without a
    // shutdown (no journal sync, no recording summary), as a crash would leave it.
    let (before, pending) = {
        let rt = tokio::runtime::Runtime::new().unwrap();
        let s = rt.block_on(start(dir.path(), None)).unwrap();
        assert!(s.resumed.is_none());
        for (k, (i, id)) in [(DOLL, 11u128), (RED_HAT, 12)].into_iter().enumerate() {
            let input = clue_input(&s, &clues[i], id);
            let at = MissionTime::from_millis(60_000 * (k as u64 + 1));
            s.service.apply_at(input, at).unwrap();
            s.service.apply_at(MissionInput::Tick, at).unwrap();
        }
        let pending: Vec<_> = s
            .service
            .read(|mc| mc.pending().map(|p| p.request.approval.clone()).collect());
        assert!(!pending.is_empty(), "the red hat waits for the operator");
        drop(rt);
        // What a crash leaves on disk is what was written; the snapshot is taken after the
        // last tick could run.
        (snapshot(&s), pending)
    };

    // Second run: the same command resumes.
    let rt = tokio::runtime::Runtime::new().unwrap();
    let s = rt.block_on(start(dir.path(), None)).unwrap();
    let r = s.resumed.clone().expect("resumed from the journal");
    assert!(r.inputs >= 4, "{r:?}");
    let after = snapshot(&s);
    assert_eq!(
        before["belief"], after["belief"],
        "belief identical after restart"
    );
    assert_eq!(
        before["pending"], after["pending"],
        "approvals still pending"
    );
    assert_eq!(before["clues"], after["clues"]);
    assert_eq!(before["timeline"], after["timeline"]);
    assert_eq!(before["counts"], after["counts"]);
    let on_task = s
        .service
        .read(|mc| mc.drones().iter().filter(|d| d.task.is_some()).count());
    assert!(on_task > 0);

    // The agent re-sends the red hat (never acked before the crash): known, not counted twice.
    let dup = clue_input(&s, &clues[RED_HAT], 12);
    s.service
        .apply_at(dup, MissionTime::from_millis(200_000))
        .unwrap();
    let counts = s.service.read(|mc| mc.counts());
    assert_eq!(counts.clues, 2);
    assert_eq!(counts.duplicates, 1);
    // The pending approval can still be decided, and the belief moves.
    let rev = s.service.read(|mc| mc.belief().revision());
    s.service
        .apply_at(
            MissionInput::Decision {
                approval: pending[0].clone(),
                verdict: Verdict::Approve,
                operator: "ana".into(),
                note: None,
            },
            MissionTime::from_millis(210_000),
        )
        .unwrap();
    assert!(s.service.read(|mc| mc.belief().revision()) > rev);
    let stopped = rt.block_on(s.shutdown());
    let second = stopped.recording.expect("a finished recording");
    assert!(second.ends_with("recording-2.mcap"), "{}", second.display());
    // Every drone's current task went out again on resuming (the assignment may have been
    // lost with the crash; an agent ignores a task it already holds): the recording holds
    // what the core queued for the `resumed` input.
    let entries = cairn_gcs::recording::read(&second).unwrap().entries;
    let at = entries
        .iter()
        .position(|e| matches!(e, Entry::Input(i) if i.input == MissionInput::Resumed))
        .expect("a resumed input");
    let resent = entries[at + 1..]
        .iter()
        .take_while(|e| !matches!(e, Entry::Input(_)))
        .filter(|e| {
            matches!(e, Entry::Output(o) if matches!(o.envelope.message, Message::TaskAssignment(_)))
        })
        .count();
    assert_eq!(resent, on_task);

    // Both recordings replay to the same messages, decisions and beliefs: the first was
    // cut off by the crash, the second holds the catch-up, the re-sent tasks and the rest.
    let kb = KnowledgeBase::embedded().unwrap();
    for rec in [dir.path().join("recording-1.mcap"), second] {
        let recorded = cairn_gcs::recording::read(&rec).unwrap();
        let report = cairn_gcs::replay::replay(&recorded, &kb).unwrap();
        assert!(report.identical(), "{}: {report}", rec.display());
        assert!(report.inputs >= 4 && report.events > 0, "{report}");
    }
}

#[test]
fn replay_finds_a_recording_that_does_not_match_the_core() {
    let dir = tempfile::tempdir().unwrap();
    let clues = Scenario::named("lost-girl").unwrap().clues;
    let rt = tokio::runtime::Runtime::new().unwrap();
    let s = rt.block_on(start(dir.path(), None)).unwrap();
    let input = clue_input(&s, &clues[RED_HAT], 21);
    s.service
        .apply_at(input, MissionTime::from_millis(60_000))
        .unwrap();
    let rec = rt.block_on(s.shutdown()).recording.unwrap();
    let kb = KnowledgeBase::embedded().unwrap();
    let mut recorded = cairn_gcs::recording::read(&rec).unwrap();
    assert!(
        cairn_gcs::replay::replay(&recorded, &kb)
            .unwrap()
            .identical()
    );
    // A core built with other settings decides differently: replay must say so.
    recorded.header.setup.mission.unattended = UnattendedPolicy::ApproveAfter { after_s: 0.0 };
    recorded.header.setup.mission.sweep_spacing_m = 15.0;
    let report = cairn_gcs::replay::replay(&recorded, &kb).unwrap();
    assert!(!report.identical(), "{report}");
    assert!(report.to_string().contains("differences"), "{report}");
}

#[test]
fn a_state_folder_of_another_setup_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let rt = tokio::runtime::Runtime::new().unwrap();
    let s = rt.block_on(start(dir.path(), None)).unwrap();
    rt.block_on(s.shutdown());
    let e = match rt.block_on(start(dir.path(), Some(3))) {
        Err(e) => e,
        Ok(_) => panic!("a journal of 7 drones resumed as 3"),
    };
    assert!(matches!(e, ServeError::StateMismatch(_)), "{e}");
    assert!(e.to_string().contains("number of drones"), "{e}");
    assert!(e.to_string().contains("journal.jsonl"), "{e}");
}

#[test]
fn a_torn_last_journal_line_is_cut_and_the_rest_resumed() {
    let dir = tempfile::tempdir().unwrap();
    let clues = Scenario::named("lost-girl").unwrap().clues;
    let rt = tokio::runtime::Runtime::new().unwrap();
    let s = rt.block_on(start(dir.path(), None)).unwrap();
    let input = clue_input(&s, &clues[DOLL], 31);
    s.service
        .apply_at(input, MissionTime::from_millis(60_000))
        .unwrap();
    let n = s.service.journal_records();
    rt.block_on(s.shutdown());
    let journal = dir.path().join(serve::JOURNAL_FILE);
    let mut text = std::fs::read_to_string(&journal).unwrap();
    text.push_str(r#"{"at":61000,"input":"ti"#);
    std::fs::write(&journal, text).unwrap();
    let s = rt.block_on(start(dir.path(), None)).unwrap();
    let r = s.resumed.clone().unwrap();
    assert!(r.inputs as u64 >= n, "{r:?}");
    assert_eq!(r.torn_bytes, 23);
    assert_eq!(s.service.read(|mc| mc.counts().clues), 1);
    rt.block_on(s.shutdown());
    // A broken line in the middle is not torn: it is refused with its line number.
    let mut lines: Vec<String> = std::fs::read_to_string(&journal)
        .unwrap()
        .lines()
        .map(str::to_owned)
        .collect();
    lines[2] = "{not json".into();
    std::fs::write(&journal, lines.join("\n") + "\n").unwrap();
    let e = match rt.block_on(start(dir.path(), None)) {
        Err(e) => e,
        Ok(_) => panic!("a corrupt journal resumed"),
    };
    assert!(e.to_string().contains("line 3"), "{e}");
}
