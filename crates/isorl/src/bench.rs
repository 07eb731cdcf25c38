//! `isorl bench ...`: timing benchmarks on this machine.

use anyhow::{anyhow, Result};
use isorl_agents::nets::MlpTrunkConfig;
use isorl_geometry::SigRegConfig;
use isorl_lab::device::BackendChoice;

#[derive(clap::Subcommand)]
pub enum Command {
    /// SIGReg forward + backward against the paper's trunk (8 × Linear 512 + LayerNorm).
    Sigreg(SigRegArgs),
    /// Training throughput of the PQN presets (pqn-cartpole; pqn-minatar on Breakout and
    /// SpaceInvaders; pqn-atari on Breakout-v5 when asked for with `--env Breakout-v5`) or the
    /// PPO presets (ppo-cartpole; ppo-minatar on Breakout), with and without SIGReg, and
    /// SIGReg's overhead.
    Train(TrainArgs),
    /// Thread scaling: the same presets (with SIGReg, as they train) at each thread count of
    /// `--counts`, back to back in each round, and the speed-up over the first count paired by
    /// round. Results do not depend on the thread count, so every count trains the same run.
    Threads(ThreadsArgs),
    /// Milliseconds per acting forward (the greedy policy over one observation per
    /// environment, as each rollout step makes it) of the presets at each thread count of
    /// `--counts`, and the speed-up over the first count paired by round.
    Acting(ActingArgs),
    /// Learning benchmark: train a preset over seeds (and λ_sig values), print final greedy
    /// return, AUC, feature rank and dormancy per run, and draw all curves in one PNG.
    Learning(LearningArgs),
    /// The speed of `isorl study report` on a study of many finished runs (copies of one
    /// short run): seconds to read the run folders, compute the statistics, write the files.
    Report(ReportArgs),
    /// Milliseconds per optimizer update (Adam, RAdam, Kron) on a preset's network, at the
    /// start of a run (Kron fits its preconditioner every step) and in its steady state.
    Optimizer(OptimizerArgs),
    /// Seconds to draw and encode `--frames` steps of random play into a GIF (what `isorl
    /// eval --video` and `log.video_every` spend per episode).
    Video(VideoArgs),
}

#[derive(clap::Args)]
pub struct VideoArgs {
    /// Environments (MinAtar, classic control; Atari and MuJoCo in builds with their features).
    #[arg(long, value_delimiter = ',', num_args = 1.., default_values_t = ["Breakout-MinAtar".to_string(), "CartPole-v1".to_string()])]
    envs: Vec<String>,
    /// Frames (steps of random play) per video.
    #[arg(long, default_value_t = 1000)]
    frames: usize,
    /// Rounds; the table reports the median and range.
    #[arg(long, default_value_t = 3)]
    rounds: usize,
    /// Print JSON lines.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
pub struct OptimizerArgs {
    /// Preset whose network's parameters are updated.
    #[arg(long, default_value = "pqn-minatar")]
    preset: String,
    /// Environment id [default: the preset's] (it sets the input and action sizes).
    #[arg(long)]
    env: Option<String>,
    /// Optimizers to time.
    #[arg(long, value_delimiter = ',', num_args = 1.., default_values_t = ["radam".to_string(), "kron".to_string()])]
    optimizers: Vec<String>,
    /// Updates timed per case and round.
    #[arg(long, default_value_t = 100)]
    steps: usize,
    /// Interleaved rounds; each row reports the median.
    #[arg(long, default_value_t = 3)]
    rounds: usize,
    /// Print the network's parameter shapes as JSON (`[{"name", "shape"}]`) and stop (for
    /// scripts/bench_kron_vs_kron_torch.py).
    #[arg(long)]
    shapes: bool,
    /// Also time each update with the rest of a gradient step's tail (the gradient's
    /// measures and the clip), done as separate passes and fused as the agents do it.
    #[arg(long)]
    tails: bool,
    /// Print JSON rows instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
pub struct ReportArgs {
    /// Finished runs in the synthetic study (2 methods × games × 5 seeds).
    #[arg(long, default_value_t = 1000)]
    runs: usize,
    /// Bootstrap resamples.
    #[arg(long, default_value_t = 2000)]
    reps: usize,
    /// Also draw the figures.
    #[arg(long)]
    figures: bool,
}

#[derive(clap::Args)]
pub struct LearningArgs {
    /// Preset to train.
    #[arg(long, default_value = "pqn-cartpole")]
    preset: String,
    /// Environment id [default: the preset's].
    #[arg(long)]
    env: Option<String>,
    /// Environment steps per run [default: the preset's].
    #[arg(long)]
    steps: Option<u64>,
    /// λ_sig values.
    #[arg(long, value_delimiter = ',', num_args = 1.., default_values_t = [1.0])]
    pub(crate) sigreg: Vec<f64>,
    /// Seeds.
    #[arg(long, value_delimiter = ',', num_args = 1.., default_values_t = [1u64, 2, 3, 4, 5])]
    pub(crate) seeds: Vec<u64>,
    /// Folder for the runs and curves.png.
    #[arg(long, default_value = "runs/bench-learning")]
    out: std::path::PathBuf,
    /// Print JSON rows instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
pub struct TrainArgs {
    /// Environment steps per case (after a one-iteration warm-up inside the run).
    #[arg(long, default_value_t = 200_000)]
    steps: u64,
    /// `auto` (the CPU fast path where it applies), `burn` (autodiff everywhere) or `host`.
    #[arg(long, default_value = "auto")]
    engine: String,
    /// Compute backend: flex, cuda or wgpu (those compiled in); the presets' own by default.
    #[arg(long)]
    backend: Option<BackendChoice>,
    /// Which agent's presets: pqn, ppo or all.
    #[arg(long, default_value = "pqn")]
    agent: String,
    /// Only the cases on this environment id (e.g. CartPole-v1). `Breakout-v5` selects
    /// pqn-atari, which runs only when named: it needs the `atari` feature, and on a CPU it
    /// trains at hundreds of steps per second, so give it `--steps` in the tens of thousands.
    #[arg(long)]
    env: Option<String>,
    /// Interleaved rounds over all cases; each row reports the median (and the range).
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// Print JSON rows instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
pub struct ThreadsArgs {
    /// Thread counts to compare; the speed-up is over the first.
    #[arg(long, value_delimiter = ',', num_args = 1.., default_values_t = [1usize, 2])]
    counts: Vec<usize>,
    /// Environment steps per run (after a one-iteration warm-up inside the run).
    #[arg(long, default_value_t = 200_000)]
    steps: u64,
    /// Which agent's presets: pqn, ppo or all.
    #[arg(long, default_value = "all")]
    agent: String,
    /// Only the cases on this environment id; `Breakout-v5` selects pqn-atari (see `bench
    /// train --env`).
    #[arg(long)]
    env: Option<String>,
    /// Rounds; in each, every case runs at every count back to back (the order of the counts
    /// alternates between rounds).
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// Also train, in each round and for each count N above 1, N one-thread copies of the run
    /// at once, and report their summed speed over one thread's: what this machine gives N
    /// independent copies of the work, the ceiling of the N-thread speed-up (virtual CPUs on a
    /// busy host, SMT siblings and a shared memory bus keep it below N). The first count must
    /// be 1; the copies need N times the memory of one run.
    #[arg(long)]
    side_by_side: bool,
    /// Print JSON rows instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
pub struct ActingArgs {
    /// Thread counts to compare; the speed-up is over the first.
    #[arg(long, value_delimiter = ',', num_args = 1.., default_values_t = [1usize, 2])]
    counts: Vec<usize>,
    /// Forwards timed per case, count and round.
    #[arg(long, default_value_t = 200)]
    forwards: usize,
    /// Which agent's presets: pqn, ppo or all.
    #[arg(long, default_value = "all")]
    agent: String,
    /// Only the cases on this environment id; `Breakout-v5` selects pqn-atari (see `bench
    /// train --env`).
    #[arg(long)]
    env: Option<String>,
    /// Rounds; in each, every case runs at every count back to back (the order of the counts
    /// alternates between rounds).
    #[arg(long, default_value_t = 5)]
    repeats: usize,
    /// Print JSON rows instead of a table.
    #[arg(long)]
    json: bool,
}

/// `--counts`: each thread count 1 to 1024.
fn check_counts(counts: &[usize]) -> Result<()> {
    match counts.iter().find(|&&c| c == 0 || c > 1024) {
        Some(bad) => Err(anyhow!(
            "--counts {bad}: each thread count must be 1 to 1024"
        )),
        None => Ok(()),
    }
}

/// `median (lowest–highest)` of runs (steps per second, milliseconds), as the tables print
/// them, with `decimals` decimals.
fn median_and_range(runs: &[f64], decimals: usize) -> String {
    let lo = runs.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = runs.iter().copied().fold(0.0, f64::max);
    let mid = isorl_lab::bench::median_of(runs);
    format!("{mid:.decimals$} ({lo:.decimals$}–{hi:.decimals$})")
}

/// The `(preset, env, λ_sig)` cases of `bench train` and `bench threads` for `--agent` and
/// `--env`: each preset on its benchmark envs at its own λ_sig. `pqn-atari` only when its env
/// is named.
fn train_cases(agent: &str, env: Option<&str>) -> Result<Vec<(String, String, f64)>> {
    let pqn = [
        ("pqn-cartpole", "CartPole-v1", 1.0),
        ("pqn-minatar", "Breakout-MinAtar", 1.0),
        ("pqn-minatar", "SpaceInvaders-MinAtar", 1.0),
        ("pqn-atari", "Breakout-v5", 1.0),
    ];
    let ppo = [
        ("ppo-cartpole", "CartPole-v1", 0.2),
        ("ppo-minatar", "Breakout-MinAtar", 0.2),
    ];
    let chosen: Vec<_> = match agent {
        "pqn" => pqn.to_vec(),
        "ppo" => ppo.to_vec(),
        "all" => pqn.iter().chain(&ppo).copied().collect(),
        other => return Err(anyhow!("--agent {other}: expected pqn, ppo or all")),
    };
    let cases: Vec<_> = chosen
        .into_iter()
        .filter(|&(preset, case_env, _)| match env {
            Some(e) => e == case_env,
            None => preset != "pqn-atari",
        })
        .map(|(p, e, c)| (p.to_string(), e.to_string(), c))
        .collect();
    if cases.is_empty() {
        return Err(anyhow!(
            "--env {}: no {agent} benchmark case runs on it",
            env.unwrap_or("")
        ));
    }
    Ok(cases)
}

#[derive(clap::Args)]
pub struct SigRegArgs {
    /// Batch sizes to time.
    #[arg(long, value_delimiter = ',', num_args = 1.., default_values_t = [128usize, 512])]
    batches: Vec<usize>,
    /// Embedding width D (= trunk width).
    #[arg(long, default_value_t = 512)]
    dim: usize,
    /// SIGReg slices K.
    #[arg(long, default_value_t = 16)]
    slices: usize,
    /// SIGReg points T.
    #[arg(long, default_value_t = 8)]
    points: usize,
    /// Measured rounds (medians are reported).
    #[arg(long, default_value_t = 30)]
    rounds: usize,
    /// Unmeasured warm-up rounds.
    #[arg(long, default_value_t = 5)]
    warmup: usize,
    /// Compute backend: flex, cuda or wgpu (those compiled in).
    #[arg(long)]
    backend: Option<BackendChoice>,
    /// Print JSON rows instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(cmd: Command) -> Result<()> {
    match cmd {
        Command::Report(a) => {
            let dir = tempfile_dir()?;
            let t = isorl_lab::study::bench::bench_report(&dir, a.runs, a.reps, a.figures)
                .map_err(|e| anyhow::anyhow!(e));
            let _ = std::fs::remove_dir_all(&dir);
            let t = t?;
            println!(
                "study report over {} runs ({} bootstrap resamples{}): read {:.2} s, statistics {:.2} s, write {:.2} s, total {:.2} s",
                t.runs,
                a.reps,
                if a.figures { ", figures" } else { "" },
                t.read,
                t.statistics,
                t.write,
                t.read + t.statistics + t.write
            );
            Ok(())
        }
        Command::Optimizer(a) => {
            let layout = isorl_lab::bench::preset_layout(&a.preset, a.env.as_deref())
                .map_err(|e| anyhow!(e))?;
            if a.shapes {
                let shapes: Vec<_> = layout
                    .slots
                    .iter()
                    .map(|s| serde_json::json!({"name": s.name, "shape": s.shape}))
                    .collect();
                println!("{}", serde_json::to_string(&shapes)?);
                return Ok(());
            }
            let kinds = a
                .optimizers
                .iter()
                .map(|o| {
                    serde_json::from_value(serde_json::Value::String(o.to_ascii_lowercase()))
                        .map_err(|_| {
                            anyhow!("unknown optimizer '{o}'; expected adam, radam or kron")
                        })
                })
                .collect::<Result<Vec<isorl_agents::optim::OptimizerKind>>>()?;
            let rows =
                isorl_lab::bench::optimizer_speed(&layout, &kinds, a.steps, a.rounds, a.tails);
            if a.json {
                for r in &rows {
                    println!("{}", serde_json::to_string(r)?);
                }
                return Ok(());
            }
            println!(
                "{} ({} parameters in {} tensors), {} updates per case, median of {} rounds",
                a.preset,
                layout.len(),
                layout.slots.len(),
                a.steps,
                a.rounds
            );
            println!("| optimizer | phase | timed | ms per update |");
            println!("|---|---|---|---|");
            for r in &rows {
                println!(
                    "| {} | {} | {} | {:.3} |",
                    r.optimizer, r.phase, r.tail, r.ms_per_step
                );
            }
            Ok(())
        }
        Command::Learning(a) => {
            let rows = isorl_lab::bench::learning(
                &a.preset,
                a.env.as_deref(),
                a.steps,
                &a.sigreg,
                &a.seeds,
                &a.out,
            )
            .map_err(|e| anyhow!(e))?;
            if a.json {
                for r in &rows {
                    println!("{}", serde_json::to_string(r)?);
                }
                return Ok(());
            }
            println!("| λ_sig | seed | final greedy return | AUC return | AUC eval | feature rank (end) | dormant trunk % (end) |");
            println!("|---|---|---|---|---|---|---|");
            for r in &rows {
                println!(
                    "| {} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} |",
                    r.reg_coef,
                    r.seed,
                    r.final_eval_return,
                    r.auc_return,
                    r.auc_eval_return,
                    r.final_feature_rank,
                    r.final_dormant_trunk_pct
                );
            }
            eprintln!("curves: {}", a.out.join("curves.png").display());
            Ok(())
        }
        Command::Train(a) => {
            let cases: Vec<_> = train_cases(&a.agent, a.env.as_deref())?
                .into_iter()
                .flat_map(|(p, e, c)| [(p.clone(), e.clone(), 0.0), (p, e, c)])
                .collect();
            let mut set = vec![
                format!("pqn.engine={}", a.engine),
                format!("ppo.engine={}", a.engine),
            ];
            if let Some(b) = a.backend {
                set.push(format!("backend={}", b.name()));
            }
            let rows = isorl_lab::bench::train_speed(&cases, a.steps, &set, a.repeats)
                .map_err(|e| anyhow!(e))?;
            if a.json {
                for r in &rows {
                    println!("{}", serde_json::to_string(r)?);
                }
                return Ok(());
            }
            println!(
                "| preset | env | engine | steps/s λ_sig=0 (median, range) | λ_sig | steps/s with SIGReg (median, range) | SIGReg overhead (of medians) | SIGReg overhead (paired by round: median, range) |"
            );
            println!("|---|---|---|---|---|---|---|---|");
            let range =
                |r: &isorl_lab::bench::TrainBenchRow| median_and_range(&r.train_sps_runs, 0);
            for pair in rows.chunks(2) {
                let (base, sig) = (&pair[0], &pair[1]);
                let (mid, lo, hi) = isorl_lab::bench::paired_overhead(base, sig);
                println!(
                    "| {} | {} | {} | {} | {} | {} | {:+.1}% | {:+.1}% ({:+.1}% … {:+.1}%) |",
                    base.preset,
                    base.env,
                    base.engine,
                    range(base),
                    sig.reg_coef,
                    range(sig),
                    100.0 * (base.train_sps / sig.train_sps - 1.0),
                    100.0 * mid,
                    100.0 * lo,
                    100.0 * hi
                );
            }
            Ok(())
        }
        Command::Threads(a) => {
            check_counts(&a.counts)?;
            let cases = train_cases(&a.agent, a.env.as_deref())?;
            let rows = isorl_lab::bench::thread_scaling(
                &cases,
                &a.counts,
                a.steps,
                a.repeats,
                a.side_by_side,
            )
            .map_err(|e| anyhow!(e))?;
            if a.json {
                for r in &rows {
                    println!("{}", serde_json::to_string(r)?);
                }
                return Ok(());
            }
            let counts: Vec<String> = a.counts.iter().map(|c| c.to_string()).collect();
            print!("| preset | env | engine |");
            for c in &counts {
                print!(" steps/s, {c} thread(s) (median, range) |");
            }
            for c in &counts[1..] {
                print!(
                    " {c} / {} threads (paired by round: median, range) |",
                    counts[0]
                );
            }
            let beside = a.side_by_side && counts.len() > 1;
            if beside {
                for c in &counts[1..] {
                    print!(" {c} one-thread copies at once / 1 thread (ceiling) |");
                }
            }
            println!();
            let columns = 3 + 2 * counts.len() - 1 + if beside { counts.len() - 1 } else { 0 };
            println!("|{}", "---|".repeat(columns));
            for r in &rows {
                print!("| {} | {} | {} |", r.preset, r.env, r.engine);
                for runs in &r.train_sps_runs {
                    print!(" {} |", median_and_range(runs, 0));
                }
                for (mid, lo, hi) in &r.speedups[1..] {
                    print!(" {mid:.2}× ({lo:.2}–{hi:.2}) |");
                }
                if beside {
                    for (mid, lo, hi) in r.side_by_side[1..].iter().flatten() {
                        print!(" {mid:.2}× ({lo:.2}–{hi:.2}) |");
                    }
                }
                println!();
            }
            Ok(())
        }
        Command::Video(a) => {
            if a.frames == 0 || a.frames > 1_000_000 {
                return Err(anyhow!("--frames {}: must be 1 to 1000000", a.frames));
            }
            let tmp =
                std::env::temp_dir().join(format!("isorl-bench-video-{}.gif", std::process::id()));
            if !a.json {
                println!("| env | frames | seconds (median, range) | ms per frame | GIF bytes |");
                println!("|---|---|---|---|---|");
            }
            for env in &a.envs {
                let r = isorl_lab::bench::video_speed(env, a.frames, a.rounds, &tmp);
                let _ = std::fs::remove_file(&tmp);
                let r = r.map_err(|e| anyhow!(e))?;
                if a.json {
                    println!("{}", serde_json::to_string(&r)?);
                } else {
                    let mid = isorl_lab::bench::median_of(&r.seconds);
                    println!(
                        "| {} | {} | {} | {:.3} | {} |",
                        r.env,
                        r.frames,
                        median_and_range(&r.seconds, 3),
                        1000.0 * mid / r.frames as f64,
                        r.bytes
                    );
                }
            }
            Ok(())
        }
        Command::Acting(a) => {
            check_counts(&a.counts)?;
            let cases: Vec<(String, String)> = train_cases(&a.agent, a.env.as_deref())?
                .into_iter()
                .map(|(p, e, _)| (p, e))
                .collect();
            let rows = isorl_lab::bench::acting_speed(&cases, &a.counts, a.forwards, a.repeats)
                .map_err(|e| anyhow!(e))?;
            if a.json {
                for r in &rows {
                    println!("{}", serde_json::to_string(r)?);
                }
                return Ok(());
            }
            print!("| preset | env | rows | parameters | rows per chunk |");
            for c in &a.counts {
                print!(" ms per forward, {c} thread(s) (median, range) |");
            }
            for c in &a.counts[1..] {
                print!(" {c} / {} threads (paired by round) |", a.counts[0]);
            }
            println!();
            println!("|{}", "---|".repeat(5 + 2 * a.counts.len() - 1));
            for r in &rows {
                print!(
                    "| {} | {} | {} | {} | {} |",
                    r.preset, r.env, r.rows, r.params, r.chunk_rows
                );
                for runs in &r.ms_runs {
                    print!(" {} |", median_and_range(runs, 3));
                }
                for (mid, lo, hi) in &r.speedups[1..] {
                    print!(" {mid:.2}× ({lo:.2}–{hi:.2}) |");
                }
                println!();
            }
            Ok(())
        }
        Command::Sigreg(a) => {
            let backend = a
                .backend
                .or_else(BackendChoice::preferred)
                .ok_or_else(|| anyhow!("this build has no compute backend"))?;
            let device = backend.device(true).map_err(|e| anyhow!(e))?;
            let sigreg = SigRegConfig {
                slices: a.slices,
                points: a.points,
                ..Default::default()
            };
            let trunk = MlpTrunkConfig {
                width: a.dim,
                ..Default::default()
            };
            let rows =
                isorl_lab::bench::sigreg(&device, &sigreg, &trunk, &a.batches, a.rounds, a.warmup)
                    .map_err(|e| anyhow!(e))?;
            if a.json {
                println!("{}", serde_json::to_string_pretty(&rows)?);
            } else {
                println!("SIGReg (K = {}, T = {}) vs trunk (8 × Linear {} + LayerNorm), forward + backward, backend {backend}, medians of {} rounds", a.slices, a.points, a.dim, a.rounds);
                println!(
                    "{:>6} {:>12} {:>12} {:>18} {:>10} {:>10}",
                    "batch", "sigreg ms", "trunk ms", "trunk+sigreg ms", "share", "overhead"
                );
                for r in rows {
                    println!(
                        "{:>6} {:>12.3} {:>12.3} {:>18.3} {:>9.2}% {:>9.2}%",
                        r.batch,
                        r.sigreg_ms,
                        r.trunk_ms,
                        r.trunk_with_sigreg_ms,
                        100.0 * r.sigreg_share,
                        100.0 * r.overhead
                    );
                }
            }
            Ok(())
        }
    }
}

/// A fresh folder under the system's temporary directory.
fn tempfile_dir() -> Result<std::path::PathBuf> {
    let dir = std::env::temp_dir().join(format!("isorl-bench-report-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    Ok(dir)
}
