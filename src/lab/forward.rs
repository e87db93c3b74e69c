//! With the controller in `gazexr robot` (`--controller remote`), the
//! viewer's RPC port passes on what the controller owns (docs/design.md
//! §11): the view geometry the gaze is mapped with (applied here too, for
//! drawing), the controller's values and homing. A lab script that talks
//! to the viewer alone so tunes both, as it would the one headset device.

use std::sync::{Arc, Mutex, Weak};
use std::time::Duration;

use gazexr_sync::error_chain;
use gazexr_yarp::bottle::{self, Value};
use gazexr_yarp::name::NameServer;
use gazexr_yarp::wire::Connection;
use gazexr_yarp::YarpError;

use super::commands::{self, fail, Share};
use super::{lock, SharedLab};

/// The control values a viewer mirrors from its controller.
const CONTROL_VALUES: [&str; 4] = ["gain", "deadzone_m", "release_offset_m", "release_s"];

/// Takes a control value the controller took into the viewer's lab, for
/// its HUD; says so where the viewer's own bounds refuse it.
fn mirror(lab: &SharedLab, set: &[Value], port: &str) {
    let here = lock(lab).mirror(|lab| commands::answer(lab, set));
    if !commands::is_ok(&here) {
        log::warn!(
            "the controller at {port} took {} that this viewer's config refuses ({}): \
             the HUD's circles may differ from its",
            bottle::to_text(set),
            bottle::to_text(&here)
        );
    }
}

/// How long the controller has to answer one call.
const CALL_TIMEOUT: Duration = Duration::from_secs(2);
/// How often a viewer looks whether its controller is there, and restarted.
const LOOK_EVERY: Duration = Duration::from_secs(2);

/// The controller's RPC port, connected when first needed and again after
/// a failure; each new connection first gives it the view geometry in
/// force here (a controller started or restarted since).
pub(crate) struct ToController {
    ns: NameServer,
    pub(crate) port: String,
    from: String,
    lab: SharedLab,
    conn: Mutex<Option<Connection>>,
}

impl ToController {
    pub(crate) fn new(ns: NameServer, port: String, from: String, lab: SharedLab) -> Self {
        Self {
            ns,
            port,
            from,
            lab,
            conn: Mutex::new(None),
        }
    }

    fn connect(&self) -> Result<Connection, String> {
        let addr = self
            .ns
            .query(&self.port)
            .and_then(|c| c.socket_addr())
            .map_err(|e| error_chain(&e))?;
        let mut c = Connection::connect(addr, &self.from, CALL_TIMEOUT, self.ns.limits)
            .map_err(|e| error_chain(&e))?;
        // Taken first: the viewer's frames must not wait on the network.
        let calls = commands::rig_calls(&lock(&self.lab));
        for call in calls {
            let reply = c.rpc(&call).map_err(|e| error_chain(&e))?;
            if !commands::is_ok(&reply) {
                // The others still go: each value is checked on its own.
                log::warn!(
                    "the controller at {} refused {}: {}",
                    self.port,
                    bottle::to_text(&call),
                    bottle::to_text(&reply)
                );
            }
        }
        // Its control values, for the viewer's HUD (its own config's, or
        // set before the viewer came).
        for name in CONTROL_VALUES {
            let value = c
                .rpc(&[Value::str(&format!("get_{name}"))])
                .map_err(|e| error_chain(&e))?;
            if let Some(x) = value.first().and_then(Value::as_f64) {
                let set = [Value::str(&format!("set_{name}")), Value::Float64(x)];
                mirror(&self.lab, &set, &self.port);
            }
        }
        log::info!(
            "the controller at {} maps the gaze with this view",
            self.port
        );
        Ok(c)
    }

    /// Connected, the controller given the view geometry.
    fn ensure_connected(&self) -> Result<(), String> {
        let mut conn = self.conn.lock().unwrap_or_else(|p| p.into_inner());
        if conn.is_none() {
            *conn = Some(self.connect()?);
        }
        Ok(())
    }

    /// The controller's reply to `call`, or why there is none. A connection
    /// that broke since its last use is replaced once; a call that timed
    /// out is not repeated (it may have been carried out).
    pub(crate) fn call(&self, call: &[Value]) -> Result<Vec<Value>, String> {
        let mut conn = self.conn.lock().unwrap_or_else(|p| p.into_inner());
        let reused = conn.is_some();
        let c = match conn.as_mut() {
            Some(c) => c,
            None => conn.insert(self.connect()?),
        };
        match c.rpc(call) {
            Ok(reply) => Ok(reply),
            Err(e) => {
                *conn = None;
                if !reused || timed_out(&e) {
                    return Err(error_chain(&e));
                }
                let c = conn.insert(self.connect()?);
                c.rpc(call).map_err(|e| {
                    *conn = None;
                    error_chain(&e)
                })
            }
        }
    }
}

fn timed_out(e: &YarpError) -> bool {
    use std::io::ErrorKind::{TimedOut, WouldBlock};
    matches!(e, YarpError::Io { source, .. } if matches!(source.kind(), TimedOut | WouldBlock))
}

/// Answers `call` on a viewer whose controller is `to` (when remote).
pub fn answer(lab: &SharedLab, to: Option<&ToController>, call: &[Value]) -> Vec<Value> {
    let Some(to) = to.filter(|_| lock(lab).controller_remote) else {
        return commands::answer(&mut lock(lab), call);
    };
    let unreachable = |why: String| format!("the controller at {} did not answer: {why}", to.port);
    let refused = |there: &[Value]| {
        format!(
            "the view took it; the controller at {} refused it: {}",
            to.port,
            bottle::to_text(there)
        )
    };
    match commands::share(call) {
        Share::Viewer => commands::answer(&mut lock(lab), call),
        Share::Controller => to.call(call).unwrap_or_else(|why| fail(&unreachable(why))),
        Share::ControlValue => match to.call(call) {
            Ok(there) if commands::is_ok(&there) => {
                // The viewer's HUD draws the controller's dead zone.
                mirror(lab, call, &to.port);
                there
            }
            Ok(there) => there,
            Err(why) => fail(&unreachable(why)),
        },
        Share::Geometry => {
            let here = commands::answer(&mut lock(lab), call);
            if !commands::is_ok(&here) {
                return here;
            }
            match to.call(call) {
                Ok(there) if commands::is_ok(&there) => here,
                Ok(there) => fail(&refused(&there)),
                Err(why) => fail(&format!("the view took it; {}", unreachable(why))),
            }
        }
        Share::ResetGeometry => {
            // The viewer's start values, not the controller's own.
            let here = commands::answer(&mut lock(lab), call);
            if !commands::is_ok(&here) {
                return here;
            }
            // Taken first: the lab must not stay locked while the controller
            // answers (a new connection locks it for the geometry).
            let calls = commands::rig_calls(&lock(lab));
            for each in calls {
                match to.call(&each) {
                    Ok(there) if commands::is_ok(&there) => {}
                    Ok(there) => return fail(&refused(&there)),
                    Err(why) => return fail(&format!("the view took it; {}", unreachable(why))),
                }
            }
            here
        }
    }
}

/// Keeps the controller given the view geometry in force here: at start
/// as soon as it answers (it may start after the viewer), and within
/// [`LOOK_EVERY`] of a restart (a cheap call every period finds a broken
/// connection, and the new one carries the geometry). The thread ends with
/// the viewer's port.
pub(crate) fn keep_rig(to: &Arc<ToController>) {
    let weak: Weak<ToController> = Arc::downgrade(to);
    let probe = [Value::str("getEyesZPosition")];
    let spawned = std::thread::Builder::new()
        .name("rpc-keep-rig".into())
        .spawn(move || {
            let mut down_said = false;
            while let Some(to) = weak.upgrade() {
                let up = to
                    .ensure_connected()
                    .and_then(|()| to.call(&probe).map(drop));
                match up {
                    Ok(()) => down_said = false,
                    Err(why) if !down_said => {
                        down_said = true;
                        log::info!(
                            "no controller at {} ({why}); it gets this view once it answers",
                            to.port
                        );
                    }
                    Err(_) => {}
                }
                drop(to);
                std::thread::sleep(LOOK_EVERY);
            }
        });
    if let Err(e) = spawned {
        log::warn!("cannot give the controller the view geometry: {e}");
    }
}
