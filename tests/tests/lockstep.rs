//! The agent core against the simulated PX4 and ArduPilot autopilots, lockstep on one
//! virtual clock (MAVLink in memory, no sockets).

use cairn::{Lockstep, task};
use cairn_onboard::mission::MissionState;
use cairn_onboard::safety::FailsafeAction;
use cairn_proto::{Message, MissionCommand, TaskKind, TaskState};
use cairn_sim::config::Flavour;

fn dist_home(h: &Lockstep) -> f64 {
    let t = h.truth();
    t.enu.e.hypot(t.enu.n)
}

fn fly_mission(flavour: Flavour) {
    let mut h = Lockstep::new(flavour, |_| {}, |_, _| {});
    let wps = vec![h.geo.at(100.0, 100.0, 25.0), h.geo.at(-100.0, 150.0, 30.0)];
    h.send(task(
        "t1",
        TaskKind::WaypointPath {
            waypoints: wps,
            speed_m_s: Some(8.0),
        },
        false,
    ));
    h.send(task(
        "t2",
        TaskKind::Hold {
            duration_s: Some(10.0),
        },
        false,
    ));
    h.send(task("t3", TaskKind::ReturnHome, false));
    let landed = h.run_until(400.0, |h| h.agent.mission_state() == MissionState::Landed);
    let tr = h.transitions();
    assert!(
        landed,
        "{flavour:?} did not land: {tr:?}\n{:#?}",
        h.logs.iter().rev().take(10).collect::<Vec<_>>()
    );
    for s in [
        "preflight",
        "arming",
        "takeoff",
        "transit",
        "executing_task",
        "awaiting_task",
        "returning_home",
        "landing",
        "landed",
    ] {
        assert!(tr.iter().any(|t| t == s), "{flavour:?}: no `{s}` in {tr:?}");
    }
    // The autopilot disarms itself a moment after touchdown.
    assert!(
        h.run_until(20.0, |h| !h.truth().armed),
        "{flavour:?} still armed"
    );
    assert!(h.truth().landed);
    assert!(
        dist_home(&h) < 5.0,
        "{flavour:?} landed {:.1} m from home",
        dist_home(&h)
    );
    let st = h.task_statuses();
    let t1 = st
        .iter()
        .find(|s| s.task.as_str() == "t1" && s.state == TaskState::Completed)
        .expect("t1 completed");
    assert_eq!(t1.progress, 1.0);
    assert!(t1.distance_flown_m > 200.0, "{}", t1.distance_flown_m);
    assert!(
        st.iter()
            .any(|s| s.task.as_str() == "t2" && s.state == TaskState::Completed),
        "hold task completed"
    );
    // Never LOITER on ArduPilot; PX4 flew OFFBOARD.
    let modes: Vec<String> = h
        .published
        .iter()
        .filter_map(|(_, e)| {
            if let Message::Telemetry(t) = &e.message {
                Some(t.flight_mode.clone())
            } else {
                None
            }
        })
        .collect();
    match flavour {
        Flavour::ArduPilot => {
            assert!(modes.iter().any(|m| m == "GUIDED"));
            assert!(!modes.iter().any(|m| m == "LOITER"), "{modes:?}");
        }
        Flavour::Px4 => assert!(modes.iter().any(|m| m == "OFFBOARD"), "{modes:?}"),
    }
}

#[test]
fn px4_takeoff_waypoints_hold_return_land() {
    fly_mission(Flavour::Px4);
}

#[test]
fn ardupilot_takeoff_waypoints_hold_return_land() {
    fly_mission(Flavour::ArduPilot);
}

#[test]
fn task_through_exclusion_zone_is_refused_and_never_flown() {
    for flavour in [Flavour::Px4, Flavour::ArduPilot] {
        let mut h = Lockstep::new(flavour, |_| {}, |_, _| {});
        h.send(task(
            "t0",
            TaskKind::Hold {
                duration_s: Some(1.0),
            },
            false,
        ));
        assert!(h.run_until(120.0, |h| h.agent.mission_state()
            == MissionState::AwaitingTask));
        // Straight through the exclusion zone at 150..250 m east.
        let through = vec![h.geo.at(350.0, 0.0, 25.0)];
        h.send(task(
            "bad1",
            TaskKind::WaypointPath {
                waypoints: through,
                speed_m_s: None,
            },
            false,
        ));
        // Outside the inclusion area.
        h.send(task(
            "bad2",
            TaskKind::WaypointPath {
                waypoints: vec![h.geo.at(0.0, 600.0, 25.0)],
                speed_m_s: None,
            },
            false,
        ));
        h.run_until(30.0, |_| false);
        let st = h.task_statuses();
        let reason = |id: &str| {
            st.iter()
                .find_map(|s| match &s.state {
                    TaskState::Rejected { reason } if s.task.as_str() == id => Some(reason.clone()),
                    _ => None,
                })
                .unwrap_or_else(|| panic!("{id} not rejected: {st:?}"))
        };
        assert!(
            reason("bad1").contains("crosses exclusion zone 0"),
            "{}",
            reason("bad1")
        );
        assert!(reason("bad2").contains("geofence"), "{}", reason("bad2"));
        // Beyond task_status: an alert to the GCS and the flight log, each task once.
        for id in ["bad1", "bad2"] {
            let alerts = alerts(&h, &format!("task {id} refused"));
            assert_eq!(alerts.len(), 1, "{id}: {alerts:?}");
        }
        let s = summarize(&h);
        assert_eq!(s.refusals.len(), 2, "{:?}", s.refusals);
        assert!(s.refusals[0].contains("exclusion zone"), "{:?}", s.refusals);
        let t = h.truth();
        assert!(
            t.enu.e < 100.0 && t.enu.n.abs() < 50.0,
            "{flavour:?} moved: {:?}",
            t.enu
        );
    }
}

#[test]
fn battery_reserve_cuts_a_long_task_short_and_lands_with_reserve() {
    for flavour in [Flavour::Px4, Flavour::ArduPilot] {
        // A small battery: ~12 minutes of hover.
        let mut h = Lockstep::new(
            flavour,
            |s| s.battery.capacity_wh = 150.0,
            |_, c| c.safety.battery_reserve_pct = 30.0,
        );
        let area = h.geo.rect(-350.0, 100.0, 350.0, 350.0);
        h.send(task(
            "sweep",
            TaskKind::AreaSweep {
                area,
                pattern: cairn_proto::SweepPattern::Lawnmower {
                    spacing_m: 25.0,
                    heading_deg: 90.0,
                },
                altitude_rel_m: 30.0,
                speed_m_s: None,
            },
            false,
        ));
        let landed = h.run_until(1200.0, |h| {
            matches!(h.agent.mission_state(), MissionState::Landed)
        });
        let t = h.truth();
        assert!(
            landed,
            "{flavour:?} did not land: {:?} battery {:.1}",
            h.transitions(),
            t.battery_pct
        );
        let st = h.task_statuses();
        let aborted = st
            .iter()
            .find(|s| s.task.as_str() == "sweep" && matches!(s.state, TaskState::Aborted { .. }))
            .expect("sweep aborted");
        assert!(
            aborted.progress < 1.0 && aborted.progress > 0.0,
            "{aborted:?}"
        );
        let failsafe = h
            .logs
            .iter()
            .find(|r| r.topic == "/envelope/failsafe")
            .expect("failsafe logged");
        assert!(
            failsafe.data["reason"]
                .as_str()
                .unwrap_or("")
                .contains("battery_reserve"),
            "{failsafe:?}"
        );
        assert!(
            t.battery_pct >= 30.0,
            "{flavour:?} landed with {:.1} %",
            t.battery_pct
        );
        assert!(
            dist_home(&h) < 10.0,
            "{flavour:?} landed {:.0} m from home",
            dist_home(&h)
        );
    }
}

#[test]
fn flight_controller_link_loss_then_configured_action_on_regain() {
    for flavour in [Flavour::Px4, Flavour::ArduPilot] {
        let mut h = Lockstep::new(
            flavour,
            |_| {},
            |_, c| c.autopilot.on_link_regained = cairn_onboard::safety::FailsafeAction::Rtl,
        );
        h.send(task(
            "t1",
            TaskKind::WaypointPath {
                waypoints: vec![h.geo.at(0.0, 300.0, 25.0)],
                speed_m_s: Some(6.0),
            },
            false,
        ));
        assert!(
            h.run_until(120.0, |h| h.agent.mission_state() == MissionState::Transit
                && h.truth().enu.n > 50.0)
        );
        h.fc_link = false;
        assert!(
            h.run_until(10.0, |h| !h.agent.autopilot().link_up()),
            "link loss detected"
        );
        assert_eq!(h.agent.mission_state(), MissionState::Failsafe);
        h.run_until(5.0, |_| false);
        h.fc_link = true;
        // On regain the agent commands RTL, and the aircraft comes home and lands.
        assert!(
            h.run_until(10.0, |h| h.truth().mode_name == "RTL"),
            "{flavour:?}: mode {}",
            h.truth().mode_name
        );
        assert!(
            h.run_until(300.0, |h| h.truth().landed && !h.truth().armed),
            "{flavour:?} did not land"
        );
        assert!(dist_home(&h) < 10.0);
        assert!(
            h.logs
                .iter()
                .any(|r| r.topic == "/link" && r.data["event"] == "lost")
        );
    }
}

#[test]
fn gcs_link_loss_continues_then_holds_then_returns_home() {
    let mut h = Lockstep::new(Flavour::Px4, |_| {}, |_, _| {});
    h.send(task(
        "t1",
        TaskKind::WaypointPath {
            waypoints: vec![h.geo.at(0.0, 350.0, 25.0), h.geo.at(-300.0, 350.0, 25.0)],
            speed_m_s: Some(5.0),
        },
        false,
    ));
    assert!(h.run_until(120.0, |h| h.agent.mission_state() == MissionState::Transit));
    let now = h.now();
    h.agent.handle_mqtt_connected(false, now);
    let lost_at = h.now();
    // Continue for 10 s: still flying the task.
    h.run_until(9.0, |_| false);
    assert!(matches!(
        h.agent.mission_state(),
        MissionState::Transit | MissionState::ExecutingTask
    ));
    // Then hold.
    assert!(h.run_until(3.0, |h| h.agent.mission_state() == MissionState::Failsafe));
    let held_at = h.now();
    assert!((held_at.since(lost_at).as_secs_f64() - 10.0).abs() < 0.5);
    let hold_n = h.truth().enu.n;
    let mut max_n = hold_n;
    h.run_until(8.0, |h| {
        max_n = max_n.max(h.truth().enu.n);
        false
    });
    // It brakes and comes back to the hold point instead of flying on to the waypoint at 350 m.
    let t = h.truth();
    assert!(
        max_n < hold_n + 30.0 && (t.enu.n - hold_n).abs() < 15.0,
        "hold at {hold_n:.0} m, max {max_n:.0} m, now {:.0} m",
        t.enu.n
    );
    // Then RTL at 20 s.
    assert!(
        h.run_until(5.0, |h| h.truth().mode_name == "RTL"),
        "mode {}",
        h.truth().mode_name
    );
    let stages: Vec<_> = h
        .logs
        .iter()
        .filter(|r| r.topic == "/gcs/link_loss")
        .map(|r| r.data["stage"]["stage"].clone())
        .collect();
    assert_eq!(
        stages,
        vec![serde_json::json!("hold"), serde_json::json!("final")]
    );
    // Both failsafes are in the log's failsafe count, and the GCS hears of them once the
    // link is back (store-and-forward alerts).
    let s = summarize(&h);
    assert_eq!(s.failsafes.len(), 2, "{:?}", s.failsafes);
    assert!(
        s.failsafes[0].contains("GCS link lost"),
        "{:?}",
        s.failsafes
    );
    let now = h.now();
    h.agent.handle_mqtt_connected(true, now);
    h.run_until(3.0, |_| false);
    let a = alerts(&h, "GCS link lost");
    assert_eq!(a.len(), 2, "{a:?}");
    assert!(a[0].starts_with("failsafe hold"), "{a:?}");
}

#[test]
fn a_link_loss_hold_clears_when_the_gcs_link_is_back_and_the_drone_takes_tasks_again() {
    let mut h = Lockstep::new(Flavour::ArduPilot, |_| {}, |_, _| {});
    h.send(task(
        "t1",
        TaskKind::WaypointPath {
            waypoints: vec![h.geo.at(0.0, 350.0, 25.0)],
            speed_m_s: Some(5.0),
        },
        false,
    ));
    assert!(h.run_until(120.0, |h| h.agent.mission_state() == MissionState::Transit));
    let now = h.now();
    h.agent.handle_mqtt_connected(false, now);
    // The hold starts at 10 s; the link is back at 15 s, before the final action at 20 s.
    assert!(h.run_until(12.0, |h| h.agent.mission_state() == MissionState::Failsafe));
    h.run_until(5.0, |_| false);
    assert_eq!(h.agent.mission_state(), MissionState::Failsafe);
    let now = h.now();
    h.agent.handle_mqtt_connected(true, now);
    h.run_until(1.0, |_| false);
    assert_eq!(h.agent.mission_state(), MissionState::AwaitingTask);
    assert!(
        h.logs.iter().any(|r| r.topic == "/envelope/failsafe"
            && r.data["event"] == "cleared"
            && r.data["by"] == "GCS link regained"),
        "{:?}",
        h.logs
    );
    // The GCS re-plans: a new task is flown, and the policy's RTL never comes.
    h.send(task(
        "t2",
        TaskKind::WaypointPath {
            waypoints: vec![h.geo.at(-100.0, 100.0, 25.0)],
            speed_m_s: Some(8.0),
        },
        false,
    ));
    assert!(h.run_until(60.0, |h| {
        let t = h.truth();
        (t.enu.e + 100.0).hypot(t.enu.n - 100.0) < 10.0
    }));
    assert_ne!(h.truth().mode_name, "RTL");
}

#[test]
fn a_recall_during_a_failsafe_hold_flies_home() {
    // A crew that configured the battery reserve to hold (not RTL) and set it high: the
    // envelope latches a hold mid-task, and only the GCS's recall can bring the drone back.
    let mut h = Lockstep::new(
        Flavour::Px4,
        |_| {},
        |_, c| {
            c.safety.actions.battery_reserve = FailsafeAction::Hold;
            c.safety.battery_reserve_pct = 85.0;
        },
    );
    h.send(task(
        "long",
        TaskKind::WaypointPath {
            waypoints: vec![h.geo.at(0.0, 300.0, 30.0), h.geo.at(-300.0, 300.0, 30.0)],
            speed_m_s: Some(3.0),
        },
        false,
    ));
    assert!(
        h.run_until(900.0, |h| h.agent.mission_state() == MissionState::Failsafe),
        "no failsafe hold: battery {:.0} %",
        h.truth().battery_pct
    );
    let held = h.truth().enu;
    h.run_until(20.0, |_| false);
    // It waits where it is: the latched hold does not clear by itself.
    assert_eq!(h.agent.mission_state(), MissionState::Failsafe);
    assert!((h.truth().enu.n - held.n).abs() < 15.0);
    h.send(Message::MissionCommand(MissionCommand::ReturnHome));
    assert!(
        h.run_until(5.0, |h| h.truth().mode_name == "RTL"),
        "mode {}",
        h.truth().mode_name
    );
    assert!(
        h.logs.iter().any(|r| r.topic == "/envelope/failsafe"
            && r.data["event"] == "escalated"
            && r.data["action"] == "rtl"),
        "{:?}",
        h.logs
    );
    assert!(h.run_until(240.0, |h| h.truth().landed));
    assert!(
        dist_home(&h) < 10.0,
        "landed {:.0} m from home",
        dist_home(&h)
    );
}

#[test]
fn a_failed_journal_alerts_the_gcs_once_per_outage_and_its_recovery_too() {
    let mut h = Lockstep::new(Flavour::Px4, |_| {}, |_, _| {});
    h.run_until(2.0, |_| false);
    let now = h.now();
    for _ in 0..3 {
        h.agent
            .journal_failed("No space left on device (os error 28)".into(), now);
    }
    assert!(h.agent.journal_down());
    h.run_until(1.0, |_| false);
    let down = alerts(&h, "outbox journal write failed");
    assert_eq!(down.len(), 1, "{down:?}");
    assert!(down[0].contains("No space left on device"), "{down:?}");
    assert_eq!(h.agent.stats().journal_failures, 3);
    let now = h.now();
    h.agent.journal_recovered(4, now);
    h.run_until(1.0, |_| false);
    assert!(!h.agent.journal_down());
    assert_eq!(alerts(&h, "outbox journal writable again").len(), 1);
}

/// Alert texts the agent published that contain `text`.
fn alerts(h: &Lockstep, text: &str) -> Vec<String> {
    h.published
        .iter()
        .filter_map(|(_, e)| match &e.message {
            cairn_proto::Message::Alert(a) if a.text.contains(text) => Some(a.text.clone()),
            _ => None,
        })
        .collect()
}

/// The agent's log records as `cairn-onboard log summarize` reads them from the MCAP file.
#[allow(clippy::unwrap_used)]
fn summarize(h: &Lockstep) -> cairn_onboard::flight_log::Summary {
    let dir = tempfile::tempdir().unwrap();
    let mut log = cairn_onboard::flight_log::FlightLog::create(dir.path(), "uav-1", "t").unwrap();
    for r in &h.logs {
        log.write(r).unwrap();
    }
    let path = log.finish().unwrap();
    cairn_onboard::flight_log::summarize(&path).unwrap()
}

#[test]
fn malformed_and_misrouted_mqtt_is_rejected_with_reason() {
    let mut h = Lockstep::new(Flavour::Px4, |_| {}, |_, _| {});
    let now = h.now();
    let topic = cairn_proto::topics::drone_topic(
        &cairn::mission_id(),
        &cairn::drone_id(),
        cairn_proto::topics::Channel::Tasks,
    );
    h.agent.handle_mqtt(&topic, b"{not json", now);
    h.agent
        .handle_mqtt("cairn/v1/other-mission/uav-1/tasks", b"{}", now);
    let cmd = cairn::gcs_envelope(99, 1, now, Message::MissionCommand(MissionCommand::Start));
    h.agent.handle_mqtt(&topic, &cairn_proto::encode(&cmd), now); // right message, wrong channel
    h.step();
    let reasons: Vec<String> = h
        .logs
        .iter()
        .filter(|r| r.topic == "/rejected")
        .filter_map(|r| r.data["reason"].as_str().map(str::to_string))
        .collect();
    assert_eq!(reasons.len(), 3, "{reasons:?}");
    assert!(reasons[0].contains("undecodable payload"), "{}", reasons[0]);
    assert!(reasons[1].contains("not ours"), "{}", reasons[1]);
    assert!(
        reasons[2].contains("on the `tasks` channel"),
        "{}",
        reasons[2]
    );
    assert_eq!(
        h.agent.mission_state(),
        MissionState::Idle,
        "nothing acted on"
    );
    assert_eq!(h.agent.stats.mqtt_rejected, 3);
    // A repeated message id is processed once.
    let t = cairn::gcs_envelope(
        1234,
        2,
        now,
        task("dup", TaskKind::Hold { duration_s: None }, false),
    );
    h.agent.handle_mqtt(&topic, &cairn_proto::encode(&t), now);
    h.agent.handle_mqtt(&topic, &cairn_proto::encode(&t), now);
    assert_eq!(h.agent.stats.mqtt_duplicates, 1);
}

/// An inspection the envelope will not fly (the look-point is outside the geofence) ends at
/// once and the drone goes back to its task, instead of repeating a refused move until the
/// battery sends it home (seen on real maps: 234 refusals in 20 minutes).
#[test]
fn a_refused_inspection_ends_and_the_drone_resumes_its_task() {
    for flavour in [Flavour::Px4, Flavour::ArduPilot] {
        let mut h = Lockstep::new(flavour, |_| {}, |_, _| {});
        let wps = vec![h.geo.at(-300.0, 0.0, 25.0), h.geo.at(-300.0, 300.0, 25.0)];
        h.send(task(
            "t1",
            TaskKind::WaypointPath {
                waypoints: wps,
                speed_m_s: Some(8.0),
            },
            false,
        ));
        assert!(
            h.run_until(120.0, |h| h.agent.mission_state()
                == MissionState::ExecutingTask),
            "{flavour:?}: {:?}",
            h.transitions()
        );
        // 600 m north: outside the ±400 m inclusion area.
        let outside = h.geo.at(0.0, 600.0, 25.0).latlon();
        let now = h.now();
        h.agent.request_inspect(outside, now).unwrap();
        let refused_before = h.agent.stats.commands_refused;
        h.run_until(10.0, |_| false);
        assert_ne!(
            h.agent.mission_state(),
            MissionState::Inspecting,
            "{flavour:?}: {:?}",
            h.transitions()
        );
        assert_eq!(h.agent.stats.inspections_abandoned, 1, "{flavour:?}");
        assert!(
            h.agent.stats.commands_refused - refused_before <= 2,
            "{flavour:?}: {} refusals",
            h.agent.stats.commands_refused - refused_before
        );
        let abandoned = h.logs.iter().any(|r| {
            r.topic == "/mission/transition"
                && r.data["cause"].as_str().is_some_and(|c| {
                    c.starts_with("inspection abandoned") && c.contains("geofence")
                })
        });
        assert!(abandoned, "{flavour:?}: {:?}", h.transitions());
        // Back on the task, which completes.
        assert!(
            h.run_until(200.0, |h| h
                .task_statuses()
                .iter()
                .any(|s| s.task.as_str() == "t1" && s.state == TaskState::Completed)),
            "{flavour:?}: t1 never completed: {:?}",
            h.transitions()
        );
    }
}
