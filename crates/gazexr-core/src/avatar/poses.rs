//! A tracked pose on its way to a lab's modules (DESIGN §10): a glitch
//! held back by the jump filter, the last pose republished while tracking
//! is lost and dropped after a while, and the root frame aligned to the
//! head. Times are the caller's seconds; nothing here reads a clock.

use glam::{DQuat, DVec3};

/// A pose in its parent, with the velocities the runtime gave with it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackedPose {
    pub position_m: DVec3,
    pub rotation: DQuat,
    /// In the parent, where the runtime said.
    pub linear_m_s: Option<DVec3>,
    pub angular_rad_s: Option<DVec3>,
}

impl TrackedPose {
    /// A pose without velocities.
    pub fn at(position_m: DVec3, rotation: DQuat) -> Self {
        Self {
            position_m,
            rotation,
            linear_m_s: None,
            angular_rad_s: None,
        }
    }

    /// Whether every number in it is finite and the rotation a unit quaternion.
    pub fn is_sane(&self) -> bool {
        self.position_m.is_finite()
            && self.rotation.is_finite()
            && (self.rotation.length() - 1.0).abs() < 1e-3
    }
}

/// The jump filter's settings (the device's `pose_check_*`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JumpChecks {
    /// Farther than this from where the last pose would have moved to in a
    /// period is a jump.
    pub max_distance_m: f64,
    /// Turned more than this from where the last would have turned is one.
    pub max_angle_rad: f64,
    /// The span the prediction covers for a device's first pose; after it,
    /// the time since its last pose (frames a slow publisher skipped are
    /// not jumps).
    pub period_s: f64,
    /// After jumps for this long the pose converges to the measured one...
    pub expiration_s: f64,
    /// ... by this share a frame ...
    pub convergence_ratio: f64,
    /// ... and after this much longer it is the measured one.
    pub max_convergence_s: f64,
}

impl Default for JumpChecks {
    fn default() -> Self {
        Self {
            max_distance_m: 0.1,
            max_angle_rad: 0.5,
            period_s: 0.011,
            expiration_s: 5.0,
            convergence_ratio: 0.05,
            max_convergence_s: 3.0,
        }
    }
}

/// The jump filter of one tracked device: a pose that jumps from the last
/// one passed (moved on by its velocity for the time since it was measured)
/// is held at that last one; jumps that last past `expiration_s` converge to the measurement,
/// and past `max_convergence_s` more the filter starts over from it.
#[derive(Debug, Clone)]
pub struct JumpFilter {
    checks: JumpChecks,
    last: Option<TrackedPose>,
    /// When `last` was measured.
    last_s: Option<f64>,
    last_unjumped_s: f64,
}

impl JumpFilter {
    pub fn new(checks: JumpChecks) -> Self {
        Self {
            checks,
            last: None,
            last_s: None,
            last_unjumped_s: f64::NEG_INFINITY,
        }
    }

    /// The pose to pass on for `input` measured at `t_s`.
    pub fn filter(&mut self, t_s: f64, input: TrackedPose) -> TrackedPose {
        let since_s = self.last_s.map(|l| t_s - l);
        self.last_s = Some(t_s);
        let Some(last) = self.last else {
            self.last = Some(input);
            self.last_unjumped_s = t_s;
            return input;
        };
        // The time the last pose moves on for: since it was measured (at
        // most a second; a clock going back is none).
        let span_s = since_s.map_or(self.checks.period_s, |s| s.clamp(0.0, 1.0));
        let (moved, turned) = (
            self.position_jumped(&last, &input, span_s),
            self.rotation_jumped(&last, &input, span_s),
        );
        let mut share = 0.0;
        if !moved && !turned {
            self.last_unjumped_s = t_s;
        } else if t_s - self.last_unjumped_s > self.checks.expiration_s {
            share = self.checks.convergence_ratio;
        }
        let mut output = input;
        // Held (share 0) is the last pose exactly, not an interpolation's rounding of it.
        if moved {
            output.position_m = if share > 0.0 {
                last.position_m.lerp(input.position_m, share)
            } else {
                last.position_m
            };
        }
        if turned {
            output.rotation = if share > 0.0 {
                last.rotation.slerp(input.rotation, share)
            } else {
                last.rotation
            };
        }
        self.last = Some(output);
        if t_s - self.last_unjumped_s > self.checks.expiration_s + self.checks.max_convergence_s {
            // Long enough: the measurement is the truth now.
            self.last = None;
        }
        output
    }

    /// Forgets the last pose (the device was lost): the next one passes.
    pub fn reset(&mut self) {
        self.last = None;
        self.last_s = None;
    }

    fn position_jumped(&self, last: &TrackedPose, input: &TrackedPose, span_s: f64) -> bool {
        // Without a velocity the last pose stands still for the prediction
        // (the device assumes a jump; a still prediction is kinder to a
        // runtime that never gives velocities).
        let v = last
            .linear_m_s
            .filter(|v| v.is_finite())
            .unwrap_or(DVec3::ZERO);
        let expected = last.position_m + span_s * v;
        expected.distance(input.position_m) > self.checks.max_distance_m
    }

    fn rotation_jumped(&self, last: &TrackedPose, input: &TrackedPose, span_s: f64) -> bool {
        let w = last
            .angular_rad_s
            .filter(|w| w.is_finite())
            .unwrap_or(DVec3::ZERO);
        let turn = if w.length() > 1e-15 {
            DQuat::from_axis_angle(w.normalize(), w.length() * span_s)
        } else {
            DQuat::IDENTITY
        };
        let expected = turn * last.rotation;
        expected.angle_between(input.rotation) > self.checks.max_angle_rad
    }
}

/// What to publish of one device this frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Held {
    /// Its pose now.
    Fresh(TrackedPose),
    /// It is not tracked now: its last pose again.
    Last(TrackedPose),
    /// Nothing (never tracked, or lost for longer than the timeout).
    Gone,
}

/// A device's last pose held while its tracking is lost, and dropped after
/// `timeout_s` (the device's 30 s) until it is tracked again.
#[derive(Debug, Clone)]
pub struct PoseHold {
    timeout_s: f64,
    last: Option<TrackedPose>,
    lost_since_s: Option<f64>,
}

impl PoseHold {
    pub fn new(timeout_s: f64) -> Self {
        Self {
            timeout_s,
            last: None,
            lost_since_s: None,
        }
    }

    /// This frame's pose at `t_s`: `None` (or an insane pose) where it is
    /// not tracked now.
    pub fn step(&mut self, t_s: f64, pose: Option<TrackedPose>) -> Held {
        match pose.filter(TrackedPose::is_sane) {
            Some(p) => {
                self.last = Some(p);
                self.lost_since_s = None;
                Held::Fresh(p)
            }
            None => {
                let Some(last) = self.last else {
                    return Held::Gone;
                };
                let since = *self.lost_since_s.get_or_insert(t_s);
                if t_s - since > self.timeout_s {
                    self.last = None;
                    self.lost_since_s = None;
                    Held::Gone
                } else {
                    Held::Last(last)
                }
            }
        }
    }
}

/// `openxr_origin` in `openxr_origin_raw` aligned to the head
/// (`alignRootFrameToHeadset`): the head's position, and a rotation about
/// +y alone, so the new root stays level. The angle is the device's: the
/// Y angle `c = atan2(R₀₂, R₀₀)` of the head's rotation written as
/// `Rx(a)·Rz(b)·Ry(c)`, so a lab's frames land where the device put them
/// (for a pitched head it is not quite the heading of its forward axis).
/// `None` for a head that is not a sane pose.
pub fn root_aligned_to(head: &TrackedPose) -> Option<TrackedPose> {
    if !head.is_sane() {
        return None;
    }
    let r = glam::DMat3::from_quat(head.rotation.normalize());
    // Row 0 of R: the columns' x components.
    let yaw_rad = r.z_axis.x.atan2(r.x_axis.x);
    Some(TrackedPose::at(
        head.position_m,
        DQuat::from_rotation_y(yaw_rad),
    ))
}
