//! The video bench without the app: `cargo run --release -p gazexr-video
//! --example video_bench [-- key=value ...]`, keys `bitrate_bps`,
//! `fraction`, `radius_deg`, `layout` (inset, separable), `duration_s`, `intra_period`, `effort` (low,
//! medium, high), `photos` (comma-separated files or folders), and for the
//! link's rows `link_seconds`, `link_loss` (comma-separated fractions),
//! `link_keyframe_only_loss` (the same, rows with the viewer's repair off),
//! `link_intra_period`, `link_request_ms` (the keyframe request interval),
//! `link_spacing_ms` (the keyframe spacing between cameras),
//! `link_assembly_timeout_ms`, `link_rate_bps`, `link_queue_bytes` and
//! `link_pace_bps` (the sender's pace; 0: none; default 2.5× both
//! cameras' target, as `gazexr robot`), `link_parity` (`auto`, `off` or
//! the fragments each parity datagram covers).
//! `gazexr bench video` is the same run from the app.

use gazexr_core::FoveaLayout;
use gazexr_video::bench::{run_video_bench, VideoBenchConfig};
use gazexr_video::codec::EncoderEffort;
use gazexr_video::transport::ParityPolicy;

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
            "link_seconds" => config.link_seconds = value.parse()?,
            "link_loss" => {
                config.link.loss_fractions =
                    value.split(',').map(str::parse).collect::<Result<_, _>>()?
            }
            "link_keyframe_only_loss" => {
                config.link.keyframe_only_loss_fractions = value
                    .split(',')
                    .filter(|v| !v.is_empty())
                    .map(str::parse)
                    .collect::<Result<_, _>>()?
            }
            "link_intra_period" => config.link.intra_period_frames = Some(value.parse()?),
            "link_request_ms" => {
                config.link.receiver.keyframe_request_interval =
                    std::time::Duration::from_millis(value.parse()?)
            }
            "link_spacing_ms" => {
                config.link.sender.keyframe_spacing =
                    std::time::Duration::from_millis(value.parse()?)
            }
            "link_assembly_timeout_ms" => {
                config.link.receiver.reassembly.assembly_timeout_s = value.parse::<f64>()? / 1e3
            }
            "link_rate_bps" => config.link.path.rate_bits_s = Some(value.parse()?),
            "link_pace_bps" => config.link.pace_bits_s = Some(value.parse()?),
            "link_parity" => {
                config.link.sender.parity = match value {
                    "auto" => ParityPolicy::Auto,
                    "off" => ParityPolicy::Off,
                    n => ParityPolicy::Every(n.parse()?),
                }
            }
            "link_queue_bytes" => config.link.path.queue_bytes = value.parse()?,
            "intra_period" => config.intra_period_frames = value.parse()?,
            "effort" => {
                config.effort = match value {
                    "low" => EncoderEffort::Low,
                    "medium" => EncoderEffort::Medium,
                    "high" => EncoderEffort::High,
                    _ => return Err(format!("effort {value}: low, medium or high").into()),
                }
            }
            "layout" => config.layout = value.parse::<FoveaLayout>()?,
            "photos" => config.photos = value.split(',').map(Into::into).collect(),
            _ => return Err(format!("unknown key {key}").into()),
        }
    }
    let report = run_video_bench(&config)?;
    println!("{report}");
    Ok(())
}
