//! Breakout: a paddle on the bottom row, a ball moving diagonally, three rows of bricks.
//!
//! Rules (Young & Tian 2019): the ball starts on row 3 in a corner column, heading down and
//! inward. Each frame it moves one cell diagonally; it reflects off the side walls and the
//! top. Moving into a brick removes it (+1), reflects the ball vertically and keeps it on its
//! row — at most one brick per contact (a ball that stays in contact with bricks on the next
//! frame does not break another). On reaching the bottom row the ball bounces if the paddle is
//! under its column (straight back up) or under the cell it is moving to (back up and
//! sideways); otherwise the game ends. When every brick is gone, the three rows refill as the
//! ball reaches the bottom row. Channels: paddle, ball, trail (the ball's previous cell),
//! brick. Actions that matter: left, right.

use rand::rngs::Xoshiro256PlusPlus as SmallRng;
use rand::RngExt;

use super::{cell, Game, Move, SIZE};

const PADDLE: usize = 0;
const BALL: usize = 1;
const TRAIL: usize = 2;
const BRICK: usize = 3;

/// Ball headings: (dx, dy). The game only ever reflects headings, so the upward ones are
/// named for the tests alone.
#[cfg(test)]
const UP_LEFT: (i32, i32) = (-1, -1);
#[cfg(test)]
const UP_RIGHT: (i32, i32) = (1, -1);
const DOWN_RIGHT: (i32, i32) = (1, 1);
const DOWN_LEFT: (i32, i32) = (-1, 1);

/// Game state.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Breakout {
    /// Paddle column (row 9).
    pub paddle: i32,
    /// Ball column.
    pub ball_x: i32,
    /// Ball row.
    pub ball_y: i32,
    /// Heading (dx, dy), each ±1.
    pub dir: (i32, i32),
    /// The ball's previous cell.
    pub last: (i32, i32),
    /// Bricks, `[row][column]`.
    pub bricks: [[bool; SIZE]; SIZE],
    /// The ball touched a brick on the previous frame.
    pub striking: bool,
    /// The ball was missed: nothing moves any more.
    pub over: bool,
}

fn full_wall() -> [[bool; SIZE]; SIZE] {
    let mut b = [[false; SIZE]; SIZE];
    for row in b.iter_mut().take(4).skip(1) {
        *row = [true; SIZE];
    }
    b
}

impl Game for Breakout {
    const NAME: &'static str = "Breakout";
    const CHANNELS: usize = 4;
    const CHANNEL_NAMES: &'static [&'static str] = &["paddle", "ball", "trail", "brick"];
    const MINIMAL: &'static [Move] = &[Move::Noop, Move::Left, Move::Right];

    fn new(rng: &mut SmallRng, _ramping: bool) -> Self {
        let (ball_x, dir) = if rng.random_range(0..2) == 0 {
            (0, DOWN_RIGHT)
        } else {
            (9, DOWN_LEFT)
        };
        Breakout {
            paddle: 4,
            ball_x,
            ball_y: 3,
            dir,
            last: (ball_x, 3),
            bricks: full_wall(),
            striking: false,
            over: false,
        }
    }

    fn act(&mut self, m: Move, _rng: &mut SmallRng) -> (f64, bool) {
        if self.over {
            return (0.0, true);
        }
        match m {
            Move::Left => self.paddle = (self.paddle - 1).max(0),
            Move::Right => self.paddle = (self.paddle + 1).min(9),
            _ => {}
        }
        self.last = (self.ball_x, self.ball_y);
        let (mut x, mut y) = (self.ball_x + self.dir.0, self.ball_y + self.dir.1);
        let mut reward = 0.0;
        let mut terminal = false;
        let mut touching = false;
        if !(0..=9).contains(&x) {
            x = x.clamp(0, 9);
            self.dir.0 = -self.dir.0;
        }
        if y < 0 {
            y = 0;
            self.dir.1 = -self.dir.1;
        } else if self.bricks[y as usize][x as usize] {
            touching = true;
            if !self.striking {
                reward = 1.0;
                self.striking = true;
                self.bricks[y as usize][x as usize] = false;
                y = self.last.1;
                self.dir.1 = -self.dir.1;
            }
        } else if y == 9 {
            if self.bricks.iter().all(|row| row.iter().all(|b| !b)) {
                self.bricks = full_wall();
            }
            if self.ball_x == self.paddle {
                // Paddle under the ball: straight back up the way it came.
                self.dir.1 = -self.dir.1;
                y = self.last.1;
            } else if x == self.paddle {
                // Paddle where the ball lands: back up, and sideways reversed.
                self.dir = (-self.dir.0, -self.dir.1);
                y = self.last.1;
            } else {
                terminal = true;
            }
        }
        if !touching {
            self.striking = false;
        }
        self.ball_x = x;
        self.ball_y = y;
        self.over = terminal;
        (reward, terminal)
    }

    fn check(&self) -> Result<(), String> {
        for (name, v) in [
            ("paddle", self.paddle),
            ("ball_x", self.ball_x),
            ("ball_y", self.ball_y),
            ("last.0", self.last.0),
            ("last.1", self.last.1),
        ] {
            super::within(name, v, 0, 9)?;
        }
        for (name, v) in [("dir.0", self.dir.0), ("dir.1", self.dir.1)] {
            if v.abs() != 1 {
                return Err(format!("{name} = {v}, a heading is ±1"));
            }
        }
        Ok(())
    }

    fn observe(&self, obs: &mut [f32]) {
        obs.fill(0.0);
        let c = Self::CHANNELS;
        obs[cell(self.ball_y as usize, self.ball_x as usize, BALL, c)] = 1.0;
        obs[cell(9, self.paddle as usize, PADDLE, c)] = 1.0;
        obs[cell(self.last.1 as usize, self.last.0 as usize, TRAIL, c)] = 1.0;
        for (y, row) in self.bricks.iter().enumerate() {
            for (x, &b) in row.iter().enumerate() {
                if b {
                    obs[cell(y, x, BRICK, c)] = 1.0;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn game() -> Breakout {
        Breakout {
            paddle: 4,
            ball_x: 5,
            ball_y: 5,
            dir: UP_RIGHT,
            last: (4, 6),
            bricks: full_wall(),
            striking: false,
            over: false,
        }
    }

    fn rng() -> SmallRng {
        SmallRng::seed_from_u64(0)
    }

    #[test]
    fn a_brick_gives_one_point_disappears_and_sends_the_ball_back() {
        let mut g = game();
        g.ball_y = 4;
        assert!(g.bricks[3][6]);
        let (r, done) = g.act(Move::Noop, &mut rng());
        assert_eq!((r, done), (1.0, false));
        assert!(!g.bricks[3][6]);
        assert_eq!((g.ball_x, g.ball_y), (6, 4));
        assert_eq!(g.dir, DOWN_RIGHT);
        assert_eq!(g.bricks.iter().flatten().filter(|b| **b).count(), 29);
    }

    #[test]
    fn the_ball_bounces_off_the_side_walls_and_the_top() {
        let mut g = game();
        g.bricks = [[false; SIZE]; SIZE];
        g.ball_x = 9;
        g.ball_y = 5;
        g.dir = UP_RIGHT;
        g.act(Move::Noop, &mut rng());
        assert_eq!((g.ball_x, g.ball_y, g.dir), (9, 4, UP_LEFT));
        g.ball_x = 3;
        g.ball_y = 0;
        g.dir = UP_LEFT;
        g.act(Move::Noop, &mut rng());
        assert_eq!((g.ball_x, g.ball_y, g.dir), (2, 0, DOWN_LEFT));
    }

    #[test]
    fn the_paddle_returns_the_ball_and_a_miss_ends_the_game() {
        // Paddle under the ball: straight back up.
        let mut g = game();
        g.ball_x = 4;
        g.ball_y = 8;
        g.dir = DOWN_RIGHT;
        let (_, done) = g.act(Move::Noop, &mut rng());
        assert!(!done);
        assert_eq!((g.ball_x, g.ball_y, g.dir), (5, 8, UP_RIGHT));
        // Paddle where the ball lands: back up and sideways reversed.
        let mut g = game();
        g.ball_x = 3;
        g.ball_y = 8;
        g.dir = DOWN_RIGHT;
        let (_, done) = g.act(Move::Noop, &mut rng());
        assert!(!done);
        assert_eq!((g.ball_x, g.ball_y, g.dir), (4, 8, UP_LEFT));
        // Nothing there: game over.
        let mut g = game();
        g.ball_x = 0;
        g.ball_y = 8;
        g.dir = DOWN_RIGHT;
        assert!(g.act(Move::Noop, &mut rng()).1);
    }

    #[test]
    fn the_paddle_moves_and_stops_at_the_walls() {
        let mut g = game();
        g.bricks = [[false; SIZE]; SIZE];
        // Keep the ball mid-air so the game does not end while the paddle moves.
        let act = |g: &mut Breakout, m| {
            g.ball_y = 5;
            g.act(m, &mut rng());
        };
        for _ in 0..7 {
            act(&mut g, Move::Right);
        }
        assert_eq!(g.paddle, 9);
        act(&mut g, Move::Up);
        assert_eq!(g.paddle, 9);
        for _ in 0..12 {
            act(&mut g, Move::Left);
        }
        assert_eq!(g.paddle, 0);
    }

    #[test]
    fn cleared_bricks_refill_when_the_ball_reaches_the_bottom() {
        let mut g = game();
        g.bricks = [[false; SIZE]; SIZE];
        g.ball_x = 4;
        g.ball_y = 8;
        g.dir = DOWN_LEFT;
        g.act(Move::Noop, &mut rng());
        assert_eq!(g.bricks, full_wall());
    }

    #[test]
    fn observation_marks_paddle_ball_trail_and_bricks() {
        let g = game();
        let mut obs = vec![0f32; 400];
        g.observe(&mut obs);
        assert_eq!(obs[cell(9, 4, PADDLE, 4)], 1.0);
        assert_eq!(obs[cell(5, 5, BALL, 4)], 1.0);
        assert_eq!(obs[cell(6, 4, TRAIL, 4)], 1.0);
        assert_eq!(obs.iter().sum::<f32>(), 33.0);
    }
}
