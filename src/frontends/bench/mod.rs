//! `gazexr bench`: the figures that matter, side by side in one process —
//! world-lock under `capture` and `latest` posing with a long video delay,
//! the controller tick against its period, the compositor frame against a
//! bare blit and camera upload against memcpy, and the display latency a
//! camera frame gains between its arrival and the frame that shows it.
//!
//! Measurement only: nothing here asserts a speed.

pub mod compositor;

use gazexr_sync::error_chain;
use std::hint::black_box;
use std::time::Instant;

use glam::DVec3;
use serde::Serialize;

use crate::config::{Config, PoseFrom, Space};
use crate::frontends::bench::compositor::{bench_compositor, BenchParams, BenchReport};
use crate::frontends::sim::{self, WorldLockStats};
use crate::gaze::scenario::{Fixation, HeadKeyframe, Scenario};
use crate::robot::RobotError;
use gazexr_core::{Controller, GazeSample, JointAngles, Ray, Stereo};
use gazexr_render::gpu::Gpu;

/// The video delay of the world-lock comparison.
pub(crate) const BENCH_VIDEO_DELAY_S: f64 = 0.1;

/// One run's world-lock error figures, as the table and the JSON give them.
#[derive(Debug, Clone, Serialize)]
pub struct ErrorFigures {
    pub rms_deg: f64,
    pub max_deg: f64,
    pub share_above_0_1_deg: f64,
    pub(crate) display_frames: usize,
}

impl From<&WorldLockStats> for ErrorFigures {
    fn from(s: &WorldLockStats) -> Self {
        Self {
            rms_deg: s.rms_deg,
            max_deg: s.max_deg,
            share_above_0_1_deg: s.share_above_threshold,
            display_frames: s.frames,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct WorldLockRow {
    pub pose_from: PoseFrom,
    #[serde(flatten)]
    pub figures: ErrorFigures,
}

/// The head world-lock error (DESIGN §8) under one layer space.
#[derive(Debug, Clone, Serialize)]
pub struct HeadWorldLockRow {
    pub(crate) space: Space,
    #[serde(flatten)]
    pub figures: ErrorFigures,
}

#[derive(Debug, Clone, Serialize)]
pub struct CompositorRow {
    pub(crate) adapter: String,
    pub(crate) eye_size_px: (u32, u32),
    pub(crate) frame_ms: f64,
    pub(crate) composite_ms: f64,
    pub(crate) blit_ms: f64,
    pub(crate) composite_over_blit: f64,
    pub(crate) upload_ms: f64,
    pub(crate) memcpy_ms: f64,
    pub(crate) upload_over_memcpy: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct BenchTable {
    pub(crate) video_delay_s: f64,
    pub world_lock: Vec<WorldLockRow>,
    /// `latest` RMS over `capture` RMS.
    pub world_lock_rms_ratio: f64,
    /// The head-turn scenario ([`head_turn_scenario`]) under `local` and
    /// `view` quads, frames posed at capture.
    pub head_world_lock: Vec<HeadWorldLockRow>,
    /// `view` RMS over `local` RMS.
    pub head_world_lock_rms_ratio: f64,
    pub(crate) controller_tick_ns: f64,
    pub(crate) controller_tick_share_of_period: f64,
    /// `None` where no GPU adapter could be opened (the reason is kept).
    pub compositor: Option<CompositorRow>,
    pub compositor_skipped: Option<String>,
    pub(crate) added_latency_frames_mean: f64,
    pub added_latency_frames_max: f64,
    pub(crate) display_hz: f64,
}

/// Runs every measurement; `compositor_frames` timed frames for the GPU part
/// (0 skips it).
pub fn run(config: &Config, compositor_frames: u32) -> Result<BenchTable, RobotError> {
    let scenario = Scenario::builtin_saccades();
    let mut config = config.clone();
    config.sim.video_delay_s = BENCH_VIDEO_DELAY_S;

    let mut world_lock = Vec::new();
    let mut latency = Vec::new();
    for pose_from in [PoseFrom::Capture, PoseFrom::Latest] {
        config.display.pose_from = pose_from;
        let outcome = sim::run(&config, &scenario, &mut |_| {})?;
        world_lock.push(row(pose_from, &outcome.world_lock));
        if pose_from == PoseFrom::Capture {
            latency = outcome.added_latency_frames;
        }
    }
    let ratio = world_lock[1].figures.rms_deg / world_lock[0].figures.rms_deg.max(1e-12);

    let head_world_lock = head_world_lock_rows(&config)?;
    let head_ratio =
        head_world_lock[1].figures.rms_deg / head_world_lock[0].figures.rms_deg.max(1e-12);

    let tick_ns = time_controller_tick(&config);
    let (compositor, compositor_skipped) = if compositor_frames == 0 {
        (None, Some("not asked for (--frames 0)".to_owned()))
    } else {
        match Gpu::new() {
            Err(e) => (None, Some(error_chain(&e))),
            Ok(gpu) => {
                match bench_compositor(&gpu, &BenchParams::from_config(&config, compositor_frames))
                {
                    Ok(report) => (Some(compositor_row(&report)), None),
                    Err(e) => (None, Some(error_chain(&e))),
                }
            }
        }
    };
    let n = latency.len().max(1) as f64;
    Ok(BenchTable {
        video_delay_s: BENCH_VIDEO_DELAY_S,
        world_lock,
        world_lock_rms_ratio: ratio,
        head_world_lock,
        head_world_lock_rms_ratio: head_ratio,
        controller_tick_ns: tick_ns,
        controller_tick_share_of_period: tick_ns * 1e-9 / config.control.period_s,
        compositor,
        compositor_skipped,
        added_latency_frames_mean: latency.iter().sum::<f64>() / n,
        added_latency_frames_max: latency.iter().copied().fold(0.0, f64::max),
        display_hz: config.headset.refresh_hz,
    })
}

/// The head-turn scenario under `local` and then `view` quads, frames
/// posed at capture.
fn head_world_lock_rows(config: &Config) -> Result<Vec<HeadWorldLockRow>, RobotError> {
    let mut turning = config.clone();
    turning.display.pose_from = PoseFrom::Capture;
    [Space::Local, Space::View]
        .into_iter()
        .map(|space| {
            turning.display.space = Some(space);
            let outcome = sim::run(&turning, &head_turn_scenario(), &mut |_| {})?;
            Ok(HeadWorldLockRow {
                space,
                figures: (&outcome.world_lock).into(),
            })
        })
        .collect()
}

/// The bench's head turn: a target straight ahead while the head turns
/// to 30° left at 120°/s, holds, to 30° right, holds, and back.
pub fn head_turn_scenario() -> Scenario {
    let key = |t_s, yaw_deg| HeadKeyframe {
        t_s,
        yaw_deg,
        pitch_deg: 0.0,
        roll_deg: 0.0,
    };
    Scenario {
        duration_s: 5.0,
        fixations: vec![Fixation {
            t_s: 0.0,
            azimuth_deg: 0.0,
            elevation_deg: 0.0,
            distance_m: None,
        }],
        blinks: Vec::new(),
        face: Vec::new(),
        head: vec![
            key(0.0, 0.0),
            key(1.0, 0.0),
            key(1.25, 30.0),
            key(2.25, 30.0),
            key(2.75, -30.0),
            key(3.75, -30.0),
            key(4.0, 0.0),
        ],
    }
}

fn row(pose_from: PoseFrom, s: &WorldLockStats) -> WorldLockRow {
    WorldLockRow {
        pose_from,
        figures: s.into(),
    }
}

fn compositor_row(r: &BenchReport) -> CompositorRow {
    CompositorRow {
        adapter: r.adapter.clone(),
        eye_size_px: r.eye_size_px,
        frame_ms: r.frame_s * 1e3,
        composite_ms: r.composite_s * 1e3,
        blit_ms: r.blit_s * 1e3,
        composite_over_blit: r.composite_s / r.blit_s,
        upload_ms: r.upload_s * 1e3,
        memcpy_ms: r.memcpy_s * 1e3,
        upload_over_memcpy: r.upload_s / r.memcpy_s,
    }
}

/// A gaze off to the upper right of both quads and encoders off-centre: a
/// tick that computes everything (hits, released dead zones, saturation).
pub fn tick_inputs() -> (GazeSample, JointAngles) {
    let gaze = Stereo::new(
        Some(Ray::new(
            DVec3::new(-0.032, 0.0, 0.0),
            DVec3::new(0.2, 0.1, -1.0),
        )),
        Some(Ray::new(
            DVec3::new(0.032, 0.0, 0.0),
            DVec3::new(0.18, 0.1, -1.0),
        )),
    );
    (gaze, JointAngles::new(3.0, -5.0, 2.0))
}

/// Median of 21 batches of 20 000 ticks, in ns per tick.
fn time_controller_tick(config: &Config) -> f64 {
    let mut controller = Controller::new(config.control_params(), config.rig());
    let (gaze, measured) = tick_inputs();
    let batch = 20_000;
    let mut t_s = 0.0;
    let mut samples: Vec<f64> = (0..21)
        .map(|_| {
            let start = Instant::now();
            for _ in 0..batch {
                t_s += 0.01;
                black_box(controller.tick(black_box(t_s), &gaze, &measured));
            }
            start.elapsed().as_secs_f64() * 1e9 / batch as f64
        })
        .collect();
    samples.sort_by(f64::total_cmp);
    samples[samples.len() / 2]
}

/// A table of world-lock rows, each named by its first column (lower case).
fn fmt_error_rows<'a>(
    f: &mut std::fmt::Formatter<'_>,
    first_column: &str,
    rows: impl Iterator<Item = (String, &'a ErrorFigures)>,
) -> std::fmt::Result {
    writeln!(
        f,
        "    {:<10} {:>10} {:>10} {:>12} {:>8}",
        first_column, "rms_deg", "max_deg", "> 0.1 deg", "frames"
    )?;
    for (name, e) in rows {
        writeln!(
            f,
            "    {:<10} {:>10.4} {:>10.4} {:>11.1}% {:>8}",
            name.to_lowercase(),
            e.rms_deg,
            e.max_deg,
            100.0 * e.share_above_0_1_deg,
            e.display_frames
        )?;
    }
    Ok(())
}

impl BenchTable {
    /// Part (a): the world-lock error under each posing.
    fn fmt_world_lock(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "(a) world-lock, built-in saccade scenario, video delay {} s:",
            self.video_delay_s
        )?;
        let rows = self
            .world_lock
            .iter()
            .map(|r| (format!("{:?}", r.pose_from), &r.figures));
        fmt_error_rows(f, "posing", rows)?;
        writeln!(
            f,
            "    latest/capture rms ratio: {:.0}x",
            self.world_lock_rms_ratio
        )?;
        writeln!(
            f,
            "(a') head world-lock, head turns ±30° yaw at 120°/s, the neck following, video delay {} s:",
            self.video_delay_s
        )?;
        let rows = self
            .head_world_lock
            .iter()
            .map(|r| (format!("{:?}", r.space), &r.figures));
        fmt_error_rows(f, "space", rows)?;
        writeln!(
            f,
            "    view/local rms ratio: {:.0}x",
            self.head_world_lock_rms_ratio
        )
    }

    /// Part (c): the compositor's timings, or why they were skipped.
    fn fmt_compositor(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match (&self.compositor, &self.compositor_skipped) {
            (Some(c), _) => {
                writeln!(
                    f,
                    "(c) compositor on {}, 2 x {}x{} views, two camera textures updated per frame:",
                    c.adapter, c.eye_size_px.0, c.eye_size_px.1
                )?;
                writeln!(
                    f,
                    "    composite {:.2} ms vs bare blit {:.2} ms: {:.2}x; whole frame with uploads {:.2} ms",
                    c.composite_ms, c.blit_ms, c.composite_over_blit, c.frame_ms
                )?;
                writeln!(
                    f,
                    "    camera upload {:.3} ms vs memcpy {:.3} ms: {:.2}x",
                    c.upload_ms, c.memcpy_ms, c.upload_over_memcpy
                )
            }
            (None, reason) => writeln!(
                f,
                "(c) compositor: skipped: {}",
                reason.as_deref().unwrap_or("?")
            ),
        }
    }
}

impl std::fmt::Display for BenchTable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "gazexr bench (one process)")?;
        self.fmt_world_lock(f)?;
        writeln!(
            f,
            "(b) controller tick: {:.0} ns ({:.4} % of the control period)",
            self.controller_tick_ns,
            100.0 * self.controller_tick_share_of_period
        )?;
        self.fmt_compositor(f)?;
        write!(
            f,
            "(d) added latency, camera frame arrival to the display frame that shows it: mean {:.2}, max {:.2} frames at {} Hz",
            self.added_latency_frames_mean, self.added_latency_frames_max, self.display_hz
        )
    }
}
