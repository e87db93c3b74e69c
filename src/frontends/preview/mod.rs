//! `gazexr preview`: a desktop window in which the mouse is the operator's
//! gaze. The display (winit's main thread) composites both eye views of
//! the simulated head with the same compositor as `snapshot` into the
//! window surface, at the display's rate (Fifo); the control loop runs in
//! its own thread at `control.period_s` of wall-clock time ([`control`]).
//!
//! This module is the window edge: events, layout, HUD upload, keys. The
//! math it needs is in [`mapping`] (cursor → gaze rays) and the core.

pub mod control;
pub mod mapping;
pub mod target;

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use glam::{DAffine3, DVec2};
use winit::application::ApplicationHandler;
use winit::dpi::{LogicalSize, PhysicalPosition};
use winit::event::{ElementState, MouseScrollDelta, WindowEvent};
use winit::event_loop::{ActiveEventLoop, ControlFlow, EventLoop};
use winit::keyboard::{Key, NamedKey};
use winit::window::{Window, WindowId};

use crate::config::Config;
use gazexr_core::{Eye, Stereo, StereoRig};
use gazexr_render::compositor::{
    camera_quads, headset_views, Compositor, Frame, QuadLayer, Space, View,
};
use gazexr_render::gpu::Gpu;
use gazexr_render::sim_cameras::{build_panorama, SimCameras};

pub use control::RobotEnd;
use control::{lock, Shared};
use gazexr_render::hud::{HudInput, HudLayers};
use mapping::{eye_viewports, gaze_from_cursor, LayoutMode};
use target::{ScreenshotTarget, WindowTarget};

/// The window's title (tests find the window by it).
pub const WINDOW_TITLE: &str = "gazexr preview";
/// Panorama width of the simulated world in the preview.
const PANORAMA_WIDTH_PX: u32 = 2048;

/// The key legend, shown on screen (two lines).
pub const KEYS_LINES: [&str; 2] = [
    "Space pause  R re-centre  T trace  P screenshot",
    "D layout  H HUD  wheel fixation  button blink  Esc quit",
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
}

#[derive(Debug, thiserror::Error)]
pub enum PreviewError {
    #[error(
        "no display to open a window on ({0}); without a display use `gazexr sim` \
         (closed loop, trace, plot, --frames) or `gazexr snapshot` (eye views as PNG)"
    )]
    NoDisplay(String),
    #[error("{0}")]
    Gpu(String),
    #[error("{0}")]
    Run(String),
}

/// Opens the window and runs until it is closed, Esc, or `exit_after_s`,
/// driving `end`'s robot.
pub fn run(config: &Config, options: PreviewOptions, end: RobotEnd) -> Result<(), PreviewError> {
    let event_loop = EventLoop::new().map_err(|e| PreviewError::NoDisplay(e.to_string()))?;
    let mut app = App {
        config: config.clone(),
        options,
        robot_end: Some(end),
        shared: Arc::new(Mutex::new(Shared::default())),
        start: Instant::now(),
        state: None,
        control: None,
        error: None,
        display: event_loop.owned_display_handle(),
    };
    let result = event_loop.run_app(&mut app);
    app.shutdown();
    if let Some(e) = app.error.take() {
        return Err(e);
    }
    result.map_err(|e| PreviewError::Run(e.to_string()))?;
    let error = lock(&app.shared).status.error.clone();
    match error {
        Some(e) => Err(PreviewError::Run(e)),
        None => Ok(()),
    }
}

struct App {
    config: Config,
    options: PreviewOptions,
    /// Moves into the control thread when it starts.
    robot_end: Option<RobotEnd>,
    shared: Arc<Mutex<Shared>>,
    start: Instant,
    state: Option<Running>,
    control: Option<std::thread::JoinHandle<()>>,
    error: Option<PreviewError>,
    display: winit::event_loop::OwnedDisplayHandle,
}

/// Everything the display thread owns once the window is open.
struct Running {
    window: Arc<Window>,
    gpu: Gpu,
    target: WindowTarget,
    compositor: Compositor,
    cameras: SimCameras,
    views: Stereo<View>,
    rig: StereoRig,
    space: Space,
    hud: HudLayers,
    layers: Vec<QuadLayer>,
    mode: LayoutMode,
    cursor: Option<DVec2>,
    buttons_down: u32,
    fixation_m: f64,
    show_hud: bool,
    paused: bool,
    rendered_capture_s: Stereo<Option<f64>>,
    frames: u64,
    last_frame: Option<Instant>,
    display_hz: f64,
    mean_frame_s: f64,
    screenshots: u32,
    /// A screenshot asked for (P), taken after the next frame.
    pending_screenshot: Option<PathBuf>,
}

impl Drop for App {
    // Also on a panic of the display thread: the control thread stops the robot.
    fn drop(&mut self) {
        self.shutdown();
    }
}

impl App {
    fn shutdown(&mut self) {
        lock(&self.shared).input.quit = true;
        if let Some(handle) = self.control.take() {
            let _ = handle.join();
        }
    }

    fn fail(&mut self, event_loop: &ActiveEventLoop, error: PreviewError) {
        if self.error.is_none() {
            self.error = Some(error);
        }
        event_loop.exit();
    }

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
                .map_err(|e| PreviewError::NoDisplay(e.to_string()))?,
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
        let size = window.inner_size();
        let gerr = |e: &dyn std::fmt::Display| PreviewError::Gpu(e.to_string());
        let mut target =
            WindowTarget::new(&gpu, surface, size.width, size.height).map_err(|e| gerr(&e))?;
        let mut compositor = Compositor::new(&gpu);
        let rig = self.config.rig();
        let cameras = SimCameras::new(
            &mut compositor,
            rig.cameras,
            &build_panorama(PANORAMA_WIDTH_PX),
        )
        .map_err(|e| gerr(&e))?;
        let views = headset_views(&self.config.headset.optics());
        let hud = HudLayers::new(&mut compositor, rig, &self.config.control_params().deadzone)
            .map_err(|e| gerr(&e))?;
        let mode = LayoutMode::SideBySide;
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
            cameras,
            views,
            rig,
            space: self.config.display.space.into(),
            hud,
            layers: Vec::new(),
            mode,
            cursor: None,
            buttons_down: 0,
            fixation_m: self.config.display.quad_depth_m.abs(),
            show_hud: true,
            paused: false,
            rendered_capture_s: Stereo::new(None, None),
            frames: 0,
            last_frame: None,
            display_hz: 0.0,
            mean_frame_s: 0.0,
            screenshots: 0,
            pending_screenshot: None,
        })
    }

    fn start_control(&mut self) -> Result<(), PreviewError> {
        let (config, shared, start, trace) = (
            self.config.clone(),
            self.shared.clone(),
            self.start,
            self.options.trace.clone(),
        );
        let end = self
            .robot_end
            .take()
            .ok_or_else(|| PreviewError::Run("the control thread was started twice".into()))?;
        let handle = std::thread::Builder::new()
            .name("control".into())
            .spawn(move || control::run(config, shared, start, trace, end))
            .map_err(|e| PreviewError::Run(format!("cannot start the control thread: {e}")))?;
        self.control = Some(handle);
        Ok(())
    }

    /// Hands the cursor's gaze (or none) to the control thread.
    fn update_gaze(&mut self) {
        let Some(run) = &self.state else { return };
        let gaze = match (run.cursor, run.buttons_down) {
            (Some(c), 0) => gaze_from_cursor(c, &run.target_eyes(), &run.views, run.fixation_m),
            _ => None,
        };
        let mut s = lock(&self.shared);
        s.input.gaze = gaze;
        s.input.paused = run.paused;
    }
}

/// Tries the native APIs first, then GL, as `Gpu::new_async` does, with a
/// surface on `window` that the adapter must be able to present to.
fn open_gpu(
    window: &Arc<Window>,
    display: &winit::event_loop::OwnedDisplayHandle,
) -> Result<(Gpu, wgpu::Surface<'static>), PreviewError> {
    use wgpu::Backends;
    let tiers = match Backends::from_env() {
        Some(chosen) => vec![chosen],
        None => vec![Backends::PRIMARY, Backends::all() - Backends::PRIMARY],
    };
    let mut last = String::from("no backend tried");
    for backends in tiers {
        let mut desc =
            wgpu::InstanceDescriptor::new_with_display_handle(Box::new(display.clone())).with_env();
        desc.backends = backends;
        let instance = wgpu::Instance::new(desc);
        let surface = match instance.create_surface(window.clone()) {
            Ok(s) => s,
            Err(e) => {
                last = format!("cannot create a window surface ({backends:?}): {e}");
                continue;
            }
        };
        match pollster::block_on(Gpu::with_instance(instance, backends, Some(&surface))) {
            Ok(gpu) => return Ok((gpu, surface)),
            Err(e) => last = e.to_string(),
        }
    }
    Err(PreviewError::Gpu(last))
}

impl Running {
    fn target_eyes(&self) -> Vec<(Eye, gazexr_render::compositor::ViewportPx)> {
        let (w, h) = self.target.size();
        let hs = (self.views.left.width_px, self.views.left.height_px);
        eye_viewports(w, h, self.mode, hs.0, hs.1)
    }

    fn relayout(&mut self) {
        let eyes = self.target_eyes();
        self.target.set_eyes(eyes);
    }

    /// Takes a screenshot still waiting for its frame (P pressed, no frame
    /// drawn since) before a key changes what is shown: one frame is drawn
    /// now, so the shot shows the keys pressed before P and none after it.
    fn flush_screenshot(&mut self, shared: &Mutex<Shared>, start: Instant) {
        let Some(path) = self.pending_screenshot.take() else {
            return;
        };
        let result = match self.frame(shared, start) {
            Ok(true) => self.screenshot(&path),
            Ok(false) => Err(PreviewError::Run(format!(
                "{}: nothing shown yet to take",
                path.display()
            ))),
            Err(e) => Err(e),
        };
        if let Err(e) = result {
            eprintln!("preview: {e}");
        }
    }

    /// Renders one frame into the window; `false` when nothing was drawn.
    fn frame(&mut self, shared: &Mutex<Shared>, start: Instant) -> Result<bool, PreviewError> {
        let gerr = |e: &dyn std::fmt::Display| PreviewError::Gpu(e.to_string());
        let status = lock(shared).status.clone();
        let (Some(left), Some(right)) = (status.shown.left, status.shown.right) else {
            return Ok(false);
        };
        // New camera textures only when a newer frame is shown: the robot's
        // pixels where it sends them, else the simulated cameras' view.
        let captures = Stereo::new(Some(left.capture_t_s), Some(right.capture_t_s));
        if captures != self.rendered_capture_s {
            if status.images.left.is_none() || status.images.right.is_none() {
                let content =
                    Stereo::new(left.content.to_eye_angles(), right.content.to_eye_angles());
                self.cameras
                    .render(&self.compositor, &content)
                    .map_err(|e| gerr(&e))?;
            }
            let textures = self.cameras.textures();
            for eye in Eye::BOTH {
                if let Some(img) = &status.images[eye] {
                    self.compositor
                        .update_texture(textures[eye], img.as_raw())
                        .map_err(|e| gerr(&e))?;
                }
            }
            self.rendered_capture_s = captures;
        }
        let now_s = start.elapsed().as_secs_f64();
        let pose = Stereo::new(left.pose.to_eye_angles(), right.pose.to_eye_angles());
        let quads = camera_quads(&self.rig, &pose, &self.cameras.textures(), self.space);
        self.layers.clear();
        self.layers.extend([quads.left, quads.right]);
        if self.show_hud {
            self.hud_layers(&status, now_s, left.capture_t_s)?;
        }
        let frame = Frame {
            views: &self.views,
            layers: &self.layers,
            headset_from_local: DAffine3::IDENTITY,
        };
        self.compositor
            .render(&mut self.target, &frame)
            .map_err(|e| gerr(&e))?;
        let now = Instant::now();
        if let Some(prev) = self.last_frame {
            let dt = (now - prev).as_secs_f64();
            // Smooth the period, not its inverse (which jitter biases up).
            if dt > 0.0 {
                self.mean_frame_s = if self.mean_frame_s == 0.0 {
                    dt
                } else {
                    0.9 * self.mean_frame_s + 0.1 * dt
                };
                self.display_hz = 1.0 / self.mean_frame_s;
            }
        }
        self.last_frame = Some(now);
        self.frames += 1;
        Ok(true)
    }

    /// The HUD (`gazexr_render::hud`): circles and hit over each quad, the text
    /// panel below them.
    fn hud_layers(
        &mut self,
        status: &control::Status,
        now_s: f64,
        capture_t_s: f64,
    ) -> Result<(), PreviewError> {
        let input = HudInput {
            measured: status.measured,
            out: status.out.as_ref(),
            release_remaining_s: status.release_remaining_s,
        };
        let extra = self.text_lines(status, now_s - capture_t_s);
        self.hud
            .push_layers(
                &self.compositor,
                self.space,
                &input,
                now_s,
                |states| {
                    let mut lines = gazexr_render::hud::common_lines(states, &input);
                    lines.extend(extra);
                    lines
                },
                &mut self.layers,
            )
            .map_err(|e| PreviewError::Gpu(e.to_string()))
    }

    /// The preview's own HUD lines, below the common ones.
    fn text_lines(&self, status: &control::Status, frame_age_s: f64) -> Vec<(String, [u8; 3])> {
        let white = [235, 235, 235];
        let mut flags = String::new();
        if self.paused {
            flags.push_str("PAUSED  ");
        }
        if let Some(path) = &status.recording {
            flags.push_str(&format!("REC {}  ", path.display()));
        }
        if let Some(e) = &status.error {
            flags.push_str(&format!("error: {e}"));
        }
        vec![
            (
                format!(
                    "control {:5.1} Hz  display {:5.1} Hz",
                    status.control_hz, self.display_hz
                ),
                white,
            ),
            (
                format!(
                    "frame age {:4.0} ms  fixation {:.2} m",
                    1000.0 * frame_age_s,
                    self.fixation_m
                ),
                white,
            ),
            (status.link.chars().take(56).collect(), white),
            (flags, [255, 200, 80]),
            (KEYS_LINES[0].to_owned(), [160, 200, 255]),
            (KEYS_LINES[1].to_owned(), [160, 200, 255]),
        ]
    }

    /// Renders the last frame's layers again into a window-sized texture
    /// and saves it as PNG.
    fn screenshot(&mut self, path: &Path) -> Result<(), PreviewError> {
        let (w, h) = self.target.size();
        let mut shot = ScreenshotTarget::new(&self.gpu, w, h, self.target_eyes());
        let frame = Frame {
            views: &self.views,
            layers: &self.layers,
            headset_from_local: DAffine3::IDENTITY,
        };
        self.compositor
            .render(&mut shot, &frame)
            .map_err(|e| PreviewError::Gpu(e.to_string()))?;
        let img = shot.read().map_err(|e| PreviewError::Gpu(e.to_string()))?;
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|e| {
                PreviewError::Run(format!("cannot create folder {}: {e}", parent.display()))
            })?;
        }
        img.save(path)
            .map_err(|e| PreviewError::Run(format!("cannot write {}: {e}", path.display())))?;
        eprintln!("preview: screenshot {}", path.display());
        Ok(())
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
        let Some(run) = self.state.as_mut() else {
            return;
        };
        match event {
            WindowEvent::CloseRequested => event_loop.exit(),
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
                let PhysicalPosition { x, y } = position;
                run.cursor = Some(DVec2::new(x, y));
                self.update_gaze();
            }
            WindowEvent::CursorLeft { .. } => {
                run.cursor = None;
                self.update_gaze();
            }
            WindowEvent::MouseInput { state, .. } => {
                match state {
                    ElementState::Pressed => run.buttons_down += 1,
                    ElementState::Released => run.buttons_down = run.buttons_down.saturating_sub(1),
                }
                self.update_gaze();
            }
            WindowEvent::MouseWheel { delta, .. } => {
                let lines = match delta {
                    MouseScrollDelta::LineDelta(_, y) => y as f64,
                    MouseScrollDelta::PixelDelta(p) => p.y / 40.0,
                };
                run.fixation_m = (run.fixation_m * 1.1f64.powf(lines)).clamp(0.2, 20.0);
                self.update_gaze();
            }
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
                if event.repeat || is_synthetic {
                    return;
                }
                match event.logical_key.as_ref() {
                    Key::Named(NamedKey::Escape) => event_loop.exit(),
                    Key::Named(NamedKey::Space) => {
                        run.paused = !run.paused;
                        self.update_gaze();
                    }
                    Key::Character(c) => match c.to_ascii_lowercase().as_str() {
                        "r" => lock(&self.shared).input.recentre = true,
                        "t" => lock(&self.shared).input.toggle_trace = true,
                        "h" => {
                            run.flush_screenshot(&self.shared, self.start);
                            run.show_hud = !run.show_hud;
                        }
                        "d" => {
                            run.flush_screenshot(&self.shared, self.start);
                            run.mode = run.mode.next();
                            run.relayout();
                            self.update_gaze();
                        }
                        "p" => {
                            // Taken after the next frame, so that it shows the
                            // keys pressed before it (H, D); an earlier P still
                            // waiting for its frame is taken first.
                            run.flush_screenshot(&self.shared, self.start);
                            run.screenshots += 1;
                            run.pending_screenshot = Some(PathBuf::from(format!(
                                "gazexr-preview-{}.png",
                                run.screenshots
                            )));
                        }
                        _ => {}
                    },
                    _ => {}
                }
            }
            WindowEvent::RedrawRequested => {
                let (w, h) = (
                    run.window.inner_size().width,
                    run.window.inner_size().height,
                );
                if w == 0 || h == 0 {
                    return; // minimised: skip frames
                }
                match run.frame(&self.shared, self.start) {
                    Ok(drawn) => {
                        if drawn {
                            if let Some(path) = run.pending_screenshot.take() {
                                if let Err(e) = run.screenshot(&path) {
                                    eprintln!("preview: {e}");
                                }
                            }
                        }
                        run.window.request_redraw()
                    }
                    Err(e) => self.fail(event_loop, e),
                }
            }
            _ => {}
        }
    }

    fn about_to_wait(&mut self, event_loop: &ActiveEventLoop) {
        if self.options.stop.is_requested() {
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
