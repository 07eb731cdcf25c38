//! What [`crate::atari::AtariEnv`] needs of an emulator: ALE's single-frame interface.

/// ALE's joystick action codes used by the preprocessing.
pub const NOOP: u8 = 0;
/// ALE's FIRE.
pub const FIRE: u8 = 1;

/// One console running one ROM, one frame per [`Emulator::act`]. The real one is ALE
/// (feature `atari`); tests use a scripted one.
pub trait Emulator: Send {
    /// The game's minimal action set, as ALE action codes.
    fn minimal_action_set(&self) -> Vec<u8>;
    /// Every action code the console accepts (the 18 joystick actions).
    fn legal_action_set(&self) -> Vec<u8> {
        (0..18).collect()
    }
    /// Emulates one frame with `action` and returns its reward.
    fn act(&mut self, action: u8) -> i32;
    /// The game has ended (all lives lost, or its own end).
    fn game_over(&self) -> bool;
    /// Lives left (0 for games without lives).
    fn lives(&self) -> i32;
    /// Restarts the game (ALE's `reset_game`: a power cycle plus the game's start-up frames).
    fn reset_game(&mut self);
    /// Frames emulated since the ROM was loaded, the console's own start-up frames of each
    /// `reset_game` included (0 where unknown).
    fn frame_number(&self) -> u64 {
        0
    }
    /// The current screen as 210 × 160 luminance values.
    fn grayscale_screen(&self, out: &mut [u8]);
    /// The current screen as 210 × 160 palette indices, where the emulator gives them
    /// (returns whether it wrote `out`). Each index must always show as the same gray value
    /// in [`Emulator::grayscale_screen`]: the env learns that conversion and then applies it
    /// only to the rows that changed.
    fn palette_screen(&self, _out: &mut [u8]) -> bool {
        false
    }
    /// The current screen as 210 × 160 RGB pixels (3 bytes each, ALE's `getScreenRGB`), for
    /// videos; returns whether it wrote `out` (an emulator without colours leaves it).
    fn rgb_screen(&self, _out: &mut [u8]) -> bool {
        false
    }
    /// The whole console state, for checkpoints.
    fn save_state(&self) -> Vec<u8>;
    /// Restores a state written by [`Emulator::save_state`].
    fn load_state(&mut self, bytes: &[u8]) -> Result<(), String>;
}
