//! Where a camera quad goes (docs/design.md §5, §8): the one rule every
//! display uses — the headset's quad and projection layers, the preview,
//! the snapshot — and the one the headless world-lock figures measure.
//!
//! A head-locked quad (`View`) hangs in front of the eye at the joint
//! angles of its frame's capture; a world-locked one (`Local`) also hangs
//! on the neck at that capture, seen from the operator's head now:
//! `hRb·bRn = head⁻¹·neck`, with the head relative to its reference.

use glam::{DAffine3, DQuat, DVec2, DVec3};
use serde::{Deserialize, Serialize};

use crate::geometry::StereoRig;
use crate::joints::EyeAngles;
use crate::neck::NeckAngles;
use crate::stereo::Eye;

/// Where the quads live: head-locked (OpenXR VIEW) or world-locked (LOCAL).
/// One type for the config, the compositor and the OpenXR layers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Space {
    /// Head-locked: a layer's pose is `headset_from_layer`.
    #[default]
    View,
    /// World-locked: a layer's pose is `local_from_layer`.
    Local,
}

impl Space {
    /// The rule itself: `hRb·bRn` for a quad posed on `neck` seen from the
    /// head at `local_from_head` — the identity for head-locked quads,
    /// `head⁻¹·neck` for world-locked ones.
    pub fn head_from_neck(self, local_from_head: DQuat, neck: NeckAngles) -> DQuat {
        match self {
            Space::View => DQuat::IDENTITY,
            Space::Local => local_from_head.inverse() * neck.rotation(),
        }
    }

    /// The head in the frame the quads are fixed in: `local_from_head`
    /// world-locked, the identity head-locked.
    pub fn world_from_head(self, local_from_head: DQuat) -> DQuat {
        match self {
            Space::View => DQuat::IDENTITY,
            Space::Local => local_from_head,
        }
    }
}

/// The placement rule for one display's quads.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuadPlacement {
    pub rig: StereoRig,
    pub space: Space,
}

/// One quad, placed: in the headset frame (VIEW) and in its space's own
/// frame (VIEW or LOCAL, as a layer is submitted).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlacedQuad {
    pub eye: Eye,
    /// The neck's frame as the head sees it (the identity head-locked).
    pub head_from_neck: DQuat,
    /// The quad's centre in the headset frame.
    pub headset_from_quad: DAffine3,
    /// The quad's centre in `space`'s frame: the same as
    /// `headset_from_quad` head-locked, `local_from_head ·` it world-locked.
    pub space_from_quad: DAffine3,
    pub size_m: DVec2,
}

impl QuadPlacement {
    pub fn new(rig: StereoRig, space: Space) -> Self {
        Self { rig, space }
    }

    /// Eye `eye`'s quad for a frame posed at the eye joints `pose` and the
    /// neck `neck` (its capture's), the operator's head at
    /// `local_from_head` (relative to the reference, rotation only) and
    /// at `local_from_headset` in the space's frame (with position, as the
    /// runtime locates it; pass the rotation alone where there is none).
    pub fn place(
        &self,
        eye: Eye,
        pose: &EyeAngles,
        neck: NeckAngles,
        local_from_head: DQuat,
        local_from_headset: DAffine3,
    ) -> PlacedQuad {
        let head_from_neck = self.space.head_from_neck(local_from_head, neck);
        let headset_from_quad = self.rig.headset_from_quad_on(eye, head_from_neck, pose);
        let space_from_quad = match self.space {
            Space::View => headset_from_quad,
            Space::Local => local_from_headset * headset_from_quad,
        };
        PlacedQuad {
            eye,
            head_from_neck,
            headset_from_quad,
            space_from_quad,
            size_m: self.rig.quad_size_m(eye),
        }
    }

    /// Both eyes' quads ([`Self::place`]) for a head without position.
    pub fn place_both(
        &self,
        pose: &crate::Stereo<EyeAngles>,
        neck: &crate::Stereo<NeckAngles>,
        local_from_head: DQuat,
    ) -> crate::Stereo<PlacedQuad> {
        crate::Stereo::from_fn(|eye| {
            self.place(
                eye,
                &pose[eye],
                neck[eye],
                local_from_head,
                DAffine3::from_quat(local_from_head),
            )
        })
    }
}

impl PlacedQuad {
    /// The headset-frame point of a point on the quad (image frame, metres
    /// from its centre's eye axis, as [`StereoRig::shown_on_quad_on`] gives).
    pub fn point_in_headset(&self, rig: &StereoRig, hit_m: DVec2) -> DVec3 {
        let centre = rig.cameras[rig.shows(self.eye)].quad_centre_in_eye(rig.depth_m);
        let on_quad = DVec3::new(hit_m.x, hit_m.y, 0.0) - DVec3::new(centre.x, centre.y, 0.0);
        self.headset_from_quad.transform_point3(on_quad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::CameraIntrinsics;
    use crate::joints::JointAngles;
    use crate::stereo::Stereo;

    fn rig() -> StereoRig {
        let camera = CameraIntrinsics {
            width_px: 640,
            height_px: 480,
            fx_px: 500.0,
            fy_px: 500.0,
            cx_px: 330.0,
            cy_px: 230.0,
        };
        StereoRig {
            depth_m: -1.0,
            inter_camera_distance_m: 0.068,
            cameras: Stereo::new(camera, camera),
            offsets: Stereo::new(Default::default(), Default::default()),
            mono: None,
        }
    }

    #[test]
    fn head_locked_quads_ignore_head_and_neck() {
        let p = QuadPlacement::new(rig(), Space::View);
        let angles = JointAngles::new(3.0, -5.0, 2.0);
        let neck = NeckAngles {
            pitch_deg: 10.0,
            roll_deg: 0.0,
            yaw_deg: 20.0,
        };
        let head = DQuat::from_rotation_y(0.3);
        let q = p.place(
            Eye::Left,
            &angles.to_eye_angles(),
            neck,
            head,
            DAffine3::from_quat(head),
        );
        let still = rig().headset_from_quad(Eye::Left, &angles.to_eye_angles());
        assert!(q.headset_from_quad.abs_diff_eq(still, 1e-12));
        assert_eq!(q.space_from_quad, q.headset_from_quad);
    }

    /// A world-locked quad on a neck that turned with the head stays where
    /// the same quad without neck and head would be: head⁻¹·neck cancels.
    #[test]
    fn world_locked_quads_cancel_a_neck_that_followed_the_head() {
        let p = QuadPlacement::new(rig(), Space::Local);
        let angles = JointAngles::new(0.0, 4.0, 1.0);
        let neck = NeckAngles {
            pitch_deg: 0.0,
            roll_deg: 0.0,
            yaw_deg: 25.0,
        };
        let head = neck.rotation();
        let q = p.place(
            Eye::Right,
            &angles.to_eye_angles(),
            neck,
            head,
            DAffine3::from_quat(head),
        );
        let still = rig().headset_from_quad(Eye::Right, &angles.to_eye_angles());
        assert!(q.headset_from_quad.abs_diff_eq(still, 1e-12));
        // In LOCAL it is turned with the head.
        let want = DAffine3::from_quat(head) * still;
        assert!(q.space_from_quad.abs_diff_eq(want, 1e-12));
    }

    #[test]
    fn a_quad_point_is_the_rigs_own() {
        let r = rig();
        let p = QuadPlacement::new(r, Space::Local);
        let angles = JointAngles::new(2.0, -3.0, 1.5);
        let neck = NeckAngles {
            pitch_deg: 5.0,
            roll_deg: 1.0,
            yaw_deg: -10.0,
        };
        let head = DQuat::from_rotation_y(0.2) * DQuat::from_rotation_x(-0.1);
        let q = p.place(
            Eye::Left,
            &angles.to_eye_angles(),
            neck,
            head,
            DAffine3::from_quat(head),
        );
        let hit = DVec2::new(0.05, -0.03);
        let want =
            r.quad_point_in_headset_on(Eye::Left, q.head_from_neck, &angles.to_eye_angles(), hit);
        assert!(q.point_in_headset(&r, hit).abs_diff_eq(want, 1e-12));
    }
}
