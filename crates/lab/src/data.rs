//! Image datasets of the shuffled-label study: Fashion-MNIST (IDX files, gzipped or not) and
//! CIFAR-10 (its binary format). Every file is checked against its format before use: a
//! missing, truncated or foreign file is an error naming the file and what was expected.
//!
//! - Fashion-MNIST: `train-images-idx3-ubyte`, `train-labels-idx1-ubyte`, `t10k-images-idx3-ubyte`,
//!   `t10k-labels-idx1-ubyte`, each optionally `.gz`. Debian's package `dataset-fashion-mnist`
//!   installs them in [`FASHION_MNIST_DIR`], the default folder.
//! - CIFAR-10: `data_batch_1.bin` … `data_batch_5.bin` and `test_batch.bin` from
//!   `cifar-10-binary.tar.gz` (the folder it unpacks to is `cifar-10-batches-bin`); each
//!   record is a label byte and a 32×32×3 image stored plane by plane (R, G, B).
//!
//! Images are kept as bytes, HWC, and normalised when a batch is built.

use std::fmt;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use isorl_agents::classifier::ImageShape;

/// Where Debian's `dataset-fashion-mnist` puts the files.
pub const FASHION_MNIST_DIR: &str = "/usr/share/datasets/fashion-mnist";

/// What to tell a user who has no CIFAR-10 files.
pub const CIFAR10_HINT: &str = "download https://www.cs.toronto.edu/~kriz/cifar-10-binary.tar.gz, \
unpack it (tar xzf cifar-10-binary.tar.gz) and pass --data cifar-10-batches-bin";

/// What to tell a user who has no Fashion-MNIST files.
pub const FASHION_MNIST_HINT: &str = "install Debian's package (sudo apt-get install \
dataset-fashion-mnist) or pass --data to a folder with the four IDX files from \
https://github.com/zalandoresearch/fashion-mnist";

/// A data file problem, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// The file is not there.
    #[error("missing data file '{path}' ({hint})")]
    Missing { path: PathBuf, hint: &'static str },
    /// It could not be read or decompressed.
    #[error("cannot read '{path}': {reason}")]
    Read { path: PathBuf, reason: String },
    /// It does not start as its format does.
    #[error("'{path}' is not {expected}: {found}")]
    Format {
        path: PathBuf,
        expected: &'static str,
        found: String,
    },
    /// Shorter (or longer) than its header says.
    #[error("'{path}' is truncated or padded: expected {expected} bytes, found {found}")]
    Size {
        path: PathBuf,
        expected: usize,
        found: usize,
    },
    /// Files of one set that do not agree.
    #[error("{0}")]
    Mismatch(String),
}

/// The datasets the study knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum DatasetKind {
    #[serde(rename = "fashion-mnist")]
    FashionMnist,
    #[serde(rename = "cifar10")]
    Cifar10,
}

impl DatasetKind {
    /// Its name on the command line and in files.
    pub fn name(self) -> &'static str {
        match self {
            DatasetKind::FashionMnist => "fashion-mnist",
            DatasetKind::Cifar10 => "cifar10",
        }
    }
}

impl fmt::Display for DatasetKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for DatasetKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "fashion-mnist" | "fashion_mnist" | "fashionmnist" => Ok(DatasetKind::FashionMnist),
            "cifar10" | "cifar-10" => Ok(DatasetKind::Cifar10),
            _ => Err(format!(
                "unknown dataset '{s}'; expected fashion-mnist or cifar10"
            )),
        }
    }
}

/// Labelled images, HWC bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageSet {
    /// `len() · shape.len()` bytes.
    pub images: Vec<u8>,
    /// One class index per image.
    pub labels: Vec<u8>,
    pub shape: ImageShape,
}

impl ImageSet {
    /// Number of images.
    pub fn len(&self) -> usize {
        self.labels.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }

    /// The pixels of image `i`.
    pub fn image(&self, i: usize) -> &[u8] {
        let n = self.shape.len();
        &self.images[i * n..(i + 1) * n]
    }

    /// The first `n` images (all of them if there are fewer).
    pub fn truncated(mut self, n: usize) -> Self {
        let n = n.min(self.len());
        self.labels.truncate(n);
        self.images.truncate(n * self.shape.len());
        self
    }
}

/// A training and a test set.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    pub train: ImageSet,
    pub test: ImageSet,
    /// Number of classes (10 for both).
    pub classes: usize,
}

/// The default folder of a dataset, if it has one.
pub fn default_dir(kind: DatasetKind) -> Option<PathBuf> {
    match kind {
        DatasetKind::FashionMnist => Some(PathBuf::from(FASHION_MNIST_DIR)),
        DatasetKind::Cifar10 => None,
    }
}

/// Loads `kind` from `dir` (or its default folder).
pub fn load(kind: DatasetKind, dir: Option<&Path>) -> Result<Dataset, DataError> {
    let dir = match dir.map(Path::to_path_buf).or_else(|| default_dir(kind)) {
        Some(d) => d,
        None => {
            return Err(DataError::Missing {
                path: PathBuf::from("cifar-10-batches-bin/data_batch_1.bin"),
                hint: CIFAR10_HINT,
            })
        }
    };
    match kind {
        DatasetKind::FashionMnist => {
            let part = |prefix: &str| -> Result<ImageSet, DataError> {
                let images =
                    read_idx_images(&find_idx(&dir, &format!("{prefix}-images-idx3-ubyte"))?)?;
                let labels =
                    read_idx_labels(&find_idx(&dir, &format!("{prefix}-labels-idx1-ubyte"))?)?;
                pair(images, labels, &dir, prefix)
            };
            Ok(Dataset {
                train: part("train")?,
                test: part("t10k")?,
                classes: 10,
            })
        }
        DatasetKind::Cifar10 => {
            let mut train: Option<ImageSet> = None;
            for i in 1..=5 {
                let set = read_cifar_batch(&dir.join(format!("data_batch_{i}.bin")))?;
                train = Some(match train {
                    None => set,
                    Some(mut t) => {
                        t.images.extend_from_slice(&set.images);
                        t.labels.extend_from_slice(&set.labels);
                        t
                    }
                });
            }
            Ok(Dataset {
                train: train.expect("five batches"),
                test: read_cifar_batch(&dir.join("test_batch.bin"))?,
                classes: 10,
            })
        }
    }
}

/// `dir/name`, or `dir/name.gz`.
fn find_idx(dir: &Path, name: &str) -> Result<PathBuf, DataError> {
    let plain = dir.join(name);
    if plain.is_file() {
        return Ok(plain);
    }
    let gz = dir.join(format!("{name}.gz"));
    if gz.is_file() {
        return Ok(gz);
    }
    Err(DataError::Missing {
        path: gz,
        hint: FASHION_MNIST_HINT,
    })
}

/// The most bytes a gzipped data file may unpack to (Fashion-MNIST's largest is 47 MB).
const MAX_DECOMPRESSED: u64 = 1 << 30;

/// The whole file, gunzipped when it starts with gzip's magic bytes.
fn read_bytes(path: &Path, hint: &'static str) -> Result<Vec<u8>, DataError> {
    let raw = std::fs::read(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => DataError::Missing {
            path: path.to_path_buf(),
            hint,
        },
        _ => DataError::Read {
            path: path.to_path_buf(),
            reason: e.to_string(),
        },
    })?;
    if raw.starts_with(&[0x1f, 0x8b]) {
        let mut out = Vec::new();
        flate2::read::GzDecoder::new(raw.as_slice())
            .take(MAX_DECOMPRESSED + 1)
            .read_to_end(&mut out)
            .map_err(|e| DataError::Read {
                path: path.to_path_buf(),
                reason: format!("bad gzip data ({e}); the file may be truncated"),
            })?;
        if out.len() as u64 > MAX_DECOMPRESSED {
            return Err(DataError::Read {
                path: path.to_path_buf(),
                reason: format!(
                    "it unpacks to more than {MAX_DECOMPRESSED} bytes, far more than a data \
                     set file holds"
                ),
            });
        }
        Ok(out)
    } else {
        Ok(raw)
    }
}

/// An IDX file of unsigned bytes with `dims` dimensions: its sizes and its data.
fn read_idx(
    path: &Path,
    dims: u8,
    expected: &'static str,
) -> Result<(Vec<usize>, Vec<u8>), DataError> {
    let bytes = read_bytes(path, FASHION_MNIST_HINT)?;
    let format = |found: String| DataError::Format {
        path: path.to_path_buf(),
        expected,
        found,
    };
    if bytes.len() < 4 {
        return Err(format(format!("only {} bytes", bytes.len())));
    }
    if bytes[0] != 0 || bytes[1] != 0 || bytes[2] != 0x08 || bytes[3] != dims {
        return Err(format(format!(
            "magic number {:02x}{:02x}{:02x}{:02x}, expected 000008{dims:02x}",
            bytes[0], bytes[1], bytes[2], bytes[3]
        )));
    }
    let header = 4 + 4 * dims as usize;
    if bytes.len() < header {
        return Err(DataError::Size {
            path: path.to_path_buf(),
            expected: header,
            found: bytes.len(),
        });
    }
    let sizes: Vec<usize> = (0..dims as usize)
        .map(|i| u32::from_be_bytes(bytes[4 + 4 * i..8 + 4 * i].try_into().unwrap()) as usize)
        .collect();
    let Some(expected_len) = sizes
        .iter()
        .try_fold(1usize, |n, &d| n.checked_mul(d))
        .and_then(|n| n.checked_add(header))
    else {
        return Err(format(format!(
            "sizes {sizes:?} whose product overflows; the header is corrupt"
        )));
    };
    if bytes.len() != expected_len {
        return Err(DataError::Size {
            path: path.to_path_buf(),
            expected: expected_len,
            found: bytes.len(),
        });
    }
    Ok((sizes, bytes[header..].to_vec()))
}

/// An IDX3 image file: `[n, rows, cols]` bytes, as single-channel HWC images.
pub fn read_idx_images(path: &Path) -> Result<(ImageShape, Vec<u8>), DataError> {
    let (sizes, data) = read_idx(path, 3, "an IDX3 image file (magic 00000803)")?;
    Ok((
        ImageShape {
            height: sizes[1],
            width: sizes[2],
            channels: 1,
        },
        data,
    ))
}

/// An IDX1 label file.
pub fn read_idx_labels(path: &Path) -> Result<Vec<u8>, DataError> {
    Ok(read_idx(path, 1, "an IDX1 label file (magic 00000801)")?.1)
}

fn pair(
    (shape, images): (ImageShape, Vec<u8>),
    labels: Vec<u8>,
    dir: &Path,
    prefix: &str,
) -> Result<ImageSet, DataError> {
    let n = if shape.is_empty() {
        0
    } else {
        images.len() / shape.len()
    };
    if n != labels.len() {
        return Err(DataError::Mismatch(format!(
            "{}: {prefix} images ({n}) and labels ({}) differ in number",
            dir.display(),
            labels.len()
        )));
    }
    if let Some(bad) = labels.iter().find(|&&l| l >= 10) {
        return Err(DataError::Mismatch(format!(
            "{}: {prefix} labels hold {bad}, expected classes 0–9",
            dir.display()
        )));
    }
    Ok(ImageSet {
        images,
        labels,
        shape,
    })
}

/// CIFAR-10's record: a label byte, then 1024 red, 1024 green and 1024 blue bytes.
const CIFAR_RECORD: usize = 1 + 3 * 1024;

/// One CIFAR-10 binary batch file (any whole number of records), as HWC images.
pub fn read_cifar_batch(path: &Path) -> Result<ImageSet, DataError> {
    let bytes = read_bytes(path, CIFAR10_HINT)?;
    if bytes.is_empty() || bytes.len() % CIFAR_RECORD != 0 {
        return Err(DataError::Size {
            path: path.to_path_buf(),
            expected: (bytes.len() / CIFAR_RECORD).max(1) * CIFAR_RECORD,
            found: bytes.len(),
        });
    }
    let n = bytes.len() / CIFAR_RECORD;
    let mut images = vec![0u8; n * 3072];
    let mut labels = Vec::with_capacity(n);
    for (i, rec) in bytes.chunks_exact(CIFAR_RECORD).enumerate() {
        if rec[0] >= 10 {
            return Err(DataError::Format {
                path: path.to_path_buf(),
                expected: "a CIFAR-10 binary batch (label bytes 0–9)",
                found: format!("label {} in record {i}", rec[0]),
            });
        }
        labels.push(rec[0]);
        let img = &mut images[i * 3072..(i + 1) * 3072];
        for p in 0..1024 {
            for c in 0..3 {
                img[p * 3 + c] = rec[1 + c * 1024 + p];
            }
        }
    }
    Ok(ImageSet {
        images,
        labels,
        shape: ImageShape {
            height: 32,
            width: 32,
            channels: 3,
        },
    })
}
