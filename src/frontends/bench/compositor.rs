//! `gazexr bench compositor`: what one stereo frame of the compositor
//! costs against the cheapest thing that draws the same pixels, and what a
//! camera upload costs against copying its bytes in memory.
//!
//! All in one process, on one device, each timing waiting for the GPU to
//! finish (`Gpu::wait_idle`), medians over the timed frames. Measurement
//! only: no assertions on speed live here or in tests.

use std::fmt;
use std::hint::black_box;
use std::time::{Duration, Instant};

use glam::DAffine3;

use crate::config::Config;
use gazexr_core::{CameraIntrinsics, JointAngles, Stereo};
use gazexr_render::compositor::{
    camera_quads, headset_views, Compositor, CompositorError, Frame, Layout, OffscreenTarget,
    QuadLayer, RenderTarget, Space, TextureId, View,
};
use gazexr_render::gpu::{Gpu, GpuError};

#[derive(Debug, Clone)]
pub struct BenchParams {
    pub(crate) config: Config,
    /// Timed repetitions of each measurement (after two untimed ones).
    pub(crate) frames: u32,
}

impl BenchParams {
    pub fn from_config(config: &Config, frames: u32) -> Self {
        Self {
            config: config.clone(),
            frames: frames.max(1),
        }
    }
}

/// Median seconds of each measured step.
#[derive(Debug, Clone)]
pub struct BenchReport {
    pub(crate) adapter: String,
    pub(crate) eye_size_px: (u32, u32),
    pub(crate) camera_sizes_px: Stereo<(u32, u32)>,
    pub(crate) frames: u32,
    /// Both camera textures uploaded, then both views composited.
    pub(crate) frame_s: f64,
    /// Both views composited (each shows its own camera quad).
    pub(crate) composite_s: f64,
    /// A bare full-screen textured blit into both views.
    pub(crate) blit_s: f64,
    /// Both camera images through `update_texture`, to GPU completion.
    pub(crate) upload_s: f64,
    /// `memcpy` of the same bytes into a preallocated buffer.
    pub(crate) memcpy_s: f64,
    pub(crate) upload_bytes: usize,
}

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Gpu(#[from] GpuError),
    #[error(transparent)]
    Compositor(#[from] CompositorError),
}

fn median_s(mut samples: Vec<Duration>) -> f64 {
    samples.sort();
    samples
        .get(samples.len() / 2)
        .map_or(0.0, Duration::as_secs_f64)
}

/// Times `step` `frames` times after two warm-up runs.
fn time<E>(frames: u32, mut step: impl FnMut() -> Result<(), E>) -> Result<f64, E> {
    for _ in 0..2 {
        step()?;
    }
    let mut samples = Vec::with_capacity(frames as usize);
    for _ in 0..frames {
        let start = Instant::now();
        step()?;
        samples.push(start.elapsed());
    }
    Ok(median_s(samples))
}

/// What the compositor benchmark draws: two camera-sized textures with
/// their images, the quads posed at fixed angles, and the targets.
struct BenchScene {
    compositor: Compositor,
    target: OffscreenTarget,
    views: Stereo<View>,
    layers: [QuadLayer; 2],
    textures: Stereo<TextureId>,
    /// One image per camera texture (left, right).
    images: [Vec<u8>; 2],
    blit_source: TextureId,
    eye_size_px: (u32, u32),
    camera_sizes_px: Stereo<(u32, u32)>,
}

impl BenchScene {
    fn new(gpu: &Gpu, config: &Config) -> Result<Self, BenchError> {
        let rig = config.rig();
        let views = headset_views(&config.headset.optics());
        let (eye_w, eye_h) = (config.headset.width_px, config.headset.height_px);
        let mut compositor = Compositor::new(gpu);
        let target = OffscreenTarget::new(gpu, eye_w, eye_h, Layout::PerEye);
        let size = |c: &CameraIntrinsics| (c.width_px, c.height_px);
        let camera_sizes_px = rig.cameras.map(|_, c| size(c));
        let sizes = [camera_sizes_px.left, camera_sizes_px.right];
        let [left, right] = sizes;
        let textures = Stereo::new(
            compositor.create_texture(left.0, left.1, "bench-camera")?,
            compositor.create_texture(right.0, right.1, "bench-camera")?,
        );
        // A non-trivial image so nothing can be compressed away.
        let images = sizes.map(|(w, h)| {
            (0..4 * w as usize * h as usize)
                .map(|i| (i * 7 % 251) as u8)
                .collect::<Vec<u8>>()
        });
        let blit_source = compositor.create_texture(eye_w, eye_h, "bench-blit-source")?;
        let angles = JointAngles::new(5.0, -10.0, 3.0).to_eye_angles();
        let quads = camera_quads(&rig, &Stereo::new(angles, angles), &textures, Space::View);
        Ok(Self {
            compositor,
            target,
            views,
            layers: [quads.left, quads.right],
            textures,
            images,
            blit_source,
            eye_size_px: (eye_w, eye_h),
            camera_sizes_px,
        })
    }

    fn upload(&self) -> Result<(), CompositorError> {
        self.compositor
            .update_texture(self.textures.left, &self.images[0])?;
        self.compositor
            .update_texture(self.textures.right, &self.images[1])?;
        Ok(())
    }

    fn render(&mut self) -> Result<(), CompositorError> {
        let frame = Frame {
            views: &self.views,
            layers: &self.layers,
            headset_from_local: DAffine3::IDENTITY,
        };
        self.compositor.render(&mut self.target, &frame)?;
        Ok(())
    }

    /// A bare blit of one texture into the target, for comparison.
    fn blit(&mut self, gpu: &Gpu) -> Result<(), BenchError> {
        let surfaces = self.target.begin_frame().map_err(CompositorError::from)?;
        let mut encoder = gpu
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("bench-blit"),
            });
        self.compositor.encode_blit(
            &mut encoder,
            self.target.format(),
            &surfaces,
            self.blit_source,
        )?;
        gpu.queue.submit([encoder.finish()]);
        Ok(())
    }
}

pub fn bench_compositor(gpu: &Gpu, params: &BenchParams) -> Result<BenchReport, BenchError> {
    let mut scene = BenchScene::new(gpu, &params.config)?;
    let frames = params.frames;
    let frame_s = time(frames, || -> Result<(), BenchError> {
        scene.upload()?;
        scene.render()?;
        gpu.wait_idle()?;
        Ok(())
    })?;
    let composite_s = time(frames, || -> Result<(), BenchError> {
        scene.render()?;
        gpu.wait_idle()?;
        Ok(())
    })?;
    let blit_s = time(frames, || -> Result<(), BenchError> {
        scene.blit(gpu)?;
        gpu.wait_idle()?;
        Ok(())
    })?;
    let upload_s = time(frames, || -> Result<(), BenchError> {
        scene.upload()?;
        gpu.queue.submit([]);
        gpu.wait_idle()?;
        Ok(())
    })?;
    let images = &scene.images;
    let upload_bytes = images.iter().map(Vec::len).sum();
    let mut sinks: Vec<Vec<u8>> = images.iter().map(|i| vec![0u8; i.len()]).collect();
    let memcpy_s = time(frames, || -> Result<(), BenchError> {
        for (sink, image) in sinks.iter_mut().zip(images) {
            sink.copy_from_slice(black_box(image));
            black_box(&sink);
        }
        Ok(())
    })?;
    Ok(BenchReport {
        adapter: gpu.describe(),
        eye_size_px: scene.eye_size_px,
        camera_sizes_px: scene.camera_sizes_px,
        frames,
        frame_s,
        composite_s,
        blit_s,
        upload_s,
        memcpy_s,
        upload_bytes,
    })
}

impl fmt::Display for BenchReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let ms = |s: f64| s * 1e3;
        let ratio = |a: f64, b: f64| if b > 0.0 { a / b } else { f64::NAN };
        let (w, h) = self.eye_size_px;
        writeln!(f, "compositor bench on {}", self.adapter)?;
        writeln!(
            f,
            "stereo frame 2x{w}x{h}, cameras {}x{} + {}x{} updated every frame, median of {} frames",
            self.camera_sizes_px.left.0,
            self.camera_sizes_px.left.1,
            self.camera_sizes_px.right.0,
            self.camera_sizes_px.right.1,
            self.frames
        )?;
        writeln!(f, "  upload + composite      {:9.3} ms", ms(self.frame_s))?;
        writeln!(
            f,
            "  composite (1 quad/eye)  {:9.3} ms",
            ms(self.composite_s)
        )?;
        writeln!(f, "  bare full-screen blit   {:9.3} ms", ms(self.blit_s))?;
        writeln!(
            f,
            "  camera upload           {:9.3} ms  ({:.1} MiB)",
            ms(self.upload_s),
            self.upload_bytes as f64 / 1048576.0
        )?;
        writeln!(f, "  memcpy of same bytes    {:9.3} ms", ms(self.memcpy_s))?;
        writeln!(
            f,
            "  composite / blit        {:9.2}",
            ratio(self.composite_s, self.blit_s)
        )?;
        write!(
            f,
            "  upload / memcpy         {:9.2}",
            ratio(self.upload_s, self.memcpy_s)
        )
    }
}
