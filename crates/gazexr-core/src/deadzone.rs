//! The per-eye dead zone with hysteresis (docs/design.md §3.3, eq. 4).
//!
//! HOLD outputs zero and keeps the image still; it releases to MOVE only
//! after the hit has stayed outside the release circle for the release time,
//! and MOVE falls back to HOLD inside the dead-zone circle.

use glam::DVec2;
use serde::{Deserialize, Serialize};

/// Slack on time comparisons, so that `T` measured on a tick grid of
/// binary fractions is reached on the tick it should be.
const TIME_EPSILON_S: f64 = 1e-9;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeadZoneParams {
    /// `d`: radius of the dead-zone circle on the quad.
    pub radius_m: f64,
    /// The release circle's radius is `d + offset`.
    pub release_offset_m: f64,
    /// `T`: how long the hit must stay outside the release circle.
    pub release_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DeadZoneState {
    Hold,
    Move,
}

/// One eye's dead-zone state machine.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeadZone {
    params: DeadZoneParams,
    state: DeadZoneState,
    /// When the hit last went outside the release circle (while in HOLD).
    outside_since_s: Option<f64>,
}

impl DeadZone {
    pub fn new(params: DeadZoneParams) -> Self {
        Self {
            params,
            state: DeadZoneState::Hold,
            outside_since_s: None,
        }
    }

    pub fn state(&self) -> DeadZoneState {
        self.state
    }

    pub fn params(&self) -> &DeadZoneParams {
        &self.params
    }

    /// New circles and release time, the state kept (tuned while running).
    pub fn set_params(&mut self, params: DeadZoneParams) {
        self.params = params;
    }

    pub fn release_radius_m(&self) -> f64 {
        self.params.radius_m + self.params.release_offset_m
    }

    /// In HOLD with the timer running: the time left before release at `t_s`.
    pub fn release_remaining_s(&self, t_s: f64) -> Option<f64> {
        match (self.state, self.outside_since_s) {
            (DeadZoneState::Hold, Some(since)) => {
                Some((self.params.release_s - (t_s - since)).max(0.0))
            }
            _ => None,
        }
    }

    /// Advances the state with this tick's hit (`None`: no hit) and returns
    /// the dead-zoned point `p̄` (zero in HOLD or without a hit).
    pub fn update(&mut self, t_s: f64, hit_m: Option<DVec2>) -> DVec2 {
        let Some(p) = hit_m.filter(|p| p.is_finite()) else {
            self.outside_since_s = None;
            return DVec2::ZERO;
        };
        let distance_m = p.length();
        match self.state {
            DeadZoneState::Hold => {
                if distance_m > self.release_radius_m() {
                    let since = *self.outside_since_s.get_or_insert(t_s);
                    if t_s - since + TIME_EPSILON_S >= self.params.release_s {
                        self.state = DeadZoneState::Move;
                        self.outside_since_s = None;
                    }
                } else {
                    self.outside_since_s = None;
                }
            }
            DeadZoneState::Move => {
                if distance_m <= self.params.radius_m {
                    self.state = DeadZoneState::Hold;
                }
            }
        }
        match self.state {
            DeadZoneState::Hold => DVec2::ZERO,
            DeadZoneState::Move => apply(self.params.radius_m, p),
        }
    }
}

/// Eq. 4: `p̄ = max(1 − d/‖p‖, 0)·p`.
pub fn apply(radius_m: f64, p: DVec2) -> DVec2 {
    let distance_m = p.length();
    if distance_m <= radius_m || distance_m == 0.0 {
        return DVec2::ZERO;
    }
    (1.0 - radius_m / distance_m) * p
}
