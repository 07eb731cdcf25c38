//! Hostile use of the command line, one test per way it once lost data or panicked: run
//! folders owned by one process, folders that are not isorl's, runs killed before their
//! first checkpoint, metrics files shorter than a checkpoint recorded, stale temporaries,
//! checkpoints that name files outside the folder, sizes that overflow or exhaust memory,
//! and inputs that once gave silently wrong results.

mod common;

use common::{checkpoints, metrics_without_timing, train_args};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn isorl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_isorl"))
        .args(args)
        .output()
        .unwrap()
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "stdout: {}\nstderr: {}",
        String::from_utf8_lossy(&out.stdout),
        stderr(out)
    );
}

/// The command failed with exit status 1 and one `error:` line containing `needle`: no
/// panic, no abort, no raw control bytes.
fn refused(out: &Output, needle: &str) -> String {
    let err = stderr(out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.starts_with("error: "), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(
        !err.chars().any(|c| c.is_control() && c != '\n'),
        "raw control bytes in {err:?}"
    );
    assert!(err.contains(needle), "expected {needle:?} in: {err}");
    err
}

/// The shared tiny CartPole PQN run (8 iterations, checkpoints at 4 and 8) at `steps`
/// steps; longer runs write ten checkpoints per run.
fn tiny_config(dir: &Path, steps: u64) -> PathBuf {
    let base = common::tiny_config(dir, "CartPole-v1", "auto");
    let text = std::fs::read_to_string(&base).unwrap();
    assert!(text.contains("total_steps = 2048") && text.contains("every_iterations = 4"));
    let every = if steps <= 2048 { 4 } else { 0 };
    let path = dir.join(format!("tiny-{steps}.toml"));
    std::fs::write(
        &path,
        text.replace("total_steps = 2048", &format!("total_steps = {steps}"))
            .replace(
                "every_iterations = 4",
                &format!("every_iterations = {every}"),
            ),
    )
    .unwrap();
    path
}

fn train(config: &Path, out: &Path) -> Output {
    isorl(&train_args(config, out))
}

fn resume(dir: &Path) -> Output {
    isorl(&["train", "--resume", dir.to_str().unwrap(), "-q"])
}

/// Starts a long training run in the background and waits until it owns its folder.
fn start_long_run(config: &Path, out: &Path) -> std::process::Child {
    let child = Command::new(env!("CARGO_BIN_EXE_isorl"))
        .args(train_args(config, out))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let started = Instant::now();
    while !out.join("config.toml").exists() {
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "the run never started"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    child
}

/// A folder holding a finished tiny run, and a copy of it to damage.
fn finished_run(tmp: &Path) -> PathBuf {
    let cfg = tiny_config(tmp, 2048);
    let full = tmp.join("full");
    ok(&train(&cfg, &full));
    full
}

fn copy_run(from: &Path, to: &Path) {
    std::fs::create_dir_all(to.join("checkpoints")).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        if p.is_file() {
            std::fs::copy(&p, to.join(p.file_name().unwrap())).unwrap();
        }
    }
    for c in checkpoints(from) {
        std::fs::copy(&c, to.join("checkpoints").join(c.file_name().unwrap())).unwrap();
    }
}

/// Rewrites a checkpoint's runner state (checksum recomputed, as anyone can).
fn edit_runner_state(path: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    use isorl_lab::train::checkpoint;
    let mut ckpt = checkpoint::load(path).unwrap();
    edit(&mut ckpt.state.runner);
    checkpoint::save(path, &ckpt).unwrap();
}

#[test]
fn a_second_writer_and_a_resume_of_a_live_run_are_refused_with_the_holders_pid() {
    let tmp = tempfile::tempdir().unwrap();
    let long = tiny_config(tmp.path(), 50_000_000);
    let out = tmp.path().join("run");
    let mut first = start_long_run(&long, &out);
    let pid = first.id().to_string();
    let second = train(&tiny_config(tmp.path(), 2048), &out);
    let err = refused(&second, "in use by isorl process");
    assert!(err.contains(&pid), "{err}");
    let err = refused(&resume(&out), "in use by isorl process");
    assert!(err.contains(&pid), "{err}");
    // Killed (before its first checkpoint): the OS frees the lock, and the folder can be
    // continued: the run starts again from its config.
    first.kill().unwrap();
    first.wait().unwrap();
    assert!(checkpoints(&out).is_empty());
    let header = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    assert!(header.lines().count() <= 1);
    std::fs::write(out.join("config.toml"), {
        let text = std::fs::read_to_string(out.join("config.toml")).unwrap();
        text.replace("total_steps = 50000000", "total_steps = 2048")
    })
    .unwrap();
    let resumed = resume(&out);
    ok(&resumed);
    assert!(
        stderr(&resumed).contains("starting it anew"),
        "{}",
        stderr(&resumed)
    );
    assert_eq!(
        checkpoints(&out).len(),
        5,
        "eight checkpoints made, the newest five kept"
    );
    let events: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .starts_with("events.out.tfevents.")
        })
        .collect();
    assert_eq!(events.len(), 1, "one event file after the restart");
}

#[test]
fn a_run_killed_before_its_first_checkpoint_restarts_with_a_fresh_train_too() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    let mut first = start_long_run(&tiny_config(tmp.path(), 50_000_000), &out);
    first.kill().unwrap();
    first.wait().unwrap();
    let again = isorl(&[
        "train",
        "--config",
        tiny_config(tmp.path(), 2048).to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    ok(&again);
    assert!(
        stderr(&again).contains("starting it anew"),
        "{}",
        stderr(&again)
    );
    let full = finished_run(tmp.path());
    assert_eq!(metrics_without_timing(&full), metrics_without_timing(&out));
}

#[test]
fn an_out_folder_with_the_users_own_files_is_refused_and_left_untouched() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("mine");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("metrics.csv"), "my,data\n1,2\n").unwrap();
    std::fs::write(out.join("summary.json"), "{\"mine\": true}").unwrap();
    refused(
        &train(&tiny_config(tmp.path(), 2048), &out),
        "not an isorl run folder",
    );
    assert_eq!(
        std::fs::read_to_string(out.join("metrics.csv")).unwrap(),
        "my,data\n1,2\n"
    );
    assert_eq!(
        std::fs::read_to_string(out.join("summary.json")).unwrap(),
        "{\"mine\": true}"
    );
    let names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names.len(), 2, "{names:?}");
    refused(&resume(&out), "not an isorl run folder");
    // An empty folder is fine.
    let empty = tmp.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    ok(&train(&tiny_config(tmp.path(), 2048), &empty));
}

#[test]
fn a_metrics_file_shorter_than_recorded_falls_back_to_an_older_checkpoint_never_pads() {
    let tmp = tempfile::tempdir().unwrap();
    let full = finished_run(tmp.path());
    let run = tmp.path().join("damaged");
    copy_run(&full, &run);
    // Lose the last row: the newest checkpoint (iteration 8) recorded all four.
    let csv = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    let keep: Vec<&str> = csv.lines().take(4).collect();
    std::fs::write(run.join("metrics.csv"), keep.join("\n") + "\n").unwrap();
    let out = resume(&run);
    ok(&out);
    let err = stderr(&out);
    assert!(
        err.contains("warning: skipped") && err.contains("ckpt-0000000008"),
        "{err}"
    );
    let text = std::fs::read(run.join("metrics.csv")).unwrap();
    assert!(!text.contains(&0u8), "NUL bytes in metrics.csv");
    assert_eq!(metrics_without_timing(&full), metrics_without_timing(&run));

    // Shorter than every checkpoint recorded: refused by name, nothing extended.
    std::fs::write(run.join("metrics.csv"), "step\n").unwrap();
    let err = refused(&resume(&run), "no checkpoint of");
    assert!(err.contains("metrics.csv has 5 bytes"), "{err}");
    assert_eq!(std::fs::read(run.join("metrics.csv")).unwrap(), b"step\n");
}

#[test]
fn stale_temporaries_are_removed_by_the_next_owner() {
    let tmp = tempfile::tempdir().unwrap();
    let full = finished_run(tmp.path());
    let run = tmp.path().join("run");
    copy_run(&full, &run);
    let stale = [
        run.join("checkpoints/.ckpt-0000000008.safetensors.tmp-4242"),
        run.join(".summary.json.tmp-4242"),
    ];
    for s in &stale {
        std::fs::write(s, vec![0u8; 1000]).unwrap();
    }
    ok(&resume(&run));
    for s in &stale {
        assert!(!s.exists(), "{} left behind", s.display());
    }
}

#[test]
fn a_checkpoint_naming_a_file_outside_its_folder_or_a_huge_length_touches_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let full = finished_run(tmp.path());
    let victim = tmp.path().join("victim.txt");
    std::fs::write(&victim, "precious").unwrap();
    for (what, edit) in [
        (
            "outside",
            Box::new(|r: &mut serde_json::Value| {
                r["files"]["events_file"] = "../victim.txt".into();
            }) as Box<dyn Fn(&mut serde_json::Value)>,
        ),
        (
            "huge",
            Box::new(|r: &mut serde_json::Value| {
                r["files"]["csv"] = 1_000_000_000_000u64.into();
            }),
        ),
    ] {
        let run = tmp.path().join(what);
        copy_run(&full, &run);
        for c in checkpoints(&run) {
            edit_runner_state(&c, &edit);
        }
        let csv_before = std::fs::read(run.join("metrics.csv")).unwrap();
        let err = refused(&resume(&run), "no checkpoint of");
        match what {
            "outside" => assert!(err.contains("not a file of the run folder"), "{err}"),
            _ => assert!(
                err.contains("the checkpoint recorded 1000000000000"),
                "{err}"
            ),
        }
        assert_eq!(std::fs::read_to_string(&victim).unwrap(), "precious");
        assert_eq!(std::fs::read(run.join("metrics.csv")).unwrap(), csv_before);
    }
}

#[test]
fn eval_refuses_a_checkpoint_of_another_env_and_zero_episodes() {
    let tmp = tempfile::tempdir().unwrap();
    let full = finished_run(tmp.path());
    refused(
        &isorl(&["eval", full.to_str().unwrap(), "--episodes", "0"]),
        "--episodes 0",
    );
    let config = std::fs::read_to_string(full.join("config.toml")).unwrap();
    std::fs::write(
        full.join("config.toml"),
        config.replace("CartPole-v1", "Acrobot-v1"),
    )
    .unwrap();
    refused(
        &isorl(&["eval", full.to_str().unwrap()]),
        "was trained on CartPole-v1",
    );
}

/// `--dry-run` with one `--set`: the config check's verdict alone.
fn dry_run(set: &str) -> Output {
    isorl(&[
        "train",
        "--preset",
        "pqn-cartpole",
        "--dry-run",
        "--set",
        set,
    ])
}

#[test]
fn sizes_and_numbers_out_of_range_are_one_error_naming_the_key() {
    for (set, key) in [
        ("network.width=0", "network.width"),
        ("network.layers=0", "network.layers"),
        ("network.conv_channels=0", "network.conv_channels"),
        (
            "network.width=1000000",
            "network.width: 1000000 is above the limit",
        ),
        ("regularizer.slices=1000000000", "regularizer.slices"),
        ("log.eval_episodes=1000000000", "log.eval_episodes"),
        ("pqn.num_envs=100000000", "pqn.num_envs"),
        ("pqn.optimizer.beta1=nan", "pqn.optimizer.beta1"),
        ("pqn.optimizer.eps=0", "pqn.optimizer.eps"),
        ("regularizer.t_max=inf", "t_max"),
    ] {
        refused(&dry_run(set), key);
    }
    let err = refused(
        &isorl(&[
            "train",
            "--preset",
            "pqn-cartpole",
            "--dry-run",
            "--set",
            "network.width=65536",
            "--set",
            "network.layers=1000",
        ]),
        "needs 62.5 TiB",
    );
    assert!(err.contains("limit is 16.0 GiB"), "{err}");
    refused(
        &isorl(&[
            "train",
            "--preset",
            "ppo-pendulum",
            "--dry-run",
            "--set",
            "ppo.log_std_init=nan",
        ]),
        "ppo.log_std_init",
    );
    let out = isorl(&["train", "--config", "/dev/zero", "--dry-run"]);
    refused(&out, "/dev/zero");
}

#[test]
fn envs_bench_refuses_impossible_sizes_and_zero_steps() {
    for (n, steps, needle) in [
        ("9223372036854775808", "10", "--num-envs"),
        ("10000000", "10", "--num-envs"),
        ("8", "0", "--steps must be at least 1"),
    ] {
        let out = isorl(&[
            "envs",
            "bench",
            "Breakout-MinAtar",
            "--num-envs",
            n,
            "--steps",
            steps,
        ]);
        // clap rejects a number beyond usize itself (exit 2); everything else is ours.
        if out.status.code() == Some(2) {
            assert!(stderr(&out).contains("--num-envs"), "{}", stderr(&out));
            assert!(!stderr(&out).contains("panicked"));
        } else {
            refused(&out, needle);
        }
    }
}

fn npy(shape: &str, payload: &[u8]) -> Vec<u8> {
    common::npy("<f4", shape, payload)
}

#[test]
fn diagnose_refuses_overflowing_shapes_huge_widths_and_values_it_cannot_represent() {
    let tmp = tempfile::tempdir().unwrap();
    let write = |name: &str, bytes: &[u8]| {
        let p = tmp.path().join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    };
    for shape in [
        "(4611686018427387904, 4)",
        "(4, 4611686018427387904)",
        "(2, 9223372036854775808)",
    ] {
        let p = write("big.npy", &npy(shape, &[0u8; 64]));
        let out = isorl(&["diagnose", p.to_str().unwrap()]);
        refused(&out, "big.npy");
    }
    let wide: String = (0..3)
        .map(|_| vec!["0.5"; 100_000].join(",") + "\n")
        .collect();
    let p = write("wide.csv", wide.as_bytes());
    refused(&isorl(&["diagnose", p.to_str().unwrap()]), "100000 columns");
    for value in ["5e307", "1e300"] {
        let text = format!("1,2\n3,{value}\n0.5,0.25\n");
        let p = write("huge.csv", text.as_bytes());
        refused(&isorl(&["diagnose", p.to_str().unwrap()]), "huge.csv");
    }
    let p = write("ctrl.csv", b"1,2\n3,\x1b[2Jx\n");
    refused(
        &isorl(&["diagnose", p.to_str().unwrap()]),
        "is not a number",
    );
}

#[test]
fn a_byte_order_mark_does_not_turn_the_first_row_into_a_header() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("bom.csv");
    std::fs::write(&p, "\u{feff}1.5\n-0.5\n2.0\n0.25\n").unwrap();
    let out = isorl(&["diagnose", p.to_str().unwrap(), "--json"]);
    ok(&out);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["samples"], 4);
}

#[test]
fn shuffle_labels_refuses_a_negative_or_nan_coefficient() {
    for bad in ["nan", "-1"] {
        for compare in [false, true] {
            let flag = format!("--sigreg={bad}");
            let mut args = vec!["shuffle-labels", flag.as_str(), "--seeds", "1"];
            if compare {
                args.push("--compare");
            }
            refused(&isorl(&args), "--sigreg");
        }
    }
}

/// A Fashion-MNIST-shaped folder of `n` random 28 × 28 images (the loader's format).
fn write_fashion(dir: &Path, n: u32) {
    for prefix in ["train", "t10k"] {
        let mut images = vec![0, 0, 8, 3];
        for d in [n, 28, 28] {
            images.extend(d.to_be_bytes());
        }
        images.extend((0..n * 784).map(|i| (i * 37 % 256) as u8));
        let mut labels = vec![0, 0, 8, 1];
        labels.extend(n.to_be_bytes());
        labels.extend((0..n).map(|i| (i % 10) as u8));
        std::fs::write(dir.join(format!("{prefix}-images-idx3-ubyte")), images).unwrap();
        std::fs::write(dir.join(format!("{prefix}-labels-idx1-ubyte")), labels).unwrap();
    }
}

#[test]
fn the_shuffle_labels_config_records_the_coefficient_that_ran() {
    let tmp = tempfile::tempdir().unwrap();
    write_fashion(tmp.path(), 32);
    for (sigreg, expected) in [
        (Some("0.5"), "sigreg_coef = 0.5"),
        (None, "sigreg_coef = 0.0"),
    ] {
        let out = tmp
            .path()
            .join(format!("study-{}", sigreg.unwrap_or("none")));
        let mut args = vec![
            "shuffle-labels",
            "--data",
            tmp.path().to_str().unwrap(),
            "--images",
            "32",
            "--phases",
            "1",
            "--epochs-per-phase",
            "1",
            "--batch-size",
            "16",
            "--seeds",
            "1",
            "--no-plots",
            "-q",
            "--out",
            out.to_str().unwrap(),
        ];
        if let Some(l) = sigreg {
            args.extend(["--sigreg", l]);
        }
        ok(&isorl(&args));
        let config = std::fs::read_to_string(out.join("config.toml")).unwrap();
        assert!(config.contains(expected), "{expected} not in:\n{config}");
    }
}
