//! The study's tables: `epochs.csv` (every epoch of every run), `table.md` (AUC of each curve,
//! mean ± std over seeds, as the paper's table) and `summary.json` (the same numbers).
//!
//! AUC is the mean of a curve over its epochs (docs/algorithms.md §8); std is the sample standard
//! deviation over seeds (0 for one seed).

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::Serialize;

use super::{EpochRow, RunResult};

/// The columns of `epochs.csv`, in order.
pub const COLUMNS: [&str; 19] = [
    "method",
    "seed",
    "epoch",
    "phase",
    "train_accuracy",
    "loss",
    "sigreg",
    "sigreg_real",
    "sigreg_imag",
    "feature_rank",
    "srank",
    "dormant_pct",
    "dormant_encoder_pct",
    "dormant_trunk_pct",
    "test_accuracy",
    "seconds",
    "labels_fingerprint",
    "sigreg_train",
    "dormant_encoder_channel_pct",
];

/// Every epoch of `runs`, one row each.
pub fn epochs_csv(runs: &[RunResult]) -> String {
    let mut out = COLUMNS.join(",");
    out.push('\n');
    for r in runs {
        for e in &r.rows {
            let _ = writeln!(
                out,
                "{},{},{},{},{:.4},{:.6},{:.6e},{:.6e},{:.6e},{:.4},{},{:.4},{:.4},{:.4},{:.4},{:.3},{:016x},{:.6e},{:.4}",
                r.method,
                r.seed,
                e.epoch,
                e.phase,
                e.train_accuracy,
                e.loss,
                e.sigreg,
                e.sigreg_real,
                e.sigreg_imag,
                e.feature_rank,
                e.srank,
                e.dormant_pct,
                e.dormant_encoder_pct,
                e.dormant_trunk_pct,
                e.test_accuracy,
                e.seconds,
                e.labels_fingerprint,
                e.sigreg_train,
                e.dormant_encoder_channel_pct
            );
        }
    }
    out
}

/// Mean and sample standard deviation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stat {
    pub mean: f64,
    pub std: f64,
}

impl Stat {
    /// Of `values` (NaN mean when empty).
    pub fn of(values: &[f64]) -> Self {
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let std = if values.len() > 1 {
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
        } else {
            0.0
        };
        Self { mean, std }
    }
}

/// AUCs of one method over its seeds (the keys of `summary.json`'s method objects).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MethodSummary {
    pub train_accuracy_auc: Stat,
    pub test_accuracy_auc: Stat,
    pub sigreg_auc: Stat,
    /// AUC of `sigreg_train`, the paper's code's measure.
    pub sigreg_train_auc: Stat,
    pub feature_rank_auc: Stat,
    pub srank_auc: Stat,
    pub dormant_pct_auc: Stat,
}

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StudySummary {
    /// Seeds per method.
    pub seeds: usize,
    /// Wall time of the whole study.
    pub wall_seconds: f64,
    /// `baseline` and/or `sigreg`.
    pub methods: BTreeMap<String, MethodSummary>,
    /// λ_sig of each method.
    pub sigreg_coef: BTreeMap<String, f64>,
    pub dataset: String,
    pub preset: String,
    pub epochs: usize,
    pub epochs_per_phase: usize,
    /// The engine that computed the network (`host`: the CPU fast path, or `burn`) and the
    /// backend it ran on.
    pub engine: String,
    pub backend: String,
}

fn auc(rows: &[EpochRow], f: impl Fn(&EpochRow) -> f64) -> f64 {
    rows.iter().map(f).sum::<f64>() / rows.len().max(1) as f64
}

/// Per-method AUC statistics of `runs`, methods in first-seen order.
pub fn method_summaries(runs: &[RunResult]) -> Vec<(String, MethodSummary)> {
    let mut names: Vec<String> = Vec::new();
    for r in runs {
        if !names.contains(&r.method) {
            names.push(r.method.clone());
        }
    }
    names
        .into_iter()
        .map(|m| {
            let of = |f: &dyn Fn(&EpochRow) -> f64| {
                let v: Vec<f64> = runs
                    .iter()
                    .filter(|r| r.method == m)
                    .map(|r| auc(&r.rows, f))
                    .collect();
                Stat::of(&v)
            };
            let s = MethodSummary {
                train_accuracy_auc: of(&|e| e.train_accuracy),
                test_accuracy_auc: of(&|e| e.test_accuracy),
                sigreg_auc: of(&|e| e.sigreg),
                sigreg_train_auc: of(&|e| e.sigreg_train),
                feature_rank_auc: of(&|e| e.feature_rank),
                srank_auc: of(&|e| e.srank as f64),
                dormant_pct_auc: of(&|e| e.dormant_pct),
            };
            (m, s)
        })
        .collect()
}

/// The paper's table: one row per method, AUC mean ± std over seeds.
pub fn table_md(
    summaries: &[(String, MethodSummary)],
    seeds: usize,
    epochs: usize,
    title: &str,
) -> String {
    let mut out = format!(
        "# {title}\n\nArea under each per-epoch curve (its mean over epochs), mean ± std over {seeds} seed(s).\n\n\
| Method | Train accuracy % (↑) | Test accuracy % | SIGReg loss (↓) | SIGReg, training minibatches (↓) | Feature rank (↑) | srank (↑) | Dormant % (↓) |\n\
|---|---|---|---|---|---|---|---|\n"
    );
    let cell = |s: Stat, digits: usize| format!("{:.*} ± {:.*}", digits, s.mean, digits, s.std);
    for (name, m) in summaries {
        let _ = writeln!(
            out,
            "| {name} | {} | {} | {} | {} | {} | {} | {} |",
            cell(m.train_accuracy_auc, 1),
            cell(m.test_accuracy_auc, 1),
            cell(m.sigreg_auc, 4),
            cell(m.sigreg_train_auc, 4),
            cell(m.feature_rank_auc, 1),
            cell(m.srank_auc, 1),
            cell(m.dormant_pct_auc, 1)
        );
    }
    // The paper's tab:auc_results: each curve summed over the epochs (accuracy and dormancy as
    // fractions, so their sums over 100 epochs read as mean percentages there).
    let _ = write!(
        out,
        "\nThe paper's layout (tab:auc_results): each curve summed over the {epochs} epochs, \
         accuracy and dormant units as fractions; the mean over epochs beside each.\n\n\
| Method | Train accuracy (↑) | SIGReg loss (↓) | Feature rank (↑) | Dormant neurons (↓) |\n\
|---|---|---|---|---|\n"
    );
    let e = epochs as f64;
    let both = |s: Stat, scale: f64, digits: usize| {
        format!(
            "{:.*} (mean {:.*})",
            digits,
            s.mean * scale * e,
            digits.max(2),
            s.mean * scale
        )
    };
    for (name, m) in summaries {
        let _ = writeln!(
            out,
            "| {name} | {} | {} | {} | {} |",
            both(m.train_accuracy_auc, 0.01, 1),
            both(m.sigreg_train_auc, 1.0, 1),
            both(m.feature_rank_auc, 1.0, 1),
            both(m.dormant_pct_auc, 0.01, 1)
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(epoch: usize, acc: f64) -> EpochRow {
        EpochRow {
            epoch,
            phase: 1,
            train_accuracy: acc,
            loss: 1.0,
            sigreg: 0.1,
            sigreg_train: 0.2,
            sigreg_real: 0.05,
            sigreg_imag: 0.05,
            feature_rank: 10.0,
            srank: 5,
            dormant_pct: 2.0,
            dormant_encoder_pct: 1.0,
            dormant_trunk_pct: 3.0,
            dormant_encoder_channel_pct: 0.5,
            test_accuracy: 50.0,
            seconds: 1.0,
            labels_fingerprint: 7,
        }
    }

    #[test]
    fn auc_is_the_mean_over_epochs_and_std_is_over_seeds() {
        let run = |seed, accs: &[f64]| RunResult {
            method: "baseline".into(),
            seed,
            sigreg_coef: 0.0,
            rows: accs
                .iter()
                .enumerate()
                .map(|(i, &a)| row(i + 1, a))
                .collect(),
            wall_seconds: 1.0,
        };
        let runs = [run(1, &[10.0, 30.0]), run(2, &[40.0, 60.0])];
        let s = method_summaries(&runs);
        assert_eq!(s.len(), 1);
        let acc = s[0].1.train_accuracy_auc;
        assert_eq!(acc.mean, 35.0);
        // AUCs 20 and 50: sample std 15·√2.
        assert!((acc.std - 15.0 * 2f64.sqrt()).abs() < 1e-12);
        let csv = epochs_csv(&runs);
        assert_eq!(csv.lines().count(), 5);
        assert_eq!(
            csv.lines().next().unwrap().split(',').count(),
            COLUMNS.len()
        );
        let t = table_md(&s, 2, 4, "t");
        assert!(t.contains("| baseline | 35.0 ± 21.2 |"), "{t}");
        // The paper's layout: 35 % over 4 epochs sums to 1.4.
        assert!(t.contains("| baseline | 1.4 (mean 0.35) |"), "{t}");
    }
}
