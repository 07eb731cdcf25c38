//! Evaluation episodes: greedy returns on fresh environments, computed beside training.
//!
//! At a log point the runner takes the agent's greedy policy (a detached copy of its
//! parameters, [`GreedyPolicy`]) and hands it to [`Evaluator::start`]; training goes on while
//! the episodes run on a thread of their own, and the runner collects the returns
//! ([`PendingEval::wait`]) before the next log point, a checkpoint or the end of the run. The
//! returns depend only on the policy, the environment and the seed, so they are the same
//! whether the episodes ran beside training or in line with it. With one worker thread
//! (`--threads 1`) they run in line, so the run keeps to the one core it was given.

use std::sync::mpsc;

use isorl_agents::agent::GreedyPolicy;
use isorl_envs::atari::AtariOptions;

use super::agent::Agent;
use super::config::RunConfig;
use crate::video::EpisodeTrace;

/// What evaluation episodes run on: an environment id with its Atari options.
#[derive(Debug, Clone)]
pub struct EvalEnv {
    /// Environment id.
    pub env: String,
    /// Atari options for evaluation (whole games, raw rewards).
    pub atari: AtariOptions,
}

impl EvalEnv {
    /// The run's environment, as evaluation plays it.
    pub fn of(config: &RunConfig) -> Self {
        Self {
            env: config.env.clone(),
            atari: config.atari.for_evaluation(),
        }
    }
}

/// Greedy returns of `episodes` episodes, one per environment, on fresh environments of the
/// run's env seeded from `seed`; an episode longer than `max_steps` is cut and counts with
/// its partial return. Atari games are evaluated as scores are reported: whole games (no
/// episodic life), raw rewards.
pub fn greedy_returns(
    agent: &dyn Agent,
    config: &RunConfig,
    episodes: usize,
    seed: u64,
    max_steps: usize,
) -> Result<Vec<f64>, String> {
    let mut policy = agent.greedy_policy();
    returns_of(
        policy.as_mut(),
        &EvalEnv::of(config),
        episodes,
        seed,
        max_steps,
    )
}

/// [`greedy_returns`] of a detached policy.
pub fn returns_of(
    policy: &mut dyn GreedyPolicy,
    on: &EvalEnv,
    episodes: usize,
    seed: u64,
    max_steps: usize,
) -> Result<Vec<f64>, String> {
    play(policy, on, episodes, seed, max_steps, None)
}

/// [`returns_of`] with each episode's observations and rewards kept, for a video: the same
/// episodes, the same returns.
pub fn traces_of(
    policy: &mut dyn GreedyPolicy,
    on: &EvalEnv,
    episodes: usize,
    seed: u64,
    max_steps: usize,
) -> Result<(Vec<f64>, Vec<EpisodeTrace>), String> {
    let mut traces = vec![EpisodeTrace::default(); episodes];
    let returns = play(policy, on, episodes, seed, max_steps, Some(&mut traces))?;
    Ok((returns, traces))
}

/// The evaluation episodes, one per environment; `traces` (one per episode) gets every
/// observation acted on, the environment's picture of it where it draws itself, and every
/// reward while its episode runs.
fn play(
    policy: &mut dyn GreedyPolicy,
    on: &EvalEnv,
    episodes: usize,
    seed: u64,
    max_steps: usize,
    mut traces: Option<&mut [EpisodeTrace]>,
) -> Result<Vec<f64>, String> {
    if episodes == 0 {
        return Ok(vec![]);
    }
    let mut env =
        isorl_envs::make_vec(&on.env, episodes, &on.atari).map_err(|e| format!("env: {e}"))?;
    env.reset(seed);
    let obs_len = env.observations().len() / episodes;
    let mut returns = vec![0.0f64; episodes];
    let mut done = vec![false; episodes];
    for _ in 0..max_steps {
        if let Some(traces) = traces.as_deref_mut() {
            for (i, trace) in traces.iter_mut().enumerate() {
                if !done[i] {
                    let row = &env.observations()[i * obs_len..(i + 1) * obs_len];
                    trace.observations.push(row.to_vec());
                    trace.frames.extend(env.render(i));
                }
            }
        }
        let actions = policy.greedy_actions(env.observations(), episodes);
        env.step(actions.as_actions()).map_err(|e| e.to_string())?;
        for i in 0..episodes {
            if !done[i] {
                returns[i] += env.rewards()[i] as f64;
                if let Some(traces) = traces.as_deref_mut() {
                    traces[i].rewards.push(env.rewards()[i] as f64);
                }
                if env.terminated()[i] || env.truncated()[i] {
                    done[i] = true;
                }
            }
        }
        if done.iter().all(|&d| d) {
            break;
        }
    }
    Ok(returns)
}

/// Runs evaluation episodes beside training, on a one-thread pool of its own (so the
/// episodes' vector env steps its environments in turn there), or in line when the run has
/// one worker thread.
pub struct Evaluator {
    beside: Option<rayon::ThreadPool>,
}

impl Evaluator {
    /// Beside training when the current pool has more than one thread.
    pub fn new() -> Result<Self, String> {
        let beside = if rayon::current_num_threads() > 1 {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .thread_name(|_| "isorl-eval".into())
                .build()
                .map_err(|e| format!("cannot start the evaluation thread: {e}"))?;
            Some(pool)
        } else {
            None
        };
        Ok(Self { beside })
    }

    /// Whether episodes run beside training.
    pub fn is_beside(&self) -> bool {
        self.beside.is_some()
    }

    /// Starts `episodes` greedy episodes of `policy` (see [`returns_of`]).
    pub fn start(
        &self,
        policy: Box<dyn GreedyPolicy>,
        on: EvalEnv,
        episodes: usize,
        seed: u64,
        max_steps: usize,
    ) -> PendingEval {
        let (send, receive) = mpsc::channel();
        let run = move || {
            let mut policy = policy;
            let returns = returns_of(policy.as_mut(), &on, episodes, seed, max_steps);
            // The runner may have stopped waiting (an error elsewhere): nothing to report.
            let _ = send.send(returns);
        };
        match &self.beside {
            Some(pool) => pool.spawn(run),
            None => run(),
        }
        PendingEval { receive }
    }
}

/// Returns of episodes started by [`Evaluator::start`].
pub struct PendingEval {
    receive: mpsc::Receiver<Result<Vec<f64>, String>>,
}

impl PendingEval {
    /// The returns, once the episodes have ended.
    pub fn wait(self) -> Result<Vec<f64>, String> {
        self.receive.recv().map_err(|_| {
            "the evaluation thread stopped before its episodes ended (it panicked)".to_string()
        })?
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use isorl_agents::agent::ActionBatch;

    /// Pushes the cart left when the pole leans left, else right: episodes of varied lengths.
    struct Lean;

    impl GreedyPolicy for Lean {
        fn greedy_actions(&mut self, obs: &[f32], _batch: usize) -> ActionBatch {
            ActionBatch::Discrete(obs.chunks(4).map(|o| u32::from(o[2] > 0.0)).collect())
        }
    }

    fn cartpole() -> EvalEnv {
        EvalEnv {
            env: "CartPole-v1".into(),
            atari: AtariOptions::default(),
        }
    }

    /// Episodes beside training (a two-thread pool) return what they return in line (one
    /// thread), and several can be pending at once.
    #[test]
    fn episodes_beside_training_return_what_they_return_in_line() {
        let in_line = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| {
                let e = Evaluator::new().unwrap();
                assert!(!e.is_beside());
                e.start(Box::new(Lean), cartpole(), 6, 11, 500)
                    .wait()
                    .unwrap()
            });
        assert_eq!(in_line.len(), 6);
        assert!(in_line.iter().all(|&r| r >= 1.0));
        let (a, b) = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap()
            .install(|| {
                let e = Evaluator::new().unwrap();
                assert!(e.is_beside());
                let a = e.start(Box::new(Lean), cartpole(), 6, 11, 500);
                let b = e.start(Box::new(Lean), cartpole(), 6, 12, 500);
                (a.wait().unwrap(), b.wait().unwrap())
            });
        assert_eq!(a, in_line);
        assert_ne!(b, in_line, "another seed plays other episodes");
        // A cap cuts every episode at it.
        let capped = Evaluator::new()
            .unwrap()
            .start(Box::new(Lean), cartpole(), 3, 11, 2)
            .wait()
            .unwrap();
        assert_eq!(capped, vec![2.0; 3]);
    }
}
