//! `cairn mission`: flags, the terminal progress bar and key events, and the report.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use cairn_gcs::mission::{EventKind, TimelineEvent};
use cairn_tests::mission::{self, BrokerChoice, MissionOptions, Progress};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

#[derive(Args, Debug)]
pub struct MissionArgs {
    /// A known scenario (`lost-girl`) or a scenario TOML file.
    #[arg(long, default_value = "lost-girl")]
    scenario: String,
    /// Mission seconds per wall-clock second (simulator, agents and GCS alike).
    #[arg(long, default_value_t = 10.0)]
    speedup: f64,
    /// Number of drones (default: the scenario's).
    #[arg(long)]
    drones: Option<usize>,
    /// Mission minutes before the search is called off.
    #[arg(long, default_value_t = 60.0)]
    time_limit_min: f64,
    /// Who answers approvals: `approve-after:SECS` (unattended, mission seconds) or `wait`
    /// (only a person, through the GCS HTTP API).
    #[arg(long, default_value = "approve-after:30")]
    policy: String,
    /// Mission report directory.
    #[arg(long, default_value = "mission-report")]
    report: PathBuf,
    /// An external MQTT broker, `mqtt://HOST:PORT` (default: embedded rumqttd on loopback).
    #[arg(long)]
    broker: Option<String>,
    /// Seed of the simulator and the camera model.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Serve the GCS HTTP API and operator console at ADDR (`127.0.0.1:8080`; port 0 picks a
    /// free one). Needed for `--policy wait`.
    #[arg(long)]
    console: Option<String>,
    /// A `cairn-gcs` config TOML whose `[oversight]` table (operators, audit log, static dir,
    /// TLS) the console uses; other tables are ignored. Default: no operators (read-only),
    /// audit log in the report directory.
    #[arg(long)]
    console_config: Option<PathBuf>,
    /// Log filter for the components' own logs (stderr), e.g. `info` or `cairn_gcs=debug`.
    #[arg(long, default_value = "warn")]
    log: String,
}

fn describe(e: &TimelineEvent) -> String {
    let t = e.at.as_secs_f64();
    let what = match &e.kind {
        EventKind::MissionStarted => "mission started".to_string(),
        EventKind::ClueReceived { clue, label, drone } => {
            format!("clue {label} ({clue}) from {drone}")
        }
        EventKind::ClueDecision {
            label,
            decision,
            relevance,
            strategy,
            ..
        } => format!(
            "decision on {label}: {decision:?} (relevance {relevance}, strategy {strategy})"
        ),
        EventKind::ApprovalRequested { approval, .. } => format!("approval {approval} requested"),
        EventKind::ApprovalDecided {
            approval,
            verdict,
            operator,
        } => format!("approval {approval}: {verdict:?} by {operator}"),
        EventKind::DroneLost { drone } => format!("{drone} LOST"),
        EventKind::DroneOnline { drone } => format!("{drone} back online"),
        EventKind::TaskReassigned { task, from } => format!("task {task} taken from {from}"),
        EventKind::PersonFound { clue, drone } => format!("PERSON FOUND: {clue} by {drone}"),
        other => format!("{other:?}"),
    };
    let why: String = e.rationale.chars().take(140).collect();
    format!("[{:>7.1} s] {what} — {why}", t)
}

/// The console's settings from `--console` and `--console-config`.
fn console_config(
    a: &MissionArgs,
) -> anyhow::Result<Option<cairn_gcs::oversight::OversightConfig>> {
    if a.console.is_none() && a.console_config.is_none() {
        return Ok(None);
    }
    let mut cfg = match &a.console_config {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("--console-config {}", p.display()))?;
            let mut table: toml::Table = toml::from_str(&text)
                .with_context(|| format!("--console-config {}", p.display()))?;
            match table.remove("oversight") {
                Some(v) => v
                    .try_into()
                    .with_context(|| format!("--console-config {}: [oversight]", p.display()))?,
                None => cairn_gcs::oversight::OversightConfig::default(),
            }
        }
        None => cairn_gcs::oversight::OversightConfig {
            audit_log: a.report.join("audit.jsonl"),
            ..Default::default()
        },
    };
    if let Some(addr) = &a.console {
        cfg.bind = addr.clone();
    }
    Ok(Some(cfg))
}

pub fn run(a: MissionArgs) -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_new(&a.log)
                .with_context(|| format!("--log `{}`", a.log))?,
        )
        .with_writer(std::io::stderr)
        .init();
    let broker = match &a.broker {
        Some(u) => BrokerChoice::parse(u).map_err(anyhow::Error::msg)?,
        None => BrokerChoice::Embedded,
    };
    if !(a.time_limit_min.is_finite() && a.time_limit_min > 0.0) {
        anyhow::bail!("--time-limit-min {}: must be > 0", a.time_limit_min);
    }
    let console = console_config(&a)?;
    let opts = MissionOptions {
        scenario: mission::scenario_path(&a.scenario).map_err(anyhow::Error::msg)?,
        speedup: a.speedup,
        drones: a.drones,
        time_limit: Duration::from_secs_f64(a.time_limit_min * 60.0),
        policy: mission::parse_policy(&a.policy).map_err(anyhow::Error::msg)?,
        broker,
        seed: a.seed,
        work_dir: a.report.join("work"),
        kill: None,
        startup_timeout_s: 60.0,
        console,
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let bar = ProgressBar::new(1000);
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{bar:40}] {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.enable_steady_tick(Duration::from_millis(200));
    let b = bar.clone();
    let outcome = rt.block_on(mission::fly(opts, move |p| match p {
        Progress::Starting(s) => b.println(format!("  {s}")),
        Progress::Injected(s) => b.println(format!("! {s}")),
        Progress::Console(url) => b.println(format!("  console: listening on {url}")),
        Progress::Event(e) => b.println(describe(&e)),
        Progress::Tick {
            now,
            limit,
            found,
            dominant,
        } => {
            let frac = (now.as_secs_f64() / limit.as_secs_f64().max(1.0)).clamp(0.0, 1.0);
            b.set_position((frac * 1000.0) as u64);
            b.set_message(format!(
                "t = {:.0} s of {:.0} s  dominant {dominant}{}",
                now.as_secs_f64(),
                limit.as_secs_f64(),
                if found { "  FOUND" } else { "" }
            ));
        }
    }))?;
    bar.finish_and_clear();
    let files = mission::report::write(&outcome, &a.report)?;
    match &outcome.found {
        Some((clue, t)) => println!(
            "Found: {clue} after {:.1} mission minutes ({:.0} s wall).",
            (t - outcome.started_s) / 60.0,
            outcome.wall_s
        ),
        None => println!(
            "Not found within {:.0} mission minutes ({:.0} s wall).",
            outcome.time_limit_s / 60.0,
            outcome.wall_s
        ),
    }
    println!(
        "Report: {} ({} files: summary.md, timeline.md/json, belief.svg, paths.svg, logs/)",
        a.report.display(),
        files.len()
    );
    if outcome.succeeded() {
        Ok(())
    } else {
        std::process::exit(2)
    }
}
