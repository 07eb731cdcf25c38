//! The report's figures: per-game return curves with seed bands (`curves.png`), the
//! diagnostics panels averaged over games and seeds (`diagnostics.png`), and rliable's
//! figures drawn from the report's own numbers (`aggregates.png`: performance profiles and
//! IQM over steps, each with its bootstrap band), one colour per method.

use std::path::Path;

use plotters::prelude::*;

use super::report::{method_names, Curve, RunRecord, StudyReport};
use super::spec::StudySpec;
use crate::plot::{init_fonts, padded_range, plot_error, step_label, FONT};

/// (x, centre, low, high) per point: a line and the band around it.
pub type Band = Vec<(f64, f64, f64, f64)>;

/// Per log point of `runs` (aligned by index): step, mean and mean ∓ std of `column` over the
/// runs that logged it there.
fn band(runs: &[&RunRecord], column: &str) -> Band {
    let points = runs.iter().map(|r| r.rows.len()).max().unwrap_or(0);
    (0..points)
        .filter_map(|i| {
            let at: Vec<(f64, f64)> = runs
                .iter()
                .filter_map(|r| r.rows.get(i))
                .map(|row| (row.get("step"), row.get(column)))
                .filter(|(s, v)| s.is_finite() && v.is_finite())
                .collect();
            if at.is_empty() {
                return None;
            }
            let n = at.len() as f64;
            let step = at.iter().map(|p| p.0).sum::<f64>() / n;
            let mean = at.iter().map(|p| p.1).sum::<f64>() / n;
            let std = (at.iter().map(|p| (p.1 - mean).powi(2)).sum::<f64>() / n).sqrt();
            Some((step, mean, mean - std, mean + std))
        })
        .collect()
}

/// Distinct colours that read on white, in method order; plotters' palette after the eighth.
fn method_color(i: usize) -> RGBAColor {
    const COLORS: [(u8, u8, u8); 8] = [
        (55, 98, 160),
        (214, 96, 24),
        (34, 139, 34),
        (178, 34, 34),
        (128, 64, 160),
        (0, 150, 160),
        (140, 100, 40),
        (200, 60, 140),
    ];
    match COLORS.get(i) {
        Some(&(r, g, b)) => RGBColor(r, g, b).to_rgba(),
        None => Palette99::pick(i).to_rgba(),
    }
}

/// What a panel's x axis counts.
#[derive(Clone, Copy, PartialEq)]
enum XAxis {
    /// Environment steps, labelled 100k, 1M.
    Steps,
    /// A plain number (a score threshold).
    Value,
}

/// One panel: each method's line and its band.
fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    path: &Path,
    title: &str,
    series: &[(String, Band)],
    legend: bool,
) -> Result<(), String> {
    panel_on(area, path, title, series, legend, XAxis::Steps)
}

fn panel_on<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    path: &Path,
    title: &str,
    series: &[(String, Band)],
    legend: bool,
    x_axis: XAxis,
) -> Result<(), String> {
    let xs = || series.iter().flat_map(|(_, b)| b.iter().map(|p| p.0));
    let x_lo = xs().fold(0.0f64, f64::min);
    let mut x_hi = xs().fold(f64::NEG_INFINITY, f64::max);
    if !(x_hi > x_lo) {
        x_hi = x_lo + 1.0;
    }
    let (lo, hi) = padded_range(
        series
            .iter()
            .flat_map(|(_, b)| b.iter().flat_map(|p| [p.2, p.3])),
    );
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT, 15))
        .margin(8)
        .x_label_area_size(28)
        .y_label_area_size(48)
        .build_cartesian_2d(x_lo..x_hi, lo..hi)
        .map_err(|e| plot_error(path, e))?;
    chart
        .configure_mesh()
        .x_labels(4)
        .y_labels(5)
        .x_label_formatter(&|x| match x_axis {
            XAxis::Steps => step_label(*x),
            XAxis::Value => format!("{x:.2}"),
        })
        .label_style((FONT, 11))
        .draw()
        .map_err(|e| plot_error(path, e))?;
    for (i, (label, b)) in series.iter().enumerate() {
        let color = method_color(i);
        let mut outline: Vec<(f64, f64)> = b.iter().map(|p| (p.0, p.3)).collect();
        outline.extend(b.iter().rev().map(|p| (p.0, p.2)));
        chart
            .draw_series(std::iter::once(Polygon::new(
                outline,
                color.mix(0.15).filled(),
            )))
            .map_err(|e| plot_error(path, e))?;
        let drawn = chart
            .draw_series(LineSeries::new(
                b.iter().map(|p| (p.0, p.1)),
                color.stroke_width(2),
            ))
            .map_err(|e| plot_error(path, e))?;
        if legend {
            drawn.label(label.clone()).legend(move |(x, y)| {
                PathElement::new([(x, y), (x + 18, y)], color.stroke_width(2))
            });
        }
    }
    if legend {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK.mix(0.3))
            .label_font((FONT, 11))
            // A profile falls from 1 to 0: its lower left is empty.
            .position(match x_axis {
                XAxis::Steps => SeriesLabelPosition::UpperLeft,
                XAxis::Value => SeriesLabelPosition::LowerLeft,
            })
            .draw()
            .map_err(|e| plot_error(path, e))?;
    }
    Ok(())
}

fn methods(spec: &StudySpec) -> Vec<String> {
    spec.methods().into_iter().map(|m| m.name).collect()
}

/// One panel per game: training return against steps, mean ± std over seeds per method.
pub fn game_curves(path: &Path, spec: &StudySpec, runs: &[RunRecord]) -> Result<(), String> {
    init_fonts();
    let envs: Vec<String> = spec
        .env_ids()
        .into_iter()
        .filter(|e| runs.iter().any(|r| &r.env == e))
        .collect();
    let cols = envs.len().clamp(1, 5);
    let rows = envs.len().div_ceil(cols).max(1);
    let root = BitMapBackend::new(path, (360 * cols as u32, 280 * rows as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let areas = root.split_evenly((rows, cols));
    for (k, (area, env)) in areas.iter().zip(&envs).enumerate() {
        let series: Vec<(String, Band)> = methods(spec)
            .into_iter()
            .map(|m| {
                let rs: Vec<&RunRecord> = runs
                    .iter()
                    .filter(|r| r.method == m && &r.env == env)
                    .collect();
                let b = band(&rs, "episodic_return");
                (m, b)
            })
            .filter(|(_, b)| !b.is_empty())
            .collect();
        panel(area, path, env, &series, k == 0)?;
    }
    root.present().map_err(|e| plot_error(path, e))
}

/// SIGReg, feature rank and dormant trunk units against steps, mean ± std over every game
/// and seed of each method.
pub fn diagnostic_curves(path: &Path, spec: &StudySpec, runs: &[RunRecord]) -> Result<(), String> {
    init_fonts();
    let root = BitMapBackend::new(path, (1200, 340)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let areas = root.split_evenly((1, 3));
    for (k, (area, (title, column))) in areas
        .iter()
        .zip([
            ("SIGReg of the embedding", "sigreg"),
            ("feature rank", "feature_rank"),
            ("dormant trunk units (%)", "dormant_trunk_pct"),
        ])
        .enumerate()
    {
        let series: Vec<(String, Band)> = methods(spec)
            .into_iter()
            .map(|m| {
                let rs: Vec<&RunRecord> = runs.iter().filter(|r| r.method == m).collect();
                let b = band(&rs, column);
                (m, b)
            })
            .filter(|(_, b)| !b.is_empty())
            .collect();
        panel(area, path, title, &series, k == 0)?;
    }
    root.present().map_err(|e| plot_error(path, e))
}

/// The two panels of `aggregates.png`, exactly as drawn: (title, x axis label, one band per
/// method in the study's order), each band read off the report's numbers.
pub fn aggregate_series(
    spec: &StudySpec,
    report: &StudyReport,
) -> Vec<(String, Vec<(String, Band)>)> {
    let band = |c: &Curve| -> Band {
        c.x.iter()
            .zip(&c.values)
            .map(|(&x, e)| (x, e.value, e.ci_low, e.ci_high))
            .collect()
    };
    let score = if report.normalized {
        "normalised return AUC"
    } else {
        "raw return AUC"
    };
    let curve = if report.normalized {
        "IQM of the normalised training return"
    } else {
        "IQM of the raw training return"
    };
    let of = |pick: &dyn Fn(&super::report::MethodReport) -> &Curve| -> Vec<(String, Band)> {
        method_names(spec)
            .into_iter()
            .filter_map(|m| report.methods.get(&m).map(|r| (m, band(pick(r)))))
            .filter(|(_, b)| !b.is_empty())
            .collect()
    };
    vec![
        (
            format!("performance profile: fraction of runs with {score} > τ"),
            of(&|r| &r.performance_profile),
        ),
        (
            format!("{curve} (95 % CI) over steps"),
            of(&|r| &r.iqm_curve),
        ),
    ]
}

/// rliable's figures from the report's own numbers: the performance profiles and the IQM
/// of the training return over steps, each method's line with its 95 % bootstrap band.
pub fn aggregate_curves(path: &Path, spec: &StudySpec, report: &StudyReport) -> Result<(), String> {
    init_fonts();
    let root = BitMapBackend::new(path, (1100, 380)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let areas = root.split_evenly((1, 2));
    for (k, (area, (title, series))) in areas.iter().zip(aggregate_series(spec, report)).enumerate()
    {
        let axis = if k == 0 { XAxis::Value } else { XAxis::Steps };
        panel_on(area, path, &title, &series, true, axis)?;
    }
    root.present().map_err(|e| plot_error(path, e))
}
