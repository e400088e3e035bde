//! The agent's real shell against `cairn-sim` over UDP, with `clock_speedup` wrong on
//! purpose (1 while the simulator runs 20x real time): the mission clock follows the flight
//! controller's SYSTEM_TIME, so the flight-controller link-loss timer and the battery-drain
//! estimate run on the flight controller's clock (issue 20).

#![cfg(not(target_arch = "aarch64"))]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use cairn_onboard::config::OnboardConfig;
use cairn_onboard::shell::{self, AgentHandle, AgentStatus};
use cairn_proto::{DroneId, MissionId};
use cairn_sim::config::Flavour;
use cairn_sim::{SimConfig, runner};
use std::time::{Duration, Instant};

const SIM_SPEEDUP: f64 = 20.0;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("free port")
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

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wrong_clock_speedup_still_times_link_loss_and_battery_drain_by_the_fc_clock() {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .try_init();
    let off = (free_port() % 2000) + 5000;
    let mut sc = SimConfig {
        vehicles: 1,
        flavour: Flavour::Px4,
        speedup: SIM_SPEEDUP,
        ..SimConfig::default()
    };
    sc.ports.port_offset = off;
    sc.ports.px4_gcs_link = false;
    // A tiny pack: 20 W of avionics on the ground drain 2 Wh at 16.7 % per minute.
    sc.battery.capacity_wh = 2.0;
    let sim = runner::spawn(sc).expect("sim starts");

    let dir = tempfile::tempdir().unwrap();
    let mut cfg = OnboardConfig::new(
        DroneId::new("uav-1").unwrap(),
        MissionId::new("m-clock").unwrap(),
    );
    cfg.gcs.outbox_dir = dir.path().join("outbox");
    cfg.log.dir = dir.path().join("logs");
    // No broker: the MQTT side stays down, which this test does not need.
    cfg.gcs.port = free_port();
    cfg.autopilot.url = format!("udpin:127.0.0.1:{}", 14540 + off);
    // Wrong on purpose: the simulator runs 20x real time.
    cfg.clock_speedup = 1.0;
    // 3 s of flight-controller time: 0.15 s of wall time at 20x (3 s if the config ruled).
    cfg.autopilot.heartbeat_timeout_s = 3.0;
    let (handle, task) = shell::spawn(cfg).expect("agent starts");

    // The mission clock follows the flight controller's: about 20 mission seconds a second.
    let s = wait_for(&handle, 20.0, |s| s.mavlink_link_up && s.clock_from_fc)
        .await
        .expect("link up and the FC clock measured");
    let (w0, a0, f0) = (Instant::now(), s.now, sim.now());
    tokio::time::sleep(Duration::from_secs(2)).await;
    let s = handle.status().unwrap();
    let (w1, a1, f1) = (Instant::now(), s.now, sim.now());
    let wall = w1.duration_since(w0).as_secs_f64();
    let agent_rate = a1.since(a0).as_secs_f64() / wall;
    let sim_rate = f1.since(f0).as_secs_f64() / wall;
    eprintln!(
        "clock: agent {agent_rate:.2}x, simulator {sim_rate:.2}x real time, measured rate {:.2}",
        s.clock_rate
    );
    assert!(
        (agent_rate / sim_rate - 1.0).abs() < 0.15,
        "agent {agent_rate:.2}x vs simulator {sim_rate:.2}x"
    );
    assert!(
        (s.clock_rate / sim_rate - 1.0).abs() < 0.15,
        "{}",
        s.clock_rate
    );

    // Battery drain, per minute of the flight controller's time (16.7 %/min modelled; with
    // the configured clock it would read 20 times that).
    let s = wait_for(&handle, 20.0, |s| s.battery_drain_pct_per_min.is_some())
        .await
        .expect("a drain estimate");
    let drain = s.battery_drain_pct_per_min.unwrap();
    eprintln!("battery drain estimate {drain:.1} %/min (modelled 16.7)");
    assert!((12.0..22.0).contains(&drain), "drain {drain} %/min");

    // Link loss after 3 s of flight-controller time, not 3 s of wall time.
    let cut_at = Instant::now();
    assert!(sim.cut_link(0, true));
    let s = wait_for(&handle, 10.0, |s| !s.mavlink_link_up)
        .await
        .expect("link loss detected");
    let took = cut_at.elapsed().as_secs_f64();
    eprintln!("link loss detected after {took:.2} s wall");
    assert!(took < 1.0, "link loss took {took:.2} s of wall time");
    assert!(!s.mavlink_link_up);

    handle.shutdown();
    let _ = tokio::time::timeout(Duration::from_secs(5), task).await;
    sim.shutdown();
}
