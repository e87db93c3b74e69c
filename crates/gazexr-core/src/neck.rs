//! The operator's head and the robot's neck (shared/DESIGN.md §8): the
//! head's angles, the neck's chain, the retargeting from one to the other,
//! the neck's velocity law, and the eye rates that hold each camera's
//! direction while the neck moves.
//!
//! Frames: w, the operator's room (OpenXR LOCAL, y up, −z ahead); b, the
//! robot's torso, mapped onto w by the reference orientation `wRb = wRh0`.
//! Signs as the eyes' (§1): yaw + = left, pitch + = up, roll + = left ear
//! down (about +z, which points backward).
//!
//! - Head: `wRh = wRb · Ry(yaw) · Rx(pitch) · Rz(roll)`.
//! - Neck: `bRn = Rx(pitch_n) · Rz(roll_n) · Ry(yaw_n)` (iCub's chain from
//!   the torso up: neck_pitch, neck_roll, neck_yaw).
//! - Each eye camera: `bRe = bRn · Rx(θt) · Ry(θa,e)`.
//!
//! The decompositions are glam's Euler conversions (`EulerRot::YXZ` is
//! `Ry·Rx·Rz`, `EulerRot::XZY` is `Rx·Rz·Ry`); the tests check them against
//! matrix products written out by hand.

use glam::{DQuat, DVec3, EulerRot};

use crate::joints::{EyeAngles, JointVelocities};
use crate::saturation::saturate_deg_s;
use crate::stereo::{Eye, Stereo};

/// The operator's head relative to the reference orientation, degrees.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HeadAngles {
    pub yaw_deg: f64,
    pub pitch_deg: f64,
    pub roll_deg: f64,
}

/// The robot's neck joints in gazexr's signs, degrees.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NeckAngles {
    pub pitch_deg: f64,
    pub roll_deg: f64,
    pub yaw_deg: f64,
}

/// Velocities of the neck joints, degrees per second.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NeckVelocities {
    pub pitch_deg_s: f64,
    pub roll_deg_s: f64,
    pub yaw_deg_s: f64,
}

impl NeckVelocities {
    pub const ZERO: Self = Self {
        pitch_deg_s: 0.0,
        roll_deg_s: 0.0,
        yaw_deg_s: 0.0,
    };
}

/// Lower and upper bound of each neck joint, degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NeckLimits {
    pub pitch_deg: [f64; 2],
    pub roll_deg: [f64; 2],
    pub yaw_deg: [f64; 2],
}

impl Default for NeckLimits {
    /// iCub3-like: pitch ±30°, roll ±20°, yaw ±45°.
    fn default() -> Self {
        Self {
            pitch_deg: [-30.0, 30.0],
            roll_deg: [-20.0, 20.0],
            yaw_deg: [-45.0, 45.0],
        }
    }
}

impl HeadAngles {
    /// `Ry(yaw) · Rx(pitch) · Rz(roll)`.
    pub fn rotation(&self) -> DQuat {
        DQuat::from_euler(
            EulerRot::YXZ,
            self.yaw_deg.to_radians(),
            self.pitch_deg.to_radians(),
            self.roll_deg.to_radians(),
        )
    }

    pub fn from_rotation(q: DQuat) -> Self {
        let (yaw, pitch, roll) = q.to_euler(EulerRot::YXZ);
        Self {
            yaw_deg: yaw.to_degrees(),
            pitch_deg: pitch.to_degrees(),
            roll_deg: roll.to_degrees(),
        }
    }
}

impl NeckAngles {
    /// `Rx(pitch) · Rz(roll) · Ry(yaw)`.
    pub fn rotation(&self) -> DQuat {
        DQuat::from_euler(
            EulerRot::XZY,
            self.pitch_deg.to_radians(),
            self.roll_deg.to_radians(),
            self.yaw_deg.to_radians(),
        )
    }

    pub fn from_rotation(q: DQuat) -> Self {
        let (pitch, roll, yaw) = q.to_euler(EulerRot::XZY);
        Self {
            pitch_deg: pitch.to_degrees(),
            roll_deg: roll.to_degrees(),
            yaw_deg: yaw.to_degrees(),
        }
    }

    /// Each joint within its limits.
    pub fn clamped(self, limits: &NeckLimits) -> Self {
        // max/min, not clamp: bounds from a config never panic (NaN, lo > hi).
        let clamp = |x: f64, [lo, hi]: [f64; 2]| x.max(lo).min(hi);
        Self {
            pitch_deg: clamp(self.pitch_deg, limits.pitch_deg),
            roll_deg: clamp(self.roll_deg, limits.roll_deg),
            yaw_deg: clamp(self.yaw_deg, limits.yaw_deg),
        }
    }

    /// The angles after moving at `v` for `dt_s`.
    pub fn advanced(self, v: NeckVelocities, dt_s: f64) -> Self {
        Self {
            pitch_deg: self.pitch_deg + v.pitch_deg_s * dt_s,
            roll_deg: self.roll_deg + v.roll_deg_s * dt_s,
            yaw_deg: self.yaw_deg + v.yaw_deg_s * dt_s,
        }
    }

    pub fn as_array(&self) -> [f64; 3] {
        [self.pitch_deg, self.roll_deg, self.yaw_deg]
    }

    pub fn is_finite(&self) -> bool {
        self.as_array().iter().all(|x| x.is_finite())
    }

    /// `self + s·(other − self)`, joint by joint.
    pub fn lerp(&self, other: &Self, s: f64) -> Self {
        let (a, b) = (self.as_array(), other.as_array());
        let [pitch_deg, roll_deg, yaw_deg] = std::array::from_fn(|k| a[k] + s * (b[k] - a[k]));
        Self {
            pitch_deg,
            roll_deg,
            yaw_deg,
        }
    }
}

impl NeckVelocities {
    pub fn as_array(&self) -> [f64; 3] {
        [self.pitch_deg_s, self.roll_deg_s, self.yaw_deg_s]
    }

    pub fn max_abs(&self) -> f64 {
        self.as_array().iter().fold(0.0, |m, v| m.max(v.abs()))
    }
}

/// How far a quaternion's norm may be off 1 and still be taken for a
/// rotation (a runtime's float rounding is far inside this).
const UNIT_TOLERANCE: f64 = 1e-3;

/// `q` as a unit rotation, or `None` where it is not one: non-finite, or
/// a norm off 1 by more than [`UNIT_TOLERANCE`].
pub fn as_rotation(q: DQuat) -> Option<DQuat> {
    let norm = q.length();
    (q.is_finite() && (norm - 1.0).abs() <= UNIT_TOLERANCE).then(|| q / norm)
}

/// The operator's head relative to the reference, `wRb⁻¹ · wRh`, or `None`
/// where either orientation is not a rotation.
pub fn head_relative(reference: DQuat, now: DQuat) -> Option<DQuat> {
    Some((as_rotation(reference)?.inverse() * as_rotation(now)?).normalize())
}

/// The desired neck: the head's relative rotation re-expressed in the
/// neck's chain, each joint clamped to its limits.
pub fn retarget(head_relative: DQuat, limits: &NeckLimits) -> NeckAngles {
    NeckAngles::from_rotation(head_relative).clamped(limits)
}

/// The neck's velocity law: `v = k·(q* − q)` per joint through the tanh
/// saturation (§3.6) with the neck's own `vmax`. Non-finite angles give zero.
pub fn neck_command(
    target: NeckAngles,
    measured: NeckAngles,
    limits: &NeckLimits,
    gain_per_s: f64,
    max_velocity_deg_s: f64,
    saturation_gain_per_deg: f64,
) -> NeckVelocities {
    let bounds = [limits.pitch_deg, limits.roll_deg, limits.yaw_deg];
    let (t, q) = (target.as_array(), measured.as_array());
    if t.iter().chain(&q).any(|x| !x.is_finite()) {
        return NeckVelocities::ZERO;
    }
    let v: [f64; 3] = std::array::from_fn(|k| {
        let wanted = (gain_per_s * (t[k] - q[k]))
            .max(-max_velocity_deg_s)
            .min(max_velocity_deg_s);
        saturate_deg_s(
            wanted,
            q[k],
            bounds[k],
            max_velocity_deg_s,
            saturation_gain_per_deg,
        )
    });
    NeckVelocities {
        pitch_deg_s: v[0],
        roll_deg_s: v[1],
        yaw_deg_s: v[2],
    }
}

/// Refuses head orientations that turned faster than a head can since the
/// last one taken (a tracker's 180° flip, a glitch): the tick gets no head
/// sample, so the neck gets zero velocity, not a swing at full speed. A
/// pose held for [`HeadGate::REANCHOR_S`] is taken as the new truth.
#[derive(Debug, Clone)]
pub struct HeadGate {
    max_speed_deg_s: f64,
    taken: Option<(f64, DQuat)>,
    /// The first refused pose of the current run of refusals.
    refused: Option<(f64, DQuat)>,
    pub refusals: u64,
}

impl HeadGate {
    /// A refused pose that stays within this of itself this long is taken.
    pub const REANCHOR_S: f64 = 0.25;
    /// Slack on top of the speed bound (tracker noise at a high rate).
    const SLACK_DEG: f64 = 2.0;

    pub fn new(max_speed_deg_s: f64) -> Self {
        Self {
            max_speed_deg_s,
            taken: None,
            refused: None,
            refusals: 0,
        }
    }

    /// `relative` (the head relative to the reference) at `t_s`, if taken.
    pub fn admit(&mut self, t_s: f64, relative: DQuat) -> Option<DQuat> {
        let relative = as_rotation(relative)?;
        if !t_s.is_finite() {
            return None;
        }
        let Some((t0, q0)) = self.taken else {
            self.taken = Some((t_s, relative));
            return Some(relative);
        };
        let turned_deg = q0.angle_between(relative).to_degrees();
        let allowed_deg = self.max_speed_deg_s * (t_s - t0).max(0.0) + Self::SLACK_DEG;
        if turned_deg <= allowed_deg {
            self.taken = Some((t_s, relative));
            self.refused = None;
            return Some(relative);
        }
        self.refusals += 1;
        match self.refused {
            Some((t_r, q_r)) if q_r.angle_between(relative).to_degrees() <= Self::SLACK_DEG => {
                if t_s - t_r >= Self::REANCHOR_S {
                    // Not a glitch: the head is there. Taken from now on,
                    // but this tick still moves nothing.
                    self.taken = Some((t_s, relative));
                    self.refused = None;
                }
            }
            _ => self.refused = Some((t_s, relative)),
        }
        None
    }
}

/// An eye camera's forward axis in its own frame.
const FORWARD: DVec3 = DVec3::new(0.0, 0.0, -1.0);

/// The camera of `eye` relative to the neck, `Rx(θt) · Ry(θa,e)`.
fn eye_in_neck(eyes: &EyeAngles, eye: Eye) -> DQuat {
    DQuat::from_rotation_x(eyes.tilt_rad) * DQuat::from_rotation_y(eyes.axial_rad[eye])
}

/// The tilt and axial angles that point a camera along `dir` (in the
/// neck's frame): `Rx(t)·Ry(a)·(0,0,−1) = (−sin a, sin t·cos a, −cos t·cos a)`.
fn angles_toward(dir: DVec3) -> (f64, f64) {
    let axial = (-dir.x).clamp(-1.0, 1.0).asin();
    let tilt = dir.y.atan2(-dir.z);
    (tilt, axial)
}

/// The eye rates that keep each camera's direction in the torso frame b
/// where it is while the neck moves at `neck_v` for one tick of `dt_s`
/// (the vestibulo-ocular reflex), from the chain itself. Tilt is common to
/// both eyes, so it takes their mean; roll, which the eyes cannot undo, is
/// left. Zero for a tick that is not positive and finite.
pub fn counter_rotation(
    neck: NeckAngles,
    neck_v: NeckVelocities,
    eyes: &EyeAngles,
    dt_s: f64,
) -> JointVelocities {
    // A still neck needs nothing (exactly: no rounding residue moves the eyes).
    if !(dt_s > 0.0 && dt_s.is_finite()) || neck_v == NeckVelocities::ZERO {
        return JointVelocities::default();
    }
    let (now, next) = (neck.rotation(), neck.advanced(neck_v, dt_s).rotation());
    let needed = Stereo::from_fn(|eye| {
        let dir_b = now * eye_in_neck(eyes, eye) * FORWARD;
        angles_toward(next.inverse() * dir_b)
    });
    let tilt_rate = ((needed.left.0 + needed.right.0) / 2.0 - eyes.tilt_rad) / dt_s;
    let axial_rate = Stereo::from_fn(|eye| (needed[eye].1 - eyes.axial_rad[eye]) / dt_s);
    let (l, r) = (axial_rate.left, axial_rate.right);
    let v = JointVelocities {
        tilt_deg_s: tilt_rate.to_degrees(),
        // §1: version = −(θa,r + θa,l)/2, vergence = θa,r − θa,l.
        version_deg_s: (-(r + l) / 2.0).to_degrees(),
        vergence_deg_s: (r - l).to_degrees(),
    };
    let finite = [v.tilt_deg_s, v.version_deg_s, v.vergence_deg_s]
        .iter()
        .all(|x| x.is_finite());
    if finite {
        v
    } else {
        JointVelocities::default()
    }
}
