//! `cairn bench missions`: seeded random missions flown in process, on a virtual clock and
//! without sockets, by the same cores the deployed system runs (issue 6, "The benchmark"):
//! the onboard [`Agent`](cairn_onboard::agent::Agent) with its Local Planner and safety
//! envelope, the simulator's vehicles ([`cairn_sim::Swarm`]), world and camera model, and
//! for CAIRN the GCS core ([`cairn_gcs::mission::MissionControl`]). Every method flies the
//! same missions with the same drones, camera and envelope; only the ground station differs
//! ([`methods`]).
//!
//! - [`missions`]: maps × profiles × seeds through the simulator's mission generator.
//! - [`fleet`]: N agents + the swarm + the camera on one clock; truth checks.
//! - [`methods`]: CAIRN and the baselines as ground stations; the simulated operator.
//! - [`report`]: per-method statistics, the markdown table and the SVG plot.

pub mod baselines;
pub mod compare;
pub mod faults;
pub mod fleet;
pub mod methods;
pub mod missions;
pub mod report;

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use cairn_kb::KnowledgeBase;
use cairn_proto::{Envelope, MissionTime};
use cairn_sim::world::{CameraSpec, GeneratorConfig};
use serde::Serialize;

use fleet::{Breach, Fidelity, Fleet, PlannerCounts, RefusalRun};
use methods::{Base, Method};
use missions::{BenchMap, BenchMission, MapSpec};

/// Benchmark errors.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BenchError {
    #[error("invalid benchmark configuration: {0}")]
    Config(String),
    #[error("mission setup: {0}")]
    Setup(String),
}

/// What to fly.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BenchConfig {
    /// Missions per method.
    pub missions: usize,
    /// Seed of mission `i` is `seed + i` (generator, simulator and camera).
    pub seed: u64,
    pub methods: Vec<Method>,
    /// Drones per mission.
    pub drones: u8,
    /// Minutes since the LKP when the search starts.
    pub minutes_since_lkp: f64,
    /// The search is called off after this many mission minutes.
    pub time_limit_min: f64,
    /// The simulated operator answers approvals after this many mission seconds.
    pub operator_delay_s: f64,
    /// Worker threads (0 = one per available core).
    pub threads: usize,
    pub fidelity: Fidelity,
    pub camera: CameraSpec,
    /// The maps missions are generated on, in turn.
    pub maps: Vec<MapSpec>,
    /// Minutes the crew takes to swap a landed drone's spent battery before relaunching it;
    /// `None`: no swaps (a drone's first battery is its last).
    pub battery_swap_min: Option<f64>,
    /// Wall-clock seconds one mission may take before it is stopped and reported as failed
    /// (a hang is a result, not a stalled benchmark).
    pub mission_wall_budget_s: f64,
}

impl Default for BenchConfig {
    fn default() -> Self {
        BenchConfig {
            missions: 300,
            seed: 1,
            methods: Method::ALL.to_vec(),
            drones: 7,
            minutes_since_lkp: 60.0,
            time_limit_min: 45.0,
            operator_delay_s: 30.0,
            threads: 0,
            fidelity: Fidelity::default(),
            camera: CameraSpec::default(),
            maps: vec![MapSpec::Builtin],
            battery_swap_min: Some(3.0),
            mission_wall_budget_s: 300.0,
        }
    }
}

impl BenchConfig {
    pub fn validate(&self) -> Result<(), BenchError> {
        let bad = |m: String| Err(BenchError::Config(m));
        if self.missions == 0 {
            return bad("missions: must be at least 1".into());
        }
        if self.methods.is_empty() {
            return bad("methods: name at least one".into());
        }
        if !(1..=16).contains(&self.drones) {
            return bad(format!("drones: {} must be in 1..=16", self.drones));
        }
        for (f, v) in [
            ("minutes_since_lkp", self.minutes_since_lkp),
            ("time_limit_min", self.time_limit_min),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("{f}: {v} must be > 0"));
            }
        }
        if let Some(m) = self.battery_swap_min
            && !(m.is_finite() && (0.0..=60.0).contains(&m))
        {
            return bad(format!("battery_swap_min: {m} must be in [0, 60]"));
        }
        if !(self.mission_wall_budget_s.is_finite() && self.mission_wall_budget_s > 0.0) {
            return bad(format!(
                "mission_wall_budget_s: {} must be > 0",
                self.mission_wall_budget_s
            ));
        }
        if !(self.operator_delay_s.is_finite() && self.operator_delay_s >= 0.0) {
            return bad(format!(
                "operator_delay_s: {} must be >= 0",
                self.operator_delay_s
            ));
        }
        self.camera
            .validate()
            .map_err(|e| BenchError::Config(e.to_string()))?;
        self.fidelity.validate()
    }

    pub fn generator(&self) -> GeneratorConfig {
        GeneratorConfig {
            minutes_since_lkp: self.minutes_since_lkp,
            drones: self.drones,
            ..GeneratorConfig::default()
        }
    }
}

/// One mission flown by one method.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MissionResult {
    pub mission: usize,
    pub method: Method,
    pub map: String,
    /// The corpus part the map belongs to (`repository`, `procedural:KIND`, a directory).
    pub map_group: String,
    pub profile: String,
    pub seed: u64,
    /// The person was found (a true sighting accepted) within the time limit.
    pub found: bool,
    pub time_to_find_s: Option<f64>,
    /// The ground station accepted a sighting that was not the person (the search stops).
    pub false_find: bool,
    /// When a camera first detected the person, if ever (any drone).
    pub person_first_seen_s: Option<f64>,
    /// When a camera first detected a relevant clue, if ever (any drone).
    pub relevant_clue_first_seen_s: Option<f64>,
    /// Horizontal distance flown by all drones, km (simulator truth).
    pub distance_km: f64,
    pub human_interventions: u64,
    pub safety_violations: usize,
    pub breaches: Vec<Breach>,
    pub clues_reported: u64,
    pub detections: u64,
    pub local_planner: PlannerCounts,
    /// Batteries the crew swapped (each followed by a relaunch).
    pub battery_swaps: u64,
    /// The longest run of one drone's envelope refusing the same move (none: never refused).
    pub longest_refusal: Option<RefusalRun>,
    /// The mission overran its step or wall-clock budget and was stopped: what, when, and the
    /// last messages exchanged.
    pub failure: Option<String>,
    /// Mission seconds simulated.
    pub sim_s: f64,
    /// Wall-clock milliseconds this mission took.
    pub wall_ms: f64,
}

/// The whole run.
#[derive(Debug, Clone, Serialize)]
pub struct BenchRun {
    pub config: BenchConfig,
    pub results: Vec<MissionResult>,
    /// Wall-clock seconds for all missions of all methods.
    pub wall_s: f64,
    pub threads: usize,
}

/// Flies `mission` with `method` to the end (found, false find, time limit, or every drone
/// back on the ground).
pub fn fly(
    cfg: &BenchConfig,
    maps: &[BenchMap],
    kb: &KnowledgeBase,
    mission: &BenchMission,
    method: Method,
) -> Result<MissionResult, BenchError> {
    let wall = Instant::now();
    let world = mission.world(maps, kb)?;
    let mut fleet = Fleet::new(
        mission,
        world,
        &cfg.fidelity,
        cfg.camera,
        mission.seed.wrapping_mul(1_000_003),
        cfg.battery_swap_min
            .map(|m| Duration::from_secs_f64(m * 60.0)),
    )?;
    let mut out: Vec<Envelope> = Vec::new();
    // Boot: every agent sees its vehicle's home (the envelope is armed) before tasks go out.
    let boot_limit = MissionTime::from_secs_f64(60.0);
    while fleet.agents.iter().any(|a| a.envelope().is_none()) {
        fleet.step(&mut out);
        if fleet.now() > boot_limit {
            return Err(BenchError::Setup(
                "agents did not see their vehicles' home".into(),
            ));
        }
    }
    out.clear();
    let mut base = Base::new(
        method,
        mission,
        maps,
        Duration::from_secs_f64(cfg.operator_delay_s),
        fleet.now(),
    )?;
    let limit = MissionTime::from_secs_f64(cfg.time_limit_min * 60.0);
    // Twice the steps the time limit needs: the clock not advancing is a hang too.
    let step_budget = (2.0 * cfg.time_limit_min * 60.0 / cfg.fidelity.step_s) as u64 + 1000;
    let wall_budget = Duration::from_secs_f64(cfg.mission_wall_budget_s);
    let mut steps = 0u64;
    let mut failure = None;
    let mut recent = RecentEvents::default();
    let mut next_tick = fleet.now();
    let mut inbox: Vec<Envelope> = Vec::new();
    loop {
        exchange(&mut fleet, &mut base, &mut inbox, &mut recent);
        let now = fleet.now();
        let o = base.outcome();
        if o.found.is_some() || now >= limit || fleet.all_down() {
            break;
        }
        steps += 1;
        let over = if steps > step_budget {
            Some(format!("{step_budget} steps"))
        } else if steps.is_multiple_of(256) && wall.elapsed() > wall_budget {
            Some(format!("{} s of wall clock", cfg.mission_wall_budget_s))
        } else {
            None
        };
        if let Some(what) = over {
            failure = Some(format!(
                "exceeded its budget of {what} at mission time {:.1} s; last messages: {}",
                now.as_secs_f64(),
                recent.describe()
            ));
            break;
        }
        fleet.step(&mut inbox);
        if fleet.now() >= next_tick {
            next_tick = fleet.now() + Duration::from_secs(1);
            base.tick(fleet.now(), &fleet);
        }
    }
    let o = base.outcome();
    let found_at = o.found.as_ref().map(|(_, t)| t.as_secs_f64());
    let (map, map_group) = maps
        .get(mission.map)
        .map(|m| (m.name.clone(), m.group.clone()))
        .unwrap_or_default();
    Ok(MissionResult {
        mission: mission.index,
        method,
        map,
        map_group,
        profile: mission.profile.clone(),
        seed: mission.seed,
        found: o.found.is_some() && !o.false_find && failure.is_none(),
        time_to_find_s: if o.false_find { None } else { found_at },
        false_find: o.false_find,
        person_first_seen_s: fleet.person_first_seen.map(|t| t.as_secs_f64()),
        relevant_clue_first_seen_s: fleet.relevant_clue_first_seen.map(|t| t.as_secs_f64()),
        distance_km: fleet.distance_m.iter().sum::<f64>() / 1000.0,
        human_interventions: o.human_interventions,
        safety_violations: fleet.breaches.len(),
        breaches: fleet.breaches.clone(),
        clues_reported: o.clues,
        detections: fleet.detections,
        local_planner: fleet.planner,
        battery_swaps: fleet.battery_swaps,
        longest_refusal: fleet.refusals.longest.clone(),
        failure,
        sim_s: fleet.now().as_secs_f64(),
        wall_ms: wall.elapsed().as_secs_f64() * 1000.0,
    })
}

/// The last messages of a mission, for the report of one that overran its budget.
#[derive(Default)]
struct RecentEvents(std::collections::VecDeque<String>);

impl RecentEvents {
    const KEEP: usize = 8;
    fn push(&mut self, dir: &str, env: &Envelope) {
        if self.0.len() == Self::KEEP {
            self.0.pop_front();
        }
        self.0.push_back(format!(
            "{:.1} s {dir} {} {}",
            env.mission_time.as_secs_f64(),
            env.sender,
            env.message.kind()
        ));
    }
    fn describe(&self) -> String {
        if self.0.is_empty() {
            return "none".into();
        }
        self.0.iter().cloned().collect::<Vec<_>>().join("; ")
    }
}

/// Moves messages both ways until neither side has anything to say.
fn exchange(
    fleet: &mut Fleet,
    base: &mut Base,
    inbox: &mut Vec<Envelope>,
    recent: &mut RecentEvents,
) {
    for _ in 0..16 {
        let now = fleet.now();
        let mut moved = false;
        for env in inbox.drain(..) {
            recent.push("from", &env);
            base.handle(env, now, fleet);
            moved = true;
        }
        while let Some((topic, env)) = base.poll_outgoing() {
            recent.push("to", &env);
            fleet.deliver(&topic, &env, inbox);
            moved = true;
        }
        if !moved {
            break;
        }
    }
}

/// Flies every mission with every method on `threads` worker threads; `progress` gets
/// `(done, total)` after each mission.
pub fn run(
    cfg: &BenchConfig,
    progress: impl Fn(usize, usize) + Sync,
) -> Result<BenchRun, BenchError> {
    cfg.validate()?;
    let wall = Instant::now();
    let kb = KnowledgeBase::embedded().map_err(|e| BenchError::Setup(e.to_string()))?;
    let maps = missions::load(&cfg.maps)?;
    let list = missions::generate(&maps, &kb, cfg.missions, cfg.seed, &cfg.generator())?;
    let jobs: Vec<(usize, Method)> = cfg
        .methods
        .iter()
        .flat_map(|m| (0..list.len()).map(move |i| (i, *m)))
        .collect();
    let threads = if cfg.threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        cfg.threads
    };
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Result<MissionResult, BenchError>>> = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| {
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some((i, method)) = jobs.get(k).copied() else {
                        break;
                    };
                    let r = fly(cfg, &maps, &kb, &list[i], method);
                    if let Ok(mut v) = results.lock() {
                        v.push(r);
                    }
                    progress(done.fetch_add(1, Ordering::Relaxed) + 1, jobs.len());
                }
            });
        }
    });
    let mut results = results
        .into_inner()
        .map_err(|_| BenchError::Setup("a worker panicked".into()))?
        .into_iter()
        .collect::<Result<Vec<_>, _>>()?;
    results.sort_by_key(|r| (r.method, r.mission));
    Ok(BenchRun {
        config: cfg.clone(),
        results,
        wall_s: wall.elapsed().as_secs_f64(),
        threads,
    })
}
