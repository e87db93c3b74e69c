//! The functions the layer answers itself; everything else goes down.

use std::ffi::c_void;
use std::ptr;

use gazexr_xr_htc as htc;
use openxr_sys as sys;
use openxr_sys::pfn;
use openxr_sys::Handle as _;

use crate::script::ActionValue;
use crate::state::{compose, grip_in_base, with_state, GripSpace, HtcFaceNow, Mode, Next};

/// This layer's own function for `name` in `mode`, if it has one.
pub fn find(name: &[u8], mode: Mode) -> Option<pfn::VoidFunction> {
    macro_rules! own {
        ($f:expr, $t:ty) => {
            // SAFETY: a function pointer cast to the loader's generic function
            // type; the caller casts it back to the type `name` has.
            Some(unsafe { std::mem::transmute::<$t, pfn::VoidFunction>($f) })
        };
    }
    match (name, mode) {
        (b"xrGetInstanceProcAddr", _) => {
            own!(crate::get_instance_proc_addr, pfn::GetInstanceProcAddr)
        }
        (b"xrGetSystemProperties", _) => own!(get_system_properties, pfn::GetSystemProperties),
        (b"xrSuggestInteractionProfileBindings", _) => {
            own!(suggest_bindings, pfn::SuggestInteractionProfileBindings)
        }
        (b"xrCreateActionSpace", _) => own!(create_action_space, pfn::CreateActionSpace),
        (b"xrGetActionStatePose", _) => own!(get_action_state_pose, pfn::GetActionStatePose),
        (b"xrLocateSpace", _) => own!(locate_space, pfn::LocateSpace),
        (b"xrDestroySpace", _) => own!(destroy_space, pfn::DestroySpace),
        (b"xrCreateAction", _) => own!(create_action, pfn::CreateAction),
        (b"xrDestroyAction", _) => own!(destroy_action, pfn::DestroyAction),
        (b"xrSyncActions", _) => own!(sync_actions, pfn::SyncActions),
        (b"xrGetActionStateBoolean", _) => {
            own!(get_action_state_boolean, pfn::GetActionStateBoolean)
        }
        (b"xrGetActionStateFloat", _) => own!(get_action_state_float, pfn::GetActionStateFloat),
        (b"xrGetActionStateVector2f", _) => {
            own!(get_action_state_vector2f, pfn::GetActionStateVector2f)
        }
        (b"xrGetCurrentInteractionProfile", _) => {
            own!(
                get_current_interaction_profile,
                pfn::GetCurrentInteractionProfile
            )
        }
        (b"xrPollEvent", _) => own!(poll_event, pfn::PollEvent),
        (b"xrEnumerateViveTrackerPathsHTCX", _) => {
            own!(enumerate_tracker_paths, pfn::EnumerateViveTrackerPathsHTCX)
        }
        (b"xrCreateHandTrackerEXT", _) if with_state(|s| s.plays_hands()) => {
            own!(create_hand_tracker, pfn::CreateHandTrackerEXT)
        }
        (b"xrDestroyHandTrackerEXT", _) if with_state(|s| s.plays_hands()) => {
            own!(destroy_hand_tracker, pfn::DestroyHandTrackerEXT)
        }
        (b"xrLocateHandJointsEXT", _) if with_state(|s| s.plays_hands()) => {
            own!(locate_hand_joints, pfn::LocateHandJointsEXT)
        }
        (b"xrWaitFrame", _) => own!(wait_frame, pfn::WaitFrame),
        (b"xrDestroySession", _) => own!(destroy_session, pfn::DestroySession),
        (b"xrCreateEyeTrackerFB", Mode::Fb) => own!(create_eye_tracker_fb, pfn::CreateEyeTrackerFB),
        (b"xrDestroyEyeTrackerFB", Mode::Fb) => {
            own!(destroy_eye_tracker_fb, pfn::DestroyEyeTrackerFB)
        }
        (b"xrGetEyeGazesFB", Mode::Fb) => own!(get_eye_gazes_fb, pfn::GetEyeGazesFB),
        (b"xrCreateFaceTracker2FB", Mode::Fb) => {
            own!(create_face_tracker2, pfn::CreateFaceTracker2FB)
        }
        (b"xrDestroyFaceTracker2FB", Mode::Fb) => {
            own!(destroy_face_tracker2, pfn::DestroyFaceTracker2FB)
        }
        (b"xrGetFaceExpressionWeights2FB", Mode::Fb) => {
            own!(get_face_weights2, pfn::GetFaceExpressionWeights2FB)
        }
        (b"xrCreateEyeTrackerHTC", Mode::Htc) => {
            own!(create_eye_tracker_htc, htc::CreateEyeTracker)
        }
        (b"xrDestroyEyeTrackerHTC", Mode::Htc) => {
            own!(destroy_eye_tracker_htc, htc::DestroyEyeTracker)
        }
        (b"xrGetEyeGazeDataHTC", Mode::Htc) => own!(get_eye_gaze_htc, htc::GetEyeGazeData),
        (b"xrGetEyeGeometricDataHTC", Mode::Htc) => {
            own!(get_eye_geometric_htc, htc::GetEyeGeometricData)
        }
        (b"xrCreateFacialTrackerHTC", Mode::Htc) => {
            own!(create_facial_tracker_htc, pfn::CreateFacialTrackerHTC)
        }
        (b"xrDestroyFacialTrackerHTC", Mode::Htc) => {
            own!(destroy_facial_tracker_htc, pfn::DestroyFacialTrackerHTC)
        }
        (b"xrGetFacialExpressionsHTC", Mode::Htc) => {
            own!(get_facial_expressions_htc, pfn::GetFacialExpressionsHTC)
        }
        _ => None,
    }
}

fn next() -> Result<Next, sys::Result> {
    with_state(|s| s.next).ok_or(sys::Result::ERROR_INSTANCE_LOST)
}

/// The next chain of an output struct, walked as `XrBaseOutStructure`s.
///
/// # Safety
/// `first` is null or a well-formed OpenXR output chain.
unsafe fn each_in_chain(first: *mut c_void, mut f: impl FnMut(*mut sys::BaseOutStructure)) {
    let mut at = first as *mut sys::BaseOutStructure;
    while !at.is_null() {
        f(at);
        // SAFETY: a member of a well-formed chain.
        at = unsafe { (*at).next };
    }
}

unsafe extern "system" fn get_system_properties(
    instance: sys::Instance,
    system: sys::SystemId,
    props: *mut sys::SystemProperties,
) -> sys::Result {
    let Ok(next) = next() else {
        return sys::Result::ERROR_INSTANCE_LOST;
    };
    // SAFETY: the app's arguments, passed on unchanged.
    let r = unsafe { (next.get_system_properties)(instance, system, props) };
    if r.into_raw() < 0 || props.is_null() {
        return r;
    }
    let (mode, plays_hands) = with_state(|s| (s.mode, s.plays_hands()));
    // SAFETY: the app's output chain, well formed (it just went through the runtime).
    unsafe {
        each_in_chain((*props).next, |s| match (*s).ty {
            sys::StructureType::SYSTEM_EYE_GAZE_INTERACTION_PROPERTIES_EXT => {
                (*(s as *mut sys::SystemEyeGazeInteractionPropertiesEXT))
                    .supports_eye_gaze_interaction = sys::TRUE;
            }
            sys::StructureType::SYSTEM_EYE_TRACKING_PROPERTIES_FB if mode == Mode::Fb => {
                (*(s as *mut sys::SystemEyeTrackingPropertiesFB)).supports_eye_tracking = sys::TRUE;
            }
            sys::StructureType::SYSTEM_FACE_TRACKING_PROPERTIES2_FB if mode == Mode::Fb => {
                (*(s as *mut sys::SystemFaceTrackingProperties2FB)).supports_visual_face_tracking =
                    sys::TRUE;
            }
            t if mode == Mode::Htc
                && t == htc::structure_type(htc::TYPE_SYSTEM_EYE_TRACKING_PROPERTIES) =>
            {
                (*(s as *mut htc::SystemEyeTrackingProperties)).supports_eye_tracking = sys::TRUE;
            }
            sys::StructureType::SYSTEM_HAND_TRACKING_PROPERTIES_EXT if plays_hands => {
                let props = &mut *(s as *mut sys::SystemHandTrackingPropertiesEXT);
                props.supports_hand_tracking = sys::TRUE;
            }
            sys::StructureType::SYSTEM_FACIAL_TRACKING_PROPERTIES_HTC if mode == Mode::Htc => {
                let props = &mut *(s as *mut sys::SystemFacialTrackingPropertiesHTC);
                props.support_eye_facial_tracking = sys::TRUE;
                props.support_lip_facial_tracking = sys::TRUE;
            }
            _ => {}
        });
    }
    r
}

unsafe extern "system" fn suggest_bindings(
    instance: sys::Instance,
    suggested: *const sys::InteractionProfileSuggestedBinding,
) -> sys::Result {
    let Ok(next) = next() else {
        return sys::Result::ERROR_INSTANCE_LOST;
    };
    // SAFETY: the app's suggestion, or null.
    if let Some(s) = unsafe { suggested.as_ref() } {
        let bindings: &[sys::ActionSuggestedBinding] =
            if s.count_suggested_bindings == 0 || s.suggested_bindings.is_null() {
                &[]
            } else {
                // SAFETY: the app's bindings, `count_suggested_bindings` long.
                unsafe {
                    std::slice::from_raw_parts(
                        s.suggested_bindings,
                        s.count_suggested_bindings as usize,
                    )
                }
            };
        let tracker_profile = with_state(|st| {
            for b in bindings {
                if Some(b.binding) == st.gaze_pose_path && !st.gaze_actions.contains(&b.action) {
                    st.gaze_actions.push(b.action);
                }
            }
            st.tracker_profile_path
        });
        // The layer plays the trackers' extension: the runtime, which
        // lacks it, would refuse their paths.
        if s.interaction_profile == tracker_profile && tracker_profile != sys::Path::NULL {
            return sys::Result::SUCCESS;
        }
    }
    // SAFETY: the app's arguments, passed on: the runtime keeps the bindings too.
    unsafe { (next.suggest_bindings)(instance, suggested) }
}

/// A VIEW reference space of `session`, made through the next layer.
fn view_space(next: &Next, session: sys::Session, space: *mut sys::Space) -> sys::Result {
    let info = sys::ReferenceSpaceCreateInfo {
        ty: sys::ReferenceSpaceCreateInfo::TYPE,
        next: ptr::null(),
        reference_space_type: sys::ReferenceSpaceType::VIEW,
        pose_in_reference_space: sys::Posef::IDENTITY,
    };
    // SAFETY: a valid session; `info` lives through the call, `space` is the caller's slot.
    unsafe { (next.create_reference_space)(session, &info, space) }
}

unsafe extern "system" fn create_action_space(
    session: sys::Session,
    info: *const sys::ActionSpaceCreateInfo,
    space: *mut sys::Space,
) -> sys::Result {
    let Ok(next) = next() else {
        return sys::Result::ERROR_INSTANCE_LOST;
    };
    // SAFETY: the app's create info.
    let action = unsafe { info.as_ref() }.map(|i| i.action);
    let is_gaze = with_state(|s| action.is_some_and(|a| s.gaze_actions.contains(&a)));
    if !is_gaze {
        // SAFETY: the app's arguments, passed on unchanged.
        let r = unsafe { (next.create_action_space)(session, info, space) };
        if r.into_raw() >= 0 {
            // SAFETY: the app's create info (non-null: the runtime took it);
            // the runtime wrote the new space.
            let (subaction, made) = unsafe { ((*info).subaction_path, *space) };
            note_grip_space(&next, session, action, subaction, made);
        }
        return r;
    }
    let r = view_space(&next, session, space);
    if r.into_raw() >= 0 {
        // SAFETY: the runtime wrote the new space.
        let made = unsafe { *space };
        with_state(|s| s.gaze_spaces.push(made));
    }
    r
}

/// Remembers `made` where it is a hand's space of the `avatar_grip` action,
/// with a LOCAL space of the session's to play its grip in.
fn note_grip_space(
    next: &Next,
    session: sys::Session,
    action: Option<sys::Action>,
    subaction: sys::Path,
    made: sys::Space,
) {
    let device = with_state(|s| {
        // A handle the runtime hands out again is a new space.
        s.grip_spaces.retain(|g| g.space != made);
        let name = action.and_then(|a| s.action_name(a))?;
        let device = match name.strip_prefix("avatar_tracker_") {
            Some(role) => crate::script::tracker_device(role),
            None if name == "avatar_grip" => s.hand_of(subaction),
            None => None,
        }?;
        let scripted = s
            .script
            .as_ref()
            .is_some_and(|sc| sc.grip_keys.get(device).is_some_and(|k| !k.is_empty()));
        scripted.then_some(device)
    });
    let Some(device) = device else {
        return;
    };
    if !ensure_local(next, session) {
        return;
    }
    with_state(|s| {
        s.grip_spaces.push(GripSpace {
            space: made,
            device,
            session,
        })
    });
}

/// Whether the layer has a LOCAL space of `session` (made now if not) to
/// play poses in.
fn ensure_local(next: &Next, session: sys::Session) -> bool {
    if with_state(|s| s.locals.iter().any(|(sess, _)| *sess == session)) {
        return true;
    }
    let info = sys::ReferenceSpaceCreateInfo {
        ty: sys::ReferenceSpaceCreateInfo::TYPE,
        next: ptr::null(),
        reference_space_type: sys::ReferenceSpaceType::LOCAL,
        pose_in_reference_space: sys::Posef::IDENTITY,
    };
    let mut local = sys::Space::NULL;
    // SAFETY: a valid session; `info` and `local` live through the call.
    let r = unsafe { (next.create_reference_space)(session, &info, &mut local) };
    if r.into_raw() < 0 {
        eprintln!("gazexr eye-tracker layer: no LOCAL space to play poses in: {r:?}");
        return false;
    }
    with_state(|s| s.locals.push((session, local)));
    true
}

unsafe extern "system" fn create_action(
    set: sys::ActionSet,
    info: *const sys::ActionCreateInfo,
    action: *mut sys::Action,
) -> sys::Result {
    let Ok(next) = next() else {
        return sys::Result::ERROR_INSTANCE_LOST;
    };
    // SAFETY: the app's arguments, passed on unchanged.
    let r = unsafe { (next.create_action)(set, info, action) };
    if r.into_raw() < 0 || info.is_null() || action.is_null() {
        return r;
    }
    // SAFETY: the app's create info (its name NUL-terminated, the runtime
    // checked) and the action the runtime wrote.
    let (name, made) = unsafe {
        (
            std::ffi::CStr::from_ptr((*info).action_name.as_ptr())
                .to_string_lossy()
                .into_owned(),
            *action,
        )
    };
    with_state(|s| {
        // A handle of a destroyed action's (its set's, destroyed whole) is new.
        s.action_names.retain(|(a, _)| *a != made);
        s.synced.retain(|(a, _)| *a != made);
        s.action_names.push((made, name));
    });
    r
}

unsafe extern "system" fn destroy_action(action: sys::Action) -> sys::Result {
    let Ok(next) = next() else {
        return sys::Result::ERROR_INSTANCE_LOST;
    };
    // A handle the runtime hands out again is not taken for this one.
    with_state(|s| {
        s.action_names.retain(|(a, _)| *a != action);
        s.synced.retain(|(a, _)| *a != action);
    });
    // SAFETY: the app's action, passed on.
    unsafe { (next.destroy_action)(action) }
}

unsafe extern "system" fn sync_actions(
    session: sys::Session,
    info: *const sys::ActionsSyncInfo,
) -> sys::Result {
    let Ok(next) = next() else {
        return sys::Result::ERROR_INSTANCE_LOST;
    };
    // SAFETY: the app's arguments, passed on unchanged.
    let r = unsafe { (next.sync_actions)(session, info) };
    if r.into_raw() >= 0 {
        // Every scripted action plays, whichever sets the app synced: the
        // app under test has one.
        with_state(|s| {
            s.last_session = Some(session);
            s.sync();
        });
    }
    r
}

/// The scripted state of the action `info` asks for, as of the last sync.
///
/// # Safety
/// `info` is null or the app's valid get info.
unsafe fn scripted_state(info: *const sys::ActionStateGetInfo) -> Option<crate::state::Synced> {
    // SAFETY: the caller's promise.
    let action = unsafe { info.as_ref() }?.action;
    with_state(|s| s.action_state(action))
}

unsafe extern "system" fn get_action_state_boolean(
    session: sys::Session,
    info: *const sys::ActionStateGetInfo,
    state: *mut sys::ActionStateBoolean,
) -> sys::Result {
    let Ok(next) = next() else {
        return sys::Result::ERROR_INSTANCE_LOST;
    };
    // SAFETY: the app's get info, or null.
    let scripted = unsafe { scripted_state(info) };
    // SAFETY: the app's output struct, or null.
    if let (Some(synced), Some(out)) = (scripted, unsafe { state.as_mut() }) {
        if let ActionValue::Button(v) = synced.value {
            out.current_state = v.into();
            out.changed_since_last_sync = synced.changed.into();
            out.last_change_time = synced.last_change;
            out.is_active = sys::TRUE;
            return sys::Result::SUCCESS;
        }
    }
    // SAFETY: the app's arguments, passed on unchanged.
    unsafe { (next.get_action_state_boolean)(session, info, state) }
}

unsafe extern "system" fn get_action_state_float(
    session: sys::Session,
    info: *const sys::ActionStateGetInfo,
    state: *mut sys::ActionStateFloat,
) -> sys::Result {
    let Ok(next) = next() else {
        return sys::Result::ERROR_INSTANCE_LOST;
    };
    // SAFETY: the app's get info, or null.
    let scripted = unsafe { scripted_state(info) };
    // SAFETY: the app's output struct, or null.
    if let (Some(synced), Some(out)) = (scripted, unsafe { state.as_mut() }) {
        if let ActionValue::Axis(v) = synced.value {
            out.current_state = v;
            out.changed_since_last_sync = synced.changed.into();
            out.last_change_time = synced.last_change;
            out.is_active = sys::TRUE;
            return sys::Result::SUCCESS;
        }
    }
    // SAFETY: the app's arguments, passed on unchanged.
    unsafe { (next.get_action_state_float)(session, info, state) }
}

unsafe extern "system" fn get_action_state_vector2f(
    session: sys::Session,
    info: *const sys::ActionStateGetInfo,
    state: *mut sys::ActionStateVector2f,
) -> sys::Result {
    let Ok(next) = next() else {
        return sys::Result::ERROR_INSTANCE_LOST;
    };
    // SAFETY: the app's get info, or null.
    let scripted = unsafe { scripted_state(info) };
    // SAFETY: the app's output struct, or null.
    if let (Some(synced), Some(out)) = (scripted, unsafe { state.as_mut() }) {
        if let ActionValue::Stick([x, y]) = synced.value {
            out.current_state = sys::Vector2f { x, y };
            out.changed_since_last_sync = synced.changed.into();
            out.last_change_time = synced.last_change;
            out.is_active = sys::TRUE;
            return sys::Result::SUCCESS;
        }
    }
    // SAFETY: the app's arguments, passed on unchanged.
    unsafe { (next.get_action_state_vector2f)(session, info, state) }
}

unsafe extern "system" fn get_current_interaction_profile(
    session: sys::Session,
    user_path: sys::Path,
    profile: *mut sys::InteractionProfileState,
) -> sys::Result {
    let Ok(next) = next() else {
        return sys::Result::ERROR_INSTANCE_LOST;
    };
    let scripted = with_state(|s| {
        let hand = s.hand_of(user_path)?;
        Some((s.profile_now(hand)?, s.instance?))
    });
    if let (Some((path, instance)), false) = (scripted, profile.is_null()) {
        let Ok(name) = std::ffi::CString::new(path) else {
            return sys::Result::ERROR_PATH_FORMAT_INVALID;
        };
        let mut xr_path = sys::Path::NULL;
        // SAFETY: the app's instance; the name is NUL-terminated; `xr_path` lives through the call.
        let r = unsafe { (next.string_to_path)(instance, name.as_ptr(), &mut xr_path) };
        if r.into_raw() < 0 {
            return r;
        }
        // SAFETY: the app's output struct, checked non-null.
        unsafe { (*profile).interaction_profile = xr_path };
        return sys::Result::SUCCESS;
    }
    // SAFETY: the app's arguments, passed on unchanged.
    unsafe { (next.get_current_interaction_profile)(session, user_path, profile) }
}

unsafe extern "system" fn poll_event(
    instance: sys::Instance,
    buffer: *mut sys::EventDataBuffer,
) -> sys::Result {
    let Ok(next) = next() else {
        return sys::Result::ERROR_INSTANCE_LOST;
    };
    if !buffer.is_null() {
        let due = with_state(|s| {
            let session = s.last_session?;
            s.profile_event_due().then_some(session)
        });
        if let Some(session) = due {
            let event = sys::EventDataInteractionProfileChanged {
                ty: sys::EventDataInteractionProfileChanged::TYPE,
                next: ptr::null(),
                session,
            };
            // SAFETY: the app's event buffer, larger than any event (OpenXR's
            // own contract), suitably aligned for an event struct.
            unsafe { ptr::write(buffer.cast(), event) };
            return sys::Result::SUCCESS;
        }
        if let Some(paths) = with_state(|s| s.tracker_event_due()) {
            let event = sys::EventDataViveTrackerConnectedHTCX {
                ty: sys::EventDataViveTrackerConnectedHTCX::TYPE,
                next: ptr::null(),
                paths,
            };
            // SAFETY: as above; `paths` lives in the layer's state while the instance does.
            unsafe { ptr::write(buffer.cast(), event) };
            return sys::Result::SUCCESS;
        }
    }
    // SAFETY: the app's arguments, passed on unchanged.
    unsafe { (next.poll_event)(instance, buffer) }
}

unsafe extern "system" fn wait_frame(
    session: sys::Session,
    info: *const sys::FrameWaitInfo,
    state: *mut sys::FrameState,
) -> sys::Result {
    let Ok(next) = next() else {
        return sys::Result::ERROR_INSTANCE_LOST;
    };
    // SAFETY: the app's arguments, passed on unchanged (the lock is not
    // held while the runtime blocks).
    let r = unsafe { (next.wait_frame)(session, info, state) };
    // SAFETY: the app's output struct, just filled by the runtime, or null.
    if let (true, Some(frame)) = (r.into_raw() >= 0, unsafe { state.as_ref() }) {
        let time = frame.predicted_display_time;
        with_state(|s| s.frame_time = Some(time));
    }
    r
}

unsafe extern "system" fn destroy_session(session: sys::Session) -> sys::Result {
    let Ok(next) = next() else {
        return sys::Result::ERROR_INSTANCE_LOST;
    };
    // The runtime destroys the session's spaces (the layer's LOCAL among them).
    with_state(|s| {
        s.locals.retain(|(sess, _)| *sess != session);
        s.grip_spaces.retain(|g| g.session != session);
        if s.last_session == Some(session) {
            s.last_session = None;
        }
    });
    // SAFETY: the app's session, passed on.
    unsafe { (next.destroy_session)(session) }
}

unsafe extern "system" fn get_action_state_pose(
    session: sys::Session,
    info: *const sys::ActionStateGetInfo,
    state: *mut sys::ActionStatePose,
) -> sys::Result {
    let Ok(next) = next() else {
        return sys::Result::ERROR_INSTANCE_LOST;
    };
    // SAFETY: the app's get info.
    let action = unsafe { info.as_ref() }.map(|i| i.action);
    let (is_gaze, scripted) = with_state(|s| {
        (
            action.is_some_and(|a| s.gaze_actions.contains(&a)),
            s.script.is_some(),
        )
    });
    if is_gaze && !state.is_null() {
        // SAFETY: the app's output struct.
        unsafe { (*state).is_active = if scripted { sys::TRUE } else { sys::FALSE } };
        return sys::Result::SUCCESS;
    }
    // SAFETY: the app's arguments, passed on unchanged.
    unsafe { (next.get_action_state_pose)(session, info, state) }
}

unsafe extern "system" fn locate_space(
    space: sys::Space,
    base: sys::Space,
    time: sys::Time,
    location: *mut sys::SpaceLocation,
) -> sys::Result {
    let Ok(next) = next() else {
        return sys::Result::ERROR_INSTANCE_LOST;
    };
    // SAFETY: the app's arguments: for a gaze space, the layer's own VIEW space.
    let r = unsafe { (next.locate_space)(space, base, time, location) };
    if r.into_raw() < 0 || location.is_null() {
        return r;
    }
    let grip = with_state(|s| s.grip_spaces.iter().find(|g| g.space == space).copied());
    if let Some(grip) = grip {
        // SAFETY: the app's output struct and its chain, just filled by the runtime.
        unsafe { play_grip(&next, &grip, base, time, &mut *location) };
        return r;
    }
    let is_gaze = with_state(|s| s.gaze_spaces.contains(&space));
    if !is_gaze {
        return r;
    }
    let keyed = with_state(|s| s.key_at(time).map(|(k, t)| (s.script.clone(), k, t)));
    // SAFETY: the app's output struct, just filled by the runtime.
    let location = unsafe { &mut *location };
    let gaze = keyed
        .as_ref()
        .and_then(|(script, key, _)| script.as_ref()?.combined(key));
    match gaze {
        Some(g) => location.pose = compose(&location.pose, &g),
        None => location.location_flags = sys::SpaceLocationFlags::EMPTY,
    }
    if let Some((_, _, sampled)) = keyed {
        // SAFETY: the app's output chain.
        unsafe {
            each_in_chain(location.next, |s| {
                if (*s).ty == sys::StructureType::EYE_GAZE_SAMPLE_TIME_EXT {
                    (*(s as *mut sys::EyeGazeSampleTimeEXT)).time = sampled;
                }
            });
        }
    }
    r
}

/// A grip space's location in `base` at `time` as the script has it (from
/// its first `grip` line for the hand on): the LOCAL pose put in `base`
/// (located in the layer's LOCAL space), tracked with zero velocities, or
/// nothing while `lost`.
///
/// # Safety
/// `location.next` is null or a well-formed output chain.
unsafe fn play_grip(
    next: &Next,
    grip: &GripSpace,
    base: sys::Space,
    time: sys::Time,
    location: &mut sys::SpaceLocation,
) {
    let Some(scripted) = with_state(|s| s.grip_at(grip.device, time)) else {
        return;
    };
    let pose = scripted.and_then(|pose| {
        let local_from_base = local_from_base(next, grip.session, base, time)?;
        Some(grip_in_base(&local_from_base, &pose))
    });
    let tracked = pose.is_some();
    if let Some(pose) = pose {
        location.pose = pose;
        location.location_flags = sys::SpaceLocationFlags::POSITION_VALID
            | sys::SpaceLocationFlags::ORIENTATION_VALID
            | sys::SpaceLocationFlags::POSITION_TRACKED
            | sys::SpaceLocationFlags::ORIENTATION_TRACKED;
    } else {
        location.location_flags = sys::SpaceLocationFlags::EMPTY;
    }
    // SAFETY: the caller's promise.
    unsafe {
        each_in_chain(location.next, |s| {
            if (*s).ty == sys::StructureType::SPACE_VELOCITY {
                let v = &mut *(s as *mut sys::SpaceVelocity);
                v.linear_velocity = sys::Vector3f::default();
                v.angular_velocity = sys::Vector3f::default();
                v.velocity_flags = if tracked {
                    sys::SpaceVelocityFlags::LINEAR_VALID | sys::SpaceVelocityFlags::ANGULAR_VALID
                } else {
                    sys::SpaceVelocityFlags::EMPTY
                };
            }
        });
    }
}

/// `base` in the layer's LOCAL space of `session` at `time`, where both locate.
fn local_from_base(
    next: &Next,
    session: sys::Session,
    base: sys::Space,
    time: sys::Time,
) -> Option<sys::Posef> {
    let local = with_state(|s| {
        s.locals
            .iter()
            .find(|(sess, _)| *sess == session)
            .map(|(_, l)| *l)
    })?;
    // SAFETY: all-zero is a valid XrSpaceLocation once `ty` is set.
    let mut at: sys::SpaceLocation = unsafe { std::mem::zeroed() };
    at.ty = sys::SpaceLocation::TYPE;
    // SAFETY: the app's base space and the layer's LOCAL, of one session.
    let r = unsafe { (next.locate_space)(base, local, time, &mut at) };
    let valid =
        sys::SpaceLocationFlags::POSITION_VALID | sys::SpaceLocationFlags::ORIENTATION_VALID;
    (r.into_raw() >= 0 && at.location_flags.contains(valid)).then_some(at.pose)
}

/// A new per-eye tracker handle with a VIEW space of `session` to locate from.
fn new_tracker(session: sys::Session) -> Result<u64, sys::Result> {
    let next = next()?;
    let mut space = sys::Space::NULL;
    let r = view_space(&next, session, &mut space);
    if r.into_raw() < 0 {
        return Err(r);
    }
    Ok(with_state(|s| {
        let handle = s.new_handle();
        s.trackers.push((handle, space));
        handle
    }))
}

/// A new tracker written to the app's `out` slot as `handle(raw)`.
fn make_tracker<T>(session: sys::Session, out: *mut T, handle: fn(u64) -> T) -> sys::Result {
    if out.is_null() {
        return sys::Result::ERROR_VALIDATION_FAILURE;
    }
    match new_tracker(session) {
        Ok(raw) => {
            // SAFETY: the app's output slot, checked non-null.
            unsafe { *out = handle(raw) };
            sys::Result::SUCCESS
        }
        Err(r) => r,
    }
}

/// Forgets a tracker and destroys its VIEW space.
fn drop_tracker(handle: u64) -> sys::Result {
    let space = with_state(|s| {
        let at = s.trackers.iter().position(|(h, _)| *h == handle)?;
        Some(s.trackers.remove(at).1)
    });
    match (space, next()) {
        // SAFETY: the layer's own space, made through the next layer, destroyed once.
        (Some(space), Ok(next)) => unsafe { (next.destroy_space)(space) },
        (None, _) => sys::Result::ERROR_HANDLE_INVALID,
        (_, Err(r)) => r,
    }
}

unsafe extern "system" fn destroy_space(space: sys::Space) -> sys::Result {
    let Ok(next) = next() else {
        return sys::Result::ERROR_INSTANCE_LOST;
    };
    // A gaze space is forgotten, so a handle the runtime hands out again is not taken for one.
    with_state(|s| {
        s.gaze_spaces.retain(|g| *g != space);
        s.grip_spaces.retain(|g| g.space != space);
    });
    // SAFETY: the app's space (for a gaze space, the layer's VIEW space), passed on.
    unsafe { (next.destroy_space)(space) }
}

/// Both eyes' gaze poses in `base` at `time`, validity, openness and the
/// sample time; `None` without a script or a located head.
struct EyesNow {
    poses: [sys::Posef; 2],
    sampled: sys::Time,
}

fn eyes_now(handle: u64, base: sys::Space, time: sys::Time) -> Option<EyesNow> {
    let next = next().ok()?;
    let view = with_state(|s| {
        s.trackers
            .iter()
            .find(|(h, _)| *h == handle)
            .map(|(_, v)| *v)
    })?;
    let (script, key, sampled) =
        with_state(|s| s.key_at(time).map(|(k, t)| (s.script.clone(), k, t)))?;
    let script = script?;
    // SAFETY: all-zero is a valid XrSpaceLocation once `ty` is set.
    let mut head: sys::SpaceLocation = unsafe { std::mem::zeroed() };
    head.ty = sys::SpaceLocation::TYPE;
    // SAFETY: the layer's VIEW space and the app's base space, of one session.
    let r = unsafe { (next.locate_space)(view, base, time, &mut head) };
    if r.into_raw() < 0
        || !head
            .location_flags
            .contains(sys::SpaceLocationFlags::ORIENTATION_VALID)
    {
        return None;
    }
    Some(EyesNow {
        poses: [0, 1].map(|eye| compose(&head.pose, &script.eye(&key, eye))),
        sampled,
    })
}

unsafe extern "system" fn create_eye_tracker_fb(
    session: sys::Session,
    _info: *const sys::EyeTrackerCreateInfoFB,
    tracker: *mut sys::EyeTrackerFB,
) -> sys::Result {
    make_tracker(session, tracker, sys::EyeTrackerFB::from_raw)
}

unsafe extern "system" fn destroy_eye_tracker_fb(tracker: sys::EyeTrackerFB) -> sys::Result {
    drop_tracker(tracker.into_raw())
}

unsafe extern "system" fn get_eye_gazes_fb(
    tracker: sys::EyeTrackerFB,
    info: *const sys::EyeGazesInfoFB,
    gazes: *mut sys::EyeGazesFB,
) -> sys::Result {
    // SAFETY: the app's info and output structs, or null.
    let (Some(info), Some(gazes)) = (unsafe { info.as_ref() }, unsafe { gazes.as_mut() }) else {
        return sys::Result::ERROR_VALIDATION_FAILURE;
    };
    match eyes_now(tracker.into_raw(), info.base_space, info.time) {
        Some(now) => {
            for eye in 0..2 {
                gazes.gaze[eye] = sys::EyeGazeFB {
                    is_valid: sys::TRUE,
                    gaze_pose: now.poses[eye],
                    gaze_confidence: 1.0,
                };
            }
            gazes.time = now.sampled;
        }
        None => {
            for g in &mut gazes.gaze {
                g.is_valid = sys::FALSE;
            }
        }
    }
    sys::Result::SUCCESS
}

unsafe extern "system" fn create_face_tracker2(
    session: sys::Session,
    _info: *const sys::FaceTrackerCreateInfo2FB,
    tracker: *mut sys::FaceTracker2FB,
) -> sys::Result {
    make_tracker(session, tracker, sys::FaceTracker2FB::from_raw)
}

unsafe extern "system" fn destroy_face_tracker2(tracker: sys::FaceTracker2FB) -> sys::Result {
    drop_tracker(tracker.into_raw())
}

unsafe extern "system" fn get_face_weights2(
    _tracker: sys::FaceTracker2FB,
    info: *const sys::FaceExpressionInfo2FB,
    out: *mut sys::FaceExpressionWeights2FB,
) -> sys::Result {
    // SAFETY: the app's info and output structs, or null.
    let (Some(info), Some(out)) = (unsafe { info.as_ref() }, unsafe { out.as_mut() }) else {
        return sys::Result::ERROR_VALIDATION_FAILURE;
    };
    let count = sys::FaceExpression2FB::COUNT.into_raw() as u32;
    if out.weight_count < count || out.weights.is_null() {
        return sys::Result::ERROR_SIZE_INSUFFICIENT;
    }
    let key = with_state(|s| s.key_at(info.time));
    let Some((key, sampled)) = key else {
        out.is_valid = sys::FALSE;
        return sys::Result::SUCCESS;
    };
    // SAFETY: the app's weight array holds `weight_count` entries.
    let weights = unsafe { std::slice::from_raw_parts_mut(out.weights, out.weight_count as usize) };
    weights.fill(0.0);
    for (index, w) in with_state(|s| s.face_at(info.time)) {
        if let Some(slot) = weights.get_mut(index) {
            *slot = w;
        }
    }
    weights[sys::FaceExpression2FB::EYES_CLOSED_L.into_raw() as usize] = 1.0 - key.open[0];
    weights[sys::FaceExpression2FB::EYES_CLOSED_R.into_raw() as usize] = 1.0 - key.open[1];
    out.is_valid = sys::TRUE;
    out.is_eye_following_blendshapes_valid = sys::TRUE;
    out.data_source = sys::FaceTrackingDataSource2FB::VISUAL;
    out.time = sampled;
    sys::Result::SUCCESS
}

unsafe extern "system" fn create_eye_tracker_htc(
    session: sys::Session,
    _info: *const htc::EyeTrackerCreateInfo,
    tracker: *mut htc::EyeTracker,
) -> sys::Result {
    make_tracker(session, tracker, |h| h)
}

unsafe extern "system" fn destroy_eye_tracker_htc(tracker: htc::EyeTracker) -> sys::Result {
    drop_tracker(tracker)
}

unsafe extern "system" fn get_eye_gaze_htc(
    tracker: htc::EyeTracker,
    info: *const htc::EyeGazeDataInfo,
    data: *mut htc::EyeGazeData,
) -> sys::Result {
    // SAFETY: the app's info and output structs, or null.
    let (Some(info), Some(data)) = (unsafe { info.as_ref() }, unsafe { data.as_mut() }) else {
        return sys::Result::ERROR_VALIDATION_FAILURE;
    };
    let now = eyes_now(tracker, info.base_space, info.time);
    for eye in 0..2 {
        data.gaze[eye] = htc::SingleEyeGazeData {
            is_valid: if now.is_some() { sys::TRUE } else { sys::FALSE },
            gaze_pose: now.as_ref().map_or(sys::Posef::IDENTITY, |n| n.poses[eye]),
        };
    }
    data.time = now.map_or(info.time, |n| n.sampled);
    sys::Result::SUCCESS
}

unsafe extern "system" fn get_eye_geometric_htc(
    tracker: htc::EyeTracker,
    _info: *const htc::EyeGeometricDataInfo,
    data: *mut htc::EyeGeometricData,
) -> sys::Result {
    // SAFETY: the app's output struct, or null.
    let Some(data) = (unsafe { data.as_mut() }) else {
        return sys::Result::ERROR_VALIDATION_FAILURE;
    };
    // Openness is the script's at the last gaze query (HTC's call has no time).
    let open = with_state(|s| {
        let known = s.trackers.iter().any(|(h, _)| *h == tracker);
        let last = s.last_key.map(|k| k.open);
        known.then_some(last).flatten()
    });
    for eye in 0..2 {
        data.eye_geometric_data[eye] = htc::SingleEyeGeometricData {
            is_valid: if open.is_some() {
                sys::TRUE
            } else {
                sys::FALSE
            },
            eye_openness: open.map_or(0.0, |o| o[eye]),
            eye_wide: 0.0,
            eye_squeeze: 0.0,
        };
    }
    sys::Result::SUCCESS
}

/// The weights a facial tracker of `kind` fills (`XR_FACIAL_EXPRESSION_*_COUNT_HTC`).
fn facial_count(kind: sys::FacialTrackingTypeHTC) -> Option<usize> {
    match kind {
        sys::FacialTrackingTypeHTC::EYE_DEFAULT => Some(sys::FACIAL_EXPRESSION_EYE_COUNT_HTC),
        sys::FacialTrackingTypeHTC::LIP_DEFAULT => Some(sys::FACIAL_EXPRESSION_LIP_COUNT_HTC),
        _ => None,
    }
}

unsafe extern "system" fn create_facial_tracker_htc(
    _session: sys::Session,
    info: *const sys::FacialTrackerCreateInfoHTC,
    tracker: *mut sys::FacialTrackerHTC,
) -> sys::Result {
    // SAFETY: the app's create info, or null.
    let Some(info) = (unsafe { info.as_ref() }) else {
        return sys::Result::ERROR_VALIDATION_FAILURE;
    };
    let kind = info.facial_tracking_type;
    if tracker.is_null() || facial_count(kind).is_none() {
        return sys::Result::ERROR_VALIDATION_FAILURE;
    }
    let handle = with_state(|s| {
        let handle = s.new_handle();
        s.facial.push((handle, kind));
        handle
    });
    // SAFETY: the app's output slot, checked non-null.
    unsafe { *tracker = sys::FacialTrackerHTC::from_raw(handle) };
    sys::Result::SUCCESS
}

unsafe extern "system" fn destroy_facial_tracker_htc(
    tracker: sys::FacialTrackerHTC,
) -> sys::Result {
    let known = with_state(|s| {
        let at = s
            .facial
            .iter()
            .position(|(h, _)| *h == tracker.into_raw())?;
        Some(s.facial.remove(at))
    });
    match known {
        Some(_) => sys::Result::SUCCESS,
        None => sys::Result::ERROR_HANDLE_INVALID,
    }
}

/// The scripted weights of the tracker's kind at the time asked (the
/// struct's `sample_time`; a caller that leaves it 0 gets the last gaze
/// query's), the eye blinks `1 − openness` unless the script gives them.
unsafe extern "system" fn get_facial_expressions_htc(
    tracker: sys::FacialTrackerHTC,
    out: *mut sys::FacialExpressionsHTC,
) -> sys::Result {
    // SAFETY: the app's output struct, or null.
    let Some(out) = (unsafe { out.as_mut() }) else {
        return sys::Result::ERROR_VALIDATION_FAILURE;
    };
    let kind = with_state(|s| {
        s.facial
            .iter()
            .find(|(h, _)| *h == tracker.into_raw())
            .map(|(_, k)| *k)
    });
    let Some((kind, count)) = kind.and_then(|k| Some((k, facial_count(k)?))) else {
        return sys::Result::ERROR_HANDLE_INVALID;
    };
    if (out.expression_count as usize) < count || out.expression_weightings.is_null() {
        return sys::Result::ERROR_VALIDATION_FAILURE;
    }
    let asked = out.sample_time;
    let time = if asked.as_nanos() != 0 {
        Some(asked)
    } else {
        with_state(|s| s.last_time)
    };
    let Some(now) = time.and_then(|t| with_state(|s| s.htc_face_at(t, kind))) else {
        out.is_active = sys::FALSE;
        return sys::Result::SUCCESS;
    };
    // SAFETY: the app's weight array holds `expression_count` entries.
    let weights = unsafe {
        std::slice::from_raw_parts_mut(out.expression_weightings, out.expression_count as usize)
    };
    fill_htc_weights(weights, kind, &now);
    out.is_active = sys::TRUE;
    out.sample_time = now.sampled;
    sys::Result::SUCCESS
}

/// A facial tracker's weights: the scripted ones, the others 0, an eye
/// tracker's blinks `1 − openness` unless scripted.
fn fill_htc_weights(weights: &mut [f32], kind: sys::FacialTrackingTypeHTC, now: &HtcFaceNow) {
    weights.fill(0.0);
    if kind == sys::FacialTrackingTypeHTC::EYE_DEFAULT {
        for (blink, open) in [
            (sys::EyeExpressionHTC::LEFT_BLINK, now.open[0]),
            (sys::EyeExpressionHTC::RIGHT_BLINK, now.open[1]),
        ] {
            if let Some(slot) = weights.get_mut(blink.into_raw() as usize) {
                *slot = 1.0 - open;
            }
        }
    }
    for &(index, w) in &now.weights {
        if let Some(slot) = weights.get_mut(index) {
            *slot = w;
        }
    }
}

unsafe extern "system" fn enumerate_tracker_paths(
    _instance: sys::Instance,
    capacity: u32,
    count: *mut u32,
    paths: *mut sys::ViveTrackerPathsHTCX,
) -> sys::Result {
    if count.is_null() {
        return sys::Result::ERROR_VALIDATION_FAILURE;
    }
    let connected: Vec<sys::ViveTrackerPathsHTCX> = with_state(|s| {
        s.trackers_connected()
            .into_iter()
            .filter_map(|d| s.tracker_paths.get(d - 2).map(|p| p.0))
            .collect()
    });
    // SAFETY: the app's count slot, checked non-null.
    unsafe { *count = connected.len() as u32 };
    if capacity == 0 {
        return sys::Result::SUCCESS;
    }
    if (capacity as usize) < connected.len() || paths.is_null() {
        return sys::Result::ERROR_SIZE_INSUFFICIENT;
    }
    for (i, p) in connected.into_iter().enumerate() {
        // SAFETY: the app's array of `capacity` structs; `i` < capacity.
        unsafe {
            (*paths.add(i)).persistent_path = p.persistent_path;
            (*paths.add(i)).role_path = p.role_path;
        }
    }
    sys::Result::SUCCESS
}

unsafe extern "system" fn create_hand_tracker(
    session: sys::Session,
    info: *const sys::HandTrackerCreateInfoEXT,
    tracker: *mut sys::HandTrackerEXT,
) -> sys::Result {
    // SAFETY: the app's create info, or null.
    let Some(info) = (unsafe { info.as_ref() }) else {
        return sys::Result::ERROR_VALIDATION_FAILURE;
    };
    let hand = match info.hand {
        sys::HandEXT::LEFT => 0,
        sys::HandEXT::RIGHT => 1,
        _ => return sys::Result::ERROR_VALIDATION_FAILURE,
    };
    if tracker.is_null() {
        return sys::Result::ERROR_VALIDATION_FAILURE;
    }
    // A LOCAL space of the session's, to put the scripted joints in the app's base.
    if let Ok(next) = next() {
        ensure_local(&next, session);
    }
    let handle = with_state(|s| {
        let handle = s.new_handle();
        s.hand_trackers.push((handle, hand, session));
        handle
    });
    // SAFETY: the app's output slot, checked non-null.
    unsafe { *tracker = sys::HandTrackerEXT::from_raw(handle) };
    sys::Result::SUCCESS
}

unsafe extern "system" fn destroy_hand_tracker(tracker: sys::HandTrackerEXT) -> sys::Result {
    let raw = tracker.into_raw();
    let known = with_state(|s| {
        let before = s.hand_trackers.len();
        s.hand_trackers.retain(|(h, _, _)| *h != raw);
        s.hand_trackers.len() < before
    });
    if known {
        sys::Result::SUCCESS
    } else {
        sys::Result::ERROR_HANDLE_INVALID
    }
}

/// The scripted wrist's joints ([`crate::script::joint_pose`]) in the
/// base, tracked; inactive before the hand's first line and while lost.
unsafe extern "system" fn locate_hand_joints(
    tracker: sys::HandTrackerEXT,
    info: *const sys::HandJointsLocateInfoEXT,
    locations: *mut sys::HandJointLocationsEXT,
) -> sys::Result {
    let Ok(next) = next() else {
        return sys::Result::ERROR_INSTANCE_LOST;
    };
    // SAFETY: the app's structs, or null.
    let (Some(info), Some(out)) = (unsafe { info.as_ref() }, unsafe { locations.as_mut() }) else {
        return sys::Result::ERROR_VALIDATION_FAILURE;
    };
    let raw = tracker.into_raw();
    let found = with_state(|s| {
        s.hand_trackers
            .iter()
            .find(|(h, _, _)| *h == raw)
            .map(|(_, hand, session)| (*hand, *session))
    });
    let Some((hand, session)) = found else {
        return sys::Result::ERROR_HANDLE_INVALID;
    };
    let count = out.joint_count as usize;
    if count != gazexr_core::avatar::HAND_JOINTS.len() || out.joint_locations.is_null() {
        return sys::Result::ERROR_VALIDATION_FAILURE;
    }
    // SAFETY: the app's array of `joint_count` locations.
    let joints = unsafe { std::slice::from_raw_parts_mut(out.joint_locations, count) };
    let wrist = with_state(|s| s.wrist_at(hand, info.time)).flatten();
    let local_from_base = local_from_base(&next, session, info.base_space, info.time);
    out.is_active = sys::FALSE;
    for j in joints.iter_mut() {
        j.location_flags = sys::SpaceLocationFlags::EMPTY;
    }
    if let (Some(wrist), Some(local_from_base)) = (wrist, local_from_base) {
        out.is_active = sys::TRUE;
        for (i, j) in joints.iter_mut().enumerate() {
            j.pose = grip_in_base(&local_from_base, &crate::script::joint_pose(&wrist, i));
            j.radius = 0.005;
            j.location_flags = sys::SpaceLocationFlags::POSITION_VALID
                | sys::SpaceLocationFlags::ORIENTATION_VALID
                | sys::SpaceLocationFlags::POSITION_TRACKED
                | sys::SpaceLocationFlags::ORIENTATION_TRACKED;
        }
    }
    // SAFETY: the app's output chain: velocities, where asked, are none.
    unsafe {
        each_in_chain(out.next, |s| {
            if (*s).ty == sys::StructureType::HAND_JOINT_VELOCITIES_EXT {
                let v = &mut *(s as *mut sys::HandJointVelocitiesEXT);
                if !v.joint_velocities.is_null() {
                    let n = v.joint_count as usize;
                    for jv in std::slice::from_raw_parts_mut(v.joint_velocities, n) {
                        jv.velocity_flags = sys::SpaceVelocityFlags::EMPTY;
                    }
                }
            }
        });
    }
    sys::Result::SUCCESS
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn htc_eye_blinks_follow_the_openness_unless_scripted() {
        let now = HtcFaceNow {
            weights: vec![(1, 0.5), (2, 0.25), (99, 1.0)],
            open: [0.75, 0.0],
            sampled: sys::Time::from_nanos(1),
        };
        let mut eye = [9.0f32; sys::FACIAL_EXPRESSION_EYE_COUNT_HTC];
        fill_htc_weights(&mut eye, sys::FacialTrackingTypeHTC::EYE_DEFAULT, &now);
        // LEFT_BLINK from the openness, LEFT_WIDE and RIGHT_BLINK as scripted,
        // an index past the array ignored, the rest 0.
        assert_eq!(&eye[..4], &[0.25, 0.5, 0.25, 0.0]);
        assert!(eye[4..].iter().all(|w| *w == 0.0));
        // A lip tracker has no blinks.
        let mut lip = [9.0f32; sys::FACIAL_EXPRESSION_LIP_COUNT_HTC];
        fill_htc_weights(&mut lip, sys::FacialTrackingTypeHTC::LIP_DEFAULT, &now);
        assert_eq!(&lip[..3], &[0.0, 0.5, 0.25]);
        assert!(lip[3..].iter().all(|w| *w == 0.0));
    }
}
