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

/// The eyelid (DESIGN §9): a position servo, first-order (τ 30 ms) at most
/// 8 closednesses a second, within [0, 1]; what it cannot trust is refused;
/// the camera frames carry it as captured; a stop opens it.
#[test]
fn the_eyelid_closes_at_its_top_speed_then_settles_and_opens_at_stop() {
    let config = Config::default();
    let mut h = head(&config);
    assert!(h.has_eyelid());
    h.send_eyelid(0.0, 1.0);
    // Rate-limited while (1 − c)/τ > 8, i.e. up to c = 0.76 at 0.095 s.
    h.advance_to(0.05);
    let c = h.true_eyelid_closed();
    assert!((c - 0.4).abs() < 0.01, "closed {c} at 50 ms, 0.4 at 8/s");
    h.advance_to(0.095);
    let c = h.true_eyelid_closed();
    assert!((c - 0.76).abs() < 0.02, "closed {c} at 95 ms");
    // Then first order: 1 − 0.24·e^{−(t − 0.095)/τ}.
    h.advance_to(0.155);
    let (c, want) = (h.true_eyelid_closed(), 1.0 - 0.24 * (-2.0f64).exp());
    assert!(
        (c - want).abs() < 0.01,
        "closed {c} at 155 ms, {want} by the law"
    );
    for bad in [f64::NAN, f64::INFINITY, 7.0, -3.0] {
        h.send_eyelid(h.time_s(), bad);
        h.advance_to(h.time_s() + 0.3);
        let c = h.true_eyelid_closed();
        assert!((0.0..=1.0).contains(&c), "{bad} took the eyelid to {c}");
    }
    // 7 was clamped to shut; −3 to open.
    assert!(h.true_eyelid_closed() < 1e-3);
    let open_at = h.time_s();
    h.send_eyelid(open_at, 1.0);
    let shut_from = open_at + 0.3;
    h.advance_to(shut_from + 0.2);
    let frames = h.poll_frames(shut_from + 0.2).unwrap();
    let late: Vec<f64> = frames
        .iter()
        .filter(|f| f.capture_t_s > shut_from)
        .filter_map(|f| f.eyelid_at_capture)
        .collect();
    assert!(
        !late.is_empty() && late.iter().all(|c| *c > 0.99),
        "{late:?}"
    );
    let open_before: Vec<f64> = frames
        .iter()
        .filter(|f| f.capture_t_s > open_at - 0.1 && f.capture_t_s <= open_at)
        .filter_map(|f| f.eyelid_at_capture)
        .collect();
    assert!(
        !open_before.is_empty() && open_before.iter().all(|c| *c < 1e-2),
        "frames before the close: {open_before:?}"
    );
    h.stop(h.time_s()).unwrap();
    h.advance_to(h.time_s() + 0.5);
    assert!(
        h.true_eyelid_closed() < 1e-6,
        "the stop left it at {}",
        h.true_eyelid_closed()
    );
}
