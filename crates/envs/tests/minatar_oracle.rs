//! MinAtar against its references: random-policy mean return and mean episode length over
//! 2000 episodes agree with
//! - the `minatar` package for the `MinAtar/<Game>` ids (its own defaults);
//! - gymnax 0.0.6 itself for the `<Game>-MinAtar` ids, through statistics recorded by
//!   `scripts/record_gymnax_minatar.py` in `tests/fixtures/` (JAX is too heavy for CI);
//! - the `minatar` package run with gymnax's choices (no sticky actions, minimal action set,
//!   1000-step cap) for `Seaquest-MinAtar`, which gymnax 0.0.6 does not register.
//!
//! The test: Welch's two-sample z statistic `(m₁ − m₂) / sqrt(s₁²/n₁ + s₂²/n₂)` must be
//! below 4 in absolute value for both the return and the length (a false alarm has
//! probability about 6e-5 per comparison).

mod oracle;

use isorl_envs::{make, Actions, SyncVecEnv, VecEnv};
use rand::rngs::SmallRng;
use rand::{RngExt, SeedableRng};
use serde_json::json;

/// Episodes per side: at least the 2000 the issue asks for.
const EPISODES: usize = 2000;

/// Mean, sample variance and count.
type Summary = (f64, f64, usize);

fn stats(v: &[f64]) -> Summary {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0);
    (m, var, v.len())
}

fn welch_z((ma, va, na): Summary, (mb, vb, nb): Summary) -> f64 {
    (ma - mb) / (va / na as f64 + vb / nb as f64).sqrt().max(1e-12)
}

/// Asserts that `id`'s random-policy returns and lengths agree with the reference summaries.
fn compare(id: &str, reference: &str, ref_returns: Summary, ref_lengths: Summary) {
    let (returns, lengths) = isorl_episodes(id);
    let (returns, lengths) = (stats(&returns), stats(&lengths));
    let (zr, zl) = (welch_z(returns, ref_returns), welch_z(lengths, ref_lengths));
    eprintln!(
        "{id}: return {:.3} vs {reference} {:.3} (z = {zr:.2}), length {:.2} vs {:.2} (z = {zl:.2})",
        returns.0, ref_returns.0, lengths.0, ref_lengths.0
    );
    assert!(
        zr.abs() < 4.0 && zl.abs() < 4.0,
        "{id} differs from {reference}: return z = {zr:.2}, length z = {zl:.2}"
    );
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

/// `id` against the `minatar` package's `game` with `cfg`'s settings.
fn check_minatar(game: &str, id: &str, cfg: serde_json::Value) {
    let py = oracle::python_with("minatar");
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/oracle/minatar_random.py"
    );
    let mut cfg = cfg;
    cfg["game"] = json!(game);
    cfg["episodes"] = json!(EPISODES);
    let reference = oracle::run_json(&py, script, &cfg);
    let f = |k: &str| {
        let v: Vec<f64> = reference[k]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        stats(&v)
    };
    compare(id, "minatar", f("returns"), f("lengths"));
}

/// The `minatar` package's defaults (sticky actions 0.1, all six actions, no cap).
fn check_original(game: &str, id: &str) {
    check_minatar(
        game,
        id,
        json!({"seed": 5, "sticky": 0.1, "minimal": false, "max_steps": null}),
    );
}

/// `id` against gymnax 0.0.6's recorded statistics.
fn check_gymnax(id: &str) {
    let fixture: serde_json::Value =
        serde_json::from_str(include_str!("fixtures/gymnax-0.0.6-minatar-random.json")).unwrap();
    let g = &fixture["games"][id];
    let n = g["episodes"].as_u64().unwrap() as usize;
    let f = |k: &str| g[k].as_f64().unwrap();
    compare(
        id,
        "gymnax 0.0.6",
        (f("return_mean"), f("return_var"), n),
        (f("length_mean"), f("length_var"), n),
    );
}

#[test]
fn breakout_matches_minatar_and_gymnax() {
    check_original("breakout", "MinAtar/Breakout");
    check_gymnax("Breakout-MinAtar");
}

#[test]
fn asterix_matches_minatar_and_gymnax() {
    check_original("asterix", "MinAtar/Asterix");
    check_gymnax("Asterix-MinAtar");
}

#[test]
fn freeway_matches_minatar_and_gymnax() {
    check_original("freeway", "MinAtar/Freeway");
    check_gymnax("Freeway-MinAtar");
}

#[test]
fn space_invaders_matches_minatar_and_gymnax() {
    check_original("space_invaders", "MinAtar/SpaceInvaders");
    check_gymnax("SpaceInvaders-MinAtar");
}

/// gymnax 0.0.6 has no Seaquest: `Seaquest-MinAtar` is minatar's rules in gymnax's setting.
#[test]
fn seaquest_matches_minatar_in_both_settings() {
    check_original("seaquest", "MinAtar/Seaquest");
    check_minatar(
        "seaquest",
        "Seaquest-MinAtar",
        json!({"seed": 6, "sticky": 0.0, "minimal": true, "max_steps": 1000}),
    );
}
