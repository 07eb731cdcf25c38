//! PQN (Gallici et al. 2025), docs/algorithms.md §4: no replay buffer, no target network.
//!
//! One [`Pqn::iterate`] is one line of the paper's pseudo-code loop:
//! 1. roll out `num_envs × num_steps` with ε-greedy on the current network, keeping
//!    `max_a Q(s_{t+1}, a)` (the next step's acting pass gives it for free);
//! 2. Q(λ) targets, backwards ([`q_lambda_targets`]);
//! 3. `update_epochs` passes over the shuffled batch in `num_minibatches`; loss
//!    `MSE(Q(s, a), R) + λ_sig · regularizer(embedding)`; global-norm clipping; RAdam.
//!
//! Every random draw comes from `(seed, iteration, purpose)` streams, so an iteration is a
//! pure function of the state a checkpoint holds (parameters, optimizer, environments,
//! counters): a resumed run continues exactly as the uninterrupted one.

use burn::tensor::Device;
use isorl_envs::{Actions, Space, VecEnv};
use isorl_geometry::rng::{mix64, stream};
use isorl_geometry::{Regularizer, SigReg, SigRegConfig};
use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::agent::{
    argmax, measure_gradient, ActionBatch, GradientMeasures, GreedyPolicy, LandscapeRequest,
};
pub use crate::agent::{Counters, RepresentationReport};
use crate::encoders::InputLayout;
use crate::error::AgentError;
use crate::host_net::HostQNet;
use crate::host_regularizer::HostRegularizer;
use crate::landscape::{self, GroupHvp, HessianReport};
use crate::optim::{OptimizerConfig, OptimizerState};
use crate::params::{self, ParamLayout};
use crate::rollout_obs::RolloutObs;
use crate::spec::NetworkSpec;
use crate::torso::{NetworkConfig, QNetwork};
use crate::trainable::{NetPass, TrainableNet};
use std::cell::RefCell;
use std::sync::Arc;

/// PQN's hyper-parameters. Defaults are the paper's Atari values (docs/algorithms.md §4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PqnConfig {
    /// Parallel environments.
    pub num_envs: usize,
    /// Steps per environment per rollout.
    pub num_steps: usize,
    /// Minibatches per epoch (the batch `num_envs × num_steps` must divide evenly).
    pub num_minibatches: usize,
    /// Passes over each rollout.
    pub update_epochs: usize,
    /// Discount γ.
    pub gamma: f64,
    /// Q(λ)'s λ.
    pub lambda: f64,
    /// Learning rate.
    pub lr: f64,
    /// Decay the learning rate linearly to 0 over the run's gradient steps.
    pub lr_linear_decay: bool,
    /// Clip the global gradient norm to this; 0 turns clipping off.
    pub max_grad_norm: f64,
    /// ε at the start.
    pub eps_start: f64,
    /// ε after the decay.
    pub eps_end: f64,
    /// Fraction of the schedule horizon's environment steps over which ε decays linearly.
    pub eps_decay_fraction: f64,
    /// Environment steps the lr and ε schedules are laid out over (purejaxql's
    /// `TOTAL_TIMESTEPS_DECAY`): a shorter run stops part-way along them. 0 = the run's
    /// `total_steps`.
    pub schedule_steps: u64,
    /// Factor on the rewards the learner sees (purejaxql's `REW_SCALE`); episode returns are
    /// reported unscaled.
    pub reward_scale: f64,
    /// Bootstrap truncated episodes from `max_a Q(final observation)` (Gymnasium's
    /// terminated/truncated split). Off treats truncation as termination, as the reference
    /// PQN code does.
    pub bootstrap_truncated: bool,
    /// The optimizer (RAdam by default).
    pub optimizer: OptimizerConfig,
    /// `auto` (the CPU fast path where the network allows it), `burn`
    /// (always burn's autodiff) or `host` (the fast path, an error where it cannot run).
    pub engine: Engine,
}

pub use crate::trainable::Engine;

impl Default for PqnConfig {
    fn default() -> Self {
        Self {
            num_envs: 128,
            num_steps: 32,
            num_minibatches: 32,
            update_epochs: 2,
            gamma: 0.99,
            lambda: 0.65,
            lr: 2.5e-4,
            lr_linear_decay: false,
            max_grad_norm: 10.0,
            eps_start: 1.0,
            eps_end: 0.005,
            eps_decay_fraction: 0.1,
            schedule_steps: 0,
            reward_scale: 1.0,
            bootstrap_truncated: true,
            optimizer: OptimizerConfig::default(),
            engine: Engine::Auto,
        }
    }
}

impl PqnConfig {
    /// Transitions per rollout.
    pub fn batch_size(&self) -> usize {
        self.num_envs * self.num_steps
    }

    /// Checks the sizes and ranges; each message names the key.
    pub fn check(&self) -> Result<(), AgentError> {
        let bad = |key: &str, why: String| Err(AgentError::Config(format!("pqn.{key}: {why}")));
        for (key, v) in [
            ("num_envs", self.num_envs),
            ("num_steps", self.num_steps),
            ("num_minibatches", self.num_minibatches),
            ("update_epochs", self.update_epochs),
        ] {
            if v == 0 {
                return bad(key, "must be at least 1".into());
            }
        }
        if !self.batch_size().is_multiple_of(self.num_minibatches) {
            return bad(
                "num_minibatches",
                format!(
                    "{} does not divide the rollout of {} × {} = {} transitions",
                    self.num_minibatches,
                    self.num_envs,
                    self.num_steps,
                    self.batch_size()
                ),
            );
        }
        for (key, v) in [
            ("gamma", self.gamma),
            ("lambda", self.lambda),
            ("eps_start", self.eps_start),
            ("eps_end", self.eps_end),
            ("eps_decay_fraction", self.eps_decay_fraction),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(key, format!("{v} is outside [0, 1]"));
            }
        }
        if !(self.lr >= 0.0 && self.lr.is_finite()) {
            return bad(
                "lr",
                format!("{} must be a number ≥ 0 (0 freezes the network)", self.lr),
            );
        }
        if !(self.max_grad_norm >= 0.0) {
            return bad(
                "max_grad_norm",
                format!("{} must be ≥ 0", self.max_grad_norm),
            );
        }
        if !(self.reward_scale.is_finite() && self.reward_scale != 0.0) {
            return bad(
                "reward_scale",
                format!("{} must be a finite, non-zero number", self.reward_scale),
            );
        }
        self.optimizer
            .check("pqn.optimizer")
            .map_err(AgentError::Config)
    }
}

/// Q(λ) returns of one rollout, docs/algorithms.md §4, stored `[step][env]`:
/// `R_{T−1} = r_{T−1} + γ (1 − d) q_T` and
/// `R_t = r_t + γ (1 − d_t) [λ R_{t+1} + (1 − λ) q_{t+1}]`, where `q_{t+1} = next_q[t]` is
/// `max_a Q(s_{t+1}, a)` and `d_t = terminated[t]`. A truncated transition bootstraps from
/// its final observation's value `final_q[t]` and cuts the λ-trace there (the next step
/// belongs to a new episode): `R_t = r_t + γ final_q[t]`.
pub fn q_lambda_targets(
    rewards: &[f32],
    terminated: &[bool],
    truncated: &[bool],
    next_q: &[f32],
    final_q: &[f32],
    num_envs: usize,
    gamma: f32,
    lambda: f32,
) -> Vec<f32> {
    let n = rewards.len();
    assert!(
        [
            terminated.len(),
            truncated.len(),
            next_q.len(),
            final_q.len()
        ]
        .iter()
        .all(|&l| l == n)
            && n.is_multiple_of(num_envs),
        "rollout arrays of one size, a multiple of num_envs"
    );
    let steps = n / num_envs;
    let mut out = vec![0.0f32; n];
    for t in (0..steps).rev() {
        for e in 0..num_envs {
            let i = t * num_envs + e;
            out[i] = if terminated[i] {
                rewards[i]
            } else if truncated[i] {
                rewards[i] + gamma * final_q[i]
            } else if t + 1 == steps {
                rewards[i] + gamma * next_q[i]
            } else {
                let later = out[i + num_envs];
                rewards[i] + gamma * (lambda * later + (1.0 - lambda) * next_q[i])
            };
        }
    }
    out
}

/// ε after `env_steps` of schedules laid out over `horizon` steps: linear from `eps_start` to
/// `eps_end` over the first `eps_decay_fraction` of the horizon, then constant.
pub fn epsilon(config: &PqnConfig, env_steps: u64, horizon: u64) -> f64 {
    let span = config.eps_decay_fraction * horizon as f64;
    let frac = if span <= 0.0 {
        1.0
    } else {
        (env_steps as f64 / span).min(1.0)
    };
    config.eps_start + frac * (config.eps_end - config.eps_start)
}

/// Streams of random draws, one per purpose.
mod purpose {
    pub const EXPLORE: u64 = 0x4558_504c;
    pub const SHUFFLE: u64 = 0x5348_5546;
    pub const SAMPLE: u64 = 0x5341_4d50;
    pub const OPTIMIZER: u64 = 0x4f50_5449;
    pub const REGULARIZER: u64 = 0x5245_4755;
    pub const LANDSCAPE: u64 = 0x4c41_4e44;
}

/// Means over one iteration's gradient steps.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct IterationStats {
    /// MSE between Q(s, a) and the Q(λ) target.
    pub td_loss: f64,
    /// The regularizer's value (0 when its coefficient is 0 and it was skipped).
    pub reg_loss: f64,
    /// The regularizer's named terms (`sigreg_real`, `sigreg_imag`, ...).
    pub reg_terms: Vec<(&'static str, f64)>,
    /// Mean Q(s, a) of the batch.
    pub q_mean: f64,
    /// Global gradient norm before clipping.
    pub grad_norm: f64,
    /// On the iteration's first minibatch (fast path, regularizer on): the norms of the task
    /// loss's and of λ·regularizer's gradients before clipping, and their cosine (see
    /// [`crate::agent::GradientSplit`]).
    pub grad_split: Option<crate::agent::GradientSplit>,
    /// How much the iteration's update changed the greedy policy and the embedding (see
    /// [`crate::agent::Churn`]).
    pub churn: Option<crate::agent::Churn>,
    /// The gradient's norm per parameter group before clipping (`grad_norm_encoder`, ...),
    /// mean over the steps (fast path).
    pub grad_groups: Vec<(&'static str, f64)>,
    /// Mean cosine between consecutive minibatch gradients (before clipping) within the
    /// iteration (fast path, at least two minibatch steps).
    pub grad_cosine: Option<f64>,
    /// The loss landscape before and after this iteration's update, where it was requested,
    /// and the seconds the two measurements took.
    pub hessian: Option<(HessianReport, HessianReport, f64)>,
    /// Learning rate of the last step.
    pub lr: f64,
    /// ε of the rollout.
    pub epsilon: f64,
}

/// Observations of the rollout (its first) on which churn is measured.
const CHURN_PROBE: usize = 128;

/// One rollout's buffers, `[step][env]`.
#[derive(Debug, Default, Clone)]
struct Rollout {
    obs: RolloutObs,
    actions: Vec<u32>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    next_q: Vec<f32>,
    final_q: Vec<f32>,
}

impl Rollout {
    /// Empties the buffers for a rollout of `transitions` transitions on `env`, keeping their
    /// memory: an Atari rollout's observations are 115 MB of bytes, and fresh pages cost a
    /// fault each on first write.
    fn start(&mut self, transitions: usize, obs_size: usize, env: &dyn VecEnv) {
        self.obs.start_for(transitions * obs_size, env);
        self.actions.clear();
        self.rewards.clear();
        self.terminated.clear();
        self.truncated.clear();
        for q in [&mut self.next_q, &mut self.final_q] {
            q.clear();
            q.resize(transitions, 0.0);
        }
    }
}

/// The transitions the landscape is measured on.
#[derive(Debug, Default, Clone)]
struct LandscapeBatch {
    obs: Vec<f32>,
    actions: Vec<usize>,
    targets: Vec<f32>,
}

/// The PQN agent: its network, optimizer and counters.
pub struct Pqn {
    config: PqnConfig,
    /// The Q-network.
    spec: NetworkSpec,
    layout: InputLayout,
    actions: usize,
    params: Vec<f32>,
    param_layout: ParamLayout,
    optimizer: OptimizerState,
    reg_coef: f64,
    probe: SigReg,
    seed: u64,
    total_steps: u64,
    counters: Counters,
    rollout: Rollout,
    /// The network, on the fast path or on burn (shared with the greedy policies).
    net: Arc<dyn TrainableNet>,
    /// Reused passes: for training steps, for acting.
    train_pass: NetPass,
    act_pass: RefCell<NetPass>,
    grad_buf: Vec<f32>,
    /// The regularizer with its reused buffers.
    host_reg: HostRegularizer,
    /// Flat ranges of the parameter groups with parameters, for `grad_norm_<group>`.
    grad_groups: Vec<(&'static str, Vec<(usize, usize)>)>,
    /// The previous minibatch gradient of this iteration (for `grad_cosine`).
    prev_grad: crate::agent::PreviousGradient,
    /// The landscape measurement asked of the next iteration.
    landscape: Option<LandscapeRequest>,
}

/// What a checkpoint holds of the agent.
#[derive(Debug, Clone, PartialEq)]
pub struct PqnState {
    /// Flat parameters.
    pub params: Vec<f32>,
    /// Optimizer moments and step.
    pub optimizer: OptimizerState,
    /// Counters.
    pub counters: Counters,
}

impl Pqn {
    /// A fresh agent for environments with `observation` and `action` spaces. `device` must
    /// have autodiff on; `total_steps` sets the schedules.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        config: PqnConfig,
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
        let actions = match action {
            Space::Discrete(n) => *n,
            other => {
                return Err(AgentError::Config(format!(
                    "PQN needs a discrete action space, the environment has {other:?}"
                )))
            }
        };
        let shape = match observation {
            Space::Box { shape, .. } => shape.clone(),
            Space::Discrete(_) => vec![1],
        };
        if network.lecun_init_bias_max().is_some() {
            return Err(AgentError::Config(
                "network.init = \"lecun_normal\" is implemented for PPO only; PQN uses \"orthogonal\"".into(),
            ));
        }
        let layout = network
            .input_layout(&shape)
            .map_err(|e| AgentError::Config(format!("network.encoder: {e}")))?;
        if !(reg_coef >= 0.0 && reg_coef.is_finite()) {
            return Err(AgentError::Config(format!(
                "reg_coef: {reg_coef} must be a number ≥ 0"
            )));
        }
        device.seed(seed);
        let spec = network.spec(layout, actions, 0.01);
        let net = QNetwork::from_spec(&spec, device)
            .map_err(|e| AgentError::Config(format!("network: {e}")))?;
        let (params, param_layout) = params::flatten(&net);
        let reg_seed = mix64(seed ^ purpose::REGULARIZER);
        let built = regularizer
            .build(network.width, reg_seed)
            .map_err(|e| AgentError::Config(format!("regularizer: {e}")))?;
        // Diagnostics always measure SIGReg, with the run's settings when it is SIGReg.
        let probe_cfg = match regularizer {
            Regularizer::SigReg(c) => c.clone(),
            _ => SigRegConfig::default(),
        };
        let probe = probe_cfg
            .build(reg_seed)
            .map_err(|e| AgentError::Config(format!("regularizer: {e}")))?;
        let net = crate::trainable::build(
            config.engine,
            "pqn.engine",
            net,
            &spec,
            &param_layout,
            &built,
            device,
        )?
        .into();
        let host_reg = HostRegularizer::new(built);
        let grad_groups = crate::agent::group_ranges(&param_layout);
        Ok(Self {
            optimizer: config
                .optimizer
                .init(&param_layout, mix64(seed ^ purpose::OPTIMIZER)),
            config,
            layout,
            actions,
            params,
            param_layout,
            reg_coef,
            probe,
            seed,
            total_steps,
            counters: Counters::default(),
            rollout: Rollout::default(),
            net,
            train_pass: NetPass::default(),
            act_pass: RefCell::new(NetPass::default()),
            grad_buf: Vec::new(),
            host_reg,
            grad_groups,
            prev_grad: Default::default(),
            landscape: None,
            spec,
        })
    }

    /// The engine that computes the network: `host` (the CPU fast path) or `burn`.
    pub fn engine(&self) -> &'static str {
        self.net.engine()
    }

    /// The configuration.
    pub fn config(&self) -> &PqnConfig {
        &self.config
    }

    /// Counters so far.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// Number of parameters.
    pub fn num_params(&self) -> usize {
        self.params.len()
    }

    /// The flat parameters (for tests and checkpoints).
    pub fn params(&self) -> &[f32] {
        &self.params
    }

    /// Iterations the run's `total_steps` allow (at least one).
    pub fn total_iterations(&self) -> u64 {
        (self.total_steps / self.config.batch_size() as u64).max(1)
    }

    /// Environment steps the schedules run over: `pqn.schedule_steps`, or the run's length.
    fn schedule_horizon(&self) -> u64 {
        match self.config.schedule_steps {
            0 => self.total_steps,
            n => n,
        }
    }

    /// Gradient steps the lr decays over (those of the schedule horizon's iterations).
    fn schedule_grad_steps(&self) -> u64 {
        let iterations = (self.schedule_horizon() / self.config.batch_size() as u64).max(1);
        iterations * (self.config.update_epochs * self.config.num_minibatches) as u64
    }

    fn lr(&self) -> f64 {
        if self.config.lr_linear_decay {
            let frac = self.counters.grad_steps as f64 / self.schedule_grad_steps() as f64;
            self.config.lr * (1.0 - frac).max(0.0)
        } else {
            self.config.lr
        }
    }

    /// Whether the CPU fast path runs this agent.
    pub fn uses_fast_path(&self) -> bool {
        self.net.host().is_some()
    }

    /// Q values of `batch` observations, without autodiff.
    fn q_values(&self, obs: &[f32], batch: usize) -> Vec<f32> {
        let mut pass = self.act_pass.borrow_mut();
        self.net.forward(&self.params, obs, batch, false, &mut pass);
        pass.head().to_vec()
    }

    /// Q values and embeddings of `batch` observations, without autodiff.
    fn q_and_embedding(&self, obs: &[f32], batch: usize) -> (Vec<f32>, Vec<f32>) {
        let mut pass = self.act_pass.borrow_mut();
        self.net.forward(&self.params, obs, batch, false, &mut pass);
        (pass.head().to_vec(), pass.embedding())
    }

    /// One rollout and its updates on `env`, which must already be reset and hold
    /// `num_envs` environments.
    pub fn iterate(&mut self, env: &mut dyn VecEnv) -> Result<IterationStats, AgentError> {
        let (targets, eps) = self.collect(env)?;
        let (n, t_len) = (self.config.num_envs, self.config.num_steps);
        let obs_size = self.layout.obs_size();
        // The landscape on one fixed minibatch of this rollout, before and after the update.
        let started = std::time::Instant::now();
        let probe = match self.landscape.take() {
            Some(request) => {
                let batch = self.landscape_batch(&targets);
                let before = self.measure_landscape(&batch, &request)?;
                Some((request, batch, before))
            }
            None => None,
        };
        let mut landscape_seconds = started.elapsed().as_secs_f64();
        // Churn across this iteration's update, on the rollout's first observations.
        let probe_rows = (n * t_len).min(CHURN_PROBE);
        let probe_obs = self.rollout.obs.first_rows(obs_size, probe_rows);
        let before = self.q_and_embedding(&probe_obs, probe_rows);
        let mut stats = self.update(&targets)?;
        let after = self.q_and_embedding(&probe_obs, probe_rows);
        stats.churn = Some(crate::agent::Churn::of_q(&before, &after, self.actions));
        if let Some((request, batch, before)) = probe {
            let started = std::time::Instant::now();
            let after = self.measure_landscape(&batch, &request)?;
            landscape_seconds += started.elapsed().as_secs_f64();
            stats.hessian = Some((before, after, landscape_seconds));
        }
        stats.epsilon = eps;
        self.counters.iterations += 1;
        Ok(stats)
    }

    /// One rollout on `env` with the current network: its buffers, the Q(λ) targets and the
    /// rollout's ε. Counts the environment steps.
    fn collect(&mut self, env: &mut dyn VecEnv) -> Result<(Vec<f32>, f64), AgentError> {
        let (n, t_len) = (self.config.num_envs, self.config.num_steps);
        if env.num_envs() != n {
            return Err(AgentError::Config(format!(
                "pqn.num_envs is {n} but the vector env has {}",
                env.num_envs()
            )));
        }
        let obs_size = self.layout.obs_size();
        let eps = epsilon(
            &self.config,
            self.counters.env_steps,
            self.schedule_horizon(),
        );
        let mut rng = stream(self.seed, self.counters.iterations, purpose::EXPLORE);
        self.rollout.start(n * t_len, obs_size, env);
        let mut q = self.q_values(env.observations(), n);
        let mut actions = vec![0u32; n];
        let mut truncated_obs = Vec::new();
        for t in 0..t_len {
            self.rollout.obs.push(env);
            for (i, a) in actions.iter_mut().enumerate() {
                *a = if rng.random::<f64>() < eps {
                    rng.random_range(0..self.actions as u32)
                } else {
                    argmax(&q[i * self.actions..(i + 1) * self.actions])
                };
            }
            env.step(Actions::Discrete(&actions))?;
            self.rollout.actions.extend_from_slice(&actions);
            let scale = self.config.reward_scale as f32;
            if scale == 1.0 {
                self.rollout.rewards.extend_from_slice(env.rewards());
            } else {
                self.rollout
                    .rewards
                    .extend(env.rewards().iter().map(|r| r * scale));
            }
            self.rollout.terminated.extend_from_slice(env.terminated());
            let trunc = env.truncated();
            if self.config.bootstrap_truncated {
                self.rollout.truncated.extend_from_slice(trunc);
            } else {
                // Truncation treated as termination.
                let start = self.rollout.terminated.len() - n;
                for (d, &tr) in self.rollout.terminated[start..].iter_mut().zip(trunc) {
                    *d |= tr;
                }
                self.rollout.truncated.extend(std::iter::repeat_n(false, n));
            }
            // Values of the final observations of truncated episodes.
            if self.config.bootstrap_truncated {
                let idx: Vec<usize> = (0..n)
                    .filter(|&i| trunc[i] && !env.terminated()[i])
                    .collect();
                if !idx.is_empty() {
                    truncated_obs.clear();
                    for &i in &idx {
                        truncated_obs.extend_from_slice(
                            env.final_observation(i)
                                .expect("a finished episode keeps its final observation"),
                        );
                    }
                    let fq = self.q_values(&truncated_obs, idx.len());
                    for (k, &i) in idx.iter().enumerate() {
                        self.rollout.final_q[t * n + i] =
                            max(&fq[k * self.actions..(k + 1) * self.actions]);
                    }
                }
            }
            let obs = env.observations();
            q = self.q_values(obs, n);
            for i in 0..n {
                self.rollout.next_q[t * n + i] = max(&q[i * self.actions..(i + 1) * self.actions]);
            }
        }
        self.counters.env_steps += (n * t_len) as u64;
        let targets = q_lambda_targets(
            &self.rollout.rewards,
            &self.rollout.terminated,
            &self.rollout.truncated,
            &self.rollout.next_q,
            &self.rollout.final_q,
            n,
            self.config.gamma as f32,
            self.config.lambda as f32,
        );
        Ok((targets, eps))
    }

    /// The landscape's fixed minibatch: one minibatch's worth of the rollout's transitions,
    /// drawn without replacement from the iteration's stream.
    fn landscape_batch(&self, targets: &[f32]) -> LandscapeBatch {
        let batch = self.config.batch_size();
        let mb = batch / self.config.num_minibatches;
        let obs_size = self.layout.obs_size();
        let mut rng = stream(self.seed, self.counters.iterations, purpose::LANDSCAPE ^ 1);
        let rows = crate::agent::draw_without_replacement(batch, mb, &mut rng);
        LandscapeBatch {
            obs: self.rollout.obs.rows(obs_size, &rows),
            actions: rows
                .iter()
                .map(|&i| self.rollout.actions[i] as usize)
                .collect(),
            targets: rows.iter().map(|&i| targets[i]).collect(),
        }
    }

    /// Whether the landscape can be measured on this agent's network.
    fn landscape_support(&self) -> Result<&HostQNet, AgentError> {
        let host = self.net.host().ok_or_else(|| {
            AgentError::Config(
                "the Hessian diagnostics need the CPU fast path; this run's engine is burn".into(),
            )
        })?;
        host.hvp_support().map_err(AgentError::Config)?;
        Ok(host)
    }

    /// λ_max, λ_min, condition number and trace of the TD loss's Hessian (targets fixed, no
    /// regularizer: the loss the paper's code differentiates) on `batch`, with respect to
    /// the request's parameter group. Seeded by the iteration, so the measurements before
    /// and after an update use the same probes.
    fn measure_landscape(
        &self,
        batch: &LandscapeBatch,
        request: &LandscapeRequest,
    ) -> Result<HessianReport, AgentError> {
        let host = self.landscape_support()?;
        let (mb, a) = (batch.targets.len(), self.actions);
        let fwd = host.forward(&self.params, &batch.obs, mb);
        let mut dq = vec![0.0f32; mb * a];
        for k in 0..mb {
            let i = k * a + batch.actions[k];
            dq[i] = 2.0 * (fwd.q[i] - batch.targets[k]) / mb as f32;
        }
        let ranges = request.group.ranges(&self.param_layout, self.params.len());
        if ranges.is_empty() {
            return Err(AgentError::Config(format!(
                "this network has no {} parameters to take the Hessian over",
                request.group.name()
            )));
        }
        let acts = &batch.actions;
        let mut curvature = |qdot: &[f32], out: &mut [f32]| {
            out.fill(0.0);
            for k in 0..mb {
                let i = k * a + acts[k];
                out[i] = 2.0 * qdot[i] / mb as f32;
            }
        };
        let params = &self.params;
        let mut op = GroupHvp::new(ranges, params.len(), |v: &[f32], out: &mut [f32]| {
            host.hvp(params, &fwd, v, &dq, &mut curvature, out)
        });
        let mut rng = stream(self.seed, self.counters.iterations, purpose::LANDSCAPE);
        Ok(landscape::measure(&mut op, &request.settings, &mut rng))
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
        let (targets, _) = self.collect(env)?;
        let batch = self.landscape_batch(&targets);
        self.measure_landscape(&batch, request)
    }

    /// `update_epochs` passes of minibatch updates towards `targets`.
    fn update(&mut self, targets: &[f32]) -> Result<IterationStats, AgentError> {
        let batch = self.config.batch_size();
        let mb = batch / self.config.num_minibatches;
        let obs_size = self.layout.obs_size();
        let mut rng = stream(self.seed, self.counters.iterations, purpose::SHUFFLE);
        let mut order: Vec<usize> = (0..batch).collect();
        let mut sums = IterationStats::default();
        let mut means = crate::agent::StepMeans::default();
        let mut count = 0.0;
        self.prev_grad.clear();
        let mut obs = vec![0.0f32; mb * obs_size];
        let mut onehot = vec![0.0f32; mb * self.actions];
        let mut target = vec![0.0f32; mb];
        for _ in 0..self.config.update_epochs {
            // Fisher–Yates from the iteration's stream.
            for i in (1..batch).rev() {
                let j = rng.random_range(0..=i);
                order.swap(i, j);
            }
            for chunk in order.chunks(mb) {
                onehot.fill(0.0);
                self.rollout.obs.gather(&mut obs, obs_size, chunk);
                for (k, &i) in chunk.iter().enumerate() {
                    onehot[k * self.actions + self.rollout.actions[i] as usize] = 1.0;
                    target[k] = targets[i];
                }
                let step = self.train_step(&obs, &onehot, &target, count == 0.0)?;
                if step.grad_split.is_some() {
                    sums.grad_split = step.grad_split;
                }
                sums.td_loss += step.td_loss;
                sums.reg_loss += step.reg_loss;
                sums.q_mean += step.q_mean;
                sums.grad_norm += step.grad_norm;
                sums.lr = step.lr;
                means.add(&step.reg_terms, &step.grad_groups, step.grad_cosine);
                count += 1.0;
            }
        }
        sums.td_loss /= count;
        sums.reg_loss /= count;
        sums.q_mean /= count;
        sums.grad_norm /= count;
        (sums.reg_terms, sums.grad_groups, sums.grad_cosine) = means.finish();
        Ok(sums)
    }

    /// One gradient step on a minibatch (TD loss and regularizer, gradient by hand from the
    /// network's head and embedding); with `split`, also the task/regularizer gradient split.
    fn train_step(
        &mut self,
        obs: &[f32],
        onehot: &[f32],
        target: &[f32],
        split: bool,
    ) -> Result<IterationStats, AgentError> {
        let mb = target.len();
        let a = self.actions;
        let mut pass = std::mem::take(&mut self.train_pass);
        self.net.forward(&self.params, obs, mb, true, &mut pass);
        let q = pass.head();
        let regularised = self.reg_coef > 0.0;
        let embedding = if regularised {
            pass.embedding()
        } else {
            Vec::new()
        };
        let step = self.counters.grad_steps;
        let mut dq = vec![0.0f32; mb * a];
        let (mut td, mut q_sum) = (0.0f64, 0.0f64);
        for k in 0..mb {
            let row = &onehot[k * a..(k + 1) * a];
            let q_sa: f32 = q[k * a..(k + 1) * a]
                .iter()
                .zip(row)
                .map(|(q, m)| q * m)
                .sum();
            let err = q_sa - target[k];
            td += (err as f64) * (err as f64);
            q_sum += q_sa as f64;
            let g = 2.0 * err / mb as f32;
            for j in 0..a {
                dq[k * a + j] = g * row[j];
            }
        }
        let td_loss = td / mb as f64;
        let nonfinite = |what, value: f64| AgentError::NonFinite {
            what,
            value,
            grad_step: step,
            env_steps: self.counters.env_steps,
        };
        if !td_loss.is_finite() {
            return Err(nonfinite("TD loss", td_loss));
        }
        let mut reg_loss = 0.0;
        let mut reg_terms = Vec::new();
        if regularised {
            let r = self.host_reg.evaluate(
                0,
                &embedding,
                mb,
                &self.params,
                self.net.trunk_weights(),
                self.reg_coef as f32,
                step,
            );
            if !r.total.is_finite() {
                return Err(nonfinite("regularizer loss", r.total));
            }
            reg_loss = r.total;
            reg_terms = r.terms;
        }
        let dz = regularised
            .then(|| self.host_reg.embedding_grad(0))
            .flatten();
        let mut g = std::mem::take(&mut self.grad_buf);
        g.resize(self.params.len(), 0.0);
        self.net.backward(&self.params, &mut pass, &dq, dz, &mut g);
        if regularised {
            self.host_reg.add_weight_grads(0, &mut g);
        }
        // The regularizer's part alone (the backward is linear in its two inputs; the task's
        // part is the rest), measured before clipping.
        let grad_split = (split && regularised).then(|| {
            let mut g_reg = vec![0.0f32; g.len()];
            dq.fill(0.0);
            self.net
                .backward(&self.params, &mut pass, &dq, dz, &mut g_reg);
            self.host_reg.add_weight_grads(0, &mut g_reg);
            crate::agent::GradientSplit::of(&g, &g_reg)
        });
        self.train_pass = pass;
        let max_norm = (self.config.max_grad_norm > 0.0).then_some(self.config.max_grad_norm);
        let GradientMeasures {
            groups: grad_groups,
            cosine: grad_cosine,
            norm: grad_norm,
            clip,
        } = measure_gradient(&self.grad_groups, &mut self.prev_grad, &g, max_norm);
        if !grad_norm.is_finite() {
            return Err(nonfinite("gradient norm", grad_norm));
        }
        let lr = self.lr();
        self.config
            .optimizer
            .step_scaled(&mut self.optimizer, &mut self.params, &g, clip, lr);
        self.prev_grad.keep(&mut g);
        self.grad_buf = g;
        self.counters.grad_steps += 1;
        Ok(IterationStats {
            td_loss,
            reg_loss,
            reg_terms,
            q_mean: q_sum / mb as f64,
            grad_norm,
            grad_split,
            churn: None,
            grad_groups,
            grad_cosine,
            hessian: None,
            lr,
            epsilon: 0.0,
        })
    }

    /// Diagnostics on `samples` transitions drawn from the last rollout (docs/algorithms.md §3);
    /// `None` before the first rollout.
    pub fn diagnose(&self, samples: usize) -> Result<Option<RepresentationReport>, AgentError> {
        let obs_size = self.layout.obs_size();
        let available = self.rollout.obs.len() / obs_size.max(1);
        if available == 0 {
            return Ok(None);
        }
        let mut rng = stream(self.seed, self.counters.iterations, purpose::SAMPLE);
        let (obs, take) = self.rollout.obs.sample(obs_size, samples, &mut rng);
        self.net
            .report(
                &self.params,
                &obs,
                take,
                &self.probe,
                self.counters.grad_steps,
            )
            .map(Some)
    }

    /// The state a checkpoint holds.
    pub fn state(&self) -> PqnState {
        PqnState {
            params: self.params.clone(),
            optimizer: self.optimizer.clone(),
            counters: self.counters,
        }
    }

    /// The parameter layout (names and shapes) of the network.
    pub fn param_layout(&self) -> &ParamLayout {
        &self.param_layout
    }

    /// Restores a state from [`Pqn::state`] of an agent of the same configuration.
    pub fn load_state(&mut self, state: PqnState) -> Result<(), AgentError> {
        let n = self.params.len();
        if state.params.len() != n {
            return Err(AgentError::Config(format!(
                "the checkpoint holds {} parameters, this network has {n}",
                state.params.len()
            )));
        }
        // Checked by name and shape against this run's optimizer; refused whole if it differs.
        self.optimizer
            .restore(state.optimizer.step, state.optimizer.tensors)
            .map_err(AgentError::Config)?;
        self.params = state.params;
        self.counters = state.counters;
        Ok(())
    }
}

/// PQN's greedy policy at one moment: argmax Q under a copy of the parameters.
struct PqnPolicy {
    net: Arc<dyn TrainableNet>,
    params: Vec<f32>,
    actions: usize,
    pass: NetPass,
}

impl GreedyPolicy for PqnPolicy {
    fn greedy_actions(&mut self, obs: &[f32], batch: usize) -> ActionBatch {
        self.net
            .forward(&self.params, obs, batch, false, &mut self.pass);
        ActionBatch::Discrete(self.pass.head().chunks(self.actions).map(argmax).collect())
    }
}

fn max(values: &[f32]) -> f32 {
    values.iter().copied().fold(f32::NEG_INFINITY, f32::max)
}

impl crate::agent::Agent for Pqn {
    fn name(&self) -> &'static str {
        "pqn"
    }

    fn engine(&self) -> &'static str {
        Pqn::engine(self)
    }

    fn networks(&self) -> Vec<(&'static str, &NetworkSpec)> {
        vec![("q", &self.spec)]
    }

    fn iterate(
        &mut self,
        env: &mut dyn VecEnv,
    ) -> Result<crate::agent::IterationMetrics, AgentError> {
        let s = Pqn::iterate(self, env)?;
        let mut m = vec![
            ("td_loss", s.td_loss),
            ("reg_loss", s.reg_loss),
            ("q_mean", s.q_mean),
            ("grad_norm", s.grad_norm),
            ("lr", s.lr),
            ("epsilon", s.epsilon),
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
        Pqn::landscape_support(self).map(|_| ())
    }

    fn request_landscape(&mut self, request: LandscapeRequest) -> Result<(), AgentError> {
        Pqn::request_landscape(self, request)
    }

    fn landscape(
        &mut self,
        env: &mut dyn VecEnv,
        request: &LandscapeRequest,
    ) -> Result<HessianReport, AgentError> {
        Pqn::landscape(self, env, request)
    }

    fn counters(&self) -> Counters {
        Pqn::counters(self)
    }

    fn total_iterations(&self) -> u64 {
        Pqn::total_iterations(self)
    }

    fn batch_size(&self) -> usize {
        self.config.batch_size()
    }

    fn diagnose(&self, samples: usize) -> Result<Option<RepresentationReport>, AgentError> {
        Pqn::diagnose(self, samples)
    }

    fn greedy_policy(&self) -> Box<dyn GreedyPolicy> {
        Box::new(PqnPolicy {
            net: Arc::clone(&self.net),
            params: self.params.clone(),
            actions: self.actions,
            pass: NetPass::default(),
        })
    }

    fn param_layout(&self) -> &ParamLayout {
        Pqn::param_layout(self)
    }

    fn snapshot(&self) -> crate::agent::AgentSnapshot {
        let s = self.state();
        crate::agent::AgentSnapshot {
            params: s.params,
            optimizer: s.optimizer,
            counters: s.counters,
            extra: serde_json::Value::Null,
        }
    }

    fn restore(&mut self, s: crate::agent::AgentSnapshot) -> Result<(), AgentError> {
        self.load_state(PqnState {
            params: s.params,
            optimizer: s.optimizer,
            counters: s.counters,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::summarize;
    use crate::host_net::ConvActivations;
    use isorl_geometry::Embeddings;

    #[test]
    fn q_lambda_targets_match_hand_computed_values() {
        // Two envs, three steps, γ = 0.5, λ = 0.5.
        // env 0: no episode end; env 1: terminates at t = 1 (the transition t = 1 is terminal).
        let rewards = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]; // [t][env]
        let terminated = [false, false, false, true, false, false];
        let truncated = [false; 6];
        let next_q = [10.0, 20.0, 30.0, 40.0, 50.0, 60.0];
        let final_q = [0.0; 6];
        let r = q_lambda_targets(
            &rewards,
            &terminated,
            &truncated,
            &next_q,
            &final_q,
            2,
            0.5,
            0.5,
        );
        // t = 2: R = r + γ q.
        let r2 = [5.0 + 0.5 * 50.0, 6.0 + 0.5 * 60.0]; // 30, 36
                                                       // t = 1: env 0: 3 + 0.5 (0.5·30 + 0.5·30) = 18; env 1 terminal: 4.
        let r1 = [3.0 + 0.5 * (0.5 * r2[0] + 0.5 * 30.0), 4.0];
        // t = 0: env 0: 1 + 0.5 (0.5·18 + 0.5·10) = 8; env 1: 2 + 0.5 (0.5·4 + 0.5·20) = 8.
        let r0 = [
            1.0 + 0.5 * (0.5 * r1[0] + 0.5 * 10.0),
            2.0 + 0.5 * (0.5 * r1[1] + 0.5 * 20.0),
        ];
        let expected = [r0[0], r0[1], r1[0], r1[1], r2[0], r2[1]];
        assert_eq!(expected, [8.0, 8.0, 18.0, 4.0, 30.0, 36.0]);
        for (a, b) in r.iter().zip(expected) {
            assert!((a - b).abs() < 1e-6, "{r:?}");
        }
    }

    #[test]
    fn truncation_bootstraps_from_the_final_observation_and_cuts_the_trace() {
        // One env, two steps; truncated at t = 0 with final value 7.
        let r = q_lambda_targets(
            &[1.0, 2.0],
            &[false, false],
            &[true, false],
            &[100.0, 3.0],
            &[7.0, 0.0],
            1,
            0.9,
            0.65,
        );
        assert!((r[0] - (1.0 + 0.9 * 7.0)).abs() < 1e-6, "{r:?}");
        assert!((r[1] - (2.0 + 0.9 * 3.0)).abs() < 1e-6, "{r:?}");
        // λ = 1 with no ends is the discounted return plus the bootstrapped tail.
        let r = q_lambda_targets(
            &[1.0, 1.0, 1.0],
            &[false; 3],
            &[false; 3],
            &[9.0, 9.0, 4.0],
            &[0.0; 3],
            1,
            0.5,
            1.0,
        );
        assert!(
            (r[0] - (1.0 + 0.5 + 0.25 + 0.125 * 4.0)).abs() < 1e-6,
            "{r:?}"
        );
        // λ = 0 is one-step Q-learning.
        let r = q_lambda_targets(
            &[1.0, 1.0],
            &[false; 2],
            &[false; 2],
            &[6.0, 4.0],
            &[0.0; 2],
            1,
            0.5,
            0.0,
        );
        assert!(
            (r[0] - 4.0).abs() < 1e-6 && (r[1] - 3.0).abs() < 1e-6,
            "{r:?}"
        );
    }

    /// Encoder dormancy counts every (position, channel) element as a unit (the paper's
    /// definition) and, on its own, every channel; both pooled over layers by their units.
    #[test]
    fn encoder_dormancy_counts_elements_and_channels() {
        // Layer 1: [sample][position][channel], 2 × 2 × 2: channel 0 fires only at position 1,
        // channel 1 never. Layer 2: one position, 4 channels, all firing.
        let first = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 2.0, 0.0];
        let second = [1.0f32; 8];
        let encoder = [
            ConvActivations {
                data: &first,
                batch: 2,
                channels: 2,
            },
            ConvActivations {
                data: &second,
                batch: 2,
                channels: 4,
            },
        ];
        let emb: Vec<f32> = (0..2 * 4).map(|i| (i as f32 * 0.7).sin()).collect();
        let embedding = Embeddings::from_f32(2, 4, &emb).unwrap();
        let probe = SigRegConfig::default().build(1).unwrap();
        let r = summarize(&embedding, &encoder, &[], &probe, 0).unwrap();
        // Elements: 3 of layer 1's 4 are dead, none of layer 2's 4.
        assert!((r.dormant_encoder_pct.unwrap() - 100.0 * 3.0 / 8.0).abs() < 1e-9);
        // Channels: 1 of 2, then 0 of 4.
        assert!((r.dormant_encoder_channel_pct.unwrap() - 100.0 / 6.0).abs() < 1e-9);
        let none = summarize(&embedding, &[], &[], &probe, 0).unwrap();
        assert_eq!(
            (none.dormant_encoder_pct, none.dormant_encoder_channel_pct),
            (None, None)
        );
    }

    /// burn's network and the fast path report the same dormancy for the same parameters,
    /// on the MinAtar grid and the Nature CNN (every conv layer, per element and channel).
    #[test]
    fn both_engines_count_the_same_dormant_units() {
        use crate::encoders::{EncoderKind, GridPadding};
        use crate::params;
        let grid = InputLayout::new(EncoderKind::Minatar, &[6, 5, 3])
            .unwrap()
            .with_grid(GridPadding::Valid, 1.0);
        let image = InputLayout::new(EncoderKind::Atari, &[2, 36, 36]).unwrap();
        for layout in [grid, image] {
            let config = NetworkConfig {
                conv_channels: 8,
                layers: 1,
                width: 16,
                layer_norm: false,
                ..Default::default()
            };
            let device = Device::flex();
            device.seed(5);
            let net = QNetwork::new(&config, layout, 3, &device).unwrap();
            let (mut flat, playout) = params::flatten(&net);
            // Biases of the first conv very negative for half its channels, mildly for the
            // rest: some channels dead everywhere, some elements dead at some positions.
            let bias = playout
                .slots
                .iter()
                .find(|s| s.shape.len() == 1)
                .unwrap()
                .clone();
            for j in 0..bias.len() {
                flat[bias.offset + j] = if j % 2 == 0 { -100.0 } else { -0.3 };
            }
            let host = HostQNet::new(&config, layout, 3, &playout).unwrap();
            let burn = crate::trainable::BurnNet::new(
                net,
                &config.spec(layout, 3, 0.01),
                playout,
                isorl_geometry::BuiltRegularizer::None,
                &device,
            )
            .unwrap();
            let batch = 6;
            let obs: Vec<f32> = (0..batch * layout.obs_size())
                .map(|i| ((i * 37 % 11) as f32 / 11.0) * 255.0 * (i % 3) as f32 / 2.0)
                .collect();
            let probe = SigRegConfig::default().build(1).unwrap();
            let fast = host.report(&flat, &obs, batch, &probe, 0).unwrap();
            let slow = burn.report(&flat, &obs, batch, &probe, 0).unwrap();
            let (e, c) = (
                fast.dormant_encoder_pct.unwrap(),
                fast.dormant_encoder_channel_pct.unwrap(),
            );
            assert!(
                (e - slow.dormant_encoder_pct.unwrap()).abs() < 1e-9,
                "{layout:?}"
            );
            assert!(
                (c - slow.dormant_encoder_channel_pct.unwrap()).abs() < 1e-9,
                "{layout:?}"
            );
            assert!(
                c > 5.0 && e > c,
                "{layout:?}: elements {e} %, channels {c} %"
            );
        }
    }

    /// `network.init = "lecun_normal"` is PPO's (gymnax-blines'); PQN refuses it by name.
    #[test]
    fn pqn_refuses_the_lecun_init_by_name() {
        let network = NetworkConfig {
            init: crate::torso::InitKind::LecunNormal,
            ..Default::default()
        };
        let err = Pqn::new(
            PqnConfig::default(),
            &network,
            &Regularizer::None,
            0.0,
            &Space::uniform_box(&[4], -1.0, 1.0),
            &Space::Discrete(2),
            1000,
            1,
            &Device::flex().autodiff(),
        )
        .err()
        .unwrap()
        .to_string();
        assert!(err.contains("network.init") && err.contains("PPO"), "{err}");
    }

    #[test]
    fn epsilon_decays_linearly_then_stays() {
        let c = PqnConfig {
            eps_start: 1.0,
            eps_end: 0.1,
            eps_decay_fraction: 0.5,
            ..Default::default()
        };
        assert_eq!(epsilon(&c, 0, 1000), 1.0);
        assert!((epsilon(&c, 250, 1000) - 0.55).abs() < 1e-12);
        assert!((epsilon(&c, 500, 1000) - 0.1).abs() < 1e-12);
        assert!((epsilon(&c, 900, 1000) - 0.1).abs() < 1e-12);
    }

    /// `schedule_steps` lays the lr and ε schedules over its horizon, not the run's length
    /// (purejaxql's `TOTAL_TIMESTEPS_DECAY`); `reward_scale` scales what the learner sees and
    /// leaves the environment's returns alone.
    #[test]
    fn schedules_follow_the_horizon_and_rewards_are_scaled() {
        let run = |schedule_steps: u64, reward_scale: f64| {
            let config = PqnConfig {
                num_envs: 4,
                num_steps: 8,
                num_minibatches: 2,
                update_epochs: 1,
                lr: 1e-3,
                lr_linear_decay: true,
                eps_decay_fraction: 1.0,
                schedule_steps,
                reward_scale,
                ..Default::default()
            };
            let network = NetworkConfig {
                encoder: crate::encoders::EncoderKind::Flat,
                layers: 1,
                width: 8,
                ..Default::default()
            };
            let mut env = isorl_envs::registry::make_vec(
                "CartPole-v1",
                4,
                &isorl_envs::atari::AtariOptions::default(),
            )
            .unwrap();
            env.reset(7);
            let device = Device::flex().autodiff();
            let (obs, act) = (env.observation_space(), env.action_space());
            let mut agent = Pqn::new(
                config,
                &network,
                &Regularizer::None,
                0.0,
                &obs,
                &act,
                64,
                1,
                &device,
            )
            .unwrap();
            let stats: Vec<IterationStats> = (0..2)
                .map(|_| agent.iterate(env.as_mut()).unwrap())
                .collect();
            (stats, agent.rollout.rewards.clone())
        };
        // 64-step run, schedules over 128 steps: after one 32-step rollout ε is 1 − 0.25 · (1 − ε_end),
        // and the lr of the last of 4 gradient steps is lr · (1 − 3/8).
        let (stats, rewards) = run(128, 0.1);
        let c = PqnConfig::default();
        assert_eq!(stats[0].epsilon, 1.0);
        assert!((stats[1].epsilon - (1.0 - 0.25 * (1.0 - c.eps_end))).abs() < 1e-12);
        assert!(
            (stats[1].lr - 1e-3 * (1.0 - 3.0 / 8.0)).abs() < 1e-12,
            "{}",
            stats[1].lr
        );
        // Without a horizon the schedules span the run: ε halfway, lr of step 4 of 4.
        let (own, unscaled) = run(0, 1.0);
        assert!((own[1].epsilon - (1.0 - 0.5 * (1.0 - c.eps_end))).abs() < 1e-12);
        assert!(
            (own[1].lr - 1e-3 * (1.0 - 3.0 / 4.0)).abs() < 1e-12,
            "{}",
            own[1].lr
        );
        // CartPole pays 1 a step: the learner sees 0.1.
        assert!(
            rewards.iter().all(|&r| (r - 0.1).abs() < 1e-7),
            "{rewards:?}"
        );
        assert!(unscaled.iter().all(|&r| r == 1.0));
    }

    #[test]
    fn a_minibatch_count_that_does_not_divide_the_rollout_is_an_error_naming_it() {
        let c = PqnConfig {
            num_envs: 10,
            num_steps: 3,
            num_minibatches: 4,
            ..Default::default()
        };
        let err = c.check().unwrap_err().to_string();
        assert!(
            err.contains("pqn.num_minibatches") && err.contains("30"),
            "{err}"
        );
    }
}

#[cfg(test)]
mod engine_tests {
    use super::*;
    use crate::encoders::EncoderKind;
    use isorl_geometry::regularizers::{
        CovarianceWhitening, EmbeddingNorm, Parseval, SimplicialEmbedding,
    };

    fn agent(
        engine: Engine,
        regularizer: &Regularizer,
        obs: &[usize],
        network: &NetworkConfig,
    ) -> Pqn {
        agent_on(
            engine,
            regularizer,
            obs,
            network,
            &Device::flex().autodiff(),
        )
    }

    fn agent_on(
        engine: Engine,
        regularizer: &Regularizer,
        obs: &[usize],
        network: &NetworkConfig,
        device: &Device,
    ) -> Pqn {
        let config = PqnConfig {
            engine,
            ..Default::default()
        };
        Pqn::new(
            config,
            network,
            regularizer,
            0.5,
            &Space::uniform_box(obs, 0.0, 1.0),
            &Space::Discrete(3),
            10_000,
            7,
            device,
        )
        .unwrap()
    }

    /// The gradient split on the fast path: λ scales the regularizer's part and leaves the
    /// task's alone; the two parts add up to the whole gradient; without the regularizer there
    /// is no split.
    #[test]
    fn the_gradient_split_scales_with_lambda_and_adds_up_to_the_whole_gradient() {
        let network = NetworkConfig {
            layers: 2,
            width: 16,
            ..Default::default()
        };
        let sigreg = Regularizer::SigReg(SigRegConfig::default());
        let mb = 16;
        let obs: Vec<f32> = (0..mb * 5).map(|i| ((i * 13) % 11) as f32 / 11.0).collect();
        let mut onehot = vec![0.0f32; mb * 3];
        (0..mb).for_each(|k| onehot[k * 3 + k % 3] = 1.0);
        let target: Vec<f32> = (0..mb).map(|k| (k % 7) as f32 * 0.3 - 0.5).collect();
        // One agent's start for all three (burn's init draws from a shared device generator).
        let start = agent(Engine::Host, &sigreg, &[5], &network).params;
        let split_at = |coef: f64| {
            let mut a = agent(Engine::Host, &sigreg, &[5], &network);
            a.reg_coef = coef;
            a.params = start.clone();
            a.train_step(&obs, &onehot, &target, true).unwrap()
        };
        let (one, two) = (split_at(1.0), split_at(2.0));
        let (s1, s2) = (one.grad_split.unwrap(), two.grad_split.unwrap());
        assert!(s1.reg_norm > 0.0 && s1.task_norm > 0.0, "{s1:?}");
        assert!(
            (s1.task_norm - s2.task_norm).abs() <= 1e-6 * s1.task_norm,
            "{s1:?} {s2:?}"
        );
        assert!(
            (s2.reg_norm - 2.0 * s1.reg_norm).abs() <= 1e-5 * s2.reg_norm,
            "{s1:?} {s2:?}"
        );
        assert!((s1.cosine - s2.cosine).abs() < 1e-5, "{s1:?} {s2:?}");
        let whole = (s1.task_norm.powi(2)
            + s1.reg_norm.powi(2)
            + 2.0 * s1.task_norm * s1.reg_norm * s1.cosine)
            .sqrt();
        assert!(
            (whole - one.grad_norm).abs() <= 1e-4 * one.grad_norm,
            "{whole} vs {}",
            one.grad_norm
        );
        assert!(split_at(0.0).grad_split.is_none());
    }

    /// Every regularizer trains the same on the fast path as through burn's autodiff: the
    /// same TD and regularizer losses, gradient norms and parameters after a few steps, on
    /// an MLP and on the MinAtar network.
    #[test]
    fn every_regularizer_trains_alike_on_both_engines() {
        engines_agree(&Device::flex().autodiff(), 1e-4);
    }

    /// The same on burn's wgpu backend (a GPU, or Mesa's software Vulkan in CI) against the
    /// CPU fast path: the GPU code path computes PQN's step.
    #[cfg(feature = "wgpu")]
    #[test]
    fn pqn_trains_on_wgpu_as_on_the_cpu() {
        let device = Device::wgpu(Default::default()).autodiff();
        engines_agree(&device, 1e-4);
    }

    /// Three train steps on the burn engine on `device` against the fast path, from the
    /// same parameters: losses, terms, gradient norm and parameters agree to `tol`
    /// (relative).
    fn engines_agree(device: &Device, tol: f64) {
        let regularizers = [
            Regularizer::SigReg(SigRegConfig::default()),
            Regularizer::CovarianceWhitening(CovarianceWhitening::default()),
            Regularizer::EmbeddingNorm(EmbeddingNorm { target: None }),
            Regularizer::EmbeddingNorm(EmbeddingNorm { target: Some(2.0) }),
            Regularizer::Parseval(Parseval::default()),
            Regularizer::SimplicialEmbedding(SimplicialEmbedding::default()),
        ];
        let mlp = NetworkConfig {
            layers: 2,
            width: 32,
            ..Default::default()
        };
        let minatar = NetworkConfig {
            encoder: EncoderKind::Minatar,
            conv_channels: 4,
            layers: 1,
            width: 16,
            ..Default::default()
        };
        for (obs_shape, network) in [(vec![5usize], mlp), (vec![10, 10, 2], minatar)] {
            for regularizer in &regularizers {
                let mut burn = agent_on(Engine::Burn, regularizer, &obs_shape, &network, device);
                let mut host = agent(Engine::Host, regularizer, &obs_shape, &network);
                assert!(host.uses_fast_path() && !burn.uses_fast_path());
                // The same start (burn's init draws from a device generator that tests running
                // in parallel share, so the two inits need not agree).
                host.params = burn.params.clone();
                let mb = 16;
                let obs_size: usize = obs_shape.iter().product();
                for step in 0..3 {
                    let obs: Vec<f32> = (0..mb * obs_size)
                        .map(|i| (((i * 13 + step * 7) % 11) as f32 / 11.0).powi(2))
                        .collect();
                    let mut onehot = vec![0.0f32; mb * 3];
                    for k in 0..mb {
                        onehot[k * 3 + (k + step) % 3] = 1.0;
                    }
                    let target: Vec<f32> = (0..mb)
                        .map(|k| ((k * 5 + step) % 7) as f32 * 0.3 - 0.5)
                        .collect();
                    let a = burn.train_step(&obs, &onehot, &target, false).unwrap();
                    let b = host.train_step(&obs, &onehot, &target, false).unwrap();
                    let what = format!("{} on {obs_shape:?}, step {step}", regularizer.name());
                    let close = |x: f64, y: f64| (x - y).abs() <= tol * (1.0 + x.abs());
                    assert!(
                        close(a.td_loss, b.td_loss),
                        "{what}: TD {} vs {}",
                        a.td_loss,
                        b.td_loss
                    );
                    assert!(
                        close(a.reg_loss, b.reg_loss),
                        "{what}: reg {} vs {}",
                        a.reg_loss,
                        b.reg_loss
                    );
                    assert!(
                        close(a.grad_norm, b.grad_norm),
                        "{what}: grad norm {} vs {}",
                        a.grad_norm,
                        b.grad_norm
                    );
                    let names: Vec<_> = a.reg_terms.iter().map(|t| t.0).collect();
                    let host_names: Vec<_> = b.reg_terms.iter().map(|t| t.0).collect();
                    assert_eq!(names, host_names, "{what}");
                    for ((_, x), (_, y)) in a.reg_terms.iter().zip(&b.reg_terms) {
                        assert!(close(*x, *y), "{what}: term {x} vs {y}");
                    }
                    let kinds_with_loss = !matches!(
                        regularizer,
                        Regularizer::SimplicialEmbedding(_) | Regularizer::None
                    );
                    assert_eq!(a.reg_loss > 0.0, kinds_with_loss, "{what}: {}", a.reg_loss);
                }
                let scale = burn.params.iter().fold(0f32, |m, p| m.max(p.abs()));
                for (i, (x, y)) in burn.params.iter().zip(&host.params).enumerate() {
                    assert!(
                        (x - y).abs() <= tol as f32 * scale,
                        "{} on {obs_shape:?}: parameter {i}: burn {x} vs host {y}",
                        regularizer.name()
                    );
                }
            }
        }
    }
}
