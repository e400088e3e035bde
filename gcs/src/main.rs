//! `cairn-gcs`: command-line shell around the GCS reasoning core.
//!
//! - `cairn-gcs belief --briefing FILE` prints the initial belief (Eq. 1).
//! - `cairn-gcs assess --briefing FILE --clue FILE [--belief FILE] [--reasoner ...]` runs
//!   stages 2-7 on one clue and prints the trace and the decision.
//! - `cairn-gcs clue --briefing FILE --library-clue ID --location TYPE --c-cv X` prints a
//!   stage-1 clue report for a knowledge-base clue placed on the mission map.
//! - `cairn-gcs eval [DIR] [--reasoner ...] [--out FILE] [--min-agreement PCT]` scores a
//!   reasoner on the evaluation set (`knowledge_base/eval/`) and prints the report.
//! - `cairn-gcs hash-password` reads a password on stdin and prints its argon2 hash.
//! - `cairn-gcs audit verify FILE` checks the audit log's hash chain (exit 1 if broken).
//! - `cairn-gcs serve --mission FILE [--state-dir DIR] [--embedded-broker ADDR]` runs a live
//!   mission against the drones over MQTT; `cairn-gcs status --url URL` asks it how it goes;
//!   `cairn-gcs replay REC.mcap` checks a recording replays to the same decisions.
//! - `cairn-gcs provision --mission M --drones N --out DIR` makes the mission's MQTT
//!   identities: a CA, a certificate per drone and for the GCS and the broker, the broker's
//!   mosquitto config and ACL, and each node's config snippet.

mod cli_serve;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use cairn_gcs::belief::{Belief, BeliefModel};
use cairn_gcs::config::GcsConfig;
use cairn_gcs::context::MissionContext;
use cairn_gcs::pipeline::{AssessInput, Assessment, DroneState, OutputSource, Pipeline};
use cairn_gcs::reasoner::Reasoner;
use cairn_kb::{KnowledgeBase, LocationType};
use cairn_proto::{ClueReport, MissionTime, Strategy};
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "cairn-gcs",
    version,
    about = "CAIRN ground control station reasoning"
)]
struct Cli {
    /// TOML config: `[belief]`, `[pipeline]`, `[openai]`, `[local]`, ... (all optional).
    #[arg(long, global = true)]
    config: Option<PathBuf>,
    /// Knowledge-base folder; default: the one compiled into the binary.
    #[arg(long, global = true)]
    kb: Option<PathBuf>,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Print the initial belief P0(s | E0) (Eq. 1) for a mission.
    Belief {
        #[arg(long)]
        briefing: PathBuf,
        /// Human-readable output instead of JSON.
        #[arg(long)]
        pretty: bool,
    },
    /// Run the clue pipeline (stages 2-7) on one clue report.
    Assess {
        #[arg(long)]
        briefing: PathBuf,
        #[arg(long)]
        clue: PathBuf,
        /// A belief saved as JSON; default: the initial belief of the briefing.
        #[arg(long)]
        belief: Option<PathBuf>,
        /// `deterministic`, `openai:URL`, `local:PATH` (a GGUF file) or `local` (`[local]
        /// model_path`, else $CAIRN_SMOLLM2_GGUF).
        #[arg(long, default_value = "deterministic")]
        reasoner: String,
        /// The strategy being executed; default: the belief's dominant one.
        #[arg(long)]
        active: Option<Strategy>,
        /// Battery of the reporting drone, percent.
        #[arg(long, default_value_t = 80.0)]
        battery: f64,
        /// Human-readable output instead of JSON.
        #[arg(long)]
        pretty: bool,
    },
    /// Print the default configuration as TOML (a starting point for `--config`).
    DefaultConfig,
    /// Score a reasoner on the evaluation set: agreement per profile, confusion tables and
    /// every disagreement (markdown on stdout).
    Eval {
        /// Folder of `<profile>.toml` case files.
        #[arg(default_value = "knowledge_base/eval")]
        dir: PathBuf,
        /// `deterministic`, `openai:URL`, `local:PATH` or `local`, as for `assess`.
        #[arg(long, default_value = "deterministic")]
        reasoner: String,
        /// Also write the report to this file.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Exit 1 when agreement is below this percentage.
        #[arg(long)]
        min_agreement: Option<f64>,
    },
    /// Read a password from stdin and print its argon2 hash for `[[oversight.operators]]`.
    HashPassword,
    /// The operator audit log (`[oversight] audit_log`).
    #[command(subcommand)]
    Audit(AuditCmd),
    /// Run a live mission: the drones over MQTT, the operator console and HTTP API, a
    /// journal that a restart resumes from, and an MCAP recording.
    Serve(cli_serve::ServeArgs),
    /// Ask a running `serve` how the mission goes (`GET /api/health`).
    Status {
        /// The console's URL, e.g. `http://127.0.0.1:8080`.
        #[arg(long, default_value = "http://127.0.0.1:8080")]
        url: String,
        /// Print the JSON as it came.
        #[arg(long)]
        json: bool,
    },
    /// Feed a recording's inputs into a fresh mission core and check that every message,
    /// decision and belief value comes out the same (exit 1 on any difference).
    Replay { recording: PathBuf },
    /// Make the mission's MQTT identities in DIR: a mission CA, a certificate and key per
    /// drone (CN = its node id, `uav-1`..) and for the GCS (`gcs`), the broker's server
    /// certificate, a mosquitto config with TLS, client certificates and an ACL file, and
    /// each node's config snippet (`gcs/mqtt.toml`, `uav-i/onboard-gcs.toml`).
    Provision {
        /// The mission id on the wire (`[briefing] mission`).
        #[arg(long)]
        mission: String,
        /// Number of drones, `uav-1..uav-N`.
        #[arg(long)]
        drones: usize,
        /// Output folder; one that already holds keys is refused without --force.
        #[arg(long)]
        out: PathBuf,
        /// A name (DNS or IP) the drones reach the broker by, besides 127.0.0.1 and
        /// localhost (repeatable); the first is the host in the snippets.
        #[arg(long = "broker-host")]
        broker_hosts: Vec<String>,
        /// The broker's TLS port.
        #[arg(long, default_value_t = 8883)]
        broker_port: u16,
        /// Validity of the certificates, days.
        #[arg(long, default_value_t = 365)]
        valid_days: u32,
        /// Replace the keys of an existing folder.
        #[arg(long)]
        force: bool,
    },
    /// Print a stage-1 clue report for a library clue placed on the mission's map.
    Clue {
        #[arg(long)]
        briefing: PathBuf,
        /// Id of a clue in the knowledge base's library, e.g. `red_hat_in_water`.
        #[arg(long)]
        library_clue: String,
        /// Location type, e.g. `water`, `near_lkp`, `trailhead`.
        #[arg(long)]
        location: String,
        #[arg(long)]
        c_cv: f64,
        /// Onboard estimate of an inspection detour, minutes.
        #[arg(long)]
        detour_minutes: Option<f64>,
        #[arg(long, default_value_t = 1)]
        n: u64,
    },
}

#[derive(Subcommand)]
enum AuditCmd {
    /// Check the hash chain: prints OK with the number of entries and the head hash, or
    /// each edited or missing line, and exits 1.
    Verify { file: PathBuf },
}

fn load_config(path: Option<&Path>) -> Result<GcsConfig> {
    let mut cfg: GcsConfig = match path {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            toml::from_str(&text).with_context(|| format!("{}", p.display()))?
        }
        None => GcsConfig::default(),
    };
    cfg.belief.validate()?;
    // The library reads no environment: the model paths come from here.
    cfg.pipeline.retriever = cfg
        .pipeline
        .retriever
        .clone()
        .with_paths_from(|k| std::env::var_os(k));
    // ... the local model's file and the API key too.
    cfg.local = cfg.local.clone().with_model_from(|k| std::env::var_os(k));
    cfg.openai = cfg.openai.clone().with_key_from(|k| std::env::var_os(k));
    cfg.pipeline.validate().map_err(anyhow::Error::msg)?;
    cfg.oversight.validate()?;
    cfg.local.validate()?;
    cfg.mqtt.validate()?;
    cfg.mission.validate()?;
    cfg.planner.validate()?;
    cfg.reasoning.validate()?;
    Ok(cfg)
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path, what: &str) -> Result<T> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading {what} {}", path.display()))?;
    let mut de = serde_json::Deserializer::from_str(&text);
    serde_path_to_error::deserialize(&mut de).with_context(|| format!("{what} {}", path.display()))
}

fn load_context(path: &Path) -> Result<MissionContext> {
    let ctx: MissionContext = read_json(path, "briefing")?;
    ctx.validate()
        .map_err(|e| anyhow::anyhow!("briefing {}: {e}", path.display()))?;
    Ok(ctx)
}

fn load_kb(dir: Option<&Path>) -> Result<KnowledgeBase> {
    Ok(match dir {
        Some(d) => KnowledgeBase::load(d)?,
        None => KnowledgeBase::embedded()?,
    })
}

fn backend(spec: &str, cfg: &GcsConfig) -> Result<std::sync::Arc<dyn Reasoner>> {
    cairn_gcs::reasoner::from_spec(spec, &cfg.openai, &cfg.local)
        .map_err(|e| anyhow::anyhow!("--reasoner: {e}"))
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let cli = Cli::parse();
    let cfg = load_config(cli.config.as_deref())?;
    match cli.cmd {
        Cmd::Belief { briefing, pretty } => {
            let ctx = load_context(&briefing)?;
            let model = BeliefModel::embedded(cfg.belief.clone())?;
            let evidence = model.evidence(&ctx)?;
            let belief = Belief::initial(&model, evidence.clone(), MissionTime::ZERO)?;
            if pretty {
                println!(
                    "Evidence E0: {}",
                    evidence
                        .iter()
                        .map(|(k, v)| format!("{k}={v}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                );
                println!("Initial belief P0(s | E0) (Eq. 1):");
                print_belief(belief.distribution());
                println!(
                    "Dominant: {}  normalised entropy: {:.3}",
                    belief.dominant(),
                    belief.entropy()
                );
            } else {
                let out = serde_json::json!({
                    "evidence": evidence,
                    "belief": belief.distribution(),
                    "dominant": belief.dominant(),
                    "entropy": belief.entropy(),
                    "state": belief,
                });
                println!("{}", serde_json::to_string_pretty(&out)?);
            }
        }
        Cmd::Eval {
            dir,
            reasoner,
            out,
            min_agreement,
        } => {
            let cases = cairn_gcs::eval::load_cases(&dir)?;
            let model = BeliefModel::embedded(cfg.belief.clone())?;
            let kb = load_kb(cli.kb.as_deref())?;
            let pipeline =
                Pipeline::with_shared(kb, backend(&reasoner, &cfg)?, cfg.pipeline.clone())?;
            let t0 = std::time::Instant::now();
            let results =
                cairn_gcs::eval::run(&pipeline, &model, &cases).map_err(anyhow::Error::msg)?;
            let mut text = cairn_gcs::eval::report(&results, &reasoner);
            text.push_str(&format!(
                "\n{} cases in {:.1} s ({}).\n",
                results.len(),
                t0.elapsed().as_secs_f64(),
                dir.display()
            ));
            print!("{text}");
            if let Some(p) = out {
                std::fs::write(&p, &text).with_context(|| format!("writing {}", p.display()))?;
            }
            let got = cairn_gcs::eval::agreement(&results);
            if let Some(min) = min_agreement
                && got < min
            {
                bail!("agreement {got:.1} % is below --min-agreement {min} %");
            }
        }
        Cmd::Assess {
            briefing,
            clue,
            belief,
            reasoner,
            active,
            battery,
            pretty,
        } => {
            let ctx = load_context(&briefing)?;
            let report: ClueReport = read_json(&clue, "clue")?;
            let model = BeliefModel::embedded(cfg.belief.clone())?;
            let belief = match belief {
                Some(p) => read_json::<Belief>(&p, "belief")?,
                None => Belief::initial(&model, model.evidence(&ctx)?, MissionTime::ZERO)?,
            };
            let kb = load_kb(cli.kb.as_deref())?;
            let pipeline =
                Pipeline::with_shared(kb, backend(&reasoner, &cfg)?, cfg.pipeline.clone())?;
            let drone = DroneState {
                battery_pct: battery,
                ..DroneState::default()
            };
            let a = pipeline.assess(&AssessInput {
                ctx: &ctx,
                clue: &report,
                belief: &belief,
                active,
                drone,
            })?;
            let mut after = belief.clone();
            let applied = a.belief_update.as_ref().is_some_and(|u| u.autonomous)
                && a.apply(&mut after, report.detected_at).is_some();
            if pretty {
                print_assessment(&a, &belief, &after, applied);
            } else {
                let out = serde_json::json!({
                    "assessment": a,
                    "belief_before": belief.distribution(),
                    "belief_after": after.distribution(),
                    "belief_updated": applied,
                    "belief_state": after,
                });
                println!("{}", serde_json::to_string_pretty(&out)?);
            }
        }
        Cmd::DefaultConfig => print!("{}", toml::to_string_pretty(&GcsConfig::default())?),
        Cmd::Serve(args) => {
            let kb = load_kb(cli.kb.as_deref())?;
            let reasoning = cairn_gcs::serve::ReasonerOptions {
                openai: cfg.openai,
                local: cfg.local,
                calls: cfg.reasoning,
            };
            cli_serve::serve(
                args,
                &kb,
                cfg.mqtt,
                cfg.mission,
                cfg.planner,
                cfg.oversight,
                reasoning,
            )?;
        }
        Cmd::Provision {
            mission,
            drones,
            out,
            broker_hosts,
            broker_port,
            valid_days,
            force,
        } => {
            use cairn_gcs::provision::{ProvisionOptions, provision};
            let mission = cairn_proto::MissionId::new(&mission)
                .map_err(|e| anyhow::anyhow!("--mission: {e}"))?;
            let mut o = ProvisionOptions::new(mission, drones, out)?;
            o.broker_hosts = broker_hosts;
            o.broker_port = broker_port;
            o.valid_days = valid_days;
            o.force = force;
            let p = provision(&o)?;
            println!(
                "mission {}: CA, broker, gcs and {} drones ({}..{}) in {}",
                p.mission,
                p.drones.len(),
                p.drones.first().map_or("", |d| d.as_str()),
                p.drones.last().map_or("", |d| d.as_str()),
                p.dir.display()
            );
            println!(
                "broker:  mosquitto -c {}",
                p.broker_dir().join("mosquitto.conf").display()
            );
            println!(
                "gcs:     merge {} into the cairn-gcs --config file",
                p.dir.join("gcs/mqtt.toml").display()
            );
            println!(
                "drones:  copy {}/uav-i/ to each Jetson, merge its onboard-gcs.toml into onboard.toml",
                p.dir.display()
            );
            println!(
                "keep {} offline: it signs any new identity",
                p.dir.join("ca.key").display()
            );
        }
        Cmd::Status { url, json } => std::process::exit(cli_serve::status(&url, json)?),
        Cmd::Replay { recording } => {
            let kb = load_kb(cli.kb.as_deref())?;
            let rec = cairn_gcs::recording::read(&recording)?;
            let report = cairn_gcs::replay::replay(&rec, &kb)?;
            print!("{report}");
            if !report.identical() {
                std::process::exit(1);
            }
        }
        Cmd::Audit(AuditCmd::Verify { file }) => {
            let v = cairn_gcs::oversight::audit::verify_file(&file)?;
            if v.ok() {
                println!("OK: {} entries, chain head {}", v.entries, v.head);
            } else {
                println!(
                    "FAILED: {}: {} of {} lines",
                    file.display(),
                    v.problems.len(),
                    v.entries
                );
                for p in &v.problems {
                    println!("{p}");
                }
                std::process::exit(1);
            }
        }
        Cmd::HashPassword => {
            let mut pw = String::new();
            std::io::stdin().read_line(&mut pw)?;
            let pw = pw.trim_end_matches(['\r', '\n']);
            if pw.is_empty() {
                bail!("hash-password: empty password on stdin");
            }
            println!("{}", cairn_gcs::oversight::auth::hash_password(pw)?);
        }
        Cmd::Clue {
            briefing,
            library_clue,
            location,
            c_cv,
            detour_minutes,
            n,
        } => {
            let ctx = load_context(&briefing)?;
            let kb = load_kb(cli.kb.as_deref())?;
            let template = kb
                .clue(&library_clue)
                .with_context(|| format!("no clue `{library_clue}` in the library"))?;
            let loc: LocationType =
                serde_json::from_value(serde_json::Value::String(location.clone()))
                    .with_context(|| format!("--location `{location}` is not a location type"))?;
            if !(0.0..=1.0).contains(&c_cv) {
                bail!("--c-cv {c_cv} is not in [0, 1]");
            }
            let r = cairn_gcs::scenario::clue_report(&ctx, template, loc, c_cv, detour_minutes, n);
            println!("{}", serde_json::to_string_pretty(&r)?);
        }
    }
    Ok(())
}

fn print_belief(p: &cairn_proto::StrategyDistribution) {
    for (s, v) in p.iter() {
        println!(
            "  {:<10} {:>6.3}  {}",
            s.as_str(),
            v,
            "#".repeat((v * 40.0).round() as usize)
        );
    }
}

fn print_assessment(a: &Assessment, before: &Belief, after: &Belief, applied: bool) {
    println!(
        "Clue {} — backend {} — retrieval {}",
        a.clue, a.backend, a.retrieval
    );
    for s in &a.stages {
        let src = match s.source {
            OutputSource::Deterministic => "deterministic",
            OutputSource::Model => "model",
            OutputSource::Fallback => "FALLBACK to deterministic",
            OutputSource::Rules => "rules",
            OutputSource::Skipped => "skipped",
        };
        println!("\nStage {} ({}) [{}]", s.paper_stage, s.stage, src);
        if let Some(n) = &s.note {
            println!("  note: {n}");
        }
        if !s.retrieved.is_empty() {
            println!("  retrieved: {}", s.retrieved.join(", "));
        }
        for (i, t) in s.attempts.iter().enumerate() {
            println!("  attempt {}: {:?}", i + 1, t.outcome);
        }
        match s.stage {
            cairn_kb::Stage::Relevance => println!(
                "  relevance {} — {}",
                a.relevance.relevance, a.relevance.rationale
            ),
            cairn_kb::Stage::Tactics => println!(
                "  {} (strategy {}, C_interp {})",
                a.tactics.implication, a.tactics.strategy, a.tactics.c_interp
            ),
            cairn_kb::Stage::Plan => {
                println!("  strategy {}: {}", a.plan.strategy, a.plan.rationale);
                for t in &a.plan.tasks {
                    println!(
                        "    {:?} at {:.5}, {:.5} r {:.0} m, {} drone(s){}",
                        t.action,
                        t.lat,
                        t.lon,
                        t.radius_m,
                        t.drones,
                        t.feature
                            .as_ref()
                            .map(|f| format!(" along {f}"))
                            .unwrap_or_default()
                    );
                }
                println!(
                    "  cost: {:.1} flight min, {:.1} abandoned min, {:.0} % battery of {:.0} %",
                    a.cost.flight_minutes,
                    a.cost.abandoned_minutes,
                    a.cost.battery_pct,
                    a.cost.battery_available_pct
                );
            }
            _ => {}
        }
    }
    for r in &a.advocates {
        println!("\n{:?} advocate: {:?}", r.advocate, r.vote);
        for c in &r.concerns {
            println!(
                "  - {} [{}]{}",
                c.text,
                c.rule,
                if c.blocking { " (objection)" } else { "" }
            );
        }
    }
    let d = &a.decision;
    println!("\nDecision: {:?}", d.kind);
    for r in &d.rationale {
        println!("  - {r}");
    }
    if !d.concerns.is_empty() {
        println!("  concerns for the operator:");
        for c in &d.concerns {
            println!("    * {c}");
        }
    }
    if !d.cited.is_empty() {
        println!("  knowledge-base entries: {}", d.cited.join(", "));
    }
    if let Some(u) = &a.belief_update {
        println!(
            "\nStage 9: γ = α = {:.3} on {} (R {}, C_cv {}, C_interp {}); {}",
            u.gamma,
            u.strategy,
            u.evidence.relevance,
            u.evidence.c_cv,
            u.evidence.c_interp,
            if applied {
                "applied"
            } else {
                "applied only after the operator approves"
            }
        );
    }
    println!("\nBelief before:");
    print_belief(before.distribution());
    println!("Belief {}:", if applied { "after" } else { "if accepted" });
    print_belief(if applied {
        after.distribution()
    } else {
        &d.numbers.belief_after
    });
}
