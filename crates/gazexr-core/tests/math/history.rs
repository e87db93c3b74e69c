//! The encoder history: interpolation, clamping at its ends, and stamps
//! that come out of order or twice.

use gazexr_core::{EncoderHistory, JointAngles, Lookup};

fn a(v: f64) -> JointAngles {
    JointAngles::new(v, -2.0 * v, 0.5 * v)
}

#[test]
fn interpolates_linearly_between_readings() {
    let mut h = EncoderHistory::new(1.0);
    h.push(0.00, a(0.0));
    h.push(0.01, a(1.0));
    h.push(0.02, a(3.0));
    let (angles, how) = h.at(0.015).unwrap();
    assert_eq!(how, Lookup::Interpolated);
    assert!((angles.tilt_deg - 2.0).abs() < 1e-9, "{angles:?}");
    assert!((angles.version_deg + 4.0).abs() < 1e-9);
    let (angles, _) = h.at(0.01).unwrap();
    assert!((angles.tilt_deg - 1.0).abs() < 1e-12, "on a reading");
    assert_eq!(h.clamped_count(), 0);
}

#[test]
fn clamps_outside_the_history_and_counts() {
    let mut h = EncoderHistory::new(1.0);
    assert!(h.at(0.0).is_none(), "empty");
    h.push(1.0, a(1.0));
    h.push(1.1, a(2.0));
    assert_eq!(h.at(0.5).unwrap(), (a(1.0), Lookup::ClampedOld));
    assert_eq!(h.at(1.5).unwrap(), (a(2.0), Lookup::ClampedNew));
    assert_eq!(h.at(f64::NAN).unwrap().1, Lookup::ClampedOld);
    assert_eq!(h.clamped_count(), 3);
}

#[test]
fn out_of_order_and_duplicate_stamps() {
    let mut h = EncoderHistory::new(1.0);
    h.push(0.02, a(2.0));
    h.push(0.00, a(0.0)); // late arrival of an older reading
    h.push(0.01, a(9.0));
    h.push(0.01, a(1.0)); // the same stamp again: the newer value wins
    assert_eq!(h.len(), 3);
    let (angles, how) = h.at(0.005).unwrap();
    assert_eq!(how, Lookup::Interpolated);
    assert!((angles.tilt_deg - 0.5).abs() < 1e-9, "{angles:?}");
    assert_eq!(h.newest().unwrap().0, 0.02);
}

#[test]
fn forgets_beyond_its_span_and_refuses_garbage() {
    let mut h = EncoderHistory::new(0.1);
    for i in 0..100 {
        h.push(i as f64 * 0.01, a(i as f64));
    }
    assert!(h.len() <= 11, "{}", h.len());
    h.push(0.0, a(5.0)); // older than the span
    h.push(f64::NAN, a(5.0));
    h.push(2.0, JointAngles::new(f64::INFINITY, 0.0, 0.0));
    assert_eq!(h.rejected_count(), 3);
    assert_eq!(h.newest().unwrap().0, 0.99);
}
