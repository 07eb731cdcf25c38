//! Representation diagnostics (docs/algorithms.md §3): ranks, spectrum, conditioning and dormancy
//! of a batch of embeddings Φ (N × D). Everything is uncentred unless its doc says otherwise.
//!
//! These run at log points on a small sample (128 rows in RL), so they work on a host
//! matrix in `f64` and use `faer` for the SVD and the symmetric eigen-decomposition.

use faer::{Mat, Side};
use serde::Serialize;

use crate::error::GeometryError;
use crate::sigreg::SigReg;

/// Share of the spectrum the srank and PCA rank must cover.
pub const RANK_THRESHOLD: f64 = 0.99;
/// Added inside the logarithm of the eigenvalue entropy so that zero eigenvalues count 0.
pub const ENTROPY_EPS: f64 = 1e-6;
/// Sokar et al.'s τ values reported next to the exact (τ = 0) dormancy.
pub const SOKAR_TAUS: [f64; 2] = [0.025, 0.1];

/// A batch of embeddings on the host: `rows` samples of width `cols`, row-major, all finite.
#[derive(Debug, Clone, PartialEq)]
pub struct Embeddings {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

impl Embeddings {
    /// Checks the shape and that every value is finite.
    pub fn new(rows: usize, cols: usize, data: Vec<f64>) -> Result<Self, GeometryError> {
        if rows == 0 || cols == 0 {
            return Err(GeometryError::Shape(format!(
                "an embedding batch needs at least one row and one column, got {rows} × {cols}"
            )));
        }
        if data.len() != rows * cols {
            return Err(GeometryError::Shape(format!(
                "{} values do not fill {rows} × {cols}",
                data.len()
            )));
        }
        if let Some(i) = data.iter().position(|x| !x.is_finite()) {
            return Err(GeometryError::NonFinite {
                row: i / cols,
                col: i % cols,
                value: data[i],
            });
        }
        Ok(Self { rows, cols, data })
    }

    /// From `f32` values, as a tensor's `into_data` gives them.
    pub fn from_f32(rows: usize, cols: usize, data: &[f32]) -> Result<Self, GeometryError> {
        Self::new(rows, cols, data.iter().map(|&x| x as f64).collect())
    }

    /// Number of samples N.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Embedding width D.
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Row-major values.
    pub fn data(&self) -> &[f64] {
        &self.data
    }

    fn to_mat(&self) -> Mat<f64> {
        Mat::from_fn(self.rows, self.cols, |i, j| self.data[i * self.cols + j])
    }

    /// Singular values of Φ, non-increasing.
    pub fn singular_values(&self) -> Result<Vec<f64>, GeometryError> {
        self.to_mat()
            .singular_values()
            .map_err(|e| GeometryError::LinearAlgebra(format!("SVD did not converge: {e:?}")))
    }

    /// Eigenvalues of `ΦᵀΦ / N` (uncentred second moment), non-increasing, clipped at 0.
    pub fn second_moment_eigenvalues(&self) -> Result<Vec<f64>, GeometryError> {
        let m = self.to_mat();
        let gram = m.transpose() * &m * faer::Scale(1.0 / self.rows as f64);
        symmetric_eigenvalues(&gram)
    }

    /// Eigenvalues of the centred covariance `(Φ − μ)ᵀ(Φ − μ) / N`, non-increasing, clipped at 0.
    pub fn covariance_eigenvalues(&self) -> Result<Vec<f64>, GeometryError> {
        let mean: Vec<f64> = (0..self.cols)
            .map(|j| {
                (0..self.rows)
                    .map(|i| self.data[i * self.cols + j])
                    .sum::<f64>()
                    / self.rows as f64
            })
            .collect();
        let c = Mat::from_fn(self.rows, self.cols, |i, j| {
            self.data[i * self.cols + j] - mean[j]
        });
        let cov = c.transpose() * &c * faer::Scale(1.0 / self.rows as f64);
        symmetric_eigenvalues(&cov)
    }
}

fn symmetric_eigenvalues(m: &Mat<f64>) -> Result<Vec<f64>, GeometryError> {
    let mut ev = m.self_adjoint_eigenvalues(Side::Lower).map_err(|e| {
        GeometryError::LinearAlgebra(format!("eigen-decomposition did not converge: {e:?}"))
    })?;
    ev.iter_mut().for_each(|x| *x = x.max(0.0));
    ev.sort_by(|a, b| b.total_cmp(a));
    Ok(ev)
}

/// Smallest k whose leading `values` cover `threshold` of their sum (1 if the sum is 0).
fn coverage_rank(values: &[f64], threshold: f64) -> usize {
    let total: f64 = values.iter().sum();
    if total <= 0.0 {
        return 1;
    }
    let mut acc = 0.0;
    for (i, v) in values.iter().enumerate() {
        acc += v;
        if acc >= threshold * total {
            return i + 1;
        }
    }
    values.len()
}

/// srank (Kumar et al. 2021): smallest k with `Σ_{i≤k} σ_i ≥ 0.99 Σ σ_i`.
pub fn srank(singular_values: &[f64]) -> usize {
    coverage_rank(singular_values, RANK_THRESHOLD)
}

/// Approximate PCA rank: smallest k with `Σ_{i≤k} σ_i² ≥ 0.99 Σ σ_i²`.
pub fn pca_rank(singular_values: &[f64]) -> usize {
    let sq: Vec<f64> = singular_values.iter().map(|s| s * s).collect();
    coverage_rank(&sq, RANK_THRESHOLD)
}

/// Shannon entropy `−Σ p log p` of a normalised non-negative spectrum (0 for a zero spectrum).
fn spectral_entropy(values: &[f64], eps: f64) -> f64 {
    let total: f64 = values.iter().sum();
    if total <= 0.0 {
        return 0.0;
    }
    values
        .iter()
        .map(|v| {
            let p = v / total;
            // 0 · log 0 = 0: a zero singular value or eigenvalue adds no entropy.
            if p > 0.0 {
                -p * (p + eps).ln()
            } else {
                0.0
            }
        })
        .sum()
}

/// Effective rank (Roy & Vetterli 2007): `exp(−Σ p_i log p_i)`, `p = σ / Σ σ`.
pub fn effective_rank(singular_values: &[f64]) -> f64 {
    spectral_entropy(singular_values, 0.0).exp()
}

/// Eigenvalue entropy `H = −Σ p log(p + 1e-6)`, `p = λ / Σ λ`, λ the eigenvalues of `ΦᵀΦ/N`.
///
/// docs/algorithms.md §3 writes "p = λ/Σλ (+1e-6)": the 1e-6 guards the logarithm, as in the
/// plasticity literature's reference code, so zero eigenvalues contribute nothing.
pub fn eigenvalue_entropy(eigenvalues: &[f64]) -> f64 {
    spectral_entropy(eigenvalues, ENTROPY_EPS)
}

/// Feature rank `exp(H)` with H the [`eigenvalue_entropy`].
pub fn feature_rank(eigenvalues: &[f64]) -> f64 {
    eigenvalue_entropy(eigenvalues).exp()
}

/// Condition number `λ_max / λ_min` of the centred covariance.
///
/// With N samples the covariance has rank at most `min(N − 1, D)`, so λ_min is taken as the
/// smallest of those leading eigenvalues: a batch of 128 in 512 dimensions still gets a finite,
/// comparable number. λ_min is floored at `1e-15 λ_max` so that a collapsed batch reports a
/// huge but finite value. A zero covariance (all rows equal) has no condition number: NaN.
pub fn condition_number(covariance_eigenvalues: &[f64], samples: usize) -> f64 {
    let r = covariance_eigenvalues
        .len()
        .min(samples.saturating_sub(1))
        .max(1);
    let max = covariance_eigenvalues.first().copied().unwrap_or(0.0);
    if max <= 0.0 {
        return f64::NAN;
    }
    let min = covariance_eigenvalues[r - 1].max(max * 1e-15);
    max / min
}

/// Fractions of the total variance on the first two principal directions (centred).
pub fn top_pc_fractions(covariance_eigenvalues: &[f64]) -> (f64, f64) {
    let total: f64 = covariance_eigenvalues.iter().sum();
    if total <= 0.0 {
        return (0.0, 0.0);
    }
    let at = |i: usize| covariance_eigenvalues.get(i).copied().unwrap_or(0.0) / total;
    (at(0), at(1))
}

/// Dormant-unit fractions of a layer, the columns read as post-ReLU activations.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DormancyReport {
    /// Units whose mean activation over the batch is exactly 0 (τ = 0, the paper's code).
    pub dormant_fraction: f64,
    /// Sokar et al.'s τ-dormant units at τ = 0.025: `E|h_i| / mean_k E|h_k| ≤ τ`.
    pub dormant_fraction_tau_0_025: f64,
    /// The same at τ = 0.1.
    pub dormant_fraction_tau_0_1: f64,
}

/// Dormancy of the units (columns) of `activations`; negative values are clipped to 0 first,
/// as a ReLU would. A layer with no activity at all is entirely dormant at every τ.
pub fn dormancy(activations: &Embeddings) -> DormancyReport {
    let (n, d) = (activations.rows, activations.cols);
    let means: Vec<f64> = (0..d)
        .map(|j| {
            (0..n)
                .map(|i| activations.data[i * d + j].max(0.0))
                .sum::<f64>()
                / n as f64
        })
        .collect();
    let layer_mean = means.iter().sum::<f64>() / d as f64;
    let fraction =
        |pred: &dyn Fn(f64) -> bool| means.iter().filter(|&&m| pred(m)).count() as f64 / d as f64;
    let tau = |t: f64| {
        if layer_mean <= 0.0 {
            1.0
        } else {
            fraction(&|m| m / layer_mean <= t)
        }
    };
    DormancyReport {
        dormant_fraction: fraction(&|m| m == 0.0),
        dormant_fraction_tau_0_025: tau(SOKAR_TAUS[0]),
        dormant_fraction_tau_0_1: tau(SOKAR_TAUS[1]),
    }
}

/// Every docs/algorithms.md §3 diagnostic of one batch. Field names are the JSON keys `isorl
/// diagnose` prints and the metric columns the agents log.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Diagnostics {
    /// N.
    pub samples: usize,
    /// D.
    pub dim: usize,
    /// SIGReg total (as minimised under the given config).
    pub sigreg: f64,
    /// SIGReg real part.
    pub sigreg_real: f64,
    /// SIGReg imaginary part.
    pub sigreg_imag: f64,
    /// See [`srank`].
    pub srank: usize,
    /// See [`effective_rank`].
    pub effective_rank: f64,
    /// See [`feature_rank`].
    pub feature_rank: f64,
    /// See [`eigenvalue_entropy`].
    pub eigenvalue_entropy: f64,
    /// See [`pca_rank`].
    pub pca_rank: usize,
    /// See [`condition_number`] (NaN, serialised as null, when the covariance is zero).
    pub condition_number: f64,
    /// Variance fraction on the first principal direction.
    pub pc1_variance: f64,
    /// Variance fraction on the second principal direction.
    pub pc2_variance: f64,
    /// See [`DormancyReport::dormant_fraction`].
    pub dormant_fraction: f64,
    /// See [`DormancyReport::dormant_fraction_tau_0_025`].
    pub dormant_fraction_tau_0_025: f64,
    /// See [`DormancyReport::dormant_fraction_tau_0_1`].
    pub dormant_fraction_tau_0_1: f64,
}

impl Diagnostics {
    /// All diagnostics of `phi`, SIGReg with the directions of step `step`.
    pub fn compute(phi: &Embeddings, sigreg: &SigReg, step: u64) -> Result<Self, GeometryError> {
        let sv = phi.singular_values()?;
        // Eigenvalues of ΦᵀΦ/N are σ²/N (the rest are zero): exact, and cheaper than a D × D
        // eigen-decomposition. A test checks the two agree.
        let moment: Vec<f64> = sv.iter().map(|s| s * s / phi.rows as f64).collect();
        let cov = phi.covariance_eigenvalues()?;
        let (pc1, pc2) = top_pc_fractions(&cov);
        let dirs = sigreg.directions(phi.cols, step);
        let s = sigreg.evaluate_host(&phi.data, phi.rows, &dirs);
        let dorm = dormancy(phi);
        Ok(Self {
            samples: phi.rows,
            dim: phi.cols,
            sigreg: s.total,
            sigreg_real: s.real,
            sigreg_imag: s.imag,
            srank: srank(&sv),
            effective_rank: effective_rank(&sv),
            feature_rank: feature_rank(&moment),
            eigenvalue_entropy: eigenvalue_entropy(&moment),
            pca_rank: pca_rank(&sv),
            condition_number: condition_number(&cov, phi.rows),
            pc1_variance: pc1,
            pc2_variance: pc2,
            dormant_fraction: dorm.dormant_fraction,
            dormant_fraction_tau_0_025: dorm.dormant_fraction_tau_0_025,
            dormant_fraction_tau_0_1: dorm.dormant_fraction_tau_0_1,
        })
    }
}
