//! PPO (Schulman et al. 2017) with CleanRL's semantics (docs/algorithms.md §4), plus SIGReg on the
//! trunk.
//!
//! One iteration:
//! 1. roll out `num_envs × num_steps` on the current policy, storing observations, actions,
//!    log-probabilities and values; an episode cut by truncation gets `γ V(s_final)` added to
//!    its last reward (the final observation's value bootstraps it), then its trace is cut;
//! 2. GAE(γ, λ) advantages and returns ([`gae`]);
//! 3. `update_epochs` passes over the shuffled batch in `num_minibatches`: advantages
//!    normalised per minibatch, the clipped surrogate ([`clipped_surrogate`]), the value loss
//!    (clipped as CleanRL's `clip_vloss` when on), the entropy bonus, and λ_sig · SIGReg on the
//!    trunk output (the trunk's last Linear, no activation; docs/algorithms.md §1), all summed, the
//!    global gradient norm clipped, one Adam/RAdam step with the (optionally annealed) learning rate.
//!
//! The network is the shared encoder + trunk of [`crate::torso`] with one Linear head on
//! relu(embedding) whose outputs are the actor's (logits, or the Gaussian's means) followed
//! by the critic's value: a single head of `A + 1` outputs is two heads on the same input.
//! The actor columns start with orthogonal gain 0.01 and the critic column with gain 1, as
//! separate heads would. Continuous actions use a state-independent log-std vector (CleanRL's
//! continuous PPO), stored after the network's parameters in the flat vector; sampled actions
//! are clipped to the action box only where they enter the environment.
//!
//! The forward and backward passes are [`crate::host_net`]'s (CPU, by hand, checked against
//! burn autodiff): the classic-control MLP, the MinAtar network and the Nature CNN
//! ([`crate::host_conv`]).

use rand::RngExt;
use rand_distr::{Distribution as _, StandardNormal};
use serde::{Deserialize, Serialize};

use burn::tensor::Device;
use isorl_envs::{Space, VecEnv};
use isorl_geometry::rng::{mix64, stream};
use isorl_geometry::{Regularizer, SigReg, SigRegConfig};
use std::cell::RefCell;
use std::sync::Arc;

use crate::agent::{
    argmax, measure_gradient, ActionBatch, Counters, GreedyPolicy, LandscapeRequest,
    RepresentationReport,
};
use crate::encoders::InputLayout;
use crate::error::AgentError;
use crate::host_net::{HostForward, HostQNet};
use crate::host_ops::sized;
use crate::host_regularizer::HostRegularizer;
use crate::landscape::{self, GroupHvp, HessianReport};
use crate::optim::{OptimizerConfig, OptimizerKind, OptimizerState};
use crate::params;
use crate::rollout_obs::RolloutObs;
use crate::spec::NetworkSpec;
use crate::torso::{NetworkConfig, QNetwork};
use crate::trainable::{Engine, NetPass, TrainableNet};

/// PPO hyper-parameters. Defaults are CleanRL's `ppo.py` (CartPole).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Parallel environments.
    pub num_envs: usize,
    /// Steps per environment per rollout.
    pub num_steps: usize,
    /// Minibatches per epoch (must divide `num_envs × num_steps`).
    pub num_minibatches: usize,
    /// Passes over each rollout.
    pub update_epochs: usize,
    /// Learning rate (the start of the annealing when `anneal_lr`).
    pub lr: f64,
    /// Linear annealing of the learning rate to 0 over the run.
    pub anneal_lr: bool,
    /// Discount γ.
    pub gamma: f64,
    /// GAE's λ.
    pub gae_lambda: f64,
    /// Normalise advantages per minibatch.
    pub norm_adv: bool,
    /// Surrogate clipping ε.
    pub clip_coef: f64,
    /// Clip the value loss around the rollout's values (by `clip_coef`).
    pub clip_vloss: bool,
    /// Entropy bonus coefficient.
    pub ent_coef: f64,
    /// Value loss coefficient.
    pub vf_coef: f64,
    /// Global gradient norm clip (0 = off).
    pub max_grad_norm: f64,
    /// Stop an iteration's epochs early once the approximate KL exceeds this (0 = never).
    pub target_kl: f64,
    /// Adam (CleanRL) or RAdam, with their β and ε.
    pub optimizer: OptimizerConfig,
    /// Initial log standard deviation of the Gaussian policy (continuous actions).
    pub log_std_init: f64,
    /// Normalise observations by running statistics (clip ±10), as Gymnasium's wrapper.
    pub normalize_obs: bool,
    /// Scale rewards by the running std of the discounted return (clip ±10), as Gymnasium's.
    pub normalize_reward: bool,
    /// Separate actor and critic networks, each an encoder and trunk of `network` with its
    /// own head (gymnax-blines' `CategoricalSeparateMLP`); off, one trunk feeds both heads
    /// (CleanRL's and the paper's PPO). SIGReg acts on every trunk's embedding: with separate
    /// networks it is the sum of the actor's and the critic's terms.
    pub separate_critic: bool,
    /// Bootstrap truncated episodes from V(final observation); off treats truncation as
    /// termination, as gymnax-blines does.
    pub bootstrap_truncated: bool,
    /// `auto` (the CPU fast path where the network allows it, burn otherwise), `burn` or
    /// `host`. Left out of saved configs while `auto`.
    #[serde(skip_serializing_if = "Engine::is_auto")]
    pub engine: Engine,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            num_envs: 4,
            num_steps: 128,
            num_minibatches: 4,
            update_epochs: 4,
            lr: 2.5e-4,
            anneal_lr: true,
            gamma: 0.99,
            gae_lambda: 0.95,
            norm_adv: true,
            clip_coef: 0.2,
            clip_vloss: true,
            ent_coef: 0.01,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            target_kl: 0.0,
            optimizer: OptimizerConfig {
                kind: OptimizerKind::Adam,
                eps: 1e-5,
                ..Default::default()
            },
            log_std_init: 0.0,
            normalize_obs: false,
            normalize_reward: false,
            separate_critic: false,
            bootstrap_truncated: true,
            engine: Engine::Auto,
        }
    }
}

impl PpoConfig {
    /// Transitions per rollout.
    pub fn batch_size(&self) -> usize {
        self.num_envs * self.num_steps
    }

    /// Checks what the types do not, naming the key.
    pub fn check(&self) -> Result<(), AgentError> {
        let bad = |m: String| Err(AgentError::Config(m));
        for (name, v) in [
            ("ppo.num_envs", self.num_envs),
            ("ppo.num_steps", self.num_steps),
            ("ppo.num_minibatches", self.num_minibatches),
            ("ppo.update_epochs", self.update_epochs),
        ] {
            if v == 0 {
                return bad(format!("{name} must be at least 1"));
            }
        }
        if !self.batch_size().is_multiple_of(self.num_minibatches) {
            return bad(format!(
                "ppo.num_minibatches = {} does not divide the rollout of {} transitions",
                self.num_minibatches,
                self.batch_size()
            ));
        }
        if !(self.lr.is_finite() && self.lr >= 0.0) {
            return bad(format!(
                "ppo.lr = {} must be a number ≥ 0 (0 freezes the network)",
                self.lr
            ));
        }
        if !(self.clip_coef.is_finite() && self.clip_coef > 0.0) {
            return bad(format!(
                "ppo.clip_coef = {} must be a positive number",
                self.clip_coef
            ));
        }
        for (name, v) in [
            ("ppo.gamma", self.gamma),
            ("ppo.gae_lambda", self.gae_lambda),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(format!("{name} = {v} must be in [0, 1]"));
            }
        }
        for (name, v) in [
            ("ppo.ent_coef", self.ent_coef),
            ("ppo.vf_coef", self.vf_coef),
            ("ppo.max_grad_norm", self.max_grad_norm),
            ("ppo.target_kl", self.target_kl),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("{name} = {v} must be a number ≥ 0"));
            }
        }
        if !(self.log_std_init.is_finite() && self.log_std_init.abs() <= 20.0) {
            return bad(format!(
                "ppo.log_std_init = {} must be a number in [-20, 20]",
                self.log_std_init
            ));
        }
        self.optimizer
            .check("ppo.optimizer")
            .map_err(AgentError::Config)
    }
}

/// GAE(γ, λ) over a `[step][env]` rollout. `done[t·n + i]` says env i's episode ended at
/// step t (terminated or truncated; a truncated step's reward already carries γ V(s_final)),
/// `values` are V(s_t) and `last_values` V(s_T) of the observations after the rollout.
/// Returns (advantages, returns = advantages + values).
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    done: &[bool],
    last_values: &[f32],
    n: usize,
    gamma: f32,
    lambda: f32,
) -> (Vec<f32>, Vec<f32>) {
    let len = rewards.len();
    assert!(n > 0 && len.is_multiple_of(n), "a [step][env] rollout");
    assert_eq!(values.len(), len);
    assert_eq!(done.len(), len);
    assert_eq!(last_values.len(), n);
    let steps = len / n;
    let mut adv = vec![0.0f32; len];
    let mut next_adv = vec![0.0f32; n];
    for t in (0..steps).rev() {
        for i in 0..n {
            let k = t * n + i;
            let next_value = if t + 1 < steps {
                values[k + n]
            } else {
                last_values[i]
            };
            let live = if done[k] { 0.0 } else { 1.0 };
            let delta = rewards[k] + gamma * next_value * live - values[k];
            let a = delta + gamma * lambda * live * next_adv[i];
            adv[k] = a;
            next_adv[i] = a;
        }
    }
    let returns = adv.iter().zip(values).map(|(a, v)| a + v).collect();
    (adv, returns)
}

/// The clipped surrogate of one sample, to be minimised: `max(−A r, −A clip(r, 1 ± ε))`, and
/// its derivative in r: `−A` where the unclipped term is the larger (the same value inside
/// the clip range), 0 where clipping holds it (A > 0 with r > 1 + ε, A < 0 with r < 1 − ε).
pub fn clipped_surrogate(advantage: f32, ratio: f32, clip: f32) -> (f32, f32) {
    let unclipped = -advantage * ratio;
    let clipped = -advantage * ratio.clamp(1.0 - clip, 1.0 + clip);
    if unclipped >= clipped {
        (unclipped, -advantage)
    } else {
        (clipped, 0.0)
    }
}

/// log N(a; μ, σ²) summed over dimensions, σ = exp(log_std).
pub fn gaussian_log_prob(action: &[f32], mean: &[f32], log_std: &[f32]) -> f32 {
    let half_log_2pi = 0.5 * (2.0 * std::f32::consts::PI).ln();
    action
        .iter()
        .zip(mean)
        .zip(log_std)
        .map(|((a, m), s)| {
            let z = (a - m) / s.exp();
            -0.5 * z * z - s - half_log_2pi
        })
        .sum()
}

/// Entropy of a diagonal Gaussian: Σ (log σ + ½ (1 + log 2π)).
pub fn gaussian_entropy(log_std: &[f32]) -> f32 {
    let c = 0.5 * (1.0 + (2.0 * std::f32::consts::PI).ln());
    log_std.iter().map(|s| s + c).sum()
}

/// `log softmax(logits)` into `out`.
fn log_softmax(logits: &[f32], out: &mut [f32]) {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let lse = max + logits.iter().map(|l| (l - max).exp()).sum::<f32>().ln();
    out.iter_mut().zip(logits).for_each(|(o, l)| *o = l - lse);
}

/// Running mean and variance of a stream of vectors, merged batch by batch (Chan et al.), as
/// Gymnasium's `RunningMeanStd` (count starts at 1e-4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunningMeanStd {
    pub mean: Vec<f64>,
    pub var: Vec<f64>,
    pub count: f64,
}

impl RunningMeanStd {
    /// Zero mean, unit variance, for vectors of `dim`.
    pub fn new(dim: usize) -> Self {
        Self {
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
            count: 1e-4,
        }
    }

    /// Merges a batch of `rows` vectors.
    pub fn update(&mut self, batch: &[f32], rows: usize) {
        let dim = self.mean.len();
        if rows == 0 {
            return;
        }
        let n = rows as f64;
        for j in 0..dim {
            let mean = (0..rows).map(|r| batch[r * dim + j] as f64).sum::<f64>() / n;
            let var = (0..rows)
                .map(|r| (batch[r * dim + j] as f64 - mean).powi(2))
                .sum::<f64>()
                / n;
            let delta = mean - self.mean[j];
            let total = self.count + n;
            let m2 = self.var[j] * self.count + var * n + delta * delta * self.count * n / total;
            self.mean[j] += delta * n / total;
            self.var[j] = m2 / total;
        }
        self.count += n;
    }

    /// `clip((x − mean) / √(var + 1e-8), ±10)` in place, rows of `dim`.
    pub fn normalize(&self, x: &mut [f32]) {
        let dim = self.mean.len();
        for row in x.chunks_exact_mut(dim) {
            for ((v, m), s) in row.iter_mut().zip(&self.mean).zip(&self.var) {
                *v = (((*v as f64 - m) / (s + 1e-8).sqrt()).clamp(-10.0, 10.0)) as f32;
            }
        }
    }
}

/// Means over one iteration's gradient steps.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PpoStats {
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    /// CleanRL's `approx_kl`: mean of (r − 1) − log r.
    pub approx_kl: f64,
    /// Fraction of samples whose ratio left the clip range.
    pub clip_fraction: f64,
    /// 1 − Var(returns − values) / Var(returns) over the rollout.
    pub explained_variance: f64,
    /// The regularizer's value (0 when off).
    pub reg_loss: f64,
    /// `sigreg_real`, `sigreg_imag` when SIGReg is on.
    pub reg_terms: Vec<(&'static str, f64)>,
    /// Global gradient norm before clipping.
    pub grad_norm: f64,
    /// On the iteration's first minibatch (regularizer on): the task loss's and λ·regularizer's
    /// gradient norms before clipping and their cosine (see [`crate::agent::GradientSplit`]).
    pub grad_split: Option<crate::agent::GradientSplit>,
    /// How much the iteration's update changed the policy and the embedding.
    pub churn: Option<crate::agent::Churn>,
    /// The gradient's norm per parameter group before clipping (`grad_norm_encoder`, ...),
    /// mean over the steps.
    pub grad_groups: Vec<(&'static str, f64)>,
    /// Mean cosine between consecutive minibatch gradients (before clipping) within the
    /// iteration (at least two minibatch steps).
    pub grad_cosine: Option<f64>,
    /// The loss landscape before and after this iteration's update, where it was requested,
    /// and the seconds the two measurements took.
    pub hessian: Option<(HessianReport, HessianReport, f64)>,
    /// Learning rate of the last step.
    pub lr: f64,
    /// Mean value estimate of the rollout.
    pub value_mean: f64,
}

/// Observations of the rollout (its first) on which churn is measured.
const CHURN_PROBE: usize = 128;

/// What a checkpoint holds of the agent.
#[derive(Debug, Clone, PartialEq)]
pub struct PpoState {
    /// Flat parameters (network, then the log-std for continuous actions).
    pub params: Vec<f32>,
    pub optimizer: OptimizerState,
    pub counters: Counters,
    /// Normalisation statistics and the per-env discounted returns (serialisable).
    pub normalizers: Normalizers,
}

/// Observation and reward normalisation state.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Normalizers {
    pub obs: Option<RunningMeanStd>,
    pub ret: Option<RunningMeanStd>,
    /// Discounted return so far of each environment (for the reward scale).
    pub returns: Vec<f64>,
}

/// Discrete or continuous policy head.
#[derive(Debug, Clone, PartialEq)]
enum Policy {
    Categorical {
        actions: usize,
    },
    Gaussian {
        dim: usize,
        low: Vec<f32>,
        high: Vec<f32>,
    },
}

impl Policy {
    fn outputs(&self) -> usize {
        match self {
            Policy::Categorical { actions } => *actions,
            Policy::Gaussian { dim, .. } => *dim,
        }
    }

    /// The deterministic actions of the actor's output rows (`width` values each, the
    /// policy's outputs first): argmax of the logits, or the mean clipped to the box.
    fn greedy(&self, out: &[f32], width: usize) -> ActionBatch {
        match self {
            Policy::Categorical { actions } => ActionBatch::Discrete(
                out.chunks_exact(width)
                    .map(|row| argmax(&row[..*actions]))
                    .collect(),
            ),
            Policy::Gaussian { dim, low, high } => {
                let mut a = Vec::with_capacity(out.len() / width * dim);
                for row in out.chunks_exact(width) {
                    for d in 0..*dim {
                        a.push(row[d].clamp(low[d], high[d]));
                    }
                }
                ActionBatch::Continuous(a)
            }
        }
    }
}

/// PPO's evaluation policy at one moment: the actor under a copy of its parameters, on
/// observations normalised with a copy of the statistics.
struct PpoPolicy {
    actor: Arc<dyn TrainableNet>,
    params: Vec<f32>,
    /// Outputs per row of the actor (the value too, with a shared trunk).
    width: usize,
    policy: Policy,
    obs_rms: Option<RunningMeanStd>,
    pass: NetPass,
}

impl GreedyPolicy for PpoPolicy {
    fn greedy_actions(&mut self, raw_obs: &[f32], batch: usize) -> ActionBatch {
        let mut obs = raw_obs.to_vec();
        if let Some(rms) = &self.obs_rms {
            rms.normalize(&mut obs);
        }
        self.actor
            .forward(&self.params, &obs, batch, false, &mut self.pass);
        self.policy.greedy(self.pass.head(), self.width)
    }
}

#[derive(Debug, Default, Clone)]
struct Rollout {
    /// Observations as the network saw them: normalised floats with `ppo.normalize_obs`,
    /// else as the env made them (bytes where it makes bytes, see [`RolloutObs`]).
    obs: RolloutObs,
    /// Discrete indices as f32, or continuous actions (unclipped), `batch × act_width`.
    actions: Vec<f32>,
    log_probs: Vec<f32>,
    values: Vec<f32>,
    rewards: Vec<f32>,
    done: Vec<bool>,
}

impl Rollout {
    /// Empties the buffers for `transitions` transitions of `obs_size` observations and
    /// `act_width` actions, keeping their memory. With `raw_obs` (no normalisation) the
    /// observations are kept as `env` makes them.
    fn start(
        &mut self,
        transitions: usize,
        obs_size: usize,
        act_width: usize,
        raw_obs: bool,
        env: &dyn VecEnv,
    ) {
        let bytes = raw_obs && env.observation_bytes().is_some();
        self.obs.start(transitions * obs_size, bytes);
        for (v, per_transition) in [
            (&mut self.actions, act_width),
            (&mut self.log_probs, 1),
            (&mut self.values, 1),
            (&mut self.rewards, 1),
        ] {
            v.clear();
            v.reserve(transitions * per_transition);
        }
        self.done.clear();
        self.done.reserve(transitions);
    }
}

mod purpose {
    pub const ACT: u64 = 0x5050_4f41_4354;
    pub const SHUFFLE: u64 = 0x5050_4f53_4855;
    pub const SAMPLE: u64 = 0x5050_4f53_414d;
    pub const OPTIMIZER: u64 = 0x5050_4f4f_5054;
    pub const REGULARIZER: u64 = 0x5050_4f52_4547;
    pub const CRITIC_INIT: u64 = 0x5050_4f43_5249;
    pub const LECUN_INIT: u64 = 0x5050_4f4c_4543;
    pub const LANDSCAPE: u64 = 0x5050_4f4c_414e;
}

/// One forward pass of the agent's networks.
#[derive(Debug, Default)]
struct PpoPass {
    /// The actor's network (with the shared trunk: both heads), the whole batch at once (the
    /// landscape's products).
    actor: HostForward,
    /// The separate critic's network, likewise.
    critic: HostForward,
    /// The actor's and the critic's passes: training and acting.
    actors: NetPass,
    critics: NetPass,
    /// `[batch, policy outputs + 1]`: the policy's outputs, then the value.
    out: Vec<f32>,
}

/// The PPO agent: network, optimizer, normalisers and counters.
pub struct Ppo {
    config: PpoConfig,
    /// The actor's network (with the shared trunk: both heads), and the separate critic's.
    specs: (NetworkSpec, Option<NetworkSpec>),
    layout: InputLayout,
    policy: Policy,
    /// The policy network (with a shared trunk it also computes the value, its last output).
    actor: Arc<dyn TrainableNet>,
    /// The separate critic network (one output), whose parameters follow the actor's.
    critic: Option<Arc<dyn TrainableNet>>,
    /// Network parameters (actor, then critic), then the log-std (continuous).
    params: Vec<f32>,
    /// Parameters of the actor's network (all the network's with a shared trunk).
    actor_len: usize,
    net_len: usize,
    param_layout: params::ParamLayout,
    optimizer: OptimizerState,
    reg_coef: f64,
    probe: SigReg,
    seed: u64,
    total_steps: u64,
    counters: Counters,
    normalizers: Normalizers,
    rollout: Rollout,
    pass: PpoPass,
    grads: Vec<f32>,
    /// The regularizer with its reused buffers (network 0 the actor, 1 the separate critic;
    /// a cell because the loss is computed through `&self`).
    regularizer: RefCell<HostRegularizer>,
    /// Flat ranges of the parameter groups with parameters, for `grad_norm_<group>`.
    grad_groups: Vec<(&'static str, Vec<(usize, usize)>)>,
    /// The previous minibatch gradient of this iteration (for `grad_cosine`).
    prev_grad: crate::agent::PreviousGradient,
    /// The landscape measurement asked of the next iteration.
    landscape: Option<LandscapeRequest>,
}

impl Ppo {
    /// A fresh agent for environments with `observation` and `action` spaces, with any
    /// regularizer. `device` builds the initial network (burn's orthogonal init) and, on the
    /// burn engine, computes it (it must have autodiff on then).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        config: PpoConfig,
        network: &NetworkConfig,
        regularizer: &Regularizer,
        reg_coef: f64,
        observation: &Space,
        action: &Space,
        total_steps: u64,
        seed: u64,
        device: &Device,
    ) -> Result<Self, AgentError> {
        config.check()?;
        if !(reg_coef >= 0.0 && reg_coef.is_finite()) {
            return Err(AgentError::Config(format!(
                "reg_coef: {reg_coef} must be a number ≥ 0"
            )));
        }
        let policy = match action {
            Space::Discrete(n) => Policy::Categorical { actions: *n },
            Space::Box { low, high, .. } => Policy::Gaussian {
                dim: low.len(),
                low: low.clone(),
                high: high.clone(),
            },
        };
        let shape = match observation {
            Space::Box { shape, .. } => shape.clone(),
            Space::Discrete(_) => vec![1],
        };
        let layout = network
            .input_layout(&shape)
            .map_err(|e| AgentError::Config(format!("network.encoder: {e}")))?;
        let separate = config.separate_critic;
        let actor_outputs = policy.outputs() + usize::from(!separate);
        device.seed(seed);
        // The burn module fixes the initialisation and the layout, whichever engine trains it.
        // Head gains: the actor's 0.01, the critic's 1 (its column is drawn below, as a
        // random unit vector from its own stream; with a shared torso it is the actor head's
        // last column, which the spec, one gain per layer, does not show).
        let actor_spec = network.spec(layout, actor_outputs, 0.01);
        let critic_spec = network.spec(layout, 1, 1.0);
        let module = |spec: &NetworkSpec| {
            let net = QNetwork::from_spec(spec, device)
                .map_err(|e| AgentError::Config(format!("network: {e}")))?;
            let (params, param_layout) = params::flatten(&net);
            Ok::<_, AgentError>((net, params, param_layout))
        };
        let (actor_module, mut params, mut param_layout) = module(&actor_spec)?;
        let actor_layout = param_layout.clone();
        let actor_len = params.len();
        let critic_module = if separate {
            let (critic_net, critic_params, critic_layout) = module(&critic_spec)?;
            let own_layout = critic_layout.clone();
            param_layout
                .slots
                .extend(critic_layout.slots.into_iter().map(|s| params::ParamSlot {
                    name: format!("critic.{}", s.name),
                    offset: s.offset + actor_len,
                    shape: s.shape,
                }));
            params.extend(critic_params);
            Some((critic_net, own_layout))
        } else {
            None
        };
        let net_len = params.len();
        if let Some(bias_max) = network.lecun_init_bias_max() {
            let mut rng = stream(seed, 0, purpose::LECUN_INIT);
            let refused = |why: String| {
                AgentError::Config(format!(
                    "network.init = \"lecun_normal\" is implemented on the fast path's networks: {why}"
                ))
            };
            let actor = HostQNet::from_spec(&actor_spec, &actor_layout).map_err(refused)?;
            actor.lecun_normal_init(&mut params[..actor_len], bias_max, &mut rng)?;
            if let Some((_, critic_layout)) = &critic_module {
                let critic = HostQNet::from_spec(&critic_spec, critic_layout).map_err(refused)?;
                critic.lecun_normal_init(&mut params[actor_len..net_len], bias_max, &mut rng)?;
            }
        } else {
            // The critic column: orthogonal init of a 1-output layer is a random unit vector
            // (gain 1); the heads are the layouts' last weight matrices.
            let head_w = param_layout
                .slots
                .iter()
                .rev()
                .find(|s| s.shape.len() == 2)
                .expect("a head weight")
                .clone();
            let (width, cols) = (head_w.shape[0], head_w.shape[1]);
            let mut rng = stream(seed, 0, purpose::CRITIC_INIT);
            let g: Vec<f64> = (0..width)
                .map(|_| StandardNormal.sample(&mut rng))
                .collect();
            let norm = g.iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-12);
            for (r, x) in g.iter().enumerate() {
                params[head_w.offset + r * cols + cols - 1] = (x / norm) as f32;
            }
        }
        if let Policy::Gaussian { dim, .. } = policy {
            params.extend(std::iter::repeat_n(config.log_std_init as f32, dim));
            param_layout.slots.push(params::ParamSlot {
                name: "log_std".into(),
                shape: vec![dim],
                offset: net_len,
            });
        }
        let reg_seed = mix64(seed ^ purpose::REGULARIZER);
        let built = regularizer
            .build(network.width, reg_seed)
            .map_err(|e| AgentError::Config(format!("regularizer: {e}")))?;
        let trainable = |net, spec: &NetworkSpec, layout_of: &params::ParamLayout| {
            crate::trainable::build(
                config.engine,
                "ppo.engine",
                net,
                spec,
                layout_of,
                &built,
                device,
            )
        };
        let actor = trainable(actor_module, &actor_spec, &actor_layout)?.into();
        let critic = match critic_module {
            Some((net, critic_layout)) => {
                Some(trainable(net, &critic_spec, &critic_layout)?.into())
            }
            None => None,
        };
        let host_reg = HostRegularizer::new(built);
        // Diagnostics always measure SIGReg, with the run's settings when it is SIGReg.
        let probe_cfg = match regularizer {
            Regularizer::SigReg(c) => c.clone(),
            _ => SigRegConfig::default(),
        };
        let probe = probe_cfg
            .build(reg_seed)
            .map_err(|e| AgentError::Config(format!("regularizer: {e}")))?;
        let obs_dim = layout.obs_size();
        let normalizers = Normalizers {
            obs: config.normalize_obs.then(|| RunningMeanStd::new(obs_dim)),
            ret: config.normalize_reward.then(|| RunningMeanStd::new(1)),
            returns: vec![0.0; config.num_envs],
        };
        let grad_groups = crate::agent::group_ranges(&param_layout);
        Ok(Self {
            optimizer: config
                .optimizer
                .init(&param_layout, mix64(seed ^ purpose::OPTIMIZER)),
            config,
            layout,
            policy,
            actor,
            critic,
            params,
            actor_len,
            net_len,
            param_layout,
            reg_coef,
            probe,
            seed,
            total_steps,
            counters: Counters::default(),
            normalizers,
            rollout: Rollout::default(),
            pass: PpoPass::default(),
            regularizer: RefCell::new(host_reg),
            grads: Vec::new(),
            grad_groups,
            prev_grad: Default::default(),
            landscape: None,
            specs: (actor_spec, separate.then_some(critic_spec)),
        })
    }

    /// The engine that computes the networks: `host` (the CPU fast path) or `burn`.
    pub fn engine(&self) -> &'static str {
        self.actor.engine()
    }

    pub fn config(&self) -> &PpoConfig {
        &self.config
    }

    pub fn counters(&self) -> Counters {
        self.counters
    }

    pub fn num_params(&self) -> usize {
        self.params.len()
    }

    pub fn params(&self) -> &[f32] {
        &self.params
    }

    /// The parameter layout: the network's, then `log_std` for continuous actions.
    pub fn param_layout(&self) -> &params::ParamLayout {
        &self.param_layout
    }

    /// Iterations the run's `total_steps` allow (at least one).
    pub fn total_iterations(&self) -> u64 {
        (self.total_steps / self.config.batch_size() as u64).max(1)
    }

    fn lr(&self) -> f64 {
        if self.config.anneal_lr {
            // CleanRL: frac = 1 − (iteration − 1) / num_iterations, fixed for the iteration.
            let frac = 1.0 - self.counters.iterations as f64 / self.total_iterations() as f64;
            self.config.lr * frac.max(0.0)
        } else {
            self.config.lr
        }
    }

    fn act_width(&self) -> usize {
        match &self.policy {
            Policy::Categorical { .. } => 1,
            Policy::Gaussian { dim, .. } => *dim,
        }
    }

    fn log_std(&self) -> &[f32] {
        &self.params[self.net_len..]
    }

    /// Observations as the network sees them (normalised with the current statistics).
    fn prepare(&self, raw: &[f32]) -> Vec<f32> {
        let mut x = raw.to_vec();
        if let Some(rms) = &self.normalizers.obs {
            rms.normalize(&mut x);
        }
        x
    }

    /// Both heads' outputs for `batch` observations into `pass.out` (`pass.actors`,
    /// `pass.critics`); with `train`, ready for the backward.
    fn forward(&self, obs: &[f32], batch: usize, train: bool, pass: &mut PpoPass) {
        let actor = &self.params[..self.actor_len];
        self.actor
            .forward(actor, obs, batch, train, &mut pass.actors);
        pass.out.clear();
        match &self.critic {
            None => pass.out.extend_from_slice(pass.actors.head()),
            Some(critic) => {
                let params = &self.params[self.actor_len..self.net_len];
                critic.forward(params, obs, batch, train, &mut pass.critics);
                let k = self.policy.outputs();
                for (row, v) in pass.actors.head().chunks_exact(k).zip(pass.critics.head()) {
                    pass.out.extend_from_slice(row);
                    pass.out.push(*v);
                }
            }
        }
    }

    /// The actor's and the separate critic's fast paths, which the Hessian products need.
    fn host_nets(&self) -> Result<(&HostQNet, Option<&HostQNet>), AgentError> {
        let refused = || {
            AgentError::Config(
                "the Hessian diagnostics need the CPU fast path; this run's engine is burn".into(),
            )
        };
        let actor = self.actor.host().ok_or_else(refused)?;
        let critic = match &self.critic {
            Some(c) => Some(c.host().ok_or_else(refused)?),
            None => None,
        };
        Ok((actor, critic))
    }

    /// [`Ppo::forward`] in one pass per network (`pass.actor`, `pass.critic`), as the
    /// landscape's Hessian-vector products take it.
    fn forward_whole(&self, obs: &[f32], batch: usize, pass: &mut PpoPass) {
        let (actor, critic) = self.host_nets().expect("checked by landscape_support");
        actor.forward_into(&self.params[..self.actor_len], obs, batch, &mut pass.actor);
        pass.out.clear();
        match critic {
            None => pass.out.extend_from_slice(&pass.actor.q),
            Some(critic) => {
                critic.forward_into(
                    &self.params[self.actor_len..self.net_len],
                    obs,
                    batch,
                    &mut pass.critic,
                );
                let k = self.policy.outputs();
                for (row, v) in pass.actor.q.chunks_exact(k).zip(&pass.critic.q) {
                    pass.out.extend_from_slice(row);
                    pass.out.push(*v);
                }
            }
        }
    }

    /// The evaluation policy at the current parameters and observation statistics:
    /// deterministic actions (argmax logits, or the Gaussian mean clipped to the box) from
    /// the actor alone.
    fn greedy_policy(&self) -> PpoPolicy {
        PpoPolicy {
            actor: Arc::clone(&self.actor),
            params: self.params[..self.actor_len].to_vec(),
            width: self.policy.outputs() + usize::from(self.critic.is_none()),
            policy: self.policy.clone(),
            obs_rms: self.normalizers.obs.clone(),
            pass: NetPass::default(),
        }
    }

    /// One rollout and its updates on `env` (reset, `num_envs` environments).
    pub fn iterate(&mut self, env: &mut dyn VecEnv) -> Result<PpoStats, AgentError> {
        let (adv, returns) = self.collect(env)?;
        let (n, t_len) = (self.config.num_envs, self.config.num_steps);
        let started = std::time::Instant::now();
        // The landscape on one fixed minibatch of this rollout, before and after the update.
        let probe = match self.landscape.take() {
            Some(request) => {
                let batch = self.landscape_batch(&adv, &returns);
                let before = self.measure_landscape(&batch, &request)?;
                Some((request, batch, before))
            }
            None => None,
        };
        let mut landscape_seconds = started.elapsed().as_secs_f64();
        let obs_size = self.layout.obs_size();
        let probe_rows = (n * t_len).min(CHURN_PROBE);
        let probe_obs = self.rollout.obs.first_rows(obs_size, probe_rows);
        let before = self.policy_and_embedding(&probe_obs, probe_rows);
        let mut stats = self.update(&adv, &returns)?;
        let after = self.policy_and_embedding(&probe_obs, probe_rows);
        stats.churn = Some(self.churn(&before, &after, probe_rows));
        if let Some((request, batch, before)) = probe {
            let started = std::time::Instant::now();
            let after = self.measure_landscape(&batch, &request)?;
            landscape_seconds += started.elapsed().as_secs_f64();
            stats.hessian = Some((before, after, landscape_seconds));
        }
        stats.explained_variance = explained_variance(&self.rollout.values, &returns);
        stats.value_mean =
            self.rollout.values.iter().map(|&v| v as f64).sum::<f64>() / (n * t_len) as f64;
        self.counters.iterations += 1;
        Ok(stats)
    }

    /// One rollout on `env` with the current policy into the rollout buffers, and its
    /// advantages and returns. Counts the environment steps.
    fn collect(&mut self, env: &mut dyn VecEnv) -> Result<(Vec<f32>, Vec<f32>), AgentError> {
        let (n, t_len) = (self.config.num_envs, self.config.num_steps);
        if env.num_envs() != n {
            return Err(AgentError::Config(format!(
                "ppo.num_envs is {n} but the vector env has {}",
                env.num_envs()
            )));
        }
        let obs_size = self.layout.obs_size();
        let out = self.policy.outputs() + 1;
        let aw = self.act_width();
        let gamma = self.config.gamma as f32;
        let mut rng = stream(self.seed, self.counters.iterations, purpose::ACT);
        let mut r = std::mem::take(&mut self.rollout);
        r.start(n * t_len, obs_size, aw, self.normalizers.obs.is_none(), env);
        let mut pass = std::mem::take(&mut self.pass);
        let mut lp = vec![0.0f32; out];
        for _ in 0..t_len {
            if let Some(rms) = &mut self.normalizers.obs {
                rms.update(env.observations(), n);
            }
            let obs = self.prepare(env.observations());
            self.forward(&obs, n, false, &mut pass);
            match self.normalizers.obs {
                Some(_) => r.obs.push_floats(&obs),
                None => r.obs.push(env),
            }
            let env_actions = match &self.policy {
                Policy::Categorical { actions } => {
                    let mut chosen = Vec::with_capacity(n);
                    for row in pass.out.chunks_exact(out) {
                        log_softmax(&row[..*actions], &mut lp[..*actions]);
                        let u: f32 = rng.random();
                        let mut acc = 0.0f32;
                        let mut a = *actions - 1;
                        for (j, l) in lp[..*actions].iter().enumerate() {
                            acc += l.exp();
                            if u < acc {
                                a = j;
                                break;
                            }
                        }
                        chosen.push(a as u32);
                        r.actions.push(a as f32);
                        r.log_probs.push(lp[a]);
                        r.values.push(row[*actions]);
                    }
                    ActionBatch::Discrete(chosen)
                }
                Policy::Gaussian { dim, low, high } => {
                    let log_std = self.params[self.net_len..].to_vec();
                    let mut clipped = Vec::with_capacity(n * dim);
                    let mut a = vec![0.0f32; *dim];
                    for row in pass.out.chunks_exact(out) {
                        for d in 0..*dim {
                            let z: f32 = StandardNormal.sample(&mut rng);
                            a[d] = row[d] + log_std[d].exp() * z;
                            clipped.push(a[d].clamp(low[d], high[d]));
                        }
                        r.log_probs
                            .push(gaussian_log_prob(&a, &row[..*dim], &log_std));
                        r.actions.extend_from_slice(&a);
                        r.values.push(row[*dim]);
                    }
                    ActionBatch::Continuous(clipped)
                }
            };
            env.step(env_actions.as_actions())?;
            let terminated = env.terminated().to_vec();
            let truncated = env.truncated().to_vec();
            let mut rewards = env.rewards().to_vec();
            if let Some(ret) = &mut self.normalizers.ret {
                let returns = &mut self.normalizers.returns;
                let mut batch = Vec::with_capacity(n);
                for i in 0..n {
                    returns[i] = returns[i] * self.config.gamma + rewards[i] as f64;
                    batch.push(returns[i] as f32);
                }
                ret.update(&batch, n);
                let scale = (ret.var[0] + 1e-8).sqrt();
                for (i, rw) in rewards.iter_mut().enumerate() {
                    *rw = ((*rw as f64 / scale).clamp(-10.0, 10.0)) as f32;
                    if terminated[i] || truncated[i] {
                        returns[i] = 0.0;
                    }
                }
            }
            // Truncated episodes: bootstrap from the value of the final observation.
            let bootstrap = self.config.bootstrap_truncated;
            let cut: Vec<usize> = (0..n)
                .filter(|&i| bootstrap && truncated[i] && !terminated[i])
                .collect();
            if !cut.is_empty() {
                let mut finals = Vec::with_capacity(cut.len() * obs_size);
                for &i in &cut {
                    finals.extend_from_slice(
                        env.final_observation(i)
                            .expect("a finished episode keeps its final observation"),
                    );
                }
                let finals = self.prepare(&finals);
                let mut fpass = PpoPass::default();
                self.forward(&finals, cut.len(), false, &mut fpass);
                for (k, &i) in cut.iter().enumerate() {
                    rewards[i] += gamma * fpass.out[k * out + out - 1];
                }
            }
            r.rewards.extend_from_slice(&rewards);
            r.done
                .extend(terminated.iter().zip(&truncated).map(|(a, b)| *a || *b));
        }
        // V of the observations after the rollout.
        let obs = self.prepare(env.observations());
        self.forward(&obs, n, false, &mut pass);
        let last_values: Vec<f32> = pass.out.chunks_exact(out).map(|row| row[out - 1]).collect();
        self.pass = pass;
        self.counters.env_steps += (n * t_len) as u64;
        let (adv, returns) = gae(
            &r.rewards,
            &r.values,
            &r.done,
            &last_values,
            n,
            gamma,
            self.config.gae_lambda as f32,
        );
        self.rollout = r;
        Ok((adv, returns))
    }

    /// The landscape's fixed minibatch: one minibatch's worth of the rollout's transitions,
    /// drawn without replacement from the iteration's stream.
    fn landscape_batch(&self, adv: &[f32], returns: &[f32]) -> Minibatch {
        let batch = self.config.batch_size();
        let mb = batch / self.config.num_minibatches;
        let (obs_size, aw) = (self.layout.obs_size(), self.act_width());
        let mut rng = stream(self.seed, self.counters.iterations, purpose::LANDSCAPE ^ 1);
        let mut m = Minibatch::with_capacity(mb, obs_size, aw);
        let ro = &self.rollout;
        let rows = crate::agent::draw_without_replacement(batch, mb, &mut rng);
        m.obs = ro.obs.rows(obs_size, &rows);
        for i in rows {
            m.actions
                .extend_from_slice(&ro.actions[i * aw..(i + 1) * aw]);
            m.old_log_probs.push(ro.log_probs[i]);
            m.old_values.push(ro.values[i]);
            m.advantages.push(adv[i]);
            m.returns.push(returns[i]);
        }
        m
    }

    /// Whether the landscape can be measured on this agent: categorical policies on the fast
    /// path's networks.
    pub fn landscape_support(&self) -> Result<(), AgentError> {
        if let Policy::Gaussian { .. } = self.policy {
            return Err(AgentError::Config(
                "the Hessian diagnostics are implemented for discrete-action PPO; a Gaussian \
                 policy's log-std coupling is not"
                    .into(),
            ));
        }
        let (actor, critic) = self.host_nets()?;
        actor.hvp_support().map_err(AgentError::Config)?;
        if let Some(c) = critic {
            c.hvp_support().map_err(AgentError::Config)?;
        }
        Ok(())
    }

    /// λ_max, λ_min, condition number and trace of the Hessian of the PPO loss (clipped
    /// surrogate − ent_coef·entropy + vf_coef·value loss, the regularizer left out) on `m`,
    /// with respect to the request's group. ReLU masks, the surrogate's and the value loss's
    /// active branches are held (their second derivatives taken as 0, as autodiff does).
    fn measure_landscape(
        &self,
        m: &Minibatch,
        request: &LandscapeRequest,
    ) -> Result<HessianReport, AgentError> {
        self.landscape_support()?;
        let b = m.old_log_probs.len();
        let mut pass = PpoPass::default();
        self.forward_whole(&m.obs, b, &mut pass);
        let rows = self.landscape_rows(m, &pass);
        let ranges = request.group.ranges(&self.param_layout, self.net_len);
        if ranges.is_empty() {
            return Err(AgentError::Config(format!(
                "this network has no {} parameters to take the Hessian over",
                request.group.name()
            )));
        }
        let params_len = self.params.len();
        let mut op = GroupHvp::new(ranges, params_len, |v: &[f32], hv: &mut [f32]| {
            self.hvp_on(&pass, &rows, v, hv)
        });
        let mut rng = stream(self.seed, self.counters.iterations, purpose::LANDSCAPE);
        Ok(landscape::measure(&mut op, &request.settings, &mut rng))
    }

    /// `hv = H v` over the network parameters (the log-std's part untouched) at the forward
    /// pass `pass` whose rows' loss terms are `rows`: the actor's product, and the separate
    /// critic's (the loss is a sum of a logits part and a value part, so H is block-diagonal
    /// between the two networks).
    fn hvp_on(&self, pass: &PpoPass, rows: &[RowCurvature], v: &[f32], hv: &mut [f32]) {
        let k = self.policy.outputs();
        let out = k + 1;
        let grad: Vec<f32> = rows.iter().flat_map(|r| r.grad.iter().copied()).collect();
        let (actor_len, net_len) = (self.actor_len, self.net_len);
        let params = &self.params;
        let (actor, critic) = self.host_nets().expect("checked by landscape_support");
        match critic {
            None => {
                let mut curv = |qd: &[f32], o: &mut [f32]| {
                    for (r, (qd, o)) in rows
                        .iter()
                        .zip(qd.chunks_exact(out).zip(o.chunks_exact_mut(out)))
                    {
                        r.curvature(qd, o);
                    }
                };
                actor.hvp(
                    &params[..actor_len],
                    &pass.actor,
                    &v[..actor_len],
                    &grad,
                    &mut curv,
                    &mut hv[..actor_len],
                );
            }
            Some(critic) => {
                let d_actor: Vec<f32> = grad
                    .chunks_exact(out)
                    .flat_map(|g| g[..k].iter().copied())
                    .collect();
                let d_critic: Vec<f32> = grad.chunks_exact(out).map(|g| g[k]).collect();
                let mut full = vec![0.0f32; out];
                let mut res = vec![0.0f32; out];
                let mut actor_curv = |qd: &[f32], o: &mut [f32]| {
                    for (r, (qd, o)) in rows
                        .iter()
                        .zip(qd.chunks_exact(k).zip(o.chunks_exact_mut(k)))
                    {
                        full[..k].copy_from_slice(qd);
                        full[k] = 0.0;
                        r.curvature(&full, &mut res);
                        o.copy_from_slice(&res[..k]);
                    }
                };
                actor.hvp(
                    &params[..actor_len],
                    &pass.actor,
                    &v[..actor_len],
                    &d_actor,
                    &mut actor_curv,
                    &mut hv[..actor_len],
                );
                let mut critic_curv = |qd: &[f32], o: &mut [f32]| {
                    for (r, (qd, o)) in rows.iter().zip(qd.iter().zip(o.iter_mut())) {
                        *o = r.value_curvature * qd;
                    }
                };
                critic.hvp(
                    &params[actor_len..net_len],
                    &pass.critic,
                    &v[actor_len..net_len],
                    &d_critic,
                    &mut critic_curv,
                    &mut hv[actor_len..net_len],
                );
            }
        }
    }

    /// Per row of `m` (categorical policy): the task loss's gradient in the outputs
    /// (logits, value) and what its curvature needs — the loss of
    /// [`Ppo::loss_and_grad`] without the regularizer.
    fn landscape_rows(&self, m: &Minibatch, pass: &PpoPass) -> Vec<RowCurvature> {
        let b = m.old_log_probs.len();
        let actions = self.policy.outputs();
        let out = actions + 1;
        let adv = self.normalized_advantages(&m.advantages);
        let clip = self.config.clip_coef as f32;
        let inv_b = 1.0 / b as f32;
        let (vf, ent_c) = (self.config.vf_coef as f32, self.config.ent_coef as f32);
        let mut lp = vec![0.0f32; actions];
        (0..b)
            .map(|k| {
                let row = &pass.out[k * out..(k + 1) * out];
                let a = m.actions[k] as usize;
                log_softmax(&row[..actions], &mut lp);
                let ratio = (lp[a] - m.old_log_probs[k]).exp();
                let (_, dr) = clipped_surrogate(adv[k], ratio, clip);
                let h: f32 = -lp.iter().map(|l| l.exp() * l).sum::<f32>();
                let p: Vec<f32> = lp.iter().map(|l| l.exp()).collect();
                let mut grad = vec![0.0f32; out];
                let dlp = dr * ratio * inv_b;
                for j in 0..actions {
                    let onehot = if j == a { 1.0 } else { 0.0 };
                    grad[j] = dlp * (onehot - p[j]) + ent_c * inv_b * p[j] * (lp[j] + h);
                }
                let value = row[actions];
                let err = value - m.returns[k];
                // ½ vf (v − R)² on the active branch: curvature vf/B, or 0 where the clipped
                // branch holds the value fixed.
                let (dv, active) = if self.config.clip_vloss {
                    let old = m.old_values[k];
                    let delta = (value - old).clamp(-clip, clip);
                    let err_c = old + delta - m.returns[k];
                    if err * err >= err_c * err_c {
                        (2.0 * err, true)
                    } else if (value - old).abs() < clip {
                        (2.0 * err_c, true)
                    } else {
                        (0.0, false)
                    }
                } else {
                    (2.0 * err, true)
                };
                grad[actions] = vf * 0.5 * dv * inv_b;
                RowCurvature {
                    grad,
                    p,
                    log_p: lp.clone(),
                    action: a,
                    surrogate: dr * ratio * inv_b,
                    entropy: h,
                    entropy_coef: ent_c * inv_b,
                    value_curvature: if active { vf * inv_b } else { 0.0 },
                }
            })
            .collect()
    }

    /// The minibatch's advantages, normalised when `ppo.norm_adv` is on.
    fn normalized_advantages(&self, advantages: &[f32]) -> Vec<f32> {
        let b = advantages.len();
        let mut adv = advantages.to_vec();
        if self.config.norm_adv && b > 1 {
            let mean = adv.iter().map(|&a| a as f64).sum::<f64>() / b as f64;
            let var =
                adv.iter().map(|&a| (a as f64 - mean).powi(2)).sum::<f64>() / (b as f64 - 1.0);
            let std = var.sqrt() + 1e-8;
            adv.iter_mut()
                .for_each(|a| *a = ((*a as f64 - mean) / std) as f32);
        }
        adv
    }

    /// Asks the next iteration for the landscape before and after its update.
    pub fn request_landscape(&mut self, request: LandscapeRequest) -> Result<(), AgentError> {
        self.landscape_support()?;
        self.landscape = Some(request);
        Ok(())
    }

    /// The landscape at the current parameters on a fresh rollout of `env` (no update).
    pub fn landscape(
        &mut self,
        env: &mut dyn VecEnv,
        request: &LandscapeRequest,
    ) -> Result<HessianReport, AgentError> {
        self.landscape_support()?;
        let (adv, returns) = self.collect(env)?;
        let batch = self.landscape_batch(&adv, &returns);
        self.measure_landscape(&batch, request)
    }

    /// The policy outputs (without the value) and the embeddings of `batch` observations as
    /// the network sees them, with the log-std for continuous actions.
    fn policy_and_embedding(
        &mut self,
        obs: &[f32],
        batch: usize,
    ) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        // The rollout's buffers, reused.
        let mut pass = std::mem::take(&mut self.pass);
        self.forward(obs, batch, false, &mut pass);
        let out = self.policy.outputs() + 1;
        let policy = pass
            .out
            .chunks_exact(out)
            .flat_map(|row| row[..out - 1].iter().copied())
            .collect();
        let embedding = pass.actors.embedding();
        self.pass = pass;
        (policy, embedding, self.log_std().to_vec())
    }

    /// Churn between two [`Ppo::policy_and_embedding`]s: the mean KL(π_before ‖ π_after) and
    /// the embeddings' mean cosine distance.
    fn churn(
        &self,
        before: &(Vec<f32>, Vec<f32>, Vec<f32>),
        after: &(Vec<f32>, Vec<f32>, Vec<f32>),
        rows: usize,
    ) -> crate::agent::Churn {
        let k = self.policy.outputs();
        let mut kl = 0.0f64;
        match &self.policy {
            Policy::Categorical { .. } => {
                let (mut lb, mut la) = (vec![0.0f32; k], vec![0.0f32; k]);
                for (b, a) in before.0.chunks_exact(k).zip(after.0.chunks_exact(k)) {
                    log_softmax(b, &mut lb);
                    log_softmax(a, &mut la);
                    kl += lb
                        .iter()
                        .zip(&la)
                        .map(|(&p, &q)| (p as f64).exp() * (p - q) as f64)
                        .sum::<f64>();
                }
            }
            Policy::Gaussian { .. } => {
                let (sb, sa) = (&before.2, &after.2);
                for (b, a) in before.0.chunks_exact(k).zip(after.0.chunks_exact(k)) {
                    for d in 0..k {
                        let (lsb, lsa) = (sb[d] as f64, sa[d] as f64);
                        let diff = (b[d] - a[d]) as f64;
                        kl += lsa - lsb
                            + ((2.0 * lsb).exp() + diff * diff) / (2.0 * (2.0 * lsa).exp())
                            - 0.5;
                    }
                }
            }
        }
        crate::agent::Churn {
            policy: kl / rows.max(1) as f64,
            representation: crate::agent::cosine_distance(&before.1, &after.1, rows),
        }
    }

    /// `update_epochs` passes of minibatch steps.
    fn update(&mut self, adv: &[f32], returns: &[f32]) -> Result<PpoStats, AgentError> {
        let batch = self.config.batch_size();
        let mb = batch / self.config.num_minibatches;
        let obs_size = self.layout.obs_size();
        let aw = self.act_width();
        let mut rng = stream(self.seed, self.counters.iterations, purpose::SHUFFLE);
        let mut order: Vec<usize> = (0..batch).collect();
        let mut sums = PpoStats::default();
        let mut means = crate::agent::StepMeans::default();
        let mut count = 0.0;
        let lr = self.lr();
        let mut mb_data = Minibatch::with_capacity(mb, obs_size, aw);
        self.prev_grad.clear();
        'epochs: for _ in 0..self.config.update_epochs {
            for i in (1..batch).rev() {
                let j = rng.random_range(0..=i);
                order.swap(i, j);
            }
            for chunk in order.chunks(mb) {
                mb_data.clear();
                let ro = &self.rollout;
                sized(&mut mb_data.obs, chunk.len() * obs_size);
                ro.obs.gather(&mut mb_data.obs, obs_size, chunk);
                for &i in chunk {
                    mb_data
                        .actions
                        .extend_from_slice(&ro.actions[i * aw..(i + 1) * aw]);
                    mb_data.old_log_probs.push(ro.log_probs[i]);
                    mb_data.old_values.push(ro.values[i]);
                    mb_data.advantages.push(adv[i]);
                    mb_data.returns.push(returns[i]);
                }
                let s = self.train_step(&mb_data, lr, count == 0.0)?;
                if s.grad_split.is_some() {
                    sums.grad_split = s.grad_split;
                }
                sums.policy_loss += s.policy_loss;
                sums.value_loss += s.value_loss;
                sums.entropy += s.entropy;
                sums.approx_kl += s.approx_kl;
                sums.clip_fraction += s.clip_fraction;
                sums.reg_loss += s.reg_loss;
                sums.grad_norm += s.grad_norm;
                means.add(&s.reg_terms, &s.grad_groups, s.grad_cosine);
                count += 1.0;
                if self.config.target_kl > 0.0 && s.approx_kl > self.config.target_kl {
                    break 'epochs;
                }
            }
        }
        for v in [
            &mut sums.policy_loss,
            &mut sums.value_loss,
            &mut sums.entropy,
            &mut sums.approx_kl,
            &mut sums.clip_fraction,
            &mut sums.reg_loss,
            &mut sums.grad_norm,
        ] {
            *v /= count;
        }
        (sums.reg_terms, sums.grad_groups, sums.grad_cosine) = means.finish();
        sums.lr = lr;
        Ok(sums)
    }

    /// One gradient step on a minibatch; with `split`, also the task/regularizer gradient split.
    fn train_step(&mut self, m: &Minibatch, lr: f64, split: bool) -> Result<PpoStats, AgentError> {
        let mut pass = std::mem::take(&mut self.pass);
        let mut g = std::mem::take(&mut self.grads);
        let result = self.loss_and_grad(m, &mut pass, &mut g, split);
        self.pass = pass;
        let mut stats = match result {
            Ok(s) => s,
            Err(e) => {
                self.grads = g;
                return Err(e);
            }
        };
        let max_norm = (self.config.max_grad_norm > 0.0).then_some(self.config.max_grad_norm);
        let measures = measure_gradient(&self.grad_groups, &mut self.prev_grad, &g, max_norm);
        stats.grad_groups = measures.groups;
        stats.grad_cosine = measures.cosine;
        let grad_norm = measures.norm;
        if !grad_norm.is_finite() {
            self.grads = g;
            return Err(AgentError::NonFinite {
                what: "gradient norm",
                value: grad_norm,
                grad_step: self.counters.grad_steps,
                env_steps: self.counters.env_steps,
            });
        }
        self.config.optimizer.step_scaled(
            &mut self.optimizer,
            &mut self.params,
            &g,
            measures.clip,
            lr,
        );
        self.prev_grad.keep(&mut g);
        self.grads = g;
        self.counters.grad_steps += 1;
        stats.grad_norm = grad_norm;
        stats.lr = lr;
        Ok(stats)
    }

    /// The minibatch loss (policy + vf·value − ent·entropy + λ_sig·SIGReg) and its gradient
    /// in every parameter, by hand, into `g`.
    fn loss_and_grad(
        &self,
        m: &Minibatch,
        pass: &mut PpoPass,
        g: &mut Vec<f32>,
        split: bool,
    ) -> Result<PpoStats, AgentError> {
        let b = m.old_log_probs.len();
        let out = self.policy.outputs() + 1;
        let step = self.counters.grad_steps;
        let nonfinite = |what, value: f64, env_steps| AgentError::NonFinite {
            what,
            value,
            grad_step: step,
            env_steps,
        };
        self.forward(&m.obs, b, true, pass);
        let adv = self.normalized_advantages(&m.advantages);
        let clip = self.config.clip_coef as f32;
        let inv_b = 1.0 / b as f32;
        let (vf, ent_c) = (self.config.vf_coef as f32, self.config.ent_coef as f32);
        let mut dout = vec![0.0f32; b * out];
        let mut d_log_std = vec![0.0f32; self.params.len() - self.net_len];
        let (mut pg_sum, mut v_sum, mut ent_sum, mut kl_sum, mut clipped) =
            (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0usize);
        let mut lp = vec![0.0f32; out];
        let log_std = self.log_std().to_vec();
        for k in 0..b {
            let row = &pass.out[k * out..(k + 1) * out];
            let d = &mut dout[k * out..(k + 1) * out];
            let value = row[out - 1];
            // Policy: new log-prob, its gradient in the outputs, entropy and its gradient.
            let new_lp;
            match &self.policy {
                Policy::Categorical { actions } => {
                    let a = m.actions[k] as usize;
                    log_softmax(&row[..*actions], &mut lp[..*actions]);
                    new_lp = lp[a];
                    let ratio = (new_lp - m.old_log_probs[k]).exp();
                    let (pg, dr) = clipped_surrogate(adv[k], ratio, clip);
                    pg_sum += pg as f64;
                    let dlp = dr * ratio * inv_b;
                    let h: f32 = -lp[..*actions].iter().map(|l| l.exp() * l).sum::<f32>();
                    ent_sum += h as f64;
                    for j in 0..*actions {
                        let p = lp[j].exp();
                        let onehot = if j == a { 1.0 } else { 0.0 };
                        // ∂lp_a/∂l_j = 1[j = a] − p_j; ∂H/∂l_j = −p_j (log p_j + H).
                        d[j] = dlp * (onehot - p) - ent_c * inv_b * (-p * (lp[j] + h));
                    }
                    kl_sum += ((ratio - 1.0) - (new_lp - m.old_log_probs[k])) as f64;
                    clipped += usize::from((ratio - 1.0).abs() > clip);
                }
                Policy::Gaussian { dim, .. } => {
                    let act = &m.actions[k * dim..(k + 1) * dim];
                    new_lp = gaussian_log_prob(act, &row[..*dim], &log_std);
                    let ratio = (new_lp - m.old_log_probs[k]).exp();
                    let (pg, dr) = clipped_surrogate(adv[k], ratio, clip);
                    pg_sum += pg as f64;
                    let dlp = dr * ratio * inv_b;
                    for j in 0..*dim {
                        let var = (2.0 * log_std[j]).exp();
                        let diff = act[j] - row[j];
                        d[j] = dlp * diff / var;
                        d_log_std[j] += dlp * (diff * diff / var - 1.0);
                    }
                    ent_sum += gaussian_entropy(&log_std) as f64;
                    kl_sum += ((ratio - 1.0) - (new_lp - m.old_log_probs[k])) as f64;
                    clipped += usize::from((ratio - 1.0).abs() > clip);
                }
            }
            // Value: ½ (v − R)², or CleanRL's clipped max.
            let ret = m.returns[k];
            let err = value - ret;
            let (vl, dv) = if self.config.clip_vloss {
                let old = m.old_values[k];
                let delta = (value - old).clamp(-clip, clip);
                let err_c = old + delta - ret;
                if err * err >= err_c * err_c {
                    (err * err, 2.0 * err)
                } else if (value - old).abs() < clip {
                    (err_c * err_c, 2.0 * err_c)
                } else {
                    (err_c * err_c, 0.0)
                }
            } else {
                (err * err, 2.0 * err)
            };
            v_sum += 0.5 * vl as f64;
            d[out - 1] = vf * 0.5 * dv * inv_b;
        }
        // Entropy of a Gaussian depends on log σ only: −ent_coef · ∂H/∂log σ = −ent_coef.
        if let Policy::Gaussian { .. } = self.policy {
            d_log_std.iter_mut().for_each(|g| *g -= ent_c);
        }
        let policy_loss = pg_sum / b as f64;
        let value_loss = v_sum / b as f64;
        let entropy = ent_sum / b as f64;
        let env_steps = self.counters.env_steps;
        if !(policy_loss.is_finite() && value_loss.is_finite()) {
            let v = if policy_loss.is_finite() {
                value_loss
            } else {
                policy_loss
            };
            return Err(nonfinite("PPO loss", v, env_steps));
        }
        let mut reg_loss = 0.0;
        let mut reg_terms = Vec::new();
        let mut regularizer = self.regularizer.borrow_mut();
        let regularised = self.reg_coef > 0.0;
        let embeddings = |pass: &NetPass| {
            if regularised {
                pass.embedding()
            } else {
                Vec::new()
            }
        };
        let actor_embedding = embeddings(&pass.actors);
        let critic_embedding = embeddings(&pass.critics);
        if regularised {
            // Sums over the actor and the separate critic, whose terms share the directions.
            let mut nets = vec![(
                actor_embedding.as_slice(),
                &self.params[..self.actor_len],
                self.actor.trunk_weights(),
            )];
            if let Some(critic) = &self.critic {
                nets.push((
                    critic_embedding.as_slice(),
                    &self.params[self.actor_len..self.net_len],
                    critic.trunk_weights(),
                ));
            }
            for (net, (embedding, params, weights)) in nets.into_iter().enumerate() {
                let r = regularizer.evaluate(
                    net,
                    embedding,
                    b,
                    params,
                    weights,
                    self.reg_coef as f32,
                    step,
                );
                if !r.total.is_finite() {
                    return Err(nonfinite("regularizer loss", r.total, env_steps));
                }
                reg_loss += r.total;
                for (name, value) in r.terms {
                    match reg_terms.iter_mut().find(|(n, _)| *n == name) {
                        Some((_, total)) => *total += value,
                        None => reg_terms.push((name, value)),
                    }
                }
            }
        }
        g.resize(self.params.len(), 0.0);
        // The regularizer's embedding gradients.
        let dz_actor = regularised.then(|| regularizer.embedding_grad(0)).flatten();
        let dz_critic = regularised.then(|| regularizer.embedding_grad(1)).flatten();
        let k = self.policy.outputs();
        let (d_actor, d_critic): (Vec<f32>, Vec<f32>) = match &self.critic {
            None => (std::mem::take(&mut dout), Vec::new()),
            Some(_) => (
                dout.chunks_exact(out)
                    .flat_map(|row| row[..k].iter().copied())
                    .collect(),
                dout.chunks_exact(out).map(|row| row[k]).collect(),
            ),
        };
        // ∂/∂parameters of both networks from head gradients `(actor, critic)` and the
        // regularizer's embedding gradients, into `into`.
        let both = |pass: &mut PpoPass, da: &[f32], dc: &[f32], into: &mut [f32]| {
            self.actor.backward(
                &self.params[..self.actor_len],
                &mut pass.actors,
                da,
                dz_actor,
                &mut into[..self.actor_len],
            );
            if let Some(critic) = &self.critic {
                critic.backward(
                    &self.params[self.actor_len..self.net_len],
                    &mut pass.critics,
                    dc,
                    dz_critic,
                    &mut into[self.actor_len..self.net_len],
                );
            }
        };
        both(pass, &d_actor, &d_critic, g);
        if regularised {
            regularizer.add_weight_grads(0, &mut g[..self.actor_len]);
            regularizer.add_weight_grads(1, &mut g[self.actor_len..self.net_len]);
        }
        g[self.net_len..].copy_from_slice(&d_log_std);
        // The regularizer's part alone (the backward is linear in the head and embedding
        // gradients; the task's part is the rest).
        let grad_split = (split && regularised).then(|| {
            let mut g_reg = vec![0.0f32; g.len()];
            let zeros_a = vec![0.0f32; d_actor.len()];
            let zeros_c = vec![0.0f32; d_critic.len()];
            both(pass, &zeros_a, &zeros_c, &mut g_reg);
            regularizer.add_weight_grads(0, &mut g_reg[..self.actor_len]);
            regularizer.add_weight_grads(1, &mut g_reg[self.actor_len..self.net_len]);
            crate::agent::GradientSplit::of(g, &g_reg)
        });
        Ok(PpoStats {
            policy_loss,
            value_loss,
            entropy,
            approx_kl: kl_sum / b as f64,
            clip_fraction: clipped as f64 / b as f64,
            reg_loss,
            reg_terms,
            grad_split,
            ..Default::default()
        })
    }

    /// Diagnostics on `samples` observations of the last rollout, of the actor's network with
    /// separate networks (docs/algorithms.md §3; the reference
    /// uses the whole rollout for PPO, pass its size for that). `None` before the first.
    pub fn diagnose(&self, samples: usize) -> Result<Option<RepresentationReport>, AgentError> {
        let obs_size = self.layout.obs_size();
        let available = self.rollout.obs.len() / obs_size.max(1);
        if available == 0 {
            return Ok(None);
        }
        let mut rng = stream(self.seed, self.counters.iterations, purpose::SAMPLE);
        let (obs, take) = self.rollout.obs.sample(obs_size, samples, &mut rng);
        self.actor
            .report(
                &self.params[..self.actor_len],
                &obs,
                take,
                &self.probe,
                self.counters.grad_steps,
            )
            .map(Some)
    }

    /// The state a checkpoint holds.
    pub fn state(&self) -> PpoState {
        PpoState {
            params: self.params.clone(),
            optimizer: self.optimizer.clone(),
            counters: self.counters,
            normalizers: self.normalizers.clone(),
        }
    }

    /// Restores a [`Ppo::state`] of an agent of the same configuration.
    pub fn load_state(&mut self, state: PpoState) -> Result<(), AgentError> {
        let n = self.params.len();
        if state.params.len() != n {
            return Err(AgentError::Config(format!(
                "the checkpoint holds {} parameters, this network has {n}",
                state.params.len()
            )));
        }
        let shape_ok = state.normalizers.obs.is_some() == self.normalizers.obs.is_some()
            && state.normalizers.ret.is_some() == self.normalizers.ret.is_some()
            && state.normalizers.returns.len() == self.normalizers.returns.len();
        if !shape_ok {
            return Err(AgentError::Config(
                "the checkpoint's normalisation state does not match ppo.normalize_obs / normalize_reward / num_envs".into(),
            ));
        }
        // Checked by name and shape against this run's optimizer; refused whole if it differs.
        self.optimizer
            .restore(state.optimizer.step, state.optimizer.tensors)
            .map_err(AgentError::Config)?;
        self.params = state.params;
        self.counters = state.counters;
        self.normalizers = state.normalizers;
        Ok(())
    }
}

/// What the Hessian of one row's PPO loss in its outputs needs (categorical policy).
struct RowCurvature {
    /// ∂ℓ/∂(logits, value).
    grad: Vec<f32>,
    p: Vec<f32>,
    log_p: Vec<f32>,
    action: usize,
    /// ∂ℓ/∂ratio · ratio / B on the surrogate's active branch (0 on the clipped one).
    surrogate: f32,
    /// H(π).
    entropy: f32,
    /// ent_coef / B.
    entropy_coef: f32,
    /// ∂²ℓ/∂v².
    value_curvature: f32,
}

impl RowCurvature {
    /// `out = ∇²ℓ · u` for an output tangent `u` (logits, value). With r the ratio and
    /// s = (∂ℓ/∂r)·r/B: ∇²_z(s·r/r) = s[(e_a − p)(e_a − p)ᵀ − (diag p − ppᵀ)]; the entropy's
    /// (∇²H u)_j = −p_j (log p_j + H + 1)(u_j − p·u) + p_j Σ_k p_k (log p_k + H) u_k, taken
    /// with −ent_coef/B; the value's ∂²ℓ/∂v².
    fn curvature(&self, u: &[f32], out: &mut [f32]) {
        let k = self.p.len();
        let p = &self.p;
        let pu: f32 = p.iter().zip(u).map(|(a, b)| a * b).sum();
        let ea_p_u = u[self.action] - pu;
        let plh_u: f32 = (0..k)
            .map(|j| p[j] * (self.log_p[j] + self.entropy) * u[j])
            .sum();
        for j in 0..k {
            let ea_p = if j == self.action { 1.0 } else { 0.0 } - p[j];
            let surrogate = self.surrogate * (ea_p * ea_p_u - p[j] * (u[j] - pu));
            let h_u = -p[j] * (self.log_p[j] + self.entropy + 1.0) * (u[j] - pu) + p[j] * plh_u;
            out[j] = surrogate - self.entropy_coef * h_u;
        }
        out[k] = self.value_curvature * u[k];
    }
}

/// One minibatch gathered from the rollout.
struct Minibatch {
    obs: Vec<f32>,
    actions: Vec<f32>,
    old_log_probs: Vec<f32>,
    old_values: Vec<f32>,
    advantages: Vec<f32>,
    returns: Vec<f32>,
}

impl Minibatch {
    fn with_capacity(mb: usize, obs: usize, aw: usize) -> Self {
        Self {
            obs: Vec::with_capacity(mb * obs),
            actions: Vec::with_capacity(mb * aw),
            old_log_probs: Vec::with_capacity(mb),
            old_values: Vec::with_capacity(mb),
            advantages: Vec::with_capacity(mb),
            returns: Vec::with_capacity(mb),
        }
    }

    /// Empties the per-row columns for the next minibatch; `obs` keeps its length, since the
    /// gather overwrites all of it.
    fn clear(&mut self) {
        self.actions.clear();
        self.old_log_probs.clear();
        self.old_values.clear();
        self.advantages.clear();
        self.returns.clear();
    }
}

/// 1 − Var(y − ŷ) / Var(y) (NaN when Var(y) = 0), as CleanRL logs it.
fn explained_variance(pred: &[f32], target: &[f32]) -> f64 {
    let n = target.len() as f64;
    let mean = |v: &mut dyn Iterator<Item = f64>| v.sum::<f64>() / n;
    let my = mean(&mut target.iter().map(|&y| y as f64));
    let vy = mean(&mut target.iter().map(|&y| (y as f64 - my).powi(2)));
    let diff: Vec<f64> = target
        .iter()
        .zip(pred)
        .map(|(&y, &p)| y as f64 - p as f64)
        .collect();
    let md = diff.iter().sum::<f64>() / n;
    let vd = diff.iter().map(|d| (d - md).powi(2)).sum::<f64>() / n;
    if vy == 0.0 {
        f64::NAN
    } else {
        1.0 - vd / vy
    }
}

impl crate::agent::Agent for Ppo {
    fn name(&self) -> &'static str {
        "ppo"
    }

    fn engine(&self) -> &'static str {
        Ppo::engine(self)
    }

    fn networks(&self) -> Vec<(&'static str, &NetworkSpec)> {
        match &self.specs {
            (actor, Some(critic)) => vec![("actor", actor), ("critic", critic)],
            (shared, None) => vec![("actor-critic", shared)],
        }
    }

    fn iterate(
        &mut self,
        env: &mut dyn VecEnv,
    ) -> Result<crate::agent::IterationMetrics, AgentError> {
        let s = Ppo::iterate(self, env)?;
        let mut m = vec![
            ("policy_loss", s.policy_loss),
            ("value_loss", s.value_loss),
            ("entropy", s.entropy),
            ("approx_kl", s.approx_kl),
            ("clip_fraction", s.clip_fraction),
            ("explained_variance", s.explained_variance),
            ("reg_loss", s.reg_loss),
            ("grad_norm", s.grad_norm),
            ("lr", s.lr),
        ];
        m.extend(crate::agent::shared_columns(
            &s.reg_terms,
            s.grad_split,
            s.churn,
            &s.grad_groups,
            s.grad_cosine,
            s.hessian.as_ref(),
        ));
        Ok(m)
    }

    fn landscape_support(&self) -> Result<(), AgentError> {
        Ppo::landscape_support(self)
    }

    fn request_landscape(&mut self, request: LandscapeRequest) -> Result<(), AgentError> {
        Ppo::request_landscape(self, request)
    }

    fn landscape(
        &mut self,
        env: &mut dyn VecEnv,
        request: &LandscapeRequest,
    ) -> Result<HessianReport, AgentError> {
        Ppo::landscape(self, env, request)
    }

    fn counters(&self) -> Counters {
        Ppo::counters(self)
    }

    fn total_iterations(&self) -> u64 {
        Ppo::total_iterations(self)
    }

    fn batch_size(&self) -> usize {
        self.config.batch_size()
    }

    fn diagnose(&self, samples: usize) -> Result<Option<RepresentationReport>, AgentError> {
        Ppo::diagnose(self, samples)
    }

    /// The argmax action, or the Gaussian's mean.
    fn greedy_policy(&self) -> Box<dyn GreedyPolicy> {
        Box::new(Ppo::greedy_policy(self))
    }

    fn param_layout(&self) -> &params::ParamLayout {
        Ppo::param_layout(self)
    }

    fn snapshot(&self) -> crate::agent::AgentSnapshot {
        let s = self.state();
        crate::agent::AgentSnapshot {
            params: s.params,
            optimizer: s.optimizer,
            counters: s.counters,
            extra: serde_json::to_value(&s.normalizers).expect("normalisers serialize"),
        }
    }

    fn restore(&mut self, s: crate::agent::AgentSnapshot) -> Result<(), AgentError> {
        let normalizers: Normalizers = serde_json::from_value(s.extra).map_err(|e| {
            AgentError::Config(format!("PPO normalisation state does not parse: {e}"))
        })?;
        self.load_state(PpoState {
            params: s.params,
            optimizer: s.optimizer,
            counters: s.counters,
            normalizers,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gae_matches_hand_computed_values_across_a_termination() {
        // One env, 3 steps, the episode ends after step 1 (index 1).
        let rewards = [1.0, 2.0, 3.0];
        let values = [0.5, 0.25, 1.0];
        let done = [false, true, false];
        let (g, l) = (0.9f32, 0.8f32);
        let (adv, ret) = gae(&rewards, &values, &done, &[2.0], 1, g, l);
        let d2 = 3.0 + g * 2.0 - 1.0;
        let d1 = 2.0 - 0.25; // no bootstrap past the end of the episode
        let d0 = 1.0 + g * 0.25 - 0.5;
        let expected = [d0 + g * l * d1, d1, d2];
        for (a, e) in adv.iter().zip(expected) {
            assert!((a - e).abs() < 1e-6, "{adv:?} vs {expected:?}");
        }
        for k in 0..3 {
            assert!((ret[k] - (adv[k] + values[k])).abs() < 1e-6);
        }
    }

    #[test]
    fn gae_with_several_envs_keeps_their_traces_apart() {
        // Two envs, 2 steps: env 0 never ends, env 1 is truncated at step 0 (its reward
        // carries the bootstrap already, so the trace is simply cut).
        let rewards = [1.0, 5.0, 1.0, 1.0];
        let values = [0.0, 0.0, 0.0, 0.0];
        let done = [false, true, false, false];
        let (adv, _) = gae(&rewards, &values, &done, &[10.0, 20.0], 2, 1.0, 1.0);
        assert_eq!(adv, vec![1.0 + 1.0 + 10.0, 5.0, 1.0 + 10.0, 1.0 + 20.0]);
    }

    #[test]
    fn the_clipped_objective_has_no_gradient_outside_the_clip_range() {
        let clip = 0.2;
        // Positive advantage: clipped above 1 + ε.
        assert_eq!(clipped_surrogate(2.0, 1.3, clip), (-2.0 * 1.2, 0.0));
        // Negative advantage: clipped below 1 − ε.
        assert_eq!(clipped_surrogate(-1.0, 0.7, clip).1, 0.0);
        // Inside the range, and on the side clipping does not bind: −A.
        assert_eq!(clipped_surrogate(2.0, 1.1, clip), (-2.0 * 1.1, -2.0));
        assert_eq!(clipped_surrogate(2.0, 0.5, clip), (-1.0, -2.0));
        assert_eq!(clipped_surrogate(-1.0, 1.5, clip), (1.5, 1.0));
        // Finite differences agree everywhere away from the kinks.
        for &(a, r) in &[(1.5f32, 0.9f32), (1.5, 1.4), (-0.7, 0.6), (-0.7, 1.1)] {
            let h = 1e-3;
            let fd = (clipped_surrogate(a, r + h, clip).0 - clipped_surrogate(a, r - h, clip).0)
                / (2.0 * h);
            assert!(
                (fd - clipped_surrogate(a, r, clip).1).abs() < 1e-3,
                "{a} {r}"
            );
        }
    }

    #[test]
    fn gaussian_log_prob_and_entropy_match_closed_forms() {
        // One dimension: log N(1; 0, e^{2·0.5}).
        let s = 0.5f32;
        let lp = gaussian_log_prob(&[1.0], &[0.0], &[s]);
        let sigma = (s as f64).exp();
        let expected =
            -0.5 * (1.0 / sigma).powi(2) - sigma.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln();
        assert!((lp as f64 - expected).abs() < 1e-6, "{lp} vs {expected}");
        // Independent dimensions add.
        let two = gaussian_log_prob(&[1.0, -0.3], &[0.0, 0.2], &[s, -1.0]);
        let second = gaussian_log_prob(&[-0.3], &[0.2], &[-1.0]);
        assert!((two - (lp + second)).abs() < 1e-6);
        // Entropy ½ log(2πe σ²) per dimension.
        let h = gaussian_entropy(&[s, -1.0]) as f64;
        let closed = |ls: f64| 0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E).ln() + ls;
        assert!((h - (closed(0.5) + closed(-1.0))).abs() < 1e-6);
        // Monte Carlo: the mean of −log p over samples is the entropy.
        let mut rng = stream(1, 0, 0);
        let draws = 20_000;
        let mc: f64 = (0..draws)
            .map(|_| {
                let z: f32 = StandardNormal.sample(&mut rng);
                -gaussian_log_prob(&[0.3 + s.exp() * z], &[0.3], &[s]) as f64
            })
            .sum::<f64>()
            / draws as f64;
        assert!((mc - closed(0.5)).abs() < 0.03, "{mc} vs {}", closed(0.5));
    }

    /// The hand-written loss gradient equals central finite differences of the loss, for a
    /// categorical and a Gaussian policy, with clipped value loss, entropy and a regularizer
    /// (`reg`) on, with a shared trunk or separate actor and critic networks (lecun-normal
    /// init).
    fn gradient_matches_finite_differences(action: Space, separate_critic: bool, reg: Regularizer) {
        let observation = Space::uniform_box(&[3], -1.0, 1.0);
        let network = NetworkConfig {
            layers: 2,
            width: 8,
            layer_norm: false,
            init: if separate_critic {
                crate::torso::InitKind::LecunNormal
            } else {
                crate::torso::InitKind::Orthogonal
            },
            bias_init_max: 0.05,
            ..Default::default()
        };
        let config = PpoConfig {
            ent_coef: 0.5,
            vf_coef: 0.7,
            separate_critic,
            ..Default::default()
        };
        let (ent, vf, lam) = (0.5, 0.7, 0.5);
        let mut agent = Ppo::new(
            config,
            &network,
            &reg,
            lam,
            &observation,
            &action,
            1000,
            3,
            &Device::flex(),
        )
        .unwrap();
        // Head weights off their tiny init so the policy terms matter.
        for v in agent.params.iter_mut() {
            *v *= 1.5;
        }
        // A head bias far from uniform logits (where the entropy gradient vanishes).
        let head_outputs = agent.policy.outputs() + usize::from(!separate_critic);
        let bias = agent
            .param_layout
            .slots
            .iter()
            .rfind(|s| s.shape == [head_outputs])
            .unwrap()
            .clone();
        for j in 0..bias.len() {
            agent.params[bias.offset + j] = 0.8 * j as f32 - 0.6;
        }
        let b = 6;
        let out = agent.policy.outputs() + 1;
        let mut pass = PpoPass::default();
        let m = test_minibatch(&agent, b, &mut pass);
        let total =
            |s: &PpoStats| s.policy_loss + vf * s.value_loss - ent * s.entropy + lam * s.reg_loss;
        let mut g = Vec::new();
        agent.loss_and_grad(&m, &mut pass, &mut g, false).unwrap();
        let scale = g.iter().fold(0.0f32, |a, v| a.max(v.abs())) as f64;
        let n = agent.params.len();
        let mut checked = 0;
        // Every 7th parameter, and the head bias and log-std at the end.
        for i in (0..n).step_by(7).chain(n - out - agent.log_std().len()..n) {
            // Small enough that no ReLU kink of these parameters falls inside ±h.
            let h = 2e-3f32;
            let keep = agent.params[i];
            let mut scratch = Vec::new();
            agent.params[i] = keep + h;
            let up = total(
                &agent
                    .loss_and_grad(&m, &mut pass, &mut scratch, false)
                    .unwrap(),
            );
            agent.params[i] = keep - h;
            let down = total(
                &agent
                    .loss_and_grad(&m, &mut pass, &mut scratch, false)
                    .unwrap(),
            );
            agent.params[i] = keep;
            let fd = (up - down) / (2.0 * h as f64);
            assert!(
                (fd - g[i] as f64).abs() <= 0.03 * scale + 2e-3,
                "{}: parameter {i}: finite difference {fd}, analytic {}",
                reg.name(),
                g[i]
            );
            checked += 1;
        }
        assert!(checked > 20);
    }

    /// A minibatch of `b` rows for `agent` (3 observation values each) whose ratios lie
    /// within the clip range and whose values lie within the value clip.
    fn test_minibatch(agent: &Ppo, b: usize, pass: &mut PpoPass) -> Minibatch {
        let out = agent.policy.outputs() + 1;
        let mut rng = stream(9, 0, 0);
        let obs: Vec<f32> = (0..b * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
        agent.forward(&obs, b, false, pass);
        let mut m = Minibatch::with_capacity(b, 3, agent.act_width());
        m.obs = obs.clone();
        for k in 0..b {
            let row = &pass.out[k * out..(k + 1) * out];
            let lp = match &agent.policy {
                Policy::Categorical { actions } => {
                    let a = k % actions;
                    m.actions.push(a as f32);
                    let mut l = vec![0.0; *actions];
                    log_softmax(&row[..*actions], &mut l);
                    l[a]
                }
                Policy::Gaussian { dim, .. } => {
                    let a: Vec<f32> = (0..*dim)
                        .map(|d| row[d] + 0.3 * (k as f32 - 2.5) + 0.1 * d as f32)
                        .collect();
                    m.actions.extend_from_slice(&a);
                    gaussian_log_prob(&a, &row[..*dim], agent.log_std())
                }
            };
            m.old_log_probs.push(lp + 0.03 * (k as f32 - 2.5));
            m.old_values.push(row[out - 1] + 0.02 * (k as f32 - 2.5));
            m.advantages.push(rng.random_range(-1.0..1.0));
            m.returns.push(rng.random_range(-1.0..1.0));
        }
        m
    }

    /// PPO's loss and gradient are the same through burn's autodiff as on the fast path:
    /// shared and separate critic, discrete and continuous actions, with and without
    /// regularizers (Parseval acts on the trunk weights, the simplicial embedding is a layer).
    #[test]
    fn ppo_trains_alike_on_both_engines() {
        engines_agree(&Device::flex().autodiff(), 1e-5);
    }

    /// The same on burn's wgpu backend (a GPU, or Mesa's software Vulkan in CI) against the
    /// CPU fast path.
    #[cfg(feature = "wgpu")]
    #[test]
    fn ppo_trains_on_wgpu_as_on_the_cpu() {
        let device = Device::wgpu(Default::default()).autodiff();
        engines_agree(&device, 1e-4);
    }

    /// One minibatch's loss, statistics and gradient on the burn engine on `device` against
    /// the fast path's, from the same parameters, to `tol` (relative).
    fn engines_agree(device: &Device, tol: f64) {
        use isorl_geometry::regularizers::{Parseval, SimplicialEmbedding};
        let observation = Space::uniform_box(&[3], -1.0, 1.0);
        let network = NetworkConfig {
            layers: 2,
            width: 16,
            ..Default::default()
        };
        let cases = [
            (Space::Discrete(3), false),
            (Space::Discrete(3), true),
            (Space::uniform_box(&[2], -1.0, 1.0), true),
        ];
        let regularizers = [
            Regularizer::None,
            sigreg(),
            Regularizer::Parseval(Parseval::default()),
            Regularizer::SimplicialEmbedding(SimplicialEmbedding::default()),
        ];
        for (action, separate_critic) in cases {
            for reg in &regularizers {
                let make = |engine, device: &Device| {
                    let config = PpoConfig {
                        separate_critic,
                        engine,
                        ..Default::default()
                    };
                    Ppo::new(
                        config,
                        &network,
                        reg,
                        0.5,
                        &observation,
                        &action,
                        1000,
                        3,
                        device,
                    )
                    .unwrap()
                };
                let host = make(Engine::Host, &Device::flex());
                let mut burn = make(Engine::Burn, device);
                assert_eq!((host.engine(), burn.engine()), ("host", "burn"));
                burn.params = host.params.iter().map(|v| v * 1.5).collect();
                let mut host = host;
                host.params = burn.params.clone();
                let what = format!("{} {action:?} separate {separate_critic}", reg.name());
                let (mut hp, mut bp) = (PpoPass::default(), PpoPass::default());
                let m = test_minibatch(&host, 8, &mut hp);
                let (mut hg, mut bg) = (Vec::new(), Vec::new());
                let hs = host.loss_and_grad(&m, &mut hp, &mut hg, true).unwrap();
                let bs = burn.loss_and_grad(&m, &mut bp, &mut bg, true).unwrap();
                let close = |x: f64, y: f64| (x - y).abs() <= tol * (1.0 + x.abs());
                for (name, x, y) in [
                    ("policy", hs.policy_loss, bs.policy_loss),
                    ("value", hs.value_loss, bs.value_loss),
                    ("entropy", hs.entropy, bs.entropy),
                    ("kl", hs.approx_kl, bs.approx_kl),
                    ("reg", hs.reg_loss, bs.reg_loss),
                ] {
                    assert!(close(x, y), "{what}: {name} {x} vs {y}");
                }
                assert_eq!(hs.grad_split.is_some(), bs.grad_split.is_some(), "{what}");
                if let (Some(a), Some(b)) = (hs.grad_split, bs.grad_split) {
                    assert!(close(a.reg_norm, b.reg_norm), "{what}: {a:?} vs {b:?}");
                    assert!(close(a.task_norm, b.task_norm), "{what}: {a:?} vs {b:?}");
                }
                let scale = hg.iter().fold(0f32, |m, v| m.max(v.abs()));
                assert!(scale > 0.0, "{what}");
                for (i, (x, y)) in hg.iter().zip(&bg).enumerate() {
                    assert!(
                        (x - y).abs() <= tol as f32 * scale,
                        "{what}: parameter {i}: host {x} vs burn {y}"
                    );
                }
            }
        }
    }

    fn sigreg() -> Regularizer {
        Regularizer::SigReg(SigRegConfig::default())
    }

    /// The PPO loss's Hessian-vector product (exact, through the networks' tangents and the
    /// per-row curvature of the surrogate, entropy and value terms) equals central differences
    /// of `loss_and_grad`'s gradient, shared trunk and separate critic; and it is symmetric.
    #[test]
    fn the_ppo_hessian_product_matches_differences_of_its_gradient() {
        for separate_critic in [false, true] {
            let network = NetworkConfig {
                layers: 2,
                width: 8,
                layer_norm: true,
                ..Default::default()
            };
            let config = PpoConfig {
                ent_coef: 0.5,
                vf_coef: 0.7,
                separate_critic,
                clip_vloss: false,
                ..Default::default()
            };
            let mut agent = Ppo::new(
                config,
                &network,
                &Regularizer::None,
                0.0,
                &Space::uniform_box(&[3], -1.0, 1.0),
                &Space::Discrete(3),
                1000,
                3,
                &Device::flex(),
            )
            .unwrap();
            for (i, v) in agent.params.iter_mut().enumerate() {
                *v = *v * 1.5 + 0.05 * (((i * 7919) % 17) as f32 / 17.0 - 0.5);
            }
            let b = 6;
            let out = 4;
            let mut rng = stream(9, 0, 0);
            let obs: Vec<f32> = (0..b * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
            let mut pass = PpoPass::default();
            agent.forward(&obs, b, false, &mut pass);
            let mut m = Minibatch::with_capacity(b, 3, 1);
            m.obs = obs.clone();
            for k in 0..b {
                let row = &pass.out[k * out..(k + 1) * out];
                let a = k % 3;
                m.actions.push(a as f32);
                let mut l = vec![0.0; 3];
                log_softmax(&row[..3], &mut l);
                m.old_log_probs.push(l[a] + 0.03 * (k as f32 - 2.5));
                m.old_values.push(row[3]);
                m.advantages.push(rng.random_range(-1.0..1.0));
                m.returns.push(rng.random_range(-1.0..1.0));
            }
            let n = agent.params.len();
            let net_len = agent.net_len;
            let keep = agent.params.clone();
            let grad_at = |agent: &mut Ppo, params: &[f32]| {
                agent.params.copy_from_slice(params);
                let mut g = Vec::new();
                let mut pass = PpoPass::default();
                agent.loss_and_grad(&m, &mut pass, &mut g, false).unwrap();
                agent.params.copy_from_slice(&keep);
                g
            };
            let hvp = |agent: &Ppo, v: &[f32]| -> Vec<f32> {
                let mut pass = PpoPass::default();
                agent.forward_whole(&m.obs, b, &mut pass);
                let rows = agent.landscape_rows(&m, &pass);
                let mut hv = vec![0.0f32; n];
                agent.hvp_on(&pass, &rows, v, &mut hv);
                hv
            };
            for trial in 0..3 {
                let v: Vec<f32> = (0..n)
                    .map(|i| {
                        if i < net_len {
                            (((i + trial) * 2654435761usize) % 1000) as f32 / 1000.0 - 0.5
                        } else {
                            0.0
                        }
                    })
                    .collect();
                let h = 1e-3f32;
                let plus: Vec<f32> = keep.iter().zip(&v).map(|(p, d)| p + h * d).collect();
                let minus: Vec<f32> = keep.iter().zip(&v).map(|(p, d)| p - h * d).collect();
                let (gp, gm) = (grad_at(&mut agent, &plus), grad_at(&mut agent, &minus));
                let fd: Vec<f64> = gp[..net_len]
                    .iter()
                    .zip(&gm[..net_len])
                    .map(|(a, b)| ((a - b) / (2.0 * h)) as f64)
                    .collect();
                let exact = hvp(&agent, &v);
                let num: f64 = exact[..net_len]
                    .iter()
                    .zip(&fd)
                    .map(|(a, b)| (*a as f64 - b).powi(2))
                    .sum();
                let den: f64 = fd.iter().map(|b| b * b).sum();
                let e = (num / den).sqrt();
                eprintln!("separate critic {separate_critic}: relative error {e:.1e}");
                assert!(
                    e < 1e-3,
                    "separate critic {separate_critic}: relative error {e}"
                );
            }
            let u: Vec<f32> = (0..n).map(|i| ((i * 7) % 11) as f32 - 5.0).collect();
            let w: Vec<f32> = (0..n).map(|i| ((i * 3) % 5) as f32 - 2.0).collect();
            let uhw: f64 = u
                .iter()
                .zip(&hvp(&agent, &w))
                .map(|(a, b)| (a * b) as f64)
                .sum();
            let whu: f64 = w
                .iter()
                .zip(&hvp(&agent, &u))
                .map(|(a, b)| (a * b) as f64)
                .sum();
            assert!(
                (uhw - whu).abs() <= 1e-4 * uhw.abs().max(whu.abs()),
                "{uhw} vs {whu}"
            );
        }
    }

    #[test]
    fn the_categorical_loss_gradient_matches_finite_differences() {
        gradient_matches_finite_differences(Space::Discrete(3), false, sigreg());
        gradient_matches_finite_differences(Space::Discrete(3), true, sigreg());
    }

    #[test]
    fn the_gaussian_loss_gradient_matches_finite_differences() {
        let action = Space::bounded_box(vec![-2.0, -1.0], vec![2.0, 1.0]);
        gradient_matches_finite_differences(action.clone(), false, sigreg());
        gradient_matches_finite_differences(action, true, sigreg());
    }

    /// Every comparison regularizer trains PPO, its gradient right on both network layouts.
    #[test]
    fn every_regularizer_gives_ppo_the_gradient_of_its_loss() {
        use isorl_geometry::regularizers::{
            CovarianceWhitening, EmbeddingNorm, Parseval, SimplicialEmbedding,
        };
        let regularizers = [
            Regularizer::CovarianceWhitening(CovarianceWhitening::default()),
            Regularizer::EmbeddingNorm(EmbeddingNorm { target: Some(1.0) }),
            Regularizer::Parseval(Parseval::default()),
            Regularizer::SimplicialEmbedding(SimplicialEmbedding::default()),
        ];
        for reg in regularizers {
            for separate in [false, true] {
                gradient_matches_finite_differences(Space::Discrete(3), separate, reg.clone());
            }
        }
    }

    /// An env that offers its observations as bytes trains PPO exactly as one that gives only
    /// floats; the rollout keeps the bytes unless observations are normalised.
    #[test]
    fn byte_observations_train_ppo_exactly_as_their_floats() {
        use crate::rollout_obs::test_env::Bytes;
        let network = NetworkConfig {
            layers: 2,
            width: 8,
            layer_norm: false,
            ..Default::default()
        };
        let run = |with_bytes: bool, normalize_obs: bool| {
            let config = PpoConfig {
                num_envs: 2,
                num_steps: 8,
                num_minibatches: 2,
                update_epochs: 2,
                normalize_obs,
                ..Default::default()
            };
            let mut env = Bytes::new(with_bytes);
            let mut agent = Ppo::new(
                config,
                &network,
                &sigreg(),
                0.5,
                &env.observation_space(),
                &env.action_space(),
                1000,
                3,
                &Device::flex(),
            )
            .unwrap();
            let stats: Vec<_> = (0..3)
                .map(|_| agent.iterate(&mut env).unwrap().policy_loss)
                .collect();
            let report = agent.diagnose(16).unwrap().unwrap();
            let kind = match agent.rollout.obs {
                RolloutObs::U8(_) => "bytes",
                RolloutObs::F32(_) => "floats",
            };
            (
                agent.params.clone(),
                stats,
                report.embedding.sigreg.to_bits(),
                kind,
            )
        };
        for normalize in [false, true] {
            let (floats, bytes) = (run(false, normalize), run(true, normalize));
            assert_eq!(floats.3, "floats");
            assert_eq!(bytes.3, if normalize { "floats" } else { "bytes" });
            assert_eq!(floats.0, bytes.0, "parameters, normalize_obs {normalize}");
            assert_eq!(
                floats.1, bytes.1,
                "policy losses, normalize_obs {normalize}"
            );
            assert_eq!(floats.2, bytes.2, "diagnostics, normalize_obs {normalize}");
            assert!(floats.1.iter().all(|l| l.is_finite()));
        }
    }

    #[test]
    fn running_statistics_match_the_whole_stream() {
        let data: Vec<f32> = (0..60)
            .map(|i| ((i * 37) % 11) as f32 * 0.5 - 1.0)
            .collect();
        let mut rms = RunningMeanStd::new(2);
        for chunk in data.chunks(10) {
            rms.update(chunk, 5);
        }
        for j in 0..2 {
            let col: Vec<f64> = data.iter().skip(j).step_by(2).map(|&x| x as f64).collect();
            let mean = col.iter().sum::<f64>() / col.len() as f64;
            let var = col.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / col.len() as f64;
            assert!(
                (rms.mean[j] - mean).abs() < 1e-4,
                "{} vs {mean}",
                rms.mean[j]
            );
            assert!((rms.var[j] - var).abs() < 1e-3, "{} vs {var}", rms.var[j]);
        }
    }
}
