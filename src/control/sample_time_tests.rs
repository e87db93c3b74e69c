//! DESIGN §8, the gaze at its own instant: a head turning at 120°/s with
//! the simulated tracker's samples 20 ms old. Each sample must be put into
//! the world with the head it was taken in, not the tick's.

use super::ControlLoop;
use crate::config::Config;
use crate::gaze::scenario::{Fixation, HeadKeyframe, Scenario, SimulatedOperator};
use crate::gaze::{GazeSource, ShownFrame};
use crate::robot::sim::SimHead;
use crate::trace::TraceRecord;
use gazexr_core::{GazeSample, JointAngles, Stereo};
use glam::DQuat;

const DELAY_S: f64 = 0.02;
/// The turn: 36° left at 120°/s, from 2.0 s to 2.3 s.
const TURN_S: (f64, f64) = (2.0, 2.3);

fn scenario() -> Scenario {
    let key = |t_s, yaw_deg| HeadKeyframe {
        t_s,
        yaw_deg,
        pitch_deg: 0.0,
        roll_deg: 0.0,
    };
    Scenario {
        duration_s: 4.0,
        fixations: vec![Fixation {
            t_s: 0.0,
            azimuth_deg: 8.0,
            elevation_deg: 4.0,
            distance_m: None,
        }],
        blinks: Vec::new(),
        face: Vec::new(),
        head: vec![
            key(0.0, 0.0),
            key(TURN_S.0, 0.0),
            key(TURN_S.1, 36.0),
            key(4.0, 36.0),
        ],
    }
}

fn config(delay_s: f64) -> Config {
    let text = format!(
        r#"{{"display": {{"space": "local"}}, "neck": {{"enabled": true}},
            "sim": {{"gaze_delay_s": {delay_s}}}}}"#
    );
    Config::from_json_str(&text).expect("config")
}

/// The operator whose samples are put in with the tick's head: what
/// gazexr did before (its head at the sample is said to be the head now).
struct TickHead {
    inner: SimulatedOperator,
    now: Option<DQuat>,
}

impl GazeSource for TickHead {
    fn sample(&mut self, t_s: f64, shown: &Stereo<Option<ShownFrame>>) -> GazeSample {
        self.inner.sample(t_s, shown)
    }
    fn head_relative(&mut self, t_s: f64) -> Option<DQuat> {
        self.now = self.inner.head_relative(t_s);
        self.now
    }
    fn knows_head(&self) -> bool {
        true
    }
    fn sample_age_s(&self) -> Stereo<f64> {
        self.inner.sample_age_s()
    }
    fn head_at_sample(&self) -> Option<DQuat> {
        self.now
    }
}

/// Runs the scenario on the simulated head: every tick's record and the
/// simulated eyes' true angles.
fn run(config: &Config, source: &mut dyn GazeSource) -> Vec<(TraceRecord, JointAngles)> {
    let mut control = ControlLoop::new(config, SimHead::new(&config.sim, JointAngles::default()));
    let period_s = config.control.period_s;
    (0..)
        .map(|k| k as f64 * period_s)
        .take_while(|t| *t <= scenario().duration_s)
        .map(|t| {
            let (record, _) = control.tick(t, source).expect("simulated head");
            (record, control.robot.true_angles())
        })
        .collect()
}

fn operator(config: &Config) -> SimulatedOperator {
    SimulatedOperator::new(scenario(), config.rig(), config.headset.ipd_m)
        .with_delay(config.sim.gaze_delay_s)
}

/// The angle (degrees) between the left ray put into the world with
/// `head` and the operator's true line of sight then, with the scenario's
/// head at the sample's time.
fn world_error_deg(record: &TraceRecord, head: DQuat) -> Option<f64> {
    let ray = record.gaze.left?.to_ray();
    let sampled_s = record.t_s - DELAY_S;
    let truth = scenario().head_at(sampled_s).rotation() * ray.direction;
    Some((head * ray.direction).angle_between(truth).to_degrees())
}

fn worst(values: impl Iterator<Item = f64>) -> f64 {
    values.fold(0.0, f64::max)
}

fn during_turn(r: &TraceRecord) -> bool {
    r.t_s > TURN_S.0 + DELAY_S + 1e-9 && r.t_s < TURN_S.1
}

#[test]
fn an_aged_sample_meets_the_world_with_the_head_it_was_taken_in() {
    let aged = config(DELAY_S);
    let fixed = run(&aged, &mut operator(&aged));
    let turning: Vec<_> = fixed.iter().filter(|(r, _)| during_turn(r)).collect();
    assert!(turning.len() >= 20, "{} ticks in the turn", turning.len());
    let now_deg = worst(
        turning
            .iter()
            .filter_map(|(r, _)| world_error_deg(r, r.head.expect("a head").rotation())),
    );
    let at_sample_deg = worst(turning.iter().filter_map(|(r, _)| {
        world_error_deg(
            r,
            r.head_at_sample.expect("the head at the sample").rotation(),
        )
    }));
    // Independently of the loop, the same with the tick's head: 120°/s × 20 ms.
    eprintln!(
        "placed with the tick's head: worst {now_deg:.4} deg; with the head at the sample: \
         worst {at_sample_deg:.6} deg ({} ticks of the turn)",
        turning.len()
    );
    assert!((now_deg - 2.4).abs() < 0.05, "{now_deg}");
    assert!(at_sample_deg < 0.1, "{at_sample_deg}");

    // The eyes: with aged samples they move as with fresh ones, but for
    // the samples' own lateness; put in with the tick's head, they chase.
    let fresh_config = config(0.0);
    let fresh = run(&fresh_config, &mut operator(&fresh_config));
    let mut tick_head = TickHead {
        inner: operator(&aged),
        now: None,
    };
    let chased = run(&aged, &mut tick_head);
    let versus = |run: &[(TraceRecord, JointAngles)]| {
        worst(
            run.iter()
                .zip(&fresh)
                .filter(|((r, _), _)| r.t_s > 1.0)
                .map(|((_, a), (_, b))| {
                    (a.version_deg - b.version_deg)
                        .abs()
                        .max((a.tilt_deg - b.tilt_deg).abs())
                }),
        )
    };
    let (fixed_deg, chased_deg) = (versus(&fixed), versus(&chased));
    eprintln!(
        "eyes against fresh samples, worst from 1 s: {fixed_deg:.4} deg at the sample's head, \
         {chased_deg:.4} deg with the tick's"
    );
    assert!(fixed_deg < 0.5, "{fixed_deg}");
    assert!(chased_deg > 2.0 * fixed_deg, "{chased_deg} vs {fixed_deg}");
}
