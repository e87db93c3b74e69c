//! The heads-up display's pixels, drawn on the CPU into RGBA images:
//! per eye an overlay the size of that eye's camera quad (dead-zone
//! circle, release circle, the current hit point), and a text panel
//! (states, joints, commands, rates, frame age, key legend).
//!
//! Pure pixels: no GPU, no window; the caller uploads the images.

use ab_glyph::{Font, FontRef, PxScale, ScaleFont};
use glam::DVec2;
use image::{Rgba, RgbaImage};

use gazexr_core::{CameraIntrinsics, DeadZoneState};

/// Colour of the dead-zone circle (not used by the simulated world).
pub const DEADZONE_RGB: [u8; 3] = [96, 255, 160];
/// Colour of the release circle.
pub const RELEASE_RGB: [u8; 3] = [255, 96, 192];
/// Line width of the circles on the quad.
pub(crate) const RING_WIDTH_M: f64 = 0.008;
/// Radius of the hit-point disc.
pub(crate) const HIT_RADIUS_M: f64 = 0.012;

/// One eye's dead-zone state as the HUD shows it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EyeHudState {
    Hold,
    /// In HOLD with the release timer running: seconds left.
    Arming(f64),
    Move,
    /// No valid hit this tick.
    NoHit,
}

impl EyeHudState {
    pub fn new(state: DeadZoneState, remaining_s: Option<f64>, has_hit: bool) -> Self {
        match (state, remaining_s, has_hit) {
            (_, _, false) => Self::NoHit,
            (DeadZoneState::Move, _, _) => Self::Move,
            (DeadZoneState::Hold, Some(r), _) => Self::Arming(r),
            (DeadZoneState::Hold, None, _) => Self::Hold,
        }
    }

    pub fn label(&self) -> String {
        match self {
            Self::Hold => "HOLD".into(),
            Self::Arming(r) => format!("ARMING {r:.2} s"),
            Self::Move => "MOVE".into(),
            Self::NoHit => "no hit".into(),
        }
    }

    fn hit_rgb(&self) -> [u8; 3] {
        match self {
            Self::Hold | Self::NoHit => [255, 255, 255],
            Self::Arming(_) => [255, 220, 0],
            Self::Move => [0, 200, 255],
        }
    }
}

/// The circles of one eye's quad, drawn once; the hit point is added per frame.
#[derive(Debug, Clone)]
pub(crate) struct QuadOverlay {
    base: RgbaImage,
    intrinsics: CameraIntrinsics,
    depth_m: f64,
}

impl QuadOverlay {
    /// An overlay `width_px` wide (height from the camera's aspect) for a
    /// quad of `intrinsics` at `depth_m`, with circles of `deadzone_m` and
    /// `release_m` radius around the principal point.
    pub fn new(
        intrinsics: CameraIntrinsics,
        depth_m: f64,
        width_px: u32,
        deadzone_m: f64,
        release_m: f64,
    ) -> Self {
        let width_px = width_px.max(8);
        let height_px = ((width_px as f64 * intrinsics.height_px as f64
            / intrinsics.width_px.max(1) as f64)
            .round() as u32)
            .max(8);
        let mut base = RgbaImage::new(width_px, height_px);
        for (x, y, px) in base.enumerate_pixels_mut() {
            let p = texel_hit(&intrinsics, depth_m, width_px, height_px, x, y);
            let r = p.length();
            for (radius, rgb) in [(deadzone_m, DEADZONE_RGB), (release_m, RELEASE_RGB)] {
                if (r - radius).abs() <= RING_WIDTH_M / 2.0 {
                    *px = Rgba([rgb[0], rgb[1], rgb[2], 255]);
                }
            }
        }
        Self {
            base,
            intrinsics,
            depth_m,
        }
    }

    pub(crate) fn size_px(&self) -> (u32, u32) {
        self.base.dimensions()
    }

    /// The circles and, when given, the hit point `hit_m` (image frame of
    /// the quad) coloured by `state`.
    pub fn draw(&self, hit_m: Option<DVec2>, state: EyeHudState) -> RgbaImage {
        let mut img = self.base.clone();
        let Some(hit) = hit_m.filter(|h| h.is_finite()) else {
            return img;
        };
        let (w, h) = img.dimensions();
        let rgb = state.hit_rgb();
        // Only the texels near the hit.
        let centre = self.intrinsics.hit_to_pixel(hit, self.depth_m);
        let sx = w as f64 / self.intrinsics.width_px as f64;
        let sy = h as f64 / self.intrinsics.height_px as f64;
        let reach = (HIT_RADIUS_M * 1.5 * self.intrinsics.fx_px / self.depth_m.abs() * sx).ceil();
        let (cx, cy) = (centre.x * sx, centre.y * sy);
        let x0 = (cx - reach).max(0.0) as u32;
        let y0 = (cy - reach).max(0.0) as u32;
        let x1 = ((cx + reach).max(0.0) as u32).min(w);
        let y1 = ((cy + reach).max(0.0) as u32).min(h);
        for y in y0..y1 {
            for x in x0..x1 {
                let p = texel_hit(&self.intrinsics, self.depth_m, w, h, x, y);
                let d = (p - hit).length();
                if d <= HIT_RADIUS_M {
                    let edge = d > HIT_RADIUS_M - RING_WIDTH_M / 2.0;
                    let c = if edge { [0, 0, 0] } else { rgb };
                    img.put_pixel(x, y, Rgba([c[0], c[1], c[2], 255]));
                }
            }
        }
        img
    }
}

/// The quad point (image frame, metres) at the centre of overlay texel (x, y).
fn texel_hit(
    intrinsics: &CameraIntrinsics,
    depth_m: f64,
    width_px: u32,
    height_px: u32,
    x: u32,
    y: u32,
) -> DVec2 {
    let pixel = DVec2::new(
        (x as f64 + 0.5) / width_px as f64 * intrinsics.width_px as f64,
        (y as f64 + 0.5) / height_px as f64 * intrinsics.height_px as f64,
    );
    intrinsics.pixel_to_hit(pixel, depth_m)
}

/// Lines of text on a dark, half-transparent panel.
pub(crate) struct TextPanel {
    font: Option<FontRef<'static>>,
    width_px: u32,
    height_px: u32,
}

impl TextPanel {
    pub fn new(width_px: u32, height_px: u32) -> Self {
        Self {
            font: FontRef::try_from_slice(dejavu::sans_mono::regular()).ok(),
            width_px,
            height_px,
        }
    }

    pub(crate) fn size_px(&self) -> (u32, u32) {
        (self.width_px, self.height_px)
    }

    /// `lines` top to bottom, each `(text, rgb)`, sized to fit.
    pub fn draw(&self, lines: &[(String, [u8; 3])]) -> RgbaImage {
        let mut img = RgbaImage::from_pixel(self.width_px, self.height_px, Rgba([0, 0, 0, 170]));
        let Some(font) = &self.font else {
            return img;
        };
        let n = lines.len().max(1) as f32;
        let line_px = (self.height_px as f32 - 8.0) / n;
        // DejaVu Sans Mono advances 0.602 em per character.
        let max_chars = lines
            .iter()
            .map(|(t, _)| t.chars().count())
            .max()
            .unwrap_or(1)
            .max(1);
        let size_px =
            (line_px * 0.85).min((self.width_px as f32 - 12.0) / (0.61 * max_chars as f32));
        let scaled = font.as_scaled(PxScale::from(size_px));
        for (i, (text, rgb)) in lines.iter().enumerate() {
            let baseline = 4.0 + i as f32 * line_px + scaled.ascent();
            crate::glyphs::draw_line(&mut img, font, text, 6.0, baseline, size_px, *rgb, true);
        }
        img
    }
}

/// A label's texture: `text` on `background_rgba`, as large as fits the
/// height (and, for long text, the width), centred.
pub fn label_image(
    text: &str,
    (width_px, height_px): (u32, u32),
    text_rgb: [u8; 3],
    background_rgba: [u8; 4],
) -> RgbaImage {
    // A fully see-through background takes the text's colour, so that the
    // compositor's filtering blends no black into the glyphs' edges.
    let [r, g, b, a] = background_rgba;
    let fill = if a == 0 {
        [text_rgb[0], text_rgb[1], text_rgb[2], 0]
    } else {
        [r, g, b, a]
    };
    let mut img = RgbaImage::from_pixel(width_px, height_px, Rgba(fill));
    let Ok(font) = FontRef::try_from_slice(dejavu::sans_mono::regular()) else {
        return img;
    };
    let chars = text.chars().count().max(1) as f32;
    let (w, h) = (width_px as f32, height_px as f32);
    // DejaVu Sans Mono advances 0.602 em per character; a line is 1.17 em.
    let size_px = (h * 0.8).min((w - 8.0).max(1.0) / (0.61 * chars));
    let scaled = font.as_scaled(PxScale::from(size_px));
    let text_w = 0.602 * size_px * chars;
    let x = ((w - text_w) / 2.0).max(4.0);
    let baseline = (h + scaled.ascent() + scaled.descent()) / 2.0;
    crate::glyphs::draw_line(&mut img, &font, text, x, baseline, size_px, text_rgb, true);
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rings_sit_at_their_radii() {
        let cam = CameraIntrinsics::centred(1024, 768, 726.4, 728.7);
        let overlay = QuadOverlay::new(cam, -0.8, 512, 0.02, 0.12);
        let img = overlay.draw(None, EyeHudState::Hold);
        let (w, h) = img.dimensions();
        let mut on_ring = 0;
        for (x, y, px) in img.enumerate_pixels() {
            if px.0[3] == 0 {
                continue;
            }
            let r = texel_hit(&cam, -0.8, w, h, x, y).length();
            assert!(
                (r - 0.02).abs() <= RING_WIDTH_M / 2.0 || (r - 0.12).abs() <= RING_WIDTH_M / 2.0,
                "texel ({x}, {y}) at {r} m is drawn"
            );
            on_ring += 1;
        }
        // The release ring's area: 2π r w over the texel area.
        let texel_m = cam.quad_size_m(-0.8).x / w as f64;
        let expected = 2.0 * std::f64::consts::PI * 0.12 * RING_WIDTH_M / (texel_m * texel_m);
        assert!(on_ring as f64 > 0.8 * expected, "{on_ring} vs {expected}");
    }

    #[test]
    fn hit_disc_is_drawn_where_the_hit_is() {
        let cam = CameraIntrinsics::centred(1024, 768, 726.4, 728.7);
        let overlay = QuadOverlay::new(cam, -0.8, 512, 0.02, 0.12);
        let hit = DVec2::new(-0.2, 0.15);
        let img = overlay.draw(Some(hit), EyeHudState::Move);
        let px = cam.hit_to_pixel(hit, -0.8) * 0.5;
        let centre = img.get_pixel(px.x as u32, px.y as u32);
        assert_eq!(centre.0, [0, 200, 255, 255]);
    }

    #[test]
    fn a_label_is_its_text_on_its_background() {
        let yellow = [255, 255, 0];
        let img = label_image("12.5 kg", (256, 48), yellow, [0, 0, 80, 200]);
        let lit: Vec<(u32, u32)> = img
            .enumerate_pixels()
            .filter(|(_, _, p)| p.0[0] > 200 && p.0[1] > 200 && p.0[2] < 80)
            .map(|(x, y, _)| (x, y))
            .collect();
        // Glyph cores in the text colour, within the middle of the texture.
        assert!(lit.len() > 200, "{} text texels", lit.len());
        let xs = lit.iter().map(|p| p.0);
        let (x0, x1) = (xs.clone().min().unwrap(), xs.max().unwrap());
        assert!(x0 > 10 && x1 < 246 && (x0 + x1) / 2 > 108 && (x0 + x1) / 2 < 148);
        // Elsewhere the background, as given.
        assert_eq!(img.get_pixel(2, 2).0, [0, 0, 80, 200]);
        // On a see-through background every drawn texel is the text's own
        // colour (straight alpha: the edges are thinner, not darker).
        let clear = label_image("12.5 kg", (256, 48), yellow, [0, 0, 0, 0]);
        let edges = clear
            .pixels()
            .filter(|p| p.0[3] > 0 && p.0[3] < 255)
            .count();
        assert!(edges > 50, "{edges} edge texels");
        for p in clear.pixels().filter(|p| p.0[3] > 0) {
            assert!(p.0[0] >= 254 && p.0[1] >= 254 && p.0[2] <= 1, "{:?}", p.0);
        }
        // No text: the background only.
        let empty = label_image("", (256, 48), yellow, [0, 0, 80, 200]);
        assert!(empty.pixels().all(|p| p.0 == [0, 0, 80, 200]));
    }

    #[test]
    fn states() {
        assert_eq!(
            EyeHudState::new(DeadZoneState::Hold, Some(0.3), true),
            EyeHudState::Arming(0.3)
        );
        assert_eq!(
            EyeHudState::new(DeadZoneState::Move, None, false),
            EyeHudState::NoHit
        );
    }
}
