//! The compositor undoes a foveated frame's warp on the GPU (DESIGN §11):
//! a quad that fills a view pixel for pixel, showing a coded (warped)
//! texture, comes out as the CPU's unwarp of it — the shader's f32 map
//! (`WarpShaderParams::coded_sample`: the base's sample, and in the inset
//! layout the crop's, mixed by its weight) and a bilinear,
//! clamp-to-edge sample in linear light, as an sRGB texture is filtered —
//! within 2 levels in the periphery and 1 in the fovea; and without the
//! warp it does not (so the test sees the warp); in both layouts. Runs on Mesa's lavapipe
//! where there is no GPU; skips without any adapter, except under CI.

use gazexr_core::{Eye, FoveaWarp, Stereo, WarpShaderParams};
use gazexr_render::compositor::{
    Compositor, EyeVisibility, Fov, Frame, Layout, OffscreenTarget, QuadLayer, Space, TextureId,
    View,
};
use gazexr_render::gpu::Gpu;
use glam::{DAffine3, DVec2, DVec3};
use image::RgbaImage;

const SOURCE: [u32; 2] = [256, 192];
const CODED: [u32; 2] = [128, 96];

fn gpu_or_skip() -> Option<Gpu> {
    match Gpu::new() {
        Ok(gpu) => Some(gpu),
        Err(e) if std::env::var_os("CI").is_none() => {
            eprintln!("skipped: no GPU adapter ({e})");
            None
        }
        Err(e) => panic!("no GPU adapter under CI: {e}"),
    }
}

fn srgb_to_linear(v: u8) -> f32 {
    let s = v as f32 / 255.0;
    if s <= 0.04045 {
        s / 12.92
    } else {
        ((s + 0.055) / 1.055).powf(2.4)
    }
}

fn linear_to_srgb(l: f32) -> u8 {
    let s = if l <= 0.003_130_8 {
        12.92 * l
    } else {
        1.055 * l.powf(1.0 / 2.4) - 0.055
    };
    (s * 255.0).round().clamp(0.0, 255.0) as u8
}

/// A bilinear, clamp-to-edge sample of `coded` at `v` in linear light.
fn sample_linear(coded: &RgbaImage, v: [f32; 2]) -> [f32; 3] {
    let (cw, ch) = coded.dimensions();
    let tx = v[0] * cw as f32 - 0.5;
    let ty = v[1] * ch as f32 - 0.5;
    let (x0, y0) = (tx.floor(), ty.floor());
    let (fx, fy) = (tx - x0, ty - y0);
    let at = |i: f32, j: f32, k: usize| {
        let i = (i as i64).clamp(0, cw as i64 - 1) as u32;
        let j = (j as i64).clamp(0, ch as i64 - 1) as u32;
        srgb_to_linear(coded.get_pixel(i, j).0[k])
    };
    std::array::from_fn(|k| {
        let top = at(x0, y0, k) * (1.0 - fx) + at(x0 + 1.0, y0, k) * fx;
        let bottom = at(x0, y0 + 1.0, k) * (1.0 - fx) + at(x0 + 1.0, y0 + 1.0, k) * fx;
        top * (1.0 - fy) + bottom * fy
    })
}

/// The CPU's unwarp of `coded`, pixel `(x, y)` of the source image: the
/// base's sample and the inset's crop's, mixed by the crop's weight.
fn cpu_unwarp(coded: &RgbaImage, params: &WarpShaderParams, x: u32, y: u32) -> [u8; 3] {
    let u = [
        (x as f32 + 0.5) / SOURCE[0] as f32,
        (y as f32 + 0.5) / SOURCE[1] as f32,
    ];
    let sample = params.coded_sample(u);
    let base = sample_linear(coded, sample.base_uv);
    let crop = sample_linear(coded, sample.crop_uv);
    let t = sample.crop_weight;
    std::array::from_fn(|k| linear_to_srgb(base[k] * (1.0 - t) + crop[k] * t))
}

/// A coded frame: smooth colour ramps with some structure.
fn coded_texture(size: [u32; 2]) -> RgbaImage {
    RgbaImage::from_fn(size[0], size[1], |x, y| {
        let (xf, yf) = (x as f32, y as f32);
        image::Rgba([
            (40.0 + 1.5 * xf) as u8,
            (200.0 - 1.6 * yf) as u8,
            (128.0 + 60.0 * (xf / 9.0).sin() * (yf / 7.0).cos()) as u8,
            255,
        ])
    })
}

/// A view at the origin whose frustum a 2 m × 1.5 m quad 1 m ahead fills
/// exactly: one view pixel per source pixel.
fn setup(gpu: &Gpu, texture: TextureId) -> (Stereo<View>, QuadLayer, OffscreenTarget) {
    let view = |eye| View {
        eye,
        headset_from_view: DAffine3::IDENTITY,
        fov: Fov {
            left_rad: -1f64.atan(),
            right_rad: 1f64.atan(),
            up_rad: 0.75f64.atan(),
            down_rad: -0.75f64.atan(),
        },
        width_px: SOURCE[0],
        height_px: SOURCE[1],
    };
    let views = Stereo::new(view(Eye::Left), view(Eye::Right));
    let layer = QuadLayer {
        name: "warped camera".into(),
        space: Space::View,
        headset_from_layer: DAffine3::from_translation(DVec3::new(0.0, 0.0, -1.0)),
        size_m: DVec2::new(2.0, 1.5),
        eye_visibility: EyeVisibility::Left,
        texture,
    };
    let target = OffscreenTarget::new(gpu, SOURCE[0], SOURCE[1], Layout::PerEye);
    (views, layer, target)
}

/// The fovea's centre and radius in both tests.
const CENTRE_PX: [f32; 2] = [101.3, 88.7];
const RADIUS_PX: f32 = 24.0;

/// The largest difference between the GPU's picture of `warp`'s coded
/// texture and the CPU's unwarp, within the fovea and anywhere, and the
/// pixels the identity gets far wrong (more than 8 levels).
fn gpu_against_cpu(gpu: &Gpu, warp: &FoveaWarp) -> (u8, u8, usize) {
    let params = warp.shader_params();
    let size = warp.coded_size_px();
    let coded = coded_texture(size);
    let mut compositor = Compositor::new(gpu);
    let id = compositor
        .create_texture(size[0], size[1], "coded")
        .unwrap();
    compositor.update_texture(id, coded.as_raw()).unwrap();
    let (views, layer, mut target) = setup(gpu, id);
    let mut render = |compositor: &mut Compositor| {
        let frame = Frame {
            views: &views,
            layers: std::slice::from_ref(&layer),
            headset_from_local: DAffine3::IDENTITY,
        };
        compositor.render(&mut target, &frame).unwrap();
        target.read_eye(Eye::Left).unwrap()
    };
    compositor.set_texture_warp(id, params).unwrap();
    let shown = render(&mut compositor);
    compositor
        .set_texture_warp(id, WarpShaderParams::IDENTITY)
        .unwrap();
    let unwarped = render(&mut compositor);

    let centre = DVec2::new(CENTRE_PX[0] as f64, CENTRE_PX[1] as f64);
    let (mut worst_fovea, mut worst, mut far_without_warp) = (0u8, 0u8, 0usize);
    for y in 0..SOURCE[1] {
        for x in 0..SOURCE[0] {
            let want = cpu_unwarp(&coded, &params, x, y);
            let got = shown.get_pixel(x, y).0;
            let diff = (0..3).map(|k| got[k].abs_diff(want[k])).max().unwrap_or(0);
            let p = DVec2::new(x as f64 + 0.5, y as f64 + 0.5);
            if p.distance(centre) < RADIUS_PX as f64 - 1.0 {
                worst_fovea = worst_fovea.max(diff);
            }
            worst = worst.max(diff);
            let plain = unwarped.get_pixel(x, y).0;
            if (0..3).any(|k| plain[k].abs_diff(want[k]) > 8) {
                far_without_warp += 1;
            }
        }
    }
    (worst_fovea, worst, far_without_warp)
}

#[test]
fn the_compositor_undoes_the_warp_as_the_cpu_does() {
    let Some(gpu) = gpu_or_skip() else {
        return;
    };
    let separable = FoveaWarp::new(SOURCE, CODED, CENTRE_PX, RADIUS_PX);
    // The inset: the base 128×96 and a 64 px square (24 + 8 px each side).
    let inset = FoveaWarp::inset_for(SOURCE, [192, 96], CENTRE_PX, RADIUS_PX).unwrap();
    assert!(inset.inset.is_some());
    for (name, warp) in [("separable", separable), ("inset", inset)] {
        let (worst_fovea, worst, far_without_warp) = gpu_against_cpu(&gpu, &warp);
        eprintln!(
            "{name}: GPU vs CPU unwarp: fovea {worst_fovea}, anywhere {worst} levels at most"
        );
        assert!(
            worst_fovea <= 1,
            "{name}: fovea differs by {worst_fovea} levels"
        );
        assert!(worst <= 2, "{name}: periphery differs by {worst} levels");
        assert!(
            far_without_warp > (SOURCE[0] * SOURCE[1] / 4) as usize,
            "{name}: without the warp only {far_without_warp} pixels differ"
        );
    }
}
