//! The head's term of ∂L/∂embedding in one pass: `(dQ W_headᵀ) ⊙ [relu input > 0]`.
//!
//! Why: through faer this is a K = 2 matmul (a matmul that thin spends its time writing its
//! output) and a second pass for the ReLU mask; here each row's D values are made in
//! registers, 8 at a time, from broadcasts of the row's `dQ` against `W_headᵀ`, masked and
//! stored once. SIGReg's back-projection `ds Aᵀ` stays in faer, which computes it faster than
//! this pass would. Measurements: docs/results/fast-path-notes.md.

use pulp::Simd;

/// Registers of one row made side by side (8 independent multiply-add chains keep both FMA
/// ports busy).
const C: usize = 8;

/// Whether [`head_grad`] handles width `d` (a whole number of `C` registers on every
/// instruction set the dispatch may pick: 8 × 16 lanes).
pub(crate) fn fits(d: usize) -> bool {
    d > 0 && d.is_multiple_of(C * 16)
}

/// `dx = (dq · w_tᵀ) ⊙ [head_input > 0]`: `dq` B × a, `w_t` a × D (the head's weights
/// transposed), `head_input` and `dx` B × D. `d` must [`fits`].
pub(crate) fn head_grad(dx: &mut [f32], dq: &[f32], w_t: &[f32], head_input: &[f32], d: usize) {
    assert!(
        fits(d),
        "embedding width {d} is not a multiple of {}",
        C * 16
    );
    let batch = dx.len() / d;
    let a = dq.len() / batch;
    assert_eq!(dq.len(), batch * a);
    assert_eq!(w_t.len(), a * d);
    assert_eq!(head_input.len(), batch * d);
    pulp::Arch::new().dispatch(Kernel {
        dx,
        dq,
        w_t,
        head_input,
        d,
        a,
    });
}

struct Kernel<'a> {
    dx: &'a mut [f32],
    dq: &'a [f32],
    w_t: &'a [f32],
    head_input: &'a [f32],
    d: usize,
    a: usize,
}

impl pulp::WithSimd for Kernel<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        let nb = self.d / S::F32_LANES;
        let (dx, _) = S::as_mut_simd_f32s(self.dx);
        let (w_t, _) = S::as_simd_f32s(self.w_t);
        let (hi, _) = S::as_simd_f32s(self.head_input);
        let zero = simd.splat_f32s(0.0);
        let a = self.a;
        for (r, (out, h)) in dx.chunks_exact_mut(nb).zip(hi.chunks_exact(nb)).enumerate() {
            let dq = &self.dq[r * a..(r + 1) * a];
            for g in (0..nb).step_by(C) {
                let mut acc = [zero; C];
                for (j, &q) in dq.iter().enumerate() {
                    let b = simd.splat_f32s(q);
                    let w = &w_t[j * nb + g..j * nb + g + C];
                    for c in 0..C {
                        acc[c] = simd.mul_add_e_f32s(b, w[c], acc[c]);
                    }
                }
                for c in 0..C {
                    acc[c] = simd.select_f32s(simd.greater_than_f32s(h[g + c], zero), acc[c], zero);
                }
                out[g..g + C].copy_from_slice(&acc);
            }
        }
    }
}

/// Heads with at most this many actions get [`head_weight_grad`] (it reads the head's
/// input once per two actions).
pub(crate) const FEW_ACTIONS: usize = 4;

/// `g_w += head_inputᵀ · dq` (`g_w` D × a row-major, the head weights' gradient), through a
/// transposed `a × D` buffer `scratch`. Why: a matmul with an output this thin is all
/// overhead in faer. `d` must [`fits`], `a` ≤ [`FEW_ACTIONS`].
pub(crate) fn head_weight_grad(
    g_w: &mut [f32],
    head_input: &[f32],
    dq: &[f32],
    d: usize,
    scratch: &mut Vec<f32>,
) {
    assert!(
        fits(d),
        "embedding width {d} is not a multiple of {}",
        C * 16
    );
    let batch = head_input.len() / d;
    let a = dq.len() / batch;
    assert!(a <= FEW_ACTIONS && dq.len() == batch * a && g_w.len() == d * a);
    scratch.clear();
    scratch.resize(a * d, 0.0);
    pulp::Arch::new().dispatch(WeightGrad {
        out_t: scratch,
        head_input,
        dq,
        d,
        a,
    });
    for (row, g) in g_w.chunks_exact_mut(a).enumerate() {
        for (j, v) in g.iter_mut().enumerate() {
            *v += scratch[j * d + row];
        }
    }
}

struct WeightGrad<'a> {
    out_t: &'a mut [f32],
    head_input: &'a [f32],
    dq: &'a [f32],
    d: usize,
    a: usize,
}

impl pulp::WithSimd for WeightGrad<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        let nb = self.d / S::F32_LANES;
        let (out, _) = S::as_mut_simd_f32s(self.out_t);
        let (hi, _) = S::as_simd_f32s(self.head_input);
        let zero = simd.splat_f32s(0.0);
        let (a, batch) = (self.a, self.head_input.len() / self.d);
        for j0 in (0..a).step_by(2) {
            let pair = j0 + 1 < a;
            for g in (0..nb).step_by(C) {
                let (mut acc0, mut acc1) = ([zero; C], [zero; C]);
                for r in 0..batch {
                    let h = &hi[r * nb + g..r * nb + g + C];
                    let b0 = simd.splat_f32s(self.dq[r * a + j0]);
                    let b1 = simd.splat_f32s(if pair { self.dq[r * a + j0 + 1] } else { 0.0 });
                    for c in 0..C {
                        acc0[c] = simd.mul_add_e_f32s(b0, h[c], acc0[c]);
                        acc1[c] = simd.mul_add_e_f32s(b1, h[c], acc1[c]);
                    }
                }
                out[j0 * nb + g..j0 * nb + g + C].copy_from_slice(&acc0);
                if pair {
                    out[(j0 + 1) * nb + g..(j0 + 1) * nb + g + C].copy_from_slice(&acc1);
                }
            }
        }
    }
}

/// `out = m` transposed: `m` is rows × cols row-major, `out` cols × rows.
pub(crate) fn transpose_into(out: &mut Vec<f32>, m: &[f32], rows: usize, cols: usize) {
    out.clear();
    out.resize(rows * cols, 0.0);
    for (r, row) in m.chunks_exact(cols).enumerate() {
        for (c, &v) in row.iter().enumerate() {
            out[c * rows + r] = v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use isorl_geometry::lanes;

    #[test]
    fn the_one_pass_head_gradient_equals_matmul_then_mask() {
        let (b, d, a) = (5usize, 256usize, 3usize);
        let val = |i: usize, m: usize| ((i * 7919 + m) % 23) as f32 / 11.0 - 1.0;
        let dq: Vec<f32> = (0..b * a).map(|i| val(i, 1)).collect();
        let w: Vec<f32> = (0..d * a).map(|i| val(i, 2)).collect(); // D × a
        let h: Vec<f32> = (0..b * d).map(|i| val(i, 3).max(0.0)).collect();
        let mut w_t = Vec::new();
        transpose_into(&mut w_t, &w, d, a);
        let mut want = vec![0f32; b * d];
        for r in 0..b {
            for col in 0..d {
                let v: f32 = (0..a).map(|j| dq[r * a + j] * w[col * a + j]).sum();
                want[r * d + col] = if h[r * d + col] > 0.0 { v } else { 0.0 };
            }
        }
        let mut got = vec![f32::NAN; b * d];
        lanes::vectorized(|| head_grad(&mut got, &dq, &w_t, &h, d));
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() <= 1e-5 * (1.0 + w.abs()), "{g} vs {w}");
        }
        assert!(fits(128) && fits(512) && !fits(96) && !fits(0));
    }

    #[test]
    fn the_head_weight_gradient_equals_the_matmul_and_accumulates() {
        let d = 128usize;
        let val = |i: usize, m: usize| ((i * 7919 + m) % 23) as f32 / 11.0 - 1.0;
        for (b, a) in [(7usize, 2usize), (5, 3), (4, 1)] {
            let h: Vec<f32> = (0..b * d).map(|i| val(i, 3).max(0.0)).collect();
            let dq: Vec<f32> = (0..b * a).map(|i| val(i, 1)).collect();
            let start: Vec<f32> = (0..d * a).map(|i| val(i, 7)).collect();
            let mut want = start.clone();
            for row in 0..d {
                for j in 0..a {
                    want[row * a + j] +=
                        (0..b).map(|r| h[r * d + row] * dq[r * a + j]).sum::<f32>();
                }
            }
            let (mut got, mut scratch) = (start, Vec::new());
            lanes::vectorized(|| head_weight_grad(&mut got, &h, &dq, d, &mut scratch));
            for (g, w) in got.iter().zip(&want) {
                assert!(
                    (g - w).abs() <= 1e-5 * (1.0 + w.abs()),
                    "B{b} a{a}: {g} vs {w}"
                );
            }
        }
    }
}
