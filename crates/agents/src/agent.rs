//! What every agent is to the training runner ([`Agent`]), and the pieces PQN and PPO share:
//! step counters, the representation report (docs/algorithms.md §3) and the sampling it uses.

use isorl_envs::{Actions, VecEnv};
use isorl_geometry::{lanes, Diagnostics, Embeddings, SigReg};
use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::host_net::{ConvActivations, HostQNet};
use crate::landscape::{HessianReport, HessianSettings, ParamGroup};
use crate::optim::OptimizerState;
use crate::params::ParamLayout;
use crate::AgentError;

/// One iteration's statistics: `(metric column, value)`, the columns of the run's
/// `metrics.csv` this agent fills.
pub type IterationMetrics = Vec<(&'static str, f64)>;

/// Actions for a batch of observations: discrete indices or continuous vectors.
#[derive(Debug, Clone, PartialEq)]
pub enum ActionBatch {
    Discrete(Vec<u32>),
    /// `batch × dim`, already clipped to the action box.
    Continuous(Vec<f32>),
}

impl ActionBatch {
    /// As the vector env takes them.
    pub fn as_actions(&self) -> Actions<'_> {
        match self {
            ActionBatch::Discrete(a) => Actions::Discrete(a),
            ActionBatch::Continuous(a) => Actions::Continuous(a),
        }
    }
}

/// An agent's greedy (evaluation) policy at one moment. It owns a copy of the parameters (and
/// of PPO's observation statistics) and shares the agent's network structure, so it can act on
/// another thread while the agent trains on: evaluation episodes run beside training.
pub trait GreedyPolicy: Send {
    /// The greedy actions of `batch` observations: argmax Q (PQN), argmax logits or the
    /// Gaussian mean clipped to the action box (PPO).
    fn greedy_actions(&mut self, obs: &[f32], batch: usize) -> ActionBatch;
}

/// Everything of an agent a checkpoint stores.
#[derive(Debug, Clone, PartialEq)]
pub struct AgentSnapshot {
    /// Flat parameters.
    pub params: Vec<f32>,
    /// The optimizer's step and named state.
    pub optimizer: OptimizerState,
    /// Counters.
    pub counters: Counters,
    /// Agent-specific state (PPO: its normalisers), `null` for PQN.
    pub extra: serde_json::Value,
}

/// A trainable agent, as the training runner drives it: one rollout and its updates per
/// [`Agent::iterate`], diagnostics on demand, and a state a checkpoint can hold.
pub trait Agent {
    /// `pqn` or `ppo` (what checkpoints record).
    fn name(&self) -> &'static str;

    /// The engine that computes the network: `host` (the CPU fast path) or `burn`.
    fn engine(&self) -> &'static str;

    /// The networks it trains, each with its role (`q`; `actor` and `critic`, or
    /// `actor-critic` with a shared trunk).
    fn networks(&self) -> Vec<(&'static str, &crate::spec::NetworkSpec)>;

    /// One rollout and its updates, as metrics columns.
    fn iterate(&mut self, env: &mut dyn VecEnv) -> Result<IterationMetrics, AgentError>;

    /// The counters so far.
    fn counters(&self) -> Counters;

    /// Iterations of the whole run.
    fn total_iterations(&self) -> u64;

    /// Environment steps per iteration.
    fn batch_size(&self) -> usize;

    /// Diagnostics on `samples` transitions of the last rollout; `None` before the first.
    fn diagnose(&self, samples: usize) -> Result<Option<RepresentationReport>, AgentError>;

    /// The greedy (evaluation) policy at the current parameters, detached from the agent.
    fn greedy_policy(&self) -> Box<dyn GreedyPolicy>;

    /// Names, shapes and offsets of the flat parameters.
    fn param_layout(&self) -> &ParamLayout;

    /// The state a checkpoint holds.
    fn snapshot(&self) -> AgentSnapshot;

    /// Continues from a checkpoint's state; refused whole (nothing changed) when it does not
    /// fit this agent.
    fn restore(&mut self, snapshot: AgentSnapshot) -> Result<(), AgentError>;

    /// Whether this agent and network can measure the loss landscape; the error says why not.
    fn landscape_support(&self) -> Result<(), AgentError> {
        Err(AgentError::Config(format!(
            "the Hessian diagnostics are not implemented for {}",
            self.name()
        )))
    }

    /// Asks the next [`Agent::iterate`] to measure the loss landscape before and after its
    /// update (the `hessian_*` columns, and `hessian_seconds`, the time it took).
    fn request_landscape(&mut self, request: LandscapeRequest) -> Result<(), AgentError> {
        let _ = request;
        self.landscape_support()
    }

    /// The loss landscape at the current parameters on a fresh rollout of `env`, without an
    /// update (`isorl landscape`).
    fn landscape(
        &mut self,
        env: &mut dyn VecEnv,
        request: &LandscapeRequest,
    ) -> Result<HessianReport, AgentError> {
        let _ = (env, request);
        self.landscape_support()?;
        unreachable!("an agent that supports the landscape implements it")
    }
}

/// What the landscape measurement takes the Hessian over, and how.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LandscapeRequest {
    /// The parameter group.
    pub group: ParamGroup,
    /// Iteration and probe counts.
    pub settings: HessianSettings,
}

/// `take` distinct indices of `0..n`, drawn without replacement from `rng` (a partial
/// Fisher–Yates shuffle), in draw order: the landscape's fixed minibatch.
pub fn draw_without_replacement(n: usize, take: usize, rng: &mut impl rand::Rng) -> Vec<usize> {
    let take = take.min(n);
    let mut order: Vec<usize> = (0..n).collect();
    for i in 0..take.min(n.saturating_sub(1)) {
        let j = rng.random_range(i..n);
        order.swap(i, j);
    }
    order.truncate(take);
    order
}

/// The flat ranges of each parameter group that has parameters (`encoder`, `trunk`, `head`),
/// named by their `grad_norm_<group>` column.
pub fn group_ranges(layout: &ParamLayout) -> Vec<(&'static str, Vec<(usize, usize)>)> {
    [
        (ParamGroup::Encoder, "grad_norm_encoder"),
        (ParamGroup::Trunk, "grad_norm_trunk"),
        (ParamGroup::Head, "grad_norm_head"),
    ]
    .into_iter()
    .map(|(g, column)| (column, g.ranges(layout, layout.len())))
    .filter(|(_, r)| !r.is_empty())
    .collect()
}

/// The norm of `g` over each group of [`group_ranges`].
pub fn group_norms(
    groups: &[(&'static str, Vec<(usize, usize)>)],
    g: &[f32],
) -> Vec<(&'static str, f64)> {
    lanes::vectorized(
        #[inline(always)]
        || {
            groups
                .iter()
                .map(|(column, ranges)| {
                    let sq: f64 = ranges
                        .iter()
                        .map(|&(a, b)| lanes::sum_sq_f64(&g[a..b]))
                        .sum();
                    (*column, sq.sqrt())
                })
                .collect()
        },
    )
}

/// The previous minibatch gradient of an iteration, for the consecutive-gradient cosine
/// (`grad_cosine`), with its squared norm kept so that each step sums only the new gradient.
/// A step measures its gradient ([`PreviousGradient::cosine`]) and, once the optimizer has
/// read it, hands its buffer over ([`PreviousGradient::keep`]): kept by a swap of buffers, not
/// a copy.
#[derive(Debug, Clone, Default)]
pub struct PreviousGradient {
    g: Vec<f32>,
    sum_sq: f64,
    /// Whether `g` holds this iteration's previous gradient.
    kept: bool,
    /// `Σ g²` of the gradient last measured, for when it is kept.
    measured_sum_sq: f64,
}

impl PreviousGradient {
    /// Forgets the kept gradient (a new iteration starts); its buffer stays for reuse.
    pub fn clear(&mut self) {
        self.kept = false;
    }

    /// The cosine between `g` and the kept gradient (`None` when none is kept, 0 when either
    /// is 0), and `Σ g²`, which it sums anyway (kept with `g` at [`PreviousGradient::keep`]).
    pub fn cosine(&mut self, g: &[f32]) -> (Option<f64>, f64) {
        let kept = self.kept && self.g.len() == g.len();
        let (dot, sum_sq) = lanes::vectorized(
            #[inline(always)]
            || {
                let dot = kept.then(|| lanes::dot_f64(&self.g, g));
                (dot, lanes::sum_sq_f64(g))
            },
        );
        let cosine = dot.map(|dot| {
            let (na, nb) = (self.sum_sq, sum_sq);
            if na > 0.0 && nb > 0.0 {
                dot / (na * nb).sqrt()
            } else {
                0.0
            }
        });
        self.measured_sum_sq = sum_sq;
        (cosine, sum_sq)
    }

    /// Keeps `g`, the gradient [`PreviousGradient::cosine`] measured last, for the next
    /// step's cosine, by taking its buffer: `g` gets the buffer kept before, as long as `g`,
    /// its values stale (the next backward overwrites them).
    pub fn keep(&mut self, g: &mut Vec<f32>) {
        std::mem::swap(&mut self.g, g);
        g.resize(self.g.len(), 0.0);
        self.sum_sq = self.measured_sum_sq;
        self.kept = true;
    }
}

/// What a minibatch gradient step logs about its gradient, measured before clipping.
#[derive(Debug, Clone, PartialEq)]
pub struct GradientMeasures {
    /// The norm over each parameter group ([`group_norms`]).
    pub groups: Vec<(&'static str, f64)>,
    /// The cosine with the previous step's gradient ([`PreviousGradient::cosine`]).
    pub cosine: Option<f64>,
    /// The global L2 norm.
    pub norm: f64,
    /// The factor clipping to the step's `max_norm` scales the gradient by, where it is over
    /// ([`crate::optim::clip_factor`]); the optimizer applies it as it reads the gradient
    /// ([`crate::optim::Optimizer::step_scaled`]).
    pub clip: Option<f32>,
}

/// Below this many gradient values the measures run one after another: handing half of them
/// to another thread costs more than it saves.
const PARALLEL_MEASURES: usize = 1 << 18;

/// Measures `g` (per-group norms, cosine with `prev`; global norm) and the factor clipping it
/// to `max_norm` takes, as [`crate::optim::clip_global_norm`] would. The group norms and the
/// cosine read `g` independently, so large gradients compute them side by side on the pool;
/// each is the same sum in the same order on any thread, and the global norm is the cosine's
/// own sum of squares, so the numbers are those of measuring one after another.
pub fn measure_gradient(
    groups: &[(&'static str, Vec<(usize, usize)>)],
    prev: &mut PreviousGradient,
    g: &[f32],
    max_norm: Option<f64>,
) -> GradientMeasures {
    let (groups, (cosine, sum_sq)) = if g.len() >= PARALLEL_MEASURES {
        rayon::join(|| group_norms(groups, g), || prev.cosine(g))
    } else {
        (group_norms(groups, g), prev.cosine(g))
    };
    let norm = sum_sq.sqrt();
    GradientMeasures {
        groups,
        cosine,
        norm,
        clip: crate::optim::clip_factor(norm, max_norm),
    }
}

/// Means over an iteration's gradient steps of the per-step values every agent logs: the
/// regularizer's named terms, the per-group gradient norms, and the consecutive-gradient
/// cosine (over the steps that have one).
#[derive(Debug, Clone, Default)]
pub struct StepMeans {
    terms: Vec<(&'static str, f64)>,
    groups: Vec<(&'static str, f64)>,
    cosine_sum: f64,
    cosines: usize,
    steps: usize,
}

impl StepMeans {
    /// One step's values.
    pub fn add(
        &mut self,
        terms: &[(&'static str, f64)],
        groups: &[(&'static str, f64)],
        cosine: Option<f64>,
    ) {
        for (sums, items) in [(&mut self.terms, terms), (&mut self.groups, groups)] {
            for &(name, v) in items {
                match sums.iter_mut().find(|(n, _)| *n == name) {
                    Some((_, s)) => *s += v,
                    None => sums.push((name, v)),
                }
            }
        }
        if let Some(c) = cosine {
            self.cosine_sum += c;
            self.cosines += 1;
        }
        self.steps += 1;
    }

    /// The means: `(terms, groups, cosine)`.
    #[allow(clippy::type_complexity)]
    pub fn finish(
        self,
    ) -> (
        Vec<(&'static str, f64)>,
        Vec<(&'static str, f64)>,
        Option<f64>,
    ) {
        let n = self.steps as f64;
        let mean = |v: Vec<(&'static str, f64)>| v.into_iter().map(|(k, s)| (k, s / n)).collect();
        let cosine = (self.cosines > 0).then(|| self.cosine_sum / self.cosines as f64);
        (mean(self.terms), mean(self.groups), cosine)
    }
}

/// The columns every agent logs beside its own: the regularizer's named terms (SIGReg's real
/// and imaginary parts as `reg_real`, `reg_imag`; the other regularizers' terms have no
/// column), the gradient split, churn, the per-group gradient norms, the consecutive-gradient
/// cosine and the landscape (before, after, seconds) where they were measured.
pub fn shared_columns(
    terms: &[(&'static str, f64)],
    split: Option<GradientSplit>,
    churn: Option<Churn>,
    grad_groups: &[(&'static str, f64)],
    grad_cosine: Option<f64>,
    hessian: Option<&(HessianReport, HessianReport, f64)>,
) -> IterationMetrics {
    let mut m: IterationMetrics = terms
        .iter()
        .filter_map(|&(name, value)| match name {
            "sigreg_real" => Some(("reg_real", value)),
            "sigreg_imag" => Some(("reg_imag", value)),
            _ => None,
        })
        .collect();
    m.extend(split.iter().flat_map(GradientSplit::columns));
    m.extend(churn.iter().flat_map(Churn::columns));
    m.extend(grad_groups.iter().copied());
    m.extend(grad_cosine.map(|c| ("grad_cosine", c)));
    if let Some((before, after, seconds)) = hessian {
        m.extend(crate::landscape::columns(before, false));
        m.extend(crate::landscape::columns(after, true));
        m.push(("hessian_seconds", *seconds));
    }
    m
}

/// How much the regularizer steers a gradient step: with `g` the whole gradient of
/// `task loss + λ·regularizer` before clipping and `g_reg` the gradient of `λ·regularizer`
/// alone, the task's part is `g − g_reg`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GradientSplit {
    /// ‖g − g_reg‖.
    pub task_norm: f64,
    /// ‖g_reg‖.
    pub reg_norm: f64,
    /// cos(g − g_reg, g_reg); 0 when either is 0.
    pub cosine: f64,
}

impl GradientSplit {
    /// The split of the whole gradient `total` with regularizer part `reg`.
    pub fn of(total: &[f32], reg: &[f32]) -> Self {
        let (mut tt, mut rr, mut tr) = (0.0f64, 0.0f64, 0.0f64);
        for (&g, &r) in total.iter().zip(reg) {
            let (t, r) = ((g - r) as f64, r as f64);
            tt += t * t;
            rr += r * r;
            tr += t * r;
        }
        let (task_norm, reg_norm) = (tt.sqrt(), rr.sqrt());
        let cosine = if task_norm > 0.0 && reg_norm > 0.0 {
            tr / (task_norm * reg_norm)
        } else {
            0.0
        };
        Self {
            task_norm,
            reg_norm,
            cosine,
        }
    }

    /// Its metrics columns: `grad_norm_task`, `grad_norm_reg`, `grad_cosine_task_reg`.
    pub fn columns(&self) -> IterationMetrics {
        vec![
            ("grad_norm_task", self.task_norm),
            ("grad_norm_reg", self.reg_norm),
            ("grad_cosine_task_reg", self.cosine),
        ]
    }
}

/// How much one iteration's update changed the agent on a fixed probe batch (the rollout's
/// first observations): its policy and its embedding.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Churn {
    /// PQN: the fraction of probe states whose greedy action changed; PPO: the mean
    /// KL(π_before ‖ π_after).
    pub policy: f64,
    /// The mean cosine distance 1 − cos(z_before, z_after) of the probe states' embeddings.
    pub representation: f64,
}

impl Churn {
    /// From `(Q values, embeddings)` before and after, `actions` Q values per row.
    pub fn of_q(
        before: &(Vec<f32>, Vec<f32>),
        after: &(Vec<f32>, Vec<f32>),
        actions: usize,
    ) -> Self {
        let rows = before.0.len() / actions.max(1);
        let changed = before
            .0
            .chunks_exact(actions)
            .zip(after.0.chunks_exact(actions))
            .filter(|(b, a)| argmax(b) != argmax(a))
            .count();
        Self {
            policy: changed as f64 / rows.max(1) as f64,
            representation: cosine_distance(&before.1, &after.1, rows),
        }
    }

    /// Its metrics columns: `policy_churn`, `repr_churn`.
    pub fn columns(&self) -> IterationMetrics {
        vec![
            ("policy_churn", self.policy),
            ("repr_churn", self.representation),
        ]
    }
}

/// The mean over `rows` rows of 1 − cos(a_i, b_i), computed as ‖â − b̂‖² / 2 of the unit
/// vectors (exactly 0 for equal rows, never negative); a pair with a zero row counts 0 if both
/// are zero, 1 otherwise.
pub(crate) fn cosine_distance(a: &[f32], b: &[f32], rows: usize) -> f64 {
    if rows == 0 {
        return 0.0;
    }
    let d = a.len() / rows;
    let norm = |x: &[f32]| {
        x.iter()
            .map(|&u| (u as f64) * (u as f64))
            .sum::<f64>()
            .sqrt()
    };
    let mut total = 0.0f64;
    for (x, y) in a.chunks_exact(d).zip(b.chunks_exact(d)) {
        let (nx, ny) = (norm(x), norm(y));
        total += if nx > 0.0 && ny > 0.0 {
            x.iter()
                .zip(y)
                .map(|(&u, &v)| (u as f64 / nx - v as f64 / ny).powi(2))
                .sum::<f64>()
                / 2.0
        } else if nx == ny {
            0.0
        } else {
            1.0
        };
    }
    total / rows as f64
}

/// Step counters; with the parameters, optimizer and environments they are the whole state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Counters {
    /// Rollout-and-update iterations done.
    pub iterations: u64,
    /// Environment steps (transitions) collected.
    pub env_steps: u64,
    /// Gradient steps taken.
    pub grad_steps: u64,
}

/// Representation diagnostics at a log point (docs/algorithms.md §3).
#[derive(Debug, Clone)]
pub struct RepresentationReport {
    /// Ranks, spectrum and SIGReg of the embedding.
    pub embedding: Diagnostics,
    /// % of dormant encoder units (τ = 0), a unit being every (channel, row, column) element
    /// of every convolution's output, as the paper's code counts them (docs/algorithms.md §3);
    /// `None` without an encoder.
    pub dormant_encoder_pct: Option<f64>,
    /// % of dormant encoder channels (τ = 0): a channel is dormant when it is 0 at every
    /// position of every sample; `None` without an encoder.
    pub dormant_encoder_channel_pct: Option<f64>,
    /// % of dormant trunk units (τ = 0), over all trunk layers.
    pub dormant_trunk_pct: f64,
}

/// A value an observation buffer holds: `f32`, or `u8` where the environment makes bytes
/// (Atari frames). Either widens to `f32` exactly.
pub(crate) trait ObsValue: Copy + Send + Sync {
    /// `src` into `dst` (of the same length) as `f32`.
    fn widen(src: &[Self], dst: &mut [f32]);
}

impl ObsValue for f32 {
    fn widen(src: &[f32], dst: &mut [f32]) {
        dst.copy_from_slice(src);
    }
}

impl ObsValue for u8 {
    fn widen(src: &[u8], dst: &mut [f32]) {
        for (d, &s) in dst.iter_mut().zip(src) {
            *d = f32::from(s);
        }
    }
}

/// Rows `rows` of `src` (`row_len` values each) into `dst` as `f32`, in that order: a
/// minibatch's observations. Large gathers (Atari frames, 14 MB for 128 rows) run on the pool.
pub(crate) fn gather_rows<T: ObsValue>(dst: &mut [f32], src: &[T], row_len: usize, rows: &[usize]) {
    use rayon::prelude::*;
    let copy = |(d, &i): (&mut [f32], &usize)| {
        T::widen(&src[i * row_len..(i + 1) * row_len], d);
    };
    let dst = &mut dst[..rows.len() * row_len];
    if row_len == 0 {
        return;
    }
    if dst.len() < 1 << 18 {
        dst.chunks_exact_mut(row_len).zip(rows).for_each(copy);
    } else {
        dst.par_chunks_exact_mut(row_len).zip(rows).for_each(copy);
    }
}

/// `samples` distinct rows (at most all) of a `[rows, obs_size]` buffer, drawn from `rng`: the
/// observations (as `f32`) and their count.
pub(crate) fn sample_rows<T: ObsValue>(
    buffer: &[T],
    obs_size: usize,
    samples: usize,
    rng: &mut impl rand::Rng,
) -> (Vec<f32>, usize) {
    let available = buffer.len() / obs_size.max(1);
    let take = samples.min(available);
    // Distinct indices: a partial Fisher–Yates.
    let mut idx: Vec<usize> = (0..available).collect();
    for k in 0..take {
        let j = rng.random_range(k..available);
        idx.swap(k, j);
    }
    let mut obs = vec![0.0; take * obs_size];
    gather_rows(&mut obs, buffer, obs_size, &idx[..take]);
    (obs, take)
}

/// The diagnostics of `take` observations through the CPU fast path.
pub(crate) fn host_report(
    host: &HostQNet,
    params: &[f32],
    obs: &[f32],
    take: usize,
    probe: &SigReg,
    step: u64,
) -> Result<RepresentationReport, AgentError> {
    let fwd = host.forward(params, obs, take);
    let width = fwd.embedding().len() / take;
    let embedding =
        Embeddings::from_f32(take, width, fwd.embedding()).map_err(AgentError::Geometry)?;
    let encoder = fwd.encoder_activations(host);
    let trunk = fwd
        .trunk_activations(host)
        .into_iter()
        .map(|(data, rows, cols)| {
            Embeddings::from_f32(rows, cols, &data).map_err(AgentError::Geometry)
        })
        .collect::<Result<Vec<_>, _>>()?;
    summarize(&embedding, &encoder, &trunk, probe, step)
}

/// The report from host matrices: embedding, encoder and trunk activations.
pub(crate) fn summarize(
    embedding: &Embeddings,
    encoder: &[ConvActivations],
    trunk: &[Embeddings],
    probe: &SigReg,
    step: u64,
) -> Result<RepresentationReport, AgentError> {
    let embedding = Diagnostics::compute(embedding, probe, step).map_err(AgentError::Geometry)?;
    // An encoder layer's units are its elements, or on their own its channels.
    let mut per_element = Vec::with_capacity(encoder.len());
    let mut per_channel = Vec::with_capacity(encoder.len());
    for a in encoder {
        let positions = a.data.len() / (a.batch * a.channels).max(1);
        per_element.push(
            Embeddings::from_f32(a.batch, positions * a.channels, a.data)
                .map_err(AgentError::Geometry)?,
        );
        per_channel.push(
            Embeddings::from_f32(a.batch * positions, a.channels, a.data)
                .map_err(AgentError::Geometry)?,
        );
    }
    let encoder_pct = |layers: &[Embeddings]| (!layers.is_empty()).then(|| dormant_pct(layers));
    let dormant_encoder_pct = encoder_pct(&per_element);
    let dormant_encoder_channel_pct = encoder_pct(&per_channel);
    Ok(RepresentationReport {
        embedding,
        dormant_encoder_pct,
        dormant_encoder_channel_pct,
        dormant_trunk_pct: dormant_pct(trunk),
    })
}

/// % of dormant units (τ = 0) over `layers`, each a `[samples, units]` matrix, pooled by
/// their unit counts.
fn dormant_pct(layers: &[Embeddings]) -> f64 {
    let mut dormant = 0.0;
    let mut units = 0.0;
    for a in layers {
        let width = a.cols() as f64;
        dormant += isorl_geometry::diagnostics::dormancy(a).dormant_fraction * width;
        units += width;
    }
    100.0 * dormant / units.max(1.0)
}

/// Index of the largest value (the first on ties).
pub(crate) fn argmax(values: &[f32]) -> u32 {
    let mut best = 0;
    for (i, &v) in values.iter().enumerate() {
        if v > values[best] {
            best = i;
        }
    }
    best as u32
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The group norms and the cosine side by side on the pool, and the clip factor from the
    /// cosine's sum of squares, give the numbers of `group_norms`, `cosine` and
    /// `clip_global_norm` in turn, bit for bit, on any pool.
    #[test]
    fn measuring_side_by_side_gives_the_numbers_of_measuring_in_turn() {
        let n = PARALLEL_MEASURES + 37;
        let g: Vec<f32> = (0..n)
            .map(|i| ((i * 7919) % 1001) as f32 * 1e-3 - 0.5)
            .collect();
        let prev: Vec<f32> = (0..n).map(|i| ((i * 31) % 17) as f32 - 8.0).collect();
        let groups = vec![
            ("grad_norm_a", vec![(0, 1000), (5000, 70_000)]),
            ("grad_norm_b", vec![(70_000, n)]),
        ];
        let mut kept = PreviousGradient::default();
        kept.cosine(&prev);
        kept.keep(&mut prev.clone());
        let mut clipped = g.clone();
        let want_groups = group_norms(&groups, &clipped);
        let (want_cosine, _) = kept.cosine(&clipped);
        let want_norm = crate::optim::clip_global_norm(&mut clipped, Some(1.0));
        assert!(want_norm > 1.0, "the test gradient must be clipped");
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let mut p = PreviousGradient::default();
            p.cosine(&prev);
            p.keep(&mut prev.clone());
            let m = pool.install(|| measure_gradient(&groups, &mut p, &g, Some(1.0)));
            assert_eq!(m.groups, want_groups, "{threads} threads");
            assert_eq!(m.cosine, want_cosine, "{threads} threads");
            assert_eq!(m.norm.to_bits(), want_norm.to_bits(), "{threads} threads");
            let c = m.clip.expect("over the norm");
            assert!(
                g.iter()
                    .zip(&clipped)
                    .all(|(a, b)| (a * c).to_bits() == b.to_bits()),
                "{threads} threads: the clip factor gives another gradient"
            );
            // Once kept, the unclipped gradient is the next step's cosine partner, and the
            // buffer handed back is as long as it.
            let mut buffer = g.clone();
            p.keep(&mut buffer);
            assert_eq!(buffer.len(), n);
            let mut after = kept.clone();
            after.cosine(&g);
            after.keep(&mut g.clone());
            assert_eq!(p.cosine(&prev).0, after.cosine(&prev).0);
            assert!(p.cosine(&prev).0.is_some());
            p.clear();
            assert_eq!(p.cosine(&prev).0, None, "a cleared gradient has no cosine");
        }
    }
}
