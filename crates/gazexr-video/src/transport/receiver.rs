//! The viewer's end: dials the robot, says hello, asks for missing
//! fragments and keyframes, and keeps each camera's complete frames in
//! order until they are taken (a few at most: the decoder needs each, the
//! viewer shows the newest).

use std::collections::VecDeque;
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};
use std::time::{Duration, Instant};

use gazexr_core::stereo::Eye;

use super::{unix_now_s, RateMeter, Socket, TransportError};
use crate::seal::{Direction, OpenCounts, Opener, Sealer, VideoKey};
use crate::wire::{
    camera_index, parse, AssemblyCounts, Control, Frame, Message, Pushed, Reassembler,
    ReassemblerConfig, ReceiverReport, RepairRequest,
};

/// Complete frames kept per camera until taken; one more drops the oldest
/// (counted as skipped: the decoder then asks for a keyframe).
pub const MAX_FRAMES_WAITING: usize = 8;

/// The loss fraction's window: short, so that an overfull path pauses
/// repair within a few frames ([`ReceiverConfig::repair_max_loss`]).
const LOSS_WINDOW: Duration = Duration::from_millis(250);
use gazexr_core::clock::{ClockMap, DEFAULT_CLOCK_SAMPLES};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReceiverConfig {
    pub reassembly: ReassemblerConfig,
    /// How often the viewer says hello (and reports its counts); four
    /// times as often while nothing comes from the robot, so that a robot
    /// that restarted hears of the viewer soon, and while datagrams are
    /// lost, so that the robot's parity follows the loss.
    pub hello_interval: Duration,
    /// How often a keyframe is asked for again while a camera needs one
    /// (a request can be lost too); a new loss asks at once.
    pub keyframe_request_interval: Duration,
    /// Where to bind; `None`: an ephemeral port on loopback when the robot
    /// is on loopback, on every interface otherwise.
    pub local_addr: Option<SocketAddr>,
    /// Deliveries the clock map takes its fastest from.
    pub clock_samples: usize,
    /// Over this fraction of datagrams lost in the last quarter second, or
    /// a frame delayed this much more than the fastest delivery (seconds:
    /// a queue on the path), repair is paused
    /// ([`Reassembler::pause_repair`]): an overfull path.
    pub repair_max_loss: f64,
    pub repair_max_delay_s: f64,
}

impl Default for ReceiverConfig {
    fn default() -> Self {
        Self {
            reassembly: ReassemblerConfig::default(),
            hello_interval: Duration::from_secs(1),
            keyframe_request_interval: Duration::from_millis(250),
            local_addr: None,
            clock_samples: DEFAULT_CLOCK_SAMPLES,
            repair_max_loss: 0.2,
            repair_max_delay_s: 0.15,
        }
    }
}

/// A frame as it came out of the link.
#[derive(Debug, Clone, PartialEq)]
pub struct ReceivedFrame {
    pub frame: Frame,
    /// Its capture stamp on this machine's clock (Unix seconds), mapped by
    /// the link's fastest delivery seen: its age now is `now −` this.
    pub captured_local_unix_s: f64,
    /// When its last fragment came, on this machine's clock (Unix seconds).
    pub arrived_unix_s: f64,
}

/// One camera's side of [`ReceiverStats`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CameraStats {
    pub assembly: AssemblyCounts,
    /// Frames handed out by [`VideoReceiver::take_frame`].
    pub taken: u64,
    /// Frames dropped untaken: more than [`MAX_FRAMES_WAITING`] waited.
    pub skipped: u64,
    pub keyframe_requests_sent: u64,
    /// Now less the newest complete frame's capture, on this machine's
    /// clock by the fastest delivery seen (a frame that came as fast as the
    /// fastest is 0 s old on arrival), seconds; it grows while none comes.
    pub frame_age_s: Option<f64>,
    /// Whether the camera waits for a keyframe now.
    pub needs_keyframe: bool,
}

/// What the viewer's end counted.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ReceiverStats {
    /// Opened UDP payload over the last second, bits per second.
    pub bitrate_bits_s: f64,
    /// Datagrams opened.
    pub datagrams: u64,
    /// Datagrams lost over the last quarter second (from the sender's
    /// counter).
    pub loss_fraction: f64,
    /// What the seal took and dropped (forged, replayed, mismatched, ...).
    pub seal: OpenCounts,
    /// Opened datagrams that held no fragment.
    pub malformed_bodies: u64,
    /// Datagrams from another address than the robot's.
    pub foreign: u64,
    /// Hellos, repair and keyframe requests that could not be sent.
    pub send_failures: u64,
    /// Repair paused: over [`ReceiverConfig::repair_max_loss`] lost in the
    /// last quarter second, or the newest frame over
    /// [`ReceiverConfig::repair_max_delay_s`] late (until under half of
    /// both).
    pub repair_paused: bool,
    /// Left, right.
    pub cameras: [CameraStats; 2],
    /// This machine's clock less the robot's, by the fastest delivery.
    pub clock_offset_s: Option<f64>,
}

impl ReceiverStats {
    /// The counts the viewer sends back in its hello.
    pub fn report(&self) -> ReceiverReport {
        let sum = |f: fn(&CameraStats) -> u64| self.cameras.iter().map(f).sum::<u64>();
        ReceiverReport {
            shown_frames: sum(|c| c.assembly.yielded),
            lost_frames: sum(|c| c.assembly.lost),
            late_fragments: sum(|c| c.assembly.late),
            forged: self.seal.forged,
            replayed: self.seal.replayed,
            loss_fraction: self.loss_fraction as f32,
            bitrate_bits_s: self.bitrate_bits_s as f32,
            frame_age_s: self.cameras.map(|c| c.frame_age_s.map(|a| a as f32)),
        }
    }
}

/// Datagrams lost over the last [`LOSS_WINDOW`], from the gaps in the counter of the
/// sender's session.
#[derive(Debug, Clone, Copy, Default)]
struct LossMeter {
    /// The first counter this second should hold; the newest one seen.
    first_expected: Option<u64>,
    newest: Option<u64>,
    received: u64,
    fraction: f64,
}

impl LossMeter {
    fn observe(&mut self, counter: u64, new_session: bool) {
        if new_session {
            *self = Self {
                fraction: self.fraction,
                ..Self::default()
            };
        }
        self.first_expected.get_or_insert(counter);
        self.newest = Some(self.newest.map_or(counter, |n| n.max(counter)));
        self.received += 1;
    }

    fn roll(&mut self) {
        let expected = match (self.first_expected, self.newest) {
            (Some(first), Some(newest)) if newest >= first => newest - first + 1,
            _ => 0,
        };
        self.fraction = if expected == 0 {
            0.0
        } else {
            (1.0 - self.received as f64 / expected as f64).clamp(0.0, 1.0)
        };
        self.first_expected = self.newest.map(|n| n + 1);
        self.received = 0;
    }
}

/// Per camera: the frames not taken yet, and the requests sent.
#[derive(Debug, Default)]
struct CameraEnd {
    waiting: VecDeque<ReceivedFrame>,
    newest_captured_local_unix_s: Option<f64>,
    taken: u64,
    skipped: u64,
    requests_sent: u64,
    last_request: Option<Instant>,
    /// The camera's lost frames when it last asked: more since is a new
    /// loss (the keyframe itself, say), which asks again at once.
    lost_when_asked: u64,
    /// The viewer's decoder cannot go on until a keyframe (a frame it never
    /// got, or bad input): the reassembler does not know, so it is asked
    /// for here until a keyframe is delivered.
    decoder_wants_keyframe: bool,
}

/// Everything but the socket (so that a datagram's handler can borrow it
/// while the socket lends its buffer).
#[derive(Debug)]
struct Link {
    robot: SocketAddr,
    epoch: Instant,
    sealer: Sealer,
    opener: Opener,
    reassembler: Reassembler,
    clock: ClockMap,
    cameras: [CameraEnd; 2],
    rate: RateMeter,
    loss: LossMeter,
    loss_rolled: Instant,
    repair_paused: bool,
    /// The newest frame's delay over the fastest delivery, seconds.
    excess_delay_s: f64,
    datagrams: u64,
    malformed_bodies: u64,
    foreign: u64,
    send_failures: u64,
    last_heard: Option<Instant>,
    last_hello: Option<Instant>,
    scratch: Vec<u8>,
    repairs: Vec<RepairRequest>,
}

/// The viewer's end of the video link.
#[derive(Debug)]
pub struct VideoReceiver {
    socket: Socket,
    config: ReceiverConfig,
    link: Link,
    body: Vec<u8>,
    datagram: Vec<u8>,
}

impl VideoReceiver {
    /// Binds and says hello to the robot's video port at `robot` (the
    /// proxy's, under test). Without a key, `robot` must be on loopback.
    pub fn connect(
        robot: SocketAddr,
        key: Option<VideoKey>,
        config: ReceiverConfig,
    ) -> Result<Self, TransportError> {
        if key.is_none() && !robot.ip().is_loopback() {
            return Err(TransportError::KeyRequired { addr: robot });
        }
        let local = config.local_addr.unwrap_or_else(|| default_local(robot));
        let socket = Socket::bind(local)?;
        let now = Instant::now();
        let mut receiver = Self {
            socket,
            config,
            link: Link {
                robot,
                epoch: now,
                sealer: Sealer::new(key.as_ref(), Direction::ViewerToRobot)?,
                opener: Opener::new(key, Direction::RobotToViewer),
                reassembler: Reassembler::new(config.reassembly),
                clock: ClockMap::new(config.clock_samples),
                cameras: Default::default(),
                rate: RateMeter::new(now),
                loss: LossMeter::default(),
                loss_rolled: now,
                repair_paused: false,
                excess_delay_s: 0.0,
                datagrams: 0,
                malformed_bodies: 0,
                foreign: 0,
                send_failures: 0,
                last_heard: None,
                last_hello: None,
                scratch: Vec::new(),
                repairs: Vec::new(),
            },
            body: Vec::new(),
            datagram: Vec::new(),
        };
        receiver.send_due(now);
        Ok(receiver)
    }

    pub fn local_addr(&self) -> Result<SocketAddr, TransportError> {
        self.socket.local_addr()
    }

    pub fn robot_addr(&self) -> SocketAddr {
        self.link.robot
    }

    /// Takes what came (waiting up to `wait` for the first datagram), gives
    /// up stale frames in assembly, and sends the hello, repair and
    /// keyframe requests that are due. Repairs are timed by the polls: a
    /// caller polls every few milliseconds (`wait` of 1 or 2 ms).
    pub fn poll(&mut self, wait: Duration) -> Result<(), TransportError> {
        let link = &mut self.link;
        self.socket
            .receive(wait, |bytes, from| link.handle(bytes, from))?;
        let now = Instant::now();
        let now_s = now.duration_since(self.link.epoch).as_secs_f64();
        self.link.reassembler.expire(now_s);
        self.link.release();
        self.link.rate.roll(now);
        if now.duration_since(self.link.loss_rolled) >= LOSS_WINDOW {
            self.link.loss_rolled = now;
            self.link.loss.roll();
        }
        self.send_due(now);
        Ok(())
    }

    /// The oldest complete frame of `camera` not taken yet: a caller takes
    /// them all, decodes each (a frame refers to the one before) and shows
    /// the last.
    pub fn take_frame(&mut self, camera: Eye) -> Option<ReceivedFrame> {
        let end = &mut self.link.cameras[camera_index(camera)];
        let frame = end.waiting.pop_front();
        if frame.as_ref().is_some_and(|f| f.frame.meta.keyframe) {
            // Taken, not merely delivered: a delta before it in the queue
            // may have made the decoder ask, and this answers that.
            end.decoder_wants_keyframe = false;
        }
        if frame.is_some() {
            end.taken += 1;
        }
        frame
    }

    /// Whether `camera` waits for a keyframe (none yet, or one lost since,
    /// or the decoder asked for one).
    pub fn needs_keyframe(&self, camera: Eye) -> bool {
        self.link.reassembler.needs_keyframe(camera)
            || self.link.cameras[camera_index(camera)].decoder_wants_keyframe
    }

    /// The decoder needs a keyframe of `camera` that the link did not see
    /// it lose: a frame replaced before it was taken (newest wins, so the
    /// decoder never got it), or input it failed on. Asked for at the next
    /// poll, and again each interval until a keyframe comes.
    pub fn request_keyframe(&mut self, camera: Eye) {
        let end = &mut self.link.cameras[camera_index(camera)];
        if !end.decoder_wants_keyframe {
            end.decoder_wants_keyframe = true;
            end.last_request = None;
        }
    }

    /// Frames in assembly now, both cameras (bounded by the config).
    pub fn frames_in_assembly(&self) -> usize {
        self.link.reassembler.frames_in_assembly()
    }

    pub fn stats(&self) -> ReceiverStats {
        let link = &self.link;
        let now_unix_s = unix_now_s();
        let camera = |eye: Eye| {
            let end = &link.cameras[camera_index(eye)];
            CameraStats {
                assembly: link.reassembler.counts(eye),
                taken: end.taken,
                skipped: end.skipped,
                keyframe_requests_sent: end.requests_sent,
                frame_age_s: end.newest_captured_local_unix_s.map(|c| now_unix_s - c),
                needs_keyframe: link.reassembler.needs_keyframe(eye) || end.decoder_wants_keyframe,
            }
        };
        ReceiverStats {
            bitrate_bits_s: link.rate.bits_s,
            datagrams: link.datagrams,
            loss_fraction: link.loss.fraction,
            seal: link.opener.counts(),
            malformed_bodies: link.malformed_bodies,
            foreign: link.foreign,
            send_failures: link.send_failures,
            repair_paused: link.repair_paused,
            cameras: Eye::BOTH.map(camera),
            clock_offset_s: link.clock.offset_s(),
        }
    }

    /// The hello when due, and a keyframe request for each camera that
    /// needs one and has had a new loss or not asked within the interval.
    fn send_due(&mut self, now: Instant) {
        let quiet = self
            .link
            .last_heard
            .is_none_or(|t| now.duration_since(t) > self.config.hello_interval);
        // Four times as often while the robot is silent (it may have
        // restarted) or datagrams are being lost (the robot's parity
        // follows the loss each hello reports).
        let hello_interval = if quiet || self.link.loss.fraction > 0.0 {
            self.config.hello_interval / 4
        } else {
            self.config.hello_interval
        };
        if self
            .link
            .last_hello
            .is_none_or(|t| now.duration_since(t) >= hello_interval)
        {
            self.link.last_hello = Some(now);
            let report = self.stats().report();
            self.send(Control::Hello(report));
        }
        let now_s = now.duration_since(self.link.epoch).as_secs_f64();
        // An overfull path, not a stray loss: sending again would add to
        // what it cannot carry. Seen by the loss, or sooner by a queue
        // that grows before it overflows. Resumed only under half of each
        // bar, so that a path overfull on average does not flip back at
        // each lucky quarter second.
        let scale = if self.link.repair_paused { 0.5 } else { 1.0 };
        self.link.repair_paused = self.link.loss.fraction > scale * self.config.repair_max_loss
            || self.link.excess_delay_s > scale * self.config.repair_max_delay_s;
        self.link.reassembler.pause_repair(self.link.repair_paused);
        let mut repairs = std::mem::take(&mut self.link.repairs);
        self.link.reassembler.repairs_due(now_s, &mut repairs);
        for request in repairs.drain(..) {
            self.send(Control::Repair(request));
        }
        self.link.repairs = repairs;
        for camera in Eye::BOTH {
            let reassembler = &self.link.reassembler;
            let end = &self.link.cameras[camera_index(camera)];
            let needs = reassembler.needs_keyframe(camera) || end.decoder_wants_keyframe;
            let lost = reassembler.counts(camera).lost;
            let request = Control::KeyframeRequest {
                camera,
                last_good_frame_seq: reassembler.last_good_frame_seq(camera),
                newest_frame_seq: reassembler.newest_frame_seq(camera),
            };
            let end = &mut self.link.cameras[camera_index(camera)];
            if !needs {
                end.last_request = None;
                continue;
            }
            let due = lost > end.lost_when_asked
                || end
                    .last_request
                    .is_none_or(|t| now.duration_since(t) >= self.config.keyframe_request_interval);
            if due {
                end.last_request = Some(now);
                end.lost_when_asked = lost;
                end.requests_sent += 1;
                self.send(request);
            }
        }
    }

    fn send(&mut self, control: Control) {
        control.encode_into(&mut self.body);
        self.link.sealer.seal_into(&self.body, &mut self.datagram);
        match self.socket.send(&self.datagram, self.link.robot) {
            Ok(true) => {}
            Ok(false) => self.link.send_failures += 1,
            Err(e) => {
                self.link.send_failures += 1;
                log::debug!("video link: cannot send to {}: {e}", self.link.robot);
            }
        }
    }
}

impl Link {
    /// One datagram from the socket.
    fn handle(&mut self, bytes: &[u8], from: SocketAddr) {
        if from != self.robot {
            self.foreign += 1;
            return;
        }
        let Ok(opened) = self.opener.open(bytes, &mut self.scratch) else {
            return; // counted by the opener
        };
        let now = Instant::now();
        self.last_heard = Some(now);
        self.datagrams += 1;
        self.rate.add(bytes.len());
        self.loss.observe(opened.counter, opened.new_session);
        if opened.new_session {
            self.clock.reset();
        }
        let now_s = now.duration_since(self.epoch).as_secs_f64();
        let pushed = match parse(opened.body) {
            Ok(Message::Fragment(f)) => self.reassembler.push(opened.session_id, &f, now_s),
            Ok(Message::Parity(p)) => self.reassembler.push_parity(opened.session_id, &p, now_s),
            Ok(Message::Control(_)) | Err(_) => {
                self.malformed_bodies += 1;
                return;
            }
        };
        if let Pushed::Frame(frame) = pushed {
            self.deliver(frame);
        }
        self.release();
    }

    /// The frames a repair let out with the one a push returned.
    fn release(&mut self) {
        while let Some(frame) = self.reassembler.take_released() {
            self.deliver(frame);
        }
    }

    /// A complete frame joins its camera's frames not taken yet.
    fn deliver(&mut self, frame: Frame) {
        let arrived_unix_s = unix_now_s();
        let captured_local_unix_s = self
            .clock
            .observe(frame.meta.capture_stamp_unix_s, arrived_unix_s);
        self.excess_delay_s = arrived_unix_s - captured_local_unix_s;
        let end = &mut self.cameras[camera_index(frame.meta.camera)];
        if end.waiting.len() >= MAX_FRAMES_WAITING {
            end.waiting.pop_front();
            end.skipped += 1;
        }
        end.newest_captured_local_unix_s = Some(captured_local_unix_s);
        end.waiting.push_back(ReceivedFrame {
            frame,
            captured_local_unix_s,
            arrived_unix_s,
        });
    }
}

/// An ephemeral port on the side of the robot's address: loopback for
/// loopback, every interface otherwise.
fn default_local(robot: SocketAddr) -> SocketAddr {
    let ip = match (robot.ip(), robot.ip().is_loopback()) {
        (IpAddr::V4(_), true) => IpAddr::V4(Ipv4Addr::LOCALHOST),
        (IpAddr::V4(_), false) => IpAddr::V4(Ipv4Addr::UNSPECIFIED),
        (IpAddr::V6(_), true) => IpAddr::V6(Ipv6Addr::LOCALHOST),
        (IpAddr::V6(_), false) => IpAddr::V6(Ipv6Addr::UNSPECIFIED),
    };
    SocketAddr::new(ip, 0)
}
