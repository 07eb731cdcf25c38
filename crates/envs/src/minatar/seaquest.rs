//! Seaquest: a submarine shooting fish and enemy subs, rescuing divers, surfacing for air.
//!
//! Rules (Young & Tian 2019): the sub starts on the surface (row 0, column 5, facing left)
//! and moves within rows 0–8; moving left or right also turns it. Fire launches a bullet in
//! the facing direction (at most once every 5 frames); bullets move one column per frame.
//! Every `spawn_speed` frames (20 at first) an enemy enters a random row 1–8 from a random
//! side — a sub with probability 1/3, else a fish — unless that row holds an enemy heading the
//! other way; enemies move one column every `move_speed + 1` frames (their timer counts down
//! from `move_speed`, 5 at first), and enemy subs fire every 11 frames. Every 30 frames a diver
//! enters a random row, moving every 6 frames; touching one collects it (at most 6). Shooting
//! an enemy gives +1. Touching an enemy or an enemy bullet ends the game. Under water the
//! oxygen (200) falls by one per frame and the game ends when it runs out. Surfacing with no
//! diver ends the game; with divers it refills the oxygen and uses up one diver, or, with all
//! six, gives `oxygen · 10 / 200` points and clears them; with ramping, each surfacing speeds
//! the enemies up. Channels: sub front, sub back, friendly bullet, trail, enemy bullet, enemy
//! fish, enemy sub, oxygen gauge, diver gauge, diver.
//!
//! Two quirks of the reference are kept because they change what an agent sees: an enemy sub
//! removed on a frame still runs its firing timer that frame (so a shot sub can leave a bullet
//! where it was), and surfacing with all six divers leaves the count at −1.

use rand::rngs::Xoshiro256PlusPlus as SmallRng;
use rand::RngExt;

use super::{cell, Game, Move};

const SUB_FRONT: usize = 0;
const SUB_BACK: usize = 1;
const FRIENDLY_BULLET: usize = 2;
const TRAIL: usize = 3;
const ENEMY_BULLET: usize = 4;
const ENEMY_FISH: usize = 5;
const ENEMY_SUB: usize = 6;
const OXYGEN_GAUGE: usize = 7;
const DIVER_GAUGE: usize = 8;
const DIVER: usize = 9;

const MAX_OXYGEN: i32 = 200;
const INIT_SPAWN_SPEED: i32 = 20;
const DIVER_SPAWN_SPEED: i32 = 30;
const INIT_MOVE_INTERVAL: i32 = 5;
const SHOT_COOL_DOWN: i32 = 5;
const ENEMY_SHOT_INTERVAL: i32 = 10;
const DIVER_MOVE_INTERVAL: i32 = 5;

/// A bullet.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Bullet {
    /// Column.
    pub x: i32,
    /// Row.
    pub y: i32,
    /// Moving right.
    pub right: bool,
}

/// A fish, an enemy sub or a diver.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Mover {
    /// Column.
    pub x: i32,
    /// Row.
    pub y: i32,
    /// Moving right.
    pub right: bool,
    /// Frames until it moves.
    pub move_timer: i32,
    /// Frames until it fires (enemy subs only).
    pub shot_timer: i32,
}

impl Mover {
    fn step(&mut self) {
        self.x += if self.right { 1 } else { -1 };
    }

    fn out(&self) -> bool {
        !(0..=9).contains(&self.x)
    }
}

/// Game state.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Seaquest {
    /// Sub column.
    pub x: i32,
    /// Sub row (0 is the surface).
    pub y: i32,
    /// Facing right.
    pub facing_right: bool,
    /// Oxygen left.
    pub oxygen: i32,
    /// Divers collected.
    pub divers_held: i32,
    /// The player's bullets.
    pub friendly: Vec<Bullet>,
    /// Enemy subs' bullets.
    pub enemy_bullets: Vec<Bullet>,
    /// Fish.
    pub fish: Vec<Mover>,
    /// Enemy subs.
    pub subs: Vec<Mover>,
    /// Divers.
    pub divers: Vec<Mover>,
    /// Frames between enemy spawns.
    pub spawn_speed: i32,
    /// Frames until the next enemy.
    pub spawn_timer: i32,
    /// Frames until the next diver.
    pub diver_timer: i32,
    /// Enemies' move interval.
    pub move_speed: i32,
    /// Ramps so far.
    pub ramp_index: i32,
    /// Frames until the sub may fire.
    pub shot_timer: i32,
    /// On the surface since the last dive.
    pub surfaced: bool,
    /// Difficulty ramping on.
    pub ramping: bool,
    /// The game ended.
    pub over: bool,
}

impl Seaquest {
    fn at_sub(&self, x: i32, y: i32) -> bool {
        x == self.x && y == self.y
    }

    fn spawn_enemy(&mut self, rng: &mut SmallRng) {
        let right = rng.random::<f64>() < 0.5;
        let is_sub = rng.random::<f64>() < 1.0 / 3.0;
        let x = if right { 0 } else { 9 };
        let y = rng.random_range(1..9);
        if self
            .subs
            .iter()
            .chain(&self.fish)
            .any(|z| z.y == y && z.right != right)
        {
            return;
        }
        let m = Mover {
            x,
            y,
            right,
            move_timer: self.move_speed,
            shot_timer: ENEMY_SHOT_INTERVAL,
        };
        if is_sub {
            self.subs.push(m);
        } else {
            self.fish.push(m);
        }
    }

    fn spawn_diver(&mut self, rng: &mut SmallRng) {
        let right = rng.random::<f64>() < 0.5;
        let y = rng.random_range(1..9);
        self.divers.push(Mover {
            x: if right { 0 } else { 9 },
            y,
            right,
            move_timer: DIVER_MOVE_INTERVAL,
            shot_timer: 0,
        });
    }

    fn surface(&mut self) -> f64 {
        self.surfaced = true;
        let reward = if self.divers_held == 6 {
            self.divers_held = 0;
            (self.oxygen * 10 / MAX_OXYGEN) as f64
        } else {
            0.0
        };
        self.oxygen = MAX_OXYGEN;
        self.divers_held -= 1;
        if self.ramping && (self.spawn_speed > 1 || self.move_speed > 2) {
            if self.move_speed > 2 && self.ramp_index % 2 == 1 {
                self.move_speed -= 1;
            }
            if self.spawn_speed > 1 {
                self.spawn_speed -= 1;
            }
            self.ramp_index += 1;
        }
        reward
    }

    /// One frame of a fish or enemy sub (a copy, written back by the caller): contact with
    /// the player before and after its move, leaving the screen, meeting a bullet. Returns
    /// whether it is gone and the reward.
    fn advance_enemy(&mut self, e: &mut Mover) -> (bool, f64) {
        if self.at_sub(e.x, e.y) {
            self.over = true;
        }
        if e.move_timer > 0 {
            e.move_timer -= 1;
            return (false, 0.0);
        }
        e.move_timer = self.move_speed;
        e.step();
        if e.out() {
            (true, 0.0)
        } else if self.at_sub(e.x, e.y) {
            self.over = true;
            (false, 0.0)
        } else if let Some(j) = self.bullet_at(e.x, e.y) {
            self.friendly.remove(j);
            (true, 1.0)
        } else {
            (false, 0.0)
        }
    }

    /// Index of a friendly bullet on (x, y).
    fn bullet_at(&self, x: i32, y: i32) -> Option<usize> {
        self.friendly.iter().position(|b| b.x == x && b.y == y)
    }
}

impl Game for Seaquest {
    const NAME: &'static str = "Seaquest";
    const CHANNELS: usize = 10;
    const CHANNEL_NAMES: &'static [&'static str] = &[
        "sub_front",
        "sub_back",
        "friendly_bullet",
        "trail",
        "enemy_bullet",
        "enemy_fish",
        "enemy_sub",
        "oxygen_gauge",
        "diver_gauge",
        "diver",
    ];
    const MINIMAL: &'static [Move] = &Move::ALL;

    fn new(_rng: &mut SmallRng, ramping: bool) -> Self {
        Seaquest {
            x: 5,
            y: 0,
            facing_right: false,
            oxygen: MAX_OXYGEN,
            divers_held: 0,
            friendly: Vec::new(),
            enemy_bullets: Vec::new(),
            fish: Vec::new(),
            subs: Vec::new(),
            divers: Vec::new(),
            spawn_speed: INIT_SPAWN_SPEED,
            spawn_timer: INIT_SPAWN_SPEED,
            diver_timer: DIVER_SPAWN_SPEED,
            move_speed: INIT_MOVE_INTERVAL,
            ramp_index: 0,
            shot_timer: 0,
            surfaced: true,
            ramping,
            over: false,
        }
    }

    fn act(&mut self, m: Move, rng: &mut SmallRng) -> (f64, bool) {
        if self.over {
            return (0.0, true);
        }
        let mut reward = 0.0;
        if self.spawn_timer == 0 {
            self.spawn_enemy(rng);
            self.spawn_timer = self.spawn_speed;
        }
        if self.diver_timer == 0 {
            self.spawn_diver(rng);
            self.diver_timer = DIVER_SPAWN_SPEED;
        }
        match m {
            Move::Fire if self.shot_timer == 0 => {
                self.friendly.push(Bullet {
                    x: self.x,
                    y: self.y,
                    right: self.facing_right,
                });
                self.shot_timer = SHOT_COOL_DOWN;
            }
            Move::Left => {
                self.x = (self.x - 1).max(0);
                self.facing_right = false;
            }
            Move::Right => {
                self.x = (self.x + 1).min(9);
                self.facing_right = true;
            }
            Move::Up => self.y = (self.y - 1).max(0),
            Move::Down => self.y = (self.y + 1).min(8),
            _ => {}
        }
        // Lists are walked newest first, as the reference does.
        for i in (0..self.friendly.len()).rev() {
            let b = &mut self.friendly[i];
            b.x += if b.right { 1 } else { -1 };
            let (bx, by) = (b.x, b.y);
            if !(0..=9).contains(&bx) {
                self.friendly.remove(i);
            } else if let Some(j) = self.fish.iter().position(|f| f.x == bx && f.y == by) {
                self.fish.remove(j);
                self.friendly.remove(i);
                reward += 1.0;
            } else if let Some(j) = self.subs.iter().position(|s| s.x == bx && s.y == by) {
                self.subs.remove(j);
                self.friendly.remove(i);
                reward += 1.0;
            }
        }
        for i in (0..self.divers.len()).rev() {
            let d = self.divers[i];
            if self.at_sub(d.x, d.y) && self.divers_held < 6 {
                self.divers.remove(i);
                self.divers_held += 1;
            } else if d.move_timer == 0 {
                let d = &mut self.divers[i];
                d.move_timer = DIVER_MOVE_INTERVAL;
                d.step();
                let d = *d;
                if d.out() {
                    self.divers.remove(i);
                } else if self.at_sub(d.x, d.y) && self.divers_held < 6 {
                    self.divers.remove(i);
                    self.divers_held += 1;
                }
            } else {
                self.divers[i].move_timer -= 1;
            }
        }
        for i in (0..self.subs.len()).rev() {
            let mut s = self.subs[i];
            let (removed, r) = self.advance_enemy(&mut s);
            reward += r;
            // The firing timer runs even for a sub removed this frame (the reference's quirk).
            if s.shot_timer == 0 {
                s.shot_timer = ENEMY_SHOT_INTERVAL;
                self.enemy_bullets.push(Bullet {
                    x: s.x,
                    y: s.y,
                    right: s.right,
                });
            } else {
                s.shot_timer -= 1;
            }
            if removed {
                self.subs.remove(i);
            } else {
                self.subs[i] = s;
            }
        }
        for i in (0..self.enemy_bullets.len()).rev() {
            let b = &mut self.enemy_bullets[i];
            let hit_before = b.x == self.x && b.y == self.y;
            b.x += if b.right { 1 } else { -1 };
            let (bx, by) = (b.x, b.y);
            if hit_before {
                self.over = true;
            }
            if !(0..=9).contains(&bx) {
                self.enemy_bullets.remove(i);
            } else if self.at_sub(bx, by) {
                self.over = true;
            }
        }
        for i in (0..self.fish.len()).rev() {
            let mut f = self.fish[i];
            let (removed, r) = self.advance_enemy(&mut f);
            reward += r;
            if removed {
                self.fish.remove(i);
            } else {
                self.fish[i] = f;
            }
        }
        self.spawn_timer -= i32::from(self.spawn_timer > 0);
        self.diver_timer -= i32::from(self.diver_timer > 0);
        self.shot_timer -= i32::from(self.shot_timer > 0);
        if self.oxygen <= 0 {
            self.over = true;
        }
        if self.y > 0 {
            self.oxygen -= 1;
            self.surfaced = false;
        } else if !self.surfaced {
            if self.divers_held == 0 {
                self.over = true;
            } else {
                reward += self.surface();
            }
        }
        (reward, self.over)
    }

    fn check(&self) -> Result<(), String> {
        super::within("x", self.x, 0, 9)?;
        super::within("y", self.y, 0, 8)?;
        super::within("oxygen", self.oxygen, -1_000, MAX_OXYGEN)?;
        super::within("divers_held", self.divers_held, 0, 6)?;
        for (name, v) in [
            ("spawn_speed", self.spawn_speed),
            ("spawn_timer", self.spawn_timer),
            ("diver_timer", self.diver_timer),
            ("move_speed", self.move_speed),
            ("ramp_index", self.ramp_index),
            ("shot_timer", self.shot_timer),
        ] {
            super::counter(name, v)?;
        }
        for (name, bullets) in [
            ("friendly", &self.friendly),
            ("enemy_bullets", &self.enemy_bullets),
        ] {
            if bullets.len() > 100 {
                return Err(format!("{name} holds {} bullets", bullets.len()));
            }
            for b in bullets {
                super::counter(name, b.x)?;
                super::counter(name, b.y)?;
            }
        }
        for (name, movers) in [
            ("fish", &self.fish),
            ("subs", &self.subs),
            ("divers", &self.divers),
        ] {
            if movers.len() > 100 {
                return Err(format!("{name} holds {} entries", movers.len()));
            }
            for m in movers {
                for v in [m.x, m.y, m.move_timer, m.shot_timer] {
                    super::counter(name, v)?;
                }
            }
        }
        Ok(())
    }

    fn observe(&self, obs: &mut [f32]) {
        obs.fill(0.0);
        let c = Self::CHANNELS;
        let mut set = |y: i32, x: i32, ch: usize| {
            if (0..=9).contains(&x) && (0..=9).contains(&y) {
                obs[cell(y as usize, x as usize, ch, c)] = 1.0;
            }
        };
        set(self.y, self.x, SUB_FRONT);
        set(
            self.y,
            if self.facing_right {
                self.x - 1
            } else {
                self.x + 1
            },
            SUB_BACK,
        );
        for x in 0..(self.oxygen.max(0) * 10 / MAX_OXYGEN) {
            set(9, x, OXYGEN_GAUGE);
        }
        for x in (9 - self.divers_held)..9 {
            set(9, x, DIVER_GAUGE);
        }
        for b in &self.friendly {
            set(b.y, b.x, FRIENDLY_BULLET);
        }
        for b in &self.enemy_bullets {
            set(b.y, b.x, ENEMY_BULLET);
        }
        for (list, ch) in [
            (&self.fish, ENEMY_FISH),
            (&self.subs, ENEMY_SUB),
            (&self.divers, DIVER),
        ] {
            for m in list {
                set(m.y, m.x, ch);
                set(m.y, if m.right { m.x - 1 } else { m.x + 1 }, TRAIL);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn rng() -> SmallRng {
        SmallRng::seed_from_u64(4)
    }

    fn calm() -> Seaquest {
        let mut g = Seaquest::new(&mut rng(), false);
        g.spawn_timer = 10_000;
        g.diver_timer = 10_000;
        g
    }

    #[test]
    fn shooting_a_fish_gives_a_point() {
        let mut g = calm();
        g.y = 3;
        g.fish.push(Mover {
            x: 2,
            y: 3,
            right: true,
            move_timer: 100,
            shot_timer: 0,
        });
        g.act(Move::Fire, &mut rng()); // bullet at (5,3) heading left moves to 4
        let mut total = 0.0;
        for _ in 0..3 {
            total += g.act(Move::Noop, &mut rng()).0;
        }
        assert_eq!(total, 1.0);
        assert!(g.fish.is_empty() && g.friendly.is_empty());
    }

    #[test]
    fn touching_an_enemy_ends_the_game() {
        let mut g = calm();
        g.y = 2;
        g.fish.push(Mover {
            x: 4,
            y: 2,
            right: true,
            move_timer: 0,
            shot_timer: 0,
        });
        assert!(g.act(Move::Noop, &mut rng()).1);
    }

    #[test]
    fn oxygen_runs_out_under_water() {
        let mut g = calm();
        g.act(Move::Down, &mut rng());
        let mut frames = 1;
        while !g.act(Move::Noop, &mut rng()).1 {
            frames += 1;
        }
        // 200 breaths under water; the check on the 201st frame finds the tank empty.
        assert_eq!(frames + 1, 201);
    }

    #[test]
    fn surfacing_needs_a_diver_and_refills_the_oxygen() {
        let mut g = calm();
        g.act(Move::Down, &mut rng());
        assert!(
            g.act(Move::Up, &mut rng()).1,
            "surfacing with no diver ends the game"
        );
        let mut g = calm();
        g.act(Move::Down, &mut rng());
        g.divers.push(Mover {
            x: 5,
            y: 1,
            right: true,
            move_timer: 100,
            shot_timer: 0,
        });
        g.act(Move::Noop, &mut rng());
        assert_eq!(g.divers_held, 1);
        g.act(Move::Up, &mut rng());
        assert!(!g.over);
        assert_eq!((g.oxygen, g.divers_held), (MAX_OXYGEN, 0));
    }

    #[test]
    fn six_divers_pay_out_the_remaining_oxygen() {
        let mut g = calm();
        g.y = 1;
        g.surfaced = false;
        g.divers_held = 6;
        g.oxygen = 150;
        let (r, done) = g.act(Move::Up, &mut rng());
        assert_eq!((r, done), (7.0, false)); // 149 · 10 / 200 after this frame's breath
        assert_eq!(g.divers_held, -1);
    }

    #[test]
    fn enemy_subs_fire_bullets_that_kill() {
        let mut g = calm();
        g.y = 4;
        g.subs.push(Mover {
            x: 1,
            y: 4,
            right: true,
            move_timer: 100,
            shot_timer: 0,
        });
        let mut done = false;
        for _ in 0..6 {
            done |= g.act(Move::Noop, &mut rng()).1;
        }
        assert!(done);
    }
}
