//! Times the CPU fast path's SIGReg pieces at `pqn-cartpole`'s shape (B = 128, D = 256,
//! K = 16, T = 8): drawing one step's directions and one evaluation with its gradient, each
//! as the median of 40 interleaved rounds of 200 calls, and the two faer matmuls inside the
//! evaluation alone (what is left is the sines and cosines and their sums). The numbers behind the fast path's design notes
//! (`SigReg::directions_into`, `FastScratch`):
//!
//! ```sh
//! cargo run --release -p isorl-geometry --example sigreg_fast_timing
//! ```

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use isorl_geometry::{FastScratch, SigRegConfig};
use std::time::Instant;

fn main() {
    let sig = SigRegConfig::default().build(1).expect("default config");
    let (batch, dim, calls) = (128usize, 256usize, 2000u64);
    let z: Vec<f32> = (0..batch * dim)
        .map(|i| ((i * 7919) % 101) as f32 / 50.0 - 1.0)
        .collect();
    let mut dirs = Vec::new();
    let start = Instant::now();
    for step in 0..calls {
        sig.directions_into(dim, step, &mut dirs);
    }
    let directions_us = start.elapsed().as_secs_f64() * 1e6 / calls as f64;
    // Interleaved rounds of 200 calls each; medians over rounds (this machine's speed drifts
    // by ±25 % over minutes).
    let mut scratch = FastScratch::default();
    let k = sig.config().slices;
    let (mut total, mut s) = (0.0, vec![0f32; batch * k]);
    let mut grad = vec![0f32; batch * dim];
    let (rounds, per) = (40usize, 200usize);
    let mut times = [Vec::new(), Vec::new(), Vec::new()];
    for _ in 0..rounds {
        let start = Instant::now();
        for _ in 0..per {
            total += sig
                .evaluate_fast_into(&z, batch, &dirs, 1.0, &mut scratch)
                .total;
        }
        times[0].push(start.elapsed().as_secs_f64() * 1e6 / per as f64);
        let start = Instant::now();
        for _ in 0..per {
            total += sig
                .evaluate_fast_slopes_into(&z, batch, &dirs, 1.0, &mut scratch)
                .total;
        }
        times[1].push(start.elapsed().as_secs_f64() * 1e6 / per as f64);
        // The two projections alone, as the evaluation calls faer for them.
        let start = Instant::now();
        for _ in 0..per {
            project(&mut s, &z, &dirs, batch, dim, k);
            back_project(&mut grad, &s, &dirs, batch, dim, k);
        }
        times[2].push(start.elapsed().as_secs_f64() * 1e6 / per as f64);
    }
    let median = |t: &mut Vec<f64>| {
        t.sort_by(|a, b| a.partial_cmp(b).unwrap());
        t[t.len() / 2]
    };
    let [mut full, mut slopes, mut matmuls] = times;
    let (full, slopes, matmuls) = (median(&mut full), median(&mut slopes), median(&mut matmuls));
    println!(
        "B {batch}, D {dim}, K {}, T {}: directions {directions_us:.1} µs, evaluate + gradient {full:.1} µs \
         (to the slopes {slopes:.1} µs; its two matmuls alone {matmuls:.1} µs, so the rest ≈ {:.1} µs) \
         (mean loss {:.4})",
        sig.config().slices,
        sig.config().points,
        full - matmuls,
        total / (rounds * per * 2) as f64
    );
}

/// `s = z A`, B × K.
fn project(s: &mut [f32], z: &[f32], a: &[f32], b: usize, d: usize, k: usize) {
    matmul(
        MatMut::from_row_major_slice_mut(s, b, k),
        Accum::Replace,
        MatRef::from_row_major_slice(z, b, d),
        MatRef::from_row_major_slice(a, d, k),
        1.0f32,
        Par::Seq,
    );
}

/// `g = s Aᵀ`, B × D.
fn back_project(g: &mut [f32], s: &[f32], a: &[f32], b: usize, d: usize, k: usize) {
    matmul(
        MatMut::from_row_major_slice_mut(g, b, d),
        Accum::Replace,
        MatRef::from_row_major_slice(s, b, k),
        MatRef::from_row_major_slice(a, d, k).transpose(),
        1.0f32,
        Par::Seq,
    );
}
