//! The simulated world through the cameras and the compositor, on the
//! real GPU pipeline: no mirrored or upside-down image, and world-lock (a
//! far marker stays at the same eye-view pixel however the eyes turn, when
//! each quad is posed from its frame's capture angles, and moves when
//! posed from other angles).

use crate::support::*;
use glam::DVec2;

use gazexr::config::Config;
use gazexr::frontends::snapshot::SimViewer;
use gazexr_core::{Eye, JointAngles, Stereo};
use gazexr_render::compositor::Layout;
use gazexr_render::sim_cameras::{WorldMarker, MARKERS};

fn marker(label: &str) -> WorldMarker {
    *MARKERS.iter().find(|m| m.label == label).unwrap()
}

/// Marker pixels: colour within 40 per channel (the disk, not its blended rim).
fn find(img: &image::RgbaImage, m: &WorldMarker) -> Option<DVec2> {
    centroid_of(img, m.color, 40)
        .filter(|&(_, n)| n >= 12)
        .map(|(c, _)| c)
}

fn viewer(gpu: &gazexr_render::gpu::Gpu, config: &Config) -> SimViewer {
    SimViewer::with_gpu(gpu, config, Layout::PerEye, 2048).unwrap()
}

#[test]
fn left_up_stays_left_up() {
    let Some(gpu) = gpu_or_skip("left_up_stays_left_up") else {
        return;
    };
    let config = small_config();
    let mut v = viewer(&gpu, &config);
    let joints = JointAngles::new(3.0, -4.0, 2.0);
    v.render_still(&joints).unwrap();
    let (a, b, c) = (marker("A"), marker("B"), marker("C")); // left-up, right, below
    for eye in Eye::BOTH {
        let cam = v.read_camera(eye).unwrap();
        let view = v.read_eye(eye).unwrap();
        let [ca, cb, cc] = [a, b, c]
            .map(|m| find(&cam, &m).unwrap_or_else(|| panic!("{} not in camera {eye:?}", m.label)));
        let [va, vb, vc] = [a, b, c]
            .map(|m| find(&view, &m).unwrap_or_else(|| panic!("{} not in view {eye:?}", m.label)));
        // A (left, up) is left of and above B (right) and C (below), in
        // the camera image and in the eye view alike.
        for (what, pa, pb, pc) in [("camera", ca, cb, cc), ("eye view", va, vb, vc)] {
            assert!(pa.x < pb.x, "{eye:?} {what}: A {pa} not left of B {pb}");
            assert!(pa.y < pc.y, "{eye:?} {what}: A {pa} not above C {pc}");
            assert!(pb.x > pc.x, "{eye:?} {what}: B {pb} not right of C {pc}");
        }
        // In the camera image A lies left-up of the image centre.
        assert!(
            ca.x < cam.width() as f64 / 2.0 && ca.y < cam.height() as f64 / 2.0,
            "{eye:?}: A at {ca}"
        );
    }
}

#[test]
fn far_marker_stays_put_when_posed_from_capture_angles() {
    let Some(gpu) = gpu_or_skip("far_marker_stays_put_when_posed_from_capture_angles") else {
        return;
    };
    let mut config = small_config();
    // Operator eyes where the cameras are: a marker at infinity then lies
    // exactly along its direction from each view.
    config.headset.ipd_m = config.display.inter_camera_distance_m;
    let mut v = viewer(&gpu, &config);
    let views = *v.views();
    let (o, d) = (marker("O"), marker("D"));
    let capture_sets = [
        JointAngles::new(0.0, 0.0, 0.0),
        JointAngles::new(15.0, -20.0, 4.0),
        JointAngles::new(-14.0, 18.0, 8.0),
        JointAngles::new(10.0, 15.0, 0.0),
    ];
    for eye in Eye::BOTH {
        let view = &views[eye];
        let expected = view_pixel(
            view,
            view.headset_from_view.translation + 10.0 * o.direction(),
        );
        let expected_d = view_pixel(
            view,
            view.headset_from_view.translation + 10.0 * d.direction(),
        );
        for capture in &capture_sets {
            let angles = capture.to_eye_angles();
            let both = Stereo::new(angles, angles);
            v.capture(&both).unwrap();
            v.composite(&both, &[]).unwrap();
            let img = v.read_eye(eye).unwrap();
            for (m, want) in [(&o, expected), (&d, expected_d)] {
                let seen = find(&img, m).unwrap_or_else(|| panic!("marker {} visible", m.label));
                eprintln!(
                    "{eye:?} {capture:?}: {} {:.3} px from the world's direction",
                    m.label,
                    (seen - want).length()
                );
                assert!(
                    (seen - want).length() <= 1.0,
                    "{eye:?} captured and posed at {capture:?}: {} at {seen}, the world has it at {want}",
                    m.label
                );
            }
        }
        // Posed from angles other than the capture's: the marker swims.
        let capture = capture_sets[1].to_eye_angles();
        let wrong = capture_sets[0].to_eye_angles();
        v.capture(&Stereo::new(capture, capture)).unwrap();
        v.composite(&Stereo::new(wrong, wrong), &[]).unwrap();
        let seen = find(&v.read_eye(eye).unwrap(), &o).expect("marker O visible");
        eprintln!(
            "{eye:?} posed from wrong angles: O {:.3} px off",
            (seen - expected).length()
        );
        assert!(
            (seen - expected).length() > 10.0,
            "{eye:?}: posing from wrong angles left O at {seen}, near {expected}"
        );
    }
}
