//! CartPole-v1 (Barto, Sutton & Anderson 1983) as Gymnasium integrates it: Euler steps of
//! 0.02 s, reward 1 on every step including the terminating one.

use rand::rngs::Xoshiro256PlusPlus as SmallRng;

use super::{uniform, Dynamics};
use crate::env::{check_discrete, Action};
use crate::error::EnvError;
use crate::space::Space;

const GRAVITY: f64 = 9.8;
const MASS_CART: f64 = 1.0;
const MASS_POLE: f64 = 0.1;
const TOTAL_MASS: f64 = MASS_CART + MASS_POLE;
const HALF_LENGTH: f64 = 0.5;
const POLE_MASS_LENGTH: f64 = MASS_POLE * HALF_LENGTH;
const FORCE: f64 = 10.0;
const TAU: f64 = 0.02;
const THETA_LIMIT: f64 = 12.0 * 2.0 * std::f64::consts::PI / 360.0;
const X_LIMIT: f64 = 2.4;

/// State `[x, ẋ, θ, θ̇]`; actions 0 (push left) and 1 (push right).
#[derive(Debug, Clone, Default)]
pub struct CartPole;

impl Dynamics for CartPole {
    const ID: &'static str = "CartPole-v1";
    const MAX_STEPS: usize = 500;
    const STATE: usize = 4;

    fn observation_space() -> Space {
        let high = [
            X_LIMIT * 2.0,
            f32::MAX as f64,
            THETA_LIMIT * 2.0,
            f32::MAX as f64,
        ]
        .map(|x| x as f32);
        Space::bounded_box(high.iter().map(|x| -x).collect(), high.to_vec())
    }

    fn action_space() -> Space {
        Space::Discrete(2)
    }

    fn initial_state(rng: &mut SmallRng, state: &mut [f64]) {
        for s in state.iter_mut() {
            *s = uniform(rng, -0.05, 0.05);
        }
    }

    fn advance(&self, s: &mut [f64], action: Action<'_>) -> Result<(f64, bool), EnvError> {
        let a = check_discrete(action, 2)?;
        let (x, x_dot, theta, theta_dot) = (s[0], s[1], s[2], s[3]);
        let force = if a == 1 { FORCE } else { -FORCE };
        let (sin, cos) = theta.sin_cos();
        // Operation order as Gymnasium's, so the f64 rounding (and a long trajectory) agrees.
        let temp = (force + POLE_MASS_LENGTH * (theta_dot * theta_dot) * sin) / TOTAL_MASS;
        let theta_acc = (GRAVITY * sin - cos * temp)
            / (HALF_LENGTH * (4.0 / 3.0 - MASS_POLE * (cos * cos) / TOTAL_MASS));
        let x_acc = temp - POLE_MASS_LENGTH * theta_acc * cos / TOTAL_MASS;
        s[0] = x + TAU * x_dot;
        s[1] = x_dot + TAU * x_acc;
        s[2] = theta + TAU * theta_dot;
        s[3] = theta_dot + TAU * theta_acc;
        let terminated =
            s[0] < -X_LIMIT || s[0] > X_LIMIT || s[2] < -THETA_LIMIT || s[2] > THETA_LIMIT;
        Ok((1.0, terminated))
    }

    fn observe(state: &[f64], obs: &mut [f32]) {
        for (o, s) in obs.iter_mut().zip(state) {
            *o = *s as f32;
        }
    }
}
