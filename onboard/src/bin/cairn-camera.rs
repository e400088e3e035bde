//! `cairn-camera`: the camera process. Reads frames from a source (an image folder, or with
//! the `opencv` feature a video file, V4L2 device or GStreamer pipeline such as the Jetson CSI
//! camera's `nvarguscamerasrc ! ... ! appsink`) at `perception.source.frame_hz` and publishes
//! each into the drone's iceoryx2 frame service (`perception.transport.service`), written in
//! place into the loaned slot; never blocks on the detector (drops are counted).
//!
//! ```text
//! cairn-camera --config onboard.toml --kind video --path flight.mp4
//! cairn-camera --config onboard.toml              # [perception.source] of the file
//! ```
//!
//! A binary of its own so the agent (`cairn-onboard`) does not link OpenCV's video and
//! image-file libraries, which cost it ~60 MB of resident memory at start.

use cairn_onboard::perception::SourceKind;
use clap::Parser;
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "cairn-camera",
    version,
    about = "CAIRN camera process: frames into iceoryx2"
)]
struct Cli {
    /// The agent's TOML configuration (drone id, `[perception.transport]`, `[perception.source]`).
    #[arg(long, short)]
    config: PathBuf,
    /// Source kind instead of the file's `perception.source.kind` (folder, video, device,
    /// gstreamer), so one file serves the agent (which subscribes) and its camera.
    #[arg(long, value_parser = parse_kind)]
    kind: Option<SourceKind>,
    /// Source path instead of the file's `perception.source.path`.
    #[arg(long)]
    path: Option<String>,
    /// Stop after this many frames (0: until the source ends or Ctrl-C).
    #[arg(long, default_value_t = 0)]
    frames: u64,
}

fn parse_kind(s: &str) -> Result<SourceKind, String> {
    toml::Value::String(s.to_owned())
        .try_into()
        .map_err(|_| format!("`{s}`: one of folder, video, device, gstreamer"))
}

#[cfg(feature = "iceoryx2")]
fn main() -> anyhow::Result<()> {
    use anyhow::Context;
    use cairn_onboard::config::OnboardConfig;
    use cairn_onboard::perception::source::open_configured;
    use cairn_onboard::perception::transport::{FramePublisher, ipc};
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let mut cfg = OnboardConfig::load(&cli.config)?;
    let src = &mut cfg.perception.source;
    if let Some(k) = cli.kind {
        src.kind = k;
    }
    if let Some(p) = cli.path {
        src.path = Some(p);
    }
    if src.kind == SourceKind::Iceoryx2 {
        anyhow::bail!(
            "perception.source.kind is `iceoryx2`: the camera process needs a source to read \
             (--kind folder|video|device|gstreamer --path ...)"
        );
    }
    let mut source = open_configured(src).context("frame source")?;
    let p = &cfg.perception;
    let mut t = p.transport.clone();
    t.service = t.service_for(cfg.drone.as_str());
    let mut publisher = FramePublisher::<ipc::Service>::open(&t)?;
    tracing::info!(service = %t.service, "camera publishing");
    let stop = Arc::new(AtomicBool::new(false));
    let s2 = stop.clone();
    let _ = std::thread::spawn(move || {
        if let Ok(rt) = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
        {
            let _ = rt.block_on(tokio::signal::ctrl_c());
            s2.store(true, Ordering::Relaxed);
        }
    });
    let clock = cairn_proto::MissionClock::new(cfg.clock_speedup, cairn_proto::MissionTime::ZERO);
    let every = cairn_proto::time::period(p.source.frame_hz);
    let mut next = std::time::Instant::now();
    let mut n = 0;
    while !stop.load(Ordering::Relaxed) && (cli.frames == 0 || n < cli.frames) {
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
fn main() -> anyhow::Result<()> {
    let _ = Cli::parse();
    anyhow::bail!("this build has no `iceoryx2` feature: no frame transport")
}
