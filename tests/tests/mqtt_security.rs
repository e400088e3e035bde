//! MQTT security (issue 18): Debian's mosquitto with the configuration `cairn-gcs provision`
//! makes (TLS, `require_certificate`, `use_identity_as_username`, the mission's ACL file).
//!
//! - a client with uav-2's certificate cannot publish on uav-3's topics, nor on its own
//!   command topics, nor read uav-3's: the broker drops it and a GCS-identity subscriber never
//!   sees it, while uav-2's own clue goes through;
//! - the same forged envelope injected past the broker (a plaintext broker without ACLs) is
//!   refused by the GCS, counted and logged with the reason;
//! - a client without a certificate, with one of another CA, or on plain TCP cannot connect,
//!   and a client that does not trust the broker's CA refuses the broker;
//! - the GCS (`serve::start`) and a real agent (`cairn_onboard::shell`) connect over TLS with
//!   their own certificates and exchange messages;
//! - a missing certificate file is refused at start naming the field and the file.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use cairn::mission::secure::{Secure, SecureRun};
use cairn_proto::topics::{self, Channel};
use cairn_proto::{DroneId, Envelope, MessageId, MissionId, MissionTime, NodeId};
use rumqttc::{AsyncClient, Event, MqttOptions, Packet, QoS, SubscribeReasonCode, Transport};

/// An error with its sources, as the binaries print it.
fn chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut src = e.source();
    while let Some(c) = src {
        s.push_str(": ");
        s.push_str(&c.to_string());
        src = c.source();
    }
    s
}
use tokio::sync::mpsc;

fn mosquitto_missing() -> bool {
    let missing = !std::path::Path::new("/usr/sbin/mosquitto").is_file()
        && !std::path::Path::new("/usr/bin/mosquitto").is_file();
    if missing {
        assert!(
            std::env::var_os("CAIRN_REQUIRE_EXTERNAL").is_none(),
            "mosquitto is required (.ci/setup installs it)"
        );
        eprintln!("SKIPPED: mosquitto is not installed (.ci/setup installs it)");
    }
    missing
}

fn d(i: u32) -> DroneId {
    DroneId::new(format!("uav-{i}")).unwrap()
}

fn provision(mission: &MissionId, n: u32, dir: &std::path::Path) -> SecureRun {
    let drones: Vec<DroneId> = (1..=n).map(d).collect();
    Secure::default()
        .provision(mission, &drones, &dir.join("pki"))
        .unwrap()
}

/// A clue report of `sender` (the golden example's body).
fn clue(sender: &DroneId, id: u128) -> Vec<u8> {
    let golden = include_str!("../../proto/tests/golden/clue_report.json");
    let mut env: Envelope = cairn_proto::decode(golden.as_bytes()).unwrap();
    env.id = MessageId::from_u128(id);
    env.sender = NodeId::Drone(sender.clone());
    if let cairn_proto::Message::ClueReport(c) = &mut env.message {
        c.drone = sender.clone();
    }
    env.mission_time = MissionTime::ZERO;
    cairn_proto::encode(&env)
}

/// What a client's event loop saw.
#[derive(Debug)]
enum Seen {
    Connected,
    SubAck(Vec<SubscribeReasonCode>),
    Publish(String, Vec<u8>),
    Error(String),
}

/// An MQTT client with `transport`, its events forwarded.
fn client(
    id: &str,
    addr: std::net::SocketAddr,
    transport: Transport,
) -> (AsyncClient, mpsc::UnboundedReceiver<Seen>) {
    let mut o = MqttOptions::new(id, addr.ip().to_string(), addr.port());
    o.set_transport(transport);
    o.set_keep_alive(Duration::from_secs(5));
    o.set_max_packet_size(256 * 1024, 256 * 1024);
    let (c, mut el) = AsyncClient::new(o, 64);
    let (tx, rx) = mpsc::unbounded_channel();
    tokio::spawn(async move {
        loop {
            let seen = match el.poll().await {
                Ok(Event::Incoming(Packet::ConnAck(_))) => Seen::Connected,
                Ok(Event::Incoming(Packet::SubAck(s))) => Seen::SubAck(s.return_codes),
                Ok(Event::Incoming(Packet::Publish(p))) => {
                    Seen::Publish(p.topic.clone(), p.payload.to_vec())
                }
                Ok(_) => continue,
                Err(e) => {
                    let _ = tx.send(Seen::Error(e.to_string()));
                    return;
                }
            };
            if tx.send(seen).is_err() {
                return;
            }
        }
    });
    (c, rx)
}

fn tls_of(run: &SecureRun, node: &NodeId) -> Transport {
    let cfg = run.tls(node).unwrap().client_config("tls").unwrap();
    Transport::tls_with_config(cfg.into())
}

/// The next event within `wait`.
async fn next(rx: &mut mpsc::UnboundedReceiver<Seen>, wait: Duration) -> Option<Seen> {
    tokio::time::timeout(wait, rx.recv()).await.ok().flatten()
}

async fn connected(rx: &mut mpsc::UnboundedReceiver<Seen>, who: &str) {
    match next(rx, Duration::from_secs(10)).await {
        Some(Seen::Connected) => {}
        other => panic!("{who} did not connect: {other:?}"),
    }
}

async fn subscribed(
    c: &AsyncClient,
    rx: &mut mpsc::UnboundedReceiver<Seen>,
    filter: &str,
) -> SubscribeReasonCode {
    c.subscribe(filter, QoS::AtLeastOnce).await.unwrap();
    match next(rx, Duration::from_secs(10)).await {
        Some(Seen::SubAck(codes)) => codes[0],
        other => panic!("no SUBACK for {filter}: {other:?}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_drone_cannot_publish_as_another_drone_through_the_broker() {
    if mosquitto_missing() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let m = MissionId::new("acl-test").unwrap();
    let run = provision(&m, 3, dir.path());
    // At debug level mosquitto names every publication its ACL denies.
    let debug =
        "log_type error\nlog_type warning\nlog_type notice\nlog_type information\nlog_type debug\n";
    let broker = run
        .start_mosquitto_with(&dir.path().join("broker"), debug)
        .unwrap();

    // A subscriber with the GCS's identity reads every drone's clues.
    let (gcs, mut gcs_rx) = client("acl-gcs", broker.addr, tls_of(&run, &NodeId::Gcs));
    connected(&mut gcs_rx, "gcs").await;
    let all_clues = topics::all_drones_filter(&m, Channel::Clues);
    assert!(matches!(
        subscribed(&gcs, &mut gcs_rx, &all_clues).await,
        SubscribeReasonCode::Success(_)
    ));

    // uav-2, with its own certificate.
    let (uav2, mut uav2_rx) = client("acl-uav-2", broker.addr, tls_of(&run, &NodeId::Drone(d(2))));
    connected(&mut uav2_rx, "uav-2").await;
    // It may not read uav-3's commands (mosquitto 2.0 grants the SUBSCRIBE and then
    // delivers nothing the ACL denies; the GCS's task for uav-3 below never reaches it).
    let theirs = topics::drone_topic(&m, &d(3), Channel::Tasks);
    subscribed(&uav2, &mut uav2_rx, &theirs).await;
    let own_tasks = topics::drone_topic(&m, &d(2), Channel::Tasks);
    assert!(matches!(
        subscribed(&uav2, &mut uav2_rx, &own_tasks).await,
        SubscribeReasonCode::Success(_)
    ));

    // Forged: a clue as uav-3 on uav-3's topic, and uav-2's own envelope on uav-3's topic.
    let uav3_clues = topics::drone_topic(&m, &d(3), Channel::Clues);
    for payload in [clue(&d(3), 1), clue(&d(2), 2)] {
        uav2.publish(&uav3_clues, QoS::AtLeastOnce, false, payload)
            .await
            .unwrap();
    }
    // A task on its own tasks topic: only the GCS may publish tasks.
    let task = cairn_proto::encode(&cairn::gcs_envelope(
        3,
        1,
        cairn_proto::MissionTime::ZERO,
        cairn::task("t-forged", cairn_proto::TaskKind::ReturnHome, true),
    ));
    uav2.publish(&own_tasks, QoS::AtLeastOnce, false, task)
        .await
        .unwrap();
    // The GCS's task for uav-3 (allowed to publish, not for uav-2 to read).
    let for_uav3 = cairn_proto::encode(&cairn::gcs_envelope(
        5,
        2,
        cairn_proto::MissionTime::ZERO,
        cairn::task("t-uav-3", cairn_proto::TaskKind::ReturnHome, true),
    ));
    gcs.publish(&theirs, QoS::AtLeastOnce, false, for_uav3)
        .await
        .unwrap();
    // Then its own clue on its own topic, which goes through.
    let own = clue(&d(2), 4);
    let own_topic = topics::drone_topic(&m, &d(2), Channel::Clues);
    uav2.publish(&own_topic, QoS::AtLeastOnce, false, own.clone())
        .await
        .unwrap();

    let mut got = Vec::new();
    let end = Instant::now() + Duration::from_secs(10);
    while Instant::now() < end {
        match next(&mut gcs_rx, Duration::from_millis(200)).await {
            Some(Seen::Publish(t, p)) => got.push((t, p)),
            Some(other) => panic!("gcs: {other:?}"),
            None if !got.is_empty() => {
                // Wait a little more after the first, for anything delivered late.
                if let Some(Seen::Publish(t, p)) =
                    next(&mut gcs_rx, Duration::from_millis(800)).await
                {
                    got.push((t, p));
                }
                break;
            }
            None => {}
        }
    }
    assert_eq!(
        got,
        vec![(own_topic, own)],
        "the GCS-identity subscriber got something other than uav-2's own clue"
    );
    // Neither its own forged task nor uav-3's reached uav-2's subscriptions.
    while let Some(s) = next(&mut uav2_rx, Duration::from_millis(300)).await {
        assert!(!matches!(s, Seen::Publish(..)), "uav-2 received {s:?}");
    }
    // And the broker says it was its ACL: two forged clues and the task denied to uav-2's
    // client, and the GCS's task for uav-3 not sent to it. (Stopped first: its log is
    // flushed at exit.)
    let log_file = broker.log.clone();
    broker.stop();
    let log = std::fs::read_to_string(&log_file).unwrap();
    let denied = |what: &str| {
        log.lines()
            .filter(|l| l.contains("Denied PUBLISH from acl-uav-2") && l.contains(what))
            .count()
    };
    assert_eq!(denied(&format!("'{uav3_clues}'")), 2, "{log}");
    assert_eq!(denied(&format!("'{own_tasks}'")), 1, "{log}");
    assert!(
        !log.lines()
            .any(|l| l.contains("Sending PUBLISH to acl-uav-2") && l.contains(&theirs)),
        "{log}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_without_the_missions_certificate_cannot_connect() {
    if mosquitto_missing() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let m = MissionId::new("tls-test").unwrap();
    let run = provision(&m, 2, dir.path());
    let broker = run.start_mosquitto(&dir.path().join("broker")).unwrap();
    // Refused before any CONNACK, for the reason `why` (a part of rustls's error).
    let refused = |what: &'static str, transport: Transport, why: &'static str| {
        let addr = broker.addr;
        async move {
            let (_c, mut rx) = client(what, addr, transport);
            match next(&mut rx, Duration::from_secs(10)).await {
                Some(Seen::Error(e)) => {
                    eprintln!("{what}: refused: {e}");
                    assert!(e.contains(why), "{what}: {e}");
                }
                other => panic!("{what}: expected a refused connection, got {other:?}"),
            }
        }
    };
    let ca = run.tls(&NodeId::Gcs).unwrap().ca_file;
    let roots = |path: &std::path::Path| {
        let mut r = rustls::RootCertStore::empty();
        let pem = std::fs::read(path).unwrap();
        use rustls::pki_types::pem::PemObject as _;
        for c in rustls::pki_types::CertificateDer::pem_slice_iter(&pem) {
            r.add(c.unwrap()).unwrap();
        }
        r
    };
    #[allow(deprecated)]
    let provider = || Arc::new(rustls::crypto::ring::default_provider());
    // TLS, the broker trusted, no client certificate.
    let no_cert = rustls::ClientConfig::builder_with_provider(provider())
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_root_certificates(roots(&ca))
        .with_no_client_auth();
    refused(
        "no client certificate",
        Transport::tls_with_config(no_cert.into()),
        "CertificateRequired",
    )
    .await;
    // Plain MQTT on the TLS port.
    refused("plain TCP", Transport::Tcp, "IO").await;
    // uav-2's name on a certificate of another CA (another mission's, or a forger's).
    let rogue = provision(&m, 2, &dir.path().join("rogue"));
    let mut forged = rogue.tls(&NodeId::Drone(d(2))).unwrap();
    forged.ca_file = ca.clone();
    let forged = forged.client_config("tls").unwrap();
    refused(
        "another CA's uav-2",
        Transport::tls_with_config(forged.into()),
        "UnknownCA",
    )
    .await;
    // Our side checks the broker: a client trusting only the other CA refuses this broker.
    let wrong_ca = rogue
        .tls(&NodeId::Drone(d(2)))
        .unwrap()
        .client_config("tls")
        .unwrap();
    refused(
        "broker not of our CA",
        Transport::tls_with_config(wrong_ca.into()),
        "invalid peer certificate",
    )
    .await;
    // The mission's own certificate connects.
    let (_c, mut rx) = client("good", broker.addr, tls_of(&run, &NodeId::Drone(d(1))));
    connected(&mut rx, "uav-1").await;
}

/// Captured log lines (a `tracing` writer).
#[derive(Clone, Default)]
struct Captured(Arc<Mutex<Vec<u8>>>);

impl std::io::Write for Captured {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(b);
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl<'a> tracing_subscriber::fmt::MakeWriter<'a> for Captured {
    type Writer = Captured;
    fn make_writer(&'a self) -> Captured {
        self.clone()
    }
}

async fn start_gcs(
    mqtt: cairn_gcs::shell::MqttConfig,
) -> Result<cairn_gcs::serve::Serving, cairn_gcs::serve::ServeError> {
    let kb = cairn_kb::KnowledgeBase::embedded().unwrap();
    let setup = cairn_gcs::serve::ServeSetup::read_scenario(
        &cairn::mission::scenario_path("lost-girl").unwrap(),
        Some(3),
        Default::default(),
        // As `cairn-gcs serve`: a drone is online once it is heard.
        cairn_gcs::mission::MissionConfig {
            await_presence: true,
            ..Default::default()
        },
        &kb,
    )
    .unwrap();
    cairn_gcs::serve::start(
        setup,
        cairn_gcs::serve::ServeOptions {
            state_dir: None,
            mqtt,
            console: None,
            speedup: 1.0,
            start: MissionTime::ZERO,
            reasoning: Default::default(),
        },
        &kb,
    )
    .await
}

fn lost_girl_mission() -> MissionId {
    let kb = cairn_kb::KnowledgeBase::embedded().unwrap();
    cairn_gcs::setup::MissionSetup::from_scenario_file(
        &cairn::mission::scenario_path("lost-girl").unwrap(),
        &kb,
        Some(3),
    )
    .unwrap()
    .ctx
    .briefing
    .mission
}

// One thread: the shell's tasks log through this test's subscriber.
#[tokio::test(flavor = "current_thread")]
async fn a_forged_envelope_past_the_broker_is_refused_counted_and_logged_by_the_gcs() {
    let logs = Captured::default();
    let subscriber = tracing_subscriber::fmt()
        .with_writer(logs.clone())
        .with_ansi(false)
        .with_max_level(tracing::Level::WARN)
        .finish();
    let _guard = tracing::subscriber::set_default(subscriber);
    // "Past the broker": a plaintext broker without ACLs (as if the broker were bypassed).
    let port = cairn::free_port();
    cairn::spawn_broker(port);
    let serving = start_gcs(cairn_gcs::shell::MqttConfig {
        port,
        client_id: "forged-test-gcs".into(),
        ..Default::default()
    })
    .await
    .unwrap();
    let m = lost_girl_mission();
    let addr = std::net::SocketAddr::from(([127, 0, 0, 1], port));
    let (rogue, mut rx) = client("forged-uav-2", addr, Transport::Tcp);
    connected(&mut rx, "rogue").await;
    // Let the GCS subscribe first.
    let end = Instant::now() + Duration::from_secs(10);
    while !serving.shell_stats().connected && Instant::now() < end {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    let uav3_clues = topics::drone_topic(&m, &d(3), Channel::Clues);
    rogue
        .publish(&uav3_clues, QoS::AtLeastOnce, false, clue(&d(2), 2))
        .await
        .unwrap();
    let end = Instant::now() + Duration::from_secs(10);
    while serving.shell_stats().rejected == 0 && Instant::now() < end {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let stats = serving.shell_stats();
    assert_eq!(stats.rejected, 1, "{stats:?}");
    let reason = "sender uav-2 does not match the topic's drone uav-3";
    assert!(
        stats
            .recent_rejections
            .iter()
            .any(|r| r.starts_with(&uav3_clues) && r.contains(reason)),
        "{stats:?}"
    );
    // Not applied: no clue reached the mission.
    let clues = serving.service.read(|mc| {
        mc.timeline()
            .iter()
            .filter(|e| format!("{:?}", e.kind).contains("Clue"))
            .count()
    });
    assert_eq!(clues, 0);
    let text = String::from_utf8(logs.0.lock().unwrap().clone()).unwrap();
    assert!(
        text.lines().any(|l| l.contains("WARN")
            && l.contains("rejected MQTT message")
            && l.contains(reason)),
        "no WARN line with the reason in:\n{text}"
    );
    serving.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn the_gcs_and_an_agent_exchange_messages_over_tls() {
    if mosquitto_missing() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let m = lost_girl_mission();
    let run = provision(&m, 3, dir.path());
    let broker = run.start_mosquitto(&dir.path().join("broker")).unwrap();
    let serving = start_gcs(cairn_gcs::shell::MqttConfig {
        url: Some(format!("mqtts://127.0.0.1:{}", broker.addr.port())),
        client_id: "tls-test-gcs".into(),
        tls: run.tls(&NodeId::Gcs),
        ..Default::default()
    })
    .await
    .unwrap();
    // A real agent (no vehicle behind its MAVLink port: only its MQTT side matters here).
    let mut cfg = cairn_onboard::config::OnboardConfig::new(d(1), m.clone());
    let udp = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let mav_port = udp.local_addr().unwrap().port();
    drop(udp);
    cfg.autopilot.url = format!("udpin:127.0.0.1:{mav_port}");
    cfg.gcs.host = "127.0.0.1".into();
    cfg.gcs.port = broker.addr.port();
    cfg.gcs.outbox_dir = dir.path().join("agent/outbox");
    cfg.log.dir = dir.path().join("agent/logs");
    cfg.gcs.tls = run.tls(&NodeId::Drone(d(1)));
    let (agent, _task) = cairn_onboard::shell::spawn(cfg).unwrap();
    let online = |s: &cairn_gcs::serve::Serving| {
        s.service.read(|mc| {
            mc.timeline().iter().any(|e| {
                matches!(&e.kind, cairn_gcs::mission::EventKind::DroneOnline { drone } if *drone == d(1))
            })
        })
    };
    let end = Instant::now() + Duration::from_secs(20);
    loop {
        let st = agent.status();
        let heard = st
            .as_ref()
            .is_some_and(|s| s.mqtt_connected && s.stats.mqtt_in > 0);
        if heard && online(&serving) {
            break;
        }
        assert!(
            Instant::now() < end,
            "no exchange over TLS: agent {:?}, GCS {:?}",
            st.map(|s| (s.mqtt_connected, s.stats.mqtt_in, s.stats.mqtt_rejected)),
            serving.shell_stats()
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let stats = serving.shell_stats();
    assert!(
        stats.connected && stats.received > 0 && stats.rejected == 0,
        "{stats:?}"
    );
    serving.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_missing_or_bad_certificate_file_is_refused_at_start_naming_field_and_file() {
    let dir = tempfile::tempdir().unwrap();
    let m = MissionId::new("files-test").unwrap();
    let run = provision(&m, 1, dir.path());
    // The agent.
    let mut cfg = cairn_onboard::config::OnboardConfig::new(d(1), m.clone());
    cfg.gcs.outbox_dir = dir.path().join("agent/outbox");
    cfg.log.dir = dir.path().join("agent/logs");
    let mut tls = run.tls(&NodeId::Drone(d(1))).unwrap();
    let missing = dir.path().join("elsewhere/uav-1.pem");
    tls.cert_file = missing.clone();
    cfg.gcs.tls = Some(tls);
    let e = chain(
        &cairn_onboard::shell::spawn(cfg.clone())
            .err()
            .expect("refused"),
    );
    assert!(
        e.contains("gcs.tls.cert_file") && e.contains(&missing.display().to_string()),
        "{e}"
    );
    // A key others may read.
    let mut tls = run.tls(&NodeId::Drone(d(1))).unwrap();
    use std::os::unix::fs::PermissionsExt as _;
    std::fs::set_permissions(&tls.key_file, std::fs::Permissions::from_mode(0o644)).unwrap();
    tls.cert_file = run.tls(&NodeId::Drone(d(1))).unwrap().cert_file;
    cfg.gcs.tls = Some(tls.clone());
    let e = cfg.validate().unwrap_err().to_string();
    assert!(
        e.contains("gcs.tls.key_file") && e.contains("chmod 600"),
        "{e}"
    );
    // The GCS.
    let mut gtls = run.tls(&NodeId::Gcs).unwrap();
    gtls.ca_file = dir.path().join("no-ca.pem");
    let e = start_gcs(cairn_gcs::shell::MqttConfig {
        url: Some("mqtts://127.0.0.1:1".into()),
        tls: Some(gtls),
        ..Default::default()
    })
    .await
    .err()
    .expect("refused");
    let e = chain(&e);
    assert!(
        e.contains("mqtt.tls.ca_file") && e.contains("no-ca.pem"),
        "{e}"
    );
}
