//! The fovea of each camera image and the warp that codes it (DESIGN §11):
//! where on the image the operator looks (the gaze hit on the quad, eq. 3,
//! in pixels), how large that region is, and the separable warp that keeps
//! it at full pixel density while the periphery is squeezed into a smaller
//! coded image, in both directions.
//!
//! Pure: no I/O, no clock, no image buffers. The robot side resamples with
//! [`FoveaWarp::source_from_coded`]; the viewer's compositor evaluates
//! [`WarpShaderParams`] per fragment, which is [`FoveaWarp::coded_from_source`]
//! in normalised texture coordinates. Pixel coordinates are continuous, as in
//! [`crate::geometry`]: an image spans `[0, W] × [0, H]`, pixel `i` has its
//! centre at `i + 0.5`.

use glam::DVec2;

use crate::geometry::{CameraIntrinsics, StereoRig};
use crate::stereo::Eye;

/// The fovea's default radius, in degrees of visual angle.
///
/// Human acuity halves at about 2° from the fixation point and the fovea
/// proper spans about 5° (a 2.5° radius); a headset's eye tracker adds its
/// error, 0.5–1.1° for the Vive Pro Eye's, and over the long link the gaze
/// that placed the fovea is a round trip older than the frame's display,
/// about 1.5° of smooth pursuit at 30°/s over 50 ms. 2.5 + 1 + 1.5 = 5°.
/// The quads show the camera's angles at one to one (the focal relation,
/// §2), so a camera degree is an operator degree.
pub const DEFAULT_FOVEA_RADIUS_DEG: f64 = 5.0;

/// The least share of a coded axis the periphery keeps: a fovea too wide
/// for the coded image is coded below full density rather than leaving the
/// periphery with (almost) nothing.
pub const MIN_PERIPHERY_SHARE: f64 = 0.25;

/// Coded sizes are multiples of this: H.264's macroblock.
pub const CODED_SIZE_MULTIPLE_PX: u32 = 16;

/// Where an image's fovea is: a centre and a radius in source pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fovea {
    pub centre_px: DVec2,
    pub radius_px: f64,
}

/// `r_px = fx · tan(r_deg)`: a radius in degrees of visual angle as pixels
/// of `camera` (DESIGN §11). Non-finite or negative angles give 0.
pub fn radius_px(camera: &CameraIntrinsics, radius_deg: f64) -> f64 {
    // Beyond 80° the tangent runs away; no fovea is that wide.
    let r = radius_deg.clamp(0.0, 80.0);
    if !r.is_finite() {
        return 0.0;
    }
    (camera.fx_px * r.to_radians().tan()).max(0.0)
}

impl Fovea {
    /// The fovea around `gaze_px` (a gaze hit in camera pixels), or around
    /// the principal point when there is no fresh gaze (`None`, or a value
    /// that is not finite). The radius is at most half the image's smaller
    /// side, and the centre is moved inward so the whole disc lies in the
    /// image: a gaze near (or beyond) a border keeps a full-size fovea
    /// that still holds the gaze point when it is on the image, and the
    /// warp's periphery keeps its density as the fovea moves
    /// ([`FoveaWarp`]).
    pub fn at_pixel(camera: &CameraIntrinsics, gaze_px: Option<DVec2>, radius_px: f64) -> Self {
        let size = DVec2::new(camera.width_px as f64, camera.height_px as f64);
        let principal = DVec2::new(camera.cx_px, camera.cy_px);
        let wanted = gaze_px
            .filter(|p| p.is_finite())
            .or(principal.is_finite().then_some(principal))
            .unwrap_or(size / 2.0);
        let radius_px = if radius_px.is_finite() {
            radius_px.clamp(0.0, size.min_element() / 2.0)
        } else {
            0.0
        };
        let centre_px = wanted.clamp(DVec2::splat(radius_px), size - radius_px);
        Self {
            centre_px,
            radius_px,
        }
    }

    /// The fovea of a gaze hit on a quad (eq. 3, image frame, metres) of a
    /// quad at `depth_m`, `radius_deg` wide ([`radius_px`]); `None` for no
    /// fresh gaze. See [`Fovea::at_pixel`].
    pub fn from_gaze_hit(
        camera: &CameraIntrinsics,
        depth_m: f64,
        hit_m: Option<DVec2>,
        radius_deg: f64,
    ) -> Self {
        let gaze_px = hit_m.map(|hit| camera.hit_to_pixel(hit, depth_m));
        Self::at_pixel(camera, gaze_px, radius_px(camera, radius_deg))
    }

    /// [`Fovea::from_gaze_hit`] for eye `eye`'s quad of `rig`: the camera it
    /// shows, at the rig's depth.
    pub fn for_eye(rig: &StereoRig, eye: Eye, hit_m: Option<DVec2>, radius_deg: f64) -> Self {
        Self::from_gaze_hit(&rig.cameras[rig.shows(eye)], rig.depth_m, hit_m, radius_deg)
    }

    /// The centre and radius as the frame's metadata carries them.
    pub fn to_f32(&self) -> ([f32; 2], f32) {
        (
            [self.centre_px.x as f32, self.centre_px.y as f32],
            self.radius_px as f32,
        )
    }
}

/// The coded size for `source_px` scaled by `fraction` per axis, rounded
/// to a multiple of [`CODED_SIZE_MULTIPLE_PX`], at least one multiple and
/// at most the source (rounded down to a multiple). A fraction of 1 or
/// more, or a source smaller than one multiple, codes the source's own
/// size (no squeeze).
pub fn coded_size_px(source_px: [u32; 2], fraction: f64) -> [u32; 2] {
    source_px.map(|s| {
        let m = CODED_SIZE_MULTIPLE_PX;
        if fraction.is_nan() || fraction >= 1.0 || s < m {
            return s;
        }
        let wanted = (s as f64 * fraction.max(0.0) / m as f64).round() as u32 * m;
        wanted.clamp(m, s / m * m)
    })
}

/// One axis of the warp: a continuous, strictly increasing, piecewise
/// linear map from source pixels `[0, S]` onto coded pixels `[0, C]` with
/// knots at the fovea's ends `a`, `b`: density `dc/ds` is the fovea's
/// (1 where it fits) inside `[a, b]` and the periphery's on either side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisWarp {
    pub source_px: f64,
    pub coded_px: f64,
    /// The fovea's start and end in source pixels, `0 ≤ a ≤ b ≤ S`.
    pub fovea_source_px: [f64; 2],
    /// The same points in coded pixels.
    pub fovea_coded_px: [f64; 2],
}

impl AxisWarp {
    /// The axis warp for a fovea `[centre − radius, centre + radius]`
    /// (clipped to the image) on an axis `source_px` long coded in
    /// `coded_px`. Any input gives a valid warp: sizes below one pixel are
    /// taken as one, a centre that is not finite as the axis's middle, a
    /// radius that is not finite or negative as 0 (a uniform squeeze).
    pub fn new(source_px: f64, coded_px: f64, centre_px: f64, radius_px: f64) -> Self {
        let s = if source_px.is_finite() {
            source_px.max(1.0)
        } else {
            1.0
        };
        let c = if coded_px.is_finite() {
            coded_px.max(1.0)
        } else {
            1.0
        };
        let centre = if centre_px.is_finite() {
            centre_px
        } else {
            s / 2.0
        };
        let radius = if radius_px.is_finite() {
            radius_px.max(0.0)
        } else {
            0.0
        };
        let a = (centre - radius).clamp(0.0, s);
        let b = (centre + radius).clamp(a, s);
        let width = b - a;
        // Full density where the fovea fits beside the periphery's share;
        // never below the uniform squeeze, so the periphery is never the
        // denser part.
        let uniform = c / s;
        let fits = if width > 0.0 {
            ((1.0 - MIN_PERIPHERY_SHARE) * c / width).min(1.0)
        } else {
            1.0
        };
        let fovea_density = fits.max(uniform);
        let periphery_px = s - width;
        let periphery_density = if periphery_px > 1e-9 {
            (c - fovea_density * width) / periphery_px
        } else {
            fovea_density
        };
        let mut coded_start = a * periphery_density;
        // At full density, shift the fovea by whole pixels only, so its
        // pixels are copied, not interpolated (no blur at the fovea, both
        // ways); the two sides' densities then differ a little. Kept only
        // where neither side loses more than half its density.
        if fovea_density == 1.0 && width > 0.0 {
            let aligned = a - (a - coded_start).round();
            let left = if a > 0.0 {
                aligned / a
            } else {
                periphery_density
            };
            let right = if s - b > 0.0 {
                (c - aligned - width) / (s - b)
            } else {
                periphery_density
            };
            let least = 0.5 * periphery_density;
            if aligned >= 0.0 && aligned + width <= c && left >= least && right >= least {
                coded_start = aligned;
            }
        }
        Self {
            source_px: s,
            coded_px: c,
            fovea_source_px: [a, b],
            fovea_coded_px: [coded_start, coded_start + fovea_density * width],
        }
    }

    /// The identity on an axis `size_px` long.
    pub fn identity(size_px: f64) -> Self {
        let s = if size_px.is_finite() {
            size_px.max(1.0)
        } else {
            1.0
        };
        Self {
            source_px: s,
            coded_px: s,
            fovea_source_px: [0.0, s],
            fovea_coded_px: [0.0, s],
        }
    }

    /// `dc/ds` before, inside and after the fovea.
    pub fn densities(&self) -> [f64; 3] {
        let [a, b] = self.fovea_source_px;
        let [ca, cb] = self.fovea_coded_px;
        let slope = |dc: f64, ds: f64, otherwise: f64| if ds > 0.0 { dc / ds } else { otherwise };
        let fovea = slope(cb - ca, b - a, self.coded_px / self.source_px);
        [
            slope(ca, a, fovea),
            fovea,
            slope(self.coded_px - cb, self.source_px - b, fovea),
        ]
    }

    /// The density `dc/ds` at source pixel `s` (the fovea's at its ends).
    pub fn density_at_source(&self, s: f64) -> f64 {
        let [a, b] = self.fovea_source_px;
        let [before, fovea, after] = self.densities();
        if s < a {
            before
        } else if s <= b {
            fovea
        } else {
            after
        }
    }

    /// Where source pixel coordinate `s` lands in the coded image: what the
    /// viewer evaluates per fragment. Linear beyond `[0, S]` with the end
    /// pieces' densities.
    pub fn coded_from_source(&self, s: f64) -> f64 {
        let [a, b] = self.fovea_source_px;
        let [ca, cb] = self.fovea_coded_px;
        let [before, fovea, after] = self.densities();
        if s < a {
            s * before
        } else if s < b {
            ca + (s - a) * fovea
        } else {
            cb + (s - b) * after
        }
    }

    /// The inverse of [`Self::coded_from_source`]: the source coordinate a
    /// coded pixel coordinate shows, what the robot side resamples.
    pub fn source_from_coded(&self, c: f64) -> f64 {
        let [a, b] = self.fovea_source_px;
        let [ca, cb] = self.fovea_coded_px;
        let [before, fovea, after] = self.densities();
        if c < ca {
            c / before
        } else if c < cb {
            a + (c - ca) / fovea
        } else {
            b + (c - cb) / after
        }
    }

    /// This axis for the shader, in normalised coordinates `u = s/S`,
    /// `v = c/C`: the knots `[a/S, b/S, ca/C, cb/C]` and the slopes
    /// `dv/du` before, inside and after the fovea (and a pad).
    pub fn shader_params(&self) -> ([f32; 4], [f32; 4]) {
        let (s, c) = (self.source_px, self.coded_px);
        let [a, b] = self.fovea_source_px;
        let [ca, cb] = self.fovea_coded_px;
        let scale = s / c;
        let [before, fovea, after] = self.densities();
        (
            [
                (a / s) as f32,
                (b / s) as f32,
                (ca / c) as f32,
                (cb / c) as f32,
            ],
            [
                (before * scale) as f32,
                (fovea * scale) as f32,
                (after * scale) as f32,
                0.0,
            ],
        )
    }
}

/// The separable foveation warp of one frame: a source image
/// `source_size_px` (the camera's) coded as an image `coded_size_px`, with
/// the fovea at (about) full pixel density.
///
/// A pure function of what each frame's metadata carries (source and coded
/// sizes, the fovea's centre and radius as f32), so robot and viewer build
/// the same warp. One density per side and axis: while the fovea moves
/// inside the image the periphery's pixels keep (nearly) their coded
/// positions, and motion compensation still finds them.
///
/// In the [`FoveaLayout::Inset`] layout, `x` and `y` are the uniform
/// squeeze of the whole image into the coded image's left part (the base)
/// and [`FoveaWarp::inset`] places the fovea's full-density crop beside it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FoveaWarp {
    pub x: AxisWarp,
    pub y: AxisWarp,
    pub inset: Option<FoveaInset>,
}

/// How a frame's fovea is coded (DESIGN §11).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FoveaLayout {
    /// One separable, piecewise linear warp ([`FoveaWarp::new`]): the
    /// fovea's rows and columns keep full density across the image, so a
    /// move of the gaze changes most of the coded image.
    Separable,
    /// The whole image squeezed uniformly (the base) with the fovea's
    /// square at full density beside it ([`FoveaWarp::inset_for`]): the
    /// base does not depend on the gaze, so a saccade changes the crop
    /// alone, and the coded image stays a translation of the last one
    /// everywhere else.
    #[default]
    Inset,
}

impl FoveaLayout {
    /// The coded image's size for a fovea of `radius_px` at a `fraction`
    /// squeeze ([`coded_size_px`], [`inset_coded_size_px`]).
    pub fn coded_size_px(
        self,
        source_size_px: [u32; 2],
        fraction: f64,
        radius_px: f32,
    ) -> [u32; 2] {
        match self {
            FoveaLayout::Separable => coded_size_px(source_size_px, fraction),
            FoveaLayout::Inset => inset_coded_size_px(source_size_px, fraction, radius_px),
        }
    }

    /// The other layout (the video bench codes both).
    pub fn other(self) -> Self {
        match self {
            FoveaLayout::Separable => FoveaLayout::Inset,
            FoveaLayout::Inset => FoveaLayout::Separable,
        }
    }

    /// Its name in the config (`link.foveation`) and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            FoveaLayout::Separable => "separable",
            FoveaLayout::Inset => "inset",
        }
    }
}

impl std::str::FromStr for FoveaLayout {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        [FoveaLayout::Inset, FoveaLayout::Separable]
            .into_iter()
            .find(|l| l.name() == text)
            .ok_or_else(|| format!("`{text}`: inset or separable"))
    }
}

/// The fovea's crop in the [`FoveaLayout::Inset`] layout: a square of the
/// source copied at full density into the coded image, right of the base,
/// shown within a disc around the fovea's centre that fades into the base
/// over [`INSET_FEATHER_PX`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FoveaInset {
    /// The whole coded image: the base, then the strip that holds the crop.
    pub coded_size_px: [u32; 2],
    /// The crop's top-left corner in the source, whole pixels.
    pub crop_source_px: [u32; 2],
    /// The crop's top-left corner in the coded image: `[base width, 0]`.
    pub crop_coded_px: [u32; 2],
    pub crop_side_px: u32,
    /// The fovea's centre (source pixels): the crop is shown alone within
    /// `blend_radii_px[0]` of it and not at all beyond `blend_radii_px[1]`.
    pub centre_px: DVec2,
    pub blend_radii_px: [f64; 2],
}

/// Source pixels over which the inset's crop fades into the base.
pub const INSET_FEATHER_PX: f64 = 8.0;

/// The side of the inset's crop for a fovea of `radius_px`: the fovea and
/// the feather each side, even, at most the source's shorter side (even);
/// 0 for no fovea.
pub fn inset_crop_side_px(source_size_px: [u32; 2], radius_px: f32) -> u32 {
    if !(radius_px.is_finite() && radius_px > 0.0) {
        return 0;
    }
    let most = source_size_px[0].min(source_size_px[1]) / 2 * 2;
    let wanted = 2.0 * (f64::from(radius_px).ceil() + INSET_FEATHER_PX);
    (wanted.min(f64::from(most)) as u32) / 2 * 2
}

/// The coded size of the inset layout: the base at `fraction`
/// ([`coded_size_px`]) and a strip of whole macroblocks for the crop, as
/// tall as the base or the crop, whichever is taller.
pub fn inset_coded_size_px(source_size_px: [u32; 2], fraction: f64, radius_px: f32) -> [u32; 2] {
    let base = coded_size_px(source_size_px, fraction);
    let side = inset_crop_side_px(source_size_px, radius_px);
    if side == 0 {
        return base;
    }
    let strip = side.div_ceil(CODED_SIZE_MULTIPLE_PX) * CODED_SIZE_MULTIPLE_PX;
    [base[0] + strip, base[1].max(strip)]
}

/// The warp for the viewer's shader, in normalised texture coordinates:
/// per axis the knots `[a_u, b_u, a_v, b_v]` and the slopes
/// `[before, fovea, after, 0]` (four `vec4<f32>` in WGSL). The identity
/// gives `v = u` exactly in f32.
///
/// The inset layout's crop adds five more `vec4` ([`WarpShaderParams::inset`]):
/// `[base extent u, v, base's last u, v]` (the separable result is scaled
/// into the base and kept off the crop's strip), `[source width, height,
/// fovea centre x, y]` (pixels), `[inner radius, outer radius, 0, 0]`,
/// `[crop scale u, v, crop offset u, v]` (crop uv = source uv · scale +
/// offset) and the crop's first and last uv. The separable warps' radii are
/// negative: the crop's weight is 0 and the base is the separable result
/// exactly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WarpShaderParams {
    pub x_knots: [f32; 4],
    pub x_slopes: [f32; 4],
    pub y_knots: [f32; 4],
    pub y_slopes: [f32; 4],
    pub inset: [[f32; 4]; 5],
}

/// Where the shader samples the coded texture for one source texture
/// coordinate: the base's and the crop's coordinates and the crop's weight.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CodedSample {
    pub base_uv: [f32; 2],
    pub crop_uv: [f32; 2],
    pub crop_weight: f32,
}

impl FoveaWarp {
    pub fn new(
        source_size_px: [u32; 2],
        coded_size_px: [u32; 2],
        centre_px: [f32; 2],
        radius_px: f32,
    ) -> Self {
        let axis = |k: usize| {
            AxisWarp::new(
                source_size_px[k] as f64,
                coded_size_px[k] as f64,
                centre_px[k] as f64,
                radius_px as f64,
            )
        };
        Self {
            x: axis(0),
            y: axis(1),
            inset: None,
        }
    }

    /// The warp of `fovea` in `layout` for a `fraction` squeeze
    /// ([`coded_size_px`], [`inset_coded_size_px`]), through the f32s that
    /// the frame's metadata carries.
    pub fn for_fovea(
        layout: FoveaLayout,
        source_size_px: [u32; 2],
        fraction: f64,
        fovea: &Fovea,
    ) -> Self {
        let (centre_px, radius_px) = fovea.to_f32();
        let coded = layout.coded_size_px(source_size_px, fraction, radius_px);
        // The size is the layout's own, so the crop always has its room.
        Self::from_metadata(layout, source_size_px, coded, centre_px, radius_px)
            .unwrap_or_else(|| Self::uniform(source_size_px, coded))
    }

    /// The warp a frame's metadata describes: its layout, the source and
    /// coded sizes, the fovea's centre and radius. `None` for an inset
    /// with no room for its crop ([`FoveaWarp::inset_for`]).
    pub fn from_metadata(
        layout: FoveaLayout,
        source_size_px: [u32; 2],
        coded_size_px: [u32; 2],
        centre_px: [f32; 2],
        radius_px: f32,
    ) -> Option<Self> {
        match layout {
            FoveaLayout::Separable => Some(Self::new(
                source_size_px,
                coded_size_px,
                centre_px,
                radius_px,
            )),
            FoveaLayout::Inset => {
                Self::inset_for(source_size_px, coded_size_px, centre_px, radius_px)
            }
        }
    }

    /// The inset layout's warp from what a frame's metadata carries; `None`
    /// where the coded size has no room for the crop that the radius asks
    /// (a peer's inconsistent metadata). No fovea (a radius of 0) is the
    /// uniform squeeze.
    pub fn inset_for(
        source_size_px: [u32; 2],
        coded_size_px: [u32; 2],
        centre_px: [f32; 2],
        radius_px: f32,
    ) -> Option<Self> {
        let side = inset_crop_side_px(source_size_px, radius_px);
        if side == 0 {
            return Some(Self::uniform(source_size_px, coded_size_px));
        }
        let strip = side.div_ceil(CODED_SIZE_MULTIPLE_PX) * CODED_SIZE_MULTIPLE_PX;
        let [cw, ch] = coded_size_px;
        if cw <= strip || ch < side {
            return None;
        }
        let base_w = cw - strip;
        let centre = DVec2::new(f64::from(centre_px[0]), f64::from(centre_px[1]));
        let half = f64::from(side) / 2.0;
        let corner = |k: usize| {
            let c = if centre[k].is_finite() {
                centre[k]
            } else {
                f64::from(source_size_px[k]) / 2.0
            };
            (c - half)
                .round()
                .clamp(0.0, f64::from(source_size_px[k] - side)) as u32
        };
        let crop_source_px = [corner(0), corner(1)];
        // The disc is the fovea's own; a centre that is not finite (a
        // peer's) takes the crop's middle.
        let centre = if centre.is_finite() {
            centre
        } else {
            u32s(crop_source_px) + half
        };
        let mut warp = Self::uniform(source_size_px, [base_w, ch]);
        warp.inset = Some(FoveaInset {
            coded_size_px,
            crop_source_px,
            crop_coded_px: [base_w, 0],
            crop_side_px: side,
            centre_px: centre,
            blend_radii_px: [half - INSET_FEATHER_PX, half],
        });
        Some(warp)
    }

    /// The whole image squeezed evenly, its knots fixed at the middle so
    /// that the warp is the same value wherever the fovea is.
    pub fn uniform(source_size_px: [u32; 2], coded_size_px: [u32; 2]) -> Self {
        let middle = source_size_px.map(|s| s as f32 / 2.0);
        Self::new(source_size_px, coded_size_px, middle, 0.0)
    }

    pub fn identity(size_px: [u32; 2]) -> Self {
        Self {
            x: AxisWarp::identity(size_px[0] as f64),
            y: AxisWarp::identity(size_px[1] as f64),
            inset: None,
        }
    }

    /// The coded image's size in pixels.
    pub fn coded_size_px(&self) -> [u32; 2] {
        match &self.inset {
            Some(inset) => inset.coded_size_px,
            None => [self.x.coded_px as u32, self.y.coded_px as u32],
        }
    }

    /// The base's size: the part the separable `x` and `y` code into.
    pub fn base_size_px(&self) -> [u32; 2] {
        [self.x.coded_px as u32, self.y.coded_px as u32]
    }

    /// The crop's weight at source pixel `source_px`: 1 within the inner
    /// radius, 0 beyond the outer (and without an inset), linear between.
    pub fn crop_weight(&self, source_px: DVec2) -> f64 {
        self.inset.map_or(0.0, |inset| {
            let [inner, outer] = inset.blend_radii_px;
            let d = source_px.distance(inset.centre_px);
            ((outer - d) / (outer - inner)).clamp(0.0, 1.0)
        })
    }

    pub fn source_size_px(&self) -> [u32; 2] {
        [self.x.source_px as u32, self.y.source_px as u32]
    }

    /// Where source pixel `source_px` is coded: in the crop where the crop
    /// shows it alone, else in the base (or the separable warp's image).
    pub fn coded_from_source(&self, source_px: DVec2) -> DVec2 {
        if let Some(inset) = self.inset.filter(|_| self.crop_weight(source_px) >= 1.0) {
            return source_px - u32s(inset.crop_source_px) + u32s(inset.crop_coded_px);
        }
        DVec2::new(
            self.x.coded_from_source(source_px.x),
            self.y.coded_from_source(source_px.y),
        )
    }

    /// The source pixel a coded pixel shows: the crop's square, the base,
    /// or (the strip's unused part) `None`.
    pub fn source_from_coded(&self, coded_px: DVec2) -> Option<DVec2> {
        let base = self.base_size_px();
        if coded_px.x < f64::from(base[0]) || self.inset.is_none() {
            return Some(DVec2::new(
                self.x.source_from_coded(coded_px.x),
                self.y.source_from_coded(coded_px.y),
            ));
        }
        let inset = self.inset?;
        let within = coded_px - u32s(inset.crop_coded_px);
        let side = f64::from(inset.crop_side_px);
        (within.cmpge(DVec2::ZERO).all() && within.cmplt(DVec2::splat(side)).all())
            .then(|| within + u32s(inset.crop_source_px))
    }

    pub fn shader_params(&self) -> WarpShaderParams {
        let (x_knots, x_slopes) = self.x.shader_params();
        let (y_knots, y_slopes) = self.y.shader_params();
        let inset = match &self.inset {
            None => WarpShaderParams::IDENTITY.inset,
            Some(inset) => {
                let coded = u32s(inset.coded_size_px);
                let base = u32s(self.base_size_px());
                let source = u32s(self.source_size_px());
                let crop = u32s(inset.crop_coded_px);
                let side = f64::from(inset.crop_side_px);
                let scale = source / coded;
                let offset = (crop - u32s(inset.crop_source_px)) / coded;
                let first = (crop + 0.5) / coded;
                let last = (crop + side - 0.5) / coded;
                let f = |v: f64| v as f32;
                [
                    [
                        f(base.x / coded.x),
                        f(base.y / coded.y),
                        f((base.x - 0.5) / coded.x),
                        f((base.y - 0.5) / coded.y),
                    ],
                    [
                        f(source.x),
                        f(source.y),
                        f(inset.centre_px.x),
                        f(inset.centre_px.y),
                    ],
                    [
                        f(inset.blend_radii_px[0]),
                        f(inset.blend_radii_px[1]),
                        0.0,
                        0.0,
                    ],
                    [f(scale.x), f(scale.y), f(offset.x), f(offset.y)],
                    [f(first.x), f(first.y), f(last.x), f(last.y)],
                ]
            }
        };
        WarpShaderParams {
            x_knots,
            x_slopes,
            y_knots,
            y_slopes,
            inset,
        }
    }
}

fn u32s(v: [u32; 2]) -> DVec2 {
    DVec2::new(f64::from(v[0]), f64::from(v[1]))
}

impl WarpShaderParams {
    pub const IDENTITY: Self = Self {
        x_knots: [0.0, 1.0, 0.0, 1.0],
        x_slopes: [1.0, 1.0, 1.0, 0.0],
        y_knots: [0.0, 1.0, 0.0, 1.0],
        y_slopes: [1.0, 1.0, 1.0, 0.0],
        inset: [
            [1.0, 1.0, 1.0, 1.0],
            [1.0, 1.0, 0.0, 0.0],
            [-2.0, -1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 1.0],
        ],
    };

    /// The shader's arithmetic on the CPU, in f32 as the GPU does it: the
    /// base's coded texture coordinate for a source (quad) texture
    /// coordinate (the separable warp's, scaled into the base). The shader
    /// must evaluate exactly these expressions.
    pub fn coded_uv_from_source_uv(&self, uv: [f32; 2]) -> [f32; 2] {
        let [extent, last] = [
            [self.inset[0][0], self.inset[0][1]],
            [self.inset[0][2], self.inset[0][3]],
        ];
        [
            (axis_f32(&self.x_knots, &self.x_slopes, uv[0]) * extent[0]).min(last[0]),
            (axis_f32(&self.y_knots, &self.y_slopes, uv[1]) * extent[1]).min(last[1]),
        ]
    }

    /// Both of the shader's samples for source coordinate `uv`, with the
    /// crop's weight, in f32 as the shader computes them.
    pub fn coded_sample(&self, uv: [f32; 2]) -> CodedSample {
        let [size_x, size_y, cx, cy] = self.inset[1];
        let [inner, outer, _, _] = self.inset[2];
        let [scale_x, scale_y, offset_x, offset_y] = self.inset[3];
        let [first_x, first_y, last_x, last_y] = self.inset[4];
        let (dx, dy) = (uv[0] * size_x - cx, uv[1] * size_y - cy);
        let d = (dx * dx + dy * dy).sqrt();
        CodedSample {
            base_uv: self.coded_uv_from_source_uv(uv),
            crop_uv: [
                (uv[0] * scale_x + offset_x).clamp(first_x, last_x),
                (uv[1] * scale_y + offset_y).clamp(first_y, last_y),
            ],
            crop_weight: ((outer - d) / (outer - inner)).clamp(0.0, 1.0),
        }
    }

    /// Whether any source coordinate takes the crop: the inset layout's.
    pub fn has_crop(&self) -> bool {
        self.inset[2][1] > 0.0
    }

    /// All 36 floats as nine `vec4`, in the order of the fields (the
    /// uniform's layout).
    pub fn to_vec4s(&self) -> [[f32; 4]; 9] {
        let [a, b, c, d, e] = self.inset;
        [
            self.x_knots,
            self.x_slopes,
            self.y_knots,
            self.y_slopes,
            a,
            b,
            c,
            d,
            e,
        ]
    }
}

fn axis_f32(knots: &[f32; 4], slopes: &[f32; 4], u: f32) -> f32 {
    if u < knots[0] {
        u * slopes[0]
    } else if u < knots[1] {
        knots[2] + (u - knots[0]) * slopes[1]
    } else {
        knots[3] + (u - knots[1]) * slopes[2]
    }
}
