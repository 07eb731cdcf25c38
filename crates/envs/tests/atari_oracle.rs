//! The `atari` feature's emulator against ALE's own Python package (`ale-py` from PyPI): for
//! three games, from the same ROM file (ale-py's), seed and action sequence with no sticky
//! actions, every raw grayscale screen, reward, life count and game-over flag agree frame for
//! frame over 4000 frames, across game resets. Then the preprocessed env on the real
//! emulator: its checkpoint state continues identically, and a vector env of it runs.
#![cfg(feature = "atari")]

mod oracle;

use isorl_envs::atari::ale::Ale;
use isorl_envs::atari::preprocess::{SCREEN_HEIGHT, SCREEN_WIDTH};
use isorl_envs::atari::{self, AtariOptions, Emulator};
use isorl_envs::Actions;
use rand::rngs::SmallRng;
use rand::{RngExt, SeedableRng};
use serde_json::json;
use std::path::PathBuf;
use std::process::Command;

const FRAMES: usize = 4000;
const SCREEN: usize = SCREEN_HEIGHT * SCREEN_WIDTH;

/// ale-py's ROM folder, from the oracle's Python.
fn ale_py_roms(py: &str) -> PathBuf {
    let out = Command::new(py)
        .args([
            "-c",
            "import ale_py.roms, os; print(os.path.dirname(ale_py.roms.__file__))",
        ])
        .output()
        .unwrap();
    assert!(out.status.success());
    PathBuf::from(String::from_utf8(out.stdout).unwrap().trim())
}

fn replay_matches(name: &str) {
    let py = oracle::python_with("ale_py");
    let game = atari::games::game(name).unwrap();
    let rom = atari::roms::find_rom(game, Some(&ale_py_roms(&py))).unwrap();
    let mut ale = Ale::load(game, &rom, 7).unwrap();
    let minimal = ale.minimal_action_set();
    // Random actions of the minimal set, each held for 4 frames as an agent's would be.
    let mut rng = SmallRng::seed_from_u64(2026);
    let mut actions = Vec::with_capacity(FRAMES);
    while actions.len() < FRAMES {
        let a = minimal[rng.random_range(0..minimal.len())];
        actions.extend([a; 4]);
    }
    let screens_path =
        std::env::temp_dir().join(format!("isorl-ale-{name}-{}.bin", std::process::id()));
    let reference = oracle::run_json(
        &py,
        concat!(env!("CARGO_MANIFEST_DIR"), "/tests/oracle/ale_replay.py"),
        &json!({"rom": rom, "seed": 7, "actions": actions, "screens": screens_path}),
    );
    let screens = std::fs::read(&screens_path).unwrap();
    std::fs::remove_file(&screens_path).ok();
    assert_eq!(screens.len(), FRAMES * SCREEN);
    let want_minimal: Vec<u8> =
        serde_json::from_value(reference["minimal_actions"].clone()).unwrap();
    assert_eq!(minimal, want_minimal, "{name}: minimal action sets differ");
    let mut screen = vec![0u8; SCREEN];
    let (mut total, mut resets) = (0i64, 0);
    for (t, &a) in actions.iter().enumerate() {
        let r = ale.act(a);
        ale.grayscale_screen(&mut screen);
        let want = &screens[t * SCREEN..(t + 1) * SCREEN];
        if let Some(px) = screen.iter().zip(want).position(|(x, y)| x != y) {
            panic!(
                "{name}: screens differ at frame {t}, pixel ({}, {}): {} vs ale-py's {}",
                px / SCREEN_WIDTH,
                px % SCREEN_WIDTH,
                screen[px],
                want[px]
            );
        }
        assert_eq!(
            r as i64,
            reference["rewards"][t].as_i64().unwrap(),
            "{name}: reward at frame {t}"
        );
        assert_eq!(
            ale.lives() as i64,
            reference["lives"][t].as_i64().unwrap(),
            "{name}: lives at frame {t}"
        );
        let over = ale.game_over();
        assert_eq!(
            over,
            reference["game_over"][t].as_bool().unwrap(),
            "{name}: game over at frame {t}"
        );
        total += r as i64;
        if over {
            ale.reset_game();
            resets += 1;
        }
    }
    eprintln!(
        "{name}: {FRAMES} frames identical to ale-py (total reward {total}, {resets} game overs)"
    );
}

#[test]
fn breakout_frames_match_ale_py() {
    replay_matches("Breakout");
}

#[test]
fn pong_frames_match_ale_py() {
    replay_matches("Pong");
}

#[test]
fn space_invaders_frames_match_ale_py() {
    replay_matches("SpaceInvaders");
}

fn options(py: &str) -> AtariOptions {
    AtariOptions {
        rom_dir: Some(ale_py_roms(py)),
        ..AtariOptions::default()
    }
}

#[test]
fn a_checkpointed_real_game_continues_identically() {
    let py = oracle::python_with("ale_py");
    let o = AtariOptions {
        repeat_action_probability: 0.25,
        ..options(&py)
    };
    let mut a = atari::make_env("Breakout-v5", &o).unwrap();
    let mut b = atari::make_env("Breakout-v5", &o).unwrap();
    let len = a.observation_len();
    let (mut oa, mut ob) = (vec![0u8; len], vec![0u8; len]);
    a.reset_frames(Some(3), &mut oa);
    let mut rng = SmallRng::seed_from_u64(1);
    for _ in 0..150 {
        if a.step_frames(rng.random_range(0..4), &mut oa)
            .unwrap()
            .terminated
        {
            a.reset_frames(None, &mut oa);
        }
    }
    b.restore(&a.state()).unwrap();
    for t in 0..300 {
        let act = rng.random_range(0..4);
        let (sa, sb) = (
            a.step_frames(act, &mut oa).unwrap(),
            b.step_frames(act, &mut ob).unwrap(),
        );
        assert_eq!(sa, sb, "step {t}");
        assert_eq!(oa, ob, "observation at step {t}");
        if sa.terminated {
            a.reset_frames(None, &mut oa);
            b.reset_frames(None, &mut ob);
        }
    }
    // Another game's state does not load.
    let mut pong = atari::make_env("Pong-v5", &o).unwrap();
    assert!(pong.restore(&a.state()).is_err());
}

/// Games loaded and dropped on four threads at once (as two runs trained side by side in one
/// process load theirs) play frame for frame like one loaded alone: loading touches Stella's
/// process-wide state, which `Ale` serialises.
#[test]
fn games_loaded_on_several_threads_at_once_play_like_one_loaded_alone() {
    let py = oracle::python_with("ale_py");
    let o = options(&py);
    let play = |o: &AtariOptions| {
        let mut env = atari::make_env("SpaceInvaders-v5", o).unwrap();
        let mut obs = vec![0u8; env.observation_len()];
        env.reset_frames(Some(9), &mut obs);
        let mut rng = SmallRng::seed_from_u64(4);
        let mut seen = Vec::new();
        for _ in 0..60 {
            let step = env.step_frames(rng.random_range(0..6), &mut obs).unwrap();
            seen.push((step.reward, obs.iter().map(|&v| v as u64).sum::<u64>()));
        }
        seen
    };
    let alone = play(&o);
    let together: Vec<_> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..4)
            .map(|_| scope.spawn(|| (0..3).map(|_| play(&o)).collect::<Vec<_>>()))
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap())
            .collect()
    });
    assert_eq!(together.len(), 12);
    for (k, run) in together.iter().enumerate() {
        assert_eq!(run, &alone, "game {k} loaded beside others");
    }
}

#[test]
fn the_vector_env_plays_whole_games_of_breakout() {
    let py = oracle::python_with("ale_py");
    let mut v = atari::make_vec("Breakout-v5", 4, &options(&py)).unwrap();
    assert_eq!(v.observation_space().shape(), vec![4, 84, 84]);
    assert_eq!(v.action_space(), isorl_envs::Space::Discrete(4));
    v.reset(0);
    let mut rng = SmallRng::seed_from_u64(5);
    let mut episodes = Vec::new();
    let mut acts = [0u32; 4];
    let mut lives_lost = 0;
    while episodes.len() < 4 {
        acts.iter_mut().for_each(|a| *a = rng.random_range(0..4));
        v.step(Actions::Discrete(&acts)).unwrap();
        lives_lost += v.terminated().iter().filter(|&&t| t).count();
        assert!(
            v.rewards().iter().all(|&r| r == 0.0 || r == 1.0),
            "clipped rewards"
        );
        episodes.extend(v.drain_episodes());
    }
    // Breakout has 5 lives: the agent sees ≥ 5 terminations per game, a game is one episode.
    assert!(lives_lost >= 5 * 4, "{lives_lost}");
    for e in &episodes {
        assert!(e.length > 20 && e.episode_return >= 0.0, "{e:?}");
    }
    assert!(v.observations().iter().all(|&x| (0.0..=255.0).contains(&x)));
}

/// The preprocessed observations against ale-py's own envpool-style vector env
/// (`ale_py.vector_env.AtariVectorEnv`, whose resize is OpenCV's `INTER_AREA`), with the
/// settings that leave nothing random (no no-op starts, no sticky actions): every step's
/// reward and 4 × 84 × 84 stack agree, across game overs and resets, but for two places
/// where ale-py's vector env and envpool (which isorl follows) differ by design: the slots
/// older than a game's start (ale-py zero-fills them, envpool repeats the first frame), and
/// the observation of a game over (see below).
fn preprocessing_matches(name: &str, steps: usize) {
    let py = oracle::python_with("ale_py");
    let game = atari::games::game(name).unwrap();
    let o = AtariOptions {
        noop_max: 0,
        episodic_life: false,
        reward_clip: false,
        ..options(&py)
    };
    let mut env = atari::make_env(&game.id(), &o).unwrap();
    let n = env.action_codes().len();
    let mut rng = SmallRng::seed_from_u64(11);
    let actions: Vec<usize> = (0..steps).map(|_| rng.random_range(0..n)).collect();
    let path = std::env::temp_dir().join(format!("isorl-alevec-{name}-{}.bin", std::process::id()));
    let reference = oracle::run_json(
        &py,
        concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/oracle/ale_vector_obs.py"
        ),
        &json!({"rom": game.rom, "actions": actions, "obs": path, "frame_skip": 4}),
    );
    let want = std::fs::read(&path).unwrap();
    std::fs::remove_file(&path).ok();
    let len = env.observation_len();
    let mut obs = vec![0u8; len];
    env.reset_frames(Some(0), &mut obs);
    // At a game's start envpool fills the whole stack with the first frame and ale-py's
    // vector env fills the older slots with zeros: slots older than the game are skipped.
    let frame = 84 * 84;
    let compare = |t: usize, since_reset: usize, obs: &[u8]| {
        let skip = 3usize.saturating_sub(since_reset) * frame;
        let (obs, w) = (&obs[skip..], &want[t * len + skip..(t + 1) * len]);
        if let Some(i) = obs.iter().zip(w).position(|(a, b)| a != b) {
            let differing = obs.iter().zip(w).filter(|(a, b)| a != b).count();
            panic!(
                "{name}: observation {t} differs at (frame {}, row {}, col {}): {} vs ale-py's {} \
                 ({differing} values differ)",
                (i + skip) / frame,
                i % frame / 84,
                i % 84,
                obs[i],
                w[i]
            );
        }
    };
    compare(0, 0, &obs);
    let rewards = reference["rewards"].as_array().unwrap();
    let ended = reference["terminated"].as_array().unwrap();
    let (mut since_reset, mut games, mut terminal_skipped) = (0, 0, 0);
    for t in 0..rewards.len() {
        if t > 0 && ended[t - 1].as_bool().unwrap() {
            // ale-py's next-step autoreset: this step is the reset.
            env.reset_frames(None, &mut obs);
            since_reset = 0;
            games += 1;
            compare(t + 1, since_reset, &obs);
            continue;
        }
        let s = env.step_frames(actions[t], &mut obs).unwrap();
        since_reset += 1;
        assert_eq!(
            s.raw_reward,
            rewards[t].as_f64().unwrap(),
            "{name}: reward at step {t}"
        );
        assert_eq!(
            s.game_ended,
            ended[t].as_bool().unwrap(),
            "{name}: game end at step {t}"
        );
        if s.terminated {
            // The observation of a game over: envpool pushes the screen of the frame the game
            // ended on, ale-py's vector env does not read that screen (it keeps the buffers
            // of earlier frames). No learner reads it (a terminal state is not bootstrapped
            // from); isorl follows envpool, docs/algorithms.md §5.
            terminal_skipped += 1;
            continue;
        }
        compare(t + 1, since_reset, &obs);
    }
    assert!(
        games >= 1 || name == "Pong",
        "{name}: the run should cross a game end"
    );
    eprintln!(
        "{name}: {} preprocessed observations identical to ale-py's vector env ({games} resets, \
         {terminal_skipped} game-over observations not compared)",
        rewards.len() + 1 - terminal_skipped
    );
}

#[test]
fn breakout_preprocessing_matches_ale_py_vector_env() {
    preprocessing_matches("Breakout", 1500);
}

#[test]
fn pong_preprocessing_matches_ale_py_vector_env() {
    preprocessing_matches("Pong", 1500);
}

#[test]
fn space_invaders_preprocessing_matches_ale_py_vector_env() {
    preprocessing_matches("SpaceInvaders", 1500);
}
