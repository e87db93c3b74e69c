//! The OpenXR connection and its frame loop: instance, system, GPU, session,
//! spaces, swapchains and gaze, created together and torn down together;
//! every session state handled; a lost runtime retried with back-off.
//!
//! Must not know what the quads show: that comes from the [`HeadsetApp`].

use std::time::Duration;

use openxr as xr;

use super::avatar::{AvatarInputs, AvatarReading};
use super::gaze::{system_trackers, EnabledTrackers, EyeTracker, GazeReading, TrackerKind};
use super::gpu::XrGpu;
use super::projection::ProjectionTarget;
use super::swapchain::QuadSwapchain;
pub use gazexr_sync::StopFlag;

use gazexr_core::Stereo;

use super::{Eye, FrameInfo, HeadsetApp, Pose, SessionState, ViewInfo, XrError};

const VIEW_TYPE: xr::ViewConfigurationType = xr::ViewConfigurationType::PRIMARY_STEREO;

/// How the run goes.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Ask the runtime to end the session after this many frames with layers.
    pub exit_after_frames: Option<u64>,
    /// First wait before retrying a lost or missing runtime; doubles up to `retry_max_s`.
    pub retry_initial_s: f64,
    pub retry_max_s: f64,
    /// The eye-tracking extensions to use, first the preferred; the first
    /// the system has a tracker behind is used. Empty: no eye tracker.
    pub eye_trackers: Vec<TrackerKind>,
    /// The space the quads are posed in: VIEW (head-locked, the default) or
    /// LOCAL (world-locked where the head was when the session started).
    pub layer_space: LayerSpace,
    /// Two quad layers, or one projection layer drawn by the app.
    pub layers: LayerKind,
    /// Read each quad's image back from its swapchain once, at the first fill
    /// from this frame on, and hand it to `HeadsetApp::captured`.
    pub capture_from_frame: Option<u64>,
    /// Read the hands' controllers each frame (DESIGN §10: `FrameInfo::avatar`).
    pub avatar: bool,
}

/// What is submitted each frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LayerKind {
    /// Two quad layers, eye visibility LEFT and RIGHT.
    #[default]
    Quads,
    /// One projection layer (VIEW space) that the app renders both views into.
    Projection,
}

/// Where the quad layers live (the one `Space` of config and compositor).
pub use gazexr_core::Space as LayerSpace;

impl Default for RunOptions {
    fn default() -> Self {
        Self {
            exit_after_frames: None,
            retry_initial_s: 0.25,
            retry_max_s: 2.0,
            eye_trackers: TrackerKind::PREFERENCE.to_vec(),
            layer_space: LayerSpace::View,
            layers: LayerKind::Quads,
            avatar: false,
            capture_from_frame: None,
        }
    }
}

/// What a run did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RunSummary {
    /// Frames submitted with both quads.
    pub frames_submitted: u64,
    /// Sessions created (a reconnect makes a new one).
    pub sessions: u32,
    /// Times the runtime was lost and a new connection was made afterwards.
    pub recoveries: u32,
    /// Whether the runtime's eye gaze was used in the last session.
    pub gaze_available: bool,
}

/// Where one filled quad goes: its eye, pose and size in metres.
type PlacedQuad = (Eye, Pose, [f64; 2]);
/// Where one filled overlay goes: its swapchain, pose and size in metres.
type PlacedOverlay = (usize, Pose, [f64; 2]);
/// One quad's image, read back from its swapchain.
type CapturedQuad = (Eye, image::RgbaImage);

enum Ended {
    /// The session exited (asked by us or by the runtime): the run is over.
    Exit,
    /// The runtime or session went away: tear down and try again.
    Lost(String),
}

/// Run the headset until the session exits, `opts.exit_after_frames` is
/// reached or `stop` is requested. A lost runtime is retried with back-off.
pub fn run(
    app: &mut dyn HeadsetApp,
    opts: &RunOptions,
    stop: &StopFlag,
) -> Result<RunSummary, XrError> {
    // SAFETY: loads the system's OpenXR loader, which follows the OpenXR spec.
    let entry = unsafe { xr::Entry::load(&()) }.map_err(XrError::Loader)?;
    let mut summary = RunSummary::default();
    let mut backoff_s = opts.retry_initial_s;
    let mut gaze_missing_logged = false;
    let mut lost_before = false;
    let mut last_error = String::new();
    loop {
        if stop.is_requested() {
            return Ok(summary);
        }
        let attempt = Connection::open(&entry, app, opts, &mut gaze_missing_logged);
        let ended = match attempt {
            Ok(mut conn) => {
                summary.sessions += 1;
                if lost_before {
                    summary.recoveries += 1;
                    app.log(&format!(
                        "runtime back: session {} started after a loss",
                        summary.sessions
                    ));
                }
                summary.gaze_available = conn.gaze.is_some();
                backoff_s = opts.retry_initial_s;
                last_error.clear();
                let result = match app.gpu_ready(&conn.gpu) {
                    Ok(()) => conn.run(app, opts, stop, &mut summary),
                    Err(e) => Err(e),
                };
                app.paused();
                app.gpu_released();
                conn.teardown();
                match result {
                    Ok(Ended::Exit) => return Ok(summary),
                    Ok(Ended::Lost(why)) => why,
                    Err(e) if e.is_transient() => e.to_string(),
                    Err(e) => return Err(e),
                }
            }
            Err(e) if e.is_transient() => e.to_string(),
            Err(e) => return Err(e),
        };
        lost_before = lost_before || summary.sessions > 0;
        if ended != last_error {
            app.log(&format!(
                "runtime unavailable ({ended}); retrying with back-off up to {:.1} s",
                opts.retry_max_s
            ));
            last_error = ended;
        }
        sleep_unless_stopped(backoff_s, stop);
        backoff_s = (backoff_s * 2.0).min(opts.retry_max_s);
    }
}

fn sleep_unless_stopped(seconds: f64, stop: &StopFlag) {
    let until = std::time::Instant::now() + Duration::from_secs_f64(seconds.max(0.0));
    while std::time::Instant::now() < until && !stop.is_requested() {
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Everything that lives as long as one OpenXR instance. Field order is drop
/// order: swapchains and spaces before the session, the session before the
/// Vulkan device (in `gpu`), all of it before the instance.
struct Connection {
    swapchains: Vec<QuadSwapchain>,
    /// One per view, for `LayerKind::Projection`.
    projection_chains: Vec<QuadSwapchain>,
    /// One per overlay quad (`HeadsetApp::overlay_sizes_px`), quad layers only.
    overlay_chains: Vec<QuadSwapchain>,
    layers: LayerKind,
    capture_from_frame: Option<u64>,
    captured: [bool; 2],
    gaze: Option<EyeTracker>,
    /// The hands' actions (DESIGN §10), where asked for.
    avatar: Option<AvatarInputs>,
    /// The session's one action set (the gaze's and the avatar's actions),
    /// where it has any: synced once a frame.
    action_set: Option<xr::ActionSet>,
    view_space: xr::Space,
    layer_space: xr::Space,
    /// LOCAL, where the operator's head is located (DESIGN §8), when the
    /// quads' space is VIEW; with LOCAL quads their space serves ([`Self::local`]).
    local_space: Option<xr::Space>,
    /// When the runtime's re-centring of LOCAL takes effect (runtime
    /// seconds), announced since the last frame.
    recentre_at_s: Option<f64>,
    /// Frames on which the eye tracker's calls failed.
    gaze_failures: u64,
    /// Frames on which syncing or reading the actions failed.
    action_failures: u64,
    frame_stream: xr::FrameStream<xr::Vulkan>,
    frame_waiter: xr::FrameWaiter,
    session: xr::Session<xr::Vulkan>,
    gpu: XrGpu,
    blend_mode: xr::EnvironmentBlendMode,
    view_sizes_px: [(u32, u32); 2],
    instance: xr::Instance,
}

impl Connection {
    fn open(
        entry: &xr::Entry,
        app: &mut dyn HeadsetApp,
        opts: &RunOptions,
        gaze_missing_logged: &mut bool,
    ) -> Result<Self, XrError> {
        let (instance, extensions) = create_instance(entry, opts)?;
        let system = head_mounted_system(&instance, app)?;
        let trackers = system_trackers(&instance, system, extensions.trackers)?;
        let tracker_kind = opts.eye_trackers.iter().find(|k| trackers.has(**k));
        if tracker_kind.is_none() && !*gaze_missing_logged {
            log_gaze_missing(app, opts, &extensions);
            *gaze_missing_logged = true;
        }
        let view_sizes_px = view_sizes_px(&instance, system)?;
        let blend_mode = blend_mode(&instance, system)?;

        let gpu = XrGpu::new(&instance, system)?;
        app.log(&format!(
            "Vulkan device from the runtime: {}",
            gpu.adapter_name
        ));
        // SAFETY: the session info holds the runtime's own Vulkan handles for this system,
        // and `gpu` outlives the session (Connection's field order).
        let (session, frame_waiter, frame_stream) =
            unsafe { instance.create_session::<xr::Vulkan>(system, &gpu.session_info) }?;
        let (view_space, layer_space, local_space) = reference_spaces(&session, opts.layer_space)?;
        let (gaze, avatar, action_set) =
            open_actions(entry, &instance, system, &session, trackers, opts, app)?;
        let swapchains = quad_swapchains(&session, &gpu, app)?;
        let (projection_chains, overlay_chains) = match opts.layers {
            LayerKind::Projection => (
                projection_swapchains(&session, &gpu, view_sizes_px)?,
                Vec::new(),
            ),
            LayerKind::Quads => (Vec::new(), overlay_swapchains(&session, &gpu, app)?),
        };
        Ok(Self {
            swapchains,
            projection_chains,
            overlay_chains,
            layers: opts.layers,
            capture_from_frame: opts.capture_from_frame,
            captured: [false; 2],
            gaze,
            avatar,
            action_set,
            view_space,
            layer_space,
            local_space,
            recentre_at_s: None,
            gaze_failures: 0,
            action_failures: 0,
            frame_stream,
            frame_waiter,
            session,
            gpu,
            blend_mode,
            view_sizes_px,
            instance,
        })
    }

    /// Let the GPU finish with the swapchain images before they go.
    fn teardown(&mut self) {
        let _ = self.gpu.device.poll(wgpu::PollType::wait_indefinitely());
    }

    fn run(
        &mut self,
        app: &mut dyn HeadsetApp,
        opts: &RunOptions,
        stop: &StopFlag,
        summary: &mut RunSummary,
    ) -> Result<Ended, XrError> {
        let mut state = SessionState::Idle;
        let mut running = false;
        let mut exit_requested = false;
        let mut events = xr::EventDataBuffer::new();
        loop {
            if let Some(ended) = self.handle_events(app, &mut events, &mut state, &mut running)? {
                return Ok(ended);
            }
            let done = opts
                .exit_after_frames
                .is_some_and(|n| summary.frames_submitted >= n);
            if (stop.is_requested() || done) && !exit_requested {
                if running {
                    self.session.request_exit()?;
                    exit_requested = true;
                } else {
                    return Ok(Ended::Exit);
                }
            }
            if !running {
                std::thread::sleep(Duration::from_millis(10));
                continue;
            }
            self.frame(app, state, summary)?;
        }
    }

    /// Every event the runtime has queued: session states begin and end the
    /// session; a coming loss ends this connection.
    fn handle_events(
        &mut self,
        app: &mut dyn HeadsetApp,
        events: &mut xr::EventDataBuffer,
        state: &mut SessionState,
        running: &mut bool,
    ) -> Result<Option<Ended>, XrError> {
        while let Some(event) = self.instance.poll_event(events)? {
            match event {
                xr::Event::SessionStateChanged(e) => {
                    *state = SessionState::from_xr(e.state());
                    app.log(&format!("session state {}", state.name()));
                    match e.state() {
                        xr::SessionState::READY => {
                            self.session.begin(VIEW_TYPE)?;
                            *running = true;
                        }
                        xr::SessionState::STOPPING => {
                            self.session.end()?;
                            *running = false;
                            app.paused();
                        }
                        xr::SessionState::EXITING => return Ok(Some(Ended::Exit)),
                        xr::SessionState::LOSS_PENDING => {
                            return Ok(Some(Ended::Lost("session loss pending".into())))
                        }
                        _ => {}
                    }
                }
                xr::Event::InstanceLossPending(_) => {
                    return Ok(Some(Ended::Lost("instance loss pending".into())))
                }
                xr::Event::ReferenceSpaceChangePending(e)
                    if e.reference_space_type() == xr::ReferenceSpaceType::LOCAL =>
                {
                    app.log("the runtime re-centres LOCAL space");
                    self.recentre_at_s = Some(e.change_time().as_nanos() as f64 * 1e-9);
                }
                xr::Event::InteractionProfileChanged(_) => {
                    if let Some(a) = &mut self.avatar {
                        a.profile_changed();
                    }
                }
                xr::Event::ViveTrackerConnectedHTCX(_) => {
                    app.log("a Vive tracker connected");
                    if let Some(a) = &mut self.avatar {
                        a.trackers_changed();
                    }
                }
                xr::Event::EventsLost(e) => app.log(&format!(
                    "the runtime dropped {} events",
                    e.lost_event_count()
                )),
                _ => {}
            }
        }
        Ok(None)
    }

    fn frame(
        &mut self,
        app: &mut dyn HeadsetApp,
        state: SessionState,
        summary: &mut RunSummary,
    ) -> Result<(), XrError> {
        let frame_state = self.frame_waiter.wait()?;
        self.frame_stream.begin()?;
        let time = frame_state.predicted_display_time;
        if !frame_state.should_render {
            self.frame_stream.end(time, self.blend_mode, &[])?;
            return Ok(());
        }
        let (views, raw_views) = self.locate_views(time)?;
        let avatar = self.read_actions(app, state, time)?;
        let gaze = match &self.gaze {
            // In the headset's own frame (VIEW) in every layer space: the
            // head's pose comes beside it (DESIGN §8).
            Some(_) if state == SessionState::Focused => self.read_gaze(app, time, &views)?,
            _ => None,
        };
        let local_from_view = self.locate_head(time);
        let info = FrameInfo {
            frame_index: summary.frames_submitted,
            predicted_display_time_s: time.as_nanos() as f64 * 1e-9,
            display_period_s: frame_state.predicted_display_period.as_nanos() as f64 * 1e-9,
            state,
            views,
            gaze,
            gaze_available: self.gaze.is_some(),
            gaze_tracker: self.gaze.as_ref().map(EyeTracker::kind),
            session_index: summary.sessions,
            local_from_view,
            recentre_at_s: self.recentre_at_s.take(),
            avatar,
        };
        let quads = app.frame(&info)?;
        if self.layers == LayerKind::Projection {
            return self.end_projection(app, &info, time, raw_views, summary);
        }
        let (placed, captured) = self.fill_quads(&info, &quads)?;
        let overlays = self.fill_overlays(app, &info)?;
        self.end_quads(app, &info, time, &placed, &overlays, summary)?;
        for (eye, img) in captured {
            app.captured(eye, img);
        }
        Ok(())
    }

    /// One sync a frame for every action (the gaze's and the hands'), then
    /// the hands where the session is focused. A failing sync or read is no
    /// reading this frame (said now and then), not the end of the session;
    /// only a lost session or instance is.
    fn read_actions(
        &mut self,
        app: &mut dyn HeadsetApp,
        state: SessionState,
        time: xr::Time,
    ) -> Result<Option<AvatarReading>, XrError> {
        let mut failed = None;
        if let (Some(set), SessionState::Focused) = (&self.action_set, state) {
            if let Err(e) = self.session.sync_actions(&[xr::ActiveActionSet::new(set)]) {
                super::gaze::keep_lost(e.into(), &mut failed)?;
            }
        }
        let avatar = match &mut self.avatar {
            Some(a) if state == SessionState::Focused && failed.is_none() => {
                let local = self.local_space.as_ref().unwrap_or(&self.layer_space);
                match a.read(&self.instance, &self.session, local, time) {
                    Ok(reading) => Some(reading),
                    Err(e) => {
                        super::gaze::keep_lost(e, &mut failed)?;
                        None
                    }
                }
            }
            _ => None,
        };
        if let Some(e) = failed {
            self.action_failures += 1;
            if self.action_failures.is_power_of_two() {
                app.log(&format!(
                    "the actions failed {} time(s), the last: {}; no controllers those frames",
                    self.action_failures,
                    gazexr_sync::error_chain(&e)
                ));
            }
        }
        Ok(avatar)
    }

    /// Both quads' swapchains filled from the app's images (read back where
    /// a capture is due): where each quad goes, and the captured images.
    fn fill_quads(
        &mut self,
        info: &FrameInfo,
        quads: &[super::QuadLayer<'_>; 2],
    ) -> Result<(Vec<PlacedQuad>, Vec<CapturedQuad>), XrError> {
        if quads[0].eye == quads[1].eye {
            return Err(XrError::app_msg("both quads are for the same eye"));
        }
        let mut placed = Vec::with_capacity(2);
        let mut captured = Vec::new();
        for quad in quads {
            let chain = &mut self.swapchains[super::eye_index(quad.eye)];
            let i = super::eye_index(quad.eye);
            let capture = !self.captured[i]
                && self
                    .capture_from_frame
                    .is_some_and(|n| info.frame_index >= n);
            if let Some(img) = chain.fill(&self.gpu, &quad.image, capture)? {
                self.captured[i] = true;
                captured.push((quad.eye, img));
            }
            placed.push((quad.eye, quad.headset_from_layer, quad.size_m));
        }
        Ok((placed, captured))
    }

    /// The app's overlays' swapchains filled: which, where and how large.
    fn fill_overlays(
        &mut self,
        app: &mut dyn HeadsetApp,
        info: &FrameInfo,
    ) -> Result<Vec<PlacedOverlay>, XrError> {
        let overlays = app.overlays(info)?;
        let mut placed = Vec::with_capacity(overlays.len());
        let made = self.overlay_chains.len();
        for o in &overlays {
            let chain = self.overlay_chains.get_mut(o.index).ok_or_else(|| {
                XrError::app_msg(format!(
                    "overlay {} of {made} made at the session's start",
                    o.index
                ))
            })?;
            chain.fill(&self.gpu, &o.image, false)?;
            placed.push((o.index, o.headset_from_layer, o.size_m));
        }
        Ok(placed)
    }

    /// The filled quads submitted as two layers, one per eye, and the
    /// overlays over them.
    fn end_quads(
        &mut self,
        app: &mut dyn HeadsetApp,
        info: &FrameInfo,
        time: xr::Time,
        placed: &[PlacedQuad],
        overlays: &[PlacedOverlay],
        summary: &mut RunSummary,
    ) -> Result<(), XrError> {
        let size = |size_m: &[f64; 2]| xr::Extent2Df {
            width: size_m[0] as f32,
            height: size_m[1] as f32,
        };
        let overlay_layers = overlays.iter().map(|(i, pose, size_m)| {
            xr::CompositionLayerQuad::new()
                .space(&self.view_space)
                // The images carry straight (not premultiplied) alpha.
                .layer_flags(
                    xr::CompositionLayerFlags::BLEND_TEXTURE_SOURCE_ALPHA
                        | xr::CompositionLayerFlags::UNPREMULTIPLIED_ALPHA,
                )
                .eye_visibility(xr::EyeVisibility::BOTH)
                .sub_image(self.overlay_chains[*i].whole_image())
                .pose(pose.to_xr())
                .size(size(size_m))
        });
        let layers: Vec<xr::CompositionLayerQuad<'_, xr::Vulkan>> = placed
            .iter()
            .map(|(eye, pose, size_m)| {
                let chain = &self.swapchains[super::eye_index(*eye)];
                xr::CompositionLayerQuad::new()
                    .space(&self.layer_space)
                    .eye_visibility(match eye {
                        Eye::Left => xr::EyeVisibility::LEFT,
                        Eye::Right => xr::EyeVisibility::RIGHT,
                    })
                    .sub_image(chain.whole_image())
                    .pose(pose.to_xr())
                    .size(size(size_m))
            })
            .chain(overlay_layers)
            .collect();
        let refs: Vec<&xr::CompositionLayerBase<'_, xr::Vulkan>> =
            layers.iter().map(|l| &**l).collect();
        self.frame_stream.end(time, self.blend_mode, &refs)?;
        summary.frames_submitted += 1;
        app.submitted(info, refs.len());
        Ok(())
    }

    /// Both views drawn by the app into one projection layer in VIEW space.
    fn end_projection(
        &mut self,
        app: &mut dyn HeadsetApp,
        info: &FrameInfo,
        time: xr::Time,
        raw_views: Option<[xr::View; 2]>,
        summary: &mut RunSummary,
    ) -> Result<(), XrError> {
        let Some(raw_views) = raw_views else {
            // Views not located: nothing can be drawn for this frame.
            self.frame_stream.end(time, self.blend_mode, &[])?;
            return Ok(());
        };
        let capture = !self.captured[0]
            && self
                .capture_from_frame
                .is_some_and(|n| info.frame_index >= n);
        let mut target = ProjectionTarget {
            chains: &mut self.projection_chains,
            acquired: 0,
            capture: capture.then_some(&self.gpu),
            captured: Vec::new(),
        };
        app.render_projection(info, &mut target)?;
        let captured = std::mem::take(&mut target.captured);
        let views: Vec<xr::CompositionLayerProjectionView<'_, xr::Vulkan>> = raw_views
            .iter()
            .zip(&self.projection_chains)
            .map(|(view, chain)| {
                xr::CompositionLayerProjectionView::new()
                    .pose(view.pose)
                    .fov(view.fov)
                    .sub_image(chain.whole_image())
            })
            .collect();
        let layer = xr::CompositionLayerProjection::new()
            .space(&self.view_space)
            .views(&views);
        self.frame_stream.end(time, self.blend_mode, &[&layer])?;
        summary.frames_submitted += 1;
        app.submitted(info, 1);
        if !captured.is_empty() {
            self.captured = [true; 2];
        }
        for (eye, img) in captured {
            app.captured(eye, img);
        }
        Ok(())
    }

    /// The tracker's reading in the headset frame (VIEW), with the
    /// operator's eyes (the views' positions) in it.
    fn read_gaze(
        &mut self,
        app: &mut dyn HeadsetApp,
        time: xr::Time,
        views: &Option<[ViewInfo; 2]>,
    ) -> Result<Option<GazeReading>, XrError> {
        let Some(tracker) = &self.gaze else {
            return Ok(None);
        };
        let (mut reading, failed) = tracker.read(&self.session, &self.view_space, time)?;
        if let Some(e) = failed {
            self.gaze_failures += 1;
            if self.gaze_failures.is_power_of_two() {
                app.log(&format!(
                    "the eye tracker failed {} time(s), the last: {}; no sample those frames",
                    self.gaze_failures,
                    gazexr_sync::error_chain(&e)
                ));
            }
        }
        reading.runtime_now_s = super::gaze::runtime_now_s(&self.instance);
        reading.head_locked = true;
        // The head when the tracker sampled (runtimes keep a short history
        // of poses), not at the display time the frame is drawn for.
        reading.local_from_view_at_sample = reading
            .sample_time_s
            .and_then(|t| self.locate_head(xr::Time::from_nanos((t * 1e9).round() as i64)));
        reading.eye_origins_m = views
            .as_ref()
            .map(|v| Stereo::new(v[0], v[1]).map(|_, v| v.headset_from_view.translation_m));
        Ok(Some(reading))
    }

    /// LOCAL space: the quads' own when they are world-locked.
    fn local(&self) -> &xr::Space {
        self.local_space.as_ref().unwrap_or(&self.layer_space)
    }

    /// The headset (VIEW) in LOCAL at `time`, where the runtime knows its
    /// orientation (its position is zero where unknown).
    fn locate_head(&self, time: xr::Time) -> Option<Pose> {
        let located = self.view_space.locate(self.local(), time).ok()?;
        let flags = located.location_flags;
        if !flags.contains(xr::SpaceLocationFlags::ORIENTATION_VALID) {
            return None;
        }
        let mut pose = Pose::from_xr(&located.pose);
        if !flags.contains(xr::SpaceLocationFlags::POSITION_VALID) {
            pose.translation_m = glam::DVec3::ZERO;
        }
        Some(pose)
    }

    #[allow(clippy::type_complexity)]
    fn locate_views(
        &self,
        time: xr::Time,
    ) -> Result<(Option<[ViewInfo; 2]>, Option<[xr::View; 2]>), XrError> {
        let (flags, views) = self
            .session
            .locate_views(VIEW_TYPE, time, &self.view_space)?;
        let valid = xr::ViewStateFlags::ORIENTATION_VALID | xr::ViewStateFlags::POSITION_VALID;
        if !flags.contains(valid) || views.len() != 2 {
            return Ok((None, None));
        }
        let info = |i: usize| ViewInfo {
            headset_from_view: Pose::from_xr(&views[i].pose),
            fov_rad: [
                views[i].fov.angle_left.into(),
                views[i].fov.angle_right.into(),
                views[i].fov.angle_up.into(),
                views[i].fov.angle_down.into(),
            ],
            width_px: self.view_sizes_px[i].0,
            height_px: self.view_sizes_px[i].1,
        };
        Ok((Some([info(0), info(1)]), Some([views[0], views[1]])))
    }
}

/// A session's eye tracker, hands' actions and the set that holds them.
type Actions = (
    Option<EyeTracker>,
    Option<AvatarInputs>,
    Option<xr::ActionSet>,
);

/// The eye tracker and the hands' actions of `session` in its one action
/// set, attached once (DESIGN §10); the set where it holds any action. A
/// refused attach costs the actions, never the session.
fn open_actions(
    entry: &xr::Entry,
    instance: &xr::Instance,
    system: xr::SystemId,
    session: &xr::Session<xr::Vulkan>,
    trackers: super::gaze::SystemTrackers,
    opts: &RunOptions,
    app: &mut dyn HeadsetApp,
) -> Result<Actions, XrError> {
    let set = instance.create_action_set("gazexr", "gazexr", 0)?;
    let mut gaze = open_eye_tracker(entry, instance, session, &set, trackers, opts, app);
    let mut avatar = if opts.avatar {
        let mut log = |line: String| app.log(&line);
        match AvatarInputs::new(instance, &set, &mut log) {
            Ok(mut a) => {
                a.open_hand_trackers(instance, system, session, &mut log);
                Some(a)
            }
            Err(e) => {
                app.log(&format!(
                    "the controllers cannot be read ({}); the head and the eyes go on",
                    gazexr_sync::error_chain(&e)
                ));
                None
            }
        }
    } else {
        None
    };
    let ext_gaze = matches!(gaze, Some(EyeTracker::Ext(_)));
    let action_set = if ext_gaze || avatar.is_some() {
        // The quads (and the per-eye trackers) go on without them.
        let attached = session
            .attach_action_sets(&[&set])
            .map_err(XrError::from)
            .and_then(|()| {
                if let Some(EyeTracker::Ext(g)) = &mut gaze {
                    g.attached(session)?;
                }
                if let Some(a) = &mut avatar {
                    a.attached(session)?;
                }
                Ok(())
            });
        match attached {
            Ok(()) => Some(set),
            Err(e) => {
                app.log(&format!(
                    "the actions cannot be attached ({}); no eye gaze action, no controllers",
                    gazexr_sync::error_chain(&e)
                ));
                if ext_gaze {
                    gaze = None;
                }
                avatar = None;
                None
            }
        }
    } else {
        None
    };
    Ok((gaze, avatar, action_set))
}

/// The session's eye tracker, the first of `opts.eye_trackers` that the
/// system has and that can be made; the log names it.
fn open_eye_tracker(
    entry: &xr::Entry,
    instance: &xr::Instance,
    session: &xr::Session<xr::Vulkan>,
    set: &xr::ActionSet,
    trackers: super::gaze::SystemTrackers,
    opts: &RunOptions,
    app: &mut dyn HeadsetApp,
) -> Option<EyeTracker> {
    let mut log = |line: String| app.log(&line);
    let gaze = EyeTracker::new(
        entry,
        instance,
        session,
        set,
        trackers,
        &opts.eye_trackers,
        &mut log,
    );
    if let Some(tracker) = &gaze {
        app.log(&format!(
            "OpenXR eye gaze in use: {}",
            tracker.kind().extension()
        ));
    }
    gaze
}

/// The extensions the runtime offers and those we enable.
struct Extensions {
    /// The tracker extensions enabled.
    trackers: EnabledTrackers,
}

/// The OpenXR instance, with Vulkan (required) and eye gaze (if asked for
/// and offered).
fn create_instance(
    entry: &xr::Entry,
    opts: &RunOptions,
) -> Result<(xr::Instance, Extensions), XrError> {
    let available = entry.enumerate_extensions()?;
    if !available.khr_vulkan_enable2 {
        return Err(XrError::Unsupported(
            "the runtime lacks XR_KHR_vulkan_enable2".into(),
        ));
    }
    let mut wanted = xr::ExtensionSet::default();
    wanted.khr_vulkan_enable2 = true;
    let asked = |k: TrackerKind| opts.eye_trackers.contains(&k);
    // The bindings keep other extensions' names with their NUL.
    let htc_name = [gazexr_xr_htc::EXTENSION_NAME.as_bytes(), b"\0"].concat();
    let trackers = EnabledTrackers {
        htc: asked(TrackerKind::Htc) && available.other.contains(&htc_name),
        fb: asked(TrackerKind::Fb) && available.fb_eye_tracking_social,
        fb_face: asked(TrackerKind::Fb) && available.fb_face_tracking2,
        // The facial weights go with HTC's eye tracker only (its openness is the face's).
        htc_face: asked(TrackerKind::Htc)
            && available.other.contains(&htc_name)
            && available.htc_facial_tracking,
        ext: asked(TrackerKind::Ext) && available.ext_eye_gaze_interaction,
    };
    wanted.ext_eye_gaze_interaction = trackers.ext;
    // To date each gaze sample on the runtime's clock against now.
    wanted.khr_convert_timespec_time = available.khr_convert_timespec_time;
    wanted.fb_eye_tracking_social = trackers.fb;
    wanted.fb_face_tracking2 = trackers.fb_face;
    wanted.htc_facial_tracking = trackers.htc_face;
    // The rest of the avatar, where the runtime has it (DESIGN §10).
    wanted.htcx_vive_tracker_interaction = opts.avatar && available.htcx_vive_tracker_interaction;
    wanted.ext_hand_tracking = opts.avatar && available.ext_hand_tracking;
    if trackers.htc {
        wanted.other.push(htc_name);
    }
    let instance = entry.create_instance(
        &xr::ApplicationInfo {
            application_name: "gazexr",
            application_version: 1,
            engine_name: "gazexr",
            engine_version: 1,
            api_version: xr::Version::new(1, 0, 0),
        },
        &wanted,
        &[],
        &(),
    )?;
    Ok((instance, Extensions { trackers }))
}

/// The head-mounted system, with the runtime and system named in the log.
fn head_mounted_system(
    instance: &xr::Instance,
    app: &mut dyn HeadsetApp,
) -> Result<xr::SystemId, XrError> {
    let props = instance.properties()?;
    let system = instance.system(xr::FormFactor::HEAD_MOUNTED_DISPLAY)?;
    let system_props = instance.system_properties(system)?;
    app.log(&format!(
        "runtime {} {}, system {:?}",
        props.runtime_name, props.runtime_version, system_props.system_name
    ));
    Ok(system)
}

/// Says once why the runtime's eye gaze is not used.
fn log_gaze_missing(app: &mut dyn HeadsetApp, opts: &RunOptions, extensions: &Extensions) {
    let t = extensions.trackers;
    let why = if opts.eye_trackers.is_empty() {
        "not requested".to_owned()
    } else if !(t.htc || t.fb || t.ext) {
        let names: Vec<&str> = opts.eye_trackers.iter().map(|k| k.extension()).collect();
        format!("the runtime lacks {}", names.join(", "))
    } else {
        let mut said = Vec::new();
        if t.htc {
            said.push("XR_HTC_eye_tracker: supportsEyeTracking false");
        }
        if t.fb {
            said.push("XR_FB_eye_tracking_social: supportsEyeTracking false");
        }
        if t.ext {
            said.push("XR_EXT_eye_gaze_interaction: supportsEyeGazeInteraction false");
        }
        format!("the system reports no eye tracker ({})", said.join("; "))
    };
    app.log(&format!(
        "no OpenXR eye gaze: {why}; using the fallback gaze source"
    ));
}

/// The recommended image size of each stereo view.
fn view_sizes_px(
    instance: &xr::Instance,
    system: xr::SystemId,
) -> Result<[(u32, u32); 2], XrError> {
    let views = instance.enumerate_view_configuration_views(system, VIEW_TYPE)?;
    if views.len() != 2 {
        return Err(XrError::Unsupported(format!(
            "the stereo view configuration has {} views",
            views.len()
        )));
    }
    let size = |v: &xr::ViewConfigurationView| {
        (
            v.recommended_image_rect_width,
            v.recommended_image_rect_height,
        )
    };
    Ok([size(&views[0]), size(&views[1])])
}

/// OPAQUE where offered, else the runtime's first blend mode.
fn blend_mode(
    instance: &xr::Instance,
    system: xr::SystemId,
) -> Result<xr::EnvironmentBlendMode, XrError> {
    let blend_modes = instance.enumerate_environment_blend_modes(system, VIEW_TYPE)?;
    if blend_modes.contains(&xr::EnvironmentBlendMode::OPAQUE) {
        return Ok(xr::EnvironmentBlendMode::OPAQUE);
    }
    blend_modes
        .first()
        .copied()
        .ok_or_else(|| XrError::Unsupported("the runtime offers no environment blend mode".into()))
}

/// The VIEW space (for views and the projection layer), the quads' space,
/// and a LOCAL space to locate the head in where the quads' is not LOCAL.
fn reference_spaces(
    session: &xr::Session<xr::Vulkan>,
    layer_space: LayerSpace,
) -> Result<(xr::Space, xr::Space, Option<xr::Space>), XrError> {
    let create = |kind| session.create_reference_space(kind, xr::Posef::IDENTITY);
    let view_space = create(xr::ReferenceSpaceType::VIEW)?;
    let (layer_space, local_space) = match layer_space {
        LayerSpace::View => (
            create(xr::ReferenceSpaceType::VIEW)?,
            Some(create(xr::ReferenceSpaceType::LOCAL)?),
        ),
        LayerSpace::Local => (create(xr::ReferenceSpaceType::LOCAL)?, None),
    };
    Ok((view_space, layer_space, local_space))
}

/// One swapchain per eye, the size of the app's camera image.
fn quad_swapchains(
    session: &xr::Session<xr::Vulkan>,
    gpu: &XrGpu,
    app: &mut dyn HeadsetApp,
) -> Result<Vec<QuadSwapchain>, XrError> {
    let mut swapchains = Vec::new();
    for eye in Eye::BOTH {
        let (w, h) = app.image_size_px(eye);
        if w == 0 || h == 0 {
            return Err(XrError::app_msg(format!(
                "the {} camera image is {w}x{h} px",
                eye.name()
            )));
        }
        swapchains.push(QuadSwapchain::new(
            session,
            gpu,
            &format!("quad-{}", eye.name()),
            w,
            h,
        )?);
    }
    Ok(swapchains)
}

/// One swapchain per overlay quad, the size the app asks for.
fn overlay_swapchains(
    session: &xr::Session<xr::Vulkan>,
    gpu: &XrGpu,
    app: &mut dyn HeadsetApp,
) -> Result<Vec<QuadSwapchain>, XrError> {
    app.overlay_sizes_px()
        .into_iter()
        .enumerate()
        .map(|(i, (w, h))| {
            if w == 0 || h == 0 {
                return Err(XrError::app_msg(format!("overlay {i} is {w}x{h} px")));
            }
            QuadSwapchain::new(session, gpu, &format!("overlay-{i}"), w, h)
        })
        .collect()
}

/// One swapchain per view, the size the runtime recommends.
fn projection_swapchains(
    session: &xr::Session<xr::Vulkan>,
    gpu: &XrGpu,
    view_sizes_px: [(u32, u32); 2],
) -> Result<Vec<QuadSwapchain>, XrError> {
    Eye::BOTH
        .into_iter()
        .zip(view_sizes_px)
        .map(|(eye, (w, h))| {
            QuadSwapchain::new(session, gpu, &format!("view-{}", eye.name()), w, h)
        })
        .collect()
}
