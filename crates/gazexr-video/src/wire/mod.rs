//! One coded camera frame on the wire: its metadata ([`FrameMeta`]), its
//! split into datagram bodies no larger than the path allows
//! ([`Fragments`]), the viewer's control messages ([`Control`]), and the
//! [`Reassembler`] that puts frames back together where newest wins.
//! Pure: no socket, no clock (time comes in as `now_s`); [`crate::seal`]
//! wraps each body into a datagram.
//!
//! # A fragment's body
//!
//! ```text
//! 0       kind: 1 fragment (2 hello, 3 keyframe request, 4 repair request)
//! 1       camera: 0 left, 1 right
//! 2..6    frame_seq (u32, little-endian, as every number here)
//! 6..8    fragment index
//! 8..10   fragment count
//! 10..14  the frame's payload bytes in all
//! 14..18  this fragment's offset in the payload
//! 18..    fragment 0 only: the frame's metadata (META_BYTES), its last
//!         byte the fovea's layout (0 separable, 1 inset)
//! ..      the payload's bytes from the offset
//! ```
//!
//! # A parity body
//!
//! ```text
//! 0       kind: 5
//! 1       camera
//! 2..6    frame_seq
//! 6..8    the first fragment index it covers
//! 8..10   how many fragments it covers (1 to 64)
//! 10..12  the frame's fragment count
//! 12..16  the frame's payload bytes in all
//! 16..    the XOR of the covered fragments' bodies after their 18-byte
//!         header (fragment 0's metadata included), each padded with zeros
//!         to a full fragment's (so its length tells the frame's layout)
//! ```
//!
//! Sent after the fragments it covers, it rebuilds any one of them that
//! did not come without a round trip ([`Reassembler`]).
//!
//! The metadata travels in fragment 0 only: a frame is used only once all
//! its fragments are in, so a copy in every fragment would buy nothing and
//! cost 87 of each datagram's 1200 bytes (7 %). The offset in every
//! fragment lets fragment 0 carry fewer payload bytes than the others and
//! the reassembler copy each fragment where it belongs on arrival.

mod reassembler;

pub use reassembler::{AssemblyCounts, Pushed, Reassembler, ReassemblerConfig, RepairConfig};

use gazexr_core::joints::JointAngles;
use gazexr_core::neck::NeckAngles;
use gazexr_core::stereo::Eye;
use gazexr_core::{FoveaLayout, FoveaWarp};

use crate::seal::SEAL_OVERHEAD_BYTES;

/// A UDP payload that passes through tunnels and VPNs without IP
/// fragmentation (QUIC's floor is the same figure).
pub const DEFAULT_MAX_DATAGRAM_BYTES: usize = 1200;
/// The smallest datagram budget taken (IPv4's 576-byte floor less headers).
pub const MIN_DATAGRAM_BYTES: usize = 512;
/// The largest UDP payload over IPv4.
pub const MAX_DATAGRAM_BYTES: usize = 65_507;
/// A coded frame larger than this is refused (a 1024×768 keyframe at high
/// quality is a few hundred kB).
pub const DEFAULT_MAX_FRAME_BYTES: usize = 4 << 20;
/// Bytes of a fragment's header, before the metadata or the payload.
pub const FRAGMENT_HEADER_BYTES: usize = 18;
/// Bytes of [`FrameMeta`] on the wire (in fragment 0).
pub const META_BYTES: usize = 87;
/// The widest image side the metadata takes, in pixels.
pub const MAX_IMAGE_SIDE_PX: u32 = 1 << 15;

const KIND_FRAGMENT: u8 = 1;
const KIND_HELLO: u8 = 2;
const KIND_KEYFRAME_REQUEST: u8 = 3;
const KIND_REPAIR_REQUEST: u8 = 4;
const KIND_PARITY: u8 = 5;
/// Bytes of a parity datagram's header, before the XOR.
pub const PARITY_HEADER_BYTES: usize = 16;
/// The most fragments one parity covers (a larger group is malformed).
pub const MAX_PARITY_GROUP: u16 = 64;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WireError {
    #[error("a coded frame of {bytes} bytes is over the link's limit of {max_bytes}")]
    FrameTooLarge { bytes: usize, max_bytes: usize },
    #[error(
        "a datagram budget of {0} bytes is outside \
         {MIN_DATAGRAM_BYTES}..={MAX_DATAGRAM_BYTES}"
    )]
    DatagramBudget(usize),
    #[error("a malformed message: {0}")]
    Malformed(&'static str),
}

/// How frames are cut up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WireConfig {
    /// The largest UDP payload sent, sealing included.
    pub max_datagram_bytes: usize,
    /// The largest coded frame sent.
    pub max_frame_bytes: usize,
}

impl Default for WireConfig {
    fn default() -> Self {
        Self {
            max_datagram_bytes: DEFAULT_MAX_DATAGRAM_BYTES,
            max_frame_bytes: DEFAULT_MAX_FRAME_BYTES,
        }
    }
}

impl WireConfig {
    /// Whether the datagram budget leaves room for a fragment.
    pub fn validate(&self) -> Result<(), WireError> {
        self.chunk_bytes().map(|_| ())
    }

    /// Payload bytes in fragment 0 (after the metadata) and in the others.
    fn chunk_bytes(&self) -> Result<(usize, usize), WireError> {
        if !(MIN_DATAGRAM_BYTES..=MAX_DATAGRAM_BYTES).contains(&self.max_datagram_bytes) {
            return Err(WireError::DatagramBudget(self.max_datagram_bytes));
        }
        let body = self.max_datagram_bytes - SEAL_OVERHEAD_BYTES - FRAGMENT_HEADER_BYTES;
        Ok((body - META_BYTES, body))
    }
}

/// What a coded camera frame says about itself (DESIGN §11): which camera,
/// when it was captured and where the eyes and the neck were then, and the
/// fovea it was coded with, so that the viewer poses its quad from the
/// frame's own stamp and undoes the coding's warp from these fields alone.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameMeta {
    pub camera: Eye,
    /// Counts up by one per frame of this camera in a sender session.
    pub frame_seq: u32,
    /// When the camera captured it, on the sender's clock (Unix seconds).
    pub capture_stamp_unix_s: f64,
    /// The eye joints at the capture stamp.
    pub eyes: JointAngles,
    /// The neck joints at the capture stamp, where the robot has a neck.
    pub neck: Option<NeckAngles>,
    /// Decodes alone (an intra frame); the others need every frame before.
    pub keyframe: bool,
    pub source_width_px: u32,
    pub source_height_px: u32,
    pub coded_width_px: u32,
    pub coded_height_px: u32,
    /// The fovea's centre, in source-image pixels.
    pub fovea_centre_px: [f32; 2],
    /// The fovea's radius, in source-image pixels.
    pub fovea_radius_px: f32,
    /// How the fovea was coded.
    pub layout: FoveaLayout,
}

impl FrameMeta {
    /// The warp the frame was coded with, built from these fields alone.
    /// Parsed metadata always has one: [`parse`] refuses an inset whose
    /// coded size has no room for its crop.
    pub fn warp(&self) -> Option<FoveaWarp> {
        let source = [self.source_width_px, self.source_height_px];
        let coded = [self.coded_width_px, self.coded_height_px];
        let (centre, radius) = (self.fovea_centre_px, self.fovea_radius_px);
        FoveaWarp::from_metadata(self.layout, source, coded, centre, radius)
    }
}

/// One coded camera frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub meta: FrameMeta,
    /// The codec's bytes.
    pub payload: Vec<u8>,
}

/// The bodies of one frame's datagrams, in order.
#[derive(Debug, Clone)]
pub struct Fragments<'a> {
    frame: &'a Frame,
    count: u16,
    next: u16,
    /// A fragment's bytes after its header (fragment 0's metadata and
    /// data, or another's data).
    chunk_bytes: usize,
}

impl<'a> Fragments<'a> {
    /// `frame` cut up by `config`; refused if it is over the frame limit or
    /// would take more fragments than an index counts.
    pub fn new(frame: &'a Frame, config: &WireConfig) -> Result<Self, WireError> {
        let (first_chunk_bytes, chunk_bytes) = config.chunk_bytes()?;
        let bytes = frame.payload.len();
        let too_large = WireError::FrameTooLarge {
            bytes,
            max_bytes: config.max_frame_bytes,
        };
        if bytes > config.max_frame_bytes || u32::try_from(bytes).is_err() {
            return Err(too_large);
        }
        let count = 1 + bytes
            .saturating_sub(first_chunk_bytes)
            .div_ceil(chunk_bytes);
        let count = u16::try_from(count).map_err(|_| too_large)?;
        Ok(Self {
            frame,
            count,
            next: 0,
            chunk_bytes,
        })
    }

    /// How many fragments the frame takes.
    pub fn fragment_count(&self) -> u16 {
        self.count
    }

    /// The next fragment's body into `body` (cleared first); false after
    /// the last.
    pub fn next_into(&mut self, body: &mut Vec<u8>) -> bool {
        let index = self.next;
        if !self.body_into(index, body) {
            return false;
        }
        self.next += 1;
        true
    }

    /// Fragment `index`'s body into `body` (cleared first), the same bytes
    /// each time (a repair sends them again); false past the last.
    pub fn body_into(&self, index: u16, body: &mut Vec<u8>) -> bool {
        if index >= self.count {
            return false;
        }
        let payload = &self.frame.payload;
        // Within the payload for every index below the count (`new`).
        let Some((offset, len)) = fragment_span(index, self.chunk_bytes, payload.len()) else {
            return false;
        };
        let meta = &self.frame.meta;
        // Both fit u32: checked in `new`.
        let header = FragmentHeader {
            camera: meta.camera,
            frame_seq: meta.frame_seq,
            index,
            count: self.count,
            payload_bytes: payload.len() as u32,
            offset: offset as u32,
        };
        header.write(body);
        if index == 0 {
            encode_meta(meta, body);
        }
        body.extend_from_slice(&payload[offset..offset + len]);
        true
    }
}

impl Fragments<'_> {
    /// The parity body of fragments `first .. first + covered` (fewer past
    /// the last) into `body` (cleared first); false when it covers none.
    pub fn parity_into(&self, first: u16, covered: u16, body: &mut Vec<u8>) -> bool {
        let end = first.saturating_add(covered).min(self.count);
        if first >= end {
            return false;
        }
        let meta = &self.frame.meta;
        body.clear();
        body.push(KIND_PARITY);
        body.push(camera_byte(meta.camera));
        body.extend_from_slice(&meta.frame_seq.to_le_bytes());
        body.extend_from_slice(&first.to_le_bytes());
        body.extend_from_slice(&(end - first).to_le_bytes());
        body.extend_from_slice(&self.count.to_le_bytes());
        body.extend_from_slice(&(self.frame.payload.len() as u32).to_le_bytes());
        // Always a full fragment's length, which tells the viewer where
        // each fragment lies in the payload.
        body.resize(PARITY_HEADER_BYTES + self.chunk_bytes, 0);
        let mut fragment = Vec::new();
        for index in first..end {
            self.body_into(index, &mut fragment);
            xor_into(
                body,
                PARITY_HEADER_BYTES,
                &fragment[FRAGMENT_HEADER_BYTES..],
            );
        }
        true
    }
}

/// `data` XORed into `out` from `at` on, `out` grown with zeros to hold it.
pub(crate) fn xor_into(out: &mut Vec<u8>, at: usize, data: &[u8]) {
    if out.len() < at + data.len() {
        out.resize(at + data.len(), 0);
    }
    for (o, d) in out[at..].iter_mut().zip(data) {
        *o ^= d;
    }
}

/// A parity body, parsed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParityView<'a> {
    pub camera: Eye,
    pub frame_seq: u32,
    pub first_index: u16,
    pub covered: u16,
    pub count: u16,
    pub payload_bytes: u32,
    /// The XOR of the covered fragments' bodies after their headers.
    pub xor: &'a [u8],
}

/// A fragment's first [`FRAGMENT_HEADER_BYTES`].
struct FragmentHeader {
    camera: Eye,
    frame_seq: u32,
    index: u16,
    count: u16,
    payload_bytes: u32,
    offset: u32,
}

impl FragmentHeader {
    /// Into `body`, cleared first.
    fn write(&self, body: &mut Vec<u8>) {
        body.clear();
        body.push(KIND_FRAGMENT);
        body.push(camera_byte(self.camera));
        body.extend_from_slice(&self.frame_seq.to_le_bytes());
        body.extend_from_slice(&self.index.to_le_bytes());
        body.extend_from_slice(&self.count.to_le_bytes());
        body.extend_from_slice(&self.payload_bytes.to_le_bytes());
        body.extend_from_slice(&self.offset.to_le_bytes());
    }
}

/// Where fragment `index` of a frame of `payload_bytes` lies in its
/// payload, for fragments of `chunk` bytes after their header (fragment
/// 0's metadata takes its first [`META_BYTES`]); `None` past the payload.
pub(crate) fn fragment_span(
    index: u16,
    chunk: usize,
    payload_bytes: usize,
) -> Option<(usize, usize)> {
    let first_chunk = chunk.checked_sub(META_BYTES)?;
    if index == 0 {
        return Some((0, first_chunk.min(payload_bytes)));
    }
    let offset = first_chunk + (usize::from(index) - 1) * chunk;
    (offset <= payload_bytes).then(|| (offset, chunk.min(payload_bytes - offset)))
}

impl ParityView<'_> {
    /// Fragment `index`'s body rebuilt from `xor_of_others` (this parity
    /// XORed with the covered fragments that came, after their headers):
    /// its header from what the parity says, its length from where it
    /// lies in the payload. `chunk_bytes` is the frame's fragments' data
    /// length after fragment 0 (the parity's XOR is as long).
    pub(crate) fn rebuild(&self, index: u16, xor_of_others: &[u8], body: &mut Vec<u8>) -> bool {
        let Some((offset, data_len)) =
            fragment_span(index, self.xor.len(), self.payload_bytes as usize)
        else {
            return false;
        };
        let len = data_len + if index == 0 { META_BYTES } else { 0 };
        if index >= self.count || len > xor_of_others.len() {
            return false;
        }
        let header = FragmentHeader {
            camera: self.camera,
            frame_seq: self.frame_seq,
            index,
            count: self.count,
            payload_bytes: self.payload_bytes,
            // Within a u32 payload.
            offset: offset as u32,
        };
        header.write(body);
        body.extend_from_slice(&xor_of_others[..len]);
        true
    }
}

impl Iterator for Fragments<'_> {
    type Item = Vec<u8>;

    fn next(&mut self) -> Option<Vec<u8>> {
        let mut body = Vec::new();
        self.next_into(&mut body).then_some(body)
    }
}

/// One fragment, parsed (its lengths checked against each other, not yet
/// against a reassembler's limits).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FragmentView<'a> {
    pub camera: Eye,
    pub frame_seq: u32,
    pub index: u16,
    pub count: u16,
    pub payload_bytes: u32,
    pub offset: u32,
    /// In fragment 0, always.
    pub meta: Option<FrameMeta>,
    pub data: &'a [u8],
}

/// What the viewer's end counted, for the sender's status line.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ReceiverReport {
    pub shown_frames: u64,
    pub lost_frames: u64,
    pub late_fragments: u64,
    pub forged: u64,
    pub replayed: u64,
    /// Datagrams lost over the last quarter second, as a fraction.
    pub loss_fraction: f32,
    /// Bits per second received over the last second.
    pub bitrate_bits_s: f32,
    /// Each camera's newest frame's age (left, right), seconds.
    pub frame_age_s: [Option<f32>; 2],
}

/// A message from the viewer to `gazexr robot`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Control {
    /// The viewer is here (sent every second; every quarter second while
    /// the robot is silent or datagrams are lost): the robot sends its
    /// frames to this datagram's source address. Carries the viewer's
    /// counts.
    Hello(ReceiverReport),
    /// A frame of `camera` was lost: code the next one as a keyframe.
    KeyframeRequest {
        camera: Eye,
        /// The newest frame the viewer could show, if any.
        last_good_frame_seq: Option<u32>,
        /// The newest frame the viewer heard of (completed or given up):
        /// a keyframe sent after it may still be on its way; one sent
        /// before it was lost too.
        newest_frame_seq: Option<u32>,
    },
    /// Fragments of a frame did not come: send them again.
    Repair(RepairRequest),
}

/// The fragments of one frame that the viewer misses: bit `k` of `missing`
/// is fragment `first_index + k`. A frame none of whose fragments came
/// (seen by the gap in the numbers; its count unknown) is asked for whole:
/// from 0, every bit set, and the sender takes the bits its count has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RepairRequest {
    pub camera: Eye,
    pub frame_seq: u32,
    pub first_index: u16,
    pub missing: u64,
}

impl RepairRequest {
    /// The fragment indices asked for, below `count`.
    pub fn indices(&self, count: u16) -> impl Iterator<Item = u16> + '_ {
        (0..64u16)
            .filter(|k| self.missing & (1 << k) != 0)
            .filter_map(|k| self.first_index.checked_add(k))
            .filter(move |&i| i < count)
    }
}

impl Control {
    /// The message's body into `body` (cleared first).
    pub fn encode_into(&self, body: &mut Vec<u8>) {
        body.clear();
        match self {
            Control::Hello(report) => {
                body.push(KIND_HELLO);
                for count in [
                    report.shown_frames,
                    report.lost_frames,
                    report.late_fragments,
                    report.forged,
                    report.replayed,
                ] {
                    body.extend_from_slice(&count.to_le_bytes());
                }
                body.extend_from_slice(&report.loss_fraction.to_le_bytes());
                body.extend_from_slice(&report.bitrate_bits_s.to_le_bytes());
                for age in report.frame_age_s {
                    body.extend_from_slice(&age.unwrap_or(f32::NAN).to_le_bytes());
                }
            }
            Control::KeyframeRequest {
                camera,
                last_good_frame_seq,
                newest_frame_seq,
            } => {
                body.push(KIND_KEYFRAME_REQUEST);
                body.push(camera_byte(*camera));
                for seq in [last_good_frame_seq, newest_frame_seq] {
                    body.push(u8::from(seq.is_some()));
                    body.extend_from_slice(&seq.unwrap_or(0).to_le_bytes());
                }
            }
            Control::Repair(r) => {
                body.push(KIND_REPAIR_REQUEST);
                body.push(camera_byte(r.camera));
                body.extend_from_slice(&r.frame_seq.to_le_bytes());
                body.extend_from_slice(&r.first_index.to_le_bytes());
                body.extend_from_slice(&r.missing.to_le_bytes());
            }
        }
    }
}

/// A datagram's body, parsed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Message<'a> {
    Fragment(FragmentView<'a>),
    Parity(ParityView<'a>),
    Control(Control),
}

/// The message in an opened datagram's body.
pub fn parse(body: &[u8]) -> Result<Message<'_>, WireError> {
    let mut r = Reader(body);
    match r.u8()? {
        KIND_FRAGMENT => parse_fragment(&mut r).map(Message::Fragment),
        KIND_PARITY => parse_parity(&mut r).map(Message::Parity),
        KIND_HELLO => parse_hello(&mut r).map(|h| Message::Control(Control::Hello(h))),
        KIND_KEYFRAME_REQUEST => {
            let camera = camera_from(r.u8()?)?;
            let last_good_frame_seq = r.optional_u32()?;
            let newest_frame_seq = r.optional_u32()?;
            r.end()?;
            Ok(Message::Control(Control::KeyframeRequest {
                camera,
                last_good_frame_seq,
                newest_frame_seq,
            }))
        }
        KIND_REPAIR_REQUEST => {
            let request = RepairRequest {
                camera: camera_from(r.u8()?)?,
                frame_seq: r.u32()?,
                first_index: r.u16()?,
                missing: r.u64()?,
            };
            r.end()?;
            Ok(Message::Control(Control::Repair(request)))
        }
        _ => Err(WireError::Malformed("unknown message kind")),
    }
}

fn parse_fragment<'a>(r: &mut Reader<'a>) -> Result<FragmentView<'a>, WireError> {
    let camera = camera_from(r.u8()?)?;
    let frame_seq = r.u32()?;
    let index = r.u16()?;
    let count = r.u16()?;
    let payload_bytes = r.u32()?;
    let offset = r.u32()?;
    if index >= count {
        return Err(WireError::Malformed("fragment index past the count"));
    }
    let meta = if index == 0 {
        if offset != 0 {
            return Err(WireError::Malformed("fragment 0 not at offset 0"));
        }
        Some(decode_meta(r, camera, frame_seq)?)
    } else {
        None
    };
    let data = r.rest();
    if u64::from(offset) + data.len() as u64 > u64::from(payload_bytes) {
        return Err(WireError::Malformed("fragment past the payload's end"));
    }
    Ok(FragmentView {
        camera,
        frame_seq,
        index,
        count,
        payload_bytes,
        offset,
        meta,
        data,
    })
}

fn parse_parity<'a>(r: &mut Reader<'a>) -> Result<ParityView<'a>, WireError> {
    let camera = camera_from(r.u8()?)?;
    let frame_seq = r.u32()?;
    let first_index = r.u16()?;
    let covered = r.u16()?;
    let count = r.u16()?;
    let payload_bytes = r.u32()?;
    if covered == 0 || u32::from(first_index) + u32::from(covered) > u32::from(count) {
        return Err(WireError::Malformed("a parity past the fragment count"));
    }
    if covered > MAX_PARITY_GROUP {
        return Err(WireError::Malformed("a parity over too many fragments"));
    }
    let xor = r.rest();
    if xor.len() <= META_BYTES {
        return Err(WireError::Malformed("a parity too short for fragment 0"));
    }
    Ok(ParityView {
        camera,
        frame_seq,
        first_index,
        covered,
        count,
        payload_bytes,
        xor,
    })
}

fn parse_hello(r: &mut Reader<'_>) -> Result<ReceiverReport, WireError> {
    let mut report = ReceiverReport {
        shown_frames: r.u64()?,
        lost_frames: r.u64()?,
        late_fragments: r.u64()?,
        forged: r.u64()?,
        replayed: r.u64()?,
        loss_fraction: r.finite_f32()?,
        bitrate_bits_s: r.finite_f32()?,
        frame_age_s: [None; 2],
    };
    for age in &mut report.frame_age_s {
        let value = r.f32()?;
        *age = match value {
            v if v.is_nan() => None,
            v if v.is_finite() => Some(v),
            _ => return Err(WireError::Malformed("an infinite frame age")),
        };
    }
    r.end()?;
    Ok(report)
}

/// A camera's place in per-camera arrays (left, right), and its byte on
/// the wire.
pub(crate) fn camera_index(camera: Eye) -> usize {
    match camera {
        Eye::Left => 0,
        Eye::Right => 1,
    }
}

fn camera_byte(camera: Eye) -> u8 {
    camera_index(camera) as u8
}

fn camera_from(byte: u8) -> Result<Eye, WireError> {
    match byte {
        0 => Ok(Eye::Left),
        1 => Ok(Eye::Right),
        _ => Err(WireError::Malformed("no such camera")),
    }
}

fn encode_meta(meta: &FrameMeta, out: &mut Vec<u8>) {
    let neck = meta.neck.unwrap_or_default();
    out.extend_from_slice(&meta.capture_stamp_unix_s.to_le_bytes());
    for angle in [
        meta.eyes.tilt_deg,
        meta.eyes.version_deg,
        meta.eyes.vergence_deg,
    ] {
        out.extend_from_slice(&angle.to_le_bytes());
    }
    out.push(u8::from(meta.neck.is_some()));
    for angle in [neck.pitch_deg, neck.roll_deg, neck.yaw_deg] {
        out.extend_from_slice(&angle.to_le_bytes());
    }
    out.push(u8::from(meta.keyframe));
    for side in [
        meta.source_width_px,
        meta.source_height_px,
        meta.coded_width_px,
        meta.coded_height_px,
    ] {
        out.extend_from_slice(&side.to_le_bytes());
    }
    for value in [
        meta.fovea_centre_px[0],
        meta.fovea_centre_px[1],
        meta.fovea_radius_px,
    ] {
        out.extend_from_slice(&value.to_le_bytes());
    }
    out.push(match meta.layout {
        FoveaLayout::Separable => 0,
        FoveaLayout::Inset => 1,
    });
}

fn decode_meta(r: &mut Reader<'_>, camera: Eye, frame_seq: u32) -> Result<FrameMeta, WireError> {
    let capture_stamp_unix_s = r.finite_f64()?;
    let eyes = JointAngles {
        tilt_deg: r.finite_f64()?,
        version_deg: r.finite_f64()?,
        vergence_deg: r.finite_f64()?,
    };
    let has_neck = r.flag()?;
    let neck = NeckAngles {
        pitch_deg: r.finite_f64()?,
        roll_deg: r.finite_f64()?,
        yaw_deg: r.finite_f64()?,
    };
    let keyframe = r.flag()?;
    let mut sides = [0u32; 4];
    for side in &mut sides {
        *side = r.u32()?;
        if *side > MAX_IMAGE_SIDE_PX {
            return Err(WireError::Malformed("an image side over the limit"));
        }
    }
    let fovea_centre_px = [r.finite_f32()?, r.finite_f32()?];
    let fovea_radius_px = r.finite_f32()?;
    if fovea_radius_px < 0.0 {
        return Err(WireError::Malformed("a negative fovea radius"));
    }
    let layout = match r.u8()? {
        0 => FoveaLayout::Separable,
        1 => FoveaLayout::Inset,
        _ => return Err(WireError::Malformed("no such fovea layout")),
    };
    let [source_width_px, source_height_px, coded_width_px, coded_height_px] = sides;
    let meta = FrameMeta {
        camera,
        frame_seq,
        capture_stamp_unix_s,
        eyes,
        neck: has_neck.then_some(neck),
        keyframe,
        source_width_px,
        source_height_px,
        coded_width_px,
        coded_height_px,
        fovea_centre_px,
        fovea_radius_px,
        layout,
    };
    if meta.warp().is_none() {
        return Err(WireError::Malformed(
            "an inset fovea with no room for its crop in the coded size",
        ));
    }
    Ok(meta)
}

/// Reads little-endian numbers off a body; running out is malformed.
struct Reader<'a>(&'a [u8]);

impl<'a> Reader<'a> {
    fn take<const N: usize>(&mut self) -> Result<[u8; N], WireError> {
        let (head, rest) = self
            .0
            .split_first_chunk::<N>()
            .ok_or(WireError::Malformed("a message cut short"))?;
        self.0 = rest;
        Ok(*head)
    }

    fn u8(&mut self) -> Result<u8, WireError> {
        Ok(self.take::<1>()?[0])
    }

    fn flag(&mut self) -> Result<bool, WireError> {
        match self.u8()? {
            0 => Ok(false),
            1 => Ok(true),
            _ => Err(WireError::Malformed("a flag neither 0 nor 1")),
        }
    }

    fn u16(&mut self) -> Result<u16, WireError> {
        self.take().map(u16::from_le_bytes)
    }

    fn u32(&mut self) -> Result<u32, WireError> {
        self.take().map(u32::from_le_bytes)
    }

    /// A flag, then a u32 that counts only when the flag is set.
    fn optional_u32(&mut self) -> Result<Option<u32>, WireError> {
        let present = self.flag()?;
        let value = self.u32()?;
        Ok(present.then_some(value))
    }

    fn u64(&mut self) -> Result<u64, WireError> {
        self.take().map(u64::from_le_bytes)
    }

    fn f32(&mut self) -> Result<f32, WireError> {
        self.take().map(f32::from_le_bytes)
    }

    fn finite_f32(&mut self) -> Result<f32, WireError> {
        Some(self.f32()?)
            .filter(|v| v.is_finite())
            .ok_or(WireError::Malformed("a number that is not finite"))
    }

    fn finite_f64(&mut self) -> Result<f64, WireError> {
        Some(f64::from_le_bytes(self.take()?))
            .filter(|v| v.is_finite())
            .ok_or(WireError::Malformed("a number that is not finite"))
    }

    fn rest(&mut self) -> &'a [u8] {
        std::mem::take(&mut self.0)
    }

    fn end(&self) -> Result<(), WireError> {
        if self.0.is_empty() {
            Ok(())
        } else {
            Err(WireError::Malformed("bytes after the message's end"))
        }
    }
}

#[cfg(test)]
pub(crate) mod tests;
