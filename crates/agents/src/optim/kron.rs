//! Kron: preconditioned SGD with a Kronecker-factored preconditioner (Li 2018, "Preconditioned
//! stochastic gradient descent"; Li 2024, "Stochastic Hessian fittings with Lie groups"), with
//! the semantics of the PyPI package `kron-torch` 0.3.3 (`kron_torch/kron.py`), the one the
//! paper's code calls (asahebpa/IsoGaussian-DRL `utils/utils.py`, `get_optimizer`).
//!
//! Each parameter is viewed as a matrix `G` (`m × n`; a vector is one factor, a tensor of more
//! than two dimensions is merged to two, as `Kron.step` merges them). Every dimension has a
//! factor `Qᵢ`: upper triangular (`scale^(1/ndim) · I` at the start) when its size is in
//! 2..=`max_size_triangular` and the parameter has at least `min_ndim_triangular` dimensions,
//! a diagonal otherwise. One step (`Kron.step`):
//! 1. momentum `m ← β m + (1 − β) g`, debiased `m̂ = m / (1 − βᵗ)`;
//! 2. on preconditioner-update steps (`_update_precond`): a Gaussian probe `V`, `m̂ += √ε_f32 ·
//!    mean|m̂| · V`; `A = Q₀ m̂ Q₁ᵀ`, `B = Q₀⁻ᵀ V Q₁⁻¹` (triangular solves); for each factor
//!    the whitening gradient `A Aᵀ − B Bᵀ` (contracted over the other dimension), scaled by
//!    the preconditioner lr over a step-size bound — `max |A Aᵀ + B Bᵀ|` for a diagonal, the
//!    one-step power-iteration lower bound of its spectral norm (`_lb`) for a triangle, whose
//!    update is kept upper triangular and multiplied into `Q` on the left;
//! 3. the update `P m̂ = Q₀ᵀ Q₀ m̂ Q₁ᵀ Q₁` (`_precond_grad`), its RMS clipped to 1.1
//!    (`_clip_update_rms`), weight decay added for parameters of ≥ 2 dimensions, `p ← p − lr ·
//!    update`.
//!
//! Whether a step updates the preconditioner follows the package's deterministic counter on
//! its probability schedule (1 for `flat_start` steps, then `exp(−decay (n − flat_start))`,
//! floored at `min`): a counter counts steps and an update happens, resetting it, once it
//! reaches `1 / probability`. About one update in a hundred also balances the factors of each
//! matrix to the geometric mean of their max-norms (`_balance_Q`). docs/algorithms.md §4 has
//! the formulas.
//!
//! The probes and the balancing coin come from a [`KronNoise`]; in training it is the run's
//! seeded stream for the step ([`crate::optim::OptimizerState::seed`]), so a run is
//! reproducible and resumes exactly. The state is self-describing named tensors:
//! `<param>/momentum` (the parameter's shape), `<param>/q0`, `<param>/q1` (`[d, d]` triangles or
//! `[d]` diagonals) and `kron/update_counter`.

use faer::linalg::matmul::triangular::{matmul as structured_matmul, BlockStructure};
use faer::linalg::triangular_solve::solve_lower_triangular_in_place;
use faer::{Accum, MatMut, MatRef, Par};
use rand::RngExt;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use super::{Optimizer, OptimizerState, StateTensor};
use crate::host_ops::{par, sized};
use crate::params::ParamLayout;

/// Kron's hyper-parameters beyond the momentum (`beta1` of the optimizer table) and the
/// learning rate; the defaults are kron-torch 0.3.3's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KronConfig {
    /// Decoupled weight decay on parameters of ≥ 2 dimensions (added to the preconditioned
    /// update, so it is scaled by the learning rate).
    pub weight_decay: f64,
    /// Largest dimension given a triangular factor; larger ones get a diagonal.
    pub max_size_triangular: usize,
    /// Parameters with fewer dimensions get diagonal factors only (2: biases and norms).
    pub min_ndim_triangular: usize,
    /// Step size of the preconditioner's fit.
    pub precond_lr: f64,
    /// The preconditioner's initial scale (each of `ndim` factors starts at `scale^(1/ndim)`).
    pub precond_init_scale: f64,
    /// Fit the preconditioner to the debiased momentum (true) or to the raw gradient.
    pub momentum_into_precond_update: bool,
    /// Probability schedule of a preconditioner update: starts at this value …
    pub update_prob_max: f64,
    /// … is floored at this one …
    pub update_prob_min: f64,
    /// … decays at this rate per step …
    pub update_prob_decay: f64,
    /// … after this many steps at the start.
    pub update_prob_flat_start: f64,
}

impl Default for KronConfig {
    fn default() -> Self {
        Self {
            weight_decay: 0.0,
            max_size_triangular: 8192,
            min_ndim_triangular: 2,
            precond_lr: 0.1,
            precond_init_scale: 1.0,
            momentum_into_precond_update: true,
            update_prob_max: 1.0,
            update_prob_min: 0.03,
            update_prob_decay: 0.001,
            update_prob_flat_start: 500.0,
        }
    }
}

impl KronConfig {
    /// Whether every setting is kron-torch's default.
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// Every value in its range; `prefix` names the table in messages.
    pub fn check(&self, prefix: &str) -> Result<(), String> {
        let positive = [
            ("precond_lr", self.precond_lr),
            ("precond_init_scale", self.precond_init_scale),
        ];
        for (key, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!(
                    "{prefix}.kron.{key}: {v} must be a positive number"
                ));
            }
        }
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            return Err(format!(
                "{prefix}.kron.weight_decay: {} must be ≥ 0",
                self.weight_decay
            ));
        }
        let (lo, hi) = (self.update_prob_min, self.update_prob_max);
        if !(lo > 0.0 && lo <= hi && hi <= 1.0) {
            return Err(format!(
                "{prefix}.kron: update_prob_min {lo} and update_prob_max {hi} must satisfy 0 < min ≤ max ≤ 1"
            ));
        }
        if !(self.update_prob_decay.is_finite() && self.update_prob_decay >= 0.0) {
            return Err(format!(
                "{prefix}.kron.update_prob_decay: {} must be ≥ 0",
                self.update_prob_decay
            ));
        }
        if !self.update_prob_flat_start.is_finite() {
            return Err(format!(
                "{prefix}.kron.update_prob_flat_start: {} must be a number",
                self.update_prob_flat_start
            ));
        }
        Ok(())
    }

    /// The update probability at step `n` (0-based), in f32 as the package computes it.
    pub fn update_probability(&self, n: u64) -> f32 {
        let (max, min) = (self.update_prob_max as f32, self.update_prob_min as f32);
        let x = -(self.update_prob_decay as f32) * (n as f32 - self.update_prob_flat_start as f32);
        (max * x.exp()).clamp(min, max)
    }
}

/// The random draws of a Kron step.
pub trait KronNoise {
    /// The balancing coin, drawn once at the start of every step: uniform in [0, 1).
    fn coin(&mut self) -> f64;
    /// A Gaussian probe for one parameter (standard normals), drawn on update steps in
    /// parameter order.
    fn probe(&mut self, out: &mut [f32]);
}

/// The run's seeded stream for one step.
pub struct SeededNoise(rand::rngs::ChaCha12Rng);

impl SeededNoise {
    /// The draws of step `step` of an optimizer seeded with `seed`.
    pub fn new(seed: u64, step: u64) -> Self {
        Self(isorl_geometry::rng::stream(seed, step, KRON_NOISE))
    }
}

/// Purpose tag of Kron's random draws.
const KRON_NOISE: u64 = 0x4b52_4f4e_5052_4f42;

impl KronNoise for SeededNoise {
    fn coin(&mut self) -> f64 {
        self.0.random::<f64>()
    }

    fn probe(&mut self, out: &mut [f32]) {
        for v in out {
            *v = StandardNormal.sample(&mut self.0);
        }
    }
}

/// Kron with momentum decay `beta1`.
#[derive(Debug, Clone, PartialEq)]
pub struct Kron {
    /// Momentum decay β.
    pub beta1: f64,
    /// The rest of its hyper-parameters.
    pub config: KronConfig,
}

/// The name of the update counter's tensor.
const COUNTER: &str = "kron/update_counter";

/// Balancing happens when the step's coin falls below this (kron-torch's fixed 0.01).
const BALANCE_PROB: f64 = 0.01;

/// The preconditioned update's RMS is clipped to this (kron-torch's fixed 1.1).
const MAX_UPDATE_RMS: f32 = 1.1;

/// A parameter viewed as the matrix Kron works on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Matrix {
    rows: usize,
    cols: usize,
}

/// The 2-D view of a parameter of `shape` (`Kron.step`'s merge: of `[∏ shape[..-1], last]` and
/// `[first, ∏ shape[1..]]`, the one whose second size minus its first is smaller); a vector is
/// `[n, 1]` with one factor.
fn merged(shape: &[usize]) -> Matrix {
    match shape.len() {
        0 => Matrix { rows: 1, cols: 1 },
        1 => Matrix {
            rows: shape[0],
            cols: 1,
        },
        2 => Matrix {
            rows: shape[0],
            cols: shape[1],
        },
        _ => {
            let last = shape[shape.len() - 1];
            let first = shape[0];
            let all: usize = shape.iter().product();
            let (a, b) = (all / last, last);
            let (c, d) = (first, all / first);
            if (b as i64 - a as i64) <= (d as i64 - c as i64) {
                Matrix { rows: a, cols: b }
            } else {
                Matrix { rows: c, cols: d }
            }
        }
    }
}

impl Kron {
    /// Whether a dimension of `size` of a parameter with `ndim` (merged) dimensions gets a
    /// triangular factor.
    fn triangular(&self, size: usize, ndim: usize) -> bool {
        size > 1
            && size <= self.config.max_size_triangular
            && ndim >= self.config.min_ndim_triangular
    }

    /// One step with the draws of `noise` (see [`KronNoise`]); [`Optimizer::step`] uses the run's
    /// seeded stream.
    pub fn step_with(
        &self,
        state: &mut OptimizerState,
        params: &mut [f32],
        grads: &[f32],
        lr: f64,
        noise: &mut impl KronNoise,
    ) {
        WORKSPACE.with_borrow_mut(|workspaces| {
            self.step_in(state, params, (grads, lr), noise, workspaces)
        })
    }

    /// [`Kron::step_with`] on this thread's scratch buffers.
    fn step_in(
        &self,
        state: &mut OptimizerState,
        params: &mut [f32],
        (grads, lr): (&[f32], f64),
        noise: &mut impl KronNoise,
        workspaces: &mut Vec<Workspace>,
    ) {
        assert_eq!(params.len(), grads.len(), "one gradient per parameter");
        let cfg = &self.config;
        // The schedule's counter (`Kron.step`: `_update_counter`, `_prob_step`).
        let prob = cfg.update_probability(state.step);
        let counter = &mut state.tensors[0];
        debug_assert_eq!(counter.name, COUNTER);
        counter.data[0] += 1.0;
        let update = counter.data[0] >= 1.0 / prob;
        if update {
            counter.data[0] = 0.0;
        }
        let balance = noise.coin() < BALANCE_PROB && update;
        state.step += 1;
        let t = state.step as i32;
        let beta = self.beta1;
        let debias = (1.0 - beta.powi(t)) as f32;
        let (bf, one_minus_b) = (beta as f32, (1.0 - beta) as f32);
        let mut at = 0;
        let mut i = 1;
        let mut param = 0;
        while i < state.tensors.len() {
            if workspaces.len() <= param {
                workspaces.push(Workspace::default());
            }
            let ws = &mut workspaces[param];
            param += 1;
            let ndim = state.tensors[i].shape.len();
            let mat = merged(&state.tensors[i].shape);
            let n = mat.rows * mat.cols;
            let factors = if ndim >= 2 { 2 } else { 1 };
            let (ps, gs) = (&mut params[at..at + n], &grads[at..at + n]);
            at += n;
            let (m_tensor, rest) = state.tensors[i..].split_first_mut().expect("a momentum");
            sized(&mut ws.g_hat, n);
            for ((mv, &g), gh) in m_tensor.data.iter_mut().zip(gs).zip(&mut ws.g_hat) {
                *mv = *mv * bf + one_minus_b * g;
                *gh = *mv / debias;
            }
            let qs = &mut rest[..factors];
            if factors == 2 && balance {
                balance_factors(qs);
            }
            if update {
                sized(&mut ws.probe, n);
                noise.probe(&mut ws.probe);
                // Fitted to the debiased momentum (which keeps the probe's jitter, as in the
                // package) or to a copy of the raw gradient.
                let precond_lr = cfg.precond_lr as f32;
                if cfg.momentum_into_precond_update {
                    let mut fitted = std::mem::take(&mut ws.g_hat);
                    update_preconditioner(qs, mat, &mut fitted, precond_lr, ws);
                    ws.g_hat = fitted;
                } else {
                    let mut raw = std::mem::take(&mut ws.raw);
                    raw.clear();
                    raw.extend_from_slice(gs);
                    update_preconditioner(qs, mat, &mut raw, precond_lr, ws);
                    ws.raw = raw;
                }
            }
            precondition(qs, mat, ws);
            clip_rms(&mut ws.pre);
            let wd = cfg.weight_decay as f32;
            let step = -(lr as f32);
            if wd != 0.0 && ndim >= 2 {
                for (p, u) in ps.iter_mut().zip(&ws.pre) {
                    *p += step * (u + wd * *p);
                }
            } else {
                for (p, u) in ps.iter_mut().zip(&ws.pre) {
                    *p += step * u;
                }
            }
            i += 1 + factors;
        }
        assert_eq!(at, params.len(), "optimizer state of another size");
    }
}

/// Scratch buffers of one parameter's update, kept from step to step (a wide layer's factors
/// are megabytes; fresh or resized buffers would be fresh zeroed pages every step).
#[derive(Debug, Default)]
struct Workspace {
    /// The debiased momentum (plus the probe's jitter on fit steps).
    g_hat: Vec<f32>,
    /// The raw gradient, when the preconditioner is fitted to it.
    raw: Vec<f32>,
    probe: Vec<f32>,
    /// `A`, `B` of the fit, and a product's intermediate.
    a: Vec<f32>,
    b: Vec<f32>,
    tmp: Vec<f32>,
    /// The preconditioned update.
    pre: Vec<f32>,
    /// Per factor.
    factors: [FactorScratch; 2],
}

/// A factor's Gram matrices of `A` and `B` (upper halves), its step, and `step · Q`.
#[derive(Debug, Default)]
struct FactorScratch {
    gram_a: Vec<f32>,
    gram_b: Vec<f32>,
    term: Vec<f32>,
    delta: Vec<f32>,
}

thread_local! {
    /// One [`Workspace`] per parameter, in parameter order.
    static WORKSPACE: std::cell::RefCell<Vec<Workspace>> = const { std::cell::RefCell::new(Vec::new()) };
}

impl Optimizer for Kron {
    fn init(&self, layout: &ParamLayout) -> OptimizerState {
        let mut tensors = vec![StateTensor {
            name: COUNTER.into(),
            shape: vec![1],
            data: vec![0.0],
        }];
        for slot in &layout.slots {
            tensors.push(StateTensor::zeros(&slot.name, "momentum", &slot.shape));
            let mat = merged(&slot.shape);
            let dims: Vec<usize> = if slot.shape.len() >= 2 {
                vec![mat.rows, mat.cols]
            } else {
                vec![mat.rows]
            };
            let scale = self.config.precond_init_scale.powf(1.0 / dims.len() as f64) as f32;
            for (k, &d) in dims.iter().enumerate() {
                let role = format!("q{k}");
                let mut q = if self.triangular(d, dims.len()) {
                    StateTensor::zeros(&slot.name, &role, &[d, d])
                } else {
                    StateTensor::zeros(&slot.name, &role, &[d])
                };
                if q.shape.len() == 2 {
                    (0..d).for_each(|j| q.data[j * d + j] = scale);
                } else {
                    q.data.fill(scale);
                }
                tensors.push(q);
            }
        }
        OptimizerState {
            step: 0,
            tensors,
            seed: 0,
        }
    }

    fn step(&self, state: &mut OptimizerState, params: &mut [f32], grads: &[f32], lr: f64) {
        let mut noise = SeededNoise::new(state.seed, state.step);
        self.step_with(state, params, grads, lr, &mut noise);
    }
}

/// Max |x| (the ∞-norm of the flattened tensor, as `Tensor.norm(inf)`).
fn max_abs(x: &[f32]) -> f32 {
    x.iter().fold(0.0f32, |a, v| a.max(v.abs()))
}

/// Scales the factors of one matrix to the geometric mean of their max-norms
/// (`_balance_Q`): their Kronecker product is unchanged.
fn balance_factors(qs: &mut [StateTensor]) {
    let norms: Vec<f32> = qs.iter().map(|q| max_abs(&q.data)).collect();
    let mean_log = norms.iter().map(|n| n.ln()).sum::<f32>() / norms.len() as f32;
    let geometric_mean = mean_log.exp();
    for (q, n) in qs.iter_mut().zip(norms) {
        let s = geometric_mean / n;
        q.data.iter_mut().for_each(|v| *v *= s);
    }
}

fn view(data: &[f32], rows: usize, cols: usize) -> MatRef<'_, f32> {
    MatRef::from_row_major_slice(data, rows, cols)
}

fn view_mut(data: &mut [f32], rows: usize, cols: usize) -> MatMut<'_, f32> {
    MatMut::from_row_major_slice_mut(data, rows, cols)
}

/// `out = alpha · lhs · rhs` (`m × k` times `k × n`) where the structures say which halves
/// of each matter: a product with one triangle costs half a dense one, of two a sixth. Only
/// `out`'s `dst` half is written.
fn product(
    out: &mut Vec<f32>,
    dst: BlockStructure,
    (lhs, lhs_structure): (MatRef<'_, f32>, BlockStructure),
    (rhs, rhs_structure): (MatRef<'_, f32>, BlockStructure),
    alpha: f32,
) {
    let (m, k, n) = (lhs.nrows(), lhs.ncols(), rhs.ncols());
    sized(out, m * n);
    structured_matmul(
        view_mut(out, m, n),
        dst,
        Accum::Replace,
        lhs,
        lhs_structure,
        rhs,
        rhs_structure,
        alpha,
        par(m, k, n),
    );
}

use BlockStructure::{Rectangular, TriangularLower, TriangularUpper};

/// Is a factor a triangle (`[d, d]`) rather than a diagonal (`[d]`)?
fn is_triangle(q: &StateTensor) -> bool {
    q.shape.len() == 2
}

/// `out = Q x` for the left factor (`x` is `rows × cols`).
fn left_multiply(out: &mut Vec<f32>, q: &StateTensor, x: &[f32], mat: Matrix) {
    let Matrix { rows, cols } = mat;
    if is_triangle(q) {
        product(
            out,
            Rectangular,
            (view(&q.data, rows, rows), TriangularUpper),
            (view(x, rows, cols), Rectangular),
            1.0,
        );
    } else {
        out.clear();
        for (row, &s) in x.chunks_exact(cols).zip(&q.data) {
            out.extend(row.iter().map(|v| v * s));
        }
    }
}

/// `x ← x Qᵀ` for the right factor; `tmp` is scratch.
fn right_multiply_t(x: &mut Vec<f32>, tmp: &mut Vec<f32>, q: &StateTensor, mat: Matrix) {
    let Matrix { rows, cols } = mat;
    if is_triangle(q) {
        product(
            tmp,
            Rectangular,
            (view(x, rows, cols), Rectangular),
            (view(&q.data, cols, cols).transpose(), TriangularLower),
            1.0,
        );
        std::mem::swap(x, tmp);
    } else {
        for row in x.chunks_exact_mut(cols) {
            row.iter_mut().zip(&q.data).for_each(|(v, s)| *v *= s);
        }
    }
}

/// `A = Q₀ G Q₁ᵀ` into `ws.a` and `B = Q₀⁻ᵀ V Q₁⁻¹` into `ws.b` (`_calc_A_and_conjB`, after
/// the probe's jitter was added to G).
fn whitening_pair(qs: &[StateTensor], mat: Matrix, g: &[f32], ws: &mut Workspace) {
    let Matrix { rows, cols } = mat;
    left_multiply(&mut ws.a, &qs[0], g, mat);
    if let Some(q1) = qs.get(1) {
        right_multiply_t(&mut ws.a, &mut ws.tmp, q1, mat);
    }
    let b = &mut ws.b;
    b.clear();
    b.extend_from_slice(&ws.probe);
    // B ← Q₀⁻ᵀ B: solve Q₀ᵀ X = B (Q₀ᵀ is lower triangular).
    let q0 = &qs[0];
    if is_triangle(q0) {
        solve_lower_triangular_in_place(
            view(&q0.data, rows, rows).transpose(),
            view_mut(b, rows, cols),
            Par::Seq,
        );
    } else {
        for (row, &s) in b.chunks_exact_mut(cols).zip(&q0.data) {
            row.iter_mut().for_each(|x| *x /= s);
        }
    }
    // B ← B Q₁⁻¹: Bᵀ ← Q₁⁻ᵀ Bᵀ.
    if let Some(q1) = qs.get(1) {
        if is_triangle(q1) {
            solve_lower_triangular_in_place(
                view(&q1.data, cols, cols).transpose(),
                view_mut(b, rows, cols).transpose_mut(),
                Par::Seq,
            );
        } else {
            for row in b.chunks_exact_mut(cols) {
                row.iter_mut().zip(&q1.data).for_each(|(x, s)| *x /= s);
            }
        }
    }
}

/// `x xᵀ` contracted over the dimension other than factor `k`'s: into `out`, the upper half
/// of the `[d, d]` Gram matrix for a triangle, its diagonal `[d]` for a diagonal factor.
fn gram(out: &mut Vec<f32>, x: &[f32], mat: Matrix, k: usize, triangle: bool) {
    let Matrix { rows, cols } = mat;
    let xm = view(x, rows, cols);
    match (k, triangle) {
        (0, true) => product(
            out,
            TriangularUpper,
            (xm, Rectangular),
            (xm.transpose(), Rectangular),
            1.0,
        ),
        (_, true) => product(
            out,
            TriangularUpper,
            (xm.transpose(), Rectangular),
            (xm, Rectangular),
            1.0,
        ),
        (0, false) => {
            out.clear();
            out.extend(
                x.chunks_exact(cols)
                    .map(|r| r.iter().map(|v| v * v).sum::<f32>()),
            );
        }
        (_, false) => {
            out.clear();
            out.resize(cols, 0.0);
            for r in x.chunks_exact(cols) {
                out.iter_mut().zip(r).for_each(|(o, v)| *o += v * v);
            }
        }
    }
}

/// `y = S x` for the symmetric `S` of which `upper` holds the upper half (`d × d`), each
/// entry divided by `scale` as it is read.
fn symmetric_matvec(upper: &[f32], d: usize, scale: f32, x: &[f32]) -> Vec<f32> {
    let mut y = vec![0.0f32; d];
    for i in 0..d {
        let row = &upper[i * d..(i + 1) * d];
        let xi = x[i];
        let mut acc = row[i] / scale * xi;
        for j in i + 1..d {
            let v = row[j] / scale;
            acc += v * x[j];
            y[j] += v * xi;
        }
        y[i] += acc;
    }
    y
}

/// The one-step power-iteration lower bound of the spectral norm of the symmetric matrix
/// whose upper half is `upper` (`d × d`) and max-norm `max_abs` (`_lb`): scale by the
/// max-norm, start from the column of largest norm `c`, `x = cᵀS / ‖cᵀS‖`, bound `‖S x‖`.
fn spectral_lower_bound(upper: &[f32], d: usize, max_abs: f32) -> f32 {
    // Column norms² of the scaled matrix, from its upper half (column j = row j).
    let mut col_sq = vec![0.0f32; d];
    for i in 0..d {
        let row = &upper[i * d..(i + 1) * d];
        let v = row[i] / max_abs;
        col_sq[i] += v * v;
        for j in i + 1..d {
            let v = row[j] / max_abs;
            let v2 = v * v;
            col_sq[i] += v2;
            col_sq[j] += v2;
        }
    }
    let mut best = 0;
    for (j, &c) in col_sq.iter().enumerate() {
        if c > col_sq[best] {
            best = j;
        }
    }
    let column: Vec<f32> = (0..d)
        .map(|i| {
            let (r, c) = if i <= best { (i, best) } else { (best, i) };
            upper[r * d + c] / max_abs
        })
        .collect();
    let mut x = symmetric_matvec(upper, d, max_abs, &column);
    let norm = x.iter().map(|v| v * v).sum::<f32>().sqrt();
    x.iter_mut().for_each(|v| *v /= norm);
    let sx = symmetric_matvec(upper, d, max_abs, &x);
    sx.iter().map(|v| v * v).sum::<f32>().sqrt() * max_abs
}

/// One fit of the factors to the pair (`g` + jitter, probe) (`_update_precond`); `g` gets the
/// probe's small multiple added, as in the package (the preconditioned update then uses it).
fn update_preconditioner(
    qs: &mut [StateTensor],
    mat: Matrix,
    g: &mut [f32],
    lr: f32,
    ws: &mut Workspace,
) {
    let mean_abs = (g.iter().map(|x| x.abs() as f64).sum::<f64>() / g.len() as f64) as f32;
    let jitter = f32::EPSILON.sqrt() * mean_abs;
    g.iter_mut()
        .zip(&ws.probe)
        .for_each(|(x, n)| *x += jitter * n);
    whitening_pair(qs, mat, g, ws);
    for (k, q) in qs.iter_mut().enumerate() {
        let triangle = is_triangle(q);
        let fs = &mut ws.factors[k];
        gram(&mut fs.gram_a, &ws.a, mat, k, triangle);
        gram(&mut fs.gram_b, &ws.b, mat, k, triangle);
        let (ga, gb) = (&fs.gram_a, &fs.gram_b);
        if !triangle {
            // T₁ = lr (⟨A⟩ − ⟨B⟩), T₂ = ⟨A⟩ + ⟨B⟩; Q ← Q − T₁ Q / max|T₂|.
            let norm = ga
                .iter()
                .zip(gb)
                .fold(0.0f32, |m, (a, b)| m.max((a + b).abs()));
            let denom = norm.max(f32::MIN_POSITIVE);
            for ((a, b), qv) in ga.iter().zip(gb).zip(&mut q.data) {
                let t1 = (a - b) * lr;
                *qv -= t1 * (*qv / denom);
            }
            continue;
        }
        // Upper halves only: T₁ (kept upper triangular, as `torch.triu`) into `term`, T₂ into
        // `gram_a` in place.
        let d = q.shape[0];
        sized(&mut fs.term, d * d);
        let mut norm = 0.0f32;
        for i in 0..d {
            let r = i * d..(i + 1) * d;
            let (ga_row, gb_row, t_row) = (
                &mut fs.gram_a[r.clone()],
                &fs.gram_b[r.clone()],
                &mut fs.term[r],
            );
            for j in i..d {
                let (a, b) = (ga_row[j], gb_row[j]);
                t_row[j] = (a - b) * lr;
                let t2 = a + b;
                ga_row[j] = t2;
                norm = norm.max(t2.abs());
            }
        }
        let bound = if norm > 0.0 {
            spectral_lower_bound(&fs.gram_a, d, norm)
        } else {
            norm
        };
        let denom = bound.max(f32::MIN_POSITIVE);
        // Q ← Q − (T₁ / bound) Q: an upper triangle times an upper triangle.
        product(
            &mut fs.delta,
            TriangularUpper,
            (view(&fs.term, d, d), TriangularUpper),
            (view(&q.data, d, d), TriangularUpper),
            1.0 / denom,
        );
        for i in 0..d {
            let r = i * d + i..(i + 1) * d;
            q.data[r.clone()]
                .iter_mut()
                .zip(&fs.delta[r])
                .for_each(|(qv, dv)| *qv -= dv);
        }
    }
}

/// `Q₀ᵀ Q₀ G Q₁ᵀ Q₁` of `ws.g_hat` into `ws.pre` (`_precond_grad`).
fn precondition(qs: &[StateTensor], mat: Matrix, ws: &mut Workspace) {
    let Matrix { rows, cols } = mat;
    let q0 = &qs[0];
    if is_triangle(q0) {
        left_multiply(&mut ws.tmp, q0, &ws.g_hat, mat);
        product(
            &mut ws.pre,
            Rectangular,
            (view(&q0.data, rows, rows).transpose(), TriangularLower),
            (view(&ws.tmp, rows, cols), Rectangular),
            1.0,
        );
    } else {
        ws.pre.clear();
        for (row, &s) in ws.g_hat.chunks_exact(cols).zip(&q0.data) {
            ws.pre.extend(row.iter().map(|v| v * (s * s)));
        }
    }
    if let Some(q1) = qs.get(1) {
        if is_triangle(q1) {
            right_multiply_t(&mut ws.pre, &mut ws.tmp, q1, mat);
            product(
                &mut ws.tmp,
                Rectangular,
                (view(&ws.pre, rows, cols), Rectangular),
                (view(&q1.data, cols, cols), TriangularUpper),
                1.0,
            );
            std::mem::swap(&mut ws.pre, &mut ws.tmp);
        } else {
            for row in ws.pre.chunks_exact_mut(cols) {
                row.iter_mut().zip(&q1.data).for_each(|(v, s)| *v *= s * s);
            }
        }
    }
}

/// Scales `u` so its RMS is at most [`MAX_UPDATE_RMS`] (`_clip_update_rms`).
fn clip_rms(u: &mut [f32]) {
    let mean_sq = (u.iter().map(|v| (v * v) as f64).sum::<f64>() / u.len() as f64) as f32;
    let factor = (MAX_UPDATE_RMS / (mean_sq.sqrt() + 1e-12)).min(1.0);
    u.iter_mut().for_each(|v| *v *= factor);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dimensions_merge_as_the_package_merges_them() {
        // A conv weight [out, in, kh, kw] = [4, 3, 3, 3]: [36, 3] (3 − 36 ≤ 27 − 4).
        assert_eq!(merged(&[4, 3, 3, 3]), Matrix { rows: 36, cols: 3 });
        // [2, 3, 50]: [6, 50] has 44, [2, 150] has 148: the first.
        assert_eq!(merged(&[2, 3, 50]), Matrix { rows: 6, cols: 50 });
        // [64, 2, 2]: [128, 2] has −126, [64, 4] has −60: the first again.
        assert_eq!(merged(&[64, 2, 2]), Matrix { rows: 128, cols: 2 });
        assert_eq!(merged(&[7]), Matrix { rows: 7, cols: 1 });
    }

    #[test]
    fn the_update_probability_is_flat_then_decays_to_its_floor() {
        let cfg = KronConfig::default();
        assert_eq!(cfg.update_probability(0), 1.0);
        assert_eq!(cfg.update_probability(500), 1.0);
        assert!((cfg.update_probability(1500) - (-1.0f32).exp()).abs() < 1e-6);
        assert_eq!(cfg.update_probability(10_000), 0.03);
    }

    #[test]
    fn factors_are_triangles_up_to_the_size_limit_and_diagonals_beyond() {
        let kron = Kron {
            beta1: 0.9,
            config: KronConfig {
                max_size_triangular: 4,
                precond_init_scale: 4.0,
                ..Default::default()
            },
        };
        let layout = ParamLayout {
            slots: vec![
                crate::params::ParamSlot {
                    name: "w".into(),
                    shape: vec![3, 5],
                    offset: 0,
                },
                crate::params::ParamSlot {
                    name: "b".into(),
                    shape: vec![5],
                    offset: 15,
                },
            ],
        };
        let state = kron.init(&layout);
        let shapes: Vec<(&str, &[usize])> = state
            .tensors
            .iter()
            .map(|t| (t.name.as_str(), t.shape.as_slice()))
            .collect();
        assert_eq!(
            shapes,
            [
                ("kron/update_counter", &[1][..]),
                ("w/momentum", &[3, 5]),
                ("w/q0", &[3, 3]),
                ("w/q1", &[5]),
                ("b/momentum", &[5]),
                ("b/q0", &[5]),
            ]
        );
        // Two factors start at 4^(1/2) = 2, one at 4.
        assert_eq!(state.tensors[2].data[0], 2.0);
        assert_eq!(state.tensors[2].data[1], 0.0);
        assert_eq!(state.tensors[3].data, vec![2.0; 5]);
        assert_eq!(state.tensors[5].data, vec![4.0; 5]);
    }
}
