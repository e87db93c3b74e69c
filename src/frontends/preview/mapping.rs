//! The desktop preview's pure input mapping: where each eye view sits in
//! the window, and which gaze rays a cursor pixel stands for.
//!
//! No window, no GPU, no clock: window pixels and views in, rays out.

use glam::{DVec2, DVec3};

use gazexr_core::{Eye, Ray, Stereo};
use gazexr_render::compositor::{View, ViewportPx};

/// How the window shows the two eye views.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum LayoutMode {
    /// Left view in the left half, right view in the right half.
    SideBySide,
    /// One eye's view over the whole window.
    Single(Eye),
}

impl LayoutMode {
    /// The `D` key: side by side → left → right → side by side.
    pub(crate) fn next(self) -> Self {
        match self {
            Self::SideBySide => Self::Single(Eye::Left),
            Self::Single(Eye::Left) => Self::Single(Eye::Right),
            Self::Single(Eye::Right) => Self::SideBySide,
        }
    }
}

/// The largest rectangle of aspect `view_w : view_h` centred in `region`.
fn fit(region: ViewportPx, view_w: u32, view_h: u32) -> ViewportPx {
    let (rw, rh) = (region.width as f64, region.height as f64);
    let aspect = view_w.max(1) as f64 / view_h.max(1) as f64;
    let (w, h) = if rw / rh > aspect {
        (rh * aspect, rh)
    } else {
        (rw, rw / aspect)
    };
    let (w, h) = ((w.floor() as u32).max(1), (h.floor() as u32).max(1));
    ViewportPx {
        x: region.x + (region.width.saturating_sub(w)) / 2,
        y: region.y + (region.height.saturating_sub(h)) / 2,
        width: w.min(region.width.max(1)),
        height: h.min(region.height.max(1)),
    }
}

/// Where each shown eye view is drawn in a `window_w × window_h` window,
/// letterboxed to the views' aspect `view_w : view_h`. Empty for a
/// window of zero size (minimised).
pub(crate) fn eye_viewports(
    window_w: u32,
    window_h: u32,
    mode: LayoutMode,
    view_w: u32,
    view_h: u32,
) -> Vec<(Eye, ViewportPx)> {
    if window_w < 2 || window_h == 0 {
        return Vec::new();
    }
    match mode {
        LayoutMode::SideBySide => {
            let half = window_w / 2;
            Eye::BOTH
                .iter()
                .map(|&eye| {
                    let x = if eye == Eye::Left { 0 } else { half };
                    let region = ViewportPx {
                        x,
                        y: 0,
                        width: half,
                        height: window_h,
                    };
                    (eye, fit(region, view_w, view_h))
                })
                .collect()
        }
        LayoutMode::Single(eye) => {
            let region = ViewportPx {
                x: 0,
                y: 0,
                width: window_w,
                height: window_h,
            };
            vec![(eye, fit(region, view_w, view_h))]
        }
    }
}

/// The eye view under a window pixel and the matching pixel of that view
/// (continuous, in the view's own `width_px × height_px`).
pub(crate) fn cursor_to_view_pixel(
    cursor_px: DVec2,
    viewports: &[(Eye, ViewportPx)],
    views: &Stereo<View>,
) -> Option<(Eye, DVec2)> {
    viewports.iter().find_map(|&(eye, vp)| {
        let local = cursor_px - DVec2::new(vp.x as f64, vp.y as f64);
        let size = DVec2::new(vp.width as f64, vp.height as f64);
        let inside = local.x >= 0.0 && local.y >= 0.0 && local.x < size.x && local.y < size.y;
        inside.then(|| {
            let view = &views[eye];
            (
                eye,
                local / size * DVec2::new(view.width_px as f64, view.height_px as f64),
            )
        })
    })
}

/// Both operator eyes fixating the point at depth `fixation_m` (in front,
/// the plane `z = −fixation_m` of the headset frame) on the line of sight
/// through pixel `view_px` of `eye`'s view.
pub(crate) fn gaze_rays(
    views: &Stereo<View>,
    eye: Eye,
    view_px: DVec2,
    fixation_m: f64,
) -> Option<Stereo<Ray>> {
    let view = &views[eye];
    let direction = view.pixel_direction(view_px);
    if fixation_m.is_nan() || fixation_m <= 0.0 || direction.z.is_nan() || direction.z >= 0.0 {
        return None;
    }
    let point = view.origin() + direction * (fixation_m / -direction.z);
    fixation_rays(views, point)
}

/// Each eye's ray from its view origin towards `point` (headset frame).
pub(crate) fn fixation_rays(views: &Stereo<View>, point: DVec3) -> Option<Stereo<Ray>> {
    let rays = Stereo::from_fn(|e| {
        let origin = views[e].origin();
        Ray::new(origin, (point - origin).normalize_or_zero())
    });
    (rays.left.is_valid() && rays.right.is_valid()).then_some(rays)
}

/// A cursor at window pixel `cursor_px` as the operator's gaze: `None`
/// when it is over no eye view.
pub(crate) fn gaze_from_cursor(
    cursor_px: DVec2,
    viewports: &[(Eye, ViewportPx)],
    views: &Stereo<View>,
    fixation_m: f64,
) -> Option<Stereo<Ray>> {
    let (eye, px) = cursor_to_view_pixel(cursor_px, viewports, views)?;
    gaze_rays(views, eye, px, fixation_m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use gazexr_render::compositor::headset_views;

    fn views(left: f64, right: f64, up: f64, down: f64) -> Stereo<View> {
        let mut config = Config::default();
        config.headset.width_px = 400;
        config.headset.height_px = 300;
        config.headset.fov_deg.left = left;
        config.headset.fov_deg.right = right;
        config.headset.fov_deg.up = up;
        config.headset.fov_deg.down = down;
        config.headset.ipd_m = 0.064;
        headset_views(&config.headset.optics())
    }

    #[test]
    fn side_by_side_halves_and_letterbox() {
        // 1000×300 window, 400×300 views: each half is 500×300, the view 400×300 centred.
        let vps = eye_viewports(1000, 300, LayoutMode::SideBySide, 400, 300);
        assert_eq!(vps.len(), 2);
        assert_eq!(vps[0].0, Eye::Left);
        assert_eq!(
            vps[0].1,
            ViewportPx {
                x: 50,
                y: 0,
                width: 400,
                height: 300
            }
        );
        assert_eq!(vps[1].1.x, 550);
        let single = eye_viewports(800, 900, LayoutMode::Single(Eye::Right), 400, 300);
        assert_eq!(
            single,
            vec![(
                Eye::Right,
                ViewportPx {
                    x: 0,
                    y: 150,
                    width: 800,
                    height: 600
                }
            )]
        );
        assert!(eye_viewports(0, 0, LayoutMode::SideBySide, 400, 300).is_empty());
    }

    #[test]
    fn centre_of_left_view_looks_straight_ahead() {
        let v = views(-45.0, 45.0, 45.0, -45.0);
        let vps = eye_viewports(800, 300, LayoutMode::SideBySide, 400, 300);
        let rays = gaze_from_cursor(DVec2::new(200.0, 150.0), &vps, &v, 0.8).unwrap();
        // Fixation point straight ahead of the left eye, at 0.8 m.
        let p = DVec3::new(-0.032, 0.0, -0.8);
        assert!((rays.left.origin - DVec3::new(-0.032, 0.0, 0.0)).length() < 1e-12);
        assert!((rays.left.direction - DVec3::new(0.0, 0.0, -1.0)).length() < 1e-12);
        let expected_right = (p - DVec3::new(0.032, 0.0, 0.0)).normalize();
        assert!((rays.right.direction - expected_right).length() < 1e-12);
    }

    #[test]
    fn pixel_gives_the_tangent_angles() {
        // Asymmetric FOV; window pixel (30, 60) of the right view in a
        // 2:1 window of 200×150 views (view pixels are the window's ×2).
        let v = views(-50.0, 40.0, 35.0, -55.0);
        let vps = eye_viewports(400, 150, LayoutMode::SideBySide, 400, 300);
        let cursor = DVec2::new(200.0 + 30.0, 60.0);
        let (eye, px) = cursor_to_view_pixel(cursor, &vps, &v).unwrap();
        assert_eq!(eye, Eye::Right);
        assert!((px - DVec2::new(60.0, 120.0)).length() < 1e-12);
        let rays = gaze_from_cursor(cursor, &vps, &v, 1.5).unwrap();
        // Independent: tangent of the horizontal angle grows linearly from
        // tan(left) at x = 0 to tan(right) at x = W; vertically from tan(up) down.
        let (l, r) = (50f64.to_radians().tan(), 40f64.to_radians().tan());
        let (u, d) = (35f64.to_radians().tan(), 55f64.to_radians().tan());
        let tx = -l + (60.0 / 400.0) * (r + l);
        let ty = u - (120.0 / 300.0) * (u + d);
        let dir = DVec3::new(tx, ty, -1.0).normalize();
        assert!((rays.right.direction - dir).length() < 1e-12);
        // Both eyes fixate the same point, at depth 1.5 m.
        let point = DVec3::new(0.032 + 1.5 * tx, 1.5 * ty, -1.5);
        let along = |ray: &Ray| {
            let s = (point - ray.origin).length();
            ray.origin + s * ray.direction
        };
        assert!((along(&rays.left) - point).length() < 1e-12);
        assert!((along(&rays.right) - point).length() < 1e-12);
        // With 35° up and 55° down, row 120 of 300 is below the line of
        // sight (tan 35° − 0.4·(tan 35° + tan 55°) < 0); column 60 is left.
        assert!(dir.x < 0.0 && dir.y < 0.0);
    }

    #[test]
    fn outside_views_and_bad_depth_give_nothing() {
        let v = views(-45.0, 45.0, 45.0, -45.0);
        let vps = eye_viewports(1000, 300, LayoutMode::SideBySide, 400, 300);
        // In the left letterbox bar.
        assert!(gaze_from_cursor(DVec2::new(20.0, 100.0), &vps, &v, 0.8).is_none());
        assert!(gaze_from_cursor(DVec2::new(-1.0, 100.0), &vps, &v, 0.8).is_none());
        assert!(gaze_from_cursor(DVec2::new(200.0, 100.0), &vps, &v, 0.0).is_none());
        assert!(gaze_from_cursor(DVec2::new(200.0, 100.0), &vps, &v, f64::NAN).is_none());
    }
}
