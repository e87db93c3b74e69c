//! PNG plots of a simulated run (plotters): joint angles, commands, hit
//! distance against the dead-zone and release circles, and world-lock
//! error under both posings.

use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::config::Config;
use crate::frontends::sim::{SimOutcome, WORLD_LOCK_THRESHOLD_DEG};
use crate::gaze::scenario::Scenario;

#[derive(Debug, thiserror::Error)]
#[error("cannot draw plot {path}: {message}")]
pub struct PlotError {
    path: String,
    message: String,
}

fn register_fonts() {
    static FONTS: Once = Once::new();
    FONTS.call_once(|| {
        // The dejavu crate carries the font, so plots need nothing installed.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

const COLOURS: [RGBColor; 3] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
];

/// Draws `outcome` (and, when given, the same scenario under the other
/// posing, for the world-lock panel) into a PNG at `path`.
pub fn plot_sim(
    path: &Path,
    config: &Config,
    scenario: &Scenario,
    outcome: &SimOutcome,
    other_posing: Option<&SimOutcome>,
) -> Result<(), PlotError> {
    let err = |e: &dyn std::fmt::Display| PlotError {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    register_fonts();
    let root = BitMapBackend::new(path, (1200, 1400)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let panels = root.split_evenly((4, 1));
    let t_end = outcome.records.last().map_or(1.0, |r| r.t_s).max(0.01);
    let t: Vec<f64> = outcome.records.iter().map(|r| r.t_s).collect();

    // 1. Joint angles (encoders) with the targets' ideal angles.
    {
        let series: [(&str, Vec<f64>); 3] = [
            (
                "tilt",
                outcome
                    .records
                    .iter()
                    .map(|r| r.measured.tilt_deg)
                    .collect(),
            ),
            (
                "version",
                outcome
                    .records
                    .iter()
                    .map(|r| r.measured.version_deg)
                    .collect(),
            ),
            (
                "vergence",
                outcome
                    .records
                    .iter()
                    .map(|r| r.measured.vergence_deg)
                    .collect(),
            ),
        ];
        let target = |f: fn(&crate::gaze::scenario::Fixation) -> f64| -> Vec<f64> {
            t.iter()
                .map(|t| scenario.fixation_at(*t).map_or(f64::NAN, |(_, fx)| f(fx)))
                .collect()
        };
        let targets = [
            ("tilt target", target(|f| f.elevation_deg)),
            ("version target", target(|f| -f.azimuth_deg)),
        ];
        draw_lines(
            &panels[0],
            "Joint angles (encoders); dashed: the target's",
            "deg",
            t_end,
            &t,
            &series,
            &targets,
            &[],
        )
        .map_err(|e| err(&e))?;
    }
    // 2. Commands.
    {
        let cmd = |f: fn(&gazexr_core::JointVelocities) -> f64| -> Vec<f64> {
            outcome
                .records
                .iter()
                .map(|r| r.command.as_ref().map_or(0.0, f))
                .collect()
        };
        let series = [
            ("tilt", cmd(|c| c.tilt_deg_s)),
            ("version", cmd(|c| c.version_deg_s)),
            ("vergence", cmd(|c| c.vergence_deg_s)),
        ];
        draw_lines(
            &panels[1],
            "Commanded velocities, deg/s",
            "deg/s",
            t_end,
            &t,
            &series,
            &[],
            &[],
        )
        .map_err(|e| err(&e))?;
    }
    // 3. Hit distance with the dead-zone and release circles.
    {
        let dist = |left: bool| -> Vec<f64> {
            outcome
                .records
                .iter()
                .map(|r| {
                    let h = if left { r.hit_m.left } else { r.hit_m.right };
                    h.map_or(f64::NAN, |[x, y]| x.hypot(y))
                })
                .collect()
        };
        let d = config.control.deadzone_m;
        let series = [("left eye", dist(true)), ("right eye", dist(false))];
        let release_m = d + config.control.deadzone_release_offset_m;
        let names = [
            format!("dead zone ({d:.3} m)"),
            format!("release circle ({release_m:.3} m)"),
        ];
        let levels = [(names[0].as_str(), d), (names[1].as_str(), release_m)];
        draw_lines(
            &panels[2],
            "Gaze hit distance from image centre, m",
            "m",
            t_end,
            &t,
            &series,
            &[],
            &levels,
        )
        .map_err(|e| err(&e))?;
    }
    // 4. World-lock error per display frame (both runs share the display clock).
    {
        let mut runs = vec![outcome];
        runs.extend(other_posing);
        let display_t: Vec<f64> = outcome.display.iter().map(|s| s.t_s).collect();
        let series: Vec<(&str, Vec<f64>)> = runs
            .iter()
            .map(|run| {
                let name = match run.pose_from {
                    crate::config::PoseFrom::Capture => "posed at capture",
                    crate::config::PoseFrom::Latest => "posed from latest encoders",
                };
                let errors = run
                    .display
                    .iter()
                    .map(|s| s.max_error_deg.unwrap_or(f64::NAN))
                    .collect();
                (name, errors)
            })
            .collect();
        let threshold = [("0.1 deg", WORLD_LOCK_THRESHOLD_DEG)];
        draw_lines(
            &panels[3],
            "World-lock error (worst far marker per display frame)",
            "deg",
            t_end,
            &display_t,
            &series,
            &[],
            &threshold,
        )
        .map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

fn range_of<'a>(values: impl Iterator<Item = &'a f64>, extra: &'a [f64]) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.chain(extra.iter()).filter(|v| v.is_finite()) {
        lo = lo.min(*v);
        hi = hi.max(*v);
    }
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(1e-3);
    (lo - pad, hi + pad)
}

#[allow(clippy::too_many_arguments)]
fn draw_lines(
    area: &Area,
    caption: &str,
    y_label: &str,
    t_end: f64,
    t: &[f64],
    series: &[(&str, Vec<f64>)],
    dashed: &[(&str, Vec<f64>)],
    levels: &[(&str, f64)],
) -> Result<(), Box<dyn std::error::Error>> {
    let level_values: Vec<f64> = levels.iter().map(|(_, v)| *v).collect();
    let (lo, hi) = range_of(
        series.iter().chain(dashed).flat_map(|(_, v)| v.iter()),
        &level_values,
    );
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_end, lo..hi)?;
    chart
        .configure_mesh()
        .x_desc("time, s")
        .y_desc(y_label)
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    for (i, (name, values)) in series.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        chart
            .draw_series(LineSeries::new(
                t.iter()
                    .zip(values)
                    .filter(|(_, v)| v.is_finite())
                    .map(|(t, v)| (*t, *v)),
                colour.stroke_width(2),
            ))?
            .label(*name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
    }
    for (i, (name, values)) in dashed.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()].mix(0.6);
        chart
            .draw_series(DashedLineSeries::new(
                t.iter()
                    .zip(values)
                    .filter(|(_, v)| v.is_finite())
                    .map(|(t, v)| (*t, *v)),
                6,
                4,
                colour.stroke_width(1),
            ))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
    }
    for (name, value) in levels {
        let colour = RGBColor(120, 120, 120);
        chart
            .draw_series(DashedLineSeries::new(
                [(0.0, *value), (t_end, *value)],
                8,
                5,
                colour.stroke_width(1),
            ))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    Ok(())
}
