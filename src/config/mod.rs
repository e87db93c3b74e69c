//! The configuration file (docs/design.md §4, §7): the iCub3 defaults in
//! `assets/icub3.json`, overridden by any subset of the same names.
//!
//! Loading merges the user's JSON over the defaults, deserialises with
//! unknown fields refused, then checks every range; each error names the
//! field (`cameras.left.fx_px: must be > 0, got -3`). Nothing here touches
//! the robot or the GPU; it only turns text into checked parameters.

pub mod avatar;
mod face;
pub mod link;
mod overlays;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_json::Value;

use gazexr_core::{
    CameraIntrinsics, ControlParams, DeadZoneParams, Eye, ImageOffset, JointLimits, Stereo,
    StereoRig,
};

pub use avatar::AvatarConfig;
pub use face::{ExpressionsKind, EyelidMode, EyelidsKind, FaceConfig, RuleConfig};
pub use link::{LinkConfig, VideoPath};
pub use overlays::{ImageOverlayConfig, LabelConfig, OverlaysConfig};

/// The defaults, from the published iCub3 set-up (see docs/design.md §4).
pub const DEFAULTS_JSON: &str = include_str!("../../assets/icub3.json");

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config {path}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("config is not valid JSON: {0}")]
    Syntax(serde_json::Error),
    /// A field of the wrong type, an unknown field or a value out of range.
    #[error("{field}: {message}")]
    Field { field: String, message: String },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub control: ControlConfig,
    pub limits: LimitsConfig,
    pub display: DisplayConfig,
    pub cameras: CamerasConfig,
    pub headset: HeadsetConfig,
    pub gaze: GazeConfig,
    pub sim: SimConfig,
    pub robot: RobotConfig,
    pub(crate) neck: NeckConfig,
    pub(crate) overlays: OverlaysConfig,
    pub face: FaceConfig,
    pub avatar: AvatarConfig,
    pub link: LinkConfig,
}

/// The robot's neck following the operator's head (DESIGN §8).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct NeckConfig {
    /// `null`: on when the robot has neck joints (the simulated head; a
    /// YARP head with any of `robot.neck_joints` named).
    pub(crate) enabled: Option<bool>,
    /// `k_n` of `v = k_n·(q* − q)`, 1/s.
    pub(crate) gain: f64,
    pub(crate) max_velocity_deg_s: f64,
    /// A head pose that turned faster than this since the last one taken
    /// is refused as a tracker glitch (no neck motion that tick).
    pub(crate) max_head_speed_deg_s: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlConfig {
    pub period_s: f64,
    pub gain: f64,
    pub deadzone_m: f64,
    pub deadzone_release_offset_m: f64,
    pub(crate) deadzone_release_s: f64,
    pub(crate) gaze_timeout_s: f64,
    pub max_velocity_deg_s: f64,
    pub(crate) saturation_gain_per_deg: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimitsConfig {
    pub(crate) tilt_deg: [f64; 2],
    pub version_deg: [f64; 2],
    pub(crate) vergence_deg: [f64; 2],
    pub(crate) neck_pitch_deg: [f64; 2],
    pub(crate) neck_roll_deg: [f64; 2],
    pub(crate) neck_yaw_deg: [f64; 2],
}

/// Which encoder reading poses a frame's quad (docs/design.md §5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PoseFrom {
    /// The angles interpolated at the frame's capture time: world-locked.
    Capture,
    /// The newest reading, as many systems do: the image swims by `velocity × lag`.
    Latest,
}

/// Where the quads live: head-locked (OpenXR VIEW) or world-locked (LOCAL);
/// the one type the compositor and the OpenXR layers take too.
pub use gazexr_core::Space;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DisplayConfig {
    pub quad_depth_m: f64,
    pub inter_camera_distance_m: f64,
    pub pose_from: PoseFrom,
    /// `null`: `local` when the neck follows the head, else `view`; the
    /// resolved value is [`Config::display_space`].
    pub space: Option<Space>,
    /// Each eye's image turned and rolled so that both fuse (tuned over
    /// the viewer's RPC port, kept in `--view-state`).
    pub(crate) image_offsets: Stereo<ImageOffsetConfig>,
}

/// One eye's image offset, in degrees (the RPC commands speak radians).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct ImageOffsetConfig {
    /// + = left (anticlockwise seen from above).
    pub(crate) azimuth_deg: f64,
    /// + = up.
    pub(crate) elevation_deg: f64,
    /// + = anticlockwise as the operator sees the image.
    pub(crate) roll_deg: f64,
}

/// The most an image may be turned or rolled: fusing needs a few degrees;
/// more would put the image beside the operator's eye.
pub(crate) const MAX_IMAGE_OFFSET_DEG: f64 = 30.0;

impl ImageOffsetConfig {
    pub(crate) fn offset(&self) -> ImageOffset {
        ImageOffset {
            azimuth_rad: self.azimuth_deg.to_radians(),
            elevation_rad: self.elevation_deg.to_radians(),
            roll_rad: self.roll_deg.to_radians(),
        }
    }

    fn validate(&self, eye: &str) -> Result<(), ConfigError> {
        let m = MAX_IMAGE_OFFSET_DEG;
        for (name, v) in [
            ("azimuth_deg", self.azimuth_deg),
            ("elevation_deg", self.elevation_deg),
            ("roll_deg", self.roll_deg),
        ] {
            within(&format!("display.image_offsets.{eye}.{name}"), v, -m, m)?;
        }
        Ok(())
    }
}

/// The robot's two camera models, and whether it has one camera only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CamerasConfig {
    pub left: CameraConfig,
    pub right: CameraConfig,
    /// `left` or `right`: a robot with that one (working) camera, whose
    /// image both eyes are shown; `null`: two cameras.
    pub(crate) mono: Option<Eye>,
}

impl CamerasConfig {
    pub(crate) fn pair(&self) -> Stereo<&CameraConfig> {
        Stereo::new(&self.left, &self.right)
    }
}

impl std::ops::Index<Eye> for CamerasConfig {
    type Output = CameraConfig;
    fn index(&self, eye: Eye) -> &CameraConfig {
        match eye {
            Eye::Left => &self.left,
            Eye::Right => &self.right,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub width_px: u32,
    pub height_px: u32,
    pub fx_px: f64,
    pub fy_px: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cx_px: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cy_px: Option<f64>,
}

/// OpenXR-style signed half-angles of a view (left and down negative).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FovDeg {
    pub left: f64,
    pub right: f64,
    pub up: f64,
    pub down: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeadsetConfig {
    pub width_px: u32,
    pub height_px: u32,
    pub fov_deg: FovDeg,
    /// The operator's inter-pupillary distance; the views sit at ±ipd/2.
    pub ipd_m: f64,
    pub(crate) refresh_hz: f64,
}

/// Which eye tracker the headset reads (docs/design.md §3.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub(crate) enum EyeTrackerChoice {
    /// The first the runtime has: `htc`, then `fb`, then `ext`.
    Auto,
    /// `XR_HTC_eye_tracker` only.
    Htc,
    /// `XR_FB_eye_tracking_social` only.
    Fb,
    /// `XR_EXT_eye_gaze_interaction` only (one combined ray).
    Ext,
    /// No eye tracker: the `--gaze` fallback, if any.
    None,
}

/// The operator's gaze: the tracker, and how a combined ray and eye
/// openness are read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GazeConfig {
    pub(crate) tracker: EyeTrackerChoice,
    /// Where a combined gaze ray is assumed to fixate, along the ray from
    /// between the eyes; `null`: far (parallel rays, vergence toward 0).
    pub combined_fixation_m: Option<f64>,
    /// An eye reported less open than this is closed: a blink, not a sample.
    pub(crate) closed_openness: f64,
}

impl GazeConfig {
    /// How a combined ray becomes two, with the eyes at `±ipd/2`.
    pub fn combined(&self, ipd_m: f64) -> gazexr_core::CombinedGaze {
        gazexr_core::CombinedGaze::from_ipd(ipd_m, self.combined_fixation_m)
    }

    /// How a recorded or received sample with one ray for both eyes is
    /// split: rays are in the headset frame in every layer space (DESIGN
    /// §8: the head's pose travels beside them), so always.
    pub fn legacy_split(&self, config: &Config) -> Option<gazexr_core::CombinedGaze> {
        Some(self.combined(config.headset.ipd_m))
    }

    fn validate(&self) -> Result<(), ConfigError> {
        if let Some(d) = self.combined_fixation_m {
            within("gaze.combined_fixation_m", d, 0.1, 1000.0)?;
        }
        // 1 would call almost every sample closed (trackers rarely report fully open).
        if !(0.0..1.0).contains(&self.closed_openness) {
            return Err(out_of_range(
                "gaze.closed_openness",
                "must be in [0, 1)",
                self.closed_openness,
            ));
        }
        Ok(())
    }
}

/// The simulated head and its link.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    /// First-order response of each joint's velocity to its command.
    pub(crate) joint_time_constant_s: f64,
    /// The firmware stops a joint that got no command for this long.
    pub(crate) watchdog_s: f64,
    pub encoder_delay_s: f64,
    pub command_delay_s: f64,
    pub camera_rate_hz: f64,
    /// From capture to arrival of a camera frame.
    pub video_delay_s: f64,
    /// Extra arrival delay, uniform in `[0, jitter]`, deterministic per frame.
    pub(crate) video_jitter_s: f64,
    /// How old the simulated operator's gaze samples are when they reach
    /// the loop (an eye tracker's latency), so any run can have an aged tracker.
    pub gaze_delay_s: f64,
    /// The eyelid's first-order response to its position, and its top
    /// speed (closedness per second: 8 shuts it in 0.125 s).
    pub(crate) eyelid_time_constant_s: f64,
    pub(crate) eyelid_max_rate_per_s: f64,
    /// The robot's own mechanical limits, beyond the controller's.
    pub(crate) hard_limits: LimitsConfig,
}

impl Default for Config {
    fn default() -> Self {
        // The embedded defaults are checked by a test; failing here is a bug.
        Self::from_json_str("{}").expect("embedded defaults are valid")
    }
}

impl Config {
    /// The defaults, overridden by the file at `path` when given.
    pub fn load(path: Option<&Path>) -> Result<Self, ConfigError> {
        match path {
            None => Ok(Self::default()),
            Some(path) => {
                let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
                    path: path.to_owned(),
                    source,
                })?;
                let mut config = Self::from_json_str(&text)?;
                if let (Some(key), Some(dir)) = (&mut config.robot.gaze_key_file, path.parent()) {
                    if key.is_relative() {
                        *key = dir.join(&*key);
                    }
                }
                Ok(config)
            }
        }
    }

    /// The defaults, overridden by the fields of `user_json`.
    pub fn from_json_str(user_json: &str) -> Result<Self, ConfigError> {
        let user: Value = serde_json::from_str(user_json).map_err(ConfigError::Syntax)?;
        Self::from_value(user)
    }

    pub fn from_value(user: Value) -> Result<Self, ConfigError> {
        if !user.is_object() {
            return Err(field_error("(top level)", "must be a JSON object"));
        }
        let defaults: Value = serde_json::from_str(DEFAULTS_JSON).map_err(ConfigError::Syntax)?;
        Self::merged(defaults, user)
    }

    /// `user` merged over `base`, deserialised, resolved and checked.
    fn merged(mut base: Value, user: Value) -> Result<Self, ConfigError> {
        merge(&mut base, user);
        let mut config: Config = serde_path_to_error::deserialize(base).map_err(|e| {
            let field = e.path().to_string();
            ConfigError::Field {
                field,
                message: e.into_inner().to_string(),
            }
        })?;
        config.resolve();
        config.validate()?;
        Ok(config)
    }

    /// Fills in the defaults that depend on other fields: the neck is on
    /// where the robot has one, and quads are world-locked when it is.
    fn resolve(&mut self) {
        let has_neck = match self.robot.kind {
            RobotKind::Sim => true,
            RobotKind::Yarp => self.robot.neck_joints.any(),
        };
        let enabled = *self.neck.enabled.get_or_insert(has_neck);
        self.display
            .space
            .get_or_insert(if enabled { Space::Local } else { Space::View });
    }

    /// Whether the robot's neck follows the operator's head.
    pub fn neck_enabled(&self) -> bool {
        self.neck.enabled.unwrap_or(false)
    }

    /// Where the quads live (`display.space`, resolved).
    pub fn display_space(&self) -> Space {
        self.display.space.unwrap_or(Space::View)
    }

    pub fn neck_limits(&self) -> gazexr_core::NeckLimits {
        self.limits.to_neck_limits()
    }

    /// Range checks that types cannot express, section by section; the
    /// first failing field is the error.
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        self.control.validate()?;
        check_limits("limits", &self.limits)?;
        self.display.validate()?;
        for (name, cam) in [("left", &self.cameras.left), ("right", &self.cameras.right)] {
            cam.validate(name)?;
        }
        self.headset.validate()?;
        self.gaze.validate()?;
        self.sim.validate()?;
        self.robot.validate()?;
        if let Some(home) = self.robot.home_deg {
            // Home is where the controller may put the eyes itself.
            let l = &self.limits;
            for (k, [lo, hi]) in [l.tilt_deg, l.version_deg, l.vergence_deg]
                .into_iter()
                .enumerate()
            {
                within(&format!("robot.home_deg[{k}]"), home[k], lo, hi)?;
            }
        }
        self.neck.validate()?;
        self.overlays.validate()?;
        self.face.validate()?;
        self.avatar.validate()?;
        self.link.validate()?;
        Ok(())
    }

    pub fn limits(&self) -> JointLimits {
        self.limits.to_joint_limits()
    }

    pub fn control_params(&self) -> ControlParams {
        let c = &self.control;
        ControlParams {
            gain: c.gain,
            deadzone: DeadZoneParams {
                radius_m: c.deadzone_m,
                release_offset_m: c.deadzone_release_offset_m,
                release_s: c.deadzone_release_s,
            },
            gaze_timeout_s: c.gaze_timeout_s,
            max_velocity_deg_s: c.max_velocity_deg_s,
            saturation_gain_per_deg: c.saturation_gain_per_deg,
            limits: self.limits(),
        }
    }

    pub fn rig(&self) -> StereoRig {
        StereoRig {
            depth_m: self.display.quad_depth_m,
            inter_camera_distance_m: self.display.inter_camera_distance_m,
            cameras: self.cameras.pair().map(|_, c| c.intrinsics()),
            offsets: self.display.image_offsets.map(|_, o| o.offset()),
            mono: self.cameras.mono,
        }
    }

    /// This config with `overlay` (any subset of the fields) merged over
    /// it, checked as a whole as [`Config::from_value`] checks a file.
    pub(crate) fn overlaid(&self, overlay: Value) -> Result<Config, ConfigError> {
        if !overlay.is_object() {
            return Err(field_error("(top level)", "must be a JSON object"));
        }
        let base = serde_json::to_value(self).map_err(ConfigError::Syntax)?;
        Self::merged(base, overlay)
    }

    /// The config as JSON, every field spelled out (for `--print-config`).
    pub fn to_json_pretty(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }
}

impl ControlConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        let c = self;
        // Every bound keeps the loop finite and the robot within reach of a
        // stop: no period so short the loop never ends, no timeout so long a
        // lost gaze or link keeps the eyes moving.
        at_least_and_at_most("control.period_s", c.period_s, 1e-4, 1.0)?;
        within("control.gain", c.gain, 0.0, 100.0)?;
        within("control.deadzone_m", c.deadzone_m, 0.0, 1.0)?;
        within(
            "control.deadzone_release_offset_m",
            c.deadzone_release_offset_m,
            0.0,
            1.0,
        )?;
        within(
            "control.deadzone_release_s",
            c.deadzone_release_s,
            0.0,
            10.0,
        )?;
        within("control.gaze_timeout_s", c.gaze_timeout_s, 0.0, 1.0)?;
        positive_at_most(
            "control.max_velocity_deg_s",
            c.max_velocity_deg_s,
            MAX_VELOCITY_CEILING_DEG_S,
        )?;
        positive_at_most(
            "control.saturation_gain_per_deg",
            c.saturation_gain_per_deg,
            1000.0,
        )?;
        Ok(())
    }
}

impl DisplayConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        let d = self;
        if !(d.quad_depth_m < 0.0 && d.quad_depth_m.is_finite()) {
            return Err(out_of_range(
                "display.quad_depth_m",
                "must be < 0 (in front of the viewer)",
                d.quad_depth_m,
            ));
        }
        within("display.quad_depth_m", d.quad_depth_m, -100.0, 0.0)?;
        within(
            "display.inter_camera_distance_m",
            d.inter_camera_distance_m,
            0.0,
            1.0,
        )?;
        d.image_offsets.left.validate("left")?;
        d.image_offsets.right.validate("right")?;
        Ok(())
    }
}

impl HeadsetConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        let h = self;
        positive_int("headset.width_px", h.width_px)?;
        positive_int("headset.height_px", h.height_px)?;
        within("headset.fov_deg.left", h.fov_deg.left, -89.0, 89.0)?;
        within("headset.fov_deg.right", h.fov_deg.right, -89.0, 89.0)?;
        within("headset.fov_deg.up", h.fov_deg.up, -89.0, 89.0)?;
        within("headset.fov_deg.down", h.fov_deg.down, -89.0, 89.0)?;
        if h.fov_deg.left >= h.fov_deg.right {
            return Err(out_of_range(
                "headset.fov_deg.left",
                &format!("must be < fov_deg.right ({})", h.fov_deg.right),
                h.fov_deg.left,
            ));
        }
        if h.fov_deg.down >= h.fov_deg.up {
            return Err(out_of_range(
                "headset.fov_deg.down",
                &format!("must be < fov_deg.up ({})", h.fov_deg.up),
                h.fov_deg.down,
            ));
        }
        within("headset.ipd_m", h.ipd_m, 0.0, 0.2)?;
        at_least_and_at_most("headset.refresh_hz", h.refresh_hz, 1.0, 1000.0)?;
        Ok(())
    }
}

impl SimConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        let s = self;
        within(
            "sim.joint_time_constant_s",
            s.joint_time_constant_s,
            0.0,
            10.0,
        )?;
        positive_at_most("sim.watchdog_s", s.watchdog_s, 10.0)?;
        within("sim.encoder_delay_s", s.encoder_delay_s, 0.0, 10.0)?;
        within("sim.command_delay_s", s.command_delay_s, 0.0, 10.0)?;
        at_least_and_at_most("sim.camera_rate_hz", s.camera_rate_hz, 0.1, 1000.0)?;
        within("sim.video_delay_s", s.video_delay_s, 0.0, 10.0)?;
        within("sim.video_jitter_s", s.video_jitter_s, 0.0, 10.0)?;
        within("sim.gaze_delay_s", s.gaze_delay_s, 0.0, 1.0)?;
        within(
            "sim.eyelid_time_constant_s",
            s.eyelid_time_constant_s,
            0.0,
            10.0,
        )?;
        positive_at_most("sim.eyelid_max_rate_per_s", s.eyelid_max_rate_per_s, 1000.0)?;
        check_limits("sim.hard_limits", &s.hard_limits)?;
        Ok(())
    }
}

impl NeckConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        within("neck.gain", self.gain, 0.0, 100.0)?;
        positive_at_most(
            "neck.max_velocity_deg_s",
            self.max_velocity_deg_s,
            MAX_VELOCITY_CEILING_DEG_S,
        )?;
        positive_at_most(
            "neck.max_head_speed_deg_s",
            self.max_head_speed_deg_s,
            10_000.0,
        )?;
        Ok(())
    }
}

impl LimitsConfig {
    pub fn to_neck_limits(&self) -> gazexr_core::NeckLimits {
        gazexr_core::NeckLimits {
            pitch_deg: self.neck_pitch_deg,
            roll_deg: self.neck_roll_deg,
            yaw_deg: self.neck_yaw_deg,
        }
    }

    pub fn to_joint_limits(&self) -> JointLimits {
        JointLimits {
            tilt_deg: self.tilt_deg,
            version_deg: self.version_deg,
            vergence_deg: self.vergence_deg,
        }
    }
}

impl CameraConfig {
    /// `name`: `left` or `right`, for the field names in messages.
    fn validate(&self, name: &str) -> Result<(), ConfigError> {
        let f = |n: &str| format!("cameras.{name}.{n}");
        // At most YARP's image side (gazexr_yarp::Limits): larger frames
        // would be refused anyway, and the byte budgets are sized from these.
        for (n, v) in [("width_px", self.width_px), ("height_px", self.height_px)] {
            positive_int(&f(n), v)?;
            within(&f(n), v as f64, 1.0, MAX_CAMERA_SIDE_PX)?;
        }
        positive(&f("fx_px"), self.fx_px)?;
        positive(&f("fy_px"), self.fy_px)?;
        if let Some(cx) = self.cx_px {
            within(&f("cx_px"), cx, 0.0, self.width_px as f64)?;
        }
        if let Some(cy) = self.cy_px {
            within(&f("cy_px"), cy, 0.0, self.height_px as f64)?;
        }
        Ok(())
    }

    pub fn intrinsics(&self) -> CameraIntrinsics {
        let centred =
            CameraIntrinsics::centred(self.width_px, self.height_px, self.fx_px, self.fy_px);
        CameraIntrinsics {
            cx_px: self.cx_px.unwrap_or(centred.cx_px),
            cy_px: self.cy_px.unwrap_or(centred.cy_px),
            ..centred
        }
    }
}

/// Objects merge field by field; anything else in `over` replaces `base`.
fn merge(base: &mut Value, over: Value) {
    match (base, over) {
        (Value::Object(base), Value::Object(over)) => {
            for (key, value) in over {
                match base.get_mut(&key) {
                    Some(slot) if slot.is_object() && value.is_object() => merge(slot, value),
                    _ => {
                        base.insert(key, value);
                    }
                }
            }
        }
        (base, over) => *base = over,
    }
}

/// `name` a YARP port name (a `/`, more after it, no spaces), else an
/// error naming `field`.
fn yarp_port(field: &str, name: &str) -> Result<(), ConfigError> {
    if name.starts_with('/') && name.len() > 1 && !name.contains(char::is_whitespace) {
        Ok(())
    } else {
        Err(field_error(
            field,
            &format!("must be a YARP port name like /icub/head, got {name:?}"),
        ))
    }
}

fn field_error(field: &str, message: &str) -> ConfigError {
    ConfigError::Field {
        field: field.to_owned(),
        message: message.to_owned(),
    }
}

fn out_of_range(field: &str, must: &str, got: f64) -> ConfigError {
    field_error(field, &format!("{must}, got {got}"))
}

/// The ceiling on `control.max_velocity_deg_s`, whatever the robot reports.
pub(crate) const MAX_VELOCITY_CEILING_DEG_S: f64 = 200.0;

/// `0 < v ≤ hi`.
fn positive_at_most(field: &str, v: f64, hi: f64) -> Result<(), ConfigError> {
    if v > 0.0 && v <= hi {
        Ok(())
    } else {
        Err(out_of_range(field, &format!("must be > 0 and <= {hi}"), v))
    }
}

/// `lo ≤ v ≤ hi`, for rates and periods that must not be near 0.
fn at_least_and_at_most(field: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if v >= lo && v <= hi {
        Ok(())
    } else {
        Err(out_of_range(
            field,
            &format!("must be > 0, in [{lo}, {hi}]"),
            v,
        ))
    }
}

fn positive(field: &str, v: f64) -> Result<(), ConfigError> {
    if v > 0.0 && v.is_finite() {
        Ok(())
    } else {
        Err(out_of_range(field, "must be > 0", v))
    }
}

/// The largest camera image side, pixels.
const MAX_CAMERA_SIDE_PX: f64 = 8192.0;

fn positive_int(field: &str, v: u32) -> Result<(), ConfigError> {
    positive(field, v as f64)
}

fn within(field: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if v >= lo && v <= hi {
        Ok(())
    } else {
        Err(out_of_range(field, &format!("must be in [{lo}, {hi}]"), v))
    }
}

fn check_limits(section: &str, limits: &LimitsConfig) -> Result<(), ConfigError> {
    for (name, [lo, hi]) in [
        ("tilt_deg", limits.tilt_deg),
        ("version_deg", limits.version_deg),
        ("vergence_deg", limits.vergence_deg),
        ("neck_pitch_deg", limits.neck_pitch_deg),
        ("neck_roll_deg", limits.neck_roll_deg),
        ("neck_yaw_deg", limits.neck_yaw_deg),
    ] {
        let field = format!("{section}.{name}");
        if !lo.is_finite() || !hi.is_finite() {
            return Err(field_error(&field, "limits must be finite"));
        }
        if lo > hi {
            return Err(field_error(
                &field,
                &format!("lower limit must not be above the upper one, got [{lo}, {hi}]"),
            ));
        }
    }
    Ok(())
}

/// Which robot the loop drives, and how to reach a real one over YARP.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    pub kind: RobotKind,
    /// The YARP name server; `null`: as YARP's tools find it (`yarp.conf`).
    pub name_server: Option<NameServerConfig>,
    /// The head's controlboard prefix (`<head>/rpc:i`, `/state:o`, ...).
    pub head: String,
    pub(crate) joints: EyeJointNames,
    /// The neck's axes on the same controlboard (DESIGN §8), each an axis
    /// name, `-name` where the robot's sign is the opposite of gazexr's, or
    /// `none`.
    pub(crate) neck_joints: NeckJointNames,
    pub(crate) cameras: CameraPortsConfig,
    /// How images travel: raw over `tcp`, or JPEG over `mjpeg`.
    pub(crate) transport: ImageTransport,
    /// Prefix of the ports gazexr opens.
    pub(crate) local_prefix: String,
    /// Address gazexr's ports listen on.
    pub(crate) listen_host: String,
    /// Encoders older than this mean a lost link: stop commanding, reconnect.
    pub(crate) stale_after_s: f64,
    /// The port `gazexr robot` takes the operator's gaze on, and that a
    /// viewer with `--controller remote` sends it to.
    pub(crate) gaze_port: String,
    /// A gaze message whose stamp is older than this (after the link's
    /// fastest delivery) counts as no gaze.
    pub(crate) gaze_stale_after_s: f64,
    /// A file holding the key both ends of the gaze link share; with it,
    /// gaze messages are tagged and checked (`crate::gaze::auth`). A
    /// relative path is taken from the config file's folder.
    pub gaze_key_file: Option<PathBuf>,
    /// Where the real eyes go in position mode at start and at exit
    /// (tilt, version, vergence); `null`: they stay where they are.
    pub(crate) home_deg: Option<[f64; 3]>,
    /// The position controller's speed for homing.
    pub(crate) home_speed_deg_s: f64,
    /// How long homing may take; past it the eyes are left where they are.
    pub(crate) home_timeout_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RobotKind {
    Sim,
    Yarp,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub(crate) enum ImageTransport {
    Tcp,
    Mjpeg,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NameServerConfig {
    pub host: String,
    pub port: u16,
}

/// Axis names of the eye joints on the head; `"none"`: the robot lacks it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct EyeJointNames {
    pub(crate) tilt: String,
    pub(crate) version: String,
    pub(crate) vergence: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct NeckJointNames {
    pub(crate) pitch: String,
    pub(crate) roll: String,
    pub(crate) yaw: String,
}

impl NeckJointNames {
    /// Each joint's axis name (`none` where absent) and the sign that turns
    /// the robot's angle into gazexr's: pitch, roll, yaw.
    pub(crate) fn axes(&self) -> [(String, f64); 3] {
        [&self.pitch, &self.roll, &self.yaw].map(|n| match n.strip_prefix('-') {
            Some(name) => (name.to_owned(), -1.0),
            None => (n.clone(), 1.0),
        })
    }

    /// Whether any neck joint is named.
    pub(crate) fn any(&self) -> bool {
        self.axes().iter().any(|(n, _)| n != "none")
    }
}

/// One port per eye, or one side-by-side `stereo` port (then `left` and
/// `right` are ignored).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct CameraPortsConfig {
    pub(crate) left: String,
    pub(crate) right: String,
    pub(crate) stereo: Option<String>,
}

impl RobotConfig {
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        let port = yarp_port;
        port("robot.head", &self.head)?;
        port("robot.cameras.left", &self.cameras.left)?;
        port("robot.cameras.right", &self.cameras.right)?;
        if let Some(s) = &self.cameras.stereo {
            port("robot.cameras.stereo", s)?;
        }
        port("robot.local_prefix", &self.local_prefix)?;
        port("robot.gaze_port", &self.gaze_port)?;
        for (field, name) in [
            ("robot.joints.tilt", &self.joints.tilt),
            ("robot.joints.version", &self.joints.version),
            ("robot.joints.vergence", &self.joints.vergence),
        ] {
            if name.is_empty() || name.contains(char::is_whitespace) {
                return Err(field_error(
                    field,
                    &format!("must be an axis name or \"none\", got {name:?}"),
                ));
            }
        }
        if self.listen_host.parse::<std::net::IpAddr>().is_err() {
            return Err(field_error(
                "robot.listen_host",
                &format!("must be an IP address, got {:?}", self.listen_host),
            ));
        }
        if let Some(ns) = &self.name_server {
            if ns.host.is_empty() {
                return Err(field_error("robot.name_server.host", "must not be empty"));
            }
            if ns.port == 0 {
                return Err(field_error("robot.name_server.port", "must be > 0"));
            }
        }
        self.validate_joint_names()?;
        // A reading or gaze message older than 2 s is no reading: beyond
        // that the eyes would go on moving on what the robot no longer is.
        positive_at_most("robot.stale_after_s", self.stale_after_s, 2.0)?;
        positive_at_most("robot.home_speed_deg_s", self.home_speed_deg_s, 100.0)?;
        positive_at_most("robot.home_timeout_s", self.home_timeout_s, 30.0)?;
        positive_at_most("robot.gaze_stale_after_s", self.gaze_stale_after_s, 2.0)
    }

    /// Each present axis named once: two joints on one axis would command it twice.
    fn validate_joint_names(&self) -> Result<(), ConfigError> {
        let neck = self.neck_joints.axes();
        let named = [
            ("robot.joints.version", &self.joints.version),
            ("robot.joints.vergence", &self.joints.vergence),
            ("robot.neck_joints.pitch", &neck[0].0),
            ("robot.neck_joints.roll", &neck[1].0),
            ("robot.neck_joints.yaw", &neck[2].0),
        ];
        for (field, (name, _)) in ["pitch", "roll", "yaw"].iter().zip(&neck) {
            if name.is_empty() || name.contains(char::is_whitespace) || name.starts_with('-') {
                return Err(field_error(
                    &format!("robot.neck_joints.{field}"),
                    &format!("must be an axis name, -name or none, got {name:?}"),
                ));
            }
        }
        let mut seen = vec![("robot.joints.tilt", &self.joints.tilt)];
        for (field, name) in named {
            if name.as_str() != "none" {
                if let Some((other, _)) = seen.iter().find(|(_, n)| *n == name) {
                    return Err(field_error(
                        field,
                        &format!("names axis {name:?}, as {other} does; each axis once"),
                    ));
                }
            }
            seen.push((field, name));
        }
        Ok(())
    }
}

impl HeadsetConfig {
    /// What the compositor needs of the headset to place its two views.
    pub fn optics(&self) -> gazexr_render::compositor::HeadsetOptics {
        let f = self.fov_deg;
        gazexr_render::compositor::HeadsetOptics {
            width_px: self.width_px,
            height_px: self.height_px,
            fov: gazexr_render::compositor::Fov::from_deg(f.left, f.right, f.up, f.down),
            ipd_m: self.ipd_m,
        }
    }
}
