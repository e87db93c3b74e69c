//! One quad's OpenXR swapchain, its images wrapped as wgpu textures, and the
//! fill of one image per frame (a clear colour or an uploaded camera image).
//!
//! Must not know what the image shows or where the quad sits.

use openxr as xr;

use super::gpu::{XrGpu, SWAPCHAIN_FORMATS};
use super::{ImageRef, QuadImage, XrError};

pub(crate) struct QuadSwapchain {
    // Field order is drop order: the wgpu textures go before the swapchain that owns the images.
    textures: Vec<wgpu::Texture>,
    pub swapchain: xr::Swapchain<xr::Vulkan>,
    pub width_px: u32,
    pub height_px: u32,
    format: wgpu::TextureFormat,
    /// Whether any image was released yet (a layer may only name a swapchain that has one).
    pub has_image: bool,
    /// The image acquired by [`QuadSwapchain::acquire`] and not yet released.
    acquired: Option<usize>,
}

impl QuadSwapchain {
    pub fn new(
        session: &xr::Session<xr::Vulkan>,
        gpu: &XrGpu,
        label: &str,
        width_px: u32,
        height_px: u32,
    ) -> Result<Self, XrError> {
        let (vk_format, format) = swapchain_format(session)?;
        let swapchain = session.create_swapchain(&xr::SwapchainCreateInfo {
            create_flags: xr::SwapchainCreateFlags::EMPTY,
            usage_flags: xr::SwapchainUsageFlags::COLOR_ATTACHMENT
                | xr::SwapchainUsageFlags::TRANSFER_DST
                | xr::SwapchainUsageFlags::TRANSFER_SRC
                | xr::SwapchainUsageFlags::SAMPLED,
            format: vk_format as u32,
            sample_count: 1,
            width: width_px,
            height: height_px,
            face_count: 1,
            array_size: 1,
            mip_count: 1,
        })?;
        let desc = image_desc(label, width_px, height_px, format);
        let mut textures = Vec::new();
        for image in swapchain.enumerate_images()? {
            // SAFETY: the runtime created `image` on gpu's device with `desc`'s size, format
            // and usages; `textures` drops before `swapchain` (field order).
            textures.push(unsafe { gpu.wrap_swapchain_image(image, &desc) }?);
        }
        Ok(Self {
            textures,
            swapchain,
            width_px,
            height_px,
            format,
            has_image: false,
            acquired: None,
        })
    }

    /// Fill the next image with `image` and release it to the runtime.
    /// `Keep` touches nothing: the layer shows the last released image.
    /// With `capture`, also reads the filled image back (waits for the GPU);
    /// `None` when nothing was filled (`Keep`).
    pub fn fill(
        &mut self,
        gpu: &XrGpu,
        image: &QuadImage<'_>,
        capture: bool,
    ) -> Result<Option<image::RgbaImage>, XrError> {
        if matches!(image, QuadImage::Keep) && self.has_image {
            return Ok(None);
        }
        let clear = self.check(image)?;
        let index = self.acquire_index()?;
        let texture = &self.textures[index];
        if let QuadImage::Image(img) = image {
            self.upload(gpu, texture, img);
        }
        let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
        let mut encoder = gpu
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("quad-fill"),
            });
        if let QuadImage::Texture(source) = image {
            encoder.copy_texture_to_texture(
                source.as_image_copy(),
                texture.as_image_copy(),
                texture.size(),
            );
        }
        {
            // Either the clear itself, or an empty pass that loads the uploaded or copied image: both
            // leave the image in COLOR_ATTACHMENT_OPTIMAL, as OpenXR wants it at release.
            let load = match clear {
                Some([r, g, b, a]) => wgpu::LoadOp::Clear(wgpu::Color { r, g, b, a }),
                None => wgpu::LoadOp::Load,
            };
            attachment_pass(&mut encoder, &view, load, "quad-fill");
        }
        gpu.queue.submit([encoder.finish()]);
        let captured = if capture {
            Some(self.read_back(gpu, texture, &view)?)
        } else {
            None
        };
        self.release()?;
        Ok(captured)
    }

    /// Whether `image` fits this swapchain; the colour to clear to, if any
    /// (`Keep` before the first image clears to black).
    fn check(&self, image: &QuadImage<'_>) -> Result<Option<[f64; 4]>, XrError> {
        match image {
            QuadImage::Keep => Ok(Some([0.0, 0.0, 0.0, 1.0])),
            QuadImage::Clear(c) => Ok(Some(*c)),
            QuadImage::Image(img) => {
                if img.width_px != self.width_px || img.height_px != self.height_px {
                    return Err(XrError::app_msg(format!(
                        "camera image is {}x{} px, its quad's swapchain {}x{} px",
                        img.width_px, img.height_px, self.width_px, self.height_px
                    )));
                }
                let expected = 4 * img.width_px as usize * img.height_px as usize;
                if img.rgba.len() != expected {
                    return Err(XrError::app_msg(format!(
                        "camera image has {} bytes, {}x{} RGBA needs {expected}",
                        img.rgba.len(),
                        img.width_px,
                        img.height_px
                    )));
                }
                Ok(None)
            }
            QuadImage::Texture(t) => {
                let size = t.size();
                if (size.width, size.height) != (self.width_px, self.height_px) {
                    return Err(XrError::app_msg(format!(
                        "camera texture is {}x{} px, its quad's swapchain {}x{} px",
                        size.width, size.height, self.width_px, self.height_px
                    )));
                }
                if t.format().remove_srgb_suffix() != self.format.remove_srgb_suffix() {
                    return Err(XrError::app_msg(format!(
                        "camera texture format {:?} does not copy into the swapchain's {:?}",
                        t.format(),
                        self.format
                    )));
                }
                Ok(None)
            }
        }
    }

    /// Writes an RGBA image into `texture`, swapping red and blue for a
    /// BGRA swapchain.
    fn upload(&self, gpu: &XrGpu, texture: &wgpu::Texture, img: &ImageRef<'_>) {
        let rgba_owned;
        let rgba: &[u8] = if matches!(
            self.format,
            wgpu::TextureFormat::Bgra8Unorm | wgpu::TextureFormat::Bgra8UnormSrgb
        ) {
            rgba_owned = swap_red_blue(img.rgba);
            &rgba_owned
        } else {
            img.rgba
        };
        gpu.queue.write_texture(
            texture.as_image_copy(),
            rgba,
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(4 * img.width_px),
                rows_per_image: Some(img.height_px),
            },
            texture.size(),
        );
    }

    /// Reads an acquired image back as RGBA, then returns it to
    /// COLOR_ATTACHMENT_OPTIMAL (an empty load pass) for the release.
    fn read_back(
        &self,
        gpu: &XrGpu,
        texture: &wgpu::Texture,
        view: &wgpu::TextureView,
    ) -> Result<image::RgbaImage, XrError> {
        let region = gazexr_render::compositor::ViewportPx {
            x: 0,
            y: 0,
            width: self.width_px,
            height: self.height_px,
        };
        let mut img = gazexr_render::compositor::Readback::default()
            .read(&gpu.as_gpu(), texture, region)
            .map_err(|e| XrError::gpu("swapchain read-back", e))?;
        if matches!(
            self.format,
            wgpu::TextureFormat::Bgra8Unorm | wgpu::TextureFormat::Bgra8UnormSrgb
        ) {
            for px in img.pixels_mut() {
                px.0.swap(0, 2);
            }
        }
        let mut encoder = gpu
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("quad-after-readback"),
            });
        attachment_pass(
            &mut encoder,
            view,
            wgpu::LoadOp::Load,
            "quad-after-readback",
        );
        gpu.queue.submit([encoder.finish()]);
        Ok(img)
    }
}

impl QuadSwapchain {
    /// The texture's format (sRGB or not, RGBA or BGRA).
    pub fn format(&self) -> wgpu::TextureFormat {
        self.format
    }

    /// Acquire and wait for the next image, for a caller that renders into it
    /// itself; `release` gives it back.
    pub fn acquire(&mut self) -> Result<&wgpu::Texture, XrError> {
        let index = self.acquire_index()?;
        self.acquired = Some(index);
        Ok(&self.textures[index])
    }

    /// Acquire and wait for the next image: its index, checked against the
    /// images we wrapped.
    fn acquire_index(&mut self) -> Result<usize, XrError> {
        let index = self.swapchain.acquire_image()? as usize;
        self.swapchain.wait_image(xr::Duration::INFINITE)?;
        if index >= self.textures.len() {
            return Err(XrError::gpu_msg(format!(
                "the runtime acquired image {index} of {}",
                self.textures.len()
            )));
        }
        Ok(index)
    }

    pub fn release(&mut self) -> Result<(), XrError> {
        self.acquired = None;
        self.swapchain.release_image()?;
        self.has_image = true;
        Ok(())
    }

    /// The whole image, as a layer names it.
    pub(crate) fn whole_image(&self) -> xr::SwapchainSubImage<'_, xr::Vulkan> {
        xr::SwapchainSubImage::new()
            .swapchain(&self.swapchain)
            .image_array_index(0)
            .image_rect(xr::Rect2Di {
                offset: xr::Offset2Di { x: 0, y: 0 },
                extent: xr::Extent2Di {
                    width: self.width_px as i32,
                    height: self.height_px as i32,
                },
            })
    }

    /// Reads the acquired image (drawn by the caller) back as RGBA.
    pub(crate) fn read_acquired(&self, gpu: &XrGpu) -> Result<image::RgbaImage, XrError> {
        let texture = self
            .acquired
            .and_then(|i| self.textures.get(i))
            .ok_or_else(|| XrError::gpu_msg("no acquired swapchain image to read back"))?;
        let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
        self.read_back(gpu, texture, &view)
    }
}

/// A pass that draws nothing: it clears the image or loads it, and leaves it
/// in COLOR_ATTACHMENT_OPTIMAL, as OpenXR wants it at release.
fn attachment_pass(
    encoder: &mut wgpu::CommandEncoder,
    view: &wgpu::TextureView,
    load: wgpu::LoadOp<wgpu::Color>,
    label: &str,
) {
    drop(encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
        label: Some(label),
        color_attachments: &[Some(wgpu::RenderPassColorAttachment {
            view,
            depth_slice: None,
            resolve_target: None,
            ops: wgpu::Operations {
                load,
                store: wgpu::StoreOp::Store,
            },
        })],
        depth_stencil_attachment: None,
        timestamp_writes: None,
        occlusion_query_set: None,
        multiview_mask: None,
    }));
}

fn swap_red_blue(rgba: &[u8]) -> Vec<u8> {
    let mut out = rgba.to_vec();
    for px in out.chunks_exact_mut(4) {
        px.swap(0, 2);
    }
    out
}

/// The best 8-bit RGBA/BGRA swapchain format the runtime offers: its
/// Vulkan code and wgpu format.
fn swapchain_format(
    session: &xr::Session<xr::Vulkan>,
) -> Result<(i64, wgpu::TextureFormat), XrError> {
    let offered = session.enumerate_swapchain_formats()?;
    SWAPCHAIN_FORMATS
        .iter()
        .copied()
        .find(|(code, _)| offered.iter().any(|o| i64::from(*o) == *code))
        .ok_or_else(|| {
            XrError::Unsupported(format!(
                "no 8-bit RGBA/BGRA swapchain format among the runtime's {offered:?}"
            ))
        })
}

/// How a swapchain image is seen by wgpu: drawn into, copied to and from,
/// sampled.
fn image_desc(
    label: &str,
    width_px: u32,
    height_px: u32,
    format: wgpu::TextureFormat,
) -> wgpu::TextureDescriptor<'_> {
    gazexr_render::compositor::texture_2d(
        label,
        width_px,
        height_px,
        format,
        wgpu::TextureUsages::RENDER_ATTACHMENT
            | wgpu::TextureUsages::COPY_DST
            | wgpu::TextureUsages::COPY_SRC
            | wgpu::TextureUsages::TEXTURE_BINDING,
    )
}
