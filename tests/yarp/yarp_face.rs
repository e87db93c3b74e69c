//! DESIGN §9 over real YARP 3.5: `gazexr robot` drives the fake face
//! board's eyelid axis (`/icub/face`, `fakeMotionControl`, as `.ci/yarp.sh
//! start` serves it) from a scripted operator's blinks, read back with
//! YARP's own `yarp rpc`; a servo face's strings read by YARP's own `yarp
//! read`; a missing board is one log line and the eyes go on.

use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use gazexr_test_support::temp_dir;
use gazexr_test_support::yarp::*;

use super::yarp_robot::{gazexr_robot, trace, wait_exit};

/// A fixation up and to the left (the eyes released toward it after about
/// a second); the eyes closed from 1.5 s to 2.5 s (the eyelid at its
/// default 100°/s needs 0.8 s to close), and a blink at 3.2 s (0.15 s).
fn blinking_scenario(dir: &Path, duration_s: f64) -> std::path::PathBuf {
    let path = dir.join("scenario.json");
    std::fs::write(
        &path,
        format!(
            r#"{{"duration_s": {duration_s},
                "fixations": [{{"t_s": 0.0, "azimuth_deg": 10.0, "elevation_deg": 6.0}}],
                "blinks": [{{"t_s": 1.5, "duration_s": 1.0}}, {{"t_s": 3.2, "duration_s": 0.15}}]}}"#
        ),
    )
    .unwrap();
    path
}

fn face_config(dir: &Path, face: &str) -> std::path::PathBuf {
    let path = dir.join("config.json");
    std::fs::write(
        &path,
        format!(r#"{{"robot": {{"home_deg": null}}, "face": {face}}}"#),
    )
    .unwrap();
    path
}

/// The eyelid axis's encoder, asked of `/icub/face/rpc:i` by one `yarp rpc`
/// every 20 ms while the test runs: (seconds since `t0`, degrees).
struct EyelidWatch {
    samples: Arc<Mutex<Vec<(f64, f64)>>>,
    child: std::process::Child,
    asker: Option<std::thread::JoinHandle<()>>,
    reader: Option<std::thread::JoinHandle<()>>,
    stop: Arc<std::sync::atomic::AtomicBool>,
}

impl EyelidWatch {
    fn start(t0: Instant) -> Self {
        let mut child = Command::new("yarp")
            .args(["rpc", "/icub/face/rpc:i"])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("yarp rpc");
        let mut stdin = child.stdin.take().unwrap();
        let stdout = child.stdout.take().unwrap();
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let samples = Arc::new(Mutex::new(Vec::new()));
        let asking = stop.clone();
        let asker = std::thread::spawn(move || {
            while !asking.load(std::sync::atomic::Ordering::SeqCst) {
                if writeln!(stdin, "get enc 0").is_err() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        });
        let into = samples.clone();
        let reader = std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                // Response: [is] enc 40.5 [tsta] ...
                let value = line
                    .strip_prefix("Response: [is] enc ")
                    .and_then(|r| r.split_whitespace().next())
                    .and_then(|v| v.parse::<f64>().ok());
                if let Some(v) = value {
                    into.lock().unwrap().push((t0.elapsed().as_secs_f64(), v));
                }
            }
        });
        Self {
            samples,
            child,
            asker: Some(asker),
            reader: Some(reader),
            stop,
        }
    }

    fn finish(mut self) -> Vec<(f64, f64)> {
        self.stop.store(true, std::sync::atomic::Ordering::SeqCst);
        if let Some(a) = self.asker.take() {
            let _ = a.join();
        }
        std::thread::sleep(Duration::from_millis(200));
        let _ = self.child.kill();
        let _ = self.child.wait();
        if let Some(r) = self.reader.take() {
            let _ = r.join();
        }
        self.samples.lock().unwrap().clone()
    }
}

fn face_encoder() -> f64 {
    let reply = yarp_rpc("/icub/face/rpc:i", "get enc 0");
    reply
        .strip_prefix("[is] enc ")
        .and_then(|r| r.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("get enc 0: {reply}"))
}

/// The eyelid axis's control mode (`[pos]`, `[vel]`, ...).
fn face_mode() -> String {
    let reply = yarp_rpc("/icub/face/rpc:i", "get icmd cmod 0");
    reply.split_whitespace().nth(2).unwrap_or(&reply).to_owned()
}

/// The first time after `from_s` at which `f` holds, in `samples`.
fn first_after(samples: &[(f64, f64)], from_s: f64, f: impl Fn(f64) -> bool) -> Option<f64> {
    samples
        .iter()
        .find(|(t, v)| *t >= from_s && f(*v))
        .map(|(t, _)| *t)
}

#[test]
fn the_eyelid_follows_the_operator_s_blinks_within_its_margin_and_opens_at_exit() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(_ns) =
        network("the_eyelid_follows_the_operator_s_blinks_within_its_margin_and_opens_at_exit")
    else {
        return;
    };
    reset_head_modes();
    let dir = temp_dir("yarp-face-board");
    let dir = dir.path();
    let (trace_path, log) = (dir.join("trace.jsonl"), dir.join("stderr.txt"));
    let scenario = blinking_scenario(dir, 4.0);
    let config = face_config(dir, r#"{"eyelids": "board"}"#);
    // In velocity mode before: the mode put back at the end must be it.
    assert!(yarp_rpc("/icub/face/rpc:i", "set icmd cmod 0 vel").contains("ok"));
    let mode_before = face_mode();
    assert_eq!(mode_before, "[vel]");
    let t0 = Instant::now();
    let watch = EyelidWatch::start(t0);
    let mut robot = gazexr_robot(
        &[
            "--config",
            config.to_str().unwrap(),
            "--gaze",
            &format!("scenario:{}", scenario.display()),
            "--exit-after-s",
            "4",
            "--trace",
            trace_path.to_str().unwrap(),
        ],
        &log,
    );
    wait_exit(&mut robot, Duration::from_secs(30), &log);
    std::thread::sleep(Duration::from_millis(300));
    let samples = watch.finish();
    let stderr = std::fs::read_to_string(&log).unwrap();
    let records = trace(&trace_path);
    // The trace: the operator's closedness and the eyelid's reference.
    let face = |r: &gazexr::trace::TraceRecord| {
        r.face.clone().unwrap_or_else(|| panic!("{}", r.to_line()))
    };
    let closed_tick = records
        .iter()
        .find(|r| face(r).operator_closed == Some(1.0))
        .expect("a tick with the eye closed")
        .t_s;
    let commanded = records
        .iter()
        .find(|r| face(r).eyelid_closed > 0.05)
        .expect("a tick asking the eyelid to close")
        .t_s;
    let moved = records
        .iter()
        .find(|r| face(r).eyelid_encoder_deg.is_some_and(|e| e > 5.0))
        .expect("the eyelid's encoder moving")
        .t_s;
    let worst_reference = records
        .iter()
        .filter_map(|r| face(r).eyelid_reference_deg)
        .fold(0.0f64, f64::max);
    // Read back with yarp rpc: closes during the long blink, never past
    // 0.9 × 90 = 81, opens again, and is open after the exit.
    let peak = samples.iter().map(|(_, v)| *v).fold(f64::MIN, f64::max);
    let closed_at = first_after(&samples, 0.0, |v| v > 40.0).expect("the eyelid closing");
    let reopened_at = first_after(&samples, closed_at, |v| v < 5.0).expect("the eyelid reopening");
    let after = face_encoder();
    eprintln!(
        "{} encoder samples by yarp rpc, peak {peak:.2} deg; trace: operator closed at {closed_tick:.3} s \
         (scenario 1.5 s), eyelid asked to close at {commanded:.3} s, its encoder past 5 deg at \
         {moved:.3} s; worst reference {worst_reference:.2} deg; after the exit {after:.2} deg, mode {}",
        samples.len(),
        face_mode()
    );
    assert!(samples.len() > 50, "{} samples", samples.len());
    assert!(peak > 75.0, "the eyelid hardly closed: {peak}");
    assert!(peak <= 81.0 + 0.5, "past the margin: {peak}");
    assert!(worst_reference <= 81.0 + 1e-9, "{worst_reference}");
    assert!(reopened_at > closed_at, "{reopened_at} {closed_at}");
    assert!(after.abs() < 1.0, "not open after the exit: {after}");
    assert_eq!(face_mode(), mode_before, "the face board's mode put back");
    assert!(yarp_rpc("/icub/face/rpc:i", "set icmd cmod 0 pos").contains("ok"));
    assert!((1.49..1.53).contains(&closed_tick), "{closed_tick}");
    assert!(
        commanded - closed_tick < 0.021,
        "{commanded} vs {closed_tick}"
    );
    assert!(moved - closed_tick < 0.2, "{moved} vs {closed_tick}");
    assert!(
        stderr.contains("drives the eyelid in velocity mode"),
        "{stderr}"
    );
}

#[test]
fn a_servo_face_gets_its_strings_and_a_missing_board_is_one_line() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(_ns) = network("a_servo_face_gets_its_strings_and_a_missing_board_is_one_line") else {
        return;
    };
    reset_head_modes();
    let dir = temp_dir("yarp-face-raw");
    let dir = dir.path();
    let log = dir.join("stderr.txt");
    let scenario = blinking_scenario(dir, 4.0);
    // YARP's own reader as the servo face.
    let mut reader = Command::new("yarp")
        .args(["read", "/icub/face/raw/in"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("yarp read");
    std::thread::sleep(Duration::from_millis(1500));
    let config = face_config(dir, r#"{"eyelids": "raw"}"#);
    let mut robot = gazexr_robot(
        &[
            "--config",
            config.to_str().unwrap(),
            "--gaze",
            &format!("scenario:{}", scenario.display()),
            "--exit-after-s",
            "4",
        ],
        &log,
    );
    wait_exit(&mut robot, Duration::from_secs(30), &log);
    std::thread::sleep(Duration::from_millis(300));
    let _ = reader.kill();
    let out = reader.wait_with_output().expect("yarp read");
    let read = String::from_utf8_lossy(&out.stdout).into_owned();
    // Its own log lines ([INFO] ...) aside.
    let lines: Vec<&str> = read
        .lines()
        .map(str::trim)
        .filter(|l| l.starts_with('S'))
        .collect();
    eprintln!("yarp read got {} strings: {lines:?}", lines.len());
    // Open (S60) first, closing to S35 through the rate limit, open again,
    // and S60 last (the exit); each string once per change.
    assert_eq!(lines.first(), Some(&"S60"), "{lines:?}");
    assert!(lines.contains(&"S35"), "{lines:?}");
    assert_eq!(lines.last(), Some(&"S60"), "{lines:?}");
    for w in lines.windows(2) {
        assert_ne!(w[0], w[1], "a string sent twice in a row: {lines:?}");
    }
    let value = |l: &str| l.trim_start_matches('S').parse::<i32>().expect("S<value>");
    assert!(
        lines.iter().all(|l| (35..=60).contains(&value(l))),
        "{lines:?}"
    );

    // A board that is not there: one error line, the eyes still driven
    // (to a target away from where the first run left them).
    let back = dir.join("scenario-back.json");
    std::fs::write(
        &back,
        r#"{"duration_s": 5.0, "fixations": [{"t_s": 0.0, "azimuth_deg": -10.0, "elevation_deg": -6.0}]}"#,
    )
    .unwrap();
    let log2 = dir.join("stderr-missing.txt");
    let trace2 = dir.join("trace-missing.jsonl");
    let config = face_config(dir, r#"{"eyelids": "board", "board": "/nobody/face"}"#);
    let mut robot = gazexr_robot(
        &[
            "--config",
            config.to_str().unwrap(),
            "--gaze",
            &format!("scenario:{}", back.display()),
            "--exit-after-s",
            "5",
            "--trace",
            trace2.to_str().unwrap(),
        ],
        &log2,
    );
    wait_exit(&mut robot, Duration::from_secs(30), &log2);
    let stderr = std::fs::read_to_string(&log2).unwrap();
    let said = stderr
        .lines()
        .filter(|l| l.contains("face board /nobody/face") && l.contains("the eyelid is not driven"))
        .count();
    assert_eq!(said, 1, "{stderr}");
    let records = trace(&trace2);
    let fastest = records
        .iter()
        .filter_map(|r| {
            r.command
                .map(|c| c.version_deg_s.abs().max(c.tilt_deg_s.abs()))
        })
        .fold(0.0f64, f64::max);
    assert!(
        fastest > 1.0,
        "the eyes were not driven: {fastest} deg/s at most over {} ticks\n{stderr}",
        records.len()
    );
}

/// Across the long link: a viewer's messages carry the face (the eyes
/// closed); `gazexr robot` closes the eyelid, and opens it once the
/// messages stop (lost face data: stale after 0.1 s, open after the 0.5 s
/// timeout).
#[test]
fn the_face_over_the_gaze_link_closes_the_eyelid_and_lost_data_opens_it() {
    use gazexr::gaze::link::{unix_now_s, FaceItem, GazeSender, HeadItem};
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("the_face_over_the_gaze_link_closes_the_eyelid_and_lost_data_opens_it")
    else {
        return;
    };
    reset_head_modes();
    let dir = temp_dir("yarp-face-link");
    let dir = dir.path();
    let (trace_path, log) = (dir.join("trace.jsonl"), dir.join("stderr.txt"));
    let config = face_config(dir, r#"{"eyelids": "board"}"#);
    let t0 = Instant::now();
    let watch = EyelidWatch::start(t0);
    let mut robot = gazexr_robot(
        &[
            "--config",
            config.to_str().unwrap(),
            "--exit-after-s",
            "60",
            "--trace",
            trace_path.to_str().unwrap(),
        ],
        &log,
    );
    let sender = GazeSender::new(
        ns.clone(),
        "/gazexr/gaze:i",
        "/gazexr/test/face-viewer/gaze:o",
        None,
    );
    let mut signals = gazexr_core::FaceSignals::default();
    signals.set_named("openness_left", 0.0);
    signals.set_named("openness_right", 0.1);
    let face = FaceItem {
        age_s: 0.01,
        signals,
    };
    let gaze = gazexr_core::Stereo::new(None, None);
    let send_for = |d: Duration| {
        let until = Instant::now() + d;
        while Instant::now() < until {
            sender.send_tick(&gaze, HeadItem::AtReference, Some(face), unix_now_s());
            std::thread::sleep(Duration::from_millis(10));
        }
    };
    // Until the link is up, then 2 s of closed eyes.
    while sender.state().sent == 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(15),
            "{:?}",
            sender.state()
        );
        send_for(Duration::from_millis(10));
    }
    send_for(Duration::from_secs(2));
    let state_closed = yarp_rpc("/gazexr/robot/rpc:i", "getFaceState");
    // The lab's switch: the face paused (the eyelid opens, the gaze goes
    // on), then followed again.
    assert!(yarp_rpc("/gazexr/robot/rpc:i", "pauseFace").contains("ok"));
    let paused_s = t0.elapsed().as_secs_f64();
    send_for(Duration::from_secs(2));
    let state_paused = yarp_rpc("/gazexr/robot/rpc:i", "getFaceState");
    assert!(yarp_rpc("/gazexr/robot/rpc:i", "resumeFace").contains("ok"));
    let resumed_s = t0.elapsed().as_secs_f64();
    send_for(Duration::from_secs(2));
    let stopped_s = t0.elapsed().as_secs_f64();
    drop(sender);
    std::thread::sleep(Duration::from_millis(2000));
    interrupt(&robot);
    wait_exit(&mut robot, Duration::from_secs(30), &log);
    let samples = watch.finish();
    let closed_s = first_after(&samples, 0.0, |v| v > 60.0).expect("the eyelid closing");
    let paused_open_s =
        first_after(&samples, paused_s, |v| v < 5.0).expect("the eyelid opening while paused");
    let reclosed_s =
        first_after(&samples, resumed_s, |v| v > 60.0).expect("the eyelid closing again");
    let opened_s = first_after(&samples, stopped_s, |v| v < 5.0).expect("the eyelid opening");
    eprintln!(
        "getFaceState closed: {state_closed}; paused: {state_paused}; paused at {paused_s:.2} s, \
         open {:.2} s later; resumed at {resumed_s:.2} s, closed {:.2} s later",
        paused_open_s - paused_s,
        reclosed_s - resumed_s
    );
    assert!(state_closed.starts_with("running"), "{state_closed}");
    assert!(state_closed.contains("operator 1"), "{state_closed}");
    assert!(state_paused.starts_with("paused"), "{state_paused}");
    assert!(state_paused.contains("operator none"), "{state_paused}");
    assert!(paused_open_s < resumed_s, "{paused_open_s} {resumed_s}");
    assert!(reclosed_s < stopped_s, "{reclosed_s} {stopped_s}");
    eprintln!(
        "the eyelid past 60 deg at {closed_s:.2} s; the messages stopped at {stopped_s:.2} s, \
         the eyelid below 5 deg {:.2} s later",
        opened_s - stopped_s
    );
    assert!(closed_s < stopped_s, "{closed_s} {stopped_s}");
    // Stale after 0.1 s, the timeout 0.5 s from the last sample, then 81 deg
    // back at up to 100 deg/s (0.8 s) and the law's last exponential part.
    assert!(opened_s - stopped_s < 2.5, "{opened_s} {stopped_s}");
    assert!(
        opened_s - stopped_s > 0.5,
        "opened before the timeout: {opened_s} {stopped_s}"
    );
    let records = trace(&trace_path);
    // The robot took the less open eye: closedness 1.
    assert!(
        records.iter().any(|r| r
            .face
            .as_ref()
            .is_some_and(|f| f.operator_closed == Some(1.0))),
        "no tick saw the closed eyes"
    );
}

/// DESIGN §9's expressions to the iCub emotion interface: exactly the
/// expected `set` commands, every part again after a reconnection, and a
/// hung interface holds up no tick.
#[test]
fn the_expressions_reach_the_emotion_interface_again_after_a_reconnection() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(_ns) =
        network("the_expressions_reach_the_emotion_interface_again_after_a_reconnection")
    else {
        return;
    };
    reset_head_modes();
    let dir = temp_dir("yarp-face-emotions");
    let dir = dir.path();
    let log = dir.join("stderr.txt");
    let scenario = dir.join("scenario.json");
    std::fs::write(
        &scenario,
        r#"{"duration_s": 7.0,
            "fixations": [{"t_s": 0.0, "azimuth_deg": 0.0, "elevation_deg": 0.0}],
            "face": [{"t_s": 1.0, "smile": 0.6},
                     {"t_s": 2.0, "smile": 0.6, "jaw_open": 0.5},
                     {"t_s": 5.0, "wide": 0.5},
                     {"t_s": 6.0}]}"#,
    )
    .unwrap();
    let port = "/icub/face/emotions/in";
    let first = rpc_recorder(port, 50);
    std::thread::sleep(Duration::from_millis(1500));
    let config = face_config(dir, r#"{"expressions": "icub"}"#);
    let t0 = Instant::now();
    let mut robot = gazexr_robot(
        &[
            "--config",
            config.to_str().unwrap(),
            "--gaze",
            &format!("scenario:{}", scenario.display()),
            "--exit-after-s",
            "7",
        ],
        &log,
    );
    // The interface restarts at 2.5 s.
    while t0.elapsed() < Duration::from_millis(2500) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let heard_first = sets_heard(first);
    let second = rpc_recorder(port, 50);
    wait_exit(&mut robot, Duration::from_secs(30), &log);
    let heard_second = sets_heard(second);
    eprintln!("the first interface heard {heard_first:?}; the second {heard_second:?}");
    assert_eq!(
        heard_first,
        ["leb neu", "reb neu", "mou neu", "mou hap", "mou sur"],
        "{}",
        std::fs::read_to_string(&log).unwrap()
    );
    assert_eq!(
        heard_second,
        [
            "leb neu", "reb neu", "mou sur", // all again after the reconnection
            "leb sur", "reb sur", "mou neu", // wide eyes at 5 s
            "leb neu", "reb neu", // neutral at 6 s
        ]
    );

    // A hung interface (it never answers): the ticks go on, evenly.
    let hung = rpc_recorder(port, 0);
    std::thread::sleep(Duration::from_millis(1500));
    let (log2, trace2) = (dir.join("stderr-hung.txt"), dir.join("trace-hung.jsonl"));
    let mut robot = gazexr_robot(
        &[
            "--config",
            config.to_str().unwrap(),
            "--gaze",
            &format!("scenario:{}", scenario.display()),
            "--exit-after-s",
            "3",
            "--trace",
            trace2.to_str().unwrap(),
        ],
        &log2,
    );
    wait_exit(&mut robot, Duration::from_secs(30), &log2);
    let _ = sets_heard(hung);
    let records = trace(&trace2);
    let worst_gap = records
        .windows(2)
        .map(|w| w[1].t_s - w[0].t_s)
        .fold(0.0f64, f64::max);
    let stderr = std::fs::read_to_string(&log2).unwrap();
    eprintln!(
        "hung interface: {} ticks in 3 s, the longest gap {worst_gap:.4} s",
        records.len()
    );
    assert!(records.len() > 250, "{} ticks", records.len());
    assert!(worst_gap < 0.05, "a tick waited {worst_gap} s");
    assert!(
        stderr.contains("emotion interface /icub/face/emotions/in") && stderr.contains("not shown"),
        "{stderr}"
    );
}

/// ergoCub's emotions (`face.expressions` "ergocub"): one `setEmotion`
/// for the whole face to YARP's own `yarp rpcserver` on the default
/// `/ergoCubEmotions/rpc`, named by the default `face.ergocub_names`, and
/// only when the whole face's emotion changes (wide eyes after the open
/// mouth are `alert` both: nothing is sent).
#[test]
fn ergocub_s_emotions_get_one_set_emotion_per_change() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(_ns) = network("ergocub_s_emotions_get_one_set_emotion_per_change") else {
        return;
    };
    reset_head_modes();
    let dir = temp_dir("yarp-face-ergocub");
    let dir = dir.path();
    let log = dir.join("stderr.txt");
    let scenario = dir.join("scenario.json");
    std::fs::write(
        &scenario,
        r#"{"duration_s": 5.5,
            "fixations": [{"t_s": 0.0, "azimuth_deg": 0.0, "elevation_deg": 0.0}],
            "face": [{"t_s": 1.0, "smile": 0.6},
                     {"t_s": 2.0, "smile": 0.6, "jaw_open": 0.5},
                     {"t_s": 3.0, "wide": 0.5},
                     {"t_s": 4.0, "sad": 0.5},
                     {"t_s": 4.8}]}"#,
    )
    .unwrap();
    let server = rpc_recorder("/ergoCubEmotions/rpc", 50);
    std::thread::sleep(Duration::from_millis(1500));
    let config = face_config(dir, r#"{"expressions": "ergocub"}"#);
    let mut robot = gazexr_robot(
        &[
            "--config",
            config.to_str().unwrap(),
            "--gaze",
            &format!("scenario:{}", scenario.display()),
            "--exit-after-s",
            "5.5",
        ],
        &log,
    );
    wait_exit(&mut robot, Duration::from_secs(30), &log);
    let heard = calls_heard(server);
    eprintln!("ergoCub's emotions heard {heard:?}");
    assert_eq!(
        heard,
        [
            "setEmotion neutral",
            "setEmotion happy",
            "setEmotion alert",
            "setEmotion shy",
            "setEmotion neutral"
        ],
        "{}",
        std::fs::read_to_string(&log).unwrap()
    );
}
