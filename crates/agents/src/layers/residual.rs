//! The residual and multi-skip blocks of the CPU fast path's trunks ([`crate::nets::ResidualTrunk`] on
//! burn): after the input block `g = LN(Linear(x))` (an ordinary [`Block`] of the chain),
//! `x ← x + LN(W₁ relu(LN(W₀ relu(x))))` (+ `g` with the global skip) per block, then the
//! output block `LN(Linear(x))`, the embedding. Built from the same [`Block`] forward and
//! backward as the rest of the fast path.

use crate::host_ops::sized;
use crate::layers::dense::{block_backward, block_forward, Block, BlockCache};

/// A residual block: `first` (W₀, LN₀, ReLU) on `relu(x)`, `second` (W₁, LN₁) after it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ResidualBlock {
    pub(crate) first: Block,
    pub(crate) second: Block,
}

/// The residual part of a trunk, from the input block's output to the embedding.
#[derive(Debug, Clone)]
pub(crate) struct Residual {
    pub(crate) blocks: Vec<ResidualBlock>,
    /// The output Linear (and LayerNorm), no ReLU: its output is the embedding.
    pub(crate) output: Block,
    /// Add the input block's output `g` in every block (the multi-skip trunk).
    pub(crate) global_skip: bool,
}

/// A forward pass's values that backward needs; buffers reused from call to call.
#[derive(Debug, Clone, Default)]
pub(crate) struct ResidualCache {
    /// Per block: `relu(x)` (W₀'s input), the two blocks' caches, the block's output.
    pub(crate) relu_in: Vec<Vec<f32>>,
    pub(crate) first: Vec<BlockCache>,
    pub(crate) second: Vec<BlockCache>,
    pub(crate) out: Vec<Vec<f32>>,
    /// The output block's cache; its `out` is the embedding.
    pub(crate) output: BlockCache,
    /// Backward scratch.
    dh: Vec<f32>,
    dg: Vec<f32>,
    da: Vec<f32>,
    dr: Vec<f32>,
}

impl ResidualCache {
    /// Each block's post-ReLU hidden activation `relu(LN₀(W₀ relu(x)))`, `[rows, width]`.
    pub(crate) fn hidden(&self) -> impl Iterator<Item = &[f32]> {
        self.first.iter().map(|c| c.out.as_slice())
    }
}

impl Residual {
    /// Forward from `x` (`[rows, width]`, the input block's output `g`).
    #[inline(always)]
    pub(crate) fn forward(&self, params: &[f32], x: &[f32], rows: usize, c: &mut ResidualCache) {
        let n = self.blocks.len();
        c.relu_in.resize_with(n, Vec::new);
        c.first.resize_with(n, BlockCache::default);
        c.second.resize_with(n, BlockCache::default);
        c.out.resize_with(n, Vec::new);
        for (k, block) in self.blocks.iter().enumerate() {
            let (done, rest) = c.out.split_at_mut(k);
            let h: &[f32] = if k == 0 { x } else { &done[k - 1] };
            let r = &mut c.relu_in[k];
            r.clear();
            r.extend(h.iter().map(|v| v.max(0.0)));
            block_forward(params, r, rows, &block.first, &mut c.first[k]);
            block_forward(
                params,
                &c.first[k].out,
                rows,
                &block.second,
                &mut c.second[k],
            );
            let out = &mut rest[0];
            out.clear();
            let y = &c.second[k].out;
            if self.global_skip {
                out.extend(h.iter().zip(y).zip(x).map(|((h, y), g)| h + y + g));
            } else {
                out.extend(h.iter().zip(y).map(|(h, y)| h + y));
            }
        }
        let last: &[f32] = c.out.last().map_or(x, |v| v.as_slice());
        block_forward(params, last, rows, &self.output, &mut c.output);
    }

    /// Backward: `dx` holds ∂L/∂embedding on entry and ∂L/∂x (the input block's output) on
    /// return. Weight gradients are written whole, the rest added to `grads`.
    #[inline(always)]
    pub(crate) fn backward(
        &self,
        params: &[f32],
        grads: &mut [f32],
        x: &[f32],
        c: &mut ResidualCache,
        dx: &mut Vec<f32>,
    ) {
        let last: &[f32] = c.out.last().map_or(x, |v| v.as_slice());
        block_backward(
            params,
            grads,
            &self.output,
            &c.output,
            last,
            dx,
            Some(&mut c.dh),
        );
        if self.global_skip {
            c.dg.clear();
            c.dg.resize(c.dh.len(), 0.0);
        }
        for (k, block) in self.blocks.iter().enumerate().rev() {
            // c.dh is ∂L/∂(this block's output).
            if self.global_skip {
                c.dg.iter_mut().zip(&c.dh).for_each(|(g, d)| *g += d);
            }
            sized(&mut c.da, c.dh.len());
            c.da.copy_from_slice(&c.dh);
            block_backward(
                params,
                grads,
                &block.second,
                &c.second[k],
                &c.first[k].out,
                &mut c.da,
                Some(&mut c.dr),
            );
            std::mem::swap(&mut c.da, &mut c.dr);
            block_backward(
                params,
                grads,
                &block.first,
                &c.first[k],
                &c.relu_in[k],
                &mut c.da,
                Some(&mut c.dr),
            );
            // Through relu(x) and the identity path.
            for ((d, r), h) in c.dh.iter_mut().zip(&c.dr).zip(&c.relu_in[k]) {
                if *h > 0.0 {
                    *d += r;
                }
            }
        }
        if self.global_skip {
            c.dh.iter_mut().zip(&c.dg).for_each(|(d, g)| *d += g);
        }
        std::mem::swap(dx, &mut c.dh);
    }
}
