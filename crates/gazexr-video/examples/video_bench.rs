//! The video bench without the app: `cargo run --release -p gazexr-video
//! --example video_bench [-- key=value ...]`, keys `bitrate_bps`,
//! `fraction`, `radius_deg`, `duration_s`, `effort` (low, medium, high),
//! `photos` (comma-separated files or folders). `gazexr bench video` is the
//! same run from the app.

use gazexr_video::bench::{run_video_bench, VideoBenchConfig};
use gazexr_video::codec::EncoderEffort;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info")).init();
    let mut config = VideoBenchConfig::default();
    for arg in std::env::args().skip(1) {
        let (key, value) = arg
            .split_once('=')
            .ok_or(format!("{arg}: want key=value"))?;
        match key {
            "bitrate_bps" => config.h264_bitrate_bps = value.parse()?,
            "fraction" => config.coded_fraction = value.parse()?,
            "radius_deg" => config.fovea_radius_deg = value.parse()?,
            "duration_s" => config.duration_s = value.parse()?,
            "intra_period" => config.intra_period_frames = value.parse()?,
            "effort" => {
                config.effort = match value {
                    "low" => EncoderEffort::Low,
                    "medium" => EncoderEffort::Medium,
                    "high" => EncoderEffort::High,
                    _ => return Err(format!("effort {value}: low, medium or high").into()),
                }
            }
            "photos" => config.photos = value.split(',').map(Into::into).collect(),
            _ => return Err(format!("unknown key {key}").into()),
        }
    }
    let report = run_video_bench(&config)?;
    println!("{report}");
    Ok(())
}
