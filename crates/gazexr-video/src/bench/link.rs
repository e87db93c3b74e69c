//! The bench's transport rows (issue #24): both cameras' foveated H.264
//! sent live, in real time at the camera's rate, from a [`VideoSender`]
//! through an [`ImpairmentProxy`] (a long link: delay, jitter, loss, a
//! bandwidth cap with a router's queue) to a [`VideoReceiver`] on
//! loopback, sealed under a random key, and decoded as a viewer would.
//!
//! The robot's side codes each camera on a thread of its own (two cores,
//! two cameras), so a keyframe request changes what is sent: it reaches
//! the camera's [`Encoder`] before its next frame. The viewer's side tells
//! its decoder of every frame it never got (a gap in the frame numbers:
//! lost on the path, or replaced before it was taken) and asks for a
//! keyframe while the decoder waits for one.
//!
//! Measured per loss rate: frames sent and shown, the longest freeze of a
//! camera, capture → shown latency (the capture stamp is the camera's
//! tick; shown is when the decoder gave the picture), the bits on the wire,
//! the keyframe requests, and the peaks of the queues that must stay
//! bounded (the path's queue, the frames in assembly).

use std::net::{Ipv4Addr, SocketAddr};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use gazexr_core::joints::JointAngles;
use gazexr_core::stereo::Eye;
use gazexr_core::{Fovea, FoveaLayout, FoveaWarp};
use image::RgbImage;

use super::{ms, BenchError};
use crate::codec::{Decoder, Encoder, EncoderSettings};
use crate::proxy::{Impairment, ImpairmentProxy, ProxyConfig};
use crate::seal::{SealError, VideoKey};
use crate::transport::{
    default_pace_bits_s, ReceiverConfig, SendOutcome, SenderConfig, TransportError, VideoReceiver,
    VideoSender,
};
use crate::wire::{camera_index, Frame, FrameMeta, ReassemblerConfig};

/// One moment of both cameras as the robot's side gets it.
#[derive(Debug, Clone)]
pub struct LinkFrame {
    /// Left, right.
    pub images: [RgbImage; 2],
    /// Each camera's fovea (the gaze hit on its quad).
    pub fovea: [Fovea; 2],
    /// A cut: both cameras' whole image changes here (the bench's photo
    /// changes; no robot camera cuts), so its frames are as large as
    /// keyframes. The figures are also given away from cuts.
    pub cut: bool,
}

impl LinkFrame {
    /// A moment of the bench's camera sequence, with its foveas.
    pub fn of(frame: super::scene::StereoFrame, fovea: [Fovea; 2]) -> Self {
        Self {
            images: frame.images,
            fovea,
            cut: frame.cut,
        }
    }
}

/// Frames from a cut on that count as at the cut.
pub const FRAMES_AT_A_CUT: usize = 5;

/// The long link the bench sends over, and the link's own settings.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkSettings {
    /// One row per loss fraction, the same loss each way.
    pub loss_fractions: Vec<f64>,
    /// Rows again with the viewer's repair off (a loss waits for a
    /// keyframe), to compare.
    pub keyframe_only_loss_fractions: Vec<f64>,
    /// Each direction's path; its `loss` is replaced by the row's.
    pub path: Impairment,
    pub sender: SenderConfig,
    pub receiver: ReceiverConfig,
    /// The link's encoders' intra period (frames; 0: keyframes only when
    /// asked); `None`: the codec rows' setting.
    pub intra_period_frames: Option<u32>,
    /// The sender's pace, bits per second; `None`: as `gazexr robot`'s
    /// default ([`default_pace_bits_s`] of the encoders' target); 0 or less:
    /// unpaced.
    pub pace_bits_s: Option<f64>,
}

impl LinkSettings {
    /// The sender's config with the pace resolved for `encoder`.
    pub fn sender_config(&self, encoder: &EncoderSettings) -> SenderConfig {
        let pace = self
            .pace_bits_s
            .unwrap_or_else(|| default_pace_bits_s(f64::from(encoder.target_bitrate_bps)));
        SenderConfig {
            pace_bits_s: (pace > 0.0).then_some(pace),
            ..self.sender
        }
    }
}

/// One-way 2 ms: 400 km of fibre at 2/3 of the speed of light.
pub const DEFAULT_LINK_DELAY: Duration = Duration::from_millis(2);
pub const DEFAULT_LINK_JITTER: Duration = Duration::from_millis(1);
/// Twice the two cameras' target: room for keyframes, not for MJPEG.
pub const DEFAULT_LINK_RATE_BITS_S: f64 = 8.0e6;
/// A router's queue of about 50 ms at the cap.
pub const DEFAULT_LINK_QUEUE_BYTES: usize = 50_000;

impl Default for LinkSettings {
    fn default() -> Self {
        Self {
            loss_fractions: vec![0.0, 0.01, 0.05],
            keyframe_only_loss_fractions: vec![0.01, 0.05],
            path: Impairment {
                delay: DEFAULT_LINK_DELAY,
                jitter: DEFAULT_LINK_JITTER,
                reorder: false,
                loss: 0.0,
                rate_bits_s: Some(DEFAULT_LINK_RATE_BITS_S),
                burst_bytes: 3000,
                queue_bytes: DEFAULT_LINK_QUEUE_BYTES,
                ..Impairment::default()
            },
            sender: SenderConfig::default(),
            receiver: ReceiverConfig::default(),
            intra_period_frames: None,
            pace_bits_s: None,
        }
    }
}

/// Everything one transport run needs.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkBenchConfig {
    pub settings: LinkSettings,
    /// The encoders' settings (the foveated row's).
    pub encoder: EncoderSettings,
    /// How the fovea is coded, and the base's share of each axis.
    pub layout: FoveaLayout,
    pub coded_fraction: f64,
    /// The camera's rate: frames are captured on this tick, in real time.
    pub frame_rate_hz: f64,
    /// Seeds the proxy's loss and jitter.
    pub seed: u64,
}

/// Capture → shown, over the shown frames of both cameras.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Latency {
    pub p50_ms: f64,
    pub p95_ms: f64,
    pub max_ms: f64,
}

/// One camera's part of a [`LinkRow`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LinkCamera {
    /// Frames the camera ticked.
    pub captured: u64,
    /// Ticks dropped at the robot: its encoder was still a frame behind.
    pub late_at_robot: u64,
    /// Frames whose every datagram left.
    pub sent: u64,
    /// Frames the sender cut short (its socket full) or had no viewer for.
    pub not_sent: u64,
    pub keyframes_sent: u64,
    /// Keyframe requests that reached the encoder (`request_keyframe`).
    pub keyframes_requested_of_encoder: u64,
    /// Decoded and shown.
    pub shown: u64,
    /// Shown after the first frame the viewer lost: none if keyframe
    /// requests did not bring the picture back.
    pub shown_after_first_loss: u64,
    /// Frames the viewer never got (seen by the gaps in the numbers).
    pub lost: u64,
    /// Keyframe requests the viewer sent.
    pub keyframe_requests_sent: u64,
    /// The longest time between two shown frames, the run's end closing
    /// the last one (ms); the whole run when nothing was shown.
    pub longest_freeze_ms: f64,
    /// The same over the freezes that end away from a cut: the shown
    /// frame that ends it, and every frame it skipped, more than
    /// [`FRAMES_AT_A_CUT`] frames after the last cut.
    pub longest_freeze_away_from_cuts_ms: f64,
}

/// The figures of one loss rate.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkRow {
    pub loss_fraction: f64,
    /// Whether the viewer asked for missing fragments (else a loss waited
    /// for a keyframe).
    pub repair: bool,
    /// Repair requests the viewer sent, fragments the sender sent again,
    /// frames completed by a repair (both cameras).
    pub repair_requests: u64,
    pub fragments_resent: u64,
    pub frames_repaired: u64,
    /// Parity datagrams sent, and fragments the viewer rebuilt from them.
    pub parity_sent: u64,
    pub fragments_rebuilt: u64,
    /// Seconds of video sent.
    pub seconds: f64,
    pub cameras: [LinkCamera; 2],
    /// `None` when nothing was shown.
    pub latency: Option<Latency>,
    /// Over the frames shown away from cuts (more than
    /// [`FRAMES_AT_A_CUT`] frames after one); `None` without such frames.
    pub latency_away_from_cuts: Option<Latency>,
    /// Cuts in the row's frames.
    pub cuts: usize,
    /// The sender's pace, bits per second; `None`: unpaced.
    pub pace_bits_s: Option<f64>,
    /// Warp and encode per frame at the robot, ms (mean, p95).
    pub encode: Option<super::Timing>,
    /// Sealed UDP payload the sender sent, bits per second.
    pub wire_bitrate_bps: f64,
    /// Keyframe requests the robot heard (both cameras).
    pub keyframe_requests_heard: u64,
    /// Datagrams toward the viewer that the path lost at random.
    pub datagrams_lost: u64,
    pub datagrams_sent: u64,
    /// Datagrams the bottleneck dropped: its queue was full.
    pub queue_drops: u64,
    /// The bottleneck queue's peak and its bound, bytes.
    pub peak_queue_bytes: usize,
    pub queue_limit_bytes: usize,
    /// Frames in assembly at the viewer, peak and bound (both cameras).
    pub peak_frames_in_assembly: usize,
    pub assembly_limit: usize,
    /// Frames dropped at the viewer untaken (too many waited).
    pub skipped_at_viewer: u64,
    /// Frames decoded but not shown: a newer one came with them.
    pub decoded_not_shown: u64,
    /// Frames the decoder failed on.
    pub decode_errors: u64,
}

impl LinkRow {
    /// Both cameras' sum of a figure.
    pub fn total(&self, f: impl Fn(&LinkCamera) -> u64) -> u64 {
        self.cameras.iter().map(f).sum()
    }

    /// The longer of the two cameras' longest freezes.
    pub fn longest_freeze_ms(&self) -> f64 {
        self.cameras
            .iter()
            .map(|c| c.longest_freeze_ms)
            .fold(0.0, f64::max)
    }

    /// The same away from cuts.
    pub fn longest_freeze_away_from_cuts_ms(&self) -> f64 {
        self.cameras
            .iter()
            .map(|c| c.longest_freeze_away_from_cuts_ms)
            .fold(0.0, f64::max)
    }
}

/// A random 32-byte key, as a gaze key file holds.
fn random_key() -> Result<VideoKey, BenchError> {
    let mut bytes = [0u8; 32];
    getrandom::fill(&mut bytes).map_err(|e| BenchError::Seal(SealError::Random(e)))?;
    Ok(VideoKey::from_gaze_key_bytes(&bytes)?)
}

/// Sends `frames` once per loss rate of the settings; one row each.
pub fn run_link_bench(
    frames: &[LinkFrame],
    config: &LinkBenchConfig,
) -> Result<Vec<LinkRow>, BenchError> {
    if frames.is_empty() || !config.frame_rate_hz.is_finite() || config.frame_rate_hz <= 0.0 {
        return Err(BenchError::Config(format!(
            "{} link frames at {} Hz",
            frames.len(),
            config.frame_rate_hz
        )));
    }
    let key = random_key()?;
    let mut rows = Vec::new();
    let settings = &config.settings;
    let runs = (settings.loss_fractions.iter().map(|&l| (l, true))).chain(
        settings
            .keyframe_only_loss_fractions
            .iter()
            .map(|&l| (l, false)),
    );
    for (k, (loss, repair)) in runs.enumerate() {
        let way = if repair { "" } else { ", repair off" };
        log::info!(
            "video bench: the link at {:.0} % loss{way}, {:.1} s of both cameras in real time",
            loss * 100.0,
            frames.len() as f64 / config.frame_rate_hz
        );
        let row = run_one(frames, config, (loss, repair), &key, config.seed + k as u64)?;
        log::info!(
            "video bench: the link at {:.0} % loss{way}: {} of {} frames shown, longest freeze \
             {:.0} ms, latency p95 {:.1} ms",
            loss * 100.0,
            row.total(|c| c.shown),
            row.total(|c| c.captured),
            row.longest_freeze_ms(),
            row.latency.map_or(f64::NAN, |l| l.p95_ms)
        );
        rows.push(row);
    }
    Ok(rows)
}

/// The run's clock: a monotonic epoch and the Unix time it was, so that a
/// capture stamp (Unix seconds, as the wire carries it) and a shown time
/// compare on one monotonic clock.
#[derive(Debug, Clone, Copy)]
struct RunClock {
    epoch: Instant,
    epoch_unix_s: f64,
}

impl RunClock {
    fn now() -> Self {
        Self {
            epoch: Instant::now(),
            epoch_unix_s: SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64()),
        }
    }

    fn unix_at(&self, t: Instant) -> f64 {
        self.epoch_unix_s + t.saturating_duration_since(self.epoch).as_secs_f64()
    }

    /// Seconds since the epoch of a Unix stamp, and of now.
    fn since_epoch_s(&self, unix_s: f64) -> f64 {
        unix_s - self.epoch_unix_s
    }

    fn elapsed_s(&self) -> f64 {
        self.epoch.elapsed().as_secs_f64()
    }
}

fn lock(sender: &Mutex<VideoSender>) -> MutexGuard<'_, VideoSender> {
    sender.lock().unwrap_or_else(|p| p.into_inner())
}

/// What one camera's thread did.
#[derive(Debug, Default)]
struct CameraRun {
    camera: LinkCamera,
    encode_ms: Vec<f64>,
}

/// The robot's side of one camera: ticks at the camera's rate from `start`,
/// codes each frame (a keyframe when the viewer asked) and sends it.
fn run_camera(
    eye: Eye,
    frames: &[LinkFrame],
    sender: &Mutex<VideoSender>,
    config: &LinkBenchConfig,
    clock: RunClock,
    start: Instant,
    loss: f64,
) -> Result<CameraRun, BenchError> {
    let mut encoder = Encoder::new(EncoderSettings {
        intra_period_frames: config
            .settings
            .intra_period_frames
            .unwrap_or(config.encoder.intra_period_frames),
        ..config.encoder
    })?;
    let period = Duration::from_secs_f64(1.0 / config.frame_rate_hz);
    let mut run = CameraRun::default();
    let mut frame_seq = 0u32;
    let progress_every = config.frame_rate_hz.round().max(1.0) as usize;
    for (k, frame) in frames.iter().enumerate() {
        let due = start + period * k as u32;
        let now = Instant::now();
        if now < due {
            std::thread::sleep(due - now);
        } else if now > due + period {
            // The next tick is already here: a camera does not wait for
            // its encoder, so this frame is gone.
            run.camera.captured += 1;
            run.camera.late_at_robot += 1;
            continue;
        }
        run.camera.captured += 1;
        if eye == Eye::Left && (k + 1) % progress_every == 0 {
            log::info!(
                "video bench: the link at {:.0} % loss, {:.0} of {:.0} s",
                loss * 100.0,
                (k + 1) as f64 / config.frame_rate_hz,
                frames.len() as f64 / config.frame_rate_hz
            );
        }
        // The link's thread polls the sender; the request is for this tick.
        if lock(sender).take_keyframe_request(eye) {
            log::trace!(
                "video bench: {} frame {frame_seq} asked as a keyframe",
                eye.name()
            );
            encoder.request_keyframe();
            run.camera.keyframes_requested_of_encoder += 1;
        }
        let started = Instant::now();
        let capture_unix_s = clock.unix_at(due);
        let Some(coded) = code_tick(&mut encoder, frame, eye, config, capture_unix_s, frame_seq)?
        else {
            continue;
        };
        run.encode_ms.push(ms(started.elapsed()));
        frame_seq = frame_seq.wrapping_add(1);
        let outcome = lock(sender).send_frame(&coded);
        run.count_sent(outcome, coded.meta.keyframe);
    }
    Ok(run)
}

impl CameraRun {
    /// What became of a coded frame handed to the sender.
    fn count_sent(&mut self, outcome: Result<SendOutcome, TransportError>, keyframe: bool) {
        match outcome {
            Ok(SendOutcome::Sent { .. }) => {
                self.camera.sent += 1;
                self.camera.keyframes_sent += u64::from(keyframe);
            }
            Ok(SendOutcome::NoViewer | SendOutcome::CutShort { .. }) => self.camera.not_sent += 1,
            // The socket's error for this frame; the next one tries again.
            Err(e) => {
                log::debug!("video bench: a frame not sent: {e}");
                self.camera.not_sent += 1;
            }
        }
    }
}

/// `eye`'s image of `frame`, warped at its fovea and coded as frame number
/// `frame_seq` captured at `capture_unix_s`; `None` while the encoder
/// holds it.
fn code_tick(
    encoder: &mut Encoder,
    frame: &LinkFrame,
    eye: Eye,
    config: &LinkBenchConfig,
    capture_unix_s: f64,
    frame_seq: u32,
) -> Result<Option<Frame>, BenchError> {
    let i = camera_index(eye);
    let image = &frame.images[i];
    let (centre_px, radius_px) = frame.fovea[i].to_f32();
    let source = [image.width(), image.height()];
    let warp = FoveaWarp::for_fovea(
        config.layout,
        source,
        config.coded_fraction,
        &frame.fovea[i],
    );
    let Some(coded) = encoder.encode(image, Some(&warp))? else {
        return Ok(None);
    };
    log::trace!(
        "video bench: {} frame {frame_seq}: {} bytes{}",
        eye.name(),
        coded.annex_b.len(),
        if coded.keyframe { ", keyframe" } else { "" }
    );
    Ok(Some(Frame {
        meta: FrameMeta {
            camera: eye,
            frame_seq,
            capture_stamp_unix_s: capture_unix_s,
            eyes: JointAngles::default(),
            neck: None,
            keyframe: coded.keyframe,
            source_width_px: source[0],
            source_height_px: source[1],
            coded_width_px: coded.coded_width_px,
            coded_height_px: coded.coded_height_px,
            fovea_centre_px: centre_px,
            fovea_radius_px: radius_px,
            layout: config.layout,
        },
        payload: coded.annex_b,
    }))
}

/// A shown frame: captured and shown, seconds on the run's clock.
#[derive(Debug, Clone, Copy)]
struct Shown {
    captured_s: f64,
    shown_s: f64,
}

#[derive(Debug, Default)]
struct ViewerRun {
    shown: [Vec<Shown>; 2],
    shown_after_first_loss: [u64; 2],
    peak_frames_in_assembly: usize,
    decode_errors: u64,
    decoded_not_shown: u64,
    stats: crate::transport::ReceiverStats,
}

/// The viewer's side: takes every frame that came of each camera, decodes
/// them in order, shows the last, and keeps the decoder and the link's
/// keyframe requests in step.
fn run_viewer(
    mut receiver: VideoReceiver,
    stop: &AtomicBool,
    clock: RunClock,
) -> Result<ViewerRun, BenchError> {
    let mut cameras = [ViewerCamera::new()?, ViewerCamera::new()?];
    let mut run = ViewerRun::default();
    while !stop.load(Ordering::Relaxed) {
        receiver.poll(Duration::from_millis(1))?;
        run.peak_frames_in_assembly = run
            .peak_frames_in_assembly
            .max(receiver.frames_in_assembly());
        for (eye, camera) in Eye::BOTH.into_iter().zip(&mut cameras) {
            if let Some(meta) = camera.decode_taken(&mut receiver, eye, &mut run) {
                camera.show(eye, &meta, clock, &mut run);
            }
        }
    }
    run.stats = receiver.stats();
    Ok(run)
}

/// One camera at the bench's viewer: its decoder and what it took and
/// showed last.
struct ViewerCamera {
    decoder: Decoder,
    last_taken: Option<u32>,
    first_loss: Option<u32>,
    last_shown: Option<(u32, f64)>,
}

impl ViewerCamera {
    fn new() -> Result<Self, BenchError> {
        Ok(Self {
            decoder: Decoder::new()?,
            last_taken: None,
            first_loss: None,
            last_shown: None,
        })
    }

    /// Decodes, in order, every frame of `eye` the receiver has, telling
    /// the decoder of gaps and asking for a keyframe while it waits for
    /// one; the newest decoded frame's metadata.
    fn decode_taken(
        &mut self,
        receiver: &mut VideoReceiver,
        eye: Eye,
        run: &mut ViewerRun,
    ) -> Option<FrameMeta> {
        let mut newest: Option<FrameMeta> = None;
        while let Some(got) = receiver.take_frame(eye) {
            let meta = got.frame.meta;
            if self
                .last_taken
                .is_some_and(|last| meta.frame_seq != last.wrapping_add(1))
            {
                // A frame the decoder never got: what follows it is
                // predicted from a picture it does not have.
                self.decoder.frame_lost();
                self.first_loss.get_or_insert(meta.frame_seq);
            }
            self.last_taken = Some(meta.frame_seq);
            match self.decoder.decode_rgba(&got.frame.payload) {
                Ok(Some(_picture)) => {
                    run.decoded_not_shown += u64::from(newest.is_some());
                    newest = Some(meta);
                }
                Ok(None) => {}
                Err(e) => {
                    run.decode_errors += 1;
                    log::debug!("video bench: the {} decoder: {e}", eye.name());
                }
            }
            if self.decoder.awaiting_keyframe() {
                receiver.request_keyframe(eye);
            }
        }
        newest
    }

    /// `meta`'s picture shown now (a freeze over 100 ms logged).
    fn show(&mut self, eye: Eye, meta: &FrameMeta, clock: RunClock, run: &mut ViewerRun) {
        let shown = Shown {
            captured_s: clock.since_epoch_s(meta.capture_stamp_unix_s),
            shown_s: clock.elapsed_s(),
        };
        if let Some((seq, before)) = self.last_shown {
            let gap_ms = (shown.shown_s - before) * 1e3;
            if gap_ms > 100.0 {
                log::debug!(
                    "video bench: the {} camera froze {gap_ms:.0} ms, frames \
                     {seq} → {} (keyframe: {}), {:.0} ms after capture",
                    eye.name(),
                    meta.frame_seq,
                    meta.keyframe,
                    (shown.shown_s - shown.captured_s) * 1e3
                );
            }
        }
        self.last_shown = Some((meta.frame_seq, shown.shown_s));
        let i = camera_index(eye);
        run.shown[i].push(shown);
        if self.first_loss.is_some() {
            run.shown_after_first_loss[i] += 1;
        }
    }
}

/// Both cameras sent live through `sender`, a thread polling it, and the
/// viewer's thread on `receiver`, until the last frame had time to arrive:
/// each camera's run and the start, and the viewer's run.
fn run_live(
    frames: &[LinkFrame],
    config: &LinkBenchConfig,
    loss: f64,
    sender: &Mutex<VideoSender>,
    receiver: VideoReceiver,
    clock: RunClock,
) -> Result<([CameraRun; 2], Instant, ViewerRun), BenchError> {
    let stop = AtomicBool::new(false);
    let cameras_done = AtomicBool::new(false);
    let (sent, viewer) = std::thread::scope(|s| {
        let viewer = s.spawn(|| run_viewer(receiver, &stop, clock));
        let sent = (|| -> Result<_, BenchError> {
            await_viewer(sender)?;
            let start = Instant::now() + Duration::from_millis(20);
            let poller = s.spawn(|| poll_until(sender, &cameras_done));
            let cameras = Eye::BOTH.map(|eye| {
                s.spawn(move || run_camera(eye, frames, sender, config, clock, start, loss))
            });
            let [left, right] = cameras.map(|c| c.join().map_err(|_| BenchError::ThreadPanicked));
            // What is still on its way (a full queue, the delay, a repair)
            // arrives.
            std::thread::sleep(Duration::from_millis(300));
            cameras_done.store(true, Ordering::Relaxed);
            poller.join().map_err(|_| BenchError::ThreadPanicked)?;
            Ok(([left??, right??], start))
        })();
        // Always: the viewer's thread runs until told, and the scope
        // waits for it.
        stop.store(true, Ordering::Relaxed);
        let viewer = viewer.join().map_err(|_| BenchError::ThreadPanicked);
        (sent, viewer)
    });
    let (cameras, start) = sent?;
    Ok((cameras, start, viewer??))
}

/// Until the viewer's hello (said again while the robot is silent) has
/// come: frames go nowhere before.
fn await_viewer(sender: &Mutex<VideoSender>) -> Result<(), BenchError> {
    let heard_by = Instant::now() + Duration::from_secs(5);
    while lock(sender).viewer().is_none() {
        if Instant::now() > heard_by {
            return Err(BenchError::Link(
                "the viewer's hello never reached the sender".into(),
            ));
        }
        lock(sender).poll(Duration::from_millis(5))?;
    }
    Ok(())
}

/// Polls the sender every millisecond until `done`, as `gazexr robot`'s
/// link thread does: repair requests are answered within a millisecond,
/// not at the cameras' next tick.
fn poll_until(sender: &Mutex<VideoSender>, done: &AtomicBool) {
    while !done.load(Ordering::Relaxed) {
        if let Err(e) = lock(sender).poll(Duration::ZERO) {
            log::debug!("video bench: the sender's poll: {e}");
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// What the shown frames came to, over both cameras.
struct ShownFigures {
    latency: Option<Latency>,
    latency_away_from_cuts: Option<Latency>,
    cuts: usize,
}

/// Latencies, and each camera's counts and freezes (into `cameras`), from
/// what the viewer showed of `frames`, ticked from `start_s` every
/// `period_s`.
fn shown_figures(
    frames: &[LinkFrame],
    viewer: &ViewerRun,
    cameras: &mut [CameraRun; 2],
    start_s: f64,
    period_s: f64,
) -> ShownFigures {
    // Each shown frame's tick, and whether it is at a cut.
    let tick = |s: &Shown| ((s.captured_s - start_s) / period_s).round().max(0.0) as usize;
    let cut_ticks: Vec<usize> = (0..frames.len()).filter(|&k| frames[k].cut).collect();
    let at_cut = |k: usize| cut_ticks.iter().any(|&c| c <= k && k < c + FRAMES_AT_A_CUT);
    let all: Vec<&Shown> = viewer.shown.iter().flatten().collect();
    let latency = latency_of(all.iter().copied());
    let latency_away_from_cuts = latency_of(all.iter().copied().filter(|s| !at_cut(tick(s))));
    // The run ends when the last tick's frame would have been shown.
    let last_tick_s = start_s + (frames.len() - 1) as f64 * period_s;
    let end_s = last_tick_s + latency.map_or(0.0, |l| l.p50_ms / 1e3);
    for (i, run) in cameras.iter_mut().enumerate() {
        let c = &mut run.camera;
        let stats = &viewer.stats.cameras[i];
        c.shown = viewer.shown[i].len() as u64;
        c.shown_after_first_loss = viewer.shown_after_first_loss[i];
        c.lost = stats.assembly.lost;
        c.keyframe_requests_sent = stats.keyframe_requests_sent;
        c.longest_freeze_ms = longest_freeze_ms(&viewer.shown[i], start_s, end_s, |_, _| true);
        // A freeze is at a cut when a frame it skipped, or the one that
        // ends it, is at one: ticks ka+1..=kb meet c..c+FRAMES_AT_A_CUT.
        let spans_cut = |a: &Shown, b: &Shown| {
            let (ka, kb) = (tick(a), tick(b));
            cut_ticks
                .iter()
                .any(|&c| c <= kb && ka + 1 < c + FRAMES_AT_A_CUT)
        };
        c.longest_freeze_away_from_cuts_ms =
            longest_freeze_ms(&viewer.shown[i], start_s, end_s, |a, b| !spans_cut(a, b));
    }
    ShownFigures {
        latency,
        latency_away_from_cuts,
        cuts: cut_ticks.len(),
    }
}

/// Nearest-rank percentile of sorted samples.
fn percentile(sorted: &[f64], p: f64) -> f64 {
    let rank = ((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

/// The longest gap between shown frames that `counts` (the frames either
/// side of it), the run's end (`end_s`) closing the last; from `start_s`
/// when nothing was shown (ms).
fn longest_freeze_ms(
    shown: &[Shown],
    start_s: f64,
    end_s: f64,
    counts: impl Fn(&Shown, &Shown) -> bool,
) -> f64 {
    let Some(last) = shown.last() else {
        return (end_s - start_s) * 1e3;
    };
    let between = shown
        .windows(2)
        .filter(|w| counts(&w[0], &w[1]))
        .map(|w| w[1].shown_s - w[0].shown_s)
        .fold(0.0, f64::max);
    between.max(end_s - last.shown_s) * 1e3
}

/// Capture → shown over `shown`; `None` when empty.
fn latency_of<'a>(shown: impl Iterator<Item = &'a Shown>) -> Option<Latency> {
    let mut ms: Vec<f64> = shown.map(|s| (s.shown_s - s.captured_s) * 1e3).collect();
    ms.sort_by(f64::total_cmp);
    let max_ms = *ms.last()?;
    Some(Latency {
        p50_ms: percentile(&ms, 0.5),
        p95_ms: percentile(&ms, 0.95),
        max_ms,
    })
}

/// One loss rate: proxy, sender and receiver up, both cameras sent in
/// real time, everything taken down.
fn run_one(
    frames: &[LinkFrame],
    config: &LinkBenchConfig,
    (loss, repair): (f64, bool),
    key: &VideoKey,
    seed: u64,
) -> Result<LinkRow, BenchError> {
    let loopback = SocketAddr::from((Ipv4Addr::LOCALHOST, 0));
    let settings = &config.settings;
    let receiver_config = if repair {
        settings.receiver
    } else {
        ReceiverConfig {
            reassembly: ReassemblerConfig::keyframe_only(),
            ..settings.receiver
        }
    };
    let sender_config = settings.sender_config(&config.encoder);
    let sender = VideoSender::bind(loopback, Some(key.clone()), sender_config)?;
    let path = Impairment {
        loss,
        ..settings.path
    };
    let proxy = ImpairmentProxy::start(
        loopback,
        sender.local_addr()?,
        ProxyConfig::symmetric(path, seed),
    )
    .map_err(BenchError::Proxy)?;
    let receiver = VideoReceiver::connect(proxy.listen_addr(), Some(key.clone()), receiver_config)?;
    let sender = Mutex::new(sender);
    let clock = RunClock::now();
    let period_s = 1.0 / config.frame_rate_hz;
    let (mut cameras, start, viewer) = run_live(frames, config, loss, &sender, receiver, clock)?;
    let proxy_counts = proxy.stop();
    let sender_stats = lock(&sender).stats();

    let start_s = start.duration_since(clock.epoch).as_secs_f64();
    let seconds = frames.len() as f64 * period_s;
    let shown = shown_figures(frames, &viewer, &mut cameras, start_s, period_s);
    let encode_ms: Vec<f64> = cameras.iter().flat_map(|c| c.encode_ms.clone()).collect();
    let assembly = |f: fn(&crate::wire::AssemblyCounts) -> u64| {
        viewer.stats.cameras.iter().map(|c| f(&c.assembly)).sum()
    };
    Ok(LinkRow {
        loss_fraction: loss,
        repair,
        repair_requests: assembly(|a| a.repair_requests),
        fragments_resent: sender_stats.fragments_resent,
        frames_repaired: assembly(|a| a.repaired),
        parity_sent: sender_stats.parity_sent,
        fragments_rebuilt: assembly(|a| a.rebuilt),
        seconds,
        cameras: cameras.map(|c| c.camera),
        latency: shown.latency,
        latency_away_from_cuts: shown.latency_away_from_cuts,
        cuts: shown.cuts,
        pace_bits_s: sender_config.pace_bits_s,
        encode: super::timing(&encode_ms),
        wire_bitrate_bps: sender_stats.bytes_sent as f64 * 8.0 / seconds,
        keyframe_requests_heard: sender_stats.keyframe_requests,
        datagrams_lost: proxy_counts.to_client.lost,
        datagrams_sent: sender_stats.datagrams_sent,
        queue_drops: proxy_counts.to_client.dropped_queue_full,
        peak_queue_bytes: proxy_counts.to_client.max_queued_bytes,
        queue_limit_bytes: path.queue_bytes,
        peak_frames_in_assembly: viewer.peak_frames_in_assembly,
        assembly_limit: 2 * receiver_config.reassembly.max_frames_in_assembly,
        skipped_at_viewer: viewer.stats.cameras.iter().map(|c| c.skipped).sum(),
        decoded_not_shown: viewer.decoded_not_shown,
        decode_errors: viewer.decode_errors,
    })
}
