//! Acrobot-v1 (Sutton 1996, "book" dynamics) as Gymnasium integrates it: one RK4 step of
//! 0.2 s per action, angles wrapped to [−π, π], velocities clipped, reward −1 until the tip
//! swings above the bar.

use std::f64::consts::PI;

use rand::rngs::Xoshiro256PlusPlus as SmallRng;

use super::{uniform, Dynamics};
use crate::env::{check_discrete, Action};
use crate::error::EnvError;
use crate::space::Space;

const DT: f64 = 0.2;
const L1: f64 = 1.0;
const M1: f64 = 1.0;
const M2: f64 = 1.0;
const LC1: f64 = 0.5;
const LC2: f64 = 0.5;
const I1: f64 = 1.0;
const I2: f64 = 1.0;
const G: f64 = 9.8;
const MAX_VEL_1: f64 = 4.0 * PI;
const MAX_VEL_2: f64 = 9.0 * PI;
const TORQUES: [f64; 3] = [-1.0, 0.0, 1.0];

/// State `[θ1, θ2, θ̇1, θ̇2]`; actions 0, 1, 2 apply torque −1, 0, +1 on the joint.
#[derive(Debug, Clone, Default)]
pub struct Acrobot;

/// Time derivative of `[θ1, θ2, θ̇1, θ̇2]` under torque `a`.
fn derivatives(s: [f64; 4], a: f64) -> [f64; 4] {
    let [t1, t2, dt1, dt2] = s;
    let d1 = M1 * (LC1 * LC1) + M2 * (L1 * L1 + LC2 * LC2 + 2.0 * L1 * LC2 * t2.cos()) + I1 + I2;
    let d2 = M2 * (LC2 * LC2 + L1 * LC2 * t2.cos()) + I2;
    let phi2 = M2 * LC2 * G * (t1 + t2 - PI / 2.0).cos();
    // Operation order as Gymnasium's (`x**2` before the product), so rounding agrees.
    let phi1 = -M2 * L1 * LC2 * (dt2 * dt2) * t2.sin() - 2.0 * M2 * L1 * LC2 * dt2 * dt1 * t2.sin()
        + (M1 * LC1 + M2 * L1) * G * (t1 - PI / 2.0).cos()
        + phi2;
    let ddt2 = (a + d2 / d1 * phi1 - M2 * L1 * LC2 * (dt1 * dt1) * t2.sin() - phi2)
        / (M2 * (LC2 * LC2) + I2 - d2 * d2 / d1);
    let ddt1 = -(d2 * ddt2 + phi1) / d1;
    [dt1, dt2, ddt1, ddt2]
}

fn add(y: [f64; 4], k: [f64; 4], h: f64) -> [f64; 4] {
    [
        y[0] + h * k[0],
        y[1] + h * k[1],
        y[2] + h * k[2],
        y[3] + h * k[3],
    ]
}

/// Wraps `x` into `[lo, hi]` by whole periods, as Gymnasium's `wrap`.
fn wrap(mut x: f64, lo: f64, hi: f64) -> f64 {
    if !x.is_finite() {
        return x;
    }
    let diff = hi - lo;
    // Gymnasium's loops below, one subtraction at a time, are what a reachable angle gets
    // (bit for bit); an angle far outside (a state loaded from elsewhere) is reduced first,
    // or the loops would run for hours.
    if (x - lo).abs() > 1e3 * diff {
        x = lo + (x - lo).rem_euclid(diff);
    }
    while x > hi {
        x -= diff;
    }
    while x < lo {
        x += diff;
    }
    x
}

impl Dynamics for Acrobot {
    const ID: &'static str = "Acrobot-v1";
    const MAX_STEPS: usize = 500;
    const STATE: usize = 4;

    fn observation_space() -> Space {
        let high = vec![1.0, 1.0, 1.0, 1.0, MAX_VEL_1 as f32, MAX_VEL_2 as f32];
        Space::bounded_box(high.iter().map(|x| -x).collect(), high)
    }

    fn action_space() -> Space {
        Space::Discrete(3)
    }

    fn initial_state(rng: &mut SmallRng, state: &mut [f64]) {
        for s in state.iter_mut() {
            *s = uniform(rng, -0.1, 0.1);
        }
    }

    fn advance(&self, s: &mut [f64], action: Action<'_>) -> Result<(f64, bool), EnvError> {
        let torque = TORQUES[check_discrete(action, 3)?];
        let y0 = [s[0], s[1], s[2], s[3]];
        let k1 = derivatives(y0, torque);
        let k2 = derivatives(add(y0, k1, DT / 2.0), torque);
        let k3 = derivatives(add(y0, k2, DT / 2.0), torque);
        let k4 = derivatives(add(y0, k3, DT), torque);
        for i in 0..4 {
            s[i] = y0[i] + DT / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        s[0] = wrap(s[0], -PI, PI);
        s[1] = wrap(s[1], -PI, PI);
        s[2] = s[2].clamp(-MAX_VEL_1, MAX_VEL_1);
        s[3] = s[3].clamp(-MAX_VEL_2, MAX_VEL_2);
        let terminated = -s[0].cos() - (s[1] + s[0]).cos() > 1.0;
        Ok((if terminated { 0.0 } else { -1.0 }, terminated))
    }

    fn observe(s: &[f64], obs: &mut [f32]) {
        let v = [s[0].cos(), s[0].sin(), s[1].cos(), s[1].sin(), s[2], s[3]];
        for (o, x) in obs.iter_mut().zip(v) {
            *o = x as f32;
        }
    }
}
