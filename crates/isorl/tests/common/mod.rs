//! Helpers shared by the run-folder tests (`train.rs`, `atari.rs`, `mujoco.rs`, `video.rs`).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

/// A Python that imports `module` (`$ISORL_PYTHON`, then `.venv`, then `python3`); panics,
/// naming `what` (the test) and the install command, when none does.
pub fn python_with(module: &str, what: &str) -> String {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");
    [
        std::env::var("ISORL_PYTHON").ok(),
        Some(format!("{root}/.venv/bin/python")),
        Some("python3".into()),
    ]
    .into_iter()
    .flatten()
    .find(|py| {
        Command::new(py)
            .args(["-c", &format!("import {module}")])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    })
    .unwrap_or_else(|| {
        panic!(
            "{what} not run: no Python with `{module}`. Run `scripts/test` once (it installs \
             the pinned packages into .venv) or set ISORL_PYTHON"
        )
    })
}

/// (frames, width, height, per-frame durations in ms, every frame's size) as Pillow, an
/// independent decoder, reads `gif`.
pub fn pillow_read(py: &str, gif: &Path) -> serde_json::Value {
    let script = r#"
import json, sys
from PIL import Image
im = Image.open(sys.argv[1])
durations, sizes = [], set()
for k in range(im.n_frames):
    im.seek(k)
    im.convert("RGB").load()
    durations.append(im.info.get("duration"))
    sizes.add(im.size)
print(json.dumps({"frames": im.n_frames, "size": list(im.size), "durations": sorted(set(durations)),
                  "sizes": sorted(list(s) for s in sizes), "format": im.format}))
"#;
    let out = Command::new(py)
        .args(["-c", script, gif.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "Pillow cannot read {}: {}",
        gif.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// `isorl eval RUN --episodes 1 --seed 4 --max-steps MAX --json --video GIF`, checked against
/// Pillow's reading of the GIF: one frame per step at `size` (the frame with its 18-pixel bar),
/// each shown `ms` milliseconds. Returns the evaluation's JSON.
pub fn assert_eval_video(
    py: &str,
    run: &Path,
    gif: &Path,
    max_steps: usize,
    size: (u64, u64),
    ms: u64,
    vars: &[(&str, &str)],
) -> serde_json::Value {
    let max = max_steps.to_string();
    let out = isorl_ok(
        &[
            "eval",
            run.to_str().unwrap(),
            "--episodes",
            "1",
            "--seed",
            "4",
            "--max-steps",
            &max,
            "--json",
            "--video",
            gif.to_str().unwrap(),
        ],
        vars,
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let frames = json["video"]["frames"].as_u64().unwrap();
    assert!((1..=max_steps as u64).contains(&frames), "{json}");
    let read = pillow_read(py, gif);
    assert_eq!(read["format"], "GIF");
    assert_eq!(read["frames"].as_u64(), Some(frames), "{read}");
    assert_eq!(
        read["sizes"],
        serde_json::json!([[size.0, size.1]]),
        "{read}"
    );
    assert_eq!(read["durations"], serde_json::json!([ms]), "{read}");
    json
}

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
