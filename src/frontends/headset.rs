//! `gazexr headset`: the one control loop (docs/design.md §6) with the OpenXR
//! headset at its display end. Each frame the runtime asks for, the control
//! ticks due by then run (gaze → controller → robot), and the two quads are
//! posed and sized by eq. 2 from the joint angles of the frame each eye shows
//! (capture-time angles, docs/design.md §5).
//!
//! Gaze: the runtime's eye tracker where the system has one; otherwise the
//! fallback source (`scenario` or `replay`), or none (the eyes stay still).
//! The robot survives runtime losses: it is stopped while no frame comes and
//! the loop carries on when the runtime is back.
//!
//! This file joins the pieces; it holds no maths of its own (eq. 2 is the
//! core's `StereoRig`) and no OpenXR calls (those are in `xr`).

use std::sync::Arc;
use std::time::Instant;

use glam::{DAffine3, DQuat, DVec2};
use serde::Serialize;

use crate::config::{Config, EyeTrackerChoice};
use crate::control::ControlLoop;
use crate::frontends::overlay_layers::{shown_now, OverlayLayers};
use crate::frontends::snapshot::PANORAMA_WIDTH_PX;
use crate::frontends::viewer::{EyeFrame, EyeImage, EyeImageError, EyeImages, HudLines};
use crate::gaze::choice::GazeChoice;
use crate::gaze::link::{unix_now_s, GazeSender};
use crate::gaze::tracker::TrackerGaze;
use crate::gaze::{GazeSource, ShownFrame, WithHead};
use crate::lab::SharedLab;
use crate::overlays::{OverlayFeed, Overlays, SharedFeed, Shown};
use crate::robot::Robot;
use crate::trace::{TraceSink, TraceWriteError};
use gazexr_core::{Eye, JointAngles, Stereo, StereoRig, TickOutput};
use gazexr_render::compositor::layers::rows_of;
use gazexr_render::compositor::{self, Compositor, RenderTarget, TextureId};
use gazexr_render::hud::{HudInput, HudLayers};
use gazexr_render::sim_cameras::{build_panorama, SimCameras};
use gazexr_xr::{self as xr, FrameInfo, HeadsetApp, ImageRef, Pose, QuadImage, QuadLayer, XrError};

/// After a pause longer than this (a lost runtime), the control clock jumps
/// to now instead of catching up tick by tick.
pub const MAX_CATCH_UP_S: f64 = 0.25;
/// The log gets a frame-statistics line every this many frames.
pub const STATS_EVERY_FRAMES: u64 = 100;
/// A frame whose interval exceeds this many display periods counts as late.
pub const LATE_FRAME_PERIODS: f64 = 1.5;

/// One layer as the frame log records it.
#[derive(Debug, Clone, Serialize)]
pub struct LayerRecord {
    pub eye: Eye,
    /// The joint angles the quad is posed from (the shown frame's capture time).
    pub pose_deg: JointAngles,
    /// The neck the quad is posed on (pitch, roll, yaw; zero without a neck).
    pub neck_pose_deg: [f64; 3],
    /// Capture time of the shown camera frame; `None` before the first frame.
    pub capture_t_s: Option<f64>,
    /// 4×4 row-major, metres: the quad's centre in the layer's space (the
    /// headset frame for `view`, LOCAL for `local`, as submitted).
    pub headset_from_layer: [[f64; 4]; 4],
    pub size_m: [f64; 2],
}

/// One line of the frame log: one submitted frame.
#[derive(Debug, Clone, Serialize)]
pub struct FrameRecord {
    pub frame: u64,
    pub session: u32,
    /// The control clock (seconds since the run started) when the frame was made.
    pub t_s: f64,
    pub display_time_s: f64,
    pub state: &'static str,
    /// `openxr`, `scenario`, `replay` or `none`.
    pub gaze_source: &'static str,
    pub layers: Vec<LayerRecord>,
    /// Between this frame's predicted display time and the previous one's.
    pub frame_interval_s: Option<f64>,
    pub late_frames: u64,
    /// Age of each eye's shown camera frame at the control clock.
    pub camera_age_s: Stereo<Option<f64>>,
    /// Control ticks run for this frame.
    pub ticks: u32,
    /// The operator's head relative to the reference (DESIGN §8), where the
    /// runtime located it.
    pub head: Option<HeadRecord>,
    /// The labels and image overlays shown (`label-0`, `image-0`), with
    /// quad layers each submitted as a quad of its own.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub overlays: Vec<String>,
    /// The layers xrEndFrame took for this frame.
    pub layers_submitted: usize,
}

/// The head's angles in the frame log.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct HeadRecord {
    pub yaw_deg: f64,
    pub pitch_deg: f64,
    pub roll_deg: f64,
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

/// Where each tick's gaze comes from, and where it goes.
struct GazeEnds {
    fallback: Option<Box<dyn GazeSource + Send>>,
    fallback_name: &'static str,
    openxr: TrackerGaze,
    /// With the controller elsewhere (`gazexr robot`): where each tick's
    /// gaze goes. The local controller then only fills the trace.
    sender: Option<GazeSender>,
    note_logged: bool,
}

/// The control clock and the display's frame timing.
struct FrameTiming {
    /// Starts at the first frame, so a scenario's time 0 is the first thing shown.
    clock: Instant,
    started: bool,
    next_tick_s: f64,
    last_display_time_s: Option<f64>,
    late_frames: u64,
}

/// What the run writes: the trace, the frame log, the saved quad images.
struct Outputs {
    trace: Option<TraceSink>,
    frame_log: Option<TraceSink>,
    /// This frame's log line, written once the frame is submitted.
    pending: Option<FrameRecord>,
    /// Where `captured` writes the quads' images.
    save_quads: Option<std::path::PathBuf>,
}

/// How a [`HeadsetLoop`] is set up, beside its config and robot.
pub struct HeadsetLoopOptions {
    /// The gaze without an eye tracker (`Own`: none, the eyes stay still).
    pub fallback: GazeChoice,
    pub trace: Option<TraceSink>,
    pub frame_log: Option<TraceSink>,
    /// With the controller elsewhere: where each tick's gaze goes.
    pub gaze_sender: Option<GazeSender>,
    /// Draw the HUD (projection layer only: there gazexr composites).
    pub hud: bool,
    /// One projection layer instead of two quads.
    pub projection: bool,
    /// Where `captured` writes the quads' images.
    pub save_quads: Option<std::path::PathBuf>,
    /// What the RPC port tunes ([`crate::lab`]).
    pub lab: Option<SharedLab>,
    /// The labels' and image overlays' newest messages ([`crate::overlays`]).
    pub overlays: Option<SharedFeed>,
}

/// The headset's side of the loop, as the `xr` frame loop drives it.
pub struct HeadsetLoop<R: Robot> {
    config: Config,
    rig: StereoRig,
    pub control: ControlLoop<R>,
    gaze: GazeEnds,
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
    /// This frame's quads (eye, headset_from_layer, size), for the projection path.
    quads: Vec<(Eye, DAffine3, DVec2)>,
    last_out: Option<TickOutput>,
    /// The operator's head this frame, and the reference it is measured from.
    head: HeadPose,
    lab: Option<SharedLab>,
    /// The lab's generation the rig and controller were last tuned to.
    lab_seen: u64,
    /// Paused over RPC: the eyes and neck hold still.
    lab_paused: bool,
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

    /// The head relative to the reference, `wRb⁻¹·wRh`.
    fn relative(&self) -> Option<DQuat> {
        let (reference, pose) = (self.reference?, self.local_from_view?);
        gazexr_core::neck::head_relative(reference, pose.rotation)
    }
}

impl<R: Robot> HeadsetLoop<R> {
    pub fn new(config: &Config, robot: R, options: HeadsetLoopOptions) -> Self {
        // Without an eye tracker and without a --gaze fallback, the eyes stay still.
        let fallback_name = match options.fallback {
            GazeChoice::Own => "none",
            ref scripted => scripted.name(),
        };
        Self {
            config: config.clone(),
            rig: config.rig(),
            control: ControlLoop::new(config, robot),
            gaze: GazeEnds {
                fallback: options.fallback.into_source(config),
                fallback_name,
                openxr: TrackerGaze::new(&config.gaze, config.headset.ipd_m),
                sender: options.gaze_sender,
                note_logged: false,
            },
            timing: FrameTiming {
                clock: Instant::now(),
                started: false,
                next_tick_s: 0.0,
                last_display_time_s: None,
                late_frames: 0,
            },
            outputs: Outputs {
                trace: options.trace,
                frame_log: options.frame_log,
                pending: None,
                save_quads: options.save_quads,
            },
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
            quads: Vec::new(),
            last_out: None,
            head: HeadPose::default(),
            lab: options.lab,
            lab_seen: 0,
            lab_paused: false,
        }
    }

    /// Takes in what the lab changed over RPC (the rig, the controller's
    /// gain and dead zone, pause) and reports this frame's state to it.
    fn sync_lab(&mut self, info: &FrameInfo) {
        let Some(lab) = &self.lab else { return };
        let mut lab = crate::lab::lock(lab);
        let poser = &self.control.poser;
        let has_frame = Stereo::from_fn(|eye| poser.frame(eye).is_some());
        lab.report_frame(has_frame, self.last_out.as_ref());
        if let Some([l, r]) = &info.views {
            lab.report.ipd_m =
                (l.headset_from_view.translation_m - r.headset_from_view.translation_m).length();
        }
        self.lab_paused = lab.paused;
        self.overlays_shown = shown_now(&mut self.overlays, &lab);
        if let Some(t) = lab.tuning_since(self.lab_seen) {
            self.rig = t.rig;
            t.apply_to(&mut self.control.controller);
            if let Some(hud) = &mut self.hud {
                hud.retune(t.rig, &t.deadzone);
            }
            self.lab_seen = t.generation;
        }
        if std::mem::take(&mut lab.recentre) && self.control.robot.recentre() {
            self.control.controller.reset();
        }
        if std::mem::take(&mut lab.home) && self.control.robot.home() {
            self.control.controller.reset();
        }
    }

    /// Seconds on the control clock.
    pub fn now_s(&self) -> f64 {
        self.timing.clock.elapsed().as_secs_f64()
    }

    /// Stop the robot (the end of the run).
    pub fn stop_robot(&mut self) -> Result<(), crate::robot::RobotError> {
        let now = self.now_s();
        self.control.robot.stop(now)
    }

    /// Flush the trace and frame log; the first write error of either.
    pub fn finish_outputs(&mut self) -> Result<(), TraceWriteError> {
        let trace = self.outputs.trace.take().map(TraceSink::finish).transpose();
        let frame_log = self
            .outputs
            .frame_log
            .take()
            .map(TraceSink::finish)
            .transpose();
        trace.and(frame_log).map(|_| ())
    }

    fn run_ticks(&mut self, use_openxr: bool, stats: &serde_json::Value) -> Result<u32, XrError> {
        let now = self.now_s();
        if now - self.timing.next_tick_s > MAX_CATCH_UP_S {
            self.timing.next_tick_s = now;
        }
        let period_s = self.config.control.period_s;
        let mut ticks = 0;
        while self.timing.next_tick_s <= now {
            let t_s = self.timing.next_tick_s;
            if self.lab_paused {
                self.control
                    .receive(t_s)
                    .map_err(|e| XrError::app("robot", e))?;
                self.hold_still();
                ticks += 1;
                self.timing.next_tick_s += period_s;
                continue;
            }
            let gaze = &mut self.gaze;
            let runtime_head = gaze.openxr.head();
            let source: &mut dyn GazeSource = match (&mut gaze.fallback, use_openxr) {
                (_, true) => &mut gaze.openxr,
                (Some(f), false) => f.as_mut(),
                (None, false) => &mut gaze.openxr,
            };
            // A fallback that knows no head (a scenario without keyframes)
            // gets the runtime's: the operator's real head drives the neck.
            let mut with_head;
            let source: &mut dyn GazeSource = if source.knows_head() {
                source
            } else {
                with_head = WithHead {
                    gaze: source,
                    head: runtime_head,
                };
                &mut with_head
            };
            let (mut record, out) = self
                .control
                .tick(t_s, source)
                .map_err(|e| XrError::app("robot", e))?;
            self.last_out = Some(out);
            if let Some(sender) = gaze.sender.as_mut() {
                sender.send_with_head(
                    &record.gaze_sample(),
                    crate::gaze::link::HeadItem::from_pose(record.head.map(|h| h.rotation())),
                    unix_now_s(),
                );
            }
            record.extra = Some(serde_json::json!({ "headset": stats }));
            if let Some(trace) = &mut self.outputs.trace {
                trace.write(&record);
            }
            ticks += 1;
            self.timing.next_tick_s += period_s;
        }
        Ok(ticks)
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
        let poser = &self.control.poser;
        let frames = Stereo::from_fn(|eye| {
            shown[eye].as_ref().map(|s| EyeFrame {
                capture_t_s: s.capture_t_s,
                content: s.content,
                neck_content: s.neck_content,
                pixels: poser.frame(eye).and_then(|f| f.image.as_deref()),
            })
        });
        let eyes = video
            .images
            .update(&video.compositor, &frames, self.projection)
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

    /// Starts the control clock at the first frame.
    fn start_clock(&mut self) {
        if !self.timing.started {
            self.timing.clock = Instant::now();
            self.control.robot.use_clock(self.timing.clock);
            self.timing.started = true;
        }
    }

    /// Says once where the gaze comes from.
    fn log_gaze_note(&mut self, use_openxr: bool) {
        if self.gaze.note_logged {
            return;
        }
        let name = self.gaze.fallback_name;
        let note = match (use_openxr, self.gaze.fallback.is_some()) {
            (true, true) => {
                format!("gaze from the OpenXR eye tracker (the {name} fallback is not needed)")
            }
            (true, false) => "gaze from the OpenXR eye tracker".to_owned(),
            (false, true) => format!("gaze from the fallback source: {name}"),
            (false, false) => {
                "no gaze source (no eye tracker, no --gaze fallback): the eyes stay still"
                    .to_owned()
            }
        };
        self.log(&note);
        self.gaze.note_logged = true;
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

    /// Poses each quad from its shown frame's capture angles (the newest
    /// reading before the first frame); keeps them for the projection path.
    fn place_quads(
        &mut self,
        shown: &Stereo<Option<ShownFrame>>,
    ) -> (Vec<LayerRecord>, [PlacedQuad; 2]) {
        let measured = self
            .control
            .poser
            .history()
            .newest()
            .map_or(JointAngles::default(), |(_, a)| a);
        let newest_neck = self.control.poser.newest_neck();
        let local = self.config.display_space() == crate::config::LayerSpace::Local;
        // World-locked quads are posed against this frame's head, and go to
        // the runtime in LOCAL; the projection path draws them in VIEW.
        let local_from_view = self.head.local_from_view.map_or(DAffine3::IDENTITY, |p| {
            DAffine3::from_rotation_translation(p.rotation, p.translation_m)
        });
        let head_relative = self.head.relative().unwrap_or(DQuat::IDENTITY);
        let mut records = Vec::with_capacity(2);
        self.quads.clear();
        let poses = Eye::BOTH.map(|eye| {
            let angles = shown[eye].as_ref().map_or(measured, |s| s.pose);
            let neck = shown[eye].as_ref().map_or(newest_neck, |s| s.neck_pose);
            let head_from_neck = if local {
                head_relative.inverse() * neck.rotation()
            } else {
                DQuat::IDENTITY
            };
            let in_head =
                self.rig
                    .headset_from_quad_on(eye, head_from_neck, &angles.to_eye_angles());
            let submitted = if local {
                local_from_view * in_head
            } else {
                in_head
            };
            let (pose, matrix) = pose_of(submitted);
            let size = self.rig.quad_size_m(eye);
            records.push(LayerRecord {
                eye,
                pose_deg: angles,
                neck_pose_deg: neck.as_array(),
                capture_t_s: shown[eye].as_ref().map(|s| s.capture_t_s),
                headset_from_layer: rows_of(&matrix),
                size_m: size.to_array(),
            });
            self.quads.push((eye, in_head, size));
            (eye, pose, size.to_array())
        });
        (records, poses)
    }

    /// Adds the HUD's layers (projection path).
    fn push_hud(
        hud: &mut HudLayers,
        compositor: &Compositor,
        control: &ControlLoop<R>,
        view: HudView<'_>,
        layers: &mut Vec<compositor::QuadLayer>,
    ) -> Result<(), XrError> {
        let now_s = view.now_s;
        let measured = control
            .poser
            .history()
            .newest()
            .map_or(JointAngles::default(), |(_, a)| a);
        let input = HudInput {
            measured,
            out: view.last_out,
            release_remaining_s: Stereo::from_fn(|e| {
                control.controller.deadzone(e).release_remaining_s(now_s)
            }),
            // Drawn in VIEW: the controller's quads as the head sees them now.
            head_from_neck: control.poser.head_from_neck(control.poser.newest_neck()),
            local_from_head: DQuat::IDENTITY,
        };
        let shown = control.poser.frame(Eye::Left).map(|f| f.capture_t_s);
        let link = control.robot.link_status();
        hud.push_layers(
            compositor,
            compositor::Space::View,
            &input,
            now_s,
            |states| {
                HudLines::new(states, &input)
                    .frame_age(shown.map(|c| now_s - c), None)
                    .link(&link)
                    .remote_controller(view.gaze_link_up)
                    .into_lines()
            },
            layers,
        )
        .map_err(|e| XrError::app("HUD", e))
    }
}

/// A quad as OpenXR takes it: its eye, pose and size (metres).
type PlacedQuad = (Eye, Pose, [f64; 2]);

/// What the HUD shows beside the control loop's state.
struct HudView<'a> {
    now_s: f64,
    last_out: Option<&'a TickOutput>,
    /// With the controller elsewhere: whether the gaze link is up.
    gaze_link_up: Option<bool>,
}

/// The camera quads as compositor layers (projection path).
fn camera_layers(
    quads: &[(Eye, DAffine3, DVec2)],
    textures: Stereo<TextureId>,
) -> Vec<compositor::QuadLayer> {
    quads
        .iter()
        .map(|&(eye, headset_from_layer, size_m)| compositor::QuadLayer {
            name: format!("camera-{}", eye.name()),
            space: compositor::Space::View,
            headset_from_layer,
            size_m,
            eye_visibility: compositor::EyeVisibility::only(eye),
            texture: textures[eye],
        })
        .collect()
}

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

impl<R: Robot> HeadsetApp for HeadsetLoop<R> {
    fn image_size_px(&self, eye: Eye) -> (u32, u32) {
        // The camera the eye's quad shows (a mono robot's one camera).
        let c = &self.config.cameras[self.rig.shows(eye)];
        (c.width_px, c.height_px)
    }

    fn frame(&mut self, info: &FrameInfo) -> Result<[QuadLayer<'_>; 2], XrError> {
        self.start_clock();
        let use_openxr = info.gaze_available;
        self.log_gaze_note(use_openxr);
        let now_s = self.now_s();
        self.head.update(info);
        self.sync_lab(info);
        self.gaze
            .openxr
            .set_reading(info.gaze, now_s, info.predicted_display_time_s);
        self.gaze.openxr.set_head(self.head.relative_now());
        let (interval_s, stats) = self.frame_interval(info);
        let ticks = self.run_ticks(use_openxr, &stats)?;

        let t_s = self.now_s();
        let shown = self.control.poser.shown();
        let (records, poses) = self.place_quads(&shown);
        self.outputs.pending = Some(FrameRecord {
            frame: info.frame_index,
            session: info.session_index,
            t_s,
            display_time_s: info.predicted_display_time_s,
            state: info.state.name(),
            gaze_source: if use_openxr {
                "openxr"
            } else {
                self.gaze.fallback_name
            },
            layers: records,
            frame_interval_s: interval_s,
            late_frames: self.timing.late_frames,
            camera_age_s: shown.map(|_, s| s.as_ref().map(|s| t_s - s.capture_t_s)),
            ticks,
            head: self.head.relative_now().map(|q| {
                let h = gazexr_core::HeadAngles::from_rotation(q);
                HeadRecord {
                    yaw_deg: h.yaw_deg,
                    pitch_deg: h.pitch_deg,
                    roll_deg: h.roll_deg,
                }
            }),
            overlays: self
                .overlays_shown
                .iter()
                .map(|s| self.overlays.name(s.index).to_owned())
                .collect(),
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
    /// and the HUD.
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
        let views = compositor_views(located);
        let mut layers = camera_layers(&self.quads, video.images.textures());
        if let Some(hud) = &mut self.hud {
            let view = HudView {
                now_s: self.timing.clock.elapsed().as_secs_f64(),
                last_out: self.last_out.as_ref(),
                gaze_link_up: self.gaze.sender.as_ref().map(|g| g.is_connected()),
            };
            Self::push_hud(hud, &video.compositor, &self.control, view, &mut layers)?;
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
                    headset_from_local: DAffine3::IDENTITY,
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
        match image.save(&path) {
            Ok(()) => self.log(&format!(
                "saved what the {} quad shows: {}",
                eye.name(),
                path.display()
            )),
            Err(e) => self.log(&format!("cannot write {}: {e}", path.display())),
        }
    }

    fn gpu_released(&mut self) {
        self.hud = None;
        self.video = None;
    }

    fn paused(&mut self) {
        self.outputs.pending = None;
        self.hold_still();
        let outputs = &mut self.outputs;
        for sink in [&mut outputs.trace, &mut outputs.frame_log]
            .into_iter()
            .flatten()
        {
            sink.flush();
        }
    }
}

impl<R: Robot> HeadsetLoop<R> {
    /// Eyes and neck told to stay still, and a remote controller told
    /// there is no gaze and no head.
    fn hold_still(&mut self) {
        if let Some(sender) = self.gaze.sender.as_mut() {
            // No gaze and no head: the remote controller holds eyes and neck.
            sender.send_with_head(
                &Stereo::new(None, None),
                crate::gaze::link::HeadItem::Unknown,
                unix_now_s(),
            );
        }
        let now = self.now_s();
        // Best effort: a robot that cannot take the stop says so on the next tick.
        let _ = self.control.robot.hold_still(now);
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

/// Runs the headset loop on `robot` until the session exits, the frame count
/// is reached or `stop` is requested; the robot is stopped at the end. With
/// a `gaze_sender` the controller runs elsewhere and gets each tick's gaze.
pub fn run_headset<R: Robot>(
    config: &Config,
    robot: R,
    opts: HeadsetOptions,
    trace: Option<TraceSink>,
    frame_log: Option<TraceSink>,
    gaze_sender: Option<GazeSender>,
    stop: &xr::StopFlag,
) -> Result<xr::RunSummary, XrError> {
    let mut lab = crate::lab::Lab::new(config, opts.view_state.clone());
    lab.can_home = robot.can_home();
    lab.controller_remote = gaze_sender.is_some();
    let lab = lab.shared();
    let _lab_port = crate::lab::port::open(config, &lab, "viewer");
    let feed = OverlayFeed::new(&config.overlays).shared();
    let _overlay_ports = crate::overlays::ports::open(config, &feed);
    let loop_options = HeadsetLoopOptions {
        lab: Some(lab),
        overlays: Some(feed),
        fallback: opts.fallback,
        trace,
        frame_log,
        gaze_sender,
        hud: opts.hud,
        projection: opts.layers == xr::LayerKind::Projection,
        save_quads: opts.save_quads.as_ref().map(|(_, dir)| dir.clone()),
    };
    let mut app = HeadsetLoop::new(config, robot, loop_options);
    let run_opts = xr::RunOptions {
        exit_after_frames: opts.exit_after_frames,
        layers: opts.layers,
        capture_from_frame: opts.save_quads.as_ref().map(|(frame, _)| *frame),
        layer_space: match config.display_space() {
            crate::config::LayerSpace::View => xr::LayerSpace::View,
            crate::config::LayerSpace::Local => xr::LayerSpace::Local,
        },
        eye_trackers: eye_trackers(config.gaze.tracker),
        ..Default::default()
    };
    let result = xr::run(&mut app, &run_opts, stop);
    let stopped = app.stop_robot();
    let written = app.finish_outputs();
    let summary = result?;
    stopped.map_err(|e| XrError::app("cannot stop the robot", e))?;
    // The sink's error names the file and why: "cannot write F: why".
    written.map_err(|e| XrError::app_msg(gazexr_sync::error_chain(&e)))?;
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
