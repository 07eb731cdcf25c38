//! The single-environment trait.

use crate::error::EnvError;
use crate::space::Space;

/// One action: an index for discrete spaces, a vector for boxes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action<'a> {
    /// Index into a discrete space.
    Discrete(usize),
    /// A point of a box space (clipped to the box by environments that clip, e.g. Pendulum).
    Continuous(&'a [f32]),
}

/// What a step returns besides the observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// Raw reward.
    pub reward: f64,
    /// The episode ended inside the MDP (no bootstrapping past it).
    pub terminated: bool,
    /// The episode was cut by a time limit (bootstrap from the final observation).
    pub truncated: bool,
}

/// A picture of an environment's state for a person to look at: `height × width` pixels,
/// row-major, 3 bytes (red, green, blue) each.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    /// Pixels a row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `height × width × 3` bytes.
    pub rgb: Vec<u8>,
}

/// An environment with Gymnasium semantics. Observations are written into caller buffers of
/// `observation_space().flat_size()` values, so stepping allocates nothing.
pub trait Env: Send {
    /// The id it was made under (e.g. `CartPole-v1`).
    fn id(&self) -> &str;
    /// Observation space.
    fn observation_space(&self) -> Space;
    /// Action space.
    fn action_space(&self) -> Space;
    /// Starts an episode. `Some(seed)` re-seeds the environment's generator; `None` goes on
    /// with it (as Gymnasium's `reset(seed=None)`).
    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]);
    /// Advances one step. An action outside the space is an error, never a panic.
    fn step(&mut self, action: Action<'_>, obs: &mut [f32]) -> Result<Step, EnvError>;
    /// The whole state (physics or game, generator, step counter) as JSON, so a checkpoint
    /// can continue the episode exactly where it was.
    fn save_state(&self) -> serde_json::Value;
    /// Restores a state written by [`Env::save_state`] of the same environment id.
    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), EnvError>;
    /// Names of the discrete actions, by index (empty where they have none).
    fn action_names(&self) -> Vec<&'static str> {
        Vec::new()
    }
    /// Named terms of the last step, as Gymnasium's `info` dict has them (MuJoCo: the reward's
    /// parts, `x_velocity`, `x_position`); empty where an environment has none.
    fn step_info(&self) -> Vec<(&'static str, f64)> {
        Vec::new()
    }
    /// The current state as a picture (Gymnasium's `render_mode="rgb_array"`), where the
    /// environment draws itself: Atari's emulator screen, MuJoCo's side view. `None` where a
    /// picture is drawn from the observation instead (MinAtar, classic control).
    fn render(&self) -> Option<Frame> {
        None
    }
    /// Names of the observation channels of grid observations (empty otherwise).
    fn channel_names(&self) -> Vec<&'static str> {
        Vec::new()
    }
}

/// Checks a discrete action against `n` actions.
pub fn check_discrete(action: Action<'_>, n: usize) -> Result<usize, EnvError> {
    match action {
        Action::Discrete(a) if a < n => Ok(a),
        Action::Discrete(a) => Err(EnvError::InvalidAction {
            action: a.to_string(),
            space: format!("Discrete({n})"),
            env_index: None,
        }),
        Action::Continuous(v) => Err(EnvError::InvalidAction {
            action: format!("{v:?}"),
            space: format!("Discrete({n})"),
            env_index: None,
        }),
    }
}
