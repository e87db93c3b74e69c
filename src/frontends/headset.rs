//! `gazexr headset`: the OpenXR headset as a display of the one control
//! session (docs/design.md §6). The session's own `control` thread runs the
//! loop (gaze → controller → robot), the trace and the gaze link; each frame
//! the runtime asks for, this thread only hands over the newest eye-tracker
//! reading and head pose, takes the session's newest status, and poses and
//! fills the quads by the one placement rule ([`QuadPlacement`]) from the
//! joint angles of the frame each eye shows (capture-time angles,
//! docs/design.md §5) against this frame's head.
//!
//! Gaze: the runtime's eye tracker where the system has one; otherwise the
//! fallback source (`scenario` or `replay`), or none (the eyes stay still).
//! The robot survives runtime losses: it is held still while no frame comes
//! and the loop carries on when the runtime is back.
//!
//! This file joins the pieces; it holds no maths of its own (eq. 2 is the
//! core's `StereoRig`) and no OpenXR calls (those are in `xr`).

use std::sync::Arc;
use std::time::Instant;

use glam::{DAffine3, DQuat};
use serde::Serialize;

use crate::config::{Config, EyeTrackerChoice};
use crate::control::session::{ControlSession, Request, SessionSetup, SessionStatus};
use crate::control::Shown as ShownFrom;
use crate::frontends::overlay_layers::{shown_now, OverlayLayers};
use crate::frontends::snapshot::PANORAMA_WIDTH_PX;
use crate::frontends::viewer::{EyeFrame, EyeImage, EyeImageError, EyeImages, HudLines};
use crate::gaze::choice::GazeChoice;
use crate::gaze::link::GazeSender;
use crate::gaze::tracker::TrackerGaze;
use crate::gaze::{GazeSource, ShownFrame};
use crate::lab::LiveLab;
use crate::overlays::{OverlayFeed, Overlays, SharedFeed, Shown};
use crate::robot::Robot;
use crate::trace::{TraceSink, TraceWriteError};
use gazexr_core::{
    Eye, GazeSample, JointAngles, PlacedQuad, QuadPlacement, Space, Stereo, StereoRig,
};
use gazexr_render::compositor::layers::rows_of;
use gazexr_render::compositor::{self, camera_layers, Compositor, RenderTarget};
use gazexr_render::hud::{HudInput, HudLayers};
use gazexr_render::sim_cameras::{build_panorama, SimCameras};
use gazexr_sync::Latest;
use gazexr_xr::{
    self as xr, FrameInfo, GazeReading, HeadsetApp, ImageRef, Pose, QuadImage, QuadLayer, XrError,
};

/// The log gets a frame-statistics line every this many frames.
pub(crate) const STATS_EVERY_FRAMES: u64 = 100;
/// A frame whose interval exceeds this many display periods counts as late.
pub(crate) const LATE_FRAME_PERIODS: f64 = 1.5;

/// One layer as the frame log records it.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct LayerRecord {
    pub(crate) eye: Eye,
    /// The joint angles the quad is posed from (the shown frame's capture time).
    pub(crate) pose_deg: JointAngles,
    /// The neck the quad is posed on (pitch, roll, yaw; zero without a neck).
    pub(crate) neck_pose_deg: [f64; 3],
    /// Capture time of the shown camera frame; `None` before the first frame.
    pub(crate) capture_t_s: Option<f64>,
    /// 4×4 row-major, metres: the quad's centre in the layer's space (the
    /// headset frame for `view`, LOCAL for `local`, as submitted).
    pub(crate) headset_from_layer: [[f64; 4]; 4],
    pub(crate) size_m: [f64; 2],
}

/// One line of the frame log: one submitted frame.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct FrameRecord {
    pub(crate) frame: u64,
    pub(crate) session: u32,
    /// The control clock (seconds since the run started) when the frame was made.
    pub(crate) t_s: f64,
    pub(crate) display_time_s: f64,
    pub(crate) state: &'static str,
    /// `openxr`, `scenario`, `replay` or `none`.
    pub(crate) gaze_source: &'static str,
    pub(crate) layers: Vec<LayerRecord>,
    /// Between this frame's predicted display time and the previous one's.
    pub(crate) frame_interval_s: Option<f64>,
    pub(crate) late_frames: u64,
    /// Age of each eye's shown camera frame at the control clock.
    pub(crate) camera_age_s: Stereo<Option<f64>>,
    /// Control ticks run for this frame.
    pub(crate) ticks: u32,
    /// The operator's head relative to the reference (DESIGN §8), where the
    /// runtime located it.
    pub(crate) head: Option<HeadRecord>,
    /// The tracker's sample time (runtime clock), where it gave one, and
    /// the head the runtime located then: what the gaze is put in with.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) gaze_sample_time_s: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) head_at_sample: Option<HeadRecord>,
    /// The labels and image overlays shown (`label-0`, `image-0`), with
    /// quad layers each submitted as a quad of its own.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub(crate) overlays: Vec<String>,
    /// The headset (VIEW) in LOCAL and the hands' controllers (DESIGN §10),
    /// where the avatar is read: `[x, y, z]` m, `[x, y, z, w]`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) local_from_view: Option<([f64; 3], [f64; 4])>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) avatar: Option<crate::avatar::AvatarRecord>,
    /// The Unix time the avatar's transforms of this frame are stamped with.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) avatar_stamp_unix_s: Option<f64>,
    /// The layers xrEndFrame took for this frame.
    pub(crate) layers_submitted: usize,
}

/// The head's angles in the frame log.
#[derive(Debug, Clone, Copy, Serialize)]
pub(crate) struct HeadRecord {
    pub(crate) yaw_deg: f64,
    pub(crate) pitch_deg: f64,
    pub(crate) roll_deg: f64,
}

impl HeadRecord {
    fn of(head_relative: DQuat) -> Self {
        let h = gazexr_core::HeadAngles::from_rotation(head_relative);
        Self {
            yaw_deg: h.yaw_deg,
            pitch_deg: h.pitch_deg,
            roll_deg: h.roll_deg,
        }
    }
}

/// The quad pose of docs/design.md §2 as OpenXR takes it.
pub fn layer_pose(rig: &StereoRig, eye: Eye, angles: &JointAngles) -> (Pose, DAffine3) {
    pose_of(rig.headset_from_quad(eye, &angles.to_eye_angles()))
}

/// An affine pose as OpenXR takes it, and the matrix.
fn pose_of(headset_from_quad: DAffine3) -> (Pose, DAffine3) {
    let pose = Pose {
        rotation: DQuat::from_mat3(&headset_from_quad.matrix3),
        translation_m: headset_from_quad.translation,
    };
    (pose, headset_from_quad)
}

/// The camera images on the runtime's device: the simulated cameras render
/// each shown frame's view of the simulated world into their textures.
struct Video {
    compositor: Compositor,
    images: EyeImages,
}

/// What the frame thread hands over to the session each frame.
#[derive(Debug, Clone)]
struct FrameHandover {
    reading: Option<GazeReading>,
    /// Control-clock time of the frame, and its predicted display time.
    now_s: f64,
    display_time_s: f64,
    gaze_available: bool,
    /// The head relative to the reference, where the runtime located it.
    head: Option<DQuat>,
    /// The same at the tracker's sample time.
    head_at_sample: Option<DQuat>,
    /// The frame's statistics, for each tick's trace record.
    stats: serde_json::Value,
}

/// The session's gaze source in the headset: the runtime's eye tracker as
/// the frame thread last handed it over, or the fallback; a fallback that
/// knows no head (a scenario without keyframes) gets the runtime's, so the
/// operator's real head drives the neck.
struct HeadsetGaze {
    slot: Arc<Latest<FrameHandover>>,
    openxr: TrackerGaze,
    fallback: Option<Box<dyn GazeSource + Send>>,
    use_openxr: bool,
    stats: Option<serde_json::Value>,
    /// When the newest hand-over was made (control clock).
    handed_s: Option<f64>,
}

/// A hand-over older than this is no reading: the frames stopped.
const FRAMES_STALE_S: f64 = 0.25;

impl HeadsetGaze {
    /// The runtime's tracker, `fallback` where it has none, fed from `slot`.
    fn new(config: &Config, fallback: GazeChoice, slot: Arc<Latest<FrameHandover>>) -> Self {
        Self {
            slot,
            openxr: TrackerGaze::new(&config.gaze, config.headset.ipd_m),
            fallback: fallback.into_source(config),
            use_openxr: false,
            stats: None,
            handed_s: None,
        }
    }

    /// Takes the newest hand-over.
    fn refresh(&mut self) {
        if let Some(h) = self.slot.drain().pop() {
            self.openxr
                .set_reading(h.reading, h.now_s, h.display_time_s);
            self.openxr.set_head(h.head);
            self.openxr.set_head_at_sample(h.head_at_sample);
            self.use_openxr = h.gaze_available;
            self.stats = Some(h.stats);
            self.handed_s = Some(h.now_s);
        }
    }

    /// The source this tick's gaze comes from.
    fn active(&mut self) -> &mut dyn GazeSource {
        match (&mut self.fallback, self.use_openxr) {
            (Some(f), false) => f.as_mut(),
            _ => &mut self.openxr,
        }
    }

    fn active_ref(&self) -> &dyn GazeSource {
        match (&self.fallback, self.use_openxr) {
            (Some(f), false) => f.as_ref(),
            _ => &self.openxr,
        }
    }
}

impl GazeSource for HeadsetGaze {
    fn sample(&mut self, t_s: f64, shown: &Stereo<Option<ShownFrame>>) -> GazeSample {
        self.refresh();
        self.active().sample(t_s, shown)
    }

    fn head_relative(&mut self, t_s: f64) -> Option<DQuat> {
        self.refresh();
        let runtime_head = self.openxr.head();
        let source = self.active();
        match source.knows_head() {
            true => source.head_relative(t_s),
            false => runtime_head,
        }
    }

    fn knows_head(&self) -> bool {
        true
    }

    /// With no hand-over for [`FRAMES_STALE_S`] (the frame loop stalled,
    /// or the run is ending) the robot holds still, as while the runtime
    /// is away: no tick works from a reading the display no longer shows.
    fn hold_now(&mut self, t_s: f64) -> bool {
        self.refresh();
        self.handed_s.is_none_or(|at| t_s - at > FRAMES_STALE_S)
    }

    fn sample_age_s(&self) -> Stereo<f64> {
        self.active_ref().sample_age_s()
    }

    fn head_at_sample(&self) -> Option<DQuat> {
        self.active_ref().head_at_sample()
    }

    fn face(&self, t_s: f64) -> Option<gazexr_core::FaceSample> {
        self.active_ref().face(t_s)
    }

    fn tracker_record(&self) -> Option<crate::trace::TrackerRecord> {
        self.active_ref().tracker_record()
    }

    fn trace_extra(&self) -> Option<serde_json::Map<String, serde_json::Value>> {
        let stats = self.stats.clone()?;
        Some(serde_json::Map::from_iter([("headset".to_owned(), stats)]))
    }
}

/// The session before the first frame starts it (its clock's zero).
struct PendingSession {
    robot: Box<dyn Robot>,
    gaze: HeadsetGaze,
    trace: Option<TraceSink>,
    gaze_sender: Option<GazeSender>,
    face: Option<crate::face::FaceDriver>,
}

/// The display's frame timing.
struct FrameTiming {
    /// Starts at the first frame, so a scenario's time 0 is the first thing shown.
    clock: Instant,
    last_display_time_s: Option<f64>,
    late_frames: u64,
}

/// What the frame thread writes: the frame log, the saved quad images.
struct Outputs {
    frame_log: Option<TraceSink>,
    /// This frame's log line, written once the frame is submitted.
    pending: Option<FrameRecord>,
    /// Where `captured` writes the quads' images.
    save_quads: Option<std::path::PathBuf>,
    /// The images being written, each by a thread of its own (PNG coding
    /// and the disk are no frame's business); joined at the end.
    saving: Vec<std::thread::JoinHandle<()>>,
}

impl Outputs {
    /// The frame log written by a thread of its own.
    fn new(frame_log: Option<TraceSink>, save_quads: Option<std::path::PathBuf>) -> Self {
        let frame_log = frame_log.map(|f| {
            f.in_background(crate::control::session::TRACE_QUEUE_LINES)
                .unwrap_or_else(|e| {
                    log::warn!("{}", gazexr_sync::error_chain(&e));
                    TraceSink::to_writer("no frame log", std::io::sink())
                })
        });
        Self {
            frame_log,
            pending: None,
            save_quads,
            saving: Vec::new(),
        }
    }
}

/// How a [`HeadsetLoop`] is set up, beside its config and robot.
pub(crate) struct HeadsetLoopOptions {
    /// The gaze without an eye tracker (`Own`: none, the eyes stay still).
    pub(crate) fallback: GazeChoice,
    pub(crate) trace: Option<TraceSink>,
    pub(crate) frame_log: Option<TraceSink>,
    /// With the controller elsewhere: where each tick's gaze goes.
    pub(crate) gaze_sender: Option<GazeSender>,
    /// With the controller here: the robot's face, driven by this session.
    pub(crate) face: Option<crate::face::FaceDriver>,
    /// Draw the HUD (projection layer only: there gazexr composites).
    pub(crate) hud: bool,
    /// One projection layer instead of two quads.
    pub(crate) projection: bool,
    /// Where `captured` writes the quads' images.
    pub(crate) save_quads: Option<std::path::PathBuf>,
    /// What the RPC port tunes ([`crate::lab`]).
    pub(crate) lab: Option<Arc<LiveLab>>,
    /// The labels' and image overlays' newest messages ([`crate::overlays`]).
    pub(crate) overlays: Option<SharedFeed>,
    /// Where the head, hands and joypad go each frame (DESIGN §10).
    pub(crate) avatar: Option<Arc<crate::avatar::AvatarPublisher>>,
}

/// The headset's display of the control session, as the `xr` frame loop
/// drives it.
pub(crate) struct HeadsetLoop {
    config: Config,
    /// The rig the quads and HUD are posed from (tuned over RPC).
    rig: StereoRig,
    space: Space,
    pending: Option<PendingSession>,
    session: Option<ControlSession>,
    handover: Arc<Latest<FrameHandover>>,
    /// The session's status as this frame took it.
    status: SessionStatus,
    /// The session's tick count at the last frame.
    ticks_seen: u64,
    /// Held still while the runtime is away.
    runtime_held: bool,
    /// The fallback gaze source's name; `None`: there is none.
    fallback_name: Option<&'static str>,
    note_logged: bool,
    timing: FrameTiming,
    outputs: Outputs,
    hud_enabled: bool,
    projection: bool,
    panorama: Option<Arc<image::RgbaImage>>,
    video: Option<Video>,
    hud: Option<HudLayers>,
    overlays: Overlays,
    /// The overlays this frame shows, and with quad layers the message each
    /// overlay's swapchain holds.
    overlays_shown: Vec<Shown>,
    overlays_sent: Vec<u64>,
    /// With a projection layer: the overlays' textures.
    overlay_layers: Option<OverlayLayers>,
    /// This frame's camera quads, for the projection path.
    placed: Option<Stereo<PlacedQuad>>,
    /// The operator's head this frame, and the reference it is measured from.
    head: HeadPose,
    lab: Option<Arc<LiveLab>>,
    /// The lab's generation the rig and HUD were last tuned to.
    lab_seen: u64,
    avatar: Option<Arc<crate::avatar::AvatarPublisher>>,
}

/// The operator's head from the runtime (DESIGN §8): the VIEW pose in LOCAL
/// at the predicted display time, relative to the reference orientation
/// (the first located, and again after the runtime re-centres LOCAL).
#[derive(Debug, Clone, Copy, Default)]
struct HeadPose {
    reference: Option<DQuat>,
    /// The headset in LOCAL, as last located (the quads keep to it while
    /// the runtime loses the head).
    local_from_view: Option<xr::Pose>,
    /// Whether it was located this frame.
    located_now: bool,
    /// A re-centring announced for this runtime time, not yet reached.
    recentre_at_s: Option<f64>,
}

impl HeadPose {
    fn update(&mut self, info: &FrameInfo) {
        if let Some(t) = info.recentre_at_s {
            self.recentre_at_s = Some(t);
        }
        if self
            .recentre_at_s
            .is_some_and(|t| info.predicted_display_time_s >= t)
        {
            self.recentre_at_s = None;
            self.reference = None;
        }
        self.located_now = info.local_from_view.is_some();
        if let Some(pose) = info.local_from_view {
            self.local_from_view = Some(pose);
            self.reference.get_or_insert(pose.rotation);
        }
    }

    /// The head relative to the reference this frame; `None` where the
    /// runtime did not locate it (the neck then stays still).
    fn relative_now(&self) -> Option<DQuat> {
        self.located_now.then(|| self.relative()).flatten()
    }

    /// The headset in LOCAL as last located (the identity before).
    fn local_from_view(&self) -> DAffine3 {
        self.local_from_view.map_or(DAffine3::IDENTITY, |p| {
            DAffine3::from_rotation_translation(p.rotation, p.translation_m)
        })
    }

    /// The head relative to the reference at the tracker's sample time,
    /// where the runtime located it then.
    fn at_sample(&self, info: &FrameInfo) -> Option<DQuat> {
        let pose = info.gaze?.local_from_view_at_sample?;
        gazexr_core::neck::head_relative(self.reference?, pose.rotation)
    }

    /// The head relative to the reference, `wRb⁻¹·wRh`.
    fn relative(&self) -> Option<DQuat> {
        let (reference, pose) = (self.reference?, self.local_from_view?);
        gazexr_core::neck::head_relative(reference, pose.rotation)
    }
}

impl HeadsetLoop {
    pub(crate) fn new(config: &Config, robot: Box<dyn Robot>, options: HeadsetLoopOptions) -> Self {
        // Without an eye tracker and without a --gaze fallback, the eyes stay still.
        let fallback_name = match options.fallback {
            GazeChoice::Own => None,
            ref scripted => Some(scripted.name()),
        };
        let handover = Latest::shared(1);
        let gaze = HeadsetGaze::new(config, options.fallback, handover.clone());
        Self {
            config: config.clone(),
            rig: config.rig(),
            space: config.display_space(),
            pending: Some(PendingSession {
                robot,
                gaze,
                trace: options.trace,
                gaze_sender: options.gaze_sender,
                face: options.face,
            }),
            session: None,
            handover,
            status: SessionStatus::default(),
            ticks_seen: 0,
            runtime_held: false,
            fallback_name,
            note_logged: false,
            timing: FrameTiming {
                clock: Instant::now(),
                last_display_time_s: None,
                late_frames: 0,
            },
            outputs: Outputs::new(options.frame_log, options.save_quads),
            hud_enabled: options.hud,
            projection: options.projection,
            panorama: None,
            video: None,
            hud: None,
            overlays: Overlays::new(
                config,
                options
                    .overlays
                    .unwrap_or_else(|| OverlayFeed::new(&config.overlays).shared()),
            ),
            overlays_shown: Vec::new(),
            overlays_sent: Vec::new(),
            overlay_layers: None,
            placed: None,
            head: HeadPose::default(),
            avatar: options.avatar,
            lab: options.lab,
            lab_seen: 0,
        }
    }

    /// Takes in what the lab changed over RPC for the display (the rig and
    /// HUD, the overlays switched on) and reports the views' IPD. The
    /// controller's share and the requests are the session's.
    fn sync_lab(&mut self, info: &FrameInfo) {
        let Some(lab) = &self.lab else { return };
        let view = lab.view();
        if let Some([l, r]) = &info.views {
            let ipd_m =
                (l.headset_from_view.translation_m - r.headset_from_view.translation_m).length();
            lab.report(|r| r.ipd_m = ipd_m);
        }
        self.overlays_shown = shown_now(&mut self.overlays, &view);
        if let Some(t) = view.tuning.filter(|t| t.generation != self.lab_seen) {
            self.rig = t.rig;
            if let Some(hud) = &mut self.hud {
                hud.retune(t.rig, &t.deadzone);
            }
            self.lab_seen = t.generation;
        }
    }

    /// Starts the session at the first frame: its clock's zero.
    fn start_session(&mut self) -> Result<(), XrError> {
        let Some(p) = self.pending.take() else {
            return Ok(());
        };
        self.timing.clock = Instant::now();
        let setup = SessionSetup {
            robot: p.robot,
            gaze: Box::new(p.gaze),
            shown: ShownFrom::CameraFrames,
            start: self.timing.clock,
            trace: p.trace.map(Ok),
            gaze_sender: p.gaze_sender,
            lab: self.lab.clone(),
            link_in_trace: false,
            trace_extra: serde_json::Map::new(),
            video_out: None,
            face: p.face,
        };
        let session = ControlSession::start(&self.config, setup)
            .map_err(|e| XrError::app("cannot start the control thread", e))?;
        self.session = Some(session);
        Ok(())
    }

    /// Seconds on the control clock.
    pub(crate) fn now_s(&self) -> f64 {
        self.timing.clock.elapsed().as_secs_f64()
    }

    /// Ends the session (the robot stopped, its modes back) and flushes the
    /// trace and frame log: the first error of the robot's stop, the trace
    /// or the frame log.
    pub(crate) fn finish(&mut self) -> Result<(), XrError> {
        let (stopped, trace, failed) = match (self.session.take(), self.pending.take()) {
            (Some(session), _) => {
                let end = session.stop();
                (end.stopped, end.trace, end.failed)
            }
            // No frame ever came: the robot was never moved, but is stopped.
            (None, Some(mut p)) => (p.robot.stop(0.0), p.trace.map(TraceSink::finish), None),
            (None, None) => (Ok(()), None, None),
        };
        let frame_log = self.outputs.frame_log.take().map(TraceSink::finish);
        for saving in self.outputs.saving.drain(..) {
            let _ = saving.join();
        }
        // A robot failure the frames did not see (the last frame was made).
        if let Some(e) = failed {
            return Err(XrError::app("robot", e));
        }
        stopped.map_err(|e| XrError::app("cannot stop the robot", e))?;
        let written: Result<(), TraceWriteError> =
            trace.transpose().and(frame_log.transpose()).map(|_| ());
        // The sink's error names the file and why: "cannot write F: why".
        written.map_err(|e| XrError::app_msg(gazexr_sync::error_chain(&e)))
    }

    /// What each quad shows this frame: the shown frame's pixels when the robot
    /// sent them, else the simulated cameras' view at the frame's capture
    /// angles; nothing new (`Keep`) when the swapchain already holds that capture.
    /// With the projection layer the pixels go into the layer textures.
    fn images(
        &mut self,
        shown: &Stereo<Option<ShownFrame>>,
    ) -> Result<[QuadImage<'_>; 2], XrError> {
        const BLACK: QuadImage<'static> = QuadImage::Clear([0.0, 0.0, 0.0, 1.0]);
        let Some(video) = &mut self.video else {
            return Ok([BLACK; 2]);
        };
        let status = &self.status;
        let frames = Stereo::from_fn(|eye| {
            shown[eye]
                .as_ref()
                .map(|s| EyeFrame::of(s, status.images[eye].as_deref(), status.warps[eye]))
        });
        let eyes = video
            .images
            .update(&mut video.compositor, &frames, self.projection)
            .map_err(|e| match e {
                EyeImageError::SimulatedCameras(e) => XrError::app("simulated cameras", e),
                EyeImageError::Upload(e) => XrError::app("camera image", e),
            })?;
        let video = &*video;
        let image = |eye: Eye| -> Result<QuadImage<'_>, XrError> {
            Ok(match eyes[eye] {
                EyeImage::Nothing => BLACK,
                EyeImage::Unchanged => QuadImage::Keep,
                EyeImage::Pixels(img) => QuadImage::Image(ImageRef {
                    width_px: img.width(),
                    height_px: img.height(),
                    rgba: img.as_raw(),
                }),
                EyeImage::Texture(id) => QuadImage::Texture(
                    video
                        .compositor
                        .texture(id)
                        .map_err(|e| XrError::app("simulated cameras", e))?,
                ),
            })
        };
        Ok([image(Eye::Left)?, image(Eye::Right)?])
    }

    /// Says once where the gaze comes from.
    fn log_gaze_note(&mut self, use_openxr: bool) {
        if self.note_logged {
            return;
        }
        let note = match (use_openxr, self.fallback_name) {
            (true, Some(name)) => {
                format!("gaze from the OpenXR eye tracker (the {name} fallback is not needed)")
            }
            (true, None) => "gaze from the OpenXR eye tracker".to_owned(),
            (false, Some(name)) => format!("gaze from the fallback source: {name}"),
            (false, None) => {
                "no gaze source (no eye tracker, no --gaze fallback): the eyes stay still"
                    .to_owned()
            }
        };
        self.log(&note);
        self.note_logged = true;
    }

    /// The interval since the last frame (counting late ones), and the
    /// frame statistics each tick's trace record carries.
    fn frame_interval(&mut self, info: &FrameInfo) -> (Option<f64>, serde_json::Value) {
        let timing = &mut self.timing;
        let interval_s = timing
            .last_display_time_s
            .map(|last| info.predicted_display_time_s - last)
            .filter(|dt| *dt > 0.0);
        if interval_s.is_some_and(|dt| dt > LATE_FRAME_PERIODS * info.display_period_s) {
            timing.late_frames += 1;
        }
        timing.last_display_time_s = Some(info.predicted_display_time_s);
        let stats = serde_json::json!({
            "frame": info.frame_index,
            "session": info.session_index,
            "frame_interval_s": interval_s,
            "late_frames": timing.late_frames,
        });
        (interval_s, stats)
    }

    /// Poses each quad by the one rule from its shown frame's capture
    /// angles (the newest reading before the first frame), against this
    /// frame's head; keeps them for the projection path.
    fn place_quads(
        &mut self,
        shown: &Stereo<Option<ShownFrame>>,
    ) -> (Vec<LayerRecord>, [PlacedLayer; 2]) {
        let (measured, newest_neck) = (self.status.measured, self.status.newest_neck);
        // World-locked quads are posed against this frame's head, and go to
        // the runtime in LOCAL.
        let local_from_view = self.head.local_from_view();
        let head_relative = self.head.relative().unwrap_or(DQuat::IDENTITY);
        let placement = QuadPlacement::new(self.rig, self.space);
        let placed = Stereo::from_fn(|eye| {
            let angles = shown[eye].as_ref().map_or(measured, |s| s.pose);
            let neck = shown[eye].as_ref().map_or(newest_neck, |s| s.neck_pose);
            placement.place(
                eye,
                &angles.to_eye_angles(),
                neck,
                head_relative,
                local_from_view,
            )
        });
        let mut records = Vec::with_capacity(2);
        let layers = Eye::BOTH.map(|eye| {
            let q = &placed[eye];
            let (pose, matrix) = pose_of(q.space_from_quad);
            records.push(LayerRecord {
                eye,
                pose_deg: shown[eye].as_ref().map_or(measured, |s| s.pose),
                neck_pose_deg: shown[eye]
                    .as_ref()
                    .map_or(newest_neck, |s| s.neck_pose)
                    .as_array(),
                capture_t_s: shown[eye].as_ref().map(|s| s.capture_t_s),
                headset_from_layer: rows_of(&matrix),
                size_m: q.size_m.to_array(),
            });
            (eye, pose, q.size_m.to_array())
        });
        self.placed = Some(placed);
        (records, layers)
    }

    /// The HUD's layers (projection path), from the session's status,
    /// drawn in VIEW with the neck's frame as the head sees it this frame.
    fn push_hud(
        hud: &mut HudLayers,
        compositor: &Compositor,
        status: &SessionStatus,
        head_from_neck: DQuat,
        now_s: f64,
        layers: &mut Vec<compositor::QuadLayer>,
    ) -> Result<(), XrError> {
        let input = HudInput {
            measured: status.measured,
            out: status.out.as_ref(),
            release_remaining_s: status.release_remaining_s,
            head_from_neck,
            local_from_head: DQuat::IDENTITY,
        };
        let shown = status.shown.left.map(|f| f.capture_t_s);
        hud.push_layers(
            compositor,
            Space::View,
            &input,
            now_s,
            |states| {
                HudLines::new(states, &input)
                    .frame_age(shown.map(|c| now_s - c), None)
                    .face(status.face.as_ref(), status.face_paused)
                    .link(&status.link)
                    .remote_controller(status.gaze_link_up)
                    .into_lines()
            },
            layers,
        )
        .map_err(|e| XrError::app("HUD", e))
    }

    /// Hands this frame's tracker reading and head to the session and
    /// takes its newest status; the control ticks run since the last frame.
    fn exchange(&mut self, info: &FrameInfo, stats: serde_json::Value) -> Result<u32, XrError> {
        let Some(session) = &self.session else {
            return Ok(0);
        };
        if std::mem::take(&mut self.runtime_held) {
            session.request(Request::Hold(false));
        }
        self.handover.put(FrameHandover {
            reading: info.gaze,
            now_s: self.timing.clock.elapsed().as_secs_f64(),
            display_time_s: info.predicted_display_time_s,
            gaze_available: info.gaze_available,
            head: self.head.relative_now(),
            head_at_sample: self.head.at_sample(info),
            stats,
        });
        self.status = session.status();
        if self.status.ended {
            let why = self.status.error.clone().unwrap_or_default();
            return Err(XrError::app_msg(format!("robot: {why}")));
        }
        let all = self.status.ticks + self.status.held_ticks;
        let ticks = all.saturating_sub(self.ticks_seen);
        self.ticks_seen = all;
        Ok(u32::try_from(ticks).unwrap_or(u32::MAX))
    }
}

/// A quad as OpenXR takes it: its eye, pose and size (metres).
type PlacedLayer = (Eye, Pose, [f64; 2]);

/// The runtime's located views as the compositor takes them.
fn compositor_views(located: &[xr::ViewInfo; 2]) -> Stereo<compositor::View> {
    Stereo::from_fn(|eye| {
        let v = &located[xr::eye_index(eye)];
        compositor::View {
            eye,
            headset_from_view: DAffine3::from_rotation_translation(
                v.headset_from_view.rotation,
                v.headset_from_view.translation_m,
            ),
            fov: compositor::Fov {
                left_rad: v.fov_rad[0],
                right_rad: v.fov_rad[1],
                up_rad: v.fov_rad[2],
                down_rad: v.fov_rad[3],
            },
            width_px: v.width_px,
            height_px: v.height_px,
        }
    })
}

impl HeadsetApp for HeadsetLoop {
    fn image_size_px(&self, eye: Eye) -> (u32, u32) {
        // The camera the eye's quad shows (a mono robot's one camera).
        let c = &self.config.cameras[self.rig.shows(eye)];
        (c.width_px, c.height_px)
    }

    fn frame(&mut self, info: &FrameInfo) -> Result<[QuadLayer<'_>; 2], XrError> {
        self.start_session()?;
        let use_openxr = info.gaze_available;
        self.log_gaze_note(use_openxr);
        self.head.update(info);
        let avatar_stamp_unix_s = self
            .avatar
            .as_ref()
            .and_then(|a| crate::avatar::hand_over(a, info));
        self.sync_lab(info);
        let (interval_s, stats) = self.frame_interval(info);
        let ticks = self.exchange(info, stats)?;

        let t_s = self.now_s();
        let shown = self.status.shown;
        let (records, poses) = self.place_quads(&shown);
        self.outputs.pending = Some(FrameRecord {
            frame: info.frame_index,
            session: info.session_index,
            t_s,
            display_time_s: info.predicted_display_time_s,
            state: info.state.name(),
            gaze_source: match use_openxr {
                true => "openxr",
                false => self.fallback_name.unwrap_or("none"),
            },
            layers: records,
            frame_interval_s: interval_s,
            late_frames: self.timing.late_frames,
            camera_age_s: shown.map(|_, s| s.as_ref().map(|s| t_s - s.capture_t_s)),
            ticks,
            head: self.head.relative_now().map(HeadRecord::of),
            gaze_sample_time_s: info.gaze.and_then(|r| r.sample_time_s),
            head_at_sample: self.head.at_sample(info).map(HeadRecord::of),
            overlays: self
                .overlays_shown
                .iter()
                .map(|s| self.overlays.name(s.index).to_owned())
                .collect(),
            local_from_view: info
                .avatar
                .as_ref()
                .and(info.local_from_view)
                .map(|p| (p.translation_m.to_array(), p.rotation.to_array())),
            avatar: info.avatar.as_ref().map(crate::avatar::AvatarRecord::of),
            avatar_stamp_unix_s,
            layers_submitted: 0,
        });
        let images = self.images(&shown)?;
        let [left, right] = [0, 1].map(|i| {
            let (eye, pose, size_m) = poses[i];
            QuadLayer {
                eye,
                headset_from_layer: pose,
                size_m,
                image: images[i],
            }
        });
        Ok([left, right])
    }

    fn gpu_ready(&mut self, gpu: &xr::gpu::XrGpu) -> Result<(), XrError> {
        // A new device after each (re)connection: the cameras are made anew on it.
        self.video = None;
        let panorama = self
            .panorama
            .get_or_insert_with(|| Arc::new(build_panorama(PANORAMA_WIDTH_PX)))
            .clone();
        let gpu = gpu.as_gpu();
        let mut compositor = Compositor::new(&gpu);
        let cameras = SimCameras::new(&mut compositor, self.rig.cameras, &panorama)
            .map_err(|e| XrError::app("simulated cameras", e))?;
        self.hud = None;
        if self.hud_enabled {
            self.hud = Some(
                HudLayers::new(
                    &mut compositor,
                    self.rig,
                    &self.config.control_params().deadzone,
                )
                .map_err(|e| XrError::app("HUD", e))?,
            );
        }
        // New swapchains or a new device: every overlay is sent anew.
        self.overlays_sent = vec![0; self.overlays.len()];
        self.overlay_layers = match self.projection {
            true => Some(
                OverlayLayers::new(&mut compositor, &self.overlays)
                    .map_err(|e| XrError::app("overlays", e))?,
            ),
            false => None,
        };
        self.video = Some(Video {
            compositor,
            images: EyeImages::new(cameras).with_mono(self.config.cameras.mono),
        });
        Ok(())
    }

    /// Draws both views: the camera quads (their images made in `frame`)
    /// as placed in their space, and the HUD.
    fn render_projection(
        &mut self,
        info: &FrameInfo,
        target: &mut dyn RenderTarget,
    ) -> Result<(), XrError> {
        let Some(located) = &info.views else {
            return Err(XrError::app_msg("no located views to draw"));
        };
        let Some(video) = &mut self.video else {
            return Err(XrError::app_msg("the cameras are not ready"));
        };
        let Some(placed) = &self.placed else {
            return Err(XrError::app_msg("no quads placed to draw"));
        };
        let views = compositor_views(located);
        let textures = video.images.textures();
        let quads = camera_layers(&self.rig, placed, &textures, self.space);
        let mut layers = vec![quads.left, quads.right];
        if let Some(hud) = &mut self.hud {
            let head_relative = self.head.relative().unwrap_or(DQuat::IDENTITY);
            let head_from_neck = self
                .space
                .head_from_neck(head_relative, self.status.newest_neck);
            let now_s = self.timing.clock.elapsed().as_secs_f64();
            Self::push_hud(
                hud,
                &video.compositor,
                &self.status,
                head_from_neck,
                now_s,
                &mut layers,
            )?;
        }
        if let Some(overlay_layers) = &mut self.overlay_layers {
            overlay_layers
                .push_layers(
                    &video.compositor,
                    &self.overlays,
                    &self.overlays_shown,
                    &mut layers,
                )
                .map_err(|e| XrError::app("overlays", e))?;
        }
        video
            .compositor
            .render(
                target,
                &compositor::Frame {
                    views: &views,
                    layers: &layers,
                    // World-locked quads are in LOCAL: seen from this frame's head.
                    headset_from_local: self.head.local_from_view().inverse(),
                },
            )
            .map_err(|e| XrError::app("compositor", e))?;
        Ok(())
    }

    fn overlay_sizes_px(&self) -> Vec<(u32, u32)> {
        (0..self.overlays.len())
            .map(|i| self.overlays.texture_px(i))
            .collect()
    }

    /// The overlays shown as quads of their own; an image is sent only
    /// when a new message changed it.
    fn overlays(&mut self, _info: &FrameInfo) -> Result<Vec<xr::OverlayQuad<'_>>, XrError> {
        let mut quads = Vec::with_capacity(self.overlays_shown.len());
        for s in &self.overlays_shown {
            let sent = &mut self.overlays_sent[s.index];
            let image = if *sent == s.seq {
                QuadImage::Keep
            } else {
                *sent = s.seq;
                let img = self.overlays.image(s.index);
                QuadImage::Image(xr::ImageRef {
                    width_px: img.width(),
                    height_px: img.height(),
                    rgba: img.as_raw(),
                })
            };
            let (headset_from_layer, size_m) = self.overlays.placement(s.index);
            quads.push(xr::OverlayQuad {
                index: s.index,
                headset_from_layer: pose_of(headset_from_layer).0,
                size_m: size_m.to_array(),
                image,
            });
        }
        Ok(quads)
    }

    fn submitted(&mut self, _info: &FrameInfo, layers_submitted: usize) {
        if let Some(mut record) = self.outputs.pending.take() {
            record.layers_submitted = layers_submitted;
            if record.frame % STATS_EVERY_FRAMES == 0 {
                let age =
                    |a: Option<f64>| a.map_or("-".to_owned(), |a| format!("{:.0} ms", a * 1e3));
                self.log(&format!(
                    "frame {}: interval {}, {} late so far, shown camera frames {} / {} old",
                    record.frame,
                    record
                        .frame_interval_s
                        .map_or("-".to_owned(), |dt| format!("{:.1} ms", dt * 1e3)),
                    record.late_frames,
                    age(record.camera_age_s.left),
                    age(record.camera_age_s.right),
                ));
            }
            let line = serde_json::to_string(&record).unwrap_or_default();
            if let Some(frame_log) = &mut self.outputs.frame_log {
                frame_log.write_line(&line);
            }
        }
    }

    fn captured(&mut self, eye: Eye, image: image::RgbaImage) {
        let Some(dir) = &self.outputs.save_quads else {
            return;
        };
        let what = if self.projection { "view" } else { "quad" };
        let path = dir.join(format!("{what}-{}.png", eye.name()));
        let save = move || match image.save(&path) {
            Ok(()) => eprintln!(
                "gazexr headset: saved what the {} quad shows: {}",
                eye.name(),
                path.display()
            ),
            Err(e) => eprintln!("gazexr headset: cannot write {}: {e}", path.display()),
        };
        match std::thread::Builder::new()
            .name("save-quad".into())
            .spawn(save)
        {
            Ok(handle) => self.outputs.saving.push(handle),
            Err(e) => self.log(&format!("cannot start a thread to save the quad: {e}")),
        }
    }

    fn gpu_released(&mut self) {
        self.hud = None;
        self.video = None;
    }

    /// The runtime is away: the session holds the robot still (and tells a
    /// remote controller there is no gaze) until frames come again.
    fn paused(&mut self) {
        self.outputs.pending = None;
        if let (Some(session), false) = (&self.session, self.runtime_held) {
            session.request(Request::Hold(true));
            self.runtime_held = true;
        }
    }
}

/// How `run_headset` goes.
#[derive(Debug, Clone)]
pub struct HeadsetOptions {
    pub exit_after_frames: Option<u64>,
    pub fallback: GazeChoice,
    /// Two quad layers, or one projection layer drawn by the compositor.
    pub layers: xr::LayerKind,
    /// Save each quad's swapchain image, read back from frame `.0` on, as
    /// `quad-left.png` / `quad-right.png` in folder `.1`.
    pub save_quads: Option<(u64, std::path::PathBuf)>,
    /// Draw the HUD (with `LayerKind::Projection`).
    pub hud: bool,
    /// Where the view's tuned values are kept (`--view-state`).
    pub view_state: Option<std::path::PathBuf>,
}

/// What goes with the controller besides the robot: where the gaze goes
/// when it runs elsewhere, and the face when it runs here.
pub struct RobotLinks {
    pub gaze_sender: Option<GazeSender>,
    pub face: Option<crate::face::FaceDriver>,
}

/// Runs the headset loop on `robot` until the session exits, the frame count
/// is reached or `stop` is requested; the robot is stopped at the end. With
/// a `gaze_sender` the controller runs elsewhere and gets each tick's gaze;
/// with a `face`, this session drives the robot's face.
pub fn run_headset<R: Robot + 'static>(
    config: &Config,
    robot: R,
    opts: HeadsetOptions,
    trace: Option<TraceSink>,
    frame_log: Option<TraceSink>,
    links: RobotLinks,
    stop: &xr::StopFlag,
) -> Result<xr::RunSummary, XrError> {
    let mut lab = crate::lab::Lab::new(config, opts.view_state.clone());
    lab.can_home = robot.can_home();
    lab.controller_remote = links.gaze_sender.is_some();
    // The rest of the avatar (DESIGN §10), published every VR frame.
    let avatar = crate::avatar::open_for_viewer(config, 1.0 / config.headset.refresh_hz);
    lab.avatar = avatar.clone();
    let live = lab.live();
    let lab = lab.shared();
    let _lab_port = crate::lab::port::open(config, &lab, "viewer");
    let feed = OverlayFeed::new(&config.overlays).shared();
    let _overlay_ports = crate::overlays::ports::open(config, &feed);
    let loop_options = HeadsetLoopOptions {
        lab: Some(live),
        overlays: Some(feed),
        fallback: opts.fallback,
        trace,
        frame_log,
        gaze_sender: links.gaze_sender,
        face: links.face,
        hud: opts.hud,
        projection: opts.layers == xr::LayerKind::Projection,
        save_quads: opts.save_quads.as_ref().map(|(_, dir)| dir.clone()),
        avatar,
    };
    let mut app = HeadsetLoop::new(config, Box::new(robot), loop_options);
    let run_opts = xr::RunOptions {
        exit_after_frames: opts.exit_after_frames,
        layers: opts.layers,
        capture_from_frame: opts.save_quads.as_ref().map(|(frame, _)| *frame),
        layer_space: config.display_space(),
        eye_trackers: eye_trackers(config.gaze.tracker),
        avatar: config.avatar.enabled,
        ..Default::default()
    };
    let result = xr::run(&mut app, &run_opts, stop);
    let finished = app.finish();
    let summary = result?;
    finished?;
    Ok(summary)
}

/// The tracker extensions to try, first the preferred (docs/design.md §3.1).
fn eye_trackers(choice: EyeTrackerChoice) -> Vec<xr::TrackerKind> {
    match choice {
        EyeTrackerChoice::Auto => xr::TrackerKind::PREFERENCE.to_vec(),
        EyeTrackerChoice::Htc => vec![xr::TrackerKind::Htc],
        EyeTrackerChoice::Fb => vec![xr::TrackerKind::Fb],
        EyeTrackerChoice::Ext => vec![xr::TrackerKind::Ext],
        EyeTrackerChoice::None => Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{DMat3, DVec3};

    #[test]
    fn frame_log_rows_put_the_translation_in_the_last_column() {
        let m =
            DAffine3::from_mat3_translation(DMat3::from_rotation_y(0.3), DVec3::new(1.0, 2.0, 3.0));
        let rows = rows_of(&m);
        assert_eq!(
            [rows[0][3], rows[1][3], rows[2][3], rows[3][3]],
            [1.0, 2.0, 3.0, 1.0]
        );
        // R^y(a) has +sin(a) in row 0, column 2.
        assert!((rows[0][2] - 0.3f64.sin()).abs() < 1e-15);
        assert!((rows[2][0] + 0.3f64.sin()).abs() < 1e-15);
    }

    #[test]
    fn layer_pose_rotation_is_the_quad_matrix() {
        let config = Config::default();
        let rig = config.rig();
        let angles = JointAngles::new(5.0, -10.0, 3.0);
        for eye in Eye::BOTH {
            let (pose, m) = layer_pose(&rig, eye, &angles);
            let from_quat = DMat3::from_quat(pose.rotation);
            assert!((from_quat - m.matrix3).abs_diff_eq(DMat3::ZERO, 1e-12));
            assert_eq!(pose.translation_m, m.translation);
        }
    }
}
