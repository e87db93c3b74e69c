//! Eye kinematics (docs/design.md §1, eq. 1): the robot's version/vergence joints
//! and the per-eye axial angles, both ways.
//!
//! The robot speaks degrees ([`JointAngles`], [`JointVelocities`]); the
//! math speaks radians ([`EyeAngles`]). This file is the one place that
//! converts between them.

use serde::{Deserialize, Serialize};

use super::stereo::{Eye, Stereo};

/// The robot's three eye joints, in degrees, as its encoders report them.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointAngles {
    /// + = look up.
    pub tilt_deg: f64,
    /// `θvs = −(θa,r + θa,l)/2`; + = look right.
    pub version_deg: f64,
    /// `θvg = θa,r − θa,l`, ≥ 0 on the robot.
    pub vergence_deg: f64,
}

/// Velocities of the three eye joints, in degrees per second.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointVelocities {
    pub tilt_deg_s: f64,
    pub version_deg_s: f64,
    pub vergence_deg_s: f64,
}

/// Per-eye angles in radians: the common tilt and each eye's axial angle
/// (+ = look left), the `φt,e`, `φa,e` that pose the quads (eq. 2).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EyeAngles {
    pub tilt_rad: f64,
    pub axial_rad: Stereo<f64>,
}

/// Lower and upper bound of each joint, in degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    pub tilt_deg: [f64; 2],
    pub version_deg: [f64; 2],
    pub vergence_deg: [f64; 2],
}

impl JointAngles {
    pub fn new(tilt_deg: f64, version_deg: f64, vergence_deg: f64) -> Self {
        Self {
            tilt_deg,
            version_deg,
            vergence_deg,
        }
    }

    pub fn as_array(&self) -> [f64; 3] {
        [self.tilt_deg, self.version_deg, self.vergence_deg]
    }

    pub fn from_array([tilt_deg, version_deg, vergence_deg]: [f64; 3]) -> Self {
        Self::new(tilt_deg, version_deg, vergence_deg)
    }

    pub fn is_finite(&self) -> bool {
        self.as_array().iter().all(|v| v.is_finite())
    }

    /// Eq. 1 inverted: `θa,l = −θvs − θvg/2`, `θa,r = −θvs + θvg/2`.
    pub fn to_eye_angles(&self) -> EyeAngles {
        let version_rad = self.version_deg.to_radians();
        let vergence_rad = self.vergence_deg.to_radians();
        EyeAngles {
            tilt_rad: self.tilt_deg.to_radians(),
            axial_rad: Stereo::new(
                -version_rad - vergence_rad / 2.0,
                -version_rad + vergence_rad / 2.0,
            ),
        }
    }

    /// Linear interpolation between two readings (`s` = 0 gives `self`).
    pub fn lerp(&self, other: &Self, s: f64) -> Self {
        let [a, b] = [self.as_array(), other.as_array()];
        Self::from_array([0, 1, 2].map(|i| a[i] + (b[i] - a[i]) * s))
    }
}

impl EyeAngles {
    /// Eq. 1: `θvg = θa,r − θa,l`, `θvs = −(θa,r + θa,l)/2`.
    pub fn to_joint_angles(&self) -> JointAngles {
        let (l, r) = (self.axial_rad.left, self.axial_rad.right);
        JointAngles {
            tilt_deg: self.tilt_rad.to_degrees(),
            version_deg: (-(r + l) / 2.0).to_degrees(),
            vergence_deg: (r - l).to_degrees(),
        }
    }

    pub fn axial(&self, eye: Eye) -> f64 {
        self.axial_rad[eye]
    }
}

impl JointVelocities {
    pub const ZERO: Self = Self {
        tilt_deg_s: 0.0,
        version_deg_s: 0.0,
        vergence_deg_s: 0.0,
    };

    pub fn new(tilt_deg_s: f64, version_deg_s: f64, vergence_deg_s: f64) -> Self {
        Self {
            tilt_deg_s,
            version_deg_s,
            vergence_deg_s,
        }
    }

    pub fn as_array(&self) -> [f64; 3] {
        [self.tilt_deg_s, self.version_deg_s, self.vergence_deg_s]
    }

    pub fn from_array([t, vs, vg]: [f64; 3]) -> Self {
        Self::new(t, vs, vg)
    }

    /// Eqs. 6-8 from per-eye image rates in rad/s: `θ̇t = (φ̇t,r + φ̇t,l)/2`,
    /// `θ̇vs = −(φ̇a,r + φ̇a,l)/2`, `θ̇vg = φ̇a,r − φ̇a,l`.
    pub fn from_eye_rates(tilt_rad_s: Stereo<f64>, axial_rad_s: Stereo<f64>) -> Self {
        Self {
            tilt_deg_s: ((tilt_rad_s.right + tilt_rad_s.left) / 2.0).to_degrees(),
            version_deg_s: (-(axial_rad_s.right + axial_rad_s.left) / 2.0).to_degrees(),
            vergence_deg_s: (axial_rad_s.right - axial_rad_s.left).to_degrees(),
        }
    }

    /// The largest absolute joint velocity.
    pub fn max_abs(&self) -> f64 {
        self.as_array().iter().fold(0.0, |m, v| m.max(v.abs()))
    }
}

impl JointLimits {
    pub fn as_array(&self) -> [[f64; 2]; 3] {
        [self.tilt_deg, self.version_deg, self.vergence_deg]
    }

    /// Clamps each joint into its range.
    pub fn clamp(&self, q: JointAngles) -> JointAngles {
        let lim = self.as_array();
        let a = q.as_array();
        JointAngles::from_array([0, 1, 2].map(|i| a[i].clamp(lim[i][0], lim[i][1])))
    }

    pub fn contains(&self, q: &JointAngles) -> bool {
        let lim = self.as_array();
        let a = q.as_array();
        (0..3).all(|i| a[i] >= lim[i][0] && a[i] <= lim[i][1])
    }

    /// The part of both ranges that both allow; `None` where they do not overlap.
    pub fn intersect(&self, other: &JointLimits) -> Option<JointLimits> {
        let (a, b) = (self.as_array(), other.as_array());
        let r = [0, 1, 2].map(|i| [a[i][0].max(b[i][0]), a[i][1].min(b[i][1])]);
        r.iter().all(|[lo, hi]| lo <= hi).then(|| JointLimits {
            tilt_deg: r[0],
            version_deg: r[1],
            vergence_deg: r[2],
        })
    }
}
