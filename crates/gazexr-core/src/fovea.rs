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
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FoveaWarp {
    pub x: AxisWarp,
    pub y: AxisWarp,
}

/// The warp for the viewer's shader, in normalised texture coordinates:
/// per axis the knots `[a_u, b_u, a_v, b_v]` and the slopes
/// `[before, fovea, after, 0]` (four `vec4<f32>` in WGSL). The identity
/// gives `v = u` exactly in f32.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WarpShaderParams {
    pub x_knots: [f32; 4],
    pub x_slopes: [f32; 4],
    pub y_knots: [f32; 4],
    pub y_slopes: [f32; 4],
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
        }
    }

    /// The warp of `fovea` for a `fraction` squeeze ([`coded_size_px`]),
    /// through the f32s that the frame's metadata carries.
    pub fn for_fovea(source_size_px: [u32; 2], fraction: f64, fovea: &Fovea) -> Self {
        let (centre_px, radius_px) = fovea.to_f32();
        Self::new(
            source_size_px,
            coded_size_px(source_size_px, fraction),
            centre_px,
            radius_px,
        )
    }

    pub fn identity(size_px: [u32; 2]) -> Self {
        Self {
            x: AxisWarp::identity(size_px[0] as f64),
            y: AxisWarp::identity(size_px[1] as f64),
        }
    }

    /// The coded image's size in pixels.
    pub fn coded_size_px(&self) -> [u32; 2] {
        [self.x.coded_px as u32, self.y.coded_px as u32]
    }

    pub fn source_size_px(&self) -> [u32; 2] {
        [self.x.source_px as u32, self.y.source_px as u32]
    }

    pub fn coded_from_source(&self, source_px: DVec2) -> DVec2 {
        DVec2::new(
            self.x.coded_from_source(source_px.x),
            self.y.coded_from_source(source_px.y),
        )
    }

    pub fn source_from_coded(&self, coded_px: DVec2) -> DVec2 {
        DVec2::new(
            self.x.source_from_coded(coded_px.x),
            self.y.source_from_coded(coded_px.y),
        )
    }

    pub fn shader_params(&self) -> WarpShaderParams {
        let (x_knots, x_slopes) = self.x.shader_params();
        let (y_knots, y_slopes) = self.y.shader_params();
        WarpShaderParams {
            x_knots,
            x_slopes,
            y_knots,
            y_slopes,
        }
    }
}

impl WarpShaderParams {
    pub const IDENTITY: Self = Self {
        x_knots: [0.0, 1.0, 0.0, 1.0],
        x_slopes: [1.0, 1.0, 1.0, 0.0],
        y_knots: [0.0, 1.0, 0.0, 1.0],
        y_slopes: [1.0, 1.0, 1.0, 0.0],
    };

    /// The shader's arithmetic on the CPU, in f32 as the GPU does it: the
    /// coded texture coordinate for a source (quad) texture coordinate.
    /// The shader must evaluate exactly these expressions.
    pub fn coded_uv_from_source_uv(&self, uv: [f32; 2]) -> [f32; 2] {
        [
            axis_f32(&self.x_knots, &self.x_slopes, uv[0]),
            axis_f32(&self.y_knots, &self.y_slopes, uv[1]),
        ]
    }

    /// All sixteen floats, in the order of the fields (the uniform's layout).
    pub fn to_array(&self) -> [f32; 16] {
        let mut out = [0.0; 16];
        for (k, part) in [self.x_knots, self.x_slopes, self.y_knots, self.y_slopes]
            .iter()
            .enumerate()
        {
            out[4 * k..4 * k + 4].copy_from_slice(part);
        }
        out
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
