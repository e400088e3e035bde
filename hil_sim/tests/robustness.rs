//! Property tests: random bytes, random well-framed payloads and random command streams
//! never panic the sim, and the airframe limits hold whatever is commanded.

#![allow(deprecated, clippy::unwrap_used)]

use std::time::Duration;

use cairn_sim::codec::{FrameDecoder, raw_frame_v2};
use cairn_sim::config::{Flavour, SimConfig};
use cairn_sim::swarm::Swarm;
use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::*;
use proptest::prelude::*;

const GCS: MavHeader = MavHeader {
    system_id: 255,
    component_id: 190,
    sequence: 0,
};

/// Message ids the autopilot acts on (their parsers and handlers get random payloads).
const HANDLED: [u32; 22] = [
    0, 11, 20, 21, 23, 39, 40, 41, 43, 44, 45, 47, 51, 66, 73, 75, 76, 82, 84, 86, 111, 2,
];

const COMMANDS: [MavCmd; 16] = [
    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
    MavCmd::MAV_CMD_NAV_TAKEOFF,
    MavCmd::MAV_CMD_NAV_LAND,
    MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MavCmd::MAV_CMD_DO_SET_MODE,
    MavCmd::MAV_CMD_DO_REPOSITION,
    MavCmd::MAV_CMD_DO_CHANGE_SPEED,
    MavCmd::MAV_CMD_NAV_LOITER_UNLIM,
    MavCmd::MAV_CMD_REQUEST_MESSAGE,
    MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
    MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    MavCmd::MAV_CMD_MISSION_START,
    MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT,
    MavCmd::MAV_CMD_DO_SET_HOME,
    MavCmd::MAV_CMD_GET_HOME_POSITION,
    MavCmd::MAV_CMD_DO_FLIGHTTERMINATION,
];

fn any_f32() -> impl Strategy<Value = f32> {
    prop_oneof![
        4 => -200.0f32..200.0,
        2 => prop::sample::select(vec![0.0f32, 1.0, 4.0, 6.0, 21196.0, 30.0, -1.0, 148.0, 33.0]),
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => any::<f32>(),
    ]
}

fn check_limits(sw: &Swarm) {
    let lim = &sw.config().limits;
    for t in sw.truths() {
        assert!(t.enu.u >= -1e-9, "below ground: {t:?}");
        assert!(
            t.enu.e.is_finite() && t.enu.n.is_finite() && t.enu.u.is_finite(),
            "{t:?}"
        );
        let h = t.velocity_ned[0].hypot(t.velocity_ned[1]);
        assert!(h <= lim.max_horizontal_mps + 1e-6, "horizontal {h}");
        assert!(
            -t.velocity_ned[2] <= lim.max_climb_mps + 1e-6
                && t.velocity_ned[2] <= lim.max_descent_mps + 1e-6,
            "vertical {:?}",
            t.velocity_ned
        );
        assert!((0.0..=100.0).contains(&t.battery_pct));
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic(chunks in prop::collection::vec(prop::collection::vec(any::<u8>(), 0..300), 1..20)) {
        let mut sw = Swarm::new(SimConfig { vehicles: 2, flavour: Flavour::ArduPilot, ..SimConfig::default() }).unwrap();
        let mut stream = FrameDecoder::new();
        let mut dgram = FrameDecoder::new();
        for c in &chunks {
            for (h, m) in stream.push(c).into_iter().chain(dgram.push_datagram(c)) {
                sw.handle_mavlink(0, h, &m);
            }
            sw.step(Duration::from_millis(50));
        }
        let s = stream.stats;
        prop_assert!(s.frames + s.bad_crc + s.unknown_id + s.malformed <= chunks.iter().map(|c| c.len() as u64).sum::<u64>());
    }

    #[test]
    fn random_payloads_behind_valid_crcs_never_panic(
        frames in prop::collection::vec((prop::sample::select(HANDLED.to_vec()), prop::collection::vec(any::<u8>(), 0..80)), 1..40),
        flavour in prop::sample::select(vec![Flavour::Px4, Flavour::ArduPilot]),
    ) {
        let mut sw = Swarm::new(SimConfig { flavour, ..SimConfig::default() }).unwrap();
        let mut dec = FrameDecoder::new();
        for (k, (id, payload)) in frames.iter().enumerate() {
            let Some(f) = raw_frame_v2(255, 190, k as u8, *id, payload) else { continue };
            for (h, m) in dec.push_datagram(&f) {
                sw.handle_mavlink(0, h, &m);
            }
            sw.step(Duration::from_millis(100));
            let _ = sw.vehicle_mut(0).unwrap().drain_outgoing().count();
        }
        check_limits(&sw);
        prop_assert_eq!(dec.stats.bad_crc, 0);
    }

    #[test]
    fn random_command_streams_respect_limits(
        cmds in prop::collection::vec((prop::sample::select(COMMANDS.to_vec()), prop::array::uniform7(any_f32()), 1u64..40), 1..30),
        flavour in prop::sample::select(vec![Flavour::Px4, Flavour::ArduPilot]),
    ) {
        let mut sw = Swarm::new(SimConfig { flavour, ..SimConfig::default() }).unwrap();
        sw.step(Duration::from_secs(1));
        for (cmd, p, steps) in cmds {
            let m = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: p[0], param2: p[1], param3: p[2], param4: p[3], param5: p[4], param6: p[5], param7: p[6],
                command: cmd, target_system: 1, target_component: 1, confirmation: 0,
            });
            sw.handle_mavlink(0, GCS, &m);
            let acks = sw.vehicle_mut(0).unwrap().drain_outgoing().filter(|m| matches!(m, MavMessage::COMMAND_ACK(a) if a.command == cmd)).count();
            prop_assert_eq!(acks, 1, "every command gets exactly one ACK");
            for _ in 0..steps {
                sw.step(Duration::from_millis(100));
                check_limits(&sw);
            }
            let _ = sw.vehicle_mut(0).unwrap().drain_outgoing().count();
        }
    }
}
