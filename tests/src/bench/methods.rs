//! The search methods compared, each as the ground station the same drones talk to:
//! - [`Method::Cairn`]: the GCS core `cairn_gcs::mission::MissionControl` on the embedded
//!   defaults (belief Eq. 1-3, clue pipeline with the deterministic reasoner, guardrails,
//!   Global Planner).
//! - [`Method::RegionOnly`]: the same Global Planner held on the Region strategy (rings from
//!   the LKP, probability-weighted); clues are not reasoned about.
//! - [`Method::Grid`]: the traditional baseline: the 95 % ISRID ring (clipped to the
//!   geofence) cut into one strip per drone, each swept as a lawnmower.
//! - [`Method::Spiral`]: one expanding spiral per drone from the LKP, the drones' spirals
//!   interleaved so together they keep the planner's sweep spacing.
//! - [`Method::ProbGreedy`]: the probability-map greedy search of SARenv / IGT4SAR
//!   ([`super::baselines::ProbMap`], [`super::baselines::Greedy`]): ISRID ring density ×
//!   the profile's find-location shares over a grid of cells; each free drone sweeps the
//!   cell of highest probability per minute of flight, and a swept cell's probability is
//!   discounted by the sweep's POD.
//! - [`Method::Rings`]: concentric ISRID rings from the LKP, innermost first (the 25 % disc,
//!   then the 25-50, 50-75 and 75-95 % annuli), one sector per drone, flown as arcs
//!   ([`super::baselines::rings_tasks`]).
//! - [`Method::CairnNoClues`], [`Method::CairnNoNegative`]: CAIRN with one part off
//!   (`MissionConfig::ablate_clue_updates`, `MissionConfig::ablate_negative_evidence`).
//!
//! Every method uses the same simulated operator ([`Operator`]): approvals are answered after
//! a delay; a sighting labelled `person` that is not the person is rejected (the operator
//! sees the image), everything else is approved. Baselines forward nothing but person
//! sightings to the operator, and the person counts as found when the operator confirms.

use std::collections::{BTreeMap, HashMap, HashSet, VecDeque};
use std::time::Duration;

use cairn_gcs::mission::{MissionConfig, MissionControl, UnattendedPolicy};
use cairn_gcs::planner::{GlobalPlanner, PlannerConfig, PlannerInput};
use cairn_proto::topics::{self, Channel};
use cairn_proto::{
    Ack, ApprovalId, ClueId, DroneId, Enu, EnuFrame, Envelope, GeoPoint, GeoPolygon, LatLon,
    Message, MessageId, MissionId, MissionTime, NodeId, OperatorDecision, Strategy,
    StrategyDistribution, TaskAssignment, TaskId, TaskKind, TaskState, Verdict,
};
use serde::{Deserialize, Serialize};

use super::BenchError;
use super::baselines;
use super::fleet::{Fleet, Seen};
use super::missions::{BenchMap, BenchMission};

/// A search method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    Cairn,
    Grid,
    Spiral,
    RegionOnly,
    ProbGreedy,
    Rings,
    CairnNoClues,
    CairnNoNegative,
}

impl Method {
    /// Every method (the default of `--methods`).
    pub const ALL: [Method; 8] = [
        Method::Cairn,
        Method::Grid,
        Method::Spiral,
        Method::RegionOnly,
        Method::ProbGreedy,
        Method::Rings,
        Method::CairnNoClues,
        Method::CairnNoNegative,
    ];

    /// The method's name on the command line and in reports (a CLI contract).
    pub fn name(self) -> &'static str {
        match self {
            Method::Cairn => "cairn",
            Method::Grid => "grid",
            Method::Spiral => "spiral",
            Method::RegionOnly => "region-only",
            Method::ProbGreedy => "prob-greedy",
            Method::Rings => "rings",
            Method::CairnNoClues => "cairn-no-clues",
            Method::CairnNoNegative => "cairn-no-negative",
        }
    }

    pub fn describe(self) -> &'static str {
        match self {
            Method::Cairn => "CAIRN (belief, clue pipeline, guardrails, Global + Local Planner)",
            Method::Grid => "lawnmower grid over the 95 % ring",
            Method::Spiral => "expanding spiral from the LKP",
            Method::RegionOnly => "Global Planner, Region strategy only, no clue reasoning",
            Method::ProbGreedy => {
                "probability-map greedy (ISRID rings × find locations, POD discounting)"
            }
            Method::Rings => "concentric ISRID rings, innermost first, a sector per drone",
            Method::CairnNoClues => "CAIRN ablation: clues never move the belief or the plan",
            Method::CairnNoNegative => "CAIRN ablation: no negative evidence from coverage",
        }
    }

    /// The names of every method, comma-separated.
    pub fn names() -> String {
        Method::ALL.map(Method::name).join(", ")
    }
}

/// A name that is no bench method; the text lists them all.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown method `{name}` ({})", Method::names())]
pub struct UnknownMethod {
    pub name: String,
}

impl std::str::FromStr for Method {
    type Err = UnknownMethod;
    fn from_str(s: &str) -> Result<Self, UnknownMethod> {
        Method::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| UnknownMethod { name: s.to_owned() })
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The simulated human on the loop.
#[derive(Debug, Clone)]
pub struct Operator {
    pub delay: Duration,
    /// Decisions made (the benchmark's "human interventions").
    pub decisions: u64,
}

impl Operator {
    fn verdict(label: Option<&str>, seen: Option<Seen>) -> Verdict {
        if label == Some("person") && seen != Some(Seen::Person) {
            Verdict::Reject
        } else {
            Verdict::Approve
        }
    }

    fn decision(
        &mut self,
        approval: ApprovalId,
        verdict: Verdict,
        now: MissionTime,
    ) -> OperatorDecision {
        self.decisions += 1;
        OperatorDecision {
            approval,
            verdict,
            operator: "bench-operator".into(),
            note: Some("simulated operator".into()),
            decided_at: now,
        }
    }
}

/// How the mission ended for the ground station.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BaseOutcome {
    /// The accepted person sighting and when it was accepted.
    pub found: Option<(ClueId, MissionTime)>,
    /// The accepted sighting was not the person.
    pub false_find: bool,
    pub human_interventions: u64,
    /// Distinct clue reports received.
    pub clues: u64,
}

/// The ground station of one method.
pub enum Base {
    Cairn(Box<CairnBase>),
    Simple(Box<SimpleBase>),
}

impl Base {
    /// Starts `method`'s ground station for `mission` at `now` (the fleet is up).
    pub fn new(
        method: Method,
        mission: &BenchMission,
        maps: &[BenchMap],
        operator_delay: Duration,
        now: MissionTime,
    ) -> Result<Base, BenchError> {
        let op = Operator {
            delay: operator_delay,
            decisions: 0,
        };
        let map = maps
            .get(mission.map)
            .ok_or_else(|| BenchError::Setup("no map".into()))?;
        let planner_cfg = PlannerConfig::default();
        match method {
            Method::Cairn | Method::CairnNoClues | Method::CairnNoNegative => {
                let cfg = MissionConfig {
                    unattended: UnattendedPolicy::AlwaysWait,
                    ablate_clue_updates: method == Method::CairnNoClues,
                    ablate_negative_evidence: method == Method::CairnNoNegative,
                    ..MissionConfig::default()
                };
                let mc = MissionControl::embedded(
                    mission.ctx.clone(),
                    map.search.clone(),
                    mission.rings,
                    planner_cfg,
                    cfg,
                    now,
                )
                .map_err(|e| BenchError::Setup(e.to_string()))?;
                Ok(Base::Cairn(Box::new(CairnBase {
                    mc,
                    op,
                    outcome: BaseOutcome::default(),
                })))
            }
            Method::RegionOnly => {
                let mut gp = GlobalPlanner::new(
                    map.search.clone(),
                    &mission.ctx.briefing,
                    mission.rings,
                    planner_cfg,
                )
                .map_err(|e| BenchError::Setup(e.to_string()))?;
                let mut b = [0.0; 5];
                b[Strategy::Region.index()] = 1.0;
                gp.handle(
                    PlannerInput::BeliefChanged(StrategyDistribution::from_array(b)),
                    now,
                );
                Ok(Base::Simple(Box::new(SimpleBase::new(
                    mission,
                    Plan::Global(Box::new(gp)),
                    op,
                    now,
                ))))
            }
            Method::ProbGreedy => {
                let profile = baselines::profile(&mission.profile)?;
                let prior = baselines::ProbMap::prior(
                    mission,
                    map,
                    &profile,
                    baselines::cell_size_m(&planner_cfg),
                )?;
                let greedy = baselines::Greedy::new(mission, prior, &planner_cfg)?;
                Ok(Base::Simple(Box::new(SimpleBase::new(
                    mission,
                    Plan::Greedy(Box::new(greedy)),
                    op,
                    now,
                ))))
            }
            Method::Grid | Method::Spiral | Method::Rings => {
                let tasks = match method {
                    Method::Grid => grid_tasks(mission, &planner_cfg),
                    Method::Spiral => spiral_tasks(mission, &planner_cfg),
                    _ => baselines::rings_tasks(mission, &planner_cfg),
                }?;
                Ok(Base::Simple(Box::new(SimpleBase::new(
                    mission,
                    Plan::Fixed(tasks),
                    op,
                    now,
                ))))
            }
        }
    }

    pub fn handle(&mut self, env: Envelope, now: MissionTime, fleet: &Fleet) {
        match self {
            Base::Cairn(b) => b.handle(env, now, fleet),
            Base::Simple(b) => b.handle(env, now, fleet),
        }
    }

    pub fn tick(&mut self, now: MissionTime, fleet: &Fleet) {
        match self {
            Base::Cairn(b) => b.tick(now, fleet),
            Base::Simple(b) => b.tick(now, fleet),
        }
    }

    pub fn poll_outgoing(&mut self) -> Option<(String, Envelope)> {
        match self {
            Base::Cairn(b) => b.mc.poll_outgoing(),
            Base::Simple(b) => b.out.pop_front(),
        }
    }

    pub fn outcome(&self) -> BaseOutcome {
        match self {
            Base::Cairn(b) => {
                let mut o = b.outcome.clone();
                o.human_interventions = b.op.decisions;
                o.clues = b.mc.counts().clues;
                o
            }
            Base::Simple(b) => {
                let mut o = b.outcome.clone();
                o.human_interventions = b.op.decisions;
                o
            }
        }
    }
}

/// CAIRN's GCS core with the simulated operator answering its approvals.
pub struct CairnBase {
    pub mc: MissionControl,
    op: Operator,
    outcome: BaseOutcome,
}

impl CairnBase {
    fn check_found(&mut self, now: MissionTime, fleet: &Fleet) {
        if self.outcome.found.is_some() {
            return;
        }
        if let Some(c) = self.mc.found() {
            self.outcome.false_find = fleet.truth(c) != Some(Seen::Person);
            self.outcome.found = Some((c.clone(), now));
        }
    }

    fn handle(&mut self, env: Envelope, now: MissionTime, fleet: &Fleet) {
        self.mc.handle(env, now);
        self.check_found(now, fleet);
    }

    fn tick(&mut self, now: MissionTime, fleet: &Fleet) {
        self.mc.tick(now);
        let due: Vec<(ApprovalId, Option<ClueId>)> = self
            .mc
            .pending()
            .filter(|p| now.since(p.request.requested_at) >= self.op.delay)
            .map(|p| (p.request.approval.clone(), p.request.clue.clone()))
            .collect();
        for (id, clue) in due {
            let label = clue
                .as_ref()
                .and_then(|c| self.mc.clues().get(c))
                .map(|c| c.label.clone());
            let seen = clue.as_ref().and_then(|c| fleet.truth(c));
            let verdict = Operator::verdict(label.as_deref(), seen);
            let d = self.op.decision(id.clone(), verdict, now);
            if let Err(e) = self.mc.decide(&id, d) {
                tracing::warn!(error = %e, "bench operator decision refused");
            }
        }
        self.check_found(now, fleet);
    }
}

/// How a simple ground station hands out tasks.
pub enum Plan {
    /// Each drone's tasks, flown in order, then one return home.
    Fixed(BTreeMap<DroneId, VecDeque<TaskKind>>),
    /// The Global Planner on a fixed belief.
    Global(Box<GlobalPlanner>),
    /// The probability-map greedy: one cell at a time per drone.
    Greedy(Box<baselines::Greedy>),
}

/// An approval waiting for the operator: (asked at, clue, label, asking drone).
type PendingAsk = (MissionTime, Option<ClueId>, Option<String>, Option<DroneId>);

/// A ground station without clue reasoning: hands out tasks, acknowledges, and puts person
/// sightings and the drones' own questions to the operator.
pub struct SimpleBase {
    mission: MissionId,
    plan: Plan,
    op: Operator,
    out: VecDeque<(String, Envelope)>,
    outcome: BaseOutcome,
    /// Waiting for the operator: approval → (asked at, clue, label, asking drone).
    pending: BTreeMap<ApprovalId, PendingAsk>,
    labels: HashMap<ClueId, String>,
    /// Drones sent home after their pattern.
    sent_home: HashSet<DroneId>,
    /// Tasks out, by drone, with what they ask (to give a pattern's leg back after a failsafe).
    in_flight: HashMap<DroneId, (TaskId, TaskKind)>,
    /// Drones a failsafe took off their pattern (a spent battery): no new task until they are
    /// back in the air on a fresh battery.
    grounded: HashSet<DroneId>,
    next_id: u128,
    next_task: u64,
    next_approval: u64,
    now: MissionTime,
}

impl SimpleBase {
    fn new(mission: &BenchMission, plan: Plan, op: Operator, now: MissionTime) -> SimpleBase {
        let mut b = SimpleBase {
            mission: mission.ctx.briefing.mission.clone(),
            plan,
            op,
            out: VecDeque::new(),
            outcome: BaseOutcome::default(),
            pending: BTreeMap::new(),
            labels: HashMap::new(),
            sent_home: HashSet::new(),
            in_flight: HashMap::new(),
            grounded: HashSet::new(),
            next_id: 0,
            next_task: 0,
            next_approval: 0,
            now,
        };
        let drones = mission.ctx.briefing.drones.clone();
        for d in &drones {
            b.next_fixed_task(d);
            b.next_greedy_task(d);
        }
        b.drain_global();
        b
    }

    fn send(&mut self, drone: &DroneId, channel: Channel, message: Message) {
        self.next_id += 1;
        let id = MessageId::from_u128((0x6263_6873u128 << 96) | self.next_id);
        let env = Envelope::new(id, NodeId::Gcs, self.next_id as u64, self.now, message);
        self.out
            .push_back((topics::drone_topic(&self.mission, drone, channel), env));
    }

    fn assign(&mut self, drone: &DroneId, kind: TaskKind) -> TaskId {
        self.next_task += 1;
        let task = TaskId::from_counter(self.next_task);
        let t = TaskAssignment {
            task: task.clone(),
            drone: drone.clone(),
            kind,
            priority: 0,
            strategy: None,
            rationale: "baseline pattern".into(),
            preempt: false,
        };
        self.in_flight
            .insert(drone.clone(), (task.clone(), t.kind.clone()));
        self.send(drone, Channel::Tasks, Message::TaskAssignment(t));
        task
    }

    fn next_fixed_task(&mut self, drone: &DroneId) {
        let next = match &mut self.plan {
            Plan::Fixed(q) => q.get_mut(drone).map(|q| q.pop_front()),
            Plan::Global(_) | Plan::Greedy(_) => None,
        };
        match next {
            Some(Some(kind)) => {
                self.assign(drone, kind);
            }
            Some(None) if self.sent_home.insert(drone.clone()) => {
                self.assign(drone, TaskKind::ReturnHome);
            }
            _ => {}
        }
    }

    /// The greedy's next cell (or the way home) for a free drone.
    fn next_greedy_task(&mut self, drone: &DroneId) {
        let Plan::Greedy(g) = &mut self.plan else {
            return;
        };
        let Some(kind) = g.next(drone) else {
            return;
        };
        let id = self.assign(drone, kind);
        if let Plan::Greedy(g) = &mut self.plan {
            g.assigned(drone, id);
        }
    }

    fn drain_global(&mut self) {
        let mut tasks = Vec::new();
        if let Plan::Global(gp) = &mut self.plan {
            while gp.poll_cancellation().is_some() {}
            while let Some(t) = gp.poll_assignment() {
                tasks.push(t);
            }
        }
        for t in tasks {
            let d = t.drone.clone();
            self.send(&d, Channel::Tasks, Message::TaskAssignment(t));
        }
    }

    fn handle(&mut self, env: Envelope, now: MissionTime, _fleet: &Fleet) {
        self.now = self.now.max(now);
        let NodeId::Drone(drone) = env.sender.clone() else {
            return;
        };
        if !matches!(env.message, Message::Presence(_) | Message::Telemetry(_)) {
            self.send(
                &drone,
                Channel::Acks,
                Message::Ack(Ack {
                    messages: vec![env.id],
                }),
            );
        }
        match env.message {
            Message::Telemetry(t)
                if self.grounded.contains(&drone)
                    && t.mission_state == "awaiting_task"
                    && t.battery_pct > 90.0 =>
            {
                // Relaunched on a fresh battery: back to its pattern.
                self.grounded.remove(&drone);
                if let Plan::Greedy(g) = &mut self.plan {
                    g.relaunched(&drone);
                    g.telemetry(&drone, t.position.latlon(), t.battery_pct);
                }
                self.sent_home.remove(&drone);
                self.next_fixed_task(&drone);
                self.next_greedy_task(&drone);
            }
            Message::Telemetry(t) => match &mut self.plan {
                Plan::Global(gp) => gp.handle(
                    PlannerInput::DroneTelemetry {
                        drone,
                        position: t.position,
                        battery_pct: t.battery_pct,
                    },
                    self.now,
                ),
                Plan::Greedy(g) => g.telemetry(&drone, t.position.latlon(), t.battery_pct),
                Plan::Fixed(_) => {}
            },
            Message::TaskStatus(s) => {
                let finished = matches!(
                    s.state,
                    TaskState::Completed | TaskState::Rejected { .. } | TaskState::Aborted { .. }
                );
                let failsafe = match &s.state {
                    TaskState::Rejected { reason } | TaskState::Aborted { reason } => {
                        reason.contains("failsafe")
                    }
                    _ => false,
                };
                if finished
                    && self
                        .in_flight
                        .get(&drone)
                        .is_some_and(|(t, _)| *t == s.task)
                    && let Some((_, kind)) = self.in_flight.remove(&drone)
                    && failsafe
                {
                    // The leg was not flown: it waits for the drone's next battery.
                    self.grounded.insert(drone.clone());
                    match &mut self.plan {
                        Plan::Fixed(q) if !matches!(kind, TaskKind::ReturnHome) => {
                            if let Some(q) = q.get_mut(&drone) {
                                q.push_front(kind);
                            }
                        }
                        Plan::Greedy(g) => {
                            g.finished(&drone, &s.task, false);
                        }
                        _ => {}
                    }
                    if matches!(self.plan, Plan::Fixed(_) | Plan::Greedy(_)) {
                        return;
                    }
                }
                if self.grounded.contains(&drone) && !matches!(self.plan, Plan::Global(_)) {
                    return;
                }
                match &mut self.plan {
                    Plan::Global(gp) => gp.handle(PlannerInput::TaskStatus(s), self.now),
                    Plan::Fixed(_) if finished => self.next_fixed_task(&drone),
                    Plan::Greedy(g) if finished => {
                        if g.finished(&drone, &s.task, s.state == TaskState::Completed) {
                            self.next_greedy_task(&drone);
                        }
                    }
                    Plan::Fixed(_) | Plan::Greedy(_) => {}
                }
            }
            Message::ClueReport(c) => {
                if self.labels.contains_key(&c.clue) {
                    return;
                }
                self.outcome.clues += 1;
                self.labels.insert(c.clue.clone(), c.label.clone());
                if c.label == "person" && self.outcome.found.is_none() {
                    self.next_approval += 1;
                    let id = ApprovalId::from_counter(self.next_approval);
                    self.pending
                        .insert(id, (self.now, Some(c.clue), Some(c.label), None));
                }
            }
            Message::ApprovalRequest(r) => {
                let label = r.clue.as_ref().and_then(|c| self.labels.get(c)).cloned();
                self.pending
                    .insert(r.approval, (self.now, r.clue, label, Some(drone)));
            }
            _ => {}
        }
        self.drain_global();
    }

    fn tick(&mut self, now: MissionTime, fleet: &Fleet) {
        self.now = self.now.max(now);
        let due: Vec<ApprovalId> = self
            .pending
            .iter()
            .filter(|(_, (at, ..))| now.since(*at) >= self.op.delay)
            .map(|(id, _)| id.clone())
            .collect();
        for id in due {
            let Some((_, clue, label, drone)) = self.pending.remove(&id) else {
                continue;
            };
            let seen = clue.as_ref().and_then(|c| fleet.truth(c));
            let verdict = Operator::verdict(label.as_deref(), seen);
            let approved = verdict == Verdict::Approve;
            let d = self.op.decision(id, verdict, now);
            match drone {
                Some(dr) => self.send(&dr, Channel::Decisions, Message::OperatorDecision(d)),
                None => {
                    if approved
                        && label.as_deref() == Some("person")
                        && let Some(c) = clue
                        && self.outcome.found.is_none()
                    {
                        self.outcome.found = Some((c, now));
                    }
                }
            }
        }
        if let Plan::Global(gp) = &mut self.plan {
            gp.handle(PlannerInput::Tick, self.now);
        }
        self.drain_global();
    }
}

/// The geofence in the LKP's plane, shrunk by `margin` for waypoint checks.
pub(super) struct Fence {
    pub(super) frame: EnuFrame,
    pub(super) pts: Vec<[f64; 2]>,
    pub(super) margin: f64,
}

impl Fence {
    fn new(fence: &GeoPolygon, lkp: LatLon, margin: f64) -> Fence {
        let frame = EnuFrame::new(GeoPoint::new(lkp.lat, lkp.lon, 0.0, 0.0));
        let pts = fence
            .exterior
            .iter()
            .map(|p| {
                let e = frame.latlon_to_enu(p);
                [e.e, e.n]
            })
            .collect();
        Fence { frame, pts, margin }
    }

    /// Inside the polygon and at least `margin` from every edge.
    pub(super) fn ok(&self, p: [f64; 2]) -> bool {
        self.within(p, self.margin)
    }

    /// Inside the polygon and at least `margin` from every edge.
    pub(super) fn within(&self, p: [f64; 2], margin: f64) -> bool {
        let n = self.pts.len();
        let mut inside = false;
        let mut dmin = f64::MAX;
        for i in 0..n {
            let (a, b) = (self.pts[i], self.pts[(i + 1) % n]);
            if (a[1] > p[1]) != (b[1] > p[1])
                && p[0] < (b[0] - a[0]) * (p[1] - a[1]) / (b[1] - a[1]) + a[0]
            {
                inside = !inside;
            }
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let l2 = dx * dx + dy * dy;
            let t = if l2 > 0.0 {
                (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / l2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            dmin = dmin.min((p[0] - a[0] - t * dx).hypot(p[1] - a[1] - t * dy));
        }
        inside && dmin >= margin
    }

    /// Plane points flown as one waypoint path at the planner's altitude and speed.
    pub(super) fn path(&self, pts: &[[f64; 2]], altitude_rel_m: f64, speed_m_s: f64) -> TaskKind {
        TaskKind::WaypointPath {
            waypoints: pts
                .iter()
                .map(|p| {
                    let ll = self.ll(*p);
                    GeoPoint::new(ll.lat, ll.lon, 0.0, altitude_rel_m)
                })
                .collect(),
            speed_m_s: Some(speed_m_s),
        }
    }

    pub(super) fn xy(&self, p: LatLon) -> [f64; 2] {
        let e = self.frame.latlon_to_enu(&p);
        [e.e, e.n]
    }

    pub(super) fn ll(&self, p: [f64; 2]) -> LatLon {
        self.frame.enu_to_latlon(&Enu::new(p[0], p[1], 0.0))
    }
}

pub(super) fn fence_of(m: &BenchMission) -> Result<Fence, BenchError> {
    let b = &m.ctx.briefing;
    let g = b
        .geofence
        .as_ref()
        .ok_or_else(|| BenchError::Setup("no geofence".into()))?;
    Ok(Fence::new(g, b.lkp.latlon(), 40.0))
}

/// The traditional lawnmower over the 95 % ring: the ring's disc (clipped to the geofence)
/// cut into one east-west band of north-south tracks per drone, the planner's spacing
/// apart, flown boustrophedon from the band's edge nearest the LKP outward, as one waypoint
/// path cut at one battery's flight. The disc and the fence are convex, so each track's
/// part inside both is one interval and every leg stays inside.
pub fn grid_tasks(
    m: &BenchMission,
    cfg: &PlannerConfig,
) -> Result<BTreeMap<DroneId, VecDeque<TaskKind>>, BenchError> {
    let fence = fence_of(m)?;
    let drones = &m.ctx.briefing.drones;
    let r = m.rings.p95_m;
    let s = cfg.spacing_m();
    let ok = |p: [f64; 2]| p[0].hypot(p[1]) <= r && fence.ok(p);
    // The x extent of disc ∩ fence.
    let xs: Vec<f64> = (0..=400)
        .map(|i| -r + 2.0 * r * i as f64 / 400.0)
        .filter(|x| (0..=80).any(|j| ok([*x, -r + 2.0 * r * j as f64 / 80.0])))
        .collect();
    let (Some(xmin), Some(xmax)) = (xs.first().copied(), xs.last().copied()) else {
        return Err(BenchError::Setup(
            "the 95 % ring does not meet the geofence".into(),
        ));
    };
    let n = drones.len().max(1);
    let w = (xmax - xmin) / n as f64;
    let max_len = cfg.endurance_min * 60.0 * cfg.speed_m_s;
    let mut out = BTreeMap::new();
    for (k, d) in drones.iter().enumerate() {
        let (x0, x1) = (xmin + w * k as f64, xmin + w * (k + 1) as f64);
        let mut tracks: Vec<f64> = Vec::new();
        let mut x = x0 + s / 2.0;
        while x < x1 {
            tracks.push(x);
            x += s;
        }
        // Start at the edge nearest the LKP.
        if x1.abs() < x0.abs() {
            tracks.reverse();
        }
        let mut pts: Vec<[f64; 2]> = Vec::new();
        let mut len = 0.0;
        let mut up = true;
        for x in tracks {
            let ys: Vec<f64> = (0..=400)
                .map(|j| -r + 2.0 * r * j as f64 / 400.0)
                .filter(|y| ok([x, *y]))
                .collect();
            let (Some(y0), Some(y1)) = (ys.first().copied(), ys.last().copied()) else {
                continue;
            };
            let (a, b) = if up { (y0, y1) } else { (y1, y0) };
            up = !up;
            for p in [[x, a], [x, b]] {
                if let Some(l) = pts.last() {
                    len += (p[0] - l[0]).hypot(p[1] - l[1]);
                }
                pts.push(p);
            }
            if len > max_len {
                break;
            }
        }
        let mut q = VecDeque::new();
        if !pts.is_empty() {
            q.push_back(fence.path(&pts, cfg.altitude_rel_m, cfg.speed_m_s));
        }
        out.insert(d.clone(), q);
    }
    Ok(out)
}

/// One Archimedean spiral per drone from the LKP, drone `k`'s turned by `k/N` of a turn so
/// the `N` arms together are the planner's spacing apart; cut at one battery's flight and
/// at the 95 % ring, waypoints outside the geofence dropped (it is convex, so the legs
/// between kept waypoints stay inside).
pub fn spiral_tasks(
    m: &BenchMission,
    cfg: &PlannerConfig,
) -> Result<BTreeMap<DroneId, VecDeque<TaskKind>>, BenchError> {
    let fence = fence_of(m)?;
    let drones = &m.ctx.briefing.drones;
    let n = drones.len().max(1) as f64;
    let s = cfg.spacing_m();
    // r = b θ, arm spacing 2πb = N s.
    let b = n * s / std::f64::consts::TAU;
    let max_len = cfg.endurance_min * 60.0 * cfg.speed_m_s;
    let r_max = m.rings.p95_m;
    let mut out = BTreeMap::new();
    for (k, d) in drones.iter().enumerate() {
        let phase = k as f64 / n * std::f64::consts::TAU;
        let mut pts = Vec::new();
        let (mut theta, mut len) = (0.0f64, 0.0f64);
        let mut last = [0.0, 0.0];
        while len < max_len {
            let r = b * theta;
            if r > r_max {
                break;
            }
            let p = [r * (theta + phase).cos(), r * (theta + phase).sin()];
            len += (p[0] - last[0]).hypot(p[1] - last[1]);
            last = p;
            if fence.ok(p) {
                pts.push(p);
            }
            // Waypoints about 25 m apart along the arc (and at least 8 per turn).
            theta += (25.0 / r.max(1.0)).min(std::f64::consts::TAU / 8.0);
        }
        let mut q = VecDeque::new();
        if !pts.is_empty() {
            q.push_back(fence.path(&pts, cfg.altitude_rel_m, cfg.speed_m_s));
        }
        out.insert(d.clone(), q);
    }
    Ok(out)
}
