//! Vectorised inner loops for the hand-written CPU paths (the fast SIGReg here, the host
//! networks and optimizers of `isorl-agents`).
//!
//! Why: the crates build for baseline x86-64 (SSE2), and Rust never reorders a
//! floating-point sum, so `iter().sum()` runs one element at a time (LayerNorm's per-row sums
//! ran as scalar `addss` chains). [`vectorized`] runs a function compiled for AVX-512, or AVX2 + FMA, where the CPU has
//! them (pulp's runtime dispatch; plain code elsewhere), and [`sum`] / [`dot`] keep 16 partial sums, an
//! order the compiler is free to put in vector registers. Results differ from a sequential
//! sum by rounding only.

/// Partial sums kept by [`sum`] and [`dot`]: one AVX-512 or two AVX2 registers of f32.
const LANES: usize = 16;

/// Runs `f` compiled for the best instruction set pulp finds at run time (AVX-512 or
/// AVX2 + FMA on x86-64 CPUs that have them; what AVX-512 gains over AVX2 is in
/// docs/results/fast-path-notes.md). Mark the closure `#[inline(always)]` and have it call only
/// `#[inline(always)]` functions: code that is not inlined into the dispatched function is
/// compiled for the baseline (a profile showed the closure body without a single `ymm`).
#[inline(always)]
pub fn vectorized<R>(f: impl FnOnce() -> R) -> R {
    pulp::Arch::new().dispatch(f)
}

#[inline(always)]
fn fold(acc: [f32; LANES]) -> f32 {
    let mut half = [0f32; LANES / 2];
    for (l, h) in half.iter_mut().enumerate() {
        *h = acc[l] + acc[l + LANES / 2];
    }
    let (mut a, mut b) = (0f32, 0f32);
    for pair in half.chunks_exact(2) {
        a += pair[0];
        b += pair[1];
    }
    a + b
}

/// `Σ x` in 16 interleaved partial sums.
#[inline(always)]
pub fn sum(x: &[f32]) -> f32 {
    let mut acc = [0f32; LANES];
    let chunks = x.chunks_exact(LANES);
    let rest = chunks.remainder();
    for c in chunks {
        for l in 0..LANES {
            acc[l] += c[l];
        }
    }
    rest.iter().fold(fold(acc), |s, v| s + v)
}

/// `Σ a·b` in 16 interleaved partial sums.
#[inline(always)]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "dot of unequal lengths");
    let mut acc = [0f32; LANES];
    let ca = a.chunks_exact(LANES);
    let cb = b.chunks_exact(LANES);
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..LANES {
            acc[l] += x[l] * y[l];
        }
    }
    fold(acc) + tail
}

/// `Σ (x − c)²` in 16 interleaved partial sums.
#[inline(always)]
pub fn sum_sq_dev(x: &[f32], c: f32) -> f32 {
    let mut acc = [0f32; LANES];
    let chunks = x.chunks_exact(LANES);
    let tail: f32 = chunks.remainder().iter().map(|v| (v - c) * (v - c)).sum();
    for ch in chunks {
        for l in 0..LANES {
            let d = ch[l] - c;
            acc[l] += d * d;
        }
    }
    fold(acc) + tail
}

/// `Σ x²` accumulated in f64, 8 partial sums (a global gradient norm).
#[inline(always)]
pub fn sum_sq_f64(x: &[f32]) -> f64 {
    const W: usize = 8;
    let mut acc = [0f64; W];
    let chunks = x.chunks_exact(W);
    let tail: f64 = chunks
        .remainder()
        .iter()
        .map(|&v| (v as f64) * (v as f64))
        .sum();
    for ch in chunks {
        for l in 0..W {
            let v = ch[l] as f64;
            acc[l] += v * v;
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// `Σ a·b` accumulated in f64, 8 partial sums (a cosine between two gradients).
#[inline(always)]
pub fn dot_f64(a: &[f32], b: &[f32]) -> f64 {
    const W: usize = 8;
    assert_eq!(a.len(), b.len(), "dot of unequal lengths");
    let mut acc = [0f64; W];
    let ca = a.chunks_exact(W);
    let cb = b.chunks_exact(W);
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(&x, &y)| x as f64 * y as f64)
        .sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..W {
            acc[l] += x[l] as f64 * y[l] as f64;
        }
    }
    acc.iter().sum::<f64>() + tail
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data(n: usize) -> Vec<f32> {
        (0..n)
            .map(|i| ((i * 37) % 11) as f32 * 0.25 - 1.0)
            .collect()
    }

    #[test]
    fn reductions_equal_sequential_sums_for_every_tail_length() {
        for n in [0, 1, 7, 15, 16, 17, 33, 256, 259] {
            let x = data(n);
            let y: Vec<f32> = x.iter().map(|v| v * 0.5 + 0.125).collect();
            let close = |a: f64, b: f64| (a - b).abs() <= 1e-5 * (1.0 + b.abs());
            let s: f64 = x.iter().map(|&v| v as f64).sum();
            assert!(close(vectorized(|| sum(&x)) as f64, s), "sum n={n}");
            let d: f64 = x.iter().zip(&y).map(|(&a, &b)| a as f64 * b as f64).sum();
            assert!(close(vectorized(|| dot(&x, &y)) as f64, d), "dot n={n}");
            let m = 0.3f32;
            let v: f64 = x.iter().map(|&a| (a as f64 - 0.3) * (a as f64 - 0.3)).sum();
            assert!(close(sum_sq_dev(&x, m) as f64, v), "sum_sq_dev n={n}");
            let q: f64 = x.iter().map(|&a| (a as f64) * (a as f64)).sum();
            assert!(close(sum_sq_f64(&x), q), "sum_sq_f64 n={n}");
            assert!(close(vectorized(|| dot_f64(&x, &y)), d), "dot_f64 n={n}");
        }
    }
}
