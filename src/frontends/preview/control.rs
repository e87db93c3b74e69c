//! The preview's control thread: the shared control loop on the robot (the
//! simulated head, or the real one over YARP) at `control.period_s` of
//! wall-clock time, fed with the mouse gaze that the display thread leaves
//! in [`Shared`], and what it did left there for the HUD. Writes the trace
//! when recording. With the controller elsewhere (`gazexr robot`), each
//! tick's gaze also goes to it over the gaze link; the local controller
//! then only feeds the HUD (its commands go nowhere: the robot link only
//! watches).
//!
//! It knows no window and no GPU.

use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;

use gazexr_sync::error_chain;

use crate::config::Config;
use crate::control::realtime::Ticker;
use crate::control::ControlLoop;
use crate::frontends::viewer::RateMeter;
use crate::gaze::link::{unix_now_s, GazeSender};
use crate::gaze::{GazeSource, ShownFrame};
use crate::robot::Robot;
use crate::trace::TraceSink;
use gazexr_core::{GazeSample, HeadAngles, JointAngles, NeckAngles, Ray, Stereo, TickOutput};

/// What the display thread asks of the control thread.
#[derive(Debug, Clone, Default)]
pub struct Input {
    /// The mouse gaze now; `None`: no samples (pointer away, or a blink).
    pub gaze: Option<Stereo<Ray>>,
    pub paused: bool,
    /// The simulated operator head, relative to the reference (DESIGN §8).
    pub head: HeadAngles,
    /// Set to re-centre the eyes; the control thread clears it.
    pub recentre: bool,
    /// Set to start or stop recording; the control thread clears it.
    pub toggle_trace: bool,
    pub quit: bool,
    /// Paused over the RPC port (either pause holds the eyes).
    pub lab_paused: bool,
    /// Set to home the real eyes (RPC `home`); the control thread clears it.
    pub home: bool,
    /// The values tuned over the RPC port, newest generation.
    pub tuned: Option<crate::lab::Tuning>,
}

/// What the control thread did last, for the HUD.
#[derive(Debug, Clone, Default)]
pub struct Status {
    pub t_s: f64,
    pub shown: Stereo<Option<ShownFrame>>,
    pub measured: JointAngles,
    /// The newest neck reading, from a robot with a neck.
    pub neck: Option<NeckAngles>,
    pub out: Option<TickOutput>,
    pub release_remaining_s: Stereo<Option<f64>>,
    /// Ticks per second, smoothed.
    pub control_hz: f64,
    pub recording: Option<PathBuf>,
    pub ticks: u64,
    pub error: Option<String>,
    /// The pixels of the shown frames, where the robot sends pixels.
    pub images: Stereo<Option<Arc<image::RgbaImage>>>,
    /// The robot link (and gaze link) in a few words.
    pub link: String,
}

#[derive(Debug, Default)]
pub struct Shared {
    pub input: Input,
    pub status: Status,
}

/// Locks `shared` even if the other thread panicked while holding it.
pub fn lock(shared: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    shared.lock().unwrap_or_else(|p| p.into_inner())
}

/// The mouse as a gaze source, and the arrow keys as the head: the same
/// rays and head for every tick until changed.
struct MouseGaze(Option<Stereo<Ray>>, HeadAngles);

impl GazeSource for MouseGaze {
    fn sample(&mut self, _t_s: f64, _shown: &Stereo<Option<ShownFrame>>) -> GazeSample {
        match &self.0 {
            Some(rays) => rays.map(|_, r| Some(*r)),
            None => Stereo::new(None, None),
        }
    }

    fn head_relative(&mut self, _t_s: f64) -> Option<glam::DQuat> {
        Some(self.1.rotation())
    }
}

/// A fresh trace file name in the working folder.
fn new_trace_path() -> PathBuf {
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
}

/// How much each new tick period moves the control rate's mean.
const CONTROL_RATE_WEIGHT: f64 = 0.05;

/// Runs the loop until `input.quit`; then stops the robot and closes the
/// trace. `start` is the clock's zero (shared with the display thread).
pub fn run(
    config: Config,
    shared: Arc<Mutex<Shared>>,
    start: Instant,
    trace: Option<PathBuf>,
    end: RobotEnd,
) {
    let mut thread = ControlThread::new(&config, start, trace, end);
    let mut ticker = Ticker::new(start, config.control.period_s);
    loop {
        let t_s = ticker.now_s();
        let input = take_input(&shared);
        if input.quit {
            if let Err(e) = thread.lp.robot.stop(t_s) {
                log::warn!("stopping the robot: {e}");
            }
            break;
        }
        let out = thread.step(t_s, &input);
        thread.publish(&shared, t_s, out);
        ticker.wait();
    }
    if let Some(Err(e)) = thread.recorder.map(TraceSink::finish) {
        lock(&shared).status.error = Some(error_chain(&e));
    }
}

/// The display thread's input, its one-shot requests cleared.
fn take_input(shared: &Mutex<Shared>) -> Input {
    let mut s = lock(shared);
    let input = s.input.clone();
    s.input.recentre = false;
    s.input.toggle_trace = false;
    s.input.home = false;
    input
}

/// What the control thread owns.
struct ControlThread {
    lp: ControlLoop<Box<dyn Robot>>,
    gaze_sender: Option<GazeSender>,
    recorder: Option<TraceSink>,
    /// The newest error, for the status line.
    error: Option<String>,
    gaze: MouseGaze,
    tick_rate: RateMeter,
    /// The lab's generation the controller was last tuned to.
    tuned_generation: u64,
}

impl ControlThread {
    /// The loop on `end`'s robot, recording into `trace` from the start.
    fn new(config: &Config, start: Instant, trace: Option<PathBuf>, end: RobotEnd) -> Self {
        let RobotEnd { robot, gaze_sender } = end;
        let mut lp = ControlLoop::new(config, robot);
        lp.robot.use_clock(start);
        let mut thread = Self {
            lp,
            gaze_sender,
            recorder: None,
            error: None,
            gaze: MouseGaze(None, HeadAngles::default()),
            tick_rate: RateMeter::new(CONTROL_RATE_WEIGHT),
            tuned_generation: 0,
        };
        if let Some(path) = trace {
            thread.start_recording(&path);
        }
        thread
    }

    fn start_recording(&mut self, path: &std::path::Path) {
        match TraceSink::create(path) {
            Ok(r) => self.recorder = Some(r),
            Err(e) => self.error = Some(error_chain(&e)),
        }
    }

    /// One tick at `t_s` as `input` asks: re-centre, start or stop the
    /// trace, then the control tick (or, paused, a stop). The tick's output.
    fn step(&mut self, t_s: f64, input: &Input) -> Option<TickOutput> {
        let lp = &mut self.lp;
        if let Some(t) = input
            .tuned
            .filter(|t| t.generation != self.tuned_generation)
        {
            t.apply_to(&mut lp.controller);
            self.tuned_generation = t.generation;
        }
        if input.recentre {
            if lp.robot.recentre() || lp.robot.home() {
                lp.controller.reset();
            } else {
                log::warn!(
                    "re-centring needs the simulated head or robot.home_deg; the eyes move by gaze only"
                );
            }
        }
        if input.home && lp.robot.home() {
            lp.controller.reset();
        }
        if input.toggle_trace {
            match self.recorder.take() {
                Some(r) => {
                    if let Err(e) = r.finish() {
                        self.error = Some(error_chain(&e));
                    }
                }
                None => self.start_recording(&new_trace_path()),
            }
        }
        self.gaze.0 = input.gaze;
        self.gaze.1 = input.head;
        let result = if input.paused || input.lab_paused {
            self.hold(t_s).map(|()| None)
        } else {
            self.tick(t_s).map(Some)
        };
        self.tick_rate.tick(t_s);
        result.unwrap_or_else(|e| {
            self.error = Some(e.to_string());
            None
        })
    }

    /// Paused: no gaze to a remote controller, the eyes still.
    fn hold(&mut self, t_s: f64) -> Result<(), crate::robot::RobotError> {
        if let Some(sender) = self.gaze_sender.as_mut() {
            // No gaze and no head: the remote controller holds eyes and neck.
            sender.send_with_head(
                &Stereo::new(None, None),
                crate::gaze::link::HeadItem::Unknown,
                unix_now_s(),
            );
        }
        self.lp.receive(t_s)?;
        self.lp.robot.hold_still(t_s)
    }

    /// A control tick on the mouse gaze; its gaze sent on, its record traced.
    fn tick(&mut self, t_s: f64) -> Result<TickOutput, crate::robot::RobotError> {
        let (record, out) = self.lp.tick(t_s, &mut self.gaze)?;
        if let Some(sender) = self.gaze_sender.as_mut() {
            sender.send_with_head(
                &record.gaze_sample(),
                crate::gaze::link::HeadItem::from_pose(record.head.map(|h| h.rotation())),
                unix_now_s(),
            );
        }
        if let Some(r) = self.recorder.as_mut() {
            r.write(&record);
            if r.failed() {
                if let Some(Err(e)) = self.recorder.take().map(TraceSink::finish) {
                    self.error = Some(error_chain(&e));
                }
            }
        }
        Ok(out)
    }

    /// Leaves what the tick did in `shared` for the HUD.
    fn publish(&mut self, shared: &Mutex<Shared>, t_s: f64, out: Option<TickOutput>) {
        let shown = self.lp.poser.shown();
        let lp = &self.lp;
        let link = match &self.gaze_sender {
            None => lp.robot.link_status(),
            Some(g) => format!(
                "{}; controller remote, gaze link {}",
                lp.robot.link_status(),
                if g.is_connected() { "up" } else { "down" }
            ),
        };
        let mut s = lock(shared);
        let st = &mut s.status;
        st.t_s = t_s;
        st.shown = shown;
        if let Some((_, angles)) = lp.poser.history().newest() {
            st.measured = angles;
        }
        st.neck = lp.neck.measured;
        if out.is_some() {
            st.out = out;
        }
        st.release_remaining_s =
            Stereo::from_fn(|e| lp.controller.deadzone(e).release_remaining_s(t_s));
        st.control_hz = self.tick_rate.hz();
        st.recording = self.recorder.as_ref().map(|r| PathBuf::from(r.name()));
        st.ticks += 1;
        st.images = Stereo::from_fn(|eye| lp.poser.frame(eye).and_then(|f| f.image.clone()));
        st.link = link;
        if self.error.is_some() {
            st.error = self.error.clone();
        }
    }
}
