//! Self-contained HTML pages — a study's report (`report/report.html`) and a run folder's page
//! (`index.html`) — to open or share as one file: figures inline as data URIs, no script, no
//! style sheet or font from elsewhere, one column that reads on a phone (tables scroll
//! sideways) as on a wide screen.
//!
//! Every number a page shows from a JSON file carries that value's JSON Pointer (RFC 6901) in
//! `data-json` and the decimals it is shown with in `data-digits`, so a check in a browser can
//! hold the page to the JSON (`scripts/browser_check.mjs`).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use base64::Engine as _;

use crate::study::folder::StudyFolder;
use crate::study::report::{method_names, StudyReport};

/// `s` with `& < > " '` escaped, for text and attribute values.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// The JSON Pointer of a path of object keys (RFC 6901: `~` → `~0`, `/` → `~1`).
pub fn pointer(keys: &[&str]) -> String {
    keys.iter()
        .map(|k| format!("/{}", k.replace('~', "~0").replace('/', "~1")))
        .collect()
}

/// A number as shown, with its JSON Pointer: `–` for a value that is not finite (`null` in
/// the JSON).
fn num(value: f64, digits: usize, keys: &[&str]) -> String {
    let shown = if value.is_finite() {
        format!("{value:.digits$}")
    } else {
        "–".to_string()
    };
    format!(
        "<span class=\"num\" data-json=\"{}\" data-digits=\"{digits}\">{shown}</span>",
        escape(&pointer(keys))
    )
}

/// An inline image of the file at `path` (PNG or GIF), or nothing when it is missing.
fn image(path: &Path, alt: &str) -> String {
    let Ok(bytes) = std::fs::read(path) else {
        return String::new();
    };
    let mime = if bytes.starts_with(b"GIF8") {
        "image/gif"
    } else {
        "image/png"
    };
    format!(
        "<figure><img alt=\"{}\" src=\"data:{mime};base64,{}\"><figcaption>{}</figcaption></figure>\n",
        escape(alt),
        base64::engine::general_purpose::STANDARD.encode(bytes),
        escape(alt)
    )
}

/// A whole page around `body`.
fn page(title: &str, body: &str) -> String {
    format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
<title>{}</title>\n<style>\n{STYLE}</style>\n</head>\n<body>\n<main>\n{body}</main>\n</body>\n</html>\n",
        escape(title)
    )
}

const STYLE: &str = "\
body { font-family: system-ui, -apple-system, 'Segoe UI', sans-serif; margin: 0; color: #1b1b1b; background: #fff; }
main { max-width: 70rem; margin: 0 auto; padding: 1rem; }
h1 { font-size: 1.5rem; } h2 { font-size: 1.2rem; margin-top: 2rem; }
.scroll { overflow-x: auto; }
table { border-collapse: collapse; font-size: 0.9rem; }
th, td { border-bottom: 1px solid #ddd; padding: 0.3rem 0.6rem; text-align: right; white-space: nowrap; }
th:first-child, td:first-child { text-align: left; }
figure { margin: 1rem 0; } img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { font-size: 0.8rem; color: #555; }
pre { background: #f6f6f6; padding: 0.6rem; overflow-x: auto; font-size: 0.8rem; }
.ci { color: #666; font-size: 0.8rem; }
";

/// A table: a header row and rows of cells already rendered as HTML.
fn table(header: &[&str], rows: &[Vec<String>]) -> String {
    let mut s = String::from("<div class=\"scroll\"><table>\n<thead><tr>");
    for h in header {
        let _ = write!(s, "<th>{}</th>", escape(h));
    }
    s.push_str("</tr></thead>\n<tbody>\n");
    for row in rows {
        s.push_str("<tr>");
        for cell in row {
            let _ = write!(s, "<td>{cell}</td>");
        }
        s.push_str("</tr>\n");
    }
    s.push_str("</tbody></table></div>\n");
    s
}

/// `value [low, high]` of an estimate at `keys` (its `value`, `ci_low`, `ci_high`).
fn estimate(e: &crate::study::stats::Estimate, digits: usize, keys: &[&str]) -> String {
    let at = |k: &'static str| {
        let mut path = keys.to_vec();
        path.push(k);
        path
    };
    format!(
        "{} <span class=\"ci\">[{}, {}]</span>",
        num(e.value, digits, &at("value")),
        num(e.ci_low, digits, &at("ci_low")),
        num(e.ci_high, digits, &at("ci_high"))
    )
}

/// The study report as one page; its numbers point into `report.json` (written beside it in
/// `out`), its figures are the PNGs in `out`, and each run links to its folder.
pub fn study_report(folder: &StudyFolder, report: &StudyReport, out: &Path) -> String {
    let spec = &folder.study.spec;
    let mut b = String::new();
    let _ = writeln!(b, "<h1>Study <code>{}</code></h1>", escape(&report.study));
    if !spec.description.is_empty() {
        let _ = writeln!(b, "<p>{}</p>", escape(&spec.description));
    }
    if !spec.source.is_empty() {
        let _ = writeln!(b, "<p>Mirrors: {}</p>", escape(&spec.source));
    }
    let _ = writeln!(
        b,
        "<p>{} finished runs ({} cells missing). Baseline: <code>{}</code>. Scores: {} return \
         AUC per run; intervals are stratified-bootstrap 95 % intervals over runs. The numbers \
         are those of <code>report.json</code>.</p>",
        num(report.runs as f64, 0, &["runs"]),
        num(report.missing as f64, 0, &["missing"]),
        escape(&report.baseline),
        if report.normalized {
            "normalised"
        } else {
            "raw"
        }
    );
    let methods: Vec<String> = method_names(spec)
        .into_iter()
        .filter(|m| report.methods.contains_key(m))
        .collect();
    let mut rows = Vec::new();
    for m in &methods {
        let r = &report.methods[m];
        let k = |field: &'static str| vec!["methods", m.as_str(), field];
        rows.push(vec![
            escape(m),
            num(r.runs as f64, 0, &k("runs")),
            num(r.games_improved_pct, 0, &k("games_improved_pct")),
            num(r.mean_improvement_pct, 1, &k("mean_improvement_pct")),
            num(r.median_improvement_pct, 1, &k("median_improvement_pct")),
            estimate(
                &r.probability_of_improvement,
                2,
                &k("probability_of_improvement"),
            ),
        ]);
    }
    b.push_str("<h2>Against the baseline</h2>\n");
    b.push_str(&table(
        &[
            "Method",
            "Runs",
            "Games improved %",
            "Mean improvement %",
            "Median improvement %",
            "P(method > baseline)",
        ],
        &rows,
    ));
    let mut rows = Vec::new();
    for m in &methods {
        let r = &report.methods[m];
        let k = |field: &'static str| vec!["methods", m.as_str(), field];
        rows.push(vec![
            escape(m),
            estimate(&r.iqm, 3, &k("iqm")),
            estimate(&r.mean, 3, &k("mean")),
            estimate(&r.median, 3, &k("median")),
            estimate(&r.optimality_gap, 3, &k("optimality_gap")),
        ]);
    }
    b.push_str("<h2>Aggregate scores</h2>\n");
    b.push_str(&table(
        &["Method", "IQM", "Mean", "Median", "Optimality gap"],
        &rows,
    ));
    b.push_str(&image(
        &out.join("aggregates.png"),
        "Performance profiles and the IQM of the training return over steps, 95 % bands",
    ));
    for (name, picks) in &report.best_of {
        let _ = writeln!(
            b,
            "<h2><code>{}</code>: the pick per game</h2>",
            escape(name)
        );
        let rows: Vec<Vec<String>> = picks
            .iter()
            .map(|(env, pick)| vec![escape(env), escape(pick)])
            .collect();
        b.push_str(&table(&["Game", "Pick"], &rows));
    }
    b.push_str("<h2>Return AUC per game</h2>\n<p>Seed mean ± std, improvement over the baseline in %.</p>\n");
    let mut header = vec!["Game"];
    header.extend(methods.iter().map(String::as_str));
    let rows: Vec<Vec<String>> = report
        .games
        .iter()
        .map(|(env, cells)| {
            let mut row = vec![escape(env)];
            for m in &methods {
                row.push(match cells.get(m) {
                    Some(c) => format!(
                        "{} ± {} ({}&nbsp;%)",
                        num(
                            c.auc_return.mean,
                            2,
                            &["games", env, m, "auc_return", "mean"]
                        ),
                        num(c.auc_return.std, 2, &["games", env, m, "auc_return", "std"]),
                        num(c.improvement_pct, 0, &["games", env, m, "improvement_pct"])
                    ),
                    None => "–".into(),
                });
            }
            row
        })
        .collect();
    b.push_str(&table(&header, &rows));
    b.push_str(&image(
        &out.join("curves.png"),
        "Training return per game, seed mean ± std per method",
    ));
    b.push_str("<h2>Diagnostics</h2>\n");
    b.push_str(&image(
        &out.join("diagnostics.png"),
        "SIGReg, feature rank and dormant trunk units over training",
    ));
    b.push_str("<h2>Runs</h2>\n<ul>\n");
    let to_runs = relative_to_study(folder, out);
    for cell in &folder.cells {
        let run = folder.run_dir(cell);
        if !run.join("summary.json").is_file() {
            continue;
        }
        let target = if run.join("index.html").is_file() {
            to_runs.join(cell.run_dir()).join("index.html")
        } else {
            to_runs.join(cell.run_dir())
        };
        let _ = writeln!(
            b,
            "<li><a href=\"{}\">{} · {} · seed {}</a></li>",
            escape(&target.to_string_lossy()),
            escape(&cell.method),
            escape(&cell.env),
            cell.seed
        );
    }
    b.push_str("</ul>\n<h2>The study file</h2>\n");
    let study = std::fs::read_to_string(folder.dir.join(crate::study::spec::STUDY_FILE))
        .unwrap_or_default();
    let _ = writeln!(b, "<pre>{}</pre>", escape(&study));
    page(&format!("Study {}", report.study), &b)
}

/// The study folder as seen from `out`: `..` when the report is in `DIR/report`, else the
/// folder's own path.
fn relative_to_study(folder: &StudyFolder, out: &Path) -> PathBuf {
    match (
        std::fs::canonicalize(&folder.dir),
        std::fs::canonicalize(out).map(|o| o.parent().map(Path::to_path_buf)),
    ) {
        (Ok(dir), Ok(Some(parent))) if dir == parent => PathBuf::from(".."),
        _ => std::fs::canonicalize(&folder.dir).unwrap_or_else(|_| folder.dir.clone()),
    }
}

/// A run folder's page: its summary (numbers pointing into `summary.json`), its curves, the
/// newest video when it has one, and its config.
pub fn run_page(dir: &Path) -> Result<String, String> {
    let summary_path = dir.join("summary.json");
    let summary: serde_json::Value = match std::fs::read(&summary_path) {
        Ok(bytes) => serde_json::from_slice(&bytes)
            .map_err(|e| format!("{}: {e}", summary_path.display()))?,
        Err(_) => serde_json::Value::Null,
    };
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| dir.display().to_string());
    let mut b = String::new();
    let _ = writeln!(b, "<h1>Run <code>{}</code></h1>", escape(&name));
    match summary.as_object() {
        Some(obj) => {
            b.push_str("<h2>Summary</h2>\n<p>The numbers of <code>summary.json</code>.</p>\n");
            let rows: Vec<Vec<String>> = obj
                .iter()
                .map(|(k, v)| {
                    let shown = match v {
                        serde_json::Value::Number(n) => {
                            let x = n.as_f64().unwrap_or(f64::NAN);
                            let digits = if n.is_f64() { 3 } else { 0 };
                            num(x, digits, &[k])
                        }
                        serde_json::Value::Null => num(f64::NAN, 0, &[k]),
                        serde_json::Value::String(s) => escape(s),
                        other => escape(&other.to_string()),
                    };
                    vec![escape(k), shown]
                })
                .collect();
            b.push_str(&table(&["Key", "Value"], &rows));
        }
        None => b.push_str("<p>The run has not finished: no <code>summary.json</code> yet.</p>\n"),
    }
    b.push_str(&image(
        &dir.join("curves.png"),
        "Return, SIGReg, feature rank, dormant units, gradients and churn against steps",
    ));
    if let Some(video) = newest_video(dir) {
        b.push_str("<h2>The policy</h2>\n");
        b.push_str(&image(
            &video,
            &format!(
                "A greedy episode: {}",
                video.file_name().unwrap_or_default().to_string_lossy()
            ),
        ));
    }
    let config = std::fs::read_to_string(dir.join("config.toml")).unwrap_or_default();
    let _ = writeln!(
        b,
        "<h2>Config</h2>\n<p><code>isorl train --config config.toml</code> reruns it.</p>\n<pre>{}</pre>",
        escape(&config)
    );
    Ok(page(&format!("Run {name}"), &b))
}

/// `videos/step-N.gif` of the largest N.
fn newest_video(dir: &Path) -> Option<PathBuf> {
    std::fs::read_dir(dir.join("videos"))
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter_map(|p| {
            let n: u64 = p
                .file_name()?
                .to_str()?
                .strip_prefix("step-")?
                .strip_suffix(".gif")?
                .parse()
                .ok()?;
            Some((n, p))
        })
        .max_by_key(|(n, _)| *n)
        .map(|(_, p)| p)
}

/// Writes `index.html` into the run folder `dir`.
pub fn write_run_page(dir: &Path) -> Result<(), String> {
    let html = run_page(dir)?;
    let path = dir.join("index.html");
    crate::output::write_atomic(&path, html.as_bytes())
        .map_err(|e| format!("cannot write {}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_is_escaped_and_pointers_follow_rfc_6901() {
        assert_eq!(
            escape("<a href=\"x\">&'"),
            "&lt;a href=&quot;x&quot;&gt;&amp;&#39;"
        );
        assert_eq!(
            pointer(&["methods", "reg_coef=0.2", "a/b~c"]),
            "/methods/reg_coef=0.2/a~1b~0c"
        );
        assert!(num(f64::NAN, 2, &["x"]).contains(">–<"));
        assert!(num(1.23456, 2, &["x"]).contains("data-digits=\"2\">1.23<"));
    }
}
