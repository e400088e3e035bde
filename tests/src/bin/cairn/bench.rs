//! `cairn bench missions`: the seeded benchmark of CAIRN against the grid, spiral and
//! region-only baselines (issue 6), flown in process on a virtual clock.

use std::io::Write as _;
use std::path::PathBuf;

use anyhow::Context;
use cairn::bench::methods::Method;
use cairn::bench::missions::MapSpec;
use cairn::bench::{self, BenchConfig, report};
use clap::{Args, Subcommand};

#[derive(Subcommand, Debug)]
pub enum BenchCmd {
    /// Fly N seeded random missions (maps × all profiles × seeds) with each method and
    /// write the tables, the plots and per-mission results.
    Missions(MissionsArgs),
    /// The fault campaign over the deployed topology (issue 20): the lost-girl mission with
    /// every part its own process, one named fault per case (network, broker, GCS, agent,
    /// flight controller, LLM backend, bad input); writes summary.md and results.json and
    /// exits 1 when a case loses or duplicates a clue, breaches the envelope or misses its
    /// expected behaviour.
    Faults(FaultsArgs),
}

#[derive(Args, Debug)]
pub struct FaultsArgs {
    /// Cases to fly, comma-separated (default: all; `--list` names them).
    #[arg(long, value_delimiter = ',')]
    cases: Vec<String>,
    /// Seeds per case (1..=N); each seed's fault-free baseline is flown too.
    #[arg(long, default_value_t = 1)]
    seeds: u64,
    /// Mission seconds per wall second.
    #[arg(long, default_value_t = 20.0)]
    speedup: f64,
    /// Mission minutes before the search is called off.
    #[arg(long, default_value_t = 30.0)]
    time_limit_min: f64,
    /// Output directory (summary.md, results.json, work/<case>-s<seed>/ with every
    /// process's logs and a mission report).
    #[arg(long, default_value = "fault-report")]
    out: PathBuf,
    /// List the cases with their expected behaviour and exit.
    #[arg(long)]
    list: bool,
}

#[derive(Args, Debug)]
pub struct MissionsArgs {
    /// Missions per method.
    #[arg(long, default_value_t = 300)]
    missions: usize,
    /// Output directory (summary.md, found_over_time.svg, results.json, results.csv).
    #[arg(long, default_value = "bench-report")]
    out: PathBuf,
    /// Seed of the first mission (mission i uses seed + i).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Methods to fly, comma-separated (default: every method and ablation; `--help` of
    /// the error lists the names).
    #[arg(long, value_delimiter = ',')]
    methods: Vec<Method>,
    /// Maps, comma-separated, flown in turn: `builtin` (the three repository maps), a map
    /// file or a directory of `*.geojson` maps, `procedural:KIND[:N]` (N generated maps of a
    /// kind: mountain-forest, farmland-water, park-shore; default N = 3).
    #[arg(long, value_delimiter = ',', default_value = "builtin")]
    maps: Vec<MapSpec>,
    /// Minutes the crew takes to swap a landed drone's spent battery and relaunch it.
    #[arg(long, default_value_t = 3.0)]
    battery_swap_min: f64,
    /// No battery swaps: a drone's first battery is its last.
    #[arg(long)]
    no_battery_swaps: bool,
    /// Wall-clock seconds one mission may take before it is stopped and reported as over
    /// budget (with its seed, map, profile and last messages).
    #[arg(long, default_value_t = 300.0)]
    mission_wall_budget_s: f64,
    /// Drones per mission (7, as in the paper's field tests).
    #[arg(long, default_value_t = 7)]
    drones: u8,
    /// Mission minutes before the search is called off.
    #[arg(long, default_value_t = 45.0)]
    time_limit_min: f64,
    /// Minutes between the LKP and the start of the search.
    #[arg(long, default_value_t = 60.0)]
    minutes_since_lkp: f64,
    /// Mission seconds the simulated operator takes to answer an approval.
    #[arg(long, default_value_t = 30.0)]
    operator_delay_s: f64,
    /// Worker threads (0 = one per core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
}

pub fn run(cmd: BenchCmd) -> anyhow::Result<()> {
    let a = match cmd {
        BenchCmd::Missions(a) => a,
        BenchCmd::Faults(f) => return faults(f),
    };
    let cfg = BenchConfig {
        missions: a.missions,
        seed: a.seed,
        methods: if a.methods.is_empty() {
            Method::ALL.to_vec()
        } else {
            a.methods
        },
        maps: a.maps,
        battery_swap_min: (!a.no_battery_swaps).then_some(a.battery_swap_min),
        mission_wall_budget_s: a.mission_wall_budget_s,
        drones: a.drones,
        minutes_since_lkp: a.minutes_since_lkp,
        time_limit_min: a.time_limit_min,
        operator_delay_s: a.operator_delay_s,
        threads: a.threads,
        ..BenchConfig::default()
    };
    let total = cfg.missions * cfg.methods.len();
    eprintln!(
        "cairn bench missions: {} missions × {} methods ({total} runs)",
        cfg.missions,
        cfg.methods.len()
    );
    let run = bench::run(&cfg, |done, total| {
        if done % 20 == 0 || done == total {
            eprint!("\r  {done}/{total} missions flown");
            let _ = std::io::stderr().flush();
        }
    })?;
    eprintln!();
    let files = report::write(&run, &a.out)
        .with_context(|| format!("writing the report to {}", a.out.display()))?;
    println!("{}", report::markdown(&run));
    for f in files {
        println!("wrote {}", f.display());
    }
    Ok(())
}

fn faults(a: FaultsArgs) -> anyhow::Result<()> {
    use cairn::bench::faults;
    if a.list {
        for c in faults::cases() {
            println!(
                "{} [{}]\n  fault:    {}\n  expected: {}",
                c.name, c.group, c.what, c.expected
            );
        }
        for (n, why) in faults::NOT_DONE {
            println!("not done: {n}: {why}");
        }
        return Ok(());
    }
    let cfg = faults::FaultConfig {
        cases: a.cases,
        seeds: a.seeds,
        speedup: a.speedup,
        time_limit_min: a.time_limit_min,
        out: a.out.clone(),
        ..faults::FaultConfig::default()
    };
    eprintln!(
        "cairn bench faults: {} seed(s), speed-up {}x",
        cfg.seeds, cfg.speedup
    );
    let run = faults::run(&cfg, |r| {
        eprintln!(
            "  {:<26} seed {} {:>5.0} s wall  {}  {}",
            r.case,
            r.seed,
            r.wall_s,
            match (&r.skipped, r.passed) {
                (Some(_), _) => "skip",
                (None, true) => "pass",
                (None, false) => "FAIL",
            },
            if r.passed || r.skipped.is_some() {
                r.observed.clone()
            } else {
                r.problems.join("; ")
            }
        );
    })?;
    let files = faults::write(&run, &a.out)
        .with_context(|| format!("writing the report to {}", a.out.display()))?;
    println!("{}", faults::markdown(&run));
    for f in files {
        println!("wrote {}", f.display());
    }
    if !run.passed() {
        anyhow::bail!(
            "the fault campaign failed (see {})",
            a.out.join("summary.md").display()
        );
    }
    Ok(())
}
