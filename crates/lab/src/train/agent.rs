//! The agents a run can train — PQN and PPO, behind [`isorl_agents::Agent`] — built from a
//! run config.
//!
//! Each iteration reports its statistics as named metric columns, so the runner logs what
//! the agent has without knowing which one it is; the state a checkpoint needs is the flat
//! parameters, the optimizer's named tensors, the counters and an agent-specific JSON part
//! (PPO's normalisation statistics).

use isorl_agents::pqn::Engine;
use isorl_agents::{Ppo, Pqn};
use isorl_envs::VecEnv;

pub use isorl_agents::agent::{Agent, AgentSnapshot, IterationMetrics};

use super::config::{AgentKind, RunConfig};
use crate::device::BackendChoice;

/// Columns logged as their latest value rather than an interval mean (the runner averages
/// the others over a log interval).
pub const LAST_VALUE: &[&str] = &["lr", "epsilon"];

/// Builds the agent `config` names for `env`.
pub fn build_agent(
    config: &RunConfig,
    env: &dyn VecEnv,
    device: &burn::tensor::Device,
) -> Result<Box<dyn Agent>, String> {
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
        .map(|a| Box::new(a) as Box<dyn Agent>),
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
        .map(|a| Box::new(a) as Box<dyn Agent>),
    }
    .map_err(|e| e.to_string())
}
