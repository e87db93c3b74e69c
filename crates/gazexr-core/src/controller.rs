//! The gaze controller (docs/design.md §3): gaze rays in, saturated eye-joint
//! velocities out, one tick at a time.
//!
//! It holds only the per-eye dead-zone state and the last valid ray of each
//! eye (for hold-over through blinks). Time enters as `t_s`; the controller
//! has no clock and does no I/O, so a recorded trace replays exactly.

use glam::{DQuat, DVec2};

use super::deadzone::{DeadZone, DeadZoneParams, DeadZoneState};
use super::geometry::{Ray, StereoRig};
use super::joints::{JointAngles, JointLimits, JointVelocities};
use super::saturation::saturate_deg_s;
use super::stereo::{Eye, Stereo};

/// The controller's parameters (the config's `control` and `limits`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlParams {
    /// `k`, 1/s.
    pub gain: f64,
    pub deadzone: DeadZoneParams,
    /// How long a last valid ray stands in for missing samples.
    pub gaze_timeout_s: f64,
    pub max_velocity_deg_s: f64,
    pub saturation_gain_per_deg: f64,
    pub limits: JointLimits,
}

/// One tick's gaze: a ray per eye in the headset frame, `None` where the
/// tracker had no valid sample. A tracker with one combined ray gives a ray
/// per eye built by [`crate::CombinedGaze`].
pub type GazeSample = Stereo<Option<Ray>>;

/// Where the eyes' quads sit for a robot with a neck (DESIGN §8), for one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NeckFrame {
    /// The neck's frame seen from the operator's head, `hRb·bRn` from the
    /// newest neck reading; the identity for head-locked quads (or no neck).
    pub head_from_neck: DQuat,
    /// The eye rates that hold each camera's direction under this tick's
    /// neck command (the vestibulo-ocular reflex), added before the saturation.
    pub counter_rate: JointVelocities,
    /// The head in the frame the quads are fixed in (`wRb⁻¹·wRh` for
    /// world-locked quads, the identity for head-locked ones): a ray held
    /// over a blink stays put there, not in the turning head.
    pub world_from_head: DQuat,
    /// The same at each eye's gaze sample's own time: a tracker's sample is
    /// older than the tick, and is put into the world with the head it was
    /// taken in (a brisk head turn would otherwise move the line of sight
    /// by head speed × sample age). `None`: sampled with the head now.
    pub world_from_head_at_sample: Option<Stereo<DQuat>>,
}

impl NeckFrame {
    /// No neck: head-locked quads, nothing to counter.
    pub const NONE: Self = Self {
        head_from_neck: DQuat::IDENTITY,
        counter_rate: JointVelocities::ZERO,
        world_from_head: DQuat::IDENTITY,
        world_from_head_at_sample: None,
    };

    /// The head eye `eye`'s sample was put in with.
    pub fn head_at_sample(&self, eye: Eye) -> DQuat {
        self.world_from_head_at_sample
            .map_or(self.world_from_head, |h| h[eye])
    }
}

/// `ray`'s direction turned by `q`; its origin, the operator's eye in the
/// head, stays (the eye is where the head is now).
fn turned(q: DQuat, ray: &Ray) -> Ray {
    Ray::new(ray.origin, q * ray.direction)
}

/// What one tick computed, as the trace records it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickOutput {
    /// Hit point in each eye's image frame (quads posed from `measured`).
    pub hit_m: Stereo<Option<DVec2>>,
    /// The same as a camera pixel.
    pub hit_px: Stereo<Option<DVec2>>,
    /// Dead-zone state after the tick.
    pub deadzone: Stereo<DeadZoneState>,
    /// The saturated velocities to command.
    pub command: JointVelocities,
    /// Before saturation (eqs. 5-8).
    pub unsaturated: JointVelocities,
}

#[derive(Debug, Clone, Copy)]
struct EyeState {
    deadzone: DeadZone,
    /// The last valid ray, in the frame the quads are fixed in, and when it
    /// was sampled.
    last_valid: Option<(f64, Ray)>,
}

#[derive(Debug, Clone)]
pub struct Controller {
    params: ControlParams,
    rig: StereoRig,
    eyes: Stereo<EyeState>,
}

impl Controller {
    pub fn new(params: ControlParams, rig: StereoRig) -> Self {
        let eye = EyeState {
            deadzone: DeadZone::new(params.deadzone),
            last_valid: None,
        };
        Self {
            params,
            rig,
            eyes: Stereo::new(eye, eye),
        }
    }

    pub fn params(&self) -> &ControlParams {
        &self.params
    }

    /// New joint limits for the saturation (a robot that reports tighter
    /// bounds than the config's).
    pub fn set_limits(&mut self, limits: JointLimits) {
        self.params.limits = limits;
    }

    pub fn rig(&self) -> &StereoRig {
        &self.rig
    }

    /// The quads posed from a new rig (depth, baseline, image offsets
    /// tuned while running); the dead zones and held rays are kept.
    pub fn set_rig(&mut self, rig: StereoRig) {
        self.rig = rig;
    }

    /// A new gain and dead zone (tuned while running); each eye keeps its
    /// state, and the next tick judges the hit against the new circles.
    pub fn set_gain_and_deadzone(&mut self, gain: f64, deadzone: DeadZoneParams) {
        self.params.gain = gain;
        self.params.deadzone = deadzone;
        for eye in Eye::BOTH {
            self.eyes[eye].deadzone.set_params(deadzone);
        }
    }

    pub fn deadzone(&self, eye: Eye) -> &DeadZone {
        &self.eyes[eye].deadzone
    }

    /// Back to the start: both eyes in HOLD, no remembered rays.
    pub fn reset(&mut self) {
        *self = Self::new(self.params, self.rig);
    }

    /// One control tick at time `t_s`, with this tick's gaze and the newest
    /// encoder reading (`measured`, degrees).
    pub fn tick(&mut self, t_s: f64, gaze: &GazeSample, measured: &JointAngles) -> TickOutput {
        self.tick_sampled(t_s, gaze, Stereo::new(t_s, t_s), measured)
    }

    /// [`Self::tick`] for a tracker that says when each eye's sample was
    /// taken (`sampled_s`, on the same clock as `t_s`, not after it): the
    /// hold-over of docs/design.md §3.3 counts from the sample's own time.
    pub fn tick_sampled(
        &mut self,
        t_s: f64,
        gaze: &GazeSample,
        sampled_s: Stereo<f64>,
        measured: &JointAngles,
    ) -> TickOutput {
        self.tick_on(t_s, gaze, sampled_s, measured, &NeckFrame::NONE)
    }

    /// [`Self::tick_sampled`] with the quads on a neck: the gaze meets them
    /// posed from `neck.head_from_neck`, and `neck.counter_rate` joins the
    /// gaze's rates before the saturation.
    pub fn tick_on(
        &mut self,
        t_s: f64,
        gaze: &GazeSample,
        sampled_s: Stereo<f64>,
        measured: &JointAngles,
        neck: &NeckFrame,
    ) -> TickOutput {
        let angles = measured.to_eye_angles();
        let mut hit_m = Stereo::new(None, None);
        let mut image_rate_rad_s = Stereo::new(DVec2::ZERO, DVec2::ZERO);
        let rays = Stereo::from_fn(|eye| {
            let heads = (neck.head_at_sample(eye), neck.world_from_head);
            self.ray_now(eye, t_s, gaze[eye], sampled_s[eye], heads)
        });
        for eye in Eye::BOTH {
            // A mono robot: both eyes follow the one camera's hit, of that
            // eye's ray, so the vergence is not driven by parallax.
            let source = self.rig.shows(eye);
            let hit = if measured.is_finite() {
                rays[source]
                    .and_then(|ray| self.rig.hit_on(source, neck.head_from_neck, &angles, &ray))
            } else {
                None
            };
            let state = &mut self.eyes[eye];
            hit_m[eye] = hit;
            let p_bar = state.deadzone.update(t_s, hit);
            // Eq. 5: φ̇t,e = k·p̄.y/|pz|, φ̇a,e = −k·p̄.x/|pz|.
            let scale = self.params.gain / self.rig.depth_m.abs();
            image_rate_rad_s[eye] = DVec2::new(-p_bar.x * scale, p_bar.y * scale);
        }
        let gaze_rate = JointVelocities::from_eye_rates(
            image_rate_rad_s.map(|_, r| r.y),
            image_rate_rad_s.map(|_, r| r.x),
        );
        let counter = neck.counter_rate.as_array();
        let unsaturated = JointVelocities::from_array(std::array::from_fn(|k| {
            gaze_rate.as_array()[k] + counter[k]
        }));
        // The gaze's part within its own bound, the reflex's on top: the
        // command never exceeds vmax + |counter-rate| (and fades at the limits).
        let vmax = self.params.max_velocity_deg_s;
        let bounded = JointVelocities::from_array(std::array::from_fn(|k| {
            gaze_rate.as_array()[k].max(-vmax).min(vmax) + counter[k]
        }));
        // A reading that cannot be trusted moves nothing, not even back
        // from beyond a limit.
        let command = if measured.is_finite() {
            self.saturate_with(&bounded, measured, counter.map(f64::abs))
        } else {
            JointVelocities::ZERO
        };
        TickOutput {
            hit_m,
            hit_px: hit_m.map(|eye, hit| hit.map(|p| self.rig.hit_to_pixel(eye, p))),
            deadzone: self.eyes.map(|_, s| s.deadzone.state()),
            command,
            unsaturated,
        }
    }

    /// Eye `eye`'s ray this tick: this tick's valid sample (kept, with its
    /// time), else the last one while it is within the hold-over (§3.3).
    /// Kept in the frame the quads are fixed in, put there with the head at
    /// the sample (`heads.0`), and seen from the head now (`heads.1`): a held
    /// ray does not turn with the head, nor does an old one.
    fn ray_now(
        &mut self,
        eye: Eye,
        t_s: f64,
        sample: Option<Ray>,
        sampled_s: f64,
        (world_from_head_at_sample, world_from_head): (DQuat, DQuat),
    ) -> Option<Ray> {
        let state = &mut self.eyes[eye];
        if let Some(ray) = sample.filter(Ray::is_valid) {
            let sampled = if sampled_s.is_finite() {
                sampled_s.min(t_s)
            } else {
                t_s
            };
            state.last_valid = Some((sampled, turned(world_from_head_at_sample, &ray)));
        }
        state
            .last_valid
            .filter(|(sampled_s, _)| t_s - sampled_s <= self.params.gaze_timeout_s)
            .map(|(_, ray)| turned(world_from_head.inverse(), &ray))
    }

    /// Eq. 6 saturation, each joint on its own against its limits.
    pub fn saturate(&self, v: &JointVelocities, measured: &JointAngles) -> JointVelocities {
        self.saturate_with(v, measured, [0.0; 3])
    }

    /// [`Self::saturate`] with each joint's speed bound raised by
    /// `extra_deg_s` (the counter-rotation's own speed, so that the gaze's
    /// smoothness bound never cuts the reflex; at most
    /// [`Self::MAX_COUNTER_DEG_S`]). The bound still fades to zero at each limit.
    pub fn saturate_with(
        &self,
        v: &JointVelocities,
        measured: &JointAngles,
        extra_deg_s: [f64; 3],
    ) -> JointVelocities {
        let v = v.as_array();
        let q = measured.as_array();
        let limits = self.params.limits.as_array();
        JointVelocities::from_array([0, 1, 2].map(|i| {
            let extra = if extra_deg_s[i].is_finite() {
                extra_deg_s[i].clamp(0.0, Self::MAX_COUNTER_DEG_S)
            } else {
                0.0
            };
            saturate_deg_s(
                v[i],
                q[i],
                limits[i],
                self.params.max_velocity_deg_s + extra,
                self.params.saturation_gain_per_deg,
            )
        }))
    }

    /// The most the counter-rotation may add to an eye joint's speed bound.
    pub const MAX_COUNTER_DEG_S: f64 = 200.0;
}
