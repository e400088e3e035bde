//! The socket shell with a Rust MAVLink client: PX4 over UDP (the PX4 SITL port
//! convention), ArduPilot over TCP, mission and parameter protocols, garbage input, and a
//! clean shutdown that frees every port.

#![allow(deprecated)]

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::time::{Duration, Instant};

use cairn_sim::codec::{FrameDecoder, encode_v2};
use cairn_sim::config::{Flavour, SimConfig, VehicleOverride};
use cairn_sim::runner;
use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::*;

const GCS: MavHeader = MavHeader {
    system_id: 255,
    component_id: 190,
    sequence: 0,
};

trait Link {
    fn send(&mut self, m: &MavMessage);
    fn recv(&mut self, timeout: Duration) -> Vec<(MavHeader, MavMessage)>;

    fn wait<T>(&mut self, secs: f64, mut f: impl FnMut(&MavHeader, &MavMessage) -> Option<T>) -> T {
        let end = Instant::now() + Duration::from_secs_f64(secs);
        while Instant::now() < end {
            for (h, m) in self.recv(Duration::from_millis(20)) {
                if let Some(t) = f(&h, &m) {
                    return t;
                }
            }
        }
        panic!("timed out after {secs} s");
    }

    fn command(&mut self, sys: u8, command: MavCmd, p: [f32; 7]) -> MavResult {
        self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command,
            target_system: sys,
            target_component: 1,
            confirmation: 0,
        }));
        self.wait(5.0, |h, m| match m {
            MavMessage::COMMAND_ACK(a) if a.command == command && h.system_id == u32::from(sys) => {
                Some(a.result)
            }
            _ => None,
        })
    }
}

struct Udp {
    sock: UdpSocket,
    peer: Option<SocketAddr>,
    dec: FrameDecoder,
}

impl Link for Udp {
    fn send(&mut self, m: &MavMessage) {
        let mut b = Vec::new();
        encode_v2(&mut b, GCS, m);
        let peer = self.peer.expect("peer known after the first heartbeat");
        self.sock.send_to(&b, peer).expect("send");
    }
    fn recv(&mut self, timeout: Duration) -> Vec<(MavHeader, MavMessage)> {
        self.sock.set_read_timeout(Some(timeout)).expect("timeout");
        let mut buf = [0u8; 2048];
        match self.sock.recv_from(&mut buf) {
            Ok((n, from)) => {
                self.peer = Some(from);
                self.dec.push_datagram(&buf[..n])
            }
            Err(_) => Vec::new(),
        }
    }
}

struct Tcp {
    s: TcpStream,
    dec: FrameDecoder,
}

impl Link for Tcp {
    fn send(&mut self, m: &MavMessage) {
        let mut b = Vec::new();
        encode_v2(&mut b, GCS, m);
        self.s.write_all(&b).expect("tcp send");
    }
    fn recv(&mut self, timeout: Duration) -> Vec<(MavHeader, MavMessage)> {
        self.s.set_read_timeout(Some(timeout)).expect("timeout");
        let mut buf = [0u8; 4096];
        match self.s.read(&mut buf) {
            Ok(n) if n > 0 => self.dec.push(&buf[..n]),
            _ => Vec::new(),
        }
    }
}

fn item(seq: u16, lat: f64, lon: f64, alt: f32) -> MISSION_ITEM_INT_DATA {
    MISSION_ITEM_INT_DATA {
        seq,
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        x: (lat * 1e7).round() as i32,
        y: (lon * 1e7).round() as i32,
        z: alt,
        autocontinue: 1,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    }
}

#[test]
fn px4_udp_follows_sitl_ports_and_serves_mission_and_params() {
    let mut cfg = SimConfig {
        vehicles: 2,
        speedup: 5.0,
        ..SimConfig::default()
    };
    cfg.ports.port_offset = 3100;
    cfg.ports.px4_gcs_link = false;
    // Bind where PX4 SITL sends (14540+i), as MAVSDK's udpin does, before the sim starts.
    let client = UdpSocket::bind(("127.0.0.1", 14540 + 3100)).expect("bind client port");
    let sim = runner::spawn(cfg).expect("sim");
    let ep = &sim.endpoints()[0];
    assert_eq!(ep.udp_local.map(|a| a.port()), Some(14580 + 3100));
    assert_eq!(ep.udp_remote.map(|a| a.port()), Some(14540 + 3100));
    assert_eq!(
        sim.endpoints()[1].udp_remote.map(|a| a.port()),
        Some(14541 + 3100)
    );
    let mut link = Udp {
        sock: client,
        peer: None,
        dec: FrameDecoder::new(),
    };
    let hb = link.wait(5.0, |h, m| match m {
        MavMessage::HEARTBEAT(hb) if h.system_id == 1 => Some(hb.clone()),
        _ => None,
    });
    assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_PX4);
    assert_eq!(
        link.peer.map(|p| p.port()),
        Some(14580 + 3100),
        "sent from PX4's own port"
    );

    // Parameter read by name, then set.
    link.send(&MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: 1,
        target_component: 1,
        param_id: "MPC_XY_VEL_MAX".into(),
    }));
    let v = link.wait(5.0, |_, m| match m {
        MavMessage::PARAM_VALUE(v) if v.param_id.to_str().ok() == Some("MPC_XY_VEL_MAX") => {
            Some(v.param_value)
        }
        _ => None,
    });
    assert_eq!(v, 12.0);

    // Mission upload, download, set current, clear.
    let home = sim.truth(0).expect("truth").home;
    let items: Vec<_> = (0..3)
        .map(|k| item(k, home.lat + 0.0003 * f64::from(k), home.lon, 25.0))
        .collect();
    let mut link2 = link;
    let mut acked = None;
    link2.send(&MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: 3,
        target_system: 1,
        target_component: 1,
    }));
    let end = Instant::now() + Duration::from_secs(10);
    while acked.is_none() && Instant::now() < end {
        for (_, m) in link2.recv(Duration::from_millis(20)) {
            match m {
                MavMessage::MISSION_REQUEST_INT(r) => link2.send(&MavMessage::MISSION_ITEM_INT(
                    items[usize::from(r.seq)].clone(),
                )),
                MavMessage::MISSION_ACK(a) => acked = Some(a.mavtype),
                _ => {}
            }
        }
    }
    assert_eq!(acked, Some(MavMissionResult::MAV_MISSION_ACCEPTED));
    assert_eq!(sim.truth(0).expect("truth").mission_count, 3);
    link2.send(&MavMessage::MISSION_REQUEST_LIST(
        MISSION_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
        },
    ));
    let n = link2.wait(5.0, |_, m| match m {
        MavMessage::MISSION_COUNT(c) => Some(c.count),
        _ => None,
    });
    assert_eq!(n, 3);
    link2.send(&MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
        seq: 2,
        target_system: 1,
        target_component: 1,
    }));
    let got = link2.wait(5.0, |_, m| match m {
        MavMessage::MISSION_ITEM_INT(i) if i.seq == 2 => Some(i.clone()),
        _ => None,
    });
    assert_eq!((got.x, got.y, got.z), (items[2].x, items[2].y, items[2].z));
    link2.send(&MavMessage::MISSION_SET_CURRENT(MISSION_SET_CURRENT_DATA {
        seq: 1,
        target_system: 1,
        target_component: 1,
    }));
    link2.wait(5.0, |_, m| {
        matches!(m, MavMessage::MISSION_CURRENT(c) if c.seq == 1).then_some(())
    });
    link2.send(&MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
        target_system: 1,
        target_component: 1,
    }));
    link2.wait(5.0, |_, m| matches!(m, MavMessage::MISSION_ACK(a) if a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED).then_some(()));
    assert_eq!(sim.truth(0).expect("truth").mission_count, 0);

    // Garbage, truncated and corrupted frames do not hurt; they are counted.
    let peer = link2.peer.expect("peer");
    for junk in [&[0xFDu8, 0x05, 0x00][..], &[0u8; 300][..], &[0xFE; 40][..]] {
        link2.sock.send_to(junk, peer).expect("junk");
    }
    let mut bad = Vec::new();
    encode_v2(
        &mut bad,
        GCS,
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
    );
    let last = bad.len() - 1;
    bad[last] ^= 0x55;
    link2.sock.send_to(&bad, peer).expect("bad crc");
    assert_eq!(
        link2.command(
            1,
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [148.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    std::thread::sleep(Duration::from_millis(300));
    let st = sim.link_stats()[0];
    assert!(
        st.decode.bad_crc >= 1 && st.decode.malformed + st.decode.garbage_bytes > 0,
        "{st:?}"
    );
    assert!(sim.is_running());
    sim.shutdown();
    // Every port is free again.
    UdpSocket::bind(("127.0.0.1", 14580 + 3100)).expect("port released");
}

#[test]
fn ardupilot_tcp_server_arms_and_takes_off_in_guided() {
    let mut cfg = SimConfig {
        vehicles: 2,
        speedup: 5.0,
        flavour: Flavour::Px4,
        ..SimConfig::default()
    };
    cfg.ports.port_offset = 3110;
    cfg.ports.px4_gcs_link = false;
    cfg.overrides.push(VehicleOverride {
        index: 1,
        flavour: Some(Flavour::ArduPilot),
        home: None,
        remote: None,
    });
    let sim = runner::spawn(cfg).expect("sim");
    let addr = sim.endpoints()[1].tcp.expect("tcp");
    assert_eq!(addr.port(), 5760 + 10 + 3110, "5760 + 10*i");
    let mut link = Tcp {
        s: TcpStream::connect(addr).expect("connect"),
        dec: FrameDecoder::new(),
    };
    let hb = link.wait(5.0, |h, m| match m {
        MavMessage::HEARTBEAT(hb) if h.system_id == 2 => Some(hb.clone()),
        _ => None,
    });
    assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);
    assert_eq!(hb.custom_mode, 0, "boots in STABILIZE");
    assert_eq!(
        link.command(
            2,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, 4.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    // As a careful client does: arm once the EKF has an absolute position (about 20 s of
    // simulated time, 4 s here); before that ArduPilot refuses ("Arm: Need Position Estimate").
    link.wait(15.0, |h, m| match m {
        MavMessage::EKF_STATUS_REPORT(e)
            if h.system_id == 2 && e.flags.contains(EkfStatusFlags::EKF_POS_HORIZ_ABS) =>
        {
            Some(())
        }
        _ => None,
    });
    assert_eq!(
        link.command(
            2,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(
        link.command(
            2,
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 10.0]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let alt = link.wait(20.0, |h, m| match m {
        MavMessage::GLOBAL_POSITION_INT(p) if h.system_id == 2 && p.relative_alt > 9_700 => {
            Some(p.relative_alt)
        }
        _ => None,
    });
    assert!(alt < 10_500);
    let t = sim.truth(1).expect("truth");
    assert!(t.armed && (t.enu.u - 10.0).abs() < 0.5, "{t:?}");
    // A second client on the same server gets the same vehicle.
    let mut second = Tcp {
        s: TcpStream::connect(addr).expect("connect"),
        dec: FrameDecoder::new(),
    };
    second.wait(5.0, |h, m| {
        matches!(m, MavMessage::HEARTBEAT(_) if h.system_id == 2).then_some(())
    });
    sim.shutdown();
    TcpListener::bind(addr).expect("TCP port released");
}

#[test]
fn a_vehicle_with_its_own_remote_sends_there_first() {
    // Each companion computer on a host of its own: vehicle 2's links go to 127.0.0.2.
    let mut cfg = SimConfig {
        vehicles: 2,
        flavour: Flavour::Px4,
        ..SimConfig::default()
    };
    cfg.ports.port_offset = 3120;
    cfg.ports.px4_gcs_link = false;
    cfg.ports.bind = std::net::IpAddr::from([0, 0, 0, 0]);
    cfg.overrides.push(VehicleOverride {
        index: 1,
        flavour: None,
        home: None,
        remote: Some(std::net::IpAddr::from([127, 0, 0, 2])),
    });
    let own = UdpSocket::bind(("127.0.0.2", 14541 + 3120)).expect("bind 127.0.0.2");
    let default = UdpSocket::bind(("127.0.0.1", 14541 + 3120)).expect("bind 127.0.0.1");
    let sim = runner::spawn(cfg).expect("sim");
    assert_eq!(
        sim.endpoints()[1].udp_remote,
        Some(SocketAddr::from(([127, 0, 0, 2], 14541 + 3120)))
    );
    let mut link = Udp {
        sock: own,
        peer: None,
        dec: FrameDecoder::new(),
    };
    link.wait(5.0, |h, m| {
        matches!(m, MavMessage::HEARTBEAT(_) if h.system_id == 2).then_some(())
    });
    default
        .set_read_timeout(Some(Duration::from_millis(500)))
        .expect("timeout");
    let mut buf = [0u8; 2048];
    assert!(
        default.recv_from(&mut buf).is_err(),
        "vehicle 2 also sent to ports.remote"
    );
    sim.shutdown();
}
