//! `cairn-gcs serve` and `cairn-gcs status`: the shell around [`cairn_gcs::serve`].

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use cairn_gcs::mission::{EventKind, MissionConfig};
use cairn_gcs::oversight::OversightConfig;
use cairn_gcs::planner::PlannerConfig;
use cairn_gcs::serve::{self, ServeOptions, ServeSetup};
use cairn_gcs::shell::MqttConfig;
use cairn_kb::KnowledgeBase;
use cairn_proto::MissionTime;

#[derive(Debug, clap::Args)]
pub struct ServeArgs {
    /// The mission file: `[briefing]`, `map` (a path relative to the file or a map of the
    /// knowledge base by name), optional `[gcs] policy`. A scenario file's `[truth]` is refused.
    #[arg(long)]
    mission: PathBuf,
    /// Journal and MCAP recordings; a journal already here is resumed.
    #[arg(long, default_value = "cairn-gcs-state")]
    state_dir: PathBuf,
    /// The broker as mqtt://HOST:PORT (overrides `[mqtt]`).
    #[arg(long)]
    broker: Option<String>,
    /// Start rumqttd in this process on ADDR (a laptop-only demo) and use it.
    #[arg(long, conflicts_with = "broker")]
    embedded_broker: Option<std::net::SocketAddr>,
    /// Override `[oversight] bind` (the console and HTTP API), e.g. 127.0.0.1:0.
    #[arg(long)]
    bind: Option<String>,
    /// Override `[oversight] static_dir`.
    #[arg(long)]
    static_dir: Option<PathBuf>,
    /// Override `[oversight] audit_log` (default: in the state folder).
    #[arg(long)]
    audit_log: Option<PathBuf>,
    /// Mission seconds per wall second (1 in the field; a SITL dry run may go faster).
    #[arg(long, default_value_t = 1.0)]
    speedup: f64,
    /// Override the briefing's number of drones.
    #[arg(long)]
    drones: Option<usize>,
    /// Override `[mission] drone_timeout_s`.
    #[arg(long)]
    drone_timeout_s: Option<f64>,
    /// The clue reasoner, over the mission file's `[gcs] reasoner`: deterministic,
    /// openai:URL, local or local:PATH (model calls run off the mission core, each under
    /// `[reasoning] stage_deadline_s`).
    #[arg(long)]
    reasoner: Option<String>,
}

pub fn serve(
    args: ServeArgs,
    kb: &KnowledgeBase,
    mut mqtt: MqttConfig,
    mut mission: MissionConfig,
    planner: PlannerConfig,
    mut oversight: OversightConfig,
    reasoning: serve::ReasonerOptions,
) -> Result<()> {
    if !(args.speedup.is_finite() && (0.1..=200.0).contains(&args.speedup)) {
        bail!("--speedup {}: must be in [0.1, 200]", args.speedup);
    }
    if let Some(url) = &args.broker {
        mqtt.url = Some(url.clone());
    }
    if let Some(t) = args.drone_timeout_s {
        mission.drone_timeout_s = t;
    }
    // In the field the GCS may be up before the swarm: a drone gets tasks once it is heard.
    mission.await_presence = true;
    if let Some(b) = args.bind {
        oversight.bind = b;
    }
    if let Some(d) = args.static_dir {
        oversight.static_dir = d;
    } else if oversight.static_dir.is_relative() && !oversight.static_dir.is_dir() {
        // Run from outside the repository: the console this binary was built beside.
        let built = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("ui/dist");
        if built.is_dir() {
            oversight.static_dir = built;
        }
    }
    oversight.audit_log = args
        .audit_log
        .unwrap_or_else(|| args.state_dir.join("audit.jsonl"));
    mission.validate()?;
    let mut setup = ServeSetup::read(&args.mission, args.drones, planner, mission, kb)?;
    if let Some(r) = &args.reasoner {
        setup = setup.with_reasoner(r)?;
    }
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async move {
        if let Some(addr) = args.embedded_broker {
            if mqtt.tls.is_some() {
                bail!(
                    "--embedded-broker is plaintext MQTT without ACLs (a laptop demo): drop [mqtt.tls], or run mosquitto with the config `cairn-gcs provision` wrote"
                );
            }
            if !cairn_gcs::broker::spawn(addr, Duration::from_secs(10)) {
                bail!("the embedded MQTT broker did not start on {addr}");
            }
            mqtt.url = Some(format!("mqtt://{addr}"));
            println!("embedded MQTT broker on {addr}");
        }
        let (host, port) = mqtt.broker();
        let opts = ServeOptions {
            state_dir: Some(args.state_dir.clone()),
            mqtt,
            console: Some(oversight),
            speedup: args.speedup,
            start: MissionTime::ZERO,
            reasoning,
        };
        let serving = serve::start(setup, opts, kb).await?;
        let (mission, drones) = serving.service.read(|mc| {
            (
                mc.context().briefing.mission.clone(),
                mc.context().briefing.drones.len(),
            )
        });
        let reasoner = serving.service.read(|mc| mc.reasoner().name());
        println!(
            "mission {mission}: {drones} drones, map {}, broker mqtt://{host}:{port}, reasoner {reasoner}",
            serving.setup.map_path.display()
        );
        if let Some(r) = &serving.resumed {
            println!(
                "resumed from {}: {} inputs replayed (last at {}){}",
                serving
                    .journal
                    .as_ref()
                    .map_or(String::new(), |p| p.display().to_string()),
                r.inputs,
                r.last_input,
                if r.torn_bytes > 0 {
                    format!(", a torn last line of {} bytes cut off", r.torn_bytes)
                } else {
                    String::new()
                }
            );
        }
        if let Some(j) = &serving.journal {
            println!("journal {}", j.display());
        }
        if let Some(r) = &serving.recording {
            println!("recording {}", r.display());
        }
        if let Some(u) = &serving.console_url {
            println!("console {u}");
        }
        // Under systemd (Type=notify): started, journal resumed, console up.
        let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
        let mut shown = serving.service.read(|mc| mc.timeline().len());
        let mut complete = false;
        let stop = stop_signal();
        tokio::pin!(stop);
        loop {
            tokio::select! {
                why = &mut stop => {
                    println!("{why}: stopping");
                    break;
                }
                _ = tokio::time::sleep(Duration::from_millis(250)) => {}
            }
            let (events, recall) = serving.service.read(|mc| {
                (
                    mc.timeline()[shown.min(mc.timeline().len())..].to_vec(),
                    mc.recall_status(),
                )
            });
            shown += events.len();
            for e in events.iter().filter(|e| is_key(&e.kind)) {
                println!("[{}] {}", e.at, e.sentence());
            }
            if let Some(r) = recall
                && r.complete()
                && !complete
            {
                complete = true;
                println!(
                    "mission complete: {} landed, {} lost",
                    r.landed.len(),
                    r.lost.len()
                );
            }
        }
        let journal = serving.service.journal_records();
        let stopped = serving.shutdown().await;
        println!(
            "stopped cleanly: {journal} inputs journaled{}",
            stopped
                .recording
                .map_or(String::new(), |p| format!(", recording {}", p.display()))
        );
        Ok(())
    })
}

fn is_key(k: &EventKind) -> bool {
    !matches!(
        k,
        EventKind::BeliefUpdated { .. }
            | EventKind::TaskAssigned { .. }
            | EventKind::TaskFinished { .. }
            | EventKind::Duplicate { .. }
    )
}

/// Resolves on SIGTERM or Ctrl-C, with which.
async fn stop_signal() -> &'static str {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => tokio::select! {
                _ = term.recv() => "SIGTERM",
                _ = tokio::signal::ctrl_c() => "interrupt",
            },
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
                "interrupt"
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
        "interrupt"
    }
}

/// `cairn-gcs status`: 0 when the GCS answered, 1 when it did not.
pub fn status(url: &str, raw: bool) -> Result<i32> {
    let client = reqwest::blocking::Client::builder()
        .timeout(Duration::from_secs(5))
        .build()?;
    let health = format!("{}/api/health", url.trim_end_matches('/'));
    let v: serde_json::Value = match client.get(&health).send() {
        Ok(r) if r.status().is_success() => r.json().with_context(|| health.clone())?,
        Ok(r) => {
            eprintln!("{health}: HTTP {}", r.status());
            return Ok(1);
        }
        Err(e) => {
            eprintln!("{health}: no answer ({e})");
            return Ok(1);
        }
    };
    if raw {
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(0);
    }
    let d = &v["drones"];
    println!(
        "mission {} at {:.0} s: {}{}",
        v["mission"].as_str().unwrap_or("?"),
        v["mission_s"].as_f64().unwrap_or(0.0),
        v["phase"].as_str().unwrap_or("?"),
        v["found"]
            .as_str()
            .map_or(String::new(), |c| format!(", person found ({c})"))
    );
    println!(
        "drones: {} of {} online, {} not heard yet, {} landed, {} lost",
        d["online"], d["total"], d["not_heard_yet"], d["landed"], d["lost"]
    );
    if let Some(overdue) = d["recall"]["overdue"].as_array()
        && !overdue.is_empty()
    {
        println!(
            "OVERDUE after the recall: {}",
            serde_json::Value::from(overdue.clone())
        );
    }
    println!(
        "pending approvals: {}; dominant strategy: {}",
        v["pending_approvals"],
        v["dominant"].as_str().unwrap_or("?")
    );
    println!(
        "broker: {}; journal: {} inputs, {} write errors",
        if v["broker_connected"].as_bool() == Some(true) {
            "connected"
        } else {
            "NOT connected"
        },
        v["journal_records"],
        v["log_errors"]
    );
    Ok(0)
}
