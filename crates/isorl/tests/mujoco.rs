//! `isorl train` on a real MuJoCo task (feature `mujoco`): a tiny PPO + SIGReg run on
//! Hopper-v5 with the `ppo-mujoco` preset's settings (separate actor and critic, observation and
//! reward normalisation) leaves a run folder, and resuming it from its first checkpoint (the
//! physics states in the checkpoint) ends with the same parameters and metrics as the
//! uninterrupted run. The models come from the gymnasium that `.venv` (or `$ISORL_PYTHON`) has.
#![cfg(feature = "mujoco")]

mod common;

use common::{assert_resume_matches_the_uninterrupted_run, isorl_ok};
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
