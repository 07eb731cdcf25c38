use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use std::time::Instant;
fn time<F: FnMut()>(name: &str, mut f: F) {
    for _ in 0..5 {
        f();
    }
    let t = Instant::now();
    for _ in 0..50 {
        f();
    }
    println!("{name}: {:.1} µs", t.elapsed().as_secs_f64() * 1e6 / 50.0);
}
fn main() {
    for &(m, k, n) in &[
        (128usize, 1600usize, 128usize),
        (12800, 36, 16),
        (128, 256, 256),
    ] {
        let a: Vec<f32> = (0..m * k).map(|i| (i % 7) as f32 * 0.1).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i % 5) as f32 * 0.1).collect();
        let mut c = vec![0f32; m * n];
        time(&format!("rowmajor {m}x{k}x{n}"), || {
            matmul(
                MatMut::from_row_major_slice_mut(&mut c, m, n),
                Accum::Replace,
                MatRef::from_row_major_slice(&a, m, k),
                MatRef::from_row_major_slice(&b, k, n),
                1.0f32,
                Par::Seq,
            )
        });
        let mut cc = vec![0f32; m * n];
        time(&format!("colmajor {m}x{k}x{n}"), || {
            matmul(
                MatMut::from_column_major_slice_mut(&mut cc, m, n),
                Accum::Replace,
                MatRef::from_column_major_slice(&a, m, k),
                MatRef::from_column_major_slice(&b, k, n),
                1.0f32,
                Par::Seq,
            )
        });
        // matrixmultiply-free naive for comparison of c-major: C^T = B^T A^T
        time(&format!("rowmajor-as-transposed {m}x{k}x{n}"), || {
            matmul(
                MatMut::from_column_major_slice_mut(&mut c, n, m),
                Accum::Replace,
                MatRef::from_column_major_slice(&b, n, k),
                MatRef::from_column_major_slice(&a, k, m),
                1.0f32,
                Par::Seq,
            )
        });
    }
}
