//! Atari 2600 games through the Arcade Learning Environment, preprocessed as envpool does by
//! default and as the paper trained (docs/algorithms.md §5).
//!
//! - [`games`]: the 57 games, the `atari10` / `atari57` sets, human and random scores.
//! - [`preprocess`]: max-pool of the last two frames, area resize to 84 × 84, frame stack.
//! - [`AtariEnv`]: one game over any [`Emulator`]: frame skip, sticky actions, no-op starts,
//!   fire on reset, episodic life, reward clipping, the agent-step cap.
//! - [`AtariVecEnv`]: many games stepped on worker threads into one `u8` batch buffer.
//! - [`roms`]: where ROM files are found (never committed: ale-py's wheel ships them).
//! - `ale` (cargo feature `atari`): the real emulator. ALE is GPL-2.0, so the feature is off
//!   by default and a binary built with it is GPL-covered.
//!
//! Everything but the emulator itself builds and is tested in the default build, on a
//! scripted emulator.

#[cfg(feature = "atari")]
pub mod ale;
pub mod emulator;
pub mod env;
pub mod games;
pub mod preprocess;
pub mod roms;
pub mod vec_env;

pub use emulator::Emulator;
pub use env::{AtariEnv, AtariStep};
pub use games::{game_of_id, game_set, Game, ATARI10, ATARI57};
pub use vec_env::AtariVecEnv;

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

use crate::error::EnvError;
use crate::vec_env::VecEnv;

/// How an Atari game is preprocessed. Defaults are envpool's as the paper trained with them:
/// the two training-side switches (`episodic_life`, `reward_clip`) are on; evaluation turns
/// them off ([`AtariOptions::for_evaluation`]) and scores count raw rewards of whole games.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AtariOptions {
    /// Emulator frames per agent step (the action repeats; rewards sum).
    pub frame_skip: usize,
    /// Most no-op frames at the start of a game; the count is uniform in `1..=noop_max`
    /// (one of them replaced by FIRE when `fire_reset` applies). 0 turns them off.
    pub noop_max: usize,
    /// Per-frame probability of repeating the previous frame's action instead of the new one
    /// (sticky actions, Machado et al. 2018). The paper, as envpool's default: 0.
    pub repeat_action_probability: f64,
    /// A lost life ends the training episode (`terminated`) without resetting the game.
    pub episodic_life: bool,
    /// Rewards given to the agent are their sign; episode statistics stay raw.
    pub reward_clip: bool,
    /// Press FIRE after the no-ops, in games whose action 1 is FIRE (those that wait for it).
    pub fire_reset: bool,
    /// Agent steps after which a game is truncated (27 000 = 108 000 frames = 30 minutes).
    pub max_episode_steps: usize,
    /// Frames stacked into one observation.
    pub stack_num: usize,
    /// All 18 joystick actions instead of the game's minimal set.
    pub full_action_space: bool,
    /// A directory holding ROM files (`breakout.bin`, ...); see [`roms`] for the search
    /// order when unset.
    pub rom_dir: Option<PathBuf>,
}

impl Default for AtariOptions {
    fn default() -> Self {
        Self {
            frame_skip: 4,
            noop_max: 30,
            repeat_action_probability: 0.0,
            episodic_life: true,
            reward_clip: true,
            fire_reset: true,
            max_episode_steps: 27_000,
            stack_num: 4,
            full_action_space: false,
            rom_dir: None,
        }
    }
}

impl AtariOptions {
    /// The same options with the training-side switches off: a life loss does not end the
    /// episode, rewards are raw.
    pub fn for_evaluation(&self) -> Self {
        Self {
            episodic_life: false,
            reward_clip: false,
            ..self.clone()
        }
    }

    /// Checks the values; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        if self.frame_skip == 0 {
            return Err("atari.frame_skip must be at least 1".into());
        }
        if self.stack_num == 0 {
            return Err("atari.stack_num must be at least 1".into());
        }
        if self.max_episode_steps == 0 {
            return Err("atari.max_episode_steps must be at least 1".into());
        }
        if !(0.0..=1.0).contains(&self.repeat_action_probability) {
            return Err(format!(
                "atari.repeat_action_probability must be in [0, 1], got {}",
                self.repeat_action_probability
            ));
        }
        Ok(())
    }
}

/// Whether this build runs the real emulator (the `atari` cargo feature).
pub const ENABLED: bool = cfg!(feature = "atari");

/// The Atari game `id` (`Breakout-v5`) on the real emulator, its ROM found as [`roms`] says.
#[cfg(feature = "atari")]
pub fn make_env(id: &str, options: &AtariOptions) -> Result<AtariEnv<ale::Ale>, EnvError> {
    let game = game_of_id(id).ok_or_else(|| unknown_game(id))?;
    let rom = roms::find_rom(game, options.rom_dir.as_deref())?;
    AtariEnv::new(id, ale::Ale::load(game, &rom, 0)?, options.clone())
}

/// Without the `atari` feature every Atari id is an error that says how to enable it.
#[cfg(not(feature = "atari"))]
pub fn make_env(id: &str, _options: &AtariOptions) -> Result<AtariEnv<NoEmulator>, EnvError> {
    game_of_id(id).ok_or_else(|| unknown_game(id))?;
    Err(EnvError::AtariDisabled { id: id.to_string() })
}

/// `n` games of `id` in one [`AtariVecEnv`].
pub fn make_vec(id: &str, n: usize, options: &AtariOptions) -> Result<Box<dyn VecEnv>, EnvError> {
    assert!(n > 0, "a vector env needs at least one environment");
    let envs = (0..n)
        .map(|_| make_env(id, options))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Box::new(AtariVecEnv::new(envs)))
}

/// Stands in for the emulator type where the feature is off; never constructed.
#[cfg(not(feature = "atari"))]
pub enum NoEmulator {}

#[cfg(not(feature = "atari"))]
impl Emulator for NoEmulator {
    fn minimal_action_set(&self) -> Vec<u8> {
        match *self {}
    }
    fn act(&mut self, _: u8) -> i32 {
        match *self {}
    }
    fn game_over(&self) -> bool {
        match *self {}
    }
    fn lives(&self) -> i32 {
        match *self {}
    }
    fn reset_game(&mut self) {
        match *self {}
    }
    fn grayscale_screen(&self, _: &mut [u8]) {
        match *self {}
    }
    fn save_state(&self) -> Vec<u8> {
        match *self {}
    }
    fn load_state(&mut self, _: &[u8]) -> Result<(), String> {
        match *self {}
    }
}

fn unknown_game(id: &str) -> EnvError {
    let stem = id.strip_suffix("-v5").unwrap_or(id).to_ascii_lowercase();
    let close = ATARI57
        .iter()
        .filter(|g| {
            let n = g.name.to_ascii_lowercase();
            n.contains(&stem) || stem.contains(&n)
        })
        .map(Game::id)
        .take(3)
        .collect();
    EnvError::UnknownId {
        id: id.to_string(),
        close,
    }
}
