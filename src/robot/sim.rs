//! The simulated robot head: three velocity-controlled eye joints with
//! hard limits, a first-order velocity response, the firmware's velocity
//! watchdog, delayed commands and encoders, and two cameras that capture
//! at a fixed rate and deliver late (a long network link, in simulated
//! time). Deterministic: the same calls give the same answers.
//!
//! The head advances its physics lazily to the time of each call, in fixed
//! sub-steps, so the caller's clock is the only clock.

use std::collections::VecDeque;

use crate::config::SimConfig;
use gazexr_core::{EncoderHistory, Eye, JointAngles, JointLimits, JointVelocities};

use super::{CameraFrame, EncoderReading, Robot, RobotError};

/// Physics sub-step.
const STEP_S: f64 = 0.001;
/// How much state history the head keeps for delayed encoders and captures.
const HISTORY_S: f64 = 2.0;

#[derive(Debug, Clone)]
pub struct SimHead {
    params: SimConfig,
    /// `params.hard_limits`, as the joints use them.
    hard_limits: JointLimits,
    t_s: f64,
    angles: [f64; 3],
    velocity_deg_s: [f64; 3],
    /// The command the joints follow, once it has arrived.
    target_deg_s: [f64; 3],
    last_arrival_s: Option<f64>,
    /// Commands on their way: (arrival time, velocities).
    in_flight: VecDeque<(f64, JointVelocities)>,
    /// True joint angles over the last seconds.
    truth: EncoderHistory,
    next_capture: u64,
    /// Captured frames on their way: (arrival, capture, angles at capture).
    frames_in_flight: Vec<(f64, f64, JointAngles)>,
}

impl SimHead {
    /// A head at rest at `initial`, as if it had been there for a while.
    pub fn new(params: &SimConfig, initial: JointAngles) -> Self {
        let hard_limits = params.hard_limits.to_joint_limits();
        let initial = hard_limits.clamp(initial);
        let mut truth = EncoderHistory::new(HISTORY_S);
        truth.push(-HISTORY_S, initial);
        truth.push(0.0, initial);
        Self {
            params: params.clone(),
            hard_limits,
            t_s: 0.0,
            angles: initial.as_array(),
            velocity_deg_s: [0.0; 3],
            target_deg_s: [0.0; 3],
            last_arrival_s: None,
            in_flight: VecDeque::new(),
            truth,
            next_capture: 0,
            frames_in_flight: Vec::new(),
        }
    }

    pub fn time_s(&self) -> f64 {
        self.t_s
    }

    /// The true joint angles now (what the encoders will say later).
    pub fn true_angles(&self) -> JointAngles {
        JointAngles::from_array(self.angles)
    }

    /// The true joint angles at a past time within the history.
    pub fn true_angles_at(&self, t_s: f64) -> JointAngles {
        self.truth
            .peek(t_s)
            .map_or(self.true_angles(), |(angles, _)| angles)
    }

    pub fn params(&self) -> &SimConfig {
        &self.params
    }

    /// Moves the head instantly (the operator's "re-centre"), at rest.
    pub fn reset_to(&mut self, angles: JointAngles) {
        let angles = self.hard_limits.clamp(angles);
        self.angles = angles.as_array();
        self.velocity_deg_s = [0.0; 3];
        self.target_deg_s = [0.0; 3];
        self.in_flight.clear();
        self.truth.push(self.t_s, angles);
    }

    /// Runs the physics up to `t_s` (never backwards).
    pub fn advance_to(&mut self, t_s: f64) {
        while self.t_s < t_s - 1e-12 {
            let h = STEP_S.min(t_s - self.t_s);
            self.deliver_commands();
            self.apply_watchdog();
            self.integrate(h);
            self.t_s += h;
            self.truth.push(self.t_s, self.true_angles());
            self.capture_frames();
        }
    }

    fn deliver_commands(&mut self) {
        while let Some(&(arrival_s, command)) = self.in_flight.front() {
            if arrival_s > self.t_s + 1e-12 {
                break;
            }
            self.in_flight.pop_front();
            let v = command.as_array();
            // The firmware refuses what it cannot trust.
            self.target_deg_s = v.map(|x| if x.is_finite() { x } else { 0.0 });
            self.last_arrival_s = Some(arrival_s);
        }
    }

    fn apply_watchdog(&mut self) {
        let fresh = self
            .last_arrival_s
            .is_some_and(|s| self.t_s - s < self.params.watchdog_s - 1e-12);
        if !fresh {
            self.target_deg_s = [0.0; 3];
        }
    }

    /// Exact first-order step toward the target velocity over `h`, then
    /// the hard stops.
    fn integrate(&mut self, h: f64) {
        let tau = self.params.joint_time_constant_s;
        let limits = self.hard_limits.as_array();
        for (i, [lo, hi]) in limits.into_iter().enumerate() {
            let (v0, target) = (self.velocity_deg_s[i], self.target_deg_s[i]);
            let (v1, moved) = if tau > 0.0 {
                let decay = (-h / tau).exp();
                (
                    target + (v0 - target) * decay,
                    target * h + (v0 - target) * tau * (1.0 - decay),
                )
            } else {
                (target, target * h)
            };
            let q = self.angles[i] + moved;
            if q < lo || q > hi {
                self.angles[i] = q.clamp(lo, hi);
                self.velocity_deg_s[i] = 0.0;
            } else {
                self.angles[i] = q;
                self.velocity_deg_s[i] = v1;
            }
        }
    }

    fn capture_frames(&mut self) {
        if self.params.camera_rate_hz <= 0.0 {
            return;
        }
        loop {
            // Half a frame in: the cameras free-run, not in step with the
            // control or display ticks (which would hide interpolation error).
            let capture_s = (self.next_capture as f64 + 0.5) / self.params.camera_rate_hz;
            if capture_s > self.t_s + 1e-12 {
                break;
            }
            let jitter_s = self.params.video_jitter_s * unit_hash(self.next_capture);
            let arrival_s = capture_s + self.params.video_delay_s + jitter_s;
            let angles = self.true_angles_at(capture_s);
            self.frames_in_flight.push((arrival_s, capture_s, angles));
            self.next_capture += 1;
        }
    }
}

/// A deterministic number in [0, 1) for frame `n` (splitmix64).
fn unit_hash(n: u64) -> f64 {
    let mut z = n.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

impl Robot for SimHead {
    fn read_encoders(&mut self, now_s: f64) -> Result<Option<EncoderReading>, RobotError> {
        self.advance_to(now_s);
        let t_s = now_s - self.params.encoder_delay_s;
        Ok(Some(EncoderReading {
            t_s,
            angles: self.true_angles_at(t_s),
        }))
    }

    fn send_velocities(&mut self, now_s: f64, command: JointVelocities) -> Result<(), RobotError> {
        self.advance_to(now_s);
        self.in_flight
            .push_back((now_s + self.params.command_delay_s, command));
        Ok(())
    }

    fn poll_frames(&mut self, now_s: f64) -> Result<Vec<CameraFrame>, RobotError> {
        self.advance_to(now_s);
        let (mut arrived, waiting): (Vec<_>, Vec<_>) = self
            .frames_in_flight
            .drain(..)
            .partition(|(arrival_s, _, _)| *arrival_s <= now_s + 1e-12);
        self.frames_in_flight = waiting;
        arrived.sort_by(|a, b| a.0.total_cmp(&b.0));
        Ok(arrived
            .into_iter()
            .flat_map(|(arrival_t_s, capture_t_s, angles)| {
                Eye::BOTH.map(|eye| CameraFrame {
                    eye,
                    capture_t_s,
                    arrival_t_s,
                    angles_at_capture: Some(angles),
                    image: None,
                })
            })
            .collect())
    }

    fn stop(&mut self, now_s: f64) -> Result<(), RobotError> {
        self.send_velocities(now_s, JointVelocities::ZERO)
    }

    fn recentre(&mut self) -> bool {
        self.reset_to(JointAngles::default());
        true
    }
}
