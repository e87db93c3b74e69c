//! A combined gaze ray turned into per-eye rays (docs/design.md §3.1),
//! against rays computed independently from the target's position.

use crate::support::{icub3_control_params, icub3_rig};
use gazexr_core::{
    CombinedGaze, Controller, Eye, EyeAngles, GazeSample, JointAngles, Ray, Stereo, StereoRig,
};
use glam::DVec3;

const IPD_M: f64 = 0.064;

/// A unit direction at azimuth `az_deg` (+ = left) and elevation `el_deg`
/// (+ = up): `R^x(el)·R^y(az)·[0, 0, −1]`, the scenario's convention.
fn direction(az_deg: f64, el_deg: f64) -> DVec3 {
    glam::DMat3::from_rotation_x(el_deg.to_radians())
        * glam::DMat3::from_rotation_y(az_deg.to_radians())
        * DVec3::NEG_Z
}

fn eye_origin(eye: Eye) -> DVec3 {
    DVec3::new(eye.side_sign() * IPD_M / 2.0, 0.0, 0.0)
}

fn hits(rig: &StereoRig, angles: &JointAngles, rays: &Stereo<Ray>) -> Stereo<glam::DVec2> {
    let eye_angles: EyeAngles = angles.to_eye_angles();
    Stereo::from_fn(|eye| {
        rig.hit(eye, &eye_angles, &rays[eye])
            .expect("the quad is hit")
    })
}

#[test]
fn a_far_target_gives_parallel_rays_from_each_eye_that_hit_both_quads_alike() {
    let rig = icub3_rig();
    let far = CombinedGaze::from_ipd(IPD_M, None);
    let d = direction(10.0, 0.0);
    let combined = Ray::new(DVec3::ZERO, d);
    let rays = far.per_eye(&combined);
    for eye in Eye::BOTH {
        assert!((rays[eye].origin - eye_origin(eye)).length() < 1e-12);
        assert!((rays[eye].direction.normalize() - d).length() < 1e-12);
    }
    let h = hits(&rig, &JointAngles::default(), &rays);
    // Hits agree to within the cameras' different focal lengths' effect: far
    // less than the 0.02 m dead zone.
    assert!((h.left - h.right).length() < 0.006, "{h:?}");
    // The same ray fed unchanged to both quads: 68 mm apart, the hits differ
    // by more than twice the dead zone (the crossed-eyes defect).
    let raw = hits(
        &rig,
        &JointAngles::default(),
        &Stereo::new(combined, combined),
    );
    assert!((raw.left - raw.right).length() > 0.06, "{raw:?}");
}

#[test]
fn a_near_fixation_gives_each_eye_the_ray_toward_the_target() {
    let target = 0.6 * direction(12.0, 6.0);
    let near = CombinedGaze::from_ipd(IPD_M, Some(0.6));
    let rays = near.per_eye(&Ray::new(DVec3::ZERO, direction(12.0, 6.0) * 3.0));
    for eye in Eye::BOTH {
        let independent = (target - eye_origin(eye)).normalize();
        assert!((rays[eye].direction.normalize() - independent).length() < 1e-12);
        assert_eq!(rays[eye].origin, eye_origin(eye));
    }
    // Straight ahead at 0.6 m: 2·atan(0.032/0.6) = 6.105°.
    assert!(
        (near.vergence_deg() - 6.1054).abs() < 1e-3,
        "{}",
        near.vergence_deg()
    );
    assert_eq!(CombinedGaze::from_ipd(IPD_M, None).vergence_deg(), 0.0);
}

#[test]
fn per_eye_validity_is_kept() {
    let split = CombinedGaze::from_ipd(IPD_M, None);
    let ray = Ray::new(DVec3::ZERO, DVec3::NEG_Z);
    // One eye missing: kept as it is, not filled from the other.
    let one: GazeSample = Stereo::new(Some(ray), None);
    assert_eq!(split.split_if_combined(&one), one);
    // Two distinct rays: a per-eye tracker's, kept.
    let other = Ray::new(DVec3::X * 0.03, DVec3::NEG_Z);
    let two: GazeSample = Stereo::new(Some(ray), Some(other));
    assert_eq!(split.split_if_combined(&two), two);
    // The same ray twice: split, each eye from its own origin.
    let same = split.split_if_combined(&Stereo::new(Some(ray), Some(ray)));
    assert_eq!(same.left.unwrap().origin, eye_origin(Eye::Left));
    assert_eq!(same.right.unwrap().origin, eye_origin(Eye::Right));
    // An invalid combined ray stays invalid for both eyes.
    let nan = Ray::new(DVec3::ZERO, DVec3::new(f64::NAN, 0.0, -1.0));
    let rays = split.per_eye(&nan);
    assert!(!rays.left.is_valid() && !rays.right.is_valid());
}

/// Closed loop on an ideal head (angles integrate the command): the
/// vergence over 15 s of fixating a target through `gaze`, the final angles.
fn closed_loop(start: JointAngles, gaze: impl Fn() -> GazeSample) -> (Vec<f64>, JointAngles) {
    let mut controller = Controller::new(icub3_control_params(), icub3_rig());
    let mut q = start;
    let dt = 0.01;
    let mut vergence = Vec::new();
    for i in 0..1500 {
        let out = controller.tick(i as f64 * dt, &gaze(), &q);
        q.tilt_deg += out.command.tilt_deg_s * dt;
        q.version_deg += out.command.version_deg_s * dt;
        q.vergence_deg += out.command.vergence_deg_s * dt;
        vergence.push(q.vergence_deg);
    }
    (vergence, q)
}

#[test]
fn in_closed_loop_vergence_stays_at_the_assumed_distance_s() {
    let d = direction(12.0, 6.0);
    let combined = Ray::new(DVec3::ZERO, d);
    for fixation_m in [None, Some(1.0), Some(0.6)] {
        let split = CombinedGaze::from_ipd(IPD_M, fixation_m);
        let assumed = split.vergence_deg();
        let start = JointAngles {
            vergence_deg: assumed,
            ..JointAngles::default()
        };
        let (vergence, end) = closed_loop(start, || split.per_eye(&combined).map(|_, r| Some(*r)));
        let worst = vergence
            .iter()
            .map(|v| (v - assumed).abs())
            .fold(0.0, f64::max);
        assert!(
            worst <= 0.5,
            "{fixation_m:?}: vergence off by {worst}° from {assumed}°"
        );
        // And the eyes turned to the target (within the 1.4° dead zone and
        // the ipd/baseline difference): up 6°, left 12° (version − = left).
        assert!((end.tilt_deg - 6.0).abs() < 2.0, "{fixation_m:?}: {end:?}");
        assert!(
            (end.version_deg + 12.0).abs() < 2.0,
            "{fixation_m:?}: {end:?}"
        );
    }
    // The defect: the same ray to both eyes converges them on the quads.
    let (vergence, _) = closed_loop(JointAngles::default(), || {
        Stereo::new(Some(combined), Some(combined))
    });
    assert!(*vergence.last().unwrap() > 3.0, "{:?}", vergence.last());
}

/// Hold-over counts from the sample's own time: a sample 0.2 s old at its
/// tick stands in for 0.05 s more (timeout 0.25 s), one taken at its tick for 0.25 s.
#[test]
fn hold_over_counts_from_when_the_sample_was_taken() {
    let ray = Ray::new(DVec3::new(-IPD_M / 2.0, 0.0, 0.0), direction(10.0, 0.0));
    let gaze: GazeSample = Stereo::new(Some(ray), Some(ray));
    let none: GazeSample = Stereo::new(None, None);
    let q = JointAngles::default();
    let hit_after = |sample_age_s: f64, later_s: f64| {
        let mut c = Controller::new(icub3_control_params(), icub3_rig());
        c.tick_sampled(
            1.0,
            &gaze,
            Stereo::new(1.0 - sample_age_s, 1.0 - sample_age_s),
            &q,
        );
        c.tick(1.0 + later_s, &none, &q).hit_m.left.is_some()
    };
    assert!(hit_after(0.0, 0.2), "a fresh sample holds over for 0.25 s");
    assert!(hit_after(0.2, 0.04));
    assert!(
        !hit_after(0.2, 0.1),
        "an old sample's hold-over ends 0.25 s after it was taken"
    );
    // A sample dated after its tick counts as taken at the tick.
    let mut c = Controller::new(icub3_control_params(), icub3_rig());
    c.tick_sampled(1.0, &gaze, Stereo::new(5.0, 5.0), &q);
    assert!(c.tick(1.2, &none, &q).hit_m.left.is_some());
    assert!(c.tick(1.3, &none, &q).hit_m.left.is_none());
}
