//! Continuous control on the real MuJoCo engine: Gymnasium 1.4's v5 locomotion tasks
//! (`HalfCheetah-v5`, `Hopper-v5`, `Walker2d-v5`, `Ant-v5`, `Humanoid-v5`).
//!
//! - [`task`]: each task's constants (model file, frame skip, reset noise, reward weights,
//!   health rule), always compiled, so `isorl envs list` shows the tasks in every build.
//! - [`assets`]: where Gymnasium's model XMLs are (none are committed).
//! - `engine` (cargo feature `mujoco`): [`MujocoEnv`], the tasks on MuJoCo 3.17.0 through the
//!   `mujoco-rs` crate, linked against the `libmujoco.so` that PyPI's `mujoco==3.17.0` wheel
//!   ships (`scripts/mujoco-lib` makes the link folder; README, "MuJoCo"); [`render`]'s side
//!   view draws its state without OpenGL.
//!
//! Observations, rewards, termination and the 1000-step truncation follow the Python tasks
//! exactly; the reset noise has their distribution but isorl's generator, so oracle tests put
//! both in one state with `set_state` (as Gymnasium's `MujocoEnv.set_state`).

pub mod assets;
#[cfg(feature = "mujoco")]
mod engine;
#[cfg(feature = "mujoco")]
pub mod render;
pub mod task;

#[cfg(feature = "mujoco")]
pub use engine::MujocoEnv;
pub use task::{task_of_id, Task, TaskSpec, MAX_EPISODE_STEPS, TASKS};

use crate::env::Env;
use crate::error::EnvError;

/// Whether this build runs the engine (the `mujoco` cargo feature).
pub const ENABLED: bool = cfg!(feature = "mujoco");

/// Makes the task `id` (one of [`TASKS`]); `None` when `id` is no MuJoCo task.
pub fn make_env(id: &str) -> Option<Result<Box<dyn Env>, EnvError>> {
    let spec = task_of_id(id)?;
    #[cfg(feature = "mujoco")]
    {
        Some(MujocoEnv::new(spec).map(|e| Box::new(e) as Box<dyn Env>))
    }
    #[cfg(not(feature = "mujoco"))]
    {
        Some(Err(EnvError::MujocoDisabled {
            id: spec.id.to_string(),
        }))
    }
}
