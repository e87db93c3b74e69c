//! `gazexr preview`: a desktop window in which the mouse is the operator's
//! gaze. The display (winit's main thread) composites both eye views of
//! the simulated head with the same compositor as `snapshot` into the
//! window surface, at the display's rate (Fifo); the control loop runs in
//! its own thread at `control.period_s` of wall-clock time ([`control`]).
//!
//! This module is the window edge: events, layout, HUD upload, keys. The
//! math it needs is in [`mapping`] (cursor → gaze rays) and the core.

pub mod control;
pub(crate) mod mapping;
pub mod target;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use glam::{DAffine3, DVec2};
use winit::application::ApplicationHandler;
use winit::dpi::{LogicalSize, PhysicalPosition};
use winit::event::{ElementState, MouseButton, MouseScrollDelta, WindowEvent};
use winit::event_loop::{ActiveEventLoop, ControlFlow, EventLoop};
use winit::keyboard::{Key, NamedKey};
use winit::window::{Window, WindowId};

use gazexr_sync::error_chain;

use crate::config::Config;
use crate::control::session::{Request, SessionStatus};
use crate::frontends::overlay_layers::{shown_now, OverlayLayers};
use crate::frontends::viewer::{EyeFrame, EyeImageError, EyeImages, HudLines, RateMeter};
use crate::lab::{Lab, LiveLab};
use crate::overlays::{OverlayFeed, Overlays, SharedFeed, Shown};
use gazexr_core::{Eye, HeadAngles, QuadPlacement, Stereo, StereoRig};
use gazexr_render::compositor::{
    camera_layers, headset_views, Compositor, CompositorError, Frame, QuadLayer, Space,
    TargetError, View,
};
use gazexr_render::gpu::{Gpu, GpuError};
use gazexr_render::sim_cameras::{build_panorama, SimCameras};

pub use control::RobotEnd;
use control::{new_trace_path, Operator as HandedOver, PreviewSession};
use gazexr_render::hud::{HudInput, HudLayers};
use mapping::{eye_viewports, gaze_from_cursor, LayoutMode};
use target::{ScreenshotTarget, WindowTarget};

/// The window's title (tests find the window by it).
pub(crate) const WINDOW_TITLE: &str = "gazexr preview";
/// Panorama width of the simulated world in the preview.
const PANORAMA_WIDTH_PX: u32 = 2048;

/// The key legend, shown on screen (two lines).
pub(crate) const KEYS_LINES: [&str; 4] = [
    "Space pause  R re-centre  T trace  P screenshot",
    "D layout  H HUD  wheel fixation  left button blink  Esc quit",
    "arrows or right-drag turn the head",
    "1 smile  2 open mouth  3 wide eyes  4 sad  0 neutral",
];

#[derive(Debug, Clone, Default)]
pub struct PreviewOptions {
    /// Record the trace from the start into this file.
    pub trace: Option<PathBuf>,
    /// Quit by itself after this many seconds.
    pub exit_after_s: Option<f64>,
    /// Save the last frame here before quitting.
    pub screenshot: Option<PathBuf>,
    /// Set by Ctrl-C: quit as Esc does (the robot stopped, its modes back).
    pub stop: crate::control::realtime::StopFlag,
    /// Where the view's tuned values are kept (`--view-state`).
    pub view_state: Option<PathBuf>,
}

#[derive(Debug, thiserror::Error)]
pub enum PreviewError {
    /// Its cause is in the message (in brackets), so it is not also a
    /// `source()`: the message would say it twice.
    #[error(
        "no display to open a window on ({0}); without a display use `gazexr sim` \
         (closed loop, trace, plot, --frames) or `gazexr snapshot` (eye views as PNG)"
    )]
    NoDisplay(WindowError),
    #[error(transparent)]
    OpenGpu(#[from] OpenGpuError),
    #[error(transparent)]
    Compositor(#[from] CompositorError),
    #[error(transparent)]
    Target(#[from] TargetError),
    #[error(transparent)]
    EyeImage(#[from] EyeImageError),
    #[error("{}: nothing shown yet to take", .0.display())]
    NothingShown(PathBuf),
    #[error("cannot create folder {}", .path.display())]
    CreateFolder {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write {}", .path.display())]
    WriteScreenshot {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
    #[error("the control thread was started twice")]
    StartedTwice,
    #[error("cannot start the control thread")]
    StartControl(#[source] std::io::Error),
    #[error(transparent)]
    EventLoop(winit::error::EventLoopError),
    /// The control thread's last error, as its status line said it.
    #[error("{0}")]
    Control(String),
}

/// Why no window could be opened.
#[derive(Debug, thiserror::Error)]
pub enum WindowError {
    #[error(transparent)]
    EventLoop(#[from] winit::error::EventLoopError),
    #[error(transparent)]
    Window(#[from] winit::error::OsError),
}

/// Why no GPU could draw into the window (the last backend tried).
#[derive(Debug, thiserror::Error)]
pub enum OpenGpuError {
    #[error("cannot create a window surface ({backends:?})")]
    Surface {
        backends: wgpu::Backends,
        #[source]
        source: wgpu::CreateSurfaceError,
    },
    #[error(transparent)]
    Gpu(#[from] GpuError),
    #[error("no backend tried")]
    NoBackend,
}

/// Opens the window and runs until it is closed, Esc, or `exit_after_s`,
/// driving `end`'s robot.
pub fn run(config: &Config, options: PreviewOptions, end: RobotEnd) -> Result<(), PreviewError> {
    let event_loop = EventLoop::new().map_err(|e| PreviewError::NoDisplay(e.into()))?;
    let mut lab = Lab::new(config, options.view_state.clone());
    lab.can_home = end.robot.can_home();
    lab.controller_remote = end.gaze_sender.is_some();
    let live = lab.live();
    let lab = lab.shared();
    let lab_port = crate::lab::port::open(config, &lab, "viewer");
    let feed = OverlayFeed::new(&config.overlays).shared();
    let overlay_ports = crate::overlays::ports::open(config, &feed);
    let mut app = App {
        lab: live,
        _lab_rpc: lab,
        _lab_port: lab_port,
        feed,
        _overlay_ports: overlay_ports,
        config: config.clone(),
        options,
        robot_end: Some(end),
        start: Instant::now(),
        state: None,
        session: None,
        ended_error: None,
        error: None,
        display: event_loop.owned_display_handle(),
    };
    let result = event_loop.run_app(&mut app);
    let error = app.shutdown();
    if let Some(e) = app.error.take() {
        return Err(e);
    }
    result.map_err(PreviewError::EventLoop)?;
    match error {
        Some(e) => Err(PreviewError::Control(e)),
        None => Ok(()),
    }
}

struct App {
    /// What the RPC port tunes, as the display reads it; the RPC's own
    /// state; and the port (closed with the app).
    lab: Arc<LiveLab>,
    _lab_rpc: crate::lab::SharedLab,
    _lab_port: Option<crate::lab::port::LabPort>,
    /// The labels' and image overlays' newest messages, and their ports.
    feed: SharedFeed,
    _overlay_ports: Option<crate::overlays::ports::OverlayPorts>,
    config: Config,
    options: PreviewOptions,
    /// Moves into the control session when it starts.
    robot_end: Option<RobotEnd>,
    start: Instant,
    state: Option<Running>,
    session: Option<PreviewSession>,
    /// The session's last error, once it ended.
    ended_error: Option<String>,
    error: Option<PreviewError>,
    display: winit::event_loop::OwnedDisplayHandle,
}

/// What the operator set with the mouse and keys.
struct Operator {
    mode: LayoutMode,
    cursor: Option<DVec2>,
    /// Buttons other than the right one held: a blink.
    buttons_down: u32,
    /// The right button held: the cursor where the drag began and the head then.
    dragging: Option<(DVec2, HeadAngles)>,
    /// The simulated operator head, relative to the reference (DESIGN §8).
    head: HeadAngles,
    fixation_m: f64,
    show_hud: bool,
    paused: bool,
    /// The face's expression from the number keys (DESIGN §9).
    expression: Option<gazexr_core::Signal>,
}

/// How far one arrow key press turns the simulated head.
const HEAD_STEP_DEG: f64 = 5.0;
/// How far a right-button drag turns it per window pixel.
const HEAD_DRAG_DEG_PER_PX: f64 = 0.1;

impl Operator {
    /// A mouse button: the right one drags the head, any other held is a blink.
    fn button(&mut self, state: ElementState, button: MouseButton) {
        match (button, state) {
            (MouseButton::Right, ElementState::Pressed) => {
                self.dragging = self.cursor.map(|c| (c, self.head));
            }
            (MouseButton::Right, ElementState::Released) => self.dragging = None,
            (_, ElementState::Pressed) => self.buttons_down += 1,
            (_, ElementState::Released) => {
                self.buttons_down = self.buttons_down.saturating_sub(1);
            }
        }
    }

    /// The head turned by `yaw_deg` (+ = left) and `pitch_deg` (+ = up)
    /// from `from`, within what a neck is asked to follow (±90°, ±60°).
    fn turned(from: HeadAngles, yaw_deg: f64, pitch_deg: f64) -> HeadAngles {
        HeadAngles {
            yaw_deg: (from.yaw_deg + yaw_deg).clamp(-90.0, 90.0),
            pitch_deg: (from.pitch_deg + pitch_deg).clamp(-60.0, 60.0),
            roll_deg: from.roll_deg,
        }
    }
}

/// Screenshots asked for with P.
#[derive(Default)]
struct Screenshots {
    taken: u32,
    /// A screenshot asked for, taken after the next frame.
    pending: Option<PathBuf>,
}

/// Everything the display thread owns once the window is open.
struct Running {
    window: Arc<Window>,
    gpu: Gpu,
    target: WindowTarget,
    compositor: Compositor,
    images: EyeImages,
    views: Stereo<View>,
    rig: StereoRig,
    space: Space,
    hud: HudLayers,
    overlays: Overlays,
    overlay_layers: OverlayLayers,
    /// The overlays this frame shows (switched on, fresh).
    overlays_shown: Vec<Shown>,
    layers: Vec<QuadLayer>,
    /// Where the local frame was for the last frame's layers (the head).
    headset_from_local: DAffine3,
    operator: Operator,
    frames: u64,
    /// Frames per second, smoothed over about the last ten frames.
    display_rate: RateMeter,
    shots: Screenshots,
    lab: Arc<LiveLab>,
    /// The lab's generation the rig and HUD were last tuned to.
    lab_seen: u64,
    /// The session's status as this frame took it.
    status: SessionStatus,
}

/// How much each new frame period moves the display rate's mean.
const DISPLAY_RATE_WEIGHT: f64 = 0.1;

impl Drop for App {
    // Also on a panic of the display thread: the control thread stops the robot.
    fn drop(&mut self) {
        self.shutdown();
    }
}

impl App {
    /// Ends the session (the robot stopped, the trace closed); its last
    /// error, in words, if it had one.
    fn shutdown(&mut self) -> Option<String> {
        if let Some(session) = self.session.take() {
            let end = session.session.stop();
            if let Err(e) = &end.stopped {
                log::warn!("stopping the robot: {e}");
            }
            self.ended_error = match end.trace {
                Some(Err(e)) => Some(error_chain(&e)),
                _ => end.status.error,
            };
        }
        self.ended_error.clone()
    }

    fn fail(&mut self, event_loop: &ActiveEventLoop, error: PreviewError) {
        if self.error.is_none() {
            self.error = Some(error);
        }
        event_loop.exit();
    }

    /// The window (sized to the headset's views, at most 1600 × 900), its
    /// GPU, and what draws into it.
    fn open(&mut self, event_loop: &ActiveEventLoop) -> Result<Running, PreviewError> {
        let h = &self.config.headset;
        let scale = (1600.0 / (2.0 * h.width_px as f64))
            .min(900.0 / h.height_px as f64)
            .min(1.0);
        let attrs = Window::default_attributes()
            .with_title(WINDOW_TITLE)
            .with_inner_size(LogicalSize::new(
                2.0 * h.width_px as f64 * scale,
                h.height_px as f64 * scale,
            ));
        let window = Arc::new(
            event_loop
                .create_window(attrs)
                .map_err(|e| PreviewError::NoDisplay(e.into()))?,
        );
        let (gpu, surface) = open_gpu(&window, &self.display)?;
        if gpu.is_software() {
            eprintln!(
                "preview: no hardware GPU adapter for this display; using the software one: {}",
                gpu.describe()
            );
        } else {
            eprintln!("preview: GPU {}", gpu.describe());
        }
        Running::new(
            window,
            gpu,
            surface,
            &self.config,
            self.lab.clone(),
            self.feed.clone(),
        )
    }

    fn start_control(&mut self) -> Result<(), PreviewError> {
        let end = self.robot_end.take().ok_or(PreviewError::StartedTwice)?;
        let session = PreviewSession::start(
            &self.config,
            self.start,
            self.options.trace.clone(),
            end,
            self.lab.clone(),
        )
        .map_err(PreviewError::StartControl)?;
        self.session = Some(session);
        self.update_gaze();
        Ok(())
    }

    /// Asks the session for `request`.
    fn request(&self, request: Request) {
        if let Some(s) = &self.session {
            s.session.request(request);
        }
    }

    /// Hands the cursor's gaze (or none) and the head to the session.
    fn update_gaze(&mut self) {
        let (Some(run), Some(session)) = (&self.state, &self.session) else {
            return;
        };
        let op = &run.operator;
        let gaze = match (op.cursor, op.buttons_down) {
            (Some(c), 0) => gaze_from_cursor(c, &run.target_eyes(), &run.views, op.fixation_m),
            _ => None,
        };
        session.hand_over(HandedOver {
            gaze,
            head: op.head,
            blinking: op.buttons_down > 0,
            expression: op.expression,
        });
    }
}

/// Tries the native APIs first, then GL, as `Gpu::new_async` does, with a
/// surface on `window` that the adapter must be able to present to.
fn open_gpu(
    window: &Arc<Window>,
    display: &winit::event_loop::OwnedDisplayHandle,
) -> Result<(Gpu, wgpu::Surface<'static>), OpenGpuError> {
    use wgpu::Backends;
    let tiers = match Backends::from_env() {
        Some(chosen) => vec![chosen],
        None => vec![Backends::PRIMARY, Backends::all() - Backends::PRIMARY],
    };
    let mut last = OpenGpuError::NoBackend;
    for backends in tiers {
        let mut desc =
            wgpu::InstanceDescriptor::new_with_display_handle(Box::new(display.clone())).with_env();
        desc.backends = backends;
        let instance = wgpu::Instance::new(desc);
        let surface = match instance.create_surface(window.clone()) {
            Ok(s) => s,
            Err(source) => {
                last = OpenGpuError::Surface { backends, source };
                continue;
            }
        };
        match pollster::block_on(Gpu::with_instance(instance, backends, Some(&surface))) {
            Ok(gpu) => return Ok((gpu, surface)),
            Err(e) => last = e.into(),
        }
    }
    Err(last)
}

impl Running {
    /// What draws into the window: its surface, the compositor, the
    /// simulated cameras and the HUD; side by side, the HUD on.
    fn new(
        window: Arc<Window>,
        gpu: Gpu,
        surface: wgpu::Surface<'static>,
        config: &Config,
        lab: Arc<LiveLab>,
        feed: SharedFeed,
    ) -> Result<Self, PreviewError> {
        let size = window.inner_size();
        let mut target = WindowTarget::new(&gpu, surface, size.width, size.height)?;
        let mut compositor = Compositor::new(&gpu);
        let rig = config.rig();
        let panorama = build_panorama(PANORAMA_WIDTH_PX);
        let cameras = SimCameras::new(&mut compositor, rig.cameras, &panorama)?;
        let views = headset_views(&config.headset.optics());
        let hud = HudLayers::new(&mut compositor, rig, &config.control_params().deadzone)?;
        let overlays = Overlays::new(config, feed);
        let overlay_layers = OverlayLayers::new(&mut compositor, &overlays)?;
        let mode = LayoutMode::SideBySide;
        let h = &config.headset;
        target.set_eyes(eye_viewports(
            size.width,
            size.height,
            mode,
            h.width_px,
            h.height_px,
        ));
        Ok(Running {
            window,
            gpu,
            target,
            compositor,
            images: EyeImages::new(cameras).with_mono(config.cameras.mono),
            views,
            rig,
            space: config.display_space(),
            hud,
            overlays,
            overlay_layers,
            overlays_shown: Vec::new(),
            layers: Vec::new(),
            headset_from_local: DAffine3::IDENTITY,
            operator: Operator {
                mode,
                cursor: None,
                buttons_down: 0,
                dragging: None,
                head: HeadAngles::default(),
                fixation_m: config.display.quad_depth_m.abs(),
                show_hud: true,
                paused: false,
                expression: None,
            },
            frames: 0,
            display_rate: RateMeter::new(DISPLAY_RATE_WEIGHT),
            shots: Screenshots::default(),
            lab,
            lab_seen: 0,
            status: SessionStatus::default(),
        })
    }

    /// Takes in what the lab changed over RPC for the display (the rig and
    /// HUD, the overlays switched on); the controller's share and the
    /// requests are the session's.
    fn sync_lab(&mut self) {
        let view = self.lab.view();
        if let Some(t) = view.tuning.filter(|t| t.generation != self.lab_seen) {
            self.rig = t.rig;
            self.hud.retune(t.rig, &t.deadzone);
            self.lab_seen = t.generation;
        }
        self.overlays_shown = shown_now(&mut self.overlays, &view);
    }

    fn target_eyes(&self) -> Vec<(Eye, gazexr_render::compositor::ViewportPx)> {
        let (w, h) = self.target.size();
        let hs = (self.views.left.width_px, self.views.left.height_px);
        eye_viewports(w, h, self.operator.mode, hs.0, hs.1)
    }

    fn relayout(&mut self) {
        let eyes = self.target_eyes();
        self.target.set_eyes(eyes);
    }

    /// Takes a screenshot still waiting for its frame (P pressed, no frame
    /// drawn since) before a key changes what is shown: one frame is drawn
    /// now, so the shot shows the keys pressed before P and none after it.
    fn flush_screenshot(&mut self, session: Option<&PreviewSession>, start: Instant) {
        let Some(path) = self.shots.pending.take() else {
            return;
        };
        let result = match self.frame(session, start) {
            Ok(true) => self.screenshot(&path),
            Ok(false) => Err(PreviewError::NothingShown(path)),
            Err(e) => Err(e),
        };
        if let Err(e) = result {
            eprintln!("preview: {}", error_chain(&e));
        }
    }

    /// Renders one frame into the window; `false` when nothing was drawn.
    fn frame(
        &mut self,
        session: Option<&PreviewSession>,
        start: Instant,
    ) -> Result<bool, PreviewError> {
        let Some(session) = session else {
            return Ok(false);
        };
        self.status = session.session.status();
        self.sync_lab();
        let (Some(left), Some(right)) = (self.status.shown.left, self.status.shown.right) else {
            return Ok(false);
        };
        self.update_images()?;
        let now_s = start.elapsed().as_secs_f64();
        let pose = Stereo::new(left.pose.to_eye_angles(), right.pose.to_eye_angles());
        let neck = Stereo::new(left.neck_pose, right.neck_pose);
        // Posed against the head as the display has it now (DESIGN §8), by
        // the one rule the headset and the headless figures use.
        let local_from_head = self.operator.head.rotation();
        let placed =
            QuadPlacement::new(self.rig, self.space).place_both(&pose, &neck, local_from_head);
        let quads = camera_layers(&self.rig, &placed, &self.images.textures(), self.space);
        self.layers.clear();
        self.layers.extend([quads.left, quads.right]);
        if self.operator.show_hud {
            self.hud_layers(now_s, left.capture_t_s)?;
        }
        self.overlay_layers.push_layers(
            &self.compositor,
            &self.overlays,
            &self.overlays_shown,
            &mut self.layers,
        )?;
        self.headset_from_local = DAffine3::from_quat(local_from_head.inverse());
        let frame = Frame {
            views: &self.views,
            layers: &self.layers,
            headset_from_local: self.headset_from_local,
        };
        self.compositor.render(&mut self.target, &frame)?;
        self.display_rate.tick(start.elapsed().as_secs_f64());
        self.frames += 1;
        Ok(true)
    }

    /// New camera textures only when a newer frame is shown: the robot's
    /// pixels where it sends them, else the simulated cameras' view.
    fn update_images(&mut self) -> Result<(), PreviewError> {
        let status = &self.status;
        let frames = Stereo::from_fn(|eye| {
            status.shown[eye]
                .as_ref()
                .map(|s| EyeFrame::of(s, status.images[eye].as_deref(), status.warps[eye]))
        });
        self.images.update(&mut self.compositor, &frames, true)?;
        Ok(())
    }

    /// The HUD (`gazexr_render::hud`): circles and hit over each quad, the text
    /// panel below them.
    fn hud_layers(&mut self, now_s: f64, capture_t_s: f64) -> Result<(), PreviewError> {
        let status = &self.status;
        let local_from_head = self.operator.head.rotation();
        let input = HudInput {
            measured: status.measured,
            out: status.out.as_ref(),
            release_remaining_s: status.release_remaining_s,
            head_from_neck: self
                .space
                .head_from_neck(local_from_head, status.neck.unwrap_or_default()),
            local_from_head,
        };
        let (head, neck) = (self.operator.head, status.neck);
        let (display_hz, fixation_m) = (self.display_rate.hz(), self.operator.fixation_m);
        let flags = self.flags();
        self.hud.push_layers(
            &self.compositor,
            self.space,
            &input,
            now_s,
            |states| {
                HudLines::new(states, &input)
                    .rates(status.control_hz, display_hz)
                    .frame_age(Some(now_s - capture_t_s), Some(fixation_m))
                    .head(head, neck)
                    .face(status.face.as_ref(), status.face_paused)
                    .link(&status.link)
                    .flags(flags)
                    .keys(&KEYS_LINES)
                    .into_lines()
            },
            &mut self.layers,
        )?;
        Ok(())
    }

    /// The HUD's warning line: paused, recording, the session's error.
    fn flags(&self) -> String {
        let status = &self.status;
        let mut flags = String::new();
        if self.operator.paused {
            flags.push_str("PAUSED  ");
        } else if status.paused {
            flags.push_str("PAUSED (RPC)  ");
        }
        if let Some(path) = &status.recording {
            flags.push_str(&format!("REC {}  ", path.display()));
        }
        if let Some(e) = &status.error {
            flags.push_str(&format!("error: {e}"));
        }
        flags
    }

    /// Renders the last frame's layers again into a window-sized texture
    /// and saves it as PNG.
    fn screenshot(&mut self, path: &Path) -> Result<(), PreviewError> {
        let (w, h) = self.target.size();
        let mut shot = ScreenshotTarget::new(&self.gpu, w, h, self.target_eyes());
        let frame = Frame {
            views: &self.views,
            layers: &self.layers,
            headset_from_local: self.headset_from_local,
        };
        self.compositor.render(&mut shot, &frame)?;
        let img = shot.read()?;
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|source| PreviewError::CreateFolder {
                path: parent.to_owned(),
                source,
            })?;
        }
        img.save(path)
            .map_err(|source| PreviewError::WriteScreenshot {
                path: path.to_owned(),
                source,
            })?;
        eprintln!("preview: screenshot {}", path.display());
        Ok(())
    }
}

impl App {
    /// The window's size and the pointer: layout, cursor gaze, blinks, fixation.
    fn window_changed(&mut self, event: &WindowEvent) {
        let Some(run) = self.state.as_mut() else {
            return;
        };
        match event {
            WindowEvent::Resized(size) => {
                run.target.resize(size.width, size.height);
                run.relayout();
                run.window.request_redraw();
            }
            WindowEvent::ScaleFactorChanged { .. } => {
                let size = run.window.inner_size();
                run.target.resize(size.width, size.height);
                run.relayout();
            }
            WindowEvent::CursorMoved { position, .. } => {
                let PhysicalPosition { x, y } = *position;
                let cursor = DVec2::new(x, y);
                let op = &mut run.operator;
                op.cursor = Some(cursor);
                if let Some((from, head)) = op.dragging {
                    // Drag right: the head turns right (yaw −); drag down: it looks down.
                    let moved = (cursor - from) * HEAD_DRAG_DEG_PER_PX;
                    op.head = Operator::turned(head, -moved.x, -moved.y);
                }
                self.update_gaze();
            }
            WindowEvent::CursorLeft { .. } => {
                run.operator.cursor = None;
                self.update_gaze();
            }
            WindowEvent::MouseInput { state, button, .. } => {
                run.operator.button(*state, *button);
                self.update_gaze();
            }
            WindowEvent::MouseWheel { delta, .. } => {
                let lines = match delta {
                    MouseScrollDelta::LineDelta(_, y) => *y as f64,
                    MouseScrollDelta::PixelDelta(p) => p.y / 40.0,
                };
                let op = &mut run.operator;
                op.fixation_m = (op.fixation_m * 1.1f64.powf(lines)).clamp(0.2, 20.0);
                self.update_gaze();
            }
            _ => {}
        }
    }

    /// A key pressed (not a repeat, not synthetic).
    fn key_pressed(&mut self, event_loop: &ActiveEventLoop, key: Key<&str>) {
        let Some(run) = self.state.as_mut() else {
            return;
        };
        match key {
            Key::Named(NamedKey::Escape) => event_loop.exit(),
            Key::Named(NamedKey::Space) => {
                run.operator.paused = !run.operator.paused;
                let paused = run.operator.paused;
                self.request(Request::Hold(paused));
            }
            Key::Named(
                arrow @ (NamedKey::ArrowLeft
                | NamedKey::ArrowRight
                | NamedKey::ArrowUp
                | NamedKey::ArrowDown),
            ) => {
                let (yaw, pitch) = match arrow {
                    NamedKey::ArrowLeft => (HEAD_STEP_DEG, 0.0),
                    NamedKey::ArrowRight => (-HEAD_STEP_DEG, 0.0),
                    NamedKey::ArrowUp => (0.0, HEAD_STEP_DEG),
                    _ => (0.0, -HEAD_STEP_DEG),
                };
                run.operator.head = Operator::turned(run.operator.head, yaw, pitch);
                self.update_gaze();
            }
            Key::Character(c) => self.letter_pressed(&c.to_ascii_lowercase()),
            _ => {}
        }
    }

    /// A letter key: re-centre, trace, HUD, layout, screenshot.
    fn letter_pressed(&mut self, letter: &str) {
        let Some(run) = self.state.as_mut() else {
            return;
        };
        match letter {
            "r" => {
                // The reference is where the head is: straight ahead again.
                run.operator.head = HeadAngles::default();
                run.operator.dragging = None;
                self.update_gaze();
                self.request(Request::Recentre);
            }
            "t" => self.request(Request::ToggleTrace(new_trace_path())),
            "h" => {
                run.flush_screenshot(self.session.as_ref(), self.start);
                run.operator.show_hud = !run.operator.show_hud;
            }
            "d" => {
                run.flush_screenshot(self.session.as_ref(), self.start);
                run.operator.mode = run.operator.mode.next();
                run.relayout();
                self.update_gaze();
            }
            // The face's expressions (DESIGN §9): again, or 0, neutral.
            "1" | "2" | "3" | "4" | "0" => {
                use gazexr_core::Signal;
                let chosen = match letter {
                    "1" => Some(Signal::Smile),
                    "2" => Some(Signal::JawOpen),
                    "3" => Some(Signal::Wide),
                    "4" => Some(Signal::Sad),
                    _ => None,
                };
                run.operator.expression = if run.operator.expression == chosen {
                    None
                } else {
                    chosen
                };
                self.update_gaze();
            }
            "p" => {
                // Taken after the next frame, so that it shows the keys
                // pressed before it (H, D); an earlier P still waiting for
                // its frame is taken first.
                run.flush_screenshot(self.session.as_ref(), self.start);
                run.shots.taken += 1;
                run.shots.pending = Some(PathBuf::from(format!(
                    "gazexr-preview-{}.png",
                    run.shots.taken
                )));
            }
            _ => {}
        }
    }

    /// Draws a frame (none while minimised), then a screenshot asked for.
    fn redraw(&mut self, event_loop: &ActiveEventLoop) {
        let Some(run) = self.state.as_mut() else {
            return;
        };
        let size = run.window.inner_size();
        if size.width == 0 || size.height == 0 {
            return; // minimised: skip frames
        }
        match run.frame(self.session.as_ref(), self.start) {
            Ok(drawn) => {
                if drawn {
                    if let Some(path) = run.shots.pending.take() {
                        if let Err(e) = run.screenshot(&path) {
                            eprintln!("preview: {}", error_chain(&e));
                        }
                    }
                }
                run.window.request_redraw()
            }
            Err(e) => self.fail(event_loop, e),
        }
    }
}

impl ApplicationHandler for App {
    fn resumed(&mut self, event_loop: &ActiveEventLoop) {
        if self.state.is_some() {
            return;
        }
        match self.open(event_loop) {
            Ok(running) => {
                running.window.request_redraw();
                self.state = Some(running);
                // The clock's zero (trace times, --exit-after-s): the
                // control loop's start, once the window and GPU are ready.
                self.start = Instant::now();
                if let Err(e) = self.start_control() {
                    self.fail(event_loop, e);
                }
            }
            Err(e) => self.fail(event_loop, e),
        }
    }

    fn window_event(&mut self, event_loop: &ActiveEventLoop, _id: WindowId, event: WindowEvent) {
        if self.state.is_none() {
            return;
        }
        match event {
            WindowEvent::CloseRequested => event_loop.exit(),
            WindowEvent::KeyboardInput {
                event,
                is_synthetic,
                ..
            } if event.state == ElementState::Pressed => {
                log::debug!(
                    "key {:?} (repeat {}, synthetic {is_synthetic})",
                    event.logical_key,
                    event.repeat
                );
                // Synthetic presses are keys found held when the window
                // gains focus, not pressed for it: they must not act (a P
                // held while clicking into the window is no screenshot).
                if !(event.repeat || is_synthetic) {
                    self.key_pressed(event_loop, event.logical_key.as_ref());
                }
            }
            WindowEvent::RedrawRequested => self.redraw(event_loop),
            other => self.window_changed(&other),
        }
    }

    fn about_to_wait(&mut self, event_loop: &ActiveEventLoop) {
        // A robot failure ends the control session; the preview ends with
        // its message (the robot was stopped).
        let control_ended = self.state.as_ref().is_some_and(|r| r.status.ended);
        if self.options.stop.is_requested() || control_ended {
            event_loop.exit();
            return;
        }
        let elapsed_s = self.start.elapsed().as_secs_f64();
        if let Some(limit) = self.options.exit_after_s {
            if elapsed_s >= limit {
                if let (Some(path), Some(run)) = (self.options.screenshot.clone(), &mut self.state)
                {
                    if let Err(e) = run.screenshot(&path) {
                        self.fail(event_loop, e);
                        return;
                    }
                }
                event_loop.exit();
                return;
            }
        }
        // Frames are driven by redraw requests; wake now and then for
        // --exit-after-s (and while minimised, when no frames are drawn).
        event_loop.set_control_flow(ControlFlow::WaitUntil(
            Instant::now() + Duration::from_millis(50),
        ));
    }

    fn exiting(&mut self, _event_loop: &ActiveEventLoop) {
        // Screenshot on Esc/close too when asked for.
        if self.options.exit_after_s.is_none() {
            if let (Some(path), Some(run)) = (self.options.screenshot.clone(), &mut self.state) {
                if let Err(e) = run.screenshot(&path) {
                    self.error.get_or_insert(e);
                }
            }
        }
        self.shutdown();
    }
}
