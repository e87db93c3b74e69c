//! Picture quality inside and outside the fovea: PSNR over RGB and SSIM
//! over luma (Wang et al. 2004: an 11×11 Gaussian window of σ = 1.5,
//! `C1 = (0.01·255)²`, `C2 = (0.03·255)²`), each averaged over a region's
//! pixels. The regions are the fovea's disc and the rest of the image.

use image::RgbImage;

const C1: f32 = (0.01 * 255.0) * (0.01 * 255.0);
const C2: f32 = (0.03 * 255.0) * (0.03 * 255.0);
const WINDOW_RADIUS: usize = 5;
const WINDOW_SIGMA: f32 = 1.5;

/// Squared error sum and pixel count of one region, and its SSIM sum.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RegionSums {
    pub squared_error: f64,
    pub samples: u64,
    pub ssim: f64,
    pub pixels: u64,
}

impl RegionSums {
    /// PSNR in dB over these samples (∞ when identical, NaN when empty).
    pub fn psnr_db(&self) -> f64 {
        if self.samples == 0 {
            return f64::NAN;
        }
        let mse = self.squared_error / self.samples as f64;
        10.0 * (255.0 * 255.0 / mse).log10()
    }

    pub fn mean_ssim(&self) -> f64 {
        if self.pixels == 0 {
            return f64::NAN;
        }
        self.ssim / self.pixels as f64
    }
}

/// A region's membership per pixel, row-major.
pub type Mask = [bool];

/// The disc of `radius_px` around `centre_px` (pixel centres inside it).
pub fn disc_mask(size_px: [u32; 2], centre_px: [f64; 2], radius_px: f64) -> Vec<bool> {
    let [w, h] = size_px;
    let r2 = radius_px * radius_px;
    (0..h)
        .flat_map(|y| {
            (0..w).map(move |x| {
                let dx = x as f64 + 0.5 - centre_px[0];
                let dy = y as f64 + 0.5 - centre_px[1];
                dx * dx + dy * dy <= r2
            })
        })
        .collect()
}

/// BT.601 luma, as both JPEG and the H.264 path code it.
fn luma(image: &RgbImage) -> Vec<f32> {
    image
        .as_raw()
        .chunks_exact(3)
        .map(|p| 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32)
        .collect()
}

fn gaussian_window() -> [f32; 2 * WINDOW_RADIUS + 1] {
    let mut w = [0f32; 2 * WINDOW_RADIUS + 1];
    for (k, v) in w.iter_mut().enumerate() {
        let d = k as f32 - WINDOW_RADIUS as f32;
        *v = (-d * d / (2.0 * WINDOW_SIGMA * WINDOW_SIGMA)).exp();
    }
    let total: f32 = w.iter().sum();
    w.map(|v| v / total)
}

/// The separable Gaussian blur of `plane` (edges clamped).
fn blur(plane: &[f32], w: usize, h: usize, window: &[f32]) -> Vec<f32> {
    let r = WINDOW_RADIUS as isize;
    let mut across = vec![0f32; w * h];
    for y in 0..h {
        let row = &plane[y * w..(y + 1) * w];
        for x in 0..w {
            let mut acc = 0.0;
            for (k, wk) in window.iter().enumerate() {
                let xi = (x as isize + k as isize - r).clamp(0, w as isize - 1) as usize;
                acc += wk * row[xi];
            }
            across[y * w + x] = acc;
        }
    }
    let mut out = vec![0f32; w * h];
    for (k, wk) in window.iter().enumerate() {
        for y in 0..h {
            let yi = (y as isize + k as isize - r).clamp(0, h as isize - 1) as usize;
            let src = &across[yi * w..(yi + 1) * w];
            let dst = &mut out[y * w..(y + 1) * w];
            for (d, s) in dst.iter_mut().zip(src) {
                *d += wk * s;
            }
        }
    }
    out
}

/// The per-pixel SSIM map of two images' luma.
pub fn ssim_map(reference: &RgbImage, test: &RgbImage) -> Vec<f32> {
    let (w, h) = (reference.width() as usize, reference.height() as usize);
    let window = gaussian_window();
    let x = luma(reference);
    let y = luma(test);
    let product = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(p, q)| p * q).collect::<Vec<_>>();
    let mu_x = blur(&x, w, h, &window);
    let mu_y = blur(&y, w, h, &window);
    let xx = blur(&product(&x, &x), w, h, &window);
    let yy = blur(&product(&y, &y), w, h, &window);
    let xy = blur(&product(&x, &y), w, h, &window);
    (0..w * h)
        .map(|i| {
            let (mx, my) = (mu_x[i], mu_y[i]);
            let vx = xx[i] - mx * mx;
            let vy = yy[i] - my * my;
            let cxy = xy[i] - mx * my;
            ((2.0 * mx * my + C1) * (2.0 * cxy + C2)) / ((mx * mx + my * my + C1) * (vx + vy + C2))
        })
        .collect()
}

/// PSNR and SSIM sums of `test` against `reference` over each of `masks`
/// (and `!masks[0]` is not implied: pass every region wanted).
pub fn region_sums(reference: &RgbImage, test: &RgbImage, masks: &[&Mask]) -> Vec<RegionSums> {
    let ssim = ssim_map(reference, test);
    let mut sums = vec![RegionSums::default(); masks.len()];
    for (i, (p, q)) in reference
        .as_raw()
        .chunks_exact(3)
        .zip(test.as_raw().chunks_exact(3))
        .enumerate()
    {
        let se: f64 = p
            .iter()
            .zip(q)
            .map(|(a, b)| (*a as f64 - *b as f64).powi(2))
            .sum();
        for (mask, sum) in masks.iter().zip(sums.iter_mut()) {
            if mask[i] {
                sum.squared_error += se;
                sum.samples += 3;
                sum.ssim += ssim[i] as f64;
                sum.pixels += 1;
            }
        }
    }
    sums
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat(w: u32, h: u32, v: u8) -> RgbImage {
        RgbImage::from_pixel(w, h, image::Rgb([v, v, v]))
    }

    /// Two flat images: no variance, so SSIM is the luminance term alone,
    /// `(2ab + C1)/(a² + b² + C1)`, and the MSE the squared difference.
    #[test]
    fn flat_images_match_the_closed_forms() {
        let (a, b) = (100.0f64, 110.0f64);
        let sums = region_sums(
            &flat(32, 24, 100),
            &flat(32, 24, 110),
            &[&vec![true; 32 * 24]],
        );
        let c1 = (0.01f64 * 255.0).powi(2);
        let expected = (2.0 * a * b + c1) / (a * a + b * b + c1);
        assert!(
            (sums[0].mean_ssim() - expected).abs() < 1e-4,
            "{}",
            sums[0].mean_ssim()
        );
        let psnr = 10.0 * (255.0f64 * 255.0 / 100.0).log10();
        assert!((sums[0].psnr_db() - psnr).abs() < 1e-9);
    }

    #[test]
    fn identical_images_score_one_and_regions_split_the_pixels() {
        let img = RgbImage::from_fn(40, 30, |x, y| image::Rgb([(x * 6) as u8, (y * 8) as u8, 7]));
        let inside = disc_mask([40, 30], [20.0, 15.0], 6.0);
        let outside: Vec<bool> = inside.iter().map(|m| !m).collect();
        let sums = region_sums(&img, &img, &[&inside, &outside]);
        assert_eq!(sums[0].pixels + sums[1].pixels, 1200);
        // π·6² ≈ 113 pixel centres.
        assert!((100..=125).contains(&sums[0].pixels), "{}", sums[0].pixels);
        for s in &sums {
            assert!((s.mean_ssim() - 1.0).abs() < 1e-5);
            assert!(s.psnr_db().is_infinite());
        }
    }

    #[test]
    fn noise_lowers_ssim_where_it_is() {
        let img = RgbImage::from_fn(64, 64, |x, y| {
            image::Rgb([((x * 4) ^ (y * 4)) as u8, 90, 90])
        });
        let mut noisy = img.clone();
        for (k, p) in noisy.pixels_mut().enumerate() {
            if k % 64 < 32 {
                p.0[0] = p.0[0].wrapping_add(((k * 37) % 41) as u8);
            }
        }
        let left: Vec<bool> = (0..64 * 64).map(|k| k % 64 < 24).collect();
        let right: Vec<bool> = (0..64 * 64).map(|k| k % 64 >= 40).collect();
        let sums = region_sums(&img, &noisy, &[&left, &right]);
        assert!(sums[0].mean_ssim() < 0.9, "{}", sums[0].mean_ssim());
        assert!(sums[1].mean_ssim() > 0.999, "{}", sums[1].mean_ssim());
    }
}
