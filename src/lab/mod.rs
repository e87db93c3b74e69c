//! The lab's hold on a running viewer: the view and control values tuned
//! while it runs (over the viewer's RPC port, [`commands`]), the requests
//! passed on to the viewer (pause, re-centre, home), and what the viewer
//! reports back for the replies.
//!
//! [`Lab`] is plain state behind a mutex ([`SharedLab`]): the RPC port's
//! threads change it, the viewer's display and control threads read it
//! each frame or tick and act when [`Lab::generation`] moved. The view's
//! values outlive the run in a small state file (`--view-state F`,
//! [`view_state`]).

pub mod commands;
pub mod forward;
pub mod port;
pub mod view_state;

use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard};

use glam::DVec2;

use crate::config::{Config, ImageOffsetConfig};
use gazexr_core::{Controller, DeadZoneParams, DeadZoneState, Stereo, StereoRig, TickOutput};

/// The view's tunable values: what the state file keeps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewTuning {
    pub quad_depth_m: f64,
    pub inter_camera_distance_m: f64,
    pub image_offsets: Stereo<ImageOffsetConfig>,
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
    pub gain: f64,
    pub deadzone_m: f64,
    pub release_offset_m: f64,
    pub release_s: f64,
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
pub struct ViewerReport {
    /// Each eye shows a camera image.
    pub eye_active: Stereo<bool>,
    /// The operator's inter-pupillary distance as the viewer draws it.
    pub ipd_m: f64,
    /// Each eye's dead-zone state at the last tick, and its gaze hit as a
    /// camera pixel (none without a gaze on the quad).
    pub deadzone: Stereo<Option<DeadZoneState>>,
    pub hit_px: Stereo<Option<DVec2>>,
}

/// The live state the RPC port and the viewer share.
#[derive(Debug, Clone)]
pub struct Lab {
    /// The config the viewer started with (the view state file applied):
    /// what every new value is checked against, and what `resetView` goes
    /// back to.
    started: Config,
    pub view: ViewTuning,
    pub control: ControlTuning,
    pub paused: bool,
    /// One-shot requests; the viewer clears them as it acts.
    pub recentre: bool,
    pub home: bool,
    /// Each configured label and image overlay, shown or not.
    pub labels_enabled: Vec<bool>,
    pub guis_enabled: Vec<bool>,
    pub report: ViewerReport,
    /// Moves on every change of `view` or `control`.
    pub generation: u64,
    /// Where changed view values are kept, with `--view-state`.
    pub state_file: Option<PathBuf>,
    /// Whether the viewer can home the robot's eyes (a real head).
    pub can_home: bool,
    /// The controller runs in `gazexr robot`: the control values here
    /// would change nothing that moves the eyes, so they are refused.
    pub controller_remote: bool,
}

pub type SharedLab = Arc<Mutex<Lab>>;

/// What a viewer takes in when the lab changed something ([`Lab::generation`]):
/// the rig its quads and HUD are posed from, and the controller's values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tuning {
    pub generation: u64,
    pub rig: StereoRig,
    pub gain: f64,
    pub deadzone: DeadZoneParams,
}

impl Tuning {
    /// The controller retuned; its dead-zone state and held rays stay.
    pub fn apply_to(&self, controller: &mut Controller) {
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
        }
    }

    pub fn shared(self) -> SharedLab {
        Arc::new(Mutex::new(self))
    }

    /// The tuning in force, when it moved past `seen` (a viewer's last).
    pub fn tuning_since(&self, seen: u64) -> Option<Tuning> {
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

    /// What the viewer shows after a frame, for the replies: which eyes
    /// have a camera image, and the last tick's dead zones and hits.
    pub fn report_frame(&mut self, eye_active: Stereo<bool>, out: Option<&TickOutput>) {
        self.report.eye_active = eye_active;
        if let Some(out) = out {
            self.report.deadzone = out.deadzone.map(|_, d| Some(*d));
            self.report.hit_px = out.hit_px;
        }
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
    pub fn set_view(&mut self, change: impl FnOnce(&mut ViewTuning)) -> Result<(), String> {
        let mut view = self.view;
        change(&mut view);
        self.config()
            .overlaid(view.to_overlay())
            .map_err(|e| e.to_string())?;
        self.view = view;
        self.generation += 1;
        if let Some(path) = &self.state_file {
            if let Err(e) = view_state::save(path, &self.view) {
                // The change holds for this run; the file is the user's to fix.
                log::warn!("{}", gazexr_sync::error_chain(&e));
            }
        }
        Ok(())
    }

    /// `f` on this lab as if the controller ran here: a viewer mirrors the
    /// control values its remote controller took, for the HUD's circles.
    pub fn mirror<R>(&mut self, f: impl FnOnce(&mut Lab) -> R) -> R {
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
    pub fn set_control(&mut self, change: impl FnOnce(&mut ControlTuning)) -> Result<(), String> {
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
    pub fn reset_view(&mut self) -> Result<(), String> {
        let started = ViewTuning::of(&self.started);
        self.set_view(|v| *v = started)
    }
}
