//! The joypad a lab's modules read (DESIGN §10): the controllers' and the
//! trackers' buttons, axes and sticks in the OpenXR headset device's order,
//! so that the button and axis indices in existing modules stay valid.
//!
//! The order: the left hand, the right hand, then each connected tracker by
//! [`super::TRACKER_ROLES`] order; within each, its bound profile's inputs
//! in the order of [`Profile::inputs`]. With `stick_as_axis` the sticks are
//! no sticks: each is two more axes (x, y) after all the axes.

use super::Hand;

/// An interaction profile the joypad knows the inputs of.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Profile {
    /// `/interaction_profiles/khr/simple_controller`.
    KhrSimple,
    /// `/interaction_profiles/oculus/touch_controller`.
    OculusTouch,
    /// `/interaction_profiles/htc/vive_controller`.
    HtcVive,
    /// `/interaction_profiles/valve/index_controller` (which the device
    /// does not bind; its order here is gazexr's).
    ValveIndex,
    /// `/interaction_profiles/htc/vive_tracker_htcx`.
    ViveTracker,
}

/// A profile's inputs for one hand, each an OpenXR input subpath.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Inputs {
    /// Boolean inputs, 0 or 1.
    pub buttons: &'static [&'static str],
    /// Float inputs: triggers and squeezes in [0, 1].
    pub axes: &'static [&'static str],
    /// 2-D inputs (thumbsticks, trackpads), each in [−1, 1]².
    pub sticks: &'static [&'static str],
}

impl Profile {
    pub const ALL: [Profile; 5] = [
        Profile::KhrSimple,
        Profile::OculusTouch,
        Profile::HtcVive,
        Profile::ValveIndex,
        Profile::ViveTracker,
    ];

    /// Its OpenXR path.
    pub fn path(self) -> &'static str {
        match self {
            Profile::KhrSimple => "/interaction_profiles/khr/simple_controller",
            Profile::OculusTouch => "/interaction_profiles/oculus/touch_controller",
            Profile::HtcVive => "/interaction_profiles/htc/vive_controller",
            Profile::ValveIndex => "/interaction_profiles/valve/index_controller",
            Profile::ViveTracker => "/interaction_profiles/htc/vive_tracker_htcx",
        }
    }

    /// The short name the RPC's `get{Left,Right}HandInteractionProfile`
    /// answers (the device's tags).
    pub fn tag(self) -> &'static str {
        match self {
            Profile::KhrSimple => "khr_simple_controller",
            Profile::OculusTouch => "oculus_touch_controller",
            Profile::HtcVive => "htc_vive_controller",
            Profile::ValveIndex => "valve_index_controller",
            Profile::ViveTracker => "htc_vive_tracker",
        }
    }

    pub fn from_path(path: &str) -> Option<Profile> {
        Profile::ALL.into_iter().find(|p| p.path() == path)
    }

    /// The inputs a device bound to this profile gives the joypad; the
    /// Oculus Touch's buttons differ by hand (X, Y and menu on the left).
    pub fn inputs(self, hand: Option<Hand>) -> Inputs {
        const TRIGGER_SQUEEZE: &[&str] = &["/input/trigger/value", "/input/squeeze/value"];
        const VIVE: Inputs = Inputs {
            buttons: &[
                "/input/menu/click",
                "/input/trigger/click",
                "/input/squeeze/click",
                "/input/trackpad/click",
            ],
            axes: &["/input/trigger/value"],
            sticks: &["/input/trackpad"],
        };
        match (self, hand) {
            (Profile::KhrSimple, _) => Inputs {
                buttons: &["/input/select/click", "/input/menu/click"],
                axes: &[],
                sticks: &[],
            },
            (Profile::OculusTouch, Some(Hand::Left)) => Inputs {
                buttons: &[
                    "/input/menu/click",
                    "/input/x/click",
                    "/input/y/click",
                    "/input/thumbstick/click",
                ],
                axes: TRIGGER_SQUEEZE,
                sticks: &["/input/thumbstick"],
            },
            (Profile::OculusTouch, _) => Inputs {
                buttons: &[
                    "/input/a/click",
                    "/input/b/click",
                    "/input/thumbstick/click",
                ],
                axes: TRIGGER_SQUEEZE,
                sticks: &["/input/thumbstick"],
            },
            (Profile::HtcVive | Profile::ViveTracker, _) => VIVE,
            (Profile::ValveIndex, _) => Inputs {
                buttons: &[
                    "/input/a/click",
                    "/input/b/click",
                    "/input/trigger/click",
                    "/input/thumbstick/click",
                    "/input/trackpad/touch",
                ],
                axes: &[
                    "/input/trigger/value",
                    "/input/squeeze/value",
                    "/input/squeeze/force",
                ],
                sticks: &["/input/thumbstick", "/input/trackpad"],
            },
        }
    }
}

/// What one device (a hand or a tracker) reads this frame, in its
/// profile's order ([`Profile::inputs`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DeviceInputs {
    pub buttons: Vec<bool>,
    pub axes: Vec<f64>,
    pub sticks: Vec<[f64; 2]>,
}

impl DeviceInputs {
    /// All zero, sized for `inputs`: a device bound but not read this frame.
    pub fn zero(inputs: &Inputs) -> Self {
        Self {
            buttons: vec![false; inputs.buttons.len()],
            axes: vec![0.0; inputs.axes.len()],
            sticks: vec![[0.0; 2]; inputs.sticks.len()],
        }
    }
}

/// The joypad's values, in its order: what the joypad server streams.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Joypad {
    /// 0 or 1.
    pub buttons: Vec<f64>,
    pub axes: Vec<f64>,
    pub sticks: Vec<[f64; 2]>,
}

impl Joypad {
    /// The devices' inputs in the joypad's order (`devices` already in
    /// hand, hand, trackers-by-role order). A value that is no number is 0,
    /// and every value is clamped to its range (buttons 0/1, axes and
    /// sticks [−1, 1]): a runtime's glitch never reaches a module as more.
    pub fn assemble(devices: &[DeviceInputs], stick_as_axis: bool) -> Joypad {
        let clean = |v: f64| {
            if v.is_finite() {
                v.clamp(-1.0, 1.0)
            } else {
                0.0
            }
        };
        let mut joypad = Joypad::default();
        for d in devices {
            joypad
                .buttons
                .extend(d.buttons.iter().map(|b| f64::from(u8::from(*b))));
            joypad.axes.extend(d.axes.iter().map(|a| clean(*a)));
            joypad
                .sticks
                .extend(d.sticks.iter().map(|s| [clean(s[0]), clean(s[1])]));
        }
        if stick_as_axis {
            let sticks = std::mem::take(&mut joypad.sticks);
            joypad.axes.extend(sticks.into_iter().flatten());
        }
        joypad
    }

    /// Whether the counts differ from `other`'s: the joypad server is then
    /// made again with the new counts (a controller bound to another
    /// profile, a tracker connected), as the device does.
    pub fn shape_differs(&self, other: &Joypad) -> bool {
        (self.buttons.len(), self.axes.len(), self.sticks.len())
            != (other.buttons.len(), other.axes.len(), other.sticks.len())
    }
}
