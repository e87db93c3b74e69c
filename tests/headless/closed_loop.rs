//! The closed loop on the simulated head: settling after release, with and
//! without a long encoder delay, and replay of a sim trace.

use gazexr::config::Config;
use gazexr::frontends::replay::replay;
use gazexr::frontends::sim::{self, excess_beyond_dead_zone_m, SimOutcome};
use gazexr::gaze::scenario::{Fixation, Scenario};

fn one_fixation(azimuth_deg: f64, elevation_deg: f64, duration_s: f64) -> Scenario {
    Scenario {
        duration_s,
        fixations: vec![Fixation {
            t_s: 0.0,
            azimuth_deg,
            elevation_deg,
            distance_m: None,
        }],
        blinks: vec![],
        face: Vec::new(),
        head: vec![],
    }
}

fn run(config: &Config, scenario: &Scenario) -> SimOutcome {
    sim::run(config, scenario, &mut |_| {}).expect("simulated head never fails")
}

/// Index of the first tick in MOVE.
fn release_index(outcome: &SimOutcome) -> usize {
    outcome
        .records
        .iter()
        .position(|r| {
            r.deadzone
                .is_some_and(|d| d.left == gazexr_core::DeadZoneState::Move)
        })
        .expect("the dead zone releases on a 15° fixation")
}

struct Settling {
    /// Distance beyond the dead zone at `3/k` after release, over its value at release.
    remaining_share: f64,
    /// Largest |command| from `5/k` after release on.
    late_command_deg_s: f64,
    /// Sign changes of the version command after release (oscillation).
    version_sign_changes: usize,
}

fn settling(config: &Config, outcome: &SimOutcome) -> Settling {
    let k = config.control.gain;
    let d = config.control.deadzone_m;
    let start = release_index(outcome);
    let t0 = outcome.records[start].t_s;
    let e0 = excess_beyond_dead_zone_m(&outcome.records[start], d).unwrap();
    let at = |t: f64| {
        outcome
            .records
            .iter()
            .find(|r| r.t_s >= t0 + t - 1e-9)
            .expect("the run lasts long enough")
    };
    let e = excess_beyond_dead_zone_m(at(3.0 / k), d).unwrap();
    let late_command_deg_s = outcome
        .records
        .iter()
        .filter(|r| r.t_s >= t0 + 5.0 / k - 1e-9)
        .map(|r| r.command.unwrap().max_abs())
        .fold(0.0, f64::max);
    let versions: Vec<f64> = outcome.records[start..]
        .iter()
        .map(|r| r.command.unwrap().version_deg_s)
        .filter(|v| v.abs() > 1e-6)
        .collect();
    let version_sign_changes = versions
        .windows(2)
        .filter(|w| w[0].signum() != w[1].signum())
        .count();
    Settling {
        remaining_share: e / e0,
        late_command_deg_s,
        version_sign_changes,
    }
}

#[test]
fn settles_after_release_on_a_fixation_15_deg_off_axis() {
    let config = Config::default();
    for (az, el) in [(15.0, 0.0), (-15.0, 0.0), (0.0, 15.0), (10.6, -10.6)] {
        let outcome = run(&config, &one_fixation(az, el, 5.0));
        let s = settling(&config, &outcome);
        eprintln!(
            "({az}, {el}): {:.2} % left after 3/k, {:.4} deg/s after 5/k",
            100.0 * s.remaining_share,
            s.late_command_deg_s
        );
        assert!(
            s.remaining_share <= 0.05,
            "({az}, {el}): {:.1} % of the distance beyond the dead zone left after 3/k",
            100.0 * s.remaining_share
        );
        assert!(
            s.late_command_deg_s < 0.25,
            "({az}, {el}): commands still {:.3} deg/s after 5/k",
            s.late_command_deg_s
        );
        assert_eq!(s.version_sign_changes, 0, "({az}, {el}) oscillates");
    }
}

#[test]
fn settles_without_oscillating_with_100_ms_encoder_delay() {
    let mut config = Config::default();
    config.sim.encoder_delay_s = 0.1;
    let outcome = run(&config, &one_fixation(15.0, 0.0, 6.0));
    let s = settling(&config, &outcome);
    assert_eq!(
        s.version_sign_changes, 0,
        "the version command changes sign: oscillation"
    );
    assert!(
        s.late_command_deg_s < 0.25,
        "still moving at {} deg/s",
        s.late_command_deg_s
    );
    // The true version angle approaches the target from one side, no overshoot.
    let target_version = -15.0;
    let worst_overshoot = outcome
        .true_angles
        .iter()
        .map(|a| target_version - a.version_deg)
        .fold(f64::NEG_INFINITY, f64::max);
    assert!(
        worst_overshoot < 0.0,
        "overshoots the target by {worst_overshoot} deg"
    );
    // And it ends on the dead-zone circle: the hit `d` from the centre of
    // the image plane at `|pz|`, so `atan(d/|pz|)` short of the target
    // (docs/design.md §10.1 (a); 1.43° with the defaults).
    let on_circle_deg = (config.control.deadzone_m / config.display.quad_depth_m.abs())
        .atan()
        .to_degrees();
    let last = outcome.true_angles.last().unwrap();
    let short_deg = last.version_deg - target_version;
    eprintln!(
        "ends {short_deg:.4}° short of the target; the dead-zone circle is {on_circle_deg:.4}°"
    );
    assert!(
        (short_deg - on_circle_deg).abs() < 0.01,
        "ends {short_deg}° short of the target, not {on_circle_deg}°: {last:?}"
    );
}

#[test]
fn replay_of_a_sim_trace_reproduces_its_commands_exactly() {
    let config = Config::default();
    let outcome = run(&config, &Scenario::builtin_saccades());
    // Through text, as a user would: write the trace, parse it back.
    let text: String = outcome.records.iter().map(|r| r.to_line() + "\n").collect();
    let parsed = gazexr::trace::read_trace(text.as_bytes()).unwrap();
    let replayed = replay(&config, &parsed);
    assert_eq!(replayed.len(), outcome.records.len());
    let mut moving = 0;
    for (a, b) in outcome.records.iter().zip(&replayed) {
        assert_eq!(a.command, b.command, "at t = {}", a.t_s);
        assert_eq!(a.hit_m, b.hit_m, "at t = {}", a.t_s);
        assert_eq!(a.deadzone, b.deadzone, "at t = {}", a.t_s);
        moving += usize::from(a.command.unwrap().max_abs() > 0.1);
    }
    assert!(
        moving > 100,
        "the trace must actually move the eyes ({moving} ticks)"
    );
}
