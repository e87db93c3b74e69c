//! The robot's face (DESIGN §9), so far its eyelid: `face.*`.

use serde::{Deserialize, Serialize};

use super::{field_error, positive_at_most, within, ConfigError};
use gazexr_core::face::eyelid::{EyelidParams, EyelidRange};

/// What drives the robot's eyelid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EyelidsKind {
    /// Nothing: the eyelid is left alone.
    None,
    /// A face controlboard's eyelid axis (iCub's `/icub/face`).
    Board,
    /// A servo face's string port (`S<value>`).
    Raw,
}

/// How the face board's eyelid axis is driven.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EyelidMode {
    /// `v = gain·(ref − encoder)`, streamed every tick.
    Velocity,
    /// A `positionMove` at the reference speed when the reference changes.
    Position,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaceConfig {
    pub eyelids: EyelidsKind,
    /// The face board's prefix (`<robot>/face`).
    pub board: String,
    /// The eyelid axis on it: its name, or its index (`"0"`).
    pub eyelid_axis: String,
    pub eyelid_mode: EyelidMode,
    /// Open and fully closed on the board, used where it reports no limits.
    pub eyelid_range_deg: [f64; 2],
    /// The fraction of the closed end never passed (the iCub eyelid motor
    /// faults at its limit).
    pub eyelid_margin: f64,
    pub eyelid_gain: f64,
    pub eyelid_max_velocity_deg_s: f64,
    /// Position mode's reference speed.
    pub eyelid_ref_speed_deg_s: f64,
    /// A servo face's eyelid port, and its open and closed values.
    pub raw_port: String,
    pub raw_open: i32,
    pub raw_close: i32,
    /// A change in closedness below this is tracker noise.
    pub dead_band: f64,
    /// How fast the closedness may change, per second.
    pub max_rate_per_s: f64,
    /// Without valid face data for this long the eyelid opens.
    pub timeout_s: f64,
}

impl FaceConfig {
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        within("face.dead_band", self.dead_band, 0.0, 0.5)?;
        positive_at_most("face.max_rate_per_s", self.max_rate_per_s, 1000.0)?;
        positive_at_most("face.timeout_s", self.timeout_s, 60.0)?;
        within("face.eyelid_margin", self.eyelid_margin, 0.0, 1.0)?;
        within("face.eyelid_gain", self.eyelid_gain, 0.0, 1000.0)?;
        positive_at_most(
            "face.eyelid_max_velocity_deg_s",
            self.eyelid_max_velocity_deg_s,
            1000.0,
        )?;
        positive_at_most(
            "face.eyelid_ref_speed_deg_s",
            self.eyelid_ref_speed_deg_s,
            1000.0,
        )?;
        let [open, closed] = self.eyelid_range_deg;
        within("face.eyelid_range_deg[0]", open, -360.0, 360.0)?;
        within("face.eyelid_range_deg[1]", closed, -360.0, 360.0)?;
        if open == closed {
            return Err(field_error(
                "face.eyelid_range_deg",
                "open and closed must differ",
            ));
        }
        for (field, port) in [
            ("face.board", &self.board),
            ("face.raw_port", &self.raw_port),
        ] {
            if !port.starts_with('/') || port.contains(char::is_whitespace) {
                return Err(field_error(
                    field,
                    &format!("must be a YARP port name (starts with /, no spaces), got {port:?}"),
                ));
            }
        }
        if self.eyelid_axis.trim().is_empty() {
            return Err(field_error(
                "face.eyelid_axis",
                "must name an axis or give its index",
            ));
        }
        Ok(())
    }

    /// The eyelid's law.
    pub fn eyelid_params(&self) -> EyelidParams {
        EyelidParams {
            dead_band: self.dead_band,
            max_rate_per_s: self.max_rate_per_s,
            timeout_s: self.timeout_s,
        }
    }

    /// The board's range from `limits` where it reports them, else the
    /// config's; the margin on the closed end.
    pub fn eyelid_range(&self, limits: Option<(f64, f64)>) -> EyelidRange {
        let (open, max) = limits.unwrap_or((self.eyelid_range_deg[0], self.eyelid_range_deg[1]));
        EyelidRange {
            open,
            max,
            margin: self.eyelid_margin,
        }
    }
}
