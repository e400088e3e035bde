//! `cairn`: the README's main command. One subcommand per job; each lives in its own module
//! so another can be added beside it (add a variant to [`Cmd`] and a module).
//!
//! ```text
//! cairn mission --scenario lost-girl --speedup 20 --report target/mission-report
//! cairn bench missions --missions 300 --out target/bench
//! ```

use clap::{Parser, Subcommand};

mod bench;
mod mission;

#[derive(Parser)]
#[command(
    name = "cairn",
    version,
    about = "CAIRN: fly search-and-rescue swarm missions"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Fly a scenario end to end over real sockets: embedded MQTT broker, GCS, simulator
    /// with N vehicles, N onboard agents; writes a mission report.
    Mission(mission::MissionArgs),
    /// Benchmarks flown in process on a virtual clock (no sockets).
    Bench {
        #[command(subcommand)]
        cmd: bench::BenchCmd,
    },
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.cmd {
        Cmd::Mission(args) => mission::run(args),
        Cmd::Bench { cmd } => bench::run(cmd),
    }
}
