//! The subcommands' edges: argument parsing, files, messages.

pub mod bench;
pub mod config;
pub mod headset;
pub mod preview;
pub mod replay;
pub mod sim;
pub mod snapshot;

use std::path::Path;

use anyhow::Context;
use gazexr::config::{Config, ConfigError};
use gazexr::scenario::ScenarioError;
use gazexr::trace::TraceError;

/// 2 for bad input a user can fix, 1 otherwise.
pub fn exit_code(error: &anyhow::Error) -> i32 {
    let bad_input = error
        .chain()
        .any(|e| e.is::<ConfigError>() || e.is::<TraceError>() || e.is::<ScenarioError>());
    if bad_input {
        2
    } else {
        1
    }
}

pub fn load_config(path: Option<&Path>) -> anyhow::Result<Config> {
    let config = Config::load(path).with_context(|| match path {
        Some(p) => format!("bad config {}", p.display()),
        None => "bad built-in config".to_owned(),
    })?;
    Ok(config)
}

/// Creates the parent folder of an output file.
pub fn prepare_output(path: &Path) -> anyhow::Result<()> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create folder {}", parent.display()))?;
    }
    Ok(())
}
