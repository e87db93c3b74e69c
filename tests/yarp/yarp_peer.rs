//! gazexr's YARP layer against real YARP 3.5: the network that
//! `.ci/yarp.sh start` runs on loopback (yarpserver, a fakeMotionControl
//! head as `/icub/head`, fakeFrameGrabber cameras as `/icub/cam/left`
//! and `/icub/cam/right`). What the robot does is read back with YARP's own
//! `yarp rpc` tool, not with our code.
//!
//! The tests find that network through the environment the script writes
//! (`source $GAZEXR_YARP_RUN/env`). Without it they skip, except under CI
//! (env `CI` set), where they fail.

use std::io::Write;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use gazexr_test_support::yarp::*;
use gazexr_yarp::camera::{CameraClient, Frame, Transport};
use gazexr_yarp::controlboard::{ControlBoardClient, ControlBoardConfig, EyeLink, LinkState};
use gazexr_yarp::name::NameServer;

const AXES: [&str; 6] = [
    "neck_pitch",
    "neck_roll",
    "neck_yaw",
    "eyes_tilt",
    "eyes_vers",
    "eyes_verg",
];

fn link(ns: &NameServer, local: &str) -> EyeLink {
    let cfg = ControlBoardConfig {
        local: local.into(),
        ..ControlBoardConfig::default()
    };
    EyeLink::new(ns.clone(), cfg)
}

/// Command `v` (tilt, version, vergence deg/s) for about `secs` at 100 Hz,
/// then zero; returns how long the command really ran.
fn drive(link: &mut EyeLink, v: [f64; 3], secs: f64) -> f64 {
    // Commands go out only once the connection has a reading.
    let t_read = Instant::now();
    while link.read().is_none() {
        assert!(
            t_read.elapsed() < Duration::from_secs(5),
            "no reading: {:?}",
            link.state()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < secs {
        assert!(link.command(v), "link went down: {:?}", link.state());
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(link.command([0.0; 3]));
    t0.elapsed().as_secs_f64()
}

#[test]
fn finds_the_head_and_its_axes_by_name() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("finds_the_head_and_its_axes_by_name") else {
        return;
    };
    let rpc = ns.query("/icub/head/rpc:i").unwrap();
    assert_eq!(rpc.host, "127.0.0.1");
    assert!(ns.query("/no/such/port").is_err());
    let cfg = ControlBoardConfig {
        local: "/gazexr/test_names".into(),
        ..ControlBoardConfig::default()
    };
    let cb = ControlBoardClient::connect(&ns, &cfg).unwrap();
    assert_eq!(cb.axis_names(), AXES);
    assert_eq!(cb.find_axis("eyes_tilt").unwrap(), Some(3));
    assert_eq!(cb.find_axis("eyes_verg").unwrap(), Some(5));
    assert_eq!(cb.find_axis("none").unwrap(), None);
    let err = cb.find_axis("eyes_roll").unwrap_err().to_string();
    assert!(err.contains("eyes_roll"), "{err}");
}

#[test]
fn velocity_commands_move_the_fake_heads_encoders() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("velocity_commands_move_the_fake_heads_encoders") else {
        return;
    };
    reset_head_modes();
    let mut eyes = link(&ns, "/gazexr/test_vel");
    assert!(eyes.ensure_up(), "{:?}", eyes.state());
    assert_eq!(eyes.joints(), Some([Some(3), Some(4), Some(5)]));
    assert_eye_modes("vel", "after switching");
    assert_eq!(yarp_mode(0), "pos", "the neck is left alone");
    // fakeMotionControl does not report limits: none, so the config's alone apply.
    assert_eq!(eyes.device_limits, [None, None, None]);

    let before = yarp_encoders();
    let v = [5.0, -4.0, 3.0];
    let ran_s = drive(&mut eyes, v, 1.0);
    std::thread::sleep(Duration::from_millis(200));
    let after = yarp_encoders();
    for (k, &vk) in v.iter().enumerate() {
        let moved = after[3 + k] - before[3 + k];
        let want = vk * ran_s;
        assert!(
            moved * want > 0.0 && (moved / want - 1.0).abs() < 0.3,
            "axis {}: moved {moved:.3} deg, commanded {want:.3} deg",
            3 + k
        );
    }
    for j in 0..3 {
        assert_eq!(after[j], before[j], "neck axis {j} must not move");
    }
    // Our own encoder stream agrees with yarp rpc, and carries stamps.
    std::thread::sleep(Duration::from_millis(100));
    let r = eyes.read().expect("encoders");
    for k in 0..3 {
        assert!(
            (r.angles_deg[k] - after[3 + k]).abs() < 1e-3,
            "stream {:?} vs rpc {:?}",
            r.angles_deg,
            &after[3..]
        );
    }
    // state:o stamps every reading; fakeMotionControl has no clock, so its
    // stamp time is 0 and only the sequence number counts.
    let stamp = r.stamp.expect("state:o sends a stamp");
    std::thread::sleep(Duration::from_millis(50));
    let later = eyes.read().expect("encoders").stamp.expect("stamp");
    assert!(
        later.seq > stamp.seq,
        "stamps count up: {stamp:?} then {later:?}"
    );

    eyes.shutdown().unwrap();
    assert_eye_modes("pos", "mode restored");
    // A second shutdown (as on drop) has nothing left to do: it does not
    // connect again (which would switch the modes to velocity once more).
    let connections = eyes.connections;
    eyes.shutdown().unwrap();
    assert_eq!(eyes.connections, connections);
    assert_eye_modes("pos", "left as restored");
}

/// fakeFrameGrabber's `grid` pattern: red grows with x, green with y, blue
/// marks one moving row.
/// Connects to a camera port and collects at least `n` frames (10 s at most).
fn camera_frames(
    ns: &NameServer,
    port: &str,
    local: &str,
    transport: Transport,
    n: usize,
) -> Vec<Frame> {
    let localhost = "127.0.0.1".parse().unwrap();
    let mut cam = CameraClient::open(ns, port, local, transport, localhost, None).unwrap();
    let mut frames = Vec::new();
    let t0 = Instant::now();
    while frames.len() < n && t0.elapsed() < Duration::from_secs(10) {
        frames.extend(cam.wait(Duration::from_secs(1)));
    }
    assert!(
        frames.len() >= n,
        "got {} frames: {:?}",
        frames.len(),
        cam.last_error()
    );
    frames
}

#[test]
fn raw_images_arrive_with_true_size_content_and_stamps() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("raw_images_arrive_with_true_size_content_and_stamps") else {
        return;
    };
    let frames = camera_frames(
        &ns,
        "/icub/cam/left",
        "/gazexr/test_cam/left:i",
        Transport::Tcp,
        3,
    );
    let now = gazexr::gaze::link::unix_now_s();
    let mut last_seq = None;
    for f in &frames {
        let (w, h) = (f.image.width_px, f.image.height_px);
        assert_eq!((w, h), (320, 240));
        let mut blue_rows = 0;
        for y in 0..h {
            let b = f.image.pixel(0, y).unwrap()[2];
            blue_rows += (b == 255) as u32;
            for x in (0..w).step_by(7) {
                let [r, g, bb] = f.image.pixel(x, y).unwrap();
                assert_eq!((r, g), grid_rg(x, y, w, h), "pixel ({x},{y})");
                assert_eq!(bb, b, "the blue mark fills whole rows");
            }
        }
        assert!(blue_rows <= 1, "{blue_rows} marked rows");
        let s = f.stamp.expect("frames carry a stamp");
        assert!((s.time_s - now).abs() < 10.0);
        // fakeFrameGrabber's stamps end in .xxx42 ms, on purpose.
        let frac_ms = (s.time_s * 1000.0).fract();
        assert!(
            (frac_ms - 0.42).abs() < 0.02,
            "stamp {} frac {frac_ms}",
            s.time_s
        );
        if let Some(prev) = last_seq {
            assert!(s.seq > prev, "sequence grows");
        }
        last_seq = Some(s.seq);
    }
}

#[test]
fn mjpeg_images_arrive_decoded_with_stamps() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("mjpeg_images_arrive_decoded_with_stamps") else {
        return;
    };
    let frames = camera_frames(
        &ns,
        "/icub/cam/right",
        "/gazexr/test_cam/right:i",
        Transport::Mjpeg,
        2,
    );
    let now = gazexr::gaze::link::unix_now_s();
    for f in &frames {
        // The stamp travels in the JPEG's comment segment.
        let t = f
            .stamp
            .and_then(|s| s.time())
            .expect("mjpeg frames carry a stamp");
        assert!((t - now).abs() < 10.0, "stamp {t} vs now {now}");
        assert!(
            ((t * 1000.0).fract() - 0.42).abs() < 0.02,
            "fakeFrameGrabber's .xxx42 ms stamp: {t}"
        );
        let (w, h) = (f.image.width_px, f.image.height_px);
        assert_eq!((w, h), (160, 120));
        // The grabber marks one row bright blue; JPEG's chroma subsampling and
        // 8x8 blocks smear it into red and green nearby, so skip its block rows.
        let blue_of_row = |y: u32| {
            (0..w)
                .map(|x| f.image.pixel(x, y).unwrap()[2] as u32)
                .sum::<u32>()
                / w
        };
        // The bluest row is the mark (the grid itself has no blue); JPEG's
        // 4:2:0 chroma covers 16x16 pixels, so its smear reaches 16 rows.
        let mark_y = (0..h).max_by_key(|&y| blue_of_row(y));
        // JPEG is lossy: compare the smooth gradient loosely, away from edges.
        for y in (8..h - 8).step_by(9) {
            if mark_y.is_some_and(|m| m.abs_diff(y) <= 16) {
                continue;
            }
            for x in (8..w - 8).step_by(9) {
                let [r, g, _] = f.image.pixel(x, y).unwrap();
                let (er, eg) = grid_rg(x, y, w, h);
                assert!(
                    (r as i32 - er as i32).abs() <= 24 && (g as i32 - eg as i32).abs() <= 24,
                    "pixel ({x},{y}) = ({r},{g}), expected about ({er},{eg})"
                );
            }
        }
    }
}

/// Polls `cam` every 10 ms for `secs`: the slowest poll and the frames seen.
fn poll_for(cam: &mut CameraClient, secs: u64) -> (Duration, usize) {
    let t0 = Instant::now();
    let (mut slowest, mut frames) = (Duration::ZERO, 0);
    while t0.elapsed() < Duration::from_secs(secs) {
        let t = Instant::now();
        frames += cam.poll().len();
        slowest = slowest.max(t.elapsed());
        std::thread::sleep(Duration::from_millis(10));
    }
    (slowest, frames)
}

/// Waits (15 s at most) for a frame of the right camera's size; how long it took.
fn frames_again(cam: &mut CameraClient, what: &str) -> f64 {
    let t0 = Instant::now();
    let mut back = Vec::new();
    while back.is_empty() && t0.elapsed() < Duration::from_secs(15) {
        back = cam.wait(Duration::from_millis(200));
    }
    assert!(
        !back.is_empty(),
        "no frame within 15 s of the camera's {what}: {:?}",
        cam.last_error()
    );
    assert_eq!(
        (back[0].image.width_px, back[0].image.height_px),
        (160, 120)
    );
    t0.elapsed().as_secs_f64()
}

#[test]
fn a_camera_that_hangs_or_goes_away_never_holds_up_polling_and_is_rejoined() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) =
        network("a_camera_that_hangs_or_goes_away_never_holds_up_polling_and_is_rejoined")
    else {
        return;
    };
    let localhost = "127.0.0.1".parse().unwrap();
    let mut cam = CameraClient::open(
        &ns,
        "/icub/cam/right",
        "/gazexr/test_cam/restart:i",
        Transport::Tcp,
        localhost,
        Some((160, 120)),
    )
    .unwrap();
    assert!(
        !cam.wait(Duration::from_secs(5)).is_empty(),
        "no first frame"
    );
    // Hung (SIGSTOP) for 4 s: its port still takes connections but answers
    // nothing, so the attempt to reopen the silent stream hangs too, on the
    // client's thread, not in `poll`.
    script("freeze-camera right");
    let (slowest_hung, _) = poll_for(&mut cam, 4);
    script("thaw-camera right");
    let thawed_s = frames_again(&mut cam, "thaw");
    // Gone (killed) for 3 s, then started again.
    script("stop-camera right");
    let (slowest_gone, stray) = poll_for(&mut cam, 3);
    script("start-camera right");
    let restarted_s = frames_again(&mut cam, "restart");
    eprintln!(
        "camera hung for 4 s: slowest poll {slowest_hung:?}, frames again {thawed_s:.2} s after \
         the thaw; stopped for 3 s: slowest poll {slowest_gone:?} ({stray} frames while it shut \
         down), frames again {restarted_s:.2} s after its restart; {} reopenings ({:?})",
        cam.reopened(),
        cam.last_error()
    );
    for slowest in [slowest_hung, slowest_gone] {
        assert!(
            slowest < Duration::from_millis(20),
            "a poll took {slowest:?}"
        );
    }
    assert!(cam.reopened() >= 2, "reopened {} times", cam.reopened());
}

#[test]
fn a_restarted_head_is_noticed_and_rejoined() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("a_restarted_head_is_noticed_and_rejoined") else {
        return;
    };
    reset_head_modes();
    let mut eyes = link(&ns, "/gazexr/test_restart");
    eyes.stale_after = Duration::from_millis(300);
    assert!(eyes.ensure_up(), "{:?}", eyes.state());
    drive(&mut eyes, [2.0, 0.0, 0.0], 0.2);

    script("stop-head");
    // The link must notice and stop commanding.
    let t0 = Instant::now();
    while eyes.command([2.0, 0.0, 0.0]) {
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "still commanding a dead head"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(
        matches!(eyes.state(), LinkState::Down { .. }),
        "{:?}",
        eyes.state()
    );
    // While down, commands are refused (nothing is sent).
    assert!(!eyes.command([2.0, 0.0, 0.0]));

    script("start-head");
    let t1 = Instant::now();
    while !eyes.command([0.0; 3]) {
        assert!(
            t1.elapsed() < Duration::from_secs(30),
            "no reconnection: {:?}",
            eyes.state()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(eyes.connections, 2);
    assert_eq!(
        yarp_mode(3),
        "vel",
        "velocity mode set again on the new server"
    );
    let before = yarp_encoders();
    let ran_s = drive(&mut eyes, [0.0, 6.0, 0.0], 0.6);
    std::thread::sleep(Duration::from_millis(200));
    let moved = yarp_encoders()[4] - before[4];
    assert!(
        (moved / (6.0 * ran_s) - 1.0).abs() < 0.3,
        "moved {moved} after the restart"
    );
    eyes.shutdown().unwrap();
}

#[test]
fn the_robot_trait_drives_the_fake_head_and_delivers_frames() {
    use gazexr::config::Config;
    use gazexr::robot::yarp::{YarpRobot, YarpRobotParams};
    use gazexr::robot::Robot;
    use gazexr_core::{Eye, JointVelocities};

    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(_ns) = network("the_robot_trait_drives_the_fake_head_and_delivers_frames") else {
        return;
    };
    reset_head_modes();
    let config = Config::from_json_str(
        r#"{"robot": {"kind": "yarp", "local_prefix": "/gazexr/test_robot", "home_deg": null}}"#,
    )
    .unwrap();
    let params = YarpRobotParams::from_config(&config.robot).unwrap();
    let mut robot = YarpRobot::connect(&params).unwrap();
    let clock = Instant::now();
    let now = || clock.elapsed().as_secs_f64();
    let first = (0..100)
        .find_map(|_| {
            std::thread::sleep(Duration::from_millis(10));
            robot.read_encoders(now()).unwrap()
        })
        .expect("encoders through the Robot trait");
    let before = yarp_encoders();
    assert!((first.angles.version_deg - before[4]).abs() < 0.05);
    let t0 = Instant::now();
    let v = JointVelocities {
        tilt_deg_s: -3.0,
        version_deg_s: 0.0,
        vergence_deg_s: 2.0,
    };
    let mut frames = Vec::new();
    while t0.elapsed() < Duration::from_millis(800) {
        robot.send_velocities(now(), v).unwrap();
        frames.extend(robot.poll_frames(now()).unwrap());
        std::thread::sleep(Duration::from_millis(10));
    }
    robot.stop(now()).unwrap();
    let ran_s = t0.elapsed().as_secs_f64();
    std::thread::sleep(Duration::from_millis(200));
    let after = yarp_encoders();
    let moved_tilt = after[3] - before[3];
    let moved_verg = after[5] - before[5];
    assert!(
        (moved_tilt / (-3.0 * ran_s) - 1.0).abs() < 0.3,
        "tilt moved {moved_tilt}"
    );
    assert!(
        (moved_verg / (2.0 * ran_s) - 1.0).abs() < 0.3,
        "vergence moved {moved_verg}"
    );
    assert_eq!(yarp_mode(3), "pos", "stop() restores the control modes");
    // Both eyes' frames, at their true sizes, stamped no later than arrival.
    for (eye, size) in [(Eye::Left, (320, 240)), (Eye::Right, (160, 120))] {
        let f = frames
            .iter()
            .find(|f| f.eye == eye)
            .unwrap_or_else(|| panic!("no {eye:?} frame in {}", frames.len()));
        let img = f.image.as_ref().expect("pixels");
        assert_eq!(img.dimensions(), size);
        assert!(f.capture_t_s <= f.arrival_t_s);
        let (r, g) = grid_rg(size.0 - 1, 0, size.0, size.1);
        assert_eq!(
            (
                img.get_pixel(size.0 - 1, 0)[0],
                img.get_pixel(size.0 - 1, 0)[1]
            ),
            (r, g)
        );
    }
}

#[test]
fn encoders_come_only_from_the_heads_own_state_port() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("encoders_come_only_from_the_heads_own_state_port") else {
        return;
    };
    let mut eyes = link(&ns, "/gazexr/test_intruder/head");
    let t0 = Instant::now();
    while eyes.read().is_none() {
        assert!(t0.elapsed() < Duration::from_secs(5), "{:?}", eyes.state());
        std::thread::sleep(Duration::from_millis(10));
    }
    // Another port writes state vectors of the head's shape into ours.
    let mut intruder = Command::new("yarp")
        .args([
            "write",
            "/gazexr/test_intruder/writer",
            "/gazexr/test_intruder/head/state:i",
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("yarp write");
    let mut input = intruder.stdin.take().unwrap();
    let t1 = Instant::now();
    let mut readings = 0;
    while t1.elapsed() < Duration::from_secs(3) {
        writeln!(input, "50.0 50.0 50.0 50.0 50.0 50.0").expect("write to yarp write");
        let r = eyes
            .read()
            .expect("the head's own stream keeps the link up");
        assert!(
            r.angles_deg.iter().all(|a| (a - 50.0).abs() > 1e-9),
            "the intruder's state was taken for encoders: {:?}",
            r.angles_deg
        );
        readings += 1;
        std::thread::sleep(Duration::from_millis(20));
    }
    drop(input);
    let _ = intruder.kill();
    let _ = intruder.wait();
    // The intruder did get through to the port, and was seen and ignored.
    let seen = eyes
        .client()
        .and_then(|c| c.foreign_sender().map(str::to_owned));
    assert_eq!(seen.as_deref(), Some("/gazexr/test_intruder/writer"));
    eprintln!("{readings} readings while another port wrote 50s: none taken from it");
}

#[test]
fn an_input_port_takes_yarp_write_and_drops_a_malformed_sender() {
    use gazexr_yarp::bottle::{self, Value};
    use gazexr_yarp::port::InputPort;
    use gazexr_yarp::{wire, Limits};
    use std::io::Read;
    use std::net::TcpStream;

    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("an_input_port_takes_yarp_write_and_drops_a_malformed_sender") else {
        return;
    };
    let port = InputPort::open(
        &ns,
        "/gazexr/test_in:i",
        "127.0.0.1".parse().unwrap(),
        Limits::default(),
    )
    .unwrap();
    assert_eq!(
        ns.query("/gazexr/test_in:i").unwrap().port,
        port.local_addr().port()
    );

    // A peer that handshakes, then announces a 2 GB block.
    let mut bad = TcpStream::connect(port.local_addr()).unwrap();
    let mut hello = wire::yarp_number(7777 + 3 + 128).to_vec();
    hello.extend_from_slice(&5i32.to_le_bytes());
    hello.extend_from_slice(b"/bad\0");
    bad.write_all(&hello).unwrap();
    let mut reply = [0u8; 8];
    bad.read_exact(&mut reply).unwrap();
    let mut index = wire::yarp_number(10).to_vec();
    index.extend_from_slice(&[1, 1, 255, 255, 255, 255, 255, 255, 255, 255]);
    index.extend_from_slice(&2_000_000_000i32.to_le_bytes());
    index.extend_from_slice(&0i32.to_le_bytes());
    bad.write_all(&index).unwrap();
    let t0 = Instant::now();
    while port.drop_reasons().is_empty() {
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "the bad sender was not dropped"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let reason = port.drop_reasons().join("; ");
    assert!(reason.contains("exceeds the limit"), "{reason}");
    // Dropped: reading from it ends.
    let mut buf = [0u8; 1];
    bad.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    assert!(matches!(bad.read(&mut buf), Ok(0) | Err(_)));

    // YARP's own writer still gets through, and what it sent is what we read.
    let mut writer = Command::new("yarp")
        .args(["write", "/gazexr/test_writer", "/gazexr/test_in:i"])
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut stdin = writer.stdin.take().unwrap();
    let mut got = None;
    let t1 = Instant::now();
    while got.is_none() && t1.elapsed() < Duration::from_secs(10) {
        stdin.write_all(b"hello 42 2.5 [vel]\n").unwrap();
        got = port.recv_timeout(Duration::from_millis(300));
    }
    drop(stdin);
    let _ = writer.wait();
    let m = got.expect("a message from yarp write");
    assert_eq!(m.from, "/gazexr/test_writer");
    let (items, _) = bottle::decode(&m.payload, &Limits::default()).unwrap();
    assert_eq!(
        items,
        vec![
            Value::str("hello"),
            Value::Int32(42),
            Value::Float64(2.5),
            Value::vocab("vel")
        ]
    );
}

/// A grabber started by a test, stopped on drop.
struct Grabber(std::process::Child);

impl Drop for Grabber {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .args(["-INT", &self.0.id().to_string()])
            .status();
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(5) {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn a_side_by_side_stereo_port_is_split_into_the_two_eyes() {
    use gazexr::config::Config;
    use gazexr::robot::yarp::{YarpRobot, YarpRobotParams, YarpRole};
    use gazexr::robot::Robot;
    use gazexr_core::Eye;

    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("a_side_by_side_stereo_port_is_split_into_the_two_eyes") else {
        return;
    };
    // One 640x240 grabber: its left half is the left eye, its right half the right.
    let port = "/gazexr/test_stereo/cam";
    let _grabber = Grabber(
        Command::new("yarpdev")
            .args([
                "--device",
                "frameGrabber_nws_yarp",
                "--subdevice",
                "fakeFrameGrabber",
            ])
            .args(["--name", port, "--width", "640", "--height", "240"])
            .args(["--period", "0.05", "--mode", "grid"])
            .args(["--fakeFrameGrabber_rpc_port", &format!("{port}/fake_rpc")])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("yarpdev on PATH"),
    );
    let t0 = Instant::now();
    while ns.query(port).is_err() {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "{port} never appeared"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let config = Config::from_json_str(&format!(
        r#"{{"robot": {{"kind": "yarp", "local_prefix": "/gazexr/test_stereo", "home_deg": null,
              "cameras": {{"stereo": "{port}"}}}},
            "cameras": {{"left": {{"width_px": 320, "height_px": 240, "fx_px": 227.0, "fy_px": 227.0}},
                        "right": {{"width_px": 320, "height_px": 240, "fx_px": 227.0, "fy_px": 227.0}}}}}}"#
    ))
    .unwrap();
    let params = YarpRobotParams::for_role(&config, YarpRole::Viewer).unwrap();
    let mut robot = YarpRobot::connect(&params).unwrap();
    let mut frames = Vec::new();
    let t0 = Instant::now();
    while frames.len() < 4 && t0.elapsed() < Duration::from_secs(10) {
        frames.extend(robot.poll_frames(t0.elapsed().as_secs_f64()).unwrap());
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(frames.len() >= 4, "{} eye frames", frames.len());
    for f in &frames {
        let img = f.image.as_ref().expect("pixels");
        assert_eq!(img.dimensions(), (320, 240));
        let x_offset = match f.eye {
            Eye::Left => 0,
            Eye::Right => 320,
        };
        for y in (0..240).step_by(5) {
            if img.get_pixel(0, y)[2] == 255 {
                continue; // the grabber's moving blue row
            }
            for x in (0..320).step_by(9) {
                let p = img.get_pixel(x, y);
                assert_eq!(
                    (p[0], p[1]),
                    grid_rg(x + x_offset, y, 640, 240),
                    "{:?} eye pixel ({x},{y})",
                    f.eye
                );
            }
        }
    }
    // Both halves of one capture carry the same capture time.
    let left = frames.iter().find(|f| f.eye == Eye::Left).unwrap();
    assert!(frames
        .iter()
        .any(|f| f.eye == Eye::Right && f.capture_t_s == left.capture_t_s));
}

/// A peer that connects to a camera's input port beside the camera and
/// sends frames of the wrong size, too many bytes, or bytes that are no
/// image: none of them is delivered, the oversized one is refused before
/// it is read, and the camera's own frames keep coming.
#[test]
fn a_camera_port_refuses_oversized_and_undecodable_frames_and_keeps_the_camera() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) =
        network("a_camera_port_refuses_oversized_and_undecodable_frames_and_keeps_the_camera")
    else {
        return;
    };
    let local = "/gazexr/test_cam/hostile:i";
    let mut cam = CameraClient::open(
        &ns,
        "/icub/cam/left",
        local,
        Transport::Tcp,
        "127.0.0.1".parse().unwrap(),
        Some((320, 240)),
    )
    .unwrap();
    assert!(
        !cam.wait(Duration::from_secs(5)).is_empty(),
        "no first frame"
    );
    let addr = ns.query(local).unwrap().socket_addr().unwrap();
    let hostile = |name: &str| {
        gazexr_yarp::wire::Connection::connect(
            addr,
            name,
            Duration::from_secs(2),
            gazexr_yarp::Limits::default(),
        )
        .expect("connect")
    };
    let rgb = |w: u32, h: u32| {
        gazexr_yarp::image::encode(
            gazexr_yarp::image::PixelFormat::Rgb,
            w,
            h,
            8,
            &vec![200u8; (w * h * 3) as usize],
        )
    };
    // A frame of another size that fits the byte budget: refused from its
    // header. Bytes that are no image: refused. The connection goes on.
    let mut small = hostile("/hostile/small");
    let mut frames = Vec::new();
    let mut error_after = |what: &str, frames: &mut Vec<Frame>| {
        frames.extend(cam.wait(Duration::from_millis(300)));
        let e = cam.last_error().unwrap_or_default();
        assert!(e.contains(what), "after {what:?}: {e}");
        e
    };
    for _ in 0..5 {
        small.send_data(None, &rgb(200, 100)).expect("send");
    }
    let wrong_size = error_after("200x100 where the camera model says 320x240", &mut frames);
    for _ in 0..5 {
        small
            .send_data(None, b"\x00\x01 not an image")
            .expect("send");
    }
    let not_an_image = error_after("malformed", &mut frames);
    // 1280x960 RGB, 3.7 MB, against a 320x240 camera: refused from the
    // message's length, before its bytes are read; the connection is cut.
    let mut big = hostile("/hostile/big");
    let big_frame = rgb(1280, 960);
    let t0 = Instant::now();
    let mut cut_after = None;
    for _ in 0..20 {
        if big.send_data(None, &big_frame).is_err() {
            cut_after = Some(t0.elapsed());
            break;
        }
    }
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(2) {
        frames.extend(cam.wait(Duration::from_millis(200)));
    }
    let sizes: std::collections::BTreeSet<(u32, u32)> = frames
        .iter()
        .map(|f| (f.image.width_px, f.image.height_px))
        .collect();
    eprintln!(
        "{} camera frames in 2.6 s, sizes {sizes:?}; oversized sender cut off after \
         {cut_after:?}; errors: {wrong_size:?}, {not_an_image:?}",
        frames.len()
    );
    assert_eq!(sizes.into_iter().collect::<Vec<_>>(), vec![(320, 240)]);
    assert!(frames.len() >= 20, "{} camera frames", frames.len());
    assert!(cut_after.is_some(), "the 3.7 MB frames were all taken");
}

/// An input port keeps at most `max_queued_bytes` of messages for a reader
/// that does not read: the oldest go, the newest stays.
#[test]
fn an_input_ports_queue_keeps_to_its_byte_budget() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("an_input_ports_queue_keeps_to_its_byte_budget") else {
        return;
    };
    let limits = gazexr_yarp::Limits {
        max_queued_bytes: 10_000,
        ..gazexr_yarp::Limits::default()
    };
    let port = gazexr_yarp::port::InputPort::open(
        &ns,
        "/gazexr/test/budget:i",
        "127.0.0.1".parse().unwrap(),
        limits,
    )
    .unwrap();
    let mut sender = gazexr_yarp::wire::Connection::connect(
        port.local_addr(),
        "/gazexr/test/budget:o",
        Duration::from_secs(2),
        gazexr_yarp::Limits::default(),
    )
    .unwrap();
    use gazexr_yarp::bottle::{self, Value};
    for i in 0..20 {
        let payload = bottle::encode(&[Value::Int32(i), Value::Blob(vec![0; 4000])]);
        sender.send_data(None, &payload).unwrap();
    }
    std::thread::sleep(Duration::from_millis(200));
    let queued = port.drain();
    let bytes: usize = queued.iter().map(|m| m.payload.len()).sum();
    let newest = queued.last().and_then(|m| {
        bottle::decode(&m.payload, &gazexr_yarp::Limits::default())
            .ok()
            .and_then(|(items, _)| items.first().and_then(Value::as_i64))
    });
    eprintln!(
        "20 messages of 4 kB sent, {} queued ({bytes} bytes), newest {newest:?}",
        queued.len()
    );
    assert!(bytes <= 10_000, "{bytes} bytes queued");
    assert_eq!(newest, Some(19));
    assert!(port.dropped() >= 17, "{} dropped", port.dropped());
}

/// A connection that says hello and then nothing is cut off at its
/// first-message deadline, and the port says so in its drop reasons.
#[test]
fn a_silent_connection_is_cut_off_and_the_reason_kept() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("a_silent_connection_is_cut_off_and_the_reason_kept") else {
        return;
    };
    let port = gazexr_yarp::port::InputPort::open(
        &ns,
        "/gazexr/test/silent:i",
        "127.0.0.1".parse().unwrap(),
        gazexr_yarp::Limits::default(),
    )
    .unwrap();
    let _silent = gazexr_yarp::wire::Connection::connect(
        port.local_addr(),
        "/hostile/silent",
        Duration::from_secs(2),
        gazexr_yarp::Limits::default(),
    )
    .unwrap();
    let t0 = Instant::now();
    while port.connections() > 0 && t0.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let cut_s = t0.elapsed().as_secs_f64();
    let reasons = port.drop_reasons();
    eprintln!("cut off after {cut_s:.2} s: {reasons:?}");
    assert_eq!(port.connections(), 0, "still connected after 5 s");
    assert!(
        reasons
            .iter()
            .any(|r| r.contains("no whole message within 2 s")),
        "{reasons:?}"
    );
}

/// A patient port (a label's) keeps a writer that connects and speaks
/// only later, past the deadline that cuts off the silent connection above.
#[test]
fn a_patient_port_keeps_a_writer_silent_past_the_deadline() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("a_patient_port_keeps_a_writer_silent_past_the_deadline") else {
        return;
    };
    let port = gazexr_yarp::port::InputPort::open_patient(
        &ns,
        "/gazexr/test/patient:i",
        "127.0.0.1".parse().unwrap(),
        gazexr_yarp::Limits::default(),
    )
    .unwrap();
    let mut writer = gazexr_yarp::wire::Connection::connect(
        port.local_addr(),
        "/gazexr/test/late-writer",
        Duration::from_secs(2),
        gazexr_yarp::Limits::default(),
    )
    .unwrap();
    std::thread::sleep(Duration::from_millis(2600));
    assert_eq!(port.connections(), 1, "{:?}", port.drop_reasons());
    use gazexr_yarp::bottle::{self, Value};
    writer
        .send_data(None, &bottle::encode(&[Value::str("late")]))
        .unwrap();
    let got = port
        .recv_timeout(Duration::from_secs(2))
        .expect("the late message");
    let (items, _) = bottle::decode(&got.payload, &gazexr_yarp::Limits::default()).unwrap();
    eprintln!(
        "silent 2.6 s, then {items:?}; drops {:?}",
        port.drop_reasons()
    );
    assert_eq!(items, [Value::str("late")]);
    assert!(port.drop_reasons().is_empty());
}

/// A name a live port holds is refused to a second viewer's RPC or label
/// port (the name server would hand it over); a stale one is taken.
#[test]
fn a_name_a_live_port_holds_is_refused() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("a_name_a_live_port_holds_is_refused") else {
        return;
    };
    let name = "/gazexr/test/taken:i";
    let port = gazexr_yarp::port::InputPort::open(
        &ns,
        name,
        "127.0.0.1".parse().unwrap(),
        gazexr_yarp::Limits::default(),
    )
    .unwrap();
    let why = gazexr::lab::port::refuse_if_taken(&ns, name).unwrap_err();
    eprintln!("{why}");
    assert!(why.contains("another running process's") && why.contains("robot.local_prefix"));
    // The check's connection, closed before its hello, was no drop.
    let t0 = Instant::now();
    while port.connections() > 0 && t0.elapsed() < Duration::from_secs(2) {
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(200));
    assert!(port.drop_reasons().is_empty(), "{:?}", port.drop_reasons());
    drop(port);
    // A stale registration (its process gone without unregistering) is taken.
    let stale = "/gazexr/test/stale:i";
    let st = std::process::Command::new("yarp")
        .args(["name", "register", stale, "tcp", "127.0.0.1", "9"])
        .stdout(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(st.success(), "yarp name register");
    assert!(ns.query(stale).is_ok(), "registered");
    assert!(gazexr::lab::port::refuse_if_taken(&ns, stale).is_ok());
}

/// The head's state stream replaced by one of two numbers instead of six
/// (the head's own connection dropped with `yarp disconnect`, a peer under
/// its name in its place): the link goes down with a last zero velocity,
/// so eyes moving at 10°/s stop at once, as a second, read-only link to
/// the head sees (the fake head would stop on its own only later).
#[test]
fn a_short_state_vector_drops_the_link_with_a_last_zero() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("a_short_state_vector_drops_the_link_with_a_last_zero") else {
        return;
    };
    reset_head_modes();
    let mut eyes = link(&ns, "/gazexr/test_short");
    let mut observer = EyeLink::new(
        ns.clone(),
        ControlBoardConfig {
            local: "/gazexr/test_short_observer".into(),
            observe_only: true,
            ..ControlBoardConfig::default()
        },
    );
    let t0 = Instant::now();
    while eyes.read().is_none() || observer.read().is_none() {
        assert!(t0.elapsed() < Duration::from_secs(5), "{:?}", eyes.state());
        std::thread::sleep(Duration::from_millis(10));
    }
    let moving = [0.0, 10.0, 0.0];
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(300) {
        eyes.read();
        assert!(eyes.command(moving), "{:?}", eyes.state());
        std::thread::sleep(Duration::from_millis(10));
    }
    let state_in = "/gazexr/test_short/state:i";
    let out = Command::new("yarp")
        .args(["disconnect", "/icub/head/state:o", state_in])
        .output()
        .expect("yarp disconnect");
    assert!(out.status.success(), "{out:?}");
    let addr = ns.query(state_in).unwrap().socket_addr().unwrap();
    let mut impostor = gazexr_yarp::wire::Connection::connect(
        addr,
        "/icub/head/state:o",
        Duration::from_secs(2),
        gazexr_yarp::Limits::default(),
    )
    .expect("connect");
    use gazexr_yarp::bottle::{self, Value};
    let short = bottle::encode(&[Value::Float64(1.0), Value::Float64(2.0)]);
    let t0 = Instant::now();
    while eyes.state() == LinkState::Up {
        assert!(t0.elapsed() < Duration::from_secs(2), "the link stayed up");
        let _ = impostor.send_data(None, &short);
        eyes.read();
        eyes.command(moving);
        std::thread::sleep(Duration::from_millis(10));
    }
    let reason = match eyes.state() {
        LinkState::Down { reason, .. } => reason,
        LinkState::Up => unreachable!(),
    };
    // The head's version, as the observer reads it, over the next 300 ms.
    let version = |o: &mut EyeLink| o.read().map(|r| r.angles_deg[1]);
    let mut seen = Vec::new();
    let down = Instant::now();
    while down.elapsed() < Duration::from_millis(300) {
        if let Some(v) = version(&mut observer) {
            seen.push((down.elapsed().as_secs_f64(), v));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let moved_after = |t_s: f64| {
        let later: Vec<f64> = seen
            .iter()
            .filter(|(t, _)| *t >= t_s)
            .map(|(_, v)| *v)
            .collect();
        later
            .last()
            .zip(later.first())
            .map_or(f64::NAN, |(b, a)| b - a)
    };
    // Without the zero the fake head goes on for about 60 ms (0.6° at
    // 10°/s) before its own timeout stops it; one state period of travel
    // (0.1°) may still show after the zero.
    let moved = moved_after(0.0);
    eprintln!(
        "down after {:?}: {reason}; version moved {moved:.3} deg in the 300 ms after ({} \
         readings)",
        t0.elapsed(),
        seen.len()
    );
    assert!(reason.contains("state has 2 axes"), "{reason}");
    assert!(seen.len() > 10, "{} readings", seen.len());
    assert!(moved.abs() < 0.3, "the eyes kept moving: {seen:?}");
    drop(impostor);
    let _ = eyes.shutdown();
    let _ = observer.shutdown();
    reset_head_modes();
}

/// A reader that stalls for 1 s while the head streams at 100 Hz (more
/// than the 32 messages its queue keeps) and the eyes move takes the
/// newest reading: the angle a second link reads now. Then, stalled again
/// while the head freezes, the reading it takes is dated when it came off
/// the socket, before the freeze, so its age shows: not when it was read,
/// which would make it look fresh.
#[test]
fn after_a_stall_the_reading_is_the_newest_and_dated_at_arrival() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("after_a_stall_the_reading_is_the_newest_and_dated_at_arrival") else {
        return;
    };
    reset_head_modes();
    let observer = |local: &str| {
        let mut l = EyeLink::new(
            ns.clone(),
            ControlBoardConfig {
                local: local.into(),
                observe_only: true,
                ..ControlBoardConfig::default()
            },
        );
        // Generous staleness: the stalls themselves must not take it down.
        l.stale_after = Duration::from_secs(5);
        l
    };
    let mut stalled = observer("/gazexr/test_stall");
    let mut driver = link(&ns, "/gazexr/test_stall_driver");
    let t0 = Instant::now();
    while stalled.read().is_none() || driver.read().is_none() {
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "{:?}",
            stalled.state()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    // 1 s of version at 5°/s, the stalled link not read meanwhile.
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(1) {
        driver.read();
        driver.command([0.0, 5.0, 0.0]);
        std::thread::sleep(Duration::from_millis(10));
    }
    let taken = stalled
        .read()
        .expect("a reading after the stall")
        .angles_deg[1];
    let now = driver.read().expect("the driver's reading").angles_deg[1];
    driver.command([0.0; 3]);
    let _ = driver.shutdown();
    // The head froze 0.3 s into a second stall of 1 s.
    std::thread::sleep(Duration::from_millis(300));
    script("freeze-head");
    std::thread::sleep(Duration::from_millis(700));
    let read_at = Instant::now();
    let frozen = stalled.read().expect("a reading after the freeze");
    let dated_age_s = read_at
        .saturating_duration_since(frozen.received)
        .as_secs_f64();
    script("thaw-head");
    eprintln!(
        "after a 1 s stall with the eyes at 5°/s: version {taken:.2}° taken, {now:.2}° now; \
         stalled 1 s with the head frozen after 0.3 s: the reading dated {:.0} ms before it \
         was read",
        dated_age_s * 1e3
    );
    // 5°/s: the 32nd-newest message would be 1.6° behind.
    assert!(
        (taken - now).abs() < 0.3,
        "took {taken}°, the head is at {now}°"
    );
    assert!(
        dated_age_s > 0.5,
        "dated {dated_age_s:.3} s before the read"
    );
    let _ = stalled.shutdown();
    // The head answers again before the next test.
    let mut again = observer("/gazexr/test_stall_after");
    let t0 = Instant::now();
    while again.read().is_none() {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "the head did not thaw"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = again.shutdown();
    reset_head_modes();
}
