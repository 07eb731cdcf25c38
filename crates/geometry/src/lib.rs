//! The paper's idea and nothing else: how far a batch of embeddings is from an isotropic
//! Gaussian, how to push it there, and how to see representation collapse.
//!
//! - [`sigreg`]: the SIGReg regularizer (docs/algorithms.md §1), differentiable through burn's
//!   autodiff, plus a plain `f64` reference with its analytic gradient.
//! - [`regularizers`]: the comparison regularizers of docs/algorithms.md §2 and the [`Regularizer`]
//!   choice type that configs name.
//! - [`diagnostics`]: ranks, spectrum and dormancy of a batch of embeddings (docs/algorithms.md
//!   §3).
//!
//! Tensor code takes burn tensors and uses whatever device they live on: nothing here chooses
//! a backend. The diagnostics work on host matrices ([`Embeddings`]), because they run on a
//! small sample at log points and need SVD / eigen-decompositions from `faer`.

pub mod diagnostics;
pub mod error;
pub mod lanes;
pub mod regularizers;
pub mod rng;
pub mod sigreg;

pub use diagnostics::{Diagnostics, DormancyReport, Embeddings};
pub use error::GeometryError;
pub use regularizers::{BuiltRegularizer, Regularizer, RegularizerLoss};
pub use sigreg::{
    DirectionPrefetch, FastScratch, Flavour, Parts, SigReg, SigRegConfig, SigRegOutput,
    SigRegValue, Target,
};
