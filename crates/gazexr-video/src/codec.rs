//! The long link's H.264 codec (issue #24): one [`Encoder`] per camera on
//! the robot side, one [`Decoder`] per camera on the viewer's.
//!
//! OpenH264, built from its bundled source by the `openh264` crate (a C++
//! compiler and cargo; `nasm`, where installed, adds its x86 SIMD), set
//! for low latency: constrained baseline (no B-frames), real-time camera
//! usage, one frame in, one frame out (no look-ahead, no frame held back),
//! bitrate rate control, periodic intra frames if asked and intra frames
//! on demand for the transport's keyframe requests. The encoder takes the
//! camera's RGB image and, when given a [`FoveaWarp`], codes its warped,
//! smaller image; the decoder gives back the coded image, which the
//! viewer's compositor unwarps on the GPU.
//!
//! Nothing here knows about sockets or clocks. Input from a peer (the
//! decoder's bytes) never panics: corrupt input is an error, after which
//! the decoder waits for the next keyframe.

use std::panic::{catch_unwind, AssertUnwindSafe};

use gazexr_core::FoveaWarp;
use image::{RgbImage, RgbaImage};
use openh264::decoder::{DecodedYUV, Decoder as H264Decoder, DecoderConfig};
use openh264::encoder::{
    BitRate, Complexity, Encoder as H264Encoder, EncoderConfig, FrameRate, FrameType,
    IntraFramePeriod, Profile, RateControlMode, UsageType,
};
use openh264::formats::{RgbSliceU8, YUVBuffer, YUVSource};
use openh264::{OpenH264API, Timestamp};

use crate::foveation::{warp_rgb, FoveationError};

#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    #[error("OpenH264 {what}: {source}")]
    OpenH264 {
        what: &'static str,
        #[source]
        source: openh264::Error,
    },
    #[error("H.264 here codes even sizes from 16 to 3840 px; the image is {0}×{1}")]
    Size(u32, u32),
    #[error(transparent)]
    Foveation(#[from] FoveationError),
    #[error("the H.264 decoder failed on its input and was reset")]
    DecoderPanicked,
}

impl CodecError {
    fn openh264(what: &'static str) -> impl FnOnce(openh264::Error) -> Self {
        move |source| Self::OpenH264 { what, source }
    }
}

/// The default target per camera: two foveated cameras in 3.6 Mbit/s,
/// under the 4 Mbit/s with room for the transport's headers and
/// the keyframes that losses ask for (video bench, 1024×768 at 30 Hz).
pub const DEFAULT_BITRATE_BPS: u32 = 1_800_000;

/// How much work the encoder spends per frame (OpenH264's complexity).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum EncoderEffort {
    /// The fastest: what two cameras at 30 fps on two cores can afford
    /// (medium bought 0.06 dB in the fovea at the same bits in the bench).
    #[default]
    Low,
    Medium,
    High,
}

/// One camera's encoder settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EncoderSettings {
    /// The rate control's target, bits per second for this camera.
    pub target_bitrate_bps: u32,
    /// The camera's frame rate (the rate control's time base).
    pub frame_rate_hz: f32,
    /// An intra frame every this many frames; 0: only when asked
    /// ([`Encoder::request_keyframe`]) and at the start.
    pub intra_period_frames: u32,
    pub effort: EncoderEffort,
    /// Encoder threads; 1 keeps each camera on one core.
    pub threads: u16,
    /// Let the rate control drop frames to hold the bitrate; off, every
    /// frame comes out and a hard frame costs quality instead.
    pub allow_frame_skip: bool,
    /// Let the encoder start an intra frame by itself at a scene cut (a
    /// saccade is one to it). Off: keyframes come only when asked or by
    /// the period, since on a capped link an unasked keyframe of each
    /// camera at once (the eyes move together) overfills the path's queue.
    pub scene_change_keyframes: bool,
}

impl Default for EncoderSettings {
    fn default() -> Self {
        Self {
            target_bitrate_bps: DEFAULT_BITRATE_BPS,
            frame_rate_hz: 30.0,
            intra_period_frames: 0,
            effort: EncoderEffort::Low,
            threads: 1,
            allow_frame_skip: false,
            scene_change_keyframes: false,
        }
    }
}

/// One coded frame: its Annex-B bytes (start codes, SPS and PPS before
/// every keyframe) and the size of the image they decode to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EncodedFrame {
    pub annex_b: Vec<u8>,
    /// An IDR frame: the decoder can start (again) here.
    pub keyframe: bool,
    pub coded_width_px: u32,
    pub coded_height_px: u32,
}

/// A camera's H.264 encoder.
pub struct Encoder {
    inner: H264Encoder,
    settings: EncoderSettings,
    yuv: Option<YUVBuffer>,
    frames: u64,
    keyframe_requested: bool,
}

impl Encoder {
    pub fn new(settings: EncoderSettings) -> Result<Self, CodecError> {
        let effort = match settings.effort {
            EncoderEffort::Low => Complexity::Low,
            EncoderEffort::Medium => Complexity::Medium,
            EncoderEffort::High => Complexity::High,
        };
        let config = EncoderConfig::new()
            .profile(Profile::Baseline)
            .usage_type(UsageType::CameraVideoRealTime)
            .rate_control_mode(RateControlMode::Bitrate)
            .bitrate(BitRate::from_bps(settings.target_bitrate_bps))
            .max_frame_rate(FrameRate::from_hz(settings.frame_rate_hz))
            .intra_frame_period(IntraFramePeriod::from_num_frames(
                settings.intra_period_frames,
            ))
            .skip_frames(settings.allow_frame_skip)
            .scene_change_detect(settings.scene_change_keyframes)
            .complexity(effort)
            .num_threads(settings.threads)
            .debug(false);
        let inner = H264Encoder::with_api_config(OpenH264API::from_source(), config)
            .map_err(CodecError::openh264("encoder setup"))?;
        Ok(Self {
            inner,
            settings,
            yuv: None,
            frames: 0,
            keyframe_requested: false,
        })
    }

    pub fn settings(&self) -> &EncoderSettings {
        &self.settings
    }

    /// The next frame is coded as a keyframe (IDR): the transport's answer
    /// to a lost frame, instead of a retransmission.
    pub fn request_keyframe(&mut self) {
        self.keyframe_requested = true;
    }

    /// Codes `image` (the camera's), warped by `warp` first when given
    /// (whose source size must be the image's). `None` when the rate
    /// control skipped the frame (only with `allow_frame_skip`).
    pub fn encode(
        &mut self,
        image: &RgbImage,
        warp: Option<&FoveaWarp>,
    ) -> Result<Option<EncodedFrame>, CodecError> {
        let warped;
        let coded = match warp {
            Some(warp) => {
                warped = warp_rgb(image, warp)?;
                &warped
            }
            None => image,
        };
        let (w, h) = coded.dimensions();
        if w % 2 != 0 || h % 2 != 0 || !(16..=3840).contains(&w) || !(16..=3840).contains(&h) {
            return Err(CodecError::Size(w, h));
        }
        let source = RgbSliceU8::new(coded.as_raw(), (w as usize, h as usize));
        let yuv = match &mut self.yuv {
            Some(yuv) if yuv.dimensions() == (w as usize, h as usize) => {
                yuv.read_rgb8(source);
                yuv
            }
            slot => slot.insert(YUVBuffer::from_rgb8_source(source)),
        };
        // Before the first frame the encoder is not set up yet, and the
        // first frame is a keyframe anyway.
        if self.keyframe_requested && self.frames > 0 {
            self.inner.force_intra_frame();
        }
        self.keyframe_requested = false;
        let rate = self.settings.frame_rate_hz.max(1.0) as f64;
        let stamp = Timestamp::from_millis((self.frames as f64 * 1000.0 / rate) as u64);
        self.frames += 1;
        let stream = self
            .inner
            .encode_at(&*yuv, stamp)
            .map_err(CodecError::openh264("encode"))?;
        let keyframe = matches!(stream.frame_type(), FrameType::IDR | FrameType::I);
        let annex_b = stream.to_vec();
        if matches!(stream.frame_type(), FrameType::Skip) || annex_b.is_empty() {
            return Ok(None);
        }
        Ok(Some(EncodedFrame {
            annex_b,
            keyframe,
            coded_width_px: w,
            coded_height_px: h,
        }))
    }
}

/// Whether an Annex-B stream holds an IDR slice (NAL unit type 5).
pub fn contains_idr(annex_b: &[u8]) -> bool {
    annex_b
        .windows(4)
        .any(|w| w[0] == 0 && w[1] == 0 && w[2] == 1 && w[3] & 0x1f == 5)
}

/// A camera's H.264 decoder: one frame's bytes in, its picture out at once
/// (no frame held back). After corrupt input, or when told of a lost
/// frame ([`Decoder::frame_lost`]), it drops frames until a keyframe
/// comes, starting that one on a fresh decoder, so the picture never
/// shows a frame predicted from a missing one.
pub struct Decoder {
    inner: H264Decoder,
    awaiting_keyframe: bool,
    /// The decoder saw bad input: replaced before the next keyframe.
    stale: bool,
}

fn new_h264_decoder() -> Result<H264Decoder, CodecError> {
    H264Decoder::with_api_config(OpenH264API::from_source(), DecoderConfig::new())
        .map_err(CodecError::openh264("decoder setup"))
}

impl Decoder {
    pub fn new() -> Result<Self, CodecError> {
        Ok(Self {
            inner: new_h264_decoder()?,
            awaiting_keyframe: true,
            stale: false,
        })
    }

    /// The transport saw a frame go missing: deltas are useless until the
    /// next keyframe (which the transport should now ask for).
    pub fn frame_lost(&mut self) {
        self.awaiting_keyframe = true;
    }

    /// Whether the decoder drops frames until a keyframe: the transport's
    /// cue to request one.
    pub fn awaiting_keyframe(&self) -> bool {
        self.awaiting_keyframe
    }

    /// Decodes one frame to RGB at its coded size. `Ok(None)`: nothing to
    /// show (waiting for a keyframe, or the bytes held no picture).
    pub fn decode(&mut self, annex_b: &[u8]) -> Result<Option<RgbImage>, CodecError> {
        self.decode_with(annex_b, |yuv, (w, h)| {
            let mut rgb = vec![0u8; w * h * 3];
            yuv.write_rgb8(&mut rgb);
            RgbImage::from_raw(w as u32, h as u32, rgb)
        })
    }

    /// [`Decoder::decode`] to RGBA (opaque), as the compositor's textures are.
    pub fn decode_rgba(&mut self, annex_b: &[u8]) -> Result<Option<RgbaImage>, CodecError> {
        self.decode_with(annex_b, |yuv, (w, h)| {
            let mut rgba = vec![0u8; w * h * 4];
            yuv.write_rgba8(&mut rgba);
            RgbaImage::from_raw(w as u32, h as u32, rgba)
        })
    }

    fn decode_with<T>(
        &mut self,
        annex_b: &[u8],
        convert: impl FnOnce(&DecodedYUV<'_>, (usize, usize)) -> Option<T>,
    ) -> Result<Option<T>, CodecError> {
        if self.awaiting_keyframe {
            if !contains_idr(annex_b) {
                return Ok(None);
            }
            if self.stale {
                self.inner = new_h264_decoder()?;
                self.stale = false;
            }
        }
        let inner = &mut self.inner;
        // The wrapper asserts on formats and sizes; whatever a peer sends
        // must not take the viewer down with it.
        let outcome = catch_unwind(AssertUnwindSafe(|| match inner.decode(annex_b) {
            Ok(Some(yuv)) => {
                let (w, h) = yuv.dimensions();
                Ok((w > 0 && h > 0).then(|| convert(&yuv, (w, h))).flatten())
            }
            Ok(None) => Ok(None),
            Err(e) => Err(CodecError::OpenH264 {
                what: "decode",
                source: e,
            }),
        }));
        let result = outcome.unwrap_or(Err(CodecError::DecoderPanicked));
        match &result {
            Ok(Some(_)) => self.awaiting_keyframe = false,
            Ok(None) => {}
            Err(_) => {
                self.awaiting_keyframe = true;
                self.stale = true;
            }
        }
        result
    }
}
