//! Row-major matmul helpers over faer, on which the layers of [`crate::layers`] and the
//! hand-written networks compute.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

/// Resizes without caring about the old contents (every caller overwrites all of it).
pub(crate) fn sized(v: &mut Vec<f32>, n: usize) {
    if v.len() != n {
        v.clear();
        v.resize(n, 0.0);
    }
}

/// Row-major `[rows, cols]` views for faer.
fn view(data: &[f32], rows: usize, cols: usize) -> MatRef<'_, f32> {
    MatRef::from_row_major_slice(data, rows, cols)
}

fn view_mut(data: &mut [f32], rows: usize, cols: usize) -> MatMut<'_, f32> {
    MatMut::from_row_major_slice_mut(data, rows, cols)
}

/// Products of at least this many multiply-adds are split over the cores (faer's rayon
/// split). Below it the hand-offs cost more than they save (PQN MinAtar's products run faster
/// single-threaded); PPO MinAtar's 1024-row minibatches gain from both cores (docs/results/fast-path-notes.md).
const PARALLEL_MACS: usize = 1 << 26;

pub(crate) fn par(m: usize, k: usize, n: usize) -> Par {
    if m.saturating_mul(k).saturating_mul(n) >= PARALLEL_MACS {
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
