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
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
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

/// What a base input is, for the mutator.
#[derive(Clone, Copy, PartialEq)]
enum Kind {
    Binary,
    Text,
    /// JSON: most mutants edit the parsed tree (values at the edges of their types, arrays
    /// shortened, lengthened or emptied), so they get past the parser.
    Json,
}

fn edge_value(rng: &mut Xoshiro256PlusPlus) -> serde_json::Value {
    use serde_json::json;
    match rng.random_range(0..12) {
        0 => json!(0),
        1 => json!(-1),
        2 => json!(1_000_000_000u64),
        3 => json!(u64::MAX),
        4 => json!(i64::MIN),
        5 => json!(1e308),
        6 => json!(-1e308),
        7 => serde_json::Value::Null,
        8 => json!(""),
        9 => json!([]),
        10 => json!(rng.random_range(-100..100)),
        _ => json!(rng.random::<f64>() * 1e6 - 5e5),
    }
}

/// Edits one random node of `v` (depth-first, choosing children at random).
fn mutate_tree(v: &mut serde_json::Value, rng: &mut Xoshiro256PlusPlus) {
    use serde_json::Value;
    match v {
        Value::Array(items) if !items.is_empty() && rng.random_range(0..4) != 0 => {
            match rng.random_range(0..6) {
                0 => {
                    let i = rng.random_range(0..items.len());
                    items.remove(i);
                }
                1 => {
                    let i = rng.random_range(0..items.len());
                    let copy = items[i].clone();
                    items.insert(i, copy);
                }
                2 => items.clear(),
                _ => {
                    let i = rng.random_range(0..items.len());
                    mutate_tree(&mut items[i], rng);
                }
            }
        }
        Value::Object(map) if !map.is_empty() && rng.random_range(0..6) != 0 => {
            let keys: Vec<String> = map.keys().cloned().collect();
            let k = &keys[rng.random_range(0..keys.len())];
            if rng.random_range(0..8) == 0 {
                map.remove(k);
            } else {
                mutate_tree(map.get_mut(k).unwrap(), rng);
            }
        }
        other => *other = edge_value(rng),
    }
}

fn mutate(base: &[u8], rng: &mut Xoshiro256PlusPlus, kind: Kind) -> Vec<u8> {
    if kind == Kind::Json && rng.random_range(0..10) < 8 {
        let mut v: serde_json::Value = serde_json::from_slice(base).expect("a JSON base");
        for _ in 0..1 + rng.random_range(0..3) {
            mutate_tree(&mut v, rng);
        }
        return v.to_string().into_bytes();
    }
    let text = kind != Kind::Binary;
    let mut b = base.to_vec();
    let edits = 1 + rng.random_range(0..4);
    for _ in 0..edits {
        let len = b.len();
        let at = if len == 0 {
            0
        } else {
            rng.random_range(0..len)
        };
        match rng.random_range(0..9) {
            0 if len > 0 => b[at] ^= 1 << rng.random_range(0..8),
            1 if len > 0 => {
                b[at] = [0u8, 0xff, 0x7f, 0x80, b'9', b'-', b'.'][rng.random_range(0..7)]
            }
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
                let bytes = if rng.random() {
                    v.to_le_bytes()
                } else {
                    v.to_be_bytes()
                };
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
    kind: Kind,
    mut read: impl FnMut(&[u8]) -> Result<(), String>,
) -> Tally {
    // The base itself is accepted: mutants start from a file that gets all the way in.
    read(base).unwrap_or_else(|e| panic!("{name}: the unmutated base is refused: {e}"));
    let mut tally = Tally::default();
    let seed = base_seed()
        ^ name
            .bytes()
            .fold(0u64, |h, c| h.wrapping_mul(31) ^ c as u64);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let started = Instant::now();
    let watchdog = Watchdog::start(name);
    for case in 0..cases() {
        let input = mutate(base, &mut rng, kind);
        let t0 = Instant::now();
        watchdog.case(case);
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

/// Ends the process, naming the reader and the case, when one case runs past a minute: a
/// hang must fail the test run, not stall it.
struct Watchdog {
    state: Arc<WatchState>,
}

/// The case running and since when, and the flag that stops the watching thread.
type WatchState = (Mutex<Option<(u64, Instant)>>, AtomicBool);

impl Watchdog {
    fn start(name: &str) -> Self {
        let state: Arc<WatchState> = Arc::new((Mutex::new(None), AtomicBool::new(false)));
        let watched = state.clone();
        let name = name.to_string();
        std::thread::spawn(move || {
            while !watched.1.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(200));
                if let Some((case, since)) = *watched.0.lock().unwrap() {
                    if since.elapsed() > Duration::from_secs(60) {
                        eprintln!("fuzz {name}: case {case} has run for a minute: a hang");
                        std::process::abort();
                    }
                }
            }
        });
        Self { state }
    }

    fn case(&self, case: u64) {
        *self.state.0.lock().unwrap() = Some((case, Instant::now()));
    }
}

impl Drop for Watchdog {
    fn drop(&mut self) {
        self.state.1.store(true, Ordering::Relaxed);
    }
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
    while !(10 + header.len() + 1).is_multiple_of(64) {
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
    let t = fuzz("npy", &npy_base(), Kind::Binary, |b| {
        parse_matrix(path, b, 2)
            .map(drop)
            .map_err(|e| e.to_string())
    });
    assert!(t.refused > 0 && t.accepted > 0, "{t:?}");
}

#[test]
fn the_csv_reader_survives_mutants() {
    let base = b"a,b,c\n1.5,-2,3e-3\n0.25,4,5\n6,7.5,-8\n".to_vec();
    let path = Path::new("fuzz.csv");
    let t = fuzz("csv", &base, Kind::Text, |b| {
        parse_matrix(path, b, 2)
            .map(drop)
            .map_err(|e| e.to_string())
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
        Kind::Binary,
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
        Kind::Binary,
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
        Kind::Binary,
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
        Kind::Binary,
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
        Kind::Text,
        via_file(&path, |p| {
            resolve(ConfigSource::File(p), &Overrides::default()).map(drop)
        }),
    );
    assert!(t.refused > 0 && t.accepted > 0, "{t:?}");
}

#[test]
fn the_checkpoint_reader_survives_mutants() {
    use isorl_agents::optim::StateTensor;
    use isorl_lab::train::checkpoint::{self, Checkpoint, CheckpointState};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ckpt.safetensors");
    let ckpt = Checkpoint {
        params: (0..40).map(|i| i as f32 * 0.5).collect(),
        optimizer: vec![
            StateTensor {
                name: "w/m".into(),
                shape: vec![8, 5],
                data: vec![0.125; 40],
            },
            StateTensor {
                name: "w/v".into(),
                shape: vec![8, 5],
                data: vec![0.25; 40],
            },
        ],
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
        Kind::Binary,
        via_file(&path, |p| checkpoint::load(p).map(drop)),
    );
    assert!(t.refused > 0, "{t:?}");
}

/// The lengths a checkpoint records for the metrics files, mutated, through the resume's
/// reopen: whatever they say, no file grows, nothing outside the run folder is touched.
#[test]
fn the_resume_reopen_survives_mutated_recorded_lengths() {
    use isorl_lab::train::metrics::{FileLengths, MetricsSink};
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    std::fs::create_dir(&run).unwrap();
    let victim = tmp.path().join("victim.txt");
    let events = "events.out.tfevents.1.isorl";
    let files: [(&str, &[u8]); 3] = [
        ("metrics.csv", b"step,iteration\n1,2\n3,4\n"),
        ("metrics.jsonl", b"{\"step\":1}\n{\"step\":3}\n"),
        (events, b"0123456789abcdef"),
    ];
    let base =
        serde_json::json!({"csv": 19, "jsonl": 11, "events_file": events, "events": 8}).to_string();
    let t = fuzz("reopen", base.as_bytes(), Kind::Json, |bytes| {
        for (name, content) in files {
            std::fs::write(run.join(name), content).unwrap();
        }
        std::fs::write(&victim, b"precious").unwrap();
        let lengths: FileLengths = serde_json::from_slice(bytes).map_err(|e| e.to_string())?;
        let result = MetricsSink::reopen(&run, &lengths).map(drop);
        for (name, content) in files {
            let len = std::fs::metadata(run.join(name)).unwrap().len();
            assert!(len <= content.len() as u64, "{name} grew to {len}");
        }
        assert_eq!(std::fs::read(&victim).unwrap(), b"precious");
        let entries = std::fs::read_dir(tmp.path()).unwrap().count();
        assert_eq!(entries, 2, "a file was made beside the run folder");
        result
    });
    assert!(t.refused > 0 && t.accepted > 0, "{t:?}");
}

/// The environments' state a checkpoint holds, mutated, through `load_state` and then 20
/// steps: a state that loads must also step without a panic (MinAtar games index their
/// grids with positions from the state).
#[test]
fn the_env_state_loader_survives_mutants() {
    use isorl_envs::{make_vec, Actions};
    let atari = isorl_envs::atari::AtariOptions::default();
    for id in [
        "CartPole-v1",
        "Acrobot-v1",
        "Breakout-MinAtar",
        "MinAtar/SpaceInvaders",
        "Seaquest-MinAtar",
        "Asterix-MinAtar",
        "Freeway-MinAtar",
    ] {
        let mut env = make_vec(id, 2, &atari).unwrap();
        env.reset(3);
        let n = match env.action_space() {
            isorl_envs::Space::Discrete(n) => n as u32,
            other => panic!("{id}: {other:?}"),
        };
        for k in 0..5 {
            env.step(Actions::Discrete(&[k % n, (k + 1) % n])).unwrap();
        }
        let base = env.save_state().to_string();
        let name = format!("env-state {id}");
        fuzz(&name, base.as_bytes(), Kind::Json, |bytes| {
            let state: serde_json::Value =
                serde_json::from_slice(bytes).map_err(|e| e.to_string())?;
            let mut fresh = make_vec(id, 2, &atari).unwrap();
            fresh.load_state(&state).map_err(|e| e.to_string())?;
            for k in 0..20 {
                fresh
                    .step(Actions::Discrete(&[k % n, (k + 2) % n]))
                    .map_err(|e| e.to_string())?;
            }
            Ok(())
        });
    }
}
