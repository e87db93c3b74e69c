//! The `--gaze` choice, one type for every front-end: the front-end's own
//! gaze (the eye tracker, the mouse, the gaze port), the simulated operator
//! of a scenario, or the gaze of a recorded trace. It is parsed and turned
//! into a gaze source here and nowhere else.

use std::fs::File;
use std::io::BufReader;
use std::path::PathBuf;

use crate::config::Config;
use crate::gaze::scenario::{Scenario, ScenarioError, SimulatedOperator};
use crate::gaze::{GazeSource, ReplayGaze};
use crate::trace::{read_trace, TraceError, TraceRecord};

/// Where the gaze comes from.
#[derive(Debug, Clone)]
pub enum GazeChoice {
    /// The front-end's own source.
    Own,
    /// The simulated operator follows a `sim` scenario.
    Scenario(Scenario),
    /// The gaze of a recorded trace, tick by tick.
    Replay(Vec<TraceRecord>),
}

/// A `--gaze` value that names no source, or a file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum GazeChoiceError {
    #[error("--gaze {spec:?}: expected {own}, scenario:FILE or replay:FILE")]
    Unknown { spec: String, own: &'static str },
    #[error("bad scenario {}", path.display())]
    Scenario {
        path: PathBuf,
        #[source]
        source: ScenarioError,
    },
    #[error("cannot open trace {}", path.display())]
    Open {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("bad trace {}", path.display())]
    Trace {
        path: PathBuf,
        #[source]
        source: TraceError,
    },
}

impl GazeChoice {
    /// Parses `own` (the word for the front-end's own source),
    /// `scenario:FILE` or `replay:FILE`, reading the file.
    pub fn parse(spec: &str, own: &'static str) -> Result<Self, GazeChoiceError> {
        if spec == own {
            return Ok(GazeChoice::Own);
        }
        if let Some(path) = spec.strip_prefix("scenario:") {
            let path = PathBuf::from(path);
            return match Scenario::load_or_builtin(&path) {
                Ok(scenario) => Ok(GazeChoice::Scenario(scenario)),
                Err(source) => Err(GazeChoiceError::Scenario { path, source }),
            };
        }
        if let Some(path) = spec.strip_prefix("replay:") {
            let path = PathBuf::from(path);
            let file = match File::open(&path) {
                Ok(file) => file,
                Err(source) => return Err(GazeChoiceError::Open { path, source }),
            };
            return match read_trace(BufReader::new(file)) {
                Ok(records) => Ok(GazeChoice::Replay(records)),
                Err(source) => Err(GazeChoiceError::Trace { path, source }),
            };
        }
        Err(GazeChoiceError::Unknown {
            spec: spec.to_owned(),
            own,
        })
    }

    /// What the choice is called in logs: `own`, `scenario` or `replay`.
    pub fn name(&self) -> &'static str {
        match self {
            GazeChoice::Own => "own",
            GazeChoice::Scenario(_) => "scenario",
            GazeChoice::Replay(_) => "replay",
        }
    }

    /// The scripted source it names; `None` for the front-end's own. A
    /// scenario's operator sits at the config's rig and inter-pupillary
    /// distance.
    pub(crate) fn into_source(self, config: &Config) -> Option<Box<dyn GazeSource + Send>> {
        match self {
            GazeChoice::Own => None,
            GazeChoice::Scenario(scenario) => Some(Box::new(
                SimulatedOperator::new(scenario, config.rig(), config.headset.ipd_m)
                    .with_delay(config.sim.gaze_delay_s),
            )),
            GazeChoice::Replay(records) => Some(Box::new(ReplayGaze::new(
                records,
                config.gaze.legacy_split(config),
            ))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_own_word_and_unknown_values() {
        assert!(matches!(
            GazeChoice::parse("openxr", "openxr"),
            Ok(GazeChoice::Own)
        ));
        let error = GazeChoice::parse("mouse", "openxr").unwrap_err();
        assert_eq!(
            error.to_string(),
            "--gaze \"mouse\": expected openxr, scenario:FILE or replay:FILE"
        );
    }

    #[test]
    fn a_missing_file_names_itself_and_keeps_its_cause() {
        let error = GazeChoice::parse("replay:/nonexistent/t.jsonl", "port").unwrap_err();
        assert_eq!(error.to_string(), "cannot open trace /nonexistent/t.jsonl");
        assert!(std::error::Error::source(&error).is_some());
        let error = GazeChoice::parse("scenario:/nonexistent/s.json", "port").unwrap_err();
        assert!(error.to_string().starts_with("bad scenario"), "{error}");
    }
}
