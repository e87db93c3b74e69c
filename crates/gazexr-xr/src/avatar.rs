//! The rest of the avatar (DESIGN §10): each hand's grip pose and its
//! controller's buttons, axes and sticks, through OpenXR actions bound to
//! every profile the joypad knows ([`Profile`]), read in LOCAL each frame.
//!
//! The actions live in the session's one action set (OpenXR attaches the
//! sets once per session, so the eye gaze's action shares it): this module
//! creates its actions and suggests their bindings before the attach, and
//! reads them after the session's one `xrSyncActions` of the frame.
//!
//! Where the runtime offers them, the Vive trackers
//! (`XR_HTCX_vive_tracker_interaction`: per role a pose action and the
//! tracker profile's inputs, read for the roles connected now) and the
//! hands' joints (`XR_EXT_hand_tracking`) come with them.

use gazexr_core::avatar::joypad::{DeviceInputs, Profile};
use gazexr_core::avatar::poses::TrackedPose;
use gazexr_core::avatar::{Hand, HAND_JOINTS, TRACKER_ROLES};
use glam::DVec3;
use openxr as xr;

use super::{Pose, XrError};

const HAND_PATHS: [&str; 2] = ["/user/hand/left", "/user/hand/right"];
const GRIP: &str = "/input/grip/pose";

/// What one hand's controller gave this frame.
#[derive(Debug, Clone, PartialEq)]
pub struct HandReading {
    /// The profile the runtime bound the hand to, where it is one the
    /// joypad knows.
    pub profile: Option<Profile>,
    /// The grip pose in LOCAL, where it is valid now.
    pub grip: Option<TrackedPose>,
    /// The profile's inputs in its order (zeros for those not active).
    pub inputs: Option<DeviceInputs>,
}

/// What one connected Vive tracker gave this frame.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackerReading {
    /// Its role, an index into [`gazexr_core::avatar::TRACKER_ROLES`].
    pub role: usize,
    /// Its pose in LOCAL, where it is valid now.
    pub pose: Option<TrackedPose>,
    /// The tracker profile's inputs ([`Profile::ViveTracker`]).
    pub inputs: Option<DeviceInputs>,
}

/// What the avatar's inputs gave this frame: the left hand, the right,
/// the connected trackers (by role order) and each hand's tracked joints.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct AvatarReading {
    pub hands: [Option<HandReading>; 2],
    pub trackers: Vec<TrackerReading>,
    /// `XR_EXT_hand_tracking`'s joints in LOCAL, in
    /// [`gazexr_core::avatar::HAND_JOINTS`] order (`None`: not valid now),
    /// where the runtime tracks that hand.
    pub hand_joints: [Option<Vec<Option<TrackedPose>>>; 2],
}

/// One input's action, of the kind its path reads.
enum InputAction {
    Button(xr::Action<bool>),
    Axis(xr::Action<f32>),
    Stick(xr::Action<xr::Vector2f>),
}

/// A profile's actions for both hands: per hand the buttons, axes and
/// sticks in [`Profile::inputs`] order.
struct ProfileActions {
    profile: Profile,
    hands: [Vec<InputAction>; 2],
}

/// One tracker role's pose action and inputs.
struct RoleActions {
    pose: xr::Action<xr::Posef>,
    inputs: Vec<InputAction>,
    space: Option<xr::Space>,
}

/// The Vive trackers' actions, by role, and which roles are connected.
struct Trackers {
    roles: Vec<RoleActions>,
    /// The role paths, by role.
    role_paths: Vec<xr::Path>,
    /// The connected roles, asked again when a tracker connects.
    connected: Option<Vec<usize>>,
}

/// The hands' actions and spaces of one session.
pub(crate) struct AvatarInputs {
    // Drop order: the hands' spaces and joint trackers before their actions
    // (OpenXR would allow either).
    grip_spaces: Option<[xr::Space; 2]>,
    hand_trackers: Option<[xr::HandTracker; 2]>,
    trackers: Option<Trackers>,
    grip: xr::Action<xr::Posef>,
    profiles: Vec<ProfileActions>,
    hand_paths: [xr::Path; 2],
    /// The profile each hand is bound to, asked again on a profile change.
    bound: [Option<Profile>; 2],
}

/// The top-level path of the tracker with a role.
fn role_path(role: &str) -> String {
    format!("/user/vive_tracker_htcx/role/{role}")
}

impl AvatarInputs {
    /// Creates the actions in `set` and suggests their bindings for every
    /// profile; a profile the runtime refuses is one line to `log` (its
    /// controllers read nothing). Call [`Self::attached`] after the set is
    /// attached.
    pub(crate) fn new(
        instance: &xr::Instance,
        set: &xr::ActionSet,
        log: &mut dyn FnMut(String),
    ) -> Result<Self, XrError> {
        let trackers = if instance.exts().htcx_vive_tracker_interaction.is_some() {
            match Self::tracker_actions(instance, set) {
                Ok(t) => Some(t),
                Err(e) => {
                    log(format!(
                        "Vive trackers not read: {}",
                        gazexr_sync::error_chain(&e)
                    ));
                    None
                }
            }
        } else {
            None
        };
        let hand_paths = [
            instance.string_to_path(HAND_PATHS[0])?,
            instance.string_to_path(HAND_PATHS[1])?,
        ];
        let grip = set.create_action::<xr::Posef>("avatar_grip", "Hand grip", &hand_paths)?;
        let mut profiles = Vec::new();
        for profile in [
            Profile::KhrSimple,
            Profile::OculusTouch,
            Profile::HtcVive,
            Profile::ValveIndex,
        ] {
            match Self::profile_actions(instance, set, profile, &grip) {
                Ok(actions) => profiles.push(actions),
                Err(e) => log(format!(
                    "controllers of {} not read: {}",
                    profile.path(),
                    gazexr_sync::error_chain(&e)
                )),
            }
        }
        Ok(Self {
            grip_spaces: None,
            hand_trackers: None,
            trackers,
            grip,
            profiles,
            hand_paths,
            bound: [None; 2],
        })
    }

    /// Per role a pose action (`avatar_tracker_<role>`) and the tracker
    /// profile's inputs (`htc_vive_tracker_<role>_<input>`), suggested for
    /// the tracker profile.
    fn tracker_actions(instance: &xr::Instance, set: &xr::ActionSet) -> Result<Trackers, XrError> {
        let inputs = Profile::ViveTracker.inputs(None);
        let mut roles = Vec::new();
        let mut role_paths = Vec::new();
        let mut suggested_paths = Vec::new();
        for role in TRACKER_ROLES {
            let top = role_path(role);
            role_paths.push(instance.string_to_path(&top)?);
            let pose_name = format!("avatar_tracker_{role}");
            let pose = set.create_action::<xr::Posef>(&pose_name, &pose_name, &[])?;
            let mut actions = Vec::new();
            for (paths, kind) in [
                (inputs.buttons, Kind::Button),
                (inputs.axes, Kind::Axis),
                (inputs.sticks, Kind::Stick),
            ] {
                for path in paths {
                    let name = action_name(Profile::ViveTracker, role, path);
                    actions.push(create_input(set, &name, kind)?);
                    suggested_paths.push((roles.len(), actions.len() - 1, format!("{top}{path}")));
                }
            }
            roles.push(RoleActions {
                pose,
                inputs: actions,
                space: None,
            });
        }
        let mut bindings = Vec::new();
        for (r, i, path) in &suggested_paths {
            bindings.push(binding(
                &roles[*r].inputs[*i],
                instance.string_to_path(path)?,
            ));
        }
        for (r, role) in TRACKER_ROLES.iter().enumerate() {
            let grip = instance.string_to_path(&format!("{}{GRIP}", role_path(role)))?;
            bindings.push(xr::Binding::new(&roles[r].pose, grip));
        }
        instance.suggest_interaction_profile_bindings(
            instance.string_to_path(Profile::ViveTracker.path())?,
            &bindings,
        )?;
        Ok(Trackers {
            roles,
            role_paths,
            connected: None,
        })
    }

    /// Each hand's joint tracker, where the system tracks hands; a refusal
    /// is one line to `log`.
    pub(crate) fn open_hand_trackers<G>(
        &mut self,
        instance: &xr::Instance,
        system: xr::SystemId,
        session: &xr::Session<G>,
        log: &mut dyn FnMut(String),
    ) {
        if instance.exts().ext_hand_tracking.is_none() {
            return;
        }
        let made = instance
            .supports_hand_tracking(system)
            .map_err(XrError::from)
            .and_then(|supported| {
                if !supported {
                    return Ok(None);
                }
                Ok(Some([
                    session.create_hand_tracker(xr::Hand::LEFT)?,
                    session.create_hand_tracker(xr::Hand::RIGHT)?,
                ]))
            });
        match made {
            Ok(Some(trackers)) => {
                log("XR_EXT_hand_tracking: the hands' joints are read".into());
                self.hand_trackers = Some(trackers);
            }
            Ok(None) => log("XR_EXT_hand_tracking: the system tracks no hands".into()),
            Err(e) => log(format!(
                "the hands' joints cannot be read: {}",
                gazexr_sync::error_chain(&e)
            )),
        }
    }

    /// A tracker connected (`XrEventDataViveTrackerConnectedHTCX`): the
    /// connected roles are asked again on the next read.
    pub(crate) fn trackers_changed(&mut self) {
        if let Some(t) = &mut self.trackers {
            t.connected = None;
        }
    }

    /// One profile's actions (named `<tag>_<hand>_<input>`) and its
    /// suggested bindings, the grip pose among them.
    fn profile_actions(
        instance: &xr::Instance,
        set: &xr::ActionSet,
        profile: Profile,
        grip: &xr::Action<xr::Posef>,
    ) -> Result<ProfileActions, XrError> {
        let mut bindings: Vec<(String, InputRef)> = Vec::new();
        let mut hands: [Vec<InputAction>; 2] = [Vec::new(), Vec::new()];
        for (h, hand) in Hand::BOTH.into_iter().enumerate() {
            let inputs = profile.inputs(Some(hand));
            let lists: [(&[&str], Kind); 3] = [
                (inputs.buttons, Kind::Button),
                (inputs.axes, Kind::Axis),
                (inputs.sticks, Kind::Stick),
            ];
            for (paths, kind) in lists {
                for path in paths {
                    let action = create_input(set, &action_name(profile, hand.name(), path), kind)?;
                    bindings.push((
                        format!("{}{path}", HAND_PATHS[h]),
                        InputRef(h, hands[h].len()),
                    ));
                    hands[h].push(action);
                }
            }
        }
        let mut suggested = Vec::new();
        for (path, InputRef(h, i)) in &bindings {
            suggested.push(binding(&hands[*h][*i], instance.string_to_path(path)?));
        }
        let grips = [
            instance.string_to_path(&format!("{}{GRIP}", HAND_PATHS[0]))?,
            instance.string_to_path(&format!("{}{GRIP}", HAND_PATHS[1]))?,
        ];
        suggested.push(xr::Binding::new(grip, grips[0]));
        suggested.push(xr::Binding::new(grip, grips[1]));
        instance.suggest_interaction_profile_bindings(
            instance.string_to_path(profile.path())?,
            &suggested,
        )?;
        Ok(ProfileActions { profile, hands })
    }

    /// The grip spaces, once the action set is attached to `session`.
    pub(crate) fn attached<G>(&mut self, session: &xr::Session<G>) -> Result<(), XrError> {
        let space = |h: usize| {
            self.grip
                .create_space(session, self.hand_paths[h], xr::Posef::IDENTITY)
        };
        self.grip_spaces = Some([space(0)?, space(1)?]);
        if let Some(t) = &mut self.trackers {
            for role in &mut t.roles {
                role.space = Some(role.pose.create_space(
                    session,
                    xr::Path::NULL,
                    xr::Posef::IDENTITY,
                )?);
            }
        }
        Ok(())
    }

    /// The runtime bound a hand to another profile (an
    /// `XrEventDataInteractionProfileChanged`): asked again on the next read.
    pub(crate) fn profile_changed(&mut self) {
        self.bound = [None; 2];
        // A tracker's role may have changed too.
        self.trackers_changed();
    }

    /// Both hands in `local` at `time`, after this frame's `xrSyncActions`.
    pub(crate) fn read<G>(
        &mut self,
        instance: &xr::Instance,
        session: &xr::Session<G>,
        local: &xr::Space,
        time: xr::Time,
    ) -> Result<AvatarReading, XrError> {
        let mut reading = AvatarReading::default();
        for h in 0..2 {
            if self.bound[h].is_none() {
                let path = session.current_interaction_profile(self.hand_paths[h])?;
                self.bound[h] = if path == xr::Path::NULL {
                    None
                } else {
                    Profile::from_path(&instance.path_to_string(path)?)
                };
            }
            let grip = match &self.grip_spaces {
                Some(spaces) => locate(&spaces[h], local, time)?,
                None => None,
            };
            let profile = self.bound[h];
            let inputs = match profile.and_then(|p| self.profiles.iter().find(|a| a.profile == p)) {
                Some(actions) => Some(read_inputs(session, &actions.hands[h])?),
                None => None,
            };
            if profile.is_some() || grip.is_some() {
                reading.hands[h] = Some(HandReading {
                    profile,
                    grip,
                    inputs,
                });
            }
            if let Some(trackers) = &self.hand_trackers {
                reading.hand_joints[h] = locate_joints(local, &trackers[h], time)?;
            }
        }
        // A tracker that fails to read costs the trackers this frame, not
        // the hands (a lost session still ends it, on the hands' next read).
        if let Some(t) = &mut self.trackers {
            reading.trackers = read_trackers(instance, session, t, local, time).unwrap_or_default();
        }
        Ok(reading)
    }
}

/// The connected trackers' poses and inputs, by role.
fn read_trackers<G>(
    instance: &xr::Instance,
    session: &xr::Session<G>,
    trackers: &mut Trackers,
    local: &xr::Space,
    time: xr::Time,
) -> Result<Vec<TrackerReading>, XrError> {
    if trackers.connected.is_none() {
        // A runtime that cannot say is taken to have none, until the next event.
        trackers.connected =
            Some(connected_roles(instance, &trackers.role_paths).unwrap_or_default());
    }
    let mut out = Vec::new();
    for &role in trackers.connected.as_deref().unwrap_or_default() {
        let actions = &trackers.roles[role];
        let pose = match &actions.space {
            Some(space) => locate(space, local, time)?,
            None => None,
        };
        out.push(TrackerReading {
            role,
            pose,
            inputs: Some(read_inputs(session, &actions.inputs)?),
        });
    }
    Ok(out)
}

/// The roles of the trackers connected now (`xrEnumerateViveTrackerPathsHTCX`),
/// in role order; a tracker without a role is none of the avatar's.
fn connected_roles(
    instance: &xr::Instance,
    role_paths: &[xr::Path],
) -> Result<Vec<usize>, XrError> {
    let Some(ext) = instance.exts().htcx_vive_tracker_interaction else {
        return Ok(Vec::new());
    };
    let empty = xr::sys::ViveTrackerPathsHTCX {
        ty: xr::sys::ViveTrackerPathsHTCX::TYPE,
        next: std::ptr::null_mut(),
        persistent_path: xr::Path::NULL,
        role_path: xr::Path::NULL,
    };
    let mut paths = Vec::new();
    // A tracker that connects between the two calls makes the second one
    // too small: asked again, a few times.
    for _ in 0..4 {
        let mut count = 0u32;
        // SAFETY: a capacity of 0 asks the count alone; `count` is ours.
        let r = unsafe {
            (ext.enumerate_vive_tracker_paths)(
                instance.as_raw(),
                0,
                &mut count,
                std::ptr::null_mut(),
            )
        };
        if r.into_raw() < 0 {
            return Err(XrError::Xr(r));
        }
        // More trackers than roles, several times over, is no runtime's answer.
        let capacity = count.min(64);
        paths = vec![empty; capacity as usize];
        // SAFETY: `paths` holds `capacity` initialised structs.
        let r = unsafe {
            (ext.enumerate_vive_tracker_paths)(
                instance.as_raw(),
                capacity,
                &mut count,
                paths.as_mut_ptr(),
            )
        };
        if r == xr::sys::Result::ERROR_SIZE_INSUFFICIENT {
            continue;
        }
        if r.into_raw() < 0 {
            return Err(XrError::Xr(r));
        }
        paths.truncate(count.min(capacity) as usize);
        break;
    }
    let mut roles: Vec<usize> = paths
        .iter()
        .filter_map(|p| {
            role_paths
                .iter()
                .position(|r| *r == p.role_path && p.role_path != xr::Path::NULL)
        })
        .collect();
    roles.sort_unstable();
    roles.dedup();
    Ok(roles)
}

/// A hand's 26 joints in `local`, where the runtime tracks it now.
fn locate_joints(
    local: &xr::Space,
    tracker: &xr::HandTracker,
    time: xr::Time,
) -> Result<Option<Vec<Option<TrackedPose>>>, XrError> {
    let Some(joints) = local.locate_hand_joints(tracker, time)? else {
        return Ok(None);
    };
    let valid = xr::SpaceLocationFlags::POSITION_VALID | xr::SpaceLocationFlags::ORIENTATION_VALID;
    Ok(Some(
        joints
            .iter()
            .take(HAND_JOINTS.len())
            .map(|j| {
                j.location_flags
                    .contains(valid)
                    .then(|| tracked(&Pose::from_xr(&j.pose)))
            })
            .collect(),
    ))
}

/// An input action of `kind` named `name`, for any device (no subaction paths).
fn create_input(set: &xr::ActionSet, name: &str, kind: Kind) -> Result<InputAction, XrError> {
    Ok(match kind {
        Kind::Button => InputAction::Button(set.create_action(name, name, &[])?),
        Kind::Axis => InputAction::Axis(set.create_action(name, name, &[])?),
        Kind::Stick => InputAction::Stick(set.create_action(name, name, &[])?),
    })
}

fn binding(action: &InputAction, path: xr::Path) -> xr::Binding<'_> {
    match action {
        InputAction::Button(a) => xr::Binding::new(a, path),
        InputAction::Axis(a) => xr::Binding::new(a, path),
        InputAction::Stick(a) => xr::Binding::new(a, path),
    }
}

#[derive(Clone, Copy)]
enum Kind {
    Button,
    Axis,
    Stick,
}

/// A hand's index and an input's index in its list.
struct InputRef(usize, usize);

/// An action name OpenXR takes: lower case, digits, `_`, at most 63 bytes;
/// `device` a hand's name or a tracker's role.
fn action_name(profile: Profile, device: &str, path: &str) -> String {
    let input = path.trim_start_matches("/input/").replace('/', "_");
    let mut name = format!("{}_{device}_{input}", profile.tag());
    name.truncate(63);
    name
}

/// The inputs' values in order: an inactive input reads 0.
fn read_inputs<G>(
    session: &xr::Session<G>,
    actions: &[InputAction],
) -> Result<DeviceInputs, XrError> {
    let mut out = DeviceInputs::default();
    for action in actions {
        match action {
            InputAction::Button(a) => {
                let s = a.state(session, xr::Path::NULL)?;
                out.buttons.push(s.is_active && s.current_state);
            }
            InputAction::Axis(a) => {
                let s = a.state(session, xr::Path::NULL)?;
                out.axes.push(if s.is_active {
                    f64::from(s.current_state)
                } else {
                    0.0
                });
            }
            InputAction::Stick(a) => {
                let s = a.state(session, xr::Path::NULL)?;
                let v = s.current_state;
                out.sticks.push(if s.is_active {
                    [f64::from(v.x), f64::from(v.y)]
                } else {
                    [0.0, 0.0]
                });
            }
        }
    }
    Ok(out)
}

/// `space` in `local` at `time` with its velocities, where its position
/// and orientation are valid. (The `openxr` crate's `Space::relate` hands
/// the runtime an `XrSpaceVelocity` whose flags are not set, which the
/// core validation layer rightly refuses: both structs are zeroed here.)
fn locate(
    space: &xr::Space,
    local: &xr::Space,
    time: xr::Time,
) -> Result<Option<TrackedPose>, XrError> {
    use xr::sys;
    // SAFETY: zeroed output structs are valid once `ty` and `next` are set.
    let mut velocity: sys::SpaceVelocity = unsafe { std::mem::zeroed() };
    velocity.ty = sys::SpaceVelocity::TYPE;
    // SAFETY: as above.
    let mut location: sys::SpaceLocation = unsafe { std::mem::zeroed() };
    location.ty = sys::SpaceLocation::TYPE;
    location.next = &mut velocity as *mut _ as *mut std::ffi::c_void;
    // SAFETY: valid space handles of one session; the chain lives through the call.
    let result = unsafe {
        (space.instance().fp().locate_space)(space.as_raw(), local.as_raw(), time, &mut location)
    };
    if result.into_raw() < 0 {
        return Err(XrError::Xr(result));
    }
    let valid = xr::SpaceLocationFlags::POSITION_VALID | xr::SpaceLocationFlags::ORIENTATION_VALID;
    if !location.location_flags.contains(valid) {
        return Ok(None);
    }
    let pose = Pose::from_xr(&location.pose);
    let v = |x: xr::Vector3f| DVec3::new(f64::from(x.x), f64::from(x.y), f64::from(x.z));
    Ok(Some(TrackedPose {
        position_m: pose.translation_m,
        rotation: pose.rotation,
        linear_m_s: velocity
            .velocity_flags
            .contains(xr::SpaceVelocityFlags::LINEAR_VALID)
            .then(|| v(velocity.linear_velocity)),
        angular_rad_s: velocity
            .velocity_flags
            .contains(xr::SpaceVelocityFlags::ANGULAR_VALID)
            .then(|| v(velocity.angular_velocity)),
    }))
}

/// A pose as the avatar's frames carry it.
pub fn tracked(pose: &Pose) -> TrackedPose {
    TrackedPose::at(pose.translation_m, pose.rotation)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn action_names_are_ones_openxr_takes_and_unique() {
        let mut names = std::collections::HashSet::new();
        for profile in Profile::ALL {
            for hand in Hand::BOTH {
                let inputs = profile.inputs(Some(hand));
                for path in inputs
                    .buttons
                    .iter()
                    .chain(inputs.axes)
                    .chain(inputs.sticks)
                {
                    let name = action_name(profile, hand.name(), path);
                    assert!(name.len() < 64, "{name}");
                    assert!(
                        name.chars()
                            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_'),
                        "{name}"
                    );
                    assert!(names.insert(name.clone()), "{name} twice");
                }
            }
        }
        // The trackers' inputs, per role, and their pose actions.
        let inputs = Profile::ViveTracker.inputs(None);
        for role in TRACKER_ROLES {
            for path in inputs
                .buttons
                .iter()
                .chain(inputs.axes)
                .chain(inputs.sticks)
            {
                let name = action_name(Profile::ViveTracker, role, path);
                assert!(name.len() < 64, "{name}");
                assert!(names.insert(name.clone()), "{name} twice");
            }
            assert!(names.insert(format!("avatar_tracker_{role}")));
        }
        assert_eq!(
            action_name(Profile::OculusTouch, "left", "/input/x/click"),
            "oculus_touch_controller_left_x_click"
        );
        assert_eq!(
            action_name(Profile::ViveTracker, "waist", "/input/menu/click"),
            "htc_vive_tracker_waist_menu_click"
        );
    }
}
