//! The subcommands' edges: argument parsing, files, messages.

pub mod bench;
pub mod config;
pub mod headset;
pub mod preview;
pub mod replay;
pub mod robot;
pub mod sim;
pub mod snapshot;

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use gazexr::config::{Config, ConfigError};
use gazexr::gaze::scenario::ScenarioError;
use gazexr::trace::{TraceError, TraceSink};

/// 2 for bad input a user can fix, 1 otherwise.
pub fn exit_code(error: &anyhow::Error) -> i32 {
    let bad_input = error
        .chain()
        .any(|e| e.is::<ConfigError>() || e.is::<TraceError>() || e.is::<ScenarioError>());
    if bad_input {
        2
    } else {
        1
    }
}

pub fn load_config(path: Option<&Path>) -> anyhow::Result<Config> {
    let config = Config::load(path).with_context(|| match path {
        Some(p) => format!("bad config {}", p.display()),
        None => "bad built-in config".to_owned(),
    })?;
    Ok(config)
}

/// The config, with the view state file (`--view-state`) over it.
pub fn load_config_with_view(
    path: Option<&Path>,
    view_state: Option<&Path>,
) -> anyhow::Result<Config> {
    let config = load_config(path)?;
    match view_state {
        None => Ok(config),
        Some(state) => Ok(gazexr::lab::view_state::apply(&config, state)?),
    }
}

/// Creates the parent folder of an output file.
pub fn prepare_output(path: &Path) -> anyhow::Result<()> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create folder {}", parent.display()))?;
    }
    Ok(())
}

/// Opens an output file of JSON lines (creating its folder), buffered.
pub fn open_output(path: &Option<PathBuf>) -> anyhow::Result<Option<TraceSink>> {
    path.as_deref()
        .map(TraceSink::create)
        .transpose()
        .map_err(Into::into)
}

/// `--robot`: which robot the viewer shows and moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RobotArg {
    /// The simulated head (and simulated cameras).
    Sim,
    /// The real robot over YARP (the config's `robot` section).
    Yarp,
}

/// `--controller`: where the controller runs for `--robot yarp`.
pub use gazexr::robot::arbitration::ControllerChoice as ControllerArg;

/// The robot a viewer drives, and where its gaze goes when the controller
/// is elsewhere.
pub struct RobotEnds {
    pub robot: Box<dyn gazexr::robot::Robot>,
    pub gaze_sender: Option<gazexr::gaze::link::GazeSender>,
    /// With the controller here on the real robot: its face (DESIGN §9).
    pub face: Option<gazexr::face::FaceDriver>,
}

/// Opens the robot for a viewer (`--robot`, default `robot.kind`); the real
/// one runs on a thread of its own ([`ThreadedRobot`]).
///
/// [`ThreadedRobot`]: gazexr::robot::threaded::ThreadedRobot
/// `unwarp_on_cpu`: the long link's video undone on the CPU (the headset,
/// whose quads take pixels), else in the compositor.
pub fn open_robot(
    config: &Config,
    robot: Option<RobotArg>,
    controller: ControllerArg,
    unwarp_on_cpu: bool,
) -> anyhow::Result<RobotEnds> {
    use gazexr::config::RobotKind;
    let kind = robot.unwrap_or(match config.robot.kind {
        RobotKind::Sim => RobotArg::Sim,
        RobotKind::Yarp => RobotArg::Yarp,
    });
    match (kind, controller) {
        (RobotArg::Sim, ControllerArg::Here | ControllerArg::Auto) => Ok(RobotEnds {
            robot: Box::new(gazexr::robot::sim::SimHead::new(
                &config.sim,
                gazexr_core::JointAngles::default(),
            )),
            gaze_sender: None,
            // The simulated head's eyelid follows the operator's (DESIGN §9);
            // `face.eyelids` and `face.expressions` are the real robot's.
            face: Some(gazexr::face::FaceDriver::laws_only(config)),
        }),
        (RobotArg::Sim, ControllerArg::Remote) => {
            bail!("--controller remote needs --robot yarp (the simulated head has no remote controller)")
        }
        (RobotArg::Yarp, controller) => open_yarp_robot(config, controller, unwarp_on_cpu),
    }
}

/// The real robot for a viewer: its controller here or in `gazexr robot`
/// ([`viewer_placement`]), its link on a thread of its own.
fn open_yarp_robot(
    config: &Config,
    controller: ControllerArg,
    unwarp_on_cpu: bool,
) -> anyhow::Result<RobotEnds> {
    use gazexr::robot::arbitration::{viewer_placement, Peers, Placement, Ports};
    use gazexr::robot::yarp::{name_server, YarpRobot, YarpRobotParams, YarpRole};
    let configured = config
        .robot
        .name_server
        .as_ref()
        .map(|n| (n.host.clone(), n.port));
    let ns = name_server(&configured).context("finding the YARP name server")?;
    ns.check().context("asking the YARP name server")?;
    let ports = Ports::from_config(config);
    let gaze_port = &ports.gaze_port;
    let placement = viewer_placement(controller, Peers::look(&ns, &ports), &ports)?;
    let role = match placement {
        Placement::Here => YarpRole::Alone,
        Placement::Remote { controller_seen } => {
            if !controller_seen {
                log::warn!(
                    "no `gazexr robot` serves {gaze_port} yet; the gaze is sent once one does"
                );
            }
            YarpRole::Viewer
        }
    };
    let mut params = YarpRobotParams::for_role(config, role)?;
    if unwarp_on_cpu {
        params.unwarp_video_on_cpu();
    }
    let gaze_sender = if role == YarpRole::Viewer {
        let key_file = config.robot.gaze_key_file.as_deref();
        let key = gazexr::gaze::auth::GazeKey::load_optional(key_file)?;
        let from = format!("{}/gaze:o", params.local_prefix);
        Some(gazexr::gaze::link::GazeSender::new(
            ns.clone(),
            gaze_port,
            &from,
            key,
        ))
    } else {
        None
    };
    let robot = YarpRobot::connect(&params).context("joining the robot's YARP network")?;
    // The face goes with the controller: here, or in `gazexr robot`.
    let face = match role {
        YarpRole::Viewer => None,
        _ => gazexr::face::FaceDriver::open(config, &ns, &params.local_prefix),
    };
    log::info!(
        "robot: YARP head {} via name server {}:{}, controller {}",
        config.robot.head,
        ns.host,
        ns.port,
        match role {
            YarpRole::Viewer => format!("remote (gazexr robot, gaze to {gaze_port})"),
            _ => "here".to_owned(),
        }
    );
    // On a thread of its own: its network work (a reconnection to a
    // head that hangs) must never hold up a viewer's loop.
    let period = std::time::Duration::from_secs_f64(config.control.period_s);
    Ok(RobotEnds {
        robot: Box::new(gazexr::robot::threaded::ThreadedRobot::spawn(
            robot, period,
        )?),
        gaze_sender,
        face,
    })
}
