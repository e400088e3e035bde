//! A console replay without the MQTT shell or the simulator: the knowledge base's lost-girl
//! mission (`knowledge_base/scenarios/missions/lost_girl_bear_lake.toml` on
//! `maps/rocky_lake.geojson`) runs in an embedded [`MissionControl`], and [`ReplayDrones`]
//! stands in for the swarm: each drone flies its assigned task kinematically (straight
//! segments at cruise speed, lawnmower tracks over sweep areas) and reports telemetry and
//! task status, and the scenario's clue reports (gcs::scenario, stage 1) arrive one by one
//! over mission time, sent by the drone nearest to each clue.
//!
//! The replay reads the mission file's world section (`[truth]`) only to put each clue
//! report where that clue lies, as the drone that saw it would; the GCS core never sees it.
//! [`ReplayDrones`] is sans-IO (time in, envelopes out); [`run_console`] is its shell.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use cairn_kb::{KnowledgeBase, MapData, MissionFile, ScenarioFile};
use cairn_proto::sweep;
use cairn_proto::{
    ClueReport, DroneId, Enu, EnuFrame, Envelope, GeoPoint, GeoPolygon, GpsFix, LatLon, Message,
    MessageId, MissionBriefing, MissionCommand, MissionTime, NodeId, SweepPattern, TaskAssignment,
    TaskKind, TaskState, TaskStatus, Telemetry,
};

use crate::context::MissionContext;
use crate::mission::{MissionConfig, MissionControl, UnattendedPolicy};
use crate::planner::{PlannerConfig, RingDistances, SearchMap};
use crate::service::{MissionClock, MissionService};
use crate::setup::MissionSetup;

use super::{MapLayers, OversightConfig, OversightError};

/// The lost-girl mission file and its map, compiled in so the console runs anywhere.
pub const LOST_GIRL_MISSION: &str =
    include_str!("../../../knowledge_base/scenarios/missions/lost_girl_bear_lake.toml");
pub const ROCKY_LAKE_MAP: &str =
    include_str!("../../../knowledge_base/scenarios/maps/rocky_lake.geojson");

/// A clue report due at a mission time.
#[derive(Debug, Clone, PartialEq)]
pub struct ScheduledClue {
    pub at: MissionTime,
    pub report: ClueReport,
}

/// A scenario ready to run: the mission as the GCS knows it, its map and rings, and the
/// clue reports the drones will send.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub ctx: MissionContext,
    pub map: SearchMap,
    pub map_text: &'static str,
    pub rings: RingDistances,
    /// Clue reports in the knowledge-base scenario's order, not yet timed.
    pub clues: Vec<ClueReport>,
}

fn err(m: impl std::fmt::Display) -> OversightError {
    OversightError::Config(format!("replay scenario: {m}"))
}

/// The scenarios the console can replay, by CLI name.
pub const SCENARIOS: [&str; 1] = ["lost-girl"];

impl Scenario {
    /// A scenario by name (see [`SCENARIOS`]).
    pub fn named(name: &str) -> Result<Scenario, OversightError> {
        match name {
            "lost-girl" => Scenario::from_mission(LOST_GIRL_MISSION, ROCKY_LAKE_MAP),
            other => Err(err(format!(
                "unknown scenario `{other}`; known: {}",
                SCENARIOS.join(", ")
            ))),
        }
    }

    /// The mission as `cairn mission` sets it up ([`MissionSetup`]: the file's briefing, the
    /// map's features and facts), and the clue reports of its knowledge-base scenario, each
    /// placed where the scenario's `[truth]` puts that clue.
    pub fn from_mission(mission: &str, map_text: &'static str) -> Result<Scenario, OversightError> {
        const FILE: &str = "lost_girl_bear_lake.toml";
        let kb = KnowledgeBase::embedded().map_err(err)?;
        let scenario = ScenarioFile::parse(FILE, mission).map_err(err)?;
        let map_data = MapData::parse(&scenario.map, map_text).map_err(err)?;
        scenario.validate(FILE, &map_data, &kb).map_err(err)?;
        let setup = MissionSetup::from_mission(
            FILE,
            MissionFile::parse(FILE, mission).map_err(err)?,
            &map_data,
            PathBuf::from(&scenario.map),
            &kb,
            None,
        )
        .map_err(err)?;
        let ctx = setup.ctx;
        let kb_scenario = scenario
            .kb_scenario
            .as_deref()
            .ok_or_else(|| err("the mission names no knowledge-base scenario"))?;
        let s = kb
            .scenario(kb_scenario)
            .ok_or_else(|| err(format!("no knowledge-base scenario `{kb_scenario}`")))?;
        let truth = &scenario.truth;
        let z = ctx.briefing.lkp.alt_amsl_m;
        let mut clues = Vec::new();
        for (n, c) in s.clues.iter().enumerate() {
            let t = kb
                .clue(&c.clue)
                .ok_or_else(|| err(format!("no library clue `{}`", c.clue)))?;
            let mut r = crate::scenario::clue_report(
                &ctx,
                t,
                c.location,
                c.c_cv,
                c.inspection_minutes,
                n as u64 + 1,
            );
            let placed = truth
                .clues
                .iter()
                .find(|p| p.clue == c.clue)
                .map(|p| p.latlon());
            let person = (truth.person_clue == c.clue).then_some(truth.final_location);
            if let Some(p) = placed.or(person) {
                r.position = GeoPoint::new(p.lat, p.lon, z, 0.0);
            }
            clues.push(r);
        }
        Ok(Scenario {
            ctx,
            map: setup.map,
            map_text,
            rings: setup.rings,
            clues,
        })
    }

    /// The embedded mission core for this scenario at mission time zero.
    pub fn mission(&self, cfg: MissionConfig) -> Result<MissionControl, OversightError> {
        MissionControl::embedded(
            self.ctx.clone(),
            self.map.clone(),
            self.rings,
            PlannerConfig::default(),
            cfg,
            MissionTime::ZERO,
        )
        .map_err(err)
    }

    /// The console's map layers for this scenario.
    pub fn layers(&self) -> Result<MapLayers, OversightError> {
        let mut l = MapLayers::for_mission(&self.ctx, Some(self.map_text))?;
        l.rings = Some(self.rings);
        Ok(l)
    }

    /// The clue reports, one every `interval` starting at `first`.
    pub fn schedule(&self, first: Duration, interval: Duration) -> Vec<ScheduledClue> {
        self.clues
            .iter()
            .enumerate()
            .map(|(i, r)| ScheduledClue {
                at: MissionTime::ZERO + first + interval * i as u32,
                report: r.clone(),
            })
            .collect()
    }
}

/// Kinematics of the stand-in drones.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DroneModel {
    pub speed_m_s: f64,
    /// Battery used per minute in the air, percent.
    pub battery_pct_per_min: f64,
    /// Mission seconds between telemetry reports.
    pub telemetry_s: f64,
    /// Sweep track spacing, metres, when the task does not say.
    pub spacing_m: f64,
}

impl Default for DroneModel {
    fn default() -> Self {
        DroneModel {
            speed_m_s: 8.0,
            battery_pct_per_min: 2.5,
            telemetry_s: 2.0,
            spacing_m: 40.0,
        }
    }
}

#[derive(Debug, Clone)]
struct Leg {
    task: TaskAssignment,
    path: Vec<LatLon>,
    length_m: f64,
    flown_m: f64,
    next: usize,
    started: bool,
    last_status_s: f64,
}

#[derive(Debug, Clone)]
struct SimDrone {
    id: DroneId,
    pos: LatLon,
    heading_deg: f64,
    battery_pct: f64,
    current: Option<Leg>,
    queued: VecDeque<TaskAssignment>,
    last_telemetry_s: f64,
    moving: bool,
}

/// The stand-in swarm plus the clue schedule; see the module docs.
#[derive(Debug)]
pub struct ReplayDrones {
    model: DroneModel,
    home: LatLon,
    alt_amsl_m: f64,
    drones: Vec<SimDrone>,
    clues: VecDeque<ScheduledClue>,
    paused: bool,
    next_id: u128,
    seq: u64,
    now: MissionTime,
}

/// The drone's sweep track over `area`, as the onboard mission would fly it
/// ([`cairn_proto::sweep`]); the model's spacing when the task's is unusable, the outline
/// when no track fits.
fn sweep_path(area: &GeoPolygon, pattern: &SweepPattern, spacing: f64) -> Vec<LatLon> {
    let Some(o) = area.exterior.first() else {
        return Vec::new();
    };
    let frame = EnuFrame::new(GeoPoint::new(o.lat, o.lon, 0.0, 0.0));
    let fallback = SweepPattern::Lawnmower {
        spacing_m: spacing,
        heading_deg: 90.0,
    };
    sweep::track_enu(&frame, area, pattern)
        .or_else(|_| sweep::track_enu(&frame, area, &fallback))
        .map(|pts| {
            pts.into_iter()
                .map(|(e, n)| frame.enu_to_latlon(&Enu { e, n, u: 0.0 }))
                .collect()
        })
        .unwrap_or_else(|_| area.exterior.clone())
}

fn path_for(kind: &TaskKind, from: LatLon, home: LatLon, spacing: f64) -> Vec<LatLon> {
    match kind {
        TaskKind::WaypointPath { waypoints, .. } => waypoints.iter().map(|p| p.latlon()).collect(),
        TaskKind::AreaSweep { area, pattern, .. } => sweep_path(area, pattern, spacing),
        TaskKind::Orbit {
            center,
            radius_m,
            turns,
            ..
        } => {
            let n = (36.0 * turns.clamp(0.1, 10.0)).ceil() as u32;
            (0..=n)
                .map(|i| center.destination(f64::from(i) * 10.0, *radius_m))
                .collect()
        }
        TaskKind::FollowLine { line, .. } => line.clone(),
        TaskKind::Hold { .. } => vec![from],
        TaskKind::ReturnHome => vec![home],
    }
}

fn length(from: LatLon, path: &[LatLon]) -> f64 {
    let mut l = 0.0;
    let mut p = from;
    for q in path {
        l += p.distance_m(q);
        p = *q;
    }
    l
}

impl ReplayDrones {
    pub fn new(
        briefing: &MissionBriefing,
        clues: Vec<ScheduledClue>,
        model: DroneModel,
    ) -> ReplayDrones {
        let home = briefing.home.latlon();
        ReplayDrones {
            model,
            home,
            alt_amsl_m: briefing.home.alt_amsl_m,
            drones: briefing
                .drones
                .iter()
                .map(|id| SimDrone {
                    id: id.clone(),
                    pos: home,
                    heading_deg: 0.0,
                    battery_pct: 100.0,
                    current: None,
                    queued: VecDeque::new(),
                    last_telemetry_s: f64::NEG_INFINITY,
                    moving: false,
                })
                .collect(),
            clues: clues.into(),
            paused: false,
            next_id: 0,
            seq: 0,
            now: MissionTime::ZERO,
        }
    }

    /// Clue reports not sent yet.
    pub fn clues_left(&self) -> usize {
        self.clues.len()
    }

    /// A message the GCS published: task assignments and mission commands for our drones.
    pub fn deliver(&mut self, env: &Envelope) {
        match &env.message {
            Message::TaskAssignment(t) => {
                let Some(d) = self.drones.iter_mut().find(|d| d.id == t.drone) else {
                    return;
                };
                if t.preempt || d.current.is_none() {
                    let from = d.pos;
                    d.current = Some(Leg::new(t.clone(), from, self.home, self.model.spacing_m));
                } else {
                    d.queued.push_back(t.clone());
                }
            }
            Message::MissionCommand(MissionCommand::Pause) => self.paused = true,
            Message::MissionCommand(MissionCommand::Resume) => self.paused = false,
            _ => {}
        }
    }

    fn envelope(&mut self, drone: &DroneId, now: MissionTime, message: Message) -> Envelope {
        self.next_id += 1;
        self.seq += 1;
        Envelope::new(
            MessageId::from_u128((0x7265_706cu128 << 96) | self.next_id),
            NodeId::Drone(drone.clone()),
            self.seq,
            now,
            message,
        )
    }

    /// Advances the drones to `now`; returns what they send (telemetry, task status, clues).
    pub fn step(&mut self, now: MissionTime) -> Vec<Envelope> {
        let dt = (now.as_secs_f64() - self.now.as_secs_f64()).max(0.0);
        self.now = self.now.max(now);
        let t = self.now.as_secs_f64();
        let mut out = Vec::new();
        let m = self.model;
        let home = self.home;
        let paused = self.paused;
        let mut sends: Vec<(DroneId, Message)> = Vec::new();
        for d in &mut self.drones {
            d.moving = false;
            if let Some(leg) = &mut d.current
                && !leg.started
            {
                leg.started = true;
                sends.push((
                    d.id.clone(),
                    Message::TaskStatus(leg.status(&d.id, TaskState::Accepted)),
                ));
            }
            if !paused && dt > 0.0 {
                let mut budget = m.speed_m_s * dt;
                while budget > 0.0 {
                    let Some(leg) = &mut d.current else { break };
                    let Some(target) = leg.path.get(leg.next).copied() else {
                        break;
                    };
                    let gap = d.pos.distance_m(&target);
                    if gap > 0.01 {
                        d.heading_deg = d.pos.bearing_deg(&target);
                    }
                    let step = gap.min(budget);
                    d.pos = if step >= gap {
                        target
                    } else {
                        d.pos.destination(d.heading_deg, step)
                    };
                    leg.flown_m += step;
                    budget -= step;
                    d.moving = step > 0.0;
                    if step >= gap {
                        leg.next += 1;
                    }
                }
                if d.moving || d.pos.distance_m(&home) > 1.0 {
                    d.battery_pct = (d.battery_pct - m.battery_pct_per_min * dt / 60.0).max(0.0);
                }
            }
            // Finished legs report completion; the next queued task starts.
            let done = d.current.as_ref().is_some_and(|l| {
                l.next >= l.path.len()
                    && !matches!(l.task.kind, TaskKind::Hold { duration_s: None })
            });
            if done && let Some(leg) = d.current.take() {
                if matches!(leg.task.kind, TaskKind::ReturnHome) {
                    // Landed: a fresh battery.
                    d.battery_pct = 100.0;
                }
                sends.push((
                    d.id.clone(),
                    Message::TaskStatus(leg.status(&d.id, TaskState::Completed)),
                ));
                if let Some(next) = d.queued.pop_front() {
                    d.current = Some(Leg::new(next, d.pos, home, m.spacing_m));
                }
            } else if let Some(leg) = &mut d.current
                && t - leg.last_status_s >= 10.0
            {
                leg.last_status_s = t;
                sends.push((
                    d.id.clone(),
                    Message::TaskStatus(leg.status(&d.id, TaskState::Active)),
                ));
            }
            if t - d.last_telemetry_s >= m.telemetry_s {
                d.last_telemetry_s = t;
                let v = if d.moving { m.speed_m_s } else { 0.0 };
                let h = d.heading_deg.to_radians();
                let state = match (&d.current, paused) {
                    (_, true) => "paused",
                    (Some(l), _) if matches!(l.task.kind, TaskKind::ReturnHome) => "returning",
                    (Some(_), _) => "executing_task",
                    (None, _) => "idle",
                };
                sends.push((
                    d.id.clone(),
                    Message::Telemetry(Telemetry {
                        position: GeoPoint::new(d.pos.lat, d.pos.lon, self.alt_amsl_m + 60.0, 60.0),
                        velocity_ned_m_s: [v * h.cos(), v * h.sin(), 0.0],
                        heading_deg: d.heading_deg,
                        battery_pct: d.battery_pct,
                        battery_voltage_v: 21.0 + 4.2 * d.battery_pct / 100.0,
                        armed: true,
                        flight_mode: "GUIDED".into(),
                        mission_state: state.into(),
                        current_task: d.current.as_ref().map(|l| l.task.task.clone()),
                        gps_fix: GpsFix::Fix3d,
                        failsafe_active: false,
                    }),
                ));
            }
        }
        while self.clues.front().is_some_and(|c| c.at <= self.now) {
            let Some(c) = self.clues.pop_front() else {
                break;
            };
            let p = c.report.position.latlon();
            let by = self
                .drones
                .iter()
                .min_by(|a, b| a.pos.distance_m(&p).total_cmp(&b.pos.distance_m(&p)))
                .map(|d| d.id.clone())
                .unwrap_or_else(|| c.report.drone.clone());
            let mut r = c.report;
            r.drone = by.clone();
            r.detected_at = self.now;
            sends.push((by, Message::ClueReport(r)));
        }
        for (d, msg) in sends {
            out.push(self.envelope(&d, now, msg));
        }
        out
    }
}

impl Leg {
    fn new(task: TaskAssignment, from: LatLon, home: LatLon, spacing: f64) -> Leg {
        let path = path_for(&task.kind, from, home, spacing);
        let length_m = length(from, &path).max(1.0);
        Leg {
            task,
            path,
            length_m,
            flown_m: 0.0,
            next: 0,
            started: false,
            last_status_s: 0.0,
        }
    }

    fn status(&self, drone: &DroneId, state: TaskState) -> TaskStatus {
        let progress = if state == TaskState::Completed {
            1.0
        } else {
            (self.flown_m / self.length_m).clamp(0.0, 1.0)
        };
        TaskStatus {
            task: self.task.task.clone(),
            drone: drone.clone(),
            state,
            progress,
            area_covered_m2: self.flown_m * 40.0,
            distance_flown_m: self.flown_m,
        }
    }
}

/// How `cairn-gcs console` runs.
#[derive(Debug, Clone)]
pub struct ConsoleOptions {
    pub scenario: String,
    /// `wait` (a human must decide) or `approve-after:SECONDS`.
    pub policy: String,
    /// Replay the scenario's clue reports and fly the stand-in drones.
    pub replay: bool,
    /// Mission seconds per wall second.
    pub speedup: f64,
    /// Mission seconds before the first clue, and between clues.
    pub first_clue_s: f64,
    pub clue_interval_s: f64,
    /// Replay only the first this many clue reports (default: all).
    pub clues: Option<usize>,
    pub oversight: OversightConfig,
}

/// Parses `--policy`.
pub fn policy(s: &str) -> Result<UnattendedPolicy, OversightError> {
    if s == "wait" {
        return Ok(UnattendedPolicy::AlwaysWait);
    }
    if let Some(v) = s.strip_prefix("approve-after:") {
        let after_s: f64 = v
            .parse()
            .map_err(|e| OversightError::Config(format!("--policy {s}: {e}")))?;
        return Ok(UnattendedPolicy::ApproveAfter { after_s });
    }
    Err(OversightError::Config(format!(
        "--policy `{s}`: expected wait or approve-after:SECONDS"
    )))
}

/// Runs the console over a replayed scenario until `shutdown` resolves.
pub async fn run_console(
    opts: ConsoleOptions,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<(), OversightError> {
    opts.oversight.validate()?;
    for (name, v) in [
        ("--speedup", opts.speedup),
        ("--first-clue-s", opts.first_clue_s),
        ("--clue-interval-s", opts.clue_interval_s),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(OversightError::Config(format!("{name}: {v} must be > 0")));
        }
    }
    let scenario = Scenario::named(&opts.scenario)?;
    let cfg = MissionConfig {
        unattended: policy(&opts.policy)?,
        ..MissionConfig::default()
    };
    let mc = scenario.mission(cfg)?;
    let service = MissionService::new(mc, MissionClock::new(opts.speedup, MissionTime::ZERO));
    let router = super::router_with(service.clone(), opts.oversight.clone(), scenario.layers()?)?;
    let addr = opts.oversight.addr()?;
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .map_err(|e| OversightError::Serve(format!("{addr}: {e}")))?;
    let local = listener
        .local_addr()
        .map_err(|e| OversightError::Serve(e.to_string()))?;
    // The e2e test reads this line for the port.
    println!("console: listening on http://{local}/");
    let clues = if opts.replay {
        let mut c = scenario.schedule(
            Duration::from_secs_f64(opts.first_clue_s),
            Duration::from_secs_f64(opts.clue_interval_s),
        );
        c.truncate(opts.clues.unwrap_or(usize::MAX));
        c
    } else {
        Vec::new()
    };
    let drones = ReplayDrones::new(&scenario.ctx.briefing, clues, DroneModel::default());
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let driver = tokio::spawn(drive(service.clone(), drones, stop_rx));
    let result = if opts.oversight.tls.is_some() {
        drop(listener);
        super::serve(router, &opts.oversight, shutdown).await
    } else {
        super::serve_listener(listener, router, shutdown).await
    };
    let _ = stop_tx.send(true);
    let _ = driver.await;
    result
}

/// The replay shell: every 100 ms of wall time, advance the mission and the drones.
async fn drive(
    service: Arc<MissionService>,
    mut drones: ReplayDrones,
    mut stop: tokio::sync::watch::Receiver<bool>,
) {
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = stop.changed() => break,
        }
        service.update_unjournaled(|mc, now| {
            mc.tick(now);
            let mut rounds = 0;
            loop {
                let mut any = false;
                while let Some((_, env)) = mc.poll_outgoing() {
                    drones.deliver(&env);
                    any = true;
                }
                let sent = drones.step(now);
                any |= !sent.is_empty();
                for env in sent {
                    mc.handle(env, now);
                }
                rounds += 1;
                if !any || rounds >= 4 {
                    break;
                }
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cairn_proto::TaskId;

    #[test]
    fn lost_girl_scenario_builds_and_its_clues_are_on_the_map() {
        let s = Scenario::named("lost-girl").unwrap();
        assert_eq!(s.clues.len(), 7);
        let hat = s
            .clues
            .iter()
            .find(|c| c.label == "hat")
            .or(s.clues.last())
            .unwrap();
        let fence = s.ctx.briefing.geofence.clone().unwrap();
        let lat = |f: fn(f64, f64) -> f64| {
            fence
                .exterior
                .iter()
                .map(|p| p.lat)
                .fold(fence.exterior[0].lat, f)
        };
        assert!(hat.position.lat > lat(f64::min) && hat.position.lat < lat(f64::max));
        assert!(Scenario::named("nowhere").is_err());
    }

    #[test]
    fn drones_fly_their_task_and_report_completion() {
        let s = Scenario::named("lost-girl").unwrap();
        let b = &s.ctx.briefing;
        let mut r = ReplayDrones::new(b, Vec::new(), DroneModel::default());
        let d = b.drones[0].clone();
        let target = b.home.latlon().destination(90.0, 400.0);
        r.deliver(&Envelope::new(
            MessageId::from_u128(1),
            NodeId::Gcs,
            1,
            MissionTime::ZERO,
            Message::TaskAssignment(TaskAssignment {
                task: TaskId::new("t1").unwrap(),
                drone: d.clone(),
                kind: TaskKind::Orbit {
                    center: target,
                    radius_m: 20.0,
                    altitude_rel_m: 60.0,
                    turns: 1.0,
                },
                priority: 1,
                strategy: None,
                rationale: String::new(),
                preempt: false,
            }),
        ));
        let mut states = Vec::new();
        let mut last = None;
        for s in 1..=200 {
            for e in r.step(MissionTime::from_secs_f64(f64::from(s))) {
                match e.message {
                    Message::TaskStatus(t) => {
                        assert_eq!(t.drone, d);
                        states.push(t.state)
                    }
                    Message::Telemetry(t) if e.sender == NodeId::Drone(d.clone()) => last = Some(t),
                    _ => {}
                }
            }
        }
        assert_eq!(states.first(), Some(&TaskState::Accepted));
        assert_eq!(states.last(), Some(&TaskState::Completed));
        let t = last.unwrap();
        let dist = t.position.latlon().distance_m(&target);
        assert!(
            dist < 25.0,
            "{dist} m from the orbit centre; states {states:?}"
        );
        assert!(t.battery_pct < 100.0);
    }

    #[test]
    fn policy_parses() {
        assert_eq!(policy("wait").unwrap(), UnattendedPolicy::AlwaysWait);
        assert_eq!(
            policy("approve-after:5").unwrap(),
            UnattendedPolicy::ApproveAfter { after_s: 5.0 }
        );
        assert!(policy("sometimes").is_err());
    }
}
