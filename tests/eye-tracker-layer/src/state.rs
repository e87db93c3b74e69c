//! The layer's one state: the next layer's functions, what the app bound to
//! the gaze, the spaces and trackers the layer made, and the script.

use std::sync::Mutex;

use glam::{Quat, Vec3};
use openxr_sys as sys;
use openxr_sys::pfn;

use crate::script::{weights_at, GazePose, Keyframe, Script};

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
}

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
        });
        Ok(())
    }

    /// Seconds from the first queried time (which it becomes, the first time) to `time`.
    fn script_s(&mut self, time: sys::Time) -> f64 {
        let t0 = *self.t0.get_or_insert(time);
        (time.as_nanos() - t0.as_nanos()) as f64 * 1e-9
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
