//! Aggregate scores over runs and games with stratified-bootstrap confidence intervals
//! (Agarwal et al. 2021, "Deep RL at the Edge of the Statistical Precipice"), with the
//! definitions of their `rliable` package (1.2.0, `rliable/metrics.py` and `library.py`):
//!
//! - mean: the mean over games of each game's mean over runs;
//! - median: the median over games of the same per-game means;
//! - IQM: the 25 %-trimmed mean of all scores pooled (SciPy's `trim_mean`: ⌊n/4⌋ cut from
//!   each end of the sorted scores);
//! - optimality gap: 1 − the mean of min(score, 1) over all scores;
//! - probability of improvement P(X > Y): per game, the Mann–Whitney U of X's runs against
//!   Y's over n_x · n_y (ties count ½; 0.5 where the two are equal run for run), averaged
//!   over games.
//!
//! - performance profile: at each threshold τ, the fraction of all runs' scores above τ
//!   (rliable's `run_score_distributions`, the curve of `create_performance_profile`);
//! - IQM over steps: the IQM of the runs' scores at each log point (rliable's sample-efficiency
//!   curves), every step's interval from the same resamples of the runs.
//!
//! Confidence intervals are percentile intervals (linear interpolation, as NumPy's
//! `percentile`) of the statistic over bootstrap resamples that redraw the runs of each game
//! with replacement, each game on its own (for P(X > Y), X's and Y's runs independently).
//! Scores are per game lists of runs, so a game may have fewer runs (a failed seed).

use rand::RngExt;

use isorl_geometry::rng::stream;

/// Runs' scores per game: `scores[game][run]`.
pub type Scores = [Vec<f64>];

/// A statistic and its confidence interval.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Estimate {
    pub value: f64,
    pub ci_low: f64,
    pub ci_high: f64,
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

fn per_game_means(scores: &Scores) -> Vec<f64> {
    scores.iter().map(|g| mean(g)).collect()
}

/// The median of `v` (the mean of the middle two for an even count).
pub fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
}

/// Mean over games of the per-game mean.
pub fn aggregate_mean(scores: &Scores) -> f64 {
    mean(&per_game_means(scores))
}

/// Median over games of the per-game mean.
pub fn aggregate_median(scores: &Scores) -> f64 {
    median(&per_game_means(scores))
}

/// Interquartile mean of all scores pooled.
pub fn aggregate_iqm(scores: &Scores) -> f64 {
    let mut all: Vec<f64> = scores.iter().flatten().copied().collect();
    all.sort_by(f64::total_cmp);
    let n = all.len();
    let cut = n / 4;
    mean(&all[cut..n - cut])
}

/// 1 − mean of min(score, 1) over all scores.
pub fn aggregate_optimality_gap(scores: &Scores) -> f64 {
    let all: Vec<f64> = scores.iter().flatten().map(|&s| s.min(1.0)).collect();
    1.0 - mean(&all)
}

/// P(X > Y) averaged over games (module docs).
pub fn probability_of_improvement(x: &Scores, y: &Scores) -> f64 {
    assert_eq!(x.len(), y.len(), "the same games");
    let per_game: Vec<f64> = x
        .iter()
        .zip(y)
        .map(|(xs, ys)| {
            if xs == ys {
                return 0.5;
            }
            let mut u = 0.0;
            for &a in xs {
                for &b in ys {
                    u += if a > b {
                        1.0
                    } else if a == b {
                        0.5
                    } else {
                        0.0
                    };
                }
            }
            u / (xs.len() * ys.len()) as f64
        })
        .collect();
    mean(&per_game)
}

/// Which aggregate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Aggregate {
    Iqm,
    Mean,
    Median,
    OptimalityGap,
}

impl Aggregate {
    pub const ALL: [Aggregate; 4] = [
        Aggregate::Iqm,
        Aggregate::Mean,
        Aggregate::Median,
        Aggregate::OptimalityGap,
    ];

    /// The JSON key.
    pub fn key(self) -> &'static str {
        match self {
            Aggregate::Iqm => "iqm",
            Aggregate::Mean => "mean",
            Aggregate::Median => "median",
            Aggregate::OptimalityGap => "optimality_gap",
        }
    }

    /// Its value on `scores`.
    pub fn of(self, scores: &Scores) -> f64 {
        match self {
            Aggregate::Iqm => aggregate_iqm(scores),
            Aggregate::Mean => aggregate_mean(scores),
            Aggregate::Median => aggregate_median(scores),
            Aggregate::OptimalityGap => aggregate_optimality_gap(scores),
        }
    }
}

/// The `q`-th percentile (0–100) of sorted `s`, interpolated linearly (NumPy's default).
fn percentile_sorted(s: &[f64], q: f64) -> f64 {
    let pos = q / 100.0 * (s.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    s[lo] + (s[hi] - s[lo]) * (pos - lo as f64)
}

fn interval(mut values: Vec<f64>, confidence: f64) -> (f64, f64) {
    values.sort_by(f64::total_cmp);
    let tail = 100.0 * (1.0 - confidence) / 2.0;
    (
        percentile_sorted(&values, tail),
        percentile_sorted(&values, 100.0 - tail),
    )
}

/// One stratified resample of `scores` into `out` (each game's runs redrawn).
fn resample(scores: &Scores, rng: &mut impl rand::Rng, out: &mut [Vec<f64>]) {
    for (game, o) in scores.iter().zip(out.iter_mut()) {
        o.clear();
        o.extend((0..game.len()).map(|_| game[rng.random_range(0..game.len())]));
    }
}

/// Bootstrap settings: resamples, interval size, seed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bootstrap {
    pub reps: usize,
    pub confidence: f64,
    pub seed: u64,
}

impl Default for Bootstrap {
    fn default() -> Self {
        Self {
            reps: 2000,
            confidence: 0.95,
            seed: 0,
        }
    }
}

/// Every [`Aggregate`] of `scores` with its interval, from one set of resamples.
pub fn aggregates(scores: &Scores, bs: Bootstrap) -> Vec<(Aggregate, Estimate)> {
    let mut rng = stream(bs.seed, 0, 0x4147_4752);
    let mut sample: Vec<Vec<f64>> = vec![Vec::new(); scores.len()];
    let mut draws: Vec<Vec<f64>> = vec![Vec::with_capacity(bs.reps); Aggregate::ALL.len()];
    for _ in 0..bs.reps {
        resample(scores, &mut rng, &mut sample);
        for (a, d) in Aggregate::ALL.iter().zip(draws.iter_mut()) {
            d.push(a.of(&sample));
        }
    }
    Aggregate::ALL
        .iter()
        .zip(draws)
        .map(|(&a, d)| {
            let (ci_low, ci_high) = interval(d, bs.confidence);
            (
                a,
                Estimate {
                    value: a.of(scores),
                    ci_low,
                    ci_high,
                },
            )
        })
        .collect()
}

/// P(X > Y) with its interval.
pub fn probability_of_improvement_estimate(x: &Scores, y: &Scores, bs: Bootstrap) -> Estimate {
    let mut rng = stream(bs.seed, 1, 0x504f_4920);
    let (mut sx, mut sy) = (vec![Vec::new(); x.len()], vec![Vec::new(); y.len()]);
    let draws: Vec<f64> = (0..bs.reps)
        .map(|_| {
            resample(x, &mut rng, &mut sx);
            resample(y, &mut rng, &mut sy);
            probability_of_improvement(&sx, &sy)
        })
        .collect();
    let (ci_low, ci_high) = interval(draws, bs.confidence);
    Estimate {
        value: probability_of_improvement(x, y),
        ci_low,
        ci_high,
    }
}

/// The fraction of all scores pooled that are above each τ (strictly, as rliable).
pub fn score_distribution(scores: &Scores, taus: &[f64]) -> Vec<f64> {
    let all: Vec<f64> = scores.iter().flatten().copied().collect();
    taus.iter()
        .map(|&tau| all.iter().filter(|&&s| s > tau).count() as f64 / all.len() as f64)
        .collect()
}

/// The performance profile at each τ with its pointwise interval, every τ from the same
/// resamples.
pub fn performance_profile(scores: &Scores, taus: &[f64], bs: Bootstrap) -> Vec<Estimate> {
    let mut rng = stream(bs.seed, 2, 0x5052_4f46);
    let mut sample: Vec<Vec<f64>> = vec![Vec::new(); scores.len()];
    let mut draws: Vec<Vec<f64>> = vec![Vec::with_capacity(bs.reps); taus.len()];
    for _ in 0..bs.reps {
        resample(scores, &mut rng, &mut sample);
        for (d, v) in draws.iter_mut().zip(score_distribution(&sample, taus)) {
            d.push(v);
        }
    }
    score_distribution(scores, taus)
        .into_iter()
        .zip(draws)
        .map(|(value, d)| {
            let (ci_low, ci_high) = interval(d, bs.confidence);
            Estimate {
                value,
                ci_low,
                ci_high,
            }
        })
        .collect()
}

/// Runs' score curves per game: `curves[game][run][step]`.
pub type Curves = [Vec<Vec<f64>>];

/// The IQM of the runs' scores at each step (the shortest run's count of steps), with
/// intervals: each resample redraws each game's runs once and is scored at every step.
pub fn iqm_curve(curves: &Curves, bs: Bootstrap) -> Vec<Estimate> {
    let steps = curves.iter().flatten().map(Vec::len).min().unwrap_or(0);
    let at = |picks: &[Vec<usize>], k: usize| -> f64 {
        let scores: Vec<Vec<f64>> = curves
            .iter()
            .zip(picks)
            .map(|(game, p)| p.iter().map(|&r| game[r][k]).collect())
            .collect();
        aggregate_iqm(&scores)
    };
    let all: Vec<Vec<usize>> = curves.iter().map(|g| (0..g.len()).collect()).collect();
    let mut rng = stream(bs.seed, 3, 0x4951_4d43);
    let mut draws: Vec<Vec<f64>> = vec![Vec::with_capacity(bs.reps); steps];
    for _ in 0..bs.reps {
        let picks: Vec<Vec<usize>> = curves
            .iter()
            .map(|g| (0..g.len()).map(|_| rng.random_range(0..g.len())).collect())
            .collect();
        for (k, d) in draws.iter_mut().enumerate() {
            d.push(at(&picks, k));
        }
    }
    draws
        .into_iter()
        .enumerate()
        .map(|(k, d)| {
            let (ci_low, ci_high) = interval(d, bs.confidence);
            Estimate {
                value: at(&all, k),
                ci_low,
                ci_high,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn point_estimates_match_hand_computed_values() {
        // Two games: [1, 2, 3, 10] and [0, 0, 4, 4].
        let s = vec![vec![1.0, 2.0, 3.0, 10.0], vec![0.0, 0.0, 4.0, 4.0]];
        assert_eq!(aggregate_mean(&s), (4.0 + 2.0) / 2.0);
        assert_eq!(aggregate_median(&s), 3.0);
        // Pooled sorted: 0 0 1 2 3 4 4 10; cut 2 each end → 1 2 3 4.
        assert_eq!(aggregate_iqm(&s), 2.5);
        // min(·, 1): 1 1 1 1 0 0 1 1 → mean 0.75.
        assert_eq!(aggregate_optimality_gap(&s), 0.25);
        let x = vec![vec![3.0, 1.0]];
        let y = vec![vec![1.0, 0.0]];
        // Pairs: 3>1, 3>0, 1=1 (½), 1>0 → 3.5 / 4.
        assert_eq!(probability_of_improvement(&x, &y), 0.875);
        assert_eq!(probability_of_improvement(&x, &x), 0.5);
    }

    #[test]
    fn profiles_and_step_curves_match_hand_computed_values() {
        let s = vec![vec![1.0, 2.0, 3.0, 10.0], vec![0.0, 0.0, 4.0, 4.0]];
        // Pooled: 0 0 1 2 3 4 4 10; strictly above 0: 6 of 8, above 3: 3, above 10: none.
        assert_eq!(
            score_distribution(&s, &[-1.0, 0.0, 3.0, 10.0]),
            [1.0, 0.75, 0.375, 0.0]
        );
        let p = performance_profile(&s, &[0.0, 3.0], Bootstrap::default());
        assert_eq!((p[0].value, p[1].value), (0.75, 0.375));
        assert!(p
            .iter()
            .all(|e| e.ci_low <= e.value && e.value <= e.ci_high));
        // Two games, two runs, three steps; the shortest run sets the steps.
        let c = vec![
            vec![vec![0.0, 1.0, 2.0], vec![0.0, 3.0, 4.0, 9.0]],
            vec![vec![1.0, 1.0, 1.0], vec![1.0, 5.0, 6.0]],
        ];
        let q = iqm_curve(&c, Bootstrap::default());
        assert_eq!(q.len(), 3);
        // Step 1 pooled: 1 3 1 5 → sorted 1 1 3 5, cut 1 each end → 2.
        assert_eq!(q[1].value, 2.0);
        // Step 0 is the same in every resample (each game's runs are equal there).
        assert_eq!((q[0].value, q[0].ci_low, q[0].ci_high), (0.5, 0.5, 0.5));
        assert!(q
            .iter()
            .all(|e| e.ci_low <= e.value && e.value <= e.ci_high));
    }

    #[test]
    fn percentiles_interpolate_as_numpy() {
        let s = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(percentile_sorted(&s, 50.0), 2.5);
        assert!((percentile_sorted(&s, 2.5) - 1.075).abs() < 1e-12);
        assert_eq!(percentile_sorted(&s, 100.0), 4.0);
    }

    #[test]
    fn intervals_contain_the_estimate_and_shrink_with_more_runs() {
        let few: Vec<Vec<f64>> = (0..3)
            .map(|g| (0..3).map(|r| ((g * 7 + r * 3) % 5) as f64).collect())
            .collect();
        let many: Vec<Vec<f64>> = (0..3)
            .map(|g| (0..30).map(|r| ((g * 7 + r * 3) % 5) as f64).collect())
            .collect();
        let width = |s: &Scores| {
            let (_, e) = aggregates(s, Bootstrap::default())[1];
            assert!(e.ci_low <= e.value && e.value <= e.ci_high, "{e:?}");
            e.ci_high - e.ci_low
        };
        assert!(width(&many) < width(&few));
    }
}
