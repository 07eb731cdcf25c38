//! `isorl study run | status | report | export | list | cell`: grids of runs from one study
//! file, and their committed copies.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, Result};
use isorl_lab::study::folder::{CellState, StudyFolder};
use isorl_lab::study::local::{self, LocalPlan};
use isorl_lab::study::report;
use isorl_lab::study::slurm::{self, SlurmPlan};
use isorl_lab::study::spec::{self, SHIPPED};
use isorl_lab::study::stats::Bootstrap;
use isorl_lab::train::Verbosity;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Run a study's cells (games × seeds × methods): here, N at a time, or as a Slurm job
    /// array with --slurm. Rerunning skips finished runs and resumes interrupted ones; a
    /// failed run is recorded and the others go on.
    Run(RunArgs),
    /// Where a study folder's cells stand: finished, running, failed, started, pending.
    Status(StatusArgs),
    /// The paper's tables from a study folder's run folders: % of games improved, mean and
    /// median AUC improvement, IQM / mean / median / optimality gap with bootstrap CIs,
    /// probability of improvement; report.md, report.tex, report.json, figures.
    Report(ReportArgs),
    /// Copy a study folder's finished cells (config, metrics, summary; never checkpoints)
    /// into a folder to commit, e.g. docs/results/study-<name>. That folder is a study folder:
    /// `isorl study run` on it runs only the cells it lacks, `status` lists them, `report`
    /// reads it. Run it again as more cells finish.
    Export(ExportArgs),
    /// The shipped studies.
    List,
    /// Run one cell of a study folder (what `run` and each Slurm array task call).
    #[command(hide = true)]
    Cell(CellArgs),
}

#[derive(clap::Args)]
pub struct RunArgs {
    /// A shipped study (`isorl study list`: smoke, minatar-paper, minatar-ppo-paper,
    /// minatar-sigreg, minatar-ablation, minatar-kron, minatar-landscape, minatar-ppo-sigreg,
    /// minatar-ppo-kron, mujoco-sigreg, atari10-sigreg, atari57-sigreg), a study TOML file,
    /// or a study folder to continue (a committed one too: it runs only what is missing).
    study: String,
    /// Study folder [default: runs/study-<name>, or STUDY itself when it is a folder].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Cells at once [default: as many as the cores carry].
    #[arg(long)]
    jobs: Option<usize>,
    /// Environment steps of every run (replaces the study's `steps`).
    #[arg(long)]
    steps: Option<u64>,
    /// Seeds (replaces the study's `seeds`): `1 2 3`, `1,2,3` or a range `1-5`.
    #[arg(long, num_args = 1.., value_delimiter = ',')]
    seeds: Option<Vec<String>>,
    /// Submit the cells as one Slurm job array instead of running them here.
    #[arg(long)]
    slurm: bool,
    /// An `#SBATCH` option of the array, e.g. `--slurm-arg=--partition=gpu
    /// --slurm-arg=--time=04:00:00 --slurm-arg=--gres=gpu:1`.
    #[arg(
        long = "slurm-arg",
        value_name = "OPTION",
        allow_hyphen_values = true,
        requires = "slurm"
    )]
    slurm_args: Vec<String>,
    /// At most this many array tasks at once.
    #[arg(long, requires = "slurm")]
    array_throttle: Option<usize>,
    /// With --slurm: write the script, do not submit it.
    #[arg(long, requires = "slurm")]
    no_submit: bool,
    /// No progress output.
    #[arg(long, short)]
    quiet: bool,
}

#[derive(clap::Args)]
pub struct StatusArgs {
    /// A study folder.
    dir: PathBuf,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
pub struct ReportArgs {
    /// A study folder.
    dir: PathBuf,
    /// Where the report goes [default: DIR/report].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the report as one JSON object.
    #[arg(long)]
    json: bool,
    /// Bootstrap resamples of the confidence intervals.
    #[arg(long, default_value_t = 2000)]
    reps: usize,
    /// No PNG figures.
    #[arg(long)]
    no_plots: bool,
}

#[derive(clap::Args)]
pub struct ExportArgs {
    /// A study folder (the one its cells run in).
    dir: PathBuf,
    /// The folder to copy into [default: docs/results/study-<name>].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Then write the report in OUT/report (as `isorl study report OUT`).
    #[arg(long)]
    report: bool,
}

#[derive(clap::Args)]
pub struct CellArgs {
    /// A study folder.
    dir: PathBuf,
    /// The cell's index (its line in `isorl study status DIR --json`).
    index: usize,
    /// No progress output.
    #[arg(long, short)]
    quiet: bool,
}

pub fn run(cmd: Command) -> Result<()> {
    match cmd {
        Command::Run(a) => run_study(a),
        Command::Status(a) => status(a),
        Command::Report(a) => run_report(a),
        Command::Export(a) => export(a),
        Command::List => {
            for (name, text) in SHIPPED {
                let s = spec::StudySpec::parse(text, name).map_err(|e| anyhow!(e))?;
                println!("{name:<20} {} runs  {}", s.cells().len(), s.description);
            }
            Ok(())
        }
        Command::Cell(a) => {
            let folder = StudyFolder::open(&a.dir).map_err(|e| anyhow!(e))?;
            let verbosity = if a.quiet {
                Verbosity::Quiet
            } else {
                Verbosity::Normal
            };
            folder.run_cell(a.index, verbosity).map_err(|e| anyhow!(e))
        }
    }
}

/// `1-5`, `7`, `9,10` (after the comma split) into seeds.
fn parse_seeds(items: &[String]) -> Result<Vec<u64>> {
    let mut seeds = Vec::new();
    for item in items.iter().flat_map(|s| s.split_whitespace()) {
        let bad = || anyhow!("--seeds: '{item}' is not a seed or a range like 1-5");
        if let Some((a, b)) = item.split_once('-') {
            let (a, b): (u64, u64) = (a.parse().map_err(|_| bad())?, b.parse().map_err(|_| bad())?);
            if a > b {
                return Err(bad());
            }
            seeds.extend(a..=b);
        } else {
            seeds.push(item.parse().map_err(|_| bad())?);
        }
    }
    if seeds.is_empty() {
        return Err(anyhow!("--seeds: give at least one seed"));
    }
    Ok(seeds)
}

fn run_study(a: RunArgs) -> Result<()> {
    let mut study = spec::load(&a.study).map_err(|e| anyhow!(e))?;
    if let Some(steps) = a.steps {
        study.spec.steps = Some(steps);
    }
    if let Some(s) = &a.seeds {
        study.spec.seeds = parse_seeds(s)?;
    }
    study
        .spec
        .check()
        .map_err(|e| anyhow!("study {}: {e}", study.name))?;
    let is_folder = Path::new(&a.study).is_dir();
    let out = a.out.clone().unwrap_or_else(|| {
        if is_folder {
            PathBuf::from(&a.study)
        } else {
            PathBuf::from("runs").join(format!("study-{}", study.name))
        }
    });
    // Every cell's config must resolve before anything runs.
    for cell in study.spec.cells() {
        study
            .spec
            .run_config(&cell, &study.base_dir)
            .map_err(|e| anyhow!(e))?;
    }
    let folder = StudyFolder::create(study, &out).map_err(|e| anyhow!(e))?;
    let exe = local::current_exe().map_err(|e| anyhow!(e))?;
    if a.slurm {
        let plan = SlurmPlan {
            exe,
            args: a.slurm_args,
            throttle: a.array_throttle,
            no_submit: a.no_submit,
        };
        let (script, id) = slurm::submit(&folder, &plan).map_err(|e| anyhow!(e))?;
        match id {
            Some(id) => eprintln!(
                "submitted job array {id} ({}); follow it with `isorl study status {}`",
                script.display(),
                out.display()
            ),
            None if plan.no_submit => {
                eprintln!(
                    "wrote {}; submit it with `sbatch {}`",
                    script.display(),
                    script.display()
                )
            }
            None => eprintln!("every cell of {} is finished or running", out.display()),
        }
        return Ok(());
    }
    // The cores this command may use (`--threads`, else every core), divided between jobs.
    let cores = rayon::current_num_threads();
    let jobs = a.jobs.unwrap_or(cores).max(1);
    let plan = LocalPlan {
        exe,
        jobs,
        threads_per_job: (cores / jobs).max(1),
        quiet: a.quiet,
    };
    if !a.quiet {
        eprintln!(
            "study {}: {} runs into {} ({jobs} at a time, {} thread(s) each)",
            folder.study.name,
            folder.cells.len(),
            out.display(),
            plan.threads_per_job
        );
    }
    let started = std::time::Instant::now();
    let outcome = local::run(&folder, &plan).map_err(|e| anyhow!(e))?;
    if !a.quiet {
        eprintln!(
            "{} finished now ({:.0} s), {} before, {} failed; `isorl study report {}` makes the tables",
            outcome.finished,
            started.elapsed().as_secs_f64(),
            outcome.already_finished,
            outcome.failed.len(),
            out.display()
        );
    }
    let mut failed = outcome.failed.clone();
    failed.extend(outcome.diverged.iter().cloned());
    if failed.is_empty() {
        Ok(())
    } else {
        let list: Vec<String> = failed
            .iter()
            .map(|(i, why)| {
                let c = &folder.cells[*i];
                format!("  {} {} seed {}: {why}", c.method, c.env, c.seed)
            })
            .collect();
        Err(anyhow!(
            "{} run(s) failed or diverged (a rerun retries the failed ones; a diverged run would \
             diverge again):\n{}",
            failed.len(),
            list.join("\n")
        ))
    }
}

fn status(a: StatusArgs) -> Result<()> {
    let folder = StudyFolder::open(&a.dir).map_err(|e| anyhow!(e))?;
    let states: Vec<CellState> = folder.cells.iter().map(|c| folder.state(c)).collect();
    let queue = slurm::queue(&folder);
    if a.json {
        let cells: Vec<serde_json::Value> = folder
            .cells
            .iter()
            .zip(&states)
            .enumerate()
            .map(|(i, (c, s))| {
                serde_json::json!({
                    "index": i, "method": c.method, "env": c.env, "seed": c.seed,
                    "state": s, "run": c.run_dir(),
                })
            })
            .collect();
        let out = serde_json::json!({
            "study": folder.study.name,
            "tally": folder.tally(),
            "slurm_queue": queue.iter().map(|(s, n)| (s.clone(), *n)).collect::<std::collections::BTreeMap<_, _>>(),
            "cells": cells,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    let t = folder.tally();
    println!(
        "study {} in {}: {} runs — {} finished, {} diverged, {} running, {} failed, {} started, {} pending",
        folder.study.name,
        a.dir.display(),
        t.total(),
        t.finished,
        t.diverged,
        t.running,
        t.failed,
        t.started,
        t.pending
    );
    if !queue.is_empty() {
        let q: Vec<String> = queue.iter().map(|(s, n)| format!("{n} {s}")).collect();
        println!("Slurm queue: {}", q.join(", "));
    }
    // The cells still to run, one line per method, game and state (seeds grouped).
    let mut missing: Vec<(String, String, &'static str, Vec<u64>)> = Vec::new();
    for (c, s) in folder.cells.iter().zip(&states) {
        let state = match s {
            // Failed cells are listed below with why.
            CellState::Finished | CellState::Diverged(_) | CellState::Failed(_) => continue,
            CellState::Running => "running",
            CellState::Started => "started",
            CellState::Pending => "pending",
        };
        match missing
            .iter_mut()
            .find(|(m, e, st, _)| *m == c.method && *e == c.env && *st == state)
        {
            Some(entry) => entry.3.push(c.seed),
            None => missing.push((c.method.clone(), c.env.clone(), state, vec![c.seed])),
        }
    }
    for (method, env, state, seeds) in &missing {
        let seeds: Vec<String> = seeds.iter().map(u64::to_string).collect();
        println!("  {state}: {method} {env} seed {}", seeds.join(", "));
    }
    for (c, s) in folder.cells.iter().zip(&states) {
        if let CellState::Failed(why) = s {
            println!(
                "  failed: {} {} seed {}: {}",
                c.method,
                c.env,
                c.seed,
                why.lines().next().unwrap_or("")
            );
        }
    }
    Ok(())
}

fn export(a: ExportArgs) -> Result<()> {
    let folder = StudyFolder::open(&a.dir).map_err(|e| anyhow!(e))?;
    let out = a.out.unwrap_or_else(|| {
        PathBuf::from("docs/results").join(format!("study-{}", folder.study.name))
    });
    let done = folder.export(&out).map_err(|e| anyhow!(e))?;
    eprintln!(
        "exported {} cell(s) of study {} into {} ({} there already, {} not finished yet); \
         continue it with `isorl study run {}`",
        done.copied,
        folder.study.name,
        out.display(),
        done.kept,
        done.unfinished,
        out.display()
    );
    if a.report {
        run_report(ReportArgs {
            dir: out,
            out: None,
            json: false,
            reps: 2000,
            no_plots: false,
        })?;
    }
    Ok(())
}

fn run_report(a: ReportArgs) -> Result<()> {
    let folder = StudyFolder::open(&a.dir).map_err(|e| anyhow!(e))?;
    let (runs, missing) = report::read_runs(&folder).map_err(|e| anyhow!(e))?;
    if runs.is_empty() {
        return Err(anyhow!(
            "{} has no finished runs yet ({} cells); run them with `isorl study run {}`",
            a.dir.display(),
            folder.cells.len(),
            a.dir.display()
        ));
    }
    if a.reps == 0 {
        return Err(anyhow!("--reps must be at least 1"));
    }
    let r = report::build(
        &folder.study.name,
        &folder.study.spec,
        &runs,
        missing,
        Bootstrap {
            reps: a.reps,
            ..Bootstrap::default()
        },
    );
    let out = a.out.unwrap_or_else(|| a.dir.join("report"));
    report::write_all(&folder, &r, &runs, &out, !a.no_plots).map_err(|e| anyhow!(e))?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print!("{}", report::markdown(&folder.study.spec, &r));
        eprintln!("report in {}", out.display());
    }
    Ok(())
}
