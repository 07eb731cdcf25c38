//! `isorl envs list` and `isorl envs bench`.

use anyhow::{anyhow, Result};
use isorl_envs::REGISTRY;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Every environment id with its observation shape and action space.
    List,
    /// Uniform random actions through the vector env: steps per second and episode statistics.
    Bench(BenchArgs),
    /// Play a MinAtar game in the terminal, one frame per key press.
    Play {
        /// A MinAtar id, e.g. MinAtar/Breakout or Breakout-MinAtar.
        env: String,
        /// Seed of the game.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
}

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Environment id (see `isorl envs list`).
    env: String,
    /// Environments stepped together.
    #[arg(long, default_value_t = 128)]
    num_envs: usize,
    /// Total environment steps.
    #[arg(long, default_value_t = 1_000_000)]
    steps: usize,
    /// Seed of the environments and of the random actions.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Thread pool: auto (chosen by measured step cost), serial, or pool.
    #[arg(long, default_value = "auto", value_parser = ["auto", "serial", "pool"])]
    parallel: String,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn run(cmd: Command) -> Result<()> {
    match cmd {
        Command::List => {
            println!(
                "{:<18} {:<18} {:<28} {}",
                "id", "observation", "action space", ""
            );
            for spec in REGISTRY {
                let env = (spec.make)();
                let shape: Vec<String> = env
                    .observation_space()
                    .shape()
                    .iter()
                    .map(|d| d.to_string())
                    .collect();
                println!(
                    "{:<18} {:<18} {:<28} {}",
                    spec.id,
                    format!("({})", shape.join(", ")),
                    env.action_space().to_string(),
                    spec.summary
                );
            }
        }
        Command::Play { env, seed } => crate::play::run(&env, seed)?,
        Command::Bench(a) => {
            let parallel = match a.parallel.as_str() {
                "serial" => Some(isorl_envs::Parallelism::From(usize::MAX)),
                "pool" => Some(isorl_envs::Parallelism::From(1)),
                _ => None,
            };
            let r = isorl_lab::bench::envs(&a.env, a.num_envs, a.steps, a.seed, parallel)
                .map_err(|e| anyhow!(e))?;
            if a.json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                let frames = if r.frames_per_second != r.steps_per_second {
                    format!(" ({:.0} frames/s)", r.frames_per_second)
                } else {
                    String::new()
                };
                println!(
                    "{}: {} envs, {} steps, {:.0} steps/s{frames}; {} episodes, mean return {:.2}, mean length {:.1}",
                    r.env, r.num_envs, r.steps, r.steps_per_second, r.episodes, r.mean_return, r.mean_length
                );
            }
        }
    }
    Ok(())
}
