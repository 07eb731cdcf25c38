//! A whole study: every (method, seed) run side by side on the cores, progress on the
//! terminal, and the output folder.
//!
//! ```text
//! OUT/
//!   config.toml        the resolved study config (rerun with --config)
//!   runs/METHOD-seedN.csv   each run's epochs, written as soon as the run finishes
//!   runs/METHOD-seedN.json  the same, as the run's result (what a rerun reads back)
//!   runs/METHOD-seedN.ckpt.safetensors   an unfinished run's checkpoint
//!   epochs.csv         every epoch of every run
//!   table.md           AUC per method, mean ± std over seeds (the paper's table)
//!   summary.json       {"seeds", "wall_seconds", "methods": {M: {X_auc: {"mean", "std"}}}, ...}
//!   shuffle_labels.png accuracy, SIGReg, feature rank, dormant % against epochs
//!   .gitignore         keeps the checkpoints out of git: the rest is committed as it fills
//! ```
//! Each file is written atomically, so a crash keeps every run that had finished and the last
//! checkpoint of every other. Rerunning the same study into the same folder reads the finished
//! runs back and resumes the others from their checkpoints; a folder of another config is
//! cleared of its runs first (with a message).

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::Path;
use std::sync::Mutex;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

use super::report::{epochs_csv, method_summaries, table_md, StudySummary};
use super::{plots, run, RunResult, ShuffleConfig};
use crate::data::Dataset;
use crate::output::{ensure_dir, write_atomic};

/// The `.gitignore` of a study folder: everything but the unfinished runs' checkpoints is
/// small and may be committed.
const CHECKPOINTS_IGNORED: &str = "\
# An isorl shuffle-labels study: config, runs/*.csv and *.json (finished runs), tables and
# figures are committed; an unfinished run's checkpoint is not.
runs/*.ckpt.safetensors
";

/// One arm of the study: its name and λ_sig.
#[derive(Debug, Clone, PartialEq)]
pub struct Method {
    pub name: String,
    pub sigreg_coef: f64,
}

impl Method {
    /// `baseline` at 0, `sigreg` otherwise.
    pub fn for_coef(sigreg_coef: f64) -> Self {
        let name = if sigreg_coef == 0.0 {
            "baseline"
        } else {
            "sigreg"
        };
        Self {
            name: name.into(),
            sigreg_coef,
        }
    }
}

/// What to run and where.
#[derive(Debug, Clone)]
pub struct StudyPlan {
    pub config: ShuffleConfig,
    /// Its preset's name, for the reports.
    pub preset: String,
    pub methods: Vec<Method>,
    /// Seeds 1..=seeds.
    pub seeds: u64,
    /// Runs at once (at most the number of runs).
    pub threads: usize,
    pub plots: bool,
    /// Progress bar / lines.
    pub quiet: bool,
}

/// Removes `out/runs/*` when `out/config.toml` holds another config than `config` (the
/// finished runs and checkpoints there are of another study).
fn clear_runs_of_another_config(
    out: &Path,
    config: &ShuffleConfig,
    quiet: bool,
) -> Result<(), String> {
    let Ok(text) = std::fs::read_to_string(out.join("config.toml")) else {
        return Ok(());
    };
    if toml::from_str::<ShuffleConfig>(&text).ok().as_ref() == Some(config) {
        return Ok(());
    }
    let runs = out.join("runs");
    let mut removed = 0;
    for entry in std::fs::read_dir(&runs).into_iter().flatten().flatten() {
        let path = entry.path();
        if path.is_file() {
            std::fs::remove_file(&path)
                .map_err(|e| format!("cannot remove stale run '{}': {e}", path.display()))?;
            removed += 1;
        }
    }
    if removed > 0 && !quiet {
        eprintln!(
            "{} held a study of another config: removed its {removed} run file(s)",
            out.display()
        );
    }
    Ok(())
}

/// Runs the plan into `out`; returns the summary it wrote.
pub fn run_study(plan: &StudyPlan, data: &Dataset, out: &Path) -> Result<StudySummary, String> {
    plan.config.validate()?;
    if plan.seeds == 0 {
        return Err("--seeds must be at least 1".into());
    }
    ensure_dir(&out.join("runs"))?;
    let write = |name: &str, bytes: &[u8]| {
        let p = out.join(name);
        write_atomic(&p, bytes).map_err(|e| format!("cannot write '{}': {e}", p.display()))
    };
    // The folder can be committed as it fills (each finished run is its own cell, read back
    // by a rerun); the checkpoints of unfinished runs stay out of git.
    if !out.join(".gitignore").exists() {
        write(".gitignore", CHECKPOINTS_IGNORED.as_bytes())?;
    }
    let (backend, engine) = plan.config.engine()?;
    let engine = match engine {
        isorl_agents::trainable::Engine::Burn => "burn",
        _ => "host",
    };
    if !plan.quiet {
        eprintln!("engine: {engine} (backend {})", backend.name());
        let net = isorl_agents::classifier::ClassifierNet::new(
            &plan.config.model,
            data.train.shape,
            data.classes,
        )
        .map_err(|e| e.to_string())?;
        eprintln!("network:");
        for line in net.spec().to_string().lines() {
            eprintln!("  {line}");
        }
    }
    clear_runs_of_another_config(out, &plan.config, plan.quiet)?;
    let toml = toml::to_string_pretty(&plan.config).map_err(|e| e.to_string())?;
    write(
        "config.toml",
        format!("# isorl shuffle-labels, preset {}\n{toml}", plan.preset).as_bytes(),
    )?;
    let jobs: Vec<(Method, u64)> = plan
        .methods
        .iter()
        .flat_map(|m| (1..=plan.seeds).map(move |s| (m.clone(), s)))
        .collect();
    let epochs = plan.config.epochs();
    let bar = if plan.quiet || !std::io::stderr().is_terminal() {
        ProgressBar::hidden()
    } else {
        let b = ProgressBar::new((jobs.len() * epochs) as u64);
        b.set_style(
            ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {wide_bar} {pos}/{len} epochs | {msg} | ETA {eta}",
            )
            .expect("a valid template"),
        );
        b
    };
    let started = Instant::now();
    let done = Mutex::new(0usize);
    let one_job = |(method, seed): &(Method, u64)| -> Result<RunResult, String> {
        let stem = format!("runs/{}-seed{seed}", method.name);
        let finished = out.join(format!("{stem}.json"));
        let checkpoint = out.join(format!("{stem}.ckpt.safetensors"));
        let earlier: Option<RunResult> = std::fs::read(&finished)
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok());
        let r = match earlier {
            Some(r) => {
                bar.inc(r.rows.len() as u64);
                r
            }
            None => {
                let mut last_seconds = 0.0;
                let r = run(
                    &plan.config,
                    data,
                    &method.name,
                    method.sigreg_coef,
                    *seed,
                    Some(&checkpoint),
                    |row| {
                        bar.inc(1);
                        bar.set_message(format!(
                            "{} seed {seed} epoch {} acc {:.1}%",
                            method.name, row.epoch, row.train_accuracy
                        ));
                        // Without a bar, slow epochs (the paper preset's) get a line each.
                        if !plan.quiet && bar.is_hidden() && row.seconds - last_seconds >= 5.0 {
                            eprintln!(
                                "{} seed {seed}: epoch {}/{epochs} at {:.0} s, train accuracy {:.1}%, SIGReg {:.4}, feature rank {:.1}",
                                method.name, row.epoch, row.seconds, row.train_accuracy, row.sigreg, row.feature_rank
                            );
                        }
                        last_seconds = row.seconds;
                    },
                )
                .map_err(|e| e.to_string())?;
                let csv = epochs_csv(std::slice::from_ref(&r));
                write(&format!("{stem}.csv"), csv.as_bytes())?;
                let json = serde_json::to_vec(&r).map_err(|e| e.to_string())?;
                write(&format!("{stem}.json"), &json)?;
                // The result holds everything the checkpoint did that a rerun needs.
                let _ = std::fs::remove_file(&checkpoint);
                r
            }
        };
        let mut n = done.lock().expect("no poisoned counter");
        *n += 1;
        if !plan.quiet && bar.is_hidden() {
            let last = r.rows.last().expect("at least one epoch");
            eprintln!(
                        "[{}/{}] {} seed {seed}: {} epochs in {:.0} s, final train accuracy {:.1}%, feature rank {:.1}, dormant {:.1}%",
                        *n,
                        jobs.len(),
                        method.name,
                        r.rows.len(),
                        r.wall_seconds,
                        last.train_accuracy,
                        last.feature_rank,
                        last.dormant_pct
                    );
        }
        Ok(r)
    };
    let threads = plan.threads.clamp(1, jobs.len().max(1));
    // One job at a time runs on the caller's thread, so faer's matmuls inside it can use
    // every core of the global pool; a pool of `threads` would confine them to its size.
    let results: Vec<Result<RunResult, String>> = if threads == 1 {
        jobs.iter().map(one_job).collect()
    } else {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| e.to_string())?;
        pool.install(|| jobs.par_iter().map(one_job).collect())
    };
    bar.finish_and_clear();
    let runs: Vec<RunResult> = results.into_iter().collect::<Result<_, _>>()?;
    write("epochs.csv", epochs_csv(&runs).as_bytes())?;
    let summaries = method_summaries(&runs);
    let title = format!(
        "Shuffled labels on {}, preset {} ({} phases × {} epochs)",
        plan.config.dataset, plan.preset, plan.config.phases, plan.config.epochs_per_phase
    );
    write(
        "table.md",
        table_md(
            &summaries,
            plan.seeds as usize,
            plan.config.epochs(),
            &title,
        )
        .as_bytes(),
    )?;
    if plan.plots {
        plots::study_figure(
            &out.join("shuffle_labels.png"),
            &runs,
            plan.config.epochs_per_phase,
            &title,
        )?;
    }
    let summary = StudySummary {
        seeds: plan.seeds as usize,
        wall_seconds: started.elapsed().as_secs_f64(),
        sigreg_coef: plan
            .methods
            .iter()
            .map(|m| (m.name.clone(), m.sigreg_coef))
            .collect(),
        methods: summaries.into_iter().collect::<BTreeMap<_, _>>(),
        dataset: plan.config.dataset.to_string(),
        preset: plan.preset.clone(),
        epochs,
        epochs_per_phase: plan.config.epochs_per_phase,
        engine: engine.into(),
        backend: backend.name().into(),
    };
    let json = serde_json::to_string_pretty(&summary).map_err(|e| e.to_string())?;
    write("summary.json", json.as_bytes())?;
    Ok(summary)
}
