//! Eq. 1 both ways, against values worked out by hand.

use crate::support::assert_close;
use gazexr_core::{EyeAngles, JointAngles, Stereo};
use proptest::prelude::*;

#[test]
fn version_and_vergence_from_axial_angles_by_hand() {
    // θa,l = 4°, θa,r = 10°: θvg = 10 − 4 = 6°, θvs = −(10 + 4)/2 = −7°.
    let eyes = EyeAngles {
        tilt_rad: 3f64.to_radians(),
        axial_rad: Stereo::new(4f64.to_radians(), 10f64.to_radians()),
    };
    let joints = eyes.to_joint_angles();
    assert_close(joints.tilt_deg, 3.0, 1e-12, "tilt");
    assert_close(joints.vergence_deg, 6.0, 1e-12, "vergence");
    assert_close(joints.version_deg, -7.0, 1e-12, "version");
}

#[test]
fn axial_angles_from_version_and_vergence_by_hand() {
    // θvs = 12°, θvg = 6°: θa,l = −12 − 3 = −15°, θa,r = −12 + 3 = −9°.
    let eyes = JointAngles::new(-5.0, 12.0, 6.0).to_eye_angles();
    assert_close(eyes.tilt_rad.to_degrees(), -5.0, 1e-12, "tilt");
    assert_close(eyes.axial_rad.left.to_degrees(), -15.0, 1e-12, "left axial");
    assert_close(
        eyes.axial_rad.right.to_degrees(),
        -9.0,
        1e-12,
        "right axial",
    );
}

#[test]
fn looking_left_is_negative_version() {
    // Both eyes turned 10° left (+ axial): version −10°, vergence 0.
    let eyes = EyeAngles {
        tilt_rad: 0.0,
        axial_rad: Stereo::new(10f64.to_radians(), 10f64.to_radians()),
    };
    let j = eyes.to_joint_angles();
    assert_close(j.version_deg, -10.0, 1e-12, "version");
    assert_close(j.vergence_deg, 0.0, 1e-12, "vergence");
}

proptest! {
    #[test]
    fn both_ways_round_trip(t in -40.0..40.0f64, vs in -40.0..40.0f64, vg in 0.0..40.0f64) {
        let back = JointAngles::new(t, vs, vg).to_eye_angles().to_joint_angles();
        prop_assert!((back.tilt_deg - t).abs() < 1e-9);
        prop_assert!((back.version_deg - vs).abs() < 1e-9);
        prop_assert!((back.vergence_deg - vg).abs() < 1e-9);
    }
}
