//! `isorl train` / `isorl eval` end to end: run folders, resume equivalence, divergence,
//! corrupt checkpoints, config errors. Tiny networks and runs, so each takes seconds.

mod common;

use common::{
    checkpoints, copy_as_crashed_after_first_checkpoint, metrics_without_timing,
    safetensors_params, tiny_config, train_args,
};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn isorl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_isorl"))
        .args(args)
        .output()
        .unwrap()
}

fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "stdout: {}\nstderr: {}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// A small PPO run: 8 iterations of 4 envs × 32 steps, checkpoints every 4 iterations; on a
/// continuous env with observation and reward normalisation on.
fn tiny_ppo_config(dir: &Path, env: &str) -> PathBuf {
    let net = if env.contains("MinAtar") {
        "encoder = \"minatar\"\nconv_channels = 4\nlayers = 1\nwidth = 16"
    } else {
        "encoder = \"flat\"\nlayers = 2\nwidth = 16"
    };
    let norm = env.starts_with("Pendulum");
    let text = format!(
        r#"agent = "ppo"
env = "{env}"
seed = 5
total_steps = 1024
reg_coef = 0.5
[ppo]
num_envs = 4
num_steps = 32
num_minibatches = 4
update_epochs = 2
lr = 1e-3
normalize_obs = {norm}
normalize_reward = {norm}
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
    let path = dir.join(format!("ppo-{}.toml", env.replace('/', "_")));
    std::fs::write(&path, text).unwrap();
    path
}

fn train(config: &Path, out: &Path) {
    ok(&isorl(&train_args(config, out)));
}

#[test]
fn a_run_folder_has_config_metrics_events_checkpoints_and_summary() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tiny_config(tmp.path(), "CartPole-v1", "auto");
    let run = tmp.path().join("run");
    train(&cfg, &run);
    for f in [
        "config.toml",
        "metrics.csv",
        "metrics.jsonl",
        "summary.json",
    ] {
        assert!(run.join(f).is_file(), "{f}");
    }
    assert!(std::fs::read_dir(&run).unwrap().any(|e| e
        .unwrap()
        .file_name()
        .to_string_lossy()
        .starts_with("events.out.tfevents.")));
    let csv = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    for col in [
        "step",
        "episodic_return",
        "eval_return",
        "td_loss",
        "sigreg",
        "sigreg_real",
        "sigreg_imag",
        "srank",
        "feature_rank",
        "eigenvalue_entropy",
        "dormant_encoder_pct",
        "dormant_trunk_pct",
        "sps",
    ] {
        assert!(header.contains(&col), "metrics.csv lacks {col}");
    }
    assert_eq!(csv.lines().count(), 1 + 4, "one row per log point");
    assert_eq!(
        std::fs::read_to_string(run.join("metrics.jsonl"))
            .unwrap()
            .lines()
            .count(),
        4
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    for key in [
        "final_eval_return",
        "auc_return",
        "steps",
        "wall_seconds",
        "sps",
    ] {
        assert!(summary.get(key).is_some(), "summary.json lacks {key}");
    }
    assert_eq!(summary["steps"], 2048);
    assert_eq!(
        summary["engine"], "host",
        "auto picks the fast path for this MLP"
    );
    // The training minibatches' SIGReg parts add up to its value, row by row.
    let rows: Vec<serde_json::Value> = std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    for row in &rows {
        let part = |k: &str| row[k].as_f64().unwrap_or_else(|| panic!("{k} in {row}"));
        let (real, imag, total) = (part("reg_real"), part("reg_imag"), part("reg_loss"));
        assert!(real > 0.0 && imag >= 0.0, "{row}");
        assert!(
            (real + imag - total).abs() <= 1e-9 * total.abs().max(1.0),
            "{row}"
        );
        // The gradient split: two positive norms and a cosine.
        let (task, reg, cos) = (
            part("grad_norm_task"),
            part("grad_norm_reg"),
            part("grad_cosine_task_reg"),
        );
        assert!(
            task > 0.0 && reg > 0.0 && (-1.0..=1.0).contains(&cos),
            "{row}"
        );
    }
    // Checkpoints at iterations 4 and 8; the resolved config reruns.
    assert_eq!(checkpoints(&run).len(), 2);
    let rerun = tmp.path().join("rerun");
    train(&run.join("config.toml"), &rerun);
    assert_eq!(
        metrics_without_timing(&run),
        metrics_without_timing(&rerun),
        "same seed, same metrics"
    );
    // A folder that holds a run is not overwritten.
    let again = isorl(&[
        "train",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "-q",
    ]);
    assert!(
        !again.status.success() && stderr(&again).contains("--resume"),
        "{}",
        stderr(&again)
    );
    // Greedy evaluation of the checkpoint.
    let out = isorl(&["eval", run.to_str().unwrap(), "--episodes", "3", "--json"]);
    ok(&out);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["episodes"], 3);
    assert!(v["mean_return"].as_f64().unwrap() >= 8.0, "{v}");
}

#[test]
fn a_ppo_run_logs_its_columns_and_evaluates_discrete_and_continuous() {
    for env in ["CartPole-v1", "Pendulum-v1"] {
        let tmp = tempfile::tempdir().unwrap();
        let cfg = tiny_ppo_config(tmp.path(), env);
        let run = tmp.path().join("run");
        train(&cfg, &run);
        let csv = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
        let mut lines = csv.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let last: Vec<&str> = lines.last().unwrap().split(',').collect();
        let cell = |col: &str| last[header.iter().position(|h| *h == col).unwrap()];
        for col in [
            "policy_loss",
            "value_loss",
            "entropy",
            "approx_kl",
            "clip_fraction",
            "explained_variance",
            "reg_loss",
            "sigreg",
            "grad_norm_task",
            "grad_norm_reg",
            "grad_cosine_task_reg",
            "feature_rank",
            "dormant_trunk_pct",
            "eval_return",
        ] {
            assert!(
                cell(col).parse::<f64>().is_ok(),
                "{env}: {col} = '{}'",
                cell(col)
            );
        }
        assert_eq!(cell("td_loss"), "", "{env}: PQN's column stays empty");
        let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
        assert!(
            config.contains("[ppo]") && !config.contains("[pqn]"),
            "{config}"
        );
        let out = isorl(&["eval", run.to_str().unwrap(), "--episodes", "2", "--json"]);
        ok(&out);
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert!(v["mean_return"].as_f64().unwrap().is_finite(), "{v}");
    }
}

#[test]
fn resuming_from_the_middle_ends_exactly_like_the_uninterrupted_run() {
    for (env, engine) in [
        ("CartPole-v1", "auto"),
        ("Breakout-MinAtar", "auto"),
        ("CartPole-v1", "burn"),
        // PPO: discrete, MinAtar, and continuous with normalisers in the checkpoint.
        ("CartPole-v1", "ppo"),
        ("Breakout-MinAtar", "ppo"),
        ("Pendulum-v1", "ppo"),
        // gymnax-blines' shape: separate lecun-normal actor and critic, SIGReg on both.
        ("Breakout-MinAtar", "ppo-separate"),
        // Kron (its factors, momenta and update counter in the checkpoint; probes seeded by
        // step) on the multi-skip trunk.
        ("Breakout-MinAtar", "kron-multiskip"),
    ] {
        let tmp = tempfile::tempdir().unwrap();
        let cfg = match engine {
            "ppo" => tiny_ppo_config(tmp.path(), env),
            "ppo-separate" => {
                let cfg = tiny_ppo_config(tmp.path(), env);
                let text = std::fs::read_to_string(&cfg)
                    .unwrap()
                    .replace(
                        "[ppo]\n",
                        "[ppo]\nseparate_critic = true\nbootstrap_truncated = false\n",
                    )
                    .replace(
                        "encoder = \"minatar\"\nconv_channels = 4\nlayers = 1\nwidth = 16",
                        "encoder = \"flat\"\nlayers = 2\nwidth = 16\ninit = \"lecun_normal\"\nbias_init_max = 0.05",
                    );
                assert!(text.contains("separate_critic") && text.contains("lecun_normal"));
                std::fs::write(&cfg, text).unwrap();
                cfg
            }
            "kron-multiskip" => {
                let cfg = tiny_config(tmp.path(), env, "auto");
                let text = std::fs::read_to_string(&cfg)
                    .unwrap()
                    .replace(
                        "engine = \"auto\"\n",
                        "engine = \"auto\"\n[pqn.optimizer]\nkind = \"kron\"\n",
                    )
                    .replace(
                        "[network]\n",
                        "[network]\ntrunk = \"multiskip\"\nblocks = 2\n",
                    );
                assert!(text.contains("kind = \"kron\"") && text.contains("multiskip"));
                std::fs::write(&cfg, text).unwrap();
                cfg
            }
            _ => tiny_config(tmp.path(), env, engine),
        };
        let full = tmp.path().join("full");
        train(&cfg, &full);
        // The crash: a copy of the run that has lost everything after the checkpoint at
        // iteration 4 (its last checkpoint and the rows after it get rewritten).
        let half = tmp.path().join("half");
        copy_as_crashed_after_first_checkpoint(&full, &half);
        ok(&isorl(&["train", "--resume", half.to_str().unwrap(), "-q"]));
        assert_eq!(
            metrics_without_timing(&full),
            metrics_without_timing(&half),
            "{env} {engine}"
        );
        let last_full = std::fs::read(checkpoints(&full).pop().unwrap()).unwrap();
        let last_half = std::fs::read(checkpoints(&half).pop().unwrap()).unwrap();
        let params = |bytes: &[u8]| safetensors_params(bytes);
        assert_eq!(
            params(&last_full),
            params(&last_half),
            "{env} {engine}: final parameters differ"
        );
    }
}

#[test]
fn a_corrupt_or_truncated_checkpoint_is_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tiny_config(tmp.path(), "CartPole-v1", "auto");
    let run = tmp.path().join("run");
    train(&cfg, &run);
    let last = checkpoints(&run).pop().unwrap();
    let bytes = std::fs::read(&last).unwrap();
    std::fs::write(&last, &bytes[..bytes.len() / 2]).unwrap();
    let out = isorl(&["eval", run.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains(last.file_name().unwrap().to_str().unwrap()) && err.contains("truncated"),
        "{err}"
    );
    let mut flipped = bytes.clone();
    let at = bytes.len() - 100;
    flipped[at] ^= 0x10;
    std::fs::write(&last, &flipped).unwrap();
    // A resume passes over the corrupt newest checkpoint, saying so, and continues from the
    // older one to the same end.
    let before = metrics_without_timing(&run);
    let out = isorl(&["train", "--resume", run.to_str().unwrap(), "-q"]);
    ok(&out);
    let err = stderr(&out);
    assert!(
        err.contains("warning: skipped")
            && err.contains("checksum mismatch")
            && err.contains(last.file_name().unwrap().to_str().unwrap()),
        "{err}"
    );
    assert_eq!(metrics_without_timing(&run), before);
    // With every checkpoint corrupt there is nothing to resume from: refused by name.
    for c in checkpoints(&run) {
        let b = std::fs::read(&c).unwrap();
        std::fs::write(&c, &b[..b.len() / 2]).unwrap();
    }
    let out = isorl(&["train", "--resume", run.to_str().unwrap(), "-q"]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("no checkpoint of") && stderr(&out).contains("truncated"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn divergence_stops_with_the_step_and_keeps_the_last_good_checkpoint_and_metrics() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tiny_config(tmp.path(), "CartPole-v1", "auto");
    let run = tmp.path().join("run");
    train(&cfg, &run);
    // Continue the finished run for longer with a learning rate that blows it up.
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
    let config = config
        .replace("total_steps = 2048", "total_steps = 8192")
        .replace("lr = 0.001", "lr = 1e30");
    assert!(config.contains("lr = 1e30"), "{config}");
    std::fs::write(run.join("config.toml"), config).unwrap();
    let rows_before = std::fs::read_to_string(run.join("metrics.csv"))
        .unwrap()
        .lines()
        .count();
    let good = checkpoints(&run).pop().unwrap();
    let good_bytes = std::fs::read(&good).unwrap();
    let out = isorl(&["train", "--resume", run.to_str().unwrap(), "-q"]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("diverged")
            && err.contains("gradient step")
            && err.contains(good.file_name().unwrap().to_str().unwrap()),
        "{err}"
    );
    assert_eq!(
        std::fs::read(&good).unwrap(),
        good_bytes,
        "the last good checkpoint is kept"
    );
    assert!(
        std::fs::read_to_string(run.join("metrics.csv"))
            .unwrap()
            .lines()
            .count()
            >= rows_before
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["status"], "diverged");
}

#[test]
fn config_mistakes_are_one_clear_error() {
    let out = isorl(&[
        "train",
        "--preset",
        "pqn-cartpole",
        "--set",
        "pqn.lrr=1e-3",
        "--dry-run",
    ]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("unknown field `lrr`") && err.contains("`lr`"),
        "{err}"
    );
    let out = isorl(&["train", "--preset", "pqn-cartpol"]);
    assert!(stderr(&out).contains("pqn-cartpole"), "{}", stderr(&out));
    let out = isorl(&[
        "train",
        "--preset",
        "pqn-cartpole",
        "--env",
        "CartPol-v1",
        "--out",
        "/nonexistent/x",
    ]);
    assert!(
        !out.status.success() && stderr(&out).contains("CartPole-v1"),
        "{}",
        stderr(&out)
    );
    let out = isorl(&[
        "train",
        "--preset",
        "pqn-cartpole",
        "--dry-run",
        "--sigreg",
        "0",
    ]);
    ok(&out);
    assert!(String::from_utf8_lossy(&out.stdout).contains("reg_coef = 0.0"));
    let out = isorl(&["train", "--config", "/nonexistent/c.toml"]);
    assert!(
        stderr(&out).contains("/nonexistent/c.toml"),
        "{}",
        stderr(&out)
    );
}

/// Churn measures what an update changed: with a learning rate of 0 nothing changes, so both
/// columns are exactly 0 at every log point; with learning they are not.
#[test]
fn churn_is_zero_without_learning_and_positive_with_it() {
    for agent in ["pqn", "ppo"] {
        for lr in ["0.0", "1e-3"] {
            let tmp = tempfile::tempdir().unwrap();
            let cfg = match agent {
                "pqn" => tiny_config(tmp.path(), "CartPole-v1", "auto"),
                _ => tiny_ppo_config(tmp.path(), "CartPole-v1"),
            };
            let text = std::fs::read_to_string(&cfg).unwrap();
            assert!(text.contains("lr = 1e-3"), "the tiny config sets lr = 1e-3");
            std::fs::write(&cfg, text.replacen("lr = 1e-3", &format!("lr = {lr}"), 1)).unwrap();
            let run = tmp.path().join("run");
            train(&cfg, &run);
            let rows: Vec<serde_json::Value> = std::fs::read_to_string(run.join("metrics.jsonl"))
                .unwrap()
                .lines()
                .map(|l| serde_json::from_str(l).unwrap())
                .collect();
            let mut moved = 0.0;
            for row in &rows {
                for col in ["policy_churn", "repr_churn"] {
                    let v = row[col]
                        .as_f64()
                        .unwrap_or_else(|| panic!("{col} in {row}"));
                    if lr == "0.0" {
                        assert_eq!(v, 0.0, "{agent}: {col} with lr 0 in {row}");
                    }
                    assert!(v >= 0.0, "{agent}: {col} {v}");
                    moved += v;
                }
            }
            if lr != "0.0" {
                assert!(moved > 0.0, "{agent}: learning changed nothing?");
            }
        }
    }
}

/// Rows of a run's metrics.jsonl.
fn jsonl_rows(run: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// The landscape columns: measured at every `log.hessian_every`-th log point only, finite,
/// equal before and after an update that changes nothing (lr 0: same parameters, minibatch
/// and probes), and the measurement leaves training untouched (every other column equal to a
/// run without it).
#[test]
fn hessian_columns_appear_where_asked_and_do_not_perturb_training() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tiny_config(tmp.path(), "Breakout-MinAtar", "auto");
    let text = std::fs::read_to_string(&cfg).unwrap();
    let plain = tmp.path().join("plain");
    train(&cfg, &plain);
    let with = |extra: &str, name: &str| {
        let c = tmp.path().join(format!("{name}.toml"));
        std::fs::write(&c, text.replace("[log]\n", &format!("[log]\n{extra}\n"))).unwrap();
        let run = tmp.path().join(name);
        train(&c, &run);
        run
    };
    let every2 = with("hessian_every = 2\nhessian_probes = 5", "every2");
    let rows = jsonl_rows(&every2);
    assert_eq!(rows.len(), 4);
    for (i, row) in rows.iter().enumerate() {
        let measured = (i + 1) % 2 == 0;
        for col in isorl_agents::landscape::COLUMNS {
            assert_eq!(row[col].is_f64(), measured, "{col} at log point {i}: {row}");
        }
        if measured {
            let lmax = row["hessian_lambda_max"].as_f64().unwrap();
            let lmin = row["hessian_lambda_min"].as_f64().unwrap();
            let cond = row["hessian_condition"].as_f64().unwrap();
            assert!(
                lmax.is_finite() && lmin.is_finite() && lmax.abs() > 0.0,
                "{row}"
            );
            assert!(lmin <= lmax, "{row}");
            assert!(
                (cond - lmax.abs() / lmin.abs().max(1e-3)).abs() <= 1e-9 * cond,
                "{row}"
            );
            assert!(row["hessian_seconds"].as_f64().unwrap() > 0.0);
        }
        for col in [
            "grad_norm_encoder",
            "grad_norm_trunk",
            "grad_norm_head",
            "grad_cosine",
        ] {
            assert!(
                row[col].as_f64().is_some_and(f64::is_finite),
                "{col}: {row}"
            );
        }
    }
    // Training is the same with and without the measurement.
    let strip = |dir: &Path| -> Vec<String> {
        let text = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
        let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
        text.lines()
            .skip(1)
            .map(|l| {
                l.split(',')
                    .zip(&header)
                    .filter(|(_, h)| {
                        !h.starts_with("hessian_")
                            && !isorl_lab::train::metrics::TIMING_COLUMNS.contains(h)
                    })
                    .map(|(c, _)| c)
                    .collect::<Vec<_>>()
                    .join(",")
            })
            .collect()
    };
    assert_eq!(strip(&plain), strip(&every2));
    // No learning: the landscape after the update is the one before it.
    let frozen = {
        let c = tmp.path().join("frozen.toml");
        let t = text.replacen("lr = 1e-3", "lr = 0.0", 1).replace(
            "[log]\n",
            "[log]\nhessian_every = 1\nhessian_probes = 5\nhessian_group = \"trunk\"\n",
        );
        std::fs::write(&c, t).unwrap();
        let run = tmp.path().join("frozen");
        train(&c, &run);
        run
    };
    for row in jsonl_rows(&frozen) {
        for col in ["lambda_max", "lambda_min", "condition", "trace"] {
            let before = row[format!("hessian_{col}")].as_f64().unwrap();
            let after = row[format!("hessian_{col}_after")].as_f64().unwrap();
            assert_eq!(before, after, "{col}: {row}");
        }
    }
    // `isorl landscape` on the run's newest checkpoint: the same quantities, as JSON.
    let out = isorl(&[
        "landscape",
        every2.to_str().unwrap(),
        "--group",
        "head",
        "--probes",
        "5",
        "--json",
    ]);
    ok(&out);
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(j["group"], "head");
    // Head of a 16-wide embedding and 3 actions: 16·3 + 3 parameters.
    assert_eq!(j["params"], 51, "{j}");
    let (lmax, lmin) = (
        j["lambda_max"].as_f64().unwrap(),
        j["lambda_min"].as_f64().unwrap(),
    );
    // The TD loss is quadratic in the head: its Hessian there is positive semi-definite.
    assert!(lmax > 0.0 && lmin > -1e-3 * lmax, "{j}");
    assert!(
        j["trace"].as_f64().unwrap() > 0.0 && j["hvps"].as_u64().unwrap() > 20,
        "{j}"
    );
    let out = isorl(&["landscape", every2.to_str().unwrap(), "--group", "heads"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("--group"), "{}", stderr(&out));
    // A bad group in a config is refused before training, by key.
    let bad = tmp.path().join("bad.toml");
    std::fs::write(
        &bad,
        text.replace("[log]\n", "[log]\nhessian_group = \"trunks\"\n"),
    )
    .unwrap();
    let out = isorl(&train_args(&bad, &tmp.path().join("bad")));
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("log.hessian_group"),
        "{}",
        stderr(&out)
    );
}

/// Results do not depend on the thread count: the same run on 1, 2 and 3 worker threads
/// (PQN's 256-row minibatches cut into 64-row chunks; PPO's 512-row minibatches of a
/// 477k-parameter network into 256-row chunks, and its 64-row acting forwards into 32-row
/// ones) writes identical metrics (timing aside) and identical parameters, and records the
/// count in summary.json.
#[test]
fn runs_are_identical_on_any_number_of_threads() {
    let tmp = tempfile::tempdir().unwrap();
    let pqn = tiny_config(tmp.path(), "Breakout-MinAtar", "auto");
    // Networks and minibatches large enough to be cut (docs/algorithms.md §4: chunks).
    let text = std::fs::read_to_string(&pqn).unwrap();
    assert!(text.contains("num_minibatches = 4") && text.contains("width = 16"));
    let text = text
        .replace("num_minibatches = 4", "num_minibatches = 1")
        .replace("width = 16", "width = 192");
    std::fs::write(&pqn, text).unwrap();
    let ppo = tiny_ppo_config(tmp.path(), "Breakout-MinAtar");
    let text = std::fs::read_to_string(&ppo).unwrap();
    let text = text
        .replace("num_minibatches = 4", "num_minibatches = 1")
        .replace(
            "num_envs = 4\nnum_steps = 32",
            "num_envs = 64\nnum_steps = 8",
        )
        .replace("conv_channels = 4", "conv_channels = 16")
        .replace("layers = 1\nwidth = 16", "layers = 2\nwidth = 256");
    assert!(text.contains("width = 256") && text.contains("num_envs = 64"));
    assert!(text.contains("conv_channels = 16"));
    std::fs::write(&ppo, text).unwrap();
    for (name, cfg) in [("pqn", &pqn), ("ppo", &ppo)] {
        let mut seen: Option<(Vec<String>, Vec<u8>)> = None;
        for threads in ["1", "2", "3"] {
            let run = tmp.path().join(format!("{name}-{threads}"));
            let mut args = vec!["--threads", threads];
            args.extend(train_args(cfg, &run));
            ok(&isorl(&args));
            let summary: serde_json::Value =
                serde_json::from_slice(&std::fs::read(run.join("summary.json")).unwrap()).unwrap();
            assert_eq!(
                summary["threads"],
                threads.parse::<u64>().unwrap(),
                "{summary}"
            );
            let metrics = metrics_without_timing(&run);
            let last = checkpoints(&run).pop().unwrap();
            let params = safetensors_params(&std::fs::read(last).unwrap());
            match &seen {
                None => seen = Some((metrics, params)),
                Some((m, p)) => {
                    assert_eq!(&metrics, m, "{name}: metrics with {threads} threads");
                    assert!(&params == p, "{name}: parameters with {threads} threads");
                }
            }
        }
    }
    let out = isorl(&["--threads", "0", "envs", "list"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("--threads 0"), "{}", stderr(&out));
}

/// The paper's own agents as shipped (`pqn-minatar-paper`, `ppo-minatar-paper`: the MinAtar
/// conv and an 8 × 512 trunk) write the same metrics and parameters on 1 and 2 threads, a run
/// resumed from its first checkpoint ends as the uninterrupted one, and their schedules are
/// laid over `--steps`: PQN's ε decays over the first 10 % of the run, PPO's lr anneals to 0
/// over its iterations.
#[test]
fn the_paper_presets_are_thread_independent_resume_exactly_and_scale_their_schedules() {
    let tmp = tempfile::tempdir().unwrap();
    // PQN: 4 iterations of 128 × 32; PPO: 4 of 8 × 128. Checkpoints every 2 iterations.
    for (preset, steps, batch) in [
        ("pqn-minatar-paper", 16_384u64, 4096u64),
        ("ppo-minatar-paper", 4_096, 1024),
    ] {
        let steps_arg = steps.to_string();
        let run = |name: &str, threads: &str| {
            let out = tmp.path().join(format!("{preset}-{name}"));
            ok(&isorl(&[
                "--threads",
                threads,
                "train",
                "--preset",
                preset,
                "--steps",
                &steps_arg,
                "--set",
                "log.points=4",
                "--set",
                "log.eval_episodes=0",
                "--set",
                "log.final_eval_episodes=1",
                "--set",
                "log.eval_max_steps=200",
                "--set",
                "checkpoint.every_iterations=2",
                "--out",
                out.to_str().unwrap(),
                "-q",
            ]));
            out
        };
        let one = run("t1", "1");
        let two = run("t2", "2");
        assert_eq!(
            metrics_without_timing(&one),
            metrics_without_timing(&two),
            "{preset}: metrics on 1 and 2 threads"
        );
        let last = |dir: &Path| {
            safetensors_params(&std::fs::read(checkpoints(dir).pop().unwrap()).unwrap())
        };
        assert!(
            last(&one) == last(&two),
            "{preset}: parameters on 1 and 2 threads"
        );

        let half = tmp.path().join(format!("{preset}-half"));
        copy_as_crashed_after_first_checkpoint(&one, &half);
        ok(&isorl(&["train", "--resume", half.to_str().unwrap(), "-q"]));
        assert_eq!(
            metrics_without_timing(&one),
            metrics_without_timing(&half),
            "{preset}: resumed run"
        );
        assert!(last(&one) == last(&half), "{preset}: resumed parameters");

        let rows = jsonl_rows(&one);
        assert_eq!(rows.len(), 4, "{preset}");
        for row in &rows {
            let step = row["step"].as_f64().unwrap() as u64;
            let iteration = row["iteration"].as_f64().unwrap() as u64;
            assert_eq!(step, iteration * batch, "{row}");
            if preset.starts_with("pqn") {
                // The rollout's ε is taken at its first step; 10 % of the run's steps.
                let frac = ((step - batch) as f64 / (0.1 * steps as f64)).min(1.0);
                let want = 1.0 + frac * (0.005 - 1.0);
                let got = row["epsilon"].as_f64().unwrap();
                assert!(
                    (got - want).abs() < 1e-9,
                    "{preset} step {step}: ε {got} ≠ {want}"
                );
                assert_eq!(row["lr"].as_f64().unwrap(), 2.5e-4, "{row}");
            } else {
                let total = (steps / batch) as f64;
                let want = 2.5e-4 * (1.0 - (iteration - 1) as f64 / total);
                let got = row["lr"].as_f64().unwrap();
                assert!(
                    (got - want).abs() < 1e-12,
                    "{preset} iteration {iteration}: lr {got} ≠ {want}"
                );
            }
        }
    }
}
