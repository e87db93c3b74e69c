//! One controller per robot (docs/design.md §9): who may start, who
//! refuses and who gives way, written once for `gazexr robot` and the
//! viewers. The rules are pure functions of what runs on the robot's
//! network ([`Peers`]); [`Peers::look`] is the one place that asks it.
//!
//! Two kinds of process can command the eyes: `gazexr robot` (it serves
//! the gaze port) and a viewer whose controller runs in itself (it opens
//! the commanding viewer's encoder port). At most one of them may run.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use gazexr_yarp::name::NameServer;

use crate::config::Config;
use crate::robot::yarp::{port_alive, YarpRole};

/// The two ports whose presence says who commands the eyes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Ports {
    /// `robot.gaze_port`: served by `gazexr robot`.
    pub gaze_port: String,
    /// The encoder port a viewer that commands the eyes itself opens.
    pub(crate) viewer_port: String,
}

impl Ports {
    pub fn from_config(config: &Config) -> Self {
        Self {
            gaze_port: config.robot.gaze_port.clone(),
            viewer_port: commanding_viewer_port(config),
        }
    }
}

/// The encoder port that a viewer driving the robot itself (controller
/// here) opens: while it is alive, a `gazexr robot` must not start.
pub(crate) fn commanding_viewer_port(config: &Config) -> String {
    format!(
        "{}{}/head/state:i",
        config.robot.local_prefix,
        YarpRole::Alone.prefix_suffix()
    )
}

/// Who commands the eyes now.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Peers {
    /// A `gazexr robot` serves the gaze port.
    pub(crate) controller: bool,
    /// A viewer commands the eyes itself.
    pub(crate) commanding_viewer: bool,
}

impl Peers {
    /// Asks the name server, and each port whether it takes connections
    /// (a registration left by a crashed process does not count).
    pub fn look(ns: &NameServer, ports: &Ports) -> Self {
        Self {
            controller: port_alive(ns, &ports.gaze_port),
            commanding_viewer: port_alive(ns, &ports.viewer_port),
        }
    }
}

/// `--controller`: where a viewer's controller runs for `--robot yarp`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum ControllerChoice {
    /// `remote` when a `gazexr robot` serves `robot.gaze_port` at start,
    /// else `here`.
    #[default]
    Auto,
    /// In this process: it commands the robot's eyes.
    Here,
    /// In `gazexr robot` next to the robot: this process shows the robot's
    /// images and sends the gaze to `robot.gaze_port`.
    Remote,
}

/// Where a viewer's controller runs, as decided at its start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Placement {
    /// The viewer commands the eyes.
    Here,
    /// `gazexr robot` does; `controller_seen` is false when none serves the
    /// gaze port yet (the gaze is sent once one does).
    Remote { controller_seen: bool },
}

/// Why a process must not command the eyes.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    #[error("another `gazexr robot` already serves {gaze_port}")]
    ControllerRunning { gaze_port: String },
    #[error(
        "a viewer already drives this robot's eyes ({viewer_port} is open): stop it, or run it \
         with --controller remote"
    )]
    ViewerCommanding { viewer_port: String },
    #[error(
        "another viewer already drives this robot's eyes ({viewer_port} is open): stop it first"
    )]
    SecondViewer { viewer_port: String },
    #[error(
        "a `gazexr robot` controller already drives this robot (its gaze port {gaze_port} takes \
         connections): run the viewer with --controller remote"
    )]
    ControllerElsewhere { gaze_port: String },
    #[error(
        "a viewer started driving this robot's eyes ({viewer_port} is open); stopping so that \
         one controller remains"
    )]
    GaveWay { viewer_port: String },
}

/// Whether `gazexr robot` may start: not beside another one, nor beside a
/// viewer that commands the eyes itself.
pub(crate) fn controller_may_start(peers: Peers, ports: &Ports) -> Result<(), Refusal> {
    if peers.controller {
        return Err(Refusal::ControllerRunning {
            gaze_port: ports.gaze_port.clone(),
        });
    }
    if peers.commanding_viewer {
        return Err(Refusal::ViewerCommanding {
            viewer_port: ports.viewer_port.clone(),
        });
    }
    Ok(())
}

/// Whether a running `gazexr robot` must stop: a viewer that commands the
/// eyes appeared (both started at once and the viewer won). It gives way and
/// leaves the control modes to the viewer.
pub(crate) fn controller_must_give_way(peers: Peers, ports: &Ports) -> Option<Refusal> {
    peers.commanding_viewer.then(|| Refusal::GaveWay {
        viewer_port: ports.viewer_port.clone(),
    })
}

/// Watches, on a thread of its own (a slow name server must not hold up
/// the control ticks), for a viewer that starts commanding the eyes while
/// `gazexr robot` runs. Dropping it ends the thread after its next look.
pub(crate) struct ViewerWatch {
    appeared: Arc<AtomicBool>,
    watching: Arc<AtomicBool>,
    ports: Ports,
}

impl ViewerWatch {
    /// Looks every `every` for the commanding viewer's port.
    pub(crate) fn spawn(ns: NameServer, ports: Ports, every: Duration) -> Self {
        let appeared = Arc::new(AtomicBool::new(false));
        let watching = Arc::new(AtomicBool::new(true));
        let (seen, on, port) = (
            appeared.clone(),
            watching.clone(),
            ports.viewer_port.clone(),
        );
        let spawned = std::thread::Builder::new()
            .name("viewer-watch".into())
            .spawn(move || {
                while on.load(Ordering::SeqCst) {
                    std::thread::sleep(every);
                    if port_alive(&ns, &port) {
                        seen.store(true, Ordering::SeqCst);
                        return;
                    }
                }
            });
        if let Err(e) = spawned {
            log::warn!("cannot watch for a commanding viewer: {e}");
        }
        Self {
            appeared,
            watching,
            ports,
        }
    }

    /// Why the controller must stop now, if it must.
    pub(crate) fn give_way(&self) -> Option<Refusal> {
        let peers = Peers {
            controller: true,
            commanding_viewer: self.appeared.load(Ordering::SeqCst),
        };
        controller_must_give_way(peers, &self.ports)
    }
}

impl Drop for ViewerWatch {
    fn drop(&mut self) {
        self.watching.store(false, Ordering::SeqCst);
    }
}

/// Where a viewer's controller runs, given what it asked for and who runs.
pub fn viewer_placement(
    asked: ControllerChoice,
    peers: Peers,
    ports: &Ports,
) -> Result<Placement, Refusal> {
    let remote = |controller_seen| Ok(Placement::Remote { controller_seen });
    match (asked, peers.controller) {
        (ControllerChoice::Remote, seen) => remote(seen),
        (ControllerChoice::Auto, true) => remote(true),
        (ControllerChoice::Here, true) => Err(Refusal::ControllerElsewhere {
            gaze_port: ports.gaze_port.clone(),
        }),
        (ControllerChoice::Auto | ControllerChoice::Here, false) if peers.commanding_viewer => {
            Err(Refusal::SecondViewer {
                viewer_port: ports.viewer_port.clone(),
            })
        }
        (ControllerChoice::Auto | ControllerChoice::Here, false) => Ok(Placement::Here),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ControllerChoice::{Auto, Here, Remote};

    fn ports() -> Ports {
        Ports {
            gaze_port: "/gazexr/gaze:i".into(),
            viewer_port: "/gazexr/head/state:i".into(),
        }
    }

    fn peers(controller: bool, commanding_viewer: bool) -> Peers {
        Peers {
            controller,
            commanding_viewer,
        }
    }

    #[test]
    fn a_controller_starts_only_on_a_free_robot() {
        assert_eq!(controller_may_start(peers(false, false), &ports()), Ok(()));
        assert!(matches!(
            controller_may_start(peers(true, false), &ports()),
            Err(Refusal::ControllerRunning { .. })
        ));
        assert!(matches!(
            controller_may_start(peers(false, true), &ports()),
            Err(Refusal::ViewerCommanding { .. })
        ));
        // Another controller is named first: it is the one to stop.
        assert!(matches!(
            controller_may_start(peers(true, true), &ports()),
            Err(Refusal::ControllerRunning { .. })
        ));
    }

    #[test]
    fn a_controller_gives_way_to_a_commanding_viewer_only() {
        assert_eq!(controller_must_give_way(peers(true, false), &ports()), None);
        let refusal = controller_must_give_way(peers(true, true), &ports()).unwrap();
        assert!(refusal.to_string().contains("/gazexr/head/state:i is open"));
    }

    #[test]
    fn every_viewer_case() {
        let cases = [
            // (asked, controller, commanding viewer) -> placement or refusal
            (Auto, false, false, Ok(Placement::Here)),
            (
                Auto,
                true,
                false,
                Ok(Placement::Remote {
                    controller_seen: true,
                }),
            ),
            (Here, false, false, Ok(Placement::Here)),
            (
                Remote,
                false,
                false,
                Ok(Placement::Remote {
                    controller_seen: false,
                }),
            ),
            (
                Remote,
                true,
                false,
                Ok(Placement::Remote {
                    controller_seen: true,
                }),
            ),
            // A remote viewer commands nothing: it may run beside anything.
            (
                Remote,
                false,
                true,
                Ok(Placement::Remote {
                    controller_seen: false,
                }),
            ),
            (
                Auto,
                true,
                true,
                Ok(Placement::Remote {
                    controller_seen: true,
                }),
            ),
        ];
        for (asked, controller, viewer, want) in cases {
            assert_eq!(
                viewer_placement(asked, peers(controller, viewer), &ports()),
                want,
                "{asked:?} controller={controller} viewer={viewer}"
            );
        }
        let refused = |asked, controller, viewer| {
            viewer_placement(asked, peers(controller, viewer), &ports()).unwrap_err()
        };
        assert!(matches!(
            refused(Here, true, false),
            Refusal::ControllerElsewhere { .. }
        ));
        assert!(matches!(
            refused(Here, true, true),
            Refusal::ControllerElsewhere { .. }
        ));
        assert!(matches!(
            refused(Auto, false, true),
            Refusal::SecondViewer { .. }
        ));
        assert!(matches!(
            refused(Here, false, true),
            Refusal::SecondViewer { .. }
        ));
    }
}
