//! `isorl bench report`: the report's speed on a study of many finished runs. The runs are
//! copies of one short real run (trained once), laid out as the cells of a synthetic study of
//! `methods × games × seeds`, so reading, statistics and writing see a full-size study.

use std::path::Path;
use std::time::Instant;

use super::folder::StudyFolder;
use super::report;
use super::spec::{load, LoadedStudy, StudySpec};
use super::stats::Bootstrap;
use crate::train::runner::Verbosity;

/// Seconds of each stage of one report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReportTiming {
    pub runs: usize,
    pub read: f64,
    pub statistics: f64,
    pub write: f64,
}

/// Times the report of a study of about `runs` finished runs (2 methods × games × 5 seeds)
/// built in `dir` (which should be empty).
pub fn bench_report(
    dir: &Path,
    runs: usize,
    reps: usize,
    figures: bool,
) -> Result<ReportTiming, String> {
    let games = runs.div_ceil(10).max(1);
    let envs: Vec<String> = (0..games).map(|g| format!("\"Game{g}-v0\"")).collect();
    let text = format!(
        "description = \"report benchmark\"\nsource = \"none\"\npreset = \"pqn-cartpole\"\nenvs = [{}]\nseeds = [1, 2, 3, 4, 5]\nbaseline = \"reg_coef=0\"\n[axes]\nreg_coef = [0.0, 1.0]\n",
        envs.join(", ")
    );
    let spec = StudySpec::parse(&text, "bench")?;
    let study = LoadedStudy {
        name: "bench-report".into(),
        spec,
        base_dir: dir.to_path_buf(),
    };
    let folder = StudyFolder::create(study, dir)?;
    // One real run of the smoke study's size, copied into every cell.
    let smoke = load("smoke")?;
    let template_cell = &smoke.spec.cells()[0];
    let config = smoke.spec.run_config(template_cell, Path::new("."))?;
    let template = dir.join("template");
    crate::train::runner::train(config, Some(&template), Verbosity::Quiet)?;
    for cell in &folder.cells {
        let to = folder.run_dir(cell);
        std::fs::create_dir_all(&to).map_err(|e| e.to_string())?;
        for name in ["summary.json", "metrics.csv", "config.toml"] {
            std::fs::copy(template.join(name), to.join(name)).map_err(|e| e.to_string())?;
        }
    }
    let t0 = Instant::now();
    let (records, missing) = report::read_runs(&folder)?;
    let t1 = Instant::now();
    let r = report::build(
        &folder.study.name,
        &folder.study.spec,
        &records,
        missing,
        Bootstrap {
            reps,
            ..Bootstrap::default()
        },
    );
    let t2 = Instant::now();
    report::write_all(&folder, &r, &records, &dir.join("report"), figures)?;
    let t3 = Instant::now();
    Ok(ReportTiming {
        runs: records.len(),
        read: (t1 - t0).as_secs_f64(),
        statistics: (t2 - t1).as_secs_f64(),
        write: (t3 - t2).as_secs_f64(),
    })
}
