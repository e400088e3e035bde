//! cairn-sim against independent MAVLink clients from PyPI (pymavlink, MAVSDK, MAVProxy),
//! over real sockets. The Python side lives in `tests/clients/*.py` and asserts ACK codes
//! and positions itself; here we start the sim, run the client, and check ground truth.
//!
//! Needs `CAIRN_PYTHON` (the venv python that `.ci/setup.d/sim.sh` fills); without it the
//! tests print "skipped: ..." unless `CAIRN_REQUIRE_EXTERNAL=1`.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use cairn_sim::config::{Flavour, SimConfig};
use cairn_sim::runner;

fn skip(reason: &str) -> Option<PathBuf> {
    if std::env::var("CAIRN_REQUIRE_EXTERNAL").as_deref() == Ok("1") {
        panic!("required external dependency missing: {reason}");
    }
    eprintln!("skipped: {reason}");
    None
}

/// The venv python, if it has `module`.
fn python_with(module: &str) -> Option<PathBuf> {
    let Some(py) = std::env::var_os("CAIRN_PYTHON").map(PathBuf::from) else {
        return skip("CAIRN_PYTHON is not set (run .ci/setup)");
    };
    let ok = Command::new(&py)
        .args(["-W", "ignore", "-c", &format!("import {module}")])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    if !ok {
        return skip(&format!(
            "python module {module} not installed in {}",
            py.display()
        ));
    }
    Some(py)
}

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/clients")
        .join(name)
}

/// Kills the child (ours) when dropped.
struct Guard(Child);

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Runs a client script to completion (or `timeout`), returning its JSON line.
fn run_client(py: &Path, args: &[String], timeout: Duration) -> serde_json::Value {
    let child = Command::new(py)
        .arg("-W")
        .arg("ignore")
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start python client");
    let mut g = Guard(child);
    let start = Instant::now();
    loop {
        if let Some(_status) = g.0.try_wait().expect("wait client") {
            break;
        }
        assert!(
            start.elapsed() < timeout,
            "client {args:?} ran past {timeout:?}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let mut out = String::new();
    let mut err = String::new();
    use std::io::Read;
    if let Some(mut s) = g.0.stdout.take() {
        s.read_to_string(&mut out).expect("read stdout");
    }
    if let Some(mut s) = g.0.stderr.take() {
        s.read_to_string(&mut err).expect("read stderr");
    }
    let line = out
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .unwrap_or_else(|| panic!("no JSON from client; stdout {out}; stderr {err}"));
    let v: serde_json::Value = serde_json::from_str(line).expect("client JSON");
    assert_eq!(v["ok"], true, "client failed: {v}\nstderr: {err}");
    v
}

fn config(flavour: Flavour, offset: u16, speedup: f64) -> SimConfig {
    let mut c = SimConfig {
        flavour,
        speedup,
        ..SimConfig::default()
    };
    c.ports.port_offset = offset;
    c.ports.px4_gcs_link = false;
    c
}

fn assert_landed_home(sim: &runner::SimHandle) {
    let t = sim.truth(0).expect("vehicle 0");
    assert!(!t.armed && t.landed, "{t:?}");
    assert!(t.enu.e.hypot(t.enu.n) < 2.0, "landed {:?} from home", t.enu);
    assert!(t.battery_pct < 100.0, "the flight used energy");
}

#[test]
fn pymavlink_flies_px4_over_udp() {
    let Some(py) = python_with("pymavlink") else {
        return;
    };
    let cfg = config(Flavour::Px4, 3000, 10.0);
    let sim = runner::spawn(cfg).expect("sim");
    let ep = &sim.endpoints()[0];
    let url = format!("udpin:{}", ep.udp_remote.expect("PX4 remote"));
    let v = run_client(
        &py,
        &[
            script("pymavlink_flight.py").display().to_string(),
            "--url".into(),
            url,
            "--flavour".into(),
            "px4".into(),
            "--timescale".into(),
            "10".into(),
        ],
        Duration::from_secs(90),
    );
    assert_eq!(v["reached"], serde_json::json!([0, 1, 2, 3, 4]));
    assert_landed_home(&sim);
    let stats = sim.link_stats();
    assert!(
        stats[0].decode.frames > 20 && stats[0].decode.bad_crc == 0,
        "{:?}",
        stats[0]
    );
}

#[test]
fn pymavlink_flies_ardupilot_over_tcp() {
    let Some(py) = python_with("pymavlink") else {
        return;
    };
    let cfg = config(Flavour::ArduPilot, 3010, 10.0);
    let sim = runner::spawn(cfg).expect("sim");
    let url = format!("tcp:{}", sim.endpoints()[0].tcp.expect("tcp"));
    let v = run_client(
        &py,
        &[
            script("pymavlink_flight.py").display().to_string(),
            "--url".into(),
            url,
            "--flavour".into(),
            "ardupilot".into(),
            "--timescale".into(),
            "10".into(),
        ],
        Duration::from_secs(90),
    );
    assert_eq!(v["reached"], serde_json::json!([1, 2, 3, 4, 5]));
    assert_landed_home(&sim);
}

#[test]
fn mavsdk_flies_px4_mission_with_telemetry() {
    let Some(py) = python_with("mavsdk") else {
        return;
    };
    let cfg = config(Flavour::Px4, 3020, 5.0);
    let sim = runner::spawn(cfg).expect("sim");
    let remote = sim.endpoints()[0].udp_remote.expect("PX4 remote");
    let url = format!("udpin://0.0.0.0:{}", remote.port());
    let v = run_client(
        &py,
        &[
            script("mavsdk_flight.py").display().to_string(),
            "--url".into(),
            url,
            "--grpc-port".into(),
            "51020".into(),
        ],
        Duration::from_secs(120),
    );
    assert!(v["positions"].as_u64().unwrap_or(0) > 50, "{v}");
    assert_landed_home(&sim);
}

#[test]
fn pymavlink_through_mavproxy_router() {
    let Some(py) = python_with("MAVProxy") else {
        return;
    };
    let mavproxy = py
        .parent()
        .map(|d| d.join("mavproxy.py"))
        .filter(|p| p.exists());
    let Some(mavproxy) = mavproxy else {
        skip("mavproxy.py not found next to CAIRN_PYTHON");
        return;
    };
    let cfg = config(Flavour::ArduPilot, 3030, 10.0);
    let sim = runner::spawn(cfg).expect("sim");
    let tcp = sim.endpoints()[0].tcp.expect("tcp");
    let state = tempfile::tempdir().expect("tempdir");
    let out_port = 15790;
    let router = Command::new(&py)
        .arg(&mavproxy)
        .arg(format!("--master=tcp:{tcp}"))
        .arg(format!("--out=udp:127.0.0.1:{out_port}"))
        .args(["--daemon", "--non-interactive"])
        .arg(format!("--state-basedir={}", state.path().display()))
        .current_dir(state.path())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start MAVProxy");
    let _router = Guard(router);
    // MAVProxy connects to the sim as a TCP client.
    let t0 = Instant::now();
    while sim.link_stats()[0].tcp_clients == 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "MAVProxy never connected"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let v = run_client(
        &py,
        &[
            script("pymavlink_flight.py").display().to_string(),
            "--url".into(),
            format!("udpin:127.0.0.1:{out_port}"),
            "--flavour".into(),
            "ardupilot".into(),
            "--timescale".into(),
            "10".into(),
        ],
        Duration::from_secs(90),
    );
    assert_eq!(v["reached"], serde_json::json!([1, 2, 3, 4, 5]));
    assert_landed_home(&sim);
}

/// pymavlink's own signing implementation against the simulator's (an independent check of
/// both sides' signatures): the vehicle's frames verify, a signed command is answered, the
/// same command with an old timestamp (a replay) and an unsigned one are dropped.
fn pymavlink_signing(flavour: Flavour, offset: u16) {
    let Some(py) = python_with("pymavlink") else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let key_file = dir.path().join("fc.key");
    let key_hex = "c41f".repeat(16);
    std::fs::write(&key_file, &key_hex).expect("write key");
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&key_file, std::fs::Permissions::from_mode(0o600)).expect("chmod");
    }
    let mut cfg = config(flavour, offset, 5.0);
    cfg.signing.key_files = vec![key_file];
    let sim = runner::spawn(cfg).expect("sim");
    let ep = &sim.endpoints()[0];
    let url = match flavour {
        Flavour::Px4 => format!("udpin:{}", ep.udp_remote.expect("PX4 remote")),
        Flavour::ArduPilot => format!("tcp:{}", ep.tcp.expect("tcp")),
    };
    let v = run_client(
        &py,
        &[
            script("pymavlink_signing.py").display().to_string(),
            "--url".into(),
            url,
            "--key-hex".into(),
            key_hex,
        ],
        Duration::from_secs(40),
    );
    assert!(v["goodsig"].as_u64().unwrap_or(0) >= 5, "{v}");
    // The stats are refreshed every 100 ms.
    std::thread::sleep(Duration::from_millis(300));
    let s = sim.link_stats()[0].autopilot.signing;
    assert!(s.accepted >= 2, "{s:?}");
    assert!(s.refused_replayed >= 1, "{s:?}");
    assert!(s.refused_unsigned >= 1, "{s:?}");
    assert_eq!(s.refused_bad_signature, 0, "{s:?}");
}

#[test]
fn pymavlink_signing_px4_over_udp() {
    pymavlink_signing(Flavour::Px4, 3040);
}

#[test]
fn pymavlink_signing_ardupilot_over_tcp() {
    pymavlink_signing(Flavour::ArduPilot, 3050);
}
