//! `yarp::sig::Image` on the wire: a fixed 60-byte header shaped like a
//! Bottle (`(mat PIXELCODE (depth size quantum|topIsLow width height)
//! {blob})`), then the pixel rows, each padded to a multiple of `quantum`
//! bytes. We read rgb, rgba, bgr, bgra and mono images into tightly packed
//! RGB8 rows, and write them (for tests and our own ports). The RGB rows
//! become the RGBA8 the compositor uploads in one bulk pass
//! ([`RgbImage::to_rgba`]), on the thread that received them.

use super::bottle::{vocab, TAG_BLOB, TAG_INT32, TAG_LIST, TAG_VOCAB32};
use super::{Limits, Result, YarpError};

/// Size of the image header on the wire.
pub(crate) const HEADER_BYTES: usize = 60;

/// Pixel layouts gazexr accepts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelFormat {
    Rgb,
    Rgba,
    Bgr,
    Bgra,
    Mono,
}

impl PixelFormat {
    pub fn code(self) -> u32 {
        match self {
            PixelFormat::Rgb => vocab("rgb"),
            PixelFormat::Rgba => vocab("rgba"),
            PixelFormat::Bgr => vocab("bgr"),
            PixelFormat::Bgra => vocab("bgra"),
            PixelFormat::Mono => vocab("mono"),
        }
    }

    pub(crate) fn from_code(code: u32) -> Option<Self> {
        [
            PixelFormat::Rgb,
            PixelFormat::Rgba,
            PixelFormat::Bgr,
            PixelFormat::Bgra,
            PixelFormat::Mono,
        ]
        .into_iter()
        .find(|f| f.code() == code)
    }

    pub(crate) fn bytes_per_pixel(self) -> usize {
        match self {
            PixelFormat::Rgb | PixelFormat::Bgr => 3,
            PixelFormat::Rgba | PixelFormat::Bgra => 4,
            PixelFormat::Mono => 1,
        }
    }
}

/// A decoded camera image: RGB8 rows, top row first, no padding.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    pub width_px: u32,
    pub height_px: u32,
    /// What the sender sent (we convert to RGB).
    pub source_format: PixelFormat,
    /// `width * height * 3` bytes.
    pub rgb: Vec<u8>,
}

impl RgbImage {
    /// The RGB value at column `x`, row `y` (row 0 at the top).
    pub fn pixel(&self, x: u32, y: u32) -> Option<[u8; 3]> {
        if x >= self.width_px || y >= self.height_px {
            return None;
        }
        let i = (y as usize * self.width_px as usize + x as usize) * 3;
        Some([self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]])
    }

    /// The same pixels as opaque RGBA8 (alpha 255), converted in one pass
    /// over the rows' pixels. An image whose buffer is not `width * height
    /// * 3` bytes (one built by hand) is an error.
    pub fn to_rgba(&self) -> Result<::image::RgbaImage> {
        let (w, h) = (self.width_px, self.height_px);
        let pixels = (w as usize).checked_mul(h as usize);
        if pixels.and_then(|n| n.checked_mul(3)) != Some(self.rgb.len()) {
            return Err(YarpError::malformed(format!(
                "a {w}x{h} RGB image holds {} bytes, not {w}x{h}x3",
                self.rgb.len()
            )));
        }
        let mut rgba = vec![255u8; self.rgb.len() / 3 * 4];
        for (to, from) in rgba.chunks_exact_mut(4).zip(self.rgb.chunks_exact(3)) {
            to[..3].copy_from_slice(from);
        }
        // The buffer is exactly w * h * 4 bytes: always an image.
        ::image::RgbaImage::from_raw(w, h, rgba)
            .ok_or_else(|| YarpError::malformed(format!("no {w}x{h} RGBA image")))
    }
}

fn le_i32(b: &[u8], at: usize) -> i32 {
    i32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn le_i16(b: &[u8], at: usize) -> i16 {
    i16::from_le_bytes([b[at], b[at + 1]])
}

/// Decode an image message's payload.
pub fn decode(payload: &[u8], limits: &Limits) -> Result<RgbImage> {
    if payload.len() < HEADER_BYTES {
        return Err(YarpError::malformed(format!(
            "image message of {} bytes is shorter than its {HEADER_BYTES}-byte header",
            payload.len()
        )));
    }
    let layout = Layout::parse(&payload[..HEADER_BYTES], limits)?;
    let data = &payload[HEADER_BYTES..];
    if data.len() < layout.needed {
        return Err(YarpError::malformed(format!(
            "image data is {} bytes, {} needed",
            data.len(),
            layout.needed
        )));
    }
    Ok(RgbImage {
        width_px: layout.width as u32,
        height_px: layout.height as u32,
        source_format: layout.format,
        rgb: layout.to_rgb(data),
    })
}

/// Checks the fixed tags of an image header: a `mat` list of five int
/// parameters and a blob.
fn check_tags(h: &[u8]) -> Result<()> {
    let expect = |at: usize, want: i32, what: &str| -> Result<()> {
        let got = le_i32(h, at);
        if got != want {
            Err(YarpError::malformed(format!(
                "image header: {what} is {got}, expected {want}"
            )))
        } else {
            Ok(())
        }
    };
    expect(0, TAG_LIST, "list tag")?;
    expect(4, 4, "list length")?;
    expect(8, TAG_VOCAB32, "name tag")?;
    expect(12, vocab("mat") as i32, "name")?;
    expect(16, TAG_VOCAB32, "pixel code tag")?;
    expect(24, TAG_LIST | TAG_INT32, "parameter list tag")?;
    expect(28, 5, "parameter count")?;
    expect(52, TAG_BLOB, "blob tag")
}

/// How an image's pixels lie in its blob, from a checked header.
struct Layout {
    format: PixelFormat,
    width: usize,
    height: usize,
    /// Bytes of pixels in a row, and from one row to the next (padded).
    row_bytes: usize,
    stride: usize,
    /// Bytes the blob must hold.
    needed: usize,
    /// Row 0 first in memory (else the image is stored bottom-up).
    top_is_low: bool,
}

impl Layout {
    fn parse(h: &[u8], limits: &Limits) -> Result<Self> {
        check_tags(h)?;
        let code = le_i32(h, 20) as u32;
        let format = PixelFormat::from_code(code).ok_or_else(|| {
            YarpError::malformed(format!(
                "unsupported pixel code [{}]",
                super::bottle::vocab_to_string(code)
            ))
        })?;
        let depth = le_i32(h, 32);
        let img_size = le_i32(h, 36);
        let quantum = le_i16(h, 40);
        let top_is_low = le_i16(h, 42) == 0;
        let width = le_i32(h, 44);
        let height = le_i32(h, 48);
        let blob_len = le_i32(h, 56);
        let max_side = limits.max_image_side_px as i32;
        if width <= 0 || height <= 0 || width > max_side || height > max_side {
            return Err(YarpError::malformed(format!(
                "image size {width}x{height} outside 1..={max_side}"
            )));
        }
        limits.check_image_size((width as u32, height as u32))?;
        let bpp = format.bytes_per_pixel();
        if depth != bpp as i32 {
            return Err(YarpError::malformed(format!(
                "pixel depth {depth} does not match [{}]",
                super::bottle::vocab_to_string(code)
            )));
        }
        if !(1..=1024).contains(&quantum) {
            return Err(YarpError::malformed(format!("row quantum {quantum}")));
        }
        let (w, hgt, q) = (width as usize, height as usize, quantum as usize);
        let row_bytes = w * bpp;
        let stride = row_bytes.div_ceil(q) * q;
        let needed = stride * hgt;
        if img_size < 0 || blob_len < 0 || (img_size as usize) < needed || blob_len != img_size {
            return Err(YarpError::malformed(format!(
                "image {w}x{hgt} [{}] quantum {q} needs {needed} bytes, header says {img_size} (blob {blob_len})",
                super::bottle::vocab_to_string(code)
            )));
        }
        if needed > limits.max_message_bytes {
            return Err(YarpError::TooLarge {
                what: "image",
                got: needed as u64,
                limit: limits.max_message_bytes as u64,
            });
        }
        Ok(Self {
            format,
            width: w,
            height: hgt,
            row_bytes,
            stride,
            needed,
            top_is_low,
        })
    }

    /// The pixels as packed RGB rows, top row first. `data` holds at least
    /// `needed` bytes.
    fn to_rgb(&self, data: &[u8]) -> Vec<u8> {
        let (hgt, stride, row_bytes) = (self.height, self.stride, self.row_bytes);
        let mut rgb = Vec::with_capacity(self.width * hgt * 3);
        for y in 0..hgt {
            let src_row = if self.top_is_low { y } else { hgt - 1 - y };
            let row = &data[src_row * stride..src_row * stride + row_bytes];
            match self.format {
                PixelFormat::Rgb => rgb.extend_from_slice(row),
                PixelFormat::Rgba => row
                    .chunks_exact(4)
                    .for_each(|p| rgb.extend_from_slice(&p[..3])),
                PixelFormat::Bgr => row
                    .chunks_exact(3)
                    .for_each(|p| rgb.extend_from_slice(&[p[2], p[1], p[0]])),
                PixelFormat::Bgra => row
                    .chunks_exact(4)
                    .for_each(|p| rgb.extend_from_slice(&[p[2], p[1], p[0]])),
                PixelFormat::Mono => row.iter().for_each(|&v| rgb.extend_from_slice(&[v, v, v])),
            }
        }
        rgb
    }
}

/// Encode packed pixel rows (`width * bpp` bytes each, top row first) as a
/// YARP image with rows padded to `quantum` bytes.
pub fn encode(
    format: PixelFormat,
    width: u32,
    height: u32,
    quantum: u16,
    pixels: &[u8],
) -> Vec<u8> {
    let bpp = format.bytes_per_pixel();
    let row_bytes = width as usize * bpp;
    let q = quantum.max(1) as usize;
    let stride = row_bytes.div_ceil(q) * q;
    let size = (stride * height as usize) as i32;
    let mut out = Vec::with_capacity(HEADER_BYTES + size as usize);
    for x in [
        TAG_LIST,
        4,
        TAG_VOCAB32,
        vocab("mat") as i32,
        TAG_VOCAB32,
        format.code() as i32,
        TAG_LIST | TAG_INT32,
        5,
        bpp as i32,
        size,
    ] {
        out.extend_from_slice(&x.to_le_bytes());
    }
    out.extend_from_slice(&(quantum as i16).to_le_bytes());
    out.extend_from_slice(&0i16.to_le_bytes()); // top row first
    for x in [width as i32, height as i32, TAG_BLOB, size] {
        out.extend_from_slice(&x.to_le_bytes());
    }
    for y in 0..height as usize {
        let row = &pixels[y * row_bytes..(y + 1) * row_bytes];
        out.extend_from_slice(row);
        out.resize(out.len() + (stride - row_bytes), 0);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pattern(w: u32, h: u32, bpp: usize) -> Vec<u8> {
        (0..w as usize * h as usize * bpp)
            .map(|i| (i * 7 % 251) as u8)
            .collect()
    }

    #[test]
    fn rgb_with_row_padding_round_trips() {
        // 5 px * 3 B = 15 B rows, padded to 16 with quantum 8.
        let px = pattern(5, 3, 3);
        let bytes = encode(PixelFormat::Rgb, 5, 3, 8, &px);
        assert_eq!(bytes.len(), HEADER_BYTES + 16 * 3);
        let img = decode(&bytes, &Limits::default()).unwrap();
        assert_eq!((img.width_px, img.height_px), (5, 3));
        assert_eq!(img.rgb, px);
    }

    #[test]
    fn bgr_rgba_and_mono_convert_to_rgb() {
        let bgr = [30u8, 20, 10, 60, 50, 40];
        let img = decode(&encode(PixelFormat::Bgr, 2, 1, 8, &bgr), &Limits::default()).unwrap();
        assert_eq!(img.rgb, [10, 20, 30, 40, 50, 60]);
        let rgba = [1u8, 2, 3, 255, 4, 5, 6, 0];
        let img = decode(
            &encode(PixelFormat::Rgba, 2, 1, 1, &rgba),
            &Limits::default(),
        )
        .unwrap();
        assert_eq!(img.rgb, [1, 2, 3, 4, 5, 6]);
        let mono = [9u8, 200, 3];
        let img = decode(
            &encode(PixelFormat::Mono, 3, 1, 4, &mono),
            &Limits::default(),
        )
        .unwrap();
        assert_eq!(img.rgb, [9, 9, 9, 200, 200, 200, 3, 3, 3]);
        assert_eq!(img.pixel(1, 0), Some([200, 200, 200]));
        assert_eq!(img.pixel(3, 0), None);
    }

    /// Pixel `i` of packed `format` pixels as RGBA, one pixel at a time.
    fn expected_rgba(format: PixelFormat, px: &[u8], i: usize) -> [u8; 4] {
        let p = &px[i * format.bytes_per_pixel()..];
        match format {
            PixelFormat::Rgb | PixelFormat::Rgba => [p[0], p[1], p[2], 255],
            PixelFormat::Bgr | PixelFormat::Bgra => [p[2], p[1], p[0], 255],
            PixelFormat::Mono => [p[0], p[0], p[0], 255],
        }
    }

    #[test]
    fn every_format_converts_to_the_same_rgba_as_pixel_by_pixel() {
        use PixelFormat::*;
        // Odd widths; quantum 8 pads every row of these widths and formats.
        for format in [Rgb, Rgba, Bgr, Bgra, Mono] {
            for (w, h) in [(5u32, 3u32), (1, 1), (7, 2)] {
                let px = pattern(w, h, format.bytes_per_pixel());
                let bytes = encode(format, w, h, 8, &px);
                let img = decode(&bytes, &Limits::default()).unwrap();
                let rgba = img.to_rgba().unwrap();
                assert_eq!(rgba.dimensions(), (w, h));
                for (x, y, got) in rgba.enumerate_pixels() {
                    let i = (y * w + x) as usize;
                    assert_eq!(
                        got.0,
                        expected_rgba(format, &px, i),
                        "{format:?} {w}x{h} ({x}, {y})"
                    );
                    let [r, g, b] = img.pixel(x, y).unwrap();
                    assert_eq!(got.0, [r, g, b, 255], "as `pixel` gives it");
                }
            }
        }
    }

    #[test]
    fn an_rgb_buffer_of_the_wrong_length_is_an_error() {
        let img = RgbImage {
            width_px: 4,
            height_px: 3,
            source_format: PixelFormat::Rgb,
            rgb: vec![7; 4 * 3 * 3 - 1],
        };
        assert!(img.to_rgba().is_err());
        let long = RgbImage {
            rgb: vec![7; 4 * 3 * 3 + 3],
            ..img.clone()
        };
        assert!(long.to_rgba().is_err());
        let huge = RgbImage {
            width_px: u32::MAX,
            height_px: u32::MAX,
            ..img
        };
        assert!(huge.to_rgba().is_err());
    }

    #[test]
    fn bottom_up_images_are_flipped() {
        let mut bytes = encode(PixelFormat::Mono, 1, 2, 1, &[1, 2]);
        bytes[42] = 1; // topIsLow = false: first row in memory is the bottom
        let img = decode(&bytes, &Limits::default()).unwrap();
        assert_eq!(img.rgb, [2, 2, 2, 1, 1, 1]);
    }

    #[test]
    fn inconsistent_headers_are_rejected() {
        let good = encode(PixelFormat::Rgb, 4, 4, 8, &pattern(4, 4, 3));
        let limits = Limits::default();
        let mut huge = good.clone();
        huge[44..48].copy_from_slice(&100_000i32.to_le_bytes());
        assert!(decode(&huge, &limits).is_err());
        let mut short = good.clone();
        short.truncate(good.len() - 1);
        assert!(decode(&short, &limits).is_err());
        let mut bad_depth = good.clone();
        bad_depth[32] = 4;
        assert!(decode(&bad_depth, &limits).is_err());
        let mut bad_code = good.clone();
        bad_code[20..24].copy_from_slice(&vocab("xyz").to_le_bytes());
        assert!(decode(&bad_code, &limits).is_err());
        let mut zero_q = good;
        zero_q[40] = 0;
        assert!(decode(&zero_q, &limits).is_err());
    }
}
