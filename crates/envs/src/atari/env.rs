//! One Atari game with envpool's preprocessing, over any [`Emulator`].
//!
//! A step repeats the action for `frame_skip` emulator frames (each frame's action sticky
//! with `repeat_action_probability`), sums their rewards, takes the max of the last two
//! frames' grayscale screens, resizes it to 84 × 84 with area interpolation and pushes it on
//! the frame stack. If the game ends inside the skip, the remaining frames are not emulated;
//! as in envpool, the pushed frame is then the next-to-last frame's screen alone when the
//! game ended on it, and the previous step's pooled screen when it ended earlier (a terminal
//! observation is never bootstrapped from, so this only matters for matching envpool).
//!
//! A reset after a game over, a truncation, or with `episodic_life` off restarts the game
//! (`reset_game`), fills the stack with the first frame and zeroes the step counter. A reset
//! after a life loss with `episodic_life` on continues the same game and pushes one frame.
//! Either way it then emulates a uniform number of no-op frames in `1..=noop_max`, the last
//! one replaced by FIRE in games whose action 1 is FIRE (`fire_reset`). These are single
//! frames, as envpool's reset does.
//!
//! `terminated` is the game's end, or a life loss under `episodic_life`; `truncated` is
//! `max_episode_steps` agent steps into a game (counted across lives). The agent's reward is
//! sign-clipped under `reward_clip`; [`AtariStep::raw_reward`] and the whole-game counters are
//! not, so episode statistics are on raw rewards of full games.

use rand::rngs::Xoshiro256PlusPlus as SmallRng;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

use super::emulator::{Emulator, FIRE, NOOP};
use super::preprocess::{
    clip_reward, AreaResize, FrameStack, GrayTable, PaletteScreen, FRAME_SIZE, SCREEN_HEIGHT,
    SCREEN_WIDTH,
};
use super::AtariOptions;
use crate::env::{check_discrete, Action, Env, Frame, Step};
use crate::error::EnvError;
use crate::space::Space;

const SCREEN_LEN: usize = SCREEN_HEIGHT * SCREEN_WIDTH;
const FRAME_LEN: usize = FRAME_SIZE * FRAME_SIZE;

/// What an Atari step returns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AtariStep {
    /// The agent's reward (sign-clipped under `reward_clip`).
    pub reward: f64,
    /// The unclipped reward of the step.
    pub raw_reward: f64,
    /// The episode ended (game over, or a life lost under `episodic_life`).
    pub terminated: bool,
    /// The game hit the agent-step cap.
    pub truncated: bool,
    /// The whole game ended (game over or cap): its raw return and length are final.
    pub game_ended: bool,
}

/// One game with envpool's preprocessing.
pub struct AtariEnv<E: Emulator> {
    id: String,
    emulator: E,
    options: AtariOptions,
    /// Agent action index → ALE action code.
    actions: Vec<u8>,
    fire_reset: bool,
    rng: SmallRng,
    /// The action of the previous emulated frame (what a sticky frame repeats).
    last_action: u8,
    /// The last two frames' screens.
    screens: [PaletteScreen; 2],
    /// A palette screen just read from the emulator.
    fresh: Vec<u8>,
    /// ALE's palette-to-gray conversion, learned as the game shows its colours.
    gray: GrayTable,
    /// Whether screens are read as palette indices (while the emulator gives them and its
    /// gray values agree with the table).
    use_palette: bool,
    frame: Vec<u8>,
    resize: AreaResize,
    stack: FrameStack,
    lives: i32,
    /// Agent steps into the current game.
    game_steps: usize,
    /// Raw return of the current game so far.
    game_return: f64,
    needs_reset: bool,
    /// The last step ended the whole game (game over or cap).
    game_ended: bool,
}

impl<E: Emulator> AtariEnv<E> {
    /// A game over `emulator`, registered as `id`. Call [`AtariEnv::reset_frames`] (or
    /// [`Env::reset`]) before stepping.
    pub fn new(id: &str, emulator: E, options: AtariOptions) -> Result<Self, EnvError> {
        options.validate().map_err(|reason| EnvError::BadOptions {
            id: id.to_string(),
            reason,
        })?;
        let actions = if options.full_action_space {
            emulator.legal_action_set()
        } else {
            emulator.minimal_action_set()
        };
        // Gymnasium's FireResetEnv condition: FIRE is action 1 of at least three.
        let fire_reset = options.fire_reset && actions.len() >= 3 && actions[1] == FIRE;
        let stack = FrameStack::new(options.stack_num, FRAME_LEN);
        let screen = || PaletteScreen::new(SCREEN_HEIGHT, SCREEN_WIDTH);
        Ok(Self {
            id: id.to_string(),
            emulator,
            options,
            actions,
            fire_reset,
            rng: SmallRng::seed_from_u64(0),
            last_action: NOOP,
            screens: [screen(), screen()],
            fresh: vec![0; SCREEN_LEN],
            gray: GrayTable::default(),
            use_palette: true,
            frame: vec![0; FRAME_LEN],
            resize: AreaResize::atari(),
            stack,
            lives: 0,
            game_steps: 0,
            game_return: 0.0,
            needs_reset: true,
            game_ended: true,
        })
    }

    /// The ALE action codes behind the agent's action indices.
    pub fn action_codes(&self) -> &[u8] {
        &self.actions
    }

    /// The options it runs with.
    pub fn options(&self) -> &AtariOptions {
        &self.options
    }

    /// The emulator (for raw-screen access in tests and tools).
    pub fn emulator(&self) -> &E {
        &self.emulator
    }

    /// Values of one observation: `stack_num × 84 × 84`.
    pub fn observation_len(&self) -> usize {
        self.stack.len()
    }

    /// The current observation (the frame stack), `u8`, into `obs`.
    pub fn write_observation(&self, obs: &mut [u8]) {
        self.stack.write(obs);
    }

    /// Raw return of the game so far.
    pub fn game_return(&self) -> f64 {
        self.game_return
    }

    /// Agent steps into the game so far.
    pub fn game_steps(&self) -> usize {
        self.game_steps
    }

    /// One emulated frame with sticky actions.
    fn emulate(&mut self, action: u8) -> i32 {
        let p = self.options.repeat_action_probability;
        let a = if p > 0.0 && self.rng.random::<f64>() < p {
            self.last_action
        } else {
            action
        };
        self.last_action = a;
        self.emulator.act(a)
    }

    /// Starts an episode (see the module doc for what it restarts) and writes the first
    /// observation, `u8`, into `obs`.
    pub fn reset_frames(&mut self, seed: Option<u64>, obs: &mut [u8]) {
        self.start_episode(seed);
        self.stack.write(obs);
    }

    /// One agent step; the next observation, `u8`, goes into `obs`.
    pub fn step_frames(&mut self, action: usize, obs: &mut [u8]) -> Result<AtariStep, EnvError> {
        let step = self.advance(action)?;
        self.stack.write(obs);
        Ok(step)
    }

    /// [`AtariEnv::reset_frames`] without writing the observation.
    fn start_episode(&mut self, seed: Option<u64>) {
        if let Some(seed) = seed {
            self.rng = SmallRng::seed_from_u64(seed);
            self.game_ended = true;
        }
        let new_game = self.game_ended || !self.options.episodic_life;
        if new_game {
            self.emulator.reset_game();
            self.last_action = NOOP;
            self.game_steps = 0;
            self.game_return = 0.0;
        }
        if self.options.noop_max > 0 {
            let noops =
                self.rng.random_range(1..=self.options.noop_max) - usize::from(self.fire_reset);
            for _ in 0..noops {
                self.emulate(NOOP);
                if self.emulator.game_over() {
                    self.emulator.reset_game();
                }
            }
        }
        if self.fire_reset {
            self.emulate(FIRE);
        }
        self.lives = self.emulator.lives();
        self.capture(0);
        self.resize.apply(self.screens[0].gray(), &mut self.frame);
        if new_game {
            self.stack.fill(&self.frame);
        } else {
            self.stack.push(&self.frame);
        }
        self.needs_reset = false;
        self.game_ended = false;
    }

    /// [`AtariEnv::step_frames`] without writing the observation.
    fn advance(&mut self, action: usize) -> Result<AtariStep, EnvError> {
        if self.needs_reset {
            return Err(EnvError::NeedsReset { env_index: None });
        }
        let code = self.actions[check_discrete(Action::Discrete(action), self.actions.len())?];
        let skip = self.options.frame_skip;
        let mut raw = 0i64;
        let mut completed = true;
        for frame in 0..skip {
            raw += self.emulate(code) as i64;
            // The last two frames are pooled (one, when frame_skip is 1).
            if frame + 2 >= skip {
                self.capture(frame + 2 - skip);
            }
            if self.emulator.game_over() {
                completed = frame + 1 == skip;
                if frame + 2 == skip {
                    // Ended on the next-to-last frame: that screen alone.
                    self.resize.apply(self.screens[0].gray(), &mut self.frame);
                }
                // Ended earlier: the previous step's frame stays (envpool's behaviour;
                // a terminal observation is never bootstrapped from).
                break;
            }
        }
        if completed {
            if skip >= 2 {
                let [a, b] = &self.screens;
                self.resize.apply_max(a.gray(), b.gray(), &mut self.frame);
            } else {
                self.resize.apply(self.screens[0].gray(), &mut self.frame);
            }
        }
        self.stack.push(&self.frame);

        let raw_reward = raw as f64;
        self.game_steps += 1;
        self.game_return += raw_reward;
        let lives = self.emulator.lives();
        let life_lost = lives < self.lives;
        self.lives = lives;
        let game_over = self.emulator.game_over();
        let truncated = !game_over && self.game_steps >= self.options.max_episode_steps;
        let terminated = game_over || (self.options.episodic_life && life_lost);
        self.game_ended = game_over || truncated;
        self.needs_reset = terminated || truncated;
        let reward = if self.options.reward_clip {
            clip_reward(raw_reward)
        } else {
            raw_reward
        };
        Ok(AtariStep {
            reward,
            raw_reward,
            terminated,
            truncated,
            game_ended: self.game_ended,
        })
    }

    /// Reads the emulator's current screen into `screens[slot]`: as palette indices while it
    /// gives them (only changed rows are converted to gray), as ALE's grayscale otherwise.
    fn capture(&mut self, slot: usize) {
        let Self {
            emulator,
            screens,
            fresh,
            gray,
            use_palette,
            ..
        } = self;
        let screen = &mut screens[slot];
        if *use_palette && emulator.palette_screen(fresh) {
            // On an error the screen is ALE's grayscale already; the table is not trusted
            // from here on.
            *use_palette = screen
                .update(fresh, gray, |out| emulator.grayscale_screen(out))
                .is_ok();
        } else {
            *use_palette = false;
            screen.set_gray(|out| emulator.grayscale_screen(out));
        }
    }

    /// The whole state as JSON: emulator, frame stack, generator, counters.
    pub fn state(&self) -> serde_json::Value {
        serde_json::to_value(SavedAtari {
            emulator: hex(&self.emulator.save_state()),
            stack: hex(&self.stack.to_bytes()),
            rng: self.rng.clone(),
            last_action: self.last_action,
            lives: self.lives,
            game_steps: self.game_steps,
            game_return: self.game_return,
            needs_reset: self.needs_reset,
            game_ended: self.game_ended,
        })
        .expect("the Atari state serializes")
    }

    /// Restores a state written by [`AtariEnv::state`].
    pub fn restore(&mut self, state: &serde_json::Value) -> Result<(), EnvError> {
        let bad = |reason: String| EnvError::BadState {
            id: self.id.clone(),
            reason,
        };
        let saved: SavedAtari =
            serde_json::from_value(state.clone()).map_err(|e| bad(e.to_string()))?;
        let emulator = unhex(&saved.emulator).map_err(&bad)?;
        let stack = unhex(&saved.stack).map_err(&bad)?;
        self.stack.load_bytes(&stack).map_err(&bad)?;
        self.emulator.load_state(&emulator).map_err(&bad)?;
        self.rng = saved.rng;
        self.last_action = saved.last_action;
        self.lives = saved.lives;
        self.game_steps = saved.game_steps;
        self.game_return = saved.game_return;
        self.needs_reset = saved.needs_reset;
        self.game_ended = saved.game_ended;
        Ok(())
    }
}

#[derive(Serialize, Deserialize)]
struct SavedAtari {
    emulator: String,
    stack: String,
    rng: SmallRng,
    last_action: u8,
    lives: i32,
    game_steps: usize,
    game_return: f64,
    needs_reset: bool,
    game_ended: bool,
}

fn hex(bytes: &[u8]) -> String {
    const DIGITS: &[u8; 16] = b"0123456789abcdef";
    let mut s = String::with_capacity(bytes.len() * 2);
    for &b in bytes {
        s.push(DIGITS[(b >> 4) as usize] as char);
        s.push(DIGITS[(b & 15) as usize] as char);
    }
    s
}

fn unhex(s: &str) -> Result<Vec<u8>, String> {
    if !s.len().is_multiple_of(2) {
        return Err("odd-length hex string".into());
    }
    let digit = |c: u8| match c {
        b'0'..=b'9' => Ok(c - b'0'),
        b'a'..=b'f' => Ok(c - b'a' + 10),
        _ => Err(format!("'{}' is not a hex digit", c as char)),
    };
    s.as_bytes()
        .chunks_exact(2)
        .map(|p| Ok(digit(p[0])? << 4 | digit(p[1])?))
        .collect()
}

/// The [`Env`] view: observations as `f32` copies of the raw 0–255 values (the network
/// divides by 255, docs/algorithms.md §4). The vector env uses the `u8` methods directly.
impl<E: Emulator> Env for AtariEnv<E> {
    fn id(&self) -> &str {
        &self.id
    }

    fn observation_space(&self) -> Space {
        Space::uniform_box(
            &[self.options.stack_num, FRAME_SIZE, FRAME_SIZE],
            0.0,
            255.0,
        )
    }

    fn action_space(&self) -> Space {
        Space::Discrete(self.actions.len())
    }

    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) {
        self.start_episode(seed);
        self.stack.write_widened(obs);
    }

    fn step(&mut self, action: Action<'_>, obs: &mut [f32]) -> Result<Step, EnvError> {
        let s = self.advance(check_discrete(action, self.actions.len())?)?;
        self.stack.write_widened(obs);
        Ok(Step {
            reward: s.reward,
            terminated: s.terminated,
            truncated: s.truncated,
        })
    }

    fn save_state(&self) -> serde_json::Value {
        self.state()
    }

    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), EnvError> {
        self.restore(state)
    }

    fn action_names(&self) -> Vec<&'static str> {
        self.actions.iter().map(|&c| action_name(c)).collect()
    }

    /// The emulator's last frame in colour, 160 × 210 (the observation is its grey, pooled,
    /// downsized stack).
    fn render(&self) -> Option<Frame> {
        let mut rgb = vec![0u8; SCREEN_HEIGHT * SCREEN_WIDTH * 3];
        self.emulator.rgb_screen(&mut rgb).then_some(Frame {
            width: SCREEN_WIDTH,
            height: SCREEN_HEIGHT,
            rgb,
        })
    }
}

/// `u8` frames to the `f32` values the networks read.
pub fn widen(frames: &[u8], out: &mut [f32]) {
    for (o, &v) in out.iter_mut().zip(frames) {
        *o = v as f32;
    }
}

/// ALE's name of an action code.
pub fn action_name(code: u8) -> &'static str {
    const NAMES: [&str; 18] = [
        "NOOP",
        "FIRE",
        "UP",
        "RIGHT",
        "LEFT",
        "DOWN",
        "UPRIGHT",
        "UPLEFT",
        "DOWNRIGHT",
        "DOWNLEFT",
        "UPFIRE",
        "RIGHTFIRE",
        "LEFTFIRE",
        "DOWNFIRE",
        "UPRIGHTFIRE",
        "UPLEFTFIRE",
        "DOWNRIGHTFIRE",
        "DOWNLEFTFIRE",
    ];
    NAMES.get(code as usize).copied().unwrap_or("?")
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A scripted console: the screen encodes the frame counter and the last action, a reward
    /// of `frame` arrives every 7th frame, a life is lost every `life_every` frames, the game
    /// ends when lives run out. Every action is logged.
    #[derive(Clone)]
    pub struct Scripted {
        pub frame: u32,
        pub lives: i32,
        pub start_lives: i32,
        pub life_every: u32,
        pub last: u8,
        pub log: Vec<u8>,
        pub resets: usize,
        pub minimal: Vec<u8>,
        /// Whether it gives palette screens (as ALE does).
        pub palette: bool,
    }

    impl Scripted {
        pub fn new(minimal: Vec<u8>, lives: i32, life_every: u32) -> Self {
            Self {
                frame: 0,
                lives,
                start_lives: lives,
                life_every,
                last: 0,
                log: vec![],
                resets: 0,
                minimal,
                palette: true,
            }
        }

        /// The screen as palette indices: a flat screen whose index tells the frame (mod
        /// 200); odd frames light the top-left 10 × 10 block (a "flickering sprite") in
        /// index 251.
        fn indices(&self, out: &mut [u8]) {
            out.fill((self.frame % 200) as u8);
            if self.frame % 2 == 1 {
                for r in 0..10 {
                    out[r * SCREEN_WIDTH..r * SCREEN_WIDTH + 10].fill(251);
                }
            }
        }

        /// The scripted palette: index `i` is gray `i`, but the sprite's 251 is 250.
        fn gray_of(i: u8) -> u8 {
            if i == 251 {
                250
            } else {
                i
            }
        }
    }

    impl Emulator for Scripted {
        fn minimal_action_set(&self) -> Vec<u8> {
            self.minimal.clone()
        }
        fn act(&mut self, action: u8) -> i32 {
            self.frame += 1;
            self.last = action;
            self.log.push(action);
            if self.life_every > 0 && self.frame.is_multiple_of(self.life_every) {
                self.lives -= 1;
            }
            if self.frame.is_multiple_of(7) {
                self.frame as i32
            } else {
                0
            }
        }
        fn game_over(&self) -> bool {
            self.lives <= 0
        }
        fn lives(&self) -> i32 {
            self.lives
        }
        fn reset_game(&mut self) {
            self.frame = 0;
            self.lives = self.start_lives;
            self.resets += 1;
        }
        fn grayscale_screen(&self, out: &mut [u8]) {
            self.indices(out);
            for v in out.iter_mut() {
                *v = Self::gray_of(*v);
            }
        }
        fn palette_screen(&self, out: &mut [u8]) -> bool {
            if self.palette {
                self.indices(out);
            }
            self.palette
        }
        fn save_state(&self) -> Vec<u8> {
            let mut v = self.frame.to_le_bytes().to_vec();
            v.extend(self.lives.to_le_bytes());
            v.push(self.last);
            v
        }
        fn load_state(&mut self, b: &[u8]) -> Result<(), String> {
            if b.len() != 9 {
                return Err("bad scripted state".into());
            }
            self.frame = u32::from_le_bytes(b[0..4].try_into().unwrap());
            self.lives = i32::from_le_bytes(b[4..8].try_into().unwrap());
            self.last = b[8];
            Ok(())
        }
    }

    fn options() -> AtariOptions {
        AtariOptions::default()
    }

    fn env(minimal: Vec<u8>, lives: i32, life_every: u32, o: AtariOptions) -> AtariEnv<Scripted> {
        AtariEnv::new("Test-v5", Scripted::new(minimal, lives, life_every), o).unwrap()
    }

    #[test]
    fn noop_starts_are_uniform_in_1_to_30_with_fire_taking_the_last() {
        let mut counts = std::collections::BTreeSet::new();
        for seed in 0..200 {
            let mut e = env(vec![0, 1, 3, 4], 5, 0, options());
            let mut obs = vec![0u8; e.observation_len()];
            e.reset_frames(Some(seed), &mut obs);
            let log = &e.emulator.log;
            assert_eq!(*log.last().unwrap(), FIRE, "fire ends the reset");
            assert!(log[..log.len() - 1].iter().all(|&a| a == NOOP));
            counts.insert(log.len());
        }
        assert_eq!(*counts.first().unwrap(), 1);
        assert_eq!(*counts.last().unwrap(), 30);
        assert!(counts.len() > 20, "{counts:?}");
        // No FIRE where action 1 is not FIRE; noop_max 0 turns the no-ops off.
        let mut e = env(
            vec![0, 3, 4],
            5,
            0,
            AtariOptions {
                noop_max: 0,
                ..options()
            },
        );
        let mut obs = vec![0u8; e.observation_len()];
        e.reset_frames(Some(3), &mut obs);
        assert!(e.emulator.log.is_empty());
        assert_eq!(e.emulator.resets, 1);
    }

    #[test]
    fn a_step_repeats_the_action_sums_rewards_and_pools_the_last_two_frames() {
        let o = AtariOptions {
            noop_max: 0,
            fire_reset: false,
            reward_clip: false,
            ..options()
        };
        let mut e = env(vec![0, 2, 3], 5, 0, o);
        let mut obs = vec![0u8; e.observation_len()];
        e.reset_frames(Some(0), &mut obs);
        // Frames 1..=4: reward 0; frames 5..=8: reward 7 at frame 7.
        let s = e.step_frames(1, &mut obs).unwrap();
        assert_eq!(s.raw_reward, 0.0);
        let s = e.step_frames(2, &mut obs).unwrap();
        assert_eq!(s.raw_reward, 7.0);
        assert_eq!(e.emulator.log, vec![2, 2, 2, 2, 3, 3, 3, 3]);
        // Pooled frames 7 (odd: sprite lit) and 8: the resized newest frame is 8 in the flat
        // part, the sprite's 250 pooled over it at the top-left.
        let newest = &obs[3 * FRAME_LEN..];
        assert_eq!(newest[FRAME_LEN - 1], 8);
        assert_eq!(newest[0], 250);
        // The oldest two frames are still the reset frame (frame 0, no sprite).
        assert!(obs[..FRAME_LEN].iter().all(|&v| v == 0));
        assert!(
            e.step_frames(3, &mut obs).is_err(),
            "action outside the space"
        );
    }

    #[test]
    fn reward_clipping_keeps_raw_rewards_aside() {
        let o = AtariOptions {
            noop_max: 0,
            fire_reset: false,
            ..options()
        };
        let mut e = env(vec![0, 2, 3], 5, 0, o);
        let mut obs = vec![0u8; e.observation_len()];
        e.reset_frames(Some(0), &mut obs);
        e.step_frames(0, &mut obs).unwrap();
        let s = e.step_frames(0, &mut obs).unwrap();
        assert_eq!((s.reward, s.raw_reward), (1.0, 7.0));
        assert_eq!(e.game_return(), 7.0);
    }

    #[test]
    fn a_life_loss_terminates_the_episode_but_not_the_game() {
        // A life every 10 frames, 3 lives: lives lost at frames 10, 20, game over at 30.
        let o = AtariOptions {
            noop_max: 0,
            fire_reset: false,
            ..options()
        };
        let mut e = env(vec![0, 2, 3], 3, 10, o.clone());
        let mut obs = vec![0u8; e.observation_len()];
        e.reset_frames(Some(0), &mut obs);
        e.step_frames(0, &mut obs).unwrap(); // frames 1-4
        e.step_frames(0, &mut obs).unwrap(); // 5-8
        let s = e.step_frames(0, &mut obs).unwrap(); // 9-12: life lost at 10
        assert!(s.terminated && !s.game_ended && !s.truncated);
        assert!(e.step_frames(0, &mut obs).is_err(), "needs a reset");
        e.reset_frames(None, &mut obs);
        assert_eq!(e.emulator.resets, 1, "the game goes on after a life loss");
        assert_eq!(e.game_steps(), 3);
        let mut ended = None;
        for _ in 0..10 {
            let s = e.step_frames(0, &mut obs).unwrap();
            if s.terminated {
                ended = Some(s);
                if s.game_ended {
                    break;
                }
                e.reset_frames(None, &mut obs);
            }
        }
        let s = ended.unwrap();
        assert!(s.game_ended, "all lives lost");
        // Frames 1..=30 with rewards at 7, 14, 21, 28.
        assert_eq!(e.game_return(), 70.0);
        e.reset_frames(None, &mut obs);
        assert_eq!(e.emulator.resets, 2, "a game over restarts the game");
        // Without episodic life a life loss does not end the episode.
        let mut e = env(
            vec![0, 2, 3],
            3,
            10,
            AtariOptions {
                episodic_life: false,
                ..o
            },
        );
        e.reset_frames(Some(0), &mut obs);
        for _ in 0..7 {
            assert!(!e.step_frames(0, &mut obs).unwrap().terminated);
        }
        assert!(
            e.step_frames(0, &mut obs).unwrap().terminated,
            "game over at frame 30"
        );
    }

    #[test]
    fn a_game_ending_inside_the_frame_skip_stops_emulating() {
        // Game over at frame 6 (one life lost every 6 frames, one life).
        let o = AtariOptions {
            noop_max: 0,
            fire_reset: false,
            ..options()
        };
        let mut e = env(vec![0, 2, 3], 1, 6, o);
        let mut obs = vec![0u8; e.observation_len()];
        e.reset_frames(Some(0), &mut obs);
        e.step_frames(0, &mut obs).unwrap();
        let s = e.step_frames(0, &mut obs).unwrap();
        assert!(s.terminated && s.game_ended);
        assert_eq!(e.emulator.log.len(), 6, "frames 7 and 8 are not emulated");
        // Ended on the second frame of four: the previous step's pooled frame (max of
        // frames 3 and 4) is pushed again, as envpool does.
        assert_eq!(obs[FRAME_LEN * 4 - 1], 4);
        assert_eq!(obs[FRAME_LEN * 3..], obs[FRAME_LEN * 2..FRAME_LEN * 3]);
        // Ending on the next-to-last frame pushes that frame's screen alone.
        let o = AtariOptions {
            noop_max: 0,
            fire_reset: false,
            ..options()
        };
        let mut e = env(vec![0, 2, 3], 1, 7, o);
        e.reset_frames(Some(0), &mut obs);
        e.step_frames(0, &mut obs).unwrap();
        assert!(e.step_frames(0, &mut obs).unwrap().game_ended);
        assert_eq!(obs[FRAME_LEN * 4 - 1], 7);
    }

    #[test]
    fn the_palette_path_gives_the_gray_paths_observations() {
        // Games ending on every frame of the skip (a life every 9 frames, 2 lives), a new
        // palette index on most frames (so the table learns mid-run), frame skips 1 to 4.
        for frame_skip in 1..=4 {
            let o = AtariOptions {
                frame_skip,
                repeat_action_probability: 0.25,
                ..options()
            };
            let mut by_palette = env(vec![0, 1, 3, 4], 2, 9, o.clone());
            let mut gray_only = env(vec![0, 1, 3, 4], 2, 9, o);
            gray_only.emulator.palette = false;
            let mut obs_p = vec![0u8; by_palette.observation_len()];
            let mut obs_g = obs_p.clone();
            by_palette.reset_frames(Some(4), &mut obs_p);
            gray_only.reset_frames(Some(4), &mut obs_g);
            for t in 0..400 {
                let sp = by_palette.step_frames(t % 4, &mut obs_p).unwrap();
                let sg = gray_only.step_frames(t % 4, &mut obs_g).unwrap();
                assert_eq!(sp, sg);
                assert_eq!(obs_p, obs_g, "frame skip {frame_skip}, step {t}");
                if sp.terminated || sp.truncated {
                    by_palette.reset_frames(None, &mut obs_p);
                    gray_only.reset_frames(None, &mut obs_g);
                    assert_eq!(obs_p, obs_g);
                }
            }
            assert!(!gray_only.use_palette && gray_only.gray.learned() == 0);
            let learned = by_palette.gray.learned();
            assert!(by_palette.use_palette && learned > 10, "{learned}");
        }
    }

    #[test]
    fn the_cap_truncates_the_game() {
        let o = AtariOptions {
            noop_max: 0,
            fire_reset: false,
            max_episode_steps: 5,
            ..options()
        };
        let mut e = env(vec![0, 2, 3], 5, 0, o);
        let mut obs = vec![0u8; e.observation_len()];
        e.reset_frames(Some(0), &mut obs);
        for _ in 0..4 {
            assert!(!e.step_frames(0, &mut obs).unwrap().truncated);
        }
        let s = e.step_frames(0, &mut obs).unwrap();
        assert!(s.truncated && !s.terminated && s.game_ended);
        e.reset_frames(None, &mut obs);
        assert_eq!(e.emulator.resets, 2);
        assert_eq!(e.game_steps(), 0);
    }

    #[test]
    fn sticky_actions_repeat_the_previous_frame_action() {
        let o = AtariOptions {
            noop_max: 0,
            fire_reset: false,
            repeat_action_probability: 0.5,
            ..options()
        };
        let mut e = env(vec![0, 2, 3], 5, 0, o);
        let mut obs = vec![0u8; e.observation_len()];
        e.reset_frames(Some(1), &mut obs);
        for a in [1, 2].iter().cycle().take(200) {
            e.step_frames(*a, &mut obs).unwrap();
        }
        let log = &e.emulator.log;
        // The first frame of each step: the new action about half the time.
        let switched = (1..200)
            .filter(|&s| log[4 * s] == if s % 2 == 0 { 2 } else { 3 })
            .count();
        assert!((70..130).contains(&switched), "{switched}");
    }

    #[test]
    fn state_round_trips_mid_game() {
        let o = AtariOptions {
            repeat_action_probability: 0.25,
            ..options()
        };
        let mut a = env(vec![0, 1, 3, 4], 3, 50, o.clone());
        let mut obs_a = vec![0u8; a.observation_len()];
        a.reset_frames(Some(9), &mut obs_a);
        for t in 0..11 {
            if a.step_frames(t % 4, &mut obs_a).unwrap().terminated {
                a.reset_frames(None, &mut obs_a);
            }
        }
        let saved = a.state();
        let mut b = env(vec![0, 1, 3, 4], 3, 50, o);
        let mut obs_b = vec![0u8; b.observation_len()];
        b.restore(&saved).unwrap();
        for t in 0..40 {
            let (sa, sb) = (
                a.step_frames(t % 4, &mut obs_a),
                b.step_frames(t % 4, &mut obs_b),
            );
            assert_eq!(sa, sb);
            assert_eq!(obs_a, obs_b);
            if sa.unwrap().terminated {
                a.reset_frames(None, &mut obs_a);
                b.reset_frames(None, &mut obs_b);
            }
        }
        assert!(b.restore(&serde_json::json!({"emulator": "zz"})).is_err());
        assert!(unhex("0g").is_err());
        assert_eq!(unhex(&hex(&[0, 17, 255])).unwrap(), vec![0, 17, 255]);
    }
}
