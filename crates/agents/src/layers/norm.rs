//! Normalisations: LayerNorm over a row (the Dense blocks), LayerNorm over a whole map with
//! per-value γ and β (the Nature CNN's), and GroupNorm over HWC maps (the classifier's).

use isorl_geometry::lanes;
use rayon::prelude::*;

use crate::host_ops::sized;

/// LayerNorm's ε (burn's default, as the burn networks use).
pub(crate) const LN_EPS: f32 = 1e-5;

/// LayerNorm statistics of one row (one sample's values): `(mean, 1/σ)`.
#[inline(always)]
pub(crate) fn layer_norm_stats(y: &[f32]) -> (f32, f32) {
    let inv_n = 1.0 / y.len() as f32;
    let mean = lanes::sum(y) * inv_n;
    let var = lanes::sum_sq_dev(y, mean) * inv_n;
    (mean, 1.0 / (var + LN_EPS).sqrt())
}

/// LayerNorm's input gradient for one row, in place: `d` is ∂L/∂x̂ on entry and
/// ∂L/∂(pre-norm) = (1/σ)(d − mean(d) − x̂·mean(d ⊙ x̂)) on exit.
#[inline(always)]
pub(crate) fn layer_norm_input_grad(d: &mut [f32], xh: &[f32], inv_std: f32) {
    let inv_n = 1.0 / d.len() as f32;
    let mean_d = lanes::sum(d) * inv_n;
    let mean_dx = lanes::dot(d, xh) * inv_n;
    for (dv, &x) in d.iter_mut().zip(xh) {
        *dv = inv_std * (*dv - mean_d - x * mean_dx);
    }
}

/// A map's per-value parameters (γ, β or their gradients) from CHW order (`c·P + p`, the
/// order of burn's `[C, H, W]` tensors) into the maps' own HWC order (`p·C + c`).
pub(crate) fn chw_to_hwc(chw: &[f32], c: usize, p: usize, hwc: &mut [f32]) {
    for (pos, row) in hwc.chunks_exact_mut(c).enumerate() {
        for (ch, v) in row.iter_mut().enumerate() {
            *v = chw[ch * p + pos];
        }
    }
}

/// The inverse of [`chw_to_hwc`].
pub(crate) fn hwc_to_chw(hwc: &[f32], c: usize, p: usize, chw: &mut [f32]) {
    for (pos, row) in hwc.chunks_exact(c).enumerate() {
        for (ch, &v) in row.iter().enumerate() {
            chw[ch * p + pos] = v;
        }
    }
}

/// One sample's conv output `o` (`[P, C]`, before bias) → `relu(γ x̂ + β)` in place, x̂ into
/// `xh`; γ and β in the map's HWC order (see [`chw_to_hwc`]). Returns 1/σ.
pub(crate) fn map_layer_norm_relu(
    o: &mut [f32],
    xh: &mut [f32],
    bias: &[f32],
    gamma: &[f32],
    beta: &[f32],
) -> f32 {
    for row in o.chunks_exact_mut(bias.len()) {
        row.iter_mut().zip(bias).for_each(|(v, b)| *v += b);
    }
    let (mean, is) = layer_norm_stats(o);
    for (((v, x), &g), &b) in o.iter_mut().zip(xh.iter_mut()).zip(gamma).zip(beta) {
        *x = (*v - mean) * is;
        *v = (g * *x + b).max(0.0);
    }
    is
}

/// LayerNorm's backward over a batch of maps (`d`, `xh`: `[B, P, C]`, `inv_std`: `[B]`):
/// `d` goes from ∂L/∂(γ x̂ + β) to ∂L/∂(pre-norm) in place, adding into ∂γ and ∂β, which are
/// in CHW order (the parameters' own); γ is in HWC order, as the forward reads it. On the
/// pool, with values independent of the thread count: ∂γ and ∂β are summed per value over
/// the samples in their order (the pool splits the values, never the samples), then each
/// sample goes through γ and the input gradient on its own task. `acc` is scratch.
#[allow(clippy::too_many_arguments)]
pub(crate) fn par_map_layer_norm_backward(
    d: &mut [f32],
    xh: &[f32],
    inv_std: &[f32],
    gamma: &[f32],
    g_gamma: &mut [f32],
    g_beta: &mut [f32],
    c: usize,
    p: usize,
    acc: &mut Vec<f32>,
) {
    let n = c * p;
    assert_eq!(d.len(), inv_std.len() * n, "one 1/σ per map");
    // ∂γ, ∂β gathered into HWC order, so each task owns a contiguous run of values.
    sized(acc, 2 * n);
    let (acc_gamma, acc_beta) = acc.split_at_mut(n);
    chw_to_hwc(g_gamma, c, p, acc_gamma);
    chw_to_hwc(g_beta, c, p, acc_beta);
    const RUN: usize = 1024;
    acc_gamma
        .par_chunks_mut(RUN)
        .zip(acc_beta.par_chunks_mut(RUN))
        .enumerate()
        .for_each(|(r, (gg, gb))| {
            let (start, len) = (r * RUN, gg.len());
            for (ds, xs) in d.chunks_exact(n).zip(xh.chunks_exact(n)) {
                let (ds, xs) = (&ds[start..start + len], &xs[start..start + len]);
                for (((g, b), &dv), &x) in gg.iter_mut().zip(gb.iter_mut()).zip(ds).zip(xs) {
                    *g += dv * x;
                    *b += dv;
                }
            }
        });
    hwc_to_chw(acc_gamma, c, p, g_gamma);
    hwc_to_chw(acc_beta, c, p, g_beta);
    d.par_chunks_exact_mut(n)
        .zip(xh.par_chunks_exact(n))
        .zip(inv_std.par_iter())
        .for_each(|((ds, xs), &is)| {
            ds.iter_mut().zip(gamma).for_each(|(dv, &g)| *dv *= g);
            layer_norm_input_grad(ds, xs, is);
        });
}

/// GroupNorm of HWC maps, PyTorch's `nn.GroupNorm(groups, c)`: per image and group of
/// `c / groups` consecutive channels, the values over all positions are normalised by their
/// mean and biased variance (ε = 1e-5), then scaled by γ and shifted by β per channel.
/// Writes x̂, 1/σ per (image, group) and the output.
#[allow(clippy::too_many_arguments)]
pub(crate) fn group_norm_forward(
    x: &[f32],
    batch: usize,
    c: usize,
    groups: usize,
    gamma: &[f32],
    beta: &[f32],
    xhat: &mut Vec<f32>,
    inv_std: &mut Vec<f32>,
    out: &mut Vec<f32>,
) {
    let cg = c / groups;
    let per_image = x.len() / batch;
    let n = (per_image / c * cg) as f64;
    sized(xhat, x.len());
    sized(out, x.len());
    sized(inv_std, batch * groups);
    for b in 0..batch {
        let img = &x[b * per_image..(b + 1) * per_image];
        let (mut sum, mut sq) = (vec![0.0f64; groups], vec![0.0f64; groups]);
        for px in img.chunks_exact(c) {
            for (ch, &v) in px.iter().enumerate() {
                sum[ch / cg] += v as f64;
            }
        }
        let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
        for px in img.chunks_exact(c) {
            for (ch, &v) in px.iter().enumerate() {
                let d = v as f64 - mean[ch / cg];
                sq[ch / cg] += d * d;
            }
        }
        let is: Vec<f32> = sq
            .iter()
            .map(|s| (1.0 / (s / n + GN_EPS).sqrt()) as f32)
            .collect();
        inv_std[b * groups..(b + 1) * groups].copy_from_slice(&is);
        let xh = &mut xhat[b * per_image..(b + 1) * per_image];
        let o = &mut out[b * per_image..(b + 1) * per_image];
        for ((px, xr), or) in img
            .chunks_exact(c)
            .zip(xh.chunks_exact_mut(c))
            .zip(o.chunks_exact_mut(c))
        {
            for ch in 0..c {
                let g = ch / cg;
                let v = ((px[ch] as f64 - mean[g]) as f32) * is[g];
                xr[ch] = v;
                or[ch] = gamma[ch] * v + beta[ch];
            }
        }
    }
}

/// PyTorch's GroupNorm ε.
pub(crate) const GN_EPS: f64 = 1e-5;

/// Backward of [`group_norm_forward`]: `dy` is ∂L/∂out on entry and ∂L/∂x on exit; γ's and
/// β's gradients are added to `grads` at `slots = (γ offset, β offset)`. Per (image, group)
/// of n values: ∂x = (1/σ)(g − mean(g) − x̂ · mean(g x̂)) with g = γ ∂out.
#[allow(clippy::too_many_arguments)]
pub(crate) fn group_norm_backward(
    xhat: &[f32],
    inv_std: &[f32],
    batch: usize,
    c: usize,
    groups: usize,
    gamma: &[f32],
    dy: &mut [f32],
    grads: &mut [f32],
    slots: (usize, usize),
) {
    let cg = c / groups;
    let per_image = xhat.len() / batch;
    let n = (per_image / c * cg) as f64;
    for b in 0..batch {
        let xh = &xhat[b * per_image..(b + 1) * per_image];
        let d = &mut dy[b * per_image..(b + 1) * per_image];
        let (mut sum_g, mut sum_gx) = (vec![0.0f64; groups], vec![0.0f64; groups]);
        for (dr, xr) in d.chunks_exact_mut(c).zip(xh.chunks_exact(c)) {
            for ch in 0..c {
                grads[slots.0 + ch] += dr[ch] * xr[ch];
                grads[slots.1 + ch] += dr[ch];
                let g = dr[ch] * gamma[ch];
                dr[ch] = g;
                sum_g[ch / cg] += g as f64;
                sum_gx[ch / cg] += (g * xr[ch]) as f64;
            }
        }
        let is = &inv_std[b * groups..(b + 1) * groups];
        for (dr, xr) in d.chunks_exact_mut(c).zip(xh.chunks_exact(c)) {
            for ch in 0..c {
                let k = ch / cg;
                let v = dr[ch] as f64 - sum_g[k] / n - xr[ch] as f64 * sum_gx[k] / n;
                dr[ch] = (v * is[k] as f64) as f32;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(n: usize, k: f32) -> Vec<f32> {
        (0..n).map(|i| ((i as f32 + 1.0) * k).sin()).collect()
    }

    /// GroupNorm's backward (input, γ and β gradients) against central differences of
    /// Σ w·GroupNorm(x) in f64.
    #[test]
    fn group_norm_backward_matches_finite_differences() {
        let (batch, positions, c, groups) = (2, 5, 6, 3);
        let x = values(batch * positions * c, 0.77);
        let gamma = values(c, 1.3);
        let beta = values(c, 0.4);
        let weights = values(x.len(), 0.21);
        let loss = |x: &[f32], gamma: &[f32], beta: &[f32]| -> f64 {
            let (mut xh, mut is, mut out) = (Vec::new(), Vec::new(), Vec::new());
            group_norm_forward(x, batch, c, groups, gamma, beta, &mut xh, &mut is, &mut out);
            out.iter()
                .zip(&weights)
                .map(|(o, w)| *o as f64 * *w as f64)
                .sum()
        };
        let (mut xh, mut is, mut out) = (Vec::new(), Vec::new(), Vec::new());
        group_norm_forward(
            &x, batch, c, groups, &gamma, &beta, &mut xh, &mut is, &mut out,
        );
        // grads holds [γ, β].
        let mut grads = vec![0.0f32; 2 * c];
        let mut dx = weights.clone();
        group_norm_backward(
            &xh,
            &is,
            batch,
            c,
            groups,
            &gamma,
            &mut dx,
            &mut grads,
            (0, c),
        );
        let eps = 1e-2f32;
        let fd = |f: &dyn Fn(f32) -> f64| (f(eps) - f(-eps)) / (2.0 * eps as f64);
        for i in 0..x.len() {
            let d = fd(&|e| {
                let mut y = x.clone();
                y[i] += e;
                loss(&y, &gamma, &beta)
            });
            assert!((d - dx[i] as f64).abs() < 2e-3, "x[{i}]: {d} vs {}", dx[i]);
        }
        for ch in 0..c {
            let dg = fd(&|e| {
                let mut g = gamma.clone();
                g[ch] += e;
                loss(&x, &g, &beta)
            });
            let db = fd(&|e| {
                let mut b = beta.clone();
                b[ch] += e;
                loss(&x, &gamma, &b)
            });
            assert!(
                (dg - grads[ch] as f64).abs() < 2e-3,
                "γ[{ch}]: {dg} vs {}",
                grads[ch]
            );
            assert!(
                (db - grads[c + ch] as f64).abs() < 2e-3,
                "β[{ch}]: {db} vs {}",
                grads[c + ch]
            );
        }
    }

    /// The map LayerNorm's backward against central differences of Σ w·relu(LN(x + b)).
    #[test]
    fn map_layer_norm_backward_matches_finite_differences() {
        let (p, c) = (4, 3);
        let x = values(p * c, 0.9);
        let bias = values(c, 0.5);
        let gamma_chw = values(p * c, 1.7);
        let (mut gamma, mut beta) = (vec![0.0; p * c], vec![0.0; p * c]);
        chw_to_hwc(&gamma_chw, c, p, &mut gamma);
        chw_to_hwc(&values(p * c, 0.3), c, p, &mut beta);
        let weights = values(p * c, 0.33);
        let loss = |x: &[f32]| -> f64 {
            let (mut o, mut xh) = (x.to_vec(), vec![0.0; x.len()]);
            map_layer_norm_relu(&mut o, &mut xh, &bias, &gamma, &beta);
            o.iter()
                .zip(&weights)
                .map(|(o, w)| *o as f64 * *w as f64)
                .sum()
        };
        let (mut o, mut xh) = (x.clone(), vec![0.0; x.len()]);
        let is = map_layer_norm_relu(&mut o, &mut xh, &bias, &gamma, &beta);
        let mut d: Vec<f32> = weights
            .iter()
            .zip(&o)
            .map(|(w, o)| if *o > 0.0 { *w } else { 0.0 })
            .collect();
        let (mut gg, mut gb) = (vec![0.0; p * c], vec![0.0; p * c]);
        let mut acc = Vec::new();
        par_map_layer_norm_backward(&mut d, &xh, &[is], &gamma, &mut gg, &mut gb, c, p, &mut acc);
        let eps = 1e-2f32;
        let central = |f: &dyn Fn(f32) -> f64| (f(eps) - f(-eps)) / (2.0 * eps as f64);
        for i in 0..x.len() {
            let fd = central(&|e| {
                let mut y = x.clone();
                y[i] += e;
                loss(&y)
            });
            assert!((fd - d[i] as f64).abs() < 2e-3, "x[{i}]: {fd} vs {}", d[i]);
        }
        // ∂γ and ∂β: Σ w·relu(γ x̂ + β) is piecewise linear in them.
        let relu_grad = |at: usize| if o[at] > 0.0 { weights[at] as f64 } else { 0.0 };
        for pos in 0..p {
            for ch in 0..c {
                let (hwc, chw) = (pos * c + ch, ch * p + pos);
                let dg = relu_grad(hwc) * xh[hwc] as f64;
                assert!(
                    (dg - gg[chw] as f64).abs() < 1e-5,
                    "γ[{chw}]: {dg} vs {}",
                    gg[chw]
                );
                assert!((relu_grad(hwc) - gb[chw] as f64).abs() < 1e-6, "β[{chw}]");
            }
        }
    }

    /// The batch backward computes what one sample at a time computes, bit for bit, on any
    /// pool (maps longer than one of its runs, γ and β gradients that already hold values).
    #[test]
    fn map_layer_norm_backward_of_a_batch_is_the_same_on_any_pool() {
        let (p, c, batch) = (100, 12, 5);
        let n = p * c;
        let d = values(batch * n, 0.7);
        let xh = values(batch * n, 1.3);
        let inv_std: Vec<f32> = (0..batch).map(|b| 0.5 + b as f32 * 0.25).collect();
        let gamma = values(n, 1.1);
        let (g0, b0) = (values(n, 0.2), values(n, 0.4));
        let mut acc = Vec::new();
        let (mut one_d, mut one_g, mut one_b) = (d.clone(), g0.clone(), b0.clone());
        for s in 0..batch {
            par_map_layer_norm_backward(
                &mut one_d[s * n..(s + 1) * n],
                &xh[s * n..(s + 1) * n],
                &inv_std[s..s + 1],
                &gamma,
                &mut one_g,
                &mut one_b,
                c,
                p,
                &mut acc,
            );
        }
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let (mut bd, mut bg, mut bb) = (d.clone(), g0.clone(), b0.clone());
            pool.install(|| {
                par_map_layer_norm_backward(
                    &mut bd, &xh, &inv_std, &gamma, &mut bg, &mut bb, c, p, &mut acc,
                )
            });
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&bd), bits(&one_d), "input gradient, {threads} threads");
            assert_eq!(bits(&bg), bits(&one_g), "∂γ, {threads} threads");
            assert_eq!(bits(&bb), bits(&one_b), "∂β, {threads} threads");
        }
    }
}
