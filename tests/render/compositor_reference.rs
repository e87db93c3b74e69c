//! Reference snapshots: small side-by-side eye views of the simulated head
//! compared with PNGs under `tests/reference/`, with a tolerance that
//! survives driver differences (rounding of filtering and edge pixels) but
//! catches a shifted, flipped or mis-sized quad. On failure the actual and
//! the difference images are written beside the test output and named in
//! the message. `GAZEXR_BLESS=1 cargo test --test render compositor_reference`
//! rewrites the references (look at them before committing).

use std::path::PathBuf;

use crate::support::*;
use image::{Rgba, RgbaImage};

use gazexr::frontends::snapshot::SimViewer;
use gazexr_core::JointAngles;
use gazexr_render::compositor::Layout;

/// A pixel differs when a channel is off by more than this...
const PIXEL_TOLERANCE: u8 = 40;
/// ...and an image differs when more than this share of its pixels do.
const MAX_BAD_FRACTION: f64 = 0.002;

/// The share of pixels that differ, or an error for different sizes.
fn bad_fraction(actual: &RgbaImage, reference: &RgbaImage) -> Result<f64, String> {
    if actual.dimensions() != reference.dimensions() {
        return Err(format!(
            "size {:?}, reference {:?}",
            actual.dimensions(),
            reference.dimensions()
        ));
    }
    let bad = actual
        .pixels()
        .zip(reference.pixels())
        .filter(|(a, r)| (0..3).any(|k| a[k].abs_diff(r[k]) > PIXEL_TOLERANCE))
        .count();
    Ok(bad as f64 / (actual.width() * actual.height()) as f64)
}

fn diff_image(actual: &RgbaImage, reference: &RgbaImage) -> RgbaImage {
    RgbaImage::from_fn(actual.width(), actual.height(), |x, y| {
        let (a, r) = (actual.get_pixel(x, y), reference.get_pixel(x, y));
        let d = (0..3).map(|k| a[k].abs_diff(r[k])).max().unwrap_or(0);
        if d > PIXEL_TOLERANCE {
            Rgba([255, 0, 255, 255])
        } else {
            let g = (d as u32 * 255 / PIXEL_TOLERANCE as u32 / 2) as u8;
            Rgba([g, g, g, 255])
        }
    })
}

fn reference_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/reference")
        .join(format!("{name}.png"))
}

fn check_against_reference(name: &str, actual: &RgbaImage) {
    let path = reference_path(name);
    if std::env::var_os("GAZEXR_BLESS").is_some() {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        actual.save(&path).unwrap();
        eprintln!("blessed {}", path.display());
        return;
    }
    let reference = image::open(&path)
        .unwrap_or_else(|e| panic!("cannot read reference {}: {e}", path.display()))
        .to_rgba8();
    let verdict = bad_fraction(actual, &reference);
    if !matches!(verdict, Ok(f) if f <= MAX_BAD_FRACTION) {
        let out = output_dir();
        let actual_path = out.join(format!("{name}-actual.png"));
        let diff_path = out.join(format!("{name}-diff.png"));
        actual.save(&actual_path).unwrap();
        if actual.dimensions() == reference.dimensions() {
            diff_image(actual, &reference).save(&diff_path).unwrap();
        }
        panic!(
            "{name}: differs from {} ({verdict:?} of pixels off by more than {PIXEL_TOLERANCE}; \
             allowed {MAX_BAD_FRACTION}); see {} and {}",
            path.display(),
            actual_path.display(),
            diff_path.display()
        );
    }
}

fn render(joints: &JointAngles) -> Option<RgbaImage> {
    let gpu = gpu_or_skip("reference snapshots")?;
    let mut viewer = SimViewer::with_gpu(&gpu, &small_config(), Layout::SideBySide, 2048).unwrap();
    viewer.render_still(joints).unwrap();
    Some(viewer.read_side_by_side().unwrap())
}

#[test]
fn snapshot_straight_ahead_matches_reference() {
    if let Some(img) = render(&JointAngles::new(0.0, 0.0, 0.0)) {
        check_against_reference("snapshot-0_0_0", &img);
    }
}

#[test]
fn snapshot_up_left_converged_matches_reference() {
    if let Some(img) = render(&JointAngles::new(12.0, -18.0, 6.0)) {
        check_against_reference("snapshot-12_-18_6", &img);
    }
}

/// The tolerance itself: small noise passes; a quad shifted by 2 px,
/// flipped, or 3% too large does not.
#[test]
fn tolerance_catches_shift_flip_and_size() {
    let Ok(reference) = image::open(reference_path("snapshot-12_-18_6")).map(|i| i.to_rgba8())
    else {
        panic!("reference snapshot-12_-18_6.png missing");
    };
    let (w, h) = reference.dimensions();
    let mut noisy = reference.clone();
    for (i, p) in noisy.pixels_mut().enumerate() {
        let n = ((i * 2654435761usize) >> 7) % 7;
        for k in 0..3 {
            p[k] = p[k].saturating_add(n as u8).saturating_sub(3);
        }
    }
    assert!(bad_fraction(&noisy, &reference).unwrap() <= MAX_BAD_FRACTION);
    let shifted = RgbaImage::from_fn(w, h, |x, y| *reference.get_pixel(x.saturating_sub(2), y));
    let flipped = image::imageops::flip_vertical(&reference);
    // The content scaled 3% about the image centre.
    let scaled = RgbaImage::from_fn(w, h, |x, y| {
        let s = |v: u32, n: u32| {
            ((v as f64 - n as f64 / 2.0) / 1.03 + n as f64 / 2.0).clamp(0.0, n as f64 - 1.0) as u32
        };
        *reference.get_pixel(s(x, w), s(y, h))
    });
    for (what, img) in [
        ("shifted 2 px", &shifted),
        ("flipped", &flipped),
        ("scaled 3%", &scaled),
    ] {
        let f = bad_fraction(img, &reference).unwrap();
        eprintln!("{what}: {f:.4} of pixels differ");
        assert!(f > MAX_BAD_FRACTION, "{what}: only {f} of pixels differ");
    }
}
