//! Custom poses (the OpenXR headset device's `CUSTOM_POSES`, as its
//! v0.0.10 computes them): a frame made from another one, its parent.
//!
//! Each of the three position components and three Euler angles is either
//! a number or `*`. In the root frame (`openxr_origin`), a numbered
//! position component is that component of `parent · offset` (the offset
//! taken in the parent's frame), a `*` one is 0. The rotation is the
//! parent's turned by `R(axis₀, a₀)·R(axis₁, a₁)·R(axis₂, a₂)` (in the
//! pose's order), where a numbered angle is its number and a `*` angle is
//! that angle of the parent's inverse: so all `*` is the root's
//! orientation, and all numbers an offset in the parent's frame.
//! A static pose is its offsets alone, published under its parent.

use glam::{DQuat, DVec3, EulerRot};

/// The order of the three Euler angles: the rotation is
/// `R(axis₀, a₀) · R(axis₁, a₁) · R(axis₂, a₂)` (intrinsic, as the device's).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EulerOrder {
    axes: [usize; 3],
    rot: EulerRot,
}

/// An order that is not x, y and z once each (the device's six).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{0}` is no Euler order: x, y and z once each (xyz, xzy, yxz, yzx, zxy, zyx)")]
pub struct BadEulerOrder(pub String);

impl EulerOrder {
    pub fn parse(text: &str) -> Result<Self, BadEulerOrder> {
        let bad = || BadEulerOrder(text.to_owned());
        let lower = text.to_ascii_lowercase();
        let mut axes = [0; 3];
        if lower.len() != 3 {
            return Err(bad());
        }
        for (slot, c) in axes.iter_mut().zip(lower.chars()) {
            *slot = match c {
                'x' => 0,
                'y' => 1,
                'z' => 2,
                _ => return Err(bad()),
            };
        }
        let rot = match lower.as_str() {
            "xyz" => EulerRot::XYZ,
            "xzy" => EulerRot::XZY,
            "yxz" => EulerRot::YXZ,
            "yzx" => EulerRot::YZX,
            "zxy" => EulerRot::ZXY,
            "zyx" => EulerRot::ZYX,
            _ => return Err(bad()),
        };
        Ok(Self { axes, rot })
    }

    /// The axis (0 x, 1 y, 2 z) of each angle.
    pub fn axes(&self) -> [usize; 3] {
        self.axes
    }

    /// `rotation`'s three angles in this order, radians.
    pub fn angles(&self, rotation: DQuat) -> [f64; 3] {
        let (a, b, c) = rotation.to_euler(self.rot);
        [a, b, c]
    }

    /// The rotation of three angles in this order.
    pub fn rotation(&self, angles: [f64; 3]) -> DQuat {
        DQuat::from_euler(self.rot, angles[0], angles[1], angles[2])
    }
}

/// A custom pose's settings: its offsets, `None` for a `*`.
#[derive(Debug, Clone, PartialEq)]
pub struct CustomPose {
    pub order: EulerOrder,
    /// Metres, in the parent's frame.
    pub position_m: [Option<f64>; 3],
    /// Radians, added to the parent's angles.
    pub angles_rad: [Option<f64>; 3],
}

impl CustomPose {
    /// `setCustomPoseRelativePosition`: new offsets for the numbered
    /// components (a `*` stays one).
    pub fn set_position(&mut self, position_m: [f64; 3]) {
        for (slot, v) in self.position_m.iter_mut().zip(position_m) {
            if slot.is_some() {
                *slot = Some(v);
            }
        }
    }

    /// `setCustomPoseRelativeOrientation`: new angle offsets, as above.
    pub fn set_angles(&mut self, angles_rad: [f64; 3]) {
        for (slot, v) in self.angles_rad.iter_mut().zip(angles_rad) {
            if slot.is_some() {
                *slot = Some(v);
            }
        }
    }

    /// The pose from its parent's, both in the root frame.
    pub fn from_parent(&self, parent_position_m: DVec3, parent_rotation: DQuat) -> (DVec3, DQuat) {
        let offset = DVec3::from_array(self.position_m.map(|c| c.unwrap_or(0.0)));
        let moved = parent_position_m + parent_rotation * offset;
        let keep = |i: usize, v: f64| if self.position_m[i].is_some() { v } else { 0.0 };
        let position = DVec3::new(keep(0, moved.x), keep(1, moved.y), keep(2, moved.z));
        let cancelled = self.order.angles(parent_rotation.inverse());
        let mut angles = [0.0; 3];
        for (i, angle) in angles.iter_mut().enumerate() {
            *angle = self.angles_rad[i].unwrap_or(cancelled[i]);
        }
        (position, parent_rotation * self.order.rotation(angles))
    }

    /// A static pose: its offsets alone, in its parent's frame (a `*` is 0).
    pub fn offsets(&self) -> (DVec3, DQuat) {
        self.from_parent(DVec3::ZERO, DQuat::IDENTITY)
    }

    /// Whether any component is a `*` (which a static pose cannot have).
    pub fn has_star(&self) -> bool {
        self.position_m
            .iter()
            .chain(&self.angles_rad)
            .any(Option::is_none)
    }
}
