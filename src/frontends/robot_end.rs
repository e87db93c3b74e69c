//! `gazexr robot`: the controller next to the robot, for long links. The
//! one control loop (docs/design.md §6) at `control.period_s` of wall-clock time,
//! with the robot's YARP head at one end (encoders read every tick; the
//! cameras only with `link.video` `h264`, coded for the viewer, DESIGN §11)
//! and, at the other, the operator's gaze
//! from the gaze port ([`crate::gaze::link`]) or a scripted source.
//!
//! Safety is the head link's ([`gazexr_yarp::controlboard::EyeLink`]): on a
//! lost link or stale encoders it stops commanding and reconnects with
//! back-off; stale gaze is no gaze; at the end the eyes get a zero velocity
//! and their previous control modes back.

use std::time::{Duration, Instant};

use serde_json::json;

use crate::config::Config;
use crate::control::realtime::StopFlag;
use crate::control::session::{ControlSession, SessionEnd, SessionSetup, SessionStatus};
use crate::control::Shown;
use crate::gaze::auth::GazeKey;
use crate::gaze::choice::GazeChoice;
use crate::gaze::link::{GazeLinkStats, PortGaze};
use crate::gaze::GazeSource;
use crate::lab::Lab;
use crate::robot::arbitration::{controller_may_start, Peers, Ports, Refusal, ViewerWatch};
use crate::robot::threaded::ThreadedRobot;
use crate::robot::yarp::{name_server, YarpRobot, YarpRobotParams, YarpRole};
use crate::robot::{Robot, RobotError};
use crate::trace::{TraceSink, TraceWriteError};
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
    #[error("the video link: {0}")]
    Video(String),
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
    let robot = ThreadedRobot::spawn(
        YarpRobot::connect(&params)?,
        Duration::from_secs_f64(config.control.period_s),
    )?;
    let mut lab = Lab::new(config, opts.view_state.clone());
    lab.can_home = robot.can_home();
    let live = lab.live();
    let lab = lab.shared();
    let _lab_port = crate::lab::port::open(config, &lab, "robot");
    let face = crate::face::FaceDriver::open(config, &ns, &params.local_prefix);
    // The long link's video (DESIGN §11): the cameras coded here.
    let video_out = match config.link.video {
        crate::config::VideoPath::H264 => Some(
            crate::video::VideoOut::open(config, params.listen_host, start)
                .map_err(|e| RobotEndError::Video(format!("{e:#}")))?,
        ),
        crate::config::VideoPath::Yarp => None,
    };
    let video = video_out.as_ref().map(crate::video::VideoOut::watch);
    let watch = ViewerWatch::spawn(ns, ports, Duration::from_secs_f64(BUSY_CHECK_EVERY_S));
    let session = ControlSession::start(
        config,
        SessionSetup {
            robot: Box::new(robot),
            gaze: source,
            shown: Shown::NewestEncoders,
            start,
            trace: trace.map(Ok),
            gaze_sender: None,
            lab: Some(live),
            link_in_trace: true,
            // A scripted operator says so where the gaze port says its
            // freshness (its own fields go over these).
            trace_extra: serde_json::Map::from_iter([(
                "robot".to_owned(),
                json!({"gaze": "scripted", "gaze_age_s": null}),
            )]),
            face,
            video_out,
        },
    )
    .map_err(|e| {
        RobotEndError::Robot(RobotError::Other(format!(
            "cannot start the control thread: {e}"
        )))
    })?;
    let ended = watch_session(&session, stop, opts, &watch, start, video.as_ref());
    drop(watch);
    let end = match ended {
        Ended::GaveWay(_) => session.give_way(),
        _ => session.stop(),
    };
    finish(end, ended)
}

/// The gaze port, or the scripted source: a simulated operator sees what
/// the eyes point at now (there are no camera frames here).
fn open_source(
    config: &Config,
    gaze: GazeChoice,
    ns: &NameServer,
    params: &YarpRobotParams,
    start: Instant,
) -> Result<Box<dyn GazeSource + Send>, RobotEndError> {
    if let Some(scripted) = gaze.into_source(config) {
        return Ok(scripted);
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
    Ok(Box::new(port))
}

/// Why the control loop ended.
enum Ended {
    /// Asked to, its time was up, or the trace could not be written (its
    /// error comes with the summary).
    Stopped,
    /// A viewer started commanding the eyes.
    GaveWay(Refusal),
    /// The loop failed (its error comes with the session's end).
    Failed,
}

/// How often the main thread looks at the session.
const WATCH_EVERY: Duration = Duration::from_millis(20);

/// Watches the running session until it must end; prints its status line.
fn watch_session(
    session: &ControlSession,
    stop: &StopFlag,
    opts: &RobotEndOptions,
    watch: &ViewerWatch,
    start: Instant,
    video: Option<&crate::video::VideoWatch>,
) -> Ended {
    let mut next_status_s = 0.0;
    loop {
        std::thread::sleep(WATCH_EVERY);
        let t_s = start.elapsed().as_secs_f64();
        if stop.is_requested() || opts.exit_after_s.is_some_and(|limit| t_s >= limit) {
            return Ended::Stopped;
        }
        // A viewer that started driving the eyes itself meanwhile (both
        // started at once): this controller gives way, leaving the modes to it.
        if let Some(refusal) = watch.give_way() {
            return Ended::GaveWay(refusal);
        }
        let status = session.status();
        if status.ended {
            return Ended::Failed;
        }
        if status.trace_failed {
            return Ended::Stopped;
        }
        if let Some(every) = opts.status_every_s.filter(|_| t_s >= next_status_s) {
            // Paused, the eyes hold: no command to show.
            if status.ticks > 0 && !status.paused {
                next_status_s = t_s + every;
                match video {
                    Some(v) => eprintln!("{}  {}", status_line(&status), v.status().line()),
                    None => eprintln!("{}", status_line(&status)),
                }
            }
        }
    }
}

/// `gazexr robot`'s status line.
fn status_line(status: &SessionStatus) -> String {
    let robot = status
        .gaze_state
        .as_ref()
        .and_then(|g| g.get("robot"))
        .cloned()
        .unwrap_or_default();
    let freshness = robot["gaze"].as_str().unwrap_or("none");
    let age_s = robot["gaze_age_s"].as_f64();
    let q = status.measured;
    let v = status.out.map(|o| o.command).unwrap_or_default();
    format!(
        "gazexr robot: {:6.1} s  {}  gaze {freshness}{}  joints {:+.2} {:+.2} {:+.2} deg  command {:+.2} {:+.2} {:+.2} deg/s",
        status.t_s,
        status.link,
        age_s.map_or(String::new(), |a| format!(" ({:.0} ms)", a * 1e3)),
        q.tilt_deg, q.version_deg, q.vergence_deg,
        v.tilt_deg_s, v.version_deg_s, v.vergence_deg_s,
    )
}

/// The robot stopped (or left to the viewer that took over), the trace
/// closed; the summary, or the first error.
fn finish(end: SessionEnd, ended: Ended) -> Result<RobotEndSummary, RobotEndError> {
    let status = &end.status;
    let summary = RobotEndSummary {
        duration_s: status.t_s,
        ticks: status.ticks,
        skipped_ticks: status.skipped_ticks,
        commanded_ticks: status.commanded_ticks,
        connections: status.link_report.connections,
        gaze: end.gaze,
    };
    // A failure of the loop is said, however the run ended (it may have
    // failed in the last moments before the time was up).
    let mut result: Result<(), RobotEndError> = match (ended, end.failed) {
        (_, Some(e)) => Err(e.into()),
        (Ended::Stopped, None) => Ok(()),
        (Ended::GaveWay(refusal), None) => Err(refusal.into()),
        (Ended::Failed, None) => Err(RobotError::Other("the control loop failed".into()).into()),
    };
    if let Some(Err(e)) = end.trace {
        result = result.and(Err(e.into()));
    }
    result?;
    end.stopped?;
    Ok(summary)
}
