//! The preview's render targets: the window surface (the compositor's
//! second [`RenderTarget`]) and a window-sized off-screen texture that the
//! same frame is rendered into for a screenshot.
//!
//! Both lay the eye views out with [`super::mapping::eye_viewports`]; they
//! draw nothing themselves and know nothing of robots or gaze.

use image::RgbaImage;

use gazexr_core::Eye;
use gazexr_render::compositor::{
    Readback, RenderTarget, TargetError, TargetFrame, TargetPass, ViewportPx, TARGET_FORMAT,
};
use gazexr_render::gpu::Gpu;

/// A winit window's wgpu surface, configured for Fifo (the display's rate).
pub(crate) struct WindowTarget {
    gpu: Gpu,
    surface: wgpu::Surface<'static>,
    config: wgpu::SurfaceConfiguration,
    eyes: Vec<(Eye, ViewportPx)>,
    current: Option<wgpu::SurfaceTexture>,
    reconfigure: bool,
}

impl WindowTarget {
    /// Configures `surface` at `width × height` physical pixels, with an
    /// sRGB format when the surface offers one.
    pub(crate) fn new(
        gpu: &Gpu,
        surface: wgpu::Surface<'static>,
        width: u32,
        height: u32,
    ) -> Result<Self, TargetError> {
        let caps = surface.get_capabilities(&gpu.adapter);
        let format = caps
            .formats
            .iter()
            .copied()
            .find(|f| f.is_srgb())
            .or_else(|| caps.formats.first().copied())
            .ok_or_else(|| TargetError::Other("the window surface offers no format".into()))?;
        let mut config = surface
            .get_default_config(&gpu.adapter, width.max(1), height.max(1))
            .ok_or_else(|| {
                TargetError::Other("the adapter cannot present to this window".into())
            })?;
        config.format = format;
        config.present_mode = wgpu::PresentMode::Fifo;
        config.desired_maximum_frame_latency = 2;
        let target = Self {
            gpu: gpu.clone(),
            surface,
            config,
            eyes: Vec::new(),
            current: None,
            reconfigure: false,
        };
        if width > 0 && height > 0 {
            target.surface.configure(&gpu.device, &target.config);
        }
        Ok(target)
    }

    /// The new inner size of the window (physical pixels); a zero size
    /// (minimised) keeps the old configuration.
    pub(crate) fn resize(&mut self, width: u32, height: u32) {
        if width == 0 || height == 0 {
            return;
        }
        self.config.width = width;
        self.config.height = height;
        self.surface.configure(&self.gpu.device, &self.config);
    }

    pub(crate) fn size(&self) -> (u32, u32) {
        (self.config.width, self.config.height)
    }

    /// Where the next frames draw each eye.
    pub(crate) fn set_eyes(&mut self, eyes: Vec<(Eye, ViewportPx)>) {
        self.eyes = eyes;
    }

    fn acquire(&mut self) -> Result<Option<wgpu::SurfaceTexture>, TargetError> {
        use wgpu::CurrentSurfaceTexture as C;
        if std::mem::take(&mut self.reconfigure) {
            self.surface.configure(&self.gpu.device, &self.config);
        }
        for _ in 0..2 {
            match self.surface.get_current_texture() {
                C::Success(t) => return Ok(Some(t)),
                C::Suboptimal(t) => {
                    // Use it, and reconfigure before the next frame.
                    self.reconfigure = true;
                    return Ok(Some(t));
                }
                C::Outdated | C::Lost => self.surface.configure(&self.gpu.device, &self.config),
                C::Timeout | C::Occluded => return Ok(None),
                C::Validation => {
                    return Err(TargetError::Lost(
                        "the window surface raised a validation error".into(),
                    ))
                }
            }
        }
        Ok(None)
    }
}

impl RenderTarget for WindowTarget {
    fn format(&self) -> wgpu::TextureFormat {
        self.config.format
    }

    /// A frame with no passes when no surface texture could be had now
    /// (occluded, timed out): the caller draws nothing and tries again.
    fn begin_frame(&mut self) -> Result<TargetFrame, TargetError> {
        self.current = None;
        let Some(texture) = self.acquire()? else {
            return Ok(TargetFrame { passes: Vec::new() });
        };
        let view = texture
            .texture
            .create_view(&wgpu::TextureViewDescriptor::default());
        self.current = Some(texture);
        Ok(TargetFrame {
            passes: vec![TargetPass {
                view,
                eyes: self.eyes.clone(),
            }],
        })
    }

    fn end_frame(&mut self) -> Result<(), TargetError> {
        if let Some(texture) = self.current.take() {
            self.gpu.queue.present(texture);
        }
        Ok(())
    }
}

/// An off-screen texture the size of the window with the same eye layout,
/// read back into an image (the screenshot of a frame).
pub(crate) struct ScreenshotTarget {
    gpu: Gpu,
    texture: wgpu::Texture,
    eyes: Vec<(Eye, ViewportPx)>,
    readback: Readback,
}

impl ScreenshotTarget {
    pub(crate) fn new(gpu: &Gpu, width: u32, height: u32, eyes: Vec<(Eye, ViewportPx)>) -> Self {
        let texture = gpu.device.create_texture(&wgpu::TextureDescriptor {
            label: Some("screenshot"),
            size: wgpu::Extent3d {
                width: width.max(1),
                height: height.max(1),
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: TARGET_FORMAT,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        Self {
            gpu: gpu.clone(),
            texture,
            eyes,
            readback: Readback::default(),
        }
    }

    /// The whole texture as an image (waits for the GPU).
    pub(crate) fn read(&mut self) -> Result<RgbaImage, TargetError> {
        let size = self.texture.size();
        Ok(self.readback.read(
            &self.gpu,
            &self.texture,
            ViewportPx {
                x: 0,
                y: 0,
                width: size.width,
                height: size.height,
            },
        )?)
    }
}

impl RenderTarget for ScreenshotTarget {
    fn format(&self) -> wgpu::TextureFormat {
        TARGET_FORMAT
    }

    fn begin_frame(&mut self) -> Result<TargetFrame, TargetError> {
        Ok(TargetFrame {
            passes: vec![TargetPass {
                view: self
                    .texture
                    .create_view(&wgpu::TextureViewDescriptor::default()),
                eyes: self.eyes.clone(),
            }],
        })
    }

    fn end_frame(&mut self) -> Result<(), TargetError> {
        Ok(())
    }
}
