//! `gazexr config`: check a config file and print the values in force.

use std::path::PathBuf;

/// Check a config file and print every value in force (defaults filled in).
#[derive(clap::Args)]
pub struct ConfigArgs {
    /// Config file overriding the iCub3 defaults (any subset of the fields).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// The view's tuned values (image offsets and rotations, quad depth,
    /// inter-camera distance): read over the config at start (a missing
    /// file is none yet) and written on every change over the RPC port.
    #[arg(long, value_name = "FILE")]
    view_state: Option<PathBuf>,
}

pub fn run(args: ConfigArgs) -> anyhow::Result<()> {
    let config = super::load_config_with_view(args.config.as_deref(), args.view_state.as_deref())?;
    println!("{}", config.to_json_pretty());
    Ok(())
}
