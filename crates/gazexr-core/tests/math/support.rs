//! The iCub3 defaults (`assets/icub3.json`, docs/design.md §4) built from
//! the core's own types, so these tests need not link the app's config.
//! The app's config test asserts that `Config::default()` gives exactly
//! these values, so the two cannot drift apart.

use gazexr_core::{
    CameraIntrinsics, ControlParams, DeadZoneParams, JointLimits, Stereo, StereoRig,
};

/// `limits` of `assets/icub3.json`.
pub fn icub3_limits() -> JointLimits {
    JointLimits {
        tilt_deg: [-20.0, 20.0],
        version_deg: [-25.0, 25.0],
        vergence_deg: [0.0, 10.0],
    }
}

/// `control` of `assets/icub3.json` (its `period_s` is the loop's, not the
/// controller's).
pub fn icub3_control_params() -> ControlParams {
    ControlParams {
        gain: 2.0,
        deadzone: DeadZoneParams {
            radius_m: 0.02,
            release_offset_m: 0.10,
            release_s: 0.5,
        },
        gaze_timeout_s: 0.25,
        max_velocity_deg_s: 20.0,
        saturation_gain_per_deg: 10.0,
        limits: icub3_limits(),
    }
}

/// `display` and `cameras` of `assets/icub3.json`: quads 0.8 m ahead,
/// cameras 68 mm apart, principal points at the image centres.
pub fn icub3_rig() -> StereoRig {
    StereoRig {
        depth_m: -0.8,
        inter_camera_distance_m: 0.068,
        cameras: Stereo::new(
            CameraIntrinsics::centred(1024, 768, 726.4, 728.7),
            CameraIntrinsics::centred(1024, 768, 746.5, 751.3),
        ),
        offsets: Stereo::default(),
        mono: None,
    }
}

pub fn assert_close(a: f64, b: f64, tol: f64, what: &str) {
    assert!((a - b).abs() <= tol, "{what}: {a} vs {b} (tolerance {tol})");
}
