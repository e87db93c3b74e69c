//! The headset edge: an OpenXR session on Vulkan through wgpu, which shows
//! two head-locked quad layers (one per eye) filled from wgpu, reads the eye
//! gaze where the runtime has it, and survives the runtime going away.
//!
//! The runtime's loader is opened at run time (`Entry::load`), so gazexr
//! builds and runs without OpenXR installed; only `gazexr headset` needs it.
//! The Vulkan instance and device are created by the runtime
//! (`XR_KHR_vulkan_enable2`) and wgpu is built on them (see [`gpu`]).
//!
//! This module knows views, layers, swapchains and gaze rays in the headset
//! frame (and the hands' controllers, DESIGN §10); it must not know about
//! robots, the control loop or configs: what to show
//! comes from a [`HeadsetApp`] each frame.

pub mod avatar;
pub mod gaze;
pub mod gpu;
mod projection;
mod session;
mod swapchain;

use glam::{DQuat, DVec3};

pub use gaze::{FaceWeights, GazeRays, GazeReading, TrackerKind};
pub use session::{run, LayerKind, LayerSpace, RunOptions, RunSummary, StopFlag};

/// A boxed cause, kept as the `source()` of an [`XrError`].
pub(crate) type BoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// What can go wrong talking to the runtime or building the GPU on it.
///
/// Only the runtime's own results can be transient ([`XrError::is_transient`]):
/// whatever the app or the GPU set-up does wrong fails the same way again and
/// ends the run with its message.
#[derive(Debug, thiserror::Error)]
pub enum XrError {
    /// The OpenXR loader library could not be opened.
    #[error("cannot open the OpenXR loader (libopenxr_loader.so.1)")]
    Loader(#[source] openxr::EntryError),
    /// An OpenXR call failed.
    /// (The result code is a value, not a cause: it is named in the message
    /// and is no `source()`, so it prints once.)
    #[error("OpenXR call failed: {0}")]
    Xr(openxr::sys::Result),
    /// The runtime lacks something gazexr cannot do without.
    #[error("the OpenXR runtime cannot be used: {0}")]
    Unsupported(String),
    /// A Vulkan call that the runtime makes for us (instance, device) failed.
    #[error("GPU set-up on the runtime's Vulkan device failed: {call}: {result:?}")]
    Vulkan {
        call: &'static str,
        result: ash::vk::Result,
    },
    /// Building wgpu on the runtime's Vulkan objects, or using them, failed.
    #[error("GPU set-up on the runtime's Vulkan device failed: {what}")]
    Gpu {
        what: String,
        #[source]
        source: Option<BoxError>,
    },
    /// The app failed (its cameras, HUD, robot or output): never retried.
    #[error("{what}")]
    App {
        what: String,
        #[source]
        source: Option<BoxError>,
    },
}

impl From<openxr::sys::Result> for XrError {
    fn from(result: openxr::sys::Result) -> Self {
        XrError::Xr(result)
    }
}

impl XrError {
    /// A GPU failure with its cause.
    pub fn gpu(what: impl Into<String>, source: impl Into<BoxError>) -> Self {
        XrError::Gpu {
            what: what.into(),
            source: Some(source.into()),
        }
    }

    /// A GPU failure that has no underlying error.
    pub(crate) fn gpu_msg(what: impl Into<String>) -> Self {
        XrError::Gpu {
            what: what.into(),
            source: None,
        }
    }

    /// An app failure with its cause.
    pub fn app(what: impl Into<String>, source: impl Into<BoxError>) -> Self {
        XrError::App {
            what: what.into(),
            source: Some(source.into()),
        }
    }

    /// An app failure that has no underlying error.
    pub fn app_msg(what: impl Into<String>) -> Self {
        XrError::App {
            what: what.into(),
            source: None,
        }
    }

    /// Errors after which waiting and trying again may help: the runtime is
    /// not there (yet), was lost, or lost the session. Decided on the
    /// runtime's result codes alone, never on a message.
    pub(crate) fn is_transient(&self) -> bool {
        use ash::vk::Result as Vk;
        use openxr::sys::Result as R;
        match self {
            XrError::Xr(r) => matches!(
                *r,
                R::ERROR_RUNTIME_UNAVAILABLE
                    | R::ERROR_RUNTIME_FAILURE
                    // What a layer in between says when the runtime below it failed.
                    | R::ERROR_INITIALIZATION_FAILED
                    | R::ERROR_INSTANCE_LOST
                    | R::ERROR_SESSION_LOST
                    | R::ERROR_FORM_FACTOR_UNAVAILABLE
                    | R::ERROR_SESSION_NOT_RUNNING
                    | R::ERROR_SESSION_NOT_READY
            ),
            // A runtime that died mid-creation fails the Vulkan calls it forwards so.
            XrError::Vulkan { result, .. } => {
                matches!(
                    *result,
                    Vk::ERROR_INITIALIZATION_FAILED | Vk::ERROR_DEVICE_LOST
                )
            }
            XrError::Loader(_)
            | XrError::Unsupported(_)
            | XrError::Gpu { .. }
            | XrError::App { .. } => false,
        }
    }
}

/// Which eye sees a layer (the project's one `Eye`).
pub use gazexr_core::Eye;

pub fn eye_index(eye: Eye) -> usize {
    match eye {
        Eye::Left => 0,
        Eye::Right => 1,
    }
}

/// A rigid pose: `parent_from_child`, as OpenXR's `XrPosef`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub rotation: DQuat,
    pub translation_m: DVec3,
}

impl Pose {
    pub const IDENTITY: Pose = Pose {
        rotation: DQuat::IDENTITY,
        translation_m: DVec3::ZERO,
    };

    pub(crate) fn to_xr(self) -> openxr::Posef {
        let q = self.rotation.normalize();
        let p = self.translation_m;
        openxr::Posef {
            orientation: openxr::Quaternionf {
                x: q.x as f32,
                y: q.y as f32,
                z: q.z as f32,
                w: q.w as f32,
            },
            position: openxr::Vector3f {
                x: p.x as f32,
                y: p.y as f32,
                z: p.z as f32,
            },
        }
    }

    pub(crate) fn from_xr(p: &openxr::Posef) -> Pose {
        let o = p.orientation;
        Pose {
            rotation: DQuat::from_xyzw(o.x.into(), o.y.into(), o.z.into(), o.w.into()),
            translation_m: DVec3::new(
                p.position.x.into(),
                p.position.y.into(),
                p.position.z.into(),
            ),
        }
    }
}

/// A gaze ray in the headset (VIEW) frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GazeRay {
    pub origin_m: DVec3,
    /// Unit direction (the gaze pose's −z axis).
    pub direction: DVec3,
}

/// A camera image for one quad, tightly packed RGBA8 rows, sRGB.
#[derive(Debug, Clone, Copy)]
pub struct ImageRef<'a> {
    pub width_px: u32,
    pub height_px: u32,
    pub rgba: &'a [u8],
}

/// What one eye's quad shows this frame.
#[derive(Debug, Clone, Copy)]
pub enum QuadImage<'a> {
    /// Keep the swapchain content of the last frame (nothing new arrived);
    /// the first frames are cleared to black.
    Keep,
    /// Fill with one colour (linear RGBA).
    Clear([f64; 4]),
    /// Upload this image (its size must be the swapchain's).
    Image(ImageRef<'a>),
    /// Copy this texture of the same device (same size, an 8-bit RGBA or
    /// BGRA format that copies into the swapchain's, `COPY_SRC` usage).
    Texture(&'a wgpu::Texture),
}

/// One quad layer: `headset_from_layer` as OpenXR poses a quad (its centre,
/// facing +z), its size, and its content.
#[derive(Debug, Clone, Copy)]
pub struct QuadLayer<'a> {
    pub eye: Eye,
    pub headset_from_layer: Pose,
    pub size_m: [f64; 2],
    pub image: QuadImage<'a>,
}

/// A quad over the eyes' two (a label, an image overlay): head-locked
/// (VIEW space), seen by both eyes, blended by its alpha.
#[derive(Debug, Clone, Copy)]
pub struct OverlayQuad<'a> {
    /// Which of [`HeadsetApp::overlay_sizes_px`]'s swapchains it fills.
    pub index: usize,
    pub headset_from_layer: Pose,
    pub size_m: [f64; 2],
    /// [`QuadImage::Keep`] where the image did not change.
    pub image: QuadImage<'a>,
}

/// Session states as OpenXR names them, for logs and traces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SessionState {
    Idle,
    Ready,
    Synchronized,
    Visible,
    Focused,
    Stopping,
    LossPending,
    Exiting,
    Unknown,
}

impl SessionState {
    pub fn name(self) -> &'static str {
        match self {
            SessionState::Idle => "IDLE",
            SessionState::Ready => "READY",
            SessionState::Synchronized => "SYNCHRONIZED",
            SessionState::Visible => "VISIBLE",
            SessionState::Focused => "FOCUSED",
            SessionState::Stopping => "STOPPING",
            SessionState::LossPending => "LOSS_PENDING",
            SessionState::Exiting => "EXITING",
            SessionState::Unknown => "UNKNOWN",
        }
    }

    pub(crate) fn from_xr(s: openxr::SessionState) -> SessionState {
        use openxr::SessionState as S;
        match s {
            S::IDLE => SessionState::Idle,
            S::READY => SessionState::Ready,
            S::SYNCHRONIZED => SessionState::Synchronized,
            S::VISIBLE => SessionState::Visible,
            S::FOCUSED => SessionState::Focused,
            S::STOPPING => SessionState::Stopping,
            S::LOSS_PENDING => SessionState::LossPending,
            S::EXITING => SessionState::Exiting,
            _ => SessionState::Unknown,
        }
    }
}

/// One eye's view as the runtime located it in the headset frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewInfo {
    pub headset_from_view: Pose,
    /// OpenXR's signed half-angles in radians: left, right, up, down.
    pub fov_rad: [f64; 4],
    pub width_px: u32,
    pub height_px: u32,
}

/// What a frame knows before the app chooses its layers.
#[derive(Debug, Clone)]
pub struct FrameInfo {
    /// Frames submitted so far over the whole run (all sessions).
    pub frame_index: u64,
    /// The runtime's predicted display time, in seconds on its clock.
    pub predicted_display_time_s: f64,
    /// The predicted display period.
    pub display_period_s: f64,
    pub state: SessionState,
    /// Both views, where the runtime located them.
    pub views: Option<[ViewInfo; 2]>,
    /// The eye tracker's reading at the predicted display time, in the
    /// headset frame (VIEW): `None` when there is no tracker or the session is not focused.
    pub gaze: Option<GazeReading>,
    /// Whether the OpenXR gaze is available at all in this session.
    pub gaze_available: bool,
    /// Which extension the gaze comes from.
    pub gaze_tracker: Option<TrackerKind>,
    /// How many sessions were started so far (1 for the first).
    pub session_index: u32,
    /// The headset (VIEW) in LOCAL at the predicted display time: the
    /// operator's head (DESIGN §8), where the runtime located it.
    pub local_from_view: Option<Pose>,
    /// The runtime announced a re-centring of LOCAL
    /// (`XrEventDataReferenceSpaceChangePending`) since the last frame, to
    /// take effect at this time (runtime seconds): from then the head's
    /// reference is to be taken anew.
    pub recentre_at_s: Option<f64>,
    /// The hands' controllers at the predicted display time, in LOCAL
    /// (DESIGN §10), where `RunOptions::avatar` asked and the session is focused.
    pub avatar: Option<avatar::AvatarReading>,
}

/// The application side of the headset: it chooses the two quads each frame.
pub trait HeadsetApp {
    /// The camera image size of each eye (left, right): each eye's swapchain
    /// gets that size.
    fn image_size_px(&self, eye: Eye) -> (u32, u32);

    /// Called once per frame the runtime wants rendered; returns the two quads.
    fn frame(&mut self, info: &FrameInfo) -> Result<[QuadLayer<'_>; 2], XrError>;

    /// The size of each overlay quad's image: one swapchain each, made with
    /// the session (with quad layers only).
    fn overlay_sizes_px(&self) -> Vec<(u32, u32)> {
        Vec::new()
    }

    /// Called after `frame` (quad layers only): the overlays shown this
    /// frame, submitted over the eyes' quads in this order.
    fn overlays(&mut self, _info: &FrameInfo) -> Result<Vec<OverlayQuad<'_>>, XrError> {
        Ok(Vec::new())
    }

    /// Called after xrEndFrame accepted the layers returned by `frame`
    /// (and `overlays`).
    fn submitted(&mut self, _info: &FrameInfo, _layers_submitted: usize) {}

    /// The runtime was lost (or the session is not running): no frames for a
    /// while. A robot should stop here.
    fn paused(&mut self) {}

    /// Called once with the device that the frames are drawn on, after each
    /// (re)connection, before the first `frame` of that session: GPU work
    /// for `QuadImage::Texture` must be made on this device.
    fn gpu_ready(&mut self, _gpu: &gpu::XrGpu) -> Result<(), XrError> {
        Ok(())
    }

    /// A quad's image, or with a projection layer a view's, as read back
    /// from its swapchain (`capture_from_frame`).
    fn captured(&mut self, _eye: Eye, _image: image::RgbaImage) {}

    /// The connection's device is about to go (runtime lost, or the end):
    /// drop everything made on it, so the Vulkan device and instance go
    /// before the OpenXR instance that made them.
    fn gpu_released(&mut self) {}

    /// With `LayerKind::Projection`: draw both views into `target` (after
    /// `frame` of the same frame, whose quads are then not submitted).
    fn render_projection(
        &mut self,
        _info: &FrameInfo,
        _target: &mut dyn gazexr_render::compositor::RenderTarget,
    ) -> Result<(), XrError> {
        Err(XrError::Unsupported(
            "this app draws no projection layer".into(),
        ))
    }

    /// A line for the log (the session's events); the default writes stderr.
    fn log(&mut self, line: &str) {
        eprintln!("gazexr headset: {line}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec4;

    #[test]
    fn lost_runtime_is_retried_and_our_mistakes_are_not() {
        use openxr::sys::Result as R;
        for r in [
            R::ERROR_INSTANCE_LOST,
            R::ERROR_SESSION_LOST,
            R::ERROR_RUNTIME_FAILURE,
            R::ERROR_RUNTIME_UNAVAILABLE,
            R::ERROR_FORM_FACTOR_UNAVAILABLE,
        ] {
            assert!(XrError::Xr(r).is_transient(), "{r:?}");
        }
        for r in [
            R::ERROR_VALIDATION_FAILURE,
            R::ERROR_CALL_ORDER_INVALID,
            R::ERROR_HANDLE_INVALID,
        ] {
            assert!(!XrError::Xr(r).is_transient(), "{r:?}");
        }
        assert!(!XrError::Unsupported("no vulkan_enable2".into()).is_transient());
        let forwarded = |result| XrError::Vulkan {
            call: "xrCreateVulkanDeviceKHR",
            result,
        };
        assert!(forwarded(ash::vk::Result::ERROR_DEVICE_LOST).is_transient());
        assert!(!forwarded(ash::vk::Result::ERROR_EXTENSION_NOT_PRESENT).is_transient());
    }

    #[test]
    fn app_and_gpu_failures_end_the_run_with_their_cause() {
        // A simulated camera or HUD that cannot be built fails the same way on
        // every retry: it must not be retried (it once was, as a GPU error).
        let cause = std::io::Error::other("texture of 100000 px exceeds the limit of 8192");
        for error in [
            XrError::app(
                "simulated cameras",
                std::io::Error::other(cause.to_string()),
            ),
            XrError::gpu("wgpu device", std::io::Error::other(cause.to_string())),
            XrError::app_msg("the cameras are not ready"),
            XrError::gpu_msg("the wgpu device is not a Vulkan device"),
        ] {
            assert!(!error.is_transient(), "{error}");
        }
        let error = XrError::app("simulated cameras", cause);
        let source = std::error::Error::source(&error).expect("the cause is kept");
        assert!(source.to_string().contains("exceeds the limit"), "{source}");
    }

    #[test]
    fn pose_survives_the_trip_through_openxr() {
        let pose = Pose {
            rotation: DQuat::from_euler(glam::EulerRot::XYZ, 0.1, -0.3, 0.05),
            translation_m: DVec3::new(-0.034, 0.01, -0.8),
        };
        let back = Pose::from_xr(&pose.to_xr());
        // f32 inside OpenXR: compare components, not an acos-amplified angle.
        assert!((DVec4::from(back.rotation) - DVec4::from(pose.rotation)).length() < 1e-6);
        assert!((back.translation_m - pose.translation_m).length() < 1e-6);
    }
}
