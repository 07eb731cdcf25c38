//! The CPU fast path's layer library: each layer's forward and backward, written once, on
//! slices of the network's flat parameter vector and reused buffers. The hand-written
//! networks ([`crate::host_net::HostQNet`] with [`crate::host_conv`]'s Nature CNN and
//! the residual trunks of [`residual`], and [`crate::classifier::ClassifierNet`]) are built from
//! these pieces only; a test per layer holds it to burn's autodiff or to finite differences.
//!
//! Maps are channels last (`[batch, height, width, channels]`) throughout.
//!
//! - [`dense`], Dense → [LayerNorm] → [ReLU], the block every trunk and convolution runs on.
//! - [`residual`], the residual and multi-skip blocks (docs/algorithms.md §4) on it.
//! - [`conv`], convolution geometry, patch cutting (im2col) and its adjoint (col2im).
//! - [`norm`], LayerNorm over a row or over a whole map, GroupNorm.
//! - [`pool`], 2×2 max-pool.
//! - [`dropout`], Dropout2d.

pub(crate) mod conv;
pub(crate) mod dense;
pub(crate) mod dropout;
pub(crate) mod norm;
pub(crate) mod pool;
pub(crate) mod residual;
