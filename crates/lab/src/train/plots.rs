//! Learning-curve figures of run folders: return, SIGReg, feature rank, dormant trunk units,
//! the task and regularizer gradient norms and churn against environment steps, one line per
//! run (`curves.png` of a run, `isorl plot`); the loss landscape and MuJoCo's reward terms in
//! rows of their own where a run has them.

use std::path::Path;

use plotters::prelude::*;

use super::metrics::Row;
use crate::plot::{init_fonts, padded_range, plot_error, FONT};

/// One panel: (title, column, second column drawn dashed).
type Panel = (&'static str, &'static str, Option<&'static str>);

/// The rows of three panels. The first two are always drawn; a later one where a run has
/// values in its first panel's column.
const ROWS: [[Panel; 3]; 4] = [
    [
        (
            "return (solid: training episodes, dashed: greedy eval)",
            "episodic_return",
            Some("eval_return"),
        ),
        ("SIGReg of the embedding", "sigreg", None),
        ("feature rank", "feature_rank", None),
    ],
    [
        ("dormant trunk units (%)", "dormant_trunk_pct", None),
        (
            "gradient norm (solid: task, dashed: λ·regularizer)",
            "grad_norm_task",
            Some("grad_norm_reg"),
        ),
        (
            "churn per update (solid: policy, dashed: embedding)",
            "policy_churn",
            Some("repr_churn"),
        ),
    ],
    [
        // Drawn when a run measured the landscape (log10 of the values).
        (
            "log10 Hessian condition (solid: before, dashed: after the update)",
            "hessian_condition",
            Some("hessian_condition_after"),
        ),
        (
            "log10 Hessian (solid: λ_max, dashed: trace)",
            "hessian_lambda_max",
            Some("hessian_trace"),
        ),
        (
            "cosine of consecutive minibatch gradients",
            "grad_cosine",
            None,
        ),
    ],
    [
        // Drawn for MuJoCo tasks: the reward's terms summed over each episode (they add up to the
        // return), means over the episodes that ended since the last log point.
        (
            "reward terms per episode (solid: forward, dashed: control cost)",
            "reward_forward",
            Some("reward_ctrl"),
        ),
        (
            "reward terms per episode (solid: survive, dashed: contact cost)",
            "reward_survive",
            Some("reward_contact"),
        ),
        ("forward velocity (m/s, episode mean)", "x_velocity", None),
    ],
];

/// Panels whose values are drawn as log10 (they span orders of magnitude).
const LOG_PANELS: [&str; 2] = ["hessian_condition", "hessian_lambda_max"];

/// Draws the learning-curve figure of `runs` (label, rows) to `path`: 2 × 3 panels, a row of
/// the Hessian's condition number, λ_max and trace and the consecutive-gradient cosine when a
/// run measured the landscape, and a row of reward terms and forward velocity for MuJoCo.
pub fn curves_figure(path: &Path, runs: &[(String, Vec<Row>)]) -> Result<(), String> {
    init_fonts();
    let has = |column: &str| {
        runs.iter()
            .any(|(_, rows)| rows.iter().any(|r| r.get(column).is_finite()))
    };
    let drawn: Vec<Panel> = ROWS
        .iter()
        .enumerate()
        .filter(|(i, row)| *i < 2 || has(row[0].1))
        .flat_map(|(_, row)| row.iter().copied())
        .collect();
    let rows_of_panels = drawn.len() / 3;
    let root = BitMapBackend::new(path, (1500, 410 * rows_of_panels as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let panels = root.split_evenly((rows_of_panels, 3));
    let max_step = runs
        .iter()
        .flat_map(|(_, rows)| rows.iter().map(|r| r.get("step")))
        .filter(|s| s.is_finite())
        .fold(1.0f64, f64::max);
    for (area, (title, column, dashed)) in panels.iter().zip(drawn) {
        let log = LOG_PANELS.contains(&column);
        let y = move |v: f64| if log { v.abs().log10() } else { v };
        let values: Vec<f64> = runs
            .iter()
            .flat_map(|(_, rows)| {
                rows.iter()
                    .flat_map(|r| [r.get(column), dashed.map(|d| r.get(d)).unwrap_or(f64::NAN)])
            })
            .map(y)
            .filter(|v| v.is_finite())
            .collect();
        let (lo, hi) = padded_range(values);
        let mut chart = ChartBuilder::on(area)
            .caption(title, (FONT, 17))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(0.0..max_step, lo..hi)
            .map_err(|e| plot_error(path, e))?;
        chart
            .configure_mesh()
            .x_desc("environment steps")
            .x_labels(6)
            .y_labels(6)
            .x_label_formatter(&|x| crate::plot::step_label(*x))
            .label_style((FONT, 13))
            .draw()
            .map_err(|e| plot_error(path, e))?;
        for (i, (label, rows)) in runs.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            let points = |col: &str| -> Vec<(f64, f64)> {
                rows.iter()
                    .map(|r| (r.get("step"), y(r.get(col))))
                    .filter(|(x, y)| x.is_finite() && y.is_finite())
                    .collect()
            };
            chart
                .draw_series(LineSeries::new(points(column), color.stroke_width(2)))
                .map_err(|e| plot_error(path, e))?
                .label(label.clone())
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 18, y)], color.stroke_width(2))
                });
            if let Some(d) = dashed {
                let pts = points(d);
                chart
                    .draw_series(DashedLineSeries::new(pts, 6, 4, color.stroke_width(1)))
                    .map_err(|e| plot_error(path, e))?;
            }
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
