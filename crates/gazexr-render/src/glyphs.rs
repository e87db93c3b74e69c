//! One line of text drawn into an RGBA image on the CPU (ab_glyph
//! outlines, coverage-blended), for the HUD panel and the panorama's
//! labels. Knows nothing of what the text says.

use ab_glyph::{Font, FontRef, PxScale, ScaleFont};
use image::RgbaImage;

/// Draws `text` from `x` along `baseline` at `size_px` in `rgb`, blending
/// each glyph's coverage over what is there. With `cover_alpha` the alpha
/// channel is blended towards opaque too (the HUD's translucent panel);
/// otherwise it is left as it is (an opaque image).
#[allow(clippy::too_many_arguments)]
pub(crate) fn draw_line(
    img: &mut RgbaImage,
    font: &FontRef<'_>,
    text: &str,
    x: f32,
    baseline: f32,
    size_px: f32,
    rgb: [u8; 3],
    cover_alpha: bool,
) {
    let scaled = font.as_scaled(PxScale::from(size_px));
    let (width_px, height_px) = (img.width() as i64, img.height() as i64);
    let mut caret = x;
    for ch in text.chars() {
        let id = scaled.glyph_id(ch);
        let glyph =
            id.with_scale_and_position(PxScale::from(size_px), ab_glyph::point(caret, baseline));
        caret += scaled.h_advance(id);
        let Some(outline) = font.outline_glyph(glyph) else {
            continue;
        };
        let bounds = outline.px_bounds();
        outline.draw(|gx, gy, coverage| {
            let px = bounds.min.x as i64 + gx as i64;
            let py = bounds.min.y as i64 + gy as i64;
            if px < 0 || py < 0 || px >= width_px || py >= height_px {
                return;
            }
            let p = img.get_pixel_mut(px as u32, py as u32);
            let c = coverage.clamp(0.0, 1.0);
            if c <= 0.0 {
                return;
            }
            if !cover_alpha {
                for (channel, &value) in p.0.iter_mut().zip(&rgb) {
                    *channel = (*channel as f32 * (1.0 - c) + value as f32 * c) as u8;
                }
                return;
            }
            // Straight alpha, text over what is there: a see-through
            // background lends the edges none of its colour.
            let under = p.0[3] as f32 / 255.0;
            let alpha = c + under * (1.0 - c);
            for (channel, &value) in p.0.iter_mut().zip(&rgb) {
                let mixed = value as f32 * c + *channel as f32 * under * (1.0 - c);
                *channel = (mixed / alpha.max(f32::EPSILON)).round().min(255.0) as u8;
            }
            p.0[3] = (255.0 * alpha).round() as u8;
        });
    }
}
