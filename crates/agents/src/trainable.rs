//! One interface for the networks the agents train, whichever engine computes them.
//!
//! A [`TrainableNet`] maps a batch of observations to head outputs (Q values, or a policy's
//! outputs and a value) and the embedding the regularizers act on, and maps gradients of
//! both back to a gradient in the flat parameter vector. PQN's and PPO's train steps are
//! written once against it: the loss, the regularizer ([`crate::host_regularizer`], on host
//! buffers for every engine), clipping and the optimizer do not know which engine ran.
//!
//! Implemented by:
//! - [`HostQNet`], the CPU fast path ([`crate::host_net`]), chunked over the thread pool
//!   ([`crate::chunks`]);
//! - [`BurnNet`], burn's modules and autodiff on any backend (the GPU backends, and networks
//!   the fast path does not compute);
//! - [`ClassifierNet`], the shuffled-label study's image classifier on the fast path (its
//!   head outputs are the class logits; Dropout2d's multipliers come with the pass,
//!   [`NetPass::set_dropout`]), and [`BurnClassifier`], the same network on burn.
//!
//! The two engines of a network read the same flat parameter vector (same layout, same
//! initialisation), so checkpoints and optimizers do not depend on the engine, and tests hold
//! their gradients equal.

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use isorl_geometry::{BuiltRegularizer, Embeddings, SigReg};
use serde::{Deserialize, Serialize};

use crate::agent::{host_report, summarize, RepresentationReport};
use crate::classifier::{BurnClassifier, ClassifierForward, ClassifierNet};
use crate::encoders::InputLayout;
use crate::error::AgentError;
use crate::host_net::{ConvActivations, EmbeddingGrad, HostForward, HostQNet};
use crate::host_regularizer::WeightSlot;
use crate::params::{self, ParamLayout};
use crate::spec::NetworkSpec;
use crate::torso::{QNetwork, TorsoOutput};

/// Which implementation computes a network's forward and backward passes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Engine {
    /// The fast path when the network allows it, else burn.
    #[default]
    Auto,
    /// burn's modules and autodiff (any backend, any network).
    Burn,
    /// [`crate::host_net`]: Linear / LayerNorm / ReLU networks, the MinAtar conv and the
    /// Nature CNN; an error for other networks.
    Host,
}

impl Engine {
    /// Whether this is [`Engine::Auto`] (configs leave it out then).
    pub fn is_auto(&self) -> bool {
        *self == Engine::Auto
    }
}

/// A network an agent trains. `params` is always the flat vector of the burn module's
/// layout ([`params::flatten`]).
pub trait TrainableNet: Send + Sync {
    /// `host` or `burn`: the engine that computes it.
    fn engine(&self) -> &'static str;

    /// Width of the embedding.
    fn embedding_dim(&self) -> usize;

    /// The trunk's weight matrices in the flat vector (what Parseval acts on).
    fn trunk_weights(&self) -> &[WeightSlot];

    /// Forward of `rows` observations into `pass`. With `train`, the pass keeps what
    /// [`TrainableNet::backward`] needs; without, it may not (acting, evaluation).
    fn forward(&self, params: &[f32], obs: &[f32], rows: usize, train: bool, pass: &mut NetPass);

    /// `grads = ∂/∂params (Σ d_head · head + Σ d_embedding · embedding)` of the last training
    /// forward in `pass` (`grads` is overwritten, `params.len()` long). `d_head` is
    /// `rows × outputs`; `d_embedding`, a regularizer's gradient, is `rows × width`.
    fn backward(
        &self,
        params: &[f32],
        pass: &mut NetPass,
        d_head: &[f32],
        d_embedding: Option<EmbeddingGrad<'_>>,
        grads: &mut [f32],
    );

    /// Embedding diagnostics and dormancy on `rows` observations (docs/algorithms.md §3).
    fn report(
        &self,
        params: &[f32],
        obs: &[f32],
        rows: usize,
        probe: &SigReg,
        step: u64,
    ) -> Result<RepresentationReport, AgentError>;

    /// The fast path, for what only it implements (the Hessian products).
    fn host(&self) -> Option<&HostQNet>;
}

/// A forward pass's outputs and what its backward needs. Keep one per use (training,
/// acting) and pass it again: its buffers are reused.
#[derive(Debug, Default)]
pub struct NetPass {
    /// The fast path's passes, one per row chunk.
    chunks: Vec<HostForward>,
    /// Their gradients, summed in chunk order.
    chunk_grads: Vec<Vec<f32>>,
    /// `rows × outputs`.
    head: Vec<f32>,
    /// burn's pass.
    tape: Option<Tape>,
    /// The classifier's pass (after an evaluation forward, whichever engine ran).
    classifier: ClassifierForward,
    /// The burn classifier's training pass.
    classifier_tape: Option<ClassifierTape>,
    /// Dropout multipliers for the next training forward (empty: no dropout).
    dropout: Vec<f32>,
    /// Which engine filled the pass last.
    last: Filled,
}

/// Which part of a [`NetPass`] holds the last forward.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
enum Filled {
    #[default]
    Host,
    Burn,
    Classifier,
    BurnClassifier,
}

/// A burn forward pass: the module it ran with and, for training, its outputs in the graph.
#[derive(Debug)]
struct Tape {
    net: QNetwork,
    obs: Vec<f32>,
    rows: usize,
    /// `(head, embedding)`, taken by the first backward.
    outputs: Option<(Tensor<2>, Tensor<2>)>,
    embedding: Vec<f32>,
}

/// A burn classifier's training forward: its inputs (to run it again for a second backward)
/// and its outputs in the graph.
#[derive(Debug)]
struct ClassifierTape {
    params: Tensor<1>,
    images: Vec<f32>,
    mask: Vec<f32>,
    rows: usize,
    /// `(logits, embedding)`, taken by the first backward.
    outputs: Option<(Tensor<2>, Tensor<2>)>,
    embedding: Vec<f32>,
}

impl NetPass {
    /// The head outputs of the last forward, `rows × outputs`.
    pub fn head(&self) -> &[f32] {
        &self.head
    }

    /// The embedding of the last forward, `rows × width`.
    pub fn embedding(&self) -> Vec<f32> {
        match (self.last, &self.tape) {
            (Filled::Burn, Some(t)) => t.embedding.clone(),
            (Filled::Classifier, _) => self.classifier.embedding().to_vec(),
            (Filled::BurnClassifier, _) => match &self.classifier_tape {
                Some(t) => t.embedding.clone(),
                None => self.classifier.embedding().to_vec(),
            },
            _ => crate::chunks::gather(&self.chunks, |f| f.embedding()),
        }
    }

    /// Sets the dropout multipliers (one per image and dropout channel, as
    /// [`ClassifierNet::dropout_mask`] draws them) the next training forward applies;
    /// networks without dropout ignore them.
    pub fn set_dropout(&mut self, mask: Vec<f32>) {
        self.dropout = mask;
    }

    /// The classifier's activations (logits, each conv's post-ReLU map, each trunk layer's
    /// output) after an evaluation forward (`train = false`) of either classifier engine.
    pub fn classifier(&self) -> &ClassifierForward {
        &self.classifier
    }
}

impl TrainableNet for HostQNet {
    fn engine(&self) -> &'static str {
        "host"
    }

    fn embedding_dim(&self) -> usize {
        HostQNet::embedding_dim(self)
    }

    fn trunk_weights(&self) -> &[WeightSlot] {
        HostQNet::trunk_weights(self)
    }

    fn forward(&self, params: &[f32], obs: &[f32], rows: usize, train: bool, pass: &mut NetPass) {
        let obs_size = obs.len().checked_div(rows).unwrap_or(0);
        pass.tape = None;
        pass.last = Filled::Host;
        crate::chunks::forward(self, params, obs, obs_size, rows, train, &mut pass.chunks);
        pass.head.clear();
        for f in &pass.chunks {
            pass.head.extend_from_slice(&f.q);
        }
    }

    fn backward(
        &self,
        params: &[f32],
        pass: &mut NetPass,
        d_head: &[f32],
        d_embedding: Option<EmbeddingGrad<'_>>,
        grads: &mut [f32],
    ) {
        crate::chunks::backward(
            self,
            params,
            &mut pass.chunks,
            d_head,
            d_embedding,
            HostQNet::embedding_dim(self),
            &mut pass.chunk_grads,
            grads,
        );
    }

    fn report(
        &self,
        params: &[f32],
        obs: &[f32],
        rows: usize,
        probe: &SigReg,
        step: u64,
    ) -> Result<RepresentationReport, AgentError> {
        host_report(self, params, obs, rows, probe, step)
    }

    fn host(&self) -> Option<&HostQNet> {
        Some(self)
    }
}

/// A network on burn: the module of `config`, loaded with the flat parameters at every
/// forward, differentiated by autodiff.
pub struct BurnNet {
    /// The module (on the autodiff device); its values are replaced at each forward.
    template: QNetwork,
    layout: InputLayout,
    param_layout: ParamLayout,
    /// Applies the simplicial layer, when the run's regularizer is one.
    regularizer: BuiltRegularizer,
    device: Device,
    trunk_weights: Vec<WeightSlot>,
    width: usize,
}

impl BurnNet {
    /// The burn network `net` built from `spec`, whose parameters are laid out as
    /// `param_layout` (the flattened `net`), or why that layout is not the spec's. `device`
    /// must have autodiff on.
    pub fn new(
        net: QNetwork,
        spec: &NetworkSpec,
        param_layout: ParamLayout,
        regularizer: BuiltRegularizer,
        device: &Device,
    ) -> Result<Self, String> {
        let trunk_weights = trunk_weight_slots(spec, &param_layout)?;
        Ok(Self {
            template: net,
            layout: spec.input,
            param_layout,
            regularizer,
            device: device.clone(),
            trunk_weights,
            width: spec.embedding_dim(),
        })
    }

    fn run(
        &self,
        net: &QNetwork,
        obs: &[f32],
        rows: usize,
        device: &Device,
    ) -> crate::torso::QOutput {
        net.forward(self.layout.prepare(obs, rows, device), &self.regularizer)
    }
}

/// The trunk's weight matrices of `spec` ([`crate::spec::TrunkSpec::denses`], the fast
/// path's order) at their offsets in `layout`.
fn trunk_weight_slots(spec: &NetworkSpec, layout: &ParamLayout) -> Result<Vec<WeightSlot>, String> {
    let mut index = params::ParamIndex::new(layout);
    spec.trunk
        .denses()
        .into_iter()
        .map(|d| {
            Ok(WeightSlot {
                offset: index.offset(&d.weight, &[d.d_in, d.d_out])?,
                d_in: d.d_in,
                d_out: d.d_out,
            })
        })
        .collect()
}

/// Σ d_head · head + Σ d_embedding · embedding: the scalar whose autodiff backward is the
/// parameter gradient of a burn engine's pass (`d_head` and `d_embedding` on the host).
fn surrogate(
    head: Tensor<2>,
    embedding: Tensor<2>,
    d_head: &[f32],
    d_embedding: Option<EmbeddingGrad<'_>>,
    device: &Device,
) -> Tensor<1> {
    let [rows, outputs] = head.dims();
    let dh = Tensor::<2>::from_data(TensorData::new(d_head.to_vec(), [rows, outputs]), device);
    let mut total = (head * dh).sum();
    if let Some(dz) = d_embedding {
        let [_, width] = embedding.dims();
        let dz = crate::chunks::dense_embedding_grad(dz, rows * width);
        let dz = Tensor::<2>::from_data(TensorData::new(dz, [rows, width]), device);
        total = total + (embedding * dz).sum();
    }
    total
}

fn to_host(t: Tensor<2>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().expect("f32 values")
}

impl TrainableNet for BurnNet {
    fn engine(&self) -> &'static str {
        "burn"
    }

    fn embedding_dim(&self) -> usize {
        self.width
    }

    fn trunk_weights(&self) -> &[WeightSlot] {
        &self.trunk_weights
    }

    fn forward(&self, params: &[f32], obs: &[f32], rows: usize, train: bool, pass: &mut NetPass) {
        pass.chunks.clear();
        pass.last = Filled::Burn;
        let net = params::load(self.template.clone(), params, &self.param_layout);
        if train {
            let out = self.run(&net, obs, rows, &self.device);
            let embedding = out.torso.embedding;
            pass.head = to_host(out.q.clone().detach());
            pass.tape = Some(Tape {
                net,
                obs: obs.to_vec(),
                rows,
                embedding: to_host(embedding.clone().detach()),
                outputs: Some((out.q, embedding)),
            });
        } else {
            let device = self.device.clone().without_autodiff();
            let out = self.run(&net.valid(), obs, rows, &device);
            pass.head = to_host(out.q);
            pass.tape = Some(Tape {
                net,
                obs: Vec::new(),
                rows,
                embedding: to_host(out.torso.embedding),
                outputs: None,
            });
        }
    }

    fn backward(
        &self,
        _params: &[f32],
        pass: &mut NetPass,
        d_head: &[f32],
        d_embedding: Option<EmbeddingGrad<'_>>,
        grads: &mut [f32],
    ) {
        let tape = pass
            .tape
            .as_mut()
            .expect("a training forward before backward");
        let rows = tape.rows;
        // A second backward of the same pass (the regularizer's share) runs forward again:
        // the first consumed the graph.
        let (head, embedding) = match tape.outputs.take() {
            Some(o) => o,
            None => {
                let out = self.run(&tape.net, &tape.obs, rows, &self.device);
                (out.q, out.torso.embedding)
            }
        };
        let g = surrogate(head, embedding, d_head, d_embedding, &self.device).backward();
        grads.copy_from_slice(&params::flatten_grads(&tape.net, &g));
    }

    fn report(
        &self,
        params: &[f32],
        obs: &[f32],
        rows: usize,
        probe: &SigReg,
        step: u64,
    ) -> Result<RepresentationReport, AgentError> {
        let net = params::load(self.template.clone(), params, &self.param_layout).valid();
        let device = self.device.clone().without_autodiff();
        let out = self.run(&net, obs, rows, &device);
        torso_report(&out.torso, probe, step)
    }

    fn host(&self) -> Option<&HostQNet> {
        None
    }
}

impl TrainableNet for ClassifierNet {
    fn engine(&self) -> &'static str {
        "host"
    }

    fn embedding_dim(&self) -> usize {
        ClassifierNet::embedding_dim(self)
    }

    fn trunk_weights(&self) -> &[WeightSlot] {
        ClassifierNet::trunk_weights(self)
    }

    /// With `train`, the pass's dropout multipliers are applied ([`NetPass::set_dropout`]).
    fn forward(&self, params: &[f32], obs: &[f32], rows: usize, train: bool, pass: &mut NetPass) {
        pass.last = Filled::Classifier;
        let mask: &[f32] = if train { &pass.dropout } else { &[] };
        self.forward_into(params, obs, rows, mask, &mut pass.classifier);
        pass.head.clear();
        pass.head.extend_from_slice(&pass.classifier.logits);
    }

    fn backward(
        &self,
        params: &[f32],
        pass: &mut NetPass,
        d_head: &[f32],
        d_embedding: Option<EmbeddingGrad<'_>>,
        grads: &mut [f32],
    ) {
        let rows = d_head.len() / self.classes().max(1);
        let width = ClassifierNet::embedding_dim(self);
        let dense;
        let dz = match d_embedding {
            Some(EmbeddingGrad::Dense(d)) => Some(d),
            Some(other) => {
                dense = crate::chunks::dense_embedding_grad(other, rows * width);
                Some(dense.as_slice())
            }
            None => None,
        };
        ClassifierNet::backward(self, params, &mut pass.classifier, d_head, dz, grads);
    }

    fn report(
        &self,
        params: &[f32],
        obs: &[f32],
        rows: usize,
        probe: &SigReg,
        step: u64,
    ) -> Result<RepresentationReport, AgentError> {
        let mut f = ClassifierForward::default();
        self.forward_into(params, obs, rows, &[], &mut f);
        classifier_report(self, &f, rows, probe, step)
    }

    fn host(&self) -> Option<&HostQNet> {
        None
    }
}

impl TrainableNet for BurnClassifier {
    fn engine(&self) -> &'static str {
        "burn"
    }

    fn embedding_dim(&self) -> usize {
        self.net().embedding_dim()
    }

    fn trunk_weights(&self) -> &[WeightSlot] {
        self.net().trunk_weights()
    }

    /// As [`ClassifierNet`]'s: with `train`, the pass's dropout multipliers are applied.
    fn forward(&self, params: &[f32], obs: &[f32], rows: usize, train: bool, pass: &mut NetPass) {
        pass.last = Filled::BurnClassifier;
        if train {
            let p = self.params_tensor(params, self.device());
            let out = self.run(&p, obs, rows, &pass.dropout, self.device());
            pass.head = to_host(out.logits.clone().detach());
            pass.classifier_tape = Some(ClassifierTape {
                params: p,
                images: obs.to_vec(),
                mask: pass.dropout.clone(),
                rows,
                embedding: to_host(out.embedding.clone().detach()),
                outputs: Some((out.logits, out.embedding)),
            });
        } else {
            let device = self.device().clone().without_autodiff();
            let p = self.params_tensor(params, &device);
            let out = self.run(&p, obs, rows, &[], &device);
            pass.head = to_host(out.logits);
            pass.classifier_tape = None;
            pass.classifier.fill(
                rows,
                pass.head.clone(),
                out.conv.into_iter().map(to_host).collect(),
                out.trunk.into_iter().map(to_host).collect(),
            );
        }
    }

    fn backward(
        &self,
        _params: &[f32],
        pass: &mut NetPass,
        d_head: &[f32],
        d_embedding: Option<EmbeddingGrad<'_>>,
        grads: &mut [f32],
    ) {
        let tape = pass
            .classifier_tape
            .as_mut()
            .expect("a training forward before backward");
        let rows = tape.rows;
        let (logits, embedding) = match tape.outputs.take() {
            Some(o) => o,
            None => {
                let out = self.run(&tape.params, &tape.images, rows, &tape.mask, self.device());
                (out.logits, out.embedding)
            }
        };
        let g = surrogate(logits, embedding, d_head, d_embedding, self.device()).backward();
        let flat: Vec<f32> = tape
            .params
            .grad(&g)
            .expect("the parameters are tracked")
            .into_data()
            .try_to_vec()
            .expect("f32 gradients");
        grads.copy_from_slice(&flat);
    }

    fn report(
        &self,
        params: &[f32],
        obs: &[f32],
        rows: usize,
        probe: &SigReg,
        step: u64,
    ) -> Result<RepresentationReport, AgentError> {
        let mut pass = NetPass::default();
        self.forward(params, obs, rows, false, &mut pass);
        classifier_report(self.net(), &pass.classifier, rows, probe, step)
    }

    fn host(&self) -> Option<&HostQNet> {
        None
    }
}

/// Embedding diagnostics and dormancy of a classifier's evaluation pass `f`.
fn classifier_report(
    net: &ClassifierNet,
    f: &ClassifierForward,
    rows: usize,
    probe: &SigReg,
    step: u64,
) -> Result<RepresentationReport, AgentError> {
    let embedding = Embeddings::from_f32(rows, net.embedding_dim(), f.embedding())
        .map_err(AgentError::Geometry)?;
    let encoder: Vec<ConvActivations> = net
        .conv_maps()
        .iter()
        .enumerate()
        .map(|(i, &(_, _, channels))| ConvActivations {
            data: f.conv_activations(i),
            batch: rows,
            channels,
        })
        .collect();
    let trunk = net
        .trunk_widths()
        .iter()
        .enumerate()
        .map(|(i, &w)| Embeddings::from_f32(rows, w, f.trunk_activations(i)))
        .collect::<Result<Vec<_>, _>>()
        .map_err(AgentError::Geometry)?;
    summarize(&embedding, &encoder, &trunk, probe, step)
}

/// Embedding diagnostics and dormancy of one burn forward pass.
fn torso_report(
    torso: &TorsoOutput,
    probe: &SigReg,
    step: u64,
) -> Result<RepresentationReport, AgentError> {
    let host = |t: &Tensor<2>| -> Result<Embeddings, AgentError> {
        let [r, c] = t.dims();
        let v: Vec<f32> = t.clone().into_data().try_to_vec().expect("f32 activations");
        Embeddings::from_f32(r, c, &v).map_err(AgentError::Geometry)
    };
    let batch = torso.embedding.dims()[0];
    let encoder: Vec<(Vec<f32>, usize)> = torso
        .encoder_activations
        .iter()
        .map(|a| a.channels_last())
        .collect();
    let encoder: Vec<ConvActivations> = encoder
        .iter()
        .map(|(data, channels)| ConvActivations {
            data,
            batch,
            channels: *channels,
        })
        .collect();
    let trunk = torso
        .trunk_activations
        .iter()
        .map(host)
        .collect::<Result<Vec<_>, _>>()?;
    summarize(&host(&torso.embedding)?, &encoder, &trunk, probe, step)
}

/// The network of `spec` for an agent: the fast path or burn, as `engine` (the config key
/// `key`) asks. `net` is the burn module built from `spec` (built first: it fixes the
/// initialisation and the layout `param_layout`).
pub fn build(
    engine: Engine,
    key: &str,
    net: QNetwork,
    spec: &NetworkSpec,
    param_layout: &ParamLayout,
    regularizer: &BuiltRegularizer,
    device: &Device,
) -> Result<Box<dyn TrainableNet>, AgentError> {
    let host = || {
        HostQNet::from_spec(spec, param_layout).map(|h| {
            let simplicial = match regularizer {
                BuiltRegularizer::SimplicialEmbedding(layer) => Some(layer.clone()),
                _ => None,
            };
            h.with_simplicial(simplicial)
        })
    };
    let burn = || -> Result<Box<dyn TrainableNet>, AgentError> {
        let net = BurnNet::new(
            net.clone(),
            spec,
            param_layout.clone(),
            regularizer.clone(),
            device,
        )
        .map_err(|why| AgentError::Config(format!("{key}: the burn network: {why}")))?;
        Ok(Box::new(net))
    };
    Ok(match engine {
        Engine::Burn => burn()?,
        Engine::Auto => match host() {
            Ok(h) => Box::new(h),
            Err(_) => burn()?,
        },
        Engine::Host => Box::new(host().map_err(|why| {
            AgentError::Config(format!(
                "{key} = \"host\": the CPU fast path does not compute this network ({why}); use auto or burn"
            ))
        })?),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::encoders::{EncoderKind, GridPadding};
    use crate::torso::{NetworkConfig, TrunkKind};

    /// burn's trunk weights (read from the layout's names) are the fast path's, in the same
    /// order, for every trunk and encoder: Parseval acts on the same matrices on both engines.
    #[test]
    fn both_engines_see_the_same_trunk_weights() {
        let grid = InputLayout::new(EncoderKind::Minatar, &[6, 5, 3])
            .unwrap()
            .with_grid(GridPadding::Valid, 1.0);
        let flat = InputLayout::Flat { size: 5 };
        let device = Device::flex();
        for layout in [flat, grid] {
            for trunk in [TrunkKind::Mlp, TrunkKind::Residual, TrunkKind::Multiskip] {
                let config = NetworkConfig {
                    encoder: if layout == flat {
                        EncoderKind::Flat
                    } else {
                        EncoderKind::Minatar
                    },
                    conv_channels: 4,
                    layers: 3,
                    blocks: 2,
                    width: 8,
                    trunk,
                    ..Default::default()
                };
                let spec = config.spec(layout, 3, 0.01);
                let net = QNetwork::from_spec(&spec, &device).unwrap();
                let (_, playout) = params::flatten(&net);
                let host = HostQNet::from_spec(&spec, &playout).unwrap();
                let burn =
                    BurnNet::new(net, &spec, playout, BuiltRegularizer::None, &device).unwrap();
                let want = HostQNet::trunk_weights(&host);
                assert!(want.len() >= 3, "{trunk:?} {layout:?}");
                assert_eq!(
                    TrainableNet::trunk_weights(&burn),
                    want,
                    "{trunk:?} {layout:?}"
                );
            }
        }
    }
}
