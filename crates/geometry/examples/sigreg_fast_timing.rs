//! Times the CPU fast path's SIGReg pieces at `pqn-cartpole`'s shape (B = 128, D = 256,
//! K = 16, T = 8): drawing one step's directions and one evaluation with its gradient, each
//! averaged over 2 000 calls. The numbers behind the fast path's design notes
//! (`SigReg::directions_into`, `FastScratch`):
//!
//! ```sh
//! cargo run --release -p isorl-geometry --example sigreg_fast_timing
//! ```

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
    let mut scratch = FastScratch::default();
    let mut total = 0.0;
    let start = Instant::now();
    for _ in 0..calls {
        total += sig
            .evaluate_fast_into(&z, batch, &dirs, 1.0, &mut scratch)
            .total;
    }
    let evaluate_us = start.elapsed().as_secs_f64() * 1e6 / calls as f64;
    println!(
        "B {batch}, D {dim}, K {}, T {}: directions {directions_us:.1} µs, evaluate + gradient {evaluate_us:.1} µs (mean loss {:.4})",
        sig.config().slices,
        sig.config().points,
        total / calls as f64
    );
}
