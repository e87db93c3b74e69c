//! DESIGN §8 in the closed loop: the simulated neck follows the operator's
//! head, the eyes hold a fixation through the turn, world-locked quads keep
//! the picture still in the room, hostile head poses move nothing, and a
//! trace with head and neck fields replays to the same commands.

use gazexr::config::{Config, Space};
use gazexr::control::ControlLoop;
use gazexr::frontends::bench::head_turn_scenario;
use gazexr::frontends::replay::replay;
use gazexr::frontends::sim::{self, SimOutcome};
use gazexr::gaze::scenario::{Fixation, HeadKeyframe, Scenario};
use gazexr::gaze::{GazeSource, ShownFrame};
use gazexr::robot::sim::SimHead;
use gazexr::trace::TraceRecord;
use gazexr_core::{GazeSample, HeadAngles, JointAngles, Stereo};
use glam::DQuat;

fn run(config: &Config, scenario: &Scenario) -> SimOutcome {
    sim::run(config, scenario, &mut |_| {}).expect("simulated head never fails")
}

/// A target 10° left, fixated first; from 3 s the head turns 25° left in
/// 0.25 s (100°/s) and stays.
fn turn_left_25() -> Scenario {
    let key = |t_s, yaw_deg| HeadKeyframe {
        t_s,
        yaw_deg,
        pitch_deg: 0.0,
        roll_deg: 0.0,
    };
    Scenario {
        duration_s: 5.0,
        fixations: vec![Fixation {
            t_s: 0.0,
            azimuth_deg: 10.0,
            elevation_deg: 0.0,
            distance_m: None,
        }],
        blinks: vec![],
        face: Vec::new(),
        head: vec![key(0.0, 0.0), key(3.0, 0.0), key(3.25, 25.0)],
    }
}

#[test]
fn the_neck_follows_a_25_deg_head_turn_while_the_eyes_hold_the_target() {
    let config = Config::default();
    assert!(config.neck_enabled(), "the simulated head has a neck");
    assert_eq!(config.display_space(), Space::Local);
    let outcome = run(&config, &turn_left_25());
    let records = &outcome.records;
    // Settling: the first tick after which the true neck yaw stays within 1° of 25°.
    let last_outside = outcome
        .true_neck
        .iter()
        .rposition(|n| (n.yaw_deg - 25.0).abs() > 1.0)
        .expect("the neck starts at 0");
    let settled_s = records[last_outside + 1].t_s - 3.25;
    let overshoot_deg = outcome
        .true_neck
        .iter()
        .map(|n| n.yaw_deg - 25.0)
        .fold(f64::NEG_INFINITY, f64::max);
    // Through the turn and after it, the eyes keep the target in the dead
    // zone's hold: the hit never leaves the release circle.
    let release_m = config.control.deadzone_m + config.control.deadzone_release_offset_m;
    let during: Vec<&TraceRecord> = records.iter().filter(|r| r.t_s >= 3.0).collect();
    let worst_hit_m = during
        .iter()
        .filter_map(|r| r.hit_m.left)
        .map(|[x, y]| x.hypot(y))
        .fold(0.0, f64::max);
    let final_error_deg = outcome.fixations[0].final_error_deg.left;
    let deadzone_deg = (config.control.deadzone_m / config.display.quad_depth_m.abs())
        .atan()
        .to_degrees();
    let version_at_end = outcome.true_angles.last().unwrap().version_deg;
    eprintln!(
        "neck within 1° of the head {settled_s:.3} s after the head stopped, overshoot \
         {overshoot_deg:.3}°; worst hit during the turn {worst_hit_m:.4} m; camera axis \
         {final_error_deg:.2}° from the target at the end (dead zone {deadzone_deg:.2}°), \
         version {version_at_end:.2}°; world-lock rms {:.4}°",
        outcome.world_lock.rms_deg
    );
    assert!(settled_s < 0.3, "{settled_s} s to settle");
    assert!(overshoot_deg < 0.05, "overshoots by {overshoot_deg}°");
    assert!(worst_hit_m < release_m, "{worst_hit_m} m");
    // The target stays at the image centre in both eyes: within 5 mm of the
    // dead-zone circle (0.02 m) where the fixation had settled, the whole
    // turn (with the reflex held to the gaze's 20°/s, a first try's hit went
    // out to 0.46 m).
    let worst_either_m = during
        .iter()
        .flat_map(|r| [r.hit_m.left, r.hit_m.right])
        .flatten()
        .map(|[x, y]| x.hypot(y))
        .fold(0.0, f64::max);
    assert!(
        worst_either_m < config.control.deadzone_m + 0.005,
        "{worst_either_m} m from the centre"
    );
    assert!(
        final_error_deg <= deadzone_deg + 0.1,
        "{final_error_deg}° off"
    );
    // The eyes turned against the neck: the target is 15° right of it.
    assert!((version_at_end - 15.0).abs() < deadzone_deg + 0.1);
    assert!(outcome.world_lock.rms_deg < 0.01);
}

#[test]
fn world_locked_quads_keep_the_room_still_while_head_locked_ones_swim() {
    let mut config = Config::default();
    config.sim.video_delay_s = 0.1;
    let mut rms = Vec::new();
    for space in [Space::Local, Space::View] {
        config.display.space = Some(space);
        let outcome = run(&config, &head_turn_scenario());
        eprintln!(
            "{space:?}: head world-lock rms {:.4}°, max {:.4}°, {:.1} % of {} frames above 0.1°",
            outcome.world_lock.rms_deg,
            outcome.world_lock.max_deg,
            100.0 * outcome.world_lock.share_above_threshold,
            outcome.world_lock.frames
        );
        rms.push(outcome.world_lock);
    }
    assert!(
        rms[0].rms_deg < 0.01 && rms[0].max_deg < 0.1,
        "{:?}",
        rms[0]
    );
    assert!(rms[1].rms_deg > 3.0, "{:?}", rms[1]);
    // About head speed × (neck lag + video delay): 120°/s × 0.1 s at least.
    assert!(rms[1].max_deg > 12.0, "{:?}", rms[1]);
}

#[test]
fn the_neck_never_leaves_its_limits_whatever_the_head_does() {
    let config = Config::default();
    let key = |t_s, yaw_deg, pitch_deg, roll_deg| HeadKeyframe {
        t_s,
        yaw_deg,
        pitch_deg,
        roll_deg,
    };
    let scenario = Scenario {
        duration_s: 6.0,
        fixations: vec![Fixation {
            t_s: 0.0,
            azimuth_deg: 0.0,
            elevation_deg: 0.0,
            distance_m: None,
        }],
        blinks: vec![],
        face: Vec::new(),
        head: vec![
            key(0.0, 0.0, 0.0, 0.0),
            key(1.0, 90.0, 60.0, 40.0),
            key(2.5, -90.0, -60.0, -40.0),
            key(4.0, 170.0, 0.0, 0.0),
        ],
    };
    let outcome = run(&config, &scenario);
    let limits = config.neck_limits();
    let margin = 0.01;
    for n in &outcome.true_neck {
        for (v, [lo, hi]) in [
            (n.pitch_deg, limits.pitch_deg),
            (n.roll_deg, limits.roll_deg),
            (n.yaw_deg, limits.yaw_deg),
        ] {
            assert!(v >= lo - margin && v <= hi + margin, "{n:?}");
        }
    }
    let most_yaw = outcome
        .true_neck
        .iter()
        .map(|n| n.yaw_deg.abs())
        .fold(0.0, f64::max);
    assert!(most_yaw > 40.0, "the neck did turn: {most_yaw}");
}

/// A head that reports `poses[k]` at tick k (then the reference), and no gaze.
struct ScriptedHead {
    poses: Vec<DQuat>,
    tick: usize,
}

impl GazeSource for ScriptedHead {
    fn sample(&mut self, _: f64, _: &Stereo<Option<ShownFrame>>) -> GazeSample {
        Stereo::new(None, None)
    }
    fn head_relative(&mut self, _: f64) -> Option<DQuat> {
        let pose = self
            .poses
            .get(self.tick)
            .copied()
            .unwrap_or(DQuat::IDENTITY);
        self.tick += 1;
        Some(pose)
    }
}

#[test]
fn hostile_head_poses_give_zero_neck_velocity_not_a_jump() {
    let config = Config::default();
    let period_s = config.control.period_s;
    let turned = HeadAngles {
        yaw_deg: 10.0,
        pitch_deg: 0.0,
        roll_deg: 0.0,
    }
    .rotation();
    let flipped = DQuat::from_rotation_y(std::f64::consts::PI) * turned;
    let mut poses = vec![turned; 100];
    poses.extend([
        DQuat::from_xyzw(f64::NAN, 0.0, 0.0, 1.0),
        DQuat::from_xyzw(0.0, 0.5, 0.0, 0.5), // norm 0.71: not a rotation
        DQuat::from_xyzw(0.0, 0.0, 0.0, 0.0),
        flipped, // a tracker's 180° flip
        turned * 3.0,
    ]);
    let mut control = ControlLoop::new(&config, SimHead::new(&config.sim, JointAngles::default()));
    let mut head = ScriptedHead { poses, tick: 0 };
    let mut neck_speeds = Vec::new();
    for k in 0..105 {
        let (record, _) = control.tick(k as f64 * period_s, &mut head).unwrap();
        neck_speeds.push(record.neck_command.unwrap().max_abs());
    }
    eprintln!(
        "neck speed before: {:.2} deg/s; at the five hostile poses: {:?}",
        neck_speeds[99],
        &neck_speeds[100..]
    );
    assert!(neck_speeds[20] > 1.0, "the neck follows the real turn");
    assert!(
        neck_speeds[100..].iter().all(|v| *v == 0.0),
        "{:?}",
        &neck_speeds[100..]
    );
    assert!(control.neck.gate.refusals >= 1, "the flip was refused");
}

#[test]
fn a_trace_with_head_and_neck_replays_to_the_same_commands() {
    let config = Config::default();
    let outcome = run(&config, &turn_left_25());
    let lines: Vec<String> = outcome.records.iter().map(TraceRecord::to_line).collect();
    let first = &lines[0];
    for field in [
        "\"head\"",
        "\"neck_pitch_deg\"",
        "\"neck_yaw_deg\"",
        "\"neck_yaw_deg_s\"",
    ] {
        assert!(first.contains(field), "{field} in {first}");
    }
    let parsed: Vec<TraceRecord> = lines
        .iter()
        .enumerate()
        .map(|(i, l)| TraceRecord::parse_line(l, i + 1).unwrap())
        .collect();
    assert_eq!(parsed, outcome.records, "written and read back bit-exactly");
    let replayed = replay(&config, &parsed);
    let worst = |f: &dyn Fn(&TraceRecord) -> Vec<f64>| {
        replayed
            .iter()
            .zip(&outcome.records)
            .map(|(a, b)| {
                f(a).iter()
                    .zip(f(b))
                    .map(|(x, y)| (x - y).abs())
                    .fold(0.0, f64::max)
            })
            .fold(0.0, f64::max)
    };
    let eyes = worst(&|r| r.command.unwrap().as_array().to_vec());
    let neck = worst(&|r| r.neck_command.unwrap().as_array().to_vec());
    eprintln!("replay vs run: eyes {eyes:.2e} deg/s, neck {neck:.2e} deg/s");
    assert!(eyes < 1e-9 && neck < 1e-9, "eyes {eyes}, neck {neck}");
    let most_neck = outcome
        .records
        .iter()
        .map(|r| r.neck_command.unwrap().max_abs())
        .fold(0.0, f64::max);
    assert!(most_neck > 50.0, "the neck was commanded: {most_neck}");
}

#[test]
fn a_trace_from_before_head_motion_replays_as_head_still_no_neck() {
    let line = r#"{"t_s": 0.0, "gaze": {"left": null, "right": null}, "measured": {"tilt_deg": 1.0, "version_deg": 2.0, "vergence_deg": 3.0}}"#;
    let record = TraceRecord::parse_line(line, 1).unwrap();
    assert_eq!(record.head, None);
    assert_eq!(record.measured_neck, None);
    let replayed = replay(&Config::default(), &[record]);
    assert_eq!(replayed[0].neck_command, None);
    assert!(!replayed[0].to_line().contains("neck"));
    // A neck field of the wrong name is refused, naming it.
    let bad = line.replace(
        "\"vergence_deg\": 3.0",
        "\"vergence_deg\": 3.0, \"neck_tilt_deg\": 1",
    );
    let err = TraceRecord::parse_line(&bad, 7).unwrap_err().to_string();
    assert!(
        err.contains("line 7") && err.contains("neck_tilt_deg"),
        "{err}"
    );
}

/// With head-locked (`view`) quads the room swims by the head's speed times
/// how far behind the picture is: the neck's lag plus the frame's age (video
/// delay, and on average half a camera period waiting for the next frame).
/// Checked on a steady 40°/s turn against the lag the trace shows.
#[test]
fn head_locked_quads_swim_by_head_speed_times_neck_lag_and_video_delay() {
    let mut config = Config::default();
    config.sim.video_delay_s = 0.1;
    config.display.space = Some(Space::View);
    let omega_deg_s = 40.0;
    let key = |t_s, yaw_deg| HeadKeyframe {
        t_s,
        yaw_deg,
        pitch_deg: 0.0,
        roll_deg: 0.0,
    };
    let scenario = Scenario {
        duration_s: 2.6,
        fixations: vec![Fixation {
            t_s: 0.0,
            azimuth_deg: 0.0,
            elevation_deg: 0.0,
            distance_m: None,
        }],
        blinks: vec![],
        face: Vec::new(),
        head: vec![key(0.0, 0.0), key(1.0, 0.0), key(2.0, omega_deg_s)],
    };
    let outcome = run(&config, &scenario);
    // The steady part of the turn: its second half.
    let window = |t: f64| (1.5..2.0).contains(&t);
    let lags_s: Vec<f64> = outcome
        .records
        .iter()
        .zip(&outcome.true_neck)
        .filter(|(r, _)| window(r.t_s))
        .map(|(r, n)| (r.head.unwrap().yaw_deg - n.yaw_deg) / omega_deg_s)
        .collect();
    let lag_s = lags_s.iter().sum::<f64>() / lags_s.len() as f64;
    let errors: Vec<f64> = outcome
        .display
        .iter()
        .filter(|d| window(d.t_s))
        .filter_map(|d| d.max_error_deg)
        .collect();
    let mean_error_deg = errors.iter().sum::<f64>() / errors.len() as f64;
    let behind_s = lag_s + config.sim.video_delay_s + 0.5 / config.sim.camera_rate_hz;
    let expected_deg = omega_deg_s * behind_s;
    eprintln!(
        "view: mean head world-lock error {mean_error_deg:.3}° over {} frames; neck lag \
         {:.1} ms; {omega_deg_s}°/s × {:.1} ms = {expected_deg:.3}°",
        errors.len(),
        1e3 * lag_s,
        1e3 * behind_s
    );
    assert!(errors.len() > 30);
    assert!(
        (mean_error_deg - expected_deg).abs() <= 0.15 * expected_deg,
        "{mean_error_deg}° vs {expected_deg}°"
    );
}
