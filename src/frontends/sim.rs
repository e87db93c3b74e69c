//! The closed loop in simulated time: the simulated operator, the
//! controller and the simulated head, a display that shows each camera
//! frame when it arrives, and world-lock measured on every display frame.
//!
//! Deterministic: no wall clock, no threads. Rendering pixels is left to an
//! observer of the display events (`sim --frames`), so the loop itself
//! needs no GPU.

use glam::{DAffine3, DQuat, DVec3};

use crate::config::{Config, PoseFrom, Space};
use crate::control::ControlLoop;
use crate::gaze::scenario::{target_direction, Scenario, SimulatedOperator};
use crate::gaze::GazeSource;
use crate::gaze::ShownFrame;
use crate::robot::sim::SimHead;
use crate::robot::{Robot, RobotError};
use crate::trace::TraceRecord;
use gazexr_core::{DeadZoneState, Eye, JointAngles, NeckAngles, QuadPlacement, Stereo};

/// World-lock error above which a display frame counts as swimming.
pub const WORLD_LOCK_THRESHOLD_DEG: f64 = 0.1;
/// A fixation has settled once the hit's distance beyond the dead-zone
/// circle has shrunk by this share of its value at release.
pub(crate) const SETTLED_SHARE: f64 = 0.95;

/// The far markers whose VR-space direction world-lock checks: a grid in
/// the robot head frame, every 10° of azimuth and elevation.
pub fn world_lock_markers() -> Vec<DVec3> {
    let mut markers = Vec::new();
    for el in (-30..=30).step_by(10) {
        for az in (-40..=40).step_by(10) {
            markers.push(target_direction(az as f64, el as f64));
        }
    }
    markers
}

/// Angles (degrees) between where each visible marker appears in the
/// operator's world and where it truly is (`wRb·u`, with `wRb` the
/// identity here), for one eye's shown frame, the head turned by
/// `world_from_head` from the reference (DESIGN §8: the head world-lock
/// error; with the head still, §5's world-lock error). The quad is placed
/// by `placement`, the rule the preview and the headset place theirs by.
pub fn world_lock_errors_deg(
    placement: &QuadPlacement,
    eye: Eye,
    shown: &ShownFrame,
    markers: &[DVec3],
    world_from_head: DQuat,
) -> Vec<f64> {
    let rig = &placement.rig;
    let content = shown.content.to_eye_angles();
    let base_from_neck = shown.neck_content.rotation();
    let placed = placement.place(
        eye,
        &shown.pose.to_eye_angles(),
        shown.neck_pose,
        world_from_head,
        DAffine3::from_quat(world_from_head),
    );
    let camera = rig.cameras[rig.shows(eye)];
    markers
        .iter()
        .filter_map(|&truth| {
            let on_quad = rig.shown_on_quad_on(eye, base_from_neck, &content, truth)?;
            let pixel = camera.hit_to_pixel(on_quad, rig.depth_m);
            let inside = (0.0..=camera.width_px as f64).contains(&pixel.x)
                && (0.0..=camera.height_px as f64).contains(&pixel.y);
            if !inside {
                return None;
            }
            let seen = placed.point_in_headset(rig, on_quad) - rig.eye_position(eye);
            Some((world_from_head * seen).angle_between(truth).to_degrees())
        })
        .collect()
}

/// One display frame's world-lock figures (both eyes, visible markers).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DisplaySample {
    pub t_s: f64,
    /// `None` before any frame is shown or when no marker is visible.
    pub max_error_deg: Option<f64>,
    pub(crate) sum_sq_error_deg2: f64,
    pub(crate) marker_count: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WorldLockStats {
    pub rms_deg: f64,
    pub max_deg: f64,
    /// Share of display frames whose worst marker is off by more than 0.1°.
    pub share_above_threshold: f64,
    pub frames: usize,
}

impl WorldLockStats {
    pub(crate) fn from_samples(samples: &[DisplaySample]) -> Self {
        let measured: Vec<_> = samples
            .iter()
            .filter(|s| s.max_error_deg.is_some())
            .collect();
        let markers: usize = measured.iter().map(|s| s.marker_count).sum();
        let sum_sq: f64 = measured.iter().map(|s| s.sum_sq_error_deg2).sum();
        let max_deg = measured
            .iter()
            .filter_map(|s| s.max_error_deg)
            .fold(0.0, f64::max);
        let above = measured
            .iter()
            .filter(|s| {
                s.max_error_deg
                    .is_some_and(|e| e > WORLD_LOCK_THRESHOLD_DEG)
            })
            .count();
        Self {
            rms_deg: if markers > 0 {
                (sum_sq / markers as f64).sqrt()
            } else {
                0.0
            },
            max_deg,
            share_above_threshold: if measured.is_empty() {
                0.0
            } else {
                above as f64 / measured.len() as f64
            },
            frames: measured.len(),
        }
    }
}

/// How the eyes did on one fixation of the scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct FixationSummary {
    pub index: usize,
    pub t_s: f64,
    pub azimuth_deg: f64,
    pub elevation_deg: f64,
    /// From the fixation's start to the first MOVE of either eye.
    pub release_after_s: Option<f64>,
    /// From the fixation's start until the hit's distance beyond the
    /// dead-zone circle (worse eye) has shrunk by 95 % of its value at
    /// release. (Eq. 4 approaches the circle from outside, never enters it.)
    pub settled_after_s: Option<f64>,
    /// Angle between each camera's optical axis and the target at the end.
    pub final_error_deg: Stereo<f64>,
}

/// A display frame, for observers that render or record it.
pub struct DisplayEvent<'a> {
    pub t_s: f64,
    pub shown: &'a Stereo<Option<ShownFrame>>,
    /// The head's true angles now.
    pub true_angles: JointAngles,
    /// The operator's head relative to the reference now.
    pub head_relative: DQuat,
}

#[derive(Debug, Clone)]
pub struct SimOutcome {
    pub records: Vec<TraceRecord>,
    pub display: Vec<DisplaySample>,
    pub world_lock: WorldLockStats,
    pub fixations: Vec<FixationSummary>,
    /// True joint angles at each control tick.
    pub true_angles: Vec<JointAngles>,
    /// True neck angles at each control tick.
    pub true_neck: Vec<NeckAngles>,
    /// For each camera frame shown, display frames from its arrival to the
    /// display frame that first showed it.
    pub(crate) added_latency_frames: Vec<f64>,
    /// Capture times the poser had to clamp to its history's ends.
    pub clamped_lookups: u64,
    pub pose_from: PoseFrom,
    pub(crate) space: Space,
}

/// Runs `scenario` on the simulated head, its face with it; `observer`
/// sees every display frame.
pub fn run(
    config: &Config,
    scenario: &Scenario,
    observer: &mut dyn FnMut(&DisplayEvent<'_>),
) -> Result<SimOutcome, RobotError> {
    let rig = config.rig();
    let head = SimHead::new(&config.sim, JointAngles::default());
    let mut control = ControlLoop::new(config, head);
    let mut face = crate::face::FaceDriver::laws_only(config);
    let mut operator = SimulatedOperator::new(scenario.clone(), rig, config.headset.ipd_m)
        .with_delay(config.sim.gaze_delay_s);
    let period_s = config.control.period_s;
    let placement = QuadPlacement::new(rig, config.display_space());
    let mut viewer = SimDisplay::new(placement, 1.0 / config.headset.refresh_hz);
    let (mut tick, mut frame) = (0u64, 0u64);
    let mut records = Vec::new();
    let mut true_angles = Vec::new();
    let mut true_neck = Vec::new();
    loop {
        let control_t_s = tick as f64 * period_s;
        let display_t_s = frame as f64 * viewer.period_s;
        if control_t_s.min(display_t_s) > scenario.duration_s + 1e-9 {
            break;
        }
        if control_t_s <= display_t_s {
            let (mut record, _) = control.tick(control_t_s, &mut operator)?;
            // The face as a session drives the simulated head's (DESIGN §9).
            let sample = operator.face(control_t_s);
            control.tick_face(control_t_s, Some(&mut face), sample, false, &mut record);
            records.push(record);
            true_angles.push(control.robot.true_angles());
            true_neck.push(control.robot.true_neck());
            tick += 1;
        } else {
            show_frame(
                &mut control,
                &mut operator,
                &mut viewer,
                display_t_s,
                observer,
            )?;
            frame += 1;
        }
    }
    let end_s = records.last().map_or(0.0, |r| r.t_s);
    control.robot.stop(end_s)?;
    let fixations = summarise(config, scenario, &records, &true_angles, &true_neck);
    Ok(SimOutcome {
        world_lock: WorldLockStats::from_samples(&viewer.samples),
        records,
        display: viewer.samples,
        fixations,
        true_angles,
        true_neck,
        clamped_lookups: control.poser.history().clamped_count(),
        added_latency_frames: viewer.added_latency_frames,
        pose_from: config.display.pose_from,
        space: config.display_space(),
    })
}

/// One display frame at `t_s`: what the robot delivered by then, posed
/// against the operator's head at that time, measured and observed.
fn show_frame(
    control: &mut ControlLoop<SimHead>,
    operator: &mut SimulatedOperator,
    viewer: &mut SimDisplay,
    t_s: f64,
    observer: &mut dyn FnMut(&DisplayEvent<'_>),
) -> Result<(), RobotError> {
    control.receive(t_s)?;
    let head_relative = operator.head_relative(t_s).unwrap_or(DQuat::IDENTITY);
    control.poser.set_head(head_relative);
    let shown = control.poser.shown();
    viewer.show(t_s, &shown, head_relative);
    observer(&DisplayEvent {
        t_s,
        shown: &shown,
        true_angles: control.robot.true_angles(),
        head_relative,
    });
    Ok(())
}

/// The simulated display: what each display frame shows, measured.
struct SimDisplay {
    placement: QuadPlacement,
    markers: Vec<DVec3>,
    period_s: f64,
    /// The newest capture each eye has shown.
    last_shown_capture_s: Stereo<f64>,
    samples: Vec<DisplaySample>,
    added_latency_frames: Vec<f64>,
}

impl SimDisplay {
    fn new(placement: QuadPlacement, period_s: f64) -> Self {
        Self {
            placement,
            markers: world_lock_markers(),
            period_s,
            last_shown_capture_s: Stereo::new(f64::NEG_INFINITY, f64::NEG_INFINITY),
            samples: Vec::new(),
            added_latency_frames: Vec::new(),
        }
    }

    /// A display frame at `t_s` showing `shown`: its world-lock errors, and
    /// the added latency of each camera frame shown for the first time.
    fn show(&mut self, t_s: f64, shown: &Stereo<Option<ShownFrame>>, head_relative: DQuat) {
        let mut sample = DisplaySample {
            t_s,
            max_error_deg: None,
            sum_sq_error_deg2: 0.0,
            marker_count: 0,
        };
        for eye in Eye::BOTH {
            let Some(s) = &shown[eye] else { continue };
            if s.capture_t_s > self.last_shown_capture_s[eye] {
                self.last_shown_capture_s[eye] = s.capture_t_s;
                self.added_latency_frames
                    .push((t_s - s.arrival_t_s) / self.period_s);
            }
            for e in world_lock_errors_deg(&self.placement, eye, s, &self.markers, head_relative) {
                sample.max_error_deg = Some(sample.max_error_deg.unwrap_or(0.0).max(e));
                sample.sum_sq_error_deg2 += e * e;
                sample.marker_count += 1;
            }
        }
        self.samples.push(sample);
    }
}

fn summarise(
    config: &Config,
    scenario: &Scenario,
    records: &[TraceRecord],
    true_angles: &[JointAngles],
    true_neck: &[NeckAngles],
) -> Vec<FixationSummary> {
    let rig = config.rig();
    let radius_m = config.control.deadzone_m;
    scenario
        .fixations
        .iter()
        .enumerate()
        .map(|(index, fixation)| {
            let end_s = scenario
                .fixations
                .get(index + 1)
                .map_or(scenario.duration_s, |next| next.t_s);
            let span: Vec<usize> = (0..records.len())
                .filter(|&i| records[i].t_s >= fixation.t_s && records[i].t_s < end_s)
                .collect();
            let moved = |i: &&usize| {
                records[**i].deadzone.is_some_and(|d| {
                    d.left == DeadZoneState::Move || d.right == DeadZoneState::Move
                })
            };
            let release = span.iter().find(moved).copied();
            let beyond = |i: usize| excess_beyond_dead_zone_m(&records[i], radius_m);
            let settled = release.and_then(|start| {
                let at_release = beyond(start)?;
                span.iter()
                    .copied()
                    .filter(|&i| i >= start)
                    .find(|&i| beyond(i).is_some_and(|e| e <= (1.0 - SETTLED_SHARE) * at_release))
            });
            let last = span.last().copied();
            let final_error_deg = Stereo::from_fn(|eye| {
                let Some(i) = last else { return f64::NAN };
                let angles = true_angles[i].to_eye_angles();
                let base_from_neck = true_neck[i].rotation();
                let axis = base_from_neck
                    * (gazexr_core::geometry::eye_rotation(angles.tilt_rad, angles.axial(eye))
                        * DVec3::NEG_Z);
                axis.angle_between(fixation.direction_from(base_from_neck * rig.eye_position(eye)))
                    .to_degrees()
            });
            FixationSummary {
                index,
                t_s: fixation.t_s,
                azimuth_deg: fixation.azimuth_deg,
                elevation_deg: fixation.elevation_deg,
                release_after_s: release.map(|i| records[i].t_s - fixation.t_s),
                settled_after_s: settled.map(|i| records[i].t_s - fixation.t_s),
                final_error_deg,
            }
        })
        .collect()
}

/// The larger of the two eyes' distance of the hit beyond the dead-zone
/// circle (0 inside it); `None` when neither eye has a hit.
pub fn excess_beyond_dead_zone_m(record: &TraceRecord, radius_m: f64) -> Option<f64> {
    [record.hit_m.left, record.hit_m.right]
        .into_iter()
        .flatten()
        .map(|[x, y]| (x.hypot(y) - radius_m).max(0.0))
        .reduce(f64::max)
}
