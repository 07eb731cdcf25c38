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
pub fn is_last_value(column: &str) -> bool {
    matches!(column, "lr" | "epsilon" | "hessian_seconds")
        || isorl_agents::landscape::COLUMNS.contains(&column)
}

/// The engine an agent's network runs on: the CPU fast path only on the CPU backend, so on
/// a GPU backend `auto` is burn and `host` an error naming the config `key`.
pub(crate) fn engine_for(
    backend: BackendChoice,
    key: &str,
    engine: Engine,
) -> Result<Engine, String> {
    if backend == BackendChoice::Flex {
        return Ok(engine);
    }
    match engine {
        Engine::Auto | Engine::Burn => Ok(Engine::Burn),
        Engine::Host => Err(format!(
            "{key} = \"host\" is the CPU fast path, but backend = \"{}\": set \
             {key} = \"auto\" (or \"burn\") to train on it, or backend = \"flex\"",
            backend.name()
        )),
    }
}

/// Builds the agent `config` names for `env`.
pub fn build_agent(
    config: &RunConfig,
    env: &dyn VecEnv,
    device: &burn::tensor::Device,
) -> Result<Box<dyn Agent>, String> {
    let (obs, act) = (env.observation_space(), env.action_space());
    let backend: BackendChoice = config
        .backend
        .parse()
        .map_err(|e| format!("backend: {e}"))?;
    let mut pqn = config.pqn.clone();
    let mut ppo = config.ppo.clone();
    match config.agent {
        AgentKind::Pqn => pqn.engine = engine_for(backend, "pqn.engine", pqn.engine)?,
        AgentKind::Ppo => ppo.engine = engine_for(backend, "ppo.engine", ppo.engine)?,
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
            ppo,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_engine_follows_the_backend() {
        use BackendChoice::{Cuda, Flex, Wgpu};
        for key in ["pqn.engine", "ppo.engine"] {
            for e in [Engine::Auto, Engine::Burn, Engine::Host] {
                assert_eq!(engine_for(Flex, key, e), Ok(e));
            }
            for gpu in [Cuda, Wgpu] {
                assert_eq!(engine_for(gpu, key, Engine::Auto), Ok(Engine::Burn));
                assert_eq!(engine_for(gpu, key, Engine::Burn), Ok(Engine::Burn));
                let err = engine_for(gpu, key, Engine::Host).unwrap_err();
                assert!(err.contains(key) && err.contains(gpu.name()), "{err}");
            }
        }
    }
}
