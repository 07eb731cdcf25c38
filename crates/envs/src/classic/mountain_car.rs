//! MountainCar-v0 (Moore 1990) as Gymnasium steps it: reward −1 per step until the car
//! reaches the flag at x ≥ 0.5.

use rand::rngs::Xoshiro256PlusPlus as SmallRng;

use super::{uniform, Dynamics};
use crate::env::{check_discrete, Action};
use crate::error::EnvError;
use crate::space::Space;

const MIN_POSITION: f64 = -1.2;
const MAX_POSITION: f64 = 0.6;
const MAX_SPEED: f64 = 0.07;
const GOAL_POSITION: f64 = 0.5;
const GOAL_VELOCITY: f64 = 0.0;
const FORCE: f64 = 0.001;
const GRAVITY: f64 = 0.0025;

/// State `[position, velocity]`; actions 0 (accelerate left), 1 (none), 2 (right).
#[derive(Debug, Clone, Default)]
pub struct MountainCar;

impl Dynamics for MountainCar {
    const ID: &'static str = "MountainCar-v0";
    const MAX_STEPS: usize = 200;
    const STATE: usize = 2;

    fn observation_space() -> Space {
        Space::bounded_box(
            vec![MIN_POSITION as f32, -MAX_SPEED as f32],
            vec![MAX_POSITION as f32, MAX_SPEED as f32],
        )
    }

    fn action_space() -> Space {
        Space::Discrete(3)
    }

    fn initial_state(rng: &mut SmallRng, state: &mut [f64]) {
        state[0] = uniform(rng, -0.6, -0.4);
        state[1] = 0.0;
    }

    fn advance(&self, s: &mut [f64], action: Action<'_>) -> Result<(f64, bool), EnvError> {
        let a = check_discrete(action, 3)? as f64;
        let (mut position, mut velocity) = (s[0], s[1]);
        velocity += (a - 1.0) * FORCE + (3.0 * position).cos() * (-GRAVITY);
        velocity = velocity.clamp(-MAX_SPEED, MAX_SPEED);
        position += velocity;
        position = position.clamp(MIN_POSITION, MAX_POSITION);
        if position == MIN_POSITION && velocity < 0.0 {
            velocity = 0.0;
        }
        s[0] = position;
        s[1] = velocity;
        let terminated = position >= GOAL_POSITION && velocity >= GOAL_VELOCITY;
        Ok((-1.0, terminated))
    }

    fn observe(s: &[f64], obs: &mut [f32]) {
        obs[0] = s[0] as f32;
        obs[1] = s[1] as f32;
    }
}
