//! SpaceInvaders: a cannon on the bottom row against a descending block of aliens.
//!
//! Rules (Young & Tian 2019): the cannon starts at column 5 and moves left or right, or
//! fires (at most once every 5 frames) a bullet that rises one row per frame. Aliens start as
//! a 4 × 6 block (rows 0–3, columns 2–7) moving left; every `min(aliens, interval)` frames
//! (interval 12 at first) the block shifts one column, or, at an edge, drops one row and turns
//! around. Every 10 frames the alien nearest the cannon's column (the lowest in that column)
//! fires a bullet that falls one row per frame. A bullet on an alien kills both (+1). An alien
//! bullet or an alien on the cannon, or the block dropping from the bottom row, ends the
//! game. A cleared wave respawns; with ramping each new wave moves one frame faster (down to
//! 6). Channels: cannon, alien, alien moving left, alien moving right, friendly bullet, enemy
//! bullet.
//!
//! gymnax 0.0.6's rules (the `-MinAtar` id) differ in two places: its first wave is 4 × 7
//! (columns 2–8; `reset_env`, space_invaders.py line 130) and an alien bullet on the bottom
//! row hits the cannon's column before the cannon's move (`step_agent` reads `state.pos`,
//! lines 216–229).

use rand::rngs::Xoshiro256PlusPlus as SmallRng;

use super::{cell, Game, Move, Setting, SIZE};

const CANNON: usize = 0;
const ALIEN: usize = 1;
const ALIEN_LEFT: usize = 2;
const ALIEN_RIGHT: usize = 3;
const FRIENDLY_BULLET: usize = 4;
const ENEMY_BULLET: usize = 5;
const SHOT_COOL_DOWN: i32 = 5;
const ENEMY_MOVE_INTERVAL: i32 = 12;
const ENEMY_SHOT_INTERVAL: i32 = 10;

/// A 10 × 10 grid of flags as one bit mask per row (bit `c` is column `c`): the block moves,
/// bullets travel and kills resolve with a handful of bit operations per row.
pub type Grid = [u16; SIZE];

const FULL_ROW: u16 = (1 << SIZE) - 1;

/// Whether cell (r, c) is set.
#[inline]
pub fn get(g: &Grid, r: usize, c: usize) -> bool {
    g[r] >> c & 1 == 1
}

/// Sets or clears cell (r, c).
#[inline]
pub fn put(g: &mut Grid, r: usize, c: usize, on: bool) {
    if on {
        g[r] |= 1 << c;
    } else {
        g[r] &= !(1 << c);
    }
}

/// Game state.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SpaceInvaders {
    /// Cannon column (row 9).
    pub pos: i32,
    /// The player's bullets.
    pub friendly: Grid,
    /// The aliens' bullets.
    pub enemy: Grid,
    /// The aliens.
    pub aliens: Grid,
    /// −1 moving left, +1 right.
    pub dir: i32,
    /// Frames between block moves for this wave.
    pub move_interval: i32,
    /// Frames until the block moves.
    pub move_timer: i32,
    /// Frames until an alien fires.
    pub shot_timer_aliens: i32,
    /// Frames until the cannon may fire.
    pub shot_timer: i32,
    /// Difficulty ramping on.
    pub ramping: bool,
    /// The cannon was hit.
    pub over: bool,
}

/// gymnax's first wave: rows 0–3, columns 2–8.
pub fn gymnax_first_wave() -> Grid {
    let mut g = [0; SIZE];
    for row in g.iter_mut().take(4) {
        *row = 0b01_1111_1100;
    }
    g
}

/// A fresh 4 × 6 block: rows 0–3, columns 2–7.
pub fn wave() -> Grid {
    let mut g = [0; SIZE];
    for row in g.iter_mut().take(4) {
        *row = 0b00_1111_1100;
    }
    g
}

fn count(g: &Grid) -> i32 {
    g.iter().map(|r| r.count_ones() as i32).sum()
}

impl SpaceInvaders {
    /// The lowest alien of the occupied column nearest `pos` (ties: the left one).
    fn nearest_alien(&self) -> Option<(usize, usize)> {
        let occupied = self.aliens.iter().fold(0u16, |a, r| a | r);
        let p = self.pos;
        for d in 0..SIZE as i32 {
            for c in [p - d, p + d] {
                if (0..SIZE as i32).contains(&c) && occupied >> c & 1 == 1 {
                    let c = c as usize;
                    let r = (0..SIZE)
                        .rev()
                        .find(|&r| get(&self.aliens, r, c))
                        .expect("occupied column");
                    return Some((r, c));
                }
            }
        }
        None
    }

    /// One frame under `setting`'s rules.
    fn frame(&mut self, m: Move, setting: Setting) -> (f64, bool) {
        if self.over {
            return (0.0, true);
        }
        let before = self.pos as usize;
        match m {
            Move::Fire if self.shot_timer == 0 => {
                put(&mut self.friendly, 9, self.pos as usize, true);
                self.shot_timer = SHOT_COOL_DOWN;
            }
            Move::Left => self.pos = (self.pos - 1).max(0),
            Move::Right => self.pos = (self.pos + 1).min(9),
            _ => {}
        }
        let p = self.pos as usize;
        // gymnax checks the enemy bullets against the column the cannon left.
        let hit_column = if setting == Setting::Gymnax {
            before
        } else {
            p
        };
        // Friendly bullets rise a row (leaving from the top), enemy bullets fall (leaving from the bottom).
        self.friendly.rotate_left(1);
        self.friendly[9] = 0;
        self.enemy.rotate_right(1);
        self.enemy[0] = 0;
        if get(&self.enemy, 9, hit_column) || get(&self.aliens, 9, p) {
            self.over = true;
        }
        if self.move_timer == 0 {
            self.move_timer = count(&self.aliens).min(self.move_interval);
            let columns = self.aliens.iter().fold(0u16, |a, r| a | r);
            let (at_left, at_right) = (columns & 1 != 0, columns >> 9 & 1 != 0);
            if (at_left && self.dir < 0) || (at_right && self.dir > 0) {
                self.dir = -self.dir;
                if self.aliens[9] != 0 {
                    self.over = true;
                }
                self.aliens.rotate_right(1);
            } else if self.dir < 0 {
                // No alien in column 0, so nothing wraps (the reference rolls the grid).
                self.aliens.iter_mut().for_each(|r| *r >>= 1);
            } else {
                self.aliens
                    .iter_mut()
                    .for_each(|r| *r = (*r << 1) & FULL_ROW);
            }
            if get(&self.aliens, 9, p) {
                self.over = true;
            }
        }
        if self.shot_timer_aliens == 0 {
            self.shot_timer_aliens = ENEMY_SHOT_INTERVAL;
            if let Some((r, c)) = self.nearest_alien() {
                put(&mut self.enemy, r, c, true);
            }
        }
        let mut reward = 0.0;
        for (a, f) in self.aliens.iter_mut().zip(self.friendly.iter_mut()) {
            let kills = *a & *f;
            reward += kills.count_ones() as f64;
            *a &= !kills;
            *f &= !kills;
        }
        if self.shot_timer > 0 {
            self.shot_timer -= 1;
        }
        self.move_timer -= 1;
        self.shot_timer_aliens -= 1;
        if self.aliens.iter().all(|r| *r == 0) {
            if self.move_interval > 6 && self.ramping {
                self.move_interval -= 1;
            }
            self.aliens = wave();
        }
        (reward, self.over)
    }
}

impl Game for SpaceInvaders {
    const NAME: &'static str = "SpaceInvaders";
    const CHANNELS: usize = 6;
    const CHANNEL_NAMES: &'static [&'static str] = &[
        "cannon",
        "alien",
        "alien_left",
        "alien_right",
        "friendly_bullet",
        "enemy_bullet",
    ];
    const MINIMAL: &'static [Move] = &[Move::Noop, Move::Left, Move::Right, Move::Fire];

    fn new(_rng: &mut SmallRng, ramping: bool) -> Self {
        SpaceInvaders {
            pos: 5,
            friendly: [0; SIZE],
            enemy: [0; SIZE],
            aliens: wave(),
            dir: -1,
            move_interval: ENEMY_MOVE_INTERVAL,
            move_timer: ENEMY_MOVE_INTERVAL,
            shot_timer_aliens: ENEMY_SHOT_INTERVAL,
            shot_timer: 0,
            ramping,
            over: false,
        }
    }

    fn act(&mut self, m: Move, _rng: &mut SmallRng) -> (f64, bool) {
        self.frame(m, Setting::Original)
    }

    fn new_in(rng: &mut SmallRng, setting: Setting) -> Self {
        let mut game = Self::new(rng, true);
        if setting == Setting::Gymnax {
            game.aliens = gymnax_first_wave();
        }
        game
    }

    fn act_in(&mut self, m: Move, _rng: &mut SmallRng, setting: Setting) -> (f64, bool) {
        self.frame(m, setting)
    }

    fn check(&self) -> Result<(), String> {
        super::within("pos", self.pos, 0, 9)?;
        if self.dir.abs() != 1 {
            return Err(format!("dir = {}, a heading is ±1", self.dir));
        }
        for (name, grid) in [
            ("friendly", &self.friendly),
            ("enemy", &self.enemy),
            ("aliens", &self.aliens),
        ] {
            if grid.iter().any(|&row| row >> SIZE != 0) {
                return Err(format!("{name} has cells beyond column 9"));
            }
        }
        for (name, v) in [
            ("move_interval", self.move_interval),
            ("move_timer", self.move_timer),
            ("shot_timer_aliens", self.shot_timer_aliens),
            ("shot_timer", self.shot_timer),
        ] {
            super::counter(name, v)?;
        }
        Ok(())
    }

    fn observe(&self, obs: &mut [f32]) {
        // Clear, then visit only the set bits of each row: a frame has a few dozen objects
        // among 600 values, and a per-cell loop was three quarters of the step's time.
        obs.fill(0.0);
        let ch = Self::CHANNELS;
        obs[cell(9, self.pos as usize, CANNON, ch)] = 1.0;
        let heading = if self.dir < 0 {
            ALIEN_LEFT
        } else {
            ALIEN_RIGHT
        };
        for r in 0..SIZE {
            for_each_bit(self.aliens[r], |c| {
                obs[cell(r, c, ALIEN, ch)] = 1.0;
                obs[cell(r, c, heading, ch)] = 1.0;
            });
            for_each_bit(self.friendly[r], |c| {
                obs[cell(r, c, FRIENDLY_BULLET, ch)] = 1.0
            });
            for_each_bit(self.enemy[r], |c| obs[cell(r, c, ENEMY_BULLET, ch)] = 1.0);
        }
    }
}

/// Calls `f` with the index of every set bit of `bits`, lowest first.
#[inline]
fn for_each_bit(mut bits: u16, mut f: impl FnMut(usize)) {
    while bits != 0 {
        f(bits.trailing_zeros() as usize);
        bits &= bits - 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn rng() -> SmallRng {
        SmallRng::seed_from_u64(3)
    }

    #[test]
    fn a_bullet_kills_an_alien_for_a_point() {
        let mut g = SpaceInvaders::new(&mut rng(), false);
        g.shot_timer_aliens = 1000;
        g.move_timer = 1000;
        g.pos = 3;
        g.aliens = [0; SIZE];
        put(&mut g.aliens, 3, 3, true);
        put(&mut g.aliens, 0, 0, true); // keeps the wave alive after the kill
        g.act(Move::Fire, &mut rng());
        let mut total = 0.0;
        for _ in 0..6 {
            total += g.act(Move::Noop, &mut rng()).0;
        }
        assert_eq!(total, 1.0);
        assert!(!get(&g.aliens, 3, 3));
        assert_eq!(count(&g.friendly), 0);
    }

    #[test]
    fn the_block_turns_and_drops_at_an_edge() {
        let mut g = SpaceInvaders::new(&mut rng(), false);
        g.shot_timer_aliens = 1000;
        g.aliens = [0; SIZE];
        put(&mut g.aliens, 2, 0, true);
        put(&mut g.aliens, 2, 1, true);
        g.move_timer = 0;
        g.act(Move::Noop, &mut rng());
        assert!(get(&g.aliens, 3, 0) && get(&g.aliens, 3, 1));
        assert_eq!(g.dir, 1);
        // Two aliens left: the block now moves every two frames.
        assert_eq!(g.move_timer, 1);
    }

    #[test]
    fn alien_bullets_fall_from_the_nearest_alien_and_hit_the_cannon() {
        let mut g = SpaceInvaders::new(&mut rng(), false);
        g.move_timer = 1000;
        g.aliens = [0; SIZE];
        put(&mut g.aliens, 2, 8, true);
        put(&mut g.aliens, 5, 5, true);
        g.shot_timer_aliens = 0;
        g.act(Move::Noop, &mut rng());
        assert!(get(&g.enemy, 5, 5), "the alien above the cannon fires");
        let mut done = false;
        for _ in 0..4 {
            done = g.act(Move::Noop, &mut rng()).1;
        }
        assert!(done);
    }

    #[test]
    fn a_cleared_wave_respawns_faster_with_ramping() {
        let mut g = SpaceInvaders::new(&mut rng(), true);
        g.aliens = [0; SIZE];
        put(&mut g.aliens, 4, 4, true);
        put(&mut g.friendly, 5, 4, true);
        g.shot_timer_aliens = 1000;
        g.move_timer = 1000;
        assert_eq!(g.act(Move::Noop, &mut rng()).0, 1.0);
        assert_eq!(g.aliens, wave());
        assert_eq!(g.move_interval, 11);
    }
}
