//! The velocity law (eqs. 5-8) and saturation, by hand and under hostile input.

use crate::support::{assert_close, icub3_control_params, icub3_rig};
use gazexr_core::saturation::saturate_deg_s;
use gazexr_core::{
    Controller, DeadZoneState, JointAngles, JointVelocities, Ray, Stereo, StereoRig,
};
use glam::DVec3;
use proptest::prelude::*;

/// A controller with the dead zone released at once (T = 0).
fn released_controller() -> (StereoRig, Controller) {
    let mut params = icub3_control_params();
    params.deadzone.release_s = 0.0;
    let controller = Controller::new(params, icub3_rig());
    (icub3_rig(), controller)
}

/// A ray from the fictitious camera's centre that hits the straight-ahead
/// quad of that eye at (x, y) on it.
fn ray_to(rig: &StereoRig, eye: gazexr_core::Eye, x: f64, y: f64) -> Ray {
    let origin = rig.eye_position(eye);
    Ray::new(origin, DVec3::new(x, y, rig.depth_m))
}

#[test]
fn velocity_law_by_hand() {
    let (rig, mut controller) = released_controller();
    use gazexr_core::Eye::{Left, Right};
    // Left hit (0.30, 0.40): ‖p‖ = 0.5, p̄ = (1 − 0.02/0.5)·p = 0.96·p = (0.288, 0.384).
    // Right hit (0.0, −0.25): p̄ = (1 − 0.08)·p = (0, −0.23).
    let gaze = Stereo::new(
        Some(ray_to(&rig, Left, 0.30, 0.40)),
        Some(ray_to(&rig, Right, 0.0, -0.25)),
    );
    let out = controller.tick(0.0, &gaze, &JointAngles::default());
    assert_eq!(
        out.deadzone,
        Stereo::new(DeadZoneState::Move, DeadZoneState::Move)
    );
    // Eq. 5 with k = 2, |pz| = 0.8 (rad/s):
    let (k, z): (f64, f64) = (2.0, 0.8);
    let tilt_l = k * 0.384 / z;
    let tilt_r = k * -0.23 / z;
    let axial_l = -k * 0.288 / z;
    let axial_r = -k * 0.0 / z;
    // Eqs. 6-8.
    let tilt = (tilt_r + tilt_l) / 2.0;
    let version = -(axial_r + axial_l) / 2.0;
    let vergence = axial_r - axial_l;
    let u = out.unsaturated;
    assert_close(u.tilt_deg_s, tilt.to_degrees(), 1e-9, "tilt");
    assert_close(u.version_deg_s, version.to_degrees(), 1e-9, "version");
    assert_close(u.vergence_deg_s, vergence.to_degrees(), 1e-9, "vergence");
    // Hits as the trace reports them.
    let hit = out.hit_m.left.unwrap();
    assert_close(hit.x, 0.30, 1e-12, "hit x");
    assert_close(hit.y, 0.40, 1e-12, "hit y");
}

#[test]
fn looking_up_right_moves_the_eyes_up_right() {
    let (rig, mut controller) = released_controller();
    let gaze = Stereo::from_fn(|eye| Some(ray_to(&rig, eye, 0.2, 0.15)));
    let out = controller.tick(0.0, &gaze, &JointAngles::default());
    assert!(out.command.tilt_deg_s > 0.0, "up: + tilt");
    assert!(out.command.version_deg_s > 0.0, "right: + version");
    assert_close(
        out.command.vergence_deg_s,
        0.0,
        1e-9,
        "same on both eyes: no vergence",
    );
}

#[test]
fn saturation_by_hand() {
    // Far from the limits the command passes (vmax 20, K 10/deg).
    assert_close(
        saturate_deg_s(12.0, 0.0, [-20.0, 20.0], 20.0, 10.0),
        12.0,
        1e-12,
        "free",
    );
    assert_close(
        saturate_deg_s(50.0, 0.0, [-20.0, 20.0], 20.0, 10.0),
        20.0,
        1e-9,
        "vmax",
    );
    // 0.05° below the upper limit: hi = 20·tanh(0.5).
    let hi = 20.0 * 0.5f64.tanh();
    assert_close(
        saturate_deg_s(15.0, 19.95, [-20.0, 20.0], 20.0, 10.0),
        hi,
        1e-12,
        "near the limit",
    );
    // Away from the limit stays allowed near it.
    assert_close(
        saturate_deg_s(-15.0, 19.95, [-20.0, 20.0], 20.0, 10.0),
        -15.0,
        1e-12,
        "away",
    );
    // Beyond the limit pushes back: hi = 20·tanh(−10) < 0.
    let v = saturate_deg_s(5.0, 21.0, [-20.0, 20.0], 20.0, 10.0);
    assert_close(v, 20.0 * (-10.0f64).tanh(), 1e-12, "beyond");
    assert!(v < 0.0);
    assert_eq!(
        saturate_deg_s(f64::NAN, 0.0, [-20.0, 20.0], 20.0, 10.0),
        0.0
    );
    assert_eq!(
        saturate_deg_s(5.0, f64::INFINITY, [-20.0, 20.0], 20.0, 10.0),
        0.0
    );
}

fn hostile_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => -2.0..2.0f64,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(0.0),
        1 => Just(1e12),
        1 => Just(-1e12),
        1 => Just(1e300),
    ]
}

fn hostile_ray() -> impl Strategy<Value = Option<Ray>> {
    prop_oneof![
        1 => Just(None),
        6 => (hostile_f64(), hostile_f64(), hostile_f64(), hostile_f64(), hostile_f64(), hostile_f64())
            .prop_map(|(a, b, c, d, e, f)| Some(Ray::new(DVec3::new(a * 0.05, b * 0.05, c * 0.05), DVec3::new(d, e, f)))),
    ]
}

fn encoder() -> impl Strategy<Value = f64> {
    prop_oneof![8 => -60.0..60.0f64, 1 => Just(f64::NAN), 1 => Just(f64::INFINITY), 1 => Just(1e12)]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]
    /// Whatever comes in: finite commands within ±vmax, and never further past a limit.
    #[test]
    fn commands_are_finite_bounded_and_respect_limits(
        rays in proptest::collection::vec((hostile_ray(), hostile_ray()), 1..40),
        q in (encoder(), encoder(), encoder()),
        release_s in prop_oneof![Just(0.0), Just(0.5)],
    ) {
        let mut params = icub3_control_params();
        params.deadzone.release_s = release_s;
        let mut controller = Controller::new(params, icub3_rig());
        let measured = JointAngles::new(q.0, q.1, q.2);
        let limits = params.limits.as_array();
        let vmax = params.max_velocity_deg_s;
        for (i, (l, r)) in rays.into_iter().enumerate() {
            let out = controller.tick(i as f64 * 0.01, &Stereo::new(l, r), &measured);
            let v = out.command.as_array();
            let q = measured.as_array();
            for j in 0..3 {
                prop_assert!(v[j].is_finite(), "joint {j}: {}", v[j]);
                prop_assert!(v[j].abs() <= vmax, "joint {j}: {} beyond vmax", v[j]);
                if q[j] >= limits[j][1] { prop_assert!(v[j] <= 0.0, "pushes past the upper limit: q {} v {}", q[j], v[j]); }
                if q[j] <= limits[j][0] { prop_assert!(v[j] >= 0.0, "pushes past the lower limit: q {} v {}", q[j], v[j]); }
            }
            if !measured.is_finite() {
                prop_assert_eq!(out.command, JointVelocities::ZERO);
            }
        }
    }
}

/// DESIGN §8: with the gaze held inside the dead zone, the command is the
/// counter-rotation alone, even beyond the gaze's 20°/s bound (the reflex is
/// not cut by the smoothness bound); it still fades to zero at a limit.
#[test]
fn the_counter_rotation_passes_through_the_hold_beyond_the_gaze_speed_bound() {
    use gazexr_core::{Eye, NeckFrame};
    let rig = icub3_rig();
    let mut controller = Controller::new(icub3_control_params(), rig);
    let gaze = Stereo::from_fn(|eye: Eye| Some(ray_to(&rig, eye, 0.0, 0.0)));
    let frame = NeckFrame {
        head_from_neck: glam::DQuat::IDENTITY,
        counter_rate: JointVelocities::new(-30.0, 80.0, 0.0),
        world_from_head: glam::DQuat::IDENTITY,
        ..NeckFrame::NONE
    };
    let out = controller.tick_on(
        0.0,
        &gaze,
        Stereo::new(0.0, 0.0),
        &JointAngles::default(),
        &frame,
    );
    assert_eq!(out.deadzone.left, DeadZoneState::Hold);
    // tanh(10·20) = 1 and tanh(10·25) = 1: full speed, the gaze adds nothing.
    assert_close(out.command.tilt_deg_s, -30.0, 1e-9, "tilt");
    assert_close(out.command.version_deg_s, 80.0, 1e-9, "version");
    assert_eq!(out.command.vergence_deg_s, 0.0);
    // At the version limit (25°) nothing pushes further.
    let at_limit = JointAngles::new(0.0, 25.0, 0.0);
    let out = controller.tick_on(0.01, &gaze, Stereo::new(0.01, 0.01), &at_limit, &frame);
    assert_close(out.command.version_deg_s, 0.0, 1e-9, "version at the limit");
}

/// The quads turned by the neck: a ray along the turned camera's axis hits
/// the quad's centre; the same ray against head-locked quads does not.
#[test]
fn the_gaze_meets_quads_posed_on_the_neck() {
    use gazexr_core::{Eye, NeckAngles, NeckFrame};
    let rig = icub3_rig();
    let neck = NeckAngles {
        pitch_deg: 0.0,
        roll_deg: 0.0,
        yaw_deg: 20.0,
    };
    let frame = NeckFrame {
        head_from_neck: neck.rotation(),
        counter_rate: JointVelocities::ZERO,
        world_from_head: glam::DQuat::IDENTITY,
        ..NeckFrame::NONE
    };
    let axis = neck.rotation() * DVec3::NEG_Z;
    let gaze = Stereo::from_fn(|eye: Eye| Some(Ray::new(rig.eye_position(eye), axis)));
    let mut controller = Controller::new(icub3_control_params(), rig);
    let on = controller.tick_on(
        0.0,
        &gaze,
        Stereo::new(0.0, 0.0),
        &JointAngles::default(),
        &frame,
    );
    let [x, y] = on.hit_m.left.unwrap().to_array();
    assert!(x.abs() < 1e-12 && y.abs() < 1e-12, "({x}, {y})");
    let off = controller.tick(0.01, &gaze, &JointAngles::default());
    // 20° left on a quad at 0.8 m: x = −0.8·tan 20° = −0.291 m.
    assert_close(
        off.hit_m.left.unwrap().x,
        -0.8 * 20f64.to_radians().tan(),
        1e-9,
        "head-locked hit",
    );
}

/// With the gaze's rate against the reflex, the gaze keeps its own bound:
/// the command never exceeds vmax + |counter-rate|.
#[test]
fn the_gaze_keeps_its_own_bound_against_the_counter_rotation() {
    use gazexr_core::{Eye, NeckFrame};
    let (rig, mut controller) = released_controller();
    // Far right on both quads: the gaze asks for a fast turn right (version +).
    let gaze = Stereo::from_fn(|eye: Eye| Some(ray_to(&rig, eye, 0.6, 0.0)));
    let frame = NeckFrame {
        head_from_neck: glam::DQuat::IDENTITY,
        counter_rate: JointVelocities::new(0.0, -100.0, 0.0),
        world_from_head: glam::DQuat::IDENTITY,
        ..NeckFrame::NONE
    };
    let out = controller.tick_on(
        0.0,
        &gaze,
        Stereo::new(0.0, 0.0),
        &JointAngles::default(),
        &frame,
    );
    // Gaze +20 (its bound) plus the reflex's −100: −80, not −100 + 2·100.
    assert_close(out.command.version_deg_s, 20.0 - 100.0, 1e-9, "version");
    let frame = NeckFrame {
        counter_rate: JointVelocities::new(0.0, 100.0, 0.0),
        ..frame
    };
    let out = controller.tick_on(
        0.01,
        &gaze,
        Stereo::new(0.01, 0.01),
        &JointAngles::default(),
        &frame,
    );
    assert!(
        out.command.version_deg_s <= 20.0 + 100.0 + 1e-9,
        "{:?}",
        out.command
    );
}

/// A ray held over a blink stays where it was in the room while the head
/// turns (world-locked quads): it is not dragged with the head.
#[test]
fn a_held_ray_stays_in_the_room_while_the_head_turns() {
    use gazexr_core::{Eye, NeckFrame};
    let rig = icub3_rig();
    let mut controller = Controller::new(icub3_control_params(), rig);
    let ahead = Stereo::from_fn(|eye: Eye| Some(ray_to(&rig, eye, 0.0, 0.0)));
    let still = NeckFrame::NONE;
    controller.tick_on(
        0.0,
        &ahead,
        Stereo::new(0.0, 0.0),
        &JointAngles::default(),
        &still,
    );
    // A blink while the head has turned 10° left, the neck still at 0.
    let head = glam::DQuat::from_rotation_y(10f64.to_radians());
    let turned = NeckFrame {
        head_from_neck: head.inverse(),
        counter_rate: JointVelocities::ZERO,
        world_from_head: head,
        ..NeckFrame::NONE
    };
    let blink = Stereo::new(None, None);
    let out = controller.tick_on(
        0.1,
        &blink,
        Stereo::new(0.0, 0.0),
        &JointAngles::default(),
        &turned,
    );
    // The held ray still points at the room's straight ahead: the centre.
    let [x, y] = out.hit_m.left.expect("held over").to_array();
    assert!(x.abs() < 1e-9 && y.abs() < 1e-9, "({x}, {y})");
}

/// DESIGN §8 at the sample's own time: a sample taken 20 ms ago, with the
/// head then 2.4° to the right of where it is now (120°/s), meets the quads
/// where that line of sight meets them now: the ray turned by `h_now⁻¹·h_then`.
/// Put in with the tick's head instead, it would miss by the 2.4°.
#[test]
fn an_old_sample_meets_the_quads_with_the_head_it_was_taken_in() {
    use gazexr_core::{Eye, NeckFrame};
    let rig = icub3_rig();
    let deg = |d: f64| d.to_radians();
    let (head_then, head_now) = (
        glam::DQuat::from_rotation_y(deg(-2.4)),
        glam::DQuat::IDENTITY,
    );
    let seen = Stereo::from_fn(|eye: Eye| Some(ray_to(&rig, eye, 0.05, 0.02)));
    let frame = NeckFrame {
        world_from_head: head_now,
        world_from_head_at_sample: Some(Stereo::new(head_then, head_then)),
        ..NeckFrame::NONE
    };
    let mut controller = Controller::new(icub3_control_params(), rig);
    let out = controller.tick_on(
        1.0,
        &seen,
        Stereo::new(0.98, 0.98),
        &JointAngles::default(),
        &frame,
    );
    // Independently: each eye's ray turned into the head now, intersected.
    let turn = head_now.inverse() * head_then;
    for eye in Eye::BOTH {
        let ray = seen[eye].unwrap();
        let expected = rig
            .hit(
                eye,
                &JointAngles::default().to_eye_angles(),
                &Ray::new(ray.origin, turn * ray.direction),
            )
            .expect("on the quad");
        let got = out.hit_m[eye].expect("a hit");
        assert!(
            (got - expected).length() < 1e-12,
            "{eye:?}: {got} vs {expected}"
        );
        let fresh = rig
            .hit(eye, &JointAngles::default().to_eye_angles(), &ray)
            .unwrap();
        // The head's 2.4° at 0.8 m: about 33 mm apart on the quad.
        assert!(
            (fresh - expected).length() > 0.03,
            "{eye:?}: {fresh} vs {expected}"
        );
    }
}

/// With each eye's image turned and rolled (the operator's fusion
/// offsets), looking at where a far target is drawn still brings each
/// camera's axis onto the target: offsets move the picture, not the aim.
#[test]
fn offsets_and_roll_still_centre_what_the_operator_looks_at() {
    use gazexr_core::{Eye, ImageOffset};
    let mut rig = icub3_rig();
    rig.offsets = Stereo::new(
        ImageOffset {
            azimuth_rad: 0.15,
            elevation_rad: -0.05,
            roll_rad: 0.3,
        },
        ImageOffset {
            azimuth_rad: 0.12,
            elevation_rad: -0.03,
            roll_rad: -0.2,
        },
    );
    let mut params = icub3_control_params();
    params.deadzone.release_s = 0.0;
    // A small dead zone (0.14°), so that an aim off by the offsets shows.
    params.deadzone.radius_m = 0.002;
    let mut controller = Controller::new(params, rig);
    // A far target 8° left, 5° up of the robot's straight ahead.
    let target = glam::DQuat::from_rotation_y(8f64.to_radians())
        * glam::DQuat::from_rotation_x(5f64.to_radians())
        * DVec3::NEG_Z;
    let mut angles = JointAngles::default();
    let dt = 0.01;
    for k in 0..3000 {
        let eyes = angles.to_eye_angles();
        // Where each camera's image shows the target, and the ray from the
        // operator's eye to that point as the quad is drawn.
        let gaze = Stereo::from_fn(|eye: Eye| {
            let on_quad = rig.shown_on_quad(eye, &eyes, target)?;
            let point = rig.quad_point_in_headset(eye, &eyes, on_quad);
            let origin = rig.eye_position(eye);
            Some(Ray::new(origin, point - origin))
        });
        let out = controller.tick(k as f64 * dt, &gaze, &angles);
        let v = out.command;
        angles = JointAngles::new(
            angles.tilt_deg + v.tilt_deg_s * dt,
            angles.version_deg + v.version_deg_s * dt,
            angles.vergence_deg + v.vergence_deg_s * dt,
        );
    }
    let eyes = angles.to_eye_angles();
    for eye in Eye::BOTH {
        let axis =
            gazexr_core::geometry::eye_rotation(eyes.tilt_rad, eyes.axial(eye)) * DVec3::NEG_Z;
        let off_deg = axis.angle_between(target).to_degrees();
        // The offsets are 7-9°; the dead zone is 0.002 m at 0.8 m: 0.143°.
        assert!(
            off_deg < 0.15,
            "{eye:?}: camera axis {off_deg:.3}° from the target"
        );
    }
}

/// A mono robot: both eyes follow the one camera's hit (that eye's ray on
/// that camera's quad), so the operator's two lines of sight, which meet
/// the one image at points apart by their parallax, never drive vergence.
#[test]
fn a_mono_robot_turns_both_eyes_by_its_one_cameras_hit() {
    use gazexr_core::Eye;
    let mut rig = icub3_rig();
    rig.mono = Some(Eye::Left);
    let mut params = icub3_control_params();
    params.deadzone.release_s = 0.0;
    let mut controller = Controller::new(params, rig);
    // Both lines of sight on a point 0.5 m away, 20° left and 5° up: with
    // two cameras they would converge the eyes on it.
    let point = 0.5
        * (glam::DQuat::from_rotation_y(20f64.to_radians())
            * glam::DQuat::from_rotation_x(5f64.to_radians())
            * DVec3::NEG_Z);
    let gaze = Stereo::from_fn(|eye: Eye| {
        let origin = rig.eye_position(eye);
        Some(Ray::new(origin, point - origin))
    });
    let mut two = Controller::new(params, icub3_rig());
    let stereo = two.tick(0.0, &gaze, &JointAngles::default()).unsaturated;
    assert!(stereo.vergence_deg_s > 1.0, "two cameras: {stereo:?}");
    let out = controller.tick(0.0, &gaze, &JointAngles::default());
    let (l, r) = (out.hit_m.left.unwrap(), out.hit_m.right.unwrap());
    assert_eq!(l, r, "both eyes take the left camera's hit");
    assert!(l.x < -0.05, "left of centre: {l}");
    let u = out.unsaturated;
    assert_eq!(u.vergence_deg_s, 0.0);
    assert!(u.version_deg_s < -1.0 && u.tilt_deg_s > 0.1, "{u:?}");
    // Both quads are the left camera's size.
    assert_eq!(rig.quad_size_m(Eye::Right), rig.quad_size_m(Eye::Left));
}
