//! The preview's control thread: the shared control loop on the simulated
//! head at `control.period_s` of wall-clock time, fed with the mouse gaze
//! that the display thread leaves in [`Shared`], and what it did left
//! there for the HUD. Writes the trace when recording.
//!
//! It knows no window and no GPU.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use crate::config::Config;
use crate::control_loop::ControlLoop;
use crate::core::{GazeSample, JointAngles, Ray, Stereo, TickOutput};
use crate::gaze::{GazeSource, ShownFrame};
use crate::robot::sim::SimHead;
use crate::robot::Robot;

/// What the display thread asks of the control thread.
#[derive(Debug, Clone, Default)]
pub struct Input {
    /// The mouse gaze now; `None`: no samples (pointer away, or a blink).
    pub gaze: Option<Stereo<Ray>>,
    pub paused: bool,
    /// Set to re-centre the eyes; the control thread clears it.
    pub recentre: bool,
    /// Set to start or stop recording; the control thread clears it.
    pub toggle_trace: bool,
    pub quit: bool,
}

/// What the control thread did last, for the HUD.
#[derive(Debug, Clone, Default)]
pub struct Status {
    pub t_s: f64,
    pub shown: Stereo<Option<ShownFrame>>,
    pub measured: JointAngles,
    pub out: Option<TickOutput>,
    pub release_remaining_s: Stereo<Option<f64>>,
    /// Ticks per second, smoothed.
    pub control_hz: f64,
    pub recording: Option<PathBuf>,
    pub ticks: u64,
    pub error: Option<String>,
}

#[derive(Debug, Default)]
pub struct Shared {
    pub input: Input,
    pub status: Status,
}

/// Locks `shared` even if the other thread panicked while holding it.
pub fn lock(shared: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    shared.lock().unwrap_or_else(|p| p.into_inner())
}

/// The mouse as a gaze source: the same rays for every tick until changed.
struct MouseGaze(Option<Stereo<Ray>>);

impl GazeSource for MouseGaze {
    fn sample(&mut self, _t_s: f64, _shown: &Stereo<Option<ShownFrame>>) -> GazeSample {
        match &self.0 {
            Some(rays) => rays.map(|_, r| Some(*r)),
            None => Stereo::new(None, None),
        }
    }
}

struct Recorder {
    path: PathBuf,
    writer: BufWriter<File>,
}

fn start_recording(path: PathBuf) -> Result<Recorder, String> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .map_err(|e| format!("cannot create folder {}: {e}", parent.display()))?;
    }
    let file = File::create(&path).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    Ok(Recorder {
        path,
        writer: BufWriter::new(file),
    })
}

/// A fresh trace file name in the working folder.
fn new_trace_path() -> PathBuf {
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    PathBuf::from(format!("gazexr-trace-{stamp}.jsonl"))
}

/// Runs the loop until `input.quit`; then stops the robot and closes the
/// trace. `start` is the clock's zero (shared with the display thread).
pub fn run(config: Config, shared: Arc<Mutex<Shared>>, start: Instant, trace: Option<PathBuf>) {
    let period_s = config.control.period_s;
    let head = SimHead::new(&config.sim, JointAngles::default());
    let mut lp = ControlLoop::new(&config, head);
    let mut recorder = None;
    let mut error = None;
    if let Some(path) = trace {
        match start_recording(path) {
            Ok(r) => recorder = Some(r),
            Err(e) => error = Some(e),
        }
    }
    let mut gaze = MouseGaze(None);
    let mut last_tick_s: Option<f64> = None;
    let mut rate_hz = 0.0;
    let mut mean_dt_s = 0.0;
    let mut tick_index: u64 = 0;
    loop {
        let t_s = start.elapsed().as_secs_f64();
        let input = {
            let mut s = lock(&shared);
            let input = s.input.clone();
            s.input.recentre = false;
            s.input.toggle_trace = false;
            input
        };
        if input.quit {
            let _ = lp.robot.stop(t_s);
            break;
        }
        if input.recentre {
            lp.robot.reset_to(JointAngles::default());
            lp.controller.reset();
        }
        if input.toggle_trace {
            match recorder.take() {
                Some(mut r) => {
                    if let Err(e) = r.writer.flush() {
                        error = Some(format!("cannot write {}: {e}", r.path.display()));
                    }
                }
                None => match start_recording(new_trace_path()) {
                    Ok(r) => recorder = Some(r),
                    Err(e) => error = Some(e),
                },
            }
        }
        gaze.0 = input.gaze;
        let mut out = None;
        let result = if input.paused {
            lp.receive(t_s).and_then(|_| {
                lp.robot
                    .send_velocities(t_s, crate::core::JointVelocities::ZERO)
            })
        } else {
            lp.tick(t_s, &mut gaze).map(|(record, tick)| {
                out = Some(tick);
                if let Some(r) = recorder.as_mut() {
                    if let Err(e) = writeln!(r.writer, "{}", record.to_line()) {
                        error = Some(format!("cannot write {}: {e}", r.path.display()));
                        recorder = None;
                    }
                }
            })
        };
        if let Err(e) = result {
            error = Some(e.to_string());
        }
        if let Some(prev) = last_tick_s {
            let dt = t_s - prev;
            // Smooth the period, not its inverse (which jitter biases up).
            if dt > 0.0 {
                mean_dt_s = if mean_dt_s == 0.0 {
                    dt
                } else {
                    0.95 * mean_dt_s + 0.05 * dt
                };
                rate_hz = 1.0 / mean_dt_s;
            }
        }
        last_tick_s = Some(t_s);
        {
            let shown = lp.poser.shown();
            let mut s = lock(&shared);
            let st = &mut s.status;
            st.t_s = t_s;
            st.shown = shown;
            if let Some((_, angles)) = lp.poser.history().newest() {
                st.measured = angles;
            }
            if out.is_some() {
                st.out = out;
            }
            st.release_remaining_s =
                Stereo::from_fn(|e| lp.controller.deadzone(e).release_remaining_s(t_s));
            st.control_hz = rate_hz;
            st.recording = recorder.as_ref().map(|r| r.path.clone());
            st.ticks += 1;
            if error.is_some() {
                st.error = error.clone();
            }
        }
        // Absolute schedule: tick n at n·period, skipping ticks missed.
        tick_index += 1;
        let now_s = start.elapsed().as_secs_f64();
        let mut next_s = tick_index as f64 * period_s;
        if next_s < now_s {
            tick_index = (now_s / period_s).floor() as u64 + 1;
            next_s = tick_index as f64 * period_s;
        }
        std::thread::sleep(Duration::from_secs_f64((next_s - now_s).max(0.0)));
    }
    if let Some(mut r) = recorder {
        if let Err(e) = r.writer.flush() {
            lock(&shared).status.error = Some(format!("cannot write {}: {e}", r.path.display()));
        }
    }
}
