//! With the controller in `gazexr robot` (`--controller remote`), the
//! viewer's RPC port passes on what the controller owns (docs/design.md
//! §11): the view geometry the gaze is mapped with (applied here too, for
//! drawing), the controller's values and homing. A lab script that talks
//! to the viewer alone so tunes both, as it would the one headset device.

use std::sync::Mutex;
use std::time::Duration;

use gazexr_sync::error_chain;
use gazexr_yarp::bottle::{self, Value};
use gazexr_yarp::name::NameServer;
use gazexr_yarp::wire::Connection;

use super::commands::{self, fail, Share};
use super::{lock, SharedLab};

/// How long the controller has to answer one call.
const CALL_TIMEOUT: Duration = Duration::from_secs(2);

/// The controller's RPC port, connected on the first call and again after
/// a failed one.
pub struct ToController {
    ns: NameServer,
    pub port: String,
    from: String,
    conn: Mutex<Option<Connection>>,
}

impl ToController {
    pub fn new(ns: NameServer, port: String, from: String) -> Self {
        Self {
            ns,
            port,
            from,
            conn: Mutex::new(None),
        }
    }

    fn connect(&self) -> Result<Connection, String> {
        let addr = self
            .ns
            .query(&self.port)
            .and_then(|c| c.socket_addr())
            .map_err(|e| error_chain(&e))?;
        Connection::connect(addr, &self.from, CALL_TIMEOUT, self.ns.limits)
            .map_err(|e| error_chain(&e))
    }

    /// The controller's reply to `call`, or why there is none (one retry
    /// on a new connection: the controller may have restarted).
    pub fn call(&self, call: &[Value]) -> Result<Vec<Value>, String> {
        let mut conn = self.conn.lock().unwrap_or_else(|p| p.into_inner());
        let mut last = String::new();
        for _ in 0..2 {
            let c = match conn.as_mut() {
                Some(c) => c,
                None => conn.insert(self.connect()?),
            };
            match c.rpc(call) {
                Ok(reply) => return Ok(reply),
                Err(e) => {
                    last = error_chain(&e);
                    *conn = None;
                }
            }
        }
        Err(last)
    }
}

/// Answers `call` on a viewer whose controller is `to` (when remote).
pub fn answer(lab: &SharedLab, to: Option<&ToController>, call: &[Value]) -> Vec<Value> {
    let Some(to) = to.filter(|_| lock(lab).controller_remote) else {
        return commands::answer(&mut lock(lab), call);
    };
    let unreachable = |why: String| format!("the controller at {} did not answer: {why}", to.port);
    match commands::share(call) {
        Share::Viewer => commands::answer(&mut lock(lab), call),
        Share::Controller => to.call(call).unwrap_or_else(|why| fail(&unreachable(why))),
        Share::Both => {
            let here = commands::answer(&mut lock(lab), call);
            if !commands::is_ok(&here) {
                return here;
            }
            match to.call(call) {
                Ok(there) if commands::is_ok(&there) => here,
                Ok(there) => fail(&format!(
                    "the view took it; the controller at {} refused it: {}",
                    to.port,
                    bottle::to_text(&there)
                )),
                Err(why) => fail(&format!("the view took it; {}", unreachable(why))),
            }
        }
    }
}

/// Gives the controller the view geometry in force here (at start: the
/// viewer's config and view state), in the background; says once if it
/// did not take it.
pub fn push_rig(lab: &SharedLab, to: std::sync::Arc<ToController>) {
    let calls = commands::rig_calls(&lock(lab));
    let spawned = std::thread::Builder::new()
        .name("rpc-push-rig".into())
        .spawn(move || {
            for call in calls {
                match to.call(&call) {
                    Ok(reply) if commands::is_ok(&reply) => {}
                    Ok(reply) => {
                        log::warn!(
                            "the controller at {} refused {}: {}",
                            to.port,
                            bottle::to_text(&call),
                            bottle::to_text(&reply)
                        );
                        return;
                    }
                    Err(why) => {
                        log::warn!(
                            "the controller at {} did not take the view geometry: {why}",
                            to.port
                        );
                        return;
                    }
                }
            }
            log::info!("the controller at {} maps the gaze with this view", to.port);
        });
    if let Err(e) = spawned {
        log::warn!("cannot give the controller the view geometry: {e}");
    }
}
