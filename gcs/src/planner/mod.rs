//! The Global Planner (paper Sec. 2 and stage 10): turns the belief over search strategies into
//! search tasks over the map, allocates them to drones, re-plans, queues deferred and
//! human-pending tasks, and tracks coverage per strategy for negative evidence.
//!
//! Sans-IO, in the `quinn-proto` style: feed [`PlannerInput`]s with the current time through
//! [`GlobalPlanner::handle`], then drain [`GlobalPlanner::poll_assignment`] and
//! [`GlobalPlanner::poll_cancellation`]; read [`GlobalPlanner::coverage`] for the belief.
//!
//! ```no_run
//! use cairn_gcs::planner::{GlobalPlanner, PlannerConfig, PlannerInput, RingDistances, SearchMap};
//! # fn demo(briefing: cairn_proto::MissionBriefing, prior: cairn_proto::StrategyDistribution) {
//! let map = SearchMap::load("knowledge_base/scenarios/maps/rocky_lake.geojson").unwrap();
//! let rings = RingDistances { p25_m: 161.0, p50_m: 805.0, p75_m: 1448.0, p95_m: 3701.0 };
//! let mut planner = GlobalPlanner::new(map, &briefing, rings, PlannerConfig::default()).unwrap();
//! planner.handle(PlannerInput::BeliefChanged(prior), cairn_proto::MissionTime::ZERO);
//! while let Some(task) = planner.poll_assignment() {
//!     // publish on cairn/v1/<mission>/<task.drone>/task
//! }
//! # }
//! ```
//!
//! # Allocation: a sequential auction with belief quotas
//! Each strategy gets a quota of drones proportional to its belief (largest remainder; a
//! strategy with no tasks left passes its share on). Idle drones then bid on tasks of
//! strategies below quota; a bid is the task's value (belief × the task's share of its
//! strategy's probability) per minute of flight (transit + task), and only tasks the drone's
//! battery can fly with the reserve left, including the way home, may be bid on. The highest
//! bid wins, and the auction repeats until every idle drone has a task. Chosen over optimal
//! (Hungarian) assignment because drones free up one at a time and tasks arrive continually:
//! re-solving globally would reshuffle drones already flying for little gain, and greedy
//! sequential auctions are within a factor of two of optimal for this kind of utility.
//! When the belief changes, drones on strategies now above quota are moved (lowest progress
//! first) to strategies below it; a lost drone's task goes back to the head of its queue.

pub mod map;
pub mod tasks;
pub mod travel;

use cairn_proto::{
    ApprovalId, DroneId, GeoPoint, MissionBriefing, MissionTime, Strategy, StrategyDistribution,
    TaskAssignment, TaskId, TaskKind, TaskState, TaskStatus,
};
use geo::{Contains, Coord, LineString, Polygon};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

pub use map::{MapError, SearchMap};
pub use tasks::{RingDistances, sweep_spacing_m};

use tasks::{Builder, Candidate, Plane, Xy, dist};

/// Planner settings (TOML section `[planner]`); every field has a default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerConfig {
    /// Search altitude above home, metres.
    pub altitude_rel_m: f64,
    /// Search ground speed, m/s.
    pub speed_m_s: f64,
    /// Camera horizontal field of view, degrees (footprint width at the search altitude).
    pub camera_hfov_deg: f64,
    /// Effective sweep width W as a fraction of the footprint width (Koopman's W folds the
    /// detection probability across the swath into one width).
    pub sweep_width_factor: f64,
    /// Probability of detection one sweep should reach; sets the lawnmower spacing.
    pub target_pod: f64,
    /// Longest task, minutes of flight; larger areas and lines are split. Short enough that
    /// the auction decides again about as often as clues arrive (issue 19: 5 min found the
    /// person sooner than 10 min over the benchmark corpus).
    pub max_task_minutes: f64,
    /// Lateral offsets flown along a followed line, metres (0 = on the line).
    pub line_offsets_m: Vec<f64>,
    /// Orbit radius around a structure, metres.
    pub orbit_radius_m: f64,
    pub orbit_turns: f64,
    /// Contours within this many metres of the LKP's elevation are followed.
    pub contour_band_m: f64,
    /// Lakes smaller than this (m²) are swept as well as followed round.
    pub small_water_m2: f64,
    /// Flight time on a full battery, minutes.
    pub endurance_min: f64,
    /// Battery percent to keep for landing and contingencies.
    pub battery_reserve_pct: f64,
    /// Aborted tasks are retried this many times before being dropped.
    pub max_attempts: u32,
    /// Tasks keep this far inside the geofence, metres: more than the onboard envelope's
    /// fence margin (10 m by default), so the envelope does not refuse them.
    pub fence_inset_m: f64,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        PlannerConfig {
            altitude_rel_m: 40.0,
            speed_m_s: 8.0,
            camera_hfov_deg: 70.0,
            sweep_width_factor: 0.6,
            target_pod: 0.8,
            max_task_minutes: 5.0,
            line_offsets_m: vec![0.0],
            orbit_radius_m: 30.0,
            orbit_turns: 2.0,
            contour_band_m: 30.0,
            small_water_m2: 300_000.0,
            endurance_min: 40.0,
            battery_reserve_pct: 25.0,
            max_attempts: 3,
            fence_inset_m: 15.0,
        }
    }
}

impl PlannerConfig {
    /// Checks every field; the error names it.
    pub fn validate(&self) -> Result<(), PlannerError> {
        let check = |name: &str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                Err(PlannerError::Config(format!(
                    "planner.{name}: {v} is outside [{lo}, {hi}]"
                )))
            }
        };
        check("altitude_rel_m", self.altitude_rel_m, 5.0, 500.0)?;
        check("speed_m_s", self.speed_m_s, 0.5, 40.0)?;
        check("camera_hfov_deg", self.camera_hfov_deg, 5.0, 170.0)?;
        check("sweep_width_factor", self.sweep_width_factor, 0.05, 1.0)?;
        check("target_pod", self.target_pod, 0.05, 0.99)?;
        check("max_task_minutes", self.max_task_minutes, 1.0, 120.0)?;
        check("orbit_radius_m", self.orbit_radius_m, 5.0, 500.0)?;
        check("orbit_turns", self.orbit_turns, 0.25, 20.0)?;
        check("contour_band_m", self.contour_band_m, 1.0, 1000.0)?;
        check("small_water_m2", self.small_water_m2, 0.0, 1e9)?;
        check("endurance_min", self.endurance_min, 1.0, 600.0)?;
        check("battery_reserve_pct", self.battery_reserve_pct, 0.0, 90.0)?;
        check("fence_inset_m", self.fence_inset_m, 0.0, 500.0)?;
        if self.line_offsets_m.is_empty()
            || self
                .line_offsets_m
                .iter()
                .any(|o| !o.is_finite() || o.abs() > 200.0)
        {
            return Err(PlannerError::Config(
                "planner.line_offsets_m: give 1+ offsets within ±200 m".into(),
            ));
        }
        Ok(())
    }

    /// Camera footprint width at the search altitude (flat ground, nadir), metres.
    pub fn footprint_width_m(&self) -> f64 {
        2.0 * self.altitude_rel_m * (self.camera_hfov_deg.to_radians() / 2.0).tan()
    }

    /// Lawnmower spacing from the footprint and the target POD (Koopman).
    pub fn spacing_m(&self) -> f64 {
        sweep_spacing_m(
            self.footprint_width_m() * self.sweep_width_factor,
            self.target_pod,
        )
    }
}

/// Planner errors.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlannerError {
    #[error("invalid configuration: {0}")]
    Config(String),
    #[error("invalid briefing: {0}")]
    Briefing(String),
    /// An operator's dispatch could not be done (unknown task, busy or offline drone).
    #[error("dispatch: {0}")]
    Dispatch(String),
}

/// What the planner is told.
#[derive(Debug, Clone, PartialEq)]
pub enum PlannerInput {
    /// The belief over strategies changed (Eq. 1 prior, Eq. 2 updates).
    BeliefChanged(StrategyDistribution),
    /// A drone reported progress on a task.
    TaskStatus(TaskStatus),
    DroneOnline(DroneId),
    /// The drone is lost (link loss, MQTT last will, failsafe landing).
    DroneOffline(DroneId),
    DroneTelemetry {
        drone: DroneId,
        position: GeoPoint,
        battery_pct: f64,
    },
    /// Tasks decided by the reasoning core (stage 10) to run now; `drone` is a preference
    /// and `preempt` asks to replace that drone's current task at once.
    ApprovedTasks(Vec<TaskAssignment>),
    /// Tasks waiting for the operator (stage 8).
    PendingApproval {
        approval: ApprovalId,
        tasks: Vec<TaskAssignment>,
    },
    /// The operator decided on pending tasks.
    ApprovalResolved {
        approval: ApprovalId,
        approved: bool,
    },
    /// A clue judged relevant (medium or high) at a position: it shows the subject's
    /// direction of travel (Koester, *Lost Person Behavior*, 2008: clues establish direction
    /// of travel; the subject is more likely beyond the clue than behind it). Tasks in the
    /// sector from the LKP through the clue, from near the clue outwards, and round the clue
    /// itself are worth more in the auction ([`travel`]: a likelihood over where the subject
    /// is); `strength` 1 for high relevance, 0.5 for medium.
    ClueAt {
        at: cairn_proto::LatLon,
        strength: f64,
        label: String,
    },
    /// Nothing new; re-run allocation.
    Tick,
}

/// A task taken from a drone.
#[derive(Debug, Clone, PartialEq)]
pub struct Cancellation {
    pub task: TaskId,
    pub drone: DroneId,
    pub reason: String,
}

/// Coverage per strategy: the fraction of the strategy's task area imaged, and the
/// probability of detection it implies (fraction × target POD), which is the β for the
/// belief's negative evidence.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CoverageReport {
    /// Area covered / strategy area, [0, 1].
    pub per_strategy: StrategyDistribution,
    /// Cumulative POD of the strategy's area so far, [0, 1].
    pub pod: StrategyDistribution,
    /// Strategy area, m².
    pub area_m2: StrategyDistribution,
}

/// Where a queued task stands.
#[derive(Debug, Clone, PartialEq)]
pub enum QueueState {
    /// Waiting for a drone.
    Pending,
    /// Its strategy currently has no drones (belief too low): deferred.
    Deferred,
    AwaitingHuman(ApprovalId),
}

/// Any task with its geometry and phase, for the operator's map.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TaskView {
    pub task: TaskId,
    pub strategy: Strategy,
    pub kind: TaskKind,
    /// `pending`, `deferred`, `awaiting_human`, `assigned`, `completed` or `dropped`.
    pub phase: &'static str,
    pub drone: Option<DroneId>,
    pub approval: Option<ApprovalId>,
    /// Fraction flown, [0, 1].
    pub progress: f64,
    /// Built by the planner from a strategy (false: from a clue's plan or the operator).
    pub planned: bool,
    pub rationale: String,
}

/// A task not yet flying, for the operator's view.
#[derive(Debug, Clone, PartialEq)]
pub struct QueuedTask {
    pub task: TaskId,
    pub strategy: Option<Strategy>,
    pub state: QueueState,
    pub rationale: String,
}

#[derive(Debug, Clone, PartialEq)]
enum Phase {
    Pending,
    Awaiting(ApprovalId),
    Assigned(DroneId),
    Completed,
    Dropped,
}

#[derive(Debug, Clone)]
struct Task {
    id: TaskId,
    c: Candidate,
    priority: u8,
    /// Generated by the planner from a strategy (counts towards coverage).
    planned: bool,
    preferred: Option<DroneId>,
    preempt: bool,
    phase: Phase,
    progress: f64,
    attempts: u32,
    /// Requeued after its drone was lost or preempted: goes first.
    resumed: bool,
    /// Where the task is, for the direction of travel: its area's, line's or orbit's middle.
    anchor: Xy,
    /// What the relevant clues multiply the task's value by ([`travel::factors`]; 1 without
    /// clues, and for tasks not built from a strategy).
    travel: f64,
}

/// Relevant clues closer than this are one object reported again.
const SAME_CLUE_M: f64 = 30.0;
/// A drone's task worth less than this after a clue is given up for one beyond the clue...
const REFOCUS_BELOW: f64 = 0.5;
/// ...when that one is worth at least this factor more than before the clue.
const REFOCUS_TO: f64 = 2.0;

/// The middle of a task's ground: an area's vertex mean, a line's middle point, an orbit's
/// centre (the start otherwise).
fn anchor_of(plane: &Plane, c: &Candidate) -> Xy {
    match &c.kind {
        TaskKind::AreaSweep { area, .. } if !area.exterior.is_empty() => {
            let n = area.exterior.len() as f64;
            let s = area
                .exterior
                .iter()
                .map(|p| plane.xy(*p))
                .fold([0.0, 0.0], |a, q| [a[0] + q[0], a[1] + q[1]]);
            [s[0] / n, s[1] / n]
        }
        TaskKind::FollowLine { line, .. } if !line.is_empty() => plane.xy(line[line.len() / 2]),
        TaskKind::Orbit { center, .. } => plane.xy(*center),
        _ => c.start,
    }
}

/// A relevant clue as the planner weighs it: plane position, strength, what it was.
#[derive(Debug, Clone)]
struct TravelClue {
    xy: Xy,
    strength: f64,
    label: String,
}

#[derive(Debug, Clone)]
struct Drone {
    id: DroneId,
    online: bool,
    xy: Xy,
    battery_pct: f64,
    task: Option<usize>,
    returning: bool,
}

/// The Global Planner.
pub struct GlobalPlanner {
    cfg: PlannerConfig,
    plane: Plane,
    home: Xy,
    belief: StrategyDistribution,
    tasks: Vec<Task>,
    drones: Vec<Drone>,
    next_id: u64,
    assignments: VecDeque<TaskAssignment>,
    cancellations: VecDeque<Cancellation>,
    now: MissionTime,
    /// Relevant clues, for the direction of travel ([`PlannerInput::ClueAt`]).
    clues: Vec<TravelClue>,
}

impl std::fmt::Debug for GlobalPlanner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GlobalPlanner")
            .field("tasks", &self.tasks.len())
            .field("drones", &self.drones.len())
            .finish()
    }
}

impl GlobalPlanner {
    /// Builds the tasks of all five strategies for the briefing's area. The drones of the
    /// briefing start online at home with full batteries; allocation starts with the first
    /// [`GlobalPlanner::handle`] call (normally `BeliefChanged` with the Eq. 1 prior).
    pub fn new(
        map: SearchMap,
        briefing: &MissionBriefing,
        rings: RingDistances,
        cfg: PlannerConfig,
    ) -> Result<GlobalPlanner, PlannerError> {
        cfg.validate()?;
        rings
            .check()
            .map_err(|e| PlannerError::Briefing(e.to_string()))?;
        if !briefing.lkp.is_valid() {
            return Err(PlannerError::Briefing("lkp: not a WGS84 position".into()));
        }
        let plane = Plane::new(briefing.lkp.latlon());
        let lkp = [0.0, 0.0];
        let fence = match &briefing.geofence {
            Some(g) => {
                g.check()
                    .map_err(|e| PlannerError::Briefing(format!("geofence: {e}")))?;
                plane.polygon(&g.exterior)
            }
            None => {
                let r = rings.p95_m;
                Polygon::new(
                    LineString::from(vec![
                        Coord { x: -r, y: -r },
                        Coord { x: r, y: -r },
                        Coord { x: r, y: r },
                        Coord { x: -r, y: r },
                    ]),
                    vec![],
                )
            }
        };
        if !fence.contains(&geo::Point::new(0.0, 0.0)) {
            return Err(PlannerError::Briefing("lkp: outside the geofence".into()));
        }
        let fence = inset(fence, cfg.fence_inset_m);
        let lkp_elevation_m = map
            .elevation_at(briefing.lkp.latlon())
            .or((briefing.lkp.alt_amsl_m != 0.0).then_some(briefing.lkp.alt_amsl_m));
        let b = Builder {
            plane: &plane,
            map: &map,
            fence: &fence,
            lkp,
            lkp_elevation_m,
            rings,
            cfg: &cfg,
            spacing_m: cfg.spacing_m(),
        };
        let mut candidates = Vec::new();
        for mut set in [
            b.trail(),
            b.shelter(),
            b.waterways(),
            b.contour(),
            b.region(),
        ] {
            let total: f64 = set.iter().map(|c| c.weight).sum();
            if total > 0.0 {
                set.iter_mut().for_each(|c| c.weight /= total);
            }
            candidates.extend(set);
        }
        let home = plane.xy(briefing.home.latlon());
        let mut p = GlobalPlanner {
            plane,
            home,
            belief: StrategyDistribution::uniform(),
            tasks: Vec::new(),
            drones: briefing
                .drones
                .iter()
                .map(|d| Drone {
                    id: d.clone(),
                    online: true,
                    xy: home,
                    battery_pct: 100.0,
                    task: None,
                    returning: false,
                })
                .collect(),
            next_id: 0,
            assignments: VecDeque::new(),
            cancellations: VecDeque::new(),
            clues: Vec::new(),
            now: MissionTime::ZERO,
            cfg,
        };
        for c in candidates {
            p.push(c, 1, true, None, false, Phase::Pending);
        }
        tracing::info!(
            tasks = p.tasks.len(),
            spacing_m = p.cfg.spacing_m(),
            "global planner: tasks built"
        );
        Ok(p)
    }

    fn push(
        &mut self,
        c: Candidate,
        priority: u8,
        planned: bool,
        preferred: Option<DroneId>,
        preempt: bool,
        phase: Phase,
    ) -> usize {
        self.next_id += 1;
        let id = TaskId::new(format!("gp{}", self.next_id))
            .unwrap_or_else(|_| TaskId::from_counter(self.next_id));
        let anchor = anchor_of(&self.plane, &c);
        self.tasks.push(Task {
            id,
            anchor,
            c,
            priority,
            planned,
            preferred,
            preempt,
            phase,
            progress: 0.0,
            attempts: 0,
            resumed: false,
            travel: 1.0,
        });
        self.tasks.len() - 1
    }

    /// Every drone starts offline: nobody gets a task until its `DroneOnline`. Before the
    /// first input only (nothing is allocated, nothing is requeued).
    pub fn start_with_drones_unheard(&mut self) {
        for d in &mut self.drones {
            d.online = false;
        }
    }

    /// Feeds one input at `now`; assignments and cancellations queue up for polling.
    pub fn handle(&mut self, input: PlannerInput, now: MissionTime) {
        self.now = now;
        match input {
            PlannerInput::BeliefChanged(b) => {
                if let Some(n) = b.normalized() {
                    self.belief = n;
                    if !self.clues.is_empty() {
                        self.reweigh_for_travel();
                    }
                    self.rebalance();
                }
            }
            PlannerInput::TaskStatus(s) => self.on_status(s),
            PlannerInput::DroneOnline(id) => {
                if let Some(d) = self.drone_mut(&id) {
                    d.online = true;
                }
            }
            PlannerInput::DroneOffline(id) => self.on_lost(&id),
            PlannerInput::DroneTelemetry {
                drone,
                position,
                battery_pct,
            } => {
                let xy = self.plane.xy(position.latlon());
                if let Some(d) = self.drone_mut(&drone) {
                    d.xy = xy;
                    if battery_pct.is_finite() {
                        // A fresh battery after landing ends the return home.
                        if d.returning && d.task.is_none() && battery_pct >= 90.0 {
                            d.returning = false;
                        }
                        d.battery_pct = battery_pct.clamp(0.0, 100.0);
                    }
                }
            }
            PlannerInput::ApprovedTasks(list) => {
                for t in list {
                    self.external(t, Phase::Pending);
                }
            }
            PlannerInput::PendingApproval { approval, tasks } => {
                for t in tasks {
                    self.external(t, Phase::Awaiting(approval.clone()));
                }
            }
            PlannerInput::ApprovalResolved { approval, approved } => {
                for t in &mut self.tasks {
                    if t.phase == Phase::Awaiting(approval.clone()) {
                        t.phase = if approved {
                            Phase::Pending
                        } else {
                            Phase::Dropped
                        };
                    }
                }
            }
            PlannerInput::ClueAt {
                at,
                strength,
                label,
            } => {
                if !(strength.is_finite() && strength > 0.0) {
                    return self.allocate();
                }
                let (xy, strength) = (self.plane.xy(at), strength.min(1.0));
                // The same object seen again (by another drone, or on another pass) is one
                // clue: counting it twice would count its evidence twice.
                let changed = match self.clues.iter_mut().find(|c| dist(c.xy, xy) < SAME_CLUE_M) {
                    Some(c) if strength > c.strength => {
                        c.strength = strength;
                        true
                    }
                    Some(_) => false,
                    None => {
                        self.clues.push(TravelClue {
                            xy,
                            strength,
                            label,
                        });
                        true
                    }
                };
                if changed {
                    self.reweigh_for_travel();
                    self.rebalance();
                    self.refocus();
                }
            }
            PlannerInput::Tick => {}
        }
        self.allocate();
    }

    fn external(&mut self, t: TaskAssignment, phase: Phase) {
        let start = match &t.kind {
            TaskKind::Orbit { center, .. } => self.plane.xy(*center),
            TaskKind::FollowLine { line, .. } => {
                line.first().map(|p| self.plane.xy(*p)).unwrap_or(self.home)
            }
            TaskKind::WaypointPath { waypoints, .. } => waypoints
                .first()
                .map(|p| self.plane.xy(p.latlon()))
                .unwrap_or(self.home),
            TaskKind::AreaSweep { area, .. } => area
                .exterior
                .first()
                .map(|p| self.plane.xy(*p))
                .unwrap_or(self.home),
            TaskKind::Hold { .. } | TaskKind::ReturnHome => self.home,
        };
        let c = Candidate {
            strategy: t.strategy.unwrap_or(Strategy::Region),
            kind: t.kind.clone(),
            weight: 0.0,
            area_m2: 0.0,
            length_m: estimate_length(&t.kind, &self.plane),
            start,
            rationale: t.rationale.clone(),
        };
        let preferred = Some(t.drone.clone());
        let i = self.push(c, t.priority.max(1), false, preferred, t.preempt, phase);
        // Keep the caller's id so its approvals and logs refer to the same task.
        if !self.tasks.iter().any(|o| o.id == t.task) {
            self.tasks[i].id = t.task;
        }
    }

    /// Puts task `i` back in the queue (its next flight marked as resumed) and tells `drone`
    /// to stop flying it.
    fn requeue(&mut self, i: usize, drone: DroneId, reason: String) {
        let t = &mut self.tasks[i];
        t.phase = Phase::Pending;
        t.resumed = true;
        self.cancellations.push_back(Cancellation {
            task: t.id.clone(),
            drone,
            reason,
        });
    }

    fn drone_mut(&mut self, id: &DroneId) -> Option<&mut Drone> {
        self.drones.iter_mut().find(|d| &d.id == id)
    }

    fn on_status(&mut self, s: TaskStatus) {
        let Some(i) = self.tasks.iter().position(|t| t.id == s.task) else {
            tracing::warn!(task = %s.task, "status for an unknown task");
            return;
        };
        if self.tasks[i].phase != Phase::Assigned(s.drone.clone()) {
            return; // stale: the task moved on
        }
        let t = &mut self.tasks[i];
        if s.progress.is_finite() {
            t.progress = t.progress.max(s.progress.clamp(0.0, 1.0));
        }
        let free = match s.state {
            TaskState::Accepted | TaskState::Active => false,
            TaskState::Completed => {
                t.progress = 1.0;
                t.phase = Phase::Completed;
                true
            }
            TaskState::Rejected { reason } => {
                tracing::warn!(task = %t.id, %reason, "task rejected; dropped");
                t.phase = Phase::Dropped;
                true
            }
            TaskState::Aborted { reason } => {
                t.attempts += 1;
                t.phase = if t.attempts >= self.cfg.max_attempts {
                    Phase::Dropped
                } else {
                    Phase::Pending
                };
                t.resumed = true;
                tracing::info!(task = %t.id, %reason, attempts = t.attempts, "task aborted");
                true
            }
        };
        if free && let Some(d) = self.drone_mut(&s.drone) {
            d.task = None;
        }
    }

    fn on_lost(&mut self, id: &DroneId) {
        let Some(d) = self.drone_mut(id) else { return };
        d.online = false;
        let task = d.task.take();
        if let Some(i) = task {
            let reason = format!("drone {id} lost; task requeued for reassignment");
            self.requeue(i, id.clone(), reason);
        }
    }

    fn quotas(&self) -> [usize; 5] {
        let n = self
            .drones
            .iter()
            .filter(|d| d.online && !d.returning)
            .count();
        let open = |s: Strategy| {
            self.tasks.iter().any(|t| {
                t.c.strategy == s && matches!(t.phase, Phase::Pending | Phase::Assigned(_))
            })
        };
        // A strategy's share is its belief times how much of its probability the clues leave
        // it (1 without clues: each strategy's task weights sum to 1).
        let mut mass = [0.0; 5];
        let mut weight = [0.0; 5];
        for t in self.tasks.iter().filter(|t| t.planned) {
            mass[t.c.strategy.index()] += t.c.weight * t.travel;
            weight[t.c.strategy.index()] += t.c.weight;
        }
        let mut share: Vec<f64> = Strategy::ALL
            .iter()
            .map(|s| {
                let i = s.index();
                let left = if weight[i] > 0.0 {
                    mass[i] / weight[i]
                } else {
                    1.0
                };
                if open(*s) {
                    self.belief.get(*s) * left
                } else {
                    0.0
                }
            })
            .collect();
        let total: f64 = share.iter().sum();
        if total <= 0.0 {
            return [0; 5];
        }
        share.iter_mut().for_each(|v| *v = *v / total * n as f64);
        let mut q: Vec<usize> = share.iter().map(|v| v.floor() as usize).collect();
        let mut rest: Vec<(usize, f64)> = share
            .iter()
            .enumerate()
            .map(|(i, v)| (i, v - v.floor()))
            .collect();
        rest.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        let mut left = n - q.iter().sum::<usize>();
        for (i, _) in rest {
            if left == 0 {
                break;
            }
            q[i] += 1;
            left -= 1;
        }
        [q[0], q[1], q[2], q[3], q[4]]
    }

    fn busy(&self) -> [usize; 5] {
        let mut b = [0; 5];
        for d in &self.drones {
            if let (true, Some(i)) = (d.online, d.task)
                && self.tasks[i].planned
            {
                b[self.tasks[i].c.strategy.index()] += 1;
            }
        }
        b
    }

    /// Moves drones from strategies above their quota to strategies below it.
    fn rebalance(&mut self) {
        let q = self.quotas();
        loop {
            let b = self.busy();
            let over = (0..5).filter(|&s| b[s] > q[s]).max_by_key(|&s| b[s] - q[s]);
            let under = (0..5).any(|s| b[s] < q[s] && self.has_pending(Strategy::ALL[s]));
            let (Some(s_over), true) = (over, under) else {
                break;
            };
            // The drone on that strategy with the least progress yields.
            let victim = self
                .drones
                .iter()
                .enumerate()
                .filter(|(_, d)| {
                    d.online
                        && d.task.is_some_and(|i| {
                            self.tasks[i].planned && self.tasks[i].c.strategy.index() == s_over
                        })
                })
                .min_by(|a, b| {
                    let pa = a.1.task.map(|i| self.tasks[i].progress).unwrap_or(0.0);
                    let pb = b.1.task.map(|i| self.tasks[i].progress).unwrap_or(0.0);
                    pa.total_cmp(&pb)
                })
                .map(|(k, _)| k);
            let Some(k) = victim else { break };
            let Some((next, _)) = self.best_task(k, &q, true, 0.0) else {
                break;
            };
            if self.tasks[next].c.strategy.index() == s_over {
                break;
            }
            let Some(i) = self.drones[k].task.take() else {
                break;
            };
            let reason = format!(
                "belief moved away from {}; drone reassigned",
                self.tasks[i].c.strategy
            );
            self.requeue(i, self.drones[k].id.clone(), reason);
            // Its next task preempts the current one.
            self.assign(k, next, true);
        }
    }

    fn has_pending(&self, s: Strategy) -> bool {
        self.tasks
            .iter()
            .any(|t| t.planned && t.c.strategy == s && t.phase == Phase::Pending)
    }

    /// Minutes the drone can still fly before its reserve.
    fn minutes_left(&self, d: &Drone) -> f64 {
        self.cfg.endurance_min * (d.battery_pct - self.cfg.battery_reserve_pct).max(0.0) / 100.0
    }

    fn minutes(&self, metres: f64) -> f64 {
        metres / self.cfg.speed_m_s / 60.0
    }

    fn end_of(&self, t: &Task) -> Xy {
        match &t.c.kind {
            TaskKind::FollowLine { line, .. } => {
                line.last().map(|p| self.plane.xy(*p)).unwrap_or(t.c.start)
            }
            _ => t.c.start,
        }
    }

    /// The bid of drone `d` for task `t`: value per minute, or None when infeasible.
    fn bid(&self, d: &Drone, t: &Task) -> Option<f64> {
        let transit = dist(d.xy, t.c.start);
        let back = dist(self.end_of(t), self.home);
        let need = self.minutes(transit + t.c.length_m + back);
        if need > self.minutes_left(d) {
            return None;
        }
        let value = if t.planned {
            self.belief.get(t.c.strategy) * t.c.weight
        } else {
            1.0
        };
        let resumed = if t.resumed { 2.0 } else { 1.0 };
        Some(
            value * resumed * t.travel / (self.minutes(transit) + self.minutes(t.c.length_m) + 0.5),
        )
    }

    /// Recomputes every strategy task's direction-of-travel factor from all relevant clues so
    /// far, against the current belief.
    fn reweigh_for_travel(&mut self) {
        let planned: Vec<usize> = (0..self.tasks.len())
            .filter(|&i| self.tasks[i].planned)
            .collect();
        let anchors: Vec<Xy> = planned.iter().map(|&i| self.tasks[i].anchor).collect();
        let prior: Vec<f64> = planned
            .iter()
            .map(|&i| self.belief.get(self.tasks[i].c.strategy) * self.tasks[i].c.weight)
            .collect();
        let clues: Vec<(Xy, f64)> = self.clues.iter().map(|c| (c.xy, c.strength)).collect();
        let f = travel::factors(&anchors, &prior, &clues);
        for (&i, fi) in planned.iter().zip(f) {
            self.tasks[i].travel = fi;
        }
    }

    /// After a clue: a drone on a strategy task the clue made unlikely, not yet half flown,
    /// takes the best task beyond the clue instead (a drone keeps its task otherwise, since
    /// reshuffling costs transit).
    fn refocus(&mut self) {
        let q = self.quotas();
        for k in 0..self.drones.len() {
            let d = &self.drones[k];
            let Some(i) = d.task else { continue };
            let t = &self.tasks[i];
            if !d.online
                || d.returning
                || !t.planned
                || t.progress >= 0.5
                || t.travel >= REFOCUS_BELOW
            {
                continue;
            }
            let Some((j, _)) = self.best_task(k, &q, true, REFOCUS_TO) else {
                continue;
            };
            let drone = self.drones[k].id.clone();
            self.drones[k].task = None;
            let reason = format!(
                "a relevant clue makes this task x{:.2} as likely; drone sent beyond the clue",
                self.tasks[i].travel
            );
            self.requeue(i, drone, reason);
            self.assign(k, j, true);
        }
    }

    /// Drone `k`'s best task: the highest bid among pending strategy tasks, restricted to
    /// strategies below quota when `restrict` and any such strategy has tasks.
    /// Only tasks whose direction-of-travel factor is at least `min_travel` are bid on.
    fn best_task(
        &self,
        k: usize,
        q: &[usize; 5],
        restrict: bool,
        min_travel: f64,
    ) -> Option<(usize, f64)> {
        let b = self.busy();
        let any_under = (0..5).any(|s| b[s] < q[s] && self.has_pending(Strategy::ALL[s]));
        let d = &self.drones[k];
        let mut best: Option<(usize, f64)> = None;
        for (i, t) in self.tasks.iter().enumerate() {
            if t.phase != Phase::Pending
                || !t.planned
                || self.belief.get(t.c.strategy) <= 0.0
                || t.travel < min_travel
            {
                continue;
            }
            if restrict && any_under && b[t.c.strategy.index()] >= q[t.c.strategy.index()] {
                continue;
            }
            if let Some(v) = self.bid(d, t)
                && best.is_none_or(|(_, bv)| v > bv)
            {
                best = Some((i, v));
            }
        }
        best
    }

    fn assign(&mut self, k: usize, i: usize, preempt: bool) {
        let drone = self.drones[k].id.clone();
        self.drones[k].task = Some(i);
        let t = &mut self.tasks[i];
        t.phase = Phase::Assigned(drone.clone());
        t.resumed = false;
        let mut rationale = t.c.rationale.clone();
        let t = &self.tasks[i];
        if t.planned && (t.travel - 1.0).abs() > 0.05 {
            let shown_by: Vec<&str> = self.clues.iter().map(|c| c.label.as_str()).collect();
            rationale.push_str(&format!(
                "; weighted x{:.1} for the direction of travel shown by {}",
                t.travel,
                shown_by.join(", ")
            ));
        }
        self.assignments.push_back(TaskAssignment {
            task: t.id.clone(),
            drone,
            kind: t.c.kind.clone(),
            priority: t.priority,
            strategy: Some(t.c.strategy),
            rationale,
            preempt: preempt || t.preempt,
        });
    }

    fn allocate(&mut self) {
        // External (reasoning-core) tasks first: to the preferred drone when it is online.
        for i in 0..self.tasks.len() {
            if self.tasks[i].planned || self.tasks[i].phase != Phase::Pending {
                continue;
            }
            let pref = self.tasks[i].preferred.clone();
            let k = pref
                .and_then(|p| {
                    self.drones
                        .iter()
                        .position(|d| d.id == p && d.online && !d.returning)
                })
                .filter(|&k| self.tasks[i].preempt || self.drones[k].task.is_none())
                .or_else(|| {
                    self.drones
                        .iter()
                        .position(|d| d.online && !d.returning && d.task.is_none())
                });
            let Some(k) = k else { continue };
            if let Some(old) = self.drones[k].task.take() {
                let drone = self.drones[k].id.clone();
                self.requeue(old, drone, "preempted by an approved task".into());
            }
            let preempt = self.tasks[i].preempt;
            self.assign(k, i, preempt);
        }
        // Then the auction among idle drones.
        let q = self.quotas();
        loop {
            let idle: Vec<usize> = (0..self.drones.len())
                .filter(|&k| {
                    self.drones[k].online
                        && !self.drones[k].returning
                        && self.drones[k].task.is_none()
                })
                .collect();
            if idle.is_empty() {
                break;
            }
            // Every idle drone bids; the highest bid wins this round. Quotas first; if no idle
            // drone can fly a task of an under-quota strategy, any strategy.
            let mut best: Option<(usize, usize, f64)> = None;
            for restrict in [true, false] {
                for &k in &idle {
                    if let Some((i, v)) = self.best_task(k, &q, restrict, 0.0)
                        && best.is_none_or(|(_, _, bv)| v > bv)
                    {
                        best = Some((k, i, v));
                    }
                }
                if best.is_some() {
                    break;
                }
            }
            match best {
                Some((k, i, _)) => self.assign(k, i, false),
                None => {
                    // Nothing the idle drones can fly: low batteries go home.
                    for k in idle {
                        let d = &self.drones[k];
                        let has_work = self.tasks.iter().any(|t| {
                            t.planned
                                && t.phase == Phase::Pending
                                && self.belief.get(t.c.strategy) > 0.0
                        });
                        if has_work && !d.returning {
                            let id = d.id.clone();
                            self.drones[k].returning = true;
                            self.next_id += 1;
                            self.assignments.push_back(TaskAssignment {
                                task: TaskId::from_counter(self.next_id),
                                drone: id,
                                kind: TaskKind::ReturnHome,
                                priority: 0,
                                strategy: None,
                                rationale:
                                    "battery too low for any remaining task with the reserve kept"
                                        .into(),
                                preempt: false,
                            });
                        }
                    }
                    break;
                }
            }
        }
    }

    /// The next assignment to send, if any.
    pub fn poll_assignment(&mut self) -> Option<TaskAssignment> {
        self.assignments.pop_front()
    }

    /// The next task taken from a drone, if any.
    pub fn poll_cancellation(&mut self) -> Option<Cancellation> {
        self.cancellations.pop_front()
    }

    /// Coverage per strategy over the planner's own strategy tasks.
    pub fn coverage(&self) -> CoverageReport {
        let (mut covered, mut area) = ([0.0; 5], [0.0; 5]);
        for t in self.tasks.iter().filter(|t| t.planned) {
            let s = t.c.strategy.index();
            area[s] += t.c.area_m2;
            covered[s] += t.c.area_m2 * t.progress;
        }
        let frac: [f64; 5] = std::array::from_fn(|s| {
            if area[s] > 0.0 {
                covered[s] / area[s]
            } else {
                0.0
            }
        });
        CoverageReport {
            per_strategy: StrategyDistribution::from_array(frac),
            pod: StrategyDistribution::from_array(frac.map(|f| f * self.cfg.target_pod)),
            area_m2: StrategyDistribution::from_array(area),
        }
    }

    /// Tasks not flying yet: pending, deferred (strategy without drones) and awaiting a human.
    pub fn queue(&self) -> Vec<QueuedTask> {
        let q = self.quotas();
        self.tasks
            .iter()
            .filter_map(|t| {
                let state = match &t.phase {
                    Phase::Pending if t.planned && q[t.c.strategy.index()] == 0 => {
                        QueueState::Deferred
                    }
                    Phase::Pending => QueueState::Pending,
                    Phase::Awaiting(a) => QueueState::AwaitingHuman(a.clone()),
                    _ => return None,
                };
                Some(QueuedTask {
                    task: t.id.clone(),
                    strategy: Some(t.c.strategy),
                    state,
                    rationale: t.c.rationale.clone(),
                })
            })
            .collect()
    }

    /// All tasks the planner built for a strategy (any phase), as they would be assigned.
    pub fn strategy_tasks(&self, s: Strategy) -> Vec<TaskKind> {
        self.tasks
            .iter()
            .filter(|t| t.planned && t.c.strategy == s)
            .map(|t| t.c.kind.clone())
            .collect()
    }

    /// Every task with its geometry and phase (the operator's map).
    pub fn tasks(&self) -> Vec<TaskView> {
        let q = self.quotas();
        self.tasks
            .iter()
            .map(|t| {
                let (phase, drone, approval) = match &t.phase {
                    Phase::Pending if t.planned && q[t.c.strategy.index()] == 0 => {
                        ("deferred", None, None)
                    }
                    Phase::Pending => ("pending", None, None),
                    Phase::Awaiting(a) => ("awaiting_human", None, Some(a.clone())),
                    Phase::Assigned(d) => ("assigned", Some(d.clone()), None),
                    Phase::Completed => ("completed", None, None),
                    Phase::Dropped => ("dropped", None, None),
                };
                TaskView {
                    task: t.id.clone(),
                    strategy: t.c.strategy,
                    kind: t.c.kind.clone(),
                    phase,
                    drone,
                    approval,
                    progress: t.progress,
                    planned: t.planned,
                    rationale: t.c.rationale.clone(),
                }
            })
            .collect()
    }

    /// The operator sends a queued (pending or deferred) task to a chosen drone now; the
    /// drone's current task, if any, goes back to the queue. The assignment is preemptive.
    pub fn dispatch(
        &mut self,
        task: &TaskId,
        drone: &DroneId,
        now: MissionTime,
    ) -> Result<TaskAssignment, PlannerError> {
        self.now = now;
        let i = self
            .tasks
            .iter()
            .position(|t| &t.id == task)
            .ok_or_else(|| PlannerError::Dispatch(format!("no task {task}")))?;
        if self.tasks[i].phase != Phase::Pending {
            return Err(PlannerError::Dispatch(format!(
                "task {task} is not queued ({:?})",
                self.tasks[i].phase
            )));
        }
        let k = self
            .drones
            .iter()
            .position(|d| &d.id == drone)
            .ok_or_else(|| PlannerError::Dispatch(format!("no drone {drone}")))?;
        if !self.drones[k].online {
            return Err(PlannerError::Dispatch(format!(
                "drone {drone} is offline or recalled"
            )));
        }
        if let Some(old) = self.drones[k].task.take() {
            let reason = format!("operator dispatched {task} to {drone}");
            self.requeue(old, drone.clone(), reason);
        }
        self.drones[k].returning = false;
        self.assign(k, i, true);
        self.assignments
            .back()
            .cloned()
            .ok_or_else(|| PlannerError::Dispatch("assignment not queued".into()))
    }

    /// The task a drone is flying, if any.
    pub fn current_task(&self, drone: &DroneId) -> Option<&TaskId> {
        self.drones
            .iter()
            .find(|d| &d.id == drone)
            .and_then(|d| d.task)
            .map(|i| &self.tasks[i].id)
    }

    /// Current belief the allocation uses.
    pub fn belief(&self) -> &StrategyDistribution {
        &self.belief
    }

    /// Lawnmower spacing in use, metres.
    pub fn spacing_m(&self) -> f64 {
        self.cfg.spacing_m()
    }
}

fn estimate_length(k: &TaskKind, plane: &Plane) -> f64 {
    match k {
        TaskKind::FollowLine {
            line, offsets_m, ..
        } => tasks::length(&plane.line(line)) * offsets_m.len().max(1) as f64,
        TaskKind::WaypointPath { waypoints, .. } => {
            let l: Vec<_> = waypoints.iter().map(|p| p.latlon()).collect();
            tasks::length(&plane.line(&l))
        }
        TaskKind::Orbit {
            radius_m, turns, ..
        } => std::f64::consts::TAU * radius_m * turns,
        TaskKind::AreaSweep { area, pattern, .. } => {
            use geo::Area;
            let a = plane.polygon(&area.exterior).unsigned_area();
            let s = match pattern {
                cairn_proto::SweepPattern::Lawnmower { spacing_m, .. }
                | cairn_proto::SweepPattern::ExpandingSquare { spacing_m } => *spacing_m,
            };
            a / s.max(1.0)
        }
        TaskKind::Hold { duration_s } => duration_s.unwrap_or(60.0) * 2.0,
        TaskKind::ReturnHome => 0.0,
    }
}

/// `fence` shrunk by `by_m` (its piece with the LKP, the origin); the fence itself when the
/// inset leaves nothing around the LKP.
fn inset(fence: Polygon<f64>, by_m: f64) -> Polygon<f64> {
    use geo::Buffer;
    if by_m <= 0.0 {
        return fence;
    }
    let lkp = geo::Point::new(0.0, 0.0);
    fence
        .buffer(-by_m)
        .0
        .into_iter()
        .find(|p| p.contains(&lkp))
        .unwrap_or(fence)
}
