//! The OpenXR-style layer model of a composited frame, free of any GPU:
//! the views (one per operator eye), the quad layers drawn into them, and
//! the projection that maps headset-frame points to view pixels.
//!
//! Conventions follow OpenXR: a view's FOV is four signed half-angles (left
//! and down negative), a quad layer lies in its own x-y plane centred on its
//! pose and faces +z. Poses are `headset_from_*` (docs/design.md §1: x right, y up,
//! z back). Depth is reversed and infinite: 1 at the near plane, 0 at
//! infinity, so nothing in front of the viewer is ever clipped by a far plane.
//! This module must not touch wgpu, robots or gaze: the camera quads are
//! built from the core's pure eq. 2 geometry.

use glam::{DAffine3, DMat3, DMat4, DQuat, DVec2, DVec3, DVec4};
use serde::{Deserialize, Serialize};

pub use gazexr_core::{Eye, Stereo};
use gazexr_core::{EyeAngles, NeckAngles, PlacedQuad, QuadPlacement, StereoRig};

/// Distance of the near clip plane from the view origin, metres.
pub(crate) const NEAR_PLANE_M: f64 = 0.01;

/// A view's field of view as OpenXR gives it: signed half-angles in radians
/// (left and down negative for a symmetric view).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fov {
    pub left_rad: f64,
    pub right_rad: f64,
    pub up_rad: f64,
    pub down_rad: f64,
}

impl Fov {
    pub fn from_deg(left_deg: f64, right_deg: f64, up_deg: f64, down_deg: f64) -> Self {
        Self {
            left_rad: left_deg.to_radians(),
            right_rad: right_deg.to_radians(),
            up_rad: up_deg.to_radians(),
            down_rad: down_deg.to_radians(),
        }
    }

    /// `[left, right, up, down]` in degrees.
    pub fn to_deg(&self) -> [f64; 4] {
        [self.left_rad, self.right_rad, self.up_rad, self.down_rad].map(f64::to_degrees)
    }

    /// OpenXR-style projection, `clip_from_view`, for wgpu's clip space
    /// (x, y in [−1, 1], y up; depth in [0, 1]), reversed infinite depth:
    /// `clip = (…, NEAR, −z)`, so depth = `NEAR/−z`.
    pub fn projection(&self) -> DMat4 {
        let (tl, tr) = (self.left_rad.tan(), self.right_rad.tan());
        let (tu, td) = (self.up_rad.tan(), self.down_rad.tan());
        let (w, h) = (tr - tl, tu - td);
        // Columns of the matrix (glam is column-major).
        DMat4::from_cols(
            DVec4::new(2.0 / w, 0.0, 0.0, 0.0),
            DVec4::new(0.0, 2.0 / h, 0.0, 0.0),
            DVec4::new((tr + tl) / w, (tu + td) / h, 0.0, -1.0),
            DVec4::new(0.0, 0.0, NEAR_PLANE_M, 0.0),
        )
    }
}

/// One eye's view: where it is in the headset, what it sees, its pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    pub eye: Eye,
    pub headset_from_view: DAffine3,
    pub fov: Fov,
    pub width_px: u32,
    pub height_px: u32,
}

impl View {
    /// `clip_from_headset = projection · view_from_headset`.
    pub(crate) fn clip_from_headset(&self) -> DMat4 {
        self.fov.projection() * DMat4::from(self.headset_from_view.inverse())
    }

    /// The view pixel (continuous, rows down) where a headset-frame point
    /// is drawn; `None` when it is not in front of the view.
    pub fn project_point(&self, point_in_headset: DVec3) -> Option<DVec2> {
        let clip = self.clip_from_headset() * point_in_headset.extend(1.0);
        if !clip.is_finite() || clip.w <= NEAR_PLANE_M {
            return None;
        }
        let ndc = DVec2::new(clip.x / clip.w, clip.y / clip.w);
        Some(DVec2::new(
            (ndc.x + 1.0) / 2.0 * self.width_px as f64,
            (1.0 - ndc.y) / 2.0 * self.height_px as f64,
        ))
    }

    /// The headset-frame direction (not unit length) through a view pixel.
    pub fn pixel_direction(&self, pixel: DVec2) -> DVec3 {
        let (tl, tr) = (self.fov.left_rad.tan(), self.fov.right_rad.tan());
        let (tu, td) = (self.fov.up_rad.tan(), self.fov.down_rad.tan());
        let sx = pixel.x / self.width_px as f64;
        let sy = pixel.y / self.height_px as f64;
        let in_view = DVec3::new(tl + sx * (tr - tl), tu - sy * (tu - td), -1.0);
        self.headset_from_view.matrix3 * in_view
    }

    /// The view's origin in the headset frame.
    pub fn origin(&self) -> DVec3 {
        self.headset_from_view.translation
    }
}

/// What the headset's two views share: pixel size, field of view and the
/// operator's inter-pupillary distance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadsetOptics {
    pub width_px: u32,
    pub height_px: u32,
    pub fov: Fov,
    /// The views sit at `∓ipd/2` on x.
    pub ipd_m: f64,
}

/// The two views of a headset: at `∓ipd/2` on x, looking along −z, each
/// with the headset's FOV and pixel size.
pub fn headset_views(headset: &HeadsetOptics) -> Stereo<View> {
    Stereo::from_fn(|eye| View {
        eye,
        headset_from_view: DAffine3::from_translation(DVec3::new(
            eye.side_sign() * headset.ipd_m / 2.0,
            0.0,
            0.0,
        )),
        fov: headset.fov,
        width_px: headset.width_px,
        height_px: headset.height_px,
    })
}

/// Where a layer's pose is given (OpenXR reference spaces): head-locked,
/// the pose is `headset_from_layer`; world-locked, it is `local_from_layer`,
/// which the compositor maps through the frame's `headset_from_local`.
pub use gazexr_core::Space;

/// Which of the operator's eyes see a layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EyeVisibility {
    Left,
    Right,
    Both,
}

impl EyeVisibility {
    pub fn only(eye: Eye) -> Self {
        match eye {
            Eye::Left => Self::Left,
            Eye::Right => Self::Right,
        }
    }

    pub(crate) fn includes(self, eye: Eye) -> bool {
        matches!(
            (self, eye),
            (Self::Both, _) | (Self::Left, Eye::Left) | (Self::Right, Eye::Right)
        )
    }
}

/// A texture the compositor owns; handed out by `Compositor::create_texture`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct TextureId(pub(crate) usize);

/// A textured quad: centred on its pose, in its own x-y plane, facing +z.
/// Texture coordinate (0, 0) is its top-left corner (−x, +y).
#[derive(Debug, Clone, PartialEq)]
pub struct QuadLayer {
    pub name: String,
    pub space: Space,
    /// The pose of the quad's centre in `space` (for [`Space::View`], the
    /// headset frame; for [`Space::Local`], the local frame).
    pub headset_from_layer: DAffine3,
    /// Width and height in metres.
    pub size_m: DVec2,
    pub eye_visibility: EyeVisibility,
    pub texture: TextureId,
}

impl QuadLayer {
    /// The pose in the headset frame, given where the local frame is.
    pub(crate) fn pose_in_headset(&self, headset_from_local: &DAffine3) -> DAffine3 {
        match self.space {
            Space::View => self.headset_from_layer,
            Space::Local => *headset_from_local * self.headset_from_layer,
        }
    }

    /// The four corners in the headset frame: top-left, top-right,
    /// bottom-right, bottom-left (as seen from the front).
    pub fn corners_in_headset(&self, headset_from_local: &DAffine3) -> [DVec3; 4] {
        let pose = self.pose_in_headset(headset_from_local);
        let (hw, hh) = (self.size_m.x / 2.0, self.size_m.y / 2.0);
        [(-hw, hh), (hw, hh), (hw, -hh), (-hw, -hh)]
            .map(|(x, y)| pose.transform_point3(DVec3::new(x, y, 0.0)))
    }
}

/// The two camera quads of eq. 2: eye e's quad posed from `shown[e]`, the
/// angles at which the frame now shown for that eye was captured
/// (docs/design.md §5), sized by the focal relation and visible to that eye
/// only; head-locked, or world-locked with the head and neck at rest.
pub fn camera_quads(
    rig: &StereoRig,
    shown: &Stereo<EyeAngles>,
    textures: &Stereo<TextureId>,
    space: Space,
) -> Stereo<QuadLayer> {
    let rest = Stereo::new(NeckAngles::default(), NeckAngles::default());
    let placed = QuadPlacement::new(*rig, space).place_both(shown, &rest, DQuat::IDENTITY);
    camera_layers(rig, &placed, textures, space)
}

/// The camera quads as placed by the one rule ([`QuadPlacement`]), as
/// layers of `space`, each showing its eye's camera texture (a mono
/// robot's one camera, before both eyes).
pub fn camera_layers(
    rig: &StereoRig,
    placed: &Stereo<PlacedQuad>,
    textures: &Stereo<TextureId>,
    space: Space,
) -> Stereo<QuadLayer> {
    placed.map(|eye, q| QuadLayer {
        name: format!("camera-{}", eye.name()),
        space,
        headset_from_layer: q.space_from_quad,
        size_m: q.size_m,
        eye_visibility: EyeVisibility::only(eye),
        texture: textures[rig.shows(eye)],
    })
}

/// A 4×4 row-major matrix of an affine pose, as layers.json writes it.
pub fn rows_of(pose: &DAffine3) -> [[f64; 4]; 4] {
    let m: DMat3 = pose.matrix3;
    let t = pose.translation;
    let r = |i: usize| m.row(i);
    [
        [r(0).x, r(0).y, r(0).z, t.x],
        [r(1).x, r(1).y, r(1).z, t.y],
        [r(2).x, r(2).y, r(2).z, t.z],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use gazexr_core::{CameraIntrinsics, JointAngles, StereoRig};

    /// The iCub3 headset (1440x1600 px per eye, ±50° by ±55°, ipd 64 mm).
    fn icub3_headset() -> HeadsetOptics {
        HeadsetOptics {
            width_px: 1440,
            height_px: 1600,
            fov: Fov::from_deg(-50.0, 50.0, 55.0, -55.0),
            ipd_m: 0.064,
        }
    }

    /// Independent pinhole math for a symmetric-or-not OpenXR view at
    /// `origin` looking down −z: tangent of each angle, linearly to pixels.
    fn pixel_by_tangents(view: &View, p: DVec3) -> DVec2 {
        let q = p - view.origin();
        let (tx, ty) = (q.x / -q.z, q.y / -q.z);
        let (l, r) = (view.fov.left_rad.tan(), view.fov.right_rad.tan());
        let (u, d) = (view.fov.up_rad.tan(), view.fov.down_rad.tan());
        DVec2::new(
            (tx - l) / (r - l) * view.width_px as f64,
            (u - ty) / (u - d) * view.height_px as f64,
        )
    }

    #[test]
    fn quad_corner_projects_where_tangent_math_says() {
        // The iCub3 rig with an off-centre left principal point, and a
        // headset with an asymmetric field of view.
        let mut left = CameraIntrinsics::centred(1024, 768, 726.4, 728.7);
        left.cx_px = 600.0;
        left.cy_px = 300.0;
        let rig = StereoRig {
            depth_m: -0.8,
            inter_camera_distance_m: 0.068,
            cameras: Stereo::new(left, CameraIntrinsics::centred(1024, 768, 746.5, 751.3)),
            offsets: Stereo::default(),
            mono: None,
        };
        let headset = HeadsetOptics {
            fov: Fov::from_deg(-45.0, 50.0, 50.0, -55.0),
            ..icub3_headset()
        };
        let views = headset_views(&headset);
        let shown = Stereo::new(
            JointAngles::new(7.0, -12.0, 4.0).to_eye_angles(),
            JointAngles::new(-3.0, 5.0, 2.0).to_eye_angles(),
        );
        let ids = Stereo::new(TextureId(0), TextureId(1));
        let quads = camera_quads(&rig, &shown, &ids, Space::View);
        for eye in Eye::BOTH {
            let quad = &quads[eye];
            let view = &views[eye];
            // Top-left corner straight from eq. 2: the image frame's
            // origin is the principal point, so the corner at pixel (0, 0)
            // sits at pixel_to_hit((0,0)).
            let cam = rig.cameras[eye];
            let hit = cam.pixel_to_hit(DVec2::ZERO, rig.depth_m);
            let corner_eq2 = rig.quad_point_in_headset(eye, &shown[eye], hit);
            let corner_layer = quad.corners_in_headset(&DAffine3::IDENTITY)[0];
            assert!((corner_eq2 - corner_layer).length() < 1e-12, "{eye:?}");
            let expected = pixel_by_tangents(view, corner_eq2);
            let got = view.project_point(corner_layer).unwrap();
            assert!(
                (expected - got).length() < 1e-9,
                "{eye:?}: {expected} vs {got}"
            );
        }
    }

    #[test]
    fn pixel_direction_inverts_projection() {
        let views = headset_views(&icub3_headset());
        let view = &views[Eye::Right];
        let px = DVec2::new(100.25, 1400.5);
        let p = view.origin() + 0.7 * view.pixel_direction(px);
        assert!((view.project_point(p).unwrap() - px).length() < 1e-9);
    }

    #[test]
    fn depth_is_reversed() {
        let proj = Fov::from_deg(-50.0, 50.0, 55.0, -55.0).projection();
        let near = proj * DVec4::new(0.0, 0.0, -NEAR_PLANE_M, 1.0);
        let far = proj * DVec4::new(0.0, 0.0, -100.0, 1.0);
        assert!((near.z / near.w - 1.0).abs() < 1e-12);
        assert!(far.z / far.w > 0.0 && far.z / far.w < 1e-3);
    }

    #[test]
    fn visibility() {
        assert!(EyeVisibility::Both.includes(Eye::Left));
        assert!(!EyeVisibility::Left.includes(Eye::Right));
        assert!(EyeVisibility::only(Eye::Right).includes(Eye::Right));
    }

    #[test]
    fn rows_are_row_major() {
        let pose =
            DAffine3::from_mat3_translation(DMat3::from_rotation_y(0.3), DVec3::new(1.0, 2.0, 3.0));
        let rows = rows_of(&pose);
        assert_eq!(rows[0][3], 1.0);
        assert_eq!(rows[2][3], 3.0);
        assert!((rows[0][2] - 0.3f64.sin()).abs() < 1e-15);
    }
}
