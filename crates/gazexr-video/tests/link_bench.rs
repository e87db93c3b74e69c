//! The video bench's transport part on a tiny synthetic sequence (2 s of
//! both cameras, coded live) at 5 % loss through the impairment proxy,
//! with repair and without: the picture keeps updating after losses, by
//! repairs, or by the viewer's keyframe requests reaching the robot's
//! encoders (nothing else makes a keyframe here: no intra period, no scene
//! cut). Counts, not speed.

use gazexr_core::{Fovea, FoveaLayout};
use gazexr_video::bench::link::{run_link_bench, LinkBenchConfig, LinkFrame, LinkSettings};
use gazexr_video::codec::EncoderSettings;
use gazexr_video::transport::{ParityPolicy, SenderConfig};
use glam::DVec2;
use image::{Rgb, RgbImage};

const SIZE_PX: [u32; 2] = [256, 192];
const FRAMES: u32 = 60;

/// A textured view panning right a pixel a frame, with noise (so every
/// frame costs bits), the right camera a few pixels over.
fn frames() -> Vec<LinkFrame> {
    let mut noise: u32 = 1;
    let mut next_noise = move || {
        noise = noise.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        (noise >> 24) as f32 / 255.0 * 12.0 - 6.0
    };
    let mut image = |k: u32, offset: u32| {
        RgbImage::from_fn(SIZE_PX[0], SIZE_PX[1], |x, y| {
            let (u, v) = ((x + k + offset) as f32, y as f32);
            let mut level = |base: f32| (base + next_noise()).clamp(0.0, 255.0) as u8;
            Rgb([
                level(128.0 + 90.0 * (u / 9.0).sin() * (v / 13.0).cos()),
                level(if ((x + k + offset) / 16 + y / 12).is_multiple_of(2) {
                    60.0
                } else {
                    190.0
                }),
                level(128.0 + 80.0 * ((u + v) / 7.0).sin()),
            ])
        })
    };
    let fovea = Fovea {
        centre_px: DVec2::new(128.0, 96.0),
        radius_px: 24.0,
    };
    (0..FRAMES)
        .map(|k| LinkFrame {
            images: [image(k, 0), image(k, 4)],
            fovea: [fovea; 2],
            cut: false,
        })
        .collect()
}

#[test]
fn at_5_percent_loss_the_picture_keeps_updating_by_repairs_or_keyframes() {
    let config = LinkBenchConfig {
        settings: LinkSettings {
            loss_fractions: vec![0.05],
            keyframe_only_loss_fractions: vec![0.05],
            // Repair against keyframes alone: parity (its own tests in
            // transport/tests.rs) would rebuild most losses before either.
            sender: SenderConfig {
                parity: ParityPolicy::Off,
                ..SenderConfig::default()
            },
            ..LinkSettings::default()
        },
        encoder: EncoderSettings {
            // About 2.5 kB a frame: 3 datagrams, so that 5 % loses frames.
            target_bitrate_bps: 600_000,
            intra_period_frames: 0,
            ..EncoderSettings::default()
        },
        layout: FoveaLayout::Inset,
        coded_fraction: 0.5,
        frame_rate_hz: 30.0,
        seed: 5,
    };
    let rows = run_link_bench(&frames(), &config).expect("the link runs");
    assert_eq!(rows.len(), 2);
    for row in &rows {
        eprintln!("{row:?}");
        assert_eq!(row.loss_fraction, 0.05);
        assert!(row.datagrams_lost > 0, "the path lost datagrams");
        // Nothing queues beyond its bound.
        assert!(row.peak_frames_in_assembly <= row.assembly_limit);
        assert!(row.peak_queue_bytes <= row.queue_limit_bytes);
        let latency = row.latency.expect("frames were shown");
        assert!(latency.p50_ms > 0.0 && latency.p50_ms <= latency.max_ms);
        assert!(row.wire_bitrate_bps > 0.0);
    }
    let (repaired, row) = (&rows[0], &rows[1]);
    assert!(repaired.repair && !row.repair);
    // Paced at 2.5 times the cameras' target, well under the 8 Mbit/s cap:
    // the path's queue never overflows.
    assert!(repaired.pace_bits_s.is_some());
    assert_eq!(repaired.queue_drops, 0, "{repaired:?}");
    assert!(repaired.fragments_resent > 0, "{repaired:?}");
    assert!(repaired.frames_repaired > 0, "{repaired:?}");
    for (i, c) in repaired.cameras.iter().enumerate() {
        // A repair comes back within the frame: nearly every frame is
        // shown, without a keyframe after the first.
        assert!(c.shown * 10 >= c.captured * 8, "camera {i}: {c:?}");
        assert!(c.keyframes_sent <= 2, "camera {i}: {c:?}");
    }
    assert!(
        row.keyframe_requests_heard > 0,
        "requests reached the robot"
    );
    for (i, c) in row.cameras.iter().enumerate() {
        assert_eq!(c.captured, u64::from(FRAMES), "camera {i}");
        assert!(c.lost > 0, "camera {i} lost frames: {c:?}");
        // Each loss holds the picture until a keyframe: the frames shown
        // after the first one came from keyframes the viewer asked for.
        assert!(c.keyframes_requested_of_encoder >= 1, "camera {i}: {c:?}");
        assert!(c.keyframes_sent >= 2, "camera {i}: {c:?}");
        assert!(c.shown_after_first_loss >= 5, "camera {i}: {c:?}");
        // The picture keeps updating: well over a quarter of the frames
        // (each loss costs a few frames until the keyframe is in).
        assert!(c.shown * 4 >= c.captured, "camera {i}: {c:?}");
    }
}
