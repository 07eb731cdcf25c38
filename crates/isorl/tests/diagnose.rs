//! `isorl diagnose` end to end: the JSON interface and the one-sentence errors.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

fn isorl(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_isorl"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn npy_f64(shape: &str, values: &[f64]) -> Vec<u8> {
    let payload: Vec<u8> = values.iter().flat_map(|x| x.to_le_bytes()).collect();
    common::npy("<f8", shape, &payload)
}

const KEYS: [&str; 16] = [
    "samples",
    "dim",
    "sigreg",
    "sigreg_real",
    "sigreg_imag",
    "srank",
    "effective_rank",
    "feature_rank",
    "eigenvalue_entropy",
    "pca_rank",
    "condition_number",
    "pc1_variance",
    "pc2_variance",
    "dormant_fraction",
    "dormant_fraction_tau_0_025",
    "dormant_fraction_tau_0_1",
];

#[test]
fn json_has_exactly_the_documented_keys_and_values() {
    let dir = tempfile::tempdir().unwrap();
    // Rows ±3 e1, ±1 e2 (4 × 2): covariance diag(4.5, 0.5); after clipping the column means
    // are 0.75 and 0.25, so no unit is dormant.
    let p = write(
        dir.path(),
        "m.npy",
        &npy_f64("(4, 2)", &[3.0, 0.0, -3.0, 0.0, 0.0, 1.0, 0.0, -1.0]),
    );
    let (code, out, err) = isorl(&["diagnose", p.to_str().unwrap(), "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let obj = v.as_object().unwrap();
    let mut keys: Vec<&str> = obj.keys().map(|k| k.as_str()).collect();
    keys.sort();
    let mut expected = KEYS.to_vec();
    expected.sort();
    assert_eq!(keys, expected);
    assert_eq!(obj["samples"], 4);
    assert_eq!(obj["dim"], 2);
    assert!((obj["condition_number"].as_f64().unwrap() - 9.0).abs() < 1e-9);
    assert!((obj["pc1_variance"].as_f64().unwrap() - 0.9).abs() < 1e-12);
    assert_eq!(obj["dormant_fraction"], 0.0);
    let total = obj["sigreg"].as_f64().unwrap();
    let parts = obj["sigreg_real"].as_f64().unwrap() + obj["sigreg_imag"].as_f64().unwrap();
    assert!((total - parts).abs() < 1e-12);
}

#[test]
fn options_change_the_sigreg_value_and_the_table_prints() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(
        dir.path(),
        "m.csv",
        b"a,b,c\n0.1,0.5,-1\n2,0.3,0.2\n-0.7,1.1,0.4\n0.9,-0.2,-0.5\n",
    );
    let get = |extra: &[&str]| {
        let mut args = vec!["diagnose", p.to_str().unwrap(), "--json"];
        args.extend_from_slice(extra);
        let (code, out, err) = isorl(&args);
        assert_eq!(code, 0, "{err}");
        serde_json::from_str::<serde_json::Value>(out.trim()).unwrap()["sigreg"]
            .as_f64()
            .unwrap()
    };
    let base = get(&[]);
    assert_eq!(base, get(&["--seed", "0"]));
    assert_ne!(base, get(&["--seed", "1"]));
    assert_ne!(base, get(&["--target", "laplace"]));
    assert_ne!(
        base,
        get(&["--slices", "4", "--points", "5", "--t-max", "3"])
    );
    let (code, out, _) = isorl(&["diagnose", p.to_str().unwrap()]);
    assert_eq!(code, 0);
    assert!(out.contains("srank") && out.contains("4 × 3"), "{out}");
}

#[test]
fn bad_input_exits_non_zero_with_one_sentence_naming_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cases: Vec<(PathBuf, &str)> = vec![
        (d.join("missing.npy"), "cannot read"),
        (write(d, "empty.csv", b""), "is empty"),
        (
            write(d, "ragged.csv", b"1,2\n3\n"),
            "line 2 has 1 values but line 1 has 2",
        ),
        (
            write(d, "text.csv", b"1,2\n3,x\n"),
            "line 2, column 2: 'x' is not a number",
        ),
        (
            write(d, "one.npy", &npy_f64("(3,)", &[1.0, 2.0, 3.0])),
            "1-D array",
        ),
        (
            write(d, "three.npy", &npy_f64("(1, 1, 2)", &[1.0, 2.0])),
            "3-D array",
        ),
        (
            write(d, "nan.npy", &npy_f64("(2, 1)", &[1.0, f64::NAN])),
            "non-finite value (NaN) at row 1, column 0",
        ),
        (
            write(d, "inf.csv", b"1,2\n3,-inf\n"),
            "non-finite value (-inf) at line 2, column 2",
        ),
        (
            write(d, "single.csv", b"1,2\n"),
            "1 sample(s); at least 2 are needed",
        ),
    ];
    for (path, expected) in cases {
        let (code, out, err) = isorl(&["diagnose", path.to_str().unwrap()]);
        assert_ne!(code, 0, "{path:?} should fail");
        assert!(out.is_empty(), "{out}");
        let line = err.trim();
        assert_eq!(line.lines().count(), 1, "one line expected: {line}");
        assert!(line.contains(expected), "{path:?}: {line}");
        let name = path.file_name().unwrap().to_str().unwrap();
        assert!(line.contains(name), "the file is named: {line}");
    }
    let (code, _, err) = isorl(&["diagnose", "x.csv", "--target", "cauchy"]);
    assert_ne!(code, 0);
    assert!(err.contains("unknown target 'cauchy'"), "{err}");
}
