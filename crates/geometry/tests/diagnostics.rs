//! Facts about the diagnostics: known answers on matrices with chosen singular values,
//! invariance under orthogonal rotation of the columns, dormancy on hand-built layers.

use faer::Mat;
use isorl_geometry::diagnostics::{self, condition_number, dormancy, top_pc_fractions};
use isorl_geometry::{Diagnostics, Embeddings, SigRegConfig};
use rand::rngs::ChaCha12Rng;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

/// A random matrix with orthonormal columns, `rows × cols` (rows ≥ cols).
fn orthonormal(rows: usize, cols: usize, seed: u64) -> Mat<f64> {
    let mut rng = ChaCha12Rng::seed_from_u64(seed);
    let g = Mat::from_fn(rows, cols, |_, _| -> f64 {
        StandardNormal.sample(&mut rng)
    });
    g.qr().compute_thin_Q()
}

/// Φ = U diag(σ) Vᵀ, N × D, with the given singular values.
fn with_singular_values(n: usize, d: usize, sigma: &[f64], seed: u64) -> Embeddings {
    let r = sigma.len();
    let u = orthonormal(n, r, seed);
    let v = orthonormal(d, r, seed + 1);
    let s = Mat::from_fn(r, r, |i, j| if i == j { sigma[i] } else { 0.0 });
    let phi = &u * &s * v.transpose();
    Embeddings::new(n, d, (0..n * d).map(|k| phi[(k / d, k % d)]).collect()).unwrap()
}

fn rotate(e: &Embeddings, seed: u64) -> Embeddings {
    let (n, d) = (e.rows(), e.cols());
    let q = orthonormal(d, d, seed);
    let m = Mat::from_fn(n, d, |i, j| e.data()[i * d + j]);
    let r = &m * &q;
    Embeddings::new(n, d, (0..n * d).map(|k| r[(k / d, k % d)]).collect()).unwrap()
}

#[test]
fn ranks_match_chosen_singular_values() {
    let sigma = [60.0, 30.0, 9.5, 0.5];
    let e = with_singular_values(40, 12, &sigma, 1);
    let sv = e.singular_values().unwrap();
    for (a, b) in sv.iter().zip(sigma) {
        assert!((a - b).abs() < 1e-9);
    }
    assert!(sv[4..].iter().all(|&s| s < 1e-9));
    // Σσ = 100: the first three hold 99.5 ≥ 99.
    assert_eq!(diagnostics::srank(&sv), 3);
    // σ² = 3600, 900, 90.25, 0.25: the first three hold 4590.25 ≥ 0.99 · 4590.5.
    assert_eq!(diagnostics::pca_rank(&sv), 3);
    let p: Vec<f64> = sigma.iter().map(|s| s / 100.0).collect();
    let h: f64 = -p.iter().map(|p| p * p.ln()).sum::<f64>();
    assert!((diagnostics::effective_rank(&sv) - h.exp()).abs() < 1e-6);

    // Exact zeros add no entropy (0 · log 0 = 0), they do not poison the sum.
    assert_eq!(diagnostics::effective_rank(&[1.0, 1.0, 0.0, 0.0]), 2.0);
    assert!((diagnostics::feature_rank(&[3.0, 0.0]) - 1.0).abs() < 1e-5);

    let flat = with_singular_values(30, 8, &[2.0; 5], 3);
    let sv = flat.singular_values().unwrap();
    assert_eq!(diagnostics::srank(&sv), 5);
    assert_eq!(diagnostics::pca_rank(&sv), 5);
    assert!((diagnostics::effective_rank(&sv) - 5.0).abs() < 1e-6);
    let d = Diagnostics::compute(&flat, &SigRegConfig::default().build(0).unwrap(), 0).unwrap();
    // p = 1/5 each: H = ln 5 − 5 · (1/5) · ln(1 + 5e-6) ≈ ln 5 − 5e-6.
    assert!((d.eigenvalue_entropy - 5f64.ln()).abs() < 1e-5);
    assert!((d.feature_rank - 5.0).abs() < 1e-4);
}

#[test]
fn second_moment_eigenvalues_are_squared_singular_values_over_n() {
    let e = with_singular_values(25, 10, &[5.0, 4.0, 1.0, 0.1], 7);
    let ev = e.second_moment_eigenvalues().unwrap();
    let sv = e.singular_values().unwrap();
    for (l, s) in ev.iter().zip(&sv) {
        assert!((l - s * s / 25.0).abs() < 1e-9);
    }
}

#[test]
fn metrics_do_not_change_under_an_orthogonal_rotation_of_the_columns() {
    let e = with_singular_values(64, 16, &[9.0, 7.0, 4.0, 3.0, 1.0, 0.5, 0.2], 11);
    // Shift so that centring matters for the covariance metrics.
    let shifted = Embeddings::new(
        64,
        16,
        e.data()
            .iter()
            .enumerate()
            .map(|(i, x)| x + (i % 16) as f64 * 0.1)
            .collect(),
    )
    .unwrap();
    let sig = SigRegConfig::default().build(0).unwrap();
    let a = Diagnostics::compute(&shifted, &sig, 0).unwrap();
    let b = Diagnostics::compute(&rotate(&shifted, 99), &sig, 0).unwrap();
    assert_eq!(a.srank, b.srank);
    assert_eq!(a.pca_rank, b.pca_rank);
    let close = |x: f64, y: f64| (x - y).abs() <= 1e-6 * x.abs().max(1.0);
    assert!(close(a.effective_rank, b.effective_rank));
    assert!(close(a.feature_rank, b.feature_rank));
    assert!(close(a.eigenvalue_entropy, b.eigenvalue_entropy));
    assert!(close(a.pc1_variance, b.pc1_variance));
    assert!(close(a.pc2_variance, b.pc2_variance));
    assert!((a.condition_number - b.condition_number).abs() <= 1e-5 * a.condition_number);
}

#[test]
fn condition_number_and_principal_fractions_of_a_known_covariance() {
    // Rows ±3 e1, ±1 e2: mean 0, covariance diag(4.5, 0.5).
    let e = Embeddings::new(4, 2, vec![3.0, 0.0, -3.0, 0.0, 0.0, 1.0, 0.0, -1.0]).unwrap();
    let cov = e.covariance_eigenvalues().unwrap();
    assert!((cov[0] - 4.5).abs() < 1e-12 && (cov[1] - 0.5).abs() < 1e-12);
    assert!((condition_number(&cov, 4) - 9.0).abs() < 1e-9);
    let (p1, p2) = top_pc_fractions(&cov);
    assert!((p1 - 0.9).abs() < 1e-12 && (p2 - 0.1).abs() < 1e-12);
    // Fewer samples than dimensions: λ_min is the last of the N − 1 possible eigenvalues.
    assert!((condition_number(&[8.0, 2.0, 0.0, 0.0], 3) - 4.0).abs() < 1e-12);
    assert!(condition_number(&[0.0, 0.0], 5).is_nan());
}

#[test]
fn dormancy_counts_dead_and_tau_dormant_units() {
    // Four units over two samples (after clipping): means 0, 0.01, 1, 2.99 → layer mean 1.
    let e = Embeddings::new(2, 4, vec![-1.0, 0.02, 1.0, 2.98, 0.0, 0.0, 1.0, 3.0]).unwrap();
    let r = dormancy(&e);
    assert_eq!(r.dormant_fraction, 0.25);
    assert_eq!(r.dormant_fraction_tau_0_025, 0.5);
    assert_eq!(r.dormant_fraction_tau_0_1, 0.5);
    let dead = Embeddings::new(2, 3, vec![-1.0; 6]).unwrap();
    let r = dormancy(&dead);
    assert_eq!((r.dormant_fraction, r.dormant_fraction_tau_0_1), (1.0, 1.0));
}

#[test]
fn embeddings_refuse_non_finite_values_and_bad_shapes() {
    let err = Embeddings::new(2, 2, vec![1.0, 2.0, f64::NAN, 0.0]).unwrap_err();
    assert_eq!(err.to_string(), "non-finite value NaN at row 1, column 0");
    assert!(Embeddings::new(2, 2, vec![1.0]).is_err());
}
