//! The study report's aggregate statistics against rliable 1.2.0 (PyPI), recorded by
//! `scripts/record_rliable.py` into `fixtures/rliable-1.2.0.json` on the same score matrices:
//! point estimates exactly, 95 % bootstrap intervals within Monte-Carlo error (the two sides
//! draw different resamples).

use isorl_lab::study::stats::{
    aggregate_iqm, aggregate_mean, aggregate_median, aggregate_optimality_gap, aggregates,
    iqm_curve, performance_profile, probability_of_improvement,
    probability_of_improvement_estimate, score_distribution, Aggregate, Bootstrap,
};

/// `[runs][games]` as rliable stores it, turned into per-game lists of runs.
fn by_game(m: &serde_json::Value) -> Vec<Vec<f64>> {
    let rows: Vec<Vec<f64>> = m
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            r.as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect()
        })
        .collect();
    let games = rows[0].len();
    (0..games)
        .map(|g| rows.iter().map(|r| r[g]).collect())
        .collect()
}

fn close(a: f64, b: f64, what: &str) {
    assert!(
        (a - b).abs() <= 1e-12 * (1.0 + b.abs()),
        "{what}: isorl {a}, rliable {b}"
    );
}

#[test]
fn aggregates_and_intervals_match_rliable() {
    let text = include_str!("fixtures/rliable-1.2.0.json");
    let fixture: serde_json::Value = serde_json::from_str(text).unwrap();
    let cases = fixture["cases"].as_array().unwrap();
    assert!(cases.len() >= 4);
    let bs = Bootstrap {
        reps: 20_000,
        confidence: 0.95,
        seed: 7,
    };
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let x = by_game(&case["x"]);
        let y = by_game(&case["y"]);
        let f = |k: &str| case[k].as_f64().unwrap();
        close(aggregate_iqm(&x), f("iqm"), &format!("{name} IQM"));
        close(aggregate_mean(&x), f("mean"), &format!("{name} mean"));
        close(aggregate_median(&x), f("median"), &format!("{name} median"));
        close(
            aggregate_optimality_gap(&x),
            f("optimality_gap"),
            &format!("{name} optimality gap"),
        );
        close(
            probability_of_improvement(&x, &y),
            f("probability_of_improvement"),
            &format!("{name} P(X > Y)"),
        );
        // Intervals: rliable's order is IQM, mean, median, optimality gap.
        let ours = aggregates(&x, bs);
        for (k, a) in [
            Aggregate::Iqm,
            Aggregate::Mean,
            Aggregate::Median,
            Aggregate::OptimalityGap,
        ]
        .iter()
        .enumerate()
        {
            let e = ours.iter().find(|(b, _)| b == a).unwrap().1;
            let ci = case["ci"][k].as_array().unwrap();
            let (lo, hi) = (ci[0].as_f64().unwrap(), ci[1].as_f64().unwrap());
            let tol = 0.08 * (hi - lo) + 1e-9;
            assert!(
                (e.ci_low - lo).abs() <= tol && (e.ci_high - hi).abs() <= tol,
                "{name} {a:?}: isorl [{}, {}], rliable [{lo}, {hi}]",
                e.ci_low,
                e.ci_high
            );
        }
        let p = probability_of_improvement_estimate(&x, &y, bs);
        let ci = case["probability_of_improvement_ci"].as_array().unwrap();
        let (lo, hi) = (ci[0].as_f64().unwrap(), ci[1].as_f64().unwrap());
        let tol = 0.08 * (hi - lo) + 1e-9;
        assert!(
            (p.ci_low - lo).abs() <= tol && (p.ci_high - hi).abs() <= tol,
            "{name} P(X > Y): isorl [{}, {}], rliable [{lo}, {hi}]",
            p.ci_low,
            p.ci_high
        );
    }
}

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// The interval `[lo, hi]` within 8 % of its width, or one `granule` where the statistic
/// moves in steps (a fraction of n scores: 1/n), since the two sides draw other resamples.
fn close_interval(ours: (f64, f64), theirs: &serde_json::Value, granule: f64, what: &str) {
    let ci = floats(theirs);
    let (lo, hi) = (ci[0], ci[1]);
    let tol = (0.08 * (hi - lo)).max(granule) + 1e-9;
    assert!(
        (ours.0 - lo).abs() <= tol && (ours.1 - hi).abs() <= tol,
        "{what}: isorl [{}, {}], rliable [{lo}, {hi}]",
        ours.0,
        ours.1
    );
}

#[test]
fn performance_profiles_and_iqm_over_steps_match_rliable() {
    let fixture: serde_json::Value =
        serde_json::from_str(include_str!("fixtures/rliable-1.2.0.json")).unwrap();
    let bs = Bootstrap {
        reps: 20_000,
        confidence: 0.95,
        seed: 11,
    };
    for case in fixture["cases"].as_array().unwrap() {
        let name = case["name"].as_str().unwrap();
        let x = by_game(&case["x"]);
        let taus = floats(&case["profile_taus"]);
        let want = floats(&case["profile"]);
        for (k, (a, b)) in score_distribution(&x, &taus).iter().zip(&want).enumerate() {
            close(*a, *b, &format!("{name} profile at τ = {}", taus[k]));
        }
        for (k, e) in performance_profile(&x, &taus, bs).iter().enumerate() {
            close(
                e.value,
                want[k],
                &format!("{name} profile at τ = {}", taus[k]),
            );
            let n: usize = x.iter().map(Vec::len).sum();
            close_interval(
                (e.ci_low, e.ci_high),
                &case["profile_ci"][k],
                1.0 / n as f64,
                &format!("{name} profile interval at τ = {}", taus[k]),
            );
        }
    }
    // runs × tasks × steps, as rliable holds it, into curves[task][run][step].
    let c = &fixture["iqm_curve"];
    let runs = c["x"].as_array().unwrap();
    let tasks = runs[0].as_array().unwrap().len();
    let curves: Vec<Vec<Vec<f64>>> = (0..tasks)
        .map(|t| runs.iter().map(|r| floats(&r[t])).collect())
        .collect();
    let want = floats(&c["iqm"]);
    let got = iqm_curve(&curves, bs);
    assert_eq!(got.len(), want.len());
    for (k, (e, w)) in got.iter().zip(&want).enumerate() {
        close(e.value, *w, &format!("IQM at step {k}"));
        close_interval(
            (e.ci_low, e.ci_high),
            &c["ci"][k],
            0.0,
            &format!("IQM interval at step {k}"),
        );
    }
}
