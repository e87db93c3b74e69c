//! The video bench on a tiny run: every row is there, the raw bitrate is
//! the arithmetic one, the codecs code far below it, the foveated picture
//! is sharper in the fovea than a plain downscale of the same size, and
//! missing photographs name the package that installs them.

use gazexr_video::bench::{
    run_video_bench, BenchError, RowKind, VideoBenchConfig, DEFAULT_PHOTO_PACKAGE,
};
use image::{Rgb, RgbImage};

/// A "photograph" with detail at every scale, written to a folder.
fn photo_folder() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let img = RgbImage::from_fn(480, 360, |x, y| {
        let (xf, yf) = (x as f32, y as f32);
        let fine = ((x * 7 + y * 13) % 23) as f32 * 4.0;
        let r = 120.0 + 80.0 * (xf / 7.0).sin() * (yf / 11.0).cos() + fine * 0.3;
        let g = if (x / 12 + y / 9) % 2 == 0 {
            50.0 + fine
        } else {
            200.0 - fine
        };
        let b = 128.0 + 100.0 * ((xf * 0.7 + yf) / 5.0).sin();
        Rgb([
            r.clamp(0.0, 255.0) as u8,
            g as u8,
            b.clamp(0.0, 255.0) as u8,
        ])
    });
    img.save(dir.path().join("texture.png")).unwrap();
    dir
}

fn tiny(dir: &tempfile::TempDir) -> VideoBenchConfig {
    VideoBenchConfig {
        photos: vec![dir.path().to_path_buf()],
        size_px: [256, 192],
        fx_px: 300.0,
        duration_s: 0.4,
        seconds_per_photo: 1.0,
        stereo_offset_px: 3.0,
        h264_bitrate_bps: 300_000,
        quality_every_frames: 2,
        coded_fraction: 0.5,
        // The link's rows have their own test (tests/link_bench.rs).
        link_seconds: 0.0,
        ..VideoBenchConfig::default()
    }
}

#[test]
fn a_tiny_run_reports_every_row_and_the_fovea_is_sharper() {
    let dir = photo_folder();
    let report = run_video_bench(&tiny(&dir)).unwrap();
    assert_eq!(report.frames_per_camera, 12);
    // The inset layout: the base at half the camera's size and a strip of
    // 80 px for the fovea's 70 px square (26.2 px radius and 8 px feather
    // each side).
    assert_eq!(report.coded_size_px, [208, 96]);
    let raw = report.row(RowKind::Raw).unwrap();
    assert_eq!(raw.bitrate_bps, 2.0 * 256.0 * 192.0 * 24.0 * 30.0);
    for kind in [
        RowKind::MjpegYarp,
        RowKind::MjpegFullChroma,
        RowKind::H264Uniform,
        RowKind::H264Downscaled,
        RowKind::H264Foveated,
        RowKind::H264FoveatedOtherLayout,
    ] {
        let row = report.row(kind).unwrap();
        assert!(
            row.bitrate_bps > 0.0 && row.bitrate_bps < raw.bitrate_bps / 5.0,
            "{row:?}"
        );
        let (fovea, periphery) = (row.fovea.unwrap(), row.periphery.unwrap());
        assert!(
            fovea.psnr_db.is_finite() && periphery.psnr_db.is_finite(),
            "{row:?}"
        );
        assert!(row.encode.is_some() && row.decode.is_some(), "{row:?}");
    }
    let down = report.row(RowKind::H264Downscaled).unwrap();
    let d = down.fovea.unwrap();
    for kind in [RowKind::H264Foveated, RowKind::H264FoveatedOtherLayout] {
        let f = report.row(kind).unwrap().fovea.unwrap();
        assert!(
            f.psnr_db > d.psnr_db + 1.0,
            "{kind:?} {f:?} vs downscaled {d:?}"
        );
        assert!(f.ssim > d.ssim, "{kind:?} {f:?} vs downscaled {d:?}");
    }
    let text = report.to_string();
    assert!(
        text.contains("H.264 foveated inset 208×96")
            && text.contains("H.264 foveated separable 128×96")
            && text.contains("Goals"),
        "{text}"
    );
}

#[test]
fn missing_photographs_name_the_package() {
    let config = VideoBenchConfig {
        photos: vec!["/nonexistent/gazexr/photo.jpg".into()],
        ..VideoBenchConfig::default()
    };
    let err = run_video_bench(&config).unwrap_err();
    assert!(matches!(err, BenchError::PhotosMissing { .. }), "{err}");
    let text = err.to_string();
    assert!(
        text.contains("/nonexistent/gazexr/photo.jpg") && text.contains(DEFAULT_PHOTO_PACKAGE),
        "{text}"
    );
    let empty = tempfile::tempdir().unwrap();
    let err = run_video_bench(&VideoBenchConfig {
        photos: vec![empty.path().to_path_buf()],
        ..VideoBenchConfig::default()
    })
    .unwrap_err();
    assert!(matches!(err, BenchError::NoPhotosIn(_)), "{err}");
}
