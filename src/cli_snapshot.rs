//! `gazexr snapshot` and `gazexr bench compositor`: thin command-line
//! edges over [`gazexr::snapshot`] and [`gazexr::compositor::bench`].

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Subcommand};

use gazexr::compositor::bench::{bench_compositor, BenchParams};
use gazexr::config::Config;
use gazexr::core::JointAngles;
use gazexr::gpu::Gpu;

/// Render the simulated cameras at given joint angles and composite both
/// eye views headless: writes left.png, right.png (eye views),
/// camera-left.png, camera-right.png and layers.json.
#[derive(Debug, Args)]
pub struct SnapshotArgs {
    /// Config file over the iCub3 defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Eye joints TILT,VERSION,VERGENCE in degrees.
    #[arg(long, default_value = "0,0,0", value_parser = parse_joints, allow_hyphen_values = true)]
    pub joints: JointAngles,
    /// Output directory (created if missing).
    #[arg(long, default_value = "snapshot")]
    pub out: PathBuf,
}

pub fn run_snapshot(args: SnapshotArgs) -> anyhow::Result<()> {
    let config = Config::load(args.config.as_deref())?;
    let files = gazexr::snapshot::write_snapshot(&config, &args.joints, &args.out)
        .with_context(|| format!("snapshot into {}", args.out.display()))?;
    eprintln!("gazexr snapshot: rendered on {}", files.adapter);
    for path in files.paths {
        println!("{}", path.display());
    }
    Ok(())
}

/// Benchmarks.
#[derive(Debug, Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub what: BenchWhat,
}

#[derive(Debug, Subcommand)]
pub enum BenchWhat {
    /// Per stereo frame at the headset's size: full composite against a
    /// bare full-screen blit, camera upload against memcpy.
    Compositor(BenchCompositorArgs),
}

#[derive(Debug, Args)]
pub struct BenchCompositorArgs {
    /// Config file over the iCub3 defaults (headset and camera sizes).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Timed frames per measurement.
    #[arg(long, default_value_t = 30)]
    pub frames: u32,
}

pub fn run_bench(args: BenchArgs) -> anyhow::Result<()> {
    match args.what {
        BenchWhat::Compositor(args) => {
            let config = Config::load(args.config.as_deref())?;
            let gpu = Gpu::new()?;
            let params = BenchParams::from_config(&config, args.frames);
            let report = bench_compositor(&gpu, &params)?;
            println!("{report}");
            Ok(())
        }
    }
}

fn parse_joints(text: &str) -> Result<JointAngles, String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(format!("expected TILT,VERSION,VERGENCE in degrees, got {text:?}"));
    }
    let mut values = [0.0; 3];
    for (value, part) in values.iter_mut().zip(&parts) {
        *value = part
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("{part:?} is not a finite number of degrees (in {text:?})"))?;
    }
    Ok(JointAngles::from_array(values))
}
