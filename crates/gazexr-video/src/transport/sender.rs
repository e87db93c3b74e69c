//! The robot's end: sends each coded frame to the viewer that said hello
//! last, and hears its keyframe requests and counts.

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use gazexr_core::stereo::Eye;

use super::{RateMeter, Socket, TransportError};
use crate::seal::{Direction, OpenCounts, Opener, Sealer, VideoKey, SEAL_OVERHEAD_BYTES};
use crate::wire::{
    camera_index, parse, Control, Fragments, Frame, Message, ReceiverReport, RepairRequest,
    WireConfig, MAX_PARITY_GROUP,
};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SenderConfig {
    pub wire: WireConfig,
    /// No word from the viewer for this long and frames stop (the viewer
    /// says hello every second).
    pub viewer_timeout: Duration,
    /// A keyframe request that comes within this of a keyframe sent after
    /// the newest frame the viewer heard of is taken as answered by it
    /// (that keyframe is on its way), so a burst of requests costs one
    /// keyframe; a keyframe the viewer heard of and still asks after was
    /// lost, and another is sent.
    pub min_keyframe_interval: Duration,
    /// A camera's asked-for keyframe waits while the other camera's was
    /// taken ([`VideoSender::take_keyframe_request`]) within this: two
    /// keyframes at once overfill a capped path's queue (two 30 kB
    /// keyframes against a router's 50 ms at 8 Mbit/s) and are lost again.
    /// Shorter than a frame, so the wait is one frame. Keyframes the
    /// encoder makes itself (a scene cut) are not spaced. Zero: no wait.
    pub keyframe_spacing: Duration,
    /// Sent frames kept for repair requests, per camera, at most this
    /// many and this old: a request for one gone asks for a keyframe.
    pub repair_history_frames: usize,
    pub repair_history_age: Duration,
    /// Each fragment is sent again at most this many times (the viewer
    /// asks again each interval until its deadline); a resend the budget
    /// or a full socket stopped does not count.
    pub max_resends_per_fragment: u32,
    /// Bytes sent again are at most this fraction of the frames' bytes
    /// (the budget starts full, at most `MAX_REPAIR_BUDGET_BYTES` banked):
    /// a stray loss costs a percent or two, an overfull path's losses
    /// would otherwise double its load.
    pub repair_budget: f64,
    /// Datagrams leave no faster than this (bits per second of UDP
    /// payload), so that a frame larger than the path's queue (both
    /// cameras at a cut, a keyframe) waits here rather than being dropped
    /// there; repairs go first. The uplink's rate, a little under; `None`:
    /// every datagram at once.
    pub pace_bits_s: Option<f64>,
    /// The most a datagram waits for the pace: past it a frame is cut short.
    pub pace_max_wait: Duration,
    /// A parity datagram after each group of a frame's fragments, which
    /// rebuilds one lost of the group without a round trip.
    pub parity: ParityPolicy,
}

/// How many fragments each parity datagram covers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ParityPolicy {
    /// None sent: every loss waits for a repair's round trip.
    Off,
    /// One after every this many fragments (1 to [`MAX_PARITY_GROUP`]).
    Every(u16),
    /// By the loss the viewer reports ([`parity_group_for_loss`]): none on
    /// a clean path, more the more is lost.
    #[default]
    Auto,
}

/// The viewer's loss (a fraction of datagrams) under which [`ParityPolicy::Auto`]
/// sends no parity: a loss or two a minute is left to repair.
pub const PARITY_MIN_LOSS: f64 = 0.002;
/// The loss over which [`ParityPolicy::Auto`] sends none either: an
/// overfull path (the viewer pauses repair there too), where more bytes
/// are more losses.
pub const PARITY_MAX_LOSS: f64 = 0.2;

/// [`ParityPolicy::Auto`]'s group for a loss fraction: `0.2 / loss`, so
/// that one group in fifty to a hundred loses two of its fragments and
/// parity datagram (the rest are rebuilt, or need no parity): 16
/// fragments at 1 % (6 % more datagrams), 4 at 5 % (25 %); at least 4,
/// since smaller groups cost a capped path more in bytes than they save
/// (the video bench at 5 %: p95 away from cuts 30-33 ms with 4 in four
/// runs, 38 with 3, 42 with 2).
/// `None` under [`PARITY_MIN_LOSS`] and over [`PARITY_MAX_LOSS`].
pub fn parity_group_for_loss(loss: f64) -> Option<u16> {
    if !(PARITY_MIN_LOSS..=PARITY_MAX_LOSS).contains(&loss) {
        return None;
    }
    Some((0.2 / loss).round().clamp(4.0, 16.0) as u16)
}

impl Default for SenderConfig {
    fn default() -> Self {
        Self {
            wire: WireConfig::default(),
            viewer_timeout: Duration::from_secs(3),
            min_keyframe_interval: Duration::from_millis(150),
            keyframe_spacing: Duration::from_millis(25),
            repair_history_frames: 8,
            repair_history_age: Duration::from_millis(250),
            max_resends_per_fragment: 4,
            repair_budget: 0.15,
            pace_bits_s: None,
            pace_max_wait: Duration::from_millis(150),
            parity: ParityPolicy::Auto,
        }
    }
}

/// What [`VideoSender::send_frame`] did with a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SendOutcome {
    /// Every datagram left.
    Sent { datagrams: usize },
    /// No viewer heard from within the timeout: nothing sent.
    NoViewer,
    /// The socket's buffer filled: the frame's other datagrams were dropped
    /// (a part of a frame is no use; the next frame is newer).
    CutShort { datagrams: usize },
}

/// What the robot's end counted.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SenderStats {
    /// Where frames go now.
    pub viewer: Option<SocketAddr>,
    /// UDP payload sent over the last second, bits per second.
    pub bitrate_bits_s: f64,
    pub datagrams_sent: u64,
    /// UDP payload sent in all (sealed datagrams), bytes.
    pub bytes_sent: u64,
    pub frames_sent: u64,
    pub frames_without_viewer: u64,
    pub frames_cut_short: u64,
    pub send_errors: u64,
    /// Keyframe requests heard (each camera, every one).
    pub keyframe_requests: u64,
    /// Repair requests heard; of them, for a frame no longer kept (a
    /// keyframe was asked for instead).
    pub repair_requests: u64,
    pub repairs_gone: u64,
    /// Fragments sent again for repair requests.
    pub fragments_resent: u64,
    /// Parity datagrams sent, and the fragments each covers now (`None`:
    /// none sent).
    pub parity_sent: u64,
    pub parity_group: Option<u16>,
    /// The viewer's loss as the sender reckons it: its reports, quick to
    /// rise and slow to fall (a fraction of datagrams).
    pub loss_estimate: f64,
    /// Repairs cut short: the budget ([`SenderConfig::repair_budget`]) was
    /// spent.
    pub repairs_over_budget: u64,
    /// What the seal took and dropped of the viewer's datagrams.
    pub seal: OpenCounts,
    /// Opened datagrams that held no control message.
    pub malformed_bodies: u64,
    /// Datagrams from off this machine refused by a sender without a key.
    pub foreign: u64,
    /// The viewer's newest counts (from its hello).
    pub viewer_report: Option<ReceiverReport>,
}

/// Per camera: the keyframe asked for, the newest one sent, and the frames
/// kept for repair.
#[derive(Debug, Default)]
struct CameraEnd {
    keyframe_wanted: bool,
    last_keyframe: Option<(u32, Instant)>,
    /// When a keyframe was last taken for the encoder.
    keyframe_at: Option<Instant>,
    history: VecDeque<Kept>,
}

/// A sent frame kept for repair.
#[derive(Debug)]
struct Kept {
    frame: Frame,
    sent_at: Instant,
    /// Times each fragment was sent again.
    resends: Vec<u32>,
}

/// Everything but the socket (see the receiver's `Link`).
#[derive(Debug)]
struct Link {
    config: SenderConfig,
    open_mode: bool,
    opener: Opener,
    viewer: Option<(SocketAddr, Instant)>,
    cameras: [CameraEnd; 2],
    stats: SenderStats,
    scratch: Vec<u8>,
    /// Repair requests heard in this poll, answered after it.
    repairs: Vec<RepairRequest>,
}

/// Datagram bodies waiting for the pace, repairs first: a token bucket of
/// bytes. They are sealed as they leave, so that the seal's counter runs
/// in the order the datagrams go (the viewer's loss count and replay
/// window read it so).
#[derive(Debug)]
struct Pacer {
    bytes_s: f64,
    burst_bytes: f64,
    tokens: f64,
    refilled: Instant,
    repairs: VecDeque<Vec<u8>>,
    frames: VecDeque<Vec<u8>>,
    queued_bytes: usize,
    max_queued_bytes: usize,
}

impl Pacer {
    /// Up to `max_wait` of datagrams at `bits_s`; four datagrams or 5 ms of
    /// the pace, the more, may leave at once (the sender is polled about
    /// every millisecond: a smaller bucket would cap the rate).
    fn new(bits_s: f64, max_wait: Duration, datagram_bytes: usize, now: Instant) -> Self {
        let bytes_s = (bits_s / 8.0).max(1.0);
        let burst_bytes = (4.0 * datagram_bytes as f64).max(bytes_s * 0.005);
        Self {
            bytes_s,
            burst_bytes,
            tokens: burst_bytes,
            refilled: now,
            repairs: VecDeque::new(),
            frames: VecDeque::new(),
            queued_bytes: 0,
            max_queued_bytes: (bytes_s * max_wait.as_secs_f64()) as usize,
        }
    }

    fn refill(&mut self, now: Instant) {
        let elapsed_s = now.saturating_duration_since(self.refilled).as_secs_f64();
        self.tokens = (self.tokens + elapsed_s * self.bytes_s).min(self.burst_bytes);
        self.refilled = self.refilled.max(now);
    }

    /// Whether a body may leave now (nothing of its kind waiting before
    /// it, and tokens for its sealed datagram).
    fn may_leave(&mut self, body_len: usize, repair: bool) -> bool {
        let ahead = if repair {
            !self.repairs.is_empty()
        } else {
            !self.repairs.is_empty() || !self.frames.is_empty()
        };
        !ahead && self.take(body_len + SEAL_OVERHEAD_BYTES)
    }

    fn take(&mut self, len: usize) -> bool {
        if self.tokens < len as f64 {
            return false;
        }
        self.tokens -= len as f64;
        true
    }

    /// Whether `bytes` more would fit the wait.
    fn has_room(&self, bytes: usize) -> bool {
        self.queued_bytes + bytes <= self.max_queued_bytes
    }

    /// Queues a body; false when the wait is full.
    fn queue(&mut self, body: &[u8], repair: bool) -> bool {
        let len = body.len() + SEAL_OVERHEAD_BYTES;
        if self.queued_bytes + len > self.max_queued_bytes {
            return false;
        }
        self.queued_bytes += len;
        if repair {
            self.repairs.push_back(body.to_vec());
        } else {
            self.frames.push_back(body.to_vec());
        }
        true
    }

    /// The next body due now, if any: repairs first.
    fn next_due(&mut self) -> Option<Vec<u8>> {
        let queue = if self.repairs.is_empty() {
            &mut self.frames
        } else {
            &mut self.repairs
        };
        let len = queue.front()?.len() + SEAL_OVERHEAD_BYTES;
        if self.tokens < len as f64 {
            return None;
        }
        self.tokens -= len as f64;
        self.queued_bytes -= len;
        queue.pop_front()
    }

    fn clear(&mut self) {
        self.repairs.clear();
        self.frames.clear();
        self.queued_bytes = 0;
    }
}

/// What became of one datagram handed to the socket or the pacer.
enum Transmit {
    /// Left, or queued for the pace.
    Accepted,
    /// The socket's buffer or the pace's wait is full.
    Full,
}

/// The robot's end of the video link.
#[derive(Debug)]
pub struct VideoSender {
    socket: Socket,
    sealer: Sealer,
    rate: RateMeter,
    link: Link,
    pacer: Option<Pacer>,
    /// Bytes that repairs may still send ([`SenderConfig::repair_budget`]).
    repair_budget_bytes: f64,
    body: Vec<u8>,
    parity_body: Vec<u8>,
    datagram: Vec<u8>,
}

/// The repair budget's cap: about one photo cut's datagrams (both cameras'
/// frames as large as keyframes), so that a burst lost at once is repaired.
const MAX_REPAIR_BUDGET_BYTES: f64 = 32_000.0;

/// The pace over the cameras' target bitrate when none is configured: room
/// for a keyframe or a cut to leave in a few frames' time, while a path
/// slower than the pace fills its queue only by the difference.
pub const PACE_OVER_TARGET: f64 = 2.5;

/// The pace for two cameras at `per_camera_bits_s` each (bits per second).
pub fn default_pace_bits_s(per_camera_bits_s: f64) -> f64 {
    PACE_OVER_TARGET * 2.0 * per_camera_bits_s
}

impl VideoSender {
    /// Binds the robot's video port. Without a key, `local` must be a
    /// loopback address ([`TransportError::KeyRequired`] otherwise).
    pub fn bind(
        local: SocketAddr,
        key: Option<VideoKey>,
        config: SenderConfig,
    ) -> Result<Self, TransportError> {
        if key.is_none() && !local.ip().is_loopback() {
            return Err(TransportError::KeyRequired { addr: local });
        }
        config.wire.validate()?;
        let socket = Socket::bind(local)?;
        let now = Instant::now();
        let pacer = config
            .pace_bits_s
            .filter(|r| r.is_finite() && *r > 0.0)
            .map(|r| Pacer::new(r, config.pace_max_wait, config.wire.max_datagram_bytes, now));
        Ok(Self {
            socket,
            sealer: Sealer::new(key.as_ref(), Direction::RobotToViewer)?,
            rate: RateMeter::new(now),
            pacer,
            repair_budget_bytes: MAX_REPAIR_BUDGET_BYTES,
            link: Link {
                config,
                open_mode: key.is_none(),
                opener: Opener::new(key, Direction::ViewerToRobot),
                viewer: None,
                cameras: Default::default(),
                stats: SenderStats::default(),
                scratch: Vec::new(),
                repairs: Vec::new(),
            },
            body: Vec::new(),
            parity_body: Vec::new(),
            datagram: Vec::new(),
        })
    }

    pub fn local_addr(&self) -> Result<SocketAddr, TransportError> {
        self.socket.local_addr()
    }

    /// Where frames go now: the viewer heard from last, within the timeout.
    pub fn viewer(&self) -> Option<SocketAddr> {
        self.link.viewer_now(Instant::now())
    }

    /// Takes the viewer's datagrams (waiting up to `wait` for the first):
    /// hellos, keyframe requests, and repair requests, which it answers.
    pub fn poll(&mut self, wait: Duration) -> Result<(), TransportError> {
        let link = &mut self.link;
        self.socket
            .receive(wait, |bytes, from| link.handle(bytes, from))?;
        let now = Instant::now();
        let repairs = std::mem::take(&mut self.link.repairs);
        for request in &repairs {
            self.repair(request, now)?;
        }
        self.link.repairs = repairs;
        self.link.repairs.clear();
        self.drain_paced(now)?;
        self.rate.roll(now);
        Ok(())
    }

    /// Sends what the pace allows of the datagrams waiting for it (all of
    /// them dropped when no viewer is left).
    fn drain_paced(&mut self, now: Instant) -> Result<(), TransportError> {
        let Some(pacer) = &mut self.pacer else {
            return Ok(());
        };
        pacer.refill(now);
        let Some(to) = self.link.viewer_now(now) else {
            pacer.clear();
            return Ok(());
        };
        while let Some(body) = self.pacer.as_mut().and_then(Pacer::next_due) {
            // The socket's buffer full: this one is lost (a repair asks
            // for it), the rest wait.
            if let Transmit::Full = self.seal_and_send(&body, to)? {
                break;
            }
        }
        Ok(())
    }

    /// `body` to `to`: sealed and sent now, or into the pace's wait (a
    /// repair ahead of the frames).
    fn send_body(
        &mut self,
        body: &[u8],
        to: SocketAddr,
        repair: bool,
    ) -> Result<Transmit, TransportError> {
        if let Some(pacer) = &mut self.pacer {
            pacer.refill(Instant::now());
            if !pacer.may_leave(body.len(), repair) {
                return Ok(if pacer.queue(body, repair) {
                    Transmit::Accepted
                } else {
                    Transmit::Full
                });
            }
        }
        self.seal_and_send(body, to)
    }

    fn seal_and_send(&mut self, body: &[u8], to: SocketAddr) -> Result<Transmit, TransportError> {
        self.sealer.seal_into(body, &mut self.datagram);
        match self.socket.send(&self.datagram, to) {
            Ok(true) => {
                self.rate.add(self.datagram.len());
                self.link.stats.datagrams_sent += 1;
                self.link.stats.bytes_sent += self.datagram.len() as u64;
                Ok(Transmit::Accepted)
            }
            Ok(false) => Ok(Transmit::Full),
            Err(source) => {
                self.link.stats.send_errors += 1;
                Err(TransportError::Send { to, source })
            }
        }
    }

    /// Sends again the fragments `request` names, if the frame is kept; a
    /// keyframe is asked for otherwise.
    fn repair(&mut self, request: &RepairRequest, now: Instant) -> Result<(), TransportError> {
        let Some(to) = self.link.viewer_now(now) else {
            return Ok(());
        };
        let config = self.link.config;
        let camera = camera_index(request.camera);
        let Some(at) = self.link.cameras[camera].history.iter().position(|k| {
            k.frame.meta.frame_seq == request.frame_seq
                && now.duration_since(k.sent_at) <= config.repair_history_age
        }) else {
            self.link.stats.repairs_gone += 1;
            self.link
                .keyframe_requested(request.camera, Some(request.frame_seq), now);
            return Ok(());
        };
        let kept = &self.link.cameras[camera].history[at];
        let fragments = Fragments::new(&kept.frame, &config.wire)?;
        let mut bodies = Vec::new();
        for index in request.indices(fragments.fragment_count()) {
            let mut body = Vec::new();
            if kept.resends[usize::from(index)] < config.max_resends_per_fragment
                && fragments.body_into(index, &mut body)
            {
                bodies.push((index, body));
            }
        }
        for (index, body) in &bodies {
            // Each datagram sent again is paid from the budget the frames
            // earn: on an overfull path repairs would crowd out the frames.
            let cost = (body.len() + SEAL_OVERHEAD_BYTES) as f64;
            if self.repair_budget_bytes < cost {
                self.link.stats.repairs_over_budget += 1;
                break;
            }
            match self.send_body(body, to, true)? {
                Transmit::Accepted => {
                    self.repair_budget_bytes -= cost;
                    self.link.stats.fragments_resent += 1;
                    // Nothing else touches the history meanwhile.
                    self.link.cameras[camera].history[at].resends[usize::from(*index)] += 1;
                }
                // Full: the viewer asks again.
                Transmit::Full => break,
            }
        }
        Ok(())
    }

    /// Whether `camera`'s next frame should be a keyframe (the viewer lost
    /// one, or is new); clears the wish. While the other camera's keyframe
    /// is within [`SenderConfig::keyframe_spacing`], the wish waits (false).
    pub fn take_keyframe_request(&mut self, camera: Eye) -> bool {
        let now = Instant::now();
        let spacing = self.link.config.keyframe_spacing;
        let i = camera_index(camera);
        let other = self.link.cameras[1 - i].keyframe_at;
        let end = &mut self.link.cameras[i];
        if !end.keyframe_wanted || other.is_some_and(|at| now.duration_since(at) < spacing) {
            return false;
        }
        end.keyframe_wanted = false;
        end.keyframe_at = Some(now);
        true
    }

    /// Sends `frame` to the viewer, all its datagrams at once (or as the
    /// pace lets them, [`SenderConfig::pace_bits_s`]). An error is
    /// the socket's for this frame (the network down, say): the next frame
    /// tries again.
    pub fn send_frame(&mut self, frame: &Frame) -> Result<SendOutcome, TransportError> {
        let now = Instant::now();
        self.rate.roll(now);
        let mut fragments = Fragments::new(frame, &self.link.config.wire)?;
        let Some(to) = self.link.viewer_now(now) else {
            self.link.viewer = None;
            self.link.stats.frames_without_viewer += 1;
            return Ok(SendOutcome::NoViewer);
        };
        self.drain_paced(now)?;
        let mut datagrams = 0;
        let budget = self.link.config.repair_budget.max(0.0);
        let group = self.link.parity_group();
        self.link.stats.parity_group = group;
        let mut body = std::mem::take(&mut self.body);
        while fragments.next_into(&mut body) {
            match self.send_body(&body, to, false) {
                Ok(Transmit::Accepted) => {
                    datagrams += 1;
                    let earned = budget * (body.len() + SEAL_OVERHEAD_BYTES) as f64;
                    self.repair_budget_bytes =
                        (self.repair_budget_bytes + earned).min(MAX_REPAIR_BUDGET_BYTES);
                    if let Some(g) = group {
                        self.send_parity(&fragments, datagrams, g, to);
                    }
                }
                Ok(Transmit::Full) => {
                    self.body = body;
                    self.link.stats.frames_cut_short += 1;
                    return Ok(SendOutcome::CutShort { datagrams });
                }
                Err(e) => {
                    self.body = body;
                    return Err(e);
                }
            }
        }
        self.body = body;
        self.link.stats.frames_sent += 1;
        let config = self.link.config;
        let end = &mut self.link.cameras[camera_index(frame.meta.camera)];
        if frame.meta.keyframe {
            end.keyframe_wanted = false;
            end.last_keyframe = Some((frame.meta.frame_seq, now));
            // Nothing before a keyframe is worth repairing.
            end.history.clear();
        }
        if config.repair_history_frames > 0 {
            while end.history.len() >= config.repair_history_frames {
                end.history.pop_front();
            }
            end.history.push_back(Kept {
                frame: frame.clone(),
                sent_at: now,
                resends: vec![0; datagrams],
            });
        }
        Ok(SendOutcome::Sent { datagrams })
    }

    /// The parity of the group that fragment `sent - 1` ends (every `group`
    /// fragments, and the frame's last), if it ends one. Parity never
    /// costs a fragment: it is left out when the pace's wait could not
    /// then take the rest of the frame, or the socket has no room (repair
    /// still covers); a socket error is counted and the frame goes on.
    fn send_parity(&mut self, fragments: &Fragments<'_>, sent: usize, group: u16, to: SocketAddr) {
        let count = usize::from(fragments.fragment_count());
        let group = usize::from(group.max(1));
        if !sent.is_multiple_of(group) && sent != count {
            return;
        }
        let first = (sent - 1) / group * group;
        let mut body = std::mem::take(&mut self.parity_body);
        // Both fit u16: `sent` ≤ the fragment count.
        if fragments.parity_into(first as u16, (sent - first) as u16, &mut body) {
            let datagram = self.link.config.wire.max_datagram_bytes;
            let rest = (count - sent) * datagram + body.len() + SEAL_OVERHEAD_BYTES;
            let room = self.pacer.as_ref().is_none_or(|p| p.has_room(rest));
            if room && matches!(self.send_body(&body, to, false), Ok(Transmit::Accepted)) {
                self.link.stats.parity_sent += 1;
            }
        }
        self.parity_body = body;
    }

    pub fn stats(&self) -> SenderStats {
        SenderStats {
            viewer: self.viewer(),
            bitrate_bits_s: self.rate.bits_s,
            seal: self.link.opener.counts(),
            ..self.link.stats
        }
    }
}

impl Link {
    /// The fragments each parity datagram covers now; `None`: no parity.
    fn parity_group(&self) -> Option<u16> {
        match self.config.parity {
            ParityPolicy::Off => None,
            ParityPolicy::Every(g) => Some(g.clamp(1, MAX_PARITY_GROUP)),
            ParityPolicy::Auto => parity_group_for_loss(self.stats.loss_estimate),
        }
    }

    fn viewer_now(&self, now: Instant) -> Option<SocketAddr> {
        self.viewer
            .filter(|&(_, heard)| now.duration_since(heard) < self.config.viewer_timeout)
            .map(|(addr, _)| addr)
    }

    /// One datagram from the socket: any authentic control message makes
    /// its source the viewer.
    fn handle(&mut self, bytes: &[u8], from: SocketAddr) {
        if self.open_mode && !from.ip().is_loopback() {
            self.stats.foreign += 1;
            return;
        }
        let Ok(opened) = self.opener.open(bytes, &mut self.scratch) else {
            return; // counted by the opener
        };
        let new_session = opened.new_session;
        let control = match parse(opened.body) {
            Ok(Message::Control(c)) => c,
            Ok(Message::Fragment(_) | Message::Parity(_)) | Err(_) => {
                self.stats.malformed_bodies += 1;
                return;
            }
        };
        let now = Instant::now();
        let known = self.viewer_now(now) == Some(from);
        if !known || new_session {
            // A new viewer (or the same one restarted or moved) needs a
            // keyframe of each camera before it can show anything.
            log::info!("video link: sending to the viewer at {from}");
            for end in &mut self.cameras {
                end.keyframe_wanted = true;
            }
        }
        self.viewer = Some((from, now));
        match control {
            Control::Hello(report) => {
                self.stats.viewer_report = Some(report);
                // Reports are a quarter second's loss, each second: quick
                // up (a loss starting is met at once), halving down (a
                // loss every few reports keeps parity on).
                let loss = f64::from(report.loss_fraction).clamp(0.0, 1.0);
                let estimate = &mut self.stats.loss_estimate;
                *estimate = loss.max(0.5 * (*estimate + loss));
            }
            Control::KeyframeRequest {
                camera,
                newest_frame_seq,
                ..
            } => self.keyframe_requested(camera, newest_frame_seq, now),
            Control::Repair(request) => {
                self.stats.repair_requests += 1;
                self.repairs.push(request);
            }
        }
    }

    fn keyframe_requested(&mut self, camera: Eye, newest_heard: Option<u32>, now: Instant) {
        self.stats.keyframe_requests += 1;
        let min_interval = self.config.min_keyframe_interval;
        let end = &mut self.cameras[camera_index(camera)];
        let on_its_way = end.last_keyframe.is_some_and(|(seq, at)| {
            newest_heard.is_none_or(|newest| seq > newest) && now.duration_since(at) < min_interval
        });
        if !on_its_way {
            end.keyframe_wanted = true;
        }
    }
}
