//! Writing result files so that a crash never leaves a half-written one: each file is
//! written beside its destination and renamed into place.

use std::io::Write;
use std::path::{Path, PathBuf};

/// The temporary name `write_atomic` uses for `name` (in the same folder).
fn temp_name(name: &str) -> String {
    format!(".{name}.tmp-{}", std::process::id())
}

/// Whether a file name is one of `write_atomic`'s temporaries (`.NAME.tmp-PID`).
pub fn is_temp_name(name: &str) -> bool {
    name.rsplit_once(".tmp-").is_some_and(|(stem, pid)| {
        stem.len() > 1
            && stem.starts_with('.')
            && !pid.is_empty()
            && pid.bytes().all(|b| b.is_ascii_digit())
    })
}

/// Writes `bytes` to `path` atomically (temporary file in the same folder, then rename).
/// On any failure (a full disk) the temporary file is removed again.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("out");
    let tmp = dir.join(temp_name(name));
    let written = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

/// Removes the temporaries that killed writers left in `dir` (not recursive); returns them.
/// Only call it while owning the folder, so no live writer's temporary is taken.
pub fn remove_stale_temps(dir: &Path) -> Vec<PathBuf> {
    let mut removed = Vec::new();
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let is_file = entry.file_type().is_ok_and(|t| t.is_file());
        let name = entry.file_name();
        if is_file
            && name.to_str().is_some_and(is_temp_name)
            && std::fs::remove_file(entry.path()).is_ok()
        {
            removed.push(entry.path());
        }
    }
    removed
}

/// `text` safe to print on a terminal: control characters (escape sequences, NUL, carriage
/// returns) written as `\u{..}` escapes, line breaks kept. Error messages quote paths and
/// file contents, which a hostile file can fill with terminal commands.
pub fn printable(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        if c.is_control() && c != '\n' {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    out
}

/// Creates `dir` (and parents), with an error that names it.
pub fn ensure_dir(dir: &Path) -> Result<(), String> {
    std::fs::create_dir_all(dir)
        .map_err(|e| format!("cannot create output folder '{}': {e}", dir.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn temp_names_are_recognised_and_nothing_else() {
        assert!(is_temp_name(&temp_name("summary.json")));
        assert!(is_temp_name(".ckpt-0000000004.safetensors.tmp-123"));
        for other in [
            "summary.json",
            ".tmp-1",
            ".x.tmp-",
            ".x.tmp-12a",
            "x.tmp-12",
            ".lock",
        ] {
            assert!(!is_temp_name(other), "{other}");
        }
    }

    #[test]
    fn control_characters_are_escaped_and_line_breaks_kept() {
        assert_eq!(
            printable("bad \u{1b}[2J file\r\0\nnext"),
            "bad \\u{1b}[2J file\\r\\u{0}\nnext"
        );
    }

    #[test]
    fn stale_temporaries_are_removed_and_other_files_kept() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join(".summary.json.tmp-999"), b"x").unwrap();
        std::fs::write(dir.path().join("summary.json"), b"y").unwrap();
        let removed = remove_stale_temps(dir.path());
        assert_eq!(removed.len(), 1);
        assert!(dir.path().join("summary.json").exists());
        assert!(!dir.path().join(".summary.json.tmp-999").exists());
    }

    #[test]
    fn a_failed_write_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        // The destination is a non-empty folder: the rename fails after the data is written.
        let target = dir.path().join("out");
        std::fs::create_dir(&target).unwrap();
        std::fs::write(target.join("inside"), b"z").unwrap();
        assert!(write_atomic(&target, b"data").is_err());
        let names: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, vec!["out".to_string()]);
    }
}
