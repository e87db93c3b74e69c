//! `gazexr robot`, the controller next to the robot, run as a user runs it
//! against real YARP 3.5 (the loopback network of `.ci/yarp.sh start`): a
//! scripted fixation moves the fake head as commanded, the gaze port takes
//! fresh gaze and ignores stale and malformed messages, a killed and
//! restarted head is let go of and rejoined, so is a frozen one whose
//! encoders go stale, and the controller gives way to a viewer that starts
//! driving the eyes itself. What the head did is read back with YARP's own
//! `yarp rpc`; what gazexr did, from its trace.
//!
//! Without the network these tests skip, except under CI (env `CI`).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use gazexr::gaze::link::{unix_now_s, GazeSender};
use gazexr::trace::{read_trace, TraceRecord};
use gazexr_core::{Ray, Stereo};
use gazexr_test_support::temp_dir;
use gazexr_test_support::yarp::*;
use glam::DVec3;
use serde_json::Value;

const GAZE_PORT: &str = "/gazexr/gaze:i";

/// A scenario that fixates one target up and to the left from the start.
pub(crate) fn scenario(dir: &Path, duration_s: f64) -> PathBuf {
    let path = dir.join("scenario.json");
    std::fs::write(
        &path,
        format!(
            r#"{{"duration_s": {duration_s}, "fixations": [{{"t_s": 0.0, "azimuth_deg": 10.0, "elevation_deg": 6.0}}]}}"#
        ),
    )
    .unwrap();
    path
}

/// `gazexr robot`; `GAZEXR_ROBOT_TEST_EXE` names another build (to measure
/// an older one against the same peers).
pub(crate) fn gazexr_robot(args: &[&str], stderr_to: &Path) -> Child {
    let exe = std::env::var("GAZEXR_ROBOT_TEST_EXE")
        .unwrap_or_else(|_| env!("CARGO_BIN_EXE_gazexr").into());
    // Its state (the eye modes' record, the gaze counters) beside its log,
    // not in the home folder: one test's record is no other test's.
    let state = stderr_to.parent().map(|d| d.join("state"));
    // Without homing unless the test brings its config: these tests measure
    // the motion their commands made, which homing at exit would undo.
    let mut config_args: Vec<String> = Vec::new();
    if !args.contains(&"--config") {
        let no_home = stderr_to.with_extension("no-home.json");
        std::fs::write(&no_home, r#"{"robot": {"home_deg": null}}"#).unwrap();
        config_args = vec!["--config".into(), no_home.display().to_string()];
    }
    Command::new(exe)
        .arg("robot")
        .args(args)
        .args(&config_args)
        .envs(state.map(|s| ("XDG_STATE_HOME", s)))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(stderr_to).unwrap())
        .spawn()
        .expect("spawn gazexr robot")
}

pub(crate) fn wait_exit(child: &mut Child, limit: Duration, log: &Path) {
    let t0 = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            assert!(
                status.success(),
                "gazexr robot failed ({status}):\n{}",
                std::fs::read_to_string(log).unwrap_or_default()
            );
            return;
        }
        if t0.elapsed() > limit {
            child.kill().ok();
            panic!(
                "gazexr robot did not end within {limit:?}:\n{}",
                std::fs::read_to_string(log).unwrap_or_default()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

pub(crate) fn trace(path: &Path) -> Vec<TraceRecord> {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    read_trace(std::io::BufReader::new(file)).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// What `gazexr robot` adds to a tick (`extra.robot`: link, sent, gaze, gaze_age_s).
pub(crate) fn robot_extra(r: &TraceRecord) -> &Value {
    r.extra
        .as_ref()
        .map_or(&Value::Null, |extra| &extra["robot"])
}

/// The tick's command (every tick of `gazexr robot` has one).
fn command(r: &TraceRecord) -> gazexr_core::JointVelocities {
    r.command
        .unwrap_or_else(|| panic!("no command: {}", r.to_line()))
}

/// What the trace's sent commands add up to, per joint (tilt, version,
/// vergence): each command holds until the next tick's.
fn commanded_motion(records: &[TraceRecord]) -> [f64; 3] {
    let mut moved = [0.0; 3];
    for pair in records.windows(2) {
        if !sent(&pair[0]) {
            continue;
        }
        let dt = pair[1].t_s - pair[0].t_s;
        let c = command(&pair[0]).as_array();
        for k in 0..3 {
            moved[k] += c[k] * dt;
        }
    }
    moved
}

#[test]
fn a_scripted_fixation_moves_the_head_as_commanded_and_leaves_it_as_found() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(_ns) =
        network("a_scripted_fixation_moves_the_head_as_commanded_and_leaves_it_as_found")
    else {
        return;
    };
    reset_head_modes();
    let dir = temp_dir("yarp-robot-scripted");
    let dir = dir.path();
    let (scenario, trace_path, log) = (
        scenario(dir, 10.0),
        dir.join("trace.jsonl"),
        dir.join("stderr.txt"),
    );
    let before = yarp_encoders();
    let mut child = gazexr_robot(
        &[
            "--gaze",
            &format!("scenario:{}", scenario.display()),
            "--exit-after-s",
            "3",
            "--trace",
            trace_path.to_str().unwrap(),
        ],
        &log,
    );
    wait_exit(&mut child, Duration::from_secs(30), &log);
    let after = yarp_encoders();
    let records = trace(&trace_path);
    assert!(records.len() > 200, "{} ticks in 3 s", records.len());
    let commanded = commanded_motion(&records);
    for (k, axis) in [(0, 3), (1, 4)] {
        let moved = after[axis] - before[axis];
        eprintln!(
            "axis {axis}: moved {moved:.3} deg, the trace's sent commands add up to {:.3} deg",
            commanded[k]
        );
        assert!(
            (moved - commanded[k]).abs() < 0.15 * commanded[k].abs() + 0.2,
            "axis {axis}: moved {moved:.3} deg, commanded {:.3} deg",
            commanded[k]
        );
    }
    // Up and to the left (docs/design.md §1: tilt + up, version − left).
    assert!(commanded[0] > 2.0 && commanded[1] < -2.0, "{commanded:?}");
    // The trace's last reading is what YARP reports (the head is still now).
    let last = &records.last().unwrap().measured;
    assert!(
        (last.tilt_deg - after[3]).abs() < 0.3,
        "{last:?} vs {after:?}"
    );
    assert_eye_modes("pos", "control mode put back");
    let stderr = std::fs::read_to_string(&log).unwrap();
    assert!(stderr.contains("head link up 1 time(s)"), "{stderr}");
}

/// Gaze rays from both operator eyes towards a point up and to the left on the quads.
pub(crate) fn up_left_gaze() -> Stereo<Option<Ray>> {
    let target = DVec3::new(-0.3, 0.2, -0.8);
    Stereo::from_fn(|eye| {
        let origin = DVec3::new(eye.side_sign() * 0.032, 0.0, 0.0);
        Some(Ray::new(origin, target - origin))
    })
}

#[test]
fn the_gaze_port_takes_fresh_gaze_and_ignores_stale_and_malformed_messages() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) =
        network("the_gaze_port_takes_fresh_gaze_and_ignores_stale_and_malformed_messages")
    else {
        return;
    };
    reset_head_modes();
    let dir = temp_dir("yarp-robot-port");
    let dir = dir.path();
    let (trace_path, log) = (dir.join("trace.jsonl"), dir.join("stderr.txt"));
    let mut child = gazexr_robot(
        &[
            "--exit-after-s",
            "60",
            "--quiet",
            "--trace",
            trace_path.to_str().unwrap(),
        ],
        &log,
    );
    let sender = GazeSender::new(ns.clone(), GAZE_PORT, "/gazexr/test/gaze:o", None);
    let gaze = up_left_gaze();
    // Fresh gaze, 150 messages (the port may take a moment to appear)...
    let t0 = Instant::now();
    while sender.state().sent < 150 {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "the gaze does not go out: {:?}",
            sender.state()
        );
        sender.send(&gaze, unix_now_s());
        std::thread::sleep(Duration::from_millis(10));
    }
    // ... a pause, then gaze stamped half a second before it is sent (as if
    // it had waited in a queue): newer than the last fresh one, but stale.
    std::thread::sleep(Duration::from_millis(700));
    for _ in 0..100 {
        sender.send(&gaze, unix_now_s() - 0.5);
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(sender.state().connected, "{:?}", sender.state());
    // A peer that writes something else: YARP's own `yarp write`.
    let mut writer = Command::new("yarp")
        .args(["write", "/gazexr/test/writer", GAZE_PORT])
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("yarp write");
    std::thread::sleep(Duration::from_millis(1000));
    writeln!(writer.stdin.as_mut().unwrap(), "hello 1 2").unwrap();
    std::thread::sleep(Duration::from_millis(300));
    drop(writer.stdin.take());
    let _ = writer.wait();
    // Ctrl-C once everything was sent.
    interrupt(&child);
    wait_exit(&mut child, Duration::from_secs(30), &log);

    let records = trace(&trace_path);
    let label = |r: &TraceRecord| robot_extra(r)["gaze"].as_str().unwrap_or("").to_owned();
    let fresh: Vec<&TraceRecord> = records.iter().filter(|r| label(r) == "fresh").collect();
    let stale: Vec<&TraceRecord> = records.iter().filter(|r| label(r) == "stale").collect();
    assert!(fresh.len() > 80, "{} fresh ticks", fresh.len());
    assert!(stale.len() > 80, "{} stale ticks", stale.len());
    // Fresh ticks carry exactly the rays sent, and they move the eyes.
    let d = fresh[0]
        .gaze
        .left
        .unwrap_or_else(|| panic!("a fresh tick without a left ray: {}", fresh[0].to_line()))
        .direction;
    let want = gaze.left.unwrap().direction;
    assert!(
        (d[0] - want.x).abs() < 1e-12 && (d[1] - want.y).abs() < 1e-12,
        "{d:?}"
    );
    assert!(
        fresh.iter().any(|r| command(r).version_deg_s < -1.0),
        "fresh gaze up-left must turn the eyes left"
    );
    // The delayed messages were taken and judged half a second old.
    let delayed = stale
        .iter()
        .filter(|r| {
            robot_extra(r)["gaze_age_s"]
                .as_f64()
                .is_some_and(|a| (0.45..0.6).contains(&a))
        })
        .count();
    assert!(
        delayed > 50,
        "only {delayed} ticks saw the delayed gaze as 0.5 s old"
    );
    // Stale ticks have no gaze; once the hold-over (0.25 s) is spent, no motion.
    for r in &stale {
        assert_eq!(r.gaze.left, None, "{}", r.to_line());
    }
    let last_fresh_s = fresh.last().unwrap().t_s;
    let after_hold_over: Vec<&&TraceRecord> = stale
        .iter()
        .filter(|r| r.t_s > last_fresh_s + 0.3)
        .collect();
    assert!(
        after_hold_over.len() > 50,
        "{} stale ticks after the hold-over",
        after_hold_over.len()
    );
    for r in after_hold_over {
        for v in command(r).as_array() {
            assert_eq!(v, 0.0, "stale gaze still moves the eyes: {}", r.to_line());
        }
    }
    let stderr = std::fs::read_to_string(&log).unwrap();
    assert!(
        stderr.contains("(1 malformed, 0 out of order, 0 from a second viewer, 0 unauthenticated"),
        "{stderr}"
    );
    assert!(
        stderr.contains("ignoring a message from /gazexr/test/writer"),
        "{stderr}"
    );
    assert_eye_modes("pos", "control mode put back");
}

/// `gazexr robot` on a scripted fixation for 14 s, its head taken away
/// by `.ci/yarp.sh OUTAGE` at about 3 s and given back by `.ci/yarp.sh
/// BACK` 3 s later: its trace and its stderr.
fn through_an_outage(name: &str, outage: &str, back: &str) -> (Vec<TraceRecord>, String) {
    let dir = temp_dir(&format!("yarp-robot-{name}"));
    let dir = dir.path();
    let (scenario, trace_path, log) = (
        scenario(dir, 60.0),
        dir.join("trace.jsonl"),
        dir.join("stderr.txt"),
    );
    let mut child = gazexr_robot(
        &[
            "--gaze",
            &format!("scenario:{}", scenario.display()),
            "--exit-after-s",
            "14",
            "--trace",
            trace_path.to_str().unwrap(),
        ],
        &log,
    );
    std::thread::sleep(Duration::from_secs(3));
    script(outage);
    std::thread::sleep(Duration::from_secs(3));
    script(back);
    wait_exit(&mut child, Duration::from_secs(40), &log);
    let stderr = std::fs::read_to_string(&log).unwrap();
    (trace(&trace_path), stderr)
}

/// The trace's head link state (`up`/`down`) of one tick.
fn link(r: &TraceRecord) -> &str {
    robot_extra(r)["link"].as_str().unwrap_or("")
}

/// Whether the tick's command reached the head.
fn sent(r: &TraceRecord) -> bool {
    robot_extra(r)["sent"] == Value::Bool(true)
}

#[test]
fn a_killed_and_restarted_head_is_let_go_and_rejoined() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(_ns) = network("a_killed_and_restarted_head_is_let_go_and_rejoined") else {
        return;
    };
    reset_head_modes();
    let (records, stderr) = through_an_outage("restart", "stop-head", "start-head");
    let after = yarp_encoders();

    let first_down = records
        .iter()
        .position(|r| link(r) == "down")
        .expect("the link went down");
    let last_down = records.iter().rposition(|r| link(r) == "down").unwrap();
    assert!(records[..first_down].iter().filter(|r| sent(r)).count() > 100);
    assert!(
        records[first_down..=last_down]
            .iter()
            .filter(|r| link(r) == "down")
            .all(|r| !sent(r)),
        "nothing is sent while the link is down"
    );
    let rejoined = records[last_down + 1..].iter().filter(|r| sent(r)).count();
    let down_s = records[last_down].t_s - records[first_down].t_s;
    let unsent_before_down = records[..first_down]
        .iter()
        .rev()
        .take_while(|r| !sent(r))
        .count();
    eprintln!(
        "link down for {down_s:.2} s (head stopped for 3 s, then restarted), \
         {unsent_before_down} unsent ticks before it was declared down, \
         {rejoined} ticks commanded after"
    );
    assert!(
        rejoined > 100,
        "{rejoined} ticks commanded after the restart"
    );
    // The new head starts at zero, and the eyes moved again on it.
    let tilt = |r: &TraceRecord| r.measured.tilt_deg;
    assert!(tilt(&records[first_down]) > 1.0);
    assert!(
        records[last_down + 1..].iter().any(|r| tilt(r).abs() < 0.5),
        "no reading of the new head at zero"
    );
    assert!(after[3] > 1.0 && after[4] < -1.0, "{after:?}");
    assert!(stderr.contains("head link up 2 time(s)"), "{stderr}");
    assert_eye_modes("pos", "control mode put back");
}

#[test]
fn a_frozen_head_goes_stale_is_let_go_and_rejoined_when_it_thaws() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(_ns) = network("a_frozen_head_goes_stale_is_let_go_and_rejoined_when_it_thaws") else {
        return;
    };
    reset_head_modes();
    // The head stops streaming and answering, but its ports stay open:
    // only the encoders' age tells gazexr that something is wrong.
    let (records, stderr) = through_an_outage("freeze", "freeze-head", "thaw-head");
    let t = |r: &TraceRecord| r.t_s;
    let first_down = records
        .iter()
        .position(|r| link(r) == "down")
        .expect("the link went down");
    let last_down = records.iter().rposition(|r| link(r) == "down").unwrap();
    let last_sent_before = records[..first_down]
        .iter()
        .rposition(&sent)
        .expect("commands before the freeze");
    // The freeze began about 3 s after the start (a little less on the
    // child's clock, which starts once it is up); the last command went out
    // before the staleness bound (robot.stale_after_s, 0.5 s) ran out.
    let last_sent_s = t(&records[last_sent_before]);
    assert!(
        (1.5..3.9).contains(&last_sent_s),
        "last command before the freeze at {last_sent_s:.2} s"
    );
    assert!(
        t(&records[first_down]) - last_sent_s < 1.0,
        "declared down {:.2} s after the last command",
        t(&records[first_down]) - last_sent_s
    );
    assert!(
        records[last_sent_before + 1..=last_down]
            .iter()
            .all(|r| !sent(r)),
        "nothing is sent between the freeze and the rejoin"
    );
    let rejoined = records[last_down + 1..].iter().filter(|r| sent(r)).count();
    eprintln!(
        "last command at {last_sent_s:.2} s (head frozen at ~3 s), link down from {:.2} s \
         to {:.2} s (thawed at ~6 s), {rejoined} ticks commanded after",
        t(&records[first_down]),
        t(&records[last_down])
    );
    assert!(rejoined > 100, "{rejoined} ticks commanded after the thaw");
    // The head's link runs on a thread of its own: its reconnection
    // attempts to the frozen head (each up to its deadline) hold up no tick.
    let longest_gap_s = records
        .windows(2)
        .map(|w| t(&w[1]) - t(&w[0]))
        .fold(0.0, f64::max);
    eprintln!(
        "longest gap between two ticks: {:.0} ms",
        longest_gap_s * 1e3
    );
    // (2 s before; the bound leaves room for a loaded CI machine.)
    assert!(
        longest_gap_s < 0.5,
        "the ticks stopped for {longest_gap_s:.2} s while the head was frozen"
    );
    assert!(stderr.contains("encoders stale for"), "{stderr}");
    assert!(stderr.contains("head link up 2 time(s)"), "{stderr}");
    assert_eye_modes("pos", "control mode put back");
}

#[test]
fn gazexr_robot_gives_way_to_a_viewer_that_starts_driving_the_eyes() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("gazexr_robot_gives_way_to_a_viewer_that_starts_driving_the_eyes")
    else {
        return;
    };
    reset_head_modes();
    let dir = temp_dir("yarp-robot-give-way");
    let dir = dir.path();
    let (scenario, log) = (scenario(dir, 60.0), dir.join("stderr.txt"));
    let mut child = gazexr_robot(
        &[
            "--gaze",
            &format!("scenario:{}", scenario.display()),
            "--exit-after-s",
            "30",
        ],
        &log,
    );
    // With scripted gaze there is no gaze port: its encoder port says it runs.
    let started = std::panic::catch_unwind(|| {
        wait_for_port(&ns, "/gazexr/robot/head/state:i", Duration::from_secs(10))
    });
    if started.is_err() {
        child.kill().ok();
        panic!(
            "gazexr robot did not start:\n{}",
            std::fs::read_to_string(&log).unwrap_or_default()
        );
    }
    std::thread::sleep(Duration::from_secs(2));
    // A viewer that drives the eyes itself opens the head's encoder port
    // under the plain prefix: here YARP's own `yarp read` stands in for one
    // that won the start-up race.
    let viewer_port = "/gazexr/head/state:i";
    let mut viewer = Command::new("yarp")
        .args(["read", viewer_port])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("yarp read");
    let t0 = Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        if t0.elapsed() > Duration::from_secs(15) {
            child.kill().ok();
            viewer.kill().ok();
            panic!(
                "gazexr robot did not give way:\n{}",
                std::fs::read_to_string(&log).unwrap_or_default()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let gave_way_s = t0.elapsed().as_secs_f64();
    let stderr = std::fs::read_to_string(&log).unwrap();
    // The eyes were left still and in velocity mode, for the viewer.
    let a = yarp_encoders();
    std::thread::sleep(Duration::from_millis(500));
    let b = yarp_encoders();
    viewer.kill().ok();
    let _ = viewer.wait();
    eprintln!("gave way {gave_way_s:.2} s after the viewer's port opened; eyes at {b:?}");
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("a viewer started driving this robot's eyes"),
        "{stderr}"
    );
    assert!(a[3] > 0.5 && a[4] < -0.5, "the eyes had moved: {a:?}");
    for axis in 3..6 {
        assert!(
            (a[axis] - b[axis]).abs() < 1e-6,
            "axis {axis} still moves after giving way: {a:?} then {b:?}"
        );
    }
    assert_eye_modes("vel", "the modes are left to the viewer");
    assert!(!gazexr::robot::yarp::port_alive(
        &ns,
        "/gazexr/robot/head/state:i"
    ));
    reset_head_modes();
}

#[test]
fn a_second_controller_is_refused_while_gazexr_robot_runs() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("a_second_controller_is_refused_while_gazexr_robot_runs") else {
        return;
    };
    reset_head_modes();
    let dir = temp_dir("yarp-robot-refuse");
    let dir = dir.path();
    let log = dir.join("stderr.txt");
    let mut child = gazexr_robot(&["--exit-after-s", "20", "--quiet"], &log);
    wait_for_port(&ns, GAZE_PORT, Duration::from_secs(10));
    // The headset refuses before it looks for an OpenXR runtime.
    let out = Command::new(env!("CARGO_BIN_EXE_gazexr"))
        .args(["headset", "--robot", "yarp", "--controller", "here"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    // So does a second controller.
    let second = Command::new(env!("CARGO_BIN_EXE_gazexr"))
        .args(["robot", "--exit-after-s", "5"])
        .output()
        .unwrap();
    let second_stderr = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(1), "{second_stderr}");
    assert!(
        second_stderr.contains("another `gazexr robot` already serves /gazexr/gaze:i"),
        "{second_stderr}"
    );
    // Ctrl-C: the controller ends cleanly (modes back, port unregistered).
    interrupt(&child);
    wait_exit(&mut child, Duration::from_secs(10), &log);
    assert!(!gazexr::robot::yarp::port_alive(&ns, GAZE_PORT));
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("already drives this robot"), "{stderr}");
    assert!(stderr.contains("--controller remote"), "{stderr}");
}

/// DESIGN §8 over YARP: a viewer's gaze messages carry the head turned 15°
/// left and 5° up; `gazexr robot` drives the fake head's neck axes there in
/// velocity mode, reads them back from the head's state vector, and at exit
/// puts every axis it drove back in position mode.
#[test]
fn the_neck_follows_the_head_the_gaze_messages_carry_and_is_left_as_found() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) =
        network("the_neck_follows_the_head_the_gaze_messages_carry_and_is_left_as_found")
    else {
        return;
    };
    reset_head_modes();
    let dir = temp_dir("yarp-robot-neck");
    let dir = dir.path();
    let (trace_path, log) = (dir.join("trace.jsonl"), dir.join("stderr.txt"));
    let mut child = gazexr_robot(
        &[
            "--exit-after-s",
            "60",
            "--quiet",
            "--trace",
            trace_path.to_str().unwrap(),
        ],
        &log,
    );
    let sender = GazeSender::new(ns.clone(), GAZE_PORT, "/gazexr/test/gaze:o", None);
    let head = gazexr_core::HeadAngles {
        yaw_deg: 15.0,
        pitch_deg: 5.0,
        roll_deg: 0.0,
    };
    let t0 = Instant::now();
    let mut modes_while_driven = Vec::new();
    while t0.elapsed() < Duration::from_millis(2500) {
        sender.send_with_head(
            &up_left_gaze(),
            gazexr::gaze::link::HeadItem::Pose(head.rotation()),
            unix_now_s(),
        );
        std::thread::sleep(Duration::from_millis(10));
        if modes_while_driven.is_empty() && t0.elapsed() > Duration::from_millis(2000) {
            modes_while_driven = (0..3).map(yarp_mode).collect();
        }
    }
    let encoders = yarp_encoders();
    interrupt(&child);
    wait_exit(&mut child, Duration::from_secs(30), &log);
    let records = trace(&trace_path);
    let with_head = records
        .iter()
        .filter(|r| r.head.is_some_and(|h| (h.yaw_deg - 15.0).abs() < 1e-6))
        .count();
    let last_neck = records
        .iter()
        .rev()
        .find_map(|r| r.measured_neck)
        .expect("the neck in the trace");
    eprintln!(
        "neck axes {:?} while driven; encoders pitch {:.3} roll {:.3} yaw {:.3} deg after 2.5 s \
         (the trace's last neck reading {last_neck:?}); {with_head} ticks with the head",
        modes_while_driven, encoders[0], encoders[1], encoders[2]
    );
    assert_eq!(modes_while_driven, ["vel", "vel", "vel"]);
    // The head's yaw-pitch in the neck's pitch-roll-yaw chain (DESIGN §8;
    // the decomposition is checked by hand in gazexr-core's tests): a
    // little roll comes with it.
    let want = gazexr_core::NeckAngles::from_rotation(head.rotation());
    for (axis, got, want) in [
        ("pitch", encoders[0], want.pitch_deg),
        ("roll", encoders[1], want.roll_deg),
        ("yaw", encoders[2], want.yaw_deg),
    ] {
        assert!((got - want).abs() < 0.5, "neck {axis} {got} vs {want}");
    }
    assert!(
        (last_neck.yaw_deg - encoders[2]).abs() < 0.5,
        "{last_neck:?}"
    );
    assert!(with_head > 100, "{with_head} ticks");
    // The eyes are commanded as before: toward the gaze up and to the left.
    assert!(
        records.iter().any(|r| command(r).version_deg_s < -1.0),
        "the eyes were not turned left"
    );
    for j in 0..6 {
        assert_eq!(yarp_mode(j), "pos", "axis {j}: control mode put back");
    }
}

/// Homing (`robot.home_deg`): `gazexr robot` moves the real eyes home in
/// position mode as it starts, then follows the gaze in velocity mode (a
/// scripted fixation up-left), and moves them home again at exit; the
/// fake head's own encoders, read with `yarp rpc`, show both.
#[test]
fn the_eyes_go_home_at_start_and_at_exit() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(_ns) = network("the_eyes_go_home_at_start_and_at_exit") else {
        return;
    };
    reset_head_modes();
    let dir = temp_dir("yarp-robot-home");
    let dir = dir.path();
    // Down and to the right: the scripted fixation (up-left) is well
    // outside the dead zone's release circle from there.
    let home = [-6.0, 5.0, 3.0];
    let config = dir.join("home.json");
    std::fs::write(
        &config,
        r#"{"robot": {"home_deg": [-6.0, 5.0, 3.0], "home_speed_deg_s": 20.0}}"#,
    )
    .unwrap();
    let (trace_path, log) = (dir.join("trace.jsonl"), dir.join("stderr.txt"));
    let mut child = gazexr_robot(
        &[
            "--config",
            config.to_str().unwrap(),
            "--gaze",
            &format!("scenario:{}", scenario(dir, 10.0).display()),
            "--exit-after-s",
            "3",
            "--trace",
            trace_path.to_str().unwrap(),
        ],
        &log,
    );
    wait_exit(&mut child, Duration::from_secs(30), &log);
    let after = yarp_encoders();
    let stderr = std::fs::read_to_string(&log).unwrap_or_default();
    let records = trace(&trace_path);
    // The first ticks may come before the first reading (measured zero).
    let first = records.iter().find(|r| r.t_s >= 0.2).expect("a tick");
    let last = records.last().unwrap();
    let at = |r: &TraceRecord| {
        [
            r.measured.tilt_deg,
            r.measured.version_deg,
            r.measured.vergence_deg,
        ]
    };
    eprintln!(
        "home {home:?}: first reading {:?}, last {:?}, after exit {:?}",
        at(first),
        at(last),
        &after[3..6]
    );
    for k in 0..3 {
        assert!(
            (at(first)[k] - home[k]).abs() < 0.5,
            "started from {:?}",
            at(first)
        );
        assert!((after[3 + k] - home[k]).abs() < 0.5, "after exit {after:?}");
    }
    // In between, the gaze moved the eyes away (up-left) in velocity mode.
    assert!(
        last.measured.tilt_deg > home[0] + 1.0 && last.measured.version_deg < home[1] - 1.0,
        "the eyes did not follow the gaze: {:?}",
        at(last)
    );
    assert!(
        stderr.contains("eyes home at start") && stderr.contains("eyes home at exit"),
        "{stderr}"
    );
    assert_eye_modes("pos", "the modes found went back after homing");
}

/// `gazexr robot`'s own RPC port (issue: lab RPC): `yarp rpc` pauses the
/// controller (the eyes hold still while the scripted gaze asks them to
/// move), tunes its values within their bounds, lets it follow again, and
/// homes the real eyes; the fake head's encoders, read with `yarp rpc`,
/// show each.
#[test]
fn gazexr_robot_s_rpc_port_pauses_tunes_and_homes_its_controller() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("gazexr_robot_s_rpc_port") else {
        return;
    };
    reset_head_modes();
    let dir = temp_dir("yarp-robot-rpc");
    let dir = dir.path();
    let home = [-6.0, 5.0, 3.0];
    let config = dir.join("rpc.json");
    std::fs::write(
        &config,
        r#"{"robot": {"home_deg": [-6.0, 5.0, 3.0], "home_speed_deg_s": 20.0}}"#,
    )
    .unwrap();
    let log = dir.join("stderr.txt");
    let mut child = gazexr_robot(
        &[
            "--config",
            config.to_str().unwrap(),
            "--gaze",
            &format!("scenario:{}", scenario(dir, 30.0).display()),
            "--exit-after-s",
            "90",
        ],
        &log,
    );
    let rpc = "/gazexr/robot/rpc:i";
    wait_for_port(&ns, rpc, Duration::from_secs(20));
    let call = |cmd: &str| {
        let reply = yarp_rpc(rpc, cmd);
        eprintln!("yarp rpc {cmd} -> {reply}");
        reply
    };
    assert_eq!(call("pause"), "[ok]");
    // Homing at start takes at most home_timeout_s; then paused, the eyes
    // hold wherever they are, although the gaze asks for up-left.
    std::thread::sleep(Duration::from_millis(1500));
    let held = yarp_encoders();
    std::thread::sleep(Duration::from_millis(1500));
    let still = yarp_encoders();
    let moved = |a: &[f64], b: &[f64]| (3..6).map(|k| (a[k] - b[k]).abs()).fold(0.0, f64::max);
    eprintln!(
        "paused: {:?} then {:?}, {:.3} deg apart",
        &held[3..6],
        &still[3..6],
        moved(&held, &still)
    );
    assert!(moved(&held, &still) < 0.05, "the eyes moved while paused");
    assert!(call("getGazeState").starts_with("paused"));

    // Its values, within their bounds; refused ones by name.
    assert_eq!(call("set_gain 4"), "[ok]");
    assert_eq!(call("get_gain"), "4.0");
    let refused = call("set_gain 500");
    assert!(
        refused.starts_with("[fail]") && refused.contains("control.gain"),
        "{refused}"
    );
    assert_eq!(call("setLeftImageAnglesOffsets 0.05 0.01"), "[ok]");
    let offsets: Vec<f64> = call("getLeftImageAnglesOffsets")
        .trim_matches(|c| c == '(' || c == ')')
        .split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect();
    assert!(
        (offsets[0] - 0.05).abs() < 1e-12 && (offsets[1] - 0.01).abs() < 1e-12,
        "{offsets:?}"
    );
    // No cameras here: no eye shows an image.
    assert_eq!(call("isLeftEyeActive"), "[fail]");

    assert_eq!(call("resume"), "[ok]");
    std::thread::sleep(Duration::from_millis(1500));
    let following = yarp_encoders();
    eprintln!("resumed: {:?}", &following[3..6]);
    assert!(
        following[3] > still[3] + 1.0 && following[4] < still[4] - 1.0,
        "the eyes did not follow the gaze up-left again"
    );

    // Home while paused: the eyes go home and stay there.
    assert_eq!(call("pause"), "[ok]");
    assert_eq!(call("home"), "[ok]");
    std::thread::sleep(Duration::from_millis(2000));
    let homed = yarp_encoders();
    eprintln!("homed: {:?}", &homed[3..6]);
    for k in 0..3 {
        assert!((homed[3 + k] - home[k]).abs() < 0.5, "home: {homed:?}");
    }
    // The gain reaches the controller: at 0 the gaze moves nothing.
    assert_eq!(call("set_gain 0"), "[ok]");
    assert_eq!(call("resume"), "[ok]");
    std::thread::sleep(Duration::from_millis(1500));
    let no_gain = yarp_encoders();
    eprintln!(
        "gain 0, following: {:?}, {:.3} deg from home",
        &no_gain[3..6],
        moved(&homed, &no_gain)
    );
    assert!(moved(&homed, &no_gain) < 0.05, "gain 0 moved the eyes");
    interrupt(&child);
    wait_exit(&mut child, Duration::from_secs(30), &log);
    assert_eye_modes("pos", "the modes found went back");
}
