//! `shuffle_labels.png`: training accuracy, SIGReg, feature rank and dormant % against epochs,
//! one line (mean over seeds) per method with a band from the lowest to the highest seed,
//! dashed verticals at the phase boundaries (where the labels were re-drawn).

use std::path::Path;

use plotters::prelude::*;

use super::{EpochRow, RunResult};
use crate::plot::{init_fonts, padded_range, plot_error, FONT};

type Column = fn(&EpochRow) -> f64;

const PANELS: [(&str, Column); 4] = [
    ("training accuracy (%)", |e| e.train_accuracy),
    ("SIGReg loss of the embedding", |e| e.sigreg),
    ("feature rank", |e| e.feature_rank),
    ("dormant units (%)", |e| e.dormant_pct),
];

/// Per epoch of one method: (epoch, mean, min, max) over its seeds.
fn band(runs: &[&RunResult], f: Column) -> Vec<(f64, f64, f64, f64)> {
    let epochs = runs.iter().map(|r| r.rows.len()).min().unwrap_or(0);
    (0..epochs)
        .map(|i| {
            let v: Vec<f64> = runs.iter().map(|r| f(&r.rows[i])).collect();
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            ((i + 1) as f64, mean, lo, hi)
        })
        .collect()
}

/// Draws the 2 × 2 study figure of `runs` to `path`.
pub fn study_figure(
    path: &Path,
    runs: &[RunResult],
    epochs_per_phase: usize,
    title: &str,
) -> Result<(), String> {
    init_fonts();
    let mut methods: Vec<&str> = Vec::new();
    for r in runs {
        if !methods.contains(&r.method.as_str()) {
            methods.push(&r.method);
        }
    }
    let epochs = runs.iter().map(|r| r.rows.len()).max().unwrap_or(1).max(1);
    let root = BitMapBackend::new(path, (1200, 860)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let root = root
        .titled(title, (FONT, 20))
        .map_err(|e| plot_error(path, e))?;
    for (area, (caption, f)) in root.split_evenly((2, 2)).iter().zip(PANELS) {
        let bands: Vec<(&str, Vec<(f64, f64, f64, f64)>)> = methods
            .iter()
            .map(|&m| {
                let of: Vec<&RunResult> = runs.iter().filter(|r| r.method == m).collect();
                (m, band(&of, f))
            })
            .collect();
        let (lo, hi) = padded_range(
            bands
                .iter()
                .flat_map(|(_, b)| b.iter().flat_map(|p| [p.2, p.3])),
        );
        let mut chart = ChartBuilder::on(area)
            .caption(caption, (FONT, 17))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(60)
            .build_cartesian_2d(0.5..epochs as f64 + 0.5, lo..hi)
            .map_err(|e| plot_error(path, e))?;
        chart
            .configure_mesh()
            .x_desc("epoch")
            .x_label_formatter(&|x| format!("{x:.0}"))
            .label_style((FONT, 13))
            .y_label_formatter(&|v| {
                if v.abs() < 0.1 && *v != 0.0 {
                    format!("{v:.3}")
                } else {
                    format!("{v:.1}")
                }
            })
            .draw()
            .map_err(|e| plot_error(path, e))?;
        if epochs_per_phase > 0 {
            for b in (epochs_per_phase..epochs).step_by(epochs_per_phase) {
                let x = b as f64 + 0.5;
                chart
                    .draw_series(DashedLineSeries::new(
                        [(x, lo), (x, hi)],
                        6,
                        5,
                        BLACK.mix(0.4).stroke_width(1),
                    ))
                    .map_err(|e| plot_error(path, e))?;
            }
        }
        for (i, (name, b)) in bands.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            let mut outline: Vec<(f64, f64)> = b.iter().map(|p| (p.0, p.3)).collect();
            outline.extend(b.iter().rev().map(|p| (p.0, p.2)));
            chart
                .draw_series(std::iter::once(Polygon::new(
                    outline,
                    color.mix(0.2).filled(),
                )))
                .map_err(|e| plot_error(path, e))?;
            chart
                .draw_series(LineSeries::new(
                    b.iter().map(|p| (p.0, p.1)),
                    color.stroke_width(2),
                ))
                .map_err(|e| plot_error(path, e))?
                .label(name.to_string())
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 18, y)], color.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK.mix(0.3))
            .label_font((FONT, 12))
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|e| plot_error(path, e))?;
    }
    root.present().map_err(|e| plot_error(path, e))
}
