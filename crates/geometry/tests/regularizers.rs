//! Facts about the comparison regularizers and the `Regularizer` config type.

use burn::tensor::{Device, Tensor, TensorData};
use isorl_geometry::regularizers::{
    CovarianceWhitening, EmbeddingNorm, Parseval, SimplicialEmbedding,
};
use isorl_geometry::Regularizer;

fn device() -> Device {
    Device::flex().autodiff()
}

fn t2(v: Vec<f32>, rows: usize, cols: usize) -> Tensor<2> {
    Tensor::from_data(TensorData::new(v, [rows, cols]), &device())
}

fn scalar(t: Tensor<1>) -> f64 {
    t.into_data().try_to_vec::<f32>().unwrap()[0] as f64
}

#[test]
fn whitening_is_zero_for_white_data_and_counts_correlation() {
    // Columns ±2 in a balanced, uncorrelated pattern: std > 1, zero covariance.
    let z = t2(vec![2.0, 2.0, 2.0, -2.0, -2.0, 2.0, -2.0, -2.0], 4, 2);
    let (v, c) = CovarianceWhitening::default().terms(z);
    assert!(scalar(v).abs() < 1e-7 && scalar(c).abs() < 1e-7);
    // Identical columns x: var = 4/3 (unbiased, x = ±1 ×2), cov_12 = 4/3 → off-diagonal Σ = 2 (4/3)², / D = 2.
    let z = t2(vec![1.0, 1.0, -1.0, -1.0, 1.0, 1.0, -1.0, -1.0], 4, 2);
    let (v, c) = CovarianceWhitening::default().terms(z);
    assert!(scalar(v).abs() < 1e-7);
    assert!((scalar(c) - 16.0 / 9.0).abs() < 1e-5);
    // A constant column has std sqrt(eps): hinge 1 − 0.01, averaged over 2 dims.
    let z = t2(vec![5.0, 2.0, 5.0, -2.0, 5.0, 2.0, 5.0, -2.0], 4, 2);
    let (v, _) = CovarianceWhitening::default().terms(z);
    assert!((scalar(v) - 0.99 / 2.0).abs() < 1e-5);
}

#[test]
fn embedding_norm_is_the_mean_squared_norm_or_its_deviation() {
    let z = t2(vec![3.0, 4.0, 0.0, 1.0], 2, 2);
    assert!((scalar(EmbeddingNorm { target: None }.loss(z.clone())) - 13.0).abs() < 1e-5);
    // Norms 5 and 1, target 2: (9 + 1) / 2.
    assert!((scalar(EmbeddingNorm { target: Some(2.0) }.loss(z)) - 5.0).abs() < 1e-4);
}

#[test]
fn parseval_is_zero_on_orthonormal_units_and_sums_over_layers() {
    let s = std::f32::consts::FRAC_1_SQRT_2;
    let rotation = t2(vec![s, -s, s, s], 2, 2);
    let p = Parseval::default();
    assert!(scalar(p.loss(std::slice::from_ref(&rotation), &device())).abs() < 1e-6);
    // 2 I: WᵀW − I = 3 I → ‖·‖² = 18; two layers add.
    let doubled = t2(vec![2.0, 0.0, 0.0, 2.0], 2, 2);
    assert!((scalar(p.loss(&[doubled.clone(), rotation], &device())) - 18.0).abs() < 1e-4);
    // [d_in = 3, d_out = 2] with orthonormal columns scaled to s = 4: zero at scale 4.
    let tall = t2(vec![2.0, 0.0, 0.0, 2.0, 0.0, 0.0], 3, 2);
    assert!(scalar(Parseval { scale: 4.0 }.loss(&[tall], &device())).abs() < 1e-6);
}

#[test]
fn simplicial_groups_are_distributions_with_temperature() {
    let z = t2(vec![0.0, 0.0, 1.0, 3.0, 0.0, 2.0, 5.0, 5.0], 2, 4);
    let layer = SimplicialEmbedding {
        group_size: 2,
        temperature: 1.0,
    };
    let out: Vec<f32> = layer.forward(z.clone()).into_data().try_to_vec().unwrap();
    assert!((out[0] - 0.5).abs() < 1e-6);
    for g in out.chunks(2) {
        assert!((g[0] + g[1] - 1.0).abs() < 1e-6);
    }
    let cold: Vec<f32> = SimplicialEmbedding {
        group_size: 2,
        temperature: 0.01,
    }
    .forward(z)
    .into_data()
    .try_to_vec()
    .unwrap();
    assert!(cold[3] > 0.999);
    assert!(layer
        .check(5)
        .unwrap_err()
        .to_string()
        .contains("does not divide"));
}

#[test]
fn regularizer_configs_parse_by_kind_and_refuse_unknown_keys() {
    let r: Regularizer =
        serde_json::from_str(r#"{"kind": "sigreg", "slices": 32, "target": "laplace"}"#).unwrap();
    match &r {
        Regularizer::SigReg(c) => assert_eq!((c.slices, c.points), (32, 8)),
        other => panic!("{other:?}"),
    }
    let r: Regularizer = serde_json::from_str(r#"{"kind": "parseval", "scale": 2.0}"#).unwrap();
    assert_eq!(r.name(), "parseval");
    let err = serde_json::from_str::<Regularizer>(r#"{"kind": "sigreg", "slice": 32}"#)
        .unwrap_err()
        .to_string();
    assert!(err.contains("unknown field `slice`"), "{err}");
    let err = serde_json::from_str::<Regularizer>(r#"{"kind": "dropout"}"#)
        .unwrap_err()
        .to_string();
    assert!(err.contains("unknown variant `dropout`"), "{err}");
}

#[test]
fn built_regularizers_give_a_loss_and_logged_terms() {
    let z = t2((0..24).map(|i| (i as f32 * 0.37).sin()).collect(), 6, 4);
    let sig = Regularizer::default().build(4, 0).unwrap();
    let out = sig.loss(z.clone(), &[], 0);
    let names: Vec<&str> = out.terms.iter().map(|(n, _)| *n).collect();
    assert_eq!(names, ["sigreg_real", "sigreg_imag"]);
    let parts: f64 = out.terms.into_iter().map(|(_, t)| scalar(t)).sum();
    assert!((scalar(out.total) - parts).abs() < 1e-6);
    let none = Regularizer::None.build(4, 0).unwrap();
    assert_eq!(scalar(none.loss(z.clone(), &[], 0).total), 0.0);
    let simplex = Regularizer::SimplicialEmbedding(SimplicialEmbedding {
        group_size: 2,
        temperature: 1.0,
    })
    .build(4, 0)
    .unwrap();
    let y: Vec<f32> = simplex.transform(z).into_data().try_to_vec().unwrap();
    assert!((y[0] + y[1] - 1.0).abs() < 1e-6);
}

/// A deterministic, non-degenerate `[rows, cols]` matrix.
fn wavy(rows: usize, cols: usize, phase: f32) -> Vec<f32> {
    (0..rows * cols)
        .map(|i| (i as f32 * 0.71 + phase).sin() * (1.0 + 0.3 * (i % 5) as f32))
        .collect()
}

/// Autodiff gradient of `loss(z)` at `z` (`[rows, cols]`), with the loss value.
fn autodiff(
    z: &[f32],
    rows: usize,
    cols: usize,
    loss: impl Fn(Tensor<2>) -> Tensor<1>,
) -> (f64, Vec<f32>) {
    let zt = t2(z.to_vec(), rows, cols).require_grad();
    let l = loss(zt.clone());
    let value = scalar(l.clone());
    let grads = l.backward();
    (
        value,
        zt.grad(&grads).unwrap().into_data().try_to_vec().unwrap(),
    )
}

fn assert_close(what: &str, host: &[f32], burn: &[f32], rel: f32) {
    let scale = burn.iter().fold(0f32, |m, g| m.max(g.abs()));
    assert!(scale > 0.0, "{what}: a zero gradient tests nothing");
    for (i, (a, b)) in host.iter().zip(burn).enumerate() {
        assert!(
            (a - b).abs() <= rel * scale,
            "{what}[{i}]: host {a} vs autodiff {b}"
        );
    }
}

/// Central finite difference of `f` at `z[idx]`, in f32 with a step that suits it.
fn finite_difference(z: &[f32], idx: usize, f: impl Fn(&[f32]) -> f64) -> f64 {
    let h = 1e-2f32;
    let (mut zp, mut zm) = (z.to_vec(), z.to_vec());
    zp[idx] += h;
    zm[idx] -= h;
    (f(&zp) - f(&zm)) / (2.0 * h as f64)
}

#[test]
fn host_whitening_equals_autodiff_and_finite_differences() {
    use isorl_geometry::regularizers::HostScratch;
    let (batch, dim) = (12, 6);
    // Some dimensions above std 1 (hinge off), some below (hinge on).
    let mut z = wavy(batch, dim, 0.3);
    for row in z.chunks_exact_mut(dim) {
        row[1] *= 0.2;
        row[4] *= 0.1;
    }
    let cw = CovarianceWhitening {
        variance_weight: 1.5,
        covariance_weight: 0.7,
        eps: 1e-4,
    };
    let mut grad = vec![f32::NAN; batch * dim];
    let mut scratch = HostScratch::default();
    let (v, c) = cw.host_loss_grad(&z, batch, dim, 2.0, &mut grad, &mut scratch);
    let (value, burn) = autodiff(&z, batch, dim, |t| cw.loss(t).mul_scalar(2.0));
    assert!(v > 0.0 && c > 0.0, "both terms act: {v} {c}");
    assert!((2.0 * (1.5 * v + 0.7 * c) - value).abs() < 1e-4 * value.abs());
    assert_close("whitening", &grad, &burn, 1e-4);
    let loss = |z: &[f32]| {
        let mut g = vec![0.0; z.len()];
        let (v, c) = cw.host_loss_grad(z, batch, dim, 1.0, &mut g, &mut HostScratch::default());
        2.0 * (1.5 * v + 0.7 * c)
    };
    for idx in [0, 7, 25, batch * dim - 1] {
        let fd = finite_difference(&z, idx, loss);
        assert!(
            (fd - grad[idx] as f64).abs() < 2e-2 * (1.0 + fd.abs()),
            "{idx}: fd {fd} vs {}",
            grad[idx]
        );
    }
}

#[test]
fn host_embedding_norm_equals_autodiff_with_and_without_target() {
    let (batch, dim) = (5, 7);
    let z = wavy(batch, dim, 1.1);
    for target in [None, Some(1.5)] {
        let en = EmbeddingNorm { target };
        let mut grad = vec![f32::NAN; batch * dim];
        let value = en.host_loss_grad(&z, batch, dim, 0.5, &mut grad);
        let (burn_value, burn) = autodiff(&z, batch, dim, |t| en.loss(t).mul_scalar(0.5));
        assert!(
            (0.5 * value - burn_value).abs() < 1e-5 * burn_value.abs(),
            "{target:?}"
        );
        assert_close("embedding norm", &grad, &burn, 1e-5);
    }
}

#[test]
fn host_parseval_equals_autodiff_and_accumulates() {
    use isorl_geometry::regularizers::HostScratch;
    let (d_in, d_out) = (9, 4);
    let w = wavy(d_in, d_out, 0.2);
    let p = Parseval { scale: 1.3 };
    let mut grad = vec![1.0f32; d_in * d_out];
    let value = p.host_loss_grad(&w, d_in, d_out, 3.0, &mut grad, &mut HostScratch::default());
    let (burn_value, burn) = autodiff(&w, d_in, d_out, |t| {
        let device = t.device();
        p.loss(&[t], &device).mul_scalar(3.0)
    });
    assert!((3.0 * value - burn_value).abs() < 1e-4 * burn_value.abs());
    let added: Vec<f32> = grad.iter().map(|g| g - 1.0).collect();
    assert_close("parseval", &added, &burn, 1e-4);
}

#[test]
fn host_simplicial_equals_autodiff() {
    let (batch, dim) = (3, 8);
    let z = wavy(batch, dim, 0.9);
    let layer = SimplicialEmbedding {
        group_size: 4,
        temperature: 0.7,
    };
    let mut out = Vec::new();
    layer.host_forward(&z, &mut out);
    let burn_out: Vec<f32> = layer
        .forward(t2(z.clone(), batch, dim))
        .into_data()
        .try_to_vec()
        .unwrap();
    assert_close("simplicial forward", &out, &burn_out, 1e-6);
    // Loss Σ c ⊙ softmax(z) with fixed, uneven coefficients.
    let coef = wavy(batch, dim, 2.0);
    let ct = t2(coef.clone(), batch, dim);
    let (_, burn) = autodiff(&z, batch, dim, |t| (layer.forward(t) * ct.clone()).sum());
    let mut d = coef.clone();
    layer.host_backward(&out, &mut d);
    assert_close("simplicial backward", &d, &burn, 1e-5);
}
