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

/// DESIGN §8 on the GPU: with `local` quads a far marker is drawn where it
/// is in the room whatever the neck and the head do (the view turns with
/// the head, the quad stays where its camera pointed); with `view` quads a
/// head turn the neck has not followed drags the marker with the head.
#[test]
fn far_marker_stays_in_the_room_while_neck_and_head_turn() {
    use gazexr::config::Space;
    use gazexr::frontends::snapshot::Posed;
    use gazexr_core::{HeadAngles, NeckAngles};
    let Some(gpu) = gpu_or_skip("far_marker_stays_in_the_room_while_neck_and_head_turn") else {
        return;
    };
    let mut config = small_config();
    config.headset.ipd_m = config.display.inter_camera_distance_m;
    let o = marker("O");
    let neck = |pitch_deg, yaw_deg| NeckAngles {
        pitch_deg,
        roll_deg: 0.0,
        yaw_deg,
    };
    let head = |yaw_deg, pitch_deg| HeadAngles {
        yaw_deg,
        pitch_deg,
        roll_deg: 0.0,
    };
    let poses = [
        (neck(0.0, 0.0), head(0.0, 0.0)),
        (neck(0.0, 12.0), head(12.0, 0.0)),
        (neck(0.0, 0.0), head(10.0, 0.0)),
        (neck(8.0, -10.0), head(0.0, 0.0)),
        (neck(6.0, 5.0), head(-8.0, 5.0)),
    ];
    for space in [Space::Local, Space::View] {
        config.display.space = Some(space);
        let mut v = viewer(&gpu, &config);
        let views = *v.views();
        for (neck, head) in poses {
            v.render_posed(&Posed {
                joints: JointAngles::default(),
                neck,
                head,
                eyelid_closed: 0.0,
            })
            .unwrap();
            for eye in Eye::BOTH {
                let view = &views[eye];
                // Where the room has O, seen from the turned head.
                let in_head = head.rotation().inverse() * o.direction();
                let want = view_pixel(view, view.headset_from_view.translation + 10.0 * in_head);
                let seen = find(&v.read_eye(eye).unwrap(), &o)
                    .unwrap_or_else(|| panic!("{space:?} {neck:?} {head:?}: O visible"));
                let off_px = (seen - want).length();
                eprintln!("{space:?} neck {neck:?} head {head:?} {eye:?}: O {off_px:.3} px from the room's");
                // Head-locked quads are right only where the neck follows the head.
                let followed = (neck.yaw_deg - head.yaw_deg).abs() < 1e-9
                    && (neck.pitch_deg - head.pitch_deg).abs() < 1e-9;
                if space == Space::Local || followed {
                    assert!(
                        off_px <= 1.0,
                        "{space:?} {neck:?} {head:?} {eye:?}: {off_px} px"
                    );
                } else {
                    assert!(
                        off_px > 10.0,
                        "{space:?} {neck:?} {head:?} {eye:?}: {off_px} px"
                    );
                }
            }
        }
    }
}
