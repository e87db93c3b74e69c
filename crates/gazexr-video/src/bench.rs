//! `gazexr bench video`'s figures (issue #24): on real photographs panned
//! and zoomed as the eyes move, with sensor noise, two cameras side by
//! side in one run, the bits per second of raw images, MJPEG as YARP's
//! carrier codes it, and H.264 uniform, downscaled and foveated; PSNR and
//! SSIM inside the fovea and in the periphery, as the operator sees them
//! (the foveated picture unwarped with the shader's own arithmetic); and
//! encode and decode times per frame. Then the link's rows ([`link`]): the
//! foveated stream's first seconds coded again live and sent over an
//! impaired path at 0, 1 and 5 % loss (frames shown, freezes, latency).
//!
//! Fair comparison: the three H.264 rows share one target bitrate, so
//! they differ only in where the bits go (rate control holds the target;
//! the measured bitrate is reported, not assumed). MJPEG has no bitrate
//! control: it is YARP's fixed quality, and the goals compare bits and
//! foveal quality against it.
//!
//! The photographs come from a Debian package (see [`DEFAULT_PHOTO_DIR`]);
//! nothing large lives in the repository.

pub mod link;
pub mod quality;
pub mod scene;

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Instant;

use gazexr_core::fovea::{coded_size_px, radius_px, FoveaLayout, DEFAULT_FOVEA_RADIUS_DEG};
use gazexr_core::{CameraIntrinsics, Fovea, FoveaWarp};
use image::RgbImage;

use crate::codec::{
    CodecError, Decoder, Encoder, EncoderEffort, EncoderSettings, DEFAULT_BITRATE_BPS,
};
use crate::foveation::{unwarp_rgb, DEFAULT_CODED_FRACTION};
use crate::mjpeg::{decode_jpeg, encode_jpeg, Chroma, MjpegError, YARP_MJPEG_QUALITY};
use crate::seal::SealError;
use crate::transport::TransportError;
use link::{
    run_link_bench, Latency, LinkBenchConfig, LinkFrame, LinkRow, LinkSettings, FRAMES_AT_A_CUT,
};
use quality::{disc_mask, region_sums, RegionSums};
use scene::{Scene, SceneConfig, SensorNoise, StereoFrame};

/// Where the default photographs are: Debian's `lomiri-wallpapers-16.04`
/// (bookworm and later) installs them here, 2-5k px photographs under
/// CC-BY-4.0 and CC-BY-SA-4.0 (its `/usr/share/doc/.../copyright`).
pub const DEFAULT_PHOTO_DIR: &str = "/usr/share/backgrounds";
/// The Debian package of the default photographs.
pub const DEFAULT_PHOTO_PACKAGE: &str = "lomiri-wallpapers-16.04";
/// The default photographs: a forest stream (fine detail everywhere), a
/// room indoors, foliage against the sky, mountains with a path.
pub const DEFAULT_PHOTOS: [&str; 4] = [
    "life_by_Aitzol_Berasategi.jpg",
    "Wine_by_Jakkub_Mede.jpg",
    "Dragonfly_by_Bolly.jpg",
    "picosdeeuropa_by_Aitzol_Berasategi.jpg",
];

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(
        "no photograph at {path}: install the Debian package {package} \
         (apt-get install {package}) or name photographs (files or folders)"
    )]
    PhotosMissing {
        path: PathBuf,
        package: &'static str,
    },
    #[error("no photographs (.jpg, .jpeg, .png) in {0}")]
    NoPhotosIn(PathBuf),
    #[error("reading the photograph {path}: {source}")]
    Photo {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
    #[error("the bench needs at least one frame and sizes from 16 px; got {0}")]
    Config(String),
    #[error(transparent)]
    Codec(#[from] CodecError),
    #[error(transparent)]
    Mjpeg(#[from] MjpegError),
    #[error("the video link: {0}")]
    Transport(#[from] TransportError),
    #[error(transparent)]
    Seal(#[from] SealError),
    #[error("the impairment proxy: {0}")]
    Proxy(#[source] std::io::Error),
    #[error("the link bench: {0}")]
    Link(String),
    #[error("a thread of the link bench panicked")]
    ThreadPanicked,
}

/// What the bench runs.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoBenchConfig {
    /// Photographs: files, or folders whose .jpg/.jpeg/.png files are used.
    pub photos: Vec<PathBuf>,
    /// Each camera's image size.
    pub size_px: [u32; 2],
    /// The cameras' focal length (the fovea's radius in pixels).
    pub fx_px: f64,
    pub frame_rate_hz: f64,
    pub duration_s: f64,
    pub seconds_per_photo: f64,
    pub stereo_offset_px: f64,
    pub noise: SensorNoise,
    pub seed: u64,
    /// H.264's target, per camera.
    pub h264_bitrate_bps: u32,
    pub intra_period_frames: u32,
    pub effort: EncoderEffort,
    /// The coded size per axis for the downscaled and foveated rows.
    pub coded_fraction: f64,
    pub fovea_radius_deg: f64,
    /// How the fovea is coded in the foveated row that the goals read and
    /// in the link's rows; the other layout gets a row of its own.
    pub layout: FoveaLayout,
    /// Quality is measured on every this many frames (SSIM is costly).
    pub quality_every_frames: u32,
    /// Also the `image` crate's MJPEG (4:4:4), for comparison.
    pub with_full_chroma_mjpeg: bool,
    /// Seconds of the foveated stream sent live over the link per loss
    /// rate (real time, the sequence's first frames); 0: no link rows.
    pub link_seconds: f64,
    pub link: LinkSettings,
}

impl Default for VideoBenchConfig {
    fn default() -> Self {
        Self {
            photos: DEFAULT_PHOTOS
                .iter()
                .map(|p| Path::new(DEFAULT_PHOTO_DIR).join(p))
                .collect(),
            size_px: [1024, 768],
            // The iCub3's left camera (assets/icub3.json).
            fx_px: 726.4,
            frame_rate_hz: 30.0,
            duration_s: 6.0,
            seconds_per_photo: 1.5,
            stereo_offset_px: 12.0,
            noise: SensorNoise::default(),
            seed: 24,
            h264_bitrate_bps: DEFAULT_BITRATE_BPS,
            intra_period_frames: 0,
            effort: EncoderEffort::Low,
            coded_fraction: DEFAULT_CODED_FRACTION,
            fovea_radius_deg: DEFAULT_FOVEA_RADIUS_DEG,
            layout: FoveaLayout::default(),
            quality_every_frames: 3,
            with_full_chroma_mjpeg: true,
            link_seconds: 8.0,
            link: LinkSettings::default(),
        }
    }
}

/// A quality figure pair for one region.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quality {
    /// PSNR over RGB of the pooled squared error of all measured frames.
    pub psnr_db: f64,
    /// Mean SSIM (luma) over the region's pixels of all measured frames.
    pub ssim: f64,
}

/// Per-frame times of one camera's frames, in milliseconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timing {
    pub mean_ms: f64,
    pub p95_ms: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RowKind {
    Raw,
    MjpegYarp,
    MjpegFullChroma,
    H264Uniform,
    H264Downscaled,
    /// Foveated in the bench's layout (the link's, the goals').
    H264Foveated,
    /// Foveated in the other layout, to compare.
    H264FoveatedOtherLayout,
}

#[derive(Debug, Clone, PartialEq)]
pub struct VideoBenchRow {
    pub kind: RowKind,
    pub name: String,
    /// Both cameras together.
    pub bitrate_bps: f64,
    pub keyframes: u32,
    /// `None` for raw images (lossless).
    pub fovea: Option<Quality>,
    pub periphery: Option<Quality>,
    pub encode: Option<Timing>,
    pub decode: Option<Timing>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct VideoBenchReport {
    pub photos: Vec<PathBuf>,
    pub size_px: [u32; 2],
    pub coded_size_px: [u32; 2],
    pub frame_rate_hz: f64,
    pub frames_per_camera: u32,
    pub fovea_radius_px: f64,
    pub h264_bitrate_bps: u32,
    pub rows: Vec<VideoBenchRow>,
    /// The link's settings and its rows, one per loss rate (none without
    /// link seconds).
    pub link: LinkSettings,
    pub link_rows: Vec<LinkRow>,
}

/// How a lane resamples the camera image before coding it.
#[derive(Debug, Clone, Copy)]
enum LaneWarp {
    /// A plain downscale to this size.
    Downscale([u32; 2]),
    /// Foveated in this layout, the base at this share of each axis.
    Foveated(FoveaLayout, f64),
}

/// One coding path under test, both cameras.
struct Lane {
    kind: RowKind,
    name: String,
    h264: Option<[(Encoder, Decoder); 2]>,
    /// `None` codes the camera image as it is.
    warp: Option<LaneWarp>,
    bytes: u64,
    keyframes: u32,
    encode_ms: Vec<f64>,
    decode_ms: Vec<f64>,
    regions: [RegionSums; 2],
}

impl Lane {
    fn mjpeg(kind: RowKind, name: &str) -> Self {
        Self::new(kind, name, None, None)
    }

    fn h264(
        kind: RowKind,
        name: &str,
        settings: EncoderSettings,
        warp: Option<LaneWarp>,
    ) -> Result<Self, CodecError> {
        let pair = || -> Result<(Encoder, Decoder), CodecError> {
            Ok((Encoder::new(settings)?, Decoder::new()?))
        };
        Ok(Self::new(kind, name, Some([pair()?, pair()?]), warp))
    }

    fn new(
        kind: RowKind,
        name: &str,
        h264: Option<[(Encoder, Decoder); 2]>,
        warp: Option<LaneWarp>,
    ) -> Self {
        Self {
            kind,
            name: name.to_string(),
            h264,
            warp,
            bytes: 0,
            keyframes: 0,
            encode_ms: Vec::new(),
            decode_ms: Vec::new(),
            regions: [RegionSums::default(); 2],
        }
    }

    /// Codes camera `camera`'s `image` with its fovea and, when `masks`
    /// are given, measures what the operator would see.
    fn code(
        &mut self,
        camera: usize,
        image: &RgbImage,
        fovea: &Fovea,
        masks: Option<[&[bool]; 2]>,
    ) -> Result<(), BenchError> {
        let size = [image.width(), image.height()];
        let started = Instant::now();
        let (shown, bytes) = match &mut self.h264 {
            None => {
                let chroma = match self.kind {
                    RowKind::MjpegFullChroma => Chroma::Full444,
                    _ => Chroma::Subsampled420,
                };
                let bytes = encode_jpeg(image, YARP_MJPEG_QUALITY, chroma)?;
                let coded = Instant::now();
                let shown = decode_jpeg(&bytes)?;
                self.encode_ms.push(ms(coded - started));
                self.decode_ms.push(ms(coded.elapsed()));
                self.keyframes += 1;
                (Some(shown), bytes.len())
            }
            Some(pairs) => {
                let (encoder, decoder) = &mut pairs[camera];
                let warp = self.warp.map(|warp| match warp {
                    LaneWarp::Downscale(coded) => {
                        FoveaWarp::new(size, coded, fovea.to_f32().0, 0.0)
                    }
                    LaneWarp::Foveated(layout, fraction) => {
                        FoveaWarp::for_fovea(layout, size, fraction, fovea)
                    }
                });
                let frame = encoder.encode(image, warp.as_ref())?;
                let coded = Instant::now();
                let Some(frame) = frame else {
                    self.encode_ms.push(ms(coded - started));
                    return Ok(());
                };
                let decoded = decoder.decode(&frame.annex_b)?;
                self.encode_ms.push(ms(coded - started));
                self.decode_ms.push(ms(coded.elapsed()));
                self.keyframes += u32::from(frame.keyframe);
                let shown = match (decoded, masks.is_some(), warp) {
                    (Some(d), true, Some(w)) => Some(unwarp_rgb(&d, &w.shader_params(), size)),
                    (d, _, _) => d,
                };
                (shown, frame.annex_b.len())
            }
        };
        self.bytes += bytes as u64;
        if let (Some(masks), Some(shown)) = (masks, shown) {
            let sums = region_sums(image, &shown, &masks);
            for (total, s) in self.regions.iter_mut().zip(sums) {
                total.squared_error += s.squared_error;
                total.samples += s.samples;
                total.ssim += s.ssim;
                total.pixels += s.pixels;
            }
        }
        Ok(())
    }

    fn row(&self, duration_s: f64) -> VideoBenchRow {
        let quality = |r: &RegionSums| Quality {
            psnr_db: r.psnr_db(),
            ssim: r.mean_ssim(),
        };
        VideoBenchRow {
            kind: self.kind,
            name: self.name.clone(),
            bitrate_bps: self.bytes as f64 * 8.0 / duration_s,
            keyframes: self.keyframes,
            fovea: Some(quality(&self.regions[0])),
            periphery: Some(quality(&self.regions[1])),
            encode: timing(&self.encode_ms),
            decode: timing(&self.decode_ms),
        }
    }
}

fn ms(d: std::time::Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// Mean and 95th percentile (nearest rank).
fn timing(samples_ms: &[f64]) -> Option<Timing> {
    if samples_ms.is_empty() {
        return None;
    }
    let mut sorted = samples_ms.to_vec();
    sorted.sort_by(f64::total_cmp);
    let rank = ((0.95 * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    Some(Timing {
        mean_ms: sorted.iter().sum::<f64>() / sorted.len() as f64,
        p95_ms: sorted[rank - 1],
    })
}

/// The photograph files `photos` names (files, and the image files of
/// folders, sorted), each checked to exist.
pub fn resolve_photos(photos: &[PathBuf]) -> Result<Vec<PathBuf>, BenchError> {
    let missing = |path: &Path| BenchError::PhotosMissing {
        path: path.to_path_buf(),
        package: DEFAULT_PHOTO_PACKAGE,
    };
    if photos.is_empty() {
        return Err(missing(Path::new(DEFAULT_PHOTO_DIR)));
    }
    let mut files = Vec::new();
    for path in photos {
        if path.is_dir() {
            let mut found: Vec<PathBuf> = std::fs::read_dir(path)
                .map_err(|_| missing(path))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                        matches!(e.to_ascii_lowercase().as_str(), "jpg" | "jpeg" | "png")
                    })
                })
                .collect();
            if found.is_empty() {
                return Err(BenchError::NoPhotosIn(path.clone()));
            }
            found.sort();
            files.extend(found);
        } else if path.is_file() {
            files.push(path.clone());
        } else {
            return Err(missing(path));
        }
    }
    Ok(files)
}

/// Runs the bench; progress goes to the log (`info`).
pub fn run_video_bench(config: &VideoBenchConfig) -> Result<VideoBenchReport, BenchError> {
    let [w, h] = config.size_px;
    let frames = frame_count(config)?;
    let paths = resolve_photos(&config.photos)?;
    log::info!("video bench: reading {} photographs", paths.len());
    let photos = read_photos(&paths)?;
    let mut scene = Scene::new(&photos, scene_config(config));
    let camera = CameraIntrinsics::centred(w, h, config.fx_px, config.fx_px);
    let fovea_radius_px = radius_px(&camera, config.fovea_radius_deg);
    let coded = coded_size_px(config.size_px, config.coded_fraction);
    let mut lanes = lanes(config, coded, fovea_radius_px)?;
    log::info!(
        "video bench: {frames} frames per camera, {w}×{h} px at {} Hz, H.264 at {:.2} Mbit/s \
         per camera, coded {}×{} px, fovea {:.1} px ({}°)",
        config.frame_rate_hz,
        config.h264_bitrate_bps as f64 / 1e6,
        coded[0],
        coded[1],
        fovea_radius_px,
        config.fovea_radius_deg
    );
    let every = config.quality_every_frames.max(1);
    let progress_every = config.frame_rate_hz.round().max(1.0) as u32;
    // The link sends the sequence's first frames again, live: kept as they
    // are coded here (1024×768, 2.4 MB an image).
    let link_frames_wanted = link_frames_wanted(config);
    let mut link_frames = Vec::with_capacity(link_frames_wanted);
    let foveas = |gaze_px: &[glam::DVec2; 2]| {
        gaze_px.map(|gaze| Fovea::at_pixel(&camera, Some(gaze), fovea_radius_px))
    };
    for k in 0..frames {
        let frame = scene.next_frame();
        let fovea = foveas(&frame.gaze_px);
        code_both_cameras(&mut lanes, &frame, &fovea, k % every == 0)?;
        if link_frames.len() < link_frames_wanted {
            link_frames.push(LinkFrame::of(frame, fovea));
        }
        if (k + 1) % progress_every == 0 || k + 1 == frames {
            log::info!(
                "video bench: {:.1} of {:.1} s coded",
                (k + 1) as f64 / config.frame_rate_hz,
                frames as f64 / config.frame_rate_hz
            );
        }
    }
    while link_frames.len() < link_frames_wanted {
        let frame = scene.next_frame();
        let fovea = foveas(&frame.gaze_px);
        link_frames.push(LinkFrame::of(frame, fovea));
    }
    let link_rows = link_rows(config, &link_frames)?;
    drop(link_frames);
    let duration_s = frames as f64 / config.frame_rate_hz;
    let mut rows = vec![raw_row(config, frames)];
    rows.extend(lanes.iter().map(|l| l.row(duration_s)));
    Ok(VideoBenchReport {
        photos: paths,
        size_px: config.size_px,
        coded_size_px: config.layout.coded_size_px(
            config.size_px,
            config.coded_fraction,
            fovea_radius_px as f32,
        ),
        frame_rate_hz: config.frame_rate_hz,
        frames_per_camera: frames,
        fovea_radius_px,
        h264_bitrate_bps: config.h264_bitrate_bps,
        rows,
        link: config.link.clone(),
        link_rows,
    })
}

/// The frames per camera the codec rows code; refused for a run of none
/// or an image H.264 cannot code.
fn frame_count(config: &VideoBenchConfig) -> Result<u32, BenchError> {
    let [w, h] = config.size_px;
    let frames = (config.duration_s * config.frame_rate_hz).round();
    if frames.is_nan() || frames < 1.0 || w < 16 || h < 16 || w % 2 != 0 || h % 2 != 0 {
        return Err(BenchError::Config(format!(
            "{w}×{h} px for {} s at {} Hz",
            config.duration_s, config.frame_rate_hz
        )));
    }
    Ok(frames as u32)
}

/// Both cameras' images of `frame` through every lane, the quality
/// inside and outside each camera's fovea measured when `measure`.
fn code_both_cameras(
    lanes: &mut [Lane],
    frame: &StereoFrame,
    fovea: &[Fovea; 2],
    measure: bool,
) -> Result<(), BenchError> {
    for (camera_index, image) in frame.images.iter().enumerate() {
        let fovea = &fovea[camera_index];
        let masks = measure.then(|| {
            let size = [image.width(), image.height()];
            let inside = disc_mask(size, fovea.centre_px.to_array(), fovea.radius_px);
            let outside: Vec<bool> = inside.iter().map(|m| !m).collect();
            (inside, outside)
        });
        let masks = masks.as_ref().map(|(i, o)| [i.as_slice(), o.as_slice()]);
        for lane in lanes.iter_mut() {
            lane.code(camera_index, image, fovea, masks)?;
        }
    }
    Ok(())
}

/// The camera sequence's settings: the eyes as gazexr's controller moves
/// them (gain 2/s, 20°/s at most).
fn scene_config(config: &VideoBenchConfig) -> SceneConfig {
    SceneConfig {
        size_px: config.size_px,
        frame_rate_hz: config.frame_rate_hz,
        seconds_per_photo: config.seconds_per_photo,
        stereo_offset_px: config.stereo_offset_px,
        eye_gain_per_s: 2.0,
        eye_max_speed_px_s: config.fx_px * 20f64.to_radians(),
        noise: config.noise,
        seed: config.seed,
    }
}

/// Frames the link's rows send: none without a link row.
fn link_frames_wanted(config: &VideoBenchConfig) -> usize {
    let link = &config.link;
    let rows = link.loss_fractions.len() + link.keyframe_only_loss_fractions.len();
    if config.link_seconds > 0.0 && rows > 0 {
        (config.link_seconds * config.frame_rate_hz)
            .round()
            .max(1.0) as usize
    } else {
        0
    }
}

/// The photographs, in RGB.
fn read_photos(paths: &[PathBuf]) -> Result<Vec<RgbImage>, BenchError> {
    paths
        .iter()
        .map(|path| {
            image::open(path)
                .map(|i| i.to_rgb8())
                .map_err(|source| BenchError::Photo {
                    path: path.clone(),
                    source,
                })
        })
        .collect()
}

/// The link's rows over `frames` (none without frames).
fn link_rows(config: &VideoBenchConfig, frames: &[LinkFrame]) -> Result<Vec<LinkRow>, BenchError> {
    if frames.is_empty() {
        return Ok(Vec::new());
    }
    let link = LinkBenchConfig {
        settings: config.link.clone(),
        encoder: h264_settings(config),
        layout: config.layout,
        coded_fraction: config.coded_fraction,
        frame_rate_hz: config.frame_rate_hz,
        seed: config.seed,
    };
    run_link_bench(frames, &link)
}

/// Two uncoded RGB cameras: every frame its own keyframe.
fn raw_row(config: &VideoBenchConfig, frames: u32) -> VideoBenchRow {
    let [w, h] = config.size_px;
    VideoBenchRow {
        kind: RowKind::Raw,
        name: "raw RGB".to_string(),
        bitrate_bps: 2.0 * (w as f64 * h as f64 * 24.0) * config.frame_rate_hz,
        keyframes: 2 * frames,
        fovea: None,
        periphery: None,
        encode: None,
        decode: None,
    }
}

/// Every H.264 row's encoder settings (and the link's).
fn h264_settings(config: &VideoBenchConfig) -> EncoderSettings {
    EncoderSettings {
        target_bitrate_bps: config.h264_bitrate_bps,
        frame_rate_hz: config.frame_rate_hz as f32,
        intra_period_frames: config.intra_period_frames,
        effort: config.effort,
        threads: 1,
        allow_frame_skip: false,
        scene_change_keyframes: false,
    }
}

fn lanes(
    config: &VideoBenchConfig,
    coded: [u32; 2],
    fovea_radius_px: f64,
) -> Result<Vec<Lane>, BenchError> {
    let settings = h264_settings(config);
    let [w, h] = config.size_px;
    let mut lanes = vec![Lane::mjpeg(
        RowKind::MjpegYarp,
        &format!("MJPEG q{YARP_MJPEG_QUALITY} 4:2:0 (YARP)"),
    )];
    if config.with_full_chroma_mjpeg {
        lanes.push(Lane::mjpeg(
            RowKind::MjpegFullChroma,
            &format!("MJPEG q{YARP_MJPEG_QUALITY} 4:4:4"),
        ));
    }
    lanes.push(Lane::h264(
        RowKind::H264Uniform,
        &format!("H.264 uniform {w}×{h}"),
        settings,
        None,
    )?);
    lanes.push(Lane::h264(
        RowKind::H264Downscaled,
        &format!("H.264 downscaled {}×{}", coded[0], coded[1]),
        settings,
        Some(LaneWarp::Downscale(coded)),
    )?);
    for (kind, layout) in [
        (RowKind::H264Foveated, config.layout),
        (RowKind::H264FoveatedOtherLayout, config.layout.other()),
    ] {
        let size = layout.coded_size_px(
            config.size_px,
            config.coded_fraction,
            fovea_radius_px as f32,
        );
        lanes.push(Lane::h264(
            kind,
            &format!("H.264 foveated {} {}×{}", layout.name(), size[0], size[1]),
            settings,
            Some(LaneWarp::Foveated(layout, config.coded_fraction)),
        )?);
    }
    Ok(lanes)
}

impl VideoBenchReport {
    pub fn row(&self, kind: RowKind) -> Option<&VideoBenchRow> {
        self.rows.iter().find(|r| r.kind == kind)
    }
}

impl fmt::Display for VideoBenchReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "Video: two cameras {}×{} px at {} Hz, {} frames each, {} photographs; \
             fovea radius {:.1} px; H.264 target {:.2} Mbit/s per camera",
            self.size_px[0],
            self.size_px[1],
            self.frame_rate_hz,
            self.frames_per_camera,
            self.photos.len(),
            self.fovea_radius_px,
            self.h264_bitrate_bps as f64 / 1e6
        )?;
        writeln!(
            f,
            "{:<30} {:>9} {:>6} {:>4} | {:>15} | {:>15} | {:>13} | {:>13}",
            "",
            "Mbit/s",
            "×MJPEG",
            "keys",
            "fovea dB / SSIM",
            "periph dB/SSIM",
            "encode ms",
            "decode ms"
        )?;
        writeln!(
            f,
            "{:<30} {:>9} {:>6} {:>4} | {:>15} | {:>15} | {:>13} | {:>13}",
            "", "(2 cams)", "", "", "", "", "mean / p95", "mean / p95"
        )?;
        let mjpeg = self.row(RowKind::MjpegYarp).map(|r| r.bitrate_bps);
        for row in &self.rows {
            let ratio = mjpeg.map_or(String::from("-"), |m| format!("{:.3}", row.bitrate_bps / m));
            let q = |q: Option<Quality>| {
                q.map_or(String::from("lossless"), |q| {
                    format!("{:5.2} / {:.3}", q.psnr_db, q.ssim)
                })
            };
            let t = |t: Option<Timing>| {
                t.map_or(String::from("-"), |t| {
                    format!("{:5.2} / {:5.2}", t.mean_ms, t.p95_ms)
                })
            };
            writeln!(
                f,
                "{:<30} {:>9.2} {:>6} {:>4} | {:>15} | {:>15} | {:>13} | {:>13}",
                row.name,
                row.bitrate_bps / 1e6,
                ratio,
                row.keyframes,
                q(row.fovea),
                q(row.periphery),
                t(row.encode),
                t(row.decode)
            )?;
        }
        self.fmt_link(f)?;
        self.fmt_goals(f)?;
        self.fmt_link_goals(f)
    }
}

impl VideoBenchReport {
    fn fmt_goals(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (Some(mjpeg), Some(foveated)) = (
            self.row(RowKind::MjpegYarp),
            self.row(RowKind::H264Foveated),
        ) else {
            return Ok(());
        };
        let ratio = foveated.bitrate_bps / mjpeg.bitrate_bps;
        writeln!(f, "Goals (issue #24):")?;
        writeln!(
            f,
            "  foveated H.264 / MJPEG bits: {ratio:.3} (goal ≤ 0.25): {}",
            verdict(ratio <= 0.25)
        )?;
        if let (Some(a), Some(b)) = (foveated.fovea, mjpeg.fovea) {
            let d = a.psnr_db - b.psnr_db;
            writeln!(
                f,
                "  foveal PSNR, foveated − MJPEG: {d:+.2} dB (goal ≥ −0.5 dB): {}",
                verdict(d >= -0.5)
            )?;
        }
        let mbps = foveated.bitrate_bps / 1e6;
        writeln!(
            f,
            "  two cameras foveated: {mbps:.2} Mbit/s (goal ≤ 4): {}",
            verdict(mbps <= 4.0)
        )?;
        if let (Some(e), Some(d)) = (foveated.encode, foveated.decode) {
            let sum = e.p95_ms + d.p95_ms;
            writeln!(
                f,
                "  encode p95 + decode p95, one camera: {sum:.1} ms (goal well under 33 ms): {}; \
                 encoding both cameras at {} Hz takes {:.2} cores",
                verdict(sum < 33.0),
                self.frame_rate_hz,
                2.0 * e.mean_ms * self.frame_rate_hz / 1e3
            )?;
        }
        Ok(())
    }
}

impl VideoBenchReport {
    /// The transport rows: one line per loss rate.
    fn fmt_link(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let Some(first) = self.link_rows.first() else {
            return Ok(());
        };
        let path = &self.link.path;
        writeln!(
            f,
            "Link: the foveated H.264 of both cameras coded live, VideoSender → impairment proxy \
             → VideoReceiver on loopback, sealed, decoded; {:.1} s per row in real time; \
             each way {:.0} ms delay + 0-{:.0} ms jitter, {} cap, {:.0} kB queue; the sender \
             {}",
            first.seconds,
            path.delay.as_secs_f64() * 1e3,
            path.jitter.as_secs_f64() * 1e3,
            path.rate_bits_s
                .map_or(String::from("no"), |r| format!("{:.1} Mbit/s", r / 1e6)),
            path.queue_bytes as f64 / 1e3,
            first
                .pace_bits_s
                .map_or(String::from("unpaced"), |r| format!(
                    "paced at {:.1} Mbit/s",
                    r / 1e6
                ))
        )?;
        write_cells(
            f,
            &[
                "loss",
                "repair",
                "frames",
                "freeze ms",
                "capture → shown ms",
                "p95 ms",
                "Mbit/s",
                "keys",
                "key requests",
                "datagrams",
                "path queue kB",
                "assem.",
            ],
        )?;
        write_cells(
            f,
            &[
                "",
                "frames",
                "sent/shown",
                "max/uncut",
                "p50 / p95 / max",
                "uncut",
                "wire",
                "sent",
                "view/robot/enc",
                "lost/sent",
                "peak/limit, drops",
                "peak",
            ],
        )?;
        for row in &self.link_rows {
            write_cells(f, &link_cells(row))?;
        }
        self.fmt_link_summary(f)
    }

    /// The link rows' counts that need no column.
    fn fmt_link_summary(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let late: u64 = self
            .link_rows
            .iter()
            .map(|r| r.total(|c| c.late_at_robot))
            .sum();
        let skipped: u64 = self.link_rows.iter().map(|r| r.skipped_at_viewer).sum();
        let repairs = self
            .link_rows
            .iter()
            .filter(|r| r.repair)
            .map(|r| {
                format!(
                    "{:.0} %: {}/{}/{}/{}",
                    r.loss_fraction * 100.0,
                    r.repair_requests,
                    r.fragments_resent,
                    r.parity_sent,
                    r.fragments_rebuilt
                )
            })
            .collect::<Vec<_>>()
            .join(", ");
        let not_shown: u64 = self.link_rows.iter().map(|r| r.decoded_not_shown).sum();
        let errors: u64 = self.link_rows.iter().map(|r| r.decode_errors).sum();
        let encode = self
            .link_rows
            .iter()
            .filter_map(|r| r.encode)
            .map(|t| format!("{:.1}/{:.1}", t.mean_ms, t.p95_ms))
            .collect::<Vec<_>>()
            .join(", ");
        writeln!(
            f,
            "  repair requests / fragments sent again / parity datagrams sent / fragments \
             rebuilt from parity: {repairs}; live warp + encode ms \
             mean/p95 per row: {encode}; ticks the robot's encoder missed: {late}; frames \
             dropped untaken at the viewer: {skipped}; decoded with a newer one, not shown: \
             {not_shown}; decode errors: {errors}"
        )
    }

    /// The transport goals, from the link rows.
    fn fmt_link_goals(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.link_rows.is_empty() {
            return Ok(());
        }
        // The goals are the default's: repair on.
        let at = |loss: f64| {
            self.link_rows
                .iter()
                .find(|r| r.repair && (r.loss_fraction - loss).abs() < 1e-9)
        };
        if let Some(row) = at(0.01) {
            let freeze = row.longest_freeze_ms();
            let uncut = row.longest_freeze_away_from_cuts_ms();
            writeln!(
                f,
                "  at 1 % loss the longest freeze: {freeze:.0} ms (goal ≤ 100 ms): {}; away from \
                 the sequence's {} photo cuts (the {FRAMES_AT_A_CUT} frames from each): \
                 {uncut:.0} ms: {}",
                verdict(freeze <= LINK_FREEZE_GOAL_MS),
                row.cuts,
                verdict(uncut <= LINK_FREEZE_GOAL_MS)
            )?;
        }
        if let Some(row) = at(0.05) {
            let freeze = row.longest_freeze_ms();
            let updating = row
                .cameras
                .iter()
                .all(|c| c.shown_after_first_loss > 0 || c.lost == 0);
            writeln!(
                f,
                "  at 5 % loss {} of {} frames shown, the longest freeze {freeze:.0} ms \
                 (goal: the picture keeps updating, no freeze ≥ 1 s): {}",
                row.total(|c| c.shown),
                row.total(|c| c.captured),
                verdict(updating && freeze < LINK_UPDATING_FREEZE_MS)
            )?;
        }
        self.fmt_latency_goal(f)?;
        // The path's queue and the frames in assembly are bounded by
        // construction; a queue that grew over the run would show as old
        // frames.
        let max_ms = self
            .link_rows
            .iter()
            .filter_map(|r| r.latency.map(|l| l.max_ms))
            .fold(0.0, f64::max);
        writeln!(
            f,
            "  no growing queue: the oldest frame shown {max_ms:.0} ms after capture \
             (goal: under {LINK_OLDEST_FRAME_GOAL_MS:.0} ms over the run): {}",
            verdict(max_ms < LINK_OLDEST_FRAME_GOAL_MS)
        )
    }

    /// The latency goal, from the rows with repair.
    fn fmt_latency_goal(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let rows: Vec<(&LinkRow, Latency)> = self
            .link_rows
            .iter()
            .filter(|r| r.repair)
            .filter_map(|r| Some((r, r.latency?)))
            .collect();
        if rows.is_empty() {
            return Ok(());
        }
        let worst = rows.iter().map(|(_, l)| l.p95_ms).fold(0.0, f64::max);
        let each = rows
            .iter()
            .map(|(r, l)| {
                let uncut = r.latency_away_from_cuts.map_or(String::new(), |u| {
                    format!(" ({:.1} away from cuts)", u.p95_ms)
                });
                format!(
                    "{:.1} ms{uncut} at {:.0} %",
                    l.p95_ms,
                    r.loss_fraction * 100.0
                )
            })
            .collect::<Vec<_>>()
            .join(", ");
        writeln!(
            f,
            "  latency p95, capture → shown (encode + send + the path + decode): {each} \
             (goal ≤ 33 ms): {}",
            verdict(worst <= LINK_LATENCY_GOAL_MS)
        )
    }
}

/// The link table's column widths.
const LINK_WIDTHS: [usize; 12] = [5, 6, 11, 9, 21, 8, 6, 4, 14, 11, 19, 6];

/// One line of the link table, each cell right-aligned in its column.
fn write_cells(f: &mut fmt::Formatter<'_>, cells: &[impl AsRef<str>]) -> fmt::Result {
    let line: Vec<String> = cells
        .iter()
        .zip(LINK_WIDTHS)
        .map(|(cell, width)| format!("{:>width$}", cell.as_ref()))
        .collect();
    writeln!(f, "{}", line.join(" | "))
}

/// A link row's cells.
fn link_cells(row: &LinkRow) -> [String; 12] {
    let latency = row.latency.map_or(String::from("-"), |l| {
        format!("{:.1} / {:.1} / {:.1}", l.p50_ms, l.p95_ms, l.max_ms)
    });
    [
        format!("{:.0}%", row.loss_fraction * 100.0),
        if row.repair {
            row.frames_repaired.to_string()
        } else {
            String::from("off")
        },
        format!("{}/{}", row.total(|c| c.sent), row.total(|c| c.shown)),
        format!(
            "{:.0}/{:.0}",
            row.longest_freeze_ms(),
            row.longest_freeze_away_from_cuts_ms()
        ),
        latency,
        row.latency_away_from_cuts
            .map_or(String::from("-"), |l| format!("{:.1}", l.p95_ms)),
        format!("{:.2}", row.wire_bitrate_bps / 1e6),
        row.total(|c| c.keyframes_sent).to_string(),
        format!(
            "{}/{}/{}",
            row.total(|c| c.keyframe_requests_sent),
            row.keyframe_requests_heard,
            row.total(|c| c.keyframes_requested_of_encoder)
        ),
        format!("{}/{}", row.datagrams_lost, row.datagrams_sent),
        format!(
            "{:.1}/{:.0}, {}",
            row.peak_queue_bytes as f64 / 1e3,
            row.queue_limit_bytes as f64 / 1e3,
            row.queue_drops
        ),
        format!("{}/{}", row.peak_frames_in_assembly, row.assembly_limit),
    ]
}

fn verdict(ok: bool) -> &'static str {
    if ok {
        "met"
    } else {
        "NOT met"
    }
}

/// The goals for the link (ms).
const LINK_FREEZE_GOAL_MS: f64 = 100.0;
const LINK_LATENCY_GOAL_MS: f64 = 33.0;
/// No frame older than this: a queue that grew for seconds would pass it.
const LINK_OLDEST_FRAME_GOAL_MS: f64 = 200.0;
/// "Keeps updating" read as: never a second without a new picture.
const LINK_UPDATING_FREEZE_MS: f64 = 1000.0;
