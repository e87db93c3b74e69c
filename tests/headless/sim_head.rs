//! The simulated head: first-order response, limits, watchdog, delays.

use gazexr::config::Config;
use gazexr::robot::sim::SimHead;
use gazexr::robot::{JointAngles, JointVelocities, Robot};

fn head(config: &Config) -> SimHead {
    SimHead::new(&config.sim, JointAngles::default())
}

/// Commands `v` every 10 ms from 0 to `until_s`.
fn drive(head: &mut SimHead, v: JointVelocities, until_s: f64) {
    let mut t = 0.0;
    while t <= until_s + 1e-9 {
        head.send_velocities(t, v).unwrap();
        t += 0.01;
    }
}

#[test]
fn first_order_velocity_response() {
    let config = Config::default();
    let mut h = head(&config);
    drive(&mut h, JointVelocities::new(10.0, 0.0, 0.0), 1.0);
    h.advance_to(1.0);
    // q(t) = v·(t − τ(1 − e^{−t/τ})) for a step at 0, τ = 0.02.
    let tau: f64 = 0.02;
    let expected = 10.0 * (1.0 - tau * (1.0 - (-1.0 / tau).exp()));
    let got = h.true_angles().tilt_deg;
    assert!((got - expected).abs() < 1e-6, "{got} vs {expected}");
}

#[test]
fn stops_at_hard_limits() {
    let config = Config::default();
    let mut h = head(&config);
    drive(&mut h, JointVelocities::new(20.0, -20.0, -5.0), 3.0);
    h.advance_to(3.0);
    let q = h.true_angles();
    assert_eq!(q.tilt_deg, 20.0);
    assert_eq!(q.version_deg, -30.0);
    assert_eq!(q.vergence_deg, 0.0);
}

#[test]
fn watchdog_stops_the_joints_without_commands() {
    let config = Config::default();
    let mut h = head(&config);
    h.send_velocities(0.0, JointVelocities::new(10.0, 0.0, 0.0))
        .unwrap();
    h.advance_to(2.0);
    // One command, then silence: it runs ~0.1 s at most, about 1°, then stops.
    let q = h.true_angles().tilt_deg;
    assert!(q > 0.5 && q < 1.05, "{q}");
    let before = h.true_angles();
    h.advance_to(3.0);
    assert_eq!(h.true_angles(), before);
}

#[test]
fn encoder_and_command_delays() {
    let mut config = Config::default();
    config.sim.encoder_delay_s = 0.1;
    config.sim.command_delay_s = 0.05;
    let mut h = head(&config);
    drive(&mut h, JointVelocities::new(0.0, 10.0, 0.0), 1.0);
    let reading = h.read_encoders(1.0).unwrap().unwrap();
    assert!(
        (reading.t_s - 0.9).abs() < 1e-12,
        "stamp is the reading's own time"
    );
    assert_eq!(reading.angles, h.true_angles_at(0.9));
    // Nothing moved before the first command arrived at 0.05 s.
    assert_eq!(h.true_angles_at(0.049).version_deg, 0.0);
    assert!(h.true_angles_at(0.1).version_deg > 0.0);
}

#[test]
fn deterministic_and_delayed_frames() {
    let config = Config::default();
    let run = || {
        let mut h = head(&config);
        drive(&mut h, JointVelocities::new(5.0, 5.0, 1.0), 0.5);
        h.poll_frames(0.5).unwrap()
    };
    let (a, b) = (run(), run());
    assert_eq!(a.len(), b.len());
    // 30 Hz from half a frame in, 100 ms delay: captures at 1/60, 3/60, ...,
    // 23/60 s have arrived by 0.5 s: 12 per eye.
    assert_eq!(a.len(), 2 * 12);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.capture_t_s, y.capture_t_s);
        assert_eq!(x.angles_at_capture, y.angles_at_capture);
        assert!((x.arrival_t_s - x.capture_t_s - 0.1).abs() < 1e-12);
    }
}
