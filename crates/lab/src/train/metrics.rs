//! One sink for a run's log points: `metrics.csv`, `metrics.jsonl` and a TensorBoard event
//! file get the same rows. Every row is flushed when written, so a crash loses nothing logged.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use super::tensorboard::EventWriter;

/// The columns of `metrics.csv`, in order (and the keys of each `metrics.jsonl` row).
/// Documented in the README; a test keeps the two in step.
pub const COLUMNS: &[&str] = &[
    "step",
    "iteration",
    "episodic_return",
    "episodes",
    "eval_return",
    "td_loss",
    "reg_loss",
    "q_mean",
    "grad_norm",
    "lr",
    "epsilon",
    "policy_loss",
    "value_loss",
    "entropy",
    "approx_kl",
    "clip_fraction",
    "explained_variance",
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
    "dormant_encoder_pct",
    "dormant_trunk_pct",
    "sps",
    "wall_seconds",
    // Columns added later go last, so older files' column indices stay valid.
    "dormant_encoder_channel_pct",
    "reg_real",
    "reg_imag",
    "grad_norm_task",
    "grad_norm_reg",
    "grad_cosine_task_reg",
    "policy_churn",
    "repr_churn",
    "grad_norm_encoder",
    "grad_norm_trunk",
    "grad_norm_head",
    "grad_cosine",
    "hessian_lambda_max",
    "hessian_lambda_min",
    "hessian_condition",
    "hessian_trace",
    "hessian_lambda_max_after",
    "hessian_lambda_min_after",
    "hessian_condition_after",
    "hessian_trace_after",
    "hessian_seconds",
    "reward_forward",
    "reward_ctrl",
    "reward_contact",
    "reward_survive",
    "x_velocity",
];

/// How an episode's value of an environment's `step_info` term is taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EpisodeTerm {
    /// The sum over the episode's steps (the reward's parts: they add up to the return).
    Sum,
    /// The mean over its steps (a velocity).
    Mean,
}

/// The `step_info` terms that are columns (MuJoCo's, as its tasks name them): each log point
/// holds the mean over the episodes that ended since the last one of each episode's value.
pub const EPISODE_TERMS: &[(&str, EpisodeTerm)] = &[
    ("reward_forward", EpisodeTerm::Sum),
    ("reward_ctrl", EpisodeTerm::Sum),
    ("reward_contact", EpisodeTerm::Sum),
    ("reward_survive", EpisodeTerm::Sum),
    ("x_velocity", EpisodeTerm::Mean),
];

/// An episode's value of each term that is a column, from its [`EpisodeStats`] sums.
///
/// [`EpisodeStats`]: isorl_envs::EpisodeStats
pub fn episode_terms(episode: &isorl_envs::EpisodeStats) -> Vec<(&'static str, f64)> {
    episode
        .info_sums
        .iter()
        .filter_map(|(name, sum)| {
            let &(column, how) = EPISODE_TERMS.iter().find(|(c, _)| c == name)?;
            Some(match how {
                EpisodeTerm::Sum => (column, *sum),
                EpisodeTerm::Mean => (column, *sum / episode.length.max(1) as f64),
            })
        })
        .collect()
}

/// Columns whose values depend on timing, not on the seed (a resumed run differs only here).
pub const TIMING_COLUMNS: &[&str] = &["sps", "wall_seconds", "hessian_seconds"];

/// One log point: a value per column (NaN where there is none, written as an empty CSV cell
/// and JSON `null`).
#[derive(Debug, Clone, PartialEq)]
pub struct Row(pub Vec<f64>);

impl Row {
    /// All NaN.
    pub fn empty() -> Self {
        Row(vec![f64::NAN; COLUMNS.len()])
    }

    /// Sets a column by name.
    pub fn set(&mut self, column: &str, value: f64) {
        let i = COLUMNS
            .iter()
            .position(|c| *c == column)
            .unwrap_or_else(|| panic!("no metrics column `{column}`"));
        self.0[i] = value;
    }

    /// A column by name.
    pub fn get(&self, column: &str) -> f64 {
        COLUMNS
            .iter()
            .position(|c| *c == column)
            .map(|i| self.0[i])
            .unwrap_or(f64::NAN)
    }
}

fn csv_cell(v: f64) -> String {
    if !v.is_finite() {
        String::new()
    } else if v.fract() == 0.0 && v.abs() < 1e15 {
        format!("{}", v as i64)
    } else {
        format!("{v}")
    }
}

/// The three files of a run folder's metrics.
pub struct MetricsSink {
    /// The [`COLUMNS`] metrics.csv holds, in its order: all of them in a new file; in a
    /// reopened one those of its header (a run begun by an older isorl keeps its columns).
    csv_columns: Vec<usize>,
    csv: File,
    jsonl: File,
    events: EventWriter,
    csv_path: PathBuf,
    jsonl_path: PathBuf,
}

/// Byte lengths of the metrics files: a checkpoint records them, a resume truncates to them.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FileLengths {
    /// `metrics.csv`.
    pub csv: u64,
    /// `metrics.jsonl`.
    pub jsonl: u64,
    /// The event file's name within the run folder.
    pub events_file: String,
    /// Its length.
    pub events: u64,
}

impl MetricsSink {
    /// New files in `dir` (the CSV with its header).
    pub fn create(dir: &Path) -> std::io::Result<Self> {
        let csv_path = dir.join("metrics.csv");
        let jsonl_path = dir.join("metrics.jsonl");
        let mut csv = File::create(&csv_path)?;
        writeln!(csv, "{}", COLUMNS.join(","))?;
        csv.flush()?;
        let jsonl = File::create(&jsonl_path)?;
        let events = EventWriter::create(dir)?;
        Ok(Self {
            csv_columns: (0..COLUMNS.len()).collect(),
            csv,
            jsonl,
            events,
            csv_path,
            jsonl_path,
        })
    }

    /// Reopens the files of `dir` cut back to `lengths` (the state of a checkpoint), so rows
    /// logged after it are written again, exactly once.
    ///
    /// Nothing recorded is trusted: the event file must be a plain `events.out.tfevents.*`
    /// name inside `dir`, all three files must be regular files at least as long as recorded
    /// (files are only ever cut back, never extended), and `metrics.csv` must end a row at
    /// its recorded length. Every check runs before any file is touched.
    pub fn reopen(dir: &Path, lengths: &FileLengths) -> Result<Self, String> {
        let csv_path = dir.join("metrics.csv");
        let jsonl_path = dir.join("metrics.jsonl");
        let events_path = dir.join(checked_events_name(&lengths.events_file)?);
        let targets = [
            (&csv_path, lengths.csv),
            (&jsonl_path, lengths.jsonl),
            (&events_path, lengths.events),
        ];
        for (path, len) in targets {
            let meta = std::fs::symlink_metadata(path)
                .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
            if !meta.is_file() {
                return Err(format!("{} is not a regular file", path.display()));
            }
            if meta.len() < len {
                return Err(format!(
                    "{} has {} bytes but the checkpoint recorded {len}: rows written before \
                     the checkpoint are missing",
                    path.display(),
                    meta.len()
                ));
            }
        }
        let csv_columns = {
            use std::io::BufRead;
            let f = File::open(&csv_path)
                .map_err(|e| format!("cannot read {}: {e}", csv_path.display()))?;
            let mut header = String::new();
            std::io::BufReader::new(f)
                .read_line(&mut header)
                .map_err(|e| format!("cannot read {}: {e}", csv_path.display()))?;
            header_columns(header.trim_end_matches(['\n', '\r']))
                .map_err(|e| format!("{}: {e}", csv_path.display()))?
        };
        if lengths.csv > 0 {
            use std::io::{Read, Seek, SeekFrom};
            let mut f = File::open(&csv_path)
                .map_err(|e| format!("cannot read {}: {e}", csv_path.display()))?;
            let mut last = [0u8; 1];
            f.seek(SeekFrom::Start(lengths.csv - 1))
                .and_then(|_| f.read_exact(&mut last))
                .map_err(|e| format!("cannot read {}: {e}", csv_path.display()))?;
            if last[0] != b'\n' {
                return Err(format!(
                    "{} does not end a row at the {} bytes the checkpoint recorded: it was \
                     changed after the checkpoint was written",
                    csv_path.display(),
                    lengths.csv
                ));
            }
        }
        let io = |path: &Path, e: std::io::Error| format!("cannot reopen {}: {e}", path.display());
        for (path, len) in targets {
            OpenOptions::new()
                .write(true)
                .open(path)
                .and_then(|f| f.set_len(len))
                .map_err(|e| io(path, e))?;
        }
        Ok(Self {
            csv_columns,
            csv: OpenOptions::new()
                .append(true)
                .open(&csv_path)
                .map_err(|e| io(&csv_path, e))?,
            jsonl: OpenOptions::new()
                .append(true)
                .open(&jsonl_path)
                .map_err(|e| io(&jsonl_path, e))?,
            events: EventWriter::append(&events_path).map_err(|e| io(&events_path, e))?,
            csv_path,
            jsonl_path,
        })
    }

    /// Current lengths.
    pub fn lengths(&self) -> std::io::Result<FileLengths> {
        Ok(FileLengths {
            csv: std::fs::metadata(&self.csv_path)?.len(),
            jsonl: std::fs::metadata(&self.jsonl_path)?.len(),
            events_file: self
                .events
                .path()
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            events: std::fs::metadata(self.events.path())?.len(),
        })
    }

    /// Writes one row to all three files.
    pub fn write(&mut self, row: &Row) -> std::io::Result<()> {
        let cells: Vec<String> = self
            .csv_columns
            .iter()
            .map(|&i| csv_cell(row.0[i]))
            .collect();
        writeln!(self.csv, "{}", cells.join(","))?;
        self.csv.flush()?;
        let mut obj = serde_json::Map::new();
        for (c, &v) in COLUMNS.iter().zip(&row.0) {
            let value = if v.is_finite() {
                serde_json::json!(v)
            } else {
                serde_json::Value::Null
            };
            obj.insert(c.to_string(), value);
        }
        writeln!(self.jsonl, "{}", serde_json::Value::Object(obj))?;
        self.jsonl.flush()?;
        let step = row.get("step") as u64;
        let scalars: Vec<(&str, f64)> = COLUMNS
            .iter()
            .zip(&row.0)
            .filter(|(c, _)| !matches!(**c, "step" | "iteration"))
            .map(|(c, &v)| (*c, v))
            .collect();
        self.events.scalars(step, &scalars)
    }
}

/// The event file's name as a checkpoint recorded it, if it is one file of the run folder
/// (`events.out.tfevents.*`, no separators, no `..`).
fn checked_events_name(name: &str) -> Result<&str, String> {
    let plain = name.starts_with("events.out.tfevents.")
        && !name.contains(['/', '\\'])
        && !name.chars().any(char::is_control)
        && name != "."
        && name != "..";
    if plain {
        Ok(name)
    } else {
        Err(format!(
            "the checkpoint names the event file {name:?}, which is not a file of the run folder"
        ))
    }
}

/// The [`COLUMNS`] indices of a metrics.csv header's names, or which name is unknown.
fn header_columns(header: &str) -> Result<Vec<usize>, String> {
    header
        .split(',')
        .map(|name| {
            COLUMNS.iter().position(|c| *c == name).ok_or_else(|| {
                format!(
                    "the header names a column `{}` this isorl does not write",
                    crate::output::printable(name)
                )
            })
        })
        .collect()
}

/// Reads `metrics.csv` back as rows (NaN for empty cells and for the columns of this isorl
/// that a file written by an older one lacks).
pub fn read_csv(path: &Path) -> Result<Vec<Row>, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let mut lines = text.lines();
    let header = lines
        .next()
        .ok_or_else(|| format!("{} is empty", path.display()))?;
    let columns = header_columns(header).map_err(|e| format!("{}: {e}", path.display()))?;
    lines
        .map(|l| {
            let cells: Vec<f64> = l
                .split(',')
                .map(|c| {
                    if c.is_empty() {
                        Ok(f64::NAN)
                    } else {
                        c.parse::<f64>()
                    }
                })
                .collect::<Result<_, _>>()
                .map_err(|e| format!("{}: {e} in row `{l}`", path.display()))?;
            if cells.len() != columns.len() {
                return Err(format!(
                    "{}: a row has {} cells, the header {}",
                    path.display(),
                    cells.len(),
                    columns.len()
                ));
            }
            let mut row = Row::empty();
            for (&i, v) in columns.iter().zip(cells) {
                row.0[i] = v;
            }
            Ok(row)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_episodes_reward_terms_are_its_sums_and_its_velocity_the_mean() {
        let episode = isorl_envs::EpisodeStats {
            env_index: 0,
            episode_return: 9.5,
            length: 10,
            info_sums: vec![
                ("reward_forward".into(), 12.0),
                ("reward_ctrl".into(), -2.5),
                ("x_velocity".into(), 30.0),
                ("x_position".into(), 7.0),
            ],
        };
        assert_eq!(
            episode_terms(&episode),
            [
                ("reward_forward", 12.0),
                ("reward_ctrl", -2.5),
                ("x_velocity", 3.0)
            ]
        );
        for (column, _) in EPISODE_TERMS {
            assert!(COLUMNS.contains(column), "{column}");
        }
    }

    #[test]
    fn the_readme_documents_every_column() {
        let readme =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../README.md"))
                .unwrap();
        for c in COLUMNS {
            assert!(
                readme.contains(&format!("`{c}`")),
                "README does not document metrics column `{c}`"
            );
        }
    }

    #[test]
    fn rows_go_to_csv_jsonl_and_events_alike_and_reopen_truncates() {
        let dir = tempfile::tempdir().unwrap();
        let mut sink = MetricsSink::create(dir.path()).unwrap();
        let mut row = Row::empty();
        row.set("step", 100.0);
        row.set("td_loss", 0.5);
        sink.write(&row).unwrap();
        let lengths = sink.lengths().unwrap();
        row.set("step", 200.0);
        sink.write(&row).unwrap();
        drop(sink);
        let rows = read_csv(&dir.path().join("metrics.csv")).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].get("td_loss"), 0.5);
        assert!(rows[0].get("eval_return").is_nan());
        let jsonl = std::fs::read_to_string(dir.path().join("metrics.jsonl")).unwrap();
        let first: serde_json::Value = serde_json::from_str(jsonl.lines().next().unwrap()).unwrap();
        assert_eq!(first["td_loss"], 0.5);
        assert!(first["eval_return"].is_null());
        assert_eq!(first.as_object().unwrap().len(), COLUMNS.len());

        let mut sink = MetricsSink::reopen(dir.path(), &lengths).unwrap();
        assert_eq!(read_csv(&dir.path().join("metrics.csv")).unwrap().len(), 1);
        row.set("step", 300.0);
        sink.write(&row).unwrap();
        let rows = read_csv(&dir.path().join("metrics.csv")).unwrap();
        assert_eq!(
            rows.iter().map(|r| r.get("step")).collect::<Vec<_>>(),
            vec![100.0, 300.0]
        );
        let events = std::fs::read(dir.path().join(&lengths.events_file)).unwrap();
        let steps: Vec<i64> = super::super::tensorboard::read_scalars(&events)
            .unwrap()
            .into_iter()
            .filter(|(_, t, _)| t == "td_loss")
            .map(|(s, _, _)| s)
            .collect();
        assert_eq!(steps, vec![100, 300]);
    }

    /// A metrics.csv written by an older isorl (fewer columns) is read by name and resumed
    /// with its own columns; a header naming a column this isorl does not know is refused.
    #[test]
    fn older_files_keep_their_columns_and_unknown_ones_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let mut sink = MetricsSink::create(dir.path()).unwrap();
        let lengths = sink.lengths().unwrap();
        drop(sink);
        let csv = dir.path().join("metrics.csv");
        let old_header = "step,td_loss,sps";
        std::fs::write(&csv, format!("{old_header}\n100,0.5,9\n")).unwrap();
        let lengths = FileLengths {
            csv: std::fs::metadata(&csv).unwrap().len(),
            ..lengths
        };
        sink = MetricsSink::reopen(dir.path(), &lengths).unwrap();
        let mut row = Row::empty();
        row.set("step", 200.0);
        row.set("td_loss", 0.25);
        row.set("dormant_encoder_channel_pct", 3.0);
        sink.write(&row).unwrap();
        let text = std::fs::read_to_string(&csv).unwrap();
        assert_eq!(text, format!("{old_header}\n100,0.5,9\n200,0.25,\n"));
        let rows = read_csv(&csv).unwrap();
        assert_eq!((rows[1].get("step"), rows[1].get("td_loss")), (200.0, 0.25));
        assert!(rows[1].get("dormant_encoder_channel_pct").is_nan());

        std::fs::write(&csv, "step,mystery\n1,2\n").unwrap();
        let err = read_csv(&csv).unwrap_err();
        assert!(err.contains("`mystery`"), "{err}");
        let lengths = FileLengths { csv: 17, ..lengths };
        let err = MetricsSink::reopen(dir.path(), &lengths).err().unwrap();
        assert!(err.contains("`mystery`"), "{err}");
    }
}
