use burn::tensor::{Device, Distribution, Tensor};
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
    let dev = Device::flex();
    let x = Tensor::<2>::random([12800, 16], Distribution::Default, &dev);
    let y = Tensor::<2>::random([12800, 16], Distribution::Default, &dev);
    let m = Tensor::<2>::random([12800, 1], Distribution::Default, &dev);
    let g = Tensor::<1>::random([16], Distribution::Default, &dev);
    time("same-shape sub", || {
        let _ = (x.clone() - y.clone()).into_data();
    });
    time("row-broadcast sub [N,1]", || {
        let _ = (x.clone() - m.clone()).into_data();
    });
    time("col-broadcast mul [d]", || {
        let _ = (x.clone() * g.clone().unsqueeze::<2>()).into_data();
    });
    time("mean_dim(1)", || {
        let _ = x.clone().mean_dim(1).into_data();
    });
    let ln = burn::nn::LayerNormConfig::new(16).init(&dev);
    time("layernorm fwd", || {
        let _ = ln.forward(x.clone()).into_data();
    });
    let ad = dev.clone().autodiff();
    let lna = burn::nn::LayerNormConfig::new(16).init(&ad);
    let xa = Tensor::<2>::random([12800, 16], Distribution::Default, &ad).require_grad();
    time("layernorm fwd+bwd autodiff", || {
        let g = lna.forward(xa.clone()).sum().backward();
        let _ = xa.grad(&g).unwrap().into_data();
    });
    let a = Tensor::<2>::random([128, 1600], Distribution::Default, &dev);
    let w = Tensor::<2>::random([1600, 128], Distribution::Default, &dev);
    time("matmul 128x1600x128", || {
        let _ = a.clone().matmul(w.clone()).into_data();
    });
    let p = Tensor::<2>::random([12800, 36], Distribution::Default, &dev);
    let wc = Tensor::<2>::random([36, 16], Distribution::Default, &dev);
    time("matmul 12800x36x16", || {
        let _ = p.clone().matmul(wc.clone()).into_data();
    });
}
