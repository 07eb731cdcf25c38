//! Checkpoints: one safetensors file per checkpoint, written atomically.
//!
//! Tensors: `params`, `optimizer.m`, `optimizer.v` (flat f32, in the network's parameter
//! order) and `state` (UTF-8 JSON as U8: counters, optimizer step, the vector env's whole
//! state, the runner's log accumulators and file lengths, the parameter layout). The header's
//! metadata holds the format name, its version and an FNV-1a 64 checksum over all four, so a
//! truncated or corrupted file is refused with a message instead of resuming from garbage.
//! Python can read the parameters with `safetensors.numpy.load_file`.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};

use crate::output::write_atomic;

/// Format name in the header.
const FORMAT: &str = "isorl-checkpoint";
/// Format version; bump on incompatible changes.
const VERSION: &str = "1";

/// Everything besides the big arrays.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointState {
    /// `pqn` or `ppo`.
    pub agent: String,
    /// The environment id the run trained on (empty in checkpoints of isorl before 0.1.1,
    /// which did not record it).
    #[serde(default)]
    pub env_id: String,
    /// Agent counters.
    pub counters: isorl_agents::pqn::Counters,
    /// Optimizer updates taken.
    pub optimizer_step: u64,
    /// Names and shapes of the parameters, in order.
    pub layout: Vec<(String, Vec<usize>)>,
    /// The training vector env's state.
    pub env: serde_json::Value,
    /// The runner's state (log accumulators, output file lengths).
    pub runner: serde_json::Value,
    /// Agent-specific state: PPO's observation / reward normalisers; `null` for PQN.
    #[serde(default)]
    pub agent_state: serde_json::Value,
}

/// A loaded or to-be-written checkpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    /// Flat parameters.
    pub params: Vec<f32>,
    /// Optimizer first moments.
    pub m: Vec<f32>,
    /// Optimizer second moments.
    pub v: Vec<f32>,
    /// The rest.
    pub state: CheckpointState,
}

/// FNV-1a, 64 bit, over several byte strings (each length-prefixed so boundaries count).
fn checksum(parts: &[&[u8]]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for part in parts {
        for &b in (part.len() as u64).to_le_bytes().iter().chain(part.iter()) {
            h ^= b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    h
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Writes `checkpoint` to `path` atomically (a temporary file renamed into place).
pub fn save(path: &Path, checkpoint: &Checkpoint) -> Result<(), String> {
    let params = f32_bytes(&checkpoint.params);
    let m = f32_bytes(&checkpoint.m);
    let v = f32_bytes(&checkpoint.v);
    let state = serde_json::to_vec(&checkpoint.state).map_err(|e| e.to_string())?;
    let sum = checksum(&[&params, &m, &v, &state]);
    let view =
        |dtype, shape, data| TensorView::new(dtype, shape, data).map_err(|e| format!("{e:?}"));
    let tensors = vec![
        (
            "optimizer.m",
            view(Dtype::F32, vec![checkpoint.m.len()], &m)?,
        ),
        (
            "optimizer.v",
            view(Dtype::F32, vec![checkpoint.v.len()], &v)?,
        ),
        (
            "params",
            view(Dtype::F32, vec![checkpoint.params.len()], &params)?,
        ),
        ("state", view(Dtype::U8, vec![state.len()], &state)?),
    ];
    let metadata: HashMap<String, String> = [
        ("format".to_string(), FORMAT.to_string()),
        ("version".to_string(), VERSION.to_string()),
        ("checksum".to_string(), format!("{sum:016x}")),
    ]
    .into();
    let bytes = safetensors::serialize(tensors, Some(metadata)).map_err(|e| format!("{e:?}"))?;
    write_atomic(path, &bytes)
        .map_err(|e| format!("cannot write checkpoint {}: {e}", path.display()))
}

/// Reads and verifies a checkpoint; every failure names the file and what is wrong.
pub fn load(path: &Path) -> Result<Checkpoint, String> {
    let bad = |why: String| {
        crate::output::printable(&format!(
            "checkpoint {} is unusable: {why}. Resume from an older checkpoint by deleting this one, \
             or start the run again",
            path.display()
        ))
    };
    let bytes = std::fs::read(path)
        .map_err(|e| format!("cannot read checkpoint {}: {e}", path.display()))?;
    // Truncation first: the header's length, then its data offsets, say how long the file
    // must be.
    if bytes.len() >= 8 {
        let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
        if n < 100_000_000 && bytes.len() < 8 + n {
            return Err(bad(format!(
                "truncated: its header declares {} bytes of header, the file has {} bytes",
                n,
                bytes.len()
            )));
        }
    }
    let (_, meta) = SafeTensors::read_metadata(&bytes).map_err(|e| match e {
        safetensors::SafeTensorError::MetadataIncompleteBuffer => bad(format!(
            "truncated: the file ends ({} bytes) before the data its header declares",
            bytes.len()
        )),
        e => bad(format!("not a complete safetensors file ({e:?})")),
    })?;
    let info = meta.metadata().clone().unwrap_or_default();
    if info.get("format").map(String::as_str) != Some(FORMAT) {
        return Err(bad(
            "it is not an isorl checkpoint (no `format: isorl-checkpoint` in its header)".into(),
        ));
    }
    if info.get("version").map(String::as_str) != Some(VERSION) {
        return Err(bad(format!(
            "format version {:?}, this isorl reads version {VERSION}",
            info.get("version")
        )));
    }
    let st = SafeTensors::deserialize(&bytes)
        .map_err(|e| bad(format!("truncated or malformed ({e:?})")))?;
    let raw = |name: &str, dtype: Dtype| -> Result<&[u8], String> {
        let t = st
            .tensor(name)
            .map_err(|_| bad(format!("tensor `{name}` is missing")))?;
        if t.dtype() != dtype {
            return Err(bad(format!("tensor `{name}` has dtype {:?}", t.dtype())));
        }
        Ok(t.data())
    };
    let (p, m, v, s) = (
        raw("params", Dtype::F32)?,
        raw("optimizer.m", Dtype::F32)?,
        raw("optimizer.v", Dtype::F32)?,
        raw("state", Dtype::U8)?,
    );
    let expected = info.get("checksum").cloned().unwrap_or_default();
    let actual = format!("{:016x}", checksum(&[p, m, v, s]));
    if expected != actual {
        return Err(bad(format!(
            "checksum mismatch (header {expected}, contents {actual}): the file is corrupted"
        )));
    }
    let floats = |b: &[u8]| -> Vec<f32> {
        b.chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    };
    let state: CheckpointState =
        serde_json::from_slice(s).map_err(|e| bad(format!("its state does not parse: {e}")))?;
    Ok(Checkpoint {
        params: floats(p),
        m: floats(m),
        v: floats(v),
        state,
    })
}

/// `checkpoints/ckpt-<iteration>.safetensors`, zero-padded so names sort by iteration.
pub fn path_for(dir: &Path, iteration: u64) -> PathBuf {
    dir.join(format!("ckpt-{iteration:010}.safetensors"))
}

/// The checkpoints in `dir`, oldest first.
pub fn list(dir: &Path) -> Vec<PathBuf> {
    let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("ckpt-") && n.ends_with(".safetensors"))
        })
        .collect();
    found.sort();
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Checkpoint {
        Checkpoint {
            params: vec![1.0, -2.5, 3.25],
            m: vec![0.1, 0.2, 0.3],
            v: vec![0.01, 0.02, 0.03],
            state: CheckpointState {
                agent: "pqn".into(),
                env_id: "CartPole-v1".into(),
                counters: Default::default(),
                optimizer_step: 4,
                layout: vec![("w".into(), vec![3])],
                env: serde_json::json!({"x": [1, 2]}),
                runner: serde_json::json!({}),
                agent_state: serde_json::Value::Null,
            },
        }
    }

    #[test]
    fn a_checkpoint_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.safetensors");
        save(&path, &sample()).unwrap();
        assert_eq!(load(&path).unwrap(), sample());
    }

    #[test]
    fn truncated_corrupted_and_foreign_files_are_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.safetensors");
        save(&path, &sample()).unwrap();
        let bytes = std::fs::read(&path).unwrap();

        std::fs::write(&path, &bytes[..bytes.len() - 5]).unwrap();
        let err = load(&path).unwrap_err();
        assert!(
            err.contains("c.safetensors") && err.contains("truncated"),
            "{err}"
        );

        let mut flipped = bytes.clone();
        let at = flipped.len() - 20; // inside the state JSON
        flipped[at] ^= 0x01;
        std::fs::write(&path, &flipped).unwrap();
        let err = load(&path).unwrap_err();
        assert!(err.contains("checksum mismatch"), "{err}");

        std::fs::write(&path, b"hello").unwrap();
        let err = load(&path).unwrap_err();
        assert!(err.contains("not a complete safetensors file"), "{err}");

        let other = safetensors::serialize(
            vec![(
                "x",
                TensorView::new(Dtype::F32, vec![1], &[0, 0, 0, 0]).unwrap(),
            )],
            None,
        )
        .unwrap();
        std::fs::write(&path, other).unwrap();
        let err = load(&path).unwrap_err();
        assert!(err.contains("not an isorl checkpoint"), "{err}");

        let err = load(&dir.path().join("missing.safetensors")).unwrap_err();
        assert!(
            err.contains("cannot read checkpoint") && err.contains("missing.safetensors"),
            "{err}"
        );
    }
}
