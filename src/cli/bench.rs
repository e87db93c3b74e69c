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
    /// The long link's video (DESIGN §11) on real photographs panned and zoomed as the
    /// eyes move, with sensor noise, two cameras of the config's size: bits per second
    /// for raw, MJPEG as YARP's carrier codes it, H.264 uniform and H.264 foveated; PSNR
    /// and SSIM in the fovea and the periphery; encode and decode time per frame.
    Video(VideoArgs),
}

#[derive(Debug, Args)]
struct VideoArgs {
    /// Photographs: files, or folders of .jpg/.png (default: Debian's
    /// lomiri-wallpapers-16.04, `apt-get install lomiri-wallpapers-16.04`).
    #[arg(long, value_name = "PATH", num_args = 1..)]
    photos: Vec<PathBuf>,
    /// H.264's target per camera, bits per second.
    #[arg(long, value_name = "BPS")]
    bitrate_bps: Option<u32>,
    /// The foveated image's coded size per axis, a fraction of the camera's.
    #[arg(long, value_name = "F")]
    fraction: Option<f64>,
    /// The fovea's radius, degrees of visual angle.
    #[arg(long, value_name = "DEG")]
    radius_deg: Option<f64>,
    /// How the fovea is coded in the foveated row the goals read and in the
    /// link's rows: `inset` (the whole image squeezed, the fovea's square
    /// beside it) or `separable` (one warp); the other gets a row too.
    /// Default: the config's `link.foveation`.
    #[arg(long, value_name = "LAYOUT", value_parser = str::parse::<gazexr_core::FoveaLayout>)]
    foveation: Option<gazexr_core::FoveaLayout>,
    /// Seconds of video per camera.
    #[arg(long, value_name = "S")]
    duration_s: Option<f64>,
    /// Seconds of the foveated stream sent live over the impaired link per
    /// loss rate (0 %, 1 %, 5 %), in real time (its images are held in
    /// memory, about 0.14 GB a second at 1024×768); 0: no link rows.
    #[arg(long, value_name = "S")]
    link_seconds: Option<f64>,
}

pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    let config = super::load_config(args.config.as_deref())?;
    match args.what {
        Some(BenchWhat::Video(v)) => {
            let mut bench = gazexr_video::bench::VideoBenchConfig::default();
            let camera = &config.cameras.left;
            bench.size_px = [camera.width_px, camera.height_px];
            bench.fx_px = camera.fx_px;
            if !v.photos.is_empty() {
                bench.photos = v.photos;
            }
            if let Some(b) = v.bitrate_bps {
                bench.h264_bitrate_bps = b;
            }
            if let Some(f) = v.fraction {
                bench.coded_fraction = f;
            }
            if let Some(r) = v.radius_deg {
                bench.fovea_radius_deg = r;
            }
            bench.layout = v.foveation.unwrap_or(config.link.foveation);
            if let Some(d) = v.duration_s {
                bench.duration_s = d;
            }
            if let Some(s) = v.link_seconds {
                bench.link_seconds = s;
            }
            let report = gazexr_video::bench::run_video_bench(&bench)?;
            println!("{report}");
        }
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
