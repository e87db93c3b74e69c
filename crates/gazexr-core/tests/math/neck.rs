//! The head and neck chains of shared/DESIGN.md §8 against matrices
//! written out by hand, the retargeting and its limits, hostile head
//! poses, and the eyes' counter-rotation closed over one neck step.

use gazexr_core::neck::{
    as_rotation, counter_rotation, head_relative, neck_command, retarget, HeadAngles, HeadGate,
    NeckAngles, NeckLimits, NeckVelocities,
};
use gazexr_core::{Eye, JointAngles};
use glam::{DMat3, DQuat, DVec3};
use proptest::prelude::*;

fn rx(deg: f64) -> DMat3 {
    let (s, c) = deg.to_radians().sin_cos();
    DMat3::from_cols_array(&[1.0, 0.0, 0.0, 0.0, c, s, 0.0, -s, c])
}
fn ry(deg: f64) -> DMat3 {
    let (s, c) = deg.to_radians().sin_cos();
    DMat3::from_cols_array(&[c, 0.0, -s, 0.0, 1.0, 0.0, s, 0.0, c])
}
fn rz(deg: f64) -> DMat3 {
    let (s, c) = deg.to_radians().sin_cos();
    DMat3::from_cols_array(&[c, s, 0.0, -s, c, 0.0, 0.0, 0.0, 1.0])
}

fn close(a: DMat3, b: DMat3) -> bool {
    a.to_cols_array()
        .iter()
        .zip(b.to_cols_array())
        .all(|(x, y)| (x - y).abs() < 1e-9)
}

#[test]
fn signs_are_the_eyes_signs() {
    let ahead = DVec3::new(0.0, 0.0, -1.0);
    let head = |yaw, pitch, roll| {
        HeadAngles {
            yaw_deg: yaw,
            pitch_deg: pitch,
            roll_deg: roll,
        }
        .rotation()
    };
    // Yaw + turns the face left (−x), pitch + up (+y).
    assert!((head(30.0, 0.0, 0.0) * ahead).x < -0.49);
    assert!((head(0.0, 30.0, 0.0) * ahead).y > 0.49);
    // Roll + puts the left ear (−x) down.
    assert!((head(0.0, 0.0, 30.0) * DVec3::NEG_X).y < -0.49);
    let neck = NeckAngles {
        pitch_deg: 0.0,
        roll_deg: 0.0,
        yaw_deg: 30.0,
    };
    assert!((neck.rotation() * ahead).x < -0.49);
}

proptest! {
    #[test]
    fn chains_are_the_hand_written_products(
        a in -170.0..170.0f64, b in -80.0..80.0f64, c in -170.0..170.0f64,
    ) {
        let head = HeadAngles { yaw_deg: a, pitch_deg: b, roll_deg: c };
        prop_assert!(close(DMat3::from_quat(head.rotation()), ry(a) * rx(b) * rz(c)));
        let neck = NeckAngles { pitch_deg: a, roll_deg: b, yaw_deg: c };
        prop_assert!(close(DMat3::from_quat(neck.rotation()), rx(a) * rz(b) * ry(c)));
        // And back: inside the chains' ranges, the angles come back.
        let back = HeadAngles::from_rotation(head.rotation());
        prop_assert!((back.yaw_deg - a).abs() < 1e-6 && (back.pitch_deg - b).abs() < 1e-6
            && (back.roll_deg - c).abs() < 1e-6, "{back:?}");
        let back = NeckAngles::from_rotation(neck.rotation());
        prop_assert!((back.pitch_deg - a).abs() < 1e-6 && (back.roll_deg - b).abs() < 1e-6
            && (back.yaw_deg - c).abs() < 1e-6, "{back:?}");
    }

    #[test]
    fn the_retargeted_neck_is_the_head_where_the_limits_allow_and_never_beyond(
        q in prop::array::uniform4(-1.0..1.0f64),
    ) {
        let q = DQuat::from_array(q);
        prop_assume!(q.length() > 0.1);
        let relative = q.normalize();
        let limits = NeckLimits::default();
        let neck = retarget(relative, &limits);
        for (x, [lo, hi]) in [
            (neck.pitch_deg, limits.pitch_deg),
            (neck.roll_deg, limits.roll_deg),
            (neck.yaw_deg, limits.yaw_deg),
        ] {
            prop_assert!((lo..=hi).contains(&x), "{neck:?}");
        }
        // Unclamped, the neck's chain gives back the head's rotation itself.
        let free = NeckAngles::from_rotation(relative);
        prop_assert!(free.rotation().angle_between(relative) < 1e-6);
    }
}

#[test]
fn a_head_turn_within_the_limits_is_the_necks_own_angles() {
    // A yaw-only turn is a yaw-only neck; yaw then pitch becomes the
    // neck's pitch-roll-yaw of the same rotation.
    let limits = NeckLimits::default();
    let yaw = retarget(ry_quat(25.0), &limits);
    assert!((yaw.yaw_deg - 25.0).abs() < 1e-9 && yaw.pitch_deg.abs() < 1e-9);
    let both = DQuat::from_mat3(&(ry(20.0) * rx(10.0)));
    let neck = retarget(both, &limits);
    // (acos near 1 resolves about 1e-8 rad.)
    assert!(neck.rotation().angle_between(both) < 1e-6, "{neck:?}");
    // Beyond the yaw limit: held at 45°.
    assert!((retarget(ry_quat(80.0), &limits).yaw_deg - 45.0).abs() < 1e-9);
}

fn ry_quat(deg: f64) -> DQuat {
    DQuat::from_rotation_y(deg.to_radians())
}

#[test]
fn hostile_head_poses_are_no_pose() {
    let unit = DQuat::IDENTITY;
    assert!(head_relative(unit, DQuat::from_xyzw(f64::NAN, 0.0, 0.0, 1.0)).is_none());
    assert!(head_relative(unit, DQuat::from_xyzw(0.0, 0.0, 0.0, 2.0)).is_none());
    assert!(head_relative(DQuat::from_xyzw(0.0, 0.0, 0.0, 0.0), unit).is_none());
    assert!(as_rotation(DQuat::from_xyzw(0.0, 0.0, 0.0, 1.0005)).is_some());
    // Non-finite angles command nothing.
    let nan = NeckAngles {
        pitch_deg: f64::NAN,
        ..NeckAngles::default()
    };
    let limits = NeckLimits::default();
    assert_eq!(
        neck_command(nan, NeckAngles::default(), &limits, 5.0, 120.0, 10.0),
        NeckVelocities::ZERO
    );
}

#[test]
fn a_flip_gives_no_head_sample_until_it_holds() {
    let mut gate = HeadGate::new(600.0);
    let dt = 0.01;
    assert!(gate.admit(0.0, DQuat::IDENTITY).is_some());
    // 3°/tick is 300°/s: taken.
    assert!(gate.admit(dt, ry_quat(3.0)).is_some());
    // A 180° flip in one tick: refused, and again while it holds...
    let flipped = ry_quat(183.0);
    let mut t = 2.0 * dt;
    assert!(gate.admit(t, flipped).is_none());
    let mut refused = 1;
    while t < 0.2 {
        t += dt;
        assert!(gate.admit(t, flipped).is_none());
        refused += 1;
    }
    // ... a glitch back to the true pose is taken at once ...
    assert!(gate.admit(t + dt, ry_quat(3.0)).is_some());
    // ... and a pose that holds for 0.25 s becomes the truth.
    let start = t + 2.0 * dt;
    let mut taken_at = None;
    for k in 0..40 {
        let t = start + k as f64 * dt;
        if gate.admit(t, flipped).is_some() {
            taken_at = Some(t - start);
            break;
        }
    }
    let taken_at = taken_at.expect("a held pose is taken in the end");
    assert!((0.25..0.3).contains(&taken_at), "{taken_at}");
    assert!(gate.refusals as usize >= refused);
}

#[test]
fn the_neck_law_is_proportional_then_saturated_and_fades_at_the_limits() {
    let limits = NeckLimits::default();
    let at = |yaw| NeckAngles {
        yaw_deg: yaw,
        ..NeckAngles::default()
    };
    let v = neck_command(at(2.0), at(0.0), &limits, 5.0, 120.0, 10.0);
    assert!((v.yaw_deg_s - 10.0).abs() < 1e-9, "{v:?}");
    let v = neck_command(at(40.0), at(0.0), &limits, 5.0, 120.0, 10.0);
    assert!((v.yaw_deg_s - 120.0).abs() < 1e-6, "{v:?}");
    // At the limit, toward it: nothing; beyond it: back.
    let v = neck_command(at(45.0), at(45.0), &limits, 5.0, 120.0, 10.0);
    assert_eq!(v.yaw_deg_s, 0.0);
    let v = neck_command(at(45.0), at(47.0), &limits, 5.0, 120.0, 10.0);
    assert!(v.yaw_deg_s < -100.0, "{v:?}");
}

proptest! {
    /// One tick of neck motion plus the counter-rotation leaves each
    /// camera's direction in the torso frame where it was (up to the
    /// tick's second-order terms and what roll takes).
    #[test]
    fn the_counter_rotation_holds_each_cameras_direction(
        pitch in -20.0..20.0f64, yaw in -40.0..40.0f64,
        v_pitch in -60.0..60.0f64, v_yaw in -120.0..120.0f64,
        tilt in -15.0..15.0f64, version in -20.0..20.0f64, vergence in 0.0..10.0f64,
    ) {
        let dt = 0.01;
        let neck = NeckAngles { pitch_deg: pitch, roll_deg: 0.0, yaw_deg: yaw };
        let v = NeckVelocities { pitch_deg_s: v_pitch, roll_deg_s: 0.0, yaw_deg_s: v_yaw };
        let eyes = JointAngles::new(tilt, version, vergence);
        let comp = counter_rotation(neck, v, &eyes.to_eye_angles(), dt);
        let eyes_next = JointAngles::new(
            tilt + comp.tilt_deg_s * dt,
            version + comp.version_deg_s * dt,
            vergence + comp.vergence_deg_s * dt,
        );
        for eye in [Eye::Left, Eye::Right] {
            let dir = |n: NeckAngles, j: JointAngles| {
                let e = j.to_eye_angles();
                // Written out: bRn · Rx(θt) · Ry(θa,e) · (0, 0, −1).
                DMat3::from_quat(n.rotation()) * rx(e.tilt_rad.to_degrees())
                    * ry(e.axial_rad[eye].to_degrees()) * DVec3::NEG_Z
            };
            let before = dir(neck, eyes);
            let moved = dir(neck.advanced(v, dt), eyes);
            let after = dir(neck.advanced(v, dt), eyes_next);
            let err_deg = before.angle_between(after).to_degrees();
            let uncompensated = before.angle_between(moved).to_degrees();
            // Tilt is shared, and the neck's roll (a pitch of the torso seen
            // from a yawed neck has some) turns a verged camera off its
            // line by about roll × sin(axial): a little is left, in
            // proportion to the vergence (1.5 % a degree; 4 % was seen at
            // 3.5° with the neck yawed 39°); with parallel eyes, nothing is.
            let bound = 1e-4 + uncompensated * (0.001 + 0.015 * vergence);
            prop_assert!(err_deg < bound, "{eye:?}: {err_deg}° left of {uncompensated}°");
        }
    }
}

#[test]
fn a_yaw_of_the_neck_is_undone_by_version_alone() {
    let eyes = JointAngles::new(0.0, 0.0, 0.0).to_eye_angles();
    let v = NeckVelocities {
        yaw_deg_s: 90.0,
        ..NeckVelocities::ZERO
    };
    let comp = counter_rotation(NeckAngles::default(), v, &eyes, 0.01);
    // Neck yaw + (left) is undone by the eyes turning right: version +90°/s.
    assert!((comp.version_deg_s - 90.0).abs() < 1e-6, "{comp:?}");
    assert!(comp.tilt_deg_s.abs() < 1e-9 && comp.vergence_deg_s.abs() < 1e-6);
    assert_eq!(
        counter_rotation(NeckAngles::default(), v, &eyes, 0.0),
        Default::default()
    );
}

/// A still neck asks nothing of the eyes, exactly: no rounding residue.
#[test]
fn a_still_neck_needs_no_counter_rotation_at_all() {
    use gazexr_core::neck::counter_rotation;
    use gazexr_core::{JointAngles, JointVelocities, NeckAngles, NeckVelocities};
    let neck = NeckAngles {
        pitch_deg: 7.0,
        roll_deg: -3.0,
        yaw_deg: 21.0,
    };
    let eyes = JointAngles::new(6.4, -12.1, 0.35).to_eye_angles();
    let v = counter_rotation(neck, NeckVelocities::ZERO, &eyes, 0.01);
    assert_eq!(v, JointVelocities::default());
}
