//! Shared plotting set-up: an embedded font (so PNGs have text on any machine, no system
//! fonts needed) and the symmetric-log transform.

use std::sync::Once;

/// Font family name every plot uses.
pub const FONT: &str = "sans-serif";

/// Registers the embedded DejaVu Sans as [`FONT`]; call before drawing text.
pub fn init_fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // DejaVu Sans is a valid TrueType font, so registration cannot fail.
        let _ = plotters::style::register_font(
            FONT,
            plotters::style::FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

/// Symmetric log (as matplotlib's `symlog`): linear within `±c`, one unit per decade
/// outside, continuous and odd. Integer values land on `0, ±c, ±10c, ±100c, ...`.
pub fn symlog(x: f64, c: f64) -> f64 {
    if x.abs() <= c {
        x / c
    } else {
        x.signum() * (1.0 + (x.abs() / c).log10())
    }
}

/// Inverse of [`symlog`].
pub fn symlog_inverse(y: f64, c: f64) -> f64 {
    if y.abs() <= 1.0 {
        y * c
    } else {
        y.signum() * c * 10f64.powf(y.abs() - 1.0)
    }
}

/// Short tick label for a value shown on a symlog axis.
pub fn symlog_label(y: f64, c: f64) -> String {
    let x = symlog_inverse(y, c);
    if x.abs() < c * 1e-3 {
        "0".into()
    } else {
        format!("{x:.0e}")
    }
}

/// `250k`, `1M`, `1.5M`: a step count as people read it.
pub fn step_label(x: f64) -> String {
    let a = x.abs();
    let (v, unit) = if a >= 1e9 {
        (x / 1e9, "G")
    } else if a >= 1e6 {
        (x / 1e6, "M")
    } else if a >= 1e3 {
        (x / 1e3, "k")
    } else {
        (x, "")
    };
    let text = format!("{v:.1}");
    let text = text.strip_suffix(".0").unwrap_or(&text);
    format!("{text}{unit}")
}

/// The y-range of a panel: the finite values' span padded by 5 % (0..1 when there are none).
pub fn padded_range(values: impl IntoIterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if lo.is_finite() {
        let pad = ((hi - lo) * 0.05).max(1e-9);
        (lo - pad, hi + pad)
    } else {
        (0.0, 1.0)
    }
}

/// Writes grayscale frames (`height × width` bytes each) side by side into a PNG, `per_row`
/// frames a row with a 2-pixel gap, each frame drawn at `scale` × its size: the strip of
/// `isorl envs play` for Atari.
pub fn gray_strip(
    path: &std::path::Path,
    frames: &[&[u8]],
    height: usize,
    width: usize,
    per_row: usize,
    scale: usize,
) -> Result<(), String> {
    use plotters::prelude::*;
    if frames.is_empty() {
        return Err("no frames to draw".into());
    }
    let per_row = per_row.clamp(1, frames.len());
    let rows = frames.len().div_ceil(per_row);
    let gap = 2;
    let (cell_w, cell_h) = (width * scale + gap, height * scale + gap);
    let size = (
        (per_row * cell_w + gap) as u32,
        (rows * cell_h + gap) as u32,
    );
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&RGBColor(40, 40, 160))
        .map_err(|e| plot_error(path, e))?;
    for (k, f) in frames.iter().enumerate() {
        assert_eq!(f.len(), height * width, "frame {k} has the wrong size");
        let (x0, y0) = (gap + (k % per_row) * cell_w, gap + (k / per_row) * cell_h);
        for y in 0..height * scale {
            for x in 0..width * scale {
                let v = f[(y / scale) * width + x / scale];
                root.draw_pixel(((x0 + x) as i32, (y0 + y) as i32), &RGBColor(v, v, v))
                    .map_err(|e| plot_error(path, e))?;
            }
        }
    }
    root.present().map_err(|e| plot_error(path, e))
}

/// Maps a plotters error to a message naming the file.
pub fn plot_error(path: &std::path::Path, e: impl std::fmt::Display) -> String {
    format!("cannot draw '{}': {e}", path.display())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_counts_read_as_people_read_them() {
        let labels: Vec<String> = [0.0, 500.0, 12_288.0, 250_000.0, 1e6, 1.5e6, 4e7]
            .iter()
            .map(|&x| step_label(x))
            .collect();
        assert_eq!(labels, ["0", "500", "12.3k", "250k", "1M", "1.5M", "40M"]);
    }

    #[test]
    fn a_padded_range_ignores_non_finite_values() {
        let (lo, hi) = padded_range([1.0, f64::NAN, 3.0, f64::INFINITY]);
        assert!(
            (lo - 0.9).abs() < 1e-12 && (hi - 3.1).abs() < 1e-12,
            "{lo} {hi}"
        );
        assert_eq!(padded_range([f64::NAN]), (0.0, 1.0));
    }

    #[test]
    fn symlog_is_odd_and_inverts() {
        for x in [-3.0, -1e-4, 0.0, 2e-3, 5.0] {
            assert!((symlog_inverse(symlog(x, 1e-3), 1e-3) - x).abs() < 1e-12 * x.abs().max(1.0));
            assert_eq!(symlog(-x, 1e-3), -symlog(x, 1e-3));
        }
    }
}
