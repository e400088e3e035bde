//! The GCS's MQTT shell: a rumqttc client around the shared [`MissionService`]. It
//! subscribes to every drone's channels (`cairn/v1/<mission>/+/<channel>`), decodes each
//! envelope (a malformed one is logged with its reason and counted, never a panic), feeds it
//! to [`crate::mission::MissionControl::handle`], ticks the core on a fixed real-time period,
//! and publishes what the core queues (`poll_outgoing`): reliable channels at QoS 1, the
//! belief at QoS 0 and retained. The briefing is published retained at start.
//!
//! Decisions made through the oversight HTTP API go through the same service; the next tick
//! publishes what they queued.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use cairn_proto::topics::{self, Channel};
use cairn_proto::{Envelope, Message, MessageId, MissionId, NodeId};
use rumqttc::{AsyncClient, Event, MqttOptions, Packet, QoS};
use serde::{Deserialize, Serialize};
use tokio::sync::{mpsc, watch};

use crate::service::MissionService;

/// `[mqtt]`: how the GCS reaches the broker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MqttConfig {
    /// Broker host (the embedded broker listens on loopback).
    pub host: String,
    /// Broker port.
    pub port: u16,
    /// MQTT client id.
    pub client_id: String,
    /// MQTT keep-alive, seconds.
    pub keep_alive_s: u64,
    /// Real-time period of the core's tick (unattended approvals, silent drones, coverage,
    /// allocation), milliseconds.
    pub tick_ms: u64,
}

impl Default for MqttConfig {
    fn default() -> Self {
        MqttConfig {
            host: "127.0.0.1".into(),
            port: 1883,
            client_id: "cairn-gcs".into(),
            keep_alive_s: 5,
            tick_ms: 100,
        }
    }
}

impl MqttConfig {
    /// Checks every field; the error names it.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |field: &'static str, message: String| Err(ConfigError { field, message });
        if self.host.trim().is_empty() {
            return bad("host", "must not be empty".into());
        }
        if self.port == 0 {
            return bad("port", "must not be 0".into());
        }
        if self.client_id.trim().is_empty() {
            return bad("client_id", "must not be empty".into());
        }
        if self.keep_alive_s == 0 {
            return bad("keep_alive_s", "must be at least 1".into());
        }
        if !(10..=5000).contains(&self.tick_ms) {
            return bad("tick_ms", format!("{} must be in 10..=5000", self.tick_ms));
        }
        Ok(())
    }
}

/// A bad `[mqtt]` field.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("mqtt.{field}: {message}")]
pub struct ConfigError {
    pub field: &'static str,
    pub message: String,
}

/// Counters of the shell, for the mission report and tests.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ShellStats {
    pub connected: bool,
    pub connections: u64,
    /// Publications received on CAIRN topics.
    pub received: u64,
    /// Our own publications coming back: `+` in the drone filters also matches the GCS node
    /// (MQTT 3.1.1 has no "no local" option). Skipped, not refused.
    pub own_echoes: u64,
    /// Publications refused (bad topic, undecodable, wrong sender or channel).
    pub rejected: u64,
    /// The latest refusal reasons, newest last (at most 20).
    pub recent_rejections: VecDeque<String>,
    pub published: u64,
    pub ticks: u64,
}

/// The envelope in a drone's publication, or why it was refused ([`topics::accept`]).
pub fn check(
    mission: &MissionId,
    topic: &str,
    payload: &[u8],
) -> Result<Envelope, topics::Refusal> {
    topics::accept(mission, &NodeId::Gcs, topic, payload).map(|(_, env)| env)
}

fn qos_of(topic: &str) -> (QoS, bool) {
    match topics::parse(topic).map(|t| t.channel) {
        Ok(Channel::Belief) => (QoS::AtMostOnce, true),
        Ok(Channel::Briefing) => (QoS::AtLeastOnce, true),
        Ok(c) if !c.is_reliable() => (QoS::AtMostOnce, false),
        _ => (QoS::AtLeastOnce, false),
    }
}

/// A running shell.
pub struct ShellHandle {
    stats: Arc<Mutex<ShellStats>>,
    stop: watch::Sender<bool>,
    task: tokio::task::JoinHandle<()>,
}

impl ShellHandle {
    pub fn stats(&self) -> ShellStats {
        self.stats.lock().map(|s| s.clone()).unwrap_or_default()
    }

    /// Publishes what is still queued, then disconnects.
    pub async fn shutdown(self) {
        let _ = self.stop.send(true);
        let _ = tokio::time::timeout(Duration::from_secs(3), self.task).await;
    }
}

enum Incoming {
    Connected,
    Disconnected(String),
    Publish(String, Vec<u8>),
}

/// Starts the shell on the current tokio runtime.
pub fn spawn(service: Arc<MissionService>, cfg: MqttConfig) -> Result<ShellHandle, ConfigError> {
    cfg.validate()?;
    let (mission, briefing) = service.read(|mc| {
        (
            mc.context().briefing.mission.clone(),
            mc.context().briefing.clone(),
        )
    });
    let mut opts = MqttOptions::new(cfg.client_id.clone(), cfg.host.clone(), cfg.port);
    opts.set_keep_alive(Duration::from_secs(cfg.keep_alive_s));
    opts.set_clean_session(true);
    opts.set_max_packet_size(
        cairn_proto::MAX_MESSAGE_BYTES + 1024,
        cairn_proto::MAX_MESSAGE_BYTES + 1024,
    );
    let (client, mut eventloop) = AsyncClient::new(opts, 4096);
    let (in_tx, mut in_rx) = mpsc::unbounded_channel();
    let subs: Vec<String> = [
        Channel::Telemetry,
        Channel::Clues,
        Channel::TaskStatus,
        Channel::Presence,
        Channel::ApprovalRequests,
        Channel::Alerts,
    ]
    .into_iter()
    .map(|c| topics::all_drones_filter(&mission, c))
    .collect();
    let sub_client = client.clone();
    let reader = tokio::spawn(async move {
        loop {
            match eventloop.poll().await {
                Ok(Event::Incoming(Packet::ConnAck(_))) => {
                    for s in &subs {
                        if let Err(e) = sub_client.subscribe(s.clone(), QoS::AtLeastOnce).await {
                            tracing::warn!(error = %e, topic = s, "subscribe failed");
                        }
                    }
                    if in_tx.send(Incoming::Connected).is_err() {
                        return;
                    }
                }
                Ok(Event::Incoming(Packet::Publish(p))) => {
                    if in_tx
                        .send(Incoming::Publish(p.topic.clone(), p.payload.to_vec()))
                        .is_err()
                    {
                        return;
                    }
                }
                Ok(_) => {}
                Err(e) => {
                    if in_tx.send(Incoming::Disconnected(e.to_string())).is_err() {
                        return;
                    }
                    tokio::time::sleep(Duration::from_millis(300)).await;
                }
            }
        }
    });
    let stats = Arc::new(Mutex::new(ShellStats::default()));
    let (stop, mut stop_rx) = watch::channel(false);
    let st = stats.clone();
    let task = tokio::spawn(async move {
        let bump = |f: &dyn Fn(&mut ShellStats)| {
            if let Ok(mut s) = st.lock() {
                f(&mut s);
            }
        };
        let mut tick = tokio::time::interval(Duration::from_millis(cfg.tick_ms));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let briefing_env = Envelope::new(
            MessageId::from_u128((0x6763_7301u128 << 96) | 1),
            NodeId::Gcs,
            0,
            service.now(),
            Message::MissionBriefing(briefing),
        );
        let briefing_topic = topics::gcs_topic(&mission, Channel::Briefing);
        loop {
            let mut out: Vec<(String, Envelope)> = Vec::new();
            tokio::select! {
                m = in_rx.recv() => match m {
                    Some(Incoming::Connected) => {
                        tracing::info!("GCS connected to the MQTT broker");
                        bump(&|s| { s.connected = true; s.connections += 1; });
                        out.push((briefing_topic.clone(), briefing_env.clone()));
                    }
                    Some(Incoming::Disconnected(e)) => {
                        tracing::debug!(error = %e, "MQTT connection error");
                        bump(&|s| s.connected = false);
                    }
                    Some(Incoming::Publish(topic, payload)) => {
                        bump(&|s| s.received += 1);
                        match check(&mission, &topic, &payload) {
                            Ok(env) => out = service.update(|mc, now| {
                                mc.handle(env, now);
                                std::iter::from_fn(|| mc.poll_outgoing()).collect()
                            }),
                            Err(topics::Refusal::OwnEcho) => bump(&|s| s.own_echoes += 1),
                            Err(reason) => {
                                tracing::warn!(topic, %reason, "rejected MQTT message");
                                bump(&|s| {
                                    s.rejected += 1;
                                    s.recent_rejections.push_back(format!("{topic}: {reason}"));
                                    if s.recent_rejections.len() > 20 {
                                        s.recent_rejections.pop_front();
                                    }
                                });
                            }
                        }
                    }
                    None => break,
                },
                _ = tick.tick() => {
                    bump(&|s| s.ticks += 1);
                    out = service.update(|mc, now| {
                        mc.tick(now);
                        std::iter::from_fn(|| mc.poll_outgoing()).collect()
                    });
                }
                _ = stop_rx.changed() => break,
            }
            for (topic, env) in out {
                let (qos, retain) = qos_of(&topic);
                match client
                    .publish(topic.clone(), qos, retain, cairn_proto::encode(&env))
                    .await
                {
                    Ok(()) => bump(&|s| s.published += 1),
                    Err(e) => tracing::warn!(error = %e, topic, "publish failed"),
                }
            }
        }
        // Last drain, so decisions taken just before shutdown still go out.
        let out: Vec<(String, Envelope)> =
            service.update(|mc, _| std::iter::from_fn(|| mc.poll_outgoing()).collect());
        for (topic, env) in out {
            let (qos, retain) = qos_of(&topic);
            let _ = client
                .publish(topic, qos, retain, cairn_proto::encode(&env))
                .await;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
        let _ = client.disconnect().await;
        reader.abort();
    });
    Ok(ShellHandle { stats, stop, task })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use cairn_proto::{DroneId, MissionTime, Presence};

    fn env(sender: &str, message: Message) -> Vec<u8> {
        cairn_proto::encode(&Envelope::new(
            MessageId::from_u128(7),
            NodeId::Drone(DroneId::new(sender).unwrap()),
            1,
            MissionTime::ZERO,
            message,
        ))
    }

    #[test]
    fn malformed_and_misplaced_messages_are_refused_with_a_reason() {
        let m = MissionId::new("m").unwrap();
        let d = DroneId::new("uav-1").unwrap();
        let presence = Message::Presence(Presence {
            drone: d.clone(),
            online: true,
            reason: "x".into(),
        });
        let ok = topics::drone_topic(&m, &d, Channel::Presence);
        assert!(check(&m, &ok, &env("uav-1", presence.clone())).is_ok());
        use topics::Refusal;
        let e = check(&m, &ok, b"{not json").unwrap_err();
        assert!(matches!(e, Refusal::Undecodable(_)), "{e}");
        let e = check(&m, &ok, &env("uav-2", presence.clone())).unwrap_err();
        assert!(matches!(e, Refusal::SenderNotTopicDrone { .. }), "{e}");
        let wrong = topics::drone_topic(&m, &d, Channel::Clues);
        let e = check(&m, &wrong, &env("uav-1", presence.clone())).unwrap_err();
        assert!(e.to_string().contains("channel"), "{e}");
        let other = MissionId::new("other").unwrap();
        let e = check(
            &m,
            &topics::drone_topic(&other, &d, Channel::Presence),
            b"{}",
        )
        .unwrap_err();
        assert!(e.to_string().contains("not ours"), "{e}");
        let e = check(&m, "cairn/v1/m/gcs/belief", b"{}").unwrap_err();
        assert_eq!(e, Refusal::OwnEcho);
        assert!(check(&m, "garbage", b"").is_err());
    }

    #[test]
    fn config_errors_name_the_field() {
        let mut c = MqttConfig::default();
        assert!(c.validate().is_ok());
        c.tick_ms = 0;
        let e = c.validate().unwrap_err();
        assert_eq!(e.field, "tick_ms");
        assert!(e.to_string().starts_with("mqtt.tick_ms:"), "{e}");
    }
}
