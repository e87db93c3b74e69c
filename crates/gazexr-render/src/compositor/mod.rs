//! The stereo compositor on wgpu: for each view, clear, then draw the quad
//! layers visible to that eye in order, bilinearly filtered, in linear
//! light between sRGB textures and an sRGB target (docs/design.md §2, §6).
//!
//! It knows views, layers and textures — never robots or gaze. Textures
//! are created once and updated in place (`queue.write_texture`, or
//! rendered into directly on the GPU); the per-layer uniforms live in one
//! buffer reused every frame. Pure layer math is in [`layers`], render
//! targets in [`target`].

pub mod layers;
pub mod target;

use std::collections::HashMap;

use glam::{DAffine3, DMat4};

use crate::gpu::Gpu;
use gazexr_core::{Stereo, WarpShaderParams};
pub use layers::{
    camera_layers, camera_quads, headset_views, EyeVisibility, Fov, HeadsetOptics, QuadLayer,
    Space, TextureId, View,
};
pub use target::{
    Layout, OffscreenTarget, Readback, RenderTarget, TargetError, TargetFrame, TargetPass,
    ViewportPx, TARGET_FORMAT,
};

/// The colour format of every layer texture: sRGB-encoded RGBA8.
pub(crate) const TEXTURE_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8UnormSrgb;

/// Background outside all layers (linear RGB): a dark blue-grey.
pub const DEFAULT_BACKGROUND: wgpu::Color = wgpu::Color {
    r: 0.010,
    g: 0.012,
    b: 0.020,
    a: 1.0,
};

const QUAD_SHADER: &str = include_str!("../../shaders/quad.wgsl");
const BLIT_SHADER: &str = include_str!("../../shaders/blit.wgsl");

#[derive(Debug, thiserror::Error)]
pub enum CompositorError {
    #[error("unknown texture {0:?}")]
    UnknownTexture(TextureId),
    #[error("texture {id:?} is {width}x{height} RGBA8 and needs {expected} bytes, got {got}")]
    WrongSize {
        id: TextureId,
        width: u32,
        height: u32,
        expected: usize,
        got: usize,
    },
    #[error("texture size {width}x{height} is not allowed (1..={max} per side)")]
    BadTextureSize { width: u32, height: u32, max: u32 },
    #[error(transparent)]
    Target(#[from] TargetError),
}

/// What one frame shows: the two views and the layers in drawing order.
#[derive(Debug, Clone)]
pub struct Frame<'a> {
    pub views: &'a Stereo<View>,
    pub layers: &'a [QuadLayer],
    /// Where the local (world) space is now; only [`Space::Local`] layers use it.
    pub headset_from_local: DAffine3,
}

#[derive(Debug)]
struct LayerTexture {
    texture: wgpu::Texture,
    view: wgpu::TextureView,
    bind_group: wgpu::BindGroup,
    width: u32,
    height: u32,
    /// The foveation warp its pixels were coded with (the identity
    /// unless a video frame says otherwise).
    warp: WarpShaderParams,
}

/// Per-draw uniform, matching `Quad` in `shaders/quad.wgsl`.
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct QuadUniform {
    clip_from_layer: [[f32; 4]; 4],
    half_size_m: [f32; 2],
    opacity: f32,
    _pad: f32,
    /// `WarpShaderParams::to_vec4s`.
    warp: [[f32; 4]; 9],
}

/// One buffer of uniform slots addressed by dynamic offsets; grows (rarely)
/// when a frame needs more slots than it has, otherwise reused.
#[derive(Debug)]
struct UniformSlots {
    buffer: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
    stride: u64,
    capacity: usize,
    staging: Vec<u8>,
}

pub struct Compositor {
    gpu: Gpu,
    uniform_layout: wgpu::BindGroupLayout,
    texture_layout: wgpu::BindGroupLayout,
    quad_pipeline_layout: wgpu::PipelineLayout,
    blit_pipeline_layout: wgpu::PipelineLayout,
    quad_shader: wgpu::ShaderModule,
    blit_shader: wgpu::ShaderModule,
    quad_pipelines: HashMap<wgpu::TextureFormat, wgpu::RenderPipeline>,
    blit_pipelines: HashMap<wgpu::TextureFormat, wgpu::RenderPipeline>,
    sampler: wgpu::Sampler,
    textures: Vec<LayerTexture>,
    uniforms: UniformSlots,
    /// Reused CPU-side uniform values of a frame.
    uniform_scratch: Vec<QuadUniform>,
    /// Clear colour of every view (linear RGB).
    pub background: wgpu::Color,
}

impl Compositor {
    pub fn new(gpu: &Gpu) -> Self {
        let device = &gpu.device;
        let uniform_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("quad-uniform"),
            entries: &[uniform_entry(
                0,
                wgpu::ShaderStages::VERTEX | wgpu::ShaderStages::FRAGMENT,
                true,
                wgpu::BufferSize::new(std::mem::size_of::<QuadUniform>() as u64),
            )],
        });
        let texture_layout = texture_bind_group_layout(device, "layer-texture");
        let quad_pipeline_layout =
            pipeline_layout(device, "quad", &[&uniform_layout, &texture_layout]);
        let empty_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("empty"),
            entries: &[],
        });
        let blit_pipeline_layout =
            pipeline_layout(device, "blit", &[&empty_layout, &texture_layout]);
        let quad_shader = wgsl_shader(device, "quad.wgsl", QUAD_SHADER);
        let blit_shader = wgsl_shader(device, "blit.wgsl", BLIT_SHADER);
        let sampler = bilinear_sampler(device, wgpu::AddressMode::ClampToEdge);
        let stride = (std::mem::size_of::<QuadUniform>() as u64)
            .next_multiple_of(gpu.device.limits().min_uniform_buffer_offset_alignment as u64);
        let uniforms = UniformSlots::new(device, &uniform_layout, stride, 8);
        Self {
            gpu: gpu.clone(),
            uniform_layout,
            texture_layout,
            quad_pipeline_layout,
            blit_pipeline_layout,
            quad_shader,
            blit_shader,
            quad_pipelines: HashMap::new(),
            blit_pipelines: HashMap::new(),
            sampler,
            textures: Vec::new(),
            uniforms,
            uniform_scratch: Vec::new(),
            background: DEFAULT_BACKGROUND,
        }
    }

    pub fn gpu(&self) -> &Gpu {
        &self.gpu
    }

    /// A new `width × height` layer texture (sRGB RGBA8, black), usable as
    /// a layer, as an upload destination and as a render attachment.
    pub fn create_texture(
        &mut self,
        width: u32,
        height: u32,
        label: &str,
    ) -> Result<TextureId, CompositorError> {
        let max = self.gpu.device.limits().max_texture_dimension_2d;
        if width == 0 || height == 0 || width > max || height > max {
            return Err(CompositorError::BadTextureSize { width, height, max });
        }
        let texture = self.gpu.device.create_texture(&texture_2d(
            label,
            width,
            height,
            TEXTURE_FORMAT,
            wgpu::TextureUsages::TEXTURE_BINDING
                | wgpu::TextureUsages::COPY_DST
                | wgpu::TextureUsages::COPY_SRC
                | wgpu::TextureUsages::RENDER_ATTACHMENT,
        ));
        let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
        let bind_group = self
            .gpu
            .device
            .create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some(label),
                layout: &self.texture_layout,
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: wgpu::BindingResource::TextureView(&view),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: wgpu::BindingResource::Sampler(&self.sampler),
                    },
                ],
            });
        self.textures.push(LayerTexture {
            texture,
            view,
            bind_group,
            width,
            height,
            warp: WarpShaderParams::IDENTITY,
        });
        Ok(TextureId(self.textures.len() - 1))
    }

    /// The foveation warp of the texture's current pixels (a foveated
    /// video frame's, DESIGN §11): every quad showing it undoes it. New
    /// textures have the identity, which samples exactly as without one.
    pub fn set_texture_warp(
        &mut self,
        id: TextureId,
        warp: WarpShaderParams,
    ) -> Result<(), CompositorError> {
        self.textures
            .get_mut(id.0)
            .ok_or(CompositorError::UnknownTexture(id))?
            .warp = warp;
        Ok(())
    }

    fn slot(&self, id: TextureId) -> Result<&LayerTexture, CompositorError> {
        self.textures
            .get(id.0)
            .ok_or(CompositorError::UnknownTexture(id))
    }

    /// Replaces a texture's pixels: tightly packed sRGB RGBA8 rows, top row
    /// first. One `queue.write_texture`, no allocation of ours.
    pub fn update_texture(&self, id: TextureId, rgba: &[u8]) -> Result<(), CompositorError> {
        let slot = self.slot(id)?;
        let expected = 4 * slot.width as usize * slot.height as usize;
        if rgba.len() != expected {
            return Err(CompositorError::WrongSize {
                id,
                width: slot.width,
                height: slot.height,
                expected,
                got: rgba.len(),
            });
        }
        self.gpu.queue.write_texture(
            wgpu::TexelCopyTextureInfo {
                texture: &slot.texture,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            rgba,
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(4 * slot.width),
                rows_per_image: Some(slot.height),
            },
            wgpu::Extent3d {
                width: slot.width,
                height: slot.height,
                depth_or_array_layers: 1,
            },
        );
        Ok(())
    }

    /// The GPU texture behind `id`, e.g. to render into it directly.
    pub fn texture(&self, id: TextureId) -> Result<&wgpu::Texture, CompositorError> {
        Ok(&self.slot(id)?.texture)
    }

    /// A view of the texture behind `id` (a render attachment for the simulated camera).
    pub(crate) fn texture_view(
        &self,
        id: TextureId,
    ) -> Result<&wgpu::TextureView, CompositorError> {
        Ok(&self.slot(id)?.view)
    }

    pub fn texture_size(&self, id: TextureId) -> Result<(u32, u32), CompositorError> {
        let slot = self.slot(id)?;
        Ok((slot.width, slot.height))
    }

    /// Composites `frame` into `target` and submits it: begin, draw, submit, end.
    pub fn render(
        &mut self,
        target: &mut dyn RenderTarget,
        frame: &Frame<'_>,
    ) -> Result<wgpu::SubmissionIndex, CompositorError> {
        let surfaces = target.begin_frame()?;
        let mut encoder = self
            .gpu
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("composite"),
            });
        self.encode(&mut encoder, target.format(), &surfaces, frame)?;
        let index = self.gpu.queue.submit([encoder.finish()]);
        target.end_frame()?;
        Ok(index)
    }

    /// Records the composite of `frame` into `surfaces` (format `format`)
    /// without submitting: for callers that add their own passes. The
    /// layer uniforms are written to the queue now, so submit this encoder
    /// before the next `encode` or `render`.
    pub fn encode(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        format: wgpu::TextureFormat,
        surfaces: &TargetFrame,
        frame: &Frame<'_>,
    ) -> Result<(), CompositorError> {
        // Check every texture first, and fill the uniform slots in draw order.
        for layer in frame.layers {
            self.slot(layer.texture)?;
        }
        // Slot n is the n-th (eye, visible layer) draw, in the order drawn below.
        let mut uniforms = std::mem::take(&mut self.uniform_scratch);
        uniforms.clear();
        for pass in &surfaces.passes {
            for &(eye, _) in &pass.eyes {
                let clip_from_headset = frame.views[eye].clip_from_headset();
                for layer in frame
                    .layers
                    .iter()
                    .filter(|l| l.eye_visibility.includes(eye))
                {
                    let pose = layer.pose_in_headset(&frame.headset_from_local);
                    let m = clip_from_headset * DMat4::from(pose);
                    let warp = self.textures[layer.texture.0].warp;
                    uniforms.push(QuadUniform {
                        clip_from_layer: m.as_mat4().to_cols_array_2d(),
                        half_size_m: (layer.size_m / 2.0).as_vec2().to_array(),
                        opacity: 1.0,
                        _pad: 0.0,
                        warp: warp.to_vec4s(),
                    });
                }
            }
        }
        self.uniforms
            .write(&self.gpu, &self.uniform_layout, &uniforms);
        self.uniform_scratch = uniforms;
        let pipeline = self.quad_pipeline(format).clone();
        let mut slot = 0u64;
        for pass in &surfaces.passes {
            let mut rpass = begin_clear_pass(encoder, &pass.view, self.background);
            rpass.set_pipeline(&pipeline);
            for &(eye, vp) in &pass.eyes {
                set_viewport(&mut rpass, vp);
                for layer in frame
                    .layers
                    .iter()
                    .filter(|l| l.eye_visibility.includes(eye))
                {
                    let offset = (slot * self.uniforms.stride) as u32;
                    slot += 1;
                    rpass.set_bind_group(0, &self.uniforms.bind_group, &[offset]);
                    rpass.set_bind_group(1, &self.textures[layer.texture.0].bind_group, &[]);
                    rpass.draw(0..4, 0..1);
                }
            }
        }
        Ok(())
    }

    /// Records a bare full-screen textured blit of `source` into every
    /// eye viewport of `surfaces` (the baseline of `bench compositor`).
    pub fn encode_blit(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        format: wgpu::TextureFormat,
        surfaces: &TargetFrame,
        source: TextureId,
    ) -> Result<(), CompositorError> {
        self.slot(source)?;
        let pipeline = self.blit_pipeline(format).clone();
        for pass in &surfaces.passes {
            let mut rpass = begin_clear_pass(encoder, &pass.view, self.background);
            rpass.set_pipeline(&pipeline);
            rpass.set_bind_group(1, &self.textures[source.0].bind_group, &[]);
            for &(_, vp) in &pass.eyes {
                set_viewport(&mut rpass, vp);
                rpass.draw(0..3, 0..1);
            }
        }
        Ok(())
    }

    fn quad_pipeline(&mut self, format: wgpu::TextureFormat) -> &wgpu::RenderPipeline {
        let (device, layout, shader) = (
            &self.gpu.device,
            &self.quad_pipeline_layout,
            &self.quad_shader,
        );
        self.quad_pipelines.entry(format).or_insert_with(|| {
            make_pipeline(
                device,
                layout,
                shader,
                format,
                wgpu::PrimitiveTopology::TriangleStrip,
                "quad",
            )
        })
    }

    fn blit_pipeline(&mut self, format: wgpu::TextureFormat) -> &wgpu::RenderPipeline {
        let (device, layout, shader) = (
            &self.gpu.device,
            &self.blit_pipeline_layout,
            &self.blit_shader,
        );
        self.blit_pipelines.entry(format).or_insert_with(|| {
            make_pipeline(
                device,
                layout,
                shader,
                format,
                wgpu::PrimitiveTopology::TriangleList,
                "blit",
            )
        })
    }
}

impl UniformSlots {
    fn new(
        device: &wgpu::Device,
        layout: &wgpu::BindGroupLayout,
        stride: u64,
        capacity: usize,
    ) -> Self {
        let buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("quad-uniforms"),
            size: stride * capacity as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("quad-uniforms"),
            layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: &buffer,
                    offset: 0,
                    size: wgpu::BufferSize::new(std::mem::size_of::<QuadUniform>() as u64),
                }),
            }],
        });
        Self {
            buffer,
            bind_group,
            stride,
            capacity,
            staging: Vec::with_capacity((stride * capacity as u64) as usize),
        }
    }

    /// Writes the slots (one `write_buffer`), growing the buffer first if needed.
    fn write(&mut self, gpu: &Gpu, layout: &wgpu::BindGroupLayout, slots: &[QuadUniform]) {
        if slots.is_empty() {
            return;
        }
        if slots.len() > self.capacity {
            *self = Self::new(
                &gpu.device,
                layout,
                self.stride,
                slots.len().next_power_of_two(),
            );
        }
        self.staging.clear();
        self.staging.resize(self.stride as usize * slots.len(), 0);
        for (i, slot) in slots.iter().enumerate() {
            let at = i * self.stride as usize;
            self.staging[at..at + std::mem::size_of::<QuadUniform>()]
                .copy_from_slice(bytemuck::bytes_of(slot));
        }
        gpu.queue.write_buffer(&self.buffer, 0, &self.staging);
    }
}

fn begin_clear_pass<'e>(
    encoder: &'e mut wgpu::CommandEncoder,
    view: &wgpu::TextureView,
    clear: wgpu::Color,
) -> wgpu::RenderPass<'e> {
    encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
        label: Some("composite"),
        color_attachments: &[Some(wgpu::RenderPassColorAttachment {
            view,
            depth_slice: None,
            resolve_target: None,
            ops: wgpu::Operations {
                load: wgpu::LoadOp::Clear(clear),
                store: wgpu::StoreOp::Store,
            },
        })],
        depth_stencil_attachment: None,
        timestamp_writes: None,
        occlusion_query_set: None,
        multiview_mask: None,
    })
}

fn set_viewport(rpass: &mut wgpu::RenderPass<'_>, vp: ViewportPx) {
    rpass.set_viewport(
        vp.x as f32,
        vp.y as f32,
        vp.width as f32,
        vp.height as f32,
        0.0,
        1.0,
    );
    rpass.set_scissor_rect(vp.x, vp.y, vp.width, vp.height);
}

/// A layout with one sampled 2-D float texture (binding 0) and its filtering sampler (binding 1).
pub(crate) fn texture_bind_group_layout(
    device: &wgpu::Device,
    label: &str,
) -> wgpu::BindGroupLayout {
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some(label),
        entries: &[texture_entry(0), sampler_entry(1)],
    })
}

/// A plain 2-D texture: one mip level, one sample, one layer.
pub fn texture_2d(
    label: &str,
    width: u32,
    height: u32,
    format: wgpu::TextureFormat,
    usage: wgpu::TextureUsages,
) -> wgpu::TextureDescriptor<'_> {
    wgpu::TextureDescriptor {
        label: Some(label),
        size: wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: 1,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format,
        usage,
        view_formats: &[],
    }
}

/// A uniform buffer at `binding`, seen by `visibility`.
pub(crate) fn uniform_entry(
    binding: u32,
    visibility: wgpu::ShaderStages,
    has_dynamic_offset: bool,
    min_binding_size: Option<wgpu::BufferSize>,
) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset,
            min_binding_size,
        },
        count: None,
    }
}

/// A filterable 2-D float texture at `binding`, for the fragment stage.
pub(crate) fn texture_entry(binding: u32) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::FRAGMENT,
        ty: wgpu::BindingType::Texture {
            sample_type: wgpu::TextureSampleType::Float { filterable: true },
            view_dimension: wgpu::TextureViewDimension::D2,
            multisampled: false,
        },
        count: None,
    }
}

/// A filtering sampler at `binding`, for the fragment stage.
pub(crate) fn sampler_entry(binding: u32) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::FRAGMENT,
        ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
        count: None,
    }
}

/// A pipeline layout of `groups`, in order, no immediates.
pub(crate) fn pipeline_layout(
    device: &wgpu::Device,
    label: &str,
    groups: &[&wgpu::BindGroupLayout],
) -> wgpu::PipelineLayout {
    let groups: Vec<Option<&wgpu::BindGroupLayout>> = groups.iter().copied().map(Some).collect();
    device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some(label),
        bind_group_layouts: &groups,
        immediate_size: 0,
    })
}

/// A shader module from WGSL source.
pub(crate) fn wgsl_shader(device: &wgpu::Device, label: &str, source: &str) -> wgpu::ShaderModule {
    device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(label),
        source: wgpu::ShaderSource::Wgsl(source.into()),
    })
}

/// Bilinear, no mipmaps; `u_mode` for the horizontal axis (repeat for a panorama).
pub(crate) fn bilinear_sampler(device: &wgpu::Device, u_mode: wgpu::AddressMode) -> wgpu::Sampler {
    device.create_sampler(&wgpu::SamplerDescriptor {
        label: Some("bilinear"),
        address_mode_u: u_mode,
        address_mode_v: wgpu::AddressMode::ClampToEdge,
        address_mode_w: wgpu::AddressMode::ClampToEdge,
        mag_filter: wgpu::FilterMode::Linear,
        min_filter: wgpu::FilterMode::Linear,
        mipmap_filter: wgpu::MipmapFilterMode::Nearest,
        ..Default::default()
    })
}

/// A pipeline drawing `vs_main`/`fs_main` of `shader` into `format`, with
/// straight-alpha blending, no depth, no culling.
pub(crate) fn make_pipeline(
    device: &wgpu::Device,
    layout: &wgpu::PipelineLayout,
    shader: &wgpu::ShaderModule,
    format: wgpu::TextureFormat,
    topology: wgpu::PrimitiveTopology,
    label: &str,
) -> wgpu::RenderPipeline {
    device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some(label),
        layout: Some(layout),
        vertex: wgpu::VertexState {
            module: shader,
            entry_point: Some("vs_main"),
            compilation_options: Default::default(),
            buffers: &[],
        },
        primitive: wgpu::PrimitiveState {
            topology,
            cull_mode: None,
            ..Default::default()
        },
        depth_stencil: None,
        multisample: wgpu::MultisampleState::default(),
        fragment: Some(wgpu::FragmentState {
            module: shader,
            entry_point: Some("fs_main"),
            compilation_options: Default::default(),
            targets: &[Some(wgpu::ColorTargetState {
                format,
                blend: Some(wgpu::BlendState::ALPHA_BLENDING),
                write_mask: wgpu::ColorWrites::ALL,
            })],
        }),
        multiview_mask: None,
        cache: None,
    })
}
