//! The GCS mission service core (issue 6): the join of the belief, the clue pipeline, the
//! guardrails' decisions and the Global Planner, with the operator's approvals queue.
//!
//! Sans-IO: [`MissionControl::handle`] takes one decoded [`Envelope`] from a drone with the
//! current mission time, [`MissionControl::tick`] advances time (unattended approvals,
//! allocation; what is time-driven is one timer table, [`MissionTimer`], whose earliest
//! deadline is [`MissionControl::poll_timeout`]), [`MissionControl::decide`] takes an
//! operator's decision, and
//! [`MissionControl::poll_outgoing`] drains the `(topic, Envelope)` pairs to publish. The
//! shell (MQTT, HTTP) only moves bytes.
//!
//! Flow per clue (paper Sec. 3, stages 2-10): pipeline assessment → guardrail decision →
//! Act / ActAndNotify apply the belief update at once and hand the plan's tasks to the
//! planner; AskHuman / Queue open an approval whose tasks wait in the planner's queue until
//! the operator (or the unattended policy) decides. Every belief change re-plans; task
//! completion feeds coverage as negative evidence (Sec. 2.2) back into the belief.
//!
//! Here: the core's state, its inputs' entry points (`handle`, `tick`), the belief's
//! re-planning and the outbox. Beside it: `input` (every input as one value),
//! `clues` (a clue's pipeline job and its decision), `approvals`, `operator` (actions beyond
//! approvals), `fleet` (drones online, lost, landed, the recall) and [`narrative`] (the
//! timeline in words).

mod approvals;
mod clues;
mod fleet;
mod input;
pub mod narrative;
mod operator;
#[cfg(test)]
mod tests;

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use cairn_proto::topics::{self, Channel};
use cairn_proto::window::TimeWindow;
use cairn_proto::{
    Ack, Alert, ApprovalId, ApprovalRequest, ApprovalSubject, ClueId, ClueReport, DroneId,
    Envelope, GeoPolygon, LatLon, Message, MessageId, MissionCommand, MissionTime, NodeId,
    OperatorDecision, Severity, Strategy, StrategyDistribution, SweepPattern, TaskAssignment,
    TaskId, TaskKind, TaskState, Telemetry, Verdict,
};
use serde::{Deserialize, Serialize};

pub use input::{MissionInput, StampedInput};

use crate::belief::{Belief, BeliefModel, CoverageOutcome};
use crate::context::MissionContext;
use crate::guardrails::DecisionKind;
use crate::pipeline::job::{ClueJob, ModelAnswer, ModelCall, Step};
use crate::pipeline::types::{PlannedTask, TaskAction};
use crate::pipeline::{AssessInput, Assessment, DroneState, Pipeline};
use crate::planner::{GlobalPlanner, PlannerInput};

/// How approvals are answered when nobody is at the console.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "policy", rename_all = "snake_case", deny_unknown_fields)]
pub enum UnattendedPolicy {
    /// Approve a pending request `after_s` seconds of mission time after it was raised, in
    /// [0, 86400].
    ApproveAfter { after_s: f64 },
    /// Never decide for the human: requests wait until [`MissionControl::decide`].
    AlwaysWait,
}

/// Mission service settings (TOML section `[mission]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MissionConfig {
    /// What answers approvals in unattended runs.
    pub unattended: UnattendedPolicy,
    /// Operator name recorded for decisions the unattended policy makes.
    pub unattended_operator: String,
    /// Seconds between coverage checks (negative evidence into the belief).
    pub coverage_interval_s: f64,
    /// A drone silent this long (no telemetry or status) is treated as lost, seconds.
    pub drone_timeout_s: f64,
    /// Track spacing for sweeps the pipeline plans, metres.
    pub sweep_spacing_m: f64,
    /// Orbit radius for inspections, metres.
    pub inspect_radius_m: f64,
    /// Mission seconds a recalled drone has to land after the search ends; one still out
    /// after that is reported overdue (timeline, WARN log), once.
    pub recall_timeout_s: f64,
    /// Drones start offline and get tasks once they are first heard (a presence or a
    /// telemetry message), as in the field where the GCS may start before the swarm.
    /// Off: every briefed drone is taken as online at the start (the swarm was up first).
    pub await_presence: bool,
    /// The receiver's time window: a drone envelope stamped further than this behind that
    /// drone's clock (learnt from its envelopes; the clocks need not agree) is refused as
    /// stale or replayed, mission seconds in [1, 86400] (`cairn_proto::window`).
    pub stale_after_s: f64,
    /// Ablation (benchmark `cairn-no-clues`), off by default: clue reports are received,
    /// assessed and logged, but never move the belief (no Eq. 2 update), the active strategy
    /// or the plan; a clue that is not a sighting of the person is dropped after its
    /// assessment (no tasks, no approval). A sighting of the person still sends its inspect
    /// tasks and asks the operator to confirm the find, so a find still ends the search.
    /// Negative evidence from coverage is not affected.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub ablate_clue_updates: bool,
    /// Ablation (benchmark `cairn-no-negative`), off by default: coverage is never fed into
    /// the belief as negative evidence (Sec. 2.2); the planner still tracks what was swept.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub ablate_negative_evidence: bool,
}

impl Default for MissionConfig {
    fn default() -> Self {
        MissionConfig {
            unattended: UnattendedPolicy::ApproveAfter { after_s: 30.0 },
            unattended_operator: "unattended-policy".into(),
            coverage_interval_s: 10.0,
            drone_timeout_s: 30.0,
            sweep_spacing_m: 40.0,
            inspect_radius_m: 20.0,
            recall_timeout_s: 900.0,
            await_presence: false,
            stale_after_s: cairn_proto::window::DEFAULT_WINDOW.as_secs_f64(),
            ablate_clue_updates: false,
            ablate_negative_evidence: false,
        }
    }
}

/// Mission service errors.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MissionError {
    #[error("invalid configuration: {0}")]
    Config(String),
    /// Building the belief, pipeline or planner failed.
    #[error("mission setup: {0}")]
    Setup(String),
    #[error("unknown approval {0}")]
    UnknownApproval(ApprovalId),
    /// An operator action that cannot be carried out; the text says why.
    #[error("refused: {0}")]
    Refused(String),
}

impl MissionConfig {
    /// Checks every field; the error names it.
    pub fn validate(&self) -> Result<(), MissionError> {
        let pos = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(MissionError::Config(format!(
                    "mission.{name}: {v} must be > 0"
                )))
            }
        };
        // At most a day (issue 18: 1e300 passed, and the approval deadline overflowed).
        if let UnattendedPolicy::ApproveAfter { after_s } = self.unattended {
            cairn_proto::time::check_range(after_s, 0.0, cairn_proto::time::MAX_PERIOD_S, "s")
                .map_err(|r| MissionError::Config(format!("mission.unattended.after_s: {r}")))?;
        }
        if self.unattended_operator.trim().is_empty() {
            return Err(MissionError::Config(
                "mission.unattended_operator: must not be empty".into(),
            ));
        }
        pos("coverage_interval_s", self.coverage_interval_s)?;
        pos("drone_timeout_s", self.drone_timeout_s)?;
        pos("sweep_spacing_m", self.sweep_spacing_m)?;
        pos("inspect_radius_m", self.inspect_radius_m)?;
        pos("recall_timeout_s", self.recall_timeout_s)?;
        cairn_proto::time::check_range(
            self.stale_after_s,
            1.0,
            cairn_proto::time::MAX_PERIOD_S,
            "s",
        )
        .map_err(|r| MissionError::Config(format!("mission.stale_after_s: {r}")))
    }
}

/// What a timeline entry records.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EventKind {
    MissionStarted,
    /// A clue reached the GCS (first copy only).
    ClueReceived {
        clue: ClueId,
        label: String,
        drone: DroneId,
    },
    /// A copy of a message already handled (re-sent by store-and-forward).
    Duplicate {
        message: MessageId,
    },
    /// Stage 7's decision for a clue.
    ClueDecision {
        clue: ClueId,
        label: String,
        decision: DecisionKind,
        relevance: cairn_proto::Level,
        strategy: Strategy,
    },
    ApprovalRequested {
        approval: ApprovalId,
        clue: Option<ClueId>,
    },
    ApprovalDecided {
        approval: ApprovalId,
        verdict: Verdict,
        operator: String,
    },
    BeliefUpdated {
        dominant: Strategy,
        entropy: f64,
        revision: u64,
    },
    TaskAssigned {
        task: TaskId,
        drone: DroneId,
        strategy: Option<Strategy>,
    },
    TaskFinished {
        task: TaskId,
        drone: DroneId,
        state: String,
    },
    TaskReassigned {
        task: TaskId,
        from: DroneId,
    },
    DroneOnline {
        drone: DroneId,
    },
    DroneLost {
        drone: DroneId,
    },
    /// After the search ended: a recalled drone reported itself on the ground.
    DroneLanded {
        drone: DroneId,
        /// Horizontal distance from the briefing's home, metres.
        from_home_m: f64,
    },
    /// After the search ended: a landed drone's agent went offline (a normal stop, not a loss).
    DroneStoodDown {
        drone: DroneId,
    },
    /// After the search ended: a drone has not landed within `mission.recall_timeout_s`.
    DroneOverdue {
        drone: DroneId,
    },
    /// The search is over (found, or called off); every drone is recalled home.
    SearchEnded {
        outcome: SearchOutcome,
    },
    DroneAlert {
        drone: DroneId,
        severity: Severity,
        text: String,
    },
    /// A person clue the guardrails accepted (or the operator confirmed).
    PersonFound {
        clue: ClueId,
        drone: DroneId,
    },
    /// An operator's action beyond approvals (console or HTTP API).
    OperatorAction {
        operator: String,
        action: OperatorAction,
    },
}

/// How a search ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SearchOutcome {
    /// The operator confirmed a find.
    Found,
    /// Called off (time limit, operator) without a find.
    CalledOff,
}

/// The swarm's state once the search ended: who is down at home, who was lost.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct RecallStatus {
    /// When the search ended (the recall went out).
    pub since: MissionTime,
    /// Drones that reported landing after the recall.
    pub landed: Vec<DroneId>,
    /// Drones marked lost (at any time) and not heard again.
    pub lost: Vec<DroneId>,
    /// Drones still airborne or unheard from since the recall.
    pub pending: Vec<DroneId>,
    /// Those of `pending` out longer than `mission.recall_timeout_s`.
    #[serde(default)]
    pub overdue: Vec<DroneId>,
}

impl RecallStatus {
    /// Every drone is down or accounted for as lost.
    pub fn complete(&self) -> bool {
        self.pending.is_empty()
    }
}

/// What an operator can do beyond deciding approvals (paper Sec. 4.1: the human on the loop).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "action", rename_all = "snake_case", deny_unknown_fields)]
pub enum OperatorAction {
    /// Eq. 2 with the operator's γ > 0 on one strategy.
    Boost {
        strategy: Strategy,
        gamma: f64,
    },
    /// Eq. 2 with γ = −`gamma`, 0 < `gamma` < 1, on one strategy.
    Reduce {
        strategy: Strategy,
        gamma: f64,
    },
    /// Eq. 1 again from the current evidence; clue, coverage and operator updates dropped.
    ResetBelief,
    /// Send a drone home now; the planner gives its task to another drone.
    Recall {
        drone: DroneId,
    },
    /// Give a recalled drone back to the planner.
    Release {
        drone: DroneId,
    },
    /// Every drone holds; new assignments wait until [`OperatorAction::Resume`].
    Pause,
    Resume,
    /// A queued (pending or deferred) task to a chosen drone, at once.
    Dispatch {
        task: TaskId,
        drone: DroneId,
    },
}

/// A drone as the operator sees it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DroneView {
    pub drone: DroneId,
    pub online: bool,
    /// Heard at least once (with `await_presence` a drone starts unheard, not lost).
    pub heard: bool,
    /// Recalled by an operator: the planner gives it no tasks.
    pub recalled: bool,
    pub battery_pct: f64,
    pub last_heard: MissionTime,
    /// The latest telemetry, if any arrived.
    pub telemetry: Option<Telemetry>,
    /// Positions flown, oldest first (thinned to one every few metres, bounded).
    pub track: Vec<LatLon>,
    /// The task the planner has it on.
    pub task: Option<TaskId>,
}

/// Track points kept per drone, and the spacing below which a new point is dropped.
const TRACK_POINTS: usize = 600;
const TRACK_SPACING_M: f64 = 10.0;

/// One entry of the mission timeline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TimelineEvent {
    pub at: MissionTime,
    #[serde(flatten)]
    pub kind: EventKind,
    /// Why, in words (guardrail rationale, planner rationale, policy).
    pub rationale: String,
}

/// An approval waiting for the operator.
#[derive(Debug, Clone, PartialEq)]
pub struct PendingApproval {
    pub request: ApprovalRequest,
    /// The assessment whose update and tasks wait on it.
    pub assessment: Option<Assessment>,
    /// The drone that asked, when the request came from a drone.
    pub from_drone: Option<DroneId>,
    pub tasks: Vec<TaskId>,
}

#[derive(Debug, Clone, Copy)]
struct DroneInfo {
    battery_pct: f64,
    last_heard: MissionTime,
    online: bool,
    /// Heard at least once (with `await_presence`, drones start unheard).
    ever_heard: bool,
}

/// Counters for reports and the benchmark.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct MissionCounts {
    pub messages: u64,
    pub duplicates: u64,
    /// Drone envelopes refused by the time window as stale or replayed.
    #[serde(default)]
    pub stale: u64,
    /// Drone envelopes stamped more than the window ahead of that drone's learnt clock:
    /// taken, and the clock followed (`cairn_proto::window::Observed::SteppedAhead`).
    #[serde(default)]
    pub clock_steps: u64,
    pub clues: u64,
    pub approvals: u64,
    /// Approvals answered by a person (through [`MissionControl::decide`]).
    pub human_decisions: u64,
    pub unattended_decisions: u64,
    pub tasks_assigned: u64,
}

/// Everything time-driven in the mission core, one table keyed by this enum (as the onboard
/// agent's `Timer`, after quinn-proto): [`MissionControl::next_deadline`] is the earliest
/// entry, [`MissionControl::poll_timeout`] its time, and [`MissionControl::tick`] (journaled
/// as [`MissionInput::Tick`]) does whatever is due. A tick before every deadline changes
/// nothing time-driven; the shells may tick on a fixed period (they do: every tick is
/// journaled, so a replay ticks at the same times). What moves each entry:
///
/// Not in the table, as nothing in the core waits on a time for them: the Global Planner
/// (it reads no clock; its allocation runs after every input, a tick's included), the model
/// calls' stage deadlines (wall-clock, kept by the shell's call runner; a call past its
/// deadline comes back as a [`MissionInput::ModelAnswer`] without an answer) and the
/// receiver's time window (checked on each envelope as it arrives).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MissionTimer {
    /// The earliest unattended decision: a pending approval's `deadline`
    /// (`requested_at + after_s` under [`UnattendedPolicy::ApproveAfter`], none under
    /// [`UnattendedPolicy::AlwaysWait`]), approved by the policy at that time. Moved by
    /// approvals raised (a clue the guardrails hold back, a sighting to confirm, a drone's
    /// request) and decided (by an operator, or by the timeout that approves it).
    Approval,
    /// The first online drone to be silent more than `drone_timeout_s`: marked lost, its
    /// task moves to another drone. Moved by every new message from a briefed drone (not a
    /// duplicate, not one the time window refuses), a drone coming online or being lost, and
    /// a restart ([`MissionInput::Resumed`]: the GCS's own downtime does not count).
    DroneSilence,
    /// Negative evidence from coverage into the belief, every `coverage_interval_s`; always
    /// set, so the table always has a deadline. Moved by the timeout that applies it and by
    /// each completed task (which applies it at once).
    Coverage,
    /// After the search ended, `return_home` again every 30 s to each drone still out.
    /// Moved by the search ending and by the timeout that sends it again.
    RecallResend,
    /// `recall_timeout_s` after the search ended, while a drone still out has not been
    /// reported overdue: each such drone is reported once. Moved by the search ending and by
    /// the drones still out changing (landings, losses, a lost drone heard again, the
    /// timeout that reports them).
    RecallOverdue,
}

/// How often the recall goes out again to drones still out ([`MissionTimer::RecallResend`]).
const RECALL_RESEND_S: f64 = 30.0;

/// Whether `after_s` seconds have passed from `from` at `now`: strictly more than `after_s`
/// when `strict`, at least `after_s` otherwise. The one test each timer's work and its
/// deadline share (seconds as `f64`, as the checks always were, so that ticks at the same
/// times decide the same).
fn elapsed(from: MissionTime, now: MissionTime, after_s: f64, strict: bool) -> bool {
    let d = secs(now) - secs(from);
    if strict { d > after_s } else { d >= after_s }
}

/// The first mission time (a whole millisecond) at which [`elapsed`] holds: `from + after_s`,
/// moved by the millisecond or two the `f64` arithmetic may put it off.
fn first_elapsed(from: MissionTime, after_s: f64, strict: bool) -> MissionTime {
    let mut t = from + cairn_proto::time::secs(after_s);
    let step = |t: MissionTime, up: bool| {
        let ms = t.as_millis();
        MissionTime::from_millis(if up {
            ms.saturating_add(1)
        } else {
            ms.saturating_sub(1)
        })
    };
    for _ in 0..4 {
        if elapsed(from, t, after_s, strict) {
            break;
        }
        t = step(t, true);
    }
    for _ in 0..4 {
        let earlier = step(t, false);
        if earlier < t && elapsed(from, earlier, after_s, strict) {
            t = earlier;
        } else {
            break;
        }
    }
    t
}

/// The GCS mission service core.
pub struct MissionControl {
    cfg: MissionConfig,
    ctx: MissionContext,
    pipeline: Pipeline,
    belief: Belief,
    planner: GlobalPlanner,
    active: Strategy,
    seen: BTreeSet<MessageId>,
    /// The receiver's time window over the drones' envelopes.
    window: TimeWindow,
    clues: BTreeMap<ClueId, ClueReport>,
    pending: BTreeMap<ApprovalId, PendingApproval>,
    drones: BTreeMap<DroneId, DroneInfo>,
    outgoing: VecDeque<(String, Envelope)>,
    timeline: Vec<TimelineEvent>,
    found: Option<ClueId>,
    counts: MissionCounts,
    next_message: u128,
    seq: u64,
    next_approval: u64,
    next_task: u64,
    last_coverage: MissionTime,
    last_belief_revision: Option<u64>,
    now: MissionTime,
    /// Stage 2-7 traces by clue (the console's clue inspector).
    assessments: BTreeMap<ClueId, Assessment>,
    /// Relevant clues whose direction of travel waits for the operator's approval (it goes
    /// to the planner with the approval, as the belief update does).
    travel_pending: BTreeMap<ClueId, PlannerInput>,
    telemetry: BTreeMap<DroneId, Telemetry>,
    tracks: BTreeMap<DroneId, VecDeque<LatLon>>,
    recalled: BTreeSet<DroneId>,
    paused: bool,
    /// Assignments planned while paused, sent on resume.
    held: Vec<TaskAssignment>,
    /// For an operator's belief reset (Eq. 1 again); set by [`MissionControl::embedded`].
    model: Option<BeliefModel>,
    /// When the search ended; afterwards the planner's output is not sent.
    ended: Option<MissionTime>,
    /// Drones that landed after the search ended.
    landed: BTreeSet<DroneId>,
    /// The last task assignment sent to each drone (re-sent after a restart).
    last_assignment: BTreeMap<DroneId, TaskAssignment>,
    /// Drones reported overdue after the recall.
    overdue: BTreeSet<DroneId>,
    /// When the recall last went out (it is sent again to drones still out).
    recall_sent: Option<MissionTime>,
    /// Clues whose stages wait on a model's answer (the mission goes on meanwhile).
    reasoning: BTreeMap<ClueId, ClueJob>,
    /// Model calls asked and not answered yet, by clue and call number.
    calls_out: BTreeMap<(ClueId, u32), ModelCall>,
    /// Calls not yet handed to the shell by [`MissionControl::take_model_calls`].
    calls_new: Vec<(ClueId, u32)>,
}

impl std::fmt::Debug for MissionControl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MissionControl")
            .field("mission", &self.ctx.briefing.mission)
            .field("counts", &self.counts)
            .finish_non_exhaustive()
    }
}

impl MissionControl {
    /// Starts the mission at `now`: the planner gets the initial belief and the first
    /// assignments queue up for polling.
    pub fn new(
        ctx: MissionContext,
        pipeline: Pipeline,
        belief: Belief,
        planner: GlobalPlanner,
        cfg: MissionConfig,
        now: MissionTime,
    ) -> Result<MissionControl, MissionError> {
        cfg.validate()?;
        ctx.validate()
            .map_err(|e| MissionError::Config(e.to_string()))?;
        let drones = ctx
            .briefing
            .drones
            .iter()
            .map(|d| {
                (
                    d.clone(),
                    DroneInfo {
                        battery_pct: 100.0,
                        last_heard: now,
                        online: !cfg.await_presence,
                        ever_heard: !cfg.await_presence,
                    },
                )
            })
            .collect();
        let window = TimeWindow::new(cairn_proto::time::secs(cfg.stale_after_s));
        let mut mc = MissionControl {
            active: belief.dominant(),
            cfg,
            ctx,
            pipeline,
            belief,
            planner,
            seen: BTreeSet::new(),
            window,
            clues: BTreeMap::new(),
            pending: BTreeMap::new(),
            drones,
            outgoing: VecDeque::new(),
            timeline: Vec::new(),
            found: None,
            counts: MissionCounts::default(),
            next_message: 0,
            seq: 0,
            next_approval: 0,
            next_task: 0,
            last_coverage: now,
            last_belief_revision: None,
            now,
            assessments: BTreeMap::new(),
            travel_pending: BTreeMap::new(),
            telemetry: BTreeMap::new(),
            tracks: BTreeMap::new(),
            recalled: BTreeSet::new(),
            paused: false,
            held: Vec::new(),
            model: None,
            ended: None,
            landed: BTreeSet::new(),
            last_assignment: BTreeMap::new(),
            overdue: BTreeSet::new(),
            recall_sent: None,
            reasoning: BTreeMap::new(),
            calls_out: BTreeMap::new(),
            calls_new: Vec::new(),
        };
        let rationale = format!(
            "briefing for {} ({}), {} drones; initial belief dominant {} (Eq. 1)",
            mc.ctx.briefing.mission,
            mc.ctx.briefing.subject.profile,
            mc.ctx.briefing.drones.len(),
            mc.active
        );
        mc.event(EventKind::MissionStarted, rationale);
        if mc.cfg.await_presence {
            // No drone has spoken yet: none gets a task before it does.
            mc.planner.start_with_drones_unheard();
        }
        let b = *mc.belief.distribution();
        mc.planner.handle(PlannerInput::BeliefChanged(b), now);
        mc.after_change();
        Ok(mc)
    }

    /// The embedded defaults: the built-in knowledge base, the deterministic reasoner, the
    /// embedded belief network with the briefing's evidence (Eq. 1), and the Global Planner
    /// over `map` with the profile's distance `rings`.
    pub fn embedded(
        ctx: MissionContext,
        map: crate::planner::SearchMap,
        rings: crate::planner::RingDistances,
        planner: crate::planner::PlannerConfig,
        cfg: MissionConfig,
        now: MissionTime,
    ) -> Result<MissionControl, MissionError> {
        let backend = std::sync::Arc::new(crate::pipeline::deterministic::Deterministic);
        Self::embedded_with(ctx, map, rings, planner, cfg, now, backend)
    }

    /// [`MissionControl::embedded`] with another reasoner: a model's calls are not made
    /// here but handed out by [`MissionControl::take_model_calls`], and their answers come
    /// back as [`MissionInput::ModelAnswer`].
    pub fn embedded_with(
        ctx: MissionContext,
        map: crate::planner::SearchMap,
        rings: crate::planner::RingDistances,
        planner: crate::planner::PlannerConfig,
        cfg: MissionConfig,
        now: MissionTime,
        backend: std::sync::Arc<dyn crate::reasoner::Reasoner>,
    ) -> Result<MissionControl, MissionError> {
        let setup = |e: String| MissionError::Setup(e);
        let kb = cairn_kb::KnowledgeBase::embedded().map_err(|e| setup(e.to_string()))?;
        let pipeline = Pipeline::with_shared(
            kb,
            backend,
            crate::pipeline::PipelineConfig {
                retriever: cairn_kb::RetrieverConfig::bm25_only(),
                ..crate::pipeline::PipelineConfig::default()
            },
        )
        .map_err(|e| setup(e.to_string()))?;
        let model = crate::belief::BeliefModel::embedded(crate::belief::BeliefConfig::default())
            .map_err(|e| setup(e.to_string()))?;
        let evidence = model.evidence(&ctx).map_err(|e| setup(e.to_string()))?;
        let belief = Belief::initial(&model, evidence, now).map_err(|e| setup(e.to_string()))?;
        let planner = GlobalPlanner::new(map, &ctx.briefing, rings, planner)
            .map_err(|e| setup(e.to_string()))?;
        let mut mc = MissionControl::new(ctx, pipeline, belief, planner, cfg, now)?;
        mc.set_belief_model(model);
        Ok(mc)
    }

    /// The network an operator's belief reset re-queries (Eq. 1).
    pub fn set_belief_model(&mut self, model: BeliefModel) {
        self.model = Some(model);
    }

    pub fn belief(&self) -> &Belief {
        &self.belief
    }
    pub fn planner(&self) -> &GlobalPlanner {
        &self.planner
    }
    pub fn context(&self) -> &MissionContext {
        &self.ctx
    }
    pub fn timeline(&self) -> &[TimelineEvent] {
        &self.timeline
    }
    /// The counters, as a copy.
    #[must_use]
    pub fn counts(&self) -> MissionCounts {
        self.counts
    }
    /// The strategy the swarm is executing (changes only through accepted decisions).
    pub fn active_strategy(&self) -> Strategy {
        self.active
    }
    /// Every distinct clue received, by id.
    pub fn clues(&self) -> &BTreeMap<ClueId, ClueReport> {
        &self.clues
    }
    /// The person clue that ended the search, if any.
    pub fn found(&self) -> Option<&ClueId> {
        self.found.as_ref()
    }

    /// The timeline as a markdown table (mission report): one sentence per event and why.
    pub fn timeline_markdown(&self) -> String {
        narrative::timeline_markdown(&self.timeline)
    }

    /// The next message to publish.
    #[must_use]
    pub fn poll_outgoing(&mut self) -> Option<(String, Envelope)> {
        self.outgoing.pop_front()
    }

    /// One message from a drone. Reliable messages are acknowledged every time they arrive
    /// (the drone re-sends until acked), but handled only the first time.
    pub fn handle(&mut self, env: Envelope, now: MissionTime) {
        self.now = self.now.max(now);
        let NodeId::Drone(drone) = env.sender.clone() else {
            return; // our own messages echoed by the broker
        };
        if !matches!(env.message, Message::Presence(_) | Message::Telemetry(_)) {
            self.send(
                Some(&drone),
                Channel::Acks,
                Message::Ack(Ack {
                    messages: vec![env.id],
                }),
            );
        }
        if !self.seen.insert(env.id) {
            self.counts.duplicates += 1;
            if matches!(env.message, Message::ClueReport(_)) {
                self.event(
                    EventKind::Duplicate { message: env.id },
                    format!("re-sent by {drone}; already handled"),
                );
            }
            return;
        }
        self.counts.messages += 1;
        if let Some(d) = self.drones.get_mut(&drone) {
            d.last_heard = self.now;
        }
        match env.message {
            Message::Telemetry(t) => {
                if let Some(d) = self.drones.get_mut(&drone) {
                    d.battery_pct = t.battery_pct;
                }
                if self.drones.contains_key(&drone) {
                    self.record_track(&drone, &t);
                    self.telemetry.insert(drone.clone(), t.clone());
                }
                self.mark_online(&drone);
                self.note_landing(&drone, &t);
                self.planner.handle(
                    PlannerInput::DroneTelemetry {
                        drone,
                        position: t.position,
                        battery_pct: t.battery_pct,
                    },
                    self.now,
                );
            }
            Message::ClueReport(c) => self.on_clue(c),
            Message::TaskStatus(s) => {
                let finished = match &s.state {
                    TaskState::Completed => Some("completed".to_string()),
                    TaskState::Rejected { reason } => Some(format!("rejected: {reason}")),
                    TaskState::Aborted { reason } => Some(format!("aborted: {reason}")),
                    _ => None,
                };
                if let Some(state) = finished {
                    self.event(
                        EventKind::TaskFinished {
                            task: s.task.clone(),
                            drone: s.drone.clone(),
                            state,
                        },
                        format!(
                            "{:.0} m flown, {:.0} m² imaged",
                            s.distance_flown_m, s.area_covered_m2
                        ),
                    );
                }
                let completed = s.state == TaskState::Completed;
                self.planner.handle(PlannerInput::TaskStatus(s), self.now);
                if completed {
                    self.apply_coverage();
                }
            }
            Message::Presence(p) => {
                if p.online {
                    self.mark_online(&p.drone);
                } else {
                    self.mark_lost(&p.drone, &p.reason);
                }
            }
            Message::Alert(a) => self.event(
                EventKind::DroneAlert {
                    drone,
                    severity: a.severity,
                    text: a.text.clone(),
                },
                a.source,
            ),
            Message::ApprovalRequest(r) => {
                self.counts.approvals += 1;
                let id = r.approval.clone();
                self.event(
                    EventKind::ApprovalRequested {
                        approval: id.clone(),
                        clue: r.clue.clone(),
                    },
                    format!("{drone} asks: {}", r.question),
                );
                self.pending.insert(
                    id,
                    PendingApproval {
                        request: ApprovalRequest {
                            requested_at: self.now,
                            deadline: self.deadline(self.now),
                            ..r
                        },
                        assessment: None,
                        from_drone: Some(drone),
                        tasks: Vec::new(),
                    },
                );
            }
            // GCS → drone kinds are not expected from drones.
            other => tracing::debug!(kind = other.kind(), %drone, "ignored message"),
        }
        self.after_change();
    }

    // ---- time ----

    /// The timer table: every [`MissionTimer`] and its deadline, if it has one now.
    #[must_use]
    pub fn deadlines(&self) -> [(MissionTimer, Option<MissionTime>); 5] {
        let timeout = self.cfg.drone_timeout_s;
        let approval = self
            .pending
            .values()
            .filter_map(|p| p.request.deadline)
            .min();
        let silence = self
            .drones
            .values()
            .filter(|d| d.online)
            .map(|d| first_elapsed(d.last_heard, timeout, true))
            .min();
        let resend = self
            .recall_sent
            .map(|sent| first_elapsed(sent, RECALL_RESEND_S, false));
        let overdue = self
            .ended
            .filter(|_| self.unreported_overdue())
            .map(|since| first_elapsed(since, self.cfg.recall_timeout_s, false));
        [
            (MissionTimer::Approval, approval),
            (MissionTimer::DroneSilence, silence),
            (MissionTimer::Coverage, Some(self.coverage_due())),
            (MissionTimer::RecallResend, resend),
            (MissionTimer::RecallOverdue, overdue),
        ]
    }

    /// The earliest deadline and whose it is ([`MissionTimer::Coverage`] always has one).
    #[must_use]
    pub fn next_deadline(&self) -> (MissionTimer, MissionTime) {
        self.deadlines()
            .into_iter()
            .filter_map(|(timer, at)| Some((timer, at?)))
            .min_by_key(|(_, at)| *at)
            .unwrap_or_else(|| (MissionTimer::Coverage, self.coverage_due()))
    }

    /// [`MissionTimer::Coverage`]'s deadline, which is always set.
    fn coverage_due(&self) -> MissionTime {
        first_elapsed(self.last_coverage, self.cfg.coverage_interval_s, false)
    }

    /// When to call [`Self::tick`] next: [`Self::next_deadline`]'s time.
    #[must_use]
    pub fn poll_timeout(&self) -> MissionTime {
        self.next_deadline().1
    }

    /// The timeout: advances time and does what the timer table has due (unattended
    /// approvals, silent drones, coverage, the recall's re-send and overdue report), then
    /// lets the planner allocate. The journal's and recording's `tick` input.
    pub fn tick(&mut self, now: MissionTime) {
        self.now = self.now.max(now);
        let due: Vec<ApprovalId> = self
            .pending
            .values()
            .filter(|p| p.request.deadline.is_some_and(|d| d <= self.now))
            .map(|p| p.request.approval.clone())
            .collect();
        for id in due {
            let decision = OperatorDecision {
                approval: id.clone(),
                verdict: Verdict::Approve,
                operator: self.cfg.unattended_operator.clone(),
                note: Some("unattended policy: approve after the deadline".into()),
                decided_at: self.now,
            };
            self.counts.unattended_decisions += 1;
            self.resolve(decision);
        }
        let timeout = self.cfg.drone_timeout_s;
        let silent: Vec<DroneId> = self
            .drones
            .iter()
            .filter(|(_, d)| d.online && elapsed(d.last_heard, self.now, timeout, true))
            .map(|(id, _)| id.clone())
            .collect();
        for d in silent {
            self.mark_lost(&d, &format!("silent for more than {timeout} s"));
        }
        if elapsed(
            self.last_coverage,
            self.now,
            self.cfg.coverage_interval_s,
            false,
        ) {
            self.apply_coverage();
        }
        self.resend_recall();
        self.report_overdue();
        self.planner.handle(PlannerInput::Tick, self.now);
        self.after_change();
    }

    fn mark_found(&mut self, clue: &ClueId) {
        if self.found.is_some() {
            return;
        }
        let drone = self
            .clues
            .get(clue)
            .map(|c| c.drone.clone())
            .or_else(|| self.ctx.briefing.drones.first().cloned());
        self.found = Some(clue.clone());
        if let Some(drone) = drone {
            self.event(
                EventKind::PersonFound {
                    clue: clue.clone(),
                    drone,
                },
                "a person clue was accepted".into(),
            );
        }
        self.end_search(
            SearchOutcome::Found,
            "the operator confirmed the find",
            self.now,
        );
    }

    /// Negative evidence (Sec. 2.2): each strategy's cumulative POD from the planner's
    /// coverage goes into the belief (deferred below the belief's threshold); nothing with
    /// `ablate_negative_evidence`.
    fn apply_coverage(&mut self) {
        self.last_coverage = self.now;
        if self.cfg.ablate_negative_evidence {
            return;
        }
        let pod = self.planner.coverage().pod;
        for s in Strategy::ALL {
            let v = pod.get(s).clamp(0.0, 1.0);
            if v <= 0.0 {
                continue;
            }
            match self.belief.record_coverage(s, v, self.now) {
                Ok(CoverageOutcome::Applied { .. }) => {}
                Ok(_) => {}
                Err(e) => tracing::warn!(error = %e, strategy = %s, "coverage refused"),
            }
        }
    }

    /// After any input: re-plan on a belief change, publish the snapshot, drain the planner.
    fn after_change(&mut self) {
        let rev = self.belief.revision();
        if self.last_belief_revision != Some(rev) {
            self.last_belief_revision = Some(rev);
            let snap = self.belief.snapshot();
            self.event(
                EventKind::BeliefUpdated {
                    dominant: self.belief.dominant(),
                    entropy: snap.entropy,
                    revision: rev,
                },
                snap.cause.clone(),
            );
            self.send(None, Channel::Belief, Message::BeliefSnapshot(snap));
            let b: StrategyDistribution = *self.belief.distribution();
            self.planner
                .handle(PlannerInput::BeliefChanged(b), self.now);
        }
        if self.ended.is_some() {
            // The swarm is recalled: nothing the planner still wants goes out.
            while self.planner.poll_cancellation().is_some() {}
            while self.planner.poll_assignment().is_some() {}
            return;
        }
        while let Some(c) = self.planner.poll_cancellation() {
            self.event(
                EventKind::TaskReassigned {
                    task: c.task.clone(),
                    from: c.drone.clone(),
                },
                c.reason,
            );
        }
        while let Some(t) = self.planner.poll_assignment() {
            self.counts.tasks_assigned += 1;
            self.event(
                EventKind::TaskAssigned {
                    task: t.task.clone(),
                    drone: t.drone.clone(),
                    strategy: t.strategy,
                },
                t.rationale.clone(),
            );
            if self.paused {
                self.held.push(t);
                continue;
            }
            let drone = t.drone.clone();
            self.send(Some(&drone), Channel::Tasks, Message::TaskAssignment(t));
        }
    }

    fn event(&mut self, kind: EventKind, rationale: String) {
        tracing::debug!(?kind, %rationale, "mission event");
        self.timeline.push(TimelineEvent {
            at: self.now,
            kind,
            rationale,
        });
    }

    fn send(&mut self, drone: Option<&DroneId>, channel: Channel, message: Message) {
        if let (Some(d), Message::TaskAssignment(t)) = (drone, &message) {
            self.last_assignment.insert(d.clone(), t.clone());
        }
        self.next_message += 1;
        self.seq += 1;
        // Deterministic ids: mission-unique high bits, a counter below.
        let id = MessageId::from_u128((0x6763_7300u128 << 96) | self.next_message);
        let env = Envelope::new(id, NodeId::Gcs, self.seq, self.now, message);
        let mission = &self.ctx.briefing.mission;
        let topic = match drone {
            Some(d) => topics::drone_topic(mission, d, channel),
            None => topics::gcs_topic(mission, channel),
        };
        self.outgoing.push_back((topic, env));
    }
}

fn secs(t: MissionTime) -> f64 {
    t.as_secs_f64()
}
