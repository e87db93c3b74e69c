//! The rest of the avatar on YARP (DESIGN §10), as the OpenXR headset
//! device gives it to a lab's modules: each VR frame the head and the
//! hands become frame transforms under `openxr_origin_raw` (jump-filtered,
//! held while lost), `openxr_origin` the root a lab aligns to the head, and
//! the controllers' inputs a joypad in the device's order.
//!
//! [`AvatarFrames`] is the glue's pure part (one frame in, what to publish
//! out); the publisher thread that sends it lives beside it, so that a slow
//! or missing server never holds up a display frame.

use std::collections::BTreeSet;
use std::net::IpAddr;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use gazexr_core::avatar::custom::CustomPose;
use gazexr_core::avatar::joypad::{DeviceInputs, Joypad, Profile};
use gazexr_core::avatar::poses::{root_aligned_to, Held, JumpFilter, PoseHold, TrackedPose};
use gazexr_core::avatar::{self, Hand};
use gazexr_sync::{error_chain, Latest};
use gazexr_xr::avatar::AvatarReading;
use gazexr_yarp::frames::{FrameTransform, TransformSetter};
use gazexr_yarp::joypad::{JoypadLayout, JoypadServer, JoypadServerConfig, JoypadState};
use gazexr_yarp::name::NameServer;
use serde::Serialize;

use crate::config::{AvatarConfig, Config};
use crate::failing::{Failing, Said};

/// What the headset read in one frame, handed to the publisher.
#[derive(Debug, Clone, Default)]
pub struct AvatarFrame {
    /// When the headset handed the frame over, Unix seconds (what its
    /// transforms are stamped with, as the device stamps its own).
    pub stamp_unix_s: f64,
    /// The headset (VIEW) in LOCAL, where the runtime located it.
    pub head: Option<TrackedPose>,
    /// The hands' controllers.
    pub reading: AvatarReading,
    /// The eye gaze in the headset's frame (VIEW): at its origin, its −z
    /// along the gaze, where the eye tracker gave one.
    pub gaze_in_head: Option<TrackedPose>,
}

/// One transform to publish: `child`'s pose in `parent`.
#[derive(Debug, Clone, PartialEq)]
pub struct Published {
    pub parent: String,
    pub child: String,
    pub pose: TrackedPose,
    /// A static custom pose's: the server keeps it without expiry.
    pub is_static: bool,
}

impl Published {
    fn tracked(parent: &str, child: String, pose: TrackedPose) -> Self {
        Self {
            parent: parent.to_owned(),
            child,
            pose,
            is_static: false,
        }
    }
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

    /// Held but never filtered: the gaze (a saccade is no glitch), the
    /// hands' joints (as the device: a hand found again is no glitch).
    fn unfiltered(config: &AvatarConfig) -> Self {
        Self {
            filter: None,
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

/// A custom pose as configured and as the RPC last set it.
#[derive(Debug, Clone)]
struct Custom {
    name: String,
    parent: String,
    pose: CustomPose,
    is_static: bool,
}

/// The avatar's frames and joypad from each frame's readings.
pub struct AvatarFrames {
    config: AvatarConfig,
    head: Device,
    hands: [Device; 2],
    /// By role ([`avatar::TRACKER_ROLES`]).
    trackers: Vec<Device>,
    /// Per hand, by joint ([`avatar::HAND_JOINTS`]).
    joints: [Vec<Device>; 2],
    gaze: Device,
    custom: Vec<Custom>,
    /// `openxr_origin` in `openxr_origin_raw`.
    root: TrackedPose,
    last_head: Option<TrackedPose>,
}

impl AvatarFrames {
    /// For frames `period_s` apart (the jump filter's prediction).
    pub fn new(config: &AvatarConfig, period_s: f64) -> Self {
        let devices = |n: usize| vec![Device::new(config, period_s); n];
        // The hands' joints are held but never filtered, as the device's.
        let joints = |n: usize| vec![Device::unfiltered(config); n];
        Self {
            config: config.clone(),
            head: Device::new(config, period_s),
            hands: [Device::new(config, period_s), Device::new(config, period_s)],
            trackers: devices(avatar::TRACKER_ROLES.len()),
            joints: [
                joints(avatar::HAND_JOINTS.len()),
                joints(avatar::HAND_JOINTS.len()),
            ],
            gaze: Device::unfiltered(config),
            custom: config
                .custom_poses
                .iter()
                .filter_map(|c| {
                    Some(Custom {
                        name: c.name.clone(),
                        parent: c.parent.clone(),
                        pose: c.pose()?,
                        is_static: c.static_pose,
                    })
                })
                .collect(),
            root: identity(),
            last_head: None,
        }
    }

    /// `setCustomPoseRelativePosition`: whether a custom pose has that name.
    pub fn set_custom_position(&mut self, name: &str, position_m: [f64; 3]) -> bool {
        self.custom_mut(name, position_m)
            .map(|c| c.pose.set_position(position_m))
            .is_some()
    }

    /// `setCustomPoseRelativeOrientation` (radians, in the pose's order).
    pub fn set_custom_angles(&mut self, name: &str, angles_rad: [f64; 3]) -> bool {
        self.custom_mut(name, angles_rad)
            .map(|c| c.pose.set_angles(angles_rad))
            .is_some()
    }

    /// The custom pose `name`, where `values` are all finite.
    fn custom_mut(&mut self, name: &str, values: [f64; 3]) -> Option<&mut Custom> {
        if !values.iter().all(|v| v.is_finite()) {
            return None;
        }
        self.custom.iter_mut().find(|c| c.name == name)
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
        let custom = std::mem::take(&mut self.custom);
        *self = Self::new(&self.config, period_s);
        // What the RPC set stays.
        self.custom = custom;
    }

    /// What to publish for `frame`, at `t_s` on the caller's clock (the
    /// filters' and holds' time).
    pub fn step(&mut self, t_s: f64, frame: &AvatarFrame) -> Outgoing {
        let config = &self.config;
        let label = |name: &str| config.label(name).to_owned();
        let raw = label(avatar::ROOT_RAW);
        let mut transforms = vec![Published::tracked(&raw, label(avatar::ROOT), self.root)];
        let head = self.head.step(t_s, frame.head);
        self.last_head = head.or(self.last_head);
        if let Some(pose) = head {
            transforms.push(Published::tracked(&raw, label(avatar::HEAD), pose));
        }
        // Under the head, only while the head is published.
        let gaze = self.gaze.step(t_s, frame.gaze_in_head);
        if let (Some(pose), Some(_)) = (gaze, head) {
            transforms.push(Published::tracked(
                &label(avatar::HEAD),
                label(avatar::GAZE),
                pose,
            ));
        }
        let mut devices = Vec::new();
        let mut profiles = ["none"; 2];
        for (h, hand) in Hand::BOTH.into_iter().enumerate() {
            let reading = frame.reading.hands[h].as_ref();
            let grip = self.hands[h].step(t_s, reading.and_then(|r| r.grip));
            if let Some(pose) = grip {
                transforms.push(Published::tracked(&raw, label(hand.frame()), pose));
            }
            let profile = reading.and_then(|r| r.profile);
            profiles[h] = profile.map_or("none", Profile::tag);
            // A bound hand counts in the joypad with its profile's inputs,
            // zeros where they were not read.
            if let Some(p) = profile {
                devices.push(
                    reading
                        .and_then(|r| r.inputs.clone())
                        .unwrap_or_else(|| DeviceInputs::zero(&p.inputs(Some(hand)))),
                );
            }
            let joints = frame.reading.hand_joints[h].as_deref().unwrap_or_default();
            for (j, device) in self.joints[h].iter_mut().enumerate() {
                let joint = joints.get(j).copied().flatten();
                if let Some(pose) = device.step(t_s, joint) {
                    let name = avatar::hand_joint_frame(hand, avatar::HAND_JOINTS[j]);
                    transforms.push(Published::tracked(&raw, label(&name), pose));
                }
            }
        }
        // The trackers after the hands, in role order; a connected one is
        // in the joypad whether or not its pose is valid now.
        for (role, device) in self.trackers.iter_mut().enumerate() {
            let reading = frame.reading.trackers.iter().find(|t| t.role == role);
            if let Some(pose) = device.step(t_s, reading.and_then(|r| r.pose)) {
                let name = avatar::tracker_frame(avatar::TRACKER_ROLES[role]);
                transforms.push(Published::tracked(&raw, label(&name), pose));
            }
            if let Some(r) = reading {
                devices.push(
                    r.inputs
                        .clone()
                        .unwrap_or_else(|| DeviceInputs::zero(&Profile::ViveTracker.inputs(None))),
                );
            }
        }
        let custom = self.custom_poses(&transforms);
        transforms.extend(custom);
        Outgoing {
            stamp_unix_s: frame.stamp_unix_s,
            transforms,
            joypad: Joypad::assemble(&devices, self.config.stick_as_axis),
            profiles,
        }
    }

    /// The custom poses, in their order: a dynamic one in the root, from its
    /// parent's pose there (a published frame, by name or label, or a custom
    /// pose before it, or the root itself), where that parent is published
    /// now; a static one its offsets alone, under its parent, always.
    fn custom_poses(&self, tracked: &[Published]) -> Vec<Published> {
        let root = self.config.label(avatar::ROOT);
        let root_from_raw = invert(&self.root);
        let mut out: Vec<Published> = Vec::new();
        // Each custom pose computed so far, in the root (where its parent was).
        let mut in_root: Vec<(&str, TrackedPose)> = Vec::new();
        for c in &self.custom {
            let parent = if c.parent == root || c.parent == avatar::ROOT {
                Some(identity())
            } else if let Some((_, p)) = in_root.iter().find(|(n, _)| *n == c.parent) {
                Some(*p)
            } else {
                self.in_raw(tracked, &c.parent, 0)
                    .map(|p| compose(&root_from_raw, &p))
            };
            if c.is_static {
                let (position_m, rotation) = c.pose.offsets();
                let pose = TrackedPose::at(position_m, rotation);
                if let Some(parent) = parent {
                    in_root.push((&c.name, compose(&parent, &pose)));
                }
                out.push(Published {
                    parent: c.parent.clone(),
                    child: c.name.clone(),
                    pose,
                    is_static: true,
                });
                continue;
            }
            let Some(parent) = parent else { continue };
            let (position_m, rotation) = c.pose.from_parent(parent.position_m, parent.rotation);
            let pose = TrackedPose::at(position_m, rotation);
            in_root.push((&c.name, pose));
            out.push(Published {
                parent: root.to_owned(),
                child: c.name.clone(),
                pose,
                is_static: false,
            });
        }
        out
    }

    /// Frame `name`'s pose in the raw root this frame, through its
    /// published parents (the gaze is under the head).
    fn in_raw(&self, tracked: &[Published], name: &str, depth: usize) -> Option<TrackedPose> {
        let raw = self.config.label(avatar::ROOT_RAW);
        let t = tracked
            .iter()
            .find(|t| t.child == name || t.child == self.config.label(name))?;
        if t.parent == raw {
            return Some(t.pose);
        }
        // Two levels at most are published (the gaze under the head).
        (depth < 2)
            .then(|| self.in_raw(tracked, &t.parent, depth + 1))
            .flatten()
            .map(|parent| compose(&parent, &t.pose))
    }
}

/// `a · b` of two rigid poses.
fn compose(a: &TrackedPose, b: &TrackedPose) -> TrackedPose {
    TrackedPose::at(
        a.position_m + a.rotation * b.position_m,
        a.rotation * b.rotation,
    )
}

fn invert(a: &TrackedPose) -> TrackedPose {
    let rotation = a.rotation.inverse();
    TrackedPose::at(-(rotation * a.position_m), rotation)
}

/// The avatar published from a thread of its own: each frame handed in
/// ([`Self::put`]) becomes one `setTransformsRPC` and the joypad's state,
/// so a slow or missing server never holds up a display frame.
pub struct AvatarPublisher {
    frames: Arc<Latest<AvatarFrame>>,
    state: Arc<Mutex<Shared>>,
    thread: Option<JoinHandle<()>>,
}

/// What the publisher thread and the RPC share.
struct Shared {
    avatar: AvatarFrames,
    period_s: f64,
    /// The profiles the last frame had bound, per hand.
    profiles: [&'static str; 2],
    /// `restartJoypadControlServer` asked.
    restart_joypad: bool,
}

/// How often a frame is published at most when the display runs faster.
const FRAME_WAIT: Duration = Duration::from_millis(100);
/// A transform server's answer must come within this.
const SERVER_TIMEOUT: Duration = Duration::from_millis(200);

impl AvatarPublisher {
    /// The publisher on `ns` for frames `period_s` apart, its joypad
    /// listening on `host`; `local` names its connections.
    pub fn open(config: &Config, ns: NameServer, host: IpAddr, local: &str, period_s: f64) -> Self {
        let frames = Latest::shared(1);
        let state = Arc::new(Mutex::new(Shared {
            avatar: AvatarFrames::new(&config.avatar, period_s),
            period_s,
            profiles: ["none"; 2],
            restart_joypad: false,
        }));
        let ends = Ends {
            setter: TransformSetter::new(
                &ns,
                &config.avatar.transform_server,
                &format!("{local}/avatar/transforms"),
                SERVER_TIMEOUT,
            ),
            joypad_config: JoypadServerConfig {
                prefix: config.avatar.joypad.clone(),
                listen_host: host,
                ..Default::default()
            },
            ns,
            joypad: None,
            published: BTreeSet::new(),
            transforms_failing: Failing::default(),
            joypad_failing: Failing::default(),
            pending: None,
            reopen_at: None,
        };
        let (thread_frames, thread_state) = (frames.clone(), state.clone());
        let thread = std::thread::Builder::new()
            .name("avatar".into())
            .spawn(move || ends.run(&thread_frames, &thread_state))
            .map_err(|e| log::error!("avatar: cannot start its thread ({e}); nothing is published"))
            .ok();
        log::info!(
            "avatar: the head and hands to {} (frames under {}), the joypad as {}",
            config.avatar.transform_server,
            config.avatar.label(avatar::ROOT_RAW),
            config.avatar.joypad
        );
        Self {
            frames,
            state,
            thread,
        }
    }

    /// This frame's readings; the thread publishes the newest.
    pub fn put(&self, frame: AvatarFrame) {
        self.frames.put(frame);
    }

    /// `alignRootFrameToHeadset`: whether there was a head to align to.
    pub fn align_root_to_head(&self) -> bool {
        lock(&self.state).avatar.align_root_to_head()
    }

    /// `resetTransforms`: the root back at the raw root, filters anew.
    pub fn reset(&self) {
        let mut s = lock(&self.state);
        let period_s = s.period_s;
        s.avatar.reset(period_s);
    }

    /// `setCustomPoseRelativePosition`: whether `name` is a custom pose.
    pub fn set_custom_position(&self, name: &str, position_m: [f64; 3]) -> bool {
        lock(&self.state)
            .avatar
            .set_custom_position(name, position_m)
    }

    /// `setCustomPoseRelativeOrientation` (radians).
    pub fn set_custom_angles(&self, name: &str, angles_rad: [f64; 3]) -> bool {
        lock(&self.state).avatar.set_custom_angles(name, angles_rad)
    }

    /// `restartJoypadControlServer`: its ports closed and opened again.
    pub fn restart_joypad(&self) {
        lock(&self.state).restart_joypad = true;
    }

    /// The profile a hand is bound to (the device's tags, `none`).
    pub fn profile(&self, hand: Hand) -> &'static str {
        lock(&self.state).profiles[hand as usize]
    }
}

impl std::fmt::Debug for AvatarPublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AvatarPublisher")
            .field("profiles", &lock(&self.state).profiles)
            .finish_non_exhaustive()
    }
}

/// The publisher for a viewer on `config`'s YARP network, where the avatar
/// is enabled and a name server answers (else `None`, said once).
pub fn open_for_viewer(config: &Config, period_s: f64) -> Option<Arc<AvatarPublisher>> {
    if !config.avatar.enabled {
        return None;
    }
    match crate::lab::port::viewer_network(config) {
        Ok((ns, host)) => Some(Arc::new(AvatarPublisher::open(
            config,
            ns,
            host,
            &config.robot.local_prefix,
            period_s,
        ))),
        Err(why) => {
            log::warn!("avatar: not published ({why})");
            None
        }
    }
}

/// A headset frame's head and hands to `publisher` (a focused session's:
/// the controllers are read only then), and the Unix time they are
/// stamped with; a re-centring of LOCAL puts the root back at the raw
/// root, as the device does.
pub fn hand_over(publisher: &AvatarPublisher, info: &gazexr_xr::FrameInfo) -> Option<f64> {
    if info.recentre_at_s.is_some() {
        publisher.reset();
    }
    let reading = info.avatar.as_ref()?;
    let stamp_unix_s = gazexr_yarp::frames::unix_now_s();
    publisher.put(AvatarFrame {
        stamp_unix_s,
        head: info
            .local_from_view
            .map(|p| TrackedPose::at(p.translation_m, p.rotation)),
        reading: reading.clone(),
        gaze_in_head: info.gaze.as_ref().and_then(gaze_pose),
    });
    Some(stamp_unix_s)
}

/// `gaze_eyes_pose`: the tracker's gaze in VIEW as a pose whose −z is the
/// gaze, at its origin; two eyes' rays are averaged (origin and
/// direction), one eye's stands alone. `None` without a ray, or for rays
/// not in VIEW.
pub fn gaze_pose(reading: &gazexr_xr::GazeReading) -> Option<TrackedPose> {
    use gazexr_xr::GazeRays;
    if !reading.head_locked {
        return None;
    }
    let (origin, direction) = match reading.rays {
        GazeRays::Combined(ray) => ray.map(|r| (r.origin_m, r.direction))?,
        GazeRays::PerEye(rays) => match (rays.left, rays.right) {
            (Some(l), Some(r)) => ((l.origin_m + r.origin_m) / 2.0, l.direction + r.direction),
            (Some(one), None) | (None, Some(one)) => (one.origin_m, one.direction),
            (None, None) => return None,
        },
    };
    let direction = direction.try_normalize()?;
    Some(TrackedPose::at(
        origin,
        glam::DQuat::from_rotation_arc(glam::DVec3::NEG_Z, direction),
    ))
}

impl Drop for AvatarPublisher {
    fn drop(&mut self) {
        self.frames.close();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn lock(state: &Mutex<Shared>) -> std::sync::MutexGuard<'_, Shared> {
    state.lock().unwrap_or_else(|p| p.into_inner())
}

/// The publisher thread's peers.
struct Ends {
    ns: NameServer,
    setter: TransformSetter,
    joypad_config: JoypadServerConfig,
    joypad: Option<JoypadServer>,
    /// The (parent, child) pairs the server holds from us: a pose gone is
    /// deleted (YARP 3.5.0's server never forgets one).
    published: BTreeSet<(String, String)>,
    transforms_failing: Failing,
    joypad_failing: Failing,
    /// A joypad layout seen, and for how many frames in a row.
    pending: Option<(JoypadLayout, u32)>,
    /// No new joypad server before this, after one was refused.
    reopen_at: Option<Instant>,
}

/// Frames a new joypad layout must hold before the server is made again.
const RESHAPE_AFTER_FRAMES: u32 = 10;
/// How long after a refused joypad server the next one is tried.
const REOPEN_AFTER: Duration = Duration::from_secs(2);

impl Ends {
    fn run(mut self, frames: &Latest<AvatarFrame>, state: &Mutex<Shared>) {
        let start = Instant::now();
        while !frames.is_closed() {
            // No frame for a while (the session not focused, the runtime
            // away): nothing is tracked now. The holds go on timing out and
            // the joypad rests, so no stick stays pushed at a module.
            let (frame, idle) = match frames.drain_wait(FRAME_WAIT).pop() {
                Some(f) => (f, false),
                None if frames.is_closed() => break,
                None => (
                    AvatarFrame {
                        stamp_unix_s: gazexr_yarp::frames::unix_now_s(),
                        ..AvatarFrame::default()
                    },
                    true,
                ),
            };
            let (out, restart) = {
                let mut s = lock(state);
                let out = s.avatar.step(start.elapsed().as_secs_f64(), &frame);
                if !idle {
                    s.profiles = out.profiles;
                }
                (out, std::mem::take(&mut s.restart_joypad))
            };
            // The joypad first: a slow transform server must not delay it.
            self.publish_joypad(if idle { None } else { Some(&out.joypad) }, restart);
            self.publish_transforms(&out);
        }
        self.clear();
    }

    /// At the end: the joypad at rest, every transform we hold deleted (a
    /// 3.5.0 server would serve them for good).
    fn clear(&mut self) {
        if let Some(server) = &self.joypad {
            let _ = server.set_state(server.layout().rest());
        }
        for (parent, child) in std::mem::take(&mut self.published) {
            if let Err(e) = self.setter.delete(&parent, &child) {
                log::warn!(
                    "avatar: {parent} -> {child} left on {}: {}",
                    self.setter.port(),
                    error_chain(&e)
                );
            }
        }
    }

    fn publish_transforms(&mut self, out: &Outgoing) {
        let now: BTreeSet<(String, String)> = out
            .transforms
            .iter()
            .map(|t| (t.parent.clone(), t.child.clone()))
            .collect();
        let list: Vec<FrameTransform> = out
            .transforms
            .iter()
            .map(|t| frame_transform(t, out.stamp_unix_s))
            .collect();
        let mut result = if list.is_empty() {
            Ok(())
        } else {
            self.setter.set(&list).map_err(|e| error_chain(&e))
        };
        if result.is_ok() {
            // A pair gone from the list is deleted; one whose delete failed
            // is kept to be tried again.
            let gone: Vec<_> = self.published.difference(&now).cloned().collect();
            for (parent, child) in gone {
                match self.setter.delete(&parent, &child) {
                    Ok(()) => {
                        self.published.remove(&(parent, child));
                    }
                    Err(e) => result = Err(error_chain(&e)),
                }
            }
            self.published.extend(now);
        }
        say(
            &mut self.transforms_failing,
            &format!("the frame transforms to {}", self.setter.port()),
            result,
        );
    }

    /// The joypad's state, `None`: nothing read now (it rests). A new
    /// layout is taken only after it held for [`RESHAPE_AFTER_FRAMES`]
    /// frames (a profile read as none for a frame is no new joypad), and
    /// none (no hand bound) keeps the server, at rest.
    fn publish_joypad(&mut self, joypad: Option<&Joypad>, restart: bool) {
        let layout = joypad.map(|j| JoypadLayout {
            buttons: j.buttons.len(),
            axes: j.axes.len(),
            stick_dofs: vec![2; j.sticks.len()],
        });
        let current = self.joypad.as_ref().map(|j| j.layout().clone());
        let wanted = match (&layout, &current) {
            (Some(l), _) if l.buttons + l.axes + l.stick_dofs.len() == 0 => None,
            (Some(l), Some(c)) if l == c => None,
            (Some(l), _) => Some(l.clone()),
            (None, _) => None,
        };
        self.pending = match (wanted, self.pending.take()) {
            (Some(l), Some((p, n))) if l == p => Some((l, n + 1)),
            (Some(l), _) => Some((l, 1)),
            (None, _) => None,
        };
        let reshape = self
            .pending
            .as_ref()
            .is_some_and(|(_, n)| *n >= RESHAPE_AFTER_FRAMES || current.is_none());
        if restart || reshape {
            let next = match self.pending.take() {
                Some((l, _)) => Some(l),
                None => current.clone(),
            };
            // Dropped first: its ports' names are free for the new one.
            self.joypad = None;
            if let Some(l) = next {
                self.open_joypad(l);
            }
        }
        let Some(server) = &self.joypad else { return };
        let state = match joypad {
            Some(j)
                if server.layout().buttons == j.buttons.len()
                    && server.layout().axes == j.axes.len()
                    && server.layout().stick_dofs.len() == j.sticks.len() =>
            {
                JoypadState {
                    buttons: j.buttons.clone(),
                    axes: j.axes.clone(),
                    sticks: j.sticks.iter().map(|s| s.to_vec()).collect(),
                }
            }
            // Not read now, or of another shape until it is taken: at rest.
            _ => server.layout().rest(),
        };
        let result = server.set_state(state).map_err(|e| error_chain(&e));
        say(
            &mut self.joypad_failing,
            &format!("the joypad {}", self.joypad_config.prefix),
            result,
        );
    }

    /// A joypad server of `layout`; a refusal is said once per reason and
    /// tried again after [`REOPEN_AFTER`].
    fn open_joypad(&mut self, layout: JoypadLayout) {
        if self.reopen_at.is_some_and(|t| Instant::now() < t) {
            self.pending = Some((layout, RESHAPE_AFTER_FRAMES));
            return;
        }
        match JoypadServer::open(&self.ns, &self.joypad_config, layout.clone()) {
            Ok(server) => {
                log::info!(
                    "avatar: joypad {} with {} buttons, {} axes, {} sticks",
                    self.joypad_config.prefix,
                    layout.buttons,
                    layout.axes,
                    layout.stick_dofs.len()
                );
                self.reopen_at = None;
                self.joypad = Some(server);
            }
            Err(e) => {
                say(
                    &mut self.joypad_failing,
                    &format!("the joypad {}", self.joypad_config.prefix),
                    Err(error_chain(&e)),
                );
                self.reopen_at = Some(Instant::now() + REOPEN_AFTER);
                self.pending = Some((layout, RESHAPE_AFTER_FRAMES));
            }
        }
    }
}

/// A transform as YARP's server stores it.
fn frame_transform(t: &Published, stamp_unix_s: f64) -> FrameTransform {
    let q = t.pose.rotation.normalize();
    FrameTransform {
        parent: t.parent.clone(),
        child: t.child.clone(),
        is_static: t.is_static,
        stamp_unix_s,
        translation_m: t.pose.position_m.to_array(),
        rotation_wxyz: [q.w, q.x, q.y, q.z],
    }
}

/// Says `result` of publishing `what` as [`Failing`] does; a reason's retry
/// countdown ("next try in N ms") is no new reason.
fn say(failing: &mut Failing, what: &str, result: Result<(), String>) {
    let result = result.map_err(|why| {
        why.split("; next try in")
            .next()
            .unwrap_or_default()
            .to_owned()
    });
    match failing.after(result) {
        Said::Recovered => log::info!("avatar: {what} published again"),
        Said::Failed { why, failures } => log::error!(
            "avatar: {what}: {why}; not published (the eyes go on; {failures} failure(s) so far)"
        ),
        Said::Nothing => {}
    }
}

fn identity() -> TrackedPose {
    TrackedPose::at(glam::DVec3::ZERO, glam::DQuat::IDENTITY)
}

/// A frame's avatar as the headset's frame log records it.
#[derive(Debug, Clone, Serialize)]
pub struct AvatarRecord {
    pub hands: [Option<HandRecord>; 2],
    /// The connected trackers, by role.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub trackers: Vec<TrackerRecord>,
}

#[derive(Debug, Clone, Serialize)]
pub struct TrackerRecord {
    pub role: &'static str,
    /// As [`HandRecord::grip`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pose: Option<([f64; 3], [f64; 4])>,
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
            trackers: reading
                .trackers
                .iter()
                .filter_map(|t| {
                    Some(TrackerRecord {
                        role: avatar::TRACKER_ROLES.get(t.role)?,
                        pose: t
                            .pose
                            .map(|p| (p.position_m.to_array(), p.rotation.to_array())),
                    })
                })
                .collect(),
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
                gaze_in_head: None,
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

    fn with_head(reading: AvatarReading) -> AvatarFrame {
        AvatarFrame {
            stamp_unix_s: 0.0,
            head: Some(at(0.0)),
            reading,
            gaze_in_head: None,
        }
    }

    fn find<'a>(out: &'a Outgoing, child: &str) -> Option<&'a Published> {
        out.transforms.iter().find(|t| t.child == child)
    }

    #[test]
    fn trackers_follow_the_hands_in_role_order_and_a_glitch_is_held_back() {
        use gazexr_xr::avatar::TrackerReading;
        let mut frames = AvatarFrames::new(&config(), 0.011);
        let waist = avatar::TRACKER_ROLES
            .iter()
            .position(|r| *r == "waist")
            .unwrap();
        let left_foot = avatar::TRACKER_ROLES
            .iter()
            .position(|r| *r == "left_foot")
            .unwrap();
        let reading = |t: f64, glitch: f64| {
            let mut r = AvatarReading::default();
            let mut pressed = DeviceInputs::zero(&Profile::ViveTracker.inputs(None));
            pressed.buttons[0] = true; // the waist's menu
                                       // Listed out of role order: the joypad puts the foot first.
            r.trackers = vec![
                TrackerReading {
                    role: waist,
                    pose: Some(at(0.5 + glitch + 0.001 * t)),
                    inputs: Some(pressed),
                },
                TrackerReading {
                    role: left_foot,
                    pose: None,
                    inputs: None,
                },
            ];
            r.hands[1] = Some(HandReading {
                profile: Some(Profile::KhrSimple),
                grip: None,
                inputs: None,
            });
            r
        };
        let out = frames.step(0.0, &with_head(reading(0.0, 0.0)));
        let published = find(&out, "vive_tracker_waist_pose").unwrap();
        assert_eq!(published.parent, "openxr_origin_raw");
        assert_eq!(published.pose, at(0.5));
        assert!(
            find(&out, "vive_tracker_left_foot_pose").is_none(),
            "no pose yet"
        );
        // Right hand (simple: 2 buttons), left foot (4), waist (4): the
        // waist's menu is button 6.
        assert_eq!(out.joypad.buttons, [0., 0., 0., 0., 0., 0., 1., 0., 0., 0.]);
        assert_eq!(out.joypad.axes.len(), 2);
        assert_eq!(out.joypad.sticks.len(), 2);
        for i in 1..10 {
            frames.step(0.011 * f64::from(i), &with_head(reading(f64::from(i), 0.0)));
        }
        // A 0.5 m jump for one frame: what goes out stays within the
        // filter's 0.1 m of where the tracker was.
        let out = frames.step(0.11, &with_head(reading(10.0, 0.5)));
        let x = find(&out, "vive_tracker_waist_pose")
            .unwrap()
            .pose
            .position_m
            .x;
        assert!((x - 0.51).abs() < 0.1, "the glitch passed: x {x}");
    }

    #[test]
    fn hand_joints_go_under_the_raw_root_named_by_hand_and_joint() {
        let mut frames = AvatarFrames::new(&config(), 0.011);
        let mut reading = AvatarReading::default();
        let mut joints = vec![None; avatar::HAND_JOINTS.len()];
        joints[1] = Some(at(0.25)); // the wrist
        joints[25] = Some(at(0.35)); // the little finger's tip
        reading.hand_joints[0] = Some(joints);
        let out = frames.step(0.0, &with_head(reading));
        let wrist = find(&out, "openxr_left_hand_joint_wrist").unwrap();
        assert_eq!(
            (wrist.parent.as_str(), wrist.pose),
            ("openxr_origin_raw", at(0.25))
        );
        assert_eq!(
            find(&out, "openxr_left_hand_joint_little_tip")
                .unwrap()
                .pose,
            at(0.35)
        );
        assert!(find(&out, "openxr_left_hand_joint_palm").is_none());
        assert!(!out
            .transforms
            .iter()
            .any(|t| t.child.contains("right_hand_joint")));
    }

    #[test]
    fn a_custom_pose_is_its_parent_s_in_the_root_and_the_rpc_moves_it() {
        use crate::config::avatar::{Component, CustomPoseConfig, Star};
        let (n, star) = (Component::Value, Component::Star(Star::Star));
        let custom = |name: &str, parent: &str, position, rotation, static_pose| CustomPoseConfig {
            name: name.into(),
            parent: parent.into(),
            euler_angles: "yxz".into(),
            relative_position: position,
            relative_rotation: rotation,
            static_pose,
        };
        let mut c = config();
        c.labels.insert("openxr_head".into(), "head_vr".into());
        c.custom_poses = vec![
            custom(
                "head_height",
                "head_vr",
                [star, n(0.1), star],
                [n(0.0), star, star],
                false,
            ),
            custom(
                "mount",
                "openxr_right_hand",
                [n(0.0), n(0.0), n(-0.1)],
                [n(0.5), n(0.0), n(0.0)],
                true,
            ),
            custom(
                "gaze_ahead",
                "gaze_eyes_pose",
                [n(0.0), n(0.0), n(-1.0)],
                [n(0.0); 3],
                false,
            ),
        ];
        c.validate().expect("a valid config");
        let mut frames = AvatarFrames::new(&c, 0.011);
        let (yaw, pitch) = (0.4, 0.2);
        let head = TrackedPose::at(
            DVec3::new(0.3, 1.6, -0.2),
            DQuat::from_rotation_y(yaw) * DQuat::from_rotation_x(pitch),
        );
        let frame = |head: TrackedPose| AvatarFrame {
            head: Some(head),
            gaze_in_head: Some(TrackedPose::at(DVec3::ZERO, DQuat::IDENTITY)),
            ..with_head(AvatarReading::default())
        };
        // The root unaligned: the head's height, 0.1 m up its pitched y axis.
        let out = frames.step(0.0, &frame(head));
        let pose = find(&out, "head_height").unwrap();
        assert_eq!(
            (pose.parent.as_str(), pose.is_static),
            ("openxr_origin", false)
        );
        let y = 1.6 + 0.1 * pitch.cos();
        assert!((pose.pose.position_m - DVec3::new(0.0, y, 0.0)).length() < 1e-9);
        // A static pose: its offsets alone under its parent, with no hand tracked.
        let mount = find(&out, "mount").unwrap();
        assert_eq!(
            (mount.parent.as_str(), mount.is_static),
            ("openxr_right_hand", true)
        );
        assert_eq!(mount.pose.position_m, DVec3::new(0.0, 0.0, -0.1));
        assert!(
            mount
                .pose
                .rotation
                .angle_between(DQuat::from_rotation_y(0.5))
                < 1e-7
        );
        // Under the gaze, which is under the head: 1 m along the gaze.
        let ahead = find(&out, "gaze_ahead").unwrap();
        let want = head.position_m + head.rotation * DVec3::new(0.0, 0.0, -1.0);
        assert!((ahead.pose.position_m - want).length() < 1e-9, "{ahead:?}");
        assert!(ahead.pose.rotation.angle_between(head.rotation) < 1e-7);
        // Aligned to a level head: its origin in the root, heading 0 there.
        let level = TrackedPose::at(head.position_m, DQuat::from_rotation_y(yaw));
        frames.step(0.011, &frame(level));
        assert!(frames.align_root_to_head());
        let out = frames.step(0.022, &frame(level));
        let pose = find(&out, "head_height").unwrap();
        assert!((pose.pose.position_m - DVec3::new(0.0, 0.1, 0.0)).length() < 1e-9);
        assert!(pose.pose.rotation.angle_between(DQuat::IDENTITY) < 1e-7);
        assert!(frames.set_custom_angles("head_height", [0.3, 9.0, 9.0]));
        assert!(frames.set_custom_position("head_height", [5.0, 0.0, 5.0]));
        assert!(!frames.set_custom_position("nothing", [0.0; 3]));
        assert!(!frames.set_custom_angles("head_height", [f64::NAN, 0.0, 0.0]));
        let out = frames.step(0.033, &frame(level));
        let pose = find(&out, "head_height").unwrap();
        assert!(
            pose.pose.position_m.length() < 1e-9,
            "x, z stay dropped; y offset 0"
        );
        let turned = DQuat::from_rotation_y(0.3);
        assert!(
            pose.pose.rotation.angle_between(turned) < 1e-7,
            "{:?}",
            pose.pose
        );
        // A parent gazexr never publishes, and a `*` in a static pose, are errors.
        let mut bad = config();
        bad.custom_poses = vec![custom("x", "openxr_hed", [n(0.0); 3], [n(0.0); 3], false)];
        assert!(bad
            .validate()
            .unwrap_err()
            .to_string()
            .contains("openxr_hed"));
        bad.custom_poses = vec![custom(
            "x",
            "openxr_head",
            [star, n(0.0), n(0.0)],
            [n(0.0); 3],
            true,
        )];
        assert!(bad.validate().unwrap_err().to_string().contains("static"));
    }

    #[test]
    fn the_gaze_goes_under_the_head_as_a_pose_whose_minus_z_is_the_gaze() {
        use gazexr_core::Stereo;
        use gazexr_xr::{GazeRay, GazeRays};
        let ray = |x: f64, d: DVec3| GazeRay {
            origin_m: DVec3::new(x, 0.0, 0.0),
            direction: d.normalize(),
        };
        let reading = gazexr_xr::GazeReading {
            tracker: gazexr_xr::TrackerKind::Htc,
            rays: GazeRays::PerEye(Stereo::new(
                Some(ray(-0.032, DVec3::new(0.1, 0.0, -1.0))),
                Some(ray(0.032, DVec3::new(0.1, 0.0, -1.0))),
            )),
            eye_origins_m: None,
            openness: Stereo::new(None, None),
            sample_time_s: None,
            runtime_now_s: None,
            head_locked: true,
            local_from_view_at_sample: None,
            face: None,
        };
        let pose = gaze_pose(&reading).unwrap();
        assert!(pose.position_m.length() < 1e-12, "between the eyes");
        let forward = pose.rotation * DVec3::NEG_Z;
        assert!(forward.distance(DVec3::new(0.1, 0.0, -1.0).normalize()) < 1e-12);
        let mut frames = AvatarFrames::new(&config(), 0.011);
        let out = frames.step(
            0.0,
            &AvatarFrame {
                stamp_unix_s: 0.0,
                head: Some(at(0.0)),
                reading: AvatarReading::default(),
                gaze_in_head: Some(pose),
            },
        );
        let gaze = out
            .transforms
            .iter()
            .find(|t| t.child == "gaze_eyes_pose")
            .unwrap();
        assert_eq!((gaze.parent.as_str(), gaze.pose), ("openxr_head", pose));
        // Not in VIEW: no pose.
        assert!(gaze_pose(&gazexr_xr::GazeReading {
            head_locked: false,
            ..reading
        })
        .is_none());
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
            gaze_in_head: None,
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
