//! Typed errors of the geometry crate.

use thiserror::Error;

/// What can go wrong when building a regularizer or computing diagnostics.
#[derive(Debug, Error, PartialEq)]
pub enum GeometryError {
    /// A hyper-parameter is outside the range where it means anything.
    #[error("invalid {name}: {reason}")]
    InvalidParameter { name: &'static str, reason: String },
    /// A matrix has the wrong shape for the operation.
    #[error("shape mismatch: {0}")]
    Shape(String),
    /// The data holds a NaN or an infinity.
    #[error("non-finite value {value} at row {row}, column {col}")]
    NonFinite { row: usize, col: usize, value: f64 },
    /// A linear-algebra routine did not converge.
    #[error("linear algebra failed: {0}")]
    LinearAlgebra(String),
}
