//! Config loading: defaults, overrides, and one clear message per kind of error.

use gazexr::config::{Config, ConfigError};

fn error_of(json: &str) -> String {
    match Config::from_json_str(json) {
        Ok(_) => panic!("{json} must be refused"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn defaults_are_the_icub3_values() {
    let c = Config::default();
    assert_eq!(c.control.period_s, 0.01);
    assert_eq!(c.control.gain, 2.0);
    assert_eq!(c.control.deadzone_m, 0.02);
    assert_eq!(c.limits.version_deg, [-25.0, 25.0]);
    assert_eq!(c.display.quad_depth_m, -0.8);
    assert_eq!(c.cameras.right.fy_px, 751.3);
    let cam = c.cameras.left.intrinsics();
    assert_eq!((cam.cx_px, cam.cy_px), (512.0, 384.0));
}

/// The core's tests (`crates/gazexr-core/tests/math/support.rs`) build the
/// iCub3 parameters from literals without the app. The same literals stand
/// here: a change to `assets/icub3.json` fails this test, which says to
/// change the core's support too (a change there alone is not caught).
#[test]
fn defaults_give_the_core_tests_icub3_parameters() {
    use gazexr_core::{
        CameraIntrinsics, ControlParams, DeadZoneParams, JointLimits, Stereo, StereoRig,
    };
    let limits = JointLimits {
        tilt_deg: [-20.0, 20.0],
        version_deg: [-25.0, 25.0],
        vergence_deg: [0.0, 10.0],
    };
    let c = Config::default();
    assert_eq!(c.limits(), limits);
    assert_eq!(
        c.control_params(),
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
            limits,
        }
    );
    assert_eq!(
        c.rig(),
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
    );
}

#[test]
fn a_subset_overrides_only_itself() {
    let c =
        Config::from_json_str(r#"{"control": {"gain": 3.5}, "cameras": {"left": {"cx_px": 500}}}"#)
            .unwrap();
    assert_eq!(c.control.gain, 3.5);
    assert_eq!(c.control.deadzone_m, 0.02, "siblings keep their defaults");
    assert_eq!(c.cameras.left.cx_px, Some(500.0));
    assert_eq!(c.cameras.left.fx_px, 726.4);
}

#[test]
fn out_of_range_names_field_rule_and_value() {
    assert_eq!(
        error_of(r#"{"cameras": {"left": {"fx_px": -3}}}"#),
        "cameras.left.fx_px: must be > 0, got -3"
    );
    assert_eq!(
        error_of(r#"{"display": {"quad_depth_m": 0.5}}"#),
        "display.quad_depth_m: must be < 0 (in front of the viewer), got 0.5"
    );
    assert_eq!(
        error_of(r#"{"control": {"deadzone_m": -0.01}}"#),
        "control.deadzone_m: must be in [0, 1], got -0.01"
    );
}

#[test]
fn a_lower_limit_above_the_upper_one_is_refused() {
    assert_eq!(
        error_of(r#"{"limits": {"tilt_deg": [10, -10]}}"#),
        "limits.tilt_deg: lower limit must not be above the upper one, got [10, -10]"
    );
}

#[test]
fn unknown_fields_are_named() {
    let e = error_of(r#"{"control": {"gian": 2.0}}"#);
    assert!(e.starts_with("control.gian: unknown field `gian`"), "{e}");
    let e = error_of(r#"{"camera": {}}"#);
    assert!(e.starts_with("camera: unknown field `camera`"), "{e}");
}

#[test]
fn wrong_types_are_named() {
    let e = error_of(r#"{"control": {"gain": "fast"}}"#);
    assert!(
        e.starts_with("control.gain: invalid type: string \"fast\""),
        "{e}"
    );
    let e = error_of(r#"{"cameras": {"right": {"width_px": -640}}}"#);
    assert!(
        e.starts_with("cameras.right.width_px: invalid value: integer `-640`"),
        "{e}"
    );
    let e = error_of(r#"{"limits": {"vergence_deg": [0]}}"#);
    assert!(
        e.starts_with("limits.vergence_deg: invalid length 1"),
        "{e}"
    );
}

#[test]
fn bad_json_is_a_syntax_error_with_its_position() {
    match Config::from_json_str("{\"control\": {\"gain\": 2.0,}}") {
        Err(ConfigError::Syntax(e)) => assert_eq!(e.line(), 1),
        other => panic!("{other:?}"),
    }
    assert_eq!(error_of("[1, 2]"), "(top level): must be a JSON object");
}

#[test]
fn a_missing_file_is_named() {
    let e = Config::load(Some(std::path::Path::new("/nonexistent/gazexr.json"))).unwrap_err();
    assert!(
        e.to_string()
            .starts_with("cannot read config /nonexistent/gazexr.json"),
        "{e}"
    );
}

/// Safety values have ceilings, periods and rates a sane range: no number
/// makes the loop endless, a timeout unbounded, or a duration panic.
#[test]
fn safety_values_periods_and_rates_are_bounded() {
    for (json, field) in [
        (
            r#"{"robot": {"stale_after_s": 1e300}}"#,
            "robot.stale_after_s",
        ),
        (
            r#"{"robot": {"stale_after_s": 2.5}}"#,
            "robot.stale_after_s",
        ),
        (
            r#"{"robot": {"gaze_stale_after_s": 1e9}}"#,
            "robot.gaze_stale_after_s",
        ),
        (
            r#"{"control": {"gaze_timeout_s": 1.5}}"#,
            "control.gaze_timeout_s",
        ),
        (
            r#"{"control": {"max_velocity_deg_s": 1e12}}"#,
            "control.max_velocity_deg_s",
        ),
        (r#"{"control": {"period_s": 1e-300}}"#, "control.period_s"),
        (r#"{"control": {"period_s": 5}}"#, "control.period_s"),
        (r#"{"headset": {"refresh_hz": 1e-9}}"#, "headset.refresh_hz"),
        (
            r#"{"sim": {"camera_rate_hz": 1e-300}}"#,
            "sim.camera_rate_hz",
        ),
        (r#"{"sim": {"watchdog_s": 1e300}}"#, "sim.watchdog_s"),
        (r#"{"sim": {"video_delay_s": 1e300}}"#, "sim.video_delay_s"),
        (
            r#"{"display": {"quad_depth_m": -1e300}}"#,
            "display.quad_depth_m",
        ),
    ] {
        let error = error_of(json);
        assert!(error.starts_with(field), "{json}: {error}");
    }
    // The ceilings themselves are allowed.
    Config::from_json_str(r#"{"robot": {"stale_after_s": 2}, "control": {"gaze_timeout_s": 1}}"#)
        .expect("at the ceilings");
}

#[test]
fn two_joints_on_one_axis_are_refused() {
    let error = error_of(
        r#"{"robot": {"joints": {"tilt": "eyes_tilt", "version": "eyes_tilt", "vergence": "eyes_verg"}}}"#,
    );
    assert!(error.starts_with("robot.joints.version"), "{error}");
    assert!(error.contains("robot.joints.tilt"), "{error}");
    // Absent joints may all be "none".
    Config::from_json_str(
        r#"{"robot": {"joints": {"tilt": "none", "version": "none", "vergence": "eyes_verg"}}}"#,
    )
    .expect("none twice");
}

#[test]
fn the_gaze_section_is_checked() {
    for (json, field) in [
        (
            r#"{"gaze": {"combined_fixation_m": 0.01}}"#,
            "gaze.combined_fixation_m",
        ),
        (
            r#"{"gaze": {"combined_fixation_m": 1e9}}"#,
            "gaze.combined_fixation_m",
        ),
        (
            r#"{"gaze": {"closed_openness": 1.0}}"#,
            "gaze.closed_openness",
        ),
        (
            r#"{"gaze": {"closed_openness": -0.1}}"#,
            "gaze.closed_openness",
        ),
        (r#"{"gaze": {"tracker": "tobii"}}"#, "gaze.tracker"),
    ] {
        let error = error_of(json);
        assert!(error.starts_with(field), "{json}: {error}");
    }
    let config = Config::from_json_str(
        r#"{"gaze": {"tracker": "fb", "combined_fixation_m": 2.0, "closed_openness": 0.5}}"#,
    )
    .expect("a valid gaze section");
    assert_eq!(config.gaze.combined_fixation_m, Some(2.0));
}
