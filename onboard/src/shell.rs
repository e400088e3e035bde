//! Thin IO shells (tokio) around the sans-IO [`Agent`]: the MAVLink transport (UDP, TCP,
//! serial through the `mavlink` crate, on a reader thread), the MQTT client (rumqttc, last
//! will = Presence offline), the store-and-forward journal file (append + fsync before
//! publishing, replay on restart) and the MCAP flight log. The mission clock
//! ([`AgentClock`]) follows the flight controller's clock (SYSTEM_TIME `time_boot_ms`) once
//! it is seen, and runs at `clock_speedup` times monotonic time until then.

use crate::agent::{Agent, AgentStats, MqttPublish};
use crate::config::OnboardConfig;
use crate::detections::{self, DetectionStats};
use crate::fc_clock::FcClock;
use crate::flight_log::FlightLog;
use crate::gcs_link::{JournalOp, OutboxRecord, replay_journal};
use crate::mission::MissionState;
use crate::perception::{PoseHistory, PoseSample, WorkerStats};
use crate::vehicle_state::VehicleState;
use cairn_proto::{ClueReport, LatLon, MessageId, MissionTime};
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::error::MessageReadError;
use mavlink::{MavConnection, MavHeader};
use rumqttc::{AsyncClient, Event, LastWill, MqttOptions, Packet, QoS};
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{mpsc, oneshot};

use crate::mission::InspectError;

#[derive(Debug, thiserror::Error)]
pub enum ShellError {
    #[error("config: {0}")]
    Config(#[from] crate::config::ConfigError),
    #[error("journal `{path}`: {source}")]
    Journal {
        path: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    FlightLog(#[from] crate::flight_log::FlightLogError),
    #[error("MAVLink: {0}")]
    Mavlink(String),
    /// `[autopilot.signing]`: the key or timestamp file.
    #[error("autopilot.signing: {0}")]
    Signing(#[from] crate::signing::SigningError),
    #[error("detections.sim_feed `{addr}`: {reason}")]
    Detections { addr: String, reason: String },
    /// `[perception]` is enabled but cannot start (model, class map, ONNX Runtime, source).
    #[error("perception: {0}")]
    Perception(String),
}

/// Why [`AgentHandle::inspect`] started no inspection.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum InspectRequestError {
    #[error("agent stopped")]
    Stopped,
    /// The mission did not take it.
    #[error(transparent)]
    Refused(#[from] InspectError),
}

/// The mission clock of proto: monotonic, scaled by a fixed factor.
pub use cairn_proto::MissionClock;

/// The agent's mission clock: an [`FcClock`] on the monotonic clock, following the flight
/// controller's `time_boot_ms`, so every timer runs at the flight controller's speed whatever
/// `clock_speedup` says. Cloned into the detector thread, whose frames are stamped on the same
/// clock as the poses they are matched with.
#[derive(Clone)]
pub struct AgentClock {
    start: std::time::Instant,
    inner: Arc<Mutex<FcClock>>,
}

impl AgentClock {
    /// A clock at `clock_speedup` times real time until the flight controller's is seen.
    pub fn new(clock_speedup: f64) -> Self {
        Self {
            start: std::time::Instant::now(),
            inner: Arc::new(Mutex::new(FcClock::new(clock_speedup))),
        }
    }
    fn with<R>(&self, f: impl FnOnce(&mut FcClock, Duration) -> R) -> R {
        let local = self.start.elapsed();
        match self.inner.lock() {
            Ok(mut c) => f(&mut c, local),
            Err(poisoned) => f(&mut poisoned.into_inner(), local),
        }
    }
    pub fn now(&self) -> MissionTime {
        self.with(|c, l| c.now(l))
    }
    /// Wall time until mission time `t` at the current rate (zero once it has passed).
    pub fn until(&self, t: MissionTime) -> Duration {
        self.with(|c, l| c.until(l, t))
    }
    /// The flight controller's clock read `fc_boot_ms` now.
    pub fn observe(&self, fc_boot_ms: u32) {
        self.with(|c, l| c.observe(l, fc_boot_ms));
    }
    /// Mission seconds per wall second, and whether measured from the flight controller.
    pub fn rate(&self) -> (f64, bool) {
        self.with(|c, _| (c.rate(), c.rate_measured()))
    }
}

/// Counts process starts in `dir/boot_count` (write, fsync, rename) and returns this start's
/// number, 1 for the first. The agent's envelope `seq` starts at `boot << 32`, so it never
/// goes backwards across restarts and the jump shows the GCS where one happened.
pub fn next_boot(dir: &Path) -> Result<u64, ShellError> {
    let path = dir.join("boot_count");
    let err = |source| ShellError::Journal {
        path: path.display().to_string(),
        source,
    };
    std::fs::create_dir_all(dir).map_err(err)?;
    let previous = match std::fs::read_to_string(&path) {
        Ok(t) => t.trim().parse::<u64>().map_err(|e| {
            err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("not a boot count: {e}"),
            ))
        })?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => 0,
        Err(e) => return Err(err(e)),
    };
    let boot = previous.saturating_add(1);
    let tmp = path.with_extension("tmp");
    let mut f = File::create(&tmp).map_err(err)?;
    f.write_all(boot.to_string().as_bytes()).map_err(err)?;
    f.sync_all().map_err(err)?;
    std::fs::rename(&tmp, &path).map_err(err)?;
    Ok(boot)
}

/// The append-only store-and-forward journal (`outbox.journal`).
pub struct Journal {
    path: PathBuf,
    file: File,
    acks_since_compact: usize,
}

impl Journal {
    /// Opens (creating) the journal in `dir`, returns it and the records still unacknowledged.
    /// The file is compacted to just those records (write, fsync, rename).
    pub fn open(dir: &Path) -> Result<(Journal, Vec<OutboxRecord>), ShellError> {
        let err = |path: &Path, source| ShellError::Journal {
            path: path.display().to_string(),
            source,
        };
        std::fs::create_dir_all(dir).map_err(|e| err(dir, e))?;
        let path = dir.join("outbox.journal");
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
            Err(e) => return Err(err(&path, e)),
        };
        let (pending, bad) = replay_journal(&text);
        if bad > 0 {
            tracing::warn!(bad, path = %path.display(), "journal had unreadable lines (torn write?)");
        }
        Self::rewrite(&path, &pending).map_err(|e| err(&path, e))?;
        let file = OpenOptions::new()
            .append(true)
            .create(true)
            .open(&path)
            .map_err(|e| err(&path, e))?;
        Ok((
            Journal {
                path,
                file,
                acks_since_compact: 0,
            },
            pending,
        ))
    }

    fn rewrite(path: &Path, pending: &[OutboxRecord]) -> std::io::Result<()> {
        let tmp = path.with_extension("journal.tmp");
        let mut f = File::create(&tmp)?;
        for r in pending {
            let line = serde_json::to_string(&JournalOp::Put { record: r.clone() })
                .map_err(std::io::Error::other)?;
            writeln!(f, "{line}")?;
        }
        f.sync_all()?;
        std::fs::rename(&tmp, path)?;
        if let Some(dir) = path.parent()
            && let Ok(d) = File::open(dir)
        {
            let _ = d.sync_all();
        }
        Ok(())
    }

    /// Appends one op and fsyncs it (a `Put` is durable before it is published).
    pub fn append(&mut self, op: &JournalOp) -> Result<(), ShellError> {
        let err = |source| ShellError::Journal {
            path: self.path.display().to_string(),
            source,
        };
        let line = serde_json::to_string(op).map_err(|e| err(std::io::Error::other(e)))?;
        let before = self.file.metadata().map_err(err)?.len();
        let written = writeln!(self.file, "{line}").and_then(|()| self.file.sync_data());
        if let Err(e) = written {
            // A full disk can take half a line: cut it off, or the next op appended after
            // it would share its line and be unreadable on replay.
            let _ = self.file.set_len(before);
            return Err(err(e));
        }
        if matches!(op, JournalOp::Ack { .. }) {
            self.acks_since_compact += 1;
        }
        Ok(())
    }

    /// Rewrites the file with only `pending` once many acks have piled up.
    pub fn maybe_compact(
        &mut self,
        pending: impl FnOnce() -> Vec<OutboxRecord>,
    ) -> Result<(), ShellError> {
        if self.acks_since_compact < 500 {
            return Ok(());
        }
        self.rewrite_pending(&pending())
    }

    /// Whether the journal's disk takes a page of data now (a probe file written, synced and
    /// removed): an empty rewrite succeeds on a full disk, so recovery asks this first.
    pub fn has_space(&self) -> bool {
        let probe = self.path.with_extension("journal.probe");
        let ok = File::create(&probe)
            .and_then(|mut f| f.write_all(&[0u8; 4096]).and_then(|()| f.sync_data()))
            .is_ok();
        let _ = std::fs::remove_file(&probe);
        ok
    }

    /// Rewrites the file with exactly `pending` (write a new file, fsync, rename: the old one
    /// stays whole if this fails).
    pub fn rewrite_pending(&mut self, pending: &[OutboxRecord]) -> Result<(), ShellError> {
        let err = |source| ShellError::Journal {
            path: self.path.display().to_string(),
            source,
        };
        let tmp = self.path.with_extension("journal.tmp");
        if let Err(e) = Self::rewrite(&self.path, pending) {
            let _ = std::fs::remove_file(&tmp);
            return Err(err(e));
        }
        self.file = OpenOptions::new()
            .append(true)
            .open(&self.path)
            .map_err(err)?;
        self.acks_since_compact = 0;
        Ok(())
    }
}

/// What the agent is doing, refreshed after every input (for tests and monitoring).
#[derive(Debug, Clone)]
pub struct AgentStatus {
    pub now: MissionTime,
    pub mission_state: MissionState,
    pub vehicle: VehicleState,
    pub stats: AgentStats,
    pub outbox_len: usize,
    pub mqtt_connected: bool,
    pub mavlink_link_up: bool,
    pub failsafe: Option<String>,
    pub flight_log: Option<PathBuf>,
    pub outbox_sent_total: u64,
    /// Simulated detections received, accepted and refused (`[detections] sim_feed`).
    pub detections: DetectionStats,
    /// The onboard detector thread's counters (`[perception] enabled`), else `None`.
    pub perception: Option<WorkerStats>,
    /// Why preflight waits to arm, while it does (the flight controller's missing check).
    pub preflight_blocker: Option<String>,
    /// Mission seconds per wall second: the flight controller's clock once measured.
    pub clock_rate: f64,
    /// Whether `clock_rate` was measured from the flight controller's clock.
    pub clock_from_fc: bool,
    /// The envelope's observed battery drain, % per minute of mission time.
    pub battery_drain_pct_per_min: Option<f64>,
}

enum Control {
    Clue(Box<ClueReport>, oneshot::Sender<MessageId>),
    Inspect(LatLon, oneshot::Sender<Result<(), InspectError>>),
    Shutdown,
}

/// A running agent's handle: feed it clue reports and inspect requests (perception and the
/// Local Planner hooks), read its status, stop it.
#[derive(Clone)]
pub struct AgentHandle {
    tx: mpsc::UnboundedSender<Control>,
    status: Arc<Mutex<Option<AgentStatus>>>,
}

impl AgentHandle {
    pub async fn report_clue(&self, clue: ClueReport) -> Option<MessageId> {
        let (tx, rx) = oneshot::channel();
        self.tx.send(Control::Clue(Box::new(clue), tx)).ok()?;
        rx.await.ok()
    }
    pub async fn inspect(&self, point: LatLon) -> Result<(), InspectRequestError> {
        let (tx, rx) = oneshot::channel();
        self.tx
            .send(Control::Inspect(point, tx))
            .map_err(|_| InspectRequestError::Stopped)?;
        Ok(rx.await.map_err(|_| InspectRequestError::Stopped)??)
    }
    pub fn status(&self) -> Option<AgentStatus> {
        self.status.lock().ok().and_then(|s| s.clone())
    }
    pub fn shutdown(&self) {
        let _ = self.tx.send(Control::Shutdown);
    }
}

enum MavIn {
    Msg(MavHeader, Box<MavMessage>),
    DecodeError(String),
}

type SharedConn = Arc<Mutex<Option<Arc<mavlink::Connection<MavMessage>>>>>;

/// One frame from the link: decoded, or with signing on, checked by `verifier` first (a
/// refusal is forwarded as a decode error with its reason).
fn recv_frame(
    c: &mavlink::Connection<MavMessage>,
    verifier: Option<&mut crate::signing::Verifier>,
) -> Result<Result<(MavHeader, MavMessage), String>, MessageReadError> {
    let Some(v) = verifier else {
        return c.recv().map(Ok);
    };
    let raw = c.recv_raw()?;
    Ok(v.accept(&raw, crate::signing::timestamp_now())
        .map_err(|r| {
            format!(
                "signing: {r}: message id {} from {}:{}",
                raw.message_id(),
                raw.system_id(),
                raw.component_id()
            )
        }))
}

/// Reader thread: (re)connects and forwards every decoded frame. Blocking IO stays here.
fn spawn_mavlink_reader(
    address: String,
    conn: SharedConn,
    tx: mpsc::UnboundedSender<MavIn>,
    stop: Arc<std::sync::atomic::AtomicBool>,
    mut verifier: Option<crate::signing::Verifier>,
) {
    std::thread::spawn(move || {
        use std::sync::atomic::Ordering;
        let started = std::time::Instant::now();
        let mut refusals = crate::signing::RefusalLog::default();
        while !stop.load(Ordering::Relaxed) {
            let c = match mavlink::connect::<MavMessage>(&address) {
                Ok(c) => Arc::new(c),
                Err(e) => {
                    tracing::debug!(%address, error = %e, "MAVLink connect failed; retrying");
                    std::thread::sleep(Duration::from_millis(500));
                    continue;
                }
            };
            tracing::info!(%address, "MAVLink transport open");
            if let Ok(mut g) = conn.lock() {
                *g = Some(c.clone());
            }
            loop {
                if stop.load(Ordering::Relaxed) {
                    return;
                }
                match recv_frame(&c, verifier.as_mut()) {
                    Ok(Ok((h, m))) => {
                        if tx.send(MavIn::Msg(h, Box::new(m))).is_err() {
                            return;
                        }
                    }
                    Ok(Err(refused)) => {
                        // A flood (an injector on the link) is reported ten a second.
                        let reason = match refusals.admit(started.elapsed()) {
                            Some(0) => refused,
                            Some(n) => format!("{refused} ({n} more refused before, not logged)"),
                            None => continue,
                        };
                        if tx.send(MavIn::DecodeError(reason)).is_err() {
                            return;
                        }
                    }
                    Err(MessageReadError::Io(e))
                        if matches!(
                            e.kind(),
                            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                        ) => {}
                    Err(MessageReadError::Io(e)) => {
                        tracing::warn!(error = %e, "MAVLink transport error; reconnecting");
                        break;
                    }
                    Err(MessageReadError::Parse(e)) => {
                        if tx.send(MavIn::DecodeError(e.to_string())).is_err() {
                            return;
                        }
                    }
                }
            }
            if let Ok(mut g) = conn.lock() {
                *g = None;
            }
            std::thread::sleep(Duration::from_millis(200));
        }
    });
}

/// Binds the `[detections] sim_feed` socket at start, so a taken port fails loudly.
fn bind_detections(feed: &str) -> Result<std::net::UdpSocket, ShellError> {
    let err = |reason: String| ShellError::Detections {
        addr: feed.to_owned(),
        reason,
    };
    let addr = detections::parse_sim_feed(feed).map_err(|e| err(e.to_string()))?;
    let s = std::net::UdpSocket::bind(addr).map_err(|e| err(e.to_string()))?;
    s.set_nonblocking(true).map_err(|e| err(e.to_string()))?;
    tracing::info!(%addr, "listening for simulated detections");
    Ok(s)
}

/// The next detection datagram; never ready when no feed is configured.
async fn next_datagram(
    sock: Option<&tokio::net::UdpSocket>,
    buf: &mut [u8],
) -> std::io::Result<usize> {
    match sock {
        Some(s) => s.recv(buf).await,
        None => std::future::pending().await,
    }
}

enum MqttIn {
    Connected(bool),
    Publish(String, Vec<u8>),
}

fn random_nonce() -> u64 {
    use std::hash::{BuildHasher, Hasher};
    // RandomState is seeded from the OS; mixed with time and pid so restarts never repeat.
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u128(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0),
    );
    h.write_u32(std::process::id());
    h.finish()
}

/// The detector thread's side of the loop: its reports, the pose history it reads, its stats.
struct PerceptionLink {
    #[cfg(feature = "detector")]
    worker: crate::perception::worker::PerceptionWorker,
    poses: Arc<Mutex<PoseHistory>>,
    reports: mpsc::Receiver<ClueReport>,
}

impl PerceptionLink {
    fn stats(&self) -> WorkerStats {
        #[cfg(feature = "detector")]
        {
            self.worker.stats()
        }
        #[cfg(not(feature = "detector"))]
        WorkerStats::default()
    }
}

/// Starts the detector thread when `[perception]` is enabled; errors say what is missing.
fn start_perception(
    cfg: &OnboardConfig,
    clock: AgentClock,
    boot: u64,
) -> Result<Option<PerceptionLink>, ShellError> {
    if !cfg.perception.enabled {
        return Ok(None);
    }
    #[cfg(feature = "detector")]
    {
        // Poses at the telemetry rate for several seconds of mission time.
        let poses = Arc::new(Mutex::new(PoseHistory::new(512)));
        let (tx, rx) = mpsc::channel(cfg.perception.report_queue);
        // Clue ids `<drone>:c<n>` count from `boot << 32`, so a restart never reuses one.
        let worker = crate::perception::worker::PerceptionWorker::start(
            &cfg.perception,
            cfg.drone.clone(),
            (boot << 32) + 1,
            move || clock.now(),
            poses.clone(),
            tx,
        )
        .map_err(|e| ShellError::Perception(e.to_string()))?;
        Ok(Some(PerceptionLink {
            worker,
            poses,
            reports: rx,
        }))
    }
    #[cfg(not(feature = "detector"))]
    {
        let _ = (clock, boot);
        Err(ShellError::Perception(
            "perception.enabled = true but this build has no `detector` feature".into(),
        ))
    }
}

/// The next merged clue report of the detector thread; never ready without one.
async fn next_report(link: Option<&mut PerceptionLink>) -> Option<ClueReport> {
    match link {
        Some(l) => l.reports.recv().await,
        None => std::future::pending().await,
    }
}

/// TCP to the broker, or TLS with the mission's certificates when `[gcs.tls]` is set (the
/// broker checked against the mission CA, this drone's certificate presented).
fn mqtt_transport(cfg: &OnboardConfig) -> Result<rumqttc::Transport, ShellError> {
    let Some(tls) = &cfg.gcs.tls else {
        return Ok(rumqttc::Transport::Tcp);
    };
    let client = tls.client_config("gcs.tls").map_err(|e| {
        ShellError::Config(crate::config::ConfigError::Field {
            field: e.field,
            reason: format!("`{}`: {}", e.path, e.reason),
        })
    })?;
    Ok(rumqttc::Transport::tls_with_config(client.into()))
}

/// Starts the agent on the current tokio runtime. Returns once the journal and log are open
/// (and, with `[perception]` enabled, the detector is loaded and its frame source open).
pub fn spawn(
    cfg: OnboardConfig,
) -> Result<(AgentHandle, tokio::task::JoinHandle<Result<(), ShellError>>), ShellError> {
    cfg.validate()?;
    let address = crate::autopilot::mavlink_address(&cfg.autopilot.url)
        .map_err(|e| ShellError::Mavlink(e.to_string()))?;
    let clock = AgentClock::new(cfg.clock_speedup);
    let detections = match &cfg.detections.sim_feed {
        Some(feed) => Some(bind_detections(feed)?),
        None => None,
    };
    let (journal, pending) = Journal::open(&cfg.gcs.outbox_dir)?;
    let stamp = format!(
        "{}-{}",
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0),
        std::process::id()
    );
    let flight_log = FlightLog::create(&cfg.log.dir, cfg.drone.as_str(), &stamp)?;
    let boot = next_boot(&cfg.gcs.outbox_dir)?;
    let signing = crate::signing::open(&cfg.autopilot.signing, crate::signing::timestamp_now())?;
    let perception = start_perception(&cfg, clock.clone(), boot)?;
    let mut agent = Agent::new(cfg.agent(), random_nonce());
    agent.start_seq_epoch(boot);
    agent.restore_outbox(pending, clock.now());

    let (ctl_tx, ctl_rx) = mpsc::unbounded_channel();
    let status = Arc::new(Mutex::new(None));
    let handle = AgentHandle {
        tx: ctl_tx,
        status: status.clone(),
    };
    let task = tokio::spawn(run_loop(
        agent, cfg, address, clock, journal, flight_log, ctl_rx, status, detections, perception,
        signing,
    ));
    Ok((handle, task))
}

#[allow(clippy::too_many_arguments)]
async fn run_loop(
    mut agent: Agent,
    cfg: OnboardConfig,
    address: String,
    clock: AgentClock,
    mut journal: Journal,
    flight_log: FlightLog,
    mut ctl_rx: mpsc::UnboundedReceiver<Control>,
    status: Arc<Mutex<Option<AgentStatus>>>,
    detections: Option<std::net::UdpSocket>,
    mut perception: Option<PerceptionLink>,
    signing: Option<crate::signing::LinkKeys>,
) -> Result<(), ShellError> {
    let det_sock = match detections.map(tokio::net::UdpSocket::from_std) {
        Some(Ok(s)) => Some(s),
        Some(Err(e)) => {
            return Err(ShellError::Detections {
                addr: cfg.detections.sim_feed.clone().unwrap_or_default(),
                reason: e.to_string(),
            });
        }
        None => None,
    };
    let mut det_buf = vec![0u8; 65536];
    let mut det_stats = DetectionStats::default();
    // MAVLink reader thread.
    let conn: SharedConn = Arc::new(Mutex::new(None));
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (mav_tx, mut mav_rx) = mpsc::unbounded_channel();
    let (mut signer, verifier, ts_file) = match signing {
        Some(k) => (Some(k.signer), Some(k.verifier), Some(k.timestamp_file)),
        None => (None, None, None),
    };
    spawn_mavlink_reader(address, conn.clone(), mav_tx, stop.clone(), verifier);

    // MQTT client with last will.
    let client_id = format!("cairn-{}-{}", cfg.drone, std::process::id());
    let mut opts = MqttOptions::new(client_id, cfg.gcs.host.clone(), cfg.gcs.port);
    opts.set_transport(mqtt_transport(&cfg)?);
    opts.set_keep_alive(Duration::from_secs(cfg.gcs.keep_alive_s));
    opts.set_clean_session(true);
    opts.set_max_packet_size(
        cairn_proto::MAX_MESSAGE_BYTES + 1024,
        cairn_proto::MAX_MESSAGE_BYTES + 1024,
    );
    let (will_topic, will_payload) = agent.presence(false, "connection lost (last will)");
    opts.set_last_will(LastWill::new(
        will_topic,
        will_payload,
        QoS::AtLeastOnce,
        true,
    ));
    let (client, mut eventloop) = AsyncClient::new(opts, 256);
    let (mq_tx, mut mq_rx) = mpsc::unbounded_channel();
    let subs = agent.subscriptions();
    let sub_client = client.clone();
    let mqtt_task = tokio::spawn(async move {
        loop {
            match eventloop.poll().await {
                Ok(Event::Incoming(Packet::ConnAck(_))) => {
                    for s in &subs {
                        let _ = sub_client.try_subscribe(s.clone(), QoS::AtLeastOnce);
                    }
                    if mq_tx.send(MqttIn::Connected(true)).is_err() {
                        return;
                    }
                }
                Ok(Event::Incoming(Packet::Publish(p))) => {
                    if mq_tx
                        .send(MqttIn::Publish(p.topic.clone(), p.payload.to_vec()))
                        .is_err()
                    {
                        return;
                    }
                }
                Ok(_) => {}
                Err(e) => {
                    tracing::debug!(error = %e, "MQTT connection error");
                    if mq_tx.send(MqttIn::Connected(false)).is_err() {
                        return;
                    }
                    tokio::time::sleep(Duration::from_millis(500)).await;
                }
            }
        }
    });

    let mut flight_log = Some(flight_log);
    let mut mav_seq: u8 = 0;
    let mut last_journal_retry = std::time::Instant::now();
    let mut mqtt_connected = false;
    // systemd (Type=notify, WatchdogSec): ready once wired; the watchdog is pinged from this
    // loop, so a hung loop gets the process restarted. Both are no-ops outside systemd.
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
    let watchdog_every = sd_notify::watchdog_enabled().map(|d| d / 2);
    let mut last_watchdog = std::time::Instant::now();
    let mut last_pose_at = None;
    let mut clock_reported = false;
    let result: Result<(), ShellError> = loop {
        if let Some(every) = watchdog_every
            && last_watchdog.elapsed() >= every
        {
            let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
            last_watchdog = std::time::Instant::now();
        }
        let deadline = agent.poll_timeout();
        tokio::select! {
            m = mav_rx.recv() => match m {
                Some(MavIn::Msg(h, msg)) => {
                    // The vehicle's own clock (its autopilot component) drives ours.
                    let ours = agent
                        .autopilot()
                        .target_system()
                        .is_some_and(|t| u32::from(t) == h.system_id)
                        && h.component_id == 1;
                    if ours && let Some(ms) = crate::autopilot::fc_boot_ms(&msg) {
                        clock.observe(ms);
                        if !clock_reported && let (rate, true) = clock.rate() {
                            clock_reported = true;
                            let configured = cfg.clock_speedup;
                            if (rate / configured - 1.0).abs() > 0.25 {
                                tracing::warn!(
                                    rate,
                                    configured,
                                    "the flight controller's clock runs at {rate:.2}x real \
                                     time, not clock_speedup {configured}: the mission clock \
                                     follows the flight controller"
                                );
                            } else {
                                tracing::info!(rate, "mission clock follows the flight controller's clock");
                            }
                        }
                    }
                    agent.handle_mavlink(h.system_id, h.component_id, &msg, clock.now());
                    // Every new position goes into the detector's pose history.
                    let v = agent.vehicle();
                    if let Some(link) = perception.as_ref()
                        && v.position_at != last_pose_at
                        && let (Some(p), Some(at)) = (v.position, v.position_at)
                    {
                        last_pose_at = Some(at);
                        if let Ok(mut h) = link.poses.lock() {
                            h.push(PoseSample {
                                at,
                                position: p,
                                roll_deg: v.attitude.roll.to_degrees(),
                                pitch_deg: v.attitude.pitch.to_degrees(),
                                yaw_deg: v.heading_deg,
                            });
                        }
                    }
                }
                Some(MavIn::DecodeError(e)) => agent.mavlink_decode_error(e, clock.now()),
                None => break Err(ShellError::Mavlink("reader thread stopped".into())),
            },
            m = mq_rx.recv() => match m {
                Some(MqttIn::Connected(up)) => {
                    mqtt_connected = up;
                    agent.handle_mqtt_connected(up, clock.now());
                }
                Some(MqttIn::Publish(topic, payload)) => agent.handle_mqtt(&topic, &payload, clock.now()),
                None => break Ok(()),
            },
            c = ctl_rx.recv() => match c {
                Some(Control::Clue(clue, reply)) => {
                    let id = agent.report_clue(*clue, clock.now());
                    let _ = reply.send(id);
                }
                Some(Control::Inspect(p, reply)) => {
                    let _ = reply.send(agent.request_inspect(p, clock.now()));
                }
                Some(Control::Shutdown) | None => break Ok(()),
            },
            d = next_datagram(det_sock.as_ref(), &mut det_buf) => match d {
                Ok(n) => {
                    let r = detections::decode_detection(&det_buf[..n], &cfg.drone);
                    det_stats.record(&r);
                    match r {
                        // The Local Planner decides: merge into a known track, inspect,
                        // ask for help, defer, or report (paper stage 1).
                        Ok(report) => {
                            agent.handle_detection(report, clock.now());
                        }
                        Err(reason) => {
                            tracing::warn!(%reason, "rejected detection datagram");
                        }
                    }
                }
                Err(e) => tracing::debug!(error = %e, "detection socket error"),
            },
            r = next_report(perception.as_mut()) => match r {
                // The same path as the simulator's detections: the Local Planner decides.
                Some(report) => {
                    agent.handle_detection(report, clock.now());
                }
                None => break Err(ShellError::Perception("detector thread stopped".into())),
            },
            _ = tokio::time::sleep(clock.until(deadline)) => agent.handle_timeout(clock.now()),
        }
        let now = clock.now();
        // 1. Durable first: journal appends are fsynced before anything is published. A
        // failed append (a full disk) does not stop the agent mid-flight: the core alerts the
        // GCS and keeps the record in memory, and the journal is rewritten with every pending
        // record once it can be (tried once a second).
        while let Some(op) = agent.poll_journal() {
            if let Err(e) = journal.append(&op) {
                agent.journal_failed(e.to_string(), now);
            }
        }
        if agent.journal_down() && last_journal_retry.elapsed() >= Duration::from_secs(1) {
            last_journal_retry = std::time::Instant::now();
            // An empty rewrite succeeds on a full disk: a probe page must fit first.
            if journal.has_space() {
                let pending = agent.pending_records();
                match journal.rewrite_pending(&pending) {
                    Ok(()) => agent.journal_recovered(pending.len(), now),
                    Err(e) => tracing::debug!(error = %e, "outbox journal still not writable"),
                }
            }
            while let Some(op) = agent.poll_journal() {
                if let Err(e) = journal.append(&op) {
                    agent.journal_failed(e.to_string(), now);
                }
            }
        }
        // 2. MAVLink out.
        let current = conn.lock().ok().and_then(|g| g.clone());
        while let Some(msg) = agent.poll_mavlink(now) {
            if let Some(c) = &current {
                let header = MavHeader {
                    system_id: u32::from(cfg.autopilot.system_id),
                    component_id: cfg.autopilot.component_id,
                    sequence: mav_seq,
                };
                mav_seq = mav_seq.wrapping_add(1);
                let sent = match (signer.as_mut(), ts_file.as_deref()) {
                    (Some(s), Some(f)) => {
                        let raw = s.sign(header, &msg, crate::signing::timestamp_now());
                        // The high-water mark is on disk before a timestamp beyond it leaves.
                        if let Some(mark) = s.poll_persist()
                            && let Err(e) = crate::signing::write_timestamp(f, mark)
                        {
                            tracing::error!(error = %e, "signing timestamp not persisted");
                        }
                        c.send_raw(&mavlink::MAVLinkMessageRaw::V2(raw))
                    }
                    _ => c.send(&header, &msg),
                };
                if let Err(e) = sent {
                    tracing::debug!(error = %e, "MAVLink send failed");
                }
            }
        }
        // 3. MQTT out.
        while let Some(MqttPublish {
            topic,
            payload,
            qos,
            retain,
        }) = agent.poll_mqtt(now)
        {
            let qos = if qos == 0 {
                QoS::AtMostOnce
            } else {
                QoS::AtLeastOnce
            };
            if let Err(e) = client.try_publish(topic, qos, retain, payload) {
                tracing::debug!(error = %e, "MQTT publish queue full; the outbox will re-send");
            }
        }
        // 4. Flight log; a new file per flight after landing.
        let mut rotate = false;
        while let Some(e) = agent.poll_event() {
            rotate |= e.event.is_landing();
            if let Some(l) = flight_log.as_mut()
                && let Err(e) = l.write_event(&e)
            {
                tracing::error!(error = %e, "flight log write failed");
            }
        }
        if rotate && let Some(l) = flight_log.take() {
            match l.finish() {
                Ok(p) => tracing::info!(path = %p.display(), "flight log closed"),
                Err(e) => tracing::error!(error = %e, "flight log finish failed"),
            }
            let stamp = format!("{}-{}", now.as_millis(), std::process::id());
            flight_log = FlightLog::create(&cfg.log.dir, cfg.drone.as_str(), &stamp).ok();
        }
        if let Err(e) = journal.maybe_compact(|| agent.pending_records()) {
            agent.journal_failed(e.to_string(), now);
        }
        if let Ok(mut s) = status.lock() {
            *s = Some(AgentStatus {
                now,
                mission_state: agent.mission_state(),
                vehicle: agent.vehicle().clone(),
                stats: agent.stats(),
                outbox_len: agent.outbox_len(),
                mqtt_connected,
                mavlink_link_up: agent.autopilot().link_up(),
                failsafe: agent
                    .envelope()
                    .and_then(|e| e.failsafe())
                    .map(|(a, r)| format!("{a}: {r}")),
                flight_log: flight_log.as_ref().map(|l| l.path().to_path_buf()),
                outbox_sent_total: agent.outbox_sent_total(),
                detections: det_stats.clone(),
                perception: perception.as_ref().map(PerceptionLink::stats),
                preflight_blocker: agent.preflight_blocker().map(str::to_owned),
                clock_rate: clock.rate().0,
                clock_from_fc: clock.rate().1,
                battery_drain_pct_per_min: agent
                    .envelope()
                    .and_then(|e| e.observed_drain_pct_per_min()),
            });
        }
    };
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    if let (Some(s), Some(f)) = (&signer, &ts_file)
        && let Err(e) = crate::signing::write_timestamp(f, s.current())
    {
        tracing::error!(error = %e, "signing timestamp not persisted at stop");
    }
    // A clean disconnect suppresses the last will, so say goodbye explicitly.
    let (topic, payload) = agent.presence(false, "agent stopped");
    let _ = client.try_publish(topic, QoS::AtLeastOnce, true, payload);
    tokio::time::sleep(Duration::from_millis(100)).await;
    let _ = client.disconnect().await;
    mqtt_task.abort();
    if let Some(l) = flight_log.take() {
        l.finish()?;
    }
    result
}
