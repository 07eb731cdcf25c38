//! `isorl study report`: the paper's tables and aggregate statistics from a study folder's
//! run folders alone (each run's `summary.json` and `metrics.csv`), so committed summaries
//! regenerate the tables anywhere.
//!
//! Per run: the AUC (mean over log points, docs/algorithms.md §8) of the training return
//! (`auc_return` of its summary) and of each diagnostic column. Per game and method: the seed
//! mean and sample std of the return AUC, and the improvement over the baseline,
//! (method − baseline) / |baseline| of the seed means, in per cent. Per method: % of games
//! improved, mean and median improvement, and the aggregates of [`super::stats`] over runs'
//! scores (a run's score: its return AUC normalised by [`StudySpec::normalize`]) with
//! stratified-bootstrap 95 % intervals, and P(method > baseline).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use serde::Serialize;

use super::folder::StudyFolder;
use super::spec::StudySpec;
use super::stats::{self, Aggregate, Bootstrap, Estimate};
use crate::train::metrics::{read_csv, Row};
use crate::train::runner::Summary;

/// The diagnostic columns whose AUC is reported, with their table headings.
pub const DIAGNOSTICS: [(&str, &str); 13] = [
    ("sigreg", "SIGReg"),
    ("feature_rank", "feature rank"),
    ("srank", "srank"),
    ("dormant_trunk_pct", "dormant trunk %"),
    ("dormant_encoder_pct", "dormant encoder %"),
    ("grad_norm_reg", "reg. grad norm"),
    ("grad_cosine_task_reg", "task-reg grad cosine"),
    ("policy_churn", "policy churn"),
    ("repr_churn", "repr. churn"),
    ("grad_cosine", "consecutive grad cosine"),
    ("hessian_condition", "Hessian condition"),
    ("hessian_lambda_max", "Hessian λ_max"),
    ("hessian_trace", "Hessian trace"),
];

/// One finished run as the report reads it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunRecord {
    pub method: String,
    pub env: String,
    pub seed: u64,
    pub auc_return: f64,
    pub final_eval_return: f64,
    /// The normalised `auc_return`.
    pub score: f64,
    /// AUC of each [`DIAGNOSTICS`] column the run logged.
    pub diagnostics: BTreeMap<String, f64>,
    #[serde(skip)]
    pub rows: Vec<Row>,
}

/// Mean, sample std and count of seeds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SeedStat {
    pub mean: f64,
    pub std: f64,
    pub seeds: usize,
}

impl SeedStat {
    fn of(v: &[f64]) -> Self {
        let n = v.len();
        let mean = v.iter().sum::<f64>() / n.max(1) as f64;
        let std = if n > 1 {
            (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        } else {
            0.0
        };
        Self {
            mean,
            std,
            seeds: n,
        }
    }
}

/// One method on one game.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GameCell {
    pub auc_return: SeedStat,
    /// The greedy return after training (`final_eval_return` of the summaries).
    pub final_eval_return: SeedStat,
    /// Against the baseline's seed mean, in per cent (0 for the baseline).
    pub improvement_pct: f64,
    /// Seed means of the diagnostics' AUCs.
    pub diagnostics: BTreeMap<String, f64>,
}

/// One method over the study.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MethodReport {
    pub runs: usize,
    pub games_improved_pct: f64,
    pub mean_improvement_pct: f64,
    pub median_improvement_pct: f64,
    pub iqm: Estimate,
    pub mean: Estimate,
    pub median: Estimate,
    pub optimality_gap: Estimate,
    pub probability_of_improvement: Estimate,
    /// rliable's performance profile: at each τ of `x` (shared by every method), the
    /// fraction of the method's runs scoring above τ, with its 95 % interval.
    pub performance_profile: Curve,
    /// The IQM of the runs' normalised training return at each log point of `x` (steps;
    /// those where every run logged a return), with its 95 % interval.
    pub iqm_curve: Curve,
}

/// A statistic along an axis: `values[i]` at `x[i]`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Curve {
    pub x: Vec<f64>,
    pub values: Vec<Estimate>,
}

/// Thresholds of the performance profiles: 41 from min(0, lowest score) to the highest.
fn profile_taus(runs: &[RunRecord]) -> Vec<f64> {
    let scores = || runs.iter().map(|r| r.score).filter(|v| v.is_finite());
    let lo = scores().fold(0.0f64, f64::min);
    let hi = scores().fold(lo, f64::max);
    (0..41).map(|i| lo + (hi - lo) * i as f64 / 40.0).collect()
}

/// Each game's runs of `rs` as normalised training-return curves over the log points where
/// every one of them logged a finite return: (the steps, `curves[game][run][point]`).
fn return_curves(
    spec: &StudySpec,
    envs: &[String],
    rs: &[&RunRecord],
) -> (Vec<f64>, Vec<Vec<Vec<f64>>>) {
    let points = rs.iter().map(|r| r.rows.len()).min().unwrap_or(0);
    let kept: Vec<usize> = (0..points)
        .filter(|&k| {
            rs.iter()
                .all(|r| r.rows[k].get("episodic_return").is_finite())
        })
        .collect();
    let steps = kept
        .iter()
        .map(|&k| rs.first().map_or(f64::NAN, |r| r.rows[k].get("step")))
        .collect();
    let curves = envs
        .iter()
        .map(|e| {
            rs.iter()
                .filter(|r| &r.env == e)
                .map(|r| {
                    kept.iter()
                        .map(|&k| spec.normalize(e, r.rows[k].get("episodic_return")))
                        .collect()
                })
                .collect::<Vec<Vec<f64>>>()
        })
        .filter(|g| !g.is_empty())
        .collect();
    (steps, curves)
}

/// The whole report (`report.json`, `--json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StudyReport {
    pub study: String,
    pub baseline: String,
    /// Finished runs read.
    pub runs: usize,
    /// Cells without a finished run (not yet run, failed or diverged).
    pub missing: usize,
    /// Whether scores are normalised on every game (raw AUCs otherwise).
    pub normalized: bool,
    pub methods: BTreeMap<String, MethodReport>,
    pub games: BTreeMap<String, BTreeMap<String, GameCell>>,
    /// Each `[[best_of]]` method's pick per game (the method whose runs it took).
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub best_of: BTreeMap<String, BTreeMap<String, String>>,
}

/// Each `[[best_of]]` method's pick per game: the listed method with the highest seed-mean
/// return AUC on that game (the first listed on a tie; games none of them ran are left out).
pub fn best_of_choices(
    spec: &StudySpec,
    runs: &[RunRecord],
) -> BTreeMap<String, BTreeMap<String, String>> {
    let mut out = BTreeMap::new();
    for b in &spec.best_of {
        let mut picks = BTreeMap::new();
        for env in spec.env_ids() {
            let mut best: Option<(&str, f64)> = None;
            for m in &b.of {
                let v: Vec<f64> = runs
                    .iter()
                    .filter(|r| &r.method == m && r.env == env)
                    .map(|r| r.auc_return)
                    .collect();
                if v.is_empty() {
                    continue;
                }
                let mean = v.iter().sum::<f64>() / v.len() as f64;
                if best.is_none_or(|(_, b)| mean > b) {
                    best = Some((m, mean));
                }
            }
            if let Some((m, _)) = best {
                picks.insert(env, m.to_string());
            }
        }
        out.insert(b.name.clone(), picks);
    }
    out
}

/// `runs` with each `[[best_of]]` method's runs added: its pick's runs on each game, renamed.
fn with_best_of(
    runs: &[RunRecord],
    choices: &BTreeMap<String, BTreeMap<String, String>>,
) -> Vec<RunRecord> {
    let mut all = runs.to_vec();
    for (name, picks) in choices {
        for (env, pick) in picks {
            all.extend(
                runs.iter()
                    .filter(|r| &r.method == pick && &r.env == env)
                    .map(|r| RunRecord {
                        method: name.clone(),
                        ..r.clone()
                    }),
            );
        }
    }
    all
}

/// Reads every finished run of `folder`.
pub fn read_runs(folder: &StudyFolder) -> Result<(Vec<RunRecord>, usize), String> {
    let spec = &folder.study.spec;
    let mut runs = Vec::new();
    let mut missing = 0;
    for cell in &folder.cells {
        let dir = folder.run_dir(cell);
        let Ok(bytes) = std::fs::read(dir.join("summary.json")) else {
            missing += 1;
            continue;
        };
        let value: serde_json::Value = serde_json::from_slice(&bytes)
            .map_err(|e| format!("{}: {e}", dir.join("summary.json").display()))?;
        if value["status"] != "finished" {
            // A diverged run has no return curve to score.
            missing += 1;
            continue;
        }
        let summary: Summary = serde_json::from_value(value)
            .map_err(|e| format!("{}: {e}", dir.join("summary.json").display()))?;
        let rows = read_csv(&dir.join("metrics.csv"))?;
        let mut diagnostics = BTreeMap::new();
        for (col, _) in DIAGNOSTICS {
            let v: Vec<f64> = rows
                .iter()
                .map(|r| r.get(col))
                .filter(|v| v.is_finite())
                .collect();
            if !v.is_empty() {
                diagnostics.insert(col.to_string(), v.iter().sum::<f64>() / v.len() as f64);
            }
        }
        runs.push(RunRecord {
            method: cell.method.clone(),
            env: cell.env.clone(),
            seed: cell.seed,
            auc_return: summary.auc_return,
            final_eval_return: summary.final_eval_return,
            score: spec.normalize(&cell.env, summary.auc_return),
            diagnostics,
            rows,
        });
    }
    Ok((runs, missing))
}

/// The report of `runs` of the study `spec` named `name`.
pub fn build(
    name: &str,
    spec: &StudySpec,
    runs: &[RunRecord],
    missing: usize,
    bootstrap: Bootstrap,
) -> StudyReport {
    let choices = best_of_choices(spec, runs);
    let with_best = with_best_of(runs, &choices);
    let finished = runs.len();
    let runs = &with_best[..];
    let methods = method_names(spec);
    let envs = spec.env_ids();
    let of = |m: &str, e: &str| -> Vec<&RunRecord> {
        runs.iter()
            .filter(|r| r.method == m && r.env == e)
            .collect()
    };
    let mut games: BTreeMap<String, BTreeMap<String, GameCell>> = BTreeMap::new();
    for env in &envs {
        let base = SeedStat::of(
            &of(&spec.baseline, env)
                .iter()
                .map(|r| r.auc_return)
                .collect::<Vec<_>>(),
        );
        for m in &methods {
            let rs = of(m, env);
            if rs.is_empty() {
                continue;
            }
            let auc = SeedStat::of(&rs.iter().map(|r| r.auc_return).collect::<Vec<_>>());
            let improvement_pct = if base.seeds == 0 {
                f64::NAN
            } else {
                100.0 * (auc.mean - base.mean) / base.mean.abs()
            };
            let mut diagnostics = BTreeMap::new();
            for (col, _) in DIAGNOSTICS {
                let v: Vec<f64> = rs
                    .iter()
                    .filter_map(|r| r.diagnostics.get(col).copied())
                    .collect();
                if !v.is_empty() {
                    diagnostics.insert(col.to_string(), v.iter().sum::<f64>() / v.len() as f64);
                }
            }
            let final_eval_return =
                SeedStat::of(&rs.iter().map(|r| r.final_eval_return).collect::<Vec<_>>());
            games.entry(env.clone()).or_default().insert(
                m.clone(),
                GameCell {
                    auc_return: auc,
                    final_eval_return,
                    improvement_pct,
                    diagnostics,
                },
            );
        }
    }
    // Scores per game, on the games every method and the baseline have runs of.
    let scores = |m: &str| -> Vec<Vec<f64>> {
        envs.iter()
            .map(|e| of(m, e).iter().map(|r| r.score).collect::<Vec<_>>())
            .collect()
    };
    let base_scores = scores(&spec.baseline);
    let taus = profile_taus(&runs[..finished]);
    let mut out = BTreeMap::new();
    for (k, m) in methods.iter().enumerate() {
        let s = scores(m);
        let shared: Vec<usize> = (0..envs.len())
            .filter(|&g| !s[g].is_empty() && !base_scores[g].is_empty())
            .collect();
        let runs_of: usize = s.iter().map(Vec::len).sum();
        if runs_of == 0 {
            continue;
        }
        let improvements: Vec<f64> = envs
            .iter()
            .filter_map(|e| games.get(e).and_then(|g| g.get(m)))
            .map(|c| c.improvement_pct)
            .filter(|v| v.is_finite())
            .collect();
        let improved = improvements.iter().filter(|&&v| v > 0.0).count();
        let present: Vec<Vec<f64>> = s.iter().filter(|g| !g.is_empty()).cloned().collect();
        let bs = Bootstrap {
            seed: bootstrap.seed.wrapping_add(k as u64),
            ..bootstrap
        };
        let profile = stats::performance_profile(&present, &taus, bs);
        let rs: Vec<&RunRecord> = runs.iter().filter(|r| &r.method == m).collect();
        let (steps, curves) = return_curves(spec, &envs, &rs);
        let iqm_curve = Curve {
            values: stats::iqm_curve(&curves, bs),
            x: steps,
        };
        let aggregates: BTreeMap<&str, Estimate> = stats::aggregates(&present, bs)
            .into_iter()
            .map(|(a, e)| (a.key(), e))
            .collect();
        let poi = if shared.is_empty() {
            Estimate {
                value: f64::NAN,
                ci_low: f64::NAN,
                ci_high: f64::NAN,
            }
        } else {
            let x: Vec<Vec<f64>> = shared.iter().map(|&g| s[g].clone()).collect();
            let y: Vec<Vec<f64>> = shared.iter().map(|&g| base_scores[g].clone()).collect();
            stats::probability_of_improvement_estimate(&x, &y, bs)
        };
        let pct = |n: usize, d: usize| {
            if d == 0 {
                f64::NAN
            } else {
                100.0 * n as f64 / d as f64
            }
        };
        out.insert(
            m.clone(),
            MethodReport {
                runs: runs_of,
                games_improved_pct: pct(improved, improvements.len()),
                mean_improvement_pct: if improvements.is_empty() {
                    f64::NAN
                } else {
                    improvements.iter().sum::<f64>() / improvements.len() as f64
                },
                median_improvement_pct: stats::median(&improvements),
                iqm: aggregates[Aggregate::Iqm.key()],
                mean: aggregates[Aggregate::Mean.key()],
                median: aggregates[Aggregate::Median.key()],
                optimality_gap: aggregates[Aggregate::OptimalityGap.key()],
                probability_of_improvement: poi,
                performance_profile: Curve {
                    x: taus.clone(),
                    values: profile,
                },
                iqm_curve,
            },
        );
    }
    StudyReport {
        study: name.to_string(),
        baseline: spec.baseline.clone(),
        runs: finished,
        missing,
        normalized: spec.normalized_everywhere(),
        methods: out,
        games,
        best_of: choices,
    }
}

/// The report's methods in order: the study's, then its `[[best_of]]` ones.
pub(crate) fn method_names(spec: &StudySpec) -> Vec<String> {
    let mut names: Vec<String> = spec.methods().into_iter().map(|m| m.name).collect();
    names.extend(spec.best_of.iter().map(|b| b.name.clone()));
    names
}

fn num(v: f64, digits: usize) -> String {
    if v.is_finite() {
        format!("{v:.digits$}")
    } else {
        "–".into()
    }
}

fn est(e: Estimate, digits: usize) -> String {
    if e.value.is_finite() {
        format!(
            "{} [{}, {}]",
            num(e.value, digits),
            num(e.ci_low, digits),
            num(e.ci_high, digits)
        )
    } else {
        "–".into()
    }
}

/// The methods in the spec's order that the report has.
fn ordered<'a>(spec: &StudySpec, r: &'a StudyReport) -> Vec<(String, &'a MethodReport)> {
    method_names(spec)
        .into_iter()
        .filter_map(|m| r.methods.get(&m).map(|x| (m, x)))
        .collect()
}

/// The Markdown report: methods against the baseline, aggregates, per-game AUCs, diagnostics.
pub fn markdown(spec: &StudySpec, r: &StudyReport) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Study `{}`\n", r.study);
    if !spec.description.is_empty() {
        let _ = writeln!(s, "{}\n", spec.description);
    }
    if !spec.source.is_empty() {
        let _ = writeln!(s, "Mirrors: {}\n", spec.source);
    }
    let _ = writeln!(
        s,
        "{} finished runs ({} cells missing). Baseline: `{}`. Scores: {} return AUC (mean over \
         log points) per run; intervals are stratified-bootstrap 95 % CIs over runs.\n",
        r.runs,
        r.missing,
        r.baseline,
        if r.normalized { "normalised" } else { "raw" }
    );
    let _ = writeln!(s, "## Against the baseline\n");
    let _ = writeln!(
        s,
        "| Method | Runs | Games improved % | Mean improvement % | Median improvement % | P(method > baseline) |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    for (name, m) in ordered(spec, r) {
        let _ = writeln!(
            s,
            "| {name} | {} | {} | {} | {} | {} |",
            m.runs,
            num(m.games_improved_pct, 0),
            num(m.mean_improvement_pct, 1),
            num(m.median_improvement_pct, 1),
            est(m.probability_of_improvement, 2)
        );
    }
    let _ = writeln!(s, "\n## Aggregate scores\n");
    if !r.normalized {
        let _ = writeln!(
            s,
            "Scores are raw return AUCs (no normalisation for these games): the optimality gap \
             (against a score of 1) is shown as rliable computes it but means little here.\n"
        );
    }
    let _ = writeln!(s, "| Method | IQM | Mean | Median | Optimality gap |");
    let _ = writeln!(s, "|---|---|---|---|---|");
    for (name, m) in ordered(spec, r) {
        let _ = writeln!(
            s,
            "| {name} | {} | {} | {} | {} |",
            est(m.iqm, 3),
            est(m.mean, 3),
            est(m.median, 3),
            est(m.optimality_gap, 3)
        );
    }
    let methods: Vec<String> = ordered(spec, r).into_iter().map(|(n, _)| n).collect();
    per_game_table(
        &mut s,
        "Return AUC per game (seed mean ± std, improvement %)",
        r,
        &methods,
        |c| {
            format!(
                "{} ± {} ({:+.0} %)",
                num(c.auc_return.mean, 1),
                num(c.auc_return.std, 1),
                c.improvement_pct
            )
        },
    );
    per_game_table(
        &mut s,
        "Final greedy return per game (seed mean ± std)",
        r,
        &methods,
        |c| {
            format!(
                "{} ± {}",
                num(c.final_eval_return.mean, 1),
                num(c.final_eval_return.std, 1)
            )
        },
    );
    for (name, picks) in &r.best_of {
        let of = spec
            .best_of
            .iter()
            .find(|b| &b.name == name)
            .map(|b| b.of.join(", "))
            .unwrap_or_default();
        let _ = writeln!(
            s,
            "\n## `{name}`: the pick per game\n\nOn each game, the runs of whichever of {of} has \
             the higher seed-mean return AUC there.\n\n| Game | Pick |\n|---|---|"
        );
        for (env, pick) in picks {
            let _ = writeln!(s, "| {env} | {pick} |");
        }
    }
    let _ = writeln!(s, "\n## Diagnostics (AUC, mean over games and seeds)\n");
    let _ = writeln!(
        s,
        "| Method | {} |",
        DIAGNOSTICS
            .iter()
            .map(|(_, h)| *h)
            .collect::<Vec<_>>()
            .join(" | ")
    );
    let _ = writeln!(s, "|---|{}", "---|".repeat(DIAGNOSTICS.len()));
    for m in &methods {
        let row: Vec<String> = DIAGNOSTICS
            .iter()
            .map(|(col, _)| {
                let v: Vec<f64> = r
                    .games
                    .values()
                    .filter_map(|g| g.get(m).and_then(|c| c.diagnostics.get(*col).copied()))
                    .collect();
                if v.is_empty() {
                    "–".into()
                } else {
                    num(v.iter().sum::<f64>() / v.len() as f64, 3)
                }
            })
            .collect();
        let _ = writeln!(s, "| {m} | {} |", row.join(" | "));
    }
    s
}

/// A Markdown table, a row per game and a column per method, each cell `cell(game, method)`.
fn per_game_table(
    s: &mut String,
    title: &str,
    r: &StudyReport,
    methods: &[String],
    cell: impl Fn(&GameCell) -> String,
) {
    let _ = writeln!(s, "\n## {title}\n");
    let _ = writeln!(s, "| Game | {} |", methods.join(" | "));
    let _ = writeln!(s, "|---|{}", "---|".repeat(methods.len()));
    for (env, cells) in &r.games {
        let row: Vec<String> = methods
            .iter()
            .map(|m| cells.get(m).map(&cell).unwrap_or_else(|| "–".into()))
            .collect();
        let _ = writeln!(s, "| {env} | {} |", row.join(" | "));
    }
}

/// The methods table in LaTeX (booktabs), as the paper lays it out.
pub fn latex(spec: &StudySpec, r: &StudyReport) -> String {
    let esc = |t: &str| {
        t.replace('_', "\\_")
            .replace('%', "\\%")
            .replace('&', "\\&")
    };
    let mut s = String::new();
    let _ = writeln!(s, "% isorl study report {}", esc(&r.study));
    let _ = writeln!(s, "\\begin{{tabular}}{{lrrrrr}}\n\\toprule");
    let _ = writeln!(
        s,
        "Method & Games improved (\\%) & Mean impr. (\\%) & Median impr. (\\%) & IQM & P(improvement) \\\\\n\\midrule"
    );
    for (name, m) in ordered(spec, r) {
        let _ = writeln!(
            s,
            "{} & {} & {} & {} & {} & {} \\\\",
            esc(&name),
            num(m.games_improved_pct, 0),
            num(m.mean_improvement_pct, 1),
            num(m.median_improvement_pct, 1),
            est(m.iqm, 3),
            est(m.probability_of_improvement, 2)
        );
    }
    let _ = writeln!(s, "\\bottomrule\n\\end{{tabular}}");
    s
}

/// Writes `report.md`, `report.tex`, `report.json` and the figures into `out`.
pub fn write_all(
    folder: &StudyFolder,
    report: &StudyReport,
    runs: &[RunRecord],
    out: &Path,
    figures: bool,
) -> Result<(), String> {
    crate::output::ensure_dir(out)?;
    let spec = &folder.study.spec;
    let write = |name: &str, bytes: &[u8]| {
        let p = out.join(name);
        crate::output::write_atomic(&p, bytes)
            .map_err(|e| format!("cannot write {}: {e}", p.display()))
    };
    write("report.md", markdown(spec, report).as_bytes())?;
    write("report.tex", latex(spec, report).as_bytes())?;
    let json = serde_json::to_string_pretty(report).map_err(|e| e.to_string())?;
    write("report.json", json.as_bytes())?;
    if figures && !runs.is_empty() {
        super::figures::game_curves(&out.join("curves.png"), spec, runs)?;
        super::figures::diagnostic_curves(&out.join("diagnostics.png"), spec, runs)?;
        super::figures::aggregate_curves(&out.join("aggregates.png"), spec, report)?;
    }
    write(
        "report.html",
        crate::html::study_report(folder, report, out).as_bytes(),
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(method: &str, env: &str, seed: u64, auc: f64) -> RunRecord {
        RunRecord {
            method: method.into(),
            env: env.into(),
            seed,
            auc_return: auc,
            final_eval_return: auc,
            score: auc,
            diagnostics: BTreeMap::new(),
            rows: Vec::new(),
        }
    }

    #[test]
    fn improvements_and_games_improved_match_hand_computed_values() {
        let spec = StudySpec::parse(
            r#"
            preset = "pqn-cartpole"
            envs = ["A", "B", "C"]
            seeds = [1, 2]
            baseline = "reg_coef=0"
            [axes]
            reg_coef = [0.0, 1.0]
            "#,
            "test",
        )
        .unwrap();
        let runs = vec![
            // Baseline seed means: A 10, B −4, C 2.
            record("reg_coef=0", "A", 1, 8.0),
            record("reg_coef=0", "A", 2, 12.0),
            record("reg_coef=0", "B", 1, -4.0),
            record("reg_coef=0", "B", 2, -4.0),
            record("reg_coef=0", "C", 1, 2.0),
            record("reg_coef=0", "C", 2, 2.0),
            // Method: A 15 (+50 %), B −2 (+50 % of |−4|), C 1 (−50 %).
            record("reg_coef=1", "A", 1, 14.0),
            record("reg_coef=1", "A", 2, 16.0),
            record("reg_coef=1", "B", 1, -1.0),
            record("reg_coef=1", "B", 2, -3.0),
            record("reg_coef=1", "C", 1, 1.0),
            record("reg_coef=1", "C", 2, 1.0),
        ];
        let r = build("t", &spec, &runs, 0, Bootstrap::default());
        let m = &r.methods["reg_coef=1"];
        assert!((m.games_improved_pct - 200.0 / 3.0).abs() < 1e-9);
        assert!((m.mean_improvement_pct - 50.0 / 3.0).abs() < 1e-9);
        assert!((m.median_improvement_pct - 50.0).abs() < 1e-9);
        assert_eq!(r.games["B"]["reg_coef=1"].improvement_pct, 50.0);
        let a = r.games["A"]["reg_coef=1"].auc_return;
        assert_eq!((a.mean, a.seeds), (15.0, 2));
        assert!((a.std - 2f64.sqrt()).abs() < 1e-12);
        let base = &r.methods["reg_coef=0"];
        assert_eq!(base.games_improved_pct, 0.0);
        assert_eq!(base.probability_of_improvement.value, 0.5);
        // P(method > baseline) per game: A 1 (14, 16 beat 8, 12), B 1 (−1, −3 beat −4),
        // C 0 (1 loses to 2); the mean over games is 2/3.
        assert!((m.probability_of_improvement.value - 2.0 / 3.0).abs() < 1e-12);
    }

    /// A `[[best_of]]` method takes, game by game, the runs of the listed method with the
    /// higher seed-mean AUC, and is reported against the baseline like any other.
    #[test]
    fn a_best_of_method_picks_per_game_and_is_scored_on_the_picked_runs() {
        let spec = StudySpec::parse(
            r#"
            preset = "pqn-cartpole"
            envs = ["A", "B"]
            seeds = [1, 2]
            baseline = "reg_coef=0"
            [axes]
            reg_coef = [0.0, 0.2, 1.0]
            [[best_of]]
            name = "best"
            of = ["reg_coef=0.2", "reg_coef=1"]
            "#,
            "test",
        )
        .unwrap();
        let runs = vec![
            record("reg_coef=0", "A", 1, 10.0),
            record("reg_coef=0", "A", 2, 10.0),
            record("reg_coef=0", "B", 1, 10.0),
            record("reg_coef=0", "B", 2, 10.0),
            // A: 0.2 wins (12 vs 11); B: 1 wins (20 vs 5).
            record("reg_coef=0.2", "A", 1, 12.0),
            record("reg_coef=0.2", "A", 2, 12.0),
            record("reg_coef=0.2", "B", 1, 5.0),
            record("reg_coef=0.2", "B", 2, 5.0),
            record("reg_coef=1", "A", 1, 10.0),
            record("reg_coef=1", "A", 2, 12.0),
            record("reg_coef=1", "B", 1, 20.0),
            record("reg_coef=1", "B", 2, 20.0),
        ];
        let r = build("t", &spec, &runs, 0, Bootstrap::default());
        assert_eq!(r.best_of["best"]["A"], "reg_coef=0.2");
        assert_eq!(r.best_of["best"]["B"], "reg_coef=1");
        assert_eq!(r.runs, 12, "the picked runs are not counted twice");
        let b = &r.methods["best"];
        assert_eq!(b.runs, 4);
        // +20 % on A, +100 % on B.
        assert_eq!(b.games_improved_pct, 100.0);
        assert!((b.mean_improvement_pct - 60.0).abs() < 1e-9);
        assert_eq!(r.games["B"]["best"].auc_return.mean, 20.0);
        assert!(markdown(&spec, &r).contains("| B | reg_coef=1 |"));
        // A name that is taken, or a method that is not the study's, is refused.
        for bad in [
            "name = \"reg_coef=1\"\nof = [\"reg_coef=0.2\", \"reg_coef=1\"]",
            "name = \"b\"\nof = [\"reg_coef=0.2\", \"reg_coef=5\"]",
            "name = \"b\"\nof = [\"reg_coef=0.2\"]",
        ] {
            let text = format!(
                "preset = \"pqn-cartpole\"\nenvs = [\"A\"]\nseeds = [1]\nbaseline = \"reg_coef=0\"\n\
                 [axes]\nreg_coef = [0.0, 0.2, 1.0]\n[[best_of]]\n{bad}\n"
            );
            let err = StudySpec::parse(&text, "test").unwrap_err();
            assert!(err.contains("best_of"), "{err}");
        }
    }

    /// `aggregates.png` draws exactly the profiles and IQM curves that `report.json` holds
    /// (the same bootstrap draws), every method in the study's order.
    #[test]
    fn the_aggregate_figure_draws_the_numbers_of_report_json() {
        use super::super::figures::aggregate_series;
        use super::super::spec::LoadedStudy;
        let spec = StudySpec::parse(
            r#"
            preset = "pqn-cartpole"
            envs = ["A", "B"]
            seeds = [1, 2, 3]
            baseline = "reg_coef=0"
            [axes]
            reg_coef = [0.0, 1.0]
            "#,
            "test",
        )
        .unwrap();
        let mut runs = Vec::new();
        for (m, lift) in [("reg_coef=0", 0.0), ("reg_coef=1", 2.0)] {
            for (e, scale) in [("A", 1.0), ("B", 3.0)] {
                for seed in 1..=3u64 {
                    let mut r = record(m, e, seed, scale * (seed as f64 + lift));
                    r.rows = (0..5)
                        .map(|k| {
                            let mut row = Row::empty();
                            row.set("step", 100.0 * (k + 1) as f64);
                            let ret = if k == 0 && seed == 1 {
                                f64::NAN // no episode finished yet: the point is left out
                            } else {
                                scale * (k as f64 + seed as f64 + lift)
                            };
                            row.set("episodic_return", ret);
                            row
                        })
                        .collect();
                    runs.push(r);
                }
            }
        }
        let r = build("t", &spec, &runs, 0, Bootstrap::default());
        let tmp = tempfile::tempdir().unwrap();
        let folder = StudyFolder {
            dir: tmp.path().to_path_buf(),
            study: LoadedStudy {
                name: "t".into(),
                spec: spec.clone(),
                base_dir: ".".into(),
            },
            cells: spec.cells(),
        };
        let out = tmp.path().join("report");
        write_all(&folder, &r, &runs, &out, true).unwrap();
        assert!(std::fs::metadata(out.join("aggregates.png")).unwrap().len() > 1000);
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
        let panels = aggregate_series(&spec, &r);
        assert_eq!(panels.len(), 2);
        for ((_, series), key) in panels.iter().zip(["performance_profile", "iqm_curve"]) {
            let names: Vec<&str> = series.iter().map(|(m, _)| m.as_str()).collect();
            assert_eq!(names, ["reg_coef=0", "reg_coef=1"]);
            for (m, band) in series {
                let c = &json["methods"][m][key];
                assert_eq!(band.len(), c["x"].as_array().unwrap().len(), "{m} {key}");
                for (i, &(x, v, lo, hi)) in band.iter().enumerate() {
                    let e = &c["values"][i];
                    assert_eq!(x, c["x"][i].as_f64().unwrap());
                    assert_eq!(
                        (v, lo, hi),
                        (
                            e["value"].as_f64().unwrap(),
                            e["ci_low"].as_f64().unwrap(),
                            e["ci_high"].as_f64().unwrap()
                        ),
                        "{m} {key} at {x}"
                    );
                }
            }
        }
        // The first log point, where one run had no return yet, is left out of the curve.
        assert_eq!(
            r.methods["reg_coef=1"].iqm_curve.x,
            [200.0, 300.0, 400.0, 500.0]
        );
        // The profile's thresholds span the scores: 41 from 0 to the highest AUC (3 · 5).
        let taus = &r.methods["reg_coef=0"].performance_profile.x;
        assert_eq!((taus.len(), taus[0], taus[40]), (41, 0.0, 15.0));
        assert_eq!(
            r.methods["reg_coef=1"].performance_profile.values[0].value,
            1.0
        );
    }
}
