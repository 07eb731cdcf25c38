//! Facts about SIGReg: closed forms, the Gaussian expectation, gradients, parts and flavours.

use burn::tensor::{Device, Tensor, TensorData};
use isorl_geometry::{Flavour, Parts, SigRegConfig, Target};
use rand::rngs::ChaCha12Rng;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

fn device() -> Device {
    Device::flex().autodiff()
}

fn gaussian(rows: usize, cols: usize, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha12Rng::seed_from_u64(seed);
    (0..rows * cols)
        .map(|_| StandardNormal.sample(&mut rng))
        .collect()
}

fn tensor(z: &[f64], rows: usize, cols: usize) -> Tensor<2> {
    let v: Vec<f32> = z.iter().map(|&x| x as f32).collect();
    Tensor::from_data(TensorData::new(v, [rows, cols]), &device())
}

fn scalar(t: Tensor<1>) -> f64 {
    t.into_data().try_to_vec::<f32>().unwrap()[0] as f64
}

#[test]
fn zero_embedding_matches_the_closed_form_for_every_target() {
    for target in Target::ALL {
        let cfg = SigRegConfig {
            target,
            ..Default::default()
        };
        let sig = cfg.build(0).unwrap();
        let expected: f64 = sig
            .target_values()
            .iter()
            .map(|p| (1.0 - p).powi(2))
            .sum::<f64>()
            / 8.0;
        let out = sig.forward(Tensor::zeros([64, 16], &device()), 3);
        assert!((scalar(out.total) - expected).abs() < 1e-6, "{target}");
        assert!(scalar(out.imag).abs() < 1e-12, "{target}");
    }
    // docs/algorithms.md §1.7's sanity value for the Gaussian target.
    let sig = SigRegConfig::default().build(0).unwrap();
    let out = sig.forward(Tensor::zeros([8, 4], &device()), 0);
    assert!((scalar(out.total) - 0.714).abs() < 1e-3);
}

#[test]
fn frequency_grid_is_symmetric_without_zero() {
    let sig = SigRegConfig::default().build(0).unwrap();
    let t = sig.frequencies();
    let expected = [
        -5.0,
        -25.0 / 7.0,
        -15.0 / 7.0,
        -5.0 / 7.0,
        5.0 / 7.0,
        15.0 / 7.0,
        25.0 / 7.0,
        5.0,
    ];
    for (a, b) in t.iter().zip(expected) {
        assert!((a - b).abs() < 1e-12);
    }
}

#[test]
fn gaussian_embeddings_average_0_847_over_b() {
    // E[(c − φ)²] + E[q²] = (1 − φ(t)²)/B for Z ~ N(0, I); averaged on the T = 8 grid ≈ 0.847/B.
    let batch = 128;
    let dim = 32;
    let sig = SigRegConfig::default().build(11).unwrap();
    let seeds = 600;
    let mean: f64 = (0..seeds)
        .map(|seed| {
            let z = gaussian(batch, dim, seed);
            let dirs = sig.directions(dim, seed);
            sig.evaluate_host(&z, batch, &dirs).total
        })
        .sum::<f64>()
        / seeds as f64;
    let expected = 0.847 / batch as f64;
    assert!(
        ((mean - expected) / expected).abs() < 0.03,
        "mean {mean} vs {expected}"
    );
}

#[test]
fn burn_forward_matches_the_host_reference() {
    let (batch, dim) = (48, 20);
    for parts in [Parts::Both, Parts::Real, Parts::Imaginary] {
        for flavour in [Flavour::Paper, Flavour::Lejepa] {
            let cfg = SigRegConfig {
                parts,
                flavour,
                points: if flavour == Flavour::Lejepa { 17 } else { 8 },
                t_max: if flavour == Flavour::Lejepa { 3.0 } else { 5.0 },
                ..Default::default()
            };
            let sig = cfg.build(5).unwrap();
            let z = gaussian(batch, dim, 9)
                .iter()
                .map(|x| 0.7 * x + 0.2)
                .collect::<Vec<_>>();
            let dirs = sig.directions(dim, 4);
            let host = sig.evaluate_host(&z, batch, &dirs);
            let out = sig.forward_with_directions(tensor(&z, batch, dim), &dirs);
            let rel = |a: f64, b: f64| (a - b).abs() / b.abs().max(1e-6);
            assert!(
                rel(scalar(out.total), host.total) < 1e-4,
                "{parts} {flavour}"
            );
            assert!(rel(scalar(out.real), host.real) < 1e-4, "{parts} {flavour}");
            assert!(rel(scalar(out.imag), host.imag) < 1e-3, "{parts} {flavour}");
        }
    }
}

#[test]
fn autodiff_gradient_matches_the_analytic_gradient_and_finite_differences() {
    let (batch, dim) = (32, 12);
    for parts in [Parts::Both, Parts::Real, Parts::Imaginary] {
        let sig = SigRegConfig {
            parts,
            ..Default::default()
        }
        .build(1)
        .unwrap();
        let z: Vec<f64> = gaussian(batch, dim, 2).iter().map(|x| 0.5 * x).collect();
        let dirs = sig.directions(dim, 0);
        let host = sig.evaluate_host(&z, batch, &dirs);

        let zt = tensor(&z, batch, dim).require_grad();
        let out = sig.forward_with_directions(zt.clone(), &dirs);
        let grads = out.total.backward();
        let g: Vec<f32> = zt.grad(&grads).unwrap().into_data().try_to_vec().unwrap();
        let scale = host.grad.iter().map(|x| x.abs()).fold(0.0, f64::max);
        for (a, b) in g.iter().zip(&host.grad) {
            assert!(
                (*a as f64 - b).abs() < 1e-3 * scale,
                "{parts}: autodiff {a} vs analytic {b}"
            );
        }
        // Central finite differences of the f64 reference on a few coordinates.
        for idx in [0, 7, 100, batch * dim - 1] {
            let h = 1e-5;
            let mut zp = z.clone();
            zp[idx] += h;
            let mut zm = z.clone();
            zm[idx] -= h;
            let fd = (sig.evaluate_host(&zp, batch, &dirs).total
                - sig.evaluate_host(&zm, batch, &dirs).total)
                / (2.0 * h);
            assert!(
                (fd - host.grad[idx]).abs() < 1e-6 + 1e-4 * fd.abs(),
                "{parts}: fd {fd} vs analytic {}",
                host.grad[idx]
            );
        }
    }
}

#[test]
fn targets_match_their_closed_forms() {
    for target in Target::ALL {
        assert_eq!(target.characteristic(0.0), 1.0);
        for t in [0.3f64, 1.0, 2.5, -1.7] {
            assert_eq!(target.characteristic(t), target.characteristic(-t));
        }
    }
    let t = 1.3f64;
    assert!((Target::Gaussian.characteristic(t) - (-t * t / 2.0).exp()).abs() < 1e-15);
    assert!((Target::Laplace.characteristic(t) - 1.0 / (1.0 + t * t / 2.0)).abs() < 1e-15);
    let x = 3f64.sqrt() * t;
    assert!((Target::Logistic.characteristic(t) - x / x.sinh()).abs() < 1e-15);
    // Near zero the series branch joins the exact expression smoothly.
    assert!((Target::Logistic.characteristic(1e-4) - 1.0).abs() < 1e-7);
    // Unit variance: φ(t) = 1 − t²/2 + O(t⁴) for every target.
    for target in Target::ALL {
        let t = 1e-3;
        assert!(
            ((1.0 - target.characteristic(t)) / (t * t / 2.0) - 1.0).abs() < 1e-3,
            "{target}"
        );
    }
}

#[test]
fn real_and_imaginary_only_give_the_matching_part_of_the_total() {
    let (batch, dim) = (40, 10);
    let z: Vec<f64> = gaussian(batch, dim, 3).iter().map(|x| x + 0.3).collect();
    let run = |parts| {
        let sig = SigRegConfig {
            parts,
            ..Default::default()
        }
        .build(2)
        .unwrap();
        let out = sig.forward(tensor(&z, batch, dim), 6);
        (scalar(out.total), scalar(out.real), scalar(out.imag))
    };
    let (both, real, imag) = run(Parts::Both);
    assert!((both - (real + imag)).abs() < 1e-6);
    let (r_total, r_real, _) = run(Parts::Real);
    assert!((r_total - real).abs() < 1e-7 && (r_real - real).abs() < 1e-7);
    let (i_total, _, i_imag) = run(Parts::Imaginary);
    assert!((i_total - imag).abs() < 1e-7 && (i_imag - imag).abs() < 1e-7);
    assert!(imag > 0.0 && real > 0.0);
}

#[test]
fn directions_are_unit_fresh_each_step_and_reproducible() {
    let sig = SigRegConfig::default().build(42).unwrap();
    let a = sig.directions(30, 0);
    for k in 0..16 {
        let norm: f64 = (0..30)
            .map(|d| (a[d * 16 + k] as f64).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!((norm - 1.0).abs() < 1e-5);
    }
    assert_eq!(
        a,
        SigRegConfig::default().build(42).unwrap().directions(30, 0)
    );
    assert_ne!(a, sig.directions(30, 1));
    assert_ne!(
        a,
        SigRegConfig::default().build(43).unwrap().directions(30, 0)
    );
}

#[test]
fn lejepa_flavour_follows_the_epps_pulley_weights() {
    let cfg = SigRegConfig {
        flavour: Flavour::Lejepa,
        points: 17,
        t_max: 3.0,
        ..Default::default()
    };
    let sig = cfg.build(0).unwrap();
    assert_eq!(sig.frequencies()[0], 0.0);
    // Z = 0: statistic = B Σ_j w_j (1 − φ_j)², w_j = 2 · trapezoid_j · exp(−t_j²/2).
    let batch = 10;
    let dt = 3.0 / 16.0;
    let expected: f64 = sig
        .frequencies()
        .iter()
        .enumerate()
        .map(|(j, &t)| {
            let trap = if j == 0 || j == 16 { dt / 2.0 } else { dt };
            2.0 * trap * (-t * t / 2.0).exp() * (1.0 - (-t * t / 2.0f64).exp()).powi(2)
        })
        .sum::<f64>()
        * batch as f64;
    let out = sig.forward(Tensor::zeros([batch, 5], &device()), 0);
    assert!((scalar(out.total) - expected).abs() < 1e-5 * expected);
    let even = SigRegConfig {
        flavour: Flavour::Lejepa,
        points: 8,
        ..Default::default()
    };
    let err = even.build(0).unwrap_err().to_string();
    assert!(err.contains("odd number of points"), "{err}");
}

#[test]
fn bad_hyper_parameters_are_refused_by_name() {
    let bad = [
        SigRegConfig {
            slices: 0,
            ..Default::default()
        },
        SigRegConfig {
            points: 1,
            ..Default::default()
        },
        SigRegConfig {
            t_max: -1.0,
            ..Default::default()
        },
    ];
    let names = ["slices", "points", "t_max"];
    for (cfg, name) in bad.iter().zip(names) {
        assert!(cfg.build(0).unwrap_err().to_string().contains(name));
    }
    assert!("cauchy"
        .parse::<Target>()
        .unwrap_err()
        .contains("gaussian, laplace, logistic"));
}

#[test]
fn the_fast_f32_evaluation_matches_the_f64_reference() {
    // (batch, dim, slices, points, flavour): folded even and odd grids (t = 0 in the middle),
    // the unfolded lejepa grid, slice counts below, at and above one 16-lane register, and
    // batches that end mid-way through a 32-row f32 block.
    let cases = [
        (64, 24, 12, 8, Flavour::Paper),
        (61, 24, 16, 8, Flavour::Paper),
        (70, 40, 20, 7, Flavour::Paper),
        (33, 16, 5, 2, Flavour::Paper),
        (64, 24, 12, 17, Flavour::Lejepa),
        (37, 16, 5, 9, Flavour::Lejepa),
    ];
    for (batch, dim, slices, points, flavour) in cases {
        for parts in [Parts::Both, Parts::Real, Parts::Imaginary] {
            let cfg = SigRegConfig {
                slices,
                points,
                flavour,
                parts,
                ..Default::default()
            };
            let sig = cfg.build(5).unwrap();
            // Anisotropic, shifted embeddings: far from the target, so every term matters.
            let z: Vec<f64> = gaussian(batch, dim, 2)
                .iter()
                .enumerate()
                .map(|(i, x)| x * (1.0 + (i % dim) as f64 * 0.2) + 0.3)
                .collect();
            let z32: Vec<f32> = z.iter().map(|&x| x as f32).collect();
            let dirs = sig.directions(dim, 9);
            let host = sig.evaluate_host(&z, batch, &dirs);
            let fast = sig.evaluate_fast(&z32, batch, &dirs);
            for (a, b) in [
                (fast.total, host.total),
                (fast.real, host.real),
                (fast.imag, host.imag),
            ] {
                assert!(
                    (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
                    "{flavour:?} {parts:?} B{batch} D{dim} K{slices} T{points}: {a} vs {b}"
                );
            }
            let gmax = host.grad.iter().fold(0.0f64, |m, g| m.max(g.abs()));
            for (a, b) in fast.grad.iter().zip(&host.grad) {
                assert!(
                    (*a as f64 - b).abs() <= 1e-4 * gmax,
                    "{flavour:?} {parts:?} B{batch} D{dim} K{slices} T{points}: {a} vs {b}"
                );
            }
        }
    }
}

#[test]
fn the_f32_lane_sin_cos_matches_libm() {
    let x: Vec<f32> = (-100_000..=100_000).map(|i| i as f32 * 0.003_7).collect();
    let (mut s, mut c) = (vec![0f32; x.len()], vec![0f32; x.len()]);
    isorl_geometry::sigreg::sin_cos_lanes(&x, &mut s, &mut c);
    let mut worst: f64 = 0.0;
    for i in 0..x.len() {
        let v = x[i] as f64;
        worst = worst
            .max((s[i] as f64 - v.sin()).abs())
            .max((c[i] as f64 - v.cos()).abs());
    }
    // |x| reaches 370: the f32 argument reduction costs a few ulps of the argument.
    assert!(worst < 5e-5, "worst error {worst:e}");
}

/// The Box–Muller normals behind the directions: scaled by √D, the coordinates of a
/// uniform unit direction in D = 1024 dimensions are close to N(0, 1); distinct directions
/// are nearly orthogonal.
#[test]
fn direction_coordinates_are_gaussian_and_directions_independent() {
    let sig = SigRegConfig::default().build(7).unwrap();
    let (dim, k) = (1024usize, 16usize);
    let mut coords = Vec::new();
    let mut max_cos = 0.0f64;
    for step in 0..4 {
        let a = sig.directions(dim, step);
        coords.extend(a.iter().map(|&v| v as f64 * (dim as f64).sqrt()));
        for i in 0..k {
            for j in 0..i {
                let c: f64 = (0..dim)
                    .map(|d| a[d * k + i] as f64 * a[d * k + j] as f64)
                    .sum();
                max_cos = max_cos.max(c.abs());
            }
        }
    }
    let n = coords.len() as f64;
    let mean = coords.iter().sum::<f64>() / n;
    let var = coords.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    let kurt = coords.iter().map(|x| (x - mean).powi(4)).sum::<f64>() / n / (var * var);
    let within_1 = coords.iter().filter(|x| x.abs() < 1.0).count() as f64 / n;
    let within_2 = coords.iter().filter(|x| x.abs() < 2.0).count() as f64 / n;
    assert!(mean.abs() < 0.02, "mean {mean}");
    assert!((var - 1.0).abs() < 0.03, "variance {var}");
    assert!((kurt - 3.0).abs() < 0.15, "kurtosis {kurt}");
    assert!((within_1 - 0.6827).abs() < 0.01, "P(|x| < 1) = {within_1}");
    assert!((within_2 - 0.9545).abs() < 0.006, "P(|x| < 2) = {within_2}");
    // |cos| of two independent directions is ≈ N(0, 1/D): 4.5 σ over 480 pairs.
    assert!(max_cos < 4.5 / (dim as f64).sqrt(), "max |cos| {max_cos}");
}

#[test]
fn ln_lanes_matches_the_natural_logarithm() {
    let mut x: Vec<f32> = (1..=4000)
        .map(|i| (i as f32 / 4000.0).powi(3))
        .chain([1.0, 0.5, 2.0, 1e-7, 5.96e-8, 3.0e5])
        .collect();
    let want: Vec<f64> = x.iter().map(|&v| (v as f64).ln()).collect();
    isorl_geometry::sigreg::ln_lanes(&mut x);
    for (got, want) in x.iter().zip(&want) {
        assert!(
            (*got as f64 - want).abs() <= 2e-6 * want.abs().max(1.0),
            "ln: {got} vs {want}"
        );
    }
}

#[test]
fn prefetched_directions_equal_the_directions_of_each_step_across_jumps() {
    use isorl_geometry::DirectionPrefetch;
    let sig = SigRegConfig::default().build(3).unwrap();
    let dim = 24;
    let mut prefetch = DirectionPrefetch::new(&sig, dim);
    let mut out = Vec::new();
    // A run from 0, a jump back (a resume from an earlier checkpoint), then a jump ahead;
    // long enough stretches to use several of the worker's 8-step jobs.
    let steps: Vec<u64> = (0..20).chain(5..30).chain(100..103).collect();
    for step in steps {
        prefetch.take(step, &mut out);
        assert_eq!(out, sig.directions(dim, step), "step {step}");
    }
}
