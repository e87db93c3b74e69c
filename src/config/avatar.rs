//! The rest of the avatar on YARP (DESIGN §10): `avatar.*`.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::{field_error, positive_at_most, within, yarp_port, ConfigError};
use gazexr_core::avatar::custom::{CustomPose, EulerOrder};
use gazexr_core::avatar::poses::JumpChecks;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AvatarConfig {
    /// Publish the head, the hands and the joypad (where a YARP name server is found).
    pub enabled: bool,
    /// The frame transform server's set RPC port: YARP 3.5.1 and later
    /// name it `/frameTransformServer/frameTransformSet_nws_yarp/thrift`,
    /// 3.5.0 `/frameTransformSet/serverRPC`.
    pub transform_server: String,
    /// The joypad server's name (`N/rpc:i`, `N/buttons:o`, ...).
    pub joypad: String,
    /// The sticks as two axes each, after the axes (the device's `stick_as_axis`).
    pub stick_as_axis: bool,
    /// The device's `POSES_LABELS`: a frame's name → the name it is published as.
    pub labels: BTreeMap<String, String>,
    /// The jump filter on the head, hands and trackers.
    pub jump_filter: bool,
    pub jump_max_distance_m: f64,
    pub jump_max_angle_rad: f64,
    pub jump_expiration_s: f64,
    pub jump_convergence_ratio: f64,
    pub jump_max_convergence_s: f64,
    /// A pose not tracked for this long is no longer published.
    pub lost_timeout_s: f64,
    /// The device's `CUSTOM_POSES`: frames made from another one.
    #[serde(default)]
    pub custom_poses: Vec<CustomPoseConfig>,
}

/// One custom pose (`gazexr_core::avatar::custom`): published in
/// `openxr_origin` as `name`, from `parent`'s pose each frame (a static one
/// under `parent`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CustomPoseConfig {
    pub name: String,
    /// A published frame (its name or its label), or the root.
    pub parent: String,
    /// The order of the angles, e.g. `xyz`, `zyx`, `zyz`.
    pub euler_angles: String,
    /// Metres in the parent's frame, or `"*"` (the component is 0 in the root).
    pub relative_position: [Component; 3],
    /// Radians in the pose's order, the rotation from the parent's; a `"*"`
    /// angle is the parent's inverse's (it cancels the parent's).
    pub relative_rotation: [Component; 3],
    /// Its offsets alone, published under its parent as a static transform
    /// (a server keeps it without expiry); no `"*"`.
    #[serde(default)]
    pub static_pose: bool,
}

/// A number or `"*"`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Component {
    Value(f64),
    Star(Star),
}

/// The string `"*"`, and nothing else.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Star {
    #[serde(rename = "*")]
    Star,
}

impl Component {
    fn offset(self) -> Option<f64> {
        match self {
            Component::Value(v) => Some(v),
            Component::Star(_) => None,
        }
    }
}

impl CustomPoseConfig {
    /// Its settings for the math (checked by [`AvatarConfig::validate`]).
    pub fn pose(&self) -> Option<CustomPose> {
        Some(CustomPose {
            order: EulerOrder::parse(&self.euler_angles).ok()?,
            position_m: self.relative_position.map(Component::offset),
            angles_rad: self.relative_rotation.map(Component::offset),
        })
    }
}

impl AvatarConfig {
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        yarp_port("avatar.transform_server", &self.transform_server)?;
        yarp_port("avatar.joypad", &self.joypad)?;
        positive_at_most("avatar.jump_max_distance_m", self.jump_max_distance_m, 10.0)?;
        positive_at_most(
            "avatar.jump_max_angle_rad",
            self.jump_max_angle_rad,
            std::f64::consts::PI,
        )?;
        positive_at_most("avatar.jump_expiration_s", self.jump_expiration_s, 3600.0)?;
        within(
            "avatar.jump_convergence_ratio",
            self.jump_convergence_ratio,
            0.0,
            1.0,
        )?;
        positive_at_most(
            "avatar.jump_max_convergence_s",
            self.jump_max_convergence_s,
            3600.0,
        )?;
        positive_at_most("avatar.lost_timeout_s", self.lost_timeout_s, 3600.0)?;
        for (from, to) in &self.labels {
            for (what, name) in [("a frame", from), ("its new name", to)] {
                if name.is_empty() || name.chars().any(|c| c.is_whitespace()) {
                    return Err(field_error(
                        &format!("avatar.labels.{from}"),
                        &format!("{what} must be a name without spaces, not `{name}`"),
                    ));
                }
            }
        }
        self.validate_custom_poses()
    }

    /// Each custom pose's names, parent, order and numbers.
    fn validate_custom_poses(&self) -> Result<(), ConfigError> {
        let known: Vec<String> = gazexr_core::avatar::frame_names();
        let mut names = std::collections::BTreeSet::new();
        for (i, c) in self.custom_poses.iter().enumerate() {
            let at = |field: &str| format!("avatar.custom_poses[{i}].{field}");
            for (field, name) in [("name", &c.name), ("parent", &c.parent)] {
                if name.is_empty() || name.chars().any(|c| c.is_whitespace()) {
                    return Err(field_error(
                        &at(field),
                        &format!("must be a frame name without spaces, not `{name}`"),
                    ));
                }
            }
            // A parent is a published frame (by its name or its label) or
            // a custom pose listed before this one.
            let parent_known = known
                .iter()
                .any(|k| *k == c.parent || self.label(k) == c.parent)
                || names.contains(c.parent.as_str());
            if !parent_known {
                return Err(field_error(
                    &at("parent"),
                    &format!(
                        "`{}` is no frame gazexr publishes (openxr_origin, openxr_head, \
                         openxr_left_hand, vive_tracker_<role>_pose, ..., their labels) \
                         nor a custom pose listed before this one",
                        c.parent
                    ),
                ));
            }
            if known.contains(&c.name) || !names.insert(c.name.as_str()) {
                return Err(field_error(
                    &at("name"),
                    &format!("`{}` is taken (a frame gazexr publishes, or twice)", c.name),
                ));
            }
            if let Err(e) = EulerOrder::parse(&c.euler_angles) {
                return Err(field_error(&at("euler_angles"), &e.to_string()));
            }
            for (field, list) in [
                ("relative_position", &c.relative_position),
                ("relative_rotation", &c.relative_rotation),
            ] {
                if list
                    .iter()
                    .any(|v| v.offset().is_some_and(|v| !v.is_finite()))
                {
                    return Err(field_error(&at(field), "numbers must be finite"));
                }
                if c.static_pose && list.iter().any(|v| v.offset().is_none()) {
                    return Err(field_error(
                        &at(field),
                        "a static pose is its offsets alone: numbers, no `*`",
                    ));
                }
            }
        }
        Ok(())
    }

    /// The jump filter's settings for a display period of `period_s`.
    pub fn jump_checks(&self, period_s: f64) -> JumpChecks {
        JumpChecks {
            max_distance_m: self.jump_max_distance_m,
            max_angle_rad: self.jump_max_angle_rad,
            period_s,
            expiration_s: self.jump_expiration_s,
            convergence_ratio: self.jump_convergence_ratio,
            max_convergence_s: self.jump_max_convergence_s,
        }
    }

    /// The name `frame` is published as.
    pub fn label<'a>(&'a self, frame: &'a str) -> &'a str {
        self.labels.get(frame).map_or(frame, String::as_str)
    }
}
