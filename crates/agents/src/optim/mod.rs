//! Optimizers ([`Optimizer`]: Adam and RAdam with PyTorch's semantics, [`adam`]; Kron with
//! kron-torch's, [`kron`]) and global-norm gradient clipping.
//!
//! They act on one flat `f32` host copy of all the parameters (see [`crate::params`]), laid
//! out by a [`ParamLayout`], not on tensors: the networks CPU-scale RL uses have 10⁴–10⁶
//! parameters, where a plain loop costs less than the dozens of small tensor operations per
//! parameter tensor a tensor optimizer would launch. An optimizer's state is a list of named
//! tensors, each belonging to one parameter (`<parameter>/<role>`, e.g.
//! `trunk.layers.0.weight/m`) with its own shape, so a checkpoint stores it as named tensors
//! and an optimizer whose state is not shaped like the parameters (Kron's factors) fits the
//! same type. burn ships no RAdam, and its gradient clipping by norm clips each tensor on its
//! own, while PQN and PPO clip the norm over all parameters together.
//!
//! Adding an optimizer: a file implementing [`Optimizer`], a variant of [`OptimizerKind`]
//! (with its hyper-parameters) and its arm in [`OptimizerConfig::optimizer`].

pub mod adam;
pub mod kron;

pub use kron::KronConfig;

use isorl_geometry::lanes;
use serde::{Deserialize, Serialize};

use crate::params::ParamLayout;

/// Which update rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OptimizerKind {
    /// Adam (Kingma & Ba), as `torch.optim.Adam`.
    Adam,
    /// Rectified Adam (Liu et al. 2020), as `torch.optim.RAdam`: plain momentum SGD while the
    /// variance estimate is unreliable (ρ_t ≤ 5), rectified Adam after.
    Radam,
    /// PSGD with Kronecker-factored preconditioners (Li 2018), as the PyPI package
    /// `kron-torch` 0.3.3 ([`kron`]); its own settings are in the `kron` table.
    Kron,
}

/// An optimizer's hyper-parameters (the learning rate comes with each step, so schedules
/// live with the agent).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimizerConfig {
    /// `adam`, `radam` or `kron`.
    pub kind: OptimizerKind,
    /// First-moment decay β₁ (Kron's momentum too).
    pub beta1: f64,
    /// Second-moment decay β₂ (Adam and RAdam).
    pub beta2: f64,
    /// ε added to √v (Adam and RAdam; PyTorch's default 1e-8).
    pub eps: f64,
    /// Kron's settings (used when `kind = "kron"`; kron-torch's defaults). Left out of a
    /// saved config while they are the defaults, so configs of runs that do not use Kron read
    /// as they did before it existed.
    #[serde(skip_serializing_if = "KronConfig::is_default")]
    pub kron: KronConfig,
}

impl Default for OptimizerConfig {
    /// RAdam with PyTorch's defaults (the paper's PQN optimizer).
    fn default() -> Self {
        Self {
            kind: OptimizerKind::Radam,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            kron: KronConfig::default(),
        }
    }
}

impl OptimizerConfig {
    /// β₁, β₂ in [0, 1) and ε a positive number; `prefix` names the table in messages
    /// (`pqn.optimizer`).
    pub fn check(&self, prefix: &str) -> Result<(), String> {
        for (key, v) in [("beta1", self.beta1), ("beta2", self.beta2)] {
            if !(0.0..1.0).contains(&v) {
                return Err(format!("{prefix}.{key}: {v} must be in [0, 1)"));
            }
        }
        if !(self.eps.is_finite() && self.eps > 0.0) {
            return Err(format!(
                "{prefix}.eps: {} must be a positive number (it keeps the update's division finite)",
                self.eps
            ));
        }
        self.kron.check(prefix)
    }
}

/// One tensor of an optimizer's state.
#[derive(Debug, Clone, PartialEq)]
pub struct StateTensor {
    /// `<parameter>/<role>`: the parameter it belongs to (its layout name) and what it holds.
    pub name: String,
    /// Its shape (the parameter's for Adam's moments).
    pub shape: Vec<usize>,
    /// Its values, row-major.
    pub data: Vec<f32>,
}

impl StateTensor {
    /// Zeros of `shape`, named `<param>/<role>`.
    pub fn zeros(param: &str, role: &str, shape: &[usize]) -> Self {
        Self {
            name: format!("{param}/{role}"),
            shape: shape.to_vec(),
            data: vec![0.0; shape.iter().product()],
        }
    }
}

/// Everything a checkpoint needs to continue an optimizer's updates: the updates taken and
/// its named tensors, in the order the optimizer made them.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct OptimizerState {
    /// Updates taken so far.
    pub step: u64,
    /// The state tensors.
    pub tensors: Vec<StateTensor>,
    /// Seed of the optimizer's own random draws (Kron's probes, drawn from the stream of
    /// `(seed, step)`), derived from the run's seed. Not saved: a resumed run derives it again,
    /// and [`OptimizerState::restore`] keeps it.
    pub seed: u64,
}

impl OptimizerState {
    /// Overwrites each tensor with the saved one of the same name; every saved tensor must
    /// match one of these by name and shape, and every one of these must be saved. The
    /// message names the first tensor that does not fit.
    pub fn restore(&mut self, step: u64, saved: Vec<StateTensor>) -> Result<(), String> {
        let mut by_name: std::collections::HashMap<String, StateTensor> =
            saved.into_iter().map(|t| (t.name.clone(), t)).collect();
        // Checked whole before anything is overwritten: a refused state leaves this one as it
        // was.
        for t in &self.tensors {
            let s = by_name
                .get(&t.name)
                .ok_or_else(|| format!("the optimizer state has no tensor `{}`", t.name))?;
            if s.shape != t.shape || s.data.len() != t.data.len() {
                return Err(format!(
                    "optimizer tensor `{}` has shape {:?}, this run's is {:?}",
                    t.name, s.shape, t.shape
                ));
            }
        }
        if by_name.len() > self.tensors.len() {
            let mine: std::collections::HashSet<&str> =
                self.tensors.iter().map(|t| t.name.as_str()).collect();
            let extra = by_name
                .keys()
                .filter(|k| !mine.contains(k.as_str()))
                .min()
                .cloned()
                .unwrap_or_default();
            return Err(format!(
                "the optimizer state holds `{extra}`, which this run's optimizer does not have"
            ));
        }
        for t in &mut self.tensors {
            t.data = by_name.remove(&t.name).expect("checked above").data;
        }
        self.step = step;
        Ok(())
    }
}

/// An update rule on a flat parameter vector.
pub trait Optimizer {
    /// Fresh state for parameters laid out as `layout`.
    fn init(&self, layout: &ParamLayout) -> OptimizerState;

    /// One update of `params` along `grads` with learning rate `lr`; `state` is what
    /// [`Optimizer::init`] made for the same layout (or its restored copy).
    fn step(&self, state: &mut OptimizerState, params: &mut [f32], grads: &[f32], lr: f64);

    /// [`Optimizer::step`] along `grads` scaled by `grad_scale` (a clip's factor, see
    /// [`clip_factor`]; `None`: unscaled), with the numbers of scaling a copy of `grads` and
    /// stepping along it; `grads` is left as it is. An optimizer that reads each gradient once
    /// (Adam) scales it as it reads, which saves the scaling pass over the gradient.
    fn step_scaled(
        &self,
        state: &mut OptimizerState,
        params: &mut [f32],
        grads: &[f32],
        grad_scale: Option<f32>,
        lr: f64,
    ) {
        match grad_scale {
            Some(c) => {
                let mut scaled = grads.to_vec();
                scale(&mut scaled, c);
                self.step(state, params, &scaled, lr);
            }
            None => self.step(state, params, grads, lr),
        }
    }
}

impl OptimizerConfig {
    /// The update rule this config names.
    pub fn optimizer(&self) -> Box<dyn Optimizer> {
        match self.kind {
            OptimizerKind::Adam | OptimizerKind::Radam => Box::new(self.adam()),
            OptimizerKind::Kron => Box::new(self.kron()),
        }
    }

    fn kron(&self) -> kron::Kron {
        kron::Kron {
            beta1: self.beta1,
            config: self.kron.clone(),
        }
    }

    fn adam(&self) -> adam::Adam {
        adam::Adam {
            rectified: self.kind == OptimizerKind::Radam,
            beta1: self.beta1,
            beta2: self.beta2,
            eps: self.eps,
        }
    }

    /// Fresh state for parameters laid out as `layout` (see [`Optimizer::init`]), its random
    /// draws seeded by `seed` (see [`OptimizerState::seed`]).
    pub fn init(&self, layout: &ParamLayout, seed: u64) -> OptimizerState {
        let mut state = self.optimizer().init(layout);
        state.seed = seed;
        state
    }

    /// One update (see [`Optimizer::step`]); dispatched without an allocation, as it runs
    /// every gradient step.
    pub fn step(&self, state: &mut OptimizerState, params: &mut [f32], grads: &[f32], lr: f64) {
        match self.kind {
            OptimizerKind::Adam | OptimizerKind::Radam => {
                self.adam().step(state, params, grads, lr)
            }
            OptimizerKind::Kron => self.kron().step(state, params, grads, lr),
        }
    }

    /// One update along scaled gradients (see [`Optimizer::step_scaled`]).
    pub fn step_scaled(
        &self,
        state: &mut OptimizerState,
        params: &mut [f32],
        grads: &[f32],
        grad_scale: Option<f32>,
        lr: f64,
    ) {
        match self.kind {
            OptimizerKind::Adam | OptimizerKind::Radam => self
                .adam()
                .step_scaled(state, params, grads, grad_scale, lr),
            OptimizerKind::Kron => self
                .kron()
                .step_scaled(state, params, grads, grad_scale, lr),
        }
    }
}

/// `x`, or 0 where `x` is subnormal (|x| < `f32::MIN_POSITIVE`, 1.2e-38).
///
/// Why: where a parameter's gradient is exactly 0 for long (a unit that never fires), its
/// first moment decays by β₁ each step into the subnormal range and stays there for hundreds
/// of steps, and arithmetic on subnormals is slow (a microcode assist per operation; what it
/// cost `ppo-cartpole` is in docs/results/fast-path-notes.md). Flushing here, rather than
/// setting the CPU's flush-to-zero flag (which Rust treats as undefined behaviour), changes an
/// update by at most lr · 1.2e-38 / ε, below any f32 parameter's resolution.
#[inline(always)]
pub(crate) fn flush_subnormal(x: f32) -> f32 {
    if x.abs() < f32::MIN_POSITIVE {
        0.0
    } else {
        x
    }
}

/// Scales `grads` so their joint L2 norm is at most `max_norm` (as
/// `torch.nn.utils.clip_grad_norm_`: factor `max_norm / (norm + 1e-6)` when below 1), and
/// returns the norm before clipping. `None` leaves them alone and only measures.
pub fn clip_global_norm(grads: &mut [f32], max_norm: Option<f64>) -> f64 {
    let norm = lanes::vectorized(
        #[inline(always)]
        || lanes::sum_sq_f64(grads),
    )
    .sqrt();
    clip_to_norm(grads, norm, max_norm);
    norm
}

/// The clip of [`clip_global_norm`] for gradients whose joint norm `norm` is already known.
pub fn clip_to_norm(grads: &mut [f32], norm: f64, max_norm: Option<f64>) {
    if let Some(c) = clip_factor(norm, max_norm) {
        scale(grads, c);
    }
}

/// The factor [`clip_to_norm`] scales gradients of joint norm `norm` by, or `None` where it
/// leaves them alone (no `max_norm`, or the norm within it).
pub fn clip_factor(norm: f64, max_norm: Option<f64>) -> Option<f32> {
    let coef = max_norm? / (norm + 1e-6);
    (coef < 1.0).then_some(coef as f32)
}

/// `grads *= c`. Each value is scaled alone, so large gradients scale on the pool.
fn scale(grads: &mut [f32], c: f32) {
    use rayon::prelude::*;
    if grads.len() < 1 << 18 {
        grads.iter_mut().for_each(|g| *g *= c);
    } else {
        grads
            .par_chunks_mut(1 << 14)
            .for_each(|block| block.iter_mut().for_each(|g| *g *= c));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::ParamSlot;

    /// One parameter tensor of `n` values.
    fn flat(n: usize) -> ParamLayout {
        ParamLayout {
            slots: vec![ParamSlot {
                name: "w".into(),
                shape: vec![n],
                offset: 0,
            }],
        }
    }

    fn fresh(cfg: &OptimizerConfig, n: usize) -> OptimizerState {
        cfg.init(&flat(n), 0)
    }

    /// RAdam written out from Liu et al.'s Algorithm 2 in f64, one parameter.
    fn radam_by_hand(grads: &[f64], lr: f64, p0: f64) -> Vec<f64> {
        let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-8);
        let (mut m, mut v, mut p) = (0.0, 0.0, p0);
        let rho_inf = 2.0 / (1.0 - b2) - 1.0;
        let mut out = vec![];
        for (i, &g) in grads.iter().enumerate() {
            let t = (i + 1) as f64;
            m = b1 * m + (1.0 - b1) * g;
            v = b2 * v + (1.0 - b2) * g * g;
            let m_hat = m / (1.0 - b1.powf(t));
            let rho = rho_inf - 2.0 * t * b2.powf(t) / (1.0 - b2.powf(t));
            if rho > 5.0 {
                let l = (1.0 - b2.powf(t)).sqrt() / (v.sqrt() + eps);
                let r = ((rho - 4.0) * (rho - 2.0) * rho_inf
                    / ((rho_inf - 4.0) * (rho_inf - 2.0) * rho))
                    .sqrt();
                p -= lr * m_hat * r * l;
            } else {
                p -= lr * m_hat;
            }
            out.push(p);
        }
        out
    }

    /// A step over several blocks of values (two tensors of 50 000 and 7 values) gives the
    /// same parameters and moments on pools of 1, 2 and 3 threads, and each value follows
    /// RAdam's rule by hand as a lone parameter would.
    #[test]
    fn a_blocked_step_is_the_same_on_any_pool() {
        let layout = ParamLayout {
            slots: vec![
                ParamSlot {
                    name: "w".into(),
                    shape: vec![50_000],
                    offset: 0,
                },
                ParamSlot {
                    name: "b".into(),
                    shape: vec![7],
                    offset: 50_000,
                },
            ],
        };
        let cfg = OptimizerConfig::default();
        let n = layout.len();
        let grads: Vec<Vec<f32>> = (0..7)
            .map(|s| {
                (0..n)
                    .map(|i| (((i * 31 + s * 7) % 23) as f32 - 11.0) * 1e-2)
                    .collect()
            })
            .collect();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let mut state = cfg.init(&layout, 0);
                let mut p: Vec<f32> = (0..n).map(|i| (i % 13) as f32 * 0.1).collect();
                for g in &grads {
                    cfg.step(&mut state, &mut p, g, 3e-3);
                }
                (
                    p,
                    state
                        .tensors
                        .into_iter()
                        .map(|t| t.data)
                        .collect::<Vec<_>>(),
                )
            })
        };
        let one = run(1);
        assert_eq!(one, run(2));
        assert_eq!(one, run(3));
        for i in [0, 16_383, 16_384, 49_999, 50_003] {
            let g: Vec<f64> = grads.iter().map(|g| g[i] as f64).collect();
            let want = radam_by_hand(&g, 3e-3, (i % 13) as f64 * 0.1);
            let got = one.0[i] as f64;
            let last = *want.last().unwrap();
            assert!(
                (got - last).abs() <= 1e-6 * (1.0 + last.abs()),
                "value {i}: {got} vs {last}"
            );
        }
    }

    #[test]
    fn radam_follows_its_published_rule_through_the_warm_up_switch() {
        // ρ_t first exceeds 5 at t = 6 for β₂ = 0.999: the sequence covers both branches.
        let grads: Vec<f64> = (0..12).map(|i| 0.5 - 0.13 * i as f64).collect();
        let expected = radam_by_hand(&grads, 0.01, 1.0);
        let cfg = OptimizerConfig::default();
        let mut state = fresh(&cfg, 1);
        let mut p = [1.0f32];
        for (i, &g) in grads.iter().enumerate() {
            cfg.step(&mut state, &mut p, &[g as f32], 0.01);
            assert!(
                (p[0] as f64 - expected[i]).abs() < 1e-6,
                "step {}: {} vs {}",
                i + 1,
                p[0],
                expected[i]
            );
        }
        // Steps 1–5 are momentum SGD: the first moves by exactly lr · g.
        let mut state = fresh(&cfg, 1);
        let mut p = [0.0f32];
        cfg.step(&mut state, &mut p, &[2.0], 0.1);
        assert!((p[0] + 0.2).abs() < 1e-7, "{}", p[0]);
    }

    #[test]
    fn moments_of_a_gradient_gone_to_zero_decay_to_exactly_zero_never_subnormal() {
        for kind in [OptimizerKind::Adam, OptimizerKind::Radam] {
            let cfg = OptimizerConfig {
                kind,
                ..Default::default()
            };
            let mut state = fresh(&cfg, 2);
            let mut p = [0.5f32, 0.5];
            cfg.step(&mut state, &mut p, &[1e-3, 1.0], 1e-3);
            // The first unit's gradient stops; m decays by β₁ = 0.9 a step, past 1e-38 after
            // ≈ 800 steps.
            for _ in 0..1500 {
                cfg.step(&mut state, &mut p, &[0.0, 1.0], 1e-3);
                let (m, v) = (&state.tensors[0].data, &state.tensors[1].data);
                for x in m.iter().chain(v) {
                    assert!(!x.is_subnormal(), "{kind:?}: subnormal moment {x:e}");
                }
            }
            assert_eq!(state.tensors[0].name, "w/m");
            assert_eq!(state.tensors[0].data[0], 0.0, "{kind:?}");
            assert!(
                state.tensors[0].data[1] > 0.5 && p.iter().all(|x| x.is_finite()),
                "{kind:?}"
            );
        }
    }

    #[test]
    fn radam_first_rectified_step_matches_the_closed_form() {
        // A constant gradient g: m̂ = g, v = g²(1 − β₂ᵗ), so l = 1/|g| up to ε and the
        // update at t = 6 is lr · sign(g) · r₆.
        let cfg = OptimizerConfig::default();
        let mut state = fresh(&cfg, 1);
        let mut p = [0.0f32];
        for _ in 0..5 {
            cfg.step(&mut state, &mut p, &[3.0], 1e-3);
        }
        let before = p[0] as f64;
        cfg.step(&mut state, &mut p, &[3.0], 1e-3);
        let (b2, t) = (0.999f64, 6.0f64);
        let rho_inf = 2.0 / (1.0 - b2) - 1.0;
        let rho = rho_inf - 2.0 * t * b2.powf(t) / (1.0 - b2.powf(t));
        let r = ((rho - 4.0) * (rho - 2.0) * rho_inf / ((rho_inf - 4.0) * (rho_inf - 2.0) * rho))
            .sqrt();
        let delta = before - p[0] as f64;
        assert!((delta - 1e-3 * r).abs() < 1e-8, "{delta} vs {}", 1e-3 * r);
        // And before it, five momentum-SGD steps of lr·g each.
        assert!((before + 5.0 * 3e-3).abs() < 1e-6, "{before}");
    }

    #[test]
    fn adam_first_step_moves_each_parameter_by_lr() {
        let cfg = OptimizerConfig {
            kind: OptimizerKind::Adam,
            ..Default::default()
        };
        let mut state = fresh(&cfg, 3);
        let mut p = [0.0f32, 0.0, 0.0];
        cfg.step(&mut state, &mut p, &[5.0, -0.01, 0.0], 0.1);
        assert!(
            (p[0] + 0.1).abs() < 1e-6 && (p[1] - 0.1).abs() < 1e-4 && p[2] == 0.0,
            "{p:?}"
        );
        // With a constant gradient the bias-corrected moments are exactly g and g², so the
        // second step moves by lr again (up to f32 rounding).
        cfg.step(&mut state, &mut p, &[5.0, -0.01, 0.0], 0.1);
        assert!((p[0] + 0.2).abs() < 1e-5, "{p:?}");
    }

    #[test]
    fn clipping_scales_all_gradients_to_the_global_norm() {
        let mut g = vec![3.0f32, 4.0, 0.0, 12.0]; // norm 13
        let norm = clip_global_norm(&mut g, Some(6.5));
        assert!((norm - 13.0).abs() < 1e-9);
        let after = g.iter().map(|x| x * x).sum::<f32>().sqrt();
        assert!((after - 6.5).abs() < 1e-4, "{after}");
        // Directions are kept: one factor for every entry.
        assert!((g[0] / 3.0 - g[3] / 12.0).abs() < 1e-6 && (g[1] / 4.0 - g[0] / 3.0).abs() < 1e-6);
        // Below the limit nothing changes.
        let mut small = vec![0.3f32, 0.4];
        assert!((clip_global_norm(&mut small, Some(1.0)) - 0.5).abs() < 1e-6);
        assert_eq!(small, vec![0.3, 0.4]);
        let mut unclipped = vec![30.0f32, 40.0];
        assert_eq!(clip_global_norm(&mut unclipped, None), 50.0);
        assert_eq!(unclipped, vec![30.0, 40.0]);
        assert_eq!(clip_factor(0.5, Some(1.0)), None);
        assert_eq!(clip_factor(50.0, None), None);
    }

    /// A step along scaled gradients (Adam and RAdam scale each gradient as they read it) gives
    /// the parameters and moments of clipping the gradients first and stepping along them, bit
    /// for bit, for every optimizer, clipped or not, over steps on both sides of RAdam's
    /// warm-up switch, and leaves the gradients as they were.
    #[test]
    fn a_scaled_step_is_the_clip_then_the_step() {
        let layout = ParamLayout {
            slots: vec![
                ParamSlot {
                    name: "w".into(),
                    shape: vec![40, 900],
                    offset: 0,
                },
                ParamSlot {
                    name: "b".into(),
                    shape: vec![900],
                    offset: 36_000,
                },
            ],
        };
        let n = layout.len();
        for kind in [
            OptimizerKind::Adam,
            OptimizerKind::Radam,
            OptimizerKind::Kron,
        ] {
            let cfg = OptimizerConfig {
                kind,
                ..OptimizerConfig::default()
            };
            let (mut s_ref, mut s_fused) = (cfg.init(&layout, 3), cfg.init(&layout, 3));
            let p0: Vec<f32> = (0..n).map(|i| (i % 17) as f32 * 0.05 - 0.4).collect();
            let (mut p_ref, mut p_fused) = (p0.clone(), p0);
            for step in 0..8 {
                // Alternately over and within the norm 10.
                let size = if step % 2 == 0 { 1e-1 } else { 1e-4 };
                let g: Vec<f32> = (0..n)
                    .map(|i| (((i * 7 + step * 13) % 29) as f32 - 14.0) * size)
                    .collect();
                let mut clipped = g.clone();
                let norm = clip_global_norm(&mut clipped, Some(10.0));
                let factor = clip_factor(norm, Some(10.0));
                assert_eq!(factor.is_some(), step % 2 == 0, "step {step}: norm {norm}");
                cfg.step(&mut s_ref, &mut p_ref, &clipped, 1e-3);
                cfg.step_scaled(&mut s_fused, &mut p_fused, &g, factor, 1e-3);
                let same = |a: &[f32], b: &[f32]| {
                    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
                };
                assert!(same(&p_ref, &p_fused), "{kind:?} step {step}: parameters");
                let unscaled: Vec<f32> = (0..n)
                    .map(|i| (((i * 7 + step * 13) % 29) as f32 - 14.0) * size)
                    .collect();
                assert!(
                    same(&g, &unscaled),
                    "{kind:?} step {step}: the gradient changed"
                );
                for (a, b) in s_ref.tensors.iter().zip(&s_fused.tensors) {
                    assert!(same(&a.data, &b.data), "{kind:?} step {step}: {}", a.name);
                }
            }
        }
    }
}

#[cfg(test)]
mod state_tests {
    use super::*;
    use crate::params::ParamSlot;

    fn layout() -> ParamLayout {
        ParamLayout {
            slots: vec![
                ParamSlot {
                    name: "a.weight".into(),
                    shape: vec![2, 3],
                    offset: 0,
                },
                ParamSlot {
                    name: "a.bias".into(),
                    shape: vec![3],
                    offset: 6,
                },
            ],
        }
    }

    /// Adam's state is two moments per parameter, named and shaped after it; one update on
    /// two parameter tensors equals the update of the same values as one tensor.
    #[test]
    fn adam_state_is_named_per_parameter_and_splitting_changes_nothing() {
        let cfg = OptimizerConfig::default();
        let mut state = cfg.init(&layout(), 0);
        let names: Vec<_> = state.tensors.iter().map(|t| t.name.as_str()).collect();
        assert_eq!(names, ["a.weight/m", "a.weight/v", "a.bias/m", "a.bias/v"]);
        assert_eq!(state.tensors[0].shape, [2, 3]);
        let mut whole = cfg.init(
            &ParamLayout {
                slots: vec![ParamSlot {
                    name: "all".into(),
                    shape: vec![9],
                    offset: 0,
                }],
            },
            0,
        );
        let (mut p, mut q) = (vec![0.5f32; 9], vec![0.5f32; 9]);
        for step in 0..8 {
            let g: Vec<f32> = (0..9).map(|i| ((i * 3 + step) % 5) as f32 - 2.0).collect();
            cfg.step(&mut state, &mut p, &g, 1e-2);
            cfg.step(&mut whole, &mut q, &g, 1e-2);
        }
        assert_eq!(p, q);
        assert_eq!(state.tensors[2].data, whole.tensors[0].data[6..]);
    }

    #[test]
    fn restoring_checks_every_name_and_shape() {
        let cfg = OptimizerConfig::default();
        let mut state = cfg.init(&layout(), 0);
        let mut saved = state.tensors.clone();
        saved[1].data[0] = 7.0;
        state.restore(4, saved.clone()).unwrap();
        assert_eq!((state.step, state.tensors[1].data[0]), (4, 7.0));
        let mut wrong = saved.clone();
        wrong[2].shape = vec![4];
        wrong[2].data = vec![0.0; 4];
        let err = state.restore(1, wrong).unwrap_err();
        assert!(err.contains("a.bias/m") && err.contains("[4]"), "{err}");
        let err = state.restore(1, saved[..3].to_vec()).unwrap_err();
        assert!(err.contains("no tensor `a.bias/v`"), "{err}");
        let mut extra = saved.clone();
        extra.push(StateTensor::zeros("b", "m", &[1]));
        let err = state.restore(1, extra).unwrap_err();
        assert!(err.contains("`b/m`"), "{err}");
    }
}
