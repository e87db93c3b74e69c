//! The pure core of gazexr: eye kinematics, quad geometry, the dead zone,
//! saturation, the controller (docs/design.md §1-3) and the video's
//! fovea (DESIGN §11).
//!
//! Nothing here does I/O, touches a GPU or reads a clock: time comes in as
//! `t_s` arguments. Everything else in the crate depends on this module,
//! never the reverse. Angles are radians inside; the robot's degrees are
//! converted at the edge, in [`joints`].

pub mod avatar;
pub mod clock;
pub mod combined;
pub mod controller;
pub mod deadzone;
pub mod face;
pub mod fovea;
pub mod geometry;
pub mod history;
pub mod joints;
pub mod neck;
pub mod placement;
pub mod plausible;
pub mod saturation;
pub mod stereo;

pub use combined::CombinedGaze;
pub use controller::{ControlParams, Controller, GazeSample, NeckFrame, TickOutput};
pub use deadzone::{DeadZone, DeadZoneParams, DeadZoneState};
pub use face::{FaceSample, FaceSignals, Signal};
pub use fovea::{Fovea, FoveaLayout, FoveaWarp, WarpShaderParams};
pub use geometry::{CameraIntrinsics, ImageOffset, Ray, StereoRig};
pub use history::{EncoderHistory, JointReading, Lookup};
pub use joints::{EyeAngles, JointAngles, JointLimits, JointVelocities};
pub use neck::{HeadAngles, HeadGate, NeckAngles, NeckLimits, NeckVelocities};
pub use placement::{PlacedQuad, QuadPlacement, Space};
pub use plausible::{Implausible, Plausibility};
pub use stereo::{Eye, Stereo};
