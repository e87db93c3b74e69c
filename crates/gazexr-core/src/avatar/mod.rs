//! The rest of the avatar as the OpenXR headset device gives it to a lab's
//! modules (DESIGN §10): the frames' names, the joypad's input order
//! ([`joypad`]), and what happens to a tracked pose on its way out
//! ([`poses`]: the jump filter, the last pose held while tracking is
//! lost, the root frame aligned to the head). Pure: no clock, no I/O.

pub mod custom;
pub mod joypad;
pub mod poses;

/// The root of every tracked pose: OpenXR's LOCAL space (+x right, +y up,
/// −z forward, metres).
pub const ROOT_RAW: &str = "openxr_origin_raw";
/// The root a lab's modules read poses in: a child of [`ROOT_RAW`], the
/// identity until it is aligned to the head (`alignRootFrameToHeadset`).
pub const ROOT: &str = "openxr_origin";
/// The headset (VIEW).
pub const HEAD: &str = "openxr_head";
/// The hands' grip poses.
pub const LEFT_HAND: &str = "openxr_left_hand";
pub const RIGHT_HAND: &str = "openxr_right_hand";
/// The gaze, under the head.
pub const GAZE: &str = "gaze_eyes_pose";

/// `XR_HTCX_vive_tracker_interaction`'s roles, in the order the joypad
/// takes the trackers' inputs (after the two hands).
pub const TRACKER_ROLES: [&str; 13] = [
    "handheld_object",
    "left_foot",
    "right_foot",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_knee",
    "right_knee",
    "waist",
    "chest",
    "camera",
    "keyboard",
];

/// The frame of the tracker with `role`: `vive_tracker_<role>_pose`.
pub fn tracker_frame(role: &str) -> String {
    format!("vive_tracker_{role}_pose")
}

/// `XR_EXT_hand_tracking`'s 26 joints (`XrHandJointEXT` order).
pub const HAND_JOINTS: [&str; 26] = [
    "palm",
    "wrist",
    "thumb_metacarpal",
    "thumb_proximal",
    "thumb_distal",
    "thumb_tip",
    "index_metacarpal",
    "index_proximal",
    "index_intermediate",
    "index_distal",
    "index_tip",
    "middle_metacarpal",
    "middle_proximal",
    "middle_intermediate",
    "middle_distal",
    "middle_tip",
    "ring_metacarpal",
    "ring_proximal",
    "ring_intermediate",
    "ring_distal",
    "ring_tip",
    "little_metacarpal",
    "little_proximal",
    "little_intermediate",
    "little_distal",
    "little_tip",
];

/// One of the operator's hands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Hand {
    Left,
    Right,
}

impl Hand {
    pub const BOTH: [Hand; 2] = [Hand::Left, Hand::Right];

    pub fn name(self) -> &'static str {
        match self {
            Hand::Left => "left",
            Hand::Right => "right",
        }
    }

    /// Its grip pose's frame.
    pub fn frame(self) -> &'static str {
        match self {
            Hand::Left => LEFT_HAND,
            Hand::Right => RIGHT_HAND,
        }
    }
}

/// The frame of a hand-tracking joint: `openxr_<left|right>_hand_joint_<joint>`.
pub fn hand_joint_frame(hand: Hand, joint: &str) -> String {
    format!("openxr_{}_hand_joint_{joint}", hand.name())
}

/// Every frame a pose is published as, before labels: the root, the head,
/// the hands, the gaze, each tracker role's and each hand joint's.
pub fn frame_names() -> Vec<String> {
    let mut names: Vec<String> = [ROOT, HEAD, LEFT_HAND, RIGHT_HAND, GAZE]
        .map(str::to_owned)
        .to_vec();
    names.extend(TRACKER_ROLES.iter().map(|r| tracker_frame(r)));
    for hand in Hand::BOTH {
        names.extend(HAND_JOINTS.iter().map(|j| hand_joint_frame(hand, j)));
    }
    names
}
