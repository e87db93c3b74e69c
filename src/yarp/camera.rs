//! Camera image ports: frames with their capture stamps, received either
//! raw over `tcp` (an input port of ours that the camera port streams
//! into) or compressed over `mjpeg` (pulled from the camera port). One
//! side-by-side stereo port can be split into a left and a right half.

use std::net::IpAddr;
use std::sync::mpsc::{self, Receiver};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::envelope::Stamp;
use super::image::{self, RgbImage};
use super::mjpeg::MjpegReader;
use super::name::NameServer;
use super::port::InputPort;
use super::{Result, YarpError};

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
    /// The camera's stamp (capture time on the robot's clock), if sent.
    pub stamp: Option<Stamp>,
    /// When it arrived, on our clock.
    pub received: Instant,
}

enum Inner {
    Tcp(InputPort),
    Mjpeg {
        rx: Receiver<Result<Frame>>,
        _thread: JoinHandle<()>,
    },
}

/// Frames from one remote image port.
pub struct CameraClient {
    ns: NameServer,
    remote: String,
    local: String,
    transport: Transport,
    listen_host: IpAddr,
    inner: Option<Inner>,
    last_frame_at: Instant,
    /// Reconnect when no frame came for this long.
    pub silence_before_reconnect: Duration,
    /// Why the last frame or connection was dropped.
    pub last_error: Option<String>,
}

impl CameraClient {
    /// Subscribe to `remote` (e.g. `/icub/cam/left`); `local` names our
    /// input port for the tcp transport (e.g. `/gazexr/cam/left:i`).
    pub fn open(
        ns: &NameServer,
        remote: &str,
        local: &str,
        transport: Transport,
        listen_host: IpAddr,
    ) -> Result<Self> {
        let mut c = CameraClient {
            ns: ns.clone(),
            remote: remote.to_string(),
            local: local.to_string(),
            transport,
            listen_host,
            inner: None,
            last_frame_at: Instant::now(),
            silence_before_reconnect: Duration::from_secs(2),
            last_error: None,
        };
        c.inner = Some(c.connect()?);
        Ok(c)
    }

    fn connect(&self) -> Result<Inner> {
        match self.transport {
            Transport::Tcp => {
                let port =
                    InputPort::open(&self.ns, &self.local, self.listen_host, self.ns.limits)?;
                port.connect_from(&self.remote)?;
                Ok(Inner::Tcp(port))
            }
            Transport::Mjpeg => {
                let addr = self.ns.query(&self.remote)?.socket_addr()?;
                let mut reader = MjpegReader::connect(addr, self.ns.timeout, self.ns.limits)?;
                reader.set_read_timeout(Some(Duration::from_secs(5)))?;
                let (tx, rx) = mpsc::sync_channel(4);
                let thread = std::thread::Builder::new()
                    .name(format!("yarp-mjpeg {}", self.remote))
                    .spawn(move || loop {
                        let f = reader.next_frame().map(|f| Frame {
                            image: f.image,
                            stamp: f.stamp,
                            received: Instant::now(),
                        });
                        let failed = f.is_err();
                        if tx.send(f).is_err() || failed {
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

    /// Every frame received since the last call (oldest first). Bad frames
    /// are dropped with their reason in `last_error`; a silent or broken
    /// stream is reopened.
    pub fn poll(&mut self) -> Vec<Frame> {
        let mut frames = Vec::new();
        let mut broken = false;
        match &self.inner {
            Some(Inner::Tcp(port)) => {
                for m in port.drain() {
                    match image::decode(&m.payload, &self.ns.limits) {
                        Ok(img) => frames.push(Frame {
                            image: img,
                            stamp: m.envelope.as_deref().and_then(Stamp::parse),
                            received: Instant::now(),
                        }),
                        Err(e) => {
                            log::warn!("{}: dropped a frame: {e}", self.remote);
                            self.last_error = Some(e.to_string());
                        }
                    }
                }
            }
            Some(Inner::Mjpeg { rx, .. }) => loop {
                match rx.try_recv() {
                    Ok(Ok(f)) => frames.push(f),
                    Ok(Err(e)) => {
                        log::warn!("{}: mjpeg stream dropped: {e}", self.remote);
                        self.last_error = Some(e.to_string());
                        broken = true;
                        break;
                    }
                    Err(mpsc::TryRecvError::Empty) => break,
                    Err(mpsc::TryRecvError::Disconnected) => {
                        broken = true;
                        break;
                    }
                }
            },
            None => broken = true,
        }
        if !frames.is_empty() {
            self.last_frame_at = Instant::now();
        } else if broken || self.last_frame_at.elapsed() > self.silence_before_reconnect {
            self.inner = None; // unregisters a tcp port before reopening it
            match self.connect() {
                Ok(i) => self.inner = Some(i),
                Err(e) => self.last_error = Some(format!("reconnecting: {e}")),
            }
            self.last_frame_at = Instant::now();
        }
        frames
    }

    /// Wait up to `timeout` for at least one frame.
    pub fn wait(&mut self, timeout: Duration) -> Vec<Frame> {
        let end = Instant::now() + timeout;
        loop {
            let f = self.poll();
            if !f.is_empty() || Instant::now() >= end {
                return f;
            }
            std::thread::sleep(Duration::from_millis(5));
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
    use crate::yarp::image::PixelFormat;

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
}
