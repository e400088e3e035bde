//! `cairn`: end-to-end tests of the onboard agent against the `cairn-sim` flight
//! controllers. Two ways to fly:
//! - [`Lockstep`]: the agent core and the simulator's [`Swarm`] on one virtual clock, MAVLink
//!   messages passed in memory (no sockets), so a test flies minutes of mission in a second
//!   and can cut the "wire" at will.
//! - Over real sockets: `cairn_sim::runner::spawn` (PX4 UDP / ArduPilot TCP), the agent's
//!   tokio shell, and an MQTT broker ([`broker_config`], in process or as the
//!   `cairn-test-broker` process so it can be killed and restarted), with [`GcsClient`]
//!   standing in for the ground station.

use cairn_onboard::agent::{Agent, LogRecord};
use cairn_onboard::config::OnboardConfig;
use cairn_proto::topics::{self, Channel};
use cairn_proto::{
    Ack, DroneId, Enu, EnuFrame, Envelope, GeoPoint, GeoPolygon, Message, MessageId, MissionId,
    MissionTime, NodeId, TaskAssignment, TaskId, TaskKind,
};
use cairn_sim::config::Flavour;
use cairn_sim::{SimConfig, Swarm};
use mavlink::MavHeader;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

pub mod bench;
pub mod mission;

/// The files a report writes into one directory, in the order written.
pub struct ReportFiles {
    dir: std::path::PathBuf,
    pub written: Vec<std::path::PathBuf>,
}

impl ReportFiles {
    /// Creates `dir` (and its parents).
    pub fn create(dir: &std::path::Path) -> std::io::Result<ReportFiles> {
        std::fs::create_dir_all(dir)?;
        Ok(ReportFiles {
            dir: dir.to_path_buf(),
            written: Vec::new(),
        })
    }

    /// Writes `text` as `name` in the directory.
    pub fn put(&mut self, name: &str, text: String) -> std::io::Result<()> {
        let p = self.dir.join(name);
        std::fs::write(&p, text)?;
        self.written.push(p);
        Ok(())
    }
}

pub const MISSION: &str = "sitl-test";
pub const DRONE: &str = "uav-1";

pub fn mission_id() -> MissionId {
    MissionId::new(MISSION).expect("valid mission id")
}
pub fn drone_id() -> DroneId {
    DroneId::new(DRONE).expect("valid drone id")
}

/// A rumqttd configuration with one MQTT v4 listener on `127.0.0.1:port` (the GCS's
/// embedded broker settings).
pub use cairn_gcs::broker::broker_config;

/// Starts the GCS's embedded broker on `127.0.0.1:port` (it runs until the test process
/// exits) and returns once it answers MQTT CONNECT; panics if it never does.
pub fn spawn_broker(port: u16) {
    let listen = std::net::SocketAddr::from(([127, 0, 0, 1], port));
    assert!(
        cairn_gcs::broker::spawn(listen, std::time::Duration::from_secs(20)),
        "the embedded broker did not come up on {listen}"
    );
}

/// A free TCP port on loopback (bind to 0, read, release).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or(18830)
}

/// A GCS envelope stamped `at` (the agent's time window measures it against the GCS's
/// earlier stamps).
pub fn gcs_envelope(id: u128, seq: u64, at: MissionTime, message: Message) -> Envelope {
    Envelope::new(MessageId::from_u128(id), NodeId::Gcs, seq, at, message)
}

pub fn task(id: &str, kind: TaskKind, preempt: bool) -> Message {
    Message::TaskAssignment(TaskAssignment {
        task: TaskId::new(id).expect("valid task id"),
        drone: drone_id(),
        kind,
        priority: 1,
        strategy: None,
        rationale: "test".into(),
        preempt,
    })
}

/// The channel a GCS → drone message travels on.
pub fn channel_of(m: &Message) -> Channel {
    match m {
        Message::TaskAssignment(_) => Channel::Tasks,
        Message::MissionCommand(_) => Channel::Commands,
        Message::OperatorDecision(_) => Channel::Decisions,
        Message::Ack(_) => Channel::Acks,
        _ => Channel::Briefing,
    }
}

/// Geometry around a home: ENU metres to WGS84 with `alt_rel_m = u`.
#[derive(Debug, Clone)]
pub struct Geo {
    pub frame: EnuFrame,
}

impl Geo {
    pub fn new(home: GeoPoint) -> Self {
        Self {
            frame: EnuFrame::new(GeoPoint::new(home.lat, home.lon, home.alt_amsl_m, 0.0)),
        }
    }
    pub fn at(&self, e: f64, n: f64, u: f64) -> GeoPoint {
        let mut p = self.frame.to_geo(&Enu::new(e, n, u));
        p.alt_rel_m = u;
        p
    }
    pub fn enu(&self, p: &GeoPoint) -> Enu {
        let e = self.frame.latlon_to_enu(&p.latlon());
        Enu::new(e.e, e.n, p.alt_rel_m)
    }
    /// An axis-aligned rectangle in ENU metres.
    pub fn rect(&self, e0: f64, n0: f64, e1: f64, n1: f64) -> GeoPolygon {
        GeoPolygon::new(
            [(e0, n0), (e1, n0), (e1, n1), (e0, n1)]
                .iter()
                .map(|(e, n)| self.frame.enu_to_latlon(&Enu::new(*e, *n, 0.0)))
                .collect(),
        )
    }
}

/// The fence the tests fly in: inclusion ±400 m around home, one exclusion zone
/// 150..250 m east, -50..50 m north; 20 m margin (stopping distance at 8 m/s is ~15 m).
pub fn test_safety(geo: &Geo, cfg: &mut OnboardConfig) {
    cfg.safety.inclusion = vec![geo.rect(-400.0, -400.0, 400.0, 400.0)];
    cfg.safety.exclusion = vec![geo.rect(150.0, -50.0, 250.0, 50.0)];
    cfg.safety.fence_margin_m = 20.0;
    cfg.safety.max_speed_m_s = 8.0;
}

/// A base agent config for tests (ids, short timeouts, temp dirs given by the caller).
pub fn agent_config(dir: &std::path::Path) -> OnboardConfig {
    let mut cfg = OnboardConfig::new(drone_id(), mission_id());
    cfg.gcs.outbox_dir = dir.join("outbox");
    cfg.log.dir = dir.join("logs");
    cfg.flight.takeoff_alt_m = 20.0;
    cfg.flight.return_alt_m = 20.0;
    cfg.flight.cruise_speed_m_s = 8.0;
    cfg.gcs.link_loss.continue_s = 10.0;
    cfg.gcs.link_loss.hold_s = 10.0;
    cfg
}

/// The agent core and the simulator on one virtual clock (no sockets).
pub struct Lockstep {
    pub agent: Agent,
    pub swarm: Swarm,
    pub geo: Geo,
    /// Whether the MAVLink "wire" carries messages (false = flight-controller link cut).
    pub fc_link: bool,
    /// Whether the simulated GCS acknowledges reliable messages at once.
    pub auto_ack: bool,
    /// Everything the agent published, decoded.
    pub published: Vec<(String, Envelope)>,
    /// Flight-log records on the topics tests look at.
    pub logs: Vec<LogRecord>,
    gcs_id: u128,
    mav_seq: u8,
    step: Duration,
}

impl Lockstep {
    pub fn new(
        flavour: Flavour,
        tweak_sim: impl FnOnce(&mut SimConfig),
        tweak_agent: impl FnOnce(&Geo, &mut OnboardConfig),
    ) -> Self {
        let mut sc = SimConfig {
            vehicles: 1,
            flavour,
            ..SimConfig::default()
        };
        tweak_sim(&mut sc);
        let swarm = Swarm::new(sc).expect("sim config is valid");
        let home = swarm.vehicle(0).map(|v| v.home()).expect("one vehicle");
        let geo = Geo::new(home);
        let mut cfg = agent_config(&std::env::temp_dir().join("cairn-lockstep-unused"));
        test_safety(&geo, &mut cfg);
        tweak_agent(&geo, &mut cfg);
        cfg.validate().expect("agent config is valid");
        let mut agent = Agent::new(cfg, 7);
        agent.handle_mqtt_connected(true, MissionTime::ZERO);
        Self {
            agent,
            swarm,
            geo,
            fc_link: true,
            auto_ack: true,
            published: Vec::new(),
            logs: Vec::new(),
            gcs_id: 1,
            mav_seq: 0,
            step: Duration::from_millis(20),
        }
    }

    pub fn now(&self) -> MissionTime {
        self.swarm.now()
    }

    pub fn truth(&self) -> cairn_sim::autopilot::VehicleTruth {
        self.swarm.truth(0).expect("vehicle 0")
    }

    /// Sends a GCS message to the agent as if it came over MQTT.
    pub fn send(&mut self, message: Message) {
        self.gcs_id += 1;
        let channel = channel_of(&message);
        let now = self.now();
        let env = gcs_envelope(self.gcs_id, self.gcs_id as u64, now, message);
        let topic = topics::drone_topic(&mission_id(), &drone_id(), channel);
        self.agent
            .handle_mqtt(&topic, &cairn_proto::encode(&env), now);
        self.drain(now);
    }

    /// One physics step, then every message either way.
    pub fn step(&mut self) {
        self.swarm.step(self.step);
        let now = self.now();
        let (sys, comp, msgs) = match self.swarm.vehicle_mut(0) {
            Some(v) => (
                v.system_id(),
                v.component_id(),
                v.drain_outgoing().collect::<Vec<_>>(),
            ),
            None => return,
        };
        if self.fc_link {
            for m in &msgs {
                self.agent.handle_mavlink(u32::from(sys), comp, m, now);
            }
        }
        if now >= self.agent.poll_timeout() {
            self.agent.handle_timeout(now);
        }
        self.drain(now);
    }

    fn drain(&mut self, now: MissionTime) {
        loop {
            while self.agent.poll_journal().is_some() {}
            while let Some(m) = self.agent.poll_mavlink(now) {
                if self.fc_link {
                    let h = MavHeader {
                        system_id: 1,
                        component_id: 191,
                        sequence: self.mav_seq,
                    };
                    self.mav_seq = self.mav_seq.wrapping_add(1);
                    self.swarm.handle_mavlink(0, h, &m);
                }
            }
            let mut acks = Vec::new();
            while let Some(p) = self.agent.poll_mqtt(now) {
                if let Ok(env) = cairn_proto::decode(&p.payload) {
                    if p.qos == 1 && !matches!(env.message, Message::Presence(_)) {
                        acks.push(env.id);
                    }
                    self.published.push((p.topic, env));
                }
            }
            while let Some(r) = self.agent.poll_log() {
                if matches!(
                    r.topic,
                    "/mission/transition"
                        | "/envelope/failsafe"
                        | "/envelope/decision"
                        | "/rejected"
                        | "/gcs/link_loss"
                        | "/link"
                ) {
                    self.logs.push(r);
                }
            }
            if acks.is_empty() || !self.auto_ack {
                break;
            }
            self.gcs_id += 1;
            let env = gcs_envelope(
                self.gcs_id,
                self.gcs_id as u64,
                now,
                Message::Ack(Ack { messages: acks }),
            );
            let topic = topics::drone_topic(&mission_id(), &drone_id(), Channel::Acks);
            self.agent
                .handle_mqtt(&topic, &cairn_proto::encode(&env), now);
        }
    }

    /// Steps until `done` holds or `max_s` of mission time pass; calls `each` every step.
    pub fn run_until(&mut self, max_s: f64, mut done: impl FnMut(&Self) -> bool) -> bool {
        let end = self.now() + Duration::from_secs_f64(max_s);
        while self.now() < end {
            self.step();
            if done(self) {
                return true;
            }
        }
        false
    }

    /// The mission states the agent went through, in order.
    pub fn transitions(&self) -> Vec<String> {
        self.logs
            .iter()
            .filter(|r| r.topic == "/mission/transition")
            .filter_map(|r| r.data["to"].as_str().map(str::to_string))
            .collect()
    }

    /// Task statuses the agent published.
    pub fn task_statuses(&self) -> Vec<cairn_proto::TaskStatus> {
        self.published
            .iter()
            .filter_map(|(_, e)| {
                if let Message::TaskStatus(s) = &e.message {
                    Some(s.clone())
                } else {
                    None
                }
            })
            .collect()
    }
}

/// The ground station's side of MQTT for the socket tests: subscribes to a drone's reliable
/// channels, de-duplicates by message id, acknowledges each message, and can send tasks.
pub struct GcsClient {
    pub client: rumqttc::AsyncClient,
    pub rx: tokio::sync::mpsc::UnboundedReceiver<(String, Envelope)>,
    pub raw_rx: tokio::sync::mpsc::UnboundedReceiver<(String, Vec<u8>)>,
    next_id: u128,
    /// The latest mission time heard from the drone, ms: this stand-in GCS stamps with it
    /// (a clock that keeps pace with the agent's, as the agent's time window expects).
    heard: Arc<AtomicU64>,
}

impl GcsClient {
    /// Connects (and keeps reconnecting) to the broker; acks every reliable drone message.
    /// With `withhold_first_ack`, the first arrival of each clue report is not acknowledged,
    /// so the agent must re-send it (the receiver then sees a duplicate to de-duplicate).
    pub fn connect(port: u16, client_id: &str, withhold_first_ack: bool) -> GcsClient {
        let mut opts = rumqttc::MqttOptions::new(client_id, "127.0.0.1", port);
        opts.set_keep_alive(Duration::from_secs(5));
        opts.set_clean_session(true);
        opts.set_max_packet_size(300 * 1024, 300 * 1024);
        let (client, mut el) = rumqttc::AsyncClient::new(opts, 1024);
        let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
        let (raw_tx, raw_rx) = tokio::sync::mpsc::unbounded_channel();
        let c2 = client.clone();
        let heard = Arc::new(AtomicU64::new(0));
        let heard_by_loop = heard.clone();
        tokio::spawn(async move {
            let heard = heard_by_loop;
            let mut ack_id: u128 = 1 << 100;
            let mut seen: std::collections::HashSet<MessageId> = std::collections::HashSet::new();
            loop {
                match el.poll().await {
                    Ok(rumqttc::Event::Incoming(rumqttc::Packet::ConnAck(_))) => {
                        for ch in [
                            Channel::Clues,
                            Channel::TaskStatus,
                            Channel::Presence,
                            Channel::Telemetry,
                            Channel::Alerts,
                        ] {
                            let _ = c2
                                .subscribe(
                                    topics::all_drones_filter(&mission_id(), ch),
                                    rumqttc::QoS::AtLeastOnce,
                                )
                                .await;
                        }
                    }
                    Ok(rumqttc::Event::Incoming(rumqttc::Packet::Publish(p))) => {
                        let _ = raw_tx.send((p.topic.clone(), p.payload.to_vec()));
                        if let Ok(env) = cairn_proto::decode(&p.payload) {
                            if !matches!(env.message, Message::Presence(_)) {
                                heard.fetch_max(env.mission_time.0, Ordering::Relaxed);
                            }
                            let first = seen.insert(env.id);
                            let withhold = withhold_first_ack
                                && first
                                && matches!(env.message, Message::ClueReport(_));
                            if topics::parse(&p.topic)
                                .map(|t| t.channel.is_reliable())
                                .unwrap_or(false)
                                && !matches!(env.message, Message::Presence(_))
                                && !withhold
                            {
                                ack_id += 1;
                                let ack = gcs_envelope(
                                    ack_id,
                                    0,
                                    MissionTime(heard.load(Ordering::Relaxed)),
                                    Message::Ack(Ack {
                                        messages: vec![env.id],
                                    }),
                                );
                                let topic =
                                    topics::drone_topic(&mission_id(), &drone_id(), Channel::Acks);
                                let _ = c2
                                    .publish(
                                        topic,
                                        rumqttc::QoS::AtLeastOnce,
                                        false,
                                        cairn_proto::encode(&ack),
                                    )
                                    .await;
                            }
                            let _ = tx.send((p.topic.clone(), env));
                        }
                    }
                    Ok(_) => {}
                    Err(_) => tokio::time::sleep(Duration::from_millis(200)).await,
                }
            }
        });
        GcsClient {
            client,
            rx,
            raw_rx,
            next_id: 1,
            heard,
        }
    }

    pub async fn send(&mut self, message: Message) {
        self.next_id += 1;
        let channel = channel_of(&message);
        let at = MissionTime(self.heard.load(Ordering::Relaxed));
        let env = gcs_envelope(self.next_id, self.next_id as u64, at, message);
        let topic = topics::drone_topic(&mission_id(), &drone_id(), channel);
        let _ = self
            .client
            .publish(
                topic,
                rumqttc::QoS::AtLeastOnce,
                false,
                cairn_proto::encode(&env),
            )
            .await;
    }

    pub async fn send_raw(&self, channel: Channel, payload: Vec<u8>) {
        let topic = topics::drone_topic(&mission_id(), &drone_id(), channel);
        let _ = self
            .client
            .publish(topic, rumqttc::QoS::AtLeastOnce, false, payload)
            .await;
    }
}
