//! The real emulator: the Arcade Learning Environment (Stella core) through the
//! `atari-env-sys` bindings, which build ALE from source with cmake (GPL-2.0-or-later; this
//! module exists only with the `atari` feature).
//!
//! ALE's own frame skip and sticky actions are off (`frame_skip` 1, repeat probability 0):
//! [`crate::atari::AtariEnv`] does both itself, so its checkpoints hold every random state.
//! The emulator matches ale-py 0.12's screen for screen (the oracle test in
//! `tests/atari_oracle.rs`).

use std::ffi::CString;
use std::path::Path;
use std::sync::{Mutex, Once};

use atari_env_sys as sys;

use super::emulator::Emulator;
use super::games::Game;
use super::preprocess::{SCREEN_HEIGHT, SCREEN_WIDTH};
use crate::error::EnvError;

/// Games of the 57 that this ALE build has no settings for (its game list predates them).
pub const UNSUPPORTED: &[&str] = &["Surround"];

/// One ALE instance with one ROM loaded.
pub struct Ale {
    ptr: *mut sys::ALEInterface,
}

// An ALE instance is plain single-threaded C++ state: moving it between threads is safe as
// long as one thread uses it at a time, which `&mut self` ensures.
unsafe impl Send for Ale {}

/// Held while an instance is made or freed. Stella's loading writes process-wide state (the
/// cartridge's static description strings, the static generator that fills cartridge RAM), so
/// two loads on two threads at once — two vector envs built side by side, an evaluation env
/// built beside training — would race on it.
static LIFECYCLE: Mutex<()> = Mutex::new(());

fn lifecycle() -> std::sync::MutexGuard<'static, ()> {
    // The guarded data is `()`: a panic elsewhere while holding it leaves nothing to repair.
    LIFECYCLE
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl Drop for Ale {
    fn drop(&mut self) {
        let _guard = lifecycle();
        unsafe { sys::ALE_del(self.ptr) }
    }
}

fn quiet() {
    static ONCE: Once = Once::new();
    // ALE's logger: 0 info, 1 warning, 2 error. Its banner per instance would flood the
    // terminal with 128 environments.
    ONCE.call_once(|| unsafe { sys::setLoggerMode(2) });
}

impl Ale {
    /// Loads `rom` for `game`. `seed` seeds ALE's own generator (unused with sticky actions
    /// off, set for determinism anyway).
    pub fn load(game: &Game, rom: &Path, seed: i32) -> Result<Self, EnvError> {
        if UNSUPPORTED.contains(&game.name) {
            return Err(EnvError::Emulator {
                id: game.id(),
                reason: "the ALE built by the atari feature (atari-py's) has no settings for \
                         this game"
                    .into(),
            });
        }
        quiet();
        let path =
            CString::new(rom.to_string_lossy().as_bytes()).map_err(|_| EnvError::Emulator {
                id: game.id(),
                reason: format!("ROM path {} holds a NUL byte", rom.display()),
            })?;
        let key = |k: &str| CString::new(k).expect("static key");
        let guard = lifecycle();
        unsafe {
            let ptr = sys::ALE_new();
            sys::setFloat(ptr, key("repeat_action_probability").as_ptr(), 0.0);
            sys::setInt(ptr, key("frame_skip").as_ptr(), 1);
            sys::setInt(ptr, key("random_seed").as_ptr(), seed);
            sys::loadROM(ptr, path.as_ptr());
            drop(guard);
            let ale = Ale { ptr };
            if sys::getScreenWidth(ptr) as usize != SCREEN_WIDTH
                || sys::getScreenHeight(ptr) as usize != SCREEN_HEIGHT
            {
                return Err(EnvError::Emulator {
                    id: game.id(),
                    reason: format!("{} did not load as an Atari ROM", rom.display()),
                });
            }
            Ok(ale)
        }
    }
}

impl Emulator for Ale {
    fn minimal_action_set(&self) -> Vec<u8> {
        unsafe {
            let n = sys::getMinimalActionSize(self.ptr) as usize;
            let mut v = vec![0i32; n];
            sys::getMinimalActionSet(self.ptr, v.as_mut_ptr());
            v.into_iter().map(|a| a as u8).collect()
        }
    }

    fn legal_action_set(&self) -> Vec<u8> {
        unsafe {
            let n = sys::getLegalActionSize(self.ptr) as usize;
            let mut v = vec![0i32; n];
            sys::getLegalActionSet(self.ptr, v.as_mut_ptr());
            v.into_iter().map(|a| a as u8).collect()
        }
    }

    fn act(&mut self, action: u8) -> i32 {
        unsafe { sys::act(self.ptr, action as i32) }
    }

    fn game_over(&self) -> bool {
        unsafe { sys::game_over(self.ptr) }
    }

    fn lives(&self) -> i32 {
        unsafe { sys::lives(self.ptr) }
    }

    fn frame_number(&self) -> u64 {
        unsafe { sys::getFrameNumber(self.ptr) as u64 }
    }

    fn reset_game(&mut self) {
        unsafe { sys::reset_game(self.ptr) }
    }

    fn grayscale_screen(&self, out: &mut [u8]) {
        assert_eq!(out.len(), SCREEN_HEIGHT * SCREEN_WIDTH);
        unsafe { sys::getScreenGrayscale(self.ptr, out.as_mut_ptr()) }
    }

    fn palette_screen(&self, out: &mut [u8]) -> bool {
        assert_eq!(out.len(), SCREEN_HEIGHT * SCREEN_WIDTH);
        // ALE's screen is one byte per pixel (`pixel_t` is `unsigned char`), the pixel's
        // palette index; its grayscale screen is each index through ALE's palette.
        unsafe { sys::getScreen(self.ptr, out.as_mut_ptr()) };
        true
    }

    fn rgb_screen(&self, out: &mut [u8]) -> bool {
        assert_eq!(out.len(), SCREEN_HEIGHT * SCREEN_WIDTH * 3);
        // The screen's palette indices through ALE's NTSC palette, 3 bytes a pixel.
        unsafe { sys::getScreenRGB(self.ptr, out.as_mut_ptr()) };
        true
    }

    fn save_state(&self) -> Vec<u8> {
        unsafe {
            let state = sys::cloneState(self.ptr);
            let len = sys::encodeStateLen(state) as usize;
            let mut buf = vec![0u8; len];
            sys::encodeState(state, buf.as_mut_ptr() as *mut _, len as i32);
            sys::deleteState(state);
            buf
        }
    }

    fn load_state(&mut self, bytes: &[u8]) -> Result<(), String> {
        // ALE's decoder trusts its input; the checkpoint layer checks integrity first, and a
        // state from another game differs in length (its cartridge RAM) for most games.
        let current = self.save_state().len();
        if bytes.len() != current {
            return Err(format!(
                "emulator state of {} bytes, this game's are {current}",
                bytes.len()
            ));
        }
        unsafe {
            let state = sys::decodeState(bytes.as_ptr() as *const _, bytes.len() as i32);
            sys::restoreState(self.ptr, state);
            sys::deleteState(state);
        }
        Ok(())
    }
}
