//! A robot on a thread of its own: [`ThreadedRobot`] runs another [`Robot`]
//! in a background thread at a fixed period and trades with it through a
//! mailbox, so that its network work (a reconnection's RPCs over a long
//! link) never holds up the caller, a headset's frame loop. Commands are
//! handed over (the newest wins), readings and frames picked up.
//!
//! Times: the inner robot runs on the thread's clock; readings and frames
//! are moved onto the caller's clock by the difference of the two clocks at
//! each call, so the caller sees one time base as with the robot itself.

use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::{CameraFrame, EncoderReading, JointLimits, JointVelocities, Robot, RobotError};

#[derive(Default)]
struct Mailbox {
    command: Option<JointVelocities>,
    reading: Option<EncoderReading>,
    frames: Vec<CameraFrame>,
    /// The inner robot's answer for the configured limits.
    limits: Option<JointLimits>,
    configured_limits: Option<JointLimits>,
    link_status: String,
    error: Option<RobotError>,
    stop: bool,
    stopped: Option<Result<(), RobotError>>,
}

/// Most frames kept for the caller between two polls (the newest win).
const MAX_PENDING_FRAMES: usize = 16;

struct Shared {
    mailbox: Mutex<Mailbox>,
    wake: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Mailbox> {
        self.mailbox.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// Runs `R` on its own thread; see the module doc.
pub struct ThreadedRobot {
    shared: Arc<Shared>,
    epoch: Instant,
    thread: Option<JoinHandle<()>>,
}

impl ThreadedRobot {
    /// Starts `robot`'s thread, which serves it every `period`.
    pub fn spawn<R: Robot + 'static>(mut robot: R, period: Duration) -> Result<Self, RobotError> {
        let shared = Arc::new(Shared {
            mailbox: Mutex::new(Mailbox {
                link_status: robot.link_status(),
                ..Mailbox::default()
            }),
            wake: Condvar::new(),
        });
        let epoch = Instant::now();
        let inner = shared.clone();
        let thread = std::thread::Builder::new()
            .name("robot".into())
            .spawn(move || serve(&mut robot, &inner, epoch, period))
            .map_err(|e| RobotError::Other(format!("cannot start the robot thread: {e}")))?;
        Ok(Self {
            shared,
            epoch,
            thread: Some(thread),
        })
    }

    /// The caller's clock minus the thread's, now.
    fn offset_s(&self, now_s: f64) -> f64 {
        now_s - self.epoch.elapsed().as_secs_f64()
    }

    fn take_error(&self) -> Result<(), RobotError> {
        match self.shared.lock().error.take() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }
}

fn serve<R: Robot>(robot: &mut R, shared: &Shared, epoch: Instant, period: Duration) {
    let mut next = Instant::now();
    loop {
        let now_s = epoch.elapsed().as_secs_f64();
        let (command, stop, configured) = {
            let mut m = shared.lock();
            (m.command.take(), m.stop, m.configured_limits)
        };
        if stop {
            let result = robot.stop(now_s);
            let mut m = shared.lock();
            m.stopped = Some(result);
            shared.wake.notify_all();
            return;
        }
        let mut error = None;
        if let Some(c) = command {
            if let Err(e) = robot.send_velocities(now_s, c) {
                error = Some(e);
            }
        }
        let reading = robot.read_encoders(now_s);
        let frames = robot.poll_frames(now_s);
        let limits = configured.map(|c| robot.limits_within(c));
        let status = robot.link_status();
        {
            let mut m = shared.lock();
            match reading {
                Ok(Some(r)) => m.reading = Some(r),
                Ok(None) => {}
                Err(e) => error = error.or(Some(e)),
            }
            match frames {
                Ok(f) => {
                    m.frames.extend(f);
                    let excess = m.frames.len().saturating_sub(MAX_PENDING_FRAMES);
                    m.frames.drain(..excess);
                }
                Err(e) => error = error.or(Some(e)),
            }
            if limits.is_some() {
                m.limits = limits;
            }
            m.link_status = status;
            if error.is_some() {
                m.error = error;
            }
        }
        next += period;
        let now = Instant::now();
        if next < now {
            next = now; // fell behind: no burst of catch-up rounds
        }
        // Sleep until the next round, or until a stop is asked for.
        let m = shared.lock();
        if !m.stop {
            let _ = shared.wake.wait_timeout(m, next - now);
        }
    }
}

impl Robot for ThreadedRobot {
    fn read_encoders(&mut self, now_s: f64) -> Result<Option<EncoderReading>, RobotError> {
        self.take_error()?;
        let offset = self.offset_s(now_s);
        Ok(self.shared.lock().reading.map(|r| EncoderReading {
            t_s: r.t_s + offset,
            angles: r.angles,
        }))
    }

    fn send_velocities(&mut self, _now_s: f64, command: JointVelocities) -> Result<(), RobotError> {
        self.take_error()?;
        self.shared.lock().command = Some(command);
        Ok(())
    }

    fn poll_frames(&mut self, now_s: f64) -> Result<Vec<CameraFrame>, RobotError> {
        self.take_error()?;
        let offset = self.offset_s(now_s);
        let frames = std::mem::take(&mut self.shared.lock().frames);
        Ok(frames
            .into_iter()
            .map(|mut f| {
                f.capture_t_s += offset;
                f.arrival_t_s += offset;
                f
            })
            .collect())
    }

    /// Asks the thread to stop the robot and waits for its answer.
    fn stop(&mut self, _now_s: f64) -> Result<(), RobotError> {
        let mut m = self.shared.lock();
        m.stop = true;
        self.shared.wake.notify_all();
        while m.stopped.is_none() && self.thread.as_ref().is_some_and(|t| !t.is_finished()) {
            m = self
                .shared
                .wake
                .wait_timeout(m, Duration::from_millis(50))
                .map(|(g, _)| g)
                .unwrap_or_else(|p| p.into_inner().0);
        }
        let result = m.stopped.take().unwrap_or(Ok(()));
        drop(m);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        result
    }

    fn limits_within(&self, configured: JointLimits) -> JointLimits {
        let mut m = self.shared.lock();
        m.configured_limits = Some(configured);
        m.limits.unwrap_or(configured)
    }

    fn link_status(&self) -> String {
        self.shared.lock().link_status.clone()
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
    use crate::core::JointAngles;
    use crate::robot::Eye;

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
                image: None,
            }])
        }
        fn stop(&mut self, _: f64) -> Result<(), RobotError> {
            *self.stopped.lock().unwrap() = true;
            Ok(())
        }
    }

    #[test]
    fn calls_return_at_once_and_times_come_onto_the_callers_clock() {
        let sent = Arc::new(Mutex::new(Vec::new()));
        let stopped = Arc::new(Mutex::new(false));
        let slow = Slow {
            sent: sent.clone(),
            stopped: stopped.clone(),
        };
        let mut robot = ThreadedRobot::spawn(slow, Duration::from_millis(5)).unwrap();
        let caller_epoch = Instant::now() - Duration::from_secs(100);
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
        let r = reading.unwrap();
        // Taken 10 ms before the thread's now, at most a round or two ago.
        let age = now() - r.t_s;
        assert!((0.009..0.2).contains(&age), "reading age {age}");
        std::thread::sleep(Duration::from_millis(50));
        let frames = robot.poll_frames(now()).unwrap();
        assert!(!frames.is_empty());
        assert!(frames.iter().all(|f| (now() - f.capture_t_s) < 0.3));
        robot.stop(now()).unwrap();
        assert!(*stopped.lock().unwrap());
        assert!(sent.lock().unwrap().contains(&v));
    }
}
