//! `gazexr robot`: the controller next to the robot (the edge: arguments, files).

use std::path::PathBuf;

use gazexr::frontends::robot_end::RobotEndOptions;
use gazexr::gaze::choice::GazeChoice;

/// Run the gaze controller next to the robot, over YARP, for long links.
///
/// Reads the eye encoders from the robot's head controlboard (`robot.head`) every
/// control tick (`control.period_s`), commands the eye velocities, and takes the
/// operator's gaze from the gaze port (`robot.gaze_port`, default /gazexr/gaze:i),
/// to which a viewer next to the operator sends it: `gazexr preview|headset
/// --robot yarp` (its --controller auto finds this one). It refuses to start beside
/// another `gazexr robot` or a viewer that commands the eyes itself, and gives way
/// (zero velocity, exit code 1) to such a viewer that starts while it runs. Gaze
/// older than `robot.gaze_stale_after_s` is no gaze. On a lost link or stale
/// encoders it stops commanding and reconnects;
/// at the end (Ctrl-C, --exit-after-s) the eyes get a zero velocity and their
/// previous control modes back. The name server is `robot.name_server`, or as
/// YARP's tools find it (yarp.conf under YARP_CONFIG_HOME or ~/.config/yarp).
///
/// Its RPC port `<robot.local_prefix>/robot/rpc:i` (`yarp rpc`, then `help`) tunes
/// what it owns: the controller's gain and dead zone, and the view geometry the
/// gaze is mapped with (image offsets and rotations, quad depth, inter-camera
/// distance; a viewer forwards its own changes there); `pause`, `resume`, `home`.
#[derive(clap::Args)]
pub struct RobotArgs {
    /// Config file overriding the iCub3 defaults (the `robot` section says where
    /// the robot is; `cameras`, `display` and `headset` must match the viewer's).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Gaze source: `port` (the gaze port), `scenario:FILE` (a simulated operator
    /// following a `sim` scenario, looking where the eyes point now) or
    /// `replay:FILE` (the gaze of a trace).
    #[arg(long, value_name = "SOURCE", default_value = "port")]
    gaze: String,
    /// Stop after this many seconds.
    #[arg(long, value_name = "S")]
    exit_after_s: Option<f64>,
    /// Write the JSON-lines trace (one line per control tick; the link's state,
    /// whether the command was sent and the gaze's freshness in `extra.robot`).
    #[arg(long, value_name = "FILE")]
    trace: Option<PathBuf>,
    /// No status line every second.
    #[arg(long)]
    quiet: bool,
    /// The view's tuned values the gaze is mapped with: read over the config at
    /// start (a missing file is none yet) and written on every change over the
    /// RPC port (the viewer's own file, where both run on one machine).
    #[arg(long, value_name = "FILE")]
    view_state: Option<PathBuf>,
}

pub fn run(args: RobotArgs) -> anyhow::Result<()> {
    let config = super::load_config_with_view(args.config.as_deref(), args.view_state.as_deref())?;
    if let Some(s) = args.exit_after_s {
        anyhow::ensure!(
            s > 0.0 && s.is_finite(),
            "--exit-after-s must be > 0, got {s}"
        );
    }
    let gaze = GazeChoice::parse(&args.gaze, "port")?;
    let trace = super::open_output(&args.trace)?;
    let stop = gazexr::control::realtime::StopFlag::new();
    stop.install_signal_handler()?;
    let opts = RobotEndOptions {
        exit_after_s: args.exit_after_s,
        status_every_s: (!args.quiet).then_some(1.0),
        view_state: args.view_state.clone(),
    };
    let summary = gazexr::frontends::robot_end::run(&config, gaze, &opts, trace, &stop)?;
    eprintln!(
        "gazexr robot: {:.1} s, {} ticks ({} skipped), {} commanded, head link up {} time(s)",
        summary.duration_s,
        summary.ticks,
        summary.skipped_ticks,
        summary.commanded_ticks,
        summary.connections
    );
    if let Some(g) = summary.gaze {
        eprintln!(
            "gazexr robot: gaze port: {} messages ({} malformed, {} out of order, {} from a second viewer, {} unauthenticated, {} replayed, {} of another link version), {} ticks fresh, {} stale",
            g.messages, g.malformed, g.out_of_order, g.other_senders, g.unauthenticated, g.replayed, g.wrong_version, g.fresh_ticks, g.stale_ticks
        );
    }
    Ok(())
}
