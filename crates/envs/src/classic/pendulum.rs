//! Pendulum-v1 as Gymnasium steps it: continuous torque in [−2, 2] (clipped), reward
//! −(θ² + 0.1 θ̇² + 0.001 u²) with θ normalised to [−π, π), never terminates.

use std::f64::consts::PI;

use rand::rngs::Xoshiro256PlusPlus as SmallRng;

use super::{uniform, Dynamics};
use crate::env::Action;
use crate::error::EnvError;
use crate::space::Space;

const MAX_SPEED: f64 = 8.0;
const MAX_TORQUE: f64 = 2.0;
const DT: f64 = 0.05;
const G: f64 = 10.0;
const M: f64 = 1.0;
const L: f64 = 1.0;

/// State `[θ, θ̇]`; action a one-element torque.
#[derive(Debug, Clone, Default)]
pub struct Pendulum;

/// `((x + π) mod 2π) − π` with a floor modulo, as Python's `%`.
fn angle_normalize(x: f64) -> f64 {
    (x + PI).rem_euclid(2.0 * PI) - PI
}

impl Dynamics for Pendulum {
    const ID: &'static str = "Pendulum-v1";
    const MAX_STEPS: usize = 200;
    const STATE: usize = 2;

    fn observation_space() -> Space {
        Space::bounded_box(
            vec![-1.0, -1.0, -MAX_SPEED as f32],
            vec![1.0, 1.0, MAX_SPEED as f32],
        )
    }

    fn action_space() -> Space {
        Space::bounded_box(vec![-MAX_TORQUE as f32], vec![MAX_TORQUE as f32])
    }

    fn initial_state(rng: &mut SmallRng, state: &mut [f64]) {
        state[0] = uniform(rng, -PI, PI);
        state[1] = uniform(rng, -1.0, 1.0);
    }

    fn advance(&self, s: &mut [f64], action: Action<'_>) -> Result<(f64, bool), EnvError> {
        let u = match action {
            Action::Continuous([u]) if u.is_finite() => (*u as f64).clamp(-MAX_TORQUE, MAX_TORQUE),
            other => {
                return Err(EnvError::InvalidAction {
                    action: format!("{other:?}"),
                    space: "Box(-2, 2, (1))".into(),
                    env_index: None,
                });
            }
        };
        let (th, thdot) = (s[0], s[1]);
        let cost = angle_normalize(th).powi(2) + 0.1 * thdot * thdot + 0.001 * u * u;
        let new_thdot = (thdot + (3.0 * G / (2.0 * L) * th.sin() + 3.0 / (M * L * L) * u) * DT)
            .clamp(-MAX_SPEED, MAX_SPEED);
        s[0] = th + new_thdot * DT;
        s[1] = new_thdot;
        Ok((-cost, false))
    }

    fn observe(s: &[f64], obs: &mut [f32]) {
        obs[0] = s[0].cos() as f32;
        obs[1] = s[0].sin() as f32;
        obs[2] = s[1] as f32;
    }
}
