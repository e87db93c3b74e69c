//! `gazexr snapshot`: a thin command-line edge over [`gazexr::frontends::snapshot`].

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use gazexr::config::Config;
use gazexr_core::{HeadAngles, JointAngles, NeckAngles};

/// Render the simulated cameras at given joint angles and composite both
/// eye views headless: writes left.png, right.png (eye views),
/// camera-left.png, camera-right.png and layers.json.
///
/// With --neck and --head the robot's neck and the operator's head are
/// turned too (DESIGN §8): the cameras look out from the neck, and with
/// world-locked quads (`display.space` "local", the default with a neck)
/// each quad stays where its camera points in the room while the views
/// turn with the head; with "view" the quads stay head-locked.
#[derive(Debug, Args)]
pub struct SnapshotArgs {
    /// Config file over the iCub3 defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Eye joints TILT,VERSION,VERGENCE in degrees.
    #[arg(long, default_value = "0,0,0", value_parser = parse_joints, allow_hyphen_values = true)]
    pub joints: JointAngles,
    /// Neck joints PITCH,ROLL,YAW in degrees (+ = up, left ear down, left).
    #[arg(long, default_value = "0,0,0", value_parser = parse_neck, allow_hyphen_values = true)]
    pub neck: NeckAngles,
    /// The operator's head YAW,PITCH,ROLL in degrees from the reference
    /// (+ = left, up, left ear down).
    #[arg(long, default_value = "0,0,0", value_parser = parse_head, allow_hyphen_values = true)]
    pub head: HeadAngles,
    /// How closed the robot's eyelid is over both cameras, 0 (open) to 1
    /// (shut): it covers the top and bottom CLOSED/2 of each camera image.
    #[arg(long, default_value_t = 0.0, value_parser = parse_closedness)]
    pub eyelid: f64,
    /// Output directory (created if missing).
    #[arg(long, default_value = "snapshot")]
    pub out: PathBuf,
}

pub fn run_snapshot(args: SnapshotArgs) -> anyhow::Result<()> {
    let config = Config::load(args.config.as_deref())?;
    let posed = gazexr::frontends::snapshot::Posed {
        joints: args.joints,
        neck: args.neck,
        head: args.head,
        eyelid_closed: args.eyelid,
    };
    let files = gazexr::frontends::snapshot::write_snapshot(&config, &posed, &args.out)
        .with_context(|| format!("snapshot into {}", args.out.display()))?;
    eprintln!("gazexr snapshot: rendered on {}", files.adapter);
    for path in files.paths {
        println!("{}", path.display());
    }
    Ok(())
}

fn parse_closedness(text: &str) -> Result<f64, String> {
    let closed: f64 = text.trim().parse().map_err(|_| {
        format!("`{text}` is not a number: give a closedness from 0 (open) to 1 (shut)")
    })?;
    if (0.0..=1.0).contains(&closed) {
        Ok(closed)
    } else {
        Err(format!("{closed} is outside 0 (open) to 1 (shut)"))
    }
}

fn parse_joints(text: &str) -> Result<JointAngles, String> {
    Ok(JointAngles::from_array(three_degrees(
        text,
        "TILT,VERSION,VERGENCE",
    )?))
}

fn parse_neck(text: &str) -> Result<NeckAngles, String> {
    let [pitch_deg, roll_deg, yaw_deg] = three_degrees(text, "PITCH,ROLL,YAW")?;
    if !(pitch_deg.abs() <= 90.0 && roll_deg.abs() <= 90.0 && yaw_deg.abs() <= 180.0) {
        return Err(format!("neck angles out of range in {text:?}"));
    }
    Ok(NeckAngles {
        pitch_deg,
        roll_deg,
        yaw_deg,
    })
}

fn parse_head(text: &str) -> Result<HeadAngles, String> {
    let [yaw_deg, pitch_deg, roll_deg] = three_degrees(text, "YAW,PITCH,ROLL")?;
    if !(yaw_deg.abs() <= 180.0 && pitch_deg.abs() <= 90.0 && roll_deg.abs() <= 90.0) {
        return Err(format!("head angles out of range in {text:?}"));
    }
    Ok(HeadAngles {
        yaw_deg,
        pitch_deg,
        roll_deg,
    })
}

/// Three comma-separated finite numbers of degrees, named `names` in errors.
fn three_degrees(text: &str, names: &str) -> Result<[f64; 3], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(format!("expected {names} in degrees, got {text:?}"));
    }
    let mut values = [0.0; 3];
    for (value, part) in values.iter_mut().zip(&parts) {
        *value = part
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("{part:?} is not a finite number of degrees (in {text:?})"))?;
    }
    Ok(values)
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
