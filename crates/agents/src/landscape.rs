//! The loss landscape around the current parameters, from Hessian-vector products alone
//! (docs/algorithms.md §9): the extreme eigenvalues of the Hessian, its condition number and
//! its trace, as the paper's released code measures them
//! (asahebpa/IsoGaussian-DRL `utils/representation_dynamics.py`, `compute_losslandscape_metrics`,
//! lines 206-292: power iteration, shifted inverse iteration through conjugate gradients,
//! Hutchinson's estimator with Rademacher probes).
//!
//! Everything here works on an abstract symmetric operator `v ↦ Hv` in f64; the agents supply
//! exact products of their networks' losses ([`crate::host_net::HostQNet::hvp`]) restricted to
//! a [`ParamGroup`].

use rand::{Rng, RngExt};
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::params::ParamLayout;

/// Which parameters the Hessian is taken with respect to (the others held fixed).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ParamGroup {
    /// The convolutional encoder (MinAtar's grid convolution, Atari's CNN).
    Encoder,
    /// The MLP or residual trunk up to the embedding.
    Trunk,
    /// The output heads (Q values, policy, value).
    Head,
    /// Every network parameter.
    #[default]
    All,
}

impl ParamGroup {
    /// Every group, in the order columns and help text list them.
    pub const ALL: [ParamGroup; 4] = [
        ParamGroup::Encoder,
        ParamGroup::Trunk,
        ParamGroup::Head,
        ParamGroup::All,
    ];

    /// The name used in configs, on the command line and in column names.
    pub fn name(self) -> &'static str {
        match self {
            ParamGroup::Encoder => "encoder",
            ParamGroup::Trunk => "trunk",
            ParamGroup::Head => "head",
            ParamGroup::All => "all",
        }
    }

    /// Parses a group name.
    pub fn parse(name: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|g| g.name() == name)
            .ok_or_else(|| {
                format!("unknown parameter group {name:?}: expected encoder, trunk, head or all")
            })
    }

    /// The group of the parameter named `name` (a path of the module tree such as
    /// `torso.grid.conv.weight`, `torso.trunk.layers.0.weight`, `head.bias`): `head` for the
    /// output layers (and PPO's `log_std`), `encoder` under the MinAtar grid convolution
    /// (`grid`) or the Atari CNN (`image`), `trunk` for the rest.
    pub fn of_param(name: &str) -> ParamGroup {
        let parts: Vec<&str> = name.split('.').collect();
        let is = |p: &str| parts.contains(&p);
        if is("head") || name == "log_std" {
            ParamGroup::Head
        } else if is("grid") || is("image") || is("encoder") {
            ParamGroup::Encoder
        } else {
            ParamGroup::Trunk
        }
    }

    /// Whether a parameter of group `of` is in this group.
    pub fn contains(self, of: ParamGroup) -> bool {
        self == ParamGroup::All || self == of
    }

    /// The flat-vector ranges `(start, end)` of this group's parameters among the first
    /// `network_len` values of `layout` (the rest, e.g. PPO's log-std, is left out).
    pub fn ranges(self, layout: &ParamLayout, network_len: usize) -> Vec<(usize, usize)> {
        layout
            .slots
            .iter()
            .filter(|s| s.offset < network_len && self.contains(Self::of_param(&s.name)))
            .map(|s| (s.offset, (s.offset + s.len()).min(network_len)))
            .collect()
    }
}

/// How the landscape is measured: the paper code's defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HessianSettings {
    /// Power iterations for λ_max, and inverse iterations for λ_min.
    pub power_iters: usize,
    /// Conjugate-gradient iterations per inverse-iteration solve (at most).
    pub cg_iters: usize,
    /// Rademacher probes of Hutchinson's trace estimator.
    pub trace_probes: usize,
    /// The shift's margin above |λ_max| and the floor of |λ_min| in the condition number.
    pub eps: f64,
}

impl Default for HessianSettings {
    fn default() -> Self {
        Self {
            power_iters: 20,
            cg_iters: 50,
            trace_probes: 50,
            eps: 1e-3,
        }
    }
}

/// One landscape measurement.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HessianReport {
    /// The eigenvalue of largest magnitude (power iteration's Rayleigh quotient).
    pub lambda_max: f64,
    /// The smallest (most negative) eigenvalue, by inverse iteration on `H + (|λ_max| + ε)I`.
    pub lambda_min: f64,
    /// |λ_max| / max(|λ_min|, ε), the paper code's condition number.
    pub condition: f64,
    /// Hutchinson's estimate of tr H.
    pub trace: f64,
    /// Its standard error (sample standard deviation of the probes / √probes).
    pub trace_se: f64,
    /// Parameters the Hessian is taken over.
    pub dim: usize,
    /// Hessian-vector products used.
    pub hvps: usize,
}

/// A symmetric operator `v ↦ Hv` on vectors of length `dim`.
pub trait Hvp {
    /// The dimension.
    fn dim(&self) -> usize;
    /// `out = H v`.
    fn apply(&mut self, v: &[f64], out: &mut [f64]);
}

/// A dense symmetric matrix as an operator (tests, small problems).
pub struct DenseHvp {
    /// Row-major `n × n`.
    pub matrix: Vec<f64>,
    /// `n`.
    pub n: usize,
}

impl Hvp for DenseHvp {
    fn dim(&self) -> usize {
        self.n
    }
    fn apply(&mut self, v: &[f64], out: &mut [f64]) {
        for (o, row) in out.iter_mut().zip(self.matrix.chunks_exact(self.n)) {
            *o = dot(row, v);
        }
    }
}

/// Counts the products an operator computes.
struct Counted<'a> {
    op: &'a mut dyn Hvp,
    calls: usize,
}

impl Counted<'_> {
    fn apply(&mut self, v: &[f64], out: &mut [f64]) {
        self.calls += 1;
        self.op.apply(v, out);
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn normalize(v: &mut [f64]) -> f64 {
    let n = dot(v, v).sqrt();
    if n > 0.0 {
        v.iter_mut().for_each(|x| *x /= n);
    }
    n
}

fn random_unit(dim: usize, rng: &mut impl Rng) -> Vec<f64> {
    let mut v: Vec<f64> = (0..dim).map(|_| StandardNormal.sample(rng)).collect();
    normalize(&mut v);
    v
}

/// The eigenvalue of largest magnitude and its vector: `iters` power steps from a random
/// unit vector, then the Rayleigh quotient vᵀHv.
pub fn power_iteration(op: &mut dyn Hvp, iters: usize, rng: &mut impl Rng) -> (f64, Vec<f64>) {
    let mut c = Counted { op, calls: 0 };
    power(&mut c, iters, rng)
}

fn power(c: &mut Counted<'_>, iters: usize, rng: &mut impl Rng) -> (f64, Vec<f64>) {
    let dim = c.op.dim();
    let mut v = random_unit(dim, rng);
    let mut hv = vec![0.0; dim];
    for _ in 0..iters {
        c.apply(&v, &mut hv);
        if normalize(&mut hv) == 0.0 {
            // H v = 0: v is in the kernel; its eigenvalue is 0.
            return (0.0, v);
        }
        std::mem::swap(&mut v, &mut hv);
    }
    c.apply(&v, &mut hv);
    (dot(&v, &hv), v)
}

/// Solves `(H + shift I) w = b` by at most `iters` conjugate-gradient steps from 0, stopping
/// when the residual falls below `1e-7·‖b‖` (the products are f32 arithmetic underneath) or
/// the operator stops being positive along the search direction.
fn conjugate_gradient(c: &mut Counted<'_>, b: &[f64], shift: f64, iters: usize) -> Vec<f64> {
    let dim = b.len();
    let mut w = vec![0.0; dim];
    let mut r = b.to_vec();
    let mut p = r.clone();
    let mut ap = vec![0.0; dim];
    let mut rs = dot(&r, &r);
    let tol = 1e-7 * rs.sqrt();
    for _ in 0..iters.min(dim) {
        c.apply(&p, &mut ap);
        ap.iter_mut().zip(&p).for_each(|(a, p)| *a += shift * p);
        let pap = dot(&p, &ap);
        if pap <= 0.0 || !pap.is_finite() {
            break;
        }
        let alpha = rs / pap;
        w.iter_mut().zip(&p).for_each(|(w, p)| *w += alpha * p);
        r.iter_mut().zip(&ap).for_each(|(r, a)| *r -= alpha * a);
        let rs_new = dot(&r, &r);
        if rs_new.sqrt() < tol {
            break;
        }
        let beta = rs_new / rs;
        p.iter_mut().zip(&r).for_each(|(p, r)| *p = r + beta * *p);
        rs = rs_new;
    }
    w
}

/// The smallest eigenvalue, given the largest-magnitude one: with `shift = |λ_max| + eps`,
/// `H + shift I` is positive definite and its inverse's top eigenvalue μ (found by `iters`
/// inverse-iteration steps, each a conjugate-gradient solve of ≤ `cg_iters` products) gives
/// `λ_min = 1/μ − shift`.
pub fn min_eigenvalue(
    op: &mut dyn Hvp,
    lambda_max: f64,
    settings: &HessianSettings,
    rng: &mut impl Rng,
) -> f64 {
    let mut c = Counted { op, calls: 0 };
    min_eig(&mut c, lambda_max, settings, rng)
}

fn min_eig(
    c: &mut Counted<'_>,
    lambda_max: f64,
    settings: &HessianSettings,
    rng: &mut impl Rng,
) -> f64 {
    let shift = lambda_max.abs() + settings.eps;
    let mut v = random_unit(c.op.dim(), rng);
    for _ in 0..settings.power_iters {
        let mut w = conjugate_gradient(c, &v, shift, settings.cg_iters);
        if normalize(&mut w) == 0.0 {
            break;
        }
        v = w;
    }
    let w = conjugate_gradient(c, &v, shift, settings.cg_iters);
    let mu = dot(&v, &w);
    1.0 / mu - shift
}

/// Hutchinson's estimate of tr H from `probes` Rademacher vectors z (E[zᵀHz] = tr H), with
/// its standard error.
pub fn hutchinson_trace(op: &mut dyn Hvp, probes: usize, rng: &mut impl Rng) -> (f64, f64) {
    let mut c = Counted { op, calls: 0 };
    trace(&mut c, probes, rng)
}

fn trace(c: &mut Counted<'_>, probes: usize, rng: &mut impl Rng) -> (f64, f64) {
    let dim = c.op.dim();
    let mut z = vec![0.0; dim];
    let mut hz = vec![0.0; dim];
    let mut samples = Vec::with_capacity(probes);
    for _ in 0..probes {
        z.iter_mut()
            .for_each(|x| *x = if rng.random::<bool>() { 1.0 } else { -1.0 });
        c.apply(&z, &mut hz);
        samples.push(dot(&z, &hz));
    }
    if samples.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = samples.len() as f64;
    let mean = samples.iter().sum::<f64>() / n;
    let se = if samples.len() > 1 {
        let var = samples.iter().map(|s| (s - mean).powi(2)).sum::<f64>() / (n - 1.0);
        (var / n).sqrt()
    } else {
        f64::NAN
    };
    (mean, se)
}

/// λ_max, λ_min, the condition number and the trace of `op`, drawn from `rng`.
pub fn measure(op: &mut dyn Hvp, settings: &HessianSettings, rng: &mut impl Rng) -> HessianReport {
    let dim = op.dim();
    let mut c = Counted { op, calls: 0 };
    let (lambda_max, _) = power(&mut c, settings.power_iters, rng);
    let lambda_min = min_eig(&mut c, lambda_max, settings, rng);
    let (trace, trace_se) = trace(&mut c, settings.trace_probes, rng);
    HessianReport {
        lambda_max,
        lambda_min,
        condition: lambda_max.abs() / lambda_min.abs().max(settings.eps),
        trace,
        trace_se,
        dim,
        hvps: c.calls,
    }
}

/// The metric columns of a measurement taken before (`after = false`) or after an update.
pub fn columns(report: &HessianReport, after: bool) -> [(&'static str, f64); 4] {
    if after {
        [
            ("hessian_lambda_max_after", report.lambda_max),
            ("hessian_lambda_min_after", report.lambda_min),
            ("hessian_condition_after", report.condition),
            ("hessian_trace_after", report.trace),
        ]
    } else {
        [
            ("hessian_lambda_max", report.lambda_max),
            ("hessian_lambda_min", report.lambda_min),
            ("hessian_condition", report.condition),
            ("hessian_trace", report.trace),
        ]
    }
}

/// Every Hessian column (the runner logs them as their latest value, not an interval mean).
pub const COLUMNS: [&str; 8] = [
    "hessian_lambda_max",
    "hessian_lambda_min",
    "hessian_condition",
    "hessian_trace",
    "hessian_lambda_max_after",
    "hessian_lambda_min_after",
    "hessian_condition_after",
    "hessian_trace_after",
];

/// A network's Hessian restricted to a group: `v` (the group's coordinates) is scattered into
/// a zero vector over all parameters, `full` computes the product in f32, and the group's
/// coordinates of the result are gathered back.
pub struct GroupHvp<F: FnMut(&[f32], &mut [f32])> {
    ranges: Vec<(usize, usize)>,
    dim: usize,
    full: F,
    v32: Vec<f32>,
    out32: Vec<f32>,
}

impl<F: FnMut(&[f32], &mut [f32])> GroupHvp<F> {
    /// `full` maps a tangent over all `total` parameters to the full Hessian-vector product.
    pub fn new(ranges: Vec<(usize, usize)>, total: usize, full: F) -> Self {
        let dim = ranges.iter().map(|(a, b)| b - a).sum();
        Self {
            ranges,
            dim,
            full,
            v32: vec![0.0; total],
            out32: vec![0.0; total],
        }
    }
}

impl<F: FnMut(&[f32], &mut [f32])> Hvp for GroupHvp<F> {
    fn dim(&self) -> usize {
        self.dim
    }
    fn apply(&mut self, v: &[f64], out: &mut [f64]) {
        let mut k = 0;
        for &(a, b) in &self.ranges {
            for (dst, src) in self.v32[a..b].iter_mut().zip(&v[k..k + b - a]) {
                *dst = *src as f32;
            }
            k += b - a;
        }
        (self.full)(&self.v32, &mut self.out32);
        let mut k = 0;
        for &(a, b) in &self.ranges {
            for (dst, src) in out[k..k + b - a].iter_mut().zip(&self.out32[a..b]) {
                *dst = *src as f64;
            }
            k += b - a;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use isorl_geometry::rng::stream;

    /// `Q diag(eigs) Qᵀ` with a random orthogonal Q (Gram–Schmidt on normals).
    fn with_spectrum(eigs: &[f64], seed: u64) -> DenseHvp {
        let n = eigs.len();
        let mut rng = stream(seed, 0, 0);
        let mut q: Vec<Vec<f64>> = Vec::new();
        while q.len() < n {
            let mut v: Vec<f64> = (0..n).map(|_| StandardNormal.sample(&mut rng)).collect();
            for u in &q {
                let d = dot(&v, u);
                v.iter_mut().zip(u).for_each(|(x, y)| *x -= d * y);
            }
            if normalize(&mut v) > 1e-6 {
                q.push(v);
            }
        }
        let mut m = vec![0.0; n * n];
        for (k, &e) in eigs.iter().enumerate() {
            for i in 0..n {
                for j in 0..n {
                    m[i * n + j] += e * q[k][i] * q[k][j];
                }
            }
        }
        DenseHvp { matrix: m, n }
    }

    #[test]
    fn power_iteration_finds_the_eigenvalue_of_largest_magnitude() {
        let eigs: Vec<f64> = (0..30).map(|i| 0.1 * i as f64).chain([-1.0, 5.0]).collect();
        let mut op = with_spectrum(&eigs, 1);
        let (l, v) = power_iteration(&mut op, 200, &mut stream(2, 0, 0));
        assert!((l - 5.0).abs() < 1e-9, "{l}");
        assert!((dot(&v, &v) - 1.0).abs() < 1e-12);
        // A dominant negative eigenvalue is found with its sign.
        let eigs: Vec<f64> = (0..20).map(|i| 0.1 * i as f64).chain([-7.0]).collect();
        let (l, _) = power_iteration(&mut with_spectrum(&eigs, 3), 200, &mut stream(4, 0, 0));
        assert!((l + 7.0).abs() < 1e-9, "{l}");
    }

    #[test]
    fn inverse_iteration_finds_the_smallest_eigenvalue() {
        // Indefinite: λ_min = −0.5 among positives up to 4.
        let eigs: Vec<f64> = (1..40).map(|i| 0.1 * i as f64).chain([-0.5]).collect();
        let mut op = with_spectrum(&eigs, 5);
        // Inverse iteration converges as (λ₂ + s)/(λ_min + s) per step, slowly when |λ_min| is
        // small against the shift s = |λ_max| + ε: 200 steps here.
        let settings = HessianSettings {
            power_iters: 200,
            cg_iters: 100,
            ..Default::default()
        };
        let l = min_eigenvalue(&mut op, 3.9, &settings, &mut stream(6, 0, 0));
        assert!((l + 0.5).abs() < 1e-6, "{l}");
        // Positive definite: the smallest positive one.
        let eigs: Vec<f64> = (1..25).map(|i| 0.5 * i as f64).collect();
        let l = min_eigenvalue(
            &mut with_spectrum(&eigs, 7),
            12.0,
            &settings,
            &mut stream(8, 0, 0),
        );
        assert!((l - 0.5).abs() < 1e-6, "{l}");
    }

    #[test]
    fn the_condition_number_follows_the_paper_code_definition() {
        let eigs: Vec<f64> = (1..20).map(|i| i as f64).chain([-0.25]).collect();
        let settings = HessianSettings {
            power_iters: 300,
            cg_iters: 100,
            trace_probes: 10,
            eps: 1e-3,
        };
        let r = measure(
            &mut with_spectrum(&eigs, 9),
            &settings,
            &mut stream(1, 0, 0),
        );
        assert!((r.lambda_max - 19.0).abs() < 1e-6, "{r:?}");
        assert!((r.lambda_min + 0.25).abs() < 1e-5, "{r:?}");
        assert!((r.condition - 76.0).abs() < 1e-2, "{r:?}");
        assert_eq!(r.dim, 20);
        // 301 power products, 301 solves of at most 20 (n) products each, 10 probes.
        assert!(
            r.hvps > 301 + 10 && r.hvps <= 301 + 301 * 20 + 10,
            "{}",
            r.hvps
        );
        // A singular Hessian: |λ_min| is floored at ε.
        let r = measure(
            &mut with_spectrum(&[2.0, 1.0, 0.0], 2),
            &settings,
            &mut stream(1, 0, 0),
        );
        assert!(r.lambda_min.abs() < 1e-6, "{r:?}");
        assert!(
            (r.condition - 2.0 / 1e-3).abs() < 1e-3 * 2.0 / 1e-3,
            "{r:?}"
        );
    }

    #[test]
    fn hutchinson_is_within_its_standard_error_of_the_trace() {
        let eigs: Vec<f64> = (0..50).map(|i| (i as f64 - 20.0) * 0.3).collect();
        let truth: f64 = eigs.iter().sum();
        let mut op = with_spectrum(&eigs, 11);
        let mut within = 0;
        for seed in 0..40 {
            let (t, se) = hutchinson_trace(&mut op, 50, &mut stream(seed, 0, 1));
            assert!(se > 0.0);
            if (t - truth).abs() <= 2.0 * se {
                within += 1;
            }
        }
        // ≈ 95 % of two-standard-error intervals cover the truth: at least 34 of 40
        // (binomial tail below 1 %).
        assert!(within >= 34, "{within} of 40");
        // The trace is exact for a diagonal matrix (zᵢ² = 1).
        let mut diag = DenseHvp {
            matrix: vec![1.0, 0.0, 0.0, 0.0, -3.0, 0.0, 0.0, 0.0, 5.0],
            n: 3,
        };
        let (t, se) = hutchinson_trace(&mut diag, 7, &mut stream(0, 0, 0));
        assert_eq!((t, se), (3.0, 0.0));
    }

    #[test]
    fn groups_follow_parameter_names() {
        use ParamGroup::*;
        assert_eq!(ParamGroup::of_param("torso.grid.conv.weight"), Encoder);
        assert_eq!(
            ParamGroup::of_param("critic.torso.image.convs.0.weight"),
            Encoder
        );
        assert_eq!(ParamGroup::of_param("torso.trunk.layers.0.weight"), Trunk);
        assert_eq!(
            ParamGroup::of_param("torso.residual.blocks.0.w0.weight"),
            Trunk
        );
        assert_eq!(ParamGroup::of_param("head.bias"), Head);
        assert_eq!(ParamGroup::of_param("critic.head.weight"), Head);
        assert_eq!(ParamGroup::of_param("log_std"), Head);
        assert!(ParamGroup::parse("trunks")
            .unwrap_err()
            .contains("encoder, trunk"));
        assert_eq!(ParamGroup::parse("head"), Ok(Head));
    }

    #[test]
    fn a_group_operator_sees_only_its_block() {
        // H = [[2, 1, 0], [1, 3, 4], [0, 4, 5]] over parameters 0..3; the group {1, 2}.
        let m = [2.0f32, 1.0, 0.0, 1.0, 3.0, 4.0, 0.0, 4.0, 5.0];
        let mut op = GroupHvp::new(vec![(1, 3)], 3, |v: &[f32], out: &mut [f32]| {
            for i in 0..3 {
                out[i] = (0..3).map(|j| m[i * 3 + j] * v[j]).sum();
            }
        });
        assert_eq!(op.dim(), 2);
        let mut out = [0.0; 2];
        op.apply(&[1.0, 0.0], &mut out);
        assert_eq!(out, [3.0, 4.0]);
        op.apply(&[0.0, 1.0], &mut out);
        assert_eq!(out, [4.0, 5.0]);
    }
}
