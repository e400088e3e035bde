//! `cairn-onboard`: the onboard agent binary.
//!
//! ```text
//! cairn-onboard --config onboard.toml            # run (same as `run`)
//! cairn-onboard --config onboard.toml check-config
//! cairn-onboard --config onboard.toml camera     # publish [perception.source] into iceoryx2
//! cairn-onboard log summarize FLIGHT.mcap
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
    /// The camera process: read frames from `[perception.source]` (folder, video, device,
    /// GStreamer) and publish them into `[perception.transport] service` for the detector.
    Camera {
        /// Stop after this many frames (0: until the source ends or Ctrl-C).
        #[arg(long, default_value_t = 0)]
        frames: u64,
    },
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
        Cmd::Camera { frames } => {
            let cfg = load(cli.config.as_ref())?;
            camera(&cfg, frames)
        }
        Cmd::Log {
            command: LogCmd::Summarize { file },
        } => {
            let s = cairn_onboard::flight_log::summarize(&file)?;
            println!("{s}");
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

/// `camera`: paces the configured source at `source.frame_hz` and publishes every frame.
#[cfg(feature = "iceoryx2")]
fn camera(cfg: &OnboardConfig, max_frames: u64) -> anyhow::Result<()> {
    use cairn_onboard::perception::source::FrameSource;
    use cairn_onboard::perception::transport::{FramePublisher, ipc};
    use cairn_onboard::perception::{ImageFolderSource, SourceKind};
    use std::sync::atomic::{AtomicBool, Ordering};
    let p = &cfg.perception;
    let path = p.source.path.clone().unwrap_or_default();
    let mut source: Box<dyn FrameSource> = match p.source.kind {
        SourceKind::Iceoryx2 => anyhow::bail!(
            "perception.source.kind is `iceoryx2`: the camera process needs a source to read \
             (folder, video, device, gstreamer)"
        ),
        SourceKind::Folder => Box::new(ImageFolderSource::open(
            std::path::Path::new(&path),
            p.source.looping,
        )?),
        #[cfg(feature = "opencv")]
        kind => {
            use cairn_onboard::perception::source::{VideoInput, VideoSource};
            let input = match kind {
                SourceKind::Video => VideoInput::File(path.clone().into()),
                SourceKind::Device => VideoInput::Device(path.trim().parse()?),
                _ => VideoInput::GStreamer(path.clone()),
            };
            Box::new(VideoSource::open(&input)?)
        }
        #[cfg(not(feature = "opencv"))]
        kind => anyhow::bail!("perception.source.kind = {kind:?} needs the `opencv` feature"),
    };
    let mut t = p.transport.clone();
    t.service = t.service_for(cfg.drone.as_str());
    let mut publisher = FramePublisher::<ipc::Service>::open(&t)?;
    tracing::info!(service = %t.service, source = %path, "camera publishing");
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let s2 = stop.clone();
    let _ = std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build();
        if let Ok(rt) = rt {
            let _ = rt.block_on(tokio::signal::ctrl_c());
            s2.store(true, Ordering::Relaxed);
        }
    });
    let clock = cairn_onboard::shell::Clock::new(cfg.clock_speedup);
    let every = std::time::Duration::from_secs_f64(1.0 / p.source.frame_hz);
    let mut next = std::time::Instant::now();
    let mut n = 0;
    while !stop.load(Ordering::Relaxed) && (max_frames == 0 || n < max_frames) {
        let Some(frame) = source.next_frame(clock.now())? else {
            break;
        };
        publisher.publish(&frame.image, frame.captured_at, None)?;
        n += 1;
        next += every;
        std::thread::sleep(next.saturating_duration_since(std::time::Instant::now()));
    }
    let s = publisher.stats();
    println!(
        "camera: {} frames published, {} dropped (no free slot)",
        s.published, s.dropped
    );
    Ok(())
}

#[cfg(not(feature = "iceoryx2"))]
fn camera(_cfg: &OnboardConfig, _max_frames: u64) -> anyhow::Result<()> {
    anyhow::bail!("this build has no `iceoryx2` feature: no frame transport")
}
