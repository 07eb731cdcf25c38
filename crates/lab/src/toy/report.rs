//! The toy study's tables: `tracking.csv`, `summary.csv`, `summary.md`, `divergence.csv`.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use super::{CaseSummary, DivergenceRun, TrackingCase};

/// Every step of every case: case keys, t, phase, ‖e_t‖, and whether that step's update grew it.
pub fn tracking_csv(cases: &[TrackingCase]) -> String {
    let mut out = String::from("distribution,kappa,dim,seed,t,phase,error_norm,increase\n");
    for c in cases {
        for s in &c.steps {
            let _ = writeln!(
                out,
                "{},{},{},{},{},{},{:.9e},{}",
                c.distribution,
                c.kappa,
                c.dim,
                c.seed,
                s.t,
                s.phase,
                s.norm(),
                s.increased() as u8
            );
        }
    }
    out
}

fn phases(summaries: &[CaseSummary]) -> usize {
    summaries
        .iter()
        .map(|s| s.reconverge_steps.len())
        .max()
        .unwrap_or(0)
}

/// One row per case; an empty re-convergence cell means it never got back within tolerance.
pub fn summary_csv(summaries: &[CaseSummary]) -> String {
    let n = phases(summaries);
    let mut out = String::from("distribution,kappa,dim,seed,lr,increase_steps");
    for p in 1..=n {
        let _ = write!(out, ",reconverge_phase_{p}");
    }
    out.push_str(",final_error\n");
    for s in summaries {
        let _ = write!(
            out,
            "{},{},{},{},{},{}",
            s.distribution, s.kappa, s.dim, s.seed, s.lr, s.increase_steps
        );
        for r in &s.reconverge_steps {
            out.push(',');
            if let Some(r) = r {
                let _ = write!(out, "{r}");
            }
        }
        let _ = writeln!(out, ",{:.6e}", s.final_error);
    }
    out
}

/// Markdown: the seed-averaged table per (distribution, κ, d), then every case.
pub fn summary_md(summaries: &[CaseSummary], tolerance: f64) -> String {
    let n = phases(summaries);
    let mut groups: BTreeMap<(usize, u64, usize), Vec<&CaseSummary>> = BTreeMap::new();
    for s in summaries {
        groups
            .entry((s.distribution as usize, s.kappa.to_bits(), s.dim))
            .or_default()
            .push(s);
    }
    let mut out = String::from("# Toy linear tracking: summary\n\n");
    let _ = writeln!(
        out,
        "Increase steps: SGD updates that made ‖e‖ grow. Re-convergence: steps after a phase starts until ‖e_t‖ ≤ {tolerance} \
         (mean over the seeds that got there; `never k/n` when k of n seeds did not).\n"
    );
    out.push_str("| distribution | κ | d | η | increase steps (mean) |");
    for p in 1..=n {
        let _ = write!(out, " re-converge phase {p} |");
    }
    out.push_str(" final ‖e‖ (mean) |\n|---|---|---|---|---|");
    out.push_str(&"---|".repeat(n));
    out.push_str("---|\n");
    for group in groups.values() {
        let first = group[0];
        let count = group.len() as f64;
        let inc = group.iter().map(|s| s.increase_steps as f64).sum::<f64>() / count;
        let _ = write!(
            out,
            "| {} | {} | {} | {:.4} | {:.1} |",
            first.distribution, first.kappa, first.dim, first.lr, inc
        );
        for p in 0..n {
            let got: Vec<f64> = group
                .iter()
                .filter_map(|s| s.reconverge_steps.get(p).copied().flatten())
                .map(|x| x as f64)
                .collect();
            let never = group.len() - got.len();
            let cell = match (got.is_empty(), never) {
                (true, _) => "never".to_string(),
                (false, 0) => format!("{:.1}", got.iter().sum::<f64>() / got.len() as f64),
                (false, k) => format!(
                    "{:.1} (never {k}/{})",
                    got.iter().sum::<f64>() / got.len() as f64,
                    group.len()
                ),
            };
            let _ = write!(out, " {cell} |");
        }
        let fin = group.iter().map(|s| s.final_error).sum::<f64>() / count;
        let _ = writeln!(out, " {fin:.2e} |");
    }
    out.push_str("\n## Every case\n\n| distribution | κ | d | seed | increase steps | re-convergence per phase | final ‖e‖ |\n|---|---|---|---|---|---|---|\n");
    for s in summaries {
        let rc: Vec<String> = s
            .reconverge_steps
            .iter()
            .map(|r| r.map_or("never".into(), |x| x.to_string()))
            .collect();
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} | {:.2e} |",
            s.distribution,
            s.kappa,
            s.dim,
            s.seed,
            s.increase_steps,
            rc.join(", "),
            s.final_error
        );
    }
    out
}

/// Every step of every divergence run.
pub fn divergence_csv(runs: &[DivergenceRun]) -> String {
    let mut out = String::from("kappa,beta,seed,t,error_norm,error_along_vd\n");
    for r in runs {
        for (t, (n, a)) in r.error_norm.iter().zip(&r.error_along_vd).enumerate() {
            let _ = writeln!(
                out,
                "{},{},{},{},{:.9e},{:.9e}",
                r.kappa, r.beta, r.seed, t, n, a
            );
        }
    }
    out
}
