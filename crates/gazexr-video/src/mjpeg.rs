//! The baseline the long link is measured against: each frame coded alone
//! as JPEG, as YARP's `mjpeg` carrier sends camera images.
//!
//! YARP's carrier (`src/carriers/mjpeg_carrier/MjpegCarrier.cpp`,
//! `MjpegCarrier::write`) calls libjpeg's `jpeg_set_defaults` and leaves
//! its `jpeg_set_quality(&cinfo, 85, TRUE)` commented out, so it codes at
//! libjpeg's default: quality 75, the Annex K tables scaled by libjpeg's
//! rule, YCbCr with 4:2:0 chroma, the standard Huffman tables. The
//! `jpeg-encoder` crate does exactly that at quality 75; the `image`
//! crate's JPEG encoder always keeps full chroma (4:4:4), which would make
//! the baseline larger than YARP's, so it is kept only as a second row.

use image::RgbImage;
use jpeg_encoder::{ColorType, Encoder as JpegEncoder, SamplingFactor};

/// libjpeg's default quality, which YARP's `mjpeg` carrier uses.
pub const YARP_MJPEG_QUALITY: u8 = 75;

#[derive(Debug, thiserror::Error)]
pub enum MjpegError {
    #[error("JPEG encoding: {0}")]
    Encode(#[from] jpeg_encoder::EncodingError),
    #[error("JPEG decoding: {0}")]
    Decode(#[from] image::ImageError),
}

/// How the chroma is sampled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Chroma {
    /// libjpeg's (and so YARP's) default.
    Subsampled420,
    /// Full chroma, as the `image` crate's encoder codes it.
    Full444,
}

/// One frame as JPEG at `quality` (1-100, libjpeg's scale).
pub fn encode_jpeg(image: &RgbImage, quality: u8, chroma: Chroma) -> Result<Vec<u8>, MjpegError> {
    let mut out = Vec::new();
    let mut encoder = JpegEncoder::new(&mut out, quality);
    encoder.set_sampling_factor(match chroma {
        Chroma::Subsampled420 => SamplingFactor::R_4_2_0,
        Chroma::Full444 => SamplingFactor::R_4_4_4,
    });
    let (w, h) = image.dimensions();
    let size = |v: u32| u16::try_from(v).unwrap_or(u16::MAX);
    encoder.encode(image.as_raw(), size(w), size(h), ColorType::Rgb)?;
    Ok(out)
}

/// A JPEG frame back to RGB.
pub fn decode_jpeg(bytes: &[u8]) -> Result<RgbImage, MjpegError> {
    Ok(image::load_from_memory_with_format(bytes, image::ImageFormat::Jpeg)?.to_rgb8())
}
