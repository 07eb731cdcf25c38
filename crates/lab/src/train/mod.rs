//! `isorl train` / `isorl eval`: run configs and presets, the agents (PQN, PPO), the training
//! loop that owns a run folder, metrics (CSV, JSONL, TensorBoard), checkpoints and resume.

pub mod agent;
pub mod checkpoint;
pub mod config;
pub mod evaluation;
pub mod metrics;
pub mod plots;
pub mod run_folder;
pub mod runner;
pub mod tensorboard;

pub use config::{resolve, ConfigSource, Overrides, RunConfig};
pub use evaluation::greedy_returns;
pub use runner::{load_agent, resume, train, Summary, Verbosity};
