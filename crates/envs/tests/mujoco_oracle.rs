//! The MuJoCo tasks against Gymnasium's own (gymnasium 1.4.0 on mujoco 3.17.0): from the same
//! state with the same actions, observations, rewards (and their `info` terms), terminated and
//! truncated agree to 1e-6 for at least 1000 steps per task, through unhealthy terminations on
//! Hopper, Walker2d and Ant and the 1000-step truncation on HalfCheetah. Also: a checkpointed
//! environment continues bit for bit, and bad actions and states are refused.
#![cfg(feature = "mujoco")]

mod oracle;

use isorl_envs::mujoco::{task_of_id, MujocoEnv};
use isorl_envs::{Action, Env, Space};
use rand::rngs::SmallRng;
use rand::{RngExt, SeedableRng};
use serde_json::json;

struct Episode {
    qpos: Vec<f64>,
    qvel: Vec<f64>,
    actions: Vec<Vec<f32>>,
    obs: Vec<Vec<f64>>,
    reward: Vec<f64>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    info: Vec<serde_json::Value>,
}

fn make(id: &str) -> MujocoEnv {
    MujocoEnv::new(task_of_id(id).unwrap()).unwrap()
}

fn bounds(env: &MujocoEnv) -> (Vec<f32>, Vec<f32>) {
    match env.action_space() {
        Space::Box { low, high, .. } => (low, high),
        Space::Discrete(_) => unreachable!(),
    }
}

/// Plays episodes of uniform random actions from isorl's own resets until `min_steps` steps;
/// `kick(k, qvel)` may change episode `k`'s start (to force a termination).
fn record(id: &str, min_steps: usize, kick: fn(usize, &mut [f64])) -> Vec<Episode> {
    let mut env = make(id);
    let (low, high) = bounds(&env);
    let mut rng = SmallRng::seed_from_u64(7);
    let mut obs = vec![0f32; env.spec().obs_dim];
    let mut out = Vec::new();
    let mut steps = 0;
    let mut k = 0;
    while steps < min_steps {
        env.reset(Some(k as u64), &mut obs);
        let qpos = env.qpos().to_vec();
        let mut qvel = env.qvel().to_vec();
        kick(k, &mut qvel);
        env.set_state(&qpos, &qvel, &mut obs).unwrap();
        let mut ep = Episode {
            qpos,
            qvel,
            actions: vec![],
            obs: vec![],
            reward: vec![],
            terminated: vec![],
            truncated: vec![],
            info: vec![],
        };
        loop {
            let a: Vec<f32> = low
                .iter()
                .zip(&high)
                .map(|(l, h)| rng.random_range(*l..*h))
                .collect();
            let step = env.step(Action::Continuous(&a), &mut obs).unwrap();
            ep.actions.push(a);
            ep.obs.push(env.observation_f64().to_vec());
            ep.reward.push(step.reward);
            ep.terminated.push(step.terminated);
            ep.truncated.push(step.truncated);
            let info: serde_json::Map<String, serde_json::Value> = env
                .step_info()
                .into_iter()
                .map(|(k, v)| (k.to_string(), json!(v)))
                .collect();
            ep.info.push(serde_json::Value::Object(info));
            steps += 1;
            if step.terminated || step.truncated {
                break;
            }
        }
        out.push(ep);
        k += 1;
    }
    out
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-6
}

/// Runs the plans through Gymnasium and compares; returns (steps, terminations, truncations).
fn check(id: &str, episodes: &[Episode]) -> (usize, usize, usize) {
    let py = oracle::python_with("gymnasium.envs.mujoco");
    let plan = json!({
        "id": id,
        "episodes": episodes.iter().map(|e| json!({
            "qpos": e.qpos, "qvel": e.qvel, "actions": e.actions,
        })).collect::<Vec<_>>(),
    });
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/oracle/gymnasium_mujoco.py"
    );
    let got = oracle::run_json(&py, script, &plan);
    let (mut steps, mut terms, mut truncs) = (0, 0, 0);
    let (mut worst_obs, mut worst_reward) = (0f64, 0f64);
    for (k, (ours, theirs)) in episodes
        .iter()
        .zip(got["episodes"].as_array().unwrap())
        .enumerate()
    {
        let n = theirs["reward"].as_array().unwrap().len();
        assert_eq!(
            n,
            ours.reward.len(),
            "{id} episode {k}: episode lengths differ"
        );
        for t in 0..n {
            let at = format!("{id} episode {k} step {t}");
            let obs = theirs["obs"][t].as_array().unwrap();
            assert_eq!(obs.len(), ours.obs[t].len(), "{at}: observation length");
            for (i, (x, y)) in ours.obs[t].iter().zip(obs).enumerate() {
                let y = y.as_f64().unwrap();
                assert!(close(*x, y), "{at}: obs[{i}] {x} vs gymnasium {y}");
                worst_obs = worst_obs.max((x - y).abs());
            }
            let r = theirs["reward"][t].as_f64().unwrap();
            assert!(
                close(ours.reward[t], r),
                "{at}: reward {} vs {r}",
                ours.reward[t]
            );
            worst_reward = worst_reward.max((ours.reward[t] - r).abs());
            assert_eq!(
                ours.terminated[t], theirs["terminated"][t],
                "{at}: terminated"
            );
            assert_eq!(ours.truncated[t], theirs["truncated"][t], "{at}: truncated");
            let info = theirs["info"][t].as_object().unwrap();
            assert_eq!(
                info.keys().collect::<Vec<_>>().len(),
                ours.info[t].as_object().unwrap().len(),
                "{at}: info keys {info:?} vs {}",
                ours.info[t]
            );
            for (key, value) in info {
                let (x, y) = (ours.info[t][key].as_f64().unwrap(), value.as_f64().unwrap());
                assert!(close(x, y), "{at}: info {key} {x} vs {y}");
            }
            terms += ours.terminated[t] as usize;
            truncs += ours.truncated[t] as usize;
        }
        steps += n;
    }
    eprintln!(
        "{id}: {steps} steps in {} episodes, {terms} terminated, {truncs} truncated; largest \
         difference: observation {worst_obs:.2e}, reward {worst_reward:.2e}",
        episodes.len()
    );
    (steps, terms, truncs)
}

fn no_kick(_: usize, _: &mut [f64]) {}

#[test]
fn half_cheetah_matches_gymnasium_through_truncation() {
    let (steps, _, truncs) = check("HalfCheetah-v5", &record("HalfCheetah-v5", 1200, no_kick));
    assert!(
        steps >= 1200 && truncs >= 1,
        "{steps} steps, {truncs} truncations"
    );
}

#[test]
fn hopper_matches_gymnasium_through_terminations() {
    let (steps, terms, _) = check("Hopper-v5", &record("Hopper-v5", 1000, no_kick));
    assert!(
        steps >= 1000 && terms >= 2,
        "{steps} steps, {terms} terminations"
    );
}

#[test]
fn walker2d_matches_gymnasium_through_terminations() {
    let (steps, terms, _) = check("Walker2d-v5", &record("Walker2d-v5", 1000, no_kick));
    assert!(
        steps >= 1000 && terms >= 2,
        "{steps} steps, {terms} terminations"
    );
}

#[test]
fn ant_matches_gymnasium_through_terminations() {
    // Even episodes start with the torso thrown upwards, so it leaves the healthy heights.
    fn throw_up(k: usize, qvel: &mut [f64]) {
        if k.is_multiple_of(2) {
            qvel[2] += 6.0;
        }
    }
    let (steps, terms, _) = check("Ant-v5", &record("Ant-v5", 1000, throw_up));
    assert!(
        steps >= 1000 && terms >= 2,
        "{steps} steps, {terms} terminations"
    );
}

#[test]
fn humanoid_matches_gymnasium() {
    let (steps, terms, _) = check("Humanoid-v5", &record("Humanoid-v5", 1000, no_kick));
    assert!(
        steps >= 1000 && terms >= 1,
        "{steps} steps, {terms} terminations"
    );
}

#[test]
fn a_checkpointed_env_continues_bit_for_bit() {
    for id in [
        "HalfCheetah-v5",
        "Hopper-v5",
        "Walker2d-v5",
        "Ant-v5",
        "Humanoid-v5",
    ] {
        let mut a = make(id);
        let (low, high) = bounds(&a);
        let mut rng = SmallRng::seed_from_u64(3);
        let mut actions = || -> Vec<f32> {
            low.iter()
                .zip(&high)
                .map(|(l, h)| rng.random_range(*l..*h) * 0.3)
                .collect()
        };
        let mut obs = vec![0f32; a.spec().obs_dim];
        a.reset(Some(11), &mut obs);
        for _ in 0..25 {
            a.step(Action::Continuous(&actions()), &mut obs).unwrap();
        }
        let saved = serde_json::to_string(&a.save_state()).unwrap();
        let mut b = make(id);
        b.load_state(&serde_json::from_str(&saved).unwrap())
            .unwrap();
        let mut obs_b = obs.clone();
        for t in 0..40 {
            let act = actions();
            let sa = a.step(Action::Continuous(&act), &mut obs);
            let sb = b.step(Action::Continuous(&act), &mut obs_b);
            assert_eq!(sa, sb, "{id} step {t}");
            if sa.is_err() {
                break;
            }
            assert_eq!(a.observation_f64(), b.observation_f64(), "{id} step {t}");
            assert_eq!(a.save_state(), b.save_state(), "{id} step {t}");
            if let Ok(s) = sa {
                if s.terminated || s.truncated {
                    a.reset(Some(t as u64), &mut obs);
                    b.reset(Some(t as u64), &mut obs_b);
                }
            }
        }
    }
}

#[test]
fn bad_actions_and_states_are_refused() {
    let mut env = make("Hopper-v5");
    let mut obs = vec![0f32; 11];
    let err = env
        .step(Action::Continuous(&[0.0; 3]), &mut obs)
        .unwrap_err();
    assert!(err.to_string().contains("needs a reset"), "{err}");
    env.reset(Some(0), &mut obs);
    for bad in [&[0.0f32; 2][..], &[0.0, f32::NAN, 0.0]] {
        let err = env.step(Action::Continuous(bad), &mut obs).unwrap_err();
        assert!(
            err.to_string().contains("outside the action space"),
            "{err}"
        );
    }
    let err = env.step(Action::Discrete(1), &mut obs).unwrap_err();
    assert!(
        err.to_string().contains("outside the action space"),
        "{err}"
    );
    let mut state = env.save_state();
    state["physics"] = json!([1.0, 2.0]);
    let err = env.load_state(&state).unwrap_err().to_string();
    assert!(err.contains("physics values"), "{err}");
    let err = env
        .set_state(&[0.0; 3], &[0.0; 6], &mut obs)
        .unwrap_err()
        .to_string();
    assert!(err.contains("nq = 6"), "{err}");
}

#[test]
fn the_vector_env_resumes_exactly() {
    use isorl_envs::{make_vec, Actions};
    let atari = isorl_envs::atari::AtariOptions::default();
    let mut a = make_vec("Hopper-v5", 4, &atari).unwrap();
    a.reset(5);
    let actions: Vec<f32> = (0..12)
        .map(|i| ((i * 37 % 11) as f32 / 11.0) - 0.5)
        .collect();
    for _ in 0..30 {
        a.step(Actions::Continuous(&actions)).unwrap();
    }
    let saved = a.save_state();
    let mut b = make_vec("Hopper-v5", 4, &atari).unwrap();
    b.load_state(&saved).unwrap();
    for _ in 0..60 {
        a.step(Actions::Continuous(&actions)).unwrap();
        b.step(Actions::Continuous(&actions)).unwrap();
        assert_eq!(a.observations(), b.observations());
        assert_eq!(a.rewards(), b.rewards());
        assert_eq!(a.terminated(), b.terminated());
    }
    assert_eq!(a.drain_episodes(), b.drain_episodes());
}

/// The vector env's finished episodes carry the sums of the `info` terms the oracle compares
/// step by step above, the same sums as the tasks stepped one by one; the reward's terms add
/// up to the return.
#[test]
fn finished_episodes_carry_their_info_terms_summed() {
    use isorl_envs::{make_vec, Actions};
    let atari = isorl_envs::atari::AtariOptions::default();
    let mut vec_env = make_vec("Hopper-v5", 2, &atari).unwrap();
    vec_env.reset(7);
    let mut singles: Vec<MujocoEnv> = (0..2).map(|_| make("Hopper-v5")).collect();
    let mut obs = vec![0f32; 11];
    for (i, env) in singles.iter_mut().enumerate() {
        env.reset(Some(7 + i as u64), &mut obs);
    }
    let mut rng = SmallRng::seed_from_u64(3);
    let mut sums: Vec<Vec<(String, f64)>> = vec![Vec::new(); 2];
    let (mut want, mut got) = (Vec::new(), Vec::new());
    for _ in 0..400 {
        let actions: Vec<f32> = (0..6).map(|_| rng.random_range(-1.0..1.0)).collect();
        vec_env.step(Actions::Continuous(&actions)).unwrap();
        got.extend(vec_env.drain_episodes());
        for (i, env) in singles.iter_mut().enumerate() {
            let step = env
                .step(Action::Continuous(&actions[i * 3..(i + 1) * 3]), &mut obs)
                .unwrap();
            for (name, value) in env.step_info() {
                match sums[i].iter_mut().find(|(k, _)| k == name) {
                    Some((_, s)) => *s += value,
                    None => sums[i].push((name.to_string(), value)),
                }
            }
            if step.terminated || step.truncated {
                want.push((i, std::mem::take(&mut sums[i])));
                env.reset(None, &mut obs);
            }
        }
    }
    assert!(want.len() >= 4, "{} episodes", want.len());
    assert_eq!(got.len(), want.len());
    for (ep, (i, sums)) in got.iter().zip(&want) {
        assert_eq!(ep.env_index, *i);
        assert_eq!(&ep.info_sums, sums);
        let names: Vec<&str> = sums.iter().map(|(k, _)| k.as_str()).collect();
        assert_eq!(
            names,
            [
                "reward_forward",
                "reward_ctrl",
                "reward_survive",
                "x_velocity",
                "x_position"
            ]
        );
        let reward_terms: f64 = sums
            .iter()
            .filter(|(k, _)| k.starts_with("reward_"))
            .map(|(_, v)| v)
            .sum();
        assert!((reward_terms - ep.episode_return).abs() < 1e-9, "{ep:?}");
    }
}

#[test]
fn the_side_view_draws_the_body_and_follows_it() {
    use isorl_envs::mujoco::render::side_view;
    let mut env = make("Walker2d-v5");
    let mut obs = vec![0f32; 17];
    env.reset(Some(0), &mut obs);
    let (w, h) = (160, 120);
    let first = side_view(&env, w, h);
    assert_eq!(first.len(), w * h);
    // The body is drawn darker than the sky, above the floor (the floor starts at row 96).
    let body = first[..96 * w].iter().filter(|&&p| p < 200).count();
    assert!(body > 100, "{body} body pixels");
    for _ in 0..5 {
        env.step(
            Action::Continuous(&[1.0, -1.0, 1.0, -1.0, 1.0, -1.0]),
            &mut obs,
        )
        .unwrap();
    }
    assert_ne!(
        first,
        side_view(&env, w, h),
        "the drawing does not follow the state"
    );
}
