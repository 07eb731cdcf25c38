//! The shuffled-label classification study (docs/algorithms.md §6): non-stationarity without RL.
//!
//! The first N training images are learned for `phases × epochs_per_phase` epochs; at the
//! start of every phase after the first the labels are re-drawn by a fresh permutation over
//! the sample indices (sample i takes the original label of sample perm(i)), so each new
//! phase is a random-label memorisation task of the same class balance. The model is
//! [`isorl_agents::classifier`]'s conv stack + LayerNorm trunk + linear head, trained with
//! cross-entropy + λ_sig · SIGReg on the trunk output (after LayerNorm and ReLU).
//!
//! Per epoch a run records the training accuracy and loss (running means over the epoch's
//! minibatches, in training mode, against the labels of the current phase), and, in
//! evaluation mode on a fixed sample of the training images, SIGReg (total, real,
//! imaginary), feature rank, srank and the dormant-unit percentage (units of every ReLU
//! layer whose mean activation is 0: each (row, column, channel) element of a conv output,
//! as the paper's code counts them, and each trunk unit), and the test accuracy
//! against the true test labels (it measures what the first phase generalised; in later
//! phases the training labels are random, so it falls towards chance).
//!
//! Every random draw comes from `(seed, counter, purpose)` streams: the same seed gives the
//! same run, bit for bit, whatever else runs beside it. A run with a checkpoint path saves its
//! parameters, Adam moments and finished epochs there at most once a minute and at the end of
//! every phase, and a run started on an existing checkpoint continues from it, with the same
//! results as an uninterrupted run.

pub mod plots;
pub mod report;
pub mod study;

use std::path::PathBuf;
use std::time::Instant;

use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

use isorl_agents::classifier::{BurnClassifier, ClassifierConfig, ClassifierNet};
use isorl_agents::host_net::EmbeddingGrad;
use isorl_agents::optim::{OptimizerConfig, OptimizerKind, OptimizerState};
use isorl_agents::trainable::{Engine, NetPass, TrainableNet};
use isorl_geometry::diagnostics::{Diagnostics, Embeddings};
use isorl_geometry::rng::stream;
use isorl_geometry::SigRegConfig;

use crate::data::{Dataset, DatasetKind, ImageSet};
use crate::device::BackendChoice;

/// Stream purposes of the study's draws.
mod purpose {
    pub const INIT: u64 = 0x5348_5546_494e_4954;
    pub const LABELS: u64 = 0x5348_5546_4c41_4245;
    pub const ORDER: u64 = 0x5348_5546_4f52_4445;
    pub const DROPOUT: u64 = 0x5348_5546_4452_4f50;
    pub const SIGREG: u64 = 0x5348_5546_5349_4752;
    pub const OPTIMIZER: u64 = 0x5348_5546_4f50_5449;
}

/// Everything a study run depends on. Defaults are the `paper` preset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ShuffleConfig {
    /// `fashion-mnist` or `cifar10`.
    pub dataset: DatasetKind,
    /// Folder of the data files; the dataset's default folder when absent.
    pub data_dir: Option<PathBuf>,
    /// The first N training images are the training set.
    pub images: usize,
    /// Test images scored for test accuracy (the first ones of the test set).
    pub test_images: usize,
    /// Number of phases (label sets); the labels are re-drawn at the start of each after the first.
    pub phases: usize,
    /// Epochs in each phase.
    pub epochs_per_phase: usize,
    /// Minibatch size (the last minibatch of an epoch may be smaller).
    pub batch_size: usize,
    /// Learning rate (constant).
    pub lr: f64,
    /// Adam or RAdam, with their β and ε.
    pub optimizer: OptimizerConfig,
    /// λ_sig of the `sigreg` arm of `--compare` (the baseline is 0).
    pub sigreg_coef: f64,
    /// SIGReg's slices, points and target.
    pub sigreg: SigRegConfig,
    /// The network.
    pub model: ClassifierConfig,
    /// Training images the per-epoch diagnostics are computed on (the first ones).
    pub diagnostic_samples: usize,
    /// `flex` (the CPU), `cuda` or `wgpu`: the backends compiled in. Left out of a saved
    /// config while `flex`.
    #[serde(skip_serializing_if = "is_flex")]
    pub backend: String,
    /// `auto` (the fast path on the CPU, burn on a GPU backend), `host` or `burn`. Left out of
    /// a saved config while `auto`.
    #[serde(skip_serializing_if = "Engine::is_auto")]
    pub engine: Engine,
}

fn is_flex(backend: &String) -> bool {
    backend == "flex"
}

impl Default for ShuffleConfig {
    fn default() -> Self {
        Self::paper()
    }
}

/// Preset names, in help order.
pub const PRESETS: [&str; 2] = ["small", "paper"];

impl ShuffleConfig {
    /// docs/algorithms.md §6 and the paper's CIFAR script (asahebpa/IsoGaussian-DRL `cifar.py`:
    /// 10 000 images, lines 141–144; lr 2.5e-4, line 169; labels re-drawn at epochs 20, 40, 60, 80,
    /// line 172; batch 256 and 100 epochs, lines 241–242; SIGReg 16 slices, 8 points to 5,
    /// line 166): 5 phases of 20 epochs, Adam, the network of
    /// [`ClassifierConfig::paper`] (GroupNorm and Dropout2d after every pool, an 8-layer
    /// 1 536 → 512 trunk). The paper's data is CIFAR-10; `--dataset fashion-mnist` runs the
    /// same network on the Fashion-MNIST that Debian ships.
    pub fn paper() -> Self {
        Self {
            dataset: DatasetKind::Cifar10,
            data_dir: None,
            images: 10_000,
            test_images: 10_000,
            phases: 5,
            epochs_per_phase: 20,
            batch_size: 256,
            lr: 2.5e-4,
            optimizer: OptimizerConfig {
                kind: OptimizerKind::Adam,
                ..Default::default()
            },
            sigreg_coef: 1.0,
            sigreg: SigRegConfig::default(),
            model: ClassifierConfig::paper(),
            diagnostic_samples: 1024,
            backend: "flex".into(),
            engine: Engine::Auto,
        }
    }

    /// The same five-phase shape at a size one run of which takes a few minutes on 2 cores:
    /// Fashion-MNIST, 1 000 images, quarter-width convs, a 2 × 128 trunk, 10 epochs a phase,
    /// batch 64 at lr 1e-3 (more, larger steps than the paper's, so a phase of random labels
    /// can be partly memorised in 10 epochs). About 1 minute a run alone on this 2-core
    /// machine, 2 minutes each with two side by side.
    pub fn small() -> Self {
        Self {
            dataset: DatasetKind::FashionMnist,
            images: 1_000,
            test_images: 1_000,
            epochs_per_phase: 10,
            batch_size: 64,
            lr: 1e-3,
            model: ClassifierConfig {
                conv_channels: vec![8, 16, 16, 32, 32, 32],
                trunk_layers: 2,
                trunk_width: 128,
                dropout: 0.2,
                ..ClassifierConfig::default()
            },
            diagnostic_samples: 512,
            ..Self::paper()
        }
    }

    /// A preset by name.
    pub fn preset(name: &str) -> Result<Self, String> {
        match name {
            "small" => Ok(Self::small()),
            "paper" => Ok(Self::paper()),
            _ => Err(format!(
                "unknown preset '{name}'; expected one of: {}",
                PRESETS.join(", ")
            )),
        }
    }

    /// A study config from a TOML file (a study folder's `config.toml` works); unknown keys
    /// and wrong types are errors naming the key.
    pub fn from_file(path: &std::path::Path) -> Result<Self, String> {
        let text = crate::train::config::read_config_text(path)?;
        toml::from_str(&text)
            .map_err(|e| crate::output::printable(&format!("config '{}': {e}", path.display())))
    }

    /// Total epochs.
    pub fn epochs(&self) -> usize {
        self.phases * self.epochs_per_phase
    }

    /// The backend and the engine that computes the network on it (`auto` resolved: the
    /// fast path on the CPU, burn on a GPU), or why the pair cannot run.
    pub fn engine(&self) -> Result<(BackendChoice, Engine), String> {
        let backend = self
            .backend
            .parse::<BackendChoice>()
            .map_err(|e| format!("backend: {e}"))?
            .ensure_compiled()?;
        let engine = match crate::train::agent::engine_for(backend, "engine", self.engine)? {
            Engine::Auto => Engine::Host,
            e => e,
        };
        Ok((backend, engine))
    }

    /// Checks the values that the types do not.
    pub fn validate(&self) -> Result<(), String> {
        self.engine()?;
        let positive = |v: usize, name: &str| {
            if v == 0 {
                Err(format!("{name} must be at least 1"))
            } else {
                Ok(())
            }
        };
        positive(self.images, "images")?;
        positive(self.phases, "phases")?;
        positive(self.epochs_per_phase, "epochs_per_phase")?;
        positive(self.batch_size, "batch_size")?;
        positive(self.diagnostic_samples, "diagnostic_samples")?;
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(format!("lr {} must be a positive number", self.lr));
        }
        if !(self.sigreg_coef.is_finite() && self.sigreg_coef >= 0.0) {
            return Err(format!("sigreg_coef {} must be ≥ 0", self.sigreg_coef));
        }
        self.sigreg.build(0).map_err(|e| e.to_string())?;
        use crate::train::config::limits;
        let m = &self.model;
        if m.conv_channels.is_empty() || m.conv_channels.len() > 64 {
            return Err(format!(
                "model.conv_channels: {} convolutions; give 1 to 64",
                m.conv_channels.len()
            ));
        }
        if let Some(c) = m
            .conv_channels
            .iter()
            .find(|&&c| c == 0 || c > limits::CONV_CHANNELS)
        {
            return Err(format!(
                "model.conv_channels: {c} channels; each must be 1 to {}",
                limits::CONV_CHANNELS
            ));
        }
        for (key, v, max) in [
            ("model.trunk_layers", m.trunk_layers, limits::LAYERS),
            ("model.trunk_width", m.trunk_width, limits::WIDTH),
            (
                "model.embedding_width",
                m.embedding_width.unwrap_or(m.trunk_width),
                limits::WIDTH,
            ),
            (
                "diagnostic_samples",
                self.diagnostic_samples,
                limits::DIAGNOSTIC_SAMPLES,
            ),
            ("batch_size", self.batch_size, limits::ROLLOUT),
        ] {
            if v == 0 || v > max {
                return Err(format!("{key}: {v} must be 1 to {max}"));
            }
        }
        if !(0.0..1.0).contains(&m.dropout) {
            return Err(format!("model.dropout: {} must be in [0, 1)", m.dropout));
        }
        if !m.group_norm.is_empty() && m.group_norm.len() != m.pools() {
            return Err(format!(
                "model.group_norm lists {} group counts, but the {} convs have {} max-pools \
                 (one after every second conv); give one per pool, or [] for none",
                m.group_norm.len(),
                m.conv_channels.len(),
                m.pools()
            ));
        }
        let widths = m.trunk_widths();
        let trunk_bytes = widths
            .windows(2)
            .map(|w| (w[0] * w[1]) as f64)
            .sum::<f64>()
            .max((m.trunk_width as f64).powi(2))
            * 16.0;
        if trunk_bytes > limits::NETWORK_BYTES {
            return Err(format!(
                "model.trunk_width {} with model.trunk_layers {} needs {} for the trunk's \
                 weights, gradients and optimizer moments; the limit is {}",
                m.trunk_width,
                m.trunk_layers,
                crate::train::config::human_bytes(trunk_bytes),
                crate::train::config::human_bytes(limits::NETWORK_BYTES)
            ));
        }
        Ok(())
    }
}

/// The labels of phase `phase`: the originals in phase 0, then `labels[i] = original[perm(i)]`
/// for a permutation drawn from `(seed, phase)`. Class counts are those of the originals.
pub fn labels_for_phase(original: &[u8], phase: usize, seed: u64) -> Vec<u8> {
    if phase == 0 {
        return original.to_vec();
    }
    let mut perm: Vec<usize> = (0..original.len()).collect();
    perm.shuffle(&mut stream(seed, phase as u64, purpose::LABELS));
    perm.iter().map(|&j| original[j]).collect()
}

/// Normalised `(x/255 − 0.5)/0.5` pixels of a whole set.
fn normalise(set: &ImageSet) -> Vec<f32> {
    set.images
        .iter()
        .map(|&b| (b as f32 / 255.0 - 0.5) / 0.5)
        .collect()
}

/// One epoch of one run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochRow {
    /// 1-based.
    pub epoch: usize,
    /// 1-based phase (label set) the epoch trained on.
    pub phase: usize,
    /// % of training minibatch predictions right, against the current labels.
    pub train_accuracy: f64,
    /// Mean cross-entropy over the epoch's minibatches.
    pub loss: f64,
    /// SIGReg of the diagnostic sample's embeddings (evaluation mode).
    pub sigreg: f64,
    /// SIGReg as the paper's code measures it (cifar.py, `total train sigreg loss`): the mean
    /// over the epoch's training minibatches of SIGReg of their embeddings (training mode,
    /// dropout on), whatever λ_sig is.
    pub sigreg_train: f64,
    pub sigreg_real: f64,
    pub sigreg_imag: f64,
    /// Feature rank exp(H) of the diagnostic sample's embeddings.
    pub feature_rank: f64,
    /// srank of the same.
    pub srank: usize,
    /// % of ReLU units (conv output elements and trunk units) with zero mean activation.
    pub dormant_pct: f64,
    /// The same over conv output elements only (the paper's encoder units).
    pub dormant_encoder_pct: f64,
    /// The same over trunk units only.
    pub dormant_trunk_pct: f64,
    /// Conv channels whose mean activation over all positions and images is 0.
    #[serde(default)]
    pub dormant_encoder_channel_pct: f64,
    /// % of test images classified as their true label.
    pub test_accuracy: f64,
    /// Wall seconds since the run started.
    pub seconds: f64,
    /// FNV-1a of the labels the epoch trained on (shows where they changed).
    pub labels_fingerprint: u64,
}

/// One finished run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    /// `baseline` or `sigreg`.
    pub method: String,
    pub seed: u64,
    pub sigreg_coef: f64,
    pub rows: Vec<EpochRow>,
    pub wall_seconds: f64,
}

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Softmax cross-entropy of `logits` against `labels`: mean loss, correct count, and
/// `∂ mean loss / ∂ logits` into `grad`.
fn cross_entropy(
    logits: &[f32],
    labels: &[u8],
    classes: usize,
    grad: &mut Vec<f32>,
) -> (f64, usize) {
    let batch = labels.len();
    grad.clear();
    grad.resize(logits.len(), 0.0);
    let mut loss = 0.0f64;
    let mut correct = 0;
    let inv_b = 1.0 / batch as f32;
    for ((row, g), &y) in logits
        .chunks_exact(classes)
        .zip(grad.chunks_exact_mut(classes))
        .zip(labels)
    {
        let (arg, max) = argmax(row);
        correct += usize::from(arg == y as usize);
        let sum: f32 = row.iter().map(|v| (v - max).exp()).sum();
        let lse = max + sum.ln();
        loss += (lse - row[y as usize]) as f64;
        for (gi, v) in g.iter_mut().zip(row) {
            *gi = (v - lse).exp() * inv_b;
        }
        g[y as usize] -= inv_b;
    }
    (loss / batch as f64, correct)
}

fn argmax(row: &[f32]) -> (usize, f32) {
    row.iter()
        .enumerate()
        .fold((0, f32::NEG_INFINITY), |(bi, bv), (i, &v)| {
            if v > bv {
                (i, v)
            } else {
                (bi, bv)
            }
        })
}

/// Evaluation-mode passes over a set: test accuracy, or the diagnostics of a sample.
struct Evaluator<'a> {
    net: &'a ClassifierNet,
    /// The engine that computes it.
    trainable: &'a dyn TrainableNet,
    chunk: usize,
    pass: NetPass,
}

impl Evaluator<'_> {
    /// % of `images` (normalised) whose argmax is their label.
    fn accuracy(&mut self, params: &[f32], images: &[f32], labels: &[u8]) -> f64 {
        let per = self.net.shape().len();
        let mut correct = 0;
        for (imgs, labs) in images
            .chunks(self.chunk * per)
            .zip(labels.chunks(self.chunk))
        {
            self.trainable
                .forward(params, imgs, labs.len(), false, &mut self.pass);
            let c = self.net.classes();
            correct += self
                .pass
                .head()
                .chunks_exact(c)
                .zip(labs)
                .filter(|(row, &y)| argmax(row).0 == y as usize)
                .count();
        }
        100.0 * correct as f64 / labels.len().max(1) as f64
    }

    /// Embeddings of `images` and the dormant percentages (all, conv elements, trunk, conv
    /// channels).
    fn probe(&mut self, params: &[f32], images: &[f32], count: usize) -> (Vec<f32>, [f64; 4]) {
        let per = self.net.shape().len();
        let maps = self.net.conv_maps();
        let trunk = self.net.trunk_widths();
        let mut conv_sums: Vec<Vec<f64>> =
            maps.iter().map(|&(h, w, c)| vec![0.0; h * w * c]).collect();
        let mut trunk_sums: Vec<Vec<f64>> = trunk.iter().map(|&w| vec![0.0; w]).collect();
        let mut embeddings = Vec::with_capacity(count * self.net.embedding_dim());
        for imgs in images[..count * per].chunks(self.chunk * per) {
            let b = imgs.len() / per;
            self.trainable
                .forward(params, imgs, b, false, &mut self.pass);
            let f = self.pass.classifier();
            embeddings.extend_from_slice(f.embedding());
            for (i, sums) in conv_sums.iter_mut().enumerate() {
                accumulate_columns(sums, f.conv_activations(i));
            }
            for (i, sums) in trunk_sums.iter_mut().enumerate() {
                accumulate_columns(sums, f.trunk_activations(i));
            }
        }
        let dead = |sums: &[Vec<f64>]| -> (usize, usize) {
            let units = sums.iter().map(Vec::len).sum();
            let zero = sums.iter().flatten().filter(|&&s| s == 0.0).count();
            (zero, units)
        };
        let (cz, cn) = dead(&conv_sums);
        let (tz, tn) = dead(&trunk_sums);
        // A channel is dormant when its elements' sums add to 0 (they are all ≥ 0).
        let channel_sums: Vec<Vec<f64>> = conv_sums
            .iter()
            .zip(&maps)
            .map(|(sums, &(_, _, c))| {
                let mut per_channel = vec![0.0f64; c];
                for cell in sums.chunks_exact(c) {
                    per_channel.iter_mut().zip(cell).for_each(|(s, v)| *s += v);
                }
                per_channel
            })
            .collect();
        let (chz, chn) = dead(&channel_sums);
        let pct = |z: usize, n: usize| {
            if n == 0 {
                0.0
            } else {
                100.0 * z as f64 / n as f64
            }
        };
        (
            embeddings,
            [
                pct(cz + tz, cn + tn),
                pct(cz, cn),
                pct(tz, tn),
                pct(chz, chn),
            ],
        )
    }
}

/// Adds each column's sum of `m` (`[rows, sums.len()]`) to `sums`.
fn accumulate_columns(sums: &mut [f64], m: &[f32]) {
    for row in m.chunks_exact(sums.len()) {
        sums.iter_mut().zip(row).for_each(|(s, v)| *s += *v as f64);
    }
}

/// Why a run stopped early.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum StudyError {
    #[error("{0}")]
    Config(String),
    #[error("{method} seed {seed}: the loss became {value} at epoch {epoch}, minibatch {batch} (gradient step {step}); lower lr or sigreg_coef")]
    Diverged {
        method: String,
        seed: u64,
        epoch: usize,
        batch: usize,
        step: u64,
        value: String,
    },
}

/// What a run's checkpoint holds besides the parameters and the optimizer moments.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct RunProgress {
    method: String,
    seed: u64,
    sigreg_coef: f64,
    /// The study config the run trains, as JSON (a checkpoint of another config is refused).
    config: serde_json::Value,
    /// Gradient steps taken.
    step: u64,
    /// Wall seconds spent before this process.
    seconds: f64,
    /// The finished epochs.
    rows: Vec<EpochRow>,
}

/// Agent name in a shuffled-label run's checkpoint header.
const CHECKPOINT_AGENT: &str = "shuffle-labels";

/// The progress in the checkpoint at `path`, checked against this run, with its parameters
/// and optimizer state (`fresh` restored from it); `None` when there is no file.
fn load_progress(
    path: &std::path::Path,
    expected: &RunProgress,
    param_count: usize,
    mut fresh: OptimizerState,
) -> Result<Option<(RunProgress, Vec<f32>, OptimizerState)>, StudyError> {
    if !path.exists() {
        return Ok(None);
    }
    let ck = crate::train::checkpoint::load(path).map_err(StudyError::Config)?;
    let stale = |why: &str| {
        Err(StudyError::Config(format!(
            "checkpoint {} is {why}; delete it to start this run afresh",
            path.display()
        )))
    };
    if ck.state.agent != CHECKPOINT_AGENT {
        return stale(&format!(
            "of a `{}` run, not a shuffled-label one",
            ck.state.agent
        ));
    }
    let progress: RunProgress = match serde_json::from_value(ck.state.agent_state.clone()) {
        Ok(p) => p,
        Err(e) => return stale(&format!("unreadable ({e})")),
    };
    if progress.method != expected.method
        || progress.seed != expected.seed
        || progress.sigreg_coef != expected.sigreg_coef
    {
        return stale(&format!(
            "of {} seed {} (λ_sig {}), not {} seed {} (λ_sig {})",
            progress.method,
            progress.seed,
            progress.sigreg_coef,
            expected.method,
            expected.seed,
            expected.sigreg_coef
        ));
    }
    if progress.config != expected.config {
        return stale("of another study config");
    }
    if ck.params.len() != param_count {
        return stale(&format!(
            "of a network of {} parameters, this one has {param_count}",
            ck.params.len()
        ));
    }
    if let Err(why) = fresh.restore(ck.state.optimizer_step, ck.optimizer) {
        return stale(&format!("of another optimizer state ({why})"));
    }
    Ok(Some((progress, ck.params, fresh)))
}

fn save_progress(
    path: &std::path::Path,
    net: &ClassifierNet,
    progress: &RunProgress,
    params: &[f32],
    opt: &OptimizerState,
) -> Result<(), StudyError> {
    let state = crate::train::checkpoint::CheckpointState {
        agent: CHECKPOINT_AGENT.into(),
        env_id: String::new(),
        counters: isorl_agents::pqn::Counters {
            iterations: progress.rows.len() as u64,
            env_steps: 0,
            grad_steps: progress.step,
        },
        optimizer_step: opt.step,
        layout: net
            .slots()
            .iter()
            .map(|s| (s.name.clone(), vec![s.len()]))
            .collect(),
        env: serde_json::Value::Null,
        runner: serde_json::Value::Null,
        agent_state: serde_json::to_value(progress)
            .map_err(|e| StudyError::Config(e.to_string()))?,
    };
    crate::train::checkpoint::save(
        path,
        &crate::train::checkpoint::Checkpoint {
            params: params.to_vec(),
            optimizer: opt.tensors.clone(),
            state,
        },
    )
    .map_err(StudyError::Config)
}

/// Seconds between a run's checkpoints (besides the one at the end of every phase).
const CHECKPOINT_SECONDS: f64 = 60.0;

/// Trains one run of the study: `sigreg_coef` = 0 is the baseline. `on_epoch` sees each row
/// as it is made (progress), the rows of a resumed checkpoint included. With `checkpoint`,
/// the run resumes from that file when it exists and keeps it up to date.
pub fn run(
    config: &ShuffleConfig,
    data: &Dataset,
    method: &str,
    sigreg_coef: f64,
    seed: u64,
    checkpoint: Option<&std::path::Path>,
    mut on_epoch: impl FnMut(&EpochRow),
) -> Result<RunResult, StudyError> {
    config.validate().map_err(StudyError::Config)?;
    let started = Instant::now();
    let train = data.train.clone().truncated(config.images);
    let test = data.test.clone().truncated(config.test_images);
    let n = train.len();
    let net = ClassifierNet::new(&config.model, train.shape, data.classes)
        .map_err(|e| StudyError::Config(e.to_string()))?;
    let per = train.shape.len();
    let x_train = normalise(&train);
    let x_test = normalise(&test);
    let diag_count = config.diagnostic_samples.min(n);
    let sigreg = config
        .sigreg
        .build(isorl_geometry::rng::mix64(seed ^ purpose::SIGREG))
        .map_err(|e| StudyError::Config(e.to_string()))?;
    let mut params = net.init(&mut stream(seed, 0, purpose::INIT));
    let mut opt = config.optimizer.init(
        &net.param_layout(),
        isorl_geometry::rng::mix64(seed ^ purpose::OPTIMIZER),
    );
    let mut progress = RunProgress {
        method: method.to_string(),
        seed,
        sigreg_coef,
        config: serde_json::to_value(config).map_err(|e| StudyError::Config(e.to_string()))?,
        step: 0,
        seconds: 0.0,
        rows: Vec::new(),
    };
    if let Some(path) = checkpoint {
        if let Some((p, saved, o)) = load_progress(path, &progress, params.len(), opt.clone())? {
            progress = p;
            params = saved;
            opt = o;
        }
    }
    let before = progress.seconds;
    let elapsed = move || before + started.elapsed().as_secs_f64();
    let mut last_save = Instant::now();
    let mut grads = vec![0.0f32; params.len()];
    // The train step and the evaluation see the network through the agents' training
    // interface, on the engine the config picks.
    let (backend, engine) = config.engine().map_err(StudyError::Config)?;
    let on_burn;
    let trainable: &dyn TrainableNet = match engine {
        Engine::Burn => {
            on_burn = BurnClassifier::new(
                net.clone(),
                &backend.device(true).map_err(StudyError::Config)?,
            );
            &on_burn
        }
        _ => &net,
    };
    let mut pass = NetPass::default();
    let mut eval = Evaluator {
        net: &net,
        trainable,
        chunk: 256,
        pass: NetPass::default(),
    };
    let mut batch_x = Vec::with_capacity(config.batch_size * per);
    let mut batch_y = Vec::with_capacity(config.batch_size);
    let mut dlogits = Vec::new();
    let mut step = progress.step;
    // The finished rows live in `progress` (what a checkpoint saves).
    progress.rows.iter().for_each(&mut on_epoch);
    let first = progress.rows.len();
    let mut labels = labels_for_phase(&train.labels, first / config.epochs_per_phase, seed);
    let dim = net.embedding_dim();
    let mut sigreg_dirs = Vec::new();
    let mut sigreg_scratch = isorl_geometry::FastScratch::default();
    for epoch in first..config.epochs() {
        let phase = epoch / config.epochs_per_phase;
        if epoch % config.epochs_per_phase == 0 {
            labels = labels_for_phase(&train.labels, phase, seed);
        }
        let mut order: Vec<usize> = (0..n).collect();
        order.shuffle(&mut stream(seed, epoch as u64, purpose::ORDER));
        let (mut loss_sum, mut correct, mut batches) = (0.0f64, 0usize, 0usize);
        let mut sigreg_sum = 0.0f64;
        for (bi, idx) in order.chunks(config.batch_size).enumerate() {
            batch_x.clear();
            batch_y.clear();
            for &i in idx {
                batch_x.extend_from_slice(&x_train[i * per..(i + 1) * per]);
                batch_y.push(labels[i]);
            }
            let b = idx.len();
            pass.set_dropout(net.dropout_mask(b, &mut stream(seed, step, purpose::DROPOUT)));
            trainable.forward(&params, &batch_x, b, true, &mut pass);
            let (loss, right) = cross_entropy(pass.head(), &batch_y, net.classes(), &mut dlogits);
            let mut total = loss;
            // Evaluated on every minibatch (the baseline's too, for `sigreg_train`); its
            // gradient is used only with λ_sig > 0.
            sigreg.directions_into(dim, step, &mut sigreg_dirs);
            let s = sigreg.evaluate_fast_into(
                &pass.embedding(),
                b,
                &sigreg_dirs,
                sigreg_coef as f32,
                &mut sigreg_scratch,
            );
            sigreg_sum += s.total;
            let dz = if sigreg_coef > 0.0 {
                total += sigreg_coef * s.total;
                Some(EmbeddingGrad::Dense(sigreg_scratch.grad.as_slice()))
            } else {
                None
            };
            if !total.is_finite() {
                return Err(StudyError::Diverged {
                    method: method.to_string(),
                    seed,
                    epoch: epoch + 1,
                    batch: bi + 1,
                    step,
                    value: format!("{total}"),
                });
            }
            trainable.backward(&params, &mut pass, &dlogits, dz, &mut grads);
            config
                .optimizer
                .step(&mut opt, &mut params, &grads, config.lr);
            loss_sum += loss;
            correct += right;
            batches += 1;
            step += 1;
        }
        let (emb, dormant) = eval.probe(&params, &x_train, diag_count);
        let phi = Embeddings::from_f32(diag_count, dim, &emb)
            .map_err(|e| StudyError::Config(e.to_string()))?;
        let d = Diagnostics::compute(&phi, &sigreg, epoch as u64)
            .map_err(|e| StudyError::Config(e.to_string()))?;
        let row = EpochRow {
            epoch: epoch + 1,
            phase: phase + 1,
            train_accuracy: 100.0 * correct as f64 / n as f64,
            loss: loss_sum / batches as f64,
            sigreg: d.sigreg,
            sigreg_train: sigreg_sum / batches as f64,
            sigreg_real: d.sigreg_real,
            sigreg_imag: d.sigreg_imag,
            feature_rank: d.feature_rank,
            srank: d.srank,
            dormant_pct: dormant[0],
            dormant_encoder_pct: dormant[1],
            dormant_trunk_pct: dormant[2],
            dormant_encoder_channel_pct: dormant[3],
            test_accuracy: eval.accuracy(&params, &x_test, &test.labels),
            seconds: elapsed(),
            labels_fingerprint: fnv1a(&labels),
        };
        on_epoch(&row);
        progress.rows.push(row);
        let phase_end = (epoch + 1) % config.epochs_per_phase == 0;
        if let Some(path) = checkpoint {
            if phase_end || last_save.elapsed().as_secs_f64() >= CHECKPOINT_SECONDS {
                progress.step = step;
                progress.seconds = elapsed();
                save_progress(path, &net, &progress, &params, &opt)?;
                last_save = Instant::now();
            }
        }
    }
    Ok(RunResult {
        method: method.to_string(),
        seed,
        sigreg_coef,
        rows: progress.rows,
        wall_seconds: elapsed(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cross_entropy_gradient_is_softmax_minus_one_hot_over_batch() {
        let logits = [1.0f32, 2.0, 0.5, -1.0, 0.0, 3.0];
        let mut g = Vec::new();
        let (loss, correct) = cross_entropy(&logits, &[1, 0], 3, &mut g);
        let lse = |r: &[f32]| r.iter().map(|v| (*v as f64).exp()).sum::<f64>().ln();
        let expected = ((lse(&logits[..3]) - 2.0) + (lse(&logits[3..]) + 1.0)) / 2.0;
        assert!((loss - expected).abs() < 1e-6, "{loss} vs {expected}");
        assert_eq!(correct, 1);
        let p0 = (1.0f64 - lse(&logits[..3])).exp();
        assert!((g[0] as f64 - p0 / 2.0).abs() < 1e-6);
        let p1 = (2.0f64 - lse(&logits[..3])).exp();
        assert!((g[1] as f64 - (p1 - 1.0) / 2.0).abs() < 1e-6);
        assert!(g.chunks(3).all(|r| r.iter().sum::<f32>().abs() < 1e-6));
    }

    #[test]
    fn relabelling_keeps_class_counts_and_depends_on_the_phase() {
        let original: Vec<u8> = (0..500).map(|i| (i * 7 % 10) as u8).collect();
        let count = |l: &[u8]| {
            let mut c = [0usize; 10];
            l.iter().for_each(|&y| c[y as usize] += 1);
            c
        };
        assert_eq!(labels_for_phase(&original, 0, 3), original);
        let p1 = labels_for_phase(&original, 1, 3);
        let p2 = labels_for_phase(&original, 2, 3);
        assert_eq!(count(&p1), count(&original));
        assert_eq!(count(&p2), count(&original));
        let changed = |a: &[u8], b: &[u8]| a.iter().zip(b).filter(|(x, y)| x != y).count();
        // A random relabelling of 10 balanced classes changes about 90 % of the labels.
        assert!(changed(&p1, &original) > 400, "{}", changed(&p1, &original));
        assert!(changed(&p1, &p2) > 400);
        assert_eq!(
            p1,
            labels_for_phase(&original, 1, 3),
            "same seed, same labels"
        );
        assert_ne!(
            p1,
            labels_for_phase(&original, 1, 4),
            "another seed, other labels"
        );
    }
}
