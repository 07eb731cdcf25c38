//! Exact Hessian-vector products on the CPU fast path, for the landscape diagnostics
//! ([`crate::landscape`], docs/algorithms.md §9).
//!
//! Forward-over-reverse differentiation (Pearlmutter's R-operator): for a parameter tangent
//! `v`, the forward pass is differentiated along `v` (the tangent of every activation), the
//! loss's curvature turns the output tangent into the tangent of ∂L/∂outputs, and the backward
//! pass is differentiated along `v` too; the tangent of the parameter gradient is `H v`. ReLU
//! masks are held at their values (the second derivative of ReLU is taken as 0, as autodiff
//! takes it), so the product is that of the Hessian PyTorch's double backward computes in the
//! paper's code, to f32 rounding — no finite-difference step, no kink crossings.
//!
//! Covered: the chain of Dense → [LayerNorm] → [ReLU] blocks (MLP trunks, MinAtar's grid
//! convolution), the residual and multi-skip trunks and the head. The Nature CNN and the
//! simplicial embedding are refused by [`HostQNet::hvp_support`].

use crate::host_net::{HostForward, HostQNet};
use crate::host_ops::{mm, mm_a_bt, mm_a_bt_add, mm_add, mm_at_b};
use crate::layers::dense::{Block, BlockCache};
use crate::layers::norm::layer_norm_input_grad;

/// The tangent of one block's forward pass.
#[derive(Debug, Clone, Default)]
struct Tangent {
    /// Tangent of the normalised pre-activation x̂ (with LayerNorm; unused without).
    xhat: Vec<f32>,
    /// Per row, mean(x̂ ⊙ ẏ) with ẏ the pre-norm tangent: −(1/σ)'s tangent / (1/σ)².
    m_xy: Vec<f32>,
    /// Tangent of the block's output (after norm and ReLU).
    out: Vec<f32>,
}

/// Tangent of `block`'s forward on `rows` rows of input `x` with tangent `xdot` (`None`: the
/// network's input, whose tangent is 0), parameters tangent `v`, primal cache `c`.
fn block_tangent(
    params: &[f32],
    v: &[f32],
    x: &[f32],
    xdot: Option<&[f32]>,
    block: &Block,
    c: &BlockCache,
    t: &mut Tangent,
) {
    let d = block.dense;
    let rows = c.rows;
    let wlen = d.d_in * d.d_out;
    let n = rows * d.d_out;
    let mut ydot = vec![0.0f32; n];
    mm(&mut ydot, x, &v[d.w..d.w + wlen], rows, d.d_in, d.d_out);
    if let Some(xd) = xdot {
        mm_add(
            &mut ydot,
            xd,
            &params[d.w..d.w + wlen],
            rows,
            d.d_in,
            d.d_out,
        );
    }
    let vb = &v[d.b..d.b + d.d_out];
    for row in ydot.chunks_exact_mut(d.d_out) {
        row.iter_mut().zip(vb).for_each(|(y, b)| *y += b);
    }
    match block.norm {
        Some(nm) => {
            let gamma = &params[nm.gamma..nm.gamma + d.d_out];
            let vg = &v[nm.gamma..nm.gamma + d.d_out];
            let vbeta = &v[nm.beta..nm.beta + d.d_out];
            t.m_xy.clear();
            t.out.clear();
            t.out.resize(n, 0.0);
            for ((yrow, xh), (&s, orow)) in ydot
                .chunks_exact_mut(d.d_out)
                .zip(c.xhat.chunks_exact(d.d_out))
                .zip(c.inv_std.iter().zip(t.out.chunks_exact_mut(d.d_out)))
            {
                let m_xy = yrow.iter().zip(xh).map(|(a, b)| a * b).sum::<f32>() / d.d_out as f32;
                t.m_xy.push(m_xy);
                // x̂' = (1/σ)(ẏ − mean ẏ − x̂ mean(x̂ ẏ)): LayerNorm's (symmetric) Jacobian.
                layer_norm_input_grad(yrow, xh, s);
                for (k, o) in orow.iter_mut().enumerate() {
                    *o = vg[k] * xh[k] + gamma[k] * yrow[k] + vbeta[k];
                }
            }
            t.xhat = ydot;
        }
        None => t.out = ydot,
    }
    if block.relu {
        for (o, a) in t.out.iter_mut().zip(&c.out) {
            if *a <= 0.0 {
                *o = 0.0;
            }
        }
    }
}

/// Backward of `block` together with its tangent: `da` and `dda` are ∂L/∂output and its
/// tangent on entry (overwritten). The tangent of the block's parameter gradient is added to
/// `hv`; with `down`, ∂L/∂input and its tangent are written there.
#[allow(clippy::too_many_arguments)]
fn block_backward_tangent(
    params: &[f32],
    v: &[f32],
    block: &Block,
    c: &BlockCache,
    t: &Tangent,
    x: &[f32],
    xdot: Option<&[f32]>,
    da: &mut [f32],
    dda: &mut [f32],
    hv: &mut [f32],
    down: Option<(&mut Vec<f32>, &mut Vec<f32>)>,
) {
    let d = block.dense;
    let rows = c.rows;
    let wlen = d.d_in * d.d_out;
    if block.relu {
        for ((g, gg), o) in da.iter_mut().zip(dda.iter_mut()).zip(&c.out) {
            if *o <= 0.0 {
                *g = 0.0;
                *gg = 0.0;
            }
        }
    }
    if let Some(nm) = block.norm {
        let gamma = &params[nm.gamma..nm.gamma + d.d_out];
        let vg = &v[nm.gamma..nm.gamma + d.d_out];
        let inv_n = 1.0 / d.d_out as f32;
        let mut hv_gamma = vec![0.0f32; d.d_out];
        let mut hv_beta = vec![0.0f32; d.d_out];
        for (r, ((drow, ddrow), (xh, xhd))) in da
            .chunks_exact_mut(d.d_out)
            .zip(dda.chunks_exact_mut(d.d_out))
            .zip(
                c.xhat
                    .chunks_exact(d.d_out)
                    .zip(t.xhat.chunks_exact(d.d_out)),
            )
            .enumerate()
        {
            let s = c.inv_std[r];
            for k in 0..d.d_out {
                hv_gamma[k] += ddrow[k] * xh[k] + drow[k] * xhd[k];
                hv_beta[k] += ddrow[k];
                // ∂L/∂x̂ = γ·do and its tangent γ'·do + γ·do'.
                ddrow[k] = vg[k] * drow[k] + gamma[k] * ddrow[k];
                drow[k] *= gamma[k];
            }
            // drow is ∂L/∂x̂, ddrow its tangent.
            let mu2 = drow.iter().zip(xh).map(|(a, b)| a * b).sum::<f32>() * inv_n;
            let mu2dot = drow.iter().zip(xhd).map(|(a, b)| a * b).sum::<f32>() * inv_n;
            layer_norm_input_grad(drow, xh, s);
            layer_norm_input_grad(ddrow, xh, s);
            // The tangent of J(x̂, σ) through x̂' and (1/σ)' = −(1/σ)² mean(x̂ ẏ).
            let ks = s * t.m_xy[r];
            for k in 0..d.d_out {
                ddrow[k] -= ks * drow[k] + s * (xhd[k] * mu2 + xh[k] * mu2dot);
            }
        }
        hv[nm.gamma..nm.gamma + d.d_out]
            .iter_mut()
            .zip(&hv_gamma)
            .for_each(|(h, g)| *h += g);
        hv[nm.beta..nm.beta + d.d_out]
            .iter_mut()
            .zip(&hv_beta)
            .for_each(|(h, g)| *h += g);
    }
    // da is ∂L/∂y (pre-norm), dda its tangent.
    mm_at_b(&mut hv[d.w..d.w + wlen], x, dda, rows, d.d_in, d.d_out);
    if let Some(xd) = xdot {
        mm_at_b(&mut hv[d.w..d.w + wlen], xd, da, rows, d.d_in, d.d_out);
    }
    for row in dda.chunks_exact(d.d_out) {
        hv[d.b..d.b + d.d_out]
            .iter_mut()
            .zip(row)
            .for_each(|(h, g)| *h += g);
    }
    if let Some((dx, ddx)) = down {
        dx.clear();
        dx.resize(rows * d.d_in, 0.0);
        ddx.clear();
        ddx.resize(rows * d.d_in, 0.0);
        let w = &params[d.w..d.w + wlen];
        mm_a_bt(dx, da, w, rows, d.d_out, d.d_in);
        mm_a_bt(ddx, dda, w, rows, d.d_out, d.d_in);
        mm_a_bt_add(ddx, da, &v[d.w..d.w + wlen], rows, d.d_out, d.d_in);
    }
}

/// The residual part's forward tangents.
#[derive(Default)]
struct ResidualTangent {
    /// Per block: tangent of relu(x) (W₀'s input), of the two blocks, of the block's output.
    relu_in: Vec<Vec<f32>>,
    first: Vec<Tangent>,
    second: Vec<Tangent>,
    out: Vec<Vec<f32>>,
    output: Tangent,
}

impl HostQNet {
    /// Whether [`HostQNet::hvp`] can compute this network: an error naming the part it cannot.
    pub fn hvp_support(&self) -> Result<(), String> {
        if self.cnn.is_some() {
            return Err(
                "Hessian-vector products are not implemented for the Nature CNN \
                 encoder (Atari); they cover MLP, MinAtar and residual networks"
                    .into(),
            );
        }
        if self.simplicial.is_some() {
            return Err(
                "Hessian-vector products are not implemented for the simplicial embedding".into(),
            );
        }
        Ok(())
    }

    /// `hv = H v`, the Hessian of a loss `ℓ(outputs)` with respect to the parameters, times
    /// the parameter tangent `v`, at the forward pass `fwd` (of `params`). `dq` is ∂ℓ/∂outputs
    /// (`[batch, outputs]`) and `curvature(q̇, out)` writes ∇²ℓ·q̇ for an output tangent q̇.
    /// Parameters beyond the network's (`hv.len()` may be longer) are left untouched.
    ///
    /// Panics if [`HostQNet::hvp_support`] refuses the network (callers check it first).
    pub fn hvp(
        &self,
        params: &[f32],
        fwd: &HostForward,
        v: &[f32],
        dq: &[f32],
        curvature: &mut dyn FnMut(&[f32], &mut [f32]),
        hv: &mut [f32],
    ) {
        assert!(self.hvp_support().is_ok(), "checked by hvp_support");
        let net_len = self.head.b + self.head.d_out;
        hv[..net_len].fill(0.0);
        let batch = fwd.batch;
        // Forward tangents: the chain, then the residual part.
        let mut chain: Vec<Tangent> = vec![Tangent::default(); self.blocks.len()];
        for (bi, block) in self.blocks.iter().enumerate() {
            let (done, rest) = chain.split_at_mut(bi);
            let x: &[f32] = if bi == 0 {
                &fwd.input
            } else {
                &fwd.caches[bi - 1].out
            };
            let xdot = (bi > 0).then(|| done[bi - 1].out.as_slice());
            block_tangent(params, v, x, xdot, block, &fwd.caches[bi], &mut rest[0]);
        }
        let g = &fwd.caches.last().expect("a block").out;
        let gdot = &chain.last().expect("a block").out;
        let mut rt = ResidualTangent::default();
        if let Some(res) = &self.residual {
            let rc = &fwd.residual;
            let n = res.blocks.len();
            rt.first = vec![Tangent::default(); n];
            rt.second = vec![Tangent::default(); n];
            for (k, block) in res.blocks.iter().enumerate() {
                let (h, hdot): (&[f32], &[f32]) = if k == 0 {
                    (g, gdot)
                } else {
                    (&rc.out[k - 1], &rt.out[k - 1])
                };
                let rdot: Vec<f32> = hdot
                    .iter()
                    .zip(h)
                    .map(|(d, h)| if *h > 0.0 { *d } else { 0.0 })
                    .collect();
                block_tangent(
                    params,
                    v,
                    &rc.relu_in[k],
                    Some(&rdot),
                    &block.first,
                    &rc.first[k],
                    &mut rt.first[k],
                );
                block_tangent(
                    params,
                    v,
                    &rc.first[k].out,
                    Some(&rt.first[k].out),
                    &block.second,
                    &rc.second[k],
                    &mut rt.second[k],
                );
                let mut out: Vec<f32> = hdot
                    .iter()
                    .zip(&rt.second[k].out)
                    .map(|(a, b)| a + b)
                    .collect();
                if res.global_skip {
                    out.iter_mut().zip(gdot).for_each(|(o, d)| *o += d);
                }
                rt.relu_in.push(rdot);
                rt.out.push(out);
            }
            let (last, last_dot): (&[f32], &[f32]) = match n {
                0 => (g, gdot),
                _ => (&rc.out[n - 1], &rt.out[n - 1]),
            };
            block_tangent(
                params,
                v,
                last,
                Some(last_dot),
                &res.output,
                &rc.output,
                &mut rt.output,
            );
        }
        let edot: &[f32] = if self.residual.is_some() {
            &rt.output.out
        } else {
            gdot
        };
        // The head on relu(embedding): q̇ = ḣ W + h V + b', ḣ = mask · ė.
        let hd = self.head;
        let (d_in, a) = (hd.d_in, hd.d_out);
        let head_w = &params[hd.w..hd.w + d_in * a];
        let head_v = &v[hd.w..hd.w + d_in * a];
        let hdot: Vec<f32> = edot
            .iter()
            .zip(&fwd.head_input)
            .map(|(e, h)| if *h > 0.0 { *e } else { 0.0 })
            .collect();
        let mut qdot = vec![0.0f32; batch * a];
        mm(&mut qdot, &hdot, head_w, batch, d_in, a);
        mm_add(&mut qdot, &fwd.head_input, head_v, batch, d_in, a);
        for row in qdot.chunks_exact_mut(a) {
            row.iter_mut()
                .zip(&v[hd.b..hd.b + a])
                .for_each(|(q, b)| *q += b);
        }
        let mut ddq = vec![0.0f32; batch * a];
        curvature(&qdot, &mut ddq);
        mm_at_b(&mut hv[hd.w..hd.w + d_in * a], &hdot, dq, batch, d_in, a);
        mm_at_b(
            &mut hv[hd.w..hd.w + d_in * a],
            &fwd.head_input,
            &ddq,
            batch,
            d_in,
            a,
        );
        for row in ddq.chunks_exact(a) {
            hv[hd.b..hd.b + a]
                .iter_mut()
                .zip(row)
                .for_each(|(h, g)| *h += g);
        }
        let mut de = vec![0.0f32; batch * d_in];
        let mut dde = vec![0.0f32; batch * d_in];
        mm_a_bt(&mut de, dq, head_w, batch, a, d_in);
        mm_a_bt(&mut dde, &ddq, head_w, batch, a, d_in);
        mm_a_bt_add(&mut dde, dq, head_v, batch, a, d_in);
        for ((g, gg), h) in de.iter_mut().zip(dde.iter_mut()).zip(&fwd.head_input) {
            if *h <= 0.0 {
                *g = 0.0;
                *gg = 0.0;
            }
        }
        // Backward with tangents: the residual part, then the chain.
        if let Some(res) = &self.residual {
            let rc = &fwd.residual;
            let n = res.blocks.len();
            let (last, last_dot): (&[f32], &[f32]) = match n {
                0 => (g, gdot),
                _ => (&rc.out[n - 1], &rt.out[n - 1]),
            };
            let (mut dh, mut ddh) = (Vec::new(), Vec::new());
            block_backward_tangent(
                params,
                v,
                &res.output,
                &rc.output,
                &rt.output,
                last,
                Some(last_dot),
                &mut de,
                &mut dde,
                hv,
                Some((&mut dh, &mut ddh)),
            );
            let mut dg = vec![0.0f32; if res.global_skip { dh.len() } else { 0 }];
            let mut ddg = dg.clone();
            let (mut r, mut rr, mut r2, mut rr2) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
            for (k, block) in res.blocks.iter().enumerate().rev() {
                if res.global_skip {
                    dg.iter_mut().zip(&dh).for_each(|(a, b)| *a += b);
                    ddg.iter_mut().zip(&ddh).for_each(|(a, b)| *a += b);
                }
                let mut a1 = dh.clone();
                let mut aa1 = ddh.clone();
                block_backward_tangent(
                    params,
                    v,
                    &block.second,
                    &rc.second[k],
                    &rt.second[k],
                    &rc.first[k].out,
                    Some(&rt.first[k].out),
                    &mut a1,
                    &mut aa1,
                    hv,
                    Some((&mut r, &mut rr)),
                );
                block_backward_tangent(
                    params,
                    v,
                    &block.first,
                    &rc.first[k],
                    &rt.first[k],
                    &rc.relu_in[k],
                    Some(&rt.relu_in[k]),
                    &mut r,
                    &mut rr,
                    hv,
                    Some((&mut r2, &mut rr2)),
                );
                // Through relu(x) beside the identity path.
                for (((d, dd), (x, xx)), h) in dh
                    .iter_mut()
                    .zip(ddh.iter_mut())
                    .zip(r2.iter().zip(&rr2))
                    .zip(&rc.relu_in[k])
                {
                    if *h > 0.0 {
                        *d += x;
                        *dd += xx;
                    }
                }
            }
            if res.global_skip {
                dh.iter_mut().zip(&dg).for_each(|(a, b)| *a += b);
                ddh.iter_mut().zip(&ddg).for_each(|(a, b)| *a += b);
            }
            de = dh;
            dde = ddh;
        }
        let (mut dx, mut ddx) = (Vec::new(), Vec::new());
        for (bi, block) in self.blocks.iter().enumerate().rev() {
            let x: &[f32] = if bi == 0 {
                &fwd.input
            } else {
                &fwd.caches[bi - 1].out
            };
            let xdot = (bi > 0).then(|| chain[bi - 1].out.as_slice());
            let down = (bi > 0).then_some((&mut dx, &mut ddx));
            block_backward_tangent(
                params,
                v,
                block,
                &fwd.caches[bi],
                &chain[bi],
                x,
                xdot,
                &mut de,
                &mut dde,
                hv,
                down,
            );
            if bi > 0 {
                std::mem::swap(&mut de, &mut dx);
                std::mem::swap(&mut dde, &mut ddx);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::encoders::InputLayout;
    use crate::torso::{NetworkConfig, TrunkKind};

    /// The TD loss of PQN on fixed targets: mean over rows of (q[a] − t)².
    fn td(q: &[f32], actions: &[usize], targets: &[f32], a: usize) -> (f64, Vec<f32>) {
        let b = targets.len();
        let mut dq = vec![0.0f32; q.len()];
        let mut loss = 0.0f64;
        for k in 0..b {
            let e = q[k * a + actions[k]] - targets[k];
            loss += (e as f64).powi(2) / b as f64;
            dq[k * a + actions[k]] = 2.0 * e / b as f32;
        }
        (loss, dq)
    }

    struct Case {
        net: HostQNet,
        params: Vec<f32>,
        obs: Vec<f32>,
        actions: Vec<usize>,
        targets: Vec<f32>,
        batch: usize,
        a: usize,
    }

    impl Case {
        fn hvp(&self, v: &[f32]) -> Vec<f32> {
            let f = self.net.forward(&self.params, &self.obs, self.batch);
            let (_, dq) = td(&f.q, &self.actions, &self.targets, self.a);
            let (acts, a, b) = (&self.actions, self.a, self.batch);
            let mut curv = |qd: &[f32], out: &mut [f32]| {
                out.fill(0.0);
                for k in 0..b {
                    out[k * a + acts[k]] = 2.0 * qd[k * a + acts[k]] / b as f32;
                }
            };
            let mut hv = vec![0.0f32; self.params.len()];
            self.net.hvp(&self.params, &f, v, &dq, &mut curv, &mut hv);
            hv
        }
    }

    fn case(config: NetworkConfig, layout: InputLayout, seed: u64) -> Case {
        use rand::RngExt;
        let device = burn::tensor::Device::flex();
        device.seed(seed);
        let a = 3;
        let q = crate::torso::QNetwork::new(&config, layout, a, &device).unwrap();
        let (mut params, playout) = crate::params::flatten(&q);
        // Away from the trivial init (γ = 1, β = 0, zero biases).
        for (i, v) in params.iter_mut().enumerate() {
            *v += 0.1 * (((i * 7919) % 17) as f32 / 17.0 - 0.5);
        }
        let net = HostQNet::new(&config, layout, a, &playout).expect("a fast path");
        let batch = 6;
        let mut rng = isorl_geometry::rng::stream(seed, 0, 0);
        let obs: Vec<f32> = (0..batch * layout.obs_size())
            .map(|_| rng.random::<f32>() * 2.0 - 0.5)
            .collect();
        let actions: Vec<usize> = (0..batch).map(|_| rng.random_range(0..a)).collect();
        let targets: Vec<f32> = (0..batch).map(|_| rng.random::<f32>() * 2.0).collect();
        Case {
            net,
            params,
            obs,
            actions,
            targets,
            batch,
            a,
        }
    }

    /// The same network and TD loss in f64, written independently of the fast path from the
    /// block structure alone: y = xW + b, LayerNorm (ε 1e-5), ReLU, residual sums, the head on
    /// relu(embedding). `input` is the first block's input (observations or patches).
    fn loss64(c: &Case, p: &[f64], input: &[f64]) -> f64 {
        fn block(p: &[f64], x: &[f64], b: &Block) -> Vec<f64> {
            let d = b.dense;
            let rows = x.len() / d.d_in;
            let mut out = vec![0.0; rows * d.d_out];
            for r in 0..rows {
                let y = &mut out[r * d.d_out..(r + 1) * d.d_out];
                for (o, yo) in y.iter_mut().enumerate() {
                    *yo = p[d.b + o]
                        + (0..d.d_in)
                            .map(|i| x[r * d.d_in + i] * p[d.w + i * d.d_out + o])
                            .sum::<f64>();
                }
                if let Some(n) = b.norm {
                    let m = y.iter().sum::<f64>() / d.d_out as f64;
                    let var = y.iter().map(|v| (v - m).powi(2)).sum::<f64>() / d.d_out as f64;
                    let s = 1.0 / (var + 1e-5).sqrt();
                    for (o, yo) in y.iter_mut().enumerate() {
                        *yo = p[n.gamma + o] * (*yo - m) * s + p[n.beta + o];
                    }
                }
                if b.relu {
                    y.iter_mut().for_each(|v| *v = v.max(0.0));
                }
            }
            out
        }
        let mut x = input.to_vec();
        for b in &c.net.blocks {
            x = block(p, &x, b);
        }
        if let Some(res) = &c.net.residual {
            let g = x.clone();
            for rb in &res.blocks {
                let r: Vec<f64> = x.iter().map(|v| v.max(0.0)).collect();
                let y = block(p, &block(p, &r, &rb.first), &rb.second);
                for (i, xv) in x.iter_mut().enumerate() {
                    *xv += y[i] + if res.global_skip { g[i] } else { 0.0 };
                }
            }
            x = block(p, &x, &res.output);
        }
        let hd = c.net.head;
        let mut loss = 0.0;
        for k in 0..c.batch {
            let a = c.actions[k];
            let q = p[hd.b + a]
                + (0..hd.d_in)
                    .map(|i| x[k * hd.d_in + i].max(0.0) * p[hd.w + i * hd.d_out + a])
                    .sum::<f64>();
            loss += (q - c.targets[k] as f64).powi(2) / c.batch as f64;
        }
        loss
    }

    /// The whole Hessian of [`loss64`] by central second differences in f64. Step 1e-4:
    /// rounding ≈ 1e-16·L/h² ≈ 1e-8 and truncation ≈ h²·(fourth derivative) ≈ 1e-8, so the
    /// oracle is good to about 1e-7 relative; no pre-activation lies within the step's reach
    /// of a ReLU kink at these points (else the comparison would fail by O(1)).
    fn hessian64(c: &Case) -> Vec<f64> {
        let f = c.net.forward(&c.params, &c.obs, c.batch);
        let input: Vec<f64> = f.input.iter().map(|v| *v as f64).collect();
        let p0: Vec<f64> = c.params.iter().map(|v| *v as f64).collect();
        let n = p0.len();
        let h = 1e-4;
        let mut hess = vec![0.0; n * n];
        let mut p = p0.clone();
        let at = |p: &mut Vec<f64>, i: usize, si: f64, j: usize, sj: f64| {
            p[i] += si * h;
            p[j] += sj * h;
            let l = loss64(c, p, &input);
            p[i] = p0[i];
            p[j] = p0[j];
            l
        };
        for i in 0..n {
            for j in i..n {
                let v = (at(&mut p, i, 1.0, j, 1.0)
                    - at(&mut p, i, 1.0, j, -1.0)
                    - at(&mut p, i, -1.0, j, 1.0)
                    + at(&mut p, i, -1.0, j, -1.0))
                    / (4.0 * h * h);
                hess[i * n + j] = v;
                hess[j * n + i] = v;
            }
        }
        hess
    }

    fn rel_err(a: &[f32], b: &[f64]) -> f64 {
        let num: f64 = a.iter().zip(b).map(|(x, y)| (*x as f64 - y).powi(2)).sum();
        let den: f64 = b.iter().map(|y| y * y).sum();
        (num / den).sqrt()
    }

    /// Exact products against the f64 finite-difference Hessian, and symmetry; returns the
    /// largest relative error seen.
    fn check(config: NetworkConfig, layout: InputLayout) -> f64 {
        let c = case(config.clone(), layout, 3);
        let f = c.net.forward(&c.params, &c.obs, c.batch);
        let input: Vec<f64> = f.input.iter().map(|v| *v as f64).collect();
        let p64: Vec<f64> = c.params.iter().map(|v| *v as f64).collect();
        let (l32, _) = td(&f.q, &c.actions, &c.targets, c.a);
        let l64 = loss64(&c, &p64, &input);
        assert!(
            (l32 - l64).abs() < 1e-5 * l64.abs().max(1.0),
            "{l32} vs {l64}"
        );
        let hess = hessian64(&c);
        let n = c.params.len();
        let mut rng = isorl_geometry::rng::stream(9, 0, 0);
        use rand::RngExt;
        let mut worst: f64 = 0.0;
        for _ in 0..3 {
            let v: Vec<f32> = (0..n).map(|_| rng.random::<f32>() - 0.5).collect();
            let exact = c.hvp(&v);
            let oracle: Vec<f64> = (0..n)
                .map(|i| (0..n).map(|j| hess[i * n + j] * v[j] as f64).sum())
                .collect();
            let e = rel_err(&exact, &oracle);
            assert!(e < 1e-4, "relative error {e} for {config:?}");
            worst = worst.max(e);
        }
        eprintln!(
            "{:?} trunk, {} params: worst relative error {worst:.1e}",
            config.trunk, n
        );
        let u: Vec<f32> = (0..n).map(|i| ((i * 7) % 11) as f32 - 5.0).collect();
        let w: Vec<f32> = (0..n).map(|i| ((i * 3) % 5) as f32 - 2.0).collect();
        let uhw: f64 = u.iter().zip(&c.hvp(&w)).map(|(a, b)| (a * b) as f64).sum();
        let whu: f64 = w.iter().zip(&c.hvp(&u)).map(|(a, b)| (a * b) as f64).sum();
        assert!(
            (uhw - whu).abs() <= 1e-4 * uhw.abs().max(whu.abs()),
            "{uhw} vs {whu}"
        );
        worst
    }

    #[test]
    fn the_head_block_is_the_exact_hessian_of_a_quadratic() {
        // With everything below the head fixed, the TD loss is quadratic in the head:
        // H = (2/B) Σ_k [h_k; 1][h_k; 1]ᵀ on the column of action a_k.
        let c = case(
            mlp(true, TrunkKind::Mlp, 1),
            InputLayout::Flat { size: 4 },
            5,
        );
        let f = c.net.forward(&c.params, &c.obs, c.batch);
        let hd = c.net.head;
        let n = c.params.len();
        let mut rng = isorl_geometry::rng::stream(2, 0, 0);
        use rand::RngExt;
        let mut v = vec![0.0f32; n];
        for x in &mut v[hd.w..hd.b + hd.d_out] {
            *x = rng.random::<f32>() - 0.5;
        }
        let hv = c.hvp(&v);
        let mut want = vec![0.0f64; n];
        for k in 0..c.batch {
            let a = c.actions[k];
            let h = &f.head_input[k * hd.d_in..(k + 1) * hd.d_in];
            let hv_dot: f64 = h
                .iter()
                .enumerate()
                .map(|(i, x)| *x as f64 * v[hd.w + i * hd.d_out + a] as f64)
                .sum::<f64>()
                + v[hd.b + a] as f64;
            let s = 2.0 / c.batch as f64 * hv_dot;
            for (i, x) in h.iter().enumerate() {
                want[hd.w + i * hd.d_out + a] += s * *x as f64;
            }
            want[hd.b + a] += s;
        }
        let head = hd.w..hd.b + hd.d_out;
        let e = rel_err(&hv[head.clone()], &want[head]);
        assert!(e < 1e-6, "{e}");
    }

    fn mlp(layer_norm: bool, trunk: TrunkKind, blocks: usize) -> NetworkConfig {
        NetworkConfig {
            layers: 2,
            width: 6,
            layer_norm,
            trunk,
            blocks,
            ..NetworkConfig::default()
        }
    }

    #[test]
    fn the_mlp_hessian_product_matches_the_f64_hessian() {
        let flat = InputLayout::Flat { size: 4 };
        check(mlp(true, TrunkKind::Mlp, 1), flat);
        check(mlp(false, TrunkKind::Mlp, 1), flat);
    }

    #[test]
    fn the_residual_hessian_products_match_the_f64_hessian() {
        let flat = InputLayout::Flat { size: 4 };
        check(mlp(true, TrunkKind::Residual, 2), flat);
        check(mlp(false, TrunkKind::Residual, 1), flat);
        check(mlp(true, TrunkKind::Multiskip, 2), flat);
        check(mlp(true, TrunkKind::Multiskip, 0), flat);
    }

    #[test]
    fn the_minatar_hessian_product_matches_the_f64_hessian() {
        let config = NetworkConfig {
            conv_channels: 2,
            layers: 1,
            width: 6,
            layer_norm: true,
            ..NetworkConfig::default()
        };
        let grid = InputLayout::Grid {
            height: 4,
            width: 3,
            channels: 2,
            padding: crate::encoders::GridPadding::Valid,
            scale: 1.0,
        };
        check(config, grid);
    }
}
