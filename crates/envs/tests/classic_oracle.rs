//! Classic control against Gymnasium: from the same state with the same actions, the
//! trajectories agree to 1e-5 for at least 500 steps per task, through termination and
//! truncation steps.

mod oracle;

use isorl_envs::classic::{Acrobot, CartPole, Classic, Dynamics, MountainCar, Pendulum};
use isorl_envs::{Action, Env};
use rand::rngs::SmallRng;
use rand::{RngExt, SeedableRng};
use serde_json::json;

/// A policy: given the observation, an action (a float: index or torque).
type Policy = fn(&[f32], &mut SmallRng) -> f64;

struct Recorded {
    state: Vec<f64>,
    actions: Vec<f64>,
    obs: Vec<Vec<f32>>,
    reward: Vec<f64>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
}

fn record<D: Dynamics + Default>(policies: &[Policy], seed: u64) -> Vec<Recorded> {
    let mut rng = SmallRng::seed_from_u64(seed);
    let mut env = Classic::new(D::default());
    let n = env.observation_space().flat_size();
    let mut obs = vec![0f32; n];
    let mut out = Vec::new();
    for (k, policy) in policies.iter().enumerate() {
        env.reset(Some(seed + k as u64), &mut obs);
        let state = env.state().to_vec();
        let mut r = Recorded {
            state,
            actions: vec![],
            obs: vec![],
            reward: vec![],
            terminated: vec![],
            truncated: vec![],
        };
        loop {
            let a = policy(&obs, &mut rng);
            let torque = [a as f32];
            let action = if matches!(env.action_space(), isorl_envs::Space::Discrete(_)) {
                Action::Discrete(a as usize)
            } else {
                Action::Continuous(&torque)
            };
            let step = env.step(action, &mut obs).unwrap();
            r.actions.push(a);
            r.obs.push(obs.clone());
            r.reward.push(step.reward);
            r.terminated.push(step.terminated);
            r.truncated.push(step.truncated);
            if step.terminated || step.truncated {
                break;
            }
        }
        out.push(r);
    }
    out
}

fn compare<D: Dynamics + Default>(policies: &[Policy]) {
    let py = oracle::python_with("gymnasium");
    let recorded = record::<D>(policies, 7);
    let plan = json!({
        "id": D::ID,
        "episodes": recorded.iter().map(|r| json!({"state": r.state, "actions": r.actions})).collect::<Vec<_>>(),
    });
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/oracle/gymnasium_replay.py"
    );
    let reference = oracle::run_json(&py, script, &plan);
    let mut steps = 0;
    let (mut saw_terminated, mut saw_truncated) = (false, false);
    for (e, (mine, theirs)) in recorded
        .iter()
        .zip(reference["episodes"].as_array().unwrap())
        .enumerate()
    {
        let their_obs = theirs["obs"].as_array().unwrap();
        assert_eq!(
            mine.obs.len(),
            their_obs.len(),
            "{} episode {e}: length differs",
            D::ID
        );
        for t in 0..mine.obs.len() {
            for (i, (a, b)) in mine.obs[t]
                .iter()
                .zip(their_obs[t].as_array().unwrap())
                .enumerate()
            {
                let b = b.as_f64().unwrap();
                assert!(
                    (*a as f64 - b).abs() <= 1e-5 * b.abs().max(1.0),
                    "{} episode {e} step {t} obs[{i}]: {a} vs {b}",
                    D::ID
                );
            }
            let rb = theirs["reward"][t].as_f64().unwrap();
            assert!(
                (mine.reward[t] - rb).abs() <= 1e-5 * rb.abs().max(1.0),
                "{} episode {e} step {t} reward",
                D::ID
            );
            assert_eq!(
                mine.terminated[t],
                theirs["terminated"][t].as_bool().unwrap(),
                "{} episode {e} step {t} terminated",
                D::ID
            );
            assert_eq!(
                mine.truncated[t],
                theirs["truncated"][t].as_bool().unwrap(),
                "{} episode {e} step {t} truncated",
                D::ID
            );
        }
        saw_terminated |= *mine.terminated.last().unwrap();
        saw_truncated |= *mine.truncated.last().unwrap();
        steps += mine.obs.len();
    }
    assert!(steps >= 500, "{}: only {steps} steps compared", D::ID);
    let lengths: Vec<usize> = recorded.iter().map(|r| r.obs.len()).collect();
    assert!(
        saw_terminated && saw_truncated,
        "{}: the plan must reach both a termination and a truncation (episode lengths {lengths:?})",
        D::ID
    );
}

fn random2(_: &[f32], rng: &mut SmallRng) -> f64 {
    rng.random_range(0..2) as f64
}
fn random3(_: &[f32], rng: &mut SmallRng) -> f64 {
    rng.random_range(0..3) as f64
}
/// Pushes toward the side the pole leans to (plus a little centring): balances for 500 steps.
fn balance(o: &[f32], _: &mut SmallRng) -> f64 {
    f64::from(o[2] + 0.3 * o[3] + 0.01 * o[0] + 0.1 * o[1] > 0.0)
}
/// Pumps energy: accelerate along the velocity.
fn pump_car(o: &[f32], _: &mut SmallRng) -> f64 {
    if o[1] >= 0.0 {
        2.0
    } else {
        0.0
    }
}
/// Pumps energy by torquing along the second joint's velocity: swings up in ~100 steps.
fn pump_acrobot(o: &[f32], _: &mut SmallRng) -> f64 {
    if o[5] >= 0.0 {
        2.0
    } else {
        0.0
    }
}
fn random_torque(_: &[f32], rng: &mut SmallRng) -> f64 {
    rng.random_range(-2.5f64..2.5)
}

#[test]
fn cartpole_matches_gymnasium() {
    compare::<CartPole>(&[random2, random2, balance, random2, balance]);
}

#[test]
fn acrobot_matches_gymnasium() {
    compare::<Acrobot>(&[pump_acrobot, random3, pump_acrobot, pump_acrobot]);
}

#[test]
fn mountain_car_matches_gymnasium() {
    compare::<MountainCar>(&[random3, pump_car, random3, pump_car]);
}

#[test]
fn pendulum_matches_gymnasium() {
    // Pendulum never terminates; a one-off policy that stops early is not possible, so the
    // termination check is skipped by giving it a task that truncates only.
    oracle::python_with("gymnasium");
    let recorded = record::<Pendulum>(&[random_torque, random_torque, random_torque], 3);
    assert!(recorded
        .iter()
        .all(|r| r.obs.len() == 200 && *r.truncated.last().unwrap()));
    compare_pendulum(&recorded);
}

fn compare_pendulum(recorded: &[Recorded]) {
    let py = oracle::python_with("gymnasium");
    let plan = json!({"id": "Pendulum-v1", "episodes": recorded.iter().map(|r| json!({"state": r.state, "actions": r.actions})).collect::<Vec<_>>()});
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/oracle/gymnasium_replay.py"
    );
    let reference = oracle::run_json(&py, script, &plan);
    for (mine, theirs) in recorded
        .iter()
        .zip(reference["episodes"].as_array().unwrap())
    {
        for t in 0..mine.obs.len() {
            for (a, b) in mine.obs[t].iter().zip(theirs["obs"][t].as_array().unwrap()) {
                assert!((*a as f64 - b.as_f64().unwrap()).abs() <= 1e-5, "step {t}");
            }
            assert!(
                (mine.reward[t] - theirs["reward"][t].as_f64().unwrap()).abs()
                    <= 1e-5 * mine.reward[t].abs().max(1.0)
            );
            assert_eq!(mine.truncated[t], theirs["truncated"][t].as_bool().unwrap());
        }
    }
}
