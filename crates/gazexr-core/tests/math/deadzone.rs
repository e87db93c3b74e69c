//! The dead zone's hysteresis, release time and hold-over through blinks.

use crate::support::{icub3_control_params, icub3_rig};
use gazexr_core::deadzone::apply;
use gazexr_core::{Controller, DeadZone, DeadZoneParams, DeadZoneState, JointAngles, Ray, Stereo};
use glam::{DVec2, DVec3};

const PERIOD_S: f64 = 0.01;

fn params() -> DeadZoneParams {
    DeadZoneParams {
        radius_m: 0.02,
        release_offset_m: 0.10,
        release_s: 0.5,
    }
}

/// Ticks `dz` with `hit` from tick `from` for `n` ticks; returns the next tick.
fn feed(dz: &mut DeadZone, from: u32, n: u32, hit: Option<DVec2>) -> u32 {
    for i in from..from + n {
        dz.update(i as f64 * PERIOD_S, hit);
    }
    from + n
}

const OUTSIDE: DVec2 = DVec2::new(0.15, 0.0); // beyond the 0.12 m release circle
const BETWEEN: DVec2 = DVec2::new(0.0, 0.08); // outside the dead zone, inside the release circle
const INSIDE: DVec2 = DVec2::new(0.01, 0.0); // inside the 0.02 m dead zone

#[test]
fn eq4_shrinks_the_hit_by_the_radius() {
    // (1 − 0.02/0.1)·(0.06, 0.08) = 0.8·(0.06, 0.08)
    let p = apply(0.02, DVec2::new(0.06, 0.08));
    assert!((p - DVec2::new(0.048, 0.064)).length() < 1e-15);
    assert_eq!(apply(0.02, DVec2::new(0.01, 0.0)), DVec2::ZERO);
}

#[test]
fn holds_at_start_and_releases_after_the_release_time() {
    let mut dz = DeadZone::new(params());
    assert_eq!(dz.state(), DeadZoneState::Hold);
    // 50 ticks outside = 0.49 s since the first: still holding, output 0.
    let next = feed(&mut dz, 0, 50, Some(OUTSIDE));
    assert_eq!(dz.state(), DeadZoneState::Hold);
    // The 51st tick is 0.5 s after the first: release.
    let out = dz.update(next as f64 * PERIOD_S, Some(OUTSIDE));
    assert_eq!(dz.state(), DeadZoneState::Move);
    assert!((out - DVec2::new(0.13, 0.0)).length() < 1e-12, "{out}");
}

#[test]
fn never_releases_between_the_circles() {
    let mut dz = DeadZone::new(params());
    feed(&mut dz, 0, 500, Some(BETWEEN));
    assert_eq!(dz.state(), DeadZoneState::Hold);
}

#[test]
fn a_dip_back_inside_the_release_circle_restarts_the_timer() {
    let mut dz = DeadZone::new(params());
    let next = feed(&mut dz, 0, 40, Some(OUTSIDE)); // 0.39 s outside
    let next = feed(&mut dz, next, 1, Some(BETWEEN)); // dip
    let next = feed(&mut dz, next, 50, Some(OUTSIDE)); // 0.49 s outside again
    assert_eq!(
        dz.state(),
        DeadZoneState::Hold,
        "the timer must restart at the dip"
    );
    feed(&mut dz, next, 1, Some(OUTSIDE)); // 0.5 s
    assert_eq!(dz.state(), DeadZoneState::Move);
}

#[test]
fn losing_the_hit_resets_the_timer() {
    let mut dz = DeadZone::new(params());
    let next = feed(&mut dz, 0, 40, Some(OUTSIDE));
    let next = feed(&mut dz, next, 1, None);
    let next = feed(&mut dz, next, 50, Some(OUTSIDE));
    assert_eq!(dz.state(), DeadZoneState::Hold);
    feed(&mut dz, next, 1, Some(OUTSIDE));
    assert_eq!(dz.state(), DeadZoneState::Move);
}

#[test]
fn back_to_hold_inside_the_dead_zone_only() {
    let mut dz = DeadZone::new(DeadZoneParams {
        release_s: 0.0,
        ..params()
    });
    dz.update(0.0, Some(OUTSIDE));
    assert_eq!(dz.state(), DeadZoneState::Move, "T = 0 releases at once");
    dz.update(0.01, Some(BETWEEN));
    assert_eq!(
        dz.state(),
        DeadZoneState::Move,
        "between the circles keeps moving"
    );
    let out = dz.update(0.02, Some(INSIDE));
    assert_eq!(dz.state(), DeadZoneState::Hold);
    assert_eq!(out, DVec2::ZERO);
    // And the hold-on-no-hit keeps the state.
    dz.update(0.03, None);
    assert_eq!(dz.state(), DeadZoneState::Hold);
}

/// A controller already moving on a gaze 10° right of both cameras' axes.
fn moving_controller() -> (Controller, Stereo<Option<Ray>>) {
    let mut controller = Controller::new(icub3_control_params(), icub3_rig());
    let rig = icub3_rig();
    let gaze = Stereo::from_fn(|eye| {
        let origin = rig.eye_position(eye);
        Some(Ray::new(origin, DVec3::new(0.18, 0.0, -1.0)))
    });
    let measured = JointAngles::default();
    for i in 0..=60 {
        controller.tick(i as f64 * PERIOD_S, &gaze, &measured);
    }
    assert_eq!(
        controller.deadzone(gazexr_core::Eye::Left).state(),
        DeadZoneState::Move
    );
    (controller, gaze)
}

#[test]
fn a_blink_shorter_than_the_gaze_timeout_does_not_stop_the_eyes() {
    let (mut controller, _) = moving_controller();
    let none = Stereo::new(None, None);
    // 0.15 s blink < 0.25 s timeout: every tick keeps commanding.
    for i in 61..=75 {
        let out = controller.tick(i as f64 * PERIOD_S, &none, &JointAngles::default());
        assert!(
            out.command.version_deg_s > 1.0,
            "tick {i}: {:?}",
            out.command
        );
    }
}

#[test]
fn a_blink_longer_than_the_gaze_timeout_stops_the_eyes() {
    let (mut controller, _) = moving_controller();
    let none = Stereo::new(None, None);
    let mut stopped_at = None;
    for i in 61..=100 {
        let t = i as f64 * PERIOD_S;
        let out = controller.tick(t, &none, &JointAngles::default());
        if out.command.max_abs() == 0.0 && stopped_at.is_none() {
            stopped_at = Some(t);
        }
        if stopped_at.is_some() {
            assert_eq!(out.command.max_abs(), 0.0, "stays stopped");
        }
    }
    // Last valid ray at 0.60 s: still used at 0.85 s, gone at 0.86 s.
    let stopped_at = stopped_at.expect("stops");
    assert!((stopped_at - 0.86).abs() < 1e-9, "stopped at {stopped_at}");
    // State kept: still MOVE, so a returning gaze moves at once.
    assert_eq!(
        controller.deadzone(gazexr_core::Eye::Right).state(),
        DeadZoneState::Move
    );
}
