//! The simulated robot head: three velocity-controlled eye joints on a
//! three-joint neck (DESIGN §8) and an eyelid over both cameras (§9), each with hard limits, a first-order velocity response, the firmware's velocity
//! watchdog, delayed commands and encoders, and two cameras that capture
//! at a fixed rate and deliver late (a long network link, in simulated
//! time). Deterministic: the same calls give the same answers.
//!
//! The head advances its physics lazily to the time of each call, in fixed
//! sub-steps, so the caller's clock is the only clock.

use std::collections::VecDeque;

use crate::config::SimConfig;
use gazexr_core::{
    EncoderHistory, Eye, JointAngles, JointLimits, JointReading, JointVelocities, NeckAngles,
    NeckVelocities,
};

use super::{CameraFrame, EncoderReading, Robot, RobotError};

/// Physics sub-step.
const STEP_S: f64 = 0.001;
/// How much state history the head keeps for delayed encoders and captures.
const HISTORY_S: f64 = 2.0;

/// Joints 0-2 are the eyes (tilt, version, vergence), 3-5 the neck
/// (pitch, roll, yaw).
const JOINTS: usize = 6;

/// Every joint's angle at one moment.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Posture {
    eyes: JointAngles,
    neck: NeckAngles,
    /// How closed the eyelid is: 0 open, 1 shut.
    eyelid_closed: f64,
}

impl Posture {
    fn from_array(q: [f64; JOINTS]) -> Self {
        Self {
            eyes: JointAngles::from_array([q[0], q[1], q[2]]),
            neck: NeckAngles {
                pitch_deg: q[3],
                roll_deg: q[4],
                yaw_deg: q[5],
            },
            eyelid_closed: 0.0,
        }
    }

    fn as_array(&self) -> [f64; JOINTS] {
        let (e, n) = (self.eyes.as_array(), self.neck.as_array());
        [e[0], e[1], e[2], n[0], n[1], n[2]]
    }
}

impl JointReading for Posture {
    fn is_finite(&self) -> bool {
        self.eyes.is_finite() && self.neck.is_finite() && self.eyelid_closed.is_finite()
    }
    fn lerp(&self, other: &Self, s: f64) -> Self {
        Self {
            eyes: self.eyes.lerp(&other.eyes, s),
            neck: self.neck.lerp(&other.neck, s),
            eyelid_closed: self.eyelid_closed + (other.eyelid_closed - self.eyelid_closed) * s,
        }
    }
}

/// A command on its way: to the eyes' joints, to the neck's, or the
/// eyelid's position.
#[derive(Debug, Clone, Copy)]
enum Command {
    Eyes(JointVelocities),
    Neck(NeckVelocities),
    Eyelid(f64),
}

impl Command {
    /// The first joint it drives, and its three velocities; `None` for the eyelid.
    fn joints(&self) -> Option<(usize, [f64; 3])> {
        match self {
            Command::Eyes(v) => Some((0, v.as_array())),
            Command::Neck(v) => Some((3, v.as_array())),
            Command::Eyelid(_) => None,
        }
    }
}

#[derive(Debug, Clone)]
pub struct SimHead {
    params: SimConfig,
    /// `params.hard_limits`, as the joints use them.
    hard_limits: JointLimits,
    /// Each joint's [lower, upper] hard stop.
    stops_deg: [[f64; 2]; JOINTS],
    t_s: f64,
    angles: [f64; JOINTS],
    velocity_deg_s: [f64; JOINTS],
    /// The command the joints follow, once it has arrived.
    target_deg_s: [f64; JOINTS],
    /// When the last command reached the eyes, and the neck: each has
    /// the firmware's watchdog.
    last_arrival_s: [Option<f64>; 2],
    /// Commands on their way: (arrival time, command).
    in_flight: VecDeque<(f64, Command)>,
    /// True joint angles over the last seconds.
    truth: EncoderHistory<Posture>,
    next_capture: u64,
    /// Captured frames on their way: (arrival, capture, posture at capture).
    frames_in_flight: Vec<(f64, f64, Posture)>,
    /// The eyelid (0 open, 1 shut) and the closedness it was last sent:
    /// a position servo with a first-order response and a top speed.
    eyelid_closed: f64,
    eyelid_target: f64,
}

impl SimHead {
    /// A head at rest at `initial`, as if it had been there for a while.
    pub fn new(params: &SimConfig, initial: JointAngles) -> Self {
        let hard_limits = params.hard_limits.to_joint_limits();
        let neck = params.hard_limits.to_neck_limits();
        let eyes = hard_limits.as_array();
        let stops_deg = [
            eyes[0],
            eyes[1],
            eyes[2],
            neck.pitch_deg,
            neck.roll_deg,
            neck.yaw_deg,
        ];
        let initial = Posture {
            eyes: hard_limits.clamp(initial),
            neck: NeckAngles::default(),
            eyelid_closed: 0.0,
        };
        let mut truth = EncoderHistory::new(HISTORY_S);
        truth.push(-HISTORY_S, initial);
        truth.push(0.0, initial);
        Self {
            params: params.clone(),
            hard_limits,
            stops_deg,
            t_s: 0.0,
            angles: initial.as_array(),
            velocity_deg_s: [0.0; JOINTS],
            target_deg_s: [0.0; JOINTS],
            last_arrival_s: [None; 2],
            in_flight: VecDeque::new(),
            truth,
            next_capture: 0,
            frames_in_flight: Vec::new(),
            eyelid_closed: 0.0,
            eyelid_target: 0.0,
        }
    }

    /// Every joint now, the eyelid with them.
    fn posture_now(&self) -> Posture {
        Posture {
            eyelid_closed: self.eyelid_closed,
            ..Posture::from_array(self.angles)
        }
    }

    /// How closed the eyelid truly is now.
    pub fn true_eyelid_closed(&self) -> f64 {
        self.eyelid_closed
    }

    pub fn time_s(&self) -> f64 {
        self.t_s
    }

    /// The true eye joint angles now (what the encoders will say later).
    pub fn true_angles(&self) -> JointAngles {
        Posture::from_array(self.angles).eyes
    }

    /// The true neck joint angles now.
    pub fn true_neck(&self) -> NeckAngles {
        Posture::from_array(self.angles).neck
    }

    /// The true eye joint angles at a past time within the history.
    pub fn true_angles_at(&self, t_s: f64) -> JointAngles {
        self.posture_at(t_s).eyes
    }

    /// The true neck joint angles at a past time within the history.
    pub fn true_neck_at(&self, t_s: f64) -> NeckAngles {
        self.posture_at(t_s).neck
    }

    fn posture_at(&self, t_s: f64) -> Posture {
        self.truth
            .peek(t_s)
            .map_or(self.posture_now(), |(posture, _)| posture)
    }

    pub fn params(&self) -> &SimConfig {
        &self.params
    }

    /// Moves the eyes instantly (the operator's "re-centre"), the neck
    /// straight, at rest.
    pub(crate) fn reset_to(&mut self, angles: JointAngles) {
        let posture = Posture {
            eyes: self.hard_limits.clamp(angles),
            neck: NeckAngles::default(),
            eyelid_closed: self.eyelid_closed,
        };
        self.angles = posture.as_array();
        self.velocity_deg_s = [0.0; JOINTS];
        self.target_deg_s = [0.0; JOINTS];
        self.in_flight.clear();
        self.truth.push(self.t_s, posture);
    }

    /// Runs the physics up to `t_s` (never backwards).
    pub fn advance_to(&mut self, t_s: f64) {
        while self.t_s < t_s - 1e-12 {
            let h = STEP_S.min(t_s - self.t_s);
            self.deliver_commands();
            self.apply_watchdog();
            self.integrate(h);
            self.move_eyelid(h);
            self.t_s += h;
            self.truth.push(self.t_s, self.posture_now());
            self.capture_frames();
        }
    }

    fn deliver_commands(&mut self) {
        while let Some(&(arrival_s, command)) = self.in_flight.front() {
            if arrival_s > self.t_s + 1e-12 {
                break;
            }
            self.in_flight.pop_front();
            let Some((first, v)) = command.joints() else {
                if let Command::Eyelid(closed) = command {
                    // The servo refuses what it cannot trust, and stops at its ends.
                    if closed.is_finite() {
                        self.eyelid_target = closed.clamp(0.0, 1.0);
                    }
                }
                continue;
            };
            // The firmware refuses what it cannot trust.
            for (k, x) in v.into_iter().enumerate() {
                self.target_deg_s[first + k] = if x.is_finite() { x } else { 0.0 };
            }
            self.last_arrival_s[first / 3] = Some(arrival_s);
        }
    }

    fn apply_watchdog(&mut self) {
        for (group, last) in self.last_arrival_s.into_iter().enumerate() {
            let fresh = last.is_some_and(|s| self.t_s - s < self.params.watchdog_s - 1e-12);
            if !fresh {
                self.target_deg_s[group * 3..group * 3 + 3].fill(0.0);
            }
        }
    }

    /// Exact first-order step toward the target velocity over `h`, then
    /// the hard stops.
    fn integrate(&mut self, h: f64) {
        let tau = self.params.joint_time_constant_s;
        for (i, [lo, hi]) in self.stops_deg.into_iter().enumerate() {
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

    /// The eyelid's exact first-order step toward its target over `h`, at
    /// most its top speed.
    fn move_eyelid(&mut self, h: f64) {
        let (tau, top) = (
            self.params.eyelid_time_constant_s,
            self.params.eyelid_max_rate_per_s,
        );
        let error = self.eyelid_target - self.eyelid_closed;
        let step = if tau > 0.0 {
            error * (1.0 - (-h / tau).exp())
        } else {
            error
        };
        let step = step.clamp(-top * h, top * h);
        self.eyelid_closed = (self.eyelid_closed + step).clamp(0.0, 1.0);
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
            let posture = self.posture_at(capture_s);
            self.frames_in_flight.push((arrival_s, capture_s, posture));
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
        let posture = self.posture_at(t_s);
        Ok(Some(EncoderReading {
            t_s,
            angles: posture.eyes,
            neck: Some(posture.neck),
        }))
    }

    fn send_velocities(&mut self, now_s: f64, command: JointVelocities) -> Result<(), RobotError> {
        self.advance_to(now_s);
        self.in_flight
            .push_back((now_s + self.params.command_delay_s, Command::Eyes(command)));
        Ok(())
    }

    fn has_neck(&self) -> bool {
        true
    }

    fn send_neck_velocities(
        &mut self,
        now_s: f64,
        command: NeckVelocities,
    ) -> Result<(), RobotError> {
        self.advance_to(now_s);
        self.in_flight
            .push_back((now_s + self.params.command_delay_s, Command::Neck(command)));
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
            .flat_map(|(arrival_t_s, capture_t_s, posture)| {
                Eye::BOTH.map(|eye| CameraFrame {
                    eye,
                    capture_t_s,
                    arrival_t_s,
                    angles_at_capture: Some(posture.eyes),
                    neck_at_capture: Some(posture.neck),
                    eyelid_at_capture: Some(posture.eyelid_closed),
                    image: None,
                    warp: None,
                    posed_by_frame: false,
                })
            })
            .collect())
    }

    fn stop(&mut self, now_s: f64) -> Result<(), RobotError> {
        // As the face drivers do at exit: the eyelid opened.
        self.send_eyelid(now_s, 0.0);
        self.send_neck_velocities(now_s, NeckVelocities::ZERO)?;
        self.send_velocities(now_s, JointVelocities::ZERO)
    }

    fn recentre(&mut self) -> bool {
        self.reset_to(JointAngles::default());
        true
    }

    fn has_eyelid(&self) -> bool {
        true
    }

    fn send_eyelid(&mut self, now_s: f64, closed: f64) {
        self.advance_to(now_s);
        self.in_flight
            .push_back((now_s + self.params.command_delay_s, Command::Eyelid(closed)));
    }
}
