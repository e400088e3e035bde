//! In-process tests of the autopilot cores through their MAVLink interface (no sockets).

#![allow(deprecated)]

use std::time::Duration;

use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::*;

use crate::autopilot::{Failsafe, FlightMode};
use crate::config::{Flavour, SimConfig};
use crate::swarm::Swarm;

const GCS: MavHeader = MavHeader {
    system_id: 255,
    component_id: 190,
    sequence: 0,
};

/// A vehicle of `flavour` whose estimator has aligned (its position estimate, the pre-arm
/// condition, takes `estimator.*_gps_align_s` after boot).
fn swarm(flavour: Flavour) -> Swarm {
    let cfg = SimConfig {
        flavour,
        ..SimConfig::default()
    };
    aligned(Swarm::new(cfg).unwrap())
}

/// Runs `sw` until every vehicle has a position estimate.
fn aligned(mut sw: Swarm) -> Swarm {
    for _ in 0..600 {
        if sw.truths().iter().all(|t| t.position_estimate) {
            break;
        }
        sw.step(Duration::from_millis(100));
    }
    assert!(sw.truths().iter().all(|t| t.position_estimate));
    for i in 0..sw.len() {
        sw.vehicle_mut(i).unwrap().drain_outgoing().for_each(drop);
    }
    sw
}

fn send(sw: &mut Swarm, m: MavMessage) -> Vec<MavMessage> {
    sw.handle_mavlink(0, GCS, &m);
    sw.vehicle_mut(0).unwrap().drain_outgoing().collect()
}

fn cmd(sw: &mut Swarm, command: MavCmd, p: [f32; 7]) -> MavResult {
    let out = send(
        sw,
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command,
            target_system: 1,
            target_component: 1,
            confirmation: 0,
        }),
    );
    out.iter()
        .find_map(|m| match m {
            MavMessage::COMMAND_ACK(a) if a.command == command => Some(a.result),
            _ => None,
        })
        .expect("every command is ACKed")
}

/// Runs `secs` of virtual time, returning everything the vehicle sent.
fn run(sw: &mut Swarm, secs: f64) -> Vec<MavMessage> {
    let mut out = Vec::new();
    for _ in 0..(secs * 10.0).round() as usize {
        sw.step(Duration::from_millis(100));
        out.extend(sw.vehicle_mut(0).unwrap().drain_outgoing());
    }
    out
}

/// Runs until `pred` holds on the truth, at most `max_s`; returns elapsed seconds.
fn run_until(
    sw: &mut Swarm,
    max_s: f64,
    mut pred: impl FnMut(&crate::VehicleTruth) -> bool,
) -> (f64, Vec<MavMessage>) {
    let mut out = Vec::new();
    let mut t = 0.0;
    while t < max_s {
        sw.step(Duration::from_millis(100));
        t += 0.1;
        out.extend(sw.vehicle_mut(0).unwrap().drain_outgoing());
        if pred(&sw.truth(0).unwrap()) {
            return (t, out);
        }
    }
    panic!(
        "condition not reached in {max_s} s; truth {:?}",
        sw.truth(0)
    );
}

fn set_param(sw: &mut Swarm, name: &str, wire: f32) -> PARAM_VALUE_DATA {
    let out = send(
        sw,
        MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: wire,
            target_system: 1,
            target_component: 1,
            param_id: name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }),
    );
    out.into_iter()
        .find_map(|m| match m {
            MavMessage::PARAM_VALUE(v) => Some(v),
            _ => None,
        })
        .expect("PARAM_VALUE echo")
}

fn heartbeat(msgs: &[MavMessage]) -> Option<HEARTBEAT_DATA> {
    msgs.iter().rev().find_map(|m| match m {
        MavMessage::HEARTBEAT(h) => Some(h.clone()),
        _ => None,
    })
}

fn gcs_heartbeat(sw: &mut Swarm) {
    send(
        sw,
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            ..Default::default()
        }),
    );
}

fn px4_takeoff(sw: &mut Swarm, alt: f32) {
    set_param(sw, "MIS_TAKEOFF_ALT", alt);
    assert_eq!(
        cmd(
            sw,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(
        cmd(sw, MavCmd::MAV_CMD_NAV_TAKEOFF, [f32::NAN; 7]),
        MavResult::MAV_RESULT_ACCEPTED
    );
    run_until(sw, 60.0, |t| {
        t.mode == FlightMode::Hold && t.enu.u > alt as f64 - 0.5
    });
}

fn upload(sw: &mut Swarm, items: Vec<MISSION_ITEM_INT_DATA>) -> MavMissionResult {
    let mut out = send(
        sw,
        MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: items.len() as u16,
            target_system: 1,
            target_component: 1,
        }),
    );
    for _ in 0..items.len() + 1 {
        let req = out.iter().find_map(|m| match m {
            MavMessage::MISSION_REQUEST_INT(r) => Some(r.seq),
            MavMessage::MISSION_ACK(a) => panic!("early ack {:?}", a.mavtype),
            _ => None,
        });
        let Some(seq) = req else { break };
        out = send(
            sw,
            MavMessage::MISSION_ITEM_INT(items[usize::from(seq)].clone()),
        );
        if let Some(r) = out.iter().find_map(|m| match m {
            MavMessage::MISSION_ACK(a) => Some(a.mavtype),
            _ => None,
        }) {
            return r;
        }
    }
    panic!("upload did not finish");
}

fn wp(seq: u16, sw: &Swarm, e: f64, n: f64, alt: f32) -> MISSION_ITEM_INT_DATA {
    let home = sw.truth(0).unwrap().home;
    let p = home
        .latlon()
        .destination(e.atan2(n).to_degrees(), e.hypot(n));
    MISSION_ITEM_INT_DATA {
        seq,
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        x: (p.lat * 1e7).round() as i32,
        y: (p.lon * 1e7).round() as i32,
        z: alt,
        autocontinue: 1,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    }
}

#[test]
fn px4_refuses_to_arm_without_gps_and_takes_off_to_30m() {
    let mut sw = swarm(Flavour::Px4);
    sw.step(Duration::from_secs(1));
    sw.vehicle_mut(0).unwrap().model.gps.forced_outage = true;
    assert_eq!(
        cmd(
            &mut sw,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    assert!(!sw.truth(0).unwrap().armed);
    sw.vehicle_mut(0).unwrap().model.gps.forced_outage = false;
    px4_takeoff(&mut sw, 30.0);
    let t = sw.truth(0).unwrap();
    assert!(
        (t.enu.u - 30.0).abs() < 0.5 && t.enu.e.hypot(t.enu.n) < 0.5,
        "{t:?}"
    );
    let out = run(&mut sw, 2.0);
    let hb = heartbeat(&out).unwrap();
    assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_PX4);
    assert_eq!(hb.custom_mode, (4 << 16) | (3 << 24), "AUTO.LOITER");
    assert!(
        hb.base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
    );
    // Disarm in flight is refused.
    assert_eq!(
        cmd(&mut sw, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0; 7]),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    // Land: descends and auto-disarms.
    assert_eq!(
        cmd(&mut sw, MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let (secs, _) = run_until(&mut sw, 120.0, |t| !t.armed);
    // 20 m at 1.5 m/s plus 10 m at 0.7 m/s plus the 2 s disarm delay.
    assert!(secs > 25.0 && secs < 40.0, "landing took {secs} s");
    assert!(sw.truth(0).unwrap().landed);
}

#[test]
fn ardupilot_guided_takeoff_mission_rtl_land() {
    let mut sw = swarm(Flavour::ArduPilot);
    sw.step(Duration::from_secs(1));
    // Cannot take off outside GUIDED.
    assert_eq!(
        cmd(
            &mut sw,
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 30.0]
        ),
        MavResult::MAV_RESULT_FAILED
    );
    assert_eq!(
        cmd(
            &mut sw,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, 4.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(
        cmd(
            &mut sw,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, 42.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_FAILED
    );
    assert_eq!(
        cmd(
            &mut sw,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(
        cmd(
            &mut sw,
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 30.0]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    run_until(&mut sw, 60.0, |t| t.enu.u > 29.7);
    let out = run(&mut sw, 1.5);
    let hb = heartbeat(&out).unwrap();
    assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);
    assert_eq!(hb.custom_mode, 4, "GUIDED");
    // Mission: item 0 is home (overwritten by the vehicle), then a square and back.
    let mut items = vec![wp(0, &sw, 0.0, 0.0, 0.0)];
    for (k, (e, n)) in [
        (60.0, 0.0),
        (60.0, 60.0),
        (0.0, 60.0),
        (-30.0, 30.0),
        (0.0, 10.0),
    ]
    .iter()
    .enumerate()
    {
        items.push(wp(k as u16 + 1, &sw, *e, *n, 30.0));
    }
    assert_eq!(
        upload(&mut sw, items.clone()),
        MavMissionResult::MAV_MISSION_ACCEPTED
    );
    assert_eq!(
        cmd(
            &mut sw,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let mut reached = Vec::new();
    let (_, out) = run_until(&mut sw, 300.0, |t| t.mission_finished);
    for m in &out {
        if let MavMessage::MISSION_ITEM_REACHED(r) = m {
            reached.push(r.seq);
        }
    }
    assert_eq!(reached, vec![1, 2, 3, 4, 5]);
    let t = sw.truth(0).unwrap();
    assert!(
        (t.enu.n - 10.0).abs() < 2.5 && t.enu.e.abs() < 2.5,
        "at last waypoint: {t:?}"
    );
    assert_eq!(
        t.mode,
        FlightMode::Mission,
        "ArduPilot stays in AUTO at the end"
    );
    // Download: item 0 is the home position.
    let out = send(
        &mut sw,
        MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
        }),
    );
    assert!(
        out.iter()
            .any(|m| matches!(m, MavMessage::MISSION_COUNT(c) if c.count == 6))
    );
    let out = send(
        &mut sw,
        MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq: 0,
            target_system: 1,
            target_component: 1,
        }),
    );
    let home = sw.truth(0).unwrap().home;
    assert!(out.iter().any(|m| matches!(m, MavMessage::MISSION_ITEM_INT(i) if i.seq == 0 && i.x == (home.lat * 1e7).round() as i32)));
    // RTL: climbs to RTL_ALT only if lower (we are at 30 > 15), returns, lands, disarms.
    assert_eq!(
        cmd(&mut sw, MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0; 7]),
        MavResult::MAV_RESULT_ACCEPTED
    );
    run_until(&mut sw, 200.0, |t| !t.armed);
    let t = sw.truth(0).unwrap();
    assert!(t.landed && t.enu.e.hypot(t.enu.n) < 1.5, "{t:?}");
}

#[test]
fn px4_mission_from_the_ground_and_item_reached_for_each() {
    let mut sw = swarm(Flavour::Px4);
    sw.step(Duration::from_secs(1));
    let items: Vec<_> = [(0.0, 40.0), (40.0, 40.0), (40.0, 0.0)]
        .iter()
        .enumerate()
        .map(|(k, (e, n))| wp(k as u16, &sw, *e, *n, 20.0))
        .collect();
    // Mission mode refused with no mission.
    assert_eq!(
        cmd(
            &mut sw,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, 4.0, 4.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    assert_eq!(
        upload(&mut sw, items),
        MavMissionResult::MAV_MISSION_ACCEPTED
    );
    assert_eq!(
        cmd(
            &mut sw,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, 4.0, 4.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(
        cmd(
            &mut sw,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let (_, out) = run_until(&mut sw, 200.0, |t| t.mode == FlightMode::Hold);
    let reached: Vec<u16> = out
        .iter()
        .filter_map(|m| {
            if let MavMessage::MISSION_ITEM_REACHED(r) = m {
                Some(r.seq)
            } else {
                None
            }
        })
        .collect();
    assert_eq!(reached, vec![0, 1, 2]);
    let t = sw.truth(0).unwrap();
    assert!(
        (t.enu.e - 40.0).abs() < 2.5 && t.enu.n.abs() < 2.5 && (t.enu.u - 20.0).abs() < 1.0,
        "{t:?}"
    );
}

#[test]
fn px4_battery_failsafe_returns_then_lands() {
    let mut cfg = SimConfig::default();
    // A small pack: about 6 minutes of hover.
    cfg.battery.capacity_wh = 80.0;
    let mut sw = aligned(Swarm::new(cfg).unwrap());
    sw.step(Duration::from_secs(1));
    px4_takeoff(&mut sw, 20.0);
    let v = sw.vehicle_mut(0).unwrap();
    v.model.pos = [300.0, 0.0, 20.0];
    let (_, _) = run_until(&mut sw, 600.0, |t| t.mode == FlightMode::Rtl);
    let t = sw.truth(0).unwrap();
    assert_eq!(t.failsafe, Some(Failsafe::BatteryCritical));
    assert!(
        (t.battery_pct - 7.0).abs() < 0.5,
        "RTL at BAT_CRIT_THR: {}",
        t.battery_pct
    );
    run_until(&mut sw, 600.0, |t| t.mode == FlightMode::Land || !t.armed);
    let t = sw.truth(0).unwrap();
    if t.mode == FlightMode::Land {
        assert_eq!(t.failsafe, Some(Failsafe::BatteryEmergency));
        assert!(t.battery_pct <= 5.0 + 1e-6);
    }
}

#[test]
fn ardupilot_battery_mah_failsafe_triggers_rtl() {
    let mut sw = swarm(Flavour::ArduPilot);
    sw.step(Duration::from_secs(1));
    cmd(
        &mut sw,
        MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, 4.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    cmd(
        &mut sw,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    cmd(
        &mut sw,
        MavCmd::MAV_CMD_NAV_TAKEOFF,
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0],
    );
    run_until(&mut sw, 60.0, |t| t.enu.u > 19.5);
    let cap = sw.vehicle(0).unwrap().params.get("BATT_CAPACITY") as f32;
    // Low at 99.5 % of capacity left: fires at once.
    set_param(&mut sw, "BATT_LOW_MAH", cap * 0.995);
    run_until(&mut sw, 5.0, |t| t.mode == FlightMode::Rtl);
    assert_eq!(sw.truth(0).unwrap().failsafe, Some(Failsafe::BatteryLow));
}

#[test]
fn data_link_loss_triggers_rtl_only_when_enabled() {
    let mut sw = swarm(Flavour::Px4);
    sw.step(Duration::from_secs(1));
    px4_takeoff(&mut sw, 10.0);
    gcs_heartbeat(&mut sw);
    // Disabled by default (NAV_DLL_ACT = 0): nothing happens.
    run(&mut sw, 15.0);
    assert_eq!(sw.truth(0).unwrap().mode, FlightMode::Hold);
    set_param(&mut sw, "NAV_DLL_ACT", f32::from_bits(2));
    gcs_heartbeat(&mut sw);
    for _ in 0..5 {
        run(&mut sw, 1.0);
        gcs_heartbeat(&mut sw);
    }
    assert_eq!(
        sw.truth(0).unwrap().mode,
        FlightMode::Hold,
        "heartbeats keep the link"
    );
    let (secs, _) = run_until(&mut sw, 20.0, |t| t.mode == FlightMode::Rtl);
    assert!(
        (9.5..=10.5).contains(&secs),
        "COM_DL_LOSS_T is 10 s, took {secs}"
    );
    assert_eq!(sw.truth(0).unwrap().failsafe, Some(Failsafe::DataLinkLoss));
}

#[test]
fn ardupilot_geofence_breach_returns_home() {
    let mut sw = swarm(Flavour::ArduPilot);
    sw.step(Duration::from_secs(1));
    set_param(&mut sw, "FENCE_ENABLE", 1.0);
    set_param(&mut sw, "FENCE_RADIUS", 100.0);
    cmd(
        &mut sw,
        MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, 4.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    cmd(
        &mut sw,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    cmd(
        &mut sw,
        MavCmd::MAV_CMD_NAV_TAKEOFF,
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0],
    );
    run_until(&mut sw, 60.0, |t| t.enu.u > 19.5);
    // A reposition beyond the fence is refused.
    let home = sw.truth(0).unwrap().home;
    let far = home.latlon().destination(0.0, 200.0);
    assert_eq!(
        cmd(
            &mut sw,
            MavCmd::MAV_CMD_DO_REPOSITION,
            [
                -1.0,
                1.0,
                0.0,
                f32::NAN,
                far.lat as f32,
                far.lon as f32,
                (home.alt_amsl_m + 20.0) as f32
            ]
        ),
        MavResult::MAV_RESULT_DENIED
    );
    // Fly out with velocity setpoints: breach → RTL.
    for _ in 0..200 {
        send(
            &mut sw,
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
                vx: 8.0,
                type_mask: PositionTargetTypemask::from_bits_truncate(0b0000_1101_1100_0111),
                coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                target_system: 1,
                target_component: 1,
                ..Default::default()
            }),
        );
        run(&mut sw, 0.1);
        if sw.truth(0).unwrap().mode == FlightMode::Rtl {
            break;
        }
    }
    let t = sw.truth(0).unwrap();
    assert_eq!(t.mode, FlightMode::Rtl);
    assert_eq!(t.failsafe, Some(Failsafe::Geofence));
    assert!(t.enu.n > 100.0 && t.enu.n < 115.0, "{t:?}");
    run_until(&mut sw, 200.0, |t| !t.armed);
}

#[test]
fn px4_offboard_needs_a_setpoint_stream_and_falls_back_on_loss() {
    let mut sw = swarm(Flavour::Px4);
    sw.step(Duration::from_secs(1));
    px4_takeoff(&mut sw, 10.0);
    let offboard = [1.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    assert_eq!(
        cmd(&mut sw, MavCmd::MAV_CMD_DO_SET_MODE, offboard),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    let home = sw.truth(0).unwrap().home;
    let target = home.latlon().destination(90.0, 50.0);
    let sp = MavMessage::SET_POSITION_TARGET_GLOBAL_INT(SET_POSITION_TARGET_GLOBAL_INT_DATA {
        lat_int: (target.lat * 1e7).round() as i32,
        lon_int: (target.lon * 1e7).round() as i32,
        alt: 15.0,
        type_mask: PositionTargetTypemask::from_bits_truncate(0b0000_1111_1111_1000),
        coordinate_frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    for _ in 0..5 {
        send(&mut sw, sp.clone());
        run(&mut sw, 0.1);
    }
    assert_eq!(
        cmd(&mut sw, MavCmd::MAV_CMD_DO_SET_MODE, offboard),
        MavResult::MAV_RESULT_ACCEPTED
    );
    for _ in 0..300 {
        send(&mut sw, sp.clone());
        run(&mut sw, 0.1);
    }
    let t = sw.truth(0).unwrap();
    assert!(
        (t.enu.e - 50.0).abs() < 1.0 && (t.enu.u - 15.0).abs() < 0.5,
        "{t:?}"
    );
    // Stream stops: after COM_OF_LOSS_T (1 s) PX4 falls back to Hold.
    let (secs, _) = run_until(&mut sw, 5.0, |t| t.mode != FlightMode::Offboard);
    assert!(secs <= 1.3, "{secs}");
    assert_eq!(sw.truth(0).unwrap().mode, FlightMode::Hold);
    assert_eq!(sw.truth(0).unwrap().failsafe, Some(Failsafe::OffboardLoss));
}

#[test]
fn gps_loss_in_flight_lands() {
    let mut sw = swarm(Flavour::Px4);
    sw.step(Duration::from_secs(1));
    px4_takeoff(&mut sw, 15.0);
    sw.vehicle_mut(0).unwrap().model.gps.forced_outage = true;
    let (secs, out) = run_until(&mut sw, 5.0, |t| t.mode == FlightMode::Land);
    assert!(secs >= 1.0, "{secs}");
    assert!(out.iter().any(
        |m| matches!(m, MavMessage::GPS_RAW_INT(g) if g.fix_type == GpsFixType::GPS_FIX_TYPE_NO_FIX)
    ));
}

#[test]
fn parameter_protocol_lists_reads_and_sets() {
    for flavour in [Flavour::Px4, Flavour::ArduPilot] {
        let mut sw = swarm(flavour);
        let out = send(
            &mut sw,
            MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
            }),
        );
        let vals: Vec<_> = out
            .iter()
            .filter_map(|m| {
                if let MavMessage::PARAM_VALUE(v) = m {
                    Some(v.clone())
                } else {
                    None
                }
            })
            .collect();
        assert!(vals.len() > 30);
        assert!(
            vals.iter()
                .enumerate()
                .all(|(i, v)| v.param_index as usize == i && v.param_count as usize == vals.len())
        );
        let (name, int_name) = match flavour {
            Flavour::Px4 => ("MIS_TAKEOFF_ALT", "MAV_SYS_ID"),
            Flavour::ArduPilot => ("FENCE_RADIUS", "SYSID_THISMAV"),
        };
        let out = send(
            &mut sw,
            MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index: -1,
                target_system: 1,
                target_component: 1,
                param_id: int_name.into(),
            }),
        );
        let v = out
            .iter()
            .find_map(|m| {
                if let MavMessage::PARAM_VALUE(v) = m {
                    Some(v.clone())
                } else {
                    None
                }
            })
            .unwrap();
        let decoded = match flavour {
            Flavour::Px4 => v.param_value.to_bits() as f32,
            Flavour::ArduPilot => v.param_value,
        };
        assert_eq!(decoded, 1.0, "system id param of vehicle 0");
        let echo = set_param(&mut sw, name, 42.5);
        assert_eq!(echo.param_value, 42.5);
        assert_eq!(echo.param_id.to_str().unwrap(), name);
        // Unknown names get no answer (both firmwares stay silent).
        let out = send(
            &mut sw,
            MavMessage::PARAM_SET(PARAM_SET_DATA {
                param_value: 1.0,
                target_system: 1,
                target_component: 1,
                param_id: "NOPE".into(),
                param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
            }),
        );
        assert!(out.is_empty());
    }
}

#[test]
fn telemetry_rates_follow_configuration_and_message_interval() {
    let mut sw = swarm(Flavour::Px4);
    let out = run(&mut sw, 10.0);
    let count = |out: &[MavMessage], id: u32| {
        out.iter()
            .filter(|m| mavlink::Message::message_id(*m) == id)
            .count()
    };
    assert!(
        (99..=101).contains(&count(&out, 33)),
        "GLOBAL_POSITION_INT {}",
        count(&out, 33)
    );
    assert!(
        (199..=201).contains(&count(&out, 30)),
        "ATTITUDE {}",
        count(&out, 30)
    );
    assert!(
        (10..=11).contains(&count(&out, 0)),
        "HEARTBEAT {}",
        count(&out, 0)
    );
    // 50 Hz position via SET_MESSAGE_INTERVAL (20 000 µs).
    assert_eq!(
        cmd(
            &mut sw,
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [33.0, 20000.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let out = run(&mut sw, 10.0);
    assert!(
        (499..=501).contains(&count(&out, 33)),
        "{}",
        count(&out, 33)
    );
    assert_eq!(
        cmd(
            &mut sw,
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [33.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(count(&run(&mut sw, 2.0), 33), 0);
    // REQUEST_MESSAGE answers once; unknown ids are denied.
    let out = send(
        &mut sw,
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: 148.0,
            command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        }),
    );
    assert!(out.iter().any(|m| matches!(m, MavMessage::AUTOPILOT_VERSION(v) if v.capabilities.contains(MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MISSION_INT))));
    assert_eq!(
        cmd(
            &mut sw,
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [9999.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_DENIED
    );
    assert_eq!(
        cmd(&mut sw, MavCmd::MAV_CMD_DO_FLIGHTTERMINATION, [0.0; 7]),
        MavResult::MAV_RESULT_UNSUPPORTED
    );
}

#[test]
fn messages_for_other_systems_are_ignored() {
    let mut sw = swarm(Flavour::Px4);
    let out = send(
        &mut sw,
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: 1.0,
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            target_system: 9,
            target_component: 1,
            ..Default::default()
        }),
    );
    assert!(out.is_empty());
    assert!(!sw.truth(0).unwrap().armed);
    assert_eq!(sw.vehicle(0).unwrap().stats.not_for_us, 1);
}

#[test]
fn timesync_is_answered() {
    let mut sw = swarm(Flavour::Px4);
    sw.step(Duration::from_secs(3));
    let out = send(
        &mut sw,
        MavMessage::TIMESYNC(TIMESYNC_DATA { tc1: 0, ts1: 12345 }),
    );
    assert!(
        out.iter().any(
            |m| matches!(m, MavMessage::TIMESYNC(t) if t.ts1 == 12345 && t.tc1 >= 3_000_000_000)
        )
    );
}

#[test]
fn fine_grained_ticks_and_interleaved_messages_keep_physics_on_time() {
    // The socket runner ticks about every millisecond and delivers messages between physics
    // steps; neither may stretch simulated time.
    let climb = |tick_ms: u64| {
        let mut sw = swarm(Flavour::Px4);
        sw.step(Duration::from_secs(1));
        set_param(&mut sw, "MIS_TAKEOFF_ALT", 50.0);
        cmd(
            &mut sw,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        cmd(&mut sw, MavCmd::MAV_CMD_NAV_TAKEOFF, [f32::NAN; 7]);
        let mut hb = 0;
        for k in 0..(10_000 / tick_ms) {
            sw.step(Duration::from_millis(tick_ms));
            if k % 7 == 0 {
                gcs_heartbeat(&mut sw);
            }
            hb += sw
                .vehicle_mut(0)
                .unwrap()
                .drain_outgoing()
                .filter(|m| matches!(m, MavMessage::HEARTBEAT(_)))
                .count();
        }
        (sw.truth(0).unwrap().enu.u, hb)
    };
    let (coarse, hb_coarse) = climb(100);
    let (fine, hb_fine) = climb(1);
    assert!(coarse > 14.0, "1.5 m/s for 10 s: {coarse}");
    assert!((coarse - fine).abs() < 0.05, "coarse {coarse} fine {fine}");
    assert_eq!(hb_coarse, hb_fine);
}

#[test]
fn mission_takeoff_loiter_speed_change_and_land_items_execute() {
    let mut sw = swarm(Flavour::Px4);
    sw.step(Duration::from_secs(1));
    let mut items = vec![MISSION_ITEM_INT_DATA {
        seq: 0,
        command: MavCmd::MAV_CMD_NAV_TAKEOFF,
        frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        z: 20.0,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    }];
    let mut loiter = wp(1, &sw, 0.0, 30.0, 20.0);
    loiter.command = MavCmd::MAV_CMD_NAV_LOITER_TIME;
    loiter.param1 = 15.0;
    items.push(loiter);
    items.push(MISSION_ITEM_INT_DATA {
        seq: 2,
        command: MavCmd::MAV_CMD_DO_CHANGE_SPEED,
        param1: 1.0,
        param2: 10.0,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    items.push(wp(3, &sw, 100.0, 30.0, 20.0));
    let mut land = wp(4, &sw, 100.0, 60.0, 0.0);
    land.command = MavCmd::MAV_CMD_NAV_LAND;
    items.push(land);
    assert_eq!(
        upload(&mut sw, items),
        MavMissionResult::MAV_MISSION_ACCEPTED
    );
    cmd(
        &mut sw,
        MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, 4.0, 4.0, 0.0, 0.0, 0.0, 0.0],
    );
    cmd(
        &mut sw,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    let mut reached_at = Vec::new();
    let mut max_gs: f64 = 0.0;
    let mut t = 0.0;
    while sw.truth(0).unwrap().armed || t < 5.0 {
        sw.step(Duration::from_millis(100));
        t += 0.1;
        assert!(t < 400.0, "mission did not end: {:?}", sw.truth(0));
        let tr = sw.truth(0).unwrap();
        max_gs = max_gs.max(tr.velocity_ned[0].hypot(tr.velocity_ned[1]));
        for m in sw.vehicle_mut(0).unwrap().drain_outgoing() {
            if let MavMessage::MISSION_ITEM_REACHED(r) = m {
                reached_at.push((r.seq, t));
            }
        }
    }
    let seqs: Vec<u16> = reached_at.iter().map(|r| r.0).collect();
    assert_eq!(seqs, vec![0, 1, 2, 3, 4]);
    // Loiter: item 1 is reported only after its 15 s hold.
    assert!(reached_at[1].1 - reached_at[0].1 >= 15.0, "{reached_at:?}");
    // DO_CHANGE_SPEED to 10 m/s took effect on the next leg (default cruise is 5 m/s).
    assert!(max_gs > 9.0 && max_gs <= 12.0, "max ground speed {max_gs}");
    let tr = sw.truth(0).unwrap();
    assert!(tr.landed && !tr.armed);
    assert!(
        (tr.enu.e - 100.0).abs() < 1.5 && (tr.enu.n - 60.0).abs() < 1.5,
        "landed at {:?}",
        tr.enu
    );
}

fn sys_status(msgs: &[MavMessage]) -> Option<SYS_STATUS_DATA> {
    msgs.iter().rev().find_map(|m| match m {
        MavMessage::SYS_STATUS(s) => Some(s.clone()),
        _ => None,
    })
}

fn statustexts(msgs: &[MavMessage]) -> Vec<(MavSeverity, String)> {
    msgs.iter()
        .filter_map(|m| match m {
            MavMessage::STATUSTEXT(s) => Some((s.severity, s.text.to_str().unwrap_or("").into())),
            _ => None,
        })
        .collect()
}

/// Both flavours report a home position at once but have no position estimate for the
/// alignment time: SYS_STATUS says not ready, the estimator's report says why, and an arm
/// command is refused with the firmware's CRITICAL text and a refused COMMAND_ACK.
#[test]
fn arming_before_the_position_estimate_is_refused() {
    for (flavour, align_s, text, refused) in [
        (
            Flavour::ArduPilot,
            20.0,
            "Arm: Need Position Estimate",
            MavResult::MAV_RESULT_FAILED,
        ),
        (
            Flavour::Px4,
            10.0,
            "Arming denied: no global position estimate",
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
        ),
    ] {
        let mut sw = Swarm::new(SimConfig {
            flavour,
            ..SimConfig::default()
        })
        .unwrap();
        let out = run(&mut sw, 2.0);
        assert!(
            out.iter()
                .any(|m| matches!(m, MavMessage::HOME_POSITION(_))),
            "{flavour:?}: home is reported before the estimate"
        );
        let prearm = MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK;
        let s = sys_status(&out).unwrap();
        assert!(s.onboard_control_sensors_present.contains(prearm));
        assert!(
            s.onboard_control_sensors_health
                .contains(MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_GPS)
        );
        let flags = |out: &[MavMessage]| {
            out.iter().rev().find_map(|m| match m {
                MavMessage::EKF_STATUS_REPORT(e) => Some(e.flags.bits()),
                MavMessage::ESTIMATOR_STATUS(e) => Some(e.flags.bits()),
                _ => None,
            })
        };
        let f = flags(&out).expect("estimator status streamed");
        assert_eq!(f & 0x10, 0, "{flavour:?}: no POS_HORIZ_ABS yet ({f:#x})");
        assert_ne!(f & 0x80, 0, "{flavour:?}: constant position mode ({f:#x})");
        if flavour == Flavour::ArduPilot {
            // STABILIZE needs no position: its pre-arm checks pass, only the EKF tells.
            assert!(s.onboard_control_sensors_health.contains(prearm));
            assert_eq!(
                cmd(
                    &mut sw,
                    MavCmd::MAV_CMD_DO_SET_MODE,
                    [1.0, 4.0, 0.0, 0.0, 0.0, 0.0, 0.0]
                ),
                MavResult::MAV_RESULT_ACCEPTED
            );
            let out = run(&mut sw, 1.0);
            assert!(
                !sys_status(&out)
                    .unwrap()
                    .onboard_control_sensors_health
                    .contains(prearm),
                "GUIDED needs the position"
            );
            assert!(
                statustexts(&out).contains(&(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "PreArm: Need Position Estimate".into()
                )),
                "{:?}",
                statustexts(&out)
            );
        } else {
            assert!(!s.onboard_control_sensors_health.contains(prearm));
        }
        let out = send(
            &mut sw,
            MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: 1.0,
                command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                target_system: 1,
                target_component: 1,
                ..Default::default()
            }),
        );
        assert!(
            out.iter()
                .any(|m| matches!(m, MavMessage::COMMAND_ACK(a) if a.result == refused)),
            "{flavour:?}: {out:?}"
        );
        assert!(
            statustexts(&out).contains(&(MavSeverity::MAV_SEVERITY_CRITICAL, text.into())),
            "{flavour:?}: {out:?}"
        );
        assert!(!sw.truth(0).unwrap().armed);
        assert_eq!(sw.vehicle(0).unwrap().stats.arm_refused, 1);
        // Ready after the alignment time, counted from boot: arming succeeds.
        let (_, out) = run_until(&mut sw, 30.0, |t| t.position_estimate);
        let t = sw.truth(0).unwrap().time.as_secs_f64();
        assert!((t - align_s).abs() < 0.2, "{flavour:?}: estimate at {t} s");
        let out = [out, run(&mut sw, 1.0)].concat();
        assert_eq!(flags(&out).unwrap() & 0x90, 0x10, "{flavour:?}");
        assert!(
            sys_status(&out)
                .unwrap()
                .onboard_control_sensors_health
                .contains(prearm)
        );
        assert_eq!(
            cmd(
                &mut sw,
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
            ),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert_eq!(sw.vehicle(0).unwrap().stats.arm_refused, 1);
    }
}

/// A GPS outage takes the estimate away; it comes back the alignment time after the fix.
#[test]
fn gps_loss_makes_the_estimate_not_ready_again() {
    let mut sw = swarm(Flavour::ArduPilot);
    sw.vehicle_mut(0).unwrap().model.gps.forced_outage = true;
    let out = run(&mut sw, 2.0);
    assert!(!sw.truth(0).unwrap().position_estimate);
    assert!(out.iter().any(
        |m| matches!(m, MavMessage::EKF_STATUS_REPORT(e) if !e.flags.contains(EkfStatusFlags::EKF_POS_HORIZ_ABS))
    ));
    assert!(
        !sys_status(&out)
            .unwrap()
            .onboard_control_sensors_health
            .contains(MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_GPS)
    );
    sw.vehicle_mut(0).unwrap().model.gps.forced_outage = false;
    let (secs, _) = run_until(&mut sw, 40.0, |t| t.position_estimate);
    assert!((19.8..=20.3).contains(&secs), "{secs}");
}

/// `estimator.*_gps_align_s = 0`: a position estimate from boot.
#[test]
fn zero_alignment_time_is_ready_at_boot() {
    let mut cfg = SimConfig {
        flavour: Flavour::ArduPilot,
        ..SimConfig::default()
    };
    cfg.estimator.ardupilot_gps_align_s = 0.0;
    let mut sw = Swarm::new(cfg).unwrap();
    assert!(sw.truth(0).unwrap().position_estimate);
    cmd(
        &mut sw,
        MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, 4.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(
        cmd(
            &mut sw,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
}

/// Issue 18: a mission item's hold (`param1`, any f32 the link sends) of f32::MAX seconds
/// panicked `Duration::from_secs_f64` once the vehicle was on the item; now it holds there.
#[test]
fn a_mission_item_with_an_endless_hold_is_held_without_panicking() {
    let mut sw = swarm(Flavour::Px4);
    sw.step(Duration::from_secs(1));
    let mut first = wp(0, &sw, 0.0, 20.0, 10.0);
    first.param1 = f32::MAX;
    let items = vec![first, wp(1, &sw, 20.0, 20.0, 10.0)];
    assert_eq!(
        upload(&mut sw, items),
        MavMissionResult::MAV_MISSION_ACCEPTED
    );
    for c in [
        (
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, 4.0, 4.0, 0.0, 0.0, 0.0, 0.0],
        ),
        (
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ),
    ] {
        assert_eq!(cmd(&mut sw, c.0, c.1), MavResult::MAV_RESULT_ACCEPTED);
    }
    let out = run(&mut sw, 90.0);
    // The item is reported reached when its hold ends (never): the vehicle stays on it.
    assert!(
        !out.iter()
            .any(|m| matches!(m, MavMessage::MISSION_ITEM_REACHED(_))),
        "the endless hold ended"
    );
    let t = sw.truth(0).unwrap();
    assert_eq!(
        (t.mode, t.mission_current),
        (FlightMode::Mission, 0),
        "{t:?}"
    );
    assert!(t.enu.e.abs() < 2.5 && (t.enu.n - 20.0).abs() < 2.5, "{t:?}");
}
