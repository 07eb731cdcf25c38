//! The toy study's figures, drawn as the paper's appendix draws them.
//!
//! - `tracking_{distribution}_kappa{κ}.png`: ‖e_t‖ on a log axis, one row per d and one
//!   column per seed; green dots and dotted lines at the switches, light red lines at the
//!   updates that made the norm grow.
//! - `arrows_{distribution}_kappa{κ}.png` (d = 2): one row per phase, one column per seed;
//!   black segments from the origin to e_t, and from each e_t to the next, red where the norm
//!   grew and blue where it shrank; green dot at the first error of the phase; both axes
//!   symmetric-log.
//! - `divergence.png`: mean ‖e_t‖ over seeds, one panel per κ, one line per β.

use std::path::{Path, PathBuf};

use plotters::coord::types::RangedCoordf64;
use plotters::element::DashedPathElement;
use plotters::prelude::*;

use super::{DivergenceConfig, DivergenceRun, FeatureDistribution, TrackingCase, TrackingConfig};
use crate::plot::{init_fonts, plot_error, symlog, symlog_label, FONT};

const FLOOR: f64 = 1e-12;

type ErrorChart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, LogCoord<f64>>>;

/// A panel of ‖e_t‖ (log axis) against the step, with its axes drawn.
fn error_norm_chart<'a, 'b>(
    area: &'a DrawingArea<BitMapBackend<'b>, plotters::coord::Shift>,
    caption: String,
    steps: usize,
    (lo, hi): (f64, f64),
    path: &Path,
) -> Result<ErrorChart<'a, 'b>, String> {
    let mut chart = ChartBuilder::on(area)
        .caption(caption, (FONT, 15))
        .margin(8)
        .x_label_area_size(28)
        .y_label_area_size(52)
        .build_cartesian_2d(0f64..steps as f64, (lo..hi).log_scale())
        .map_err(|e| plot_error(path, e))?;
    chart
        .configure_mesh()
        .x_desc("step t")
        .y_desc("‖e_t‖")
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_labels(5)
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .label_style((FONT, 11))
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(|e| plot_error(path, e))?;
    Ok(chart)
}

fn kappa_tag(kappa: f64) -> String {
    format!("{kappa}").replace('.', "p")
}

fn cases_of(cases: &[TrackingCase], dist: FeatureDistribution, kappa: f64) -> Vec<&TrackingCase> {
    cases
        .iter()
        .filter(|c| c.distribution == dist && c.kappa == kappa)
        .collect()
}

/// Draws every tracking figure into `dir`; returns the files written.
pub fn tracking_figures(
    cfg: &TrackingConfig,
    cases: &[TrackingCase],
    dir: &Path,
) -> Result<Vec<PathBuf>, String> {
    init_fonts();
    let mut written = Vec::new();
    for &dist in &cfg.distributions {
        for &kappa in &cfg.kappas {
            let subset = cases_of(cases, dist, kappa);
            let path = dir.join(format!("tracking_{}_kappa{}.png", dist, kappa_tag(kappa)));
            norm_figure(cfg, &subset, dist, kappa, &path)?;
            written.push(path);
            if cfg.dims.contains(&2) {
                let two: Vec<&TrackingCase> =
                    subset.iter().copied().filter(|c| c.dim == 2).collect();
                let path = dir.join(format!("arrows_{}_kappa{}.png", dist, kappa_tag(kappa)));
                arrow_figure(cfg, &two, dist, kappa, &path)?;
                written.push(path);
            }
        }
    }
    Ok(written)
}

fn norm_figure(
    cfg: &TrackingConfig,
    cases: &[&TrackingCase],
    dist: FeatureDistribution,
    kappa: f64,
    path: &Path,
) -> Result<(), String> {
    let (rows, cols) = (cfg.dims.len(), cfg.seeds.len());
    let root =
        BitMapBackend::new(path, (380 * cols as u32, 40 + 280 * rows as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let title = format!(
        "Tracking error ‖w_t − w*‖, {dist} features, κ = {kappa} (red: updates that grew ‖e‖)"
    );
    let root = root
        .titled(&title, (FONT, 20))
        .map_err(|e| plot_error(path, e))?;
    let panels = root.split_evenly((rows, cols));
    for (r, &dim) in cfg.dims.iter().enumerate() {
        for (col, &seed) in cfg.seeds.iter().enumerate() {
            let Some(case) = cases.iter().find(|c| c.dim == dim && c.seed == seed) else {
                continue;
            };
            let area = &panels[r * cols + col];
            let norms: Vec<f64> = case.steps.iter().map(|s| s.norm().max(FLOOR)).collect();
            let lo = norms
                .iter()
                .cloned()
                .fold(f64::INFINITY, f64::min)
                .max(FLOOR)
                / 2.0;
            let hi = norms.iter().cloned().fold(0.0, f64::max) * 2.0;
            let mut chart = error_norm_chart(
                area,
                format!("d = {dim}, seed {seed}"),
                cfg.steps,
                (lo, hi),
                path,
            )?;
            let inc = RED.mix(0.35);
            chart
                .draw_series(case.steps.iter().filter(|s| s.increased()).map(|s| {
                    PathElement::new(
                        vec![(s.t as f64, lo), (s.t as f64, hi)],
                        inc.stroke_width(1),
                    )
                }))
                .map_err(|e| plot_error(path, e))?;
            for &sw in &cfg.switches {
                chart
                    .draw_series(std::iter::once(DashedPathElement::new(
                        vec![(sw as f64, lo), (sw as f64, hi)],
                        4,
                        4,
                        BLACK.mix(0.6),
                    )))
                    .map_err(|e| plot_error(path, e))?;
            }
            chart
                .draw_series(LineSeries::new(
                    norms.iter().enumerate().map(|(t, &n)| (t as f64, n)),
                    BLUE.stroke_width(2),
                ))
                .map_err(|e| plot_error(path, e))?;
            chart
                .draw_series(
                    cfg.switches
                        .iter()
                        .map(|&sw| Circle::new((sw as f64, norms[sw]), 4, GREEN.filled())),
                )
                .map_err(|e| plot_error(path, e))?;
        }
    }
    root.present().map_err(|e| plot_error(path, e))
}

fn arrow_figure(
    cfg: &TrackingConfig,
    cases: &[&TrackingCase],
    dist: FeatureDistribution,
    kappa: f64,
    path: &Path,
) -> Result<(), String> {
    let starts = cfg.phase_starts();
    let (rows, cols) = (starts.len(), cfg.seeds.len());
    let root =
        BitMapBackend::new(path, (360 * cols as u32, 40 + 340 * rows as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let title = format!("Error vectors e_t in 2-D, {dist} features, κ = {kappa} (red: ‖e‖ grew, blue: shrank; symlog axes)");
    let root = root
        .titled(&title, (FONT, 18))
        .map_err(|e| plot_error(path, e))?;
    let panels = root.split_evenly((rows, cols));
    let c = 1e-3;
    for (p, &start) in starts.iter().enumerate() {
        let end = starts.get(p + 1).copied().unwrap_or(cfg.steps);
        for (col, &seed) in cfg.seeds.iter().enumerate() {
            let Some(case) = cases.iter().find(|k| k.seed == seed) else {
                continue;
            };
            let area = &panels[p * cols + col];
            let steps = &case.steps[start..end];
            let pts: Vec<(f64, f64)> = steps
                .iter()
                .map(|s| (symlog(s.error[0], c), symlog(s.error[1], c)))
                .collect();
            let last = steps
                .last()
                .map(|s| (symlog(s.error_after[0], c), symlog(s.error_after[1], c)))
                .unwrap_or((0.0, 0.0));
            let lim = pts
                .iter()
                .chain(std::iter::once(&last))
                .map(|(x, y)| x.abs().max(y.abs()))
                .fold(1.0, f64::max)
                .ceil()
                + 0.3;
            let target = &case.targets[p];
            let mut chart = ChartBuilder::on(area)
                .caption(
                    format!(
                        "seed {seed}, phase {} (w* = ({:.2}, {:.2}))",
                        p + 1,
                        target[0],
                        target[1]
                    ),
                    (FONT, 14),
                )
                .margin(8)
                .x_label_area_size(26)
                .y_label_area_size(44)
                .build_cartesian_2d(-lim..lim, -lim..lim)
                .map_err(|e| plot_error(path, e))?;
            chart
                .configure_mesh()
                .x_label_formatter(&|v| symlog_label(*v, c))
                .y_label_formatter(&|v| symlog_label(*v, c))
                .label_style((FONT, 10))
                .x_labels(5)
                .y_labels(5)
                .light_line_style(WHITE.mix(0.0))
                .draw()
                .map_err(|e| plot_error(path, e))?;
            chart
                .draw_series(
                    pts.iter()
                        .map(|&q| PathElement::new(vec![(0.0, 0.0), q], BLACK.mix(0.25))),
                )
                .map_err(|e| plot_error(path, e))?;
            let nexts: Vec<(f64, f64)> = pts
                .iter()
                .skip(1)
                .copied()
                .chain(std::iter::once(last))
                .collect();
            for ((s, &a), &b) in steps.iter().zip(&pts).zip(&nexts) {
                let color = if s.increased() { RED } else { BLUE };
                let head = arrow_head(a, b, lim * 0.04);
                chart
                    .draw_series([
                        PathElement::new(vec![a, b], color.stroke_width(1)),
                        PathElement::new(head, color.stroke_width(1)),
                    ])
                    .map_err(|e| plot_error(path, e))?;
            }
            if let Some(&first) = pts.first() {
                chart
                    .draw_series(std::iter::once(Circle::new(first, 5, GREEN.filled())))
                    .map_err(|e| plot_error(path, e))?;
            }
        }
    }
    root.present().map_err(|e| plot_error(path, e))
}

/// The two barbs of an arrow head at `b` for a shaft from `a`, as one path through the tip.
fn arrow_head(a: (f64, f64), b: (f64, f64), size: f64) -> Vec<(f64, f64)> {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len = (dx * dx + dy * dy).sqrt();
    if len < 1e-12 {
        return vec![b, b];
    }
    let size = size.min(len * 0.5);
    let (ux, uy) = (dx / len, dy / len);
    let barb = |angle: f64| {
        let (s, c) = angle.sin_cos();
        (
            b.0 - size * (ux * c - uy * s),
            b.1 - size * (ux * s + uy * c),
        )
    };
    vec![barb(0.45), b, barb(-0.45)]
}

/// Draws `divergence.png` into `dir`.
pub fn divergence_figure(
    cfg: &DivergenceConfig,
    runs: &[DivergenceRun],
    dir: &Path,
) -> Result<PathBuf, String> {
    init_fonts();
    let path = dir.join("divergence.png");
    draw_divergence(cfg, runs, &path)?;
    Ok(path)
}

fn draw_divergence(
    cfg: &DivergenceConfig,
    runs: &[DivergenceRun],
    path: &Path,
) -> Result<(), String> {
    let cols = cfg.kappas.len();
    let root = BitMapBackend::new(path, (380 * cols as u32, 360)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let title = format!("Divergent direction: e_0 = −β v_d, target drifting by {}·β along v_d per step (mean over seeds)", cfg.drift);
    let root = root
        .titled(&title, (FONT, 18))
        .map_err(|e| plot_error(path, e))?;
    let panels = root.split_evenly((1, cols));
    let all = runs.iter().flat_map(|r| r.error_norm.iter().copied());
    let (lo, hi) = all.fold((f64::INFINITY, 0f64), |(lo, hi), x| {
        (lo.min(x.max(FLOOR)), hi.max(x))
    });
    let (lo, hi) = (lo / 2.0, hi * 2.0);
    for (k, &kappa) in cfg.kappas.iter().enumerate() {
        let mut chart = error_norm_chart(
            &panels[k],
            format!("κ = {kappa}"),
            cfg.steps,
            (lo, hi),
            path,
        )?;
        for (b, &beta) in cfg.betas.iter().enumerate() {
            let group: Vec<&DivergenceRun> = runs
                .iter()
                .filter(|r| r.kappa == kappa && r.beta == beta)
                .collect();
            if group.is_empty() {
                continue;
            }
            let len = group[0].error_norm.len();
            let mean: Vec<(f64, f64)> = (0..len)
                .map(|t| {
                    (
                        t as f64,
                        (group.iter().map(|r| r.error_norm[t]).sum::<f64>() / group.len() as f64)
                            .max(FLOOR),
                    )
                })
                .collect();
            let color = Palette99::pick(b).to_rgba();
            chart
                .draw_series(LineSeries::new(mean, color.stroke_width(2)))
                .map_err(|e| plot_error(path, e))?
                .label(format!("β = {beta}"))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK.mix(0.3))
            .label_font((FONT, 12))
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(|e| plot_error(path, e))?;
    }
    root.present().map_err(|e| plot_error(path, e))
}
