//! The study folder, the single source of truth of a study, whoever runs its cells:
//!
//! ```text
//! OUT/
//!   study.toml                  the spec that runs (name, base, axes, envs, seeds)
//!   runs/<method>/<env>/s<seed>/   one isorl run folder per cell (config, metrics, summary)
//!   logs/<method>/<env>/s<seed>.log     the output of the process that ran the cell
//!   logs/<method>/<env>/s<seed>.failed  why it failed (removed when it later succeeds)
//!   slurm/array.sbatch, slurm/jobs.txt  with --slurm: the job array and its job ids
//!   report/                     `isorl study report`'s tables, JSON and figures
//! ```
//!
//! A study outlives the machine that runs it through [`StudyFolder::export`]: the finished
//! cells' small files (config, metrics, summary — never checkpoints) copied into a folder that
//! is committed (`docs/results/study-<name>/`). That folder is a study folder too: `isorl study
//! run` on it runs only the cells it lacks, `status` lists them, and `report` reads it as it
//! reads any other.
//!
//! A cell is finished when its run folder has a `summary.json` of status `finished`, diverged
//! when its status is `diverged` (a rerun would diverge the same way, so it is not retried);
//! started when it has a checkpoint (a rerun resumes it); running when a process holds its
//! lock. Every cell,
//! run locally or as a Slurm array task, is run by `isorl study cell OUT INDEX`, which resumes
//! or starts it and records a failure, so local and cluster runs mix and resume alike.

use std::path::{Path, PathBuf};

use serde::Serialize;

use super::spec::{load, Cell, LoadedStudy, SavedStudy, STUDY_FILE};
use crate::output::{ensure_dir, write_atomic};
use crate::train::run_folder;
use crate::train::runner::{self, Verbosity};

/// A study folder and its cells.
#[derive(Debug, Clone)]
pub struct StudyFolder {
    pub dir: PathBuf,
    pub study: LoadedStudy,
    pub cells: Vec<Cell>,
}

/// Where a cell stands.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CellState {
    /// Its run finished (`summary.json` is written).
    Finished,
    /// Its run diverged (a NaN loss); the message says where.
    Diverged(String),
    /// A process is training or resuming it now.
    Running,
    /// Its last attempt failed; the message says why. A rerun tries again.
    Failed(String),
    /// It has a checkpoint; a rerun resumes it.
    Started,
    /// Nothing yet.
    Pending,
}

impl StudyFolder {
    /// Opens `out` for `study`: writes `study.toml` (a folder holding another study of the
    /// same cells is fine: each cell's run folder is checked against its config when it runs).
    pub fn create(study: LoadedStudy, out: &Path) -> Result<Self, String> {
        ensure_dir(out)?;
        write_study_file(&study.to_saved(out), out)?;
        Self::open(out)
    }

    /// Opens an existing study folder.
    pub fn open(dir: &Path) -> Result<Self, String> {
        if !dir.join(STUDY_FILE).is_file() {
            return Err(format!(
                "{} is not a study folder (it has no {STUDY_FILE}); start one with `isorl study run STUDY --out {}`",
                dir.display(),
                dir.display()
            ));
        }
        let study = load(&dir.to_string_lossy())?;
        let cells = study.spec.cells();
        Ok(Self {
            dir: dir.to_path_buf(),
            study,
            cells,
        })
    }

    /// The cell's run folder.
    pub fn run_dir(&self, cell: &Cell) -> PathBuf {
        self.dir.join(cell.run_dir())
    }

    /// Where `cell` stands.
    pub fn state(&self, cell: &Cell) -> CellState {
        let run = self.run_dir(cell);
        if let Some(summary) = std::fs::read(run.join("summary.json"))
            .ok()
            .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        {
            return match summary["status"].as_str() {
                Some("diverged") => {
                    CellState::Diverged(summary["error"].as_str().unwrap_or("diverged").to_string())
                }
                _ => CellState::Finished,
            };
        }
        if run_folder::is_in_use(&run) {
            return CellState::Running;
        }
        if let Ok(why) = std::fs::read_to_string(self.dir.join(cell.failure_path())) {
            return CellState::Failed(why.trim().to_string());
        }
        if run_folder::has_checkpoints(&run) {
            CellState::Started
        } else {
            CellState::Pending
        }
    }

    /// Runs cell `index` in this process: resumes it from its newest checkpoint or starts it;
    /// a failure is written next to its log and returned.
    pub fn run_cell(&self, index: usize, verbosity: Verbosity) -> Result<(), String> {
        let cell = self.cells.get(index).ok_or_else(|| {
            format!(
                "cell {index}: the study in {} has {} cells (0 to {})",
                self.dir.display(),
                self.cells.len(),
                self.cells.len().saturating_sub(1)
            )
        })?;
        let failure = self.dir.join(cell.failure_path());
        let result = self.run_cell_inner(cell, verbosity);
        match &result {
            Ok(()) => {
                let _ = std::fs::remove_file(&failure);
            }
            Err(why) => {
                if let Some(parent) = failure.parent() {
                    let _ = std::fs::create_dir_all(parent);
                }
                let _ = write_atomic(&failure, format!("{why}\n").as_bytes());
            }
        }
        result
    }

    fn run_cell_inner(&self, cell: &Cell, verbosity: Verbosity) -> Result<(), String> {
        let run = self.run_dir(cell);
        match self.state(cell) {
            CellState::Finished => return Ok(()),
            CellState::Diverged(why) => return Err(why),
            _ => {}
        }
        let config = self.study.spec.run_config(cell, &self.study.base_dir)?;
        if let Ok(existing) = std::fs::read_to_string(run.join("config.toml")) {
            if existing != config.to_toml() {
                return Err(format!(
                    "{} holds a run of another config than this study's cell; move it away \
                     (or delete it) to run the cell",
                    run.display()
                ));
            }
        }
        if run_folder::has_checkpoints(&run) {
            runner::resume(&run, verbosity)?;
        } else {
            if let Some(parent) = run.parent() {
                ensure_dir(parent)?;
            }
            runner::train(config, Some(&run), verbosity)?;
        }
        Ok(())
    }

    /// Copies the finished (and diverged) cells' small files — [`EXPORTED_RUN_FILES`], never
    /// checkpoints — into the study folder `dest`, with the study file and the base config it
    /// names, so `dest` can be committed and continued elsewhere. Cells `dest` already holds
    /// are kept; a cell of another config there, or another study, is an error naming it. Each cell's
    /// `summary.json` is written last, so an interrupted export leaves no cell that looks
    /// finished and is not.
    pub fn export(&self, dest: &Path) -> Result<Exported, String> {
        if let (Ok(a), Ok(b)) = (
            std::fs::canonicalize(&self.dir),
            std::fs::canonicalize(dest),
        ) {
            if a == b {
                return Err(format!(
                    "{} is the study folder itself; export into another folder",
                    dest.display()
                ));
            }
        }
        if dest.join(STUDY_FILE).is_file() {
            // The same study with more seeds (or fewer) is fine: its study file is the
            // source's from now on, and each cell is checked against its config below.
            let there = StudyFolder::open(dest)?;
            if there.study.name != self.study.name {
                return Err(format!(
                    "{} holds another study ('{}') than {} ('{}'); export into a new folder",
                    dest.display(),
                    there.study.name,
                    self.dir.display(),
                    self.study.name,
                ));
            }
        }
        ensure_dir(dest)?;
        let mut saved = self.study.to_saved(&self.dir);
        if let Some(config) = saved.spec.config.clone() {
            // The base config travels with the study (same file name: the runs' `name` is its
            // stem), and the saved spec names it relative to the folder.
            let from = if config.is_absolute() {
                config.clone()
            } else {
                self.study.base_dir.join(&config)
            };
            let file = config
                .file_name()
                .filter(|f| *f != STUDY_FILE)
                .ok_or_else(|| {
                    format!(
                        "the study's config {} cannot travel with it: rename it (its file \
                         name must not be {STUDY_FILE})",
                        config.display()
                    )
                })?
                .to_owned();
            copy_file(&from, &dest.join(&file))?;
            saved.spec.config = Some(PathBuf::from(file));
        }
        write_study_file(&saved, dest)?;
        let ignore = dest.join(".gitignore");
        if !ignore.exists() {
            write_atomic(&ignore, STUDY_GITIGNORE.as_bytes())
                .map_err(|e| format!("cannot write {}: {e}", ignore.display()))?;
        }
        let mut done = Exported::default();
        for cell in &self.cells {
            if !matches!(
                self.state(cell),
                CellState::Finished | CellState::Diverged(_)
            ) {
                done.unfinished += 1;
                continue;
            }
            let from = self.run_dir(cell);
            let to = dest.join(cell.run_dir());
            let read = |dir: &Path, file: &str| std::fs::read(dir.join(file)).ok();
            if read(&to, "summary.json").is_some()
                && read(&to, "summary.json") == read(&from, "summary.json")
            {
                done.kept += 1;
                continue;
            }
            if let Some(there) = read(&to, "config.toml") {
                if Some(there) != read(&from, "config.toml") {
                    return Err(format!(
                        "{} holds a run of another config than {}; move it away to export the cell",
                        to.display(),
                        from.display()
                    ));
                }
            }
            ensure_dir(&to)?;
            let (last, rest): (Vec<&str>, Vec<&str>) = EXPORTED_RUN_FILES
                .iter()
                .partition(|f| **f == "summary.json");
            for file in rest.into_iter().chain(last) {
                if from.join(file).is_file() {
                    copy_file(&from.join(file), &to.join(file))?;
                }
            }
            done.copied += 1;
        }
        Ok(done)
    }

    /// Cells by state, for `status` and the progress line.
    pub fn tally(&self) -> Tally {
        let mut t = Tally::default();
        for cell in &self.cells {
            match self.state(cell) {
                CellState::Finished => t.finished += 1,
                CellState::Diverged(_) => t.diverged += 1,
                CellState::Running => t.running += 1,
                CellState::Failed(_) => t.failed += 1,
                CellState::Started => t.started += 1,
                CellState::Pending => t.pending += 1,
            }
        }
        t
    }
}

/// The files of a finished cell that a committed study keeps: what `report`, `status` and
/// `plot` read. Checkpoints, TensorBoard events, figures and the lock stay behind.
pub const EXPORTED_RUN_FILES: &[&str] = &[
    "isorl-run.json",
    "config.toml",
    "metrics.csv",
    "metrics.jsonl",
    "summary.json",
];

/// The `.gitignore` an exported study folder gets: cells continued in it leave checkpoints,
/// events, figures, locks and logs that are not committed.
const STUDY_GITIGNORE: &str = "\
# An isorl study folder: the study, its base config, each finished cell's config, metrics and
# summary, and the report are committed; what running a cell here leaves behind is not.
runs/**/checkpoints/
runs/**/events.out.tfevents.*
runs/**/.lock
runs/**/curves.png
logs/
slurm/
";

/// What [`StudyFolder::export`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Exported {
    /// Cells copied now.
    pub copied: usize,
    /// Finished cells the destination already held.
    pub kept: usize,
    /// Cells not finished (nor diverged) in the source, left out.
    pub unfinished: usize,
}

fn copy_file(from: &Path, to: &Path) -> Result<(), String> {
    let bytes = std::fs::read(from).map_err(|e| format!("cannot read {}: {e}", from.display()))?;
    write_atomic(to, &bytes).map_err(|e| format!("cannot write {}: {e}", to.display()))
}

/// Writes `study.toml` into `out`, with the command that continues it.
fn write_study_file(saved: &SavedStudy, out: &Path) -> Result<(), String> {
    let text = toml::to_string_pretty(saved).map_err(|e| e.to_string())?;
    let path = out.join(STUDY_FILE);
    write_atomic(
        &path,
        format!(
            "# isorl study '{}': rerun with `isorl study run {}`\n{text}",
            saved.name,
            out.display()
        )
        .as_bytes(),
    )
    .map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// Cells by state.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Tally {
    pub finished: usize,
    pub diverged: usize,
    pub running: usize,
    pub failed: usize,
    pub started: usize,
    pub pending: usize,
}

impl Tally {
    /// Cells in all.
    pub fn total(&self) -> usize {
        self.finished + self.diverged + self.running + self.failed + self.started + self.pending
    }
}
