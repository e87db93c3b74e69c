//! One combined gaze ray turned into a ray per eye (docs/design.md §3.1).
//!
//! A combined tracker (`XR_EXT_eye_gaze_interaction`) gives one ray from
//! between the operator's eyes. Fed unchanged to both quads it meets them at
//! points that agree only where the quads cross, so the controller would
//! converge the robot's eyes on the quad plane whatever the operator looks
//! at. Instead, each eye gets a ray from its own position toward one
//! fixation point on the combined ray, at an assumed distance: the hits
//! then agree on both quads, and vergence follows the assumed distance.

use glam::DVec3;

use super::controller::GazeSample;
use super::geometry::Ray;
use super::stereo::{Eye, Stereo};

/// How a combined ray becomes two: where the operator's eyes are (in the
/// ray's frame) and how far away the operator is assumed to fixate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CombinedGaze {
    pub eye_origins_m: Stereo<DVec3>,
    /// `None`: far (at infinity), both rays parallel to the combined one.
    pub fixation_m: Option<f64>,
}

impl CombinedGaze {
    /// Eyes at `±ipd/2` on the headset's x axis (the headset frame, docs/design.md §1).
    pub fn from_ipd(ipd_m: f64, fixation_m: Option<f64>) -> Self {
        Self {
            eye_origins_m: Stereo::from_fn(|eye| {
                DVec3::new(eye.side_sign() * ipd_m / 2.0, 0.0, 0.0)
            }),
            fixation_m,
        }
    }

    /// The fixation point on `combined`, or `None` when it is far.
    pub fn fixation_point(&self, combined: &Ray) -> Option<DVec3> {
        let distance_m = self.fixation_m?;
        let unit = combined.direction.normalize_or_zero();
        Some(combined.origin + unit * distance_m)
    }

    /// Each eye's ray toward the fixation point; an invalid combined ray
    /// stays invalid (it is returned unchanged for both eyes).
    pub fn per_eye(&self, combined: &Ray) -> Stereo<Ray> {
        if !combined.is_valid() {
            return Stereo::new(*combined, *combined);
        }
        let ray = |eye: Eye| {
            let origin = self.eye_origins_m[eye];
            let direction = match self.fixation_point(combined) {
                Some(point) => point - origin,
                None => combined.direction.normalize(),
            };
            Ray::new(origin, direction)
        };
        Stereo::from_fn(ray)
    }

    /// A sample whose two rays are the same ray (what a combined tracker used
    /// to record and send) with each eye's ray built as [`Self::per_eye`];
    /// a sample with distinct rays, or with one eye missing, is kept.
    pub fn split_if_combined(&self, sample: &GazeSample) -> GazeSample {
        match (sample.left, sample.right) {
            (Some(left), Some(right)) if left == right => self.per_eye(&left).map(|_, r| Some(*r)),
            _ => *sample,
        }
    }

    /// The vergence (degrees) of two eyes fixating at the assumed distance
    /// straight ahead: `2·atan(ipd/2 / D)`, 0 when far.
    pub fn vergence_deg(&self) -> f64 {
        let half_ipd_m = (self.eye_origins_m.right - self.eye_origins_m.left).length() / 2.0;
        self.fixation_m
            .map_or(0.0, |d| 2.0 * (half_ipd_m / d).atan().to_degrees())
    }
}
