//! `gazexr snapshot` end to end: the five files, and a layers.json that
//! says what docs/design.md §7 says it must (both views, eq. 2 poses, sizes).

use crate::support::*;
use serde_json::Value;

use gazexr_core::{Eye, JointAngles};

#[test]
fn snapshot_writes_pngs_and_layers_json() {
    if gpu_or_skip("snapshot_writes_pngs_and_layers_json").is_none() {
        return;
    }
    let dir = gazexr_test_support::temp_dir("snapshot-cli");
    let dir = dir.path();
    let config = small_config();
    let config_path = dir.join("config.json");
    std::fs::write(
        &config_path,
        r#"{"headset": {"width_px": 320, "height_px": 360},
            "cameras": {"left": {"width_px": 256, "height_px": 192, "fx_px": 181.6, "fy_px": 182.175},
                        "right": {"width_px": 256, "height_px": 192, "fx_px": 186.625, "fy_px": 187.825, "cx_px": 120}}}"#,
    )
    .unwrap();
    let out = dir.join("out");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_gazexr"))
        .args(["snapshot", "--joints", "12,-18,6", "--config"])
        .arg(&config_path)
        .arg("--out")
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success(), "gazexr snapshot failed: {status}");
    for (name, size) in [
        ("left.png", (320, 360)),
        ("right.png", (320, 360)),
        ("camera-left.png", (256, 192)),
        ("camera-right.png", (256, 192)),
    ] {
        let img = image::open(out.join(name)).unwrap();
        assert_eq!((img.width(), img.height()), size, "{name}");
    }
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("layers.json")).unwrap()).unwrap();
    assert_eq!(json["joints"]["tilt_deg"], 12.0);
    assert_eq!(json["joints"]["version_deg"], -18.0);
    assert_eq!(json["joints"]["vergence_deg"], 6.0);
    let views = json["views"].as_array().unwrap();
    assert_eq!(views.len(), 2);
    assert_eq!(views[0]["eye"], "left");
    assert_eq!(views[1]["headset_from_view"][0][3], 0.032);
    assert_eq!(views[0]["fov_deg"]["left"], -50.0);
    assert_eq!(views[0]["width_px"], 320);

    let mut rig = config.rig();
    rig.cameras.right.cx_px = 120.0;
    let angles = JointAngles::new(12.0, -18.0, 6.0).to_eye_angles();
    let layers = json["layers"].as_array().unwrap();
    assert_eq!(layers.len(), 2);
    for (layer, eye) in layers.iter().zip(Eye::BOTH) {
        assert_eq!(layer["name"], format!("camera-{}", eye.name()));
        assert_eq!(
            layer["space"], "local",
            "world-locked: the simulated head has a neck"
        );
        assert_eq!(layer["eye_visibility"], eye.name());
        let pose = rig.headset_from_quad(eye, &angles);
        let m = &layer["headset_from_layer"];
        for i in 0..3 {
            let row = pose.matrix3.row(i);
            for (j, want) in [row.x, row.y, row.z, pose.translation[i]]
                .into_iter()
                .enumerate()
            {
                let got = m[i][j].as_f64().unwrap();
                assert!(
                    (got - want).abs() < 1e-12,
                    "{eye:?} [{i}][{j}]: {got} vs {want}"
                );
            }
        }
        assert_eq!(m[3], serde_json::json!([0.0, 0.0, 0.0, 1.0]));
        let size = rig.quad_size_m(eye);
        assert!((layer["size_m"][0].as_f64().unwrap() - size.x).abs() < 1e-12);
        assert!((layer["size_m"][1].as_f64().unwrap() - size.y).abs() < 1e-12);
    }
}

/// `gazexr snapshot` with `config` and joints 12,-18,6: both eye views.
fn snapshot_views(
    dir: &std::path::Path,
    config: &str,
) -> (image::RgbaImage, image::RgbaImage, Value) {
    let config_path = dir.join("config.json");
    std::fs::write(&config_path, config).unwrap();
    let out = dir.join("out");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_gazexr"))
        .args(["snapshot", "--joints", "12,-18,6", "--config"])
        .arg(&config_path)
        .arg("--out")
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success(), "gazexr snapshot failed: {status}");
    let view = |name: &str| image::open(out.join(name)).unwrap().to_rgba8();
    let json =
        serde_json::from_str(&std::fs::read_to_string(out.join("layers.json")).unwrap()).unwrap();
    (view("left.png"), view("right.png"), json)
}

/// Mean absolute difference of two images, per channel (0-255).
fn mean_diff(a: &image::RgbaImage, b: &image::RgbaImage) -> f64 {
    let sum: u64 = a
        .as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(x, y)| (*x as i64 - *y as i64).unsigned_abs())
        .sum();
    sum as f64 / a.as_raw().len() as f64
}

/// A one-camera robot (`cameras.mono`): both eyes are shown the right
/// camera's image, each quad posed from that camera before its own eye;
/// with the quads as far apart as the operator's eyes, the two views are
/// the same picture. With two cameras (vergence 6°, other focal lengths)
/// they differ.
#[test]
fn a_mono_robot_shows_its_one_camera_to_both_eyes() {
    if gpu_or_skip("a_mono_robot_shows_its_one_camera_to_both_eyes").is_none() {
        return;
    }
    let dir = gazexr_test_support::temp_dir("snapshot-mono");
    let config = |mono: &str| {
        format!(
            r#"{{"headset": {{"width_px": 320, "height_px": 360}},
                "display": {{"inter_camera_distance_m": 0.064}},
                "cameras": {{"left": {{"width_px": 256, "height_px": 192, "fx_px": 181.6, "fy_px": 182.175}},
                            "right": {{"width_px": 256, "height_px": 192, "fx_px": 200.0, "fy_px": 200.0}},
                            "mono": {mono}}}}}"#
        )
    };
    let (left, right, json) = snapshot_views(dir.path(), &config(r#""right""#));
    let mono = mean_diff(&left, &right);
    let (l2, r2, _) = snapshot_views(dir.path(), &config("null"));
    let stereo = mean_diff(&l2, &r2);
    eprintln!("mean |left − right| per channel: mono {mono:.3}, two cameras {stereo:.3}");
    assert!(mono < 0.5, "mono views differ by {mono}");
    assert!(
        stereo > 5.0 * mono.max(0.2),
        "two cameras' views too alike: {stereo}"
    );
    // Both quads are the right camera's size: W·|pz|/fx = 256·0.8/200.
    for layer in json["layers"].as_array().unwrap() {
        let w = layer["size_m"][0].as_f64().unwrap();
        assert!((w - 256.0 * 0.8 / 200.0).abs() < 1e-9, "{layer}");
    }
}

/// `--eyelid 0.5`: the simulated eyelid hides the top and bottom quarter
/// of each camera image (DESIGN §9), in its own grey, and the world shows
/// between; the eye view shows it too, over the camera's quad.
#[test]
fn snapshot_eyelid_covers_the_camera_image_from_both_edges() {
    if gpu_or_skip("snapshot_eyelid_covers_the_camera_image_from_both_edges").is_none() {
        return;
    }
    use gazexr_render::sim_cameras::EYELID_SRGB8;
    let dir = gazexr_test_support::temp_dir("snapshot-eyelid");
    let dir = dir.path();
    let config_path = dir.join("config.json");
    std::fs::write(
        &config_path,
        r#"{"headset": {"width_px": 320, "height_px": 360},
            "cameras": {"left": {"width_px": 256, "height_px": 192, "fx_px": 181.6, "fy_px": 182.175},
                        "right": {"width_px": 256, "height_px": 192, "fx_px": 181.6, "fy_px": 182.175}}}"#,
    )
    .unwrap();
    let shot = |eyelid: &str, name: &str| {
        let out = dir.join(name);
        let result = std::process::Command::new(env!("CARGO_BIN_EXE_gazexr"))
            .args(["snapshot", "--eyelid", eyelid, "--config"])
            .arg(&config_path)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        (out, result)
    };
    let (out, result) = shot("0.5", "half");
    assert!(
        result.status.success(),
        "{}",
        String::from_utf8_lossy(&result.stderr)
    );
    let (open_dir, _) = shot("0", "open");
    for eye in ["left", "right"] {
        let cam = image::open(out.join(format!("camera-{eye}.png")))
            .unwrap()
            .to_rgba8();
        let open = image::open(open_dir.join(format!("camera-{eye}.png")))
            .unwrap()
            .to_rgba8();
        let lid_row = |y: u32| (0..cam.width()).all(|x| close(rgb(&cam, x, y), EYELID_SRGB8, 2));
        // 192 rows: 0–47 and 144–191 are the lid, 48–143 the world as when open.
        for y in [0, 20, 47, 144, 170, 191] {
            assert!(lid_row(y), "{eye}: row {y} is not the eyelid");
        }
        for y in [48, 96, 143] {
            assert!(!lid_row(y), "{eye}: row {y} is the eyelid");
            for x in 0..cam.width() {
                assert_eq!(
                    rgb(&cam, x, y),
                    rgb(&open, x, y),
                    "{eye}: ({x}, {y}) changed"
                );
            }
        }
        // The eye view: its centre shows the world, its quad's top the lid.
        let view = image::open(out.join(format!("{eye}.png")))
            .unwrap()
            .to_rgba8();
        let lid_pixels = view
            .pixels()
            .filter(|p| close([p[0], p[1], p[2]], EYELID_SRGB8, 3))
            .count();
        let open_view = image::open(open_dir.join(format!("{eye}.png")))
            .unwrap()
            .to_rgba8();
        let lid_when_open = open_view
            .pixels()
            .filter(|p| close([p[0], p[1], p[2]], EYELID_SRGB8, 3))
            .count();
        assert!(
            lid_pixels > 20 * lid_when_open.max(1) && lid_pixels > 5000,
            "{eye}: {lid_pixels} lid-grey pixels in the view, {lid_when_open} open"
        );
    }
    let bad = shot("1.5", "bad").1;
    assert_eq!(bad.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains("1.5 is outside 0 (open) to 1 (shut)"),
        "{}",
        String::from_utf8_lossy(&bad.stderr)
    );
}
