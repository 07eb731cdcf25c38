use isorl_geometry::SigRegConfig;
use std::time::Instant;
fn main() {
    let sig = SigRegConfig::default().build(1).unwrap();
    let n = 20000;
    let mut a = Vec::new();
    let t = Instant::now();
    let mut acc = 0.0;
    for s in 0..n {
        sig.directions_into(256, s, &mut a);
        acc += a[0];
    }
    println!(
        "directions {:.1} us {acc}",
        t.elapsed().as_secs_f64() * 1e6 / n as f64
    );
}
