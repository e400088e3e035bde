//! Issue 4 target: the agent's resident memory stays under 50 MB while flying. Runs the real
//! `cairn-onboard` binary against a sped-up PX4 simulator and an in-process MQTT broker, gives
//! it a task over MQTT, and reads `VmRSS` from `/proc/<pid>/status` while it flies.

// Host only: needs the simulator and the broker (x86-64 dev-dependencies).
#![cfg(not(target_arch = "aarch64"))]

use cairn_onboard::config::OnboardConfig;
use cairn_proto::topics::{self, Channel};
use cairn_proto::{
    DroneId, Envelope, Message, MessageId, MissionId, MissionTime, NodeId, TaskAssignment, TaskId,
    TaskKind,
};
use std::time::{Duration, Instant};

mod common;
use common::{broker, free_port};

fn vm_rss_kb(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines()
        .find(|l| l.starts_with("VmRSS:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

#[test]
fn agent_resident_memory_while_flying_is_under_50_mb() {
    if !std::path::Path::new("/proc/self/status").exists() {
        println!("skipped: no /proc on this system");
        return;
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let offset = free_port() % 1000 + 3000;
    let mut sc = cairn_sim::SimConfig {
        vehicles: 1,
        speedup: 5.0,
        ..cairn_sim::SimConfig::default()
    };
    sc.ports.port_offset = offset;
    sc.ports.px4_gcs_link = false;
    let sim = cairn_sim::runner::spawn(sc).expect("sim");
    let home = sim.truth(0).expect("vehicle").home;
    let port = free_port();
    broker(port);

    let drone = DroneId::new("uav-1").expect("id");
    let mission = MissionId::new("rss-test").expect("id");
    let mut cfg = OnboardConfig::new(drone.clone(), mission.clone());
    cfg.autopilot.url = format!("udpin:127.0.0.1:{}", 14540 + offset);
    cfg.gcs.port = port;
    cfg.gcs.outbox_dir = dir.path().join("outbox");
    cfg.log.dir = dir.path().join("logs");
    cfg.clock_speedup = 5.0;
    cfg.flight.takeoff_alt_m = 20.0;
    let cfg_path = dir.path().join("onboard.toml");
    std::fs::write(&cfg_path, toml::to_string(&cfg).expect("config serialises"))
        .expect("write config");

    // CAIRN_ONBOARD_CMD runs another build of the agent, e.g. the aarch64 binary under
    // `qemu-aarch64 -L /usr/aarch64-linux-gnu ...` (cross/README.md); words split on spaces.
    let command = std::env::var("CAIRN_ONBOARD_CMD")
        .unwrap_or_else(|_| env!("CARGO_BIN_EXE_cairn-onboard").to_owned());
    let mut words = command.split_whitespace();
    let program = words.next().expect("CAIRN_ONBOARD_CMD is empty");
    println!("agent command: {command}");
    let mut child = std::process::Command::new(program)
        .args(words)
        .args(["--config", cfg_path.to_str().expect("utf-8 path"), "run"])
        .env("RUST_LOG", "warn")
        .spawn()
        .expect("agent binary starts");
    let pid = child.id();

    // The GCS side: publish a long waypoint task once the agent subscribed.
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    let frame = cairn_proto::EnuFrame::new(home);
    let wp = |e: f64, n: f64| {
        let mut p = frame.to_geo(&cairn_proto::Enu::new(e, n, 25.0));
        p.alt_rel_m = 25.0;
        p
    };
    let task = Message::TaskAssignment(TaskAssignment {
        task: TaskId::new("rss").expect("id"),
        drone: drone.clone(),
        kind: TaskKind::WaypointPath {
            waypoints: vec![wp(0.0, 400.0), wp(400.0, 400.0), wp(400.0, 0.0)],
            speed_m_s: Some(8.0),
        },
        priority: 1,
        strategy: None,
        rationale: "memory test".into(),
        preempt: false,
    });
    let payload = cairn_proto::encode(&Envelope::new(
        MessageId::from_u128(1),
        NodeId::Gcs,
        1,
        MissionTime::ZERO,
        task,
    ));
    let topic = topics::drone_topic(&mission, &drone, Channel::Tasks);
    rt.block_on(async {
        let (client, mut el) =
            rumqttc::AsyncClient::new(rumqttc::MqttOptions::new("gcs-rss", "127.0.0.1", port), 16);
        tokio::spawn(async move {
            loop {
                if el.poll().await.is_err() {
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            }
        });
        // Re-publish for a while: the agent de-duplicates by message id.
        for _ in 0..40 {
            let _ = client
                .publish(
                    topic.clone(),
                    rumqttc::QoS::AtLeastOnce,
                    false,
                    payload.clone(),
                )
                .await;
            tokio::time::sleep(Duration::from_millis(250)).await;
        }
    });

    let start = Instant::now();
    let mut max_kb = 0;
    let mut flying_samples = 0;
    while start.elapsed() < Duration::from_secs(40) {
        let t = sim.truth(0).expect("vehicle");
        if let Some(kb) = vm_rss_kb(pid)
            && t.position.alt_rel_m > 10.0
        {
            max_kb = max_kb.max(kb);
            flying_samples += 1;
            if flying_samples >= 40 {
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(250));
    }
    let _ = child.kill();
    let _ = child.wait();
    sim.shutdown();
    println!(
        "agent VmRSS while flying: max {:.1} MB over {flying_samples} samples",
        max_kb as f64 / 1024.0
    );
    assert!(
        flying_samples >= 10,
        "the agent never flew ({flying_samples} samples)"
    );
    // The 50 MB target is the native agent's. Another build run through CAIRN_ONBOARD_CMD
    // (the aarch64 agent under qemu-aarch64) also carries the emulator and its translation
    // cache, so there the flight itself is the proof and the figure is only reported.
    if std::env::var_os("CAIRN_ONBOARD_CMD").is_none() {
        assert!(max_kb < 50 * 1024, "VmRSS {max_kb} kB");
    }
}
