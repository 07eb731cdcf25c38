//! Optimizers with PyTorch's semantics (Adam, RAdam) and global-norm gradient clipping.
//!
//! They act on one flat `f32` host copy of all the parameters (see [`crate::params`]),
//! not on tensors: the networks CPU-scale RL uses have 10⁴–10⁶ parameters, where a plain loop
//! costs less than the dozens of small tensor operations per parameter tensor a tensor
//! optimizer would launch, and a flat state is trivial to checkpoint and to test against the
//! published update rules. burn ships no RAdam, and its gradient clipping by norm clips each
//! tensor on its own, while PQN and PPO clip the norm over all parameters together.

use isorl_geometry::lanes;
use serde::{Deserialize, Serialize};

/// Which update rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OptimizerKind {
    /// Adam (Kingma & Ba), as `torch.optim.Adam`.
    Adam,
    /// Rectified Adam (Liu et al. 2020), as `torch.optim.RAdam`: plain momentum SGD while the
    /// variance estimate is unreliable (ρ_t ≤ 5), rectified Adam after.
    Radam,
}

/// An optimizer's hyper-parameters (the learning rate comes with each step, so schedules
/// live with the agent).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimizerConfig {
    /// `adam` or `radam`.
    pub kind: OptimizerKind,
    /// First-moment decay β₁.
    pub beta1: f64,
    /// Second-moment decay β₂.
    pub beta2: f64,
    /// ε added to √v (PyTorch's default 1e-8).
    pub eps: f64,
}

impl Default for OptimizerConfig {
    /// RAdam with PyTorch's defaults (the paper's PQN optimizer).
    fn default() -> Self {
        Self {
            kind: OptimizerKind::Radam,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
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
        Ok(())
    }
}

/// The moments and step count; everything a checkpoint needs to continue the same updates.
#[derive(Debug, Clone, PartialEq)]
pub struct OptimizerState {
    /// Updates taken so far.
    pub step: u64,
    /// First moments, one per parameter.
    pub m: Vec<f32>,
    /// Second moments, one per parameter.
    pub v: Vec<f32>,
}

impl OptimizerState {
    /// Zero moments for `n` parameters.
    pub fn new(n: usize) -> Self {
        Self {
            step: 0,
            m: vec![0.0; n],
            v: vec![0.0; n],
        }
    }
}

impl OptimizerConfig {
    /// One update of `params` along `grads` with learning rate `lr`.
    pub fn step(&self, state: &mut OptimizerState, params: &mut [f32], grads: &[f32], lr: f64) {
        lanes::vectorized(
            #[inline(always)]
            || self.step_impl(state, params, grads, lr),
        )
    }

    #[inline(always)]
    fn step_impl(&self, state: &mut OptimizerState, params: &mut [f32], grads: &[f32], lr: f64) {
        assert_eq!(params.len(), grads.len(), "one gradient per parameter");
        assert_eq!(
            params.len(),
            state.m.len(),
            "optimizer state of another size"
        );
        state.step += 1;
        let t = state.step as f64;
        let (b1, b2) = (self.beta1, self.beta2);
        let bc1 = 1.0 - b1.powf(t);
        let bc2 = 1.0 - b2.powf(t);
        let (b1f, b2f) = (b1 as f32, b2 as f32);
        let eps = self.eps as f32;
        let moments = state.m.iter_mut().zip(state.v.iter_mut());
        match self.kind {
            OptimizerKind::Adam => {
                let step_size = (lr / bc1) as f32;
                let bc2_sqrt = bc2.sqrt() as f32;
                for ((p, &g), (m, v)) in params.iter_mut().zip(grads).zip(moments) {
                    *m = flush_subnormal(b1f * *m + (1.0 - b1f) * g);
                    *v = flush_subnormal(b2f * *v + (1.0 - b2f) * g * g);
                    *p -= step_size * *m / (v.sqrt() / bc2_sqrt + eps);
                }
            }
            OptimizerKind::Radam => {
                let rho_inf = 2.0 / (1.0 - b2) - 1.0;
                let rho_t = rho_inf - 2.0 * t * b2.powf(t) / bc2;
                let rectified = rho_t > 5.0;
                let rect = if rectified {
                    ((rho_t - 4.0) * (rho_t - 2.0) * rho_inf
                        / ((rho_inf - 4.0) * (rho_inf - 2.0) * rho_t))
                        .sqrt()
                } else {
                    0.0
                };
                let lr_m = (lr / bc1) as f32;
                let rect_scale = (lr / bc1 * rect) as f32;
                let bc2_sqrt = bc2.sqrt() as f32;
                for ((p, &g), (m, v)) in params.iter_mut().zip(grads).zip(moments) {
                    *m = flush_subnormal(b1f * *m + (1.0 - b1f) * g);
                    *v = flush_subnormal(b2f * *v + (1.0 - b2f) * g * g);
                    if rectified {
                        *p -= rect_scale * *m * (bc2_sqrt / (v.sqrt() + eps));
                    } else {
                        *p -= lr_m * *m;
                    }
                }
            }
        }
    }
}

/// `x`, or 0 where `x` is subnormal (|x| < `f32::MIN_POSITIVE`, 1.2e-38).
///
/// Why: where a parameter's gradient is exactly 0 for long (a unit that never fires), its
/// first moment decays by β₁ each step into the subnormal range and stays there for hundreds
/// of steps, and arithmetic on subnormals is slow (a microcode assist per operation; what it
/// cost `ppo-cartpole` is in docs/results/fast-path-notes.md). Flushing here, rather than setting the CPU's flush-to-zero flag (which
/// Rust treats as undefined behaviour), changes an update by at most lr · 1.2e-38 / ε, below
/// any f32 parameter's resolution.
#[inline(always)]
fn flush_subnormal(x: f32) -> f32 {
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
    if let Some(max_norm) = max_norm {
        let coef = max_norm / (norm + 1e-6);
        if coef < 1.0 {
            let c = coef as f32;
            grads.iter_mut().for_each(|g| *g *= c);
        }
    }
    norm
}

#[cfg(test)]
mod tests {
    use super::*;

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

    #[test]
    fn radam_follows_its_published_rule_through_the_warm_up_switch() {
        // ρ_t first exceeds 5 at t = 6 for β₂ = 0.999: the sequence covers both branches.
        let grads: Vec<f64> = (0..12).map(|i| 0.5 - 0.13 * i as f64).collect();
        let expected = radam_by_hand(&grads, 0.01, 1.0);
        let cfg = OptimizerConfig::default();
        let mut state = OptimizerState::new(1);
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
        let mut state = OptimizerState::new(1);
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
            let mut state = OptimizerState::new(2);
            let mut p = [0.5f32, 0.5];
            cfg.step(&mut state, &mut p, &[1e-3, 1.0], 1e-3);
            // The first unit's gradient stops; m decays by β₁ = 0.9 a step, past 1e-38 after
            // ≈ 800 steps.
            for _ in 0..1500 {
                cfg.step(&mut state, &mut p, &[0.0, 1.0], 1e-3);
                for x in state.m.iter().chain(&state.v) {
                    assert!(!x.is_subnormal(), "{kind:?}: subnormal moment {x:e}");
                }
            }
            assert_eq!(state.m[0], 0.0, "{kind:?}");
            assert!(
                state.m[1] > 0.5 && p.iter().all(|x| x.is_finite()),
                "{kind:?}"
            );
        }
    }

    #[test]
    fn radam_first_rectified_step_matches_the_closed_form() {
        // A constant gradient g: m̂ = g, v = g²(1 − β₂ᵗ), so l = 1/|g| up to ε and the
        // update at t = 6 is lr · sign(g) · r₆.
        let cfg = OptimizerConfig::default();
        let mut state = OptimizerState::new(1);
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
        let mut state = OptimizerState::new(3);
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
    }
}
