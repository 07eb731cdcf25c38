//! Where ROM files come from. They are never in this repository: PyPI's `ale-py` wheel ships
//! them (`ale_py/roms/<game>.bin`), or the user names a directory.
//!
//! Search order, first hit wins:
//! 1. the directory given in the run config (`atari.rom_dir`);
//! 2. the directory in the environment variable `ISORL_ATARI_ROMS`;
//! 3. the `roms` folder of an installed `ale-py`, found by asking Python (`$ISORL_PYTHON`,
//!    then `.venv/bin/python`, then `python3`) once per process.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use super::games::Game;
use crate::error::EnvError;

/// Environment variable naming a ROM directory.
pub const ROM_DIR_VAR: &str = "ISORL_ATARI_ROMS";

/// What to run when no ROM is found.
pub const HOW_TO_GET_ROMS: &str = "install them with `pip install ale-py` (its wheel ships the \
ROMs) and run isorl with that Python in ISORL_PYTHON, or point ISORL_ATARI_ROMS (or the config \
key atari.rom_dir) at a folder of ROM files: `export ISORL_ATARI_ROMS=$(python3 -c \"import \
ale_py.roms, os; print(os.path.dirname(ale_py.roms.__file__))\")`";

/// The places searched, in order, each with where it came from.
pub fn search_path(explicit: Option<&Path>) -> Vec<(String, PathBuf)> {
    let mut dirs = Vec::new();
    if let Some(d) = explicit {
        dirs.push(("atari.rom_dir".to_string(), d.to_path_buf()));
    }
    if let Some(d) = std::env::var_os(ROM_DIR_VAR) {
        dirs.push((ROM_DIR_VAR.to_string(), PathBuf::from(d)));
    }
    if let Some((python, d)) = ale_py_roms() {
        dirs.push((format!("ale-py of {python}"), d.clone()));
    }
    dirs
}

/// The ROM file of `game`, or an error listing where it looked and what to run.
pub fn find_rom(game: &Game, explicit: Option<&Path>) -> Result<PathBuf, EnvError> {
    let file = format!("{}.bin", game.rom);
    let dirs = search_path(explicit);
    for (_, d) in &dirs {
        let p = d.join(&file);
        if p.is_file() {
            return Ok(p);
        }
    }
    let searched = if dirs.is_empty() {
        vec!["no ROM directory configured and no ale-py found".to_string()]
    } else {
        dirs.iter()
            .map(|(from, d)| format!("{} ({from})", d.display()))
            .collect()
    };
    Err(EnvError::RomNotFound {
        game: game.name.to_string(),
        file,
        searched,
    })
}

/// ale-py's ROM folder and the Python that told it, asked once.
fn ale_py_roms() -> Option<&'static (String, PathBuf)> {
    static FOUND: OnceLock<Option<(String, PathBuf)>> = OnceLock::new();
    FOUND
        .get_or_init(|| {
            let mut pythons: Vec<String> = Vec::new();
            if let Ok(p) = std::env::var("ISORL_PYTHON") {
                pythons.push(p);
            }
            pythons.push(".venv/bin/python".into());
            pythons.push("python3".into());
            pythons.into_iter().find_map(|python| {
                let out = Command::new(&python)
                    .args([
                        "-c",
                        // Finding the package without importing it: importing ale_py
                        // loads numpy and its thread pool, 20× the time of the lookup.
                        "import importlib.util, os; \
                         s = importlib.util.find_spec('ale_py'); \
                         print(os.path.join(s.submodule_search_locations[0], 'roms'))",
                    ])
                    .output()
                    .ok()?;
                if !out.status.success() {
                    return None;
                }
                let dir = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim());
                dir.is_dir().then_some((python, dir))
            })
        })
        .as_ref()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::atari::games::game;

    #[test]
    fn an_explicit_directory_comes_first_and_a_miss_says_what_to_run() {
        let dir = std::env::temp_dir().join(format!("isorl-roms-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("pong.bin"), [0u8; 16]).unwrap();
        let pong = game("Pong").unwrap();
        assert_eq!(find_rom(pong, Some(&dir)).unwrap(), dir.join("pong.bin"));
        assert_eq!(search_path(Some(&dir))[0].1, dir);
        // A game with no file there (and a made-up ROM name nobody ships) is a clear error.
        let fake = Game {
            name: "NoSuchGame",
            rom: "no_such_game",
            random: 0.0,
            human: 1.0,
        };
        let err = find_rom(&fake, Some(&dir)).unwrap_err().to_string();
        assert!(err.contains("no_such_game.bin"), "{err}");
        assert!(err.contains(&dir.display().to_string()), "{err}");
        assert!(err.contains("pip install ale-py"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
