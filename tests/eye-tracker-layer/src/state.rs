//! The layer's one state: the next layer's functions, what the app bound to
//! the gaze, the app's actions and grip spaces, the spaces and trackers the
//! layer made, and the script.

use std::sync::Mutex;

use glam::{Quat, Vec3};
use openxr_sys as sys;
use openxr_sys::pfn;

use crate::script::{weights_at, ActionValue, GazePose, GripPose, Keyframe, Script};

/// What the layer plays (from the name it was loaded under).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Mode {
    #[default]
    Ext,
    Fb,
    Htc,
}

impl Mode {
    pub fn from_layer_name(name: &str) -> Mode {
        if name.ends_with("_fb") {
            Mode::Fb
        } else if name.ends_with("_htc") {
            Mode::Htc
        } else {
            Mode::Ext
        }
    }
}

/// The next layer's (or the runtime's) functions the layer calls.
#[derive(Clone, Copy)]
pub struct Next {
    pub get_system_properties: pfn::GetSystemProperties,
    pub suggest_bindings: pfn::SuggestInteractionProfileBindings,
    pub create_action_space: pfn::CreateActionSpace,
    pub create_reference_space: pfn::CreateReferenceSpace,
    pub get_action_state_pose: pfn::GetActionStatePose,
    pub locate_space: pfn::LocateSpace,
    pub string_to_path: pfn::StringToPath,
    pub destroy_space: pfn::DestroySpace,
    pub create_action: pfn::CreateAction,
    pub destroy_action: pfn::DestroyAction,
    pub sync_actions: pfn::SyncActions,
    pub get_action_state_boolean: pfn::GetActionStateBoolean,
    pub get_action_state_float: pfn::GetActionStateFloat,
    pub get_action_state_vector2f: pfn::GetActionStateVector2f,
    pub get_current_interaction_profile: pfn::GetCurrentInteractionProfile,
    pub poll_event: pfn::PollEvent,
    pub wait_frame: pfn::WaitFrame,
    pub destroy_session: pfn::DestroySession,
}

/// A scripted action's state as of the last `xrSyncActions`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Synced {
    pub value: ActionValue,
    pub changed: bool,
    pub last_change: sys::Time,
}

/// A space of the app's `avatar_grip` action (a hand's) or of an
/// `avatar_tracker_<role>` action (a tracker's).
#[derive(Debug, Clone, Copy)]
pub struct GripSpace {
    pub space: sys::Space,
    /// 0 left, 1 right (its subaction path), 2 + a tracker's role index.
    pub device: usize,
    pub session: sys::Session,
}

#[derive(Default)]
pub struct State {
    pub mode: Mode,
    pub next_gipa: Option<pfn::GetInstanceProcAddr>,
    pub next: Option<Next>,
    pub gaze_pose_path: Option<sys::Path>,
    /// Actions the app bound to the EXT gaze pose.
    pub gaze_actions: Vec<sys::Action>,
    /// The spaces the layer made for those actions (VIEW reference spaces).
    pub gaze_spaces: Vec<sys::Space>,
    /// Per-eye trackers (FB, face, HTC): handle → a VIEW space of their session.
    pub trackers: Vec<(u64, sys::Space)>,
    /// `XR_HTC_facial_tracking`'s trackers: handle → what each observes.
    pub facial: Vec<(u64, sys::FacialTrackingTypeHTC)>,
    pub next_handle: u64,
    pub script: Option<Script>,
    /// The first queried time: the script's zero.
    pub t0: Option<sys::Time>,
    /// The keyframe of the last query (HTC's openness call has no time).
    pub last_key: Option<Keyframe>,
    /// The time of the last query.
    pub last_time: Option<sys::Time>,
    pub instance: Option<sys::Instance>,
    /// `/user/hand/left`, `/user/hand/right`.
    pub hand_paths: [sys::Path; 2],
    /// Every action the app made, by handle, with its name (the script
    /// names actions).
    pub action_names: Vec<(sys::Action, String)>,
    /// The scripted actions' states at the last `xrSyncActions`.
    pub synced: Vec<(sys::Action, Synced)>,
    pub grip_spaces: Vec<GripSpace>,
    /// A LOCAL space the layer made per session, to put the grip's
    /// scripted LOCAL pose in the app's base space.
    pub locals: Vec<(sys::Session, sys::Space)>,
    /// The last `xrWaitFrame`'s predicted display time: what the action
    /// states (whose calls have no time) are played at.
    pub frame_time: Option<sys::Time>,
    /// The session the app last synced its actions in (the profile events').
    pub last_session: Option<sys::Session>,
    /// How many of each hand's profile lines `xrPollEvent` announced.
    pub profiles_announced: [usize; 2],
    /// `/interaction_profiles/htc/vive_tracker_htcx`.
    pub tracker_profile_path: sys::Path,
    /// Per tracker device (2 + role): its role path and its persistent
    /// path (the one an event points at: made once per instance and never
    /// grown, so its elements stay where they are while the instance lives).
    pub tracker_paths: Vec<TrackerPaths>,
    /// The tracker devices `xrPollEvent` announced as connected.
    pub trackers_announced: Vec<usize>,
    /// `XR_EXT_hand_tracking` trackers the layer plays: handle, hand, session.
    pub hand_trackers: Vec<(u64, usize, sys::Session)>,
}

/// A tracker's paths as `xrEnumerateViveTrackerPathsHTCX` and its event
/// give them.
pub struct TrackerPaths(pub sys::ViveTrackerPathsHTCX);

// SAFETY: the struct's `next` is always null (set so here, never written),
// so it holds no pointer another thread could race on.
unsafe impl Send for TrackerPaths {}

/// A facial tracker's script now: its weights by index, the eyes'
/// openness and the sample's own time.
pub struct HtcFaceNow {
    pub weights: Vec<(usize, f32)>,
    pub open: [f32; 2],
    pub sampled: sys::Time,
}

static STATE: Mutex<Option<State>> = Mutex::new(None);

/// Runs `f` on the layer's state (made on first use).
pub fn with_state<T>(f: impl FnOnce(&mut State) -> T) -> T {
    let mut guard = STATE.lock().unwrap_or_else(|p| p.into_inner());
    f(guard.get_or_insert_with(State::default))
}

/// Looks up `name` through the next layer.
fn load<T: Copy>(
    gipa: pfn::GetInstanceProcAddr,
    instance: sys::Instance,
    name: &[u8],
) -> Result<T, sys::Result> {
    let mut f: Option<pfn::VoidFunction> = None;
    // SAFETY: `name` is NUL-terminated; `f` lives through the call.
    let r = unsafe { gipa(instance, name.as_ptr().cast(), &mut f) };
    match f {
        Some(f) if r.into_raw() >= 0 => {
            // SAFETY: the function named has the type `T` declares (OpenXR's own signature).
            Ok(unsafe { std::mem::transmute_copy::<pfn::VoidFunction, T>(&f) })
        }
        _ => Err(sys::Result::ERROR_FUNCTION_UNSUPPORTED),
    }
}

impl State {
    /// After the instance is made: the next layer's functions, the gaze
    /// pose's path and the script.
    pub fn connect(
        instance: sys::Instance,
        gipa: pfn::GetInstanceProcAddr,
    ) -> Result<(), sys::Result> {
        let next = Next {
            get_system_properties: load(gipa, instance, b"xrGetSystemProperties\0")?,
            suggest_bindings: load(gipa, instance, b"xrSuggestInteractionProfileBindings\0")?,
            create_action_space: load(gipa, instance, b"xrCreateActionSpace\0")?,
            create_reference_space: load(gipa, instance, b"xrCreateReferenceSpace\0")?,
            get_action_state_pose: load(gipa, instance, b"xrGetActionStatePose\0")?,
            locate_space: load(gipa, instance, b"xrLocateSpace\0")?,
            string_to_path: load(gipa, instance, b"xrStringToPath\0")?,
            destroy_space: load(gipa, instance, b"xrDestroySpace\0")?,
            create_action: load(gipa, instance, b"xrCreateAction\0")?,
            destroy_action: load(gipa, instance, b"xrDestroyAction\0")?,
            sync_actions: load(gipa, instance, b"xrSyncActions\0")?,
            get_action_state_boolean: load(gipa, instance, b"xrGetActionStateBoolean\0")?,
            get_action_state_float: load(gipa, instance, b"xrGetActionStateFloat\0")?,
            get_action_state_vector2f: load(gipa, instance, b"xrGetActionStateVector2f\0")?,
            get_current_interaction_profile: load(
                gipa,
                instance,
                b"xrGetCurrentInteractionProfile\0",
            )?,
            poll_event: load(gipa, instance, b"xrPollEvent\0")?,
            wait_frame: load(gipa, instance, b"xrWaitFrame\0")?,
            destroy_session: load(gipa, instance, b"xrDestroySession\0")?,
        };
        let mut path = sys::Path::NULL;
        // SAFETY: a valid instance; the path string is NUL-terminated.
        let r = unsafe {
            (next.string_to_path)(
                instance,
                c"/user/eyes_ext/input/gaze_ext/pose".as_ptr(),
                &mut path,
            )
        };
        if r.into_raw() < 0 {
            return Err(r);
        }
        let mut hand_paths = [sys::Path::NULL; 2];
        for (slot, name) in hand_paths
            .iter_mut()
            .zip([c"/user/hand/left", c"/user/hand/right"])
        {
            // SAFETY: a valid instance; the path string is NUL-terminated.
            let r = unsafe { (next.string_to_path)(instance, name.as_ptr(), slot) };
            if r.into_raw() < 0 {
                return Err(r);
            }
        }
        let path_of = |text: &str| -> Result<sys::Path, sys::Result> {
            let c = std::ffi::CString::new(text).map_err(|_| sys::Result::ERROR_PATH_INVALID)?;
            let mut path = sys::Path::NULL;
            // SAFETY: a valid instance; the path string is NUL-terminated.
            let r = unsafe { (next.string_to_path)(instance, c.as_ptr(), &mut path) };
            if r.into_raw() < 0 {
                return Err(r);
            }
            Ok(path)
        };
        let tracker_profile_path = path_of("/interaction_profiles/htc/vive_tracker_htcx")?;
        let mut tracker_paths = Vec::new();
        for role in gazexr_core::avatar::TRACKER_ROLES {
            tracker_paths.push(TrackerPaths(sys::ViveTrackerPathsHTCX {
                ty: sys::ViveTrackerPathsHTCX::TYPE,
                next: std::ptr::null_mut(),
                persistent_path: path_of(&format!("/devices/gazexr/tracker_{role}"))?,
                role_path: path_of(&format!("/user/vive_tracker_htcx/role/{role}"))?,
            }));
        }
        let script = match std::env::var("GAZEXR_EYE_SCRIPT") {
            Ok(file) => {
                let text = std::fs::read_to_string(&file).map_err(|e| {
                    eprintln!("gazexr eye-tracker layer: cannot read {file}: {e}");
                    sys::Result::ERROR_INITIALIZATION_FAILED
                })?;
                Some(Script::parse(&text).map_err(|e| {
                    eprintln!("gazexr eye-tracker layer: {file}: {e}");
                    sys::Result::ERROR_INITIALIZATION_FAILED
                })?)
            }
            Err(_) => None,
        };
        with_state(|s| {
            s.next_gipa = Some(gipa);
            s.next = Some(next);
            s.gaze_pose_path = Some(path);
            s.script = script;
            s.next_handle = 0x6a7e_0000;
            s.instance = Some(instance);
            s.hand_paths = hand_paths;
            s.tracker_profile_path = tracker_profile_path;
            s.tracker_paths = tracker_paths;
            s.trackers_announced.clear();
            s.hand_trackers.clear();
            // A new instance (the app's reconnect): the old one's handles are
            // gone, and the runtime may hand their values out again.
            s.action_names.clear();
            s.synced.clear();
            s.grip_spaces.clear();
            s.locals.clear();
            s.last_session = None;
        });
        Ok(())
    }

    /// Seconds from the first queried time (which it becomes, the first time) to `time`.
    fn script_s(&mut self, time: sys::Time) -> f64 {
        let t0 = *self.t0.get_or_insert_with(|| {
            // Tests line the app's frame log up with the script by this.
            eprintln!(
                "gazexr eye-tracker layer: script time 0 is runtime time {} ns",
                time.as_nanos()
            );
            time
        });
        (time.as_nanos() - t0.as_nanos()) as f64 * 1e-9
    }

    /// Script seconds `t_s` as a runtime time.
    fn runtime_time(&self, t_s: f64) -> sys::Time {
        let t0 = self.t0.map_or(0, |t| t.as_nanos());
        sys::Time::from_nanos(t0 + (t_s * 1e9).round() as i64)
    }

    /// The script's time at the current frame; `None` without a script or a frame.
    pub fn frame_s(&mut self) -> Option<f64> {
        self.script.as_ref()?;
        let time = self.frame_time?;
        Some(self.script_s(time))
    }

    /// After the app's `xrSyncActions`: each scripted action's state at
    /// the current frame, changed where it differs from the last sync's
    /// (the first time, from the kind's rest value).
    pub fn sync(&mut self) {
        // Without controller lines the clock is left to the gaze's first query.
        if self
            .script
            .as_ref()
            .is_none_or(|s| s.action_keys.is_empty())
        {
            return;
        }
        let Some(t_s) = self.frame_s() else {
            return;
        };
        let Some(script) = self.script.as_ref() else {
            return;
        };
        let mut synced = Vec::new();
        for (action, name) in &self.action_names {
            let Some(key) = script.action_at(name, t_s) else {
                continue;
            };
            let before = self
                .synced
                .iter()
                .find(|(a, _)| a == action)
                .map(|(_, s)| *s);
            let rest = match key.value {
                ActionValue::Button(_) => ActionValue::Button(false),
                ActionValue::Axis(_) => ActionValue::Axis(0.0),
                ActionValue::Stick(_) => ActionValue::Stick([0.0; 2]),
            };
            let changed = before.map_or(rest, |b| b.value) != key.value;
            let last_change = match before {
                Some(b) if !changed => b.last_change,
                _ => self.runtime_time(key.t_s),
            };
            synced.push((
                *action,
                Synced {
                    value: key.value,
                    changed,
                    last_change,
                },
            ));
        }
        self.synced = synced;
    }

    /// A scripted action's state as of the last sync; `None`: the runtime's.
    pub fn action_state(&self, action: sys::Action) -> Option<Synced> {
        self.synced
            .iter()
            .find(|(a, _)| *a == action)
            .map(|(_, s)| *s)
    }

    /// The name the app gave `action`.
    pub fn action_name(&self, action: sys::Action) -> Option<&str> {
        self.action_names
            .iter()
            .find(|(a, _)| *a == action)
            .map(|(_, n)| n.as_str())
    }

    /// Device `device`'s scripted grip at `time`: `None` where the script
    /// has none yet (the runtime's), `Some(None)` while lost.
    pub fn grip_at(&mut self, device: usize, time: sys::Time) -> Option<Option<GripPose>> {
        self.script.as_ref()?.grip_keys.get(device)?.first()?;
        let t_s = self.script_s(time);
        self.script.as_ref()?.grip_at(device, t_s)
    }

    /// Hand `hand`'s scripted wrist at `time`, as [`Self::grip_at`].
    pub fn wrist_at(&mut self, hand: usize, time: sys::Time) -> Option<Option<GripPose>> {
        self.script.as_ref()?.hand_keys.get(hand)?.first()?;
        let t_s = self.script_s(time);
        self.script.as_ref()?.hand_at(hand, t_s)
    }

    /// Whether the script plays hand joints.
    pub fn plays_hands(&self) -> bool {
        self.script
            .as_ref()
            .is_some_and(|s| s.hand_keys.iter().any(|k| !k.is_empty()))
    }

    /// The tracker devices connected at the current frame (their first
    /// line's time passed), in role order.
    pub fn trackers_connected(&mut self) -> Vec<usize> {
        let Some(t_s) = self.frame_s() else {
            return Vec::new();
        };
        let Some(script) = self.script.as_ref() else {
            return Vec::new();
        };
        (2..crate::script::DEVICES)
            .filter(|d| script.connects_at(*d).is_some_and(|t| t <= t_s))
            .collect()
    }

    /// A tracker connected since the last call, not announced yet: its
    /// paths, for one `XrEventDataViveTrackerConnectedHTCX`.
    pub fn tracker_event_due(&mut self) -> Option<*mut sys::ViveTrackerPathsHTCX> {
        let device = self
            .trackers_connected()
            .into_iter()
            .find(|d| !self.trackers_announced.contains(d))?;
        self.trackers_announced.push(device);
        let paths = self.tracker_paths.get_mut(device - 2)?;
        Some(&mut paths.0 as *mut sys::ViveTrackerPathsHTCX)
    }

    /// The hand (0, 1) of a top-level user path.
    pub fn hand_of(&self, path: sys::Path) -> Option<usize> {
        (path != sys::Path::NULL)
            .then(|| self.hand_paths.iter().position(|p| *p == path))
            .flatten()
    }

    /// Hand `hand`'s scripted profile at the current frame.
    pub fn profile_now(&mut self, hand: usize) -> Option<String> {
        self.script.as_ref()?.profile_keys.get(hand)?.first()?;
        let t_s = self.frame_s()?;
        self.script
            .as_ref()?
            .profile_at(hand, t_s)
            .map(str::to_string)
    }

    /// Whether a profile line came into force since the last call (one
    /// `XrEventDataInteractionProfileChanged` per call that says so).
    pub fn profile_event_due(&mut self) -> bool {
        if self
            .script
            .as_ref()
            .is_none_or(|s| s.profile_keys.iter().all(Vec::is_empty))
        {
            return false;
        }
        let Some(t_s) = self.frame_s() else {
            return false;
        };
        let Some(script) = self.script.as_ref() else {
            return false;
        };
        for h in 0..2 {
            let due = script.profile_keys[h]
                .iter()
                .filter(|(t, _)| *t <= t_s)
                .count();
            if due > self.profiles_announced[h] {
                self.profiles_announced[h] = due;
                return true;
            }
        }
        false
    }

    /// The keyframe in force at `time`, and the sample's own time.
    pub fn key_at(&mut self, time: sys::Time) -> Option<(Keyframe, sys::Time)> {
        self.script.as_ref()?;
        let t_s = self.script_s(time);
        let script = self.script.as_ref()?;
        let sampled = sys::Time::from_nanos(time.as_nanos() - (script.lag_s * 1e9) as i64);
        let key = script.at(t_s);
        self.last_key = Some(key);
        self.last_time = Some(time);
        Some((key, sampled))
    }

    /// The scripted face weights in force at `time`.
    pub fn face_at(&mut self, time: sys::Time) -> Vec<(usize, f32)> {
        if self.script.is_none() {
            return Vec::new();
        }
        let t_s = self.script_s(time);
        self.script
            .as_ref()
            .map_or_else(Vec::new, |s| s.face_at(t_s).to_vec())
    }

    /// The scripted HTC weights of `kind` in force at `time`; `None` without a script.
    pub fn htc_face_at(
        &mut self,
        time: sys::Time,
        kind: sys::FacialTrackingTypeHTC,
    ) -> Option<HtcFaceNow> {
        let (key, sampled) = self.key_at(time)?;
        let t_s = self.script_s(time);
        let script = self.script.as_ref()?;
        let keys = if kind == sys::FacialTrackingTypeHTC::EYE_DEFAULT {
            &script.htc_eye_keys
        } else {
            &script.htc_lip_keys
        };
        Some(HtcFaceNow {
            weights: weights_at(keys, t_s).to_vec(),
            open: key.open,
            sampled,
        })
    }

    pub fn new_handle(&mut self) -> u64 {
        self.next_handle += 1;
        self.next_handle
    }
}

/// `base_from_view ∘ view_from_gaze` as an OpenXR pose.
pub fn compose(base_from_view: &sys::Posef, gaze: &GazePose) -> sys::Posef {
    let o = base_from_view.orientation;
    let p = base_from_view.position;
    let rotation = Quat::from_xyzw(o.x, o.y, o.z, o.w);
    let position = Vec3::new(p.x, p.y, p.z) + rotation * gaze.position;
    let orientation = (rotation * gaze.orientation).normalize();
    sys::Posef {
        orientation: sys::Quaternionf {
            x: orientation.x,
            y: orientation.y,
            z: orientation.z,
            w: orientation.w,
        },
        position: sys::Vector3f {
            x: position.x,
            y: position.y,
            z: position.z,
        },
    }
}

/// `pose` as an OpenXR pose.
pub fn xr_pose(position: Vec3, orientation: Quat) -> sys::Posef {
    sys::Posef {
        orientation: sys::Quaternionf {
            x: orientation.x,
            y: orientation.y,
            z: orientation.z,
            w: orientation.w,
        },
        position: sys::Vector3f {
            x: position.x,
            y: position.y,
            z: position.z,
        },
    }
}

/// `base_from_local⁻¹ ∘ local_from_grip`: the LOCAL grip pose in the base
/// that `local_from_base` locates.
pub fn grip_in_base(local_from_base: &sys::Posef, grip: &GripPose) -> sys::Posef {
    let o = local_from_base.orientation;
    let p = local_from_base.position;
    let rotation = Quat::from_xyzw(o.x, o.y, o.z, o.w).normalize();
    let inverse = rotation.inverse();
    let position = inverse * (grip.position - Vec3::new(p.x, p.y, p.z));
    xr_pose(position, (inverse * grip.orientation).normalize())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_grip_put_in_a_base_is_the_scripted_local_pose_again() {
        let grip = GripPose {
            position: Vec3::new(0.1, 1.2, -0.4),
            orientation: Quat::from_rotation_x(0.3),
        };
        let local_from_base = xr_pose(Vec3::new(0.5, -1.0, 2.0), Quat::from_rotation_y(1.1));
        let in_base = grip_in_base(&local_from_base, &grip);
        let o = in_base.orientation;
        let back = compose(
            &local_from_base,
            &GazePose {
                position: Vec3::new(in_base.position.x, in_base.position.y, in_base.position.z),
                orientation: Quat::from_xyzw(o.x, o.y, o.z, o.w),
            },
        );
        let p = back.position;
        assert!((Vec3::new(p.x, p.y, p.z) - grip.position).length() < 1e-6);
        let q = back.orientation;
        assert!(Quat::from_xyzw(q.x, q.y, q.z, q.w).angle_between(grip.orientation) < 1e-5);
    }
}
