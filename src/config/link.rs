//! The long link's camera video (DESIGN §11): `link.*`.

use serde::{Deserialize, Serialize};

use super::{field_error, positive_at_most, within, ConfigError};

/// How the cameras reach a viewer whose controller is `gazexr robot`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VideoPath {
    /// The viewer reads the camera ports itself (raw or `mjpeg`, over TCP).
    Yarp,
    /// `gazexr robot` codes each camera (H.264, foveated by the gaze) and
    /// sends it over sealed UDP datagrams (`gazexr-video`).
    H264,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkConfig {
    pub video: VideoPath,
    /// The UDP port `gazexr robot` sends the video from, on `robot.listen_host`.
    pub video_port: u16,
    /// Where the viewer dials the video (`host:port`, e.g. a tunnel's or a
    /// proxy's end); `null`: the host `gazexr robot`'s gaze port is
    /// registered at, and `video_port`.
    #[serde(default)]
    pub video_address: Option<String>,
    /// H.264's target per camera, bits per second.
    pub bitrate_bps: u32,
    /// The coded image's size per axis, a fraction of the camera's (the
    /// periphery is squeezed into it; the fovea keeps every pixel).
    pub coded_fraction: f64,
    /// The fovea's radius, degrees of visual angle.
    pub fovea_radius_deg: f64,
    /// How the fovea is coded: `inset` (the whole image squeezed, the
    /// fovea's square at full density beside it: a saccade changes only
    /// the square) or `separable` (one warp: a saccade changes most of the
    /// coded image). Absent: `inset`.
    #[serde(default)]
    pub foveation: gazexr_core::FoveaLayout,
    /// A keyframe every this many frames besides those a loss asks for (0: none).
    pub intra_period_frames: u32,
    /// The robot's datagrams leave no faster than this (bits per second),
    /// so that a frame larger than the path's queue (a keyframe, both
    /// cameras at once after a fast move) waits at the robot instead of
    /// being dropped on the way: best a little under the uplink's rate.
    /// `null`: 2.5 times both cameras' `bitrate_bps`; 0: no pace.
    #[serde(default)]
    pub send_rate_bps: Option<u64>,
    /// A parity datagram after every this many of a frame's datagrams,
    /// which rebuilds one of them lost without a round trip. `null`: by the
    /// loss the viewer reports (none on a clean path or an overfull one,
    /// every 16 at 1 %, every 4 at 5 %); 0: none.
    #[serde(default)]
    pub parity_group: Option<u16>,
}

impl LinkConfig {
    /// The robot's pace, bits per second; `None`: unpaced.
    pub fn pace_bits_s(&self) -> Option<f64> {
        match self.send_rate_bps {
            None => Some(gazexr_video::transport::default_pace_bits_s(f64::from(
                self.bitrate_bps,
            ))),
            Some(0) => None,
            Some(rate) => Some(rate as f64),
        }
    }

    /// The robot's parity.
    pub fn parity(&self) -> gazexr_video::transport::ParityPolicy {
        use gazexr_video::transport::ParityPolicy;
        match self.parity_group {
            None => ParityPolicy::Auto,
            Some(0) => ParityPolicy::Off,
            Some(n) => ParityPolicy::Every(n),
        }
    }

    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        if self.video_port == 0 {
            return Err(field_error("link.video_port", "must be a port, 1 to 65535"));
        }
        if let Some(a) = &self.video_address {
            if a.rsplit_once(':')
                .is_none_or(|(h, p)| h.is_empty() || p.parse::<u16>().is_err())
            {
                return Err(field_error(
                    "link.video_address",
                    &format!("must be host:port, not `{a}`"),
                ));
            }
        }
        if !(100_000..=100_000_000).contains(&self.bitrate_bps) {
            return Err(field_error(
                "link.bitrate_bps",
                &format!("must be in [100000, 100000000], got {}", self.bitrate_bps),
            ));
        }
        if let Some(rate) = self.send_rate_bps.filter(|&r| r != 0) {
            if !(500_000..=10_000_000_000).contains(&rate) {
                return Err(field_error(
                    "link.send_rate_bps",
                    &format!("must be null, 0 (no pace) or in [500000, 10000000000], got {rate}"),
                ));
            }
        }
        if self.parity_group.is_some_and(|g| g > 64) {
            return Err(field_error(
                "link.parity_group",
                "must be null (by the loss), 0 (none) or 1 to 64",
            ));
        }
        within("link.coded_fraction", self.coded_fraction, 0.1, 1.0)?;
        positive_at_most("link.fovea_radius_deg", self.fovea_radius_deg, 45.0)?;
        Ok(())
    }
}
