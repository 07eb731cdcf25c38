//! Asterix: dodge enemies and collect gold moving along eight lanes.
//!
//! Rules (Young & Tian 2019): the player starts at (5, 5) and moves one cell per frame inside
//! rows 1–8. Every `spawn_speed` frames (10 at first) an object enters an empty lane (rows
//! 1–8, one lane each) from the left or right edge with equal probability; it is gold with
//! probability 1/3, else an enemy. Every `move_speed` frames (5 at first) all objects advance
//! one cell and vanish past the edge. Touching gold gives +1 and removes it; touching an enemy
//! ends the game (checked after the player moves and again after objects move). With ramping,
//! every 100 frames the spawn interval shrinks by one and, every second time, the move
//! interval too (both floored at 1). Channels: player, enemy, trail (the cell behind each
//! object), gold.
//!
//! gymnax 0.0.6 (the `-MinAtar` id) picks the spawn lane differently (`while_sample_slots`,
//! asterix.py lines 183–205): it walks a random order of the eight lanes from its second entry
//! and takes the first free one; when none of those seven is free, the object it writes is
//! marked empty, which clears the last lane of the order.

use rand::rngs::Xoshiro256PlusPlus as SmallRng;
use rand::RngExt;

use super::{cell, Game, Move, Setting};

const PLAYER: usize = 0;
const ENEMY: usize = 1;
const TRAIL: usize = 2;
const GOLD: usize = 3;
const RAMP_INTERVAL: i32 = 100;
const INIT_SPAWN_SPEED: i32 = 10;
const INIT_MOVE_INTERVAL: i32 = 5;
const LANES: usize = 8;

/// An object in lane `i` (row `i + 1`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Object {
    /// Column.
    pub x: i32,
    /// Moving right (entered on the left).
    pub rightward: bool,
    /// Gold (+1) rather than an enemy.
    pub gold: bool,
}

/// Game state.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Asterix {
    /// Player column.
    pub x: i32,
    /// Player row.
    pub y: i32,
    /// One slot per lane.
    pub lanes: [Option<Object>; LANES],
    /// Frames between spawns.
    pub spawn_speed: i32,
    /// Frames until the next spawn.
    pub spawn_timer: i32,
    /// Frames between object moves.
    pub move_speed: i32,
    /// Frames until objects move.
    pub move_timer: i32,
    /// Frames until the next ramp.
    pub ramp_timer: i32,
    /// Ramps so far.
    pub ramp_index: i32,
    /// Difficulty ramping on.
    pub ramping: bool,
    /// An enemy was touched.
    pub over: bool,
}

impl Asterix {
    /// gymnax's spawn: see the module doc.
    fn spawn_gymnax(&mut self, rng: &mut SmallRng) {
        let rightward = rng.random::<f64>() < 0.5;
        let gold = rng.random::<f64>() < 1.0 / 3.0;
        let mut order: [usize; LANES] = std::array::from_fn(|i| i);
        for i in (1..LANES).rev() {
            order.swap(i, rng.random_range(0..=i));
        }
        match order[1..].iter().find(|&&lane| self.lanes[lane].is_none()) {
            Some(&lane) => {
                self.lanes[lane] = Some(Object {
                    x: if rightward { 0 } else { 9 },
                    rightward,
                    gold,
                })
            }
            None => self.lanes[order[LANES - 1]] = None,
        }
    }

    fn spawn(&mut self, rng: &mut SmallRng) {
        let rightward = rng.random::<f64>() < 0.5;
        let gold = rng.random::<f64>() < 1.0 / 3.0;
        let free: Vec<usize> = (0..LANES).filter(|&i| self.lanes[i].is_none()).collect();
        if free.is_empty() {
            return;
        }
        let lane = free[rng.random_range(0..free.len())];
        self.lanes[lane] = Some(Object {
            x: if rightward { 0 } else { 9 },
            rightward,
            gold,
        });
    }

    /// Resolves contact between the player and the object in `lane`: returns the reward.
    fn touch(&mut self, lane: usize) -> f64 {
        match self.lanes[lane] {
            Some(o) if o.x == self.x && lane as i32 + 1 == self.y => {
                if o.gold {
                    self.lanes[lane] = None;
                    1.0
                } else {
                    self.over = true;
                    0.0
                }
            }
            _ => 0.0,
        }
    }
}

impl Game for Asterix {
    const NAME: &'static str = "Asterix";
    const CHANNELS: usize = 4;
    const CHANNEL_NAMES: &'static [&'static str] = &["player", "enemy", "trail", "gold"];
    const MINIMAL: &'static [Move] = &[Move::Noop, Move::Left, Move::Up, Move::Right, Move::Down];

    fn new(_rng: &mut SmallRng, ramping: bool) -> Self {
        Asterix {
            x: 5,
            y: 5,
            lanes: [None; LANES],
            spawn_speed: INIT_SPAWN_SPEED,
            spawn_timer: INIT_SPAWN_SPEED,
            move_speed: INIT_MOVE_INTERVAL,
            move_timer: INIT_MOVE_INTERVAL,
            ramp_timer: RAMP_INTERVAL,
            ramp_index: 0,
            ramping,
            over: false,
        }
    }

    fn act(&mut self, m: Move, rng: &mut SmallRng) -> (f64, bool) {
        self.act_in(m, rng, Setting::Original)
    }

    fn act_in(&mut self, m: Move, rng: &mut SmallRng, setting: Setting) -> (f64, bool) {
        if self.over {
            return (0.0, true);
        }
        let mut reward = 0.0;
        if self.spawn_timer == 0 {
            match setting {
                Setting::Original => self.spawn(rng),
                Setting::Gymnax => self.spawn_gymnax(rng),
            }
            self.spawn_timer = self.spawn_speed;
        }
        match m {
            Move::Left => self.x = (self.x - 1).max(0),
            Move::Right => self.x = (self.x + 1).min(9),
            Move::Up => self.y = (self.y - 1).max(1),
            Move::Down => self.y = (self.y + 1).min(8),
            _ => {}
        }
        for lane in 0..LANES {
            reward += self.touch(lane);
        }
        if self.move_timer == 0 {
            self.move_timer = self.move_speed;
            for lane in 0..LANES {
                if let Some(o) = &mut self.lanes[lane] {
                    o.x += if o.rightward { 1 } else { -1 };
                    if !(0..=9).contains(&o.x) {
                        self.lanes[lane] = None;
                    }
                }
                reward += self.touch(lane);
            }
        }
        self.spawn_timer -= 1;
        self.move_timer -= 1;
        if self.ramping && (self.spawn_speed > 1 || self.move_speed > 1) {
            if self.ramp_timer >= 0 {
                self.ramp_timer -= 1;
            } else {
                if self.move_speed > 1 && self.ramp_index % 2 == 1 {
                    self.move_speed -= 1;
                }
                if self.spawn_speed > 1 {
                    self.spawn_speed -= 1;
                }
                self.ramp_index += 1;
                self.ramp_timer = RAMP_INTERVAL;
            }
        }
        (reward, self.over)
    }

    fn check(&self) -> Result<(), String> {
        super::within("x", self.x, 0, 9)?;
        super::within("y", self.y, 1, 8)?;
        for o in self.lanes.iter().flatten() {
            super::within("lanes[].x", o.x, 0, 9)?;
        }
        for (name, v) in [
            ("spawn_speed", self.spawn_speed),
            ("spawn_timer", self.spawn_timer),
            ("move_speed", self.move_speed),
            ("move_timer", self.move_timer),
            ("ramp_timer", self.ramp_timer),
            ("ramp_index", self.ramp_index),
        ] {
            super::counter(name, v)?;
        }
        Ok(())
    }

    fn observe(&self, obs: &mut [f32]) {
        obs.fill(0.0);
        let c = Self::CHANNELS;
        obs[cell(self.y as usize, self.x as usize, PLAYER, c)] = 1.0;
        for (lane, o) in self.lanes.iter().enumerate() {
            if let Some(o) = o {
                let y = lane + 1;
                obs[cell(y, o.x as usize, if o.gold { GOLD } else { ENEMY }, c)] = 1.0;
                let back = o.x + if o.rightward { -1 } else { 1 };
                if (0..=9).contains(&back) {
                    obs[cell(y, back as usize, TRAIL, c)] = 1.0;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn rng() -> SmallRng {
        SmallRng::seed_from_u64(1)
    }

    #[test]
    fn gold_gives_a_point_and_an_enemy_ends_the_game() {
        let mut g = Asterix::new(&mut rng(), false);
        g.spawn_timer = 50;
        g.lanes[4] = Some(Object {
            x: 6,
            rightward: false,
            gold: true,
        });
        // Player at (5, 5) steps right onto the gold in lane 4 (row 5).
        assert_eq!(g.act(Move::Right, &mut rng()), (1.0, false));
        assert_eq!(g.lanes[4], None);
        g.lanes[3] = Some(Object {
            x: 6,
            rightward: false,
            gold: false,
        });
        assert_eq!(g.act(Move::Up, &mut rng()), (0.0, true));
        assert_eq!(g.act(Move::Noop, &mut rng()), (0.0, true));
    }

    #[test]
    fn objects_move_every_move_interval_and_leave_at_the_edge() {
        let mut g = Asterix::new(&mut rng(), false);
        g.spawn_timer = 100;
        g.lanes[0] = Some(Object {
            x: 8,
            rightward: true,
            gold: false,
        });
        for _ in 0..5 {
            g.act(Move::Noop, &mut rng());
        }
        assert_eq!(g.lanes[0].unwrap().x, 8);
        g.act(Move::Noop, &mut rng()); // move_timer hits 0 on the sixth frame
        assert_eq!(g.lanes[0].unwrap().x, 9);
        for _ in 0..5 {
            g.act(Move::Noop, &mut rng());
        }
        assert_eq!(g.lanes[0], None);
    }

    #[test]
    fn the_player_stays_inside_rows_one_to_eight() {
        let mut g = Asterix::new(&mut rng(), false);
        g.spawn_timer = 1000;
        for _ in 0..12 {
            g.act(Move::Up, &mut rng());
        }
        assert_eq!(g.y, 1);
        for _ in 0..12 {
            g.act(Move::Down, &mut rng());
        }
        assert_eq!(g.y, 8);
    }

    #[test]
    fn ramping_shortens_the_intervals() {
        let mut g = Asterix::new(&mut rng(), true);
        g.over = false;
        for _ in 0..102 {
            g.lanes = [None; LANES];
            g.act(Move::Noop, &mut rng());
        }
        assert_eq!((g.spawn_speed, g.move_speed, g.ramp_index), (9, 5, 1));
        let mut flat = Asterix::new(&mut rng(), false);
        for _ in 0..300 {
            flat.lanes = [None; LANES];
            flat.act(Move::Noop, &mut rng());
        }
        assert_eq!((flat.spawn_speed, flat.move_speed), (10, 5));
    }
}
