//! 2×2 max-pooling of HWC maps, stride 2 (the classifier's).

use crate::host_ops::sized;

/// 2×2 max-pool with stride 2 of HWC maps (odd edges dropped, as PyTorch's floor mode),
/// recording where each maximum came from (the first of equal values).
pub(crate) fn max_pool_2x2(
    x: &[f32],
    batch: usize,
    h: usize,
    w: usize,
    c: usize,
    out: &mut Vec<f32>,
    argmax: &mut Vec<u32>,
) {
    let (ho, wo) = (h / 2, w / 2);
    out.clear();
    argmax.clear();
    out.reserve(batch * ho * wo * c);
    argmax.reserve(batch * ho * wo * c);
    for b in 0..batch {
        for y in 0..ho {
            for xx in 0..wo {
                for ch in 0..c {
                    let mut best = f32::NEG_INFINITY;
                    let mut at = 0usize;
                    for (dy, dx) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                        let i = ((b * h + 2 * y + dy) * w + 2 * xx + dx) * c + ch;
                        if x[i] > best {
                            best = x[i];
                            at = i;
                        }
                    }
                    out.push(best);
                    argmax.push(at as u32);
                }
            }
        }
    }
}

/// Backward of [`max_pool_2x2`]: each pooled gradient goes to the input cell its maximum came
/// from; `dx` (the input map's size, `len`) is overwritten.
pub(crate) fn max_pool_2x2_backward(dy: &[f32], argmax: &[u32], len: usize, dx: &mut Vec<f32>) {
    sized(dx, len);
    dx.fill(0.0);
    for (&g, &at) in dy.iter().zip(argmax) {
        dx[at as usize] += g;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn max_pool_takes_the_largest_of_each_window_and_drops_odd_edges() {
        // One 3×3 single-channel map: only the top-left 2×2 window fits.
        let x = [1.0, 5.0, 9.0, 3.0, 2.0, 9.0, 9.0, 9.0, 9.0];
        let (mut out, mut at) = (Vec::new(), Vec::new());
        max_pool_2x2(&x, 1, 3, 3, 1, &mut out, &mut at);
        assert_eq!(out, vec![5.0]);
        assert_eq!(at, vec![1]);
    }

    /// The backward is the pool's derivative: central differences of Σ w·pool(x) in f64 (no
    /// ties, so the pool is differentiable at x) equal the scattered w.
    #[test]
    fn backward_matches_finite_differences() {
        let (batch, h, w, c) = (2, 5, 4, 3);
        let x: Vec<f32> = (0..batch * h * w * c)
            .map(|i| ((i * 7919) % 1013) as f32 / 101.3)
            .collect();
        let (mut out, mut at) = (Vec::new(), Vec::new());
        max_pool_2x2(&x, batch, h, w, c, &mut out, &mut at);
        let weights: Vec<f32> = (0..out.len()).map(|i| (i as f32 * 0.3).sin()).collect();
        let loss = |x: &[f32]| -> f64 {
            let (mut o, mut a) = (Vec::new(), Vec::new());
            max_pool_2x2(x, batch, h, w, c, &mut o, &mut a);
            o.iter()
                .zip(&weights)
                .map(|(o, w)| *o as f64 * *w as f64)
                .sum()
        };
        let mut dx = Vec::new();
        max_pool_2x2_backward(&weights, &at, x.len(), &mut dx);
        let eps = 1e-3;
        for i in 0..x.len() {
            let (mut up, mut down) = (x.clone(), x.clone());
            up[i] += eps;
            down[i] -= eps;
            let fd = (loss(&up) - loss(&down)) / (2.0 * eps as f64);
            assert!(
                (fd - dx[i] as f64).abs() < 1e-3,
                "cell {i}: {fd} vs {}",
                dx[i]
            );
        }
    }
}
