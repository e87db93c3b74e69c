//! A window surface as a [`RenderTarget`]: both eye views side by side, or
//! one eye full-window, in an sRGB surface format.
//!
//! The window itself (winit, events, HiDPI) belongs to the preview; this
//! only configures the surface it created, acquires a texture per frame
//! and presents it. Not exercised by the headless tests (no display there).
//!
//! Setting up: create the instance and the surface first (e.g.
//! `instance.create_surface(Arc<winit::window::Window>)`), then open the
//! device with `Gpu::with_instance(instance, backends, Some(&surface))` so
//! the adapter can present to it, then `SurfaceTarget::new`. A
//! `TargetError::Skip` from `begin_frame` means "draw the next frame
//! instead"; `TargetError::Lost` means the surface must be recreated.

use super::layers::Eye;
use super::target::{RenderTarget, TargetError, TargetFrame, TargetPass, ViewportPx};
use crate::gpu::Gpu;

/// How the eye views fill the window.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WindowLayout {
    /// Left view in the left half, right view in the right half.
    SideBySide,
    /// One eye's view over the whole window.
    OneEye(Eye),
}

pub struct SurfaceTarget {
    surface: wgpu::Surface<'static>,
    gpu: Gpu,
    config: wgpu::SurfaceConfiguration,
    layout: WindowLayout,
    current: Option<wgpu::SurfaceTexture>,
}

impl SurfaceTarget {
    /// Configures `surface` (created on `gpu.instance`, e.g. from a winit
    /// window) at `width × height` physical pixels with an sRGB format.
    pub fn new(
        gpu: &Gpu,
        surface: wgpu::Surface<'static>,
        width: u32,
        height: u32,
    ) -> Result<Self, TargetError> {
        let mut config = surface
            .get_default_config(&gpu.adapter, width.max(1), height.max(1))
            .ok_or_else(|| {
                TargetError::Other(format!(
                    "adapter {} cannot present to this window",
                    gpu.info.name
                ))
            })?;
        let caps = surface.get_capabilities(&gpu.adapter);
        if let Some(&srgb) = caps.formats.iter().find(|f| f.is_srgb()) {
            config.format = srgb;
        } else {
            // Render through an sRGB view of a linear surface format.
            let srgb = config.format.add_srgb_suffix();
            config.view_formats = vec![srgb];
        }
        config.present_mode = wgpu::PresentMode::AutoVsync;
        surface.configure(&gpu.device, &config);
        Ok(Self {
            surface,
            gpu: gpu.clone(),
            config,
            layout: WindowLayout::SideBySide,
            current: None,
        })
    }

    /// After a window resize (physical pixels); a zero size (minimised) is kept for later.
    pub fn resize(&mut self, width: u32, height: u32) {
        if width == 0 || height == 0 {
            return;
        }
        self.config.width = width;
        self.config.height = height;
        self.surface.configure(&self.gpu.device, &self.config);
    }

    pub fn set_layout(&mut self, layout: WindowLayout) {
        self.layout = layout;
    }

    pub fn layout(&self) -> WindowLayout {
        self.layout
    }

    /// The window's size in physical pixels.
    pub fn size_px(&self) -> (u32, u32) {
        (self.config.width, self.config.height)
    }

    /// Where each eye's view lies in the window.
    pub fn viewports(&self) -> Vec<(Eye, ViewportPx)> {
        let (w, h) = self.size_px();
        match self.layout {
            WindowLayout::SideBySide => vec![
                (
                    Eye::Left,
                    ViewportPx {
                        x: 0,
                        y: 0,
                        width: (w / 2).max(1),
                        height: h,
                    },
                ),
                (
                    Eye::Right,
                    ViewportPx {
                        x: w / 2,
                        y: 0,
                        width: (w - w / 2).max(1),
                        height: h,
                    },
                ),
            ],
            WindowLayout::OneEye(eye) => vec![(
                eye,
                ViewportPx {
                    x: 0,
                    y: 0,
                    width: w,
                    height: h,
                },
            )],
        }
    }
}

impl RenderTarget for SurfaceTarget {
    fn format(&self) -> wgpu::TextureFormat {
        self.config.format.add_srgb_suffix()
    }

    fn begin_frame(&mut self) -> Result<TargetFrame, TargetError> {
        let texture = match self.surface.get_current_texture() {
            wgpu::CurrentSurfaceTexture::Success(t)
            | wgpu::CurrentSurfaceTexture::Suboptimal(t) => t,
            wgpu::CurrentSurfaceTexture::Outdated => {
                self.surface.configure(&self.gpu.device, &self.config);
                return Err(TargetError::Skip("surface outdated; reconfigured".into()));
            }
            wgpu::CurrentSurfaceTexture::Timeout | wgpu::CurrentSurfaceTexture::Occluded => {
                return Err(TargetError::Skip("window occluded or timed out".into()));
            }
            wgpu::CurrentSurfaceTexture::Lost => {
                return Err(TargetError::Lost("window surface lost".into()))
            }
            wgpu::CurrentSurfaceTexture::Validation => {
                return Err(TargetError::Other("surface validation error".into()));
            }
        };
        let view = texture.texture.create_view(&wgpu::TextureViewDescriptor {
            format: Some(self.format()),
            ..Default::default()
        });
        self.current = Some(texture);
        Ok(TargetFrame {
            passes: vec![TargetPass {
                view,
                eyes: self.viewports(),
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
