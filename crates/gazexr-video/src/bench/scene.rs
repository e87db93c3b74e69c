//! The bench's camera sequence: real photographs as the world, seen by two
//! cameras (left and right, a small horizontal offset apart) whose eyes
//! follow an operator's gaze (saccades to new points, smooth pursuit of a
//! moving one) as gazexr's controller moves them (a proportional law with a
//! speed limit), zooming slowly in and out, with sensor noise (read noise
//! plus shot noise, seeded). Simulated worlds compress unrealistically
//! well; photographs with noise do not.

use glam::DVec2;
use image::imageops::FilterType;
use image::RgbImage;

/// Per-pixel sensor noise: Gaussian read noise plus shot noise whose
/// variance grows with the signal, in 8-bit levels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorNoise {
    pub read_sigma: f32,
    /// Shot noise variance per level of signal (level² per level).
    pub shot_variance_per_level: f32,
}

impl Default for SensorNoise {
    /// About σ 2.7 levels at mid-grey, 3.5 at white: a small robot camera
    /// in indoor light.
    fn default() -> Self {
        Self {
            read_sigma: 1.5,
            shot_variance_per_level: 0.04,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneConfig {
    pub size_px: [u32; 2],
    pub frame_rate_hz: f64,
    pub seconds_per_photo: f64,
    /// The right camera's view is this far right of the left's (world px).
    pub stereo_offset_px: f64,
    /// The eyes' gain (1/s) and top speed (px/s): gazexr's `control.gain`
    /// and `max_velocity_deg_s` (2, 20°/s ≈ 254 px/s at fx 726 px).
    pub eye_gain_per_s: f64,
    pub eye_max_speed_px_s: f64,
    pub noise: SensorNoise,
    pub seed: u64,
}

/// One moment of both cameras: their images and where the operator looks
/// on each (camera pixels).
pub struct StereoFrame {
    pub images: [RgbImage; 2],
    pub gaze_px: [DVec2; 2],
    /// The first frame of a new photograph (not the sequence's first): a
    /// cut, where both cameras' whole image changes at once.
    pub cut: bool,
}

/// SplitMix64: a small seeded generator, enough for noise and motion.
#[derive(Debug, Clone)]
pub struct SplitMix(u64);

impl SplitMix {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// About N(0, 1): the sum of four uniforms (Irwin–Hall), rescaled; the
    /// tails end at ±3.5σ, which sensor noise does not miss.
    pub fn normal(&mut self) -> f32 {
        let r = self.next_u64();
        let sum: u32 = (0..4).map(|k| ((r >> (16 * k)) & 0xffff) as u32).sum();
        // Mean 2·65535, variance 4·65536²/12.
        (sum as f32 - 131_070.0) * (3.0f32.sqrt() / 65_536.0)
    }
}

/// Where the gaze goes next, and how.
enum Gaze {
    Fixate,
    Pursue(DVec2),
}

pub struct Scene {
    worlds: Vec<RgbImage>,
    config: SceneConfig,
    rng: SplitMix,
    frame: u64,
    photo: usize,
    /// The left camera's view centre and the gaze target, world pixels.
    view_px: DVec2,
    target_px: DVec2,
    gaze: Gaze,
    next_change_s: f64,
}

/// The world is the photo scaled so the view spans a little over half of
/// it: room to pan.
const WORLD_PER_VIEW: f64 = 1.8;

impl Scene {
    /// `photos` must not be empty.
    pub fn new(photos: &[RgbImage], config: SceneConfig) -> Self {
        let [w, h] = config.size_px.map(|v| v as f64);
        let worlds = photos
            .iter()
            .map(|p| {
                let scale = (WORLD_PER_VIEW * w / p.width() as f64)
                    .max(WORLD_PER_VIEW * h / p.height() as f64);
                let ww = (p.width() as f64 * scale).round() as u32;
                let wh = (p.height() as f64 * scale).round() as u32;
                image::imageops::resize(p, ww, wh, FilterType::Triangle)
            })
            .collect();
        let mut scene = Self {
            worlds,
            config,
            rng: SplitMix::new(config.seed),
            frame: 0,
            photo: usize::MAX,
            view_px: DVec2::ZERO,
            target_px: DVec2::ZERO,
            gaze: Gaze::Fixate,
            next_change_s: 0.0,
        };
        scene.start_photo(0);
        scene
    }

    fn start_photo(&mut self, index: usize) {
        self.photo = index;
        let world = &self.worlds[index];
        let centre = DVec2::new(world.width() as f64, world.height() as f64) / 2.0;
        self.view_px = centre;
        self.target_px = centre;
        self.gaze = Gaze::Fixate;
    }

    fn world_size(&self) -> DVec2 {
        let world = &self.worlds[self.photo];
        DVec2::new(world.width() as f64, world.height() as f64)
    }

    /// The zoom: world pixels per camera pixel, slowly in and out.
    fn zoom(t_s: f64) -> f64 {
        1.0 + 0.08 * (std::f64::consts::TAU * t_s / 4.0).sin()
    }

    /// Keeps a view centre where both cameras' views lie in the world.
    fn clamp_view(&self, centre: DVec2, zoom: f64) -> DVec2 {
        let half =
            DVec2::new(self.config.size_px[0] as f64, self.config.size_px[1] as f64) * zoom / 2.0;
        let lo = half + 1.0;
        let hi = self.world_size() - half - DVec2::new(self.config.stereo_offset_px + 1.0, 1.0);
        centre.clamp(lo, hi.max(lo))
    }

    /// The operator's next move: mostly a saccade to a point in view, now
    /// and then the pursuit of a point gliding at 40-80 px/s.
    fn change_gaze(&mut self, t_s: f64, zoom: f64) {
        let size = DVec2::new(self.config.size_px[0] as f64, self.config.size_px[1] as f64);
        let offset =
            DVec2::new(self.rng.uniform() - 0.5, self.rng.uniform() - 0.5) * 0.7 * size * zoom;
        if self.rng.uniform() < 0.7 {
            self.target_px = self.clamp_view(self.view_px + offset, zoom);
            self.gaze = Gaze::Fixate;
        } else {
            let angle = self.rng.uniform() * std::f64::consts::TAU;
            let speed = 40.0 + 40.0 * self.rng.uniform();
            self.gaze = Gaze::Pursue(DVec2::from_angle(angle) * speed);
        }
        self.next_change_s = t_s + 0.5 + 0.5 * self.rng.uniform();
    }

    /// The next frame of both cameras.
    pub fn next_frame(&mut self) -> StereoFrame {
        let dt = 1.0 / self.config.frame_rate_hz;
        let t_s = self.frame as f64 * dt;
        let photo = ((t_s / self.config.seconds_per_photo) as usize) % self.worlds.len();
        let cut = photo != self.photo && self.frame > 0;
        if photo != self.photo {
            self.start_photo(photo);
            self.next_change_s = t_s + 0.5;
        }
        let zoom = Self::zoom(t_s);
        if t_s >= self.next_change_s {
            self.change_gaze(t_s, zoom);
        }
        if let Gaze::Pursue(velocity) = self.gaze {
            self.target_px = self.clamp_view(self.target_px + velocity * dt, zoom);
        }
        // The eyes: proportional to the error, speed-limited.
        let error = self.target_px - self.view_px;
        let speed =
            (error.length() * self.config.eye_gain_per_s).min(self.config.eye_max_speed_px_s);
        let step = error.normalize_or_zero() * speed * dt;
        self.view_px = self.clamp_view(self.view_px + step, zoom);

        let offset = DVec2::new(self.config.stereo_offset_px, 0.0);
        let centre = DVec2::new(self.config.size_px[0] as f64, self.config.size_px[1] as f64) / 2.0;
        let views = [self.view_px, self.view_px + offset];
        let images = views.map(|v| self.render(v, zoom));
        let gaze_px = views.map(|v| centre + (self.target_px - v) / zoom);
        self.frame += 1;
        StereoFrame {
            images,
            gaze_px,
            cut,
        }
    }

    /// One camera's image: the world around `view_px` at `zoom`, sampled
    /// bilinearly, plus sensor noise.
    fn render(&mut self, view_px: DVec2, zoom: f64) -> RgbImage {
        let world = &self.worlds[self.photo];
        let [w, h] = self.config.size_px;
        let axis = |len: u32, centre: f64, world_len: u32| -> Vec<(usize, usize, f32)> {
            (0..len)
                .map(|i| {
                    let p = centre + (i as f64 + 0.5 - len as f64 / 2.0) * zoom - 0.5;
                    let p0 = p.floor();
                    let last = world_len as f64 - 1.0;
                    let a = p0.clamp(0.0, last) as usize;
                    let b = (p0 + 1.0).clamp(0.0, last) as usize;
                    (a, b, (p - p0) as f32)
                })
                .collect()
        };
        let cols = axis(w, view_px.x, world.width());
        let rows = axis(h, view_px.y, world.height());
        let noise = self.config.noise;
        let sigma: Vec<f32> = (0..256)
            .map(|v| (noise.read_sigma.powi(2) + noise.shot_variance_per_level * v as f32).sqrt())
            .collect();
        let ww = world.width() as usize;
        let src = world.as_raw();
        let mut out = vec![0u8; (w * h * 3) as usize];
        for (y, line) in out.chunks_exact_mut(w as usize * 3).enumerate() {
            let (r0, r1, fy) = rows[y];
            for (x, px) in line.chunks_exact_mut(3).enumerate() {
                let (c0, c1, fx) = cols[x];
                for k in 0..3 {
                    let at = |r: usize, c: usize| src[(r * ww + c) * 3 + k] as f32;
                    let top = at(r0, c0) * (1.0 - fx) + at(r0, c1) * fx;
                    let bottom = at(r1, c0) * (1.0 - fx) + at(r1, c1) * fx;
                    let clean = top * (1.0 - fy) + bottom * fy;
                    let level = crate::foveation::to_u8(clean) as usize;
                    let noisy = clean + sigma[level] * self.rng.normal();
                    px[k] = crate::foveation::to_u8(noisy);
                }
            }
        }
        RgbImage::from_raw(w, h, out).unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> SceneConfig {
        SceneConfig {
            size_px: [64, 48],
            frame_rate_hz: 30.0,
            seconds_per_photo: 1.0,
            stereo_offset_px: 4.0,
            eye_gain_per_s: 2.0,
            eye_max_speed_px_s: 100.0,
            noise: SensorNoise::default(),
            seed: 7,
        }
    }

    fn photo() -> RgbImage {
        RgbImage::from_fn(200, 150, |x, y| {
            image::Rgb([x as u8, y as u8, (x ^ y) as u8])
        })
    }

    #[test]
    fn the_noise_is_about_unit_normal() {
        let mut rng = SplitMix::new(3);
        let n = 100_000;
        let samples: Vec<f64> = (0..n).map(|_| rng.normal() as f64).collect();
        let mean = samples.iter().sum::<f64>() / n as f64;
        let var = samples.iter().map(|s| (s - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.02, "{mean}");
        assert!((var - 1.0).abs() < 0.03, "{var}");
    }

    #[test]
    fn the_same_seed_gives_the_same_frames_and_the_eyes_move() {
        let photos = [photo()];
        let mut a = Scene::new(&photos, config());
        let mut b = Scene::new(&photos, config());
        let first = a.next_frame();
        let again = b.next_frame();
        assert_eq!(first.images[0], again.images[0]);
        assert_ne!(
            first.images[0], first.images[1],
            "the right camera is offset"
        );
        let mut last = first;
        for _ in 0..29 {
            last = a.next_frame();
        }
        assert_ne!(last.images[0], b.next_frame().images[0]);
        for g in last.gaze_px {
            assert!(g.is_finite());
        }
    }
}
