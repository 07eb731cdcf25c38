//! Facts about the vector env: same-step autoreset with the final observation, episode
//! statistics, errors instead of panics, identical results on and off the thread pool.

use isorl_envs::{make, Actions, SyncVecEnv, VecEnv};

fn cartpoles(n: usize, parallel_from: usize) -> SyncVecEnv {
    SyncVecEnv::new(n, || make("CartPole-v1").unwrap()).with_parallel_threshold(parallel_from)
}

#[test]
fn finished_episodes_reset_in_the_same_step_and_keep_their_final_observation() {
    let mut v = cartpoles(3, usize::MAX);
    v.reset(11);
    let mut steps = [0usize; 3];
    let mut returns = [0f64; 3];
    let mut finished = Vec::new();
    // Always push right: every pole falls within a few dozen steps.
    for _ in 0..200 {
        let before: Vec<f32> = v.observations().to_vec();
        v.step(Actions::Discrete(&[1, 1, 1])).unwrap();
        for i in 0..3 {
            steps[i] += 1;
            returns[i] += v.rewards()[i] as f64;
            let done = v.terminated()[i] || v.truncated()[i];
            assert_eq!(v.final_observation(i).is_some(), done);
            if let Some(fin) = v.final_observation(i) {
                // The final observation is past the limit; the new one is a fresh start.
                assert!(fin[0].abs() > 2.4 || fin[2].abs() > 0.2094, "{fin:?}");
                let now = &v.observations()[i * 4..i * 4 + 4];
                assert!(now.iter().all(|x| x.abs() <= 0.05), "{now:?}");
                assert_ne!(&before[i * 4..i * 4 + 4], now);
                finished.push((i, returns[i], steps[i]));
                steps[i] = 0;
                returns[i] = 0.0;
            }
        }
    }
    let stats = v.drain_episodes();
    assert_eq!(stats.len(), finished.len());
    for (s, (i, r, l)) in stats.iter().zip(&finished) {
        assert_eq!((s.env_index, s.episode_return, s.length), (*i, *r, *l));
    }
    assert!(v.drain_episodes().is_empty());
}

#[test]
fn invalid_actions_are_errors_naming_the_environment_on_and_off_the_pool() {
    for parallel_from in [1, usize::MAX] {
        let mut v = cartpoles(4, parallel_from);
        v.reset(0);
        let err = v
            .step(Actions::Discrete(&[0, 1, 2, 0]))
            .unwrap_err()
            .to_string();
        assert_eq!(
            err,
            "action 2 is outside the action space Discrete(2) (environment 2)"
        );
        let err = v.step(Actions::Discrete(&[0, 1])).unwrap_err().to_string();
        assert!(err.contains("expected 4 actions"), "{err}");
    }
    let mut p = SyncVecEnv::new(2, || make("Pendulum-v1").unwrap());
    p.reset(0);
    assert!(p
        .step(Actions::Continuous(&[0.0, f32::NAN]))
        .unwrap_err()
        .to_string()
        .contains("environment 1"));
}

#[test]
fn the_thread_pool_gives_the_same_trajectories() {
    let mut a = cartpoles(16, 1);
    let mut b = cartpoles(16, usize::MAX);
    a.reset(5);
    b.reset(5);
    for t in 0..300u32 {
        let actions: Vec<u32> = (0..16u32).map(|i| (i * 7 + t * 3) % 2).collect();
        a.step(Actions::Discrete(&actions)).unwrap();
        b.step(Actions::Discrete(&actions)).unwrap();
        assert_eq!(a.observations(), b.observations());
        assert_eq!(a.terminated(), b.terminated());
    }
    assert_eq!(a.drain_episodes(), b.drain_episodes());
}

#[test]
fn seeds_make_resets_reproducible() {
    let mut a = cartpoles(2, usize::MAX);
    let mut b = cartpoles(2, usize::MAX);
    a.reset(3);
    b.reset(3);
    assert_eq!(a.observations(), b.observations());
    // Environment i is seeded with seed + i: the two differ from each other.
    assert_ne!(&a.observations()[..4], &a.observations()[4..]);
    b.reset(4);
    assert_ne!(a.observations(), b.observations());
}

/// Runs `steps` random-but-fixed actions and returns every observation, reward and flag seen.
fn trace(
    env: &mut SyncVecEnv,
    steps: usize,
    actions: usize,
) -> Vec<(Vec<f32>, Vec<f32>, Vec<bool>, Vec<bool>)> {
    let n = env.num_envs();
    (0..steps)
        .map(|t| {
            let a: Vec<u32> = (0..n).map(|i| ((t * 7 + i * 3) % actions) as u32).collect();
            env.step(Actions::Discrete(&a)).unwrap();
            (
                env.observations().to_vec(),
                env.rewards().to_vec(),
                env.terminated().to_vec(),
                env.truncated().to_vec(),
            )
        })
        .collect()
}

#[test]
fn a_saved_state_continues_exactly_where_it_was() {
    for id in [
        "CartPole-v1",
        "Acrobot-v1",
        "Breakout-MinAtar",
        "MinAtar/Asterix",
        "MinAtar/Freeway",
        "Seaquest-MinAtar",
        "SpaceInvaders-MinAtar",
    ] {
        let make = || SyncVecEnv::new(4, || isorl_envs::make(id).unwrap());
        let mut a = make();
        a.reset(11);
        let actions = match a.action_space() {
            isorl_envs::Space::Discrete(k) => k,
            other => panic!("{other:?}"),
        };
        trace(&mut a, 300, actions);
        // Through JSON text, as a checkpoint stores it.
        let saved = serde_json::to_string(&a.save_state()).unwrap();
        let mut b = make();
        b.reset(999);
        b.load_state(&serde_json::from_str(&saved).unwrap())
            .unwrap();
        assert_eq!(a.drain_episodes(), b.drain_episodes(), "{id}");
        assert_eq!(
            trace(&mut a, 500, actions),
            trace(&mut b, 500, actions),
            "{id}"
        );
        assert_eq!(a.drain_episodes(), b.drain_episodes(), "{id}");
    }
}

#[test]
fn a_state_of_another_shape_is_refused_with_the_reason() {
    let mut a = SyncVecEnv::new(4, || isorl_envs::make("CartPole-v1").unwrap());
    a.reset(0);
    let saved = a.save_state();
    let mut small = SyncVecEnv::new(2, || isorl_envs::make("CartPole-v1").unwrap());
    let err = small.load_state(&saved).unwrap_err().to_string();
    assert!(
        err.contains("4 environments") && err.contains("has 2"),
        "{err}"
    );
    let mut other = SyncVecEnv::new(4, || isorl_envs::make("Breakout-MinAtar").unwrap());
    let err = other.load_state(&saved).unwrap_err().to_string();
    assert!(err.contains("Breakout"), "{err}");
}
