//! The shared body of every agent's network: encoder → trunk, whose output is the embedding
//! the regularizers act on (docs/algorithms.md §4). Heads (Q values, actor, critic) sit on
//! `relu(embedding)`.

use burn::module::Module;
use burn::nn::Linear;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use isorl_geometry::BuiltRegularizer;
use serde::{Deserialize, Serialize};

use crate::encoders::{
    AtariConv, EncoderKind, EncoderMismatch, GridConv, GridPadding, InputLayout, NetInput,
};
use crate::nets::{linear_of, MlpTrunk, ResidualTrunk};
use crate::spec::{EncoderSpec, NetworkSpec, TrunkSpec};

/// The network's shape. Defaults are the paper's Atari network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetworkConfig {
    /// `auto`, `flat`, `minatar` or `atari` (see [`EncoderKind`]).
    pub encoder: EncoderKind,
    /// Output channels of the MinAtar convolution.
    pub conv_channels: usize,
    /// Linear layers of an `mlp` trunk (its depth).
    pub layers: usize,
    /// Width of the trunk (and of the embedding).
    pub width: usize,
    /// LayerNorm after every conv and Linear (PQN: on).
    pub layer_norm: bool,
    /// Factor on raw Atari frames before the CNN.
    pub input_scale: f64,
    /// Padding of the MinAtar grid's 3×3 convolution: `same` (10 × 10 positions) or `valid`
    /// (8 × 8, as purejaxql's `pqn_minatar.py`).
    pub padding: GridPadding,
    /// Factor on MinAtar grid observations before the convolution (purejaxql divides its
    /// 0/1 grids by 255; 1 leaves them as they are).
    pub grid_scale: f64,
    /// Weight init: `orthogonal` (gain √2, Q and actor heads 0.01, critic head 1, zero
    /// biases: the paper's code) or `lecun_normal` (flax's default Dense init, a normal of
    /// variance 1/fan_in truncated at ±2σ, with biases uniform in [0, `bias_init_max`):
    /// gymnax-blines' MLPs). `lecun_normal` is implemented for PPO's MLP and MinAtar networks.
    pub init: InitKind,
    /// Upper end of the uniform bias init with `init = "lecun_normal"` (gymnax-blines: 0.05).
    pub bias_init_max: f64,
    /// `mlp` (`layers` Linear layers), `residual` or `multiskip` (`blocks` residual blocks
    /// between an input and an output Linear; see [`crate::nets::ResidualTrunk`]). Left out of
    /// a saved config while `mlp`.
    #[serde(skip_serializing_if = "TrunkKind::is_mlp")]
    pub trunk: TrunkKind,
    /// Residual blocks of a `residual` or `multiskip` trunk (the paper's code: 1, 3, 5, 10 for
    /// its small, medium, large and xlarge networks, widths 512, 1536, 2560, 5120). Left out of
    /// a saved config while 1.
    #[serde(skip_serializing_if = "is_one")]
    pub blocks: usize,
}

fn is_one(v: &usize) -> bool {
    *v == 1
}

/// See [`NetworkConfig::trunk`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrunkKind {
    /// Linear → LayerNorm (when on) → ReLU, `layers` times, the last without its ReLU.
    #[default]
    Mlp,
    /// Residual blocks, `x ← x + F(x)`.
    Residual,
    /// Residual blocks with the global skip, `x ← x + F(x) + g` (Castanyer et al. 2025).
    Multiskip,
}

impl TrunkKind {
    /// Whether this is the plain MLP trunk.
    pub fn is_mlp(&self) -> bool {
        *self == TrunkKind::Mlp
    }
}

/// See [`NetworkConfig::init`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InitKind {
    /// Orthogonal, the paper's code.
    #[default]
    Orthogonal,
    /// flax's `lecun_normal` weights, uniform biases.
    LecunNormal,
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self {
            encoder: EncoderKind::Auto,
            conv_channels: 16,
            layers: 8,
            width: 512,
            layer_norm: true,
            input_scale: 1.0 / 255.0,
            padding: GridPadding::Same,
            grid_scale: 1.0,
            init: InitKind::Orthogonal,
            bias_init_max: 0.0,
            trunk: TrunkKind::Mlp,
            blocks: 1,
        }
    }
}

/// Encoder and trunk.
#[derive(Module, Debug)]
pub struct Torso {
    grid: Option<GridConv>,
    image: Option<AtariConv>,
    /// The MLP trunk (no layers when the trunk is residual).
    trunk: MlpTrunk,
    residual: Option<ResidualTrunk>,
}

/// One convolution's post-ReLU output, in the layout its encoder computes.
#[derive(Debug, Clone)]
pub enum ConvOutput {
    /// `[batch·positions, channels]` (the MinAtar grid's patches).
    Cells(Tensor<2>),
    /// `[batch, channels, height, width]` (the Nature CNN).
    Nchw(Tensor<4>),
}

impl ConvOutput {
    /// The values on the host, `batch × positions` rows of channels (channels last), and the
    /// channel count.
    pub fn channels_last(&self) -> (Vec<f32>, usize) {
        let (t, channels) = match self {
            ConvOutput::Cells(t) => (t.clone(), t.dims()[1]),
            ConvOutput::Nchw(t) => {
                let [b, c, h, w] = t.dims();
                (t.clone().swap_dims(1, 3).reshape([b * w * h, c]), c)
            }
        };
        (
            t.into_data().try_to_vec().expect("f32 activations"),
            channels,
        )
    }
}

/// What a forward pass through the torso gives.
#[derive(Debug, Clone)]
pub struct TorsoOutput {
    /// The trunk output before the heads' ReLU (after a regularizer's transform, if any):
    /// `[batch, width]`.
    pub embedding: Tensor<2>,
    /// Post-ReLU output of every encoder convolution (empty for flat inputs).
    pub encoder_activations: Vec<ConvOutput>,
    /// Post-ReLU trunk activations, one tensor per layer; the last is `relu(embedding)`.
    pub trunk_activations: Vec<Tensor<2>>,
}

impl NetworkConfig {
    /// How this network reads observations of `shape` (its encoder, and for grids its padding
    /// and input scale).
    pub fn input_layout(&self, shape: &[usize]) -> Result<InputLayout, EncoderMismatch> {
        Ok(InputLayout::new(self.encoder, shape)?.with_grid(self.padding, self.grid_scale as f32))
    }

    /// With `init = "lecun_normal"`: the bias range's upper end; `None` for orthogonal init.
    pub fn lecun_init_bias_max(&self) -> Option<f64> {
        (self.init == InitKind::LecunNormal).then_some(self.bias_init_max)
    }
}

impl Torso {
    /// The encoder and trunk of `spec` (checked by [`NetworkSpec::check_agent`]), weights drawn
    /// in the order encoder, trunk.
    fn from_spec(spec: &NetworkSpec, device: &Device) -> Self {
        let (grid, image) = match &spec.encoder {
            EncoderSpec::Flat => (None, None),
            EncoderSpec::Grid(layer) => (Some(GridConv::from_spec(layer, device)), None),
            EncoderSpec::Nature { input_scale, convs } => (
                None,
                Some(AtariConv::from_spec(*input_scale, convs, device)),
            ),
            EncoderSpec::ConvStack { .. } => {
                unreachable!("NetworkSpec::check_agent refuses the classifier's encoder")
            }
        };
        let (trunk, residual) = match &spec.trunk {
            TrunkSpec::Chain(layers) => (MlpTrunk::from_spec(layers, device), None),
            TrunkSpec::Residual {
                input,
                blocks,
                output,
                global_skip,
            } => (
                MlpTrunk::from_spec(&[], device),
                Some(ResidualTrunk::from_spec(
                    input,
                    blocks,
                    output,
                    *global_skip,
                    device,
                )),
            ),
        };
        Torso {
            grid,
            image,
            trunk,
            residual,
        }
    }
}

impl Torso {
    /// One forward pass; `regularizer`'s transform (the simplicial layer) is applied to the
    /// trunk output.
    pub fn forward(&self, input: NetInput, regularizer: &BuiltRegularizer) -> TorsoOutput {
        let (features, encoder_activations) = match input {
            NetInput::Flat(x) => (x, Vec::new()),
            NetInput::Patches { patches, batch } => {
                let grid = self
                    .grid
                    .as_ref()
                    .expect("a grid input needs the grid encoder");
                let (f, a) = grid.forward(patches, batch);
                (f, vec![ConvOutput::Cells(a)])
            }
            NetInput::Image(x) => {
                let cnn = self
                    .image
                    .as_ref()
                    .expect("an image input needs the Atari encoder");
                let (f, a) = cnn.forward(x);
                (f, a.into_iter().map(ConvOutput::Nchw).collect())
            }
        };
        let (embedding, mut trunk_activations) = match &self.residual {
            Some(r) => r.forward_with_activations(features),
            None => self.trunk.forward_with_activations(features),
        };
        let embedding = match regularizer {
            BuiltRegularizer::SimplicialEmbedding(_) => {
                let e = regularizer.transform(embedding);
                if let Some(last) = trunk_activations.last_mut() {
                    *last = relu(e.clone());
                }
                e
            }
            _ => embedding,
        };
        TorsoOutput {
            embedding,
            encoder_activations,
            trunk_activations,
        }
    }

    /// The trunk's weight matrices `[d_in, d_out]` (what Parseval acts on).
    pub fn trunk_weights(&self) -> Vec<Tensor<2>> {
        match &self.residual {
            Some(r) => r.weights(),
            None => self.trunk.weights(),
        }
    }
}

/// A Q-network: torso and a linear head on `relu(embedding)` with orthogonal gain 0.01.
#[derive(Module, Debug)]
pub struct QNetwork {
    torso: Torso,
    head: Linear,
}

/// Q values and the torso's output.
#[derive(Debug, Clone)]
pub struct QOutput {
    /// `[batch, actions]`.
    pub q: Tensor<2>,
    /// See [`TorsoOutput`].
    pub torso: TorsoOutput,
}

impl QNetwork {
    /// The network of `config` for `layout` inputs and `actions` outputs, head gain 0.01
    /// ([`NetworkConfig::spec`]), or why it cannot be built.
    pub fn new(
        config: &NetworkConfig,
        layout: InputLayout,
        actions: usize,
        device: &Device,
    ) -> Result<Self, String> {
        Self::from_spec(&config.spec(layout, actions, 0.01), device)
    }

    /// The network `spec` describes (orthogonal weights of its gains drawn from `device`'s
    /// generator in the order encoder, trunk, head; zero biases), or why the spec is not a
    /// network ([`NetworkSpec::check_agent`]). Its parameters' module paths are the spec's.
    pub fn from_spec(spec: &NetworkSpec, device: &Device) -> Result<Self, String> {
        spec.check_agent()?;
        let torso = Torso::from_spec(spec, device);
        Ok(Self {
            torso,
            head: linear_of(&spec.head, device),
        })
    }

    /// Q values of a batch.
    pub fn forward(&self, input: NetInput, regularizer: &BuiltRegularizer) -> QOutput {
        let torso = self.torso.forward(input, regularizer);
        let h = torso
            .trunk_activations
            .last()
            .cloned()
            .unwrap_or_else(|| relu(torso.embedding.clone()));
        QOutput {
            q: self.head.forward(h),
            torso,
        }
    }

    /// See [`Torso::trunk_weights`].
    pub fn trunk_weights(&self) -> Vec<Tensor<2>> {
        self.torso.trunk_weights()
    }
}
