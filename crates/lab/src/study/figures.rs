//! The report's figures: per-game return curves with seed bands (`curves.png`) and the
//! diagnostics panels averaged over games and seeds (`diagnostics.png`), one colour per
//! method.

use std::path::Path;

use plotters::prelude::*;

use super::report::RunRecord;
use super::spec::StudySpec;
use crate::plot::{init_fonts, padded_range, plot_error, FONT};

/// (step, mean, std) per log point.
type Band = Vec<(f64, f64, f64)>;

/// Per log point of `runs` (aligned by index): step, mean and std of `column` over the runs
/// that logged it there.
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
            Some((step, mean, std))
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

/// One panel: each method's mean line and ±1 std band.
fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    path: &Path,
    title: &str,
    series: &[(String, Band)],
    legend: bool,
) -> Result<(), String> {
    let max_step = series
        .iter()
        .flat_map(|(_, b)| b.iter().map(|p| p.0))
        .fold(1.0f64, f64::max);
    let (lo, hi) = padded_range(
        series
            .iter()
            .flat_map(|(_, b)| b.iter().flat_map(|p| [p.1 - p.2, p.1 + p.2])),
    );
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT, 15))
        .margin(8)
        .x_label_area_size(28)
        .y_label_area_size(48)
        .build_cartesian_2d(0.0..max_step, lo..hi)
        .map_err(|e| plot_error(path, e))?;
    chart
        .configure_mesh()
        .x_labels(4)
        .y_labels(5)
        .x_label_formatter(&|x| format!("{:.1e}", x))
        .label_style((FONT, 11))
        .draw()
        .map_err(|e| plot_error(path, e))?;
    for (i, (label, b)) in series.iter().enumerate() {
        let color = method_color(i);
        let mut outline: Vec<(f64, f64)> = b.iter().map(|p| (p.0, p.1 + p.2)).collect();
        outline.extend(b.iter().rev().map(|p| (p.0, p.1 - p.2)));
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
            .position(SeriesLabelPosition::UpperLeft)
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
