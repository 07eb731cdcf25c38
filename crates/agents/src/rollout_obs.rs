//! A rollout's observations as the vector env made them: bytes where it makes bytes (Atari
//! frames: a quarter of the memory, 115 MB instead of 462 MB for `pqn-atari`'s 128 × 32
//! stacks, and of the copies), floats otherwise. PQN's and PPO's rollouts keep them (PPO's
//! only without observation normalisation). Rows are read back as `f32`; a byte widens to
//! its float exactly, so training computes the same numbers from either.

use isorl_envs::VecEnv;

use crate::agent::{gather_rows, sample_rows, ObsValue};

/// The observations of one rollout, `rows × row_len`, in step-major order.
#[derive(Debug, Clone)]
pub(crate) enum RolloutObs {
    /// Float observations.
    F32(Vec<f32>),
    /// Byte observations (`VecEnv::observation_bytes`).
    U8(Vec<u8>),
}

impl Default for RolloutObs {
    fn default() -> Self {
        RolloutObs::F32(Vec::new())
    }
}

impl RolloutObs {
    /// Empties the buffer for `values` values, of bytes with `bytes` and of floats otherwise,
    /// keeping its memory where the kind of values stays the same (fresh pages of a large
    /// buffer cost a fault each on first write).
    pub fn start(&mut self, values: usize, bytes: bool) {
        match self {
            RolloutObs::U8(v) if bytes => v.clear(),
            RolloutObs::F32(v) if !bytes => v.clear(),
            _ if bytes => *self = RolloutObs::U8(Vec::new()),
            _ => *self = RolloutObs::F32(Vec::new()),
        }
        match self {
            RolloutObs::U8(v) => v.reserve(values),
            RolloutObs::F32(v) => v.reserve(values),
        }
    }

    /// Empties the buffer for `values` values from `env`: bytes where it makes bytes.
    pub fn start_for(&mut self, values: usize, env: &dyn VecEnv) {
        self.start(values, env.observation_bytes().is_some());
    }

    /// Appends `env`'s current observations: its bytes to a byte buffer (the env must make
    /// bytes, as the one [`RolloutObs::start_for`] saw), its floats to a float buffer.
    pub fn push(&mut self, env: &dyn VecEnv) {
        match self {
            RolloutObs::U8(v) => v.extend_from_slice(
                env.observation_bytes()
                    .expect("the rollout's env made bytes at its start"),
            ),
            RolloutObs::F32(v) => v.extend_from_slice(env.observations()),
        }
    }

    /// Appends floats the env did not make as such (normalised observations) to a float
    /// buffer.
    pub fn push_floats(&mut self, values: &[f32]) {
        match self {
            RolloutObs::F32(v) => v.extend_from_slice(values),
            RolloutObs::U8(_) => unreachable!("floats pushed to a byte rollout"),
        }
    }

    /// Values held.
    pub fn len(&self) -> usize {
        match self {
            RolloutObs::U8(v) => v.len(),
            RolloutObs::F32(v) => v.len(),
        }
    }

    /// Rows `rows` (`row_len` values each) into `dst` as `f32`, in that order.
    pub fn gather(&self, dst: &mut [f32], row_len: usize, rows: &[usize]) {
        match self {
            RolloutObs::U8(v) => gather_rows(dst, v, row_len, rows),
            RolloutObs::F32(v) => gather_rows(dst, v, row_len, rows),
        }
    }

    /// The first `count` rows as a new `f32` buffer.
    pub fn first_rows(&self, row_len: usize, count: usize) -> Vec<f32> {
        let len = count * row_len;
        let mut out = vec![0.0; len];
        match self {
            RolloutObs::U8(v) => u8::widen(&v[..len], &mut out),
            RolloutObs::F32(v) => f32::widen(&v[..len], &mut out),
        }
        out
    }

    /// Rows `rows` as a new `f32` buffer.
    pub fn rows(&self, row_len: usize, rows: &[usize]) -> Vec<f32> {
        let mut out = vec![0.0; rows.len() * row_len];
        self.gather(&mut out, row_len, rows);
        out
    }

    /// `samples` distinct rows drawn from `rng` (see [`sample_rows`]).
    pub fn sample(
        &self,
        row_len: usize,
        samples: usize,
        rng: &mut impl rand::Rng,
    ) -> (Vec<f32>, usize) {
        match self {
            RolloutObs::U8(v) => sample_rows(v, row_len, samples, rng),
            RolloutObs::F32(v) => sample_rows(v, row_len, samples, rng),
        }
    }
}

/// A vector env of byte observations for tests.
#[cfg(test)]
pub(crate) mod test_env {
    use isorl_envs::{Actions, AutoresetMode, EnvError, EpisodeStats, Space, VecEnv};

    /// Two envs, each observing 3 bytes. A step adds `1 + 3 · action` to each of an env's
    /// bytes (wrapping), pays 1 when the action equals its first byte's parity, and ends the
    /// episode when its second byte is a multiple of 11. With `with_bytes` it offers its
    /// observations as bytes too.
    pub struct Bytes {
        frames: Vec<u8>,
        floats: Vec<f32>,
        rewards: Vec<f32>,
        terminated: Vec<bool>,
        with_bytes: bool,
    }

    impl Bytes {
        pub fn new(with_bytes: bool) -> Self {
            let mut env = Bytes {
                frames: vec![0, 1, 2, 250, 251, 252],
                floats: Vec::new(),
                rewards: vec![0.0; 2],
                terminated: vec![false; 2],
                with_bytes,
            };
            env.widen();
            env
        }
        fn widen(&mut self) {
            self.floats = self.frames.iter().map(|&b| b as f32).collect();
        }
    }

    impl VecEnv for Bytes {
        fn num_envs(&self) -> usize {
            2
        }
        fn observation_space(&self) -> Space {
            Space::uniform_box(&[3], 0.0, 255.0)
        }
        fn action_space(&self) -> Space {
            Space::Discrete(2)
        }
        fn autoreset_mode(&self) -> AutoresetMode {
            AutoresetMode::SameStep
        }
        fn reset(&mut self, _seed: u64) {}
        fn step(&mut self, actions: Actions<'_>) -> Result<(), EnvError> {
            let Actions::Discrete(actions) = actions else {
                panic!("discrete actions only");
            };
            for (i, &a) in actions.iter().enumerate() {
                let row = &mut self.frames[3 * i..3 * i + 3];
                row.iter_mut()
                    .for_each(|b| *b = b.wrapping_add(1 + 3 * a as u8));
                self.rewards[i] = f32::from(u32::from(row[0] % 2) == a);
                self.terminated[i] = row[1] % 11 == 0;
            }
            self.widen();
            Ok(())
        }
        fn observations(&self) -> &[f32] {
            &self.floats
        }
        fn observation_bytes(&self) -> Option<&[u8]> {
            self.with_bytes.then_some(&self.frames[..])
        }
        fn rewards(&self) -> &[f32] {
            &self.rewards
        }
        fn terminated(&self) -> &[bool] {
            &self.terminated
        }
        fn truncated(&self) -> &[bool] {
            &[false, false]
        }
        fn final_observation(&self, _i: usize) -> Option<&[f32]> {
            None
        }
        fn drain_episodes(&mut self) -> Vec<EpisodeStats> {
            Vec::new()
        }
        fn save_state(&self) -> serde_json::Value {
            serde_json::Value::Null
        }
        fn load_state(&mut self, _state: &serde_json::Value) -> Result<(), EnvError> {
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::test_env::Bytes;
    use super::*;
    use isorl_envs::Actions;
    use rand::SeedableRng;

    fn rollout(env: &mut Bytes, obs: &mut RolloutObs) {
        obs.start_for(3 * 6, env);
        for _ in 0..3 {
            obs.push(env);
            env.step(Actions::Discrete(&[0, 0])).unwrap();
        }
    }

    #[test]
    fn byte_rows_read_back_as_the_floats_the_env_gave() {
        let (mut bytes_env, mut floats_env) = (Bytes::new(true), Bytes::new(false));
        let (mut bytes, mut floats) = (RolloutObs::default(), RolloutObs::default());
        rollout(&mut bytes_env, &mut bytes);
        rollout(&mut floats_env, &mut floats);
        assert!(matches!(bytes, RolloutObs::U8(_)) && matches!(floats, RolloutObs::F32(_)));
        assert_eq!(bytes.len(), 18);
        let rows = [5, 0, 3, 1];
        let got = bytes.rows(3, &rows);
        assert_eq!(got, floats.rows(3, &rows));
        // Row 5 is step 2's second env (250 + 2, …), row 1 step 0's second env.
        assert_eq!(&got[..3], &[252.0, 253.0, 254.0]);
        assert_eq!(&got[9..], &[250.0, 251.0, 252.0]);
        let rng = || rand::rngs::SmallRng::seed_from_u64(3);
        assert_eq!(
            bytes.sample(3, 4, &mut rng()),
            floats.sample(3, 4, &mut rng())
        );
    }

    #[test]
    fn a_new_rollout_keeps_its_kind_and_memory_or_switches_kind_with_the_env() {
        let mut obs = RolloutObs::default();
        rollout(&mut Bytes::new(true), &mut obs);
        let RolloutObs::U8(v) = &obs else {
            panic!("bytes")
        };
        let (ptr, cap) = (v.as_ptr(), v.capacity());
        rollout(&mut Bytes::new(true), &mut obs);
        let RolloutObs::U8(v) = &obs else {
            panic!("bytes")
        };
        assert_eq!((v.as_ptr(), v.capacity()), (ptr, cap));
        rollout(&mut Bytes::new(false), &mut obs);
        assert!(matches!(obs, RolloutObs::F32(_)));
        assert_eq!(obs.len(), 18);
    }
}
