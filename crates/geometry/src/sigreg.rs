//! SIGReg: Sketched Isotropic Gaussian Regularization (docs/algorithms.md §1).
//!
//! A batch of embeddings `Z` (B × D) is projected on K random unit directions; on each slice
//! the empirical characteristic function is compared with the target's at T frequencies:
//!
//! ```text
//! c_kj = (1/B) Σ_i cos(t_j s_ki),  q_kj = (1/B) Σ_i sin(t_j s_ki)
//! L    = Σ_j w_j (1/K) Σ_k [ (c_kj − φ(t_j))²  +  q_kj² ]        (× B for `lejepa`)
//! ```
//!
//! with `w_j = 1/T` for the paper's flavour. The first term is the real part, the second the
//! imaginary part; both are always reported. Directions are redrawn at every gradient step from
//! `(seed, step)` (see [`crate::rng`]) so that a run is reproducible, and carry no gradient.
//!
//! [`SigReg::forward`] runs on burn tensors and is differentiable through autodiff;
//! [`SigReg::evaluate_host`] is a plain `f64` implementation with the analytic gradient of
//! docs/algorithms.md §1.8, used by the diagnostics and as the oracle in tests.

use std::fmt;
use std::str::FromStr;

use burn::tensor::{Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::error::GeometryError;
use crate::rng;

mod fast;
mod prefetch;
pub use fast::{FastScratch, HostSigRegF32, SigRegValue};
pub use prefetch::DirectionPrefetch;

/// The distribution whose characteristic function the slices are pushed toward.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Target {
    /// Standard normal: φ(t) = exp(−t²/2). The paper's choice.
    #[default]
    Gaussian,
    /// Unit-variance Laplace: φ(t) = 1 / (1 + t²/2).
    Laplace,
    /// Unit-variance logistic: φ(t) = √3 t / sinh(√3 t), φ(0) = 1.
    Logistic,
}

impl Target {
    /// All targets, in the order help text lists them.
    pub const ALL: [Target; 3] = [Target::Gaussian, Target::Laplace, Target::Logistic];

    /// The target's characteristic function at `t` (real and even for all three).
    pub fn characteristic(self, t: f64) -> f64 {
        match self {
            Target::Gaussian => (-0.5 * t * t).exp(),
            Target::Laplace => 1.0 / (1.0 + 0.5 * t * t),
            Target::Logistic => {
                let x = 3f64.sqrt() * t;
                if x.abs() < 1e-6 {
                    // x / sinh x = 1 − x²/6 + O(x⁴)
                    1.0 - x * x / 6.0
                } else {
                    x / x.sinh()
                }
            }
        }
    }

    /// The config / command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Target::Gaussian => "gaussian",
            Target::Laplace => "laplace",
            Target::Logistic => "logistic",
        }
    }
}

/// Which parts of the loss are minimised (both are always reported).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Parts {
    /// Real + imaginary: the full squared distance between characteristic functions.
    #[default]
    Both,
    /// Only `(c − φ)²`.
    Real,
    /// Only `q²`.
    Imaginary,
}

impl Parts {
    /// The config / command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Parts::Both => "both",
            Parts::Real => "real",
            Parts::Imaginary => "imaginary",
        }
    }
}

/// How frequencies are laid out and weighted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Flavour {
    /// The paper's: `t = linspace(−t_max, t_max, T)`, uniform weights `1/T`, no batch factor.
    #[default]
    Paper,
    /// LeJEPA's Epps–Pulley statistic: `t = linspace(0, t_max, T)` with T odd, trapezoid
    /// weights doubled by symmetry, times the window `exp(−t²/2)`, and the sum times B.
    Lejepa,
}

impl Flavour {
    /// The config / command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Flavour::Paper => "paper",
            Flavour::Lejepa => "lejepa",
        }
    }
}

macro_rules! impl_name_parsing {
    ($ty:ty, $what:literal, [$($variant:expr),+]) => {
        impl FromStr for $ty {
            type Err = String;
            fn from_str(s: &str) -> Result<Self, String> {
                let all = [$($variant),+];
                all.iter()
                    .copied()
                    .find(|v| v.name().eq_ignore_ascii_case(s))
                    .ok_or_else(|| {
                        let names: Vec<&str> = all.iter().map(|v| v.name()).collect();
                        format!("unknown {} '{}'; expected one of: {}", $what, s, names.join(", "))
                    })
            }
        }
        impl fmt::Display for $ty {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.name())
            }
        }
    };
}
impl_name_parsing!(
    Target,
    "target",
    [Target::Gaussian, Target::Laplace, Target::Logistic]
);
impl_name_parsing!(Parts, "parts", [Parts::Both, Parts::Real, Parts::Imaginary]);
impl_name_parsing!(Flavour, "flavour", [Flavour::Paper, Flavour::Lejepa]);

/// The most slices K a config may ask for: far above any real use, low enough that a typo is
/// refused instead of aborting on memory.
pub const MAX_SLICES: usize = 65_536;
/// The most frequencies T a config may ask for.
pub const MAX_POINTS: usize = 4_096;

/// SIGReg hyper-parameters, as a run config names them. Defaults are docs/algorithms.md §1's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SigRegConfig {
    /// Number of random projection directions K, redrawn every step.
    pub slices: usize,
    /// Number of frequencies T on the grid.
    pub points: usize,
    /// Largest frequency of the grid.
    pub t_max: f64,
    /// Target distribution.
    pub target: Target,
    /// Which parts are minimised.
    pub parts: Parts,
    /// Frequency layout and weighting.
    pub flavour: Flavour,
}

impl Default for SigRegConfig {
    fn default() -> Self {
        Self {
            slices: 16,
            points: 8,
            t_max: 5.0,
            target: Target::Gaussian,
            parts: Parts::Both,
            flavour: Flavour::Paper,
        }
    }
}

impl SigRegConfig {
    /// Checks the values and precomputes the frequency grid. `seed` is the run's seed; the
    /// directions of step `n` are drawn from `(seed, n)`.
    pub fn build(&self, seed: u64) -> Result<SigReg, GeometryError> {
        let invalid = |name, reason: &str| GeometryError::InvalidParameter {
            name,
            reason: reason.to_string(),
        };
        if self.slices == 0 {
            return Err(invalid("slices", "must be at least 1"));
        }
        if self.slices > MAX_SLICES {
            return Err(invalid(
                "slices",
                &format!(
                    "{} is above the limit of {MAX_SLICES} (each step draws slices × width \
                     directions)",
                    self.slices
                ),
            ));
        }
        if self.points < 2 {
            return Err(invalid("points", "must be at least 2"));
        }
        if self.points > MAX_POINTS {
            return Err(invalid(
                "points",
                &format!("{} is above the limit of {MAX_POINTS}", self.points),
            ));
        }
        if !(self.t_max.is_finite() && self.t_max > 0.0) {
            return Err(invalid("t_max", "must be a positive finite number"));
        }
        let t_count = self.points;
        let (t, weights, batch_factor) = match self.flavour {
            Flavour::Paper => {
                let t = linspace(-self.t_max, self.t_max, t_count);
                (t, vec![1.0 / t_count as f64; t_count], false)
            }
            Flavour::Lejepa => {
                if t_count.is_multiple_of(2) {
                    return Err(invalid(
                        "points",
                        "the lejepa flavour needs an odd number of points including t = 0 (e.g. 17)",
                    ));
                }
                let t = linspace(0.0, self.t_max, t_count);
                let dt = self.t_max / (t_count - 1) as f64;
                let w = t
                    .iter()
                    .enumerate()
                    .map(|(j, &tj)| {
                        let trapezoid = if j == 0 || j == t_count - 1 {
                            dt / 2.0
                        } else {
                            dt
                        };
                        2.0 * trapezoid * (-0.5 * tj * tj).exp()
                    })
                    .collect();
                (t, w, true)
            }
        };
        let phi: Vec<f64> = t.iter().map(|&tj| self.target.characteristic(tj)).collect();
        let folded = fast::FoldedGrid::new(&t, &weights, &phi);
        Ok(SigReg {
            config: self.clone(),
            seed,
            t,
            phi,
            weights,
            batch_factor,
            folded,
        })
    }
}

/// `(x + 1.5 · 2²³) − 1.5 · 2²³` rounds an f32 of magnitude below 2²² to the nearest integer.
const TO_NEAREST: f32 = 12_582_912.0;
/// 2π in two parts (Cody–Waite): the f32 nearest 2π, and the rest.
const TAU_HI: f32 = 6.283_185_5;
const TAU_LO: f32 = -1.748_455_5e-7;

/// `1 / ((2n)(2n + 1))`, n = 1..=8: the nested Taylor series of sin r / r to degree 16.
const SIN_TAYLOR: [f32; 8] = [
    1.0 / 6.0,
    1.0 / 20.0,
    1.0 / 42.0,
    1.0 / 72.0,
    1.0 / 110.0,
    1.0 / 156.0,
    1.0 / 210.0,
    1.0 / 272.0,
];
/// `1 / ((2n − 1)(2n))`, n = 1..=9: the nested Taylor series of cos r to degree 18.
const COS_TAYLOR: [f32; 9] = [
    1.0 / 2.0,
    1.0 / 12.0,
    1.0 / 30.0,
    1.0 / 56.0,
    1.0 / 90.0,
    1.0 / 132.0,
    1.0 / 182.0,
    1.0 / 240.0,
    1.0 / 306.0,
];

/// `sin` and `cos` of every value in `x` (f32, error < 2e-6 for |x| < 1e3): reduction to
/// [−π, π] by a multiple of 2π and the Taylor series to degree 17 / 18, branch-free so the
/// loop vectorises.
#[inline(always)]
pub fn sin_cos_lanes(x: &[f32], sin: &mut [f32], cos: &mut [f32]) {
    use self::{TAU_HI as T1, TAU_LO as T2, TO_NEAREST as ROUND};
    for ((&v, so), co) in x.iter().zip(sin.iter_mut()).zip(cos.iter_mut()) {
        let k = (v * (1.0 / T1) + ROUND) - ROUND;
        let r = (v - k * T1) - k * T2;
        let r2 = r * r;
        let mut s = 1.0f32;
        for &a in SIN_TAYLOR.iter().rev() {
            s = 1.0 - r2 * a * s;
        }
        let mut c = 1.0f32;
        for &a in COS_TAYLOR.iter().rev() {
            c = 1.0 - r2 * a * c;
        }
        *so = r * s;
        *co = c;
    }
}

/// `n` draws of `rng`. Not inlined on purpose: compiled inside [`crate::lanes::vectorized`]
/// the compiler kept Xoshiro's four state words in one vector register and paid an extract
/// per draw (a third of the directions' time; docs/results/fast-path-notes.md).
#[inline(never)]
fn draw_u64s(rng: &mut impl rand::Rng, n: usize) -> Vec<u64> {
    (0..n).map(|_| rng.next_u64()).collect()
}

/// Natural logarithm of every value in `x`, in place, for positive normal f32 (relative
/// error < 1e-6): `x = m·2^e` with m ∈ [√½, √2), then `ln m = 2 atanh((m−1)/(m+1))` by its
/// series to degree 11. Branch-free, so the loop vectorises.
#[inline(always)]
pub fn ln_lanes(x: &mut [f32]) {
    const LN2: f32 = std::f32::consts::LN_2;
    for v in x.iter_mut() {
        let bits = v.to_bits();
        let mut e = ((bits >> 23) & 0xff) as i32 - 127;
        let mut m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
        let big = m > std::f32::consts::SQRT_2;
        m = if big { m * 0.5 } else { m };
        e += i32::from(big);
        let f = (m - 1.0) / (m + 1.0);
        let f2 = f * f;
        let series = 1.0
            + f2 * (1.0 / 3.0
                + f2 * (1.0 / 5.0 + f2 * (1.0 / 7.0 + f2 * (1.0 / 9.0 + f2 * (1.0 / 11.0)))));
        *v = e as f32 * LN2 + 2.0 * f * series;
    }
}

fn linspace(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    (0..n)
        .map(|j| lo + (hi - lo) * j as f64 / (n - 1) as f64)
        .collect()
}

/// A checked SIGReg with its frequency grid precomputed.
#[derive(Debug, Clone)]
pub struct SigReg {
    config: SigRegConfig,
    seed: u64,
    t: Vec<f64>,
    phi: Vec<f64>,
    weights: Vec<f64>,
    batch_factor: bool,
    /// The grid as [`SigReg::evaluate_fast`] walks it.
    folded: fast::FoldedGrid,
}

/// The loss of one batch. `total` carries the graph for backward; `real` and `imag` are
/// detached copies for logging, so logging them never leaves graph nodes behind.
#[derive(Debug, Clone)]
pub struct SigRegOutput {
    /// The minimised loss (real + imaginary, or the part the config selects), shape `[1]`.
    pub total: Tensor<1>,
    /// `Σ_j w_j mean_k (c_kj − φ_j)²`, detached, shape `[1]`.
    pub real: Tensor<1>,
    /// `Σ_j w_j mean_k q_kj²`, detached, shape `[1]`.
    pub imag: Tensor<1>,
}

/// Host-side result with the analytic gradient.
#[derive(Debug, Clone, PartialEq)]
pub struct HostSigReg {
    /// The minimised loss.
    pub total: f64,
    /// Real part.
    pub real: f64,
    /// Imaginary part.
    pub imag: f64,
    /// `∂ total / ∂ Z`, row-major B × D.
    pub grad: Vec<f64>,
}

impl SigReg {
    /// The configuration it was built from.
    pub fn config(&self) -> &SigRegConfig {
        &self.config
    }

    /// The run seed directions are derived from.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The frequency grid `t_j`.
    pub fn frequencies(&self) -> &[f64] {
        &self.t
    }

    /// The target characteristic function on the grid, `φ(t_j)`.
    pub fn target_values(&self) -> &[f64] {
        &self.phi
    }

    /// The K unit directions of step `step` for embeddings of width `dim`, laid out D × K
    /// row-major (column k is direction a_k), ready for `Z · A`.
    pub fn directions(&self, dim: usize, step: u64) -> Vec<f32> {
        let mut a = Vec::new();
        self.directions_into(dim, step, &mut a);
        a
    }

    /// [`SigReg::directions`] into `a` (resized to D × K).
    ///
    /// The normals come from Box–Muller on 24-bit uniforms (one 64-bit draw per pair) with
    /// the vectorised [`sin_cos_lanes`] and [`ln_lanes`], several times faster than
    /// rand_distr's f64 ziggurat (docs/results/fast-path-notes.md). The tails stop at 5.8 σ (u₁ ≥ 2⁻²⁴), which a direction
    /// normalised over D coordinates cannot tell from a true normal.
    pub fn directions_into(&self, dim: usize, step: u64, a: &mut Vec<f32>) {
        crate::lanes::vectorized(
            #[inline(always)]
            || self.directions_impl(dim, step, a),
        )
    }

    #[inline(always)]
    fn directions_impl(&self, dim: usize, step: u64, a: &mut Vec<f32>) {
        const INV_2_24: f32 = 1.0 / 16_777_216.0;
        let k = self.config.slices;
        let n = dim * k;
        let pairs = n.div_ceil(2);
        let mut rng = rng::fast_stream(self.seed, step, rng::purpose::SIGREG_DIRECTIONS);
        // u₁ ∈ (0, 1] from the high 24 bits, u₂ ∈ [0, 1) from the next 24.
        let bits = draw_u64s(&mut rng, pairs);
        // (Through i32, which converts in one instruction; the values fit in 24 bits.)
        let mut radius: Vec<f32> = bits
            .iter()
            .map(|&x| ((x >> 40) as i32 + 1) as f32 * INV_2_24)
            .collect();
        let angle: Vec<f32> = bits
            .iter()
            .map(|&x| ((x >> 16) & 0xFF_FFFF) as i32 as f32 * (INV_2_24 * std::f32::consts::TAU))
            .collect();
        ln_lanes(&mut radius);
        radius.iter_mut().for_each(|r| *r = (-2.0 * *r).sqrt());
        let mut sin = vec![0f32; pairs];
        let mut cos = vec![0f32; pairs];
        sin_cos_lanes(&angle, &mut sin, &mut cos);
        // g = [r cos θ …, r sin θ …]; direction `slice` is g[slice·D .. (slice + 1)·D].
        let mut g = Vec::with_capacity(2 * pairs);
        g.extend(radius.iter().zip(&cos).map(|(r, c)| r * c));
        g.extend(radius.iter().zip(&sin).map(|(r, s)| r * s));
        a.clear();
        a.resize(n, 0.0);
        let g = &g[..n];
        let inv_norm: Vec<f32> = g
            .chunks_exact(dim)
            .map(|col| (1.0 / (crate::lanes::sum_sq_f64(col).sqrt() + 1e-12)) as f32)
            .collect();
        for (d, row) in a.chunks_exact_mut(k).enumerate() {
            for ((v, &inv), col) in row.iter_mut().zip(&inv_norm).zip(g.chunks_exact(dim)) {
                *v = col[d] * inv;
            }
        }
    }

    /// SIGReg of `z` (B × D) with the directions of gradient step `step`.
    pub fn forward(&self, z: Tensor<2>, step: u64) -> SigRegOutput {
        let [_, dim] = z.dims();
        let a = self.directions(dim, step);
        self.forward_with_directions(z, &a)
    }

    /// SIGReg of `z` (B × D) with given directions (D × K row-major, as [`Self::directions`]).
    pub fn forward_with_directions(&self, z: Tensor<2>, directions: &[f32]) -> SigRegOutput {
        let [batch, dim] = z.dims();
        let k = self.config.slices;
        let t_count = self.t.len();
        assert_eq!(directions.len(), dim * k, "directions must be D × K");
        let device = z.device();
        let a = Tensor::<2>::from_data(TensorData::new(directions.to_vec(), [dim, k]), &device);
        let to_f32 = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
        let t = Tensor::<3>::from_data(TensorData::new(to_f32(&self.t), [1, 1, t_count]), &device);
        let phi = Tensor::<2>::from_data(TensorData::new(to_f32(&self.phi), [1, t_count]), &device);
        // Per-point weights, with the mean over slices and (lejepa) the batch factor folded in.
        let scale = if self.batch_factor { batch as f64 } else { 1.0 } / k as f64;
        let w: Vec<f32> = self.weights.iter().map(|&x| (x * scale) as f32).collect();
        let w = Tensor::<2>::from_data(TensorData::new(w, [1, t_count]), &device);

        let s = z.matmul(a); // [B, K]
        let st = s.unsqueeze_dim::<3>(2).mul(t); // [B, K, T]
        let c = st.clone().cos().mean_dim(0).reshape([k, t_count]); // [K, T]
        let q = st.sin().mean_dim(0).reshape([k, t_count]); // [K, T]
        let real = (c - phi).square().mul(w.clone()).sum();
        let imag = q.square().mul(w).sum();
        let total = match self.config.parts {
            Parts::Both => real.clone() + imag.clone(),
            Parts::Real => real.clone(),
            Parts::Imaginary => imag.clone(),
        };
        SigRegOutput {
            total,
            real: real.detach(),
            imag: imag.detach(),
        }
    }

    /// (K, D, T, the per-point weight factor) of a host evaluation of `z_len` values in
    /// `batch` rows with `directions_len` direction values, checking the shapes.
    fn host_shape(
        &self,
        z_len: usize,
        batch: usize,
        directions_len: usize,
    ) -> (usize, usize, usize, f64) {
        let k = self.config.slices;
        assert!(batch > 0 && z_len.is_multiple_of(batch), "z must be B × D");
        let dim = z_len / batch;
        assert_eq!(directions_len, dim * k, "directions must be D × K");
        let scale = if self.batch_factor { batch as f64 } else { 1.0 } / k as f64;
        (k, dim, self.t.len(), scale)
    }

    /// Plain `f64` SIGReg of `z` (B × D, row-major) and its analytic gradient (docs/algorithms.md
    /// §1.8), with given directions (D × K row-major).
    pub fn evaluate_host(&self, z: &[f64], batch: usize, directions: &[f32]) -> HostSigReg {
        let (k, dim, t_count, scale) = self.host_shape(z.len(), batch, directions.len());

        // Projections s[k][i].
        let mut s = vec![0f64; k * batch];
        for i in 0..batch {
            let row = &z[i * dim..(i + 1) * dim];
            for slice in 0..k {
                s[slice * batch + i] = row
                    .iter()
                    .enumerate()
                    .map(|(d, &x)| x * directions[d * k + slice] as f64)
                    .sum();
            }
        }
        let (use_real, use_imag) = match self.config.parts {
            Parts::Both => (true, true),
            Parts::Real => (true, false),
            Parts::Imaginary => (false, true),
        };
        let (mut real, mut imag) = (0.0, 0.0);
        let mut ds = vec![0f64; k * batch];
        for slice in 0..k {
            let ss = &s[slice * batch..(slice + 1) * batch];
            for j in 0..t_count {
                let tj = self.t[j];
                let c = ss.iter().map(|&x| (tj * x).cos()).sum::<f64>() / batch as f64;
                let q = ss.iter().map(|&x| (tj * x).sin()).sum::<f64>() / batch as f64;
                let wj = self.weights[j] * scale;
                real += wj * (c - self.phi[j]).powi(2);
                imag += wj * q * q;
                // ∂/∂s_i of w (c − φ)² = −2 w (c − φ) t sin(t s_i) / B, of w q² = 2 w q t cos(t s_i) / B.
                let gr = if use_real {
                    -2.0 * wj * (c - self.phi[j]) * tj / batch as f64
                } else {
                    0.0
                };
                let gi = if use_imag {
                    2.0 * wj * q * tj / batch as f64
                } else {
                    0.0
                };
                for (i, &x) in ss.iter().enumerate() {
                    ds[slice * batch + i] += gr * (tj * x).sin() + gi * (tj * x).cos();
                }
            }
        }
        let mut grad = vec![0f64; batch * dim];
        for i in 0..batch {
            for d in 0..dim {
                grad[i * dim + d] = (0..k)
                    .map(|slice| ds[slice * batch + i] * directions[d * k + slice] as f64)
                    .sum();
            }
        }
        let total = match self.config.parts {
            Parts::Both => real + imag,
            Parts::Real => real,
            Parts::Imaginary => imag,
        };
        HostSigReg {
            total,
            real,
            imag,
            grad,
        }
    }
}
