//! The one description of a network: what it reads, its layers in order, the init of every
//! weight and the name of every parameter. Every engine builds from it and from nothing else.
//!
//! The Q and policy networks: [`NetworkConfig::spec`] writes theirs from the config;
//! - burn's modules, [`crate::torso::QNetwork::from_spec`] (which also fixes the
//!   initialisation and the flat parameter layout, [`crate::params::flatten`]);
//! - the CPU fast path, [`crate::host_net::HostQNet::from_spec`], which finds each parameter by
//!   its name in that layout, so a module whose parameters are not the spec's (another wiring
//!   with the same shapes, another order) is refused by name rather than computed.
//!
//! The shuffled-label classifier: [`crate::classifier::ClassifierConfig::spec`] writes its spec
//! (a [`EncoderSpec::ConvStack`] encoder), [`crate::classifier::ClassifierNet::from_spec`]
//! lays out and binds its parameters, and both of its engines (the fast path and
//! [`crate::classifier::BurnClassifier`]) compute that network.
//!
//! [`NetworkSpec::check`] says what any spec must satisfy; [`NetworkSpec::check_agent`] and
//! `ClassifierNet::from_spec` what their engines compute besides. Every spec they accept is
//! computed alike by both engines (tests hold their outputs and gradients equal).

use std::fmt;

use crate::encoders::{GridPadding, InputLayout};
use crate::layers::conv::ConvGeometry;
use crate::torso::{NetworkConfig, TrunkKind};

/// Orthogonal gain of every trunk and encoder weight (docs/algorithms.md §4).
const TRUNK_GAIN: f64 = std::f64::consts::SQRT_2;

/// `(out_channels, kernel, stride)` of the Nature CNN's three convolutions.
pub const NATURE_CNN: [(usize, usize, usize); 3] = [(32, 8, 4), (64, 4, 2), (64, 3, 1)];

/// A network: its input, the encoder on it, the trunk whose output is the embedding, and the
/// linear head on `relu(embedding)`.
#[derive(Debug, Clone, PartialEq)]
pub struct NetworkSpec {
    /// How observations become the first layer's input.
    pub input: InputLayout,
    /// What turns the input into the trunk's input.
    pub encoder: EncoderSpec,
    /// The layers from the encoder's output to the embedding.
    pub trunk: TrunkSpec,
    /// The head, `width → outputs`, on `relu(embedding)`.
    pub head: DenseSpec,
}

/// See [`NetworkSpec::encoder`].
#[derive(Debug, Clone, PartialEq)]
pub enum EncoderSpec {
    /// None: the observation vector is the trunk's input.
    Flat,
    /// MinAtar's 3×3 convolution as a Dense block over the grid's patches (`9·C → channels`,
    /// then LayerNorm over the channels of each position, then ReLU); the positions' outputs
    /// are concatenated into the trunk's input.
    Grid(DenseLayer),
    /// The Nature CNN on CHW frames times `input_scale`, flattened channel-major.
    Nature {
        /// Factor on the raw frames.
        input_scale: f64,
        /// The three convolutions, each with LayerNorm over (C, H, W) or none, then ReLU.
        convs: Vec<ConvSpec>,
    },
    /// The shuffled-label classifier's convolutions on HWC images, which arrive flattened
    /// (a [`InputLayout::Flat`] input of `height · width · channels` values); the last map
    /// is flattened position-major into the trunk's input.
    ConvStack {
        /// The images' `[height, width, channels]`.
        image: [usize; 3],
        /// Dropout2d's drop probability where a stage has it, while training.
        dropout: f64,
        /// The stages in order.
        stages: Vec<ConvStage>,
    },
}

/// A 3×3 SAME convolution with ReLU, then optionally a 2×2 max-pool, GroupNorm and Dropout2d.
#[derive(Debug, Clone, PartialEq)]
pub struct ConvStage {
    /// The convolution as a Dense block over each position's 3×3 patch (`9·c_in → c_out`,
    /// rows ordered row offset, column offset, input channel), with ReLU and no LayerNorm.
    pub conv: DenseLayer,
    /// A 2×2 max-pool after the ReLU.
    pub pool: bool,
    /// GroupNorm after the pool.
    pub group_norm: Option<GroupNormSpec>,
    /// Dropout2d on the stage's output.
    pub dropout: bool,
}

/// A GroupNorm's γ and β, `[channels]` each (γ = 1, β = 0 at init).
#[derive(Debug, Clone, PartialEq)]
pub struct GroupNormSpec {
    /// The module path of γ.
    pub gamma: String,
    /// The module path of β.
    pub beta: String,
    /// Channels normalised.
    pub channels: usize,
    /// Groups of channels normalised together.
    pub groups: usize,
}

/// See [`NetworkSpec::trunk`].
// One value per network, built once: the variants' sizes do not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum TrunkSpec {
    /// Dense blocks in a chain; every one but the last has a ReLU. The last block's output is
    /// the embedding: before its ReLU in the agents' networks, after it in the classifier's.
    Chain(Vec<DenseLayer>),
    /// `g = input(x)`, then per block `x ← x + second(first(relu(x)))` (plus `g` with the global
    /// skip), then `output(x)`, the embedding (docs/algorithms.md §4). Every block but `first`
    /// has no ReLU.
    Residual {
        /// The input block.
        input: DenseLayer,
        /// Each residual block's two Dense blocks.
        blocks: Vec<[DenseLayer; 2]>,
        /// The output block.
        output: DenseLayer,
        /// Add `g` in every block (the multi-skip trunk).
        global_skip: bool,
    },
}

/// Dense → [LayerNorm] → [ReLU].
#[derive(Debug, Clone, PartialEq)]
pub struct DenseLayer {
    /// The linear map.
    pub dense: DenseSpec,
    /// LayerNorm over its output, if any.
    pub norm: Option<NormSpec>,
    /// ReLU after it.
    pub relu: bool,
}

/// A linear map `x · W + b`, `W` of shape `[d_in, d_out]`.
#[derive(Debug, Clone, PartialEq)]
pub struct DenseSpec {
    /// The module path of the weight `[d_in, d_out]`.
    pub weight: String,
    /// The module path of the bias `[d_out]`.
    pub bias: String,
    /// Inputs.
    pub d_in: usize,
    /// Outputs.
    pub d_out: usize,
    /// How the weight and the bias start.
    pub init: WeightInit,
}

/// How a Dense's weight and bias start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WeightInit {
    /// An orthogonal weight of this gain, zero bias (docs/algorithms.md §4).
    Orthogonal(f64),
    /// PyTorch's `nn.Linear` / `nn.Conv2d` default: weight and bias uniform in ±1/√d_in.
    TorchUniform,
}

impl WeightInit {
    /// The orthogonal gain, `None` for PyTorch's uniform init.
    pub fn gain(self) -> Option<f64> {
        match self {
            WeightInit::Orthogonal(gain) => Some(gain),
            WeightInit::TorchUniform => None,
        }
    }
}

/// A LayerNorm's γ and β, `[width]` each (γ = 1, β = 0 at init).
#[derive(Debug, Clone, PartialEq)]
pub struct NormSpec {
    /// The module path of γ.
    pub gamma: String,
    /// The module path of β.
    pub beta: String,
    /// Values normalised together.
    pub width: usize,
}

/// A valid-padding convolution, weight `[c_out, c_in, kernel, kernel]` (orthogonal of `gain`),
/// zero bias, on `[c_in, height, width]` maps.
#[derive(Debug, Clone, PartialEq)]
pub struct ConvSpec {
    /// The module path of the weight.
    pub weight: String,
    /// The module path of the bias `[c_out]`.
    pub bias: String,
    /// Input map `[channels, height, width]`.
    pub input: [usize; 3],
    /// Output channels.
    pub c_out: usize,
    /// Kernel side.
    pub kernel: usize,
    /// Stride.
    pub stride: usize,
    /// Orthogonal gain of the weight.
    pub gain: f64,
    /// LayerNorm over the whole `[c_out, h_out, w_out]` output, if any.
    pub norm: Option<NormSpec>,
}

/// A parameter the spec names: its module path, shape and init.
#[derive(Debug, Clone, PartialEq)]
pub struct SpecParam {
    /// Module path, e.g. `torso.trunk.layers.0.weight`.
    pub path: String,
    /// Shape.
    pub shape: Vec<usize>,
    /// How it starts.
    pub init: ParamInit,
}

/// How one parameter tensor starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ParamInit {
    /// Orthogonal of this gain, the tensor seen as a `shape[0] × (the rest)` matrix
    /// ([`crate::nets::orthogonal`]).
    Orthogonal(f64),
    /// Uniform in ±1/√fan_in.
    Uniform {
        /// The layer's inputs.
        fan_in: usize,
    },
    /// All ones (a norm's γ).
    Ones,
    /// All zeros.
    Zeros,
}

impl ConvSpec {
    /// The convolution's geometry (channels-last), or why its kernel does not fit the map.
    pub(crate) fn geometry(&self) -> Result<ConvGeometry, String> {
        let [c, h, w] = self.input;
        ConvGeometry::new([h, w, c], self.kernel, self.stride, 0)
            .map_err(|e| format!("`{}`: {e}", self.weight))
    }

    /// The output map `[c_out, h_out, w_out]`.
    pub fn output(&self) -> Result<[usize; 3], String> {
        let g = self.geometry()?;
        Ok([self.c_out, g.h_out(), g.w_out()])
    }
}

/// The width of a [`EncoderSpec::ConvStack`]'s output on `size` inputs, or why it does not
/// compute.
fn conv_stack_output(
    image: [usize; 3],
    dropout: f64,
    stages: &[ConvStage],
    size: usize,
) -> Result<usize, String> {
    let [mut h, mut w, mut c] = image;
    if h * w * c != size {
        return Err(format!(
            "{h} × {w} × {c} images are {} values, the input has {size}",
            h * w * c
        ));
    }
    if h == 0 || w == 0 || c == 0 {
        return Err("the images have no pixels".into());
    }
    if !(0.0..1.0).contains(&dropout) {
        return Err(format!("dropout {dropout} is not in [0, 1)"));
    }
    for stage in stages {
        let conv = &stage.conv;
        if conv.norm.is_some() {
            return Err(format!(
                "`{}`: the conv stack's convolutions have no LayerNorm",
                conv.dense.weight
            ));
        }
        c = conv.check(9 * c, true)?;
        if c == 0 {
            return Err(format!("`{}` has no output channels", conv.dense.weight));
        }
        if stage.pool {
            if h < 2 || w < 2 {
                return Err(format!(
                    "`{}`: a {h}×{w} map is too small for a 2×2 max-pool; use fewer convs",
                    conv.dense.weight
                ));
            }
            h /= 2;
            w /= 2;
        }
        if let Some(g) = &stage.group_norm {
            if !stage.pool {
                return Err(format!("`{}`: GroupNorm follows a max-pool", g.gamma));
            }
            if g.channels != c {
                return Err(format!(
                    "`{}` normalises {} channels, `{}` gives {c}",
                    g.gamma, g.channels, conv.dense.weight
                ));
            }
            if g.groups == 0 || c % g.groups != 0 {
                return Err(format!(
                    "`{}`: {} groups do not divide its {c} channels",
                    g.gamma, g.groups
                ));
            }
        }
    }
    Ok(h * w * c)
}

impl EncoderSpec {
    /// What the encoder is called in messages.
    pub(crate) fn name(&self) -> &'static str {
        match self {
            EncoderSpec::Flat => "flat",
            EncoderSpec::Grid(_) => "grid",
            EncoderSpec::Nature { .. } => "Nature CNN",
            EncoderSpec::ConvStack { .. } => "conv stack",
        }
    }
}

impl DenseLayer {
    fn params(&self, out: &mut Vec<SpecParam>) {
        self.dense.params(out);
        if let Some(n) = &self.norm {
            n.params(out);
        }
    }

    fn check(&self, d_in: usize, relu: bool) -> Result<usize, String> {
        let d = &self.dense;
        if d.d_in != d_in {
            return Err(format!(
                "`{}` reads {} inputs, the layer before gives {d_in}",
                d.weight, d.d_in
            ));
        }
        if let Some(n) = &self.norm {
            if n.width != d.d_out {
                return Err(format!(
                    "`{}` normalises {} values, `{}` gives {}",
                    n.gamma, n.width, d.weight, d.d_out
                ));
            }
        }
        if self.relu != relu {
            return Err(format!(
                "`{}` {} a ReLU here",
                d.weight,
                if relu { "needs" } else { "cannot have" }
            ));
        }
        Ok(d.d_out)
    }
}

impl DenseSpec {
    fn params(&self, out: &mut Vec<SpecParam>) {
        let (weight, bias) = match self.init {
            WeightInit::Orthogonal(gain) => (ParamInit::Orthogonal(gain), ParamInit::Zeros),
            WeightInit::TorchUniform => {
                let u = ParamInit::Uniform { fan_in: self.d_in };
                (u, u)
            }
        };
        out.push(SpecParam {
            path: self.weight.clone(),
            shape: vec![self.d_in, self.d_out],
            init: weight,
        });
        out.push(SpecParam {
            path: self.bias.clone(),
            shape: vec![self.d_out],
            init: bias,
        });
    }
}

/// A norm's γ (ones) and β (zeros), `[width]` each.
fn norm_params(gamma: &str, beta: &str, width: usize, out: &mut Vec<SpecParam>) {
    for (path, init) in [(gamma, ParamInit::Ones), (beta, ParamInit::Zeros)] {
        out.push(SpecParam {
            path: path.to_string(),
            shape: vec![width],
            init,
        });
    }
}

impl NormSpec {
    fn params(&self, out: &mut Vec<SpecParam>) {
        norm_params(&self.gamma, &self.beta, self.width, out);
    }
}

impl TrunkSpec {
    /// The trunk's Dense maps in order (chain order; for a residual trunk the input, each
    /// block's two, the output): what Parseval acts on.
    pub fn denses(&self) -> Vec<&DenseSpec> {
        self.layers().into_iter().map(|l| &l.dense).collect()
    }

    /// The trunk's Dense blocks, in the order of [`TrunkSpec::denses`].
    fn layers(&self) -> Vec<&DenseLayer> {
        match self {
            TrunkSpec::Chain(layers) => layers.iter().collect(),
            TrunkSpec::Residual {
                input,
                blocks,
                output,
                ..
            } => std::iter::once(input)
                .chain(blocks.iter().flat_map(|[a, b]| [a, b]))
                .chain([output])
                .collect(),
        }
    }
}

impl NetworkSpec {
    /// Width of the embedding (the trunk's last output).
    pub fn embedding_dim(&self) -> usize {
        self.trunk.denses().last().map_or(0, |d| d.d_out)
    }

    /// Head outputs.
    pub fn outputs(&self) -> usize {
        self.head.d_out
    }

    /// Every parameter the spec names, in the order the layers list them (encoder, trunk,
    /// head; each Dense's weight and bias, then its norm's γ and β).
    pub fn params(&self) -> Vec<SpecParam> {
        let mut out = Vec::new();
        match &self.encoder {
            EncoderSpec::Flat => {}
            EncoderSpec::Grid(layer) => layer.params(&mut out),
            EncoderSpec::Nature { convs, .. } => {
                for c in convs {
                    out.push(SpecParam {
                        path: c.weight.clone(),
                        shape: vec![c.c_out, c.input[0], c.kernel, c.kernel],
                        init: ParamInit::Orthogonal(c.gain),
                    });
                    out.push(SpecParam {
                        path: c.bias.clone(),
                        shape: vec![c.c_out],
                        init: ParamInit::Zeros,
                    });
                    if let Some(n) = &c.norm {
                        n.params(&mut out);
                    }
                }
            }
            EncoderSpec::ConvStack { stages, .. } => {
                for stage in stages {
                    stage.conv.params(&mut out);
                    if let Some(g) = &stage.group_norm {
                        norm_params(&g.gamma, &g.beta, g.channels, &mut out);
                    }
                }
            }
        }
        for layer in self.trunk.layers() {
            layer.params(&mut out);
        }
        self.head.params(&mut out);
        out
    }

    /// Values in all parameters.
    pub fn param_count(&self) -> usize {
        self.params()
            .iter()
            .map(|p| p.shape.iter().product::<usize>())
            .sum()
    }

    /// Width of the encoder's output (the trunk's input), or why the encoder does not fit the
    /// input.
    pub fn encoder_output(&self) -> Result<usize, String> {
        match (&self.encoder, self.input) {
            (EncoderSpec::Flat, InputLayout::Flat { size }) => Ok(size),
            (EncoderSpec::Grid(layer), InputLayout::Grid { channels, .. }) => {
                let positions = self
                    .input
                    .grid_positions()
                    .ok_or("the grid is smaller than the 3×3 convolution")?;
                let d_out = layer.check(9 * channels, true)?;
                Ok(positions * d_out)
            }
            (
                EncoderSpec::Nature { convs, .. },
                InputLayout::Image {
                    channels,
                    height,
                    width,
                },
            ) => {
                if convs.len() != NATURE_CNN.len()
                    || convs
                        .iter()
                        .zip(NATURE_CNN)
                        .any(|(c, (o, k, s))| (c.c_out, c.kernel, c.stride) != (o, k, s))
                {
                    return Err(
                        "the image encoder is the Nature CNN: convolutions (32, 8, 4), (64, 4, 2), (64, 3, 1)"
                            .into(),
                    );
                }
                let mut map = [channels, height, width];
                for c in convs {
                    if c.input != map {
                        return Err(format!(
                            "`{}` reads {:?} maps, the layer before gives {map:?}",
                            c.weight, c.input
                        ));
                    }
                    map = c.output()?;
                    if let Some(n) = &c.norm {
                        if n.width != map.iter().product::<usize>() {
                            return Err(format!(
                                "`{}` normalises {} values, `{}` gives {map:?}",
                                n.gamma, n.width, c.weight
                            ));
                        }
                    }
                }
                if convs.iter().any(|c| c.norm.is_some()) != convs.iter().all(|c| c.norm.is_some())
                {
                    return Err(
                        "the Nature CNN has LayerNorm after every convolution or none".into(),
                    );
                }
                Ok(map.iter().product())
            }
            (
                EncoderSpec::ConvStack {
                    image,
                    dropout,
                    stages,
                },
                InputLayout::Flat { size },
            ) => conv_stack_output(*image, *dropout, stages, size),
            (encoder, input) => Err(format!(
                "the {} encoder does not read {input:?} inputs",
                encoder.name()
            )),
        }
    }

    /// Whether both engines compute this network: the layers' widths connect, norms fit
    /// what they follow, ReLUs are where the trunk's wiring has them, LayerNorm is on every
    /// Dense of the trunk or on none, and every parameter path is used once. The error names
    /// the first parameter that does not fit.
    pub fn check(&self) -> Result<(), String> {
        let mut width = self.encoder_output()?;
        let layers = self.trunk.layers();
        if layers.is_empty() {
            return Err("the trunk has no layers".into());
        }
        match &self.trunk {
            TrunkSpec::Chain(chain) => {
                for (i, layer) in chain.iter().enumerate() {
                    // The last layer's ReLU, if any, is part of the embedding.
                    let relu = i + 1 < chain.len() || layer.relu;
                    width = layer.check(width, relu)?;
                }
            }
            TrunkSpec::Residual {
                input,
                blocks,
                output,
                ..
            } => {
                let w = input.check(width, false)?;
                for [first, second] in blocks {
                    first.check(w, true)?;
                    second.check(w, false)?;
                }
                width = output.check(w, false)?;
            }
        }
        if layers.iter().any(|l| l.norm.is_some()) != layers.iter().all(|l| l.norm.is_some()) {
            return Err("the trunk has LayerNorm after every Dense or after none".into());
        }
        if self.head.d_in != width {
            return Err(format!(
                "`{}` reads {} inputs, the embedding has {width}",
                self.head.weight, self.head.d_in
            ));
        }
        let mut seen = std::collections::HashSet::new();
        for p in self.params() {
            if !seen.insert(p.path.clone()) {
                return Err(format!("`{}` is named twice", p.path));
            }
        }
        Ok(())
    }

    /// Whether the engines of the Q and policy networks
    /// ([`crate::torso::QNetwork::from_spec`], [`crate::host_net::HostQNet::from_spec`])
    /// compute this network: [`NetworkSpec::check`], an encoder of theirs (the conv stack is
    /// the classifier's), orthogonal init everywhere, and an embedding taken before the last
    /// ReLU (the head reads `relu(embedding)`).
    pub fn check_agent(&self) -> Result<(), String> {
        self.check()?;
        if let EncoderSpec::ConvStack { .. } = self.encoder {
            return Err("the agents' networks have no conv stack (it is the classifier's)".into());
        }
        if let TrunkSpec::Chain(chain) = &self.trunk {
            if let Some(last) = chain.last().filter(|l| l.relu) {
                return Err(format!(
                    "`{}` cannot have a ReLU: an agent's embedding is its last trunk layer \
                     before the ReLU",
                    last.dense.weight
                ));
            }
        }
        let encoder = match &self.encoder {
            EncoderSpec::Grid(layer) => Some(&layer.dense),
            _ => None,
        };
        let denses = encoder
            .into_iter()
            .chain(self.trunk.denses())
            .chain([&self.head]);
        for dense in denses {
            if dense.init.gain().is_none() {
                return Err(format!(
                    "`{}`: the agents' networks start from orthogonal weights",
                    dense.weight
                ));
            }
        }
        Ok(())
    }
}

impl NetworkConfig {
    /// This config's network on `input` with `outputs` head outputs whose weight has
    /// orthogonal gain `head_gain` (the Q head and the actor: 0.01). Parameter paths are
    /// those of the burn modules [`crate::torso::QNetwork::from_spec`] builds.
    pub fn spec(&self, input: InputLayout, outputs: usize, head_gain: f64) -> NetworkSpec {
        let norm = |path: &str, width: usize| {
            self.layer_norm.then(|| NormSpec {
                gamma: format!("{path}.gamma"),
                beta: format!("{path}.beta"),
                width,
            })
        };
        let dense = |path: &str, d_in: usize, d_out: usize, gain: f64| DenseSpec {
            weight: format!("{path}.weight"),
            bias: format!("{path}.bias"),
            d_in,
            d_out,
            init: WeightInit::Orthogonal(gain),
        };
        let (encoder, d_in) = match input {
            InputLayout::Flat { size } => (EncoderSpec::Flat, size),
            InputLayout::Grid { channels, .. } => {
                let c = self.conv_channels;
                let layer = DenseLayer {
                    dense: dense("torso.grid.conv", 9 * channels, c, TRUNK_GAIN),
                    norm: norm("torso.grid.norm", c),
                    relu: true,
                };
                (
                    EncoderSpec::Grid(layer),
                    input.grid_positions().unwrap_or(0) * c,
                )
            }
            InputLayout::Image {
                channels,
                height,
                width,
            } => {
                let mut map = [channels, height, width];
                let mut convs = Vec::new();
                for (i, (c_out, kernel, stride)) in NATURE_CNN.into_iter().enumerate() {
                    let mut conv = ConvSpec {
                        weight: format!("torso.image.convs.{i}.weight"),
                        bias: format!("torso.image.convs.{i}.bias"),
                        input: map,
                        c_out,
                        kernel,
                        stride,
                        gain: TRUNK_GAIN,
                        norm: None,
                    };
                    // A map smaller than the kernel: `check` refuses the spec, naming the conv.
                    map = conv.output().unwrap_or([c_out, 0, 0]);
                    conv.norm = norm(&format!("torso.image.norms.{i}"), map.iter().product());
                    convs.push(conv);
                }
                (
                    EncoderSpec::Nature {
                        input_scale: self.input_scale,
                        convs,
                    },
                    map.iter().product(),
                )
            }
        };
        let w = self.width;
        let trunk = match self.trunk {
            TrunkKind::Mlp => TrunkSpec::Chain(
                (0..self.layers)
                    .map(|i| DenseLayer {
                        dense: dense(
                            &format!("torso.trunk.layers.{i}"),
                            if i == 0 { d_in } else { w },
                            w,
                            TRUNK_GAIN,
                        ),
                        norm: norm(&format!("torso.trunk.norms.{i}"), w),
                        relu: i + 1 < self.layers,
                    })
                    .collect(),
            ),
            TrunkKind::Residual | TrunkKind::Multiskip => {
                let layer = |path: &str, norm_path: &str, d_in: usize, relu: bool| DenseLayer {
                    dense: dense(path, d_in, w, TRUNK_GAIN),
                    norm: norm(norm_path, w),
                    relu,
                };
                let r = "torso.residual";
                TrunkSpec::Residual {
                    input: layer(
                        &format!("{r}.input"),
                        &format!("{r}.input_norm"),
                        d_in,
                        false,
                    ),
                    blocks: (0..self.blocks)
                        .map(|i| {
                            let b = format!("{r}.blocks.{i}");
                            [
                                layer(&format!("{b}.w0"), &format!("{b}.n0"), w, true),
                                layer(&format!("{b}.w1"), &format!("{b}.n1"), w, false),
                            ]
                        })
                        .collect(),
                    output: layer(
                        &format!("{r}.output"),
                        &format!("{r}.output_norm"),
                        w,
                        false,
                    ),
                    global_skip: self.trunk == TrunkKind::Multiskip,
                }
            }
        };
        NetworkSpec {
            input,
            encoder,
            trunk,
            head: dense("head", w, outputs, head_gain),
        }
    }
}

/// How an input factor reads: nothing for 1, `÷ n` for 1/n, else `× factor`.
fn scaled(factor: f64) -> String {
    let inverse = 1.0 / factor;
    if factor == 1.0 {
        String::new()
    } else if factor < 1.0 && (inverse - inverse.round()).abs() < 1e-3 {
        format!(", ÷ {}", inverse.round())
    } else {
        format!(", × {factor}")
    }
}

/// One line per layer, e.g. `dense 1600 → 512 · LayerNorm · ReLU`, then the parameter count.
impl fmt::Display for NetworkSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let tail = |norm: &Option<NormSpec>, relu: bool| {
            format!(
                "{}{}",
                if norm.is_some() { " · LayerNorm" } else { "" },
                if relu { " · ReLU" } else { "" }
            )
        };
        let dense = |l: &DenseLayer| {
            format!(
                "dense {} → {}{}",
                l.dense.d_in,
                l.dense.d_out,
                tail(&l.norm, l.relu)
            )
        };
        match (&self.encoder, self.input) {
            (EncoderSpec::Flat, _) => writeln!(f, "input: {} values", self.input.obs_size())?,
            (
                EncoderSpec::Grid(layer),
                InputLayout::Grid {
                    height,
                    width,
                    channels,
                    padding,
                    scale,
                },
            ) => {
                writeln!(
                    f,
                    "input: {height} × {width} × {channels} grid{}",
                    scaled(scale as f64)
                )?;
                let pad = match padding {
                    GridPadding::Same => "same",
                    GridPadding::Valid => "valid",
                };
                writeln!(
                    f,
                    "conv 3×3 ({pad}) {channels} → {}{} per position",
                    layer.dense.d_out,
                    tail(&layer.norm, layer.relu)
                )?;
            }
            (EncoderSpec::Nature { input_scale, convs }, _) => {
                let [c, h, w] = convs.first().map_or([0; 3], |c| c.input);
                writeln!(f, "input: {c} × {h} × {w} frames{}", scaled(*input_scale))?;
                for conv in convs {
                    writeln!(
                        f,
                        "conv {k}×{k} stride {s} {} → {}{}",
                        conv.input[0],
                        conv.c_out,
                        tail(&conv.norm, true),
                        k = conv.kernel,
                        s = conv.stride
                    )?;
                }
            }
            (
                EncoderSpec::ConvStack {
                    image: [h, w, c],
                    dropout,
                    stages,
                },
                _,
            ) => {
                writeln!(f, "input: {h} × {w} × {c} images")?;
                for stage in stages {
                    let conv = &stage.conv;
                    let mut line = format!(
                        "conv 3×3 (same) {} → {}{}",
                        conv.dense.d_in / 9,
                        conv.dense.d_out,
                        tail(&conv.norm, conv.relu)
                    );
                    if stage.pool {
                        line += " · max-pool 2×2";
                    }
                    if let Some(g) = &stage.group_norm {
                        line += &format!(" · GroupNorm ({} groups)", g.groups);
                    }
                    if stage.dropout {
                        line += &format!(" · Dropout2d {dropout}");
                    }
                    writeln!(f, "{line}")?;
                }
            }
            (EncoderSpec::Grid(_), _) => writeln!(f, "input: a grid encoder on {:?}", self.input)?,
        }
        match &self.trunk {
            TrunkSpec::Chain(layers) => {
                // Runs of equal layers as one line.
                let lines: Vec<String> = layers.iter().map(dense).collect();
                let mut i = 0;
                while i < lines.len() {
                    let run = lines[i..].iter().take_while(|l| **l == lines[i]).count();
                    match run {
                        1 => writeln!(f, "{}", lines[i])?,
                        n => writeln!(f, "{} (× {n})", lines[i])?,
                    }
                    i += run;
                }
            }
            TrunkSpec::Residual {
                input,
                blocks,
                output,
                global_skip,
            } => {
                writeln!(f, "{} (g)", dense(input))?;
                for (i, [a, b]) in blocks.iter().enumerate() {
                    writeln!(
                        f,
                        "block {i}: x ← x + ({}, then {})(relu(x)){}",
                        dense(a),
                        dense(b),
                        if *global_skip { " + g" } else { "" },
                    )?;
                }
                writeln!(f, "{}", dense(output))?;
            }
        }
        writeln!(f, "embedding: {} values", self.embedding_dim())?;
        let post_relu =
            matches!(&self.trunk, TrunkSpec::Chain(l) if l.last().is_some_and(|l| l.relu));
        writeln!(
            f,
            "head on {}: dense {} → {}",
            if post_relu {
                "embedding"
            } else {
                "relu(embedding)"
            },
            self.head.d_in,
            self.head.d_out
        )?;
        write!(f, "{} parameters", self.param_count())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::encoders::EncoderKind;
    use crate::params;
    use crate::torso::QNetwork;
    use burn::tensor::Device;

    fn layouts() -> Vec<InputLayout> {
        let grid = InputLayout::new(EncoderKind::Minatar, &[6, 5, 3]).unwrap();
        vec![
            InputLayout::Flat { size: 5 },
            grid,
            grid.with_grid(GridPadding::Valid, 0.5),
            // 36 × 36 frames: the Nature CNN's maps are 8 × 8, 3 × 3, 1 × 1.
            InputLayout::Image {
                channels: 2,
                height: 36,
                width: 36,
            },
        ]
    }

    /// Every parameter of the burn module built from a spec is one the spec names, with the
    /// spec's shape, and the other way round; the fast path binds all of them. For every
    /// encoder and trunk, with and without LayerNorm.
    #[test]
    fn the_spec_names_every_parameter_of_the_module_it_builds() {
        let device = Device::flex();
        for input in layouts() {
            for trunk in [TrunkKind::Mlp, TrunkKind::Residual, TrunkKind::Multiskip] {
                for layer_norm in [true, false] {
                    let config = NetworkConfig {
                        conv_channels: 4,
                        layers: 3,
                        blocks: 2,
                        width: 8,
                        trunk,
                        layer_norm,
                        ..Default::default()
                    };
                    let spec = config.spec(input, 3, 0.01);
                    let net = QNetwork::from_spec(&spec, &device).unwrap();
                    let (_, layout) = params::flatten(&net);
                    let mut built: Vec<(String, Vec<usize>)> = layout
                        .slots
                        .iter()
                        .map(|s| (s.path().to_string(), s.shape.clone()))
                        .collect();
                    let mut named: Vec<(String, Vec<usize>)> = spec
                        .params()
                        .into_iter()
                        .map(|p| (p.path, p.shape))
                        .collect();
                    built.sort();
                    named.sort();
                    assert_eq!(built, named, "{input:?} {trunk:?} {layer_norm}");
                    assert_eq!(spec.param_count(), layout.len());
                    crate::host_net::HostQNet::from_spec(&spec, &layout)
                        .unwrap_or_else(|e| panic!("{input:?} {trunk:?}: {e}"));
                }
            }
        }
    }

    /// A spec whose layers do not connect, or whose ReLUs and norms are not where both
    /// engines put them, is refused with the parameter at fault.
    #[test]
    fn a_spec_neither_engine_computes_is_refused_naming_the_layer() {
        let config = NetworkConfig {
            layers: 3,
            width: 8,
            ..Default::default()
        };
        let spec = config.spec(InputLayout::Flat { size: 5 }, 2, 0.01);
        assert_eq!(spec.check_agent(), Ok(()));
        let chain = |f: &dyn Fn(&mut Vec<DenseLayer>)| {
            let mut s = spec.clone();
            let TrunkSpec::Chain(layers) = &mut s.trunk else {
                unreachable!()
            };
            f(layers);
            s.check_agent().unwrap_err()
        };
        let err = chain(&|l| l[1].dense.d_in = 7);
        assert!(
            err.contains("`torso.trunk.layers.1.weight` reads 7 inputs"),
            "{err}"
        );
        let err = chain(&|l| l[2].relu = true);
        assert!(
            err.contains("`torso.trunk.layers.2.weight` cannot have a ReLU"),
            "{err}"
        );
        let err = chain(&|l| l[0].relu = false);
        assert!(
            err.contains("`torso.trunk.layers.0.weight` needs a ReLU"),
            "{err}"
        );
        let err = chain(&|l| l[1].norm = None);
        assert!(
            err.contains("LayerNorm after every Dense or after none"),
            "{err}"
        );
        let err = chain(&|l| l[1].norm.as_mut().unwrap().width = 4);
        assert!(
            err.contains("`torso.trunk.norms.1.gamma` normalises 4"),
            "{err}"
        );
        let err = chain(&|l| l.clear());
        assert!(err.contains("no layers"), "{err}");
        let err = chain(&|l| l[1].dense.bias = "torso.trunk.layers.0.bias".into());
        assert!(
            err.contains("`torso.trunk.layers.0.bias` is named twice"),
            "{err}"
        );
        let mut wrong_encoder = spec.clone();
        wrong_encoder.input = layouts()[1];
        let err = wrong_encoder.check().unwrap_err();
        assert!(err.contains("flat encoder does not read"), "{err}");
        let mut head = spec.clone();
        head.head.d_in = 9;
        let err = head.check().unwrap_err();
        assert!(
            err.contains("`head.weight` reads 9 inputs, the embedding has 8"),
            "{err}"
        );
        let image = config.spec(layouts()[3], 2, 0.01);
        let mut cnn = image.clone();
        if let EncoderSpec::Nature { convs, .. } = &mut cnn.encoder {
            convs[1].stride = 1;
        }
        let err = cnn.check().unwrap_err();
        assert!(err.contains("the Nature CNN"), "{err}");
        // The burn builder refuses the same specs.
        let err = QNetwork::from_spec(&head, &Device::flex()).unwrap_err();
        assert!(err.contains("`head.weight`"), "{err}");
    }

    /// The printed spec lists the layers as the networks compute them.
    #[test]
    fn the_spec_prints_one_line_per_layer() {
        let config = NetworkConfig {
            conv_channels: 16,
            layers: 4,
            width: 32,
            ..Default::default()
        };
        let grid = InputLayout::new(EncoderKind::Minatar, &[10, 10, 4]).unwrap();
        let text = config.spec(grid, 6, 0.01).to_string();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines,
            [
                "input: 10 × 10 × 4 grid",
                "conv 3×3 (same) 4 → 16 · LayerNorm · ReLU per position",
                "dense 1600 → 32 · LayerNorm · ReLU",
                "dense 32 → 32 · LayerNorm · ReLU (× 2)",
                "dense 32 → 32 · LayerNorm",
                "embedding: 32 values",
                "head on relu(embedding): dense 32 → 6",
                // 4·9·16 + 16 + 32 (conv), 1600·32 + 32 + 64, 3 × (32·32 + 32 + 64), 32·6 + 6.
                "55478 parameters",
            ]
        );
        let first_line = |input: InputLayout| config.spec(input, 2, 0.01).to_string();
        assert!(first_line(layouts()[3]).starts_with("input: 2 × 36 × 36 frames, ÷ 255\n"));
        assert!(first_line(layouts()[2]).starts_with("input: 6 × 5 × 3 grid, ÷ 2\n"));
        let purejaxql = grid.with_grid(GridPadding::Valid, 1.0 / 255.0);
        assert!(
            first_line(purejaxql).starts_with("input: 10 × 10 × 4 grid, ÷ 255\nconv 3×3 (valid)")
        );
    }
}
