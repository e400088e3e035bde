//! Issue 4: the MQTT last will marks a drone offline. The real `cairn-onboard` binary
//! connects to an in-process broker and announces itself online; it is then killed with
//! SIGKILL (no clean disconnect, as in a crash or power loss), and the broker must deliver
//! the will: a retained `Presence { online: false }` on the drone's presence topic.

// Host only: needs the simulator and the broker (x86-64 dev-dependencies).
#![cfg(not(target_arch = "aarch64"))]

use cairn_onboard::config::OnboardConfig;
use cairn_proto::topics::{self, Channel};
use cairn_proto::{DroneId, Message, MissionId};
use std::time::{Duration, Instant};

mod common;
use common::{broker, free_port};

/// `(online, reason)` of every presence message seen on `topic` until `until` returns true.
async fn watch_presence(
    el: &mut rumqttc::EventLoop,
    deadline: Instant,
    seen: &mut Vec<(bool, String)>,
    until: impl Fn(&[(bool, String)]) -> bool,
) {
    while Instant::now() < deadline && !until(seen) {
        let ev = tokio::time::timeout(Duration::from_millis(200), el.poll()).await;
        match ev {
            Ok(Ok(rumqttc::Event::Incoming(rumqttc::Packet::Publish(p)))) => {
                let env = cairn_proto::decode(&p.payload).expect("presence decodes");
                if let Message::Presence(pr) = env.message {
                    seen.push((pr.online, pr.reason));
                }
            }
            Ok(Err(_)) => tokio::time::sleep(Duration::from_millis(100)).await,
            _ => {}
        }
    }
}

#[test]
fn killed_agent_is_marked_offline_by_its_last_will() {
    let dir = tempfile::tempdir().expect("tempdir");
    let port = free_port();
    broker(port);
    let drone = DroneId::new("uav-7").expect("id");
    let mission = MissionId::new("will-test").expect("id");
    let mut cfg = OnboardConfig::new(drone.clone(), mission.clone());
    // No flight controller answers here: the GCS link comes up on its own.
    cfg.autopilot.url = format!("udpin:127.0.0.1:{}", free_port());
    cfg.gcs.port = port;
    cfg.gcs.outbox_dir = dir.path().join("outbox");
    cfg.log.dir = dir.path().join("logs");
    let cfg_path = dir.path().join("onboard.toml");
    std::fs::write(&cfg_path, toml::to_string(&cfg).expect("config serialises"))
        .expect("write config");

    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    let topic = topics::drone_topic(&mission, &drone, Channel::Presence);
    rt.block_on(async {
        let (client, mut el) =
            rumqttc::AsyncClient::new(rumqttc::MqttOptions::new("gcs-will", "127.0.0.1", port), 16);
        client
            .subscribe(topic.clone(), rumqttc::QoS::AtLeastOnce)
            .await
            .expect("subscribe");
        let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_cairn-onboard"))
            .args(["--config", cfg_path.to_str().expect("utf-8 path"), "run"])
            .env("RUST_LOG", "warn")
            .spawn()
            .expect("agent binary starts");

        let mut seen = Vec::new();
        let online = |s: &[(bool, String)]| s.iter().any(|(on, _)| *on);
        watch_presence(
            &mut el,
            Instant::now() + Duration::from_secs(20),
            &mut seen,
            online,
        )
        .await;
        assert!(
            online(&seen),
            "agent never announced itself online: {seen:?}"
        );

        child.kill().expect("SIGKILL the agent");
        let _ = child.wait();
        let killed_at = Instant::now();
        let offline = |s: &[(bool, String)]| s.iter().any(|(on, _)| !*on);
        watch_presence(
            &mut el,
            Instant::now() + Duration::from_secs(20),
            &mut seen,
            offline,
        )
        .await;
        let will = seen.iter().find(|(on, _)| !*on);
        assert!(
            will.is_some_and(|(_, reason)| reason.contains("last will")),
            "no last will after the kill: {seen:?}"
        );
        println!(
            "last will delivered {:.2} s after SIGKILL: {seen:?}",
            killed_at.elapsed().as_secs_f64()
        );

        // The will is retained: a GCS that connects later still learns the drone is offline.
        let (late, mut el2) =
            rumqttc::AsyncClient::new(rumqttc::MqttOptions::new("gcs-late", "127.0.0.1", port), 16);
        late.subscribe(topic.clone(), rumqttc::QoS::AtLeastOnce)
            .await
            .expect("subscribe");
        let mut late_seen = Vec::new();
        watch_presence(
            &mut el2,
            Instant::now() + Duration::from_secs(10),
            &mut late_seen,
            |s| !s.is_empty(),
        )
        .await;
        assert_eq!(
            late_seen.first().map(|(on, _)| *on),
            Some(false),
            "retained presence: {late_seen:?}"
        );
    });
}
