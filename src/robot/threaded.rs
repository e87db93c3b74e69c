//! A robot on a thread of its own: [`ThreadedRobot`] runs another [`Robot`]
//! in a background thread at a fixed period and trades with it through a
//! mailbox, so that its network work (a reconnection's RPCs over a long
//! link) never holds up the caller, a headset's frame loop. Commands are
//! handed over (the newest wins), readings and frames picked up.
//!
//! Times: both sides count seconds from one epoch, the caller's once it
//! says where its clock starts ([`Robot::use_clock`]; until then, from the
//! spawn), so readings and frames need no conversion.
//!
//! Safety: a caller that stops sending commands (a stalled frame loop)
//! gets the eyes stopped after [`WATCHDOG_PERIODS`] periods; a robot thread
//! that died makes every call fail.

use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use gazexr_sync::Latest;

use super::{
    CameraFrame, EncoderReading, JointLimits, JointVelocities, LinkReport, NeckLimits,
    NeckVelocities, Robot, RobotError,
};

struct Mailbox {
    epoch: Instant,
    /// The caller's epoch, to hand to the inner robot.
    new_epoch: Option<Instant>,
    reading: Option<EncoderReading>,
    /// The inner robot's answer for the configured limits.
    limits: Option<JointLimits>,
    configured_limits: Option<JointLimits>,
    /// The same for the neck's.
    neck_limits: Option<NeckLimits>,
    configured_neck_limits: Option<NeckLimits>,
    link_status: String,
    link_report: LinkReport,
    neck_present: [bool; 3],
    error: Option<RobotError>,
    /// A command was put since the thread last looked.
    command_waiting: bool,
    stop: Option<Ending>,
    stopped: Option<Result<(), RobotError>>,
    /// Homing asked for, not yet begun.
    home: bool,
}

/// How the thread ends the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Ending {
    Stop,
    GiveWay,
}

/// Most frames kept for the caller between two polls (the newest win).
const MAX_PENDING_FRAMES: usize = 16;

/// Without a new command for this many periods, the eyes get a zero velocity.
pub(crate) const WATCHDOG_PERIODS: u32 = 3;

struct Shared {
    mailbox: Mutex<Mailbox>,
    wake: Condvar,
    /// The caller's newest command and when it was sent (the newest wins).
    command: Latest<(JointVelocities, Instant)>,
    /// The caller's newest neck command; it goes out with the eyes' next
    /// (the caller hands it over first).
    neck_command: Latest<NeckVelocities>,
    /// Frames for the caller between two polls (the newest win).
    frames: Latest<CameraFrame>,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Mailbox> {
        self.mailbox.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// Runs `R` on its own thread; see the module doc.
pub struct ThreadedRobot {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
    /// The inner robot's, as it said at the spawn.
    has_neck: bool,
    can_home: bool,
    /// [`STOP_BUDGET`] plus the inner robot's [`Robot::stop_extra`].
    stop_budget: Duration,
}

impl ThreadedRobot {
    /// Starts `robot`'s thread, which serves it every `period`.
    pub fn spawn<R: Robot + 'static>(mut robot: R, period: Duration) -> Result<Self, RobotError> {
        let epoch = Instant::now();
        robot.use_clock(epoch);
        let has_neck = robot.has_neck();
        let can_home = robot.can_home();
        let stop_budget = STOP_BUDGET + robot.stop_extra();
        let shared = Arc::new(Shared {
            mailbox: Mutex::new(Mailbox {
                epoch,
                new_epoch: None,
                reading: None,
                limits: None,
                configured_limits: None,
                neck_limits: None,
                configured_neck_limits: None,
                link_status: robot.link_status(),
                link_report: robot.link_report(),
                neck_present: robot.neck_present(),
                error: None,
                command_waiting: false,
                stop: None,
                stopped: None,
                home: false,
            }),
            wake: Condvar::new(),
            command: Latest::new(),
            neck_command: Latest::new(),
            frames: Latest::with_capacity(MAX_PENDING_FRAMES),
        });
        let inner = shared.clone();
        let thread = std::thread::Builder::new()
            .name("robot".into())
            .spawn(move || serve(&mut robot, &inner, period))
            .map_err(|e| RobotError::Other(format!("cannot start the robot thread: {e}")))?;
        Ok(Self {
            shared,
            thread: Some(thread),
            has_neck,
            can_home,
            stop_budget,
        })
    }

    /// The thread's error, or that it is gone.
    fn check(&self) -> Result<(), RobotError> {
        if let Some(e) = self.shared.lock().error.take() {
            return Err(e);
        }
        if self.thread.as_ref().is_none_or(|t| t.is_finished()) {
            return Err(RobotError::LinkLost("the robot thread has ended".into()));
        }
        Ok(())
    }

    /// Asks the thread to end the robot and waits for its answer, at most
    /// [`STOP_BUDGET`] (plus the homing time where the eyes go home at
    /// exit): a head or name server that hangs must not hold up an exit
    /// (the head's own velocity watchdog then stops the eyes, and the next
    /// start puts back the modes from its record).
    fn end(&mut self, ending: Ending) -> Result<(), RobotError> {
        let deadline = Instant::now() + self.stop_budget;
        let mut m = self.shared.lock();
        m.stop = Some(ending);
        self.shared.wake.notify_all();
        while m.stopped.is_none() && self.thread.as_ref().is_some_and(|t| !t.is_finished()) {
            if Instant::now() >= deadline {
                drop(m);
                // Left to finish, or to die with the process.
                self.thread = None;
                return Err(RobotError::LinkLost(format!(
                    "the robot did not confirm the stop within {} s; its velocity watchdog \
                     stops the eyes, and the next start puts back their modes",
                    self.stop_budget.as_secs_f64()
                )));
            }
            m = self
                .shared
                .wake
                .wait_timeout(m, Duration::from_millis(50))
                .map(|(g, _)| g)
                .unwrap_or_else(|p| p.into_inner().0);
        }
        let result = m.stopped.take().unwrap_or_else(|| {
            Err(RobotError::Other(
                "the robot thread ended before it could stop the robot".into(),
            ))
        });
        drop(m);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        result
    }
}

/// The most an exit waits for the robot thread to stop the robot.
pub(crate) const STOP_BUDGET: Duration = Duration::from_millis(1500);

fn serve<R: Robot>(robot: &mut R, shared: &Shared, period: Duration) {
    let watchdog = period * WATCHDOG_PERIODS;
    let mut commanded_at: Option<Instant> = None;
    loop {
        let (epoch, new_epoch, stop, configured, configured_neck, home) = {
            let mut m = shared.lock();
            let c = (m.configured_limits, m.configured_neck_limits);
            let home = std::mem::take(&mut m.home);
            (m.epoch, m.new_epoch.take(), m.stop, c.0, c.1, home)
        };
        if let Some(e) = new_epoch {
            robot.use_clock(e);
        }
        if home && stop.is_none() {
            // Position mode for a while: the caller's commands wait, and a
            // stop asked for meanwhile is taken next round.
            robot.home();
            commanded_at = None;
            continue;
        }
        let now_s = epoch.elapsed().as_secs_f64();
        if let Some(ending) = stop {
            let result = match ending {
                Ending::Stop => robot.stop(now_s),
                Ending::GiveWay => robot.give_way(now_s),
            };
            shared.lock().stopped = Some(result);
            shared.wake.notify_all();
            return;
        }
        let command = shared.command.take().map(|(c, at)| {
            commanded_at = Some(at);
            c
        });
        let stalled = commanded_at.is_none_or(|at| at.elapsed() > watchdog);
        let neck = shared.neck_command.take();
        let sent = command_round(robot, now_s, command, neck, stalled);
        publish(
            robot,
            shared,
            (epoch, now_s),
            (configured, configured_neck),
            sent,
        );
        // Sleep a period, or until a command or a stop comes.
        let m = shared.lock();
        let _ = shared
            .wake
            .wait_timeout_while(m, period, |m| m.stop.is_none() && !m.command_waiting)
            .map(|(mut m, _)| m.command_waiting = false);
    }
}

/// Sends this round's command: the caller's newest, or a zero once the
/// caller fell silent, every round, so that a zero dropped by a link that
/// was down goes out once it is up.
fn command_round<R: Robot>(
    robot: &mut R,
    now_s: f64,
    command: Option<JointVelocities>,
    neck: Option<NeckVelocities>,
    stalled: bool,
) -> Result<(), RobotError> {
    let (command, neck) = if stalled {
        (Some(JointVelocities::ZERO), Some(NeckVelocities::ZERO))
    } else {
        (command, neck)
    };
    if let (Some(v), true) = (neck, robot.has_neck()) {
        robot.send_neck_velocities(now_s, v)?;
    }
    match command {
        Some(c) => robot.send_velocities(now_s, c),
        None => Ok(()),
    }
}

/// Reads the robot and leaves what it said for the caller; the first error
/// of the round (the command's, else a read's) is kept for the caller too.
fn publish<R: Robot>(
    robot: &mut R,
    shared: &Shared,
    (epoch, now_s): (Instant, f64),
    (configured, configured_neck): (Option<JointLimits>, Option<NeckLimits>),
    sent: Result<(), RobotError>,
) {
    let mut error = sent.err();
    let reading = robot.read_encoders(now_s);
    let frames = robot.poll_frames(now_s);
    let limits = configured.map(|c| robot.limits_within(c));
    let neck_limits = configured_neck.map(|c| robot.neck_limits_within(c));
    let status = robot.link_status();
    let report = robot.link_report();
    let neck_present = robot.neck_present();
    let mut m = shared.lock();
    m.neck_present = neck_present;
    // The caller changed the clock during this round: what it read is
    // timed on the old one and goes.
    let (reading, frames) = if m.epoch == epoch {
        (reading, frames)
    } else {
        (Ok(None), Ok(Vec::new()))
    };
    match reading {
        // None too: a lost link must not leave an old reading standing.
        Ok(r) => m.reading = r,
        Err(e) => {
            m.reading = None;
            error = error.or(Some(e));
        }
    }
    match frames {
        Ok(f) => f.into_iter().for_each(|frame| {
            shared.frames.put(frame);
        }),
        Err(e) => error = error.or(Some(e)),
    }
    if limits.is_some() {
        m.limits = limits;
    }
    if neck_limits.is_some() {
        m.neck_limits = neck_limits;
    }
    m.link_status = status;
    m.link_report = report;
    if error.is_some() {
        m.error = error;
    }
}

impl Robot for ThreadedRobot {
    fn can_home(&self) -> bool {
        self.can_home
    }

    /// Asked of the robot's thread, which homes the eyes on its next round.
    fn home(&mut self) -> bool {
        if !self.can_home {
            return false;
        }
        self.shared.lock().home = true;
        self.shared.wake.notify_all();
        true
    }

    /// No reading while the caller has asked for limits that the robot's
    /// thread has not cut to the robot's own yet: nothing is commanded
    /// within bounds wider than the robot's.
    fn read_encoders(&mut self, _now_s: f64) -> Result<Option<EncoderReading>, RobotError> {
        self.check()?;
        let m = self.shared.lock();
        let limits_pending = m.configured_limits.is_some() && m.limits.is_none();
        Ok(if limits_pending { None } else { m.reading })
    }

    /// Hands the command over and wakes the thread, which sends it at once
    /// (not at its next round: the saturation's loop has no delay to spare).
    fn send_velocities(&mut self, _now_s: f64, command: JointVelocities) -> Result<(), RobotError> {
        self.check()?;
        self.shared.command.put((command, Instant::now()));
        self.shared.lock().command_waiting = true;
        self.shared.wake.notify_all();
        Ok(())
    }

    fn has_neck(&self) -> bool {
        self.has_neck
    }

    fn neck_present(&self) -> [bool; 3] {
        self.shared.lock().neck_present
    }

    /// Kept for the thread's next round, which the eyes' command starts.
    fn send_neck_velocities(
        &mut self,
        _now_s: f64,
        command: NeckVelocities,
    ) -> Result<(), RobotError> {
        self.check()?;
        self.shared.neck_command.put(command);
        Ok(())
    }

    fn poll_frames(&mut self, _now_s: f64) -> Result<Vec<CameraFrame>, RobotError> {
        self.check()?;
        Ok(self.shared.frames.drain())
    }

    fn stop(&mut self, _now_s: f64) -> Result<(), RobotError> {
        self.end(Ending::Stop)
    }

    fn give_way(&mut self, _now_s: f64) -> Result<(), RobotError> {
        self.end(Ending::GiveWay)
    }

    fn limits_within(&self, configured: JointLimits) -> JointLimits {
        let mut m = self.shared.lock();
        m.configured_limits = Some(configured);
        m.limits.unwrap_or(configured)
    }

    fn neck_limits_within(&self, configured: NeckLimits) -> NeckLimits {
        let mut m = self.shared.lock();
        m.configured_neck_limits = Some(configured);
        m.neck_limits.unwrap_or(configured)
    }

    fn link_status(&self) -> String {
        self.shared.lock().link_status.clone()
    }

    fn link_report(&self) -> LinkReport {
        self.shared.lock().link_report
    }

    fn use_clock(&mut self, epoch: Instant) {
        let mut m = self.shared.lock();
        m.epoch = epoch;
        m.new_epoch = Some(epoch);
        // What was picked up on the old clock is dropped.
        m.reading = None;
        self.shared.frames.drain();
    }
}

impl Drop for ThreadedRobot {
    fn drop(&mut self) {
        if self.thread.is_some() {
            let _ = self.stop(0.0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::Eye;
    use gazexr_core::JointAngles;

    /// A robot whose every call is slow, like a reconnection over a long link.
    struct Slow {
        sent: Arc<Mutex<Vec<JointVelocities>>>,
        stopped: Arc<Mutex<bool>>,
    }

    impl Robot for Slow {
        fn read_encoders(&mut self, now_s: f64) -> Result<Option<EncoderReading>, RobotError> {
            std::thread::sleep(Duration::from_millis(30));
            Ok(Some(EncoderReading {
                t_s: now_s - 0.01,
                angles: JointAngles::new(1.0, 2.0, 3.0),
                neck: None,
            }))
        }
        fn send_velocities(&mut self, _: f64, c: JointVelocities) -> Result<(), RobotError> {
            self.sent.lock().unwrap().push(c);
            Ok(())
        }
        fn poll_frames(&mut self, now_s: f64) -> Result<Vec<CameraFrame>, RobotError> {
            Ok(vec![CameraFrame {
                eye: Eye::Left,
                capture_t_s: now_s - 0.05,
                arrival_t_s: now_s,
                angles_at_capture: None,
                neck_at_capture: None,
                eyelid_at_capture: None,
                image: None,
                warp: None,
                posed_by_frame: false,
            }])
        }
        fn stop(&mut self, _: f64) -> Result<(), RobotError> {
            *self.stopped.lock().unwrap() = true;
            Ok(())
        }
    }

    #[test]
    fn calls_return_at_once_on_the_callers_clock_and_a_silent_caller_stops_the_eyes() {
        let sent = Arc::new(Mutex::new(Vec::new()));
        let stopped = Arc::new(Mutex::new(false));
        let slow = Slow {
            sent: sent.clone(),
            stopped: stopped.clone(),
        };
        let mut robot = ThreadedRobot::spawn(slow, Duration::from_millis(5)).unwrap();
        let caller_epoch = Instant::now() - Duration::from_secs(100);
        robot.use_clock(caller_epoch);
        let now = || caller_epoch.elapsed().as_secs_f64();
        let v = JointVelocities {
            tilt_deg_s: 1.0,
            version_deg_s: 0.0,
            vergence_deg_s: 0.0,
        };
        let t0 = Instant::now();
        let mut reading = None;
        while reading.is_none() {
            robot.send_velocities(now(), v).unwrap();
            reading = robot.read_encoders(now()).unwrap();
            assert!(t0.elapsed() < Duration::from_secs(5));
        }
        // No call waits for the slow robot: 100 reads in line behind it
        // would take 3 s.
        let t1 = Instant::now();
        for _ in 0..100 {
            robot.read_encoders(now()).unwrap();
        }
        assert!(t1.elapsed() < Duration::from_secs(1), "{:?}", t1.elapsed());
        // On the caller's clock: taken 10 ms before the thread's now, at
        // most a round or two ago (not 100 s off).
        let age = now() - reading.unwrap().t_s;
        assert!((0.009..0.5).contains(&age), "reading age {age}");
        // The round that gave the reading left its frame too.
        let frames = robot.poll_frames(now()).unwrap();
        assert!(!frames.is_empty(), "no frame from the rounds so far");
        assert!(frames.iter().all(|f| (now() - f.capture_t_s) < 0.5));
        // The caller falls silent: the eyes get a zero velocity, every
        // round (one zero could be lost on a link that is down). Three
        // zeros take about 0.1 s (a watchdog of 3 × 5 ms, rounds of 30 ms).
        let silent = Instant::now();
        loop {
            let sent = sent.lock().unwrap();
            assert!(sent.contains(&v));
            let zeros = sent
                .iter()
                .rev()
                .take_while(|c| **c == JointVelocities::ZERO)
                .count();
            if zeros >= 3 {
                break;
            }
            assert!(
                silent.elapsed() < Duration::from_secs(1),
                "{zeros} zeros since the caller fell silent: {sent:?}"
            );
            drop(sent);
            std::thread::sleep(Duration::from_millis(10));
        }
        robot.stop(now()).unwrap();
        assert!(*stopped.lock().unwrap());
        // Once stopped, every call says the thread is gone.
        assert!(robot.read_encoders(now()).is_err());
    }

    /// A quick robot whose own bounds are tighter than the configured ones
    /// and that notes when each command reaches it.
    struct Tight {
        sent_at: Arc<Mutex<Vec<(Instant, JointVelocities)>>>,
    }

    impl Robot for Tight {
        fn read_encoders(&mut self, now_s: f64) -> Result<Option<EncoderReading>, RobotError> {
            Ok(Some(EncoderReading {
                t_s: now_s,
                angles: JointAngles::new(0.0, 0.0, 0.0),
                neck: None,
            }))
        }
        fn send_velocities(&mut self, _: f64, v: JointVelocities) -> Result<(), RobotError> {
            self.sent_at.lock().unwrap().push((Instant::now(), v));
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
                tilt_deg: [-5.0, 5.0],
                ..configured
            }
        }
    }

    #[test]
    fn no_reading_before_the_robots_limits_and_commands_go_out_at_once() {
        let sent_at = Arc::new(Mutex::new(Vec::new()));
        // A period of 1 s: anything done sooner was not the periodic round.
        let mut robot = ThreadedRobot::spawn(
            Tight {
                sent_at: sent_at.clone(),
            },
            Duration::from_secs(1),
        )
        .unwrap();
        // The first round, at once: a reading, while no limits are asked for.
        let t0 = Instant::now();
        while robot.read_encoders(0.0).unwrap().is_none() {
            assert!(t0.elapsed() < Duration::from_millis(500), "no first round");
            std::thread::sleep(Duration::from_millis(1));
        }
        let configured = JointLimits {
            tilt_deg: [-20.0, 20.0],
            version_deg: [-25.0, 25.0],
            vergence_deg: [0.0, 10.0],
        };
        // Asked for limits the thread has not cut yet: the configured ones,
        // and the reading it has is withheld, not to be acted on within them.
        assert_eq!(robot.limits_within(configured), configured);
        assert!(robot.read_encoders(0.0).unwrap().is_none());
        // A command wakes the thread: it is sent, and the limits cut, long
        // before the next periodic round.
        // (The first round sent a zero: nobody had commanded yet.)
        let v = JointVelocities::new(1.0, 0.0, 0.0);
        let handed = Instant::now();
        robot.send_velocities(0.0, v).unwrap();
        let sent = || {
            sent_at
                .lock()
                .unwrap()
                .iter()
                .find(|(_, c)| *c == v)
                .map(|(at, _)| *at)
        };
        let t0 = Instant::now();
        while sent().is_none() {
            assert!(
                t0.elapsed() < Duration::from_millis(500),
                "not sent at once"
            );
            std::thread::sleep(Duration::from_millis(1));
        }
        let delay = sent().unwrap().duration_since(handed);
        // The same round cuts the limits; the reading is given again.
        while robot.limits_within(configured).tilt_deg != [-5.0, 5.0] {
            assert!(
                handed.elapsed() < Duration::from_millis(500),
                "limits not cut in the command's round"
            );
            std::thread::sleep(Duration::from_millis(1));
        }
        assert!(robot.read_encoders(0.0).unwrap().is_some());
        eprintln!("command sent {delay:?} after it was handed over (period 1 s)");
        assert!(delay < Duration::from_millis(100), "sent after {delay:?}");
        robot.stop(0.0).unwrap();
    }
}
