//! Adam (Kingma & Ba) and Rectified Adam (Liu et al. 2020), as `torch.optim.Adam` and
//! `torch.optim.RAdam`: two moments per parameter value, `<parameter>/m` and `<parameter>/v`,
//! shaped like the parameter.

use isorl_geometry::lanes;
use rayon::prelude::*;

use super::{flush_subnormal, Optimizer, OptimizerState, StateTensor};
use crate::params::ParamLayout;

/// Adam, or RAdam when `rectified`: plain momentum SGD while the variance estimate is
/// unreliable (ρ_t ≤ 5), rectified Adam after.
#[derive(Debug, Clone, PartialEq)]
pub struct Adam {
    /// RAdam's rectification on.
    pub rectified: bool,
    /// First-moment decay β₁.
    pub beta1: f64,
    /// Second-moment decay β₂.
    pub beta2: f64,
    /// ε added to √v.
    pub eps: f64,
}

impl Optimizer for Adam {
    fn init(&self, layout: &ParamLayout) -> OptimizerState {
        let mut tensors = Vec::with_capacity(2 * layout.slots.len());
        for slot in &layout.slots {
            tensors.push(StateTensor::zeros(&slot.name, "m", &slot.shape));
            tensors.push(StateTensor::zeros(&slot.name, "v", &slot.shape));
        }
        OptimizerState {
            step: 0,
            tensors,
            seed: 0,
        }
    }

    fn step(&self, state: &mut OptimizerState, params: &mut [f32], grads: &[f32], lr: f64) {
        self.update(state, params, grads, 1.0, lr);
    }

    fn step_scaled(
        &self,
        state: &mut OptimizerState,
        params: &mut [f32],
        grads: &[f32],
        grad_scale: Option<f32>,
        lr: f64,
    ) {
        self.update(state, params, grads, grad_scale.unwrap_or(1.0), lr);
    }
}

impl Adam {
    /// One step along `grads · grad_scale`, each gradient scaled as it is read (`g · 1` is
    /// `g` exactly, so an unscaled step is the plain rule's).
    fn update(
        &self,
        state: &mut OptimizerState,
        params: &mut [f32],
        grads: &[f32],
        grad_scale: f32,
        lr: f64,
    ) {
        assert_eq!(params.len(), grads.len(), "one gradient per parameter");
        let covered: usize = state.tensors.iter().step_by(2).map(|t| t.data.len()).sum();
        assert_eq!(params.len(), covered, "optimizer state of another size");
        state.step += 1;
        let rule = StepRule {
            grad_scale,
            ..self.rule(state.step, lr)
        };
        // Each value's update reads only its own gradient and moments, so blocks of values can
        // run on any thread in any order and give the same numbers.
        let mut blocks = Vec::new();
        let mut rest = &mut *params;
        let mut grads = grads;
        for pair in state.tensors.chunks_exact_mut(2) {
            let (m_t, v_t) = pair.split_at_mut(1);
            let n = m_t[0].data.len();
            let (ps, p_rest) = std::mem::take(&mut rest).split_at_mut(n);
            let (gs, g_rest) = grads.split_at(n);
            (rest, grads) = (p_rest, g_rest);
            let ms = m_t[0].data.chunks_mut(BLOCK);
            let vs = v_t[0].data.chunks_mut(BLOCK);
            blocks.extend(
                ps.chunks_mut(BLOCK)
                    .zip(gs.chunks(BLOCK))
                    .zip(ms.zip(vs))
                    .map(|((p, g), (m, v))| (p, g, m, v)),
            );
        }
        let update = |(p, g, m, v): &mut Block<'_>| {
            lanes::vectorized(
                #[inline(always)]
                || rule.apply(p, g, m, v),
            )
        };
        if blocks.len() > 1 {
            blocks.par_iter_mut().for_each(update);
        } else {
            blocks.iter_mut().for_each(update);
        }
    }

    /// The scalars of step `t` (counted from 1) at learning rate `lr`.
    fn rule(&self, t: u64, lr: f64) -> StepRule {
        let t = t as f64;
        let (b1, b2) = (self.beta1, self.beta2);
        let bc1 = 1.0 - b1.powf(t);
        let bc2 = 1.0 - b2.powf(t);
        // RAdam: momentum SGD while ρ_t ≤ 5, the rectified step after.
        let rectified = self.rectified.then(|| {
            let rho_inf = 2.0 / (1.0 - b2) - 1.0;
            let rho_t = rho_inf - 2.0 * t * b2.powf(t) / bc2;
            let on = rho_t > 5.0;
            let rect = if on {
                ((rho_t - 4.0) * (rho_t - 2.0) * rho_inf
                    / ((rho_inf - 4.0) * (rho_inf - 2.0) * rho_t))
                    .sqrt()
            } else {
                0.0
            };
            (on, (lr / bc1 * rect) as f32)
        });
        StepRule {
            b1: b1 as f32,
            b2: b2 as f32,
            eps: self.eps as f32,
            bc2_sqrt: bc2.sqrt() as f32,
            grad_scale: 1.0,
            adam_step: (lr / bc1) as f32,
            rectified,
        }
    }
}

/// Parameter values per block of a parallel step: enough to outweigh handing the block to
/// another thread.
const BLOCK: usize = 1 << 14;

/// One block's parameters, gradients and first and second moments.
type Block<'a> = (&'a mut [f32], &'a [f32], &'a mut [f32], &'a mut [f32]);

/// One step's scalars, shared by every parameter value.
#[derive(Clone, Copy)]
struct StepRule {
    b1: f32,
    b2: f32,
    eps: f32,
    bc2_sqrt: f32,
    /// The factor on every gradient (a clip's; 1 for none).
    grad_scale: f32,
    /// Adam's step size, lr / (1 − β₁ᵗ).
    adam_step: f32,
    /// RAdam only: whether the rectified step is on (ρ_t > 5), and its size.
    rectified: Option<(bool, f32)>,
}

impl StepRule {
    /// The update of one block of values.
    #[inline(always)]
    fn apply(&self, ps: &mut [f32], gs: &[f32], ms: &mut [f32], vs: &mut [f32]) {
        let (b1f, b2f, eps, bc2_sqrt, c) =
            (self.b1, self.b2, self.eps, self.bc2_sqrt, self.grad_scale);
        let moments = ms.iter_mut().zip(vs.iter_mut());
        match self.rectified {
            None => {
                let adam_step = self.adam_step;
                for ((p, &g), (m, v)) in ps.iter_mut().zip(gs).zip(moments) {
                    let g = g * c;
                    *m = flush_subnormal(b1f * *m + (1.0 - b1f) * g);
                    *v = flush_subnormal(b2f * *v + (1.0 - b2f) * g * g);
                    *p -= adam_step * *m / (v.sqrt() / bc2_sqrt + eps);
                }
            }
            Some((rectified, rect_scale)) => {
                let adam_step = self.adam_step;
                for ((p, &g), (m, v)) in ps.iter_mut().zip(gs).zip(moments) {
                    let g = g * c;
                    *m = flush_subnormal(b1f * *m + (1.0 - b1f) * g);
                    *v = flush_subnormal(b2f * *v + (1.0 - b2f) * g * g);
                    if rectified {
                        *p -= rect_scale * *m * (bc2_sqrt / (v.sqrt() + eps));
                    } else {
                        *p -= adam_step * *m;
                    }
                }
            }
        }
    }
}
