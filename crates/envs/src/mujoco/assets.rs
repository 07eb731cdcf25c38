//! Where the task models (Gymnasium's MJCF files) are. isorl commits none: they come from the
//! installed `gymnasium` package, its `envs/mujoco/assets/` folder.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// The variable that names the assets folder directly.
pub const ASSETS_VAR: &str = "ISORL_MUJOCO_ASSETS";

/// How to get the models and the engine, for error messages.
pub const HOW_TO_INSTALL: &str = "install them with `pip install \"gymnasium[mujoco]==1.4.0\" \
     mujoco==3.17.0` (scripts/test does, into .venv) or point ISORL_MUJOCO_ASSETS at a folder \
     holding Gymnasium's MuJoCo XMLs (gymnasium/envs/mujoco/assets)";

/// The assets folder, found once per process: `$ISORL_MUJOCO_ASSETS`; else gymnasium inside a
/// `.venv` of the working directory or of this source tree; else the gymnasium that
/// `$ISORL_PYTHON` or `python3` imports. `Err` lists the places looked at.
pub fn assets_dir() -> Result<&'static Path, String> {
    static FOUND: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    FOUND
        .get_or_init(find_assets_dir)
        .as_deref()
        .map_err(Clone::clone)
}

fn find_assets_dir() -> Result<PathBuf, String> {
    let mut looked = Vec::new();
    if let Ok(dir) = std::env::var(ASSETS_VAR) {
        let dir = PathBuf::from(dir);
        if holds_models(&dir) {
            return Ok(dir);
        }
        return Err(format!(
            "{ASSETS_VAR}={} does not hold hopper.xml",
            dir.display()
        ));
    }
    let source_root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    for root in [PathBuf::from("."), source_root] {
        let lib = root.join(".venv/lib");
        let Ok(entries) = std::fs::read_dir(&lib) else {
            looked.push(format!("{} (absent)", lib.display()));
            continue;
        };
        for entry in entries.flatten() {
            let dir = entry
                .path()
                .join("site-packages/gymnasium/envs/mujoco/assets");
            if holds_models(&dir) {
                return Ok(dir);
            }
            looked.push(dir.display().to_string());
        }
    }
    let python = std::env::var("ISORL_PYTHON").unwrap_or_else(|_| "python3".to_string());
    let probe = "import importlib.util, os; s = importlib.util.find_spec('gymnasium'); \
                 print(os.path.join(s.submodule_search_locations[0], 'envs', 'mujoco', 'assets'))";
    match Command::new(&python).args(["-c", probe]).output() {
        Ok(out) if out.status.success() => {
            let dir = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim());
            if holds_models(&dir) {
                return Ok(dir);
            }
            looked.push(dir.display().to_string());
        }
        _ => looked.push(format!("the gymnasium of `{python}` (not importable)")),
    }
    Err(format!("looked in {}", looked.join(", ")))
}

fn holds_models(dir: &Path) -> bool {
    dir.join("hopper.xml").is_file()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_folder_without_models_is_not_taken() {
        assert!(!holds_models(Path::new("/nonexistent")));
        assert!(!holds_models(Path::new(env!("CARGO_MANIFEST_DIR"))));
    }
}
