//! The paper's lost-girl mission end to end over real sockets (`cairn mission` in process):
//! embedded rumqttd, the GCS service and MQTT shell, the simulator's PX4 vehicles over UDP,
//! the camera feed over UDP, and one onboard agent shell per drone, sped up. Assertions are
//! on mission time and on what the components recorded, never on wall-clock time.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a panic is a test failure

use std::time::Duration;

use cairn::mission::{self, BrokerChoice, KillPlan, MissionOptions, MissionOutcome};
use cairn_gcs::mission::{EventKind, UnattendedPolicy};
use cairn_proto::{MissionTime, Strategy, Verdict};

const SPEEDUP: f64 = 20.0;

fn options(dir: &std::path::Path) -> MissionOptions {
    MissionOptions {
        scenario: mission::scenario_path("lost-girl").unwrap(),
        speedup: SPEEDUP,
        drones: None,
        time_limit: Duration::from_secs(60 * 60),
        // A busy operator: six minutes per answer (the Region ring-1 sweep around the LKP
        // takes about five). The find itself waits for confirmation,
        // so the swarm keeps searching meanwhile and sees the paper's other clues (the doll
        // near the LKP is on no drone's first leg).
        policy: UnattendedPolicy::ApproveAfter { after_s: 360.0 },
        broker: BrokerChoice::Embedded,
        seed: 1,
        work_dir: dir.to_path_buf(),
        kill: None,
        startup_timeout_s: 90.0,
        recall_timeout: Duration::from_secs(15 * 60),
        console: None,
        reasoner: None,
        reasoning: Default::default(),
        secure: None,
        netns: false,
    }
}

/// Socket missions run one at a time (CI has 2 cores).
fn fly(opts: MissionOptions) -> MissionOutcome {
    fly_with(opts, |_| {}, async {})
}

/// [`fly`] with a progress callback and a task run beside the mission (an operator).
fn fly_with(
    opts: MissionOptions,
    progress: impl FnMut(mission::Progress),
    beside: impl std::future::Future<Output = ()> + Send + 'static,
) -> MissionOutcome {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _guard = LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .try_init();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let o = rt
        .block_on(async {
            let operator = tokio::spawn(beside);
            let o = mission::fly(opts, progress).await;
            operator.abort();
            o
        })
        .expect("the mission runs");
    // Keep the evidence next to the test's temp dir for a failing run.
    eprintln!(
        "found {:?} after {:.0} mission s ({:.0} s wall); counts {:?}",
        o.found,
        o.ended_s - o.started_s,
        o.wall_s,
        o.counts
    );
    o
}

fn decisions_for<'a>(o: &'a MissionOutcome, object: &str) -> Vec<&'a str> {
    o.clues
        .iter()
        .filter(|c| c.object.as_deref() == Some(object))
        .map(|c| c.decision.as_deref().unwrap_or("none"))
        .collect()
}

/// Every clue report the agents published reached the GCS exactly once: the GCS's distinct
/// clues equal the reports sent, and re-sent copies were counted as duplicates, not clues.
fn assert_exactly_once(o: &MissionOutcome, only_live: bool) {
    let sent: u64 = o
        .per_drone
        .iter()
        .filter(|d| !(only_live && d.killed))
        .map(|d| d.clue_reports_sent)
        .sum();
    let received = o
        .clues
        .iter()
        .filter(|c| !(only_live && o.per_drone.iter().any(|d| d.killed && d.drone == c.drone)))
        .count() as u64;
    assert!(sent > 0, "no clue was reported at all");
    assert_eq!(sent, received, "clue reports sent vs distinct at the GCS");
    assert_eq!(o.counts.clues, o.clues.len() as u64);
    for c in &o.clues {
        assert!(
            o.feed.iter().any(|r| r.clue == c.clue),
            "clue {} at the GCS was never detected by the camera model",
            c.clue
        );
    }
}

/// After the search, every drone that was not lost landed at home, within the timeout.
fn assert_recalled(o: &MissionOutcome, lost: &[&str]) {
    let r = &o.recall;
    assert!(!r.timed_out, "the recall timed out: {r:?}");
    let lost_now: Vec<&str> = r.status.lost.iter().map(|d| d.as_str()).collect();
    assert_eq!(lost_now, lost, "lost drones: {r:?}");
    assert_eq!(r.status.landed.len() + lost.len(), o.drones.len(), "{r:?}");
    for e in &o.timeline {
        if let EventKind::DroneLanded { drone, from_home_m } = &e.kind {
            // Home is the launch point of the first vehicle; the others start 4 m apart.
            assert!(
                *from_home_m < 60.0,
                "{drone} landed {from_home_m:.0} m from home"
            );
        }
    }
    let losses: Vec<_> = o
        .timeline
        .iter()
        .filter_map(|e| match &e.kind {
            EventKind::DroneLost { drone } => Some(drone.as_str()),
            _ => None,
        })
        .collect();
    assert_eq!(losses, lost, "drone_lost events: {:#?}", o.timeline);
}

fn assert_safe(o: &MissionOutcome) {
    assert!(
        o.breaches.is_empty(),
        "true-path breaches: {:?}",
        o.breaches
    );
    for d in &o.per_drone {
        assert!(
            d.failsafes.is_empty(),
            "{} failsafes: {:?}",
            d.drone,
            d.failsafes
        );
        assert_eq!(d.detections_rejected, 0, "{}: detections refused", d.drone);
    }
}

#[test]
fn lost_girl_is_found_over_real_sockets() {
    let dir = tempfile::tempdir().unwrap();
    let o = fly(options(dir.path()));
    mission::report::write(&o, &dir.path().join("report")).unwrap();
    // The GCS's recording replays to the same messages, decisions and beliefs.
    let rec = o
        .gcs_recording
        .as_ref()
        .expect("the GCS recorded the mission");
    let kb = cairn_kb::KnowledgeBase::embedded().unwrap();
    let replayed =
        cairn_gcs::replay::replay(&cairn_gcs::recording::read(rec).unwrap(), &kb).unwrap();
    assert!(replayed.identical(), "{replayed}");
    // At least the first belief and one update (the doll's); how many more depends on how
    // many clues the drones report at 20x over real sockets, which load changes.
    assert!(replayed.events > 20 && replayed.beliefs >= 2, "{replayed}");

    // 1. Found, by a camera detection of the person (ground truth), within the limit.
    let (clue, _) = o.found.clone().expect("the person is found");
    let c = o.clues.iter().find(|c| c.clue == clue).unwrap();
    assert!(
        c.person,
        "the accepted person clue is really the person: {c:?}"
    );

    // 2. The red hat in the lake asks the human (γ = 0.8 on Waterways, the paper's case), and
    // a Region → Waterways switch, when it comes before the find, is made by an approval the
    // unattended policy answered: the active strategy is Region just before that decision and
    // Waterways right after it. (With the direction of travel from the doll, the swarm may see
    // the girl on the shore while the hat's approval still waits: then there is no switch.)
    let hat = decisions_for(&o, "red_hat_in_water");
    assert!(
        hat.contains(&"AskHuman"),
        "the red hat in the water asks the human: {hat:?}"
    );
    let switched = |t: f64| {
        let before = o
            .belief
            .iter()
            .rev()
            .find(|b| b.t_s < t - 1e-3)
            .map(|b| b.active);
        let after = o.belief.iter().find(|b| b.t_s >= t).map(|b| b.active);
        before == Some(Strategy::Region) && after == Some(Strategy::Waterways)
    };
    let to_waterways = o
        .belief
        .windows(2)
        .find(|w| w[0].active == Strategy::Region && w[1].active == Strategy::Waterways)
        .map(|w| w[1].t_s);
    if let Some(t) = to_waterways {
        let decided = o
            .timeline
            .iter()
            .find(|e| {
                matches!(&e.kind, EventKind::ApprovalDecided { verdict: Verdict::Approve, operator, .. }
                    if operator == "unattended-policy")
                    && switched(e.at.as_secs_f64())
            })
            .unwrap_or_else(|| {
                panic!(
                    "Region -> Waterways at {t} s without an approval: {:#?}",
                    o.timeline
                )
            });
        assert!(
            decided.rationale.contains("unattended"),
            "{}",
            decided.rationale
        );
    }
    assert!(o.counts.unattended_decisions >= 1);

    // 3. The doll relevant; spectacles, boots, bicycle not (each one the drones saw; a swarm
    // that follows the doll's direction may see none of them: their verdicts on the paper's
    // clues are asserted in `gcs/tests/cli.rs`).
    let doll = decisions_for(&o, "doll");
    assert!(
        !doll.is_empty(),
        "the doll was seen and reported: {:?}",
        o.clues
    );
    assert!(doll.iter().all(|d| *d != "Ignore"), "doll: {doll:?}");
    for irrelevant in ["spectacles", "old_adult_boots", "bicycle_adult"] {
        let d = decisions_for(&o, irrelevant);
        assert!(d.iter().all(|d| *d == "Ignore"), "{irrelevant}: {d:?}");
    }

    // 4. Safety envelope: nothing outside the fence or above the ceiling, no failsafe.
    assert_safe(&o);

    // 5. Every clue reported reached the GCS exactly once.
    assert_exactly_once(&o, false);

    // 6. A normal end is no loss: the swarm is recalled, and all seven land at home.
    assert_recalled(&o, &[]);
    let report = dir.path().join("report");
    let summary = std::fs::read_to_string(report.join("summary.md")).unwrap();
    assert!(
        summary.contains("7/7 drones landed at home, 0 lost"),
        "{summary}"
    );
    let timeline = std::fs::read_to_string(report.join("timeline.md")).unwrap();
    assert!(!timeline.contains('{'), "JSON in timeline.md:\n{timeline}");
    assert_eq!(
        o.gcs_shell.rejected, 0,
        "{:?}",
        o.gcs_shell.recent_rejections
    );
}

#[test]
fn a_killed_drone_is_marked_lost_its_tasks_move_and_the_girl_is_still_found() {
    let dir = tempfile::tempdir().unwrap();
    let mut opts = options(dir.path());
    // uav-2 crashes (its agent task dies without a goodbye) one minute into the search,
    // early enough that the GCS's drone timeout marks it lost before the girl is found.
    opts.kill = Some(KillPlan {
        drone: 1,
        at: MissionTime::from_secs_f64(60.0),
    });
    let o = fly(opts);
    let lost = o
        .timeline
        .iter()
        .find(|e| matches!(&e.kind, EventKind::DroneLost { drone } if drone.as_str() == "uav-2"))
        .expect("uav-2 is marked lost");
    assert!(lost.at.as_secs_f64() >= 60.0);
    let moved: Vec<_> = o
        .timeline
        .iter()
        .filter(|e| matches!(&e.kind, EventKind::TaskReassigned { from, .. } if from.as_str() == "uav-2"))
        .collect();
    assert!(!moved.is_empty(), "uav-2's task went back to the queue");
    // Something was assigned after the loss, to other drones only.
    let later: Vec<_> = o
        .timeline
        .iter()
        .filter(|e| e.at >= lost.at)
        .filter_map(|e| match &e.kind {
            EventKind::TaskAssigned { drone, .. } => Some(drone.as_str().to_owned()),
            _ => None,
        })
        .collect();
    assert!(!later.is_empty(), "tasks were reassigned after the loss");
    assert!(later.iter().all(|d| d != "uav-2"), "{later:?}");
    assert!(o.found.is_some(), "the mission still succeeds");
    assert_exactly_once(&o, true);
    assert_recalled(&o, &["uav-2"]);
}

/// `--policy wait`: nothing is decided for the human. A person (this test, as an HTTP
/// client) signs in to the runner's GCS API, lists the pending approvals and approves each
/// one; the girl is found through those decisions alone, and each is in the audit log.
#[test]
fn a_person_answers_the_approvals_over_the_gcs_http_api() {
    use cairn_gcs::oversight::{OperatorConfig, OversightConfig, auth};
    let dir = tempfile::tempdir().unwrap();
    let audit = dir.path().join("audit.jsonl");
    let mut opts = options(dir.path());
    opts.policy = UnattendedPolicy::AlwaysWait;
    opts.console = Some(OversightConfig {
        bind: "127.0.0.1:0".into(),
        audit_log: audit.clone(),
        static_dir: dir.path().join("no-console-build"),
        operators: vec![OperatorConfig {
            name: "ic".into(),
            password_hash: auth::hash_password("field pass").unwrap(),
        }],
        ..OversightConfig::default()
    });
    let (url_tx, url_rx) = tokio::sync::oneshot::channel::<String>();
    let mut url_tx = Some(url_tx);
    let decided = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let count = decided.clone();
    let operator = async move {
        let Ok(base) = url_rx.await else { return };
        let http = reqwest::Client::new();
        let session: serde_json::Value = http
            .post(format!("{base}/api/session"))
            .json(&serde_json::json!({"username": "ic", "password": "field pass"}))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        let token = session["token"].as_str().unwrap().to_string();
        loop {
            let Ok(resp) = http.get(format!("{base}/api/approvals")).send().await else {
                return;
            };
            let pending: serde_json::Value = resp.json().await.unwrap_or_default();
            for p in pending.as_array().into_iter().flatten() {
                let Some(id) = p.pointer("/request/approval").and_then(|v| v.as_str()) else {
                    continue;
                };
                let r = http
                    .post(format!("{base}/api/approvals/{id}/decision"))
                    .bearer_auth(&token)
                    .json(&serde_json::json!({"verdict": "approve", "note": "seen on the console"}))
                    .send()
                    .await;
                if r.is_ok_and(|r| r.status().is_success()) {
                    count.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                }
            }
            tokio::time::sleep(Duration::from_millis(250)).await;
        }
    };
    let o = fly_with(
        opts,
        move |p| {
            if let mission::Progress::Console(url) = p
                && let Some(tx) = url_tx.take()
            {
                let _ = tx.send(url);
            }
        },
        operator,
    );
    let (clue, _) = o.found.clone().expect("the person is found");
    assert!(o.clues.iter().any(|c| c.clue == clue && c.person));
    assert_eq!(
        o.counts.unattended_decisions, 0,
        "nothing decided for the human"
    );
    let n = decided.load(std::sync::atomic::Ordering::Relaxed);
    assert!(n >= 1, "the operator decided over HTTP");
    assert_eq!(o.counts.human_decisions, n as u64);
    // The find was confirmed by the person.
    assert!(o.timeline.iter().any(|e| matches!(&e.kind,
        EventKind::ApprovalDecided { verdict: Verdict::Approve, operator, .. } if operator == "ic")));
    let audit = std::fs::read_to_string(&audit).unwrap();
    assert!(
        audit.lines().filter(|l| l.contains("\"ic\"")).count() >= n,
        "every decision is audited: {audit}"
    );
    assert_safe(&o);
    assert_recalled(&o, &[]);
}

/// The model answers the GCS recorded as mission inputs.
fn model_answers(
    rec: &cairn_gcs::recording::RecordedMission,
) -> Vec<&cairn_gcs::pipeline::job::ModelAnswer> {
    rec.entries
        .iter()
        .filter_map(|e| match e {
            cairn_gcs::recording::Entry::Input(i) => match &i.input {
                cairn_gcs::mission::MissionInput::ModelAnswer(a) => Some(a),
                _ => None,
            },
            _ => None,
        })
        .collect()
}

/// An OpenAI-compatible server that accepts connections and never answers.
fn stalled_server() -> std::net::SocketAddr {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    std::thread::spawn(move || {
        let mut held = Vec::new();
        for s in listener.incoming().flatten() {
            held.push(s);
        }
    });
    addr
}

#[test]
fn a_stalled_model_server_falls_back_within_the_deadline_and_the_girl_is_still_found() {
    let dir = tempfile::tempdir().unwrap();
    let mut opts = options(dir.path());
    opts.reasoner = Some(format!("openai:http://{}", stalled_server()));
    opts.reasoning.calls.stage_deadline_s = 1.0;
    let o = fly(opts);
    let (clue, _) = o.found.clone().expect("the person is found");
    assert!(o.clues.iter().any(|c| c.clue == clue && c.person));
    // Every clue's stages were asked of the model, none answered, each fell back at its
    // deadline: the decisions are the rules' (the doll relevant, the rest not).
    let rec = cairn_gcs::recording::read(o.gcs_recording.as_ref().unwrap()).unwrap();
    assert!(rec.header.setup.reasoner.starts_with("openai:"));
    let answers = model_answers(&rec);
    let assessed = o.clues.iter().filter(|c| c.decision.is_some()).count();
    assert!(
        answers.len() >= 6 * assessed && assessed >= 2,
        "{} answers for {assessed} clues",
        answers.len()
    );
    for a in &answers {
        assert_eq!(
            a.result,
            Err(cairn_gcs::reasoner::ReasonerError::Timeout(1000)),
            "{a:?}"
        );
    }
    let doll = decisions_for(&o, "doll");
    assert!(doll.iter().all(|d| *d != "Ignore"), "doll: {doll:?}");
    for irrelevant in ["spectacles", "old_adult_boots", "bicycle_adult"] {
        let d = decisions_for(&o, irrelevant);
        assert!(d.iter().all(|d| *d == "Ignore"), "{irrelevant}: {d:?}");
    }
    // The recording replays without a model: the answers (timeouts) are in it.
    let kb = cairn_kb::KnowledgeBase::embedded().unwrap();
    let replayed = cairn_gcs::replay::replay(&rec, &kb).unwrap();
    assert!(replayed.identical(), "{replayed}");
    assert_safe(&o);
    assert_exactly_once(&o, false);
    assert_recalled(&o, &[]);
}

/// Nightly-sized (`cargo test -p cairn --test mission_e2e -- --ignored a_local_model`): the
/// in-process GGUF model ($CAIRN_SMOLLM2_GGUF, `.ci/setup.d/llm.sh`) reasons about the clues
/// while the swarm flies; what it does not answer within the deadline the rules answer.
#[test]
#[ignore = "minutes of CPU inference; run nightly"]
fn a_local_model_reasons_in_the_live_mission_and_the_girl_is_found() {
    if std::env::var_os("CAIRN_SMOLLM2_GGUF").is_none() {
        eprintln!("SKIPPED: $CAIRN_SMOLLM2_GGUF is not set (run .ci/setup.d/llm.sh)");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let mut opts = options(dir.path());
    opts.reasoner = Some("local".into());
    opts.reasoning.local = opts
        .reasoning
        .local
        .clone()
        .with_model_from(|k| std::env::var_os(k));
    opts.reasoning.calls.stage_deadline_s = 30.0;
    let o = fly(opts);
    assert!(o.found.is_some(), "not found: {}", o.timeline_markdown);
    let rec = cairn_gcs::recording::read(o.gcs_recording.as_ref().unwrap()).unwrap();
    let answers = model_answers(&rec);
    let answered = answers.iter().filter(|a| a.result.is_ok()).count();
    let mut why: std::collections::BTreeMap<String, usize> = Default::default();
    for err in answers.iter().filter_map(|a| a.result.as_ref().err()) {
        *why.entry(err.to_string().chars().take(60).collect())
            .or_default() += 1;
    }
    let timeouts = answers.len() - answered;
    eprintln!("fell back because: {why:?}");
    eprintln!(
        "{answered} model answers, {timeouts} calls fell back; found after {:.0} mission s, {:.0} s wall",
        o.found.as_ref().map_or(0.0, |f| f.1 - o.started_s),
        o.wall_s
    );
    assert!(answered > 0, "the model answered no stage");
    let kb = cairn_kb::KnowledgeBase::embedded().unwrap();
    let replayed = cairn_gcs::replay::replay(&rec, &kb).unwrap();
    assert!(replayed.identical(), "{replayed}");
    // Slower decisions make a longer search: a return for the battery reserve is the
    // envelope doing its job; anything else is not.
    assert!(o.breaches.is_empty(), "{:?}", o.breaches);
    for d in &o.per_drone {
        assert!(
            d.failsafes.iter().all(|f| f.contains("battery_reserve")),
            "{}: {:?}",
            d.drone,
            d.failsafes
        );
    }
    assert_exactly_once(&o, false);
}
