//! The operator's gaze from `XR_EXT_eye_gaze_interaction`: one pose action
//! bound to `/user/eyes_ext/input/gaze_ext/pose`, located in VIEW space at
//! the predicted display time; its −z axis is the gaze ray.
//!
//! Must not decide what to do without gaze; it only says whether there is a
//! sample now. The ray maths ([`ray_from_pose`]) is pure.

use std::ptr;

use glam::DVec3;
use openxr as xr;

use super::{GazeRay, Pose, XrError};

const PROFILE: &str = "/interaction_profiles/ext/eye_gaze_interaction";
const GAZE_POSE: &str = "/user/eyes_ext/input/gaze_ext/pose";

/// Whether the system has an eye tracker behind the extension
/// (`XrSystemEyeGazeInteractionPropertiesEXT::supportsEyeGazeInteraction`).
pub(crate) fn system_supports_eye_gaze(
    instance: &xr::Instance,
    system: xr::SystemId,
) -> Result<bool, XrError> {
    let mut gaze_props = xr::sys::SystemEyeGazeInteractionPropertiesEXT {
        ty: xr::sys::SystemEyeGazeInteractionPropertiesEXT::TYPE,
        next: ptr::null_mut(),
        supports_eye_gaze_interaction: xr::sys::FALSE,
    };
    // SAFETY: a zeroed XrSystemProperties is a valid output struct once `ty` and `next` are
    // set; `gaze_props` lives through the call.
    let mut props: xr::sys::SystemProperties = unsafe { std::mem::zeroed() };
    props.ty = xr::sys::SystemProperties::TYPE;
    props.next = &mut gaze_props as *mut _ as *mut _;
    // SAFETY: valid instance and system handles; the chain is well formed.
    let result =
        unsafe { (instance.fp().get_system_properties)(instance.as_raw(), system, &mut props) };
    if result.into_raw() < 0 {
        return Err(XrError::Xr(result));
    }
    Ok(gaze_props.supports_eye_gaze_interaction == xr::sys::TRUE)
}

/// The gaze ray of a gaze pose in the headset frame: origin at the pose,
/// direction along the pose's −z axis.
pub(crate) fn ray_from_pose(headset_from_gaze: &Pose) -> GazeRay {
    GazeRay {
        origin_m: headset_from_gaze.translation_m,
        direction: (headset_from_gaze.rotation * DVec3::NEG_Z).normalize(),
    }
}

/// The gaze action and its space, for one session.
pub(crate) struct EyeGaze {
    // Drop order: the space before the action, the action before its set.
    space: xr::Space,
    action: xr::Action<xr::Posef>,
    action_set: xr::ActionSet,
}

impl EyeGaze {
    /// Create the action, suggest its binding and attach it to `session`
    /// (actions can be attached once per session, so this is the only set).
    pub fn new<G>(instance: &xr::Instance, session: &xr::Session<G>) -> Result<Self, XrError> {
        let action_set = instance.create_action_set("gazexr", "gazexr", 0)?;
        let action = action_set.create_action::<xr::Posef>("eye_gaze", "Eye gaze", &[])?;
        instance.suggest_interaction_profile_bindings(
            instance.string_to_path(PROFILE)?,
            &[xr::Binding::new(
                &action,
                instance.string_to_path(GAZE_POSE)?,
            )],
        )?;
        session.attach_action_sets(&[&action_set])?;
        let space = action.create_space(session, xr::Path::NULL, xr::Posef::IDENTITY)?;
        Ok(Self {
            space,
            action,
            action_set,
        })
    }

    /// The gaze in `space` (the quads' space) at `time`; `None` when the action is not
    /// active (no device) or the pose is not valid and tracked now.
    pub(crate) fn locate<G>(
        &self,
        session: &xr::Session<G>,
        space: &xr::Space,
        time: xr::Time,
    ) -> Result<Option<GazeRay>, XrError> {
        session.sync_actions(&[xr::ActiveActionSet::new(&self.action_set)])?;
        if !self.action.is_active(session, xr::Path::NULL)? {
            return Ok(None);
        }
        let location = self.space.locate(space, time)?;
        let needed = xr::SpaceLocationFlags::ORIENTATION_VALID
            | xr::SpaceLocationFlags::POSITION_VALID
            | xr::SpaceLocationFlags::ORIENTATION_TRACKED;
        if !location.location_flags.contains(needed) {
            return Ok(None);
        }
        Ok(Some(ray_from_pose(&Pose::from_xr(&location.pose))))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DQuat;

    #[test]
    fn identity_pose_looks_forward() {
        let ray = ray_from_pose(&Pose::IDENTITY);
        assert_eq!(ray.direction, DVec3::new(0.0, 0.0, -1.0));
        assert_eq!(ray.origin_m, DVec3::ZERO);
    }

    #[test]
    fn yaw_left_turns_the_ray_left() {
        // +30° about +y (right-handed, y up) turns -z towards -x: the operator looks left.
        let pose = Pose {
            rotation: DQuat::from_rotation_y(30f64.to_radians()),
            translation_m: DVec3::new(0.01, 0.0, 0.0),
        };
        let ray = ray_from_pose(&pose);
        let (s, c) = 30f64.to_radians().sin_cos();
        assert!((ray.direction - DVec3::new(-s, 0.0, -c)).length() < 1e-12);
        assert_eq!(ray.origin_m, DVec3::new(0.01, 0.0, 0.0));
    }
}
