//! `gazexr sim`: the closed loop on the simulated head.

use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;

use anyhow::Context;
use gazexr::config::{Config, PoseFrom};
use gazexr::scenario::Scenario;
use gazexr::sim::SimOutcome;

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
/// fixation may add "distance_m" (default: at infinity).
#[derive(clap::Args)]
pub struct SimArgs {
    /// Config file overriding the iCub3 defaults.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Scenario file (default: the built-in saccade scenario, 12 s, 4 targets).
    #[arg(long, value_name = "FILE")]
    scenario: Option<PathBuf>,
    /// Write the JSON-lines trace (one line per control tick) here.
    #[arg(long, value_name = "FILE")]
    trace: Option<PathBuf>,
    /// Draw joint angles, commands, hit distance and world-lock error into this PNG.
    #[arg(long, value_name = "FILE.png")]
    plot: Option<PathBuf>,
}

pub fn run(args: SimArgs) -> anyhow::Result<()> {
    let config = super::load_config(args.config.as_deref())?;
    let scenario = match &args.scenario {
        Some(path) => Scenario::load(path).with_context(|| format!("bad scenario {}", path.display()))?,
        None => Scenario::builtin_saccades(),
    };
    let outcome = gazexr::sim::run(&config, &scenario, &mut |_| {})?;
    print_summary(&config, &outcome);

    if let Some(path) = &args.trace {
        super::prepare_output(path)?;
        let file = File::create(path).with_context(|| format!("cannot write {}", path.display()))?;
        gazexr::trace::write_trace(BufWriter::new(file), &outcome.records)
            .with_context(|| format!("cannot write {}", path.display()))?;
        println!("trace: {} ({} lines)", path.display(), outcome.records.len());
    }
    if let Some(path) = &args.plot {
        super::prepare_output(path)?;
        // The same scenario under the other posing, for the world-lock panel.
        let mut other = config.clone();
        other.display.pose_from = match config.display.pose_from {
            PoseFrom::Capture => PoseFrom::Latest,
            PoseFrom::Latest => PoseFrom::Capture,
        };
        let other_outcome = gazexr::sim::run(&other, &scenario, &mut |_| {})?;
        gazexr::plot::plot_sim(path, &config, &scenario, &outcome, Some(&other_outcome))?;
        println!("plot: {}", path.display());
    }
    Ok(())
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
        "#", "t_s", "az_deg", "el_deg", "release_s", "settled_s", "error_left_deg", "error_right_deg"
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
        gazexr::sim::WORLD_LOCK_THRESHOLD_DEG
    );
    println!("(release_s: from the fixation's start to the dead zone's release; settled_s: until the gaze hit's distance beyond the dead-zone circle has shrunk by 95 %; error: camera axis to target at the fixation's end)");
}
