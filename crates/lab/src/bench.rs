//! Timing benchmarks behind `isorl bench`. Each returns plain rows; the binary prints them.
//!
//! Timings on small CPU machines are noisy, so each measurement interleaves the variants
//! (A, B, C, A, B, C, ...) and reports medians.

use std::time::Instant;

use burn::tensor::{Device, Distribution, Tensor};
use isorl_agents::nets::MlpTrunkConfig;
use isorl_geometry::SigRegConfig;
use serde::Serialize;

/// One batch size of the SIGReg benchmark. Times are medians in milliseconds of one
/// forward + backward.
#[derive(Debug, Clone, Serialize)]
pub struct SigRegBenchRow {
    /// Batch size B.
    pub batch: usize,
    /// Embedding width D.
    pub dim: usize,
    /// SIGReg alone on a leaf embedding.
    pub sigreg_ms: f64,
    /// The trunk alone, with a squared-output task loss.
    pub trunk_ms: f64,
    /// The trunk with SIGReg added on its output.
    pub trunk_with_sigreg_ms: f64,
    /// `sigreg_ms / trunk_ms`.
    pub sigreg_share: f64,
    /// `(trunk_with_sigreg_ms − trunk_ms) / trunk_ms`: what SIGReg adds to a training step.
    pub overhead: f64,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// The median of `v` (the mean of the middle two of an even count); NaN when empty.
pub fn median_of(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        median(v.to_vec())
    }
}

fn time_ms(f: impl FnOnce()) -> f64 {
    let start = Instant::now();
    f();
    start.elapsed().as_secs_f64() * 1e3
}

/// SIGReg (K, T from `sigreg`) against the paper's trunk (`trunk`) on batches of `dim`-wide
/// inputs, `rounds` interleaved rounds after `warmup` unmeasured ones. `device` must have
/// autodiff on.
pub fn sigreg(
    device: &Device,
    sigreg: &SigRegConfig,
    trunk: &MlpTrunkConfig,
    batches: &[usize],
    rounds: usize,
    warmup: usize,
) -> Result<Vec<SigRegBenchRow>, String> {
    let reg = sigreg.build(0).map_err(|e| e.to_string())?;
    device.seed(0);
    let net = trunk.init(trunk.width, device);
    let dim = trunk.width;
    let mut rows = Vec::new();
    for &batch in batches {
        let x = Tensor::<2>::random([batch, dim], Distribution::Normal(0.0, 1.0), device);
        let mut step = 0u64;
        let mut run_sigreg = || {
            let z = x.clone().require_grad();
            let out = reg.forward(z.clone(), step);
            let grads = out.total.backward();
            let _ = z.grad(&grads).map(|g| g.into_data());
            step += 1;
        };
        let run_trunk = |with_sigreg: bool, step: u64| {
            let z = net.forward(x.clone());
            let mut loss = z.clone().square().mean();
            if with_sigreg {
                loss = loss + reg.forward(z, step).total;
            }
            let grads = loss.backward();
            // Reading one gradient forces the whole backward to have run.
            let w = &net.weights()[0];
            let _ = w.grad(&grads).map(|g| g.into_data());
        };
        let (mut a, mut b, mut c) = (Vec::new(), Vec::new(), Vec::new());
        for round in 0..warmup + rounds {
            let ta = time_ms(&mut run_sigreg);
            let tb = time_ms(|| run_trunk(false, round as u64));
            let tc = time_ms(|| run_trunk(true, round as u64));
            if round >= warmup {
                a.push(ta);
                b.push(tb);
                c.push(tc);
            }
        }
        let (sigreg_ms, trunk_ms, trunk_with_sigreg_ms) = (median(a), median(b), median(c));
        rows.push(SigRegBenchRow {
            batch,
            dim,
            sigreg_ms,
            trunk_ms,
            trunk_with_sigreg_ms,
            sigreg_share: sigreg_ms / trunk_ms,
            overhead: (trunk_with_sigreg_ms - trunk_ms) / trunk_ms,
        });
    }
    Ok(rows)
}

/// Random-action throughput of one environment id through the vector env.
#[derive(Debug, Clone, Serialize)]
pub struct EnvBenchResult {
    /// Environment id.
    pub env: String,
    /// Number of environments stepped together.
    pub num_envs: usize,
    /// Environment steps taken (a multiple of `num_envs`).
    pub steps: usize,
    /// Environment steps per second, observations included.
    pub steps_per_second: f64,
    /// Agent-step frames per second (Atari: steps × frame skip, as ale-py and envpool
    /// report); equal to `steps_per_second` elsewhere.
    pub frames_per_second: f64,
    /// Atari: every frame the emulators ran per second, the no-op starts, FIRE presses and
    /// game resets included (what the hardware did); absent elsewhere.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub emulated_frames_per_second: Option<f64>,
    /// Episodes finished.
    pub episodes: usize,
    /// Mean raw return of the finished episodes (NaN, serialised null, if none).
    pub mean_return: f64,
    /// Mean length of the finished episodes (NaN if none).
    pub mean_length: f64,
}

/// Steps `num_envs` copies of `id` with uniform random actions for at least `steps`
/// environment steps; `parallel` overrides the vector env's automatic choice.
pub fn envs(
    id: &str,
    num_envs: usize,
    steps: usize,
    seed: u64,
    parallel: Option<isorl_envs::Parallelism>,
) -> Result<EnvBenchResult, String> {
    use isorl_envs::{make, Actions, Parallelism, Space, SyncVecEnv, VecEnv};
    use rand::{rngs::SmallRng, RngExt, SeedableRng};

    if num_envs == 0 || num_envs > isorl_envs::registry::MAX_VEC_ENVS {
        return Err(format!(
            "--num-envs {num_envs}: must be 1 to {}",
            isorl_envs::registry::MAX_VEC_ENVS
        ));
    }
    if steps == 0 {
        return Err("--steps must be at least 1".into());
    }
    let atari = isorl_envs::atari::AtariOptions::default();
    let frame_skip = if isorl_envs::atari::games::looks_atari(id) {
        atari.frame_skip
    } else {
        1
    };
    let mut v: Box<dyn VecEnv> = match parallel {
        Some(Parallelism::From(k)) if frame_skip == 1 => {
            make(id).map_err(|e| e.to_string())?;
            Box::new(
                SyncVecEnv::new(num_envs, || make(id).expect("checked above"))
                    .with_parallel_threshold(k),
            )
        }
        _ => isorl_envs::make_vec(id, num_envs, &atari).map_err(|e| e.to_string())?,
    };
    let space = v.action_space();
    let mut rng = SmallRng::seed_from_u64(seed ^ 0xbe4c);
    v.reset(seed);
    let iterations = steps.div_ceil(num_envs).max(1);
    let mut discrete = vec![0u32; num_envs];
    let mut continuous = Vec::new();
    // Actions are drawn up front per iteration but outside the timed region's inner loop cost
    // is negligible next to stepping; they are part of what a random policy costs.
    let start = Instant::now();
    let frames_before = v.emulator_frames();
    let mut episodes = Vec::new();
    for _ in 0..iterations {
        match &space {
            Space::Discrete(n) => {
                for a in discrete.iter_mut() {
                    *a = rng.random_range(0..*n as u32);
                }
                v.step(Actions::Discrete(&discrete))
                    .map_err(|e| e.to_string())?;
            }
            Space::Box { low, high, .. } => {
                continuous.clear();
                for _ in 0..num_envs {
                    for (l, h) in low.iter().zip(high) {
                        continuous.push(l + (h - l) * rng.random::<f32>());
                    }
                }
                v.step(Actions::Continuous(&continuous))
                    .map_err(|e| e.to_string())?;
            }
        }
        episodes.extend(v.drain_episodes());
    }
    let elapsed = start.elapsed().as_secs_f64();
    let n = episodes.len() as f64;
    let total = iterations * num_envs;
    Ok(EnvBenchResult {
        env: id.to_string(),
        num_envs,
        steps: total,
        steps_per_second: total as f64 / elapsed,
        frames_per_second: (total * frame_skip) as f64 / elapsed,
        emulated_frames_per_second: v
            .emulator_frames()
            .zip(frames_before)
            .map(|(after, before)| (after - before) as f64 / elapsed),
        episodes: episodes.len(),
        mean_return: episodes.iter().map(|e| e.episode_return).sum::<f64>() / n,
        mean_length: episodes.iter().map(|e| e.length as f64).sum::<f64>() / n,
    })
}

/// One case of the training-speed benchmark.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TrainBenchRow {
    /// Preset.
    pub preset: String,
    /// Environment.
    pub env: String,
    /// λ_sig.
    pub reg_coef: f64,
    /// The engine that ran (`host` or `burn`), from the run summary.
    pub engine: String,
    /// Environment steps timed.
    pub steps: u64,
    /// Steps per second of rollouts and updates (evaluation and diagnostics off): the median
    /// of `train_sps_runs`.
    pub train_sps: f64,
    /// Every repeat's steps per second, in the order they ran.
    pub train_sps_runs: Vec<f64>,
}

/// Trains each `(preset, env, λ_sig)` for `steps` with evaluation and checkpoints minimal,
/// in a temporary folder, and reports the training throughput. `set` holds further config
/// overrides (`KEY=VALUE`: the engine, the backend).
///
/// With `repeats > 1` the cases run in interleaved rounds (all cases, then all again) and
/// each row reports the median: this machine's throughput drifts by ±25 % over minutes, and
/// interleaving puts a baseline and its SIGReg twin under the same drift.
pub fn train_speed(
    cases: &[(String, String, f64)],
    steps: u64,
    set: &[String],
    repeats: usize,
) -> Result<Vec<TrainBenchRow>, String> {
    let mut rows: Vec<Option<TrainBenchRow>> = vec![None; cases.len()];
    for round in 0..repeats.max(1) {
        for i in round_order(round, cases.len()) {
            let row = train_speed_once(&cases[i], steps, set)?;
            match &mut rows[i] {
                Some(r) => r.train_sps_runs.push(row.train_sps),
                slot => *slot = Some(row),
            }
        }
    }
    let mut rows: Vec<TrainBenchRow> = rows.into_iter().flatten().collect();
    for r in &mut rows {
        r.train_sps = median(r.train_sps_runs.clone());
    }
    Ok(rows)
}

/// The order of the cases in round `round`: as given in even rounds, reversed in odd ones.
/// Why: a pair (baseline, SIGReg) always runs back to back, but a fixed order would give one
/// of them every first slot of a round (warm-ups, the machine's drift within a round); with
/// the order alternating, such effects fall on each side equally often.
pub fn round_order(round: usize, cases: usize) -> Vec<usize> {
    if round.is_multiple_of(2) {
        (0..cases).collect()
    } else {
        (0..cases).rev().collect()
    }
}

/// SIGReg's overhead measured round by round: for each round, the baseline's steps per
/// second over its SIGReg twin's from the same round (they ran back to back), minus one.
/// Returns (median, lowest, highest) over the rounds. Why beside the ratio of medians: the
/// machine's speed drifts between rounds by more than the overhead being measured, and a
/// pair from one round shares its drift.
pub fn paired_overhead(base: &TrainBenchRow, with_sigreg: &TrainBenchRow) -> (f64, f64, f64) {
    let (mid, lo, hi) = paired_ratio(&base.train_sps_runs, &with_sigreg.train_sps_runs);
    (mid - 1.0, lo - 1.0, hi - 1.0)
}

/// `a[r] / b[r]` for each round `r` both ran: (median, lowest, highest).
pub fn paired_ratio(a: &[f64], b: &[f64]) -> (f64, f64, f64) {
    let ratios: Vec<f64> = a.iter().zip(b).map(|(x, y)| x / y).collect();
    let lo = ratios.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = ratios.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (median_of(&ratios), lo, hi)
}

/// One case of the thread-scaling benchmark.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ThreadScalingRow {
    /// Preset.
    pub preset: String,
    /// Environment.
    pub env: String,
    /// λ_sig.
    pub reg_coef: f64,
    /// The engine that ran.
    pub engine: String,
    /// Environment steps timed per run.
    pub steps: u64,
    /// The thread counts, in the order given.
    pub threads: Vec<usize>,
    /// Per thread count, every round's steps per second.
    pub train_sps_runs: Vec<Vec<f64>>,
    /// Per thread count, the speed over the first count's from the same round: (median,
    /// lowest, highest) over the rounds. The first is (1, 1, 1).
    pub speedups: Vec<(f64, f64, f64)>,
    /// With side-by-side runs asked for, per thread count `N`, every round's summed steps per
    /// second of `N` one-thread copies of the run trained at once (empty for a count of 1 and
    /// without them).
    pub side_by_side_sps_runs: Vec<Vec<f64>>,
    /// Per thread count `N`, the side-by-side copies' summed speed over the one-thread run of
    /// the same round, paired like `speedups`: what the machine gives `N` independent copies
    /// of this work, so the ceiling of its `N`-thread speed-up. `None` where not measured.
    pub side_by_side: Vec<Option<(f64, f64, f64)>>,
}

/// One rayon pool per thread count of `counts`, in order; an error for no counts.
fn thread_pools(counts: &[usize]) -> Result<Vec<rayon::ThreadPool>, String> {
    if counts.is_empty() {
        return Err("no thread counts to compare".into());
    }
    counts
        .iter()
        .map(|&n| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .map_err(|e| format!("cannot start {n} worker threads: {e}"))
        })
        .collect()
}

/// Trains each `(preset, env, λ_sig)` at every thread count of `counts`, each run in a pool of
/// that many workers, for `repeats` rounds. Within a round a case's counts run back to back
/// (in reversed order every other round), and the speed-up is taken within the round: the
/// machine's speed drifts between rounds by more than the difference between neighbouring
/// counts' runs.
///
/// With `side_by_side`, each round also trains, for every count `N > 1`, `N` one-thread
/// copies of the run at once (see [`side_by_side_speed`]). A shared or oversubscribed machine
/// (virtual CPUs on busy hosts, SMT siblings, a shared memory bus) gives independent work less
/// than `N` times one thread's speed; that is the most the `N`-thread run can reach.
pub fn thread_scaling(
    cases: &[(String, String, f64)],
    counts: &[usize],
    steps: u64,
    repeats: usize,
    side_by_side: bool,
) -> Result<Vec<ThreadScalingRow>, String> {
    if side_by_side && counts.first().is_some_and(|&c| c != 1) {
        return Err(format!(
            "side-by-side runs are compared with one thread: the first count must be 1, not {}",
            counts[0]
        ));
    }
    let pools = thread_pools(counts)?;
    let mut rows = Vec::with_capacity(cases.len());
    for case in cases {
        let mut runs = vec![Vec::new(); counts.len()];
        let mut beside = vec![Vec::new(); counts.len()];
        let mut engine = String::new();
        for round in 0..repeats.max(1) {
            for k in round_order(round, counts.len()) {
                let row = pools[k].install(|| train_speed_once(case, steps, &[]))?;
                engine = row.engine;
                runs[k].push(row.train_sps);
                if side_by_side && counts[k] > 1 {
                    beside[k].push(side_by_side_speed(case, steps, counts[k])?);
                }
            }
        }
        let speedups = runs.iter().map(|r| paired_ratio(r, &runs[0])).collect();
        let side_by_side = beside
            .iter()
            .map(|b| (!b.is_empty()).then(|| paired_ratio(b, &runs[0])))
            .collect();
        rows.push(ThreadScalingRow {
            preset: case.0.clone(),
            env: case.1.clone(),
            reg_coef: case.2,
            engine,
            steps,
            threads: counts.to_vec(),
            train_sps_runs: runs,
            speedups,
            side_by_side_sps_runs: beside,
            side_by_side,
        });
    }
    Ok(rows)
}

/// The summed steps per second of `copies` one-thread copies of the run of `case`, each on a
/// thread and a one-thread pool of its own, all started at once. The copies train the same
/// run, so their training windows overlap but for their start-up's jitter.
pub fn side_by_side_speed(
    case: &(String, String, f64),
    steps: u64,
    copies: usize,
) -> Result<f64, String> {
    let speeds: Vec<Result<f64, String>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..copies)
            .map(|_| {
                scope.spawn(move || {
                    let pool = rayon::ThreadPoolBuilder::new()
                        .num_threads(1)
                        .build()
                        .map_err(|e| format!("cannot start a worker thread: {e}"))?;
                    pool.install(|| train_speed_once(case, steps, &[]))
                        .map(|row| row.train_sps)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err("a side-by-side copy panicked".into()))
            })
            .collect()
    });
    speeds.into_iter().sum()
}

fn train_speed_once(
    case: &(String, String, f64),
    steps: u64,
    set: &[String],
) -> Result<TrainBenchRow, String> {
    use crate::train::{self, ConfigSource, Overrides, Verbosity};
    let (preset, env, coef) = case;
    {
        let overrides = Overrides {
            env: Some(env.clone()),
            steps: Some(steps),
            sigreg: Some(*coef),
            set: [
                "log.eval_episodes=0",
                "log.final_eval_episodes=0",
                "log.points=2",
            ]
            .into_iter()
            .map(String::from)
            .chain(set.iter().cloned())
            .collect(),
            ..Default::default()
        };
        let config = train::resolve(ConfigSource::Preset(preset), &overrides)?;
        // A folder of its own per run: runs of one process may train at once (side-by-side
        // copies, tests on several threads).
        static RUNS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let run = RUNS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let dir =
            std::env::temp_dir().join(format!("isorl-bench-train-{}-{run}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let result = train::train(config, Some(&dir), Verbosity::Quiet);
        let _ = std::fs::remove_dir_all(&dir);
        let (_, summary) = result?;
        Ok(TrainBenchRow {
            preset: preset.clone(),
            env: env.clone(),
            reg_coef: *coef,
            engine: summary.engine.clone(),
            steps: summary.steps,
            train_sps: summary.train_sps,
            train_sps_runs: vec![summary.train_sps],
        })
    }
}

/// One finished run of the learning benchmark.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LearningRow {
    /// λ_sig.
    pub reg_coef: f64,
    /// Seed.
    pub seed: u64,
    /// Mean greedy return after training.
    pub final_eval_return: f64,
    /// Mean of the training-return curve (docs/algorithms.md §8).
    pub auc_return: f64,
    /// Mean of the greedy-return curve.
    pub auc_eval_return: f64,
    /// Feature rank at the last log point.
    pub final_feature_rank: f64,
    /// Dormant trunk units (%) at the last log point.
    pub final_dormant_trunk_pct: f64,
    /// Its run folder.
    pub dir: String,
}

/// Trains `preset` (on `env` if given) for every λ_sig in `coefs` and seed in `seeds` into
/// `out/<label>-l<λ>-s<seed>`, and draws `out/curves.png` with every run.
pub fn learning(
    preset: &str,
    env: Option<&str>,
    steps: Option<u64>,
    coefs: &[f64],
    seeds: &[u64],
    out: &std::path::Path,
) -> Result<Vec<LearningRow>, String> {
    use crate::train::{self, metrics, plots, ConfigSource, Overrides, Verbosity};
    crate::output::ensure_dir(out)?;
    let mut rows = Vec::new();
    let mut curves = Vec::new();
    for &coef in coefs {
        for &seed in seeds {
            let overrides = Overrides {
                env: env.map(str::to_string),
                seed: Some(seed),
                steps,
                sigreg: Some(coef),
                ..Default::default()
            };
            let config = train::resolve(ConfigSource::Preset(preset), &overrides)?;
            let label = format!("{}-l{coef}-s{seed}", config.env.replace('/', "_"));
            let dir = out.join(&label);
            if dir.exists() {
                return Err(format!("{} exists; choose another --out", dir.display()));
            }
            let (_, summary) = train::train(config, Some(&dir), Verbosity::Quiet)?;
            let metrics = metrics::read_csv(&dir.join("metrics.csv"))?;
            let last = metrics.last().cloned().unwrap_or_else(metrics::Row::empty);
            rows.push(LearningRow {
                reg_coef: coef,
                seed,
                final_eval_return: summary.final_eval_return,
                auc_return: summary.auc_return,
                auc_eval_return: summary.auc_eval_return,
                final_feature_rank: last.get("feature_rank"),
                final_dormant_trunk_pct: last.get("dormant_trunk_pct"),
                dir: dir.display().to_string(),
            });
            curves.push((label, metrics));
        }
    }
    plots::curves_figure(&out.join("curves.png"), &curves)?;
    Ok(rows)
}

#[cfg(test)]
mod paired_tests {
    use super::*;

    fn row(runs: &[f64]) -> TrainBenchRow {
        TrainBenchRow {
            preset: "p".into(),
            env: "e".into(),
            reg_coef: 0.0,
            engine: "auto".into(),
            steps: 1,
            train_sps: median(runs.to_vec()),
            train_sps_runs: runs.to_vec(),
        }
    }

    #[test]
    fn paired_overhead_compares_runs_of_the_same_round() {
        // The machine halves its speed in round 2; each round's pair shows 10 % and 4 %.
        let base = row(&[110.0, 52.0, 100.0]);
        let sig = row(&[100.0, 50.0, 100.0]);
        let (mid, lo, hi) = paired_overhead(&base, &sig);
        assert!((mid - 0.04).abs() < 1e-12, "{mid}");
        assert!(
            (lo - 0.0).abs() < 1e-12 && (hi - 0.1).abs() < 1e-12,
            "{lo} {hi}"
        );
    }

    #[test]
    fn the_median_of_an_even_count_is_the_mean_of_the_middle_two() {
        assert_eq!(median_of(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median_of(&[4.0, 1.0, 3.0, 2.0]), 2.5);
        assert!(median_of(&[]).is_nan());
    }

    #[test]
    fn thread_scaling_trains_every_count_in_every_round() {
        let cases = [("pqn-cartpole".to_string(), "CartPole-v1".to_string(), 1.0)];
        let rows = thread_scaling(&cases, &[1, 2], 2 * 32 * 64, 3, false).unwrap();
        assert_eq!(rows.len(), 1);
        let r = &rows[0];
        assert_eq!(r.threads, vec![1, 2]);
        assert_eq!(r.engine, "host");
        assert!(r.train_sps_runs.iter().all(|runs| runs.len() == 3));
        assert!(r.train_sps_runs.iter().flatten().all(|&s| s > 0.0));
        assert_eq!(r.speedups[0], (1.0, 1.0, 1.0));
        let (mid, lo, hi) = r.speedups[1];
        assert!(lo <= mid && mid <= hi && lo > 0.0, "{:?}", r.speedups);
        assert!(r.side_by_side.iter().all(Option::is_none));
        assert!(thread_scaling(&cases, &[], 512, 1, false).is_err());
    }

    #[test]
    fn acting_speed_times_every_count_in_every_round_with_the_inference_cut() {
        let cases = [
            ("pqn-cartpole".to_string(), "CartPole-v1".to_string()),
            ("ppo-minatar".to_string(), "Breakout-MinAtar".to_string()),
        ];
        let rows = acting_speed(&cases, &[1, 2], 3, 2).unwrap();
        assert_eq!(rows.len(), 2);
        // pqn-cartpole's 32 envs are one chunk; ppo-minatar's 64 are two for inference.
        assert_eq!((rows[0].rows, rows[0].chunk_rows), (32, 32));
        assert_eq!((rows[1].rows, rows[1].chunk_rows), (64, 32));
        assert_eq!(rows[1].params, 477_268);
        for r in &rows {
            assert!(r.ms_runs.iter().all(|runs| runs.len() == 2), "{r:?}");
            assert!(r.ms_runs.iter().flatten().all(|&ms| ms > 0.0), "{r:?}");
            assert_eq!(r.speedups[0], (1.0, 1.0, 1.0));
        }
        assert!(acting_speed(&cases, &[], 3, 1).is_err());
        let unknown = [("no-such-preset".to_string(), "CartPole-v1".to_string())];
        assert!(acting_speed(&unknown, &[1], 3, 1).is_err());
    }

    #[test]
    fn side_by_side_copies_are_measured_for_each_count_above_one() {
        let cases = [("pqn-cartpole".to_string(), "CartPole-v1".to_string(), 0.0)];
        let rows = thread_scaling(&cases, &[1, 3, 2], 32 * 64, 2, true).unwrap();
        let r = &rows[0];
        assert!(r.side_by_side_sps_runs[0].is_empty() && r.side_by_side[0].is_none());
        for k in 1..3 {
            assert_eq!(
                r.side_by_side_sps_runs[k].len(),
                2,
                "count {}",
                r.threads[k]
            );
            assert!(r.side_by_side_sps_runs[k].iter().all(|&s| s > 0.0));
            let (mid, lo, hi) = r.side_by_side[k].expect("measured");
            assert!(lo <= mid && mid <= hi && lo > 0.0, "{:?}", r.side_by_side);
        }
        let err = thread_scaling(&cases, &[2, 1], 512, 1, true).unwrap_err();
        assert!(err.contains("first count must be 1"), "{err}");
    }

    #[test]
    fn rounds_alternate_the_order_of_the_cases_and_keep_pairs_adjacent() {
        assert_eq!(round_order(0, 4), vec![0, 1, 2, 3]);
        assert_eq!(round_order(1, 4), vec![3, 2, 1, 0]);
        assert_eq!(round_order(2, 4), vec![0, 1, 2, 3]);
        // Each (baseline, SIGReg) pair (2i, 2i + 1) runs back to back in every round.
        for round in 0..4 {
            let order = round_order(round, 6);
            for pair in order.chunks(2) {
                assert_eq!(pair[0] / 2, pair[1] / 2, "round {round}: {order:?}");
            }
        }
    }
}

/// One optimizer of the optimizer benchmark: milliseconds per update on a preset's network.
#[derive(Debug, Clone, Serialize)]
pub struct OptimizerBenchRow {
    /// `adam`, `radam` or `kron`.
    pub optimizer: String,
    /// Which part of a run: `start` (Kron fits its preconditioner every step, its first 500
    /// steps) or `steady` (Kron's update probability at its 0.03 floor, step ≥ 5 000); Adam's
    /// steps cost the same in both.
    pub phase: String,
    /// What is timed: `update` (the optimizer alone), or a gradient step's whole tail after
    /// the backward — the gradient's measures, the clip to norm 1 and the update — done
    /// `separate` (a pass scaling the gradient, then the update, and a copy of the gradient
    /// kept for the next step's cosine) or `fused` (as the agents do it: the clip factor
    /// applied as the optimizer reads the gradient, the kept gradient swapped in).
    pub tail: String,
    /// Updates timed.
    pub steps: usize,
    /// Median over rounds of the mean milliseconds per update.
    pub ms_per_step: f64,
    /// Every round's mean, in the order they ran.
    pub ms_runs: Vec<f64>,
}

/// One case of the acting benchmark.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ActingBenchRow {
    /// Preset.
    pub preset: String,
    /// Environment.
    pub env: String,
    /// Rows of each forward: the preset's `num_envs`, one observation per environment.
    pub rows: usize,
    /// The agent's parameters: those of the network that acts, for the benchmarked presets
    /// (each has one network; PPO with separate actor and critic networks would count both).
    pub params: usize,
    /// Rows per chunk the forward is cut into ([`isorl_agents::chunks::inference_chunk_rows`]
    /// of `rows` and `params`).
    pub chunk_rows: usize,
    /// The thread counts, in the order given.
    pub threads: Vec<usize>,
    /// Per thread count, every round's mean milliseconds per forward.
    pub ms_runs: Vec<Vec<f64>>,
    /// Per thread count, the first count's time over this count's from the same round:
    /// (median, lowest, highest). The first is (1, 1, 1).
    pub speedups: Vec<(f64, f64, f64)>,
}

/// Times the acting forward of each `(preset, env)`: the greedy policy's forward over one
/// observation per environment of a freshly reset vector env (the forward a rollout step and
/// an evaluation step make; PPO samples from the same outputs), `forwards` times per round at
/// every thread count of `counts`, counts back to back in each round (in reversed order every
/// other round) and the speed-up paired by round.
pub fn acting_speed(
    cases: &[(String, String)],
    counts: &[usize],
    forwards: usize,
    repeats: usize,
) -> Result<Vec<ActingBenchRow>, String> {
    use crate::train::{self, ConfigSource, Overrides};
    let pools = thread_pools(counts)?;
    let device = crate::device::BackendChoice::Flex.device(true)?;
    let mut rows = Vec::with_capacity(cases.len());
    for (preset, env_id) in cases {
        let overrides = Overrides {
            env: Some(env_id.clone()),
            ..Default::default()
        };
        let config = train::resolve(ConfigSource::Preset(preset), &overrides)?;
        let n = config.num_envs();
        let mut env =
            isorl_envs::make_vec(&config.env, n, &config.atari).map_err(|e| e.to_string())?;
        env.reset(config.seed);
        let agent = train::agent::build_agent(&config, env.as_ref(), &device)?;
        let params = agent.param_layout().len();
        let obs = env.observations().to_vec();
        let mut runs = vec![Vec::new(); counts.len()];
        for round in 0..repeats.max(1) {
            for k in round_order(round, counts.len()) {
                let mut policy = agent.greedy_policy();
                let ms = pools[k].install(|| {
                    for _ in 0..3 {
                        std::hint::black_box(policy.greedy_actions(&obs, n));
                    }
                    time_ms(|| {
                        for _ in 0..forwards.max(1) {
                            std::hint::black_box(policy.greedy_actions(&obs, n));
                        }
                    })
                });
                runs[k].push(ms / forwards.max(1) as f64);
            }
        }
        let speedups = runs.iter().map(|r| paired_ratio(&runs[0], r)).collect();
        rows.push(ActingBenchRow {
            preset: preset.clone(),
            env: env_id.clone(),
            rows: n,
            params,
            chunk_rows: isorl_agents::chunks::inference_chunk_rows(n, params),
            threads: counts.to_vec(),
            ms_runs: runs,
            speedups,
        });
    }
    Ok(rows)
}

/// The parameter layout of `preset` (on `env`, default the preset's): the shapes an
/// optimizer sees, for this benchmark and for `scripts/bench_kron_vs_kron_torch.py`.
pub fn preset_layout(
    preset: &str,
    env: Option<&str>,
) -> Result<isorl_agents::params::ParamLayout, String> {
    let overrides = crate::train::Overrides {
        env: env.map(str::to_string),
        ..Default::default()
    };
    let config = crate::train::resolve(crate::train::ConfigSource::Preset(preset), &overrides)?;
    let envs = isorl_envs::make_vec(&config.env, 1, &config.atari).map_err(|e| e.to_string())?;
    let device = crate::device::BackendChoice::Flex.device(true)?;
    let agent = crate::train::agent::build_agent(&config, envs.as_ref(), &device)?;
    Ok(agent.param_layout().clone())
}

/// Times optimizer updates on `layout` with fixed pseudo-random gradients: for each of
/// `kinds`, `steps` updates from a fresh state (`start`) and from a state advanced to step
/// 10 000 (`steady`: for Kron, steps between preconditioner fits and a fit every 34th), in
/// `rounds` interleaved rounds. With `tails`, also each step's whole tail both ways (see
/// [`OptimizerBenchRow::tail`]).
pub fn optimizer_speed(
    layout: &isorl_agents::params::ParamLayout,
    kinds: &[isorl_agents::optim::OptimizerKind],
    steps: usize,
    rounds: usize,
    tails: bool,
) -> Vec<OptimizerBenchRow> {
    use isorl_agents::agent::{measure_gradient, PreviousGradient};
    use isorl_agents::optim::{clip_to_norm, OptimizerConfig, OptimizerKind};
    let n = layout.len();
    let mut rng = isorl_geometry::rng::stream(1, 0, 0x4f50_5442);
    let grads: Vec<Vec<f32>> = (0..8)
        .map(|_| {
            (0..n)
                .map(|_| rand::RngExt::random_range(&mut rng, -1e-2f32..1e-2))
                .collect()
        })
        .collect();
    let tail_kinds: &[&str] = if tails {
        &["update", "separate", "fused"]
    } else {
        &["update"]
    };
    let mut cases = Vec::new();
    for &kind in kinds {
        for phase in ["start", "steady"] {
            for &tail in tail_kinds {
                cases.push((kind, phase, tail));
            }
        }
    }
    let groups = vec![("grad_norm", vec![(0, n)])];
    let mut runs: Vec<Vec<f64>> = vec![Vec::new(); cases.len()];
    for round in 0..rounds.max(1) {
        for i in round_order(round, cases.len()) {
            let (kind, phase, tail) = cases[i];
            let cfg = OptimizerConfig {
                kind,
                ..OptimizerConfig::default()
            };
            let mut state = cfg.init(layout, 1);
            if phase == "steady" {
                state.step = 10_000;
            }
            let mut params = vec![0.01f32; n];
            let mut prev = PreviousGradient::default();
            let (mut g, mut copy) = (vec![0.0f32; n], vec![0.0f32; n]);
            let t = Instant::now();
            for s in 0..steps {
                let fresh = &grads[s % grads.len()];
                match tail {
                    "update" => cfg.step(&mut state, &mut params, fresh, 1e-4),
                    "separate" => {
                        g.copy_from_slice(fresh);
                        let m = measure_gradient(&groups, &mut prev, &g, Some(1.0));
                        copy.copy_from_slice(&g);
                        prev.keep(&mut copy);
                        clip_to_norm(&mut g, m.norm, Some(1.0));
                        cfg.step(&mut state, &mut params, &g, 1e-4);
                    }
                    _ => {
                        g.copy_from_slice(fresh);
                        let m = measure_gradient(&groups, &mut prev, &g, Some(1.0));
                        cfg.step_scaled(&mut state, &mut params, &g, m.clip, 1e-4);
                        prev.keep(&mut g);
                    }
                }
            }
            runs[i].push(t.elapsed().as_secs_f64() * 1e3 / steps as f64);
            std::hint::black_box(&params);
        }
    }
    cases
        .into_iter()
        .zip(runs)
        .map(|((kind, phase, tail), ms_runs)| OptimizerBenchRow {
            optimizer: match kind {
                OptimizerKind::Adam => "adam",
                OptimizerKind::Radam => "radam",
                OptimizerKind::Kron => "kron",
            }
            .into(),
            phase: phase.into(),
            tail: tail.into(),
            steps,
            ms_per_step: median(ms_runs.clone()),
            ms_runs,
        })
        .collect()
}

/// `isorl bench video`: the time to draw and encode a random-policy episode into a GIF.
#[derive(Debug, Clone, serde::Serialize)]
pub struct VideoBenchRow {
    pub env: String,
    /// Frames of the episodes drawn.
    pub frames: usize,
    /// Seconds to draw and encode them, one per round.
    pub seconds: Vec<f64>,
    /// Bytes of the GIF.
    pub bytes: u64,
}

/// Times drawing and encoding a GIF of `frames` steps of uniformly random play of `env_id`
/// (episodes reset as they end; seed 0), `rounds` times, into `out`: [`crate::video::write_gif`],
/// and for environments that draw themselves (Atari, MuJoCo) their [`isorl_envs::Env::render`]
/// of each step too, played again each round (the steps' own cost is in the time).
pub fn video_speed(
    env_id: &str,
    frames: usize,
    rounds: usize,
    out: &std::path::Path,
) -> Result<VideoBenchRow, String> {
    use crate::video::{write_gif, Painter, VideoOptions};
    let painter = Painter::for_env(env_id)?;
    let draws_itself = matches!(painter, Painter::Frames { .. });
    let mut episodes = random_play_traces(env_id, frames, draws_itself)?;
    let mut seconds = Vec::new();
    for _ in 0..rounds.max(1) {
        let t = std::time::Instant::now();
        if draws_itself {
            episodes = random_play_traces(env_id, frames, true)?;
        }
        write_gif(out, &painter, &episodes, VideoOptions::default())?;
        seconds.push(t.elapsed().as_secs_f64());
    }
    let bytes = std::fs::metadata(out).map(|m| m.len()).unwrap_or(0);
    Ok(VideoBenchRow {
        env: env_id.to_string(),
        frames,
        seconds,
        bytes,
    })
}

/// `frames` steps of uniformly random play of `env_id` from seed 0 as episode traces, with
/// the environment's pictures when `render`.
fn random_play_traces(
    env_id: &str,
    frames: usize,
    render: bool,
) -> Result<Vec<crate::video::EpisodeTrace>, String> {
    use crate::video::EpisodeTrace;
    use isorl_envs::{Action, Space};
    use rand::{rngs::SmallRng, RngExt, SeedableRng};
    let mut env = isorl_envs::make(env_id).map_err(|e| e.to_string())?;
    let mut obs = vec![0f32; env.observation_space().flat_size()];
    let mut rng = SmallRng::seed_from_u64(0);
    env.reset(Some(0), &mut obs);
    let mut episodes = vec![EpisodeTrace::default()];
    for _ in 0..frames {
        let last = episodes.last_mut().expect("one episode");
        last.observations.push(obs.clone());
        if render {
            last.frames.extend(env.render());
        }
        let step = match env.action_space() {
            Space::Discrete(n) => env.step(Action::Discrete(rng.random_range(0..n)), &mut obs),
            Space::Box { low, high, .. } => {
                let a: Vec<f32> = low
                    .iter()
                    .zip(&high)
                    .map(|(l, h)| rng.random_range(*l..=*h))
                    .collect();
                env.step(Action::Continuous(&a), &mut obs)
            }
        }
        .map_err(|e| e.to_string())?;
        last.rewards.push(step.reward);
        if step.terminated || step.truncated {
            env.reset(None, &mut obs);
            episodes.push(EpisodeTrace::default());
        }
    }
    episodes.retain(|e| !e.observations.is_empty());
    Ok(episodes)
}
