//! Timing benchmarks behind `isorl bench`. Each returns plain rows; the binary prints them.
//!
//! Timings on small CPU machines are noisy, so each measurement interleaves the variants
//! (A, B, C, A, B, C, ...) and reports medians.

use std::time::Instant;

use burn::tensor::{Device, Distribution, Tensor};
use isorl_agents::nets::MlpTrunkConfig;
use isorl_geometry::SigRegConfig;
use serde::Serialize;

/// One batch size of the SIGReg benchmark. Times are medians in milliseconds of one
/// forward + backward.
#[derive(Debug, Clone, Serialize)]
pub struct SigRegBenchRow {
    /// Batch size B.
    pub batch: usize,
    /// Embedding width D.
    pub dim: usize,
    /// SIGReg alone on a leaf embedding.
    pub sigreg_ms: f64,
    /// The trunk alone, with a squared-output task loss.
    pub trunk_ms: f64,
    /// The trunk with SIGReg added on its output.
    pub trunk_with_sigreg_ms: f64,
    /// `sigreg_ms / trunk_ms`.
    pub sigreg_share: f64,
    /// `(trunk_with_sigreg_ms − trunk_ms) / trunk_ms`: what SIGReg adds to a training step.
    pub overhead: f64,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn time_ms(f: impl FnOnce()) -> f64 {
    let start = Instant::now();
    f();
    start.elapsed().as_secs_f64() * 1e3
}

/// SIGReg (K, T from `sigreg`) against the paper's trunk (`trunk`) on batches of `dim`-wide
/// inputs, `rounds` interleaved rounds after `warmup` unmeasured ones. `device` must have
/// autodiff on.
pub fn sigreg(
    device: &Device,
    sigreg: &SigRegConfig,
    trunk: &MlpTrunkConfig,
    batches: &[usize],
    rounds: usize,
    warmup: usize,
) -> Result<Vec<SigRegBenchRow>, String> {
    let reg = sigreg.build(0).map_err(|e| e.to_string())?;
    device.seed(0);
    let net = trunk.init(trunk.width, device);
    let dim = trunk.width;
    let mut rows = Vec::new();
    for &batch in batches {
        let x = Tensor::<2>::random([batch, dim], Distribution::Normal(0.0, 1.0), device);
        let mut step = 0u64;
        let mut run_sigreg = || {
            let z = x.clone().require_grad();
            let out = reg.forward(z.clone(), step);
            let grads = out.total.backward();
            let _ = z.grad(&grads).map(|g| g.into_data());
            step += 1;
        };
        let run_trunk = |with_sigreg: bool, step: u64| {
            let z = net.forward(x.clone());
            let mut loss = z.clone().square().mean();
            if with_sigreg {
                loss = loss + reg.forward(z, step).total;
            }
            let grads = loss.backward();
            // Reading one gradient forces the whole backward to have run.
            let w = &net.weights()[0];
            let _ = w.grad(&grads).map(|g| g.into_data());
        };
        let (mut a, mut b, mut c) = (Vec::new(), Vec::new(), Vec::new());
        for round in 0..warmup + rounds {
            let ta = time_ms(&mut run_sigreg);
            let tb = time_ms(|| run_trunk(false, round as u64));
            let tc = time_ms(|| run_trunk(true, round as u64));
            if round >= warmup {
                a.push(ta);
                b.push(tb);
                c.push(tc);
            }
        }
        let (sigreg_ms, trunk_ms, trunk_with_sigreg_ms) = (median(a), median(b), median(c));
        rows.push(SigRegBenchRow {
            batch,
            dim,
            sigreg_ms,
            trunk_ms,
            trunk_with_sigreg_ms,
            sigreg_share: sigreg_ms / trunk_ms,
            overhead: (trunk_with_sigreg_ms - trunk_ms) / trunk_ms,
        });
    }
    Ok(rows)
}
