//! Vector environments: many [`Env`]s stepped as one, Gymnasium's `SyncVectorEnv` with
//! same-step autoreset.
//!
//! After `step`, for each environment whose episode ended (`terminated || truncated`) the
//! environment has already been reset: `observations()` holds the first observation of the
//! next episode and `final_observation(i)` the last one of the finished episode, so an agent
//! can bootstrap through truncation. Finished episodes' raw return, length and summed
//! [`Env::step_info`] terms accumulate until [`VecEnv::drain_episodes`].

use rayon::prelude::*;

use crate::env::{Action, Env, Frame};
use crate::error::EnvError;
use crate::space::Space;

/// When a finished environment is reset. Agents assert the mode they support.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AutoresetMode {
    /// Reset inside the step that ended the episode; the final observation is kept aside.
    SameStep,
}

/// One batch of actions, one per environment.
#[derive(Debug, Clone, Copy)]
pub enum Actions<'a> {
    /// Indices, `num_envs` of them.
    Discrete(&'a [u32]),
    /// Vectors, `num_envs × action_dim`, row-major.
    Continuous(&'a [f32]),
}

/// A finished episode: raw (unclipped, undiscounted) return and length.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeStats {
    /// Which environment it ran in.
    pub env_index: usize,
    /// Sum of raw rewards.
    pub episode_return: f64,
    /// Number of steps.
    pub length: usize,
    /// Each [`Env::step_info`] term summed over the episode's steps, in the environment's
    /// order (MuJoCo: the reward's parts, which add up to the return, and `x_velocity`;
    /// empty for environments without terms).
    #[serde(default)]
    pub info_sums: Vec<(String, f64)>,
}

/// Many environments stepped together.
pub trait VecEnv: Send {
    /// Number of environments.
    fn num_envs(&self) -> usize;
    /// Observation space of one environment.
    fn observation_space(&self) -> Space;
    /// Action space of one environment.
    fn action_space(&self) -> Space;
    /// The autoreset mode.
    fn autoreset_mode(&self) -> AutoresetMode;
    /// Resets every environment; environment `i` is seeded with `seed + i`.
    fn reset(&mut self, seed: u64);
    /// Steps every environment with its action.
    fn step(&mut self, actions: Actions<'_>) -> Result<(), EnvError>;
    /// Current observations, `num_envs × obs_size`, row-major.
    fn observations(&self) -> &[f32];
    /// The current observations as bytes, where the environments make bytes (Atari frames):
    /// `observations()[k] == observation_bytes()[k] as f32` for every `k`. A rollout can keep
    /// these instead, at a quarter of the memory. `None` elsewhere.
    fn observation_bytes(&self) -> Option<&[u8]> {
        None
    }
    /// Rewards of the last step.
    fn rewards(&self) -> &[f32];
    /// `terminated` flags of the last step.
    fn terminated(&self) -> &[bool];
    /// `truncated` flags of the last step.
    fn truncated(&self) -> &[bool];
    /// The last observation of the episode environment `i` finished on the last step.
    fn final_observation(&self, i: usize) -> Option<&[f32]>;
    /// Takes the episodes finished since the last call.
    fn drain_episodes(&mut self) -> Vec<EpisodeStats>;
    /// Environment `i`'s current state as a picture, where its environments draw themselves
    /// ([`Env::render`]); `None` elsewhere.
    fn render(&self, _i: usize) -> Option<Frame> {
        None
    }
    /// Emulator frames run so far over all environments, where an emulator counts them
    /// (Atari: every frame, no-op starts and game resets included); `None` elsewhere.
    fn emulator_frames(&self) -> Option<u64> {
        None
    }
    /// Everything that decides what later steps return (each environment's state, the
    /// current observations, running episode returns) as JSON, for checkpoints.
    fn save_state(&self) -> serde_json::Value;
    /// Restores a state written by [`VecEnv::save_state`] of a vector env of the same
    /// environments and size.
    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), EnvError>;
}

struct Slot {
    env: Box<dyn Env>,
    episode_return: f64,
    length: usize,
    /// The episode's [`Env::step_info`] sums so far (empty for environments without terms).
    info_sums: Vec<(String, f64)>,
}

/// Adds one step's [`Env::step_info`] terms to an episode's sums.
fn add_info(sums: &mut Vec<(String, f64)>, info: Vec<(&'static str, f64)>) {
    for (name, value) in info {
        match sums.iter_mut().find(|(k, _)| k == name) {
            Some((_, sum)) => *sum += value,
            None => sums.push((name.to_string(), value)),
        }
    }
}

/// The vector env over boxed [`Env`]s; steps them on rayon's pool when there are enough.
pub struct SyncVecEnv {
    slots: Vec<Slot>,
    obs_size: usize,
    action_size: usize,
    obs: Vec<f32>,
    final_obs: Vec<f32>,
    has_final: Vec<bool>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    episodes: Vec<EpisodeStats>,
    parallel: Parallelism,
    /// Moving averages of a batch step, serial and on the pool, in ns ([`Parallelism::Auto`]).
    batch_ns: [f64; 2],
    batches: u64,
}

/// Whether a batch step runs on rayon's pool.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Parallelism {
    /// Measure both ways and use the faster: the first 64 batch steps alternate, then every
    /// 1024th step re-measures the way not in use. Why: the pool's hand-off costs about as much
    /// as a cheap game's whole batch step, so cheap games step faster serially and costly
    /// ones on the pool (measurements: docs/results/fast-path-notes.md).
    Auto,
    /// The pool whenever there are at least this many environments.
    From(usize),
}

/// Batch steps [`Parallelism::Auto`] alternates over before choosing.
const PROBE_STEPS: u64 = 64;
/// How often it re-measures the way not in use.
const REPROBE_EVERY: u64 = 1024;

impl SyncVecEnv {
    /// `n` instances from `make`.
    pub fn new(n: usize, make: impl Fn() -> Box<dyn Env>) -> Self {
        assert!(n > 0, "a vector env needs at least one environment");
        let slots: Vec<Slot> = (0..n)
            .map(|_| Slot {
                env: make(),
                episode_return: 0.0,
                info_sums: Vec::new(),
                length: 0,
            })
            .collect();
        let obs_size = slots[0].env.observation_space().flat_size();
        let action_size = slots[0].env.action_space().flat_size();
        Self {
            slots,
            obs_size,
            action_size,
            obs: vec![0.0; n * obs_size],
            final_obs: vec![0.0; n * obs_size],
            has_final: vec![false; n],
            rewards: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            episodes: Vec::new(),
            parallel: Parallelism::Auto,
            batch_ns: [0.0; 2],
            batches: 0,
        }
    }

    /// Steps on the thread pool whenever there are at least `n` environments, instead of
    /// deciding by measured cost ([`Parallelism::Auto`], the default).
    pub fn with_parallel_threshold(mut self, n: usize) -> Self {
        self.parallel = Parallelism::From(n);
        self
    }

    fn use_pool(&self) -> bool {
        let n = self.slots.len();
        match self.parallel {
            Parallelism::From(k) => n >= k,
            Parallelism::Auto if n < 2 || rayon::current_num_threads() < 2 => false,
            Parallelism::Auto => {
                let faster_on_pool = self.batch_ns[1] < self.batch_ns[0];
                if self.batches < PROBE_STEPS {
                    self.batches % 2 == 1
                } else if self.batches.is_multiple_of(REPROBE_EVERY) {
                    !faster_on_pool
                } else {
                    faster_on_pool
                }
            }
        }
    }

    fn record(&mut self, pool: bool, ns: f64) {
        let avg = &mut self.batch_ns[usize::from(pool)];
        *avg = if *avg == 0.0 {
            ns
        } else {
            0.8 * *avg + 0.2 * ns
        };
        self.batches += 1;
    }
}

/// Per-environment outputs of one step, laid out as the batch buffers.
struct Out<'a> {
    obs: &'a mut [f32],
    final_obs: &'a mut [f32],
    has_final: &'a mut bool,
    reward: &'a mut f32,
    terminated: &'a mut bool,
    truncated: &'a mut bool,
}

fn step_one(
    i: usize,
    slot: &mut Slot,
    action: Action<'_>,
    out: Out<'_>,
) -> Result<Option<EpisodeStats>, EnvError> {
    let step = slot.env.step(action, out.obs).map_err(|e| e.in_env(i))?;
    slot.episode_return += step.reward;
    slot.length += 1;
    add_info(&mut slot.info_sums, slot.env.step_info());
    *out.reward = step.reward as f32;
    *out.terminated = step.terminated;
    *out.truncated = step.truncated;
    *out.has_final = step.terminated || step.truncated;
    if *out.has_final {
        out.final_obs.copy_from_slice(out.obs);
        slot.env.reset(None, out.obs);
        let done = EpisodeStats {
            env_index: i,
            episode_return: slot.episode_return,
            length: slot.length,
            info_sums: std::mem::take(&mut slot.info_sums),
        };
        slot.episode_return = 0.0;
        slot.length = 0;
        return Ok(Some(done));
    }
    Ok(None)
}

impl VecEnv for SyncVecEnv {
    fn num_envs(&self) -> usize {
        self.slots.len()
    }

    fn observation_space(&self) -> Space {
        self.slots[0].env.observation_space()
    }

    fn action_space(&self) -> Space {
        self.slots[0].env.action_space()
    }

    fn autoreset_mode(&self) -> AutoresetMode {
        AutoresetMode::SameStep
    }

    fn reset(&mut self, seed: u64) {
        for (i, (slot, obs)) in self
            .slots
            .iter_mut()
            .zip(self.obs.chunks_mut(self.obs_size))
            .enumerate()
        {
            slot.env.reset(Some(seed.wrapping_add(i as u64)), obs);
            slot.episode_return = 0.0;
            slot.length = 0;
            slot.info_sums.clear();
        }
        self.has_final.fill(false);
        self.episodes.clear();
    }

    fn step(&mut self, actions: Actions<'_>) -> Result<(), EnvError> {
        let n = self.slots.len();
        let got = match actions {
            Actions::Discrete(a) => a.len(),
            Actions::Continuous(a) => a.len() / self.action_size.max(1),
        };
        if got != n
            || matches!(actions, Actions::Continuous(a) if a.len() % self.action_size.max(1) != 0)
        {
            return Err(EnvError::ActionCount { expected: n, got });
        }
        let action_size = self.action_size;
        let action_of = |i: usize| match actions {
            Actions::Discrete(a) => Action::Discrete(a[i] as usize),
            Actions::Continuous(a) => {
                Action::Continuous(&a[i * action_size..(i + 1) * action_size])
            }
        };
        let os = self.obs_size;
        let run = |(
            i,
            (((((slot, obs), final_obs), has_final), reward), (terminated, truncated)),
        ): (usize, _)| {
            step_one(
                i,
                slot,
                action_of(i),
                Out {
                    obs,
                    final_obs,
                    has_final,
                    reward,
                    terminated,
                    truncated,
                },
            )
        };
        // Both paths visit the environments in index order, so errors and episodes are
        // reported the same way whichever runs.
        let pool = self.use_pool();
        // Timing costs ~50 ns a batch: only pay it where the choice is being made.
        let timed = self.parallel == Parallelism::Auto && n > 1 && rayon::current_num_threads() > 1;
        let started = timed.then(std::time::Instant::now);
        let results: Vec<Result<Option<EpisodeStats>, EnvError>> = if pool {
            self.slots
                .par_iter_mut()
                .zip(self.obs.par_chunks_mut(os))
                .zip(self.final_obs.par_chunks_mut(os))
                .zip(self.has_final.par_iter_mut())
                .zip(self.rewards.par_iter_mut())
                .zip(
                    self.terminated
                        .par_iter_mut()
                        .zip(self.truncated.par_iter_mut()),
                )
                .enumerate()
                .map(run)
                .collect()
        } else {
            self.slots
                .iter_mut()
                .zip(self.obs.chunks_mut(os))
                .zip(self.final_obs.chunks_mut(os))
                .zip(self.has_final.iter_mut())
                .zip(self.rewards.iter_mut())
                .zip(self.terminated.iter_mut().zip(self.truncated.iter_mut()))
                .enumerate()
                .map(run)
                .collect()
        };
        if let Some(started) = started {
            self.record(pool, started.elapsed().as_nanos() as f64);
        }
        let mut first_error = None;
        for r in results {
            match r {
                Ok(Some(ep)) => self.episodes.push(ep),
                Ok(None) => {}
                Err(e) => {
                    first_error.get_or_insert(e);
                }
            }
        }
        match first_error {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    fn observations(&self) -> &[f32] {
        &self.obs
    }

    fn rewards(&self) -> &[f32] {
        &self.rewards
    }

    fn terminated(&self) -> &[bool] {
        &self.terminated
    }

    fn truncated(&self) -> &[bool] {
        &self.truncated
    }

    fn final_observation(&self, i: usize) -> Option<&[f32]> {
        self.has_final[i].then(|| &self.final_obs[i * self.obs_size..(i + 1) * self.obs_size])
    }

    fn drain_episodes(&mut self) -> Vec<EpisodeStats> {
        std::mem::take(&mut self.episodes)
    }

    fn render(&self, i: usize) -> Option<Frame> {
        self.slots.get(i)?.env.render()
    }

    fn save_state(&self) -> serde_json::Value {
        let envs: Vec<serde_json::Value> = self.slots.iter().map(|s| s.env.save_state()).collect();
        let returns: Vec<f64> = self.slots.iter().map(|s| s.episode_return).collect();
        let lengths: Vec<usize> = self.slots.iter().map(|s| s.length).collect();
        let info: Vec<&[(String, f64)]> = self.slots.iter().map(|s| &s.info_sums[..]).collect();
        serde_json::json!({
            "envs": envs,
            "episode_returns": returns,
            "episode_lengths": lengths,
            "episode_info_sums": info,
            "obs": self.obs,
            "final_obs": self.final_obs,
            "has_final": self.has_final,
            "rewards": self.rewards,
            "terminated": self.terminated,
            "truncated": self.truncated,
            "episodes": self.episodes,
        })
    }

    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), EnvError> {
        #[derive(serde::Deserialize)]
        struct Saved {
            envs: Vec<serde_json::Value>,
            episode_returns: Vec<f64>,
            episode_lengths: Vec<usize>,
            /// Absent from states written before the terms were summed.
            #[serde(default)]
            episode_info_sums: Option<Vec<Vec<(String, f64)>>>,
            obs: Vec<f32>,
            final_obs: Vec<f32>,
            has_final: Vec<bool>,
            rewards: Vec<f32>,
            terminated: Vec<bool>,
            truncated: Vec<bool>,
            episodes: Vec<EpisodeStats>,
        }
        let id = self.slots[0].env.id().to_string();
        let bad = |reason: String| EnvError::BadState {
            id: id.clone(),
            reason,
        };
        let saved: Saved = serde_json::from_value(state.clone()).map_err(|e| bad(e.to_string()))?;
        let n = self.slots.len();
        if saved.envs.len() != n
            || saved.obs.len() != self.obs.len()
            || saved.final_obs.len() != self.final_obs.len()
            || [
                saved.episode_returns.len(),
                saved.episode_lengths.len(),
                saved.has_final.len(),
                saved.rewards.len(),
                saved.terminated.len(),
                saved.truncated.len(),
            ]
            .iter()
            .any(|&len| len != n)
        {
            return Err(bad(format!(
                "it holds {} environments with {} observation values, this vector env has {n} with {}",
                saved.envs.len(),
                saved.obs.len(),
                self.obs.len()
            )));
        }
        for (i, (slot, env_state)) in self.slots.iter_mut().zip(&saved.envs).enumerate() {
            slot.env.load_state(env_state).map_err(|e| e.in_env(i))?;
            slot.episode_return = saved.episode_returns[i];
            slot.length = saved.episode_lengths[i];
            slot.info_sums = match &saved.episode_info_sums {
                Some(sums) => sums.get(i).cloned().unwrap_or_default(),
                None => Vec::new(),
            };
        }
        self.obs = saved.obs;
        self.final_obs = saved.final_obs;
        self.has_final = saved.has_final;
        self.rewards = saved.rewards;
        self.terminated = saved.terminated;
        self.truncated = saved.truncated;
        self.episodes = saved.episodes;
        Ok(())
    }
}
