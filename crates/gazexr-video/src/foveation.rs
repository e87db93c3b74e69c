//! The foveation warp on images (DESIGN §11), the CPU's part of it: the
//! robot side resamples each camera image into the smaller coded image
//! ([`warp_rgb`]), and [`unwarp_rgb`] undoes it as the viewer's shader does,
//! with the same f32 arithmetic ([`WarpShaderParams::coded_uv_from_source_uv`])
//! and the same bilinear, clamp-to-edge sampling, so the bench's figures
//! are what the operator sees and the GPU has a reference to be tested
//! against. The math of the warp lives in `gazexr_core::fovea`; nothing
//! here touches a codec, a socket or a clock.

use gazexr_core::fovea::AxisWarp;
use gazexr_core::{FoveaWarp, WarpShaderParams};
use image::RgbImage;

/// The coded image's share of the camera's, per axis: 1024×768 codes as
/// 416×304. Tuned with the video bench (`examples/video_bench`, 4 photos,
/// 6 s): at 1.8 Mbit/s per camera it holds foveal PSNR at MJPEG's
/// (+0.17 dB) where 0.5 (512×384) falls 0.56 dB short; the periphery
/// pays (27 dB against 28.5).
pub const DEFAULT_CODED_FRACTION: f64 = 0.4;

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum FoveationError {
    #[error("the camera image is {got:?} px but the warp is for {want:?} px")]
    SizeMismatch { got: [u32; 2], want: [u32; 2] },
}

/// One output pixel's source taps along an axis: the first source index
/// and the range of its normalised weights in [`AxisTaps::weights`].
#[derive(Debug, Clone, Copy)]
struct Tap {
    first: usize,
    weights: (usize, usize),
}

/// The filter of one axis: for each coded pixel, a tent over the source
/// pixels around where it lands, as wide as one coded pixel is in the
/// source (never under one source pixel), so the squeezed periphery is
/// averaged rather than aliased. In the fovea (density 1, whole-pixel
/// shift) the tent lands on a pixel centre and copies it.
#[derive(Debug, Clone)]
struct AxisTaps {
    taps: Vec<Tap>,
    weights: Vec<f32>,
}

impl AxisTaps {
    fn new(axis: &AxisWarp, coded_len: usize, source_len: usize) -> Self {
        let mut taps = Vec::with_capacity(coded_len);
        let mut weights = Vec::with_capacity(coded_len * 4);
        let last = source_len.saturating_sub(1) as f64;
        for j in 0..coded_len {
            let s = axis.source_from_coded(j as f64 + 0.5);
            let half = (1.0 / axis.density_at_source(s)).max(1.0);
            // Source pixel i (centre i + 0.5) within the tent's support.
            let lo = (s - half - 0.5).ceil().clamp(0.0, last) as usize;
            let hi = (s + half - 0.5).floor().clamp(0.0, last) as usize;
            let mut tent: Vec<f64> = (lo..=hi)
                .map(|i| (1.0 - ((i as f64 + 0.5) - s).abs() / half).max(0.0))
                .collect();
            // Zero weights at the ends cost time and add nothing.
            let skip = tent.iter().take_while(|w| **w <= 1e-9).count();
            let lo = lo + skip.min(tent.len().saturating_sub(1));
            tent.drain(..skip.min(tent.len().saturating_sub(1)));
            while tent.len() > 1 && tent.last().is_some_and(|w| *w <= 1e-9) {
                tent.pop();
            }
            let total: f64 = tent.iter().sum();
            if total <= 0.0 {
                // Beyond the image's ends: its edge pixel.
                tent = vec![1.0];
            }
            let total = total.max(f64::MIN_POSITIVE);
            let start = weights.len();
            weights.extend(tent.iter().map(|w| {
                if tent.len() == 1 {
                    1.0
                } else {
                    (w / total) as f32
                }
            }));
            taps.push(Tap {
                first: lo,
                weights: (start, weights.len()),
            });
        }
        Self { taps, weights }
    }

    fn of(&self, j: usize) -> (usize, &[f32]) {
        let tap = self.taps[j];
        (tap.first, &self.weights[tap.weights.0..tap.weights.1])
    }
}

/// The grey of the inset layout's unused strip: flat, so it costs the
/// codec (almost) nothing.
const UNUSED_LEVEL: u8 = 128;

/// The coded image of `source` under `warp`: `warp.coded_size_px()`, each
/// coded pixel of the separable part (the base, in the inset layout) the
/// tent-filtered source around `source_from_coded` of its centre
/// (separable: rows first, then columns); the inset's crop copied beside
/// it, the rest of its strip flat grey.
pub fn warp_rgb(source: &RgbImage, warp: &FoveaWarp) -> Result<RgbImage, FoveationError> {
    let want = warp.source_size_px();
    let got = [source.width(), source.height()];
    if got != want {
        return Err(FoveationError::SizeMismatch { got, want });
    }
    let base = warp_separable(source, warp);
    let Some(inset) = &warp.inset else {
        return Ok(base);
    };
    let [cw, ch] = inset.coded_size_px;
    let mut coded = RgbImage::from_pixel(cw, ch, image::Rgb([UNUSED_LEVEL; 3]));
    image::imageops::replace(&mut coded, &base, 0, 0);
    let [x0, y0] = inset.crop_source_px;
    let side = inset.crop_side_px;
    let crop = image::imageops::crop_imm(source, x0, y0, side, side);
    let [cx, cy] = inset.crop_coded_px.map(i64::from);
    image::imageops::replace(&mut coded, &*crop, cx, cy);
    Ok(coded)
}

/// The separable warp's image (the base's, in the inset layout).
fn warp_separable(source: &RgbImage, warp: &FoveaWarp) -> RgbImage {
    let [sw, sh] = [source.width() as usize, source.height() as usize];
    let [cw, ch] = warp.base_size_px().map(|c| c as usize);
    let across = AxisTaps::new(&warp.x, cw, sw);
    let down = AxisTaps::new(&warp.y, ch, sh);
    let src = source.as_raw();

    // Rows first: every source row squeezed to the coded width.
    let mut rows = vec![0f32; sh * cw * 3];
    for (y, out) in rows.chunks_exact_mut(cw * 3).enumerate() {
        let line = &src[y * sw * 3..(y + 1) * sw * 3];
        for (x, px) in out.chunks_exact_mut(3).enumerate() {
            let (first, weights) = across.of(x);
            let taps = &line[first * 3..(first + weights.len()) * 3];
            let mut acc = [0f32; 3];
            for (w, p) in weights.iter().zip(taps.chunks_exact(3)) {
                acc[0] += w * p[0] as f32;
                acc[1] += w * p[1] as f32;
                acc[2] += w * p[2] as f32;
            }
            px.copy_from_slice(&acc);
        }
    }

    // Then columns: the coded rows from those.
    let mut coded = vec![0u8; cw * ch * 3];
    let mut acc = vec![0f32; cw * 3];
    for (y, out) in coded.chunks_exact_mut(cw * 3).enumerate() {
        let (first, weights) = down.of(y);
        acc.fill(0.0);
        for (k, w) in weights.iter().enumerate() {
            let row = &rows[(first + k) * cw * 3..(first + k + 1) * cw * 3];
            for (a, r) in acc.iter_mut().zip(row) {
                *a += w * r;
            }
        }
        for (o, a) in out.iter_mut().zip(&acc) {
            *o = to_u8(*a);
        }
    }
    // The sizes come from the warp and the buffer is exactly that long.
    RgbImage::from_raw(cw as u32, ch as u32, coded).unwrap_or_default()
}

/// The nearest 8-bit level (a unorm texel's rounding), without a libm
/// call per sample: `as` saturates, and `+ 0.5` rounds the non-negative.
pub(crate) fn to_u8(v: f32) -> u8 {
    (v.max(0.0) + 0.5) as u8
}

/// One coordinate of a bilinear, clamp-to-edge sample, as a GPU takes it:
/// the two texels (centres at `(j + 0.5)/len`) and the second's weight.
fn texels(v: f32, len: usize) -> (usize, usize, f32) {
    let last = len.saturating_sub(1) as i64;
    let t = v * len as f32 - 0.5;
    let j = t.floor();
    let frac = t - j;
    let j0 = (j as i64).clamp(0, last) as usize;
    let j1 = (j as i64 + 1).clamp(0, last) as usize;
    (j0, j1, frac)
}

/// One axis (0: x, 1: y) of the shader's bilinear sampling of the base:
/// for each output (source) pixel, the two coded texels and the second's
/// weight.
fn bilinear_axis(
    params: &WarpShaderParams,
    axis: usize,
    out_len: usize,
    coded_len: usize,
) -> Vec<(usize, usize, f32)> {
    (0..out_len)
        .map(|i| {
            let u = (i as f32 + 0.5) / out_len as f32;
            // Each axis of the base's coordinate depends on its own only.
            let v = params.coded_uv_from_source_uv([u, u])[axis];
            texels(v, coded_len)
        })
        .collect()
}

/// A bilinear, clamp-to-edge sample of `coded` at `uv`, blended in the
/// order `unwarp_rgb`'s separable pass blends (across, then down).
fn bilinear(coded: &RgbImage, uv: [f32; 2]) -> [f32; 3] {
    let (x0, x1, fx) = texels(uv[0], coded.width() as usize);
    let (y0, y1, fy) = texels(uv[1], coded.height() as usize);
    let at = |x: usize, y: usize| coded.get_pixel(x as u32, y as u32).0;
    let row = |y: usize| -> [f32; 3] {
        let (a, b) = (at(x0, y), at(x1, y));
        std::array::from_fn(|k| a[k] as f32 * (1.0 - fx) + b[k] as f32 * fx)
    };
    let (top, bottom) = (row(y0), row(y1));
    std::array::from_fn(|k| top[k] * (1.0 - fy) + bottom[k] * fy)
}

/// The viewer's unwarp of a decoded `coded` image back to `source_size_px`,
/// computed as the compositor's shader does: each source pixel's texture
/// coordinate through [`WarpShaderParams::coded_uv_from_source_uv`], then a
/// bilinear, clamp-to-edge sample of the coded image. One difference: the
/// compositor's sRGB textures blend in linear light, this blends the
/// encoded bytes (the same where a sample lands on a texel, as in the
/// fovea; within a level or two elsewhere on smooth content). The inset
/// layout's crop is sampled and blended in where its weight is not 0.
pub fn unwarp_rgb(
    coded: &RgbImage,
    params: &WarpShaderParams,
    source_size_px: [u32; 2],
) -> RgbImage {
    let [w, h] = source_size_px.map(|s| s as usize);
    let [cw, ch] = [coded.width() as usize, coded.height() as usize];
    if cw == 0 || ch == 0 {
        return RgbImage::new(source_size_px[0], source_size_px[1]);
    }
    let mut out = unwarp_base(coded, params, [w, h]);
    if params.has_crop() {
        blend_crop(coded, params, &mut out);
    }
    out
}

/// The crop's samples blended into `out` where their weight is not 0:
/// within the outer radius of the fovea's centre.
fn blend_crop(coded: &RgbImage, params: &WarpShaderParams, out: &mut RgbImage) {
    let [w, h] = [out.width(), out.height()];
    let [_, _, cx, cy] = params.inset[1];
    let outer = params.inset[2][1];
    let span = |c: f32, len: u32| {
        let lo = (c - outer - 1.0).floor().clamp(0.0, len as f32) as u32;
        let hi = (c + outer + 1.0).ceil().clamp(0.0, len as f32) as u32;
        lo..hi
    };
    for y in span(cy, h) {
        for x in span(cx, w) {
            let uv = [(x as f32 + 0.5) / w as f32, (y as f32 + 0.5) / h as f32];
            let sample = params.coded_sample(uv);
            if sample.crop_weight <= 0.0 {
                continue;
            }
            let base = bilinear(coded, sample.base_uv);
            let crop = bilinear(coded, sample.crop_uv);
            let t = sample.crop_weight;
            // WGSL's mix: a·(1 − t) + b·t.
            let px = std::array::from_fn(|k| to_u8(base[k] * (1.0 - t) + crop[k] * t));
            out.put_pixel(x, y, image::Rgb(px));
        }
    }
}

/// The separable part of the unwarp: every pixel from the base.
fn unwarp_base(coded: &RgbImage, params: &WarpShaderParams, [w, h]: [usize; 2]) -> RgbImage {
    let [cw, ch] = [coded.width() as usize, coded.height() as usize];
    let across = bilinear_axis(params, 0, w, cw);
    let down = bilinear_axis(params, 1, h, ch);
    let src = coded.as_raw();
    // Each coded row interpolated across first (the same products a GPU's
    // bilinear filter forms), then two such rows blended per output row.
    let mut across_rows = vec![0f32; ch * w * 3];
    for (r, line) in across_rows.chunks_exact_mut(w * 3).enumerate() {
        let row = &src[r * cw * 3..(r + 1) * cw * 3];
        for (px, &(c0, c1, fx)) in line.chunks_exact_mut(3).zip(&across) {
            for k in 0..3 {
                px[k] = row[c0 * 3 + k] as f32 * (1.0 - fx) + row[c1 * 3 + k] as f32 * fx;
            }
        }
    }
    let mut out = vec![0u8; w * h * 3];
    for (line, &(r0, r1, fy)) in out.chunks_exact_mut(w * 3).zip(&down) {
        let top = &across_rows[r0 * w * 3..(r0 + 1) * w * 3];
        let bottom = &across_rows[r1 * w * 3..(r1 + 1) * w * 3];
        for ((o, t), b) in line.iter_mut().zip(top).zip(bottom) {
            *o = to_u8(t * (1.0 - fy) + b * fy);
        }
    }
    RgbImage::from_raw(w as u32, h as u32, out).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gradient(w: u32, h: u32) -> RgbImage {
        RgbImage::from_fn(w, h, |x, y| {
            image::Rgb([
                (x % 256) as u8,
                (y % 256) as u8,
                ((x * 7 + y * 3) % 256) as u8,
            ])
        })
    }

    #[test]
    fn the_identity_copies_both_ways() {
        let img = gradient(64, 48);
        let warp = FoveaWarp::identity([64, 48]);
        assert_eq!(warp_rgb(&img, &warp).unwrap(), img);
        assert_eq!(unwarp_rgb(&img, &WarpShaderParams::IDENTITY, [64, 48]), img);
    }

    /// Warped and unwarped, the fovea's pixels come back exactly.
    #[test]
    fn the_fovea_survives_warp_and_unwarp_exactly() {
        let img = gradient(256, 192);
        let warp = FoveaWarp::new([256, 192], [128, 96], [101.3, 77.7], 20.0);
        let coded = warp_rgb(&img, &warp).unwrap();
        assert_eq!(coded.dimensions(), (128, 96));
        let back = unwarp_rgb(&coded, &warp.shader_params(), [256, 192]);
        for y in 60..95 {
            for x in 83..119 {
                assert_eq!(back.get_pixel(x, y), img.get_pixel(x, y), "at {x},{y}");
            }
        }
    }

    /// The inset layout: the base is the uniform squeeze whatever the
    /// fovea, the crop an exact copy beside it, the strip's rest flat; and
    /// unwarped, the fovea's pixels come back exactly.
    #[test]
    fn the_inset_copies_the_fovea_beside_an_even_squeeze() {
        let img = gradient(256, 192);
        let fovea = gazexr_core::Fovea {
            centre_px: glam::DVec2::new(101.3, 77.7),
            radius_px: 20.0,
        };
        let warp = FoveaWarp::for_fovea(gazexr_core::FoveaLayout::Inset, [256, 192], 0.5, &fovea);
        // A 56 px square (20 + 8 each side) in a 64 px strip.
        assert_eq!(warp.coded_size_px(), [192, 96]);
        let coded = warp_rgb(&img, &warp).unwrap();
        let uniform = warp_rgb(&img, &FoveaWarp::uniform([256, 192], [128, 96])).unwrap();
        for y in 0..96 {
            for x in 0..128 {
                assert_eq!(
                    coded.get_pixel(x, y),
                    uniform.get_pixel(x, y),
                    "base {x},{y}"
                );
            }
        }
        // round(101.3 − 28) = 73, round(77.7 − 28) = 50.
        for y in 0..56 {
            for x in 0..56 {
                assert_eq!(coded.get_pixel(128 + x, y), img.get_pixel(73 + x, 50 + y));
            }
        }
        assert_eq!(coded.get_pixel(190, 90).0, [UNUSED_LEVEL; 3]);
        assert_eq!(coded.get_pixel(185, 10).0, [UNUSED_LEVEL; 3]);
        let back = unwarp_rgb(&coded, &warp.shader_params(), [256, 192]);
        let centre = glam::Vec2::new(101.3, 77.7);
        for y in 50..106 {
            for x in 73..129 {
                let p = glam::Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
                if p.distance(centre) <= 20.0 {
                    assert_eq!(back.get_pixel(x, y), img.get_pixel(x, y), "at {x},{y}");
                }
            }
        }
        // Far from the fovea the unwarp is the base's.
        let plain = unwarp_rgb(
            &uniform,
            &FoveaWarp::uniform([256, 192], [128, 96]).shader_params(),
            [256, 192],
        );
        assert_eq!(back.get_pixel(230, 170), plain.get_pixel(230, 170));
    }

    #[test]
    fn a_mismatched_camera_image_is_an_error() {
        let warp = FoveaWarp::identity([64, 48]);
        assert_eq!(
            warp_rgb(&gradient(32, 48), &warp),
            Err(FoveationError::SizeMismatch {
                got: [32, 48],
                want: [64, 48]
            })
        );
    }
}
