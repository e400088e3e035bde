//! The mission state machine ([`MissionState`]) and the task executors.
//!
//! Sans-IO: inputs are tasks, mission commands, failsafe events, inspect requests and
//! [`Mission::tick`] with the vehicle state and time; outputs ([`MissionOutput`]) are state
//! transitions (each with a cause), flight requests (which the agent passes through the
//! [`SafetyEnvelope`] before anything reaches the flight controller) and task status reports.

use crate::field_error::FieldError;
use crate::safety::{FailsafeAction, Refusal, SafetyEnvelope};
use crate::vehicle_state::{LandedState, VehicleState};
use cairn_proto::geometry::PolygonError;
use cairn_proto::sweep::{self, SweepError};
use cairn_proto::{
    DroneId, Enu, EnuFrame, GeoPoint, GpsFix, LatLon, MissionCommand, MissionTime, TaskAssignment,
    TaskId, TaskKind, TaskState, TaskStatus,
};
use geo::Area;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::time::Duration;

/// `[flight]`: how tasks are flown.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FlightConfig {
    /// Takeoff altitude above home, m, in [1, 1000].
    pub takeoff_alt_m: f64,
    /// Default horizontal speed when a task gives none, m/s, in [0.1, 100].
    pub cruise_speed_m_s: f64,
    /// A waypoint is reached within this horizontal distance, m, in [0.1, 1000].
    pub acceptance_radius_m: f64,
    /// Width of ground the camera images, m (for area covered and sweep spacing checks), in
    /// [1, 1000].
    pub camera_swath_m: f64,
    /// Start (preflight, arm, take off) on the first task instead of waiting for `start`.
    pub auto_start: bool,
    /// How long an `Inspect` request hovers over its point, s, in [0.1, 3600].
    pub inspect_hold_s: f64,
    /// Preflight waits for the flight controller to report ready (pre-arm checks, EKF
    /// position); still waiting after this long, the agent raises a critical alert with the
    /// missing check and keeps waiting, s, in [1, 86400].
    pub preflight_timeout_s: f64,
    /// Altitude for the flight home, m above home (clamped by the envelope), in [1, 1000].
    pub return_alt_m: f64,
}

impl Default for FlightConfig {
    fn default() -> Self {
        Self {
            takeoff_alt_m: 30.0,
            cruise_speed_m_s: 8.0,
            acceptance_radius_m: 3.0,
            camera_swath_m: 30.0,
            auto_start: true,
            inspect_hold_s: 10.0,
            preflight_timeout_s: 180.0,
            return_alt_m: 30.0,
        }
    }
}

impl FlightConfig {
    /// Checks every field; `prefix` is prepended to field names (e.g. `flight`). Returns the
    /// offending field and why. (That the takeoff altitude is within the envelope's altitude
    /// band is checked by [`crate::agent::AgentConfig::validate`], which sees both sections.)
    pub fn validate(&self, prefix: &str) -> Result<(), FieldError> {
        // Issue 18: any finite positive value passed (the periods become `Duration`s, and
        // 1e300 s panicked there; a swath of 1e-300 m would make a sweep of countless legs).
        for (name, v, lo, hi, unit) in [
            ("takeoff_alt_m", self.takeoff_alt_m, 1.0, 1000.0, "m"),
            ("cruise_speed_m_s", self.cruise_speed_m_s, 0.1, 100.0, "m/s"),
            (
                "acceptance_radius_m",
                self.acceptance_radius_m,
                0.1,
                1000.0,
                "m",
            ),
            ("camera_swath_m", self.camera_swath_m, 1.0, 1000.0, "m"),
            ("inspect_hold_s", self.inspect_hold_s, 0.1, 3600.0, "s"),
            (
                "preflight_timeout_s",
                self.preflight_timeout_s,
                1.0,
                86_400.0,
                "s",
            ),
            ("return_alt_m", self.return_alt_m, 1.0, 1000.0, "m"),
        ] {
            cairn_proto::time::check_range(v, lo, hi, unit)
                .map_err(|r| FieldError::new(format!("{prefix}.{name}"), r.to_string()))?;
        }
        Ok(())
    }
}

/// Where the mission stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum MissionState {
    Idle,
    Preflight,
    Arming,
    Takeoff,
    Transit,
    ExecutingTask,
    Inspecting,
    AwaitingTask,
    ReturningHome,
    Landing,
    Landed,
    /// The safety envelope (or a link-loss policy) overrides the mission.
    Failsafe,
}

impl MissionState {
    pub fn as_str(&self) -> &'static str {
        match self {
            MissionState::Idle => "idle",
            MissionState::Preflight => "preflight",
            MissionState::Arming => "arming",
            MissionState::Takeoff => "takeoff",
            MissionState::Transit => "transit",
            MissionState::ExecutingTask => "executing_task",
            MissionState::Inspecting => "inspecting",
            MissionState::AwaitingTask => "awaiting_task",
            MissionState::ReturningHome => "returning_home",
            MissionState::Landing => "landing",
            MissionState::Landed => "landed",
            MissionState::Failsafe => "failsafe",
        }
    }
    fn airborne_task_state(&self) -> bool {
        matches!(
            self,
            MissionState::Transit
                | MissionState::ExecutingTask
                | MissionState::Inspecting
                | MissionState::AwaitingTask
        )
    }
}

/// A flight action the mission wants; the agent turns it into an
/// [`ApprovedCommand`](crate::safety::ApprovedCommand) only if the envelope approves.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum FlightRequest {
    Arm,
    Takeoff {
        alt_rel_m: f64,
    },
    Goto {
        target: GeoPoint,
        speed_m_s: f64,
    },
    /// Hold where the vehicle is.
    Hold,
    Land,
}

impl FlightRequest {
    /// The request's name, e.g. `goto`.
    pub fn kind(&self) -> &'static str {
        match self {
            FlightRequest::Arm => "arm",
            FlightRequest::Takeoff { .. } => "takeoff",
            FlightRequest::Goto { .. } => "goto",
            FlightRequest::Hold => "hold",
            FlightRequest::Land => "land",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum MissionOutput {
    Transition {
        from: MissionState,
        to: MissionState,
        cause: String,
    },
    Request(FlightRequest),
    TaskStatus(TaskStatus),
    /// Where preflight stands: waiting to arm (and why), ready, or waited too long.
    Preflight(PreflightEvent),
}

/// Preflight progress: the mission arms only once nothing blocks it, the flight
/// controller's own readiness included ([`VehicleState::arm_blocker`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum PreflightEvent {
    /// Not ready to arm: each new reason once.
    Waiting { reason: String, waited_s: f64 },
    /// Ready: arming now.
    Ready { waited_s: f64 },
    /// Still not ready `[flight] preflight_timeout_s` after preflight began (once per
    /// preflight; the mission keeps waiting and arms if the reason clears).
    TimedOut { reason: String, waited_s: f64 },
}

/// A task being flown: its route and progress.
#[derive(Debug, Clone)]
struct ActiveTask {
    id: TaskId,
    route: Vec<GeoPoint>,
    next: usize,
    speed_m_s: f64,
    /// Hold tasks: when the hold ends (None = until the next task).
    hold_for: Option<Duration>,
    hold_until: Option<MissionTime>,
    is_hold: bool,
    distance_flown_m: f64,
    area_cap_m2: Option<f64>,
    last_position: Option<GeoPoint>,
}

/// A pending Inspect: fly over `point`, hover, then resume.
#[derive(Debug, Clone)]
struct Inspection {
    point: LatLon,
    resume: MissionState,
    hover_until: Option<MissionTime>,
}

/// The mission state machine.
#[derive(Debug)]
pub struct Mission {
    cfg: FlightConfig,
    drone: DroneId,
    state: MissionState,
    started: bool,
    queue: Vec<TaskAssignment>,
    current: Option<ActiveTask>,
    inspection: Option<Inspection>,
    failsafe: Option<FailsafeAction>,
    paused: bool,
    last_goto: Option<(GeoPoint, MissionTime)>,
    arm_requested_at: Option<MissionTime>,
    preflight_blocker: Option<String>,
    /// When the current preflight began, and whether its timeout was reported.
    preflight_since: Option<MissionTime>,
    preflight_timed_out: bool,
    out: VecDeque<MissionOutput>,
}

/// Re-send the current target this often (ArduPilot GUIDED targets are not acknowledged).
const GOTO_REFRESH: Duration = Duration::from_secs(5);
const ARM_RETRY: Duration = Duration::from_secs(5);

impl Mission {
    pub fn new(cfg: FlightConfig, drone: DroneId) -> Self {
        Self {
            cfg,
            drone,
            state: MissionState::Idle,
            started: false,
            queue: Vec::new(),
            current: None,
            inspection: None,
            failsafe: None,
            paused: false,
            last_goto: None,
            arm_requested_at: None,
            preflight_blocker: None,
            preflight_since: None,
            preflight_timed_out: false,
            out: VecDeque::new(),
        }
    }

    pub fn state(&self) -> MissionState {
        self.state
    }
    pub fn current_task(&self) -> Option<&TaskId> {
        self.current.as_ref().map(|t| &t.id)
    }
    pub fn queued(&self) -> usize {
        self.queue.len()
    }
    pub fn poll_output(&mut self) -> Option<MissionOutput> {
        self.out.pop_front()
    }
    /// Why preflight is waiting, while it is.
    pub fn preflight_blocker(&self) -> Option<&str> {
        match self.state {
            MissionState::Preflight => self.preflight_blocker.as_deref(),
            _ => None,
        }
    }

    fn transition(&mut self, to: MissionState, cause: impl Into<String>) {
        if self.state != to {
            let from = self.state;
            self.state = to;
            if to == MissionState::Preflight {
                self.preflight_since = None;
                self.preflight_blocker = None;
                self.preflight_timed_out = false;
            }
            self.last_goto = None;
            self.out.push_back(MissionOutput::Transition {
                from,
                to,
                cause: cause.into(),
            });
        }
    }

    fn status(&mut self, task: &TaskId, state: TaskState, t: Option<&ActiveTask>) {
        let (progress, area, dist) = match t {
            Some(t) => (
                progress_of(t),
                area_of(t, self.cfg.camera_swath_m),
                t.distance_flown_m,
            ),
            None => (0.0, 0.0, 0.0),
        };
        let progress = if matches!(state, TaskState::Completed) {
            1.0
        } else {
            progress
        };
        self.out.push_back(MissionOutput::TaskStatus(TaskStatus {
            task: task.clone(),
            drone: self.drone.clone(),
            state,
            progress,
            area_covered_m2: area,
            distance_flown_m: dist,
        }));
    }

    fn goto(&mut self, target: GeoPoint, speed_m_s: f64, now: MissionTime) {
        let same = self
            .last_goto
            .is_some_and(|(t, at)| t == target && now.since(at) < GOTO_REFRESH);
        if !same {
            self.last_goto = Some((target, now));
            self.out
                .push_back(MissionOutput::Request(FlightRequest::Goto {
                    target,
                    speed_m_s,
                }));
        }
    }

    fn hold(&mut self) {
        self.last_goto = None;
        self.out
            .push_back(MissionOutput::Request(FlightRequest::Hold));
    }

    /// A task from the GCS: vetted (when home is known) and queued, or started at once when
    /// it preempts. Tasks the envelope refuses are reported `Rejected` with the reason.
    pub fn assign(
        &mut self,
        task: TaskAssignment,
        envelope: Option<&SafetyEnvelope>,
        state: &VehicleState,
        now: MissionTime,
    ) {
        if task.drone != self.drone {
            let reason = format!("task is addressed to {}, not {}", task.drone, self.drone);
            self.status(&task.task, TaskState::Rejected { reason }, None);
            return;
        }
        if self.current.as_ref().is_some_and(|c| c.id == task.task)
            || self.queue.iter().any(|q| q.task == task.task)
        {
            return; // a re-delivery of a task we already hold
        }
        if let (Some(env), Some(from)) = (envelope, state.position)
            && let Err(reason) = plan_and_vet(&task.kind, env, &from, &self.cfg)
        {
            let reason = reason.to_string();
            self.status(&task.task, TaskState::Rejected { reason }, None);
            return;
        }
        self.status(&task.task, TaskState::Accepted, None);
        if matches!(task.kind, TaskKind::ReturnHome) && task.preempt {
            self.abort_current("preempted by return home");
            self.queue.clear();
            if self.state.airborne_task_state() {
                self.transition(
                    MissionState::ReturningHome,
                    format!("task {} returns home", task.task),
                );
            }
            self.status(&task.task, TaskState::Completed, None);
            return;
        }
        if task.preempt {
            self.abort_current(&format!("preempted by task {}", task.task));
            self.queue.insert(0, task);
        } else {
            // Stable by priority: higher first, FIFO among equals.
            let at = self
                .queue
                .iter()
                .position(|q| q.priority < task.priority)
                .unwrap_or(self.queue.len());
            self.queue.insert(at, task);
        }
        if !self.started && self.cfg.auto_start && self.state == MissionState::Idle {
            self.start("first task with auto_start");
        }
        // Idle in the air, or the current task was just preempted: begin at once.
        if self.current.is_none()
            && self.state.airborne_task_state()
            && self.state != MissionState::Inspecting
        {
            self.start_next(envelope, state, now);
        }
    }

    fn start(&mut self, cause: &str) {
        self.started = true;
        self.transition(MissionState::Preflight, cause.to_string());
    }

    fn abort_current(&mut self, reason: &str) {
        if let Some(t) = self.current.take() {
            let id = t.id.clone();
            self.status(
                &id,
                TaskState::Aborted {
                    reason: reason.into(),
                },
                Some(&t),
            );
        }
        self.inspection = None;
    }

    /// Starts the highest-priority queued task (re-vetting it from the current position).
    fn start_next(
        &mut self,
        envelope: Option<&SafetyEnvelope>,
        state: &VehicleState,
        now: MissionTime,
    ) {
        while !self.queue.is_empty() {
            let task = self.queue.remove(0);
            if matches!(task.kind, TaskKind::ReturnHome) {
                self.queue.clear();
                self.transition(
                    MissionState::ReturningHome,
                    format!("task {} returns home", task.task),
                );
                self.status(&task.task, TaskState::Completed, None);
                return;
            }
            let (Some(env), Some(from)) = (envelope, state.position) else {
                self.queue.insert(0, task);
                return;
            };
            match plan_and_vet(&task.kind, env, &from, &self.cfg) {
                Err(reason) => {
                    let reason = reason.to_string();
                    self.status(&task.task, TaskState::Rejected { reason }, None)
                }
                Ok(route) => {
                    let speed = task_speed(&task.kind).unwrap_or(self.cfg.cruise_speed_m_s);
                    let hold_for = match task.kind {
                        TaskKind::Hold { duration_s } => duration_s.map(cairn_proto::time::secs),
                        _ => None,
                    };
                    let is_hold = matches!(task.kind, TaskKind::Hold { .. });
                    let area_cap_m2 = match &task.kind {
                        TaskKind::AreaSweep { area, .. } => {
                            Some(sweep::polygon_enu(env.frame(), area).unsigned_area())
                        }
                        _ => None,
                    };
                    let active = ActiveTask {
                        id: task.task.clone(),
                        route,
                        next: 0,
                        speed_m_s: speed,
                        hold_for,
                        hold_until: None,
                        is_hold,
                        distance_flown_m: 0.0,
                        area_cap_m2,
                        last_position: None,
                    };
                    self.status(&task.task, TaskState::Active, Some(&active));
                    self.current = Some(active);
                    if is_hold {
                        self.transition(
                            MissionState::ExecutingTask,
                            format!("holding for task {}", task.task),
                        );
                        self.hold();
                    } else {
                        self.transition(
                            MissionState::Transit,
                            format!("task {} started", task.task),
                        );
                    }
                    let _ = now;
                    return;
                }
            }
        }
        if self.state != MissionState::AwaitingTask && self.state.airborne_task_state() {
            self.transition(MissionState::AwaitingTask, "no task queued");
            self.hold();
        }
    }

    /// A mission-level command from the GCS.
    pub fn command(&mut self, cmd: MissionCommand, _now: MissionTime) {
        match cmd {
            MissionCommand::Start => {
                if matches!(self.state, MissionState::Idle | MissionState::Landed) {
                    self.start("start command");
                }
            }
            MissionCommand::Pause => {
                if self.state.airborne_task_state() {
                    self.paused = true;
                    self.hold();
                }
            }
            MissionCommand::Resume => {
                self.paused = false;
                self.last_goto = None;
            }
            MissionCommand::ReturnHome | MissionCommand::Abort => {
                let why = if cmd == MissionCommand::Abort {
                    "abort command"
                } else {
                    "return-home command"
                };
                self.abort_current(why);
                for t in std::mem::take(&mut self.queue) {
                    self.status(&t.task, TaskState::Aborted { reason: why.into() }, None);
                }
                if self.state.airborne_task_state() || self.state == MissionState::Takeoff {
                    self.transition(MissionState::ReturningHome, why);
                } else if matches!(self.state, MissionState::Preflight | MissionState::Arming) {
                    self.transition(MissionState::Idle, why);
                }
            }
            MissionCommand::Land => {
                self.abort_current("land command");
                if self.state != MissionState::Landed && self.state != MissionState::Idle {
                    self.transition(MissionState::Landing, "land command");
                    self.out
                        .push_back(MissionOutput::Request(FlightRequest::Land));
                }
            }
        }
    }

    /// The envelope (or a link policy) took over: abort the task and stay out of the way.
    pub fn failsafe(&mut self, action: FailsafeAction, reason: &str) {
        if self.failsafe.is_some_and(|a| a >= action) && self.state == MissionState::Failsafe {
            return;
        }
        self.failsafe = Some(action);
        self.abort_current(&format!("failsafe {action}: {reason}"));
        if !matches!(self.state, MissionState::Landed | MissionState::Idle) {
            self.transition(
                MissionState::Failsafe,
                format!("failsafe {action}: {reason}"),
            );
        }
    }

    pub fn failsafe_active(&self) -> Option<FailsafeAction> {
        self.failsafe
    }

    /// The override ended (operator resume with no breach left): hold, then continue the queue.
    pub fn failsafe_cleared(
        &mut self,
        envelope: Option<&SafetyEnvelope>,
        state: &VehicleState,
        now: MissionTime,
    ) {
        self.failsafe = None;
        if self.state == MissionState::Failsafe {
            if state.airborne() {
                self.transition(MissionState::AwaitingTask, "failsafe cleared");
                self.hold();
                self.start_next(envelope, state, now);
            } else {
                self.transition(MissionState::Landed, "failsafe cleared on the ground");
            }
        }
    }

    /// Hook for the Local Planner / perception (issues 6, 7): look closer at `point`.
    pub fn inspect(&mut self, point: LatLon, _now: MissionTime) -> Result<(), InspectError> {
        if !point.is_valid() {
            return Err(InspectError::InvalidPoint);
        }
        match self.state {
            MissionState::Transit | MissionState::ExecutingTask | MissionState::AwaitingTask => {
                let resume = self.state;
                self.inspection = Some(Inspection {
                    point,
                    resume,
                    hover_until: None,
                });
                self.transition(
                    MissionState::Inspecting,
                    format!("inspect {:.6},{:.6}", point.lat, point.lon),
                );
                Ok(())
            }
            state => Err(InspectError::NotNow { state }),
        }
    }

    /// Ends an inspection the safety envelope will not fly (the look-point is outside the
    /// geofence or in its margin, or any other refusal): the drone goes back to what it was
    /// doing instead of repeating a refused move. Returns whether one was abandoned.
    pub fn abandon_inspection(&mut self, reason: &str) -> bool {
        if self.state != MissionState::Inspecting {
            return false;
        }
        let resume = self.inspection.take().map(|i| i.resume);
        let back = match resume {
            Some(s) if self.current.is_some() => s,
            _ => MissionState::AwaitingTask,
        };
        self.transition(back, format!("inspection abandoned: {reason}"));
        if back == MissionState::AwaitingTask {
            self.hold();
        }
        true
    }

    /// The envelope refused the next leg of the current task from where the vehicle is now
    /// (it drifted into the fence margin, or the leg became unsafe): the task is aborted with
    /// the reason, so the autopilot does not fly on towards the last approved target, and the
    /// next queued task starts (re-vetted) or the drone holds. Returns whether one was aborted.
    pub fn leg_refused(
        &mut self,
        reason: &str,
        envelope: Option<&SafetyEnvelope>,
        state: &VehicleState,
        now: MissionTime,
    ) -> bool {
        if !matches!(
            self.state,
            MissionState::Transit | MissionState::ExecutingTask
        ) || self.current.is_none()
        {
            return false;
        }
        self.abort_current(&format!("the envelope refuses the next leg: {reason}"));
        self.last_goto = None;
        // The next queued task, re-vetted from here; none: awaiting one, holding.
        self.start_next(envelope, state, now);
        true
    }

    /// Advances the machine with fresh vehicle state.
    pub fn tick(
        &mut self,
        state: &VehicleState,
        envelope: Option<&SafetyEnvelope>,
        now: MissionTime,
    ) {
        if let Some(t) = self.current.as_mut()
            && let Some(p) = state.position
        {
            if matches!(self.state, MissionState::ExecutingTask) {
                if let Some(last) = t.last_position {
                    t.distance_flown_m += last.distance_m(&p);
                }
                t.last_position = Some(p);
            } else {
                t.last_position = None;
            }
        }
        match self.state {
            MissionState::Idle | MissionState::Landed => {
                if self.state == MissionState::Idle && self.cfg.auto_start && !self.queue.is_empty()
                {
                    self.start("queued task with auto_start");
                }
            }
            MissionState::Preflight => {
                let since = *self.preflight_since.get_or_insert(now);
                let waited_s = now.since(since).as_secs_f64();
                match preflight_blocker(state, envelope, now) {
                    Some(why) => {
                        if self.preflight_blocker.as_deref() != Some(&why) {
                            self.preflight_blocker = Some(why.clone());
                            self.out
                                .push_back(MissionOutput::Preflight(PreflightEvent::Waiting {
                                    reason: why.clone(),
                                    waited_s,
                                }));
                        }
                        if !self.preflight_timed_out && waited_s >= self.cfg.preflight_timeout_s {
                            self.preflight_timed_out = true;
                            self.out.push_back(MissionOutput::Preflight(
                                PreflightEvent::TimedOut {
                                    reason: why,
                                    waited_s,
                                },
                            ));
                        }
                    }
                    None => {
                        self.preflight_blocker = None;
                        self.out
                            .push_back(MissionOutput::Preflight(PreflightEvent::Ready {
                                waited_s,
                            }));
                        self.transition(MissionState::Arming, "preflight checks passed");
                        self.arm_requested_at = Some(now);
                        self.out
                            .push_back(MissionOutput::Request(FlightRequest::Arm));
                    }
                }
            }
            MissionState::Arming => {
                let blocker = if state.armed {
                    None
                } else {
                    preflight_blocker(state, envelope, now)
                };
                if let Some(why) = blocker {
                    // The flight controller is no longer ready (a GPS outage): wait again
                    // instead of sending an arm command it would refuse.
                    self.transition(MissionState::Preflight, format!("not ready to arm: {why}"));
                } else if state.armed {
                    self.transition(MissionState::Takeoff, "armed");
                    self.out
                        .push_back(MissionOutput::Request(FlightRequest::Takeoff {
                            alt_rel_m: self.cfg.takeoff_alt_m,
                        }));
                } else if self
                    .arm_requested_at
                    .is_none_or(|t| now.since(t) >= ARM_RETRY)
                {
                    self.arm_requested_at = Some(now);
                    self.out
                        .push_back(MissionOutput::Request(FlightRequest::Arm));
                }
            }
            MissionState::Takeoff => {
                if let Some(p) = state.position
                    && p.alt_rel_m >= 0.9 * self.cfg.takeoff_alt_m
                {
                    self.transition(MissionState::AwaitingTask, "takeoff altitude reached");
                    self.hold();
                    self.start_next(envelope, state, now);
                } else if !state.armed {
                    self.transition(MissionState::Arming, "disarmed during takeoff");
                }
            }
            MissionState::Transit | MissionState::ExecutingTask => {
                if !self.paused {
                    self.fly_task(state, envelope, now);
                }
            }
            MissionState::Inspecting => self.fly_inspection(state, now),
            MissionState::AwaitingTask => {
                if !self.queue.is_empty() && !self.paused {
                    self.start_next(envelope, state, now);
                }
            }
            MissionState::ReturningHome => {
                if let (Some(env), Some(p)) = (envelope, state.position) {
                    let home = env.home();
                    let mut target = env
                        .frame()
                        .to_geo(&Enu::new(0.0, 0.0, self.cfg.return_alt_m));
                    target.alt_rel_m = self
                        .cfg
                        .return_alt_m
                        .max(p.alt_rel_m.min(self.cfg.return_alt_m));
                    if p.distance_m(home) <= self.cfg.acceptance_radius_m.max(2.0) {
                        self.transition(MissionState::Landing, "home reached");
                        self.out
                            .push_back(MissionOutput::Request(FlightRequest::Land));
                    } else {
                        self.goto(target, self.cfg.cruise_speed_m_s, now);
                    }
                }
                if !state.airborne() && state.armed && matches!(state.landed, LandedState::OnGround)
                {
                    self.transition(MissionState::Landed, "on the ground");
                }
            }
            MissionState::Landing | MissionState::Failsafe => {
                if !state.armed
                    || (matches!(state.landed, LandedState::OnGround)
                        && self.state == MissionState::Landing)
                {
                    if self.state == MissionState::Failsafe {
                        if !state.armed && !matches!(self.failsafe, Some(FailsafeAction::Hold)) {
                            self.transition(MissionState::Landed, "failsafe landing complete");
                        }
                    } else {
                        self.transition(MissionState::Landed, "landed");
                    }
                }
            }
        }
    }

    fn fly_task(
        &mut self,
        state: &VehicleState,
        envelope: Option<&SafetyEnvelope>,
        now: MissionTime,
    ) {
        let Some(p) = state.position else { return };
        let accept = self.cfg.acceptance_radius_m;
        let Some(t) = self.current.as_mut() else {
            self.start_next(envelope, state, now);
            return;
        };
        if t.is_hold {
            let until = *t
                .hold_until
                .get_or_insert_with(|| now + t.hold_for.unwrap_or(Duration::MAX / 4));
            // An indefinite hold ends when another task is queued.
            if now >= until || (t.hold_for.is_none() && !self.queue.is_empty()) {
                self.complete_current(envelope, state, now);
            }
            return;
        }
        let mut reached = None;
        if let Some(wp) = t.route.get(t.next) {
            let dz = (wp.alt_rel_m - p.alt_rel_m).abs();
            if p.distance_m(wp) <= accept && dz <= accept.max(3.0) {
                reached = Some(t.next);
                t.next += 1;
            }
        }
        if let Some(i) = reached {
            if i == 0 && self.state == MissionState::Transit {
                let id = t.id.clone();
                self.transition(
                    MissionState::ExecutingTask,
                    format!("reached start of task {id}"),
                );
            }
            let snapshot = self.current.clone();
            if let Some(t) = snapshot.as_ref() {
                if t.next >= t.route.len() {
                    self.complete_current(envelope, state, now);
                    return;
                }
                self.status(&t.id, TaskState::Active, Some(t));
            }
        }
        if let Some(t) = self.current.as_ref()
            && let Some(wp) = t.route.get(t.next).copied()
        {
            let speed = t.speed_m_s;
            self.goto(wp, speed, now);
        }
    }

    fn complete_current(
        &mut self,
        envelope: Option<&SafetyEnvelope>,
        state: &VehicleState,
        now: MissionTime,
    ) {
        if let Some(t) = self.current.take() {
            let id = t.id.clone();
            self.status(&id, TaskState::Completed, Some(&t));
        }
        self.transition(MissionState::AwaitingTask, "task completed");
        self.hold();
        self.start_next(envelope, state, now);
    }

    fn fly_inspection(&mut self, state: &VehicleState, now: MissionTime) {
        let Some(p) = state.position else { return };
        let Some(insp) = self.inspection.clone() else {
            self.transition(MissionState::AwaitingTask, "no inspection pending");
            return;
        };
        let target = GeoPoint::new(insp.point.lat, insp.point.lon, p.alt_amsl_m, p.alt_rel_m);
        match insp.hover_until {
            None => {
                if p.latlon().distance_m(&insp.point) <= self.cfg.acceptance_radius_m {
                    let until = now + cairn_proto::time::secs(self.cfg.inspect_hold_s);
                    if let Some(i) = self.inspection.as_mut() {
                        i.hover_until = Some(until);
                    }
                    self.hold();
                } else {
                    self.goto(target, self.cfg.cruise_speed_m_s, now);
                }
            }
            Some(until) if now >= until => {
                self.inspection = None;
                let back = if self.current.is_some() {
                    insp.resume
                } else {
                    MissionState::AwaitingTask
                };
                self.transition(back, "inspection done");
                if back == MissionState::AwaitingTask {
                    self.hold();
                }
            }
            Some(_) => {}
        }
    }
}

/// Why the vehicle may not arm yet, if anything: the agent's own checks, then the flight
/// controller's readiness as it reports it ([`VehicleState::arm_blocker`]).
fn preflight_blocker(
    state: &VehicleState,
    envelope: Option<&SafetyEnvelope>,
    now: MissionTime,
) -> Option<String> {
    if state.heartbeat_at.is_none() {
        return Some("no flight-controller heartbeat".into());
    }
    if envelope.is_none() || state.home.is_none() {
        return Some("no home position".into());
    }
    if matches!(state.gps_fix, GpsFix::NoFix | GpsFix::Fix2d) {
        return Some("no 3-D GPS fix".into());
    }
    if state.position.is_none() {
        return Some("no position".into());
    }
    if state.battery_pct.is_none() {
        return Some("no battery telemetry".into());
    }
    state
        .arm_blocker(now)
        .map(|why| format!("flight controller not ready: {why}"))
}

fn task_speed(kind: &TaskKind) -> Option<f64> {
    match kind {
        TaskKind::WaypointPath { speed_m_s, .. }
        | TaskKind::AreaSweep { speed_m_s, .. }
        | TaskKind::FollowLine { speed_m_s, .. } => *speed_m_s,
        _ => None,
    }
}

fn progress_of(t: &ActiveTask) -> f64 {
    if t.is_hold {
        return 0.0;
    }
    if t.route.is_empty() {
        return 1.0;
    }
    (t.next as f64 / t.route.len() as f64).clamp(0.0, 1.0)
}

fn area_of(t: &ActiveTask, swath_m: f64) -> f64 {
    let a = t.distance_flown_m * swath_m;
    match t.area_cap_m2 {
        Some(cap) => a.min(cap),
        None => a,
    }
}

fn at(frame: &EnuFrame, e: f64, n: f64, alt_rel_m: f64) -> GeoPoint {
    let mut g = frame.to_geo(&Enu::new(e, n, alt_rel_m));
    g.alt_rel_m = alt_rel_m;
    g
}

/// Why a task has no route to fly: its geometry is unusable ([`plan`]) or the envelope
/// refused the route ([`plan_and_vet`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("waypoint path has no waypoints")]
    NoWaypoints,
    #[error("sweep area: {0}")]
    SweepArea(#[source] PolygonError),
    #[error(transparent)]
    Sweep(#[from] SweepError),
    #[error("orbit needs a positive radius and number of turns")]
    Orbit,
    #[error("line needs at least 2 points")]
    ShortLine,
    /// The safety envelope refused the planned route.
    #[error("{0}")]
    Refused(Refusal),
}

/// Why the mission did not take an inspection ([`Mission::inspect`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum InspectError {
    #[error("inspect point is not a valid WGS84 position")]
    InvalidPoint,
    #[error("cannot inspect while {}", state.as_str())]
    NotNow { state: MissionState },
}

/// Plans the route of a task and has the envelope vet it from `from`.
pub fn plan_and_vet(
    kind: &TaskKind,
    env: &SafetyEnvelope,
    from: &GeoPoint,
    cfg: &FlightConfig,
) -> Result<Vec<GeoPoint>, PlanError> {
    let route = plan(kind, env.frame(), from, cfg)?;
    env.check_path(from, &route).map_err(PlanError::Refused)
}

/// The waypoints that fly a task, in the frame's ENU geometry (altitudes relative to home).
pub fn plan(
    kind: &TaskKind,
    frame: &EnuFrame,
    from: &GeoPoint,
    cfg: &FlightConfig,
) -> Result<Vec<GeoPoint>, PlanError> {
    match kind {
        TaskKind::WaypointPath { waypoints, .. } => {
            if waypoints.is_empty() {
                return Err(PlanError::NoWaypoints);
            }
            let home_amsl = frame.origin().alt_amsl_m;
            Ok(waypoints
                .iter()
                .map(|w| GeoPoint::new(w.lat, w.lon, home_amsl + w.alt_rel_m, w.alt_rel_m))
                .collect())
        }
        TaskKind::AreaSweep {
            area,
            pattern,
            altitude_rel_m,
            ..
        } => {
            area.check().map_err(PlanError::SweepArea)?;
            let pts = sweep::track_enu(frame, area, pattern)?;
            Ok(pts
                .into_iter()
                .map(|(e, n)| at(frame, e, n, *altitude_rel_m))
                .collect())
        }
        TaskKind::Orbit {
            center,
            radius_m,
            altitude_rel_m,
            turns,
        } => {
            if !(radius_m.is_finite() && *radius_m > 0.0 && turns.is_finite() && *turns > 0.0) {
                return Err(PlanError::Orbit);
            }
            let c = frame.latlon_to_enu(center);
            let f = frame.latlon_to_enu(&from.latlon());
            let start = (f.n - c.n).atan2(f.e - c.e);
            let steps = ((turns * 24.0).ceil() as usize).clamp(3, 2400);
            Ok((0..=steps)
                .map(|i| {
                    let a = start + i as f64 / 24.0 * std::f64::consts::TAU;
                    at(
                        frame,
                        c.e + radius_m * a.cos(),
                        c.n + radius_m * a.sin(),
                        *altitude_rel_m,
                    )
                })
                .collect())
        }
        TaskKind::FollowLine {
            line,
            altitude_rel_m,
            offsets_m,
            ..
        } => {
            if line.len() < 2 {
                return Err(PlanError::ShortLine);
            }
            let pts: Vec<(f64, f64)> = line
                .iter()
                .map(|ll| {
                    let e = frame.latlon_to_enu(ll);
                    (e.e, e.n)
                })
                .collect();
            let offsets: &[f64] = if offsets_m.is_empty() {
                &[0.0]
            } else {
                offsets_m
            };
            let mut out = Vec::new();
            for (k, off) in offsets.iter().enumerate() {
                let mut pass = offset_polyline(&pts, *off);
                if k % 2 == 1 {
                    pass.reverse();
                }
                out.extend(
                    pass.into_iter()
                        .map(|(e, n)| at(frame, e, n, *altitude_rel_m)),
                );
            }
            Ok(out)
        }
        TaskKind::Hold { .. } => Ok(Vec::new()),
        TaskKind::ReturnHome => {
            let _ = cfg;
            Ok(vec![at(frame, 0.0, 0.0, cfg.return_alt_m)])
        }
    }
}

/// A polyline shifted `off` metres to the right of its direction of travel.
fn offset_polyline(pts: &[(f64, f64)], off: f64) -> Vec<(f64, f64)> {
    let n = pts.len();
    (0..n)
        .map(|i| {
            let (a, b) = if i + 1 < n {
                (pts[i], pts[i + 1])
            } else {
                (pts[i - 1], pts[i])
            };
            let (dx, dy) = (b.0 - a.0, b.1 - a.1);
            let len = dx.hypot(dy).max(1e-9);
            // Right of (dx, dy) in ENU is (dy, -dx).
            (pts[i].0 + off * dy / len, pts[i].1 - off * dx / len)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::safety::SafetyConfig;
    use crate::vehicle_state::{
        EstimatorFlags, EstimatorSource, Flavour, FlightMode, SensorBits, TelemetryUpdate, sensor,
    };
    use cairn_proto::{GeoPolygon, Strategy, SweepPattern};

    const HOME: GeoPoint = GeoPoint::new(47.3977, 8.5456, 488.0, 0.0);

    fn frame() -> EnuFrame {
        EnuFrame::new(HOME)
    }
    fn p(e: f64, n: f64, u: f64) -> GeoPoint {
        at(&frame(), e, n, u)
    }
    fn square(cx: f64, cy: f64, half: f64) -> GeoPolygon {
        let f = frame();
        GeoPolygon::new(
            [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
                .iter()
                .map(|(x, y)| f.enu_to_latlon(&Enu::new(cx + x * half, cy + y * half, 0.0)))
                .collect(),
        )
    }
    fn drone() -> DroneId {
        DroneId::new("uav-1").unwrap()
    }
    fn env() -> SafetyEnvelope {
        SafetyEnvelope::new(
            SafetyConfig {
                inclusion: vec![square(0.0, 0.0, 600.0)],
                exclusion: vec![square(300.0, 0.0, 50.0)],
                ..SafetyConfig::default()
            },
            HOME,
        )
    }
    fn task(id: &str, kind: TaskKind) -> TaskAssignment {
        TaskAssignment {
            task: TaskId::new(id).unwrap(),
            drone: drone(),
            kind,
            priority: 1,
            strategy: Some(Strategy::Trail),
            rationale: "test".into(),
            preempt: false,
        }
    }

    /// A kinematic stand-in for the vehicle: flies straight at the last goto.
    struct Toy {
        s: VehicleState,
        target: Option<GeoPoint>,
        /// The readiness the flight controller reports each step (None: nothing new).
        ready: Option<bool>,
    }
    impl Toy {
        fn new() -> Self {
            let mut s = VehicleState::default();
            let t = MissionTime::ZERO;
            s.apply(
                &TelemetryUpdate::Heartbeat {
                    flavour: Flavour::ArduPilot,
                    mode: FlightMode::Guided,
                    armed: false,
                },
                t,
            );
            s.apply(
                &TelemetryUpdate::Gps {
                    fix: GpsFix::Fix3d,
                    satellites: 10,
                },
                t,
            );
            s.apply(
                &TelemetryUpdate::Battery {
                    remaining_pct: Some(95.0),
                    voltage_v: None,
                },
                t,
            );
            s.apply(&TelemetryUpdate::Home(HOME), t);
            s.apply(&TelemetryUpdate::Landed(LandedState::OnGround), t);
            Self::health(&mut s, true, t);
            s.apply(
                &TelemetryUpdate::Position {
                    position: HOME,
                    velocity_ned_m_s: [0.0; 3],
                    heading_deg: 0.0,
                },
                t,
            );
            Self {
                s,
                target: None,
                ready: Some(true),
            }
        }
        /// The flight controller's readiness reports: pre-arm checks and EKF with or without
        /// an absolute position.
        fn health(s: &mut VehicleState, ready: bool, t: MissionTime) {
            let all = sensor::GPS | sensor::AHRS | sensor::PREARM_CHECK;
            s.apply(
                &TelemetryUpdate::Sensors(SensorBits {
                    present: all,
                    enabled: all,
                    health: all,
                }),
                t,
            );
            let flags = if ready { 0x33f } else { 0xa7 };
            s.apply(
                &TelemetryUpdate::Estimator(EstimatorFlags::decode(
                    EstimatorSource::EkfStatusReport,
                    flags,
                )),
                t,
            );
        }
        fn obey(&mut self, out: &MissionOutput, log: &mut Vec<MissionOutput>) {
            log.push(out.clone());
            if let MissionOutput::Request(r) = out {
                match r {
                    FlightRequest::Arm => self.s.armed = true,
                    FlightRequest::Takeoff { alt_rel_m } => {
                        self.s.landed = LandedState::InAir;
                        self.target = Some(p(0.0, 0.0, *alt_rel_m));
                    }
                    FlightRequest::Goto { target, .. } => self.target = Some(*target),
                    FlightRequest::Hold => self.target = self.s.position,
                    FlightRequest::Land => {
                        let pos = self.s.position.unwrap();
                        self.target = Some(GeoPoint::new(pos.lat, pos.lon, HOME.alt_amsl_m, 0.0));
                    }
                }
            }
        }
        fn step(&mut self, dt: f64) {
            let (Some(t), Some(pos)) = (self.target, self.s.position) else {
                return;
            };
            let f = frame();
            let (a, b) = (f.to_enu(&pos), f.to_enu(&t));
            let d = ((b.e - a.e).powi(2) + (b.n - a.n).powi(2) + (b.u - a.u).powi(2)).sqrt();
            let step = (8.0 * dt).min(d);
            let k = if d > 1e-9 { step / d } else { 0.0 };
            let np = p(
                a.e + (b.e - a.e) * k,
                a.n + (b.n - a.n) * k,
                a.u + (b.u - a.u) * k,
            );
            self.s.position = Some(np);
            if np.alt_rel_m < 0.2 && self.s.landed == LandedState::InAir && t.alt_rel_m < 0.2 {
                self.s.landed = LandedState::OnGround;
                self.s.armed = false;
            }
        }
    }

    fn fly(
        m: &mut Mission,
        toy: &mut Toy,
        env: &SafetyEnvelope,
        secs: f64,
        t0: &mut u64,
        log: &mut Vec<MissionOutput>,
    ) {
        let steps = (secs * 10.0) as u64;
        for _ in 0..steps {
            *t0 += 100;
            let now = MissionTime::from_millis(*t0);
            toy.step(0.1);
            if let Some(ready) = toy.ready {
                Toy::health(&mut toy.s, ready, now);
            }
            m.tick(&toy.s, Some(env), now);
            while let Some(o) = m.poll_output() {
                toy.obey(&o, log);
            }
        }
    }

    fn transitions(log: &[MissionOutput]) -> Vec<MissionState> {
        log.iter()
            .filter_map(|o| {
                if let MissionOutput::Transition { to, .. } = o {
                    Some(*to)
                } else {
                    None
                }
            })
            .collect()
    }

    #[test]
    fn full_mission_takeoff_waypoints_hold_return_land() {
        let env = env();
        let mut m = Mission::new(FlightConfig::default(), drone());
        let mut toy = Toy::new();
        let mut log = Vec::new();
        let mut t = 0;
        m.assign(
            task(
                "t1",
                TaskKind::WaypointPath {
                    waypoints: vec![p(100.0, 0.0, 30.0), p(100.0, 100.0, 40.0)],
                    speed_m_s: Some(6.0),
                },
            ),
            Some(&env),
            &toy.s,
            MissionTime::ZERO,
        );
        m.assign(
            task("t2", TaskKind::ReturnHome),
            Some(&env),
            &toy.s,
            MissionTime::ZERO,
        );
        fly(&mut m, &mut toy, &env, 200.0, &mut t, &mut log);
        let tr = transitions(&log);
        use MissionState::*;
        assert_eq!(
            tr,
            vec![
                Preflight,
                Arming,
                Takeoff,
                AwaitingTask,
                Transit,
                ExecutingTask,
                AwaitingTask,
                ReturningHome,
                Landing,
                Landed
            ],
            "{log:#?}"
        );
        // Every transition has a cause.
        assert!(
            log.iter()
                .all(|o| !matches!(o, MissionOutput::Transition { cause, .. } if cause.is_empty()))
        );
        let done = log.iter().find_map(|o| match o {
            MissionOutput::TaskStatus(s)
                if s.task.as_str() == "t1" && s.state == TaskState::Completed =>
            {
                Some(s.clone())
            }
            _ => None,
        });
        let done = done.expect("t1 completed");
        assert_eq!(done.progress, 1.0);
        assert!(
            done.distance_flown_m > 95.0 && done.distance_flown_m < 120.0,
            "{}",
            done.distance_flown_m
        );
    }

    #[test]
    fn task_crossing_exclusion_is_rejected_with_reason() {
        let env = env();
        let mut m = Mission::new(FlightConfig::default(), drone());
        let toy = Toy::new();
        m.assign(
            task(
                "t9",
                TaskKind::WaypointPath {
                    waypoints: vec![p(500.0, 0.0, 30.0)],
                    speed_m_s: None,
                },
            ),
            Some(&env),
            &toy.s,
            MissionTime::ZERO,
        );
        let reason = std::iter::from_fn(|| m.poll_output())
            .find_map(|o| match o {
                MissionOutput::TaskStatus(TaskStatus {
                    state: TaskState::Rejected { reason },
                    ..
                }) => Some(reason),
                _ => None,
            })
            .expect("rejected");
        assert!(reason.contains("exclusion zone 0"), "{reason}");
        assert_eq!(m.queued(), 0);
    }

    #[test]
    fn lawnmower_covers_the_area_inside_the_polygon() {
        let f = frame();
        let area = square(-200.0, 200.0, 100.0);
        let kind = TaskKind::AreaSweep {
            area: area.clone(),
            pattern: SweepPattern::Lawnmower {
                spacing_m: 40.0,
                heading_deg: 0.0,
            },
            altitude_rel_m: 40.0,
            speed_m_s: None,
        };
        let route = plan(&kind, &f, &HOME, &FlightConfig::default()).unwrap();
        // 200 m wide / 40 m = 5 tracks, 2 points each, all inside.
        assert_eq!(route.len(), 10);
        let poly = sweep::polygon_enu(&f, &area);
        for w in &route {
            let e = f.latlon_to_enu(&w.latlon());
            assert!(
                geo::Contains::contains(&poly, &geo::Point::new(e.e, e.n)),
                "{e:?}"
            );
            assert_eq!(w.alt_rel_m, 40.0);
        }
        // Heading 0 = tracks run north-south: first track's ends differ in northing.
        let (a, b) = (
            f.latlon_to_enu(&route[0].latlon()),
            f.latlon_to_enu(&route[1].latlon()),
        );
        assert!(
            (a.e - b.e).abs() < 1e-6 && (b.n - a.n).abs() > 150.0,
            "{a:?} {b:?}"
        );
        let sq = TaskKind::AreaSweep {
            area,
            pattern: SweepPattern::ExpandingSquare { spacing_m: 30.0 },
            altitude_rel_m: 40.0,
            speed_m_s: None,
        };
        let route = plan(&sq, &f, &HOME, &FlightConfig::default()).unwrap();
        assert!(route.len() >= 10, "{}", route.len());
    }

    #[test]
    fn sweep_reports_area_covered_capped_by_polygon() {
        let env = env();
        let mut m = Mission::new(FlightConfig::default(), drone());
        let mut toy = Toy::new();
        let mut log = Vec::new();
        let mut t = 0;
        let area = square(-200.0, 200.0, 60.0);
        m.assign(
            task(
                "s1",
                TaskKind::AreaSweep {
                    area,
                    pattern: SweepPattern::Lawnmower {
                        spacing_m: 30.0,
                        heading_deg: 90.0,
                    },
                    altitude_rel_m: 30.0,
                    speed_m_s: None,
                },
            ),
            Some(&env),
            &toy.s,
            MissionTime::ZERO,
        );
        fly(&mut m, &mut toy, &env, 300.0, &mut t, &mut log);
        let done = log
            .iter()
            .find_map(|o| match o {
                MissionOutput::TaskStatus(s) if s.state == TaskState::Completed => Some(s.clone()),
                _ => None,
            })
            .expect("sweep completed");
        assert!(
            done.area_covered_m2 > 10_000.0 && done.area_covered_m2 <= 14_400.0 + 1.0,
            "{}",
            done.area_covered_m2
        );
    }

    #[test]
    fn failsafe_aborts_the_task_and_overrides() {
        let env = env();
        let mut m = Mission::new(FlightConfig::default(), drone());
        let mut toy = Toy::new();
        let mut log = Vec::new();
        let mut t = 0;
        m.assign(
            task(
                "t1",
                TaskKind::WaypointPath {
                    waypoints: vec![p(0.0, 400.0, 30.0)],
                    speed_m_s: None,
                },
            ),
            Some(&env),
            &toy.s,
            MissionTime::ZERO,
        );
        fly(&mut m, &mut toy, &env, 20.0, &mut t, &mut log);
        assert_eq!(m.state(), MissionState::Transit);
        m.failsafe(FailsafeAction::Rtl, "battery_reserve");
        assert_eq!(m.state(), MissionState::Failsafe);
        let aborted = std::iter::from_fn(|| m.poll_output()).any(|o| {
            matches!(
                o,
                MissionOutput::TaskStatus(TaskStatus {
                    state: TaskState::Aborted { .. },
                    ..
                })
            )
        });
        assert!(aborted);
        // No flight requests come from the mission while in failsafe.
        fly(&mut m, &mut toy, &env, 5.0, &mut t, &mut log);
        let n = log.len();
        fly(&mut m, &mut toy, &env, 5.0, &mut t, &mut log);
        assert_eq!(log.len(), n);
    }

    #[test]
    fn a_refused_leg_aborts_the_task_and_the_next_one_starts_or_the_drone_holds() {
        let env = env();
        let mut m = Mission::new(FlightConfig::default(), drone());
        let mut toy = Toy::new();
        let mut log = Vec::new();
        let mut t = 0;
        for (id, n) in [("t1", 400.0), ("t2", -200.0)] {
            m.assign(
                task(
                    id,
                    TaskKind::WaypointPath {
                        waypoints: vec![p(0.0, n, 30.0)],
                        speed_m_s: None,
                    },
                ),
                Some(&env),
                &toy.s,
                MissionTime::ZERO,
            );
        }
        fly(&mut m, &mut toy, &env, 20.0, &mut t, &mut log);
        assert_eq!(m.state(), MissionState::Transit);
        let now = MissionTime::from_millis(t);
        assert!(m.leg_refused("drifted into the margin", Some(&env), &toy.s, now));
        let out: Vec<_> = std::iter::from_fn(|| m.poll_output()).collect();
        let state_of = |id: &str| {
            out.iter().find_map(|o| match o {
                MissionOutput::TaskStatus(s) if s.task.as_str() == id => Some(s.state.clone()),
                _ => None,
            })
        };
        assert!(
            matches!(state_of("t1"), Some(TaskState::Aborted { reason }) if reason.contains("drifted into the margin")),
            "{out:?}"
        );
        assert_eq!(state_of("t2"), Some(TaskState::Active), "{out:?}");
        assert_eq!(m.state(), MissionState::Transit);

        // Nothing queued behind it: the drone holds where it is and waits for a task.
        assert!(m.leg_refused("drifted again", Some(&env), &toy.s, now));
        let out: Vec<_> = std::iter::from_fn(|| m.poll_output()).collect();
        assert_eq!(m.state(), MissionState::AwaitingTask);
        assert!(
            out.iter()
                .any(|o| matches!(o, MissionOutput::Request(FlightRequest::Hold))),
            "{out:?}"
        );
        // Outside a task (here: awaiting one) a refusal changes nothing.
        assert!(!m.leg_refused("again", Some(&env), &toy.s, now));
    }

    #[test]
    fn inspect_hovers_then_resumes_the_task() {
        let env = env();
        let cfg = FlightConfig {
            inspect_hold_s: 3.0,
            ..FlightConfig::default()
        };
        let mut m = Mission::new(cfg, drone());
        let mut toy = Toy::new();
        let mut log = Vec::new();
        let mut t = 0;
        m.assign(
            task(
                "t1",
                TaskKind::WaypointPath {
                    waypoints: vec![p(0.0, 300.0, 30.0)],
                    speed_m_s: None,
                },
            ),
            Some(&env),
            &toy.s,
            MissionTime::ZERO,
        );
        fly(&mut m, &mut toy, &env, 15.0, &mut t, &mut log);
        assert_eq!(m.state(), MissionState::Transit);
        m.inspect(p(-50.0, 50.0, 0.0).latlon(), MissionTime::from_millis(t))
            .unwrap();
        fly(&mut m, &mut toy, &env, 30.0, &mut t, &mut log);
        let tr = transitions(&log);
        let i = tr
            .iter()
            .position(|s| *s == MissionState::Inspecting)
            .unwrap();
        assert_eq!(tr[i + 1], MissionState::Transit);
        fly(&mut m, &mut toy, &env, 60.0, &mut t, &mut log);
        assert_eq!(m.state(), MissionState::AwaitingTask);
    }

    #[test]
    fn tasks_for_other_drones_and_orbits_and_lines() {
        let env = env();
        let mut m = Mission::new(FlightConfig::default(), drone());
        let toy = Toy::new();
        let mut other = task(
            "x",
            TaskKind::Hold {
                duration_s: Some(1.0),
            },
        );
        other.drone = DroneId::new("uav-2").unwrap();
        m.assign(other, Some(&env), &toy.s, MissionTime::ZERO);
        assert!(matches!(
            m.poll_output(),
            Some(MissionOutput::TaskStatus(TaskStatus {
                state: TaskState::Rejected { .. },
                ..
            }))
        ));
        let f = frame();
        let orbit = TaskKind::Orbit {
            center: p(-100.0, -100.0, 0.0).latlon(),
            radius_m: 30.0,
            altitude_rel_m: 25.0,
            turns: 1.0,
        };
        let r = plan(&orbit, &f, &HOME, &FlightConfig::default()).unwrap();
        assert_eq!(r.len(), 25);
        for w in &r {
            let d = w.latlon().distance_m(&p(-100.0, -100.0, 0.0).latlon());
            assert!((d - 30.0).abs() < 0.5, "{d}");
        }
        let line = TaskKind::FollowLine {
            line: vec![p(0.0, 0.0, 0.0).latlon(), p(0.0, 200.0, 0.0).latlon()],
            altitude_rel_m: 30.0,
            offsets_m: vec![-20.0, 20.0],
            speed_m_s: None,
        };
        let r = plan(&line, &f, &HOME, &FlightConfig::default()).unwrap();
        assert_eq!(r.len(), 4);
        let e0 = f.latlon_to_enu(&r[0].latlon());
        let e2 = f.latlon_to_enu(&r[2].latlon());
        // Line runs north: right is east; -20 is west; second pass east and reversed.
        assert!(
            (e0.e + 20.0).abs() < 0.01 && (e2.e - 20.0).abs() < 0.01 && e2.n > 199.0,
            "{e0:?} {e2:?}"
        );
    }

    fn preflight_events(log: &[MissionOutput]) -> Vec<PreflightEvent> {
        log.iter()
            .filter_map(|o| match o {
                MissionOutput::Preflight(e) => Some(e.clone()),
                _ => None,
            })
            .collect()
    }

    fn arm_requests(log: &[MissionOutput]) -> usize {
        log.iter()
            .filter(|o| matches!(o, MissionOutput::Request(FlightRequest::Arm)))
            .count()
    }

    #[test]
    fn preflight_waits_for_the_flight_controller_and_says_why_once() {
        let env = env();
        let cfg = FlightConfig {
            preflight_timeout_s: 30.0,
            ..FlightConfig::default()
        };
        let mut m = Mission::new(cfg, drone());
        let mut toy = Toy::new();
        toy.ready = Some(false);
        let mut log = Vec::new();
        let mut t = 0;
        m.assign(
            task(
                "t1",
                TaskKind::Hold {
                    duration_s: Some(5.0),
                },
            ),
            Some(&env),
            &toy.s,
            MissionTime::ZERO,
        );
        fly(&mut m, &mut toy, &env, 40.0, &mut t, &mut log);
        assert_eq!(m.state(), MissionState::Preflight);
        assert_eq!(
            arm_requests(&log),
            0,
            "no ARM before the EKF has a position"
        );
        let why = m.preflight_blocker().expect("a reason").to_string();
        assert!(
            why.contains("flight controller not ready")
                && why.contains("no absolute horizontal position"),
            "{why}"
        );
        let events = preflight_events(&log);
        assert!(
            matches!(events.as_slice(), [
                PreflightEvent::Waiting { reason, .. },
                PreflightEvent::TimedOut { waited_s, .. },
            ] if *reason == why && (29.9..31.0).contains(waited_s)),
            "{events:?}"
        );
        // The EKF aligns: arm at once, once.
        toy.ready = Some(true);
        fly(&mut m, &mut toy, &env, 1.0, &mut t, &mut log);
        assert_eq!(arm_requests(&log), 1);
        assert!(matches!(
            preflight_events(&log).last(),
            Some(PreflightEvent::Ready { waited_s }) if *waited_s >= 39.9
        ));
        assert!(m.preflight_blocker().is_none());
    }

    #[test]
    fn arming_goes_back_to_preflight_when_the_estimate_is_lost() {
        let env = env();
        let mut m = Mission::new(FlightConfig::default(), drone());
        let mut toy = Toy::new();
        m.assign(
            task(
                "t1",
                TaskKind::Hold {
                    duration_s: Some(5.0),
                },
            ),
            Some(&env),
            &toy.s,
            MissionTime::ZERO,
        );
        let now = MissionTime::from_millis(100);
        m.tick(&toy.s, Some(&env), now);
        let out: Vec<_> = std::iter::from_fn(|| m.poll_output()).collect();
        assert_eq!(m.state(), MissionState::Arming);
        assert_eq!(arm_requests(&out), 1);
        // The vehicle did not arm yet and its GPS drops out: no retry, wait again.
        Toy::health(&mut toy.s, false, MissionTime::from_millis(6_000));
        m.tick(&toy.s, Some(&env), MissionTime::from_millis(6_000));
        let out: Vec<_> = std::iter::from_fn(|| m.poll_output()).collect();
        assert_eq!(arm_requests(&out), 0, "{out:?}");
        assert_eq!(m.state(), MissionState::Preflight);
        assert!(out.iter().any(|o| matches!(o,
            MissionOutput::Transition { to: MissionState::Preflight, cause, .. }
                if cause.contains("not ready to arm"))));
    }
}
