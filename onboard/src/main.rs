//! `cairn-onboard`: the onboard agent binary.
//!
//! ```text
//! cairn-onboard --config onboard.toml            # run (same as `run`)
//! cairn-onboard --config onboard.toml check-config
//! cairn-camera  --config onboard.toml            # the camera process (src/bin/cairn-camera.rs)
//! cairn-onboard log summarize FLIGHT.mcap
//! cairn-onboard log replay FLIGHT.mcap [NEXT.mcap ...]   # exit 1 on a difference
//! cairn-onboard signing setup --key-file KEY [--generate] --fc URL  # over a trusted link
//! ```

use anyhow::Context;
use cairn_onboard::config::OnboardConfig;
use clap::{Parser, Subcommand};
use std::path::{Path, PathBuf};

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
    /// MAVLink 2 signing of the flight-controller link.
    Signing {
        #[command(subcommand)]
        command: SigningCmd,
    },
}

#[derive(Subcommand)]
enum SigningCmd {
    /// Give the flight controller the key with SETUP_SIGNING, over a trusted link (USB, a
    /// bench cable), then wait for it to send a HEARTBEAT signed with that key. The agent's
    /// `[autopilot.signing] key_file` names the same file.
    Setup {
        /// The key file (32 bytes or 64 hex digits, mode 0600).
        #[arg(long)]
        key_file: PathBuf,
        /// Create the key file first with a new random key (mode 0600; never overwrites).
        #[arg(long)]
        generate: bool,
        /// The flight controller's link, as `[autopilot] url` (`udpin:0.0.0.0:14540`,
        /// `tcp:HOST:PORT`, `serial:/dev/ttyACM0:115200`).
        #[arg(long)]
        fc: String,
        /// Seconds to wait for the vehicle's HEARTBEAT, and again for a signed one.
        #[arg(long, default_value_t = 10.0)]
        timeout_s: f64,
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
    let mut cfg = OnboardConfig::load(path)?;
    // The library reads no environment: `ORT_DYLIB_PATH` fills an unset
    // `perception.ort_dylib_path` here.
    cfg.perception = cfg.perception.with_paths_from(|k| std::env::var_os(k));
    Ok(cfg)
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
            // The signing key is checked as the agent will at start (mode 0600, 32 bytes).
            let signing = match &cfg.autopilot.signing.key_file {
                Some(k) => {
                    cairn_onboard::signing::read_key_file(k)?;
                    format!("signed with {}", k.display())
                }
                None => "unsigned".to_string(),
            };
            println!(
                "config OK: drone {} in mission {}, autopilot {} ({signing})",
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
        Cmd::Signing {
            command:
                SigningCmd::Setup {
                    key_file,
                    generate,
                    fc,
                    timeout_s,
                },
        } => signing_setup(&key_file, generate, &fc, timeout_s),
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

/// `cairn-onboard signing setup`: SETUP_SIGNING to the first vehicle heard on `fc`, then a
/// HEARTBEAT signed with the key as the proof it took.
fn signing_setup(key_file: &Path, generate: bool, fc: &str, timeout_s: f64) -> anyhow::Result<()> {
    use cairn_onboard::signing;
    use mavlink::dialects::ardupilotmega::{MavAutopilot, MavMessage};
    use mavlink::{MAVLinkMessageRaw, MavConnection, MavHeader};
    let key = if generate {
        let k = signing::generate_key_file(key_file)?;
        println!("generated a new key in {} (mode 0600)", key_file.display());
        k
    } else {
        signing::read_key_file(key_file)?
    };
    let address =
        cairn_onboard::autopilot::mavlink_address(fc).map_err(|e| anyhow::anyhow!("--fc: {e}"))?;
    let conn = std::sync::Arc::new(
        mavlink::connect::<MavMessage>(&address).with_context(|| format!("connecting to {fc}"))?,
    );
    let (tx, rx) = std::sync::mpsc::channel::<MAVLinkMessageRaw>();
    let reader = conn.clone();
    std::thread::spawn(move || {
        while let Ok(raw) = reader.recv_raw() {
            if tx.send(raw).is_err() {
                return;
            }
        }
    });
    let wait = std::time::Duration::from_secs_f64(timeout_s.clamp(0.1, 3600.0));
    // 1. The vehicle: the first autopilot HEARTBEAT (signed or not).
    let deadline = std::time::Instant::now() + wait;
    let target = loop {
        let left = deadline.saturating_duration_since(std::time::Instant::now());
        let raw = rx.recv_timeout(left).map_err(|_| {
            anyhow::anyhow!("no flight controller HEARTBEAT on {fc} within {timeout_s} s")
        })?;
        if let Ok(MavMessage::HEARTBEAT(hb)) =
            mavlink::Message::parse(raw.version(), raw.message_id(), raw.payload())
            && hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID
        {
            break (raw.system_id().min(255) as u8, raw.component_id());
        }
    };
    // 2. SETUP_SIGNING, unsigned (the trusted link), a few times in case of loss.
    let setup = signing::setup_signing_message(target.0, target.1, key, signing::timestamp_now());
    let header = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    for _ in 0..3 {
        conn.send(&header, &setup)
            .with_context(|| format!("sending SETUP_SIGNING on {fc}"))?;
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    // 3. The proof: a HEARTBEAT from the vehicle signed with the key.
    let mut verifier = signing::Verifier::new(key);
    let deadline = std::time::Instant::now() + wait;
    loop {
        let left = deadline.saturating_duration_since(std::time::Instant::now());
        let Ok(raw) = rx.recv_timeout(left) else {
            anyhow::bail!(
                "system {} took no key: no HEARTBEAT signed with {} within {timeout_s} s (a flight \
                 controller that already signs accepts SETUP_SIGNING only on its USB link or \
                 signed with its current key)",
                target.0,
                key_file.display()
            );
        };
        if u32::from(target.0) == raw.system_id()
            && let Ok((_, MavMessage::HEARTBEAT(_))) =
                verifier.accept(&raw, signing::timestamp_now())
        {
            println!(
                "signing set up: system {} signs with the key in {}",
                target.0,
                key_file.display()
            );
            return Ok(());
        }
    }
}
