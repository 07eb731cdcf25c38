//! The paper's qualitative findings in the toy study, on the default settings and seeds.

use isorl_lab::toy::{self, CaseSummary, DivergenceConfig, FeatureDistribution, TrackingConfig};

fn summaries() -> (TrackingConfig, Vec<CaseSummary>) {
    let cfg = TrackingConfig::default();
    let s = toy::tracking(&cfg)
        .unwrap()
        .iter()
        .map(|c| c.summary(&cfg))
        .collect();
    (cfg, s)
}

fn group(s: &[CaseSummary], dist: FeatureDistribution, kappa: f64) -> Vec<&CaseSummary> {
    s.iter()
        .filter(|c| c.distribution == dist && c.kappa == kappa)
        .collect()
}

/// The cases of one dimension.
fn at_dim(s: &[CaseSummary], dim: usize) -> Vec<CaseSummary> {
    s.iter().filter(|c| c.dim == dim).cloned().collect()
}

fn increases(g: &[&CaseSummary]) -> usize {
    g.iter().map(|c| c.increase_steps).sum()
}

/// Mean steps to re-converge over every phase of the group; a phase that never got back
/// counts as its full length (500 steps).
fn reconvergence(g: &[&CaseSummary]) -> f64 {
    let all: Vec<f64> = g
        .iter()
        .flat_map(|c| {
            c.reconverge_steps
                .iter()
                .map(|r| r.map_or(500.0, |x| x as f64))
        })
        .collect();
    all.iter().sum::<f64>() / all.len() as f64
}

/// At every d of the default study (the paper: the trends persist in higher dimensions).
#[test]
fn isotropic_gaussian_has_the_fewest_increase_steps_and_reconverges_fastest_at_every_d() {
    let (cfg, all) = summaries();
    for &dim in &cfg.dims {
        let s = at_dim(&all, dim);
        let iso = group(&s, FeatureDistribution::Gaussian, 1.0);
        for dist in FeatureDistribution::ALL {
            for &kappa in &cfg.kappas {
                if dist == FeatureDistribution::Gaussian && kappa == 1.0 {
                    continue;
                }
                let other = group(&s, dist, kappa);
                assert!(
                    increases(&iso) < increases(&other),
                    "d={dim} {dist} κ={kappa}: {} vs {}",
                    increases(&iso),
                    increases(&other)
                );
                assert!(
                    reconvergence(&iso) < reconvergence(&other),
                    "d={dim} {dist} κ={kappa}"
                );
            }
        }
        // And it always gets back within tolerance, in every phase of every seed.
        assert!(
            iso.iter()
                .all(|c| c.reconverge_steps.iter().all(|r| r.is_some())),
            "d={dim}"
        );
    }
}

#[test]
fn isotropic_laplace_has_more_increase_steps_than_isotropic_gaussian_at_every_d() {
    let (cfg, all) = summaries();
    for &dim in &cfg.dims {
        let s = at_dim(&all, dim);
        let g = increases(&group(&s, FeatureDistribution::Gaussian, 1.0));
        let l = increases(&group(&s, FeatureDistribution::Laplace, 1.0));
        assert!(l > 2 * g, "d={dim}: laplace {l} vs gaussian {g}");
    }
}

#[test]
fn reconvergence_slows_as_kappa_grows() {
    let (cfg, s) = summaries();
    for dist in FeatureDistribution::ALL {
        let times: Vec<f64> = cfg
            .kappas
            .iter()
            .map(|&k| reconvergence(&group(&s, dist, k)))
            .collect();
        assert!(times.windows(2).all(|w| w[0] < w[1]), "{dist}: {times:?}");
    }
}

#[test]
fn divergence_is_bounded_when_isotropic_and_grows_with_kappa_and_beta() {
    let cfg = DivergenceConfig::default();
    let runs = toy::divergence(&cfg);
    let s = toy::divergence_summary(&cfg, &runs);
    let at = |k: f64, b: f64| s.iter().find(|x| x.kappa == k && x.beta == b).unwrap();
    for &beta in &cfg.betas {
        // κ = 1: the error falls below where it started and stays there.
        assert!(at(1.0, beta).tail_mean_error < 0.5 * beta, "β={beta}");
        let by_kappa: Vec<f64> = cfg
            .kappas
            .iter()
            .map(|&k| at(k, beta).tail_mean_error)
            .collect();
        assert!(
            by_kappa.windows(2).all(|w| w[0] < w[1]),
            "β={beta}: {by_kappa:?}"
        );
    }
    // At κ = 100 the error ends above its start: the drift along v_d outruns SGD.
    for &beta in &cfg.betas {
        assert!(at(100.0, beta).final_error > 2.0 * beta);
    }
    for &kappa in cfg.kappas.iter().filter(|&&k| k > 1.0) {
        let by_beta: Vec<f64> = cfg
            .betas
            .iter()
            .map(|&b| at(kappa, b).tail_mean_error)
            .collect();
        assert!(
            by_beta.windows(2).all(|w| w[0] < w[1]),
            "κ={kappa}: {by_beta:?}"
        );
    }
}

#[test]
fn the_study_writes_its_files_and_they_are_images_and_tables() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = TrackingConfig {
        dims: vec![2],
        kappas: vec![1.0, 10.0],
        ..Default::default()
    };
    let out = toy::run_tracking_study(&cfg, dir.path(), true).unwrap();
    let names: Vec<String> = out
        .files
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    for expected in [
        "tracking.csv",
        "summary.csv",
        "summary.md",
        "tracking_gaussian_kappa1.png",
        "arrows_laplace_kappa10.png",
    ] {
        assert!(
            names.iter().any(|n| n == expected),
            "{expected} missing from {names:?}"
        );
    }
    for p in &out.files {
        let bytes = std::fs::read(p).unwrap();
        if p.extension().unwrap() == "png" {
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{p:?} is not a PNG");
        }
    }
    let csv = std::fs::read_to_string(dir.path().join("tracking.csv")).unwrap();
    // header + 2 distributions × 2 κ × 1 d × 3 seeds × 1500 steps
    assert_eq!(csv.lines().count(), 1 + 2 * 2 * 3 * 1500);
    assert!(csv.starts_with("distribution,kappa,dim,seed,t,phase,error_norm,increase\n"));
    let bad = TrackingConfig {
        switches: vec![200, 100],
        ..Default::default()
    };
    assert!(toy::run_tracking_study(&bad, dir.path(), false)
        .unwrap_err()
        .contains("--switches"));
    let div = toy::run_divergence_study(
        &DivergenceConfig {
            kappas: vec![1.0, 100.0],
            ..Default::default()
        },
        dir.path(),
        true,
    )
    .unwrap();
    assert!(div.files.iter().any(|p| p.ends_with("divergence.png")));
    assert!(dir.path().join("divergence.csv").exists());
}
