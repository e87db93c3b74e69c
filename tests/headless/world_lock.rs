//! World-lock under a long video delay: quads posed from the capture-time
//! encoders keep far markers still in VR space; posed from the newest
//! encoders they swim by velocity × age of the frame.

use gazexr::config::{Config, PoseFrom};
use gazexr::control::FramePoser;
use gazexr::frontends::sim::{world_lock_errors_deg, world_lock_markers};
use gazexr::robot::sim::SimHead;
use gazexr::robot::Robot;
use gazexr_core::{Eye, JointAngles, JointVelocities};

/// Sweeps version at full speed (from −25° for 2 s) and measures, on every
/// 90 Hz display frame after the sweep is under way, each visible marker's error and the
/// shown frame's age.
fn sweep(pose_from: PoseFrom, encoder_delay_s: f64) -> Vec<(f64, f64, f64)> {
    let mut config = Config::default();
    config.sim.video_delay_s = 0.1;
    config.sim.encoder_delay_s = encoder_delay_s;
    let vmax = config.control.max_velocity_deg_s;
    let placement = gazexr_core::QuadPlacement::new(config.rig(), gazexr::config::Space::View);
    let mut head = SimHead::new(&config.sim, JointAngles::new(5.0, -25.0, 4.0));
    let mut poser = FramePoser::new(pose_from);
    let markers = world_lock_markers();
    let mut out = Vec::new();
    for frame in 0..180 {
        let t_s = frame as f64 / 90.0;
        // Commands at the control rate in between display frames.
        head.send_velocities(t_s, JointVelocities::new(0.0, vmax, 0.0))
            .unwrap();
        for f in head.poll_frames(t_s).unwrap() {
            poser.push_frame(f);
        }
        poser.push_encoders(&head.read_encoders(t_s).unwrap().unwrap());
        if t_s < 0.5 {
            continue; // let the joint reach full speed and the frames flow
        }
        let shown = poser.shown();
        for eye in Eye::BOTH {
            let s = shown[eye].expect("frames are flowing");
            let age_s = t_s - s.capture_t_s;
            for e in world_lock_errors_deg(&placement, eye, &s, &markers, glam::DQuat::IDENTITY) {
                out.push((t_s, age_s, e));
            }
        }
    }
    assert!(out.len() > 1000, "enough markers seen: {}", out.len());
    out
}

#[test]
fn capture_posing_keeps_far_markers_within_a_tenth_of_a_degree() {
    for encoder_delay_s in [0.0, 0.03] {
        let worst = sweep(PoseFrom::Capture, encoder_delay_s)
            .iter()
            .map(|(_, _, e)| *e)
            .fold(0.0, f64::max);
        assert!(
            worst < 0.1,
            "encoder delay {encoder_delay_s}: worst {worst} deg"
        );
    }
}

#[test]
fn latest_posing_swims_by_velocity_times_lag() {
    // The newest encoders are `encoder_delay` old; the shown frame is `age`
    // old: the quad is posed `age − encoder_delay` too late.
    let encoder_delay_s = 0.03;
    let samples = sweep(PoseFrom::Latest, encoder_delay_s);
    let mut worst_relative: f64 = 0.0;
    for (t_s, age_s, e) in &samples {
        let expected = 20.0 * (age_s - encoder_delay_s);
        worst_relative = worst_relative.max((e - expected).abs() / expected);
        // Off-axis markers move by a little less than the rotation angle.
        assert!(
            (e - expected).abs() < 0.15 * expected,
            "t {t_s}: {e} deg vs {expected} deg"
        );
    }
    let n = samples.len() as f64;
    let mean = samples.iter().map(|s| s.2).sum::<f64>() / n;
    let mean_expected = samples
        .iter()
        .map(|s| 20.0 * (s.1 - encoder_delay_s))
        .sum::<f64>()
        / n;
    assert!(
        (mean - mean_expected).abs() < 0.05 * mean_expected,
        "{mean} vs {mean_expected}"
    );
    eprintln!(
        "latest posing: mean error {mean:.3} deg, worst deviation from v·lag {:.1} %",
        100.0 * worst_relative
    );
}
