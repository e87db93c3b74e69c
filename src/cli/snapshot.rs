//! `gazexr snapshot`: a thin command-line edge over [`gazexr::frontends::snapshot`].

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use gazexr::config::Config;
use gazexr_core::JointAngles;

/// Render the simulated cameras at given joint angles and composite both
/// eye views headless: writes left.png, right.png (eye views),
/// camera-left.png, camera-right.png and layers.json.
#[derive(Debug, Args)]
pub struct SnapshotArgs {
    /// Config file over the iCub3 defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Eye joints TILT,VERSION,VERGENCE in degrees.
    #[arg(long, default_value = "0,0,0", value_parser = parse_joints, allow_hyphen_values = true)]
    pub joints: JointAngles,
    /// Output directory (created if missing).
    #[arg(long, default_value = "snapshot")]
    pub out: PathBuf,
}

pub fn run_snapshot(args: SnapshotArgs) -> anyhow::Result<()> {
    let config = Config::load(args.config.as_deref())?;
    let files = gazexr::frontends::snapshot::write_snapshot(&config, &args.joints, &args.out)
        .with_context(|| format!("snapshot into {}", args.out.display()))?;
    eprintln!("gazexr snapshot: rendered on {}", files.adapter);
    for path in files.paths {
        println!("{}", path.display());
    }
    Ok(())
}

fn parse_joints(text: &str) -> Result<JointAngles, String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(format!(
            "expected TILT,VERSION,VERGENCE in degrees, got {text:?}"
        ));
    }
    let mut values = [0.0; 3];
    for (value, part) in values.iter_mut().zip(&parts) {
        *value = part
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("{part:?} is not a finite number of degrees (in {text:?})"))?;
    }
    Ok(JointAngles::from_array(values))
}

#[cfg(test)]
mod tests {
    use super::parse_joints;

    #[test]
    fn joints_parse_in_order_and_refuse_junk() {
        let j = parse_joints("12,-18, 6").unwrap();
        assert_eq!(j.as_array(), [12.0, -18.0, 6.0]);
        assert!(parse_joints("1,2")
            .unwrap_err()
            .contains("TILT,VERSION,VERGENCE"));
        assert!(parse_joints("1,x,3").unwrap_err().contains("\"x\""));
        assert!(parse_joints("1,NaN,3").is_err());
    }
}
