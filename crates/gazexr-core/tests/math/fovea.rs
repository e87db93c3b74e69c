//! The fovea (DESIGN §11): its placement from a gaze hit against an
//! independent pinhole projection, and the warp's monotony, inverse,
//! density, seams and coded size.

use crate::support::{assert_close, icub3_rig};
use gazexr_core::fovea::{
    coded_size_px, inset_coded_size_px, radius_px, AxisWarp, DEFAULT_FOVEA_RADIUS_DEG,
    INSET_FEATHER_PX,
};
use gazexr_core::{
    CameraIntrinsics, Eye, Fovea, FoveaLayout, FoveaWarp, JointAngles, Ray, WarpShaderParams,
};
use glam::{DMat3, DVec2, DVec3};
use proptest::prelude::*;

const SOURCE: [u32; 2] = [1024, 768];
const CODED: [u32; 2] = [512, 384];

/// The pixel a pinhole camera turned by `R^x(tilt)·R^y(axial)` sees a
/// headset-frame direction at, written out by hand: `u = cx + fx·x/(−z)`,
/// `v = cy − fy·y/(−z)` in the camera's frame.
fn pinhole_by_hand(camera: &CameraIntrinsics, tilt: f64, axial: f64, d: DVec3) -> DVec2 {
    let (st, ct) = tilt.sin_cos();
    let (sa, ca) = axial.sin_cos();
    let rx = DMat3::from_cols(
        DVec3::new(1.0, 0.0, 0.0),
        DVec3::new(0.0, ct, st),
        DVec3::new(0.0, -st, ct),
    );
    let ry = DMat3::from_cols(
        DVec3::new(ca, 0.0, -sa),
        DVec3::new(0.0, 1.0, 0.0),
        DVec3::new(sa, 0.0, ca),
    );
    let in_camera = (rx * ry).transpose() * d;
    DVec2::new(
        camera.cx_px + camera.fx_px * in_camera.x / -in_camera.z,
        camera.cy_px - camera.fy_px * in_camera.y / -in_camera.z,
    )
}

/// A gaze from the operator's eye (the fictitious camera's centre, eq. 2)
/// meets the quad where that camera sees the gaze's direction: the fovea's
/// centre is the pinhole projection of the gaze direction.
#[test]
fn fovea_sits_where_the_camera_sees_the_gaze() {
    let rig = icub3_rig();
    let joints = JointAngles::new(8.0, -12.0, 4.0);
    let angles = joints.to_eye_angles();
    for eye in Eye::BOTH {
        let origin = DVec3::new(eye.side_sign() * 0.034, 0.0, 0.0);
        for d in [
            DVec3::new(0.05, 0.02, -1.0),
            DVec3::new(-0.12, -0.05, -1.0),
            DVec3::new(0.2, 0.1, -0.9),
        ] {
            let hit = rig.hit(eye, &angles, &Ray::new(origin, d));
            let fovea = Fovea::for_eye(&rig, eye, hit, DEFAULT_FOVEA_RADIUS_DEG);
            let camera = rig.cameras[eye];
            let expected = pinhole_by_hand(&camera, angles.tilt_rad, angles.axial(eye), d);
            assert!(
                (fovea.centre_px - expected).length() < 1e-9,
                "{eye:?} {d}: {} vs {expected}",
                fovea.centre_px
            );
            // r = fx·tan(5°) = 726.4·0.0874887 (left), 746.5·0.0874887 (right).
            let r = camera.fx_px * 0.087_488_663_525_924;
            assert_close(fovea.radius_px, r, 1e-9, "radius");
        }
    }
}

#[test]
fn radius_follows_the_focal_relation() {
    let camera = CameraIntrinsics::centred(1024, 768, 726.4, 728.7);
    assert_close(radius_px(&camera, 5.0), 63.551_765, 1e-5, "5°");
    assert_close(radius_px(&camera, 0.0), 0.0, 0.0, "0°");
    assert_eq!(radius_px(&camera, -3.0), 0.0);
    assert_eq!(radius_px(&camera, f64::NAN), 0.0);
}

#[test]
fn without_a_fresh_gaze_the_fovea_is_the_principal_point() {
    let mut camera = CameraIntrinsics::centred(1024, 768, 726.4, 728.7);
    camera.cx_px = 530.0;
    camera.cy_px = 370.0;
    for gaze in [None, Some(DVec2::new(f64::NAN, 10.0))] {
        let fovea = Fovea::at_pixel(&camera, gaze, 60.0);
        assert_eq!(fovea.centre_px, DVec2::new(530.0, 370.0));
    }
}

/// Near a border the fovea keeps its size and moves inward; its
/// full-density square still holds a gaze that is on the image.
#[test]
fn at_the_borders_the_fovea_moves_inward_whole() {
    let camera = CameraIntrinsics::centred(1024, 768, 726.4, 728.7);
    let r = 63.5;
    for (gaze, centre) in [
        (DVec2::new(5.0, 5.0), DVec2::new(63.5, 63.5)),
        (DVec2::new(1020.0, 400.0), DVec2::new(1024.0 - 63.5, 400.0)),
        (DVec2::new(2000.0, -50.0), DVec2::new(1024.0 - 63.5, 63.5)),
        (DVec2::new(300.0, 720.0), DVec2::new(300.0, 768.0 - 63.5)),
    ] {
        let fovea = Fovea::at_pixel(&camera, Some(gaze), r);
        assert_eq!(fovea.centre_px, centre, "gaze {gaze}");
        assert_eq!(fovea.radius_px, r);
        let on_image = gaze.cmpge(DVec2::ZERO).all() && gaze.cmple(DVec2::new(1024.0, 768.0)).all();
        if on_image {
            assert!(
                (gaze - fovea.centre_px).abs().max_element() <= r,
                "gaze {gaze}"
            );
        }
    }
    // A radius wider than the image is cut to half its smaller side.
    let wide = Fovea::at_pixel(&camera, Some(DVec2::new(10.0, 10.0)), 5000.0);
    assert_eq!(wide.radius_px, 384.0);
    assert_eq!(wide.centre_px, DVec2::new(384.0, 384.0));
}

#[test]
fn coded_sizes_are_multiples_of_16_within_the_source() {
    assert_eq!(coded_size_px(SOURCE, 0.5), CODED);
    assert_eq!(coded_size_px(SOURCE, 1.0), SOURCE);
    assert_eq!(coded_size_px(SOURCE, 3.0), SOURCE);
    assert_eq!(coded_size_px(SOURCE, f64::NAN), SOURCE);
    // 1000·0.37 = 370 → 23·16 = 368; 700·0.37 = 259 → 16·16 = 256.
    assert_eq!(coded_size_px([1000, 700], 0.37), [368, 256]);
    assert_eq!(coded_size_px(SOURCE, 0.001), [16, 16]);
    // Just under 1: rounded to 1000 → at most the source's multiple, 992.
    assert_eq!(coded_size_px([1000, 8], 0.9995), [992, 8]);
}

fn default_warp(centre: [f32; 2]) -> FoveaWarp {
    FoveaWarp::new(SOURCE, CODED, centre, 63.55)
}

#[test]
fn the_warp_fills_the_coded_image_exactly() {
    for centre in [
        [512.0, 384.0],
        [100.0, 600.0],
        [63.55, 63.55],
        [960.45, 704.45],
    ] {
        let warp = default_warp(centre);
        assert_eq!(warp.coded_size_px(), CODED);
        assert_eq!(warp.source_size_px(), SOURCE);
        for (axis, s, c) in [(warp.x, 1024.0, 512.0), (warp.y, 768.0, 384.0)] {
            assert_close(axis.coded_from_source(0.0), 0.0, 1e-12, "start");
            assert_close(axis.coded_from_source(s), c, 1e-9, "end");
            assert_close(axis.source_from_coded(c), s, 1e-9, "inverse end");
        }
    }
}

/// Inside the fovea one source pixel is one coded pixel, shifted by a
/// whole number of pixels: the encoder copies the fovea, never blurs it.
#[test]
fn the_fovea_keeps_full_density_on_whole_pixels() {
    for centre in [[512.0, 384.0], [301.3, 222.7], [63.55, 700.0]] {
        let warp = default_warp(centre);
        for (axis, c) in [(warp.x, centre[0] as f64), (warp.y, centre[1] as f64)] {
            assert_close(axis.density_at_source(c), 1.0, 1e-12, "density");
            let [a, b] = axis.fovea_source_px;
            assert_close(b - a, 2.0 * 63.55f32 as f64, 1e-9, "fovea width");
            let first = a.ceil() as i32;
            let shift = axis.coded_from_source(first as f64 + 0.5) - (first as f64 + 0.5);
            assert_close(shift, shift.round(), 1e-9, "whole-pixel shift");
            for i in first..b.floor() as i32 {
                let s = i as f64 + 0.5;
                assert_close(axis.coded_from_source(s) - s, shift, 1e-9, "copy");
            }
            // The periphery is squeezed, to about (512 − 127)/(1024 − 127).
            let [before, _, after] = axis.densities();
            assert!(a == 0.0 || before < 0.5, "{before}");
            assert!(b == axis.source_px || after < 0.5, "{after}");
        }
    }
}

#[test]
fn the_seams_are_continuous() {
    let warp = default_warp([301.3, 222.7]);
    for axis in [warp.x, warp.y] {
        for knot in axis.fovea_source_px {
            let eps = 1e-9;
            let below = axis.coded_from_source(knot - eps);
            let above = axis.coded_from_source(knot + eps);
            assert!(
                (above - below).abs() < 4.0 * eps,
                "jump {} at {knot}",
                above - below
            );
        }
        let [ca, cb] = axis.fovea_coded_px;
        for knot in [ca, cb] {
            let eps = 1e-9;
            let jump = axis.source_from_coded(knot + eps) - axis.source_from_coded(knot - eps);
            assert!(jump.abs() < 8.0 * eps, "inverse jump {jump} at {knot}");
        }
    }
}

/// Moving the fovea inside the image leaves the periphery's pixels where
/// they were in the coded image (to within the fovea's whole-pixel
/// alignment), so the codec's motion search still finds them.
#[test]
fn a_moving_fovea_leaves_the_periphery_in_place() {
    let here = default_warp([400.0, 300.0]).x;
    let there = default_warp([440.0, 330.0]).x;
    for s in [10.0, 100.0, 300.0, 600.0, 900.0, 1010.0] {
        let moved = (here.coded_from_source(s) - there.coded_from_source(s)).abs();
        assert!(moved < 1.0, "source {s} moved {moved} coded px");
    }
}

#[test]
fn a_fovea_too_wide_for_the_coded_image_leaves_the_periphery_its_share() {
    let axis = AxisWarp::new(1024.0, 128.0, 512.0, 300.0);
    let [before, fovea, after] = axis.densities();
    // 0.75·128/600 = 0.16 ≥ 128/1024 = 0.125.
    assert_close(fovea, 0.16, 1e-12, "fovea density");
    assert!(before <= 0.125 && after <= 0.125 && before > 0.0);
    assert_close(axis.coded_from_source(1024.0), 128.0, 1e-9, "end");
    // No fovea at all: a uniform squeeze.
    let uniform = AxisWarp::new(1024.0, 512.0, 300.0, 0.0);
    for s in [0.0, 100.0, 300.0, 777.0, 1024.0] {
        assert_close(uniform.coded_from_source(s), s / 2.0, 1e-12, "uniform");
    }
}

#[test]
fn bad_metadata_still_gives_a_valid_warp() {
    for (centre, radius) in [
        ([f32::NAN, 10.0], 60.0),
        ([500.0, 300.0], f32::NAN),
        ([500.0, 300.0], -5.0),
        ([f32::INFINITY, -1e30], 1e30),
    ] {
        let warp = FoveaWarp::new(SOURCE, CODED, centre, radius);
        for axis in [warp.x, warp.y] {
            assert_strictly_increasing(&axis);
        }
    }
    let warp = FoveaWarp::new([0, 0], [0, 0], [0.0, 0.0], 1.0);
    assert!(warp.coded_from_source(DVec2::new(0.5, 0.5)).is_finite());
}

fn assert_strictly_increasing(axis: &AxisWarp) {
    let n = 2000;
    let mut last = f64::NEG_INFINITY;
    for i in 0..=n {
        let s = axis.source_px * i as f64 / n as f64;
        let c = axis.coded_from_source(s);
        assert!(c.is_finite() && c > last, "{axis:?}: not increasing at {s}");
        last = c;
    }
}

#[test]
fn shader_params_evaluate_the_same_map() {
    let warp = default_warp([301.3, 222.7]);
    let params = warp.shader_params();
    for i in 0..=200 {
        let u = i as f32 / 200.0;
        let v = params.coded_uv_from_source_uv([u, u]);
        let expected = warp.coded_from_source(DVec2::new(u as f64 * 1024.0, u as f64 * 768.0));
        assert_close(v[0] as f64, expected.x / 512.0, 2e-6, "u");
        assert_close(v[1] as f64, expected.y / 384.0, 2e-6, "v");
    }
}

/// The identity's shader parameters give back the very same float, so a
/// quad without a warp samples exactly as before.
#[test]
fn the_identity_is_exact_in_f32() {
    assert_eq!(
        FoveaWarp::identity(SOURCE).shader_params(),
        WarpShaderParams::IDENTITY
    );
    for i in 0..=4096 {
        let u = i as f32 / 4096.0;
        assert_eq!(
            WarpShaderParams::IDENTITY.coded_uv_from_source_uv([u, 1.0 - u]),
            [u, 1.0 - u]
        );
    }
    assert_eq!(
        WarpShaderParams::IDENTITY.to_vec4s()[0],
        [0.0, 1.0, 0.0, 1.0]
    );
}

/// The iCub3 camera's default inset, worked by hand: a 63.55 px fovea
/// rounds up to 64, plus 8 px of feather each side, a 144 px square; the
/// base is 0.4 of 1024×768 in whole macroblocks (416×304) and the strip
/// 144 px (nine macroblocks) wide.
#[test]
fn the_default_inset_is_a_144_px_square_beside_a_416_by_304_base() {
    assert_eq!(inset_coded_size_px(SOURCE, 0.4, 63.55), [560, 304]);
    assert_eq!(
        FoveaLayout::Inset.coded_size_px(SOURCE, 0.4, 63.55),
        [560, 304]
    );
    assert_eq!(
        FoveaLayout::Separable.coded_size_px(SOURCE, 0.4, 63.55),
        [416, 304]
    );
    for layout in [FoveaLayout::Inset, FoveaLayout::Separable] {
        assert_eq!(layout.name().parse::<FoveaLayout>(), Ok(layout));
        assert_ne!(layout.other(), layout);
    }
    assert!("warp".parse::<FoveaLayout>().is_err());
    let fovea = Fovea {
        centre_px: DVec2::new(301.3, 222.7),
        radius_px: 63.55,
    };
    let warp = FoveaWarp::for_fovea(FoveaLayout::Inset, SOURCE, 0.4, &fovea);
    let inset = warp.inset.expect("an inset");
    assert_eq!(warp.coded_size_px(), [560, 304]);
    assert_eq!(warp.base_size_px(), [416, 304]);
    assert_eq!(inset.crop_side_px, 144);
    // round(301.3 − 72) = 229, round(222.7 − 72) = 151.
    assert_eq!(inset.crop_source_px, [229, 151]);
    assert_eq!(inset.crop_coded_px, [416, 0]);
    assert_eq!(inset.blend_radii_px, [64.0, 72.0]);
    // Within the fovea: a copy, shifted by whole pixels into the strip.
    for p in [
        DVec2::new(301.5, 222.5),
        DVec2::new(250.5, 200.5),
        DVec2::new(340.5, 260.5),
    ] {
        assert!(p.distance(fovea.centre_px) <= 63.55);
        assert_eq!(warp.crop_weight(p), 1.0);
        let c = warp.coded_from_source(p);
        assert_close(c.x, p.x - 229.0 + 416.0, 1e-12, "crop x");
        assert_close(c.y, p.y - 151.0, 1e-12, "crop y");
        assert_eq!(warp.source_from_coded(c), Some(p));
    }
    // Beyond the feather: the base, a uniform squeeze that no fovea moves.
    for p in [
        DVec2::new(10.5, 700.5),
        DVec2::new(900.5, 40.5),
        DVec2::new(301.5, 300.5),
    ] {
        assert!(p.distance(fovea.centre_px) >= 72.0);
        assert_eq!(warp.crop_weight(p), 0.0);
        let c = warp.coded_from_source(p);
        assert_close(c.x, p.x * 416.0 / 1024.0, 1e-9, "base x");
        assert_close(c.y, p.y * 304.0 / 768.0, 1e-9, "base y");
    }
    // Halfway through the feather: half of each.
    // (The disc's centre is the metadata's f32 of 301.3, 222.7.)
    let half = inset.centre_px + DVec2::new(68.0, 0.0);
    assert_close(warp.crop_weight(half), 0.5, 1e-6, "feather");
    // The strip below the square shows nothing.
    assert_eq!(warp.source_from_coded(DVec2::new(500.0, 200.0)), None);
}

/// The base's map does not depend on where the operator looks: a saccade
/// changes the coded image in the two squares' places only.
#[test]
fn the_inset_base_is_the_same_wherever_the_fovea_is() {
    let at = |x: f64, y: f64| {
        let fovea = Fovea {
            centre_px: DVec2::new(x, y),
            radius_px: 63.55,
        };
        FoveaWarp::for_fovea(FoveaLayout::Inset, SOURCE, 0.4, &fovea)
    };
    let (here, there) = (at(200.0, 200.0), at(800.0, 600.0));
    assert_eq!(here.x, there.x);
    assert_eq!(here.y, there.y);
    let (a, b) = (here.shader_params(), there.shader_params());
    assert_eq!(a.inset[0], b.inset[0]);
    assert_ne!(a.inset[1], b.inset[1]);
}

#[test]
fn the_inset_shader_params_evaluate_the_same_map() {
    let fovea = Fovea {
        centre_px: DVec2::new(700.2, 410.9),
        radius_px: 63.55,
    };
    let warp = FoveaWarp::for_fovea(FoveaLayout::Inset, SOURCE, 0.4, &fovea);
    let params = warp.shader_params();
    assert!(params.has_crop() && !WarpShaderParams::IDENTITY.has_crop());
    let coded = DVec2::new(560.0, 304.0);
    for j in 0..96 {
        for i in 0..128 {
            let p = DVec2::new(i as f64 * 8.0 + 0.5, j as f64 * 8.0 + 0.5);
            let uv = [(p.x / 1024.0) as f32, (p.y / 768.0) as f32];
            let sample = params.coded_sample(uv);
            assert_close(
                sample.crop_weight as f64,
                warp.crop_weight(p),
                1e-4,
                "weight",
            );
            let base = DVec2::new(p.x * 416.0 / 1024.0, p.y * 304.0 / 768.0) / coded;
            assert_close(
                sample.base_uv[0] as f64,
                base.x.min(415.5 / 560.0),
                2e-6,
                "base u",
            );
            assert_close(
                sample.base_uv[1] as f64,
                base.y.min(303.5 / 304.0),
                2e-6,
                "base v",
            );
            if warp.crop_weight(p) >= 1.0 {
                let c = warp.coded_from_source(p) / coded;
                assert_close(sample.crop_uv[0] as f64, c.x, 2e-6, "crop u");
                assert_close(sample.crop_uv[1] as f64, c.y, 2e-6, "crop v");
            }
            // Never a sample of the other part.
            assert!(sample.base_uv[0] * 560.0 <= 415.5 + 1e-3);
            assert!(sample.crop_uv[0] * 560.0 >= 416.5 - 1e-3);
            assert!(sample.crop_uv[1] * 304.0 <= 143.5 + 1e-3);
        }
    }
}

#[test]
fn an_inset_without_room_for_its_crop_is_refused() {
    // 63.55 px wants a 144 px strip: 144 px leaves no base.
    assert!(FoveaWarp::inset_for(SOURCE, [144, 304], [500.0, 300.0], 63.55).is_none());
    // A camera under a macroblock still has its inset: the base its width,
    // and as tall as the strip (a macroblock).
    let tiny = Fovea {
        centre_px: DVec2::new(5.0, 4.0),
        radius_px: 3.0,
    };
    let warp = FoveaWarp::for_fovea(FoveaLayout::Inset, [10, 8], 0.4, &tiny);
    assert_eq!(warp.base_size_px(), [10, 16]);
    assert_eq!(warp.inset.map(|i| i.crop_side_px), Some(8));
    let (centre, radius) = tiny.to_f32();
    assert_eq!(
        FoveaWarp::inset_for([10, 8], warp.coded_size_px(), centre, radius),
        Some(warp)
    );
    assert!(FoveaWarp::inset_for(SOURCE, [560, 100], [500.0, 300.0], 63.55).is_none());
    // No fovea: the uniform squeeze, whatever the size.
    let none = FoveaWarp::inset_for(SOURCE, [416, 304], [500.0, 300.0], 0.0).unwrap();
    assert!(none.inset.is_none());
    // A centre that is not finite takes the crop's middle.
    let bad = FoveaWarp::inset_for(SOURCE, [560, 304], [f32::NAN, 300.0], 63.55).unwrap();
    assert!(bad.inset.unwrap().centre_px.is_finite());
}

proptest! {
    /// Wherever the fovea is and however large, its whole disc lies in the
    /// crop at full weight, the crop in the image and in its strip.
    #[test]
    fn the_inset_crop_holds_the_whole_fovea(
        w in 64u32..2000,
        h in 64u32..2000,
        fraction in 0.2f64..0.9,
        x in 0.0f64..1.0,
        y in 0.0f64..1.0,
        radius in 1.0f64..200.0,
    ) {
        let size = [w / 2 * 2, h / 2 * 2];
        let camera = CameraIntrinsics::centred(size[0], size[1], 500.0, 500.0);
        let gaze = DVec2::new(x * size[0] as f64, y * size[1] as f64);
        let fovea = Fovea::at_pixel(&camera, Some(gaze), radius);
        let warp = FoveaWarp::for_fovea(FoveaLayout::Inset, size, fraction, &fovea);
        let inset = warp.inset.expect("an inset");
        let side = inset.crop_side_px;
        let [cw, ch] = warp.coded_size_px();
        prop_assert!(inset.crop_source_px[0] + side <= size[0]);
        prop_assert!(inset.crop_source_px[1] + side <= size[1]);
        prop_assert!(inset.crop_coded_px[0] + side <= cw && side <= ch);
        prop_assert!(cw % 16 == 0 && ch % 16 == 0);
        let r = fovea.radius_px as f32 as f64;
        if side as f64 >= 2.0 * (r.ceil() + INSET_FEATHER_PX) {
            for k in 0..16 {
                let angle = k as f64 * std::f64::consts::TAU / 16.0;
                let p = fovea.centre_px + DVec2::from_angle(angle) * r * 0.999;
                prop_assert_eq!(warp.crop_weight(p), 1.0);
                let c = warp.coded_from_source(p) - DVec2::new(inset.crop_coded_px[0] as f64, 0.0);
                prop_assert!(c.x >= -0.5 && c.y >= -0.5, "{:?}", c);
                prop_assert!(c.x <= side as f64 + 0.5 && c.y <= side as f64 + 0.5, "{:?}", c);
            }
        }
    }

    #[test]
    fn warps_are_monotone_and_invert(
        source in 64u32..4000,
        fraction in 0.1f64..1.0,
        centre in -0.2f64..1.2,
        radius in 0.0f64..0.6,
    ) {
        let coded = coded_size_px([source, source], fraction)[0];
        let s = source as f64;
        let axis = AxisWarp::new(s, coded as f64, centre * s, radius * s);
        assert_strictly_increasing(&axis);
        let [before, fovea, after] = axis.densities();
        prop_assert!(fovea <= 1.0 + 1e-12);
        prop_assert!(before > 0.0 && after > 0.0);
        for k in 0..=50 {
            let x = s * k as f64 / 50.0;
            let back = axis.source_from_coded(axis.coded_from_source(x));
            prop_assert!((back - x).abs() < 1e-9 * s, "{x} → {back}");
            let c = coded as f64 * k as f64 / 50.0;
            let again = axis.coded_from_source(axis.source_from_coded(c));
            prop_assert!((again - c).abs() < 1e-9 * s, "{c} → {again}");
        }
    }
}
