//! The lab's hold on a running viewer: the view and control values tuned
//! while it runs (over the viewer's RPC port, [`commands`]), the requests
//! passed on to the viewer (pause, re-centre, home), and what the viewer
//! reports back for the replies.
//!
//! [`Lab`] is plain state behind a mutex ([`SharedLab`]) that only the RPC
//! port's threads take: a command checks its values there (a whole-config
//! round trip) at its leisure. What the viewer's display and control
//! threads need of it is published, after each command, into a [`LiveLab`]
//! of small values behind a lock of its own, held only to copy them: the
//! tuning (computed on the RPC thread), pause, the one-shot requests, the
//! overlays switched on; the viewer's report goes the other way. The
//! view's values outlive the run in a small state file (`--view-state F`,
//! [`view_state`]), written by the background state writer.

pub mod commands;
pub(crate) mod forward;
pub mod port;
pub mod view_state;

use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard};

use glam::DVec2;

use crate::config::{Config, ImageOffsetConfig};
use gazexr_core::{Controller, DeadZoneParams, DeadZoneState, Stereo, StereoRig};

/// The view's tunable values: what the state file keeps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewTuning {
    pub(crate) quad_depth_m: f64,
    pub(crate) inter_camera_distance_m: f64,
    pub(crate) image_offsets: Stereo<ImageOffsetConfig>,
}

impl ViewTuning {
    pub fn of(config: &Config) -> Self {
        let d = &config.display;
        Self {
            quad_depth_m: d.quad_depth_m,
            inter_camera_distance_m: d.inter_camera_distance_m,
            image_offsets: d.image_offsets,
        }
    }

    /// As a config overlay (`{"display": {...}}`), the state file's form.
    pub fn to_overlay(&self) -> serde_json::Value {
        serde_json::json!({
            "display": {
                "quad_depth_m": self.quad_depth_m,
                "inter_camera_distance_m": self.inter_camera_distance_m,
                "image_offsets": self.image_offsets,
            }
        })
    }
}

/// The controller's values a lab tunes while the operator works.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlTuning {
    pub(crate) gain: f64,
    pub(crate) deadzone_m: f64,
    pub(crate) release_offset_m: f64,
    pub(crate) release_s: f64,
}

impl ControlTuning {
    pub fn of(config: &Config) -> Self {
        let c = &config.control;
        Self {
            gain: c.gain,
            deadzone_m: c.deadzone_m,
            release_offset_m: c.deadzone_release_offset_m,
            release_s: c.deadzone_release_s,
        }
    }

    fn to_overlay(self) -> serde_json::Value {
        serde_json::json!({
            "control": {
                "gain": self.gain,
                "deadzone_m": self.deadzone_m,
                "deadzone_release_offset_m": self.release_offset_m,
                "deadzone_release_s": self.release_s,
            }
        })
    }
}

/// What the viewer last told the lab about itself.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct ViewerReport {
    /// Each eye shows a camera image.
    pub(crate) eye_active: Stereo<bool>,
    /// The operator's inter-pupillary distance as the viewer draws it.
    pub(crate) ipd_m: f64,
    /// Each eye's dead-zone state at the last tick, and its gaze hit as a
    /// camera pixel (none without a gaze on the quad).
    pub(crate) deadzone: Stereo<Option<DeadZoneState>>,
    pub(crate) hit_px: Stereo<Option<DVec2>>,
    /// The face at the last tick, where this end drives it (DESIGN §9).
    pub(crate) face: Option<crate::face::FaceRecord>,
}

/// The live state the RPC port and the viewer share.
#[derive(Debug, Clone)]
pub struct Lab {
    /// The config the viewer started with (the view state file applied):
    /// what every new value is checked against, and what `resetView` goes
    /// back to.
    started: Config,
    pub(crate) view: ViewTuning,
    pub(crate) control: ControlTuning,
    pub(crate) paused: bool,
    /// The face no longer follows the operator's (the eyes still do).
    pub(crate) face_paused: bool,
    /// One-shot requests; the viewer clears them as it acts.
    pub(crate) recentre: bool,
    pub(crate) home: bool,
    /// Each configured label and image overlay, shown or not.
    pub(crate) labels_enabled: Vec<bool>,
    pub(crate) guis_enabled: Vec<bool>,
    pub(crate) report: ViewerReport,
    /// Moves on every change of `view` or `control`.
    pub(crate) generation: u64,
    /// Where changed view values are kept, with `--view-state`.
    pub(crate) state_file: Option<PathBuf>,
    /// Whether the viewer can home the robot's eyes (a real head).
    pub(crate) can_home: bool,
    /// The controller runs in `gazexr robot`: the control values here
    /// would change nothing that moves the eyes, so they are refused.
    pub(crate) controller_remote: bool,
    /// The avatar's frames and joypad (DESIGN §10), where the viewer publishes them.
    pub(crate) avatar: Option<Arc<crate::avatar::AvatarPublisher>>,
    live: Arc<LiveLab>,
}

/// What the loops read of the lab: copied out whole, the lock held only
/// for the copy.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct LiveView {
    /// The tuning in force, once the lab changed something.
    pub(crate) tuning: Option<Tuning>,
    pub(crate) paused: bool,
    pub(crate) face_paused: bool,
    pub(crate) labels_enabled: Vec<bool>,
    pub(crate) guis_enabled: Vec<bool>,
}

/// The one-shot requests, taken (cleared) by the one who acts on them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct Requests {
    pub(crate) recentre: bool,
    pub(crate) home: bool,
}

#[derive(Debug, Default)]
struct LiveState {
    view: LiveView,
    requests: Requests,
    report: ViewerReport,
}

/// The lab as the viewer's threads see it ([`Lab::live`]).
#[derive(Debug, Default)]
pub struct LiveLab(Mutex<LiveState>);

impl LiveLab {
    fn lock(&self) -> MutexGuard<'_, LiveState> {
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The values in force now.
    pub(crate) fn view(&self) -> LiveView {
        self.lock().view.clone()
    }

    /// The requests made since the last call, cleared.
    pub(crate) fn take_requests(&self) -> Requests {
        std::mem::take(&mut self.lock().requests)
    }

    /// The viewer's report changed as `f` does.
    pub(crate) fn report(&self, f: impl FnOnce(&mut ViewerReport)) {
        f(&mut self.lock().report);
    }
}

pub type SharedLab = Arc<Mutex<Lab>>;

/// What a viewer takes in when the lab changed something ([`Lab::generation`]):
/// the rig its quads and HUD are posed from, and the controller's values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Tuning {
    pub(crate) generation: u64,
    pub(crate) rig: StereoRig,
    pub(crate) gain: f64,
    pub(crate) deadzone: DeadZoneParams,
}

impl Tuning {
    /// The controller retuned; its dead-zone state and held rays stay.
    pub(crate) fn apply_to(&self, controller: &mut Controller) {
        controller.set_rig(self.rig);
        controller.set_gain_and_deadzone(self.gain, self.deadzone);
    }
}

/// Locks `lab` even if a thread panicked while holding it.
pub fn lock(lab: &Mutex<Lab>) -> MutexGuard<'_, Lab> {
    lab.lock().unwrap_or_else(|p| p.into_inner())
}

impl Lab {
    pub fn new(config: &Config, state_file: Option<PathBuf>) -> Self {
        Self {
            started: config.clone(),
            view: ViewTuning::of(config),
            control: ControlTuning::of(config),
            paused: false,
            face_paused: false,
            recentre: false,
            home: false,
            labels_enabled: config.overlays.labels.iter().map(|l| l.enabled).collect(),
            guis_enabled: config.overlays.images.iter().map(|g| g.enabled).collect(),
            report: ViewerReport {
                ipd_m: config.headset.ipd_m,
                ..ViewerReport::default()
            },
            generation: 0,
            state_file,
            can_home: false,
            controller_remote: false,
            avatar: None,
            live: Arc::new(LiveLab(Mutex::new(LiveState {
                view: LiveView {
                    tuning: None,
                    paused: false,
                    face_paused: false,
                    labels_enabled: config.overlays.labels.iter().map(|l| l.enabled).collect(),
                    guis_enabled: config.overlays.images.iter().map(|g| g.enabled).collect(),
                },
                requests: Requests::default(),
                report: ViewerReport {
                    ipd_m: config.headset.ipd_m,
                    ..ViewerReport::default()
                },
            }))),
        }
    }

    /// What the viewer's threads read and report ([`LiveLab`]).
    pub(crate) fn live(&self) -> Arc<LiveLab> {
        self.live.clone()
    }

    /// Takes in the viewer's newest report, for a command's reply.
    pub(crate) fn pull_report(&mut self) {
        self.report = self.live.lock().report.clone();
    }

    /// Publishes what the loops need after a command: the tuning (computed
    /// here, on the RPC thread), pause, the overlays switched on, and the
    /// one-shot requests, which move over (cleared here).
    pub(crate) fn publish(&mut self) {
        let seen = self.live.lock().view.tuning.map_or(0, |t| t.generation);
        let tuning = self.tuning_since(seen);
        let view = LiveView {
            tuning: tuning.or(self.live.lock().view.tuning),
            paused: self.paused,
            face_paused: self.face_paused,
            labels_enabled: self.labels_enabled.clone(),
            guis_enabled: self.guis_enabled.clone(),
        };
        let requests = Requests {
            recentre: std::mem::take(&mut self.recentre),
            home: std::mem::take(&mut self.home),
        };
        let mut live = self.live.lock();
        live.view = view;
        live.requests.recentre |= requests.recentre;
        live.requests.home |= requests.home;
    }

    pub(crate) fn shared(self) -> SharedLab {
        Arc::new(Mutex::new(self))
    }

    /// The tuning in force, when it moved past `seen` (a viewer's last).
    pub(crate) fn tuning_since(&self, seen: u64) -> Option<Tuning> {
        if self.generation == seen {
            return None;
        }
        let config = self.config();
        let params = config.control_params();
        Some(Tuning {
            generation: self.generation,
            rig: config.rig(),
            gain: params.gain,
            deadzone: params.deadzone,
        })
    }

    /// The started config with the tuned values in force.
    pub fn config(&self) -> Config {
        let mut config = self.started.clone();
        let d = &mut config.display;
        d.quad_depth_m = self.view.quad_depth_m;
        d.inter_camera_distance_m = self.view.inter_camera_distance_m;
        d.image_offsets = self.view.image_offsets;
        let c = &mut config.control;
        c.gain = self.control.gain;
        c.deadzone_m = self.control.deadzone_m;
        c.deadzone_release_offset_m = self.control.release_offset_m;
        c.deadzone_release_s = self.control.release_s;
        config
    }

    /// Changes the view as `change` does, if the config stays valid (else
    /// the field's error, and nothing changed); keeps it in the state file.
    pub(crate) fn set_view(&mut self, change: impl FnOnce(&mut ViewTuning)) -> Result<(), String> {
        let mut view = self.view;
        change(&mut view);
        self.config()
            .overlaid(view.to_overlay())
            .map_err(|e| e.to_string())?;
        self.view = view;
        self.generation += 1;
        if let Some(path) = &self.state_file {
            // The change holds for this run; a file that cannot be written
            // is said in the log, once, by the writer.
            gazexr_sync::state_writer().whole_file(path.clone(), view_state::text(&self.view));
        }
        Ok(())
    }

    /// `f` on this lab as if the controller ran here: a viewer mirrors the
    /// control values its remote controller took, for the HUD's circles.
    pub(crate) fn mirror<R>(&mut self, f: impl FnOnce(&mut Lab) -> R) -> R {
        struct Restore<'a>(&'a mut Lab, bool);
        impl Drop for Restore<'_> {
            fn drop(&mut self) {
                self.0.controller_remote = self.1;
            }
        }
        let was = std::mem::replace(&mut self.controller_remote, false);
        let restore = Restore(self, was);
        f(restore.0)
    }

    /// Changes the control values as `change` does, if they stay within
    /// the config's bounds (else the field's error, nothing changed).
    pub(crate) fn set_control(
        &mut self,
        change: impl FnOnce(&mut ControlTuning),
    ) -> Result<(), String> {
        if self.controller_remote {
            return Err(
                "the controller runs in gazexr robot (--controller remote): its gain and dead \
                 zone are its own config's"
                    .into(),
            );
        }
        let mut control = self.control;
        change(&mut control);
        self.config()
            .overlaid(control.to_overlay())
            .map_err(|e| e.to_string())?;
        self.control = control;
        self.generation += 1;
        Ok(())
    }

    /// The view back to what was in force at start (the config with the
    /// view state file over it).
    pub(crate) fn reset_view(&mut self) -> Result<(), String> {
        let started = ViewTuning::of(&self.started);
        self.set_view(|v| *v = started)
    }
}
