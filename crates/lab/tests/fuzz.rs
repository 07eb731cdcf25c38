//! A seeded mutation fuzzer over every reader of user files: `.npy` and `.csv` embeddings,
//! IDX image and label files, CIFAR-10 batches, TOML run configs and checkpoints.
//!
//! Each case takes a valid file, applies a few random mutations (bit flips, interesting
//! bytes, big integers written over the data, insertions, deletions, truncation, repeated
//! chunks; for text also numbers at the edges of their types) and reads it. The reader must
//! return `Ok` or an error — never panic — and its message must carry no raw control
//! characters. An allocation abort or a hang would end the process or the test's time.
//!
//! `cargo test` runs a few thousand cases per reader. The maintainers' longer run (figures in
//! docs/results/reliability.md):
//! `ISORL_FUZZ_CASES=100000 cargo test --release -p isorl-lab --test fuzz -- --nocapture`.
//! `ISORL_FUZZ_SEED` picks another sequence of mutants.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;
use std::time::{Duration, Instant};

use isorl_lab::matrix_file::parse_matrix;
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};

fn cases() -> u64 {
    std::env::var("ISORL_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2_000)
}

fn base_seed() -> u64 {
    std::env::var("ISORL_FUZZ_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0x5eed)
}

/// Byte strings that sit at the edges of what readers parse.
const TOKENS: &[&str] = &[
    "0",
    "-1",
    "nan",
    "inf",
    "-inf",
    "1e308",
    "5e307",
    "1e-320",
    "18446744073709551615",
    "9223372036854775808",
    "4611686018427387904",
    "4294967295",
    "(4611686018427387904, 4)",
    "(2, 9223372036854775808)",
    "()",
    "(,)",
    ",",
    "\"",
    "'",
    "[",
    "]]",
    "{",
    "=",
    "\n",
    "\r\n",
    "\u{feff}",
    "\u{1b}[2J",
    "\0",
    "..",
    "../victim.txt",
    "events_file",
    "true",
];

fn mutate(base: &[u8], rng: &mut Xoshiro256PlusPlus, text: bool) -> Vec<u8> {
    let mut b = base.to_vec();
    let edits = 1 + rng.random_range(0..4);
    for _ in 0..edits {
        let len = b.len();
        let at = if len == 0 { 0 } else { rng.random_range(0..len) };
        match rng.random_range(0..9) {
            0 if len > 0 => b[at] ^= 1 << rng.random_range(0..8),
            1 if len > 0 => b[at] = [0u8, 0xff, 0x7f, 0x80, b'9', b'-', b'.'][rng.random_range(0..7)],
            2 => {
                let v: u64 = [
                    u64::MAX,
                    1 << 62,
                    1 << 63,
                    u32::MAX as u64,
                    0,
                    1_000_000_000_000,
                    rng.random(),
                ][rng.random_range(0..7)];
                let bytes = if rng.random() { v.to_le_bytes() } else { v.to_be_bytes() };
                let n = [2usize, 4, 8][rng.random_range(0..3)];
                for (k, x) in bytes[..n].iter().enumerate() {
                    if at + k < b.len() {
                        b[at + k] = *x;
                    }
                }
            }
            3 => {
                let token = TOKENS[rng.random_range(0..TOKENS.len())];
                let insert: Vec<u8> = if text || rng.random() {
                    token.as_bytes().to_vec()
                } else {
                    (0..rng.random_range(1..16)).map(|_| rng.random()).collect()
                };
                b.splice(at..at, insert);
            }
            4 if len > 0 => {
                let end = (at + rng.random_range(1..64)).min(len);
                b.drain(at..end);
            }
            5 => b.truncate(at),
            6 if len > 0 => {
                let end = (at + rng.random_range(1..256)).min(len);
                let chunk = b[at..end].to_vec();
                let to = rng.random_range(0..=b.len());
                b.splice(to..to, chunk);
            }
            7 if text && len > 0 => {
                // Replace a number-looking run with a token.
                let end = (at..len)
                    .find(|&i| !(b[i].is_ascii_digit() || b[i] == b'.' || b[i] == b'e'))
                    .unwrap_or(len);
                let token = TOKENS[rng.random_range(0..13)];
                b.splice(at..end, token.bytes());
            }
            _ => {}
        }
    }
    b
}

/// What one reader did over its cases.
#[derive(Debug, Default)]
struct Tally {
    cases: u64,
    accepted: u64,
    refused: u64,
    slowest: Duration,
}

/// Runs `cases()` mutants of `base` through `read`; fails on a panic, a raw control byte in
/// an error, or a case slower than 10 s.
fn fuzz(
    name: &str,
    base: &[u8],
    text: bool,
    mut read: impl FnMut(&[u8]) -> Result<(), String>,
) -> Tally {
    // The base itself is accepted: mutants start from a file that gets all the way in.
    read(base).unwrap_or_else(|e| panic!("{name}: the unmutated base is refused: {e}"));
    let mut tally = Tally::default();
    let seed = base_seed() ^ name.bytes().fold(0u64, |h, c| h.wrapping_mul(31) ^ c as u64);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let started = Instant::now();
    for case in 0..cases() {
        let input = mutate(base, &mut rng, text);
        let t0 = Instant::now();
        let result = catch_unwind(AssertUnwindSafe(|| read(&input)));
        let dt = t0.elapsed();
        tally.slowest = tally.slowest.max(dt);
        tally.cases += 1;
        match result {
            Err(_) => panic!(
                "{name}: case {case} (seed {seed}) panicked on input {:?}",
                String::from_utf8_lossy(&input[..input.len().min(400)])
            ),
            Ok(Ok(())) => tally.accepted += 1,
            Ok(Err(message)) => {
                tally.refused += 1;
                assert!(
                    !message.chars().any(|c| c.is_control() && c != '\n'),
                    "{name}: case {case}: raw control characters in {message:?}"
                );
            }
        }
        assert!(
            dt < Duration::from_secs(10),
            "{name}: case {case} took {dt:?}"
        );
    }
    eprintln!(
        "fuzz {name}: {} cases in {:.1} s, {} accepted, {} refused, slowest {:.2} ms",
        tally.cases,
        started.elapsed().as_secs_f64(),
        tally.accepted,
        tally.refused,
        tally.slowest.as_secs_f64() * 1e3
    );
    tally
}

/// Writes `bytes` to `path` and runs `read` on the path.
fn via_file<'a>(
    path: &'a Path,
    read: impl Fn(&Path) -> Result<(), String> + 'a,
) -> impl FnMut(&[u8]) -> Result<(), String> + 'a {
    move |bytes| {
        std::fs::write(path, bytes).unwrap();
        read(path)
    }
}

fn npy_base() -> Vec<u8> {
    let mut header = "{'descr': '<f4', 'fortran_order': False, 'shape': (3, 4), }".to_string();
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend((header.len() as u16).to_le_bytes());
    out.extend(header.as_bytes());
    for i in 0..12 {
        out.extend((i as f32 * 0.25 - 1.0).to_le_bytes());
    }
    out
}

#[test]
fn the_npy_reader_survives_mutants() {
    let path = Path::new("fuzz.npy");
    let t = fuzz("npy", &npy_base(), false, |b| {
        parse_matrix(path, b, 2).map(drop).map_err(|e| e.to_string())
    });
    assert!(t.refused > 0 && t.accepted > 0, "{t:?}");
}

#[test]
fn the_csv_reader_survives_mutants() {
    let base = b"a,b,c\n1.5,-2,3e-3\n0.25,4,5\n6,7.5,-8\n".to_vec();
    let path = Path::new("fuzz.csv");
    let t = fuzz("csv", &base, true, |b| {
        parse_matrix(path, b, 2).map(drop).map_err(|e| e.to_string())
    });
    assert!(t.refused > 0 && t.accepted > 0, "{t:?}");
}

fn idx(magic: u8, sizes: &[u32]) -> Vec<u8> {
    let mut out = vec![0, 0, 8, magic];
    for s in sizes {
        out.extend(s.to_be_bytes());
    }
    let n: u32 = sizes.iter().product();
    out.extend((0..n).map(|i| (i * 7 % 256) as u8));
    out
}

#[test]
fn the_idx_readers_survive_mutants() {
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images-idx3-ubyte");
    fuzz(
        "idx3",
        &idx(3, &[3, 4, 5]),
        false,
        via_file(&images, |p| {
            isorl_lab::data::read_idx_images(p)
                .map(drop)
                .map_err(|e| e.to_string())
        }),
    );
    let labels = dir.path().join("labels-idx1-ubyte");
    fuzz(
        "idx1",
        &[0, 0, 8, 1, 0, 0, 0, 4, 1, 2, 3, 9],
        false,
        via_file(&labels, |p| {
            isorl_lab::data::read_idx_labels(p)
                .map(drop)
                .map_err(|e| e.to_string())
        }),
    );
    // Gzipped: the mutants hit the decompressor (and the size bound behind it).
    use std::io::Write;
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    gz.write_all(&idx(3, &[2, 8, 8])).unwrap();
    let gz = gz.finish().unwrap();
    let gz_path = dir.path().join("images-idx3-ubyte.gz");
    fuzz(
        "idx3.gz",
        &gz,
        false,
        via_file(&gz_path, |p| {
            isorl_lab::data::read_idx_images(p)
                .map(drop)
                .map_err(|e| e.to_string())
        }),
    );
}

#[test]
fn the_cifar_reader_survives_mutants() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("data_batch_1.bin");
    let mut base = Vec::new();
    for r in 0..2u8 {
        base.push(r + 3);
        base.extend((0..3072).map(|i| (i % 251) as u8));
    }
    fuzz(
        "cifar",
        &base,
        false,
        via_file(&path, |p| {
            isorl_lab::data::read_cifar_batch(p)
                .map(drop)
                .map_err(|e| e.to_string())
        }),
    );
}

#[test]
fn the_run_config_reader_survives_mutants() {
    use isorl_lab::train::{resolve, ConfigSource, Overrides};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.toml");
    let base = resolve(ConfigSource::Preset("pqn-minatar"), &Overrides::default())
        .unwrap()
        .to_toml();
    let t = fuzz(
        "config",
        base.as_bytes(),
        true,
        via_file(&path, |p| {
            resolve(ConfigSource::File(p), &Overrides::default()).map(drop)
        }),
    );
    assert!(t.refused > 0 && t.accepted > 0, "{t:?}");
}

#[test]
fn the_checkpoint_reader_survives_mutants() {
    use isorl_lab::train::checkpoint::{self, Checkpoint, CheckpointState};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ckpt.safetensors");
    let ckpt = Checkpoint {
        params: (0..40).map(|i| i as f32 * 0.5).collect(),
        m: vec![0.125; 40],
        v: vec![0.25; 40],
        state: CheckpointState {
            agent: "pqn".into(),
            env_id: "CartPole-v1".into(),
            counters: Default::default(),
            optimizer_step: 7,
            layout: vec![("w".into(), vec![8, 5])],
            env: serde_json::json!({"envs": [[1.0, 2.0], [3.0, 4.0]]}),
            runner: serde_json::json!({"files": {"csv": 10, "jsonl": 20,
                "events_file": "events.out.tfevents.1.isorl", "events": 30}}),
            agent_state: serde_json::Value::Null,
        },
    };
    checkpoint::save(&path, &ckpt).unwrap();
    let base = std::fs::read(&path).unwrap();
    let t = fuzz(
        "checkpoint",
        &base,
        false,
        via_file(&path, |p| checkpoint::load(p).map(drop)),
    );
    assert!(t.refused > 0, "{t:?}");
}
