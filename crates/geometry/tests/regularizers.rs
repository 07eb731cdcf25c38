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
