//! Scenarios and the simulated operator who follows them.
//!
//! The operator fixates far targets given in the robot head frame
//! (azimuth + = left, elevation + = up, direction `R^x(el)·R^y(az)·[0,0,−1]`)
//! and looks at each exactly where it shows on each eye's quad, as a person
//! would: each eye's ray runs from that eye (±ipd/2) to the target's image.

use std::path::Path;

use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};

use crate::gaze::{GazeSource, ShownFrame};
use gazexr_core::{Eye, GazeSample, Ray, Stereo, StereoRig};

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
    pub t_s: f64,
    pub duration_s: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub duration_s: f64,
    pub fixations: Vec<Fixation>,
    #[serde(default)]
    pub blinks: Vec<Blink>,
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
    pub fn direction_from(&self, camera_position_m: DVec3) -> DVec3 {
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

    /// The fixation in force at `t_s`, with its index.
    pub fn fixation_at(&self, t_s: f64) -> Option<(usize, &Fixation)> {
        self.fixations
            .iter()
            .enumerate()
            .rev()
            .find(|(_, f)| f.t_s <= t_s)
    }

    pub fn blinking_at(&self, t_s: f64) -> bool {
        self.blinks
            .iter()
            .any(|b| t_s >= b.t_s && t_s < b.t_s + b.duration_s)
    }
}

/// The simulated operator: looks at the current target's image on each quad.
#[derive(Debug, Clone)]
pub struct SimulatedOperator {
    scenario: Scenario,
    rig: StereoRig,
    ipd_m: f64,
}

impl SimulatedOperator {
    pub fn new(scenario: Scenario, rig: StereoRig, ipd_m: f64) -> Self {
        Self {
            scenario,
            rig,
            ipd_m,
        }
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The operator's eye position in the headset frame.
    pub fn eye_origin(&self, eye: Eye) -> DVec3 {
        DVec3::new(eye.side_sign() * self.ipd_m / 2.0, 0.0, 0.0)
    }

    /// The ray from the operator's eye to where `fixation` shows on that
    /// eye's quad; `None` when the camera cannot see it.
    pub fn ray_to(&self, eye: Eye, fixation: &Fixation, shown: &ShownFrame) -> Option<Ray> {
        let direction = fixation.direction_from(self.rig.eye_position(eye));
        let content = shown.content.to_eye_angles();
        let on_quad = self.rig.shown_on_quad(eye, &content, direction)?;
        let point = self
            .rig
            .quad_point_in_headset(eye, &shown.pose.to_eye_angles(), on_quad);
        let origin = self.eye_origin(eye);
        Some(Ray::new(origin, point - origin))
    }
}

impl GazeSource for SimulatedOperator {
    fn sample(&mut self, t_s: f64, shown: &Stereo<Option<ShownFrame>>) -> GazeSample {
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
}
