//! Running a study's cells as one Slurm job array: one array task per unfinished cell, each
//! running `isorl study cell OUT INDEX`, which resumes or starts its run folder in the study
//! folder (on a file system the cluster's nodes share).

use std::path::{Path, PathBuf};
use std::process::Command;

use super::folder::{CellState, StudyFolder};
use crate::output::{ensure_dir, write_atomic};

/// How to submit.
#[derive(Debug, Clone, Default)]
pub struct SlurmPlan {
    /// The isorl executable the tasks run (a path the nodes can reach).
    pub exe: PathBuf,
    /// Extra `#SBATCH` options, e.g. `--partition=gpu`, `--time=04:00:00`, `--gres=gpu:1`.
    pub args: Vec<String>,
    /// At most this many tasks at once (`--array=…%N`).
    pub throttle: Option<usize>,
    /// Write the script but do not call `sbatch`.
    pub no_submit: bool,
}

/// `0-3,5,7-9`: ranges of consecutive indices.
pub fn array_ranges(indices: &[usize]) -> String {
    let mut parts = Vec::new();
    let mut i = 0;
    while i < indices.len() {
        let start = indices[i];
        let mut end = start;
        while i + 1 < indices.len() && indices[i + 1] == end + 1 {
            i += 1;
            end = indices[i];
        }
        parts.push(if start == end {
            start.to_string()
        } else {
            format!("{start}-{end}")
        });
        i += 1;
    }
    parts.join(",")
}

/// Single-quoted for bash.
fn quoted(p: &Path) -> String {
    format!("'{}'", p.display().to_string().replace('\'', "'\\''"))
}

/// The job-array script for the cells at `indices`.
pub fn script(folder: &StudyFolder, plan: &SlurmPlan, indices: &[usize]) -> String {
    let dir = super::local::absolute(&folder.dir);
    let mut s = String::from("#!/bin/bash\n");
    s.push_str(&format!(
        "#SBATCH --job-name=isorl-{}\n",
        folder
            .study
            .name
            .replace(|c: char| !c.is_ascii_alphanumeric() && c != '-', "_")
    ));
    let throttle = plan.throttle.map(|n| format!("%{n}")).unwrap_or_default();
    s.push_str(&format!(
        "#SBATCH --array={}{throttle}\n",
        array_ranges(indices)
    ));
    s.push_str(&format!(
        "#SBATCH --output={}/logs/slurm-%A_%a.log\n",
        dir.display()
    ));
    for a in &plan.args {
        s.push_str(&format!("#SBATCH {a}\n"));
    }
    s.push_str(&format!(
        "# One task per cell of the study in {}; each resumes or starts its run folder.\n\
         set -euo pipefail\n\
         exec {} study cell {} \"$SLURM_ARRAY_TASK_ID\"\n",
        dir.display(),
        quoted(&super::local::absolute(&plan.exe)),
        quoted(&dir)
    ));
    s
}

/// Writes `slurm/array.sbatch` for every unfinished cell and submits it with `sbatch`;
/// returns the script's path and the job id (None when not submitted or nothing to run).
pub fn submit(folder: &StudyFolder, plan: &SlurmPlan) -> Result<(PathBuf, Option<String>), String> {
    let indices: Vec<usize> = folder
        .cells
        .iter()
        .enumerate()
        .filter(|(_, c)| !matches!(folder.state(c), CellState::Finished | CellState::Running))
        .map(|(i, _)| i)
        .collect();
    let slurm_dir = folder.dir.join("slurm");
    ensure_dir(&slurm_dir)?;
    ensure_dir(&folder.dir.join("logs"))?;
    let path = slurm_dir.join("array.sbatch");
    if indices.is_empty() {
        return Ok((path, None));
    }
    write_atomic(&path, script(folder, plan, &indices).as_bytes())
        .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    if plan.no_submit {
        return Ok((path, None));
    }
    let out = Command::new("sbatch")
        .arg("--parsable")
        .arg(&path)
        .output()
        .map_err(|e| {
            format!(
                "cannot run sbatch ({e}); is Slurm installed here? The script is {}; submit it \
                 yourself with `sbatch {}`",
                path.display(),
                path.display()
            )
        })?;
    if !out.status.success() {
        return Err(format!(
            "sbatch refused {}: {}",
            path.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    let id = String::from_utf8_lossy(&out.stdout)
        .trim()
        .split(';')
        .next()
        .unwrap_or_default()
        .to_string();
    let jobs = slurm_dir.join("jobs.txt");
    let mut text = std::fs::read_to_string(&jobs).unwrap_or_default();
    text.push_str(&format!("{id}\n"));
    write_atomic(&jobs, text.as_bytes())
        .map_err(|e| format!("cannot write {}: {e}", jobs.display()))?;
    Ok((path, Some(id)))
}

/// Array tasks of the study's jobs that the queue still holds, by state (`PENDING`,
/// `RUNNING`, …); empty when there are no jobs or `squeue` is absent.
pub fn queue(folder: &StudyFolder) -> Vec<(String, usize)> {
    let Ok(text) = std::fs::read_to_string(folder.dir.join("slurm/jobs.txt")) else {
        return Vec::new();
    };
    let ids: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    if ids.is_empty() {
        return Vec::new();
    }
    let Ok(out) = Command::new("squeue")
        .args(["-h", "-r", "-o", "%T", "-j", &ids.join(",")])
        .output()
    else {
        return Vec::new();
    };
    let mut counts: std::collections::BTreeMap<String, usize> = Default::default();
    for l in String::from_utf8_lossy(&out.stdout).lines() {
        let l = l.trim();
        if !l.is_empty() {
            *counts.entry(l.to_string()).or_default() += 1;
        }
    }
    counts.into_iter().collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn array_ranges_join_consecutive_indices() {
        assert_eq!(array_ranges(&[0, 1, 2, 3, 5, 7, 8, 9]), "0-3,5,7-9");
        assert_eq!(array_ranges(&[4]), "4");
        assert_eq!(array_ranges(&[]), "");
    }
}
