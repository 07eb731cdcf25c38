//! Freeway: lead a chicken across eight lanes of traffic.
//!
//! Rules (Young & Tian 2019): the chicken starts at the bottom (row 9, column 4) and can move
//! up or down one cell, at most once every 3 frames. Reaching row 0 gives +1, sends it back
//! to the bottom and redraws every car's speed. Each lane (rows 1–8) holds one car with a
//! speed s ∈ {1..5} and a random direction: its timer counts down from s and the car moves one
//! cell (wrapping around the road) on the frame the timer is 0, so every s + 1 frames. A car
//! on the chicken's cell (before or after moving) sends the chicken back to the bottom. The
//! game ends after 2500 frames. Channels: chicken, car, and one trail channel per speed
//! (the cell behind each car).

use rand::rngs::Xoshiro256PlusPlus as SmallRng;
use rand::RngExt;

use super::{cell, Game, Move};

const CHICKEN: usize = 0;
const CAR: usize = 1;
const PLAYER_SPEED: i32 = 3;
const TIME_LIMIT: i32 = 2500;

/// A car in lane `i` (row `i + 1`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Car {
    /// Column.
    pub x: i32,
    /// Frames until it moves.
    pub timer: i32,
    /// Signed speed: |speed| ∈ 1..=5, the sign is the direction.
    pub speed: i32,
}

/// Game state.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Freeway {
    /// Chicken row (column 4).
    pub pos: i32,
    /// Frames until the chicken may move again.
    pub move_timer: i32,
    /// Frames left.
    pub terminate_timer: i32,
    /// The eight cars.
    pub cars: [Car; 8],
    /// Time is up.
    pub over: bool,
}

fn random_speeds(rng: &mut SmallRng) -> [i32; 8] {
    let mut speeds = [0; 8];
    for s in speeds.iter_mut() {
        *s = rng.random_range(1..6);
    }
    for s in speeds.iter_mut() {
        if rng.random::<f64>() < 0.5 {
            *s = -*s;
        }
    }
    speeds
}

impl Game for Freeway {
    const NAME: &'static str = "Freeway";
    const CHANNELS: usize = 7;
    const CHANNEL_NAMES: &'static [&'static str] = &[
        "chicken", "car", "speed1", "speed2", "speed3", "speed4", "speed5",
    ];
    const MINIMAL: &'static [Move] = &[Move::Noop, Move::Up, Move::Down];
    const GYMNAX_MAX_STEPS: usize = 2500;

    fn new(rng: &mut SmallRng, _ramping: bool) -> Self {
        let speeds = random_speeds(rng);
        let cars = speeds.map(|s| Car {
            x: 0,
            timer: s.abs(),
            speed: s,
        });
        Freeway {
            pos: 9,
            move_timer: PLAYER_SPEED,
            terminate_timer: TIME_LIMIT,
            cars,
            over: false,
        }
    }

    fn act(&mut self, m: Move, rng: &mut SmallRng) -> (f64, bool) {
        if self.over {
            return (0.0, true);
        }
        let mut reward = 0.0;
        if self.move_timer == 0 {
            match m {
                Move::Up => {
                    self.move_timer = PLAYER_SPEED;
                    self.pos = (self.pos - 1).max(0);
                }
                Move::Down => {
                    self.move_timer = PLAYER_SPEED;
                    self.pos = (self.pos + 1).min(9);
                }
                _ => {}
            }
        }
        if self.pos == 0 {
            reward += 1.0;
            let speeds = random_speeds(rng);
            for (car, s) in self.cars.iter_mut().zip(speeds) {
                car.timer = s.abs();
                car.speed = s;
            }
            self.pos = 9;
        }
        for i in 0..self.cars.len() {
            let lane = i as i32 + 1;
            if self.cars[i].x == 4 && lane == self.pos {
                self.pos = 9;
            }
            let car = &mut self.cars[i];
            if car.timer == 0 {
                car.timer = car.speed.abs();
                car.x = (car.x + car.speed.signum()).rem_euclid(10);
                if car.x == 4 && lane == self.pos {
                    self.pos = 9;
                }
            } else {
                car.timer -= 1;
            }
        }
        if self.move_timer > 0 {
            self.move_timer -= 1;
        }
        self.terminate_timer -= 1;
        if self.terminate_timer < 0 {
            self.over = true;
        }
        (reward, self.over)
    }

    fn check(&self) -> Result<(), String> {
        super::within("pos", self.pos, 0, 9)?;
        super::counter("move_timer", self.move_timer)?;
        super::counter("terminate_timer", self.terminate_timer)?;
        for car in &self.cars {
            super::within("cars[].x", car.x, 0, 9)?;
            super::counter("cars[].timer", car.timer)?;
            if !(1..=5).contains(&car.speed.abs()) {
                return Err(format!("cars[].speed = {}, |speed| is 1..=5", car.speed));
            }
        }
        Ok(())
    }

    fn observe(&self, obs: &mut [f32]) {
        obs.fill(0.0);
        let c = Self::CHANNELS;
        obs[cell(self.pos as usize, 4, CHICKEN, c)] = 1.0;
        for (i, car) in self.cars.iter().enumerate() {
            let y = i + 1;
            obs[cell(y, car.x as usize, CAR, c)] = 1.0;
            let back = (car.x - car.speed.signum()).rem_euclid(10);
            obs[cell(y, back as usize, 1 + car.speed.unsigned_abs() as usize, c)] = 1.0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn rng() -> SmallRng {
        SmallRng::seed_from_u64(2)
    }

    fn still_road(g: &mut Freeway) {
        for (i, car) in g.cars.iter_mut().enumerate() {
            *car = Car {
                x: if i % 2 == 0 { 0 } else { 9 },
                timer: 1000,
                speed: 5,
            };
        }
    }

    #[test]
    fn crossing_gives_a_point_and_restarts_at_the_bottom() {
        let mut g = Freeway::new(&mut rng(), false);
        still_road(&mut g);
        let mut total = 0.0;
        for _ in 0..40 {
            total += g.act(Move::Up, &mut rng()).0;
            if total > 0.0 {
                break;
            }
        }
        assert_eq!(total, 1.0);
        assert_eq!(g.pos, 9);
    }

    #[test]
    fn the_chicken_moves_at_most_once_every_three_frames() {
        let mut g = Freeway::new(&mut rng(), false);
        still_road(&mut g);
        g.move_timer = 0;
        g.act(Move::Up, &mut rng());
        assert_eq!(g.pos, 8);
        g.act(Move::Up, &mut rng());
        g.act(Move::Up, &mut rng());
        assert_eq!(g.pos, 8);
        g.act(Move::Up, &mut rng());
        assert_eq!(g.pos, 7);
    }

    #[test]
    fn a_car_collision_sends_the_chicken_back() {
        let mut g = Freeway::new(&mut rng(), false);
        still_road(&mut g);
        g.pos = 5;
        // The car of lane 4 (row 5) moves right onto column 4 this frame.
        g.cars[4] = Car {
            x: 3,
            timer: 0,
            speed: 1,
        };
        g.act(Move::Noop, &mut rng());
        assert_eq!(g.pos, 9);
    }

    #[test]
    fn cars_wrap_around_and_the_game_ends_after_2500_frames() {
        let mut g = Freeway::new(&mut rng(), false);
        g.cars[0] = Car {
            x: 9,
            timer: 0,
            speed: 1,
        };
        g.act(Move::Noop, &mut rng());
        assert_eq!(g.cars[0].x, 0);
        let mut g = Freeway::new(&mut rng(), false);
        let mut frames = 0;
        while !g.act(Move::Noop, &mut rng()).1 {
            frames += 1;
        }
        assert_eq!(frames + 1, 2501);
    }
}
