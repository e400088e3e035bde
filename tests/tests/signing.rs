//! MAVLink 2 signing end to end (issue 18): the agent's real shell and `cairn-sim` with the
//! same key over real sockets; an injector on the same link without the key; key files
//! others may read are refused by both.

use cairn::{GcsClient, Geo, agent_config, free_port, spawn_broker, task, test_safety};
use cairn_onboard::mission::MissionState;
use cairn_onboard::shell::{self, AgentHandle, AgentStatus};
use cairn_onboard::signing;
use cairn_proto::TaskKind;
use cairn_sim::config::Flavour;
use cairn_sim::{SimConfig, runner};
use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::{COMMAND_LONG_DATA, MavCmd, MavMessage};
use std::time::{Duration, Instant};

const SPEEDUP: f64 = 10.0;

async fn wait_for(
    handle: &AgentHandle,
    real_s: f64,
    mut f: impl FnMut(&AgentStatus) -> bool,
) -> Option<AgentStatus> {
    let end = Instant::now() + Duration::from_secs_f64(real_s);
    while Instant::now() < end {
        if let Some(s) = handle.status()
            && f(&s)
        {
            return Some(s);
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    handle.status()
}

fn sim_config(flavour: Flavour, off: u16, key: Option<&std::path::Path>) -> SimConfig {
    let mut c = SimConfig {
        vehicles: 1,
        flavour,
        speedup: SPEEDUP,
        ..SimConfig::default()
    };
    c.ports.port_offset = off;
    c.ports.px4_gcs_link = false;
    c.signing.key_files = key.map(|k| vec![k.to_path_buf()]).unwrap_or_default();
    c
}

fn command(cmd: MavCmd, params: [f32; 7]) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        target_system: 1,
        target_component: 1,
        command: cmd,
        param1: params[0],
        param2: params[1],
        param3: params[2],
        param4: params[3],
        param5: params[4],
        param6: params[5],
        param7: params[6],
        confirmation: 0,
    })
}

/// A forced disarm and a switch to LAND, as a rogue GCS on the link would send.
fn hostile_commands(flavour: Flavour) -> [MavMessage; 2] {
    let land = match flavour {
        // PX4 AUTO (4) . LAND (6); ArduPilot Copter mode 9.
        Flavour::Px4 => [1.0, 4.0, 6.0, 0.0, 0.0, 0.0, 0.0],
        Flavour::ArduPilot => [1.0, 9.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    };
    [
        command(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [0.0, 21196.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ),
        command(MavCmd::MAV_CMD_DO_SET_MODE, land),
    ]
}

fn serial<F: std::future::Future<Output = ()>>(f: F) {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _guard = LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    rt.block_on(f);
}

#[test]
fn a_signed_px4_mission_flies_and_commands_injected_on_its_udp_link_are_ignored() {
    serial(signed_mission(Flavour::Px4));
}

#[test]
fn a_signed_ardupilot_mission_flies_and_commands_injected_on_its_tcp_link_are_ignored() {
    serial(signed_mission(Flavour::ArduPilot));
}

/// A second client on the vehicle's link: a UDP socket sending to PX4's port, or another TCP
/// client of ArduPilot's server.
enum Injector {
    Udp(std::net::UdpSocket, std::net::SocketAddr),
    Tcp(std::net::TcpStream),
}

impl Injector {
    fn open(ep: &cairn_sim::VehicleEndpoint) -> Injector {
        match (ep.udp_local, ep.tcp) {
            (Some(addr), _) => Injector::Udp(
                std::net::UdpSocket::bind("127.0.0.1:0").expect("injector socket"),
                addr,
            ),
            (None, Some(addr)) => {
                Injector::Tcp(std::net::TcpStream::connect(addr).expect("injector client"))
            }
            _ => panic!("no endpoint: {ep:?}"),
        }
    }

    fn send(&mut self, frame: &[u8]) {
        use std::io::Write;
        match self {
            Injector::Udp(s, to) => {
                s.send_to(frame, *to).expect("inject");
            }
            Injector::Tcp(s) => s.write_all(frame).expect("inject"),
        }
    }
}

async fn signed_mission(flavour: Flavour) {
    let dir = tempfile::tempdir().expect("tempdir");
    let key_file = dir.path().join("uav-1.key");
    signing::generate_key_file(&key_file).expect("key");
    let off = (free_port() % 2000) + 4000;
    let sim = runner::spawn(sim_config(flavour, off, Some(&key_file))).expect("sim starts");
    let ep = sim.endpoints()[0].clone();
    let home = sim.truth(0).expect("vehicle").home;
    let geo = Geo::new(home);
    let mqtt_port = free_port();
    spawn_broker(mqtt_port);
    let mut gcs = GcsClient::connect(mqtt_port, "gcs-signing", false);
    let mut cfg = agent_config(dir.path());
    test_safety(&geo, &mut cfg);
    cfg.clock_speedup = SPEEDUP;
    cfg.gcs.port = mqtt_port;
    cfg.autopilot.url = match flavour {
        Flavour::Px4 => format!("udpin:127.0.0.1:{}", 14540 + off),
        Flavour::ArduPilot => format!("tcp:127.0.0.1:{}", 5760 + off),
    };
    cfg.autopilot.signing.key_file = Some(key_file.clone());
    let (handle, task_handle) = shell::spawn(cfg).expect("agent starts");
    let s = wait_for(&handle, 20.0, |s| {
        s.mqtt_connected && s.mavlink_link_up && s.vehicle.home.is_some()
    })
    .await;
    assert!(
        s.as_ref().is_some_and(|s| s.mavlink_link_up),
        "{flavour:?}: the signed link never came up: {s:?}"
    );

    gcs.send(task(
        "out-and-back",
        TaskKind::WaypointPath {
            waypoints: vec![geo.at(60.0, 40.0, 20.0), geo.at(0.0, 60.0, 20.0)],
            speed_m_s: Some(8.0),
        },
        false,
    ))
    .await;
    gcs.send(task("home", TaskKind::ReturnHome, false)).await;

    // Airborne: a second client on the same link, without the key, sends a forced disarm
    // and a switch to LAND, unsigned and then signed with another key.
    let t0 = Instant::now();
    while !sim
        .truth(0)
        .is_some_and(|t| t.armed && t.enu.u > 10.0 && t.mode_name != "TAKEOFF")
    {
        assert!(t0.elapsed() < Duration::from_secs(30), "never took off");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let before = sim.link_stats()[0].autopilot.signing;
    let mut injector = Injector::open(&ep);
    let header = |sequence| MavHeader {
        system_id: 255,
        component_id: 190,
        sequence,
    };
    let mut sent = 0u8;
    for msg in hostile_commands(flavour) {
        let mut plain = Vec::new();
        cairn_sim::codec::encode_v2(&mut plain, header(sent), &msg);
        let forged = signing::sign_frame(
            &[0x5a; 32],
            0,
            signing::timestamp_now(),
            header(sent + 1),
            &msg,
        );
        for _ in 0..3 {
            injector.send(&plain);
            injector.send(forged.raw_bytes());
        }
        sent += 2;
    }
    tokio::time::sleep(Duration::from_millis(400)).await;
    let t = sim.truth(0).expect("vehicle");
    assert!(
        t.armed && t.mode_name != "LAND" && t.enu.u > 5.0,
        "{flavour:?}: an injected command was obeyed: {t:?}"
    );
    let after = sim.link_stats()[0].autopilot.signing;
    assert!(
        after.refused_unsigned >= before.refused_unsigned + 6
            && after.refused_bad_signature >= before.refused_bad_signature + 6,
        "{before:?} -> {after:?}"
    );

    // The other way (PX4: anyone can send to the agent's UDP port): 300 unsigned
    // GLOBAL_POSITION_INT "from the vehicle" a degree north. The agent refuses them all, and
    // reports at most ten a second in its flight log.
    let spoofed = flavour == Flavour::Px4;
    if spoofed {
        let agent_port = std::net::SocketAddr::from(([127, 0, 0, 1], 14540 + off));
        let fake = MavMessage::GLOBAL_POSITION_INT(
            mavlink::dialects::ardupilotmega::GLOBAL_POSITION_INT_DATA {
                lat: ((home.lat + 1.0) * 1e7) as i32,
                lon: (home.lon * 1e7) as i32,
                alt: 3_000_000,
                relative_alt: 100_000,
                ..Default::default()
            },
        );
        let mut frame = Vec::new();
        let from_vehicle = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        };
        cairn_sim::codec::encode_v2(&mut frame, from_vehicle, &fake);
        let spoofer = std::net::UdpSocket::bind("127.0.0.1:0").expect("spoofer socket");
        for _ in 0..300 {
            spoofer.send_to(&frame, agent_port).expect("spoof");
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
        let p = handle
            .status()
            .and_then(|s| s.vehicle.position)
            .expect("position");
        let truth = sim.truth(0).expect("vehicle").position;
        assert!(p.distance_m(&truth) < 50.0, "{p:?} vs {truth:?}");
    }

    // The mission goes on, signed, to the landing at home.
    let s = wait_for(&handle, 60.0, |s| s.mission_state == MissionState::Landed).await;
    assert!(
        s.as_ref()
            .is_some_and(|s| s.mission_state == MissionState::Landed),
        "{s:?}"
    );
    let t = sim.truth(0).expect("vehicle");
    assert!(t.enu.e.hypot(t.enu.n) < 5.0, "landed at {:?}", t.enu);
    // And everything the agent sent was: the simulator accepted it all signed.
    let st = sim.link_stats()[0].autopilot.signing;
    assert!(st.accepted > 100, "{st:?}");
    assert_eq!(st.refused_replayed, 0, "{st:?}");

    // The signing timestamp is on disk at the stop, ahead of every one used.
    handle.shutdown();
    let _ = tokio::time::timeout(Duration::from_secs(5), task_handle).await;
    let mut ts_path = key_file.as_os_str().to_owned();
    ts_path.push(".timestamp");
    let persisted = signing::read_timestamp(std::path::Path::new(&ts_path))
        .expect("timestamp file")
        .expect("a timestamp");
    assert!(
        persisted > signing::timestamp_now() - 60 * 100_000,
        "{persisted}"
    );

    // Every frame from the simulator was signed with the key: the agent refused none of them
    // for signing, only the spoofed ones (its flight log names each refusal's reason).
    let logs: Vec<_> = std::fs::read_dir(dir.path().join("logs"))
        .expect("log dir")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    let records = cairn_onboard::flight_log::read_records(&logs).expect("flight logs");
    let refused: Vec<_> = records
        .iter()
        .map(|r| r.data.to_string())
        .filter(|d| d.contains("signing:"))
        .collect();
    assert!(records.len() > 100, "{} records", records.len());
    assert!(
        refused.iter().all(|r| r.contains("unsigned frame")),
        "{refused:?}"
    );
    if spoofed {
        // Each reported refusal is an input and a /rejected event: at most 40, not 600.
        assert!(
            (2..=40).contains(&refused.len()),
            "{}: {refused:?}",
            refused.len()
        );
    } else {
        assert!(refused.is_empty(), "{refused:?}");
    }
    sim.shutdown();
}

#[test]
fn a_key_file_others_can_read_is_refused_by_the_agent_and_the_simulator() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().expect("tempdir");
    let key_file = dir.path().join("uav-1.key");
    signing::generate_key_file(&key_file).expect("key");
    std::fs::set_permissions(&key_file, std::fs::Permissions::from_mode(0o644)).expect("chmod");
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    let mut cfg = agent_config(dir.path());
    cfg.autopilot.signing.key_file = Some(key_file.clone());
    let e = rt
        .block_on(async { shell::spawn(cfg).map(|_| ()) })
        .expect_err("a 0644 key file must be refused");
    let e = e.to_string();
    assert!(
        e.contains("autopilot.signing") && e.contains("uav-1.key") && e.contains("mode 0644"),
        "{e}"
    );
    let e = runner::spawn(sim_config(Flavour::Px4, 4990, Some(&key_file)))
        .err()
        .expect("the simulator refuses it too")
        .to_string();
    assert!(
        e.contains("signing.key_files[0]") && e.contains("mode 0644"),
        "{e}"
    );
}
