//! #25 over the gaze link, against real YARP 3.5 peers.
//!
//! The two ends say which version they speak: `gazexr robot` gets gaze
//! messages of link versions 1 (none said) and 3 from YARP's own `yarp
//! write`; a viewer's sender meets YARP's `yarp rpcserver` standing in for a
//! gazexr robot of version 3. Each side says the mismatch once, naming both
//! versions and which end to update, and nothing moves.
//!
//! A viewer's messages carry the head its gaze was sampled in: a viewer
//! session (the simulated head, an operator whose samples are 0.2 s old,
//! turning the head at 30°/s) drives `gazexr robot`, whose trace shows the
//! heads it got.

use std::io::Write;
use std::process::{Command, Stdio};
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant};

use gazexr::config::Config;
use gazexr::control::session::{ControlSession, SessionSetup};
use gazexr::control::Shown;
use gazexr::gaze::link::{unix_now_s, GazeSender, LINK_VERSION};
use gazexr::gaze::scenario::{Fixation, HeadKeyframe, Scenario, SimulatedOperator};
use gazexr::robot::sim::SimHead;
use gazexr::trace::TraceSink;
use gazexr_test_support::temp_dir;
use gazexr_test_support::yarp::*;

use super::yarp_robot::{gazexr_robot, robot_extra, trace, up_left_gaze, wait_exit};

const GAZE_PORT: &str = "/gazexr/gaze:i";

/// The error lines logged in this test process.
struct Errors(Mutex<Vec<String>>);

impl log::Log for Errors {
    fn enabled(&self, m: &log::Metadata<'_>) -> bool {
        m.level() <= log::Level::Error
    }
    fn log(&self, r: &log::Record<'_>) {
        if self.enabled(r.metadata()) {
            if let Ok(mut v) = self.0.lock() {
                v.push(r.args().to_string());
            }
        }
    }
    fn flush(&self) {}
}

fn errors() -> &'static Errors {
    static ERRORS: OnceLock<Errors> = OnceLock::new();
    let errors = ERRORS.get_or_init(|| Errors(Mutex::new(Vec::new())));
    if log::set_logger(errors).is_ok() {
        log::set_max_level(log::LevelFilter::Error);
    }
    errors
}

fn count(text: &str, needle: &str) -> usize {
    text.lines().filter(|l| l.contains(needle)).count()
}

#[test]
fn both_ends_say_a_link_version_mismatch_once_and_nothing_moves() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("both_ends_say_a_link_version_mismatch_once_and_nothing_moves") else {
        return;
    };
    assert_eq!(LINK_VERSION, 2);
    reset_head_modes();
    let dir = temp_dir("yarp-versions");
    let dir = dir.path();
    let (trace_path, log) = (dir.join("trace.jsonl"), dir.join("stderr.txt"));

    // The robot's end: an older and a newer viewer, two messages each.
    let mut robot = gazexr_robot(
        &[
            "--exit-after-s",
            "60",
            "--trace",
            trace_path.to_str().unwrap(),
        ],
        &log,
    );
    let mut writer = Command::new("yarp")
        .args(["write", "/gazexr/test/other-viewer", GAZE_PORT])
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("yarp write");
    std::thread::sleep(Duration::from_millis(1500));
    let input = writer.stdin.as_mut().expect("stdin");
    for _ in 0..2 {
        let t = unix_now_s();
        writeln!(input, "gaze 1 {t} (left 0.032 0 0 -0.3 0.2 -0.8) (right)").unwrap();
        std::thread::sleep(Duration::from_millis(200));
        writeln!(
            input,
            "gaze (version 3) 2 {t} (left 0.032 0 0 -0.3 0.2 -0.8) (right) (whatever)"
        )
        .unwrap();
        std::thread::sleep(Duration::from_millis(200));
    }
    std::thread::sleep(Duration::from_millis(500));
    drop(writer.stdin.take());
    let _ = writer.wait();
    interrupt(&robot);
    wait_exit(&mut robot, Duration::from_secs(30), &log);
    let stderr = std::fs::read_to_string(&log).unwrap();
    let said_1 = "the viewer /gazexr/test/other-viewer speaks gaze link version 1, \
                  this gazexr robot speaks version 2: update the viewer";
    let said_3 = "the viewer /gazexr/test/other-viewer speaks gaze link version 3, \
                  this gazexr robot speaks version 2: update this gazexr robot";
    assert_eq!(count(&stderr, said_1), 1, "{stderr}");
    assert_eq!(count(&stderr, said_3), 1, "{stderr}");
    assert!(
        stderr.contains("(0 malformed, 0 out of order, 0 from a second viewer, 0 unauthenticated, 0 replayed, 4 of another link version)"),
        "{stderr}"
    );
    let records = trace(&trace_path);
    assert!(records.len() > 100, "{} ticks", records.len());
    for r in &records {
        assert_eq!(r.gaze.left, None, "{}", r.to_line());
        assert_eq!(robot_extra(r)["gaze"], "none", "{}", r.to_line());
        let moving = r.command.map(|c| c.as_array().iter().any(|v| *v != 0.0));
        assert_ne!(moving, Some(true), "{}", r.to_line());
    }

    // The viewer's end: a robot that answers the hello with version 3.
    let errors = errors();
    let mut server = Command::new("yarp")
        .args(["rpcserver", GAZE_PORT])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("yarp rpcserver");
    // One answer per hello: the sender tries again every 2 s.
    let answers = "gaze-link 3\n".repeat(20);
    server
        .stdin
        .as_mut()
        .unwrap()
        .write_all(answers.as_bytes())
        .unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    let sender = GazeSender::new(ns.clone(), GAZE_PORT, "/gazexr/test/viewer/gaze:o", None);
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(5) {
        sender.send(&up_left_gaze(), unix_now_s());
        std::thread::sleep(Duration::from_millis(20));
    }
    let state = sender.state();
    drop(sender);
    let _ = server.kill();
    let out = server.wait_with_output().expect("rpcserver output");
    let heard = String::from_utf8_lossy(&out.stdout).into_owned();
    assert_eq!(state.version_mismatch, Some(3), "{state:?}");
    assert_eq!(state.sent, 0, "{state:?}");
    assert!(!state.connected, "{state:?}");
    let said = "the gazexr robot at /gazexr/gaze:i speaks gaze link version 3, \
                this viewer speaks version 2: update this viewer";
    let logged: Vec<String> = errors.0.lock().unwrap().clone();
    assert_eq!(
        logged.iter().filter(|l| l.contains(said)).count(),
        1,
        "{logged:#?}"
    );
    // The stand-in heard hellos (one per try, 2 s apart), never a gaze message.
    let hellos = count(&heard, "gaze-link 2");
    eprintln!("the stand-in robot heard {hellos} hello(s) in 5 s:\n{heard}");
    assert!((2..=4).contains(&hellos), "{heard}");
    assert_eq!(count(&heard, "\"gaze\""), 0, "{heard}");
    assert_eq!(count(&heard, "gaze ("), 0, "{heard}");

    // A gazexr robot from before versions: a plain data port, which only
    // acknowledges the hello (as that robot's gaze port did).
    let old_port = "/gazexr/test/old-robot/gaze:i";
    let old = gazexr_yarp::port::InputPort::open(
        &ns,
        old_port,
        std::net::IpAddr::from([127, 0, 0, 1]),
        gazexr_yarp::Limits::default(),
    )
    .expect("a plain gaze port");
    let sender = GazeSender::new(ns.clone(), old_port, "/gazexr/test/viewer2/gaze:o", None);
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(3) {
        sender.send(&up_left_gaze(), unix_now_s());
        std::thread::sleep(Duration::from_millis(20));
    }
    let state = sender.state();
    drop(sender);
    let got = old.drain();
    assert_eq!(state.version_mismatch, Some(1), "{state:?}");
    assert_eq!(state.sent, 0, "{state:?}");
    let said = format!(
        "the gazexr robot at {old_port} speaks gaze link version 1, this viewer speaks \
         version 2: update the gazexr robot at {old_port}"
    );
    let logged: Vec<String> = errors.0.lock().unwrap().clone();
    assert_eq!(
        logged.iter().filter(|l| l.contains(&said)).count(),
        1,
        "{logged:#?}"
    );
    // It got the hellos only (one per try), never a gaze message.
    assert!((1..=3).contains(&got.len()), "{} messages", got.len());
    for r in &got {
        let (items, _) = gazexr_yarp::bottle::decode(&r.payload, &gazexr_yarp::Limits::default())
            .expect("a Bottle");
        assert_eq!(items[0].as_str(), Some("gaze-link"), "{items:?}");
    }
}

/// The head a viewer sends is the one its gaze sample was taken in: with
/// samples 0.2 s old and the head turning at 30°/s, 6° behind the head now.
#[test]
fn a_viewer_sends_the_head_its_gaze_was_sampled_in() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("a_viewer_sends_the_head_its_gaze_was_sampled_in") else {
        return;
    };
    reset_head_modes();
    let dir = temp_dir("yarp-link-head");
    let dir = dir.path();
    let (robot_trace, log) = (dir.join("robot.jsonl"), dir.join("stderr.txt"));
    let viewer_trace = dir.join("viewer.jsonl");
    let mut robot = gazexr_robot(
        &[
            "--exit-after-s",
            "60",
            "--quiet",
            "--trace",
            robot_trace.to_str().unwrap(),
        ],
        &log,
    );
    let config = Config::from_json_str(
        r#"{"display": {"space": "local"}, "neck": {"enabled": true}, "sim": {"gaze_delay_s": 0.2}}"#,
    )
    .expect("config");
    let key = |t_s, yaw_deg| HeadKeyframe {
        t_s,
        yaw_deg,
        pitch_deg: 0.0,
        roll_deg: 0.0,
    };
    let scenario = Scenario {
        duration_s: 10.0,
        fixations: vec![Fixation {
            t_s: 0.0,
            azimuth_deg: 5.0,
            elevation_deg: 3.0,
            distance_m: None,
        }],
        blinks: Vec::new(),
        // Still for 1 s (the link comes up), then 30°/s to the end.
        face: Vec::new(),
        head: vec![key(0.0, 0.0), key(1.0, 0.0), key(4.0, 90.0)],
    };
    let operator = SimulatedOperator::new(scenario, config.rig(), config.headset.ipd_m)
        .with_delay(config.sim.gaze_delay_s);
    let session = ControlSession::start(
        &config,
        SessionSetup {
            robot: Box::new(SimHead::new(
                &config.sim,
                gazexr_core::JointAngles::default(),
            )),
            gaze: Box::new(operator),
            shown: Shown::CameraFrames,
            start: Instant::now(),
            trace: Some(TraceSink::create(&viewer_trace)),
            gaze_sender: Some(GazeSender::new(
                ns.clone(),
                GAZE_PORT,
                "/gazexr/test/viewer/gaze:o",
                None,
            )),
            lab: None,
            link_in_trace: false,
            trace_extra: serde_json::Map::new(),
            video_out: None,
            face: None,
        },
    )
    .expect("viewer session");
    // Stopped mid-turn: the last message's head is the last sample's.
    std::thread::sleep(Duration::from_millis(3000));
    let end = session.stop();
    std::thread::sleep(Duration::from_millis(300));
    interrupt(&robot);
    wait_exit(&mut robot, Duration::from_secs(30), &log);
    assert!(end.failed.is_none(), "{:?}", end.failed);
    let viewer = trace(&viewer_trace);
    let last = viewer.last().expect("viewer ticks");
    let (now_deg, sampled_deg) = (
        last.head.expect("a head").yaw_deg,
        last.head_at_sample.expect("the head at the sample").yaw_deg,
    );
    let robot_heads: Vec<f64> = trace(&robot_trace)
        .iter()
        .filter(|r| robot_extra(r)["gaze"] == "fresh")
        .filter_map(|r| r.head.map(|h| h.yaw_deg))
        .collect();
    let got_deg = *robot_heads.last().expect("fresh ticks with a head");
    eprintln!(
        "viewer's last tick: head {now_deg:.3} deg, at its sample {sampled_deg:.3} deg; \
         gazexr robot's last fresh head {got_deg:.3} deg ({} fresh ticks)",
        robot_heads.len()
    );
    assert!(now_deg - sampled_deg > 5.0, "{now_deg} vs {sampled_deg}");
    // The last message may be a tick or two before the last record (0.3° a tick).
    assert!(
        (got_deg - sampled_deg).abs() < 1.0,
        "{got_deg} vs {sampled_deg}"
    );
}
