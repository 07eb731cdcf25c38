//! `isorl`: the command line as a library. Thin: it parses arguments and dispatches to
//! `isorl-lab`. The binary (main.rs) and the Python package's `python -m isorl` and
//! `isorl.train` (crates/python) both run commands through [`execute`].

pub mod bench;
pub mod diagnose;
pub mod envs;
pub mod landscape;
pub mod play;
pub mod shuffle;
pub mod study;
pub mod toy;
pub mod train;

use std::path::PathBuf;

use clap::{Parser, Subcommand};

/// Stable deep reinforcement learning through isotropic Gaussian representations (SIGReg).
#[derive(Parser)]
#[command(name = "isorl", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
    /// Worker threads for training, studies and benchmarks [default: $RAYON_NUM_THREADS, or
    /// every core]. Results do not depend on it: the fast path cuts batches into fixed chunks
    /// and reduces them in a fixed order.
    #[arg(long, global = true, value_name = "N")]
    pub threads: Option<usize>,
}

/// The pool every command runs on: `--threads`, else `RAYON_NUM_THREADS`, else every core.
/// The command runs inside it, so parallel loops start on a worker (with one thread they run
/// inline, with no hand-off).
fn thread_pool(threads: Option<usize>) -> anyhow::Result<rayon::ThreadPool> {
    let from_env = std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|v| v.trim().parse::<usize>().ok())
        .filter(|&n| n > 0);
    let n = match threads {
        Some(0) => anyhow::bail!("--threads 0: must be at least 1"),
        Some(n) if n > 1024 => anyhow::bail!("--threads {n}: at most 1024"),
        Some(n) => n,
        None => {
            from_env.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, usize::from))
        }
    };
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .map_err(|e| anyhow::anyhow!("cannot start {n} worker threads: {e}"))
}

#[derive(Subcommand)]
pub enum Command {
    /// Measure how far a batch of embeddings is from an isotropic Gaussian, and how collapsed
    /// it is: SIGReg, ranks, spectrum, conditioning, dormancy.
    Diagnose(diagnose::Args),
    /// Environments: list them, benchmark them.
    #[command(subcommand)]
    Envs(envs::Command),
    /// Time parts of isorl on this machine.
    #[command(subcommand)]
    Bench(bench::Command),
    /// Train an agent (PQN or PPO) with or without SIGReg into a run folder: metrics, TensorBoard
    /// events, checkpoints, summary. `--resume DIR` continues a run.
    Train(train::TrainArgs),
    /// Run the greedy policy of a run's checkpoint and report its return.
    Eval(train::EvalArgs),
    /// The task loss's Hessian at a run's checkpoint: λ_max, λ_min, condition number, trace.
    Landscape(landscape::Args),
    /// Draw the learning curves (return, SIGReg, feature rank, dormant %, task and regularizer
    /// gradient norms, churn) of run folders.
    Plot(train::PlotArgs),
    /// The shuffled-label classification study: labels re-drawn every phase, baseline vs
    /// SIGReg; per-epoch accuracy, SIGReg, rank, dormancy; table.md, summary.json, a figure.
    ShuffleLabels(shuffle::Args),
    /// The paper's toy linear-tracking study (SGD under Gaussian / Laplace features).
    #[command(subcommand)]
    Toy(toy::Command),
    /// Studies: grids of runs (games × seeds × methods) from one study file, run here or on
    /// a Slurm cluster, summarised into the paper's tables and aggregate statistics.
    #[command(subcommand)]
    Study(study::Command),
}

/// Runs a parsed command line on its worker pool (`--threads`), with faer sequential. Returns the
/// run folder a `train` command wrote (`None` for the other commands and `--dry-run`).
pub fn execute(cli: Cli) -> anyhow::Result<Option<PathBuf>> {
    in_pool(cli.threads, || run(cli.command))
}

/// Runs `f` as every command runs: on the worker pool of `threads` (`--threads`), with faer
/// sequential.
pub fn in_pool<T: Send>(
    threads: Option<usize>,
    f: impl FnOnce() -> anyhow::Result<T> + Send,
) -> anyhow::Result<T> {
    // faer's own automatic parallelism (its operators and decompositions: the diagnostics'
    // Gram matrices and eigenvalues) splits work by the thread count, which would make those
    // numbers depend on `--threads`; isorl parallelises over its own fixed chunks instead.
    faer::set_global_parallelism(faer::Par::Seq);
    thread_pool(threads).and_then(|pool| pool.install(f))
}

fn run(command: Command) -> anyhow::Result<Option<PathBuf>> {
    let none = |r: anyhow::Result<()>| r.map(|()| None);
    match command {
        Command::Diagnose(args) => none(diagnose::run(args)),
        Command::Envs(cmd) => none(envs::run(cmd)),
        Command::Bench(cmd) => none(bench::run(cmd)),
        Command::Toy(cmd) => none(toy::run(cmd)),
        Command::ShuffleLabels(args) => none(shuffle::run(args)),
        Command::Train(args) => train::run_train(args),
        Command::Eval(args) => none(train::run_eval(args)),
        Command::Landscape(args) => none(landscape::run(args)),
        Command::Plot(args) => none(train::run_plot(args)),
        Command::Study(cmd) => none(study::run(cmd)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    fn parse(args: &str) -> Result<Cli, clap::Error> {
        Cli::try_parse_from(std::iter::once("isorl").chain(args.split_whitespace()))
    }

    /// List flags take the form their help shows as the default ("1 10 100"), commas, or both.
    #[test]
    fn list_flags_accept_spaces_and_commas() {
        for args in [
            "toy tracking --dims 2 8 --kappas 1,10 100 --seeds 3",
            "toy tracking --dims 2,8 --kappas 1 10 100 --seeds 3",
        ] {
            let Command::Toy(toy::Command::Tracking(a)) = parse(args).unwrap().command else {
                panic!("{args}: not toy tracking");
            };
            assert_eq!(a.dims, [2, 8], "{args}");
            assert_eq!(a.kappas, [1.0, 10.0, 100.0], "{args}");
            assert_eq!(a.seeds, [3], "{args}");
        }
        let Command::Bench(bench::Command::Learning(a)) =
            parse("bench learning --sigreg 0 0.2,1 --seeds 1 2")
                .unwrap()
                .command
        else {
            panic!("not bench learning");
        };
        assert_eq!(a.sigreg, [0.0, 0.2, 1.0]);
        assert_eq!(a.seeds, [1, 2]);
        assert!(parse("toy tracking --dims 2 x").is_err());
    }

    #[test]
    fn every_command_has_help() {
        Cli::command().debug_assert();
    }

    /// `isorl train --help` names every shipped preset (the list is written by hand).
    #[test]
    fn train_help_names_every_preset() {
        let mut cmd = Cli::command();
        let help = cmd
            .find_subcommand_mut("train")
            .unwrap()
            .render_long_help()
            .to_string();
        for name in isorl_lab::train::config::preset_names() {
            assert!(help.contains(name), "train --help does not name {name}");
        }
    }
}
