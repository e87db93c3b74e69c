//! The long link's camera video in the app (DESIGN §11; the parts are
//! `gazexr-video`'s): [`VideoOut`] in `gazexr robot` codes each camera
//! frame the control loop took in, foveated where the operator's gaze hits
//! that quad, and sends it with its capture stamp and joint angles;
//! [`VideoIn`] in the viewer receives and decodes them into camera frames
//! that pose themselves (no encoders cross the link). Each runs on a
//! thread of its own, so coding never holds up a control tick or a
//! display frame, and the newest frame always wins.

use std::net::{IpAddr, SocketAddr, ToSocketAddrs};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use gazexr_core::fovea::{radius_px, Fovea, FoveaWarp};
use gazexr_core::{CameraIntrinsics, Eye, JointAngles, NeckAngles, Stereo};
use gazexr_sync::{error_chain, Latest};
use gazexr_video::codec::{Decoder, Encoder, EncoderSettings};
use gazexr_video::seal::VideoKey;
use gazexr_video::transport::{ReceiverConfig, SenderConfig, VideoReceiver, VideoSender};
use gazexr_video::wire::{Frame, FrameMeta};
use glam::DVec2;
use image::buffer::ConvertBuffer;
use image::{RgbImage, RgbaImage};

use crate::config::{Config, LinkConfig};
use crate::gaze::auth::GazeKey;
use crate::gaze::link::unix_now_s;
use crate::robot::CameraFrame;

/// A camera frame offered to the coder, with what travels with it.
#[derive(Clone)]
struct Offer {
    image: Arc<RgbaImage>,
    capture_unix_s: f64,
    eyes: JointAngles,
    neck: Option<NeckAngles>,
    /// Where the gaze hits this quad now, camera pixels.
    gaze_px: Option<DVec2>,
}

/// The link's figures for a status line.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct VideoStatus {
    /// Bits per second on the wire, over the last second.
    pub bitrate_bits_s: f64,
    /// The fraction of datagrams lost (as the viewer counts them).
    pub loss_fraction: f64,
    /// How old the newest frame was when it was shown (viewer) or how long
    /// coding one took (robot), seconds.
    pub frame_age_s: Option<f64>,
    pub frames: u64,
    /// The frames the viewer says it showed (the robot's end).
    pub shown_by_viewer: Option<u64>,
    pub keyframe_requests: u64,
    /// Datagrams refused: a bad tag, a replay.
    pub forged: u64,
    pub replayed: u64,
    /// Whether the other end is there (a viewer heard, frames coming).
    pub peer: bool,
    /// The newest failure, in words.
    pub error: Option<String>,
}

impl VideoStatus {
    /// A few words: `video 3.52 Mbit/s, loss 0.8 %, age 41 ms`.
    pub fn line(&self) -> String {
        let mut line = format!(
            "video {:.2} Mbit/s, loss {:.1} %",
            self.bitrate_bits_s / 1e6,
            self.loss_fraction * 100.0
        );
        if let Some(age) = self.frame_age_s {
            line += &format!(", age {:.0} ms", age * 1e3);
        }
        if let Some(shown) = self.shown_by_viewer {
            line += &format!(", viewer showed {shown}");
        }
        if self.forged + self.replayed > 0 {
            line += &format!(
                ", refused {} forged {} replayed",
                self.forged, self.replayed
            );
        }
        if !self.peer {
            line += ", no peer";
        }
        line
    }
}

/// The key both ends derive the video's keys from: the gaze key's.
fn video_key(config: &Config) -> anyhow::Result<Option<VideoKey>> {
    let Some(gaze) = GazeKey::load_optional(config.robot.gaze_key_file.as_deref())? else {
        return Ok(None);
    };
    Ok(Some(VideoKey::from_gaze_key_bytes(gaze.bytes())?))
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// `gazexr robot`'s end: the camera frames in, coded and sent.
pub struct VideoOut {
    offers: Stereo<Arc<Latest<Offer>>>,
    offered: Stereo<Option<f64>>,
    status: Arc<Mutex<VideoStatus>>,
    thread: Option<JoinHandle<()>>,
    /// Unix time at the session's zero.
    unix_at_zero_s: f64,
}

impl VideoOut {
    /// Binds `link.video_port` on `robot.listen_host`; `start` is the
    /// session's zero (the frames' capture times are seconds since it).
    pub fn open(config: &Config, listen_host: IpAddr, start: Instant) -> anyhow::Result<Self> {
        let link = config.link.clone();
        let key = video_key(config)?;
        let addr = SocketAddr::new(listen_host, link.video_port);
        let sender = VideoSender::bind(addr, key, SenderConfig::default())?;
        let cameras = Stereo::new(
            config.cameras.left.intrinsics(),
            config.cameras.right.intrinsics(),
        );
        let offers = Stereo::from_fn(|_| Latest::shared(1));
        let status = Arc::new(Mutex::new(VideoStatus::default()));
        let coder = Coder {
            sender,
            encoders: Stereo::new(None, None),
            link,
            cameras,
            frame_seq: [0; 2],
        };
        let (o, s) = (offers.clone(), status.clone());
        let thread = std::thread::Builder::new()
            .name("video out".into())
            .spawn(move || coder.run(&o, &s))?;
        log::info!("video: H.264 to the viewer from udp {addr}");
        Ok(Self {
            offers,
            offered: Stereo::new(None, None),
            status,
            thread: Some(thread),
            unix_at_zero_s: unix_now_s() - start.elapsed().as_secs_f64(),
        })
    }

    /// A tick's frames: each eye's new capture (posed at `angles`) with the
    /// tick's gaze hit on its quad.
    pub(crate) fn offer(
        &mut self,
        frame: &CameraFrame,
        eyes: JointAngles,
        neck: Option<NeckAngles>,
        gaze_px: Option<DVec2>,
    ) {
        let eye = frame.eye;
        let Some(image) = frame.image.clone() else {
            return;
        };
        if self.offered[eye] == Some(frame.capture_t_s) {
            return;
        }
        self.offered[eye] = Some(frame.capture_t_s);
        self.offers[eye].put(Offer {
            image,
            capture_unix_s: self.unix_at_zero_s + frame.capture_t_s,
            eyes,
            neck,
            gaze_px,
        });
    }

    /// A handle on the link's figures that outlives the move of `self`
    /// into the control session.
    pub fn watch(&self) -> VideoWatch {
        VideoWatch(self.status.clone())
    }
}

/// The video link's figures, read from another thread.
#[derive(Debug, Clone)]
pub struct VideoWatch(Arc<Mutex<VideoStatus>>);

impl VideoWatch {
    pub fn status(&self) -> VideoStatus {
        lock(&self.0).clone()
    }
}

impl Drop for VideoOut {
    fn drop(&mut self) {
        for o in Eye::BOTH {
            self.offers[o].close();
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The robot's coding thread.
struct Coder {
    sender: VideoSender,
    encoders: Stereo<Option<Encoder>>,
    link: LinkConfig,
    cameras: Stereo<CameraIntrinsics>,
    frame_seq: [u32; 2],
}

impl Coder {
    fn run(mut self, offers: &Stereo<Arc<Latest<Offer>>>, status: &Mutex<VideoStatus>) {
        while !offers.left.is_closed() {
            if let Err(e) = self.sender.poll(Duration::from_millis(2)) {
                lock(status).error = Some(error_chain(&e));
            }
            for eye in Eye::BOTH {
                if self.sender.take_keyframe_request(eye) {
                    if let Some(enc) = &mut self.encoders[eye] {
                        enc.request_keyframe();
                    }
                }
                let Some(offer) = offers[eye].take() else {
                    continue;
                };
                let started = Instant::now();
                let result = self.send(eye, &offer);
                let mut s = lock(status);
                match result {
                    Ok(()) => s.frame_age_s = Some(started.elapsed().as_secs_f64()),
                    Err(e) => s.error = Some(e),
                }
            }
            let stats = self.sender.stats();
            let mut s = lock(status);
            s.bitrate_bits_s = stats.bitrate_bits_s;
            s.frames = stats.frames_sent;
            s.keyframe_requests = stats.keyframe_requests;
            s.forged = stats.seal.forged;
            s.replayed = stats.seal.replayed;
            s.peer = stats.viewer.is_some();
            s.loss_fraction = stats
                .viewer_report
                .map_or(0.0, |r| f64::from(r.loss_fraction));
            s.shown_by_viewer = stats.viewer_report.map(|r| r.shown_frames);
        }
    }

    /// Codes `offer` foveated at its gaze hit (the principal point without
    /// one) and sends it; a failure in words.
    fn send(&mut self, eye: Eye, offer: &Offer) -> Result<(), String> {
        let camera = &self.cameras[eye];
        let (w, h) = offer.image.dimensions();
        if (w, h) != (camera.width_px, camera.height_px) {
            return Err(format!(
                "the {} camera's {w}x{h} image is not the config's {}x{}",
                eye.name(),
                camera.width_px,
                camera.height_px
            ));
        }
        let radius = radius_px(camera, self.link.fovea_radius_deg);
        let fovea = Fovea::at_pixel(camera, offer.gaze_px, radius);
        let warp = FoveaWarp::for_fovea([w, h], self.link.coded_fraction, &fovea);
        let encoder = match &mut self.encoders[eye] {
            Some(e) => e,
            slot => slot.insert(
                Encoder::new(EncoderSettings {
                    target_bitrate_bps: self.link.bitrate_bps,
                    intra_period_frames: self.link.intra_period_frames,
                    ..EncoderSettings::default()
                })
                .map_err(|e| error_chain(&e))?,
            ),
        };
        let rgb: RgbImage = offer.image.convert();
        let Some(coded) = encoder
            .encode(&rgb, Some(&warp))
            .map_err(|e| error_chain(&e))?
        else {
            return Ok(());
        };
        let (centre, radius) = fovea.to_f32();
        let seq = &mut self.frame_seq[eye as usize];
        *seq = seq.wrapping_add(1);
        let frame = Frame {
            meta: FrameMeta {
                camera: eye,
                frame_seq: *seq,
                capture_stamp_unix_s: offer.capture_unix_s,
                eyes: offer.eyes,
                neck: offer.neck,
                keyframe: coded.keyframe,
                source_width_px: w,
                source_height_px: h,
                coded_width_px: coded.coded_width_px,
                coded_height_px: coded.coded_height_px,
                fovea_centre_px: centre,
                fovea_radius_px: radius,
            },
            payload: coded.annex_b,
        };
        self.sender
            .send_frame(&frame)
            .map(|_| ())
            .map_err(|e| error_chain(&e))
    }
}

/// The viewer's end: frames received, decoded, handed to the robot's
/// `poll_frames`.
pub struct VideoIn {
    frames: Arc<Mutex<Stereo<Option<CameraFrame>>>>,
    status: Arc<Mutex<VideoStatus>>,
    stop: Arc<std::sync::atomic::AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl VideoIn {
    /// Dials `robot` (the video port of `gazexr robot`, or a tunnel's).
    /// With `unwarp_on_cpu` the frames come unwarped at the camera's size
    /// (a viewer that shows pixels without the compositor: the headset),
    /// else coded, with their warp. Their times are Unix seconds (the
    /// robot puts them on the caller's clock).
    pub fn open(config: &Config, robot: SocketAddr, unwarp_on_cpu: bool) -> anyhow::Result<Self> {
        let key = video_key(config)?;
        let receiver = VideoReceiver::connect(robot, key, ReceiverConfig::default())?;
        let frames = Arc::new(Mutex::new(Stereo::new(None, None)));
        let status = Arc::new(Mutex::new(VideoStatus::default()));
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (f, s, st) = (frames.clone(), status.clone(), stop.clone());
        let thread = std::thread::Builder::new()
            .name("video in".into())
            .spawn(move || {
                Receiving {
                    receiver,
                    decoders: Stereo::new(None, None),
                    unwarp_on_cpu,
                    last_seq: [None; 2],
                }
                .run(&f, &s, &st)
            })?;
        log::info!("video: H.264 from {robot}");
        Ok(Self {
            frames,
            status,
            stop,
            thread: Some(thread),
        })
    }

    /// The robot's video address from `link`: `video_address`, else the
    /// host `gaze_host` gives (where `gazexr robot`'s gaze port is
    /// registered, asked only then) and `video_port`.
    pub fn address(
        link: &LinkConfig,
        gaze_host: impl FnOnce() -> anyhow::Result<String>,
    ) -> anyhow::Result<SocketAddr> {
        let text = match &link.video_address {
            Some(a) => a.clone(),
            None => format!("{}:{}", gaze_host()?, link.video_port),
        };
        text.to_socket_addrs()?
            .next()
            .ok_or_else(|| anyhow::anyhow!("the video address {text} resolves to nothing"))
    }

    /// The frames decoded since the last call, the newest per eye (times in
    /// Unix seconds).
    pub(crate) fn take(&self) -> Vec<CameraFrame> {
        let mut frames = lock(&self.frames);
        Eye::BOTH.iter().filter_map(|&e| frames[e].take()).collect()
    }

    pub fn status(&self) -> VideoStatus {
        lock(&self.status).clone()
    }
}

impl Drop for VideoIn {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The viewer's receiving thread.
struct Receiving {
    receiver: VideoReceiver,
    decoders: Stereo<Option<Decoder>>,
    unwarp_on_cpu: bool,
    last_seq: [Option<u32>; 2],
}

impl Receiving {
    fn run(
        mut self,
        frames: &Mutex<Stereo<Option<CameraFrame>>>,
        status: &Mutex<VideoStatus>,
        stop: &std::sync::atomic::AtomicBool,
    ) {
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            if let Err(e) = self.receiver.poll(Duration::from_millis(5)) {
                lock(status).error = Some(error_chain(&e));
            }
            for eye in Eye::BOTH {
                let Some(received) = self.receiver.take_frame(eye) else {
                    continue;
                };
                match self.decode(eye, &received) {
                    Ok(Some(frame)) => lock(frames)[eye] = Some(frame),
                    Ok(None) => {}
                    Err(e) => lock(status).error = Some(e),
                }
            }
            let stats = self.receiver.stats();
            let mut s = lock(status);
            s.bitrate_bits_s = stats.bitrate_bits_s;
            s.loss_fraction = stats.loss_fraction;
            s.frames = stats.cameras.iter().map(|c| c.taken).sum();
            s.keyframe_requests = stats.cameras.iter().map(|c| c.keyframe_requests_sent).sum();
            s.forged = stats.seal.forged;
            s.replayed = stats.seal.replayed;
            s.peer = stats.datagrams > 0;
            s.frame_age_s = stats
                .cameras
                .iter()
                .filter_map(|c| c.frame_age_s)
                .reduce(f64::max);
        }
    }

    /// `received` decoded into a camera frame posed by its own angles.
    fn decode(
        &mut self,
        eye: Eye,
        received: &gazexr_video::transport::ReceivedFrame,
    ) -> Result<Option<CameraFrame>, String> {
        let meta = &received.frame.meta;
        let decoder = match &mut self.decoders[eye] {
            Some(d) => d,
            slot => slot.insert(Decoder::new().map_err(|e| error_chain(&e))?),
        };
        // A gap in the sequence: what follows may lean on a frame not seen.
        let last = &mut self.last_seq[eye as usize];
        if last.is_some_and(|l| meta.frame_seq != l.wrapping_add(1)) {
            decoder.frame_lost();
        }
        *last = Some(meta.frame_seq);
        let Some(coded) = decoder
            .decode_rgba(&received.frame.payload)
            .map_err(|e| error_chain(&e))?
        else {
            return Ok(None);
        };
        let warp = FoveaWarp::new(
            [meta.source_width_px, meta.source_height_px],
            [meta.coded_width_px, meta.coded_height_px],
            meta.fovea_centre_px,
            meta.fovea_radius_px,
        );
        let (image, warp) = if self.unwarp_on_cpu {
            (unwarp_rgba(&coded, &warp), None)
        } else {
            (coded, Some(warp.shader_params()))
        };
        Ok(Some(CameraFrame {
            eye,
            // Unix seconds here; the robot puts them on its caller's clock.
            capture_t_s: received.captured_local_unix_s.min(received.arrived_unix_s),
            arrival_t_s: received.arrived_unix_s,
            angles_at_capture: Some(meta.eyes),
            neck_at_capture: meta.neck,
            eyelid_at_capture: None,
            image: Some(Arc::new(image)),
            warp,
            posed_by_frame: true,
        }))
    }
}

/// The coded image back at the camera's size, on the CPU.
fn unwarp_rgba(coded: &RgbaImage, warp: &FoveaWarp) -> RgbaImage {
    let rgb: RgbImage = coded.convert();
    gazexr_video::foveation::unwarp_rgb(&rgb, &warp.shader_params(), warp.source_size_px())
        .convert()
}
