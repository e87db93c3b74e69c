//! The headset's eye tracker as a gaze source (docs/design.md §3.1): each
//! frame's reading from the runtime turned into one ray per eye.
//!
//! - A per-eye tracker's rays are used as they are, each eye with its own
//!   validity.
//! - A combined ray becomes a ray from each of the operator's eyes (the
//!   runtime's view positions, else `±ipd/2`) toward the fixation point at
//!   `gaze.combined_fixation_m`, so both quads see the same hit and vergence
//!   follows that assumption, never the quad depth.
//! - An eye reported closed (openness below `gaze.closed_openness`) has no
//!   sample: a blink, held over for `gaze_timeout_s`, then stopped.
//! - The sample's own time, where the tracker gives it, dates the sample.

use gazexr_core::{CombinedGaze, GazeSample, Ray, Stereo};
use gazexr_xr::{GazeRays, GazeReading};

use super::{GazeSource, ShownFrame};
use crate::config::GazeConfig;
use crate::trace::TrackerRecord;

/// The newest reading, its rays per eye (made once per frame, not per
/// tick), and when (on the control clock) its sample was taken.
#[derive(Debug, Clone, Copy)]
struct Newest {
    reading: GazeReading,
    rays: GazeSample,
    sampled_s: f64,
    /// Its face signals (DESIGN §9), made once per frame; `None` where the
    /// tracker gave none.
    face: Option<gazexr_core::FaceSignals>,
}

#[derive(Debug, Clone)]
pub(crate) struct TrackerGaze {
    combined: CombinedGaze,
    closed_openness: f64,
    newest: Option<Newest>,
    /// The time of the last `sample` call.
    last_t_s: f64,
    /// The operator's head relative to the reference, from the runtime this
    /// frame (DESIGN §8); `None` where it was not located.
    head: Option<glam::DQuat>,
    /// The same at the newest sample's own time, where the runtime located it.
    head_at_sample: Option<glam::DQuat>,
}

impl TrackerGaze {
    pub(crate) fn new(config: &GazeConfig, ipd_m: f64) -> Self {
        Self {
            combined: config.combined(ipd_m),
            closed_openness: config.closed_openness,
            newest: None,
            last_t_s: 0.0,
            head: Some(glam::DQuat::IDENTITY),
            head_at_sample: None,
        }
    }

    /// The head relative to the reference when the newest sample was taken.
    pub(crate) fn set_head_at_sample(&mut self, head: Option<glam::DQuat>) {
        self.head_at_sample = head;
    }

    /// This frame's head relative to the reference (`None`: not located:
    /// the neck stays still).
    pub(crate) fn set_head(&mut self, head: Option<glam::DQuat>) {
        self.head = head;
    }

    /// The head as last set.
    pub(crate) fn head(&self) -> Option<glam::DQuat> {
        self.head
    }

    /// This frame's reading (`None`: no tracker, or the session not
    /// focused), read at control time `now_s` for display at
    /// `display_time_s` (runtime clock, like the reading's sample time).
    pub(crate) fn set_reading(
        &mut self,
        reading: Option<GazeReading>,
        now_s: f64,
        display_time_s: f64,
    ) {
        self.newest = reading.map(|reading| Newest {
            reading,
            rays: self
                .rays(&reading)
                .map(|eye, ray| ray.filter(|_| !self.is_closed(reading.openness[eye]))),
            sampled_s: now_s - sample_age_s(&reading, display_time_s),
            face: face_signals(&reading),
        });
    }

    /// Both eyes' rays from the reading, before the openness rule.
    fn rays(&self, reading: &GazeReading) -> GazeSample {
        match reading.rays {
            GazeRays::PerEye(rays) => rays.map(|_, r| r.map(|r| Ray::new(r.origin_m, r.direction))),
            GazeRays::Combined(None) => Stereo::new(None, None),
            GazeRays::Combined(Some(r)) => {
                // `±ipd/2` are the eyes in the headset frame only: a LOCAL ray
                // without the head's pose cannot be split.
                let eye_origins_m = match (reading.eye_origins_m, reading.head_locked) {
                    (Some(origins), _) => origins,
                    (None, true) => self.combined.eye_origins_m,
                    (None, false) => return Stereo::new(None, None),
                };
                let split = CombinedGaze {
                    eye_origins_m,
                    fixation_m: self.combined.fixation_m,
                };
                split
                    .per_eye(&Ray::new(r.origin_m, r.direction))
                    .map(|_, r| Some(*r))
            }
        }
    }

    /// How old the newest sample is at the last `sample` call's time.
    fn newest_age_s(&self) -> Option<f64> {
        self.newest.map(|n| (self.last_t_s - n.sampled_s).max(0.0))
    }

    fn is_closed(&self, openness: Option<f64>) -> bool {
        // A NaN openness is not "open".
        openness.is_some_and(|o| o.is_nan() || o < self.closed_openness)
    }
}

/// The reading's face: the face tracker's weights through the table
/// (DESIGN §9) and the eye tracker's openness; `None` where neither says
/// anything. FB's eyes-closed weights are its openness (the reading's only
/// fills an eye they lack). HTC's geometric openness comes first and its
/// blink weights only fill an eye it lacks: the eye tracker measures the
/// lids, the facial tracker's blink is a blend shape made for avatars.
fn face_signals(reading: &GazeReading) -> Option<gazexr_core::FaceSignals> {
    use gazexr_core::face::{signals_from, Weights};
    use gazexr_core::FaceSignals;
    let mut openness = FaceSignals::default();
    openness.eyes[0] = reading.openness;
    let signals = match &reading.face {
        Some(gazexr_xr::FaceWeights::Fb(w)) => signals_from(Weights::Fb, w).or(&openness),
        Some(gazexr_xr::FaceWeights::Htc { eye, lip }) => {
            let eye = eye.map_or_else(FaceSignals::default, |w| signals_from(Weights::HtcEye, &w));
            let lip = lip.map_or_else(FaceSignals::default, |w| signals_from(Weights::HtcLip, &w));
            // The two arrays feed different signals: merging them loses nothing.
            openness.or(&eye).or(&lip)
        }
        None => openness,
    };
    (signals != FaceSignals::default()).then_some(signals)
}

/// How old the sample is now (seconds, ≥ 0): against the runtime's clock
/// now where the runtime can say, else against the display time (which runs
/// a frame or more ahead, so the age is then over-estimated, never under);
/// 0 when the tracker gives no time. A sample dated later (a predicting
/// runtime) counts as taken now.
fn sample_age_s(reading: &GazeReading, display_time_s: f64) -> f64 {
    let Some(sampled) = reading.sample_time_s else {
        return 0.0;
    };
    let age = reading.runtime_now_s.unwrap_or(display_time_s) - sampled;
    if age.is_finite() {
        age.max(0.0)
    } else {
        0.0
    }
}

impl GazeSource for TrackerGaze {
    fn head_relative(&mut self, _t_s: f64) -> Option<glam::DQuat> {
        self.head
    }

    fn knows_head(&self) -> bool {
        true
    }

    fn sample(&mut self, t_s: f64, _shown: &Stereo<Option<ShownFrame>>) -> GazeSample {
        self.last_t_s = t_s;
        self.newest.map_or(Stereo::new(None, None), |n| n.rays)
    }

    fn head_at_sample(&self) -> Option<glam::DQuat> {
        self.newest.and(self.head_at_sample)
    }

    /// The face tracker's weights through the table (DESIGN §9), the
    /// eye tracker's openness where they lack it, dated as the gaze.
    fn face(&self, _t_s: f64) -> Option<gazexr_core::FaceSample> {
        let newest = self.newest.as_ref()?;
        Some(gazexr_core::FaceSample {
            sampled_s: newest.sampled_s,
            valid: true,
            signals: newest.face?,
        })
    }

    fn sample_age_s(&self) -> Stereo<f64> {
        let age = self.newest_age_s().unwrap_or(0.0);
        Stereo::new(age, age)
    }

    fn tracker_record(&self) -> Option<TrackerRecord> {
        let newest = self.newest.as_ref()?;
        let age = self.newest_age_s();
        Some(TrackerRecord {
            source: newest.reading.tracker.name().to_owned(),
            openness: newest.reading.openness,
            age_s: Stereo::new(age, age),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use gazexr_xr::{GazeRay, TrackerKind};
    use glam::DVec3;

    fn reading(rays: GazeRays, openness: Stereo<Option<f64>>) -> GazeReading {
        GazeReading {
            tracker: TrackerKind::Fb,
            rays,
            eye_origins_m: None,
            openness,
            sample_time_s: Some(10.0),
            runtime_now_s: None,
            head_locked: true,
            local_from_view_at_sample: None,
            face: None,
        }
    }

    fn ray(x: f64) -> GazeRay {
        GazeRay {
            origin_m: DVec3::new(x, 0.0, 0.0),
            direction: DVec3::NEG_Z,
        }
    }

    fn source() -> TrackerGaze {
        let config = Config::default();
        TrackerGaze::new(&config.gaze, config.headset.ipd_m)
    }

    const NOTHING_SHOWN: Stereo<Option<ShownFrame>> = Stereo {
        left: None,
        right: None,
    };

    #[test]
    fn a_closed_eye_has_no_sample_and_the_other_keeps_its_own() {
        let mut gaze = source();
        let rays = GazeRays::PerEye(Stereo::new(Some(ray(-0.03)), Some(ray(0.03))));
        gaze.set_reading(
            Some(reading(rays, Stereo::new(Some(0.0), Some(1.0)))),
            5.0,
            10.0,
        );
        let sample = gaze.sample(5.0, &NOTHING_SHOWN);
        assert_eq!(sample.left, None);
        assert_eq!(sample.right.unwrap().origin, DVec3::new(0.03, 0.0, 0.0));
        // A NaN openness is not "open".
        gaze.set_reading(
            Some(reading(rays, Stereo::new(Some(f64::NAN), None))),
            5.0,
            10.0,
        );
        let sample = gaze.sample(5.0, &NOTHING_SHOWN);
        assert!(sample.left.is_none() && sample.right.is_some());
    }

    #[test]
    fn a_combined_ray_is_split_from_the_views_eye_positions() {
        let mut gaze = source();
        let mut r = reading(GazeRays::Combined(Some(ray(0.0))), Stereo::new(None, None));
        r.eye_origins_m = Some(Stereo::new(
            DVec3::new(-0.031, 0.0, 0.0),
            DVec3::new(0.031, 0.0, 0.0),
        ));
        gaze.set_reading(Some(r), 5.0, 10.0);
        let sample = gaze.sample(5.0, &NOTHING_SHOWN);
        assert_eq!(sample.left.unwrap().origin.x, -0.031);
        assert_eq!(sample.right.unwrap().origin.x, 0.031);
        // Far by default: both parallel to the combined ray.
        assert_eq!(sample.left.unwrap().direction, DVec3::NEG_Z);
    }

    #[test]
    fn a_local_combined_ray_without_the_head_s_pose_is_no_sample() {
        let mut gaze = source();
        let mut r = reading(GazeRays::Combined(Some(ray(0.0))), Stereo::new(None, None));
        r.head_locked = false;
        gaze.set_reading(Some(r), 5.0, 10.0);
        assert_eq!(gaze.sample(5.0, &NOTHING_SHOWN), Stereo::new(None, None));
    }

    #[test]
    fn the_runtime_s_clock_now_dates_the_sample_when_known() {
        let mut gaze = source();
        let mut r = reading(GazeRays::Combined(Some(ray(0.0))), Stereo::new(None, None));
        // Display time 10.0 is a frame ahead; the runtime's now is 9.95 and
        // the sample was taken at 9.93: 20 ms old, not 70.
        r.sample_time_s = Some(9.93);
        r.runtime_now_s = Some(9.95);
        gaze.set_reading(Some(r), 5.0, 10.0);
        gaze.sample(5.0, &NOTHING_SHOWN);
        assert!((gaze.sample_age_s().left - 0.02).abs() < 1e-9);
    }

    /// HTC's eye and lip weights through the table into one face, by hand:
    /// wide and squeeze per eye from the eye array, the mouth from the lip
    /// array (the strongest of several weights), the openness the eye
    /// tracker's where it has one, the blink weight's where it has not.
    #[test]
    fn htc_eye_and_lip_weights_make_one_face() {
        let mut eye = [0f32; gazexr_xr::gaze::HTC_EYE_EXPRESSIONS];
        eye[0] = 0.25; // LEFT_BLINK: openness 0.75, but the tracker's 0.9 wins
        eye[2] = 0.5; // RIGHT_BLINK: openness 0.5 (the tracker has none)
        eye[1] = 0.375; // LEFT_WIDE
        eye[3] = 0.625; // RIGHT_WIDE
        eye[5] = 0.125; // RIGHT_SQUEEZE
        let mut lip = [0f32; gazexr_xr::gaze::HTC_LIP_EXPRESSIONS];
        lip[3] = 0.5; // JAW_OPEN
        lip[13] = 0.25; // MOUTH_RAISER_LEFT
        lip[12] = 0.75; // MOUTH_RAISER_RIGHT: the smile is the stronger
        lip[4] = 0.125; // MOUTH_APE_SHAPE: sad
        lip[11] = 2.0; // MOUTH_POUT, clamped to 1
        let mut r = reading(
            GazeRays::PerEye(Stereo::new(None, None)),
            Stereo::new(Some(0.9), None),
        );
        r.tracker = TrackerKind::Htc;
        r.face = gazexr_xr::FaceWeights::htc(Some(eye), Some(lip));
        let mut gaze = source();
        gaze.set_reading(Some(r), 5.0, 10.0);
        let face = gaze.face(5.0).expect("a face").signals;
        let mut want = gazexr_core::FaceSignals::default();
        for (name, value) in [
            ("openness_left", 0.9),
            ("openness_right", 0.5),
            ("wide_left", 0.375),
            ("wide_right", 0.625),
            ("squeeze_left", 0.0),
            ("squeeze_right", 0.125),
            ("jaw_open", 0.5),
            ("smile", 0.75),
            ("sad", 0.125),
            ("o_shape", 1.0),
        ] {
            assert!(want.set_named(name, value), "{name}");
        }
        assert_eq!(face, want);
        // HTC's facial tracker has no brows: absent, not 0.
        assert_eq!(face.get(gazexr_core::face::Signal::BrowRaise, None), None);
    }

    /// A lip tracker alone gives the mouth; the eyes' signals are then the
    /// eye tracker's openness only.
    #[test]
    fn an_htc_lip_tracker_alone_gives_the_mouth_and_the_tracker_s_openness() {
        let mut lip = [0f32; gazexr_xr::gaze::HTC_LIP_EXPRESSIONS];
        lip[3] = 0.5;
        let mut r = reading(
            GazeRays::PerEye(Stereo::new(None, None)),
            Stereo::new(Some(1.0), Some(0.0)),
        );
        r.face = gazexr_xr::FaceWeights::htc(None, Some(lip));
        let face = face_signals(&r).expect("a face");
        assert_eq!(
            face.get(gazexr_core::face::Signal::JawOpen, None),
            Some(0.5)
        );
        assert_eq!(face.eyes[0], Stereo::new(Some(1.0), Some(0.0)));
        assert_eq!(face.eyes[1], Stereo::new(None, None));
        assert_eq!(face.get(gazexr_core::face::Signal::Smile, None), Some(0.0));
    }

    #[test]
    fn the_sample_s_own_time_dates_it() {
        let mut gaze = source();
        let mut r = reading(GazeRays::Combined(Some(ray(0.0))), Stereo::new(None, None));
        // Sampled 0.1 s before the display time.
        r.sample_time_s = Some(9.9);
        gaze.set_reading(Some(r), 5.0, 10.0);
        gaze.sample(5.02, &NOTHING_SHOWN);
        let age = gaze.sample_age_s();
        assert!((age.left - 0.12).abs() < 1e-9, "{age:?}");
        let record = gaze.tracker_record().unwrap();
        assert_eq!(record.source, "fb");
        assert!((record.age_s.left.unwrap() - 0.12).abs() < 1e-9);
    }
}
