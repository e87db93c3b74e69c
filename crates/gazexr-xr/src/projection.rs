//! A projection layer's two swapchains (one per view) as a compositor
//! [`RenderTarget`]: `begin_frame` acquires both images, `end_frame`
//! releases them once the frame's commands were submitted.
//!
//! Must not know what is drawn; the compositor draws, OpenXR presents.

use gazexr_core::Eye;
use gazexr_render::compositor::{RenderTarget, TargetError, TargetFrame, TargetPass, ViewportPx};

use super::gpu::XrGpu;
use super::swapchain::QuadSwapchain;

pub(crate) struct ProjectionTarget<'a> {
    /// Left view's swapchain, then the right's.
    pub(crate) chains: &'a mut [QuadSwapchain],
    pub(crate) acquired: usize,
    /// Read the drawn views back before they go to the runtime.
    pub(crate) capture: Option<&'a XrGpu>,
    pub(crate) captured: Vec<(Eye, image::RgbaImage)>,
}

impl RenderTarget for ProjectionTarget<'_> {
    fn format(&self) -> wgpu::TextureFormat {
        self.chains
            .first()
            .map_or(wgpu::TextureFormat::Rgba8UnormSrgb, |c| c.format())
    }

    fn begin_frame(&mut self) -> Result<TargetFrame, TargetError> {
        let mut passes = Vec::with_capacity(2);
        for (chain, eye) in self.chains.iter_mut().zip(Eye::BOTH) {
            let (width, height) = (chain.width_px, chain.height_px);
            let texture = chain
                .acquire()
                .map_err(|e| TargetError::LostBy(Box::new(e)))?;
            let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
            self.acquired += 1;
            passes.push(TargetPass {
                view,
                eyes: vec![(
                    eye,
                    ViewportPx {
                        x: 0,
                        y: 0,
                        width,
                        height,
                    },
                )],
            });
        }
        Ok(TargetFrame { passes })
    }

    fn end_frame(&mut self) -> Result<(), TargetError> {
        if let Some(gpu) = self.capture.take() {
            for (chain, eye) in self.chains.iter().take(self.acquired).zip(Eye::BOTH) {
                let img = chain
                    .read_acquired(gpu)
                    .map_err(|e| TargetError::LostBy(Box::new(e)))?;
                self.captured.push((eye, img));
            }
        }
        for chain in self.chains.iter_mut().take(self.acquired) {
            chain
                .release()
                .map_err(|e| TargetError::LostBy(Box::new(e)))?;
        }
        self.acquired = 0;
        Ok(())
    }
}
