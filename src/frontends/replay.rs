//! `gazexr replay`: recorded gaze and encoders, run open-loop through the
//! controller, written back completed (docs/design.md §7).

use crate::config::Config;
use crate::trace::TraceRecord;
use gazexr_core::Controller;

/// Re-runs every record's inputs through a fresh controller and fills in
/// its outputs; the inputs are kept as they were.
pub fn replay(config: &Config, records: &[TraceRecord]) -> Vec<TraceRecord> {
    let mut controller = Controller::new(config.control_params(), config.rig());
    records
        .iter()
        .map(|record| {
            let out = controller.tick(record.t_s, &record.gaze_sample(), &record.measured);
            let mut completed =
                TraceRecord::input(record.t_s, &record.gaze_sample(), record.measured);
            completed.gaze = record.gaze;
            completed.complete(&out);
            completed
        })
        .collect()
}
