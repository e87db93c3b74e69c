//! PNG plots of a simulated run (plotters): joint angles, commands, hit
//! distance against the dead-zone and release circles, and world-lock
//! error under both posings.

use std::path::Path;
use std::sync::Once;

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::config::Config;
use crate::frontends::sim::{SimOutcome, WORLD_LOCK_THRESHOLD_DEG};
use crate::gaze::scenario::Scenario;

#[derive(Debug, thiserror::Error)]
#[error("cannot draw plot {path}")]
pub struct PlotError {
    path: String,
    #[source]
    source: BoxError,
}

/// What plotters fails with, whichever backend step it was.
type BoxError = Box<dyn std::error::Error + Send + Sync>;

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
    other_space: Option<&SimOutcome>,
) -> Result<(), PlotError> {
    let err = |source: BoxError| PlotError {
        path: path.display().to_string(),
        source,
    };
    register_fonts();
    let root = BitMapBackend::new(path, (1200, 2100)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.into()))?;
    let panels = root.split_evenly((6, 1));
    let run = Run {
        t_end: outcome.records.last().map_or(1.0, |r| r.t_s).max(0.01),
        t: outcome.records.iter().map(|r| r.t_s).collect(),
        outcome,
    };
    joint_angles(&panels[0], &run, scenario).map_err(err)?;
    commands(&panels[1], &run).map_err(err)?;
    hit_distance(&panels[2], &run, config).map_err(err)?;
    world_lock(&panels[3], &run, other_posing).map_err(err)?;
    head_and_neck(&panels[4], &run).map_err(err)?;
    head_world_lock(&panels[5], &run, other_space).map_err(err)?;
    root.present().map_err(|e| err(e.into()))?;
    Ok(())
}

/// The run the panels show, with its tick times.
struct Run<'a> {
    outcome: &'a SimOutcome,
    /// The time axis ends here.
    t_end: f64,
    /// Each tick record's time.
    t: Vec<f64>,
}

impl Run<'_> {
    /// One value per tick record.
    fn per_tick(&self, f: impl Fn(&crate::trace::TraceRecord) -> f64) -> Vec<f64> {
        self.outcome.records.iter().map(f).collect()
    }
}

type PanelResult = Result<(), BoxError>;

/// Panel 1: joint angles (encoders) with the targets' ideal angles.
fn joint_angles(area: &Area<'_>, run: &Run<'_>, scenario: &Scenario) -> PanelResult {
    let series: [(&str, Vec<f64>); 3] = [
        ("tilt", run.per_tick(|r| r.measured.tilt_deg)),
        ("version", run.per_tick(|r| r.measured.version_deg)),
        ("vergence", run.per_tick(|r| r.measured.vergence_deg)),
    ];
    let target = |f: fn(&crate::gaze::scenario::Fixation) -> f64| -> Vec<f64> {
        run.t
            .iter()
            .map(|t| scenario.fixation_at(*t).map_or(f64::NAN, |(_, fx)| f(fx)))
            .collect()
    };
    let targets = [
        ("tilt target", target(|f| f.elevation_deg)),
        ("version target", target(|f| -f.azimuth_deg)),
    ];
    draw_lines(
        area,
        &Panel {
            caption: "Joint angles (encoders); dashed: the target's",
            y_label: "deg",
            t_end: run.t_end,
            t: &run.t,
            series: &series,
            dashed: &targets,
            levels: &[],
        },
    )
}

/// Panel 2: the commanded velocities.
fn commands(area: &Area<'_>, run: &Run<'_>) -> PanelResult {
    let cmd = |f: fn(&gazexr_core::JointVelocities) -> f64| -> Vec<f64> {
        run.per_tick(|r| r.command.as_ref().map_or(0.0, f))
    };
    let series = [
        ("tilt", cmd(|c| c.tilt_deg_s)),
        ("version", cmd(|c| c.version_deg_s)),
        ("vergence", cmd(|c| c.vergence_deg_s)),
    ];
    draw_lines(
        area,
        &Panel {
            caption: "Commanded velocities, deg/s",
            y_label: "deg/s",
            t_end: run.t_end,
            t: &run.t,
            series: &series,
            dashed: &[],
            levels: &[],
        },
    )
}

/// Panel 3: hit distance with the dead-zone and release circles.
fn hit_distance(area: &Area<'_>, run: &Run<'_>, config: &Config) -> PanelResult {
    let dist = |left: bool| -> Vec<f64> {
        run.per_tick(|r| {
            let h = if left { r.hit_m.left } else { r.hit_m.right };
            h.map_or(f64::NAN, |[x, y]| x.hypot(y))
        })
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
        area,
        &Panel {
            caption: "Gaze hit distance from image centre, m",
            y_label: "m",
            t_end: run.t_end,
            t: &run.t,
            series: &series,
            dashed: &[],
            levels: &levels,
        },
    )
}

/// Panel 4: world-lock error per display frame (both runs share the display clock).
fn world_lock(area: &Area<'_>, run: &Run<'_>, other_posing: Option<&SimOutcome>) -> PanelResult {
    display_errors(
        area,
        run,
        other_posing,
        "World-lock error (worst far marker per display frame)",
        |o| match o.pose_from {
            crate::config::PoseFrom::Capture => "posed at capture",
            crate::config::PoseFrom::Latest => "posed from latest encoders",
        },
    )
}

/// The worst marker's error per display frame of `run` and `other`, each
/// line named by `name`.
fn display_errors(
    area: &Area<'_>,
    run: &Run<'_>,
    other: Option<&SimOutcome>,
    caption: &str,
    name: fn(&SimOutcome) -> &'static str,
) -> PanelResult {
    let mut runs = vec![run.outcome];
    runs.extend(other);
    let display_t: Vec<f64> = run.outcome.display.iter().map(|s| s.t_s).collect();
    let series: Vec<(&str, Vec<f64>)> = runs
        .iter()
        .map(|o| {
            let errors = o
                .display
                .iter()
                .map(|s| s.max_error_deg.unwrap_or(f64::NAN))
                .collect();
            (name(o), errors)
        })
        .collect();
    let threshold = [("0.1 deg", WORLD_LOCK_THRESHOLD_DEG)];
    draw_lines(
        area,
        &Panel {
            caption,
            y_label: "deg",
            t_end: run.t_end,
            t: &display_t,
            series: &series,
            dashed: &[],
            levels: &threshold,
        },
    )
}

/// Panel 5: the operator's head (solid) and the robot's neck (dashed).
fn head_and_neck(area: &Area<'_>, run: &Run<'_>) -> PanelResult {
    let head = |f: fn(&gazexr_core::HeadAngles) -> f64| -> Vec<f64> {
        run.per_tick(|r| f(&r.head.unwrap_or_default()))
    };
    let neck = |f: fn(&gazexr_core::NeckAngles) -> f64| -> Vec<f64> {
        run.per_tick(|r| r.measured_neck.as_ref().map_or(f64::NAN, f))
    };
    let series = [
        ("head yaw", head(|h| h.yaw_deg)),
        ("head pitch", head(|h| h.pitch_deg)),
        ("head roll", head(|h| h.roll_deg)),
    ];
    let dashed = [
        ("neck yaw", neck(|n| n.yaw_deg)),
        ("neck pitch", neck(|n| n.pitch_deg)),
        ("neck roll", neck(|n| n.roll_deg)),
    ];
    draw_lines(
        area,
        &Panel {
            caption: "Operator head (solid) and robot neck encoders (dashed)",
            y_label: "deg",
            t_end: run.t_end,
            t: &run.t,
            series: &series,
            dashed: &dashed,
            levels: &[],
        },
    )
}

/// Panel 6: the head world-lock error (DESIGN §8) with world-locked and
/// head-locked quads.
fn head_world_lock(
    area: &Area<'_>,
    run: &Run<'_>,
    other_space: Option<&SimOutcome>,
) -> PanelResult {
    display_errors(
        area,
        run,
        other_space,
        "Head world-lock error (worst far marker per display frame), by layer space",
        |o| match o.space {
            crate::config::Space::Local => "local: world-locked quads",
            crate::config::Space::View => "view: head-locked quads",
        },
    )
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;
type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// One panel's lines against time.
struct Panel<'a> {
    caption: &'a str,
    y_label: &'a str,
    t_end: f64,
    t: &'a [f64],
    /// Solid lines, one colour each.
    series: &'a [(&'a str, Vec<f64>)],
    /// Dashed lines (targets), in the series' colours, paler.
    dashed: &'a [(&'a str, Vec<f64>)],
    /// Grey dashed horizontal levels (thresholds).
    levels: &'a [(&'a str, f64)],
}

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

fn draw_lines(area: &Area<'_>, panel: &Panel<'_>) -> PanelResult {
    let level_values: Vec<f64> = panel.levels.iter().map(|(_, v)| *v).collect();
    let (lo, hi) = range_of(
        panel
            .series
            .iter()
            .chain(panel.dashed)
            .flat_map(|(_, v)| v.iter()),
        &level_values,
    );
    let mut chart = ChartBuilder::on(area)
        .caption(panel.caption, ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..panel.t_end, lo..hi)?;
    chart
        .configure_mesh()
        .x_desc("time, s")
        .y_desc(panel.y_label)
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    draw_solid(&mut chart, panel.t, panel.series)?;
    draw_dashed(&mut chart, panel.t, panel.dashed)?;
    draw_levels(&mut chart, panel.t_end, panel.levels)?;
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    Ok(())
}

/// The finite points of `values` against `t`.
fn points<'a>(t: &'a [f64], values: &'a [f64]) -> impl Iterator<Item = (f64, f64)> + Clone + 'a {
    t.iter()
        .zip(values)
        .filter(|(_, v)| v.is_finite())
        .map(|(t, v)| (*t, *v))
}

fn draw_solid(chart: &mut Chart<'_, '_>, t: &[f64], series: &[(&str, Vec<f64>)]) -> PanelResult {
    for (i, (name, values)) in series.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        chart
            .draw_series(LineSeries::new(points(t, values), colour.stroke_width(2)))?
            .label(*name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
    }
    Ok(())
}

fn draw_dashed(chart: &mut Chart<'_, '_>, t: &[f64], dashed: &[(&str, Vec<f64>)]) -> PanelResult {
    for (i, (name, values)) in dashed.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()].mix(0.6);
        chart
            .draw_series(DashedLineSeries::new(
                points(t, values),
                6,
                4,
                colour.stroke_width(1),
            ))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
    }
    Ok(())
}

fn draw_levels(chart: &mut Chart<'_, '_>, t_end: f64, levels: &[(&str, f64)]) -> PanelResult {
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
    Ok(())
}
