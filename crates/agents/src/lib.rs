//! Networks, optimizers and agents. An agent takes a config and a vector environment, and
//! returns what happened from each call; it never prints or writes files (that is `lab`'s job).
//!
//! - [`spec`]: the one description of a Q or policy network (its layers, inits and
//!   parameter names), which both engines build from.
//! - [`nets`]: the trunk MLP and the orthogonal-init Linear.
//! - [`encoders`]: observation encoders (MinAtar conv, Atari CNN) and input preparation.
//! - [`torso`]: encoder → trunk, whose output is the embedding the regularizers act on, and
//!   the Q-network on top of it.
//! - `layers` (crate-private): the CPU fast path's layer library, each layer's forward and
//!   backward once (Dense block, convolution patches, LayerNorm, GroupNorm, max-pool,
//!   Dropout2d).
//! - [`host_net`]: the fast path's Q-networks built from those layers (classic control,
//!   MinAtar, the Nature CNN of [`host_conv`]), several times faster than autodiff on them.
//! - [`host_regularizer`]: every regularizer on that path, with its analytic gradient.
//! - [`classifier`]: the image classifier of the shuffled-label study (conv stack, LayerNorm
//!   MLP trunk, linear head) on a flat parameter vector, on the fast path or on burn
//!   ([`classifier::BurnClassifier`]).
//! - [`params`]: a module's parameters as one flat host vector, and back.
//! - [`optim`]: Adam, RAdam (PyTorch semantics) and global-norm clipping on flat vectors.
//! - [`agent`]: the [`Agent`] trait the training runner drives, and what PQN and PPO share
//!   (counters, the representation report).
//! - [`trainable`]: the [`trainable::TrainableNet`] interface PQN, PPO and the classifier train
//!   through, on the fast path or on burn.
//! - [`pqn`]: the PQN agent (docs/algorithms.md §4).
//! - [`ppo`]: the PPO agent (docs/algorithms.md §4), discrete and continuous actions.

pub mod agent;
pub mod chunks;
pub mod classifier;
pub mod encoders;
pub mod error;
pub mod host_conv;
mod host_head;
mod host_hvp;
pub mod host_net;
mod host_ops;
pub mod host_regularizer;
pub mod landscape;
mod layers;
pub mod nets;
pub mod optim;
pub mod params;
pub mod ppo;
pub mod pqn;
mod rollout_obs;
pub mod spec;
pub mod torso;
pub mod trainable;

pub use agent::Agent;
pub use error::AgentError;
pub use ppo::{Ppo, PpoConfig};
pub use pqn::{Pqn, PqnConfig};
pub use torso::{NetworkConfig, QNetwork};
