//! The RPC port that serves [`super::commands`] on the YARP network:
//! `<robot.local_prefix>/viewer/rpc:i` for the preview and the headset,
//! `<robot.local_prefix>/robot/rpc:i` for `gazexr robot`.
//! It is opened wherever a name server can be found (`robot.name_server`,
//! else YARP's `yarp.conf`); without one the viewer runs as before and
//! says so once.

use std::net::IpAddr;
use std::sync::Arc;

use gazexr_sync::error_chain;
use gazexr_yarp::name::NameServer;
use gazexr_yarp::port::InputPort;

use super::forward::{self, ToController};
use super::{lock, SharedLab};
use crate::config::Config;

/// The open port; dropping it unregisters the name.
pub struct LabPort {
    pub name: String,
    _port: InputPort,
}

/// The port's name for a viewer (`role` = "viewer") under `config`'s prefix.
pub(crate) fn port_name(config: &Config, role: &str) -> String {
    format!("{}/{role}/rpc:i", config.robot.local_prefix)
}

/// Opens the RPC port answering `lab`'s commands, or `None` (logged once)
/// where there is no name server or the port cannot be opened.
pub fn open(config: &Config, lab: &SharedLab, role: &str) -> Option<LabPort> {
    let name = port_name(config, role);
    match try_open(config, lab, &name) {
        Ok(port) => {
            log::info!(
                "RPC: {name} answers the headset device's commands (`yarp rpc {name}`, then help)"
            );
            Some(LabPort { name, _port: port })
        }
        Err(why) => {
            log::warn!("no RPC port ({why}); the view is tuned by its config only");
            None
        }
    }
}

fn try_open(config: &Config, lab: &SharedLab, name: &str) -> Result<InputPort, String> {
    let (ns, host) = viewer_network(config)?;
    refuse_if_taken(&ns, name)?;
    let lab = lab.clone();
    // A viewer whose controller runs in `gazexr robot` passes on its share.
    let to_controller = lock(&lab).controller_remote.then(|| {
        Arc::new(ToController::new(
            ns.clone(),
            port_name(config, "robot"),
            format!("{name}/to-controller"),
            lab.clone(),
        ))
    });
    if let Some(to) = &to_controller {
        forward::keep_rig(to);
    }
    let handler = Arc::new(move |call: &[gazexr_yarp::bottle::Value]| {
        forward::answer(&lab, to_controller.as_deref(), call)
    });
    InputPort::open_rpc(&ns, name, host, ns.limits, handler)
        .map_err(|e| format!("cannot open {name}: {}", error_chain(&e)))
}

/// How long a port registered under a name we want has to take a connection.
const LIVE_CHECK: std::time::Duration = std::time::Duration::from_millis(500);

/// Refuses a name that a live port holds (the name server would let us
/// take it over, and that process's callers would reach this one): two
/// viewers on one network need their own `robot.local_prefix`.
pub fn refuse_if_taken(ns: &NameServer, name: &str) -> Result<(), String> {
    let Ok(contact) = ns.query(name) else {
        return Ok(());
    };
    let live = contact
        .socket_addr()
        .is_ok_and(|addr| std::net::TcpStream::connect_timeout(&addr, LIVE_CHECK).is_ok());
    if live {
        return Err(format!(
            "{name} is another running process's ({}:{}); give this one its own \
             robot.local_prefix",
            contact.host, contact.port
        ));
    }
    Ok(())
}

/// The name server a viewer's own ports register with (`robot.name_server`,
/// else YARP's `yarp.conf`), checked to answer, and the address they listen on.
pub(crate) fn viewer_network(config: &Config) -> Result<(NameServer, IpAddr), String> {
    let configured = config
        .robot
        .name_server
        .as_ref()
        .map(|n| (n.host.clone(), n.port));
    let ns = crate::robot::yarp::name_server(&configured)
        .map_err(|e| format!("no YARP name server: {}", error_chain(&e)))?;
    ns.check()
        .map_err(|e| format!("the YARP name server does not answer: {}", error_chain(&e)))?;
    let host: IpAddr = config.robot.listen_host.parse().map_err(|_| {
        format!(
            "robot.listen_host {:?} is not an address",
            config.robot.listen_host
        )
    })?;
    Ok((ns, host))
}
