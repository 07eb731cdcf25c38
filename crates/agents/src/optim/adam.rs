//! Adam (Kingma & Ba) and Rectified Adam (Liu et al. 2020), as `torch.optim.Adam` and
//! `torch.optim.RAdam`: two moments per parameter value, `<parameter>/m` and `<parameter>/v`,
//! shaped like the parameter.

use isorl_geometry::lanes;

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
        lanes::vectorized(
            #[inline(always)]
            || self.step_impl(state, params, grads, lr),
        )
    }
}

impl Adam {
    #[inline(always)]
    fn step_impl(&self, state: &mut OptimizerState, params: &mut [f32], grads: &[f32], lr: f64) {
        assert_eq!(params.len(), grads.len(), "one gradient per parameter");
        let covered: usize = state.tensors.iter().step_by(2).map(|t| t.data.len()).sum();
        assert_eq!(params.len(), covered, "optimizer state of another size");
        state.step += 1;
        let t = state.step as f64;
        let (b1, b2) = (self.beta1, self.beta2);
        let bc1 = 1.0 - b1.powf(t);
        let bc2 = 1.0 - b2.powf(t);
        let (b1f, b2f) = (b1 as f32, b2 as f32);
        let eps = self.eps as f32;
        let bc2_sqrt = bc2.sqrt() as f32;
        // Adam: one step size; RAdam: momentum SGD (`lr_m`) or the rectified step.
        let adam_step = (lr / bc1) as f32;
        let (rectified, rect_scale) = if self.rectified {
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
        } else {
            (false, 0.0)
        };
        let mut at = 0;
        for pair in state.tensors.chunks_exact_mut(2) {
            let (m_t, v_t) = pair.split_at_mut(1);
            let (ms, vs) = (&mut m_t[0].data, &mut v_t[0].data);
            let n = ms.len();
            let (ps, gs) = (&mut params[at..at + n], &grads[at..at + n]);
            at += n;
            let moments = ms.iter_mut().zip(vs.iter_mut());
            if !self.rectified {
                for ((p, &g), (m, v)) in ps.iter_mut().zip(gs).zip(moments) {
                    *m = flush_subnormal(b1f * *m + (1.0 - b1f) * g);
                    *v = flush_subnormal(b2f * *v + (1.0 - b2f) * g * g);
                    *p -= adam_step * *m / (v.sqrt() / bc2_sqrt + eps);
                }
            } else {
                for ((p, &g), (m, v)) in ps.iter_mut().zip(gs).zip(moments) {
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
