//! The shuffled-label study end to end on a small synthetic dataset: reproducibility, label
//! re-permutation exactly at phase boundaries, the output folder, divergence.

use isorl_agents::classifier::{ClassifierConfig, DropoutAt, ImageShape, TrunkInit};
use isorl_lab::data::{Dataset, ImageSet};
use isorl_lab::shuffle::study::{run_study, Method, StudyPlan};
use isorl_lab::shuffle::{run, ShuffleConfig, StudyError};

/// 10 classes of 8×8 images whose brightest row is the class (learnable, so training moves).
fn dataset(n: usize) -> Dataset {
    let shape = ImageShape {
        height: 8,
        width: 8,
        channels: 1,
    };
    let set = |n: usize, salt: usize| {
        let mut images = Vec::new();
        let mut labels = Vec::new();
        for i in 0..n {
            let y = (i * 7 + salt) % 10;
            labels.push(y as u8);
            for p in 0..64 {
                let row = p / 8;
                let noise = ((i * 131 + p * 17 + salt) % 23) as u8;
                images.push(if row == y % 8 { 200 + noise } else { noise * 3 });
            }
        }
        ImageSet {
            images,
            labels,
            shape,
        }
    };
    Dataset {
        train: set(n, 0),
        test: set(40, 3),
        classes: 10,
    }
}

fn config() -> ShuffleConfig {
    ShuffleConfig {
        images: 96,
        test_images: 40,
        phases: 3,
        epochs_per_phase: 2,
        batch_size: 8,
        lr: 3e-3,
        model: ClassifierConfig {
            conv_channels: vec![2, 3],
            trunk_layers: 1,
            trunk_width: 8,
            dropout: 0.2,
            ..ClassifierConfig::default()
        },
        diagnostic_samples: 64,
        ..ShuffleConfig::small()
    }
}

/// A study of `config()`: baseline and SIGReg λ 1, seeds 1..=`seeds`, quiet.
fn baseline_and_sigreg(seeds: u64, threads: usize, plots: bool) -> StudyPlan {
    StudyPlan {
        config: config(),
        preset: "test".into(),
        methods: vec![Method::for_coef(0.0), Method::for_coef(1.0)],
        seeds,
        threads,
        plots,
        quiet: true,
    }
}

#[test]
fn the_same_seed_gives_the_same_run_and_labels_change_exactly_at_phase_boundaries() {
    let data = dataset(120);
    let cfg = config();
    let a = run(&cfg, &data, "sigreg", 1.0, 7, None, |_| {}).unwrap();
    let b = run(&cfg, &data, "sigreg", 1.0, 7, None, |_| {}).unwrap();
    let c = run(&cfg, &data, "sigreg", 1.0, 8, None, |_| {}).unwrap();
    let strip = |r: &isorl_lab::shuffle::RunResult| {
        r.rows
            .iter()
            .map(|e| {
                let mut e = e.clone();
                e.seconds = 0.0;
                e
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(strip(&a), strip(&b), "same seed, same run");
    assert_ne!(strip(&a), strip(&c), "another seed, another run");
    assert_eq!(a.rows.len(), 6);
    let phases: Vec<usize> = a.rows.iter().map(|e| e.phase).collect();
    assert_eq!(phases, vec![1, 1, 2, 2, 3, 3]);
    for w in a.rows.windows(2) {
        let boundary = w[1].phase != w[0].phase;
        assert_eq!(
            w[1].labels_fingerprint != w[0].labels_fingerprint,
            boundary,
            "labels change at epoch {} only if it starts a phase",
            w[1].epoch
        );
    }
    // The first phase trains on the true labels: it learns them (chance is 10 %).
    assert!(a.rows[1].test_accuracy > 30.0, "{:?}", a.rows[1]);
    for e in &a.rows {
        assert!(
            e.feature_rank >= 1.0 && e.feature_rank <= 8.0 + 1e-9,
            "{e:?}"
        );
        assert!((0.0..=100.0).contains(&e.dormant_pct));
        assert!(e.sigreg.is_finite() && e.sigreg >= 0.0);
        assert!(e.sigreg_train.is_finite() && e.sigreg_train >= 0.0);
    }
}

#[test]
fn a_study_writes_its_tables_summary_and_figure() {
    let data = dataset(120);
    let out = tempfile::tempdir().unwrap();
    let plan = baseline_and_sigreg(2, 2, true);
    let summary = run_study(&plan, &data, out.path()).unwrap();
    assert_eq!(summary.seeds, 2);
    // Training with SIGReg lowers it on the training minibatches, as the paper's code logs it.
    let train_sigreg = |m: &str| summary.methods[m].sigreg_train_auc.mean;
    assert!(
        train_sigreg("sigreg") < train_sigreg("baseline"),
        "{} vs {}",
        train_sigreg("sigreg"),
        train_sigreg("baseline")
    );
    for f in [
        "config.toml",
        "epochs.csv",
        "table.md",
        "summary.json",
        "shuffle_labels.png",
        "runs/baseline-seed1.csv",
        "runs/sigreg-seed2.csv",
    ] {
        assert!(out.path().join(f).is_file(), "{f} missing");
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(json["seeds"], 2);
    assert!(json["wall_seconds"].as_f64().unwrap() > 0.0);
    for m in ["baseline", "sigreg"] {
        for key in [
            "train_accuracy_auc",
            "test_accuracy_auc",
            "sigreg_auc",
            "sigreg_train_auc",
            "feature_rank_auc",
            "srank_auc",
            "dormant_pct_auc",
        ] {
            let stat = &json["methods"][m][key];
            assert!(
                stat["mean"].as_f64().unwrap().is_finite(),
                "{m}.{key}: {stat}"
            );
            assert!(stat["std"].as_f64().unwrap() >= 0.0, "{m}.{key}: {stat}");
        }
    }
    let csv = std::fs::read_to_string(out.path().join("epochs.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 2 * 2 * 6);
    let table = std::fs::read_to_string(out.path().join("table.md")).unwrap();
    assert!(
        table.contains("| baseline |") && table.contains("| sigreg |"),
        "{table}"
    );
    // The written config reruns the same study.
    let back = ShuffleConfig::from_file(&out.path().join("config.toml")).unwrap();
    assert_eq!(back, plan.config);
    // The folder may be committed as runs finish: only checkpoints are ignored.
    let ignore = std::fs::read_to_string(out.path().join(".gitignore")).unwrap();
    let rules: Vec<&str> = ignore.lines().filter(|l| !l.starts_with('#')).collect();
    assert_eq!(rules, ["runs/*.ckpt.safetensors"]);
}

/// A run resumed from the checkpoint it wrote at the end of its first phase ends exactly as
/// the uninterrupted run; a checkpoint of another seed or config is refused by name.
#[test]
fn a_run_resumed_from_its_checkpoint_equals_the_uninterrupted_run() {
    let data = dataset(120);
    let cfg = paper_shaped(config());
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("run.ckpt.safetensors");
    let mid = dir.path().join("mid.ckpt.safetensors");
    let whole = run(&cfg, &data, "sigreg", 1.0, 3, Some(&ckpt), |row| {
        // Epoch 3's row comes before its own save: the file holds the end of phase 1.
        if row.epoch == 3 {
            std::fs::copy(&ckpt, &mid).unwrap();
        }
    })
    .unwrap();
    let mut seen = Vec::new();
    let resumed = run(&cfg, &data, "sigreg", 1.0, 3, Some(&mid), |row| {
        seen.push(row.epoch)
    })
    .unwrap();
    assert_eq!(
        seen,
        vec![1, 2, 3, 4, 5, 6],
        "resumed rows are reported too"
    );
    let strip = |r: &isorl_lab::shuffle::RunResult| {
        r.rows
            .iter()
            .map(|e| (e.epoch, e.loss, e.train_accuracy, e.sigreg, e.feature_rank))
            .collect::<Vec<_>>()
    };
    assert_eq!(strip(&whole), strip(&resumed));
    let uninterrupted = run(&cfg, &data, "sigreg", 1.0, 3, None, |_| {}).unwrap();
    assert_eq!(strip(&whole), strip(&uninterrupted));

    let e = run(&cfg, &data, "sigreg", 1.0, 4, Some(&mid), |_| {}).unwrap_err();
    assert!(
        e.to_string().contains("seed 3") && e.to_string().contains("delete it"),
        "{e}"
    );
    let other = ShuffleConfig {
        lr: 1e-3,
        ..cfg.clone()
    };
    let e = run(&other, &data, "sigreg", 1.0, 3, Some(&mid), |_| {}).unwrap_err();
    assert!(e.to_string().contains("another study config"), "{e}");
    std::fs::write(&mid, b"not a checkpoint").unwrap();
    let e = run(&cfg, &data, "sigreg", 1.0, 3, Some(&mid), |_| {}).unwrap_err();
    assert!(e.to_string().contains("unusable"), "{e}");
}

/// `config()` with the paper network's structure: GroupNorm and dropout after every pool, a
/// trunk narrowing to its embedding, orthogonal init.
fn paper_shaped(cfg: ShuffleConfig) -> ShuffleConfig {
    ShuffleConfig {
        model: ClassifierConfig {
            conv_channels: vec![2, 4, 4, 4],
            trunk_layers: 2,
            trunk_width: 12,
            embedding_width: Some(8),
            group_norm: vec![2, 2],
            dropout: 0.2,
            dropout_at: DropoutAt::EveryPool,
            trunk_init: TrunkInit::Orthogonal,
        },
        ..cfg
    }
}

#[test]
fn a_rerun_study_reads_its_finished_runs_back_and_a_new_config_clears_them() {
    let data = dataset(120);
    let out = tempfile::tempdir().unwrap();
    let plan = baseline_and_sigreg(1, 1, false);
    let first = run_study(&plan, &data, out.path()).unwrap();
    let result = out.path().join("runs/sigreg-seed1.json");
    assert!(result.is_file());
    assert!(
        !out.path()
            .join("runs/sigreg-seed1.ckpt.safetensors")
            .exists(),
        "removed when done"
    );
    // A marker in the stored result shows that the rerun read it instead of training again.
    let mut stored: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&result).unwrap()).unwrap();
    stored["rows"][0]["train_accuracy"] = serde_json::json!(1234.0);
    std::fs::write(&result, serde_json::to_vec(&stored).unwrap()).unwrap();
    let again = run_study(&plan, &data, out.path()).unwrap();
    assert_eq!(again.methods["baseline"], first.methods["baseline"]);
    assert!(again.methods["sigreg"].train_accuracy_auc.mean > 100.0);
    // Another config: the stale runs go, everything is trained again.
    let changed = StudyPlan {
        config: ShuffleConfig {
            lr: 1e-3,
            ..config()
        },
        ..plan.clone()
    };
    let fresh = run_study(&changed, &data, out.path()).unwrap();
    assert!(fresh.methods["sigreg"].train_accuracy_auc.mean <= 100.0);
}

#[test]
fn the_paper_preset_is_the_reference_network() {
    let p = ShuffleConfig::paper();
    assert_eq!(p.model.conv_channels, vec![32, 64, 64, 128, 128, 128]);
    assert_eq!(p.model.group_norm, vec![8, 16, 16]);
    assert_eq!(p.model.dropout_at, DropoutAt::EveryPool);
    assert_eq!(p.model.trunk_init, TrunkInit::Orthogonal);
    assert_eq!(
        p.model.trunk_widths(),
        vec![1536, 1536, 1536, 1536, 1536, 1536, 1536, 512]
    );
    assert_eq!(
        (p.images, p.batch_size, p.phases, p.epochs_per_phase),
        (10_000, 256, 5, 20)
    );
    assert_eq!(p.lr, 2.5e-4);
    p.validate().unwrap();
    // On CIFAR-10's 32×32 images the trunk reads 128 · 4 · 4 = 2 048 values (cifar.py's
    // `mlp_input_size`).
    let net = isorl_agents::classifier::ClassifierNet::new(
        &p.model,
        ImageShape {
            height: 32,
            width: 32,
            channels: 3,
        },
        10,
    )
    .unwrap();
    let first = net
        .slots()
        .iter()
        .find(|s| s.name == "trunk.0.weight")
        .unwrap();
    assert_eq!(first.len(), 2048 * 1536);
    assert_eq!(net.embedding_dim(), 512);
}

#[test]
fn config_files_with_unknown_keys_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("c.toml");
    std::fs::write(&p, "images = 10\nepocs_per_phase = 3\n").unwrap();
    let e = ShuffleConfig::from_file(&p).unwrap_err();
    assert!(e.contains("epocs_per_phase"), "{e}");
    std::fs::write(&p, "images = \"many\"\n").unwrap();
    assert!(ShuffleConfig::from_file(&p).unwrap_err().contains("images"));
}

#[test]
fn a_diverging_run_stops_naming_where() {
    let data = dataset(120);
    let cfg = ShuffleConfig {
        lr: 1e38,
        ..config()
    };
    match run(&cfg, &data, "baseline", 0.0, 1, None, |_| {}) {
        Err(StudyError::Diverged { epoch, batch, .. }) => assert!(epoch >= 1 && batch >= 1),
        other => panic!("expected divergence, got {other:?}"),
    }
}

/// The burn engine trains the same network as the fast path: from the same initialisation,
/// the first epoch's loss, SIGReg and accuracies agree to float rounding (later epochs drift
/// apart as rounding compounds), and `auto` is the fast path on the CPU.
#[test]
fn the_burn_engine_trains_as_the_fast_path() {
    use isorl_agents::trainable::Engine;
    let data = dataset(120);
    let cfg = ShuffleConfig {
        phases: 1,
        epochs_per_phase: 1,
        ..config()
    };
    let host = run(&cfg, &data, "sigreg", 1.0, 3, None, |_| {}).unwrap();
    let burn_cfg = ShuffleConfig {
        engine: Engine::Burn,
        ..cfg.clone()
    };
    let burn = run(&burn_cfg, &data, "sigreg", 1.0, 3, None, |_| {}).unwrap();
    let (h, b) = (&host.rows[0], &burn.rows[0]);
    let near = |what: &str, x: f64, y: f64, tol: f64| {
        assert!(
            (x - y).abs() <= tol * (1.0 + x.abs()),
            "{what}: host {x}, burn {y}"
        );
    };
    near("loss", h.loss, b.loss, 1e-3);
    near("sigreg_train", h.sigreg_train, b.sigreg_train, 1e-3);
    near("sigreg", h.sigreg, b.sigreg, 1e-2);
    near("feature_rank", h.feature_rank, b.feature_rank, 1e-2);
    // 40 test images: one flipped prediction is 2.5 points.
    near("test_accuracy", h.test_accuracy, b.test_accuracy, 0.03);
    assert_eq!(cfg.engine().unwrap().1, Engine::Host);
    let refused = ShuffleConfig {
        backend: "no-such".into(),
        ..cfg
    };
    assert!(refused.validate().unwrap_err().contains("backend"));
}
