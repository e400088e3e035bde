//! `cairn-onboard`: the onboard agent binary.
//!
//! ```text
//! cairn-onboard --config onboard.toml            # run (same as `run`)
//! cairn-onboard --config onboard.toml check-config
//! cairn-camera  --config onboard.toml            # the camera process (src/bin/cairn-camera.rs)
//! cairn-onboard log summarize FLIGHT.mcap
//! cairn-onboard log replay FLIGHT.mcap [NEXT.mcap ...]   # exit 1 on a difference
//! ```

use anyhow::Context;
use cairn_onboard::config::OnboardConfig;
use clap::{Parser, Subcommand};
use std::path::PathBuf;

#[derive(Parser)]
#[command(name = "cairn-onboard", version, about = "CAIRN onboard agent")]
struct Cli {
    /// The agent's TOML configuration (see onboard.example.toml).
    #[arg(long, short, global = true)]
    config: Option<PathBuf>,
    #[command(subcommand)]
    command: Option<Cmd>,
}

#[derive(Subcommand)]
enum Cmd {
    /// Fly: connect to the flight controller and the GCS (the default).
    Run,
    /// Parse and validate the configuration, then exit.
    CheckConfig,
    /// Flight-log tools.
    Log {
        #[command(subcommand)]
        command: LogCmd,
    },
}

#[derive(Subcommand)]
enum LogCmd {
    /// Print what an MCAP flight log contains.
    Summarize { file: PathBuf },
    /// Feed a flight log's inputs back through a fresh agent core and compare its outputs
    /// with the logged ones; exit status 1 on a difference. A run's later files (after a
    /// landing) continue its first: give them in order after it.
    Replay {
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// How many differences to print.
        #[arg(long, default_value_t = 10)]
        max_differences: usize,
    },
}

fn load(path: Option<&PathBuf>) -> anyhow::Result<OnboardConfig> {
    let path = path.context("--config FILE is required")?;
    Ok(OnboardConfig::load(path)?)
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match cli.command.unwrap_or(Cmd::Run) {
        Cmd::CheckConfig => {
            let cfg = load(cli.config.as_ref())?;
            println!(
                "config OK: drone {} in mission {}, autopilot {}",
                cfg.drone, cfg.mission, cfg.autopilot.url
            );
            Ok(())
        }
        Cmd::Log {
            command: LogCmd::Summarize { file },
        } => {
            let s = cairn_onboard::flight_log::summarize(&file)?;
            println!("{s}");
            Ok(())
        }
        Cmd::Log {
            command:
                LogCmd::Replay {
                    files,
                    max_differences,
                },
        } => {
            let records = cairn_onboard::flight_log::read_records(&files)?;
            let report = cairn_onboard::agent::replay::replay(&records, max_differences)?;
            println!("{report}");
            if !report.identical() {
                std::process::exit(1);
            }
            Ok(())
        }
        Cmd::Run => {
            let cfg = load(cli.config.as_ref())?;
            let rt = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .enable_all()
                .build()?;
            rt.block_on(async move {
                let (handle, task) = cairn_onboard::shell::spawn(cfg)?;
                tokio::select! {
                    r = task => r??,
                    _ = tokio::signal::ctrl_c() => {
                        tracing::info!("shutting down");
                        handle.shutdown();
                    }
                }
                // Give the loop a moment to close the flight log.
                tokio::time::sleep(std::time::Duration::from_millis(300)).await;
                anyhow::Ok(())
            })
        }
    }
}
