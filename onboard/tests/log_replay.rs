//! `cairn-onboard log replay` (issue 15): a lockstep flight against `cairn-sim` (take off, fly
//! out, detections for the Local Planner, acknowledgements, a rejected and a duplicate MQTT
//! message, an undecodable MAVLink frame, RTL, landing) writes every agent event into an MCAP
//! flight log; feeding its inputs back through a fresh core reproduces every output record,
//! and a log whose output or input was tampered with shows the first difference (exit 1).

#![cfg(not(target_arch = "aarch64"))]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use cairn_onboard::agent::Agent;
use cairn_onboard::agent::replay::{Logged, ReplayError, replay};
use cairn_onboard::config::OnboardConfig;
use cairn_onboard::flight_log::{FlightLog, read_records, summarize};
use cairn_onboard::mission::MissionState;
use cairn_proto::topics::{self, Channel};
use cairn_proto::{
    Ack, BoundingBox, ClueId, ClueReport, DroneId, Enu, EnuFrame, Envelope, GeoPoint, GeoPolygon,
    Message, MessageId, MissionCommand, MissionId, MissionTime, NodeId, TaskAssignment, TaskId,
    TaskKind,
};
use cairn_sim::config::Flavour;
use cairn_sim::{SimConfig, Swarm};
use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::MavMessage;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

fn drone() -> DroneId {
    DroneId::new("uav-1").unwrap()
}
fn mission() -> MissionId {
    MissionId::new("m-replay").unwrap()
}

struct Flight {
    agent: Agent,
    swarm: Swarm,
    frame: EnuFrame,
    log: FlightLog,
    next_id: u128,
    seq: u8,
}

impl Flight {
    fn new(flavour: Flavour, dir: &Path) -> Self {
        let swarm = Swarm::new(SimConfig {
            vehicles: 1,
            flavour,
            ..SimConfig::default()
        })
        .unwrap();
        let home = swarm.vehicle(0).unwrap().home();
        let frame = EnuFrame::new(GeoPoint::new(home.lat, home.lon, home.alt_amsl_m, 0.0));
        let mut cfg = OnboardConfig::new(drone(), mission());
        cfg.flight.takeoff_alt_m = 20.0;
        cfg.flight.return_alt_m = 20.0;
        cfg.flight.inspect_hold_s = 2.0;
        cfg.safety.inclusion = vec![GeoPolygon::new(
            [
                (-400.0, -400.0),
                (400.0, -400.0),
                (400.0, 400.0),
                (-400.0, 400.0),
            ]
            .iter()
            .map(|(e, n)| frame.enu_to_latlon(&Enu::new(*e, *n, 0.0)))
            .collect(),
        )];
        cfg.validate().unwrap();
        let mut agent = Agent::new(cfg.agent(), 7);
        agent.start_seq_epoch(3);
        agent.handle_mqtt_connected(true, MissionTime::ZERO);
        Self {
            agent,
            swarm,
            frame,
            log: FlightLog::create(dir, "uav-1", "replay").unwrap(),
            next_id: 1,
            seq: 0,
        }
    }

    fn now(&self) -> MissionTime {
        self.swarm.now()
    }

    fn gcs(&mut self, channel: Channel, message: Message) -> Vec<u8> {
        self.next_id += 1;
        let now = self.now();
        let env = Envelope::new(
            MessageId::from_u128(self.next_id),
            NodeId::Gcs,
            self.next_id as u64,
            now,
            message,
        );
        let payload = cairn_proto::encode(&env);
        let topic = topics::drone_topic(&mission(), &drone(), channel);
        self.agent.handle_mqtt(&topic, &payload, now);
        self.drain(now);
        payload
    }

    fn task(&mut self, id: &str, kind: TaskKind) {
        self.gcs(
            Channel::Tasks,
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
    }

    fn detection(&mut self, n: u32, c_cv: f64, east: f64) {
        let p = self.frame.to_geo(&Enu::new(east, 40.0, 0.0));
        let report = ClueReport {
            clue: ClueId::new(format!("uav-1:c{n}")).unwrap(),
            drone: drone(),
            detected_at: self.now(),
            label: "backpack".into(),
            bbox: BoundingBox {
                x: 10.0,
                y: 20.0,
                width: 30.5,
                height: 40.25,
                image_width: 640,
                image_height: 360,
            },
            c_cv,
            position: GeoPoint::new(p.lat, p.lon, p.alt_amsl_m, 0.0),
            error_radius_m: 4.2,
            description: Some("a red backpack".into()),
            attributes: [("colour".to_string(), "red".to_string())].into(),
            thumbnail: None,
            frames: 3,
        };
        let now = self.now();
        self.agent.handle_detection(report, now);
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

    /// As the shell does: journal, MAVLink, MQTT (the GCS acks each reliable message), log.
    fn drain(&mut self, now: MissionTime) {
        loop {
            while self.agent.poll_journal().is_some() {}
            while let Some(m) = self.agent.poll_mavlink(now) {
                let h = MavHeader {
                    system_id: 1,
                    component_id: 191,
                    sequence: self.seq,
                };
                self.seq = self.seq.wrapping_add(1);
                self.swarm.handle_mavlink(0, h, &m);
            }
            let mut acks = Vec::new();
            while let Some(p) = self.agent.poll_mqtt(now) {
                if let Ok(env) = cairn_proto::decode(&p.payload)
                    && p.qos == 1
                    && !matches!(env.message, Message::Presence(_))
                {
                    acks.push(env.id);
                }
            }
            while let Some(e) = self.agent.poll_event() {
                self.log.write_event(&e).unwrap();
            }
            if acks.is_empty() {
                break;
            }
            self.next_id += 1;
            let env = Envelope::new(
                MessageId::from_u128(self.next_id),
                NodeId::Gcs,
                self.next_id as u64,
                now,
                Message::Ack(Ack { messages: acks }),
            );
            let topic = topics::drone_topic(&mission(), &drone(), Channel::Acks);
            self.agent
                .handle_mqtt(&topic, &cairn_proto::encode(&env), now);
        }
    }

    fn run_until(&mut self, secs: f64, f: impl Fn(&Self) -> bool) -> bool {
        let end = self.now() + Duration::from_secs_f64(secs);
        while self.now() < end {
            self.step();
            if f(self) {
                return true;
            }
        }
        false
    }
}

/// Flies one lockstep flight and returns its finished flight log.
fn fly(flavour: Flavour, dir: &Path) -> PathBuf {
    let mut f = Flight::new(flavour, dir);
    let out = f.frame.to_geo(&Enu::new(0.0, 80.0, 20.0));
    f.task(
        "out",
        TaskKind::WaypointPath {
            waypoints: vec![GeoPoint::new(out.lat, out.lon, out.alt_amsl_m, 20.0)],
            speed_m_s: Some(8.0),
        },
    );
    let flying = f.run_until(60.0, |f| f.agent.mission_state() == MissionState::Transit);
    assert!(flying, "{flavour:?}: {:?}", f.agent.mission_state());
    // The Local Planner: a confident detection (inspect or report) and a weak one (ignore).
    f.detection(1, 0.9, 10.0);
    f.detection(2, 0.05, -30.0);
    // A rejected and a duplicate MQTT message, a non-UTF-8 payload, a bad MAVLink frame.
    let now = f.now();
    let wrong = topics::drone_topic(&mission(), &drone(), Channel::Telemetry);
    f.agent.handle_mqtt(&wrong, b"{}", now);
    let tasks = topics::drone_topic(&mission(), &drone(), Channel::Tasks);
    f.agent.handle_mqtt(&tasks, &[0xff, 0xfe, 0x00], now);
    f.agent.mavlink_decode_error("CRC mismatch".into(), now);
    let cmd = f.gcs(
        Channel::Commands,
        Message::MissionCommand(MissionCommand::Pause),
    );
    let commands = topics::drone_topic(&mission(), &drone(), Channel::Commands);
    f.agent.handle_mqtt(&commands, &cmd, now);
    f.drain(now);
    f.gcs(
        Channel::Commands,
        Message::MissionCommand(MissionCommand::Resume),
    );
    f.run_until(20.0, |_| false);
    f.gcs(
        Channel::Commands,
        Message::MissionCommand(MissionCommand::ReturnHome),
    );
    let landed = f.run_until(120.0, |f| f.agent.mission_state() == MissionState::Landed);
    assert!(landed, "{flavour:?}: {:?}", f.agent.mission_state());
    f.log.finish().unwrap()
}

fn cli_replay(files: &[&Path]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_cairn-onboard"))
        .args(["log", "replay"])
        .args(files)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
    )
}

/// Writes `records` as a flight log (a tampered copy).
fn write_log(dir: &Path, name: &str, records: &[Logged]) -> PathBuf {
    let mut log = FlightLog::create(dir, "uav-1", name).unwrap();
    for r in records {
        log.write(&cairn_onboard::agent::LogRecord {
            time: r.time,
            topic: Box::leak(r.topic.clone().into_boxed_str()),
            data: r.data.clone(),
        })
        .unwrap();
    }
    log.finish().unwrap()
}

fn a_lockstep_flight_replays_identically(flavour: Flavour) {
    let dir = tempfile::tempdir().unwrap();
    let path = fly(flavour, dir.path());
    let records = read_records(std::slice::from_ref(&path)).unwrap();
    let report = replay(&records, 5).unwrap();
    eprintln!("{flavour:?}: {report}");
    assert!(report.identical(), "{flavour:?}: {report}");
    assert_eq!(report.starts, 1);
    assert!(report.compared > 1000, "{report}");
    // Every kind of input was logged and replayed.
    let kinds: std::collections::BTreeSet<&str> = records
        .iter()
        .filter(|r| r.topic == "/agent/input")
        .filter_map(|r| r.data["input"].as_str())
        .collect();
    for k in [
        "start",
        "seq_epoch",
        "mqtt_connected",
        "mqtt",
        "mavlink",
        "mavlink_decode_error",
        "detection",
        "timeout",
        "outbox_send",
    ] {
        assert!(
            kinds.contains(k),
            "{flavour:?}: no `{k}` input in {kinds:?}"
        );
    }
    // The summary still reads the log.
    let s = summarize(&path).unwrap();
    assert!(
        s.transitions.iter().any(|t| t.contains("\"landed\"")),
        "{:?}",
        s.transitions
    );
    assert!(s.rejected >= 3, "{s}");
    assert!(s.per_topic["/clues"] >= 1, "{s}");
    let (code, out) = cli_replay(&[&path]);
    assert_eq!(code, 0, "{out}");
    assert!(out.starts_with("identical"), "{out}");
}

#[test]
fn an_ardupilot_lockstep_flight_replays_identically() {
    a_lockstep_flight_replays_identically(Flavour::ArduPilot);
}

#[test]
fn a_px4_lockstep_flight_replays_identically() {
    a_lockstep_flight_replays_identically(Flavour::Px4);
}

#[test]
fn a_tampered_log_shows_its_first_difference() {
    let dir = tempfile::tempdir().unwrap();
    let path = fly(Flavour::Px4, dir.path());
    let records = read_records(std::slice::from_ref(&path)).unwrap();

    // An output changed: exactly that record differs.
    let mut tampered = records.clone();
    let i = tampered
        .iter()
        .position(|r| r.topic == "/mission/transition")
        .unwrap();
    let original = tampered[i].data["cause"].clone();
    tampered[i].data["cause"] = "edited".into();
    let report = replay(&tampered, 5).unwrap();
    assert_eq!(report.different, 1, "{report}");
    let d = &report.differences[0];
    assert_eq!(d.logged.as_ref().unwrap().data["cause"], "edited");
    assert_eq!(d.replayed.as_ref().unwrap().data["cause"], original);
    let edited = write_log(dir.path(), "edited", &tampered);
    let (code, out) = cli_replay(&[&edited]);
    assert_eq!(code, 1, "{out}");
    assert!(out.starts_with("different: 1 of"), "{out}");
    assert!(out.contains("\"edited\""), "{out}");

    // An output removed: the replay produces it, the log has something else (or nothing).
    let mut dropped = records.clone();
    let j = dropped
        .iter()
        .position(|r| r.topic == "/mavlink/out")
        .unwrap();
    let gone = dropped.remove(j);
    let report = replay(&dropped, 5).unwrap();
    assert!(!report.identical());
    assert_eq!(report.differences[0].replayed.as_ref(), Some(&gone));

    // An input changed (the configured takeoff altitude): the flight differs from there on.
    let mut input = records.clone();
    input[0].data["config"]["flight"]["takeoff_alt_m"] = 25.0.into();
    let report = replay(&input, 5).unwrap();
    assert!(report.different > 10, "{report}");

    // A log that starts after the agent's start (a later file of the run) is refused.
    assert_eq!(replay(&records[1..], 5), Err(ReplayError::NoStart));
}
