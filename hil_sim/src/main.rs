//! `cairn-sim`: run simulated PX4 / ArduPilot vehicles on real MAVLink endpoints.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use cairn_proto::LatLon;
use cairn_sim::config::{Flavour, HomeConfig, SimConfig};
use cairn_sim::world::procedural::{self, MapKind, MapStats};
use cairn_sim::world::{ScenarioFile, World};
use cairn_sim::{bench, camera_feed, runner};
use clap::{Args, Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(
    name = "cairn-sim",
    version,
    about = "SITL flight controllers (PX4 / ArduPilot) speaking MAVLink 2"
)]
struct Cli {
    #[command(flatten)]
    opts: SimOpts,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Args, Debug, Clone)]
struct SimOpts {
    /// TOML configuration file (command-line options override it).
    #[arg(long, global = true)]
    config: Option<PathBuf>,
    /// Number of vehicles.
    #[arg(long, global = true)]
    vehicles: Option<usize>,
    /// Autopilot flavour: px4 or ardupilot.
    #[arg(long, global = true)]
    flavour: Option<Flavour>,
    /// Home of vehicle 0 as LAT,LON,ALT (degrees, metres AMSL).
    #[arg(long, global = true, value_parser = parse_home)]
    home: Option<HomeConfig>,
    /// Real-time speed-up factor.
    #[arg(long, global = true)]
    speedup: Option<f64>,
    /// Added to every port (parallel runs).
    #[arg(long, global = true)]
    port_offset: Option<u16>,
    /// Random seed (wind gusts, GPS noise).
    #[arg(long, global = true)]
    seed: Option<u64>,
    /// Do not open the PX4 GCS link (UDP 18570+i -> 14550).
    #[arg(long, global = true)]
    no_gcs_link: bool,
    /// MAVLink 2 signing key file (32 bytes or 64 hex digits, mode 0600): once for every
    /// vehicle, or once per vehicle in order; replaces `[signing] key_files`.
    #[arg(long = "signing-key", global = true, value_name = "FILE")]
    signing_keys: Vec<PathBuf>,
}

/// A scenario world for the vehicles' cameras (`run --scenario`).
#[derive(Args, Debug, Clone, Default)]
struct WorldOpts {
    /// Scenario file (its map, clues and the hidden lost person): the camera model looks at
    /// it from each vehicle's true pose and sends detections to `--feed`.
    #[arg(long, requires = "feed")]
    scenario: Option<PathBuf>,
    /// Where each vehicle's detections go (its agent's `[detections] sim_feed`), one UDP
    /// address per vehicle in order, comma-separated; vehicle i is drone `uav-<i+1>`.
    #[arg(long, value_delimiter = ',', requires = "scenario")]
    feed: Vec<std::net::SocketAddr>,
    /// Append every vehicle's true state (every 2 s of mission time) here, JSON lines.
    #[arg(long)]
    truth_log: Option<PathBuf>,
    /// Write the ground truth of every detection sent here (JSON) when stopping.
    #[arg(long, requires = "scenario")]
    feed_log: Option<PathBuf>,
}

/// One line of `--truth-log`.
#[derive(serde::Serialize)]
struct TruthLine<'a> {
    t_s: f64,
    vehicle: usize,
    lat: f64,
    lon: f64,
    alt_rel_m: f64,
    battery_pct: f64,
    armed: bool,
    mode: &'a str,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run the simulator on its endpoints until Ctrl-C (the default).
    Run {
        /// Status line interval in seconds (0 = quiet).
        #[arg(long, default_value_t = 1.0)]
        status_interval: f64,
        /// Stop after this many wall-clock seconds (0 = run until Ctrl-C).
        #[arg(long, default_value_t = 0.0)]
        duration: f64,
        #[command(flatten)]
        world: WorldOpts,
    },
    /// Lockstep benchmark: a survey mission with every telemetry frame encoded.
    Bench {
        /// Simulated minutes.
        #[arg(long, default_value_t = 60.0)]
        minutes: f64,
    },
    /// Real-time telemetry rate check over UDP (PX4 endpoints).
    BenchRates {
        /// Measurement window, seconds.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Allowed deviation, percent.
        #[arg(long, default_value_t = 5.0)]
        tolerance_pct: f64,
    },
    /// Print the effective configuration as TOML.
    PrintConfig,
    /// Write a procedural map (GeoJSON) of a kind from `--seed` (default 0).
    GenMap {
        /// mountain-forest, farmland-water or park-shore.
        #[arg(long)]
        kind: MapKind,
        /// Side of the square map, km (0.5 to 10).
        #[arg(long, default_value_t = 3.0)]
        size_km: f64,
        /// Centre of the map as LAT,LON.
        #[arg(long, value_parser = parse_latlon, default_value = "44.27,-71.3")]
        center: LatLon,
        /// Where to write the GeoJSON.
        #[arg(long)]
        out: PathBuf,
    },
}

fn parse_latlon(s: &str) -> Result<LatLon, String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let [lat, lon] = parts.as_slice() else {
        return Err("expected LAT,LON".into());
    };
    let f = |v: &str, what: &str| v.parse::<f64>().map_err(|e| format!("{what} '{v}': {e}"));
    let p = LatLon::new(f(lat, "latitude")?, f(lon, "longitude")?);
    if !p.is_valid() || p.lat.abs() > 80.0 {
        return Err(format!("{s} is not a position within 80° of the equator"));
    }
    Ok(p)
}

fn parse_home(s: &str) -> Result<HomeConfig, String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err("expected LAT,LON,ALT".into());
    }
    let f = |i: usize, what: &str| {
        parts[i]
            .parse::<f64>()
            .map_err(|e| format!("{what} '{}': {e}", parts[i]))
    };
    Ok(HomeConfig {
        lat: f(0, "latitude")?,
        lon: f(1, "longitude")?,
        alt_amsl_m: f(2, "altitude")?,
    })
}

fn build_config(o: &SimOpts, default_vehicles: Option<usize>) -> Result<SimConfig> {
    let mut cfg = match &o.config {
        Some(p) => SimConfig::from_toml_file(p)?,
        None => SimConfig::default(),
    };
    if let Some(v) = o.vehicles.or(if o.config.is_none() {
        default_vehicles
    } else {
        None
    }) {
        cfg.vehicles = v;
    }
    if let Some(f) = o.flavour {
        cfg.flavour = f;
    }
    if let Some(h) = o.home {
        cfg.home = h;
    }
    if let Some(s) = o.speedup {
        cfg.speedup = s;
    }
    if let Some(p) = o.port_offset {
        cfg.ports.port_offset = p;
    }
    if let Some(s) = o.seed {
        cfg.seed = s;
    }
    if o.no_gcs_link {
        cfg.ports.px4_gcs_link = false;
    }
    if !o.signing_keys.is_empty() {
        cfg.signing.key_files = o.signing_keys.clone();
    }
    cfg.validate()?;
    Ok(cfg)
}

fn run(cfg: SimConfig, status_interval: f64, duration: f64, world: WorldOpts) -> Result<()> {
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .context("installing the Ctrl-C / SIGTERM handler")?;
    }
    let sim = Arc::new(runner::spawn(cfg.clone())?);
    let feed = match &world.scenario {
        Some(path) => Some(start_feed(path, &world.feed, &cfg, &sim)?),
        None => None,
    };
    let mut truth_log = match &world.truth_log {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("--truth-log {}", p.display()))?,
        )),
        None => None,
    };
    let mut last_truth: Option<cairn_proto::MissionTime> = None;
    for ep in sim.endpoints() {
        match ep.flavour {
            Flavour::Px4 => println!(
                "vehicle {} sysid {} PX4: sim {} -> client {} (connect: {}){}",
                ep.index,
                ep.system_id,
                ep.udp_local.map(|a| a.to_string()).unwrap_or_default(),
                ep.udp_remote.map(|a| a.to_string()).unwrap_or_default(),
                ep.client_url,
                ep.gcs_remote
                    .map(|g| format!(", GCS link -> {g}"))
                    .unwrap_or_default()
            ),
            Flavour::ArduPilot => println!(
                "vehicle {} sysid {} ArduPilot: TCP {}",
                ep.index, ep.system_id, ep.client_url
            ),
        }
    }
    println!("speed-up x{}; Ctrl-C to stop", cfg.speedup);
    let started = Instant::now();
    let mut last = Instant::now();
    while !stop.load(Ordering::SeqCst) {
        std::thread::sleep(Duration::from_millis(50));
        if !sim.is_running() {
            bail!("simulation thread stopped unexpectedly");
        }
        if duration > 0.0 && started.elapsed().as_secs_f64() >= duration {
            break;
        }
        let now = sim.now();
        if let Some(out) = &mut truth_log
            && last_truth.is_none_or(|t| now.since(t) >= Duration::from_secs(2))
        {
            last_truth = Some(now);
            write_truths(out, now, &sim.truths())?;
        }
        if status_interval > 0.0 && last.elapsed().as_secs_f64() >= status_interval {
            last = Instant::now();
            let stats = sim.link_stats();
            println!("-- {}", sim.now());
            for (t, s) in sim.truths().iter().zip(stats.iter()) {
                println!(
                    "  sys {:>3} {:<9} {:<8} {:<8} alt {:>6.1} m  gs {:>5.1} m/s  bat {:>5.1}% {:>5.2} V  wp {}/{}  in {} out {} bad {}{}",
                    t.system_id,
                    format!("{:?}", t.flavour),
                    t.mode_name,
                    if t.armed { "ARMED" } else { "disarmed" },
                    t.enu.u,
                    t.velocity_ned[0].hypot(t.velocity_ned[1]),
                    t.battery_pct,
                    t.battery_voltage,
                    t.mission_current,
                    t.mission_count,
                    s.decode.frames,
                    s.frames_out,
                    s.decode.bad_crc + s.decode.malformed + s.decode.unknown_id,
                    t.failsafe
                        .map(|f| format!("  FAILSAFE {f:?}"))
                        .unwrap_or_default()
                );
            }
        }
    }
    println!("shutting down");
    if let Some(feed) = feed {
        if let Some(p) = &world.feed_log {
            let text = serde_json::to_string(&feed.records())?;
            std::fs::write(p, text).with_context(|| format!("--feed-log {}", p.display()))?;
        }
        feed.stop();
    }
    if let Some(mut out) = truth_log {
        std::io::Write::flush(&mut out)?;
    }
    match Arc::try_unwrap(sim) {
        Ok(sim) => sim.shutdown(),
        Err(_) => tracing::warn!("the camera feed still held the simulator at shutdown"),
    }
    Ok(())
}

fn write_truths(
    out: &mut impl std::io::Write,
    now: cairn_proto::MissionTime,
    truths: &[cairn_sim::autopilot::VehicleTruth],
) -> Result<()> {
    for (i, t) in truths.iter().enumerate() {
        let line = TruthLine {
            t_s: now.as_secs_f64(),
            vehicle: i,
            lat: t.position.lat,
            lon: t.position.lon,
            alt_rel_m: t.position.alt_rel_m,
            battery_pct: t.battery_pct,
            armed: t.armed,
            mode: t.mode_name,
        };
        serde_json::to_writer(&mut *out, &line)?;
        out.write_all(b"\n")?;
    }
    out.flush()?;
    Ok(())
}

/// The camera feed over the scenario's world, from the vehicles' true poses.
fn start_feed(
    scenario: &std::path::Path,
    feed: &[std::net::SocketAddr],
    cfg: &SimConfig,
    sim: &Arc<runner::SimHandle>,
) -> Result<camera_feed::CameraFeedHandle> {
    if feed.len() != cfg.vehicles {
        bail!(
            "--feed: {} addresses for {} vehicles; give one per vehicle",
            feed.len(),
            cfg.vehicles
        );
    }
    let kb = cairn_kb::KnowledgeBase::embedded()?;
    let (file, map) = ScenarioFile::load(scenario, &kb)?;
    let world = Arc::new(World::with_truth(map, &file.truth, &kb)?);
    let targets = feed
        .iter()
        .enumerate()
        .map(|(i, addr)| {
            Ok(camera_feed::FeedTarget {
                vehicle: i,
                drone: cairn_proto::DroneId::new(format!("uav-{}", i + 1))
                    .map_err(|e| anyhow::anyhow!("{e}"))?,
                addr: *addr,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let feed_cfg = camera_feed::CameraFeedConfig {
        seed: cfg.seed,
        ..camera_feed::CameraFeedConfig::default()
    };
    let camera =
        camera_feed::CameraFeed::new(feed_cfg, world, targets).map_err(anyhow::Error::msg)?;
    let s = sim.clone();
    println!(
        "camera feed over {}: detections to {}",
        scenario.display(),
        feed.iter()
            .map(|a| a.to_string())
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(camera_feed::spawn(camera, move || (s.now(), s.truths()))?)
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match cli.command {
        None => run(
            build_config(&cli.opts, None)?,
            1.0,
            0.0,
            WorldOpts::default(),
        ),
        Some(Command::Run {
            status_interval,
            duration,
            world,
        }) => run(
            build_config(&cli.opts, None)?,
            status_interval,
            duration,
            world,
        ),
        Some(Command::Bench { minutes }) => {
            let cfg = build_config(&cli.opts, Some(7))?;
            let r = bench::lockstep_mission(cfg, minutes)?;
            println!(
                "lockstep: {} vehicles at {} Hz, {:.0} s simulated in {:.3} s CPU ({:.3} s wall) = {:.0}x real time per CPU second; {} frames ({} bytes) encoded, {} waypoints reached",
                r.vehicles,
                r.physics_hz,
                r.simulated_s,
                r.cpu_s,
                r.wall_s,
                r.realtime_factor,
                r.frames_encoded,
                r.bytes_encoded,
                r.waypoints_reached
            );
            if r.realtime_factor < 1800.0 {
                bail!("below the 1800x target");
            }
            Ok(())
        }
        Some(Command::BenchRates {
            seconds,
            tolerance_pct,
        }) => {
            let cfg = build_config(&cli.opts, Some(7))?;
            let reports = bench::realtime_rates(cfg, seconds)?;
            let mut worst: f64 = 0.0;
            for r in &reports {
                println!(
                    "sys {:>3} {:<20} configured {:>5.1} Hz measured {:>7.3} Hz ({:+.2} %)",
                    r.system_id, r.message, r.configured_hz, r.measured_hz, r.error_pct
                );
                // A 1 Hz stream cannot resolve 5 % in a short window; judge streams >= 2 Hz.
                if r.configured_hz * seconds >= 20.0 / (tolerance_pct / 5.0) {
                    worst = worst.max(r.error_pct.abs());
                }
            }
            println!("worst deviation (streams with >= 20 samples): {worst:.2} %");
            if worst > tolerance_pct {
                bail!("telemetry rate outside {tolerance_pct} %");
            }
            Ok(())
        }
        Some(Command::PrintConfig) => {
            let cfg = build_config(&cli.opts, None)?;
            print!("{}", toml::to_string(&cfg)?);
            Ok(())
        }
        Some(Command::GenMap {
            kind,
            size_km,
            center,
            out,
        }) => {
            let seed = cli.opts.seed.unwrap_or(0);
            let t0 = Instant::now();
            let map = procedural::generate(kind, seed, center, size_km);
            let text = procedural::to_geojson(&map);
            let dt = t0.elapsed();
            std::fs::write(&out, &text).with_context(|| format!("writing {}", out.display()))?;
            println!(
                "{kind} seed {seed}: {} -> {} ({} bytes, {:.0} ms)",
                MapStats::of(&map).summary(),
                out.display(),
                text.len(),
                dt.as_secs_f64() * 1e3
            );
            Ok(())
        }
    }
}
