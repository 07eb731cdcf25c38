//! The agents a run can train, behind one interface the runner uses: PQN and PPO.
//!
//! Each iteration reports its statistics as named metric columns, so the runner logs what
//! the agent has without knowing which one it is; the state a checkpoint needs is the flat
//! parameters, the optimizer, the counters and an agent-specific JSON part (PPO's
//! normalisation statistics).

use isorl_agents::optim::OptimizerState;
use isorl_agents::params::ParamLayout;
use isorl_agents::ppo::{ActionBatch, Normalizers, PpoState};
use isorl_agents::pqn::{Counters, Engine, PqnState, RepresentationReport};
use isorl_agents::{AgentError, Ppo, Pqn};
use isorl_envs::VecEnv;

use super::config::{AgentKind, RunConfig};
use crate::device::BackendChoice;

/// A training agent.
pub enum Agent {
    Pqn(Box<Pqn>),
    Ppo(Box<Ppo>),
}

/// One iteration's statistics: `(metric column, value)`. Columns in [`LAST_VALUE`] are the
/// iteration's value; the runner averages the others over a log interval.
pub type IterationMetrics = Vec<(&'static str, f64)>;

/// Columns logged as their latest value rather than an interval mean.
pub const LAST_VALUE: &[&str] = &["lr", "epsilon"];

/// Everything of the agent a checkpoint stores.
pub struct AgentSnapshot {
    pub params: Vec<f32>,
    pub optimizer: OptimizerState,
    pub counters: Counters,
    /// Agent-specific state (PPO: normalisers), `null` for PQN.
    pub extra: serde_json::Value,
}

impl Agent {
    /// Builds the agent `config` names for `env`.
    pub fn build(
        config: &RunConfig,
        env: &dyn VecEnv,
        device: &burn::tensor::Device,
    ) -> Result<Self, String> {
        let (obs, act) = (env.observation_space(), env.action_space());
        let backend: BackendChoice = config.backend.parse().map_err(|e| format!("backend: {e}"))?;
        let on_gpu = backend != BackendChoice::Flex;
        let mut pqn = config.pqn.clone();
        // The engine follows the backend: the CPU fast path only on the CPU backend.
        if on_gpu {
            match pqn.engine {
                Engine::Auto => pqn.engine = Engine::Burn,
                Engine::Burn => {}
                Engine::Host => {
                    return Err(format!(
                        "pqn.engine = \"host\" is the CPU fast path, but backend = \"{}\": set \
                         pqn.engine = \"auto\" (or \"burn\") to train on it, or backend = \"flex\"",
                        backend.name()
                    ))
                }
            }
        }
        if on_gpu && config.agent == AgentKind::Ppo {
            return Err(format!(
                "PPO trains on the CPU fast path only; backend = \"{}\" cannot train it (use \
                 backend = \"flex\")",
                backend.name()
            ));
        }
        match config.agent {
            AgentKind::Pqn => Pqn::new(
                pqn,
                &config.network,
                &config.regularizer,
                config.reg_coef,
                &obs,
                &act,
                config.total_steps,
                config.seed,
                device,
            )
            .map(|a| Agent::Pqn(Box::new(a))),
            AgentKind::Ppo => Ppo::new(
                config.ppo.clone(),
                &config.network,
                &config.regularizer,
                config.reg_coef,
                &obs,
                &act,
                config.total_steps,
                config.seed,
                device,
            )
            .map(|a| Agent::Ppo(Box::new(a))),
        }
        .map_err(|e| e.to_string())
    }

    /// `pqn` or `ppo`.
    pub fn name(&self) -> &'static str {
        match self {
            Agent::Pqn(_) => "pqn",
            Agent::Ppo(_) => "ppo",
        }
    }

    /// The engine that computes the network (`host` or `burn`).
    pub fn engine(&self) -> &'static str {
        match self {
            Agent::Pqn(a) => a.engine(),
            Agent::Ppo(a) => a.engine(),
        }
    }

    /// One rollout and its updates.
    pub fn iterate(&mut self, env: &mut dyn VecEnv) -> Result<IterationMetrics, AgentError> {
        Ok(match self {
            Agent::Pqn(a) => {
                let s = a.iterate(env)?;
                let mut m = vec![
                    ("td_loss", s.td_loss),
                    ("reg_loss", s.reg_loss),
                    ("q_mean", s.q_mean),
                    ("grad_norm", s.grad_norm),
                    ("lr", s.lr),
                    ("epsilon", s.epsilon),
                ];
                m.extend(part_columns(&s.reg_terms));
                m
            }
            Agent::Ppo(a) => {
                let s = a.iterate(env)?;
                vec![
                    ("policy_loss", s.policy_loss),
                    ("value_loss", s.value_loss),
                    ("entropy", s.entropy),
                    ("approx_kl", s.approx_kl),
                    ("clip_fraction", s.clip_fraction),
                    ("explained_variance", s.explained_variance),
                    ("reg_loss", s.reg_loss),
                    ("grad_norm", s.grad_norm),
                    ("lr", s.lr),
                ]
                .into_iter()
                .chain(part_columns(&s.reg_terms))
                .collect()
            }
        })
    }

    pub fn counters(&self) -> Counters {
        match self {
            Agent::Pqn(a) => a.counters(),
            Agent::Ppo(a) => a.counters(),
        }
    }

    pub fn total_iterations(&self) -> u64 {
        match self {
            Agent::Pqn(a) => a.total_iterations(),
            Agent::Ppo(a) => a.total_iterations(),
        }
    }

    /// Environment steps per iteration.
    pub fn batch_size(&self) -> usize {
        match self {
            Agent::Pqn(a) => a.config().batch_size(),
            Agent::Ppo(a) => a.config().batch_size(),
        }
    }

    pub fn diagnose(&self, samples: usize) -> Result<Option<RepresentationReport>, AgentError> {
        match self {
            Agent::Pqn(a) => a.diagnose(samples),
            Agent::Ppo(a) => a.diagnose(samples),
        }
    }

    /// The evaluation policy's actions (greedy Q, argmax logits, or the Gaussian mean).
    pub fn greedy_actions(&self, obs: &[f32], batch: usize) -> ActionBatch {
        match self {
            Agent::Pqn(a) => ActionBatch::Discrete(a.greedy_actions(obs, batch)),
            Agent::Ppo(a) => a.greedy_actions(obs, batch),
        }
    }

    pub fn param_layout(&self) -> &ParamLayout {
        match self {
            Agent::Pqn(a) => a.param_layout(),
            Agent::Ppo(a) => a.param_layout(),
        }
    }

    pub fn snapshot(&self) -> AgentSnapshot {
        match self {
            Agent::Pqn(a) => {
                let s = a.state();
                AgentSnapshot {
                    params: s.params,
                    optimizer: s.optimizer,
                    counters: s.counters,
                    extra: serde_json::Value::Null,
                }
            }
            Agent::Ppo(a) => {
                let s = a.state();
                AgentSnapshot {
                    params: s.params,
                    optimizer: s.optimizer,
                    counters: s.counters,
                    extra: serde_json::to_value(&s.normalizers).expect("normalisers serialize"),
                }
            }
        }
    }

    pub fn restore(&mut self, s: AgentSnapshot) -> Result<(), String> {
        match self {
            Agent::Pqn(a) => a
                .load_state(PqnState {
                    params: s.params,
                    optimizer: s.optimizer,
                    counters: s.counters,
                })
                .map_err(|e| e.to_string()),
            Agent::Ppo(a) => {
                let normalizers: Normalizers = serde_json::from_value(s.extra)
                    .map_err(|e| format!("PPO normalisation state does not parse: {e}"))?;
                a.load_state(PpoState {
                    params: s.params,
                    optimizer: s.optimizer,
                    counters: s.counters,
                    normalizers,
                })
                .map_err(|e| e.to_string())
            }
        }
    }
}

/// The metrics columns of a regularizer's named terms: SIGReg's real and imaginary parts as
/// `reg_real`, `reg_imag` (the other regularizers' terms have no column).
fn part_columns(terms: &[(&'static str, f64)]) -> Vec<(&'static str, f64)> {
    terms
        .iter()
        .filter_map(|&(name, value)| match name {
            "sigreg_real" => Some(("reg_real", value)),
            "sigreg_imag" => Some(("reg_imag", value)),
            _ => None,
        })
        .collect()
}
