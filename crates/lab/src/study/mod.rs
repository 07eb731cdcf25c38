//! Studies (`isorl study`): grids of runs — games × seeds × methods — run locally or as a
//! Slurm job array from one study file, and summarised into the paper's tables and
//! aggregate statistics.
//!
//! - [`spec`]: the study file and its cells;
//! - [`folder`]: the study folder, each cell's state, and running one cell;
//! - [`local`] and [`slurm`]: running the cells here or on a cluster;
//! - [`report`], [`stats`] and [`figures`]: tables, IQM and friends with bootstrap
//!   intervals, and figures, from the run folders alone.

pub mod bench;
pub mod figures;
pub mod folder;
pub mod local;
pub mod report;
pub mod slurm;
pub mod spec;
pub mod stats;
