//! Custom poses (the OpenXR headset device's `CUSTOM_POSES`): a frame made
//! from another one, its parent, by an offset in the parent's frame and a
//! choice of which of the result's components to keep.
//!
//! Each of the three position components and three Euler angles is either
//! a number or `*`. A numbered position component is that component of
//! `parent · offset` (the offset taken in the parent's frame); a numbered
//! angle is the parent's angle about that axis (in the pose's Euler order)
//! plus the number. A `*` component is dropped: 0. So position `[*, 0, *]`
//! with the head as parent is the head's height alone (x and z 0), and
//! angles `[0, *, *]` in `yxz` keep its heading (the angle about y) alone.
//! Both poses are in the root frame (`openxr_origin`), where the device
//! publishes them.

use glam::{DQuat, DVec3, EulerRot};

/// The order of the three Euler angles: the rotation is
/// `R(axis₀, a₀) · R(axis₁, a₁) · R(axis₂, a₂)` (intrinsic, as the device's).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EulerOrder {
    axes: [usize; 3],
    rot: EulerRot,
}

/// An order that is not three of x, y and z with no axis twice in a row.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "`{0}` is no Euler order: three of x, y, z, none twice in a row \
     (xyz, zyx, yxz, ..., or zyz, xyx, ...)"
)]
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
            "xyx" => EulerRot::XYX,
            "xzx" => EulerRot::XZX,
            "yxy" => EulerRot::YXY,
            "yzy" => EulerRot::YZY,
            "zxz" => EulerRot::ZXZ,
            "zyz" => EulerRot::ZYZ,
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

    /// The pose from its parent's (both in the root frame).
    pub fn from_parent(&self, parent_position_m: DVec3, parent_rotation: DQuat) -> (DVec3, DQuat) {
        let offset = DVec3::from_array(self.position_m.map(|c| c.unwrap_or(0.0)));
        let moved = parent_position_m + parent_rotation * offset;
        let keep = |i: usize, v: f64| if self.position_m[i].is_some() { v } else { 0.0 };
        let position = DVec3::new(keep(0, moved.x), keep(1, moved.y), keep(2, moved.z));
        let parent_angles = self.order.angles(parent_rotation);
        let mut angles = [0.0; 3];
        for (i, angle) in angles.iter_mut().enumerate() {
            if let Some(offset) = self.angles_rad[i] {
                *angle = parent_angles[i] + offset;
            }
        }
        (position, self.order.rotation(angles))
    }
}
