//! `gazexr replay`: recorded gaze and encoders, run open-loop through the
//! controller, written back completed (docs/design.md §7).

use crate::config::Config;
use crate::trace::TraceRecord;
use gazexr_core::Controller;

/// Re-runs every record's inputs through a fresh controller and fills in
/// its outputs; the inputs are kept as they were.
pub fn replay(config: &Config, records: &[TraceRecord]) -> Vec<TraceRecord> {
    let mut controller = Controller::new(config.control_params(), config.rig());
    let combined = config.gaze.legacy_split(config);
    records
        .iter()
        .map(|record| {
            // The record keeps its own rays; the controller gets them split.
            let gaze = record.replay_gaze(combined.as_ref());
            let sampled_s = record.sample_ages_s().map(|_, age| record.t_s - age);
            let out = controller.tick_sampled(record.t_s, &gaze, sampled_s, &record.measured);
            let mut completed = TraceRecord::input(record.t_s, &gaze, record.measured);
            completed.gaze = record.gaze;
            completed.tracker = record.tracker.clone();
            completed.complete(&out);
            completed
        })
        .collect()
}
