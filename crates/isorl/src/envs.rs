//! `isorl envs list` and `isorl envs bench`.

use anyhow::{anyhow, Result};
use isorl_envs::REGISTRY;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Every environment id with its observation shape and action space; `--set atari10` or
    /// `--set atari57` lists a game set with its random and human scores instead.
    List {
        /// A named Atari game set: atari10 or atari57.
        #[arg(long)]
        set: Option<String>,
    },
    /// Uniform random actions through the vector env: steps per second and episode statistics.
    Bench(BenchArgs),
    /// Play a MinAtar game in the terminal, one frame per key press; for an Atari id
    /// (`Breakout-v5`), run random actions and write the preprocessed frames as a PNG strip;
    /// for a MuJoCo task (`Hopper-v5`), random actions drawn from the side as a PNG strip.
    Play {
        /// A MinAtar id (MinAtar/Breakout, Breakout-MinAtar), an Atari id (Breakout-v5) or a
        /// MuJoCo task (Hopper-v5).
        env: String,
        /// Seed of the game.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Atari and MuJoCo: agent steps of random play to draw.
        #[arg(long, default_value_t = 32)]
        steps: usize,
        /// Atari and MuJoCo: the PNG to write (default `<ENV>-frames.png`).
        #[arg(long)]
        png: Option<std::path::PathBuf>,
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
    /// Thread pool: auto (chosen by measured step cost), serial, or pool (Atari games always
    /// step on the pool).
    #[arg(long, default_value = "auto", value_parser = ["auto", "serial", "pool"])]
    parallel: String,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// The games of a named set with their reference scores.
fn list_game_set(set: &str) -> Result<()> {
    use isorl_envs::atari::games;
    let ids = games::game_set(set)
        .ok_or_else(|| anyhow!("unknown game set '{set}'; the sets are atari10 and atari57"))?;
    println!(
        "{:<22} {:<20} {:>10} {:>10}",
        "id", "rom", "random", "human"
    );
    for id in ids {
        let g = games::game_of_id(&id).expect("a set lists known games");
        println!(
            "{:<22} {:<20} {:>10.1} {:>10.1}",
            id,
            format!("{}.bin", g.rom),
            g.random,
            g.human
        );
    }
    println!(
        "scores: Mnih et al. 2015 / Badia et al. 2020 (the DQN Zoo table); {}",
        if isorl_envs::atari::ENABLED {
            "this build runs them (feature atari)"
        } else {
            "this build lacks the `atari` feature: rebuild with `--features atari` to run them"
        }
    );
    Ok(())
}

pub fn run(cmd: Command) -> Result<()> {
    match cmd {
        Command::List { set: Some(set) } => list_game_set(&set)?,
        Command::List { set: None } => {
            println!("{:<18} {:<18} {:<28} ", "id", "observation", "action space");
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
            for task in isorl_envs::mujoco::TASKS {
                println!(
                    "{:<18} {:<18} {:<28} {}{}",
                    task.id,
                    format!("({})", task.obs_dim),
                    format!(
                        "Box({}, {}, ({}))",
                        -task.action_bound, task.action_bound, task.action_dim
                    ),
                    task.summary,
                    if isorl_envs::mujoco::ENABLED {
                        ""
                    } else {
                        "; needs the `mujoco` cargo feature"
                    }
                );
            }
            println!(
                "{:<18} {:<18} {:<28} Atari 2600 games with envpool's preprocessing; {}",
                "<Game>-v5",
                "(4, 84, 84)",
                "Discrete(minimal set)",
                if isorl_envs::atari::ENABLED {
                    "`isorl envs list --set atari57` lists them"
                } else {
                    "needs the `atari` cargo feature (ALE, GPL)"
                }
            );
        }
        Command::Play {
            env,
            seed,
            steps,
            png,
        } if isorl_envs::mujoco::task_of_id(&env).is_some() => {
            #[cfg(feature = "mujoco")]
            crate::play::mujoco_strip(&env, seed, steps, png)?;
            #[cfg(not(feature = "mujoco"))]
            {
                let _ = (seed, steps, png);
                return Err(anyhow!(isorl_envs::EnvError::MujocoDisabled { id: env }));
            }
        }
        Command::Play { env, seed, .. } if !isorl_envs::atari::games::looks_atari(&env) => {
            crate::play::run(&env, seed)?
        }
        Command::Play {
            env,
            seed,
            steps,
            png,
        } => crate::play::atari_strip(&env, seed, steps, png)?,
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
                let frames = match r.emulated_frames_per_second {
                    Some(all) => format!(
                        " ({:.0} frames/s; {all:.0} emulated frames/s with no-op starts and resets)",
                        r.frames_per_second
                    ),
                    None => String::new(),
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
