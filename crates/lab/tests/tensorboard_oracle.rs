//! Oracle: TensorBoard's own event reader (the `tensorboard` package from PyPI) reads the
//! event files isorl writes, with the same steps and values.

#[path = "../../envs/tests/oracle.rs"]
mod oracle;

use isorl_lab::train::tensorboard::EventWriter;

#[test]
fn tensorboard_reads_our_event_files() {
    let py = oracle::python_with("tensorboard");
    let dir = tempfile::tempdir().unwrap();
    let mut w = EventWriter::create(dir.path()).unwrap();
    let expected: Vec<(u64, f64, f64)> = (1..=5)
        .map(|i| (i * 1000, i as f64 * 1.5, -0.25 * i as f64))
        .collect();
    for &(step, a, b) in &expected {
        w.scalars(
            step,
            &[
                ("episodic_return", a),
                ("td_loss", b),
                ("skipped", f64::NAN),
            ],
        )
        .unwrap();
    }
    drop(w);
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/oracle/tensorboard_read.py"
    );
    let out = oracle::run_json(&py, script, &serde_json::json!({"dir": dir.path()}));
    let tags = out["tags"].as_object().unwrap();
    assert!(
        !tags.contains_key("skipped"),
        "non-finite values are not written: {out}"
    );
    for (tag, column) in [("episodic_return", 1), ("td_loss", 2)] {
        let got = tags[tag].as_array().unwrap();
        assert_eq!(got.len(), expected.len(), "{tag}: {out}");
        for (g, e) in got.iter().zip(&expected) {
            let want = if column == 1 { e.1 } else { e.2 };
            assert_eq!(g[0].as_u64().unwrap(), e.0, "{tag}");
            assert!(
                (g[1].as_f64().unwrap() - want).abs() < 1e-6,
                "{tag}: {g} vs {want}"
            );
        }
    }
}
