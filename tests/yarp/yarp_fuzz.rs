//! Fuzz-style property tests of the YARP parsers: random, truncated,
//! corrupted and oversized inputs must give an error or a value, never a
//! panic, and never make the parser allocate much more than its input.
//!
//! Memory is measured with a counting allocator, per thread, around each
//! parse.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::io::Cursor;

use gazexr::gaze::link::GazeMessage;
use gazexr_core::{Ray, Stereo};
use gazexr_yarp::bottle::{self, Value};
use gazexr_yarp::image::{self, PixelFormat};
use gazexr_yarp::{controlboard, envelope::Stamp, mjpeg, name, wire, Limits};
use glam::DVec3;
use proptest::prelude::*;

struct Counting;

thread_local! {
    static LIVE: Cell<usize> = const { Cell::new(0) };
    static PEAK: Cell<usize> = const { Cell::new(0) };
}

// SAFETY: every call goes on to the system allocator with the same arguments;
// the counting beside it allocates nothing.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = LIVE.try_with(|l| {
            let now = l.get() + layout.size();
            l.set(now);
            let _ = PEAK.try_with(|p| p.set(p.get().max(now)));
        });
        // SAFETY: the caller keeps GlobalAlloc::alloc's contract, passed on as is.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        let _ = LIVE.try_with(|l| l.set(l.get().saturating_sub(layout.size())));
        // SAFETY: `ptr` came from System.alloc with this `layout` (alloc above).
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

/// Peak bytes allocated on this thread while running `f`.
fn peak_alloc<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let base = LIVE.with(|l| l.get());
    PEAK.with(|p| p.set(base));
    let out = f();
    let peak = PEAK.with(|p| p.get());
    (out, peak.saturating_sub(base))
}

/// What a parser may allocate for `n` input bytes: the decoded values
/// (a few times the input, as `Value`s are bigger than their bytes) plus
/// a small constant.
fn allowed(n: usize) -> usize {
    64 * n + (64 << 10)
}

fn limits() -> Limits {
    Limits::default()
}

fn run_all_parsers(bytes: &[u8]) {
    let l = limits();
    let _ = bottle::decode(bytes, &l);
    let _ = image::decode(bytes, &l);
    let _ = wire::parse_message(bytes);
    let _ = wire::parse_stream(bytes, &l);
    let _ = controlboard::decode_state(bytes, &l);
    let _ = mjpeg::jpeg_comment(bytes);
    let _ = mjpeg::read_frame(&mut Cursor::new(bytes), "fuzz", &l);
    let text = String::from_utf8_lossy(bytes);
    let _ = Stamp::parse(&text);
    let _ = name::parse_yarp_conf(&text);
    let _ = name::parse_registration(&text);
    if let Ok((items, _)) = bottle::decode(bytes, &l) {
        let _ = bottle::to_text(&items);
    }
    let _ = GazeMessage::decode(bytes, &l);
}

fn check(bytes: &[u8]) -> Result<(), TestCaseError> {
    let ((), peak) = peak_alloc(|| run_all_parsers(bytes));
    prop_assert!(
        peak <= allowed(bytes.len()),
        "{} input bytes made the parsers allocate {peak} bytes",
        bytes.len()
    );
    Ok(())
}

fn arb_value() -> impl Strategy<Value = Value> {
    let leaf = prop_oneof![
        any::<i8>().prop_map(Value::Int8),
        any::<i16>().prop_map(Value::Int16),
        any::<i32>().prop_map(Value::Int32),
        any::<i64>().prop_map(Value::Int64),
        any::<f64>().prop_map(Value::Float64),
        any::<u32>().prop_map(Value::Vocab),
        "[a-z /:]{0,12}".prop_map(Value::String),
        proptest::collection::vec(any::<u8>(), 0..16).prop_map(Value::Blob),
    ];
    leaf.prop_recursive(4, 64, 8, |inner| {
        proptest::collection::vec(inner, 0..8).prop_map(Value::List)
    })
}

/// Valid messages of each kind, to be cut and corrupted.
fn seeds() -> Vec<Vec<u8>> {
    let bottle_bytes = bottle::encode(&[
        Value::vocab("is"),
        Value::str("eyes_tilt"),
        Value::List(vec![Value::Float64(1.0), Value::Float64(2.0)]),
    ]);
    let img = image::encode(PixelFormat::Rgb, 5, 4, 8, &[7u8; 5 * 4 * 3]);
    let cmd = wire::data_command(Some("1 2.5"), false);
    let msg = wire::frame_message(&[&cmd, &bottle_bytes]);
    let part =
        b"Content-Type: image/jpeg\r\nContent-Length: 4\r\n\r\n\xFF\xD8\xFF\xD9\r\n".to_vec();
    let state = controlboard::encode_velocity_group(&[3, 4, 5], &[1.0, 2.0, 3.0]);
    let gaze = GazeMessage {
        seq: 3,
        stamp_s: 1.5e9,
        gaze: Stereo::new(
            Some(Ray::new(
                DVec3::new(-0.03, 0.0, 0.0),
                DVec3::new(0.1, 0.0, -1.0),
            )),
            None,
        ),
        head: gazexr::gaze::link::HeadItem::AtReference,
        face: None,
    }
    .encode()
    .1;
    vec![bottle_bytes, img, msg, part, state, gaze]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        check(&bytes)?;
    }

    #[test]
    fn random_bytes_behind_a_valid_tag_never_panic(
        tag in prop_oneof![Just(256i32), Just(257), Just(260), Just(266), Just(512)],
        rest in proptest::collection::vec(any::<u8>(), 0..256),
    ) {
        let mut bytes = tag.to_le_bytes().to_vec();
        bytes.extend(rest);
        check(&bytes)?;
    }

    #[test]
    fn valid_bottles_round_trip_and_truncations_fail(
        items in proptest::collection::vec(arb_value(), 0..6),
        cut in any::<prop::sample::Index>(),
    ) {
        let bytes = bottle::encode(&items);
        let (back, used) = bottle::decode(&bytes, &limits()).map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert_eq!(used, bytes.len());
        // NaN != NaN: compare the re-encoding instead of the values.
        prop_assert_eq!(bottle::encode(&back), bytes.clone());
        let k = cut.index(bytes.len());
        prop_assert!(bottle::decode(&bytes[..k], &limits()).is_err());
        check(&bytes[..k])?;
    }

    #[test]
    fn corrupted_seeds_never_panic(
        which in 0usize..5,
        flips in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..6),
        cut in any::<prop::sample::Index>(),
    ) {
        let mut bytes = seeds()[which].clone();
        for (at, b) in flips {
            let i = at.index(bytes.len());
            bytes[i] = b;
        }
        check(&bytes)?;
        let k = cut.index(bytes.len());
        check(&bytes[..k])?;
    }

    #[test]
    fn gaze_messages_round_trip_and_truncations_fail(
        seq in any::<i64>(),
        stamp_s in 0.0f64..4e9,
        o in proptest::array::uniform3(-1.0f64..1.0),
        d in proptest::array::uniform3(-1.0f64..1.0),
        left in any::<bool>(),
    ) {
        prop_assume!(d.iter().any(|x| *x != 0.0));
        let ray = Ray::new(DVec3::from_array(o), DVec3::from_array(d));
        let m = GazeMessage {
            seq,
            stamp_s,
            gaze: if left { Stereo::new(Some(ray), None) } else { Stereo::new(None, Some(ray)) },
            head: gazexr::gaze::link::HeadItem::AtReference,
            face: None,
        };
        let (_, payload) = m.encode();
        prop_assert_eq!(GazeMessage::decode(&payload, &limits()).unwrap(), m);
        for cut in 0..payload.len() {
            prop_assert!(GazeMessage::decode(&payload[..cut], &limits()).is_err());
        }
    }

    #[test]
    fn huge_lengths_are_refused_without_allocating_them(
        which in 0usize..5,
        at in any::<prop::sample::Index>(),
        huge in prop_oneof![Just(i32::MAX), Just(1 << 30), Just(-1), Just(i32::MIN), Just(100_000_000)],
    ) {
        let mut bytes = seeds()[which].clone();
        let i = at.index(bytes.len().saturating_sub(4).max(1));
        let end = (i + 4).min(bytes.len());
        bytes[i..end].copy_from_slice(&huge.to_le_bytes()[..end - i]);
        check(&bytes)?;
    }
}

#[test]
fn the_counting_allocator_sees_allocations() {
    let (v, peak) = peak_alloc(|| vec![1u8; 100_000]);
    assert_eq!(v.len(), 100_000);
    assert!(peak >= 100_000, "peak {peak}");
    let (_, none) = peak_alloc(|| 1 + 1);
    assert_eq!(none, 0);
}

#[test]
fn an_oversized_image_header_is_refused_cheaply() {
    let mut img = image::encode(PixelFormat::Rgb, 4, 4, 8, &[0u8; 48]);
    // Claim 8000x8000 pixels (192 MB) in a message of a few bytes.
    img[44..48].copy_from_slice(&8000i32.to_le_bytes());
    img[48..52].copy_from_slice(&8000i32.to_le_bytes());
    let (r, peak) = peak_alloc(|| image::decode(&img, &limits()));
    assert!(r.is_err());
    assert!(peak < 64 << 10, "allocated {peak} bytes");
}

#[test]
fn an_oversized_mjpeg_part_is_refused_cheaply() {
    let stream = b"Content-Length: 2000000000\r\n\r\n".to_vec();
    let (r, peak) = peak_alloc(|| mjpeg::read_frame(&mut Cursor::new(stream), "fuzz", &limits()));
    assert!(r.is_err());
    assert!(peak < 64 << 10, "allocated {peak} bytes");
}

#[test]
fn a_jpeg_of_another_size_than_the_camera_is_refused_before_decoding() {
    // 2048x2048 of one colour: a small JPEG that decodes to 12.6 MB.
    let img = ::image::RgbImage::from_pixel(2048, 2048, ::image::Rgb([90, 120, 30]));
    let mut jpeg = Vec::new();
    ::image::codecs::jpeg::JpegEncoder::new(&mut jpeg)
        .encode_image(&img)
        .unwrap();
    let mut part = format!(
        "Content-Type: image/jpeg\r\nContent-Length: {}\r\n\r\n",
        jpeg.len()
    )
    .into_bytes();
    part.extend_from_slice(&jpeg);
    part.extend_from_slice(b"\r\n");
    let camera = Limits::default().for_camera((320, 240), 4);
    let (result, peak) =
        peak_alloc(|| mjpeg::read_frame(&mut Cursor::new(&part), "fuzz", &camera).map(|_| ()));
    let err = result.unwrap_err().to_string();
    eprintln!(
        "{} byte JPEG of 2048x2048 refused, peak {peak} bytes: {err}",
        jpeg.len()
    );
    assert!(
        err.contains("2048x2048 where the camera model says 320x240"),
        "{err}"
    );
    assert!(
        peak < 4 * jpeg.len() + (256 << 10),
        "{peak} bytes allocated"
    );
    // Without a camera model it decodes (12.6 MB of pixels).
    let (decoded, peak) = peak_alloc(|| {
        mjpeg::read_frame(&mut Cursor::new(&part), "fuzz", &Limits::default()).map(|_| ())
    });
    eprintln!("without a camera model: decoded, peak {peak} bytes");
    assert!(decoded.is_ok() && peak > 2048 * 2048 * 3, "{peak}");
}

#[test]
fn a_raw_image_of_another_size_than_the_camera_is_refused_from_its_header() {
    let frame = image::encode(PixelFormat::Rgb, 200, 100, 8, &[1u8; 200 * 100 * 3]);
    let camera = Limits::default().for_camera((320, 240), 4);
    let (result, peak) = peak_alloc(|| image::decode(&frame, &camera).map(|_| ()));
    let err = result.unwrap_err().to_string();
    assert!(
        err.contains("200x100 where the camera model says 320x240"),
        "{err}"
    );
    assert!(peak < 4096, "{peak} bytes allocated");
    assert!(image::decode(&frame, &Limits::default()).is_ok());
    // The camera's message bound: a 320x240 RGBA frame fits, with padding.
    assert!(camera.max_message_bytes >= 320 * 240 * 4 + 240 * 1023);
    assert!(camera.max_message_bytes < 1 << 20);
    assert_eq!(camera.max_queued_bytes, 4 * camera.max_message_bytes);
}

/// fuzz/run.sh's finding: a JPEG on which zune-jpeg 0.5.15 panics (its AVX2
/// IDCT, zune-image issue 361). It is one bad frame: an error, and the
/// next part of the same stream is read.
#[test]
fn a_jpeg_that_panics_the_decoder_is_one_bad_frame() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/fuzz/corpus/mjpeg_stream/regression-zune-jpeg-avx2-idct-panic"
    );
    let mut stream = std::fs::read(path).unwrap();
    let img = ::image::RgbImage::from_pixel(16, 8, ::image::Rgb([10, 200, 30]));
    let mut jpeg = Vec::new();
    ::image::codecs::jpeg::JpegEncoder::new(&mut jpeg)
        .encode_image(&img)
        .unwrap();
    stream.extend_from_slice(
        format!(
            "\r\n--boundary\r\nContent-Type: image/jpeg\r\nContent-Length: {}\r\n\r\n",
            jpeg.len()
        )
        .as_bytes(),
    );
    stream.extend_from_slice(&jpeg);
    stream.extend_from_slice(b"\r\n");
    let mut cursor = Cursor::new(&stream);
    let first = mjpeg::read_frame(&mut cursor, "fuzz", &Limits::default());
    let err = first.map(|_| ()).unwrap_err();
    assert!(err.is_bad_frame(), "{err}");
    let second = mjpeg::read_frame(&mut cursor, "fuzz", &Limits::default()).unwrap();
    assert_eq!((second.image.width_px, second.image.height_px), (16, 8));
}
