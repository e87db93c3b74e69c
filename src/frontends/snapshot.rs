//! Headless eye views of the simulated head: the simulated cameras, the
//! compositor and an off-screen target wired together, plus
//! `gazexr snapshot`'s files (PNGs and `layers.json`, docs/design.md §7).
//!
//! This is glue: it owns no math (eq. 2 is the core's, projection the
//! layer model's) and no control loop; callers say which angles each
//! camera frame was captured at and which angles pose its quad.

use std::path::{Path, PathBuf};

use image::RgbaImage;
use serde::Serialize;

use crate::config::{Config, FovDeg};
use gazexr_core::{
    Eye, EyeAngles, HeadAngles, JointAngles, NeckAngles, QuadPlacement, Stereo, StereoRig,
};
use gazexr_render::compositor::layers::rows_of;
use gazexr_render::compositor::{
    camera_layers, headset_views, Compositor, CompositorError, EyeVisibility, Frame, Layout,
    OffscreenTarget, QuadLayer, Readback, Space, TargetError, View, ViewportPx,
};
use gazexr_render::gpu::{Gpu, GpuError};
use gazexr_render::sim_cameras::{build_panorama, SimCameras};

/// Panorama width for full-size renders (about 11 px per degree).
pub(crate) const PANORAMA_WIDTH_PX: u32 = 4096;

#[derive(Debug, thiserror::Error)]
pub enum SnapshotError {
    #[error(transparent)]
    Gpu(#[from] GpuError),
    #[error(transparent)]
    Compositor(#[from] CompositorError),
    #[error(transparent)]
    Target(#[from] TargetError),
    #[error("cannot write {path}")]
    Write {
        path: PathBuf,
        #[source]
        source: WriteError,
    },
}

/// Why a snapshot file could not be written.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Image(#[from] image::ImageError),
}

/// The simulated cameras composited into the operator's two eye views.
pub struct SimViewer {
    gpu: Gpu,
    compositor: Compositor,
    cameras: SimCameras,
    target: OffscreenTarget,
    views: Stereo<View>,
    rig: StereoRig,
    space: Space,
    readback: Readback,
    layers: Vec<QuadLayer>,
}

impl SimViewer {
    /// Opens the GPU and builds everything for `config` (views from
    /// `config.headset`, cameras from `config.cameras`).
    pub fn new(config: &Config, layout: Layout) -> Result<Self, SnapshotError> {
        let gpu = Gpu::new()?;
        Self::with_gpu(&gpu, config, layout, PANORAMA_WIDTH_PX)
    }

    /// As [`Self::new`] on an open GPU, with a chosen panorama width.
    pub fn with_gpu(
        gpu: &Gpu,
        config: &Config,
        layout: Layout,
        panorama_width_px: u32,
    ) -> Result<Self, SnapshotError> {
        let mut compositor = Compositor::new(gpu);
        let rig = config.rig();
        let cameras = SimCameras::new(
            &mut compositor,
            rig.cameras,
            &build_panorama(panorama_width_px),
        )?;
        let views = headset_views(&config.headset.optics());
        let target = OffscreenTarget::new(
            gpu,
            config.headset.width_px,
            config.headset.height_px,
            layout,
        );
        Ok(Self {
            gpu: gpu.clone(),
            compositor,
            cameras,
            target,
            views,
            rig,
            space: config.display_space(),
            readback: Readback::default(),
            layers: Vec::new(),
        })
    }

    pub fn views(&self) -> &Stereo<View> {
        &self.views
    }

    pub fn rig(&self) -> &StereoRig {
        &self.rig
    }

    /// The layers of the last composited frame.
    pub fn layers(&self) -> &[QuadLayer] {
        &self.layers
    }

    pub fn compositor_mut(&mut self) -> &mut Compositor {
        &mut self.compositor
    }

    pub fn cameras(&self) -> &SimCameras {
        &self.cameras
    }

    /// Renders each camera's image as captured at `capture[e]`.
    pub fn capture(&mut self, capture: &Stereo<EyeAngles>) -> Result<(), SnapshotError> {
        self.cameras.render(&self.compositor, capture)?;
        Ok(())
    }

    /// [`Self::capture`] with the eyes on a neck at `base_from_neck[e]`,
    /// past the eyelid closed by `eyelid_closed[e]` (0 open, 1 shut).
    pub fn capture_on(
        &mut self,
        base_from_neck: &Stereo<glam::DQuat>,
        capture: &Stereo<EyeAngles>,
        eyelid_closed: &Stereo<f64>,
    ) -> Result<(), SnapshotError> {
        self.cameras
            .render_on(&self.compositor, base_from_neck, capture, eyelid_closed)?;
        Ok(())
    }

    /// Composites the current camera images on quads posed from `pose[e]`
    /// (the capture angles of the frame shown, docs/design.md §5), followed by
    /// `extra` layers (a HUD, say) drawn on top in order.
    pub fn composite(
        &mut self,
        pose: &Stereo<EyeAngles>,
        extra: &[QuadLayer],
    ) -> Result<(), SnapshotError> {
        let rest = Stereo::new(NeckAngles::default(), NeckAngles::default());
        self.composite_on(pose, &rest, glam::DQuat::IDENTITY, extra)
    }

    /// [`Self::composite`] with the quads on the neck `neck[e]` (its
    /// capture's), the operator's head turned by `local_from_head` from
    /// the reference, placed by the one rule every display uses
    /// ([`QuadPlacement`], DESIGN §8): world-locked quads go in the local frame.
    pub fn composite_on(
        &mut self,
        pose: &Stereo<EyeAngles>,
        neck: &Stereo<NeckAngles>,
        local_from_head: glam::DQuat,
        extra: &[QuadLayer],
    ) -> Result<(), SnapshotError> {
        let placed =
            QuadPlacement::new(self.rig, self.space).place_both(pose, neck, local_from_head);
        let quads = camera_layers(&self.rig, &placed, &self.cameras.textures(), self.space);
        self.layers.clear();
        self.layers.extend([quads.left, quads.right]);
        self.layers.extend_from_slice(extra);
        let frame = Frame {
            views: &self.views,
            layers: &self.layers,
            headset_from_local: glam::DAffine3::from_quat(local_from_head.inverse()),
        };
        self.compositor.render(&mut self.target, &frame)?;
        Ok(())
    }

    /// Captures and composites at the same joint angles (a still head).
    pub fn render_still(&mut self, joints: &JointAngles) -> Result<(), SnapshotError> {
        self.render_posed(&Posed::eyes(*joints))
    }

    /// Captures at `posed`'s eyes and neck and composites for an operator
    /// whose head is at `posed.head` (DESIGN §8; the neck and the head only
    /// matter to world-locked quads, and the neck to what the cameras see).
    pub fn render_posed(&mut self, posed: &Posed) -> Result<(), SnapshotError> {
        let angles = posed.joints.to_eye_angles();
        let both = Stereo::new(angles, angles);
        let base_from_neck = posed.neck.rotation();
        let eyelid = Stereo::new(posed.eyelid_closed, posed.eyelid_closed);
        self.capture_on(&Stereo::new(base_from_neck, base_from_neck), &both, &eyelid)?;
        self.composite_on(
            &both,
            &Stereo::new(posed.neck, posed.neck),
            posed.head.rotation(),
            &[],
        )
    }

    pub fn read_eye(&mut self, eye: Eye) -> Result<RgbaImage, SnapshotError> {
        Ok(self.target.read_eye(eye)?)
    }

    /// Both eye views side by side (left view on the left).
    pub fn read_side_by_side(&mut self) -> Result<RgbaImage, SnapshotError> {
        Ok(self.target.read_side_by_side()?)
    }

    /// One camera's current image at its own `W × H`.
    pub fn read_camera(&mut self, eye: Eye) -> Result<RgbaImage, SnapshotError> {
        let id = self.cameras.textures()[eye];
        let (width, height) = self.compositor.texture_size(id)?;
        let texture = self.compositor.texture(id)?.clone();
        Ok(self.readback.read(
            &self.gpu,
            &texture,
            ViewportPx {
                x: 0,
                y: 0,
                width,
                height,
            },
        )?)
    }
}

/// A still robot and operator: eye joints, neck joints, the eyelid, and
/// the operator's head relative to the reference.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Posed {
    pub joints: JointAngles,
    pub neck: NeckAngles,
    pub head: HeadAngles,
    /// How closed the robot's eyelid is over its cameras (0 open, 1 shut).
    pub eyelid_closed: f64,
}

impl Posed {
    /// The eyes at `joints`, neck and head straight.
    pub fn eyes(joints: JointAngles) -> Self {
        Self {
            joints,
            ..Self::default()
        }
    }
}

/// `layers.json` (docs/design.md §7), fields in the documented order, and
/// after them the neck, the head and the head's pose in the local frame
/// (DESIGN §8: a `local` layer's pose is in that frame).
#[derive(Debug, Clone, Serialize)]
pub(crate) struct LayersFile {
    pub(crate) joints: JointAngles,
    pub(crate) views: Vec<ViewEntry>,
    pub(crate) layers: Vec<LayerEntry>,
    pub(crate) neck: NeckRecord,
    pub(crate) head: HeadRecord,
    /// 4×4, row-major: the headset frame in the local frame.
    pub(crate) local_from_headset: [[f64; 4]; 4],
}

#[derive(Debug, Clone, Copy, Serialize)]
pub(crate) struct NeckRecord {
    pub(crate) pitch_deg: f64,
    pub(crate) roll_deg: f64,
    pub(crate) yaw_deg: f64,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub(crate) struct HeadRecord {
    pub(crate) yaw_deg: f64,
    pub(crate) pitch_deg: f64,
    pub(crate) roll_deg: f64,
}

#[derive(Debug, Clone, Serialize)]
pub(crate) struct ViewEntry {
    pub(crate) eye: Eye,
    pub(crate) width_px: u32,
    pub(crate) height_px: u32,
    /// 4×4, row-major, metres.
    pub(crate) headset_from_view: [[f64; 4]; 4],
    pub(crate) fov_deg: FovDeg,
}

#[derive(Debug, Clone, Serialize)]
pub(crate) struct LayerEntry {
    pub(crate) name: String,
    pub(crate) space: Space,
    pub(crate) eye_visibility: EyeVisibility,
    /// 4×4, row-major, metres: the quad centre's pose.
    pub(crate) headset_from_layer: [[f64; 4]; 4],
    pub(crate) size_m: [f64; 2],
}

impl LayersFile {
    pub(crate) fn new(posed: &Posed, views: &Stereo<View>, layers: &[QuadLayer]) -> Self {
        let views = Eye::BOTH
            .iter()
            .map(|&eye| {
                let v = &views[eye];
                let [left, right, up, down] = v.fov.to_deg();
                ViewEntry {
                    eye,
                    width_px: v.width_px,
                    height_px: v.height_px,
                    headset_from_view: rows_of(&v.headset_from_view),
                    fov_deg: FovDeg {
                        left,
                        right,
                        up,
                        down,
                    },
                }
            })
            .collect();
        let layers = layers
            .iter()
            .map(|l| LayerEntry {
                name: l.name.clone(),
                space: l.space,
                eye_visibility: l.eye_visibility,
                headset_from_layer: rows_of(&l.headset_from_layer),
                size_m: [l.size_m.x, l.size_m.y],
            })
            .collect();
        let (n, h) = (posed.neck, posed.head);
        Self {
            joints: posed.joints,
            views,
            layers,
            neck: NeckRecord {
                pitch_deg: n.pitch_deg,
                roll_deg: n.roll_deg,
                yaw_deg: n.yaw_deg,
            },
            head: HeadRecord {
                yaw_deg: h.yaw_deg,
                pitch_deg: h.pitch_deg,
                roll_deg: h.roll_deg,
            },
            local_from_headset: rows_of(&glam::DAffine3::from_quat(h.rotation())),
        }
    }

    /// Pretty JSON with each matrix row on one line.
    pub(crate) fn to_json(&self) -> String {
        let text = serde_json::to_string_pretty(self).unwrap_or_default();
        compact_number_arrays(&text)
    }
}

/// Joins arrays whose items are all numbers onto one line.
fn compact_number_arrays(pretty: &str) -> String {
    let mut out = String::with_capacity(pretty.len());
    let mut pending: Option<(String, Vec<String>)> = None;
    for line in pretty.lines() {
        let t = line.trim();
        if let Some((head, items)) = pending.as_mut() {
            if t == "]" || t == "]," {
                out.push_str(&format!("{head}[{}]{}\n", items.join(", "), &t[1..]));
                pending = None;
                continue;
            }
            let item = t.trim_end_matches(',');
            if item.parse::<f64>().is_ok() {
                items.push(item.to_string());
                continue;
            }
            // Not a number array after all: put it back as it was.
            out.push_str(head);
            out.push_str("[\n");
            let indent = " ".repeat(head.len() - head.trim_start().len() + 2);
            // Every item before a non-number one had its comma.
            for item in items.iter() {
                out.push_str(&format!("{indent}{item},\n"));
            }
            pending = None;
        }
        if let Some(head) = line.strip_suffix('[') {
            pending = Some((head.to_string(), Vec::new()));
            continue;
        }
        out.push_str(line);
        out.push('\n');
    }
    out
}

/// The files `gazexr snapshot` wrote.
#[derive(Debug, Clone)]
pub struct SnapshotFiles {
    pub paths: Vec<PathBuf>,
    pub adapter: String,
}

/// Renders the simulated cameras at `posed`, composites both eye views and
/// writes `left.png`, `right.png`, `camera-left.png`, `camera-right.png` and
/// `layers.json` into `out_dir` (created if missing).
pub fn write_snapshot(
    config: &Config,
    posed: &Posed,
    out_dir: &Path,
) -> Result<SnapshotFiles, SnapshotError> {
    let mut viewer = SimViewer::new(config, Layout::PerEye)?;
    viewer.render_posed(posed)?;
    std::fs::create_dir_all(out_dir).map_err(|e| SnapshotError::Write {
        path: out_dir.to_owned(),
        source: e.into(),
    })?;
    let mut paths = Vec::new();
    let mut save = |name: &str, img: &RgbaImage| -> Result<(), SnapshotError> {
        let path = out_dir.join(name);
        img.save(&path).map_err(|e| SnapshotError::Write {
            path: path.clone(),
            source: e.into(),
        })?;
        paths.push(path);
        Ok(())
    };
    for eye in Eye::BOTH {
        save(&format!("{}.png", eye.name()), &viewer.read_eye(eye)?)?;
        save(
            &format!("camera-{}.png", eye.name()),
            &viewer.read_camera(eye)?,
        )?;
    }
    let path = out_dir.join("layers.json");
    let text = LayersFile::new(posed, viewer.views(), viewer.layers()).to_json();
    std::fs::write(&path, text).map_err(|e| SnapshotError::Write {
        path: path.clone(),
        source: e.into(),
    })?;
    paths.push(path);
    Ok(SnapshotFiles {
        paths,
        adapter: viewer.gpu.describe(),
    })
}
