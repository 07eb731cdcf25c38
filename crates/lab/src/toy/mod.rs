//! The toy linear-tracking study of the paper's appendix (docs/algorithms.md §7).
//!
//! A linear model `w` is trained by SGD on noise-free targets `y = w*ᵀφ` while `w*` jumps
//! `w*_1 → w*_2 → w*_3` (at t = 500 and 1000 by default). Features are i.i.d. Gaussian or
//! Laplace with a diagonal covariance of condition number κ and trace d. The error
//! `e_t = w_t − w*` obeys `e_{t+1} = (I − η Ĉ_t) e_t` with `Ĉ_t` the batch second moment, so
//! the norm can only grow on a step where `η λ_max(Ĉ_t) > 2`: heavy tails (Laplace) and a
//! stretched spectrum (large κ at fixed trace) make such steps likelier, and a small
//! eigenvalue slows re-convergence along its direction. [`tracking`] measures both.
//!
//! [`divergence`] is the divergent-direction study: the error starts at `−β v_d` (`v_d` the
//! smallest-eigenvalue direction) and the target keeps moving along `v_d` by `drift · β` per
//! step, so SGD must chase it along its slowest direction. With SGD contracting that
//! component by `η λ_d` per step the error settles near `drift · β / (η λ_d)`: bounded and
//! below its start when κ = 1, and growing through the whole run as κ stretches λ_d down.
//! (The paper states the setting — `e_t` kept aligned with `−β v_d` — but not the update rule;
//! this is the rule that makes the statement a controlled experiment.)

pub mod plots;
pub mod report;

use std::fmt;
use std::str::FromStr;

use rand::rngs::ChaCha12Rng;
use rand::RngExt;
use rand_distr::{Distribution as _, StandardNormal};
use serde::Serialize;

use isorl_geometry::rng::{mix64, stream};

/// Feature distribution of the toy study.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum FeatureDistribution {
    /// Independent normal coordinates.
    Gaussian,
    /// Independent Laplace coordinates (heavier tails, same variance).
    Laplace,
}

impl FeatureDistribution {
    /// Both, in report order.
    pub const ALL: [FeatureDistribution; 2] =
        [FeatureDistribution::Gaussian, FeatureDistribution::Laplace];

    /// Its name in files and JSON.
    pub fn name(self) -> &'static str {
        match self {
            FeatureDistribution::Gaussian => "gaussian",
            FeatureDistribution::Laplace => "laplace",
        }
    }

    /// One unit-variance draw.
    fn sample(self, rng: &mut ChaCha12Rng) -> f64 {
        match self {
            FeatureDistribution::Gaussian => StandardNormal.sample(rng),
            FeatureDistribution::Laplace => {
                // Inverse CDF with scale 1/√2 (variance 2b² = 1).
                let u: f64 = rng.random::<f64>() - 0.5;
                let b = std::f64::consts::FRAC_1_SQRT_2;
                -b * u.signum() * (1.0 - 2.0 * u.abs()).max(f64::MIN_POSITIVE).ln()
            }
        }
    }
}

impl fmt::Display for FeatureDistribution {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for FeatureDistribution {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|d| d.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| format!("unknown distribution '{s}'; expected gaussian or laplace"))
    }
}

/// Eigenvalues of the feature covariance: geometric from λ to κλ, scaled to trace d.
/// For d = 2 these are docs/algorithms.md §7's `2/(1+κ), 2κ/(1+κ)`. Ascending, so index 0 is
/// `v_d`'s.
pub fn covariance_eigenvalues(dim: usize, kappa: f64) -> Vec<f64> {
    let raw: Vec<f64> = (0..dim)
        .map(|i| {
            if dim == 1 {
                1.0
            } else {
                kappa.powf(i as f64 / (dim - 1) as f64)
            }
        })
        .collect();
    let sum: f64 = raw.iter().sum();
    raw.iter().map(|x| x * dim as f64 / sum).collect()
}

/// The step size both studies share: positive and finite.
fn check_lr(lr: f64) -> Result<(), String> {
    if lr.is_finite() && lr > 0.0 {
        Ok(())
    } else {
        Err("--lr must be a positive number".into())
    }
}

/// Upper bounds both studies share: a d × d covariance per case, a CSV row per step.
fn check_sizes(dim: usize, steps: usize, batch: Option<usize>) -> Result<(), String> {
    const MAX_DIM: usize = 4_096;
    const MAX_STEPS: usize = 1_000_000;
    const MAX_BATCH: usize = 1_000_000;
    if dim > MAX_DIM {
        return Err(format!(
            "dimension {dim} is above the limit of {MAX_DIM} (each case holds d × d matrices)"
        ));
    }
    if steps > MAX_STEPS {
        return Err(format!("--steps {steps} is above the limit of {MAX_STEPS}"));
    }
    if batch.is_some_and(|b| b > MAX_BATCH) {
        return Err(format!("--batch is above the limit of {MAX_BATCH}"));
    }
    Ok(())
}

/// Condition numbers both studies share: finite and at least 1.
fn check_kappas(kappas: &[f64]) -> Result<(), String> {
    if kappas.iter().all(|k| k.is_finite() && *k >= 1.0) {
        Ok(())
    } else {
        Err("every --kappas value must be a finite number ≥ 1".into())
    }
}

/// Settings of the tracking study. Defaults are what `isorl toy tracking` uses.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrackingConfig {
    /// Distributions to compare.
    pub distributions: Vec<FeatureDistribution>,
    /// Condition numbers κ of the feature covariance.
    pub kappas: Vec<f64>,
    /// Dimensions d.
    pub dims: Vec<usize>,
    /// Seeds: each gives its own targets (shared by all distributions and κ of one d).
    pub seeds: Vec<u64>,
    /// SGD step size η on the loss `½ mean (wᵀφ − y)²` (the mean eigenvalue is 1); `None`
    /// calibrates it per d (see [`calibrated_lr`]).
    pub lr: Option<f64>,
    /// With a calibrated step: the fraction of steps on which the isotropic Gaussian's update
    /// may grow the error (`η λ_max(Ĉ) > 2`).
    pub increase_rate: f64,
    /// Samples per step; `None` means d (one per dimension).
    pub batch: Option<usize>,
    /// Total SGD steps.
    pub steps: usize,
    /// Steps at which the target switches to the next one.
    pub switches: Vec<usize>,
    /// `‖e_t‖` at or below this counts as re-converged.
    pub tolerance: f64,
}

impl Default for TrackingConfig {
    /// One sample per step and η calibrated per d so that the isotropic Gaussian's update can
    /// grow the error on 2 % of the steps: a step is then as close to the edge of stability
    /// at every d, and how much more often heavy tails (Laplace) and a stretched spectrum
    /// (κ) cross it is the same question at d = 2 and d = 32. With one sample the edge is
    /// crossed exactly when `η ‖φ‖² > 2`, whose tail the central limit theorem keeps apart
    /// for the two distributions at every d; with d samples per step (the earlier default)
    /// `λ_max(Ĉ)` concentrates and the tails average away as d grows. One-sample SGD needs
    /// about (d + 2) ln(1/tol²) / 2 steps to re-converge (≈ 350 for the isotropic Gaussian at
    /// d = 32, tolerance 1e-2), hence 500-step phases.
    fn default() -> Self {
        Self {
            distributions: FeatureDistribution::ALL.to_vec(),
            kappas: vec![1.0, 10.0, 100.0],
            dims: vec![2, 8, 32],
            seeds: vec![0, 1, 2],
            lr: None,
            increase_rate: 0.02,
            batch: Some(1),
            steps: 1500,
            switches: vec![500, 1000],
            tolerance: 0.01,
        }
    }
}

/// Draws of `λ_max(Ĉ)` the calibration takes its quantile from.
const CALIBRATION_DRAWS: usize = 4_000;
/// Upper bound on one calibration's work (multiply-adds), so a huge d × batch asks for `--lr`.
const CALIBRATION_WORK: f64 = 2e10;

/// The step size at which the isotropic Gaussian's SGD update on `batch` samples of dimension
/// `dim` can grow the error on a fraction `rate` of the steps: `2 / q`, with `q` the
/// `(1 − rate)` quantile of `λ_max(Ĉ)` (Ĉ the batch's second moment of unit-variance normal
/// features) over [`CALIBRATION_DRAWS`] seeded draws. With one sample `λ_max(Ĉ) = ‖φ‖²` and
/// the rate is exact; with more, `η λ_max(Ĉ) > 2` is necessary for growth, not sufficient.
pub fn calibrated_lr(dim: usize, batch: usize, rate: f64) -> Result<f64, String> {
    let work =
        CALIBRATION_DRAWS as f64 * (dim * batch) as f64 * if batch == 1 { 1.0 } else { 60.0 };
    if work > CALIBRATION_WORK {
        return Err(format!(
            "calibrating the step for d = {dim} and batch {batch} is too costly; give --lr"
        ));
    }
    let mut rng = stream(dim as u64, batch as u64, CALIBRATION);
    let mut lambdas: Vec<f64> = (0..CALIBRATION_DRAWS)
        .map(|_| {
            let phi: Vec<f64> = (0..batch * dim)
                .map(|_| StandardNormal.sample(&mut rng))
                .collect();
            if batch == 1 {
                return phi.iter().map(|x| x * x).sum();
            }
            // Power iteration on Ĉ.
            let mut v = unit_vector(dim, &mut rng);
            let mut lambda = 0.0;
            for _ in 0..60 {
                let next = second_moment_times(&phi, &v);
                lambda = norm(&next);
                if lambda <= 0.0 {
                    break;
                }
                v = next.iter().map(|x| x / lambda).collect();
            }
            lambda
        })
        .collect();
    lambdas.sort_by(f64::total_cmp);
    let index = (((1.0 - rate) * CALIBRATION_DRAWS as f64) as usize).min(CALIBRATION_DRAWS - 1);
    Ok(2.0 / lambdas[index])
}

impl TrackingConfig {
    /// Checks the settings; the message names the offending flag.
    pub fn check(&self) -> Result<(), String> {
        if let Some(lr) = self.lr {
            check_lr(lr)?;
        }
        if !(self.increase_rate > 0.0 && self.increase_rate < 1.0) {
            return Err("--increase-rate must lie strictly between 0 and 1".into());
        }
        if self.batch == Some(0) {
            return Err("--batch must be at least 1".into());
        }
        check_kappas(&self.kappas)?;
        if self.dims.contains(&0) {
            return Err("every --dims value must be at least 1".into());
        }
        check_sizes(
            self.dims.iter().copied().max().unwrap_or(1),
            self.steps,
            self.batch,
        )?;
        if self.steps == 0 {
            return Err("--steps must be at least 1".into());
        }
        let mut last = 0;
        for &s in &self.switches {
            if s <= last || s >= self.steps {
                return Err(format!(
                    "--switches must increase and lie strictly between 0 and --steps ({}); got {s}",
                    self.steps
                ));
            }
            last = s;
        }
        if self.distributions.is_empty()
            || self.kappas.is_empty()
            || self.dims.is_empty()
            || self.seeds.is_empty()
        {
            return Err(
                "every grid (--distributions, --kappas, --dims, --seeds) needs at least one value"
                    .into(),
            );
        }
        Ok(())
    }

    /// The step size used at dimension `dim`: `lr`, or calibrated.
    pub fn lr_at(&self, dim: usize) -> Result<f64, String> {
        match self.lr {
            Some(lr) => Ok(lr),
            None => calibrated_lr(dim, self.batch.unwrap_or(dim), self.increase_rate),
        }
    }

    /// Start of each phase (0, then each switch).
    pub fn phase_starts(&self) -> Vec<usize> {
        std::iter::once(0)
            .chain(self.switches.iter().copied())
            .collect()
    }
}

/// One step of one case.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrackingStep {
    /// Step index.
    pub t: usize,
    /// Phase (0-based) the step trains on.
    pub phase: usize,
    /// Error before the update, `e_t = w_t − w*` (against the current target).
    pub error: Vec<f64>,
    /// Error right after the update, against the same target.
    pub error_after: Vec<f64>,
}

impl TrackingStep {
    /// `‖e_t‖`.
    pub fn norm(&self) -> f64 {
        norm(&self.error)
    }

    /// Whether this SGD update made the error grow (switch jumps are not updates).
    pub fn increased(&self) -> bool {
        norm(&self.error_after) > norm(&self.error)
    }
}

/// One (distribution, κ, d, seed) case, every step kept.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackingCase {
    /// Feature distribution.
    pub distribution: FeatureDistribution,
    /// Condition number.
    pub kappa: f64,
    /// Dimension.
    pub dim: usize,
    /// Seed.
    pub seed: u64,
    /// The SGD step size η.
    pub lr: f64,
    /// The targets, one per phase.
    pub targets: Vec<Vec<f64>>,
    /// Every step.
    pub steps: Vec<TrackingStep>,
}

/// The per-case summary; the JSON keys are the `--json` interface.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CaseSummary {
    /// "gaussian" or "laplace".
    pub distribution: FeatureDistribution,
    /// κ.
    pub kappa: f64,
    /// d.
    pub dim: usize,
    /// Seed.
    pub seed: u64,
    /// The SGD step size η of the case.
    pub lr: f64,
    /// SGD updates that made `‖e‖` grow.
    pub increase_steps: usize,
    /// Per phase, steps from its start until `‖e_t‖ ≤ tolerance`; `None` (null) if never.
    pub reconverge_steps: Vec<Option<usize>>,
    /// `‖e‖` after the last update.
    pub final_error: f64,
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// Purpose tags for the toy study's streams.
const TARGETS: u64 = 0x7461_7267;
const FEATURES: u64 = 0x6665_6174;
const CALIBRATION: u64 = 0x6361_6c69;

fn unit_vector(dim: usize, rng: &mut ChaCha12Rng) -> Vec<f64> {
    loop {
        let v: Vec<f64> = (0..dim).map(|_| StandardNormal.sample(rng)).collect();
        let n = norm(&v);
        if n > 1e-12 {
            return v.iter().map(|x| x / n).collect();
        }
    }
}

/// `w ← w − η Ĉ e` for a fresh batch: returns the new weights.
fn sgd_step(
    w: &[f64],
    e: &[f64],
    scales: &[f64],
    dist: FeatureDistribution,
    batch: usize,
    lr: f64,
    rng: &mut ChaCha12Rng,
) -> Vec<f64> {
    let dim = scales.len();
    let phi: Vec<f64> = (0..batch * dim)
        .map(|i| scales[i % dim] * dist.sample(rng))
        .collect();
    let grad = second_moment_times(&phi, e);
    w.iter().zip(&grad).map(|(w, g)| w - lr * g).collect()
}

/// `Ĉ v = Φᵀ(Φ v) / b` for the batch `phi` (`b` rows of `v.len()` features): the gradient of
/// `½ mean (φᵀe)²` at `v = e`, and the power iteration's step.
fn second_moment_times(phi: &[f64], v: &[f64]) -> Vec<f64> {
    let dim = v.len();
    let batch = phi.len() / dim;
    let mut out = vec![0.0; dim];
    for row in phi.chunks_exact(dim) {
        let projection: f64 = row.iter().zip(v).map(|(a, b)| a * b).sum();
        for (o, a) in out.iter_mut().zip(row) {
            *o += a * projection / batch as f64;
        }
    }
    out
}

/// Runs one case of the tracking study.
pub fn track(
    cfg: &TrackingConfig,
    distribution: FeatureDistribution,
    kappa: f64,
    dim: usize,
    seed: u64,
    lr: f64,
) -> TrackingCase {
    // Targets depend on (seed, d) only, so distributions and κ are compared on the same task.
    let mut target_rng = stream(seed, dim as u64, TARGETS);
    let targets: Vec<Vec<f64>> = (0..=cfg.switches.len())
        .map(|_| unit_vector(dim, &mut target_rng))
        .collect();
    let case_key = mix64(dim as u64) ^ mix64(kappa.to_bits()) ^ mix64(distribution as u64 + 17);
    let mut rng = stream(seed, case_key, FEATURES);
    let scales: Vec<f64> = covariance_eigenvalues(dim, kappa)
        .iter()
        .map(|l| l.sqrt())
        .collect();
    let batch = cfg.batch.unwrap_or(dim);
    let mut w = vec![0.0; dim];
    let mut steps = Vec::with_capacity(cfg.steps);
    for t in 0..cfg.steps {
        let phase = cfg.switches.iter().filter(|&&s| s <= t).count();
        let target = &targets[phase];
        let error: Vec<f64> = w.iter().zip(target).map(|(w, s)| w - s).collect();
        w = sgd_step(&w, &error, &scales, distribution, batch, lr, &mut rng);
        let error_after = w.iter().zip(target).map(|(w, s)| w - s).collect();
        steps.push(TrackingStep {
            t,
            phase,
            error,
            error_after,
        });
    }
    TrackingCase {
        distribution,
        kappa,
        dim,
        seed,
        lr,
        targets,
        steps,
    }
}

impl TrackingCase {
    /// Counts, re-convergence times and the final error.
    pub fn summary(&self, cfg: &TrackingConfig) -> CaseSummary {
        let starts = cfg.phase_starts();
        let reconverge_steps = starts
            .iter()
            .enumerate()
            .map(|(p, &start)| {
                let end = starts.get(p + 1).copied().unwrap_or(cfg.steps);
                // The error after the phase's last update counts too (its step `end`).
                (start..=end)
                    .find(|&t| {
                        let n = if t < end {
                            self.steps[t].norm()
                        } else {
                            norm(&self.steps[end - 1].error_after)
                        };
                        n <= cfg.tolerance
                    })
                    .map(|t| t - start)
            })
            .collect();
        CaseSummary {
            distribution: self.distribution,
            kappa: self.kappa,
            dim: self.dim,
            seed: self.seed,
            lr: self.lr,
            increase_steps: self.steps.iter().filter(|s| s.increased()).count(),
            reconverge_steps,
            final_error: self
                .steps
                .last()
                .map(|s| norm(&s.error_after))
                .unwrap_or(0.0),
        }
    }
}

/// Every case of the grid, in (distribution, κ, d, seed) order.
pub fn tracking(cfg: &TrackingConfig) -> Result<Vec<TrackingCase>, String> {
    let lrs = cfg
        .dims
        .iter()
        .map(|&d| cfg.lr_at(d))
        .collect::<Result<Vec<f64>, String>>()?;
    let mut cases = Vec::new();
    for &dist in &cfg.distributions {
        for &kappa in &cfg.kappas {
            for (&dim, &lr) in cfg.dims.iter().zip(&lrs) {
                for &seed in &cfg.seeds {
                    cases.push(track(cfg, dist, kappa, dim, seed, lr));
                }
            }
        }
    }
    Ok(cases)
}

/// Settings of the divergent-direction study.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DivergenceConfig {
    /// Condition numbers κ.
    pub kappas: Vec<f64>,
    /// Error magnitudes β (the start is `−β v_d`).
    pub betas: Vec<f64>,
    /// Fraction of β the target moves along `v_d` per step.
    pub drift: f64,
    /// Dimension d.
    pub dim: usize,
    /// Seeds (curves are averaged over them).
    pub seeds: Vec<u64>,
    /// SGD step size η.
    pub lr: f64,
    /// Samples per step; `None` means d.
    pub batch: Option<usize>,
    /// Steps.
    pub steps: usize,
}

impl Default for DivergenceConfig {
    fn default() -> Self {
        Self {
            kappas: vec![1.0, 5.0, 10.0, 100.0],
            betas: vec![0.5, 1.0, 2.5, 5.0],
            drift: 0.05,
            dim: 2,
            seeds: vec![0, 1, 2],
            lr: 0.4,
            batch: None,
            steps: 300,
        }
    }
}

impl DivergenceConfig {
    /// Checks the settings; the message names the offending flag.
    pub fn check(&self) -> Result<(), String> {
        check_lr(self.lr)?;
        if !(self.drift.is_finite() && self.drift >= 0.0) {
            return Err("--drift must be a non-negative number".into());
        }
        check_kappas(&self.kappas)?;
        if self.betas.iter().any(|b| !(b.is_finite() && *b > 0.0)) {
            return Err("every --betas value must be a positive number".into());
        }
        if self.dim == 0 || self.steps == 0 || self.batch == Some(0) {
            return Err("--dim, --steps and --batch must be at least 1".into());
        }
        check_sizes(self.dim, self.steps, self.batch)?;
        if self.kappas.is_empty() || self.betas.is_empty() || self.seeds.is_empty() {
            return Err("every grid (--kappas, --betas, --seeds) needs at least one value".into());
        }
        Ok(())
    }
}

/// One divergence run: `‖e_t‖` for t = 0..=steps.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DivergenceRun {
    /// κ.
    pub kappa: f64,
    /// β.
    pub beta: f64,
    /// Seed.
    pub seed: u64,
    /// `‖e_t‖`, steps + 1 values.
    pub error_norm: Vec<f64>,
    /// `e_t · v_d` (negative: the error points along `−v_d`).
    pub error_along_vd: Vec<f64>,
}

/// Runs the divergence grid, in (κ, β, seed) order.
pub fn divergence(cfg: &DivergenceConfig) -> Vec<DivergenceRun> {
    let mut runs = Vec::new();
    let dim = cfg.dim;
    let batch = cfg.batch.unwrap_or(dim);
    for &kappa in &cfg.kappas {
        let scales: Vec<f64> = covariance_eigenvalues(dim, kappa)
            .iter()
            .map(|l| l.sqrt())
            .collect();
        for &beta in &cfg.betas {
            for &seed in &cfg.seeds {
                let key = mix64(kappa.to_bits()) ^ mix64(beta.to_bits() ^ 0xd1);
                let mut rng = stream(seed, key, FEATURES);
                // v_d is the first axis (eigenvalues ascend); w starts at 0, w* at β v_d.
                let mut w = vec![0.0; dim];
                let mut target = vec![0.0; dim];
                target[0] = beta;
                let (mut norms, mut along) = (Vec::new(), Vec::new());
                for _ in 0..cfg.steps {
                    let e: Vec<f64> = w.iter().zip(&target).map(|(w, s)| w - s).collect();
                    norms.push(norm(&e));
                    along.push(e[0]);
                    w = sgd_step(
                        &w,
                        &e,
                        &scales,
                        FeatureDistribution::Gaussian,
                        batch,
                        cfg.lr,
                        &mut rng,
                    );
                    target[0] += cfg.drift * beta;
                }
                let e: Vec<f64> = w.iter().zip(&target).map(|(w, s)| w - s).collect();
                norms.push(norm(&e));
                along.push(e[0]);
                runs.push(DivergenceRun {
                    kappa,
                    beta,
                    seed,
                    error_norm: norms,
                    error_along_vd: along,
                });
            }
        }
    }
    runs
}

/// What a study wrote: its summaries and the files, for the caller to report.
#[derive(Debug, Clone)]
pub struct StudyOutput<S> {
    /// The study's summary rows.
    pub summary: S,
    /// Every file written, in order.
    pub files: Vec<std::path::PathBuf>,
}

/// Runs the tracking study and writes `tracking.csv`, `summary.csv`, `summary.md` and (unless
/// `plots` is false) the PNG figures into `out`.
pub fn run_tracking_study(
    cfg: &TrackingConfig,
    out: &std::path::Path,
    plots: bool,
) -> Result<StudyOutput<Vec<CaseSummary>>, String> {
    cfg.check()?;
    crate::output::ensure_dir(out)?;
    let cases = tracking(cfg)?;
    let summaries: Vec<CaseSummary> = cases.iter().map(|c| c.summary(cfg)).collect();
    let mut files = Vec::new();
    let tables = [
        ("tracking.csv", report::tracking_csv(&cases)),
        ("summary.csv", report::summary_csv(&summaries)),
        ("summary.md", report::summary_md(&summaries, cfg.tolerance)),
    ];
    for (name, text) in tables {
        let path = out.join(name);
        crate::output::write_atomic(&path, text.as_bytes())
            .map_err(|e| format!("cannot write '{}': {e}", path.display()))?;
        files.push(path);
    }
    if plots {
        files.extend(plots::tracking_figures(cfg, &cases, out)?);
    }
    Ok(StudyOutput {
        summary: summaries,
        files,
    })
}

/// Per (κ, β): `‖e‖` at the start and the end, averaged over seeds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DivergenceSummary {
    /// κ.
    pub kappa: f64,
    /// β.
    pub beta: f64,
    /// Mean `‖e_0‖` (= β).
    pub initial_error: f64,
    /// Mean `‖e‖` after the last step.
    pub final_error: f64,
    /// Mean of the largest `‖e_t‖` of each run.
    pub max_error: f64,
    /// Mean `‖e_t‖` over the last 10 % of the steps (and the seeds): the level the error
    /// settles at, less noisy than the final value.
    pub tail_mean_error: f64,
}

/// Seed-averaged start, end and peak of each (κ, β) curve.
pub fn divergence_summary(
    cfg: &DivergenceConfig,
    runs: &[DivergenceRun],
) -> Vec<DivergenceSummary> {
    let mut out = Vec::new();
    for &kappa in &cfg.kappas {
        for &beta in &cfg.betas {
            let g: Vec<&DivergenceRun> = runs
                .iter()
                .filter(|r| r.kappa == kappa && r.beta == beta)
                .collect();
            let n = g.len().max(1) as f64;
            let mean = |f: &dyn Fn(&DivergenceRun) -> f64| g.iter().map(|r| f(r)).sum::<f64>() / n;
            out.push(DivergenceSummary {
                kappa,
                beta,
                initial_error: mean(&|r| r.error_norm[0]),
                final_error: mean(&|r| *r.error_norm.last().unwrap()),
                max_error: mean(&|r| r.error_norm.iter().cloned().fold(0.0, f64::max)),
                tail_mean_error: mean(&|r| {
                    let tail = (r.error_norm.len() / 10).max(1);
                    r.error_norm[r.error_norm.len() - tail..]
                        .iter()
                        .sum::<f64>()
                        / tail as f64
                }),
            });
        }
    }
    out
}

/// Runs the divergence study and writes `divergence.csv` and (unless `plots` is false)
/// `divergence.png` into `out`.
pub fn run_divergence_study(
    cfg: &DivergenceConfig,
    out: &std::path::Path,
    plots: bool,
) -> Result<StudyOutput<Vec<DivergenceSummary>>, String> {
    cfg.check()?;
    crate::output::ensure_dir(out)?;
    let runs = divergence(cfg);
    let path = out.join("divergence.csv");
    crate::output::write_atomic(&path, report::divergence_csv(&runs).as_bytes())
        .map_err(|e| format!("cannot write '{}': {e}", path.display()))?;
    let mut files = vec![path];
    if plots {
        files.push(plots::divergence_figure(cfg, &runs, out)?);
    }
    Ok(StudyOutput {
        summary: divergence_summary(cfg, &runs),
        files,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn covariance_has_the_condition_number_and_trace() {
        let ev = covariance_eigenvalues(2, 10.0);
        assert!((ev[0] - 2.0 / 11.0).abs() < 1e-12 && (ev[1] - 20.0 / 11.0).abs() < 1e-12);
        let ev = covariance_eigenvalues(32, 100.0);
        assert!((ev.iter().sum::<f64>() - 32.0).abs() < 1e-9);
        assert!((ev[31] / ev[0] - 100.0).abs() < 1e-9);
    }

    #[test]
    fn laplace_draws_have_unit_variance_and_heavier_tails() {
        let mut rng = stream(0, 0, 1);
        let n = 200_000;
        let xs: Vec<f64> = (0..n)
            .map(|_| FeatureDistribution::Laplace.sample(&mut rng))
            .collect();
        let var = xs.iter().map(|x| x * x).sum::<f64>() / n as f64;
        let kurt = xs.iter().map(|x| x.powi(4)).sum::<f64>() / n as f64 / (var * var);
        assert!((var - 1.0).abs() < 0.02, "{var}");
        assert!((kurt - 6.0).abs() < 0.5, "{kurt}"); // Laplace kurtosis is 6, Gaussian 3
    }

    #[test]
    fn an_update_never_increases_the_error_when_the_step_is_small() {
        // With η λ_max(Ĉ) < 2 every update contracts: e' = (I − η Ĉ) e, Ĉ ⪰ 0.
        let cfg = TrackingConfig {
            batch: None,
            ..Default::default()
        };
        let case = track(&cfg, FeatureDistribution::Gaussian, 1.0, 8, 0, 0.05);
        assert_eq!(case.summary(&cfg).increase_steps, 0);
        // Targets are unit vectors, the same for every distribution and κ of one (seed, d).
        let other = track(&cfg, FeatureDistribution::Laplace, 100.0, 8, 0, 0.05);
        assert_eq!(case.targets, other.targets);
        assert!(case.targets.iter().all(|t| (norm(t) - 1.0).abs() < 1e-12));
    }

    #[test]
    fn switches_are_where_the_config_puts_them() {
        let cfg = TrackingConfig {
            steps: 300,
            switches: vec![100, 200],
            ..Default::default()
        };
        let case = track(&cfg, FeatureDistribution::Gaussian, 1.0, 2, 1, 0.4);
        assert_eq!(case.steps[99].phase, 0);
        assert_eq!(case.steps[100].phase, 1);
        assert_eq!(case.steps[200].phase, 2);
        assert_eq!(case.steps.len(), 300);
        // The error at a switch is the previous residual plus w*_old − w*_new.
        let jump = case.steps[100].norm();
        let d: f64 = norm(
            &case.targets[0]
                .iter()
                .zip(&case.targets[1])
                .map(|(a, b)| a - b)
                .collect::<Vec<_>>(),
        );
        assert!((jump - d).abs() < 1e-3, "{jump} vs {d}");
    }

    /// With one sample the calibrated step makes the isotropic Gaussian's update cross the
    /// edge (`η ‖φ‖² > 2`) on the asked fraction of fresh draws; with more samples the
    /// calibrated step is larger (λ_max of an average of more rank-1 terms is smaller).
    #[test]
    fn the_calibrated_step_puts_the_gaussian_at_the_asked_rate() {
        for dim in [2, 8, 32] {
            let lr = calibrated_lr(dim, 1, 0.02).unwrap();
            let mut rng = stream(99, dim as u64, 5);
            let n = 40_000;
            let crossed = (0..n)
                .filter(|_| {
                    let sq: f64 = (0..dim)
                        .map(|_| {
                            let z: f64 = StandardNormal.sample(&mut rng);
                            z * z
                        })
                        .sum();
                    lr * sq > 2.0
                })
                .count() as f64
                / n as f64;
            assert!((crossed - 0.02).abs() < 0.005, "d = {dim}: {crossed}");
            assert!(calibrated_lr(dim, dim, 0.02).unwrap() > lr);
        }
        assert!(calibrated_lr(4096, 4096, 0.02)
            .unwrap_err()
            .contains("--lr"));
    }
}
