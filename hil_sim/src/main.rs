//! `cairn-sim`: run simulated PX4 / ArduPilot vehicles on real MAVLink endpoints.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use cairn_sim::config::{Flavour, HomeConfig, SimConfig};
use cairn_sim::{bench, runner};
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
    cfg.validate()?;
    Ok(cfg)
}

fn run(cfg: SimConfig, status_interval: f64, duration: f64) -> Result<()> {
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .context("installing the Ctrl-C handler")?;
    }
    let sim = runner::spawn(cfg.clone())?;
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
    sim.shutdown();
    Ok(())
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
        None => run(build_config(&cli.opts, None)?, 1.0, 0.0),
        Some(Command::Run {
            status_interval,
            duration,
        }) => run(build_config(&cli.opts, None)?, status_interval, duration),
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
    }
}
