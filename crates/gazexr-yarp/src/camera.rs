//! Camera image ports: frames with their capture stamps, received either
//! raw over `tcp` (an input port of ours that the camera port streams
//! into) or compressed over `mjpeg` (pulled from the camera port). One
//! side-by-side stereo port can be split into a left and a right half.
//! Each frame's pixels are turned into the RGBA the compositor uploads
//! (and a stereo frame split) on the client's own thread, so that the
//! caller only passes them along.

use std::net::IpAddr;
use std::sync::mpsc::{self, Receiver};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ::image::RgbaImage;
use gazexr_sync::Latest;

use super::envelope::Stamp;
use super::image::{self, RgbImage};
use super::mjpeg::MjpegReader;
use super::name::NameServer;
use super::port::InputPort;
use super::{error_chain, Limits, Result, YarpError};

/// How images travel from the camera port.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transport {
    /// Raw `yarp::sig::Image` messages over `tcp`.
    Tcp,
    /// JPEG frames over the `mjpeg` carrier.
    Mjpeg,
}

/// One received frame.
#[derive(Debug, Clone)]
pub struct Frame {
    pub image: RgbImage,
    /// The same pixels as the compositor takes them, made on the client's
    /// thread.
    pub pixels: Pixels,
    /// The camera's stamp (capture time on the robot's clock), if sent.
    pub stamp: Option<Stamp>,
    /// When it arrived, on our clock.
    pub received: Instant,
}

/// A frame's pixels as opaque RGBA.
#[derive(Debug, Clone)]
pub enum Pixels {
    /// The whole image ([`CameraClient::open`]).
    Whole(Arc<RgbaImage>),
    /// A side-by-side stereo image's halves ([`CameraClient::open_side_by_side`]).
    SideBySide {
        left: Arc<RgbaImage>,
        right: Arc<RgbaImage>,
    },
}

impl Pixels {
    /// `img`'s pixels, whole or split into its halves; an odd width is an
    /// error where they are split.
    fn of(img: &RgbImage, side_by_side: bool) -> Result<Self> {
        if !side_by_side {
            return Ok(Pixels::Whole(Arc::new(img.to_rgba()?)));
        }
        let (left, right) = split_side_by_side(img)?;
        Ok(Pixels::SideBySide {
            left: Arc::new(left.to_rgba()?),
            right: Arc::new(right.to_rgba()?),
        })
    }
}

/// A decoded image before its pixels are converted.
struct Decoded {
    image: RgbImage,
    stamp: Option<Stamp>,
    received: Instant,
}

enum Inner {
    Tcp(InputPort),
    Mjpeg {
        rx: Receiver<Result<Decoded>>,
        _thread: JoinHandle<()>,
    },
}

/// Frames waiting for [`CameraClient::poll`]; older ones give way to newer.
pub const MAX_WAITING_FRAMES: usize = 4;
/// How long a silent stream is given before it is reopened.
const SILENCE_BEFORE_RECONNECT: Duration = Duration::from_secs(2);
/// The pause after a failed reconnection.
const RETRY_AFTER: Duration = Duration::from_millis(500);

/// What the client's thread reports besides frames.
#[derive(Default)]
struct Health {
    last_error: Option<String>,
    /// Streams reopened after the first.
    reopened: u64,
}

/// Frames from one remote image port. A thread of its own receives and
/// decodes them and reopens a silent or broken stream, so that a camera
/// that hangs never holds up the caller (the head's control tick).
pub struct CameraClient {
    remote: String,
    /// The newest frames; closing it asks the client's thread to end.
    frames: Arc<Latest<Frame>>,
    health: Arc<Mutex<Health>>,
    thread: Option<JoinHandle<()>>,
}

/// Where a stream comes from and how: all the worker needs to reopen it.
struct Source {
    ns: NameServer,
    remote: String,
    local: String,
    transport: Transport,
    listen_host: IpAddr,
    /// The name server's limits, cut to the camera model's frames.
    limits: Limits,
    /// Whether each frame is split into its left and right halves.
    side_by_side: bool,
    /// Frames dropped, for the log's counts.
    bad_frames: gazexr_sync::Throttle,
}

impl Source {
    fn connect(&self) -> Result<Inner> {
        match self.transport {
            Transport::Tcp => {
                let port = InputPort::open(&self.ns, &self.local, self.listen_host, self.limits)?;
                port.connect_from(&self.remote)?;
                Ok(Inner::Tcp(port))
            }
            Transport::Mjpeg => {
                let addr = self.ns.query(&self.remote)?.socket_addr()?;
                let mut reader = MjpegReader::connect(addr, self.ns.timeout, self.limits)?;
                reader.set_read_timeout(Some(Duration::from_secs(5)))?;
                let (tx, rx) = mpsc::sync_channel(4);
                let thread = std::thread::Builder::new()
                    .name(format!("yarp-mjpeg {}", self.remote))
                    .spawn(move || loop {
                        let f = reader.next_frame().map(|f| Decoded {
                            image: f.image,
                            stamp: f.stamp,
                            received: Instant::now(),
                        });
                        // A part that does not decode is one bad frame;
                        // the multipart framing around it is intact.
                        let broken = f.as_ref().is_err_and(|e| !e.is_bad_frame());
                        if tx.send(f).is_err() || broken {
                            break;
                        }
                    })
                    .map_err(|e| YarpError::io(&self.remote, e))?;
                Ok(Inner::Mjpeg {
                    rx,
                    _thread: thread,
                })
            }
        }
    }

    /// What the stream gives within `timeout`.
    fn next(&self, inner: &Inner, timeout: Duration) -> Event {
        match inner {
            Inner::Tcp(port) => {
                let Some(m) = port.recv_timeout(timeout) else {
                    return Event::Nothing;
                };
                match image::decode(&m.payload, &self.limits) {
                    Ok(image) => self.frame(Decoded {
                        image,
                        stamp: m.envelope.as_deref().and_then(Stamp::parse),
                        received: m.received,
                    }),
                    Err(e) => self.bad(&e),
                }
            }
            Inner::Mjpeg { rx, .. } => match rx.recv_timeout(timeout) {
                Ok(Ok(d)) => self.frame(d),
                Ok(Err(e)) if e.is_bad_frame() => self.bad(&e),
                Ok(Err(e)) => {
                    let e = error_chain(&e);
                    log::warn!("{}: mjpeg stream dropped: {e}", self.remote);
                    Event::Broken(e)
                }
                Err(mpsc::RecvTimeoutError::Timeout) => Event::Nothing,
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    Event::Broken("mjpeg stream ended".into())
                }
            },
        }
    }

    /// A decoded image as a frame, its pixels converted here (on the
    /// client's thread); one that does not convert is a bad frame.
    fn frame(&self, d: Decoded) -> Event {
        match Pixels::of(&d.image, self.side_by_side) {
            Ok(pixels) => Event::Frame(Frame {
                image: d.image,
                pixels,
                stamp: d.stamp,
                received: d.received,
            }),
            Err(e) => self.bad(&e),
        }
    }

    /// A frame dropped for `e`, logged now and then.
    fn bad(&self, e: &YarpError) -> Event {
        let e = error_chain(e);
        if let Some(n) = self.bad_frames.note() {
            log::warn!("{}: dropped a frame ({n} so far): {e}", self.remote);
        }
        Event::Bad(format!("dropped a frame: {e}"))
    }
}

/// What one wait on a stream gave.
enum Event {
    Frame(Frame),
    Nothing,
    /// A bad frame, dropped; the stream goes on.
    Bad(String),
    /// The stream broke and must be reopened.
    Broken(String),
}

impl CameraClient {
    /// Subscribe to `remote` (e.g. `/icub/cam/left`); `local` names our
    /// input port for the tcp transport (e.g. `/gazexr/cam/left:i`). The
    /// first connection is made here, so that a missing camera is an error
    /// at start; later ones on the client's thread.
    ///
    /// With `image_px` (the camera model's width and height), memory is
    /// bounded by the frames: a message larger than such a frame is
    /// refused before it is read, at most [`MAX_WAITING_FRAMES`] of them
    /// wait in the port, and an image of another size is refused from its
    /// header, before its pixels are decoded.
    pub fn open(
        ns: &NameServer,
        remote: &str,
        local: &str,
        transport: Transport,
        listen_host: IpAddr,
        image_px: Option<(u32, u32)>,
    ) -> Result<Self> {
        Self::start(ns, remote, local, transport, listen_host, image_px, false)
    }

    /// [`CameraClient::open`] for a side-by-side stereo port: each frame's
    /// pixels come split into their left and right halves
    /// ([`Pixels::SideBySide`]); a frame of odd width is dropped. `image_px`
    /// is the whole frame's size.
    pub fn open_side_by_side(
        ns: &NameServer,
        remote: &str,
        local: &str,
        transport: Transport,
        listen_host: IpAddr,
        image_px: Option<(u32, u32)>,
    ) -> Result<Self> {
        Self::start(ns, remote, local, transport, listen_host, image_px, true)
    }

    fn start(
        ns: &NameServer,
        remote: &str,
        local: &str,
        transport: Transport,
        listen_host: IpAddr,
        image_px: Option<(u32, u32)>,
        side_by_side: bool,
    ) -> Result<Self> {
        let limits = match image_px {
            Some(px) => ns.limits.for_camera(px, MAX_WAITING_FRAMES),
            None => ns.limits,
        };
        let source = Source {
            ns: ns.clone(),
            remote: remote.to_string(),
            local: local.to_string(),
            transport,
            listen_host,
            limits,
            side_by_side,
            bad_frames: gazexr_sync::Throttle::new(),
        };
        let inner = source.connect()?;
        let frames = Latest::shared(MAX_WAITING_FRAMES);
        let health = Arc::new(Mutex::new(Health::default()));
        let thread = {
            let (frames, health) = (frames.clone(), health.clone());
            std::thread::Builder::new()
                .name(format!("yarp-camera {remote}"))
                .spawn(move || receive(source, inner, &frames, &health))
                .map_err(|e| YarpError::io(remote, e))?
        };
        Ok(CameraClient {
            remote: remote.to_string(),
            frames,
            health,
            thread: Some(thread),
        })
    }

    fn health(&self) -> MutexGuard<'_, Health> {
        lock(&self.health)
    }

    /// Every frame received since the last call (oldest first, at most a
    /// few: older ones give way to newer). Never blocks.
    pub fn poll(&mut self) -> Vec<Frame> {
        self.frames.drain()
    }

    /// Why the last frame or connection was dropped, if one was.
    pub fn last_error(&self) -> Option<String> {
        self.health().last_error.clone()
    }

    /// How many times the stream was reopened after the first connection.
    pub fn reopened(&self) -> u64 {
        self.health().reopened
    }

    /// Ask the client's thread to end (it does between steps); dropping
    /// the client asks too. Asking every camera first lets them wind down
    /// together.
    pub fn request_stop(&self) {
        self.frames.close();
    }

    /// Wait up to `timeout` for at least one frame.
    pub fn wait(&mut self, timeout: Duration) -> Vec<Frame> {
        self.frames.drain_wait(timeout)
    }
}

/// How long dropping a client waits for its thread (which may be inside a
/// connection attempt to a camera that hangs) before leaving it behind.
const JOIN_WITHIN: Duration = Duration::from_secs(1);

impl Drop for CameraClient {
    fn drop(&mut self) {
        self.request_stop();
        let Some(t) = self.thread.take() else { return };
        let asked = Instant::now();
        while !t.is_finished() && asked.elapsed() < JOIN_WITHIN {
            std::thread::sleep(Duration::from_millis(10));
        }
        if !t.is_finished() {
            log::warn!(
                "{}: the camera thread is still connecting; leaving it behind",
                self.remote
            );
        } else if t.join().is_err() {
            log::warn!("{}: the camera thread panicked", self.remote);
        }
    }
}

/// The health, also after a panic elsewhere (it holds plain data).
fn lock(health: &Mutex<Health>) -> MutexGuard<'_, Health> {
    health.lock().unwrap_or_else(|e| e.into_inner())
}

/// Why a tcp stream's connection was cut, if for a message too large for
/// the port's limits (a camera sending bigger frames than its model).
fn too_large(inner: &Inner) -> Option<String> {
    let Inner::Tcp(port) = inner else {
        return None;
    };
    port.drop_reasons()
        .into_iter()
        .rev()
        .find(|r| r.contains("exceeds the limit"))
}

/// The client's thread: receive, decode, hand over; reopen a stream that
/// broke or fell silent, pausing after a failed attempt. Ends once the
/// frames' box is closed.
fn receive(source: Source, first: Inner, frames: &Latest<Frame>, health: &Mutex<Health>) {
    let note = |e: String| lock(health).last_error = Some(e);
    let mut inner = Some(first);
    let mut last_frame_at = Instant::now();
    while !frames.is_closed() {
        let Some(current) = inner.as_ref() else {
            match source.connect() {
                Ok(i) => {
                    inner = Some(i);
                    lock(health).reopened += 1;
                }
                Err(e) => {
                    note(format!("reconnecting: {}", error_chain(&e)));
                    let paused = Instant::now();
                    while paused.elapsed() < RETRY_AFTER && !frames.is_closed() {
                        std::thread::sleep(Duration::from_millis(20));
                    }
                }
            }
            last_frame_at = Instant::now();
            continue;
        };
        match source.next(current, Duration::from_millis(50)) {
            Event::Frame(f) => {
                last_frame_at = Instant::now();
                frames.put(f);
            }
            Event::Nothing => {
                if last_frame_at.elapsed() > SILENCE_BEFORE_RECONNECT {
                    let why = too_large(current).map_or(String::new(), |r| {
                        let hint = format!(
                            "{}: its frames are larger than the camera model allows ({r}); \
                             cameras.*.width_px/height_px must describe the robot's cameras",
                            source.remote
                        );
                        if let Some(n) = source.bad_frames.note() {
                            log::error!("{hint} ({n} so far)");
                        }
                        format!(" ({hint})")
                    });
                    note(format!(
                        "no frame for {:?}: reopening the stream{why}",
                        SILENCE_BEFORE_RECONNECT
                    ));
                    inner = None; // unregisters a tcp port before reopening it
                }
            }
            Event::Bad(e) => note(e),
            Event::Broken(e) => {
                note(e);
                inner = None;
            }
        }
    }
}

/// Split a side-by-side stereo image into its left and right halves.
pub fn split_side_by_side(img: &RgbImage) -> Result<(RgbImage, RgbImage)> {
    if img.width_px < 2 || !img.width_px.is_multiple_of(2) {
        return Err(YarpError::malformed(format!(
            "a side-by-side image needs an even width, got {}",
            img.width_px
        )));
    }
    let half = img.width_px as usize / 2;
    let mut left = Vec::with_capacity(half * img.height_px as usize * 3);
    let mut right = Vec::with_capacity(left.capacity());
    for row in img.rgb.chunks_exact(img.width_px as usize * 3) {
        left.extend_from_slice(&row[..half * 3]);
        right.extend_from_slice(&row[half * 3..]);
    }
    let mk = |rgb| RgbImage {
        width_px: half as u32,
        height_px: img.height_px,
        source_format: img.source_format,
        rgb,
    };
    Ok((mk(left), mk(right)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::PixelFormat;

    #[test]
    fn side_by_side_splits_columns() {
        // 4x1: pixels 0 1 | 2 3
        let img = RgbImage {
            width_px: 4,
            height_px: 1,
            source_format: PixelFormat::Rgb,
            rgb: (0..12).collect(),
        };
        let (l, r) = split_side_by_side(&img).unwrap();
        assert_eq!(l.rgb, (0..6).collect::<Vec<u8>>());
        assert_eq!(r.rgb, (6..12).collect::<Vec<u8>>());
        let odd = RgbImage {
            width_px: 3,
            rgb: vec![0; 9],
            ..img
        };
        assert!(split_side_by_side(&odd).is_err());
    }

    #[test]
    fn a_side_by_side_frames_pixels_are_its_halves_in_rgba() {
        // 6x2: halves of 3 columns, pixel (x, y) holding x + 10 y.
        let img = RgbImage {
            width_px: 6,
            height_px: 2,
            source_format: PixelFormat::Rgb,
            rgb: (0..12)
                .flat_map(|i| [(i % 6 + i / 6 * 10) as u8; 3])
                .collect(),
        };
        let Ok(Pixels::SideBySide { left, right }) = Pixels::of(&img, true) else {
            panic!("not split");
        };
        for (half, x0) in [(&left, 0), (&right, 3)] {
            assert_eq!(half.dimensions(), (3, 2));
            for (x, y, p) in half.enumerate_pixels() {
                let v = (x0 + x + 10 * y) as u8;
                assert_eq!(p.0, [v, v, v, 255], "({x}, {y}) of the half from {x0}");
            }
        }
        let Ok(Pixels::Whole(whole)) = Pixels::of(&img, false) else {
            panic!("split");
        };
        assert_eq!(*whole, img.to_rgba().unwrap());
        let odd = RgbImage {
            width_px: 3,
            rgb: vec![0; 18],
            ..img
        };
        assert!(Pixels::of(&odd, true).is_err());
    }
}
