//! A test-only OpenXR API layer that plays an eye tracker over a runtime
//! without one (Monado's simulated HMD in CI), so `gazexr headset` runs its
//! real OpenXR gaze code against scripted eyes.
//!
//! What it plays depends on the name it is loaded under (one manifest per name):
//! - `..._ext`: `XR_EXT_eye_gaze_interaction` (the runtime's own extension):
//!   the system property says there is a tracker, the gaze action is active,
//!   and its space locates at the scripted combined gaze, with the sample time;
//! - `..._fb`: also `XR_FB_eye_tracking_social` (per-eye gaze) and
//!   `XR_FB_face_tracking2` (eyes-closed weights), which the layer provides itself;
//! - `..._htc`: also `XR_HTC_eye_tracker` (per-eye gaze and openness) and
//!   `XR_HTC_facial_tracking` (an eye and a lip facial tracker, both
//!   reported supported).
//!
//! `face T IDX VALUE ...` lines set `XR_FB_face_tracking2` weights from `T`
//! on (by `XrFaceExpression2FB` index; the eyes-closed ones come from the
//! openness). `htc-eye T IDX VALUE ...` and `htc-lip T IDX VALUE ...` set
//! `XR_HTC_facial_tracking`'s eye weights (by `XrEyeExpressionHTC` index)
//! and lip weights (by `XrLipExpressionHTC` index) from `T` on, each part
//! apart, the others 0 (a line with no pairs: all 0); the eye blinks
//! (`LEFT_BLINK` 0, `RIGHT_BLINK` 2) are `1 − openness` unless the line
//! gives them. The weights are the script's at the struct's `sampleTime`
//! (the time asked), else at the last gaze query. The script (`GAZEXR_EYE_SCRIPT`, a text file) holds `ipd M`, `lag S` and
//! keyframe lines `T AZ_DEG EL_DEG DIST_M OPEN_L OPEN_R`: from `T` seconds
//! after the first gaze query, the operator fixates the point at azimuth
//! `AZ` (+ = left), elevation `EL` (+ = up) and distance `DIST` (`inf`:
//! far) from between the eyes, each eye open by `OPEN`. A closed eye
//! (openness < 0.5) looks 40° down, still reported valid by the per-eye
//! extensions (as trackers do mid-blink); the combined pose is then not tracked.
//!
//! In every mode the script also plays the hands' controllers (Monado's
//! simulated ones are static, their buttons never pressed):
//! - `button T ACTION 0|1`, `axis T ACTION VALUE`, `stick T ACTION X Y`:
//!   from `T` on, `xrGetActionStateBoolean`/`Float`/`Vector2f` of the action
//!   the app named `ACTION` (at `xrCreateAction`) answer that value, active,
//!   whatever the runtime bound (so they answer for a scripted profile the
//!   runtime has no device of), `changedSinceLastSync` against the last
//!   `xrSyncActions` (the first time, against 0), `lastChangeTime` the
//!   line's time. The states are the script's at the last `xrWaitFrame`'s
//!   predicted display time, taken at `xrSyncActions` (whichever sets are
//!   synced). Before an action's first line, and for an action no line
//!   names, the runtime answers (as it does a call of another type than
//!   the line's).
//! - `grip T HAND X Y Z [QX QY QZ QW]` (`HAND` `left` or `right`): from `T`
//!   on, a space of the action named `avatar_grip` with that hand's
//!   subaction path locates (`xrLocateSpace` with it as `space`, in any
//!   base) at that pose in LOCAL (identity orientation without the
//!   quaternion), tracked, with zero velocities (an `XrSpaceVelocity` in
//!   the chain); `grip T HAND lost`: from `T` on, not located (flags 0).
//!   The layer locates the base in a LOCAL space of its own per session;
//!   a base it cannot locate leaves the grip not located.
//! - `profile T HAND PATH`: from `T` on, `xrGetCurrentInteractionProfile`
//!   for the hand answers `PATH` (e.g.
//!   `/interaction_profiles/oculus/touch_controller`); `xrPollEvent` gives
//!   one `XrEventDataInteractionProfileChanged` once a line is in force.
//! - `tracker T ROLE X Y Z [QX QY QZ QW]` and `tracker T ROLE lost`: the
//!   layer provides `XR_HTCX_vive_tracker_interaction` itself (in every
//!   mode; Monado 25 lacks it): a tracker with `ROLE` (`waist`,
//!   `left_foot`, ...) connects at its first line's time (in
//!   `xrEnumerateViveTrackerPathsHTCX` from then, and one
//!   `XrEventDataViveTrackerConnectedHTCX` from `xrPollEvent`), and a space
//!   of the action named `avatar_tracker_<ROLE>` locates as a `grip` line's.
//!   The tracker profile's suggested bindings are kept from the runtime
//!   (which would refuse their paths); its inputs play by action name.
//! - `hand T HAND X Y Z [QX QY QZ QW]` and `hand T HAND lost`: with any such
//!   line the layer plays `XR_EXT_hand_tracking` (the system supports it,
//!   its own hand trackers): from `T`, joint `j` (`XrHandJointEXT` order)
//!   of that hand locates `j` cm along the wrist pose's −z, turned as it,
//!   tracked; before the hand's first line and while lost, not active.
//!
//! The script's clock starts at the first time anything scripted is asked
//! at (a gaze or grip location's time, a sync's frame time); the layer
//! prints that runtime time to stderr (`script time 0 is runtime time N ns`)
//! so a test can line a frame log up with the script.

mod script;
mod state;

use std::ffi::{c_char, CStr};

use gazexr_xr_htc as htc;
use openxr_sys as sys;
use openxr_sys::pfn;

use state::{with_state, Mode, State};

/// The loader's entry point: this layer's two functions.
///
/// # Safety
/// Called by the OpenXR loader with valid pointers.
#[no_mangle]
pub unsafe extern "system" fn xrNegotiateLoaderApiLayerInterface(
    loader_info: *const sys::NegotiateLoaderInfo,
    layer_name: *const c_char,
    request: *mut sys::NegotiateApiLayerRequest,
) -> sys::Result {
    if loader_info.is_null() || request.is_null() || layer_name.is_null() {
        return sys::Result::ERROR_INITIALIZATION_FAILED;
    }
    // SAFETY: checked non-null; the loader's info struct, valid for reading.
    let info = unsafe { &*loader_info };
    let speaks_v1 = info.min_interface_version <= 1 && info.max_interface_version >= 1;
    if info.struct_type != sys::NegotiateLoaderInfo::TYPE || !speaks_v1 {
        return sys::Result::ERROR_INITIALIZATION_FAILED;
    }
    // SAFETY: the loader passes a NUL-terminated name.
    let name = unsafe { CStr::from_ptr(layer_name) }.to_string_lossy();
    let mode = Mode::from_layer_name(&name);
    with_state(|s| s.mode = mode);
    // SAFETY: the loader's request struct, valid for writing.
    let request = unsafe { &mut *request };
    request.layer_interface_version = 1;
    request.layer_api_version = info.max_api_version;
    request.get_instance_proc_addr = Some(get_instance_proc_addr);
    request.create_api_layer_instance = Some(create_api_layer_instance);
    sys::Result::SUCCESS
}

/// The extensions this layer provides itself in `mode` (not passed down).
fn own_extensions(mode: Mode) -> &'static [&'static str] {
    match mode {
        Mode::Ext => &[TRACKERS],
        Mode::Fb => &[
            "XR_FB_eye_tracking_social",
            "XR_FB_face_tracking2",
            TRACKERS,
        ],
        Mode::Htc => &[htc::EXTENSION_NAME, "XR_HTC_facial_tracking", TRACKERS],
    }
}

/// The Vive trackers' extension, played in every mode.
const TRACKERS: &str = "XR_HTCX_vive_tracker_interaction";

unsafe extern "system" fn create_api_layer_instance(
    info: *const sys::InstanceCreateInfo,
    layer_info: *const sys::ApiLayerCreateInfo,
    instance: *mut sys::Instance,
) -> sys::Result {
    // SAFETY: the loader passes valid create infos or null; the next-info chain is its own.
    let (Some(info), Some(layer_info)) = (unsafe { info.as_ref() }, unsafe { layer_info.as_ref() })
    else {
        return sys::Result::ERROR_INITIALIZATION_FAILED;
    };
    // SAFETY: as above: the loader's chain, valid while the call lasts, or null.
    let Some(next) = (unsafe { layer_info.next_info.as_ref() }) else {
        return sys::Result::ERROR_INITIALIZATION_FAILED;
    };
    let (Some(next_gipa), Some(next_create)) = (
        next.next_get_instance_proc_addr,
        next.next_create_api_layer_instance,
    ) else {
        return sys::Result::ERROR_INITIALIZATION_FAILED;
    };
    let mode = with_state(|s| s.mode);
    let own = own_extensions(mode);
    let names: &[*const c_char] = if info.enabled_extension_count == 0 {
        &[]
    } else {
        // SAFETY: `enabled_extension_names` holds `enabled_extension_count` C strings.
        unsafe {
            std::slice::from_raw_parts(
                info.enabled_extension_names,
                info.enabled_extension_count as usize,
            )
        }
    };
    let passed: Vec<*const c_char> = names
        .iter()
        .copied()
        // SAFETY: each entry is a NUL-terminated extension name.
        .filter(|n| !own.contains(&unsafe { CStr::from_ptr(*n) }.to_string_lossy().as_ref()))
        .collect();
    let mut down = *info;
    down.enabled_extension_count = passed.len() as u32;
    down.enabled_extension_names = passed.as_ptr();
    let mut down_layer = *layer_info;
    down_layer.next_info = next.next;
    // SAFETY: the next layer's own create function, with infos that outlive the call.
    let result = unsafe { next_create(&down, &down_layer, instance) };
    if result.into_raw() < 0 {
        return result;
    }
    // SAFETY: the runtime wrote the new instance.
    let instance = unsafe { *instance };
    match State::connect(instance, next_gipa) {
        Ok(()) => {
            eprintln!("gazexr eye-tracker layer: playing {mode:?} over the runtime");
            sys::Result::SUCCESS
        }
        Err(r) => r,
    }
}

unsafe extern "system" fn get_instance_proc_addr(
    instance: sys::Instance,
    name: *const c_char,
    function: *mut Option<pfn::VoidFunction>,
) -> sys::Result {
    if name.is_null() || function.is_null() {
        return sys::Result::ERROR_VALIDATION_FAILURE;
    }
    // SAFETY: the caller's NUL-terminated function name.
    let wanted = unsafe { CStr::from_ptr(name) }.to_bytes();
    let mode = with_state(|s| s.mode);
    if let Some(own) = hooks::find(wanted, mode) {
        // SAFETY: `function` is the caller's output slot.
        unsafe { *function = Some(own) };
        return sys::Result::SUCCESS;
    }
    let Some(next) = with_state(|s| s.next_gipa) else {
        // SAFETY: as above.
        unsafe { *function = None };
        return sys::Result::ERROR_HANDLE_INVALID;
    };
    // SAFETY: the next layer's own lookup, with the caller's arguments.
    unsafe { next(instance, name, function) }
}

mod hooks;
