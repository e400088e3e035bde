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

use std::collections::{HashMap, VecDeque};
use std::sync::Arc;
use std::time::Duration;

use cairn_kb::KnowledgeBase;
use cairn_proto::{
    ClueReport, DroneId, Envelope, GeoPoint, GpsFix, LatLon, Message, MessageId, MissionBriefing,
    MissionCommand, MissionTime, NodeId, SweepPattern, TaskAssignment, TaskKind, TaskState,
    TaskStatus, Telemetry,
};
use serde::Deserialize;

use crate::context::{FeatureKind, MapFacts, MapFeature, MissionContext, Terrain};
use crate::mission::{MissionConfig, MissionControl, UnattendedPolicy};
use crate::planner::{PlannerConfig, RingDistances, SearchMap};
use crate::service::{MissionClock, MissionService};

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

#[derive(Debug, Deserialize)]
struct MissionFile {
    kb_scenario: String,
    briefing: BriefingSection,
    #[serde(default)]
    truth: Option<Truth>,
}

#[derive(Debug, Deserialize)]
struct BriefingSection {
    mission: String,
    profile: String,
    age_years: Option<u8>,
    description: String,
    lkp: LatLon,
    minutes_since_lkp: f64,
    daylight: cairn_proto::Daylight,
    drones: u32,
    home: LatLon,
    geofence: Vec<LatLon>,
    weather: cairn_proto::Weather,
}

#[derive(Debug, Deserialize)]
struct Truth {
    #[serde(default)]
    person_clue: Option<String>,
    #[serde(default)]
    final_location: Option<LatLon>,
    #[serde(default)]
    clues: Vec<TruthClue>,
}

#[derive(Debug, Deserialize)]
struct TruthClue {
    clue: String,
    lat: f64,
    lon: f64,
}

fn err(m: impl std::fmt::Display) -> OversightError {
    OversightError::Config(format!("replay scenario: {m}"))
}

/// The lost-girl example briefing (gcs/examples/lost_girl), for its map facts.
const LOST_GIRL_EXAMPLE: &str = include_str!("../../examples/lost_girl/briefing.json");

fn paper_facts() -> Result<MapFacts, OversightError> {
    let c: MissionContext = serde_json::from_str(LOST_GIRL_EXAMPLE).map_err(err)?;
    Ok(c.map)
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

    /// Builds the mission context from a mission file's `[briefing]` and the map's
    /// features (lakes → water, waterways → streams, trails, roads, structures; the LKP is
    /// the trailhead), and the clue reports of its knowledge-base scenario.
    pub fn from_mission(mission: &str, map_text: &'static str) -> Result<Scenario, OversightError> {
        let f: MissionFile = toml::from_str(mission).map_err(err)?;
        let map = SearchMap::parse("replay map", map_text).map_err(err)?;
        let b = &f.briefing;
        let z = map.elevation_at(b.lkp).unwrap_or(0.0);
        let drones = (1..=b.drones)
            .map(|i| DroneId::new(format!("uav-{i}")).map_err(err))
            .collect::<Result<Vec<_>, _>>()?;
        let briefing = MissionBriefing {
            mission: cairn_proto::MissionId::new(b.mission.clone()).map_err(err)?,
            subject: cairn_proto::Subject {
                profile: b.profile.clone(),
                age_years: b.age_years,
                description: b.description.clone(),
            },
            lkp: GeoPoint::new(b.lkp.lat, b.lkp.lon, z, 0.0),
            minutes_since_lkp: b.minutes_since_lkp,
            weather: b.weather,
            daylight: b.daylight,
            map_ref: "rocky_lake.geojson".into(),
            home: GeoPoint::new(b.home.lat, b.home.lon, z, 0.0),
            drones,
            geofence: Some(cairn_proto::GeoPolygon::new(b.geofence.clone())),
        };
        let mut features = Vec::new();
        let line = |name: &str, kind, line: &Vec<LatLon>| MapFeature {
            name: name.into(),
            kind,
            polygon: None,
            line: line.clone(),
        };
        features.push(MapFeature {
            name: "trailhead parking lot (LKP)".into(),
            kind: FeatureKind::Trailhead,
            polygon: None,
            line: vec![b.lkp],
        });
        for (i, l) in map.lakes.iter().enumerate() {
            features.push(MapFeature {
                name: format!("lake {}", i + 1),
                kind: FeatureKind::Water,
                polygon: Some(l.clone()),
                line: Vec::new(),
            });
        }
        for (i, s) in map.streams.iter().enumerate() {
            features.push(line(&format!("stream {}", i + 1), FeatureKind::Stream, s));
        }
        for (i, t) in map.trails.iter().enumerate() {
            features.push(line(&format!("trail {}", i + 1), FeatureKind::Trail, t));
        }
        for (i, r) in map.roads.iter().enumerate() {
            features.push(line(&format!("road {}", i + 1), FeatureKind::Road, r));
        }
        for s in &map.structures {
            features.push(MapFeature {
                name: s.name.clone().unwrap_or_else(|| s.category.clone()),
                kind: FeatureKind::Structure,
                polygon: None,
                line: vec![s.location],
            });
        }
        // Eq. 1's map evidence is the paper's Sec. 4.1 setting as the GCS example states it
        // (mountainous, mixed cover, water nearby, some trails, no structures to shelter
        // in); the features to plan over come from the map itself.
        let facts = paper_facts()?;
        let ctx = MissionContext {
            briefing,
            map: MapFacts {
                terrain: facts.terrain.or(map.terrain.and_then(|t| match t {
                    cairn_kb::Terrain::Flat => Some(Terrain::Flat),
                    cairn_kb::Terrain::Mountainous => Some(Terrain::Mountainous),
                    cairn_kb::Terrain::Any => None,
                })),
                vegetation: facts.vegetation,
                water_nearby: facts.water_nearby,
                trails: facts.trails,
                structures: facts.structures,
                features,
            },
            mission_area: None,
            zones: Vec::new(),
            operations: Default::default(),
            subject_facts: Default::default(),
        };
        ctx.validate().map_err(err)?;
        let kb = KnowledgeBase::embedded().map_err(err)?;
        let profile = kb
            .profile(&b.profile)
            .ok_or_else(|| err(format!("no profile `{}`", b.profile)))?;
        let rings = RingDistances::from_profile(
            profile,
            map.eco_region.unwrap_or(cairn_kb::EcoRegion::Any),
            map.terrain.unwrap_or(cairn_kb::Terrain::Any),
            b.age_years,
        )
        .ok_or_else(|| err(format!("profile `{}` has no distance rings", b.profile)))?;
        let s = kb
            .scenario(&f.kb_scenario)
            .ok_or_else(|| err(format!("no knowledge-base scenario `{}`", f.kb_scenario)))?;
        let truth: HashMap<&str, LatLon> = f
            .truth
            .as_ref()
            .map(|t| {
                t.clues
                    .iter()
                    .map(|c| (c.clue.as_str(), LatLon::new(c.lat, c.lon)))
                    .collect()
            })
            .unwrap_or_default();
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
            let person = f
                .truth
                .as_ref()
                .filter(|t| t.person_clue.as_deref() == Some(c.clue.as_str()))
                .and_then(|t| t.final_location);
            if let Some(p) = truth.get(c.clue.as_str()).or(person.as_ref()) {
                r.position = GeoPoint::new(p.lat, p.lon, z, 0.0);
            }
            clues.push(r);
        }
        Ok(Scenario {
            ctx,
            map,
            map_text,
            rings,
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

/// Equirectangular metres around a reference point (short distances only).
fn to_xy(o: LatLon, p: LatLon) -> [f64; 2] {
    let k = o.lat.to_radians().cos();
    [
        (p.lon - o.lon).to_radians() * 6_371_000.0 * k,
        (p.lat - o.lat).to_radians() * 6_371_000.0,
    ]
}

fn from_xy(o: LatLon, xy: [f64; 2]) -> LatLon {
    let k = o.lat.to_radians().cos();
    LatLon::new(
        o.lat + (xy[1] / 6_371_000.0).to_degrees(),
        o.lon + (xy[0] / (6_371_000.0 * k)).to_degrees(),
    )
}

fn inside(poly: &[[f64; 2]], p: [f64; 2]) -> bool {
    let mut c = false;
    let n = poly.len();
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + n - 1) % n]);
        if (a[1] > p[1]) != (b[1] > p[1])
            && p[0] < (b[0] - a[0]) * (p[1] - a[1]) / (b[1] - a[1]) + a[0]
        {
            c = !c;
        }
    }
    c
}

/// Boustrophedon tracks over a polygon, `spacing` apart, east-west lines.
fn lawnmower(area: &[LatLon], spacing: f64) -> Vec<LatLon> {
    let Some(&o) = area.first() else {
        return Vec::new();
    };
    let poly: Vec<[f64; 2]> = area.iter().map(|p| to_xy(o, *p)).collect();
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for p in &poly {
        x0 = x0.min(p[0]);
        x1 = x1.max(p[0]);
        y0 = y0.min(p[1]);
        y1 = y1.max(p[1]);
    }
    let spacing = spacing.max(5.0);
    let mut out = Vec::new();
    let mut y = y0 + spacing / 2.0;
    let mut east = true;
    while y < y1 {
        let mut row = Vec::new();
        let mut x = x0;
        while x <= x1 {
            if inside(&poly, [x, y]) {
                row.push([x, y]);
            }
            x += spacing;
        }
        if let (Some(a), Some(b)) = (row.first().copied(), row.last().copied()) {
            let (a, b) = if east { (a, b) } else { (b, a) };
            out.push(from_xy(o, a));
            out.push(from_xy(o, b));
            east = !east;
        }
        y += spacing;
    }
    if out.is_empty() {
        out.extend_from_slice(area);
    }
    out
}

fn path_for(kind: &TaskKind, from: LatLon, home: LatLon, spacing: f64) -> Vec<LatLon> {
    match kind {
        TaskKind::WaypointPath { waypoints, .. } => waypoints.iter().map(|p| p.latlon()).collect(),
        TaskKind::AreaSweep { area, pattern, .. } => {
            let s = match pattern {
                SweepPattern::Lawnmower { spacing_m, .. }
                | SweepPattern::ExpandingSquare { spacing_m } => *spacing_m,
            };
            lawnmower(&area.exterior, if s > 0.0 { s } else { spacing })
        }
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
        service.update(|mc, now| {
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
