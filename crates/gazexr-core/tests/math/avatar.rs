//! DESIGN §10: the joypad's order, the jump filter, the held pose and the
//! root aligned to the head, against hand-computed cases.

use gazexr_core::avatar::custom::{CustomPose, EulerOrder};
use gazexr_core::avatar::joypad::{DeviceInputs, Joypad, Profile};
use gazexr_core::avatar::poses::{
    root_aligned_to, Held, JumpChecks, JumpFilter, PoseHold, TrackedPose,
};
use gazexr_core::avatar::{hand_joint_frame, tracker_frame, Hand};
use glam::{DQuat, DVec3};
use proptest::prelude::*;

fn read(profile: Profile, hand: Option<Hand>) -> DeviceInputs {
    DeviceInputs::zero(&profile.inputs(hand))
}

#[test]
fn the_joypad_is_left_right_then_trackers_in_the_device_s_order() {
    let mut left = read(Profile::OculusTouch, Some(Hand::Left));
    let mut right = read(Profile::OculusTouch, Some(Hand::Right));
    let mut waist = read(Profile::ViveTracker, None);
    // Left: menu x y stick; right: a b stick; tracker: menu trigger squeeze trackpad.
    assert_eq!(
        (left.buttons.len(), right.buttons.len(), waist.buttons.len()),
        (4, 3, 4)
    );
    right.buttons[0] = true; // A
    waist.buttons[3] = true; // the tracker's trackpad click
    left.axes[1] = 0.25; // left squeeze
    right.axes[0] = 0.75; // right trigger
    right.sticks[0] = [0.5, -1.0];
    let joypad = Joypad::assemble(&[left.clone(), right.clone(), waist.clone()], false);
    assert_eq!(
        joypad.buttons,
        [0., 0., 0., 0., 1., 0., 0., 0., 0., 0., 1.],
        "A is button 4, the tracker's trackpad 10"
    );
    assert_eq!(joypad.axes, [0.0, 0.25, 0.75, 0.0, 0.0]);
    assert_eq!(joypad.sticks, [[0.0, 0.0], [0.5, -1.0], [0.0, 0.0]]);
    // stick_as_axis: no sticks, each two axes after the axes.
    let flat = Joypad::assemble(&[left, right, waist], true);
    assert!(flat.sticks.is_empty());
    assert_eq!(
        flat.axes,
        [0.0, 0.25, 0.75, 0.0, 0.0, 0.0, 0.0, 0.5, -1.0, 0.0, 0.0]
    );
    assert!(flat.shape_differs(&joypad));
}

#[test]
fn a_runtime_s_glitch_reaches_no_module_as_more_than_full_scale() {
    let mut right = read(Profile::HtcVive, Some(Hand::Right));
    right.axes[0] = f64::NAN;
    right.sticks[0] = [3.0, f64::NEG_INFINITY];
    let j = Joypad::assemble(&[right], false);
    assert_eq!(j.axes, [0.0]);
    assert_eq!(j.sticks, [[1.0, 0.0]]);
}

#[test]
fn profiles_names_and_frames_are_the_device_s() {
    for p in Profile::ALL {
        assert_eq!(Profile::from_path(p.path()), Some(p));
    }
    assert_eq!(Profile::OculusTouch.tag(), "oculus_touch_controller");
    assert_eq!(Profile::ViveTracker.tag(), "htc_vive_tracker");
    // The Index (which the device does not bind): A is button 0 on either hand.
    assert_eq!(
        Profile::ValveIndex.inputs(Some(Hand::Left)).buttons[0],
        "/input/a/click"
    );
    assert_eq!(tracker_frame("left_foot"), "vive_tracker_left_foot_pose");
    assert_eq!(
        hand_joint_frame(Hand::Right, "index_tip"),
        "openxr_right_hand_joint_index_tip"
    );
}

fn still(x: f64) -> TrackedPose {
    TrackedPose {
        linear_m_s: Some(DVec3::ZERO),
        angular_rad_s: Some(DVec3::ZERO),
        ..TrackedPose::at(DVec3::new(x, 1.5, 0.0), DQuat::IDENTITY)
    }
}

#[test]
fn a_half_metre_glitch_is_held_and_motion_passes() {
    let mut f = JumpFilter::new(JumpChecks::default());
    let period = 0.011;
    assert_eq!(f.filter(0.0, still(0.0)), still(0.0));
    // 5 cm a frame passes.
    assert_eq!(f.filter(period, still(0.05)).position_m.x, 0.05);
    // A 0.5 m glitch: held where it was.
    let glitch = f.filter(2.0 * period, still(0.55));
    assert_eq!(glitch.position_m.x, 0.05);
    // Back: passes.
    assert_eq!(f.filter(3.0 * period, still(0.06)).position_m.x, 0.06);
    // A fast hand (8 m/s, said by its velocity): a 9 cm step is 2 mm from
    // where its velocity takes it in a frame, no jump.
    let fast = TrackedPose {
        linear_m_s: Some(DVec3::new(8.0, 0.0, 0.0)),
        ..still(0.06)
    };
    f.filter(4.0 * period, fast);
    assert_eq!(f.filter(5.0 * period, still(0.15)).position_m.x, 0.15);
    // A turn of 0.6 rad in a frame is a jump; 0.3 is not.
    let turned = |a: f64| TrackedPose {
        rotation: DQuat::from_rotation_y(a),
        ..still(0.15)
    };
    assert_eq!(
        f.filter(6.0 * period, turned(0.3)).rotation,
        DQuat::from_rotation_y(0.3)
    );
    let held = f.filter(7.0 * period, turned(0.9)).rotation;
    assert_eq!(held, DQuat::from_rotation_y(0.3));
}

#[test]
fn a_jump_that_lasts_converges_then_is_taken() {
    let checks = JumpChecks::default();
    let mut f = JumpFilter::new(checks);
    f.filter(0.0, still(0.0));
    let (mut t, mut x) = (0.0, 0.0);
    // The tracker now says 1 m away, every frame for 10 s.
    while t < 10.0 {
        t += checks.period_s;
        let prev = x;
        x = f.filter(t, still(1.0)).position_m.x;
        if t < checks.expiration_s - 1e-9 {
            assert_eq!(x, 0.0, "held before the expiration, at {t}");
        } else if x < 1.0 && prev > 0.0 {
            // Converging: 5 % of what is left each frame.
            let want = prev + 0.05 * (1.0 - prev);
            assert!((x - want).abs() < 1e-9, "{x} vs {want} at {t}");
        }
    }
    assert!((x - 1.0).abs() < 1e-9, "taken after 8 s: {x}");
}

#[test]
fn a_lost_pose_is_held_then_gone_after_the_timeout_and_back_when_tracked() {
    let mut h = PoseHold::new(30.0);
    assert_eq!(h.step(0.0, None), Held::Gone, "never tracked");
    let p = still(0.2);
    assert_eq!(h.step(1.0, Some(p)), Held::Fresh(p));
    assert_eq!(h.step(2.0, None), Held::Last(p));
    let nan = TrackedPose::at(DVec3::NAN, DQuat::IDENTITY);
    assert_eq!(
        h.step(20.0, Some(nan)),
        Held::Last(p),
        "an insane pose is none"
    );
    assert_eq!(h.step(32.0, None), Held::Last(p));
    assert_eq!(h.step(32.01, None), Held::Gone);
    assert_eq!(h.step(40.0, None), Held::Gone);
    let q = still(0.3);
    assert_eq!(h.step(41.0, Some(q)), Held::Fresh(q));
    assert_eq!(h.step(42.0, None), Held::Last(q));
}

#[test]
fn the_root_takes_the_head_s_y_angle_and_position_and_stays_level() {
    // R = Rx(a)·Rz(b)·Ry(c): the device's decomposition gives c back.
    let (a, b, c) = (0.3_f64, -0.2_f64, 0.7_f64);
    let rotation =
        DQuat::from_rotation_x(a) * DQuat::from_rotation_z(b) * DQuat::from_rotation_y(c);
    let head = TrackedPose::at(DVec3::new(0.1, 1.6, -0.3), rotation);
    let root = root_aligned_to(&head).unwrap();
    assert_eq!(root.position_m, head.position_m);
    assert!(root.rotation.angle_between(DQuat::from_rotation_y(c)) < 1e-7);
    // Level: the root's up is the world's.
    assert!((root.rotation * DVec3::Y).distance(DVec3::Y) < 1e-12);
    assert!(root_aligned_to(&TrackedPose::at(
        DVec3::ZERO,
        DQuat::from_xyzw(0.0, 0.0, 0.0, 0.0)
    ))
    .is_none());
}

#[test]
fn a_custom_pose_keeps_the_numbered_components_of_the_parent_moved_by_its_offset() {
    // The parent: R = Rx(a)·Ry(b)·Rz(c), built axis by axis.
    let (a, b, c) = (0.4_f64, -0.3_f64, 1.1_f64);
    let parent_rotation =
        DQuat::from_rotation_x(a) * DQuat::from_rotation_y(b) * DQuat::from_rotation_z(c);
    let parent_position = DVec3::new(0.2, 1.5, -0.4);
    let xyz = EulerOrder::parse("xyz").unwrap();
    // Every angle numbered: an offset in the parent's frame, R·Rx·Ry·Rz.
    let numbered = CustomPose {
        order: xyz,
        position_m: [Some(0.1), None, Some(-0.2)],
        angles_rad: [Some(0.05), Some(-0.1), Some(0.2)],
    };
    let (position, rotation) = numbered.from_parent(parent_position, parent_rotation);
    // Independently: the offset through the parent's matrix, y dropped.
    let m = glam::DMat3::from_quat(parent_rotation);
    let moved = parent_position + m.col(0) * 0.1 + m.col(2) * -0.2;
    assert!((position - DVec3::new(moved.x, 0.0, moved.z)).length() < 1e-12);
    let expected = parent_rotation
        * DQuat::from_rotation_x(0.05)
        * DQuat::from_rotation_y(-0.1)
        * DQuat::from_rotation_z(0.2);
    assert!(
        rotation.angle_between(expected) < 1e-7,
        "{rotation} vs {expected}"
    );

    // Every angle `*`: the parent's rotation cancelled, the root's orientation.
    let stars = CustomPose {
        order: EulerOrder::parse("ZYX").unwrap(),
        position_m: [None; 3],
        angles_rad: [None; 3],
    };
    let (p, r) = stars.from_parent(parent_position, parent_rotation);
    assert_eq!(p, DVec3::ZERO);
    assert!(r.angle_between(DQuat::IDENTITY) < 1e-7, "{r}");

    // A `*` angle is that angle of the parent's inverse: for a parent turned
    // about y alone, xyz's angles of its inverse are (0, −b, 0).
    let mixed = CustomPose {
        order: xyz,
        position_m: [Some(0.0); 3],
        angles_rad: [Some(0.1), None, None],
    };
    let turned = DQuat::from_rotation_y(0.6);
    let (_, r) = mixed.from_parent(DVec3::ZERO, turned);
    let expected = turned * DQuat::from_rotation_x(0.1) * DQuat::from_rotation_y(-0.6);
    assert!(r.angle_between(expected) < 1e-7, "{r} vs {expected}");

    // A static pose is its offsets alone.
    let (p, r) = numbered.offsets();
    assert_eq!(p, DVec3::new(0.1, 0.0, -0.2));
    let expected =
        DQuat::from_rotation_x(0.05) * DQuat::from_rotation_y(-0.1) * DQuat::from_rotation_z(0.2);
    assert!(r.angle_between(expected) < 1e-7);
    assert!(
        numbered.has_star()
            && !CustomPose {
                position_m: [Some(0.0); 3],
                ..numbered.clone()
            }
            .has_star()
    );
}

#[test]
fn a_custom_pose_s_offsets_change_over_rpc_and_a_star_stays_one() {
    let mut pose = CustomPose {
        order: EulerOrder::parse("xyz").unwrap(),
        position_m: [Some(0.0), None, Some(0.0)],
        angles_rad: [None, Some(0.0), None],
    };
    pose.set_position([1.0, 2.0, 3.0]);
    pose.set_angles([0.1, 0.2, 0.3]);
    assert_eq!(pose.position_m, [Some(1.0), None, Some(3.0)]);
    assert_eq!(pose.angles_rad, [None, Some(0.2), None]);
    let (p, r) = pose.from_parent(DVec3::ZERO, DQuat::IDENTITY);
    assert_eq!(p, DVec3::new(1.0, 0.0, 3.0));
    assert!(r.angle_between(DQuat::from_rotation_y(0.2)) < 1e-7);
    for bad in ["xy", "xxy", "xyw", "abc", "xyzx", "zyz", "xyx"] {
        assert!(EulerOrder::parse(bad).is_err(), "{bad}");
    }
}

proptest! {
    /// Whatever sane poses come in, jumping or not, what goes out is sane.
    #[test]
    fn the_filter_never_passes_nan_from_sane_inputs(steps in proptest::collection::vec((-5.0f64..5.0, -3.0f64..3.0), 1..200)) {
        let mut f = JumpFilter::new(JumpChecks::default());
        let mut t = 0.0;
        for (x, yaw) in steps {
            t += 0.011;
            let out = f.filter(t, TrackedPose::at(DVec3::new(x, 0.0, 0.0), DQuat::from_rotation_y(yaw)));
            prop_assert!(out.is_sane());
        }
    }
}
