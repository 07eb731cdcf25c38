//! The representation regularizers of the paper's comparison table (docs/algorithms.md §2), and the
//! [`Regularizer`] choice type a run config names.
//!
//! Each regularizer acts on the batch embedding `z` (B × D, the trunk output) and, for the
//! Parseval penalty, on the network's weight matrices. The simplicial embedding is a layer,
//! not a loss: it transforms the embedding ([`Regularizer::transform`]) and adds nothing to the
//! loss. Agents call `transform` in their forward pass and `loss` in their update, whatever
//! the choice, so switching regularizer is a config change. Each also has a host version with
//! its analytic gradient (`host_loss_grad`, `host_forward`/`host_backward`), for the CPU fast
//! paths.

use burn::tensor::activation::{relu, softmax};
use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};

use crate::error::GeometryError;
use crate::sigreg::{SigReg, SigRegConfig};

mod host;
pub use host::HostScratch;

/// VICReg-style covariance whitening: a hinge pulling each dimension's standard deviation up
/// to 1, plus the squared off-diagonal covariance (both on the batch embedding).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CovarianceWhitening {
    /// Weight of the variance hinge `mean_d relu(1 − sqrt(var_d + eps))`.
    pub variance_weight: f64,
    /// Weight of the covariance term `Σ_{d≠e} C_de² / D`.
    pub covariance_weight: f64,
    /// Added to the variance before the square root (VICReg uses 1e-4).
    pub eps: f64,
}

impl Default for CovarianceWhitening {
    fn default() -> Self {
        Self {
            variance_weight: 1.0,
            covariance_weight: 1.0,
            eps: 1e-4,
        }
    }
}

impl CovarianceWhitening {
    /// Returns `(variance_term, covariance_term)`, each shape `[1]`, unweighted.
    pub fn terms(&self, z: Tensor<2>) -> (Tensor<1>, Tensor<1>) {
        let [batch, dim] = z.dims();
        let centred = z.clone() - z.mean_dim(0);
        let cov = centred
            .clone()
            .transpose()
            .matmul(centred)
            .div_scalar((batch.max(2) - 1) as f64);
        let var = cov.clone().diag_values(dim);
        let std = var.clone().add_scalar(self.eps).sqrt();
        let variance = relu(std.neg().add_scalar(1.0)).mean();
        let off_diagonal = cov.square().sum() - var.square().sum();
        (variance, off_diagonal.div_scalar(dim as f64))
    }

    /// The weighted loss, shape `[1]`.
    pub fn loss(&self, z: Tensor<2>) -> Tensor<1> {
        let (v, c) = self.terms(z);
        v.mul_scalar(self.variance_weight) + c.mul_scalar(self.covariance_weight)
    }
}

/// Diagonal of a square matrix as a vector (burn has no `diag` on float tensors).
trait DiagValues {
    fn diag_values(self, n: usize) -> Tensor<1>;
}

impl DiagValues for Tensor<2> {
    fn diag_values(self, n: usize) -> Tensor<1> {
        let eye = Tensor::<2>::eye(n, &self.device());
        (self * eye).sum_dim(1).reshape([n])
    }
}

/// Embedding-norm penalty: mean squared L2 norm of the embedding rows, or, with a target,
/// the mean squared deviation of each row's norm from it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct EmbeddingNorm {
    /// When set, penalise `(‖z_i‖ − target)²` instead of `‖z_i‖²`.
    pub target: Option<f64>,
}

impl EmbeddingNorm {
    /// The loss, shape `[1]`.
    pub fn loss(&self, z: Tensor<2>) -> Tensor<1> {
        let [batch, _] = z.dims();
        let sq = z.square().sum_dim(1).reshape([batch]);
        match self.target {
            None => sq.mean(),
            Some(target) => sq
                .add_scalar(1e-12)
                .sqrt()
                .sub_scalar(target)
                .square()
                .mean(),
        }
    }
}

/// Parseval (weight-orthogonality) penalty, Chung et al. 2024: `Σ_layers ‖Wᵀ W − s I‖²_F`.
///
/// Weights are taken as burn's `Linear` stores them, `[d_in, d_out]`, so `Wᵀ W` is
/// `d_out × d_out`: the Gram matrix of the output units' weight vectors, which is what
/// PyTorch's `W Wᵀ` on a `[d_out, d_in]` weight gives.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Parseval {
    /// The scale `s` the Gram matrix is pulled toward (1 = orthonormal rows).
    pub scale: f64,
}

impl Default for Parseval {
    fn default() -> Self {
        Self { scale: 1.0 }
    }
}

impl Parseval {
    /// The penalty summed over `weights`, shape `[1]`. Zero (on `device`) for no weights.
    pub fn loss(&self, weights: &[Tensor<2>], device: &burn::tensor::Device) -> Tensor<1> {
        let mut total = Tensor::<1>::zeros([1], device);
        for w in weights {
            let [_, d_out] = w.dims();
            let gram = w.clone().transpose().matmul(w.clone());
            let eye = Tensor::<2>::eye(d_out, &w.device()).mul_scalar(self.scale);
            total = total + (gram - eye).square().sum();
        }
        total
    }
}

/// Simplicial embedding (Lavoie et al.; Obando-Ceron et al. 2025): split the embedding into
/// groups of `group_size` and take a softmax with temperature inside each group.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimplicialEmbedding {
    /// Size V of each group; must divide the embedding width.
    pub group_size: usize,
    /// Softmax temperature τ.
    pub temperature: f64,
}

impl Default for SimplicialEmbedding {
    fn default() -> Self {
        Self {
            group_size: 8,
            temperature: 1.0,
        }
    }
}

impl SimplicialEmbedding {
    /// Checks that the groups tile an embedding of width `dim`.
    pub fn check(&self, dim: usize) -> Result<(), GeometryError> {
        if self.group_size == 0 || !dim.is_multiple_of(self.group_size) {
            return Err(GeometryError::InvalidParameter {
                name: "group_size",
                reason: format!(
                    "{} does not divide the embedding width {dim}",
                    self.group_size
                ),
            });
        }
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            return Err(GeometryError::InvalidParameter {
                name: "temperature",
                reason: "must be a positive finite number".into(),
            });
        }
        Ok(())
    }

    /// `z` (B × D) → group-wise softmax(z / τ), same shape.
    pub fn forward(&self, z: Tensor<2>) -> Tensor<2> {
        let [batch, dim] = z.dims();
        let groups = dim / self.group_size;
        let grouped = z
            .div_scalar(self.temperature)
            .reshape([batch, groups, self.group_size]);
        softmax(grouped, 2).reshape([batch, dim])
    }
}

/// The regularizer a run uses, as its config names it (`kind = "sigreg"` etc.).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Regularizer {
    /// No regularizer: the baseline.
    None,
    /// SIGReg, the paper's method (the default).
    #[serde(rename = "sigreg")]
    SigReg(SigRegConfig),
    /// VICReg-style variance + covariance.
    CovarianceWhitening(CovarianceWhitening),
    /// Embedding-norm penalty.
    EmbeddingNorm(EmbeddingNorm),
    /// Parseval weight orthogonality.
    Parseval(Parseval),
    /// Simplicial embedding layer (no loss term).
    SimplicialEmbedding(SimplicialEmbedding),
}

impl Default for Regularizer {
    /// SIGReg with docs/algorithms.md §1's defaults.
    fn default() -> Self {
        Regularizer::SigReg(SigRegConfig::default())
    }
}

/// One batch's regularization loss, with the named terms for logging (detached).
#[derive(Debug, Clone)]
pub struct RegularizerLoss {
    /// What is added, times its coefficient, to the task loss. Shape `[1]`.
    pub total: Tensor<1>,
    /// Named, detached terms for the metrics (e.g. `sigreg_real`, `sigreg_imag`).
    pub terms: Vec<(&'static str, Tensor<1>)>,
}

/// A [`Regularizer`] checked and ready: SIGReg with its grid built and seed bound.
#[derive(Debug, Clone)]
pub enum BuiltRegularizer {
    /// See [`Regularizer::None`].
    None,
    /// See [`Regularizer::SigReg`].
    SigReg(SigReg),
    /// See [`Regularizer::CovarianceWhitening`].
    CovarianceWhitening(CovarianceWhitening),
    /// See [`Regularizer::EmbeddingNorm`].
    EmbeddingNorm(EmbeddingNorm),
    /// See [`Regularizer::Parseval`].
    Parseval(Parseval),
    /// See [`Regularizer::SimplicialEmbedding`].
    SimplicialEmbedding(SimplicialEmbedding),
}

impl Regularizer {
    /// The config name of this choice.
    pub fn name(&self) -> &'static str {
        match self {
            Regularizer::None => "none",
            Regularizer::SigReg(_) => "sigreg",
            Regularizer::CovarianceWhitening(_) => "covariance_whitening",
            Regularizer::EmbeddingNorm(_) => "embedding_norm",
            Regularizer::Parseval(_) => "parseval",
            Regularizer::SimplicialEmbedding(_) => "simplicial_embedding",
        }
    }

    /// Checks the parameters for an embedding of width `dim` and binds the run seed.
    pub fn build(&self, dim: usize, seed: u64) -> Result<BuiltRegularizer, GeometryError> {
        Ok(match self {
            Regularizer::None => BuiltRegularizer::None,
            Regularizer::SigReg(c) => BuiltRegularizer::SigReg(c.build(seed)?),
            Regularizer::CovarianceWhitening(c) => BuiltRegularizer::CovarianceWhitening(c.clone()),
            Regularizer::EmbeddingNorm(c) => BuiltRegularizer::EmbeddingNorm(c.clone()),
            Regularizer::Parseval(c) => BuiltRegularizer::Parseval(c.clone()),
            Regularizer::SimplicialEmbedding(c) => {
                c.check(dim)?;
                BuiltRegularizer::SimplicialEmbedding(c.clone())
            }
        })
    }
}

impl BuiltRegularizer {
    /// The embedding the heads see: the simplicial layer's output, or `z` unchanged.
    pub fn transform(&self, z: Tensor<2>) -> Tensor<2> {
        match self {
            BuiltRegularizer::SimplicialEmbedding(s) => s.forward(z),
            _ => z,
        }
    }

    /// The loss at gradient step `step`. `weights` are the matrices Parseval acts on
    /// (ignored by the others).
    pub fn loss(&self, z: Tensor<2>, weights: &[Tensor<2>], step: u64) -> RegularizerLoss {
        let device = z.device();
        match self {
            BuiltRegularizer::None | BuiltRegularizer::SimplicialEmbedding(_) => RegularizerLoss {
                total: Tensor::zeros([1], &device),
                terms: vec![],
            },
            BuiltRegularizer::SigReg(s) => {
                let out = s.forward(z, step);
                RegularizerLoss {
                    terms: vec![("sigreg_real", out.real), ("sigreg_imag", out.imag)],
                    total: out.total,
                }
            }
            BuiltRegularizer::CovarianceWhitening(c) => {
                let (v, cov) = c.terms(z);
                let total = v.clone().mul_scalar(c.variance_weight)
                    + cov.clone().mul_scalar(c.covariance_weight);
                RegularizerLoss {
                    total,
                    terms: vec![("variance", v.detach()), ("covariance", cov.detach())],
                }
            }
            BuiltRegularizer::EmbeddingNorm(e) => RegularizerLoss {
                total: e.loss(z),
                terms: vec![],
            },
            BuiltRegularizer::Parseval(p) => RegularizerLoss {
                total: p.loss(weights, &device),
                terms: vec![],
            },
        }
    }
}
