//! Frames back from fragments in any order, per camera, where the newest
//! frame wins: a fragment of a frame no newer than the newest one completed
//! or given up is late and dropped; an incomplete frame is given up when a
//! newer one completes, when a newer one needs its room, or after
//! [`ReassemblerConfig::assembly_timeout_s`] without a fragment. Memory is
//! bounded: at most [`ReassemblerConfig::max_frames_in_assembly`] frames
//! per camera, each at most [`ReassemblerConfig::max_frame_bytes`].
//!
//! A frame that never completed (lost: a gap in the frame numbers, or given
//! up) makes the camera [need a keyframe](Reassembler::needs_keyframe): a
//! frame coded against the lost one would decode to garbage, so the frames
//! after it are held back ([`Pushed::HeldForKeyframe`]) until a keyframe
//! completes, and the receiver asks the sender for one meanwhile. A new
//! sender session (a restart: numbers start again) forgets everything and
//! waits for a keyframe too.

use gazexr_core::stereo::Eye;

use super::{camera_index, FragmentView, Frame, FrameMeta, DEFAULT_MAX_FRAME_BYTES};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReassemblerConfig {
    /// Frames in assembly at once, per camera; a fragment of a new frame
    /// when all are taken gives up the oldest.
    pub max_frames_in_assembly: usize,
    /// A frame with no new fragment for this long is given up (seconds):
    /// counted from the frame's last fragment, so a large keyframe
    /// trickling through a slow link is not cut off.
    pub assembly_timeout_s: f64,
    /// The largest payload taken; a fragment saying more is malformed.
    pub max_frame_bytes: usize,
    /// Hold back the frames after a loss until a keyframe (true for a codec
    /// whose frames refer to the one before; false for one that recovers by
    /// itself, by intra refresh or with every frame intra).
    pub hold_until_keyframe: bool,
}

impl Default for ReassemblerConfig {
    fn default() -> Self {
        Self {
            max_frames_in_assembly: 3,
            assembly_timeout_s: 0.2,
            max_frame_bytes: DEFAULT_MAX_FRAME_BYTES,
            hold_until_keyframe: true,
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
    /// Completed frames held back: after a loss, before a keyframe.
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
    /// Of a frame no newer than the newest completed or given up: dropped.
    Late,
    /// Came before: dropped.
    Duplicate,
    /// Over the limits or disagreeing with its frame's other fragments.
    Malformed(&'static str),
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
}

impl Slot {
    fn new(f: &FragmentView<'_>, now_s: f64) -> Self {
        Self {
            frame_seq: f.frame_seq,
            count: f.count,
            payload: vec![0; f.payload_bytes as usize],
            received: vec![0; usize::from(f.count).div_ceil(64)],
            received_fragments: 0,
            spans: Vec::new(),
            meta: None,
            last_fragment_s: now_s,
        }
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
        // A fragment's length fits u32: it lies within a u32-sized payload.
        self.spans.push((f.offset, f.data.len() as u32));
        if f.meta.is_some() {
            self.meta = f.meta;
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
    /// The newest frame completed or given up: anything not newer is late.
    bar: Option<u32>,
    slots: Vec<Slot>,
    needs_keyframe: bool,
    last_good: Option<u32>,
    counts: AssemblyCounts,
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
        }
    }
}

impl CameraAssembly {
    fn is_late(&self, frame_seq: u32) -> bool {
        self.bar.is_some_and(|bar| frame_seq <= bar)
    }

    /// Gives up every frame up to `frame_seq`, which itself never completed.
    fn abandon_through(&mut self, frame_seq: u32) {
        let before = self.slots.len();
        self.slots.retain(|s| s.frame_seq > frame_seq);
        let abandoned = (before - self.slots.len()) as u64;
        self.counts.abandoned += abandoned;
        self.counts.lost += match self.bar {
            Some(bar) if frame_seq > bar => u64::from(frame_seq - bar),
            Some(_) => 0,
            None => abandoned,
        };
        self.bar = Some(self.bar.map_or(frame_seq, |bar| bar.max(frame_seq)));
        self.needs_keyframe = true;
    }

    /// `frame_seq` completed: the frames before it that did not are lost.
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

    /// The slot of the fragment's frame, opened if need be; `None` when the
    /// frame is older than every frame in assembly and there is no room.
    fn slot_for(&mut self, f: &FragmentView<'_>, max_slots: usize, now_s: f64) -> Option<usize> {
        if let Some(i) = self.slots.iter().position(|s| s.frame_seq == f.frame_seq) {
            return Some(i);
        }
        if self.slots.len() >= max_slots.max(1) {
            let oldest = self.slots.iter().map(|s| s.frame_seq).min()?;
            if f.frame_seq < oldest {
                return None;
            }
            self.abandon_through(oldest);
        }
        self.slots.push(Slot::new(f, now_s));
        Some(self.slots.len() - 1)
    }
}

/// Frames back from fragments, for both cameras of one sender.
#[derive(Debug)]
pub struct Reassembler {
    config: ReassemblerConfig,
    session_id: Option<u64>,
    cameras: [CameraAssembly; 2],
}

impl Reassembler {
    pub fn new(config: ReassemblerConfig) -> Self {
        Self {
            config,
            session_id: None,
            cameras: Default::default(),
        }
    }

    pub fn config(&self) -> &ReassemblerConfig {
        &self.config
    }

    /// Takes a fragment of sender session `session_id` that arrived at
    /// `now_s` (any monotonic seconds); a new session starts afresh.
    pub fn push(&mut self, session_id: u64, f: &FragmentView<'_>, now_s: f64) -> Pushed {
        if self.session_id != Some(session_id) {
            self.start_session(session_id);
        }
        let config = self.config;
        let cam = &mut self.cameras[camera_index(f.camera)];
        if f.payload_bytes as usize > config.max_frame_bytes {
            cam.counts.malformed += 1;
            return Pushed::Malformed("a frame over the size limit");
        }
        if cam.is_late(f.frame_seq) {
            cam.counts.late += 1;
            return Pushed::Late;
        }
        let Some(i) = cam.slot_for(f, config.max_frames_in_assembly, now_s) else {
            cam.counts.late += 1;
            return Pushed::Late;
        };
        let slot = &cam.slots[i];
        if slot.count != f.count || slot.payload.len() != f.payload_bytes as usize {
            cam.counts.malformed += 1;
            return Pushed::Malformed("fragments of one frame disagree on its size");
        }
        if slot.has(f.index) {
            cam.counts.duplicate += 1;
            return Pushed::Duplicate;
        }
        cam.counts.fragments += 1;
        let slot = &mut cam.slots[i];
        if !slot.fill(f, now_s) {
            return Pushed::Incomplete;
        }
        // Overlapping offsets leave bytes unwritten: not a frame.
        let covered = slot.tiles_payload();
        let Some(meta) = slot.meta.filter(|_| covered) else {
            cam.counts.malformed += 1;
            cam.abandon_through(f.frame_seq);
            return Pushed::Malformed("a frame's fragments do not cover its payload");
        };
        let slot = cam.slots.swap_remove(i);
        self.finish(f.camera, slot, meta)
    }

    /// A slot whose fragments are all in: shown or held back.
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

    /// Gives up the frames that had no fragment for the timeout by `now_s`.
    pub fn expire(&mut self, now_s: f64) {
        let timeout_s = self.config.assembly_timeout_s;
        for cam in &mut self.cameras {
            let newest_stale = cam
                .slots
                .iter()
                .filter(|s| now_s - s.last_fragment_s > timeout_s)
                .map(|s| s.frame_seq)
                .max();
            if let Some(frame_seq) = newest_stale {
                cam.abandon_through(frame_seq);
            }
        }
    }

    fn start_session(&mut self, session_id: u64) {
        for cam in &mut self.cameras {
            let counts = cam.counts;
            *cam = CameraAssembly::default();
            cam.counts = counts;
        }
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

    /// Frames in assembly now, both cameras.
    pub fn frames_in_assembly(&self) -> usize {
        self.cameras.iter().map(|c| c.slots.len()).sum()
    }

    /// Bytes held for frames in assembly now, both cameras.
    pub fn bytes_in_assembly(&self) -> usize {
        self.cameras
            .iter()
            .flat_map(|c| &c.slots)
            .map(|s| s.payload.capacity() + s.received.capacity() * 8 + s.spans.capacity() * 8)
            .sum()
    }
}
