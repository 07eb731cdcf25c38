//! Networks, optimizers and agents. An agent takes a config and a vector environment and
//! reports through an observer; it never prints or writes files (that is `lab`'s job).
//!
//! - [`nets`]: the trunk MLP whose output is the embedding the regularizers act on.

pub mod nets;
