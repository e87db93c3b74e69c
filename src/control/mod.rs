//! The one loop that every use shares (docs/design.md §6): robot frames and
//! encoders in, the frame poser decides what each eye is shown, the gaze
//! source looks at it, the controller commands the robot, the trace keeps
//! the tick. Only its ends (robot, gaze source) change between uses.

pub mod realtime;

use crate::config::{Config, PoseFrom};
use crate::gaze::{GazeSource, ShownFrame};
use crate::robot::{CameraFrame, EncoderReading, Robot, RobotError};
use crate::trace::TraceRecord;
use gazexr_core::{
    Controller, EncoderHistory, JointAngles, JointLimits, Lookup, Plausibility, Stereo, TickOutput,
};

/// How much encoder history the poser keeps.
pub const POSE_HISTORY_S: f64 = 1.0;

/// Keeps the newest frame of each eye and poses it from the encoder history
/// at its capture time (or from the newest reading, for comparison).
#[derive(Debug, Clone)]
pub struct FramePoser {
    history: EncoderHistory,
    pose_from: PoseFrom,
    frames: Stereo<Option<CameraFrame>>,
}

impl FramePoser {
    pub fn new(pose_from: PoseFrom) -> Self {
        Self {
            history: EncoderHistory::new(POSE_HISTORY_S),
            pose_from,
            frames: Stereo::new(None, None),
        }
    }

    pub fn pose_from(&self) -> PoseFrom {
        self.pose_from
    }

    pub fn history(&self) -> &EncoderHistory {
        &self.history
    }

    pub fn push_encoders(&mut self, reading: &EncoderReading) {
        self.history.push(reading.t_s, reading.angles);
    }

    /// Takes a frame unless that eye already shows a newer capture.
    pub fn push_frame(&mut self, frame: CameraFrame) {
        let slot = &mut self.frames[frame.eye];
        if slot
            .as_ref()
            .is_none_or(|shown| shown.capture_t_s <= frame.capture_t_s)
        {
            *slot = Some(frame);
        }
    }

    pub fn frame(&self, eye: gazexr_core::Eye) -> Option<&CameraFrame> {
        self.frames[eye].as_ref()
    }

    /// What each eye shows now.
    pub fn shown(&mut self) -> Stereo<Option<ShownFrame>> {
        let (frames, history, pose_from) = (&self.frames, &mut self.history, self.pose_from);
        Stereo::from_fn(|eye| {
            let frame = frames[eye].as_ref()?;
            let (pose, _) = pose_angles(history, pose_from, frame.capture_t_s)?;
            Some(ShownFrame {
                capture_t_s: frame.capture_t_s,
                arrival_t_s: frame.arrival_t_s,
                content: frame.angles_at_capture.unwrap_or(pose),
                pose,
            })
        })
    }
}

impl FramePoser {
    /// What each eye shows, where an eye without any frame is taken to show
    /// one captured at the newest encoder reading: for a controller without
    /// cameras (`gazexr robot`) driven by a scripted operator.
    pub fn shown_or_newest(&mut self) -> Stereo<Option<ShownFrame>> {
        let mut shown = self.shown();
        if let Some((t_s, angles)) = self.history.newest() {
            for eye in gazexr_core::Eye::BOTH {
                shown[eye].get_or_insert(ShownFrame {
                    capture_t_s: t_s,
                    arrival_t_s: t_s,
                    content: angles,
                    pose: angles,
                });
            }
        }
        shown
    }
}

/// The joint angles a frame captured at `capture_t_s` is posed from.
fn pose_angles(
    history: &mut EncoderHistory,
    pose_from: PoseFrom,
    capture_t_s: f64,
) -> Option<(JointAngles, Lookup)> {
    match pose_from {
        PoseFrom::Capture => history.at(capture_t_s),
        PoseFrom::Latest => history
            .newest()
            .map(|(_, angles)| (angles, Lookup::Interpolated)),
    }
}

/// What each eye shows the operator (and so the gaze source).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shown {
    /// The robot's camera frames, posed at their capture times.
    CameraFrames,
    /// No cameras: a capture at the newest encoder reading.
    NewestEncoders,
}

/// The controller and the robot, ticked together.
pub struct ControlLoop<R: Robot> {
    pub controller: Controller,
    pub robot: R,
    pub poser: FramePoser,
    /// Eyes without camera frames see the newest encoders' view
    /// ([`FramePoser::shown_or_newest`]).
    frames_from_encoders: bool,
    last_measured: Option<JointAngles>,
    /// Whether the robot gave a reading at this tick (a trusted one).
    reading_now: bool,
    configured_limits: JointLimits,
    plausibility: Plausibility,
    /// The last reading taken in, trusted or not, and its time.
    previous_reading: Option<(f64, JointAngles)>,
    /// Readings refused as implausible so far (docs/design.md §9.7).
    pub implausible_readings: u64,
}

impl<R: Robot> ControlLoop<R> {
    pub fn new(config: &Config, robot: R) -> Self {
        Self::with_shown(config, robot, Shown::CameraFrames)
    }

    /// A loop whose eyes see `shown`: `gazexr robot` has no cameras, so each
    /// eye "shows" a capture at the newest encoder reading.
    pub fn with_shown(config: &Config, robot: R, shown: Shown) -> Self {
        Self {
            controller: Controller::new(config.control_params(), config.rig()),
            robot,
            poser: FramePoser::new(config.display.pose_from),
            frames_from_encoders: shown == Shown::NewestEncoders,
            last_measured: None,
            reading_now: false,
            configured_limits: config.limits(),
            plausibility: Plausibility::default(),
            previous_reading: None,
            implausible_readings: 0,
        }
    }

    /// Takes in what the robot delivered by `t_s` (frames, encoders).
    pub fn receive(&mut self, t_s: f64) -> Result<(), RobotError> {
        for frame in self.robot.poll_frames(t_s)? {
            self.poser.push_frame(frame);
        }
        // The robot may report tighter bounds once (re)connected: asked
        // first, so that a reading is judged and acted on within them.
        let limits = self.robot.limits_within(self.configured_limits);
        if limits != self.controller.params().limits {
            self.controller.set_limits(limits);
        }
        self.reading_now = false;
        if let Some(reading) = self.robot.read_encoders(t_s)? {
            self.take_reading(t_s, &reading);
        }
        Ok(())
    }

    /// A reading beyond the limits by more than a margin, or one that jumped
    /// faster than an eye turns, is recorded but moves nothing and poses no
    /// frame: it may not be the head's (an impostor, a glitch).
    /// Jumps are timed on our own clock (`now_s`, when the reading was taken
    /// in), never by the reading's stamp, which a peer chooses.
    fn take_reading(&mut self, now_s: f64, reading: &EncoderReading) {
        let limits = self.controller.params().limits;
        let checked =
            self.plausibility
                .check(&limits, self.previous_reading, now_s, &reading.angles);
        self.previous_reading = Some((now_s, reading.angles));
        self.last_measured = Some(reading.angles);
        match checked {
            Ok(()) => {
                self.poser.push_encoders(reading);
                self.reading_now = true;
            }
            Err(why) => {
                self.implausible_readings += 1;
                if self.implausible_readings.is_power_of_two() {
                    log::warn!(
                        "ignoring an implausible encoder reading ({why}); {} so far, the eyes are told to stay still",
                        self.implausible_readings
                    );
                }
            }
        }
    }

    /// One control tick: gaze on what is shown, command, trace record.
    /// Without an encoder reading at this tick the robot is told to stay still.
    pub fn tick(
        &mut self,
        t_s: f64,
        gaze_source: &mut dyn GazeSource,
    ) -> Result<(TraceRecord, TickOutput), RobotError> {
        self.receive(t_s)?;
        let shown = if self.frames_from_encoders {
            self.poser.shown_or_newest()
        } else {
            self.poser.shown()
        };
        let gaze = gaze_source.sample(t_s, &shown);
        let sampled_s = gaze_source.sample_age_s().map(|_, age| t_s - age);
        let measured = self.last_measured.unwrap_or_default();
        let mut out = self
            .controller
            .tick_sampled(t_s, &gaze, sampled_s, &measured);
        // No reading this tick (none yet, or a lost link): the saturation
        // would work from old angles, so the eyes are told to stay still.
        if !self.reading_now {
            out.command = gazexr_core::JointVelocities::ZERO;
        }
        self.robot.send_velocities(t_s, out.command)?;
        let mut record = TraceRecord::input(t_s, &gaze, measured);
        record.tracker = gaze_source.tracker_record();
        record.implausible_readings =
            (self.implausible_readings > 0).then_some(self.implausible_readings);
        record.complete(&out);
        Ok((record, out))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::EncoderReading;
    use gazexr_core::{JointVelocities, Ray};
    use glam::DVec3;

    /// A head at a fixed pose whose own tilt bounds are ±5°.
    struct Narrow {
        at: JointAngles,
        sent: Vec<JointVelocities>,
    }

    impl Robot for Narrow {
        fn read_encoders(&mut self, t_s: f64) -> Result<Option<EncoderReading>, RobotError> {
            Ok(Some(EncoderReading {
                t_s,
                angles: self.at,
            }))
        }
        fn send_velocities(&mut self, _: f64, c: JointVelocities) -> Result<(), RobotError> {
            self.sent.push(c);
            Ok(())
        }
        fn poll_frames(&mut self, _: f64) -> Result<Vec<CameraFrame>, RobotError> {
            Ok(Vec::new())
        }
        fn stop(&mut self, _: f64) -> Result<(), RobotError> {
            Ok(())
        }
        fn limits_within(&self, configured: JointLimits) -> JointLimits {
            JointLimits {
                tilt_deg: [
                    configured.tilt_deg[0].max(-5.0),
                    configured.tilt_deg[1].min(5.0),
                ],
                ..configured
            }
        }
    }

    struct LookUp;

    impl GazeSource for LookUp {
        fn sample(&mut self, _: f64, _: &Stereo<Option<ShownFrame>>) -> gazexr_core::GazeSample {
            let ray = |x: f64| {
                Some(Ray::new(
                    DVec3::new(x, 0.0, 0.0),
                    DVec3::new(0.0, 0.4, -0.8),
                ))
            };
            Stereo::new(ray(-0.032), ray(0.032))
        }
    }

    #[test]
    fn the_robots_own_tighter_limits_bound_the_commands() {
        let config = Config::default();
        // At the robot's tilt bound (inside the config's ±20°), looking up.
        let mut lp = ControlLoop::new(
            &config,
            Narrow {
                at: JointAngles::new(5.0, 0.0, 0.0),
                sent: Vec::new(),
            },
        );
        let period_s = config.control.period_s;
        for k in 0..100 {
            lp.tick(k as f64 * period_s, &mut LookUp).unwrap();
        }
        assert_eq!(lp.controller.params().limits.tilt_deg, [-5.0, 5.0]);
        assert!(lp.robot.sent.iter().all(|c| c.tilt_deg_s <= 0.0));
        // The same gaze below the bound moves the eyes up.
        lp.robot.at = JointAngles::new(0.0, 0.0, 0.0);
        let (_, out) = lp.tick(1.0, &mut LookUp).unwrap();
        assert!(out.command.tilt_deg_s > 1.0, "{:?}", out.command);
    }

    /// A head reading 30° of tilt against a 20° limit (an impostor, a
    /// glitch): the saturation would push back at full speed; instead the
    /// eyes are told to stay still, and the trace counts it. Back in range,
    /// after one more reading to judge the jump by, the eyes move again.
    #[test]
    fn an_implausible_reading_commands_zero_and_is_counted() {
        let config = Config::default();
        let mut lp = ControlLoop::new(
            &config,
            Narrow {
                at: JointAngles::new(0.0, 0.0, 0.0),
                sent: Vec::new(),
            },
        );
        let period_s = config.control.period_s;
        for k in 0..60 {
            lp.tick(k as f64 * period_s, &mut LookUp).unwrap();
        }
        lp.robot.at = JointAngles::new(30.0, 0.0, 0.0);
        let (record, out) = lp.tick(0.6, &mut LookUp).unwrap();
        assert_eq!(out.command, JointVelocities::ZERO);
        assert_eq!(record.implausible_readings, Some(1));
        assert_eq!(
            record.measured.tilt_deg, 30.0,
            "the trace keeps what came in"
        );
        lp.robot.at = JointAngles::new(0.0, 0.0, 0.0);
        // 30° → 0° in a tick is a jump too; the next reading is judged by this one.
        let (record, _) = lp.tick(0.61, &mut LookUp).unwrap();
        assert_eq!(record.implausible_readings, Some(2));
        let (_, out) = lp.tick(0.62, &mut LookUp).unwrap();
        assert!(out.command.tilt_deg_s > 1.0, "{:?}", out.command);
    }
}
