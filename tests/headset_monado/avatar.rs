//! `gazexr headset`'s hands through its real OpenXR actions: Monado's
//! simulated driver gives two static `simple` controllers, and the test
//! layer (`tests/eye-tracker-layer`) plays a button press and grip poses
//! over them from its script; the frame log's raw `avatar` readings must
//! follow the script frame by frame.

use serde_json::Value;

use super::eye_tracker::{prepare, run_with_layer};

/// Frames of Monado's 20 Hz null compositor: 6 s, the script's 3.5 s
/// after the session's start-up (whose frames may come late).
const FRAMES: u64 = 120;
/// The frames checked: the script's, and 0.5 s of its end.
const UNTIL_S: f64 = 4.0;

/// Monado 25's static simulated grips in LOCAL (m).
const MONADO_LEFT: [f64; 3] = [-0.167, -0.324, -0.503];
const MONADO_RIGHT: [f64; 3] = [0.233, -0.324, -0.496];

const SELECT: &str = "khr_simple_controller_right_select_click";

/// The right select pressed from 1 s to 1.5 s; the left grip at `HELD`
/// from 2 s, 0.5 m off for 0.12 s from 3 s (two or three of Monado's
/// 20 Hz frames), lost from 3.5 s.
const SCRIPT: &str = "button 1.0 khr_simple_controller_right_select_click 1\n\
                      button 1.5 khr_simple_controller_right_select_click 0\n\
                      grip 2.0 left 0.1 1.2 -0.4\n\
                      grip 3.0 left 0.6 1.2 -0.4\n\
                      grip 3.12 left 0.1 1.2 -0.4\n\
                      grip 3.5 left lost\n";
const HELD: [f64; 3] = [0.1, 1.2, -0.4];
const JUMPED: [f64; 3] = [0.6, 1.2, -0.4];
/// The script's times at which something changes.
const EDGES: [f64; 6] = [1.0, 1.5, 2.0, 3.0, 3.12, 3.5];

/// What the left grip should be at script time `t`: `None` the runtime's
/// own, `Some(None)` lost.
fn left_grip_at(t: f64) -> Option<Option<[f64; 3]>> {
    match t {
        t if t < 2.0 => None,
        t if t < 3.0 => Some(Some(HELD)),
        t if t < 3.12 => Some(Some(JUMPED)),
        t if t < 3.5 => Some(Some(HELD)),
        _ => Some(None),
    }
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// A hand's grip in the frame log: position and orientation.
fn grip(hand: &Value) -> Option<([f64; 3], [f64; 4])> {
    let g = hand.get("grip")?;
    let v = |a: &Value, i: usize| a[i].as_f64().expect("a number");
    Some((
        [0, 1, 2].map(|i| v(&g[0], i)),
        [0, 1, 2, 3].map(|i| v(&g[1], i)),
    ))
}

/// The runtime time (s) the layer says the script starts at.
fn script_zero_s(stderr: &str) -> f64 {
    let ns: i64 = stderr
        .lines()
        .find_map(|l| l.split("script time 0 is runtime time ").nth(1))
        .and_then(|rest| rest.trim_end_matches(" ns").trim().parse().ok())
        .unwrap_or_else(|| panic!("the layer's script clock start in:\n{stderr}"));
    ns as f64 * 1e-9
}

#[test]
fn scripted_controllers_reach_the_frame_log_frame_by_frame() {
    let Some(dir) = prepare("avatar-simple") else {
        return;
    };
    let run = run_with_layer(
        dir.path(),
        "ext",
        SCRIPT,
        "{}",
        &[],
        &[("GAZEXR_MONADO_CONTROLLERS", "simple")],
        FRAMES,
    );
    let zero_s = script_zero_s(&run.stderr);
    // (script time, the frame's two hands, its interval), to `UNTIL_S`: the
    // last frames, the session ending, may locate nothing.
    let frames: Vec<(f64, &Vec<Value>, f64)> = run
        .frames
        .iter()
        .filter_map(|f| {
            let hands = f["avatar"]["hands"].as_array()?;
            let t = f["display_time_s"].as_f64()? - zero_s;
            Some((t, hands, f["frame_interval_s"].as_f64().unwrap_or(0.0)))
        })
        .filter(|(t, ..)| *t < UNTIL_S)
        .collect();
    let last_t = frames.last().map_or(0.0, |f| f.0);
    assert!(
        !frames.is_empty() && frames[0].0 < 0.9 && last_t > UNTIL_S - 0.3,
        "{} frames with the avatar of {}, to {last_t} s\n{}",
        frames.len(),
        run.frames.len(),
        run.stderr
    );
    let mut pressed = Vec::new();
    let mut jumps = 0;
    // Whether frames came late about the jump (one may skip its 50 ms).
    let mut late_at_jump = false;
    let mut held = 0;
    let mut lost = 0;
    let mut worst_held_m: f64 = 0.0;
    for &(t, hands, interval_s) in &frames {
        if (3.0..3.2).contains(&t) && interval_s > 0.075 {
            late_at_jump = true;
        }
        assert_eq!(hands.len(), 2, "at {t:.3} s: {hands:?}");
        let (left, right) = (&hands[0], &hands[1]);
        // Monado's simple controllers (a service started without them,
        // by another test's run, gives none).
        for hand in [left, right] {
            assert_eq!(
                hand["profile"], "khr_simple_controller",
                "at {t:.3} s: {hands:?}"
            );
        }
        // A frame within a millisecond of a scripted edge may read either side.
        if EDGES.iter().any(|e| (t - e).abs() < 1e-3) {
            continue;
        }
        let select = right["buttons"][0].as_bool().expect("the select button");
        assert_eq!(
            select,
            (1.0..1.5).contains(&t),
            "{SELECT} at {t:.3} s: {right}"
        );
        if select {
            pressed.push(t);
        }
        assert_eq!(right["buttons"][1], false, "menu at {t:.3} s: {right}");
        // The right grip is Monado's own throughout.
        let (at, _) = grip(right).unwrap_or_else(|| panic!("right grip at {t:.3} s"));
        assert!(
            distance(at, MONADO_RIGHT) < 0.02,
            "right grip at {t:.3} s: {at:?}"
        );
        match (left_grip_at(t), grip(left)) {
            (None, Some((at, _))) => assert!(
                distance(at, MONADO_LEFT) < 0.02,
                "left grip at {t:.3} s: {at:?}"
            ),
            (Some(Some(want)), Some((at, q))) => {
                let off = distance(at, want);
                assert!(off < 1e-5, "left grip at {t:.3} s: {at:?}, want {want:?}");
                let identity = (q[3].abs() - 1.0).abs() + q[0].abs() + q[1].abs() + q[2].abs();
                assert!(identity < 1e-5, "left grip rotation at {t:.3} s: {q:?}");
                if want == JUMPED {
                    jumps += 1;
                } else {
                    held += 1;
                    worst_held_m = worst_held_m.max(off);
                }
            }
            (Some(None), None) => lost += 1,
            (want, got) => panic!("left grip at {t:.3} s: {got:?}, want {want:?}"),
        }
    }
    eprintln!(
        "avatar: {} frames from {:.3} s to {last_t:.3} s; select pressed {} frames \
         ({:.3} s to {:.3} s); left grip held {held} frames (worst {worst_held_m:.2e} m), \
         jumped {jumps}, lost {lost}",
        frames.len(),
        frames[0].0,
        pressed.len(),
        pressed.first().copied().unwrap_or(f64::NAN),
        pressed.last().copied().unwrap_or(f64::NAN),
    );
    // Each frame matched the script above; a press of 0.5 s and a hold of
    // 1.45 s span several frames even when frames come late. The jump is
    // in the raw reading (the jump filter is downstream of the frame log)
    // of every frame in its 0.12 s.
    assert!(!pressed.is_empty(), "the press was not seen");
    assert!(held >= 5 && lost >= 2, "held {held}, lost {lost}");
    assert!(jumps <= 3, "the jump in {jumps} frames");
    if late_at_jump && jumps == 0 {
        eprintln!("avatar: frames came late at 3 s; the 0.12 s jump fell between them");
    } else {
        assert!(jumps >= 1, "the jump in no frame");
    }
}

/// A `profile` line: from 1 s the right hand is bound to the Touch (the
/// layer's event, then its answer), whose A button the layer plays from
/// 1.5 s though Monado has no Touch binding; the left stays `simple`.
#[test]
fn a_scripted_profile_change_reads_that_profile_s_inputs() {
    let Some(dir) = prepare("avatar-profile") else {
        return;
    };
    let script = "profile 1.0 right /interaction_profiles/oculus/touch_controller\n\
                  button 1.5 oculus_touch_controller_right_a_click 1\n\
                  axis 1.5 oculus_touch_controller_right_trigger_value 0.25\n\
                  stick 1.5 oculus_touch_controller_right_thumbstick 0.5 -0.5\n";
    let run = run_with_layer(
        dir.path(),
        "ext",
        script,
        "{}",
        &[],
        &[("GAZEXR_MONADO_CONTROLLERS", "simple")],
        80,
    );
    let zero_s = script_zero_s(&run.stderr);
    let mut touch_from = None;
    let mut a_from = None;
    let mut frames = 0;
    for f in &run.frames {
        let (Some(hands), Some(display_s)) = (
            f["avatar"]["hands"].as_array(),
            f["display_time_s"].as_f64(),
        ) else {
            continue;
        };
        let t = display_s - zero_s;
        if t >= 2.5 {
            break;
        }
        frames += 1;
        assert_eq!(hands[0]["profile"], "khr_simple_controller", "at {t:.3} s");
        let right = &hands[1];
        // The app asks again on the event: one frame may still read `simple`.
        if right["profile"] == "oculus_touch_controller" {
            touch_from.get_or_insert(t);
            if right["buttons"][0] == true {
                a_from.get_or_insert(t);
                assert_eq!(right["axes"][0], 0.25, "trigger at {t:.3} s: {right}");
                assert_eq!(right["sticks"][0][0], 0.5, "stick at {t:.3} s: {right}");
                assert_eq!(right["sticks"][0][1], -0.5, "stick at {t:.3} s: {right}");
            }
            assert_eq!(
                right["buttons"][0] == true,
                t >= 1.5,
                "A at {t:.3} s: {right}"
            );
            // Monado's simple grip stays located under the new profile.
            assert!(grip(right).is_some(), "right grip at {t:.3} s: {right}");
        } else {
            assert_eq!(right["profile"], "khr_simple_controller", "at {t:.3} s");
            assert!(touch_from.is_none(), "back to simple at {t:.3} s");
        }
    }
    eprintln!("avatar: {frames} frames; the Touch from {touch_from:?} s, A from {a_from:?} s");
    let touch_from = touch_from.expect("the Touch profile");
    // The event is polled before the frame's wait (at the last frame's
    // time) and answered on the next read: up to two (late) frames on.
    assert!(
        (1.0..1.4).contains(&touch_from),
        "the Touch from {touch_from} s"
    );
    assert!(a_from.is_some_and(|t| t < 1.8), "A from {a_from:?}");
}
