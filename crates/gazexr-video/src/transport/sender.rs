//! The robot's end: sends each coded frame to the viewer that said hello
//! last, and hears its keyframe requests and counts.

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use gazexr_core::stereo::Eye;

use super::{RateMeter, Socket, TransportError};
use crate::seal::{Direction, OpenCounts, Opener, Sealer, VideoKey};
use crate::wire::{
    camera_index, parse, Control, Fragments, Frame, Message, ReceiverReport, WireConfig,
};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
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
}

impl Default for SenderConfig {
    fn default() -> Self {
        Self {
            wire: WireConfig::default(),
            viewer_timeout: Duration::from_secs(3),
            min_keyframe_interval: Duration::from_millis(150),
            keyframe_spacing: Duration::from_millis(25),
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
    /// What the seal took and dropped of the viewer's datagrams.
    pub seal: OpenCounts,
    /// Opened datagrams that held no control message.
    pub malformed_bodies: u64,
    /// Datagrams from off this machine refused by a sender without a key.
    pub foreign: u64,
    /// The viewer's newest counts (from its hello).
    pub viewer_report: Option<ReceiverReport>,
}

/// Per camera: the keyframe asked for, and the newest one sent.
#[derive(Debug, Clone, Copy, Default)]
struct CameraEnd {
    keyframe_wanted: bool,
    last_keyframe: Option<(u32, Instant)>,
    /// When a keyframe was last taken for the encoder.
    keyframe_at: Option<Instant>,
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
}

/// The robot's end of the video link.
#[derive(Debug)]
pub struct VideoSender {
    socket: Socket,
    sealer: Sealer,
    rate: RateMeter,
    link: Link,
    body: Vec<u8>,
    datagram: Vec<u8>,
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
        Ok(Self {
            socket,
            sealer: Sealer::new(key.as_ref(), Direction::RobotToViewer)?,
            rate: RateMeter::new(Instant::now()),
            link: Link {
                config,
                open_mode: key.is_none(),
                opener: Opener::new(key, Direction::ViewerToRobot),
                viewer: None,
                cameras: Default::default(),
                stats: SenderStats::default(),
                scratch: Vec::new(),
            },
            body: Vec::new(),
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
    /// hellos, keyframe requests.
    pub fn poll(&mut self, wait: Duration) -> Result<(), TransportError> {
        let link = &mut self.link;
        self.socket
            .receive(wait, |bytes, from| link.handle(bytes, from))?;
        self.rate.roll(Instant::now());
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

    /// Sends `frame` to the viewer, all its datagrams at once. An error is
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
        let mut datagrams = 0;
        while fragments.next_into(&mut self.body) {
            self.sealer.seal_into(&self.body, &mut self.datagram);
            match self.socket.send(&self.datagram, to) {
                Ok(true) => {
                    datagrams += 1;
                    self.rate.add(self.datagram.len());
                    self.link.stats.datagrams_sent += 1;
                    self.link.stats.bytes_sent += self.datagram.len() as u64;
                }
                Ok(false) => {
                    self.link.stats.frames_cut_short += 1;
                    return Ok(SendOutcome::CutShort { datagrams });
                }
                Err(source) => {
                    self.link.stats.send_errors += 1;
                    return Err(TransportError::Send { to, source });
                }
            }
        }
        self.link.stats.frames_sent += 1;
        if frame.meta.keyframe {
            let end = &mut self.link.cameras[camera_index(frame.meta.camera)];
            end.keyframe_wanted = false;
            end.last_keyframe = Some((frame.meta.frame_seq, now));
        }
        Ok(SendOutcome::Sent { datagrams })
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
            Ok(Message::Fragment(_)) | Err(_) => {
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
            Control::Hello(report) => self.stats.viewer_report = Some(report),
            Control::KeyframeRequest {
                camera,
                newest_frame_seq,
                ..
            } => self.keyframe_requested(camera, newest_frame_seq, now),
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
