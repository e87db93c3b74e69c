//! `gazexr headset`: the headset viewer on OpenXR (the edge: arguments, files).

use std::path::PathBuf;

use anyhow::{bail, Context};
use gazexr::frontends::headset::HeadsetOptions;
use gazexr::gaze::choice::GazeChoice;

/// Show the robot's two camera images in an OpenXR headset and move its eyes by looking.
///
/// Runs on any OpenXR runtime with XR_KHR_vulkan_enable2 (SteamVR, Monado, ...).
/// Each camera image is a quad layer seen by its own eye, head-locked, posed from the
/// joint angles at the frame's capture time (docs/design.md §2, §5). The gaze comes from
/// the headset's eye tracker where the system has one, tried in this order (config
/// `gaze.tracker`): XR_HTC_eye_tracker and XR_FB_eye_tracking_social (a ray per eye,
/// eye openness), then XR_EXT_eye_gaze_interaction (one combined ray, turned into a ray
/// per eye toward `gaze.combined_fixation_m`); otherwise from the --gaze fallback. An eye
/// reported closed is a blink (held over, then the eyes stop). A lost runtime is retried until it is back;
/// Ctrl-C ends the session cleanly with the eyes stopped. The robot is the simulated
/// head, or with --robot yarp the real one (--controller remote: `gazexr robot` next
/// to the robot commands the eyes, and the headset sends it the gaze).
#[derive(clap::Args)]
pub struct HeadsetArgs {
    /// Config file overriding the iCub3 defaults.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Gaze source without an eye tracker: `openxr` (none then: the eyes stay still),
    /// `scenario:FILE` (a `sim` scenario) or `replay:FILE` (a trace).
    #[arg(long, value_name = "SOURCE", default_value = "openxr")]
    gaze: String,
    /// End the session after this many submitted frames.
    #[arg(long, value_name = "N")]
    exit_after_frames: Option<u64>,
    /// Write the JSON-lines trace (one line per control tick; frame statistics in `extra`).
    #[arg(long, value_name = "FILE")]
    trace: Option<PathBuf>,
    /// Write one JSON line per submitted frame: each quad's joint angles, pose and size.
    #[arg(long, value_name = "FILE")]
    frame_log: Option<PathBuf>,
    /// `quad`: two quad layers, one per eye, composited by the runtime; `projection`:
    /// both eyes drawn by gazexr's compositor into one projection layer.
    #[arg(long, value_name = "quad|projection", default_value = "quad")]
    layers: String,
    /// Read both quads' images back from their swapchains at frame N (or the first
    /// new image after it) and save them as DIR/quad-left.png and DIR/quad-right.png;
    /// with --layers projection, the two drawn views as DIR/view-left.png and view-right.png.
    #[arg(long, value_name = "N:DIR")]
    save_quads: Option<String>,
    /// With --layers projection: draw the HUD (dead-zone and release circles, the
    /// hit, each eye's state, joints, command, frame age, link) over the quads.
    #[arg(long)]
    hud: bool,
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

pub fn run(args: HeadsetArgs) -> anyhow::Result<()> {
    let config = super::load_config_with_view(args.config.as_deref(), args.view_state.as_deref())?;
    let layers = match args.layers.as_str() {
        "quad" => gazexr_xr::LayerKind::Quads,
        "projection" => gazexr_xr::LayerKind::Projection,
        other => bail!("--layers {other:?}: expected quad or projection"),
    };
    if args.hud && layers != gazexr_xr::LayerKind::Projection {
        bail!("--hud needs --layers projection (quad layers are composited by the runtime)");
    }
    let fallback = GazeChoice::parse(&args.gaze, "openxr")?;
    let trace = super::open_output(&args.trace)?;
    let frame_log = super::open_output(&args.frame_log)?;
    let ends = super::open_robot(&config, args.robot, args.controller, true)?;
    let stop = gazexr_xr::StopFlag::new();
    stop.install_signal_handler()?;
    let save_quads = match &args.save_quads {
        None => None,
        Some(spec) => {
            let (frame, dir) = spec
                .split_once(':')
                .and_then(|(n, dir)| Some((n.parse::<u64>().ok()?, PathBuf::from(dir))))
                .with_context(|| format!("--save-quads {spec:?}: expected N:DIR"))?;
            std::fs::create_dir_all(&dir)
                .with_context(|| format!("cannot create folder {}", dir.display()))?;
            Some((frame, dir))
        }
    };
    let opts = HeadsetOptions {
        save_quads,
        exit_after_frames: args.exit_after_frames,
        fallback,
        layers,
        hud: args.hud,
        view_state: args.view_state.clone(),
    };
    let summary = gazexr::frontends::headset::run_headset(
        &config,
        ends.robot,
        opts,
        trace,
        frame_log,
        gazexr::frontends::headset::RobotLinks {
            gaze_sender: ends.gaze_sender,
            face: ends.face,
        },
        &stop,
    )?;
    eprintln!(
        "gazexr headset: {} frames submitted over {} session(s), {} recovery(ies)",
        summary.frames_submitted, summary.sessions, summary.recoveries
    );
    Ok(())
}
