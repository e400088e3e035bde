//! The agent's real shell against `cairn-sim` over real sockets (PX4 over UDP, ArduPilot over
//! TCP) and a real MQTT broker, sped up 5x.

use cairn::{GcsClient, Geo, agent_config, drone_id, free_port, spawn_broker, task, test_safety};
use cairn_onboard::mission::MissionState;
use cairn_onboard::shell::{self, AgentHandle, AgentStatus};
use cairn_proto::topics::Channel;
use cairn_proto::{BoundingBox, ClueId, ClueReport, Message, MissionTime, TaskKind};
use cairn_sim::config::Flavour;
use cairn_sim::{SimConfig, runner};
use std::collections::{HashMap, HashSet};
use std::time::{Duration, Instant};

const SPEEDUP: f64 = 5.0;

fn sim(flavour: Flavour, offset: u16) -> runner::SimHandle {
    let mut c = SimConfig {
        vehicles: 1,
        flavour,
        speedup: SPEEDUP,
        ..SimConfig::default()
    };
    c.ports.port_offset = offset;
    c.ports.px4_gcs_link = false;
    runner::spawn(c).expect("sim starts")
}

/// A port offset unlikely to clash with other tests running at the same time.
fn offset() -> u16 {
    (free_port() % 2000) + 1000
}

async fn wait_for(
    handle: &AgentHandle,
    real_s: f64,
    mut f: impl FnMut(&AgentStatus) -> bool,
) -> Option<AgentStatus> {
    let end = Instant::now() + Duration::from_secs_f64(real_s);
    while Instant::now() < end {
        if let Some(s) = handle.status()
            && f(&s)
        {
            return Some(s);
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    handle.status()
}

fn agent_cfg(
    dir: &std::path::Path,
    flavour: Flavour,
    off: u16,
    mqtt_port: u16,
    home: cairn_proto::GeoPoint,
) -> cairn_onboard::config::OnboardConfig {
    let mut cfg = agent_config(dir);
    test_safety(&Geo::new(home), &mut cfg);
    cfg.clock_speedup = SPEEDUP;
    cfg.gcs.port = mqtt_port;
    cfg.gcs.resend_after_s = 5.0;
    cfg.autopilot.url = match flavour {
        Flavour::Px4 => format!("udpin:127.0.0.1:{}", 14540 + off),
        Flavour::ArduPilot => format!("tcp:127.0.0.1:{}", 5760 + off),
    };
    cfg
}

async fn fly_over_sockets(flavour: Flavour) {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .try_init();
    let dir = tempfile::tempdir().expect("tempdir");
    let off = offset();
    let sim = sim(flavour, off);
    let home = sim.truth(0).expect("vehicle").home;
    let geo = Geo::new(home);
    let mqtt_port = free_port();
    spawn_broker(mqtt_port);
    let mut gcs = GcsClient::connect(mqtt_port, "gcs-test", false);
    let cfg = agent_cfg(dir.path(), flavour, off, mqtt_port, home);
    let (handle, task_handle) = shell::spawn(cfg).expect("agent starts");
    let s = wait_for(&handle, 20.0, |s| {
        s.mqtt_connected && s.mavlink_link_up && s.vehicle.home.is_some()
    })
    .await;
    assert!(
        s.as_ref()
            .is_some_and(|s| s.mqtt_connected && s.mavlink_link_up),
        "{flavour:?}: links not up: {s:?}"
    );

    // Malformed payload and a refused task first: both rejected, nothing flies.
    gcs.send_raw(Channel::Tasks, b"\x00garbage".to_vec()).await;
    gcs.send(task(
        "bad",
        TaskKind::WaypointPath {
            waypoints: vec![geo.at(350.0, 0.0, 25.0)],
            speed_m_s: None,
        },
        false,
    ))
    .await;
    gcs.send(task(
        "t1",
        TaskKind::WaypointPath {
            waypoints: vec![geo.at(80.0, 80.0, 25.0), geo.at(-60.0, 120.0, 25.0)],
            speed_m_s: Some(8.0),
        },
        false,
    ))
    .await;
    gcs.send(task(
        "t2",
        TaskKind::Hold {
            duration_s: Some(5.0),
        },
        false,
    ))
    .await;
    gcs.send(task("t3", TaskKind::ReturnHome, false)).await;
    let s = wait_for(&handle, 120.0, |s| s.mission_state == MissionState::Landed).await;
    assert!(
        s.as_ref()
            .is_some_and(|s| s.mission_state == MissionState::Landed),
        "{flavour:?}: {s:?}"
    );
    let s = s.expect("status");
    assert!(s.stats.mqtt_rejected >= 1, "{:?}", s.stats);
    let t = sim.truth(0).expect("vehicle");
    assert!(
        t.enu.e.hypot(t.enu.n) < 5.0,
        "{flavour:?} landed at {:?}",
        t.enu
    );

    // What the GCS saw: task statuses including the refusal with its reason; telemetry.
    let mut seen = Vec::new();
    while let Ok((topic, env)) = gcs.rx.try_recv() {
        seen.push((topic, env));
    }
    let refused = seen.iter().find_map(|(_, e)| match &e.message {
        Message::TaskStatus(s) if s.task.as_str() == "bad" => Some(s.state.clone()),
        _ => None,
    });
    assert!(
        matches!(&refused, Some(cairn_proto::TaskState::Rejected { reason }) if reason.contains("exclusion")),
        "{refused:?}"
    );
    assert!(seen.iter().any(|(_, e)| matches!(&e.message, Message::TaskStatus(s) if s.task.as_str() == "t1" && s.state == cairn_proto::TaskState::Completed)));
    assert!(
        seen.iter()
            .any(|(_, e)| matches!(e.message, Message::Telemetry(_)))
    );

    // The flight log exists and summarises.
    let log_path = s.flight_log.clone();
    handle.shutdown();
    let _ = tokio::time::timeout(Duration::from_secs(5), task_handle).await;
    let logs: Vec<_> = std::fs::read_dir(dir.path().join("logs"))
        .expect("log dir")
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .collect();
    let mut transitions = 0;
    for p in &logs {
        if let Ok(sum) = cairn_onboard::flight_log::summarize(p) {
            transitions += sum.transitions.len();
        }
    }
    assert!(
        transitions >= 8,
        "{flavour:?}: {transitions} transitions in {logs:?} (current {log_path:?})"
    );
    sim.shutdown();
}

/// Socket tests run one at a time: each runs a sped-up simulator, an agent and a broker, and
/// CI has 2 cores.
fn serial<F: std::future::Future<Output = ()>>(f: F) {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _guard = LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    rt.block_on(f);
}

#[test]
fn px4_over_udp_and_mqtt() {
    serial(fly_over_sockets(Flavour::Px4));
}

#[test]
fn ardupilot_over_tcp_and_mqtt() {
    serial(fly_over_sockets(Flavour::ArduPilot));
}

fn clue(n: u64) -> ClueReport {
    ClueReport {
        clue: ClueId::from_drone(&drone_id(), n),
        drone: drone_id(),
        detected_at: MissionTime::from_millis(n * 1000),
        label: "backpack".into(),
        bbox: BoundingBox {
            x: 10.0,
            y: 10.0,
            width: 20.0,
            height: 20.0,
            image_width: 640,
            image_height: 480,
        },
        c_cv: 0.7,
        position: cairn_proto::GeoPoint::new(40.3430, -105.6830, 2900.0, 0.0),
        error_radius_m: 5.0,
        description: None,
        attributes: Default::default(),
        thumbnail: None,
        frames: 1,
    }
}

struct Broker(std::process::Child);

impl Broker {
    fn start(port: u16) -> Broker {
        let child = std::process::Command::new(env!("CARGO_BIN_EXE_cairn-test-broker"))
            .arg(port.to_string())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("broker starts");
        std::thread::sleep(Duration::from_millis(300));
        Broker(child)
    }
    fn kill(mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Drop for Broker {
    fn drop(&mut self) {
        let _ = self.0.kill();
    }
}

/// Broker killed mid-flight and the agent process restarted while it is down: every clue
/// report reaches the GCS exactly once after de-duplication by message id.
#[test]
fn broker_restart_and_agent_restart_lose_and_double_no_clue() {
    serial(broker_restart());
}

async fn broker_restart() {
    let dir = tempfile::tempdir().expect("tempdir");
    let off = offset();
    let sim = sim(Flavour::Px4, off);
    let home = sim.truth(0).expect("vehicle").home;
    let geo = Geo::new(home);
    let port = free_port();
    let broker = Broker::start(port);
    let mut gcs = GcsClient::connect(port, "gcs-dedup", true);
    let mut cfg = agent_cfg(dir.path(), Flavour::Px4, off, port, home);
    cfg.gcs.link_loss.continue_s = 600.0; // this test is about delivery, not the loss policy
    let (handle, task_handle) = shell::spawn(cfg.clone()).expect("agent starts");
    assert!(
        wait_for(&handle, 20.0, |s| s.mqtt_connected && s.mavlink_link_up)
            .await
            .is_some_and(|s| s.mqtt_connected)
    );
    gcs.send(task(
        "long",
        TaskKind::WaypointPath {
            waypoints: vec![
                geo.at(0.0, 300.0, 25.0),
                geo.at(-300.0, 300.0, 25.0),
                geo.at(-300.0, -300.0, 25.0),
            ],
            speed_m_s: Some(5.0),
        },
        false,
    ))
    .await;
    assert!(
        wait_for(&handle, 60.0, |s| s.mission_state == MissionState::Transit)
            .await
            .is_some_and(|s| s.mission_state == MissionState::Transit)
    );

    let mut sent = Vec::new();
    for n in 0..10 {
        sent.push(handle.report_clue(clue(n)).await.expect("agent running"));
        tokio::time::sleep(Duration::from_millis(30)).await;
    }
    // Broker dies mid-flight; clues keep coming.
    broker.kill();
    for n in 10..20 {
        sent.push(handle.report_clue(clue(n)).await.expect("agent running"));
        tokio::time::sleep(Duration::from_millis(30)).await;
    }
    assert!(
        wait_for(&handle, 10.0, |s| !s.mqtt_connected)
            .await
            .is_some_and(|s| !s.mqtt_connected)
    );
    // The agent process restarts while the broker is down: the journal keeps the records.
    handle.shutdown();
    let _ = tokio::time::timeout(Duration::from_secs(5), task_handle).await;
    let (handle, task_handle) = shell::spawn(cfg).expect("agent restarts");
    let restored = wait_for(&handle, 5.0, |s| s.outbox_len >= 10)
        .await
        .map(|s| s.outbox_len)
        .unwrap_or(0);
    assert!(restored >= 10, "journal restored only {restored} records");
    for n in 20..30 {
        sent.push(handle.report_clue(clue(n)).await.expect("agent running"));
    }
    let broker = Broker::start(port);
    let done = wait_for(&handle, 60.0, |s| s.mqtt_connected && s.outbox_len == 0).await;
    assert!(
        done.as_ref().is_some_and(|s| s.outbox_len == 0),
        "outbox not drained: {done:?}"
    );
    tokio::time::sleep(Duration::from_millis(500)).await;

    // Count at the GCS: by message id (de-duplicated) and raw.
    let mut by_id: HashMap<cairn_proto::MessageId, u32> = HashMap::new();
    let mut clue_ids: HashSet<String> = HashSet::new();
    let mut raw = 0u32;
    // Boot epochs (`seq >> 32`) in order of arrival, and the second run's own records'.
    let mut epochs = Vec::new();
    let mut second_run_epochs = HashSet::new();
    let second_run: HashSet<cairn_proto::MessageId> = sent[20..].iter().copied().collect();
    while let Ok((_, env)) = gcs.rx.try_recv() {
        if let Message::ClueReport(c) = &env.message {
            raw += 1;
            *by_id.entry(env.id).or_default() += 1;
            clue_ids.insert(c.clue.to_string());
            epochs.push(env.seq >> 32);
            if second_run.contains(&env.id) {
                second_run_epochs.insert(env.seq >> 32);
            }
        }
    }
    // Envelope numbering continues across the restart in a new boot epoch, never backwards:
    // what the restarted agent sends, its predecessor's journaled records included (they
    // are stamped and numbered when sent), is numbered in the new epoch.
    assert!(
        epochs.is_sorted() && epochs.first() == Some(&1) && epochs.last() == Some(&2),
        "seq epochs in arrival order went backwards across the restart: {epochs:?}"
    );
    assert_eq!(second_run_epochs, HashSet::from([2]));
    let unique = by_id.len() as u32;
    let duplicates: u32 = by_id.values().map(|n| n - 1).sum();
    println!(
        "clue reports: sent {}, received {raw} raw, {unique} unique, {duplicates} duplicates",
        sent.len()
    );
    assert_eq!(unique, 30, "lost clue reports");
    assert_eq!(clue_ids.len(), 30);
    assert!(
        sent.iter().all(|id| by_id.contains_key(id)),
        "every sent id arrived"
    );
    assert_eq!(
        raw,
        unique + duplicates,
        "duplicates are exact re-sends of the same message id"
    );
    // The GCS withheld the first ack of every clue, so each was delivered at least twice
    // (the first copy may also have been lost with the broker): re-sent until acknowledged.
    assert!(
        by_id.values().all(|n| *n >= 1) && duplicates >= 20,
        "{duplicates} duplicates"
    );
    handle.shutdown();
    let _ = tokio::time::timeout(Duration::from_secs(5), task_handle).await;
    broker.kill();
    sim.shutdown();
}

/// The flight controller's link is cut mid-flight at the simulator's sockets: the agent
/// detects the loss from missing heartbeats, latches its failsafe, and when the link comes
/// back commands the configured regain action (RTL here); the aircraft comes home and lands.
async fn fc_link_loss(flavour: Flavour) {
    let dir = tempfile::tempdir().expect("tempdir");
    let off = offset();
    let sim = sim(flavour, off);
    let home = sim.truth(0).expect("vehicle").home;
    let geo = Geo::new(home);
    let mqtt_port = free_port();
    spawn_broker(mqtt_port);
    let mut gcs = GcsClient::connect(mqtt_port, "gcs-fc-loss", false);
    let mut cfg = agent_cfg(dir.path(), flavour, off, mqtt_port, home);
    cfg.autopilot.on_link_regained = cairn_onboard::safety::FailsafeAction::Rtl;
    let (handle, task_handle) = shell::spawn(cfg).expect("agent starts");
    assert!(
        wait_for(&handle, 20.0, |s| s.mqtt_connected && s.mavlink_link_up)
            .await
            .is_some_and(|s| s.mavlink_link_up),
        "{flavour:?}: links not up"
    );
    gcs.send(task(
        "out",
        TaskKind::WaypointPath {
            waypoints: vec![geo.at(0.0, 300.0, 25.0)],
            speed_m_s: Some(6.0),
        },
        false,
    ))
    .await;
    let s = wait_for(&handle, 90.0, |s| {
        s.mission_state == MissionState::Transit && sim.truth(0).is_some_and(|t| t.enu.n > 50.0)
    })
    .await;
    assert!(
        s.is_some_and(|s| s.mission_state == MissionState::Transit),
        "{flavour:?}: never in transit"
    );

    assert!(sim.cut_link(0, true));
    let lost = wait_for(&handle, 20.0, |s| !s.mavlink_link_up).await;
    assert!(
        lost.as_ref().is_some_and(|s| !s.mavlink_link_up),
        "{flavour:?}: link loss not detected: {lost:?}"
    );
    let lost = wait_for(&handle, 5.0, |s| s.mission_state == MissionState::Failsafe).await;
    assert_eq!(
        lost.map(|s| s.mission_state),
        Some(MissionState::Failsafe),
        "{flavour:?}: no failsafe on link loss"
    );
    let dropped = sim.link_stats()[0];
    tokio::time::sleep(Duration::from_secs(1)).await;
    assert!(sim.cut_link(0, false));

    let regained = wait_for(&handle, 20.0, |s| s.mavlink_link_up).await;
    assert!(
        regained.is_some_and(|s| s.mavlink_link_up),
        "{flavour:?}: link not regained"
    );
    let deadline = Instant::now() + Duration::from_secs(30);
    while Instant::now() < deadline && sim.truth(0).is_some_and(|t| t.mode_name != "RTL") {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let t = sim.truth(0).expect("vehicle");
    assert_eq!(t.mode_name, "RTL", "{flavour:?}: regain action not flown");
    let deadline = Instant::now() + Duration::from_secs(120);
    while Instant::now() < deadline && sim.truth(0).is_some_and(|t| !t.landed || t.armed) {
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let t = sim.truth(0).expect("vehicle");
    assert!(t.landed && !t.armed, "{flavour:?} did not land: {t:?}");
    assert!(
        t.enu.e.hypot(t.enu.n) < 10.0,
        "{flavour:?} landed at {:?}",
        t.enu
    );
    assert!(
        dropped.frames_dropped_out > 0,
        "the cut dropped nothing: {dropped:?}"
    );
    handle.shutdown();
    let _ = tokio::time::timeout(Duration::from_secs(5), task_handle).await;
    sim.shutdown();
}

#[test]
fn px4_flight_controller_link_loss_over_udp() {
    serial(fc_link_loss(Flavour::Px4));
}

#[test]
fn ardupilot_flight_controller_link_loss_over_tcp() {
    serial(fc_link_loss(Flavour::ArduPilot));
}
