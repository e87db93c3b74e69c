//! The fuzz targets' committed corpora (`fuzz/corpus/NAME/`), each file run
//! once through its target: CI's regression test of what fuzzing found, as
//! fuzzing itself (`fuzz/run.sh`, nightly) is too slow for CI. The seeds
//! are written by `write_seed_corpus` below.
//!
//! The targets' bodies are the fuzz crate's library (`fuzz/src/lib.rs`),
//! compiled here as the module `targets`: the same code `cargo fuzz` runs,
//! kept out of the gazexr library, built once by `cargo test`.

use std::collections::BTreeSet;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

#[path = "../../fuzz/src/lib.rs"]
mod targets;

use targets::TARGETS;

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz")
}

/// The files of a corpus directory, sorted; none when it is missing.
fn corpus_files(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    files
}

#[test]
fn every_corpus_file_runs_through_its_target_without_panicking() {
    let mut empty = Vec::new();
    let mut panicked = Vec::new();
    let mut ran = 0;
    for (name, target) in TARGETS {
        let files = corpus_files(&fuzz_dir().join("corpus").join(name));
        if files.is_empty() {
            empty.push(*name);
        }
        for file in files {
            let bytes = std::fs::read(&file)
                .unwrap_or_else(|e| panic!("cannot read {}: {e}", file.display()));
            if catch_unwind(AssertUnwindSafe(|| target(&bytes))).is_err() {
                panicked.push(format!("{name}: {}", file.display()));
            }
            ran += 1;
        }
    }
    assert!(
        empty.is_empty(),
        "targets without a corpus in fuzz/corpus/: {empty:?}"
    );
    assert!(
        panicked.is_empty(),
        "{} of {ran} corpus files panicked:\n{}",
        panicked.len(),
        panicked.join("\n")
    );
}

/// A target added under `fuzz/` but not to `TARGETS` (or the other way
/// round) would be fuzzed but never regression-tested, or tested but
/// never fuzzed.
#[test]
fn every_fuzz_target_file_is_listed_built_and_has_a_corpus() {
    let listed: BTreeSet<&str> = TARGETS.iter().map(|(name, _)| *name).collect();
    assert_eq!(listed.len(), TARGETS.len(), "a target is listed twice");
    let files: BTreeSet<String> = std::fs::read_dir(fuzz_dir().join("fuzz_targets"))
        .expect("fuzz/fuzz_targets/ exists")
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            name.strip_suffix(".rs").map(str::to_string)
        })
        .collect();
    let files: BTreeSet<&str> = files.iter().map(String::as_str).collect();
    assert_eq!(
        files, listed,
        "fuzz/fuzz_targets/*.rs and fuzz/src/lib.rs's TARGETS differ"
    );
    let manifest = std::fs::read_to_string(fuzz_dir().join("Cargo.toml")).expect("fuzz/Cargo.toml");
    for name in listed {
        let body = std::fs::read_to_string(fuzz_dir().join(format!("fuzz_targets/{name}.rs")))
            .expect("target file");
        assert!(
            body.contains(&format!("gazexr_fuzz::{name}(data)")),
            "fuzz_targets/{name}.rs does not call gazexr_fuzz::{name}"
        );
        assert!(
            manifest.contains(&format!("name = \"{name}\"")),
            "fuzz/Cargo.toml has no [[bin]] for {name}"
        );
        assert!(
            !corpus_files(&fuzz_dir().join("corpus").join(name)).is_empty(),
            "fuzz/corpus/{name}/ is missing or empty"
        );
    }
}

/// Writes the seed inputs of every target into `fuzz/corpus/NAME/seed-*`
/// from the encoders themselves, so seeds follow the formats. Run by hand:
/// `cargo test -p gazexr --test yarp write_seed_corpus -- --ignored`.
#[test]
#[ignore = "writes fuzz/corpus/; run by hand when the formats change"]
fn write_seed_corpus() {
    for (name, seeds) in seeds::all() {
        let dir = fuzz_dir().join("corpus").join(name);
        std::fs::create_dir_all(&dir).expect("create corpus dir");
        for (what, bytes) in seeds {
            std::fs::write(dir.join(format!("seed-{what}")), bytes).expect("write seed");
        }
    }
}

mod seeds {
    use gazexr::config::Config;
    use gazexr::gaze::link::GazeMessage;
    use gazexr::trace::{RayRecord, TraceRecord, TrackerRecord};
    use gazexr_core::{DeadZoneState, JointAngles, JointVelocities, Ray, Stereo, TickOutput};
    use gazexr_yarp::bottle::{self, Value};
    use gazexr_yarp::image::{self, PixelFormat};
    use gazexr_yarp::{controlboard, wire};
    use glam::{DVec2, DVec3};

    type Seeds = Vec<(&'static str, Vec<u8>)>;

    pub fn all() -> Vec<(&'static str, Seeds)> {
        vec![
            ("bottle", bottles()),
            ("wire_message", wire_messages()),
            ("wire_stream", wire_streams()),
            ("wire_hello", hellos()),
            ("image", images()),
            ("mjpeg_stream", mjpeg_streams()),
            ("jpeg_comment", jpegs()),
            ("name_reply", name_replies()),
            ("name_registration", registrations()),
            ("yarp_conf", yarp_confs()),
            ("controlboard_state", states()),
            ("stamp", stamps()),
            ("gaze_message", gaze_messages()),
            ("trace_line", trace_lines()),
            ("trace_file", trace_files()),
            ("config_json", configs()),
            ("config_number", config_numbers()),
        ]
    }

    fn bottles() -> Seeds {
        vec![
            ("empty", bottle::encode(&[])),
            (
                "command",
                bottle::encode(&[
                    Value::vocab("is"),
                    Value::str("eyes_tilt"),
                    Value::List(vec![Value::Float64(1.0), Value::Float64(2.0)]),
                ]),
            ),
            (
                "every-type",
                bottle::encode(&[
                    Value::Int8(-3),
                    Value::Int16(-300),
                    Value::Int32(70_000),
                    Value::Int64(-1 << 40),
                    Value::Float32(0.5),
                    Value::Float64(-2.25),
                    Value::vocab("ok"),
                    Value::str("a string"),
                    Value::Blob(vec![0, 1, 2, 255]),
                    Value::List(vec![Value::str("nested"), Value::List(vec![])]),
                ]),
            ),
            (
                "int32-list",
                bottle::encode(&[2, 3, 5, 7, 11].map(Value::Int32)),
            ),
            (
                "string-list",
                bottle::encode(&["this", "is", "a", "good list"].map(Value::str)),
            ),
            ("gaze", gaze(Some(0.1), Some(-0.1))),
            (
                "state",
                controlboard::encode_velocity_group(&[3, 4, 5], &[1.0, 2.0, 3.0]),
            ),
        ]
    }

    /// A port command block with text (`[len] '~' 0 0 1 text NUL`).
    fn text_block(text: &str) -> Vec<u8> {
        let mut out = ((text.len() + 1) as i32).to_le_bytes().to_vec();
        out.extend_from_slice(&[b'~', 0, 0, 1]);
        out.extend_from_slice(text.as_bytes());
        out.push(0);
        out
    }

    fn wire_messages() -> Seeds {
        let body = bottle::encode(&[Value::Float64(1.5)]);
        let with = |mut head: Vec<u8>| {
            head.extend_from_slice(&body);
            head
        };
        vec![
            (
                "data-envelope",
                with(wire::data_command(Some("3 12.5"), false)),
            ),
            ("data-reply", with(wire::data_command(None, true))),
            ("admin", with(vec![0, 0, 0, 0, b'~', b'a', 0, 1])),
            ("quit", text_block("q")),
            ("connect", text_block("/gazexr/gaze:i")),
        ]
    }

    /// Streams as a receiving port reads them: one message, or several
    /// back to back on one connection.
    fn wire_streams() -> Seeds {
        let body = bottle::encode(&[Value::str("query"), Value::str("/icub/head/rpc:i")]);
        let data = wire::frame_message(&[&wire::data_command(Some("1 2.5"), false), &body]);
        let quit = wire::frame_message(&[&text_block("q")]);
        vec![
            ("data", data.clone()),
            (
                "rpc",
                wire::frame_message(&[&wire::data_command(None, true), &body]),
            ),
            ("quit", quit.clone()),
            ("data-then-quit", [data, quit].concat()),
        ]
    }

    fn hellos() -> Seeds {
        vec![
            ("acks", wire::hello_bytes(true, "/gazexr/gaze:o")),
            (
                "streaming",
                wire::hello_bytes(false, "/gazexr/head/command:o"),
            ),
            ("anonymous", wire::hello_bytes(true, "anon_rpc")),
        ]
    }

    fn images() -> Seeds {
        let rgb: Vec<u8> = (0..5 * 4 * 3).map(|i| i as u8).collect();
        let rgba: Vec<u8> = (0..3 * 2 * 4).map(|i| i as u8).collect();
        let mut bottom_up = image::encode(PixelFormat::Bgr, 5, 4, 8, &rgb);
        bottom_up[42..44].copy_from_slice(&1i16.to_le_bytes());
        vec![
            ("rgb", image::encode(PixelFormat::Rgb, 5, 4, 1, &rgb)),
            ("bgr-quantum8-bottom-up", bottom_up),
            (
                "rgba-quantum4",
                image::encode(PixelFormat::Rgba, 3, 2, 4, &rgba),
            ),
            ("bgra", image::encode(PixelFormat::Bgra, 3, 2, 1, &rgba)),
            (
                "mono-stereo",
                image::encode(PixelFormat::Mono, 6, 2, 1, &rgba[..12]),
            ),
        ]
    }

    /// A small JPEG as YARP's `mjpeg` carrier sends it, with its envelope
    /// in a NUL-terminated comment.
    fn jpeg(gray: bool, comment: Option<&str>) -> Vec<u8> {
        let mut out = Vec::new();
        let mut encoder = ::image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 50);
        let result = if gray {
            let img = ::image::GrayImage::from_fn(8, 8, |x, y| ::image::Luma([(x * 30 + y) as u8]));
            encoder.encode_image(&img)
        } else {
            let img = ::image::RgbImage::from_fn(16, 8, |x, y| {
                ::image::Rgb([(x * 16) as u8, (y * 32) as u8, 128])
            });
            encoder.encode_image(&img)
        };
        result.expect("encode a JPEG");
        if let Some(c) = comment {
            let mut seg = vec![0xFF, 0xFE];
            seg.extend_from_slice(&((c.len() + 3) as u16).to_be_bytes());
            seg.extend_from_slice(c.as_bytes());
            seg.push(0);
            out.splice(2..2, seg);
        }
        out
    }

    fn part(jpeg: &[u8]) -> Vec<u8> {
        let mut s = format!(
            "--boundarydonotcross\r\nContent-Type: image/jpeg\r\nContent-Length: {}\r\n\r\n",
            jpeg.len()
        )
        .into_bytes();
        s.extend_from_slice(jpeg);
        s.extend_from_slice(b"\r\n");
        s
    }

    fn mjpeg_streams() -> Seeds {
        let mut two = part(&jpeg(false, Some("5 1765560000.5")));
        two.extend(part(&jpeg(true, None)));
        vec![
            ("stamped", part(&jpeg(false, Some("7 1765560000.250000")))),
            ("two-parts", two),
            (
                "tiny",
                b"Content-Type: image/jpeg\r\nContent-Length: 4\r\n\r\n\xFF\xD8\xFF\xD9\r\n"
                    .to_vec(),
            ),
        ]
    }

    fn jpegs() -> Seeds {
        vec![
            ("stamped", jpeg(false, Some("7 1765560000.250000"))),
            ("plain", jpeg(true, None)),
        ]
    }

    /// yarpserver 3.5's answer to `query /icub/head/rpc:i`.
    const REGISTRATION: &str =
        "registration name /icub/head/rpc:i ip 127.0.0.1 port 10115 type tcp\r\n";

    fn name_replies() -> Seeds {
        vec![
            (
                "registered",
                format!("{REGISTRATION}*** end of message\r\n").into_bytes(),
            ),
            ("unknown", b"*** end of message\n".to_vec()),
            (
                "unregistered",
                b"registration name /x ip none port 0 type tcp\n*** end of message\n".to_vec(),
            ),
        ]
    }

    fn registrations() -> Seeds {
        vec![
            ("query", REGISTRATION.as_bytes().to_vec()),
            (
                "quoted",
                b"registration name \"/gazexr/gaze:i\" ip \"10.0.0.2\" port 10002 type \"tcp\"\n"
                    .to_vec(),
            ),
        ]
    }

    fn yarp_confs() -> Seeds {
        vec![
            ("plain", b"127.0.0.1 10111 yarp\n".to_vec()),
            ("group", b"[name]\nhost 10.0.0.2\nport 10000\n".to_vec()),
            ("quoted", b"\"127.0.0.1\" \"10000\"\n".to_vec()),
        ]
    }

    fn states() -> Seeds {
        vec![
            (
                "vector",
                bottle::encode(&[0.0, -12.5, 30.0, 5.0, -3.0, 1.0].map(Value::Float64)),
            ),
            (
                "mixed",
                bottle::encode(&[Value::Int32(3), Value::Float64(2.5)]),
            ),
        ]
    }

    fn stamps() -> Seeds {
        vec![
            ("unix", b"42 1765560000.123457".to_vec()),
            ("no-clock", b"0 0.000000".to_vec()),
            ("exponent", b"-1 1e308".to_vec()),
        ]
    }

    fn ray(x: f64) -> Ray {
        Ray::new(DVec3::new(x * 0.3, 0.0, 0.0), DVec3::new(x, 0.05, -1.0))
    }

    fn gaze(left: Option<f64>, right: Option<f64>) -> Vec<u8> {
        GazeMessage {
            seq: 3,
            stamp_s: 1.5e9,
            gaze: Stereo::new(left.map(ray), right.map(ray)),
            head: gazexr::gaze::link::HeadItem::AtReference,
            face: None,
        }
        .encode()
        .1
    }

    fn gaze_messages() -> Seeds {
        vec![
            ("both", gaze(Some(0.1), Some(-0.1))),
            ("left", gaze(Some(0.1), None)),
            ("none", gaze(None, None)),
            (
                "with-head",
                GazeMessage {
                    seq: 4,
                    stamp_s: 1.5e9,
                    gaze: Stereo::new(Some(ray(0.1)), None),
                    head: gazexr::gaze::link::HeadItem::Pose(glam::DQuat::from_rotation_y(0.3)),
                    face: None,
                }
                .encode()
                .1,
            ),
            (
                "hello",
                bottle::encode(&[Value::str("gaze-link"), Value::Int64(2)]),
            ),
            (
                "version-1",
                bottle::encode(&[
                    Value::str("gaze"),
                    Value::Int64(5),
                    Value::Float64(1.5e9),
                    Value::List(vec![Value::str("left")]),
                    Value::List(vec![Value::str("right")]),
                ]),
            ),
        ]
    }

    fn records() -> Vec<TraceRecord> {
        let measured = JointAngles {
            tilt_deg: 1.5,
            version_deg: -3.0,
            vergence_deg: 2.0,
        };
        let gaze = Stereo::new(Some(ray(0.1)), Some(ray(-0.1)));
        let plain = TraceRecord::input(0.0, &gaze, measured);
        let mut full = TraceRecord::input(0.01, &Stereo::new(Some(ray(0.1)), None), measured);
        full.complete(&TickOutput {
            hit_m: Stereo::new(Some(DVec2::new(0.01, -0.02)), None),
            hit_px: Stereo::new(Some(DVec2::new(320.5, 240.25)), None),
            deadzone: Stereo::new(DeadZoneState::Move, DeadZoneState::Hold),
            command: JointVelocities {
                tilt_deg_s: 10.0,
                version_deg_s: -5.0,
                vergence_deg_s: 0.5,
            },
            unsaturated: JointVelocities::default(),
        });
        full.tracker = Some(TrackerRecord {
            source: "htc".into(),
            openness: Stereo::new(Some(1.0), Some(0.2)),
            age_s: Stereo::new(Some(0.004), None),
        });
        full.implausible_readings = Some(2);
        full.head = Some(gazexr_core::HeadAngles {
            yaw_deg: 12.0,
            pitch_deg: -3.0,
            roll_deg: 0.5,
        });
        full.head_at_sample = Some(gazexr_core::HeadAngles {
            yaw_deg: 10.0,
            pitch_deg: -3.0,
            roll_deg: 0.5,
        });
        full.extra = Some(serde_json::json!({"display_frame": 3, "world_lock_deg": [0.001, null]}));
        let mut lost = TraceRecord::input(
            0.02,
            &Stereo::new(None, None),
            JointAngles {
                tilt_deg: f64::NAN,
                ..measured
            },
        );
        lost.gaze.right = Some(RayRecord::from_ray(&ray(0.0)));
        vec![plain, full, lost]
    }

    fn trace_lines() -> Seeds {
        let names = ["inputs", "complete", "null-angle"];
        names
            .into_iter()
            .zip(records())
            .map(|(name, r)| (name, r.to_line().into_bytes()))
            .collect()
    }

    fn trace_files() -> Seeds {
        let lines: Vec<String> = records().iter().map(TraceRecord::to_line).collect();
        let whole = format!("{}\n\n{}\r\n{}\n", lines[0], lines[1], lines[2]);
        let cut = format!("{}\n{}", lines[0], &lines[1][..lines[1].len() / 2]);
        vec![
            ("three-lines", whole.into_bytes()),
            ("cut-last-line", cut.into_bytes()),
        ]
    }

    fn configs() -> Seeds {
        vec![
            ("empty", b"{}".to_vec()),
            ("defaults", Config::default().to_json_pretty().into_bytes()),
            (
                "overrides",
                br#"{"control": {"gain": 2.5, "period_s": 0.005},
 "cameras": {"left": {"cx_px": null, "width_px": 640}},
 "robot": {"kind": "yarp", "name_server": {"host": "10.0.0.2", "port": 10000}}}"#
                    .to_vec(),
            ),
        ]
    }

    /// Records of `gazexr_fuzz::config_number` (`fuzz/src/lib.rs`): field, kind, value.
    fn config_numbers() -> Seeds {
        let record = |field: u16, kind: u8, value: [u8; 8]| {
            let mut r = field.to_le_bytes().to_vec();
            r.push(kind);
            r.extend_from_slice(&value);
            r
        };
        vec![
            ("nothing", Vec::new()),
            ("one-float", record(3, 0, 0.5f64.to_le_bytes())),
            (
                "extremes",
                [
                    record(0, 0, f64::MAX.to_le_bytes()),
                    record(7, 1, i64::MIN.to_le_bytes()),
                    record(11, 2, u64::MAX.to_le_bytes()),
                    record(20, 3, [0; 8]),
                    record(30, 0, f64::MIN_POSITIVE.to_le_bytes()),
                ]
                .concat(),
            ),
        ]
    }
}
