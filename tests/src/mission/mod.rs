//! The mission runner behind `cairn mission`: one process flies a scenario end to end over
//! real sockets. It starts
//! 1. the MQTT broker: embedded rumqttd on loopback ([`cairn_gcs::broker`]), or an external
//!    one;
//! 2. the simulator: `cairn_sim::runner::spawn` with N PX4-flavour vehicles at the scenario's
//!    home (MAVLink 2 over loopback UDP), and the camera feed
//!    ([`cairn_sim::camera_feed`]) that looks at the scenario world from each vehicle's true
//!    pose and sends detections to that vehicle's agent over UDP;
//! 3. N onboard agents: the real tokio shell (`cairn_onboard::shell::spawn`), each on its own
//!    sockets (MAVLink UDP to its vehicle, MQTT to the broker, the detection feed);
//! 4. once every agent is online, the GCS exactly as `cairn-gcs serve` runs it
//!    ([`cairn_gcs::serve::start`]: the mission core, its journal and MCAP recording under
//!    `<work_dir>/gcs/`, the MQTT shell and the console), on a mission clock aligned with
//!    the simulator's;
//!
//! and flies until the person is found or the time limit passes, sampling the belief and the
//! vehicles' true paths for the [`report`]. Time everywhere is mission time, `speedup` times
//! faster than the wall clock.

pub mod netns;
pub mod processes;
pub mod report;
pub mod secure;
pub mod svg;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use cairn_gcs::mission::MissionInput;
use cairn_gcs::mission::{
    EventKind, MissionConfig, RecallStatus, SearchOutcome, TimelineEvent, UnattendedPolicy,
};
use cairn_gcs::planner::PlannerConfig;
use cairn_gcs::serve::{self, ServeOptions, ServeSetup};
use cairn_gcs::setup::MissionSetup;
use cairn_kb::KnowledgeBase;
use cairn_onboard::config::OnboardConfig;
use cairn_onboard::shell::{self as agent_shell, AgentHandle};
use cairn_proto::{ClueId, ClueReport, DroneId, GeoPolygon, LatLon, MissionTime, Strategy};
use cairn_sim::camera_feed::{self, CameraFeed, CameraFeedConfig, FeedRecord, FeedTarget};
use cairn_sim::config::{Flavour, HomeConfig};
use cairn_sim::world::{ScenarioFile, World};
use cairn_sim::{SimConfig, runner};
use geo::Contains;
use serde::Serialize;

/// The scenarios `--scenario` knows by name (files under `knowledge_base/scenarios/missions`).
pub const SCENARIOS: [(&str, &str); 1] = [("lost-girl", "lost_girl_bear_lake.toml")];

/// A bad `cairn mission` option, naming it (`--scenario`, `--speedup`, `--policy`, ...).
#[derive(Debug, thiserror::Error)]
pub enum OptionError {
    #[error("--scenario `{name}`: not a known scenario ({known}) nor a file")]
    UnknownScenario { name: String, known: String },
    #[error("--broker {0}")]
    Broker(#[source] cairn_gcs::shell::UrlError),
    #[error("--policy {0}")]
    Policy(#[source] serve::PolicyError),
    #[error("console: {0}")]
    Console(#[source] cairn_gcs::oversight::OversightError),
    /// `option` is the option with its value (`--speedup 0`).
    #[error("{option}: {reason}")]
    Invalid { option: String, reason: String },
}

fn invalid(option: impl Into<String>, reason: impl Into<String>) -> OptionError {
    OptionError::Invalid {
        option: option.into(),
        reason: reason.into(),
    }
}

/// Why `cairn mission --map` could not write a mission on the map ([`scenario_on_map`]).
#[derive(Debug, thiserror::Error)]
pub enum MapScenarioError {
    #[error(transparent)]
    Kb(#[from] cairn_kb::KbError),
    #[error("--map: {0}")]
    Map(#[source] cairn_sim::world::MapError),
    #[error("--map {}: {source}", path.display())]
    MapPath {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("--profile `{id}`: not a knowledge-base profile ({known})")]
    UnknownProfile { id: String, known: String },
    #[error("the knowledge base has no profiles")]
    NoProfiles,
    #[error("--map {}: no {profile} mission fits this map: {source}", map.display())]
    NoMission {
        map: PathBuf,
        profile: String,
        source: cairn_sim::world::generator::GenError,
    },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Toml(#[from] toml::ser::Error),
}

/// Resolves `--scenario`: a known name or a path to a scenario TOML.
pub fn scenario_path(name: &str) -> Result<PathBuf, OptionError> {
    if let Some((_, file)) = SCENARIOS.iter().find(|(n, _)| *n == name) {
        return Ok(Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../knowledge_base/scenarios/missions")
            .join(file));
    }
    let p = PathBuf::from(name);
    if p.is_file() {
        Ok(p)
    } else {
        Err(OptionError::UnknownScenario {
            name: name.to_owned(),
            known: SCENARIOS.map(|s| s.0).join(", "),
        })
    }
}

/// `cairn mission --map FILE`: a mission generated on the user's map by the simulator's
/// seeded generator (ISRID rings and find locations of the profile, clues from the library),
/// written as a scenario file into `dir` (the map referenced by its absolute path) and
/// returned. `profile`: a knowledge-base profile id; default the seed's pick of all of them.
pub fn scenario_on_map(
    map: &Path,
    profile: Option<&str>,
    seed: u64,
    drones: Option<u8>,
    dir: &Path,
) -> Result<PathBuf, MapScenarioError> {
    use cairn_sim::world::{GeneratorConfig, MapData, MissionGenerator, World};
    let kb = KnowledgeBase::embedded()?;
    let data = MapData::load(map).map_err(MapScenarioError::Map)?;
    let abs = std::fs::canonicalize(map).map_err(|source| MapScenarioError::MapPath {
        path: map.to_owned(),
        source,
    })?;
    let profiles = kb.profiles();
    let chosen = match profile {
        Some(id) => profiles.iter().find(|p| p.id == id).ok_or_else(|| {
            MapScenarioError::UnknownProfile {
                id: id.to_owned(),
                known: profiles
                    .iter()
                    .map(|p| p.id.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            }
        })?,
        None => profiles
            .get((seed as usize) % profiles.len().max(1))
            .ok_or(MapScenarioError::NoProfiles)?,
    };
    let world = World::new(data);
    let cfg = GeneratorConfig {
        drones: drones.unwrap_or(GeneratorConfig::default().drones),
        ..GeneratorConfig::default()
    };
    let generator = MissionGenerator::new(&world, &kb, cfg.fence_margin_m);
    let mut g =
        generator
            .generate(chosen, &cfg, seed)
            .map_err(|source| MapScenarioError::NoMission {
                map: map.to_owned(),
                profile: chosen.id.clone(),
                source,
            })?;
    g.scenario.map = abs.display().to_string();
    let io = |path: &Path| {
        let path = path.to_owned();
        move |source| MapScenarioError::Io { path, source }
    };
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let out = dir.join("scenario.toml");
    let text = toml::to_string_pretty(&g.scenario)?;
    std::fs::write(&out, text).map_err(io(&out))?;
    Ok(out)
}

/// Where the MQTT broker is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BrokerChoice {
    /// Start rumqttd in this process on a free loopback port.
    Embedded,
    External {
        host: String,
        port: u16,
    },
}

impl BrokerChoice {
    /// Parses `mqtt://host:port`.
    pub fn parse(url: &str) -> Result<BrokerChoice, OptionError> {
        let (host, port) = cairn_gcs::shell::parse_url(url).map_err(OptionError::Broker)?;
        Ok(BrokerChoice::External { host, port })
    }
}

/// Fault injection: stop one drone's agent mid-mission (as if its process crashed).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KillPlan {
    /// Index of the drone (0 = `uav-1`).
    pub drone: usize,
    /// Mission time at which its agent stops.
    pub at: MissionTime,
}

/// Everything `cairn mission` can set.
#[derive(Debug, Clone)]
pub struct MissionOptions {
    pub scenario: PathBuf,
    /// Mission seconds per wall second, for the simulator, the agents and the GCS alike.
    pub speedup: f64,
    /// Overrides the briefing's number of drones.
    pub drones: Option<usize>,
    /// Mission time after which the search stops unsuccessful.
    pub time_limit: Duration,
    pub policy: UnattendedPolicy,
    pub broker: BrokerChoice,
    /// Seed of the simulator (wind, GPS noise) and the camera model's dice.
    pub seed: u64,
    /// Agents' journals and flight logs go under here (`agents/<drone>/`).
    pub work_dir: PathBuf,
    pub kill: Option<KillPlan>,
    /// Wall-clock limit for the agents to come online, seconds.
    pub startup_timeout_s: f64,
    /// Mission time the recalled swarm has, after the search ends, to land (or be accounted
    /// for as lost); running past it is a failure of the run.
    pub recall_timeout: Duration,
    /// Serve the GCS HTTP API and operator console (`cairn_gcs::oversight`) on the mission
    /// for a person to answer approvals; `None` = no HTTP server.
    pub console: Option<cairn_gcs::oversight::OversightConfig>,
    /// The GCS's clue reasoner over the scenario's `[gcs] reasoner` (`deterministic`,
    /// `openai:URL`, `local`, `local:PATH`); `None` = the scenario's, else deterministic.
    pub reasoner: Option<String>,
    /// The model backends' settings and each model call's deadline.
    pub reasoning: cairn_gcs::serve::ReasonerOptions,
    /// `--secure`: TLS, per-node certificates and broker ACLs on MQTT (the broker is then
    /// mosquitto, in both modes); `None` = plaintext ([`secure`]).
    pub secure: Option<secure::Secure>,
    /// `--netns` (with `--processes`): the broker, the GCS and each agent in a network
    /// namespace of its own, joined by bridges ([`netns`]; needs root).
    pub netns: bool,
}

impl MissionOptions {
    pub fn validate(&self) -> Result<(), OptionError> {
        if !(self.speedup.is_finite() && self.speedup >= 0.1 && self.speedup <= 200.0) {
            return Err(invalid(
                format!("--speedup {}", self.speedup),
                "must be in [0.1, 200]",
            ));
        }
        if let Some(n) = self.drones
            && !(1..=32).contains(&n)
        {
            return Err(invalid(format!("--drones {n}"), "must be in 1..=32"));
        }
        if self.time_limit.is_zero() {
            return Err(invalid("--time-limit-min", "must be > 0"));
        }
        if self.recall_timeout.is_zero() {
            return Err(invalid("--recall-timeout-min", "must be > 0"));
        }
        if let UnattendedPolicy::ApproveAfter { after_s } = self.policy
            && !(after_s.is_finite() && after_s >= 0.0)
        {
            return Err(invalid(
                format!("--policy approve-after:{after_s}"),
                "must be >= 0",
            ));
        }
        if self.policy == UnattendedPolicy::AlwaysWait && self.console.is_none() {
            return Err(invalid(
                "--policy wait",
                "nobody could answer an approval; add --console ADDR (the GCS HTTP API)",
            ));
        }
        if let Some(c) = &self.console {
            c.validate().map_err(OptionError::Console)?;
        }
        if self.netns
            && let Some(r) = &self.reasoner
            && ["127.", "localhost", "[::1]"].iter().any(|h| r.contains(h))
        {
            return Err(invalid(
                format!("--reasoner {r} with --netns"),
                "the GCS runs in its own network namespace and cannot reach this machine's \
                 loopback; give the backend's address on another interface",
            ));
        }
        Ok(())
    }
}

/// Parses `--policy`: `approve-after:SECS` or `wait`.
pub fn parse_policy(s: &str) -> Result<UnattendedPolicy, OptionError> {
    serve::parse_policy(s).map_err(OptionError::Policy)
}

/// What the runner tells the terminal as it goes.
#[derive(Debug, Clone)]
pub enum Progress {
    /// A step of the start-up, in words.
    Starting(String),
    /// Mission time so far and the limit.
    Tick {
        now: MissionTime,
        limit: MissionTime,
        found: bool,
        dominant: Strategy,
    },
    /// A key timeline event (clue, decision, approval, strategy switch, drone lost, found).
    Event(TimelineEvent),
    /// A fault the runner injected.
    Injected(String),
    /// The GCS HTTP API and console are served at this URL.
    Console(String),
}

/// Whether a timeline event is worth a line on the terminal.
pub fn is_key_event(e: &TimelineEvent) -> bool {
    matches!(
        e.kind,
        EventKind::ClueReceived { .. }
            | EventKind::ClueDecision { .. }
            | EventKind::ApprovalRequested { .. }
            | EventKind::ApprovalDecided { .. }
            | EventKind::DroneLost { .. }
            | EventKind::DroneOnline { .. }
            | EventKind::DroneLanded { .. }
            | EventKind::DroneStoodDown { .. }
            | EventKind::SearchEnded { .. }
            | EventKind::TaskReassigned { .. }
            | EventKind::PersonFound { .. }
            | EventKind::MissionStarted
    )
}

/// One sample of a vehicle's true state.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct PathSample {
    pub t_s: f64,
    pub lat: f64,
    pub lon: f64,
    pub alt_rel_m: f64,
    pub battery_pct: f64,
    pub armed: bool,
}

/// The belief at one time.
#[derive(Debug, Clone, Serialize)]
pub struct BeliefSample {
    pub t_s: f64,
    pub revision: u64,
    pub probabilities: BTreeMap<String, f64>,
    pub active: Strategy,
}

/// One drone's side of the mission.
#[derive(Debug, Clone, Serialize)]
pub struct DroneOutcome {
    pub drone: DroneId,
    /// Clue reports the agent published (its flight logs' `/clues` records).
    pub clue_reports_sent: u64,
    /// Failsafes the safety envelope triggered (`/envelope/failsafe` records).
    pub failsafes: Vec<String>,
    /// Flight-envelope refusals.
    pub refusals: u64,
    pub detections_received: u64,
    pub detections_rejected: u64,
    /// Whether the runner stopped this agent on purpose.
    pub killed: bool,
    pub flight_logs: Vec<PathBuf>,
}

/// A clue as the GCS received it, joined with the simulator's ground truth.
#[derive(Debug, Clone, Serialize)]
pub struct ClueOutcome {
    pub clue: ClueId,
    pub drone: DroneId,
    pub label: String,
    pub at_s: f64,
    /// Library id of what the camera saw (`None`: a false positive).
    pub object: Option<String>,
    pub person: bool,
    /// Where the drone saw it.
    pub position: LatLon,
    /// Ground truth: the object belongs to the lost person.
    pub truly_relevant: Option<bool>,
    /// Stage 7's decision and stage 3's relevance at the GCS.
    pub decision: Option<String>,
    pub relevance: Option<String>,
}

/// Where the true paths left the geofence or the altitude limit.
#[derive(Debug, Clone, Serialize)]
pub struct EnvelopeBreach {
    pub drone: DroneId,
    pub t_s: f64,
    pub what: String,
}

/// How the swarm came home after the search ended.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RecallOutcome {
    /// The GCS's last view: when the recall went out, who landed, who is lost, who is still
    /// out (`pending`, non-empty only when the recall timed out).
    #[serde(flatten)]
    pub status: RecallStatus,
    /// When the last drone was down (or accounted for as lost); `None` if it never was.
    pub done_s: Option<f64>,
    /// The recall timeout ran out: the run failed.
    pub timed_out: bool,
}

/// Drone ids as "uav-1, uav-3".
pub fn drone_list(drones: &[DroneId]) -> String {
    drones
        .iter()
        .map(|d| d.as_str())
        .collect::<Vec<_>>()
        .join(", ")
}

/// The whole run.
#[derive(Debug, Clone, Serialize)]
pub struct MissionOutcome {
    pub scenario: String,
    pub mission: String,
    pub speedup: f64,
    pub seed: u64,
    pub drones: Vec<DroneId>,
    /// Mission time the GCS started at (the swarm was online).
    pub started_s: f64,
    /// Mission time the search ended (found, or the time limit).
    pub ended_s: f64,
    pub recall: RecallOutcome,
    pub time_limit_s: f64,
    pub wall_s: f64,
    /// The accepted person clue and when it was found.
    pub found: Option<(ClueId, f64)>,
    pub person_location: LatLon,
    pub timeline: Vec<TimelineEvent>,
    pub timeline_markdown: String,
    pub counts: cairn_gcs::mission::MissionCounts,
    /// Clue-report copies the GCS saw again (store-and-forward re-sends), de-duplicated.
    pub clue_duplicates: u64,
    pub clues: Vec<ClueOutcome>,
    pub belief: Vec<BeliefSample>,
    pub paths: BTreeMap<String, Vec<PathSample>>,
    pub per_drone: Vec<DroneOutcome>,
    pub breaches: Vec<EnvelopeBreach>,
    pub feed: Vec<FeedRecord>,
    pub gcs_shell: cairn_gcs::shell::ShellStats,
    /// The GCS's MCAP recording (`cairn-gcs replay` checks it).
    pub gcs_recording: Option<PathBuf>,
    #[serde(skip)]
    pub geofence: GeoPolygon,
    #[serde(skip)]
    pub map: cairn_gcs::planner::SearchMap,
    #[serde(skip)]
    pub lkp: LatLon,
    #[serde(skip)]
    pub home: LatLon,
    #[serde(skip)]
    pub objects: Vec<(String, LatLon, bool)>,
}

impl MissionOutcome {
    /// Found, and every drone came home (or was accounted for) within the recall timeout.
    pub fn succeeded(&self) -> bool {
        self.found.is_some() && !self.recall.timed_out
    }
}

/// A port offset for the simulator's consecutive UDP ports, unlikely to clash.
fn sim_port_offset() -> u16 {
    let p = crate::free_port();
    2000 + (p % 20000)
}

pub(crate) fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .unwrap_or(17600)
}

/// The largest distance from home to the geofence, metres: the envelope's range limit.
fn fence_range_m(home: LatLon, fence: &GeoPolygon) -> f64 {
    fence
        .exterior
        .iter()
        .map(|p| home.distance_m(p))
        .fold(0.0, f64::max)
}

/// The simulator for the scenario: N PX4 vehicles at its home, its wind, telemetry at the
/// rates the mission needs, consecutive UDP ports at a random offset.
pub(crate) fn sim_config(opts: &MissionOptions, setup: &MissionSetup) -> SimConfig {
    let n = setup.ctx.briefing.drones.len();
    let home = setup.ctx.briefing.home;
    let mut sc = SimConfig {
        vehicles: n,
        flavour: Flavour::Px4,
        home: HomeConfig {
            lat: home.lat,
            lon: home.lon,
            alt_amsl_m: home.alt_amsl_m,
        },
        spacing_m: 4.0,
        speedup: opts.speedup,
        seed: opts.seed,
        ..SimConfig::default()
    };
    sc.wind.speed_mps = setup.ctx.briefing.weather.wind_speed_m_s;
    sc.wind.from_deg = setup.ctx.briefing.weather.wind_from_deg;
    // Sped up, every stream costs `speedup` times more wall-clock work: keep the rates to what
    // the mission needs (position 4 Hz, the rest about 1 Hz, all in mission time).
    let t = &mut sc.telemetry;
    t.global_position_int_hz = 4.0;
    t.local_position_ned_hz = 1.0;
    t.attitude_hz = 2.0;
    t.gps_raw_int_hz = 1.0;
    t.vfr_hud_hz = 1.0;
    t.sys_status_hz = 1.0;
    t.extended_sys_state_hz = 1.0;
    sc.ports.port_offset = sim_port_offset();
    sc.ports.px4_gcs_link = false;
    sc
}

/// Drone `i`'s agent: MAVLink to its vehicle's UDP port, MQTT to the broker, the camera
/// feed on `feed_port`, journal and logs under `dir`, the scenario's geofence, timeouts
/// scaled so they stay a few seconds of wall time when sped up.
#[allow(clippy::too_many_arguments)]
pub(crate) fn agent_config(
    opts: &MissionOptions,
    setup: &MissionSetup,
    fence: &GeoPolygon,
    i: usize,
    d: &DroneId,
    remote_port: u16,
    mqtt_host: &str,
    mqtt_port: u16,
    feed_port: u16,
    dir: &Path,
) -> anyhow::Result<OnboardConfig> {
    let slack = |mission_s: f64, wall_s: f64| mission_s.max(wall_s * opts.speedup);
    let planner_cfg = PlannerConfig::default();
    let range = fence_range_m(setup.ctx.briefing.home.latlon(), fence) + 200.0;
    let mut cfg = OnboardConfig::new(d.clone(), setup.ctx.briefing.mission.clone());
    cfg.autopilot.url = format!("udpin:127.0.0.1:{remote_port}");
    cfg.autopilot.system_id = u8::try_from(i + 1).unwrap_or(1);
    cfg.gcs.host = mqtt_host.to_owned();
    cfg.gcs.port = mqtt_port;
    cfg.gcs.outbox_dir = dir.join("outbox");
    cfg.log.dir = dir.join("logs");
    cfg.clock_speedup = opts.speedup;
    cfg.autopilot.telemetry_rate_hz = 4.0;
    cfg.autopilot.heartbeat_timeout_s = slack(3.0, 1.0);
    cfg.autopilot.command_timeout_s = slack(1.0, 0.5);
    cfg.gcs.resend_after_s = slack(5.0, 1.0);
    cfg.gcs.link_loss.continue_s = slack(30.0, 3.0);
    cfg.safety.inclusion = vec![fence.clone()];
    cfg.safety.max_range_m = range;
    cfg.flight.takeoff_alt_m = planner_cfg.altitude_rel_m;
    cfg.flight.return_alt_m = planner_cfg.altitude_rel_m;
    cfg.detections.sim_feed = Some(format!("udp:127.0.0.1:{}", feed_port));
    cfg.validate()?;
    Ok(cfg)
}

struct RunningAgent {
    drone: DroneId,
    handle: AgentHandle,
    task: Option<tokio::task::JoinHandle<Result<(), agent_shell::ShellError>>>,
    log_dir: PathBuf,
    killed: bool,
}

/// Flies the mission. `progress` is called from the runner's task for every update.
pub async fn fly(
    opts: MissionOptions,
    mut progress: impl FnMut(Progress),
) -> anyhow::Result<MissionOutcome> {
    opts.validate().map_err(anyhow::Error::msg)?;
    let wall_start = Instant::now();
    let kb = KnowledgeBase::embedded()?;
    // The GCS's view: briefing and map only.
    let setup = MissionSetup::from_scenario_file(&opts.scenario, &kb, opts.drones)?;
    // The simulator's view: the same file, with the hidden truth.
    let (scenario, map_data) = ScenarioFile::load(&opts.scenario, &kb)?;
    let world = Arc::new(World::with_truth(map_data, &scenario.truth, &kb)?);
    let drones = setup.ctx.briefing.drones.clone();
    let n = drones.len();
    let home = setup.ctx.briefing.home;
    let fence = setup
        .ctx
        .briefing
        .geofence
        .clone()
        .ok_or_else(|| anyhow::anyhow!("the scenario has no geofence"))?;
    progress(Progress::Starting(format!(
        "{}: {} drones, speed-up {}x, seed {}",
        setup.scenario, n, opts.speedup, opts.seed
    )));

    // 0. --secure: the mission's identities in work/pki.
    let secure = match &opts.secure {
        Some(s) => Some(s.provision(
            &setup.ctx.briefing.mission,
            &drones,
            &opts.work_dir.join("pki"),
        )?),
        None => None,
    };
    // 1. Broker: rumqttd in this process, or with --secure mosquitto with TLS, client
    // certificates and the ACL (rumqttd has no ACLs).
    let mut _mosquitto = None;
    let (mqtt_host, mqtt_port) = match &opts.broker {
        BrokerChoice::Embedded if secure.as_ref().is_some_and(|s| s.pki.is_some()) => {
            let m = secure
                .as_ref()
                .map(|s| s.start_mosquitto(&opts.work_dir.join("broker")))
                .transpose()?
                .ok_or_else(|| anyhow::anyhow!("no secure run"))?;
            progress(Progress::Starting(format!(
                "mosquitto on {} (TLS, client certificates, ACL)",
                m.addr
            )));
            let port = m.addr.port();
            _mosquitto = Some(m);
            ("127.0.0.1".to_string(), port)
        }
        BrokerChoice::External { .. } if secure.is_some() => {
            anyhow::bail!(
                "--secure starts its own broker; with --broker, provision that broker (cairn-gcs provision) and configure the nodes instead"
            )
        }
        BrokerChoice::Embedded => {
            let port = crate::free_port();
            let addr = std::net::SocketAddr::from(([127, 0, 0, 1], port));
            if !cairn_gcs::broker::spawn(addr, Duration::from_secs(10)) {
                anyhow::bail!("the embedded MQTT broker did not start on {addr}");
            }
            progress(Progress::Starting(format!(
                "embedded MQTT broker on {addr}"
            )));
            ("127.0.0.1".to_string(), port)
        }
        BrokerChoice::External { host, port } => (host.clone(), *port),
    };

    // 2. Simulator at the scenario's home, and the camera feed.
    let mut sc = sim_config(&opts, &setup);
    if let Some(s) = &secure {
        s.sign_sim(&mut sc);
    }
    let sim = Arc::new(runner::spawn(sc)?);
    // Timeouts are mission time; sped up, a scheduling hiccup of a loaded machine would look
    // like a lost link. Scale them so they stay at least this long in wall time (the
    // operator sets these parameters on a real vehicle too).
    let slack = |mission_s: f64, wall_s: f64| mission_s.max(wall_s * opts.speedup);
    let of_loss = slack(1.0, 0.5);
    sim.with_swarm(|s| {
        for v in s.vehicles_mut() {
            v.params.set("COM_OF_LOSS_T", of_loss);
        }
    });
    let endpoints = sim.endpoints().to_vec();
    let feed_ports: Vec<u16> = (0..n).map(|_| free_udp_port()).collect();
    let targets = drones
        .iter()
        .enumerate()
        .map(|(i, d)| FeedTarget {
            vehicle: i,
            drone: d.clone(),
            addr: std::net::SocketAddr::from(([127, 0, 0, 1], feed_ports[i])),
        })
        .collect();
    let feed_cfg = CameraFeedConfig {
        seed: opts.seed,
        ..CameraFeedConfig::default()
    };
    let feed = CameraFeed::new(feed_cfg, world.clone(), targets).map_err(anyhow::Error::msg)?;
    let sim_for_feed = sim.clone();
    let feed = camera_feed::spawn(feed, move || (sim_for_feed.now(), sim_for_feed.truths()))?;
    progress(Progress::Starting(format!(
        "simulator: {n} PX4 vehicles on UDP {}..{}",
        endpoints
            .first()
            .map_or(0, |e| e.udp_local.map_or(0, |a| a.port())),
        endpoints
            .last()
            .map_or(0, |e| e.udp_local.map_or(0, |a| a.port()))
    )));

    // 3. Agents, each with a fresh journal (an old one would replay another run's clues);
    // the GCS's too (an old one would be resumed).
    let agents_dir = opts.work_dir.join("agents");
    let gcs_dir = opts.work_dir.join("gcs");
    for d in [&agents_dir, &gcs_dir] {
        if d.exists() {
            std::fs::remove_dir_all(d)?;
        }
    }
    let planner_cfg = PlannerConfig::default();
    let mut agents = Vec::new();
    for (i, d) in drones.iter().enumerate() {
        let dir = opts.work_dir.join("agents").join(d.as_str());
        let remote = match endpoints.get(i).and_then(|e| e.udp_remote) {
            Some(a) => a.port(),
            None => anyhow::bail!("vehicle {i} has no UDP endpoint"),
        };
        let mut cfg = agent_config(
            &opts,
            &setup,
            &fence,
            i,
            d,
            remote,
            &mqtt_host,
            mqtt_port,
            feed_ports[i],
            &dir,
        )?;
        cfg.autopilot.system_id = endpoints.get(i).map_or(1, |e| e.system_id);
        cfg.gcs.tls = secure
            .as_ref()
            .and_then(|s| s.tls(&cairn_proto::NodeId::Drone(d.clone())));
        if let Some(s) = &secure {
            s.sign_agent(i, &mut cfg);
        }
        let (handle, task) = agent_shell::spawn(cfg)?;
        agents.push(RunningAgent {
            drone: d.clone(),
            handle,
            task: Some(task),
            log_dir: dir.join("logs"),
            killed: false,
        });
    }
    let deadline = Instant::now() + Duration::from_secs_f64(opts.startup_timeout_s);
    loop {
        let ready = agents
            .iter()
            .filter(|a| {
                a.handle.status().is_some_and(|s| {
                    s.mqtt_connected && s.mavlink_link_up && s.vehicle.home.is_some()
                })
            })
            .count();
        if ready == n {
            break;
        }
        if Instant::now() > deadline {
            anyhow::bail!(
                "only {ready} of {n} agents came online (MQTT + MAVLink + home) within {} s",
                opts.startup_timeout_s
            );
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    // Subscriptions follow the CONNACK; give them a moment before the first tasks go out.
    tokio::time::sleep(Duration::from_millis(500)).await;
    progress(Progress::Starting(format!(
        "{n} agents online (MQTT {mqtt_host}:{mqtt_port}, detections on UDP {}..)",
        feed_ports.first().copied().unwrap_or(0)
    )));

    // 4. GCS, on the simulator's clock.
    let start = sim.now();
    let mission_cfg = MissionConfig {
        unattended: opts.policy,
        drone_timeout_s: slack(30.0, 3.0),
        ..MissionConfig::default()
    };
    // The GCS as `cairn-gcs serve` runs it: journal and recording under `gcs/`.
    let mut gcs_setup =
        ServeSetup::read_scenario(&opts.scenario, opts.drones, planner_cfg, mission_cfg, &kb)?;
    if let Some(r) = &opts.reasoner {
        gcs_setup = gcs_setup.with_reasoner(r)?;
    }
    let serving = serve::start(
        gcs_setup,
        ServeOptions {
            state_dir: Some(gcs_dir.clone()),
            mqtt: cairn_gcs::shell::MqttConfig {
                host: mqtt_host.clone(),
                port: mqtt_port,
                client_id: format!("cairn-gcs-{}", std::process::id()),
                tls: secure
                    .as_ref()
                    .and_then(|s| s.tls(&cairn_proto::NodeId::Gcs)),
                ..Default::default()
            },
            console: opts.console.clone(),
            speedup: opts.speedup,
            start,
            reasoning: opts.reasoning.clone(),
        },
        &kb,
    )
    .await?;
    if let Some(url) = &serving.console_url {
        progress(Progress::Console(url.clone()));
    }
    let service = serving.service.clone();

    // 5. Fly.
    let limit = start + opts.time_limit;
    let mut paths: BTreeMap<String, Vec<PathSample>> = BTreeMap::new();
    let mut belief = Vec::new();
    let mut shown = 0usize;
    let mut last_rev = None;
    let mut last_path = MissionTime::ZERO;
    let mut recall = RecallOutcome::default();
    loop {
        let now = sim.now();
        if let Some(k) = opts.kill
            && now >= k.at
            && let Some(a) = agents.get_mut(k.drone)
            && !a.killed
        {
            // A crash: the task dies with no goodbye; the GCS must notice the silence.
            if let Some(t) = a.task.take() {
                t.abort();
            }
            a.killed = true;
            progress(Progress::Injected(format!(
                "{}: agent killed at {:.0} s",
                a.drone,
                now.as_secs_f64()
            )));
        }
        let (events, rev, dist, active, found) = service.read(|mc| {
            (
                mc.timeline()[shown.min(mc.timeline().len())..].to_vec(),
                mc.belief().revision(),
                *mc.belief().distribution(),
                mc.active_strategy(),
                mc.found().cloned(),
            )
        });
        shown += events.len();
        for e in events {
            if is_key_event(&e) {
                progress(Progress::Event(e));
            }
        }
        if last_rev != Some(rev) {
            last_rev = Some(rev);
            belief.push(BeliefSample {
                t_s: now.as_secs_f64(),
                revision: rev,
                probabilities: dist
                    .iter()
                    .map(|(s, v)| (s.as_str().to_string(), v))
                    .collect(),
                active,
            });
        }
        if now.since(last_path) >= Duration::from_secs(2) || last_path == MissionTime::ZERO {
            last_path = now;
            for (i, t) in sim.truths().iter().enumerate() {
                let Some(d) = drones.get(i) else { continue };
                let p = t.position;
                paths.entry(d.to_string()).or_default().push(PathSample {
                    t_s: now.as_secs_f64(),
                    lat: p.lat,
                    lon: p.lon,
                    alt_rel_m: p.alt_rel_m,
                    battery_pct: t.battery_pct,
                    armed: t.armed,
                });
            }
        }
        progress(Progress::Tick {
            now,
            limit,
            found: found.is_some(),
            dominant: dist.argmax(),
        });
        // A confirmed find ends the search in the GCS; the time limit ends it here. Then the
        // swarm flies home and lands (killed agents' drones count as lost).
        let mut status = service.read(|mc| mc.recall_status());
        if status.is_none() && now >= limit {
            let _ = service.apply(MissionInput::EndSearch {
                outcome: SearchOutcome::CalledOff,
                why: "the time limit passed".into(),
            });
            status = service.read(|mc| mc.recall_status());
        }
        if let Some(st) = status {
            let complete = st.complete();
            let since = st.since;
            recall.status = st;
            if complete {
                recall.done_s = Some(now.as_secs_f64());
                break;
            }
            if now.since(since) >= opts.recall_timeout {
                recall.timed_out = true;
                break;
            }
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let ended = recall.status.since;
    // Every reliable record acknowledged (or 10 s wall), so nothing reported is cut off.
    let drain_until = Instant::now() + Duration::from_secs(10);
    while Instant::now() < drain_until
        && agents
            .iter()
            .filter(|a| !a.killed)
            .any(|a| a.handle.status().is_some_and(|s| s.outbox_len > 0))
    {
        tokio::time::sleep(Duration::from_millis(100)).await;
    }

    // 6. Wind down: agents first (they close their flight logs), then the GCS and the sim.
    let mut agent_status = Vec::new();
    for a in &mut agents {
        agent_status.push(a.handle.status());
        if !a.killed {
            a.handle.shutdown();
        }
    }
    for a in &mut agents {
        if let Some(t) = a.task.take() {
            let _ = tokio::time::timeout(Duration::from_secs(5), t).await;
        }
    }
    // Their goodbyes (presence offline) reach the GCS before it stops listening.
    let settle = Instant::now() + Duration::from_secs(3);
    while Instant::now() < settle && service.read(|mc| mc.drones().iter().any(|d| d.online)) {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let stopped = serving.shutdown().await;
    let gcs_shell = stopped.shell;
    // The events since the last look (the last landings, the agents standing down).
    let rest = service.read(|mc| mc.timeline()[shown.min(mc.timeline().len())..].to_vec());
    for e in rest.into_iter().filter(is_key_event) {
        progress(Progress::Event(e));
    }
    let feed_records = feed.records();
    feed.stop();
    drop(sim);

    // 7. Outcome.
    let (timeline, timeline_markdown, counts, received) = service.read(|mc| {
        (
            mc.timeline().to_vec(),
            mc.timeline_markdown(),
            mc.counts(),
            mc.clues().clone(),
        )
    });
    let clue_duplicates = duplicates_in(&timeline);
    let found = found_in(&timeline);
    let clues = clue_outcomes(&received, &timeline, &feed_records);
    let breaches = breaches(&paths, &fence, &drones);
    let mut per_drone = Vec::new();
    for (a, st) in agents.iter().zip(agent_status) {
        per_drone.push(drone_outcome(a, st));
    }
    let objects = world_objects(&world);
    Ok(MissionOutcome {
        scenario: setup.scenario.clone(),
        mission: setup.ctx.briefing.mission.to_string(),
        speedup: opts.speedup,
        seed: opts.seed,
        drones,
        started_s: start.as_secs_f64(),
        ended_s: ended.as_secs_f64(),
        recall,
        time_limit_s: opts.time_limit.as_secs_f64(),
        wall_s: wall_start.elapsed().as_secs_f64(),
        found,
        person_location: scenario.truth.final_location,
        timeline,
        timeline_markdown,
        counts,
        clue_duplicates,
        clues,
        belief,
        paths,
        per_drone,
        breaches,
        feed: feed_records,
        gcs_shell,
        gcs_recording: stopped.recording,
        geofence: fence,
        map: setup.map.clone(),
        lkp: setup.ctx.briefing.lkp.latlon(),
        home: home.latlon(),
        objects,
    })
}

/// Clue-report copies the GCS saw again and de-duplicated.
pub(crate) fn duplicates_in(timeline: &[TimelineEvent]) -> u64 {
    timeline
        .iter()
        .filter(|e| matches!(e.kind, EventKind::Duplicate { .. }))
        .count() as u64
}

/// The confirmed find and its mission time, if there was one.
pub(crate) fn found_in(timeline: &[TimelineEvent]) -> Option<(ClueId, f64)> {
    timeline.iter().find_map(|e| match &e.kind {
        EventKind::PersonFound { clue, .. } => Some((clue.clone(), e.at.as_secs_f64())),
        _ => None,
    })
}

/// The world's objects for the report's map: clue id, position, whether it is the person.
pub(crate) fn world_objects(world: &World) -> Vec<(String, LatLon, bool)> {
    world
        .objects()
        .iter()
        .map(|o| {
            (
                o.clue_id.clone(),
                o.position,
                matches!(o.kind, cairn_sim::world::WorldObjectKind::Person),
            )
        })
        .collect()
}

pub(crate) fn clue_outcomes(
    received: &BTreeMap<ClueId, ClueReport>,
    timeline: &[TimelineEvent],
    feed: &[FeedRecord],
) -> Vec<ClueOutcome> {
    received
        .values()
        .map(|c| {
            let truth = feed.iter().find(|r| r.clue == c.clue);
            let decision = timeline.iter().find_map(|e| match &e.kind {
                EventKind::ClueDecision {
                    clue,
                    decision,
                    relevance,
                    ..
                } if clue == &c.clue => Some((format!("{decision:?}"), relevance.to_string())),
                _ => None,
            });
            ClueOutcome {
                clue: c.clue.clone(),
                drone: c.drone.clone(),
                label: c.label.clone(),
                at_s: c.detected_at.as_secs_f64(),
                object: truth.and_then(|t| t.object.clone()),
                person: truth.is_some_and(|t| t.person),
                position: c.position.latlon(),
                truly_relevant: truth.and_then(|t| t.relevant),
                decision: decision.as_ref().map(|d| d.0.clone()),
                relevance: decision.map(|d| d.1),
            }
        })
        .collect()
}

fn drone_outcome(a: &RunningAgent, st: Option<agent_shell::AgentStatus>) -> DroneOutcome {
    drone_outcome_from_logs(&a.drone, &a.log_dir, st, a.killed)
}

/// A drone's side of the mission from its flight logs (and its shell's status, when the
/// agent ran in this process).
pub(crate) fn drone_outcome_from_logs(
    drone: &DroneId,
    log_dir: &Path,
    st: Option<agent_shell::AgentStatus>,
    killed: bool,
) -> DroneOutcome {
    let mut logs: Vec<PathBuf> = std::fs::read_dir(log_dir)
        .map(|d| d.filter_map(|e| e.ok()).map(|e| e.path()).collect())
        .unwrap_or_default();
    logs.sort();
    let (mut sent, mut failsafes, mut refusals) = (0, Vec::new(), 0);
    for p in &logs {
        // A killed agent's last file has no footer; read what the stream holds.
        if let Ok(s) = cairn_onboard::flight_log::summarize(p) {
            sent += s.per_topic.get("/clues").copied().unwrap_or(0);
            failsafes.extend(s.failsafes);
            refusals += s.refusals.len() as u64;
        }
    }
    DroneOutcome {
        drone: drone.clone(),
        clue_reports_sent: sent,
        failsafes,
        refusals,
        detections_received: st.as_ref().map_or(0, |s| s.detections.received),
        detections_rejected: st.as_ref().map_or(0, |s| s.detections.rejected),
        killed,
        flight_logs: logs,
    }
}

/// Where the sampled true paths left the geofence (while armed) or the altitude limit.
pub(crate) fn breaches(
    paths: &BTreeMap<String, Vec<PathSample>>,
    fence: &GeoPolygon,
    drones: &[DroneId],
) -> Vec<EnvelopeBreach> {
    let fence_geo = fence.to_geo();
    let max_alt = cairn_onboard::safety::SafetyConfig::default().max_alt_rel_m;
    let mut out = Vec::new();
    for d in drones {
        for p in paths.get(d.as_str()).into_iter().flatten() {
            if p.armed && !fence_geo.contains(&LatLon::new(p.lat, p.lon).to_geo()) {
                out.push(EnvelopeBreach {
                    drone: d.clone(),
                    t_s: p.t_s,
                    what: format!("outside the geofence at {:.6},{:.6}", p.lat, p.lon),
                });
            }
            if p.alt_rel_m > max_alt + 5.0 {
                out.push(EnvelopeBreach {
                    drone: d.clone(),
                    t_s: p.t_s,
                    what: format!("{:.0} m above home (limit {max_alt:.0} m)", p.alt_rel_m),
                });
            }
        }
    }
    out.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod option_tests {
    use super::*;

    #[test]
    fn option_errors_name_the_option_as_before() {
        let e = scenario_path("nowhere").unwrap_err().to_string();
        assert_eq!(
            e,
            "--scenario `nowhere`: not a known scenario (lost-girl) nor a file"
        );
        let e = BrokerChoice::parse("tcp://x:1").unwrap_err().to_string();
        assert_eq!(
            e,
            "--broker `tcp://x:1`: expected mqtt://HOST:PORT or mqtts://HOST:PORT"
        );
        assert_eq!(
            BrokerChoice::parse("mqtt://h:1883").unwrap(),
            BrokerChoice::External {
                host: "h".into(),
                port: 1883
            }
        );
        let e = parse_policy("approve-after:x").unwrap_err().to_string();
        assert_eq!(e, "--policy `approve-after:x`: invalid float literal");
        assert_eq!(parse_policy("wait").unwrap(), UnattendedPolicy::AlwaysWait);
    }
}
