//! Placing the two quads and intersecting gaze with them (docs/design.md §2, eqs. 2-3).
//!
//! Frames: the headset frame h (x right, y up, z back, OpenXR VIEW space) and
//! each eye's image frame e (origin at the principal point on the quad, x
//! right, y up, z back toward the viewer). Pixel coordinates are continuous:
//! the image spans `[0, W] × [0, H]`, pixel `i` has its centre at `i + 0.5`,
//! rows grow downward.

use glam::{DAffine3, DMat3, DQuat, DVec2, DVec3};

use super::joints::EyeAngles;
use super::stereo::{Eye, Stereo};

/// Smallest `|d_e.z|` that still counts as hitting the quad's plane.
pub const PARALLEL_EPSILON: f64 = 1e-9;

/// A camera's pinhole model: size, focal lengths and principal point, in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraIntrinsics {
    pub width_px: u32,
    pub height_px: u32,
    pub fx_px: f64,
    pub fy_px: f64,
    pub cx_px: f64,
    pub cy_px: f64,
}

/// A gaze ray: origin in metres, direction of any non-zero length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    pub origin: DVec3,
    pub direction: DVec3,
}

/// `R^x(tilt) · R^y(axial)`: the orientation of an eye (its camera and its
/// quad) for the given angles.
pub fn eye_rotation(tilt_rad: f64, axial_rad: f64) -> DMat3 {
    DMat3::from_rotation_x(tilt_rad) * DMat3::from_rotation_y(axial_rad)
}

impl CameraIntrinsics {
    /// A camera with its principal point at the image centre.
    pub fn centred(width_px: u32, height_px: u32, fx_px: f64, fy_px: f64) -> Self {
        Self {
            width_px,
            height_px,
            fx_px,
            fy_px,
            cx_px: width_px as f64 / 2.0,
            cy_px: height_px as f64 / 2.0,
        }
    }

    /// The focal relation per axis: `w = W·|pz|/fx`, `h = H·|pz|/fy`.
    pub fn quad_size_m(&self, depth_m: f64) -> DVec2 {
        let z = depth_m.abs();
        DVec2::new(
            self.width_px as f64 * z / self.fx_px,
            self.height_px as f64 * z / self.fy_px,
        )
    }

    /// Where the quad's centre lies in the image frame, so that the
    /// principal point is the frame's origin.
    pub fn quad_centre_in_eye(&self, depth_m: f64) -> DVec3 {
        let z = depth_m.abs();
        DVec3::new(
            (self.width_px as f64 / 2.0 - self.cx_px) * z / self.fx_px,
            (self.cy_px - self.height_px as f64 / 2.0) * z / self.fy_px,
            0.0,
        )
    }

    /// A point on the quad (image frame, metres) as a camera pixel:
    /// `u = cx + x·fx/|pz|`, `v = cy − y·fy/|pz|`.
    pub fn hit_to_pixel(&self, hit_m: DVec2, depth_m: f64) -> DVec2 {
        let z = depth_m.abs();
        DVec2::new(
            self.cx_px + hit_m.x * self.fx_px / z,
            self.cy_px - hit_m.y * self.fy_px / z,
        )
    }

    /// The inverse of [`Self::hit_to_pixel`].
    pub fn pixel_to_hit(&self, pixel: DVec2, depth_m: f64) -> DVec2 {
        let z = depth_m.abs();
        DVec2::new(
            (pixel.x - self.cx_px) * z / self.fx_px,
            (self.cy_px - pixel.y) * z / self.fy_px,
        )
    }

    /// Pinhole projection of a direction in the camera frame (x right, y up,
    /// looking along −z). `None` for directions not in front of the camera.
    pub fn project(&self, direction_in_camera: DVec3) -> Option<DVec2> {
        let forward = -direction_in_camera.z;
        if !direction_in_camera.is_finite() || forward <= PARALLEL_EPSILON {
            return None;
        }
        Some(DVec2::new(
            self.cx_px + self.fx_px * direction_in_camera.x / forward,
            self.cy_px - self.fy_px * direction_in_camera.y / forward,
        ))
    }

    /// The direction (camera frame, `z = −1`) that projects to `pixel`.
    pub fn unproject(&self, pixel: DVec2) -> DVec3 {
        DVec3::new(
            (pixel.x - self.cx_px) / self.fx_px,
            (self.cy_px - pixel.y) / self.fy_px,
            -1.0,
        )
    }
}

impl Ray {
    pub fn new(origin: DVec3, direction: DVec3) -> Self {
        Self { origin, direction }
    }

    /// A usable sample: finite everywhere and a direction of non-zero length.
    pub fn is_valid(&self) -> bool {
        self.origin.is_finite()
            && self.direction.is_finite()
            && self.direction.length_squared() > 0.0
    }
}

/// Eq. 3 against the quad whose image frame is `headset_from_eye`: the hit
/// point in that frame, or `None` when the ray is parallel to the quad,
/// points away from it, or anything is not finite.
pub fn intersect(headset_from_eye: &DAffine3, ray: &Ray) -> Option<DVec2> {
    let rotation_t = headset_from_eye.matrix3.transpose();
    let origin_e = rotation_t * (ray.origin - headset_from_eye.translation);
    let direction_e = rotation_t * ray.direction;
    if !origin_e.is_finite() || !direction_e.is_finite() {
        return None;
    }
    if direction_e.z.abs() < PARALLEL_EPSILON {
        return None;
    }
    let gamma = -origin_e.z / direction_e.z;
    if !gamma.is_finite() || gamma <= 0.0 {
        return None;
    }
    let p = origin_e + gamma * direction_e;
    p.is_finite().then(|| DVec2::new(p.x, p.y))
}

/// An operator's correction of one eye's image so that both fuse (the
/// OpenXR headset device's image angle offsets and image rotation): where
/// the quad is turned in the operator's head frame, and how the image is
/// rolled on it. Display only: the camera and its pixels are untouched.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImageOffset {
    /// About the head's y axis, + = anticlockwise seen from above (left).
    pub azimuth_rad: f64,
    /// About the turned x axis, + = up.
    pub elevation_rad: f64,
    /// About the quad's normal, + = anticlockwise as the operator sees it.
    pub roll_rad: f64,
}

impl ImageOffset {
    /// `R^y(azimuth)·R^x(elevation)`: the turn in the head frame, before the eye's own.
    pub fn turn(&self) -> DMat3 {
        DMat3::from_rotation_y(self.azimuth_rad) * DMat3::from_rotation_x(self.elevation_rad)
    }

    /// `R^z(roll)`: the image's roll in its own frame, after the eye's rotation.
    pub fn roll(&self) -> DMat3 {
        DMat3::from_rotation_z(self.roll_rad)
    }

    pub fn is_finite(&self) -> bool {
        self.azimuth_rad.is_finite() && self.elevation_rad.is_finite() && self.roll_rad.is_finite()
    }
}

/// The two fictitious cameras and their quads: depth, baseline, the two
/// pinhole models and the operator's per-eye image offsets.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StereoRig {
    /// `pz`, negative: the quads lie in front of the viewer.
    pub depth_m: f64,
    /// `px`, the robot's inter-camera distance.
    pub inter_camera_distance_m: f64,
    pub cameras: Stereo<CameraIntrinsics>,
    /// Zero for the paper's eq. 2; see [`StereoRig::headset_from_eye_on`].
    pub offsets: Stereo<ImageOffset>,
    /// A robot with one (working) camera: its image shown to both eyes,
    /// each quad posed from that camera before its own eye ([`StereoRig::shows`]).
    pub mono: Option<Eye>,
}

impl StereoRig {
    /// The camera whose image eye `eye`'s quad shows: its own, or the one
    /// camera of a mono robot.
    pub fn shows(&self, eye: Eye) -> Eye {
        self.mono.unwrap_or(eye)
    }

    /// `p_e = [∓px/2, 0, 0]`.
    pub fn eye_position(&self, eye: Eye) -> DVec3 {
        DVec3::new(
            eye.side_sign() * self.inter_camera_distance_m / 2.0,
            0.0,
            0.0,
        )
    }

    /// Eq. 2: `H_e = [R_e | p_e + R_e·[0,0,pz]]`, the pose of eye e's image frame.
    pub fn headset_from_eye(&self, eye: Eye, angles: &EyeAngles) -> DAffine3 {
        self.headset_from_eye_on(eye, DQuat::IDENTITY, angles)
    }

    /// Eq. 2 for a camera on a neck (DESIGN §8): `R_e` turned by
    /// `head_from_neck`, the neck's frame seen from the operator's head
    /// (`hRb·bRn`; the identity for head-locked quads), the quad at `pz`
    /// along the turned axis from the operator's own eye position `p_e`.
    /// The eye's image offset turns all of it in the head frame and rolls
    /// the image about its principal point:
    /// `R = R_off · hRn · R^x(φt)·R^y(φa) · R^z(roll)`. Hits come back in
    /// the rolled image frame, so they stay camera coordinates.
    pub fn headset_from_eye_on(
        &self,
        eye: Eye,
        head_from_neck: DQuat,
        angles: &EyeAngles,
    ) -> DAffine3 {
        let offset = self.offsets[eye];
        let rotation = offset.turn()
            * DMat3::from_quat(head_from_neck)
            * eye_rotation(angles.tilt_rad, angles.axial(self.shows(eye)))
            * offset.roll();
        let translation = self.eye_position(eye) + rotation * DVec3::new(0.0, 0.0, self.depth_m);
        DAffine3::from_mat3_translation(rotation, translation)
    }

    /// The pose of the quad's centre, as an OpenXR quad layer is posed.
    pub fn headset_from_quad(&self, eye: Eye, angles: &EyeAngles) -> DAffine3 {
        self.headset_from_quad_on(eye, DQuat::IDENTITY, angles)
    }

    /// [`Self::headset_from_quad`] for a camera on a neck seen from the head
    /// at `head_from_neck` ([`Self::headset_from_eye_on`]).
    pub fn headset_from_quad_on(
        &self,
        eye: Eye,
        head_from_neck: DQuat,
        angles: &EyeAngles,
    ) -> DAffine3 {
        let headset_from_eye = self.headset_from_eye_on(eye, head_from_neck, angles);
        let centre = self.cameras[self.shows(eye)].quad_centre_in_eye(self.depth_m);
        headset_from_eye * DAffine3::from_translation(centre)
    }

    pub fn quad_size_m(&self, eye: Eye) -> DVec2 {
        self.cameras[self.shows(eye)].quad_size_m(self.depth_m)
    }

    /// Eq. 3 for eye e's quad posed from `angles`.
    pub fn hit(&self, eye: Eye, angles: &EyeAngles, ray: &Ray) -> Option<DVec2> {
        self.hit_on(eye, DQuat::IDENTITY, angles, ray)
    }

    /// Eq. 3 for the quad of a camera on a neck ([`Self::headset_from_eye_on`]).
    pub fn hit_on(
        &self,
        eye: Eye,
        head_from_neck: DQuat,
        angles: &EyeAngles,
        ray: &Ray,
    ) -> Option<DVec2> {
        intersect(&self.headset_from_eye_on(eye, head_from_neck, angles), ray)
    }

    pub fn hit_to_pixel(&self, eye: Eye, hit_m: DVec2) -> DVec2 {
        self.cameras[self.shows(eye)].hit_to_pixel(hit_m, self.depth_m)
    }

    /// Where on eye e's quad (image frame, metres) a direction seen by the
    /// camera is drawn: the camera frame is that of `content` angles (when
    /// the frame was captured), the quad may be posed from others. `None`
    /// when the direction is behind the camera.
    pub fn shown_on_quad(
        &self,
        eye: Eye,
        content: &EyeAngles,
        direction_in_robot: DVec3,
    ) -> Option<DVec2> {
        self.shown_on_quad_on(eye, DQuat::IDENTITY, content, direction_in_robot)
    }

    /// [`Self::shown_on_quad`] for a camera on a neck: `base_from_neck`
    /// is the neck at capture, `direction_in_robot` in the robot's base.
    pub fn shown_on_quad_on(
        &self,
        eye: Eye,
        base_from_neck: DQuat,
        content: &EyeAngles,
        direction_in_robot: DVec3,
    ) -> Option<DVec2> {
        let camera = self.shows(eye);
        let robot_from_camera = DMat3::from_quat(base_from_neck)
            * eye_rotation(content.tilt_rad, content.axial(camera));
        let pixel =
            self.cameras[camera].project(robot_from_camera.transpose() * direction_in_robot)?;
        Some(self.cameras[camera].pixel_to_hit(pixel, self.depth_m))
    }

    /// The headset-frame point of a point on eye e's quad (image frame).
    pub fn quad_point_in_headset(&self, eye: Eye, pose: &EyeAngles, hit_m: DVec2) -> DVec3 {
        self.quad_point_in_headset_on(eye, DQuat::IDENTITY, pose, hit_m)
    }

    /// [`Self::quad_point_in_headset`] for a quad posed on a neck.
    pub fn quad_point_in_headset_on(
        &self,
        eye: Eye,
        head_from_neck: DQuat,
        pose: &EyeAngles,
        hit_m: DVec2,
    ) -> DVec3 {
        self.headset_from_eye_on(eye, head_from_neck, pose)
            .transform_point3(DVec3::new(hit_m.x, hit_m.y, 0.0))
    }
}
