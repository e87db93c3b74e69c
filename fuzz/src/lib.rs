//! The bodies of the `cargo fuzz` targets (`fuzz/fuzz_targets/NAME.rs`,
//! `fuzz/run.sh`), one per parser that sees bytes from outside the
//! process: the robot's YARP messages, the name server, the gaze link,
//! traces and config files. The library of the fuzz crate, and not part of
//! gazexr's: the corpus test (`tests/yarp/fuzz_corpus.rs`, stable, in CI)
//! compiles this same file as a module of its own, to run every target on
//! its committed corpus. So it names gazexr's crates by their names, never
//! `crate::`, and uses only what both see: gazexr's dependencies.
//!
//! A body must not panic on any input of its own accord: whatever panics is
//! the parser, or an invariant below that the parser broke. Each invariant
//! is cheap and says what a caller relies on (what decodes re-encodes to
//! the same value, a decoded image holds the pixels it claims).

use std::io::{Cursor, Read};
use std::sync::OnceLock;

use gazexr_core::CombinedGaze;
use gazexr_yarp::bottle::{self, Value};
use gazexr_yarp::envelope::Stamp;
use gazexr_yarp::image::{self, PixelFormat, RgbImage};
use gazexr_yarp::wire::{self, Command, Message};
use gazexr_yarp::{camera, controlboard, mjpeg, name, Limits, YarpError};

use gazexr::config::{Config, DEFAULTS_JSON};
use gazexr::gaze::link::GazeMessage;
use gazexr::trace::{self, TraceRecord};

/// A target's body: one input, any bytes.
pub type Target = fn(&[u8]);

/// Every target by the name of its `fuzz/fuzz_targets/NAME.rs` and its
/// `fuzz/corpus/NAME/`: the regression test walks this list.
pub const TARGETS: &[(&str, Target)] = &[
    ("bottle", bottle),
    ("wire_message", wire_message),
    ("wire_stream", wire_stream),
    ("wire_hello", wire_hello),
    ("image", image),
    ("mjpeg_stream", mjpeg_stream),
    ("jpeg_comment", jpeg_comment),
    ("name_reply", name_reply),
    ("name_registration", name_registration),
    ("yarp_conf", yarp_conf),
    ("controlboard_state", controlboard_state),
    ("stamp", stamp),
    ("gaze_message", gaze_message),
    ("trace_line", trace_line),
    ("trace_file", trace_file),
    ("config_json", config_json),
    ("config_number", config_number),
];

/// The limits every port of gazexr runs with.
fn limits() -> Limits {
    Limits::default()
}

/// Whether any string in `items`, at any depth, ends in NUL: decoding
/// strips one trailing NUL (older YARP sent one), so such a string cannot
/// come back from its own encoding.
fn has_string_ending_in_nul(items: &[Value]) -> bool {
    items.iter().any(|v| match v {
        Value::String(s) => s.ends_with('\0'),
        Value::List(l) => has_string_ending_in_nul(l),
        _ => false,
    })
}

/// A Bottle off any port (`bottle::decode`), then its text form. What
/// decodes must re-encode to bytes that decode to the same Bottle (compared
/// as bytes: NaN is not equal to itself).
pub fn bottle(data: &[u8]) {
    let Ok((items, used)) = bottle::decode(data, &limits()) else {
        return;
    };
    assert!(used <= data.len(), "used {used} of {} bytes", data.len());
    let _ = bottle::to_text(&items);
    if has_string_ending_in_nul(&items) {
        return;
    }
    let bytes = bottle::encode(&items);
    let (back, back_used) = bottle::decode(&bytes, &limits())
        .unwrap_or_else(|e| panic!("a decoded Bottle does not decode re-encoded: {e}"));
    assert_eq!(back_used, bytes.len());
    assert_eq!(
        bottle::encode(&back),
        bytes,
        "re-encoding changed the Bottle"
    );
}

/// A message's blocks after the index (`wire::parse_message`): the port
/// command, its envelope, the payload. A data message must come back the
/// same from the bytes our own sender writes for it.
pub fn wire_message(data: &[u8]) {
    let Ok(m) = wire::parse_message(data) else {
        return;
    };
    if let Command::Data { reply_wanted } = m.command {
        let mut bytes = wire::data_command(m.envelope.as_deref(), reply_wanted);
        bytes.extend_from_slice(&m.payload);
        let back = wire::parse_message(&bytes)
            .unwrap_or_else(|e| panic!("a data message does not parse re-encoded: {e}"));
        assert_eq!(back, m);
    }
    if let Some(envelope) = &m.envelope {
        let _ = Stamp::parse(envelope);
    }
}

/// A receiving port's connection, as `Connection::recv` reads its socket:
/// message after message until the first error, each through
/// `wire::read_message_bytes` (index, block lengths, blocks: the socket's
/// own code) and then `wire::parse_message`. The stream is read twice,
/// whole and in reads of 1 to 7 bytes (a socket gives what has arrived):
/// both must give the same messages and end the same way.
pub fn wire_stream(data: &[u8]) {
    let whole = read_connection(&mut &data[..]);
    let trickled = read_connection(&mut Trickle {
        rest: data,
        reads: 0,
    });
    assert_eq!(whole, trickled, "the stream reads differently in pieces");
    let (messages, _) = whole;
    let payload: usize = messages.iter().map(|m| m.payload.len()).sum();
    assert!(payload <= data.len(), "{payload} payload bytes");
    for envelope in messages.iter().filter_map(|m| m.envelope.as_deref()) {
        let _ = Stamp::parse(envelope);
    }
}

/// The messages read off `r` until the first error, and that error: an
/// I/O error by its kind (its text is the reader's), others by their text.
fn read_connection(r: &mut impl Read) -> (Vec<Message>, String) {
    let mut messages = Vec::new();
    loop {
        let m = wire::read_message_bytes(r, "fuzz", &limits())
            .and_then(|bytes| wire::parse_message(&bytes));
        match m {
            Ok(m) => messages.push(m),
            Err(YarpError::Io { source, .. }) => return (messages, format!("{:?}", source.kind())),
            Err(e) => return (messages, e.to_string()),
        }
    }
}

/// A reader that gives 1, 2, ..., 7, 1, 2, ... bytes a read at most.
struct Trickle<'a> {
    rest: &'a [u8],
    reads: usize,
}

impl Read for Trickle<'_> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = buf.len().min(self.reads % 7 + 1).min(self.rest.len());
        buf[..n].copy_from_slice(&self.rest[..n]);
        self.rest = &self.rest[n..];
        self.reads += 1;
        Ok(n)
    }
}

/// The header a connecting peer sends first (`wire::read_hello`, what an
/// input port runs on each connection). A hello read must read back the
/// same from the bytes our own connecting side writes for it.
pub fn wire_hello(data: &[u8]) {
    let Ok(hello) = wire::read_hello(&mut Cursor::new(data), "fuzz") else {
        return;
    };
    // Lossy UTF-8 may have made the name longer than YARP's cap.
    if hello.sender_name.len() < 1000 {
        let bytes = wire::hello_bytes(hello.acks, &hello.sender_name);
        let back = wire::read_hello(&mut bytes.as_slice(), "fuzz")
            .unwrap_or_else(|e| panic!("a hello does not read re-encoded: {e}"));
        assert_eq!(back, hello);
    }
}

/// Checks what a decoded image claims against what it holds.
fn check_image(img: &RgbImage, limits: &Limits) {
    let (w, h) = (img.width_px as usize, img.height_px as usize);
    assert!(w >= 1 && h >= 1, "{w}x{h} image");
    assert!(w <= limits.max_image_side_px && h <= limits.max_image_side_px);
    assert_eq!(img.rgb.len(), w * h * 3, "{w}x{h} image");
    assert!(img.pixel(img.width_px - 1, img.height_px - 1).is_some());
}

/// A raw camera image (`image::decode`, the `tcp` image transport), then
/// the side-by-side split of a stereo camera. Its pixels written as RGB
/// must decode to the same image.
pub fn image(data: &[u8]) {
    let l = limits();
    let Ok(img) = image::decode(data, &l) else {
        return;
    };
    check_image(&img, &l);
    let bytes = image::encode(PixelFormat::Rgb, img.width_px, img.height_px, 1, &img.rgb);
    let back = image::decode(&bytes, &l)
        .unwrap_or_else(|e| panic!("a decoded image does not decode re-encoded: {e}"));
    assert_eq!(back.rgb, img.rgb);
    if let Ok((left, right)) = camera::split_side_by_side(&img) {
        assert_eq!(left.rgb.len() + right.rgb.len(), img.rgb.len());
    }
}

/// An MJPEG stream as an image port sends it over the `mjpeg` carrier:
/// part headers, JPEG frames, their Stamp comments (`mjpeg::read_frame`,
/// frame after frame until one fails).
pub fn mjpeg_stream(data: &[u8]) {
    let l = limits();
    let mut stream = Cursor::new(data);
    for _ in 0..8 {
        let Ok(frame) = mjpeg::read_frame(&mut stream, "fuzz", &l) else {
            return;
        };
        check_image(&frame.image, &l);
        assert!(frame.jpeg_bytes <= data.len());
    }
}

/// The Stamp comment of a JPEG frame (`mjpeg::jpeg_comment`), without
/// decoding the JPEG: every input reaches the segment walk.
pub fn jpeg_comment(data: &[u8]) {
    if let Some(comment) = mjpeg::jpeg_comment(data) {
        assert!(!comment.contains('\0'), "a comment runs to its first NUL");
        let _ = Stamp::parse(&comment);
    }
}

/// The name server's text answer off the socket up to its end line
/// (`wire::read_text_reply`), then its registration, as a port query reads
/// them.
pub fn name_reply(data: &[u8]) {
    if let Ok(text) = wire::read_text_reply(&mut Cursor::new(data), "fuzz") {
        let _ = name::parse_registration(&text);
    }
}

/// A name server reply's registration line (`name::parse_registration`).
pub fn name_registration(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    if let Some(contact) = name::parse_registration(&text) {
        assert!(!contact.name.contains(char::is_whitespace));
        assert!(!contact.host.contains(char::is_whitespace));
    }
}

/// A `yarp.conf` naming the name server (`name::parse_yarp_conf`).
pub fn yarp_conf(data: &[u8]) {
    let _ = name::parse_yarp_conf(&String::from_utf8_lossy(data));
}

/// The controlboard's `state:o` encoder stream
/// (`controlboard::decode_state`). Angles written back as a Bottle of
/// doubles must decode to the same bits.
pub fn controlboard_state(data: &[u8]) {
    let Ok(angles) = controlboard::decode_state(data, &limits()) else {
        return;
    };
    let bytes = bottle::encode(
        &angles
            .iter()
            .copied()
            .map(Value::Float64)
            .collect::<Vec<_>>(),
    );
    let back = controlboard::decode_state(&bytes, &limits())
        .unwrap_or_else(|e| panic!("encoder angles do not decode re-encoded: {e}"));
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&back), bits(&angles));
}

/// A message envelope (`envelope::Stamp::parse`). A Stamp must parse from
/// the text our own ports write for it.
pub fn stamp(data: &[u8]) {
    let Some(s) = Stamp::parse(&String::from_utf8_lossy(data)) else {
        return;
    };
    assert!(s.time_s.is_finite());
    let back = Stamp::parse(&s.to_text())
        .unwrap_or_else(|| panic!("stamp {s:?} does not parse from {:?}", s.to_text()));
    assert_eq!(back.seq, s.seq);
}

/// A gaze message on `gazexr robot`'s gaze port (`GazeMessage::decode`).
/// What decodes must come back equal from its own encoding, and its
/// envelope must parse as the Stamp it stands for.
pub fn gaze_message(data: &[u8]) {
    let Ok(m) = GazeMessage::decode(data, &limits()) else {
        return;
    };
    assert!(m.stamp_s.is_finite());
    for ray in [m.gaze.left, m.gaze.right].into_iter().flatten() {
        assert!(ray.is_valid(), "decoded an unusable ray {ray:?}");
    }
    let (envelope, payload) = m.encode();
    let back = GazeMessage::decode(&payload, &limits())
        .unwrap_or_else(|e| panic!("a gaze message does not decode re-encoded: {e}"));
    assert_eq!(back, m);
    let stamp = Stamp::parse(&envelope)
        .unwrap_or_else(|| panic!("the envelope {envelope:?} is not a Stamp"));
    assert_eq!(stamp.seq, m.seq);
}

/// What replay does with a record after reading it.
fn use_record(record: &TraceRecord) {
    let split = CombinedGaze::from_ipd(0.063, None);
    let _ = record.replay_gaze(Some(&split));
    let _ = record.sample_ages_s();
}

/// Writes `record` and reads it back: the line must parse, and writing
/// it again must give the same line (the trace's float round trip).
fn check_record_round_trip(record: &TraceRecord) {
    let line = record.to_line();
    let back = TraceRecord::parse_line(&line, 1)
        .unwrap_or_else(|e| panic!("a written trace line does not parse ({e}): {line}"));
    assert_eq!(back.to_line(), line, "a trace line changed on its way back");
}

/// One JSON line of a trace (`TraceRecord::parse_line`).
pub fn trace_line(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(record) = TraceRecord::parse_line(text, 1) {
        use_record(&record);
        check_record_round_trip(&record);
    }
}

/// A whole trace file as `gazexr replay` reads it (`trace::read_trace`:
/// lines, blank lines, a last line cut short).
pub fn trace_file(data: &[u8]) {
    let Ok(records) = trace::read_trace(Cursor::new(data)) else {
        return;
    };
    let lines = data.iter().filter(|&&b| b == b'\n').count() + 1;
    assert!(
        records.len() <= lines,
        "{} records from {lines} lines",
        records.len()
    );
    for record in &records {
        use_record(record);
        check_record_round_trip(record);
    }
}

/// What the programs compute from a loaded config before running.
fn check_config(config: &Config) {
    let _ = config.control_params();
    let _ = config.rig();
    let _ = config.headset.optics();
    let _ = config.gaze.legacy_split(config);
    let text = config.to_json_pretty();
    let back = Config::from_json_str(&text)
        .unwrap_or_else(|e| panic!("a printed config does not load ({e}): {text}"));
    assert_eq!(&back, config, "a config changed through `gazexr config`");
}

/// A config file as `--config FILE` reads it (`Config::from_json_str`:
/// JSON merged over the defaults, then every range checked).
pub fn config_json(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(config) = Config::from_json_str(text) {
        check_config(&config);
    }
}

/// The defaults, and the JSON pointer of each of their leaves.
fn default_leaves() -> &'static (serde_json::Value, Vec<String>) {
    fn walk(v: &serde_json::Value, at: String, out: &mut Vec<String>) {
        match v {
            serde_json::Value::Object(map) => {
                for (k, v) in map {
                    walk(v, format!("{at}/{k}"), out);
                }
            }
            serde_json::Value::Array(items) => {
                for (i, v) in items.iter().enumerate() {
                    walk(v, format!("{at}/{i}"), out);
                }
            }
            _ => out.push(at),
        }
    }
    static LEAVES: OnceLock<(serde_json::Value, Vec<String>)> = OnceLock::new();
    LEAVES.get_or_init(|| {
        let defaults = serde_json::from_str(DEFAULTS_JSON).unwrap_or_default();
        let mut leaves = Vec::new();
        walk(&defaults, String::new(), &mut leaves);
        (defaults, leaves)
    })
}

/// Any number in any field of a config (`Config::from_value`): the input
/// is records of 11 bytes, each a field (2 bytes, an index into the
/// defaults' leaves), a kind (f64, i64, u64, null) and 8 bytes of value.
/// JSON text rarely spells extreme numbers; this reaches every field with
/// them, and the loaded config must never panic nor loop.
pub fn config_number(data: &[u8]) {
    let (defaults, leaves) = default_leaves();
    if leaves.is_empty() {
        return;
    }
    let mut user = defaults.clone();
    for record in data.chunks_exact(11) {
        let field = u16::from_le_bytes([record[0], record[1]]) as usize % leaves.len();
        let mut raw = [0u8; 8];
        raw.copy_from_slice(&record[3..11]);
        let value = match record[2] % 4 {
            0 => serde_json::Number::from_f64(f64::from_le_bytes(raw))
                .map_or(serde_json::Value::Null, serde_json::Value::Number),
            1 => serde_json::Value::from(i64::from_le_bytes(raw)),
            2 => serde_json::Value::from(u64::from_le_bytes(raw)),
            _ => serde_json::Value::Null,
        };
        if let Some(slot) = user.pointer_mut(&leaves[field]) {
            *slot = value;
        }
    }
    if let Ok(config) = Config::from_value(user) {
        check_config(&config);
    }
}
