//! Typed errors of the agents.

use isorl_envs::EnvError;
use isorl_geometry::GeometryError;
use thiserror::Error;

/// What can stop an agent.
#[derive(Debug, Error)]
pub enum AgentError {
    /// A configuration value that cannot work; the message names the key.
    #[error("{0}")]
    Config(String),
    /// The environment refused a step.
    #[error("environment: {0}")]
    Env(#[from] EnvError),
    /// A diagnostic could not be computed.
    #[error("diagnostics: {0}")]
    Geometry(GeometryError),
    /// Training diverged: a loss or gradient stopped being a finite number. The update that
    /// produced it was not applied.
    #[error(
        "training diverged: the {what} is {value} at gradient step {grad_step} \
         (after {env_steps} environment steps); the parameters are those before this step"
    )]
    NonFinite {
        /// Which quantity.
        what: &'static str,
        /// Its value (NaN or ±inf).
        value: f64,
        /// The gradient step it happened at.
        grad_step: u64,
        /// Environment steps collected by then.
        env_steps: u64,
    },
}
