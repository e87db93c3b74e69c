//! The rest of the avatar on YARP (DESIGN §10), as the OpenXR headset
//! device gives it to a lab's modules: each VR frame the head and the
//! hands become frame transforms under `openxr_origin_raw` (jump-filtered,
//! held while lost), `openxr_origin` the root a lab aligns to the head, and
//! the controllers' inputs a joypad in the device's order.
//!
//! [`AvatarFrames`] is the glue's pure part (one frame in, what to publish
//! out); the publisher thread that sends it lives beside it, so that a slow
//! or missing server never holds up a display frame.

use gazexr_core::avatar::joypad::{DeviceInputs, Joypad, Profile};
use gazexr_core::avatar::poses::{root_aligned_to, Held, JumpFilter, PoseHold, TrackedPose};
use gazexr_core::avatar::{self, Hand};
use gazexr_xr::avatar::AvatarReading;
use serde::Serialize;

use crate::config::AvatarConfig;

/// What the headset read in one frame, handed to the publisher.
#[derive(Debug, Clone, Default)]
pub struct AvatarFrame {
    /// The frame's display time, Unix seconds (what the transforms are stamped with).
    pub stamp_unix_s: f64,
    /// The headset (VIEW) in LOCAL, where the runtime located it.
    pub head: Option<TrackedPose>,
    /// The hands' controllers.
    pub reading: AvatarReading,
}

/// One transform to publish: `child`'s pose in `parent`.
#[derive(Debug, Clone, PartialEq)]
pub struct Published {
    pub parent: String,
    pub child: String,
    pub pose: TrackedPose,
}

/// What one frame publishes: the transforms and the joypad.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Outgoing {
    pub stamp_unix_s: f64,
    pub transforms: Vec<Published>,
    pub joypad: Joypad,
    /// The profile each hand is bound to (`none` where it is none the
    /// joypad knows), for `get{Left,Right}HandInteractionProfile`.
    pub profiles: [&'static str; 2],
}

/// A tracked device's way out: the jump filter, then the hold.
#[derive(Debug, Clone)]
struct Device {
    filter: Option<JumpFilter>,
    hold: PoseHold,
}

impl Device {
    fn new(config: &AvatarConfig, period_s: f64) -> Self {
        Self {
            filter: config
                .jump_filter
                .then(|| JumpFilter::new(config.jump_checks(period_s))),
            hold: PoseHold::new(config.lost_timeout_s),
        }
    }

    fn step(&mut self, t_s: f64, pose: Option<TrackedPose>) -> Option<TrackedPose> {
        let filtered = match (&mut self.filter, pose.filter(TrackedPose::is_sane)) {
            (Some(f), Some(p)) => Some(f.filter(t_s, p)),
            (_, p) => p,
        };
        match self.hold.step(t_s, filtered) {
            Held::Fresh(p) | Held::Last(p) => Some(p),
            Held::Gone => {
                // Gone: a pose seen again starts over, unfiltered.
                if let Some(f) = &mut self.filter {
                    f.reset();
                }
                None
            }
        }
    }
}

/// The avatar's frames and joypad from each frame's readings.
pub struct AvatarFrames {
    config: AvatarConfig,
    head: Device,
    hands: [Device; 2],
    /// `openxr_origin` in `openxr_origin_raw`.
    root: TrackedPose,
    last_head: Option<TrackedPose>,
}

impl AvatarFrames {
    /// For frames `period_s` apart (the jump filter's prediction).
    pub fn new(config: &AvatarConfig, period_s: f64) -> Self {
        Self {
            config: config.clone(),
            head: Device::new(config, period_s),
            hands: [Device::new(config, period_s), Device::new(config, period_s)],
            root: identity(),
            last_head: None,
        }
    }

    /// `alignRootFrameToHeadset`: the root to the head's heading and
    /// position as last published; `false` without a head.
    pub fn align_root_to_head(&mut self) -> bool {
        match self.last_head.as_ref().and_then(root_aligned_to) {
            Some(root) => {
                self.root = root;
                true
            }
            None => false,
        }
    }

    /// `resetTransforms` and a runtime's re-centring of LOCAL: the root
    /// back at the raw root, every device's filter and hold started over.
    pub fn reset(&mut self, period_s: f64) {
        self.root = identity();
        self.head = Device::new(&self.config, period_s);
        self.hands = [
            Device::new(&self.config, period_s),
            Device::new(&self.config, period_s),
        ];
    }

    /// What to publish for `frame`, at `t_s` on the caller's clock (the
    /// filters' and holds' time).
    pub fn step(&mut self, t_s: f64, frame: &AvatarFrame) -> Outgoing {
        let label = |name: &str| self.config.label(name).to_owned();
        let raw = label(avatar::ROOT_RAW);
        let mut transforms = vec![Published {
            parent: raw.clone(),
            child: label(avatar::ROOT),
            pose: self.root,
        }];
        let head = self.head.step(t_s, frame.head);
        self.last_head = head.or(self.last_head);
        if let Some(pose) = head {
            transforms.push(Published {
                parent: raw.clone(),
                child: label(avatar::HEAD),
                pose,
            });
        }
        let mut devices = Vec::new();
        let mut profiles = ["none"; 2];
        for (h, hand) in Hand::BOTH.into_iter().enumerate() {
            let reading = frame.reading.hands[h].as_ref();
            let grip = self.hands[h].step(t_s, reading.and_then(|r| r.grip));
            if let Some(pose) = grip {
                transforms.push(Published {
                    parent: raw.clone(),
                    child: label(hand.frame()),
                    pose,
                });
            }
            let profile = reading.and_then(|r| r.profile);
            profiles[h] = profile.map_or("none", Profile::tag);
            // A bound hand counts in the joypad with its profile's inputs,
            // zeros where they were not read.
            if let Some(p) = profile {
                let inputs = reading
                    .and_then(|r| r.inputs.clone())
                    .unwrap_or_else(|| DeviceInputs::zero(&p.inputs(Some(hand))));
                devices.push(inputs);
            }
        }
        Outgoing {
            stamp_unix_s: frame.stamp_unix_s,
            transforms,
            joypad: Joypad::assemble(&devices, self.config.stick_as_axis),
            profiles,
        }
    }
}

fn identity() -> TrackedPose {
    TrackedPose::at(glam::DVec3::ZERO, glam::DQuat::IDENTITY)
}

/// A frame's avatar as the headset's frame log records it.
#[derive(Debug, Clone, Serialize)]
pub struct AvatarRecord {
    pub hands: [Option<HandRecord>; 2],
}

#[derive(Debug, Clone, Serialize)]
pub struct HandRecord {
    pub profile: &'static str,
    /// `[x, y, z]` metres, `[x, y, z, w]`, in LOCAL.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub grip: Option<([f64; 3], [f64; 4])>,
    pub buttons: Vec<bool>,
    pub axes: Vec<f64>,
    pub sticks: Vec<[f64; 2]>,
}

impl AvatarRecord {
    pub fn of(reading: &AvatarReading) -> Self {
        Self {
            hands: [0, 1].map(|h| {
                reading.hands[h].as_ref().map(|r| {
                    let inputs = r.inputs.clone().unwrap_or_default();
                    HandRecord {
                        profile: r.profile.map_or("none", Profile::tag),
                        grip: r
                            .grip
                            .map(|g| (g.position_m.to_array(), g.rotation.to_array())),
                        buttons: inputs.buttons,
                        axes: inputs.axes,
                        sticks: inputs.sticks,
                    }
                })
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gazexr_xr::avatar::HandReading;
    use glam::{DQuat, DVec3};

    fn config() -> AvatarConfig {
        crate::config::Config::default().avatar
    }

    fn at(x: f64) -> TrackedPose {
        TrackedPose::at(DVec3::new(x, 1.6, 0.0), DQuat::from_rotation_y(0.4))
    }

    #[test]
    fn a_frame_publishes_the_roots_the_head_and_the_hands_and_the_joypad() {
        let mut frames = AvatarFrames::new(&config(), 0.011);
        let mut reading = AvatarReading::default();
        let mut right = DeviceInputs::zero(&Profile::OculusTouch.inputs(Some(Hand::Right)));
        right.buttons[1] = true; // B
        reading.hands[1] = Some(HandReading {
            profile: Some(Profile::OculusTouch),
            grip: Some(at(0.3)),
            inputs: Some(right),
        });
        reading.hands[0] = Some(HandReading {
            profile: Some(Profile::OculusTouch),
            grip: None,
            inputs: None,
        });
        let out = frames.step(
            0.0,
            &AvatarFrame {
                stamp_unix_s: 1.0e9,
                head: Some(at(0.0)),
                reading,
            },
        );
        let names: Vec<_> = out
            .transforms
            .iter()
            .map(|t| (t.parent.as_str(), t.child.as_str()))
            .collect();
        assert_eq!(
            names,
            [
                ("openxr_origin_raw", "openxr_origin"),
                ("openxr_origin_raw", "openxr_head"),
                ("openxr_origin_raw", "openxr_right_hand"),
            ]
        );
        assert_eq!(out.transforms[1].pose, at(0.0));
        // Left (4 buttons, zeros: not read), then right: B is button 5.
        assert_eq!(out.joypad.buttons, [0., 0., 0., 0., 0., 1., 0.]);
        assert_eq!(out.profiles, ["oculus_touch_controller"; 2]);
    }

    #[test]
    fn labels_rename_and_the_root_aligns_to_the_head_s_heading() {
        let mut c = config();
        c.labels.insert("openxr_head".into(), "head_vr".into());
        let mut frames = AvatarFrames::new(&c, 0.011);
        assert!(!frames.align_root_to_head(), "no head yet");
        let frame = AvatarFrame {
            stamp_unix_s: 0.0,
            head: Some(at(0.2)),
            reading: AvatarReading::default(),
        };
        frames.step(0.0, &frame);
        assert!(frames.align_root_to_head());
        let out = frames.step(0.011, &frame);
        assert_eq!(out.transforms[1].child, "head_vr");
        let root = out.transforms[0].pose;
        assert_eq!(root.position_m, at(0.2).position_m);
        assert!(root.rotation.angle_between(DQuat::from_rotation_y(0.4)) < 1e-7);
        frames.reset(0.011);
        assert_eq!(frames.step(0.022, &frame).transforms[0].pose, identity());
    }
}
