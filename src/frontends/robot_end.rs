//! `gazexr robot`: the controller next to the robot, for long links. The
//! one control loop (DESIGN §6) at `control.period_s` of wall-clock time,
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
use crate::control::ControlLoop;
use crate::gaze::choice::GazeChoice;
use crate::gaze::link::{GazeLinkStats, PortGaze};
use crate::gaze::GazeSource;
use crate::robot::arbitration::{controller_may_start, Peers, Ports, Refusal, ViewerWatch};
use crate::robot::yarp::{name_server, YarpRobot, YarpRobotParams, YarpRole};
use crate::robot::{Robot, RobotError};
use crate::trace::{TraceSink, TraceWriteError};
use gazexr_yarp::controlboard::LinkState;

/// How often `gazexr robot` looks for a viewer that commands the eyes itself.
const BUSY_CHECK_EVERY_S: f64 = 1.0;

#[derive(Debug, Clone, Default)]
pub struct RobotEndOptions {
    pub exit_after_s: Option<f64>,
    /// A status line on stderr this often (`None`: quiet).
    pub status_every_s: Option<f64>,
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
    #[error("{0}")]
    Robot(#[from] RobotError),
    #[error("the YARP name server")]
    NameServer(#[source] gazexr_yarp::YarpError),
    #[error("gaze port")]
    GazePort(#[source] gazexr_yarp::YarpError),
    #[error(transparent)]
    Trace(#[from] TraceWriteError),
    #[error(transparent)]
    Busy(#[from] Refusal),
}

enum Source {
    Port(Box<PortGaze>),
    Scripted(Box<dyn GazeSource + Send>),
}

fn link_name(state: &LinkState) -> String {
    match state {
        LinkState::Up => "up".into(),
        LinkState::Down { reason, .. } => format!("down ({reason})"),
    }
}

/// Runs until `stop` or `exit_after_s`; the eyes are stopped at the end,
/// also after an error.
pub fn run(
    config: &Config,
    gaze: GazeChoice,
    opts: &RobotEndOptions,
    mut trace: Option<TraceSink>,
    stop: &StopFlag,
) -> Result<RobotEndSummary, RobotEndError> {
    let params = YarpRobotParams::for_role(config, YarpRole::Controller)?;
    let start = Instant::now();
    let ns = name_server(&params.name_server).map_err(RobotEndError::NameServer)?;
    let ports = Ports::from_config(config);
    controller_may_start(Peers::look(&ns, &ports), &ports)?;
    // A simulated operator sees what the eyes point at now: there are no
    // camera frames here.
    let mut source = match gaze.into_source(config) {
        Some(scripted) => Source::Scripted(scripted),
        None => {
            let port = PortGaze::open(
                &ns,
                &config.robot.gaze_port,
                params.listen_host,
                config.robot.gaze_stale_after_s,
                start,
            )
            .map_err(RobotEndError::GazePort)?;
            log::info!("taking the operator's gaze on {}", port.port_name());
            Source::Port(Box::new(port))
        }
    };
    let mut robot = YarpRobot::connect(&params)?;
    robot.use_clock(start);
    let mut lp = ControlLoop::new(config, robot);
    lp.frames_from_encoders = true;
    let mut ticker = Ticker::new(start, config.control.period_s);
    let mut summary = RobotEndSummary::default();
    let mut next_status_s = 0.0;
    let mut gave_way = false;
    let watch = ViewerWatch::spawn(ns, ports, Duration::from_secs_f64(BUSY_CHECK_EVERY_S));
    let mut result = Ok(());
    loop {
        ticker.wait();
        let t_s = ticker.now_s();
        if stop.is_requested() || opts.exit_after_s.is_some_and(|limit| t_s >= limit) {
            break;
        }
        // A viewer that started driving the eyes itself meanwhile (both
        // started at once): this controller gives way, leaving the modes to it.
        if let Some(refusal) = watch.give_way() {
            gave_way = true;
            result = Err(refusal.into());
            break;
        }
        let gaze_source: &mut dyn GazeSource = match &mut source {
            Source::Port(p) => p.as_mut(),
            Source::Scripted(s) => s.as_mut(),
        };
        let (mut record, out) = match lp.tick(t_s, gaze_source) {
            Ok(r) => r,
            Err(e) => {
                result = Err(e.into());
                break;
            }
        };
        summary.ticks += 1;
        let sent = lp.robot.last_command_sent();
        summary.commanded_ticks += u64::from(sent);
        let link = link_name(&lp.robot.link_state());
        let (freshness, age_s) = match &source {
            Source::Port(p) => (p.freshness.name(), p.age_s),
            Source::Scripted(_) => ("scripted", None),
        };
        record.extra = Some(json!({"robot": {
            "link": if lp.robot.link_state() == LinkState::Up { "up" } else { "down" },
            "sent": sent,
            "gaze": freshness,
            "gaze_age_s": age_s,
        }}));
        if let Some(sink) = trace.as_mut() {
            sink.write(&record);
            if sink.failed() {
                break;
            }
        }
        if let Some(every) = opts.status_every_s {
            if t_s >= next_status_s {
                next_status_s = t_s + every;
                let q = record.measured;
                let v = out.command;
                eprintln!(
                    "gazexr robot: {t_s:6.1} s  head {link}  gaze {freshness}{}  joints {:+.2} {:+.2} {:+.2} deg  command {:+.2} {:+.2} {:+.2} deg/s",
                    age_s.map_or(String::new(), |a| format!(" ({:.0} ms)", a * 1e3)),
                    q.tilt_deg, q.version_deg, q.vergence_deg,
                    v.tilt_deg_s, v.version_deg_s, v.vergence_deg_s,
                );
            }
        }
    }
    drop(watch);
    let stopped = if gave_way {
        lp.robot.give_way()
    } else {
        lp.robot.stop(ticker.now_s())
    };
    summary.duration_s = ticker.now_s();
    summary.skipped_ticks = ticker.skipped;
    summary.connections = lp.robot.connections();
    if let Source::Port(p) = &source {
        summary.gaze = Some(p.stats);
    }
    if let Some(sink) = trace {
        if let Err(e) = sink.finish() {
            result = result.and(Err(RobotEndError::Trace(e)));
        }
    }
    result?;
    stopped?;
    Ok(summary)
}
