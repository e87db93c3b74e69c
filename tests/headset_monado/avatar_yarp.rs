//! DESIGN §10 end to end, as a lab's modules see it: `gazexr headset` on
//! Monado with the simulated driver's two `simple` controllers publishes
//! the head and hands to YARP 3.5.0's stock `frameTransformServer` and the
//! joypad under `/gazexr-test/avatar/joypad`; a C++ program built here
//! against the same YARP (`avatar_reader.cpp`) reads them back through
//! YARP's own clients (the server's Get RPC through
//! `frameTransformGet_nwc_yarp`, and `JoypadControlClient`).

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use glam::{DMat3, DQuat, DVec3};
use serde_json::Value;

use super::*;

/// A child process killed (and waited for) when the test ends, however.
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        yarp::interrupt(&self.0);
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(3) {
            if self.0.try_wait().ok().flatten().is_some() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The reader, built against `.ci/yarp.sh`'s YARP, or why not.
fn build_reader(dir: &Path) -> Result<PathBuf, String> {
    let root = std::env::var("YARP_ROOT").map_err(|_| "no YARP_ROOT (source the env)")?;
    let out = dir.join("avatar_reader");
    let source =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/headset_monado/avatar_reader.cpp");
    let built = Command::new("c++")
        .args(["-std=c++17", "-O1", &format!("-I{root}/include")])
        .arg(&source)
        .args([&format!("-L{root}/lib"), &format!("-Wl,-rpath,{root}/lib")])
        .args([
            "-lYARP_dev",
            "-lYARP_sig",
            "-lYARP_math",
            "-lYARP_os",
            "-lYARP_init",
            "-o",
        ])
        .arg(&out)
        .output()
        .map_err(|e| format!("no C++ compiler ({e}): apt-get install g++"))?;
    if !built.status.success() {
        return Err(format!(
            "avatar_reader.cpp did not build: {}",
            String::from_utf8_lossy(&built.stderr)
        ));
    }
    Ok(out)
}

/// One transform as the reader printed it.
#[derive(Debug, Clone)]
struct Seen {
    parent: String,
    child: String,
    stamp_unix_s: f64,
    position_m: DVec3,
    rotation: DQuat,
}

/// The transforms of the newest frame the reader saw (one stamp each frame).
fn newest_frame(seen: &[Seen]) -> Vec<&Seen> {
    let last_stamp = seen.iter().map(|s| s.stamp_unix_s).fold(f64::MIN, f64::max);
    seen.iter()
        .filter(|s| s.stamp_unix_s == last_stamp)
        .collect()
}

fn parse_tf(line: &str) -> Option<Seen> {
    let w: Vec<&str> = line.strip_prefix("tf ")?.split_whitespace().collect();
    let n = |i: usize| w.get(i).and_then(|s| s.parse::<f64>().ok());
    Some(Seen {
        parent: w.first()?.to_string(),
        child: w.get(1)?.to_string(),
        stamp_unix_s: n(2)?,
        position_m: DVec3::new(n(3)?, n(4)?, n(5)?),
        rotation: DQuat::from_xyzw(n(7)?, n(8)?, n(9)?, n(6)?),
    })
}

/// A frame log's `[[x, y, z], [x, y, z, w]]` pose.
fn pose_of(v: &Value) -> Option<(DVec3, DQuat)> {
    let p = v.get(0)?.as_array()?;
    let q = v.get(1)?.as_array()?;
    let f = |a: &Vec<Value>, i: usize| a.get(i).and_then(Value::as_f64);
    Some((
        DVec3::new(f(p, 0)?, f(p, 1)?, f(p, 2)?),
        DQuat::from_xyzw(f(q, 0)?, f(q, 1)?, f(q, 2)?, f(q, 3)?),
    ))
}

/// The layer's operator: the ext eye tracker straight ahead; the left grip
/// scripted from the start, a 0.5 m glitch from 4.5 s to 4.7 s, lost from
/// 5.5 s; the right hand's select pressed from 4.5 s to 5.0 s (the reader
/// starts reading at about 2 s, the events well after).
const SCRIPT: &str = "ipd 0.064\n0 0 0 inf 1 1\n\
                      grip 0.0 left 0.1 1.2 -0.4\n\
                      grip 4.5 left 0.6 1.2 -0.4\n\
                      grip 4.7 left 0.1 1.2 -0.4\n\
                      grip 5.5 left lost\n\
                      button 4.5 khr_simple_controller_right_select_click 1\n\
                      button 5.0 khr_simple_controller_right_select_click 0\n";

/// What a lab run gave: the frame log, the RPC replies (then whether
/// `yarp exists` found the joypad), the reader's lines.
struct LabRun {
    frames: Vec<Value>,
    rpc: Vec<String>,
    lines: Vec<String>,
}

/// `gazexr headset` on Monado (two `simple` controllers) with the layer
/// playing `script`, `avatar` more of the `avatar` config block; at frame
/// 30 (about 1.5 s) the lab makes `calls` on the viewer's RPC port, checks
/// the joypad exists as YARP's own tool asks, and reads for 6 s. `None`
/// where a peer is missing (said).
fn lab_run(name: &str, script: &str, avatar: &str, calls: &[&'static str]) -> Option<LabRun> {
    // One lab at a time: the stock server's port names are fixed, and the
    // tests of this binary run in parallel.
    static LAB: Mutex<()> = Mutex::new(());
    let _lab = LAB.lock().unwrap_or_else(|e| e.into_inner());
    let dir = eye_tracker::prepare(name)?;
    require(name, yarp::ready())?;
    let reader = require(name, build_reader(dir.path()))?;
    let ns = gazexr_yarp::name::NameServer::from_yarp_config().expect("yarp.conf");
    let server = Reaped(
        Command::new("yarpdev")
            .args(["--device", "frameTransformServer"])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("yarpdev"),
    );
    // Answering, not only registered: a server an earlier test stopped
    // may still be on the name server while this one starts.
    let t0 = Instant::now();
    while yarp::try_yarp_rpc("/frameTransformGet/serverRPC", "getTransformsRPC").is_err() {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "the frame transform server never answered"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    yarp::wait_for_port(&ns, "/frameTransformSet/serverRPC", Duration::from_secs(20));
    let (host, port) = yarp::name_server_address();
    let config = format!(
        r#"{{"neck": {{"enabled": false}},
            "robot": {{"name_server": {{"host": "{host}", "port": {port}}},
                       "local_prefix": "/gazexr-test/avatar"}},
            "avatar": {{"transform_server": "/frameTransformSet/serverRPC",
                        "joypad": "/gazexr-test/avatar/joypad",
                        "lost_timeout_s": 0.5{avatar}}}}}"#
    );
    let heard: Arc<Mutex<(Vec<String>, Vec<String>)>> = Arc::default();
    let probe_heard = heard.clone();
    let calls = calls.to_vec();
    let probe = move || {
        let rpc = "/gazexr-test/avatar/viewer/rpc:i";
        let mut replies: Vec<String> = calls.iter().map(|c| yarp::yarp_rpc(rpc, c)).collect();
        let exists = Command::new("yarp")
            .args(["exists", "/gazexr-test/avatar/joypad/rpc:i"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        replies.push(exists.to_string());
        let out = Command::new(&reader)
            .args([
                "/gazexr-test/avatar/reader",
                "/gazexr-test/avatar/joypad",
                "6.0",
            ])
            .stdin(Stdio::null())
            .stderr(Stdio::null())
            .output()
            .expect("avatar_reader");
        let lines = BufReader::new(&out.stdout[..])
            .lines()
            .map_while(Result::ok)
            .collect();
        *probe_heard.lock().unwrap() = (replies, lines);
    };
    let run = eye_tracker::run_with_layer_probing(
        dir.path(),
        "ext",
        script,
        &config,
        &[],
        &[("GAZEXR_MONADO_CONTROLLERS", "simple")],
        190,
        Some((30, Box::new(probe))),
    );
    // At exit gazexr deleted what it published (3.5.0 would keep it).
    let left = yarp::yarp_rpc("/frameTransformGet/serverRPC", "getTransformsRPC");
    drop(server);
    assert!(
        !left.contains("openxr") && !left.contains("vive_tracker"),
        "left on the server after exit: {left}"
    );
    let (rpc, lines) = std::mem::take(&mut *heard.lock().unwrap());
    Some(LabRun {
        frames: run.frames,
        rpc,
        lines,
    })
}

#[test]
fn a_lab_s_clients_read_the_head_hands_and_joypad_the_runtime_gave() {
    let calls = ["alignRootFrameToHeadset", "getLeftHandInteractionProfile"];
    let Some(run) = lab_run("avatar-yarp", SCRIPT, "", &calls) else {
        return;
    };
    check(&run.frames, &(run.rpc, run.lines));
}

/// What the lab's clients read, against what the frame log says the
/// runtime gave.
fn check(frames: &[Value], (rpc, lines): &(Vec<String>, Vec<String>)) {
    assert_eq!(rpc[0], "[ok]", "alignRootFrameToHeadset");
    assert_eq!(
        rpc[1], "khr_simple_controller",
        "getLeftHandInteractionProfile"
    );
    assert_eq!(rpc[2], "true", "yarp exists the joypad's rpc:i");
    let seen: Vec<Seen> = lines.iter().filter_map(|l| parse_tf(l)).collect();
    let joy: Vec<&String> = lines.iter().filter(|l| l.starts_with("joy ")).collect();
    eprintln!(
        "the reader saw {} transforms and {} joypad readings",
        seen.len(),
        joy.len()
    );
    // Each frame's head and hands by the stamp their transforms carry.
    let by_stamp: BTreeMap<u64, &Value> = frames
        .iter()
        .filter_map(|f| {
            Some((
                (f.get("avatar_stamp_unix_s")?.as_f64()? * 1e6).round() as u64,
                f,
            ))
        })
        .collect();
    let frame_of = |s: &Seen| {
        by_stamp
            .get(&((s.stamp_unix_s * 1e6).round() as u64))
            .copied()
    };
    let raw = |frame: &Value, child: &str| match child {
        "openxr_head" => frame.get("local_from_view").and_then(pose_of),
        "openxr_left_hand" => frame["avatar"]["hands"][0].get("grip").and_then(pose_of),
        "openxr_right_hand" => frame["avatar"]["hands"][1].get("grip").and_then(pose_of),
        _ => None,
    };
    let mut equal = BTreeMap::<String, usize>::new();
    let mut held_over_glitch = 0;
    for s in &seen {
        let Some(frame) = frame_of(s) else { continue };
        if s.child == "openxr_left_hand" {
            // Never the glitch, whatever the runtime said.
            assert!(
                (s.position_m.x - 0.1).abs() < 1e-6,
                "the left hand's glitch passed: {s:?}"
            );
            if raw(frame, &s.child).is_some_and(|(p, _)| (p.x - 0.6).abs() < 1e-6) {
                held_over_glitch += 1;
                continue;
            }
        }
        let Some((p, q)) = raw(frame, &s.child) else {
            continue;
        };
        assert_eq!(s.parent, "openxr_origin_raw", "{s:?}");
        // To float precision (the rotation goes out normalised).
        let dq = (s.rotation - q.normalize()).length();
        assert!(
            s.position_m.distance(p) < 1e-9 && dq < 1e-9,
            "{} in the server {s:?} vs the runtime's {p} {q}",
            s.child
        );
        *equal.entry(s.child.clone()).or_default() += 1;
    }
    eprintln!(
        "equal to the runtime's: {equal:?}; the left held over the glitch {held_over_glitch}"
    );
    for child in ["openxr_head", "openxr_left_hand", "openxr_right_hand"] {
        assert!(
            equal.get(child).is_some_and(|n| *n > 0),
            "no {child} matched: {equal:?}"
        );
    }
    assert!(held_over_glitch > 0, "no reading fell in the glitch");
    // Lost from 5.5 s, gone from the server 0.5 s later: the last readings
    // have no left hand, the right still there.
    let last = newest_frame(&seen);
    assert!(
        last.iter().any(|s| s.child == "openxr_right_hand")
            && !last.iter().any(|s| s.child == "openxr_left_hand"),
        "the lost left hand is still published at the end: {last:?}"
    );
    check_root(frames, &seen);
    // The layer's gaze, straight ahead at infinity: gaze_eyes_pose under
    // the head, its −z forward.
    let gaze: Vec<&Seen> = seen
        .iter()
        .filter(|s| s.child == "gaze_eyes_pose")
        .collect();
    assert!(!gaze.is_empty(), "no gaze_eyes_pose");
    for g in &gaze {
        assert_eq!(g.parent, "openxr_head", "{g:?}");
        let forward = g.rotation * DVec3::NEG_Z;
        assert!(
            forward.distance(DVec3::NEG_Z) < 1e-3,
            "the gaze looks along {forward}: {g:?}"
        );
    }
    // The joypad: left then right, KHR simple's select and menu each; the
    // right select (button 2) pressed for a while, released at the end.
    assert!(
        joy.iter().any(|l| l.as_str() == "joy 0 0 1 0 | |"),
        "{joy:?}"
    );
    assert_eq!(
        joy.last().map(|l| l.as_str()),
        Some("joy 0 0 0 0 | |"),
        "{joy:?}"
    );
}

/// The root, aligned to the head: level, at a head's position, turned by
/// that head's heading (the device's rule).
fn check_root(frames: &[Value], seen: &[Seen]) {
    let root = seen
        .iter()
        .rev()
        .find(|s| s.child == "openxr_origin")
        .expect("openxr_origin published");
    assert_eq!(root.parent, "openxr_origin_raw");
    let up = root.rotation * DVec3::Y;
    assert!(
        up.distance(DVec3::Y) < 1e-9,
        "the aligned root is not level: {up}"
    );
    let (distance_m, turn) = frames
        .iter()
        .filter_map(|f| f.get("local_from_view").and_then(pose_of))
        .map(|(p, q)| {
            let r = DMat3::from_quat(q.normalize());
            let yaw = r.z_axis.x.atan2(r.x_axis.x);
            (
                p.distance(root.position_m),
                (root.rotation - DQuat::from_rotation_y(yaw)).length(),
            )
        })
        .fold((f64::MAX, f64::MAX), |a, b| if b.0 < a.0 { b } else { a });
    eprintln!("openxr_origin: {distance_m:.3e} m from the nearest head, heading off by {turn:.3e}");
    assert!(
        distance_m < 1e-9 && turn < 1e-9,
        "openxr_origin {root:?} is no head pose's heading and position"
    );
}

/// Trackers, hand joints and a custom pose: the waist tracker from the
/// start, turned 30° about y then 10° about x, a 0.5 m glitch from 4.5 s to
/// 4.7 s, its menu pressed from 4.0 s to 5.0 s; the left foot connecting at 0.5 s (an event mid-run); the
/// right hand's joints tracked from the start, the wrist turned 45° about y.
const BODY: &str = "ipd 0.064\n0 0 0 inf 1 1\n\
                    tracker 0.0 waist 0.0 1.0 -0.2 0.084185983 0.257834160 -0.022557566 0.962250187\n\
                    tracker 4.5 waist 0.5 1.0 -0.2 0.084185983 0.257834160 -0.022557566 0.962250187\n\
                    tracker 4.7 waist 0.0 1.0 -0.2 0.084185983 0.257834160 -0.022557566 0.962250187\n\
                    tracker 0.5 left_foot -0.1 0.1 0.0\n\
                    tracker 5.5 left_foot lost\n\
                    button 4.0 htc_vive_tracker_waist_menu_click 1\n\
                    button 5.0 htc_vive_tracker_waist_menu_click 0\n\
                    hand 0.0 right 0.2 1.1 -0.3 0 0.38268343 0 0.92387953\n";

/// The waist on the floor: its x and z after the RPC's 0.1 m along its own
/// x axis, y dropped; turned from the waist by 0 about y, its inverse's x
/// and z angles (`*`) cancelling its tilt (the device's rule).
const FLOOR_POSE: &str = r#", "custom_poses": [{"name": "waist_on_floor",
    "parent": "vive_tracker_waist_pose", "euler_angles": "yxz",
    "relative_position": [0.0, "*", 0.0], "relative_rotation": [0.0, "*", "*"]}]"#;

#[test]
fn a_lab_s_clients_read_the_trackers_the_hand_joints_and_a_custom_pose() {
    let calls = [
        "setCustomPoseRelativePosition waist_on_floor 0.1 0 0",
        "setCustomPoseRelativePosition nothing 0 0 0",
    ];
    let Some(run) = lab_run("avatar-yarp-body", BODY, FLOOR_POSE, &calls) else {
        return;
    };
    assert_eq!(run.rpc[..2], ["[ok]", "[fail]"], "{:?}", run.rpc);
    let seen: Vec<Seen> = run.lines.iter().filter_map(|l| parse_tf(l)).collect();
    let named = |child: &str| seen.iter().filter(|s| s.child == child).collect::<Vec<_>>();
    // The waist: where the script put it, never the glitch.
    let waist = named("vive_tracker_waist_pose");
    assert!(!waist.is_empty(), "no waist tracker");
    for s in &waist {
        assert_eq!(s.parent, "openxr_origin_raw");
        assert!(
            s.position_m.distance(DVec3::new(0.0, 1.0, -0.2)) < 1e-6,
            "the waist's glitch passed: {s:?}"
        );
    }
    // Lost from 5.5 s, gone from the server 0.5 s later: the last readings
    // have the waist and no foot.
    let last = newest_frame(&seen);
    assert!(
        last.iter().any(|s| s.child == "vive_tracker_waist_pose")
            && !last
                .iter()
                .any(|s| s.child == "vive_tracker_left_foot_pose"),
        "the lost foot is still published at the end: {last:?}"
    );
    let foot = named("vive_tracker_left_foot_pose");
    assert!(
        foot.iter()
            .all(|s| s.position_m.distance(DVec3::new(-0.1, 0.1, 0.0)) < 1e-6)
            && !foot.is_empty(),
        "the left foot: {foot:?}"
    );
    // The frame log: the foot connected by the event, a frame or two
    // after 0.5 s; the raw waist reading had the glitch.
    let with_foot = |f: &&Value| {
        f["avatar"]["trackers"]
            .as_array()
            .is_some_and(|t| t.iter().any(|t| t["role"] == "left_foot"))
    };
    let first_foot = run.frames.iter().position(|f| with_foot(&f));
    let first_waist = run
        .frames
        .iter()
        .position(|f| f["avatar"]["trackers"].is_array());
    let (Some(first_foot), Some(first_waist)) = (first_foot, first_waist) else {
        panic!("the trackers never reached the frame log");
    };
    let connected_after_s = run.frames[first_foot]["display_time_s"].as_f64().unwrap()
        - run.frames[first_waist]["display_time_s"].as_f64().unwrap();
    eprintln!("the left foot connected {connected_after_s:.3} s after the waist (scripted 0.5 s)");
    assert!(
        (0.3..1.0).contains(&connected_after_s),
        "the foot connected {connected_after_s} s after the waist"
    );
    let glitched = run.frames.iter().any(|f| {
        f["avatar"]["trackers"].as_array().is_some_and(|t| {
            t.iter().any(|t| {
                t["role"] == "waist"
                    && t["pose"][0][0]
                        .as_f64()
                        .is_some_and(|x| (x - 0.5).abs() < 1e-6)
            })
        })
    });
    assert!(glitched, "the runtime never gave the waist's glitch");
    // The right hand's 26 joints, as the layer plays them: joint j a cm
    // per index along the wrist's −z, turned as the wrist.
    let wrist_q = DQuat::from_rotation_y(std::f64::consts::FRAC_PI_4);
    let wrist_p = DVec3::new(0.2, 1.1, -0.3);
    let mut joints_seen = BTreeMap::<&str, usize>::new();
    for (j, joint) in gazexr_core::avatar::HAND_JOINTS.iter().enumerate() {
        let want = wrist_p + wrist_q * DVec3::new(0.0, 0.0, -0.01 * j as f64);
        let frame = format!("openxr_right_hand_joint_{joint}");
        for s in named(&frame) {
            assert_eq!(s.parent, "openxr_origin_raw");
            assert!(
                s.position_m.distance(want) < 1e-5 && s.rotation.angle_between(wrist_q) < 1e-4,
                "{frame}: {s:?}, want {want}"
            );
            *joints_seen.entry(joint).or_default() += 1;
        }
    }
    assert_eq!(joints_seen.len(), 26, "joints seen: {joints_seen:?}");
    assert!(
        named("openxr_left_hand_joint_wrist").is_empty(),
        "an untracked hand's joints"
    );
    // The custom pose, with the RPC's offset: in the root, on the floor.
    let waist_q =
        DQuat::from_rotation_y(30f64.to_radians()) * DQuat::from_rotation_x(10f64.to_radians());
    let moved = DVec3::new(0.0, 1.0, -0.2) + waist_q * DVec3::new(0.1, 0.0, 0.0);
    let (_, a1, a2) = waist_q.inverse().to_euler(glam::EulerRot::YXZ);
    let want_q = waist_q * DQuat::from_rotation_x(a1) * DQuat::from_rotation_z(a2);
    let floor = named("waist_on_floor");
    assert!(!floor.is_empty(), "no custom pose");
    for s in &floor {
        assert_eq!(s.parent, "openxr_origin");
        assert!(
            s.position_m.distance(DVec3::new(moved.x, 0.0, moved.z)) < 1e-6
                && s.rotation.angle_between(want_q) < 1e-4,
            "waist_on_floor: {s:?}, want {moved} {want_q}"
        );
    }
    // The joypad: left and right `simple` (select, menu each), the left
    // foot then the waist (menu, trigger, squeeze, trackpad click; trigger;
    // trackpad): the waist's menu is button 8 while pressed.
    let joy: Vec<&String> = run.lines.iter().filter(|l| l.starts_with("joy ")).collect();
    let pressed = "joy 0 0 0 0 0 0 0 0 1 0 0 0 | 0 0 | 0 0 0 0";
    let rest = "joy 0 0 0 0 0 0 0 0 0 0 0 0 | 0 0 | 0 0 0 0";
    assert!(joy.iter().any(|l| l.as_str() == pressed), "{joy:?}");
    assert_eq!(joy.last().map(|l| l.as_str()), Some(rest), "{joy:?}");
    eprintln!(
        "trackers: waist {} readings, foot {}; joints {:?}; waist_on_floor {}; joypad {} readings, \
         {} with the waist's menu",
        waist.len(),
        foot.len(),
        joints_seen.values().min(),
        floor.len(),
        joy.len(),
        joy.iter().filter(|l| l.as_str() == pressed).count()
    );
}
