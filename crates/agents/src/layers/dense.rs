//! The Dense block, Dense → [LayerNorm] → [ReLU], on `rows` rows: every MLP trunk, the
//! residual blocks, the MinAtar grid convolution and the classifier's convolutions (a Dense over
//! the patches of [`super::conv`]) run on it. Weights are `[d_in, d_out]` row-major, as
//! `x · W + b` reads them.

use crate::host_ops::{mm, mm_a_bt, mm_at_b_replace, sized};
use crate::layers::norm::{layer_norm_input_grad, layer_norm_stats};
use crate::params::ParamIndex;
use crate::spec::{DenseLayer, DenseSpec};

/// A Linear layer: offsets of its weight `[d_in, d_out]` and bias `[d_out]`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Dense {
    pub(crate) w: usize,
    pub(crate) b: usize,
    pub(crate) d_in: usize,
    pub(crate) d_out: usize,
}

/// A LayerNorm over the row: offsets of its γ and β.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Norm {
    pub(crate) gamma: usize,
    pub(crate) beta: usize,
}

/// Dense → [LayerNorm] → [ReLU].
#[derive(Debug, Clone, Copy)]
pub(crate) struct Block {
    pub(crate) dense: Dense,
    pub(crate) norm: Option<Norm>,
    /// ReLU after the (normed) output; an agent trunk's last block has none (its output is
    /// the embedding).
    pub(crate) relu: bool,
    /// Rows of this block's output that form one row of the next block's input (the conv
    /// block: H·W positions per observation), 1 otherwise.
    pub(crate) merge: usize,
}

impl Dense {
    /// The Dense map of `spec`, at its parameters' offsets in `index`.
    pub(crate) fn bind(index: &mut ParamIndex<'_>, spec: &DenseSpec) -> Result<Self, String> {
        Ok(Self {
            w: index.offset(&spec.weight, &[spec.d_in, spec.d_out])?,
            b: index.offset(&spec.bias, &[spec.d_out])?,
            d_in: spec.d_in,
            d_out: spec.d_out,
        })
    }
}

impl Block {
    /// The Dense block of `layer` at its parameters' offsets in `index`, whose output rows
    /// come `merge` to one row of the next input.
    pub(crate) fn bind(
        index: &mut ParamIndex<'_>,
        layer: &DenseLayer,
        merge: usize,
    ) -> Result<Self, String> {
        let dense = Dense::bind(index, &layer.dense)?;
        let norm = match &layer.norm {
            Some(n) => Some(Norm {
                gamma: index.offset(&n.gamma, &[n.width])?,
                beta: index.offset(&n.beta, &[n.width])?,
            }),
            None => None,
        };
        Ok(Self {
            dense,
            norm,
            relu: layer.relu,
            merge,
        })
    }
}

/// What the backward pass needs of one block. Buffers are reused from call to call.
#[derive(Debug, Clone, Default)]
pub(crate) struct BlockCache {
    /// Normalised pre-activations x̂ (with LN; empty without).
    pub(crate) xhat: Vec<f32>,
    /// 1/σ per row (with LN).
    pub(crate) inv_std: Vec<f32>,
    /// Output after norm and ReLU: the next block's input (or the embedding for the last).
    pub(crate) out: Vec<f32>,
    pub(crate) rows: usize,
}

/// Forward of one block (Dense → [LayerNorm] → [ReLU]) on `rows` rows of `x`, into `c`.
#[inline(always)]
pub(crate) fn block_forward(
    params: &[f32],
    x: &[f32],
    rows: usize,
    block: &Block,
    c: &mut BlockCache,
) {
    let d = block.dense;
    c.rows = rows;
    sized(&mut c.out, rows * d.d_out);
    let weight = &params[d.w..d.w + d.d_in * d.d_out];
    let bias = &params[d.b..d.b + d.d_out];
    let Some(n) = block.norm else {
        // Without a norm nothing but the output is needed for backward: bias and ReLU in place.
        c.xhat.clear();
        mm(&mut c.out, x, weight, rows, d.d_in, d.d_out);
        for row in c.out.chunks_exact_mut(d.d_out) {
            for (o, b) in row.iter_mut().zip(bias) {
                *o += b;
                if block.relu {
                    *o = o.max(0.0);
                }
            }
        }
        return;
    };
    sized(&mut c.xhat, rows * d.d_out);
    mm(&mut c.xhat, x, weight, rows, d.d_in, d.d_out);
    let gamma = &params[n.gamma..n.gamma + d.d_out];
    let beta = &params[n.beta..n.beta + d.d_out];
    sized(&mut c.inv_std, rows);
    for ((yrow, orow), is_out) in c
        .xhat
        .chunks_exact_mut(d.d_out)
        .zip(c.out.chunks_exact_mut(d.d_out))
        .zip(c.inv_std.iter_mut())
    {
        yrow.iter_mut().zip(bias).for_each(|(y, b)| *y += b);
        let (mean, is) = layer_norm_stats(yrow);
        *is_out = is;
        for ((y, o), (g, bt)) in yrow
            .iter_mut()
            .zip(orow.iter_mut())
            .zip(gamma.iter().zip(beta))
        {
            let xh = (*y - mean) * is;
            *y = xh;
            let v = g * xh + bt;
            *o = if block.relu { v.max(0.0) } else { v };
        }
    }
}

/// Backward of one block: `dy` (`[rows, d_out]`, the gradient at its output) is turned into
/// the gradient at the Dense output in place; the weight gradient is written whole, the bias
/// and norm gradients are added to `grads`; with `dx`, the gradient at the block's input goes
/// there.
#[inline(always)]
pub(crate) fn block_backward(
    params: &[f32],
    grads: &mut [f32],
    block: &Block,
    c: &BlockCache,
    input: &[f32],
    dy: &mut [f32],
    dx: Option<&mut Vec<f32>>,
) {
    let d = block.dense;
    let rows = c.rows;
    if block.relu {
        for (g, o) in dy.iter_mut().zip(&c.out) {
            if *o <= 0.0 {
                *g = 0.0;
            }
        }
    }
    if let Some(n) = block.norm {
        let (head, tail) = grads.split_at_mut(n.beta);
        let g_gamma = &mut head[n.gamma..n.gamma + d.d_out];
        let g_beta = &mut tail[..d.d_out];
        let gamma = &params[n.gamma..n.gamma + d.d_out];
        for ((drow, xh), &is) in dy
            .chunks_exact_mut(d.d_out)
            .zip(c.xhat.chunks_exact(d.d_out))
            .zip(&c.inv_std)
        {
            for (((dv, &x), (gg, gb)), &gm) in drow
                .iter_mut()
                .zip(xh)
                .zip(g_gamma.iter_mut().zip(g_beta.iter_mut()))
                .zip(gamma)
            {
                *gg += *dv * x;
                *gb += *dv;
                *dv *= gm;
            }
            layer_norm_input_grad(drow, xh, is);
        }
    }
    mm_at_b_replace(
        &mut grads[d.w..d.w + d.d_in * d.d_out],
        input,
        dy,
        rows,
        d.d_in,
        d.d_out,
    );
    let gb = &mut grads[d.b..d.b + d.d_out];
    for row in dy.chunks_exact(d.d_out) {
        gb.iter_mut().zip(row).for_each(|(g, v)| *g += v);
    }
    if let Some(dx) = dx {
        sized(dx, rows * d.d_in);
        mm_a_bt(
            dx,
            dy,
            &params[d.w..d.w + d.d_in * d.d_out],
            rows,
            d.d_out,
            d.d_in,
        );
    }
}
