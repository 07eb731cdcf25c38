//! `isorl study`: a study end to end through the binary — cells, a failed cell that does not
//! stop the others, a killed cell resumed to the same run folder as an uninterrupted study,
//! the report's JSON, status, and the Slurm array script.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use common::metrics_without_timing;

fn isorl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_isorl"))
        .args(args)
        .output()
        .unwrap()
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// A study of a tiny PQN CartPole config of `iterations` iterations: λ 0 and 1, seeds 1 and
/// 2, `extra` appended.
fn study_file(dir: &Path, iterations: u64, extra: &str) -> PathBuf {
    // The shared tiny run (8 envs × 32 steps an iteration, a checkpoint every 4), longer.
    let tiny = common::tiny_config(dir, "CartPole-v1", "auto");
    let text = std::fs::read_to_string(&tiny).unwrap();
    let text = text.replace(
        "total_steps = 2048",
        &format!("total_steps = {}", iterations * 256),
    );
    std::fs::write(dir.join("tiny.toml"), text).unwrap();
    let path = dir.join("study.toml");
    std::fs::write(
        &path,
        format!(
            r#"description = "test"
source = "test"
config = "tiny.toml"
envs = ["CartPole-v1"]
seeds = [1, 2]
baseline = "reg_coef=0"
[axes]
reg_coef = [0.0, 1.0]
{extra}"#
        ),
    )
    .unwrap();
    path
}

fn cell_dirs(study: &Path) -> Vec<PathBuf> {
    let mut dirs = Vec::new();
    for m in ["reg_coef=0", "reg_coef=1"] {
        for s in [1, 2] {
            dirs.push(study.join(format!("runs/{m}/CartPole-v1/s{s}")));
        }
    }
    dirs
}

#[test]
fn a_killed_cell_resumes_to_the_same_run_folder_as_an_uninterrupted_study() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = study_file(tmp.path(), 64, "");
    let whole = tmp.path().join("whole");
    let o = isorl(&[
        "study",
        "run",
        spec.to_str().unwrap(),
        "--out",
        whole.to_str().unwrap(),
        "--jobs",
        "2",
        "-q",
    ]);
    assert!(o.status.success(), "{}", text(&o));

    // The same study, its first cell killed after its first checkpoint.
    let broken = tmp.path().join("broken");
    let o = isorl(&[
        "study",
        "run",
        spec.to_str().unwrap(),
        "--out",
        broken.to_str().unwrap(),
        "--seeds",
        "9",
        "-q",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    // (`--seeds 9` only made the folder; the real study follows.)
    let mut child = Command::new(env!("CARGO_BIN_EXE_isorl"))
        .args([
            "study",
            "run",
            spec.to_str().unwrap(),
            "--out",
            broken.to_str().unwrap(),
            "--jobs",
            "1",
            "-q",
        ])
        .spawn()
        .unwrap();
    let first = &cell_dirs(&broken)[0];
    let started = Instant::now();
    while std::fs::read_dir(first.join("checkpoints"))
        .map(|d| d.count())
        .unwrap_or(0)
        == 0
    {
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "no checkpoint appeared"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let status = isorl(&["study", "status", broken.to_str().unwrap(), "--json"]);
    let json: serde_json::Value = serde_json::from_slice(&status.stdout).unwrap();
    assert_eq!(json["cells"][0]["state"], "running", "{json}");
    // Kill the study (so it starts no other cell), then its cell's process.
    let holder = std::fs::read_to_string(first.join(".lock")).unwrap();
    child.kill().unwrap();
    child.wait().unwrap();
    Command::new("kill")
        .args(["-9", holder.trim()])
        .status()
        .unwrap();
    let started = Instant::now();
    loop {
        let status = isorl(&["study", "status", broken.to_str().unwrap()]);
        if text(&status).contains("0 running") {
            assert!(
                text(&status).contains("1 started, 3 pending"),
                "{}",
                text(&status)
            );
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "{}",
            text(&status)
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(
        !first.join("summary.json").exists(),
        "the cell finished before the kill"
    );

    let o = isorl(&["study", "run", broken.to_str().unwrap(), "-q"]);
    assert!(o.status.success(), "{}", text(&o));
    for (a, b) in cell_dirs(&whole).iter().zip(cell_dirs(&broken)) {
        assert_eq!(
            metrics_without_timing(a),
            metrics_without_timing(&b),
            "{}",
            b.display()
        );
    }
    // Seed 9's cells ran first; the report counts only the study's cells.
    let r = isorl(&[
        "study",
        "report",
        broken.to_str().unwrap(),
        "--json",
        "--no-plots",
    ]);
    let json: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    assert_eq!(json["runs"], 4, "{json}");
}

#[test]
fn a_failed_cell_is_recorded_the_others_finish_and_the_report_has_the_papers_keys() {
    let tmp = tempfile::tempdir().unwrap();
    // A third method whose learning rate makes training diverge.
    let spec = study_file(
        tmp.path(),
        8,
        "[[method]]\nname = \"pqn\"\n[[method]]\nname = \"wild\"\nset = [\"pqn.lr=1e30\"]\n",
    );
    // The axes multiply the explicit methods: pqn-reg_coef=0 is the baseline now.
    let text_of = std::fs::read_to_string(&spec).unwrap();
    std::fs::write(
        &spec,
        text_of.replace("baseline = \"reg_coef=0\"", "baseline = \"pqn-reg_coef=0\""),
    )
    .unwrap();
    let out = tmp.path().join("s");
    let o = isorl(&[
        "study",
        "run",
        spec.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "-q",
    ]);
    assert!(!o.status.success());
    let msg = text(&o);
    assert!(msg.contains("4 run(s) failed or diverged"), "{msg}");
    let status = isorl(&["study", "status", out.to_str().unwrap()]);
    assert!(
        text(&status).contains("4 finished, 4 diverged"),
        "{}",
        text(&status)
    );

    let r = isorl(&["study", "report", out.to_str().unwrap(), "--json"]);
    assert!(r.status.success(), "{}", text(&r));
    let json: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    assert_eq!(json["baseline"], "pqn-reg_coef=0");
    assert_eq!(
        (json["runs"].as_u64(), json["missing"].as_u64()),
        (Some(4), Some(4))
    );
    let m = &json["methods"]["pqn-reg_coef=1"];
    for key in [
        "games_improved_pct",
        "mean_improvement_pct",
        "median_improvement_pct",
    ] {
        assert!(m[key].is_number(), "{key}: {m}");
    }
    for key in [
        "iqm",
        "mean",
        "median",
        "optimality_gap",
        "probability_of_improvement",
    ] {
        let e = &m[key];
        let (v, lo, hi) = (
            e["value"].as_f64().unwrap(),
            e["ci_low"].as_f64().unwrap(),
            e["ci_high"].as_f64().unwrap(),
        );
        assert!(lo <= v + 1e-12 && v <= hi + 1e-12, "{key}: {e}");
    }
    let g = &json["games"]["CartPole-v1"]["pqn-reg_coef=1"];
    assert_eq!(g["auc_return"]["seeds"], 2);
    // The improvement is the seed means' relative difference.
    let base = json["games"]["CartPole-v1"]["pqn-reg_coef=0"]["auc_return"]["mean"]
        .as_f64()
        .unwrap();
    let mean = g["auc_return"]["mean"].as_f64().unwrap();
    let want = 100.0 * (mean - base) / base.abs();
    assert!((g["improvement_pct"].as_f64().unwrap() - want).abs() < 1e-9);
    for f in [
        "report.md",
        "report.tex",
        "report.json",
        "curves.png",
        "diagnostics.png",
    ] {
        assert!(out.join("report").join(f).is_file(), "{f}");
    }
}

#[test]
fn slurm_writes_one_array_task_per_unfinished_cell_with_the_options_given() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("s");
    let o = isorl(&[
        "study",
        "run",
        "smoke",
        "--out",
        out.to_str().unwrap(),
        "--slurm",
        "--no-submit",
        "--slurm-arg=--partition=gpu",
        "--slurm-arg=--time=01:00:00",
        "--array-throttle",
        "2",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let script = std::fs::read_to_string(out.join("slurm/array.sbatch")).unwrap();
    assert!(script.contains("#SBATCH --array=0-3%2"), "{script}");
    assert!(
        script.contains("#SBATCH --partition=gpu\n#SBATCH --time=01:00:00"),
        "{script}"
    );
    assert!(
        script.contains("study cell") && script.contains("$SLURM_ARRAY_TASK_ID"),
        "{script}"
    );
    // The array task is `isorl study cell DIR INDEX`: run one by hand as a node would.
    let o = isorl(&["study", "cell", out.to_str().unwrap(), "2", "-q"]);
    assert!(o.status.success(), "{}", text(&o));
    let o = isorl(&[
        "study",
        "run",
        "smoke",
        "--out",
        out.to_str().unwrap(),
        "--slurm",
        "--no-submit",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let script = std::fs::read_to_string(out.join("slurm/array.sbatch")).unwrap();
    assert!(script.contains("#SBATCH --array=0-1,3\n"), "{script}");
}

#[test]
fn bad_study_input_is_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let o = isorl(&["study", "run", "no-such-study"]);
    assert!(!o.status.success());
    assert!(text(&o).contains("minatar-sigreg"), "{}", text(&o));
    let o = isorl(&["study", "status", tmp.path().to_str().unwrap()]);
    assert!(text(&o).contains("not a study folder"), "{}", text(&o));
    let o = isorl(&[
        "study",
        "run",
        "smoke",
        "--seeds",
        "3-1",
        "--out",
        tmp.path().join("x").to_str().unwrap(),
    ]);
    assert!(text(&o).contains("--seeds"), "{}", text(&o));
    let spec = study_file(tmp.path(), 8, "");
    std::fs::write(
        &spec,
        std::fs::read_to_string(&spec).unwrap()
            + "[[method]]\nname = \"a\"\nset = [\"pqn.lrr=1\"]\n",
    )
    .unwrap();
    let o = isorl(&[
        "study",
        "run",
        spec.to_str().unwrap(),
        "--out",
        tmp.path().join("y").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("lrr") || text(&o).contains("baseline"),
        "{}",
        text(&o)
    );
    let o = isorl(&["study", "list"]);
    assert!(text(&o).contains("atari57-sigreg"), "{}", text(&o));
}

/// A study finished in two halves through its committed copy: the cells of seed 1 run in a
/// scratch folder and are exported (config, metrics, summary; no checkpoints) into a folder
/// that is then moved as a commit moves it; `status` there names the missing cells, `study
/// run` on it runs only those, and its report equals the uninterrupted study's and
/// regenerates byte for byte.
#[test]
fn a_study_exported_half_done_and_continued_ends_with_the_uninterrupted_report() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = study_file(tmp.path(), 8, "");
    let run = |args: &[&str]| {
        let o = isorl(args);
        assert!(o.status.success(), "{args:?}: {}", text(&o));
        o
    };
    let whole = tmp.path().join("whole");
    run(&[
        "study",
        "run",
        spec.to_str().unwrap(),
        "--out",
        whole.to_str().unwrap(),
        "-q",
    ]);

    // The scratch folder as a machine left it: seed 1 finished, seed 2 never started.
    let scratch = tmp.path().join("scratch");
    run(&[
        "study",
        "run",
        spec.to_str().unwrap(),
        "--out",
        scratch.to_str().unwrap(),
        "-q",
    ]);
    for cell in cell_dirs(&scratch).iter().filter(|c| c.ends_with("s2")) {
        std::fs::remove_dir_all(cell).unwrap();
    }
    let committed = tmp.path().join("docs/study-test");
    let o = run(&[
        "study",
        "export",
        scratch.to_str().unwrap(),
        "--out",
        committed.to_str().unwrap(),
    ]);
    assert!(
        text(&o).contains("exported 2 cell(s)") && text(&o).contains("2 not finished"),
        "{}",
        text(&o)
    );
    // Only the small files: no checkpoints, events or figures.
    for cell in cell_dirs(&committed).iter().filter(|c| c.ends_with("s1")) {
        let mut files: Vec<String> = std::fs::read_dir(cell)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        files.sort();
        assert_eq!(
            files,
            [
                "config.toml",
                "isorl-run.json",
                "metrics.csv",
                "metrics.jsonl",
                "summary.json"
            ],
            "{}",
            cell.display()
        );
    }
    assert!(committed.join(".gitignore").is_file());
    // A second export keeps what is there.
    let o = run(&[
        "study",
        "export",
        scratch.to_str().unwrap(),
        "--out",
        committed.to_str().unwrap(),
    ]);
    assert!(text(&o).contains("exported 0 cell(s)") && text(&o).contains("2 there already"));
    // The base config travels with it: the folder works once moved and the original is gone.
    std::fs::remove_file(tmp.path().join("tiny.toml")).unwrap();
    let moved = tmp.path().join("elsewhere/study-test");
    std::fs::create_dir_all(moved.parent().unwrap()).unwrap();
    std::fs::rename(&committed, &moved).unwrap();

    let status = run(&["study", "status", moved.to_str().unwrap()]);
    let t = text(&status);
    assert!(t.contains("2 finished") && t.contains("2 pending"), "{t}");
    assert!(t.contains("pending: reg_coef=0 CartPole-v1 seed 2"), "{t}");
    assert!(t.contains("pending: reg_coef=1 CartPole-v1 seed 2"), "{t}");

    run(&["study", "run", moved.to_str().unwrap(), "--jobs", "1", "-q"]);
    let status = run(&["study", "status", moved.to_str().unwrap()]);
    assert!(text(&status).contains("4 finished"), "{}", text(&status));
    // Its study file still names the config inside the folder (it stays movable).
    let saved = std::fs::read_to_string(moved.join("study.toml")).unwrap();
    assert!(saved.contains("config = \"tiny.toml\""), "{saved}");
    for (a, b) in cell_dirs(&whole).iter().zip(cell_dirs(&moved)) {
        assert_eq!(
            metrics_without_timing(a),
            metrics_without_timing(&b),
            "{}",
            b.display()
        );
    }
    let report = |dir: &Path| {
        let o = run(&[
            "study",
            "report",
            dir.to_str().unwrap(),
            "--json",
            "--no-plots",
        ]);
        (
            o.stdout,
            std::fs::read(dir.join("report/report.json")).unwrap(),
            std::fs::read(dir.join("report/report.md")).unwrap(),
        )
    };
    let whole_report = report(&whole);
    let moved_report = report(&moved);
    assert!(
        whole_report == moved_report,
        "{}\n---\n{}",
        String::from_utf8_lossy(&whole_report.2),
        String::from_utf8_lossy(&moved_report.2)
    );
    // Regenerated from the committed folder: the same bytes again.
    assert!(report(&moved) == moved_report);
}
