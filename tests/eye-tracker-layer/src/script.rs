//! The scripted operator: what the eyes look at, and how open they are, and
//! what the hands' controllers do, at a time after the script's start
//! (the layer's docs). The eyes' poses are in the headset's VIEW frame
//! (x right, y up, −z forward).

use glam::{Quat, Vec3};

/// One keyframe: from `t_s` on, fixate `target` with this openness.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Keyframe {
    pub t_s: f64,
    /// Unit direction from between the eyes toward the target.
    pub direction: Vec3,
    /// `None`: far (at infinity).
    pub distance_m: Option<f32>,
    pub open: [f32; 2],
}

#[derive(Debug, Clone, PartialEq)]
pub struct Script {
    pub ipd_m: f32,
    /// How much older than the queried time each sample is.
    pub lag_s: f64,
    pub keys: Vec<Keyframe>,
    /// `face T IDX VALUE ...`: from `T`, these `XR_FB_face_tracking2`
    /// weights (by `XrFaceExpression2FB` index), the others 0.
    pub face_keys: WeightKeys,
    /// `htc-eye T IDX VALUE ...`: from `T`, these `XR_HTC_facial_tracking`
    /// eye weights (by `XrEyeExpressionHTC` index), the others 0 (the
    /// blinks `1 − openness` unless given).
    pub htc_eye_keys: WeightKeys,
    /// `htc-lip T IDX VALUE ...`: the same for the lip weights (by
    /// `XrLipExpressionHTC` index).
    pub htc_lip_keys: WeightKeys,
    /// `button`, `axis` and `stick` lines, by time.
    pub action_keys: Vec<ActionKey>,
    /// `grip T HAND ...` lines per hand (0 left, 1 right) and `tracker T
    /// ROLE ...` lines per tracker (2 + its role's index), by time: `None`
    /// is `lost`.
    pub grip_keys: Vec<Vec<(f64, Option<GripPose>)>>,
    /// `hand T HAND ...` lines per hand: its tracked joints' wrist, by time.
    pub hand_keys: [Vec<(f64, Option<GripPose>)>; 2],
    /// `profile T HAND PATH` lines per hand, by time.
    pub profile_keys: [Vec<(f64, String)>; 2],
}

/// A scripted action state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ActionValue {
    Button(bool),
    Axis(f32),
    Stick([f32; 2]),
}

/// From `t_s` on, the action named `action` reads `value`.
#[derive(Debug, Clone, PartialEq)]
pub struct ActionKey {
    pub t_s: f64,
    pub action: String,
    pub value: ActionValue,
}

/// A grip pose in LOCAL.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GripPose {
    pub position: Vec3,
    pub orientation: Quat,
}

/// The devices with a pose: the two hands, then the trackers by role.
pub const DEVICES: usize = 2 + gazexr_core::avatar::TRACKER_ROLES.len();

/// The device index of a tracker role's name.
pub fn tracker_device(role: &str) -> Option<usize> {
    gazexr_core::avatar::TRACKER_ROLES
        .iter()
        .position(|r| *r == role)
        .map(|i| 2 + i)
}

/// A pose's words: `X Y Z [QX QY QZ QW]`.
fn pose_of(words: &[&str], bad: &dyn Fn() -> String) -> Result<GripPose, String> {
    if words.len() != 3 && words.len() != 7 {
        return Err(bad());
    }
    let v = words
        .iter()
        .map(|w| w.parse::<f32>().map_err(|_| bad()))
        .collect::<Result<Vec<f32>, String>>()?;
    let orientation = if v.len() == 7 {
        let q = Quat::from_xyzw(v[3], v[4], v[5], v[6]);
        if q.length() < 1e-6 || !q.is_finite() {
            return Err(bad());
        }
        q.normalize()
    } else {
        Quat::IDENTITY
    };
    Ok(GripPose {
        position: Vec3::new(v[0], v[1], v[2]),
        orientation,
    })
}

/// Where the layer plays hand joint `joint` (`XrHandJointEXT` order) of a
/// scripted wrist pose: `joint` cm along the wrist's −z, turned as the
/// wrist (a pattern a test can compute again, not a hand's shape).
pub fn joint_pose(wrist: &GripPose, joint: usize) -> GripPose {
    GripPose {
        position: wrist.position + wrist.orientation * Vec3::new(0.0, 0.0, -0.01 * joint as f32),
        orientation: wrist.orientation,
    }
}

/// `left` 0, `right` 1.
fn hand_index(word: &str) -> Option<usize> {
    match word {
        "left" => Some(0),
        "right" => Some(1),
        _ => None,
    }
}

/// The entry of `keys` (sorted by time) in force at `t_s`; `None` before the first.
fn in_force<T>(keys: &[(f64, T)], t_s: f64) -> Option<&(f64, T)> {
    keys.iter().rev().find(|(t, _)| *t <= t_s)
}

/// Weight keyframes: from each time on, these weights by index (the others 0).
pub type WeightKeys = Vec<(f64, Vec<(usize, f32)>)>;

/// The weights in force `t_s` after the start (none before the first key).
pub fn weights_at(keys: &WeightKeys, t_s: f64) -> &[(usize, f32)] {
    keys.iter()
        .rev()
        .find(|(t, _)| *t <= t_s)
        .map_or(&[], |(_, w)| w.as_slice())
}

/// A gaze pose in VIEW: position and orientation (−z along the gaze).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GazePose {
    pub position: Vec3,
    pub orientation: Quat,
}

/// An eye below this openness is closed.
pub const CLOSED_BELOW: f32 = 0.5;

/// `R^x(el)·R^y(az)·[0, 0, −1]`, the scenario's convention
/// (`gazexr::gaze::scenario::target_direction`; this crate cannot link the app).
fn direction(az_deg: f32, el_deg: f32) -> Vec3 {
    glam::Mat3::from_rotation_x(el_deg.to_radians())
        * glam::Mat3::from_rotation_y(az_deg.to_radians())
        * Vec3::NEG_Z
}

/// The rotation that turns −z onto `d` (yaw about y, then pitch about x).
fn looking_along(d: Vec3) -> Quat {
    let d = d.normalize();
    let yaw = (-d.x).atan2(-d.z);
    let pitch = d.y.clamp(-1.0, 1.0).asin();
    Quat::from_rotation_y(yaw) * Quat::from_rotation_x(pitch)
}

impl Script {
    /// Parses the script text; a line it cannot read is an error naming it.
    pub fn parse(text: &str) -> Result<Self, String> {
        let mut script = Script {
            ipd_m: 0.064,
            lag_s: 0.0,
            keys: Vec::new(),
            face_keys: Vec::new(),
            htc_eye_keys: Vec::new(),
            htc_lip_keys: Vec::new(),
            action_keys: Vec::new(),
            grip_keys: vec![Vec::new(); DEVICES],
            hand_keys: [Vec::new(), Vec::new()],
            profile_keys: [Vec::new(), Vec::new()],
        };
        for (n, line) in text.lines().enumerate() {
            let words: Vec<&str> = line
                .split('#')
                .next()
                .unwrap_or("")
                .split_whitespace()
                .collect();
            let bad = || format!("script line {}: {line:?}", n + 1);
            let num = |w: &str| w.parse::<f64>().map_err(|_| bad());
            // `T IDX VALUE ...` of a weight line.
            let weights = |t: &str, pairs: &[&str]| -> Result<(f64, Vec<(usize, f32)>), String> {
                let mut weights = Vec::new();
                for pair in pairs.chunks(2) {
                    let index = pair[0].parse::<usize>().map_err(|_| bad())?;
                    weights.push((index, num(pair[1])? as f32));
                }
                Ok((num(t)?, weights))
            };
            match words.as_slice() {
                [] => {}
                ["ipd", v] => script.ipd_m = num(v)? as f32,
                ["lag", v] => script.lag_s = num(v)?,
                ["face", t, pairs @ ..] if pairs.len() % 2 == 0 => {
                    script.face_keys.push(weights(t, pairs)?);
                }
                ["htc-eye", t, pairs @ ..] if pairs.len() % 2 == 0 => {
                    script.htc_eye_keys.push(weights(t, pairs)?);
                }
                ["htc-lip", t, pairs @ ..] if pairs.len() % 2 == 0 => {
                    script.htc_lip_keys.push(weights(t, pairs)?);
                }
                ["button", t, action, v] => {
                    let value = match *v {
                        "0" => false,
                        "1" => true,
                        _ => return Err(bad()),
                    };
                    script.action_keys.push(ActionKey {
                        t_s: num(t)?,
                        action: action.to_string(),
                        value: ActionValue::Button(value),
                    });
                }
                ["axis", t, action, v] => script.action_keys.push(ActionKey {
                    t_s: num(t)?,
                    action: action.to_string(),
                    value: ActionValue::Axis(num(v)? as f32),
                }),
                ["stick", t, action, x, y] => script.action_keys.push(ActionKey {
                    t_s: num(t)?,
                    action: action.to_string(),
                    value: ActionValue::Stick([num(x)? as f32, num(y)? as f32]),
                }),
                ["grip", t, hand, "lost"] => {
                    let h = hand_index(hand).ok_or_else(bad)?;
                    script.grip_keys[h].push((num(t)?, None));
                }
                ["grip", t, hand, pose @ ..] => {
                    let h = hand_index(hand).ok_or_else(bad)?;
                    script.grip_keys[h].push((num(t)?, Some(pose_of(pose, &bad)?)));
                }
                ["tracker", t, role, "lost"] => {
                    let d = tracker_device(role).ok_or_else(bad)?;
                    script.grip_keys[d].push((num(t)?, None));
                }
                ["tracker", t, role, pose @ ..] => {
                    let d = tracker_device(role).ok_or_else(bad)?;
                    script.grip_keys[d].push((num(t)?, Some(pose_of(pose, &bad)?)));
                }
                ["hand", t, hand, "lost"] => {
                    let h = hand_index(hand).ok_or_else(bad)?;
                    script.hand_keys[h].push((num(t)?, None));
                }
                ["hand", t, hand, pose @ ..] => {
                    let h = hand_index(hand).ok_or_else(bad)?;
                    script.hand_keys[h].push((num(t)?, Some(pose_of(pose, &bad)?)));
                }
                ["profile", t, hand, path] if path.starts_with("/interaction_profiles/") => {
                    let h = hand_index(hand).ok_or_else(bad)?;
                    script.profile_keys[h].push((num(t)?, path.to_string()));
                }
                [t, az, el, dist, l, r] => script.keys.push(Keyframe {
                    t_s: num(t)?,
                    direction: direction(num(az)? as f32, num(el)? as f32),
                    distance_m: (*dist != "inf")
                        .then(|| num(dist))
                        .transpose()?
                        .map(|d| d as f32),
                    open: [num(l)? as f32, num(r)? as f32],
                }),
                _ => return Err(bad()),
            }
        }
        // The controllers' lines may come in any order (stable: a later
        // line at the same time wins).
        script.action_keys.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        for keys in &mut script.grip_keys {
            keys.sort_by(|a, b| a.0.total_cmp(&b.0));
        }
        for h in 0..2 {
            script.hand_keys[h].sort_by(|a, b| a.0.total_cmp(&b.0));
            script.profile_keys[h].sort_by(|a, b| a.0.total_cmp(&b.0));
        }
        Ok(script)
    }

    /// The key of action `name` in force at `t_s`; `None` before its first.
    pub fn action_at(&self, name: &str, t_s: f64) -> Option<&ActionKey> {
        self.action_keys
            .iter()
            .rev()
            .find(|k| k.action == name && k.t_s <= t_s)
    }

    /// Hand `h`'s grip at `t_s`: `None` before its first line (the
    /// runtime's), `Some(None)` while lost.
    pub fn grip_at(&self, h: usize, t_s: f64) -> Option<Option<GripPose>> {
        in_force(self.grip_keys.get(h)?, t_s).map(|(_, g)| *g)
    }

    /// Hand `h`'s scripted wrist at `t_s`, as [`Self::grip_at`].
    pub fn hand_at(&self, h: usize, t_s: f64) -> Option<Option<GripPose>> {
        in_force(self.hand_keys.get(h)?, t_s).map(|(_, g)| *g)
    }

    /// When tracker `device` connects: its first line's time.
    pub fn connects_at(&self, device: usize) -> Option<f64> {
        self.grip_keys.get(device)?.first().map(|(t, _)| *t)
    }

    /// Hand `h`'s scripted interaction profile at `t_s`; `None` before its first line.
    pub fn profile_at(&self, h: usize, t_s: f64) -> Option<&str> {
        in_force(self.profile_keys.get(h)?, t_s).map(|(_, p)| p.as_str())
    }

    /// The face weights in force `t_s` after the start (none before the first).
    pub fn face_at(&self, t_s: f64) -> &[(usize, f32)] {
        weights_at(&self.face_keys, t_s)
    }

    /// The keyframe in force `t_s` after the start (the first one before it starts).
    pub fn at(&self, t_s: f64) -> Keyframe {
        let fallback = Keyframe {
            t_s: 0.0,
            direction: Vec3::NEG_Z,
            distance_m: None,
            open: [1.0, 1.0],
        };
        self.keys
            .iter()
            .rev()
            .find(|k| k.t_s <= t_s)
            .or(self.keys.first())
            .copied()
            .unwrap_or(fallback)
    }

    /// Each eye's gaze pose (0 left, 1 right): from `±ipd/2` toward the
    /// target, or 40° down while that eye is closed.
    pub fn eye(&self, key: &Keyframe, eye: usize) -> GazePose {
        let side = if eye == 0 { -1.0 } else { 1.0 };
        let position = Vec3::new(side * self.ipd_m / 2.0, 0.0, 0.0);
        let toward = match key.distance_m {
            Some(d) => key.direction * d - position,
            None => key.direction,
        };
        let toward = if key.open[eye] < CLOSED_BELOW {
            direction(0.0, -40.0)
        } else {
            toward
        };
        GazePose {
            position,
            orientation: looking_along(toward),
        }
    }

    /// The combined gaze pose from between the eyes; `None` while both are closed.
    pub fn combined(&self, key: &Keyframe) -> Option<GazePose> {
        if key.open[0] < CLOSED_BELOW && key.open[1] < CLOSED_BELOW {
            return None;
        }
        Some(GazePose {
            position: Vec3::ZERO,
            orientation: looking_along(key.direction),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn poses_look_at_the_target() {
        let script = Script::parse("ipd 0.064\n0 12 6 0.6 1 1\n2 0 0 inf 0 1\n").unwrap();
        let key = script.at(1.0);
        let target = key.direction * 0.6;
        for eye in 0..2 {
            let pose = script.eye(&key, eye);
            let gaze = pose.orientation * Vec3::NEG_Z;
            let want = (target - pose.position).normalize();
            assert!((gaze - want).length() < 1e-5, "{gaze} vs {want}");
        }
        // Left eye closed at 2 s: it looks down, the combined pose is still there.
        let closed = script.at(2.5);
        assert!((script.eye(&closed, 0).orientation * Vec3::NEG_Z).y < -0.6);
        assert!(script.combined(&closed).is_some());
        assert!(Script::parse("1 2 3\n").is_err());
    }

    #[test]
    fn htc_weight_lines_hold_from_their_time_each_part_apart() {
        let script = Script::parse(
            "htc-lip 1.0 13 0.6 12 0.6\nhtc-eye 2.0 1 0.5\nhtc-lip 3.0\n# a comment\n",
        )
        .unwrap();
        assert_eq!(weights_at(&script.htc_lip_keys, 0.5), &[]);
        assert_eq!(
            weights_at(&script.htc_lip_keys, 1.5),
            &[(13, 0.6), (12, 0.6)]
        );
        // The eye line does not end the lip one; the empty lip line does.
        assert_eq!(
            weights_at(&script.htc_lip_keys, 2.5),
            &[(13, 0.6), (12, 0.6)]
        );
        assert_eq!(weights_at(&script.htc_eye_keys, 2.5), &[(1, 0.5)]);
        assert_eq!(weights_at(&script.htc_lip_keys, 3.5), &[]);
        assert!(script.face_keys.is_empty());
        assert!(Script::parse("htc-eye 1.0 3\n").is_err());
        assert!(Script::parse("htc-lip 1.0 x 0.5\n").is_err());
    }

    #[test]
    fn controller_lines_hold_from_their_time_per_action_and_hand() {
        let script = Script::parse(
            "button 1.5 khr_simple_controller_right_select_click 0\n\
             button 1.0 khr_simple_controller_right_select_click 1\n\
             axis 0.5 oculus_touch_controller_right_trigger_value 0.75\n\
             stick 2 htc_vive_controller_left_trackpad -0.5 0.25\n\
             grip 2 left 0.1 1.2 -0.4\n\
             grip 3 left 0.6 1.2 -0.4 0 0 2 2\n\
             grip 3.5 left lost\n\
             profile 1 right /interaction_profiles/oculus/touch_controller\n\
             0 0 0 inf 1 1\n",
        )
        .unwrap();
        let select = "khr_simple_controller_right_select_click";
        assert!(script
            .action_at("khr_simple_controller_left_select_click", 9.0)
            .is_none());
        // Lines out of order are played by time.
        assert!(script.action_at(select, 0.9).is_none());
        assert_eq!(
            script.action_at(select, 1.2).map(|k| k.value),
            Some(ActionValue::Button(true))
        );
        assert_eq!(
            script.action_at(select, 1.5).map(|k| (k.t_s, k.value)),
            Some((1.5, ActionValue::Button(false)))
        );
        assert_eq!(
            script
                .action_at("oculus_touch_controller_right_trigger_value", 9.0)
                .map(|k| k.value),
            Some(ActionValue::Axis(0.75))
        );
        assert_eq!(
            script
                .action_at("htc_vive_controller_left_trackpad", 2.0)
                .map(|k| k.value),
            Some(ActionValue::Stick([-0.5, 0.25]))
        );
        // The grip: the runtime's before the first line, then the pose
        // (identity without a quaternion, normalised with one), then lost.
        assert_eq!(script.grip_at(0, 1.9), None);
        assert_eq!(script.grip_at(1, 9.0), None);
        let first = script.grip_at(0, 2.5).flatten().unwrap();
        assert_eq!(first.position, Vec3::new(0.1, 1.2, -0.4));
        assert_eq!(first.orientation, Quat::IDENTITY);
        let turned = script.grip_at(0, 3.2).flatten().unwrap();
        let half = std::f32::consts::FRAC_1_SQRT_2;
        assert!((turned.orientation.z - half).abs() < 1e-6, "{turned:?}");
        assert!((turned.orientation.w - half).abs() < 1e-6, "{turned:?}");
        assert_eq!(script.grip_at(0, 3.5), Some(None));
        assert_eq!(script.profile_at(1, 0.5), None);
        assert_eq!(
            script.profile_at(1, 1.0),
            Some("/interaction_profiles/oculus/touch_controller")
        );
        assert_eq!(script.profile_at(0, 9.0), None);
        // The eye keyframes are still read beside them.
        assert_eq!(script.keys.len(), 1);
    }

    #[test]
    fn bad_controller_lines_are_errors() {
        for line in [
            "button 1 a_b 0.5",
            "button 1 a_b",
            "axis 1 a_b x",
            "stick 1 a_b 0.5",
            "grip 1 middle 0 0 0",
            "grip 1 left 0 0",
            "grip 1 left 0 0 0 1 0 0",
            "grip 1 left 0 0 0 0 0 0 0",
            "grip x left lost",
            "profile 1 left oculus/touch_controller",
            "profile 1 both /interaction_profiles/khr/simple_controller",
        ] {
            assert!(Script::parse(line).is_err(), "{line}");
        }
    }
}
