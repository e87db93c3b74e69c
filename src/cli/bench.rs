//! `gazexr bench`: every figure side by side, or one part of them.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Subcommand};
use gazexr::frontends::bench::compositor::{bench_compositor, BenchParams};
use gazexr_render::gpu::Gpu;

/// Measure gazexr in one process: world-lock under capture vs latest posing
/// (100 ms video delay), the head world-lock under local vs view quads while
/// the head turns ±30° at 120°/s and the neck follows (`head_world_lock` in
/// the JSON), the controller tick, the compositor frame vs a bare
/// blit and camera upload vs memcpy, and the display latency added to a
/// camera frame. Prints a table; --json writes it as JSON.
#[derive(Debug, Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    what: Option<BenchWhat>,
    /// Config file overriding the iCub3 defaults (headset, camera sizes, ...).
    #[arg(long, value_name = "FILE", global = true)]
    config: Option<PathBuf>,
    /// Timed GPU frames per compositor measurement (0 skips the GPU part).
    #[arg(long, default_value_t = 30, global = true)]
    frames: u32,
    /// Also write the table as JSON here.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
}

#[derive(Debug, Subcommand)]
enum BenchWhat {
    /// Only the compositor: full composite vs a bare full-screen blit, camera upload vs memcpy.
    Compositor,
}

pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    let config = super::load_config(args.config.as_deref())?;
    match args.what {
        Some(BenchWhat::Compositor) => {
            let gpu = Gpu::new()?;
            let report = bench_compositor(&gpu, &BenchParams::from_config(&config, args.frames))?;
            println!("{report}");
        }
        None => {
            eprintln!("running the saccade scenario twice, the controller and the compositor...");
            let table = gazexr::frontends::bench::run(&config, args.frames)?;
            println!("{table}");
            if let Some(path) = &args.json {
                super::prepare_output(path)?;
                let text =
                    serde_json::to_string_pretty(&table).context("cannot encode the table")?;
                std::fs::write(path, text + "\n")
                    .with_context(|| format!("cannot write {}", path.display()))?;
                println!("json: {}", path.display());
            }
        }
    }
    Ok(())
}
