//! MinAtar (Young & Tian 2019): miniature Atari games on a 10 × 10 grid with C binary
//! channels, written from the game rules.
//!
//! Two settings, under the names each ecosystem uses:
//! - `MinAtar/<Game>`: the `minatar` package's defaults — all 6 actions
//!   (`noop, left, up, right, down, fire`), sticky actions with probability 0.1 (the previous
//!   executed action repeats, across episode boundaries too), difficulty ramping, no time
//!   limit.
//! - `<Game>-MinAtar`: gymnax 0.0.6's MinAtar (the version purejaxql pins, which PQN's
//!   reference code trains on) — the game's minimal action set, no sticky actions, truncation
//!   after 1000 steps (2500 for Freeway), difficulty ramping as in the original, and gymnax's
//!   rules where they differ from minatar's: in SpaceInvaders the first wave is 4 × 7 aliens
//!   (columns 2–8; later waves 4 × 6) and an alien bullet reaching the bottom row ends the game
//!   at the cannon's column *before* its move; in Asterix an object spawns in the first free
//!   lane of a random order of the lanes that skips its first entry, and when none of the seven
//!   it looks at is free it clears the last one's object instead (gymnax 0.0.6,
//!   `environments/minatar/space_invaders.py` lines 130 and 216–229, `asterix.py` lines
//!   156–205). Breakout and Freeway follow the same rules in both packages. gymnax 0.0.6 does
//!   not register Seaquest: `Seaquest-MinAtar` is minatar's Seaquest in gymnax's setting.
//!
//! Observations are `f32` 0/1 in height × width × channel order (`[y][x][c]`), as both
//! packages lay them out.

mod asterix;
mod breakout;
mod freeway;
mod seaquest;
mod space_invaders;

pub use asterix::Asterix;
pub use breakout::Breakout;
pub use freeway::Freeway;
pub use seaquest::Seaquest;
pub use space_invaders::SpaceInvaders;

use rand::rngs::Xoshiro256PlusPlus as SmallRng;
use rand::{RngExt, SeedableRng};
use serde::{de::DeserializeOwned, Deserialize, Serialize};

use crate::env::{check_discrete, Action, Env, Step};
use crate::error::EnvError;
use crate::space::Space;

/// Grid side.
pub const SIZE: usize = 10;

/// The full MinAtar action set, in its index order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Move {
    /// Do nothing.
    Noop = 0,
    /// Left.
    Left = 1,
    /// Up.
    Up = 2,
    /// Right.
    Right = 3,
    /// Down.
    Down = 4,
    /// Fire.
    Fire = 5,
}

impl Move {
    /// All six, by index.
    pub const ALL: [Move; 6] = [
        Move::Noop,
        Move::Left,
        Move::Up,
        Move::Right,
        Move::Down,
        Move::Fire,
    ];
}

impl Move {
    /// Its name.
    pub fn name(self) -> &'static str {
        ["noop", "left", "up", "right", "down", "fire"][self as usize]
    }
}

/// The rules of one game.
pub trait Game: Send + Clone + Serialize + DeserializeOwned {
    /// Game name as in the ids (`Breakout`).
    const NAME: &'static str;
    /// Number of observation channels.
    const CHANNELS: usize;
    /// Their names, in channel order.
    const CHANNEL_NAMES: &'static [&'static str];
    /// The game's minimal action set (gymnax's action space).
    const MINIMAL: &'static [Move];
    /// gymnax's episode cap.
    const GYMNAX_MAX_STEPS: usize = 1000;
    /// A fresh game (minatar's rules).
    fn new(rng: &mut SmallRng, ramping: bool) -> Self;
    /// One frame under `m` (minatar's rules): (reward, terminal).
    fn act(&mut self, m: Move, rng: &mut SmallRng) -> (f64, bool);
    /// A fresh game under `setting`'s rules; games whose rules gymnax did not change keep
    /// minatar's. Both settings ramp difficulty.
    fn new_in(rng: &mut SmallRng, _setting: Setting) -> Self {
        Self::new(rng, true)
    }
    /// One frame under `setting`'s rules.
    fn act_in(&mut self, m: Move, rng: &mut SmallRng, _setting: Setting) -> (f64, bool) {
        self.act(m, rng)
    }
    /// Writes the 10 × 10 × C observation (every value, 0 or 1).
    fn observe(&self, obs: &mut [f32]);
    /// Whether a loaded state is one the rules can continue from: positions on the grid,
    /// headings and counts in their ranges, timers bounded. A checkpoint is untrusted input;
    /// a state that fails here would index outside the grid or loop for hours.
    fn check(&self) -> Result<(), String>;
}

/// `value` within `lo..=hi`, or a message naming the field.
pub(crate) fn within(name: &str, value: i32, lo: i32, hi: i32) -> Result<(), String> {
    if (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(format!("{name} = {value} is outside {lo}..={hi}"))
    }
}

/// A counter or timer: any value a game can reach lies far inside ±10⁶.
pub(crate) fn counter(name: &str, value: i32) -> Result<(), String> {
    within(name, value, -1_000_000, 1_000_000)
}

/// Which ecosystem's setting.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Setting {
    /// The `minatar` package: 6 actions, sticky 0.1, ramping, no cap.
    Original,
    /// gymnax 0.0.6: minimal actions, no sticky actions, capped episodes, its rules.
    Gymnax,
}

/// Probability the previous action repeats in the original setting.
pub const STICKY_ACTION_PROB: f64 = 0.1;

/// A MinAtar game in one setting.
#[derive(Clone)]
pub struct MinAtar<G: Game> {
    game: Option<G>,
    setting: Setting,
    rng: SmallRng,
    last_move: Move,
    elapsed: usize,
    needs_reset: bool,
    id: String,
}

impl<G: Game> MinAtar<G> {
    /// The game in `setting`; the generator starts from seed 0 until `reset(Some(seed))`.
    pub fn new(setting: Setting) -> Self {
        let id = match setting {
            Setting::Original => format!("MinAtar/{}", G::NAME),
            Setting::Gymnax => format!("{}-MinAtar", G::NAME),
        };
        Self {
            game: None,
            setting,
            rng: SmallRng::seed_from_u64(0),
            last_move: Move::Noop,
            elapsed: 0,
            needs_reset: true,
            id,
        }
    }

    fn actions(&self) -> &'static [Move] {
        match self.setting {
            Setting::Original => &Move::ALL,
            Setting::Gymnax => G::MINIMAL,
        }
    }

    /// The game state (for rule tests and the terminal view).
    pub fn game(&self) -> Option<&G> {
        self.game.as_ref()
    }
}

impl<G: Game> Env for MinAtar<G> {
    fn id(&self) -> &str {
        &self.id
    }

    fn observation_space(&self) -> Space {
        Space::uniform_box(&[SIZE, SIZE, G::CHANNELS], 0.0, 1.0)
    }

    fn action_space(&self) -> Space {
        Space::Discrete(self.actions().len())
    }

    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) {
        if let Some(seed) = seed {
            self.rng = SmallRng::seed_from_u64(seed);
        }
        let game = G::new_in(&mut self.rng, self.setting);
        game.observe(obs);
        self.game = Some(game);
        self.elapsed = 0;
        self.needs_reset = false;
    }

    fn step(&mut self, action: Action<'_>, obs: &mut [f32]) -> Result<Step, EnvError> {
        let actions = self.actions();
        let mut m = actions[check_discrete(action, actions.len())?];
        let game = match (&mut self.game, self.needs_reset) {
            (Some(g), false) => g,
            _ => return Err(EnvError::NeedsReset { env_index: None }),
        };
        if self.setting == Setting::Original {
            if self.rng.random::<f64>() < STICKY_ACTION_PROB {
                m = self.last_move;
            }
            self.last_move = m;
        }
        let (reward, terminated) = game.act_in(m, &mut self.rng, self.setting);
        self.elapsed += 1;
        let truncated =
            !terminated && self.setting == Setting::Gymnax && self.elapsed >= G::GYMNAX_MAX_STEPS;
        self.needs_reset = terminated || truncated;
        game.observe(obs);
        Ok(Step {
            reward,
            terminated,
            truncated,
        })
    }

    fn save_state(&self) -> serde_json::Value {
        serde_json::json!({
            "game": self.game,
            "rng": self.rng,
            "last_move": self.last_move,
            "elapsed": self.elapsed,
            "needs_reset": self.needs_reset,
        })
    }

    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), EnvError> {
        #[derive(Deserialize)]
        #[serde(bound = "")]
        struct Saved<G: Game> {
            game: Option<G>,
            rng: SmallRng,
            last_move: Move,
            elapsed: usize,
            needs_reset: bool,
        }
        let saved: Saved<G> =
            serde_json::from_value(state.clone()).map_err(|e| EnvError::BadState {
                id: self.id.clone(),
                reason: e.to_string(),
            })?;
        if let Some(game) = &saved.game {
            game.check().map_err(|reason| EnvError::BadState {
                id: self.id.clone(),
                reason,
            })?;
        }
        self.game = saved.game;
        self.rng = saved.rng;
        self.last_move = saved.last_move;
        self.elapsed = saved.elapsed;
        self.needs_reset = saved.needs_reset;
        Ok(())
    }

    fn action_names(&self) -> Vec<&'static str> {
        self.actions().iter().map(|m| m.name()).collect()
    }

    fn channel_names(&self) -> Vec<&'static str> {
        G::CHANNEL_NAMES.to_vec()
    }
}

/// Index of cell (y, x), channel c in a `[y][x][c]` observation.
#[inline]
pub(crate) fn cell(y: usize, x: usize, c: usize, channels: usize) -> usize {
    (y * SIZE + x) * channels + c
}

#[cfg(test)]
mod tests {
    use crate::{make, Action, Space};
    use rand::rngs::Xoshiro256PlusPlus;
    use rand::{RngExt, SeedableRng};

    /// Every state reached by random play passes the load-time checks (they refuse only
    /// states the rules cannot reach), and a state with the ball off the grid is refused.
    #[test]
    fn every_reachable_state_loads_and_an_off_grid_one_is_refused() {
        for game in [
            "Asterix",
            "Breakout",
            "Freeway",
            "Seaquest",
            "SpaceInvaders",
        ] {
            for id in [format!("MinAtar/{game}"), format!("{game}-MinAtar")] {
                let mut env = make(&id).unwrap();
                let mut copy = make(&id).unwrap();
                let n = match env.action_space() {
                    Space::Discrete(n) => n,
                    other => panic!("{other:?}"),
                };
                let mut obs = vec![0.0f32; env.observation_space().flat_size()];
                let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
                env.reset(Some(1), &mut obs);
                for step in 0..3000 {
                    let s = env
                        .step(Action::Discrete(rng.random_range(0..n)), &mut obs)
                        .unwrap();
                    copy.load_state(&env.save_state())
                        .unwrap_or_else(|e| panic!("{id} step {step}: {e}"));
                    if s.terminated || s.truncated {
                        env.reset(Some(step as u64), &mut obs);
                    }
                }
            }
        }
        let mut env = make("Breakout-MinAtar").unwrap();
        let mut obs = vec![0.0f32; env.observation_space().flat_size()];
        env.reset(Some(1), &mut obs);
        let mut state = env.save_state();
        state["game"]["ball_y"] = serde_json::json!(1_000_000_000);
        let err = env.load_state(&state).unwrap_err().to_string();
        assert!(err.contains("ball_y"), "{err}");
    }
}
