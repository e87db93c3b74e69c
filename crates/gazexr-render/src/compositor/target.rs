//! What a composited frame renders into, behind one small trait, and the
//! headless off-screen target with read-back into `image::RgbaImage`.
//!
//! A target hands the compositor, per frame, one or more colour
//! attachments, each with the eye views that go into it and where (a
//! texture per eye, or one texture with both views side by side). The
//! window surface and the OpenXR swapchain implement the same trait. This
//! module draws nothing itself.

use image::RgbaImage;

use super::layers::Eye;
use crate::gpu::{Gpu, GpuError};
use gazexr_core::Stereo;

/// The colour format every sRGB target of ours uses when it may choose.
pub const TARGET_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8UnormSrgb;

#[derive(Debug, thiserror::Error)]
pub enum TargetError {
    #[error("render target lost: {0}")]
    Lost(String),
    /// Lost through an error of the target's own (e.g. its swapchain).
    #[error("render target lost")]
    LostBy(#[source] Box<dyn std::error::Error + Send + Sync + 'static>),
    #[error("render target: {0}")]
    Other(String),
    #[error(transparent)]
    Gpu(#[from] GpuError),
}

/// A rectangle of a colour attachment, in pixels (origin top-left).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ViewportPx {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
}

/// One colour attachment and the eye views drawn into it. The whole
/// attachment is cleared once, then each eye is drawn into its viewport.
#[derive(Debug, Clone)]
pub struct TargetPass {
    pub view: wgpu::TextureView,
    pub eyes: Vec<(Eye, ViewportPx)>,
}

/// Everything one frame renders into.
#[derive(Debug, Clone)]
pub struct TargetFrame {
    pub passes: Vec<TargetPass>,
}

/// Something a composited frame renders into.
pub trait RenderTarget {
    /// The colour format of the attachments (an sRGB format).
    fn format(&self) -> wgpu::TextureFormat;
    /// The attachments for the next frame (a window acquires its surface
    /// texture here, OpenXR its swapchain images).
    fn begin_frame(&mut self) -> Result<TargetFrame, TargetError>;
    /// Called after the frame's commands were submitted (present, release).
    fn end_frame(&mut self) -> Result<(), TargetError>;
}

/// How an off-screen target lays out the two eye views.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// One texture per eye.
    PerEye,
    /// One texture, left view on the left half, right view on the right.
    SideBySide,
}

/// A headless target: textures on the GPU, read back on demand.
#[derive(Debug)]
pub struct OffscreenTarget {
    gpu: Gpu,
    layout: Layout,
    eye_width_px: u32,
    eye_height_px: u32,
    /// One per eye (PerEye) or one for both (SideBySide).
    textures: Vec<wgpu::Texture>,
    /// One view per texture, made once.
    views: Vec<wgpu::TextureView>,
    readback: Readback,
}

impl OffscreenTarget {
    pub fn new(gpu: &Gpu, eye_width_px: u32, eye_height_px: u32, layout: Layout) -> Self {
        let make = |width, label| {
            gpu.device.create_texture(&super::texture_2d(
                label,
                width,
                eye_height_px,
                TARGET_FORMAT,
                wgpu::TextureUsages::RENDER_ATTACHMENT
                    | wgpu::TextureUsages::COPY_SRC
                    | wgpu::TextureUsages::TEXTURE_BINDING,
            ))
        };
        let textures = match layout {
            Layout::PerEye => vec![
                make(eye_width_px, "offscreen-left"),
                make(eye_width_px, "offscreen-right"),
            ],
            Layout::SideBySide => vec![make(2 * eye_width_px, "offscreen-side-by-side")],
        };
        let views = textures
            .iter()
            .map(|t| t.create_view(&wgpu::TextureViewDescriptor::default()))
            .collect();
        Self {
            gpu: gpu.clone(),
            layout,
            eye_width_px,
            eye_height_px,
            textures,
            views,
            readback: Readback::default(),
        }
    }

    pub fn eye_size_px(&self) -> (u32, u32) {
        (self.eye_width_px, self.eye_height_px)
    }

    pub fn layout(&self) -> Layout {
        self.layout
    }

    /// Where eye `eye` is drawn: its texture and viewport.
    fn eye_place(&self, eye: Eye) -> (&wgpu::Texture, ViewportPx) {
        let full = ViewportPx {
            x: 0,
            y: 0,
            width: self.eye_width_px,
            height: self.eye_height_px,
        };
        match (self.layout, eye) {
            (Layout::PerEye, Eye::Left) => (&self.textures[0], full),
            (Layout::PerEye, Eye::Right) => (&self.textures[1], full),
            (Layout::SideBySide, Eye::Left) => (&self.textures[0], full),
            (Layout::SideBySide, Eye::Right) => (
                &self.textures[0],
                ViewportPx {
                    x: self.eye_width_px,
                    ..full
                },
            ),
        }
    }

    /// Reads one eye's view back (waits for the GPU).
    pub fn read_eye(&mut self, eye: Eye) -> Result<RgbaImage, TargetError> {
        let (texture, vp) = self.eye_place(eye);
        let texture = texture.clone();
        Ok(self.readback.read(&self.gpu, &texture, vp)?)
    }

    /// Both views, each eye's image.
    pub(crate) fn read_eyes(&mut self) -> Result<Stereo<RgbaImage>, TargetError> {
        Ok(Stereo::new(
            self.read_eye(Eye::Left)?,
            self.read_eye(Eye::Right)?,
        ))
    }

    /// Both views side by side in one image (left view on the left).
    pub fn read_side_by_side(&mut self) -> Result<RgbaImage, TargetError> {
        match self.layout {
            Layout::SideBySide => {
                let texture = self.textures[0].clone();
                let vp = ViewportPx {
                    x: 0,
                    y: 0,
                    width: 2 * self.eye_width_px,
                    height: self.eye_height_px,
                };
                Ok(self.readback.read(&self.gpu, &texture, vp)?)
            }
            Layout::PerEye => {
                let eyes = self.read_eyes()?;
                let mut out = RgbaImage::new(2 * self.eye_width_px, self.eye_height_px);
                image::imageops::replace(&mut out, &eyes.left, 0, 0);
                image::imageops::replace(&mut out, &eyes.right, self.eye_width_px as i64, 0);
                Ok(out)
            }
        }
    }
}

impl RenderTarget for OffscreenTarget {
    fn format(&self) -> wgpu::TextureFormat {
        TARGET_FORMAT
    }

    fn begin_frame(&mut self) -> Result<TargetFrame, TargetError> {
        let passes = match self.layout {
            Layout::PerEye => Eye::BOTH
                .iter()
                .zip(&self.views)
                .map(|(&eye, view)| TargetPass {
                    view: view.clone(),
                    eyes: vec![(eye, self.eye_place(eye).1)],
                })
                .collect(),
            Layout::SideBySide => vec![TargetPass {
                view: self.views[0].clone(),
                eyes: Eye::BOTH
                    .iter()
                    .map(|&e| (e, self.eye_place(e).1))
                    .collect(),
            }],
        };
        Ok(TargetFrame { passes })
    }

    fn end_frame(&mut self) -> Result<(), TargetError> {
        Ok(())
    }
}

/// Copies a texture region into a mappable buffer and out into an image.
/// The buffer is kept and reused while it is large enough. Rows are padded
/// to `COPY_BYTES_PER_ROW_ALIGNMENT` on the GPU side and unpadded here.
#[derive(Debug, Default)]
pub struct Readback {
    buffer: Option<wgpu::Buffer>,
}

impl Readback {
    /// Reads `region` of an RGBA8 (or sRGB RGBA8) texture. Waits for the GPU.
    pub fn read(
        &mut self,
        gpu: &Gpu,
        texture: &wgpu::Texture,
        region: ViewportPx,
    ) -> Result<RgbaImage, GpuError> {
        let row_bytes = 4 * region.width;
        let align = wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
        let padded_row_bytes = row_bytes.div_ceil(align) * align;
        let size = padded_row_bytes as u64 * region.height as u64;
        let buffer = self.buffer_of(gpu, size);
        copy_to_buffer(gpu, texture, region, &buffer, padded_row_bytes);
        let slice = buffer.slice(..size);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |result| {
            let _ = tx.send(result);
        });
        gpu.wait_idle()?;
        match rx.recv() {
            Ok(result) => result?,
            Err(_) => return Err(GpuError::Map(wgpu::BufferAsyncError)),
        }
        let mut pixels = Vec::with_capacity((row_bytes * region.height) as usize);
        {
            let mapped = slice.get_mapped_range()?;
            for row in mapped
                .chunks(padded_row_bytes as usize)
                .take(region.height as usize)
            {
                pixels.extend_from_slice(&row[..row_bytes as usize]);
            }
        }
        buffer.unmap();
        // The length is exact by construction.
        Ok(RgbaImage::from_raw(region.width, region.height, pixels)
            .unwrap_or_else(|| RgbaImage::new(region.width, region.height)))
    }

    /// The kept buffer if it holds `size` bytes, else a new one (kept).
    fn buffer_of(&mut self, gpu: &Gpu, size: u64) -> wgpu::Buffer {
        match &self.buffer {
            Some(b) if b.size() >= size => b.clone(),
            _ => {
                let b = gpu.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("readback"),
                    size,
                    usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
                    mapped_at_creation: false,
                });
                self.buffer = Some(b.clone());
                b
            }
        }
    }
}

/// Submits the copy of `region` of `texture` into `buffer`, rows
/// `padded_row_bytes` apart.
fn copy_to_buffer(
    gpu: &Gpu,
    texture: &wgpu::Texture,
    region: ViewportPx,
    buffer: &wgpu::Buffer,
    padded_row_bytes: u32,
) {
    let mut encoder = gpu
        .device
        .create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("readback"),
        });
    encoder.copy_texture_to_buffer(
        wgpu::TexelCopyTextureInfo {
            texture,
            mip_level: 0,
            origin: wgpu::Origin3d {
                x: region.x,
                y: region.y,
                z: 0,
            },
            aspect: wgpu::TextureAspect::All,
        },
        wgpu::TexelCopyBufferInfo {
            buffer,
            layout: wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(padded_row_bytes),
                rows_per_image: Some(region.height),
            },
        },
        wgpu::Extent3d {
            width: region.width,
            height: region.height,
            depth_or_array_layers: 1,
        },
    );
    gpu.queue.submit([encoder.finish()]);
}
