//! Eqs. 2-3 and the focal relation, against independent formulas.

use crate::support::{assert_close, icub3_rig};
use gazexr_core::geometry::{eye_rotation, intersect};
use gazexr_core::{CameraIntrinsics, Eye, ImageOffset, JointAngles, Ray, StereoRig};
use glam::{DAffine3, DMat3, DVec2, DVec3};
use proptest::prelude::*;

/// R^x(a)·R^y(b) written out element by element.
fn rotation_by_hand(a: f64, b: f64) -> DMat3 {
    let (sa, ca) = a.sin_cos();
    let (sb, cb) = b.sin_cos();
    let rx = DMat3::from_cols(
        DVec3::new(1.0, 0.0, 0.0),
        DVec3::new(0.0, ca, sa),
        DVec3::new(0.0, -sa, ca),
    );
    let ry = DMat3::from_cols(
        DVec3::new(cb, 0.0, -sb),
        DVec3::new(0.0, 1.0, 0.0),
        DVec3::new(sb, 0.0, cb),
    );
    rx * ry
}

#[test]
fn quad_size_follows_the_focal_relation() {
    let rig = icub3_rig();
    // w = W·|pz|/fx = 1024·0.8/726.4, h = 768·0.8/728.7.
    let size = rig.quad_size_m(Eye::Left);
    assert_close(size.x, 1.127753, 1e-6, "left width");
    assert_close(size.y, 0.843145, 1e-6, "left height");
    let size = rig.quad_size_m(Eye::Right);
    assert_close(size.x, 1024.0 * 0.8 / 746.5, 1e-12, "right width");
    assert_close(size.y, 768.0 * 0.8 / 751.3, 1e-12, "right height");
}

#[test]
fn eye_rotation_is_rx_times_ry() {
    for (a, b) in [(0.3, -0.2), (-0.5, 0.7), (0.0, 1.0)] {
        let m = eye_rotation(a, b);
        let h = rotation_by_hand(a, b);
        for (c1, c2) in [
            (m.x_axis, h.x_axis),
            (m.y_axis, h.y_axis),
            (m.z_axis, h.z_axis),
        ] {
            assert!((c1 - c2).length() < 1e-12, "{m} vs {h}");
        }
    }
    // + tilt looks up: the optical axis (−z) gains +y.
    assert!((eye_rotation(0.2, 0.0) * DVec3::NEG_Z).y > 0.0);
    // + axial looks left: the optical axis gains −x.
    assert!((eye_rotation(0.0, 0.2) * DVec3::NEG_Z).x < 0.0);
}

#[test]
fn quad_pose_is_eq_2() {
    let rig = icub3_rig();
    let joints = JointAngles::new(12.0, -18.0, 6.0);
    let angles = joints.to_eye_angles();
    for eye in Eye::BOTH {
        let pose = rig.headset_from_eye(eye, &angles);
        // θa,l = 18 − 3 = 15°, θa,r = 18 + 3 = 21° (by eq. 1 inverted, by hand).
        let axial_deg: f64 = match eye {
            Eye::Left => 15.0,
            Eye::Right => 21.0,
        };
        let r = rotation_by_hand(12f64.to_radians(), axial_deg.to_radians());
        let p = DVec3::new(if eye == Eye::Left { -0.034 } else { 0.034 }, 0.0, 0.0);
        let t = p + r * DVec3::new(0.0, 0.0, -0.8);
        assert!(
            (pose.translation - t).length() < 1e-12,
            "{eye:?}: {} vs {t}",
            pose.translation
        );
        assert!((pose.matrix3.z_axis - r.z_axis).length() < 1e-12);
    }
}

#[test]
fn quad_centre_is_offset_for_an_off_centre_principal_point() {
    let cam = CameraIntrinsics {
        width_px: 640,
        height_px: 480,
        fx_px: 500.0,
        fy_px: 400.0,
        cx_px: 300.0,
        cy_px: 260.0,
    };
    // ((W/2 − cx)·|pz|/fx, (cy − H/2)·|pz|/fy) = (20·1/500, 20·1/400).
    let c = cam.quad_centre_in_eye(-1.0);
    assert_close(c.x, 0.04, 1e-12, "x");
    assert_close(c.y, 0.05, 1e-12, "y");
    // The image centre pixel maps to the quad centre.
    let centre_hit = cam.pixel_to_hit(DVec2::new(320.0, 240.0), -1.0);
    assert_close(centre_hit.x, c.x, 1e-12, "centre x");
    assert_close(centre_hit.y, c.y, 1e-12, "centre y");
}

#[test]
fn hit_to_pixel_by_hand() {
    let cam = CameraIntrinsics::centred(1024, 768, 726.4, 728.7);
    // u = 512 + 0.081·726.4/0.8, v = 384 − 0.04·728.7/0.8
    let px = cam.hit_to_pixel(DVec2::new(0.081, 0.040), -0.8);
    assert_close(px.x, 512.0 + 0.081 * 908.0, 1e-9, "u");
    assert_close(px.y, 384.0 - 0.04 * 910.875, 1e-9, "v");
    let back = cam.pixel_to_hit(px, -0.8);
    assert_close(back.x, 0.081, 1e-12, "x back");
    assert_close(back.y, 0.040, 1e-12, "y back");
}

#[test]
fn straight_ahead_gaze_hits_the_principal_point() {
    let rig = icub3_rig();
    let angles = JointAngles::default().to_eye_angles();
    for eye in Eye::BOTH {
        let origin = rig.eye_position(eye);
        let hit = rig
            .hit(eye, &angles, &Ray::new(origin, DVec3::NEG_Z))
            .unwrap();
        assert!(hit.length() < 1e-12, "{hit}");
    }
}

#[test]
fn rejects_parallel_backward_zero_and_non_finite_rays() {
    let pose = DAffine3::from_translation(DVec3::new(0.0, 0.0, -0.8));
    let o = DVec3::ZERO;
    assert!(
        intersect(&pose, &Ray::new(o, DVec3::X)).is_none(),
        "parallel"
    );
    assert!(
        intersect(&pose, &Ray::new(o, DVec3::new(1.0, 0.0, 1e-12))).is_none(),
        "nearly parallel"
    );
    assert!(
        intersect(&pose, &Ray::new(o, DVec3::Z)).is_none(),
        "backward"
    );
    assert!(
        intersect(&pose, &Ray::new(o, DVec3::ZERO)).is_none(),
        "zero"
    );
    assert!(
        intersect(&pose, &Ray::new(o, DVec3::new(f64::NAN, 0.0, -1.0))).is_none(),
        "NaN"
    );
    assert!(
        intersect(&pose, &Ray::new(DVec3::INFINITY, DVec3::NEG_Z)).is_none(),
        "inf origin"
    );
    // A 1e12-long direction is the same ray.
    let long = intersect(&pose, &Ray::new(o, DVec3::new(0.1, 0.05, -1.0) * 1e12)).unwrap();
    assert_close(long.x, 0.08, 1e-12, "x");
    assert_close(long.y, 0.04, 1e-12, "y");
}

proptest! {
    /// Eq. 3 agrees with a plane intersection done the textbook way:
    /// t = n·(q − o)/(n·d) with the quad's normal n and a point q on it.
    #[test]
    fn hit_matches_textbook_plane_intersection(
        tilt in -20.0..20.0f64, version in -25.0..25.0f64, vergence in 0.0..10.0f64,
        dx in -0.6..0.6f64, dy in -0.6..0.6f64, ox in -0.05..0.05f64,
    ) {
        let rig = icub3_rig();
        let angles = JointAngles::new(tilt, version, vergence).to_eye_angles();
        let ray = Ray::new(DVec3::new(ox, 0.01, 0.0), DVec3::new(dx, dy, -1.0));
        for eye in Eye::BOTH {
            let pose = rig.headset_from_eye(eye, &angles);
            let n = pose.matrix3.z_axis;
            let q = pose.translation;
            let t = n.dot(q - ray.origin) / n.dot(ray.direction);
            let point = ray.origin + t * ray.direction;
            let expected = DVec2::new((point - q).dot(pose.matrix3.x_axis), (point - q).dot(pose.matrix3.y_axis));
            let hit = rig.hit(eye, &angles, &ray).unwrap();
            prop_assert!((hit - expected).length() < 1e-9, "{} vs {}", hit, expected);
        }
    }
}

/// The rig with an operator's image offset on the left eye.
fn rig_with_left_offset(azimuth_rad: f64, elevation_rad: f64, roll_rad: f64) -> StereoRig {
    let mut rig = icub3_rig();
    rig.offsets.left = ImageOffset {
        azimuth_rad,
        elevation_rad,
        roll_rad,
    };
    rig
}

#[test]
fn an_angle_offset_turns_the_quad_about_the_operators_eye() {
    let (az, el) = (0.1_f64, 0.05_f64);
    let rig = rig_with_left_offset(az, el, 0.0);
    let straight = JointAngles::default().to_eye_angles();
    let h = rig.headset_from_eye(Eye::Left, &straight);
    // R^y(az)·R^x(el)·[0,0,−1] by hand: (−sin az·cos el, sin el, −cos az·cos el).
    let dir = DVec3::new(-az.sin() * el.cos(), el.sin(), -az.cos() * el.cos());
    let expected = rig.eye_position(Eye::Left) + 0.8 * dir;
    assert!((h.translation - expected).length() < 1e-12, "{h:?}");
    // The right eye has no offset: eq. 2 as before.
    let right = rig.headset_from_eye(Eye::Right, &straight);
    let plain = icub3_rig().headset_from_eye(Eye::Right, &straight);
    assert_eq!(right, plain);
}

#[test]
fn a_roll_turns_the_image_about_its_normal() {
    let roll = 0.2_f64;
    let rig = rig_with_left_offset(0.0, 0.0, roll);
    let straight = JointAngles::default().to_eye_angles();
    let h = rig.headset_from_eye(Eye::Left, &straight);
    // Anticlockwise as the operator (looking along −z) sees it.
    let x_axis = h.matrix3.x_axis;
    let y_axis = h.matrix3.y_axis;
    assert!((x_axis - DVec3::new(roll.cos(), roll.sin(), 0.0)).length() < 1e-12);
    assert!((y_axis - DVec3::new(-roll.sin(), roll.cos(), 0.0)).length() < 1e-12);
    // Its centre stays where it was.
    let plain = icub3_rig().headset_from_eye(Eye::Left, &straight);
    assert!((h.translation - plain.translation).length() < 1e-12);
    // A ray to the point drawn at image (0.1, 0) meets the quad there.
    let point = rig.quad_point_in_headset(Eye::Left, &straight, DVec2::new(0.1, 0.0));
    let origin = rig.eye_position(Eye::Left);
    let hit = rig
        .hit(Eye::Left, &straight, &Ray::new(origin, point - origin))
        .unwrap();
    assert!((hit - DVec2::new(0.1, 0.0)).length() < 1e-12, "{hit}");
    // That point lies up-right of the centre in the headset frame.
    let d = point - plain.translation;
    assert_close(d.x, 0.1 * roll.cos(), 1e-12, "x");
    assert_close(d.y, 0.1 * roll.sin(), 1e-12, "y");
}
