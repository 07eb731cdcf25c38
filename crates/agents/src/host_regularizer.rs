//! The regularizer of a fast-path training step ([`crate::host_net`]): every
//! [`BuiltRegularizer`] on host buffers, the same losses as the burn path computes through
//! autodiff (docs/algorithms.md §2), with their analytic gradients.
//!
//! A step calls [`HostRegularizer::evaluate`] on the batch embedding (and the trunk weights,
//! which Parseval acts on), passes [`HostRegularizer::embedding_grad`] to the network's
//! backward, then [`HostRegularizer::add_weight_grads`] to the parameter gradient. The
//! simplicial embedding is a layer, not a loss: the network applies it
//! ([`crate::host_net::HostQNet::with_simplicial`]), and it adds nothing here.

use isorl_geometry::regularizers::{HostScratch, SimplicialEmbedding};
use isorl_geometry::{BuiltRegularizer, DirectionPrefetch, FastScratch};

use crate::host_net::EmbeddingGrad;

/// A weight matrix of the flat parameter vector: `[d_in, d_out]` at `offset`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WeightSlot {
    /// First element in the flat parameter vector.
    pub offset: usize,
    /// Rows.
    pub d_in: usize,
    /// Columns.
    pub d_out: usize,
}

impl WeightSlot {
    fn range(&self) -> std::ops::Range<usize> {
        self.offset..self.offset + self.d_in * self.d_out
    }
}

/// One evaluation: the loss (before its coefficient) and its named parts for the metrics.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RegularizerValue {
    /// The regularizer's value, what burn's `RegularizerLoss::total` holds.
    pub total: f64,
    /// Named parts (`sigreg_real`, `sigreg_imag`; `variance`, `covariance`).
    pub terms: Vec<(&'static str, f64)>,
}

/// Which gradient a network's last evaluation left.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
enum Left {
    #[default]
    Nothing,
    SigReg,
    Dense,
    Weights,
}

/// One network's evaluation buffers (PPO's separate critic has its own).
#[derive(Debug, Default)]
struct NetBuffers {
    sigreg: FastScratch,
    dense: Vec<f32>,
    /// Parseval's gradient, weight after weight in the order evaluated.
    weight_grads: Vec<f32>,
    weights: Vec<WeightSlot>,
    left: Left,
}

/// A [`BuiltRegularizer`] with the buffers of its host evaluation. Keep one per agent:
/// nothing is allocated from step to step. Networks are numbered (0, and 1 for PPO's
/// separate critic); SIGReg draws one set of directions per step, shared by them.
#[derive(Debug)]
pub struct HostRegularizer {
    built: BuiltRegularizer,
    prefetch: Option<DirectionPrefetch>,
    directions: Vec<f32>,
    /// The gradient step `directions` belong to.
    directions_step: Option<u64>,
    nets: Vec<NetBuffers>,
    scratch: HostScratch,
}

impl HostRegularizer {
    /// The fast path of `built`.
    pub fn new(built: BuiltRegularizer) -> Self {
        Self {
            built,
            prefetch: None,
            directions: Vec::new(),
            directions_step: None,
            nets: Vec::new(),
            scratch: HostScratch::default(),
        }
    }

    /// The simplicial layer, when the regularizer is one (networks apply it themselves).
    pub fn simplicial(&self) -> Option<SimplicialEmbedding> {
        match &self.built {
            BuiltRegularizer::SimplicialEmbedding(layer) => Some(layer.clone()),
            _ => None,
        }
    }

    /// The loss of network `net` on its embedding `z` (`[batch, dim]`) and on the `weights`
    /// of its `params`, at gradient step `step`; its gradient times `coef` is kept for
    /// [`HostRegularizer::embedding_grad`] and [`HostRegularizer::add_weight_grads`].
    #[allow(clippy::too_many_arguments)]
    pub fn evaluate(
        &mut self,
        net: usize,
        z: &[f32],
        batch: usize,
        params: &[f32],
        weights: &[WeightSlot],
        coef: f32,
        step: u64,
    ) -> RegularizerValue {
        let dim = z.len().checked_div(batch).unwrap_or(0);
        if self.nets.len() <= net {
            self.nets.resize_with(net + 1, NetBuffers::default);
        }
        let buffers = &mut self.nets[net];
        buffers.left = Left::Nothing;
        match &self.built {
            BuiltRegularizer::None | BuiltRegularizer::SimplicialEmbedding(_) => {
                RegularizerValue::default()
            }
            BuiltRegularizer::SigReg(sig) => {
                let prefetch = match &mut self.prefetch {
                    Some(p) if p.dim() == dim => p,
                    slot => {
                        self.directions_step = None;
                        slot.insert(DirectionPrefetch::new(sig, dim))
                    }
                };
                if self.directions_step != Some(step) {
                    prefetch.take(step, &mut self.directions);
                    self.directions_step = Some(step);
                }
                let r = sig.evaluate_fast_slopes_into(
                    z,
                    batch,
                    &self.directions,
                    coef,
                    &mut buffers.sigreg,
                );
                buffers.left = Left::SigReg;
                RegularizerValue {
                    total: r.total,
                    terms: vec![("sigreg_real", r.real), ("sigreg_imag", r.imag)],
                }
            }
            BuiltRegularizer::CovarianceWhitening(c) => {
                buffers.dense.resize(z.len(), 0.0);
                let (v, cov) =
                    c.host_loss_grad(z, batch, dim, coef, &mut buffers.dense, &mut self.scratch);
                buffers.left = Left::Dense;
                RegularizerValue {
                    total: c.variance_weight * v + c.covariance_weight * cov,
                    terms: vec![("variance", v), ("covariance", cov)],
                }
            }
            BuiltRegularizer::EmbeddingNorm(e) => {
                buffers.dense.resize(z.len(), 0.0);
                let total = e.host_loss_grad(z, batch, dim, coef, &mut buffers.dense);
                buffers.left = Left::Dense;
                RegularizerValue {
                    total,
                    terms: vec![],
                }
            }
            BuiltRegularizer::Parseval(p) => {
                let len: usize = weights.iter().map(|w| w.d_in * w.d_out).sum();
                buffers.weight_grads.clear();
                buffers.weight_grads.resize(len, 0.0);
                buffers.weights.clear();
                buffers.weights.extend_from_slice(weights);
                let mut total = 0.0;
                let mut at = 0;
                for w in weights {
                    let n = w.d_in * w.d_out;
                    total += p.host_loss_grad(
                        &params[w.range()],
                        w.d_in,
                        w.d_out,
                        coef,
                        &mut buffers.weight_grads[at..at + n],
                        &mut self.scratch,
                    );
                    at += n;
                }
                buffers.left = Left::Weights;
                RegularizerValue {
                    total,
                    terms: vec![],
                }
            }
        }
    }

    /// Network `net`'s last ∂(coef · loss)/∂embedding, for its backward (`None` when the
    /// regularizer does not act on the embedding or `net` was not evaluated).
    pub fn embedding_grad(&self, net: usize) -> Option<EmbeddingGrad<'_>> {
        let buffers = self.nets.get(net)?;
        match buffers.left {
            Left::SigReg => Some(EmbeddingGrad::SigReg {
                scratch: &buffers.sigreg,
                directions: &self.directions,
            }),
            Left::Dense => Some(EmbeddingGrad::Dense(&buffers.dense)),
            Left::Nothing | Left::Weights => None,
        }
    }

    /// Adds network `net`'s last ∂(coef · loss)/∂weights into `grads` (its parameters'
    /// gradient; Parseval only). Call after the network's backward, which overwrites weight
    /// gradients.
    pub fn add_weight_grads(&self, net: usize, grads: &mut [f32]) {
        let Some(buffers) = self.nets.get(net) else {
            return;
        };
        if buffers.left != Left::Weights {
            return;
        }
        let mut at = 0;
        for w in &buffers.weights {
            let n = w.d_in * w.d_out;
            grads[w.range()]
                .iter_mut()
                .zip(&buffers.weight_grads[at..at + n])
                .for_each(|(g, d)| *g += d);
            at += n;
        }
    }
}
