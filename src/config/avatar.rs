//! The rest of the avatar on YARP (DESIGN §10): `avatar.*`.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::{field_error, positive_at_most, within, yarp_port, ConfigError};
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
