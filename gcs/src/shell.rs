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

use cairn_proto::mqtt_tls::MqttTlsConfig;
use cairn_proto::topics::{self, Channel};
use cairn_proto::{Envelope, Message, MessageId, MissionId, NodeId};
use rumqttc::{AsyncClient, Event, MqttOptions, Packet, QoS, Transport};
use serde::{Deserialize, Serialize};
use tokio::sync::{mpsc, watch};

use crate::mission::MissionInput;
use crate::service::MissionService;

/// `[mqtt]`: how the GCS reaches the broker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MqttConfig {
    /// The broker as `mqtt://HOST:PORT`, or `mqtts://HOST:PORT` (TLS: needs `[mqtt.tls]`);
    /// when set, it overrides `host` and `port`.
    pub url: Option<String>,
    /// Broker host (the embedded broker listens on loopback).
    pub host: String,
    /// Broker port.
    pub port: u16,
    /// MQTT client id.
    pub client_id: String,
    /// Username and password, when the broker asks for them (both or neither).
    pub username: Option<String>,
    pub password: Option<String>,
    /// MQTT keep-alive, seconds, in [1, 65535].
    pub keep_alive_s: u64,
    /// Reconnect backoff: the first retry after this many milliseconds, doubling up to
    /// `reconnect_max_ms`; back to the first after a successful connection.
    pub reconnect_min_ms: u64,
    pub reconnect_max_ms: u64,
    /// Real-time period of the core's tick (unattended approvals, silent drones, coverage,
    /// allocation), milliseconds.
    pub tick_ms: u64,
    /// `[mqtt.tls]`: TLS to the broker with the mission's certificates (`cairn-gcs
    /// provision` writes them and this section: `gcs/mqtt.toml`): the broker's certificate
    /// is checked against `ca_file`, the GCS presents `cert_file` (CN `gcs`, its identity in
    /// the broker's ACL). Unset: plaintext MQTT, for a laptop-only demo. A missing or bad
    /// file is refused at start, naming the field and the file.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tls: Option<MqttTlsConfig>,
}

impl Default for MqttConfig {
    fn default() -> Self {
        MqttConfig {
            url: None,
            host: "127.0.0.1".into(),
            port: 1883,
            client_id: "cairn-gcs".into(),
            username: None,
            password: None,
            keep_alive_s: 5,
            reconnect_min_ms: 300,
            reconnect_max_ms: 10_000,
            tick_ms: 100,
            tls: None,
        }
    }
}

impl MqttConfig {
    /// Checks every field; the error names it.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |field: &'static str, message: String| Err(ConfigError { field, message });
        if let Some(url) = &self.url {
            if let Err(e) = parse_url(url) {
                return bad("url", e.to_string());
            }
            match (is_tls_url(url), self.tls.is_some()) {
                (true, false) => {
                    return bad(
                        "url",
                        format!(
                            "`{url}`: mqtts:// needs [mqtt.tls] (ca_file, cert_file, key_file)"
                        ),
                    );
                }
                (false, true) => {
                    return bad(
                        "url",
                        format!("`{url}`: [mqtt.tls] is set, so the broker is mqtts://"),
                    );
                }
                _ => {}
            }
        }
        if self.host.trim().is_empty() {
            return bad("host", "must not be empty".into());
        }
        if self.port == 0 {
            return bad("port", "must not be 0".into());
        }
        if self.client_id.trim().is_empty() {
            return bad("client_id", "must not be empty".into());
        }
        if self.username.is_some() != self.password.is_some() {
            return bad("username", "username and password go together".into());
        }
        if !(1..=u64::from(u16::MAX)).contains(&self.keep_alive_s) {
            // MQTT carries it in 16 bits: 65536 would wrap to 0 (no keep-alive at all).
            return bad(
                "keep_alive_s",
                format!("{} is outside [1, 65535] s", self.keep_alive_s),
            );
        }
        if self.reconnect_min_ms == 0 || self.reconnect_min_ms > self.reconnect_max_ms {
            return bad(
                "reconnect_min_ms",
                format!(
                    "{} must be in 1..=reconnect_max_ms ({})",
                    self.reconnect_min_ms, self.reconnect_max_ms
                ),
            );
        }
        if !(10..=5000).contains(&self.tick_ms) {
            return bad("tick_ms", format!("{} must be in 10..=5000", self.tick_ms));
        }
        self.transport()?;
        Ok(())
    }

    /// TCP, or TLS with the mission's certificates when `[mqtt.tls]` is set (the files are
    /// read here: a bad one is an error naming its field and path).
    pub fn transport(&self) -> Result<Transport, ConfigError> {
        let Some(tls) = &self.tls else {
            return Ok(Transport::Tcp);
        };
        let cfg = tls.client_config("mqtt.tls").map_err(|e| ConfigError {
            field: match e.field.as_str() {
                "mqtt.tls.ca_file" => "tls.ca_file",
                "mqtt.tls.cert_file" => "tls.cert_file",
                _ => "tls.key_file",
            },
            message: format!("`{}`: {}", e.path, e.reason),
        })?;
        Ok(Transport::tls_with_config(cfg.into()))
    }

    /// The broker's host and port (`url` if set, else `host`/`port`).
    pub fn broker(&self) -> (String, u16) {
        match self.url.as_deref().map(parse_url) {
            Some(Ok(hp)) => hp,
            _ => (self.host.clone(), self.port),
        }
    }
}

/// Whether `url` asks for TLS (`mqtts://`).
pub fn is_tls_url(url: &str) -> bool {
    url.starts_with("mqtts://")
}

/// Why a string is not a broker URL ([`parse_url`]); names the string.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum UrlError {
    #[error("`{url}`: expected mqtt://HOST:PORT or mqtts://HOST:PORT")]
    Expected { url: String },
    #[error("`{url}`: port: {source}")]
    Port {
        url: String,
        source: std::num::ParseIntError,
    },
}

/// Parses `mqtt://HOST:PORT` or `mqtts://HOST:PORT`.
pub fn parse_url(url: &str) -> Result<(String, u16), UrlError> {
    let expected = || UrlError::Expected {
        url: url.to_owned(),
    };
    let rest = url
        .strip_prefix("mqtt://")
        .or_else(|| url.strip_prefix("mqtts://"))
        .ok_or_else(expected)?;
    let (host, port) = rest.rsplit_once(':').ok_or_else(expected)?;
    let port: u16 = port.parse().map_err(|source| UrlError::Port {
        url: url.to_owned(),
        source,
    })?;
    if host.is_empty() || port == 0 {
        return Err(expected());
    }
    Ok((host.to_owned(), port))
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
    /// Publications refused (bad topic, undecodable, wrong sender or channel, or stale by
    /// the mission core's time window).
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
    let (host, port) = cfg.broker();
    let mut opts = MqttOptions::new(cfg.client_id.clone(), host, port);
    opts.set_transport(cfg.transport()?);
    opts.set_keep_alive(Duration::from_secs(cfg.keep_alive_s));
    if let (Some(u), Some(p)) = (&cfg.username, &cfg.password) {
        opts.set_credentials(u.clone(), p.clone());
    }
    let (backoff_min, backoff_max) = (
        Duration::from_millis(cfg.reconnect_min_ms),
        Duration::from_millis(cfg.reconnect_max_ms),
    );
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
        let mut backoff = backoff_min;
        loop {
            match eventloop.poll().await {
                Ok(Event::Incoming(Packet::ConnAck(_))) => {
                    backoff = backoff_min;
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
                    tokio::time::sleep(backoff).await;
                    backoff = (backoff * 2).min(backoff_max);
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
        // `line` names the topic and the reason.
        let reject = |line: String| {
            tracing::warn!(reason = %line, "rejected MQTT message");
            bump(&|s| {
                s.rejected += 1;
                s.recent_rejections.push_back(line.clone());
                if s.recent_rejections.len() > 20 {
                    s.recent_rejections.pop_front();
                }
            });
        };
        let mut tick = tokio::time::interval(Duration::from_millis(cfg.tick_ms));
        // The journal and the recording are synced at least once a second.
        let ticks_per_sync = (1000 / cfg.tick_ms).max(1);
        let mut ticks: u64 = 0;
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let briefing_env = Envelope::new(
            MessageId::from_u128((0x6763_7301u128 << 96) | 1),
            NodeId::Gcs,
            0,
            service.now(),
            Message::MissionBriefing(briefing),
        );
        let briefing_topic = topics::gcs_topic(&mission, Channel::Briefing);
        let publish = |topic: String, env: Envelope| {
            let client = client.clone();
            async move {
                let (qos, retain) = qos_of(&topic);
                let r = client
                    .publish(topic.clone(), qos, retain, cairn_proto::encode(&env))
                    .await;
                if let Err(e) = &r {
                    tracing::warn!(error = %e, topic, "publish failed");
                }
                r.is_ok()
            }
        };
        loop {
            tokio::select! {
                m = in_rx.recv() => match m {
                    Some(Incoming::Connected) => {
                        tracing::info!("GCS connected to the MQTT broker");
                        service.set_broker_connected(true);
                        bump(&|s| { s.connected = true; s.connections += 1; });
                        if publish(briefing_topic.clone(), briefing_env.clone()).await {
                            bump(&|s| s.published += 1);
                        }
                    }
                    Some(Incoming::Disconnected(e)) => {
                        if service.broker_connected() {
                            tracing::warn!(error = %e, "GCS lost the MQTT broker; reconnecting");
                        }
                        service.set_broker_connected(false);
                        bump(&|s| s.connected = false);
                    }
                    Some(Incoming::Publish(topic, payload)) => {
                        bump(&|s| s.received += 1);
                        match check(&mission, &topic, &payload) {
                            Ok(_) => {
                                // Checked above; the journal keeps the bytes as received.
                                let payload = String::from_utf8_lossy(&payload).into_owned();
                                let input = MissionInput::Envelope { topic: topic.clone(), payload };
                                // The core refuses what its time window finds stale.
                                if let (Err(reason), _) = service.apply(input) {
                                    reject(reason.to_string());
                                }
                            }
                            Err(topics::Refusal::OwnEcho) => bump(&|s| s.own_echoes += 1),
                            Err(reason) => reject(format!("{topic}: {reason}")),
                        }
                    }
                    None => break,
                },
                _ = tick.tick() => {
                    bump(&|s| s.ticks += 1);
                    let _ = service.apply(MissionInput::Tick);
                    ticks += 1;
                    if ticks.is_multiple_of(ticks_per_sync) {
                        service.sync();
                        // The core answered its ticks for another second: tell systemd's
                        // watchdog (a no-op without NOTIFY_SOCKET). A GCS that stops
                        // ticking is restarted by `WatchdogSec` and resumes its journal.
                        let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
                    }
                }
                _ = stop_rx.changed() => break,
            }
            for o in service.take_outbox() {
                if publish(o.topic, o.envelope).await {
                    bump(&|s| s.published += 1);
                }
            }
        }
        // Last drain, so decisions taken just before shutdown still go out.
        for o in service.take_outbox() {
            let _ = publish(o.topic, o.envelope).await;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
        let _ = client.disconnect().await;
        service.set_broker_connected(false);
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
        // Issue 18: 65536 passed and wrapped to 0 (no keep-alive) in MQTT's 16 bits.
        let mut c = MqttConfig::default();
        for bad in [0, 65_536, u64::MAX] {
            c.keep_alive_s = bad;
            let e = c.validate().unwrap_err();
            assert_eq!(e.field, "keep_alive_s");
            assert!(e.to_string().contains("[1, 65535] s"), "{e}");
        }
        c.keep_alive_s = 65_535;
        assert!(c.validate().is_ok());
    }

    #[test]
    fn tls_needs_mqtts_and_readable_files_named_in_the_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = crate::provision::provision(
            &crate::provision::ProvisionOptions::new(
                MissionId::new("m").unwrap(),
                1,
                dir.path().join("pki"),
            )
            .unwrap(),
        )
        .unwrap();
        let mut c = MqttConfig {
            url: Some("mqtts://127.0.0.1:8883".into()),
            ..Default::default()
        };
        let e = c.validate().unwrap_err();
        assert!(e.to_string().contains("needs [mqtt.tls]"), "{e}");
        c.tls = Some(p.tls(&NodeId::Gcs));
        c.validate().unwrap();
        assert!(matches!(c.transport().unwrap(), Transport::Tls(_)));
        c.url = Some("mqtt://127.0.0.1:1883".into());
        assert!(c.validate().unwrap_err().to_string().contains("mqtts://"));
        c.url = Some("mqtts://127.0.0.1:8883".into());
        let missing = dir.path().join("nowhere/gcs.pem");
        c.tls.as_mut().unwrap().cert_file = missing.clone();
        let e = c.validate().unwrap_err();
        assert_eq!(e.field, "tls.cert_file");
        let text = e.to_string();
        assert!(
            text.starts_with("mqtt.tls.cert_file: `")
                && text.contains(&missing.display().to_string()),
            "{text}"
        );
        // Without TLS: plaintext, as before.
        assert!(matches!(
            MqttConfig::default().transport().unwrap(),
            Transport::Tcp
        ));
    }
}
