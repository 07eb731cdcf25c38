//! Classic control with Gymnasium's dynamics, limits and time limits (gymnasium 1.x):
//! `CartPole-v1` (500 steps), `Acrobot-v1` (500), `MountainCar-v0` (200), `Pendulum-v1` (200).
//!
//! Each task is a [`Dynamics`] (pure physics on an `f64` state, as Gymnasium computes it);
//! [`Classic`] adds what every task shares: the seeded generator, the time limit and the
//! reset discipline. Observations are the `f32` cast of what Gymnasium returns.

mod acrobot;
mod cartpole;
mod mountain_car;
mod pendulum;

pub use acrobot::Acrobot;
pub use cartpole::CartPole;
pub use mountain_car::MountainCar;
pub use pendulum::Pendulum;

use rand::rngs::Xoshiro256PlusPlus as SmallRng;
use rand::SeedableRng;

use crate::env::{Action, Env, Step};
use crate::error::EnvError;
use crate::space::Space;

/// The physics of one classic-control task.
pub trait Dynamics: Send + Clone {
    /// Registered id.
    const ID: &'static str;
    /// Gymnasium's `max_episode_steps`.
    const MAX_STEPS: usize;
    /// Length of the physical state.
    const STATE: usize;
    /// Observation space.
    fn observation_space() -> Space;
    /// Action space.
    fn action_space() -> Space;
    /// A fresh initial state, drawn as Gymnasium draws it (same distribution; the generator
    /// differs from NumPy's).
    fn initial_state(rng: &mut SmallRng, state: &mut [f64]);
    /// Applies a checked action: returns (reward, terminated).
    fn advance(&self, state: &mut [f64], action: Action<'_>) -> Result<(f64, bool), EnvError>;
    /// Writes the observation of `state`.
    fn observe(state: &[f64], obs: &mut [f32]);
}

/// A classic-control task with its generator and time limit.
#[derive(Clone)]
pub struct Classic<D: Dynamics> {
    dynamics: D,
    rng: SmallRng,
    state: Vec<f64>,
    elapsed: usize,
    needs_reset: bool,
    max_steps: usize,
}

impl<D: Dynamics> Classic<D> {
    /// The task with Gymnasium's time limit; the generator starts from seed 0 until a
    /// `reset(Some(seed))`, so runs are reproducible by default.
    pub fn new(dynamics: D) -> Self {
        Self {
            dynamics,
            rng: SmallRng::seed_from_u64(0),
            state: vec![0.0; D::STATE],
            elapsed: 0,
            needs_reset: true,
            max_steps: D::MAX_STEPS,
        }
    }

    /// Overrides the time limit (steps before `truncated`).
    pub fn with_max_steps(mut self, steps: usize) -> Self {
        self.max_steps = steps;
        self
    }

    /// The physical state (as Gymnasium's `env.unwrapped.state`).
    pub fn state(&self) -> &[f64] {
        &self.state
    }

    /// Puts the task in a given state and starts a new episode from it (for oracle tests and
    /// for replaying a trajectory).
    pub fn set_state(&mut self, state: &[f64], obs: &mut [f32]) {
        assert_eq!(
            state.len(),
            D::STATE,
            "{} has a state of length {}",
            D::ID,
            D::STATE
        );
        self.state.copy_from_slice(state);
        self.elapsed = 0;
        self.needs_reset = false;
        D::observe(&self.state, obs);
    }
}

impl<D: Dynamics> Env for Classic<D> {
    fn id(&self) -> &str {
        D::ID
    }

    fn save_state(&self) -> serde_json::Value {
        serde_json::json!({
            "rng": self.rng,
            "state": self.state,
            "elapsed": self.elapsed,
            "needs_reset": self.needs_reset,
        })
    }

    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), EnvError> {
        #[derive(serde::Deserialize)]
        struct Saved {
            rng: SmallRng,
            state: Vec<f64>,
            elapsed: usize,
            needs_reset: bool,
        }
        let bad = |reason: String| EnvError::BadState {
            id: D::ID.to_string(),
            reason,
        };
        let saved: Saved = serde_json::from_value(state.clone()).map_err(|e| bad(e.to_string()))?;
        if saved.state.len() != D::STATE {
            return Err(bad(format!(
                "{} state variables, expected {}",
                saved.state.len(),
                D::STATE
            )));
        }
        // Physical states of these tasks stay far inside this; anything else would not be a
        // state the dynamics can reach (and an infinite angle never wraps).
        if let Some(x) = saved
            .state
            .iter()
            .find(|x| !(x.is_finite() && x.abs() <= 1e6))
        {
            return Err(bad(format!(
                "state variable {x} is not a finite number within ±1e6"
            )));
        }
        self.rng = saved.rng;
        self.state = saved.state;
        self.elapsed = saved.elapsed;
        self.needs_reset = saved.needs_reset;
        Ok(())
    }

    fn observation_space(&self) -> Space {
        D::observation_space()
    }

    fn action_space(&self) -> Space {
        D::action_space()
    }

    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) {
        if let Some(seed) = seed {
            self.rng = SmallRng::seed_from_u64(seed);
        }
        D::initial_state(&mut self.rng, &mut self.state);
        self.elapsed = 0;
        self.needs_reset = false;
        D::observe(&self.state, obs);
    }

    fn step(&mut self, action: Action<'_>, obs: &mut [f32]) -> Result<Step, EnvError> {
        if self.needs_reset {
            return Err(EnvError::NeedsReset { env_index: None });
        }
        let (reward, terminated) = self.dynamics.advance(&mut self.state, action)?;
        self.elapsed += 1;
        let truncated = self.elapsed >= self.max_steps;
        self.needs_reset = terminated || truncated;
        D::observe(&self.state, obs);
        Ok(Step {
            reward,
            terminated,
            truncated,
        })
    }
}

/// Uniform draw in `[low, high)`.
fn uniform(rng: &mut SmallRng, low: f64, high: f64) -> f64 {
    use rand::RngExt;
    low + (high - low) * rng.random::<f64>()
}

#[cfg(test)]
mod tests {
    use crate::{make, Action};

    /// A checkpoint's state once made Acrobot's angle wrap loop forever (an infinite or
    /// 1e308 angle never comes back into [−π, π]); such states are refused on load.
    #[test]
    fn states_no_dynamics_can_reach_are_refused_on_load() {
        for id in ["Acrobot-v1", "CartPole-v1", "MountainCar-v0", "Pendulum-v1"] {
            let mut env = make(id).unwrap();
            let mut obs = vec![0.0f32; env.observation_space().flat_size()];
            env.reset(Some(1), &mut obs);
            let mut state = env.save_state();
            state["state"][0] = serde_json::json!(1e308);
            let err = env.load_state(&state).unwrap_err().to_string();
            assert!(err.contains("within ±1e6"), "{id}: {err}");
            state["state"][0] = serde_json::json!(0.01);
            env.load_state(&state).unwrap();
            let torque = [0.5f32];
            let action = if id == "Pendulum-v1" {
                Action::Continuous(&torque)
            } else {
                Action::Discrete(1)
            };
            env.step(action, &mut obs).unwrap();
        }
    }

    /// Velocities of 1e6 blow Acrobot's next angles up to ~1e11; they are wrapped at once,
    /// not one period at a time.
    #[test]
    fn acrobot_steps_from_an_extreme_loaded_state_in_bounded_time() {
        let mut env = make("Acrobot-v1").unwrap();
        let mut obs = vec![0.0f32; env.observation_space().flat_size()];
        env.reset(Some(1), &mut obs);
        let mut state = env.save_state();
        state["state"] = serde_json::json!([5e5, -5e5, 1e6, -1e6]);
        env.load_state(&state).unwrap();
        let t = std::time::Instant::now();
        for _ in 0..20 {
            if env.step(Action::Discrete(2), &mut obs).unwrap().terminated {
                break;
            }
        }
        assert!(t.elapsed().as_secs() < 5, "{:?}", t.elapsed());
    }
}
