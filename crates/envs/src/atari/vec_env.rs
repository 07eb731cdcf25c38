//! Many Atari games stepped together on rayon's worker threads, each writing its `u8`
//! observation straight into one batch buffer (`num_envs × stack × 84 × 84`).
//!
//! Same-step autoreset as [`crate::SyncVecEnv`]. Episode statistics differ on purpose: an
//! [`EpisodeStats`] is reported when a whole *game* ends (game over or the cap), with the raw
//! return and the agent steps of all its lives — the score Atari results report — while the
//! agent's episodes (`terminated`) may end at each life loss and see clipped rewards.

use rayon::prelude::*;

use super::emulator::Emulator;
use super::env::{widen, AtariEnv, AtariStep};
use crate::env::Env;
use crate::error::EnvError;
use crate::space::Space;
use crate::vec_env::{Actions, AutoresetMode, EpisodeStats, VecEnv};

/// The vector env of Atari games.
pub struct AtariVecEnv<E: Emulator> {
    envs: Vec<AtariEnv<E>>,
    obs_len: usize,
    frames: Vec<u8>,
    final_frames: Vec<u8>,
    obs: Vec<f32>,
    final_obs: Vec<f32>,
    has_final: Vec<bool>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    episodes: Vec<EpisodeStats>,
}

impl<E: Emulator> AtariVecEnv<E> {
    /// A vector env over `envs` (at least one, all of the same game and options).
    pub fn new(envs: Vec<AtariEnv<E>>) -> Self {
        assert!(
            !envs.is_empty(),
            "a vector env needs at least one environment"
        );
        let n = envs.len();
        let obs_len = envs[0].observation_len();
        Self {
            envs,
            obs_len,
            frames: vec![0; n * obs_len],
            final_frames: vec![0; n * obs_len],
            obs: vec![0.0; n * obs_len],
            final_obs: vec![0.0; n * obs_len],
            has_final: vec![false; n],
            rewards: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            episodes: Vec::new(),
        }
    }

    /// Current observations as the emulator's `u8` values, `num_envs × stack × 84 × 84`.
    pub fn frames(&self) -> &[u8] {
        &self.frames
    }

    /// The games.
    pub fn envs(&self) -> &[AtariEnv<E>] {
        &self.envs
    }

    fn widen_all(&mut self) {
        let len = self.obs_len;
        self.obs
            .par_chunks_mut(len)
            .zip(self.frames.par_chunks(len))
            .for_each(|(o, f)| widen(f, o));
    }
}

struct Outcome {
    step: AtariStep,
    /// Raw return and length of the game that ended on this step.
    game: Option<(f64, usize)>,
}

impl<E: Emulator> VecEnv for AtariVecEnv<E> {
    fn num_envs(&self) -> usize {
        self.envs.len()
    }

    fn observation_space(&self) -> Space {
        self.envs[0].observation_space()
    }

    fn action_space(&self) -> Space {
        self.envs[0].action_space()
    }

    fn autoreset_mode(&self) -> AutoresetMode {
        AutoresetMode::SameStep
    }

    fn reset(&mut self, seed: u64) {
        let len = self.obs_len;
        self.envs
            .par_iter_mut()
            .zip(self.frames.par_chunks_mut(len))
            .with_max_len(1)
            .enumerate()
            .for_each(|(i, (env, f))| env.reset_frames(Some(seed.wrapping_add(i as u64)), f));
        self.has_final.fill(false);
        self.episodes.clear();
        self.widen_all();
    }

    fn step(&mut self, actions: Actions<'_>) -> Result<(), EnvError> {
        let n = self.envs.len();
        let actions = match actions {
            Actions::Discrete(a) if a.len() == n => a,
            Actions::Discrete(a) => {
                return Err(EnvError::ActionCount {
                    expected: n,
                    got: a.len(),
                })
            }
            Actions::Continuous(a) => {
                return Err(EnvError::InvalidAction {
                    action: format!("{:?}", &a[..a.len().min(4)]),
                    space: self.action_space().to_string(),
                    env_index: None,
                })
            }
        };
        let len = self.obs_len;
        // One task per game (games differ in cost: resets, no-op starts), each writing and
        // widening its own observation, so a thread that finishes early takes the next game.
        let results: Vec<Result<Outcome, EnvError>> = self
            .envs
            .par_iter_mut()
            .zip(self.frames.par_chunks_mut(len))
            .zip(self.final_frames.par_chunks_mut(len))
            .zip(self.obs.par_chunks_mut(len))
            .zip(self.final_obs.par_chunks_mut(len))
            .with_max_len(1)
            .enumerate()
            .map(|(i, ((((env, f), final_f), obs), final_obs))| {
                let step = env
                    .step_frames(actions[i] as usize, f)
                    .map_err(|e| e.in_env(i))?;
                let mut game = None;
                if step.terminated || step.truncated {
                    if step.game_ended {
                        game = Some((env.game_return(), env.game_steps()));
                    }
                    final_f.copy_from_slice(f);
                    widen(final_f, final_obs);
                    env.reset_frames(None, f);
                }
                widen(f, obs);
                Ok(Outcome { step, game })
            })
            .collect();
        let mut first_error = None;
        for (i, r) in results.into_iter().enumerate() {
            match r {
                Ok(o) => {
                    self.rewards[i] = o.step.reward as f32;
                    self.terminated[i] = o.step.terminated;
                    self.truncated[i] = o.step.truncated;
                    self.has_final[i] = o.step.terminated || o.step.truncated;
                    if let Some((episode_return, length)) = o.game {
                        self.episodes.push(EpisodeStats {
                            env_index: i,
                            episode_return,
                            length,
                            info_sums: Vec::new(),
                        });
                    }
                }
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

    fn observation_bytes(&self) -> Option<&[u8]> {
        Some(&self.frames)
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
        self.has_final[i].then(|| &self.final_obs[i * self.obs_len..(i + 1) * self.obs_len])
    }

    fn emulator_frames(&self) -> Option<u64> {
        Some(self.envs.iter().map(|e| e.emulator().frame_number()).sum())
    }

    fn drain_episodes(&mut self) -> Vec<EpisodeStats> {
        std::mem::take(&mut self.episodes)
    }

    fn render(&self, i: usize) -> Option<crate::env::Frame> {
        self.envs.get(i)?.render()
    }

    fn save_state(&self) -> serde_json::Value {
        let envs: Vec<serde_json::Value> = self.envs.iter().map(|e| e.state()).collect();
        serde_json::json!({
            "envs": envs,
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
            has_final: Vec<bool>,
            rewards: Vec<f32>,
            terminated: Vec<bool>,
            truncated: Vec<bool>,
            episodes: Vec<EpisodeStats>,
        }
        let id = self.envs[0].id().to_string();
        let bad = |reason: String| EnvError::BadState {
            id: id.clone(),
            reason,
        };
        let saved: Saved = serde_json::from_value(state.clone()).map_err(|e| bad(e.to_string()))?;
        let n = self.envs.len();
        if saved.envs.len() != n
            || [
                saved.has_final.len(),
                saved.rewards.len(),
                saved.terminated.len(),
                saved.truncated.len(),
            ]
            .iter()
            .any(|&l| l != n)
        {
            return Err(bad(format!(
                "it holds {} environments, this vector env has {n}",
                saved.envs.len()
            )));
        }
        for (i, (env, s)) in self.envs.iter_mut().zip(&saved.envs).enumerate() {
            env.restore(s).map_err(|e| e.in_env(i))?;
        }
        // The current observation of each game is its frame stack; a final observation is
        // not kept (it only matters inside the step that produced it).
        let len = self.obs_len;
        for (env, f) in self.envs.iter().zip(self.frames.chunks_mut(len)) {
            env.write_observation(f);
        }
        self.has_final = vec![false; n];
        self.rewards = saved.rewards;
        self.terminated = saved.terminated;
        self.truncated = saved.truncated;
        self.episodes = saved.episodes;
        self.widen_all();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::atari::env::tests::Scripted;
    use crate::atari::AtariOptions;

    fn vec_env(n: usize, o: AtariOptions) -> AtariVecEnv<Scripted> {
        AtariVecEnv::new(
            (0..n)
                .map(|_| {
                    AtariEnv::new("Test-v5", Scripted::new(vec![0, 2, 3], 3, 10), o.clone())
                        .unwrap()
                })
                .collect(),
        )
    }

    #[test]
    fn episode_stats_are_raw_whole_games_while_the_agent_sees_lives_and_clipped_rewards() {
        let o = AtariOptions {
            noop_max: 0,
            fire_reset: false,
            ..AtariOptions::default()
        };
        let mut v = vec_env(2, o);
        v.reset(0);
        let mut terminations = 0;
        let mut clipped_sum = 0.0;
        for _ in 0..8 {
            v.step(Actions::Discrete(&[0, 1])).unwrap();
            terminations += v.terminated().iter().filter(|&&t| t).count();
            clipped_sum += v.rewards()[0] as f64;
            for i in 0..2 {
                assert_eq!(v.final_observation(i).is_some(), v.terminated()[i]);
            }
        }
        // Game over at frame 30 = step 8; lives lost at steps 3 and 5 too: 3 ends each.
        assert_eq!(terminations, 6);
        assert_eq!(clipped_sum, 4.0, "four rewarding steps, clipped to 1");
        let eps = v.drain_episodes();
        assert_eq!(eps.len(), 2);
        assert_eq!(eps[0].episode_return, 70.0);
        assert_eq!(eps[0].length, 8);
        assert_eq!(v.frames().len(), 2 * 4 * 84 * 84);
        assert_eq!(v.observations()[0], v.frames()[0] as f32);
        assert!(v.step(Actions::Discrete(&[0])).is_err());
        assert!(v.step(Actions::Discrete(&[0, 3])).is_err());
    }

    #[test]
    fn saved_state_continues_identically() {
        let o = AtariOptions {
            repeat_action_probability: 0.1,
            ..AtariOptions::default()
        };
        let mut a = vec_env(3, o.clone());
        a.reset(5);
        for t in 0..6u32 {
            a.step(Actions::Discrete(&[t % 3, 1, 2])).unwrap();
        }
        let saved = a.save_state();
        let mut b = vec_env(3, o);
        b.load_state(&saved).unwrap();
        assert_eq!(a.observations(), b.observations());
        for t in 0..30u32 {
            let acts = [t % 3, (t + 1) % 3, 2];
            a.step(Actions::Discrete(&acts)).unwrap();
            b.step(Actions::Discrete(&acts)).unwrap();
            assert_eq!(a.observations(), b.observations());
            assert_eq!(a.rewards(), b.rewards());
            assert_eq!(a.drain_episodes(), b.drain_episodes());
        }
        let mut small = vec_env(2, AtariOptions::default());
        assert!(small.load_state(&saved).is_err());
    }
}
