//! `isorl train` on a real MuJoCo task (feature `mujoco`): a tiny PPO + SIGReg run on
//! Hopper-v5 with the `ppo-mujoco` preset's settings (separate actor and critic, observation and
//! reward normalisation) leaves a run folder, and resuming it from its first checkpoint (the
//! physics states in the checkpoint) ends with the same parameters and metrics as the
//! uninterrupted run. The models come from the gymnasium that `.venv` (or `$ISORL_PYTHON`) has.
#![cfg(feature = "mujoco")]

mod common;

use common::{
    assert_eval_video, assert_resume_matches_the_uninterrupted_run, isorl_ok, python_with,
};
use std::path::Path;

fn isorl(args: &[&str]) {
    isorl_ok(args, &[]);
}

#[test]
fn a_tiny_ppo_hopper_run_trains_and_resumes_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let full = tmp.path().join("full");
    let run = |out: &Path| {
        isorl(&[
            "train",
            "--preset",
            "ppo-mujoco",
            "--env",
            "Hopper-v5",
            "--seed",
            "4",
            "--steps",
            "768",
            "--set",
            "ppo.num_envs=2",
            "--set",
            "ppo.num_steps=128",
            "--set",
            "ppo.num_minibatches=4",
            "--set",
            "ppo.update_epochs=2",
            "--set",
            "log.points=3",
            "--set",
            "log.eval_episodes=1",
            "--set",
            "log.final_eval_episodes=1",
            "--set",
            "log.eval_max_steps=50",
            "--set",
            "log.diagnostic_samples=32",
            "--set",
            "checkpoint.every_iterations=1",
            "--out",
            out.to_str().unwrap(),
            "-q",
        ])
    };
    run(&full);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(full.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["steps"].as_u64(), Some(768), "{summary}");
    assert_eq!(summary["env"].as_str(), Some("Hopper-v5"), "{summary}");
    let metrics = std::fs::read_to_string(full.join("metrics.csv")).unwrap();
    let header: Vec<&str> = metrics.lines().next().unwrap().split(',').collect();
    for column in ["policy_loss", "sigreg", "feature_rank", "episodic_return"] {
        assert!(header.contains(&column), "{column} missing from {header:?}");
    }
    // Hopper's reward terms, summed over each episode and averaged over the episodes of the
    // interval, add up to the mean return: forward + survive + control cost (no contact).
    let rows: Vec<serde_json::Value> = std::fs::read_to_string(full.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let mut with_episodes = 0;
    for row in &rows {
        let Some(ret) = row["episodic_return"].as_f64() else {
            assert!(row["reward_forward"].is_null(), "{row}");
            continue;
        };
        with_episodes += 1;
        let term = |k: &str| row[k].as_f64().unwrap_or_else(|| panic!("{k} in {row}"));
        let sum = term("reward_forward") + term("reward_survive") + term("reward_ctrl");
        assert!(
            (sum - ret).abs() <= 1e-9 * ret.abs().max(1.0),
            "{sum} vs {ret}: {row}"
        );
        assert!(
            term("reward_ctrl") <= 0.0 && term("reward_survive") > 0.0,
            "{row}"
        );
        assert!(
            term("x_velocity").is_finite() && row["reward_contact"].is_null(),
            "{row}"
        );
    }
    assert!(
        with_episodes > 0,
        "no log point with a finished episode: {rows:?}"
    );
    // `curves.png` gets the reward terms' row: three rows of panels, not two.
    let png = std::fs::read(full.join("curves.png")).unwrap();
    let height = u32::from_be_bytes(png[20..24].try_into().unwrap());
    assert_eq!(height, 3 * 410, "curves.png");

    // A video of the greedy policy: the side view, 320 × 240, 20 frames a second.
    let py = python_with("PIL", "MuJoCo video test");
    assert_eval_video(
        &py,
        &full,
        &tmp.path().join("hopper.gif"),
        40,
        (320, 258),
        50,
        &[],
    );

    // A crash after the first checkpoint, then --resume.
    assert_resume_matches_the_uninterrupted_run(&full, &tmp.path().join("half"), &[]);
}

#[test]
fn envs_play_draws_a_task_as_a_png_strip_and_envs_bench_steps_it() {
    let tmp = tempfile::tempdir().unwrap();
    let png = tmp.path().join("hopper.png");
    let out = isorl_ok(
        &[
            "envs",
            "play",
            "Hopper-v5",
            "--steps",
            "9",
            "--png",
            png.to_str().unwrap(),
        ],
        &[],
    );
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("9 frames"),
        "{out:?}"
    );
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    let out = isorl_ok(
        &[
            "envs",
            "bench",
            "Ant-v5",
            "--num-envs",
            "2",
            "--steps",
            "400",
            "--json",
        ],
        &[],
    );
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(r["steps"].as_u64(), Some(400), "{r}");
    assert!(r["steps_per_second"].as_f64().unwrap() > 0.0, "{r}");
}
