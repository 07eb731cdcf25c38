//! Checkpoints: one safetensors file per checkpoint, written atomically.
//!
//! Tensors: `params` (flat f32, in the network's parameter order), one `optimizer/<name>` per
//! tensor of the optimizer's state (named `<parameter>/<role>`, e.g.
//! `optimizer/trunk.layers.0.weight/m`, with its own shape) and `state` (UTF-8 JSON as U8:
//! counters, optimizer step, the vector env's whole state, the runner's log accumulators and
//! file lengths, the parameter layout). The header's metadata holds the format name, its
//! version and an FNV-1a 64 checksum over all of them, so a truncated or corrupted file is
//! refused with a message instead of resuming from garbage. Python can read every tensor with
//! `safetensors.numpy.load_file`.
//!
//! Version 1 (isorl before the named optimizer state) stored Adam's moments as two flat
//! tensors, `optimizer.m` and `optimizer.v`; such a checkpoint is still loaded, its moments
//! split by the parameter layout it records into `<parameter>/m` and `<parameter>/v`.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use isorl_agents::optim::StateTensor;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};

use crate::output::write_atomic;

/// Format name in the header.
const FORMAT: &str = "isorl-checkpoint";
/// Format version; bump on incompatible changes.
const VERSION: &str = "2";
/// The version before the named optimizer state (still read).
const VERSION_FLAT_MOMENTS: &str = "1";
/// Prefix of the optimizer's tensors.
const OPTIMIZER_PREFIX: &str = "optimizer/";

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
    /// The optimizer's state tensors (its step is in `state.optimizer_step`).
    pub optimizer: Vec<StateTensor>,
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
    let state = serde_json::to_vec(&checkpoint.state).map_err(|e| e.to_string())?;
    let mut optimizer: Vec<(String, &[usize], Vec<u8>)> = checkpoint
        .optimizer
        .iter()
        .map(|t| {
            (
                format!("{OPTIMIZER_PREFIX}{}", t.name),
                &t.shape[..],
                f32_bytes(&t.data),
            )
        })
        .collect();
    optimizer.sort_by(|a, b| a.0.cmp(&b.0));
    let mut parts: Vec<&[u8]> = vec![&params, &state];
    for (name, _, data) in &optimizer {
        parts.push(name.as_bytes());
        parts.push(data);
    }
    let sum = checksum(&parts);
    let view =
        |dtype, shape, data| TensorView::new(dtype, shape, data).map_err(|e| format!("{e:?}"));
    let mut tensors = vec![
        (
            "params".to_string(),
            view(Dtype::F32, vec![checkpoint.params.len()], &params)?,
        ),
        (
            "state".to_string(),
            view(Dtype::U8, vec![state.len()], &state)?,
        ),
    ];
    for (name, shape, data) in &optimizer {
        tensors.push((name.clone(), view(Dtype::F32, shape.to_vec(), data)?));
    }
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
    let version = info.get("version").map(String::as_str);
    if version != Some(VERSION) && version != Some(VERSION_FLAT_MOMENTS) {
        return Err(bad(format!(
            "format version {version:?}, this isorl reads versions {VERSION_FLAT_MOMENTS} and {VERSION}"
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
    let floats = |b: &[u8]| -> Vec<f32> {
        b.chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    };
    let (p, s) = (raw("params", Dtype::F32)?, raw("state", Dtype::U8)?);
    let expected = info.get("checksum").cloned().unwrap_or_default();
    let verify = |parts: &[&[u8]]| {
        let actual = format!("{:016x}", checksum(parts));
        if expected == actual {
            Ok(())
        } else {
            Err(bad(format!(
                "checksum mismatch (header {expected}, contents {actual}): the file is corrupted"
            )))
        }
    };
    let parse = |s: &[u8]| -> Result<CheckpointState, String> {
        serde_json::from_slice(s).map_err(|e| bad(format!("its state does not parse: {e}")))
    };
    if version == Some(VERSION_FLAT_MOMENTS) {
        let (m, v) = (
            raw("optimizer.m", Dtype::F32)?,
            raw("optimizer.v", Dtype::F32)?,
        );
        verify(&[p, m, v, s])?;
        let state = parse(s)?;
        let optimizer = split_flat_moments(&state.layout, &floats(m), &floats(v)).map_err(bad)?;
        return Ok(Checkpoint {
            params: floats(p),
            optimizer,
            state,
        });
    }
    let mut names: Vec<&str> = st
        .names()
        .into_iter()
        .filter(|n| n.starts_with(OPTIMIZER_PREFIX))
        .collect();
    names.sort_unstable();
    let mut parts: Vec<&[u8]> = vec![p, s];
    let mut optimizer = Vec::with_capacity(names.len());
    for name in names {
        let data = raw(name, Dtype::F32)?;
        parts.push(name.as_bytes());
        parts.push(data);
        let shape = st
            .tensor(name)
            .map(|t| t.shape().to_vec())
            .unwrap_or_default();
        optimizer.push(StateTensor {
            name: name[OPTIMIZER_PREFIX.len()..].to_string(),
            shape,
            data: floats(data),
        });
    }
    verify(&parts)?;
    Ok(Checkpoint {
        params: floats(p),
        optimizer,
        state: parse(s)?,
    })
}

/// A version-1 checkpoint's flat Adam moments as named tensors, split by its `layout`.
fn split_flat_moments(
    layout: &[(String, Vec<usize>)],
    m: &[f32],
    v: &[f32],
) -> Result<Vec<StateTensor>, String> {
    let total: usize = layout
        .iter()
        .map(|(_, shape)| shape.iter().product::<usize>())
        .sum();
    if m.len() != total || v.len() != total {
        return Err(format!(
            "its optimizer moments hold {} and {} values, its parameter layout {total}",
            m.len(),
            v.len()
        ));
    }
    let mut out = Vec::with_capacity(2 * layout.len());
    let mut at = 0;
    for (name, shape) in layout {
        let n: usize = shape.iter().product();
        for (role, flat) in [("m", m), ("v", v)] {
            out.push(StateTensor {
                name: format!("{name}/{role}"),
                shape: shape.clone(),
                data: flat[at..at + n].to_vec(),
            });
        }
        at += n;
    }
    Ok(out)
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
            optimizer: vec![
                StateTensor {
                    name: "w/m".into(),
                    shape: vec![3],
                    data: vec![0.1, 0.2, 0.3],
                },
                StateTensor {
                    name: "w/v".into(),
                    shape: vec![3],
                    data: vec![0.01, 0.02, 0.03],
                },
            ],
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

    /// A checkpoint of format version 1 (flat `optimizer.m` / `optimizer.v`) is loaded, its
    /// moments split into named tensors by the layout it records.
    #[test]
    fn a_version_1_checkpoint_loads_with_its_moments_named() {
        let mut state = sample().state;
        state.layout = vec![("w".into(), vec![2]), ("b".into(), vec![1])];
        let bytes = |v: &[f32]| f32_bytes(v);
        let (p, m, v) = (
            bytes(&[1.0, -2.5, 3.25]),
            bytes(&[0.1, 0.2, 0.3]),
            bytes(&[0.01, 0.02, 0.03]),
        );
        let s = serde_json::to_vec(&state).unwrap();
        let sum = checksum(&[&p, &m, &v, &s]);
        let view = |shape, data| TensorView::new(Dtype::F32, shape, data).unwrap();
        let file = safetensors::serialize(
            vec![
                ("optimizer.m", view(vec![3], &m)),
                ("optimizer.v", view(vec![3], &v)),
                ("params", view(vec![3], &p)),
                (
                    "state",
                    TensorView::new(Dtype::U8, vec![s.len()], &s).unwrap(),
                ),
            ],
            Some(
                [
                    ("format".to_string(), FORMAT.to_string()),
                    ("version".to_string(), "1".to_string()),
                    ("checksum".to_string(), format!("{sum:016x}")),
                ]
                .into(),
            ),
        )
        .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("old.safetensors");
        std::fs::write(&path, file).unwrap();
        let ck = load(&path).unwrap();
        let named: Vec<(&str, &[f32])> = ck
            .optimizer
            .iter()
            .map(|t| (t.name.as_str(), &t.data[..]))
            .collect();
        assert_eq!(
            named,
            [
                ("w/m", &[0.1f32, 0.2][..]),
                ("w/v", &[0.01, 0.02][..]),
                ("b/m", &[0.3][..]),
                ("b/v", &[0.03][..]),
            ]
        );
        assert_eq!(ck.params, [1.0, -2.5, 3.25]);
    }
}
