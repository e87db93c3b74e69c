//! `gazexr preview` in a real window under Xvfb, driven by the real X
//! pointer (xdotool): the eyes follow the mouse, the HUD is drawn, and a
//! pointer that leaves the window is a lost tracker (hold-over, then stop).
//!
//! Needs `Xvfb` and `xdotool` (Debian `xvfb`, `xdotool`; `.ci/run`
//! installs them) and a Vulkan driver (Mesa lavapipe renders the window).
//! Without Xvfb the tests skip, except in CI (env `CI` set) where they fail.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::thread::sleep;
use std::time::{Duration, Instant};

use gazexr::trace::{read_trace, TraceRecord};
use gazexr_render::hud::pixels::{DEADZONE_RGB, RELEASE_RGB};
use gazexr_test_support::{require, temp_dir};

const BIN: &str = env!("CARGO_BIN_EXE_gazexr");
/// Views of the test config (the window is 2·W × H).
const VIEW_W: f64 = 320.0;
const VIEW_H: f64 = 360.0;
const FOV_LR_DEG: f64 = 50.0;
const FOV_UD_DEG: f64 = 55.0;

/// An Xvfb server on a free display, killed on drop.
struct Xvfb {
    child: Child,
    display: String,
}

impl Drop for Xvfb {
    fn drop(&mut self) {
        // SIGTERM lets Xvfb remove its lock file and socket.
        let terminated = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()
            .is_ok_and(|s| s.success());
        if !terminated {
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }
}

fn have(tool: &str) -> bool {
    Command::new("sh")
        .arg("-c")
        .arg(format!("command -v {tool}"))
        .stdout(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// Where the Xvfb of `display` logs.
fn xvfb_log_path(display: &str) -> PathBuf {
    std::env::temp_dir().join(format!("gazexr-xvfb{}.log", display.replace(':', "-")))
}

/// How many tests of this file may run an Xvfb at once (one slot each).
const SLOTS: u32 = 11;

/// Starts Xvfb, or `None` with a printed skip (a failure in CI).
fn xvfb_or_skip(test: &str, slot: u32) -> Option<Xvfb> {
    let tools = if have("Xvfb") && have("xdotool") {
        Ok(())
    } else {
        Err("Xvfb or xdotool missing (apt-get install -y xvfb xdotool)".to_owned())
    };
    require(test, tools)?;
    // A display number unused by any server (lock file and socket absent),
    // spread by process id; each test of this file has its own `slot`
    // (0..SLOTS: its own residue of the number) so that the tests running
    // in parallel never race for one number.
    assert!(slot < SLOTS, "slot {slot} of {SLOTS}");
    let base = 100 + SLOTS * (std::process::id() % 100);
    for n in (0..100).map(|i| base + SLOTS * i + slot) {
        let lock = PathBuf::from(format!("/tmp/.X{n}-lock"));
        let socket = PathBuf::from(format!("/tmp/.X11-unix/X{n}"));
        if lock.exists() || socket.exists() {
            continue;
        }
        let Ok(child) = Command::new("Xvfb")
            .args([
                &format!(":{n}"),
                "-screen",
                "0",
                "1280x720x24",
                "-nolisten",
                "tcp",
                // Without it the server resets when its last client leaves
                // (the readiness probe below), and a client connecting
                // during the reset is refused.
                "-noreset",
            ])
            .stdout(Stdio::null())
            .stderr(
                std::fs::File::create(xvfb_log_path(&format!(":{n}")))
                    .map(Stdio::from)
                    .unwrap_or_else(|_| Stdio::null()),
            )
            .spawn()
        else {
            continue;
        };
        let mut server = Xvfb {
            child,
            display: format!(":{n}"),
        };
        // Ready once a client gets an answer from it (a socket file alone
        // does not mean it accepts connections yet).
        let deadline = Instant::now() + Duration::from_secs(30);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = server.child.try_wait() {
                break; // lost the race for this number
            }
            if socket.exists() && xdotool(&server.display, &["getmouselocation"]).is_some() {
                // Ours only if our server is still running (it quits when
                // another one already holds the number).
                if let Ok(None) = server.child.try_wait() {
                    return Some(server);
                }
                break;
            }
            sleep(Duration::from_millis(50));
        }
        drop(server);
    }
    panic!("{test}: could not start Xvfb on any display number");
}

/// Small views and cameras, so that a software renderer keeps up.
fn write_config(dir: &Path, extra_control: &str) -> PathBuf {
    let path = dir.join("config.json");
    let s = 256.0 / 1024.0;
    let text = format!(
        r#"{{
  "control": {{ {extra_control} }},
  "headset": {{"width_px": 320, "height_px": 360}},
  "cameras": {{
    "left": {{"width_px": 256, "height_px": 192, "fx_px": {}, "fy_px": {}}},
    "right": {{"width_px": 256, "height_px": 192, "fx_px": {}, "fy_px": {}}}
  }}
}}"#,
        726.4 * s,
        728.7 * s,
        746.5 * s,
        751.3 * s
    );
    std::fs::write(&path, text).unwrap();
    path
}

fn xdotool(display: &str, args: &[&str]) -> Option<String> {
    let out = Command::new("xdotool")
        .args(args)
        .env("DISPLAY", display)
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_owned())
}

/// Runs the preview and waits for its window; returns the child and the window id.
fn start_preview(display: &str, args: &[&str], stderr_path: &Path) -> (Child, String) {
    let stderr = std::fs::File::create(stderr_path).unwrap();
    let mut child = Command::new(BIN)
        .arg("preview")
        .args(args)
        // Files the keys write (P, T) land beside the log.
        .current_dir(stderr_path.parent().unwrap_or(Path::new(".")))
        .env("DISPLAY", display)
        .env_remove("WAYLAND_DISPLAY")
        .stdout(Stdio::null())
        .stderr(stderr)
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        if let Some(id) = xdotool(display, &["search", "--name", "gazexr preview"]) {
            if let Some(first) = id.lines().next() {
                return (child, first.to_owned());
            }
        }
        if let Ok(Some(status)) = child.try_wait() {
            panic!(
                "preview exited ({status}) before its window appeared:\n{}\nXvfb {display} \
                 (answering: {}):\n{}",
                std::fs::read_to_string(stderr_path).unwrap_or_default(),
                xdotool(display, &["getmouselocation"]).is_some(),
                std::fs::read_to_string(xvfb_log_path(display)).unwrap_or_default()
            );
        }
        assert!(Instant::now() < deadline, "no preview window after 120 s");
        sleep(Duration::from_millis(100));
    }
}

/// [`start_preview`] with `config`, a trace to `trace`, an end after
/// `exit_after_s` and `extra` arguments.
fn start_traced_preview(
    display: &str,
    config: &Path,
    trace: &Path,
    exit_after_s: u32,
    extra: &[&str],
    stderr_path: &Path,
) -> (Child, String) {
    let exit_after = exit_after_s.to_string();
    let mut args = vec![
        "--config",
        config.to_str().unwrap(),
        "--trace",
        trace.to_str().unwrap(),
        "--exit-after-s",
        &exit_after,
    ];
    args.extend_from_slice(extra);
    start_preview(display, &args, stderr_path)
}

fn wait_exit(mut child: Child, stderr_path: &Path) {
    let deadline = Instant::now() + Duration::from_secs(180);
    loop {
        if let Ok(Some(status)) = child.try_wait() {
            let log = std::fs::read_to_string(stderr_path).unwrap_or_default();
            eprintln!("preview stderr:\n{log}");
            assert!(status.success(), "preview failed ({status}):\n{log}");
            return;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("preview did not quit by itself");
        }
        sleep(Duration::from_millis(100));
    }
}

/// The window pixel of the left view at `az_deg` (+ left) and `el_deg` (+ up)
/// from the left eye: pinhole tangents over the view's FOV.
fn left_view_pixel(az_deg: f64, el_deg: f64) -> (i32, i32) {
    let (tl, tu) = (FOV_LR_DEG.to_radians().tan(), FOV_UD_DEG.to_radians().tan());
    let tx = -az_deg.to_radians().tan();
    let ty = el_deg.to_radians().tan();
    let x = (tx + tl) / (2.0 * tl) * VIEW_W;
    let y = (tu - ty) / (2.0 * tu) * VIEW_H;
    (x.round() as i32, y.round() as i32)
}

fn move_pointer(display: &str, window: &str, x: i32, y: i32) {
    // Twice, a pixel apart, so that the window sees motion inside it.
    for (dx, pause_ms) in [(1, 300), (0, 100)] {
        let (xs, ys) = ((x + dx).to_string(), y.to_string());
        xdotool(display, &["mousemove", "--window", window, &xs, &ys])
            .expect("xdotool mousemove failed");
        sleep(Duration::from_millis(pause_ms));
    }
}

fn load_trace(path: &Path) -> Vec<TraceRecord> {
    let file = std::fs::File::open(path).expect("no trace written");
    let records = read_trace(std::io::BufReader::new(file)).unwrap();
    assert!(records.len() > 50, "only {} trace records", records.len());
    records
}

fn command_abs(r: &TraceRecord) -> f64 {
    r.command.map_or(0.0, |c| c.max_abs())
}

fn near(px: &image::Rgba<u8>, rgb: [u8; 3], tol: i32) -> bool {
    (0..3).all(|k| (px.0[k] as i32 - rgb[k] as i32).abs() <= tol)
}

/// Where the pointer looks in [`run_looking_up_left`]: 12° left and 9° up
/// of the left eye's straight-ahead line.
const UP_LEFT_DEG: (f64, f64) = (12.0, 9.0);

/// A 9 s preview with the pointer held at [`UP_LEFT_DEG`], recording the
/// trace from the start and a screenshot at the end; returns the trace,
/// the screenshot and the log.
fn run_looking_up_left(display: &str, dir: &Path, config: &Path) -> (PathBuf, PathBuf, PathBuf) {
    let (trace, shot, log) = (
        dir.join("trace.jsonl"),
        dir.join("shot.png"),
        dir.join("stderr.txt"),
    );
    let (child, window) = start_traced_preview(
        display,
        config,
        &trace,
        9,
        &["--screenshot", shot.to_str().unwrap()],
        &log,
    );
    let (px, py) = left_view_pixel(UP_LEFT_DEG.0, UP_LEFT_DEG.1);
    sleep(Duration::from_millis(500));
    move_pointer(display, &window, px, py);
    wait_exit(child, &log);
    (trace, shot, log)
}

#[test]
fn eyes_follow_the_real_pointer_and_the_hud_is_drawn() {
    let Some(x) = xvfb_or_skip("eyes_follow_the_real_pointer", 0) else {
        return;
    };
    let dir = temp_dir("preview-follow");
    let dir = dir.path();
    let config = write_config(dir, "");
    let (trace, shot, _log) = run_looking_up_left(&x.display, dir, &config);
    let (az_deg, el_deg) = UP_LEFT_DEG;
    let (px, py) = left_view_pixel(az_deg, el_deg);

    let records = load_trace(&trace);
    let with_gaze = records.iter().filter(|r| r.gaze.left.is_some()).count();
    assert!(with_gaze > 50, "only {with_gaze} ticks saw the pointer");
    let last = records.last().unwrap();
    let q = last.measured;
    eprintln!(
        "final t {:.2} s: tilt {:.2} version {:.2} vergence {:.2} deg, hit {:?}, command {:?}",
        last.t_s, q.tilt_deg, q.version_deg, q.vergence_deg, last.hit_m, last.command
    );
    // Up is +tilt, left is −version; the dead zone (1.4°) stops them short.
    assert!(
        q.tilt_deg > 0.0 && (q.tilt_deg - el_deg).abs() < 3.0,
        "tilt {}",
        q.tilt_deg
    );
    assert!(
        q.version_deg < 0.0 && (q.version_deg + az_deg).abs() < 3.5,
        "version {}",
        q.version_deg
    );
    // At rest with the hit inside the release circle.
    let release_m = 0.02 + 0.10;
    for hit in [last.hit_m.left, last.hit_m.right] {
        let [hx, hy] = hit.expect("no hit at the end");
        assert!(
            hx.hypot(hy) < release_m,
            "hit {hx}, {hy} outside the release circle"
        );
    }
    // In MOVE the hit glides onto the dead-zone circle (eq. 4), so the
    // command fades towards zero rather than dropping to it.
    assert!(command_abs(last) < 0.01, "still moving: {:?}", last.command);
    let moved = records.iter().map(command_abs).fold(0.0, f64::max);
    assert!(moved > 1.0, "the eyes were never commanded ({moved} deg/s)");

    // The screenshot: both views present, the HUD circles drawn around the
    // left view's quad centre, which now sits near the pointer.
    let img = image::open(&shot).expect("no screenshot").to_rgba8();
    assert_eq!(img.dimensions(), (640, 360));
    for (half, x0) in [("left", 0u32), ("right", 320u32)] {
        let mut bright = 0;
        let mut release = Vec::new();
        let mut deadzone = 0;
        for y in 0..360 {
            for x in x0..x0 + 320 {
                let p = img.get_pixel(x, y);
                if p.0[..3].iter().any(|&c| c > 60) {
                    bright += 1;
                }
                if near(p, RELEASE_RGB, 24) {
                    release.push((x as f64, y as f64));
                }
                if near(p, DEADZONE_RGB, 24) {
                    deadzone += 1;
                }
            }
        }
        let share = bright as f64 / (320.0 * 360.0);
        eprintln!(
            "{half} view: {:.0} % lit, release-circle pixels {}, dead-zone pixels {deadzone}",
            100.0 * share,
            release.len()
        );
        assert!(share > 0.15, "{half} view is mostly empty ({share})");
        assert!(release.len() > 40, "{half}: release circle not drawn");
        assert!(deadzone > 3, "{half}: dead-zone circle not drawn");
        if half == "left" {
            let n = release.len() as f64;
            let cx = release.iter().map(|p| p.0).sum::<f64>() / n;
            let cy = release.iter().map(|p| p.1).sum::<f64>() / n;
            let d = (cx - px as f64).hypot(cy - py as f64);
            assert!(
                d < 8.0,
                "release circle centred at ({cx:.1}, {cy:.1}), pointer at ({px}, {py})"
            );
        }
    }
}

#[test]
fn pointer_leaving_the_window_is_a_lost_tracker() {
    let Some(x) = xvfb_or_skip("pointer_leaving", 1) else {
        return;
    };
    let dir = temp_dir("preview-leave");
    let dir = dir.path();
    // A low gain keeps the eyes moving while the pointer leaves.
    let config = write_config(dir, r#""gain": 0.5"#);
    let (trace, log) = (dir.join("trace.jsonl"), dir.join("stderr.txt"));
    let (child, window) = start_traced_preview(&x.display, &config, &trace, 5, &[], &log);
    let (px, py) = left_view_pixel(18.0, 0.0);
    sleep(Duration::from_millis(500));
    move_pointer(&x.display, &window, px, py);
    // Leave once the trace shows the eyes moving (the trace is written as
    // the loop runs), and a little later, well before they arrive.
    let deadline = Instant::now() + Duration::from_secs(60);
    while !std::fs::read_to_string(&trace).is_ok_and(|t| t.contains(r#""left":"move""#)) {
        assert!(Instant::now() < deadline, "the eyes never started to move");
        sleep(Duration::from_millis(50));
    }
    sleep(Duration::from_millis(400));
    // Out of the 640×360 window, onto the bare root window.
    xdotool(&x.display, &["mousemove", "1200", "700"]).expect("xdotool mousemove failed");
    wait_exit(child, &log);

    let records = load_trace(&trace);
    let timeout_s = 0.25;
    let i_last = records
        .iter()
        .rposition(|r| r.gaze.left.is_some())
        .expect("the pointer was never seen");
    let t_last = records[i_last].t_s;
    assert!(
        command_abs(&records[i_last]) > 0.1,
        "the eyes were not moving when the pointer left: {:?}",
        records[i_last].command
    );
    let after = &records[i_last + 1..];
    assert!(after
        .iter()
        .all(|r| r.gaze.left.is_none() && r.gaze.right.is_none()));
    let holdover: Vec<&TraceRecord> = after.iter().filter(|r| command_abs(r) > 0.0).collect();
    let last_cmd_age_s = holdover.last().map_or(0.0, |r| r.t_s - t_last);
    eprintln!(
        "pointer left after t {t_last:.3} s; commands went on for {last_cmd_age_s:.3} s ({} ticks), then zero for {} ticks",
        holdover.len(),
        after.iter().filter(|r| r.t_s - t_last > timeout_s).count()
    );
    assert!(
        !holdover.is_empty(),
        "no hold-over: commands stopped at once"
    );
    assert!(
        last_cmd_age_s <= timeout_s + 1e-9,
        "commands {last_cmd_age_s} s after the last sample"
    );
    assert!(
        last_cmd_age_s >= 0.5 * timeout_s,
        "hold-over only {last_cmd_age_s} s"
    );
    let stopped: Vec<&TraceRecord> = after
        .iter()
        .filter(|r| r.t_s - t_last > timeout_s)
        .collect();
    assert!(stopped.len() > 20, "too few ticks after the timeout");
    assert!(
        stopped.iter().all(|r| command_abs(r) == 0.0),
        "commands after the timeout"
    );
}

/// Presses `key` (an X keysym name) in the focused preview window.
fn press(display: &str, window: &str, key: &str) {
    xdotool(display, &["windowfocus", "--sync", window]);
    xdotool(display, &["key", key]).expect("xdotool key failed");
    sleep(Duration::from_millis(400));
}

/// The share of lit pixels in columns `x0..x1` of a screenshot.
fn lit_share(img: &image::RgbaImage, x0: u32, x1: u32) -> f64 {
    let h = img.height();
    let lit = (0..h)
        .flat_map(|y| (x0..x1).map(move |x| (x, y)))
        .filter(|&(x, y)| img.get_pixel(x, y).0[..3].iter().any(|&c| c > 60))
        .count();
    lit as f64 / ((x1 - x0) * h) as f64
}

fn release_pixels(img: &image::RgbaImage) -> usize {
    img.pixels().filter(|p| near(p, RELEASE_RGB, 24)).count()
}

#[test]
fn the_keys_wheel_and_button_do_what_the_legend_says() {
    let Some(x) = xvfb_or_skip("keys", 2) else {
        return;
    };
    let dir = temp_dir("preview-keys");
    let dir = dir.path();
    let config = write_config(dir, "");
    let (trace, log) = (dir.join("trace.jsonl"), dir.join("stderr.txt"));
    let (child, window) = start_traced_preview(&x.display, &config, &trace, 60, &[], &log);
    let (px, py) = left_view_pixel(12.0, 9.0);
    sleep(Duration::from_millis(500));
    move_pointer(&x.display, &window, px, py);
    // Let the eyes get there.
    let deadline = Instant::now() + Duration::from_secs(60);
    while !std::fs::read_to_string(&trace).is_ok_and(|t| t.lines().count() > 300) {
        assert!(Instant::now() < deadline, "the trace does not grow");
        sleep(Duration::from_millis(100));
    }

    // P: a screenshot of the window, HUD on.
    press(&x.display, &window, "p");
    // H: HUD off, P again; D: the left eye alone, P again; D twice: back.
    press(&x.display, &window, "h");
    press(&x.display, &window, "p");
    press(&x.display, &window, "d");
    press(&x.display, &window, "p");
    press(&x.display, &window, "d");
    press(&x.display, &window, "d");
    press(&x.display, &window, "h");
    // Space: paused (no ticks), then running again.
    press(&x.display, &window, "space");
    sleep(Duration::from_millis(1000));
    press(&x.display, &window, "space");
    // A button held is a blink.
    xdotool(&x.display, &["mousedown", "1"]).expect("mousedown");
    sleep(Duration::from_millis(600));
    xdotool(&x.display, &["mouseup", "1"]).expect("mouseup");
    sleep(Duration::from_millis(300));
    // The wheel pulls the fixation point in: more vergence.
    for _ in 0..8 {
        xdotool(&x.display, &["click", "5"]).expect("wheel");
        sleep(Duration::from_millis(50));
    }
    sleep(Duration::from_millis(2500));
    // R: the simulated head back at zero.
    press(&x.display, &window, "r");
    // T: stops the --trace recording, T again starts one of its own.
    press(&x.display, &window, "t");
    press(&x.display, &window, "t");
    sleep(Duration::from_millis(600));
    // Esc: quit long before --exit-after-s.
    let esc = Instant::now();
    press(&x.display, &window, "Escape");
    wait_exit(child, &log);
    assert!(esc.elapsed() < Duration::from_secs(20), "Esc did not quit");

    let shot = |n: u32| {
        let path = dir.join(format!("gazexr-preview-{n}.png"));
        image::open(&path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
            .to_rgba8()
    };
    let (with_hud, without_hud, left_only) = (shot(1), shot(2), shot(3));
    assert_eq!(with_hud.dimensions(), (640, 360));
    assert!(
        release_pixels(&with_hud) > 40,
        "P: the HUD is in the screenshot"
    );
    assert_eq!(release_pixels(&without_hud), 0, "H: the HUD is gone");
    // Side by side the left view fills the left half; the left eye alone is
    // centred, with empty bars at the sides.
    let (sbs, single) = (
        lit_share(&without_hud, 0, 120),
        lit_share(&left_only, 0, 120),
    );
    eprintln!("lit share of columns 0-120: side by side {sbs:.2}, left eye alone {single:.2}");
    assert!(
        sbs > 0.15 && single < 0.02,
        "D: side by side {sbs}, single {single}"
    );

    let records = load_trace(&trace);
    // The pause: the largest gap between ticks.
    let (pause_end, gap) = records
        .windows(2)
        .enumerate()
        .map(|(i, w)| (i + 1, w[1].t_s - w[0].t_s))
        .fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
    assert!(
        gap > 0.8,
        "Space: no pause in the ticks (largest gap {gap:.3} s)"
    );
    // The blink, after the pause: the longest run of ticks without gaze.
    // (Before it, the left-eye-only layout also left the pointer off any view.)
    let (mut run, mut longest, mut blink_end) = (0, 0, pause_end);
    for (i, r) in records.iter().enumerate().skip(pause_end) {
        run = if r.gaze.left.is_none() { run + 1 } else { 0 };
        if run > longest {
            (longest, blink_end) = (run, i);
        }
    }
    assert!(
        (40..200).contains(&longest),
        "button held 0.6 s: {longest} ticks in a row without gaze"
    );
    // The wheel: vergence before the blink, and its largest value after.
    let v_before = records[blink_end - longest].measured.vergence_deg;
    let v_after = records[blink_end..]
        .iter()
        .map(|r| r.measured.vergence_deg)
        .fold(f64::MIN, f64::max);
    eprintln!("blink {longest} ticks; wheel: vergence {v_before:.2} -> {v_after:.2} deg");
    assert!(
        v_after > v_before + 1.0,
        "wheel: vergence {v_before:.2} -> {v_after:.2}"
    );
    // R, then T: the --trace file ends re-centred; the second T's file has ticks.
    let last = records.last().unwrap();
    assert!(
        last.measured.tilt_deg.abs() < 2.0 && last.measured.version_deg.abs() < 2.0,
        "R: not re-centred: {:?}",
        last.measured
    );
    let own_trace = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .find(|e| e.file_name().to_string_lossy().starts_with("gazexr-trace-"))
        .expect("T: no gazexr-trace-*.jsonl written");
    let own = load_trace(&own_trace.path());
    assert!(
        own[0].t_s > last.t_s,
        "T: the new trace starts after the old one ends"
    );
}

/// DESIGN §9 in the preview: keys 1–4 show a smile, an open mouth, wide
/// eyes and a sad mouth on the simulated face, 0 neutral again, and the
/// held button closes the simulated eyelid over the cameras (seen in a
/// screenshot taken during the blink) and opens it after.
#[test]
fn the_face_keys_and_the_blink_drive_the_simulated_face() {
    let Some(x) = xvfb_or_skip("face_keys", 9) else {
        return;
    };
    let dir = temp_dir("preview-face");
    let dir = dir.path();
    let config = write_config(dir, "");
    let (trace, log) = (dir.join("trace.jsonl"), dir.join("stderr.txt"));
    let (child, window) = start_traced_preview(&x.display, &config, &trace, 60, &[], &log);
    let (px, py) = left_view_pixel(5.0, 0.0);
    sleep(Duration::from_millis(500));
    move_pointer(&x.display, &window, px, py);
    let deadline = Instant::now() + Duration::from_secs(60);
    while !std::fs::read_to_string(&trace).is_ok_and(|t| t.lines().count() > 100) {
        assert!(Instant::now() < deadline, "the trace does not grow");
        sleep(Duration::from_millis(100));
    }
    for key in ["1", "2", "3", "4", "0"] {
        press(&x.display, &window, key);
        sleep(Duration::from_millis(500));
    }
    xdotool(&x.display, &["mousedown", "1"]).expect("mousedown");
    sleep(Duration::from_millis(800));
    press(&x.display, &window, "p");
    sleep(Duration::from_millis(300));
    xdotool(&x.display, &["mouseup", "1"]).expect("mouseup");
    sleep(Duration::from_millis(800));
    press(&x.display, &window, "Escape");
    wait_exit(child, &log);

    let records = load_trace(&trace);
    let faces: Vec<_> = records
        .iter()
        .map(|r| r.face.clone().expect("the simulated face is traced"))
        .collect();
    let mut shown: Vec<[String; 3]> = Vec::new();
    for e in faces.iter().filter_map(|f| f.expression.clone()) {
        if shown.last() != Some(&e) {
            shown.push(e);
        }
    }
    let want: Vec<[String; 3]> = [
        ["neu", "neu", "neu"],
        ["neu", "neu", "hap"],
        ["neu", "neu", "sur"],
        ["sur", "sur", "neu"],
        ["neu", "neu", "sad"],
        ["neu", "neu", "neu"],
    ]
    .iter()
    .map(|p| p.map(str::to_owned))
    .collect();
    assert_eq!(shown, want, "keys 1, 2, 3, 4, 0");
    let shut = faces.iter().position(|f| f.eyelid_closed > 0.99);
    let shut = shut.expect("the held button never shut the eyelid");
    let reopened = faces[shut..].iter().position(|f| f.eyelid_closed < 1e-9);
    assert!(
        reopened.is_some(),
        "the eyelid stayed closed after the blink"
    );
    assert!(faces[..shut].iter().any(|f| f.eyelid_closed == 0.0));
    let shot = image::open(dir.join("gazexr-preview-1.png"))
        .unwrap()
        .to_rgba8();
    let lid = gazexr_render::sim_cameras::EYELID_SRGB8;
    let lid_pixels = shot.pixels().filter(|p| near(p, lid, 4)).count();
    eprintln!(
        "face keys: {} expressions in order; eyelid shut at tick {shut}; {lid_pixels} of {} \
         screenshot pixels lid grey",
        shown.len(),
        shot.width() * shot.height()
    );
    assert!(
        lid_pixels > 20_000,
        "the blink's screenshot: {lid_pixels} lid-grey pixels"
    );
}

#[test]
fn without_a_display_it_points_to_sim_and_snapshot() {
    let out = Command::new(BIN)
        .arg("preview")
        .env_remove("DISPLAY")
        .env_remove("WAYLAND_DISPLAY")
        .env_remove("WAYLAND_SOCKET")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("no display")
            && stderr.contains("gazexr sim")
            && stderr.contains("gazexr snapshot"),
        "{stderr}"
    );
}

/// The share of `img`'s pixels in columns `x0..x0 + w` that look like the
/// fake grabber's grid (red and green, no blue), not like the simulated world.
fn grid_like_share(img: &image::RgbaImage, x0: u32, w: u32) -> f64 {
    let (_, h) = img.dimensions();
    let n = (0..h)
        .flat_map(|y| (x0..x0 + w).map(move |x| (x, y)))
        .filter(|&(x, y)| {
            let p = img.get_pixel(x, y).0;
            p[2] < 40 && p[0] as u32 + p[1] as u32 > 60
        })
        .count();
    n as f64 / (w * h) as f64
}

#[test]
fn the_mouse_moves_the_real_robots_eyes_through_gazexr_robot() {
    use gazexr_test_support::yarp::{
        assert_eye_modes, interrupt, name_server_address, network, reset_head_modes, wait_for_port,
        yarp_encoders,
    };
    let Some(ns) = network("the_mouse_moves_the_real_robots_eyes_through_gazexr_robot") else {
        return;
    };
    let _head = gazexr_test_support::yarp::NETWORK
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    let Some(x) = xvfb_or_skip("preview_on_yarp", 3) else {
        return;
    };
    reset_head_modes();
    let dir = temp_dir("preview-yarp");
    let dir = dir.path();
    let (host, port) = name_server_address();
    let config = dir.join("config.json");
    std::fs::write(
        &config,
        format!(
            r#"{{"robot": {{"kind": "yarp", "home_deg": null, "name_server": {{"host": "{host}", "port": {port}}}}},
                "headset": {{"width_px": 320, "height_px": 360}},
                "cameras": {{"left": {{"width_px": 320, "height_px": 240, "fx_px": 227.0, "fy_px": 227.0}},
                            "right": {{"width_px": 160, "height_px": 120, "fx_px": 113.5, "fy_px": 113.5}}}}}}"#
        ),
    )
    .unwrap();
    let (robot_trace, robot_log) = (dir.join("robot.jsonl"), dir.join("robot.txt"));
    let mut robot = Command::new(BIN)
        .args(["robot", "--quiet", "--exit-after-s", "40", "--config"])
        .arg(&config)
        .arg("--trace")
        .arg(&robot_trace)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&robot_log).unwrap())
        .spawn()
        .unwrap();
    // `--controller auto` decides at start: wait for the controller's port.
    wait_for_port(&ns, "/gazexr/gaze:i", Duration::from_secs(20));
    let (_trace, shot, log) = run_looking_up_left(&x.display, dir, &config);
    let (az_deg, el_deg) = UP_LEFT_DEG;
    // Ctrl-C for the controller: zero velocities, modes back, port closed.
    interrupt(&robot);
    assert!(
        robot.wait().unwrap().success(),
        "{}",
        std::fs::read_to_string(&robot_log).unwrap_or_default()
    );
    let q = yarp_encoders();
    let preview_log = std::fs::read_to_string(&log).unwrap();
    assert!(
        preview_log.contains("controller remote"),
        "--controller auto found gazexr robot:\n{preview_log}"
    );

    // The robot's own encoders, read by YARP's tool: the eyes turned to the
    // pointer's line of sight (up +tilt, left −version), short by the dead zone.
    eprintln!(
        "preview on yarp: robot at tilt {:.2}, version {:.2} deg",
        q[3], q[4]
    );
    assert!(q[3] > 0.0 && (q[3] - el_deg).abs() < 3.0, "tilt {}", q[3]);
    assert!(
        q[4] < 0.0 && (q[4] + az_deg).abs() < 3.5,
        "version {}",
        q[4]
    );
    // The controller next to the robot took the preview's gaze.
    let robot_lines = std::fs::read_to_string(&robot_trace).unwrap();
    let fresh = robot_lines
        .lines()
        .filter(|l| l.contains(r#""gaze":"fresh""#))
        .count();
    assert!(fresh > 100, "only {fresh} ticks of fresh gaze at the robot");
    // The window showed the robot's pictures, not the simulated world (whose
    // left view, in the test above, is under 1 % grid-coloured).
    let img = image::open(&shot).expect("no screenshot").to_rgba8();
    let share = grid_like_share(&img, 0, 320);
    eprintln!("left view: {:.0} % grid-coloured", 100.0 * share);
    assert!(
        share > 0.15,
        "the left view shows no camera image ({share})"
    );
    assert_eye_modes("pos", "control mode put back");

    // Without gazexr robot the preview drives the eyes itself, and a
    // gazexr robot started beside it refuses to.
    let (alone_log, alone_trace) = (dir.join("alone.txt"), dir.join("alone.jsonl"));
    let (child, _) = start_traced_preview(&x.display, &config, &alone_trace, 8, &[], &alone_log);
    // Once its head link is up (its encoder port open).
    wait_for_port(&ns, "/gazexr/head/state:i", Duration::from_secs(30));
    let refused = Command::new(BIN)
        .args(["robot", "--exit-after-s", "3", "--config"])
        .arg(&config)
        .output()
        .unwrap();
    // The head hangs for 2 s: the control loop goes on ticking, as its
    // robot link (which goes stale and tries to reconnect) waits on a
    // thread of its own.
    gazexr_test_support::yarp::script("freeze-head");
    let frozen_at = Instant::now();
    sleep(Duration::from_secs(2));
    gazexr_test_support::yarp::script("thaw-head");
    let frozen_s = frozen_at.elapsed().as_secs_f64();
    wait_exit(child, &alone_log);
    let ticks: Vec<f64> = load_trace(&alone_trace).iter().map(|r| r.t_s).collect();
    let worst_gap_s = ticks.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
    eprintln!(
        "preview alone: {} ticks over {:.1} s with the head frozen for {frozen_s:.1} s; \
         longest gap between ticks {:.0} ms",
        ticks.len(),
        ticks.last().unwrap_or(&0.0) - ticks[0],
        1e3 * worst_gap_s
    );
    assert!(
        ticks.last().unwrap_or(&0.0) - ticks[0] > 5.0,
        "the trace does not span the freeze"
    );
    assert!(
        worst_gap_s < 0.1,
        "the control loop stalled for {worst_gap_s:.2} s"
    );
    let refusal = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(1), "{refusal}");
    assert!(
        refusal.contains("a viewer already drives this robot's eyes"),
        "{refusal}"
    );
    let alone = std::fs::read_to_string(&alone_log).unwrap();
    assert!(alone.contains("controller here"), "{alone}");
    assert_eye_modes("pos", "the preview put the modes back");
}

/// Where marker `m`'s disk is in the window's left half (colour within 40
/// per channel, at least 12 pixels).
fn marker_in_left_view(
    img: &image::RgbaImage,
    m: &gazexr_render::sim_cameras::WorldMarker,
) -> Option<(f64, f64)> {
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0usize);
    for (x, y, p) in img.enumerate_pixels() {
        if (x as f64) < VIEW_W && (0..3).all(|c| (p[c] as i32 - m.color[c] as i32).abs() <= 40) {
            sx += x as f64;
            sy += y as f64;
            n += 1;
        }
    }
    (n >= 12).then(|| (sx / n as f64, sy / n as f64))
}

/// DESIGN §8 in the preview: the arrow keys and a right-button drag turn
/// the simulated operator head, the robot's neck follows it, and the
/// world-locked picture stays in the room while the neck catches up: with
/// the neck slowed to 3°/s, still well behind the head, the marker
/// straight ahead of the robot is drawn where the room has it for the
/// turned head (head-locked quads would draw it where the neck points).
#[test]
fn turning_the_head_turns_the_neck_and_the_picture_stays_in_the_room() {
    let Some(x) = xvfb_or_skip("head", 4) else {
        return;
    };
    let o = *gazexr_render::sim_cameras::MARKERS
        .iter()
        .find(|m| m.label == "O")
        .unwrap();
    let dir = temp_dir("preview-head");
    let dir = dir.path();
    let config = write_config(dir, "");
    let mut slow: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&config).unwrap()).unwrap();
    slow["neck"] = serde_json::json!({"max_velocity_deg_s": 3.0});
    std::fs::write(&config, slow.to_string()).unwrap();
    let (trace, log) = (dir.join("trace.jsonl"), dir.join("stderr.txt"));
    let (child, window) = start_traced_preview(&x.display, &config, &trace, 60, &[], &log);
    // The pointer outside the window: no gaze, the eyes stay straight.
    xdotool(&x.display, &["mousemove", "1200", "700"]).expect("mousemove");
    sleep(Duration::from_millis(1500));
    press(&x.display, &window, "h");
    press(&x.display, &window, "p");
    // Three presses of Left: the head 15° to the left.
    for _ in 0..3 {
        press(&x.display, &window, "Left");
    }
    xdotool(&x.display, &["mousemove", "1200", "700"]).expect("mousemove");
    sleep(Duration::from_millis(2000));
    press(&x.display, &window, "p");
    // A right-button drag 100 px to the right: 10° back to the right.
    move_pointer(&x.display, &window, 100, 200);
    xdotool(&x.display, &["mousedown", "3"]).expect("mousedown");
    for dx in (0..=100).step_by(10) {
        let xs = (100 + dx).to_string();
        xdotool(&x.display, &["mousemove", "--window", &window, &xs, "200"]).expect("mousemove");
        sleep(Duration::from_millis(30));
    }
    xdotool(&x.display, &["mouseup", "3"]).expect("mouseup");
    sleep(Duration::from_millis(2000));
    press(&x.display, &window, "Escape");
    wait_exit(child, &log);

    let records = load_trace(&trace);
    let yaw_at = |pick: &dyn Fn(&&TraceRecord) -> bool| {
        records
            .iter()
            .filter(pick)
            .map(|r| (r.head.unwrap().yaw_deg, r.measured_neck.unwrap().yaw_deg))
            .last()
    };
    let turned = yaw_at(&|r| (r.head.unwrap().yaw_deg - 15.0).abs() < 1e-6).expect("head at 15°");
    let (head_end, neck_end) = yaw_at(&|_| true).unwrap();
    eprintln!(
        "after Left x3: head {:.2}, neck {:.2} deg; after the drag: head {head_end:.2}, neck {neck_end:.2} deg",
        turned.0, turned.1
    );
    // Following at its 3°/s: on its way (4 s after the presses), and still
    // well behind the head when shot 2 was taken (2 s after them).
    assert!(turned.1 > 8.0 && turned.1 < 14.5, "the neck at {turned:?}");
    let behind = records
        .iter()
        .filter(|r| (r.head.unwrap().yaw_deg - 15.0).abs() < 1e-6)
        .map(|r| 15.0 - r.measured_neck.unwrap().yaw_deg)
        .fold(0.0, f64::max);
    assert!(behind > 10.0, "the neck was never far behind: {behind}");
    assert!((head_end - 5.0).abs() < 0.5, "the drag: head at {head_end}");
    assert!(neck_end > 2.0, "the neck at {neck_end} after the drag");

    let shot = |n: u32| {
        let path = dir.join(format!("gazexr-preview-{n}.png"));
        image::open(&path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
            .to_rgba8()
    };
    for (n, head_yaw) in [(1, 0.0), (2, 15.0)] {
        let want = left_view_pixel(-head_yaw, 0.0);
        let seen = marker_in_left_view(&shot(n), &o)
            .unwrap_or_else(|| panic!("shot {n}: marker O not found"));
        let off = ((seen.0 - want.0 as f64).powi(2) + (seen.1 - want.1 as f64).powi(2)).sqrt();
        eprintln!(
            "shot {n} (head {head_yaw}°): O at {seen:?}, the room has it at {want:?}: {off:.2} px"
        );
        assert!(off < 3.0, "shot {n}: O {off} px from where the room has it");
    }
}

/// Where a far marker at (`az_deg`, `el_deg`) from the robot is drawn in
/// the left view when the left image is turned by (`az_off`, `el_off`)
/// and rolled by `roll` (rad), the eyes straight: its direction on the
/// quad, rolled about the image centre, turned about the operator's eye
/// (the quad's distance drops out of the direction).
fn tuned_left_pixel(az_deg: f64, el_deg: f64, az_off: f64, el_off: f64, roll: f64) -> (f64, f64) {
    use glam::{DMat3, DVec3};
    let seen = DMat3::from_rotation_y(az_deg.to_radians())
        * DMat3::from_rotation_x(el_deg.to_radians())
        * DVec3::NEG_Z;
    // On the image plane z = −1, then rolled and turned.
    let on_plane = seen / -seen.z;
    let drawn = DMat3::from_rotation_y(az_off)
        * DMat3::from_rotation_x(el_off)
        * DMat3::from_rotation_z(roll)
        * on_plane;
    let (tl, tu) = (FOV_LR_DEG.to_radians().tan(), FOV_UD_DEG.to_radians().tan());
    let (tx, ty) = (drawn.x / -drawn.z, drawn.y / -drawn.z);
    (
        (tx + tl) / (2.0 * tl) * VIEW_W,
        (tu - ty) / (2.0 * tu) * VIEW_H,
    )
}

/// The lab's RPC port (issue: lab RPC): YARP's own `yarp rpc` tunes the
/// running preview as it would the OpenXR headset device: every command
/// round-trips, bad values are refused by name, and what is drawn moves
/// by the angle asked for (screenshots, markers found by colour); the
/// values outlive the run in the view state file.
#[test]
fn yarp_rpc_tunes_the_view_as_the_headset_device_s_commands_do() {
    use gazexr_test_support::yarp::{name_server_address, network, wait_for_port, yarp_rpc};
    let Some(ns) = network("yarp_rpc_tunes_the_view") else {
        return;
    };
    let Some(x) = xvfb_or_skip("lab_rpc", 8) else {
        return;
    };
    let markers = gazexr_render::sim_cameras::MARKERS;
    let marker = |label: &str| *markers.iter().find(|m| m.label == label).unwrap();
    let dir = temp_dir("preview-lab");
    let dir = dir.path();
    let config = write_config(dir, "");
    let mut c: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&config).unwrap()).unwrap();
    let (host, port) = name_server_address();
    c["robot"] = serde_json::json!({
        "local_prefix": "/gazexr-lab",
        "name_server": {"host": host, "port": port}
    });
    std::fs::write(&config, c.to_string()).unwrap();
    let state = dir.join("view-state.json");
    let (trace, log) = (dir.join("trace.jsonl"), dir.join("stderr.txt"));
    let state_arg = state.to_str().unwrap().to_owned();
    let (child, window) = start_traced_preview(
        &x.display,
        &config,
        &trace,
        90,
        &["--view-state", &state_arg],
        &log,
    );
    let rpc = "/gazexr-lab/viewer/rpc:i";
    wait_for_port(&ns, rpc, Duration::from_secs(20));
    // No gaze: the eyes stay straight; no HUD over the markers.
    xdotool(&x.display, &["mousemove", "1200", "700"]).expect("mousemove");
    press(&x.display, &window, "h");
    let call = |cmd: &str| {
        let reply = yarp_rpc(rpc, cmd);
        eprintln!("yarp rpc {cmd} -> {reply}");
        reply
    };
    let shot = |n: u32| {
        press(&x.display, &window, "p");
        sleep(Duration::from_millis(700));
        let path = dir.join(format!("gazexr-preview-{n}.png"));
        image::open(&path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
            .to_rgba8()
    };
    let find = |img: &image::RgbaImage, label: &str| {
        marker_in_left_view(img, &marker(label))
            .unwrap_or_else(|| panic!("marker {label} not found"))
    };
    let off_px = |seen: (f64, f64), want: (f64, f64)| {
        ((seen.0 - want.0).powi(2) + (seen.1 - want.1).powi(2)).sqrt()
    };
    // The numbers of a reply (`-0.8`, `(0.1 0.05)`; YARP prints every digit).
    let nums = |s: &str| -> Vec<f64> {
        s.trim_matches(|c| c == '(' || c == ')')
            .split_whitespace()
            .map(|v| v.parse().unwrap_or_else(|_| panic!("not numbers: {s}")))
            .collect()
    };
    let close = |got: &str, want: &[f64]| {
        let g = nums(got);
        g.len() == want.len() && g.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-12)
    };
    sleep(Duration::from_millis(1500));
    let plain = shot(1);

    // Getters with their units, then every setter round-tripped.
    assert!(close(&call("getEyesZPosition"), &[-0.8]));
    assert_eq!(call("isLeftEyeActive"), "[ok]");
    assert_eq!(call("isRightEyeActive"), "[ok]");
    // headset.ipd_m, the iCub3 default.
    assert!(close(&call("getIPD"), &[0.064]));
    let dims = call("getLeftImageDimensions");
    let w = nums(&dims);
    // w = W·|pz|/fx = 256·0.8/(726.4/4).
    assert!((w[0] - 256.0 * 0.8 / (726.4 / 4.0)).abs() < 1e-9, "{dims}");
    for (set, get, want) in [
        (
            "setLeftImageAnglesOffsets 0.1 0.05",
            "getLeftImageAnglesOffsets",
            &[0.1, 0.05][..],
        ),
        (
            "setRightImageAnglesOffsets -0.02 0.01",
            "getRightImageAnglesOffsets",
            &[-0.02, 0.01],
        ),
        (
            "setRightImageRotation -0.1",
            "getRightImageRotation",
            &[-0.1],
        ),
        (
            "setInterCameraDistance 0.07",
            "getInterCameraDistance",
            &[0.07],
        ),
        ("set_gain 3.5", "get_gain", &[3.5]),
        ("set deadzone_m 0.03", "get deadzone_m", &[0.03]),
        ("set_release_offset_m 0.05", "get_release_offset_m", &[0.05]),
        ("set_release_s 0.4", "get_release_s", &[0.4]),
    ] {
        assert_eq!(call(set), "[ok]", "{set}");
        let got = call(get);
        assert!(close(&got, want), "{get}: {got}, want {want:?}");
    }
    // Refused, by name, and nothing changed.
    let refused = call("setLeftImageAnglesOffsets 0.9 0");
    assert!(
        refused.starts_with("[fail]") && refused.contains("display.image_offsets.left.azimuth_deg"),
        "{refused}"
    );
    let refused = call("setEyesZPosition abc");
    assert!(
        refused.starts_with("[fail]") && refused.contains("must be a number"),
        "{refused}"
    );
    assert!(
        call("setGUIEnabled 0 true").starts_with("[fail]"),
        "no overlays configured"
    );
    assert!(call("noSuchCommand").contains("unknown command"));
    let offsets = call("getLeftImageAnglesOffsets");
    assert!(
        close(&offsets, &[0.1, 0.05]),
        "a refused call changed nothing: {offsets}"
    );
    assert!(call("getGazeState").starts_with("running"));

    // The azimuth and elevation offsets moved the left image by that angle.
    sleep(Duration::from_millis(700));
    let turned = shot(2);
    for label in ["O", "D"] {
        let m = marker(label);
        let want = tuned_left_pixel(m.az_deg, m.el_deg, 0.1, 0.05, 0.0);
        let seen = find(&turned, label);
        let was = find(&plain, label);
        eprintln!("offset: {label} was at {was:?}, now {seen:?}, expected {want:?}");
        assert!(
            off_px(seen, want) < 3.0,
            "{label}: {} px off",
            off_px(seen, want)
        );
        // 0.1 rad is 13.5 px at the middle of this 320 px, 100° view.
        assert!(off_px(seen, was) > 10.0, "{label} did not move");
    }
    // A roll turns the image about its centre.
    assert_eq!(call("setLeftImageAnglesOffsets 0 0"), "[ok]");
    assert_eq!(call("setLeftImageRotation 0.3"), "[ok]");
    assert!(close(&call("getLeftImageRotation"), &[0.3]));
    sleep(Duration::from_millis(700));
    let rolled = shot(3);
    for label in ["O", "D", "C"] {
        let m = marker(label);
        let want = tuned_left_pixel(m.az_deg, m.el_deg, 0.0, 0.0, 0.3);
        let seen = find(&rolled, label);
        eprintln!("roll: {label} at {seen:?}, expected {want:?}");
        assert!(
            off_px(seen, want) < 3.0,
            "{label}: {} px off",
            off_px(seen, want)
        );
    }
    // Twice as far, twice as large: the markers stay where they were.
    assert_eq!(call("setLeftImageRotation 0"), "[ok]");
    assert_eq!(call("setEyesZPosition -1.6"), "[ok]");
    let far = call("getLeftImageDimensions");
    assert!(
        close(&far, &[w[0] * 2.0, w[1] * 2.0]),
        "{far} against {dims}"
    );
    sleep(Duration::from_millis(700));
    let deep = shot(4);
    for label in ["O", "D", "C"] {
        let (seen, was) = (find(&deep, label), find(&plain, label));
        eprintln!("depth 1.6 m: {label} at {seen:?}, at 0.8 m {was:?}");
        assert!(
            off_px(seen, was) < 2.0,
            "{label} moved {} px",
            off_px(seen, was)
        );
    }
    assert_eq!(call("pause"), "[ok]");
    assert!(call("getGazeState").starts_with("paused"));
    press(&x.display, &window, "Escape");
    wait_exit(child, &log);

    // The view's values outlived the run; `gazexr config` prints them.
    let printed = Command::new(BIN)
        .args(["config", "--config"])
        .arg(&config)
        .arg("--view-state")
        .arg(&state)
        .output()
        .unwrap();
    let printed: serde_json::Value = serde_json::from_slice(&printed.stdout).unwrap();
    let d = &printed["display"];
    assert_eq!(d["quad_depth_m"], -1.6);
    assert_eq!(d["inter_camera_distance_m"], 0.07);
    let roll_right = d["image_offsets"]["right"]["roll_deg"].as_f64().unwrap();
    assert!((roll_right - (-0.1f64).to_degrees()).abs() < 1e-9, "{d}");
    // Control values hold for the run only.
    assert_eq!(printed["control"]["gain"], 2.0);
}

/// The window pixel (left view) of headset-frame point `p`, as the left
/// eye (at −ipd/2 on x; the iCub3 default ipd 0.064 m) sees it.
fn left_view_point(p: [f64; 3]) -> (f64, f64) {
    let eye_x = -0.032;
    let az = (-(p[0] - eye_x) / -p[2]).atan().to_degrees();
    let el = (p[1] / -p[2]).atan().to_degrees();
    let (tl, tu) = (FOV_LR_DEG.to_radians().tan(), FOV_UD_DEG.to_radians().tan());
    let (tx, ty) = (-az.to_radians().tan(), el.to_radians().tan());
    (
        (tx + tl) / (2.0 * tl) * VIEW_W,
        (tu - ty) / (2.0 * tu) * VIEW_H,
    )
}

/// The lab's labels and image overlays (issue: lab RPC, item 3): a label
/// written with YARP's own `yarp write` appears where the config puts it
/// in the screenshot, `setLabelEnabled` hides and shows it, and it goes
/// once not refreshed within its timeout; a camera connected to an image
/// overlay's port shows its picture there, the right way up, until its
/// stream stops for longer than its timeout.
#[test]
fn a_label_written_with_yarp_write_shows_and_goes_after_its_timeout() {
    use gazexr_test_support::yarp::{name_server_address, network, wait_for_port, yarp_rpc};
    let Some(ns) = network("a_label_written_with_yarp_write") else {
        return;
    };
    let Some(x) = xvfb_or_skip("labels", 7) else {
        return;
    };
    let dir = temp_dir("preview-labels");
    let dir = dir.path();
    let config = write_config(dir, "");
    let mut c: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&config).unwrap()).unwrap();
    let (host, port) = name_server_address();
    // Off the middle, one to each side: a sign slip in x or y moves them.
    let (label_at, label_size) = ([0.06, 0.2, -0.8], [0.3, 0.06]);
    let (map_at, map_size) = ([-0.06, -0.2, -0.8], [0.2, 0.15]);
    c["robot"] = serde_json::json!({
        "local_prefix": "/gazexr-labels",
        "name_server": {"host": host, "port": port}
    });
    c["overlays"] = serde_json::json!({
        "labels": [{
            "port": "/gazexr-labels/weight:i", "position_m": label_at, "size_m": label_size,
            "text_rgb": [0, 255, 0], "background_rgba": [255, 0, 255, 255], "timeout_s": 3.0
        }],
        "images": [{
            "port": "/gazexr-labels/map:i", "position_m": map_at, "size_m": map_size,
            "width_px": 320, "height_px": 240, "timeout_s": 1.0
        }]
    });
    std::fs::write(&config, c.to_string()).unwrap();
    let (trace, log) = (dir.join("trace.jsonl"), dir.join("stderr.txt"));
    let (child, window) = start_traced_preview(&x.display, &config, &trace, 90, &[], &log);
    let rpc = "/gazexr-labels/viewer/rpc:i";
    for p in [rpc, "/gazexr-labels/weight:i", "/gazexr-labels/map:i"] {
        wait_for_port(&ns, p, Duration::from_secs(20));
    }
    xdotool(&x.display, &["mousemove", "1200", "700"]).expect("mousemove");
    press(&x.display, &window, "h");
    let shot_n = std::cell::Cell::new(0);
    let shot = || {
        shot_n.set(shot_n.get() + 1);
        press(&x.display, &window, "p");
        let path = dir.join(format!("gazexr-preview-{}.png", shot_n.get()));
        // Until the file is there whole.
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            sleep(Duration::from_millis(300));
            match image::open(&path) {
                Ok(img) => return img.to_rgba8(),
                Err(e) if Instant::now() > deadline => panic!("{}: {e}", path.display()),
                Err(_) => {}
            }
        }
    };
    // Shots until `want` holds (what was sent may take a frame or two).
    let shot_until = |want: &dyn Fn(&image::RgbaImage) -> bool, what: &str| {
        let deadline = Instant::now() + Duration::from_secs(6);
        loop {
            let img = shot();
            if want(&img) {
                return img;
            }
            assert!(Instant::now() < deadline, "{what}: not seen within 6 s");
        }
    };
    // The label's magenta background in the left view: count and centre.
    let magenta = |img: &image::RgbaImage| {
        let (mut sx, mut sy, mut n) = (0.0, 0.0, 0usize);
        for (x, y, p) in img.enumerate_pixels() {
            if (x as f64) < VIEW_W && near(p, [255, 0, 255], 30) {
                sx += x as f64;
                sy += y as f64;
                n += 1;
            }
        }
        (n, (sx / n.max(1) as f64, sy / n.max(1) as f64))
    };
    let corner = |at: [f64; 3], size: [f64; 2], sx: f64, sy: f64| {
        left_view_point([
            at[0] + sx * size[0] / 2.0,
            at[1] + sy * size[1] / 2.0,
            at[2],
        ])
    };
    sleep(Duration::from_millis(1500));
    let before = shot();
    assert_eq!(magenta(&before).0, 0, "no label before one is written");

    let yarp_write = |line: &str| {
        gazexr_test_support::yarp::yarp_write(
            "/gazexr-test/writer",
            "/gazexr-labels/weight:i",
            line,
        )
    };
    let want = left_view_point(label_at);
    let (x0, y0) = corner(label_at, label_size, -1.0, 1.0);
    let (x1, y1) = corner(label_at, label_size, 1.0, -1.0);
    let area = (x1 - x0) * (y1 - y0);
    let label_shown = |img: &image::RgbaImage| magenta(img).0 as f64 > 0.6 * area;
    yarp_write("12.5 kg");
    let written = Instant::now();
    let with_label = shot_until(&label_shown, "the label");
    let (n, centre) = magenta(&with_label);
    eprintln!("label: {n} magenta px around {centre:?}, expected {area:.0} px around {want:?}");
    assert!(n as f64 > 0.6 * area, "{n} of {area:.0} px");
    assert!((centre.0 - want.0).abs() < 3.0 && (centre.1 - want.1).abs() < 3.0);
    // The text, in its colour, inside the label.
    let text_px = (x0.ceil() as u32..x1 as u32)
        .flat_map(|x| (y0.ceil() as u32..y1 as u32).map(move |y| (x, y)))
        .filter(|&(x, y)| near(with_label.get_pixel(x, y), [0, 255, 0], 60))
        .count();
    eprintln!("label: {text_px} text px");
    assert!(text_px > 20, "{text_px} text pixels");

    assert_eq!(yarp_rpc(rpc, "setLabelEnabled 0 false"), "[ok]");
    assert_eq!(magenta(&shot()).0, 0, "switched off over RPC");
    assert_eq!(yarp_rpc(rpc, "setLabelEnabled 0 true"), "[ok]");
    assert!(yarp_rpc(rpc, "setLabelEnabled 1 true").starts_with("[fail]"));
    shot_until(&label_shown, "the label on again");

    // Refreshed, it stays past the first message's timeout; not refreshed, it goes.
    yarp_write("13 kg");
    let refreshed = Instant::now();
    // Past the first message's 3 s timeout (the shot is taken at once).
    sleep(Duration::from_millis(3300).saturating_sub(written.elapsed()));
    assert!(
        magenta(&shot()).0 as f64 > 0.6 * area,
        "refreshed: shown {:.1} s after the first message",
        written.elapsed().as_secs_f64()
    );
    sleep(Duration::from_millis(3800).saturating_sub(refreshed.elapsed()));
    let gone = shot();
    eprintln!(
        "label: {} magenta px {:.1} s after the last message",
        magenta(&gone).0,
        refreshed.elapsed().as_secs_f64()
    );
    assert_eq!(magenta(&gone).0, 0, "gone after its 3 s timeout");

    // The image overlay: the fake camera's grid, red growing to the right,
    // green downwards, where the config puts it; gone once the stream stops.
    let (mx0, my0) = corner(map_at, map_size, -1.0, 1.0);
    let (mx1, my1) = corner(map_at, map_size, 1.0, -1.0);
    let at = |img: &image::RgbaImage, u: f64, v: f64| {
        let (x, y) = (mx0 + u * (mx1 - mx0), my0 + v * (my1 - my0));
        img.get_pixel(x as u32, y as u32).0
    };
    let connect = |verb: &str| {
        let st = Command::new("yarp")
            .args([verb, "/icub/cam/left", "/gazexr-labels/map:i"])
            .status()
            .unwrap();
        assert!(st.success(), "yarp {verb}");
    };
    // The grid at u = 0.2 and 0.8 has red 51 and 204; at v = 0.2, 0.8 green 51, 204.
    let grid_there = |img: &image::RgbaImage| {
        let (l, r) = (at(img, 0.2, 0.5), at(img, 0.8, 0.5));
        let (t, b) = (at(img, 0.5, 0.2), at(img, 0.5, 0.8));
        [(l[0], 51), (r[0], 204), (t[1], 51), (b[1], 204)]
            .iter()
            .all(|&(got, want)| (got as i32 - want).abs() < 30)
    };
    connect("connect");
    let with_map = shot_until(&grid_there, "the map");
    connect("disconnect");
    let stopped = Instant::now();
    let (left, right) = (at(&with_map, 0.2, 0.5), at(&with_map, 0.8, 0.5));
    let (top, bottom) = (at(&with_map, 0.5, 0.2), at(&with_map, 0.5, 0.8));
    eprintln!("map: left {left:?} right {right:?} top {top:?} bottom {bottom:?}");
    sleep(Duration::from_millis(1800).saturating_sub(stopped.elapsed()));
    let after = shot();
    let still = [0.2, 0.8]
        .iter()
        .filter(|&&u| {
            let p = at(&after, u, 0.5);
            let q = at(&with_map, u, 0.5);
            (0..3).all(|c| (p[c] as i32 - q[c] as i32).abs() < 10)
        })
        .count();
    assert_eq!(still, 0, "the map is gone 1.8 s after its stream stopped");
    press(&x.display, &window, "Escape");
    wait_exit(child, &log);
}

/// With the controller in `gazexr robot`, the viewer's RPC port passes on
/// the controller's share (issue: lab RPC): the view geometry the gaze is
/// mapped with goes to both, at start (the viewer's config) and on each
/// change; the control values and their getters are the controller's; a
/// controller that is gone is named in the reply.
#[test]
fn a_remote_controller_gets_the_viewer_s_share_of_the_rpc() {
    use gazexr_test_support::yarp::{
        interrupt, name_server_address, network, reset_head_modes, wait_for_port, yarp_rpc,
    };
    let Some(ns) = network("a_remote_controller_gets_the_viewer_s_share") else {
        return;
    };
    // The fake head, one test at a time.
    let _head = gazexr_test_support::yarp::NETWORK
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    let Some(x) = xvfb_or_skip("remote_rpc", 5) else {
        return;
    };
    reset_head_modes();
    let dir = temp_dir("preview-remote-rpc");
    let dir = dir.path();
    let (host, port) = name_server_address();
    let robot_config = dir.join("robot.json");
    let viewer_config = dir.join("viewer.json");
    let common = r#""headset": {"width_px": 320, "height_px": 360},
            "cameras": {"left": {"width_px": 320, "height_px": 240, "fx_px": 227.0, "fy_px": 227.0},
                        "right": {"width_px": 160, "height_px": 120, "fx_px": 113.5, "fy_px": 113.5}}"#;
    // Its own names: the other tests' previews hold /gazexr/viewer/rpc:i.
    let robot = format!(
        r#""robot": {{"kind": "yarp", "home_deg": null, "local_prefix": "/gazexr-remote",
                      "gaze_port": "/gazexr-remote/gaze:i",
                      "name_server": {{"host": "{host}", "port": {port}}}}}"#
    );
    std::fs::write(&robot_config, format!("{{{robot}, {common}}}")).unwrap();
    // The viewer's own offset, which the controller must map the gaze with.
    std::fs::write(
        &viewer_config,
        format!(
            r#"{{{robot}, {common},
                "display": {{"image_offsets": {{"left": {{"azimuth_deg": 3.0, "elevation_deg": 0.0, "roll_deg": 0.0}}}}}}}}"#
        ),
    )
    .unwrap();
    let robot_log = dir.join("robot.txt");
    let mut robot = Command::new(BIN)
        .args(["robot", "--quiet", "--exit-after-s", "60", "--config"])
        .arg(&robot_config)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&robot_log).unwrap())
        .spawn()
        .unwrap();
    let (viewer_rpc, robot_rpc) = ("/gazexr-remote/viewer/rpc:i", "/gazexr-remote/robot/rpc:i");
    wait_for_port(&ns, robot_rpc, Duration::from_secs(20));
    wait_for_port(&ns, "/gazexr-remote/gaze:i", Duration::from_secs(20));
    let (trace, log) = (dir.join("trace.jsonl"), dir.join("stderr.txt"));
    let (child, window) = start_traced_preview(&x.display, &viewer_config, &trace, 60, &[], &log);
    wait_for_port(&ns, viewer_rpc, Duration::from_secs(20));
    let call = |port: &str, cmd: &str| {
        let reply = yarp_rpc(port, cmd);
        eprintln!("yarp rpc {port} {cmd} -> {reply}");
        reply
    };
    let nums = |s: &str| -> Vec<f64> {
        s.trim_matches(|c| c == '(' || c == ')')
            .split_whitespace()
            .map(|v| v.parse().unwrap_or_else(|_| panic!("not numbers: {s}")))
            .collect()
    };
    // At start: the viewer's offset reached the controller.
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let got = nums(&call(robot_rpc, "getLeftImageAnglesOffsets"));
        if (got[0] - 3f64.to_radians()).abs() < 1e-12 {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "the controller's offset is {got:?}"
        );
        sleep(Duration::from_millis(200));
    }
    // On each change: the geometry to both, control values to the controller.
    assert_eq!(call(viewer_rpc, "setRightImageRotation 0.1"), "[ok]");
    for port in [viewer_rpc, robot_rpc] {
        let roll = nums(&call(port, "getRightImageRotation"));
        assert!((roll[0] - 0.1).abs() < 1e-12, "{port}: {roll:?}");
    }
    assert_eq!(call(viewer_rpc, "set_gain 3.5"), "[ok]");
    for port in [robot_rpc, viewer_rpc] {
        assert_eq!(nums(&call(port, "get_gain")), [3.5], "{port}");
    }
    let refused = call(viewer_rpc, "set_deadzone_m 5");
    assert!(
        refused.starts_with("[fail]") && refused.contains("control.deadzone_m"),
        "the controller's refusal: {refused}"
    );
    // resetView: the viewer's start values, for both (not the controller's own).
    assert_eq!(call(viewer_rpc, "setLeftImageAnglesOffsets 0.1 0"), "[ok]");
    assert_eq!(call(viewer_rpc, "resetView"), "[ok]");
    for port in [viewer_rpc, robot_rpc] {
        let got = nums(&call(port, "getLeftImageAnglesOffsets"));
        assert!(
            (got[0] - 3f64.to_radians()).abs() < 1e-12,
            "{port}: {got:?}"
        );
    }
    // The controller gone: the reply says so.
    interrupt(&robot);
    assert!(robot.wait().unwrap().success());
    let gone = call(viewer_rpc, "set_gain 2");
    assert!(
        gone.starts_with("[fail]") && gone.contains("/gazexr-remote/robot/rpc:i did not answer"),
        "{gone}"
    );
    // A new controller (its own config: no offset) gets the viewer's
    // geometry within 2 s, with no call made.
    let mut again = Command::new(BIN)
        .args(["robot", "--quiet", "--exit-after-s", "30", "--config"])
        .arg(&robot_config)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("robot-again.txt")).unwrap())
        .spawn()
        .unwrap();
    wait_for_port(&ns, robot_rpc, Duration::from_secs(20));
    let restarted = Instant::now();
    loop {
        let got = nums(&call(robot_rpc, "getLeftImageAnglesOffsets"));
        if (got[0] - 3f64.to_radians()).abs() < 1e-12 {
            break;
        }
        assert!(
            restarted.elapsed() < Duration::from_secs(8),
            "the new controller's offset is {got:?}"
        );
        sleep(Duration::from_millis(200));
    }
    eprintln!(
        "the new controller had the viewer's offset {:.1} s after its port appeared",
        restarted.elapsed().as_secs_f64()
    );
    assert_eq!(nums(&call(robot_rpc, "getRightImageRotation")), [0.0]);
    assert_eq!(call(viewer_rpc, "set_gain 2"), "[ok]");
    interrupt(&again);
    assert!(again.wait().unwrap().success());
    press(&x.display, &window, "Escape");
    wait_exit(child, &log);
}

/// Homing a real head from the preview (issue: lab RPC, item 4): the
/// preview that commands the fake head itself moves its eyes home at
/// start, again on R and on RPC `home` after the pointer moved them away,
/// and at exit; YARP's `yarp rpc` reads each back. Its robot is a mono
/// one (item 5): one camera port, its picture in both views.
#[test]
fn r_and_rpc_home_move_the_real_eyes_home() {
    use gazexr_test_support::yarp::{
        assert_eye_modes, name_server_address, network, reset_head_modes, wait_for_port,
        yarp_encoders, yarp_rpc,
    };
    let Some(ns) = network("r_and_rpc_home_move_the_real_eyes_home") else {
        return;
    };
    let _head = gazexr_test_support::yarp::NETWORK
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    let Some(x) = xvfb_or_skip("home", 6) else {
        return;
    };
    reset_head_modes();
    let dir = temp_dir("preview-home");
    let dir = dir.path();
    let (host, port) = name_server_address();
    let config = dir.join("config.json");
    let home = [-6.0, 5.0, 3.0];
    std::fs::write(
        &config,
        format!(
            r#"{{"robot": {{"kind": "yarp", "home_deg": [-6.0, 5.0, 3.0], "home_speed_deg_s": 20.0,
                            "local_prefix": "/gazexr-home",
                            "name_server": {{"host": "{host}", "port": {port}}}}},
                "neck": {{"enabled": false}},
                "headset": {{"width_px": 320, "height_px": 360}},
                "cameras": {{"left": {{"width_px": 320, "height_px": 240, "fx_px": 227.0, "fy_px": 227.0}},
                            "right": {{"width_px": 160, "height_px": 120, "fx_px": 113.5, "fy_px": 113.5}},
                            "mono": "left"}}}}"#
        ),
    )
    .unwrap();
    let (trace, log) = (dir.join("trace.jsonl"), dir.join("stderr.txt"));
    let (child, window) = start_traced_preview(
        &x.display,
        &config,
        &trace,
        60,
        &["--robot", "yarp", "--controller", "here"],
        &log,
    );
    wait_for_port(&ns, "/gazexr-home/viewer/rpc:i", Duration::from_secs(30));
    wait_for_port(&ns, "/gazexr-home/head/state:i", Duration::from_secs(30));
    let off_home = |q: &[f64]| {
        (0..3)
            .map(|k| (q[3 + k] - home[k]).abs())
            .fold(0.0, f64::max)
    };
    let settle = |what: &str| {
        let deadline = Instant::now() + Duration::from_secs(8);
        loop {
            let q = yarp_encoders();
            if off_home(&q) < 0.5 {
                eprintln!("{what}: home, {:?}", &q[3..6]);
                return;
            }
            assert!(Instant::now() < deadline, "{what}: not home: {q:?}");
            sleep(Duration::from_millis(200));
        }
    };
    settle("at start");
    let (px, py) = left_view_pixel(UP_LEFT_DEG.0, UP_LEFT_DEG.1);
    let look_away = |what: &str| {
        move_pointer(&x.display, &window, px, py);
        sleep(Duration::from_millis(2500));
        let q = yarp_encoders();
        eprintln!("{what}: the pointer moved the eyes to {:?}", &q[3..6]);
        assert!(off_home(&q) > 3.0, "{what}: the eyes did not move: {q:?}");
        // The pointer out of the window: no gaze, the eyes hold.
        xdotool(&x.display, &["mousemove", "1200", "700"]).expect("mousemove");
        sleep(Duration::from_millis(800));
    };
    look_away("before R");
    press(&x.display, &window, "r");
    settle("after R");
    look_away("before RPC home");
    assert_eq!(yarp_rpc("/gazexr-home/viewer/rpc:i", "home"), "[ok]");
    settle("after RPC home");
    look_away("before exit");
    // A mono robot over YARP (cameras.mono left): only the left camera's
    // port is opened, and both eyes show its grid.
    press(&x.display, &window, "h");
    press(&x.display, &window, "p");
    sleep(Duration::from_millis(800));
    let shot = dir.join("gazexr-preview-1.png");
    let img = image::open(&shot).expect("a screenshot").to_rgba8();
    let (left_share, right_share) = (
        grid_like_share(&img, 0, 320),
        grid_like_share(&img, 320, 320),
    );
    eprintln!(
        "mono left: {:.0} % and {:.0} % of the two views grid-coloured",
        100.0 * left_share,
        100.0 * right_share
    );
    assert!(left_share > 0.15 && right_share > 0.15);
    assert!(ns.query("/gazexr-home/cam/left:i").is_ok());
    assert!(
        ns.query("/gazexr-home/cam/right:i").is_err(),
        "the right camera's port was opened"
    );
    press(&x.display, &window, "Escape");
    wait_exit(child, &log);
    let q = yarp_encoders();
    eprintln!("after exit: {:?}", &q[3..6]);
    assert!(off_home(&q) < 0.5, "not home after exit: {q:?}");
    assert_eye_modes("pos", "the modes found went back");
}

/// DESIGN §11 end to end: `gazexr robot` codes the fake cameras (H.264,
/// foveated by the preview's gaze) and sends them sealed over UDP through
/// an impairment proxy that loses 5 % of the datagrams each way; the
/// preview shows them (its quads posed by the angles that came with each
/// frame) and keeps showing new ones; forged and replayed datagrams are
/// dropped and counted.
#[test]
fn the_cameras_cross_the_lossy_video_link_sealed_and_foveated() {
    use gazexr_test_support::yarp::{interrupt, name_server_address, network, wait_for_port};
    use gazexr_video::proxy::{Impairment, ImpairmentProxy, ProxyConfig};
    let Some(ns) = network("the_cameras_cross_the_lossy_video_link_sealed_and_foveated") else {
        return;
    };
    let _head = gazexr_test_support::yarp::NETWORK
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    let Some(x) = xvfb_or_skip("video_link", 10) else {
        return;
    };
    gazexr_test_support::yarp::reset_head_modes();
    let dir = temp_dir("video-link");
    let dir = dir.path();
    let key = gazexr_test_support::write_key_file(dir);
    const VIDEO_PORT: u16 = 10131;
    // One datagram in five that gets through comes again 50 ms later (one
    // in two of the viewer's few: hellos, and requests that parity spares
    // it): a replay by someone on the path, which the seal must refuse.
    let lossy = Impairment {
        delay: Duration::from_millis(2),
        jitter: Duration::from_millis(1),
        loss: 0.05,
        replay: 0.2,
        ..Impairment::default()
    };
    let proxy = ImpairmentProxy::start(
        "127.0.0.1:0".parse().unwrap(),
        format!("127.0.0.1:{VIDEO_PORT}").parse().unwrap(),
        ProxyConfig {
            to_upstream: Impairment {
                replay: 0.5,
                ..lossy
            },
            ..ProxyConfig::symmetric(lossy, 7)
        },
    )
    .expect("the impairment proxy");
    let (host, port) = name_server_address();
    let config = dir.join("config.json");
    std::fs::write(
        &config,
        format!(
            r#"{{"robot": {{"kind": "yarp", "home_deg": null, "name_server": {{"host": "{host}", "port": {port}}},
                           "gaze_key_file": "{}"}},
                "headset": {{"width_px": 320, "height_px": 360}},
                "cameras": {{"left": {{"width_px": 320, "height_px": 240, "fx_px": 227.0, "fy_px": 227.0}},
                            "right": {{"width_px": 160, "height_px": 120, "fx_px": 113.5, "fy_px": 113.5}}}},
                "link": {{"video": "h264", "video_port": {VIDEO_PORT},
                          "video_address": "{}", "bitrate_bps": 400000}}}}"#,
            key.display(),
            proxy.listen_addr()
        ),
    )
    .unwrap();
    let robot_log = dir.join("robot.txt");
    let robot = Command::new(BIN)
        .args(["robot", "--exit-after-s", "40", "--config"])
        .arg(&config)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&robot_log).unwrap())
        .spawn()
        .unwrap();
    wait_for_port(&ns, "/gazexr/gaze:i", Duration::from_secs(20));
    // A stranger's datagrams at the robot's video port, while it runs.
    let stranger = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let forge = std::thread::spawn(move || {
        // Well framed (the link's header: magic, version, sealed, a session
        // and a counter), a body and a tag made up: only the tag betrays them.
        for i in 0..40u64 {
            let mut forged = b"GZXV\x01\x01".to_vec();
            forged.extend_from_slice(&0x5eed_u64.to_le_bytes());
            forged.extend_from_slice(&i.to_le_bytes());
            forged.extend((0..116).map(|k| (k as u8).wrapping_mul(31) ^ i as u8));
            let _ = stranger.send_to(&forged, ("127.0.0.1", VIDEO_PORT));
            sleep(Duration::from_millis(100));
        }
    });
    let (_trace, shot, log) = run_looking_up_left(&x.display, dir, &config);
    forge.join().unwrap();
    interrupt(&robot);
    let status = robot.wait_with_output().unwrap().status;
    let robot_text = std::fs::read_to_string(&robot_log).unwrap_or_default();
    assert!(status.success(), "gazexr robot: {robot_text}");
    let counts = proxy.stop();
    let preview_log = std::fs::read_to_string(&log).unwrap();
    assert!(preview_log.contains("controller remote"), "{preview_log}");
    assert!(preview_log.contains("video: H.264 from"), "{preview_log}");
    // The robot's status lines: what the viewer says it showed, each second.
    let shown = gazexr_test_support::counts_after(&robot_text, "viewer showed ");
    let newest = |after: &str| {
        gazexr_test_support::counts_after(&robot_text, after)
            .into_iter()
            .max()
            .unwrap_or(0)
    };
    let (forged, replayed) = (newest("refused "), newest(" forged "));
    eprintln!(
        "video link at 5 % loss: the viewer showed {shown:?} frames by each status line; \
         {forged} forged and {replayed} replayed datagrams refused; proxy {counts:?}"
    );
    if let Some(line) = robot_text.lines().rfind(|l| l.contains(" video ")) {
        eprintln!("gazexr robot's last status line: {line}");
    }
    // New frames through the loss (two cameras at the fake grabbers'
    // rate): the count grows over every two seconds. (A status line
    // repeats the count when the viewer's hello, which carries it, was
    // lost on the way: the proxy loses 5 % that way too.)
    assert!(
        shown.len() >= 4 && shown.windows(3).all(|w| w[2] > w[0]),
        "the viewer's shown frames {shown:?}\n{robot_text}"
    );
    assert!(
        forged >= 30,
        "forged datagrams refused: {forged}\n{robot_text}"
    );
    // The viewer's replayed hellos and requests, refused by the robot's
    // seal (those after its last status line are not counted there).
    assert!(counts.to_upstream.replayed >= 3, "{counts:?}");
    assert!(
        replayed >= 1 && replayed <= counts.to_upstream.replayed,
        "replayed datagrams refused: {replayed}\n{robot_text}"
    );
    // The window showed the robot's pictures through the link.
    let img = image::open(&shot).expect("no screenshot").to_rgba8();
    let share = grid_like_share(&img, 0, 320);
    eprintln!(
        "left view over the video link: {:.0} % grid-coloured",
        100.0 * share
    );
    assert!(
        share > 0.15,
        "the left view shows no camera image ({share})\n{preview_log}"
    );
}
