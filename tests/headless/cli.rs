//! The `gazexr` binary as a user runs it: sim, replay, config, help.

use std::process::{Command, Output};

use gazexr::trace::TraceRecord;
use gazexr_test_support::temp_dir;

fn gazexr(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gazexr"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

#[test]
fn sim_trace_replays_to_the_same_commands_through_the_binary() {
    let dir = temp_dir("cli-replay");
    let dir = dir.path();
    let trace = dir.join("sim.jsonl");
    let replayed = dir.join("replayed.jsonl");
    let out = gazexr(&["sim", "--trace", trace.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let summary = text(&out.stdout);
    assert!(summary.contains("world-lock"), "{summary}");
    let out = gazexr(&[
        "replay",
        trace.to_str().unwrap(),
        "--out",
        replayed.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let a = std::fs::read_to_string(&trace).unwrap();
    let b = std::fs::read_to_string(&replayed).unwrap();
    assert_eq!(a.lines().count(), b.lines().count());
    for (n, (x, y)) in a.lines().zip(b.lines()).enumerate() {
        let x = TraceRecord::parse_line(x, n + 1).unwrap();
        let y = TraceRecord::parse_line(y, n + 1).unwrap();
        assert_eq!(x.command, y.command);
        assert_eq!(x.deadzone, y.deadzone);
        assert_eq!(x.hit_px, y.hit_px);
    }
}

#[test]
fn a_malformed_replay_line_names_its_line_and_field() {
    let dir = temp_dir("cli-malformed");
    let dir = dir.path();
    let input = dir.join("bad.jsonl");
    let good = r#"{"t_s": 0.0, "gaze": {"left": null, "right": null}, "measured": {"tilt_deg": 0, "version_deg": 0, "vergence_deg": 0}}"#;
    let bad = r#"{"t_s": 0.01, "gaze": {"left": {"origin_m": [0, 0, 0], "direction": [0, "x", -1]}, "right": null}, "measured": {"tilt_deg": 0, "version_deg": 0, "vergence_deg": 0}}"#;
    std::fs::write(&input, format!("{good}\n{good}\n{bad}\n")).unwrap();
    let out = gazexr(&["replay", input.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let err = text(&out.stderr);
    assert!(
        err.contains("line 3: gaze.left.direction[1]: invalid type"),
        "{err}"
    );
    assert!(out.stdout.is_empty(), "nothing is written from a bad input");

    std::fs::write(
        &input,
        format!("{good}\n{{\"t_s\": 0.02, \"gaze\": {{}}}}\n"),
    )
    .unwrap();
    let err = text(&gazexr(&["replay", input.to_str().unwrap()]).stderr);
    assert!(
        err.contains("line 2: (line): missing field `measured`"),
        "{err}"
    );

    std::fs::write(&input, "{\"t_s\": 0.0,\n").unwrap();
    let out = gazexr(&["replay", input.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out.stderr).contains("line 1: not valid JSON"),
        "{}",
        text(&out.stderr)
    );
}

#[test]
fn a_bad_config_stops_everything_with_exit_code_2() {
    let dir = temp_dir("cli-config");
    let dir = dir.path();
    let config = dir.join("bad.json");
    std::fs::write(&config, r#"{"cameras": {"left": {"fx_px": -3}}}"#).unwrap();
    let plot = dir.join("never.png");
    let out = gazexr(&[
        "sim",
        "--config",
        config.to_str().unwrap(),
        "--plot",
        plot.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let err = text(&out.stderr);
    assert!(
        err.contains("cameras.left.fx_px: must be > 0, got -3"),
        "{err}"
    );
    assert!(!plot.exists(), "nothing runs on a bad config");
}

#[test]
fn sim_plot_is_a_picture_of_the_run() {
    let dir = temp_dir("cli-plot");
    let dir = dir.path();
    let plot = dir.join("sim.png");
    let out = gazexr(&["sim", "--plot", plot.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let img = image::open(&plot).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), (1200, 2100));
    // The series colours are drawn (blue, red), and text (dark pixels).
    let count = |rgb: [u8; 3]| img.pixels().filter(|p| p.0 == rgb).count();
    assert!(count([31, 119, 180]) > 2000, "blue series");
    assert!(count([214, 39, 40]) > 2000, "red series");
    assert!(
        img.pixels().filter(|p| p.0.iter().all(|c| *c < 60)).count() > 2000,
        "labels"
    );
}

#[test]
fn help_explains_the_commands() {
    let out = gazexr(&["--help"]);
    let help = text(&out.stdout);
    for word in ["sim", "replay", "robot", "headset", "preview", "--config"] {
        assert!(help.contains(word), "{help}");
    }
    let help = text(&gazexr(&["robot", "--help"]).stdout);
    for word in ["gaze port", "scenario:FILE", "--exit-after-s", "yarp.conf"] {
        assert!(help.contains(word), "{help}");
    }
    let help = text(&gazexr(&["headset", "--help"]).stdout);
    assert!(
        help.contains("--robot") && help.contains("--controller"),
        "{help}"
    );
    let help = text(&gazexr(&["sim", "--help"]).stdout);
    assert!(
        help.contains("--scenario") && help.contains("azimuth"),
        "{help}"
    );
}

#[test]
fn a_custom_scenario_runs_and_a_bad_one_is_named() {
    let dir = temp_dir("cli-scenario");
    let dir = dir.path();
    let good = dir.join("good.json");
    std::fs::write(
        &good,
        r#"{"duration_s": 4.0, "fixations": [{"t_s": 0.0, "azimuth_deg": -10.0, "elevation_deg": 5.0, "distance_m": 0.6}], "blinks": [{"t_s": 1.0, "duration_s": 0.1}]}"#,
    )
    .unwrap();
    let out = gazexr(&["sim", "--scenario", good.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let bad = dir.join("bad.json");
    std::fs::write(&bad, r#"{"duration_s": 4.0, "fixations": [{"t_s": 0.0, "azimuth_deg": 100.0, "elevation_deg": 5.0}]}"#).unwrap();
    let out = gazexr(&["sim", "--scenario", bad.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out.stderr).contains("fixations[0].azimuth_deg: must be within ±90, got 100"),
        "{}",
        text(&out.stderr)
    );
}

#[test]
fn a_remote_controller_needs_the_real_robot_and_bad_robot_flags_are_named() {
    let out = gazexr(&["preview", "--controller", "remote"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(text(&out.stderr).contains("--controller remote needs --robot yarp"));
    let out = gazexr(&["headset", "--robot", "real"]);
    assert_eq!(out.status.code(), Some(2), "clap's usage error");
    assert!(
        text(&out.stderr).contains("'real'"),
        "{}",
        text(&out.stderr)
    );
    let out = gazexr(&["headset", "--hud"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(text(&out.stderr).contains("--hud needs --layers projection"));
    let out = gazexr(&["robot", "--exit-after-s=-1"]);
    assert!(!out.status.success());
    assert!(text(&out.stderr).contains("--exit-after-s"));
}

/// A trace from a combined tracker recorded before gazexr split its ray (the
/// same ray for both eyes, from between them) replays with a ray from each
/// eye: the hits agree, and vergence is not driven toward the quad depth.
#[test]
fn a_recorded_combined_ray_replays_split_into_per_eye_rays() {
    let dir = temp_dir("cli-combined");
    let input = dir.path().join("combined.jsonl");
    // 10° left, far, with the eyes at zero, for 1.5 s (past the 0.5 s release).
    let (s, c) = 10f64.to_radians().sin_cos();
    let lines: Vec<String> = (0..150)
        .map(|i| {
            let ray = format!(r#"{{"origin_m": [0, 0, 0], "direction": [{}, 0, {}]}}"#, -s, -c);
            format!(
                r#"{{"t_s": {}, "gaze": {{"left": {ray}, "right": {ray}}}, "measured": {{"tilt_deg": 0, "version_deg": 0, "vergence_deg": 0}}}}"#,
                i as f64 * 0.01
            )
        })
        .collect();
    std::fs::write(&input, lines.join("\n") + "\n").unwrap();
    let out = gazexr(&["replay", input.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let last = text(&out.stdout).lines().last().map(str::to_owned).unwrap();
    let last = TraceRecord::parse_line(&last, 150).unwrap();
    let (l, r) = (last.hit_m.left.unwrap(), last.hit_m.right.unwrap());
    let command = last.command.unwrap();
    eprintln!("combined ray replayed: hits {l:?} {r:?}, command {command:?}");
    assert!((l[0] - r[0]).abs() < 0.01, "hits disagree: {l:?} {r:?}");
    assert!(command.vergence_deg_s.abs() < 1.0, "{command:?}");
    assert!(
        command.version_deg_s < -5.0,
        "the eyes turn left: {command:?}"
    );
    // The record keeps the rays it was given.
    assert_eq!(last.gaze.left, last.gaze.right);
}

/// A trace cut by a kill mid-write ends in a partial line without its
/// newline: replay warns, skips it and keeps the rest (exit 0). A bad
/// line in the middle is still refused.
#[test]
fn a_trace_cut_mid_line_replays_all_but_that_line() {
    let dir = temp_dir("cli-cut");
    let input = dir.path().join("cut.jsonl");
    let good = r#"{"t_s": 0.0, "gaze": {"left": null, "right": null}, "measured": {"tilt_deg": 0, "version_deg": 0, "vergence_deg": 0}}"#;
    let cut = &good[..good.len() / 2];
    std::fs::write(&input, format!("{good}\n{good}\n{cut}")).unwrap();
    let out = gazexr(&["replay", input.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    assert_eq!(text(&out.stdout).lines().count(), 2);
    assert!(
        text(&out.stderr).contains("skipping line 3, cut short"),
        "{}",
        text(&out.stderr)
    );
    // The same partial line in the middle: refused, naming it.
    std::fs::write(&input, format!("{good}\n{cut}\n{good}\n")).unwrap();
    let out = gazexr(&["replay", input.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out.stderr).contains("line 2"),
        "{}",
        text(&out.stderr)
    );
}

/// A non-finite reading is written as null and replays as one: the eyes
/// are told to stay still, as the live loop did.
#[test]
fn a_non_finite_reading_replays_to_a_zero_command() {
    let dir = temp_dir("cli-nan");
    let input = dir.path().join("nan.jsonl");
    let ray = r#"{"origin_m": [-0.032, 0, 0], "direction": [-0.4, 0.2, -1]}"#;
    let lines: Vec<String> = (0..100)
        .map(|i| {
            let tilt = if i == 99 { "null".to_owned() } else { "0".to_owned() };
            format!(
                r#"{{"t_s": {}, "gaze": {{"left": {ray}, "right": null}}, "measured": {{"tilt_deg": {tilt}, "version_deg": 0, "vergence_deg": 0}}}}"#,
                i as f64 * 0.01
            )
        })
        .collect();
    std::fs::write(&input, lines.join("\n") + "\n").unwrap();
    let out = gazexr(&["replay", input.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let replayed: Vec<TraceRecord> = text(&out.stdout)
        .lines()
        .enumerate()
        .map(|(n, l)| TraceRecord::parse_line(l, n + 1).unwrap())
        .collect();
    assert_eq!(replayed.len(), 100);
    let last = replayed.last().unwrap();
    assert!(last.measured.tilt_deg.is_nan());
    let c = last.command.unwrap();
    assert_eq!(
        (c.tilt_deg_s, c.version_deg_s, c.vergence_deg_s),
        (0.0, 0.0, 0.0)
    );
    // The tick before, with a finite reading, moved the eyes.
    assert_ne!(replayed[98].command.unwrap().version_deg_s, 0.0);
    // A missing angle is still an error (only a null one reads as NaN).
    std::fs::write(
        &input,
        r#"{"t_s": 0, "gaze": {"left": null, "right": null}, "measured": {"tilt_deg": 0, "version_deg": 0}}
"#,
    )
    .unwrap();
    let out = gazexr(&["replay", input.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out.stderr).contains("vergence_deg"),
        "{}",
        text(&out.stderr)
    );
}

/// A scenario's blink and expressions drive the simulated head's face
/// (DESIGN §9): the eyelid is asked shut over the blink and open after,
/// the mouth shows `hap` for the smile and `sur` for the open mouth; the
/// trace keeps the operator's face, and `replay` gives the same face again.
#[test]
fn a_scenario_s_face_reaches_the_simulated_head_and_replays() {
    let dir = temp_dir("cli-face");
    let dir = dir.path();
    let scenario = dir.join("face.json");
    std::fs::write(
        &scenario,
        r#"{"duration_s": 3.0,
            "fixations": [{"t_s": 0.0, "azimuth_deg": 5.0, "elevation_deg": 0.0}],
            "blinks": [{"t_s": 0.8, "duration_s": 0.3}],
            "face": [{"t_s": 1.5, "smile": 0.7}, {"t_s": 2.2, "smile": 0.7, "jaw_open": 0.6}]}"#,
    )
    .unwrap();
    let (trace, replayed) = (dir.join("face.jsonl"), dir.join("replayed.jsonl"));
    let out = gazexr(&[
        "sim",
        "--scenario",
        scenario.to_str().unwrap(),
        "--trace",
        trace.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let records: Vec<TraceRecord> = std::fs::read_to_string(&trace)
        .unwrap()
        .lines()
        .enumerate()
        .map(|(n, l)| TraceRecord::parse_line(l, n + 1).unwrap())
        .collect();
    let face_at = |t: f64| {
        let r = records.iter().find(|r| r.t_s >= t - 1e-9).unwrap();
        (r.face.clone().expect("the simulated face is traced"), r)
    };
    // Shut by 0.2 s into the blink (the law's 10/s), open 0.3 s after it.
    let (shut, r) = face_at(1.0);
    assert!(shut.eyelid_closed > 0.99, "{shut:?}");
    assert_eq!(
        r.operator_face.as_ref().unwrap().signals["openness_left"],
        0.0
    );
    assert!(face_at(0.7).0.eyelid_closed < 1e-9);
    assert!(face_at(1.4).0.eyelid_closed < 1e-9);
    let mouth = |t: f64| face_at(t).0.expression.expect("expressions chosen")[2].clone();
    assert_eq!(
        (mouth(1.4), mouth(1.6), mouth(2.3)),
        ("neu".into(), "hap".into(), "sur".into())
    );
    let out = gazexr(&[
        "replay",
        trace.to_str().unwrap(),
        "--out",
        replayed.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let again: Vec<TraceRecord> = std::fs::read_to_string(&replayed)
        .unwrap()
        .lines()
        .enumerate()
        .map(|(n, l)| TraceRecord::parse_line(l, n + 1).unwrap())
        .collect();
    assert_eq!(records.len(), again.len());
    for (x, y) in records.iter().zip(&again) {
        assert_eq!(x.face, y.face, "at {} s", x.t_s);
        assert_eq!(x.operator_face, y.operator_face);
    }
}
