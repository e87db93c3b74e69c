//! `gazexr bench`'s world-lock comparison (the figures, not the speeds):
//! capture posing is world-locked, latest posing is not, in the same run.

use gazexr::config::{Config, PoseFrom};

#[test]
fn capture_posing_beats_latest_posing_by_far() {
    let table = gazexr::frontends::bench::run(&Config::default(), 0).unwrap();
    let capture = &table.world_lock[0].figures;
    let latest = &table.world_lock[1].figures;
    assert_eq!(table.world_lock[0].pose_from, PoseFrom::Capture);
    assert_eq!(table.world_lock[1].pose_from, PoseFrom::Latest);
    assert!(capture.rms_deg <= 0.1, "capture rms {}", capture.rms_deg);
    assert!(
        capture.share_above_0_1_deg == 0.0,
        "{}",
        capture.share_above_0_1_deg
    );
    // 20 deg/s at 100 ms swims by up to ~2 deg.
    assert!(latest.max_deg > 1.5, "latest max {}", latest.max_deg);
    assert!(
        table.world_lock_rms_ratio >= 10.0,
        "ratio {}",
        table.world_lock_rms_ratio
    );
    assert!(table.compositor.is_none() && table.compositor_skipped.is_some());
    // A frame waits for the next display frame: under one frame.
    assert!(table.added_latency_frames_max < 1.0);
}

/// The head world-lock rows (DESIGN §8), as `--json` writes them.
#[test]
fn the_head_world_lock_rows_compare_local_with_view_in_one_run() {
    let table = gazexr::frontends::bench::run(&Config::default(), 0).unwrap();
    let json = serde_json::to_value(&table).unwrap();
    let rows = json["head_world_lock"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[0]["space"], "local");
    assert_eq!(rows[1]["space"], "view");
    for row in rows {
        for key in [
            "rms_deg",
            "max_deg",
            "share_above_0_1_deg",
            "display_frames",
        ] {
            assert!(row[key].is_number(), "{key} in {row}");
        }
    }
    let (local, view) = (
        &table.head_world_lock[0].figures,
        &table.head_world_lock[1].figures,
    );
    assert!(
        local.rms_deg < 0.01 && local.share_above_0_1_deg == 0.0,
        "{local:?}"
    );
    assert!(view.rms_deg > 3.0, "{view:?}");
    assert!(table.head_world_lock_rms_ratio > 100.0);
}
