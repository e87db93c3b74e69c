//! Quad poses and sizes on the real GPU pipeline: each camera quad covers
//! exactly the outline that eq. 2 and independent pinhole math predict
//! (within 1 px), each camera shows only in its own eye's view, and
//! outside the quads is background.

use crate::support::*;
use glam::{DAffine3, DVec2};

use gazexr::config::Config;
use gazexr_core::{Eye, JointAngles, Stereo};
use gazexr_render::compositor::{
    camera_quads, headset_views, Compositor, Frame, Layout, OffscreenTarget, Space,
    DEFAULT_BACKGROUND,
};

const LEFT_COLOR: [u8; 3] = [255, 0, 0];
const RIGHT_COLOR: [u8; 3] = [0, 255, 0];

fn configs() -> Vec<(&'static str, Config)> {
    let base = small_config();
    let mut off_centre = base.clone();
    off_centre.cameras.left.cx_px = Some(90.0);
    off_centre.cameras.left.cy_px = Some(70.0);
    off_centre.cameras.right.cx_px = Some(170.0);
    off_centre.cameras.right.cy_px = Some(125.0);
    let mut other = base.clone();
    other.display.quad_depth_m = -1.5;
    other.display.inter_camera_distance_m = 0.09;
    other.headset.width_px = 301; // rows need read-back padding
    other.headset.height_px = 333;
    other.headset.ipd_m = 0.07;
    other.headset.fov_deg.left = -40.0;
    other.headset.fov_deg.right = 55.0;
    other.headset.fov_deg.up = 50.0;
    other.headset.fov_deg.down = -45.0;
    other.cameras.right.fx_px = 150.0;
    vec![
        ("iCub3 small", base),
        ("off-centre principal point", off_centre),
        ("depth 1.5 m, asymmetric FOV", other),
    ]
}

/// Signed distance (pixels) of `p` inside the convex polygon `poly`.
fn inside_distance(poly: &[DVec2; 4], p: DVec2) -> f64 {
    let area: f64 = (0..4).map(|i| poly[i].perp_dot(poly[(i + 1) % 4])).sum();
    let sign = area.signum();
    (0..4)
        .map(|i| {
            let (a, b) = (poly[i], poly[(i + 1) % 4]);
            sign * (b - a).perp_dot(p - a) / (b - a).length()
        })
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn camera_quads_land_where_eq2_predicts() {
    let Some(gpu) = gpu_or_skip("camera_quads_land_where_eq2_predicts") else {
        return;
    };
    let background = [
        DEFAULT_BACKGROUND.r,
        DEFAULT_BACKGROUND.g,
        DEFAULT_BACKGROUND.b,
    ]
    .map(srgb_byte);
    let joint_sets = [
        JointAngles::new(0.0, 0.0, 0.0),
        JointAngles::new(12.0, -18.0, 6.0),
        JointAngles::new(-15.0, 20.0, 2.0),
        JointAngles::new(18.0, 10.0, 10.0),
    ];
    for (name, config) in configs() {
        let rig = config.rig();
        let views = headset_views(&config.headset.optics());
        let mut compositor = Compositor::new(&gpu);
        let textures = Stereo::from_fn(|eye| {
            let cam = rig.cameras[eye];
            let color = if eye == Eye::Left {
                LEFT_COLOR
            } else {
                RIGHT_COLOR
            };
            let id = compositor
                .create_texture(cam.width_px, cam.height_px, "solid")
                .unwrap();
            let pixels: Vec<u8> = (0..cam.width_px * cam.height_px)
                .flat_map(|_| [color[0], color[1], color[2], 255])
                .collect();
            compositor.update_texture(id, &pixels).unwrap();
            id
        });
        let mut target = OffscreenTarget::new(
            &gpu,
            config.headset.width_px,
            config.headset.height_px,
            Layout::PerEye,
        );
        for joints in &joint_sets {
            let angles = joints.to_eye_angles();
            let shown = Stereo::new(angles, angles);
            let quads = camera_quads(&rig, &shown, &textures, Space::View);
            let layers = [quads.left, quads.right];
            let frame = Frame {
                views: &views,
                layers: &layers,
                headset_from_local: DAffine3::IDENTITY,
            };
            compositor.render(&mut target, &frame).unwrap();
            for eye in Eye::BOTH {
                let img = target.read_eye(eye).unwrap();
                let view = &views[eye];
                let cam = rig.cameras[eye];
                let (w, h) = (cam.width_px as f64, cam.height_px as f64);
                // Eq. 2 from the core: the image corners on the quad, in h.
                let poly = [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)].map(|(u, v)| {
                    let hit = cam.pixel_to_hit(DVec2::new(u, v), rig.depth_m);
                    view_pixel(view, rig.quad_point_in_headset(eye, &angles, hit))
                });
                let (own, other) = match eye {
                    Eye::Left => (LEFT_COLOR, RIGHT_COLOR),
                    Eye::Right => (RIGHT_COLOR, LEFT_COLOR),
                };
                let (mut covered, mut wrong) = (0usize, Vec::new());
                for (x, y, p) in img.enumerate_pixels() {
                    let c = [p[0], p[1], p[2]];
                    assert!(!close(c, other, 40), "{name} {joints:?}: the other camera shows in the {eye:?} view at ({x},{y})");
                    let d = inside_distance(&poly, DVec2::new(x as f64 + 0.5, y as f64 + 0.5));
                    if d > 1.0 {
                        covered += 1;
                        if !close(c, own, 3) {
                            wrong.push((x, y, c, "quad"));
                        }
                    } else if d < -1.0 && !close(c, background, 3) {
                        wrong.push((x, y, c, "background"));
                    }
                }
                assert!(
                    covered > 2000,
                    "{name} {joints:?} {eye:?}: quad barely visible ({covered} px)"
                );
                if !wrong.is_empty() {
                    let path = output_dir().join(format!("quads-{eye:?}-actual.png"));
                    img.save(&path).unwrap();
                    panic!(
                        "{name} {joints:?} {eye:?}: {} pixels more than 1 px from the predicted outline {poly:?} \
                         have the wrong colour, first {:?}; image in {}",
                        wrong.len(),
                        &wrong[..wrong.len().min(5)],
                        path.display()
                    );
                }
            }
        }
    }
}

#[test]
fn side_by_side_layout_matches_per_eye() {
    let Some(gpu) = gpu_or_skip("side_by_side_layout_matches_per_eye") else {
        return;
    };
    let config = small_config();
    let rig = config.rig();
    let views = headset_views(&config.headset.optics());
    let mut compositor = Compositor::new(&gpu);
    let textures = Stereo::from_fn(|eye| {
        let cam = rig.cameras[eye];
        let id = compositor
            .create_texture(cam.width_px, cam.height_px, "pattern")
            .unwrap();
        let img = gazexr_render::sim_cameras::coordinate_pattern(cam.width_px, cam.height_px);
        compositor.update_texture(id, img.as_raw()).unwrap();
        id
    });
    let angles = JointAngles::new(5.0, 8.0, 4.0).to_eye_angles();
    let quads = camera_quads(&rig, &Stereo::new(angles, angles), &textures, Space::View);
    let layers = [quads.left, quads.right];
    let frame = Frame {
        views: &views,
        layers: &layers,
        headset_from_local: DAffine3::IDENTITY,
    };
    let (w, h) = (config.headset.width_px, config.headset.height_px);
    let mut per_eye = OffscreenTarget::new(&gpu, w, h, Layout::PerEye);
    let mut sbs = OffscreenTarget::new(&gpu, w, h, Layout::SideBySide);
    compositor.render(&mut per_eye, &frame).unwrap();
    compositor.render(&mut sbs, &frame).unwrap();
    let a = per_eye.read_side_by_side().unwrap();
    let b = sbs.read_side_by_side().unwrap();
    assert_eq!(a.dimensions(), (2 * w, h));
    // Rasterisers may round an edge pixel differently at another viewport
    // offset; a layout bug (wrong half, wrong offset) changes thousands.
    let differing = a
        .pixels()
        .zip(b.pixels())
        .filter(|(p, q)| (0..3).any(|k| p[k].abs_diff(q[k]) > 8))
        .count();
    assert!(
        differing <= 20,
        "side-by-side differs from per-eye in {differing} pixels"
    );
    let right = sbs.read_eye(Eye::Right).unwrap();
    assert_eq!(right.dimensions(), (w, h));
    let (l_sbs, r_per) = (
        sbs.read_eye(Eye::Left).unwrap(),
        per_eye.read_eye(Eye::Right).unwrap(),
    );
    assert_ne!(
        l_sbs, r_per,
        "the two eyes of the side-by-side target are the same image"
    );
}
