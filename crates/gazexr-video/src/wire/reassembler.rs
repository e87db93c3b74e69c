//! Frames back from fragments in any order, per camera: a fragment of a
//! frame no newer than the newest one completed or given up is late and
//! dropped. Without repair ([`ReassemblerConfig::keyframe_only`]) the newest
//! frame wins: an incomplete frame is given up when a newer one completes,
//! when a newer one needs its room, or after
//! [`ReassemblerConfig::assembly_timeout_s`] without a fragment. Memory is
//! bounded: at most [`ReassemblerConfig::max_frames_in_assembly`] frames
//! per camera (with repair, frames known only by their number count too),
//! each at most [`ReassemblerConfig::max_frame_bytes`].
//!
//! # Repair
//!
//! With [`ReassemblerConfig::repair`] set, frames come out in order and a
//! missing fragment is asked for again before anything is given up: a
//! frame that completes after an incomplete older one waits
//! ([`Pushed::Waiting`]), [`Reassembler::repairs_due`] lists what to ask
//! the sender for (a fragment not there a moment after its frame's newest
//! one, a frame missing from the numbers), and when the repair completes
//! the older frame, it and the frames that waited come out together
//! ([`Reassembler::take_released`]). A frame still incomplete the repair
//! deadline after its newest fragment is given up as below; a keyframe
//! that completes overtakes every older frame; paused
//! ([`Reassembler::pause_repair`]), it works as without repair. On a long link the round trip is a few milliseconds, so a
//! repair comes back within a frame, where a keyframe costs several
//! frames' bits and time.
//!
//! A frame that never completed (lost: a gap in the frame numbers, or given
//! up) makes the camera [need a keyframe](Reassembler::needs_keyframe): a
//! frame coded against the lost one would decode to garbage, so the frames
//! after it are held back ([`Pushed::HeldForKeyframe`]) until a keyframe
//! completes, and the receiver asks the sender for one meanwhile. A new
//! sender session (a restart: numbers start again) forgets everything and
//! waits for a keyframe too.

use gazexr_core::stereo::Eye;

use std::collections::VecDeque;

use super::{
    camera_index, encode_meta, fragment_span, parse, xor_into, FragmentView, Frame, FrameMeta,
    Message, ParityView, RepairRequest, DEFAULT_MAX_FRAME_BYTES, META_BYTES,
};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReassemblerConfig {
    /// Frames in assembly at once, per camera; a fragment of a new frame
    /// when all are taken gives up the oldest.
    pub max_frames_in_assembly: usize,
    /// Without repair, a frame with no new fragment for this long is given
    /// up (seconds): counted from the frame's last fragment, so a large
    /// keyframe trickling through a slow link is not cut off. (With
    /// repair, [`RepairConfig::deadline_s`] does this.)
    pub assembly_timeout_s: f64,
    /// The largest payload taken; a fragment saying more is malformed.
    pub max_frame_bytes: usize,
    /// Hold back the frames after a loss until a keyframe (true for a codec
    /// whose frames refer to the one before; false for one that recovers by
    /// itself, by intra refresh or with every frame intra).
    pub hold_until_keyframe: bool,
    /// Ask for missing fragments again and hand frames out in order;
    /// `None`: newest wins at once and a loss waits for a keyframe.
    pub repair: Option<RepairConfig>,
}

impl Default for ReassemblerConfig {
    /// Repair on, room for 8 frames per camera (a quarter second at 30 Hz).
    fn default() -> Self {
        Self {
            max_frames_in_assembly: 8,
            assembly_timeout_s: 0.2,
            max_frame_bytes: DEFAULT_MAX_FRAME_BYTES,
            hold_until_keyframe: true,
            repair: Some(RepairConfig::default()),
        }
    }
}

impl ReassemblerConfig {
    /// Without repair: a loss waits for a keyframe, and an incomplete frame
    /// is given up when a newer one completes.
    pub fn keyframe_only() -> Self {
        Self {
            max_frames_in_assembly: 3,
            repair: None,
            ..Self::default()
        }
    }
}

/// When missing fragments are asked for again, and for how long.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RepairConfig {
    /// A frame still incomplete this long after its newest fragment is
    /// missing some (seconds): longer than the spread of one frame's
    /// datagrams (a burst, jitter, the two cameras' frames interleaved in a
    /// capped path's queue), shorter than a frame.
    pub ask_after_s: f64,
    /// Sooner where the order of arrival tells (a path keeps its packets'
    /// order): a fragment missing below one that came, or any a frame
    /// misses once a newer frame of its camera began, is asked for this
    /// long after the newest fragment (seconds; jitter's slack).
    pub hole_grace_s: f64,
    /// Asked again at most this often (seconds): a round trip and a queue.
    pub ask_again_s: f64,
    /// A frame still incomplete this long after its newest fragment (its
    /// first sign, for one missing from the numbers; seconds) is given up
    /// and a keyframe asked for: the freeze a loss may cost before the
    /// slower way is taken.
    pub deadline_s: f64,
}

impl Default for RepairConfig {
    fn default() -> Self {
        Self {
            ask_after_s: 0.005,
            hole_grace_s: 0.001,
            ask_again_s: 0.015,
            deadline_s: 0.08,
        }
    }
}

/// What one camera's fragments came to.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AssemblyCounts {
    /// Fragments taken in (not late, duplicate or malformed).
    pub fragments: u64,
    /// Frames whose every fragment came.
    pub completed: u64,
    /// Completed frames handed out (the others were held back).
    pub yielded: u64,
    /// Completed frames never handed out: after a loss, before a keyframe
    /// (or, with repair, waiting for an older frame that a keyframe
    /// overtook).
    pub held_for_keyframe: u64,
    /// Fragments of a frame no newer than the newest completed or given up.
    pub late: u64,
    /// Fragments that came twice.
    pub duplicate: u64,
    /// Frame numbers that never completed (seen by gaps, or given up).
    pub lost: u64,
    /// Frames given up with some of their fragments in.
    pub abandoned: u64,
    /// Fragments over the limits or disagreeing with their frame's others.
    pub malformed: u64,
    /// Repair requests listed ([`Reassembler::repairs_due`]).
    pub repair_requests: u64,
    /// Frames completed after a repair request for them.
    pub repaired: u64,
    /// Fragments rebuilt from a parity datagram (no round trip).
    pub rebuilt: u64,
    /// Parity datagrams that found every fragment they cover in.
    pub parity_unused: u64,
}

/// What a fragment did.
#[derive(Debug, Clone, PartialEq)]
pub enum Pushed {
    /// Taken in; its frame is not complete yet.
    Incomplete,
    /// It completed a frame that can be shown.
    Frame(Frame),
    /// It completed a frame that is held back: the camera needs a keyframe.
    HeldForKeyframe { frame_seq: u32 },
    /// It completed a frame that waits for an older one's repair.
    Waiting { frame_seq: u32 },
    /// Of a frame no newer than the newest completed or given up: dropped.
    Late,
    /// Came before: dropped.
    Duplicate,
    /// Over the limits or disagreeing with its frame's other fragments.
    Malformed(&'static str),
}

/// Why a datagram found no slot ([`Pushed`]'s cases without a frame).
#[derive(Debug, Clone, Copy)]
enum Refused {
    Late,
    Malformed(&'static str),
}

impl From<Refused> for Pushed {
    fn from(refused: Refused) -> Self {
        match refused {
            Refused::Late => Pushed::Late,
            Refused::Malformed(why) => Pushed::Malformed(why),
        }
    }
}

/// A frame being put together.
#[derive(Debug)]
struct Slot {
    frame_seq: u32,
    count: u16,
    payload: Vec<u8>,
    /// One bit per fragment index.
    received: Vec<u64>,
    received_fragments: u16,
    /// Each fragment's (offset, length), to check that they tile the payload.
    spans: Vec<(u32, u32)>,
    meta: Option<FrameMeta>,
    last_fragment_s: f64,
    /// Repair mode: every fragment in, waiting for an older frame.
    complete: bool,
    last_asked_s: Option<f64>,
    /// The highest fragment index that came.
    highest_index: Option<u16>,
    /// A newer frame of the camera began: nothing more of this one is
    /// coming unasked.
    overtaken: bool,
    /// Asked for since its newest fragment came.
    asked_since_fragment: bool,
    /// Parity that still misses two or more of its fragments: (first
    /// index, fragments covered, XOR).
    parities: Vec<(u16, u16, Vec<u8>)>,
    /// A full fragment's bytes after its header, once a fragment before
    /// the last told it: a parity's XOR must be as long.
    chunk_bytes: Option<usize>,
}

/// What a fragment or a parity says of its frame's shape.
#[derive(Debug, Clone, Copy)]
struct Shape {
    frame_seq: u32,
    count: u16,
    payload_bytes: u32,
}

impl From<&FragmentView<'_>> for Shape {
    fn from(f: &FragmentView<'_>) -> Self {
        Self {
            frame_seq: f.frame_seq,
            count: f.count,
            payload_bytes: f.payload_bytes,
        }
    }
}

impl From<&ParityView<'_>> for Shape {
    fn from(p: &ParityView<'_>) -> Self {
        Self {
            frame_seq: p.frame_seq,
            count: p.count,
            payload_bytes: p.payload_bytes,
        }
    }
}

impl Slot {
    fn new(f: Shape, now_s: f64) -> Self {
        Self {
            frame_seq: f.frame_seq,
            count: f.count,
            payload: vec![0; f.payload_bytes as usize],
            received: vec![0; usize::from(f.count).div_ceil(64)],
            received_fragments: 0,
            spans: Vec::new(),
            meta: None,
            last_fragment_s: now_s,
            complete: false,
            last_asked_s: None,
            highest_index: None,
            overtaken: false,
            asked_since_fragment: false,
            parities: Vec::new(),
            chunk_bytes: None,
        }
    }

    /// A frame known only by the gap in the numbers.
    fn missing(frame_seq: u32, now_s: f64) -> Self {
        Self {
            frame_seq,
            count: 0,
            payload: Vec::new(),
            received: Vec::new(),
            received_fragments: 0,
            spans: Vec::new(),
            meta: None,
            last_fragment_s: now_s,
            complete: false,
            last_asked_s: None,
            highest_index: None,
            // Known by a newer frame's fragment.
            overtaken: true,
            asked_since_fragment: false,
            parities: Vec::new(),
            chunk_bytes: None,
        }
    }

    /// Whether a parity's XOR is as long as this frame's fragments (when
    /// known): one of another length rebuilds nothing true.
    fn parity_fits(&self, xor_bytes: usize) -> bool {
        self.chunk_bytes.is_none_or(|c| c == xor_bytes)
    }

    /// The fragments of `first .. first + covered` not in yet.
    fn missing_in(&self, first: u16, covered: u16) -> impl Iterator<Item = u16> + '_ {
        (first..first.saturating_add(covered).min(self.count)).filter(|&i| !self.has(i))
    }

    /// The one fragment a parity (`first`, `covered`, `xor`) lacks, rebuilt
    /// into `body` from the fragments in; false unless exactly one lacks.
    fn rebuild(&self, parity: &ParityView<'_>, body: &mut Vec<u8>) -> bool {
        let mut missing = self.missing_in(parity.first_index, parity.covered);
        let (Some(index), None) = (missing.next(), missing.next()) else {
            return false;
        };
        let chunk = parity.xor.len();
        let mut xor = parity.xor.to_vec();
        let mut scratch = Vec::with_capacity(chunk);
        for i in parity.first_index..parity.first_index + parity.covered {
            if i == index {
                continue;
            }
            let Some((offset, len)) = fragment_span(i, chunk, self.payload.len()) else {
                return false;
            };
            scratch.clear();
            if i == 0 {
                let Some(meta) = &self.meta else {
                    return false;
                };
                encode_meta(meta, &mut scratch);
            }
            scratch.extend_from_slice(&self.payload[offset..offset + len]);
            xor_into(&mut xor, 0, &scratch);
        }
        parity.rebuild(index, &xor, body)
    }

    /// What to ask the sender for now, if anything is due by `repair` on a
    /// path whose datagrams come `spacing_s` apart within a frame.
    fn ask(
        &mut self,
        camera: Eye,
        (repair, spacing_s, parity_group): (&RepairConfig, f64, Option<u16>),
        now_s: f64,
        out: &mut Vec<RepairRequest>,
    ) {
        let quiet_s = now_s - self.last_fragment_s;
        // A slow path spreads a frame's datagrams: quiet is a few spacings.
        let ask_after_s = repair.ask_after_s.max(3.0 * spacing_s);
        let ask_again_s = repair.ask_again_s.max(4.0 * spacing_s);
        let again = self.last_asked_s.is_none_or(|t| now_s - t >= ask_again_s);
        if self.complete || !again || quiet_s < repair.hole_grace_s {
            return;
        }
        // Up to which index the missing fragments are due: all of them once
        // the frame is quiet or overtaken, else the holes below the highest.
        // With parity after every `g` fragments, a hole waits for its
        // group's parity: due once a fragment past it came.
        let due_below = if quiet_s >= ask_after_s || self.overtaken {
            usize::from(self.count)
        } else {
            let due = match (self.highest_index, parity_group) {
                (Some(h), Some(g)) if g > 0 => usize::from(h / g * g),
                (Some(h), _) => usize::from(h),
                (None, _) => return,
            };
            // A group whose parity came short of two is due now.
            let kept_end = self.parities.iter().map(|(first, covered, _)| {
                usize::from(first.saturating_add(*covered)).min(usize::from(self.count))
            });
            kept_end.fold(due, usize::max)
        };
        let request = |first_index, missing| RepairRequest {
            camera,
            frame_seq: self.frame_seq,
            first_index,
            missing,
        };
        if self.is_missing_whole() {
            self.last_asked_s = Some(now_s);
            out.push(request(0, u64::MAX));
            return;
        }
        let before = out.len();
        for (word, &bits) in self.received.iter().enumerate() {
            let first = word * 64;
            if first >= due_below {
                break;
            }
            let in_range = due_below - first;
            let mask = if in_range >= 64 {
                u64::MAX
            } else {
                (1 << in_range) - 1
            };
            let missing = !bits & mask;
            if missing != 0 {
                // `first` < count ≤ u16::MAX.
                out.push(request(first as u16, missing));
            }
        }
        if out.len() > before {
            self.last_asked_s = Some(now_s);
            self.asked_since_fragment = true;
        }
    }

    /// Known only by the gap in the numbers: no fragment came yet (a
    /// fragment's count is at least 1).
    fn is_missing_whole(&self) -> bool {
        self.count == 0
    }

    fn has(&self, index: u16) -> bool {
        let i = usize::from(index);
        self.received[i / 64] & (1 << (i % 64)) != 0
    }

    /// Takes the fragment in (checked against the slot); complete?
    fn fill(&mut self, f: &FragmentView<'_>, now_s: f64) -> bool {
        let i = usize::from(f.index);
        self.received[i / 64] |= 1 << (i % 64);
        let offset = f.offset as usize;
        self.payload[offset..offset + f.data.len()].copy_from_slice(f.data);
        self.received_fragments += 1;
        self.highest_index = self.highest_index.max(Some(f.index));
        // A fragment's length fits u32: it lies within a u32-sized payload.
        self.spans.push((f.offset, f.data.len() as u32));
        if f.meta.is_some() {
            self.meta = f.meta;
        }
        if f.index + 1 < self.count {
            let header = if f.index == 0 { META_BYTES } else { 0 };
            self.chunk_bytes = Some(f.data.len() + header);
            // Kept parity of another length is of no use.
            let chunk = self.chunk_bytes;
            self.parities.retain(|(.., x)| Some(x.len()) == chunk);
        }
        self.last_fragment_s = now_s;
        self.received_fragments == self.count
    }

    /// Whether the fragments cover the payload end to end, without overlap.
    fn tiles_payload(&mut self) -> bool {
        self.spans.sort_unstable();
        let mut end = 0u64;
        for &(offset, len) in &self.spans {
            if u64::from(offset) != end {
                return false;
            }
            end += u64::from(len);
        }
        end == self.payload.len() as u64
    }
}

/// One camera's frames in assembly and what it knows of its stream.
#[derive(Debug)]
struct CameraAssembly {
    /// The newest frame completed (repair: handed out or held) or given
    /// up: anything not newer is late.
    bar: Option<u32>,
    slots: Vec<Slot>,
    needs_keyframe: bool,
    last_good: Option<u32>,
    counts: AssemblyCounts,
    /// The time between a frame's datagrams, averaged (seconds).
    spacing_s: f64,
    /// The sender's parity group and the newest frame that had parity.
    parity: Option<(u16, u32)>,
}

impl Default for CameraAssembly {
    fn default() -> Self {
        Self {
            bar: None,
            slots: Vec::new(),
            // The first frame shown must decode alone.
            needs_keyframe: true,
            last_good: None,
            counts: AssemblyCounts::default(),
            spacing_s: 0.0,
            parity: None,
        }
    }
}

/// Frames after the newest with parity that still expect it: the sender
/// may have stopped (the loss it saw went away).
const PARITY_EXPECTED_FRAMES: u32 = 2;

/// Parity datagrams kept per frame, waiting for a second fragment of
/// their group (the sender's groups are at least 4 fragments: 64 cover a
/// frame of 256, over 300 kB).
const MAX_KEPT_PARITIES: usize = 64;

impl CameraAssembly {
    fn is_late(&self, frame_seq: u32) -> bool {
        self.bar.is_some_and(|bar| frame_seq <= bar)
    }

    /// Gives up every frame up to `frame_seq`, which itself never completed.
    fn abandon_through(&mut self, frame_seq: u32) {
        let (mut abandoned, mut unnumbered, mut waiting) = (0u64, 0u64, 0u64);
        self.slots.retain(|s| {
            if s.frame_seq > frame_seq {
                return true;
            }
            match (s.complete, s.is_missing_whole()) {
                (true, _) => waiting += 1,
                (false, true) => unnumbered += 1,
                (false, false) => abandoned += 1,
            }
            false
        });
        self.counts.abandoned += abandoned;
        // Complete but waiting for one of these: never handed out.
        self.counts.held_for_keyframe += waiting;
        self.counts.lost += match self.bar {
            Some(bar) if frame_seq > bar => u64::from(frame_seq - bar).saturating_sub(waiting),
            Some(_) => 0,
            None => abandoned + unnumbered,
        };
        self.bar = Some(self.bar.map_or(frame_seq, |bar| bar.max(frame_seq)));
        self.needs_keyframe = true;
    }

    /// Without repair: `frame_seq` completed, and the frames before it that
    /// did not are lost.
    fn complete(&mut self, frame_seq: u32) {
        let before = self.slots.len();
        self.slots.retain(|s| s.frame_seq > frame_seq);
        let abandoned = (before - self.slots.len()) as u64;
        self.counts.abandoned += abandoned;
        let lost = match self.bar {
            Some(bar) => u64::from(frame_seq - bar - 1),
            None => abandoned,
        };
        self.counts.lost += lost;
        if lost > 0 {
            self.needs_keyframe = true;
        }
        self.bar = Some(frame_seq);
        self.counts.completed += 1;
    }

    /// The newest frame number known: completed, given up or in assembly.
    fn newest_known(&self) -> Option<u32> {
        let in_assembly = self.slots.iter().map(|s| s.frame_seq).max();
        in_assembly.max(self.bar)
    }

    /// The slot of the oldest frame in assembly.
    fn oldest(&self) -> Option<usize> {
        (0..self.slots.len()).min_by_key(|&i| self.slots[i].frame_seq)
    }

    /// Repair: a slot for each frame number between the newest known and
    /// `frame_seq` (none of their fragments came), so that they are asked
    /// for; more than there is room for are given up at once.
    fn note_gap(&mut self, frame_seq: u32, max_slots: usize, now_s: f64) {
        let Some(newest) = self.newest_known().filter(|&n| n < frame_seq) else {
            return;
        };
        let gap = frame_seq - newest - 1;
        if gap as usize >= max_slots {
            self.abandon_through(frame_seq - 1);
            return;
        }
        for missing in newest + 1..frame_seq {
            self.slots.push(Slot::missing(missing, now_s));
        }
    }

    /// The slot of the fragment's frame, opened if need be; `None` when the
    /// frame is older than every frame in assembly and there is no room.
    fn slot_for(&mut self, f: Shape, config: &ReassemblerConfig, now_s: f64) -> Option<usize> {
        if let Some(i) = self.slots.iter().position(|s| s.frame_seq == f.frame_seq) {
            return Some(i);
        }
        let max_slots = config.max_frames_in_assembly.max(1);
        if config.repair.is_some() {
            self.note_gap(f.frame_seq, max_slots, now_s);
        }
        while self.slots.len() >= max_slots {
            let oldest = self.slots.iter().map(|s| s.frame_seq).min()?;
            if f.frame_seq < oldest {
                return None;
            }
            self.abandon_through(oldest);
        }
        for older in self.slots.iter_mut().filter(|s| s.frame_seq < f.frame_seq) {
            older.overtaken = true;
        }
        self.slots.push(Slot::new(f, now_s));
        Some(self.slots.len() - 1)
    }

    /// The slot of a frame of shape `f` (opened if need be, taking the
    /// place of one known only by its number), or what the datagram came
    /// to: late, or at odds with its frame's size.
    fn shaped_slot(
        &mut self,
        f: Shape,
        config: &ReassemblerConfig,
        now_s: f64,
    ) -> Result<usize, Refused> {
        let Some(i) = self.slot_for(f, config, now_s) else {
            self.counts.late += 1;
            return Err(Refused::Late);
        };
        let slot = &mut self.slots[i];
        if slot.is_missing_whole() {
            // The first datagram of a frame asked for whole.
            let asked = slot.last_asked_s;
            *slot = Slot::new(f, now_s);
            slot.last_asked_s = asked;
            slot.overtaken = true;
        }
        if slot.count != f.count || slot.payload.len() != f.payload_bytes as usize {
            self.counts.malformed += 1;
            return Err(Refused::Malformed(
                "fragments of one frame disagree on its size",
            ));
        }
        Ok(i)
    }

    /// The parity group to wait for in frame `frame_seq`, if any.
    fn parity_group(&self, frame_seq: u32) -> Option<u16> {
        self.parity
            .filter(|&(_, seq)| frame_seq <= seq.saturating_add(PARITY_EXPECTED_FRAMES))
            .map(|(group, _)| group)
    }

    /// Repair: hands out, in order, the complete frames that no incomplete
    /// older one holds up (held back instead while a keyframe is needed),
    /// and gives a number gap a slot of its own.
    fn flush(&mut self, config: &ReassemblerConfig, now_s: f64, out: &mut VecDeque<Frame>) {
        while let Some(i) = self.oldest() {
            let seq = self.slots[i].frame_seq;
            if let Some(next) = self.bar.map(|bar| bar + 1).filter(|&next| seq > next) {
                // Numbers between what came out and what is in assembly
                // (the newest completed before older ones were heard of).
                let gap = (seq - next) as usize;
                if gap + self.slots.len() > config.max_frames_in_assembly.max(1) {
                    self.abandon_through(seq - 1);
                    continue;
                }
                for missing in next..seq {
                    self.slots.push(Slot::missing(missing, now_s));
                }
                return;
            }
            if !self.slots[i].complete {
                return;
            }
            let slot = self.slots.swap_remove(i);
            self.bar = Some(seq);
            let Some(meta) = slot.meta else {
                continue; // checked when it completed
            };
            if !meta.keyframe && self.needs_keyframe && config.hold_until_keyframe {
                self.counts.held_for_keyframe += 1;
                continue;
            }
            self.needs_keyframe = false;
            self.last_good = Some(seq);
            self.counts.yielded += 1;
            out.push_back(Frame {
                meta,
                payload: slot.payload,
            });
        }
    }
}

/// Frames back from fragments, for both cameras of one sender.
#[derive(Debug)]
pub struct Reassembler {
    config: ReassemblerConfig,
    session_id: Option<u64>,
    cameras: [CameraAssembly; 2],
    /// Repair: frames handed out beyond the one a push returned.
    released: VecDeque<Frame>,
    /// Repair paused: nothing asked for, and a frame that completes gives
    /// up the older ones at once (as without repair).
    paused: bool,
}

impl Reassembler {
    pub fn new(config: ReassemblerConfig) -> Self {
        Self {
            config,
            session_id: None,
            cameras: Default::default(),
            released: VecDeque::new(),
            paused: false,
        }
    }

    /// Pauses repair (or resumes it): on an overfull path, where asking
    /// again adds to what it cannot carry and waiting for repairs that do
    /// not come costs a deadline per loss.
    pub fn pause_repair(&mut self, paused: bool) {
        self.paused = paused;
    }

    pub fn config(&self) -> &ReassemblerConfig {
        &self.config
    }

    /// Takes a fragment of sender session `session_id` that arrived at
    /// `now_s` (any monotonic seconds); a new session starts afresh. With
    /// repair, one fragment can hand out several frames: the first comes
    /// back here, the others from [`Reassembler::take_released`], which the
    /// caller drains after each push.
    pub fn push(&mut self, session_id: u64, f: &FragmentView<'_>, now_s: f64) -> Pushed {
        self.push_fragment(session_id, f, now_s, false)
    }

    /// [`Reassembler::push`]; a `rebuilt` fragment (from parity) came with
    /// another datagram, so it says nothing of the path's spacing.
    fn push_fragment(
        &mut self,
        session_id: u64,
        f: &FragmentView<'_>,
        now_s: f64,
        rebuilt: bool,
    ) -> Pushed {
        let config = self.config;
        let cam = match self.camera_of(session_id, f.camera, f.payload_bytes) {
            Ok(cam) => cam,
            Err(refused) => return refused.into(),
        };
        if cam.is_late(f.frame_seq) {
            cam.counts.late += 1;
            return Pushed::Late;
        }
        let i = match cam.shaped_slot(f.into(), &config, now_s) {
            Ok(i) => i,
            Err(refused) => return refused.into(),
        };
        let slot = &mut cam.slots[i];
        if slot.has(f.index) || slot.complete {
            cam.counts.duplicate += 1;
            return Pushed::Duplicate;
        }
        cam.counts.fragments += 1;
        // (Not the first after a request: that gap may be a round trip.)
        let after_request = std::mem::take(&mut slot.asked_since_fragment);
        if slot.received_fragments > 0 && !after_request && !rebuilt {
            // The spacing of a frame's datagrams, quick to rise (a slow
            // path must not see losses in datagrams still on their way)
            // and slow to fall (a loss between two counts double: leaning
            // slow only waits longer).
            let gap_s = (now_s - slot.last_fragment_s).clamp(0.0, 0.1);
            let weight = match cam.spacing_s {
                0.0 => 1.0,
                s if gap_s > s => 0.5,
                _ => 0.125,
            };
            cam.spacing_s += (gap_s - cam.spacing_s) * weight;
        }
        if !slot.fill(f, now_s) {
            return self.rebuild_held(session_id, f.camera, i, f.index, now_s);
        }
        // Overlapping offsets leave bytes unwritten: not a frame.
        let covered = slot.tiles_payload();
        let Some(meta) = slot.meta.filter(|_| covered) else {
            cam.counts.malformed += 1;
            cam.abandon_through(f.frame_seq);
            return Pushed::Malformed("a frame's fragments do not cover its payload");
        };
        if config.repair.is_none() {
            let slot = cam.slots.swap_remove(i);
            return self.finish(f.camera, slot, meta);
        }
        self.complete_in_order(f.camera, i, meta, now_s)
    }

    /// The assembly of `camera` for a datagram of sender session
    /// `session_id` (a new session starts afresh) whose frame is
    /// `payload_bytes` long; refused over the size limit.
    fn camera_of(
        &mut self,
        session_id: u64,
        camera: Eye,
        payload_bytes: u32,
    ) -> Result<&mut CameraAssembly, Refused> {
        if self.session_id != Some(session_id) {
            self.start_session(session_id);
        }
        let cam = &mut self.cameras[camera_index(camera)];
        if payload_bytes as usize > self.config.max_frame_bytes {
            cam.counts.malformed += 1;
            return Err(Refused::Malformed("a frame over the size limit"));
        }
        Ok(cam)
    }

    /// Takes a parity datagram (see [`Reassembler::push`]): when one of
    /// the fragments it covers is missing, that fragment is rebuilt and
    /// taken as if it had come; with two or more missing it is kept for
    /// the fragments (or repairs) still to come.
    pub fn push_parity(&mut self, session_id: u64, p: &ParityView<'_>, now_s: f64) -> Pushed {
        let config = self.config;
        let cam = match self.camera_of(session_id, p.camera, p.payload_bytes) {
            Ok(cam) => cam,
            Err(refused) => return refused.into(),
        };
        // A group short of the frame's end tells the group's size.
        let newest = cam
            .parity
            .map_or(p.frame_seq, |(_, seq)| seq.max(p.frame_seq));
        if p.first_index.saturating_add(p.covered) < p.count {
            cam.parity = Some((p.covered, newest));
        } else if let Some((_, seq)) = &mut cam.parity {
            *seq = newest;
        }
        if cam.is_late(p.frame_seq) {
            // Its frame came whole (the last group's parity follows the
            // frame's last fragment): not a late fragment.
            cam.counts.parity_unused += 1;
            return Pushed::Late;
        }
        let i = match cam.shaped_slot(p.into(), &config, now_s) {
            Ok(i) => i,
            Err(refused) => return refused.into(),
        };
        let slot = &mut cam.slots[i];
        if !slot.parity_fits(p.xor.len()) {
            cam.counts.malformed += 1;
            return Pushed::Malformed("a parity of another length than its frame's fragments");
        }
        match slot.missing_in(p.first_index, p.covered).count() {
            0 => {
                cam.counts.parity_unused += 1;
                Pushed::Duplicate
            }
            1 => {
                let mut body = Vec::new();
                if !slot.rebuild(p, &mut body) {
                    cam.counts.malformed += 1;
                    return Pushed::Malformed("a parity that rebuilds no fragment");
                }
                self.push_rebuilt(session_id, &body, now_s)
            }
            _ => {
                // One kept per group, at most MAX_KEPT_PARITIES, and no
                // more bytes than the frame's payload or one parity (a
                // peer's parity claims any count).
                let kept: usize = slot.parities.iter().map(|(.., x)| x.len()).sum();
                if slot
                    .parities
                    .iter()
                    .all(|(first, ..)| *first != p.first_index)
                    && slot.parities.len() < MAX_KEPT_PARITIES
                    && kept + p.xor.len() <= slot.payload.len().max(p.xor.len())
                {
                    slot.parities
                        .push((p.first_index, p.covered, p.xor.to_vec()));
                }
                Pushed::Incomplete
            }
        }
    }

    /// After fragment `index` of slot `i` came: a kept parity of its group
    /// that now lacks one fragment rebuilds it.
    fn rebuild_held(
        &mut self,
        session_id: u64,
        camera: Eye,
        i: usize,
        index: u16,
        now_s: f64,
    ) -> Pushed {
        let slot = &mut self.cameras[camera_index(camera)].slots[i];
        let Some(at) = slot.parities.iter().position(|(first, covered, _)| {
            (*first..first.saturating_add(*covered)).contains(&index)
        }) else {
            return Pushed::Incomplete;
        };
        let (first_index, covered, xor) = &slot.parities[at];
        let parity = ParityView {
            camera,
            frame_seq: slot.frame_seq,
            first_index: *first_index,
            covered: *covered,
            count: slot.count,
            payload_bytes: slot.payload.len() as u32,
            xor,
        };
        let mut body = Vec::new();
        if !slot.rebuild(&parity, &mut body) {
            return Pushed::Incomplete;
        }
        slot.parities.swap_remove(at);
        self.push_rebuilt(session_id, &body, now_s)
    }

    /// A rebuilt fragment's body, taken as if it had come.
    fn push_rebuilt(&mut self, session_id: u64, body: &[u8], now_s: f64) -> Pushed {
        let Ok(Message::Fragment(f)) = parse(body) else {
            // The parity's camera is the body's second byte.
            let camera = usize::from(body.get(1).is_some_and(|&c| c == 1));
            self.cameras[camera].counts.malformed += 1;
            return Pushed::Malformed("a rebuilt fragment that does not parse");
        };
        let pushed = self.push_fragment(session_id, &f, now_s, true);
        if !matches!(pushed, Pushed::Malformed(_)) {
            self.cameras[camera_index(f.camera)].counts.rebuilt += 1;
        }
        pushed
    }

    /// Repair: slot `i` has every fragment; out in order.
    fn complete_in_order(&mut self, camera: Eye, i: usize, meta: FrameMeta, now_s: f64) -> Pushed {
        let config = self.config;
        let cam = &mut self.cameras[camera_index(camera)];
        let slot = &mut cam.slots[i];
        slot.complete = true;
        cam.counts.completed += 1;
        cam.counts.repaired += u64::from(slot.last_asked_s.is_some());
        let frame_seq = slot.frame_seq;
        if (meta.keyframe || self.paused) && cam.slots.iter().any(|s| s.frame_seq < frame_seq) {
            // A keyframe decodes alone: nothing older is worth waiting
            // for. Paused, nothing older is coming.
            cam.abandon_through(frame_seq - 1);
        }
        let before = self.released.len();
        cam.flush(&config, now_s, &mut self.released);
        if cam.slots.iter().any(|s| s.frame_seq == frame_seq) {
            Pushed::Waiting { frame_seq }
        } else if self.released.len() > before {
            self.released
                .pop_front()
                .map_or(Pushed::HeldForKeyframe { frame_seq }, Pushed::Frame)
        } else {
            Pushed::HeldForKeyframe { frame_seq }
        }
    }

    /// Without repair: a slot whose fragments are all in, shown or held.
    fn finish(&mut self, camera: Eye, slot: Slot, meta: FrameMeta) -> Pushed {
        let cam = &mut self.cameras[camera_index(camera)];
        cam.complete(slot.frame_seq);
        if meta.keyframe {
            cam.needs_keyframe = false;
        } else if cam.needs_keyframe && self.config.hold_until_keyframe {
            cam.counts.held_for_keyframe += 1;
            return Pushed::HeldForKeyframe {
                frame_seq: slot.frame_seq,
            };
        }
        cam.needs_keyframe = false;
        cam.last_good = Some(slot.frame_seq);
        cam.counts.yielded += 1;
        Pushed::Frame(Frame {
            meta,
            payload: slot.payload,
        })
    }

    /// Repair: the next frame handed out beyond those pushes returned.
    pub fn take_released(&mut self) -> Option<Frame> {
        self.released.pop_front()
    }

    /// Gives up the frames that had no fragment for the timeout by `now_s`
    /// (with repair: the oldest frame in assembly not complete by the
    /// deadline, which holds up the others).
    pub fn expire(&mut self, now_s: f64) {
        let config = self.config;
        for cam in &mut self.cameras {
            if let Some(repair) = config.repair {
                // Frames that waited for one given up to make room.
                cam.flush(&config, now_s, &mut self.released);
                while let Some(i) = cam.oldest() {
                    let slot = &cam.slots[i];
                    // From its newest fragment: a large frame trickling
                    // through a slow path is not cut off.
                    if slot.complete || now_s - slot.last_fragment_s <= repair.deadline_s {
                        break;
                    }
                    let frame_seq = slot.frame_seq;
                    cam.abandon_through(frame_seq);
                    cam.flush(&config, now_s, &mut self.released);
                }
                continue;
            }
            let newest_stale = cam
                .slots
                .iter()
                .filter(|s| now_s - s.last_fragment_s > config.assembly_timeout_s)
                .map(|s| s.frame_seq)
                .max();
            if let Some(frame_seq) = newest_stale {
                cam.abandon_through(frame_seq);
            }
        }
    }

    /// Repair: what to ask the sender for again by `now_s`, appended to
    /// `out` (a frame's missing fragments a moment after its newest one,
    /// then again each [`RepairConfig::ask_again_s`] until its deadline).
    pub fn repairs_due(&mut self, now_s: f64, out: &mut Vec<RepairRequest>) {
        let Some(repair) = self.config.repair.filter(|_| !self.paused) else {
            return;
        };
        for camera in Eye::BOTH {
            let cam = &mut self.cameras[camera_index(camera)];
            let before = out.len();
            let spacing_s = cam.spacing_s;
            for i in 0..cam.slots.len() {
                let group = cam.parity_group(cam.slots[i].frame_seq);
                cam.slots[i].ask(camera, (&repair, spacing_s, group), now_s, out);
            }
            cam.counts.repair_requests += (out.len() - before) as u64;
        }
    }

    fn start_session(&mut self, session_id: u64) {
        for cam in &mut self.cameras {
            let counts = cam.counts;
            *cam = CameraAssembly::default();
            cam.counts = counts;
        }
        self.released.clear();
        self.session_id = Some(session_id);
    }

    /// Whether `camera`'s next shown frame must be a keyframe (none yet,
    /// or one lost since): the receiver asks the sender for one.
    pub fn needs_keyframe(&self, camera: Eye) -> bool {
        self.cameras[camera_index(camera)].needs_keyframe
    }

    /// The newest frame of `camera` handed out in this sender session.
    pub fn last_good_frame_seq(&self, camera: Eye) -> Option<u32> {
        self.cameras[camera_index(camera)].last_good
    }

    /// The newest frame of `camera` completed or given up in this sender
    /// session: fragments of it or older ones are late.
    pub fn newest_frame_seq(&self, camera: Eye) -> Option<u32> {
        self.cameras[camera_index(camera)].bar
    }

    pub fn counts(&self, camera: Eye) -> AssemblyCounts {
        self.cameras[camera_index(camera)].counts
    }

    /// Fragments over the limits or disagreeing with their frame's others
    /// (both cameras).
    pub fn malformed(&self) -> u64 {
        self.cameras.iter().map(|c| c.counts.malformed).sum()
    }

    /// Frames in assembly now (frames asked for whole included), both
    /// cameras.
    pub fn frames_in_assembly(&self) -> usize {
        self.cameras.iter().map(|c| c.slots.len()).sum()
    }

    /// Bytes held for frames in assembly now, both cameras.
    pub fn bytes_in_assembly(&self) -> usize {
        self.cameras
            .iter()
            .flat_map(|c| &c.slots)
            .map(|s| {
                let parities: usize = s.parities.iter().map(|(.., x)| x.capacity()).sum();
                s.payload.capacity() + s.received.capacity() * 8 + s.spans.capacity() * 8 + parities
            })
            .sum()
    }
}
