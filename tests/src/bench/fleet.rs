//! N onboard agent cores and the simulator's [`Swarm`] on one virtual clock, with the camera
//! model looking at the mission's world from each vehicle's true pose — the multi-drone
//! version of [`crate::Lockstep`]. MAVLink passes in memory as typed messages; MQTT passes as
//! encoded envelopes through [`Fleet::deliver`] and [`Fleet::step`]'s output, exactly the
//! bytes the agents' shells would publish. Ground truth (what produced each clue id, where
//! each vehicle really flew, envelope breaches) is kept here for scoring only.

use std::collections::HashMap;
use std::time::Duration;

use cairn_onboard::agent::Agent;
use cairn_onboard::config::OnboardConfig;
use cairn_onboard::vehicle_state::Flavour as AgentFlavour;
use cairn_proto::topics;
use cairn_proto::{ClueId, DroneId, Envelope, MissionTime};
use cairn_sim::config::{Flavour, HomeConfig};
use cairn_sim::world::{
    CameraModel, CameraPose, CameraSpec, DetectionSource, World, WorldObjectKind,
};
use cairn_sim::{SimConfig, Swarm};
use geo::{Contains, Coord, Polygon};
use mavlink::MavHeader;
use serde::{Deserialize, Serialize};

use super::BenchError;
use super::missions::BenchMission;

/// Simulation fidelity of the harness (documented in the README's benchmark section).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Fidelity {
    /// Harness step: the virtual clock advances this much between message exchanges, s.
    pub step_s: f64,
    /// Vehicle physics rate, Hz.
    pub physics_hz: f64,
    /// Rate the agents request for position, attitude, battery and GPS telemetry, Hz.
    pub fc_telemetry_hz: f64,
    /// Rate the agents publish telemetry to the GCS, Hz.
    pub gcs_telemetry_hz: f64,
    /// Camera frames per second per drone.
    pub frame_hz: f64,
    /// Search and transit altitude above home, m.
    pub altitude_m: f64,
    /// Search speed, m/s.
    pub speed_m_s: f64,
}

impl Default for Fidelity {
    fn default() -> Self {
        Fidelity {
            step_s: 0.25,
            physics_hz: 8.0,
            fc_telemetry_hz: 1.0,
            gcs_telemetry_hz: 0.2,
            frame_hz: 1.0,
            altitude_m: 40.0,
            speed_m_s: 8.0,
        }
    }
}

impl Fidelity {
    pub fn validate(&self) -> Result<(), BenchError> {
        for (f, v, lo, hi) in [
            ("step_s", self.step_s, 0.01, 2.0),
            ("physics_hz", self.physics_hz, 1.0, 500.0),
            ("fc_telemetry_hz", self.fc_telemetry_hz, 0.2, 50.0),
            ("gcs_telemetry_hz", self.gcs_telemetry_hz, 0.02, 10.0),
            ("frame_hz", self.frame_hz, 0.1, 30.0),
            ("altitude_m", self.altitude_m, 10.0, 120.0),
            ("speed_m_s", self.speed_m_s, 1.0, 12.0),
        ] {
            if !(v.is_finite() && v >= lo && v <= hi) {
                return Err(BenchError::Config(format!(
                    "fidelity.{f}: {v} is outside [{lo}, {hi}]"
                )));
            }
        }
        Ok(())
    }
}

/// What produced a clue id (never shown to the cores).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Seen {
    Person,
    Clue { relevant: bool },
    FalsePositive,
}

/// One envelope breach seen in the simulator's truth.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Breach {
    pub drone: usize,
    pub t_s: f64,
    pub what: String,
}

/// Counters of the Local Planner's decisions (from the agents' flight logs).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct PlannerCounts {
    pub ignore: u64,
    pub report: u64,
    pub inspect: u64,
    pub request_help: u64,
    pub defer_to_human: u64,
    pub merge: u64,
}

/// The fleet on one clock.
pub struct Fleet {
    pub swarm: Swarm,
    pub agents: Vec<Agent>,
    pub drones: Vec<DroneId>,
    world: World,
    cams: Vec<CameraModel>,
    clue_n: Vec<u64>,
    truth_of: HashMap<ClueId, Seen>,
    next_frame: MissionTime,
    frame_period: Duration,
    step: Duration,
    mav_seq: u8,
    fence: Polygon<f64>,
    max_alt_rel_m: f64,
    last_pos: Vec<Option<[f64; 2]>>,
    in_breach: Vec<bool>,
    pub distance_m: Vec<f64>,
    pub breaches: Vec<Breach>,
    pub planner: PlannerCounts,
    /// Detections the camera model produced.
    pub detections: u64,
    /// When the person was first in a detection (any drone), if ever.
    pub person_first_seen: Option<MissionTime>,
    /// When a camera first detected a relevant clue, if ever (any drone).
    pub relevant_clue_first_seen: Option<MissionTime>,
    ever_airborne: bool,
    /// Envelope refusals, per drone.
    pub refusals: RefusalTracker,
    /// The crew's battery swap: how long it takes, `None` for no swaps.
    swap: Option<Duration>,
    /// Since when a drone has been on the ground, disarmed, with a spent battery.
    spent_since: Vec<Option<MissionTime>>,
    mission: cairn_proto::MissionId,
    crew_msgs: u64,
    /// Batteries swapped (each followed by a relaunch).
    pub battery_swaps: u64,
}

/// A drone back on the ground below this charge gets a fresh battery (when swaps are on).
const SPENT_PCT: f64 = 60.0;

/// A drone whose envelope refused the same kind of move again and again (issue 19: a drone
/// once repeated a refused inspection for 20 minutes).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RefusalRun {
    pub drone: usize,
    /// From the first to the last refusal of the run, s.
    pub seconds: f64,
    pub refusals: u64,
    pub reason: String,
}

/// Refusals with the same reason, each within [`REFUSAL_GAP`] of the last, with no approved
/// command between them.
#[derive(Debug, Clone, Default)]
struct RefusalStreak {
    reason: String,
    first: MissionTime,
    last: MissionTime,
    count: u64,
}

const REFUSAL_GAP: Duration = Duration::from_secs(10);

/// Follows each drone's `/envelope/decision` log records and keeps the longest refusal run.
#[derive(Debug, Clone, Default)]
pub struct RefusalTracker {
    streaks: Vec<RefusalStreak>,
    /// The longest time any drone kept having the same move refused by its envelope.
    pub longest: Option<RefusalRun>,
}

impl RefusalTracker {
    pub fn new(drones: usize) -> Self {
        RefusalTracker {
            streaks: vec![RefusalStreak::default(); drones],
            longest: None,
        }
    }

    /// One `/envelope/decision` record of drone `i`: a refusal extends or starts its run, an
    /// approved command ends it.
    pub fn observe(&mut self, i: usize, data: &serde_json::Value, now: MissionTime) {
        let Some(st) = self.streaks.get_mut(i) else {
            return;
        };
        if data.get("refused").is_none() {
            if data.get("approved").is_some() {
                *st = RefusalStreak::default();
            }
            return;
        }
        let reason = data["reason"].as_str().unwrap_or_default();
        if st.count > 0 && st.reason == reason && now.since(st.last) <= REFUSAL_GAP {
            st.last = now;
            st.count += 1;
        } else {
            *st = RefusalStreak {
                reason: reason.to_owned(),
                first: now,
                last: now,
                count: 1,
            };
        }
        let seconds = st.last.since(st.first).as_secs_f64();
        if self.longest.as_ref().is_none_or(|l| seconds > l.seconds) {
            self.longest = Some(RefusalRun {
                drone: i,
                seconds,
                refusals: st.count,
                reason: st.reason.clone(),
            });
        }
    }
}

impl Fleet {
    /// Boots `mission`'s drones at its home with the given camera and seed.
    pub fn new(
        mission: &BenchMission,
        world: World,
        fidelity: &Fidelity,
        camera: CameraSpec,
        seed: u64,
        battery_swap: Option<Duration>,
    ) -> Result<Fleet, BenchError> {
        fidelity.validate()?;
        let b = &mission.ctx.briefing;
        let n = b.drones.len();
        let fence = b
            .geofence
            .clone()
            .ok_or_else(|| BenchError::Setup("the briefing has no geofence".into()))?;
        let mut sc = SimConfig {
            vehicles: n,
            flavour: Flavour::ArduPilot,
            home: HomeConfig {
                lat: b.home.lat,
                lon: b.home.lon,
                alt_amsl_m: b.home.alt_amsl_m,
            },
            spacing_m: 4.0,
            physics_hz: fidelity.physics_hz,
            seed,
            ..SimConfig::default()
        };
        sc.wind.speed_mps = b.weather.wind_speed_m_s;
        sc.wind.from_deg = b.weather.wind_from_deg;
        sc.ports.px4_gcs_link = false;
        // Streams the agents do not request: slow (they only cost time here).
        let t = &mut sc.telemetry;
        t.sys_status_hz = 0.5;
        t.extended_sys_state_hz = 1.0;
        t.home_position_hz = 0.2;
        t.system_time_hz = 0.0;
        t.mission_current_hz = 0.0;
        t.vfr_hud_hz = 0.0;
        for r in [
            &mut t.global_position_int_hz,
            &mut t.local_position_ned_hz,
            &mut t.attitude_hz,
            &mut t.gps_raw_int_hz,
            &mut t.battery_status_hz,
        ] {
            *r = fidelity.fc_telemetry_hz;
        }
        let swarm = Swarm::new(sc).map_err(|e| BenchError::Setup(e.to_string()))?;
        let range = fence
            .exterior
            .iter()
            .map(|p| p.distance_m(&b.home.latlon()))
            .fold(0.0, f64::max);
        let mut agents = Vec::with_capacity(n);
        for (i, d) in b.drones.iter().enumerate() {
            let mut cfg = OnboardConfig::new(d.clone(), b.mission.clone());
            cfg.autopilot.flavour = Some(AgentFlavour::ArduPilot);
            cfg.autopilot.system_id = (i + 1) as u8;
            cfg.autopilot.telemetry_rate_hz = fidelity.fc_telemetry_hz;
            cfg.gcs.telemetry_rate_hz = fidelity.gcs_telemetry_hz;
            cfg.flight.takeoff_alt_m = fidelity.altitude_m;
            cfg.flight.return_alt_m = fidelity.altitude_m;
            cfg.flight.cruise_speed_m_s = fidelity.speed_m_s;
            cfg.flight.acceptance_radius_m = 4.0;
            cfg.safety.inclusion = vec![fence.clone()];
            cfg.safety.max_range_m = range + 100.0;
            cfg.safety.fence_margin_m = 20.0;
            cfg.validate()
                .map_err(|e| BenchError::Setup(format!("agent {d}: {e}")))?;
            let mut a = Agent::new(cfg, seed ^ ((i as u64 + 1) << 32));
            a.handle_mqtt_connected(true, MissionTime::ZERO);
            agents.push(a);
        }
        let cams = (0..n)
            .map(|i| CameraModel::new(camera, seed.wrapping_mul(31).wrapping_add(i as u64)))
            .collect();
        Ok(Fleet {
            swarm,
            agents,
            drones: b.drones.clone(),
            world,
            cams,
            clue_n: vec![0; n],
            truth_of: HashMap::new(),
            next_frame: MissionTime::ZERO,
            frame_period: Duration::from_secs_f64(1.0 / fidelity.frame_hz),
            step: Duration::from_secs_f64(fidelity.step_s),
            mav_seq: 0,
            fence: fence.to_geo(),
            max_alt_rel_m: cairn_onboard::safety::SafetyConfig::default().max_alt_rel_m,
            last_pos: vec![None; n],
            in_breach: vec![false; n],
            distance_m: vec![0.0; n],
            breaches: Vec::new(),
            planner: PlannerCounts::default(),
            detections: 0,
            person_first_seen: None,
            relevant_clue_first_seen: None,
            ever_airborne: false,
            refusals: RefusalTracker::new(n),
            swap: battery_swap,
            spent_since: vec![None; n],
            mission: b.mission.clone(),
            crew_msgs: 0,
            battery_swaps: 0,
        })
    }

    pub fn now(&self) -> MissionTime {
        self.swarm.now()
    }

    pub fn world(&self) -> &World {
        &self.world
    }

    /// What produced `clue` (scoring only).
    pub fn truth(&self, clue: &ClueId) -> Option<Seen> {
        self.truth_of.get(clue).copied()
    }

    /// Whether every drone that flew is back on the ground and none will relaunch (nothing
    /// more can happen).
    pub fn all_down(&self) -> bool {
        self.ever_airborne
            && self.swap.is_none()
            && self.swarm.vehicles().iter().all(|v| {
                let t = v.truth();
                !t.armed || t.landed
            })
    }

    /// The crew at home: a drone that landed with a spent battery gets a fresh one after the
    /// swap time and is relaunched with a `start` command (standard practice: the search
    /// does not stop at the first battery).
    fn swap_batteries(&mut self, now: MissionTime, out: &mut Vec<Envelope>) {
        let Some(swap) = self.swap else { return };
        for i in 0..self.agents.len() {
            let Some(t) = self.swarm.truth(i) else {
                continue;
            };
            let spent =
                !t.armed && t.landed && self.distance_m[i] > 0.0 && t.battery_pct < SPENT_PCT;
            if !spent {
                self.spent_since[i] = None;
                continue;
            }
            let since = *self.spent_since[i].get_or_insert(now);
            if now.since(since) < swap {
                continue;
            }
            if !self.swarm.vehicle_mut(i).is_some_and(|v| v.swap_battery()) {
                continue;
            }
            self.spent_since[i] = None;
            self.battery_swaps += 1;
            self.crew_msgs += 1;
            let node = cairn_proto::NodeId::Drone(self.drones[i].clone());
            let topic = topics::topic(&self.mission, &node, topics::Channel::Commands);
            let env = Envelope::new(
                cairn_proto::MessageId::from_u128(
                    (0xc4e3u128 << 96) | u128::from(self.crew_msgs) | ((i as u128) << 64),
                ),
                cairn_proto::NodeId::Gcs,
                self.crew_msgs,
                now,
                cairn_proto::Message::MissionCommand(cairn_proto::MissionCommand::Start),
            );
            let bytes = cairn_proto::encode(&env);
            self.agents[i].handle_mqtt(&topic, &bytes, now);
            self.drain(i, now, out);
        }
    }

    /// A GCS message to the drones, as the broker would deliver it.
    pub fn deliver(&mut self, topic: &str, env: &Envelope, out: &mut Vec<Envelope>) {
        let Ok(t) = topics::parse(topic) else { return };
        let bytes = cairn_proto::encode(env);
        let now = self.now();
        for i in 0..self.agents.len() {
            let to_me = match &t.node {
                cairn_proto::NodeId::Drone(d) => d == &self.drones[i],
                cairn_proto::NodeId::Gcs => t.channel == topics::Channel::Briefing,
            };
            if to_me {
                self.agents[i].handle_mqtt(topic, &bytes, now);
                self.drain(i, now, out);
            }
        }
    }

    /// One harness step: physics, MAVLink both ways, agent timers, camera frames, truth
    /// checks. The drones' MQTT publications (decoded) are appended to `out`.
    pub fn step(&mut self, out: &mut Vec<Envelope>) {
        self.swarm.step(self.step);
        let now = self.now();
        for i in 0..self.agents.len() {
            let Some(v) = self.swarm.vehicle_mut(i) else {
                continue;
            };
            let (sys, comp) = (v.system_id(), v.component_id());
            let msgs: Vec<_> = v.drain_outgoing().collect();
            for m in &msgs {
                self.agents[i].handle_mavlink(u32::from(sys), comp, m, now);
            }
            if now >= self.agents[i].poll_timeout() {
                self.agents[i].handle_timeout(now);
            }
            self.drain(i, now, out);
        }
        self.check_truth(now);
        self.swap_batteries(now, out);
        if now >= self.next_frame {
            self.next_frame = now + self.frame_period;
            self.camera(now, out);
        }
    }

    fn camera(&mut self, now: MissionTime, out: &mut Vec<Envelope>) {
        for i in 0..self.agents.len() {
            let Some(t) = self.swarm.truth(i) else {
                continue;
            };
            if !t.armed || t.landed || t.position.alt_rel_m < 5.0 {
                continue;
            }
            let pose = CameraPose {
                position: t.position,
                heading_deg: t.yaw_deg,
                gimbal_pitch_deg: -90.0,
            };
            let dets = self.cams[i].observe(&self.world, &pose);
            for d in dets {
                self.detections += 1;
                self.clue_n[i] += 1;
                let clue = ClueId::from_drone(&self.drones[i], self.clue_n[i]);
                let seen = match d.source {
                    DetectionSource::Object(k) => {
                        match self.world.objects().get(k).map(|o| &o.kind) {
                            Some(WorldObjectKind::Person) => Seen::Person,
                            Some(WorldObjectKind::Clue { relevant }) => Seen::Clue {
                                relevant: *relevant,
                            },
                            None => Seen::FalsePositive,
                        }
                    }
                    DetectionSource::FalsePositive => Seen::FalsePositive,
                };
                if seen == Seen::Person && self.person_first_seen.is_none() {
                    self.person_first_seen = Some(now);
                }
                if seen == (Seen::Clue { relevant: true })
                    && self.relevant_clue_first_seen.is_none()
                {
                    self.relevant_clue_first_seen = Some(now);
                }
                self.truth_of.insert(clue.clone(), seen);
                let report = d.to_clue_report(clue, self.drones[i].clone(), now);
                self.agents[i].handle_detection(report, now);
                self.drain(i, now, out);
            }
        }
    }

    fn check_truth(&mut self, now: MissionTime) {
        for i in 0..self.agents.len() {
            let Some(t) = self.swarm.truth(i) else {
                continue;
            };
            let airborne = t.armed && !t.landed;
            if airborne {
                self.ever_airborne = true;
                let e = [t.enu.e, t.enu.n];
                if let Some(p) = self.last_pos[i] {
                    self.distance_m[i] += (e[0] - p[0]).hypot(e[1] - p[1]);
                }
                self.last_pos[i] = Some(e);
            } else {
                self.last_pos[i] = None;
            }
            let mut what = Vec::new();
            if airborne {
                let p = Coord {
                    x: t.position.lon,
                    y: t.position.lat,
                };
                if !self.fence.contains(&p) {
                    what.push("outside the geofence".to_string());
                }
                if t.position.alt_rel_m > self.max_alt_rel_m + 1.0 {
                    what.push(format!("altitude {:.0} m", t.position.alt_rel_m));
                }
                if t.battery_pct <= 0.0 {
                    what.push("battery exhausted".to_string());
                }
            }
            let breach = !what.is_empty();
            if breach && !self.in_breach[i] {
                self.breaches.push(Breach {
                    drone: i,
                    t_s: now.as_secs_f64(),
                    what: what.join(", "),
                });
            }
            self.in_breach[i] = breach;
        }
    }

    fn drain(&mut self, i: usize, now: MissionTime, out: &mut Vec<Envelope>) {
        let a = &mut self.agents[i];
        while a.poll_journal().is_some() {}
        while let Some(m) = a.poll_mavlink(now) {
            let h = MavHeader {
                system_id: (i + 1) as u32,
                component_id: 191,
                sequence: self.mav_seq,
            };
            self.mav_seq = self.mav_seq.wrapping_add(1);
            self.swarm.handle_mavlink(i, h, &m);
        }
        while let Some(p) = a.poll_mqtt(now) {
            if let Ok(env) = cairn_proto::decode(&p.payload) {
                out.push(env);
            }
        }
        while let Some(r) = a.poll_log() {
            if r.topic == "/envelope/decision" {
                self.refusals.observe(i, &r.data, now);
            } else if r.topic == "/planner/decision" {
                let c = &mut self.planner;
                match r.data["action"]["action"].as_str() {
                    Some("ignore") => c.ignore += 1,
                    Some("report") => c.report += 1,
                    Some("inspect") => c.inspect += 1,
                    Some("request_help") => c.request_help += 1,
                    Some("defer_to_human") => c.defer_to_human += 1,
                    Some("merge") => c.merge += 1,
                    _ => {}
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn a_refused_move_repeated_is_one_run_until_a_command_is_approved() {
        let t = |s: u64| MissionTime::from_secs_f64(s as f64);
        let refused = json!({ "refused": { "kind": "goto" }, "reason": "outside the geofence" });
        let mut tr = RefusalTracker::new(2);
        for s in (0..=90).step_by(5) {
            tr.observe(1, &refused, t(100 + s));
        }
        let l = tr.longest.clone().expect("a run");
        assert_eq!((l.drone, l.refusals, l.seconds), (1, 19, 90.0));
        // An approved command ends the run; a new one starts from zero.
        tr.observe(0, &refused, t(300));
        tr.observe(0, &json!({ "approved": "goto", "reason": "ok" }), t(301));
        tr.observe(0, &refused, t(302));
        // A gap longer than REFUSAL_GAP, or another reason, starts a new run too.
        tr.observe(0, &refused, t(330));
        tr.observe(0, &json!({ "refused": {}, "reason": "too high" }), t(331));
        assert_eq!(tr.longest.map(|l| l.seconds), Some(90.0));
        let mut tr = RefusalTracker::new(1);
        tr.observe(0, &refused, t(0));
        tr.observe(0, &json!({ "event": "envelope_armed" }), t(1));
        tr.observe(0, &refused, t(8));
        assert_eq!(
            tr.longest.map(|l| l.seconds),
            Some(8.0),
            "other records do not end a run"
        );
    }
}
