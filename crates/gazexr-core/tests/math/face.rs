//! DESIGN §9 by hand: the table from each tracker's weights to the face
//! signals, the eyelid's law (dead band, rate limit, timeout, margin),
//! the servo face's values, and the expressions with their hysteresis.

use gazexr_core::face::expressions::{Emotion, ExpressionParams, Expressions, Part};
use gazexr_core::face::eyelid::{closedness, raw_value, Eyelid, EyelidParams, EyelidRange};
use gazexr_core::face::{signals_from, FaceSignals, Signal, Weights, TABLE};
use gazexr_core::Eye::{Left, Right};
use proptest::prelude::*;

fn close(a: Option<f64>, b: f64) -> bool {
    a.is_some_and(|a| (a - b).abs() < 1e-6)
}

#[test]
fn fb_weights_map_to_the_signals_by_hand() {
    let mut w = [0.0f32; 70];
    w[12] = 0.75; // EYES_CLOSED_L
    w[13] = 0.25; // EYES_CLOSED_R
    w[59] = 0.5; // UPPER_LID_RAISER_L
    w[22] = 0.25; // INNER_BROW_RAISER_L
    w[58] = 0.625; // OUTER_BROW_RAISER_R: the stronger brow raiser shows
    w[24] = 0.4; // JAW_DROP
    w[32] = 0.1; // LIP_CORNER_PULLER_L
    w[33] = 0.3; // LIP_CORNER_PULLER_R
    w[30] = f32::NAN; // LIP_CORNER_DEPRESSOR_L: a NaN is no weight
    w[31] = 2.0; // LIP_CORNER_DEPRESSOR_R: clamped to 1
    let s = signals_from(Weights::Fb, &w);
    assert!(close(s.get(Signal::Openness, Some(Left)), 0.25));
    assert!(close(s.get(Signal::Openness, Some(Right)), 0.75));
    assert!(close(s.get(Signal::Wide, Some(Left)), 0.5));
    assert!(close(s.get(Signal::Wide, Some(Right)), 0.0));
    assert!(close(s.get(Signal::BrowRaise, None), 0.625));
    assert!(close(s.get(Signal::JawOpen, None), 0.4));
    assert!(close(s.get(Signal::Smile, None), 0.3));
    assert!(close(s.get(Signal::Sad, None), 1.0));
    assert!(close(s.get(Signal::OShape, None), 0.0));
    // A per-eye signal asked for the face, or a face signal for an eye: absent.
    assert_eq!(s.get(Signal::Openness, None), None);
    assert_eq!(s.get(Signal::Smile, Some(Left)), None);
    // Both eyes together.
    assert!(close(s.either(Signal::Openness, f64::min), 0.25));
    // A short array: what it lacks is absent, not 0.
    let short = signals_from(Weights::Fb, &w[..20]);
    assert!(close(short.get(Signal::Openness, Some(Left)), 0.25));
    assert_eq!(short.get(Signal::JawOpen, None), None);
}

#[test]
fn htc_eye_and_lip_weights_map_to_the_signals_by_hand() {
    let mut eye = [0.0f32; 14];
    eye[0] = 1.0; // LEFT_BLINK
    eye[3] = 0.5; // RIGHT_WIDE
    eye[4] = 0.25; // LEFT_SQUEEZE
    let mut lip = [0.0f32; 37];
    lip[3] = 0.5; // JAW_OPEN
    lip[12] = 0.75; // MOUTH_RAISER_RIGHT
    lip[4] = 0.3; // MOUTH_APE_SHAPE
    lip[14] = 0.2; // MOUTH_STRETCHER_RIGHT
    lip[11] = 0.6; // MOUTH_POUT
    let s = signals_from(Weights::HtcEye, &eye).or(&signals_from(Weights::HtcLip, &lip));
    assert!(close(s.get(Signal::Openness, Some(Left)), 0.0));
    assert!(close(s.get(Signal::Openness, Some(Right)), 1.0));
    assert!(close(s.get(Signal::Wide, Some(Right)), 0.5));
    assert!(close(s.get(Signal::Squeeze, Some(Left)), 0.25));
    assert!(close(s.get(Signal::JawOpen, None), 0.5));
    assert!(close(s.get(Signal::Smile, None), 0.75));
    assert!(close(s.get(Signal::Sad, None), 0.3));
    assert!(close(s.get(Signal::OShape, None), 0.6));
    // HTC has no brows.
    assert_eq!(s.get(Signal::BrowRaise, None), None);
    assert_eq!(s.get(Signal::BrowLower, None), None);
}

/// Each row names its weight as the extension's enum does, at its index,
/// and feeds a signal of the right kind.
#[test]
fn the_table_is_consistent() {
    for r in TABLE {
        assert_eq!(r.signal.per_eye(), r.eye.is_some(), "{r:?}");
        let bound = match r.weights {
            Weights::Fb => 70,
            Weights::HtcEye => 14,
            Weights::HtcLip => 37,
        };
        assert!(r.index < bound, "{r:?}");
        let eye_side = r.weight.ends_with("_L") || r.weight.starts_with("LEFT");
        if r.eye == Some(Left) {
            assert!(eye_side, "{r:?}");
        }
    }
    for s in Signal::ALL {
        assert_eq!(Signal::from_name(s.name()), Some(s));
        assert!(TABLE.iter().any(|r| r.signal == s), "{s:?} has no weight");
    }
}

#[test]
fn closedness_is_one_minus_the_less_open_eye() {
    assert_eq!(closedness([Some(0.8), Some(0.3)]), Some(0.7));
    assert_eq!(
        closedness([None, Some(0.9)]).map(|c| (c * 10.0).round()),
        Some(1.0)
    );
    assert_eq!(closedness([Some(f64::NAN), None]), None);
    assert_eq!(closedness([None, None]), None);
    assert_eq!(closedness([Some(-1.0), Some(2.0)]), Some(1.0));
}

#[test]
fn the_eyelid_rate_limits_dead_bands_and_opens_without_data() {
    let params = EyelidParams {
        dead_band: 0.05,
        max_rate_per_s: 10.0,
        timeout_s: 0.5,
    };
    let mut lid = Eyelid::new(params);
    assert_eq!(lid.step(0.0, Some((0.0, 0.0))), 0.0);
    // A blink: closed fully, 0.1 per 10 ms tick.
    let mut t = 0.0;
    for k in 1..=10 {
        t = 0.01 * k as f64;
        let c = lid.step(t, Some((t, 1.0)));
        assert!((c - 0.1 * k as f64).abs() < 1e-9, "tick {k}: {c}");
    }
    assert!((lid.closed() - 1.0).abs() < 1e-9);
    // Noise of ±0.03 around 0.6 once there: the lid stays.
    for k in 0..60 {
        t += 0.01;
        lid.step(t, Some((t, 0.6)));
        let _ = k;
    }
    let settled = lid.closed();
    assert!((settled - 0.6).abs() < 1e-9, "{settled}");
    for k in 0..20 {
        t += 0.01;
        let noisy = 0.6 + if k % 2 == 0 { 0.03 } else { -0.03 };
        assert!((lid.step(t, Some((t, noisy))) - 0.6).abs() < 1e-9);
    }
    // No valid data: held for the timeout, then opened at the rate.
    let last_valid = t;
    while t < last_valid + 0.49 {
        t += 0.01;
        assert!((lid.step(t, None) - 0.6).abs() < 1e-9, "held at {t}");
    }
    for _ in 0..12 {
        t += 0.01;
        lid.step(t, None);
    }
    assert!(
        lid.closed().abs() < 1e-9,
        "open after the timeout: {}",
        lid.closed()
    );
}

#[test]
fn the_reference_keeps_the_margin_and_the_velocity_stops_at_it() {
    let r = EyelidRange::ICUB;
    assert_eq!(r.reference(0.0), 0.0);
    assert!((r.reference(1.0) - 81.0).abs() < 1e-12);
    assert!((r.reference(0.5) - 40.5).abs() < 1e-12);
    assert_eq!(r.reference(f64::NAN), 0.0);
    assert!((r.reference(7.0) - 81.0).abs() < 1e-12);
    // The anchor's law: 10·(ref − encoder) within ±100.
    assert!((r.velocity(40.0, 30.0, 10.0, 100.0) - 100.0).abs() < 1e-12);
    assert!((r.velocity(40.0, 35.0, 10.0, 100.0) - 50.0).abs() < 1e-12);
    // At or past the margin it does not close further; it may open.
    assert_eq!(r.velocity(81.0, 81.0, 10.0, 100.0), 0.0);
    assert_eq!(r.velocity(90.0, 85.0, 10.0, 100.0), 0.0);
    assert!(r.velocity(10.0, 85.0, 10.0, 100.0) < 0.0);
    assert_eq!(r.velocity(-5.0, -1.0, 10.0, 100.0), 0.0);
    assert_eq!(r.velocity(f64::NAN, 10.0, 10.0, 100.0), 0.0);
}

#[test]
fn the_servo_face_takes_the_anchor_s_values() {
    // round((1 − c)·(60 − 35) + 35)
    assert_eq!(raw_value(0.0, 60, 35), 60);
    assert_eq!(raw_value(1.0, 60, 35), 35);
    assert_eq!(raw_value(0.5, 60, 35), 48); // 47.5 rounds away from zero
    assert_eq!(raw_value(0.3, 60, 35), 53); // 52.5
    assert_eq!(raw_value(f64::NAN, 60, 35), 60);
    assert_eq!(raw_value(0.2, 60, 35), 55);
    // Values far apart do not overflow.
    assert_eq!(raw_value(0.0, i32::MAX, i32::MIN), i32::MAX);
}

fn face(pairs: &[(Signal, f64)]) -> FaceSignals {
    let mut w = [0.0f32; 70];
    let mut s = signals_from(Weights::Fb, &w);
    for &(signal, v) in pairs {
        // Through the table: the FB weight of that signal.
        let r = TABLE
            .iter()
            .find(|r| r.weights == Weights::Fb && r.signal == signal && !r.inverted)
            .expect("an FB weight");
        w[r.index] = v as f32;
        s = signals_from(Weights::Fb, &w);
    }
    s
}

#[test]
fn expressions_follow_the_anchor_s_defaults_with_hysteresis() {
    let mut e = Expressions::new(ExpressionParams::default());
    assert!(e.update(&face(&[])).is_empty(), "neutral to start with");
    // A smile: the mouth happy; brows unchanged.
    assert_eq!(
        e.update(&face(&[(Signal::Smile, 0.5)])),
        vec![(Part::Mouth, Emotion::Happy)]
    );
    // The mouth opens as well: surprise wins by priority.
    assert_eq!(
        e.update(&face(&[(Signal::Smile, 0.5), (Signal::JawOpen, 0.3)])),
        vec![(Part::Mouth, Emotion::Surprised)]
    );
    // Hovering at the threshold: 0.19 holds (hysteresis 0.05), 0.14 lets go.
    assert!(e
        .update(&face(&[(Signal::Smile, 0.5), (Signal::JawOpen, 0.19)]))
        .is_empty());
    assert_eq!(
        e.update(&face(&[(Signal::Smile, 0.5), (Signal::JawOpen, 0.14)])),
        vec![(Part::Mouth, Emotion::Happy)]
    );
    // Wide eyes: both brows surprised.
    assert_eq!(
        e.update(&face(&[(Signal::Smile, 0.5), (Signal::Wide, 0.4)])),
        vec![
            (Part::LeftBrow, Emotion::Surprised),
            (Part::RightBrow, Emotion::Surprised)
        ]
    );
    // A new rule must pass its threshold itself: sad at 0.19 is not enough.
    assert_eq!(
        e.update(&face(&[(Signal::Sad, 0.19)])),
        vec![
            (Part::LeftBrow, Emotion::Neutral),
            (Part::RightBrow, Emotion::Neutral),
            (Part::Mouth, Emotion::Neutral)
        ]
    );
    assert_eq!(
        e.update(&face(&[(Signal::Sad, 0.25)])),
        vec![(Part::Mouth, Emotion::Sad)]
    );
    assert_eq!(e.all()[2], (Part::Mouth, Emotion::Sad));
    assert_eq!(Emotion::from_code("cun"), Some(Emotion::Cunning));
    assert_eq!(Part::Mouth.code(), "mou");
}

fn hostile() -> impl Strategy<Value = f64> {
    prop_oneof![
        -2.0..3.0f64,
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(0.0),
        Just(1.0),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1000))]
    /// Whatever comes in (NaN, out of range, jumping, time going back),
    /// the eyelid's reference stays between open and the margin, and its
    /// velocity never closes it past the margin.
    #[test]
    fn no_input_commands_the_eyelid_past_its_margin(
        steps in proptest::collection::vec((0.0..0.05f64, hostile(), any::<bool>(), hostile()), 1..200),
        open in -10.0..10.0f64,
        max in 20.0..100.0f64,
    ) {
        let range = EyelidRange { open, max, margin: 0.9 };
        let mut lid = Eyelid::new(EyelidParams::default());
        let mut t = 0.0;
        for (dt, closed, valid, encoder) in steps {
            t += dt;
            let c = lid.step(t, valid.then_some((t, closed)));
            prop_assert!((0.0..=1.0).contains(&c), "{c}");
            let reference = range.reference(c);
            prop_assert!(range.holds(reference), "{reference}");
            let v = range.velocity(reference, encoder, 10.0, 100.0);
            prop_assert!(v.is_finite() && v.abs() <= 100.0, "{v}");
            if encoder >= range.closed_limit() {
                prop_assert!(v <= 0.0, "closing past the margin: {v} at {encoder}");
            }
        }
    }
}
