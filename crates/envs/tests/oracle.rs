//! Shared helpers of the oracle tests: find a Python with the reference packages, or fail
//! saying how to install them (an oracle test never passes without having run).

use std::io::Write;
use std::process::{Command, Stdio};

/// The Python to run oracles with: `$ISORL_PYTHON`, else the workspace's `.venv`, else
/// `python3`. Panics, naming the install command, when none has `module`.
pub fn python_with(module: &str) -> String {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");
    let candidates = [
        std::env::var("ISORL_PYTHON").ok(),
        Some(format!("{root}/.venv/bin/python")),
        Some("python3".to_string()),
    ];
    for py in candidates.into_iter().flatten() {
        let ok = Command::new(&py)
            .args(["-c", &format!("import {module}")])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .map(|s| s.success())
            .unwrap_or(false);
        if ok {
            return py;
        }
    }
    panic!(
        "oracle test not run: no Python with the reference package '{module}'. Run the tests \
         with `scripts/test` (it installs the pinned packages into .venv), or set ISORL_PYTHON \
         to a Python that has them (`pip install -r scripts/oracle-requirements.txt`)"
    );
}

/// Runs `script` with `input` on stdin and parses its JSON stdout.
pub fn run_json(python: &str, script: &str, input: &serde_json::Value) -> serde_json::Value {
    let mut child = Command::new(python)
        .arg(script)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(input.to_string().as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{script} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}
