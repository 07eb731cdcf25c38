//! Typed errors of the environments.

use thiserror::Error;

/// What can go wrong when making or stepping an environment.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum EnvError {
    /// No environment has this id.
    #[error("unknown environment '{id}'{}", suggestion(.close))]
    UnknownId { id: String, close: Vec<String> },
    /// An action outside the action space.
    #[error("action {action} is outside the action space {space}{}", at_env(.env_index))]
    InvalidAction {
        action: String,
        space: String,
        env_index: Option<usize>,
    },
    /// `step` before `reset`, or after the episode ended without a reset.
    #[error("step called on an environment that needs a reset{}", at_env(.env_index))]
    NeedsReset { env_index: Option<usize> },
    /// The actions given to a vector env do not match its size.
    #[error("expected {expected} actions (one per environment), got {got}")]
    ActionCount { expected: usize, got: usize },
    /// An Atari id in a build without the emulator.
    #[error(
        "'{id}' is an Atari game; this isorl was built without the `atari` cargo feature \
             (ALE is GPL-2.0): rebuild with `cargo build --release --features atari`"
    )]
    AtariDisabled { id: String },
    /// A MuJoCo id in a build without the engine.
    #[error(
        "'{id}' runs on MuJoCo; this isorl was built without the `mujoco` cargo feature: \
         run `scripts/mujoco-lib` and rebuild with `cargo build --release --features mujoco` \
         (README, \"MuJoCo\")"
    )]
    MujocoDisabled { id: String },
    /// The task's model XML is missing or does not load.
    #[error(
        "MuJoCo task '{id}': {reason}; {}",
        crate::mujoco::assets::HOW_TO_INSTALL
    )]
    MujocoAssets { id: String, reason: String },
    /// The physics engine failed.
    #[error("physics of '{id}': {reason}")]
    Physics { id: String, reason: String },
    /// No ROM file for an Atari game.
    #[error("no ROM file {file} for {game}; looked in: {}; {}", .searched.join(", "), crate::atari::roms::HOW_TO_GET_ROMS)]
    RomNotFound {
        game: String,
        file: String,
        searched: Vec<String>,
    },
    /// Options of an environment out of range.
    #[error("options of '{id}': {reason}")]
    BadOptions { id: String, reason: String },
    /// The emulator refused a game or a state.
    #[error("emulator of '{id}': {reason}")]
    Emulator { id: String, reason: String },
    /// A saved state (from a checkpoint) that does not fit the environment.
    #[error("saved state of '{id}' does not load: {reason}")]
    BadState { id: String, reason: String },
}

fn suggestion(close: &[String]) -> String {
    if close.is_empty() {
        "; `isorl envs list` shows every id".to_string()
    } else {
        format!("; did you mean {}?", close.join(", "))
    }
}

fn at_env(i: &Option<usize>) -> String {
    i.map(|i| format!(" (environment {i})")).unwrap_or_default()
}

impl EnvError {
    /// The same error, naming the environment of a vector env it happened in.
    pub fn in_env(self, index: usize) -> Self {
        match self {
            EnvError::InvalidAction { action, space, .. } => EnvError::InvalidAction {
                action,
                space,
                env_index: Some(index),
            },
            EnvError::NeedsReset { .. } => EnvError::NeedsReset {
                env_index: Some(index),
            },
            other => other,
        }
    }
}
