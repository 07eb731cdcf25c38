//! Running a study's cells on this machine, `jobs` at a time, each in its own
//! `isorl study cell` process (so a crash or a divergence stops that cell only), with one
//! progress line for the whole study.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};

use super::folder::{CellState, StudyFolder};

/// How to run the cells here.
#[derive(Debug, Clone)]
pub struct LocalPlan {
    /// The isorl executable that runs a cell (`isorl study cell DIR INDEX`).
    pub exe: PathBuf,
    /// Cells at once.
    pub jobs: usize,
    /// Threads each cell's process may use (`RAYON_NUM_THREADS`).
    pub threads_per_job: usize,
    /// No progress output.
    pub quiet: bool,
}

/// What a local run did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LocalOutcome {
    /// Cells that were finished before this run.
    pub already_finished: usize,
    /// Cells this run finished.
    pub finished: usize,
    /// Cells that failed, with the first line of why.
    pub failed: Vec<(usize, String)>,
    /// Cells that had diverged before this run (not retried: they would diverge again).
    pub diverged: Vec<(usize, String)>,
}

/// Cores of this machine.
pub fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, usize::from)
}

fn spawn(folder: &StudyFolder, plan: &LocalPlan, index: usize) -> Result<Child, String> {
    let cell = &folder.cells[index];
    let log = folder.dir.join(cell.log_path());
    if let Some(parent) = log.parent() {
        std::fs::create_dir_all(parent)
            .map_err(|e| format!("cannot create {}: {e}", parent.display()))?;
    }
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log)
        .map_err(|e| format!("cannot open {}: {e}", log.display()))?;
    let err = file
        .try_clone()
        .map_err(|e| format!("cannot open {}: {e}", log.display()))?;
    Command::new(&plan.exe)
        .arg("study")
        .arg("cell")
        .arg(&folder.dir)
        .arg(index.to_string())
        .env("RAYON_NUM_THREADS", plan.threads_per_job.max(1).to_string())
        .stdin(Stdio::null())
        .stdout(file)
        .stderr(err)
        .spawn()
        .map_err(|e| format!("cannot start {}: {e}", plan.exe.display()))
}

/// Runs every unfinished cell of `folder` (failed ones again), `plan.jobs` at a time.
pub fn run(folder: &StudyFolder, plan: &LocalPlan) -> Result<LocalOutcome, String> {
    let mut todo: Vec<usize> = Vec::new();
    let mut outcome = LocalOutcome::default();
    for (i, cell) in folder.cells.iter().enumerate() {
        match folder.state(cell) {
            CellState::Finished => outcome.already_finished += 1,
            CellState::Diverged(why) => outcome.diverged.push((i, why)),
            CellState::Running => {
                return Err(format!(
                    "{} is being run by another process now; wait for it, or stop it, before \
                     running this study here",
                    folder.run_dir(cell).display()
                ))
            }
            _ => todo.push(i),
        }
    }
    // Seed by seed: every method and game gets the first seed before any gets the second, so
    // a study stopped part-way holds comparable cells of every method.
    let seed_rank = |seed: u64| folder.study.spec.seeds.iter().position(|&s| s == seed);
    todo.sort_by_key(|&i| (seed_rank(folder.cells[i].seed), i));
    let total = folder.cells.len();
    let bar = if plan.quiet || !std::io::stderr().is_terminal() {
        ProgressBar::hidden()
    } else {
        let b = ProgressBar::new(todo.len() as u64);
        b.set_style(
            ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {wide_bar} {pos}/{len} runs | {msg} | ETA {eta}",
            )
            .expect("a valid template"),
        );
        b
    };
    let started = Instant::now();
    let mut queue = todo.clone().into_iter();
    let mut running: Vec<(usize, Child)> = Vec::new();
    let line = |outcome: &LocalOutcome, running: usize, left: usize| {
        format!(
            "{} done, {running} running, {left} left, {} failed (of {total})",
            outcome.already_finished + outcome.finished,
            outcome.failed.len()
        )
    };
    loop {
        while running.len() < plan.jobs.max(1) {
            let Some(i) = queue.next() else { break };
            match spawn(folder, plan, i) {
                Ok(child) => running.push((i, child)),
                // Recorded like any failure; the other cells go on.
                Err(why) => {
                    outcome.failed.push((i, why));
                    bar.inc(1);
                }
            }
        }
        if running.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
        let mut k = 0;
        while k < running.len() {
            let status = running[k]
                .1
                .try_wait()
                .map_err(|e| format!("cannot wait for a cell's process: {e}"))?;
            let Some(status) = status else {
                k += 1;
                continue;
            };
            let (i, _) = running.swap_remove(k);
            let cell = &folder.cells[i];
            if status.success() {
                outcome.finished += 1;
            } else {
                let why = std::fs::read_to_string(folder.dir.join(cell.failure_path()))
                    .ok()
                    .and_then(|t| t.lines().next().map(str::to_string))
                    .unwrap_or_else(|| {
                        format!(
                            "the process ended with {status}; see {}",
                            folder.dir.join(cell.log_path()).display()
                        )
                    });
                outcome.failed.push((i, why));
            }
            bar.inc(1);
            let left = queue.len();
            bar.set_message(line(&outcome, running.len(), left));
            if !plan.quiet && bar.is_hidden() {
                let done = outcome.finished + outcome.failed.len();
                let eta =
                    started.elapsed().as_secs_f64() / done as f64 * (todo.len() - done) as f64;
                eprintln!(
                    "{} {} s{}: {} | {} | ETA {:.0} s",
                    cell.method,
                    cell.env,
                    cell.seed,
                    if status.success() {
                        "finished"
                    } else {
                        "FAILED"
                    },
                    line(&outcome, running.len(), left),
                    eta
                );
            }
        }
    }
    bar.finish_and_clear();
    Ok(outcome)
}

/// The folder of the isorl executable running now.
pub fn current_exe() -> Result<PathBuf, String> {
    std::env::current_exe().map_err(|e| format!("cannot find the isorl executable: {e}"))
}

/// `path` made absolute against the current directory.
pub fn absolute(path: &Path) -> PathBuf {
    std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf())
}
