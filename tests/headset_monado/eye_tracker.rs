//! `gazexr headset`'s real OpenXR gaze code against scripted eyes: the
//! repository's test API layer (`tests/eye-tracker-layer`, built here) plays
//! an eye tracker over Monado through `XR_EXT_eye_gaze_interaction` (one
//! combined ray), `XR_FB_eye_tracking_social` with `XR_FB_face_tracking2`,
//! or `XR_HTC_eye_tracker` with `XR_HTC_facial_tracking`, and the simulated
//! head follows the gaze.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use gazexr::trace::{read_trace, TraceRecord};
use gazexr_test_support::{require, temp_dir, yarp};

use super::{monado, monado_with, root_ready, script, trace_records, MONADO};

/// Frames of Monado's 20 Hz null compositor: 16 s.
const FRAMES: u64 = 320;
const IPD_M: f64 = 0.064;

/// The layer, built into a target folder of its own (so the build does not
/// wait on the lock of the `cargo test` that runs this).
fn build_layer() -> PathBuf {
    let workspace = Path::new(env!("CARGO_MANIFEST_DIR"));
    let target = workspace.join("target").join("eye-tracker-layer");
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let status = Command::new(cargo)
        .current_dir(workspace)
        .args([
            "build",
            "--quiet",
            "-p",
            "gazexr-eye-tracker-layer",
            "--target-dir",
        ])
        .arg(&target)
        .status()
        .expect("run cargo build for the eye-tracker layer");
    assert!(status.success(), "building the eye-tracker layer failed");
    target.join("debug").join("libgazexr_eye_tracker_layer.so")
}

/// Copies the layer into `dir` (bind-mounted into the root) with one
/// manifest per name it plays under.
pub(super) fn install_layer(dir: &Path) {
    let library = dir.join("libgazexr_eye_tracker_layer.so");
    std::fs::copy(build_layer(), &library).expect("copy the layer");
    let extensions = |names: &[&str]| {
        names
            .iter()
            .map(|n| format!(r#"{{"name": "{n}", "extension_version": "1"}}"#))
            .collect::<Vec<_>>()
            .join(", ")
    };
    // Every mode also plays the Vive trackers.
    const TRACKERS: &str = "XR_HTCX_vive_tracker_interaction";
    for (mode, own) in [
        ("ext", extensions(&[TRACKERS])),
        (
            "fb",
            extensions(&[
                "XR_FB_eye_tracking_social",
                "XR_FB_face_tracking2",
                TRACKERS,
            ]),
        ),
        (
            "htc",
            extensions(&["XR_HTC_eye_tracker", "XR_HTC_facial_tracking", TRACKERS]),
        ),
    ] {
        let manifest = format!(
            r#"{{"file_format_version": "1.0.0", "api_layer": {{
                "name": "XR_APILAYER_GAZEXR_eye_{mode}",
                "library_path": "{}",
                "api_version": "1.0", "implementation_version": "1",
                "description": "gazexr test eye tracker ({mode})",
                "instance_extensions": [{own}]}}}}"#,
            library.display()
        );
        std::fs::write(dir.join(format!("eye_{mode}.json")), manifest).expect("manifest");
    }
}

/// The gazexr under test; `GAZEXR_EYE_TEST_EXE` names another build (to
/// measure an older one against the same scripted eyes).
fn exe() -> String {
    std::env::var("GAZEXR_EYE_TEST_EXE").unwrap_or_else(|_| env!("CARGO_BIN_EXE_gazexr").into())
}

pub(super) struct EyeRun {
    pub(super) trace: Vec<TraceRecord>,
    /// The frame log, one value per submitted frame.
    pub(super) frames: Vec<serde_json::Value>,
    pub(super) stderr: String,
}

/// Monado's simulated HMD wobbles (about ±7° of yaw over 16 s) and the
/// layer's gaze turns with it: these tests are about the tracker, so the
/// neck stays off and the quads head-locked, as in the paper.
const HEAD_LOCKED: &str = r#"{"neck": {"enabled": false}}"#;

/// `gazexr headset` in the root with the layer playing `mode` and `script`.
fn run_with_tracker(dir: &Path, mode: &str, script_text: &str, config_json: &str) -> EyeRun {
    run_with_tracker_and(dir, mode, script_text, config_json, &[])
}

/// [`run_with_tracker`] with more arguments for `gazexr headset`.
fn run_with_tracker_and(
    dir: &Path,
    mode: &str,
    script_text: &str,
    config_json: &str,
    extra: &[&str],
) -> EyeRun {
    run_with_layer(dir, mode, script_text, config_json, extra, &[], FRAMES)
}

/// [`run_with_tracker_and`] with `monado_env` for the service's start
/// (`GAZEXR_MONADO_CONTROLLERS`) and `frames` frames.
pub(super) fn run_with_layer(
    dir: &Path,
    mode: &str,
    script_text: &str,
    config_json: &str,
    extra: &[&str],
    monado_env: &[(&str, &str)],
    frames: u64,
) -> EyeRun {
    run_with_layer_probing(
        dir,
        mode,
        script_text,
        config_json,
        extra,
        monado_env,
        frames,
        None,
    )
}

/// A check that runs once the frame log has that many frames, while
/// `gazexr headset` goes on.
pub(super) type Probe = (usize, Box<dyn FnOnce()>);

/// [`run_with_layer`] with a `probe` during the run.
#[allow(clippy::too_many_arguments)]
pub(super) fn run_with_layer_probing(
    dir: &Path,
    mode: &str,
    script_text: &str,
    config_json: &str,
    extra: &[&str],
    monado_env: &[(&str, &str)],
    frames: u64,
    probe: Option<Probe>,
) -> EyeRun {
    let _turn = MONADO.lock().unwrap_or_else(|e| e.into_inner());
    install_layer(dir);
    let script_file = dir.join("eyes.txt");
    std::fs::write(&script_file, script_text).expect("script");
    let config = dir.join("config.json");
    std::fs::write(&config, config_json).expect("config");
    let trace = dir.join("trace.jsonl");
    let frame_log = dir.join("frames.jsonl");
    let start = monado_with(&["start"], monado_env);
    assert!(start.status.success(), "monado.sh start");
    let d = dir.display().to_string();
    let mut child = Command::new("bash")
        .arg(script())
        .args(["exec", "--bind", &d])
        .args(["--env", &format!("XR_API_LAYER_PATH={d}")])
        .args([
            "--env",
            &format!("XR_ENABLE_API_LAYERS=XR_APILAYER_GAZEXR_eye_{mode}"),
        ])
        .args([
            "--env",
            &format!("GAZEXR_EYE_SCRIPT={}", script_file.display()),
        ])
        .args(["--", &exe(), "headset"])
        .args(["--exit-after-frames", &frames.to_string()])
        .arg("--config")
        .arg(&config)
        .arg("--trace")
        .arg(&trace)
        .arg("--frame-log")
        .arg(&frame_log)
        .args(extra)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn monado.sh exec gazexr");
    let mut pipe = child.stderr.take().expect("stderr");
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut pipe, &mut s).ok();
        s
    });
    let deadline = Instant::now() + Duration::from_secs(180);
    let mut probe = probe;
    let status = loop {
        if let Some(status) = child.try_wait().expect("wait") {
            break status;
        }
        let logged = || std::fs::read_to_string(&frame_log).map_or(0, |t| t.lines().count());
        if probe.as_ref().is_some_and(|(n, _)| logged() >= *n) {
            if let Some((_, check)) = probe.take() {
                check();
            }
        }
        if Instant::now() > deadline {
            child.kill().ok();
            break child.wait().expect("wait after kill");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let stderr = reader.join().unwrap_or_default();
    monado(&["stop"]);
    assert!(
        status.success(),
        "gazexr headset ({mode}) failed: {status}\n{stderr}"
    );
    let frames = std::fs::read_to_string(&frame_log)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    EyeRun {
        trace: trace_records(&trace),
        frames,
        stderr,
    }
}

pub(super) fn prepare(name: &str) -> Option<tempfile::TempDir> {
    require(name, root_ready())?;
    Some(temp_dir(name))
}

fn last(run: &EyeRun) -> &TraceRecord {
    run.trace.last().expect("a trace")
}

/// Records from `from_s` up to (not including) `to_s`.
fn during(run: &EyeRun, from_s: f64, to_s: f64) -> impl Iterator<Item = &TraceRecord> {
    run.trace
        .iter()
        .filter(move |r| r.t_s >= from_s && r.t_s < to_s)
}

/// The stretches (control clock) in which the trace records the left eye
/// closed (openness 0), from first closed tick to first open one.
fn blinks(run: &EyeRun) -> Vec<(f64, f64)> {
    let closed = |r: &TraceRecord| r.tracker.as_ref().and_then(|t| t.openness.left) == Some(0.0);
    let mut stretches = Vec::new();
    let mut start = None;
    for r in &run.trace {
        match (start, closed(r)) {
            (None, true) => start = Some(r.t_s),
            (Some(s), false) => {
                stretches.push((s, r.t_s));
                start = None;
            }
            _ => {}
        }
    }
    stretches
}

/// The vergence (degrees) of two eyes `±ipd/2` apart fixating `target`.
fn vergence_of(target: [f64; 3]) -> f64 {
    let to = |x: f64| {
        let v = [target[0] - x, target[1], target[2]];
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        v.map(|c| c / n)
    };
    let (l, r) = (to(-IPD_M / 2.0), to(IPD_M / 2.0));
    (l[0] * r[0] + l[1] * r[1] + l[2] * r[2])
        .acos()
        .to_degrees()
}

/// The point at `distance_m` in the scenario's direction (the layer's too).
fn at(az_deg: f64, el_deg: f64, distance_m: f64) -> [f64; 3] {
    (gazexr::gaze::scenario::target_direction(az_deg, el_deg) * distance_m).to_array()
}

/// One combined ray, a far target at azimuth 12°, elevation 6° from 0.5 s:
/// the eyes end on it, uncrossed.
#[test]
fn a_combined_tracker_s_far_fixation_ends_on_the_target_without_crossed_eyes() {
    let Some(dir) = prepare("eye-ext") else {
        return;
    };
    let run = run_with_tracker(
        dir.path(),
        "ext",
        "ipd 0.064\nlag 0.2\n0 0 0 inf 1 1\n0.5 12 6 inf 1 1\n",
        HEAD_LOCKED,
    );
    let end = last(&run);
    let m = end.measured;
    eprintln!("ext, far target (12°, 6°): end at {m:?}");
    assert!(
        run.stderr.contains("XR_EXT_eye_gaze_interaction"),
        "{}",
        run.stderr
    );
    assert!(m.vergence_deg <= 1.0, "crossed eyes: {m:?}");
    assert!((m.tilt_deg - 6.0).abs() < 2.0, "{m:?}");
    assert!((m.version_deg + 12.0).abs() < 2.0, "{m:?}");
    let tracker = end.tracker.as_ref().expect("the tracker in the trace");
    assert_eq!(tracker.source, "ext");
    // The sample's own time (the layer says 0.2 s before the display
    // time) dates it against the runtime's clock now: the display time runs
    // ahead of now, so at its frame the age is under 0.2 s, and over 0 (50
    // ms frames). The ticks run on the session's own thread, in between
    // frames: a sample ages by up to one frame interval before the next
    // frame hands over a newer one. Ticks after the last frame (the
    // session ending) are not what this measures.
    let last_frame_s = run
        .frames
        .iter()
        .filter_map(|f| f["t_s"].as_f64())
        .fold(0.0, f64::max);
    let longest_frame_s = run
        .frames
        .iter()
        .filter_map(|f| f["frame_interval_s"].as_f64())
        .fold(0.0, f64::max);
    let oldest = run
        .trace
        .iter()
        .filter(|r| r.t_s <= last_frame_s)
        .filter_map(|r| r.tracker.as_ref()?.age_s.left)
        .fold(0.0, f64::max);
    eprintln!(
        "ext: oldest sample age {oldest:.3} s (longest frame interval {longest_frame_s:.3} s)"
    );
    assert!(
        (0.02..0.2 + longest_frame_s).contains(&oldest),
        "oldest sample {oldest} s"
    );
    // The trace carries per-eye rays, from each eye, not the combined one twice.
    let gaze = end.gaze_sample();
    let (l, r) = (gaze.left.unwrap(), gaze.right.unwrap());
    assert!(r.origin.x - l.origin.x > 0.05, "{l:?} {r:?}");
}

/// Per-eye rays (FB) toward a near target: vergence from the operator's eyes.
#[test]
fn a_per_eye_tracker_s_near_target_gives_the_target_s_vergence() {
    let Some(dir) = prepare("eye-fb") else { return };
    let run = run_with_tracker(
        dir.path(),
        "fb",
        "ipd 0.064\n0 0 0 inf 1 1\n0.5 12 6 0.6 1 1\n",
        HEAD_LOCKED,
    );
    let m = last(&run).measured;
    let want = vergence_of(at(12.0, 6.0, 0.6));
    eprintln!("fb, target at 0.6 m: end at {m:?}, target vergence {want:.2}°");
    assert!(
        run.stderr.contains("XR_FB_eye_tracking_social"),
        "{}",
        run.stderr
    );
    assert!((m.vergence_deg - want).abs() <= 1.0, "{m:?} vs {want}");
    assert_eq!(last(&run).tracker.as_ref().unwrap().source, "fb");
}

/// HTC's per-eye gaze and openness: a 150 ms blink is held over (the eyes
/// go on as before, not toward where closed eyes "look"), a 1.5 s one stops them.
#[test]
fn a_short_blink_holds_and_a_long_one_stops() {
    let Some(dir) = prepare("eye-htc") else {
        return;
    };
    // Each blink while the eyes move (the dead zone released 0.5 s after each target).
    let script = "ipd 0.064\n0 0 0 inf 1 1\n0.5 12 6 inf 1 1\n\
                  1.5 12 6 inf 0 0\n1.65 12 6 inf 1 1\n\
                  4.0 -12 0 inf 1 1\n5.0 -12 0 inf 0 0\n6.5 -12 0 inf 1 1\n";
    // A hold-over of 0.5 s (the default is 0.25 s) so that a late frame of
    // Monado's on a loaded machine (0.27 s gaps were seen) does not end the
    // short blink's hold-over early; the long blink still outlasts it.
    let config = r#"{"control": {"gaze_timeout_s": 0.5}, "neck": {"enabled": false}}"#;
    let run = run_with_tracker(dir.path(), "htc", script, config);
    assert!(run.stderr.contains("XR_HTC_eye_tracker"), "{}", run.stderr);
    // The script's clock starts at the first gaze query, the control clock
    // at the first frame: each blink is found in the trace by its openness.
    let found = blinks(&run);
    eprintln!("htc: blinks at {found:?} (control clock)");
    let [short, long] = found[..] else {
        panic!("two blinks, not {found:?}");
    };
    assert!(short.1 - short.0 < 0.45, "{short:?}");
    assert!((1.1..1.9).contains(&(long.1 - long.0)), "{long:?}");
    // The short blink: no samples, and the eyes keep turning up (held
    // over), never down toward where the closed eyes "look".
    for r in during(&run, short.0, short.1) {
        assert!(
            r.gaze.left.is_none() && r.gaze.right.is_none(),
            "a closed eye's ray at {}",
            r.t_s
        );
        let c = r.command.expect("command");
        assert!(
            c.tilt_deg_s > 0.0,
            "the blink moved the eyes down or stopped them: {c:?} at {}",
            r.t_s
        );
    }
    // The long blink: commands zero from gaze_timeout_s (0.5 s) after it
    // began (plus a frame, the sample before it may be that much older).
    let stopped: Vec<&TraceRecord> = during(&run, long.0 + 0.5 + 0.1, long.1).collect();
    assert!(stopped.len() > 20, "{} ticks", stopped.len());
    for r in &stopped {
        let c = r.command.expect("command");
        assert_eq!(
            (c.tilt_deg_s, c.version_deg_s, c.vergence_deg_s),
            (0.0, 0.0, 0.0),
            "moving at {} in a long blink",
            r.t_s
        );
    }
    // And before it the eyes were moving toward the second target.
    assert!(during(&run, long.0 - 0.3, long.0).any(|r| r.command.unwrap().version_deg_s > 1.0));
    let m = last(&run).measured;
    assert!(
        (m.version_deg - 12.0).abs() < 2.0,
        "after the blink, the eyes reach the target: {m:?}"
    );
}

/// DESIGN §8 on a real runtime: Monado's simulated HMD wobbles (about ±7°
/// of yaw); gazexr locates it in LOCAL, the simulated neck follows it, and
/// the world-locked quads go to the runtime in LOCAL turned only as the
/// robot's neck and eyes turn: `R_quad · (bRn · R_e)⁻¹` is the same
/// reference orientation in every frame, however the head moved.
#[test]
fn the_neck_follows_the_runtime_s_head_and_the_quads_stay_in_the_room() {
    use glam::{DMat3, DQuat};
    let Some(dir) = prepare("eye-head") else {
        return;
    };
    let run = run_with_tracker(dir.path(), "ext", "ipd 0.064\n0 0 0 inf 1 1\n", "{}");
    let yaw: Vec<(f64, f64, f64)> = run
        .trace
        .iter()
        .filter_map(|r| Some((r.t_s, r.head?.yaw_deg, r.measured_neck?.yaw_deg)))
        .collect();
    let (lo, hi) = yaw.iter().fold((f64::MAX, f64::MIN), |(a, b), (_, h, _)| {
        (a.min(*h), b.max(*h))
    });
    let worst_follow = yaw
        .iter()
        .filter(|(t, _, _)| *t > 1.0)
        .map(|(_, h, n)| (h - n).abs())
        .fold(0.0, f64::max);
    let mut references: Vec<DQuat> = Vec::new();
    for frame in &run.frames {
        let layer = &frame["layers"][0];
        let m = &layer["headset_from_layer"];
        let at = |i: usize, j: usize| m[i][j].as_f64().expect("matrix");
        let quad = DMat3::from_cols(
            [at(0, 0), at(1, 0), at(2, 0)].into(),
            [at(0, 1), at(1, 1), at(2, 1)].into(),
            [at(0, 2), at(1, 2), at(2, 2)].into(),
        );
        let deg = |v: &serde_json::Value| v.as_f64().expect("angle").to_radians();
        let (p, n) = (&layer["pose_deg"], &layer["neck_pose_deg"]);
        let (tilt, version, vergence) = (
            deg(&p["tilt_deg"]),
            deg(&p["version_deg"]),
            deg(&p["vergence_deg"]),
        );
        let axial_left = -version - vergence / 2.0;
        let neck = DQuat::from_rotation_x(deg(&n[0]))
            * DQuat::from_rotation_z(deg(&n[1]))
            * DQuat::from_rotation_y(deg(&n[2]));
        let camera = neck * DQuat::from_rotation_x(tilt) * DQuat::from_rotation_y(axial_left);
        references.push(DQuat::from_mat3(&quad) * camera.inverse());
    }
    let first = references[0];
    let drift_deg = references
        .iter()
        .map(|r| r.angle_between(first).to_degrees())
        .fold(0.0, f64::max);
    eprintln!(
        "head yaw {lo:.2}..{hi:.2} deg; neck within {worst_follow:.3} deg of the head after 1 s; \
         {} frames, the quads' reference orientation within {drift_deg:.5} deg",
        references.len()
    );
    assert!(
        hi - lo > 2.0,
        "the simulated HMD's head hardly moved: {lo}..{hi}"
    );
    assert!(worst_follow < 1.0, "{worst_follow} deg behind the head");
    assert!(references.len() > 100, "{} frames", references.len());
    assert!(drift_deg < 0.01, "{drift_deg} deg");
    assert!(
        run.frames.iter().all(|f| f["head"].is_object()),
        "the head in every frame"
    );
}

/// The head a frame log's `head`-like field says, as a rotation.
fn head_of(v: &serde_json::Value) -> Option<glam::DQuat> {
    let angle = |k: &str| v.get(k).and_then(serde_json::Value::as_f64);
    Some(
        gazexr_core::HeadAngles {
            yaw_deg: angle("yaw_deg")?,
            pitch_deg: angle("pitch_deg")?,
            roll_deg: angle("roll_deg")?,
        }
        .rotation(),
    )
}

/// #25 on the real OpenXR path: the layer dates each gaze sample 0.2 s
/// before the frame's display time while Monado's simulated HMD wobbles.
/// The head gazexr puts the sample in with is the runtime's at the
/// sample's time, checked against the frame log's own heads (located at
/// each display time) interpolated to it; the head at display time,
/// which gazexr used before, is off by the wobble's speed × 0.2 s.
#[test]
fn an_old_gaze_sample_is_placed_with_the_head_the_runtime_had_then() {
    let Some(dir) = prepare("eye-sample-head") else {
        return;
    };
    const LAG_S: f64 = 0.2;
    let script = format!("ipd 0.064\nlag {LAG_S}\n0 0 0 inf 1 1\n");
    let run = run_with_tracker(
        dir.path(),
        "ext",
        &script,
        r#"{"display": {"space": "local"}}"#,
    );
    let heads: Vec<(f64, glam::DQuat)> = run
        .frames
        .iter()
        .filter_map(|f| Some((f["display_time_s"].as_f64()?, head_of(&f["head"])?)))
        .collect();
    // The runtime's head at `t`, between the two located display times around it.
    let truth = |t: f64| {
        let i = heads.partition_point(|(s, _)| *s <= t);
        let ((t0, q0), (t1, q1)) = (*heads.get(i.checked_sub(1)?)?, *heads.get(i)?);
        Some(q0.slerp(q1, (t - t0) / (t1 - t0)))
    };
    let (mut compared, mut at_sample_deg, mut at_display_deg) = (0, 0.0f64, 0.0f64);
    let mut sample_heads = Vec::new();
    for f in &run.frames {
        let (Some(sampled), Some(display)) = (
            f["gaze_sample_time_s"].as_f64(),
            f["display_time_s"].as_f64(),
        ) else {
            continue;
        };
        assert!(
            (display - sampled - LAG_S).abs() < 1e-6,
            "{display} {sampled}"
        );
        let at_sample = head_of(&f["head_at_sample"]).expect("the head at the sample");
        sample_heads.push(at_sample);
        let (Some(true_head), Some(now)) = (truth(sampled), head_of(&f["head"])) else {
            continue;
        };
        compared += 1;
        at_sample_deg = at_sample_deg.max(at_sample.angle_between(true_head).to_degrees());
        at_display_deg = at_display_deg.max(now.angle_between(true_head).to_degrees());
    }
    eprintln!(
        "{compared} frames: the head at the sample within {at_sample_deg:.5} deg of the runtime's \
         then; the display time's head {at_display_deg:.4} deg off"
    );
    assert!(compared > 200, "{compared} frames compared");
    assert!(at_sample_deg < 0.1, "{at_sample_deg} deg");
    assert!(
        at_display_deg > 0.2,
        "the head hardly moved in 0.2 s: {at_display_deg} deg"
    );
    // Every tick with a gaze sample put it in with one of those heads; a
    // sample older than the hold-over (0.25 s: a frame came late) moves
    // nothing and is put in with the head now.
    let young = |r: &&TraceRecord| {
        r.tracker
            .as_ref()
            .and_then(|t| t.age_s.left)
            .is_some_and(|a| a <= 0.25)
    };
    let ticks: Vec<glam::DQuat> = run
        .trace
        .iter()
        .filter(|r| r.gaze.left.is_some())
        .filter(young)
        .filter_map(|r| r.head_at_sample.map(|h| h.rotation()))
        .collect();
    assert!(ticks.len() > 500, "{} ticks with gaze", ticks.len());
    let unmatched = ticks
        .iter()
        .filter(|q| {
            !sample_heads
                .iter()
                .any(|s| s.angle_between(**q).to_degrees() < 1e-3)
        })
        .count();
    assert!(
        unmatched == 0,
        "{unmatched} of {} ticks used another head",
        ticks.len()
    );
}

/// #22 through `gazexr headset`'s real OpenXR path: the layer plays
/// `XR_FB_face_tracking2` weights (a smile from 1 s, the jaw dropped too
/// from 2 s, the upper lids raised from 3 s, the eyes closed from 4 s to
/// 4.6 s, neutral from 5.5 s) while the headset drives the fake head with
/// the controller here: YARP's `yarp rpcserver`, standing in for the iCub
/// emotion interface, hears the right `set` commands in order, and the
/// fake face board's eyelid closes over the blink.
#[test]
fn the_operator_s_face_reaches_the_robot_through_the_headset() {
    let Some(dir) = prepare("eye-face") else {
        return;
    };
    let Some(()) = require("eye-face", yarp::ready()) else {
        return;
    };
    yarp::reset_head_modes();
    let port = "/gazexr-test/face-headset/emotions:i";
    let emotions = yarp::rpc_recorder(port, 60);
    std::thread::sleep(Duration::from_millis(1500));
    let run = run_with_tracker_and(
        dir.path(),
        "fb",
        FACE_SCRIPT,
        &face_robot_config(&face_driven(port)),
        &["--robot", "yarp", "--controller", "here"],
    );
    let heard = yarp::sets_heard(emotions);
    check_face_run(&heard, &run.trace, &run.stderr);
}

/// The same through the long-link split: the headset with the controller
/// remote sends the face in its gaze messages; `gazexr robot` drives the
/// eyelid and the expressions.
#[test]
fn the_operator_s_face_reaches_the_robot_through_gazexr_robot() {
    let Some(dir) = prepare("eye-face-remote") else {
        return;
    };
    let Some(()) = require("eye-face-remote", yarp::ready()) else {
        return;
    };
    yarp::reset_head_modes();
    let port = "/gazexr-test/face-remote/emotions:i";
    let emotions = yarp::rpc_recorder(port, 60);
    let robot_config = dir.path().join("robot-face.json");
    std::fs::write(&robot_config, face_robot_config(&face_driven(port))).expect("config");
    let (robot_trace, robot_log) = (dir.path().join("robot.jsonl"), dir.path().join("robot.txt"));
    let mut robot = Command::new(env!("CARGO_BIN_EXE_gazexr"))
        .args(["robot", "--quiet", "--exit-after-s", "200", "--config"])
        .arg(&robot_config)
        .arg("--trace")
        .arg(&robot_trace)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&robot_log).expect("robot log"))
        .spawn()
        .expect("gazexr robot");
    std::thread::sleep(Duration::from_millis(1500));
    let run = run_with_tracker_and(
        dir.path(),
        "fb",
        FACE_SCRIPT,
        &face_robot_config(r#"{"eyelids": "none"}"#),
        &["--robot", "yarp", "--controller", "remote"],
    );
    yarp::interrupt(&robot);
    let status = robot.wait().expect("gazexr robot");
    let robot_stderr = std::fs::read_to_string(&robot_log).unwrap_or_default();
    assert!(status.success(), "gazexr robot: {status}\n{robot_stderr}");
    let heard = yarp::sets_heard(emotions);
    let records = read_trace(std::io::BufReader::new(
        std::fs::File::open(&robot_trace).expect("robot trace"),
    ))
    .expect("robot trace");
    assert!(
        run.trace.iter().all(|r| r.face.is_none()),
        "the viewer drove a face"
    );
    check_face_run(&heard, &records, &robot_stderr);
}

/// #22 with HTC's trackers through `gazexr headset`'s real OpenXR path: the
/// layer plays `XR_HTC_eye_tracker` (the gaze, and the openness that makes
/// the blink) and `XR_HTC_facial_tracking`'s eye and lip weights, the face
/// of [`FACE_SCRIPT`] (a smile from 1 s, the jaw open too from 2 s, the
/// eyes wide with the mouth at rest from 3 s, closed from 4 s to 4.6 s,
/// neutral from 5.5 s). The interface hears the same commands in the same
/// order as from FB's weights, each change about when the script made it.
#[test]
fn the_operator_s_htc_face_reaches_the_robot_through_the_headset() {
    let Some(dir) = prepare("eye-face-htc") else {
        return;
    };
    let Some(()) = require("eye-face-htc", yarp::ready()) else {
        return;
    };
    yarp::reset_head_modes();
    let port = "/gazexr-test/htc-face/emotions:i";
    let emotions = yarp::rpc_recorder(port, 60);
    std::thread::sleep(Duration::from_millis(1500));
    let run = run_with_tracker_and(
        dir.path(),
        "htc",
        HTC_FACE_SCRIPT,
        &face_robot_config_at(&face_driven(port), "/gazexr-test/htc-face"),
        &["--robot", "yarp", "--controller", "here"],
    );
    let heard = yarp::sets_heard(emotions);
    assert!(
        run.stderr
            .contains("XR_HTC_facial_tracking in use: eye and lip expressions"),
        "{}",
        run.stderr
    );
    check_face_run(&heard, &run.trace, &run.stderr);
    check_face_timing(&run.trace);
}

/// [`FACE_SCRIPT`]'s face in HTC's weights (`XrLipExpressionHTC`:
/// MOUTH_RAISER_LEFT/RIGHT 13/12, JAW_OPEN 3; `XrEyeExpressionHTC`:
/// LEFT_WIDE/RIGHT_WIDE 1/3); the blink is the eye tracker's openness (the
/// layer's blink weights follow it).
const HTC_FACE_SCRIPT: &str = "ipd 0.064\n0 0 0 inf 1 1\n4.0 0 0 inf 0 0\n4.6 0 0 inf 1 1\n\
                  htc-lip 1.0 13 0.6 12 0.6\nhtc-lip 2.0 13 0.6 12 0.6 3 0.5\n\
                  htc-eye 3.0 1 0.5 3 0.5\nhtc-lip 3.0\nhtc-eye 5.5\n";

/// The first tick (control clock) from which the trace's expression
/// (`[leb, reb, mou]`) has `code` at `part`, after `after_s`.
fn first_showing(trace: &[TraceRecord], part: usize, code: &str, after_s: f64) -> Option<f64> {
    trace
        .iter()
        .filter(|r| r.t_s > after_s)
        .find(|r| {
            r.face
                .as_ref()
                .and_then(|f| f.expression.as_ref())
                .is_some_and(|e| e[part] == code)
        })
        .map(|r| r.t_s)
}

/// Each change of [`FACE_SCRIPT`]'s face shows about when the script made
/// it, timed from the blink's first closed tick (script 4.0 s: the two
/// clocks start apart) within a few frames.
fn check_face_timing(trace: &[TraceRecord]) {
    let blink_s = trace
        .iter()
        .find(|r| r.face.as_ref().and_then(|f| f.operator_closed) == Some(1.0))
        .map(|r| r.t_s)
        .expect("a closed tick");
    let (leb, mou) = (0, 2);
    let smile = first_showing(trace, mou, "hap", 0.0).expect("a smile");
    let open = first_showing(trace, mou, "sur", smile).expect("an open mouth");
    let wide = first_showing(trace, leb, "sur", open).expect("wide eyes");
    let rest = first_showing(trace, leb, "neu", wide).expect("the brows at rest");
    let from_blink = [smile, open, wide, rest].map(|t| t - blink_s);
    eprintln!(
        "from the blink (control clock {blink_s:.2} s): smile {:+.2} s, jaw {:+.2} s, \
         wide {:+.2} s, neutral {:+.2} s",
        from_blink[0], from_blink[1], from_blink[2], from_blink[3]
    );
    // Script times less the blink's 4.0 s; Monado's 20 Hz frames, late ones
    // on a loaded machine, set the margin.
    for (got, want) in from_blink.into_iter().zip([-3.0, -2.0, -1.0, 1.5]) {
        assert!((got - want).abs() < 0.35, "{from_blink:?}");
    }
}

/// The layer's operator for the face tests (`XrFaceExpression2FB`:
/// LIP_CORNER_PULLER_L/R 32/33, JAW_DROP 24, UPPER_LID_RAISER_L/R 59/60).
const FACE_SCRIPT: &str = "ipd 0.064\n0 0 0 inf 1 1\n4.0 0 0 inf 0 0\n4.6 0 0 inf 1 1\n\
                  face 1.0 32 0.6 33 0.6\nface 2.0 32 0.6 33 0.6 24 0.5\n\
                  face 3.0 59 0.5 60 0.5\nface 5.5\n";

/// The face driven: the fake board's eyelid, the expressions to a recorder
/// at `emotions_port` (a port of the test's own: a recorder killed by an
/// earlier test leaves no stale name behind). A 2 s timeout: a frame loop
/// slowed by the machine's load must not reset the expressions mid-script.
fn face_driven(emotions_port: &str) -> String {
    format!(
        r#"{{"eyelids": "board", "expressions": "icub", "emotions_port": "{emotions_port}",
            "timeout_s": 2.0}}"#
    )
}

/// The fake head on YARP, its cameras, and `face`.
fn face_robot_config(face: &str) -> String {
    face_robot_config_at(face, "/gazexr")
}

/// [`face_robot_config`] with gazexr's own ports under `local_prefix`.
fn face_robot_config_at(face: &str, local_prefix: &str) -> String {
    let (host, port) = yarp::name_server_address();
    format!(
        r#"{{"robot": {{"kind": "yarp", "home_deg": null, "local_prefix": "{local_prefix}",
                       "name_server": {{"host": "{host}", "port": {port}}}}},
            "neck": {{"enabled": false}},
            "cameras": {{"left": {{"width_px": 320, "height_px": 240, "fx_px": 227.0, "fy_px": 227.0}},
                        "right": {{"width_px": 160, "height_px": 120, "fx_px": 113.5, "fy_px": 113.5}}}},
            "face": {face}}}"#
    )
}

/// What [`FACE_SCRIPT`] must do to the robot: the interface's commands in
/// order, the eyelid closing within its margin over the blink.
fn check_face_run(heard: &[String], trace: &[TraceRecord], log: &str) {
    let face = |r: &TraceRecord| r.face.clone();
    let closed = trace
        .iter()
        .filter_map(|r| Some((r.t_s, face(r)?)))
        .filter(|(_, f)| f.operator_closed == Some(1.0))
        .map(|(t, _)| t)
        .collect::<Vec<_>>();
    let peak = trace
        .iter()
        .filter_map(|r| face(r)?.eyelid_encoder_deg)
        .fold(0.0f64, f64::max);
    let smiled = trace
        .iter()
        .find(|r| face(r).is_some_and(|f| f.expression.as_ref().is_some_and(|e| e[2] == "hap")))
        .map(|r| r.t_s);
    eprintln!(
        "the interface heard {heard:?}; eyes closed {} ticks from {:?} s; the eyelid peaked at \
         {peak:.1} deg; the mouth happy from {smiled:?} s",
        closed.len(),
        closed.first()
    );
    assert_eq!(
        heard,
        [
            "leb neu", "reb neu", "mou neu", // at connection
            "mou hap", // smile
            "mou sur", // jaw dropped
            "leb sur", "reb sur", "mou neu", // upper lids raised, the smile gone
            "leb neu", "reb neu", // neutral
        ],
        "{log}"
    );
    assert!(closed.len() > 30, "{} closed ticks", closed.len());
    assert!(peak > 30.0 && peak <= 81.5, "{peak}");
}
