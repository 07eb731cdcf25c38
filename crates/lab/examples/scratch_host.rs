use std::time::Instant;
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;
use burn::tensor::Device;
use isorl_agents::encoders::InputLayout;
use isorl_agents::host_net::HostQNet;
use isorl_agents::{params, NetworkConfig, QNetwork};
fn main() {
    let dev = Device::flex().autodiff();
    let cfg = NetworkConfig {
        encoder: isorl_agents::encoders::EncoderKind::Minatar,
        conv_channels: 16,
        layers: 1,
        width: 128,
        layer_norm: true,
        input_scale: 1.0,
    };
    let layout = InputLayout::Grid {
        height: 10,
        width: 10,
        channels: 4,
    };
    let t = Instant::now();
    let net = QNetwork::new(&cfg, layout, 3, &dev);
    println!("init {:?}", t.elapsed());
    let (flat, pl) = params::flatten(&net);
    let host = HostQNet::new(&cfg, layout, 3, &pl).unwrap();
    let obs: Vec<f32> = (0..128 * 400)
        .map(|i| ((i * 7) % 5 == 0) as u8 as f32)
        .collect();
    let mut g = vec![0.0; flat.len()];
    let dq = vec![0.01f32; 128 * 3];
    for _ in 0..10 {
        let f = host.forward(&flat, &obs, 128);
        host.backward(&flat, &f, &dq, None, &mut g);
    }
    let n = 50;
    let t = Instant::now();
    for _ in 0..n {
        let _ = host.forward(&flat, &obs, 128);
    }
    println!(
        "forward b128 {:.0} µs",
        t.elapsed().as_secs_f64() * 1e6 / n as f64
    );
    let f = host.forward(&flat, &obs, 128);
    let t = Instant::now();
    for _ in 0..n {
        host.backward(&flat, &f, &dq, None, &mut g);
    }
    println!(
        "backward b128 {:.0} µs",
        t.elapsed().as_secs_f64() * 1e6 / n as f64
    );
    let t = Instant::now();
    for _ in 0..n {
        let _ = isorl_agents::encoders::unfold_3x3(&obs, 128, 10, 10, 4);
    }
    println!(
        "unfold b128 {:.0} µs",
        t.elapsed().as_secs_f64() * 1e6 / n as f64
    );
}
