//! `isorl train` / `isorl eval` on a real Atari game (feature `atari`): a tiny PQN run on
//! Breakout-v5 through the Nature CNN leaves a run folder with a human-normalized final score,
//! and resuming it from the middle (ALE states in the checkpoint) ends with the same
//! parameters and metrics as the uninterrupted run. ROMs come from the ale-py that
//! `$ISORL_PYTHON` (or `.venv`) has, as `.ci/run` installs it.
#![cfg(feature = "atari")]

mod common;

use common::{
    assert_eval_video, assert_resume_matches_the_uninterrupted_run, isorl_ok, python_with,
};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A Python with ale-py for the ROMs.
fn python_with_ale() -> String {
    python_with("ale_py", "Atari test")
}

fn isorl(py: &str, args: &[&str]) -> Output {
    isorl_ok(args, &[("ISORL_PYTHON", py)])
}

/// 4 iterations of 2 envs × 8 steps, a checkpoint every 2 iterations.
fn tiny_atari_config(dir: &Path) -> PathBuf {
    let text = r#"agent = "pqn"
env = "Breakout-v5"
seed = 5
total_steps = 64
reg_coef = 1.0
[pqn]
num_envs = 2
num_steps = 8
num_minibatches = 2
update_epochs = 1
lr = 2.5e-4
eps_decay_fraction = 0.5
[network]
encoder = "atari"
layers = 1
width = 32
[atari]
noop_max = 10
[log]
points = 2
eval_episodes = 1
final_eval_episodes = 2
eval_max_steps = 40
diagnostic_samples = 16
[checkpoint]
every_iterations = 2
keep = 5
"#;
    let path = dir.join("atari.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// `isorl train --config cfg --out out -q`.
fn train(py: &str, cfg: &Path, out: &Path) {
    isorl(
        py,
        &[
            "train",
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "-q",
        ],
    );
}

/// The resume check of `common`, with the ROMs' Python.
fn resume_matches_the_uninterrupted_run(py: &str, full: &Path, half: &Path) {
    assert_resume_matches_the_uninterrupted_run(full, half, &[("ISORL_PYTHON", py)]);
}

/// PPO through the Nature CNN without LayerNorm (the host path): a tiny run on Breakout-v5
/// writes the PPO columns and resumes exactly.
#[test]
fn a_tiny_ppo_breakout_run_trains_through_the_cnn_and_resumes_exactly() {
    let py = python_with_ale();
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("ppo-atari.toml");
    std::fs::write(
        &cfg,
        r#"agent = "ppo"
env = "Breakout-v5"
seed = 3
total_steps = 96
reg_coef = 0.2
[ppo]
num_envs = 2
num_steps = 16
num_minibatches = 2
update_epochs = 2
clip_vloss = true
[ppo.optimizer]
kind = "radam"
eps = 1e-5
[network]
encoder = "atari"
layers = 2
width = 32
layer_norm = false
[atari]
noop_max = 10
[log]
points = 3
eval_episodes = 1
final_eval_episodes = 1
eval_max_steps = 30
diagnostic_samples = 16
[checkpoint]
every_iterations = 1
keep = 5
"#,
    )
    .unwrap();
    let full = tmp.path().join("full");
    train(&py, &cfg, &full);
    let metrics = std::fs::read_to_string(full.join("metrics.csv")).unwrap();
    let header: Vec<&str> = metrics.lines().next().unwrap().split(',').collect();
    for column in [
        "policy_loss",
        "approx_kl",
        "dormant_encoder_pct",
        "feature_rank",
    ] {
        assert!(header.contains(&column), "{column} missing from {header:?}");
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(full.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["steps"].as_u64(), Some(96), "{summary}");
    assert!(
        summary["final_eval_human_normalized"].is_number(),
        "{summary}"
    );
    resume_matches_the_uninterrupted_run(&py, &full, &tmp.path().join("half"));
}

#[test]
fn a_tiny_breakout_run_reports_human_normalized_scores_and_resumes_exactly() {
    let py = python_with_ale();
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tiny_atari_config(tmp.path());
    let full = tmp.path().join("full");
    train(&py, &cfg, &full);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(full.join("summary.json")).unwrap()).unwrap();
    let score = summary["final_eval_return"].as_f64().unwrap();
    let normalized = summary["final_eval_human_normalized"].as_f64().unwrap();
    assert!(
        ((score - 1.7) / (30.5 - 1.7) - normalized).abs() < 1e-9,
        "{summary}"
    );
    let config = std::fs::read_to_string(full.join("config.toml")).unwrap();
    assert!(
        config.contains("[atari]") && config.contains("noop_max = 10"),
        "{config}"
    );

    resume_matches_the_uninterrupted_run(&py, &full, &tmp.path().join("half"));

    // `isorl eval` plays whole games with the checkpoint's greedy policy.
    let out = isorl(
        &py,
        &[
            "eval",
            full.to_str().unwrap(),
            "--episodes",
            "2",
            "--max-steps",
            "30",
        ],
    );
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("return"),
        "{out:?}"
    );

    // Its video: the emulator's colour screen, 160 × 210, a frame per agent step at 15 a
    // second (a GIF delay of 6 hundredths), as Pillow reads it.
    let gif = tmp.path().join("breakout.gif");
    let json = assert_eval_video(
        &py,
        &full,
        &gif,
        30,
        (160, 228),
        60,
        &[("ISORL_PYTHON", &py)],
    );
    assert_eq!(json["returns"].as_array().map(Vec::len), Some(1), "{json}");
}

#[test]
fn without_roms_the_error_says_what_to_run() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tiny_atari_config(tmp.path());
    let out = Command::new(env!("CARGO_BIN_EXE_isorl"))
        .args(["train", "--config", cfg.to_str().unwrap(), "--out"])
        .arg(tmp.path().join("run"))
        .args([
            "--set",
            &format!("atari.rom_dir=\"{}\"", tmp.path().display()),
        ])
        .env("ISORL_PYTHON", "/nonexistent/python")
        .env_remove("ISORL_ATARI_ROMS")
        .current_dir(tmp.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("breakout.bin") && err.contains("pip install ale-py"),
        "{err}"
    );
}
