//! A CPU fast path for Q-networks built of the layer library's Dense blocks (Linear →
//! optional LayerNorm → optional ReLU, `crate::layers`): the classic control MLP, the residual
//! trunks (`crate::layers`' residual blocks) and the MinAtar network (whose 3×3 convolution is a Dense block
//! over host-cut patches, see [`crate::encoders`]), plus the Nature CNN in front of the trunk
//! ([`crate::host_conv`]).
//!
//! Why: on these small networks burn-flex spends most of a training step outside the
//! arithmetic (LayerNorm through autodiff costs about a hundred times the hand-written one;
//! docs/results/fast-path-notes.md).
//! The network's structure is a [`NetworkSpec`]; the fast path computes forward and backward
//! by hand on the flat parameter vector of the burn [`QNetwork`](crate::QNetwork) built from
//! the same spec (same layout, same initialisation: that module is built first and
//! flattened), each parameter found by its name, so checkpoints and optimizers do not care
//! which path ran. A test checks
//! its outputs and gradients against burn's autodiff on the same parameters.
//!
//! Regularizers act through [`crate::host_regularizer`] (their analytic gradients enter
//! [`HostQNet::backward`] as an [`EmbeddingGrad`]); the simplicial embedding, a layer, is
//! part of the network here ([`HostQNet::with_simplicial`]).

use crate::encoders::{unfold_grid_into, InputLayout};
use crate::host_conv::{CnnPass, HostNatureCnn};
use crate::host_head;
use crate::host_ops::{mm, mm_a_bt, mm_at_b, sized, zero};
use crate::host_regularizer::WeightSlot;
use crate::layers::dense::{block_backward, block_forward, Block, BlockCache, Dense};
use crate::layers::residual::{Residual, ResidualBlock, ResidualCache};
use crate::params::{ParamIndex, ParamLayout};
use crate::spec::{EncoderSpec, NetworkSpec, TrunkSpec};
use crate::torso::NetworkConfig;
use isorl_geometry::regularizers::SimplicialEmbedding;
use isorl_geometry::{lanes, FastScratch};

/// The network's structure as offsets into the flat parameter vector.
#[derive(Debug, Clone)]
pub struct HostQNet {
    layout: InputLayout,
    /// The Nature CNN in front of the trunk (Atari frames, no LayerNorm).
    pub(crate) cnn: Option<HostNatureCnn>,
    /// The chain from the input: the MinAtar grid convolution, then the MLP trunk's layers
    /// (or a residual trunk's input block).
    pub(crate) blocks: Vec<Block>,
    /// A residual or multi-skip trunk's blocks and output layer, after the chain.
    pub(crate) residual: Option<Residual>,
    pub(crate) head: Dense,
    actions: usize,
    /// The parameter ranges `backward` overwrites whole (the blocks' weight matrices, each
    /// written by one matmul), sorted; everything else is accumulated into, so zeroed first.
    /// Why: zeroing the whole gradient every step is a pass over all parameters.
    overwritten: Vec<(usize, usize)>,
    /// The simplicial embedding between the trunk and the head, when the run uses it.
    pub(crate) simplicial: Option<SimplicialEmbedding>,
    /// The trunk's weight matrices (see [`HostQNet::trunk_weights`]).
    trunk_weights: Vec<WeightSlot>,
}

/// A regularizer's term of ∂L/∂embedding, added by [`HostQNet::backward`] to the head's.
#[derive(Debug, Clone, Copy)]
pub enum EmbeddingGrad<'a> {
    /// A B × D gradient.
    Dense(&'a [f32]),
    /// SIGReg's gradient still as the slopes of its projections (after
    /// [`isorl_geometry::SigReg::evaluate_fast_slopes_into`]): the back-projection `ds Aᵀ` is
    /// accumulated straight into ∂L/∂embedding, one B × D buffer pass fewer.
    SigReg {
        /// The evaluation's buffers.
        scratch: &'a FastScratch,
        /// The directions it used, D × K.
        directions: &'a [f32],
    },
}

/// Post-ReLU output of one convolution: `batch × positions` rows, sample-major, of
/// `channels` values (channels last, whichever layout the network computes in).
#[derive(Debug, Clone, Copy)]
pub struct ConvActivations<'a> {
    /// `[batch·positions, channels]`.
    pub data: &'a [f32],
    /// Samples.
    pub batch: usize,
    /// Channels.
    pub channels: usize,
}

/// A forward pass: Q values, the embedding, and the caches for backward. Keep one and pass
/// it to [`HostQNet::forward_into`] again: its buffers are reused, so a training step
/// allocates nothing.
#[derive(Debug, Clone, Default)]
pub struct HostForward {
    /// `[batch, actions]`.
    pub q: Vec<f32>,
    /// The first block's input (observations or their 3×3 patches).
    pub(crate) input: Vec<f32>,
    /// `relu(embedding)`, the head's input.
    pub(crate) head_input: Vec<f32>,
    pub(crate) caches: Vec<BlockCache>,
    pub(crate) batch: usize,
    /// Backward scratch: the gradient flowing down, and the one below it.
    grad_a: Vec<f32>,
    grad_b: Vec<f32>,
    /// Backward scratch: the head weights, transposed, and their gradient, transposed.
    head_w_t: Vec<f32>,
    head_w_grad_t: Vec<f32>,
    /// The CNN's pass (Atari frames).
    cnn: CnnPass,
    /// The simplicial layer's output (the embedding, when the network has the layer).
    simplex: Vec<f32>,
    with_simplex: bool,
    /// A residual trunk's pass.
    pub(crate) residual: ResidualCache,
    with_residual: bool,
}

impl HostForward {
    /// `[batch, width]`, the embedding the head's ReLU takes: the trunk output, or the
    /// simplicial layer's output when the network has one.
    pub fn embedding(&self) -> &[f32] {
        if self.with_simplex {
            return &self.simplex;
        }
        self.trunk_output()
    }

    /// The trunk's output (before a simplicial layer).
    fn trunk_output(&self) -> &[f32] {
        if self.with_residual {
            return &self.residual.output.out;
        }
        &self.caches.last().expect("a forward pass").out
    }

    /// Post-ReLU outputs of every encoder convolution (none for flat inputs).
    pub fn encoder_activations(&self, net: &HostQNet) -> Vec<ConvActivations<'_>> {
        if let Some(cnn) = &net.cnn {
            return cnn
                .layer_outputs(&self.cnn)
                .into_iter()
                .map(|(data, channels)| ConvActivations {
                    data,
                    batch: self.batch,
                    channels,
                })
                .collect();
        }
        match net.layout {
            InputLayout::Grid { .. } => vec![ConvActivations {
                data: &self.caches[0].out,
                batch: self.batch,
                channels: net.blocks[0].dense.d_out,
            }],
            _ => Vec::new(),
        }
    }

    /// Post-ReLU trunk activations per layer (the last is relu(embedding)), `(data, rows, cols)`.
    pub fn trunk_activations(&self, net: &HostQNet) -> Vec<(Vec<f32>, usize, usize)> {
        let first = net.trunk_start();
        let mut out: Vec<(Vec<f32>, usize, usize)> = if self.with_residual {
            // Each block's hidden activation, then relu(embedding) (as the burn trunk).
            let width = net.embedding_dim();
            self.residual
                .hidden()
                .map(|h| (h.to_vec(), self.batch, width))
                .chain([(Vec::new(), self.batch, width)])
                .collect()
        } else {
            self.caches[first..]
                .iter()
                .zip(&net.blocks[first..])
                .map(|(c, b)| (c.out.clone(), c.rows, b.dense.d_out))
                .collect()
        };
        if let Some(last) = out.last_mut() {
            last.0.clear();
            last.0.extend(self.embedding().iter().map(|x| x.max(0.0)));
        }
        out
    }
}

impl HostQNet {
    /// The fast path for `config` on `layout` with `actions` outputs
    /// ([`NetworkConfig::spec`]), bound to `params` as [`HostQNet::from_spec`] binds.
    pub fn new(
        config: &NetworkConfig,
        layout: InputLayout,
        actions: usize,
        params: &ParamLayout,
    ) -> Result<Self, String> {
        Self::from_spec(&config.spec(layout, actions, 0.01), params)
    }

    /// The fast path of `spec`, each parameter found by its module path in `params` (the
    /// layout of the burn module built from the same spec), or why not: the spec is not a
    /// network ([`NetworkSpec::check_agent`]), a parameter it names is missing or of another shape,
    /// or `params` has one it does not name. Nothing is taken from the parameters' order or
    /// shapes: the structure is the spec's.
    pub fn from_spec(spec: &NetworkSpec, params: &ParamLayout) -> Result<Self, String> {
        spec.check_agent()?;
        let layout = spec.input;
        let mut index = ParamIndex::new(params);
        let cnn = match &spec.encoder {
            EncoderSpec::Nature { input_scale, convs } => {
                Some(HostNatureCnn::from_spec(*input_scale, convs, &mut index)?)
            }
            _ => None,
        };
        let mut blocks = Vec::new();
        if let EncoderSpec::Grid(layer) = &spec.encoder {
            let positions = layout
                .grid_positions()
                .ok_or("the grid is smaller than the 3×3 convolution")?;
            blocks.push(Block::bind(&mut index, layer, positions)?);
        }
        let residual = match &spec.trunk {
            TrunkSpec::Chain(layers) => {
                for layer in layers {
                    blocks.push(Block::bind(&mut index, layer, 1)?);
                }
                None
            }
            TrunkSpec::Residual {
                input,
                blocks: residual_blocks,
                output,
                global_skip,
            } => {
                blocks.push(Block::bind(&mut index, input, 1)?);
                let mut res_blocks = Vec::new();
                for [first, second] in residual_blocks {
                    res_blocks.push(ResidualBlock {
                        first: Block::bind(&mut index, first, 1)?,
                        second: Block::bind(&mut index, second, 1)?,
                    });
                }
                Some(Residual {
                    blocks: res_blocks,
                    output: Block::bind(&mut index, output, 1)?,
                    global_skip: *global_skip,
                })
            }
        };
        let head = Dense::bind(&mut index, &spec.head)?;
        let actions = spec.outputs();
        index.finish()?;
        let trunk_denses: Vec<Dense> = blocks[trunk_start(layout)..]
            .iter()
            .map(|b| b.dense)
            .chain(residual.iter().flat_map(|r| {
                r.blocks
                    .iter()
                    .flat_map(|b| [b.first.dense, b.second.dense])
                    .chain([r.output.dense])
            }))
            .collect();
        let mut overwritten: Vec<(usize, usize)> = blocks[..trunk_start(layout)]
            .iter()
            .map(|b| b.dense)
            .chain(trunk_denses.iter().copied())
            .map(|d| (d.w, d.w + d.d_in * d.d_out))
            .collect();
        overwritten.sort_unstable();
        let trunk_weights = trunk_denses
            .iter()
            .map(|d| WeightSlot {
                offset: d.w,
                d_in: d.d_in,
                d_out: d.d_out,
            })
            .collect();
        Ok(Self {
            layout,
            cnn,
            blocks,
            residual,
            head,
            actions,
            overwritten,
            simplicial: None,
            trunk_weights,
        })
    }

    /// This network with the simplicial embedding `layer` between trunk and head (the burn
    /// torso applies it the same way, see [`crate::torso::Torso::forward`]).
    pub fn with_simplicial(mut self, layer: Option<SimplicialEmbedding>) -> Self {
        self.simplicial = layer;
        self
    }

    fn trunk_start(&self) -> usize {
        trunk_start(self.layout)
    }

    /// The trunk's weight matrices (what Parseval acts on, as
    /// [`crate::torso::Torso::trunk_weights`] gives them on the burn path).
    pub fn trunk_weights(&self) -> &[WeightSlot] {
        &self.trunk_weights
    }

    /// Writes the first block's input rows for `batch` observations into `out`; returns
    /// the row count.
    fn input_into(&self, obs: &[f32], batch: usize, out: &mut Vec<f32>) -> usize {
        match self.layout {
            InputLayout::Flat { .. } => {
                out.clear();
                out.extend_from_slice(obs);
                batch
            }
            InputLayout::Grid {
                height,
                width,
                channels,
                padding,
                scale,
            } => {
                let rows = batch * self.layout.grid_positions().unwrap_or(0);
                sized(out, rows * 9 * channels);
                unfold_grid_into(obs, batch, [height, width, channels], padding, scale, out);
                rows
            }
            InputLayout::Image { .. } => unreachable!("images go through the CNN"),
        }
    }

    /// Re-draws every Dense weight (trunk, grid conv, head) from flax's `lecun_normal` — a
    /// normal of standard deviation √(1/fan_in) / 0.8796 truncated at ±2 of it, so the
    /// variance is 1/fan_in (`jax.nn.initializers.variance_scaling(1, "fan_in",
    /// "truncated_normal")`) — and every Dense bias uniformly from [0, `bias_max`)
    /// (gymnax-blines' `default_mlp_init`, utils/models.py lines 48–49). LayerNorm's γ and β keep
    /// their init. The Nature CNN is not covered: an error.
    pub fn lecun_normal_init(
        &self,
        params: &mut [f32],
        bias_max: f64,
        rng: &mut impl rand::Rng,
    ) -> Result<(), crate::AgentError> {
        use rand::RngExt;
        use rand_distr::{Distribution, StandardNormal};
        if self.cnn.is_some() {
            return Err(crate::AgentError::Config(
                "network.init = \"lecun_normal\" is not implemented for the Nature CNN".into(),
            ));
        }
        // The standard deviation of a standard normal truncated to [−2, 2].
        const TRUNCATED_STD: f64 = 0.879_625_661_034_239_8;
        let residual = self.residual.iter().flat_map(|r| {
            r.blocks
                .iter()
                .flat_map(|b| [b.first.dense, b.second.dense])
                .chain([r.output.dense])
        });
        let denses: Vec<Dense> = self
            .blocks
            .iter()
            .map(|b| b.dense)
            .chain(residual)
            .chain([self.head])
            .collect();
        for dense in &denses {
            let std = (1.0 / dense.d_in as f64).sqrt() / TRUNCATED_STD;
            for w in &mut params[dense.w..dense.w + dense.d_in * dense.d_out] {
                let z = loop {
                    let z: f64 = StandardNormal.sample(rng);
                    if z.abs() <= 2.0 {
                        break z;
                    }
                };
                *w = (z * std) as f32;
            }
            for b in &mut params[dense.b..dense.b + dense.d_out] {
                *b = if bias_max > 0.0 {
                    rng.random_range(0.0..bias_max) as f32
                } else {
                    0.0
                };
            }
        }
        Ok(())
    }

    /// Width of the embedding (the trunk's output).
    pub fn embedding_dim(&self) -> usize {
        match &self.residual {
            Some(r) => r.output.dense.d_out,
            None => self.blocks.last().map_or(0, |b| b.dense.d_out),
        }
    }

    /// Forward pass of `batch` observations on `params`.
    pub fn forward(&self, params: &[f32], obs: &[f32], batch: usize) -> HostForward {
        let mut f = HostForward::default();
        self.forward_into(params, obs, batch, &mut f);
        f
    }

    /// Forward pass into `f`, reusing its buffers.
    pub fn forward_into(&self, params: &[f32], obs: &[f32], batch: usize, f: &mut HostForward) {
        lanes::vectorized(
            #[inline(always)]
            || self.forward_impl(params, obs, batch, f),
        )
    }

    #[inline(always)]
    fn forward_impl(&self, params: &[f32], obs: &[f32], batch: usize, f: &mut HostForward) {
        let mut rows = match &self.cnn {
            Some(cnn) => {
                cnn.forward(params, obs, batch, &mut f.cnn);
                std::mem::swap(&mut f.input, &mut f.cnn.features);
                batch
            }
            None => self.input_into(obs, batch, &mut f.input),
        };
        f.batch = batch;
        f.caches.resize_with(self.blocks.len(), BlockCache::default);
        for (bi, block) in self.blocks.iter().enumerate() {
            let (before, rest) = f.caches.split_at_mut(bi);
            let x: &[f32] = if bi == 0 {
                &f.input
            } else {
                &before[bi - 1].out
            };
            block_forward(params, x, rows, block, &mut rest[0]);
            rows /= block.merge;
        }
        if let Some(res) = &self.residual {
            let x = &f.caches.last().expect("the input block").out;
            res.forward(params, x, rows, &mut f.residual);
        }
        f.with_residual = self.residual.is_some();
        f.with_simplex = self.simplicial.is_some();
        if let Some(layer) = &self.simplicial {
            let trunk_out = if f.with_residual {
                &f.residual.output.out
            } else {
                &f.caches.last().expect("at least one block").out
            };
            layer.host_forward(trunk_out, &mut f.simplex);
        }
        // The head sees relu(embedding).
        f.head_input.clear();
        let embedding = if f.with_simplex {
            &f.simplex
        } else if f.with_residual {
            &f.residual.output.out
        } else {
            &f.caches.last().expect("at least one block").out
        };
        f.head_input.extend(embedding.iter().map(|v| v.max(0.0)));
        let hd = self.head;
        sized(&mut f.q, batch * self.actions);
        mm(
            &mut f.q,
            &f.head_input,
            &params[hd.w..hd.w + hd.d_in * hd.d_out],
            batch,
            hd.d_in,
            hd.d_out,
        );
        let bias = &params[hd.b..hd.b + hd.d_out];
        for row in f.q.chunks_exact_mut(self.actions) {
            row.iter_mut().zip(bias).for_each(|(v, b)| *v += b);
        }
    }

    /// Gradients of a loss with `dq = ∂L/∂Q` (`[batch, actions]`) and `dembedding = ∂L/∂z`
    /// (added at the embedding, e.g. the regularizer's), written into `grads` (zeroed first).
    /// `fwd` is the forward pass of the same batch (its scratch buffers are reused).
    pub fn backward(
        &self,
        params: &[f32],
        fwd: &mut HostForward,
        dq: &[f32],
        dembedding: Option<EmbeddingGrad<'_>>,
        grads: &mut [f32],
    ) {
        lanes::vectorized(
            #[inline(always)]
            || self.backward_impl(params, fwd, dq, dembedding, grads),
        )
    }

    #[inline(always)]
    fn backward_impl(
        &self,
        params: &[f32],
        fwd: &mut HostForward,
        dq: &[f32],
        dembedding: Option<EmbeddingGrad<'_>>,
        grads: &mut [f32],
    ) {
        let mut from = 0;
        for &(lo, hi) in &self.overwritten {
            zero(&mut grads[from..lo]);
            from = hi;
        }
        zero(&mut grads[from..]);
        let batch = fwd.batch;
        let hd = self.head;
        if host_head::fits(hd.d_in) && hd.d_out <= host_head::FEW_ACTIONS {
            host_head::head_weight_grad(
                &mut grads[hd.w..hd.w + hd.d_in * hd.d_out],
                &fwd.head_input,
                dq,
                hd.d_in,
                &mut fwd.head_w_grad_t,
            );
        } else {
            mm_at_b(
                &mut grads[hd.w..hd.w + hd.d_in * hd.d_out],
                &fwd.head_input,
                dq,
                batch,
                hd.d_in,
                hd.d_out,
            );
        }
        for row in dq.chunks_exact(hd.d_out) {
            grads[hd.b..hd.b + hd.d_out]
                .iter_mut()
                .zip(row)
                .for_each(|(g, d)| *g += d);
        }
        // ∂L/∂embedding: through the head's ReLU, plus the direct term.
        let mut dx = std::mem::take(&mut fwd.grad_a);
        let mut spare = std::mem::take(&mut fwd.grad_b);
        sized(&mut dx, batch * hd.d_in);
        let head_w = &params[hd.w..hd.w + hd.d_in * hd.d_out];
        if host_head::fits(hd.d_in) {
            // One pass (see `host_head`).
            host_head::transpose_into(&mut fwd.head_w_t, head_w, hd.d_in, hd.d_out);
            host_head::head_grad(&mut dx, dq, &fwd.head_w_t, &fwd.head_input, hd.d_in);
        } else {
            mm_a_bt(&mut dx, dq, head_w, batch, hd.d_out, hd.d_in);
            for (g, h) in dx.iter_mut().zip(&fwd.head_input) {
                if *h <= 0.0 {
                    *g = 0.0;
                }
            }
        }
        match dembedding {
            Some(EmbeddingGrad::Dense(dz)) => dx.iter_mut().zip(dz).for_each(|(g, d)| *g += d),
            Some(EmbeddingGrad::SigReg {
                scratch,
                directions,
            }) => scratch.add_gradient_to(&mut dx, directions),
            None => {}
        }
        if let Some(layer) = &self.simplicial {
            layer.host_backward(&fwd.simplex, &mut dx);
        }
        if let Some(res) = &self.residual {
            let x = &fwd.caches.last().expect("the input block").out;
            res.backward(params, grads, x, &mut fwd.residual, &mut dx);
        }
        for (bi, block) in self.blocks.iter().enumerate().rev() {
            let (below, rest) = fwd.caches.split_at(bi);
            let c = &rest[0];
            let input: &[f32] = if bi == 0 {
                &fwd.input
            } else {
                &below[bi - 1].out
            };
            // dx is [rows, d_out] (a merged [rows / merge, merge · d_out] is the same memory).
            let first_without_cnn = bi == 0 && self.cnn.is_none();
            let down = (!first_without_cnn).then_some(&mut spare);
            block_backward(params, grads, block, c, input, &mut dx, down);
            if first_without_cnn {
                break;
            }
            if bi == 0 {
                // ∂L/∂features into the CNN.
                let cnn = self.cnn.as_ref().expect("checked above");
                cnn.backward(&mut fwd.cnn, &spare, grads);
                break;
            }
            std::mem::swap(&mut dx, &mut spare);
        }
        fwd.grad_a = dx;
        fwd.grad_b = spare;
    }
}

/// The first trunk block (after the MinAtar grid convolution, which is a block too).
fn trunk_start(layout: InputLayout) -> usize {
    usize::from(matches!(layout, InputLayout::Grid { .. }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::encoders::GridPadding;
    use crate::params;
    use crate::torso::{QNetwork, TrunkKind};
    use burn::tensor::{Device, Tensor, TensorData};
    use isorl_geometry::BuiltRegularizer;

    /// The fast path computes the structure its config describes and refuses, naming the
    /// parameter, a layout of another network, even one with the same parameter count or a
    /// different wiring of the same kinds of layers.
    #[test]
    fn a_network_the_config_does_not_describe_is_refused_by_name() {
        let device = Device::flex();
        let layout = InputLayout::Flat { size: 5 };
        let base = NetworkConfig {
            layers: 2,
            width: 8,
            ..Default::default()
        };
        let refusal = |built: &NetworkConfig, claimed: &NetworkConfig| {
            let net = QNetwork::new(built, layout, 3, &device).unwrap();
            let (_, playout) = params::flatten(&net);
            assert!(HostQNet::new(built, layout, 3, &playout).is_ok());
            HostQNet::new(claimed, layout, 3, &playout).unwrap_err()
        };
        let deeper = NetworkConfig {
            layers: 3,
            ..base.clone()
        };
        let err = refusal(&base, &deeper);
        assert!(
            err.contains("no parameter `torso.trunk.layers.2.weight`"),
            "{err}"
        );
        // A parameter the spec does not name is refused too.
        let no_norm = NetworkConfig {
            layer_norm: false,
            ..base.clone()
        };
        let err = refusal(&base, &no_norm);
        assert!(
            err.contains("`torso.trunk.norms.0.gamma#4` is not in the spec"),
            "{err}"
        );
        // The residual trunk's parameters have the MLP's shapes but not its names.
        let residual = NetworkConfig {
            trunk: TrunkKind::Residual,
            blocks: 1,
            ..base.clone()
        };
        let err = refusal(&residual, &base);
        assert!(
            err.contains("no parameter `torso.trunk.layers.0.weight`"),
            "{err}"
        );
        let err = refusal(&base, &residual);
        assert!(
            err.contains("no parameter `torso.residual.input.weight`"),
            "{err}"
        );
        // A parameter of the right name and another shape.
        let wider = NetworkConfig {
            width: 9,
            ..base.clone()
        };
        let err = refusal(&base, &wider);
        assert!(
            err.contains("`torso.trunk.layers.0.weight#0` has shape [5, 8], the spec says [5, 9]"),
            "{err}"
        );
    }

    /// Host forward and backward equal burn's autodiff on the same (perturbed) parameters.
    fn agree(config: NetworkConfig, layout: InputLayout, actions: usize, batch: usize) {
        let device = Device::flex().autodiff();
        device.seed(3);
        let net = QNetwork::new(&config, layout, actions, &device).unwrap();
        let (mut flat, playout) = params::flatten(&net);
        // Perturb so LayerNorm's γ, β and the biases are not their trivial init.
        for (i, v) in flat.iter_mut().enumerate() {
            *v += 0.05 * (((i * 7919) % 17) as f32 / 17.0 - 0.5);
        }
        let net = params::load(net, &flat, &playout);
        let host = HostQNet::new(&config, layout, actions, &playout).expect("a fast path");
        let obs: Vec<f32> = match layout {
            // Raw frames, 0–255 (the network scales them).
            InputLayout::Image { .. } => (0..batch * layout.obs_size())
                .map(|i| ((i * 31 + i / 97) % 256) as f32)
                .collect(),
            _ => (0..batch * layout.obs_size())
                .map(|i| ((i * 31) % 7) as f32 / 7.0 - 0.2)
                .collect(),
        };
        let mut fwd = host.forward(&flat, &obs, batch);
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
        // Garbage in: `backward` must write every element (it zeroes only what it accumulates).
        let mut g_host = vec![f32::NAN; flat.len()];
        host.backward(
            &flat,
            &mut fwd,
            &cq,
            Some(EmbeddingGrad::Dense(&ce)),
            &mut g_host,
        );
        // The pass's buffers, reused after a batch of another size, hold nothing over: the
        // same batch again gives the same gradient bit for bit.
        let larger = batch + 2;
        let more: Vec<f32> = (0..larger * layout.obs_size())
            .map(|i| obs[i % obs.len()])
            .collect();
        host.forward_into(&flat, &more, larger, &mut fwd);
        let dq_more: Vec<f32> = (0..larger * actions).map(|i| cq[i % cq.len()]).collect();
        let mut g_more = vec![f32::NAN; flat.len()];
        host.backward(&flat, &mut fwd, &dq_more, None, &mut g_more);
        host.forward_into(&flat, &obs, batch, &mut fwd);
        let mut g_again = vec![f32::NAN; flat.len()];
        host.backward(
            &flat,
            &mut fwd,
            &cq,
            Some(EmbeddingGrad::Dense(&ce)),
            &mut g_again,
        );
        assert!(
            g_again
                .iter()
                .zip(&g_host)
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "a reused pass changed the gradient"
        );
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

    /// A width the one-pass embedding gradient (`host_head`) takes.
    #[test]
    fn the_mlp_fast_path_at_a_fused_width_matches_burn_autodiff() {
        let config = NetworkConfig {
            layers: 2,
            width: 128,
            layer_norm: true,
            ..Default::default()
        };
        agree(config, InputLayout::Flat { size: 4 }, 3, 8);
    }

    /// SIGReg's gradient given as slopes (back-projected inside `backward`) gives the same
    /// parameter gradient as the same gradient given dense, on both routes (a width the
    /// one-pass kernel takes, and one it does not).
    #[test]
    fn sigreg_slopes_and_their_dense_gradient_give_the_same_parameter_gradient() {
        use isorl_geometry::SigRegConfig;
        for width in [128usize, 24] {
            let config = NetworkConfig {
                layers: 2,
                width,
                layer_norm: true,
                ..Default::default()
            };
            let device = Device::flex().autodiff();
            device.seed(5);
            let (layout, actions, batch) = (InputLayout::Flat { size: 4 }, 3usize, 40usize);
            let net = QNetwork::new(&config, layout, actions, &device).unwrap();
            let (flat, playout) = params::flatten(&net);
            let host = HostQNet::new(&config, layout, actions, &playout).expect("a fast path");
            let obs: Vec<f32> = (0..batch * 4)
                .map(|i| ((i * 31) % 7) as f32 / 7.0 - 0.2)
                .collect();
            let mut fwd = host.forward(&flat, &obs, batch);
            let dq: Vec<f32> = (0..batch * actions)
                .map(|i| (i % 5) as f32 * 0.1 - 0.2)
                .collect();
            let sig = SigRegConfig::default().build(4).unwrap();
            let dirs = sig.directions(width, 2);
            let mut scratch = FastScratch::default();
            sig.evaluate_fast_slopes_into(fwd.embedding(), batch, &dirs, 0.7, &mut scratch);
            let mut g_slopes = vec![0.0f32; flat.len()];
            let grad = EmbeddingGrad::SigReg {
                scratch: &scratch,
                directions: &dirs,
            };
            host.backward(&flat, &mut fwd, &dq, Some(grad), &mut g_slopes);
            let dense = sig.evaluate_fast(fwd.embedding(), batch, &dirs).grad;
            let dense: Vec<f32> = dense.iter().map(|g| g * 0.7).collect();
            let mut g_dense = vec![0.0f32; flat.len()];
            host.backward(
                &flat,
                &mut fwd,
                &dq,
                Some(EmbeddingGrad::Dense(&dense)),
                &mut g_dense,
            );
            let scale = g_dense.iter().fold(0.0f32, |m, g| m.max(g.abs()));
            for (a, b) in g_slopes.iter().zip(&g_dense) {
                assert!((a - b).abs() <= 1e-5 * scale, "width {width}: {a} vs {b}");
            }
        }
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

    /// The Nature CNN + a 2 × 16 trunk on 3 frames of 2 × 44 × 52, sizes that make every
    /// conv output rectangular (10 × 12, 4 × 5, 2 × 3), so a swapped height and width or a
    /// wrong flatten order shows.
    fn atari_cnn_agrees(layer_norm: bool, actions: usize) {
        let config = NetworkConfig {
            layers: 2,
            width: 16,
            layer_norm,
            ..Default::default()
        };
        let layout = InputLayout::Image {
            channels: 2,
            height: 44,
            width: 52,
        };
        agree(config, layout, actions, 3);
    }

    /// PPO's Atari network: no LayerNorm.
    #[test]
    fn the_atari_cnn_fast_path_matches_burn_autodiff() {
        atari_cnn_agrees(false, 3);
    }

    /// PQN's Atari network: LayerNorm over (C, H, W) after every conv, and in the trunk.
    #[test]
    fn the_atari_cnn_with_layer_norm_matches_burn_autodiff() {
        atari_cnn_agrees(true, 4);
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
        for (padding, scale) in [(GridPadding::Same, 1.0), (GridPadding::Valid, 1.0 / 255.0)] {
            agree(
                config.clone(),
                InputLayout::Grid {
                    height: 5,
                    width: 4,
                    channels: 3,
                    padding,
                    scale,
                },
                6,
                3,
            );
        }
    }

    /// The residual and multi-skip trunks (with and without LayerNorm, 0–2 blocks, on flat
    /// and MinAtar inputs): forward and backward equal burn's autodiff.
    #[test]
    fn residual_and_multiskip_trunks_match_burn_autodiff() {
        for trunk in [TrunkKind::Residual, TrunkKind::Multiskip] {
            for (blocks, layer_norm) in [(2, true), (1, false), (0, true)] {
                let config = NetworkConfig {
                    trunk,
                    blocks,
                    width: 16,
                    layer_norm,
                    conv_channels: 4,
                    ..Default::default()
                };
                agree(config.clone(), InputLayout::Flat { size: 5 }, 3, 8);
                agree(
                    config,
                    InputLayout::Grid {
                        height: 4,
                        width: 4,
                        channels: 2,
                        padding: GridPadding::Same,
                        scale: 1.0,
                    },
                    4,
                    3,
                );
            }
        }
    }

    /// The multi-skip trunk's parameters, in the module's order, and the weights Parseval
    /// sees: its input, each block's two and its output Linear.
    #[test]
    fn the_multiskip_trunk_lays_out_its_parameters_as_the_burn_module() {
        let device = Device::flex();
        let config = NetworkConfig {
            trunk: TrunkKind::Multiskip,
            blocks: 2,
            width: 8,
            ..Default::default()
        };
        let layout = InputLayout::Flat { size: 3 };
        let net = QNetwork::new(&config, layout, 2, &device).unwrap();
        let (_, playout) = params::flatten(&net);
        let names: Vec<&str> = playout.slots.iter().map(|s| s.name.as_str()).collect();
        assert!(
            names[0].starts_with("torso.residual.input.weight"),
            "{names:?}"
        );
        assert!(
            names[4].starts_with("torso.residual.blocks.0.w0.weight"),
            "{names:?}"
        );
        assert_eq!(playout.slots.len(), 4 + 2 * 8 + 4 + 2, "{names:?}");
        let host = HostQNet::new(&config, layout, 2, &playout).expect("a fast path");
        let shapes: Vec<(usize, usize)> = host
            .trunk_weights()
            .iter()
            .map(|w| (w.d_in, w.d_out))
            .collect();
        assert_eq!(shapes, [(3, 8), (8, 8), (8, 8), (8, 8), (8, 8), (8, 8)]);
        let burn: Vec<[usize; 2]> = net.trunk_weights().iter().map(|w| w.dims()).collect();
        assert_eq!(burn.len(), shapes.len());
    }
}
