//! Row-major matmul helpers over faer, on which the layers of [`crate::layers`] and the
//! hand-written networks compute.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

/// Resizes without caring about the old contents (every caller overwrites all of it).
pub(crate) fn sized(v: &mut Vec<f32>, n: usize) {
    if v.len() != n {
        v.clear();
        v.resize(n, 0.0);
    }
}

/// Sets `v` to zero, on the pool when it is large (the whole gradient of the Atari network,
/// 14 MB, at every step).
pub(crate) fn zero(v: &mut [f32]) {
    if v.len() < 1 << 18 {
        v.fill(0.0);
    } else {
        v.par_chunks_mut(1 << 14).for_each(|b| b.fill(0.0));
    }
}

/// `out[j] += Σᵢ m[i, j]` over the rows of `m` (`[rows, out.len()]`) in order: a bias gradient.
pub(crate) fn add_row_sums(out: &mut [f32], m: &[f32]) {
    for row in m.chunks_exact(out.len()) {
        out.iter_mut().zip(row).for_each(|(o, v)| *o += v);
    }
}

/// [`add_row_sums`] with the columns split over the pool in runs of 16 (one vector of
/// lanes): the same values, since each column still adds its rows in order.
pub(crate) fn par_add_row_sums(out: &mut [f32], m: &[f32]) {
    const RUN: usize = 16;
    let cols = out.len();
    out.par_chunks_mut(RUN).enumerate().for_each(|(r, o)| {
        let (start, len) = (r * RUN, o.len());
        for row in m.chunks_exact(cols) {
            o.iter_mut()
                .zip(&row[start..start + len])
                .for_each(|(o, v)| *o += v);
        }
    });
}

/// Row-major `[rows, cols]` views for faer.
fn view(data: &[f32], rows: usize, cols: usize) -> MatRef<'_, f32> {
    MatRef::from_row_major_slice(data, rows, cols)
}

fn view_mut(data: &mut [f32], rows: usize, cols: usize) -> MatMut<'_, f32> {
    MatMut::from_row_major_slice_mut(data, rows, cols)
}

/// Products of at least this many multiply-adds are split over the cores (faer's rayon
/// split). PQN MinAtar's products run faster single-threaded below it; PPO MinAtar's
/// 1024-row minibatches gain from both cores (docs/results/fast-path-notes.md).
const PARALLEL_MACS: usize = 1 << 26;

/// Inside [`with_idle_pool`], products from this many multiply-adds are split too: the
/// 128-row products of the Atari network's 512-wide trunk.
const IDLE_POOL_MACS: usize = 1 << 24;

thread_local! {
    static IDLE_POOL: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Runs `f` (a batch computed as one chunk, on this thread) with its mid-sized products split
/// over the pool, whose other threads would idle otherwise. Where chunks run side by side,
/// each keeps such products on its own thread. Faer's split gives every value the same
/// dot product in the same order as one thread does (its depth blocking depends on the
/// depth alone; a test holds it to that), so the values do not depend on this choice.
pub(crate) fn with_idle_pool<R>(f: impl FnOnce() -> R) -> R {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            IDLE_POOL.with(|c| c.set(self.0));
        }
    }
    let _restore = Restore(IDLE_POOL.with(|c| c.replace(true)));
    f()
}

pub(crate) fn par(m: usize, k: usize, n: usize) -> Par {
    let macs = m.saturating_mul(k).saturating_mul(n);
    let idle = || IDLE_POOL.with(|c| c.get()) && rayon::current_num_threads() > 1;
    if macs >= PARALLEL_MACS || macs >= IDLE_POOL_MACS && idle() {
        Par::rayon(0)
    } else {
        Par::Seq
    }
}

/// `out = a · b` with a `[m, k]`, b `[k, n]`, all row-major.
pub(crate) fn mm(out: &mut [f32], a: &[f32], b: &[f32], m: usize, k: usize, n: usize) {
    matmul(
        view_mut(out, m, n),
        Accum::Replace,
        view(a, m, k),
        view(b, k, n),
        1.0f32,
        par(m, k, n),
    );
}

/// `out += aᵀ · b` with a `[m, k]`, b `[m, n]`, out `[k, n]`.
pub(crate) fn mm_at_b(out: &mut [f32], a: &[f32], b: &[f32], m: usize, k: usize, n: usize) {
    at_b(out, Accum::Add, a, b, m, k, n);
}

/// `out = aᵀ · b` with a `[m, k]`, b `[m, n]`, out `[k, n]` (overwritten: no need to zero it).
pub(crate) fn mm_at_b_replace(out: &mut [f32], a: &[f32], b: &[f32], m: usize, k: usize, n: usize) {
    at_b(out, Accum::Replace, a, b, m, k, n);
}

fn at_b(out: &mut [f32], accum: Accum, a: &[f32], b: &[f32], m: usize, k: usize, n: usize) {
    matmul(
        view_mut(out, k, n),
        accum,
        view(a, m, k).transpose(),
        view(b, m, n),
        1.0f32,
        par(m, k, n),
    );
}

/// `out = a · bᵀ` with a `[m, n]`, b `[k, n]`, out `[m, k]`.
pub(crate) fn mm_a_bt(out: &mut [f32], a: &[f32], b: &[f32], m: usize, n: usize, k: usize) {
    matmul(
        view_mut(out, m, k),
        Accum::Replace,
        view(a, m, n),
        view(b, k, n).transpose(),
        1.0f32,
        par(m, n, k),
    );
}

/// `out += a · b` with a `[m, k]`, b `[k, n]`.
pub(crate) fn mm_add(out: &mut [f32], a: &[f32], b: &[f32], m: usize, k: usize, n: usize) {
    matmul(
        view_mut(out, m, n),
        Accum::Add,
        view(a, m, k),
        view(b, k, n),
        1.0f32,
        par(m, k, n),
    );
}

/// `out += a · bᵀ` with a `[m, n]`, b `[k, n]`, out `[m, k]`.
pub(crate) fn mm_a_bt_add(out: &mut [f32], a: &[f32], b: &[f32], m: usize, n: usize, k: usize) {
    matmul(
        view_mut(out, m, k),
        Accum::Add,
        view(a, m, n),
        view(b, k, n).transpose(),
        1.0f32,
        par(m, n, k),
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(n: usize, k: f32) -> Vec<f32> {
        (0..n).map(|i| ((i as f32 + 1.0) * k).sin()).collect()
    }

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// A product split over the pool computes every value as one thread does, bit for bit,
    /// on pools of 1, 2 and 3 threads: plain, transposed and accumulating forms, at the
    /// shapes of the Atari trunk (128 × 512 × 512) and of a MinAtar chunk (64 × 1024 × 512),
    /// and at an irregular one (100 × 700 × 320).
    #[test]
    fn a_split_product_computes_what_one_thread_computes() {
        for (m, k, n) in [(128, 512, 512), (64, 1024, 512), (100, 700, 320)] {
            assert!(m * k * n >= IDLE_POOL_MACS && m * k * n < PARALLEL_MACS);
            let a = values(m * k, 0.37);
            let b = values(k * n, 0.11);
            let bt = values(n * k, 0.23);
            let start = values(m * n, 0.05);
            let seq = |out: &mut [f32], accum, transposed: bool| {
                let bv = if transposed {
                    view(&bt, n, k).transpose()
                } else {
                    view(&b, k, n)
                };
                matmul(
                    view_mut(out, m, n),
                    accum,
                    view(&a, m, k),
                    bv,
                    1.0f32,
                    Par::Seq,
                );
            };
            let (mut plain, mut added, mut trans) =
                (vec![0.0; m * n], start.clone(), vec![0.0; m * n]);
            seq(&mut plain, Accum::Replace, false);
            seq(&mut added, Accum::Add, false);
            seq(&mut trans, Accum::Replace, true);
            for threads in [1, 2, 3] {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                let (mut p, mut ad, mut t) = (vec![0.0; m * n], start.clone(), vec![0.0; m * n]);
                pool.install(|| {
                    with_idle_pool(|| {
                        assert_eq!(par(m, k, n) == Par::Seq, threads == 1);
                        mm(&mut p, &a, &b, m, k, n);
                        mm_add(&mut ad, &a, &b, m, k, n);
                        mm_a_bt(&mut t, &a, &bt, m, k, n);
                    });
                    assert_eq!(par(m, k, n), Par::Seq, "outside with_idle_pool");
                });
                assert_eq!(bits(&p), bits(&plain), "a·b {m}×{k}×{n}, {threads} threads");
                assert_eq!(
                    bits(&ad),
                    bits(&added),
                    "+= a·b {m}×{k}×{n}, {threads} threads"
                );
                assert_eq!(
                    bits(&t),
                    bits(&trans),
                    "a·bᵀ {m}×{k}×{n}, {threads} threads"
                );
            }
        }
    }

    /// The column-split row sums equal the plain ones bit for bit on any pool (40 columns:
    /// two whole runs of 16 and a short one).
    #[test]
    fn row_sums_on_the_pool_are_the_plain_ones() {
        let (rows, cols) = (300, 40);
        let m: Vec<f32> = (0..rows * cols)
            .map(|i| ((i as f32 + 1.0) * 0.37).sin())
            .collect();
        let start: Vec<f32> = (0..cols).map(|j| j as f32 * 0.1).collect();
        let mut plain = start.clone();
        add_row_sums(&mut plain, &m);
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let mut split = start.clone();
            pool.install(|| par_add_row_sums(&mut split, &m));
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&split), bits(&plain), "{threads} threads");
        }
    }
}
