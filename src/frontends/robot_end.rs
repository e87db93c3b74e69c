//! `gazexr robot`: the controller next to the robot, for long links. The
//! one control loop (docs/design.md §6) at `control.period_s` of wall-clock time,
//! with the robot's YARP head at one end (encoders read every tick, no
//! cameras: the viewer shows those) and, at the other, the operator's gaze
//! from the gaze port ([`crate::gaze::link`]) or a scripted source.
//!
//! Safety is the head link's ([`gazexr_yarp::controlboard::EyeLink`]): on a
//! lost link or stale encoders it stops commanding and reconnects with
//! back-off; stale gaze is no gaze; at the end the eyes get a zero velocity
//! and their previous control modes back.

use std::time::{Duration, Instant};

use serde_json::json;

use crate::config::Config;
use crate::control::realtime::{StopFlag, Ticker};
use crate::control::{ControlLoop, Shown};
use crate::gaze::auth::GazeKey;
use crate::gaze::choice::GazeChoice;
use crate::gaze::link::{GazeLinkStats, PortGaze};
use crate::gaze::GazeSource;
use crate::lab::{Lab, SharedLab};
use crate::robot::arbitration::{controller_may_start, Peers, Ports, Refusal, ViewerWatch};
use crate::robot::threaded::ThreadedRobot;
use crate::robot::yarp::{name_server, YarpRobot, YarpRobotParams, YarpRole};
use crate::robot::{Robot, RobotError};
use crate::trace::{TraceSink, TraceWriteError};
use gazexr_core::Stereo;
use gazexr_yarp::name::NameServer;

/// How often `gazexr robot` looks for a viewer that commands the eyes itself.
const BUSY_CHECK_EVERY_S: f64 = 1.0;

#[derive(Debug, Clone, Default)]
pub struct RobotEndOptions {
    pub exit_after_s: Option<f64>,
    /// A status line on stderr this often (`None`: quiet).
    pub status_every_s: Option<f64>,
    /// Where the view's values tuned over RPC are kept (`--view-state`).
    pub view_state: Option<std::path::PathBuf>,
}

/// How a run went.
#[derive(Debug, Clone, Default)]
pub struct RobotEndSummary {
    pub duration_s: f64,
    pub ticks: u64,
    /// Ticks skipped because the loop fell behind.
    pub skipped_ticks: u64,
    /// Ticks whose command reached the robot.
    pub commanded_ticks: u64,
    /// Times the head's link came up.
    pub connections: u32,
    pub gaze: Option<GazeLinkStats>,
}

#[derive(Debug, thiserror::Error)]
pub enum RobotEndError {
    #[error(transparent)]
    Robot(#[from] RobotError),
    #[error("finding the YARP name server")]
    NameServer(#[source] gazexr_yarp::YarpError),
    #[error("gaze port")]
    GazePort(#[source] gazexr_yarp::YarpError),
    #[error(transparent)]
    Trace(#[from] TraceWriteError),
    #[error(transparent)]
    Busy(#[from] Refusal),
    #[error(transparent)]
    Key(#[from] crate::gaze::auth::KeyError),
}

enum Source {
    Port(Box<PortGaze>),
    Scripted(Box<dyn GazeSource + Send>),
}

/// Runs until `stop` or `exit_after_s`; the eyes are stopped at the end,
/// also after an error.
pub fn run(
    config: &Config,
    gaze: GazeChoice,
    opts: &RobotEndOptions,
    trace: Option<TraceSink>,
    stop: &StopFlag,
) -> Result<RobotEndSummary, RobotEndError> {
    let params = YarpRobotParams::for_role(config, YarpRole::Controller)?;
    let start = Instant::now();
    let ns = name_server(&params.name_server).map_err(RobotEndError::NameServer)?;
    // One exchange first: a name server that does not answer ends the start
    // within its deadline, before the peers' checks would each wait for it.
    ns.check().map_err(RobotEndError::NameServer)?;
    let ports = Ports::from_config(config);
    controller_may_start(Peers::look(&ns, &ports), &ports)?;
    let source = open_source(config, gaze, &ns, &params, start)?;
    // On a thread of its own, as in the viewers: a reconnection to a head
    // that hangs must not hold up the ticks, the gaze port or Ctrl-C.
    let mut robot = ThreadedRobot::spawn(
        YarpRobot::connect(&params)?,
        Duration::from_secs_f64(config.control.period_s),
    )?;
    robot.use_clock(start);
    let lp = ControlLoop::with_shown(config, robot, Shown::NewestEncoders);
    let mut lab = Lab::new(config, opts.view_state.clone());
    lab.can_home = lp.robot.can_home();
    let lab = lab.shared();
    let _lab_port = crate::lab::port::open(config, &lab, "robot");
    let watch = ViewerWatch::spawn(ns, ports, Duration::from_secs_f64(BUSY_CHECK_EVERY_S));
    let mut end = RobotSide {
        lp,
        source,
        trace,
        ticker: Ticker::new(start, config.control.period_s),
        summary: RobotEndSummary::default(),
        next_status_s: 0.0,
        lab,
        lab_seen: 0,
        last_out: None,
    };
    let ended = end.run_until(stop, opts, &watch);
    drop(watch);
    end.finish(ended)
}

/// The gaze port, or the scripted source: a simulated operator sees what
/// the eyes point at now (there are no camera frames here).
fn open_source(
    config: &Config,
    gaze: GazeChoice,
    ns: &NameServer,
    params: &YarpRobotParams,
    start: Instant,
) -> Result<Source, RobotEndError> {
    if let Some(scripted) = gaze.into_source(config) {
        return Ok(Source::Scripted(scripted));
    }
    let key = GazeKey::load_optional(config.robot.gaze_key_file.as_deref())?;
    let authenticated = key.is_some();
    let port = PortGaze::open(
        ns,
        &config.robot.gaze_port,
        params.listen_host,
        config.robot.gaze_stale_after_s,
        start,
    )
    .map_err(RobotEndError::GazePort)?
    .with_combined(config.gaze.legacy_split(config))
    .with_key(
        key,
        gazexr_sync::state_file("gaze-counters", &[&config.robot.gaze_port], "txt"),
    );
    log::info!(
        "taking the operator's gaze on {}{}",
        port.port_name(),
        if authenticated {
            ", tagged messages only"
        } else {
            ""
        }
    );
    Ok(Source::Port(Box::new(port)))
}

/// Why the control loop ended.
enum Ended {
    /// Asked to, its time was up, or the trace could not be written (its
    /// error comes with the summary).
    Stopped,
    /// A viewer started commanding the eyes.
    GaveWay(Refusal),
    Failed(RobotEndError),
}

/// `gazexr robot` while it runs.
struct RobotSide {
    lp: ControlLoop<ThreadedRobot>,
    source: Source,
    trace: Option<TraceSink>,
    ticker: Ticker,
    summary: RobotEndSummary,
    next_status_s: f64,
    /// What the RPC port tunes, and the generation last taken in.
    lab: SharedLab,
    lab_seen: u64,
    last_out: Option<gazexr_core::TickOutput>,
}

impl RobotSide {
    fn run_until(&mut self, stop: &StopFlag, opts: &RobotEndOptions, watch: &ViewerWatch) -> Ended {
        loop {
            self.ticker.wait();
            let t_s = self.ticker.now_s();
            if stop.is_requested() || opts.exit_after_s.is_some_and(|limit| t_s >= limit) {
                return Ended::Stopped;
            }
            // A viewer that started driving the eyes itself meanwhile (both
            // started at once): this controller gives way, leaving the modes to it.
            if let Some(refusal) = watch.give_way() {
                return Ended::GaveWay(refusal);
            }
            if let Err(e) = self.step(t_s, opts.status_every_s) {
                return Ended::Failed(e);
            }
            if self.trace.as_ref().is_some_and(TraceSink::failed) {
                return Ended::Stopped;
            }
        }
    }

    /// Takes in what the lab changed over RPC (the controller's rig, gain
    /// and dead zone; home) and reports the last tick; whether it is paused.
    fn sync_lab(&mut self) -> bool {
        let mut lab = crate::lab::lock(&self.lab);
        lab.report_frame(Stereo::new(false, false), self.last_out.as_ref());
        if let Some(t) = lab.tuning_since(self.lab_seen) {
            t.apply_to(&mut self.lp.controller);
            self.lab_seen = t.generation;
        }
        let home = std::mem::take(&mut lab.home) | std::mem::take(&mut lab.recentre);
        if home && self.lp.robot.home() {
            self.lp.controller.reset();
        }
        lab.paused
    }

    /// Paused over RPC: the eyes and neck still, the encoders still read.
    fn hold(&mut self, t_s: f64) -> Result<(), RobotEndError> {
        self.lp.receive(t_s)?;
        Ok(self.lp.robot.hold_still(t_s)?)
    }

    /// One control tick, its trace line and, when due, its status line.
    fn step(&mut self, t_s: f64, status_every_s: Option<f64>) -> Result<(), RobotEndError> {
        if self.sync_lab() {
            return self.hold(t_s);
        }
        let gaze_source: &mut dyn GazeSource = match &mut self.source {
            Source::Port(p) => p.as_mut(),
            Source::Scripted(s) => s.as_mut(),
        };
        let (mut record, out) = self.lp.tick(t_s, gaze_source)?;
        self.last_out = Some(out);
        self.summary.ticks += 1;
        let link = self.lp.robot.link_report();
        let sent = link.command_reached;
        self.summary.commanded_ticks += u64::from(sent);
        let (freshness, age_s) = match &self.source {
            Source::Port(p) => (p.freshness.name(), p.age_s),
            Source::Scripted(_) => ("scripted", None),
        };
        record.extra = Some(json!({"robot": {
            "link": if link.up { "up" } else { "down" },
            "sent": sent,
            "gaze": freshness,
            "gaze_age_s": age_s,
        }}));
        if let Some(sink) = self.trace.as_mut() {
            sink.write(&record);
        }
        let Some(every) = status_every_s else {
            return Ok(());
        };
        if t_s >= self.next_status_s {
            self.next_status_s = t_s + every;
            let (q, v) = (record.measured, out.command);
            eprintln!(
                "gazexr robot: {t_s:6.1} s  {}  gaze {freshness}{}  joints {:+.2} {:+.2} {:+.2} deg  command {:+.2} {:+.2} {:+.2} deg/s",
                self.lp.robot.link_status(),
                age_s.map_or(String::new(), |a| format!(" ({:.0} ms)", a * 1e3)),
                q.tilt_deg, q.version_deg, q.vergence_deg,
                v.tilt_deg_s, v.version_deg_s, v.vergence_deg_s,
            );
        }
        Ok(())
    }

    /// Stops the eyes (or leaves them to the viewer that took over), closes
    /// the trace and sums up.
    fn finish(mut self, ended: Ended) -> Result<RobotEndSummary, RobotEndError> {
        let stopped = match ended {
            Ended::GaveWay(_) => self.lp.robot.give_way(self.ticker.now_s()),
            _ => self.lp.robot.stop(self.ticker.now_s()),
        };
        let mut summary = self.summary;
        summary.duration_s = self.ticker.now_s();
        summary.skipped_ticks = self.ticker.skipped;
        summary.connections = self.lp.robot.link_report().connections;
        if let Source::Port(p) = &self.source {
            summary.gaze = Some(p.stats);
        }
        let mut result = match ended {
            Ended::Stopped => Ok(()),
            Ended::GaveWay(refusal) => Err(refusal.into()),
            Ended::Failed(e) => Err(e),
        };
        if let Some(Err(e)) = self.trace.take().map(TraceSink::finish) {
            result = result.and(Err(e.into()));
        }
        result?;
        stopped?;
        Ok(summary)
    }
}
