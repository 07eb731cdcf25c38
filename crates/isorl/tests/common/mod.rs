//! Helpers shared by the run-folder tests (`train.rs`, `atari.rs`, `mujoco.rs`).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Runs the isorl binary with `args` and the environment variables `vars`; panics with its
/// output unless it succeeds.
pub fn isorl_ok(args: &[&str], vars: &[(&str, &str)]) -> Output {
    let out = Command::new(env!("CARGO_BIN_EXE_isorl"))
        .args(args)
        .envs(vars.iter().copied())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "stdout: {}\nstderr: {}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Copies `full` as a crash after its first checkpoint leaves it into `half`, resumes that with
/// `isorl train --resume` (environment `vars`), and checks the metrics and final parameters
/// equal the uninterrupted run's.
pub fn assert_resume_matches_the_uninterrupted_run(
    full: &Path,
    half: &Path,
    vars: &[(&str, &str)],
) {
    copy_as_crashed_after_first_checkpoint(full, half);
    isorl_ok(&["train", "--resume", half.to_str().unwrap(), "-q"], vars);
    assert_eq!(metrics_without_timing(full), metrics_without_timing(half));
    let last = |d: &Path| std::fs::read(checkpoints(d).pop().unwrap()).unwrap();
    assert_eq!(
        safetensors_params(&last(full)),
        safetensors_params(&last(half)),
        "final parameters differ"
    );
}

/// Writes into `half` the run folder `full` as a crash after its first checkpoint leaves it:
/// every file but `summary.json`, and only the first checkpoint.
pub fn copy_as_crashed_after_first_checkpoint(full: &Path, half: &Path) {
    std::fs::create_dir_all(half.join("checkpoints")).unwrap();
    for e in std::fs::read_dir(full).unwrap() {
        let p = e.unwrap().path();
        if p.is_file() && p.file_name().unwrap() != "summary.json" {
            std::fs::copy(&p, half.join(p.file_name().unwrap())).unwrap();
        }
    }
    let first = &checkpoints(full)[0];
    std::fs::copy(
        first,
        half.join("checkpoints").join(first.file_name().unwrap()),
    )
    .unwrap();
}

/// A small run: 8 iterations of 8 envs × 32 steps, checkpoints every 4 iterations.
pub fn tiny_config(dir: &Path, env: &str, engine: &str) -> PathBuf {
    let net = if env.contains("MinAtar") {
        "encoder = \"minatar\"\nconv_channels = 4\nlayers = 1\nwidth = 16"
    } else {
        "encoder = \"flat\"\nlayers = 2\nwidth = 16"
    };
    let text = format!(
        r#"agent = "pqn"
env = "{env}"
seed = 3
total_steps = 2048
reg_coef = 1.0
[pqn]
num_envs = 8
num_steps = 32
num_minibatches = 4
update_epochs = 2
lr = 1e-3
eps_decay_fraction = 0.5
engine = "{engine}"
[network]
{net}
[regularizer]
kind = "sigreg"
[log]
points = 4
eval_episodes = 2
final_eval_episodes = 2
eval_max_steps = 200
diagnostic_samples = 32
[checkpoint]
every_iterations = 4
keep = 5
"#
    );
    let path = dir.join(format!("{}-{engine}.toml", env.replace('/', "_")));
    std::fs::write(&path, text).unwrap();
    path
}

/// A version-1 `.npy` file: `descr` (`<f4`, `<f8`), a shape tuple as text, the raw data.
pub fn npy(descr: &str, shape: &str, payload: &[u8]) -> Vec<u8> {
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    while !(10 + header.len() + 1).is_multiple_of(64) {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend((header.len() as u16).to_le_bytes());
    out.extend(header.as_bytes());
    out.extend(payload);
    out
}

/// `isorl train --config CONFIG --out OUT -q`.
pub fn train_args<'a>(config: &'a Path, out: &'a Path) -> [&'a str; 6] {
    [
        "train",
        "--config",
        config.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "-q",
    ]
}

/// A run's checkpoint files, oldest first.
pub fn checkpoints(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir.join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    v.sort();
    v
}

/// metrics.csv without the timing columns (sps, wall_seconds), found by name.
pub fn metrics_without_timing(dir: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let keep: Vec<bool> = header
        .iter()
        .map(|c| !isorl_lab::train::metrics::TIMING_COLUMNS.contains(c))
        .collect();
    text.lines()
        .map(|l| {
            let cells: Vec<&str> = l
                .split(',')
                .zip(&keep)
                .filter_map(|(c, &k)| k.then_some(c))
                .collect();
            cells.join(",")
        })
        .collect()
}

/// The `params` tensor's bytes of a safetensors file (header: u64 length, JSON).
pub fn safetensors_params(bytes: &[u8]) -> Vec<u8> {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let offsets = header["params"]["data_offsets"].as_array().unwrap();
    let (a, b) = (
        offsets[0].as_u64().unwrap() as usize,
        offsets[1].as_u64().unwrap() as usize,
    );
    bytes[8 + n + a..8 + n + b].to_vec()
}
