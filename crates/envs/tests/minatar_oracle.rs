//! MinAtar against the `minatar` package: for each game and setting, random-policy mean
//! return and mean episode length over 2000 episodes agree with the reference.
//!
//! The test: Welch's two-sample z statistic `(m₁ − m₂) / sqrt(s₁²/n₁ + s₂²/n₂)` must be
//! below 4 in absolute value for both the return and the length (a false alarm has
//! probability about 6e-5 per comparison). For gymnax's setting the reference is the
//! `minatar` package run with gymnax's choices (no sticky actions, minimal action set,
//! capped episodes): gymnax ports minatar's rules, and installing JAX for CI is not worth it.

mod oracle;

use isorl_envs::{make, Actions, SyncVecEnv, VecEnv};
use rand::rngs::SmallRng;
use rand::{RngExt, SeedableRng};
use serde_json::json;

/// Episodes per side: at least the 2000 the issue asks for.
const EPISODES: usize = 2000;

fn stats(v: &[f64]) -> (f64, f64, usize) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0);
    (m, var, v.len())
}

fn welch_z(a: &[f64], b: &[f64]) -> f64 {
    let (ma, va, na) = stats(a);
    let (mb, vb, nb) = stats(b);
    (ma - mb) / (va / na as f64 + vb / nb as f64).sqrt().max(1e-12)
}

/// Random-policy returns and lengths of `EPISODES` episodes of `id`.
fn isorl_episodes(id: &str) -> (Vec<f64>, Vec<f64>) {
    let mut v = SyncVecEnv::new(16, || make(id).unwrap());
    let n = match v.action_space() {
        isorl_envs::Space::Discrete(n) => n as u32,
        _ => unreachable!(),
    };
    v.reset(1234);
    let mut rng = SmallRng::seed_from_u64(99);
    let mut eps = Vec::new();
    let mut actions = vec![0u32; 16];
    while eps.len() < EPISODES {
        actions.iter_mut().for_each(|a| *a = rng.random_range(0..n));
        v.step(Actions::Discrete(&actions)).unwrap();
        eps.extend(v.drain_episodes());
    }
    eps.truncate(EPISODES);
    (
        eps.iter().map(|e| e.episode_return).collect(),
        eps.iter().map(|e| e.length as f64).collect(),
    )
}

fn check(game: &str, id_original: &str, id_gymnax: &str, gymnax_cap: usize) {
    let py = oracle::python_with("minatar");
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/oracle/minatar_random.py"
    );
    for (id, cfg) in [
        (
            id_original,
            json!({"game": game, "episodes": EPISODES, "seed": 5, "sticky": 0.1, "minimal": false, "max_steps": null}),
        ),
        (
            id_gymnax,
            json!({"game": game, "episodes": EPISODES, "seed": 6, "sticky": 0.0, "minimal": true, "max_steps": gymnax_cap}),
        ),
    ] {
        let reference = oracle::run_json(&py, script, &cfg);
        let f = |k: &str| {
            reference[k]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect::<Vec<f64>>()
        };
        let (ref_returns, ref_lengths) = (f("returns"), f("lengths"));
        let (returns, lengths) = isorl_episodes(id);
        let (zr, zl) = (
            welch_z(&returns, &ref_returns),
            welch_z(&lengths, &ref_lengths),
        );
        eprintln!(
            "{id}: return {:.3} vs {:.3} (z = {zr:.2}), length {:.2} vs {:.2} (z = {zl:.2})",
            stats(&returns).0,
            stats(&ref_returns).0,
            stats(&lengths).0,
            stats(&ref_lengths).0
        );
        assert!(
            zr.abs() < 4.0 && zl.abs() < 4.0,
            "{id} differs from minatar: return z = {zr:.2}, length z = {zl:.2}"
        );
    }
}

#[test]
fn breakout_matches_minatar_in_both_settings() {
    check("breakout", "MinAtar/Breakout", "Breakout-MinAtar", 1000);
}

#[test]
fn asterix_matches_minatar_in_both_settings() {
    check("asterix", "MinAtar/Asterix", "Asterix-MinAtar", 1000);
}

#[test]
fn freeway_matches_minatar_in_both_settings() {
    check("freeway", "MinAtar/Freeway", "Freeway-MinAtar", 2500);
}

#[test]
fn space_invaders_matches_minatar_in_both_settings() {
    check(
        "space_invaders",
        "MinAtar/SpaceInvaders",
        "SpaceInvaders-MinAtar",
        1000,
    );
}

#[test]
fn seaquest_matches_minatar_in_both_settings() {
    check("seaquest", "MinAtar/Seaquest", "Seaquest-MinAtar", 1000);
}
