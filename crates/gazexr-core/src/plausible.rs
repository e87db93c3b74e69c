//! Whether an encoder reading can be the head's (docs/design.md §9.7): a
//! reading far beyond the joints' limits, or one that jumped faster than an
//! eye can turn, is not trusted to steer by. The saturation would push back
//! from beyond a limit at full speed; such a reading must move nothing.

use super::joints::{JointAngles, JointLimits};

/// The rule's two numbers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plausibility {
    /// How far beyond a joint's limit a reading may lie.
    pub margin_deg: f64,
    /// The fastest a joint can turn between two readings.
    pub max_speed_deg_s: f64,
}

impl Default for Plausibility {
    /// 5° beyond a limit; 600°/s, 30 times what gazexr commands by default
    /// (`control.max_velocity_deg_s` 20) and at most its 200°/s ceiling's triple.
    fn default() -> Self {
        Self {
            margin_deg: 5.0,
            max_speed_deg_s: 600.0,
        }
    }
}

/// Why a reading is not trusted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Implausible {
    Beyond {
        joint: &'static str,
        value_deg: f64,
        limits_deg: [f64; 2],
    },
    Jump {
        joint: &'static str,
        speed_deg_s: f64,
    },
}

impl std::fmt::Display for Implausible {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Implausible::Beyond {
                joint,
                value_deg,
                limits_deg: [lo, hi],
            } => write!(
                f,
                "{joint} reads {value_deg:.2}°, beyond its limits [{lo}, {hi}]"
            ),
            Implausible::Jump { joint, speed_deg_s } => {
                write!(f, "{joint} jumped at {speed_deg_s:.0}°/s")
            }
        }
    }
}

const NAMES: [&str; 3] = ["tilt", "version", "vergence"];

impl Plausibility {
    /// Checks `reading` (taken at `t_s`) against `limits` and, when given,
    /// the previous reading (taken at its own time). Non-finite readings are
    /// the controller's to refuse; they pass here.
    pub fn check(
        &self,
        limits: &JointLimits,
        previous: Option<(f64, JointAngles)>,
        t_s: f64,
        reading: &JointAngles,
    ) -> Result<(), Implausible> {
        let q = reading.as_array();
        for (i, [lo, hi]) in limits.as_array().into_iter().enumerate() {
            if q[i] < lo - self.margin_deg || q[i] > hi + self.margin_deg {
                return Err(Implausible::Beyond {
                    joint: NAMES[i],
                    value_deg: q[i],
                    limits_deg: [lo, hi],
                });
            }
        }
        let Some((before_s, before)) = previous else {
            return Ok(());
        };
        // Two readings of one instant may differ only by nothing; a
        // millisecond floor keeps the speed finite.
        let dt_s = (t_s - before_s).abs().max(1e-3);
        let p = before.as_array();
        for i in 0..3 {
            let speed_deg_s = (q[i] - p[i]).abs() / dt_s;
            if speed_deg_s > self.max_speed_deg_s {
                return Err(Implausible::Jump {
                    joint: NAMES[i],
                    speed_deg_s,
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> JointLimits {
        JointLimits {
            tilt_deg: [-20.0, 20.0],
            version_deg: [-25.0, 25.0],
            vergence_deg: [0.0, 10.0],
        }
    }

    #[test]
    fn beyond_the_margin_and_jumps_are_refused() {
        let p = Plausibility::default();
        let at = |t, v| JointAngles::new(t, v, 2.0);
        assert!(p.check(&limits(), None, 0.0, &at(24.9, 0.0)).is_ok());
        // The impostor: tilt 30° against a 20° limit.
        assert!(matches!(
            p.check(&limits(), None, 0.0, &at(30.0, 0.0)),
            Err(Implausible::Beyond { joint: "tilt", .. })
        ));
        // 0 → 15° in 10 ms is 1500°/s.
        let before = Some((1.0, at(0.0, 0.0)));
        assert!(matches!(
            p.check(&limits(), before, 1.01, &at(15.0, 0.0)),
            Err(Implausible::Jump { joint: "tilt", .. })
        ));
        // 20°/s, what gazexr commands at most by default, passes.
        assert!(p.check(&limits(), before, 1.01, &at(0.2, 0.0)).is_ok());
        // The same instant read twice, unchanged, passes.
        assert!(p.check(&limits(), before, 1.0, &at(0.0, 0.0)).is_ok());
        // NaN is not refused here (the controller zeroes it).
        assert!(p.check(&limits(), before, 1.01, &at(f64::NAN, 0.0)).is_ok());
    }
}
