//! The HTML pages in a real browser: a study's `report.html` and a run folder's `index.html`
//! (with a video) loaded in headless Chromium, offline, by `scripts/browser_check.cjs`
//! (playwright-core): no console error and no request leaving the page, every image decoded
//! with a non-zero size, every number shown equal to its `report.json` / `summary.json` value,
//! no sideways scrolling on a phone. The screenshots stay in `target/browser-check/screenshots/`
//! (the CI artefact). `scripts/test` installs Debian's `chromium` and playwright-core.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");

fn isorl(args: &[&str]) -> Output {
    let out = Command::new(env!("CARGO_BIN_EXE_isorl"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "isorl {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// (node, the folder holding node_modules/playwright-core, the browser), or a panic naming
/// the install command.
fn browser_tools() -> (String, PathBuf, String) {
    let missing = |what: &str| -> ! {
        panic!(
            "browser check not run: {what} is missing. Run `scripts/test` once (as root it \
             installs Debian's chromium, and playwright-core into target/browser-check), or set \
             CHROMIUM and ISORL_PLAYWRIGHT"
        )
    };
    let node = "node".to_string();
    let runs = Command::new(&node)
        .arg("--version")
        .stdout(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !runs {
        missing("node");
    }
    let playwright = std::env::var("ISORL_PLAYWRIGHT")
        .map(PathBuf::from)
        .unwrap_or_else(|_| Path::new(ROOT).join("target/browser-check"));
    if !playwright.join("node_modules/playwright-core").is_dir() {
        missing("playwright-core");
    }
    let chromium = std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    if !Path::new(&chromium).exists() {
        missing("chromium");
    }
    (node, playwright, chromium)
}

fn check(page: &Path, json: &Path, name: &str) -> serde_json::Value {
    let (node, playwright, chromium) = browser_tools();
    let shots = Path::new(ROOT).join("target/browser-check/screenshots");
    let out = Command::new(node)
        .arg(Path::new(ROOT).join("scripts/browser_check.cjs"))
        .args([page, json, &shots])
        .arg(name)
        .env("ISORL_PLAYWRIGHT", playwright)
        .env("CHROMIUM", chromium)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{name}: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let result: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(result["problems"], serde_json::json!([]), "{result}");
    for bytes in result["screenshot_bytes"].as_array().unwrap() {
        assert!(
            bytes.as_u64().unwrap() > 20_000,
            "{name}: a blank screenshot? {result}"
        );
    }
    result
}

#[test]
fn the_report_and_run_pages_show_the_json_numbers_and_every_image_in_chromium() {
    let tmp = tempfile::tempdir().unwrap();
    let study = tmp.path().join("study");
    isorl(&[
        "study",
        "run",
        "smoke",
        "--steps",
        "4096",
        "--out",
        study.to_str().unwrap(),
        "-q",
    ]);
    isorl(&["study", "report", study.to_str().unwrap()]);
    let report = check(
        &study.join("report/report.html"),
        &study.join("report/report.json"),
        "study-report",
    );
    // aggregates.png, curves.png, diagnostics.png; the methods' tables and the games'.
    assert_eq!(report["images"], 3, "{report}");
    assert!(report["numbers"].as_u64().unwrap() > 40, "{report}");

    let cfg = common::tiny_config(tmp.path(), "CartPole-v1", "auto");
    let text = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("[log]\n", "[log]\nvideo_every = 2\n");
    std::fs::write(&cfg, text).unwrap();
    let run = tmp.path().join("run");
    isorl(&common::train_args(&cfg, &run));
    let page = check(
        &run.join("index.html"),
        &run.join("summary.json"),
        "run-page",
    );
    // curves.png and the newest video.
    assert_eq!(page["images"], 2, "{page}");
    assert!(page["numbers"].as_u64().unwrap() >= 8, "{page}");
}
