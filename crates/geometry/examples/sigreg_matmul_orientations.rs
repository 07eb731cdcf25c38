//! Times SIGReg's two projections at `pqn-cartpole`'s shape (B 128, D 256, K 16) through faer
//! in each orientation: `Z A` against `(Aᵀ Zᵀ)ᵀ`, and `ds Aᵀ` against `(A dsᵀ)ᵀ` and the
//! accumulating `+= ds Aᵀ` the training step uses. They were within noise of each other
//! (docs/results/fast-path-notes.md), which is why the fast path keeps the plain row-major
//! calls.
//!
//! ```sh
//! cargo run --release -p isorl-geometry --example sigreg_matmul_orientations
//! ```

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use std::time::Instant;
fn main() {
    let (b, d, k) = (128usize, 256usize, 16usize);
    let z: Vec<f32> = (0..b * d)
        .map(|i| ((i * 7919) % 101) as f32 / 50.0 - 1.0)
        .collect();
    let a: Vec<f32> = (0..d * k)
        .map(|i| ((i * 31) % 17) as f32 / 8.0 - 1.0)
        .collect();
    let mut s = vec![0f32; b * k];
    let mut g = vec![0f32; b * d];
    let n = 4000;
    for round in 0..3 {
        let t = Instant::now();
        for _ in 0..n {
            matmul(
                MatMut::from_row_major_slice_mut(&mut s, b, k),
                Accum::Replace,
                MatRef::from_row_major_slice(&z, b, d),
                MatRef::from_row_major_slice(&a, d, k),
                1.0f32,
                Par::Seq,
            );
        }
        let t1 = t.elapsed().as_secs_f64() * 1e6 / n as f64;
        let t = Instant::now();
        for _ in 0..n {
            matmul(
                MatMut::from_column_major_slice_mut(&mut s, k, b),
                Accum::Replace,
                MatRef::from_row_major_slice(&a, d, k).transpose(),
                MatRef::from_row_major_slice(&z, b, d).transpose(),
                1.0f32,
                Par::Seq,
            );
        }
        let t2 = t.elapsed().as_secs_f64() * 1e6 / n as f64;
        let t = Instant::now();
        for _ in 0..n {
            matmul(
                MatMut::from_row_major_slice_mut(&mut g, b, d),
                Accum::Replace,
                MatRef::from_row_major_slice(&s, b, k),
                MatRef::from_row_major_slice(&a, d, k).transpose(),
                1.0f32,
                Par::Seq,
            );
        }
        let t3 = t.elapsed().as_secs_f64() * 1e6 / n as f64;
        let t = Instant::now();
        for _ in 0..n {
            matmul(
                MatMut::from_column_major_slice_mut(&mut g, d, b),
                Accum::Replace,
                MatRef::from_row_major_slice(&a, d, k),
                MatRef::from_row_major_slice(&s, b, k).transpose(),
                1.0f32,
                Par::Seq,
            );
        }
        let t4 = t.elapsed().as_secs_f64() * 1e6 / n as f64;
        let t = Instant::now();
        for _ in 0..n {
            matmul(
                MatMut::from_row_major_slice_mut(&mut g, b, d),
                Accum::Add,
                MatRef::from_row_major_slice(&s, b, k),
                MatRef::from_row_major_slice(&a, d, k).transpose(),
                1.0f32,
                Par::Seq,
            );
        }
        let t5 = t.elapsed().as_secs_f64() * 1e6 / n as f64;
        println!("round {round}: ZA {t1:.1}  (AtZt)t {t2:.1} | dsAt {t3:.1}  (A dst)t {t4:.1}  dsAt+= {t5:.1}");
    }
}
