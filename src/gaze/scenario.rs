//! Scenarios and the simulated operator who follows them.
//!
//! The operator fixates far targets given in the robot's base frame
//! (azimuth + = left, elevation + = up, direction `R^x(el)·R^y(az)·[0,0,−1]`)
//! and looks at each exactly where it shows on each eye's quad, as a person
//! would: each eye's ray runs from that eye (±ipd/2) to the target's image.
//! The head follows the scenario's `head` keyframes (DESIGN §8), linear in
//! between; without any it stays at the reference.

use std::collections::VecDeque;
use std::path::Path;

use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};

use crate::gaze::{GazeSource, ShownFrame};
use gazexr_core::{Eye, GazeSample, HeadAngles, Ray, Stereo, StereoRig};
use glam::DQuat;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fixation {
    pub t_s: f64,
    pub azimuth_deg: f64,
    pub elevation_deg: f64,
    /// From the middle of the eyes; absent: at infinity.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distance_m: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Blink {
    pub(crate) t_s: f64,
    pub(crate) duration_s: f64,
}

/// Where the operator's head is at `t_s`, relative to the reference
/// (missing angles 0).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeadKeyframe {
    pub t_s: f64,
    #[serde(default)]
    pub yaw_deg: f64,
    #[serde(default)]
    pub pitch_deg: f64,
    #[serde(default)]
    pub roll_deg: f64,
}

impl HeadKeyframe {
    fn angles(&self) -> HeadAngles {
        HeadAngles {
            yaw_deg: self.yaw_deg,
            pitch_deg: self.pitch_deg,
            roll_deg: self.roll_deg,
        }
    }
}

/// The operator's expression from `t_s` until the next keyframe (DESIGN
/// §9): each signal in [0, 1], absent ones 0; per-eye ones for both eyes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaceKeyframe {
    pub t_s: f64,
    #[serde(default)]
    pub wide: f64,
    #[serde(default)]
    pub squeeze: f64,
    #[serde(default)]
    pub brow_raise: f64,
    #[serde(default)]
    pub brow_lower: f64,
    #[serde(default)]
    pub jaw_open: f64,
    #[serde(default)]
    pub smile: f64,
    #[serde(default)]
    pub sad: f64,
    #[serde(default)]
    pub o_shape: f64,
}

impl FaceKeyframe {
    fn values(&self) -> [(&'static str, f64); 8] {
        [
            ("wide", self.wide),
            ("squeeze", self.squeeze),
            ("brow_raise", self.brow_raise),
            ("brow_lower", self.brow_lower),
            ("jaw_open", self.jaw_open),
            ("smile", self.smile),
            ("sad", self.sad),
            ("o_shape", self.o_shape),
        ]
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub duration_s: f64,
    pub fixations: Vec<Fixation>,
    #[serde(default)]
    pub blinks: Vec<Blink>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub head: Vec<HeadKeyframe>,
    /// The operator's expressions, each held until the next.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub face: Vec<FaceKeyframe>,
}

#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("cannot read scenario {path}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("scenario: {field}: {message}")]
    Field { field: String, message: String },
}

/// The direction of a far target in the robot head frame.
pub fn target_direction(azimuth_deg: f64, elevation_deg: f64) -> DVec3 {
    DMat3::from_rotation_x(elevation_deg.to_radians())
        * DMat3::from_rotation_y(azimuth_deg.to_radians())
        * DVec3::NEG_Z
}

impl Fixation {
    /// Where the target is, seen from a camera at `camera_position_m`.
    pub(crate) fn direction_from(&self, camera_position_m: DVec3) -> DVec3 {
        let direction = target_direction(self.azimuth_deg, self.elevation_deg);
        match self.distance_m {
            None => direction,
            Some(d) => d * direction - camera_position_m,
        }
    }
}

impl Scenario {
    /// The standard saccade scenario: four targets, 3 s apart, and a blink
    /// shorter than the gaze timeout.
    pub fn builtin_saccades() -> Self {
        let fixation = |t_s, azimuth_deg, elevation_deg| Fixation {
            t_s,
            azimuth_deg,
            elevation_deg,
            distance_m: None,
        };
        Self {
            duration_s: 12.0,
            fixations: vec![
                fixation(0.0, 12.0, 8.0),
                fixation(3.0, -16.0, -6.0),
                fixation(6.0, 18.0, -10.0),
                fixation(9.0, -6.0, 12.0),
            ],
            blinks: vec![Blink {
                t_s: 4.2,
                duration_s: 0.15,
            }],
            head: Vec::new(),
            face: Vec::new(),
        }
    }

    /// The head-turn scenario (DESIGN §8): one target, 10° left, fixated
    /// first, then held while the head turns 25° left at 100°/s (from 3 s),
    /// back, then 15° up; the eyes must turn against the neck to hold it
    /// (version +15°, then tilt −15°).
    pub(crate) fn builtin_head_turn() -> Self {
        let key = |t_s, yaw_deg, pitch_deg| HeadKeyframe {
            t_s,
            yaw_deg,
            pitch_deg,
            roll_deg: 0.0,
        };
        Self {
            duration_s: 8.0,
            fixations: vec![Fixation {
                t_s: 0.0,
                azimuth_deg: 10.0,
                elevation_deg: 0.0,
                distance_m: None,
            }],
            blinks: Vec::new(),
            head: vec![
                key(0.0, 0.0, 0.0),
                key(3.0, 0.0, 0.0),
                key(3.25, 25.0, 0.0),
                key(4.5, 25.0, 0.0),
                key(4.75, 0.0, 0.0),
                key(5.5, 0.0, 0.0),
                key(5.65, 0.0, 15.0),
                key(8.0, 0.0, 15.0),
            ],
            face: Vec::new(),
        }
    }

    /// The head at `t_s`: linear between keyframes, held before the first
    /// and after the last; at the reference without any.
    pub(crate) fn head_at(&self, t_s: f64) -> HeadAngles {
        let next = self.head.partition_point(|k| k.t_s <= t_s);
        match (
            next.checked_sub(1).map(|i| &self.head[i]),
            self.head.get(next),
        ) {
            (None, None) => HeadAngles::default(),
            (Some(k), None) | (None, Some(k)) => k.angles(),
            (Some(a), Some(b)) => {
                let s = (t_s - a.t_s) / (b.t_s - a.t_s);
                let (a, b) = (a.angles(), b.angles());
                HeadAngles {
                    yaw_deg: a.yaw_deg + s * (b.yaw_deg - a.yaw_deg),
                    pitch_deg: a.pitch_deg + s * (b.pitch_deg - a.pitch_deg),
                    roll_deg: a.roll_deg + s * (b.roll_deg - a.roll_deg),
                }
            }
        }
    }

    /// A built-in scenario by name: `saccades` or `head-turn`.
    pub(crate) fn builtin(name: &str) -> Option<Self> {
        match name {
            "saccades" => Some(Self::builtin_saccades()),
            "head-turn" => Some(Self::builtin_head_turn()),
            _ => None,
        }
    }

    /// The scenario file at `path`, or the built-in one of that name
    /// where no such file exists.
    pub fn load_or_builtin(path: &Path) -> Result<Self, ScenarioError> {
        match path.to_str().and_then(Self::builtin) {
            Some(scenario) if !path.exists() => Ok(scenario),
            _ => Self::load(path),
        }
    }

    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_json_str(&text)
    }

    pub fn from_json_str(text: &str) -> Result<Self, ScenarioError> {
        let mut de = serde_json::Deserializer::from_str(text);
        let scenario: Self =
            serde_path_to_error::deserialize(&mut de).map_err(|e| ScenarioError::Field {
                field: e.path().to_string(),
                message: e.into_inner().to_string(),
            })?;
        scenario.validate()?;
        Ok(scenario)
    }

    fn validate(&self) -> Result<(), ScenarioError> {
        let err = |field: String, message: String| Err(ScenarioError::Field { field, message });
        if !(self.duration_s > 0.0 && self.duration_s.is_finite()) {
            return err(
                "duration_s".into(),
                format!("must be > 0, got {}", self.duration_s),
            );
        }
        if self.fixations.is_empty() {
            return err("fixations".into(), "needs at least one fixation".into());
        }
        let mut previous_s = f64::NEG_INFINITY;
        for (i, f) in self.fixations.iter().enumerate() {
            if !f.t_s.is_finite() || f.t_s < previous_s {
                return err(
                    format!("fixations[{i}].t_s"),
                    format!(
                        "must be finite and not before the previous fixation, got {}",
                        f.t_s
                    ),
                );
            }
            previous_s = f.t_s;
            for (name, v) in [
                ("azimuth_deg", f.azimuth_deg),
                ("elevation_deg", f.elevation_deg),
            ] {
                if !v.is_finite() || v.abs() >= 90.0 {
                    return err(
                        format!("fixations[{i}].{name}"),
                        format!("must be within ±90, got {v}"),
                    );
                }
            }
            if let Some(d) = f.distance_m {
                if !(d > 0.0 && d.is_finite()) {
                    return err(
                        format!("fixations[{i}].distance_m"),
                        format!("must be > 0, got {d}"),
                    );
                }
            }
        }
        self.validate_head()?;
        self.validate_face()?;
        for (i, b) in self.blinks.iter().enumerate() {
            if !(b.t_s.is_finite() && b.duration_s >= 0.0 && b.duration_s.is_finite()) {
                return err(
                    format!("blinks[{i}]"),
                    format!(
                        "needs a finite t_s and duration_s >= 0, got t_s {} duration_s {}",
                        b.t_s, b.duration_s
                    ),
                );
            }
        }
        Ok(())
    }

    /// The face keyframes: in time order, each signal in [0, 1].
    fn validate_face(&self) -> Result<(), ScenarioError> {
        let err = |field: String, message: String| Err(ScenarioError::Field { field, message });
        let mut previous_s = f64::NEG_INFINITY;
        for (i, k) in self.face.iter().enumerate() {
            if !k.t_s.is_finite() || k.t_s < previous_s {
                return err(
                    format!("face[{i}].t_s"),
                    format!(
                        "must be finite and not before the previous keyframe, got {}",
                        k.t_s
                    ),
                );
            }
            previous_s = k.t_s;
            for (name, v) in k.values() {
                if !(0.0..=1.0).contains(&v) {
                    return err(
                        format!("face[{i}].{name}"),
                        format!("must be in [0, 1], got {v}"),
                    );
                }
            }
        }
        Ok(())
    }

    /// The head keyframes: in time order, angles finite and in range.
    fn validate_head(&self) -> Result<(), ScenarioError> {
        let err = |field: String, message: String| Err(ScenarioError::Field { field, message });
        let mut previous_s = f64::NEG_INFINITY;
        for (i, k) in self.head.iter().enumerate() {
            if !k.t_s.is_finite() || k.t_s <= previous_s {
                return err(
                    format!("head[{i}].t_s"),
                    format!(
                        "must be finite and after the previous keyframe, got {}",
                        k.t_s
                    ),
                );
            }
            previous_s = k.t_s;
            for (name, v, bound) in [
                ("yaw_deg", k.yaw_deg, 180.0),
                ("pitch_deg", k.pitch_deg, 90.0),
                ("roll_deg", k.roll_deg, 90.0),
            ] {
                if !v.is_finite() || v.abs() > bound {
                    return err(
                        format!("head[{i}].{name}"),
                        format!("must be within ±{bound}, got {v}"),
                    );
                }
            }
        }
        Ok(())
    }

    /// The fixation in force at `t_s`, with its index.
    pub(crate) fn fixation_at(&self, t_s: f64) -> Option<(usize, &Fixation)> {
        self.fixations
            .iter()
            .enumerate()
            .rev()
            .find(|(_, f)| f.t_s <= t_s)
    }

    /// The face keyframe in force at `t_s`.
    pub(crate) fn face_at(&self, t_s: f64) -> Option<&FaceKeyframe> {
        self.face.iter().rev().find(|k| k.t_s <= t_s)
    }

    pub(crate) fn blinking_at(&self, t_s: f64) -> bool {
        self.blinks
            .iter()
            .any(|b| t_s >= b.t_s && t_s < b.t_s + b.duration_s)
    }
}

/// The simulated operator: looks at the current target's image on each quad.
/// With a delay (`sim.gaze_delay_s`) its tracker hands on what the eyes did
/// that long ago, dated so, as a real tracker's latency would.
#[derive(Debug, Clone)]
pub struct SimulatedOperator {
    scenario: Scenario,
    rig: StereoRig,
    ipd_m: f64,
    delay_s: f64,
    /// The eyes' own samples by time, back to the one `delay_s` old.
    seen: VecDeque<(f64, GazeSample)>,
    /// How old the sample last handed on was.
    age_s: f64,
}

impl SimulatedOperator {
    pub fn new(scenario: Scenario, rig: StereoRig, ipd_m: f64) -> Self {
        Self {
            scenario,
            rig,
            ipd_m,
            delay_s: 0.0,
            seen: VecDeque::new(),
            age_s: 0.0,
        }
    }

    /// Samples handed on `delay_s` after the eyes made them.
    pub fn with_delay(mut self, delay_s: f64) -> Self {
        self.delay_s = delay_s.max(0.0);
        self
    }

    /// What the eyes do at `t_s`, before any tracker delay.
    fn fresh(&self, t_s: f64, shown: &Stereo<Option<ShownFrame>>) -> GazeSample {
        if self.scenario.blinking_at(t_s) {
            return Stereo::new(None, None);
        }
        let Some((_, fixation)) = self.scenario.fixation_at(t_s) else {
            return Stereo::new(None, None);
        };
        Stereo::from_fn(|eye| {
            shown[eye]
                .as_ref()
                .and_then(|frame| self.ray_to(eye, fixation, frame))
        })
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The operator's eye position in the headset frame.
    pub(crate) fn eye_origin(&self, eye: Eye) -> DVec3 {
        DVec3::new(eye.side_sign() * self.ipd_m / 2.0, 0.0, 0.0)
    }

    /// The ray from the operator's eye to where `fixation` shows on that
    /// eye's quad; `None` when the camera cannot see it.
    pub(crate) fn ray_to(&self, eye: Eye, fixation: &Fixation, shown: &ShownFrame) -> Option<Ray> {
        let base_from_neck = shown.neck_content.rotation();
        let direction = fixation.direction_from(base_from_neck * self.rig.eye_position(eye));
        let content = shown.content.to_eye_angles();
        let on_quad = self
            .rig
            .shown_on_quad_on(eye, base_from_neck, &content, direction)?;
        let point = self.rig.quad_point_in_headset_on(
            eye,
            shown.head_from_neck,
            &shown.pose.to_eye_angles(),
            on_quad,
        );
        let origin = self.eye_origin(eye);
        Some(Ray::new(origin, point - origin))
    }
}

impl GazeSource for SimulatedOperator {
    fn head_relative(&mut self, t_s: f64) -> Option<DQuat> {
        Some(self.scenario.head_at(t_s).rotation())
    }

    fn knows_head(&self) -> bool {
        !self.scenario.head.is_empty()
    }

    fn sample(&mut self, t_s: f64, shown: &Stereo<Option<ShownFrame>>) -> GazeSample {
        let fresh = self.fresh(t_s, shown);
        if self.delay_s <= 0.0 {
            return fresh;
        }
        self.seen.push_back((t_s, fresh));
        // A hair of slack, so a delay of whole ticks finds its tick.
        let due_s = t_s - self.delay_s + 1e-9;
        while self.seen.get(1).is_some_and(|(t, _)| *t <= due_s) {
            self.seen.pop_front();
        }
        match self.seen.front() {
            Some(&(at_s, sample)) if at_s <= due_s => {
                self.age_s = t_s - at_s;
                sample
            }
            // Not yet `delay_s` into the run: the tracker has nothing yet.
            _ => {
                self.age_s = 0.0;
                Stereo::new(None, None)
            }
        }
    }

    fn sample_age_s(&self) -> Stereo<f64> {
        Stereo::new(self.age_s, self.age_s)
    }

    /// With a delay, the samples' age, so a replay holds them as the run did.
    fn tracker_record(&self) -> Option<crate::trace::TrackerRecord> {
        (self.delay_s > 0.0).then(|| crate::trace::TrackerRecord {
            source: "scenario".to_owned(),
            openness: Stereo::new(None, None),
            age_s: Stereo::new(Some(self.age_s), Some(self.age_s)),
        })
    }

    /// The eyes open but through the scenario's blinks, as sampled.
    fn face(&self, t_s: f64) -> Option<gazexr_core::FaceSample> {
        let sampled_s = t_s - self.age_s;
        let open = if self.scenario.blinking_at(sampled_s) {
            0.0
        } else {
            1.0
        };
        let mut signals = gazexr_core::FaceSignals::default();
        signals.eyes[0] = Stereo::new(Some(open), Some(open));
        if let Some(k) = self.scenario.face_at(sampled_s) {
            for (name, v) in k.values() {
                match name {
                    "wide" | "squeeze" => {
                        signals.set_named(&format!("{name}_left"), v);
                        signals.set_named(&format!("{name}_right"), v);
                    }
                    _ => {
                        signals.set_named(name, v);
                    }
                }
            }
        }
        Some(gazexr_core::FaceSample {
            sampled_s,
            valid: true,
            signals,
        })
    }
}
