//! `isorl train` and `isorl eval`: train an agent into a run folder, continue one, and run
//! the greedy policy of a checkpoint.

use std::path::PathBuf;

use anyhow::{anyhow, Result};
use isorl_lab::train::{self, runner, ConfigSource, Overrides, Verbosity};

#[derive(clap::Args)]
pub struct TrainArgs {
    /// A shipped preset: pqn-cartpole, pqn-minatar, pqn-minatar-paper, pqn-atari, ppo-cartpole,
    /// ppo-minatar-gymnax-blines, ppo-minatar, ppo-minatar-paper, ppo-atari, ppo-pendulum,
    /// ppo-locomotion, ppo-mujoco. The `*-paper` presets (and the `*-atari` ones) are the
    /// paper's own agents: 8 × 512 trunks, its hyper-parameter tables.
    #[arg(long, conflicts_with_all = ["config", "resume"])]
    preset: Option<String>,
    /// A TOML run config (a run folder's config.toml works too).
    #[arg(long, conflicts_with = "resume")]
    config: Option<PathBuf>,
    /// Continue the run in this folder from its newest checkpoint.
    #[arg(long, value_name = "DIR")]
    resume: Option<PathBuf>,
    /// Environment id (see `isorl envs list`).
    #[arg(long, conflicts_with = "resume")]
    env: Option<String>,
    /// Seed of everything in the run.
    #[arg(long, conflicts_with = "resume")]
    seed: Option<u64>,
    /// Agent steps to train for (transitions over all environments; on Atari each is 4
    /// emulator frames, so 10M steps are 40M frames).
    #[arg(long, conflicts_with = "resume")]
    steps: Option<u64>,
    /// λ_sig, the regularizer's weight in the loss (0 = the baseline without SIGReg).
    #[arg(long, value_name = "λ", conflicts_with = "resume")]
    sigreg: Option<f64>,
    /// Any config key, dotted: `--set pqn.lr=3e-4 --set log.points=100`.
    #[arg(long = "set", value_name = "KEY=VALUE", conflicts_with = "resume")]
    set: Vec<String>,
    /// Run folder [default: runs/<name>-<env>-s<seed>, made unique].
    #[arg(long, conflicts_with = "resume")]
    out: Option<PathBuf>,
    /// Print the resolved config and stop.
    #[arg(long)]
    dry_run: bool,
    /// No progress bar or log lines.
    #[arg(long, short)]
    quiet: bool,
}

#[derive(clap::Args)]
pub struct EvalArgs {
    /// A run folder.
    dir: PathBuf,
    /// Greedy episodes (one per environment).
    #[arg(long, default_value_t = 20)]
    episodes: usize,
    /// A checkpoint file [default: the folder's newest].
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Seed of the evaluation environments.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Cut episodes longer than this.
    #[arg(long, default_value_t = 27_000)]
    max_steps: usize,
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// Also render the evaluated episodes, one after another, into this animated GIF
    /// (MinAtar, classic control, Atari's colour screen, MuJoCo's side view; one frame per step, with
    /// the episode, step and return).
    #[arg(long, value_name = "FILE.gif")]
    video: Option<PathBuf>,
    /// Frames a second of the video [default: the environment's, as Gymnasium's render_fps].
    #[arg(long, requires = "video")]
    fps: Option<u32>,
    /// Size factor of the video's frames (1 to 8).
    #[arg(long, default_value_t = 1, requires = "video")]
    video_scale: u32,
}

/// `isorl train`; returns the run folder it trained into (`None` for `--dry-run`).
pub fn run_train(args: TrainArgs) -> Result<Option<std::path::PathBuf>> {
    let verbosity = if args.quiet {
        Verbosity::Quiet
    } else {
        Verbosity::Normal
    };
    if let Some(dir) = &args.resume {
        let (dir, summary) = train::resume(dir, verbosity).map_err(|e| anyhow!(e))?;
        report(&dir, &summary, args.quiet);
        return Ok(Some(dir));
    }
    let source = match (&args.preset, &args.config) {
        (Some(p), None) => ConfigSource::Preset(p),
        (None, Some(c)) => ConfigSource::File(c),
        (None, None) => {
            return Err(anyhow!(
                "say what to train: --preset NAME ({}), --config FILE or --resume DIR",
                train::config::preset_names().join(", ")
            ))
        }
        (Some(_), Some(_)) => unreachable!("clap rejects --preset with --config"),
    };
    let overrides = Overrides {
        env: args.env,
        seed: args.seed,
        steps: args.steps,
        sigreg: args.sigreg,
        set: args.set,
    };
    let config = train::resolve(source, &overrides).map_err(|e| anyhow!(e))?;
    if args.dry_run {
        print!("{}", config.to_toml());
        return Ok(None);
    }
    let dir = runner::run_dir(&config, args.out.as_deref()).map_err(|e| anyhow!(e))?;
    if !args.quiet {
        eprintln!(
            "training {} on {} (seed {}, {} steps, λ_sig {}) into {}",
            config.name,
            config.env,
            config.seed,
            config.total_steps,
            config.reg_coef,
            dir.display()
        );
    }
    let (dir, summary) = train::train(config, Some(&dir), verbosity).map_err(|e| anyhow!(e))?;
    report(&dir, &summary, args.quiet);
    Ok(Some(dir))
}

fn report(dir: &std::path::Path, s: &train::Summary, quiet: bool) {
    if !quiet {
        let final_eval = if s.final_eval_return.is_finite() {
            format!(
                "final greedy return {:.1} ± {:.1}",
                s.final_eval_return, s.final_eval_std
            )
        } else {
            "no final evaluation (log.final_eval_episodes = 0)".to_string()
        };
        eprintln!(
            "done: {} steps in {:.1} s ({:.0} steps/s, {:.0} training only); {final_eval}; AUC {:.1}",
            s.steps, s.wall_seconds, s.sps, s.train_sps, s.auc_return
        );
        eprintln!("run folder: {}", dir.display());
    }
}

/// `isorl eval`: prints the evaluation ([`evaluate`]) as JSON or as one line.
pub fn run_eval(args: EvalArgs) -> Result<()> {
    let json = evaluate(&args)?;
    if args.json {
        println!("{json}");
    } else {
        println!(
            "{}: greedy return {:.2} ± {:.2} over {} episodes of {} ({})",
            args.dir.display(),
            json["mean_return"].as_f64().unwrap_or(f64::NAN),
            json["std_return"].as_f64().unwrap_or(f64::NAN),
            json["episodes"],
            json["env"].as_str().unwrap_or(""),
            json["checkpoint"].as_str().unwrap_or("")
        );
    }
    Ok(())
}

/// The greedy evaluation `isorl eval` runs, as its `--json` object: `checkpoint`, `env`,
/// `episodes`, `mean_return`, `std_return`, `returns`, `video`.
pub fn evaluate(args: &EvalArgs) -> Result<serde_json::Value> {
    let max = train::config::limits::EPISODES;
    if args.episodes == 0 || args.episodes > max {
        return Err(anyhow!("--episodes {}: must be 1 to {max}", args.episodes));
    }
    if args.max_steps == 0 {
        return Err(anyhow!("--max-steps must be at least 1"));
    }
    let (config, agent, path) =
        runner::load_agent(&args.dir, args.checkpoint.as_deref()).map_err(|e| anyhow!(e))?;
    // With --video: the file and each episode's frame count, for --json.
    let mut video: Option<serde_json::Value> = None;
    let returns = match &args.video {
        None => train::greedy_returns(
            agent.as_ref(),
            &config,
            args.episodes,
            args.seed,
            args.max_steps,
        )
        .map_err(|e| anyhow!(e))?,
        Some(file) => {
            // The painter first: an env that cannot be drawn fails before any episode runs.
            let painter =
                isorl_lab::video::Painter::for_env(&config.env).map_err(|e| anyhow!(e))?;
            let options = isorl_lab::video::VideoOptions {
                fps: args.fps.unwrap_or(0),
                scale: args.video_scale,
            };
            options
                .check()
                .map_err(|e| anyhow!("--fps / --video-scale: {e}"))?;
            let (returns, traces) = train::evaluation::traces_of(
                agent.greedy_policy().as_mut(),
                &train::evaluation::EvalEnv::of(&config),
                args.episodes,
                args.seed,
                args.max_steps,
            )
            .map_err(|e| anyhow!(e))?;
            let frames = isorl_lab::video::write_gif(file, &painter, &traces, options)
                .map_err(|e| anyhow!(e))?;
            if !args.json {
                eprintln!(
                    "wrote {} ({frames} frames, {} episodes)",
                    file.display(),
                    traces.len()
                );
            }
            let episode_frames: Vec<usize> = traces.iter().map(|t| t.observations.len()).collect();
            video = Some(serde_json::json!({
                "file": file.display().to_string(),
                "frames": frames,
                "episode_frames": episode_frames,
            }));
            returns
        }
    };
    let n = returns.len().max(1) as f64;
    let mean = returns.iter().sum::<f64>() / n;
    let std = (returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt();
    Ok(serde_json::json!({
        "checkpoint": path.display().to_string(),
        "env": config.env,
        "episodes": returns.len(),
        "mean_return": mean,
        "std_return": std,
        "returns": returns,
        "video": video,
    }))
}

#[derive(clap::Args)]
pub struct PlotArgs {
    /// Run folders to draw, one line each (labelled by folder name).
    #[arg(required = true)]
    dirs: Vec<PathBuf>,
    /// Output PNG.
    #[arg(long, default_value = "curves.png")]
    out: PathBuf,
}

pub fn run_plot(args: PlotArgs) -> Result<()> {
    let mut runs = Vec::new();
    for dir in &args.dirs {
        let rows = train::metrics::read_csv(&dir.join("metrics.csv")).map_err(|e| anyhow!(e))?;
        let label = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| dir.display().to_string());
        runs.push((label, rows));
    }
    train::plots::curves_figure(&args.out, &runs).map_err(|e| anyhow!(e))?;
    eprintln!("wrote {}", args.out.display());
    // Each run folder's page, with its own curves when the folder has them.
    for dir in &args.dirs {
        if dir.join("isorl-run.json").is_file() {
            isorl_lab::html::write_run_page(dir).map_err(|e| anyhow!(e))?;
            eprintln!("wrote {}", dir.join("index.html").display());
        }
    }
    Ok(())
}
