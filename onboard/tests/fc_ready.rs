//! The agent core against `cairn-sim` in lockstep (MAVLink in memory, one virtual clock):
//! it arms only once the flight controller reports ready (issue 20). The simulated PX4 and
//! ArduPilot report a home position at boot but have no position estimate until their EKF
//! has aligned with the GPS (10 s and 20 s), and refuse to arm before it.

#![cfg(not(target_arch = "aarch64"))]
#![allow(clippy::unwrap_used, clippy::expect_used, deprecated)]

use cairn_onboard::agent::{Agent, LogRecord};
use cairn_onboard::config::OnboardConfig;
use cairn_onboard::mission::MissionState;
use cairn_proto::topics::{self, Channel};
use cairn_proto::{
    DroneId, EnuFrame, Envelope, GeoPoint, GeoPolygon, Message, MessageId, MissionId, MissionTime,
    NodeId, TaskAssignment, TaskId, TaskKind,
};
use cairn_sim::config::Flavour;
use cairn_sim::{SimConfig, Swarm};
use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::{MavCmd, MavMessage};
use std::time::Duration;

fn drone() -> DroneId {
    DroneId::new("uav-1").unwrap()
}
fn mission() -> MissionId {
    MissionId::new("m-ready").unwrap()
}

/// One agent and one simulated vehicle on one clock.
struct Harness {
    agent: Agent,
    swarm: Swarm,
    frame: EnuFrame,
    logs: Vec<LogRecord>,
    /// Every arm command the agent sent, with the sim's time and whether the vehicle had a
    /// position estimate then.
    arm_sent: Vec<(MissionTime, bool)>,
    next_id: u128,
    seq: u8,
}

impl Harness {
    fn new(flavour: Flavour, tweak: impl FnOnce(&mut SimConfig, &mut OnboardConfig)) -> Self {
        let mut sc = SimConfig {
            vehicles: 1,
            flavour,
            ..SimConfig::default()
        };
        let mut cfg = OnboardConfig::new(drone(), mission());
        let dir = std::env::temp_dir().join("cairn-fc-ready-unused");
        cfg.gcs.outbox_dir = dir.join("outbox");
        cfg.log.dir = dir.join("logs");
        cfg.flight.takeoff_alt_m = 20.0;
        tweak(&mut sc, &mut cfg);
        let swarm = Swarm::new(sc).unwrap();
        let home = swarm.vehicle(0).unwrap().home();
        let frame = EnuFrame::new(GeoPoint::new(home.lat, home.lon, home.alt_amsl_m, 0.0));
        let corner = |e: f64, n: f64| frame.enu_to_latlon(&cairn_proto::Enu::new(e, n, 0.0));
        cfg.safety.inclusion = vec![GeoPolygon::new(vec![
            corner(-400.0, -400.0),
            corner(400.0, -400.0),
            corner(400.0, 400.0),
            corner(-400.0, 400.0),
        ])];
        cfg.validate().unwrap();
        let mut agent = Agent::new(cfg, 7);
        agent.handle_mqtt_connected(true, MissionTime::ZERO);
        Self {
            agent,
            swarm,
            frame,
            logs: Vec::new(),
            arm_sent: Vec::new(),
            next_id: 1,
            seq: 0,
        }
    }

    fn now(&self) -> MissionTime {
        self.swarm.now()
    }

    fn send_task(&mut self, id: &str, kind: TaskKind) {
        self.next_id += 1;
        let env = Envelope::new(
            MessageId::from_u128(self.next_id),
            NodeId::Gcs,
            self.next_id as u64,
            self.now(),
            Message::TaskAssignment(TaskAssignment {
                task: TaskId::new(id).unwrap(),
                drone: drone(),
                kind,
                priority: 1,
                strategy: None,
                rationale: "test".into(),
                preempt: false,
            }),
        );
        let topic = topics::drone_topic(&mission(), &drone(), Channel::Tasks);
        let now = self.now();
        self.agent
            .handle_mqtt(&topic, &cairn_proto::encode(&env), now);
        self.drain(now);
    }

    fn step(&mut self) {
        self.swarm.step(Duration::from_millis(20));
        let now = self.now();
        let v = self.swarm.vehicle_mut(0).unwrap();
        let (sys, comp) = (v.system_id(), v.component_id());
        let msgs: Vec<MavMessage> = v.drain_outgoing().collect();
        for m in &msgs {
            self.agent.handle_mavlink(u32::from(sys), comp, m, now);
        }
        if now >= self.agent.poll_timeout() {
            self.agent.handle_timeout(now);
        }
        self.drain(now);
    }

    fn drain(&mut self, now: MissionTime) {
        while self.agent.poll_journal().is_some() {}
        while let Some(m) = self.agent.poll_mavlink(now) {
            if let MavMessage::COMMAND_LONG(c) = &m
                && c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM
                && c.param1 >= 0.5
            {
                let ready = self.swarm.truth(0).unwrap().position_estimate;
                self.arm_sent.push((now, ready));
            }
            let h = MavHeader {
                system_id: 1,
                component_id: 191,
                sequence: self.seq,
            };
            self.seq = self.seq.wrapping_add(1);
            self.swarm.handle_mavlink(0, h, &m);
        }
        while self.agent.poll_mqtt(now).is_some() {}
        while let Some(r) = self.agent.poll_log() {
            if matches!(
                r.topic,
                "/mission/transition" | "/mission/preflight" | "/mavlink/statustext"
            ) || (r.topic == "/mavlink/command" && r.data["ok"] == false)
            {
                self.logs.push(r);
            }
        }
    }

    fn run_until(&mut self, secs: f64, mut f: impl FnMut(&Self) -> bool) -> bool {
        let end = self.now() + Duration::from_secs_f64(secs);
        while self.now() < end {
            self.step();
            if f(self) {
                return true;
            }
        }
        false
    }

    fn refusals(&self) -> usize {
        self.logs
            .iter()
            .filter(|r| {
                (r.topic == "/mavlink/statustext"
                    && r.data["text"]
                        .as_str()
                        .is_some_and(|t| t.starts_with("Arm")))
                    || (r.topic == "/mavlink/command" && r.data["command"] == "arm")
            })
            .count()
    }
}

/// The agent waits in `preflight`, saying why, while the flight controller has no position
/// estimate; it sends ARM only once the vehicle reports ready, and the vehicle never refuses.
fn arms_only_when_ready(flavour: Flavour, align_s: f64) {
    let mut h = Harness::new(flavour, |_, _| {});
    let at = h.frame.to_geo(&cairn_proto::Enu::new(0.0, 0.0, 20.0));
    h.send_task(
        "hold",
        TaskKind::WaypointPath {
            waypoints: vec![GeoPoint::new(at.lat, at.lon, at.alt_amsl_m, 20.0)],
            speed_m_s: None,
        },
    );
    let armed = h.run_until(align_s + 30.0, |h| h.swarm.truth(0).unwrap().armed);
    assert!(armed, "{flavour:?} never armed: {:#?}", h.logs);
    eprintln!(
        "{flavour:?}: estimate at {align_s} s, {} ARM command(s), the first at {:.1} s; {} refused by the vehicle",
        h.arm_sent.len(),
        h.arm_sent.first().map_or(f64::NAN, |a| a.0.as_secs_f64()),
        h.swarm.vehicle(0).unwrap().stats.arm_refused
    );
    assert!(!h.arm_sent.is_empty());
    assert!(
        h.arm_sent.iter().all(|(_, ready)| *ready),
        "{flavour:?}: ARM sent before the flight controller was ready: {:?}",
        h.arm_sent
    );
    let first = h.arm_sent[0].0.as_secs_f64();
    assert!(
        first >= align_s && first < align_s + 5.0,
        "{flavour:?}: first ARM at {first} s, estimate at {align_s} s"
    );
    assert_eq!(h.swarm.vehicle(0).unwrap().stats.arm_refused, 0);
    assert_eq!(h.refusals(), 0, "{flavour:?}: {:#?}", h.logs);
    // While it waited, the agent said why, once per reason, in `preflight`.
    let waits: Vec<String> = h
        .logs
        .iter()
        .filter(|r| r.topic == "/mission/preflight" && r.data["event"] == "waiting")
        .map(|r| r.data["reason"].as_str().unwrap_or("").to_string())
        .collect();
    assert!(
        waits.iter().any(|w| w.contains("position estimate")),
        "{flavour:?}: {waits:?}"
    );
    let mut dedup = waits.clone();
    dedup.dedup();
    assert_eq!(dedup, waits, "each reason is logged once");
    assert!(h.run_until(60.0, |h| h.agent.mission_state()
        == MissionState::AwaitingTask
        || h.agent.mission_state() == MissionState::ExecutingTask
        || h.agent.mission_state() == MissionState::Transit));
}

#[test]
fn ardupilot_arms_only_when_its_ekf_has_a_position() {
    arms_only_when_ready(Flavour::ArduPilot, 20.0);
}

#[test]
fn px4_arms_only_when_its_prearm_checks_pass() {
    arms_only_when_ready(Flavour::Px4, 10.0);
}
