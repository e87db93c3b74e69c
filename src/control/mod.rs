//! The one loop that every use shares (docs/design.md §6): robot frames and
//! encoders in, the frame poser decides what each eye is shown, the gaze
//! source looks at it, the controller commands the robot, the trace keeps
//! the tick. Only its ends (robot, gaze source) change between uses.

pub mod realtime;
#[cfg(test)]
mod sample_time_tests;
pub mod session;

use crate::config::{Config, PoseFrom, Space};
use crate::gaze::{GazeSource, ShownFrame};
use crate::robot::{CameraFrame, EncoderReading, Robot, RobotError};
use crate::trace::TraceRecord;
use gazexr_core::neck::{counter_rotation, neck_command, retarget};
use gazexr_core::{
    Controller, EncoderHistory, HeadAngles, HeadGate, JointAngles, JointLimits, Lookup, NeckAngles,
    NeckFrame, NeckLimits, NeckVelocities, Plausibility, Stereo, TickOutput,
};
use glam::DQuat;

/// How much encoder history the poser keeps.
pub(crate) const POSE_HISTORY_S: f64 = 1.0;

/// Keeps the newest frame of each eye and poses it from the encoder history
/// at its capture time (or from the newest reading, for comparison).
#[derive(Debug, Clone)]
pub struct FramePoser {
    history: EncoderHistory,
    neck_history: EncoderHistory<NeckAngles>,
    pose_from: PoseFrom,
    frames: Stereo<Option<CameraFrame>>,
    /// Where the quads live: world-locked quads are posed on the neck and
    /// against the operator's head (DESIGN §8).
    space: Space,
    /// The operator's head relative to the reference, as last set.
    head_relative: DQuat,
    /// A mono robot's one camera: its frames are both eyes'.
    mono: Option<gazexr_core::Eye>,
}

impl FramePoser {
    pub fn new(pose_from: PoseFrom) -> Self {
        Self::in_space(pose_from, Space::View)
    }

    pub(crate) fn in_space(pose_from: PoseFrom, space: Space) -> Self {
        Self {
            history: EncoderHistory::new(POSE_HISTORY_S),
            neck_history: EncoderHistory::new(POSE_HISTORY_S),
            pose_from,
            frames: Stereo::new(None, None),
            space,
            head_relative: DQuat::IDENTITY,
            mono: None,
        }
    }

    /// Both eyes show `mono`'s frames (a robot with one working camera);
    /// the other camera's are dropped.
    pub(crate) fn with_mono(mut self, mono: Option<gazexr_core::Eye>) -> Self {
        self.mono = mono;
        self
    }

    pub fn space(&self) -> Space {
        self.space
    }

    /// The operator's head now, relative to the reference: what the
    /// world-locked quads are posed against.
    pub(crate) fn set_head(&mut self, head_relative: DQuat) {
        self.head_relative = head_relative;
    }

    pub fn head_relative(&self) -> DQuat {
        self.head_relative
    }

    /// The neck's frame as the operator's head sees it, `hRb·bRn`, for a
    /// quad posed on `neck`; the identity for head-locked quads.
    pub(crate) fn head_from_neck(&self, neck: NeckAngles) -> DQuat {
        self.space.head_from_neck(self.head_relative, neck)
    }

    /// The head in the frame the quads are fixed in: relative to the
    /// reference for world-locked quads, the identity for head-locked ones.
    pub(crate) fn world_from_head(&self) -> DQuat {
        self.space.world_from_head(self.head_relative)
    }

    /// The newest neck reading (zero without a neck).
    pub(crate) fn newest_neck(&self) -> NeckAngles {
        self.neck_history
            .newest()
            .map_or_else(NeckAngles::default, |(_, n)| n)
    }

    pub fn pose_from(&self) -> PoseFrom {
        self.pose_from
    }

    pub(crate) fn history(&self) -> &EncoderHistory {
        &self.history
    }

    pub fn push_encoders(&mut self, reading: &EncoderReading) {
        self.history.push(reading.t_s, reading.angles);
        if let Some(neck) = reading.neck {
            self.neck_history.push(reading.t_s, neck);
        }
    }

    /// Takes a frame unless that eye already shows a newer capture.
    pub fn push_frame(&mut self, frame: CameraFrame) {
        match self.mono {
            Some(m) if frame.eye != m => {}
            Some(m) => {
                self.keep_frame(m.other(), frame.clone());
                self.keep_frame(m, frame);
            }
            None => self.keep_frame(frame.eye, frame),
        }
    }

    fn keep_frame(&mut self, eye: gazexr_core::Eye, frame: CameraFrame) {
        let slot = &mut self.frames[eye];
        if slot
            .as_ref()
            .is_none_or(|shown| shown.capture_t_s <= frame.capture_t_s)
        {
            *slot = Some(frame);
        }
    }

    pub(crate) fn frame(&self, eye: gazexr_core::Eye) -> Option<&CameraFrame> {
        self.frames[eye].as_ref()
    }

    /// What each eye shows now.
    pub fn shown(&mut self) -> Stereo<Option<ShownFrame>> {
        let mut shown = Stereo::new(None, None);
        for eye in gazexr_core::Eye::BOTH {
            let Some(frame) = self.frames[eye].as_ref() else {
                continue;
            };
            let capture_t_s = frame.capture_t_s;
            let (arrival_t_s, angles_at_capture) = (frame.arrival_t_s, frame.angles_at_capture);
            let neck_at_capture = frame.neck_at_capture;
            let eyelid_closed = frame.eyelid_at_capture.unwrap_or(0.0);
            // The long link's frames bring their own angles: posed by them,
            // as captured (no encoders cross the link).
            let (pose, neck_pose) = match (frame.posed_by_frame, angles_at_capture) {
                (true, Some(angles)) => (angles, neck_at_capture.unwrap_or_default()),
                _ => {
                    let Some((pose, _)) =
                        pose_angles(&mut self.history, self.pose_from, capture_t_s)
                    else {
                        continue;
                    };
                    let neck_pose =
                        pose_angles(&mut self.neck_history, self.pose_from, capture_t_s)
                            .map_or_else(NeckAngles::default, |(n, _)| n);
                    (pose, neck_pose)
                }
            };
            shown[eye] = Some(ShownFrame {
                capture_t_s,
                arrival_t_s,
                content: angles_at_capture.unwrap_or(pose),
                neck_content: neck_at_capture.unwrap_or(neck_pose),
                pose,
                neck_pose,
                head_from_neck: self.head_from_neck(neck_pose),
                eyelid_closed,
            });
        }
        shown
    }
}

impl FramePoser {
    /// What each eye shows, where an eye without any frame is taken to show
    /// one captured at the newest encoder reading: for a controller without
    /// cameras (`gazexr robot`) driven by a scripted operator.
    pub(crate) fn shown_or_newest(&mut self) -> Stereo<Option<ShownFrame>> {
        let mut shown = self.shown();
        if let Some((t_s, angles)) = self.history.newest() {
            let neck = self.newest_neck();
            let head_from_neck = self.head_from_neck(neck);
            for eye in gazexr_core::Eye::BOTH {
                shown[eye].get_or_insert(ShownFrame {
                    capture_t_s: t_s,
                    arrival_t_s: t_s,
                    content: angles,
                    neck_content: neck,
                    pose: angles,
                    neck_pose: neck,
                    head_from_neck,
                    eyelid_closed: 0.0,
                });
            }
        }
        shown
    }
}

/// The joint angles a frame captured at `capture_t_s` is posed from.
fn pose_angles<A: gazexr_core::JointReading>(
    history: &mut EncoderHistory<A>,
    pose_from: PoseFrom,
    capture_t_s: f64,
) -> Option<(A, Lookup)> {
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
    pub(crate) controller: Controller,
    pub(crate) robot: R,
    pub(crate) poser: FramePoser,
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
    pub(crate) implausible_readings: u64,
    pub neck: NeckControl,
    /// The heads admitted, by tick time: the head at a gaze sample's own
    /// time where the source cannot say (DESIGN §8).
    heads: EncoderHistory<DQuat>,
}

/// The neck following the operator's head (DESIGN §8): its parameters and
/// what the loop last knew of head and neck.
#[derive(Debug, Clone)]
pub struct NeckControl {
    /// The config has it on and the robot has a neck.
    pub(crate) enabled: bool,
    /// The config's, cut to the robot's own where it reports them.
    pub(crate) limits: NeckLimits,
    configured_limits: NeckLimits,
    pub(crate) gain_per_s: f64,
    pub(crate) max_velocity_deg_s: f64,
    saturation_gain_per_deg: f64,
    /// The control period, the tick over which the eyes counter-rotate.
    period_s: f64,
    pub gate: HeadGate,
    /// The neck's newest trusted reading.
    pub(crate) measured: Option<NeckAngles>,
    /// Which neck joints the robot has (pitch, roll, yaw), as it said last.
    pub(crate) present: [bool; 3],
}

impl NeckControl {
    pub(crate) fn new(config: &Config, robot_has_neck: bool) -> Self {
        Self {
            enabled: config.neck_enabled() && robot_has_neck,
            limits: config.neck_limits(),
            configured_limits: config.neck_limits(),
            gain_per_s: config.neck.gain,
            max_velocity_deg_s: config.neck.max_velocity_deg_s,
            saturation_gain_per_deg: config.control.saturation_gain_per_deg,
            period_s: config.control.period_s,
            gate: HeadGate::new(config.neck.max_head_speed_deg_s),
            measured: None,
            present: [robot_has_neck; 3],
        }
    }

    /// This tick's neck command: toward the retargeted head, zero without
    /// a trusted head pose or neck reading now.
    fn command(&self, head: Option<DQuat>, neck_now: Option<NeckAngles>) -> NeckVelocities {
        let v = match (self.enabled, head, neck_now) {
            (true, Some(head), Some(neck)) => neck_command(
                retarget(head, &self.limits),
                neck,
                &self.limits,
                self.gain_per_s,
                self.max_velocity_deg_s,
                self.saturation_gain_per_deg,
            ),
            _ => NeckVelocities::ZERO,
        };
        // A joint the robot lacks gets nothing, so the eyes counter nothing.
        let [p, r, y] = self.present;
        let only = |present: bool, x: f64| if present { x } else { 0.0 };
        NeckVelocities {
            pitch_deg_s: only(p, v.pitch_deg_s),
            roll_deg_s: only(r, v.roll_deg_s),
            yaw_deg_s: only(y, v.yaw_deg_s),
        }
    }

    /// The head pose `head_raw` (relative to the reference) at `t_s`
    /// through the gate: `None` for one that is no rotation or turned
    /// faster than a head can.
    pub(crate) fn admit_head(&mut self, t_s: f64, head_raw: Option<DQuat>) -> Option<DQuat> {
        head_raw.and_then(|q| self.gate.admit(t_s, q))
    }

    /// One tick of DESIGN §8 for the eyes measured at `eyes`, with the head
    /// taken this tick (`head`, from [`Self::admit_head`]) and the neck's
    /// reading now (`neck_now`, `None`: none trusted this tick): the neck's
    /// command, and the frame the eyes' controller works in.
    /// `head_at_sample` is the head each eye's gaze sample was taken with.
    pub(crate) fn tick(
        &mut self,
        (head, head_at_sample): (Option<DQuat>, Stereo<DQuat>),
        neck_now: Option<NeckAngles>,
        eyes: &JointAngles,
        poser: &FramePoser,
    ) -> NeckTick {
        let command = self.command(head, neck_now);
        let neck = self.measured.unwrap_or_default();
        let space = poser.space();
        let frame = NeckFrame {
            world_from_head: poser.world_from_head(),
            world_from_head_at_sample: Some(head_at_sample.map(|_, &h| space.world_from_head(h))),
            head_from_neck: poser.head_from_neck(neck),
            counter_rate: counter_rotation(neck, command, &eyes.to_eye_angles(), self.period_s),
        };
        NeckTick {
            head,
            command,
            frame,
        }
    }
}

/// What one tick made of the head and the neck.
#[derive(Debug, Clone, Copy)]
pub struct NeckTick {
    /// The head pose taken, relative to the reference; `None`: refused.
    pub head: Option<DQuat>,
    pub(crate) command: NeckVelocities,
    pub(crate) frame: NeckFrame,
}

impl<R: Robot> ControlLoop<R> {
    pub fn new(config: &Config, robot: R) -> Self {
        Self::with_shown(config, robot, Shown::CameraFrames)
    }

    /// A loop whose eyes see `shown`: `gazexr robot` has no cameras, so each
    /// eye "shows" a capture at the newest encoder reading.
    pub(crate) fn with_shown(config: &Config, robot: R, shown: Shown) -> Self {
        let neck = NeckControl::new(config, robot.has_neck());
        Self {
            controller: Controller::new(config.control_params(), config.rig()),
            robot,
            neck,
            poser: FramePoser::in_space(config.display.pose_from, config.display_space())
                .with_mono(config.cameras.mono),
            frames_from_encoders: shown == Shown::NewestEncoders,
            last_measured: None,
            reading_now: false,
            configured_limits: config.limits(),
            plausibility: Plausibility::default(),
            previous_reading: None,
            implausible_readings: 0,
            heads: EncoderHistory::new(POSE_HISTORY_S),
        }
    }

    /// The head each eye's sample was taken with: the source's own word
    /// where it is a rotation, else the admitted head at the sample's time
    /// from the history, else the head now. A sample older than the
    /// hold-over moves nothing, and its head is taken as now's (a tracker
    /// that stopped must not pin a remote neck to an old head).
    fn head_at_sample(
        &self,
        t_s: f64,
        gaze_source: &dyn GazeSource,
        sampled_s: Stereo<f64>,
    ) -> Stereo<DQuat> {
        let now = self.poser.head_relative();
        let told = gaze_source
            .head_at_sample()
            .and_then(gazexr_core::neck::as_rotation);
        let timeout_s = self.controller.params().gaze_timeout_s;
        sampled_s.map(|_, &t| {
            let age_s = t_s - t;
            if age_s.is_nan() || age_s > timeout_s {
                return now;
            }
            told.or_else(|| self.heads.peek(t).map(|(q, _)| q))
                .unwrap_or(now)
        })
    }

    /// The tick's `face` to a robot whose eyelid the session drives (the
    /// simulated head); a real robot's face has threads of its own.
    pub(crate) fn drive_eyelid(&mut self, t_s: f64, face: &crate::face::FaceRecord) {
        if self.robot.has_eyelid() {
            self.robot.send_eyelid(t_s, face.eyelid_closed);
        }
    }

    /// The tick's face (DESIGN §9): the operator's `sample` into `record`
    /// as it came (*in*), and with a `face` what its laws made of it
    /// (nothing followed while `paused`), sent to a simulated eyelid.
    pub(crate) fn tick_face(
        &mut self,
        t_s: f64,
        face: Option<&mut crate::face::FaceDriver>,
        sample: Option<gazexr_core::FaceSample>,
        paused: bool,
        record: &mut TraceRecord,
    ) {
        record.operator_face = sample
            .as_ref()
            .map(|f| crate::face::OperatorFace::of(t_s, f));
        if let Some(face) = face {
            let driven = face.tick(t_s, sample.filter(|_| !paused));
            self.drive_eyelid(t_s, &driven);
            record.face = Some(driven);
        }
    }

    /// Takes in what the robot delivered by `t_s` (frames, encoders).
    pub(crate) fn receive(&mut self, t_s: f64) -> Result<(), RobotError> {
        for frame in self.robot.poll_frames(t_s)? {
            self.poser.push_frame(frame);
        }
        // The robot may report tighter bounds once (re)connected: asked
        // first, so that a reading is judged and acted on within them.
        let limits = self.robot.limits_within(self.configured_limits);
        if limits != self.controller.params().limits {
            self.controller.set_limits(limits);
        }
        self.neck.limits = self.robot.neck_limits_within(self.neck.configured_limits);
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
                self.neck.measured = reading.neck.filter(NeckAngles::is_finite);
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
        // The head first: the quads the operator sees are posed against it.
        let head_raw = gaze_source.head_relative(t_s);
        let head = self.neck.admit_head(t_s, head_raw);
        if let Some(head) = head {
            self.poser.set_head(head);
            self.heads.push(t_s, head);
        }
        let shown = if self.frames_from_encoders {
            self.poser.shown_or_newest()
        } else {
            self.poser.shown()
        };
        let gaze = gaze_source.sample(t_s, &shown);
        let sampled_s = gaze_source.sample_age_s().map(|_, age| t_s - age);
        let head_at_sample = self.head_at_sample(t_s, gaze_source, sampled_s);
        let measured = self.last_measured.unwrap_or_default();
        let neck_now = self.neck.measured.filter(|_| self.reading_now);
        self.neck.present = self.robot.neck_present();
        let NeckTick {
            command: neck_command,
            frame,
            ..
        } = self
            .neck
            .tick((head, head_at_sample), neck_now, &measured, &self.poser);
        let mut out = self
            .controller
            .tick_on(t_s, &gaze, sampled_s, &measured, &frame);
        // No reading this tick (none yet, or a lost link): the saturation
        // would work from old angles, so the eyes are told to stay still.
        if !self.reading_now {
            out.command = gazexr_core::JointVelocities::ZERO;
        }
        // The neck's first: a robot on its own thread sends both when the
        // eyes' command wakes it.
        if self.robot.has_neck() {
            self.robot.send_neck_velocities(t_s, neck_command)?;
        }
        self.robot.send_velocities(t_s, out.command)?;
        let mut record = TraceRecord::input(t_s, &gaze, measured);
        record.head = head_raw
            .and_then(gazexr_core::neck::as_rotation)
            .map(HeadAngles::from_rotation);
        record.head_at_sample = (record.head.is_some() || gaze_source.head_at_sample().is_some())
            .then(|| HeadAngles::from_rotation(head_at_sample.left));
        record.measured_neck = self.neck.measured.filter(|_| self.robot.has_neck());
        record.neck_command = self.robot.has_neck().then_some(neck_command);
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
    use glam::DQuat;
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
                neck: None,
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

    /// A head with a neck: at `neck`, with the joints `present`, and the
    /// device's own yaw range `yaw_stop_deg` where it has one.
    struct NeckHead {
        neck: NeckAngles,
        present: [bool; 3],
        yaw_stop_deg: Option<[f64; 2]>,
    }

    impl Robot for NeckHead {
        fn read_encoders(&mut self, t_s: f64) -> Result<Option<EncoderReading>, RobotError> {
            Ok(Some(EncoderReading {
                t_s,
                angles: JointAngles::default(),
                neck: Some(self.neck),
            }))
        }
        fn send_velocities(&mut self, _: f64, _: JointVelocities) -> Result<(), RobotError> {
            Ok(())
        }
        fn poll_frames(&mut self, _: f64) -> Result<Vec<CameraFrame>, RobotError> {
            Ok(Vec::new())
        }
        fn stop(&mut self, _: f64) -> Result<(), RobotError> {
            Ok(())
        }
        fn has_neck(&self) -> bool {
            true
        }
        fn neck_present(&self) -> [bool; 3] {
            self.present
        }
        fn neck_limits_within(&self, configured: NeckLimits) -> NeckLimits {
            NeckLimits {
                yaw_deg: self.yaw_stop_deg.unwrap_or(configured.yaw_deg),
                ..configured
            }
        }
    }

    /// No yaw joint (`robot.neck_joints.yaw = "none"`, or not on the board).
    const NO_NECK_YAW: NeckHead = NeckHead {
        neck: NeckAngles {
            pitch_deg: 0.0,
            roll_deg: 0.0,
            yaw_deg: 0.0,
        },
        present: [true, true, false],
        yaw_stop_deg: None,
    };

    /// The operator's head turned 20° left and 10° up.
    struct TurnedHead;

    impl GazeSource for TurnedHead {
        fn sample(&mut self, _: f64, _: &Stereo<Option<ShownFrame>>) -> gazexr_core::GazeSample {
            Stereo::new(None, None)
        }
        fn head_relative(&mut self, _: f64) -> Option<DQuat> {
            Some(
                HeadAngles {
                    yaw_deg: 20.0,
                    pitch_deg: 10.0,
                    roll_deg: 0.0,
                }
                .rotation(),
            )
        }
    }

    /// A neck joint the robot lacks is never commanded, and the eyes do not
    /// counter its motion that will never come (they would be driven to a
    /// limit and held there).
    #[test]
    fn a_missing_neck_joint_gets_no_command_and_the_eyes_no_counter_rotation() {
        let config = Config::default();
        let mut lp = ControlLoop::new(&config, NO_NECK_YAW);
        let (record, out) = lp.tick(0.0, &mut TurnedHead).unwrap();
        let neck = record.neck_command.unwrap();
        assert_eq!(neck.yaw_deg_s, 0.0, "{neck:?}");
        assert!(neck.pitch_deg_s > 10.0, "the pitch joint follows: {neck:?}");
        // Only the pitch and the chain's bit of roll are countered: a little
        // version, not the ~100 deg/s a yaw joint's command would bring.
        assert!(out.command.version_deg_s.abs() < 2.0, "{:?}", out.command);
        assert!(
            out.command.tilt_deg_s < -10.0,
            "tilt counters the pitch: {:?}",
            out.command
        );
        // With the yaw joint there, the same head turns the eyes fast.
        lp.neck.present = [true; 3];
        let head = TurnedHead.head_relative(0.0);
        let at_sample = head.unwrap_or_default();
        let full = lp.neck.tick(
            (head, Stereo::new(at_sample, at_sample)),
            Some(NeckAngles::default()),
            &JointAngles::default(),
            &lp.poser,
        );
        assert!(full.command.yaw_deg_s > 100.0, "{:?}", full.command);
        assert!(
            full.frame.counter_rate.version_deg_s > 50.0,
            "{:?}",
            full.frame
        );
    }

    /// The robot's own tighter neck bound holds: at it, a head turned
    /// further asks the neck nothing more, and the eyes counter nothing.
    #[test]
    fn the_robots_own_neck_limits_bound_the_neck() {
        let config = Config::default();
        // The device stops the yaw at ±10°, and the neck is there already.
        let short = NeckHead {
            neck: NeckAngles {
                yaw_deg: 10.0,
                ..NO_NECK_YAW.neck
            },
            present: [true; 3],
            yaw_stop_deg: Some([-10.0, 10.0]),
        };
        let mut lp = ControlLoop::new(&config, short);
        let (record, out) = lp.tick(0.0, &mut TurnedHead).unwrap();
        assert_eq!(lp.neck.limits.yaw_deg, [-10.0, 10.0]);
        let neck = record.neck_command.unwrap();
        assert!(neck.yaw_deg_s.abs() < 1e-9, "{neck:?}");
        assert!(out.command.version_deg_s.abs() < 2.0, "{:?}", out.command);
    }
}
