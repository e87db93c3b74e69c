//! The robot behind one small trait: the simulated head here, the real
//! robot over YARP beside it. The control loop sees only [`Robot`].
//!
//! Times are seconds on the caller's clock (simulated time in `sim`, the
//! program's monotonic clock elsewhere); angles are the robot's degrees.

use std::sync::Arc;
use std::time::Instant;

pub use gazexr_core::{
    Eye, JointAngles, JointLimits, JointVelocities, NeckAngles, NeckLimits, NeckVelocities,
};

pub mod arbitration;
pub mod sim;
pub mod threaded;
pub mod yarp;

/// An encoder reading and the time it was taken (not when it arrived).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EncoderReading {
    pub t_s: f64,
    pub angles: JointAngles,
    /// The neck's joints at the same time, from a robot that drives a neck.
    pub(crate) neck: Option<NeckAngles>,
}

/// One camera image as it arrived from the robot.
#[derive(Debug, Clone)]
pub struct CameraFrame {
    pub eye: Eye,
    /// When the camera took it.
    pub capture_t_s: f64,
    /// When it reached us.
    pub arrival_t_s: f64,
    /// The joint angles at capture where the robot knows them exactly (the
    /// simulator); a real robot's come from the encoder history instead.
    pub angles_at_capture: Option<JointAngles>,
    /// The neck's joints at capture, where the robot knows them exactly.
    pub(crate) neck_at_capture: Option<NeckAngles>,
    /// How closed the eyelid was over the camera at capture (0 open, 1
    /// shut), where the robot draws none into its pixels (the simulator).
    pub eyelid_at_capture: Option<f64>,
    /// The pixels; `None` from a simulator that leaves rendering to the
    /// display (which draws the simulated world from `angles_at_capture`).
    pub image: Option<Arc<image::RgbaImage>>,
    /// The gaze warp the pixels were coded with (the long link's video):
    /// the display undoes it; `None`: the camera's own pixels.
    pub warp: Option<gazexr_core::fovea::WarpShaderParams>,
    /// Posed from `angles_at_capture` and `neck_at_capture`, which came
    /// with the frame (the long link's video: no encoders cross the link).
    pub posed_by_frame: bool,
}

/// The robot link as status lines and traces report it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkReport {
    /// Whether the link to the joints is up.
    pub(crate) up: bool,
    /// Whether the newest command reached the joints.
    pub(crate) command_reached: bool,
    /// How many times the link came up.
    pub(crate) connections: u32,
}

#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    #[error("robot link lost: {0}")]
    LinkLost(String),
    #[error("robot: {0}")]
    Other(String),
}

pub trait Robot: Send {
    /// The newest encoder reading that has arrived by `now_s`.
    fn read_encoders(&mut self, now_s: f64) -> Result<Option<EncoderReading>, RobotError>;
    /// Commands the eye joints' velocities (already saturated).
    fn send_velocities(&mut self, now_s: f64, command: JointVelocities) -> Result<(), RobotError>;
    /// Whether the robot has neck joints that [`Robot::send_neck_velocities`] drives.
    fn has_neck(&self) -> bool {
        false
    }
    /// Which of the neck's joints (pitch, roll, yaw) exist and are driven:
    /// the others get no command, and the eyes counter nothing for them.
    fn neck_present(&self) -> [bool; 3] {
        [self.has_neck(); 3]
    }
    /// Commands the neck joints' velocities (already saturated); nothing
    /// where the robot has no neck.
    fn send_neck_velocities(
        &mut self,
        _now_s: f64,
        _command: NeckVelocities,
    ) -> Result<(), RobotError> {
        Ok(())
    }
    /// Eyes and neck told to hold still (the neck's first, as the loop
    /// sends them); the eyes get theirs even where the neck's fails.
    fn hold_still(&mut self, now_s: f64) -> Result<(), RobotError> {
        let neck = if self.has_neck() {
            self.send_neck_velocities(now_s, NeckVelocities::ZERO)
        } else {
            Ok(())
        };
        let eyes = self.send_velocities(now_s, JointVelocities::ZERO);
        neck.and(eyes)
    }
    /// Camera frames that arrived since the last call.
    fn poll_frames(&mut self, now_s: f64) -> Result<Vec<CameraFrame>, RobotError>;
    /// Zero velocities and leave the robot as it was found.
    fn stop(&mut self, now_s: f64) -> Result<(), RobotError>;
    /// The `configured` limits, cut to what the robot itself reports.
    fn limits_within(&self, configured: JointLimits) -> JointLimits {
        configured
    }
    /// The neck's `configured` limits, cut to what the robot reports.
    fn neck_limits_within(&self, configured: NeckLimits) -> NeckLimits {
        configured
    }
    /// Put the eyes back at zero at once, where the robot can (the
    /// simulator); `false` where it cannot.
    fn recentre(&mut self) -> bool {
        false
    }
    /// Whether [`Robot::home`] can move the real eyes home.
    fn can_home(&self) -> bool {
        false
    }
    /// How much longer than the link's own exchanges a stop may take (the
    /// eyes homed at exit).
    fn stop_extra(&self) -> std::time::Duration {
        std::time::Duration::ZERO
    }
    /// The real eyes to their home in position mode, then velocity mode
    /// again (`robot.home_deg`); `false` where the robot cannot. It may be
    /// carried out later (a robot on its own thread).
    fn home(&mut self) -> bool {
        false
    }
    /// The link's state in a few words, for status lines.
    fn link_status(&self) -> String {
        "simulated head".into()
    }
    /// The link's state for traces and summaries; a robot without a link
    /// (the simulator) is always up and takes every command.
    fn link_report(&self) -> LinkReport {
        LinkReport {
            up: true,
            command_reached: true,
            connections: 1,
        }
    }
    /// Zero velocities and let go, leaving the control modes as they are:
    /// another controller takes the eyes over. Without a shared robot,
    /// the same as [`Robot::stop`].
    fn give_way(&mut self, now_s: f64) -> Result<(), RobotError> {
        self.stop(now_s)
    }
    /// The caller's times are seconds since `epoch`: a robot that stamps
    /// arrivals with `Instant`s maps them exactly, whatever `now_s` a call
    /// is given (a tick's scheduled time lags the true now).
    fn use_clock(&mut self, _epoch: Instant) {}
    /// Whether the robot's eyelid is driven through [`Robot::send_eyelid`]
    /// (the simulated head); a real robot's face has a driver of its own
    /// ([`crate::face::FaceDriver`]).
    fn has_eyelid(&self) -> bool {
        false
    }
    /// The eyelid to `closed` (0 open, 1 shut), where [`Robot::has_eyelid`].
    fn send_eyelid(&mut self, _now_s: f64, _closed: f64) {}
}

impl<R: Robot + ?Sized> Robot for Box<R> {
    fn read_encoders(&mut self, now_s: f64) -> Result<Option<EncoderReading>, RobotError> {
        (**self).read_encoders(now_s)
    }
    fn send_velocities(&mut self, now_s: f64, command: JointVelocities) -> Result<(), RobotError> {
        (**self).send_velocities(now_s, command)
    }
    fn has_neck(&self) -> bool {
        (**self).has_neck()
    }
    fn neck_present(&self) -> [bool; 3] {
        (**self).neck_present()
    }
    fn send_neck_velocities(
        &mut self,
        now_s: f64,
        command: NeckVelocities,
    ) -> Result<(), RobotError> {
        (**self).send_neck_velocities(now_s, command)
    }
    fn poll_frames(&mut self, now_s: f64) -> Result<Vec<CameraFrame>, RobotError> {
        (**self).poll_frames(now_s)
    }
    fn stop(&mut self, now_s: f64) -> Result<(), RobotError> {
        (**self).stop(now_s)
    }
    fn limits_within(&self, configured: JointLimits) -> JointLimits {
        (**self).limits_within(configured)
    }
    fn neck_limits_within(&self, configured: NeckLimits) -> NeckLimits {
        (**self).neck_limits_within(configured)
    }
    fn recentre(&mut self) -> bool {
        (**self).recentre()
    }
    fn can_home(&self) -> bool {
        (**self).can_home()
    }
    fn stop_extra(&self) -> std::time::Duration {
        (**self).stop_extra()
    }
    fn home(&mut self) -> bool {
        (**self).home()
    }
    fn link_status(&self) -> String {
        (**self).link_status()
    }
    fn link_report(&self) -> LinkReport {
        (**self).link_report()
    }
    fn give_way(&mut self, now_s: f64) -> Result<(), RobotError> {
        (**self).give_way(now_s)
    }
    fn has_eyelid(&self) -> bool {
        (**self).has_eyelid()
    }
    fn send_eyelid(&mut self, now_s: f64, closed: f64) {
        (**self).send_eyelid(now_s, closed)
    }
    fn use_clock(&mut self, epoch: Instant) {
        (**self).use_clock(epoch)
    }
}
