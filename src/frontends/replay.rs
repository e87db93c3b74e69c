//! `gazexr replay`: recorded gaze, head, face and encoders, run open-loop
//! through the controller, the neck's law and the face's laws, written back
//! completed (docs/design.md §7).

use crate::config::Config;
use crate::control::{FramePoser, NeckControl, NeckTick};
use crate::trace::TraceRecord;
use gazexr_core::Controller;

/// Re-runs every record's inputs through a fresh controller (and, for a
/// trace with neck readings, the neck's law) and fills in its outputs; the
/// inputs are kept as they were. A trace without `head` or neck fields
/// replays as before: head at the reference, no neck. A trace with the
/// operator's face (`operator_face`) from an end that drove a face gets
/// the face's laws' record again
/// (`face`: the eyelid asked and the expressions; what a board's encoder
/// said is not replayed).
pub fn replay(config: &Config, records: &[TraceRecord]) -> Vec<TraceRecord> {
    let mut controller = Controller::new(config.control_params(), config.rig());
    let has_neck = records.iter().any(|r| r.measured_neck.is_some());
    let has_head = records.iter().any(|r| r.head.is_some());
    let mut neck = NeckControl::new(config, has_neck);
    let mut poser = FramePoser::in_space(config.display.pose_from, config.display_space());
    let combined = config.gaze.legacy_split(config);
    // Only where the end that wrote the trace drove a face (a remote
    // controller's viewer records the operator's face and drives none).
    let mut face = records
        .iter()
        .any(|r| r.operator_face.is_some() && r.face.is_some())
        .then(|| crate::face::FaceDriver::laws_only(config));
    records
        .iter()
        .map(|record| {
            // The record keeps its own rays; the controller gets them split.
            let gaze = record.replay_gaze(combined.as_ref());
            let sampled_s = record.sample_ages_s().map(|_, age| record.t_s - age);
            // A tick recorded without a head (in a trace with heads) had
            // no valid pose: its neck was told to stay still.
            let head_raw = match record.head {
                Some(h) => Some(h.rotation()),
                None if has_head => None,
                None => Some(glam::DQuat::IDENTITY),
            };
            let head = neck.admit_head(record.t_s, head_raw);
            if let Some(head) = head {
                poser.set_head(head);
            }
            neck.measured = record.measured_neck.filter(|n| n.is_finite());
            // The rays were put into the world with the head at their
            // sample; a trace from before that was recorded took the tick's.
            let at_sample = record
                .head_at_sample
                .and_then(|h| gazexr_core::neck::as_rotation(h.rotation()))
                .unwrap_or(poser.head_relative());
            let heads = (head, gazexr_core::Stereo::new(at_sample, at_sample));
            let NeckTick { command, frame, .. } =
                neck.tick(heads, neck.measured, &record.measured, &poser);
            let out = controller.tick_on(record.t_s, &gaze, sampled_s, &record.measured, &frame);
            let mut completed = TraceRecord::input(record.t_s, &gaze, record.measured);
            completed.gaze = record.gaze;
            completed.tracker = record.tracker.clone();
            completed.head = record.head;
            completed.head_at_sample = record.head_at_sample;
            completed.measured_neck = record.measured_neck;
            completed.neck_command = record.measured_neck.map(|_| command);
            completed.operator_face = record.operator_face.clone();
            completed.face = face.as_mut().map(|f| {
                let sample = record.operator_face.as_ref().map(|o| o.sample(record.t_s));
                f.tick(record.t_s, sample)
            });
            completed.complete(&out);
            completed
        })
        .collect()
}
