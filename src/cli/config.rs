//! `gazexr config`: check a config file and print the values in force.

use std::path::PathBuf;

/// Check a config file and print every value in force (defaults filled in).
#[derive(clap::Args)]
pub struct ConfigArgs {
    /// Config file overriding the iCub3 defaults (any subset of the fields).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
}

pub fn run(args: ConfigArgs) -> anyhow::Result<()> {
    let config = super::load_config(args.config.as_deref())?;
    println!("{}", config.to_json_pretty());
    Ok(())
}
