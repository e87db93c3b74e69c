//! Gaze to pixel on the real GPU pipeline: for random gaze rays, the eye
//! view pixel a ray passes through shows the camera pixel that the core's
//! eq. 3 hit and `hit_to_pixel` name, within one camera pixel. The camera
//! images encode their own pixel coordinates in colour.

use crate::support::*;
use glam::{DAffine3, DVec2};

use gazexr_core::{Eye, JointAngles, Ray, Stereo};
use gazexr_render::compositor::{
    camera_quads, headset_views, Compositor, Frame, Layout, OffscreenTarget, Space,
};
use gazexr_render::sim_cameras::coordinate_pattern;

/// The camera pixel coordinate a pattern colour encodes (see `coordinate_pattern`).
fn decode(c: [u8; 3]) -> DVec2 {
    DVec2::new(
        c[0] as f64 + 256.0 * (c[2] >> 4) as f64,
        c[1] as f64 + 256.0 * (c[2] & 15) as f64,
    )
}

#[test]
fn gaze_ray_pixel_shows_the_camera_pixel_hit_px_names() {
    let Some(gpu) = gpu_or_skip("gaze_ray_pixel_shows_the_camera_pixel_hit_px_names") else {
        return;
    };
    let mut config = small_config();
    config.cameras.left.cx_px = Some(120.0);
    config.cameras.right.cy_px = Some(100.0);
    let rig = config.rig();
    let views = headset_views(&config.headset.optics());
    let mut compositor = Compositor::new(&gpu);
    let textures = Stereo::from_fn(|eye| {
        let cam = rig.cameras[eye];
        let id = compositor
            .create_texture(cam.width_px, cam.height_px, "pattern")
            .unwrap();
        compositor
            .update_texture(id, coordinate_pattern(cam.width_px, cam.height_px).as_raw())
            .unwrap();
        id
    });
    let mut target = OffscreenTarget::new(
        &gpu,
        config.headset.width_px,
        config.headset.height_px,
        Layout::PerEye,
    );
    let mut rng = Lcg(0x5eed);
    let mut checked = 0;
    for joints in [
        JointAngles::new(0.0, 0.0, 0.0),
        JointAngles::new(10.0, -15.0, 5.0),
        JointAngles::new(-12.0, 18.0, 8.0),
    ] {
        let angles = joints.to_eye_angles();
        let quads = camera_quads(&rig, &Stereo::new(angles, angles), &textures, Space::View);
        let layers = [quads.left, quads.right];
        compositor
            .render(
                &mut target,
                &Frame {
                    views: &views,
                    layers: &layers,
                    headset_from_local: DAffine3::IDENTITY,
                },
            )
            .unwrap();
        for eye in Eye::BOTH {
            let img = target.read_eye(eye).unwrap();
            let view = &views[eye];
            let cam = rig.cameras[eye];
            let mut tries = 0;
            let mut hits = 0;
            while hits < 60 && tries < 2000 {
                tries += 1;
                // A random view pixel; the gaze ray from that eye through its centre.
                let (x, y) = (
                    (rng.next_f64() * view.width_px as f64) as u32,
                    (rng.next_f64() * view.height_px as f64) as u32,
                );
                let pixel = DVec2::new(x as f64 + 0.5, y as f64 + 0.5);
                let ray = Ray::new(view.headset_from_view.translation, view_ray(view, pixel));
                let Some(hit) = rig.hit(eye, &angles, &ray) else {
                    continue;
                };
                let px = rig.hit_to_pixel(eye, hit);
                // Stay a pixel clear of the image border (bilinear edge clamping).
                if px.x < 1.0
                    || px.y < 1.0
                    || px.x > cam.width_px as f64 - 1.0
                    || px.y > cam.height_px as f64 - 1.0
                {
                    continue;
                }
                hits += 1;
                // Bilinear sampling at px blends the texels whose centres
                // surround it, so the decoded coordinate is px - 0.5.
                let shown = decode(rgb(&img, x, y));
                let expected = px - DVec2::splat(0.5);
                assert!(
                    (shown - expected).abs().max_element() <= 1.0,
                    "{joints:?} {eye:?}: view pixel ({x},{y}) shows camera pixel {shown}, hit_px names {px}"
                );
            }
            assert!(
                hits >= 60,
                "{joints:?} {eye:?}: only {hits} rays hit the quad"
            );
            checked += hits;
        }
    }
    assert_eq!(checked, 360);
}
