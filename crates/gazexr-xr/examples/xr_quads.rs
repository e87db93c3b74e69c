//! Smallest proof that two quads reach an OpenXR runtime: clear-coloured
//! quads, left and right, head-locked 0.8 m ahead; exits after N frames.
//!
//! `cargo run --example xr_quads -- 50` (inside `.ci/monado.sh exec`).

use gazexr_xr::{self as xr, Eye, FrameInfo, HeadsetApp, Pose, QuadImage, QuadLayer, XrError};
use glam::{DQuat, DVec3};

struct Colours;

impl HeadsetApp for Colours {
    fn image_size_px(&self, _eye: Eye) -> (u32, u32) {
        (256, 192)
    }

    fn frame(&mut self, info: &FrameInfo) -> Result<[QuadLayer<'_>; 2], XrError> {
        let t = (info.frame_index % 40) as f64 / 40.0;
        let quad = |eye: Eye, x_m: f64, colour: [f64; 4]| QuadLayer {
            eye,
            headset_from_layer: Pose {
                rotation: DQuat::IDENTITY,
                translation_m: DVec3::new(x_m, 0.0, -0.8),
            },
            size_m: [0.4, 0.3],
            image: QuadImage::Clear(colour),
        };
        Ok([
            quad(Eye::Left, -0.034, [t, 0.2, 0.2, 1.0]),
            quad(Eye::Right, 0.034, [0.2, t, 0.2, 1.0]),
        ])
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let frames: u64 = std::env::args()
        .nth(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(50);
    let stop = xr::StopFlag::new();
    stop.install_signal_handler()?;
    let opts = xr::RunOptions {
        exit_after_frames: Some(frames),
        ..Default::default()
    };
    let summary = xr::run(&mut Colours, &opts, &stop)?;
    eprintln!("xr_quads: {summary:?}");
    Ok(())
}
