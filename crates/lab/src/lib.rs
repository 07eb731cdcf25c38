//! The experiments room of isorl: everything between a user's command and the library.
//!
//! - [`device`]: the one place a compute device is chosen.
//! - [`matrix_file`]: 2-D `.npy` / `.csv` files of embeddings, checked with clear errors.
//! - [`data`]: Fashion-MNIST and CIFAR-10 files, checked with clear errors.
//! - [`bench`]: timing benchmarks (`isorl bench ...`).
//! - [`toy`]: the toy linear-tracking study (`isorl toy ...`).
//! - [`shuffle`]: the shuffled-label classification study (`isorl shuffle-labels`).
//! - [`train`]: run configs and presets, training runs with their run folders, checkpoints,
//!   resume and evaluation (`isorl train`, `isorl eval`).
//! - [`output`], [`plot`]: atomic result files and shared plotting set-up.

pub mod bench;
pub mod data;
pub mod device;
pub mod html;
pub mod matrix_file;
pub mod output;
pub mod plot;
pub mod shuffle;
pub mod study;
pub mod toy;
pub mod train;
pub mod video;
