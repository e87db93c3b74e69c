//! The `gazexr` command line (the GPU branch's subcommands; the lead's
//! main.rs adds `Snapshot` and `Bench` to its own command enum).

mod cli_snapshot;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "gazexr",
    version,
    about = "Move a humanoid robot's eyes by looking, inside a VR headset"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    Snapshot(cli_snapshot::SnapshotArgs),
    Bench(cli_snapshot::BenchArgs),
}

fn main() {
    let result = match Cli::parse().command {
        Command::Snapshot(args) => cli_snapshot::run_snapshot(args),
        Command::Bench(args) => cli_snapshot::run_bench(args),
    };
    if let Err(error) = result {
        eprintln!("gazexr: error: {error:#}");
        std::process::exit(1);
    }
}
