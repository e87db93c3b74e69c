//! `gazexr preview`: arguments and messages; the window is the library's
//! (`gazexr::frontends::preview`).

use std::path::PathBuf;

use gazexr::frontends::preview::PreviewOptions;

/// Open a desktop window in which the mouse is the operator's gaze.
///
/// Both eye views of the robot are shown side by side, composited as in the
/// headset; the control loop runs at control.period_s (wall clock) on the
/// simulated head, or with --robot yarp on the real robot's cameras and eyes
/// (--controller remote: `gazexr robot` next to the robot commands the eyes,
/// and this window sends it the gaze). The cursor over either view is the
/// gaze: both eyes fixate the point on that line of sight at the fixation
/// depth (default |display.quad_depth_m|; the scroll wheel changes it).
/// Pointer outside the window: tracker lost (hold-over, then the eyes
/// stop); a mouse button held: a blink.
///
/// Keys: Space pause/resume the robot, R re-centre the eyes, T start/stop
/// recording a trace (gazexr-trace-<time>.jsonl), P save a PNG screenshot
/// (gazexr-preview-N.png), D side by side / left eye / right eye, H HUD
/// on/off, Esc quit. The window size follows headset.width_px and
/// height_px (a config with small views keeps a software renderer fast).
#[derive(clap::Args)]
pub struct PreviewArgs {
    /// Config file overriding the iCub3 defaults.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Record the trace (JSON lines, one per control tick) from the start.
    #[arg(long, value_name = "FILE")]
    trace: Option<PathBuf>,
    /// Quit by itself after N seconds.
    #[arg(long, value_name = "N")]
    exit_after_s: Option<f64>,
    /// Save the last frame as PNG before quitting.
    #[arg(long, value_name = "FILE.png")]
    screenshot: Option<PathBuf>,
    /// The robot: `sim` (simulated head and cameras) or `yarp` (the config's
    /// `robot` section); default `robot.kind`.
    #[arg(long, value_enum)]
    robot: Option<super::RobotArg>,
    /// With --robot yarp: `here` (this process commands the eyes), `remote`
    /// (`gazexr robot` does; the gaze goes to its `robot.gaze_port`), or `auto`:
    /// remote when a `gazexr robot` serves that port at start, else here.
    #[arg(long, value_enum, default_value = "auto")]
    controller: super::ControllerArg,
    /// The view's tuned values (image offsets and rotations, quad depth,
    /// inter-camera distance): read over the config at start (a missing
    /// file is none yet) and written on every change over the RPC port.
    #[arg(long, value_name = "FILE")]
    view_state: Option<PathBuf>,
}

pub fn run(args: PreviewArgs) -> anyhow::Result<()> {
    let config = super::load_config_with_view(args.config.as_deref(), args.view_state.as_deref())?;
    if let Some(s) = args.exit_after_s {
        anyhow::ensure!(
            s.is_finite() && s > 0.0,
            "--exit-after-s must be a positive number of seconds, got {s}"
        );
    }
    let options = PreviewOptions {
        trace: args.trace.clone(),
        exit_after_s: args.exit_after_s,
        screenshot: args.screenshot.clone(),
        stop: gazexr::control::realtime::StopFlag::new(),
        view_state: args.view_state.clone(),
    };
    options.stop.install_signal_handler()?;
    let ends = super::open_robot(&config, args.robot, args.controller, false)?;
    let end = gazexr::frontends::preview::RobotEnd {
        robot: ends.robot,
        gaze_sender: ends.gaze_sender,
        face: ends.face,
    };
    gazexr::frontends::preview::run(&config, options, end)?;
    if let Some(path) = &args.trace {
        println!("trace: {}", path.display());
    }
    Ok(())
}
