use faer::linalg::matmul::matmul;
use faer::Accum;
use faer::{Mat, Par};
use std::time::Instant;
fn time<F: FnMut()>(name: &str, mut f: F) {
    for _ in 0..5 {
        f();
    }
    let t = Instant::now();
    for _ in 0..100 {
        f();
    }
    println!("{name}: {:.1} µs", t.elapsed().as_secs_f64() * 1e6 / 100.0);
}
fn main() {
    for &(m, k, n) in &[
        (128usize, 1600usize, 128usize),
        (12800, 36, 16),
        (128, 256, 256),
        (1600, 128, 128),
        (36, 12800, 16),
    ] {
        let a = Mat::<f32>::from_fn(m, k, |i, j| ((i * 7 + j * 3) % 11) as f32 * 0.1);
        let b = Mat::<f32>::from_fn(k, n, |i, j| ((i * 5 + j) % 7) as f32 * 0.1);
        let mut c = Mat::<f32>::zeros(m, n);
        for (pn, par) in [("seq", Par::Seq), ("rayon2", Par::rayon(2))] {
            time(&format!("faer {m}x{k}x{n} {pn}"), || {
                matmul(
                    c.as_mut(),
                    Accum::Replace,
                    a.as_ref(),
                    b.as_ref(),
                    1.0f32,
                    par,
                )
            });
        }
        let at = a.transpose().to_owned();
        time(&format!("faer {m}x{k}x{n} A^T-stored seq"), || {
            matmul(
                c.as_mut(),
                Accum::Replace,
                at.as_ref().transpose(),
                b.as_ref(),
                1.0f32,
                Par::Seq,
            )
        });
    }
}
