//! The `gazexr` command line: each subcommand is a thin edge over the
//! library; errors become messages here (anyhow), and exit codes: 2 for bad
//! input (config, scenario, trace), 1 for anything else.

mod cli;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "gazexr",
    version,
    about = "Move a humanoid robot's eyes by looking, inside a VR headset",
    long_about = "gazexr turns where a VR operator looks into eye-joint velocities for a \
humanoid robot (iCub3 by default): the two eye cameras are shown on two quads, \
the gaze hit on a quad drives the eyes through a dead zone, a gain and smooth \
joint limits, and the quads are re-posed from the eye encoders so that what \
the operator stares at glides to the image centre while staying still in VR \
space.\n\nEvery command reads the iCub3 defaults (assets/icub3.json); --config \
FILE overrides any subset of them by the same names. Angles are degrees, \
velocities degrees per second, lengths metres, times seconds."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    Sim(cli::sim::SimArgs),
    Replay(cli::replay::ReplayArgs),
    Config(cli::config::ConfigArgs),
    Snapshot(cli::snapshot::SnapshotArgs),
    Bench(cli::bench::BenchArgs),
    Preview(cli::preview::PreviewArgs),
    Headset(cli::headset::HeadsetArgs),
    Robot(cli::robot::RobotArgs),
}

fn main() {
    init_logging();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Sim(args) => cli::sim::run(args),
        Command::Replay(args) => cli::replay::run(args),
        Command::Config(args) => cli::config::run(args),
        Command::Snapshot(args) => cli::snapshot::run_snapshot(args),
        Command::Bench(args) => cli::bench::run(args),
        Command::Preview(args) => cli::preview::run(args),
        Command::Headset(args) => cli::headset::run(args),
        Command::Robot(args) => cli::robot::run(args),
    };
    // The view state and counters handed to the background writer are on
    // disk before the process ends, however it ends.
    if !gazexr_sync::state_writer().flush_within(gazexr_sync::FINISH_WITHIN) {
        eprintln!(
            "gazexr: warning: a state file was not written in time (the disk does not answer)"
        );
    }
    if let Err(error) = result {
        eprintln!("gazexr: error: {error:#}");
        std::process::exit(cli::exit_code(&error));
    }
}

/// Library warnings (a dropped YARP connection, a lost link) go to stderr;
/// `RUST_LOG` picks other levels.
fn init_logging() {
    use std::io::Write;
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("warn,gazexr=info"))
        .format(|buf, record| {
            writeln!(
                buf,
                "gazexr: {}: {}",
                record.level().as_str().to_lowercase(),
                record.args()
            )
        })
        .init();
}
