//! `cairn mission`: flags, the terminal progress bar and key events, and the report.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use std::io::IsTerminal as _;

use cairn::mission::{self, BrokerChoice, MissionOptions, Progress};
use cairn_gcs::mission::TimelineEvent;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

#[derive(Args, Debug)]
pub struct MissionArgs {
    /// A known scenario (`lost-girl`) or a scenario TOML file.
    #[arg(long, default_value = "lost-girl")]
    scenario: String,
    /// Fly a mission generated on this map file instead of `--scenario` (any map in the
    /// format, e.g. from `cairn-kb import-osm` or `cairn-sim gen-map`); the scenario is
    /// written to the report directory as `scenario.toml`.
    #[arg(long, conflicts_with = "scenario")]
    map: Option<PathBuf>,
    /// With --map: the lost person's profile (a knowledge-base id, e.g. `hiker`,
    /// `dementia`); default: picked by the seed.
    #[arg(long, requires = "map")]
    profile: Option<String>,
    /// Mission seconds per wall-clock second (simulator, agents and GCS alike).
    #[arg(long, default_value_t = 10.0)]
    speedup: f64,
    /// Number of drones (default: the scenario's).
    #[arg(long)]
    drones: Option<usize>,
    /// Mission minutes before the search is called off.
    #[arg(long, default_value_t = 60.0)]
    time_limit_min: f64,
    /// Mission minutes the recalled swarm has to land after the search ends; exceeding it
    /// fails the run (exit code 3).
    #[arg(long, default_value_t = 15.0)]
    recall_timeout_min: f64,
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
    /// TLS) the console uses; other tables are ignored. Default: no operators (read-only);
    /// the audit log is in the report directory unless the table names one.
    #[arg(long)]
    console_config: Option<PathBuf>,
    /// Every part its own OS process, as deployed: Debian's mosquitto, `cairn-sim`, one
    /// `cairn-onboard` per drone and `cairn-gcs serve` (the binaries beside this one, or in
    /// $CAIRN_BIN_DIR). Their logs go under `<report>/work/`.
    #[arg(long, conflicts_with_all = ["broker", "console", "console_config"])]
    processes: bool,
    /// TLS on every MQTT connection, one certificate per node and broker ACLs: the run
    /// provisions the mission's identities into `<report>/work/pki` and uses Debian's
    /// mosquitto as the broker (a drone may publish only under its own node); and MAVLink 2
    /// signing with a key per drone (`<report>/work/pki/mavlink/`) between each agent and its
    /// simulated flight controller, which then drops unsigned commands. The default with
    /// --processes.
    #[arg(long, conflicts_with_all = ["broker", "insecure"])]
    secure: bool,
    /// With --processes: plaintext MQTT, anonymous, no ACLs (as without --processes).
    #[arg(long, requires = "processes")]
    insecure: bool,
    /// With --processes: the broker, the GCS and each drone's agent in a network namespace of
    /// its own, joined by bridges, as on separate hosts (needs root and iproute2; removed when
    /// the run ends). The simulator stays on this host, on a bridge of its own.
    #[arg(long, requires = "processes")]
    netns: bool,
    /// With --processes: kill the GCS with SIGKILL at this mission minute and start it again
    /// (it resumes from its journal).
    #[arg(long, requires = "processes")]
    kill_gcs_at_min: Option<f64>,
    /// The GCS's clue reasoner: `deterministic`, `openai:URL` (an OpenAI-compatible
    /// server), `local` (the GGUF in $CAIRN_SMOLLM2_GGUF) or `local:PATH`. Default: the
    /// scenario's `[gcs] reasoner`, else deterministic. Model calls run beside the mission.
    #[arg(long)]
    reasoner: Option<String>,
    /// Wall seconds a model may take on one stage before the deterministic reasoner
    /// answers it instead.
    #[arg(long, default_value_t = 30.0)]
    stage_deadline_s: f64,
    /// Log filter for the components' own logs (stderr), e.g. `info` or `cairn_gcs=debug`.
    #[arg(long, default_value = "warn")]
    log: String,
}

/// One key event as a terminal line: mission time, what happened, and why (shortened).
fn describe(e: &TimelineEvent) -> String {
    let why: String = e.rationale.chars().take(140).collect();
    let sep = if why.is_empty() { "" } else { " — " };
    format!("[{:>7.1} s] {}{sep}{why}", e.at.as_secs_f64(), e.sentence())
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
            let section = table.remove("oversight");
            let has_audit_log = section
                .as_ref()
                .is_some_and(|v| v.get("audit_log").is_some());
            let mut cfg: cairn_gcs::oversight::OversightConfig = match section {
                Some(v) => v
                    .try_into()
                    .with_context(|| format!("--console-config {}: [oversight]", p.display()))?,
                None => cairn_gcs::oversight::OversightConfig::default(),
            };
            if !has_audit_log {
                cfg.audit_log = a.report.join("audit.jsonl");
            }
            cfg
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
        .with_ansi(std::io::stderr().is_terminal())
        .init();
    let broker = match &a.broker {
        Some(u) => BrokerChoice::parse(u).map_err(anyhow::Error::msg)?,
        None => BrokerChoice::Embedded,
    };
    if !(a.time_limit_min.is_finite() && a.time_limit_min > 0.0) {
        anyhow::bail!("--time-limit-min {}: must be > 0", a.time_limit_min);
    }
    if !(a.recall_timeout_min.is_finite() && a.recall_timeout_min > 0.0) {
        anyhow::bail!("--recall-timeout-min {}: must be > 0", a.recall_timeout_min);
    }
    let console = console_config(&a)?;
    let opts = MissionOptions {
        scenario: match &a.map {
            Some(map) => mission::scenario_on_map(
                map,
                a.profile.as_deref(),
                a.seed,
                a.drones.and_then(|d| u8::try_from(d).ok()),
                &a.report,
            )
            .map_err(anyhow::Error::msg)?,
            None => mission::scenario_path(&a.scenario).map_err(anyhow::Error::msg)?,
        },
        speedup: a.speedup,
        drones: a.drones,
        time_limit: Duration::from_secs_f64(a.time_limit_min * 60.0),
        policy: mission::parse_policy(&a.policy).map_err(anyhow::Error::msg)?,
        broker,
        seed: a.seed,
        work_dir: a.report.join("work"),
        kill: None,
        startup_timeout_s: 60.0,
        recall_timeout: Duration::from_secs_f64(a.recall_timeout_min * 60.0),
        console,
        reasoner: a.reasoner.clone(),
        reasoning: cairn_gcs::serve::ReasonerOptions {
            calls: cairn_gcs::reasoner::runner::ReasoningConfig {
                stage_deadline_s: a.stage_deadline_s,
                ..Default::default()
            },
            // The libraries read no environment: the model file and the API key come from here.
            openai: cairn_gcs::reasoner::openai::OpenAiConfig::default()
                .with_key_from(|k| std::env::var_os(k)),
            local: cairn_gcs::reasoner::local::LocalConfig::default()
                .with_model_from(|k| std::env::var_os(k)),
        },
        secure: (a.secure || (a.processes && !a.insecure)).then(mission::secure::Secure::default),
        netns: a.netns,
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    // On a terminal: a progress bar with the events printed above it. Redirected (CI logs,
    // `| tee`, a journal): no bar, every event as a plain line.
    let bar = if std::io::stdout().is_terminal() {
        let bar = ProgressBar::new(1000);
        bar.set_style(
            ProgressStyle::with_template("{spinner} [{bar:40}] {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        bar.enable_steady_tick(Duration::from_millis(200));
        Some(bar)
    } else {
        None
    };
    let b = bar.clone();
    let line = move |text: String| match &b {
        Some(b) => b.println(text),
        None => println!("{text}"),
    };
    let b = bar.clone();
    let on_progress = move |p: Progress| match p {
        Progress::Starting(s) => line(format!("  {s}")),
        Progress::Injected(s) => line(format!("! {s}")),
        Progress::Console(url) => line(format!("  console: listening on {url}")),
        Progress::Event(e) => line(describe(&e)),
        Progress::Tick {
            now,
            limit,
            found,
            dominant,
        } => {
            let Some(b) = &b else { return };
            let frac = (now.as_secs_f64() / limit.as_secs_f64().max(1.0)).clamp(0.0, 1.0);
            b.set_position((frac * 1000.0) as u64);
            b.set_message(format!(
                "t = {:.0} s of {:.0} s  dominant {dominant}{}",
                now.as_secs_f64(),
                limit.as_secs_f64(),
                if found { "  FOUND" } else { "" }
            ));
        }
    };
    let outcome = if a.processes {
        let kill = a
            .kill_gcs_at_min
            .map(|m| cairn_proto::MissionTime::from_secs_f64(m * 60.0));
        let (outcome, restarts) = mission::processes::fly(opts, kill, on_progress)?;
        for r in &restarts {
            println!(
                "GCS killed at {:.0} s and restarted: belief history {} kept ({} updates before, {} after), pending approvals {:?} -> {:?}",
                r.killed_at_s,
                if r.history_kept { "was" } else { "was NOT" },
                r.history_before,
                r.history_after,
                r.pending_before,
                r.pending_after
            );
        }
        outcome
    } else {
        rt.block_on(mission::fly(opts, on_progress))?
    };
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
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
    let r = &outcome.recall;
    println!(
        "Recall: {}/{} drones landed at home, {} lost{}.",
        r.status.landed.len(),
        outcome.drones.len(),
        r.status.lost.len(),
        if r.timed_out {
            format!(
                "; RECALL TIMED OUT after {:.0} mission minutes with {} still out ({})",
                a.recall_timeout_min,
                r.status.pending.len(),
                mission::drone_list(&r.status.pending)
            )
        } else {
            String::new()
        }
    );
    println!(
        "Report: {} ({} files: summary.md, timeline.md/json, belief.svg, paths.svg, logs/)",
        a.report.display(),
        files.len()
    );
    if outcome.recall.timed_out {
        std::process::exit(3)
    } else if outcome.found.is_some() {
        Ok(())
    } else {
        std::process::exit(2)
    }
}
