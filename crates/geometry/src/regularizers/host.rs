//! The comparison regularizers on host `f32` matrices, each with its analytic gradient: what
//! the CPU fast paths of `isorl-agents` train with. The formulas are the burn versions' in
//! [`super`] (docs/algorithms.md §2); a test checks each value and gradient against burn's
//! autodiff, and the hand derivations against central finite differences.
//!
//! Matrices are row-major: an embedding batch is `[batch, dim]`, a weight `[d_in, d_out]`
//! (burn's `Linear` layout). Sums run in `f64` except the products, which faer computes in
//! `f32`.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use super::{CovarianceWhitening, EmbeddingNorm, Parseval, SimplicialEmbedding};

fn view(data: &[f32], rows: usize, cols: usize) -> MatRef<'_, f32> {
    MatRef::from_row_major_slice(data, rows, cols)
}

fn view_mut(data: &mut [f32], rows: usize, cols: usize) -> MatMut<'_, f32> {
    MatMut::from_row_major_slice_mut(data, rows, cols)
}

/// `aᵀ a` for a row-major `[rows, cols]` matrix, into `out` (`[cols, cols]`).
fn gram(out: &mut Vec<f32>, a: &[f32], rows: usize, cols: usize) {
    out.clear();
    out.resize(cols * cols, 0.0);
    matmul(
        view_mut(out, cols, cols),
        Accum::Replace,
        view(a, rows, cols).transpose(),
        view(a, rows, cols),
        1.0f32,
        Par::Seq,
    );
}

/// `out (+)= alpha · a · g` with `a` `[rows, cols]`, `g` `[cols, cols]`.
fn times(
    out: &mut [f32],
    accum: Accum,
    a: &[f32],
    g: &[f32],
    rows: usize,
    cols: usize,
    alpha: f32,
) {
    matmul(
        view_mut(out, rows, cols),
        accum,
        view(a, rows, cols),
        view(g, cols, cols),
        alpha,
        Par::Seq,
    );
}

/// Reusable buffers of [`CovarianceWhitening::host_loss_grad`] and [`Parseval::host_loss_grad`].
#[derive(Debug, Clone, Default)]
pub struct HostScratch {
    centred: Vec<f32>,
    square: Vec<f32>,
}

impl CovarianceWhitening {
    /// `(variance_term, covariance_term)`, unweighted, of `z` (`[batch, dim]`), and
    /// `grad = scale · ∂(weighted loss)/∂z` (overwritten).
    ///
    /// With `c = z − mean(z)`, `C = cᵀc / m` (`m = max(batch, 2) − 1`) and `G = ∂L/∂C`
    /// (symmetric), `∂L/∂z = (2/m) c G`: the centring's own term vanishes because the columns
    /// of `c` sum to zero.
    pub fn host_loss_grad(
        &self,
        z: &[f32],
        batch: usize,
        dim: usize,
        scale: f32,
        grad: &mut [f32],
        scratch: &mut HostScratch,
    ) -> (f64, f64) {
        assert_eq!(z.len(), batch * dim, "z is not batch × dim");
        assert_eq!(grad.len(), z.len(), "grad is not batch × dim");
        let m = (batch.max(2) - 1) as f64;
        let mut mean = vec![0f64; dim];
        for row in z.chunks_exact(dim) {
            mean.iter_mut().zip(row).for_each(|(s, &v)| *s += v as f64);
        }
        mean.iter_mut().for_each(|s| *s /= batch as f64);
        let c = &mut scratch.centred;
        c.clear();
        c.extend(z.chunks_exact(dim).flat_map(|row| {
            row.iter()
                .zip(&mean)
                .map(|(&v, &mu)| (v as f64 - mu) as f32)
        }));
        let g = &mut scratch.square;
        gram(g, c, batch, dim);
        let (mut variance, mut off) = (0f64, 0f64);
        let d = dim as f64;
        for i in 0..dim {
            for j in 0..dim {
                let cov = g[i * dim + j] as f64 / m;
                // G_ij: ∂L/∂C_ij, written over the Gram matrix in place.
                let dl = if i == j {
                    let std = (cov + self.eps).sqrt();
                    let hinge = 1.0 - std;
                    let mut dl = 0.0;
                    if hinge > 0.0 {
                        variance += hinge;
                        dl = -self.variance_weight / (d * 2.0 * std);
                    }
                    dl
                } else {
                    off += cov * cov;
                    self.covariance_weight * 2.0 * cov / d
                };
                g[i * dim + j] = dl as f32;
            }
        }
        times(
            grad,
            Accum::Replace,
            c,
            g,
            batch,
            dim,
            (2.0 / m) as f32 * scale,
        );
        (variance / d, off / d)
    }
}

impl EmbeddingNorm {
    /// The loss of `z` (`[batch, dim]`) and `grad = scale · ∂loss/∂z` (overwritten).
    pub fn host_loss_grad(
        &self,
        z: &[f32],
        batch: usize,
        dim: usize,
        scale: f32,
        grad: &mut [f32],
    ) -> f64 {
        assert_eq!(z.len(), batch * dim, "z is not batch × dim");
        assert_eq!(grad.len(), z.len(), "grad is not batch × dim");
        let b = batch as f64;
        let mut loss = 0f64;
        for (row, grow) in z.chunks_exact(dim).zip(grad.chunks_exact_mut(dim)) {
            let sq: f64 = row.iter().map(|&v| (v as f64) * (v as f64)).sum();
            // ∂loss/∂z_i = factor · z_i.
            let factor = match self.target {
                None => {
                    loss += sq;
                    2.0 / b
                }
                Some(t) => {
                    let norm = (sq + 1e-12).sqrt();
                    loss += (norm - t) * (norm - t);
                    2.0 * (norm - t) / (b * norm)
                }
            };
            let f = (factor * scale as f64) as f32;
            grow.iter_mut().zip(row).for_each(|(g, &v)| *g = f * v);
        }
        loss / b
    }
}

impl Parseval {
    /// `‖Wᵀ W − s I‖²_F` of one weight `w` (`[d_in, d_out]`), adding `scale · ∂/∂W =
    /// scale · 4 W (WᵀW − s I)` into `grad`.
    pub fn host_loss_grad(
        &self,
        w: &[f32],
        d_in: usize,
        d_out: usize,
        scale: f32,
        grad: &mut [f32],
        scratch: &mut HostScratch,
    ) -> f64 {
        assert_eq!(w.len(), d_in * d_out, "w is not d_in × d_out");
        assert_eq!(grad.len(), w.len(), "grad is not d_in × d_out");
        let e = &mut scratch.square;
        gram(e, w, d_in, d_out);
        let mut loss = 0f64;
        for i in 0..d_out {
            e[i * d_out + i] -= self.scale as f32;
        }
        for v in e.iter() {
            loss += (*v as f64) * (*v as f64);
        }
        times(grad, Accum::Add, w, e, d_in, d_out, 4.0 * scale);
        loss
    }
}

impl SimplicialEmbedding {
    /// `out = softmax(z / τ)` within each group of `group_size` (`z` any whole number of
    /// groups long).
    pub fn host_forward(&self, z: &[f32], out: &mut Vec<f32>) {
        let inv_t = 1.0 / self.temperature;
        out.clear();
        out.resize(z.len(), 0.0);
        for (zg, og) in z
            .chunks_exact(self.group_size)
            .zip(out.chunks_exact_mut(self.group_size))
        {
            let max = zg.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
            let mut total = 0f64;
            for (o, &v) in og.iter_mut().zip(zg) {
                let e = (((v - max) as f64) * inv_t).exp();
                *o = e as f32;
                total += e;
            }
            let inv = 1.0 / total;
            og.iter_mut().for_each(|o| *o = (*o as f64 * inv) as f32);
        }
    }

    /// In place: `d` is ∂L/∂out on entry and ∂L/∂z on exit, `out` the forward's output:
    /// `∂L/∂z = (1/τ) out ⊙ (d − Σ_group d ⊙ out)`.
    pub fn host_backward(&self, out: &[f32], d: &mut [f32]) {
        let inv_t = 1.0 / self.temperature;
        for (og, dg) in out
            .chunks_exact(self.group_size)
            .zip(d.chunks_exact_mut(self.group_size))
        {
            let inner: f64 = og
                .iter()
                .zip(dg.iter())
                .map(|(&o, &g)| o as f64 * g as f64)
                .sum();
            for (g, &o) in dg.iter_mut().zip(og) {
                *g = (inv_t * o as f64 * (*g as f64 - inner)) as f32;
            }
        }
    }
}
