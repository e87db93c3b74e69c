//! Shared helpers of the compositor tests: the GPU (or an honest skip),
//! small test configs, independent projection math and image probes.

use glam::{DVec2, DVec3};
use image::RgbaImage;

use gazexr::config::Config;
use gazexr_render::compositor::View;
use gazexr_render::gpu::Gpu;
use gazexr_test_support::require;

/// The GPU, or `None` with a printed skip. In CI (env `CI` set) a missing
/// adapter fails the test instead: a skipped GPU test is a failed one there.
pub fn gpu_or_skip(test: &str) -> Option<Gpu> {
    require(
        test,
        Gpu::new().map_err(|e| format!("no GPU adapter: {}", gazexr_sync::error_chain(&e))),
    )
}

/// The iCub3 defaults scaled down for fast software rendering: 320×360
/// views (same FOV), 256×192 cameras (focal lengths scaled with them).
pub fn small_config() -> Config {
    let mut c = Config::default();
    c.headset.width_px = 320;
    c.headset.height_px = 360;
    for cam in [&mut c.cameras.left, &mut c.cameras.right] {
        let s = 256.0 / cam.width_px as f64;
        cam.width_px = 256;
        cam.height_px = 192;
        cam.fx_px *= s;
        cam.fy_px *= s;
    }
    c
}

/// Independent pinhole math of an OpenXR view (no rotation): the pixel
/// where a headset point is seen, from the tangents of the four angles.
pub fn view_pixel(view: &View, p: DVec3) -> DVec2 {
    let q = p - view.headset_from_view.translation;
    let (tx, ty) = (q.x / -q.z, q.y / -q.z);
    let (l, r) = (view.fov.left_rad.tan(), view.fov.right_rad.tan());
    let (u, d) = (view.fov.up_rad.tan(), view.fov.down_rad.tan());
    DVec2::new(
        (tx - l) / (r - l) * view.width_px as f64,
        (u - ty) / (u - d) * view.height_px as f64,
    )
}

/// The headset direction through a view pixel, by the same tangent math.
pub fn view_ray(view: &View, pixel: DVec2) -> DVec3 {
    let (l, r) = (view.fov.left_rad.tan(), view.fov.right_rad.tan());
    let (u, d) = (view.fov.up_rad.tan(), view.fov.down_rad.tan());
    DVec3::new(
        l + pixel.x / view.width_px as f64 * (r - l),
        u - pixel.y / view.height_px as f64 * (u - d),
        -1.0,
    )
}

/// sRGB byte of a linear value.
pub fn srgb_byte(linear: f64) -> u8 {
    let s = if linear <= 0.0031308 {
        12.92 * linear
    } else {
        1.055 * linear.powf(1.0 / 2.4) - 0.055
    };
    (s * 255.0).round().clamp(0.0, 255.0) as u8
}

pub fn close(a: [u8; 3], b: [u8; 3], tol: u8) -> bool {
    (0..3).all(|k| a[k].abs_diff(b[k]) <= tol)
}

pub fn rgb(img: &RgbaImage, x: u32, y: u32) -> [u8; 3] {
    let p = img.get_pixel(x, y).0;
    [p[0], p[1], p[2]]
}

/// Centroid (pixel-centre coordinates) and count of the pixels within
/// `tol` of `color` per channel.
pub fn centroid_of(img: &RgbaImage, color: [u8; 3], tol: u8) -> Option<(DVec2, usize)> {
    let (mut sum, mut n) = (DVec2::ZERO, 0usize);
    for (x, y, p) in img.enumerate_pixels() {
        if close([p[0], p[1], p[2]], color, tol) {
            sum += DVec2::new(x as f64 + 0.5, y as f64 + 0.5);
            n += 1;
        }
    }
    (n > 0).then(|| (sum / n as f64, n))
}

/// A small deterministic generator for reproducible random tests.
pub struct Lcg(pub u64);

impl Lcg {
    pub fn next_f64(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Where failed image tests leave their actual and difference images.
pub fn output_dir() -> std::path::PathBuf {
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("compositor-tests");
    let _ = std::fs::create_dir_all(&dir);
    dir
}
