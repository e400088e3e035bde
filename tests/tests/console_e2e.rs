//! The operator console end to end in headless Chromium, on live missions: two `cairn
//! mission --console` runs of the lost-girl scenario (the simulator's drones and real agents;
//! policy: wait for a human) and the Playwright script gcs/ui/e2e/console.mjs, which signs in,
//! approves (run 1) or rejects (run 2) the Region → Waterways switch the red hat asks for,
//! checks the belief and that the page runs under its Content-Security-Policy (no violation;
//! an injected inline script is blocked), and saves screenshots.
//!
//! Needs Chromium (/usr/bin/chromium or CAIRN_CHROMIUM), Node, gcs/ui/node_modules (npm ci)
//! and gcs/ui/dist (npx vite build); see .ci/setup.d/ui.sh. Without them the test prints
//! why it skipped, unless CAIRN_REQUIRE_EXTERNAL=1, when it fails.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test fixtures

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn ui() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../gcs/ui")
}

/// Why the test cannot run here, if it cannot.
fn missing() -> Option<String> {
    let chromium = std::env::var("CAIRN_CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    if !Path::new(&chromium).exists() {
        return Some(format!(
            "no Chromium at {chromium} (apt-get install chromium)"
        ));
    }
    if Command::new("node").arg("--version").output().is_err() {
        return Some("no node in PATH".into());
    }
    if !ui().join("node_modules/playwright-core").is_dir() {
        return Some("gcs/ui/node_modules/playwright-core missing (cd gcs/ui && npm ci)".into());
    }
    if !ui().join("dist/index.html").is_file() {
        return Some("gcs/ui/dist missing (cd gcs/ui && npx vite build)".into());
    }
    None
}

struct Console {
    child: Child,
    url: String,
}

impl Drop for Console {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn start(config: &Path, report: &Path) -> Console {
    let mut child = Command::new(env!("CARGO_BIN_EXE_cairn"))
        .args([
            "mission",
            "--scenario",
            "lost-girl",
            "--policy",
            "wait",
            "--speedup",
            "10",
            "--console",
            "127.0.0.1:0",
        ])
        .arg("--console-config")
        .arg(config)
        .arg("--report")
        .arg(report)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let out = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            if let Some(u) = line.trim().strip_prefix("console: listening on ") {
                let _ = tx.send(u.trim().to_string());
            }
        }
    });
    let url = rx
        .recv_timeout(Duration::from_secs(60))
        .expect("the mission prints its console's address");
    Console { child, url }
}

#[test]
fn console_in_headless_chromium() {
    if let Some(why) = missing() {
        if std::env::var("CAIRN_REQUIRE_EXTERNAL").as_deref() == Ok("1") {
            panic!("CAIRN_REQUIRE_EXTERNAL=1 but {why}");
        }
        println!("skipped: {why}");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let password = "field laptop 7";
    let hash = cairn_gcs::oversight::auth::hash_password(password).unwrap();
    let config = dir.path().join("gcs.toml");
    std::fs::write(
        &config,
        format!(
            "[oversight]\nstatic_dir = \"{}\"\n\n[[oversight.operators]]\nname = \"ana\"\npassword_hash = \"{hash}\"\n",
            ui().join("dist").display()
        ),
    )
    .unwrap();
    let (report1, report2) = (dir.path().join("approve"), dir.path().join("reject"));
    // The console config has no audit_log: each run's goes to its report folder.
    let approve = start(&config, &report1);
    let reject = start(&config, &report2);
    let (audit1, audit2) = (report1.join("audit.jsonl"), report2.join("audit.jsonl"));
    let shots = std::env::var("CAIRN_SCREENSHOTS")
        .map(PathBuf::from)
        .unwrap_or_else(|_| Path::new(env!("CARGO_TARGET_TMPDIR")).join("console-screenshots"));
    let t0 = Instant::now();
    let out = Command::new("node")
        .arg(ui().join("e2e/console.mjs"))
        .current_dir(ui())
        .env("CAIRN_URL_APPROVE", &approve.url)
        .env("CAIRN_URL_REJECT", &reject.url)
        .env("CAIRN_OPERATOR", "ana")
        .env("CAIRN_PASSWORD", password)
        .env("CAIRN_SCREENSHOTS", &shots)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}");
    eprintln!("{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        out.status.success(),
        "the browser test failed after {:?}",
        t0.elapsed()
    );
    for s in [
        "console-main.png",
        "console-approval.png",
        "console-belief.png",
        "console-inspector.png",
        "console-log.png",
    ] {
        let p = shots.join(s);
        assert!(
            std::fs::metadata(&p)
                .map(|m| m.len() > 10_000)
                .unwrap_or(false),
            "screenshot {}",
            p.display()
        );
    }
    // The server side recorded who decided, in each run's audit log.
    let entries = |p: &Path| -> Vec<serde_json::Value> {
        std::fs::read_to_string(p)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    };
    let verdict = |p: &Path| {
        entries(p)
            .into_iter()
            .find(|e| {
                e["event"] == "decision" && e["outcome"] == "applied" && e["operator"] == "ana"
            })
            .map(|e| {
                e["detail"]["verdict"]["verdict"]
                    .as_str()
                    .unwrap_or("")
                    .to_string()
            })
    };
    assert_eq!(verdict(&audit1).as_deref(), Some("approve"));
    assert_eq!(verdict(&audit2).as_deref(), Some("reject"));
    // Each audit log is an unbroken hash chain (`cairn-gcs audit verify`).
    for p in [&audit1, &audit2] {
        let v = cairn_gcs::oversight::audit::verify_file(p).unwrap();
        assert!(v.ok() && v.entries > 0, "{}: {:?}", p.display(), v.problems);
    }
    println!("screenshots: {}", shots.display());
}
