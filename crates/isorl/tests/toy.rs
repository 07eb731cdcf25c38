//! `isorl toy tracking --json`: the summary interface.

use std::process::Command;

#[test]
fn tracking_json_has_one_object_per_case_with_the_documented_keys() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_isorl"))
        .args([
            "toy",
            "tracking",
            "--json",
            "--no-plots",
            "--dims",
            "2,8",
            "--out",
        ])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let cases = v.as_array().unwrap();
    assert_eq!(cases.len(), 2 * 3 * 2 * 3); // distributions × κ × d × seeds
    for c in cases {
        let mut keys: Vec<&str> = c.as_object().unwrap().keys().map(|k| k.as_str()).collect();
        keys.sort();
        assert_eq!(
            keys,
            [
                "dim",
                "distribution",
                "final_error",
                "increase_steps",
                "kappa",
                "lr",
                "reconverge_steps",
                "seed"
            ]
        );
        // The calibrated step shrinks with d (η ≈ 0.27 at d = 2, 0.11 at d = 8).
        let lr = c["lr"].as_f64().unwrap();
        let expected = if c["dim"] == 2 { 0.27 } else { 0.11 };
        assert!((lr - expected).abs() < 0.01, "{c}");
        assert!(["gaussian", "laplace"].contains(&c["distribution"].as_str().unwrap()));
        let rc = c["reconverge_steps"].as_array().unwrap();
        assert_eq!(rc.len(), 3);
        assert!(rc.iter().all(|r| r.is_null() || r.is_u64()));
    }
    // κ = 100 at d = 2 never gets back within 0.01 in the third phase: null, not a number.
    let hard = cases
        .iter()
        .find(|c| c["kappa"] == 100.0 && c["dim"] == 2)
        .unwrap();
    assert!(hard["reconverge_steps"][2].is_null());
    assert!(dir.path().join("summary.md").exists());
}

#[test]
fn bad_flags_are_refused_by_name() {
    let out = Command::new(env!("CARGO_BIN_EXE_isorl"))
        .args([
            "toy",
            "tracking",
            "--switches",
            "50,1600",
            "--out",
            "/tmp/isorl-unused",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--switches"));
    let out = Command::new(env!("CARGO_BIN_EXE_isorl"))
        .args([
            "toy",
            "tracking",
            "--batch",
            "all",
            "--out",
            "/tmp/isorl-unused",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--batch") && err.contains("`d`"), "{err}");
}

#[test]
fn sizes_that_would_exhaust_memory_are_refused_before_any_work() {
    for (study, flag, value, needle) in [
        (
            "tracking",
            "--dims",
            "100000",
            "dimension 100000 is above the limit",
        ),
        (
            "tracking",
            "--steps",
            "100000000",
            "--steps 100000000 is above the limit",
        ),
        (
            "divergence",
            "--dim",
            "100000",
            "dimension 100000 is above the limit",
        ),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_isorl"))
            .args(["toy", study, flag, value, "--out", "/tmp/isorl-unused"])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{err}");
        assert!(err.contains(needle), "{err}");
    }
}
