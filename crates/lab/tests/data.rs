//! The dataset loaders on files the tests write themselves (each format, gzipped or not,
//! truncated, foreign), and on the real Fashion-MNIST files against numpy's reading of them.

#[path = "../../envs/tests/oracle.rs"]
mod oracle;

use std::io::Write;
use std::path::Path;

use isorl_lab::data::{self, DataError, DatasetKind, FASHION_MNIST_DIR};

fn idx(dims: &[u32], data: &[u8]) -> Vec<u8> {
    let mut b = vec![0, 0, 8, dims.len() as u8];
    for d in dims {
        b.extend_from_slice(&d.to_be_bytes());
    }
    b.extend_from_slice(data);
    b
}

fn gz(bytes: &[u8]) -> Vec<u8> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    e.write_all(bytes).unwrap();
    e.finish().unwrap()
}

/// A tiny Fashion-MNIST-shaped folder: `n` images of 3×2 pixels.
fn write_fashion(dir: &Path, n: usize, gzipped: bool) {
    for (prefix, offset) in [("train", 0u8), ("t10k", 100)] {
        let pixels: Vec<u8> = (0..n * 6).map(|i| (i as u8).wrapping_add(offset)).collect();
        let labels: Vec<u8> = (0..n).map(|i| (i % 10) as u8).collect();
        let files = [
            (
                format!("{prefix}-images-idx3-ubyte"),
                idx(&[n as u32, 3, 2], &pixels),
            ),
            (
                format!("{prefix}-labels-idx1-ubyte"),
                idx(&[n as u32], &labels),
            ),
        ];
        for (name, bytes) in files {
            if gzipped {
                std::fs::write(dir.join(format!("{name}.gz")), gz(&bytes)).unwrap();
            } else {
                std::fs::write(dir.join(name), bytes).unwrap();
            }
        }
    }
}

#[test]
fn fashion_mnist_idx_files_load_plain_and_gzipped() {
    for gzipped in [false, true] {
        let dir = tempfile::tempdir().unwrap();
        write_fashion(dir.path(), 7, gzipped);
        let d = data::load(DatasetKind::FashionMnist, Some(dir.path())).unwrap();
        assert_eq!(d.train.len(), 7);
        assert_eq!(d.test.len(), 7);
        assert_eq!(
            (
                d.train.shape.height,
                d.train.shape.width,
                d.train.shape.channels
            ),
            (3, 2, 1)
        );
        assert_eq!(d.train.image(1), &[6, 7, 8, 9, 10, 11]);
        assert_eq!(d.test.image(0), &[100, 101, 102, 103, 104, 105]);
        assert_eq!(d.train.labels, vec![0, 1, 2, 3, 4, 5, 6]);
    }
}

#[test]
fn truncated_wrong_magic_and_missing_idx_files_are_named() {
    let dir = tempfile::tempdir().unwrap();
    write_fashion(dir.path(), 5, false);
    let images = dir.path().join("train-images-idx3-ubyte");
    let good = std::fs::read(&images).unwrap();

    std::fs::write(&images, &good[..good.len() - 3]).unwrap();
    let e = data::load(DatasetKind::FashionMnist, Some(dir.path())).unwrap_err();
    assert!(
        matches!(e, DataError::Size { expected, found, .. } if expected == good.len() && found == good.len() - 3),
        "{e}"
    );
    assert!(e.to_string().contains("train-images-idx3-ubyte"), "{e}");

    let mut foreign = good.clone();
    foreign[3] = 1; // an IDX1 header on an image file
    std::fs::write(&images, &foreign).unwrap();
    let e = data::load(DatasetKind::FashionMnist, Some(dir.path())).unwrap_err();
    assert!(matches!(e, DataError::Format { .. }), "{e}");
    assert!(e.to_string().contains("magic number 00000801"), "{e}");

    std::fs::write(&images, b"GIF89a").unwrap();
    assert!(matches!(
        data::load(DatasetKind::FashionMnist, Some(dir.path())).unwrap_err(),
        DataError::Format { .. }
    ));

    // A gzip stream cut short.
    std::fs::remove_file(&images).unwrap();
    let zipped = gz(&good);
    std::fs::write(
        dir.path().join("train-images-idx3-ubyte.gz"),
        &zipped[..zipped.len() / 2],
    )
    .unwrap();
    let e = data::load(DatasetKind::FashionMnist, Some(dir.path())).unwrap_err();
    assert!(matches!(e, DataError::Read { .. }), "{e}");
    assert!(e.to_string().contains("train-images-idx3-ubyte.gz"), "{e}");

    let empty = tempfile::tempdir().unwrap();
    let e = data::load(DatasetKind::FashionMnist, Some(empty.path())).unwrap_err();
    assert!(matches!(e, DataError::Missing { .. }), "{e}");
    assert!(e.to_string().contains("train-images-idx3-ubyte"), "{e}");
    assert!(
        e.to_string().contains("dataset-fashion-mnist"),
        "the hint says how to get it: {e}"
    );
}

#[test]
fn an_idx_header_whose_sizes_overflow_is_refused_not_wrapped() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("train-images-idx3-ubyte");
    // 2²² · 2²² · 2²⁰ = 2⁶⁴ wraps to 0 in unchecked arithmetic, which a header-only file
    // would then match.
    std::fs::write(&path, idx(&[1 << 22, 1 << 22, 1 << 20], &[])).unwrap();
    let e = data::read_idx_images(&path).unwrap_err();
    assert!(
        e.to_string().contains("overflows") && e.to_string().contains("train-images-idx3-ubyte"),
        "{e}"
    );
}

#[test]
fn a_gzip_bomb_is_refused_by_its_unpacked_size() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("train-labels-idx1-ubyte.gz");
    // 1.1 GiB of zeros packs into about a megabyte.
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
    let zeros = vec![0u8; 1 << 20];
    for _ in 0..1100 {
        e.write_all(&zeros).unwrap();
    }
    std::fs::write(&path, e.finish().unwrap()).unwrap();
    let err = data::read_idx_labels(&path).unwrap_err().to_string();
    assert!(err.contains("unpacks to more than"), "{err}");
}

#[test]
fn images_and_labels_of_different_counts_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    write_fashion(dir.path(), 5, false);
    std::fs::write(
        dir.path().join("t10k-labels-idx1-ubyte"),
        idx(&[4], &[0, 1, 2, 3]),
    )
    .unwrap();
    let e = data::load(DatasetKind::FashionMnist, Some(dir.path())).unwrap_err();
    assert!(
        e.to_string().contains("t10k images (5) and labels (4)"),
        "{e}"
    );
}

/// A CIFAR-10 record: label, then the red, green and blue planes.
fn cifar_record(label: u8, seed: u8) -> Vec<u8> {
    let mut r = vec![label];
    for c in 0..3u8 {
        r.extend((0..1024u32).map(|p| (p as u8).wrapping_mul(3).wrapping_add(c * 50 + seed)));
    }
    r
}

fn write_cifar(dir: &Path, per_file: usize) {
    for name in [
        "data_batch_1",
        "data_batch_2",
        "data_batch_3",
        "data_batch_4",
        "data_batch_5",
        "test_batch",
    ] {
        let bytes: Vec<u8> = (0..per_file)
            .flat_map(|i| cifar_record((i % 10) as u8, i as u8))
            .collect();
        std::fs::write(dir.join(format!("{name}.bin")), bytes).unwrap();
    }
}

#[test]
fn cifar10_batches_load_as_hwc_images() {
    let dir = tempfile::tempdir().unwrap();
    write_cifar(dir.path(), 3);
    let d = data::load(DatasetKind::Cifar10, Some(dir.path())).unwrap();
    assert_eq!(d.train.len(), 15);
    assert_eq!(d.test.len(), 3);
    let img = d.train.image(2);
    // Pixel p, channel c sits at p·3 + c and came from plane c.
    for p in [0usize, 1, 500, 1023] {
        for c in 0..3 {
            assert_eq!(
                img[p * 3 + c],
                (p as u8).wrapping_mul(3).wrapping_add(c as u8 * 50 + 2)
            );
        }
    }
    assert_eq!(d.train.labels[..3], [0, 1, 2]);
}

#[test]
fn truncated_and_foreign_cifar_files_are_named() {
    let dir = tempfile::tempdir().unwrap();
    write_cifar(dir.path(), 2);
    let f = dir.path().join("data_batch_3.bin");
    let good = std::fs::read(&f).unwrap();
    std::fs::write(&f, &good[..good.len() - 1]).unwrap();
    let e = data::load(DatasetKind::Cifar10, Some(dir.path())).unwrap_err();
    assert!(matches!(e, DataError::Size { .. }), "{e}");
    assert!(e.to_string().contains("data_batch_3.bin"), "{e}");

    let mut bad = good.clone();
    bad[3073] = 200; // the second record's label
    std::fs::write(&f, &bad).unwrap();
    let e = data::load(DatasetKind::Cifar10, Some(dir.path())).unwrap_err();
    assert!(e.to_string().contains("label 200 in record 1"), "{e}");

    std::fs::remove_file(dir.path().join("test_batch.bin")).unwrap();
    std::fs::write(&f, &good).unwrap();
    let e = data::load(DatasetKind::Cifar10, Some(dir.path())).unwrap_err();
    assert!(
        matches!(e, DataError::Missing { .. }) && e.to_string().contains("test_batch.bin"),
        "{e}"
    );

    let e = data::load(DatasetKind::Cifar10, None).unwrap_err();
    assert!(
        e.to_string().contains("cifar-10-binary.tar.gz"),
        "says where to get it: {e}"
    );
}

/// The real Debian files (CI installs `dataset-fashion-mnist`), read by numpy as the oracle.
#[test]
fn the_installed_fashion_mnist_agrees_with_numpy() {
    let dir = Path::new(FASHION_MNIST_DIR);
    if !dir.join("train-images-idx3-ubyte.gz").exists()
        && !dir.join("train-images-idx3-ubyte").exists()
    {
        panic!(
            "loader test not run: {FASHION_MNIST_DIR} is not installed; run \
             `sudo apt-get install dataset-fashion-mnist` (scripts/test does it when root)"
        );
    }
    let d = data::load(DatasetKind::FashionMnist, None).unwrap();
    assert_eq!((d.train.len(), d.test.len()), (60_000, 10_000));
    let py = oracle::python_with("numpy");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/oracle/idx_read.py");
    let out = oracle::run_json(&py, script, &serde_json::json!({"dir": dir}));
    for (prefix, set) in [("train", &d.train), ("t10k", &d.test)] {
        let o = &out[prefix];
        assert_eq!(o["shape"], serde_json::json!([set.len(), 28, 28]));
        let mut counts = [0u64; 10];
        set.labels.iter().for_each(|&l| counts[l as usize] += 1);
        assert_eq!(o["label_counts"], serde_json::json!(counts));
        let sums: Vec<u64> = (0..100)
            .map(|i| set.image(i).iter().map(|&b| b as u64).sum())
            .collect();
        assert_eq!(o["first_sums"], serde_json::json!(sums));
        assert_eq!(
            o["last_label"],
            serde_json::json!(set.labels[set.len() - 1])
        );
    }
}
