//! Study files: a base run config plus the axes whose product is the set of runs.
//!
//! ```toml
//! description = "PQN ± SIGReg on the five gymnax MinAtar games"
//! source = "the paper's Table 2"          # what it mirrors
//! preset = "pqn-minatar"                  # or config = "base.toml" (relative to this file)
//! steps = 1_000_000                       # total_steps of every run (optional)
//! envs = ["Breakout-MinAtar", "SpaceInvaders-MinAtar"]
//! seeds = [1, 2, 3, 4, 5]
//! set = ["log.points=50"]                 # `--set` overrides of every run
//! baseline = "reg_coef=0"                 # the method the others are compared with
//!
//! [axes]                                  # product over these, multiplied into each method
//! reg_coef = [0.0, 0.2, 1.0]
//!
//! [[method]]                              # explicit methods (optional): a name and overrides
//! name = "laplace"
//! set = ["regularizer.target=laplace"]
//!
//! [normalize."Breakout-MinAtar"]          # optional: score = (x − random)/(reference − random)
//! random = 0.0
//! reference = 30.0
//!
//! [[best_of]]                             # optional, report only: per game, the better of
//! name = "sigreg-best"                    # these methods by seed-mean return AUC
//! of = ["reg_coef=0.2", "reg_coef=1"]
//! ```
//!
//! A method is one combination of the explicit methods (or a single unnamed one) and the axes
//! (named `key=value,key=value`, after the method's own name). A cell is (method, env, seed);
//! its run folder is `runs/<method>/<env>/s<seed>` in the study folder.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::train::config::{read_config_text, resolve, ConfigSource, Overrides, RunConfig};

/// A study as its TOML file says it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudySpec {
    /// One line on what the study asks.
    #[serde(default)]
    pub description: String,
    /// The paper's table or figure it mirrors.
    #[serde(default)]
    pub source: String,
    /// A shipped run preset as the base of every run…
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preset: Option<String>,
    /// …or a run config file (relative paths are relative to the study file).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config: Option<PathBuf>,
    /// Environment steps of every run; the base's when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steps: Option<u64>,
    /// The games (environment ids).
    pub envs: Vec<String>,
    /// The seeds.
    pub seeds: Vec<u64>,
    /// `key=value` overrides of every run, as `isorl train --set`.
    #[serde(default)]
    pub set: Vec<String>,
    /// The method the others are compared with.
    pub baseline: String,
    /// Product axes: a config key (dotted) and its values.
    #[serde(default)]
    pub axes: BTreeMap<String, Vec<toml::Value>>,
    /// Explicit methods.
    #[serde(default, rename = "method")]
    pub methods: Vec<MethodSpec>,
    /// Random and reference scores per env, for normalised aggregates.
    #[serde(default)]
    pub normalize: BTreeMap<String, Normalization>,
    /// Methods the report makes by picking, per game, the best of other methods (no runs of
    /// their own): the paper's choice of λ per game (tab:lambda_comparison).
    #[serde(default, rename = "best_of", skip_serializing_if = "Vec::is_empty")]
    pub best_of: Vec<BestOf>,
}

/// A report-only method: on each game, the runs of whichever of `of` has the highest seed-mean
/// return AUC there (ties go to the first listed), as the paper picks λ per game by AUC.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BestOf {
    pub name: String,
    pub of: Vec<String>,
}

/// One explicit method.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MethodSpec {
    pub name: String,
    #[serde(default)]
    pub set: Vec<String>,
}

/// Scores that map to 0 and 1.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalization {
    pub random: f64,
    pub reference: f64,
}

/// One method after expansion: its name and all its overrides.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Method {
    pub name: String,
    pub set: Vec<String>,
}

/// One run of the study.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    pub method: String,
    pub env: String,
    pub seed: u64,
    /// Every override of this run, study-wide ones first.
    pub set: Vec<String>,
}

impl Cell {
    /// The run folder, relative to the study folder.
    pub fn run_dir(&self) -> PathBuf {
        PathBuf::from("runs")
            .join(folder_name(&self.method))
            .join(folder_name(&self.env))
            .join(format!("s{}", self.seed))
    }

    /// The log of the process that ran it, relative to the study folder.
    pub fn log_path(&self) -> PathBuf {
        PathBuf::from("logs")
            .join(folder_name(&self.method))
            .join(folder_name(&self.env))
            .join(format!("s{}.log", self.seed))
    }

    /// Where a failure is recorded, relative to the study folder.
    pub fn failure_path(&self) -> PathBuf {
        self.log_path().with_extension("failed")
    }
}

/// A name safe as one path component.
fn folder_name(s: &str) -> String {
    let cleaned: String = s
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "=.,+-_".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect();
    if cleaned.is_empty() || cleaned.chars().all(|c| c == '.') {
        "_".into()
    } else {
        cleaned
    }
}

/// The studies shipped with isorl, by name.
pub const SHIPPED: [(&str, &str); 12] = [
    ("smoke", include_str!("../../studies/smoke.toml")),
    (
        "minatar-sigreg",
        include_str!("../../studies/minatar-sigreg.toml"),
    ),
    (
        "minatar-ablation",
        include_str!("../../studies/minatar-ablation.toml"),
    ),
    (
        "minatar-kron",
        include_str!("../../studies/minatar-kron.toml"),
    ),
    (
        "minatar-landscape",
        include_str!("../../studies/minatar-landscape.toml"),
    ),
    (
        "minatar-ppo-sigreg",
        include_str!("../../studies/minatar-ppo-sigreg.toml"),
    ),
    (
        "minatar-ppo-kron",
        include_str!("../../studies/minatar-ppo-kron.toml"),
    ),
    (
        "mujoco-sigreg",
        include_str!("../../studies/mujoco-sigreg.toml"),
    ),
    (
        "atari10-sigreg",
        include_str!("../../studies/atari10-sigreg.toml"),
    ),
    (
        "atari57-sigreg",
        include_str!("../../studies/atari57-sigreg.toml"),
    ),
    (
        "minatar-paper",
        include_str!("../../studies/minatar-paper.toml"),
    ),
    (
        "minatar-ppo-paper",
        include_str!("../../studies/minatar-ppo-paper.toml"),
    ),
];

/// Shipped study names, in help order.
pub fn shipped_names() -> Vec<&'static str> {
    SHIPPED.iter().map(|(n, _)| *n).collect()
}

/// Where a study was read from: a shipped name or a file (its folder anchors relative paths).
#[derive(Debug, Clone, PartialEq)]
pub struct LoadedStudy {
    /// The shipped name or the file's stem.
    pub name: String,
    pub spec: StudySpec,
    /// The folder relative `config` paths are resolved against.
    pub base_dir: PathBuf,
}

impl StudySpec {
    /// Parses a study file's text; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, String> {
        let spec: StudySpec = toml::from_str(text)
            .map_err(|e| crate::output::printable(&format!("study {origin}: {e}")))?;
        spec.check().map_err(|e| format!("study {origin}: {e}"))?;
        Ok(spec)
    }

    /// Consistency checks; each message names the key.
    pub fn check(&self) -> Result<(), String> {
        match (&self.preset, &self.config) {
            (None, None) => {
                return Err(
                    "say what every run starts from: preset = \"NAME\" or config = \"FILE\"".into(),
                )
            }
            (Some(_), Some(_)) => return Err("give preset or config, not both".into()),
            _ => {}
        }
        if self.envs.is_empty() {
            return Err("envs: list at least one environment".into());
        }
        if self.seeds.is_empty() {
            return Err("seeds: list at least one seed".into());
        }
        if self.steps == Some(0) {
            return Err("steps: must be at least 1".into());
        }
        for (key, values) in &self.axes {
            if values.is_empty() {
                return Err(format!("axes.{key}: give at least one value"));
            }
            if matches!(key.as_str(), "env" | "seed" | "total_steps") {
                return Err(format!(
                    "axes.{key}: use the study's `envs`, `seeds` or `steps` instead"
                ));
            }
        }
        let methods = self.methods();
        let mut names: Vec<&str> = methods.iter().map(|m| m.name.as_str()).collect();
        names.sort_unstable();
        if let Some(w) = names.windows(2).find(|w| w[0] == w[1]) {
            return Err(format!("two methods are named '{}'", w[0]));
        }
        if !methods.iter().any(|m| m.name == self.baseline) {
            return Err(format!(
                "baseline '{}' is not one of the methods: {}",
                self.baseline,
                methods
                    .iter()
                    .map(|m| m.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
        }
        for b in &self.best_of {
            if names.binary_search(&b.name.as_str()).is_ok()
                || self.best_of.iter().filter(|o| o.name == b.name).count() > 1
            {
                return Err(format!("best_of '{}': the name is taken", b.name));
            }
            if b.of.len() < 2 {
                return Err(format!(
                    "best_of '{}': give at least two methods in `of`",
                    b.name
                ));
            }
            if let Some(m) =
                b.of.iter()
                    .find(|m| names.binary_search(&m.as_str()).is_err())
            {
                return Err(format!(
                    "best_of '{}': '{m}' is not one of the methods: {}",
                    b.name,
                    names.join(", ")
                ));
            }
        }
        for (env, n) in &self.normalize {
            if !(n.random.is_finite() && n.reference.is_finite() && n.reference != n.random) {
                return Err(format!(
                    "normalize.\"{env}\": random and reference must be finite and differ"
                ));
            }
        }
        Ok(())
    }

    /// The methods: each explicit method (or one unnamed) times each combination of the axes,
    /// named `<method>-<key=value,…>` (`<key=value,…>` for the unnamed one, `base` when there
    /// is neither).
    pub fn methods(&self) -> Vec<Method> {
        let explicit: Vec<MethodSpec> = if self.methods.is_empty() {
            vec![MethodSpec {
                name: String::new(),
                set: Vec::new(),
            }]
        } else {
            self.methods.clone()
        };
        // (name part, `--set` text) of each axis value of each combination.
        let mut combos: Vec<Vec<(String, String)>> = vec![Vec::new()];
        for (key, values) in &self.axes {
            combos = combos
                .iter()
                .flat_map(|parts| {
                    values.iter().map(move |v| {
                        let mut p = parts.clone();
                        p.push((
                            format!("{key}={}", value_name(v)),
                            format!("{key}={}", value_text(v)),
                        ));
                        p
                    })
                })
                .collect();
        }
        let mut out = Vec::with_capacity(explicit.len() * combos.len());
        for m in &explicit {
            for parts in &combos {
                let named: Vec<&str> = parts.iter().map(|p| p.0.as_str()).collect();
                let name = match (m.name.is_empty(), parts.is_empty()) {
                    (true, true) => "base".to_string(),
                    (true, false) => named.join(","),
                    (false, true) => m.name.clone(),
                    (false, false) => format!("{}-{}", m.name, named.join(",")),
                };
                let mut set = m.set.clone();
                set.extend(parts.iter().map(|p| p.1.clone()));
                out.push(Method { name, set });
            }
        }
        out
    }

    /// The environment ids, Atari set names (`atari10`, `atari57`) expanded to their games.
    pub fn env_ids(&self) -> Vec<String> {
        self.envs
            .iter()
            .flat_map(|e| isorl_envs::atari::game_set(e).unwrap_or_else(|| vec![e.clone()]))
            .collect()
    }

    /// Every cell, method-major, then env, then seed.
    pub fn cells(&self) -> Vec<Cell> {
        let mut cells = Vec::new();
        let envs = self.env_ids();
        for m in self.methods() {
            for env in &envs {
                for &seed in &self.seeds {
                    let mut set = self.set.clone();
                    set.extend(m.set.iter().cloned());
                    cells.push(Cell {
                        method: m.name.clone(),
                        env: env.clone(),
                        seed,
                        set,
                    });
                }
            }
        }
        cells
    }

    /// The run config of `cell`; `base_dir` anchors a relative `config` path.
    pub fn run_config(&self, cell: &Cell, base_dir: &Path) -> Result<RunConfig, String> {
        let path;
        let source = match (&self.preset, &self.config) {
            (Some(p), _) => ConfigSource::Preset(p),
            (None, Some(c)) => {
                path = if c.is_absolute() {
                    c.clone()
                } else {
                    base_dir.join(c)
                };
                ConfigSource::File(&path)
            }
            (None, None) => return Err("the study names no preset or config".into()),
        };
        let overrides = Overrides {
            env: Some(cell.env.clone()),
            seed: Some(cell.seed),
            steps: self.steps,
            sigreg: None,
            set: cell.set.clone(),
        };
        resolve(source, &overrides)
            .map_err(|e| format!("{} {} seed {}: {e}", cell.method, cell.env, cell.seed))
    }

    /// The normalised score of `x` on `env`: `(x − random)/(reference − random)` where the
    /// study gives them, the Atari human-normalised score on Atari games, `x` otherwise.
    pub fn normalize(&self, env: &str, x: f64) -> f64 {
        if let Some(n) = self.normalize.get(env) {
            return (x - n.random) / (n.reference - n.random);
        }
        match isorl_envs::atari::game_of_id(env) {
            Some(g) => g.human_normalized(x),
            None => x,
        }
    }

    /// Whether scores are normalised on every env of the study.
    pub fn normalized_everywhere(&self) -> bool {
        self.env_ids()
            .iter()
            .all(|e| self.normalize.contains_key(e) || isorl_envs::atari::game_of_id(e).is_some())
    }
}

/// A value as a method name shows it: strings bare, numbers in their shortest form (`0`,
/// `0.2`, `1e-5`).
fn value_name(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        toml::Value::Float(f) => format!("{f}"),
        other => other.to_string(),
    }
}

/// `--set` text of a TOML value: strings bare, the rest as TOML writes them.
fn value_text(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// Reads a study: a shipped name, a TOML file, or a study folder (its `study.toml`).
pub fn load(which: &str) -> Result<LoadedStudy, String> {
    if let Some((name, text)) = SHIPPED.iter().find(|(n, _)| *n == which) {
        return Ok(LoadedStudy {
            name: name.to_string(),
            spec: StudySpec::parse(text, &format!("'{name}'"))?,
            base_dir: PathBuf::from("."),
        });
    }
    let path = PathBuf::from(which);
    let file = if path.is_dir() {
        path.join(STUDY_FILE)
    } else {
        path.clone()
    };
    if !file.exists() {
        return Err(format!(
            "no study '{which}': not a shipped study ({}), a study file or a study folder",
            shipped_names().join(", ")
        ));
    }
    let text = read_config_text(&file)?;
    let (spec, name) = if path.is_dir() {
        let saved: SavedStudy = toml::from_str(&text)
            .map_err(|e| crate::output::printable(&format!("{}: {e}", file.display())))?;
        saved.spec.check()?;
        (saved.spec, saved.name)
    } else {
        let name = file
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "study".into());
        (
            StudySpec::parse(&text, &format!("file {}", file.display()))?,
            name,
        )
    };
    // A study folder's saved spec holds absolute config paths, or paths inside the folder (see
    // [`LoadedStudy::to_saved`]).
    let base_dir = if path.is_dir() {
        path.clone()
    } else {
        file.parent().map(Path::to_path_buf).unwrap_or_default()
    };
    Ok(LoadedStudy {
        name,
        spec,
        base_dir,
    })
}

/// The study file a study folder keeps (the spec that ran, its name, its base folder).
pub const STUDY_FILE: &str = "study.toml";

/// What `study.toml` in a study folder holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SavedStudy {
    pub name: String,
    #[serde(flatten)]
    pub spec: StudySpec,
}

impl LoadedStudy {
    /// The spec to save in the study folder `out`: a relative `config` path made absolute,
    /// unless it is resolved against `out` itself (a study folder that carries its base config,
    /// as an exported one does, stays movable).
    pub fn to_saved(&self, out: &Path) -> SavedStudy {
        let mut spec = self.spec.clone();
        let same_folder = match (
            std::fs::canonicalize(&self.base_dir),
            std::fs::canonicalize(out),
        ) {
            (Ok(a), Ok(b)) => a == b,
            _ => false,
        };
        if let Some(c) = &spec.config {
            if c.is_relative() && !same_folder {
                let joined = self.base_dir.join(c);
                spec.config = Some(std::fs::canonicalize(&joined).unwrap_or(joined));
            }
        }
        SavedStudy {
            name: self.name.clone(),
            spec,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_shipped_study_parses_and_names_its_baseline() {
        for (name, text) in SHIPPED {
            let spec = StudySpec::parse(text, name).unwrap();
            assert!(!spec.source.is_empty(), "{name} cites no source");
            let cells = spec.cells();
            assert_eq!(
                cells.len(),
                spec.methods().len() * spec.env_ids().len() * spec.seeds.len(),
                "{name}"
            );
            // Every method's overrides resolve to a valid run config (one cell each).
            let mut seen = std::collections::HashSet::new();
            for cell in cells.iter().filter(|c| seen.insert(c.method.clone())) {
                spec.run_config(cell, Path::new("."))
                    .unwrap_or_else(|e| panic!("{name}, method {}: {e}", cell.method));
            }
        }
    }

    #[test]
    fn axes_multiply_the_methods_and_name_them_by_value() {
        let spec = StudySpec::parse(
            r#"
            preset = "pqn-cartpole"
            envs = ["CartPole-v1"]
            seeds = [1, 2]
            baseline = "reg_coef=0"
            [axes]
            reg_coef = [0, 0.5]
            "regularizer.target" = ["gaussian", "laplace"]
            "#,
            "test",
        );
        // `baseline = "reg_coef=0"` is not a full method name once two axes multiply.
        assert!(spec.unwrap_err().contains("baseline 'reg_coef=0'"));
        let spec = StudySpec::parse(
            r#"
            preset = "pqn-cartpole"
            envs = ["CartPole-v1"]
            seeds = [1, 2]
            baseline = "plain-reg_coef=0"
            [axes]
            reg_coef = [0, 0.5]
            [[method]]
            name = "plain"
            [[method]]
            name = "wide"
            set = ["network.width=256"]
            "#,
            "test",
        )
        .unwrap();
        let names: Vec<String> = spec.methods().into_iter().map(|m| m.name).collect();
        assert_eq!(
            names,
            [
                "plain-reg_coef=0",
                "plain-reg_coef=0.5",
                "wide-reg_coef=0",
                "wide-reg_coef=0.5"
            ]
        );
        let cells = spec.cells();
        assert_eq!(cells.len(), 8);
        let c = &cells[7];
        assert_eq!((c.method.as_str(), c.seed), ("wide-reg_coef=0.5", 2));
        assert_eq!(c.set, ["network.width=256", "reg_coef=0.5"]);
        let config = spec.run_config(c, Path::new(".")).unwrap();
        assert_eq!(
            (config.reg_coef, config.network.width, config.seed),
            (0.5, 256, 2)
        );
        assert_eq!(
            c.run_dir(),
            PathBuf::from("runs/wide-reg_coef=0.5/CartPole-v1/s2")
        );
    }

    #[test]
    fn bad_studies_are_refused_naming_the_key() {
        let base = "preset = \"pqn-cartpole\"\nenvs = [\"CartPole-v1\"]\nseeds = [1]\nbaseline = \"base\"\n";
        assert!(StudySpec::parse(base, "t").is_ok());
        let bad = |extra: &str, want: &str| {
            let e = StudySpec::parse(&format!("{base}{extra}"), "t").unwrap_err();
            assert!(e.contains(want), "{e}");
        };
        bad("sedes = [1]\n", "sedes");
        bad("[axes]\nseed = [1, 2]\n", "axes.seed");
        bad("[axes]\nreg_coef = []\n", "axes.reg_coef");
        bad(
            "[normalize.x]\nrandom = 1.0\nreference = 1.0\n",
            "normalize.\"x\"",
        );
        let e = StudySpec::parse("envs = [\"a\"]\nseeds = [1]\nbaseline = \"base\"\n", "t")
            .unwrap_err();
        assert!(e.contains("preset"), "{e}");
    }

    #[test]
    fn folder_names_keep_method_names_readable_and_safe() {
        assert_eq!(folder_name("reg_coef=0.2"), "reg_coef=0.2");
        assert_eq!(folder_name("a/b c"), "a_b_c");
        assert_eq!(folder_name(".."), "_");
        assert_eq!(folder_name("ALE/Pong-v5"), "ALE_Pong-v5");
    }
}
