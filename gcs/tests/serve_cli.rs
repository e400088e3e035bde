//! `cairn-gcs serve`, `status` and `replay` as a user runs them: the binary, a mission file
//! the user wrote with their own GeoJSON map, SIGTERM, `kill -9` and a restart.

#![allow(clippy::unwrap_used)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

fn exe() -> &'static str {
    env!("CARGO_BIN_EXE_cairn-gcs")
}

fn kb() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../knowledge_base")
}

/// The lost-girl briefing as a user's mission file: no `[truth]`, its map copied next to it
/// under the user's own name.
fn user_mission(dir: &Path, edit: impl FnOnce(&mut toml::Table)) -> PathBuf {
    let text =
        std::fs::read_to_string(kb().join("scenarios/missions/lost_girl_bear_lake.toml")).unwrap();
    let mut t: toml::Table = toml::from_str(&text).unwrap();
    t.remove("truth");
    t.remove("kb_scenario");
    std::fs::copy(
        kb().join("scenarios/maps/rocky_lake.geojson"),
        dir.join("my_search_area.geojson"),
    )
    .unwrap();
    t.insert("map".into(), "my_search_area.geojson".into());
    edit(&mut t);
    let p = dir.join("mission.toml");
    std::fs::write(&p, toml::to_string(&t).unwrap()).unwrap();
    p
}

fn briefing(t: &mut toml::Table) -> &mut toml::Table {
    t.get_mut("briefing").unwrap().as_table_mut().unwrap()
}

fn refused(mission: &Path) -> String {
    let mut child = Command::new(exe())
        .args(["serve", "--bind", "127.0.0.1:0", "--mission"])
        .arg(mission)
        .arg("--state-dir")
        .arg(mission.with_file_name("state"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let end = Instant::now() + Duration::from_secs(60);
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        if Instant::now() > end {
            let _ = child.kill();
            panic!(
                "{}: a bad mission file was accepted (serve kept running)",
                mission.display()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(!status.success(), "a bad mission file was accepted");
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    err
}

#[test]
fn bad_mission_files_are_refused_at_start_with_file_field_and_reason() {
    type Edit = Box<dyn FnOnce(&mut toml::Table)>;
    let cases: Vec<(&str, Edit, &[&str])> = vec![
        (
            "missing geofence",
            Box::new(|t| {
                briefing(t).remove("geofence");
            }),
            &["missing field `geofence`"],
        ),
        (
            "LKP outside the geofence",
            Box::new(|t| {
                let lkp = briefing(t).get_mut("lkp").unwrap().as_table_mut().unwrap();
                lkp.insert("lat".into(), 40.40.into());
            }),
            &["briefing.lkp", "outside the geofence"],
        ),
        (
            "unknown profile",
            Box::new(|t| {
                briefing(t).insert("profile".into(), "astronaut".into());
            }),
            &["briefing.profile", "astronaut"],
        ),
        (
            "a map that does not cover the geofence",
            Box::new(|t| {
                let fence = briefing(t)
                    .get_mut("geofence")
                    .unwrap()
                    .as_array_mut()
                    .unwrap();
                let far = fence[2].as_table_mut().unwrap();
                far.insert("lat".into(), 40.45.into());
            }),
            &["briefing.geofence[2]", "off the map"],
        ),
        (
            "ground truth in the GCS's file",
            Box::new(|t| {
                let mut truth = toml::Table::new();
                truth.insert("person_clue".into(), "x".into());
                t.insert("truth".into(), truth.into());
            }),
            &["truth", "ground truth"],
        ),
        (
            "a reasoner that is none of the known kinds",
            Box::new(|t| {
                let mut gcs = toml::Table::new();
                gcs.insert("reasoner".into(), "gpt-4".into());
                t.insert("gcs".into(), gcs.into());
            }),
            &["gcs.reasoner", "gpt-4", "openai:http(s)://HOST:PORT"],
        ),
    ];
    for (what, edit, want) in cases {
        let dir = tempfile::tempdir().unwrap();
        let m = user_mission(dir.path(), edit);
        let err = refused(&m);
        assert!(
            err.contains("mission.toml"),
            "{what}: the file is named: {err}"
        );
        for w in want {
            assert!(err.contains(w), "{what}: `{w}` in {err}");
        }
        assert!(!err.contains("panicked"), "{what}: {err}");
    }
}

/// A running `serve` and the lines of its stdout.
struct Served {
    child: Child,
    lines: mpsc::Receiver<String>,
    seen: Vec<String>,
}

impl Served {
    /// `serve` with its own embedded broker on `broker_port`.
    fn start(mission: &Path, state: &Path, broker_port: u16) -> Served {
        let broker = format!("127.0.0.1:{broker_port}");
        Served::spawn(
            mission,
            state,
            &["--embedded-broker", &broker, "--speedup", "20"],
        )
    }

    fn spawn(mission: &Path, state: &Path, extra: &[&str]) -> Served {
        let mut child = Command::new(exe())
            .args(["serve", "--mission"])
            .arg(mission)
            .arg("--state-dir")
            .arg(state)
            .args(["--bind", "127.0.0.1:0"])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let out = child.stdout.take().unwrap();
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for l in BufReader::new(out).lines().map_while(Result::ok) {
                if tx.send(l).is_err() {
                    break;
                }
            }
        });
        Served {
            child,
            lines,
            seen: Vec::new(),
        }
    }

    /// Waits for a line starting with `prefix`; returns it.
    fn line(&mut self, prefix: &str) -> String {
        if let Some(l) = self.seen.iter().find(|l| l.starts_with(prefix)) {
            return l.clone();
        }
        let end = Instant::now() + Duration::from_secs(60);
        while Instant::now() < end {
            if let Ok(l) = self.lines.recv_timeout(Duration::from_millis(200)) {
                self.seen.push(l.clone());
                if l.starts_with(prefix) {
                    return l;
                }
            }
        }
        panic!("no `{prefix}` line; got {:?}", self.seen);
    }

    fn url(&mut self) -> String {
        self.line("console ")
            .trim_start_matches("console ")
            .to_owned()
    }
}

/// The number just before `suffix` in a line, e.g. 42 in "...: 42 inputs replayed".
fn count_before(line: &str, suffix: &str) -> u64 {
    let head = &line[..line
        .find(suffix)
        .unwrap_or_else(|| panic!("`{suffix}` in {line}"))];
    head.rsplit(|c: char| !c.is_ascii_digit())
        .next()
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("a number before `{suffix}` in {line}"))
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn status(url: &str) -> (bool, String) {
    let out = Command::new(exe())
        .args(["status", "--url", url])
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr),
    )
}

#[test]
fn serve_runs_a_users_mission_stops_on_sigterm_and_resumes_after_kill_9() {
    let dir = tempfile::tempdir().unwrap();
    let mission = user_mission(dir.path(), |_| {});
    let state = dir.path().join("state");

    // 1. Start, ask how it goes, stop with SIGTERM.
    let mut s = Served::start(&mission, &state, free_port());
    let first = s.line("mission ");
    assert!(first.contains("lost-girl-bear-lake"), "{first}");
    assert!(first.contains("my_search_area.geojson"), "{first}");
    let url = s.url();
    let mut connected = String::new();
    for _ in 0..50 {
        let (ok, text) = status(&url);
        assert!(ok, "{text}");
        if text.contains("broker: connected") {
            connected = text;
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(
        connected.contains("mission lost-girl-bear-lake"),
        "{connected}"
    );
    assert!(connected.contains("searching"), "{connected}");
    assert!(connected.contains("pending approvals: 0"), "{connected}");
    let term = Command::new("kill")
        .args(["-TERM", &s.child.id().to_string()])
        .status()
        .unwrap();
    assert!(term.success());
    let code = s.child.wait().unwrap();
    assert!(code.success(), "SIGTERM is a clean stop: {code}");
    let stopped = s.line("stopped cleanly");
    let first_inputs = count_before(&stopped, " inputs journaled");
    assert!(state.join("recording-1.mcap").is_file());

    // 2. The same command resumes; then it is killed with SIGKILL mid-mission.
    let mut s = Served::start(&mission, &state, free_port());
    let resumed = s.line("resumed from ");
    assert!(resumed.contains("journal.jsonl"), "{resumed}");
    assert_eq!(
        count_before(&resumed, " inputs replayed"),
        first_inputs,
        "{resumed}"
    );
    let url = s.url();
    // Long enough for the once-a-second journal sync.
    std::thread::sleep(Duration::from_millis(3000));
    let (ok, text) = status(&url);
    assert!(ok, "{text}");
    s.child.kill().unwrap();
    let _ = s.child.wait();
    let (ok, text) = status(&url);
    assert!(!ok, "a killed GCS does not answer: {text}");

    // 3. Started again, it resumes what the killed one journaled.
    let mut s = Served::start(&mission, &state, free_port());
    let again = s.line("resumed from ");
    assert!(
        count_before(&again, " inputs replayed") > first_inputs,
        "what the killed GCS synced is kept: {again}"
    );
    let url = s.url();
    let (ok, text) = status(&url);
    assert!(ok && text.contains("mission lost-girl-bear-lake"), "{text}");
    s.child.kill().unwrap();
    let _ = s.child.wait();

    // 4. Each recording, finished or cut off by the kill, replays to the same decisions.
    for n in 1..=3 {
        let rec = state.join(format!("recording-{n}.mcap"));
        let out = Command::new(exe())
            .arg("replay")
            .arg(&rec)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout).into_owned()
            + &String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{}: {text}", rec.display());
        assert!(text.contains("identical"), "{text}");
    }
}

/// mosquitto on `port` (Debian's package; .ci/setup installs it).
fn mosquitto(dir: &Path, port: u16) -> Option<Child> {
    let bin = Path::new("/usr/sbin/mosquitto");
    if !bin.is_file() {
        assert!(
            std::env::var_os("CAIRN_REQUIRE_EXTERNAL").is_none(),
            "mosquitto is not installed"
        );
        eprintln!("SKIPPED: no /usr/sbin/mosquitto");
        return None;
    }
    let conf = dir.join("mosquitto.conf");
    std::fs::write(
        &conf,
        format!("listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\n"),
    )
    .unwrap();
    Some(
        Command::new(bin)
            .arg("-c")
            .arg(&conf)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    )
}

fn wait_status(url: &str, want: &str) -> String {
    let end = Instant::now() + Duration::from_secs(30);
    let mut last = String::new();
    while Instant::now() < end {
        let (ok, text) = status(url);
        if ok && text.contains(want) {
            return text;
        }
        last = text;
        std::thread::sleep(Duration::from_millis(200));
    }
    panic!("status never said `{want}`; last: {last}");
}

#[test]
fn serve_rides_out_a_broker_restart() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let Some(mut broker) = mosquitto(dir.path(), port) else {
        return;
    };
    let mission = user_mission(dir.path(), |_| {});
    let url_arg = format!("mqtt://127.0.0.1:{port}");
    let mut s = Served::spawn(&mission, &dir.path().join("state"), &["--broker", &url_arg]);
    let url = s.url();
    wait_status(&url, "broker: connected");
    broker.kill().unwrap();
    broker.wait().unwrap();
    wait_status(&url, "broker: NOT connected");
    let mut broker = mosquitto(dir.path(), port).unwrap();
    // The shell reconnects with backoff (at most `reconnect_max_ms`, 10 s by default).
    wait_status(&url, "broker: connected");
    let _ = s.child.kill();
    let _ = s.child.wait();
    let _ = broker.kill();
    let _ = broker.wait();
}

/// Under systemd (`deploy/cairn-gcs.service`, Type=notify, WatchdogSec): READY once the
/// mission is up, then a watchdog ping every second while the core answers its ticks.
#[test]
fn serve_tells_systemd_it_is_ready_and_pings_the_watchdog() {
    let dir = tempfile::tempdir().unwrap();
    let sock_path = dir.path().join("notify.sock");
    let sock = std::os::unix::net::UnixDatagram::bind(&sock_path).unwrap();
    sock.set_read_timeout(Some(Duration::from_secs(30)))
        .unwrap();
    let mission = user_mission(dir.path(), |_| {});
    let mut child = Command::new(exe())
        .args(["serve", "--mission"])
        .arg(&mission)
        .arg("--state-dir")
        .arg(dir.path().join("state"))
        .args([
            "--embedded-broker",
            &format!("127.0.0.1:{}", free_port()),
            "--bind",
            "127.0.0.1:0",
        ])
        .env("NOTIFY_SOCKET", &sock_path)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut got = Vec::new();
    let mut buf = [0u8; 256];
    while !(got.iter().any(|m: &String| m.contains("READY=1"))
        && got.iter().filter(|m| m.contains("WATCHDOG=1")).count() >= 2)
    {
        match sock.recv(&mut buf) {
            Ok(n) => got.push(String::from_utf8_lossy(&buf[..n]).into_owned()),
            Err(e) => {
                let _ = child.kill();
                panic!("no notification ({e}); got {got:?}");
            }
        }
    }
    let _ = child.kill();
    let _ = child.wait();
}
