//! End to end over real sockets (issue 20): the agent's shell flies `cairn-sim` (PX4 over
//! UDP, ArduPilot over TCP, 5x real time) from a task sent over MQTT, up and home again, and
//! the flight controller refuses no arm command: the agent waited in preflight, saying why,
//! until the vehicle's EKF had a position. Counted on both sides: the simulator's refused
//! arm commands and the refusals in the agent's flight log (`log summarize`).

#![cfg(not(target_arch = "aarch64"))]
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use cairn_onboard::config::OnboardConfig;
use cairn_onboard::mission::MissionState;
use cairn_onboard::shell::{self, AgentHandle, AgentStatus};
use cairn_proto::topics::{self, Channel};
use cairn_proto::{
    DroneId, Enu, EnuFrame, Envelope, GeoPoint, GeoPolygon, Message, MessageId, MissionId,
    MissionTime, NodeId, TaskAssignment, TaskId, TaskKind,
};
use cairn_sim::config::Flavour;
use cairn_sim::{SimConfig, runner};
use std::time::{Duration, Instant};

const SPEEDUP: f64 = 5.0;

fn drone() -> DroneId {
    DroneId::new("uav-1").unwrap()
}
fn mission() -> MissionId {
    MissionId::new("m-arm").unwrap()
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
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    None
}

async fn fly(flavour: Flavour) {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .try_init();
    let off = (common::free_port() % 2000) + 7000;
    let mut sc = SimConfig {
        vehicles: 1,
        flavour,
        speedup: SPEEDUP,
        ..SimConfig::default()
    };
    sc.ports.port_offset = off;
    sc.ports.px4_gcs_link = false;
    let sim = runner::spawn(sc).expect("sim starts");
    let home = sim.truth(0).unwrap().home;
    let frame = EnuFrame::new(GeoPoint::new(home.lat, home.lon, home.alt_amsl_m, 0.0));
    let at = |e: f64, n: f64, u: f64| {
        let p = frame.to_geo(&Enu::new(e, n, u));
        GeoPoint::new(p.lat, p.lon, p.alt_amsl_m, u)
    };
    let mqtt_port = common::free_port();
    common::broker(mqtt_port);

    let dir = tempfile::tempdir().unwrap();
    let mut cfg = OnboardConfig::new(drone(), mission());
    cfg.gcs.outbox_dir = dir.path().join("outbox");
    cfg.log.dir = dir.path().join("logs");
    cfg.gcs.port = mqtt_port;
    cfg.clock_speedup = SPEEDUP;
    cfg.flight.takeoff_alt_m = 20.0;
    cfg.flight.return_alt_m = 20.0;
    cfg.safety.inclusion = vec![GeoPolygon::new(
        [
            (-300.0, -300.0),
            (300.0, -300.0),
            (300.0, 300.0),
            (-300.0, 300.0),
        ]
        .iter()
        .map(|(e, n)| frame.enu_to_latlon(&Enu::new(*e, *n, 0.0)))
        .collect(),
    )];
    cfg.autopilot.url = match flavour {
        Flavour::Px4 => format!("udpin:127.0.0.1:{}", 14540 + off),
        Flavour::ArduPilot => format!("tcp:127.0.0.1:{}", 5760 + off),
    };
    let (handle, task) = shell::spawn(cfg).expect("agent starts");
    wait_for(&handle, 20.0, |s| s.mqtt_connected && s.mavlink_link_up)
        .await
        .expect("links up");

    // The ground station's side: two tasks on the agent's task channel.
    let mut opts = rumqttc::MqttOptions::new("gcs-arm-test", "127.0.0.1", mqtt_port);
    opts.set_keep_alive(Duration::from_secs(5));
    let (client, mut el) = rumqttc::AsyncClient::new(opts, 64);
    let pump = tokio::spawn(async move {
        loop {
            if el.poll().await.is_err() {
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    });
    let topic = topics::drone_topic(&mission(), &drone(), Channel::Tasks);
    for (i, (id, kind)) in [
        (
            "out",
            TaskKind::WaypointPath {
                waypoints: vec![at(0.0, 60.0, 20.0)],
                speed_m_s: Some(8.0),
            },
        ),
        ("home", TaskKind::ReturnHome),
    ]
    .into_iter()
    .enumerate()
    {
        let env = Envelope::new(
            MessageId::from_u128(1000 + i as u128),
            NodeId::Gcs,
            i as u64 + 1,
            MissionTime::ZERO,
            Message::TaskAssignment(TaskAssignment {
                task: TaskId::new(id).unwrap(),
                drone: drone(),
                kind,
                priority: 1,
                strategy: None,
                rationale: "test".into(),
                preempt: false,
            }),
        );
        client
            .publish(
                topic.clone(),
                rumqttc::QoS::AtLeastOnce,
                false,
                cairn_proto::encode(&env),
            )
            .await
            .unwrap();
    }

    // It waits in preflight while the EKF aligns, saying why.
    let waiting = wait_for(&handle, 20.0, |s| {
        s.mission_state == MissionState::Preflight && s.preflight_blocker.is_some()
    })
    .await
    .expect("waits in preflight");
    let why = waiting.preflight_blocker.unwrap();
    assert!(why.contains("flight controller not ready"), "{why}");
    let landed = wait_for(&handle, 90.0, |s| s.mission_state == MissionState::Landed).await;
    assert!(landed.is_some(), "{flavour:?}: {:?}", handle.status());
    let refused_by_sim = sim.with_swarm(|s| s.vehicle(0).unwrap().stats.arm_refused);

    handle.shutdown();
    let _ = tokio::time::timeout(Duration::from_secs(5), task).await;
    pump.abort();
    let mut arm_refusals = Vec::new();
    let mut transitions = Vec::new();
    for e in std::fs::read_dir(dir.path().join("logs")).unwrap() {
        if let Ok(s) = cairn_onboard::flight_log::summarize(&e.unwrap().path()) {
            arm_refusals.extend(s.arm_refusals);
            transitions.extend(s.transitions);
        }
    }
    eprintln!(
        "{flavour:?}: waited with '{why}'; arm refusals: simulator {refused_by_sim}, flight log {}",
        arm_refusals.len()
    );
    assert!(
        transitions.iter().any(|t| t.contains("\"takeoff\"")),
        "{transitions:?}"
    );
    assert_eq!(refused_by_sim, 0, "{flavour:?}");
    assert!(arm_refusals.is_empty(), "{flavour:?}: {arm_refusals:?}");
    // `log replay`: the run's flight logs (the flight, and the one opened after landing), in
    // order, fed back through a fresh core reproduce every output the shell logged.
    let mut logs: Vec<(MissionTime, std::path::PathBuf)> =
        std::fs::read_dir(dir.path().join("logs"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .map(|p| {
                let first = cairn_onboard::flight_log::read_records(std::slice::from_ref(&p))
                    .unwrap()
                    .first()
                    .map_or(MissionTime::ZERO, |r| r.time);
                (first, p)
            })
            .collect();
    logs.sort();
    let paths: Vec<_> = logs.into_iter().map(|(_, p)| p).collect();
    let records = cairn_onboard::flight_log::read_records(&paths).unwrap();
    let report = cairn_onboard::agent::replay::replay(&records, 5).unwrap();
    eprintln!(
        "{flavour:?}: replay of {} flight log(s): {report}",
        paths.len()
    );
    assert!(report.identical(), "{flavour:?}: {report}");
    sim.shutdown();
}

/// One socket flight at a time: CI has 2 cores.
fn serial<F: std::future::Future<Output = ()>>(f: F) {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _guard = LOCK.lock().unwrap_or_else(|e| e.into_inner());
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
        .block_on(f);
}

#[test]
fn px4_flight_over_udp_has_no_arm_refusal() {
    serial(fly(Flavour::Px4));
}

#[test]
fn ardupilot_flight_over_tcp_has_no_arm_refusal() {
    serial(fly(Flavour::ArduPilot));
}
