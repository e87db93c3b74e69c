//! `gazexr sim`: the closed loop on the simulated head.

use std::path::PathBuf;

use anyhow::Context;
use gazexr::config::{Config, PoseFrom, Space};
use gazexr::frontends::sim::SimOutcome;
use gazexr::gaze::scenario::Scenario;
use gazexr::trace::TraceSink;

/// Run the closed loop on the simulated robot head with a simulated operator.
///
/// The operator fixates far targets (the scenario) and looks at each where
/// it shows on each eye's quad; the controller moves the simulated eyes.
/// Prints, per fixation, when the dead zone released, when the gaze hit
/// settled on the dead-zone circle, and the final angle between each camera's
/// axis and the target; and the world-lock error of the displayed frames.
///
/// Scenario file (JSON): {"duration_s": 9.0, "fixations": [{"t_s": 0.0,
/// "azimuth_deg": 12.0, "elevation_deg": 8.0}, ...], "blinks": [{"t_s":
/// 4.2, "duration_s": 0.15}]}; azimuth + = left, elevation + = up; a
/// fixation may add "distance_m" (default: at infinity). "head": [{"t_s":
/// 1.0, "yaw_deg": 25.0, "pitch_deg": 0.0, "roll_deg": 0.0}, ...] moves the
/// operator's head (linear between keyframes; yaw + = left, pitch + = up,
/// roll + = left ear down); the robot's neck follows it.
#[derive(clap::Args)]
pub struct SimArgs {
    /// Config file overriding the iCub3 defaults.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Scenario file, or a built-in one by name: `saccades` (the default,
    /// 12 s, 4 targets) or `head-turn` (one target held while the head
    /// turns 25° at 100°/s and looks up 15°; DESIGN §8).
    #[arg(long, value_name = "FILE")]
    scenario: Option<PathBuf>,
    /// Write the JSON-lines trace (one line per control tick) here.
    #[arg(long, value_name = "FILE")]
    trace: Option<PathBuf>,
    /// Draw joint angles, commands, hit distance, world-lock error, head and
    /// neck, and the head world-lock error under local and view quads into this PNG.
    #[arg(long, value_name = "FILE.png")]
    plot: Option<PathBuf>,
    /// Also render what the operator sees (both eye views side by side, on
    /// the GPU) into DIR/frame-NNNNN.png.
    #[arg(long, value_name = "DIR")]
    frames: Option<PathBuf>,
    /// With --frames: one image every N control ticks.
    #[arg(long, value_name = "N", default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..))]
    every: u32,
}

pub fn run(args: SimArgs) -> anyhow::Result<()> {
    let config = super::load_config(args.config.as_deref())?;
    let scenario = match &args.scenario {
        Some(path) => Scenario::load_or_builtin(path)
            .with_context(|| format!("bad scenario {}", path.display()))?,
        None => Scenario::builtin_saccades(),
    };
    let outcome = match &args.frames {
        None => gazexr::frontends::sim::run(&config, &scenario, &mut |_| {})?,
        Some(dir) => run_with_frames(&config, &scenario, dir, args.every)?,
    };
    print_summary(&config, &outcome);

    if let Some(path) = &args.trace {
        let mut sink = TraceSink::create(path)?;
        outcome.records.iter().for_each(|r| sink.write(r));
        sink.finish()?;
        println!(
            "trace: {} ({} lines)",
            path.display(),
            outcome.records.len()
        );
    }
    if let Some(path) = &args.plot {
        super::prepare_output(path)?;
        // The same scenario under the other posing, for the world-lock panel.
        let mut other = config.clone();
        other.display.pose_from = match config.display.pose_from {
            PoseFrom::Capture => PoseFrom::Latest,
            PoseFrom::Latest => PoseFrom::Capture,
        };
        let other_outcome = gazexr::frontends::sim::run(&other, &scenario, &mut |_| {})?;
        // And under the other layer space, for the head world-lock panel.
        let mut other_space = config.clone();
        other_space.display.space = Some(match config.display_space() {
            Space::Local => Space::View,
            Space::View => Space::Local,
        });
        let space_outcome = gazexr::frontends::sim::run(&other_space, &scenario, &mut |_| {})?;
        gazexr::frontends::plot::plot_sim(
            path,
            &config,
            &scenario,
            &outcome,
            Some(&other_outcome),
            Some(&space_outcome),
        )?;
        println!("plot: {}", path.display());
    }
    Ok(())
}

/// Runs the loop and renders the shown frames of every Nth control tick.
fn run_with_frames(
    config: &Config,
    scenario: &Scenario,
    dir: &std::path::Path,
    every: u32,
) -> anyhow::Result<SimOutcome> {
    use gazexr_render::compositor::target::Layout;
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create folder {}", dir.display()))?;
    let mut viewer = gazexr::frontends::snapshot::SimViewer::new(config, Layout::SideBySide)?;
    let period_s = config.control.period_s;
    let mut next_tick = 0u64;
    let mut written = 0usize;
    let mut failure: Option<anyhow::Error> = None;
    let outcome = gazexr::frontends::sim::run(config, scenario, &mut |event| {
        if failure.is_some() || event.t_s + 1e-9 < next_tick as f64 * period_s {
            return;
        }
        let (Some(left), Some(right)) = (event.shown.left, event.shown.right) else {
            return;
        };
        next_tick = (event.t_s / period_s).floor() as u64 + u64::from(every);
        let content =
            gazexr_core::Stereo::new(left.content.to_eye_angles(), right.content.to_eye_angles());
        let pose = gazexr_core::Stereo::new(left.pose.to_eye_angles(), right.pose.to_eye_angles());
        let neck =
            gazexr_core::Stereo::new(left.neck_content.rotation(), right.neck_content.rotation());
        let neck_pose = gazexr_core::Stereo::new(left.neck_pose, right.neck_pose);
        let eyelid = gazexr_core::Stereo::new(left.eyelid_closed, right.eyelid_closed);
        let path = dir.join(format!("frame-{written:05}.png"));
        let result = viewer
            .capture_on(&neck, &content, &eyelid)
            .and_then(|_| viewer.composite_on(&pose, &neck_pose, event.head_relative, &[]))
            .and_then(|_| viewer.read_side_by_side())
            .map_err(anyhow::Error::from)
            .and_then(|img| {
                img.save(&path)
                    .with_context(|| format!("cannot write {}", path.display()))
            });
        match result {
            Ok(()) => {
                written += 1;
                if written.is_multiple_of(20) {
                    eprintln!("frames: {written} written (t = {:.2} s)", event.t_s);
                }
            }
            Err(e) => failure = Some(e),
        }
    })?;
    if let Some(e) = failure {
        return Err(e);
    }
    println!("frames: {written} images in {}", dir.display());
    Ok(outcome)
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map_or_else(|| "never".to_owned(), |v| format!("{v:.2}"))
}

fn print_summary(config: &Config, outcome: &SimOutcome) {
    let duration_s = outcome.records.last().map_or(0.0, |r| r.t_s);
    println!(
        "simulated {duration_s:.2} s: {} control ticks at {} Hz, video delay {} s, quads posed from {:?} encoders",
        outcome.records.len(),
        1.0 / config.control.period_s,
        config.sim.video_delay_s,
        outcome.pose_from
    );
    println!(
        "{:>3} {:>6} {:>7} {:>7} {:>10} {:>12} {:>14} {:>14}",
        "#",
        "t_s",
        "az_deg",
        "el_deg",
        "release_s",
        "settled_s",
        "error_left_deg",
        "error_right_deg"
    );
    for f in &outcome.fixations {
        println!(
            "{:>3} {:>6.2} {:>7.1} {:>7.1} {:>10} {:>12} {:>14.2} {:>14.2}",
            f.index,
            f.t_s,
            f.azimuth_deg,
            f.elevation_deg,
            fmt_opt(f.release_after_s),
            fmt_opt(f.settled_after_s),
            f.final_error_deg.left,
            f.final_error_deg.right
        );
    }
    let w = &outcome.world_lock;
    println!(
        "world-lock over {} display frames: rms {:.4} deg, max {:.4} deg, {:.1} % of frames above {} deg",
        w.frames,
        w.rms_deg,
        w.max_deg,
        100.0 * w.share_above_threshold,
        gazexr::frontends::sim::WORLD_LOCK_THRESHOLD_DEG
    );
    println!("(release_s: from the fixation's start to the dead zone's release; settled_s: until the gaze hit's distance beyond the dead-zone circle has shrunk by 95 %; error: camera axis to target at the fixation's end)");
}
