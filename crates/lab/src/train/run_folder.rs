//! Ownership of a run folder: one process writes it at a time, and only folders isorl made
//! are written or continued.
//!
//! - `isorl-run.json` (the manifest) marks a folder isorl made. A folder without it is
//!   written only if it is empty (or new); anything else is refused, so `--out` never
//!   overwrites a user's own files.
//! - `.lock` holds an OS file lock for the life of the process that writes the run (training
//!   or resuming). The OS drops it when that process dies, however it dies, so a killed run
//!   frees its folder; a second writer is refused with the holder's PID, which the lock file
//!   records.
//! - While it holds the lock, the owner removes the temporaries (`.NAME.tmp-PID`) that a
//!   killed writer left behind.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

use crate::output::{remove_stale_temps, write_atomic};

/// The manifest's file name.
pub const MANIFEST: &str = "isorl-run.json";
/// The lock file's name.
pub const LOCK: &str = ".lock";
/// The manifest's `format` value.
const FORMAT: &str = "isorl-run";

/// An owned run folder; the lock is released when this is dropped (or the process ends).
#[derive(Debug)]
pub struct RunFolder {
    dir: PathBuf,
    _lock: File,
}

impl RunFolder {
    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }
}

/// Takes the lock of `dir` (which must exist), or says which process holds it.
fn lock(dir: &Path) -> Result<File, String> {
    let path = dir.join(LOCK);
    let mut file = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(|e| format!("cannot open the lock file {}: {e}", path.display()))?;
    match file.try_lock() {
        Ok(()) => {}
        Err(TryLockError::WouldBlock) => {
            let mut text = String::new();
            let _ = file.take(64).read_to_string(&mut text);
            let holder = text.trim();
            let holder = if !holder.is_empty() && holder.bytes().all(|b| b.is_ascii_digit()) {
                format!("isorl process {holder}")
            } else {
                "another isorl process".to_string()
            };
            return Err(format!(
                "{} is in use by {holder}, which is training or resuming it; wait for it to \
                 finish (or stop it) before writing to this folder",
                dir.display()
            ));
        }
        Err(TryLockError::Error(e)) => {
            return Err(format!("cannot lock {}: {e}", path.display()));
        }
    }
    let pid = std::process::id().to_string();
    file.set_len(0)
        .and_then(|_| file.rewind())
        .and_then(|_| file.write_all(pid.as_bytes()))
        .and_then(|_| file.flush())
        .map_err(|e| format!("cannot write the lock file {}: {e}", path.display()))?;
    Ok(file)
}

/// Whether a live process holds the lock of `dir` (is training or resuming it).
pub fn is_in_use(dir: &Path) -> bool {
    let Ok(file) = OpenOptions::new()
        .read(true)
        .write(true)
        .open(dir.join(LOCK))
    else {
        return false;
    };
    match file.try_lock() {
        Ok(()) => {
            let _ = file.unlock();
            false
        }
        Err(TryLockError::WouldBlock) => true,
        Err(TryLockError::Error(_)) => false,
    }
}

/// Whether `dir` holds a manifest of isorl's.
pub fn is_run_folder(dir: &Path) -> bool {
    std::fs::read(dir.join(MANIFEST))
        .ok()
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .is_some_and(|v| v["format"] == FORMAT)
}

/// The entries of `dir` other than the lock file, sorted (at most `limit` names).
fn entries(dir: &Path, limit: usize) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n != LOCK)
        .collect();
    names.sort();
    names.truncate(limit);
    names
}

/// Refuses a folder that holds files but no manifest (nothing in it is touched).
fn refuse_foreign(dir: &Path) -> Result<(), String> {
    if !dir.exists() || is_run_folder(dir) {
        return Ok(());
    }
    let found = entries(dir, 5);
    if found.is_empty() {
        return Ok(());
    }
    let shown = found.iter().take(4).cloned().collect::<Vec<_>>().join(", ");
    Err(format!(
        "{} is not empty and is not an isorl run folder (it holds {shown}{}); choose a new or \
         empty folder for --out",
        dir.display(),
        if found.len() > 4 { ", …" } else { "" }
    ))
}

/// Whether the run in `dir` wrote any checkpoint.
pub fn has_checkpoints(dir: &Path) -> bool {
    !super::checkpoint::list(&dir.join("checkpoints")).is_empty()
}

/// What [`claim_new`] found in the folder.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Claimed {
    /// The folder was new or empty.
    Fresh,
    /// It held an isorl run that died before its first checkpoint; that run starts again.
    Restarted,
}

/// Claims `dir` for a new run: creates it, takes its lock, checks that it is new, empty, or
/// an isorl run that never reached a checkpoint, and writes the manifest.
pub fn claim_new(dir: &Path) -> Result<(RunFolder, Claimed), String> {
    // Someone else's folder is refused before anything (even the lock file) is made in it;
    // the check is repeated under the lock.
    refuse_foreign(dir)?;
    std::fs::create_dir_all(dir)
        .map_err(|e| format!("cannot create run folder '{}': {e}", dir.display()))?;
    let lock = lock(dir)?;
    let claimed = if is_run_folder(dir) {
        if has_checkpoints(dir) {
            return Err(format!(
                "{} already holds a run; continue it with `isorl train --resume {}` or choose \
                 another --out",
                dir.display(),
                dir.display()
            ));
        }
        // A run killed before its first checkpoint: nothing in it can be continued.
        remove_event_files(dir);
        Claimed::Restarted
    } else {
        refuse_foreign(dir)?;
        Claimed::Fresh
    };
    write_manifest(dir)?;
    clean(dir);
    Ok((
        RunFolder {
            dir: dir.to_path_buf(),
            _lock: lock,
        },
        claimed,
    ))
}

/// Opens an existing run folder to continue it: it must be isorl's and not in use. A folder
/// written by isorl before manifests existed (a `config.toml` and checkpoints, no
/// manifest) is adopted: its manifest is written once the lock is held.
pub fn open_existing(dir: &Path) -> Result<RunFolder, String> {
    if !dir.is_dir() {
        return Err(format!("{} is not a folder", dir.display()));
    }
    let legacy = !is_run_folder(dir) && dir.join("config.toml").is_file() && has_checkpoints(dir);
    if !is_run_folder(dir) && !legacy {
        return Err(format!(
            "{} is not an isorl run folder (it has no {MANIFEST}); only folders made by \
             `isorl train` can be resumed",
            dir.display()
        ));
    }
    let lock = lock(dir)?;
    if legacy {
        write_manifest(dir)?;
    }
    clean(dir);
    Ok(RunFolder {
        dir: dir.to_path_buf(),
        _lock: lock,
    })
}

fn write_manifest(dir: &Path) -> Result<(), String> {
    let manifest = serde_json::json!({
        "format": FORMAT,
        "version": 1,
        "isorl": env!("CARGO_PKG_VERSION"),
    });
    write_atomic(
        &dir.join(MANIFEST),
        serde_json::to_string_pretty(&manifest)
            .expect("json")
            .as_bytes(),
    )
    .map_err(|e| format!("cannot write {}: {e}", dir.join(MANIFEST).display()))
}

/// Removes the TensorBoard event files of a run that starts again (a fresh one is made).
pub fn remove_event_files(dir: &Path) {
    for old in entries(dir, usize::MAX) {
        if old.starts_with("events.out.tfevents.") {
            let _ = std::fs::remove_file(dir.join(old));
        }
    }
}

/// Removes killed writers' temporaries from the folder and its checkpoints.
fn clean(dir: &Path) {
    remove_stale_temps(dir);
    remove_stale_temps(&dir.join("checkpoints"));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_owner_is_refused_with_the_holders_pid_until_the_first_lets_go() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("run");
        let (first, claimed) = claim_new(&dir).unwrap();
        assert_eq!(claimed, Claimed::Fresh);
        let err = open_existing(&dir).unwrap_err();
        assert!(
            err.contains("in use by isorl process")
                && err.contains(&std::process::id().to_string()),
            "{err}"
        );
        drop(first);
        open_existing(&dir).unwrap();
    }

    #[test]
    fn a_foreign_folder_is_refused_and_left_as_it_was() {
        let tmp = tempfile::tempdir().unwrap();
        std::fs::write(tmp.path().join("metrics.csv"), b"mine").unwrap();
        let err = claim_new(tmp.path()).unwrap_err();
        assert!(
            err.contains("not an isorl run folder") && err.contains("metrics.csv"),
            "{err}"
        );
        assert_eq!(
            std::fs::read(tmp.path().join("metrics.csv")).unwrap(),
            b"mine"
        );
        assert!(!tmp.path().join(MANIFEST).exists());
        let err = open_existing(tmp.path()).unwrap_err();
        assert!(err.contains("not an isorl run folder"), "{err}");
    }

    #[test]
    fn a_run_without_checkpoints_is_claimed_again_and_its_temporaries_removed() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path();
        drop(claim_new(dir).unwrap());
        std::fs::create_dir(dir.join("checkpoints")).unwrap();
        std::fs::write(
            dir.join("checkpoints/.ckpt-0000000001.safetensors.tmp-77"),
            b"x",
        )
        .unwrap();
        std::fs::write(dir.join("events.out.tfevents.1.host"), b"x").unwrap();
        let (_owned, claimed) = claim_new(dir).unwrap();
        assert_eq!(claimed, Claimed::Restarted);
        assert!(!dir
            .join("checkpoints/.ckpt-0000000001.safetensors.tmp-77")
            .exists());
        assert!(!dir.join("events.out.tfevents.1.host").exists());
    }
}
