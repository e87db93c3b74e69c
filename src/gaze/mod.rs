//! Gaze sources behind one small trait: the simulated operator, a recorded
//! trace, and later the mouse and the headset's eye tracker.

pub mod choice;
pub mod link;
pub mod scenario;

use crate::trace::TraceRecord;
use gazexr_core::{GazeSample, JointAngles, Stereo};

/// What one eye is shown now: the frame's content (the joint angles when it
/// was captured) on a quad posed from `pose` angles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShownFrame {
    pub capture_t_s: f64,
    /// When the frame reached the display side.
    pub arrival_t_s: f64,
    pub content: JointAngles,
    pub pose: JointAngles,
}

pub trait GazeSource {
    /// The gaze at `t_s`, for an operator who sees `shown` (`None`: that
    /// eye shows nothing yet).
    fn sample(&mut self, t_s: f64, shown: &Stereo<Option<ShownFrame>>) -> GazeSample;
}

/// Plays back the gaze of a recorded trace: at `t_s`, the newest record
/// not after it (times taken relative to the first record).
#[derive(Debug, Clone)]
pub struct ReplayGaze {
    records: Vec<TraceRecord>,
    next: usize,
    current: GazeSample,
}

impl ReplayGaze {
    pub fn new(mut records: Vec<TraceRecord>) -> Self {
        let t0 = records.first().map_or(0.0, |r| r.t_s);
        for r in &mut records {
            r.t_s -= t0;
        }
        Self {
            records,
            next: 0,
            current: Stereo::new(None, None),
        }
    }

    pub fn duration_s(&self) -> f64 {
        self.records.last().map_or(0.0, |r| r.t_s)
    }
}

impl GazeSource for ReplayGaze {
    fn sample(&mut self, t_s: f64, _shown: &Stereo<Option<ShownFrame>>) -> GazeSample {
        while let Some(record) = self.records.get(self.next) {
            if record.t_s > t_s {
                break;
            }
            self.current = record.gaze_sample();
            self.next += 1;
        }
        self.current
    }
}
