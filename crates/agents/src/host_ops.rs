//! Row-major matmul helpers over faer, shared by the hand-written CPU networks
//! ([`crate::host_net`], [`crate::classifier`]).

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

/// Single-threaded: measured on this 2-core machine, a whole PQN MinAtar run is faster
/// this way (8.0k vs 7.2k steps/s) than with faer's rayon split of the larger products,
/// whose hand-offs cost more than they save at these sizes. Studies that want both cores
/// run independent jobs side by side instead.
const PAR: Par = Par::Seq;

/// `out = a · b` with a `[m, k]`, b `[k, n]`, all row-major.
pub(crate) fn mm(out: &mut [f32], a: &[f32], b: &[f32], m: usize, k: usize, n: usize) {
    matmul(
        view_mut(out, m, n),
        Accum::Replace,
        view(a, m, k),
        view(b, k, n),
        1.0f32,
        PAR,
    );
}

/// `out += aᵀ · b` with a `[m, k]`, b `[m, n]`, out `[k, n]`.
pub(crate) fn mm_at_b(out: &mut [f32], a: &[f32], b: &[f32], m: usize, k: usize, n: usize) {
    matmul(
        view_mut(out, k, n),
        Accum::Add,
        view(a, m, k).transpose(),
        view(b, m, n),
        1.0f32,
        PAR,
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
        PAR,
    );
}
