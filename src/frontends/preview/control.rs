//! The preview's end of the control session ([`crate::control::session`]):
//! the mouse's gaze and the arrow keys' head, handed over by the display
//! thread into a one-value slot that the session's gaze source reads each
//! tick. The session does the rest: the loop on the robot (the simulated
//! head, or the real one over YARP), the trace, the gaze link.
//!
//! It knows no window and no GPU.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use crate::config::Config;
use crate::control::session::{ControlSession, SessionSetup};
use crate::control::Shown;
use crate::gaze::link::GazeSender;
use crate::gaze::{GazeSource, ShownFrame};
use crate::lab::LiveLab;
use crate::robot::Robot;
use crate::trace::TraceSink;
use gazexr_core::{GazeSample, HeadAngles, Ray, Stereo};
use gazexr_sync::Latest;

/// What the display thread hands over: the mouse gaze (`None`: no samples,
/// the pointer away or a blink) and the simulated operator head, relative
/// to the reference (DESIGN §8).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct Operator {
    pub(crate) gaze: Option<Stereo<Ray>>,
    pub(crate) head: HeadAngles,
    /// The face (DESIGN §9): the eyes closed while a blink button is held,
    /// and the expression the number keys chose.
    pub(crate) blinking: bool,
    pub(crate) expression: Option<gazexr_core::Signal>,
}

/// The mouse as a gaze source, and the arrow keys as the head: the newest
/// hand-over, the same for every tick until changed.
struct MouseGaze {
    slot: Arc<Latest<Operator>>,
    now: Operator,
}

impl MouseGaze {
    fn refresh(&mut self) {
        if let Some(newest) = self.slot.drain().pop() {
            self.now = newest;
        }
    }
}

impl GazeSource for MouseGaze {
    fn sample(&mut self, _t_s: f64, _shown: &Stereo<Option<ShownFrame>>) -> GazeSample {
        self.refresh();
        match &self.now.gaze {
            Some(rays) => rays.map(|_, r| Some(*r)),
            None => Stereo::new(None, None),
        }
    }

    fn head_relative(&mut self, _t_s: f64) -> Option<glam::DQuat> {
        self.refresh();
        Some(self.now.head.rotation())
    }

    /// The keys' face: open eyes but while blinking, the chosen expression
    /// fully on (its signal for both eyes where it is per eye).
    fn face(&self, t_s: f64) -> Option<gazexr_core::FaceSample> {
        let mut signals = gazexr_core::FaceSignals::default();
        let open = if self.now.blinking { 0.0 } else { 1.0 };
        signals.eyes[0] = Stereo::new(Some(open), Some(open));
        if let Some(s) = self.now.expression {
            for (name, signal, _) in gazexr_core::face::NAMED {
                if signal == s {
                    signals.set_named(name, 1.0);
                }
            }
        }
        Some(gazexr_core::FaceSample {
            sampled_s: t_s,
            valid: true,
            signals,
        })
    }
}

/// A fresh trace file name in the working folder.
pub(crate) fn new_trace_path() -> PathBuf {
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    PathBuf::from(format!("gazexr-trace-{stamp}.jsonl"))
}

/// The robot the preview drives, and where the gaze goes when the
/// controller runs elsewhere.
pub struct RobotEnd {
    pub robot: Box<dyn Robot>,
    pub gaze_sender: Option<GazeSender>,
    /// With the controller here: the robot's face, driven by this session.
    pub face: Option<crate::face::FaceDriver>,
}

/// The preview's session and the slot its display thread hands over into.
pub(crate) struct PreviewSession {
    pub(crate) session: ControlSession,
    operator: Arc<Latest<Operator>>,
}

impl PreviewSession {
    /// Starts the session on `end`'s robot at `start`, recording `trace`
    /// from the start. A trace that cannot be created is said on the HUD,
    /// and ends the preview with an error when it closes.
    pub(crate) fn start(
        config: &Config,
        start: Instant,
        trace: Option<PathBuf>,
        end: RobotEnd,
        lab: Arc<LiveLab>,
    ) -> std::io::Result<Self> {
        let operator = Latest::shared(1);
        let gaze = MouseGaze {
            slot: operator.clone(),
            now: Operator::default(),
        };
        let trace = trace.map(|p| TraceSink::create(&p));
        let session = ControlSession::start(
            config,
            SessionSetup {
                robot: end.robot,
                gaze: Box::new(gaze),
                shown: Shown::CameraFrames,
                start,
                trace,
                gaze_sender: end.gaze_sender,
                lab: Some(lab),
                link_in_trace: false,
                trace_extra: serde_json::Map::new(),
                video_out: None,
                face: end.face,
            },
        )?;
        Ok(Self { session, operator })
    }

    /// The operator's newest gaze and head, for the next tick.
    pub(crate) fn hand_over(&self, operator: Operator) {
        self.operator.put(operator);
    }
}
