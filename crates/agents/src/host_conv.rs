//! The Nature CNN (docs/algorithms.md §4) on the CPU fast path: Conv(32, 8, s4) → Conv(64, 4, s2) →
//! Conv(64, 3, s1), valid padding, each followed by LayerNorm over (C, H, W) when the network
//! has it (PQN; PPO's has not) and ReLU, on raw frames times `input_scale`; the output
//! flattened channel-major as burn's `[B, C, H, W] → [B, C·H·W]` reshape, so the trunk's first
//! Linear reads the same weights (and LayerNorm's γ, β the same CHW order).
//!
//! Each convolution is a matmul over patches cut out by the host (im2col) and its input
//! gradient a matmul followed by the scatter-add of the patches (col2im). Activations are kept
//! position-major with channels last (`[B·H·W, C]`), so the second and third layers cut their
//! patches as runs of C contiguous channels; their weights are permuted into that order
//! (`[out, kh, kw, in]`) on each pass and their gradients permuted back to burn's
//! `[out, in, kh, kw]`. The first layer reads the CHW frames in burn's own order. The parameters
//! are burn's `Conv2d` weights and biases in the network's flat vector, so checkpoints and
//! optimizers do not care which path ran (a test holds it to burn's autodiff).

use rayon::prelude::*;

use crate::host_ops::{mm, mm_a_bt, mm_at_b, par_add_row_sums, sized};
use crate::layers::conv::{
    add_from_patch_order, im2col_chw, par_col2im, par_im2col, permute_to_patch_order, ConvGeometry,
};
use crate::layers::norm::{chw_to_hwc, map_layer_norm_relu, par_map_layer_norm_backward};
use crate::params::ParamIndex;
use crate::spec::ConvSpec;

#[derive(Debug, Clone, Copy)]
struct ConvLayer {
    /// Offsets of the weight `[out, in, k, k]` and bias `[out]` in the flat vector.
    w: usize,
    b: usize,
    geometry: ConvGeometry,
    c_out: usize,
    /// Offsets of LayerNorm's γ and β (`[C·H·W]`, CHW order) when the layer has one.
    norm: Option<(usize, usize)>,
}

impl ConvLayer {
    /// Values per patch.
    fn patch(&self) -> usize {
        self.geometry.patch()
    }

    /// Output positions per sample.
    fn positions(&self) -> usize {
        self.geometry.positions()
    }
}

/// The CNN's structure as offsets into the flat parameter vector.
#[derive(Debug, Clone)]
pub struct HostNatureCnn {
    layers: [ConvLayer; 3],
    scale: f32,
}

/// What one pass keeps for backward; buffers are reused from call to call.
#[derive(Debug, Clone, Default)]
pub struct CnnPass {
    /// Patches of each layer's input, `[B·positions, patch]`.
    patches: [Vec<f32>; 3],
    /// Post-ReLU outputs of each layer, `[B·positions, out]`.
    outs: [Vec<f32>; 3],
    /// With LayerNorm: the normalised pre-activations x̂ and 1/σ per sample.
    xhat: [Vec<f32>; 3],
    inv_std: [Vec<f32>; 3],
    /// With LayerNorm: γ and β in the maps' HWC order, as this pass read them.
    gamma_hwc: [Vec<f32>; 3],
    beta_hwc: [Vec<f32>; 3],
    /// Layers 2 and 3's weights in patch order `[out, kh, kw, in]` (index 0 unused).
    permuted: [Vec<f32>; 3],
    /// `[B, C·H·W]` features (post-ReLU, channel-major): the trunk's input.
    pub features: Vec<f32>,
    batch: usize,
    // Backward scratch, one buffer per layer: a buffer that changed size would be cleared
    // and zero-filled on every pass.
    /// ∂L/∂(each layer's output), `[B·positions, out]`.
    dy: [Vec<f32>; 3],
    /// ∂L/∂(each layer's patches), `[B·positions, patch]` (index 0 unused).
    dpatch: [Vec<f32>; 3],
    dweight: Vec<f32>,
    norm_scratch: Vec<f32>,
}

impl HostNatureCnn {
    /// The CNN of a [`crate::spec::EncoderSpec::Nature`] (three convolutions, checked by
    /// [`crate::spec::NetworkSpec::check_agent`]), its parameters found by path in `index`.
    pub(crate) fn from_spec(
        input_scale: f64,
        convs: &[ConvSpec],
        index: &mut ParamIndex<'_>,
    ) -> Result<Self, String> {
        let mut layers = Vec::new();
        for spec in convs {
            let [c, _, _] = spec.input;
            let (k, out) = (spec.kernel, spec.c_out);
            let geometry = spec.geometry()?;
            let norm = match &spec.norm {
                Some(n) => Some((
                    index.offset(&n.gamma, &[n.width])?,
                    index.offset(&n.beta, &[n.width])?,
                )),
                None => None,
            };
            layers.push(ConvLayer {
                w: index.offset(&spec.weight, &[out, c, k, k])?,
                b: index.offset(&spec.bias, &[out])?,
                geometry,
                c_out: out,
                norm,
            });
        }
        let layers: [ConvLayer; 3] = layers
            .try_into()
            .map_err(|_| "the Nature CNN has three convolutions".to_string())?;
        Ok(Self {
            layers,
            scale: input_scale as f32,
        })
    }

    /// Width of the flattened output (3 136 for 84 × 84 frames).
    pub fn output_size(&self) -> usize {
        let l = self.layers[2];
        l.c_out * l.positions()
    }

    /// Forward pass of `batch` CHW frames into `pass` (`pass.features` is the output).
    /// Each layer's post-ReLU output of the last `forward` into `pass`, as
    /// (`[batch·positions, channels]` values, channels).
    pub fn layer_outputs<'a>(&self, pass: &'a CnnPass) -> Vec<(&'a [f32], usize)> {
        self.layers
            .iter()
            .zip(&pass.outs)
            .map(|(layer, out)| {
                (
                    &out[..pass.batch * layer.positions() * layer.c_out],
                    layer.c_out,
                )
            })
            .collect()
    }

    pub fn forward(&self, params: &[f32], obs: &[f32], batch: usize, pass: &mut CnnPass) {
        pass.batch = batch;
        for (li, l) in self.layers.iter().enumerate() {
            let rows = batch * l.positions();
            let mut patches = std::mem::take(&mut pass.patches[li]);
            sized(&mut patches, rows * l.patch());
            if li == 0 {
                im2col_chw(obs, &l.geometry, self.scale, &mut patches);
            } else {
                par_im2col(&pass.outs[li - 1], batch, &l.geometry, &mut patches);
                permute_to_patch_order(
                    &params[l.w..l.w + l.c_out * l.patch()],
                    &l.geometry,
                    &mut pass.permuted[li],
                );
            }
            let weight: &[f32] = if li == 0 {
                &params[l.w..l.w + l.c_out * l.patch()]
            } else {
                &pass.permuted[li]
            };
            let out = &mut pass.outs[li];
            sized(out, rows * l.c_out);
            mm_a_bt(out, &patches, weight, rows, l.patch(), l.c_out);
            let bias = &params[l.b..l.b + l.c_out];
            match l.norm {
                None => out.par_chunks_mut(l.c_out * 64).for_each(|block| {
                    for row in block.chunks_exact_mut(l.c_out) {
                        for (v, b) in row.iter_mut().zip(bias) {
                            *v = (*v + b).max(0.0);
                        }
                    }
                }),
                Some((g, bt)) => {
                    let n = l.positions() * l.c_out;
                    let (gamma, beta) = (&mut pass.gamma_hwc[li], &mut pass.beta_hwc[li]);
                    sized(gamma, n);
                    sized(beta, n);
                    chw_to_hwc(&params[g..g + n], l.c_out, l.positions(), gamma);
                    chw_to_hwc(&params[bt..bt + n], l.c_out, l.positions(), beta);
                    let (gamma, beta) = (&pass.gamma_hwc[li], &pass.beta_hwc[li]);
                    let xhat = &mut pass.xhat[li];
                    sized(xhat, rows * l.c_out);
                    let inv_std = &mut pass.inv_std[li];
                    sized(inv_std, batch);
                    out.par_chunks_mut(n)
                        .zip(xhat.par_chunks_mut(n))
                        .zip(inv_std.par_iter_mut())
                        .for_each(|((o, xh), is)| {
                            *is = map_layer_norm_relu(o, xh, bias, gamma, beta);
                        });
                }
            }
            pass.patches[li] = patches;
        }
        // [B·P, C] → [B, C·P].
        let last = self.layers[2];
        let (p, c) = (last.positions(), last.c_out);
        sized(&mut pass.features, batch * p * c);
        pass.features
            .par_chunks_exact_mut(p * c)
            .zip(pass.outs[2].par_chunks_exact(p * c))
            .for_each(|(dst, src)| {
                for (pos, row) in src.chunks_exact(c).enumerate() {
                    for (ch, &v) in row.iter().enumerate() {
                        dst[ch * p + pos] = v;
                    }
                }
            });
    }

    /// Gradients of the CNN's parameters from `dfeatures = ∂L/∂features` (`[B, C·H·W]`),
    /// added into `grads`. `pass` is the forward pass of the same batch, which holds the
    /// parameters the backward reads (the permuted weights, γ in HWC order).
    pub fn backward(&self, pass: &mut CnnPass, dfeatures: &[f32], grads: &mut [f32]) {
        let batch = pass.batch;
        let last = self.layers[2];
        let (p, c) = (last.positions(), last.c_out);
        // [B, C·P] → [B·P, C], through the last ReLU.
        let mut dys = std::mem::take(&mut pass.dy);
        let mut dpatches = std::mem::take(&mut pass.dpatch);
        let dy = &mut dys[2];
        sized(dy, batch * p * c);
        dy.par_chunks_exact_mut(p * c)
            .zip(dfeatures.par_chunks_exact(p * c))
            .zip(pass.outs[2].par_chunks_exact(p * c))
            .for_each(|((dst, src), out)| {
                for (pos, (drow, orow)) in
                    dst.chunks_exact_mut(c).zip(out.chunks_exact(c)).enumerate()
                {
                    for (ch, (d, &o)) in drow.iter_mut().zip(orow).enumerate() {
                        *d = if o > 0.0 { src[ch * p + pos] } else { 0.0 };
                    }
                }
            });
        let mut dweight = std::mem::take(&mut pass.dweight);
        for li in (0..3).rev() {
            let l = self.layers[li];
            let rows = batch * l.positions();
            let (below, here) = dys.split_at_mut(li);
            let dy = &mut here[0];
            if let Some((g, bt)) = l.norm {
                // dy is ∂L/∂(γ x̂ + β): into ∂γ, ∂β and ∂L/∂(pre-norm).
                let n = l.positions() * l.c_out;
                let (head, tail) = grads.split_at_mut(bt);
                let (g_gamma, g_beta) = (&mut head[g..g + n], &mut tail[..n]);
                par_map_layer_norm_backward(
                    dy,
                    &pass.xhat[li],
                    &pass.inv_std[li],
                    &pass.gamma_hwc[li],
                    g_gamma,
                    g_beta,
                    l.c_out,
                    l.positions(),
                    &mut pass.norm_scratch,
                );
            }
            par_add_row_sums(&mut grads[l.b..l.b + l.c_out], dy);
            // ∂W (patch order) = dYᵀ · patches: [out, patch].
            sized(&mut dweight, l.c_out * l.patch());
            dweight.iter_mut().for_each(|v| *v = 0.0);
            mm_at_b(
                &mut dweight,
                dy,
                &pass.patches[li],
                rows,
                l.c_out,
                l.patch(),
            );
            let gw = &mut grads[l.w..l.w + l.c_out * l.patch()];
            if li == 0 {
                gw.iter_mut().zip(&dweight).for_each(|(g, d)| *g += d);
                break;
            }
            add_from_patch_order(&dweight, &l.geometry, gw);
            // ∂patches = dY · W: [rows, patch], then scattered back onto the input grid and
            // through the ReLU of the layer below.
            let dpatch = &mut dpatches[li];
            sized(dpatch, rows * l.patch());
            mm(dpatch, dy, &pass.permuted[li], rows, l.c_out, l.patch());
            let out_below = &pass.outs[li - 1];
            let dy = &mut below[li - 1];
            sized(dy, out_below.len());
            par_col2im(dpatch, batch, &l.geometry, dy);
            dy.par_chunks_mut(1 << 14)
                .zip(out_below.par_chunks(1 << 14))
                .for_each(|(d, o)| {
                    d.iter_mut().zip(o).for_each(|(d, &o)| {
                        if o <= 0.0 {
                            *d = 0.0;
                        }
                    })
                });
        }
        pass.dy = dys;
        pass.dpatch = dpatches;
        pass.dweight = dweight;
    }
}
