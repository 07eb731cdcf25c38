//! The training loop that owns a run folder: rollout-and-update iterations of the agent,
//! log points with evaluation and diagnostics, checkpoints, resume, and the summary.
//!
//! Run folder:
//! ```text
//! config.toml        the fully resolved config (rerun with `isorl train --config`)
//! metrics.csv        one row per log point (columns: `metrics::COLUMNS`)
//! metrics.jsonl      the same rows as JSON objects
//! events.out.tfevents.*   the same scalars for TensorBoard
//! checkpoints/       ckpt-<iteration>.safetensors, the newest `checkpoint.keep` of them
//! summary.json       final_eval_return, auc_return, steps, wall_seconds, sps, ...
//! curves.png         return, SIGReg, feature rank, dormant units against steps
//! index.html         the run's page: summary, curves, the newest video, config (one file)
//! ```

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use isorl_agents::pqn::Counters;
use isorl_agents::AgentError;
use isorl_envs::VecEnv;
use isorl_geometry::rng::mix64;
use serde::{Deserialize, Serialize};

use super::agent::{
    build_agent as agent_for, is_last_value, Agent, AgentSnapshot, IterationMetrics,
};
use super::checkpoint::{self, Checkpoint, CheckpointState};
use super::config::RunConfig;
use super::evaluation::{greedy_returns, EvalEnv, Evaluator, PendingEval};
use super::metrics::{FileLengths, MetricsSink, Row};
use super::run_folder::{self, RunFolder};
use crate::device::BackendChoice;
use crate::output::{ensure_dir, write_atomic};

/// How a run reports on the terminal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verbosity {
    /// Nothing but errors.
    Quiet,
    /// A progress bar on a terminal, one line per log point otherwise.
    Normal,
}

/// What a finished run reports (also written as `summary.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// `finished`.
    pub status: String,
    /// Environment id.
    pub env: String,
    /// Seed.
    pub seed: u64,
    /// λ_sig.
    pub reg_coef: f64,
    /// Mean greedy return over `log.final_eval_episodes` episodes after training.
    pub final_eval_return: f64,
    /// Their standard deviation.
    pub final_eval_std: f64,
    /// Mean of the `episodic_return` curve over its log points (docs/algorithms.md §8).
    pub auc_return: f64,
    /// Mean of the `eval_return` curve over its log points.
    pub auc_eval_return: f64,
    /// Environment steps trained.
    pub steps: u64,
    /// Iterations trained.
    pub iterations: u64,
    /// Wall-clock seconds of the whole run (all sessions, evaluation included).
    pub wall_seconds: f64,
    /// `steps / wall_seconds`.
    pub sps: f64,
    /// Steps per second of rollouts and updates alone (no evaluation, diagnostics, I/O).
    pub train_sps: f64,
    /// Atari only: `final_eval_return` normalized by the game's random and human scores,
    /// `(score − random) / (human − random)` (absent for other envs).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub final_eval_human_normalized: Option<f64>,
    /// The engine that computed the network: `host` (the CPU fast path) or `burn` (absent
    /// from summaries written before it was recorded).
    #[serde(default)]
    pub engine: String,
    /// Worker threads the run computed on (`--threads`; absent from older summaries, 0
    /// there). Results do not depend on it.
    #[serde(default)]
    pub threads: usize,
}

/// Accumulators between log points, and everything else a resume needs to continue the
/// metrics exactly; stored in checkpoints.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
struct RunnerState {
    log_points_written: usize,
    episode_return_sum: f64,
    episodes: u64,
    /// Sums over the interval's episodes of each episode's value of the `step_info` terms
    /// that are columns (`metrics::episode_terms`; absent from older checkpoints).
    #[serde(default)]
    episode_terms: Vec<(String, f64)>,
    /// Sums over the interval of the agent's per-iteration metrics, by column (NaN, e.g. an
    /// undefined explained variance, is stored as `null`).
    #[serde(default, with = "nan_as_null")]
    sums: Vec<(String, f64)>,
    iterations_since_log: u64,
    /// (episodic_return, eval_return) of each log point, for the AUCs (NaN, a log point
    /// without a finished episode, is stored as `null`).
    #[serde(with = "nan_pairs_as_null")]
    curve: Vec<(f64, f64)>,
    /// Seconds of earlier sessions.
    wall_seconds: f64,
    /// Seconds of rollouts and updates only, earlier sessions included.
    train_seconds: f64,
    files: FileLengths,
}

/// JSON has no NaN: write it as `null` and read `null` back as NaN.
mod nan_as_null {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(v: &[(String, f64)], s: S) -> Result<S::Ok, S::Error> {
        let out: Vec<(&str, Option<f64>)> = v
            .iter()
            .map(|(k, x)| (k.as_str(), x.is_finite().then_some(*x)))
            .collect();
        out.serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<(String, f64)>, D::Error> {
        let v: Vec<(String, Option<f64>)> = Vec::deserialize(d)?;
        Ok(v.into_iter()
            .map(|(k, x)| (k, x.unwrap_or(f64::NAN)))
            .collect())
    }
}

/// [`nan_as_null`] for the curve's pairs.
mod nan_pairs_as_null {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    fn opt(x: f64) -> Option<f64> {
        x.is_finite().then_some(x)
    }

    pub fn serialize<S: Serializer>(v: &[(f64, f64)], s: S) -> Result<S::Ok, S::Error> {
        let out: Vec<(Option<f64>, Option<f64>)> =
            v.iter().map(|&(a, b)| (opt(a), opt(b))).collect();
        out.serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<(f64, f64)>, D::Error> {
        let v: Vec<(Option<f64>, Option<f64>)> = Vec::deserialize(d)?;
        Ok(v.into_iter()
            .map(|(a, b)| (a.unwrap_or(f64::NAN), b.unwrap_or(f64::NAN)))
            .collect())
    }
}

/// A run in progress.
struct Session {
    config: RunConfig,
    dir: PathBuf,
    /// Held for the run's life: no other process writes the folder meanwhile.
    _folder: RunFolder,
    agent: Box<dyn Agent>,
    env: Box<dyn VecEnv>,
    sink: MetricsSink,
    state: RunnerState,
    verbosity: Verbosity,
    /// Runs the log points' evaluation episodes beside training.
    evaluator: Evaluator,
    /// The last log point's row, waiting for its evaluation episodes.
    pending: Option<PendingRow>,
    /// The training and evaluation returns of the last row written, for the progress bar.
    shown: (f64, f64),
}

/// A log point's row whose `eval_return` is still being measured.
struct PendingRow {
    row: Row,
    eval: PendingEval,
}

fn device(config: &RunConfig) -> Result<burn::tensor::Device, String> {
    let choice: BackendChoice = config.backend.parse()?;
    choice.device(true)
}

/// The training environments: Atari games with the run's `[atari]` options.
fn make_env(config: &RunConfig, n: usize) -> Result<Box<dyn VecEnv>, String> {
    isorl_envs::make_vec(&config.env, n, &config.atari).map_err(|e| format!("env: {e}"))
}

fn build_agent(config: &RunConfig, env: &dyn VecEnv) -> Result<Box<dyn Agent>, String> {
    agent_for(config, env, &device(config)?)
}

/// The folder a new run goes to: `out` if given, else `runs/<name>-<env>-s<seed>` with `-2`,
/// `-3`, ... appended until it is new. [`train`] claims it (and refuses a folder that holds
/// a run or someone else's files).
pub fn run_dir(config: &RunConfig, out: Option<&Path>) -> Result<PathBuf, String> {
    if let Some(out) = out {
        return Ok(out.to_path_buf());
    }
    let env = config.env.replace('/', "_");
    let base = PathBuf::from("runs").join(format!("{}-{env}-s{}", config.name, config.seed));
    let mut dir = base.clone();
    let mut k = 2;
    while dir.exists() {
        dir = PathBuf::from(format!("{}-{k}", base.display()));
        k += 1;
    }
    Ok(dir)
}

/// Trains `config` into a new run folder; returns the folder and the summary.
pub fn train(
    config: RunConfig,
    out: Option<&Path>,
    verbosity: Verbosity,
) -> Result<(PathBuf, Summary), String> {
    let dir = run_dir(&config, out)?;
    let env = make_env(&config, config.num_envs())?;
    let agent = build_agent(&config, env.as_ref())?;
    let (folder, claimed) = run_folder::claim_new(&dir)?;
    if claimed == run_folder::Claimed::Restarted {
        eprintln!(
            "warning: {} held a run that stopped before its first checkpoint; starting it anew",
            dir.display()
        );
    }
    let summary = start(config, folder, env, agent, verbosity)?;
    Ok((dir, summary))
}

/// Starts a run from iteration 0 in an owned folder: writes its config and fresh metrics.
fn start(
    config: RunConfig,
    folder: RunFolder,
    mut env: Box<dyn VecEnv>,
    agent: Box<dyn Agent>,
    verbosity: Verbosity,
) -> Result<Summary, String> {
    let dir = folder.dir().to_path_buf();
    ensure_dir(&dir.join("checkpoints"))?;
    write_atomic(&dir.join("config.toml"), config.to_toml().as_bytes())
        .map_err(|e| format!("cannot write {}: {e}", dir.join("config.toml").display()))?;
    let sink = MetricsSink::create(&dir)
        .map_err(|e| format!("cannot create metrics in {}: {e}", dir.display()))?;
    env.reset(mix64(config.seed ^ 0x454e_5653));
    let session = Session {
        config,
        dir,
        _folder: folder,
        agent,
        env,
        sink,
        state: RunnerState::default(),
        verbosity,
        evaluator: Evaluator::new()?,
        pending: None,
        shown: (f64::NAN, f64::NAN),
    };
    session.run()
}

/// The newest checkpoint of a run folder.
pub fn latest_checkpoint(dir: &Path) -> Result<PathBuf, String> {
    checkpoint::list(&dir.join("checkpoints"))
        .pop()
        .ok_or_else(|| {
            format!(
                "{} has no checkpoints to resume from",
                dir.join("checkpoints").display()
            )
        })
}

/// Continues the run in `dir` from its newest usable checkpoint (a run that stopped before
/// its first checkpoint starts again from its config).
///
/// Nothing in the folder is trusted: a checkpoint that does not load, does not fit the
/// run's network and environments, or records metrics files longer than they are (or
/// naming a file outside the folder) is skipped with a warning, and the next older one is
/// tried.
pub fn resume(dir: &Path, verbosity: Verbosity) -> Result<(PathBuf, Summary), String> {
    let folder = run_folder::open_existing(dir)?;
    if !dir.join("config.toml").exists() {
        return Err(format!(
            "{} has no config.toml: the run stopped before writing it; start it again with \
             `isorl train ... --out {}`",
            dir.display(),
            dir.display()
        ));
    }
    let config = super::config::load_resolved(&dir.join("config.toml"))?;
    let candidates = checkpoint::list(&dir.join("checkpoints"));
    if candidates.is_empty() {
        let env = make_env(&config, config.num_envs())?;
        let agent = build_agent(&config, env.as_ref())?;
        run_folder::remove_event_files(dir);
        eprintln!(
            "warning: {} has no checkpoint yet (the run stopped before its first); starting it anew",
            dir.display()
        );
        let summary = start(config, folder, env, agent, verbosity)?;
        return Ok((dir.to_path_buf(), summary));
    }
    let mut skipped: Vec<String> = Vec::new();
    for path in candidates.iter().rev() {
        match resume_from(&config, dir, path) {
            Ok((agent, env, state, sink)) => {
                // Even when quiet: the user must learn that a checkpoint was passed over.
                for why in &skipped {
                    eprintln!("warning: skipped {why}");
                }
                if !skipped.is_empty() {
                    eprintln!("warning: resuming from the older {}", path.display());
                }
                let session = Session {
                    config,
                    dir: dir.to_path_buf(),
                    _folder: folder,
                    agent,
                    env,
                    sink,
                    state,
                    verbosity,
                    evaluator: Evaluator::new()?,
                    pending: None,
                    shown: (f64::NAN, f64::NAN),
                };
                let summary = session.run()?;
                return Ok((dir.to_path_buf(), summary));
            }
            Err(e) => skipped.push(e),
        }
    }
    Err(format!(
        "no checkpoint of {} can be resumed: {}",
        dir.display(),
        skipped.join("; ")
    ))
}

/// Everything a resume from `path` needs, checked; files are cut back only once all of it
/// fits.
fn resume_from(
    config: &RunConfig,
    dir: &Path,
    path: &Path,
) -> Result<(Box<dyn Agent>, Box<dyn VecEnv>, RunnerState, MetricsSink), String> {
    let ckpt = checkpoint::load(path)?;
    let mut env = make_env(config, config.num_envs())?;
    let mut agent = build_agent(config, env.as_ref())?;
    restore(agent.as_mut(), env.as_mut(), &ckpt, path, config)?;
    let state: RunnerState = serde_json::from_value(ckpt.state.runner.clone()).map_err(|e| {
        format!(
            "checkpoint {}: runner state does not parse: {e}",
            path.display()
        )
    })?;
    let sink = MetricsSink::reopen(dir, &state.files)
        .map_err(|e| format!("checkpoint {}: {e}", path.display()))?;
    Ok((agent, env, state, sink))
}

/// Puts a checkpoint's parameters, optimizer, counters and environment state into place.
fn restore(
    agent: &mut dyn Agent,
    env: &mut dyn VecEnv,
    ckpt: &Checkpoint,
    path: &Path,
    config: &RunConfig,
) -> Result<(), String> {
    if !ckpt.state.env_id.is_empty() && ckpt.state.env_id != config.env {
        return Err(format!(
            "checkpoint {} was trained on {}, but the run's config.toml says env = {:?}",
            path.display(),
            ckpt.state.env_id,
            config.env
        ));
    }
    let layout: Vec<(String, Vec<usize>)> = agent
        .param_layout()
        .slots
        .iter()
        .map(|s| (s.name.clone(), s.shape.clone()))
        .collect();
    if layout != ckpt.state.layout {
        let first = layout
            .iter()
            .zip(&ckpt.state.layout)
            .find(|(a, b)| a != b)
            .map(|(a, b)| format!("{} {:?} vs {} {:?} in the checkpoint", a.0, a.1, b.0, b.1))
            .unwrap_or_else(|| {
                format!(
                    "{} vs {} parameter tensors",
                    layout.len(),
                    ckpt.state.layout.len()
                )
            });
        return Err(format!(
            "checkpoint {} does not fit this run's network: {first}",
            path.display()
        ));
    }
    if ckpt.state.agent != agent.name() {
        return Err(format!(
            "checkpoint {} is of a {} agent, this run trains {}",
            path.display(),
            ckpt.state.agent,
            agent.name()
        ));
    }
    agent
        .restore(AgentSnapshot {
            params: ckpt.params.clone(),
            optimizer: isorl_agents::optim::OptimizerState {
                step: ckpt.state.optimizer_step,
                tensors: ckpt.optimizer.clone(),
                // The agent keeps its own (derived from the run's seed).
                seed: 0,
            },
            counters: ckpt.state.counters,
            extra: ckpt.state.agent_state.clone(),
        })
        .map_err(|e| format!("checkpoint {}: {e}", path.display()))?;
    env.load_state(&ckpt.state.env)
        .map_err(|e| format!("checkpoint {}: {e}", path.display()))
}

/// Loads the newest checkpoint of `dir` into a fresh agent (for `isorl eval`).
pub fn load_agent(
    dir: &Path,
    checkpoint_path: Option<&Path>,
) -> Result<(RunConfig, Box<dyn Agent>, PathBuf), String> {
    let (config, agent, _, path) = load_agent_and_env(dir, checkpoint_path)?;
    Ok((config, agent, path))
}

/// [`load_agent`], with the training environments restored to the checkpoint's state.
fn load_agent_and_env(
    dir: &Path,
    checkpoint_path: Option<&Path>,
) -> Result<(RunConfig, Box<dyn Agent>, Box<dyn VecEnv>, PathBuf), String> {
    let config = super::config::load_resolved(&dir.join("config.toml"))?;
    let path = match checkpoint_path {
        Some(p) => p.to_path_buf(),
        None => latest_checkpoint(dir)?,
    };
    let ckpt = checkpoint::load(&path)?;
    let mut env = make_env(&config, config.num_envs())?;
    let mut agent = build_agent(&config, env.as_ref())?;
    restore(agent.as_mut(), env.as_mut(), &ckpt, &path, &config)?;
    Ok((config, agent, env, path))
}

/// The loss landscape (docs/algorithms.md §9) of a run's checkpoint (`None`: the newest) on
/// the rollout the run would have collected next from it (the checkpoint's environment
/// state), without an update: `isorl landscape`.
pub fn landscape_of_checkpoint(
    dir: &Path,
    checkpoint_path: Option<&Path>,
    request: &isorl_agents::agent::LandscapeRequest,
) -> Result<(RunConfig, PathBuf, isorl_agents::landscape::HessianReport), String> {
    let (config, mut agent, mut env, path) = load_agent_and_env(dir, checkpoint_path)?;
    agent.landscape_support().map_err(|e| e.to_string())?;
    let report = agent
        .landscape(env.as_mut(), request)
        .map_err(|e| e.to_string())?;
    Ok((config, path, report))
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let m = v.iter().sum::<f64>() / v.len() as f64;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64;
    (m, var.sqrt())
}

/// Whether iteration number `done` (1-based) ends a log interval of `points` over `total`.
fn is_log_point(done: u64, total: u64, points: u64) -> bool {
    done >= total || (done * points) / total > ((done - 1) * points) / total
}

/// Mean of the finite values.
fn finite_mean(values: impl Iterator<Item = f64>) -> f64 {
    let v: Vec<f64> = values.filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

impl Session {
    fn checkpoint_every(&self) -> u64 {
        match self.config.checkpoint.every_iterations {
            0 => (self.agent.total_iterations() / 10).max(1),
            n => n,
        }
    }

    fn run(mut self) -> Result<Summary, String> {
        let started = Instant::now();
        let total = self.agent.total_iterations();
        let batch = self.agent.batch_size() as u64;
        if self.verbosity == Verbosity::Normal {
            eprintln!("engine: {}", self.agent.engine());
            for (role, spec) in self.agent.networks() {
                eprintln!("network ({role}):");
                for line in spec.to_string().lines() {
                    eprintln!("  {line}");
                }
            }
        }
        let bar = self.progress_bar(total * batch);
        let mut interval_train = 0.0f64;
        let landscape = self.config.log.landscape_request()?;
        let hessian_every = self.config.log.hessian_every as u64;
        if hessian_every > 0 {
            self.agent
                .landscape_support()
                .map_err(|e| format!("log.hessian_every: {e}"))?;
        }
        let points = self.config.log.points as u64;
        while self.agent.counters().iterations < total {
            let next = self.agent.counters().iterations + 1;
            if hessian_every > 0
                && is_log_point(next, total, points)
                && (self.state.log_points_written as u64 + 1).is_multiple_of(hessian_every)
            {
                if let Err(e) = self.agent.request_landscape(landscape) {
                    return Err(self.fail(e, started, total * batch));
                }
            }
            let t0 = Instant::now();
            let stats = match self.agent.iterate(self.env.as_mut()) {
                Ok(s) => s,
                Err(e) => return Err(self.fail(e, started, total * batch)),
            };
            // The landscape measurement is a diagnostic, not training time.
            let measuring = stats
                .iter()
                .find(|(c, _)| *c == "hessian_seconds")
                .map_or(0.0, |(_, s)| *s);
            let dt = (t0.elapsed().as_secs_f64() - measuring).max(0.0);
            interval_train += dt;
            self.state.train_seconds += dt;
            for ep in self.env.drain_episodes() {
                self.state.episode_return_sum += ep.episode_return;
                self.state.episodes += 1;
                for (column, value) in super::metrics::episode_terms(&ep) {
                    let sums = &mut self.state.episode_terms;
                    match sums.iter_mut().find(|(c, _)| c == column) {
                        Some((_, sum)) => *sum += value,
                        None => sums.push((column.to_string(), value)),
                    }
                }
            }
            let s = &mut self.state;
            for &(column, value) in &stats {
                match s.sums.iter_mut().find(|(c, _)| c == column) {
                    Some((_, sum)) => *sum += value,
                    None => s.sums.push((column.to_string(), value)),
                }
            }
            s.iterations_since_log += 1;
            let done = self.agent.counters().iterations;
            if is_log_point(done, total, self.config.log.points as u64) {
                self.write_pending(total * batch, bar.is_hidden())?;
                self.log_row(&stats, interval_train, started)?;
                interval_train = 0.0;
            }
            if done.is_multiple_of(self.checkpoint_every()) || done == total {
                self.write_pending(total * batch, bar.is_hidden())?;
                self.save_checkpoint(started)?;
            }
            bar.set_position(done * batch);
            bar.set_message(format!(
                "SPS {:.0} | return {} | eval {}",
                self.state_sps(),
                fmt_num(self.shown.0),
                fmt_num(self.shown.1)
            ));
        }
        self.write_pending(total * batch, bar.is_hidden())?;
        bar.finish_and_clear();
        self.finish(started)
    }

    /// Waits for the pending row's evaluation episodes, then writes the row (and its line,
    /// when there is no progress bar).
    fn write_pending(&mut self, total_steps: u64, no_bar: bool) -> Result<(), String> {
        let Some(PendingRow { mut row, eval }) = self.pending.take() else {
            return Ok(());
        };
        let eval_mean = mean_std(&eval.wait()?).0;
        row.set("eval_return", eval_mean);
        let episodic = row.get("episodic_return");
        self.state.curve.push((episodic, eval_mean));
        self.shown = (episodic, eval_mean);
        self.sink
            .write(&row)
            .map_err(|e| format!("cannot write metrics in {}: {e}", self.dir.display()))?;
        if self.verbosity == Verbosity::Normal && no_bar {
            eprintln!("{}", log_line(&row, total_steps));
        }
        Ok(())
    }

    fn state_sps(&self) -> f64 {
        let steps = self.agent.counters().env_steps as f64;
        if self.state.train_seconds > 0.0 {
            steps / self.state.train_seconds
        } else {
            0.0
        }
    }

    fn progress_bar(&self, steps: u64) -> ProgressBar {
        if self.verbosity == Verbosity::Quiet || !std::io::stderr().is_terminal() {
            return ProgressBar::hidden();
        }
        let bar = ProgressBar::new(steps);
        bar.set_style(
            ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {wide_bar} {pos}/{len} steps | {msg} | ETA {eta}",
            )
            .expect("a valid template"),
        );
        bar.set_position(self.agent.counters().env_steps);
        bar
    }

    /// `videos/step-<steps>.gif`: one greedy episode of the current policy on its own
    /// environment, seeded as the log point's first evaluation episode, drawn frame by frame.
    fn write_video(&mut self, steps: u64, seed: u64) -> Result<(), String> {
        let painter = crate::video::Painter::for_env(&self.config.env)?;
        let (_, traces) = super::evaluation::traces_of(
            self.agent.greedy_policy().as_mut(),
            &EvalEnv::of(&self.config),
            1,
            seed,
            self.config.log.eval_max_steps,
        )?;
        let dir = self.dir.join("videos");
        crate::output::ensure_dir(&dir)?;
        let path = dir.join(format!("step-{steps}.gif"));
        // Written beside, then renamed: a crash never leaves half a GIF under the name.
        let partial = dir.join(format!(".step-{steps}.gif.partial"));
        crate::video::write_gif(&partial, &painter, &traces, Default::default())?;
        std::fs::rename(&partial, &path)
            .map_err(|e| format!("cannot write {}: {e}", path.display()))
    }

    /// One log point: accumulated training stats and diagnostics, and its evaluation
    /// episodes started; the row waits in `pending` for their returns.
    fn log_row(
        &mut self,
        last: &IterationMetrics,
        train_seconds: f64,
        started: Instant,
    ) -> Result<(), String> {
        let c: Counters = self.agent.counters();
        let s = &mut self.state;
        let k = s.iterations_since_log.max(1) as f64;
        let mut row = Row::empty();
        row.set("step", c.env_steps as f64);
        row.set("iteration", c.iterations as f64);
        let episodic = if s.episodes > 0 {
            s.episode_return_sum / s.episodes as f64
        } else {
            f64::NAN
        };
        row.set("episodic_return", episodic);
        row.set("episodes", s.episodes as f64);
        for (column, sum) in &s.episode_terms {
            row.set(column, sum / s.episodes.max(1) as f64);
        }
        for (column, sum) in &s.sums {
            if !is_last_value(column) {
                row.set(column, sum / k);
            }
        }
        for &(column, value) in last {
            if is_last_value(column) {
                row.set(column, value);
            }
        }
        let steps_in_interval = s.iterations_since_log as f64 * self.agent.batch_size() as f64;
        row.set(
            "sps",
            if train_seconds > 0.0 {
                steps_in_interval / train_seconds
            } else {
                f64::NAN
            },
        );
        *s = RunnerState {
            log_points_written: s.log_points_written + 1,
            curve: std::mem::take(&mut s.curve),
            wall_seconds: s.wall_seconds,
            train_seconds: s.train_seconds,
            files: s.files.clone(),
            ..Default::default()
        };
        let log_index = self.state.log_points_written as u64;
        let eval_seed = mix64(self.config.seed ^ mix64(log_index ^ 0x4556_414c));
        let eval = self.evaluator.start(
            self.agent.greedy_policy(),
            EvalEnv::of(&self.config),
            self.config.log.eval_episodes,
            eval_seed,
            self.config.log.eval_max_steps,
        );
        let every = self.config.log.video_every as u64;
        if every > 0 && log_index.is_multiple_of(every) {
            self.write_video(c.env_steps, eval_seed)?;
        }
        if let Some(rep) = self
            .agent
            .diagnose(self.config.log.diagnostic_samples)
            .map_err(|e| format!("diagnostics at step {}: {e}", c.env_steps))?
        {
            let d = &rep.embedding;
            row.set("sigreg", d.sigreg);
            row.set("sigreg_real", d.sigreg_real);
            row.set("sigreg_imag", d.sigreg_imag);
            row.set("srank", d.srank as f64);
            row.set("effective_rank", d.effective_rank);
            row.set("feature_rank", d.feature_rank);
            row.set("eigenvalue_entropy", d.eigenvalue_entropy);
            row.set("pca_rank", d.pca_rank as f64);
            row.set("condition_number", d.condition_number);
            row.set("pc1_variance", d.pc1_variance);
            row.set(
                "dormant_encoder_pct",
                rep.dormant_encoder_pct.unwrap_or(f64::NAN),
            );
            row.set(
                "dormant_encoder_channel_pct",
                rep.dormant_encoder_channel_pct.unwrap_or(f64::NAN),
            );
            row.set("dormant_trunk_pct", rep.dormant_trunk_pct);
        }
        row.set(
            "wall_seconds",
            self.state.wall_seconds + started.elapsed().as_secs_f64(),
        );
        self.pending = Some(PendingRow { row, eval });
        Ok(())
    }

    fn save_checkpoint(&mut self, started: Instant) -> Result<(), String> {
        self.state.files = self.sink.lengths().map_err(|e| {
            format!(
                "cannot read the metrics' sizes in {}: {e}",
                self.dir.display()
            )
        })?;
        let mut runner = self.state.clone();
        runner.wall_seconds += started.elapsed().as_secs_f64();
        let agent = self.agent.snapshot();
        let ckpt = Checkpoint {
            params: agent.params,
            optimizer: agent.optimizer.tensors,
            state: CheckpointState {
                agent: self.agent.name().into(),
                env_id: self.config.env.clone(),
                agent_state: agent.extra,
                counters: agent.counters,
                optimizer_step: agent.optimizer.step,
                layout: self
                    .agent
                    .param_layout()
                    .slots
                    .iter()
                    .map(|s| (s.name.clone(), s.shape.clone()))
                    .collect(),
                env: self.env.save_state(),
                runner: serde_json::to_value(&runner).expect("runner state serializes"),
            },
        };
        let dir = self.dir.join("checkpoints");
        checkpoint::save(
            &checkpoint::path_for(&dir, agent.counters.iterations),
            &ckpt,
        )?;
        let all = checkpoint::list(&dir);
        let excess = all.len().saturating_sub(self.config.checkpoint.keep);
        for old in &all[..excess] {
            let _ = std::fs::remove_file(old);
        }
        Ok(())
    }

    /// The error for a failed iteration; a divergence also leaves a `summary.json` saying so.
    /// The last log point's row is written first (its evaluation episodes played the
    /// parameters from before the failure).
    fn fail(&mut self, error: AgentError, started: Instant, total_steps: u64) -> String {
        if let Err(e) = self.write_pending(total_steps, false) {
            eprintln!("warning: the last log point's row was not written: {e}");
        }
        let last = checkpoint::list(&self.dir.join("checkpoints")).pop();
        let keep = match &last {
            Some(p) => format!("the last good checkpoint is {}", p.display()),
            None => "no checkpoint was written yet".to_string(),
        };
        let message = format!(
            "{error}. Metrics up to the last log point are in {}; {keep}",
            self.dir.join("metrics.csv").display()
        );
        if matches!(error, AgentError::NonFinite { .. }) {
            let summary = serde_json::json!({
                "status": "diverged",
                "error": message,
                "env": self.config.env,
                "seed": self.config.seed,
                "reg_coef": self.config.reg_coef,
                "steps": self.agent.counters().env_steps,
                "wall_seconds": self.state.wall_seconds + started.elapsed().as_secs_f64(),
            });
            let _ = write_atomic(
                &self.dir.join("summary.json"),
                serde_json::to_string_pretty(&summary)
                    .unwrap_or_default()
                    .as_bytes(),
            );
        }
        message
    }

    fn finish(self, started: Instant) -> Result<Summary, String> {
        let eval_seed = mix64(self.config.seed ^ 0x4649_4e41_4c);
        let returns = greedy_returns(
            self.agent.as_ref(),
            &self.config,
            self.config.log.final_eval_episodes,
            eval_seed,
            self.config.log.eval_max_steps,
        )?;
        let (final_eval_return, final_eval_std) = mean_std(&returns);
        let wall_seconds = self.state.wall_seconds + started.elapsed().as_secs_f64();
        let c = self.agent.counters();
        let summary = Summary {
            status: "finished".into(),
            env: self.config.env.clone(),
            seed: self.config.seed,
            reg_coef: self.config.reg_coef,
            final_eval_return,
            final_eval_std,
            auc_return: finite_mean(self.state.curve.iter().map(|c| c.0)),
            auc_eval_return: finite_mean(self.state.curve.iter().map(|c| c.1)),
            steps: c.env_steps,
            iterations: c.iterations,
            wall_seconds,
            sps: c.env_steps as f64 / wall_seconds,
            train_sps: c.env_steps as f64 / self.state.train_seconds.max(1e-9),
            engine: self.agent.engine().to_string(),
            threads: rayon::current_num_threads(),
            final_eval_human_normalized: isorl_envs::atari::game_of_id(&self.config.env)
                .map(|g| g.human_normalized(final_eval_return)),
        };
        let json =
            serde_json::to_string_pretty(&summary_json(&summary)).expect("summary serializes");
        write_atomic(&self.dir.join("summary.json"), json.as_bytes())
            .map_err(|e| format!("cannot write summary.json: {e}"))?;
        // The figure is a convenience: a drawing failure must not fail a finished run.
        let figure = self.dir.join("curves.png");
        let drawn = super::metrics::read_csv(&self.dir.join("metrics.csv")).and_then(|rows| {
            super::plots::curves_figure(&figure, &[(self.config.name.clone(), rows)])
        });
        if let Err(e) = drawn.and_then(|()| crate::html::write_run_page(&self.dir)) {
            if self.verbosity == Verbosity::Normal {
                eprintln!("warning: {e}");
            }
        }
        Ok(summary)
    }
}

/// The summary as JSON, with `null` where a value is not a number.
pub fn summary_json(s: &Summary) -> serde_json::Value {
    let mut v = serde_json::to_value(s).expect("summary serializes");
    if let Some(obj) = v.as_object_mut() {
        for (_, x) in obj.iter_mut() {
            if x.as_f64().is_some_and(|f| !f.is_finite()) {
                *x = serde_json::Value::Null;
            }
        }
    }
    v
}

fn fmt_num(x: f64) -> String {
    if x.is_finite() {
        format!("{x:.1}")
    } else {
        "-".into()
    }
}

/// The plain log line of a row (no terminal).
fn log_line(row: &Row, total: u64) -> String {
    let step = row.get("step");
    // The agent's main loss: PQN's TD loss or PPO's policy loss.
    let (loss_name, loss) = if row.get("td_loss").is_finite() {
        ("td_loss", row.get("td_loss"))
    } else {
        ("policy_loss", row.get("policy_loss"))
    };
    format!(
        "step {:.0}/{total} ({:.0}%) return {} eval {} {loss_name} {:.4} sigreg {} feature_rank {} dormant_trunk {}% sps {:.0}",
        step,
        100.0 * step / total as f64,
        fmt_num(row.get("episodic_return")),
        fmt_num(row.get("eval_return")),
        loss,
        if row.get("sigreg").is_finite() { format!("{:.4}", row.get("sigreg")) } else { "-".into() },
        fmt_num(row.get("feature_rank")),
        fmt_num(row.get("dormant_trunk_pct")),
        row.get("sps"),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_points_are_evenly_spaced_and_include_the_last_iteration() {
        let points: Vec<u64> = (1..=100).filter(|&d| is_log_point(d, 100, 50)).collect();
        assert_eq!(points.len(), 50);
        assert_eq!(points[0], 2);
        assert_eq!(*points.last().unwrap(), 100);
        let few: Vec<u64> = (1..=7).filter(|&d| is_log_point(d, 7, 50)).collect();
        assert_eq!(few, (1..=7).collect::<Vec<_>>());
        let odd: Vec<u64> = (1..=10).filter(|&d| is_log_point(d, 10, 3)).collect();
        assert_eq!(odd.len(), 3);
        assert_eq!(*odd.last().unwrap(), 10);
    }
}
