//! A CPU fast path for Q-networks built only of Linear, LayerNorm and ReLU: the classic
//! control MLP and the MinAtar network (whose 3×3 convolution is a Linear over host-cut
//! patches, see [`crate::encoders`]).
//!
//! Why: on these small networks burn-flex spends most of a training step outside the
//! arithmetic. Measured here (2 cores, release): LayerNorm forward + backward on the MinAtar
//! conv output (12 800 × 16) takes 5.1 ms through autodiff, and a 128 × 1600 × 128 matmul
//! 0.97 ms, where faer's matmul takes 0.62 ms and a hand-written LayerNorm a few tens of µs.
//! The fast path computes forward and backward by hand on the same flat parameter vector
//! (same layout, same initialisation: the burn [`QNetwork`](crate::QNetwork) is built first
//! and flattened), so checkpoints and optimizers do not care which path ran. A test checks
//! its outputs and gradients against burn's autodiff on the same parameters.
//!
//! Only SIGReg (or no regularizer) is supported here, through its analytic gradient
//! ([`isorl_geometry::SigReg::evaluate_fast`]); other regularizers use the burn path.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use crate::encoders::{unfold_3x3, InputLayout};
use crate::params::ParamLayout;
use crate::torso::NetworkConfig;

/// LayerNorm's ε (burn's default, as the burn path uses).
const LN_EPS: f32 = 1e-5;

#[derive(Debug, Clone, Copy)]
struct Dense {
    w: usize,
    b: usize,
    d_in: usize,
    d_out: usize,
}

#[derive(Debug, Clone, Copy)]
struct Norm {
    gamma: usize,
    beta: usize,
}

#[derive(Debug, Clone, Copy)]
struct Block {
    dense: Dense,
    norm: Option<Norm>,
    /// ReLU after the (normed) output; the trunk's last block has none (it is the embedding).
    relu: bool,
    /// Rows of this block's output that form one row of the next block's input (the conv
    /// block: H·W positions per observation), 1 otherwise.
    merge: usize,
}

/// The network's structure as offsets into the flat parameter vector.
#[derive(Debug, Clone)]
pub struct HostQNet {
    layout: InputLayout,
    blocks: Vec<Block>,
    head: Dense,
    actions: usize,
}

/// What the backward pass needs of one block.
#[derive(Debug, Clone, Default)]
struct BlockCache {
    /// Input rows × d_in.
    input: Vec<f32>,
    /// Normalised pre-activations x̂ (with LN) or pre-activations (without).
    xhat: Vec<f32>,
    /// 1/σ per row (with LN).
    inv_std: Vec<f32>,
    /// Output after norm and ReLU.
    out: Vec<f32>,
    rows: usize,
}

/// A forward pass: Q values, the embedding, and the caches for backward.
#[derive(Debug, Clone, Default)]
pub struct HostForward {
    /// `[batch, actions]`.
    pub q: Vec<f32>,
    /// `[batch, width]`, the trunk output before the head's ReLU.
    pub embedding: Vec<f32>,
    caches: Vec<BlockCache>,
    batch: usize,
}

impl HostForward {
    /// Post-ReLU activations of the encoder block (`[batch·H·W, channels]`) if there is one.
    pub fn encoder_activations(&self, net: &HostQNet) -> Option<(&[f32], usize, usize)> {
        match net.layout {
            InputLayout::Grid { .. } => {
                let c = &self.caches[0];
                Some((&c.out, c.rows, net.blocks[0].dense.d_out))
            }
            _ => None,
        }
    }

    /// Post-ReLU trunk activations per layer (the last is relu(embedding)), `(data, rows, cols)`.
    pub fn trunk_activations(&self, net: &HostQNet) -> Vec<(Vec<f32>, usize, usize)> {
        let first = usize::from(matches!(net.layout, InputLayout::Grid { .. }));
        let mut out: Vec<(Vec<f32>, usize, usize)> = self.caches[first..]
            .iter()
            .zip(&net.blocks[first..])
            .map(|(c, b)| (c.out.clone(), c.rows, b.dense.d_out))
            .collect();
        if let Some(last) = out.last_mut() {
            last.0.iter_mut().for_each(|x| *x = x.max(0.0));
        }
        out
    }
}

/// Row-major `[rows, cols]` views for faer.
fn view(data: &[f32], rows: usize, cols: usize) -> MatRef<'_, f32> {
    MatRef::from_row_major_slice(data, rows, cols)
}

fn view_mut(data: &mut [f32], rows: usize, cols: usize) -> MatMut<'_, f32> {
    MatMut::from_row_major_slice_mut(data, rows, cols)
}

fn par(_rows: usize, _inner: usize, _cols: usize) -> Par {
    // Single-threaded: measured on this 2-core machine, a whole PQN MinAtar run is faster
    // this way (8.0k vs 7.2k steps/s) than with faer's rayon split of the larger products,
    // whose hand-offs cost more than they save at these sizes.
    Par::Seq
}

/// `out = a · b` with a `[m, k]`, b `[k, n]`, all row-major.
fn mm(out: &mut [f32], a: &[f32], b: &[f32], m: usize, k: usize, n: usize) {
    matmul(
        view_mut(out, m, n),
        Accum::Replace,
        view(a, m, k),
        view(b, k, n),
        1.0f32,
        par(m, k, n),
    );
}

/// `out += aᵀ · b` with a `[m, k]`, b `[m, n]`, out `[k, n]`.
fn mm_at_b(out: &mut [f32], a: &[f32], b: &[f32], m: usize, k: usize, n: usize) {
    matmul(
        view_mut(out, k, n),
        Accum::Add,
        view(a, m, k).transpose(),
        view(b, m, n),
        1.0f32,
        par(m, k, n),
    );
}

/// `out = a · bᵀ` with a `[m, n]`, b `[k, n]`, out `[m, k]`.
fn mm_a_bt(out: &mut [f32], a: &[f32], b: &[f32], m: usize, n: usize, k: usize) {
    matmul(
        view_mut(out, m, k),
        Accum::Replace,
        view(a, m, n),
        view(b, k, n).transpose(),
        1.0f32,
        par(m, n, k),
    );
}

impl HostQNet {
    /// The fast path for `config` on `layout`, or `None` when the network has parts it does
    /// not implement (the Atari CNN). `params` must be the burn network's layout.
    pub fn new(
        config: &NetworkConfig,
        layout: InputLayout,
        actions: usize,
        params: &ParamLayout,
    ) -> Option<Self> {
        let mut slot = 0usize;
        let mut take = |shape: &[usize]| -> Option<usize> {
            let s = params.slots.get(slot)?;
            if s.shape != shape {
                return None;
            }
            slot += 1;
            Some(s.offset)
        };
        let mut blocks = Vec::new();
        let (d_in, merge) = match layout {
            InputLayout::Flat { size } => (size, 0),
            InputLayout::Grid {
                height,
                width,
                channels,
            } => {
                let c = config.conv_channels;
                let dense = Dense {
                    w: take(&[9 * channels, c])?,
                    b: take(&[c])?,
                    d_in: 9 * channels,
                    d_out: c,
                };
                let norm = if config.layer_norm {
                    Some(Norm {
                        gamma: take(&[c])?,
                        beta: take(&[c])?,
                    })
                } else {
                    None
                };
                blocks.push(Block {
                    dense,
                    norm,
                    relu: true,
                    merge: height * width,
                });
                (height * width * c, height * width)
            }
            InputLayout::Image { .. } => return None,
        };
        let _ = merge;
        // Trunk: all Linear layers, then all LayerNorms (the module's field order).
        let mut dense = Vec::new();
        for i in 0..config.layers {
            let din = if i == 0 { d_in } else { config.width };
            dense.push(Dense {
                w: take(&[din, config.width])?,
                b: take(&[config.width])?,
                d_in: din,
                d_out: config.width,
            });
        }
        let mut norms = Vec::new();
        if config.layer_norm {
            for _ in 0..config.layers {
                norms.push(Norm {
                    gamma: take(&[config.width])?,
                    beta: take(&[config.width])?,
                });
            }
        }
        for (i, d) in dense.into_iter().enumerate() {
            blocks.push(Block {
                dense: d,
                norm: norms.get(i).copied(),
                relu: i + 1 < config.layers,
                merge: 1,
            });
        }
        let head = Dense {
            w: take(&[config.width, actions])?,
            b: take(&[actions])?,
            d_in: config.width,
            d_out: actions,
        };
        if slot != params.slots.len() {
            return None;
        }
        Some(Self {
            layout,
            blocks,
            head,
            actions,
        })
    }

    /// The first block's input rows for `batch` observations.
    fn input(&self, obs: &[f32], batch: usize) -> (Vec<f32>, usize) {
        match self.layout {
            InputLayout::Flat { .. } => (obs.to_vec(), batch),
            InputLayout::Grid {
                height,
                width,
                channels,
            } => (
                unfold_3x3(obs, batch, height, width, channels),
                batch * height * width,
            ),
            InputLayout::Image { .. } => unreachable!("no fast path for images"),
        }
    }

    /// Forward pass of `batch` observations on `params`.
    pub fn forward(&self, params: &[f32], obs: &[f32], batch: usize) -> HostForward {
        let (mut x, mut rows) = self.input(obs, batch);
        let mut caches = Vec::with_capacity(self.blocks.len());
        for block in &self.blocks {
            let d = block.dense;
            let mut y = vec![0.0f32; rows * d.d_out];
            mm(
                &mut y,
                &x,
                &params[d.w..d.w + d.d_in * d.d_out],
                rows,
                d.d_in,
                d.d_out,
            );
            let bias = &params[d.b..d.b + d.d_out];
            for row in y.chunks_mut(d.d_out) {
                row.iter_mut().zip(bias).for_each(|(v, b)| *v += b);
            }
            let mut inv_std = Vec::new();
            let mut out = y.clone();
            if let Some(n) = block.norm {
                let (gamma, beta) = (
                    &params[n.gamma..n.gamma + d.d_out],
                    &params[n.beta..n.beta + d.d_out],
                );
                inv_std = vec![0.0f32; rows];
                for (r, (yrow, orow)) in y
                    .chunks_mut(d.d_out)
                    .zip(out.chunks_mut(d.d_out))
                    .enumerate()
                {
                    let mean = yrow.iter().sum::<f32>() / d.d_out as f32;
                    let var =
                        yrow.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / d.d_out as f32;
                    let is = 1.0 / (var + LN_EPS).sqrt();
                    inv_std[r] = is;
                    for j in 0..d.d_out {
                        let xh = (yrow[j] - mean) * is;
                        yrow[j] = xh;
                        orow[j] = gamma[j] * xh + beta[j];
                    }
                }
            }
            if block.relu {
                out.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            let next_rows = rows / block.merge;
            caches.push(BlockCache {
                input: std::mem::take(&mut x),
                xhat: y,
                inv_std,
                out: out.clone(),
                rows,
            });
            x = out;
            rows = next_rows;
        }
        // x is the embedding [batch, width]; the head sees relu(embedding).
        let embedding = x;
        let h: Vec<f32> = embedding.iter().map(|v| v.max(0.0)).collect();
        let hd = self.head;
        let mut q = vec![0.0f32; batch * self.actions];
        mm(
            &mut q,
            &h,
            &params[hd.w..hd.w + hd.d_in * hd.d_out],
            batch,
            hd.d_in,
            hd.d_out,
        );
        let bias = &params[hd.b..hd.b + hd.d_out];
        for row in q.chunks_mut(self.actions) {
            row.iter_mut().zip(bias).for_each(|(v, b)| *v += b);
        }
        HostForward {
            q,
            embedding,
            caches,
            batch,
        }
    }

    /// Gradients of a loss with `dq = ∂L/∂Q` (`[batch, actions]`) and `dembedding = ∂L/∂z`
    /// (added at the embedding, e.g. the regularizer's), written into `grads` (zeroed first).
    pub fn backward(
        &self,
        params: &[f32],
        fwd: &HostForward,
        dq: &[f32],
        dembedding: Option<&[f32]>,
        grads: &mut [f32],
    ) {
        grads.iter_mut().for_each(|g| *g = 0.0);
        let batch = fwd.batch;
        let hd = self.head;
        let h: Vec<f32> = fwd.embedding.iter().map(|v| v.max(0.0)).collect();
        mm_at_b(
            &mut grads[hd.w..hd.w + hd.d_in * hd.d_out],
            &h,
            dq,
            batch,
            hd.d_in,
            hd.d_out,
        );
        for row in dq.chunks(hd.d_out) {
            grads[hd.b..hd.b + hd.d_out]
                .iter_mut()
                .zip(row)
                .for_each(|(g, d)| *g += d);
        }
        // ∂L/∂embedding: through the head's ReLU, plus the direct term.
        let mut dx = vec![0.0f32; batch * hd.d_in];
        mm_a_bt(
            &mut dx,
            dq,
            &params[hd.w..hd.w + hd.d_in * hd.d_out],
            batch,
            hd.d_out,
            hd.d_in,
        );
        for (g, z) in dx.iter_mut().zip(&fwd.embedding) {
            if *z <= 0.0 {
                *g = 0.0;
            }
        }
        if let Some(dz) = dembedding {
            dx.iter_mut().zip(dz).for_each(|(g, d)| *g += d);
        }
        for (bi, block) in self.blocks.iter().enumerate().rev() {
            let c = &fwd.caches[bi];
            let d = block.dense;
            let rows = c.rows;
            // dx arrives as [rows / merge... ] = the same memory as [rows, d_out].
            let mut dy = dx;
            if block.relu {
                for (g, o) in dy.iter_mut().zip(&c.out) {
                    if *o <= 0.0 {
                        *g = 0.0;
                    }
                }
            }
            if let Some(n) = block.norm {
                let gamma = params[n.gamma..n.gamma + d.d_out].to_vec();
                let (left, right) = grads.split_at_mut(n.beta.max(n.gamma));
                let (g_gamma, g_beta) = if n.gamma < n.beta {
                    (&mut left[n.gamma..n.gamma + d.d_out], &mut right[..d.d_out])
                } else {
                    (&mut right[..d.d_out], &mut left[n.beta..n.beta + d.d_out])
                };
                let inv_n = 1.0 / d.d_out as f32;
                for (r, drow) in dy.chunks_mut(d.d_out).enumerate() {
                    let xh = &c.xhat[r * d.d_out..(r + 1) * d.d_out];
                    let mut mean_dxh = 0.0f32;
                    let mut mean_dxh_xh = 0.0f32;
                    for j in 0..d.d_out {
                        g_gamma[j] += drow[j] * xh[j];
                        g_beta[j] += drow[j];
                        let dxh = drow[j] * gamma[j];
                        mean_dxh += dxh;
                        mean_dxh_xh += dxh * xh[j];
                    }
                    mean_dxh *= inv_n;
                    mean_dxh_xh *= inv_n;
                    let is = c.inv_std[r];
                    for j in 0..d.d_out {
                        let dxh = drow[j] * gamma[j];
                        drow[j] = is * (dxh - mean_dxh - xh[j] * mean_dxh_xh);
                    }
                }
            }
            mm_at_b(
                &mut grads[d.w..d.w + d.d_in * d.d_out],
                &c.input,
                &dy,
                rows,
                d.d_in,
                d.d_out,
            );
            for row in dy.chunks(d.d_out) {
                grads[d.b..d.b + d.d_out]
                    .iter_mut()
                    .zip(row)
                    .for_each(|(g, v)| *g += v);
            }
            if bi == 0 {
                break;
            }
            let mut dprev = vec![0.0f32; rows * d.d_in];
            mm_a_bt(
                &mut dprev,
                &dy,
                &params[d.w..d.w + d.d_in * d.d_out],
                rows,
                d.d_out,
                d.d_in,
            );
            dx = dprev;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params;
    use crate::torso::QNetwork;
    use burn::tensor::{Device, Tensor, TensorData};
    use isorl_geometry::BuiltRegularizer;

    /// Host forward and backward equal burn's autodiff on the same (perturbed) parameters.
    fn agree(config: NetworkConfig, layout: InputLayout, actions: usize, batch: usize) {
        let device = Device::flex().autodiff();
        device.seed(3);
        let net = QNetwork::new(&config, layout, actions, &device);
        let (mut flat, playout) = params::flatten(&net);
        // Perturb so LayerNorm's γ, β and the biases are not their trivial init.
        for (i, v) in flat.iter_mut().enumerate() {
            *v += 0.05 * (((i * 7919) % 17) as f32 / 17.0 - 0.5);
        }
        let net = params::load(net, &flat, &playout);
        let host = HostQNet::new(&config, layout, actions, &playout).expect("a fast path");
        let obs: Vec<f32> = (0..batch * layout.obs_size())
            .map(|i| ((i * 31) % 7) as f32 / 7.0 - 0.2)
            .collect();
        let fwd = host.forward(&flat, &obs, batch);
        let out = net.forward(
            layout.prepare(&obs, batch, &device),
            &BuiltRegularizer::None,
        );
        let q_burn: Vec<f32> = out.q.clone().into_data().try_to_vec().unwrap();
        for (a, b) in fwd.q.iter().zip(&q_burn) {
            assert!((a - b).abs() < 1e-4 * (1.0 + b.abs()), "Q {a} vs {b}");
        }
        // Loss: Σ c ⊙ Q + Σ e ⊙ embedding with fixed coefficient tensors.
        let cq: Vec<f32> = (0..batch * actions)
            .map(|i| (i % 5) as f32 * 0.1 - 0.2)
            .collect();
        let width = config.width;
        let ce: Vec<f32> = (0..batch * width)
            .map(|i| (i % 3) as f32 * 0.01 - 0.01)
            .collect();
        let loss = (out.q
            * Tensor::<2>::from_data(TensorData::new(cq.clone(), [batch, actions]), &device))
        .sum()
            + (out.torso.embedding
                * Tensor::<2>::from_data(TensorData::new(ce.clone(), [batch, width]), &device))
            .sum();
        let g_burn = params::flatten_grads(&net, &loss.backward());
        let mut g_host = vec![0.0f32; flat.len()];
        host.backward(&flat, &fwd, &cq, Some(&ce), &mut g_host);
        let scale = g_burn.iter().fold(0.0f32, |m, g| m.max(g.abs()));
        for (slot, s) in playout.slots.iter().enumerate() {
            for k in s.offset..s.offset + s.len() {
                assert!(
                    (g_host[k] - g_burn[k]).abs() <= 2e-3 * scale + 1e-5,
                    "slot {slot} {} index {}: host {} burn {}",
                    s.name,
                    k - s.offset,
                    g_host[k],
                    g_burn[k]
                );
            }
        }
    }

    #[test]
    fn the_mlp_fast_path_matches_burn_autodiff() {
        let config = NetworkConfig {
            layers: 2,
            width: 16,
            layer_norm: true,
            ..Default::default()
        };
        agree(config, InputLayout::Flat { size: 4 }, 3, 8);
    }

    #[test]
    fn the_mlp_fast_path_without_layer_norm_matches_burn_autodiff() {
        let config = NetworkConfig {
            layers: 3,
            width: 12,
            layer_norm: false,
            ..Default::default()
        };
        agree(config, InputLayout::Flat { size: 5 }, 2, 6);
    }

    #[test]
    fn the_minatar_fast_path_matches_burn_autodiff() {
        let config = NetworkConfig {
            conv_channels: 4,
            layers: 1,
            width: 8,
            layer_norm: true,
            ..Default::default()
        };
        agree(
            config,
            InputLayout::Grid {
                height: 5,
                width: 4,
                channels: 3,
            },
            6,
            3,
        );
    }
}
