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
    /// The robot's end: a parity datagram after every this many (`None`:
    /// no parity now).
    pub parity_group: Option<u16>,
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
        if let Some(group) = self.parity_group {
            line += &format!(", parity 1 per {group}");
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
    /// Answers the viewer's repair requests and sends the paced datagrams
    /// every millisecond, between and during the coding.
    poller: Option<JoinHandle<()>>,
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
        let sender_config = SenderConfig {
            pace_bits_s: link.pace_bits_s(),
            parity: link.parity(),
            ..SenderConfig::default()
        };
        let sender = Arc::new(Mutex::new(VideoSender::bind(addr, key, sender_config)?));
        let cameras = Stereo::new(
            config.cameras.left.intrinsics(),
            config.cameras.right.intrinsics(),
        );
        let offers = Stereo::from_fn(|_| Latest::shared(1));
        let status = Arc::new(Mutex::new(VideoStatus::default()));
        let coder = Coder {
            sender: sender.clone(),
            encoders: Stereo::new(None, None),
            link,
            cameras,
            frame_seq: [0; 2],
        };
        // Threads are added to `out` as they start: should one fail to,
        // dropping `out` closes the offers and joins the other.
        let mut out = Self {
            offers,
            offered: Stereo::new(None, None),
            status,
            thread: None,
            poller: None,
            unix_at_zero_s: unix_now_s() - start.elapsed().as_secs_f64(),
        };
        let (o, s) = (out.offers.clone(), out.status.clone());
        out.thread = Some(
            std::thread::Builder::new()
                .name("video out".into())
                .spawn(move || coder.run(&o, &s))?,
        );
        let (o, s) = (out.offers.left.clone(), out.status.clone());
        out.poller = Some(
            std::thread::Builder::new()
                .name("video link".into())
                .spawn(move || {
                    while !o.is_closed() {
                        if let Err(e) = lock(&sender).poll(Duration::ZERO) {
                            lock(&s).error = Some(error_chain(&e));
                        }
                        std::thread::sleep(Duration::from_millis(1));
                    }
                })?,
        );
        log::info!("video: H.264 to the viewer from udp {addr}");
        Ok(out)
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
        for t in [self.thread.take(), self.poller.take()]
            .into_iter()
            .flatten()
        {
            let _ = t.join();
        }
    }
}

/// The robot's coding thread.
struct Coder {
    sender: Arc<Mutex<VideoSender>>,
    encoders: Stereo<Option<Encoder>>,
    link: LinkConfig,
    cameras: Stereo<CameraIntrinsics>,
    frame_seq: [u32; 2],
}

impl Coder {
    fn run(mut self, offers: &Stereo<Arc<Latest<Offer>>>, status: &Mutex<VideoStatus>) {
        while !offers.left.is_closed() {
            // The link's thread polls the socket; this one waits for frames.
            std::thread::sleep(Duration::from_millis(2));
            for eye in Eye::BOTH {
                if lock(&self.sender).take_keyframe_request(eye) {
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
            let stats = lock(&self.sender).stats();
            let mut s = lock(status);
            s.bitrate_bits_s = stats.bitrate_bits_s;
            s.frames = stats.frames_sent;
            s.keyframe_requests = stats.keyframe_requests;
            s.forged = stats.seal.forged;
            s.replayed = stats.seal.replayed;
            s.peer = stats.viewer.is_some();
            s.parity_group = stats.parity_group;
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
        let warp = FoveaWarp::for_fovea(
            self.link.foveation,
            [w, h],
            self.link.coded_fraction,
            &fovea,
        );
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
                layout: self.link.foveation,
            },
            payload: coded.annex_b,
        };
        lock(&self.sender)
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
            // A few milliseconds at most: repairs are timed by the polls.
            if let Err(e) = self.receiver.poll(Duration::from_millis(2)) {
                lock(status).error = Some(error_chain(&e));
            }
            for eye in Eye::BOTH {
                // Every frame that came is decoded (each leans on the one
                // before); the newest picture is shown.
                let mut newest = None;
                while let Some(received) = self.receiver.take_frame(eye) {
                    match self.decode(eye, &received) {
                        Ok(Some(coded)) => newest = Some((received, coded)),
                        Ok(None) => {}
                        Err(e) => lock(status).error = Some(e),
                    }
                }
                if let Some((received, coded)) = newest {
                    lock(frames)[eye] = Some(self.camera_frame(eye, &received, coded));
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

    /// `received` decoded: the coded (warped) picture, if it gave one.
    fn decode(
        &mut self,
        eye: Eye,
        received: &gazexr_video::transport::ReceivedFrame,
    ) -> Result<Option<RgbaImage>, String> {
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
        let picture = decoder
            .decode_rgba(&received.frame.payload)
            .map_err(|e| error_chain(&e));
        if decoder.awaiting_keyframe() {
            self.receiver.request_keyframe(eye);
        }
        picture
    }

    /// A decoded picture as a camera frame posed by its own angles.
    fn camera_frame(
        &self,
        eye: Eye,
        received: &gazexr_video::transport::ReceivedFrame,
        coded: RgbaImage,
    ) -> CameraFrame {
        let meta = &received.frame.meta;
        // The wire refuses metadata without a warp; the identity is never
        // taken.
        let warp = meta
            .warp()
            .unwrap_or_else(|| FoveaWarp::identity([meta.coded_width_px, meta.coded_height_px]));
        let (image, warp) = if self.unwarp_on_cpu {
            (unwarp_rgba(&coded, &warp), None)
        } else {
            (coded, Some(warp.shader_params()))
        };
        CameraFrame {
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
        }
    }
}

/// The coded image back at the camera's size, on the CPU.
fn unwarp_rgba(coded: &RgbaImage, warp: &FoveaWarp) -> RgbaImage {
    let rgb: RgbImage = coded.convert();
    gazexr_video::foveation::unwarp_rgb(&rgb, &warp.shader_params(), warp.source_size_px())
        .convert()
}

#[cfg(test)]
mod tests {
    //! The viewer's picture of a frame that crossed the video link, against
    //! the camera's own: `VideoOut` (as `gazexr robot` runs it) codes and
    //! sends a textured, noisy camera image over UDP on loopback, `VideoIn`
    //! (as the preview's robot runs it) receives and decodes it, and the
    //! compositor samples the coded texture through the frame's warp, as the
    //! preview's `EyeImages` sets it up; the camera's image goes through the
    //! same compositor unwarped. Compared by PSNR inside the fovea and out.

    use super::*;
    use gazexr_render::compositor::{
        Compositor, EyeVisibility, Fov, Frame as RenderFrame, Layout, OffscreenTarget, QuadLayer,
        Space, TextureId, View,
    };
    use gazexr_render::gpu::Gpu;
    use glam::{DAffine3, DVec3};

    const SIZE: [u32; 2] = [320, 240];
    /// Where the operator looks on the left camera's image (pixels).
    const GAZE_PX: [f64; 2] = [200.0, 110.0];
    /// The foveal PSNR the viewer's picture keeps at the link's defaults
    /// (39.8 dB seen, MJPEG's 39.7).
    const FOVEA_PSNR_FLOOR_DB: f64 = 36.0;

    /// A camera image: colour structure at several scales and sensor noise.
    fn camera_image() -> RgbaImage {
        let mut noise: u32 = 7;
        RgbaImage::from_fn(SIZE[0], SIZE[1], |x, y| {
            noise = noise.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            let n = (noise >> 24) as f64 / 255.0 * 6.0 - 3.0;
            let (u, v) = (f64::from(x), f64::from(y));
            let level = |base: f64| (base + n).clamp(0.0, 255.0) as u8;
            // Edges and texture in the brightness, colour that varies
            // smoothly (a scene's, not a test chart's one-channel edges,
            // which 4:2:0 chroma blurs in any codec).
            let checker = if (x / 20 + y / 15) % 2 == 0 {
                -40.0
            } else {
                40.0
            };
            let luma = 120.0 + checker + 45.0 * (u / 7.0).sin() * (v / 11.0).cos();
            let tint = [
                30.0 * (u / 90.0).sin(),
                20.0 * (v / 70.0).cos(),
                -25.0 * ((u + v) / 120.0).sin(),
            ];
            image::Rgba([
                level(luma + tint[0]),
                level(luma + tint[1]),
                level(luma + tint[2]),
                255,
            ])
        })
    }

    /// A view that a quad fills pixel for pixel (one view pixel per camera
    /// pixel), the quad showing `texture`.
    fn scene(texture: TextureId) -> (Stereo<View>, QuadLayer) {
        let (w, h) = (f64::from(SIZE[0]), f64::from(SIZE[1]));
        let half_h = h / w;
        let view = |eye| View {
            eye,
            headset_from_view: DAffine3::IDENTITY,
            fov: Fov {
                left_rad: -1f64.atan(),
                right_rad: 1f64.atan(),
                up_rad: half_h.atan(),
                down_rad: -half_h.atan(),
            },
            width_px: SIZE[0],
            height_px: SIZE[1],
        };
        let layer = QuadLayer {
            name: "camera".into(),
            space: Space::View,
            headset_from_layer: DAffine3::from_translation(DVec3::new(0.0, 0.0, -1.0)),
            size_m: DVec2::new(2.0, 2.0 * half_h),
            eye_visibility: EyeVisibility::Left,
            texture,
        };
        (Stereo::new(view(Eye::Left), view(Eye::Right)), layer)
    }

    fn render(gpu: &Gpu, compositor: &mut Compositor, texture: TextureId) -> RgbaImage {
        let (views, layer) = scene(texture);
        let mut target = OffscreenTarget::new(gpu, SIZE[0], SIZE[1], Layout::PerEye);
        let frame = RenderFrame {
            views: &views,
            layers: std::slice::from_ref(&layer),
            headset_from_local: DAffine3::IDENTITY,
        };
        compositor.render(&mut target, &frame).expect("renders");
        target.read_eye(Eye::Left).expect("reads back")
    }

    /// PSNR over the pixels `inside` picks (RGB, 8-bit).
    fn psnr_db(a: &RgbaImage, b: &RgbaImage, inside: impl Fn(u32, u32) -> bool) -> f64 {
        let (mut sum, mut n) = (0.0, 0u64);
        for (x, y, p) in a.enumerate_pixels() {
            if !inside(x, y) {
                continue;
            }
            let q = b.get_pixel(x, y);
            for k in 0..3 {
                let d = f64::from(p.0[k]) - f64::from(q.0[k]);
                sum += d * d;
                n += 1;
            }
        }
        10.0 * (255.0f64.powi(2) / (sum / n as f64).max(1e-9)).log10()
    }

    #[test]
    fn the_viewers_picture_keeps_the_cameras_in_the_fovea() {
        let gpu = match Gpu::new() {
            Ok(gpu) => gpu,
            Err(e) if std::env::var_os("CI").is_none() => {
                eprintln!("skipped: no GPU adapter ({e})");
                return;
            }
            Err(e) => panic!("no GPU adapter under CI: {e}"),
        };
        // A port free now (the link takes no port 0).
        let port = std::net::UdpSocket::bind("127.0.0.1:0")
            .and_then(|s| s.local_addr())
            .expect("a free port")
            .port();
        let config = Config::from_json_str(&format!(
            r#"{{"cameras": {{"left": {{"width_px": {w}, "height_px": {h}, "fx_px": 227.0, "fy_px": 227.0}},
                             "right": {{"width_px": {w}, "height_px": {h}, "fx_px": 227.0, "fy_px": 227.0}}}},
                "link": {{"video": "h264", "video_port": {port}}}}}"#,
            w = SIZE[0],
            h = SIZE[1],
        ))
        .expect("a config");
        let start = Instant::now();
        let mut out = VideoOut::open(&config, IpAddr::from([127, 0, 0, 1]), start).expect("binds");
        let viewer =
            VideoIn::open(&config, SocketAddr::from(([127, 0, 0, 1], port)), false).expect("dials");
        let camera = Arc::new(camera_image());
        let mut got = None;
        // A second of frames: the rate control settles after the keyframe.
        for k in 0..30 {
            let t_s = start.elapsed().as_secs_f64();
            let frame = CameraFrame {
                eye: Eye::Left,
                capture_t_s: t_s,
                arrival_t_s: t_s,
                angles_at_capture: None,
                neck_at_capture: None,
                eyelid_at_capture: None,
                image: Some(camera.clone()),
                warp: None,
                posed_by_frame: false,
            };
            out.offer(
                &frame,
                JointAngles::default(),
                None,
                Some(DVec2::from(GAZE_PX)),
            );
            std::thread::sleep(Duration::from_millis(33));
            if let Some(f) = viewer.take().into_iter().find(|f| f.eye == Eye::Left) {
                got = Some((k, f));
            }
        }
        let (k, got) = got.expect("frames crossed the link");
        assert!(k >= 20, "the newest frame came at {k} of 30");
        assert!(got.posed_by_frame);
        let warp = got.warp.expect("a coded frame carries its warp");
        let coded = got.image.expect("pixels");
        assert!(coded.width() < SIZE[0], "the frame was coded smaller");

        let mut compositor = Compositor::new(&gpu);
        let id = compositor
            .create_texture(coded.width(), coded.height(), "left coded")
            .expect("a texture");
        compositor
            .update_texture(id, coded.as_raw())
            .expect("uploads");
        compositor.set_texture_warp(id, warp).expect("warps");
        let shown = render(&gpu, &mut compositor, id);
        let plain = compositor
            .create_texture(SIZE[0], SIZE[1], "left camera")
            .expect("a texture");
        compositor
            .update_texture(plain, camera.as_raw())
            .expect("uploads");
        let reference = render(&gpu, &mut compositor, plain);

        let camera_intrinsics = config.cameras.left.intrinsics();
        let radius = radius_px(&camera_intrinsics, config.link.fovea_radius_deg);
        let in_fovea = |x: u32, y: u32| {
            let d = DVec2::new(f64::from(x) + 0.5, f64::from(y) + 0.5) - DVec2::from(GAZE_PX);
            d.length() < radius - 1.0
        };
        let fovea_db = psnr_db(&shown, &reference, in_fovea);
        let periphery_db = psnr_db(&shown, &reference, |x, y| !in_fovea(x, y));
        // What YARP's `mjpeg` carrier would have shown (libjpeg's quality
        // 75, 4:2:0), through the same compositor.
        let rgb: RgbImage = camera.as_ref().convert();
        let jpeg = gazexr_video::mjpeg::encode_jpeg(
            &rgb,
            gazexr_video::mjpeg::YARP_MJPEG_QUALITY,
            gazexr_video::mjpeg::Chroma::Subsampled420,
        )
        .expect("codes");
        let mjpeg: RgbaImage = gazexr_video::mjpeg::decode_jpeg(&jpeg)
            .expect("decodes")
            .convert();
        compositor
            .update_texture(plain, mjpeg.as_raw())
            .expect("uploads");
        let mjpeg_shown = render(&gpu, &mut compositor, plain);
        let mjpeg_db = psnr_db(&mjpeg_shown, &reference, in_fovea);
        eprintln!(
            "the viewer's picture vs the camera's: fovea (radius {radius:.1} px) \
             {fovea_db:.2} dB, periphery {periphery_db:.2} dB; MJPEG's fovea {mjpeg_db:.2} dB"
        );
        assert!(
            fovea_db >= mjpeg_db - 0.5,
            "fovea {fovea_db:.2} dB, MJPEG's {mjpeg_db:.2} dB"
        );
        assert!(
            fovea_db >= FOVEA_PSNR_FLOOR_DB,
            "fovea {fovea_db:.2} dB under {FOVEA_PSNR_FLOOR_DB} dB"
        );
        // The periphery was squeezed: it pays, the fovea does not.
        assert!(
            periphery_db + 3.0 < fovea_db,
            "periphery {periphery_db:.2} dB vs fovea {fovea_db:.2} dB"
        );
    }
}
