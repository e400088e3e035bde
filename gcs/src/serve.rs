//! `cairn-gcs serve`: the GCS of a live mission, as its own process against a real broker.
//!
//! [`start`] reads the mission ([`ServeSetup`]: the mission file and its map, as text, plus
//! the planner and mission settings), builds the mission core, and either starts a new
//! journal in the state folder or, when one is there, replays it into the fresh core and
//! carries on (same belief, same pending approvals, the clues already applied remembered),
//! then sends every drone its current task again. It records the run to an MCAP file
//! ([`crate::recording`]), connects the MQTT shell ([`crate::shell`]) and serves the
//! oversight API and console ([`crate::oversight`]). `cairn mission` runs the same code in
//! its own process over the simulator.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use cairn_kb::{KnowledgeBase, MapData, MissionFile, ScenarioError};
use cairn_proto::{MissionId, MissionTime};
use serde::{Deserialize, Serialize};

use crate::journal::{JOURNAL_FORMAT, Journal, JournalError, JournalHeader};
use crate::mission::{MissionConfig, MissionError, MissionInput, UnattendedPolicy};
use crate::oversight::{self, OversightConfig, OversightError};
use crate::planner::PlannerConfig;
use crate::recording::{Recording, RecordingError};
use crate::service::{InputLog, MissionClock, MissionService};
use crate::setup::MissionSetup;
use crate::shell::{self, MqttConfig, ShellHandle};

/// The journal's file name in the state folder.
pub const JOURNAL_FILE: &str = "journal.jsonl";

/// Everything the mission core is built from, kept whole in the journal and the recording
/// so a restart and a replay build the same core.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServeSetup {
    pub mission_file: String,
    pub mission_text: String,
    pub map_file: String,
    pub map_text: String,
    /// Overrides the briefing's number of drones.
    pub drones: Option<usize>,
    pub planner: PlannerConfig,
    pub mission: MissionConfig,
    /// The clue reasoner: `deterministic`, `openai:URL`, `local` or `local:PATH` (the
    /// mission file's `[gcs] reasoner`, or a command line's). A restart replays the
    /// journal's model answers into a core with the same reasoner.
    #[serde(default = "deterministic")]
    pub reasoner: String,
}

fn deterministic() -> String {
    "deterministic".into()
}

/// The GCS part of a mission file: `[gcs]`, optional.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
struct GcsSection {
    /// `wait` (approvals wait for a person) or `approve-after:SECONDS`.
    policy: Option<String>,
    /// `deterministic` (default), `openai:URL`, `local` or `local:PATH`.
    reasoner: Option<String>,
}

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(transparent)]
    Mission(#[from] ScenarioError),
    #[error(transparent)]
    Journal(#[from] JournalError),
    #[error(transparent)]
    Recording(#[from] RecordingError),
    #[error("mission core")]
    Core(#[from] MissionError),
    #[error(transparent)]
    Oversight(#[from] OversightError),
    #[error("mqtt settings")]
    Mqtt(#[from] shell::ConfigError),
    #[error("reasoner: {0}")]
    Reasoner(String),
    #[error("{0}")]
    Io(String),
    /// The state folder belongs to another mission or another setup.
    #[error("{0}")]
    StateMismatch(String),
}

/// Where a resumed mission's clock starts: `start` plus the wall time since the journal's
/// epoch at its speed-up, never behind `last_input`. Saturating: the speed-up is read from
/// the journal on disk, and `Duration::from_secs_f64` panicked on 1e300 or NaN (issue 18).
pub fn resume_offset(
    start: MissionTime,
    elapsed_s: f64,
    speedup: f64,
    last_input: MissionTime,
) -> MissionTime {
    (start + cairn_proto::time::secs(elapsed_s * speedup)).max(last_input)
}

/// Why a string is not an unattended policy ([`parse_policy`]); names the string.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PolicyError {
    #[error("`{text}`: expected approve-after:SECS or wait")]
    Syntax { text: String },
    #[error("`{text}`: {source}")]
    Number {
        text: String,
        source: std::num::ParseFloatError,
    },
    #[error("`{text}`: seconds: {source}")]
    Range {
        text: String,
        source: cairn_proto::time::RangeError,
    },
}

/// Parses `approve-after:SECS` or `wait`.
pub fn parse_policy(s: &str) -> Result<UnattendedPolicy, PolicyError> {
    if s == "wait" {
        return Ok(UnattendedPolicy::AlwaysWait);
    }
    let text = || s.to_owned();
    let secs = s
        .strip_prefix("approve-after:")
        .ok_or_else(|| PolicyError::Syntax { text: text() })?;
    let after_s: f64 = secs.parse().map_err(|source| PolicyError::Number {
        text: text(),
        source,
    })?;
    cairn_proto::time::check_range(after_s, 0.0, cairn_proto::time::MAX_PERIOD_S, "s").map_err(
        |source| PolicyError::Range {
            text: text(),
            source,
        },
    )?;
    Ok(UnattendedPolicy::ApproveAfter { after_s })
}

/// Where a mission file's `map` points: a path relative to the file, else a map of the
/// knowledge base by name (`rocky_lake` or `rocky_lake.geojson` in `maps_dir`).
pub fn resolve_map(mission_path: &Path, map: &str, maps_dir: &Path) -> PathBuf {
    let relative = mission_path
        .parent()
        .unwrap_or_else(|| Path::new("."))
        .join(map);
    if relative.is_file() {
        return relative;
    }
    for name in [map.to_owned(), format!("{map}.geojson")] {
        let p = maps_dir.join(&name);
        if !name.contains('/') && p.is_file() {
            return p;
        }
    }
    relative
}

/// The knowledge base's map folder (compiled in).
pub fn kb_maps_dir() -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../knowledge_base/scenarios/maps");
    dir.canonicalize().unwrap_or(dir)
}

impl ServeSetup {
    /// Reads a mission file (a scenario file's `[briefing]` part is one; a `[truth]` section
    /// is refused) and its map, and checks the briefing against both and the knowledge base.
    /// The file's `[gcs] policy` overrides `mission.unattended`.
    pub fn read(
        mission_path: &Path,
        drones: Option<usize>,
        planner: PlannerConfig,
        mission: MissionConfig,
        kb: &KnowledgeBase,
    ) -> Result<ServeSetup, ServeError> {
        Self::read_with(mission_path, drones, planner, mission, kb, false)
    }

    /// [`ServeSetup::read`] of a whole scenario file, for a simulated mission in one process
    /// (`cairn mission`): its `[truth]` is cut out of the text the GCS keeps, unread.
    pub fn read_scenario(
        scenario_path: &Path,
        drones: Option<usize>,
        planner: PlannerConfig,
        mission: MissionConfig,
        kb: &KnowledgeBase,
    ) -> Result<ServeSetup, ServeError> {
        Self::read_with(scenario_path, drones, planner, mission, kb, true)
    }

    fn read_with(
        mission_path: &Path,
        drones: Option<usize>,
        planner: PlannerConfig,
        mut mission: MissionConfig,
        kb: &KnowledgeBase,
        cut_truth: bool,
    ) -> Result<ServeSetup, ServeError> {
        let file = mission_path.display().to_string();
        let bad = |field: &str, message: String| ScenarioError {
            file: file.clone(),
            field: field.into(),
            message,
        };
        let mut mission_text =
            std::fs::read_to_string(mission_path).map_err(|e| bad("file", e.to_string()))?;
        let mut parsed = MissionFile::parse(&file, &mission_text)?;
        if parsed.has_truth() && cut_truth {
            let mut table: toml::Table =
                toml::from_str(&mission_text).map_err(|e| bad("toml", e.to_string()))?;
            table.remove("truth");
            mission_text = toml::to_string(&table).map_err(|e| bad("toml", e.to_string()))?;
            parsed = MissionFile::parse(&file, &mission_text)?;
        }
        if parsed.has_truth() {
            return Err(bad(
                "truth",
                "a mission file for the GCS must not hold the ground truth (the simulator's \
                 [truth] section); give the GCS the briefing only"
                    .into(),
            )
            .into());
        }
        let gcs = gcs_section(&file, &mission_text)?;
        if let Some(p) = &gcs.policy {
            mission.unattended = parse_policy(p).map_err(|m| bad("gcs.policy", m.to_string()))?;
        }
        let reasoner = gcs.reasoner.unwrap_or_else(deterministic);
        crate::reasoner::check_spec(&reasoner).map_err(|e| bad("gcs.reasoner", e.to_string()))?;
        let map_path = resolve_map(mission_path, &parsed.map, &kb_maps_dir());
        let map_file = map_path.display().to_string();
        let map_text = std::fs::read_to_string(&map_path)
            .map_err(|e| bad("map", format!("{map_file}: {e}")))?;
        let setup = ServeSetup {
            mission_file: file,
            mission_text,
            map_file,
            map_text,
            drones,
            planner,
            mission,
            reasoner,
        };
        setup.mission_setup(kb)?;
        Ok(setup)
    }

    /// The reasoner given on a command line, over the mission file's.
    pub fn with_reasoner(mut self, spec: &str) -> Result<ServeSetup, ServeError> {
        crate::reasoner::check_spec(spec).map_err(|e| ScenarioError {
            file: "--reasoner".into(),
            field: "reasoner".into(),
            message: e.to_string(),
        })?;
        self.reasoner = spec.to_owned();
        Ok(self)
    }

    /// The GCS's mission (briefing, map, rings), validated.
    pub fn mission_setup(&self, kb: &KnowledgeBase) -> Result<MissionSetup, ServeError> {
        let mission = MissionFile::parse(&self.mission_file, &self.mission_text)?;
        let map = MapData::parse(&self.map_file, &self.map_text).map_err(|e| ScenarioError {
            file: self.mission_file.clone(),
            field: "map".into(),
            message: e.to_string(),
        })?;
        Ok(MissionSetup::from_mission(
            &self.mission_file,
            mission,
            &map,
            PathBuf::from(&self.map_file),
            kb,
            self.drones,
        )?)
    }

    pub fn mission_id(&self) -> Result<MissionId, ServeError> {
        Ok(MissionFile::parse(&self.mission_file, &self.mission_text)?
            .briefing
            .mission)
    }
}

fn gcs_section(file: &str, text: &str) -> Result<GcsSection, ScenarioError> {
    let bad = |message: String| ScenarioError {
        file: file.to_owned(),
        field: "gcs".into(),
        message,
    };
    let table: toml::Table = toml::from_str(text).map_err(|e| bad(e.to_string()))?;
    match table.get("gcs") {
        None => Ok(GcsSection::default()),
        Some(v) => v
            .clone()
            .try_into()
            .map_err(|e: toml::de::Error| bad(e.to_string())),
    }
}

/// How to run it.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// Journal and recordings go here; `None` = neither (an in-process test mission).
    pub state_dir: Option<PathBuf>,
    pub mqtt: MqttConfig,
    /// The oversight API and console; `None` = no HTTP server.
    pub console: Option<OversightConfig>,
    /// Mission seconds per wall second (1 in the field; SITL runs faster).
    pub speedup: f64,
    /// Mission time of a new mission's start (a simulator's clock); default 0.
    pub start: MissionTime,
    /// The model backends' settings and the deadline of each model call.
    pub reasoning: ReasonerOptions,
}

/// How the live mission builds and calls its reasoner (`gcs.toml`'s `[openai]`, `[local]`
/// and `[reasoning]`).
#[derive(Debug, Clone, Default)]
pub struct ReasonerOptions {
    pub openai: crate::reasoner::openai::OpenAiConfig,
    pub local: crate::reasoner::local::LocalConfig,
    pub calls: crate::reasoner::runner::ReasoningConfig,
}

/// A restart's catch-up.
#[derive(Debug, Clone, PartialEq)]
pub struct Resumed {
    /// Journal inputs replayed into the fresh core.
    pub inputs: usize,
    /// Bytes of a torn last journal line cut off.
    pub torn_bytes: u64,
    /// Mission time of the last journaled input.
    pub last_input: MissionTime,
}

/// A running GCS.
pub struct Serving {
    pub service: Arc<MissionService>,
    pub setup: MissionSetup,
    pub console_url: Option<String>,
    pub resumed: Option<Resumed>,
    pub recording: Option<PathBuf>,
    pub journal: Option<PathBuf>,
    shell: ShellHandle,
    console: Option<ConsoleTask>,
}

type ConsoleTask = (
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<Result<(), OversightError>>,
);

fn unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// Starts (or resumes) the GCS on the current tokio runtime.
pub async fn start(
    setup: ServeSetup,
    opts: ServeOptions,
    kb: &KnowledgeBase,
) -> Result<Serving, ServeError> {
    opts.mqtt.validate()?;
    if let Some(c) = &opts.console {
        c.validate()?;
    }
    let mission_setup = setup.mission_setup(kb)?;
    let mission = setup.mission_id()?;
    let journal_path = opts.state_dir.as_ref().map(|d| d.join(JOURNAL_FILE));
    let previous = match &journal_path {
        Some(p) if p.exists() => Some(Journal::open(p)?),
        _ => None,
    };
    let (header, journal, contents) = match previous {
        Some((journal, contents)) => {
            let h = contents.header.clone();
            check_same_mission(&h, &mission, &setup, journal.path())?;
            (h, Some(journal), Some(contents))
        }
        None => {
            let h = JournalHeader {
                format: JOURNAL_FORMAT.into(),
                mission: mission.clone(),
                setup: setup.clone(),
                start: opts.start,
                epoch_unix_ms: unix_ms(),
                speedup: opts.speedup,
            };
            let j = match &journal_path {
                Some(p) => Some(Journal::create(p, &h)?),
                None => None,
            };
            (h, j, None)
        }
    };
    let recording_path = match &opts.state_dir {
        Some(d) => Some(next_recording(d)?),
        None => None,
    };
    let recording = match &recording_path {
        Some(p) => Some(Recording::create(p, &header)?),
        None => None,
    };
    opts.reasoning
        .calls
        .validate()
        .map_err(|e| ServeError::Reasoner(e.to_string()))?;
    // Off the async runtime: a blocking HTTP client or a model load may not run on it.
    let backend = {
        let (spec, openai, local) = (
            header.setup.reasoner.clone(),
            opts.reasoning.openai.clone(),
            opts.reasoning.local.clone(),
        );
        tokio::task::spawn_blocking(move || crate::reasoner::from_spec(&spec, &openai, &local))
            .await
            .map_err(|e| ServeError::Reasoner(e.to_string()))?
            .map_err(|e| ServeError::Reasoner(e.to_string()))?
    };
    let mc = mission_setup.mission_control_with(
        header.setup.planner.clone(),
        header.setup.mission.clone(),
        header.start,
        backend,
    )?;
    // The clock carries on from the journal's epoch (never behind its last input).
    let last_input = contents
        .as_ref()
        .and_then(|c| c.inputs.last())
        .map_or(header.start, |i| i.at);
    let offset = if contents.is_some() {
        let elapsed_s = unix_ms().saturating_sub(header.epoch_unix_ms) as f64 / 1000.0;
        resume_offset(header.start, elapsed_s, header.speedup, last_input)
    } else {
        header.start
    };
    if contents.is_some() && (opts.speedup - header.speedup).abs() > 1e-9 {
        tracing::warn!(
            journal = header.speedup,
            asked = opts.speedup,
            "resuming at the journal's clock speed-up, not the one asked for"
        );
    }
    let service = MissionService::with_log(
        mc,
        MissionClock::new(header.speedup, offset),
        InputLog {
            journal: None,
            recording,
        },
    );
    let resumed = match contents {
        Some(c) => {
            for i in &c.inputs {
                let _ = service.apply_at(i.input.clone(), i.at);
            }
            // What the replay queued went out before the crash (or is re-sent below).
            service.discard_outbox();
            Some(Resumed {
                inputs: c.inputs.len(),
                torn_bytes: c.torn_bytes,
                last_input,
            })
        }
        None => None,
    };
    let journal_file = journal.as_ref().map(|j| j.path().to_owned());
    service.attach_journal(journal);
    // Calls the replay left unanswered go out now, with the new ones.
    service
        .attach_reasoner(&opts.reasoning.calls)
        .map_err(|e| ServeError::Io(format!("model-call threads: {e}")))?;
    if let Some(r) = &resumed {
        tracing::info!(
            inputs = r.inputs,
            torn_bytes = r.torn_bytes,
            "resumed the mission from its journal"
        );
        let (result, _) = service.apply(MissionInput::Resumed);
        if let Ok(m) = result {
            tracing::info!("{m}");
        }
    }
    let shell = shell::spawn(service.clone(), opts.mqtt.clone())?;
    let (console, console_url) = match &opts.console {
        Some(cfg) => {
            let (task, url) = serve_console(&service, cfg, &mission_setup).await?;
            (Some(task), Some(url))
        }
        None => (None, None),
    };
    Ok(Serving {
        service,
        setup: mission_setup,
        console_url,
        resumed,
        recording: recording_path,
        journal: journal_file,
        shell,
        console,
    })
}

fn check_same_mission(
    h: &JournalHeader,
    mission: &MissionId,
    setup: &ServeSetup,
    path: &Path,
) -> Result<(), ServeError> {
    let fail = |what: String| {
        Err(ServeError::StateMismatch(format!(
            "{}: {what}; to start a new mission, use another state folder or move this one away",
            path.display()
        )))
    };
    if &h.mission != mission {
        return fail(format!(
            "the journal is of mission `{}`, not `{mission}`",
            h.mission
        ));
    }
    if &h.setup != setup {
        let mut diff = Vec::new();
        if h.setup.mission_text != setup.mission_text {
            diff.push("the mission file");
        }
        if h.setup.map_text != setup.map_text {
            diff.push("the map");
        }
        if h.setup.drones != setup.drones {
            diff.push("the number of drones");
        }
        if h.setup.planner != setup.planner || h.setup.mission != setup.mission {
            diff.push("the [planner] or [mission] settings");
        }
        if h.setup.reasoner != setup.reasoner {
            diff.push("the reasoner");
        }
        return fail(format!(
            "mission `{mission}` was started with a different setup ({})",
            diff.join(", ")
        ));
    }
    Ok(())
}

/// `recording-<n>.mcap`, one per start of the GCS.
fn next_recording(dir: &Path) -> Result<PathBuf, ServeError> {
    std::fs::create_dir_all(dir).map_err(|e| ServeError::Io(format!("{}: {e}", dir.display())))?;
    let mut n = 1;
    loop {
        let p = dir.join(format!("recording-{n}.mcap"));
        if !p.exists() {
            return Ok(p);
        }
        n += 1;
    }
}

/// Serves the oversight API and console. Plain HTTP binds here (port 0 works) and reports
/// the bound address; HTTPS binds `cfg.bind`.
async fn serve_console(
    service: &Arc<MissionService>,
    cfg: &OversightConfig,
    setup: &MissionSetup,
) -> Result<(ConsoleTask, String), ServeError> {
    let mut cfg = cfg.clone();
    if cfg.map.is_none() {
        cfg.map = Some(setup.map_path.clone());
    }
    let router = oversight::router(service.clone(), cfg.clone())?;
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let shutdown = async move {
        let _ = stopped.await;
    };
    if cfg.tls.is_some() {
        let url = format!("https://{}", cfg.bind);
        let task = tokio::spawn(async move { oversight::serve(router, &cfg, shutdown).await });
        return Ok(((stop, task), url));
    }
    let addr = cfg.addr()?;
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .map_err(|e| ServeError::Io(format!("console: bind {addr}: {e}")))?;
    let bound = listener
        .local_addr()
        .map_err(|e| ServeError::Io(format!("console: {e}")))?;
    let task = tokio::spawn(oversight::serve_listener(listener, router, shutdown));
    Ok(((stop, task), format!("http://{bound}")))
}

/// What a clean stop left behind.
#[derive(Debug, Clone)]
pub struct Stopped {
    pub shell: shell::ShellStats,
    pub recording: Option<PathBuf>,
}

impl Serving {
    pub fn shell_stats(&self) -> shell::ShellStats {
        self.shell.stats()
    }

    /// Stops cleanly: the console, then the MQTT shell (publishing what is queued, then
    /// disconnecting), then the journal synced and the recording finished. The drones carry
    /// on under their own link-loss policy.
    pub async fn shutdown(self) -> Stopped {
        if let Some((stop, task)) = self.console {
            let _ = stop.send(());
            let _ = tokio::time::timeout(Duration::from_secs(5), task).await;
        }
        let shell = self.shell.stats();
        self.shell.shutdown().await;
        let recording = self.service.close_logs();
        Stopped { shell, recording }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 18: a journal whose speed-up is 1e300 (or NaN) panicked the resume.
    #[test]
    fn a_journal_with_an_absurd_speedup_resumes_without_panicking() {
        let (start, last) = (
            MissionTime::from_millis(1_000),
            MissionTime::from_millis(9_000),
        );
        assert_eq!(
            resume_offset(start, 10.0, 2.0, last),
            MissionTime::from_millis(21_000)
        );
        assert_eq!(
            resume_offset(start, 10.0, 1e300, last),
            MissionTime::from_millis(u64::MAX)
        );
        assert_eq!(resume_offset(start, 10.0, f64::NAN, last), last);
        assert_eq!(resume_offset(start, 10.0, -5.0, last), last);
    }
}
