//! `cairn mission --processes`: the same scenario with every part its own OS process, as a
//! field deployment runs them: Debian's `mosquitto` as the broker (a generated config on a
//! free loopback port), `cairn-sim run --scenario` (the vehicles and their cameras), one
//! `cairn-onboard --config` per drone, and `cairn-gcs serve`. The runner only watches: it
//! reads the GCS's HTTP API (health, timeline, belief), the simulator's truth and feed logs
//! and the agents' flight logs, and writes the same report as the one-process run. With
//! `gcs_kill_at` it kills the GCS with SIGKILL mid-mission and starts it again with the same
//! command, and checks that the belief history it had is the one it resumes with.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context as _, bail};
use cairn_gcs::mission::TimelineEvent;
use cairn_gcs::serve::ServeSetup;
use cairn_kb::KnowledgeBase;
use cairn_proto::{ClueReport, DroneId, MissionTime, Strategy};
use cairn_sim::camera_feed::FeedRecord;
use serde_json::{Value, json};

use super::netns::{self, Netns};
use super::{
    BeliefSample, MissionOptions, MissionOutcome, PathSample, Progress, RecallOutcome, is_key_event,
};

/// A GCS restart the runner caused, and what it found.
#[derive(Debug, Clone, serde::Serialize)]
pub struct GcsRestart {
    /// Mission time of the kill (the GCS's clock).
    pub killed_at_s: f64,
    /// Belief updates the GCS had just before the kill, and after the restart.
    pub history_before: usize,
    pub history_after: usize,
    /// The history before is the start of the history after, entry for entry.
    pub history_kept: bool,
    /// Pending approvals before and after.
    pub pending_before: Vec<String>,
    pub pending_after: Vec<String>,
}

/// Fault injection into the deployed topology (`cairn bench faults`): how the parts are
/// configured before they start (a relay between an agent and the broker or its flight
/// controller, a broker with persistence, a simulator with GPS outages) and what happens as
/// the mission goes ([`Control`]: kill, stop and restart the broker or an agent). Every
/// method does nothing by default; [`fly`] uses [`NoHooks`].
pub trait Hooks {
    /// The generated `mosquitto.conf` (in `dir`) before the broker starts.
    fn broker_config(&mut self, _conf: &mut String, _dir: &Path) {}
    /// The simulator's configuration before it starts.
    fn sim_config(&mut self, _sc: &mut cairn_sim::SimConfig) {}
    /// Extra environment for every `cairn-gcs serve` start (e.g. a shifted wall clock).
    fn gcs_env(&mut self) -> Vec<(String, String)> {
        Vec::new()
    }
    /// Drone `i`'s agent configuration before it starts (e.g. `gcs.port` pointed at a relay).
    fn agent_config(
        &mut self,
        _i: usize,
        _cfg: &mut cairn_onboard::config::OnboardConfig,
    ) -> anyhow::Result<()> {
        Ok(())
    }
    /// About every 200 ms of wall time while the mission runs, with the GCS's mission time.
    fn tick(&mut self, _now: MissionTime, _ctl: &mut Control<'_>) {}
    /// Each clue's `/api/clues/{id}` detail (report, assessment with its stage traces) at
    /// the end of the mission.
    fn clue_detail(&mut self, _detail: &Value) {}
    /// The GCS's `/api/health` at the end of the mission, before the processes stop.
    fn finished(&mut self, _health: &Value) {}
}

/// No fault injection.
pub struct NoHooks;
impl Hooks for NoHooks {}

/// One agent process and how to start it again.
struct AgentProc {
    drone: DroneId,
    logs: PathBuf,
    config: PathBuf,
    dir: PathBuf,
    proc: Proc,
    starts: u32,
    /// Its namespace's launcher (`--netns`), else none.
    launcher: Launcher,
}

impl AgentProc {
    fn spawn(&mut self) -> anyhow::Result<()> {
        self.starts += 1;
        self.proc = Proc::spawn(
            &format!("cairn-onboard {}", self.drone),
            self.launcher
                .command(&bin("cairn-onboard")?)
                .arg("--config")
                .arg(&self.config),
            &self.dir.join(format!("agent-{}.log", self.starts)),
        )?;
        Ok(())
    }
}

/// How a part is started: as is, or inside its network namespace (`--netns`).
#[derive(Debug, Clone, Default)]
struct Launcher(Option<String>);

impl Launcher {
    fn of(net: Option<&Netns>, node: netns::Node) -> Launcher {
        Launcher(net.map(|n| n.ns_name(node)))
    }
    fn command(&self, program: &Path) -> Command {
        match &self.0 {
            Some(ns) => {
                let mut c = Command::new("ip");
                c.args(["netns", "exec", ns]).arg(program);
                c
            }
            None => Command::new(program),
        }
    }
}

/// What a [`Hooks::tick`] may do to the running processes.
pub struct Control<'a> {
    broker: &'a mut Proc,
    broker_conf: &'a Path,
    broker_starts: &'a mut u32,
    broker_launcher: &'a Launcher,
    agents: &'a mut [AgentProc],
    /// The network namespaces (`--netns`): cut or slow one drone's radio.
    pub netns: Option<&'a Netns>,
    /// The GCS's HTTP API.
    pub gcs_url: &'a str,
    injected: Vec<String>,
}

impl Control<'_> {
    /// `kill -9` the broker.
    pub fn kill_broker(&mut self) {
        let _ = self.broker.child.kill();
        let _ = self.broker.child.wait();
        self.injected.push("mosquitto killed (SIGKILL)".into());
    }

    /// Starts the broker again with the same configuration (same port).
    pub fn start_broker(&mut self) -> anyhow::Result<()> {
        *self.broker_starts += 1;
        let log = self
            .broker_conf
            .with_file_name(format!("mosquitto-{}.log", self.broker_starts));
        *self.broker = Proc::spawn(
            "mosquitto",
            self.broker_launcher
                .command(&mosquitto()?)
                .arg("-c")
                .arg(self.broker_conf),
            &log,
        )?;
        self.injected.push("mosquitto started again".into());
        Ok(())
    }

    /// Sends the broker a signal (`-STOP`, `-CONT`).
    pub fn signal_broker(&mut self, sig: &str) {
        self.broker.signal(sig);
        self.injected
            .push(format!("mosquitto sent SIG{}", sig.trim_start_matches('-')));
    }

    /// `kill -9` drone `i`'s agent.
    pub fn kill_agent(&mut self, i: usize) {
        if let Some(a) = self.agents.get_mut(i) {
            let _ = a.proc.child.kill();
            let _ = a.proc.child.wait();
            self.injected
                .push(format!("{}: cairn-onboard killed (SIGKILL)", a.drone));
        }
    }

    /// Starts drone `i`'s agent again with the same configuration (its journal and outbox
    /// are where they were).
    pub fn start_agent(&mut self, i: usize) -> anyhow::Result<()> {
        if let Some(a) = self.agents.get_mut(i) {
            a.spawn()?;
            self.injected
                .push(format!("{}: cairn-onboard started again", a.drone));
        }
        Ok(())
    }

    /// Notes a fault the hook injected itself (a relay it changed), for the progress lines.
    pub fn note(&mut self, what: String) {
        self.injected.push(what);
    }

    pub fn drones(&self) -> usize {
        self.agents.len()
    }
}

/// Where the workspace's binaries are: `CAIRN_BIN_DIR`, else beside this executable (or
/// one folder up, for a test binary in `target/*/deps`).
pub fn bin(name: &str) -> anyhow::Result<PathBuf> {
    let mut dirs = Vec::new();
    if let Some(d) = std::env::var_os("CAIRN_BIN_DIR") {
        dirs.push(PathBuf::from(d));
    }
    if let Ok(exe) = std::env::current_exe()
        && let Some(d) = exe.parent()
    {
        dirs.push(d.to_owned());
        if let Some(up) = d.parent() {
            dirs.push(up.to_owned());
        }
    }
    dirs.iter()
        .map(|d| d.join(name))
        .find(|p| p.is_file())
        .with_context(|| {
            format!(
                "`{name}` not found in {} (build the workspace: cargo build --release; or set CAIRN_BIN_DIR)",
                dirs.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", ")
            )
        })
}

fn mosquitto() -> anyhow::Result<PathBuf> {
    for p in ["/usr/sbin/mosquitto", "/usr/bin/mosquitto"] {
        if Path::new(p).is_file() {
            return Ok(p.into());
        }
    }
    bail!("mosquitto not found (Debian: apt-get install mosquitto); --processes needs it")
}

/// A child process that is stopped when dropped.
struct Proc {
    name: String,
    child: Child,
}

impl Proc {
    fn spawn(name: &str, cmd: &mut Command, log: &Path) -> anyhow::Result<Proc> {
        let out = std::fs::File::create(log).with_context(|| log.display().to_string())?;
        let err = out.try_clone()?;
        let child = cmd
            .stdout(Stdio::from(out))
            .stderr(Stdio::from(err))
            .spawn()
            .with_context(|| format!("starting {name}"))?;
        Ok(Proc {
            name: name.to_owned(),
            child,
        })
    }

    fn signal(&self, sig: &str) {
        let _ = Command::new("kill")
            .args([sig, &self.child.id().to_string()])
            .status();
    }

    /// SIGTERM (or `sig`), then up to `wait` for it to exit, then SIGKILL.
    fn stop(&mut self, sig: &str, wait: Duration) -> Option<std::process::ExitStatus> {
        if let Ok(Some(st)) = self.child.try_wait() {
            return Some(st);
        }
        self.signal(sig);
        let end = Instant::now() + wait;
        while Instant::now() < end {
            if let Ok(Some(st)) = self.child.try_wait() {
                return Some(st);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        tracing::warn!(process = %self.name, "did not stop in time; killed");
        let _ = self.child.kill();
        self.child.wait().ok()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// The GCS process and how to reach it.
struct Gcs {
    proc: Proc,
    url: String,
}

fn start_gcs(cmd: &[String], env: &[(String, String)], log: &Path) -> anyhow::Result<Gcs> {
    let mut c = Command::new(&cmd[0]);
    c.args(&cmd[1..]);
    c.envs(env.iter().map(|(k, v)| (k, v)));
    let proc = Proc::spawn("cairn-gcs serve", &mut c, log)?;
    // Its stdout goes to the log; the console's address is one of its first lines.
    let end = Instant::now() + Duration::from_secs(60);
    while Instant::now() < end {
        if let Ok(f) = std::fs::File::open(log) {
            for line in BufReader::new(f).lines().map_while(Result::ok) {
                if let Some(u) = line.strip_prefix("console ") {
                    return Ok(Gcs {
                        proc,
                        url: u.trim().to_owned(),
                    });
                }
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    bail!(
        "cairn-gcs serve printed no console address in 60 s (see {})",
        log.display()
    )
}

/// A small blocking HTTP client for the GCS API.
struct Api {
    http: reqwest::blocking::Client,
    token: Option<String>,
}

impl Api {
    fn get(&self, url: &str, path: &str) -> anyhow::Result<Value> {
        let r = self.http.get(format!("{url}{path}")).send()?;
        if !r.status().is_success() {
            bail!("GET {path}: HTTP {}", r.status());
        }
        Ok(r.json()?)
    }

    fn post(&mut self, url: &str, path: &str, body: Value) -> anyhow::Result<Value> {
        if self.token.is_none() {
            let v: Value = self
                .http
                .post(format!("{url}/api/session"))
                .json(&json!({"username": RUNNER, "password": RUNNER_PASSWORD}))
                .send()?
                .json()?;
            self.token = v["token"].as_str().map(str::to_owned);
        }
        let r = self
            .http
            .post(format!("{url}{path}"))
            .bearer_auth(self.token.clone().unwrap_or_default())
            .json(&body)
            .send()?;
        let ok = r.status().is_success();
        let v: Value = r.json().unwrap_or(Value::Null);
        if !ok {
            bail!("POST {path}: {v}");
        }
        Ok(v)
    }
}

/// The operator the runner signs in as to call the search off at the time limit.
const RUNNER: &str = "mission-runner";
const RUNNER_PASSWORD: &str = "runner calls the search off at the time limit";

/// Flies the mission with every part its own process. Blocking: run it off the async
/// runtime (`spawn_blocking`).
pub fn fly(
    opts: MissionOptions,
    gcs_kill_at: Option<MissionTime>,
    progress: impl FnMut(Progress),
) -> anyhow::Result<(MissionOutcome, Vec<GcsRestart>)> {
    fly_with(opts, gcs_kill_at, &mut NoHooks, progress)
}

/// [`fly`] with fault-injection [`Hooks`].
pub fn fly_with(
    opts: MissionOptions,
    gcs_kill_at: Option<MissionTime>,
    hooks: &mut dyn Hooks,
    mut progress: impl FnMut(Progress),
) -> anyhow::Result<(MissionOutcome, Vec<GcsRestart>)> {
    opts.validate().map_err(anyhow::Error::msg)?;
    let wall_start = Instant::now();
    let kb = KnowledgeBase::embedded()?;
    let setup =
        cairn_gcs::setup::MissionSetup::from_scenario_file(&opts.scenario, &kb, opts.drones)?;
    let (scenario, map_data) = cairn_sim::world::ScenarioFile::load(&opts.scenario, &kb)?;
    let world = cairn_sim::world::World::with_truth(map_data, &scenario.truth, &kb)?;
    let drones = setup.ctx.briefing.drones.clone();
    let n = drones.len();
    let fence = setup
        .ctx
        .briefing
        .geofence
        .clone()
        .ok_or_else(|| anyhow::anyhow!("the scenario has no geofence"))?;
    let work = opts.work_dir.clone();
    for d in ["agents", "gcs", "sim", "broker"] {
        let p = work.join(d);
        if p.exists() {
            std::fs::remove_dir_all(&p)?;
        }
        std::fs::create_dir_all(&p)?;
    }
    progress(Progress::Starting(format!(
        "{}: {n} drones, every part its own process, speed-up {}x, seed {}",
        setup.scenario, opts.speedup, opts.seed
    )));

    // --netns: every part in a namespace of its own, joined by bridges (made first, so it
    // is removed last, after every process in it has stopped).
    let net = if opts.netns {
        let n = Netns::create(n).context("--netns")?;
        progress(Progress::Starting(format!(
            "network namespaces {} (radio bridge {}/24)",
            n.namespaces().join(", "),
            n.host_radio_ip()
        )));
        Some(n)
    } else {
        None
    };
    let broker_host = match &net {
        Some(n) => n.radio_ip(netns::Node::Broker).to_string(),
        None => "127.0.0.1".to_string(),
    };
    // 0. --secure: the mission's identities (CA, certificates, broker ACL) in work/pki.
    let secure = match &opts.secure {
        Some(s) => Some(s.provision_at(
            &setup.ctx.briefing.mission,
            &drones,
            &work.join("pki"),
            &broker_host,
        )?),
        None => None,
    };
    // 1. mosquitto on a free port (TLS, client certificates and the ACL if secure).
    let port = crate::free_port();
    let conf = work.join("broker/mosquitto.conf");
    let listener = match &secure {
        Some(s) => s.mosquitto_listener(port),
        None => format!("listener {port} {broker_host}\nallow_anonymous true\n"),
    };
    let mut conf_text = format!(
        "# Generated by cairn mission --processes.\n{listener}persistence false\nlog_dest stdout\nmax_packet_size {}\n",
        cairn_proto::MAX_MESSAGE_BYTES + 1024
    );
    hooks.broker_config(&mut conf_text, &work.join("broker"));
    std::fs::write(&conf, conf_text)?;
    let mut broker_starts = 1u32;
    let broker_launcher = Launcher::of(net.as_ref(), netns::Node::Broker);
    let mut broker = Proc::spawn(
        "mosquitto",
        broker_launcher.command(&mosquitto()?).arg("-c").arg(&conf),
        &work.join("broker/mosquitto.log"),
    )?;
    let addr = std::net::SocketAddr::new(broker_host.parse()?, port);
    let ready = match &secure {
        Some(s) => s.wait_broker(addr, Duration::from_secs(10)),
        None => cairn_gcs::broker::wait_ready(addr, Duration::from_secs(10)),
    };
    if !ready {
        bail!(
            "mosquitto did not answer on {addr} (see {})",
            work.join("broker/mosquitto.log").display()
        );
    }
    progress(Progress::Starting(format!(
        "mosquitto on {addr}{}",
        if secure.is_some() {
            " (TLS, client certificates, ACL)"
        } else {
            ""
        }
    )));

    // 2. The simulator with the scenario's cameras.
    let mut sc = super::sim_config(&opts, &setup);
    if let Some(s) = &secure {
        s.sign_sim(&mut sc);
    }
    if let Some(net) = &net {
        // The simulator stays in this namespace, on the flight-controller bridge; each
        // vehicle talks to its own agent's address there.
        sc.ports.bind = net.host_fc_ip().into();
        sc.ports.remote = net.host_fc_ip().into();
        sc.ports.px4_gcs_link = false;
        for i in 0..n {
            match sc.overrides.iter_mut().find(|o| o.index == i) {
                Some(o) => o.remote = Some(net.fc_ip(i).into()),
                None => sc.overrides.push(cairn_sim::config::VehicleOverride {
                    index: i,
                    flavour: None,
                    home: None,
                    remote: Some(net.fc_ip(i).into()),
                }),
            }
        }
    }
    hooks.sim_config(&mut sc);
    let sim_toml = work.join("sim/sim.toml");
    std::fs::write(&sim_toml, toml::to_string(&sc)?)?;
    let feed_ports: Vec<u16> = (0..n).map(|_| super::free_udp_port()).collect();
    let feed_host = |i: usize| match &net {
        Some(net) => net.fc_ip(i).to_string(),
        None => "127.0.0.1".to_string(),
    };
    let feed_arg = feed_ports
        .iter()
        .enumerate()
        .map(|(i, p)| format!("{}:{p}", feed_host(i)))
        .collect::<Vec<_>>()
        .join(",");
    let truth_log = work.join("sim/truth.jsonl");
    let feed_log = work.join("sim/feed.json");
    let mut sim = Proc::spawn(
        "cairn-sim",
        Command::new(bin("cairn-sim")?)
            .arg("--config")
            .arg(&sim_toml)
            .args(["run", "--status-interval", "0", "--scenario"])
            .arg(&opts.scenario)
            .args(["--feed", &feed_arg])
            .arg("--truth-log")
            .arg(&truth_log)
            .arg("--feed-log")
            .arg(&feed_log),
        &work.join("sim/sim.log"),
    )?;
    progress(Progress::Starting(format!("cairn-sim: {n} PX4 vehicles")));

    // 3. One cairn-onboard per drone.
    let mut agents = Vec::new();
    for (i, d) in drones.iter().enumerate() {
        let dir = work.join("agents").join(d.as_str());
        std::fs::create_dir_all(&dir)?;
        let remote = sc.ports.px4_remote_base + i as u16 + sc.ports.port_offset;
        let mut cfg = super::agent_config(
            &opts,
            &setup,
            &fence,
            i,
            d,
            remote,
            &broker_host,
            port,
            feed_ports[i],
            &dir,
        )?;
        if let Some(net) = &net {
            // The agent's end of its flight-controller link and camera feed on the fc
            // bridge (the simulator's side for a TCP client).
            let fc_port = cfg
                .autopilot
                .url
                .rsplit(':')
                .next()
                .unwrap_or("")
                .to_owned();
            cfg.autopilot.url = if cfg.autopilot.url.starts_with("udpin:") {
                format!("udpin:{}:{fc_port}", net.fc_ip(i))
            } else {
                format!("tcpout:{}:{fc_port}", net.host_fc_ip())
            };
            cfg.detections.sim_feed = Some(format!("udp:{}:{}", net.fc_ip(i), feed_ports[i]));
        }
        if let Some(s) = &secure {
            cfg.gcs.tls = s.tls(&cairn_proto::NodeId::Drone(d.clone()));
            s.sign_agent(i, &mut cfg);
        }
        hooks.agent_config(i, &mut cfg)?;
        cfg.validate()?;
        let file = dir.join("onboard.toml");
        std::fs::write(&file, toml::to_string(&cfg)?)?;
        let launcher = Launcher::of(net.as_ref(), netns::Node::Drone(i));
        agents.push(AgentProc {
            drone: d.clone(),
            logs: dir.join("logs"),
            config: file.clone(),
            dir: dir.clone(),
            proc: Proc::spawn(
                &format!("cairn-onboard {d}"),
                launcher
                    .command(&bin("cairn-onboard")?)
                    .arg("--config")
                    .arg(&file),
                &dir.join("agent.log"),
            )?,
            starts: 1,
            launcher,
        });
    }
    progress(Progress::Starting(format!("{n} cairn-onboard processes")));
    // The agents need the vehicles' home before the GCS gives them tasks.
    std::thread::sleep(Duration::from_secs(3));

    // 4. cairn-gcs serve: the briefing only (no truth), the map by absolute path.
    let gs = ServeSetup::read_scenario(
        &opts.scenario,
        opts.drones,
        cairn_gcs::planner::PlannerConfig::default(),
        cairn_gcs::mission::MissionConfig::default(),
        &kb,
    )?;
    let mut mission: toml::Table = toml::from_str(&gs.mission_text)?;
    mission.insert("map".into(), gs.map_file.clone().into());
    let policy = match opts.policy {
        cairn_gcs::mission::UnattendedPolicy::AlwaysWait => "wait".to_string(),
        cairn_gcs::mission::UnattendedPolicy::ApproveAfter { after_s } => {
            format!("approve-after:{after_s}")
        }
    };
    let mut gcs_section = toml::Table::new();
    gcs_section.insert("policy".into(), policy.into());
    mission.insert("gcs".into(), gcs_section.into());
    let mission_file = work.join("gcs-mission.toml");
    std::fs::write(&mission_file, toml::to_string(&mission)?)?;
    let slack = |mission_s: f64, wall_s: f64| mission_s.max(wall_s * opts.speedup);
    let hash = cairn_gcs::oversight::auth::hash_password(RUNNER_PASSWORD)?;
    let gcs_toml = work.join("gcs.toml");
    let mut gcs_text = format!(
        "[mission]\ndrone_timeout_s = {}\n\n[reasoning]\nstage_deadline_s = {}\nmax_concurrent_calls = {}\n\n[[oversight.operators]]\nname = \"{RUNNER}\"\npassword_hash = \"{hash}\"\n",
        slack(30.0, 3.0),
        opts.reasoning.calls.stage_deadline_s,
        opts.reasoning.calls.max_concurrent_calls
    );
    let broker_url = match &secure {
        Some(s) => {
            if let Some(tls) = s.tls(&cairn_proto::NodeId::Gcs) {
                let mut t = toml::Table::new();
                t.insert("tls".into(), toml::Value::try_from(tls)?);
                let mut m = toml::Table::new();
                m.insert("mqtt".into(), t.into());
                gcs_text.push('\n');
                gcs_text.push_str(&toml::to_string(&m)?);
            }
            s.broker_url(port)
        }
        None => format!("mqtt://{broker_host}:{port}"),
    };
    if net.is_some() {
        // The console listens on the GCS namespace's radio address, where the runner reads it.
        gcs_text = gcs_text.replacen(
            "[[oversight.operators]]",
            "[oversight]\nallow_remote = true\n\n[[oversight.operators]]",
            1,
        );
    }
    std::fs::write(&gcs_toml, gcs_text)?;
    let gcs_bind = match &net {
        Some(n) => format!("{}:0", n.radio_ip(netns::Node::Gcs)),
        None => "127.0.0.1:0".into(),
    };
    let mut gcs_cmd: Vec<String> = match &net {
        Some(n) => vec![
            "ip".into(),
            "netns".into(),
            "exec".into(),
            n.ns_name(netns::Node::Gcs),
        ],
        None => Vec::new(),
    };
    gcs_cmd.extend([
        bin("cairn-gcs")?.display().to_string(),
        "--config".into(),
        gcs_toml.display().to_string(),
        "serve".into(),
        "--mission".into(),
        mission_file.display().to_string(),
        "--state-dir".into(),
        work.join("gcs").display().to_string(),
        "--broker".into(),
        broker_url,
        "--bind".into(),
        gcs_bind,
        "--speedup".into(),
        opts.speedup.to_string(),
    ]);
    if let Some(n) = opts.drones {
        gcs_cmd.extend(["--drones".into(), n.to_string()]);
    }
    if let Some(r) = &opts.reasoner {
        gcs_cmd.extend(["--reasoner".into(), r.clone()]);
    }
    let gcs_env = hooks.gcs_env();
    let mut gcs = start_gcs(&gcs_cmd, &gcs_env, &work.join("gcs/serve-1.log"))?;
    progress(Progress::Console(gcs.url.clone()));
    let mut api = Api {
        http: reqwest::blocking::Client::builder()
            .timeout(Duration::from_secs(10))
            .build()?,
        token: None,
    };

    // 5. Watch until the swarm is home.
    let limit = MissionTime::ZERO + opts.time_limit;
    let mut shown = 0usize;
    let mut belief = Vec::new();
    let mut last_rev = None;
    let mut restarts = Vec::new();
    let mut kill_at = gcs_kill_at;
    let mut recall = RecallOutcome::default();
    let mut ended_asked = false;
    let mut restart_n = 1;
    loop {
        let health = match api.get(&gcs.url, "/api/health") {
            Ok(h) => h,
            Err(e) => {
                if wall_start.elapsed() > Duration::from_secs(3600) {
                    bail!("the GCS stopped answering: {e}");
                }
                std::thread::sleep(Duration::from_millis(200));
                continue;
            }
        };
        let now = MissionTime::from_secs_f64(health["mission_s"].as_f64().unwrap_or(0.0));
        let tl = api.get(
            &gcs.url,
            &format!("/api/timeline?since={shown}&limit=100000"),
        )?;
        let mut events = timeline_events(&tl);
        events.sort_by_key(|e| e.0);
        for (seq, e) in events {
            shown = shown.max(seq + 1);
            if is_key_event(&e) {
                progress(Progress::Event(e));
            }
        }
        let rev = health["revision"].as_u64();
        if rev != last_rev {
            last_rev = rev;
            if let Ok(b) = api.get(&gcs.url, "/api/belief") {
                belief.push(belief_sample(&b, now));
            }
        }
        let dominant = health["dominant"]
            .as_str()
            .and_then(|s| s.parse::<Strategy>().ok())
            .unwrap_or(Strategy::Region);
        progress(Progress::Tick {
            now,
            limit,
            found: health["found"].is_string(),
            dominant,
        });
        let mut ctl = Control {
            broker: &mut broker,
            broker_conf: &conf,
            broker_starts: &mut broker_starts,
            broker_launcher: &broker_launcher,
            agents: &mut agents,
            netns: net.as_ref(),
            gcs_url: &gcs.url,
            injected: Vec::new(),
        };
        hooks.tick(now, &mut ctl);
        for what in ctl.injected {
            progress(Progress::Injected(format!(
                "{what} at {:.0} s",
                now.as_secs_f64()
            )));
        }
        if let Some(k) = kill_at
            && now >= k
        {
            kill_at = None;
            let before = api.get(&gcs.url, "/api/belief")?;
            let pending_before = pending(&api.get(&gcs.url, "/api/approvals")?);
            let _ = gcs.proc.child.kill();
            let _ = gcs.proc.child.wait();
            progress(Progress::Injected(format!(
                "cairn-gcs serve killed (SIGKILL) at {:.0} s; starting it again",
                now.as_secs_f64()
            )));
            restart_n += 1;
            gcs = start_gcs(
                &gcs_cmd,
                &gcs_env,
                &work.join(format!("gcs/serve-{restart_n}.log")),
            )?;
            api.token = None;
            progress(Progress::Console(gcs.url.clone()));
            let after = api.get(&gcs.url, "/api/belief")?;
            let hb = before["history"].as_array().cloned().unwrap_or_default();
            let ha = after["history"].as_array().cloned().unwrap_or_default();
            restarts.push(GcsRestart {
                killed_at_s: now.as_secs_f64(),
                history_before: hb.len(),
                history_after: ha.len(),
                history_kept: ha.len() >= hb.len() && ha[..hb.len()] == hb[..],
                pending_before,
                pending_after: pending(&api.get(&gcs.url, "/api/approvals")?),
            });
            continue;
        }
        let phase = health["phase"].as_str().unwrap_or("");
        if phase == "searching" && now >= limit && !ended_asked {
            ended_asked = true;
            api.post(
                &gcs.url,
                "/api/mission/end",
                json!({"note": "the time limit passed"}),
            )?;
        }
        if let Ok(st) = serde_json::from_value::<cairn_gcs::mission::RecallStatus>(
            health["drones"]["recall"].clone(),
        ) {
            let since = st.since;
            let complete = st.complete();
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
        std::thread::sleep(Duration::from_millis(200));
    }

    // 6. Wind down: agents (they close their flight logs), the GCS, the simulator (it writes
    // its feed log), the broker.
    let full = api.get(&gcs.url, "/api/timeline?since=0&limit=1000000")?;
    let mut timeline: Vec<(usize, TimelineEvent)> = timeline_events(&full);
    timeline.sort_by_key(|e| e.0);
    let timeline: Vec<TimelineEvent> = timeline.into_iter().map(|e| e.1).collect();
    let clue_list = api.get(&gcs.url, "/api/clues")?;
    let mut received = std::collections::BTreeMap::new();
    for c in clue_list.as_array().into_iter().flatten() {
        let Some(id) = c["clue"].as_str() else {
            continue;
        };
        let detail = api.get(&gcs.url, &format!("/api/clues/{id}"))?;
        hooks.clue_detail(&detail);
        let report: ClueReport = serde_json::from_value(detail["report"].clone())
            .with_context(|| format!("clue {id} from the GCS API"))?;
        received.insert(report.clue.clone(), report);
    }
    if let Ok(h) = api.get(&gcs.url, "/api/health") {
        hooks.finished(&h);
    }
    for a in &mut agents {
        a.proc.signal("-INT");
    }
    for a in &mut agents {
        a.proc.stop("-INT", Duration::from_secs(10));
    }
    let gcs_exit = gcs.proc.stop("-TERM", Duration::from_secs(10));
    sim.stop("-INT", Duration::from_secs(10));
    broker.stop("-TERM", Duration::from_secs(5));
    if !gcs_exit.is_some_and(|s| s.success()) {
        tracing::warn!(?gcs_exit, "cairn-gcs serve did not stop cleanly");
    }

    // 7. Outcome.
    let feed: Vec<FeedRecord> = std::fs::read_to_string(&feed_log)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default();
    let clues = super::clue_outcomes(&received, &timeline, &feed);
    let per_drone = agents
        .iter()
        .map(|a| super::drone_outcome_from_logs(&a.drone, &a.logs, None, false))
        .collect();
    let paths = read_paths(&truth_log, &drones);
    let breaches = super::breaches(&paths, &fence, &drones);
    let clue_duplicates = super::duplicates_in(&timeline);
    let found = super::found_in(&timeline);
    let timeline_markdown = cairn_gcs::mission::narrative::timeline_markdown(&timeline);
    let objects = super::world_objects(&world);
    let counts = cairn_gcs::mission::MissionCounts {
        clues: received.len() as u64,
        duplicates: clue_duplicates,
        ..Default::default()
    };
    let outcome = MissionOutcome {
        scenario: setup.scenario.clone(),
        mission: setup.ctx.briefing.mission.to_string(),
        speedup: opts.speedup,
        seed: opts.seed,
        drones,
        started_s: 0.0,
        ended_s: recall.status.since.as_secs_f64(),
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
        feed,
        gcs_shell: cairn_gcs::shell::ShellStats::default(),
        gcs_recording: Some(work.join(format!("gcs/recording-{restart_n}.mcap"))),
        geofence: fence,
        map: setup.map.clone(),
        lkp: setup.ctx.briefing.lkp.latlon(),
        home: setup.ctx.briefing.home.latlon(),
        objects,
    };
    Ok((outcome, restarts))
}

fn pending(v: &Value) -> Vec<String> {
    v.as_array()
        .into_iter()
        .flatten()
        .filter_map(|a| a["approval"].as_str().map(str::to_owned))
        .collect()
}

/// `/api/timeline` entries as (seq, event).
fn timeline_events(v: &Value) -> Vec<(usize, TimelineEvent)> {
    let list = v["events"].as_array().or_else(|| v.as_array());
    list.into_iter()
        .flatten()
        .filter_map(|e| {
            let seq = e["seq"].as_u64()? as usize;
            let ev: TimelineEvent = serde_json::from_value(e.clone()).ok()?;
            Some((seq, ev))
        })
        .collect()
}

fn belief_sample(b: &Value, now: MissionTime) -> BeliefSample {
    let probabilities = b["belief"]
        .as_object()
        .map(|o| {
            o.iter()
                .filter_map(|(k, v)| Some((k.clone(), v.as_f64()?)))
                .collect()
        })
        .unwrap_or_default();
    BeliefSample {
        t_s: now.as_secs_f64(),
        revision: b["revision"].as_u64().unwrap_or(0),
        probabilities,
        active: b["active_strategy"]
            .as_str()
            .and_then(|s| s.parse().ok())
            .unwrap_or(Strategy::Region),
    }
}

fn read_paths(
    truth_log: &Path,
    drones: &[DroneId],
) -> std::collections::BTreeMap<String, Vec<PathSample>> {
    let mut paths: std::collections::BTreeMap<String, Vec<PathSample>> = Default::default();
    let text = std::fs::read_to_string(truth_log).unwrap_or_default();
    for line in text.lines() {
        let Ok(v) = serde_json::from_str::<Value>(line) else {
            continue;
        };
        let Some(d) = v["vehicle"].as_u64().and_then(|i| drones.get(i as usize)) else {
            continue;
        };
        paths.entry(d.to_string()).or_default().push(PathSample {
            t_s: v["t_s"].as_f64().unwrap_or(0.0),
            lat: v["lat"].as_f64().unwrap_or(0.0),
            lon: v["lon"].as_f64().unwrap_or(0.0),
            alt_rel_m: v["alt_rel_m"].as_f64().unwrap_or(0.0),
            battery_pct: v["battery_pct"].as_f64().unwrap_or(0.0),
            armed: v["armed"].as_bool().unwrap_or(false),
        });
    }
    paths
}
