//! The view state file (`--view-state F`): the view's tuned values, kept
//! across runs. It is a config overlay holding `display.quad_depth_m`,
//! `display.inter_camera_distance_m` and `display.image_offsets` only,
//! read over the config at start (a missing file is an empty one) and
//! written whole, through a temporary file, on every change.

use std::path::{Path, PathBuf};

use serde_json::Value;

use super::ViewTuning;
use crate::config::{Config, ConfigError};

#[derive(Debug, thiserror::Error)]
pub enum ViewStateError {
    #[error("cannot read the view state {}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("the view state {} is not valid JSON", path.display())]
    Syntax {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error(
        "the view state {} holds {field}: it keeps only display.quad_depth_m, \
         display.inter_camera_distance_m and display.image_offsets",
        path.display()
    )]
    Foreign { path: PathBuf, field: String },
    /// The field's error is in the message, so it is not also a `source()`.
    #[error("the view state {}: {error}", path.display())]
    Field { path: PathBuf, error: ConfigError },
}

const KEPT: [&str; 3] = ["quad_depth_m", "inter_camera_distance_m", "image_offsets"];

/// `config` with the state at `path` over it; a missing file changes nothing.
pub fn apply(config: &Config, path: &Path) -> Result<Config, ViewStateError> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(config.clone()),
        Err(source) => {
            return Err(ViewStateError::Read {
                path: path.to_owned(),
                source,
            })
        }
    };
    let overlay: Value = serde_json::from_str(&text).map_err(|source| ViewStateError::Syntax {
        path: path.to_owned(),
        source,
    })?;
    check_fields(&overlay, path)?;
    config
        .overlaid(overlay)
        .map_err(|error| ViewStateError::Field {
            path: path.to_owned(),
            error,
        })
}

/// Only the view's own fields: a state file must not carry other config.
fn check_fields(overlay: &Value, path: &Path) -> Result<(), ViewStateError> {
    let foreign = |field: String| ViewStateError::Foreign {
        path: path.to_owned(),
        field,
    };
    let Some(top) = overlay.as_object() else {
        return Err(foreign("(top level, not an object)".into()));
    };
    for (key, value) in top {
        if key != "display" {
            return Err(foreign(key.clone()));
        }
        let Some(display) = value.as_object() else {
            return Err(foreign("display (not an object)".into()));
        };
        if let Some(k) = display.keys().find(|k| !KEPT.contains(&k.as_str())) {
            return Err(foreign(format!("display.{k}")));
        }
    }
    Ok(())
}

/// The file's text for `view`; the lab hands it to the state writer, which
/// writes it whole (`gazexr_sync::write_whole`).
pub fn text(view: &ViewTuning) -> String {
    serde_json::to_string_pretty(&view.to_overlay()).unwrap_or_default() + "\n"
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("gazexr-view-state-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    #[test]
    fn a_saved_view_loads_back_over_the_config() {
        let path = temp("round.json");
        let config = Config::default();
        let mut view = ViewTuning::of(&config);
        view.quad_depth_m = -1.25;
        view.inter_camera_distance_m = 0.07;
        view.image_offsets.right.roll_deg = -3.5;
        gazexr_sync::write_whole(&path, &text(&view)).unwrap();
        let loaded = apply(&config, &path).unwrap();
        assert_eq!(ViewTuning::of(&loaded), view);
        // Everything else as it was.
        assert_eq!(loaded.control, config.control);
        assert_eq!(loaded.robot, config.robot);
    }

    #[test]
    fn a_missing_file_changes_nothing() {
        let config = Config::default();
        let loaded = apply(&config, &temp("absent.json")).unwrap();
        assert_eq!(loaded, config);
    }

    #[test]
    fn foreign_fields_and_bad_values_are_refused_naming_them() {
        let config = Config::default();
        let path = temp("foreign.json");
        std::fs::write(&path, r#"{"control": {"gain": 50}}"#).unwrap();
        let e = apply(&config, &path).unwrap_err().to_string();
        assert!(e.contains("holds control"), "{e}");
        std::fs::write(&path, r#"{"display": {"space": "view"}}"#).unwrap();
        let e = apply(&config, &path).unwrap_err().to_string();
        assert!(e.contains("display.space"), "{e}");
        std::fs::write(
            &path,
            r#"{"display": {"image_offsets": {"left": {"azimuth_deg": 80}}}}"#,
        )
        .unwrap();
        let e = apply(&config, &path).unwrap_err().to_string();
        assert!(e.contains("display.image_offsets.left.azimuth_deg"), "{e}");
    }
}
