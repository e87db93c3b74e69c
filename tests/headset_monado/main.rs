//! `gazexr headset` against a real OpenXR runtime: Monado 25 (Debian trixie,
//! null compositor, simulated HMD) in the root that `.ci/monado.sh setup`
//! builds. The host-built binary runs inside that root with the OpenXR core
//! validation and API dump layers; the runtime's side of every `xrEndFrame`
//! is read back from the dump and checked against docs/design.md §2, computed here
//! independently from the joint angles that gazexr's frame log says each
//! quad was posed from.
//!
//! Needs root (chroot, mounts). Without the root: fails under CI (env `CI`),
//! else prints why it skips.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use gazexr::trace::{read_trace, TraceRecord};
use gazexr_test_support::{require, temp_dir, yarp};
use serde_json::Value;
use tempfile::TempDir;

mod avatar;
mod avatar_yarp;
mod eye_tracker;
mod slow_sink;

const FRAMES: u64 = 260;

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(".ci/monado.sh")
}

fn monado(args: &[&str]) -> std::process::Output {
    monado_with(args, &[])
}

/// [`monado`] with more environment (`GAZEXR_MONADO_CONTROLLERS` for a start).
fn monado_with(args: &[&str], env: &[(&str, &str)]) -> std::process::Output {
    Command::new("bash")
        .arg(script())
        .args(args)
        .envs(env.iter().copied())
        .output()
        .unwrap_or_else(|e| panic!("cannot run .ci/monado.sh {args:?}: {e}"))
}

/// The root's path when it is set up and usable here; else why not.
fn root_ready() -> Result<PathBuf, String> {
    let out = monado(&["root"]);
    let root = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim());
    if !root.join(".gazexr-root-ready").is_file() {
        return Err(format!(
            "no Monado root at {} (run `sudo bash .ci/monado.sh setup`)",
            root.display()
        ));
    }
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc_geteuid() } != 0 {
        return Err("the Monado test needs root (chroot and mounts)".into());
    }
    Ok(root)
}

extern "C" {
    #[link_name = "geteuid"]
    fn libc_geteuid() -> u32;
    #[link_name = "kill"]
    fn libc_kill(pid: i32, signal: i32) -> i32;
}

const SIGINT: i32 = 2;

/// What happens to a run once it has logged some frames.
enum Interrupt {
    /// monado-service is killed and started again.
    RestartRuntime,
    /// gazexr gets Ctrl-C (SIGINT).
    CtrlC,
    /// A check that runs while gazexr goes on.
    Probe(Box<dyn FnOnce()>),
}

/// The first process below `pid` whose name is `name` (from /proc).
fn descendant_named(pid: u32, name: &str) -> Option<u32> {
    let children = std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children")).ok()?;
    for child in children
        .split_whitespace()
        .filter_map(|c| c.parse::<u32>().ok())
    {
        let comm = std::fs::read_to_string(format!("/proc/{child}/comm")).unwrap_or_default();
        if comm.trim() == name {
            return Some(child);
        }
        if let Some(found) = descendant_named(child, name) {
            return Some(found);
        }
    }
    None
}

// ---------------------------------------------------------------------------
// docs/design.md §2, written out here on its own (no gazexr code).

type M3 = [[f64; 3]; 3];

fn mul(a: &M3, b: &M3) -> M3 {
    let mut m = [[0.0; 3]; 3];
    for (r, row) in m.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[r][k] * b[k][c]).sum();
        }
    }
    m
}

fn apply(a: &M3, v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|r| a[r][0] * v[0] + a[r][1] * v[1] + a[r][2] * v[2])
}

fn rot_x(a: f64) -> M3 {
    let (s, c) = a.sin_cos();
    [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
}

fn rot_y(a: f64) -> M3 {
    let (s, c) = a.sin_cos();
    [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
}

/// A unit quaternion (x, y, z, w) as a rotation matrix.
fn quat_matrix([x, y, z, w]: [f64; 4]) -> M3 {
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - z * w),
            2.0 * (x * z + y * w),
        ],
        [
            2.0 * (x * y + z * w),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - x * w),
        ],
        [
            2.0 * (x * z - y * w),
            2.0 * (y * z + x * w),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

struct Camera {
    w: f64,
    h: f64,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
}

struct Rig {
    depth_m: f64,
    icd_m: f64,
    cameras: [Camera; 2],
}

fn rig_from_defaults() -> Rig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/icub3.json");
    let text = std::fs::read_to_string(&path).expect("assets/icub3.json");
    let v: Value = serde_json::from_str(&text).expect("icub3.json is JSON");
    let cam = |eye: &str| {
        let c = &v["cameras"][eye];
        let w = c["width_px"].as_f64().expect("width_px");
        let h = c["height_px"].as_f64().expect("height_px");
        Camera {
            w,
            h,
            fx: c["fx_px"].as_f64().expect("fx_px"),
            fy: c["fy_px"].as_f64().expect("fy_px"),
            cx: c["cx_px"].as_f64().unwrap_or(w / 2.0),
            cy: c["cy_px"].as_f64().unwrap_or(h / 2.0),
        }
    };
    Rig {
        depth_m: v["display"]["quad_depth_m"].as_f64().expect("quad_depth_m"),
        icd_m: v["display"]["inter_camera_distance_m"]
            .as_f64()
            .expect("inter_camera_distance_m"),
        cameras: [cam("left"), cam("right")],
    }
}

/// Eq. 1 inverse, eq. 2 and the centre offset: the quad layer's rotation,
/// centre and size for eye `e` (0 left, 1 right).
fn expected_quad(
    rig: &Rig,
    e: usize,
    tilt_deg: f64,
    version_deg: f64,
    vergence_deg: f64,
) -> (M3, [f64; 3], [f64; 2]) {
    let axial_deg = if e == 0 {
        -version_deg - vergence_deg / 2.0
    } else {
        -version_deg + vergence_deg / 2.0
    };
    let r = mul(
        &rot_x(tilt_deg.to_radians()),
        &rot_y(axial_deg.to_radians()),
    );
    let c = &rig.cameras[e];
    let pz = rig.depth_m;
    let side = if e == 0 { -1.0 } else { 1.0 };
    let p = [side * rig.icd_m / 2.0, 0.0, 0.0];
    let centre_in_eye = [
        (c.w / 2.0 - c.cx) * pz.abs() / c.fx,
        (c.cy - c.h / 2.0) * pz.abs() / c.fy,
        pz,
    ];
    let offset = apply(&r, centre_in_eye);
    let t = [p[0] + offset[0], p[1] + offset[1], p[2] + offset[2]];
    (r, t, [c.w * pz.abs() / c.fx, c.h * pz.abs() / c.fy])
}

// ---------------------------------------------------------------------------
// The API dump: every xrEndFrame's parameters.

#[derive(Debug, Default, Clone)]
struct DumpFrame {
    display_time_ns: i64,
    layer_count: u64,
    /// `layers[i]` → field path (after `->`) → value.
    layers: BTreeMap<usize, BTreeMap<String, String>>,
}

impl DumpFrame {
    fn field(&self, layer: usize, name: &str) -> &str {
        self.layers
            .get(&layer)
            .and_then(|l| l.get(name))
            .map(String::as_str)
            .unwrap_or_else(|| panic!("dump: layers[{layer}] has no {name}: {self:?}"))
    }

    fn float(&self, layer: usize, name: &str) -> f64 {
        let v = self.field(layer, name);
        v.parse()
            .unwrap_or_else(|_| panic!("dump: layers[{layer}]->{name} = {v:?} is no number"))
    }
}

/// The dump's calls, as (function, lines) in order.
fn dump_calls(text: &str) -> Vec<(String, Vec<&str>)> {
    let mut calls: Vec<(String, Vec<&str>)> = Vec::new();
    for line in text.lines() {
        if let Some(name) = line.strip_prefix("XrResult ") {
            calls.push((name.trim().to_owned(), Vec::new()));
        } else if let Some((_, lines)) = calls.last_mut() {
            lines.push(line.trim());
        }
    }
    calls
}

fn value_of(line: &str) -> Option<(&str, &str)> {
    // "<type> <name> = <value>"
    let (left, value) = line.split_once(" = ")?;
    let name = left.rsplit(' ').next()?;
    Some((name, value.trim()))
}

fn parse_end_frame(lines: &[&str]) -> DumpFrame {
    let mut f = DumpFrame::default();
    for line in lines {
        let Some((name, value)) = value_of(line) else {
            continue;
        };
        if name == "frameEndInfo->displayTime" {
            f.display_time_ns = value.parse().expect("displayTime");
        } else if name == "frameEndInfo->layerCount" {
            f.layer_count =
                u64::from_str_radix(value.trim_start_matches("0x"), 16).expect("layerCount");
        } else if let Some(rest) = name.strip_prefix("frameEndInfo->layers[") {
            let Some((index, field)) = rest.split_once("]->") else {
                continue;
            };
            let index: usize = index.parse().expect("layer index");
            f.layers
                .entry(index)
                .or_default()
                .insert(field.to_owned(), value.to_owned());
        }
    }
    f
}

// ---------------------------------------------------------------------------

struct Run {
    stderr: String,
    status: std::process::ExitStatus,
    frames: Vec<Value>,
    trace: Vec<TraceRecord>,
    dump: String,
    validation: String,
}

/// Runs `gazexr headset` in the root with both layers; when `restart_after_frames`
/// is given, kills monado-service once that many frames are logged and starts it again.
fn run_headset(
    dir: &Path,
    scenario: &Path,
    frames_wanted: u64,
    extra_args: &[&str],
    interrupt: Option<(usize, Interrupt)>,
) -> Run {
    let start = monado(&["start"]);
    assert!(
        start.status.success(),
        "monado.sh start: {}",
        String::from_utf8_lossy(&start.stderr)
    );
    let p = |name: &str| dir.join(name).display().to_string();
    let (frames, trace, dump, validation) = (
        p("frames.jsonl"),
        p("trace.jsonl"),
        p("dump.txt"),
        p("validation.txt"),
    );
    let exe = env!("CARGO_BIN_EXE_gazexr");
    // Head-locked quads, the neck off, unless the test brings its config:
    // the quads are then checked against eq. 2 in VIEW, whatever Monado's
    // simulated HMD does (it wobbles).
    let head_locked = p("head-locked.json");
    let mut config_args: Vec<&str> = Vec::new();
    if !extra_args.contains(&"--config") {
        std::fs::write(&head_locked, r#"{"neck": {"enabled": false}}"#).expect("config");
        config_args.extend(["--config", head_locked.as_str()]);
    }
    let mut child = Command::new("bash")
        .arg(script())
        .args(["exec", "--bind", &dir.display().to_string()])
        .args([
            "--env",
            "XR_ENABLE_API_LAYERS=XR_APILAYER_LUNARG_core_validation:XR_APILAYER_LUNARG_api_dump",
        ])
        .args(["--env", "XR_API_DUMP_EXPORT_TYPE=text"])
        .args(["--env", &format!("XR_API_DUMP_FILE_NAME={dump}")])
        .args(["--env", "XR_CORE_VALIDATION_EXPORT_TYPE=text"])
        .args([
            "--env",
            &format!("XR_CORE_VALIDATION_FILE_NAME={validation}"),
        ])
        .args(["--", exe, "headset"])
        .args(["--gaze", &format!("scenario:{}", scenario.display())])
        .args(["--exit-after-frames", &frames_wanted.to_string()])
        .args(["--frame-log", &frames])
        // A test that brings its own trace (a slow pipe) reads it itself.
        .args(match extra_args.contains(&"--trace") {
            true => vec![],
            false => vec!["--trace", trace.as_str()],
        })
        .args(&config_args)
        .args(extra_args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn monado.sh exec gazexr");
    let stderr_pipe = child.stderr.take().expect("stderr");
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut { stderr_pipe }, &mut s).ok();
        s
    });
    if let Some((n, what)) = interrupt {
        let deadline = Instant::now() + Duration::from_secs(120);
        loop {
            let count = std::fs::read_to_string(&frames).map_or(0, |t| t.lines().count());
            if count >= n {
                break;
            }
            if Instant::now() > deadline || child.try_wait().ok().flatten().is_some() {
                child.kill().ok();
                let _ = child.wait();
                let log = reader.join().unwrap_or_default();
                monado(&["stop"]);
                panic!("gazexr logged only {count} frames (wanted {n} before the restart); log:\n{log}");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        match what {
            Interrupt::RestartRuntime => {
                assert!(monado(&["stop"]).status.success(), "monado.sh stop");
                std::thread::sleep(Duration::from_millis(1500));
                let again = monado(&["start"]);
                assert!(
                    again.status.success(),
                    "monado.sh start again: {}",
                    String::from_utf8_lossy(&again.stderr)
                );
            }
            Interrupt::Probe(check) => check(),
            Interrupt::CtrlC => {
                let pid = descendant_named(child.id(), "gazexr").expect("the gazexr process");
                // SAFETY: kill has no memory preconditions; `pid` is our own child's child.
                let sent = unsafe { libc_kill(pid as i32, SIGINT) };
                assert_eq!(sent, 0, "kill -INT {pid}");
            }
        }
    }
    let deadline = Instant::now() + Duration::from_secs(240);
    let status = loop {
        if let Some(status) = child.try_wait().expect("wait for gazexr") {
            break status;
        }
        if Instant::now() > deadline {
            child.kill().ok();
            panic!("gazexr headset did not end within 240 s");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let stderr = reader.join().unwrap_or_default();
    monado(&["stop"]);
    let lines = |path: &str| -> Vec<Value> {
        std::fs::read_to_string(path)
            .unwrap_or_default()
            .lines()
            .map(|l| {
                serde_json::from_str(l).unwrap_or_else(|e| panic!("{path}: bad line {l:?}: {e}"))
            })
            .collect()
    };
    Run {
        status,
        frames: lines(&frames),
        trace: trace_records(Path::new(&trace)),
        dump: std::fs::read_to_string(&dump).unwrap_or_default(),
        validation: std::fs::read_to_string(&validation).unwrap_or_default(),
        stderr,
    }
}

/// The trace at `path`, typed; none when gazexr never wrote one.
fn trace_records(path: &Path) -> Vec<TraceRecord> {
    match std::fs::File::open(path) {
        Ok(file) => read_trace(std::io::BufReader::new(file))
            .unwrap_or_else(|e| panic!("{}: {e}", path.display())),
        Err(_) => Vec::new(),
    }
}

/// Every xrEndFrame in the dump, parsed.
fn end_frames(calls: &[(String, Vec<&str>)]) -> Vec<DumpFrame> {
    calls
        .iter()
        .filter(|(name, _)| name == "xrEndFrame")
        .map(|(_, lines)| parse_end_frame(lines))
        .collect()
}

/// Each logged frame with the xrEndFrame the runtime got for it (same display time).
fn pair_frames<'a>(run: &'a Run, dumped: &'a [DumpFrame]) -> Vec<(&'a Value, &'a DumpFrame)> {
    let mut pairs = Vec::new();
    let mut cursor = 0;
    for record in &run.frames {
        let t_s = record["display_time_s"].as_f64().expect("display_time_s");
        let found = dumped[cursor..].iter().position(|d| {
            d.layer_count > 0 && (d.display_time_ns as f64 * 1e-9 - t_s).abs() < 1e-6
        });
        let Some(offset) = found else {
            panic!(
                "frame {} (display time {t_s} s) is not in the API dump",
                record["frame"]
            );
        };
        pairs.push((record, &dumped[cursor + offset]));
        cursor += offset + 1;
    }
    pairs
}

/// The type of every reference space created (the dump prints handles of
/// outputs only as pointers, so the layers' space is checked by elimination:
/// with only VIEW spaces and no action space created, a layer is in VIEW).
fn reference_space_types(calls: &[(String, Vec<&str>)]) -> Vec<String> {
    calls
        .iter()
        .filter(|(name, _)| name == "xrCreateReferenceSpace")
        .filter_map(|(_, lines)| {
            lines
                .iter()
                .filter_map(|l| value_of(l))
                .find(|(n, _)| *n == "createInfo->referenceSpaceType")
                .map(|(_, v)| v.to_owned())
        })
        .collect()
}

fn check_quads(rig: &Rig, record: &Value, dumped: &DumpFrame) {
    let frame = &record["frame"];
    assert_eq!(dumped.layer_count, 2, "frame {frame}: {dumped:?}");
    for (i, layer) in record["layers"]
        .as_array()
        .expect("layers")
        .iter()
        .enumerate()
    {
        let e = match layer["eye"].as_str() {
            Some("left") => 0,
            Some("right") => 1,
            other => panic!("frame {frame}: layer eye {other:?}"),
        };
        assert_eq!(
            dumped.field(i, "type"),
            "XR_TYPE_COMPOSITION_LAYER_QUAD",
            "frame {frame}"
        );
        // XR_EYE_VISIBILITY_LEFT = 1, RIGHT = 2.
        assert_eq!(
            dumped.field(i, "eyeVisibility"),
            ["1", "2"][e],
            "frame {frame} layer {i}"
        );
        let a = &layer["pose_deg"];
        let (r, t, size) = expected_quad(
            rig,
            e,
            a["tilt_deg"].as_f64().expect("tilt_deg"),
            a["version_deg"].as_f64().expect("version_deg"),
            a["vergence_deg"].as_f64().expect("vergence_deg"),
        );
        let q = ["x", "y", "z", "w"].map(|c| dumped.float(i, &format!("pose.orientation.{c}")));
        let got_r = quat_matrix(q);
        for row in 0..3 {
            for col in 0..3 {
                assert!(
                    (got_r[row][col] - r[row][col]).abs() < 2e-5,
                    "frame {frame} eye {e}: rotation [{row}][{col}] {} vs eq. 2 {}",
                    got_r[row][col],
                    r[row][col]
                );
            }
        }
        let p = ["x", "y", "z"].map(|c| dumped.float(i, &format!("pose.position.{c}")));
        for k in 0..3 {
            assert!(
                (p[k] - t[k]).abs() < 2e-5,
                "frame {frame} eye {e}: position {p:?} vs eq. 2 {t:?}"
            );
        }
        let s = [
            dumped.float(i, "size.width"),
            dumped.float(i, "size.height"),
        ];
        assert!(
            (s[0] - size[0]).abs() < 2e-5 && (s[1] - size[1]).abs() < 2e-5,
            "frame {frame} eye {e}: size {s:?} vs {size:?}"
        );
    }
}

/// One Monado at a time: the tests of this file take turns.
static MONADO: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The root is there (else skip, or fail under CI); a fresh folder with a
/// scenario of two targets far apart (the eyes turn one way, then the other).
/// The folder is bind-mounted into the root (`monado.sh exec --bind`): it
/// stays, with its absolute path, for as long as the returned guard lives.
fn prepare(name: &str) -> Option<(TempDir, PathBuf)> {
    require(name, root_ready())?;
    let dir = temp_dir(name);
    let scenario = dir.path().join("scenario.json");
    std::fs::write(
        &scenario,
        r#"{"duration_s": 60.0, "fixations": [
            {"t_s": 0.0, "azimuth_deg": 12.0, "elevation_deg": 6.0},
            {"t_s": 4.0, "azimuth_deg": -10.0, "elevation_deg": -5.0}]}"#,
    )
    .expect("scenario");
    Some((dir, scenario))
}

fn no_validation_errors(run: &Run) {
    assert!(
        run.validation
            .contains("Core Validation Layer is initialized"),
        "validation layer did not run"
    );
    let errors: Vec<&str> = run
        .validation
        .lines()
        .filter(|l| l.contains("VALID_ERROR"))
        .collect();
    assert!(
        errors.is_empty(),
        "core validation errors:\n{}",
        errors.join("\n")
    );
}

/// A HUD that cannot be built fails the same way on every try: the headset
/// ends with its message and exit 1 instead of retrying it as a lost runtime.
#[test]
fn a_hud_that_cannot_be_built_ends_the_headset_with_its_message() {
    let _turn = MONADO.lock().unwrap_or_else(|e| e.into_inner());
    let Some((dir, scenario)) = prepare("hud-fails-monado") else {
        return;
    };
    let dir = dir.path();
    // A 40x2000 px camera gives a 384x19200 px HUD overlay, over the
    // software device's 16384 px texture limit; the cameras themselves fit.
    let config = dir.join("tall-cameras.json");
    std::fs::write(
        &config,
        r#"{"cameras": {"left": {"width_px": 40, "height_px": 2000},
                        "right": {"width_px": 40, "height_px": 2000}}}"#,
    )
    .expect("config");
    let started = Instant::now();
    let run = run_headset(
        dir,
        &scenario,
        200,
        &[
            "--layers",
            "projection",
            "--hud",
            "--config",
            &config.display().to_string(),
        ],
        None,
    );
    let took_s = started.elapsed().as_secs_f64();
    eprintln!("exit {:?} after {took_s:.1} s", run.status.code());
    assert_eq!(run.status.code(), Some(1), "log:\n{}", run.stderr);
    assert!(
        run.stderr.contains("HUD") && run.stderr.contains("is not allowed"),
        "the message names the HUD and why:\n{}",
        run.stderr
    );
    assert!(
        !run.stderr.contains("retrying"),
        "a deterministic failure was retried:\n{}",
        run.stderr
    );
}

#[test]
fn projection_layer_on_monado() {
    let _turn = MONADO.lock().unwrap_or_else(|e| e.into_inner());
    let Some((dir, scenario)) = prepare("projection-monado") else {
        return;
    };
    let dir = dir.path();
    // No frame limit: Ctrl-C after 40 frames must end the session cleanly, exit code 0.
    // The HUD's layers are drawn into the projection too (their pixels are
    // checked in the preview's test, which draws them with the same code).
    let views_dir = dir.join("views");
    std::fs::create_dir_all(&views_dir).expect("views dir");
    let save = format!("30:{}", views_dir.display());
    let run = run_headset(
        dir,
        &scenario,
        1_000_000,
        &["--layers", "projection", "--hud", "--save-quads", &save],
        Some((40, Interrupt::CtrlC)),
    );
    assert!(
        run.status.success(),
        "exit {:?}; log:\n{}",
        run.status,
        run.stderr
    );
    assert!(
        run.stderr.contains("session state STOPPING"),
        "{}",
        run.stderr
    );
    assert!(
        run.stderr.contains("session state EXITING"),
        "{}",
        run.stderr
    );
    no_validation_errors(&run);
    let calls = dump_calls(&run.dump);
    let dumped = end_frames(&calls);
    let pairs = pair_frames(&run, &dumped);
    assert!(pairs.len() >= 40, "{} frames logged", pairs.len());
    // What each eye saw, read back from the projection's swapchains: the
    // camera's picture and, over it, the HUD's circles.
    for eye in ["left", "right"] {
        let path = views_dir.join(format!("view-{eye}.png"));
        let img = image::open(&path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
            .to_rgba8();
        let near = |p: &image::Rgba<u8>, rgb: [u8; 3]| {
            (0..3).all(|k| (p.0[k] as i32 - rgb[k] as i32).abs() <= 24)
        };
        let release = img
            .pixels()
            .filter(|p| near(p, gazexr_render::hud::pixels::RELEASE_RGB))
            .count();
        let deadzone = img
            .pixels()
            .filter(|p| near(p, gazexr_render::hud::pixels::DEADZONE_RGB))
            .count();
        let colours: std::collections::HashSet<[u8; 4]> = img.pixels().map(|p| p.0).collect();
        eprintln!(
            "projection view {eye}: {}x{}, {} colours, release-circle pixels {release}, dead-zone pixels {deadzone}",
            img.width(),
            img.height(),
            colours.len()
        );
        assert!(colours.len() > 100, "{eye}: the camera picture is missing");
        assert!(release > 40, "{eye}: no release circle ({release} pixels)");
        assert!(
            deadzone > 3,
            "{eye}: no dead-zone circle ({deadzone} pixels)"
        );
    }
    for (record, d) in &pairs {
        let frame = &record["frame"];
        assert_eq!(d.layer_count, 1, "frame {frame}: {d:?}");
        assert_eq!(
            d.field(0, "type"),
            "XR_TYPE_COMPOSITION_LAYER_PROJECTION",
            "frame {frame}"
        );
        assert_eq!(d.field(0, "viewCount"), "0x2", "frame {frame}");
        for v in 0..2 {
            let f = |n: &str| d.float(0, &format!("views[{v}].fov.{n}"));
            assert!(
                f("angleLeft") < 0.0
                    && f("angleRight") > 0.0
                    && f("angleDown") < 0.0
                    && f("angleUp") > 0.0,
                "frame {frame} view {v}: fov {:?}",
                ["angleLeft", "angleRight", "angleUp", "angleDown"].map(f)
            );
        }
    }
}

#[test]
fn headset_on_monado() {
    let _turn = MONADO.lock().unwrap_or_else(|e| e.into_inner());
    let Some((dir, scenario)) = prepare("headset-monado") else {
        return;
    };
    let dir = dir.path();
    let rig = rig_from_defaults();

    let quads_dir = dir.join("quads");
    std::fs::create_dir_all(&quads_dir).expect("quads dir");
    let save_quads = format!("100:{}", quads_dir.display());
    let run = run_headset(
        dir,
        &scenario,
        FRAMES,
        &["--save-quads", &save_quads],
        Some((140, Interrupt::RestartRuntime)),
    );
    let log = &run.stderr;
    assert!(
        run.status.success(),
        "gazexr headset exit {:?}; log:\n{log}",
        run.status
    );

    // Session lifecycle as gazexr saw it.
    assert!(
        log.contains("session state FOCUSED"),
        "never FOCUSED:\n{log}"
    );
    assert!(
        log.contains("session state EXITING"),
        "no clean exit:\n{log}"
    );
    // The simulated HMD has no gaze device: said once, and the fallback drives the eyes.
    assert_eq!(log.matches("no OpenXR eye gaze").count(), 1, "{log}");
    assert!(log.contains("supportsEyeGazeInteraction false"), "{log}");
    assert!(
        log.contains("gaze from the fallback source: scenario"),
        "{log}"
    );
    assert!(run.frames.iter().all(|f| f["gaze_source"] == "scenario"));

    // The validation layer ran and found nothing wrong.
    no_validation_errors(&run);

    // Every xrEndFrame the runtime got, and the VIEW spaces the quads must be in.
    let calls = dump_calls(&run.dump);
    let dumped = end_frames(&calls);
    let space_types = reference_space_types(&calls);
    assert!(!space_types.is_empty(), "the dump shows no reference space");
    // XR_REFERENCE_SPACE_TYPE_VIEW = 1 for the views and the head-locked
    // quads, LOCAL = 2 where the head is located (DESIGN §8); nothing else.
    assert!(
        space_types.iter().all(|t| t == "1" || t == "2") && space_types.iter().any(|t| t == "1"),
        "reference spaces: {space_types:?}"
    );
    // No eye gaze action without a tracker (the hands' actions are the avatar's, DESIGN §10).
    assert!(
        !calls
            .iter()
            .any(|(n, lines)| n == "xrCreateAction" && lines.iter().any(|l| l.contains("eye_gaze"))),
        "an eye gaze action was created"
    );
    for d in dumped.iter().filter(|d| d.layer_count > 0) {
        assert_eq!(
            d.layer_count, 2,
            "an xrEndFrame with other than two layers: {d:?}"
        );
        assert_eq!(
            d.field(0, "space"),
            d.field(1, "space"),
            "the two quads in different spaces"
        );
    }

    // >= 100 frames, each paired with its xrEndFrame and posed by eq. 2.
    let pairs = pair_frames(&run, &dumped);
    assert!(
        pairs.len() as u64 >= FRAMES,
        "{} frames logged",
        pairs.len()
    );
    let focused = pairs
        .iter()
        .filter(|(r, _)| r["state"] == "FOCUSED")
        .count();
    assert!(
        focused >= 100,
        "only {focused} frames submitted while FOCUSED"
    );
    for (record, d) in &pairs {
        check_quads(&rig, record, d);
    }

    // The eyes moved with the scenario, and the quads with them.
    let version: Vec<f64> = pairs
        .iter()
        .map(|(r, _)| {
            r["layers"][0]["pose_deg"]["version_deg"]
                .as_f64()
                .expect("version")
        })
        .collect();
    let (lo, hi) = version
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
    assert!(hi - lo > 10.0, "version only spanned {lo:.2}..{hi:.2} deg");
    let x: Vec<f64> = pairs
        .iter()
        .map(|(_, d)| d.float(0, "pose.position.x"))
        .collect();
    let (xlo, xhi) = x
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
    assert!(
        xhi - xlo > 0.1,
        "the left quad's centre only moved {:.3} m",
        xhi - xlo
    );
    let commanded = run
        .trace
        .iter()
        .any(|r| r.gaze.left.is_some() && r.command.is_some_and(|c| c.version_deg_s.abs() > 1.0));
    assert!(commanded, "the fallback gaze never drove a version command");

    // The camera images reached the swapchains: read back from them, they show the
    // simulated world (many colours), not a clear colour, and each eye its own camera.
    let read = |eye: &str| {
        let path = quads_dir.join(format!("quad-{eye}.png"));
        image::open(&path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
            .to_rgba8()
    };
    let (left, right) = (read("left"), read("right"));
    assert_eq!(
        left.dimensions(),
        (rig.cameras[0].w as u32, rig.cameras[0].h as u32)
    );
    let colours: std::collections::HashSet<[u8; 4]> = left.pixels().map(|p| p.0).collect();
    assert!(
        colours.len() > 100,
        "the left quad shows only {} colours",
        colours.len()
    );
    assert_ne!(
        left.as_raw(),
        right.as_raw(),
        "both quads show the same image"
    );

    // Killed and restarted mid-run: a second session submitted frames again.
    assert!(log.contains("runtime back"), "no recovery:\n{log}");
    let second: Vec<_> = pairs.iter().filter(|(r, _)| r["session"] == 2).collect();
    assert!(
        second.len() >= 50,
        "only {} frames after the restart",
        second.len()
    );
    assert!(
        second.iter().any(|(r, _)| r["state"] == "FOCUSED"),
        "the second session never reached FOCUSED"
    );

    eprintln!(
        "headset_on_monado: {} frames checked against their xrEndFrame ({} FOCUSED, {} after the restart), \
         version {lo:.1}..{hi:.1} deg, left quad x {xlo:.3}..{xhi:.3} m",
        pairs.len(),
        focused,
        second.len()
    );
}

// ---------------------------------------------------------------------------
// The real robot's two ends: `gazexr robot` next to the (fake, YARP 3.5) head,
// `gazexr headset --robot yarp --controller remote` in the Monado root as the
// operator's viewer, talking over the gaze port.

/// A config for the fake YARP robot (its cameras are 320x240 and 160x120,
/// with the same field of view) and a scenario looking up and to the left.
fn yarp_files(dir: &Path) -> (PathBuf, PathBuf) {
    yarp_files_with(dir, "", "")
}

/// [`yarp_files`] with `robot_extra` in the config's `robot` section and
/// `extra` after its sections (each `, "name": value`).
fn yarp_files_with(dir: &Path, robot_extra: &str, extra: &str) -> (PathBuf, PathBuf) {
    let (host, port) = yarp::name_server_address();
    let config = dir.join("robot.json");
    std::fs::write(
        &config,
        format!(
            r#"{{"robot": {{"kind": "yarp", "home_deg": null, "name_server": {{"host": "{host}", "port": {port}}}{robot_extra}}},
                "neck": {{"enabled": false}},
                "cameras": {{"left": {{"width_px": 320, "height_px": 240, "fx_px": 227.0, "fy_px": 227.0}},
                            "right": {{"width_px": 160, "height_px": 120, "fx_px": 113.5, "fy_px": 113.5}}}}{extra}}}"#
        ),
    )
    .expect("config");
    let scenario = dir.join("up-left.json");
    std::fs::write(
        &scenario,
        r#"{"duration_s": 60.0, "fixations": [{"t_s": 0.0, "azimuth_deg": 10.0, "elevation_deg": 6.0}]}"#,
    )
    .expect("scenario");
    (config, scenario)
}

/// Monado and the YARP network are up (else skip, or fail under CI): a
/// fresh folder, the config and scenario of [`yarp_files`], the head at rest.
fn prepare_yarp(name: &str) -> Option<(TempDir, PathBuf, PathBuf)> {
    require(name, yarp::ready())?;
    let (dir, _) = prepare(name)?;
    yarp::reset_head_modes();
    let (config, scenario) = yarp_files(dir.path());
    Some((dir, config, scenario))
}

#[test]
fn headset_alone_on_yarp_moves_the_eyes_itself_and_leaves_them_as_found() {
    use yarp::{assert_eye_modes, yarp_encoders};
    let _turn = MONADO.lock().unwrap_or_else(|e| e.into_inner());
    let Some((dir, config, scenario)) = prepare_yarp("headset-yarp-alone") else {
        return;
    };
    let dir = dir.path();
    let config_arg = config.display().to_string();
    let run = run_headset(
        dir,
        &scenario,
        FRAMES,
        &["--config", &config_arg, "--robot", "yarp"],
        Some((
            60,
            Interrupt::Probe(Box::new(no_second_controller_beside_a_commanding_viewer)),
        )),
    );
    assert!(
        run.status.success(),
        "gazexr headset exit {:?}; log:\n{}",
        run.status,
        run.stderr
    );
    let encoders = yarp_encoders();
    assert_eye_modes("pos", "mode put back at the end");
    assert!(
        encoders[3] > 2.0 && encoders[4] < -2.0,
        "the eyes did not turn up-left: {encoders:?}\n{}",
        run.stderr
    );
    let moving = run
        .trace
        .iter()
        .filter(|r| r.command.is_some_and(|c| c.tilt_deg_s > 0.5))
        .count();
    assert!(moving > 20, "only {moving} ticks commanded the tilt up");
    eprintln!(
        "headset_alone_on_yarp: eyes ended at tilt {:.2}, version {:.2} deg after {} frames",
        encoders[3],
        encoders[4],
        run.frames.len()
    );
}

/// While a viewer drives the eyes itself, neither a `gazexr robot` nor a
/// second such viewer starts. (Outside the Monado root: both refuse before
/// they look for a runtime. The test's config names the name server.)
fn no_second_controller_beside_a_commanding_viewer() {
    let dir = temp_dir("second");
    let (config, _) = yarp_files(dir.path());
    let run = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_gazexr"))
            .args(args)
            .arg("--config")
            .arg(&config)
            .stdin(Stdio::null())
            .output()
            .expect("spawn gazexr");
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let (code, stderr) = run(&["robot", "--exit-after-s", "5"]);
    assert_eq!(code, Some(1), "gazexr robot beside the viewer: {stderr}");
    assert!(
        stderr.contains("a viewer already drives this robot's eyes"),
        "{stderr}"
    );
    let (code, stderr) = run(&["headset", "--robot", "yarp", "--controller", "here"]);
    assert_eq!(code, Some(1), "a second commanding headset: {stderr}");
    assert!(
        stderr.contains("another viewer already drives this robot's eyes"),
        "{stderr}"
    );
    eprintln!("beside the commanding headset: gazexr robot and a second headset both refused");
    // The headset's RPC port on the real robot: its cameras show, its
    // values are the config's, and without robot.home_deg it will not home.
    let rpc = "/gazexr/viewer/rpc:i";
    assert_eq!(yarp::yarp_rpc(rpc, "isLeftEyeActive"), "[ok]");
    let z: f64 = yarp::yarp_rpc(rpc, "getEyesZPosition")
        .parse()
        .expect("a number");
    assert!((z + 0.8).abs() < 1e-12, "{z}");
    let home = yarp::yarp_rpc(rpc, "home");
    assert!(
        home.starts_with("[fail]") && home.contains("robot.home_deg"),
        "{home}"
    );
}

/// `gazexr robot` (with `robot_args`) beside the fake head and `gazexr
/// headset --robot yarp --controller remote` in the Monado root, both on
/// `config`, the headset saving its quads at frame 150; both must exit
/// cleanly (the robot on Ctrl-C). The headset's run, the quads' folder and
/// the robot's stderr.
fn headset_through_gazexr_robot(
    dir: &Path,
    config: &Path,
    scenario: &Path,
    robot_args: &[&str],
) -> (Run, PathBuf, String) {
    let robot_log = dir.join("robot.txt");
    let mut robot = Command::new(env!("CARGO_BIN_EXE_gazexr"))
        .args(["robot", "--exit-after-s", "200", "--config"])
        .arg(config)
        .args(robot_args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&robot_log).expect("robot log"))
        .spawn()
        .expect("gazexr robot");
    let quads_dir = dir.join("quads");
    std::fs::create_dir_all(&quads_dir).expect("quads dir");
    let save_quads = format!("150:{}", quads_dir.display());
    let config_arg = config.display().to_string();
    let run = run_headset(
        dir,
        scenario,
        FRAMES,
        &[
            "--config",
            &config_arg,
            "--robot",
            "yarp",
            "--controller",
            "remote",
            "--save-quads",
            &save_quads,
        ],
        None,
    );
    // Ctrl-C ends the controller: zero velocities, modes put back.
    yarp::interrupt(&robot);
    let robot_status = robot.wait().expect("wait for gazexr robot");
    let robot_stderr = std::fs::read_to_string(&robot_log).unwrap_or_default();
    assert!(
        run.status.success(),
        "gazexr headset exit {:?}; log:\n{}",
        run.status,
        run.stderr
    );
    assert!(
        robot_status.success(),
        "gazexr robot: {robot_status}\n{robot_stderr}"
    );
    (run, quads_dir, robot_stderr)
}

/// The quad image `--save-quads` wrote for `eye`, which must be `size`.
fn read_quad(quads_dir: &Path, eye: &str, size: (u32, u32)) -> image::RgbaImage {
    let path = quads_dir.join(format!("quad-{eye}.png"));
    let img = image::open(&path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .to_rgba8();
    assert_eq!(img.dimensions(), size, "{eye}");
    img
}

#[test]
fn headset_on_yarp_shows_the_robots_images_and_moves_its_eyes_through_gazexr_robot() {
    use yarp::{assert_eye_modes, grid_rg, yarp_encoders};
    let _turn = MONADO.lock().unwrap_or_else(|e| e.into_inner());
    let Some((dir, config, scenario)) = prepare_yarp("headset-yarp") else {
        return;
    };
    let dir = dir.path();
    let robot_trace = dir.join("robot.jsonl");
    let robot_trace_arg = robot_trace.display().to_string();
    let (run, quads_dir, robot_stderr) = headset_through_gazexr_robot(
        dir,
        &config,
        &scenario,
        &["--quiet", "--trace", &robot_trace_arg],
    );
    assert_eye_modes("pos", "the controller put its mode back");
    let encoders = yarp_encoders();

    // The viewer showed the robot's images: read back from the swapchains, at
    // the cameras' own sizes, with the grabber's pattern.
    for (eye, (w, h)) in [("left", (320, 240)), ("right", (160, 120))] {
        let img = read_quad(&quads_dir, eye, (w, h));
        let mut checked = 0;
        for y in (0..h).step_by(7) {
            let row_blue = (0..w).filter(|&x| img.get_pixel(x, y)[2] > 128).count();
            if row_blue > 0 {
                continue; // the grabber's moving blue row
            }
            for x in (0..w).step_by(11) {
                let p = img.get_pixel(x, y);
                let (r, g) = grid_rg(x, y, w, h);
                assert!(
                    (p[0] as i32 - r as i32).abs() <= 2 && (p[1] as i32 - g as i32).abs() <= 2,
                    "{eye} quad pixel ({x},{y}) = {p:?}, the grabber sent ({r},{g})"
                );
                checked += 1;
            }
        }
        assert!(checked > 100, "{eye}: only {checked} pixels checked");
    }

    // Every quad was posed by eq. 2 from the angles the frame log names; the
    // shown frames came from the robot (a capture time, an age).
    let rig = Rig {
        depth_m: -0.8,
        icd_m: 0.068,
        cameras: [
            Camera {
                w: 320.0,
                h: 240.0,
                fx: 227.0,
                fy: 227.0,
                cx: 160.0,
                cy: 120.0,
            },
            Camera {
                w: 160.0,
                h: 120.0,
                fx: 113.5,
                fy: 113.5,
                cx: 80.0,
                cy: 60.0,
            },
        ],
    };
    let calls = dump_calls(&run.dump);
    let dumped = end_frames(&calls);
    let pairs = pair_frames(&run, &dumped);
    assert!(
        pairs.len() as u64 >= FRAMES,
        "{} frames logged",
        pairs.len()
    );
    for (record, d) in &pairs {
        check_quads(&rig, record, d);
    }
    let with_frames = run
        .frames
        .iter()
        .filter(|f| f["camera_age_s"]["left"].is_number() && f["camera_age_s"]["right"].is_number())
        .count();
    assert!(
        with_frames > 200,
        "only {with_frames} frames showed both cameras"
    );

    // The controller next to the robot took the viewer's gaze and moved the
    // eyes up and to the left, where the scenario's target is.
    let file = std::fs::File::open(&robot_trace).expect("robot trace");
    let records = read_trace(std::io::BufReader::new(file)).expect("robot trace lines");
    let fresh = records
        .iter()
        .filter(|r| {
            r.extra
                .as_ref()
                .is_some_and(|extra| extra["robot"]["gaze"] == "fresh")
        })
        .count();
    assert!(
        fresh > 200,
        "only {fresh} ticks with fresh gaze:\n{robot_stderr}"
    );
    assert!(
        encoders[3] > 2.0 && encoders[4] < -2.0,
        "the eyes did not turn up-left: {encoders:?}\n{robot_stderr}"
    );
    let last_pose = &run.frames.last().expect("frames")["layers"][0]["pose_deg"];
    assert!(
        (last_pose["tilt_deg"].as_f64().unwrap() - encoders[3]).abs() < 1.0,
        "the viewer's quads follow the robot's encoders: {last_pose} vs {encoders:?}"
    );
    eprintln!(
        "headset_on_yarp: {} frames checked, {with_frames} showing both cameras; \
         gazexr robot had fresh gaze on {fresh} of {} ticks; eyes ended at tilt {:.2}, version {:.2} deg",
        pairs.len(),
        records.len(),
        encoders[3],
        encoders[4]
    );
}

/// DESIGN §11 in the headset: `gazexr robot` codes the fake cameras as
/// foveated H.264 and sends them sealed over UDP; `gazexr headset` decodes
/// them, unwarps them on the CPU (its quads take pixels) and shows them.
/// The quads read back from the swapchains are the cameras' sizes and the
/// grabber's pattern within a stated PSNR.
#[test]
fn headset_over_the_video_link_shows_the_robots_images_unwarped() {
    use yarp::grid_rg;
    let _turn = MONADO.lock().unwrap_or_else(|e| e.into_inner());
    let Some((dir, _, scenario)) = prepare_yarp("headset-video") else {
        return;
    };
    let dir = dir.path();
    let key = gazexr_test_support::write_key_file(dir);
    let (config, _) = yarp_files_with(
        dir,
        &format!(r#", "gaze_key_file": "{}""#, key.display()),
        r#", "link": {"video": "h264", "video_port": 10132, "bitrate_bps": 400000}"#,
    );
    let (run, quads_dir, robot_stderr) = headset_through_gazexr_robot(dir, &config, &scenario, &[]);
    assert!(run.stderr.contains("video: H.264 from"), "{}", run.stderr);
    // The quads: the cameras' sizes (unwarped), the grabber's gradient
    // (red across, green down) away from its moving blue row.
    for (eye, (w, h)) in [("left", (320, 240)), ("right", (160, 120))] {
        let img = read_quad(&quads_dir, eye, (w, h));
        let blue_rows: Vec<u32> = (0..h)
            .filter(|&y| (0..w).filter(|&x| img.get_pixel(x, y)[2] > 96).count() > (w / 4) as usize)
            .collect();
        let (mut sum, mut n) = (0.0, 0u64);
        for y in (0..h).filter(|y| blue_rows.iter().all(|b| b.abs_diff(*y) > 4)) {
            for x in 0..w {
                let p = img.get_pixel(x, y);
                let (r, g) = grid_rg(x, y, w, h);
                for (got, want) in [(p[0], r), (p[1], g)] {
                    let d = f64::from(got) - f64::from(want);
                    sum += d * d;
                    n += 1;
                }
            }
        }
        assert!(n > u64::from(w * h), "{eye}: only {n} values compared");
        let psnr_db = 10.0 * (255.0f64.powi(2) / (sum / n as f64).max(1e-9)).log10();
        eprintln!("headset over the video link: the {eye} quad {psnr_db:.1} dB against the grabber's pattern");
        // 42.1 and 41.4 dB seen (at 400 kbit/s per camera).
        assert!(psnr_db > 36.0, "{eye} quad: {psnr_db:.1} dB");
    }
    let with_frames = run
        .frames
        .iter()
        .filter(|f| f["camera_age_s"]["left"].is_number() && f["camera_age_s"]["right"].is_number())
        .count();
    assert!(
        with_frames > 200,
        "only {with_frames} frames showed both cameras\n{}",
        run.stderr
    );
    let shown: u64 = robot_stderr
        .lines()
        .filter_map(|l| l.split("viewer showed ").nth(1))
        .filter_map(|rest| {
            rest.split(|c: char| !c.is_ascii_digit())
                .next()?
                .parse()
                .ok()
        })
        .max()
        .unwrap_or(0);
    assert!(shown > 100, "the viewer showed {shown}\n{robot_stderr}");
    eprintln!(
        "headset over the video link: {with_frames} frames showed both cameras; the viewer \
         reported {shown} frames shown"
    );
}

/// The (space, baseSpace) handles of every `xrLocateSpace` (the dump shows
/// the answer only as a pointer): without an eye tracker, gazexr's only
/// such call locates VIEW in LOCAL, the operator's head.
fn located_spaces(calls: &[(String, Vec<&str>)]) -> Vec<(String, String)> {
    calls
        .iter()
        .filter(|(name, _)| name == "xrLocateSpace")
        .filter_map(|(_, lines)| {
            let get = |n: &str| {
                lines
                    .iter()
                    .filter_map(|l| value_of(l))
                    .find(|(k, _)| *k == n)
                    .map(|(_, v)| v.to_owned())
            };
            Some((get("space")?, get("baseSpace")?))
        })
        .collect()
}

/// DESIGN §8 on a real runtime, seen from the runtime's side (the API dump
/// layer): Monado's simulated HMD wobbles by itself; with the defaults (the
/// neck follows, quads world-locked) the runtime's head pose drives the
/// simulated neck, and every quad goes out in the LOCAL space the head is
/// located in, turned as §8 says: `R_quad = wRb · bRn · R_e`, one `wRb` for
/// the whole run however the head moved.
#[test]
fn headset_world_locked_quads_follow_design_8_in_the_runtime_s_local_space() {
    use glam::DQuat;
    let _turn = MONADO.lock().unwrap_or_else(|e| e.into_inner());
    let Some((dir, scenario)) = prepare("headset-local") else {
        return;
    };
    let dir = dir.path();
    let defaults = dir.join("defaults.json");
    std::fs::write(&defaults, "{}").expect("config");
    let run = run_headset(
        dir,
        &scenario,
        FRAMES,
        &["--config", defaults.to_str().unwrap()],
        None,
    );
    assert!(run.status.success(), "{}", run.stderr);
    no_validation_errors(&run);
    let calls = dump_calls(&run.dump);
    // One VIEW and one LOCAL space (XR_REFERENCE_SPACE_TYPE_LOCAL = 2):
    // the head is located in the LOCAL one, and the quads go out in it.
    let mut types = reference_space_types(&calls);
    types.sort();
    assert_eq!(types, ["1", "2"], "reference spaces");
    let located = located_spaces(&calls);
    let local = located
        .first()
        .map(|l| l.1.clone())
        .expect("the head located");
    assert!(located.iter().all(|l| l.1 == local), "{located:?}");
    let dumped = end_frames(&calls);
    let pairs = pair_frames(&run, &dumped);
    assert!(pairs.len() > 100, "{} frames", pairs.len());
    let mut references = Vec::new();
    for (record, d) in &pairs {
        for (i, layer) in record["layers"]
            .as_array()
            .expect("layers")
            .iter()
            .enumerate()
        {
            assert_eq!(
                d.field(i, "space"),
                local,
                "frame {}: a quad not in LOCAL",
                record["frame"]
            );
            let q = ["x", "y", "z", "w"].map(|c| d.float(i, &format!("pose.orientation.{c}")));
            let quad = DQuat::from_array(q).normalize();
            let deg = |v: &Value| v.as_f64().expect("angle").to_radians();
            let (p, n) = (&layer["pose_deg"], &layer["neck_pose_deg"]);
            let (vs, vg) = (deg(&p["version_deg"]), deg(&p["vergence_deg"]));
            let axial = if layer["eye"] == "left" {
                -vs - vg / 2.0
            } else {
                -vs + vg / 2.0
            };
            let camera = DQuat::from_rotation_x(deg(&n[0]))
                * DQuat::from_rotation_z(deg(&n[1]))
                * DQuat::from_rotation_y(deg(&n[2]))
                * DQuat::from_rotation_x(deg(&p["tilt_deg"]))
                * DQuat::from_rotation_y(axial);
            references.push(quad * camera.inverse());
        }
    }
    let drift_deg = references
        .iter()
        .map(|r| r.angle_between(references[0]).to_degrees())
        .fold(0.0, f64::max);
    // The head moved (as gazexr located it each frame), and the neck followed.
    let turned_deg = run
        .frames
        .iter()
        .filter_map(|f| f["head"]["yaw_deg"].as_f64())
        .fold(0.0, |m: f64, y| m.max(y.abs()));
    let necks: Vec<f64> = run
        .trace
        .iter()
        .filter_map(|r| {
            r.measured_neck
                .map(|n| n.yaw_deg.abs().max(n.pitch_deg.abs()))
        })
        .collect();
    let most_neck = necks.iter().copied().fold(0.0, f64::max);
    eprintln!(
        "{} frames, {} quads in LOCAL {local}; the head turned up to {turned_deg:.2} deg of yaw, \
         the neck up to {most_neck:.2} deg; wRb constant within {drift_deg:.5} deg",
        pairs.len(),
        references.len()
    );
    assert!(turned_deg > 1.0, "the head hardly moved: {turned_deg}");
    assert!(
        most_neck > 0.5 * turned_deg,
        "the neck did not follow: {most_neck}"
    );
    assert!(drift_deg < 0.01, "{drift_deg} deg");
}

/// The lab's RPC port on the headset: called from YARP's own `yarp rpc`
/// while gazexr runs on Monado.
const LAB_RPC: &str = "/gazexr-xr/viewer/rpc:i";

/// A config for the tests that need the lab's ports: head-locked quads
/// (the neck off), the name server of `.ci/yarp.sh`, prefix `/gazexr-xr`,
/// and `extra`'s sections; its path.
fn lab_config(dir: &Path, extra: Value) -> String {
    let (host, port) = yarp::name_server_address();
    let mut config = serde_json::json!({
        "neck": {"enabled": false},
        "robot": {"local_prefix": "/gazexr-xr", "name_server": {"host": host, "port": port}},
    });
    if let (Some(c), Value::Object(extra)) = (config.as_object_mut(), extra) {
        c.extend(extra);
    }
    let path = dir.join("lab.json");
    std::fs::write(&path, config.to_string()).expect("config");
    path.display().to_string()
}

fn tune_the_left_image() {
    for call in [
        "setLeftImageAnglesOffsets 0.1 0.05",
        "setLeftImageRotation 0.2",
    ] {
        let reply = yarp::yarp_rpc(LAB_RPC, call);
        assert_eq!(reply, "[ok]", "yarp rpc {LAB_RPC} {call}");
    }
}

/// The left quad layer's rotation over eq. 2's own `R^x(θt)·R^y(θa,l)`
/// for the angles it is posed from (the identity without offsets).
fn left_layer_over_eq2(frame: &Value) -> Option<M3> {
    let layer = frame["layers"]
        .as_array()?
        .iter()
        .find(|l| l["eye"] == "left")?;
    let m = &layer["headset_from_layer"];
    let r: M3 = std::array::from_fn(|i| std::array::from_fn(|j| m[i][j].as_f64().unwrap()));
    let q = &layer["pose_deg"];
    let (tilt, version, vergence) = (
        q["tilt_deg"].as_f64()?.to_radians(),
        q["version_deg"].as_f64()?.to_radians(),
        q["vergence_deg"].as_f64()?.to_radians(),
    );
    let eye = mul(&rot_x(tilt), &rot_y(-version - vergence / 2.0));
    let eye_t: M3 = std::array::from_fn(|i| std::array::from_fn(|j| eye[j][i]));
    Some(mul(&r, &eye_t))
}

/// Tuning over RPC reaches the runtime: after `setLeftImageAnglesOffsets
/// 0.1 0.05` and `setLeftImageRotation 0.2`, every left quad layer gazexr
/// submits is turned by `R^y(0.1)·R^x(0.05)` and rolled by 0.2 rad about
/// its normal, over eq. 2's orientation for its own angles (frame log).
#[test]
fn rpc_offsets_turn_the_quad_layers_the_runtime_gets() {
    let _turn = MONADO.lock().unwrap_or_else(|e| e.into_inner());
    let Some((dir, scenario)) = prepare("headset-lab-rpc") else {
        return;
    };
    require("headset-lab-rpc", yarp::ready()).expect("a YARP network for the RPC port");
    let dir = dir.path();
    let config_arg = lab_config(dir, serde_json::json!({}));
    let run = run_headset(
        dir,
        &scenario,
        FRAMES,
        &["--config", &config_arg],
        Some((60, Interrupt::Probe(Box::new(tune_the_left_image)))),
    );
    assert!(run.status.success(), "gazexr headset: {}", run.stderr);
    let over: Vec<M3> = run.frames.iter().filter_map(left_layer_over_eq2).collect();
    let off = |m: &M3, want: &M3| {
        (0..3)
            .flat_map(|i| (0..3).map(move |j| (i, j)))
            .map(|(i, j)| (m[i][j] - want[i][j]).abs())
            .fold(0.0, f64::max)
    };
    let identity = rot_x(0.0);
    assert!(off(&over[0], &identity) < 1e-5, "before: {:?}", over[0]);
    let last = run.frames.last().and_then(left_layer_over_eq2).unwrap();
    // R_off·R_eye·R^z(roll)·R_eye⁻¹, by hand from the last frame's angles.
    let frame = run.frames.last().unwrap();
    let layer = frame["layers"]
        .as_array()
        .unwrap()
        .iter()
        .find(|l| l["eye"] == "left")
        .unwrap();
    let q = &layer["pose_deg"];
    let (tilt, version, vergence) = (
        q["tilt_deg"].as_f64().unwrap().to_radians(),
        q["version_deg"].as_f64().unwrap().to_radians(),
        q["vergence_deg"].as_f64().unwrap().to_radians(),
    );
    let eye = mul(&rot_x(tilt), &rot_y(-version - vergence / 2.0));
    let eye_t: M3 = std::array::from_fn(|i| std::array::from_fn(|j| eye[j][i]));
    let (s, c) = 0.2f64.sin_cos();
    let rot_z: M3 = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]];
    let want = mul(
        &mul(&rot_y(0.1), &rot_x(0.05)),
        &mul(&eye, &mul(&rot_z, &eye_t)),
    );
    eprintln!(
        "lab rpc on Monado: {} frames; left layer over eq. 2 before {:.2e} from I, after {:.2e} from the offsets",
        over.len(),
        off(&over[0], &identity),
        off(&last, &want)
    );
    assert!(off(&last, &want) < 1e-5, "after: {last:?}, want {want:?}");
    let tuned = over.iter().filter(|m| off(m, &identity) > 0.05).count();
    assert!(tuned > 100, "only {tuned} of {} frames tuned", over.len());
}

const LABEL_PORT: &str = "/gazexr-xr/label:i";

fn write_the_label() {
    yarp::yarp_write("/gazexr-xr-test/writer", LABEL_PORT, "12.5 kg");
}

/// A label written with `yarp write` reaches the runtime as a quad layer
/// of its own (issue: lab RPC, item 3): from the frame after it arrived,
/// xrEndFrame takes three layers, the label's among them, and two again
/// once it was not refreshed within its 1 s timeout.
#[test]
fn a_label_from_a_port_is_a_quad_layer_of_its_own_until_its_timeout() {
    let _turn = MONADO.lock().unwrap_or_else(|e| e.into_inner());
    let Some((dir, scenario)) = prepare("headset-label") else {
        return;
    };
    require("headset-label", yarp::ready()).expect("a YARP network for the label port");
    let dir = dir.path();
    let config_arg = lab_config(
        dir,
        serde_json::json!({"overlays": {"labels": [{"port": LABEL_PORT, "timeout_s": 1.0}]}}),
    );
    let run = run_headset(
        dir,
        &scenario,
        FRAMES,
        &["--config", &config_arg],
        Some((60, Interrupt::Probe(Box::new(write_the_label)))),
    );
    assert!(run.status.success(), "gazexr headset: {}", run.stderr);
    let shows = |f: &Value| {
        f["overlays"]
            .as_array()
            .is_some_and(|o| o.iter().any(|n| n == "label-0"))
    };
    let labelled: Vec<&Value> = run.frames.iter().filter(|f| shows(f)).collect();
    let first = run
        .frames
        .iter()
        .position(shows)
        .expect("a frame with the label");
    let last = run.frames.iter().rposition(shows).unwrap();
    let t = |f: &Value| f["t_s"].as_f64().unwrap();
    let shown_s = t(&run.frames[last]) - t(&run.frames[first]);
    eprintln!(
        "label on Monado: frames {first}..={last} ({} frames, {shown_s:.3} s) of {}",
        labelled.len(),
        run.frames.len()
    );
    // Shown from the frame it arrived in until its timeout, without a gap.
    assert_eq!(labelled.len(), last - first + 1);
    assert!(first >= 60, "shown before it was written: frame {first}");
    // 1 s, less up to a frame interval at each end.
    let worst_gap_s = run
        .frames
        .windows(2)
        .map(|w| t(&w[1]) - t(&w[0]))
        .fold(0.0, f64::max);
    assert!(
        shown_s > 1.0 - 2.0 * worst_gap_s - 0.02 && shown_s <= 1.05,
        "shown {shown_s:.3} s (frames up to {worst_gap_s:.3} s apart)"
    );
    assert!(last + 1 < run.frames.len(), "still shown at the end");
    for (i, f) in run.frames.iter().enumerate() {
        let want = if shows(f) { 3 } else { 2 };
        assert_eq!(f["layers_submitted"], want, "frame {i}: {f}");
    }
    // What the runtime got: a third quad where the config puts the label
    // (the defaults: centre (0, 0.3, -0.8) m, 0.4 x 0.06 m), seen by both
    // eyes, blended by its straight alpha; the validation layer found
    // nothing wrong.
    no_validation_errors(&run);
    let dumped = end_frames(&dump_calls(&run.dump));
    let with_label: Vec<&DumpFrame> = dumped.iter().filter(|d| d.layer_count == 3).collect();
    assert_eq!(
        with_label.len(),
        labelled.len(),
        "xrEndFrame calls with 3 layers"
    );
    let d = with_label[0];
    eprintln!("label layer as dumped: {:?}", d.layers[&2]);
    for (field, want) in [
        ("pose.position.x", 0.0),
        ("pose.position.y", 0.3),
        ("pose.position.z", -0.8),
        ("size.width", 0.4),
        ("size.height", 0.06),
    ] {
        assert!((d.float(2, field) - want).abs() < 1e-6, "{field}");
    }
    // (Its space, VIEW, cannot be told from the eyes' VIEW in the dump: it
    // shows no created handles.)
    // XR_EYE_VISIBILITY_BOTH = 0; BLEND_TEXTURE_SOURCE_ALPHA | UNPREMULTIPLIED_ALPHA.
    assert_eq!(d.field(2, "layerFlags"), "6");
    assert_eq!(d.field(2, "eyeVisibility"), "0");
    assert_eq!(d.field(2, "type"), "XR_TYPE_COMPOSITION_LAYER_QUAD");
}

/// A one-camera robot on the headset (issue: lab RPC, item 5): with
/// `cameras.mono` right and cameras of two sizes, both quads the runtime
/// gets are the right camera's size and show its one picture (the
/// swapchains read back), each posed for its own eye.
#[test]
fn a_mono_robot_shows_its_one_camera_on_both_quads() {
    let _turn = MONADO.lock().unwrap_or_else(|e| e.into_inner());
    let Some((dir, scenario)) = prepare("headset-mono") else {
        return;
    };
    let dir = dir.path();
    let config = dir.join("mono.json");
    std::fs::write(
        &config,
        r#"{"neck": {"enabled": false},
            "cameras": {"left": {"width_px": 256, "height_px": 192, "fx_px": 181.6, "fy_px": 182.2},
                        "right": {"width_px": 160, "height_px": 120, "fx_px": 116.6, "fy_px": 117.4},
                        "mono": "right"}}"#,
    )
    .expect("config");
    let quads_dir = dir.join("quads");
    std::fs::create_dir_all(&quads_dir).expect("quads dir");
    let save_quads = format!("60:{}", quads_dir.display());
    let config_arg = config.display().to_string();
    let run = run_headset(
        dir,
        &scenario,
        120,
        &["--config", &config_arg, "--save-quads", &save_quads],
        None,
    );
    assert!(run.status.success(), "gazexr headset: {}", run.stderr);
    no_validation_errors(&run);
    let load = |eye: &str| {
        let path = quads_dir.join(format!("quad-{eye}.png"));
        image::open(&path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
            .to_rgba8()
    };
    let (left, right) = (load("left"), load("right"));
    let differing = left
        .pixels()
        .zip(right.pixels())
        .filter(|(a, b)| a != b)
        .count();
    eprintln!(
        "mono on Monado: quads {:?} and {:?}, {differing} pixels differ",
        left.dimensions(),
        right.dimensions()
    );
    assert_eq!(left.dimensions(), (160, 120));
    assert_eq!(right.dimensions(), (160, 120));
    assert_eq!(differing, 0, "the two quads show different pictures");
    // Not a blank picture: the simulated world has more than one colour.
    let first = *right.get_pixel(0, 0);
    assert!(right.pixels().any(|p| *p != first), "a blank quad");
    // Each quad the right camera's size at 0.8 m, at its own eye's side.
    let frame = run.frames.last().expect("a frame");
    let want_w = 160.0 * 0.8 / 116.6;
    for layer in frame["layers"].as_array().expect("layers") {
        let w = layer["size_m"][0].as_f64().expect("size_m");
        assert!((w - want_w).abs() < 1e-9, "{layer}");
    }
    // One camera's pose for both, each at its own eye: the centres differ
    // by the inter-camera distance along x only (iCub3's 0.068 m).
    let centre = |eye: &str| -> [f64; 3] {
        let layer = frame["layers"]
            .as_array()
            .and_then(|l| l.iter().find(|l| l["eye"] == eye))
            .expect("both eyes' layers");
        let m = &layer["headset_from_layer"];
        std::array::from_fn(|i| m[i][3].as_f64().expect("matrix"))
    };
    let (l, r) = (centre("left"), centre("right"));
    eprintln!("quad centres: left {l:?}, right {r:?}");
    assert!((r[0] - l[0] - 0.068).abs() < 1e-9, "{l:?} {r:?}");
    assert!((r[1] - l[1]).abs() < 1e-9 && (r[2] - l[2]).abs() < 1e-9);
}

/// A label in the headset's projection layer (`--layers projection`,
/// where gazexr composites): written with `yarp write`, its magenta
/// background is in both views read back from the swapchains, in their
/// upper half (the label sits 0.3 m up), on the one layer submitted.
#[test]
fn a_label_in_the_projection_layer_is_drawn_in_both_views() {
    let _turn = MONADO.lock().unwrap_or_else(|e| e.into_inner());
    let Some((dir, scenario)) = prepare("headset-label-projection") else {
        return;
    };
    require("headset-label-projection", yarp::ready()).expect("a YARP network");
    let dir = dir.path();
    let config_arg = lab_config(
        dir,
        serde_json::json!({"overlays": {"labels": [{
            "port": LABEL_PORT, "timeout_s": null, "background_rgba": [255, 0, 255, 255]
        }]}}),
    );
    let views_dir = dir.join("views");
    std::fs::create_dir_all(&views_dir).expect("views dir");
    let save = format!("120:{}", views_dir.display());
    let run = run_headset(
        dir,
        &scenario,
        160,
        &[
            "--config",
            &config_arg,
            "--layers",
            "projection",
            "--save-quads",
            &save,
        ],
        Some((60, Interrupt::Probe(Box::new(write_the_label)))),
    );
    assert!(run.status.success(), "gazexr headset: {}", run.stderr);
    no_validation_errors(&run);
    assert!(run.frames.iter().all(|f| f["layers_submitted"] == 1));
    for eye in ["left", "right"] {
        let path = views_dir.join(format!("view-{eye}.png"));
        let img = image::open(&path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
            .to_rgba8();
        let (mut n, mut sy) = (0usize, 0.0);
        for (_, y, p) in img.enumerate_pixels() {
            if p.0[0] > 225 && p.0[1] < 30 && p.0[2] > 225 {
                n += 1;
                sy += y as f64;
            }
        }
        let mean_y = sy / n.max(1) as f64;
        eprintln!(
            "projection view {eye} {}x{}: {n} magenta px, mean row {mean_y:.0}",
            img.width(),
            img.height()
        );
        assert!(n > 500, "{eye}: {n} label pixels");
        assert!(mean_y < img.height() as f64 / 2.0, "{eye}: row {mean_y}");
    }
}
