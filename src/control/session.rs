//! The one control session that every live front end hosts the same way
//! (docs/design.md §6.3, §6.4): the control loop on a `control` thread of
//! its own, paced by a [`Ticker`] (a late tick is skipped, never run in a
//! burst), with the lab's tuning and requests, the gaze sent on to a
//! remote controller, the trace (written by a background writer) and the
//! hold-still rule, each written once here.
//!
//! A front end supplies a clock (the session's start), a gaze source (it
//! also gives the head), a robot and, if it has one, a display; it hands
//! over what the operator did through the gaze source it owns the other
//! end of, asks with [`Request`]s, and reads back a [`SessionStatus`]. No
//! tick, file write or network send runs on its thread.
//!
//! What the requests mean, for every front end:
//!
//! | request | meaning |
//! |---|---|
//! | `recentre` | the eyes back to straight ahead: at once where the robot can (the simulated head), else homed (`robot.home_deg`); the controller's dead zones start over |
//! | `home` | the real eyes to `robot.home_deg` in position mode; the controller's dead zones start over |
//! | `pause` | eyes and neck told to hold still, the encoders still read; a remote controller is told there is no gaze and no head |

use std::path::PathBuf;
use std::sync::mpsc::{Receiver, Sender};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Instant;

use gazexr_core::{JointAngles, NeckAngles, Stereo, TickOutput};
use gazexr_sync::error_chain;
use serde_json::{Map, Value};

use super::realtime::{StopFlag, Ticker};
use super::{ControlLoop, Shown};
use crate::config::Config;
use crate::frontends::viewer::RateMeter;
use crate::gaze::link::{unix_now_s, GazeLinkStats, GazeSender, HeadItem};
use crate::gaze::{GazeSource, ShownFrame};
use crate::lab::LiveLab;
use crate::robot::{LinkReport, Robot, RobotError};
use crate::trace::{TraceSink, TraceWriteError};

/// Lines a live trace holds before it drops new ones (about 40 s at 100 Hz).
pub const TRACE_QUEUE_LINES: usize = gazexr_sync::DEFAULT_LINE_CAPACITY;

/// How much each new tick period moves the control rate's mean.
const CONTROL_RATE_WEIGHT: f64 = 0.05;

/// What a session is made of.
pub struct SessionSetup {
    pub robot: Box<dyn Robot>,
    /// Where each tick's gaze and head come from.
    pub gaze: Box<dyn GazeSource + Send>,
    /// What the eyes see: camera frames, or (no cameras) the newest encoders.
    pub shown: Shown,
    /// The clock's zero: tick times are seconds since it.
    pub start: Instant,
    /// The trace, or why it could not be created (said on the status, and
    /// at the end).
    pub trace: Option<Result<TraceSink, TraceWriteError>>,
    /// With the controller elsewhere (`gazexr robot`): where each tick's
    /// gaze goes. The local controller then only feeds the HUD.
    pub gaze_sender: Option<GazeSender>,
    /// The lab's tuning, pause and requests, and where the report goes.
    pub lab: Option<Arc<LiveLab>>,
    /// Each trace line says whether the tick's command reached the robot
    /// (`extra.robot`; `gazexr robot`).
    pub link_in_trace: bool,
    /// Fields every trace line's `extra` starts from (the gaze source's own
    /// go over them).
    pub trace_extra: Map<String, Value>,
    /// The robot's eyelid, following the operator's (DESIGN §9), where
    /// this end drives the face.
    pub face: Option<crate::face::FaceDriver>,
    /// `gazexr robot`'s video link (DESIGN §11): each tick's new camera
    /// frames, with their angles and the gaze hit on their quads.
    pub video_out: Option<crate::video::VideoOut>,
}

/// What a front end asks of the session.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Request {
    Recentre,
    Home,
    /// Held still for a reason of the front end's own (the operator paused
    /// the preview, the headset's runtime went away), or no longer.
    Hold(bool),
    /// Start recording a trace into this file, or stop recording.
    ToggleTrace(PathBuf),
}

/// What the session did last, for the display: copied out whole.
#[derive(Debug, Clone, Default)]
pub struct SessionStatus {
    pub t_s: f64,
    pub shown: Stereo<Option<ShownFrame>>,
    /// The pixels of the shown frames, where the robot sends pixels.
    pub images: Stereo<Option<Arc<image::RgbaImage>>>,
    /// The gaze warp those pixels were coded with (the long link's video).
    pub warps: Stereo<Option<gazexr_core::fovea::WarpShaderParams>>,
    /// The newest encoder reading taken in (zero before the first).
    pub measured: JointAngles,
    /// The newest neck reading, from a robot with a neck.
    pub neck: Option<NeckAngles>,
    /// The newest neck the poser holds (zero without a neck).
    pub newest_neck: NeckAngles,
    /// The last tick's output (kept over a pause).
    pub out: Option<TickOutput>,
    pub release_remaining_s: Stereo<Option<f64>>,
    /// Ticks per second, smoothed.
    pub control_hz: f64,
    pub ticks: u64,
    /// Ticks held still (paused, or the front end stopped feeding the gaze).
    pub held_ticks: u64,
    /// Ticks skipped because the loop fell behind.
    pub skipped_ticks: u64,
    /// Ticks whose command reached the robot.
    pub commanded_ticks: u64,
    pub paused: bool,
    pub recording: Option<PathBuf>,
    /// The newest error, in words.
    pub error: Option<String>,
    /// The robot link in a few words.
    pub link: String,
    pub link_report: LinkReport,
    /// With the controller elsewhere: whether the gaze link is up.
    pub gaze_link_up: Option<bool>,
    /// The last tick's trace `extra` (the gaze link's freshness), for
    /// status lines.
    pub gaze_state: Option<Map<String, Value>>,
    /// The trace could not be written (it stopped; `error` says why).
    pub trace_failed: bool,
    /// The face the last tick drove (DESIGN §9), where this end drives one;
    /// and whether the lab paused it.
    pub face: Option<crate::face::FaceRecord>,
    pub face_paused: bool,
    /// The loop ended by itself (the robot failed; `error` says why).
    pub ended: bool,
}

/// How the session ended.
#[derive(Debug)]
pub struct SessionEnd {
    pub status: SessionStatus,
    pub gaze: Option<GazeLinkStats>,
    /// The robot's stop (or giving way) at the end.
    pub stopped: Result<(), RobotError>,
    /// The trace's lines, or why it could not be written.
    pub trace: Option<Result<u64, TraceWriteError>>,
    /// An error that ended the loop.
    pub failed: Option<RobotError>,
}

/// The running session: its thread, and the ends a front end holds.
pub struct ControlSession {
    status: Arc<Mutex<SessionStatus>>,
    requests: Sender<Request>,
    quit: StopFlag,
    give_way: Arc<std::sync::atomic::AtomicBool>,
    thread: Option<JoinHandle<SessionEnd>>,
}

fn lock(status: &Mutex<SessionStatus>) -> MutexGuard<'_, SessionStatus> {
    status.lock().unwrap_or_else(|p| p.into_inner())
}

impl ControlSession {
    /// Starts the session's `control` thread.
    pub fn start(config: &Config, setup: SessionSetup) -> std::io::Result<Self> {
        let status = Arc::new(Mutex::new(SessionStatus::default()));
        let (requests, inbox) = std::sync::mpsc::channel();
        let quit = StopFlag::new();
        let give_way = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let mut core = SessionCore::new(config, setup, inbox, status.clone());
        let (q, g) = (quit.clone(), give_way.clone());
        let thread = std::thread::Builder::new()
            .name("control".into())
            .spawn(move || core.run(&q, &g))?;
        Ok(Self {
            status,
            requests,
            quit,
            give_way,
            thread: Some(thread),
        })
    }

    /// What the session did last.
    pub fn status(&self) -> SessionStatus {
        lock(&self.status).clone()
    }

    pub fn request(&self, request: Request) {
        // A session that ended takes no requests; nothing is lost by that.
        let _ = self.requests.send(request);
    }

    /// Stops the loop, the robot (its modes back) and the trace.
    pub fn stop(mut self) -> SessionEnd {
        self.end()
    }

    /// Stops the loop and lets go of the robot, leaving its modes to the
    /// controller that took over.
    pub fn give_way(mut self) -> SessionEnd {
        self.give_way
            .store(true, std::sync::atomic::Ordering::SeqCst);
        self.end()
    }

    fn end(&mut self) -> SessionEnd {
        self.quit.request();
        let status = self.status();
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(end)) => end,
            _ => SessionEnd {
                status,
                gaze: None,
                stopped: Err(RobotError::Other("the control thread panicked".into())),
                trace: None,
                failed: None,
            },
        }
    }
}

impl Drop for ControlSession {
    // Also when the front end fails or panics: the robot is stopped.
    fn drop(&mut self) {
        if self.thread.is_some() {
            let _ = self.end();
        }
    }
}

/// The session's own state, on its thread.
struct SessionCore {
    lp: ControlLoop<Box<dyn Robot>>,
    gaze: Box<dyn GazeSource + Send>,
    ticker: Ticker,
    trace: Option<TraceSink>,
    trace_error: Option<TraceWriteError>,
    gaze_sender: Option<GazeSender>,
    lab: Option<Arc<LiveLab>>,
    lab_seen: u64,
    link_in_trace: bool,
    inbox: Receiver<Request>,
    held: bool,
    lab_paused: bool,
    status: Arc<Mutex<SessionStatus>>,
    last_out: Option<TickOutput>,
    tick_rate: RateMeter,
    ticks: u64,
    held_ticks: u64,
    commanded_ticks: u64,
    error: Option<String>,
    trace_extra: Map<String, Value>,
    /// The last tick's `extra`, also the status's gaze state.
    last_extra: Option<Map<String, Value>>,
    face: Option<crate::face::FaceDriver>,
    /// The lab paused the face (the eyes go on).
    face_paused: bool,
    last_face: Option<crate::face::FaceRecord>,
    video_out: Option<crate::video::VideoOut>,
}

impl SessionCore {
    fn new(
        config: &Config,
        setup: SessionSetup,
        inbox: Receiver<Request>,
        status: Arc<Mutex<SessionStatus>>,
    ) -> Self {
        let mut lp = ControlLoop::with_shown(config, setup.robot, setup.shown);
        lp.robot.use_clock(setup.start);
        let trace = setup
            .trace
            .map(|t| t.and_then(|t| t.in_background(TRACE_QUEUE_LINES)));
        let (trace, trace_error) = match trace {
            Some(Ok(t)) => (Some(t), None),
            Some(Err(e)) => (None, Some(e)),
            None => (None, None),
        };
        Self {
            lp,
            gaze: setup.gaze,
            ticker: Ticker::new(setup.start, config.control.period_s),
            error: trace_error.as_ref().map(|e| error_chain(e)),
            trace,
            trace_error,
            gaze_sender: setup.gaze_sender,
            lab: setup.lab,
            lab_seen: 0,
            link_in_trace: setup.link_in_trace,
            inbox,
            held: false,
            lab_paused: false,
            status,
            last_out: None,
            tick_rate: RateMeter::new(CONTROL_RATE_WEIGHT),
            ticks: 0,
            held_ticks: 0,
            commanded_ticks: 0,
            trace_extra: setup.trace_extra,
            last_extra: None,
            face: setup.face,
            face_paused: false,
            last_face: None,
            video_out: setup.video_out,
        }
    }

    fn run(&mut self, quit: &StopFlag, give_way: &std::sync::atomic::AtomicBool) -> SessionEnd {
        let mut failed = None;
        loop {
            self.ticker.wait();
            if quit.is_requested() {
                break;
            }
            let t_s = self.ticker.now_s();
            match self.step(t_s) {
                Ok(()) => {}
                Err(e) => {
                    self.error = Some(error_chain(&e));
                    failed = Some(e);
                }
            }
            if self.trace.as_ref().is_some_and(TraceSink::failed) {
                // The loop goes on without it; the error stays for the end.
                if let Some(Err(e)) = self.trace.take().map(TraceSink::finish) {
                    if failed.is_none() {
                        self.error = Some(error_chain(&e));
                    }
                    self.trace_error = Some(e);
                }
            }
            self.publish(t_s, failed.is_some());
            if failed.is_some() {
                // The front end sees `ended` and stops the session.
                while !quit.is_requested() {
                    std::thread::sleep(std::time::Duration::from_millis(10));
                }
                break;
            }
        }
        self.finish(give_way.load(std::sync::atomic::Ordering::SeqCst), failed)
    }

    /// The requests and the lab's changes, then one tick (or, held, a stop).
    fn step(&mut self, t_s: f64) -> Result<(), RobotError> {
        let mut recentre = false;
        let mut home = false;
        while let Ok(request) = self.inbox.try_recv() {
            match request {
                Request::Recentre => recentre = true,
                Request::Home => home = true,
                Request::Hold(held) => self.held = held,
                Request::ToggleTrace(path) => self.toggle_trace(&path),
            }
        }
        let mut lab_paused = false;
        if let Some(lab) = &self.lab {
            let requests = lab.take_requests();
            recentre |= requests.recentre;
            home |= requests.home;
            let view = lab.view();
            lab_paused = view.paused;
            self.face_paused = view.face_paused;
            if let Some(t) = view.tuning.filter(|t| t.generation != self.lab_seen) {
                t.apply_to(&mut self.lp.controller);
                self.lab_seen = t.generation;
            }
        }
        let lp = &mut self.lp;
        if recentre {
            if lp.robot.recentre() || lp.robot.home() {
                lp.controller.reset();
            } else {
                log::warn!(
                    "re-centring needs the simulated head or robot.home_deg; the eyes move by gaze only"
                );
            }
        }
        if home {
            if lp.robot.home() {
                lp.controller.reset();
            } else {
                log::warn!("homing needs a real head and robot.home_deg");
            }
        }
        self.lab_paused = lab_paused;
        if self.held || lab_paused || self.gaze.hold_now(t_s) {
            return self.hold(t_s);
        }
        self.tick(t_s)
    }

    /// Eyes and neck told to stay still, the encoders still read, and a
    /// remote controller told there is no gaze and no head.
    fn hold(&mut self, t_s: f64) -> Result<(), RobotError> {
        self.held_ticks += 1;
        if let Some(sender) = &self.gaze_sender {
            sender.send_with_head(&Stereo::new(None, None), HeadItem::Unknown, unix_now_s());
        }
        // Held, the operator's face is not followed: after the timeout the eyelid opens.
        if let Some(face) = &mut self.face {
            let record = face.tick(t_s, None);
            self.lp.drive_eyelid(t_s, &record);
            self.last_face = Some(record);
        }
        self.lp.receive(t_s)?;
        self.lp.robot.hold_still(t_s)
    }

    /// One control tick: its gaze sent on, its record traced.
    fn tick(&mut self, t_s: f64) -> Result<(), RobotError> {
        let (mut record, out) = self.lp.tick(t_s, self.gaze.as_mut())?;
        self.last_out = Some(out);
        self.offer_video(&out);
        self.ticks += 1;
        let link = self.lp.robot.link_report();
        self.commanded_ticks += u64::from(link.command_reached);
        if let Some(sender) = &self.gaze_sender {
            // The head the rays were taken with (DESIGN §8); unknown
            // while the head is not located now.
            let head = record.head.and(record.head_at_sample.or(record.head));
            // The face goes with the gaze; `gazexr robot` drives it (DESIGN §9).
            let face =
                self.gaze
                    .face(t_s)
                    .filter(|f| f.valid)
                    .map(|f| crate::gaze::link::FaceItem {
                        age_s: (t_s - f.sampled_s).max(0.0),
                        signals: f.signals,
                    });
            sender.send_tick(
                &record.gaze_sample(),
                HeadItem::from_pose(head.map(|h| h.rotation())),
                face,
                unix_now_s(),
            );
        }
        let sample = self.gaze.face(t_s);
        self.lp.tick_face(
            t_s,
            self.face.as_mut(),
            sample,
            self.face_paused,
            &mut record,
        );
        if record.face.is_some() {
            self.last_face = record.face.clone();
        }
        let mut extra = self.trace_extra.clone();
        if self.link_in_trace {
            let robot = serde_json::json!({
                "link": if link.up { "up" } else { "down" },
                "sent": link.command_reached,
            });
            merge(&mut extra, Map::from_iter([("robot".to_owned(), robot)]));
        }
        if let Some(more) = self.gaze.trace_extra() {
            merge(&mut extra, more);
        }
        if !extra.is_empty() {
            record.extra = Some(Value::Object(extra.clone()));
        }
        self.last_extra = Some(extra);
        if let Some(trace) = &mut self.trace {
            trace.write(&record);
        }
        Ok(())
    }

    /// Each new capture to the video link, with the angles it is posed at
    /// and where the gaze hits its quad now (the fovea of its coding).
    fn offer_video(&mut self, out: &TickOutput) {
        let Some(video) = &mut self.video_out else {
            return;
        };
        let shown = self.lp.poser.shown();
        let has_neck = self.lp.robot.has_neck();
        for eye in gazexr_core::Eye::BOTH {
            if let (Some(frame), Some(s)) = (self.lp.poser.frame(eye), shown[eye]) {
                let neck = has_neck.then_some(s.neck_content);
                video.offer(frame, s.content, neck, out.hit_px[eye]);
            }
        }
    }

    fn toggle_trace(&mut self, path: &std::path::Path) {
        match self.trace.take() {
            Some(t) => {
                if let Err(e) = t.finish() {
                    self.error = Some(error_chain(&e));
                }
            }
            None => {
                match TraceSink::create(path).and_then(|t| t.in_background(TRACE_QUEUE_LINES)) {
                    Ok(t) => self.trace = Some(t),
                    Err(e) => self.error = Some(error_chain(&e)),
                }
            }
        }
    }

    /// Leaves what the tick did for the display and the lab.
    fn publish(&mut self, t_s: f64, ended: bool) {
        self.tick_rate.tick(t_s);
        let lp = &mut self.lp;
        let shown = lp.poser.shown();
        let has_frame = Stereo::from_fn(|eye| lp.poser.frame(eye).is_some());
        if let Some(lab) = &self.lab {
            let out = self.last_out.as_ref();
            let face = self.last_face.clone();
            lab.report(|r| {
                r.eye_active = has_frame;
                r.face = face;
                if let Some(out) = out {
                    r.deadzone = out.deadzone.map(|_, d| Some(*d));
                    r.hit_px = out.hit_px;
                }
            });
        }
        let gaze_link_up = self.gaze_sender.as_ref().map(GazeSender::is_connected);
        let link = match gaze_link_up {
            None => lp.robot.link_status(),
            Some(up) => format!(
                "{}; controller remote, gaze link {}",
                lp.robot.link_status(),
                if up { "up" } else { "down" }
            ),
        };
        let status = SessionStatus {
            t_s,
            shown,
            images: Stereo::from_fn(|eye| lp.poser.frame(eye).and_then(|f| f.image.clone())),
            warps: Stereo::from_fn(|eye| lp.poser.frame(eye).and_then(|f| f.warp)),
            measured: lp
                .poser
                .history()
                .newest()
                .map_or(JointAngles::default(), |(_, a)| a),
            neck: lp.neck.measured,
            newest_neck: lp.poser.newest_neck(),
            out: self.last_out,
            release_remaining_s: Stereo::from_fn(|e| {
                lp.controller.deadzone(e).release_remaining_s(t_s)
            }),
            control_hz: self.tick_rate.hz(),
            ticks: self.ticks,
            held_ticks: self.held_ticks,
            skipped_ticks: self.ticker.skipped,
            commanded_ticks: self.commanded_ticks,
            paused: self.held || self.lab_paused,
            recording: self.trace.as_ref().map(|t| PathBuf::from(t.name())),
            error: self.error.clone(),
            link,
            link_report: lp.robot.link_report(),
            gaze_link_up,
            gaze_state: self.last_extra.clone(),
            trace_failed: self.trace_error.is_some(),
            face: self.last_face.clone(),
            face_paused: self.face_paused,
            ended,
        };
        *lock(&self.status) = status;
    }

    fn finish(&mut self, give_way: bool, failed: Option<RobotError>) -> SessionEnd {
        let now_s = self.ticker.now_s();
        // The face's threads open the eyelid meanwhile; the robot's stop
        // does not wait for them, and they are waited for after it.
        let face = self.face.take();
        if let Some(face) = &face {
            face.close();
        }
        let stopped = if give_way {
            self.lp.robot.give_way(now_s)
        } else {
            self.lp.robot.stop(now_s)
        };
        if let Some(face) = face {
            face.finish();
        }
        let trace = match (self.trace.take(), self.trace_error.take()) {
            (Some(t), _) => Some(t.finish()),
            (None, Some(e)) => Some(Err(e)),
            (None, None) => None,
        };
        let mut status = lock(&self.status).clone();
        status.link_report = self.lp.robot.link_report();
        status.t_s = now_s;
        SessionEnd {
            status,
            gaze: self.gaze.link_stats(),
            stopped,
            trace,
            failed,
        }
    }
}

/// `more`'s fields into `into`; objects under the same key are merged.
fn merge(into: &mut Map<String, Value>, more: Map<String, Value>) {
    for (k, v) in more {
        match (into.get_mut(&k), v) {
            (Some(Value::Object(a)), Value::Object(b)) => merge(a, b),
            (_, v) => {
                into.insert(k, v);
            }
        }
    }
}
