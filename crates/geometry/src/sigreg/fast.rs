//! SIGReg for the CPU training path: the value and its analytic gradient in f32, fused so that
//! a step touches little more memory than the embeddings and the directions.
//!
//! Why it is shaped this way (timed by `cargo run --release -p isorl-geometry --example
//! sigreg_fast_timing`; the numbers, and the table-based version this replaced, are in
//! docs/results/fast-path-notes.md). Two things keep it small:
//!
//! 1. **The frequency grid is folded.** The paper's grid is symmetric (t and −t), and every
//!    target's φ is even, so cos(−t s) = cos(t s) and sin(−t s) = −sin(t s) make the two
//!    halves' terms and gradients equal: one half is evaluated with the pair's summed weight.
//!    The folded frequencies are an arithmetic progression u_m = u₀ + m Δ; with the paper's
//!    even grid u₀ = Δ/2, so e^{iΔs} is the square of e^{iu₀s} and each projection needs one
//!    polynomial sine/cosine and M − 1 = T/2 − 1 rotations.
//! 2. **Nothing of size B·K·T is stored.** The sines and cosines are made a register of
//!    slices at a time (pulp's explicit SIMD: 16 on AVX-512, 8 on AVX2) and summed at once;
//!    the gradient pass makes them again rather than reading a table back.
//!
//! The two projections stay faer matmuls: hand-written loops, register-blocked or
//! auto-vectorised, were slower than faer at these shapes (docs/results/fast-path-notes.md). What is left is mostly those two matmuls.
//!
//! Sums over the batch run in f32 within blocks of [`FLUSH_ROWS`] rows and in f64 across
//! blocks: their rounding stays below the polynomial's own (2e-6). A test holds value and
//! gradient to the f64 reference [`SigReg::evaluate_host`] for grids of both flavours, odd and
//! even point counts, and shapes that leave tails everywhere.

use super::{Parts, SigReg};
use faer::Accum;
use pulp::Simd;

/// Slices handled together: one AVX-512 register of f32 (two AVX2 ones).
const W: usize = 16;
/// Rows summed in f32 before the partial sums move to f64.
const FLUSH_ROWS: usize = 32;

/// How the first rotation and the step rotation of a folded grid are made.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Start {
    /// u₀ = 0: e^{iu₀s} = 1, one polynomial for e^{iΔs}.
    Zero,
    /// u₀ = Δ/2: one polynomial for e^{iu₀s}, its square is e^{iΔs}.
    Half,
    /// Anything else: two polynomials.
    General,
}

/// The frequency grid as the fast path evaluates it: the distinct |t_j|, each with the summed
/// weight of the grid points at ±u (point 1 of the module notes).
#[derive(Debug, Clone)]
pub(super) struct FoldedGrid {
    u: Vec<f64>,
    weight: Vec<f64>,
    phi: Vec<f64>,
    du: f64,
    start: Start,
}

impl FoldedGrid {
    /// Folds `t` (an increasing linspace) with weights `w` and target values `phi` where the
    /// grid and φ are symmetric; keeps it as it is otherwise.
    pub(super) fn new(t: &[f64], w: &[f64], phi: &[f64]) -> Self {
        let n = t.len();
        let scale = t.iter().fold(1.0f64, |m, x| m.max(x.abs()));
        let tol = 1e-9 * scale;
        let symmetric = (0..n).all(|j| {
            (t[j] + t[n - 1 - j]).abs() <= tol && (phi[j] - phi[n - 1 - j]).abs() <= 1e-12
        });
        let (mut u, mut weight, mut phis) = (Vec::new(), Vec::new(), Vec::new());
        if symmetric {
            for j in n / 2..n {
                let mirror = n - 1 - j;
                if mirror == j {
                    // The odd grid's middle point, t = 0: its own weight only.
                    u.push(0.0);
                    weight.push(w[j]);
                } else {
                    u.push(t[j]);
                    weight.push(w[j] + w[mirror]);
                }
                phis.push(phi[j]);
            }
        } else {
            u.extend_from_slice(t);
            weight.extend_from_slice(w);
            phis.extend_from_slice(phi);
        }
        let du = if u.len() > 1 { u[1] - u[0] } else { 0.0 };
        debug_assert!(
            u.windows(2).all(|p| ((p[1] - p[0]) - du).abs() <= tol),
            "the frequency grid must be evenly spaced"
        );
        let start = if u[0].abs() <= tol {
            u[0] = 0.0;
            Start::Zero
        } else if u.len() > 1 && (u[0] - du / 2.0).abs() <= tol {
            Start::Half
        } else {
            Start::General
        };
        Self {
            u,
            weight,
            phi: phis,
            du,
            start,
        }
    }

    /// The number of folded frequencies M.
    pub(super) fn len(&self) -> usize {
        self.u.len()
    }
}

/// [`SigReg::evaluate_fast`]'s result: values in f64, the gradient in f32.
#[derive(Debug, Clone, PartialEq)]
pub struct HostSigRegF32 {
    /// The minimised loss.
    pub total: f64,
    /// Real part.
    pub real: f64,
    /// Imaginary part.
    pub imag: f64,
    /// `∂ total / ∂ Z`, row-major B × D.
    pub grad: Vec<f32>,
}

/// [`SigReg::evaluate_fast_into`]'s values (its gradient stays in the scratch).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SigRegValue {
    /// The minimised loss.
    pub total: f64,
    /// Real part.
    pub real: f64,
    /// Imaginary part.
    pub imag: f64,
}

/// Reusable buffers of [`SigReg::evaluate_fast_into`]: a training loop keeps one, so a step
/// allocates nothing. Why: a fresh B × D gradient per call costs more than the matmul that
/// fills it (blocks of that size come from the allocator as new, page-faulting mappings).
#[derive(Debug, Clone, Default)]
pub struct FastScratch {
    /// Projections, then their gradients, B × KP (KP: K rounded up to a multiple of [`W`]).
    s: Vec<f32>,
    /// f32 partial sums of cos / sin, M × KP.
    part_c: Vec<f32>,
    part_q: Vec<f32>,
    /// f64 sums of cos / sin, M × KP.
    sum_c: Vec<f64>,
    sum_q: Vec<f64>,
    /// Coefficients of sin and cos in ∂/∂s, M × KP (zero on padding lanes).
    gr: Vec<f32>,
    gi: Vec<f32>,
    /// `grad_scale · ∂ total / ∂ Z` of the last [`SigReg::evaluate_fast_into`], row-major
    /// B × D.
    pub grad: Vec<f32>,
    /// (B, D, K, KP) of the last evaluation.
    shape: (usize, usize, usize, usize),
}

/// Resizes without clearing: for buffers a matmul overwrites whole (a 128 KiB memset of the
/// gradient cost more than the loops around it).
fn resized(v: &mut Vec<f32>, n: usize) {
    v.resize(n, 0.0);
}

/// Resizes and zeroes.
fn zeroed<T: Copy + Default>(v: &mut Vec<T>, n: usize) {
    v.clear();
    v.resize(n, T::default());
}

impl SigReg {
    /// SIGReg of f32 embeddings and its analytic gradient, fast (see the module notes). Same
    /// value and gradient as [`SigReg::evaluate_host`] to f32 rounding (a test holds them
    /// together); the CPU training path uses it.
    pub fn evaluate_fast(&self, z: &[f32], batch: usize, directions: &[f32]) -> HostSigRegF32 {
        let mut scratch = FastScratch::default();
        let v = self.evaluate_fast_into(z, batch, directions, 1.0, &mut scratch);
        HostSigRegF32 {
            total: v.total,
            real: v.real,
            imag: v.imag,
            grad: scratch.grad,
        }
    }

    /// [`SigReg::evaluate_fast`] into reusable buffers, the gradient scaled by `grad_scale`
    /// (a training loop passes λ_sig) and left in `scratch.grad`.
    pub fn evaluate_fast_into(
        &self,
        z: &[f32],
        batch: usize,
        directions: &[f32],
        grad_scale: f32,
        scratch: &mut FastScratch,
    ) -> SigRegValue {
        let v = self.evaluate_fast_slopes_into(z, batch, directions, grad_scale, scratch);
        let mut grad = std::mem::take(&mut scratch.grad);
        resized(&mut grad, z.len());
        scratch.back_project(&mut grad, directions, Accum::Replace);
        scratch.grad = grad;
        v
    }

    /// [`SigReg::evaluate_fast_into`] without the last step: the gradient is left as the
    /// slopes `∂L/∂s` of the projections (`grad_scale` included), for
    /// [`FastScratch::add_gradient_to`] to add `ds Aᵀ` straight into the caller's ∂L/∂Z.
    /// Why: a training step adds SIGReg's gradient to the head's anyway, and writing it to a
    /// buffer of its own first costs a B × D write and read.
    pub fn evaluate_fast_slopes_into(
        &self,
        z: &[f32],
        batch: usize,
        directions: &[f32],
        grad_scale: f32,
        scratch: &mut FastScratch,
    ) -> SigRegValue {
        use faer::linalg::matmul::matmul;
        use faer::{MatMut, MatRef, Par};
        let (k, dim, _, scale) = self.host_shape(z.len(), batch, directions.len());
        let grid = &self.folded;
        let m_count = grid.len();
        let kp = k.div_ceil(W) * W;
        let sh = Shape { batch, kp, m_count };
        scratch.shape = (batch, dim, k, kp);
        let FastScratch {
            s,
            part_c,
            part_q,
            sum_c,
            sum_q,
            gr,
            gi,
            ..
        } = scratch;
        // s = Z A: [B, K] in rows of KP (the padding lanes stay 0). The view is built as the
        // transpose of a column-major one: faer 0.24.4's `from_row_major_slice_with_stride_mut`
        // swaps the two strides (it gives a column-major matrix).
        if kp == k {
            resized(s, batch * kp);
        } else {
            zeroed(s, batch * kp);
        }
        matmul(
            MatMut::from_column_major_slice_with_stride_mut(s, k, batch, kp).transpose_mut(),
            faer::Accum::Replace,
            MatRef::from_row_major_slice(z, batch, dim),
            MatRef::from_row_major_slice(directions, dim, k),
            1.0f32,
            Par::Seq,
        );
        // Pass 1: the empirical characteristic function per (u_m, slice).
        zeroed(sum_c, m_count * kp);
        zeroed(sum_q, m_count * kp);
        zeroed(part_c, m_count * kp);
        zeroed(part_q, m_count * kp);
        let rot = Rotor::new(grid);
        let arch = pulp::Arch::new();
        arch.dispatch(CharacteristicSums {
            sh,
            rot: &rot,
            s,
            part_c,
            part_q,
            sum_c,
            sum_q,
        });

        // Values, and per (u_m, slice) the coefficients of sin and cos in ∂/∂s_i.
        let (use_real, use_imag) = match self.config.parts {
            Parts::Both => (true, true),
            Parts::Real => (true, false),
            Parts::Imaginary => (false, true),
        };
        let bf = batch as f64;
        let gs = grad_scale as f64;
        zeroed(gr, m_count * kp);
        zeroed(gi, m_count * kp);
        let (mut real, mut imag) = (0.0, 0.0);
        for m in 0..m_count {
            let (wm, um, phi) = (grid.weight[m] * scale, grid.u[m], grid.phi[m]);
            for slice in 0..k {
                let at = m * kp + slice;
                let c = sum_c[at] / bf;
                let q = sum_q[at] / bf;
                real += wm * (c - phi).powi(2);
                imag += wm * q * q;
                if use_real {
                    gr[at] = (gs * -2.0 * wm * (c - phi) * um / bf) as f32;
                }
                if use_imag {
                    gi[at] = (gs * 2.0 * wm * q * um / bf) as f32;
                }
            }
        }

        // Pass 2: ∂/∂s_i = Σ_m gr·sin + gi·cos over s.
        arch.dispatch(ProjectionSlopes {
            sh,
            rot: &rot,
            gr,
            gi,
            s,
        });
        let total = match self.config.parts {
            Parts::Both => real + imag,
            Parts::Real => real,
            Parts::Imaginary => imag,
        };
        SigRegValue { total, real, imag }
    }
}

impl FastScratch {
    /// Adds the gradient of the last [`SigReg::evaluate_fast_slopes_into`], `ds Aᵀ`, into
    /// `dz` (B × D, row-major). `directions` must be the ones that evaluation used.
    pub fn add_gradient_to(&self, dz: &mut [f32], directions: &[f32]) {
        self.back_project(dz, directions, Accum::Add);
    }

    /// `dz (=|+=) ds Aᵀ` from the slopes in `s`.
    fn back_project(&self, dz: &mut [f32], directions: &[f32], accum: Accum) {
        use faer::linalg::matmul::matmul;
        use faer::{MatMut, MatRef, Par};
        let (batch, dim, k, kp) = self.shape;
        assert_eq!(
            dz.len(),
            batch * dim,
            "dz must be B × D of the last evaluation"
        );
        assert_eq!(directions.len(), dim * k, "directions must be D × K");
        matmul(
            MatMut::from_row_major_slice_mut(dz, batch, dim),
            accum,
            MatRef::from_row_major_slice_with_stride(&self.s, batch, k, kp),
            MatRef::from_row_major_slice(directions, dim, k).transpose(),
            1.0f32,
            Par::Seq,
        );
    }
}

/// The sizes of one evaluation: B rows, K slices padded to KP, M folded frequencies.
#[derive(Debug, Clone, Copy)]
struct Shape {
    batch: usize,
    kp: usize,
    m_count: usize,
}

/// e^{i u_m s} for m = 0..M, a register of projections at a time: one or two polynomial
/// sine/cosines, then rotations.
struct Rotor {
    u0: f32,
    du: f32,
    start: Start,
}

impl Rotor {
    fn new(grid: &FoldedGrid) -> Self {
        Self {
            u0: grid.u[0] as f32,
            du: grid.du as f32,
            start: grid.start,
        }
    }

    /// Calls `f(m, cos(u_m x), sin(u_m x))` for m = 0..count, in order, for `R` registers of
    /// projections at once: their polynomials and rotations are independent chains, which
    /// the core runs side by side (one register at a time, each pass waited on one chain of
    /// ≈ 80 cycles of latency).
    #[inline(always)]
    fn for_each<S: Simd, const R: usize>(
        &self,
        simd: S,
        x: [S::f32s; R],
        count: usize,
        mut f: impl FnMut(usize, &[S::f32s; R], &[S::f32s; R]),
    ) {
        // No `array::map` / `from_fn` here: library code that is not inlined runs without
        // the dispatched target features (see `lanes::vectorized`); plain loops stay inline.
        let scaled = |u: f32| {
            let u = simd.splat_f32s(u);
            let mut y = x;
            for v in y.iter_mut() {
                *v = simd.mul_f32s(u, *v);
            }
            y
        };
        let (mut c, mut sn, step_c, step_s);
        match self.start {
            Start::Zero => {
                c = [simd.splat_f32s(1.0); R];
                sn = [simd.splat_f32s(0.0); R];
                (step_s, step_c) = sin_cos(simd, scaled(self.du));
            }
            Start::Half => {
                (sn, c) = sin_cos(simd, scaled(self.u0));
                let (mut sc, mut ss) = (c, sn);
                for r in 0..R {
                    sc[r] =
                        simd.mul_add_e_f32s(c[r], c[r], simd.neg_f32s(simd.mul_f32s(sn[r], sn[r])));
                    ss[r] = simd.mul_f32s(simd.add_f32s(c[r], c[r]), sn[r]);
                }
                (step_c, step_s) = (sc, ss);
            }
            Start::General => {
                (sn, c) = sin_cos(simd, scaled(self.u0));
                (step_s, step_c) = sin_cos(simd, scaled(self.du));
            }
        }
        for m in 0..count {
            f(m, &c, &sn);
            if m + 1 < count {
                for r in 0..R {
                    let next_c = simd.mul_add_e_f32s(
                        c[r],
                        step_c[r],
                        simd.neg_f32s(simd.mul_f32s(sn[r], step_s[r])),
                    );
                    sn[r] = simd.mul_add_e_f32s(sn[r], step_c[r], simd.mul_f32s(c[r], step_s[r]));
                    c[r] = next_c;
                }
            }
        }
    }
}

/// `(sin x, cos x)` lane by lane for `R` registers: [`super::sin_cos_lanes`]'s reduction and
/// polynomial in explicit SIMD.
#[inline(always)]
fn sin_cos<S: Simd, const R: usize>(simd: S, x: [S::f32s; R]) -> ([S::f32s; R], [S::f32s; R]) {
    use super::{TAU_HI as T1, TAU_LO as T2, TO_NEAREST as ROUND};
    let round = simd.splat_f32s(ROUND);
    let one = simd.splat_f32s(1.0);
    let inv_tau = simd.splat_f32s(1.0 / T1);
    let (t1, t2) = (simd.splat_f32s(T1), simd.splat_f32s(T2));
    let (mut r, mut neg_r2) = (x, x);
    for i in 0..R {
        let n = simd.sub_f32s(simd.mul_add_e_f32s(x[i], inv_tau, round), round);
        r[i] = simd.sub_f32s(
            simd.sub_f32s(x[i], simd.mul_f32s(n, t1)),
            simd.mul_f32s(n, t2),
        );
        neg_r2[i] = simd.neg_f32s(simd.mul_f32s(r[i], r[i]));
    }
    let mut s = [one; R];
    for a in super::SIN_TAYLOR.iter().rev() {
        let a = simd.splat_f32s(*a);
        for i in 0..R {
            s[i] = simd.mul_add_e_f32s(simd.mul_f32s(neg_r2[i], a), s[i], one);
        }
    }
    let mut c = [one; R];
    for a in super::COS_TAYLOR.iter().rev() {
        let a = simd.splat_f32s(*a);
        for i in 0..R {
            c[i] = simd.mul_add_e_f32s(simd.mul_f32s(neg_r2[i], a), c[i], one);
        }
    }
    for i in 0..R {
        s[i] = simd.mul_f32s(r[i], s[i]);
    }
    (s, c)
}

/// Registers of projections a pass handles at once (see [`Rotor::for_each`]).
const GROUP: usize = 8;

/// Pass 1: `sum_c[m][slice] = Σ_i cos(u_m s_i,slice)` and `sum_q` with sin, in f32 within
/// [`FLUSH_ROWS`] rows and in f64 across them.
struct CharacteristicSums<'a> {
    sh: Shape,
    rot: &'a Rotor,
    s: &'a [f32],
    part_c: &'a mut [f32],
    part_q: &'a mut [f32],
    sum_c: &'a mut [f64],
    sum_q: &'a mut [f64],
}

impl pulp::WithSimd for CharacteristicSums<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        let Shape { batch, kp, m_count } = self.sh;
        let nc = kp / S::F32_LANES;
        let (s, _) = S::as_simd_f32s(self.s);
        let mut i = 0;
        while i < batch {
            // Rows up to the next f32 flush, in groups of GROUP rows when one register holds
            // a row's slices, else a row at a time (its registers side by side).
            let block_end = ((i / FLUSH_ROWS + 1) * FLUSH_ROWS).min(batch);
            let (part_c, _) = S::as_mut_simd_f32s(self.part_c);
            let (part_q, _) = S::as_mut_simd_f32s(self.part_q);
            if nc == 1 {
                while i + GROUP <= block_end {
                    let mut x = [simd.splat_f32s(0.0); GROUP];
                    x.copy_from_slice(&s[i..i + GROUP]);
                    self.rot.for_each(simd, x, m_count, |m, cos, sin| {
                        part_c[m] = simd.add_f32s(part_c[m], tree_sum(simd, cos));
                        part_q[m] = simd.add_f32s(part_q[m], tree_sum(simd, sin));
                    });
                    i += GROUP;
                }
            }
            while i < block_end {
                for c in 0..nc {
                    self.rot
                        .for_each(simd, [s[i * nc + c]], m_count, |m, cos, sin| {
                            let at = m * nc + c;
                            part_c[at] = simd.add_f32s(part_c[at], cos[0]);
                            part_q[at] = simd.add_f32s(part_q[at], sin[0]);
                        });
                }
                i += 1;
            }
            flush(self.part_c, self.sum_c);
            flush(self.part_q, self.sum_q);
        }
    }
}

/// `Σ x` over a group as a pairwise tree.
#[inline(always)]
fn tree_sum<S: Simd, const R: usize>(simd: S, x: &[S::f32s; R]) -> S::f32s {
    let mut v = *x;
    let mut n = R;
    while n > 1 {
        let half = n / 2;
        for i in 0..half {
            v[i] = simd.add_f32s(v[i], v[i + half]);
        }
        if n % 2 == 1 {
            v[0] = simd.add_f32s(v[0], v[n - 1]);
        }
        n = half;
    }
    v[0]
}

/// Adds f32 partial sums into f64 totals and zeroes them.
#[inline(always)]
fn flush(part: &mut [f32], total: &mut [f64]) {
    for (acc, p) in total.iter_mut().zip(part.iter_mut()) {
        *acc += *p as f64;
        *p = 0.0;
    }
}

/// Pass 2: each projection in `s` becomes `∂L/∂s = Σ_m gr·sin(u_m s) + gi·cos(u_m s)`.
struct ProjectionSlopes<'a> {
    sh: Shape,
    rot: &'a Rotor,
    gr: &'a [f32],
    gi: &'a [f32],
    s: &'a mut [f32],
}

impl pulp::WithSimd for ProjectionSlopes<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        let Shape { batch, kp, m_count } = self.sh;
        let nc = kp / S::F32_LANES;
        let (gr, _) = S::as_simd_f32s(self.gr);
        let (gi, _) = S::as_simd_f32s(self.gi);
        let (s, _) = S::as_mut_simd_f32s(self.s);
        // Registers of projections in groups of GROUP (with nc registers a row, the group's
        // slice of register c is that of item v: c = v mod nc).
        let items = batch * nc;
        let mut v = 0;
        while v + GROUP <= items {
            let mut x = [simd.splat_f32s(0.0); GROUP];
            x.copy_from_slice(&s[v..v + GROUP]);
            let mut ds = [simd.splat_f32s(0.0); GROUP];
            self.rot.for_each(simd, x, m_count, |m, cos, sin| {
                for r in 0..GROUP {
                    let at = m * nc + (v + r) % nc;
                    ds[r] = simd.mul_add_e_f32s(
                        gr[at],
                        sin[r],
                        simd.mul_add_e_f32s(gi[at], cos[r], ds[r]),
                    );
                }
            });
            s[v..v + GROUP].copy_from_slice(&ds);
            v += GROUP;
        }
        while v < items {
            let mut ds = simd.splat_f32s(0.0);
            self.rot.for_each(simd, [s[v]], m_count, |m, cos, sin| {
                let at = m * nc + v % nc;
                ds = simd.mul_add_e_f32s(gr[at], sin[0], simd.mul_add_e_f32s(gi[at], cos[0], ds));
            });
            s[v] = ds;
            v += 1;
        }
    }
}
