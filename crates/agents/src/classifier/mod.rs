//! The image classifier of the shuffled-label study (docs/algorithms.md §6), forward and backward
//! by hand.
//!
//! Structure: 3×3 SAME convolutions with ReLU, a 2×2 max-pool after every second one, each
//! pool optionally followed by GroupNorm, Dropout2d (training only) on the last feature map or
//! after every pool, then the MLP trunk whose every layer is Linear → LayerNorm → ReLU, and a
//! Linear head to the class logits. The embedding the regularizer sees is the trunk output
//! after its last LayerNorm and ReLU (docs/algorithms.md §1), which the head reads directly.
//!
//! The paper's network (asahebpa/IsoGaussian-DRL `cifar.py` lines 89–116, run as
//! `run_cifar.sh` line 12: `--mlp_depth=medium --mlp_width=medium --use_ln`) is
//! [`ClassifierConfig::paper`]: `MaxPool → GroupNorm → Dropout2d(0.2)` after each of the three
//! pools (`layers.insert(5 | 12 | 19, GroupNorm(..))` puts each norm between the pool and the
//! dropout), and `models/mlp.py`'s `MLP` with 8 layers (`utils/utils.py` `parse_mlp_depth`:
//! 3·2 + 2), 1 536 wide (`parse_mlp_width`: 512·3) down to 512 (`get_mlp`'s `output_size`),
//! LayerNorm and ReLU on every layer (`last_act=True`), orthogonal √2 weights and zero biases
//! (`layer_init`, mlp.py line 7).
//!
//! Why by hand: the same reason as [`crate::host_net`] — on a CPU, burn-flex spends most of a
//! step of a network this small outside the arithmetic. Here a convolution is a matmul of
//! host-cut 3×3 patches (`[B·H·W, 9·C_in] × [9·C_in, C_out]`), so all the work is in faer's
//! matmuls. A test holds logits and every gradient to burn's autodiff (`conv2d`,
//! `max_pool2d`, `layer_norm`) on the same parameters.
//!
//! The network is described by a [`NetworkSpec`] ([`ClassifierConfig::spec`]; its encoder a
//! [`EncoderSpec::ConvStack`]), which [`ClassifierNet::from_spec`] lays out and binds, and which
//! both engines then compute. Images are HWC (`[batch, height, width, channels]`). Parameters
//! live in one flat `f32` vector, in the spec's order (see [`ClassifierNet::slots`]), so
//! [`crate::optim`] updates them. Initialisation, as the spec gives it, is PyTorch's default
//! for `Conv2d`/`Linear` (weights and biases uniform in ±1/√fan_in), LayerNorm's and
//! GroupNorm's (γ = 1, β = 0), and for the trunk either the same default or the reference
//! MLP's orthogonal init ([`TrunkInit`]).

mod on_burn;

pub use on_burn::BurnClassifier;

use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

use crate::encoders::InputLayout;
use crate::host_ops::{add_row_sums, mm, mm_a_bt, mm_at_b, sized};
use crate::host_regularizer::WeightSlot;
use crate::layers::conv::{col2im, im2col, ConvGeometry};
use crate::layers::dense::{block_backward, block_forward, Block, BlockCache, Dense};
use crate::layers::dropout::dropout2d;
use crate::layers::norm::{group_norm_backward, group_norm_forward};
use crate::layers::pool::{max_pool_2x2, max_pool_2x2_backward};
use crate::params::{ParamIndex, ParamLayout, ParamSlot};
use crate::spec::{
    ConvStage, DenseLayer, DenseSpec, EncoderSpec, GroupNormSpec, NetworkSpec, NormSpec, ParamInit,
    TrunkSpec, WeightInit,
};

/// The classifier's sizes.
///
/// Keys added after the first release default to the first layout (no GroupNorm, dropout on
/// the last map, PyTorch-default trunk init, every trunk layer `trunk_width` wide), so a study
/// folder's `config.toml` written before them still builds the network it trained.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClassifierConfig {
    /// Output channels of each 3×3 convolution; a 2×2 max-pool follows every second one.
    pub conv_channels: Vec<usize>,
    /// Linear → LayerNorm → ReLU layers of the trunk.
    pub trunk_layers: usize,
    /// Width of every trunk layer but the last.
    pub trunk_width: usize,
    /// Width of the last trunk layer, i.e. the embedding dimension D; `trunk_width` when
    /// absent.
    pub embedding_width: Option<usize>,
    /// Groups of the GroupNorm after each max-pool, one entry per pool in order; empty for
    /// none. Each must divide its pool's channels.
    pub group_norm: Vec<usize>,
    /// Dropout2d probability while training (0 = off).
    pub dropout: f64,
    /// Where Dropout2d acts.
    pub dropout_at: DropoutAt,
    /// The trunk's Linear initialisation.
    pub trunk_init: TrunkInit,
}

/// Where Dropout2d acts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DropoutAt {
    /// On the last conv feature map only.
    #[default]
    LastMap,
    /// After every max-pool (after its GroupNorm), as the paper's network.
    EveryPool,
}

/// The trunk's Linear initialisation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrunkInit {
    /// PyTorch's `nn.Linear` default: weights and biases uniform in ±1/√fan_in.
    #[default]
    Torch,
    /// Orthogonal weights of gain √2 and zero biases (the reference `layer_init`).
    Orthogonal,
}

impl Default for ClassifierConfig {
    /// The first layout: convs 32, 64, 64, 128, 128, 128, Dropout2d 0.2 on the last map, a
    /// 2 × 512 trunk with PyTorch's default init.
    fn default() -> Self {
        Self {
            conv_channels: vec![32, 64, 64, 128, 128, 128],
            trunk_layers: 2,
            trunk_width: 512,
            embedding_width: None,
            group_norm: Vec::new(),
            dropout: 0.2,
            dropout_at: DropoutAt::LastMap,
            trunk_init: TrunkInit::Torch,
        }
    }
}

impl ClassifierConfig {
    /// The paper's network (module docs): convs 32, 64, 64, 128, 128, 128; after each pool
    /// GroupNorm with 8, 16, 16 groups and Dropout2d 0.2; an 8-layer trunk 1 536 wide down to
    /// a 512-wide embedding, orthogonal √2 init.
    pub fn paper() -> Self {
        Self {
            conv_channels: vec![32, 64, 64, 128, 128, 128],
            trunk_layers: 8,
            trunk_width: 1536,
            embedding_width: Some(512),
            group_norm: vec![8, 16, 16],
            dropout: 0.2,
            dropout_at: DropoutAt::EveryPool,
            trunk_init: TrunkInit::Orthogonal,
        }
    }

    /// Width of each trunk layer, first to last.
    pub fn trunk_widths(&self) -> Vec<usize> {
        (0..self.trunk_layers)
            .map(|i| match self.embedding_width {
                Some(d) if i + 1 == self.trunk_layers => d,
                _ => self.trunk_width,
            })
            .collect()
    }

    /// Number of 2×2 max-pools (one after every second conv).
    pub fn pools(&self) -> usize {
        self.conv_channels.len() / 2
    }

    /// This config's network for `classes`-way classification of `shape` images, with the
    /// parameter names checkpoints have always used (`conv.{i}.weight`, `conv.{i}.norm.gamma`,
    /// `trunk.{i}.beta`, `head.bias`, …), or why the config is not a network. What only the
    /// built network can tell (maps too small to pool, groups that do not divide their
    /// channels) [`NetworkSpec::check`] refuses.
    pub fn spec(&self, shape: ImageShape, classes: usize) -> Result<NetworkSpec, ClassifierError> {
        let bad = |m: String| Err(ClassifierError(m));
        if classes < 2 {
            return bad(format!("{classes} classes: need at least 2"));
        }
        if self.trunk_layers == 0 || self.trunk_width == 0 {
            return bad("the trunk needs at least one layer of width ≥ 1".into());
        }
        if self.embedding_width == Some(0) {
            return bad("embedding_width must be at least 1".into());
        }
        if !self.group_norm.is_empty() && self.group_norm.len() != self.pools() {
            return bad(format!(
                "group_norm lists {} group counts but the {} convs have {} max-pools; give one \
                 per pool or none",
                self.group_norm.len(),
                self.conv_channels.len(),
                self.pools()
            ));
        }
        let dense = |path: &str, d_in: usize, d_out: usize, init: WeightInit| DenseSpec {
            weight: format!("{path}.weight"),
            bias: format!("{path}.bias"),
            d_in,
            d_out,
            init,
        };
        let (mut h, mut w, mut c) = (shape.height, shape.width, shape.channels);
        let n_convs = self.conv_channels.len();
        let mut stages = Vec::new();
        for (i, &c_out) in self.conv_channels.iter().enumerate() {
            let pool = i % 2 == 1;
            let group_norm =
                self.group_norm
                    .get(i / 2)
                    .filter(|_| pool)
                    .map(|&groups| GroupNormSpec {
                        gamma: format!("conv.{i}.norm.gamma"),
                        beta: format!("conv.{i}.norm.beta"),
                        channels: c_out,
                        groups,
                    });
            let site = match self.dropout_at {
                DropoutAt::LastMap => i + 1 == n_convs,
                DropoutAt::EveryPool => pool,
            };
            stages.push(ConvStage {
                conv: DenseLayer {
                    dense: dense(&format!("conv.{i}"), 9 * c, c_out, WeightInit::TorchUniform),
                    norm: None,
                    relu: true,
                },
                pool,
                group_norm,
                dropout: self.dropout > 0.0 && site,
            });
            c = c_out;
            if pool {
                h /= 2;
                w /= 2;
            }
        }
        let trunk_init = match self.trunk_init {
            TrunkInit::Torch => WeightInit::TorchUniform,
            TrunkInit::Orthogonal => WeightInit::Orthogonal(std::f64::consts::SQRT_2),
        };
        let mut d_in = h * w * c;
        let mut trunk = Vec::new();
        for (i, d_out) in self.trunk_widths().into_iter().enumerate() {
            if d_out == 0 {
                return bad(format!("trunk layer {i} has width 0"));
            }
            trunk.push(DenseLayer {
                dense: dense(&format!("trunk.{i}"), d_in, d_out, trunk_init),
                norm: Some(NormSpec {
                    gamma: format!("trunk.{i}.gamma"),
                    beta: format!("trunk.{i}.beta"),
                    width: d_out,
                }),
                relu: true,
            });
            d_in = d_out;
        }
        Ok(NetworkSpec {
            input: InputLayout::Flat { size: shape.len() },
            encoder: EncoderSpec::ConvStack {
                image: [shape.height, shape.width, shape.channels],
                dropout: self.dropout,
                stages,
            },
            trunk: TrunkSpec::Chain(trunk),
            head: dense("head", d_in, classes, WeightInit::TorchUniform),
        })
    }
}

/// Height, width and channels of the input images.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ImageShape {
    pub height: usize,
    pub width: usize,
    pub channels: usize,
}

impl ImageShape {
    /// Values per image.
    pub fn len(&self) -> usize {
        self.height * self.width * self.channels
    }

    /// Whether an image has no values.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A 3×3 SAME convolution with ReLU: a Dense block over the patches, its weight
/// `[9·c_in, c_out]` with rows ordered (row offset, column offset, input channel).
#[derive(Debug, Clone, Copy)]
struct Conv {
    geometry: ConvGeometry,
    block: Block,
    pool: bool,
    /// GroupNorm after the pool.
    norm: Option<GroupNorm>,
    /// Dropout2d on this stage's output, and where its mask starts in the whole mask.
    dropout: Option<usize>,
}

#[derive(Debug, Clone, Copy)]
struct GroupNorm {
    gamma: usize,
    beta: usize,
    groups: usize,
}

/// The network's structure: offsets into the flat parameter vector and the sizes of every
/// stage. It holds no parameters itself.
#[derive(Debug, Clone)]
pub struct ClassifierNet {
    shape: ImageShape,
    convs: Vec<Conv>,
    /// Linear → LayerNorm → ReLU layers ([`crate::host_net`]'s blocks).
    trunk: Vec<Block>,
    /// Their weights, as [`crate::trainable::TrainableNet::trunk_weights`] gives them.
    trunk_weights: Vec<WeightSlot>,
    head: Dense,
    classes: usize,
    dropout: f32,
    /// Values of a whole dropout mask per image (Σ channels of the dropout sites).
    mask_per_image: usize,
    /// Every parameter tensor, in the spec's order: names like `conv.2.weight`,
    /// `trunk.0.gamma`, `head.bias`; shapes as stored, `[9 · c_in, c_out]` for a conv weight
    /// (patch-major, as the im2col product reads it), `[d_in, d_out]` for a dense one, `[n]`
    /// otherwise.
    layout: ParamLayout,
    /// How each of them starts, in the same order.
    inits: Vec<ParamInit>,
    /// What it was built from.
    spec: NetworkSpec,
}

/// Why a configuration cannot be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid classifier: {0}")]
pub struct ClassifierError(pub String);

#[derive(Debug, Clone, Default)]
struct ConvCache {
    /// 3×3 patches of the input, `[B·H·W, 9·c_in]`.
    patches: Vec<f32>,
    /// The convolution's block; its output is the post-ReLU map `[B, H, W, c_out]`.
    conv: BlockCache,
    /// After the max-pool (empty without one), `[B, H/2, W/2, c_out]`.
    pooled: Vec<f32>,
    /// Index into `act` of each pooled value.
    argmax: Vec<u32>,
    /// GroupNorm (empty without one): x̂ of the pooled map, 1/σ per (image, group), and the
    /// output γ x̂ + β.
    xhat: Vec<f32>,
    inv_std: Vec<f32>,
    normed: Vec<f32>,
    /// Dropout2d (empty when off): multipliers per (image, channel) and the dropped map.
    mask: Vec<f32>,
    dropped: Vec<f32>,
}

impl ConvCache {
    /// The stage's output: the last of act → pooled → normed → dropped that was computed.
    fn output(&self) -> &[f32] {
        [&self.dropped, &self.normed, &self.pooled]
            .into_iter()
            .find(|v| !v.is_empty())
            .unwrap_or(&self.conv.out)
    }
}

/// One forward pass and what backward needs of it. Keep one and pass it again: its buffers
/// are reused.
#[derive(Debug, Clone, Default)]
pub struct ClassifierForward {
    /// `[batch, classes]`.
    pub logits: Vec<f32>,
    batch: usize,
    convs: Vec<ConvCache>,
    /// The trunk's input: the flattened last stage output.
    flat: Vec<f32>,
    trunk: Vec<BlockCache>,
    grad_a: Vec<f32>,
    grad_b: Vec<f32>,
}

impl ClassifierForward {
    /// The embedding, `[batch, trunk_width]`: the trunk output after LayerNorm and ReLU.
    pub fn embedding(&self) -> &[f32] {
        &self.trunk.last().expect("a forward pass").out
    }

    /// Post-ReLU activations of conv layer `i`, `[batch·H·W, channels]`.
    pub fn conv_activations(&self, i: usize) -> &[f32] {
        &self.convs[i].conv.out
    }

    /// Post-ReLU activations of trunk layer `i`, `[batch, width]`.
    pub fn trunk_activations(&self, i: usize) -> &[f32] {
        &self.trunk[i].out
    }
}

impl ClassifierNet {
    /// The network for `classes`-way classification of `shape` images
    /// ([`ClassifierConfig::spec`]).
    pub fn new(
        config: &ClassifierConfig,
        shape: ImageShape,
        classes: usize,
    ) -> Result<Self, ClassifierError> {
        Self::from_spec(&config.spec(shape, classes)?)
    }

    /// The network `spec` describes, its parameters laid out in the spec's order, or why
    /// this engine does not compute it: the spec is not a network ([`NetworkSpec::check`]),
    /// its encoder is not a [`EncoderSpec::ConvStack`], or its trunk is not a chain of
    /// Linear → LayerNorm → ReLU layers.
    pub fn from_spec(spec: &NetworkSpec) -> Result<Self, ClassifierError> {
        let bad = |m: String| ClassifierError(m);
        spec.check().map_err(bad)?;
        let EncoderSpec::ConvStack {
            image: [height, width, channels],
            dropout,
            stages,
        } = &spec.encoder
        else {
            return Err(bad(format!(
                "the classifier reads images through a conv stack, not a {} encoder",
                spec.encoder.name()
            )));
        };
        let TrunkSpec::Chain(layers) = &spec.trunk else {
            return Err(bad(
                "the classifier's trunk is a chain of Dense layers".into()
            ));
        };
        if let Some(l) = layers.iter().find(|l| l.norm.is_none() || !l.relu) {
            return Err(bad(format!(
                "`{}`: every layer of the classifier's trunk has LayerNorm and ReLU",
                l.dense.weight
            )));
        }
        let mut layout = ParamLayout::default();
        let mut inits = Vec::new();
        for p in spec.params() {
            let offset = layout.len();
            layout.slots.push(ParamSlot {
                name: p.path,
                shape: p.shape,
                offset,
            });
            inits.push(p.init);
        }
        let mut index = ParamIndex::new(&layout);
        let shape = ImageShape {
            height: *height,
            width: *width,
            channels: *channels,
        };
        let (mut h, mut wd, mut c) = (shape.height, shape.width, shape.channels);
        let mut convs = Vec::new();
        let mut mask_per_image = 0;
        for stage in stages {
            let block = Block::bind(&mut index, &stage.conv, 1).map_err(bad)?;
            let norm = match &stage.group_norm {
                Some(g) => Some(GroupNorm {
                    gamma: index.offset(&g.gamma, &[g.channels]).map_err(bad)?,
                    beta: index.offset(&g.beta, &[g.channels]).map_err(bad)?,
                    groups: g.groups,
                }),
                None => None,
            };
            let c_out = block.dense.d_out;
            let dropout = (stage.dropout && *dropout > 0.0).then(|| {
                mask_per_image += c_out;
                mask_per_image - c_out
            });
            convs.push(Conv {
                geometry: ConvGeometry::new([h, wd, c], 3, 1, 1).map_err(bad)?,
                block,
                pool: stage.pool,
                norm,
                dropout,
            });
            c = c_out;
            if stage.pool {
                h /= 2;
                wd /= 2;
            }
        }
        let trunk = layers
            .iter()
            .map(|l| Block::bind(&mut index, l, 1))
            .collect::<Result<Vec<_>, _>>()
            .map_err(bad)?;
        let head = Dense::bind(&mut index, &spec.head).map_err(bad)?;
        index.finish().map_err(bad)?;
        let trunk_weights = trunk
            .iter()
            .map(|b| WeightSlot {
                offset: b.dense.w,
                d_in: b.dense.d_in,
                d_out: b.dense.d_out,
            })
            .collect();
        Ok(Self {
            shape,
            convs,
            trunk,
            trunk_weights,
            head,
            classes: spec.outputs(),
            dropout: *dropout as f32,
            mask_per_image,
            layout,
            inits,
            spec: spec.clone(),
        })
    }

    /// The spec it was built from.
    pub fn spec(&self) -> &NetworkSpec {
        &self.spec
    }

    /// Every parameter tensor's name and place in the flat vector.
    pub fn slots(&self) -> &[ParamSlot] {
        &self.layout.slots
    }

    /// The parameters' layout, what optimizers and checkpoints name state by.
    pub fn param_layout(&self) -> ParamLayout {
        self.layout.clone()
    }

    /// Number of parameters.
    pub fn param_count(&self) -> usize {
        self.layout.len()
    }

    /// Number of classes.
    pub fn classes(&self) -> usize {
        self.classes
    }

    /// The embedding dimension D.
    pub fn embedding_dim(&self) -> usize {
        self.head.d_in
    }

    /// Height, width and channels of each conv layer's (post-ReLU, pre-pool) output.
    pub fn conv_maps(&self) -> Vec<(usize, usize, usize)> {
        self.convs
            .iter()
            .map(|c| (c.geometry.h_in, c.geometry.w_in, c.block.dense.d_out))
            .collect()
    }

    /// Width of each trunk layer.
    pub fn trunk_widths(&self) -> Vec<usize> {
        self.trunk.iter().map(|t| t.dense.d_out).collect()
    }

    /// The trunk's weight matrices in the flat vector (what Parseval would act on).
    pub fn trunk_weights(&self) -> &[WeightSlot] {
        &self.trunk_weights
    }

    /// The input image shape.
    pub fn shape(&self) -> ImageShape {
        self.shape
    }

    /// Fresh parameters from `rng`, tensor by tensor in slot order, each as its spec says.
    pub fn init(&self, rng: &mut impl Rng) -> Vec<f32> {
        let mut p = vec![0.0f32; self.param_count()];
        for (s, &init) in self.layout.slots.iter().zip(&self.inits) {
            let dst = &mut p[s.offset..s.offset + s.len()];
            match init {
                ParamInit::Uniform { fan_in } => {
                    let bound = 1.0 / (fan_in as f32).sqrt();
                    dst.iter_mut()
                        .for_each(|v| *v = rng.random_range(-bound..bound));
                }
                ParamInit::Ones => dst.fill(1.0),
                ParamInit::Zeros => dst.fill(0.0),
                ParamInit::Orthogonal(gain) => {
                    use rand_distr::{Distribution, StandardNormal};
                    let normal: Vec<f32> =
                        (0..s.len()).map(|_| StandardNormal.sample(rng)).collect();
                    let rows = s.shape[0];
                    dst.copy_from_slice(&crate::nets::orthogonal_values(
                        rows,
                        s.len() / rows,
                        &normal,
                        gain,
                    ));
                }
            }
        }
        p
    }

    /// Dropout2d multipliers for a training batch: per image, per channel of each dropout
    /// site in conv order, 0 with the dropout probability and 1/(1 − p) otherwise. Empty when
    /// dropout is off or there are no sites.
    pub fn dropout_mask(&self, batch: usize, rng: &mut impl Rng) -> Vec<f32> {
        if self.mask_per_image == 0 {
            return Vec::new();
        }
        let keep = 1.0 / (1.0 - self.dropout);
        (0..batch * self.mask_per_image)
            .map(|_| {
                if rng.random::<f32>() < self.dropout {
                    0.0
                } else {
                    keep
                }
            })
            .collect()
    }

    /// Forward pass of `batch` HWC images into `f`. `mask` is a [`Self::dropout_mask`] of
    /// the same batch while training, or empty (evaluation).
    pub fn forward_into(
        &self,
        params: &[f32],
        images: &[f32],
        batch: usize,
        mask: &[f32],
        f: &mut ClassifierForward,
    ) {
        assert_eq!(images.len(), batch * self.shape.len(), "image batch size");
        assert_eq!(params.len(), self.param_count(), "parameter count");
        assert!(
            mask.is_empty() || mask.len() == batch * self.mask_per_image,
            "dropout mask size"
        );
        f.batch = batch;
        f.convs
            .resize_with(self.convs.len(), ClassifierForward::default_conv);
        f.trunk.resize_with(self.trunk.len(), BlockCache::default);
        for (i, conv) in self.convs.iter().enumerate() {
            let (before, rest) = f.convs.split_at_mut(i);
            let cache = &mut rest[0];
            let input: &[f32] = before.last().map(ConvCache::output).unwrap_or(images);
            let g = conv.geometry;
            let c_out = conv.block.dense.d_out;
            let rows = batch * g.positions();
            sized(&mut cache.patches, rows * g.patch());
            im2col(input, batch, &g, 1.0, &mut cache.patches);
            block_forward(params, &cache.patches, rows, &conv.block, &mut cache.conv);
            if conv.pool {
                max_pool_2x2(
                    &cache.conv.out,
                    batch,
                    g.h_in,
                    g.w_in,
                    c_out,
                    &mut cache.pooled,
                    &mut cache.argmax,
                );
            } else {
                cache.pooled.clear();
                cache.argmax.clear();
            }
            cache.normed.clear();
            if let Some(gn) = conv.norm {
                group_norm_forward(
                    &cache.pooled,
                    batch,
                    c_out,
                    gn.groups,
                    &params[gn.gamma..gn.gamma + c_out],
                    &params[gn.beta..gn.beta + c_out],
                    &mut cache.xhat,
                    &mut cache.inv_std,
                    &mut cache.normed,
                );
            }
            cache.dropped.clear();
            cache.mask.clear();
            if let (Some(at), false) = (conv.dropout, mask.is_empty()) {
                let c = c_out;
                for m in mask.chunks_exact(self.mask_per_image) {
                    cache.mask.extend_from_slice(&m[at..at + c]);
                }
                let mut dropped = std::mem::take(&mut cache.dropped);
                dropped.extend_from_slice(cache.output());
                dropout2d(&mut dropped, &cache.mask, batch, c);
                cache.dropped = dropped;
            }
        }
        // The trunk's input: the last stage output (or the images).
        let source: &[f32] = f.convs.last().map(ConvCache::output).unwrap_or(images);
        f.flat.clear();
        f.flat.extend_from_slice(source);
        for (i, layer) in self.trunk.iter().enumerate() {
            let (before, rest) = f.trunk.split_at_mut(i);
            let cache = &mut rest[0];
            let x: &[f32] = before.last().map(|p| p.out.as_slice()).unwrap_or(&f.flat);
            block_forward(params, x, batch, layer, cache);
        }
        let z = &f.trunk.last().expect("at least one trunk layer").out;
        let hd = self.head;
        sized(&mut f.logits, batch * hd.d_out);
        mm(
            &mut f.logits,
            z,
            &params[hd.w..hd.w + hd.d_in * hd.d_out],
            batch,
            hd.d_in,
            hd.d_out,
        );
        let bias = &params[hd.b..hd.b + hd.d_out];
        for row in f.logits.chunks_exact_mut(hd.d_out) {
            row.iter_mut().zip(bias).for_each(|(v, b)| *v += b);
        }
    }

    /// Gradients of a loss with `dlogits = ∂L/∂logits` and `dembedding = ∂L/∂z` (the
    /// regularizer's, added where the embedding is read), written into `grads` (zeroed
    /// first). `f` is the forward pass of the same batch.
    pub fn backward(
        &self,
        params: &[f32],
        f: &mut ClassifierForward,
        dlogits: &[f32],
        dembedding: Option<&[f32]>,
        grads: &mut [f32],
    ) {
        grads.iter_mut().for_each(|g| *g = 0.0);
        let batch = f.batch;
        let hd = self.head;
        let z = &f.trunk.last().expect("a forward pass").out;
        mm_at_b(
            &mut grads[hd.w..hd.w + hd.d_in * hd.d_out],
            z,
            dlogits,
            batch,
            hd.d_in,
            hd.d_out,
        );
        add_row_sums(&mut grads[hd.b..hd.b + hd.d_out], dlogits);
        let mut dx = std::mem::take(&mut f.grad_a);
        let mut spare = std::mem::take(&mut f.grad_b);
        sized(&mut dx, batch * hd.d_in);
        mm_a_bt(
            &mut dx,
            dlogits,
            &params[hd.w..hd.w + hd.d_in * hd.d_out],
            batch,
            hd.d_out,
            hd.d_in,
        );
        if let Some(dz) = dembedding {
            assert_eq!(dz.len(), dx.len(), "embedding gradient size");
            dx.iter_mut().zip(dz).for_each(|(g, d)| *g += d);
        }
        for (i, layer) in self.trunk.iter().enumerate().rev() {
            let x: &[f32] = if i == 0 { &f.flat } else { &f.trunk[i - 1].out };
            let last = i == 0 && self.convs.is_empty();
            let below = (!last).then_some(&mut spare);
            block_backward(params, grads, layer, &f.trunk[i], x, &mut dx, below);
            if last {
                break;
            }
            std::mem::swap(&mut dx, &mut spare);
        }
        if self.convs.is_empty() {
            f.grad_a = dx;
            f.grad_b = spare;
            return;
        }
        // dx is now ∂L/∂flat = ∂L/∂(the last stage's output).
        for (i, conv) in self.convs.iter().enumerate().rev() {
            let cache = &f.convs[i];
            let g = conv.geometry;
            let c_out = conv.block.dense.d_out;
            // dx is ∂L/∂(this stage's output). Undo the dropout, the norm and the pool.
            if !cache.mask.is_empty() {
                dropout2d(&mut dx, &cache.mask, batch, c_out);
            }
            if let Some(gn) = conv.norm {
                group_norm_backward(
                    &cache.xhat,
                    &cache.inv_std,
                    batch,
                    c_out,
                    gn.groups,
                    &params[gn.gamma..gn.gamma + c_out],
                    &mut dx,
                    grads,
                    (gn.gamma, gn.beta),
                );
            }
            if conv.pool {
                max_pool_2x2_backward(&dx, &cache.argmax, cache.conv.out.len(), &mut spare);
                std::mem::swap(&mut dx, &mut spare);
            }
            // Through the ReLU and the Dense over the patches; ∂L/∂patches into `spare`,
            // folded back onto the input map.
            let down = (i > 0).then_some(&mut spare);
            block_backward(
                params,
                grads,
                &conv.block,
                &cache.conv,
                &cache.patches,
                &mut dx,
                down,
            );
            if i == 0 {
                break;
            }
            sized(&mut dx, batch * g.h_in * g.w_in * g.c_in);
            col2im(&spare, batch, &g, &mut dx);
        }
        f.grad_a = dx;
        f.grad_b = spare;
    }
}

impl ClassifierForward {
    fn default_conv() -> ConvCache {
        ConvCache::default()
    }

    /// An evaluation pass computed elsewhere (burn): the logits, each conv's post-ReLU map
    /// and each trunk layer's output, as [`ClassifierNet::forward_into`] would leave them.
    pub(crate) fn fill(
        &mut self,
        batch: usize,
        logits: Vec<f32>,
        convs: Vec<Vec<f32>>,
        trunk: Vec<Vec<f32>>,
    ) {
        self.batch = batch;
        self.logits = logits;
        self.convs = convs
            .into_iter()
            .map(|out| ConvCache {
                conv: BlockCache {
                    out,
                    ..Default::default()
                },
                ..Default::default()
            })
            .collect();
        self.trunk = trunk
            .into_iter()
            .map(|out| BlockCache {
                rows: batch,
                out,
                ..Default::default()
            })
            .collect();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;
    use rand::rngs::ChaCha12Rng;
    use rand::SeedableRng;

    /// The fast path's logits, embedding, gradients and evaluation activations equal the burn
    /// engine's ([`BurnClassifier`]: burn's `conv2d`, `max_pool2d`, tensor ops and autodiff) on
    /// the same parameters, input and dropout mask.
    #[test]
    fn forward_and_backward_match_burn_autodiff() {
        check_against_burn(&ClassifierConfig {
            conv_channels: vec![3, 4, 5],
            trunk_layers: 2,
            trunk_width: 6,
            dropout: 0.3,
            ..Default::default()
        });
    }

    /// The same on burn's wgpu backend (a GPU, or Mesa's software Vulkan in CI): the GPU code
    /// path computes the shuffled-label classifier's step.
    #[cfg(feature = "wgpu")]
    #[test]
    fn classifier_trains_on_wgpu_as_on_the_cpu() {
        check_on(
            &ClassifierConfig {
                conv_channels: vec![3, 4, 4, 6],
                trunk_layers: 2,
                trunk_width: 6,
                group_norm: vec![2, 3],
                dropout: 0.3,
                dropout_at: DropoutAt::EveryPool,
                ..Default::default()
            },
            &Device::wgpu(Default::default()).autodiff(),
        );
    }

    /// The same with the paper's structure: GroupNorm and Dropout2d after every pool, a trunk
    /// narrowing to its embedding, orthogonal init.
    #[test]
    fn group_norm_and_dropout_after_every_pool_match_burn_autodiff() {
        check_against_burn(&ClassifierConfig {
            conv_channels: vec![3, 4, 4, 6, 5],
            trunk_layers: 3,
            trunk_width: 7,
            embedding_width: Some(5),
            group_norm: vec![2, 3],
            dropout: 0.3,
            dropout_at: DropoutAt::EveryPool,
            trunk_init: TrunkInit::Orthogonal,
        });
    }

    #[test]
    fn orthogonal_trunk_init_has_orthonormal_columns_of_gain_root_two_and_zero_bias() {
        let config = ClassifierConfig {
            conv_channels: vec![2],
            trunk_layers: 2,
            trunk_width: 6,
            embedding_width: Some(4),
            trunk_init: TrunkInit::Orthogonal,
            ..Default::default()
        };
        let shape = ImageShape {
            height: 2,
            width: 2,
            channels: 1,
        };
        let net = ClassifierNet::new(&config, shape, 3).unwrap();
        let p = net.init(&mut ChaCha12Rng::seed_from_u64(1));
        let get = |name: &str| {
            let s = net.slots().iter().find(|s| s.name == name).unwrap();
            p[s.offset..s.offset + s.len()].to_vec()
        };
        // trunk.0 is [8, 6] (tall: orthonormal columns), trunk.1 [6, 4] (tall too).
        for (name, rows, cols) in [("trunk.0.weight", 8, 6), ("trunk.1.weight", 6, 4)] {
            let w = get(name);
            for a in 0..cols {
                for b in 0..cols {
                    let dot: f32 = (0..rows).map(|r| w[r * cols + a] * w[r * cols + b]).sum();
                    let want = if a == b { 2.0 } else { 0.0 };
                    assert!((dot - want).abs() < 1e-4, "{name} columns {a}, {b}: {dot}");
                }
            }
        }
        assert!(get("trunk.0.bias").iter().all(|&b| b == 0.0));
        assert!(
            get("head.bias").iter().any(|&b| b != 0.0),
            "the head keeps torch's init"
        );
        assert_eq!(net.embedding_dim(), 4);
        assert_eq!(net.trunk_widths(), vec![6, 4]);
    }

    /// The classifier is built from its [`NetworkSpec`]: the parameters are the spec's, in
    /// its order, under the names checkpoints have always used, and the printed spec lists the
    /// paper's network as its source describes it.
    #[test]
    fn the_network_is_its_spec_with_the_checkpoint_names() {
        let shape = ImageShape {
            height: 8,
            width: 8,
            channels: 3,
        };
        let config = ClassifierConfig {
            conv_channels: vec![4, 6, 8],
            trunk_layers: 2,
            trunk_width: 5,
            group_norm: vec![3],
            ..Default::default()
        };
        let net = ClassifierNet::new(&config, shape, 10).unwrap();
        let slots: Vec<(&str, Vec<usize>)> = net
            .slots()
            .iter()
            .map(|s| (s.name.as_str(), s.shape.clone()))
            .collect();
        assert_eq!(
            slots,
            [
                ("conv.0.weight", vec![27, 4]),
                ("conv.0.bias", vec![4]),
                ("conv.1.weight", vec![36, 6]),
                ("conv.1.bias", vec![6]),
                ("conv.1.norm.gamma", vec![6]),
                ("conv.1.norm.beta", vec![6]),
                ("conv.2.weight", vec![54, 8]),
                ("conv.2.bias", vec![8]),
                // One pool: 4 × 4 × 8 values.
                ("trunk.0.weight", vec![128, 5]),
                ("trunk.0.bias", vec![5]),
                ("trunk.0.gamma", vec![5]),
                ("trunk.0.beta", vec![5]),
                ("trunk.1.weight", vec![5, 5]),
                ("trunk.1.bias", vec![5]),
                ("trunk.1.gamma", vec![5]),
                ("trunk.1.beta", vec![5]),
                ("head.weight", vec![5, 10]),
                ("head.bias", vec![10]),
            ]
        );
        assert_eq!(net.spec().param_count(), net.param_count());
        let rebuilt = ClassifierNet::from_spec(net.spec()).unwrap();
        assert_eq!(rebuilt.slots(), net.slots());

        let paper = ClassifierNet::new(
            &ClassifierConfig::paper(),
            ImageShape {
                height: 32,
                width: 32,
                channels: 3,
            },
            10,
        )
        .unwrap();
        let text = paper.spec().to_string();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines,
            [
                "input: 32 × 32 × 3 images",
                "conv 3×3 (same) 3 → 32 · ReLU",
                "conv 3×3 (same) 32 → 64 · ReLU · max-pool 2×2 · GroupNorm (8 groups) · Dropout2d 0.2",
                "conv 3×3 (same) 64 → 64 · ReLU",
                "conv 3×3 (same) 64 → 128 · ReLU · max-pool 2×2 · GroupNorm (16 groups) · Dropout2d 0.2",
                "conv 3×3 (same) 128 → 128 · ReLU",
                "conv 3×3 (same) 128 → 128 · ReLU · max-pool 2×2 · GroupNorm (16 groups) · Dropout2d 0.2",
                "dense 2048 → 1536 · LayerNorm · ReLU",
                "dense 1536 → 1536 · LayerNorm · ReLU (× 6)",
                "dense 1536 → 512 · LayerNorm · ReLU",
                "embedding: 512 values",
                "head on embedding: dense 512 → 10",
                &format!("{} parameters", paper.param_count()),
            ]
        );
    }

    /// A spec this engine does not compute is refused with the reason, and the agents'
    /// engines refuse the classifier's spec.
    #[test]
    fn specs_the_classifier_does_not_compute_are_refused() {
        let shape = ImageShape {
            height: 4,
            width: 4,
            channels: 2,
        };
        let config = ClassifierConfig {
            conv_channels: vec![3, 4],
            trunk_layers: 2,
            trunk_width: 6,
            group_norm: vec![2],
            ..Default::default()
        };
        let spec = config.spec(shape, 3).unwrap();
        let refused = |f: &dyn Fn(&mut NetworkSpec)| {
            let mut s = spec.clone();
            f(&mut s);
            ClassifierNet::from_spec(&s).unwrap_err().0
        };
        let stages = |s: &mut NetworkSpec| match &mut s.encoder {
            EncoderSpec::ConvStack { stages, .. } => stages.clone(),
            _ => unreachable!(),
        };
        let set_stages = |s: &mut NetworkSpec, new: Vec<ConvStage>| {
            if let EncoderSpec::ConvStack { stages, .. } = &mut s.encoder {
                *stages = new;
            }
        };
        let err = refused(&|s| {
            let mut st = stages(s);
            st[1].pool = false;
            set_stages(s, st);
        });
        assert!(
            err.contains("`conv.1.norm.gamma`: GroupNorm follows a max-pool"),
            "{err}"
        );
        let err = refused(&|s| {
            let mut st = stages(s);
            st[0].conv.relu = false;
            set_stages(s, st);
        });
        assert!(err.contains("`conv.0.weight` needs a ReLU"), "{err}");
        let err = refused(&|s| {
            if let TrunkSpec::Chain(l) = &mut s.trunk {
                l[1].relu = false;
            }
        });
        assert!(
            err.contains("`trunk.1.weight`: every layer of the classifier's trunk"),
            "{err}"
        );
        let err = refused(&|s| s.input = InputLayout::Flat { size: 31 });
        assert!(err.contains("4 × 4 × 2 images are 32 values"), "{err}");
        let agent = crate::NetworkConfig::default().spec(InputLayout::Flat { size: 32 }, 3, 0.01);
        let err = ClassifierNet::from_spec(&agent).unwrap_err().0;
        assert!(err.contains("not a flat encoder"), "{err}");
        // The agents' engines refuse the classifier's network.
        let err = crate::torso::QNetwork::from_spec(&spec, &Device::flex()).unwrap_err();
        assert!(err.contains("no conv stack"), "{err}");
        let err = spec.check_agent().unwrap_err();
        assert!(err.contains("no conv stack"), "{err}");
    }

    #[test]
    fn group_norm_counts_and_divisibility_are_checked() {
        let shape = ImageShape {
            height: 4,
            width: 4,
            channels: 1,
        };
        let with = |groups: Vec<usize>| ClassifierConfig {
            conv_channels: vec![2, 6],
            group_norm: groups,
            ..Default::default()
        };
        let err = ClassifierNet::new(&with(vec![2, 2]), shape, 3).unwrap_err();
        assert!(err.0.contains("1 max-pools"), "{err}");
        let err = ClassifierNet::new(&with(vec![4]), shape, 3).unwrap_err();
        assert!(err.0.contains("do not divide its 6 channels"), "{err}");
        assert!(ClassifierNet::new(&with(vec![3]), shape, 3).is_ok());
    }

    fn check_against_burn(config: &ClassifierConfig) {
        check_on(config, &Device::flex().autodiff());
    }

    /// [`check_against_burn`] with the burn engine on `device` (autodiff on).
    fn check_on(config: &ClassifierConfig, device: &Device) {
        use crate::trainable::{NetPass, TrainableNet};
        let shape = ImageShape {
            height: 5,
            width: 4,
            channels: 2,
        };
        let (batch, classes) = (3, 4);
        let net = ClassifierNet::new(config, shape, classes).unwrap();
        let d = net.embedding_dim();
        let mut rng = ChaCha12Rng::seed_from_u64(5);
        let mut params = net.init(&mut rng);
        // γ, β off their trivial values.
        for (i, v) in params.iter_mut().enumerate() {
            *v += 0.05 * (((i * 7919) % 17) as f32 / 17.0 - 0.5);
        }
        let images: Vec<f32> = (0..batch * shape.len())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let mask = net.dropout_mask(batch, &mut rng);
        assert!(mask.contains(&0.0), "the test should drop something");
        let cl: Vec<f32> = (0..batch * classes)
            .map(|i| (i % 5) as f32 * 0.1 - 0.2)
            .collect();
        let ce: Vec<f32> = (0..batch * d)
            .map(|i| (i % 3) as f32 * 0.05 - 0.05)
            .collect();
        let close = |what: &str, a: &[f32], b: &[f32], tol: f32| {
            assert_eq!(a.len(), b.len(), "{what}: lengths");
            for (k, (x, y)) in a.iter().zip(b).enumerate() {
                assert!(
                    (x - y).abs() <= tol * (1.0 + y.abs()),
                    "{what} [{k}]: {x} vs {y}"
                );
            }
        };

        // Both engines through the training interface, the regularizer's term included.
        let burn = BurnClassifier::new(net.clone(), device);
        let engines: [&dyn TrainableNet; 2] = [&net, &burn];
        let mut out = Vec::new();
        for engine in engines {
            let mut pass = NetPass::default();
            pass.set_dropout(mask.clone());
            engine.forward(&params, &images, batch, true, &mut pass);
            let (logits, embedding) = (pass.head().to_vec(), pass.embedding());
            let mut grads = vec![f32::NAN; params.len()];
            let dz = crate::host_net::EmbeddingGrad::Dense(&ce);
            engine.backward(&params, &mut pass, &cl, Some(dz), &mut grads);
            // Evaluation: no dropout, every activation the diagnostics read.
            engine.forward(&params, &images, batch, false, &mut pass);
            out.push((logits, embedding, grads, pass.classifier().clone()));
        }
        let (host, theirs) = (&out[0], &out[1]);
        close("logits", &host.0, &theirs.0, 1e-4);
        close("embedding", &host.1, &theirs.1, 1e-4);
        let scale = host.2.iter().fold(0.0f32, |m, g| m.max(g.abs()));
        for s in net.slots() {
            for k in s.offset..s.offset + s.len() {
                let (gh, gb) = (host.2[k], theirs.2[k]);
                assert!(
                    (gh - gb).abs() <= 2e-3 * scale + 1e-5,
                    "{} [{}]: host {gh} burn {gb}",
                    s.name,
                    k - s.offset
                );
            }
        }
        assert!(
            net.slots().len() >= 8,
            "only {} parameters",
            net.slots().len()
        );
        let (fh, fb) = (&host.3, &theirs.3);
        close("evaluation logits", &fh.logits, &fb.logits, 1e-4);
        for i in 0..net.conv_maps().len() {
            close(
                "conv map",
                fh.conv_activations(i),
                fb.conv_activations(i),
                1e-4,
            );
        }
        for i in 0..net.trunk_widths().len() {
            close(
                "trunk layer",
                fh.trunk_activations(i),
                fb.trunk_activations(i),
                1e-4,
            );
        }
        // The evaluation pass drops nothing: it differs from the training pass.
        assert!(host
            .0
            .iter()
            .zip(&fh.logits)
            .any(|(a, b)| (a - b).abs() > 1e-4));
    }
}
