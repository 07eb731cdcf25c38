//! `isorl`: the command line. Thin: it parses arguments and dispatches to `isorl-lab`.

mod bench;
mod diagnose;
mod envs;
mod play;
mod shuffle;
mod toy;
mod train;

use clap::{Parser, Subcommand};

/// Stable deep reinforcement learning through isotropic Gaussian representations (SIGReg).
#[derive(Parser)]
#[command(name = "isorl", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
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
    /// Draw the learning curves (return, SIGReg, feature rank, dormant %) of run folders.
    Plot(train::PlotArgs),
    /// The shuffled-label classification study: labels re-drawn every phase, baseline vs
    /// SIGReg; per-epoch accuracy, SIGReg, rank, dormancy; table.md, summary.json, a figure.
    ShuffleLabels(shuffle::Args),
    /// The paper's toy linear-tracking study (SGD under Gaussian / Laplace features).
    #[command(subcommand)]
    Toy(toy::Command),
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Diagnose(args) => diagnose::run(args),
        Command::Envs(cmd) => envs::run(cmd),
        Command::Bench(cmd) => bench::run(cmd),
        Command::Toy(cmd) => toy::run(cmd),
        Command::ShuffleLabels(args) => shuffle::run(args),
        Command::Train(args) => train::run_train(args),
        Command::Eval(args) => train::run_eval(args),
        Command::Plot(args) => train::run_plot(args),
    };
    if let Err(e) = result {
        eprintln!("error: {}", isorl_lab::output::printable(&format!("{e:#}")));
        std::process::exit(1);
    }
}
