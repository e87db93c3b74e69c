//! The viewer's RPC commands: the OpenXR headset YARP device's
//! `OpenXrHeadsetCommands` service wherever gazexr has the concept (same
//! names, arguments, units and replies, so a lab script written for the
//! device runs unchanged), and gazexr's own.
//!
//! As a YARP thrift server does: the command's words may be split at `_`
//! (`get gain` is `get_gain`); numbers of any type read as doubles, `true`
//! and `false` (vocabs `[1]`, `[0]`) or integers as booleans; a `bool`
//! reply is the vocab `[ok]` or `[fail]`, a `list<double>` a nested list.
//! A call gazexr refuses (unknown, wrong arguments, a value out of range)
//! gets `[fail]` and a text that names what is wrong, and changes nothing.

use gazexr_core::Eye;
use gazexr_yarp::bottle::{vocab, Value};

use super::{Lab, ViewTuning};

/// One command: its name, its arguments as the help shows them, and what it does.
struct Command {
    name: &'static str,
    args: &'static str,
    help: &'static str,
    run: fn(&mut Lab, &Args<'_>) -> Result<Vec<Value>, String>,
}

/// A call's arguments after its name.
struct Args<'a> {
    name: &'static str,
    values: &'a [Value],
}

impl Args<'_> {
    fn count(&self, n: usize) -> Result<(), String> {
        if self.values.len() == n {
            Ok(())
        } else {
            Err(format!(
                "{} takes {n} argument(s), got {}",
                self.name,
                self.values.len()
            ))
        }
    }

    fn f64(&self, i: usize, what: &str) -> Result<f64, String> {
        let v = &self.values[i];
        v.as_f64()
            .filter(|_| !matches!(v, Value::Vocab(_) | Value::String(_)))
            .ok_or_else(|| format!("{}: {what} must be a number, got {}", self.name, text(v)))
    }

    fn string(&self, i: usize, what: &str) -> Result<&str, String> {
        match &self.values[i] {
            Value::String(s) => Ok(s.as_str()),
            v => Err(format!(
                "{}: {what} must be a string, got {}",
                self.name,
                text(v)
            )),
        }
    }

    fn i32(&self, i: usize, what: &str) -> Result<i64, String> {
        let v = &self.values[i];
        match v {
            Value::Int8(_) | Value::Int16(_) | Value::Int32(_) | Value::Int64(_) => v.as_i64(),
            _ => None,
        }
        .ok_or_else(|| format!("{}: {what} must be an integer, got {}", self.name, text(v)))
    }

    fn bool(&self, i: usize, what: &str) -> Result<bool, String> {
        let v = &self.values[i];
        match v {
            Value::Int8(_) | Value::Int16(_) | Value::Int32(_) | Value::Int64(_) => {
                v.as_i64().map(|n| n != 0)
            }
            Value::Vocab(x) => Some(*x != 0 && *x != vocab("fail")),
            Value::String(s) if s == "true" => Some(true),
            Value::String(s) if s == "false" => Some(false),
            _ => None,
        }
        .ok_or_else(|| {
            format!(
                "{}: {what} must be true or false, got {}",
                self.name,
                text(v)
            )
        })
    }
}

/// A vocab's letters.
fn vocab_text(v: u32) -> String {
    v.to_le_bytes()
        .iter()
        .take_while(|&&c| c != 0)
        .map(|&c| c as char)
        .collect()
}

fn text(v: &Value) -> String {
    gazexr_yarp::bottle::to_text(std::slice::from_ref(v))
}

/// `f` of the avatar's publisher, as a thrift bool; false without one.
fn avatar_call(lab: &Lab, f: impl FnOnce(&crate::avatar::AvatarPublisher) -> bool) -> Vec<Value> {
    flag(lab.avatar.as_deref().is_some_and(f))
}

/// `setCustomPoseRelativePosition`/`Orientation`: a custom pose's name and
/// three numbers; false for a name not configured.
fn set_custom_pose(
    lab: &Lab,
    args: &Args<'_>,
    units: &str,
    set: fn(&crate::avatar::AvatarPublisher, &str, [f64; 3]) -> bool,
) -> Result<Vec<Value>, String> {
    args.count(4)?;
    let name = args.string(0, "customFrameName")?;
    let mut values = [0.0; 3];
    for (i, v) in values.iter_mut().enumerate() {
        *v = args.f64(i + 1, units)?;
        if !v.is_finite() {
            return Err(format!("{}: {units} must be finite", args.name));
        }
    }
    Ok(avatar_call(lab, |a| set(a, name, values)))
}

/// The profile `hand` is bound to, `none` without a publisher.
fn hand_profile(lab: &Lab, hand: gazexr_core::avatar::Hand) -> Vec<Value> {
    vec![Value::str(
        lab.avatar.as_deref().map_or("none", |a| a.profile(hand)),
    )]
}

fn ok() -> Vec<Value> {
    vec![Value::vocab("ok")]
}

fn flag(b: bool) -> Vec<Value> {
    vec![Value::vocab(if b { "ok" } else { "fail" })]
}

fn double(x: f64) -> Vec<Value> {
    vec![Value::Float64(x)]
}

fn doubles(xs: &[f64]) -> Vec<Value> {
    vec![Value::List(xs.iter().map(|&x| Value::Float64(x)).collect())]
}

/// The reply to a refused call.
pub fn fail(why: &str) -> Vec<Value> {
    vec![Value::vocab("fail"), Value::str(why)]
}

/// The command `call` names and where its arguments start, or the reply
/// that says why it names none.
fn resolve(call: &[Value]) -> Result<(&'static Command, usize), Vec<Value>> {
    // Words as strings, or as vocabs (a thrift client sends the pieces of a
    // name split at `_` that have four letters or fewer as vocabs).
    let owned: Vec<String> = call
        .iter()
        .map_while(|v| match v {
            Value::String(s) => Some(s.clone()),
            Value::Vocab(x) if *x != 0 => Some(vocab_text(*x)),
            _ => None,
        })
        .collect();
    let words: Vec<&str> = owned.iter().map(String::as_str).collect();
    if words.is_empty() {
        return Err(fail("a call starts with a command name; `help` lists them"));
    }
    if words[0] == "help" {
        return Err(help(words.get(1).copied()));
    }
    // The longest run of words that names a command, joined at `_`.
    for n in (1..=words.len().min(3)).rev() {
        let name = words[..n].join("_");
        if let Some(c) = COMMANDS.iter().find(|c| c.name == name) {
            return Ok((c, n));
        }
    }
    Err(fail(&format!(
        "unknown command {}; `help` lists them",
        words.join(" ")
    )))
}

/// Answers one call.
pub fn answer(lab: &mut Lab, call: &[Value]) -> Vec<Value> {
    lab.pull_report();
    let reply = answer_here(lab, call);
    lab.publish();
    reply
}

fn answer_here(lab: &mut Lab, call: &[Value]) -> Vec<Value> {
    match resolve(call) {
        Ok((c, n)) => {
            let args = Args {
                name: c.name,
                values: &call[n..],
            };
            (c.run)(lab, &args).unwrap_or_else(|why| fail(&why))
        }
        Err(reply) => reply,
    }
}

/// Whose a call is where the controller runs in `gazexr robot`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Share {
    /// The viewer's alone (what it draws, its state).
    Viewer,
    /// A change of the view geometry: the viewer draws with it, the
    /// controller maps the gaze with it.
    Geometry,
    /// `resetView`: the viewer's geometry at start, for both.
    ResetGeometry,
    /// A control value: the controller's, shown by the viewer's HUD.
    ControlValue,
    /// The controller's alone: the control getters, homing, re-centring.
    Controller,
}

/// The calls that change the view geometry.
const RIG_SETTERS: [&str; 6] = [
    "setEyesZPosition",
    "setInterCameraDistance",
    "setLeftImageAnglesOffsets",
    "setRightImageAnglesOffsets",
    "setLeftImageRotation",
    "setRightImageRotation",
];

/// Whose `call` is.
pub fn share(call: &[Value]) -> Share {
    let Ok((c, _)) = resolve(call) else {
        return Share::Viewer;
    };
    match c.name {
        name if RIG_SETTERS.contains(&name) => Share::Geometry,
        "resetView" => Share::ResetGeometry,
        name if name.starts_with("set_") => Share::ControlValue,
        name if name.starts_with("get_") || name == "home" || name == "recentre" => {
            Share::Controller
        }
        // The face goes with the controller (DESIGN §9).
        "getFaceState" | "pauseFace" | "resumeFace" => Share::Controller,
        _ => Share::Viewer,
    }
}

/// Whether `reply` says yes.
pub fn is_ok(reply: &[Value]) -> bool {
    reply.first() == Some(&Value::vocab("ok"))
}

/// The calls that give a controller the view geometry in force in `lab`.
pub(crate) fn rig_calls(lab: &Lab) -> Vec<Vec<Value>> {
    let v = &lab.view;
    let call = |name: &str, xs: &[f64]| {
        std::iter::once(Value::str(name))
            .chain(xs.iter().map(|&x| Value::Float64(x)))
            .collect::<Vec<_>>()
    };
    let o = v.image_offsets.map(|_, o| {
        (
            o.azimuth_deg.to_radians(),
            o.elevation_deg.to_radians(),
            o.roll_deg.to_radians(),
        )
    });
    vec![
        call("setEyesZPosition", &[v.quad_depth_m]),
        call("setInterCameraDistance", &[v.inter_camera_distance_m]),
        call("setLeftImageAnglesOffsets", &[o.left.0, o.left.1]),
        call("setRightImageAnglesOffsets", &[o.right.0, o.right.1]),
        call("setLeftImageRotation", &[o.left.2]),
        call("setRightImageRotation", &[o.right.2]),
    ]
}

/// `help`: every command, as a thrift server lists them; `help NAME`: its use.
fn help(name: Option<&str>) -> Vec<Value> {
    let lines: Vec<Value> = match name {
        None => std::iter::once("*** Available commands:".to_owned())
            .chain(COMMANDS.iter().map(|c| c.name.to_owned()))
            .chain(std::iter::once("help".to_owned()))
            .map(Value::String)
            .collect(),
        Some(n) => match COMMANDS.iter().find(|c| c.name == n) {
            Some(c) => vec![
                Value::String(format!("{} {}", c.name, c.args).trim_end().to_owned()),
                Value::str(c.help),
            ],
            None => return fail(&format!("no command {n}; `help` lists them")),
        },
    };
    vec![Value::vocab("many"), Value::List(lines)]
}

fn eye_dimensions(lab: &Lab, eye: Eye) -> Vec<Value> {
    let rig = lab.config().rig();
    let size = rig.quad_size_m(eye);
    doubles(&[size.x, size.y])
}

fn eye_offsets(lab: &Lab, eye: Eye) -> Vec<Value> {
    let o = lab.view.image_offsets[eye];
    doubles(&[o.azimuth_deg.to_radians(), o.elevation_deg.to_radians()])
}

fn set_eye_offsets(lab: &mut Lab, args: &Args<'_>, eye: Eye) -> Result<Vec<Value>, String> {
    args.count(2)?;
    let az = args.f64(0, "azimuth (rad)")?;
    let el = args.f64(1, "elevation (rad)")?;
    lab.set_view(|v| {
        v.image_offsets[eye].azimuth_deg = az.to_degrees();
        v.image_offsets[eye].elevation_deg = el.to_degrees();
    })
    .map_err(|e| format!("{}: ({az}, {el}) rad refused: {e}", args.name))?;
    Ok(ok())
}

fn set_eye_rotation(lab: &mut Lab, args: &Args<'_>, eye: Eye) -> Result<Vec<Value>, String> {
    args.count(1)?;
    let roll = args.f64(0, "angle (rad)")?;
    lab.set_view(|v| v.image_offsets[eye].roll_deg = roll.to_degrees())
        .map_err(|e| format!("{}: {roll} rad refused: {e}", args.name))?;
    Ok(ok())
}

/// A setter of one view value, in the view's own unit.
fn set_view_value(
    lab: &mut Lab,
    args: &Args<'_>,
    what: &str,
    set: fn(&mut ViewTuning, f64),
) -> Result<Vec<Value>, String> {
    args.count(1)?;
    let x = args.f64(0, what)?;
    lab.set_view(|v| set(v, x))
        .map_err(|e| format!("{}: {x} refused: {e}", args.name))?;
    Ok(ok())
}

/// A setter of one control value.
fn set_control_value(
    lab: &mut Lab,
    args: &Args<'_>,
    set: fn(&mut super::ControlTuning, f64),
) -> Result<Vec<Value>, String> {
    args.count(1)?;
    let x = args.f64(0, "the value")?;
    lab.set_control(|c| set(c, x))
        .map_err(|e| format!("{}: {x} refused: {e}", args.name))?;
    Ok(ok())
}

fn set_enabled(args: &Args<'_>, flags: &mut [bool], what: &str) -> Result<Vec<Value>, String> {
    args.count(2)?;
    let i = args.i32(0, "the index")?;
    let on = args.bool(1, "enabled")?;
    match usize::try_from(i).ok().and_then(|i| flags.get_mut(i)) {
        Some(f) => {
            *f = on;
            Ok(ok())
        }
        // The device's answer: false for an index out of bounds.
        None => Err(format!(
            "{}: no {what} {i} ({} configured)",
            args.name,
            flags.len()
        )),
    }
}

fn gaze_state(lab: &Lab) -> Vec<Value> {
    let r = &lab.report;
    let eye = |e: Eye| {
        let state = match r.deadzone[e] {
            Some(gazexr_core::DeadZoneState::Hold) => "hold",
            Some(gazexr_core::DeadZoneState::Move) => "move",
            None => "none",
        };
        let mut v = vec![Value::str(e.name()), Value::str(state)];
        if let Some(p) = r.hit_px[e] {
            v.extend([Value::Float64(p.x), Value::Float64(p.y)]);
        }
        Value::List(v)
    };
    vec![
        Value::str(if lab.paused { "paused" } else { "running" }),
        eye(Eye::Left),
        eye(Eye::Right),
    ]
}

fn face_state(lab: &Lab) -> Vec<Value> {
    let Some(f) = &lab.report.face else {
        return vec![Value::str("none")];
    };
    let mut reply = vec![
        Value::str(if lab.face_paused { "paused" } else { "running" }),
        Value::List(vec![Value::str("eyelid"), Value::Float64(f.eyelid_closed)]),
        Value::List(vec![
            Value::str("operator"),
            f.operator_closed.map_or(Value::str("none"), Value::Float64),
        ]),
    ];
    if let Some(e) = &f.expression {
        let mut items = vec![Value::str("expression")];
        items.extend(e.iter().map(|c| Value::str(c)));
        reply.push(Value::List(items));
    }
    reply
}

/// A command without arguments whose reply is `$reply`, made from `$lab`.
macro_rules! getter {
    ($name:literal, $help:literal, |$lab:tt| $reply:expr) => {
        Command {
            name: $name,
            args: "",
            help: $help,
            run: |$lab, a| {
                a.count(0)?;
                Ok($reply)
            },
        }
    };
}

macro_rules! no_args {
    ($args:expr) => {
        $args.count(0)?
    };
}

const COMMANDS: &[Command] = &[
    getter!("getLeftImageDimensions", "The left image's width and height on its quad, in metres.", |lab| eye_dimensions(lab, Eye::Left)),
    getter!("getRightImageDimensions", "The right image's width and height on its quad, in metres.", |lab| eye_dimensions(lab, Eye::Right)),
    getter!("getLeftImageAnglesOffsets", "The left image's azimuth (+ anticlockwise) and elevation (+ up) offsets, rad.", |lab| eye_offsets(lab, Eye::Left)),
    getter!("getRightImageAnglesOffsets", "The right image's azimuth (+ anticlockwise) and elevation (+ up) offsets, rad.", |lab| eye_offsets(lab, Eye::Right)),
    getter!("getLeftImageRotation", "The left image's rotation about its centre, rad, + anticlockwise.", |lab| double(lab.view.image_offsets.left.roll_deg.to_radians())),
    getter!("getRightImageRotation", "The right image's rotation about its centre, rad, + anticlockwise.", |lab| double(lab.view.image_offsets.right.roll_deg.to_radians())),
    Command {
        name: "setLeftImageAnglesOffsets",
        args: "azimuth elevation",
        help: "Turn the left image: azimuth (+ anticlockwise) and elevation (+ up), rad, each within ±30°.",
        run: |lab, a| set_eye_offsets(lab, a, Eye::Left),
    },
    Command {
        name: "setRightImageAnglesOffsets",
        args: "azimuth elevation",
        help: "Turn the right image: azimuth (+ anticlockwise) and elevation (+ up), rad, each within ±30°.",
        run: |lab, a| set_eye_offsets(lab, a, Eye::Right),
    },
    Command {
        name: "setLeftImageRotation",
        args: "angle",
        help: "Roll the left image about its centre, rad, + anticlockwise, within ±30°.",
        run: |lab, a| set_eye_rotation(lab, a, Eye::Left),
    },
    Command {
        name: "setRightImageRotation",
        args: "angle",
        help: "Roll the right image about its centre, rad, + anticlockwise, within ±30°.",
        run: |lab, a| set_eye_rotation(lab, a, Eye::Right),
    },
    getter!("isLeftEyeActive", "Whether the left eye shows a camera image.", |lab| flag(lab.report.eye_active.left)),
    getter!("isRightEyeActive", "Whether the right eye shows a camera image.", |lab| flag(lab.report.eye_active.right)),
    getter!("getEyesZPosition", "The quads' z position, m (negative: in front of the eyes).", |lab| double(lab.view.quad_depth_m)),
    Command {
        name: "setEyesZPosition",
        args: "eyesZPosition",
        help: "Move the quads to this z, m (its sign is ignored: in front), 0 < |z| <= 100; their angular size stays.",
        run: |lab, a| set_view_value(lab, a, "eyesZPosition (m)", |v, z| v.quad_depth_m = -z.abs()),
    },
    getter!("getInterCameraDistance", "The lateral distance between the two camera images, m.", |lab| double(lab.view.inter_camera_distance_m)),
    Command {
        name: "setInterCameraDistance",
        args: "distance",
        help: "Set the lateral distance between the two camera images, m, in [0, 1].",
        run: |lab, a| {
            set_view_value(lab, a, "distance (m)", |v, d| v.inter_camera_distance_m = d)
        },
    },
    getter!("getIPD", "The operator's inter-pupillary distance as the viewer draws it, m.", |lab| double(lab.report.ipd_m)),
    Command {
        name: "setGUIEnabled",
        args: "GUIIndex enabled",
        help: "Show or hide image overlay GUIIndex; false for an index not configured.",
        run: |lab, a| set_enabled(a, &mut lab.guis_enabled, "image overlay"),
    },
    Command {
        name: "setLabelEnabled",
        args: "labelIndex enabled",
        help: "Show or hide label labelIndex; false for an index not configured.",
        run: |lab, a| set_enabled(a, &mut lab.labels_enabled, "label"),
    },
    getter!("resetTransforms", "openxr_origin back at openxr_origin_raw, and every pose's filter started over; false where the avatar is not published.", |lab| avatar_call(lab, |a| { a.reset(); true })),
    getter!("alignRootFrameToHeadset", "openxr_origin to the head's heading and position (the raw root stays); false without a head or where the avatar is not published.", |lab| avatar_call(lab, |a| a.align_root_to_head())),
    getter!("getLeftHandInteractionProfile", "The profile the left hand is bound to (oculus_touch_controller, htc_vive_controller, khr_simple_controller, valve_index_controller, none).", |lab| hand_profile(lab, gazexr_core::avatar::Hand::Left)),
    getter!("getRightHandInteractionProfile", "The profile the right hand is bound to.", |lab| hand_profile(lab, gazexr_core::avatar::Hand::Right)),
    Command {
        name: "setCustomPoseRelativePosition",
        args: "customFrameName x y z",
        help: "A custom pose's offset in its parent's frame, m (a `*` component stays dropped); false for a name not configured.",
        run: |lab, a| set_custom_pose(lab, a, "x, y, z (m)", |p, n, v| p.set_custom_position(n, v)),
    },
    Command {
        name: "setCustomPoseRelativeOrientation",
        args: "customFrameName angle1 angle2 angle3",
        help: "A custom pose's angle offsets, rad, in its configured Euler order (a `*` angle stays dropped); false for a name not configured.",
        run: |lab, a| set_custom_pose(lab, a, "angles (rad)", |p, n, v| p.set_custom_angles(n, v)),
    },
    getter!("restartJoypadControlServer", "The joypad's ports closed and opened again; false where it is not published.", |lab| avatar_call(lab, |a| { a.restart_joypad(); true })),
    Command {
        name: "resetView",
        args: "",
        help: "gazexr: image offsets, rotations, z position and inter-camera distance back to those in force at start.",
        run: |lab, a| {
            no_args!(a);
            lab.reset_view()?;
            Ok(ok())
        },
    },
    Command {
        name: "pause",
        args: "",
        help: "gazexr: stop following the gaze; the eyes and neck hold still.",
        run: |lab, a| {
            no_args!(a);
            lab.paused = true;
            Ok(ok())
        },
    },
    Command {
        name: "resume",
        args: "",
        help: "gazexr: follow the gaze again.",
        run: |lab, a| {
            no_args!(a);
            lab.paused = false;
            Ok(ok())
        },
    },
    Command {
        name: "recentre",
        args: "",
        help: "gazexr: the simulated head's eyes back to straight ahead (the preview homes a real head, as its R does).",
        run: |lab, a| {
            no_args!(a);
            lab.recentre = true;
            Ok(ok())
        },
    },
    Command {
        name: "home",
        args: "",
        help: "gazexr: move the real eyes to robot.home_deg in position mode, then follow the gaze again.",
        run: |lab, a| {
            no_args!(a);
            if !lab.can_home {
                return Err(
                    "home: this viewer drives no real head with robot.home_deg set \
                     (the simulated head: recentre)"
                        .into(),
                );
            }
            lab.home = true;
            Ok(ok())
        },
    },
    getter!("getGazeState", "gazexr: running or paused, then per eye (name, hold/move/none, hit u v in pixels).", |lab| gaze_state(lab)),
    getter!("getFaceState", "gazexr: none (this end drives no face), or running/paused, (eyelid CLOSED) (operator CLOSED, or none without valid data), (expression LEB REB MOU) where driven.", |lab| face_state(lab)),
    Command {
        name: "pauseFace",
        args: "",
        help: "gazexr: stop following the operator's face (the eyelid opens after face.timeout_s, the expressions hold); the eyes go on.",
        run: |lab, a| {
            no_args!(a);
            lab.face_paused = true;
            Ok(ok())
        },
    },
    Command {
        name: "resumeFace",
        args: "",
        help: "gazexr: follow the operator's face again.",
        run: |lab, a| {
            no_args!(a);
            lab.face_paused = false;
            Ok(ok())
        },
    },
    getter!("get_gain", "gazexr: the controller's gain k, 1/s.", |lab| double(lab.control.gain)),
    Command {
        name: "set_gain",
        args: "k",
        help: "gazexr: set the gain k, 1/s, in [0, 100].",
        run: |lab, a| set_control_value(lab, a, |c, x| c.gain = x),
    },
    getter!("get_deadzone_m", "gazexr: the dead-zone radius d on the quad, m.", |lab| double(lab.control.deadzone_m)),
    Command {
        name: "set_deadzone_m",
        args: "d",
        help: "gazexr: set the dead-zone radius, m, in [0, 1].",
        run: |lab, a| set_control_value(lab, a, |c, x| c.deadzone_m = x),
    },
    getter!("get_release_offset_m", "gazexr: how far beyond the dead zone the release circle lies, m.", |lab| double(lab.control.release_offset_m)),
    Command {
        name: "set_release_offset_m",
        args: "offset",
        help: "gazexr: set the release circle's offset, m, in [0, 1].",
        run: |lab, a| set_control_value(lab, a, |c, x| c.release_offset_m = x),
    },
    getter!("get_release_s", "gazexr: how long the gaze must stay outside the release circle, s.", |lab| double(lab.control.release_s)),
    Command {
        name: "set_release_s",
        args: "T",
        help: "gazexr: set the release time, s, within the config's bounds.",
        run: |lab, a| set_control_value(lab, a, |c, x| c.release_s = x),
    },
];

/// Every command name, in the order `help` lists them (for the README test).
pub fn names() -> impl Iterator<Item = &'static str> {
    COMMANDS.iter().map(|c| c.name)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::lab::Requests;

    fn call(lab: &mut Lab, text: &str) -> Vec<Value> {
        // As `yarp rpc` parses a line: numbers, `true`/`false`, words.
        let values = text
            .split_whitespace()
            .map(|w| match w {
                "true" => Value::Vocab(u32::from(b'1')),
                "false" => Value::Vocab(0),
                _ => match (w.parse::<i32>(), w.parse::<f64>()) {
                    (Ok(i), _) => Value::Int32(i),
                    (_, Ok(x)) => Value::Float64(x),
                    _ => Value::str(w),
                },
            })
            .collect::<Vec<_>>();
        answer(lab, &values)
    }

    fn reason(reply: &[Value]) -> String {
        assert_eq!(reply.first(), Some(&Value::vocab("fail")), "{reply:?}");
        reply[1].as_str().unwrap().to_owned()
    }

    fn list(reply: &[Value]) -> Vec<f64> {
        reply[0]
            .as_list()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect()
    }

    #[test]
    fn every_setter_round_trips_through_its_getter() {
        let mut lab = Lab::new(&Config::default(), None);
        assert!(is_ok(&call(
            &mut lab,
            "setLeftImageAnglesOffsets 0.05 -0.02"
        )));
        // Kept in degrees (the config's unit): back to within an ulp or two.
        let l = list(&call(&mut lab, "getLeftImageAnglesOffsets"));
        assert!(
            (l[0] - 0.05).abs() < 1e-15 && (l[1] + 0.02).abs() < 1e-15,
            "{l:?}"
        );
        assert!(is_ok(&call(
            &mut lab,
            "setRightImageAnglesOffsets -0.03 0.01"
        )));
        let r = list(&call(&mut lab, "getRightImageAnglesOffsets"));
        assert!((r[0] + 0.03).abs() < 1e-15 && (r[1] - 0.01).abs() < 1e-15);
        assert!(is_ok(&call(&mut lab, "setLeftImageRotation 0.1")));
        let roll = call(&mut lab, "getLeftImageRotation")[0].as_f64().unwrap();
        assert!((roll - 0.1).abs() < 1e-15, "{roll}");
        assert!(is_ok(&call(&mut lab, "setRightImageRotation -0.2")));
        let roll = call(&mut lab, "getRightImageRotation")[0].as_f64().unwrap();
        assert!((roll + 0.2).abs() < 1e-15, "{roll}");
        // The device's sign rule: the quads stay in front.
        assert!(is_ok(&call(&mut lab, "setEyesZPosition 1.5")));
        assert_eq!(call(&mut lab, "getEyesZPosition"), double(-1.5));
        assert!(is_ok(&call(&mut lab, "setInterCameraDistance 0.07")));
        assert_eq!(call(&mut lab, "getInterCameraDistance"), double(0.07));
        assert!(is_ok(&call(&mut lab, "set_gain 3.5")));
        assert_eq!(call(&mut lab, "get gain"), double(3.5));
        assert!(is_ok(&call(&mut lab, "set deadzone_m 0.03")));
        assert_eq!(call(&mut lab, "get_deadzone_m"), double(0.03));
        assert!(is_ok(&call(&mut lab, "set_release_offset_m 0.05")));
        assert_eq!(call(&mut lab, "get_release_offset_m"), double(0.05));
        assert!(is_ok(&call(&mut lab, "set_release_s 0.25")));
        assert_eq!(call(&mut lab, "get_release_s"), double(0.25));
        // Each change moved the generation the viewer watches.
        assert_eq!(lab.generation, 10);
    }

    #[test]
    fn the_focal_relation_sizes_the_images() {
        let mut lab = Lab::new(&Config::default(), None);
        let at = |lab: &mut Lab| list(&call(lab, "getLeftImageDimensions"));
        let near = at(&mut lab);
        // w = W·|pz|/fx = 1024·0.8/726.4.
        assert!((near[0] - 1024.0 * 0.8 / 726.4).abs() < 1e-12, "{near:?}");
        call(&mut lab, "setEyesZPosition -1.6");
        let far = at(&mut lab);
        assert!((far[0] / near[0] - 2.0).abs() < 1e-12 && (far[1] / near[1] - 2.0).abs() < 1e-12);
    }

    #[test]
    fn refused_values_name_what_is_wrong_and_change_nothing() {
        let mut lab = Lab::new(&Config::default(), None);
        let before = (lab.view, lab.control, lab.generation);
        let why = reason(&call(&mut lab, "setLeftImageAnglesOffsets 0.9 0"));
        assert!(
            why.contains("display.image_offsets.left.azimuth_deg"),
            "{why}"
        );
        let why = reason(&call(&mut lab, "setEyesZPosition 0"));
        assert!(why.contains("display.quad_depth_m"), "{why}");
        let why = reason(&call(&mut lab, "setInterCameraDistance abc"));
        assert!(why.contains("must be a number"), "{why}");
        let why = reason(&call(&mut lab, "setLeftImageRotation"));
        assert!(why.contains("takes 1 argument"), "{why}");
        let why = reason(&call(&mut lab, "set_gain 1000"));
        assert!(why.contains("control.gain"), "{why}");
        let why = reason(&call(&mut lab, "setLabelEnabled 3 true"));
        assert!(why.contains("no label 3"), "{why}");
        let why = reason(&call(&mut lab, "flyToTheMoon"));
        assert!(why.contains("unknown command flyToTheMoon"), "{why}");
        let why = reason(&answer(&mut lab, &[Value::Float64(f64::NAN)]));
        assert!(why.contains("command name"), "{why}");
        let why = reason(&answer(
            &mut lab,
            &[Value::str("setEyesZPosition"), Value::Float64(f64::NAN)],
        ));
        assert!(why.contains("display.quad_depth_m"), "{why}");
        assert_eq!((lab.view, lab.control, lab.generation), before);
    }

    #[test]
    fn labels_switch_and_requests_reach_the_viewer() {
        let mut lab = Lab::new(&Config::default(), None);
        // What the viewer's threads see: published after each command.
        let live = lab.live();
        lab.labels_enabled = vec![true, true];
        assert!(is_ok(&call(&mut lab, "setLabelEnabled 1 false")));
        assert_eq!(live.view().labels_enabled, [true, false]);
        assert!(is_ok(&call(&mut lab, "pause")));
        assert!(live.view().paused);
        assert_eq!(call(&mut lab, "getGazeState")[0], Value::str("paused"));
        assert!(is_ok(&call(&mut lab, "resume")));
        assert!(!live.view().paused);
        assert!(is_ok(&call(&mut lab, "recentre")));
        let taken = live.take_requests();
        assert!(taken.recentre && !taken.home, "{taken:?}");
        assert_eq!(live.take_requests(), Requests::default(), "taken once");
        assert!(reason(&call(&mut lab, "home")).contains("no real head"));
        lab.can_home = true;
        assert!(is_ok(&call(&mut lab, "home")));
        assert!(live.take_requests().home);
        // The face: none driven here, then its state; its pause alone.
        assert_eq!(call(&mut lab, "getFaceState"), vec![Value::str("none")]);
        assert!(is_ok(&call(&mut lab, "pauseFace")));
        assert!(live.view().face_paused && !live.view().paused);
        // As the session reports it.
        live.report(|r| {
            r.face = Some(crate::face::FaceRecord {
                operator_closed: None,
                eyelid_closed: 0.25,
                expression: Some(["neu".into(), "neu".into(), "hap".into()]),
                ..Default::default()
            })
        });
        let state = call(&mut lab, "getFaceState");
        assert_eq!(
            gazexr_yarp::bottle::to_text(&state),
            r#""paused" ("eyelid" 0.25) ("operator" "none") ("expression" "neu" "neu" "hap")"#
        );
        assert!(is_ok(&call(&mut lab, "resumeFace")));
        assert!(!live.view().face_paused);
    }

    #[test]
    fn the_readme_lists_every_command() {
        let readme = include_str!("../../README.md");
        for name in names() {
            assert!(readme.contains(&format!("`{name}")), "README lacks {name}");
        }
    }

    #[test]
    fn each_call_is_the_viewer_s_the_controller_s_or_both() {
        let of = |text: &str| {
            let call: Vec<Value> = text.split_whitespace().map(Value::str).collect();
            share(&call)
        };
        assert_eq!(of("setLeftImageAnglesOffsets 0.1 0"), Share::Geometry);
        assert_eq!(of("setEyesZPosition -1"), Share::Geometry);
        assert_eq!(of("resetView"), Share::ResetGeometry);
        assert_eq!(of("set gain 3"), Share::ControlValue);
        assert_eq!(of("get_deadzone_m"), Share::Controller);
        assert_eq!(of("home"), Share::Controller);
        assert_eq!(of("recentre"), Share::Controller);
        assert_eq!(of("getFaceState"), Share::Controller);
        assert_eq!(of("pauseFace"), Share::Controller);
        for viewer in [
            "getLeftImageAnglesOffsets",
            "pause",
            "setLabelEnabled 0 1",
            "help",
            "nope",
        ] {
            assert_eq!(of(viewer), Share::Viewer, "{viewer}");
        }
        // The geometry a new controller is given: the six values in force.
        let mut lab = Lab::new(&Config::default(), None);
        assert!(is_ok(&call(&mut lab, "setRightImageRotation 0.2")));
        let calls = rig_calls(&lab);
        assert_eq!(calls.len(), 6);
        let mut other = Lab::new(&Config::default(), None);
        for c in &calls {
            assert!(is_ok(&answer(&mut other, c)), "{c:?}");
        }
        assert_eq!(other.view, lab.view);
    }

    #[test]
    fn a_thrift_clients_vocab_words_name_the_command() {
        let mut lab = Lab::new(&Config::default(), None);
        let reply = answer(&mut lab, &[Value::vocab("get"), Value::vocab("gain")]);
        assert_eq!(reply, double(2.0));
        let reply = answer(&mut lab, &[Value::vocab("help")]);
        assert_eq!(reply[0], Value::vocab("many"));
    }

    #[test]
    fn with_the_controller_remote_control_values_are_refused() {
        let mut lab = Lab::new(&Config::default(), None);
        lab.controller_remote = true;
        assert!(reason(&call(&mut lab, "set_gain 3")).contains("gazexr robot"));
        assert_eq!(lab.control.gain, 2.0);
        // The view is still the viewer's own.
        assert!(is_ok(&call(&mut lab, "setLeftImageRotation 0.1")));
        // A value the remote controller took is mirrored for the HUD.
        assert!(is_ok(&lab.mirror(|lab| call(lab, "set_gain 3"))));
        assert_eq!(lab.control.gain, 3.0);
        assert!(lab.controller_remote);
    }

    #[test]
    fn help_lists_every_command_and_explains_one() {
        let reply = call(&mut Lab::new(&Config::default(), None), "help");
        assert_eq!(reply[0], Value::vocab("many"));
        let lines = reply[1].as_list().unwrap();
        for name in names() {
            assert!(lines.contains(&Value::str(name)), "{name}");
        }
        let reply = call(
            &mut Lab::new(&Config::default(), None),
            "help setEyesZPosition",
        );
        assert!(reply[1].as_list().unwrap()[1]
            .as_str()
            .unwrap()
            .contains("angular size"));
    }
}
