//! Labels and image overlays fed by YARP ports (`overlays`): where each is
//! drawn in the headset frame, how it looks, and how long it stays after
//! its last message. The headset device's labels and GUIs, in gazexr's names.

use serde::{Deserialize, Serialize};

use super::{field_error, positive, within, yarp_port, ConfigError};

/// Every label and image overlay, in the order the RPC's indices count them
/// (`setLabelEnabled 0 false` hides the first label).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OverlaysConfig {
    pub(crate) labels: Vec<LabelConfig>,
    pub(crate) images: Vec<ImageOverlayConfig>,
}

/// A line of text written to a port as a Bottle (`yarp write`): its items'
/// text, joined by spaces.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LabelConfig {
    /// The input port gazexr opens, e.g. `/gazexr/label/weight:i`.
    pub(crate) port: String,
    /// The label's centre, head-locked like the HUD's text, in the headset
    /// frame (docs/design.md §1: x right, y up, z back; z < 0 is ahead).
    pub(crate) position_m: [f64; 3],
    /// Width and height.
    pub(crate) size_m: [f64; 2],
    pub(crate) text_rgb: [u8; 3],
    /// Behind the text; alpha 0 for none.
    pub(crate) background_rgba: [u8; 4],
    /// The texture's height; its width follows `size_m`'s aspect.
    pub(crate) height_px: u32,
    /// Gone this long after the last message; `null`: stays.
    pub(crate) timeout_s: Option<f64>,
    /// Shown at start (`setLabelEnabled` switches it).
    pub(crate) enabled: bool,
}

impl Default for LabelConfig {
    fn default() -> Self {
        Self {
            port: String::new(),
            position_m: [0.0, 0.3, -0.8],
            size_m: [0.4, 0.06],
            text_rgb: [255, 255, 255],
            background_rgba: [0, 0, 0, 160],
            height_px: 64,
            timeout_s: Some(2.0),
            enabled: true,
        }
    }
}

/// An image written to a port (`yarp::sig::Image`, as the cameras send).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImageOverlayConfig {
    pub(crate) port: String,
    /// As a label's.
    pub(crate) position_m: [f64; 3],
    pub(crate) size_m: [f64; 2],
    /// The images' size: others are refused from their header.
    pub(crate) width_px: u32,
    pub(crate) height_px: u32,
    pub(crate) timeout_s: Option<f64>,
    /// Shown at start (`setGUIEnabled` switches it).
    pub(crate) enabled: bool,
}

impl Default for ImageOverlayConfig {
    fn default() -> Self {
        Self {
            port: String::new(),
            position_m: [0.3, -0.2, -0.8],
            size_m: [0.2, 0.15],
            width_px: 320,
            height_px: 240,
            timeout_s: Some(2.0),
            enabled: true,
        }
    }
}

/// The largest label texture side, pixels.
const MAX_LABEL_HEIGHT_PX: f64 = 512.0;
/// The largest image overlay side: what every OpenXR runtime's swapchains take.
const MAX_IMAGE_SIDE_PX: f64 = 4096.0;
/// Labels and images together: OpenXR promises 16 layers a frame, two are the eyes'.
pub(crate) const MAX_OVERLAYS: usize = 14;

fn check_placement(at: &str, position_m: [f64; 3], size_m: [f64; 2]) -> Result<(), ConfigError> {
    {
        for (k, v) in position_m.into_iter().enumerate() {
            within(&format!("{at}.position_m[{k}]"), v, -10.0, 10.0)?;
        }
        if position_m[2] >= 0.0 {
            return Err(field_error(
                &format!("{at}.position_m[2]"),
                &format!(
                    "must be < 0 (in front of the operator), got {}",
                    position_m[2]
                ),
            ));
        }
        for (k, v) in size_m.into_iter().enumerate() {
            positive(&format!("{at}.size_m[{k}]"), v)?;
            within(&format!("{at}.size_m[{k}]"), v, 0.0, 10.0)?;
        }
        Ok(())
    }
}

fn check_port(at: &str, port: &str, seen: &mut Vec<String>) -> Result<(), ConfigError> {
    let field = format!("{at}.port");
    yarp_port(&field, port)?;
    if seen.iter().any(|p| p == port) {
        return Err(field_error(&field, &format!("{port} is named twice")));
    }
    seen.push(port.to_owned());
    Ok(())
}

fn check_timeout(at: &str, timeout_s: Option<f64>) -> Result<(), ConfigError> {
    match timeout_s {
        Some(t) => within(&format!("{at}.timeout_s"), t, 0.01, 3600.0),
        None => Ok(()),
    }
}

impl OverlaysConfig {
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        let n = self.labels.len() + self.images.len();
        if n > MAX_OVERLAYS {
            return Err(field_error(
                "overlays",
                &format!(
                    "at most {MAX_OVERLAYS} labels and images together (a headset takes 16 layers, \
                     two are the cameras'), got {n}"
                ),
            ));
        }
        let mut ports = Vec::new();
        for (i, l) in self.labels.iter().enumerate() {
            let at = format!("overlays.labels[{i}]");
            check_port(&at, &l.port, &mut ports)?;
            check_placement(&at, l.position_m, l.size_m)?;
            check_timeout(&at, l.timeout_s)?;
            within(
                &format!("{at}.height_px"),
                l.height_px as f64,
                8.0,
                MAX_LABEL_HEIGHT_PX,
            )?;
        }
        for (i, g) in self.images.iter().enumerate() {
            let at = format!("overlays.images[{i}]");
            check_port(&at, &g.port, &mut ports)?;
            check_placement(&at, g.position_m, g.size_m)?;
            check_timeout(&at, g.timeout_s)?;
            for (name, v) in [("width_px", g.width_px), ("height_px", g.height_px)] {
                within(&format!("{at}.{name}"), v as f64, 1.0, MAX_IMAGE_SIDE_PX)?;
            }
        }
        Ok(())
    }
}

impl LabelConfig {
    /// The label's texture size: `height_px` high, `size_m`'s aspect wide.
    pub(crate) fn texture_px(&self) -> (u32, u32) {
        let [w_m, h_m] = self.size_m;
        let w = (self.height_px as f64 * w_m / h_m)
            .round()
            .clamp(8.0, 4096.0) as u32;
        (w, self.height_px)
    }
}

#[cfg(test)]
mod tests {
    use crate::config::Config;

    fn refused(json: &str) -> String {
        Config::from_json_str(json).unwrap_err().to_string()
    }

    #[test]
    fn a_label_needs_only_its_port() {
        let c = Config::from_json_str(r#"{"overlays": {"labels": [{"port": "/w:i"}]}}"#).unwrap();
        let l = &c.overlays.labels[0];
        assert_eq!(l.timeout_s, Some(2.0));
        assert!(l.enabled);
        // 64 px high, 0.4 m × 0.06 m wide.
        assert_eq!(l.texture_px(), (427, 64));
    }

    #[test]
    fn bad_overlays_are_refused_by_field() {
        for (json, field) in [
            (
                r#"{"labels": [{"port": "weight"}]}"#,
                "overlays.labels[0].port",
            ),
            (
                r#"{"labels": [{"port": "/a"}, {"port": "/a"}]}"#,
                "overlays.labels[1].port: /a is named twice",
            ),
            (
                r#"{"labels": [{"port": "/a", "position_m": [0, 0, 0.5]}]}"#,
                "overlays.labels[0].position_m[2]: must be < 0",
            ),
            (
                r#"{"labels": [{"port": "/a", "size_m": [0.3, 0]}]}"#,
                "overlays.labels[0].size_m[1]",
            ),
            (
                r#"{"labels": [{"port": "/a", "timeout_s": 0}]}"#,
                "overlays.labels[0].timeout_s",
            ),
            (
                r#"{"images": [{"port": "/m", "width_px": 0}]}"#,
                "overlays.images[0].width_px",
            ),
            (
                r#"{"images": [{"port": "/m", "colour": 1}]}"#,
                "overlays.images[0]",
            ),
            (
                r#"{"images": [{"port": "/m", "width_px": 8192}]}"#,
                "overlays.images[0].width_px: must be in [1, 4096]",
            ),
        ] {
            let why = refused(&format!(r#"{{"overlays": {json}}}"#));
            assert!(why.contains(field), "{json}: {why}");
        }
        let fifteen: Vec<String> = (0..15).map(|i| format!(r#"{{"port": "/l{i}"}}"#)).collect();
        let why = refused(&format!(
            r#"{{"overlays": {{"labels": [{}]}}}}"#,
            fifteen.join(",")
        ));
        assert!(why.contains("at most 14 labels and images"), "{why}");
    }
}
