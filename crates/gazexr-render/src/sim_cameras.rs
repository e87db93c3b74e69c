//! The simulated robot's eye cameras: a procedural world at infinity
//! around the robot, seen through each eye's pinhole model.
//!
//! The world is an equirectangular panorama built once on the CPU (a 10°
//! grid, a sky and a ground, labelled coloured markers), sampled on the
//! GPU per camera pixel along `robot_from_camera · unproject(pixel)` with
//! `robot_from_camera = R^x(tilt) · R^y(axial of that eye)` and rendered
//! straight into that eye's compositor texture. Robot head frame: x right,
//! y up, z back; a target at azimuth `az` (+ left) and elevation `el`
//! (+ up) lies along `R^x(el) · R^y(az) · [0, 0, −1]`. This module knows
//! the camera geometry of the core, not the control loop or gaze.

use ab_glyph::{Font, FontRef, PxScale, ScaleFont};
use glam::{DMat3, DQuat, DVec3};
use image::{Rgba, RgbaImage};

use crate::compositor::{self, Compositor, CompositorError, TextureId, TEXTURE_FORMAT};
use crate::gpu::Gpu;
use gazexr_core::geometry::eye_rotation;
use gazexr_core::{CameraIntrinsics, Eye, EyeAngles, Stereo};

const SIMCAM_SHADER: &str = include_str!("../shaders/simcam.wgsl");

/// A distinct, labelled target of the simulated world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldMarker {
    pub label: &'static str,
    /// + = left of straight ahead.
    pub az_deg: f64,
    /// + = up.
    pub el_deg: f64,
    pub radius_deg: f64,
    /// sRGB colour of the disk.
    pub color: [u8; 3],
}

/// The world's markers: saturated colours not used anywhere else in it.
pub const MARKERS: [WorldMarker; 7] = [
    WorldMarker {
        label: "O",
        az_deg: 0.0,
        el_deg: 0.0,
        radius_deg: 1.5,
        color: [255, 140, 0],
    },
    WorldMarker {
        label: "A",
        az_deg: 20.0,
        el_deg: 10.0,
        radius_deg: 2.0,
        color: [235, 30, 30],
    },
    WorldMarker {
        label: "B",
        az_deg: -25.0,
        el_deg: 5.0,
        radius_deg: 2.0,
        color: [30, 210, 60],
    },
    WorldMarker {
        label: "C",
        az_deg: 0.0,
        el_deg: -14.0,
        radius_deg: 2.0,
        color: [40, 80, 255],
    },
    WorldMarker {
        label: "D",
        az_deg: 9.0,
        el_deg: -5.0,
        radius_deg: 1.5,
        color: [250, 230, 20],
    },
    WorldMarker {
        label: "E",
        az_deg: -12.0,
        el_deg: 16.0,
        radius_deg: 2.0,
        color: [230, 40, 220],
    },
    WorldMarker {
        label: "F",
        az_deg: 38.0,
        el_deg: -2.0,
        radius_deg: 2.5,
        color: [20, 230, 230],
    },
];

impl WorldMarker {
    pub fn direction(&self) -> DVec3 {
        target_direction(self.az_deg.to_radians(), self.el_deg.to_radians())
    }
}

/// `R^x(el) · R^y(az) · [0, 0, −1]` in the robot head frame.
pub fn target_direction(az_rad: f64, el_rad: f64) -> DVec3 {
    DMat3::from_rotation_x(el_rad) * DMat3::from_rotation_y(az_rad) * DVec3::NEG_Z
}

/// The unit direction of panorama texture coordinate `(u, v)` (both 0..1):
/// `lon = (0.5 − u)·2π` (+ left), `lat = (0.5 − v)·π` (+ up).
pub(crate) fn panorama_direction(u: f64, v: f64) -> DVec3 {
    let lon = (0.5 - u) * std::f64::consts::TAU;
    let lat = (0.5 - v) * std::f64::consts::PI;
    DVec3::new(-lat.cos() * lon.sin(), lat.sin(), -lat.cos() * lon.cos())
}

/// The panorama texture coordinate of a direction (inverse of [`panorama_direction`]).
pub(crate) fn panorama_uv(direction: DVec3) -> (f64, f64) {
    let d = direction.normalize();
    let lon = (-d.x).atan2(-d.z);
    let lat = d.y.clamp(-1.0, 1.0).asin();
    (
        0.5 - lon / std::f64::consts::TAU,
        0.5 - lat / std::f64::consts::PI,
    )
}

/// Builds the world panorama, `width_px × width_px/2` (a few seconds at 4096).
pub fn build_panorama(width_px: u32) -> RgbaImage {
    let width_px = width_px.max(64);
    let height_px = width_px / 2;
    let px_per_deg = width_px as f64 / 360.0;
    let line_deg = (1.2 / px_per_deg).max(0.12);
    let markers: Vec<(DVec3, f64, [u8; 3])> = MARKERS
        .iter()
        .map(|m| (m.direction(), m.radius_deg.to_radians().cos(), m.color))
        .collect();
    let ring_cos: Vec<f64> = MARKERS
        .iter()
        .map(|m| (m.radius_deg + 0.35).to_radians().cos())
        .collect();
    let mut img = RgbaImage::from_fn(width_px, height_px, |x, y| {
        let u = (x as f64 + 0.5) / width_px as f64;
        let v = (y as f64 + 0.5) / height_px as f64;
        let d = panorama_direction(u, v);
        for (i, &(m, cos_r, color)) in markers.iter().enumerate() {
            let c = d.dot(m);
            if c >= cos_r {
                return Rgba([color[0], color[1], color[2], 255]);
            }
            if c >= ring_cos[i] {
                return Rgba([10, 10, 10, 255]);
            }
        }
        let lon_deg = (0.5 - u) * 360.0;
        let lat_deg = (0.5 - v) * 180.0;
        background(lon_deg, lat_deg, line_deg)
    });
    if let Ok(font) = FontRef::try_from_slice(dejavu::sans::bold()) {
        label_panorama(&mut img, &font, px_per_deg);
    }
    img
}

/// Each marker's name beside it, and the longitude every 30° along the
/// horizon.
fn label_panorama(img: &mut RgbaImage, font: &FontRef<'_>, px_per_deg: f64) {
    let (width_px, height_px) = img.dimensions();
    let size_px = (2.6 * px_per_deg) as f32;
    {
        for m in &MARKERS {
            let (u, v) = panorama_uv(m.direction());
            let x = u * width_px as f64 + (m.radius_deg + 0.8) * px_per_deg;
            let y = v * height_px as f64 - 1.3 * px_per_deg;
            draw_text(
                img,
                font,
                m.label,
                x as f32,
                y as f32,
                size_px,
                [255, 255, 255],
            );
        }
        for lon in (-180..180).step_by(30) {
            let u = 0.5 - lon as f64 / 360.0;
            let text = format!("{lon:+}");
            let x = u * width_px as f64 + 0.4 * px_per_deg;
            // Between the horizon and the 10° line, clear of every marker.
            let y = 0.5 * height_px as f64 - 6.0 * px_per_deg;
            draw_text(
                img,
                font,
                &text,
                x as f32,
                y as f32,
                size_px * 0.6,
                [230, 230, 230],
            );
        }
    }
}

/// Sky above, ground below, a 10° checker of two shades, grid lines every
/// 10° (the horizon and the straight-ahead meridian brighter).
fn background(lon_deg: f64, lat_deg: f64, line_deg: f64) -> Rgba<u8> {
    let near_line = |a: f64| {
        let r = a.rem_euclid(10.0);
        r < line_deg / 2.0 || r > 10.0 - line_deg / 2.0
    };
    if lat_deg.abs() < line_deg {
        return Rgba([255, 255, 255, 255]);
    }
    if lon_deg.abs() < line_deg / 2.0 {
        return Rgba([200, 200, 200, 255]);
    }
    if near_line(lon_deg) || near_line(lat_deg) {
        return Rgba([150, 150, 150, 255]);
    }
    let cell = ((lon_deg / 10.0).floor() + (lat_deg / 10.0).floor()) as i64;
    let shade = if cell.rem_euclid(2) == 0 { 1.0 } else { 0.78 };
    let base = if lat_deg > 0.0 {
        // Sky: lighter toward the horizon.
        let t = (lat_deg / 90.0).clamp(0.0, 1.0);
        [70.0 - 40.0 * t, 110.0 - 50.0 * t, 150.0 - 40.0 * t]
    } else {
        let t = (-lat_deg / 90.0).clamp(0.0, 1.0);
        [110.0 - 40.0 * t, 85.0 - 30.0 * t, 55.0 - 20.0 * t]
    };
    Rgba([
        (base[0] * shade) as u8,
        (base[1] * shade) as u8,
        (base[2] * shade) as u8,
        255,
    ])
}

/// Draws `text` with its top-left near `(x, y)`, dark-outlined.
fn draw_text(
    img: &mut RgbaImage,
    font: &FontRef<'_>,
    text: &str,
    x: f32,
    y: f32,
    size_px: f32,
    color: [u8; 3],
) {
    let scaled = font.as_scaled(PxScale::from(size_px));
    let outline = (size_px / 14.0).max(1.0);
    let passes: [(f32, f32, [u8; 3]); 5] = [
        (-outline, 0.0, [0, 0, 0]),
        (outline, 0.0, [0, 0, 0]),
        (0.0, -outline, [0, 0, 0]),
        (0.0, outline, [0, 0, 0]),
        (0.0, 0.0, color),
    ];
    for (dx, dy, c) in passes {
        let baseline = y + dy + scaled.ascent();
        crate::glyphs::draw_line(img, font, text, x + dx, baseline, size_px, c, false);
    }
}

/// A camera image that encodes each pixel's coordinates in its colour:
/// `R = x mod 256`, `G = y mod 256`, `B = 16·(x div 256 mod 16) + (y div 256 mod 16)`.
pub fn coordinate_pattern(width_px: u32, height_px: u32) -> RgbaImage {
    RgbaImage::from_fn(width_px, height_px, |x, y| {
        Rgba([
            (x & 255) as u8,
            (y & 255) as u8,
            ((((x >> 8) & 15) << 4) | ((y >> 8) & 15)) as u8,
            255,
        ])
    })
}

/// The cameras' bind-group layout (camera uniform, panorama, sampler) and
/// their pipeline into the compositor's texture format.
fn simcam_pipeline(device: &wgpu::Device) -> (wgpu::BindGroupLayout, wgpu::RenderPipeline) {
    let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("simcam"),
        entries: &[
            compositor::uniform_entry(0, wgpu::ShaderStages::FRAGMENT, false, None),
            compositor::texture_entry(1),
            compositor::sampler_entry(2),
        ],
    });
    let pipeline_layout = compositor::pipeline_layout(device, "simcam", &[&layout]);
    let shader = compositor::wgsl_shader(device, "simcam.wgsl", SIMCAM_SHADER);
    let pipeline = compositor::make_pipeline(
        device,
        &pipeline_layout,
        &shader,
        TEXTURE_FORMAT,
        wgpu::PrimitiveTopology::TriangleList,
        "simcam",
    );
    (layout, pipeline)
}

/// Per-eye camera uniform, matching `Camera` in `shaders/simcam.wgsl`.
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct CameraUniform {
    robot_from_camera: [[f32; 4]; 4],
    intrinsics_px: [f32; 4],
    /// The eyelid's closedness and the image height in pixels.
    eyelid: [f32; 4],
    /// [`EYELID_SRGB8`], linear.
    eyelid_rgb: [f32; 4],
}

/// The simulated eyelid's colour over a camera image (iCub's grey lids),
/// as the camera's sRGB texels hold it.
pub const EYELID_SRGB8: [u8; 3] = [110, 104, 98];

/// An sRGB-encoded 8-bit channel, linear (the texture's own decoding).
fn srgb8_to_linear(c: u8) -> f32 {
    let c = f32::from(c) / 255.0;
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// The two simulated cameras, rendering into their compositor textures.
pub struct SimCameras {
    gpu: Gpu,
    pipeline: wgpu::RenderPipeline,
    intrinsics: Stereo<CameraIntrinsics>,
    uniforms: Stereo<wgpu::Buffer>,
    bind_groups: Stereo<wgpu::BindGroup>,
    textures: Stereo<TextureId>,
}

impl SimCameras {
    /// Uploads `panorama` once and creates each eye's `W × H` camera texture in `compositor`.
    pub fn new(
        compositor: &mut Compositor,
        intrinsics: Stereo<CameraIntrinsics>,
        panorama: &RgbaImage,
    ) -> Result<Self, CompositorError> {
        let gpu = compositor.gpu().clone();
        let device = &gpu.device;
        let pano_id = compositor.create_texture(panorama.width(), panorama.height(), "panorama")?;
        compositor.update_texture(pano_id, panorama.as_raw())?;
        let pano_view = compositor.texture_view(pano_id)?.clone();
        let sampler = compositor::bilinear_sampler(device, wgpu::AddressMode::Repeat);
        let (layout, pipeline) = simcam_pipeline(device);
        let uniforms = Stereo::from_fn(|eye| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(&format!("simcam-{}", eye.name())),
                size: std::mem::size_of::<CameraUniform>() as u64,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        });
        let bind_groups = uniforms.map(|eye, buffer| {
            device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some(&format!("simcam-{}", eye.name())),
                layout: &layout,
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: buffer.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: wgpu::BindingResource::TextureView(&pano_view),
                    },
                    wgpu::BindGroupEntry {
                        binding: 2,
                        resource: wgpu::BindingResource::Sampler(&sampler),
                    },
                ],
            })
        });
        let left = compositor.create_texture(
            intrinsics.left.width_px,
            intrinsics.left.height_px,
            "camera-left",
        )?;
        let right = compositor.create_texture(
            intrinsics.right.width_px,
            intrinsics.right.height_px,
            "camera-right",
        )?;
        Ok(Self {
            gpu,
            pipeline,
            intrinsics,
            uniforms,
            bind_groups,
            textures: Stereo::new(left, right),
        })
    }

    /// The compositor textures the cameras render into.
    pub fn textures(&self) -> Stereo<TextureId> {
        self.textures
    }

    pub fn intrinsics(&self) -> &Stereo<CameraIntrinsics> {
        &self.intrinsics
    }

    /// Renders both cameras as they see the world at `capture[e]` (eye e
    /// uses its own axial angle) and submits the work.
    pub fn render(
        &self,
        compositor: &Compositor,
        capture: &Stereo<EyeAngles>,
    ) -> Result<(), CompositorError> {
        self.render_on(
            compositor,
            &Stereo::new(DQuat::IDENTITY, DQuat::IDENTITY),
            capture,
            &Stereo::new(0.0, 0.0),
        )
    }

    /// [`Self::render`] for eyes on a neck: eye e's camera looks out of
    /// `base_from_neck[e] · R_e` (DESIGN §8), the neck at its capture, past
    /// the eyelid closed by `eyelid_closed[e]` (0 open, 1 shut; DESIGN §9).
    pub fn render_on(
        &self,
        compositor: &Compositor,
        base_from_neck: &Stereo<DQuat>,
        capture: &Stereo<EyeAngles>,
        eyelid_closed: &Stereo<f64>,
    ) -> Result<(), CompositorError> {
        let mut encoder = self
            .gpu
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("simcam"),
            });
        for eye in Eye::BOTH {
            self.encode_on(
                compositor,
                &mut encoder,
                eye,
                base_from_neck[eye],
                &capture[eye],
                eyelid_closed[eye],
            )?;
        }
        self.gpu.queue.submit([encoder.finish()]);
        Ok(())
    }

    /// Records one eye's camera render at `angles` into `encoder`.
    pub fn encode(
        &self,
        compositor: &Compositor,
        encoder: &mut wgpu::CommandEncoder,
        eye: Eye,
        angles: &EyeAngles,
    ) -> Result<(), CompositorError> {
        self.encode_on(compositor, encoder, eye, DQuat::IDENTITY, angles, 0.0)
    }

    /// [`Self::encode`] for a camera on a neck at `base_from_neck`, past
    /// the eyelid closed by `eyelid_closed`.
    pub fn encode_on(
        &self,
        compositor: &Compositor,
        encoder: &mut wgpu::CommandEncoder,
        eye: Eye,
        base_from_neck: DQuat,
        angles: &EyeAngles,
        eyelid_closed: f64,
    ) -> Result<(), CompositorError> {
        let r = (DMat3::from_quat(base_from_neck)
            * eye_rotation(angles.tilt_rad, angles.axial(eye)))
        .as_mat3();
        let k = &self.intrinsics[eye];
        let uniform = CameraUniform {
            robot_from_camera: glam::Mat4::from_mat3(r).to_cols_array_2d(),
            intrinsics_px: [
                k.fx_px as f32,
                k.fy_px as f32,
                k.cx_px as f32,
                k.cy_px as f32,
            ],
            eyelid: [
                eyelid_closed.clamp(0.0, 1.0) as f32,
                k.height_px as f32,
                0.0,
                0.0,
            ],
            eyelid_rgb: [
                srgb8_to_linear(EYELID_SRGB8[0]),
                srgb8_to_linear(EYELID_SRGB8[1]),
                srgb8_to_linear(EYELID_SRGB8[2]),
                1.0,
            ],
        };
        self.gpu
            .queue
            .write_buffer(&self.uniforms[eye], 0, bytemuck::bytes_of(&uniform));
        let view = compositor.texture_view(self.textures[eye])?;
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("simcam"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color::BLACK),
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: None,
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &self.bind_groups[eye], &[]);
        pass.draw(0..3, 0..1);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn target_direction_signs() {
        let left_up = target_direction(0.3, 0.2);
        assert!(left_up.x < 0.0 && left_up.y > 0.0 && left_up.z < 0.0);
        assert!((target_direction(0.0, 0.0) - DVec3::NEG_Z).length() < 1e-15);
    }

    #[test]
    fn panorama_uv_round_trip() {
        for &(u, v) in &[(0.5, 0.5), (0.3, 0.2), (0.9, 0.7), (0.05, 0.45)] {
            let (u2, v2) = panorama_uv(panorama_direction(u, v));
            assert!((u - u2).abs() < 1e-12 && (v - v2).abs() < 1e-12, "{u},{v}");
        }
        // Straight ahead is the centre; left is left of it, up is above.
        let (u, v) = panorama_uv(target_direction(0.2, 0.1));
        assert!(u < 0.5 && v < 0.5);
    }

    #[test]
    fn panorama_has_markers_where_they_belong() {
        let img = build_panorama(720);
        for m in &MARKERS {
            let (u, v) = panorama_uv(m.direction());
            let p = img.get_pixel((u * 720.0) as u32, (v * 360.0) as u32);
            assert_eq!(&p.0[..3], &m.color, "marker {}", m.label);
        }
    }

    #[test]
    fn coordinate_pattern_encodes_coordinates() {
        let img = coordinate_pattern(600, 300);
        assert_eq!(img.get_pixel(300, 270).0, [44, 14, 17, 255]);
    }
}
