//! Gaze sources behind one small trait: the simulated operator, a recorded
//! trace, and later the mouse and the headset's eye tracker.

pub mod auth;
pub mod choice;
pub mod link;
pub mod scenario;
pub mod tracker;

use crate::trace::{TraceRecord, TrackerRecord};
use gazexr_core::{CombinedGaze, GazeSample, JointAngles, NeckAngles, Stereo};
use glam::DQuat;

/// What one eye is shown now: the frame's content (the joint angles when it
/// was captured) on a quad posed from `pose` angles, on a neck seen from
/// the operator's head at `head_from_neck` (DESIGN §8).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShownFrame {
    pub capture_t_s: f64,
    /// When the frame reached the display side.
    pub(crate) arrival_t_s: f64,
    pub content: JointAngles,
    /// The neck when the frame was captured (zero without a neck).
    pub neck_content: NeckAngles,
    pub pose: JointAngles,
    /// The neck the quad is posed on (zero without a neck).
    pub neck_pose: NeckAngles,
    /// `hRb·bRn` of the pose's neck for world-locked quads (`local`); the
    /// identity for head-locked ones (`view`).
    pub(crate) head_from_neck: DQuat,
    /// How closed the eyelid was over the camera at capture, where the
    /// display draws it (the simulated cameras); 0 for a robot's pixels.
    pub eyelid_closed: f64,
}

pub trait GazeSource {
    /// The gaze at `t_s`, for an operator who sees `shown` (`None`: that
    /// eye shows nothing yet).
    fn sample(&mut self, t_s: f64, shown: &Stereo<Option<ShownFrame>>) -> GazeSample;

    /// The operator's head at `t_s`, relative to the reference orientation
    /// (`wRb⁻¹·wRh`, DESIGN §8); `None` where the source has no valid pose
    /// now (the neck is then told to stay still). Asked before [`Self::sample`].
    /// A source that knows no head says the head is at the reference.
    /// (The head at the gaze sample's own time is [`Self::head_at_sample`].)
    fn head_relative(&mut self, _t_s: f64) -> Option<DQuat> {
        Some(DQuat::IDENTITY)
    }

    /// Whether this source knows the operator's head (a tracked headset,
    /// a scenario with `head` keyframes, a trace with `head` fields); where
    /// it does not, a front-end that does (the headset) gives its own.
    fn knows_head(&self) -> bool {
        false
    }

    /// How long before `t_s` each eye's last sample was taken, where the
    /// source knows (a tracker that stamps its samples): hold-over counts
    /// from then. 0 by default: sampled now.
    fn sample_age_s(&self) -> Stereo<f64> {
        Stereo::new(0.0, 0.0)
    }

    /// The head (relative to the reference) at the newest sample's own
    /// time, where the source knows it better than the loop's own history
    /// of heads does (the headset locates it at the tracker's sample time;
    /// a gaze message and a trace carry it); `None`: the loop looks the head
    /// up at `t_s − sample_age_s` in the heads it was given. Asked after
    /// [`Self::sample`].
    fn head_at_sample(&self) -> Option<DQuat> {
        None
    }

    /// The operator's face at `t_s` (DESIGN §9), where the source knows
    /// it: by default the tracker's openness ([`Self::tracker_record`]),
    /// dated by its sample age.
    fn face(&self, t_s: f64) -> Option<gazexr_core::FaceSample> {
        let record = self.tracker_record()?;
        if record.openness.left.is_none() && record.openness.right.is_none() {
            return None;
        }
        let age_s = record.age_s.left.or(record.age_s.right).unwrap_or(0.0);
        let mut signals = gazexr_core::FaceSignals::default();
        signals.eyes[0] = record.openness;
        Some(gazexr_core::FaceSample {
            sampled_s: t_s - age_s,
            valid: true,
            signals,
        })
    }

    /// What the tracker said beyond the rays (its name, openness, sample
    /// ages), for the trace; `None` for sources with nothing to add.
    fn tracker_record(&self) -> Option<TrackerRecord> {
        None
    }
    /// Fields this source adds to each tick's trace record (`extra`), such
    /// as the gaze link's freshness; `None` for sources with nothing to add.
    fn trace_extra(&self) -> Option<serde_json::Map<String, serde_json::Value>> {
        None
    }
    /// The gaze link's counts, for a source that is one.
    fn link_stats(&self) -> Option<link::GazeLinkStats> {
        None
    }
    /// Whether the robot is to hold still at `t_s` instead of ticking: the
    /// front end that feeds this source has stopped (the headset's frames
    /// stopped coming). Asked first each tick.
    fn hold_now(&mut self, _t_s: f64) -> bool {
        false
    }
}

/// Plays back the gaze of a recorded trace: at `t_s`, the newest record
/// not after it (times taken relative to the first record). A record with
/// the same ray for both eyes (a combined tracker's, from before gazexr
/// split them) is split as the live tracker's would be.
#[derive(Debug, Clone)]
pub struct ReplayGaze {
    records: Vec<TraceRecord>,
    next: usize,
    current: GazeSample,
    /// The last `sample` call's time.
    last_t_s: f64,
    /// `None`: rays not in the headset frame (`display.space = "local"`), never split.
    combined: Option<CombinedGaze>,
}

impl ReplayGaze {
    pub(crate) fn new(mut records: Vec<TraceRecord>, combined: Option<CombinedGaze>) -> Self {
        let t0 = records.first().map_or(0.0, |r| r.t_s);
        for r in &mut records {
            r.t_s -= t0;
        }
        Self {
            records,
            next: 0,
            current: Stereo::new(None, None),
            last_t_s: 0.0,
            combined,
        }
    }

    pub fn duration_s(&self) -> f64 {
        self.records.last().map_or(0.0, |r| r.t_s)
    }

    /// The record whose gaze `sample` gave last.
    fn current_record(&self) -> Option<&TraceRecord> {
        self.records.get(self.next.checked_sub(1)?)
    }
}

impl GazeSource for ReplayGaze {
    fn sample(&mut self, t_s: f64, _shown: &Stereo<Option<ShownFrame>>) -> GazeSample {
        self.last_t_s = t_s;
        while let Some(record) = self.records.get(self.next) {
            if record.t_s > t_s {
                break;
            }
            self.current = record.replay_gaze(self.combined.as_ref());
            self.next += 1;
        }
        self.current
    }

    /// The record's own ages, plus the time since the record.
    fn sample_age_s(&self) -> Stereo<f64> {
        let Some(record) = self.current_record() else {
            return Stereo::new(0.0, 0.0);
        };
        let since = (self.last_t_s - record.t_s).max(0.0);
        record.sample_ages_s().map(|_, age| age + since)
    }

    fn tracker_record(&self) -> Option<TrackerRecord> {
        self.current_record()?.tracker.clone()
    }

    /// The head the recorded rays were taken with, where the trace says.
    fn head_at_sample(&self) -> Option<DQuat> {
        Some(self.current_record()?.head_at_sample?.rotation())
    }

    fn knows_head(&self) -> bool {
        self.records.iter().any(|r| r.head.is_some())
    }

    /// The recorded head (at the reference where the trace has none).
    fn head_relative(&mut self, t_s: f64) -> Option<DQuat> {
        let upto = self.records.partition_point(|r| r.t_s <= t_s);
        let record = upto
            .checked_sub(1)
            .and_then(|i| self.records.get(i))
            .or(self.records.first());
        match record.and_then(|r| r.head) {
            Some(head) => Some(head.rotation()),
            // A trace with heads recorded none here: the live run had no
            // valid pose this tick, and its neck stayed still.
            None if self.knows_head() => None,
            None => Some(DQuat::IDENTITY),
        }
    }
}
