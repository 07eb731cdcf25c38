//! Environments with Gymnasium semantics, on plain slices: no tensor library, so they stay
//! fast and testable on their own.
//!
//! - [`Env`]: one environment. `reset(seed)` and `step(action)` write the observation into a
//!   caller's buffer and return reward, `terminated` and `truncated` — never merged.
//! - [`VecEnv`] / [`SyncVecEnv`]: many environments stepped together, observations in one
//!   contiguous batch buffer, explicit same-step autoreset keeping the final observation for
//!   bootstrapping, and the raw return and length of every finished episode.
//! - [`classic`]: CartPole-v1, Acrobot-v1, MountainCar-v0, Pendulum-v1 with Gymnasium's
//!   dynamics and limits.
//! - [`minatar`]: MinAtar games in both settings (`MinAtar/Breakout`, `Breakout-MinAtar`).
//! - [`atari`]: Atari 2600 games with envpool's preprocessing (`Breakout-v5`); the emulator
//!   (ALE, GPL) only with the `atari` cargo feature.
//! - [`mujoco`]: Gymnasium's v5 locomotion tasks (`Hopper-v5`, …); the engine (MuJoCo
//!   3.17.0) only with the `mujoco` cargo feature.
//! - [`registry`]: environments by id (`make("CartPole-v1")`), with close matches for typos.

pub mod atari;
pub mod classic;
pub mod env;
pub mod error;
pub mod minatar;
pub mod mujoco;
pub mod registry;
pub mod space;
pub mod vec_env;

pub use env::{Action, Env, Frame, Step};
pub use error::EnvError;
pub use registry::{make, make_vec, EnvSpec, REGISTRY};
pub use space::Space;
pub use vec_env::{Actions, AutoresetMode, EpisodeStats, Parallelism, SyncVecEnv, VecEnv};
