//! Run configs: typed, documented TOML whose defaults are the paper's, the shipped presets,
//! and command-line overrides. A config is checked completely before a run starts.
//!
//! Resolution order: preset or file → `--env` / `--seed` / `--steps` / `--sigreg` →
//! `--set key=value` (dotted keys, TOML values) → typed config (unknown keys and wrong types
//! are errors naming the key and the allowed ones) → checks of ranges and sizes.

use std::path::Path;

use isorl_agents::{NetworkConfig, PpoConfig, PqnConfig};
use isorl_envs::atari::AtariOptions;
use isorl_geometry::{GeometryError, Regularizer};
use serde::{Deserialize, Serialize};

use crate::device::BackendChoice;
use crate::output::printable;

/// The shipped presets: name, TOML text. Each file comments its sources.
pub const PRESETS: &[(&str, &str)] = &[
    (
        "pqn-cartpole",
        include_str!("../../presets/pqn-cartpole.toml"),
    ),
    (
        "pqn-minatar",
        include_str!("../../presets/pqn-minatar.toml"),
    ),
    (
        "pqn-minatar-paper",
        include_str!("../../presets/pqn-minatar-paper.toml"),
    ),
    ("pqn-atari", include_str!("../../presets/pqn-atari.toml")),
    (
        "ppo-cartpole",
        include_str!("../../presets/ppo-cartpole.toml"),
    ),
    (
        "ppo-minatar",
        include_str!("../../presets/ppo-minatar.toml"),
    ),
    (
        "ppo-minatar-gymnax-blines",
        include_str!("../../presets/ppo-minatar-gymnax-blines.toml"),
    ),
    (
        "ppo-minatar-paper",
        include_str!("../../presets/ppo-minatar-paper.toml"),
    ),
    ("ppo-atari", include_str!("../../presets/ppo-atari.toml")),
    (
        "ppo-pendulum",
        include_str!("../../presets/ppo-pendulum.toml"),
    ),
    (
        "ppo-locomotion",
        include_str!("../../presets/ppo-locomotion.toml"),
    ),
    ("ppo-mujoco", include_str!("../../presets/ppo-mujoco.toml")),
];

/// Upper bounds on the sizes a config asks for: far above any real run, low enough that a
/// typo fails with a message instead of an allocation abort.
pub mod limits {
    /// `network.width`.
    pub const WIDTH: usize = 65_536;
    /// `network.layers`.
    pub const LAYERS: usize = 1_024;
    /// `network.conv_channels`.
    pub const CONV_CHANNELS: usize = 4_096;
    /// Bytes of the trunk's weights, gradients and optimizer moments, and of one rollout's
    /// activations (16 GiB).
    pub const NETWORK_BYTES: f64 = 16.0 * 1024.0 * 1024.0 * 1024.0;
    /// `*.num_envs`.
    pub const ENVS: usize = 65_536;
    /// `num_envs × num_steps`.
    pub const ROLLOUT: usize = 1 << 24;
    /// `log.eval_episodes`, `log.final_eval_episodes` (one environment each).
    pub const EPISODES: usize = 10_000;
    /// `log.diagnostic_samples`.
    pub const DIAGNOSTIC_SAMPLES: usize = 1 << 20;
    /// `log.points`.
    pub const LOG_POINTS: usize = 1_000_000;
    /// `checkpoint.keep`.
    pub const KEEP: usize = 10_000;
    /// Bytes of a config file.
    pub const CONFIG_BYTES: u64 = 1 << 20;
}

/// `1.5 GiB`, `4.0 TiB`: a size for messages.
pub fn human_bytes(bytes: f64) -> String {
    let units = ["B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"];
    let mut v = bytes;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < units.len() {
        v /= 1024.0;
        u += 1;
    }
    format!("{v:.1} {}", units[u])
}

/// Reads a config file of at most [`limits::CONFIG_BYTES`] (a device or a huge file is
/// refused instead of read until memory runs out).
pub fn read_config_text(path: &Path) -> Result<String, String> {
    use std::io::Read;
    let file = std::fs::File::open(path)
        .map_err(|e| format!("cannot read config file {}: {e}", path.display()))?;
    let mut bytes = Vec::new();
    file.take(limits::CONFIG_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| format!("cannot read config file {}: {e}", path.display()))?;
    if bytes.len() as u64 > limits::CONFIG_BYTES {
        return Err(format!(
            "config file {} is larger than {}; a run config is a small TOML file",
            path.display(),
            human_bytes(limits::CONFIG_BYTES as f64)
        ));
    }
    String::from_utf8(bytes)
        .map_err(|_| format!("config file {} is not UTF-8 text", path.display()))
}

/// Which agent a run trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AgentKind {
    /// PQN (the `[pqn]` table).
    Pqn,
    /// PPO (the `[ppo]` table).
    Ppo,
}

/// Logging and evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogConfig {
    /// Log points over the run, evenly spaced in iterations (docs/algorithms.md §3: ~50).
    pub points: usize,
    /// Greedy evaluation episodes at each log point (0 turns evaluation off), on separate
    /// environments, one episode each.
    pub eval_episodes: usize,
    /// Greedy evaluation episodes after training, for `final_eval_return`.
    pub final_eval_episodes: usize,
    /// Evaluation episodes longer than this are cut (a greedy policy can stall forever).
    pub eval_max_steps: usize,
    /// Transitions of the current rollout the diagnostics are computed on (docs/algorithms.md §3:
    /// 128).
    pub diagnostic_samples: usize,
    /// Measure the task loss's Hessian (the `hessian_*` columns, docs/algorithms.md §9) at every
    /// this many log points, before and after that iteration's update; 0: never (it costs
    /// about a thousand Hessian-vector products a measurement).
    #[serde(skip_serializing_if = "is_zero")]
    pub hessian_every: usize,
    /// The parameter group the Hessian is taken over: `encoder`, `trunk`, `head` or `all`.
    #[serde(skip_serializing_if = "is_all")]
    pub hessian_group: String,
    /// Power iterations (λ_max) and inverse iterations (λ_min) of a measurement.
    #[serde(skip_serializing_if = "is_twenty")]
    pub hessian_power_iters: usize,
    /// Conjugate-gradient steps per inverse-iteration solve (at most).
    #[serde(skip_serializing_if = "is_fifty")]
    pub hessian_cg_iters: usize,
    /// Rademacher probes of the trace estimate.
    #[serde(skip_serializing_if = "is_fifty")]
    pub hessian_probes: usize,
    /// Render one greedy episode into `videos/step-<steps>.gif` at every this many log points
    /// (CleanRL's `--capture-video`); 0: never. Every environment with a picture. Rendering reads
    /// a separate episode and changes nothing in training.
    #[serde(skip_serializing_if = "is_zero")]
    pub video_every: usize,
}

// Left out of saved configs while default, so run folders written before these keys existed
// still read the same (a study resumes their cells).
fn is_zero(v: &usize) -> bool {
    *v == 0
}
fn is_all(v: &str) -> bool {
    v == "all"
}
fn is_twenty(v: &usize) -> bool {
    *v == 20
}
fn is_fifty(v: &usize) -> bool {
    *v == 50
}

impl LogConfig {
    /// The landscape request of `log.hessian_*`, or the error naming the bad key.
    pub fn landscape_request(&self) -> Result<isorl_agents::agent::LandscapeRequest, String> {
        use isorl_agents::landscape::{HessianSettings, ParamGroup};
        let group = ParamGroup::parse(&self.hessian_group)
            .map_err(|e| format!("log.hessian_group: {e}"))?;
        for (key, v) in [
            ("log.hessian_power_iters", self.hessian_power_iters),
            ("log.hessian_cg_iters", self.hessian_cg_iters),
            ("log.hessian_probes", self.hessian_probes),
        ] {
            if v == 0 || v > 10_000 {
                return Err(format!("{key}: {v} must be between 1 and 10000"));
            }
        }
        Ok(isorl_agents::agent::LandscapeRequest {
            group,
            settings: HessianSettings {
                power_iters: self.hessian_power_iters,
                cg_iters: self.hessian_cg_iters,
                trace_probes: self.hessian_probes,
                ..HessianSettings::default()
            },
        })
    }
}

impl Default for LogConfig {
    fn default() -> Self {
        Self {
            points: 50,
            eval_episodes: 10,
            final_eval_episodes: 20,
            eval_max_steps: 27_000,
            diagnostic_samples: 128,
            hessian_every: 0,
            hessian_group: "all".into(),
            hessian_power_iters: 20,
            hessian_cg_iters: 50,
            hessian_probes: 50,
            video_every: 0,
        }
    }
}

/// Checkpointing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CheckpointConfig {
    /// Write a checkpoint every this many iterations (0: ten per run), and always at the end.
    pub every_iterations: u64,
    /// Checkpoints kept (the newest); older ones are deleted.
    pub keep: usize,
}

impl Default for CheckpointConfig {
    fn default() -> Self {
        Self {
            every_iterations: 0,
            keep: 2,
        }
    }
}

/// One training run, everything needed to rerun it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Short name, used for the default run folder (the preset's name or the file's stem).
    pub name: String,
    /// Which agent.
    pub agent: AgentKind,
    /// Environment id (`isorl envs list`).
    pub env: String,
    /// Seed of everything: network init, exploration, minibatches, environments.
    pub seed: u64,
    /// Agent steps to train for: transitions over all environments, each one `step` of one
    /// environment. On Atari an agent step is 4 emulator frames (frame skip 4), so 10M steps
    /// are 40M frames, as the paper's `total_timesteps`.
    pub total_steps: u64,
    /// Compute backend: `flex` (CPU, default), `cuda`, `wgpu` (when compiled in).
    pub backend: String,
    /// λ_sig: weight of the regularizer in the loss; 0 is the baseline.
    pub reg_coef: f64,
    /// The regularizer (`kind = "sigreg"` by default; see `isorl_geometry::Regularizer`).
    pub regularizer: Regularizer,
    /// The network.
    pub network: NetworkConfig,
    /// PQN's hyper-parameters (`agent = "pqn"`).
    pub pqn: PqnConfig,
    /// PPO's hyper-parameters (`agent = "ppo"`).
    pub ppo: PpoConfig,
    /// Atari preprocessing (`env = "<Game>-v5"`): envpool's defaults, the training-side
    /// switches on; evaluation turns `episodic_life` and `reward_clip` off.
    pub atari: AtariOptions,
    /// Logging and evaluation.
    pub log: LogConfig,
    /// Checkpointing.
    pub checkpoint: CheckpointConfig,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            name: "run".into(),
            agent: AgentKind::Pqn,
            env: "CartPole-v1".into(),
            seed: 1,
            total_steps: 500_000,
            backend: "flex".into(),
            reg_coef: 1.0,
            regularizer: Regularizer::default(),
            network: NetworkConfig::default(),
            pqn: PqnConfig::default(),
            ppo: PpoConfig::default(),
            atari: AtariOptions::default(),
            log: LogConfig::default(),
            checkpoint: CheckpointConfig::default(),
        }
    }
}

/// Where a config's base comes from.
#[derive(Debug, Clone)]
pub enum ConfigSource<'a> {
    /// A shipped preset by name.
    Preset(&'a str),
    /// A TOML file.
    File(&'a Path),
}

/// Command-line changes on top of the base.
#[derive(Debug, Clone, Default)]
pub struct Overrides {
    /// `--env`.
    pub env: Option<String>,
    /// `--seed`.
    pub seed: Option<u64>,
    /// `--steps`.
    pub steps: Option<u64>,
    /// `--sigreg λ`: the regularizer's coefficient.
    pub sigreg: Option<f64>,
    /// `--set key=value`, in order.
    pub set: Vec<String>,
}

/// The names of the presets, for messages.
pub fn preset_names() -> Vec<&'static str> {
    PRESETS.iter().map(|(n, _)| *n).collect()
}

fn preset_text(name: &str) -> Result<&'static str, String> {
    PRESETS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, t)| *t)
        .ok_or_else(|| {
            format!(
                "unknown preset '{name}'; the presets are: {}",
                preset_names().join(", ")
            )
        })
}

/// Resolves a config from its source and overrides, and checks it.
pub fn resolve(source: ConfigSource<'_>, overrides: &Overrides) -> Result<RunConfig, String> {
    let (origin, text, default_name) = match source {
        ConfigSource::Preset(name) => (
            format!("preset '{name}'"),
            preset_text(name)?.to_string(),
            name.to_string(),
        ),
        ConfigSource::File(path) => {
            let text = read_config_text(path)?;
            let stem = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "run".into());
            (format!("config file {}", path.display()), text, stem)
        }
    };
    let mut table: toml::Table =
        toml::from_str(&text).map_err(|e| printable(&format!("{origin}: {e}")))?;
    table
        .entry("name")
        .or_insert_with(|| toml::Value::String(default_name));
    if let Some(env) = &overrides.env {
        table.insert("env".into(), toml::Value::String(env.clone()));
    }
    if let Some(seed) = overrides.seed {
        table.insert("seed".into(), toml::Value::Integer(seed as i64));
    }
    if let Some(steps) = overrides.steps {
        table.insert("total_steps".into(), toml::Value::Integer(steps as i64));
    }
    if let Some(coef) = overrides.sigreg {
        table.insert("reg_coef".into(), toml::Value::Float(coef));
    }
    for assignment in &overrides.set {
        apply_set(&mut table, assignment)?;
    }
    let with = if overrides.set.is_empty() {
        origin.clone()
    } else {
        format!("{origin} with --set {}", overrides.set.join(", "))
    };
    // Through text, so toml's errors point at the line with the bad key.
    let text = toml::to_string(&table).map_err(|e| format!("{with}: {e}"))?;
    let config: RunConfig =
        toml::from_str(&text).map_err(|e| printable(&format!("{with}: {e}")))?;
    config.check()?;
    Ok(config)
}

/// Reads a run folder's resolved `config.toml`.
pub fn load_resolved(path: &Path) -> Result<RunConfig, String> {
    let text = read_config_text(path)?;
    let config: RunConfig =
        toml::from_str(&text).map_err(|e| printable(&format!("{}: {e}", path.display())))?;
    config.check()?;
    Ok(config)
}

/// Applies one `key=value` (dotted key, TOML value; a bare word is a string).
fn apply_set(table: &mut toml::Table, assignment: &str) -> Result<(), String> {
    let (key, raw) = assignment
        .split_once('=')
        .ok_or_else(|| format!("--set {assignment}: expected key=value, e.g. pqn.lr=3e-4"))?;
    let key = key.trim();
    let raw = raw.trim();
    if key.is_empty() || key.split('.').any(str::is_empty) {
        return Err(format!(
            "--set {assignment}: the key is empty or has an empty part"
        ));
    }
    let value = toml::from_str::<toml::Table>(&format!("v = {raw}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()));
    let parts: Vec<&str> = key.split('.').collect();
    let mut at = table;
    for (i, part) in parts[..parts.len() - 1].iter().enumerate() {
        let entry = at
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        at = entry.as_table_mut().ok_or_else(|| {
            format!(
                "--set {assignment}: `{}` is a value, not a table",
                parts[..=i].join(".")
            )
        })?;
    }
    at.insert(parts[parts.len() - 1].to_string(), value);
    Ok(())
}

impl RunConfig {
    /// Range and consistency checks beyond types; each message names the key.
    pub fn check(&self) -> Result<(), String> {
        self.backend
            .parse::<BackendChoice>()
            .map_err(|e| format!("backend: {e}"))?;
        if self.total_steps == 0 {
            return Err("total_steps: must be at least 1".into());
        }
        if !(self.reg_coef >= 0.0 && self.reg_coef.is_finite()) {
            return Err(format!("reg_coef: {} must be a number ≥ 0", self.reg_coef));
        }
        if self.log.points == 0 {
            return Err("log.points: must be at least 1".into());
        }
        self.log.landscape_request()?;
        if self.log.video_every > 0 {
            crate::video::Painter::for_env(&self.env)
                .map_err(|e| format!("log.video_every: {e}"))?;
        }
        if self.log.eval_max_steps == 0 {
            return Err("log.eval_max_steps: must be at least 1".into());
        }
        if self.log.diagnostic_samples < 2 {
            return Err("log.diagnostic_samples: must be at least 2".into());
        }
        if self.checkpoint.keep == 0 {
            return Err("checkpoint.keep: must be at least 1".into());
        }
        if self.name.is_empty() || self.name.contains(['/', '\\']) {
            return Err(format!(
                "name: '{}' must be a non-empty file name",
                self.name
            ));
        }
        match self.agent {
            AgentKind::Pqn => self.pqn.check().map_err(|e| e.to_string())?,
            AgentKind::Ppo => self.ppo.check().map_err(|e| e.to_string())?,
        }
        self.check_sizes()?;
        self.check_regularizer()?;
        if self.is_atari() {
            self.atari.validate()?;
        }
        Ok(())
    }

    /// Sizes a run allocates from: each non-zero, bounded, and what it would cost named.
    fn check_sizes(&self) -> Result<(), String> {
        let n = &self.network;
        for (key, value, max) in [
            ("network.width", n.width, limits::WIDTH),
            ("network.layers", n.layers, limits::LAYERS),
            ("network.blocks", n.blocks, limits::LAYERS),
            (
                "network.conv_channels",
                n.conv_channels,
                limits::CONV_CHANNELS,
            ),
            (
                "log.eval_episodes",
                self.log.eval_episodes,
                limits::EPISODES,
            ),
            (
                "log.final_eval_episodes",
                self.log.final_eval_episodes,
                limits::EPISODES,
            ),
            (
                "log.diagnostic_samples",
                self.log.diagnostic_samples,
                limits::DIAGNOSTIC_SAMPLES,
            ),
            ("log.points", self.log.points, limits::LOG_POINTS),
            ("checkpoint.keep", self.checkpoint.keep, limits::KEEP),
        ] {
            if value > max {
                return Err(format!("{key}: {value} is above the limit of {max}"));
            }
        }
        for (key, value) in [
            ("network.width", n.width),
            ("network.layers", n.layers),
            ("network.conv_channels", n.conv_channels),
        ] {
            if value == 0 {
                return Err(format!("{key}: must be at least 1"));
            }
        }
        for (key, value) in [
            ("network.input_scale", n.input_scale),
            ("network.grid_scale", n.grid_scale),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(format!("{key}: {value} must be a positive number"));
            }
        }
        if !(n.bias_init_max.is_finite() && n.bias_init_max >= 0.0) {
            return Err(format!(
                "network.bias_init_max: {} must be a number ≥ 0",
                n.bias_init_max
            ));
        }
        // The trunk's weights with their gradient and two optimizer moments.
        let trunk_bytes = (n.layers as f64) * (n.width as f64).powi(2) * 4.0 * 4.0;
        if trunk_bytes > limits::NETWORK_BYTES {
            return Err(format!(
                "network.width {} with network.layers {} needs {} for the trunk's weights, \
                 gradients and optimizer moments; the limit is {}",
                n.width,
                n.layers,
                human_bytes(trunk_bytes),
                human_bytes(limits::NETWORK_BYTES)
            ));
        }
        let (key, envs, steps) = match self.agent {
            AgentKind::Pqn => ("pqn", self.pqn.num_envs, self.pqn.num_steps),
            AgentKind::Ppo => ("ppo", self.ppo.num_envs, self.ppo.num_steps),
        };
        if envs > limits::ENVS {
            return Err(format!(
                "{key}.num_envs: {envs} is above the limit of {}",
                limits::ENVS
            ));
        }
        // Activations of one rollout as a batch through the trunk.
        let rollout = envs as f64 * steps as f64;
        let activation_bytes = rollout * n.width as f64 * 4.0;
        if rollout > limits::ROLLOUT as f64 || activation_bytes > limits::NETWORK_BYTES {
            return Err(format!(
                "{key}.num_envs × {key}.num_steps = {rollout} transitions of width {} need {} \
                 per rollout; the limits are {} transitions and {}",
                n.width,
                human_bytes(activation_bytes),
                limits::ROLLOUT,
                human_bytes(limits::NETWORK_BYTES)
            ));
        }
        Ok(())
    }

    /// The regularizer's own parameters, before any work.
    fn check_regularizer(&self) -> Result<(), String> {
        let finite_nonneg = |key: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(format!(
                    "regularizer.{key}: {v} must be a finite number ≥ 0"
                ))
            }
        };
        match &self.regularizer {
            Regularizer::None => {}
            Regularizer::SigReg(c) => {
                c.build(0).map_err(|e| match e {
                    GeometryError::InvalidParameter { name, reason } => {
                        format!("regularizer.{name}: {reason}")
                    }
                    e => format!("regularizer: {e}"),
                })?;
            }
            Regularizer::CovarianceWhitening(c) => {
                finite_nonneg("variance_weight", c.variance_weight)?;
                finite_nonneg("covariance_weight", c.covariance_weight)?;
                if !(c.eps.is_finite() && c.eps > 0.0) {
                    return Err(format!(
                        "regularizer.eps: {} must be a positive number",
                        c.eps
                    ));
                }
            }
            Regularizer::EmbeddingNorm(c) => {
                if let Some(t) = c.target {
                    finite_nonneg("target", t)?;
                }
            }
            Regularizer::Parseval(c) => finite_nonneg("scale", c.scale)?,
            Regularizer::SimplicialEmbedding(c) => {
                c.check(self.network.width)
                    .map_err(|e| format!("regularizer: {e}"))?;
            }
        }
        Ok(())
    }

    /// Parallel environments of the run's agent.
    pub fn num_envs(&self) -> usize {
        match self.agent {
            AgentKind::Pqn => self.pqn.num_envs,
            AgentKind::Ppo => self.ppo.num_envs,
        }
    }

    /// Whether the env is an Atari game (`<Game>-v5`).
    pub fn is_atari(&self) -> bool {
        isorl_envs::atari::games::looks_atari(&self.env)
    }

    /// The resolved config as TOML (what `config.toml` in a run folder holds), without the
    /// table of the agent it does not train, and without `[atari]` for other envs.
    pub fn to_toml(&self) -> String {
        let mut table = toml::Table::try_from(self).expect("a run config serializes");
        table.remove(match self.agent {
            AgentKind::Pqn => "ppo",
            AgentKind::Ppo => "pqn",
        });
        if !self.is_atari() {
            table.remove("atari");
        }
        toml::to_string(&table).expect("a run config serializes")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_resolves_and_round_trips_through_its_toml() {
        for name in preset_names() {
            let c = resolve(ConfigSource::Preset(name), &Overrides::default()).unwrap();
            assert_eq!(c.name, name);
            let again: RunConfig = toml::from_str(&c.to_toml()).unwrap();
            assert_eq!(again, c, "{name}");
        }
    }

    #[test]
    fn presets_carry_the_spec_values() {
        let c = resolve(ConfigSource::Preset("pqn-cartpole"), &Overrides::default()).unwrap();
        assert_eq!(
            (
                c.pqn.num_envs,
                c.pqn.num_steps,
                c.pqn.num_minibatches,
                c.pqn.update_epochs
            ),
            (32, 64, 16, 4)
        );
        assert_eq!(
            (
                c.pqn.lr,
                c.pqn.lambda,
                c.pqn.eps_end,
                c.pqn.eps_decay_fraction
            ),
            (1e-4, 0.95, 0.2, 0.2)
        );
        assert_eq!((c.network.layers, c.network.width), (2, 256));
        // purejaxql pqn_cartpole.yaml: LR_LINEAR_DECAY, REW_SCALE 0.1, TOTAL_TIMESTEPS_DECAY 5e5.
        assert_eq!(
            (
                c.pqn.lr_linear_decay,
                c.pqn.reward_scale,
                c.pqn.schedule_steps,
                c.pqn.bootstrap_truncated
            ),
            (true, 0.1, 500_000, false)
        );
        let m = resolve(ConfigSource::Preset("pqn-minatar"), &Overrides::default()).unwrap();
        assert_eq!(
            (
                m.pqn.num_envs,
                m.pqn.num_steps,
                m.pqn.lr,
                m.pqn.lr_linear_decay
            ),
            (128, 32, 5e-4, true)
        );
        assert_eq!(
            (m.network.conv_channels, m.network.layers, m.network.width),
            (16, 1, 128)
        );
        // purejaxql pqn_minatar.py: VALID padding, inputs / 255, schedules over 1e7 steps.
        assert_eq!(
            (
                m.network.padding,
                m.network.grid_scale,
                m.pqn.schedule_steps,
                m.pqn.bootstrap_truncated
            ),
            (
                isorl_agents::encoders::GridPadding::Valid,
                1.0 / 255.0,
                10_000_000,
                false
            )
        );
        // gymnax-blines: separate lecun-normal MLPs on the flat grid, no SIGReg, no bootstrap.
        let g = resolve(
            ConfigSource::Preset("ppo-minatar-gymnax-blines"),
            &Overrides::default(),
        )
        .unwrap();
        assert_eq!(
            (
                g.ppo.separate_critic,
                g.ppo.bootstrap_truncated,
                g.ppo.gamma,
                g.ppo.anneal_lr,
                g.reg_coef
            ),
            (true, false, 0.999, false, 0.0)
        );
        assert_eq!(
            (
                g.network.encoder,
                g.network.init,
                g.network.bias_init_max,
                g.network.width
            ),
            (
                isorl_agents::encoders::EncoderKind::Flat,
                isorl_agents::torso::InitKind::LecunNormal,
                0.05,
                256
            )
        );
        let p = resolve(ConfigSource::Preset("ppo-minatar"), &Overrides::default()).unwrap();
        assert_eq!(
            (p.ppo.separate_critic, p.network.encoder, p.reg_coef),
            (false, isorl_agents::encoders::EncoderKind::Minatar, 0.2)
        );
        let a = resolve(ConfigSource::Preset("pqn-atari"), &Overrides::default()).unwrap();
        assert_eq!(
            (a.pqn.eps_end, a.pqn.lr, a.network.layers, a.network.width),
            (0.005, 2.5e-4, 8, 512)
        );
    }

    /// Every row of the paper's tables "PQN Hyperparameters" (tab:pqn_hyperparameters) and "PPO
    /// Hyperparameters" (tab:ppo_hyperparameters), and its SIGReg table, in the `*-paper`
    /// presets; the network is its "medium" one (8 Linear layers of 512).
    #[test]
    fn the_paper_presets_hold_every_row_of_the_papers_tables() {
        use isorl_agents::encoders::{EncoderKind, GridPadding};
        use isorl_agents::optim::OptimizerKind;
        let q = resolve(
            ConfigSource::Preset("pqn-minatar-paper"),
            &Overrides::default(),
        )
        .unwrap();
        assert_eq!(q.agent, AgentKind::Pqn);
        let pqn_rows: [(&str, f64, f64); 11] = [
            ("Learning rate", q.pqn.lr, 2.5e-4),
            ("Num envs", q.pqn.num_envs as f64, 128.0),
            ("Num steps", q.pqn.num_steps as f64, 32.0),
            ("Gamma", q.pqn.gamma, 0.99),
            ("Num minibatches", q.pqn.num_minibatches as f64, 32.0),
            ("Update epochs", q.pqn.update_epochs as f64, 2.0),
            ("Max grad norm", q.pqn.max_grad_norm, 10.0),
            ("Start e", q.pqn.eps_start, 1.0),
            ("End e", q.pqn.eps_end, 0.005),
            ("Exploration fraction", q.pqn.eps_decay_fraction, 0.10),
            ("Q lambda", q.pqn.lambda, 0.65),
        ];
        for (row, got, want) in pqn_rows {
            assert_eq!(got, want, "PQN table row '{row}'");
        }
        assert!(!q.pqn.lr_linear_decay, "PQN table row 'Anneal lr: False'");
        assert!(q.network.layer_norm, "PQN table row 'Use ln: True'");
        // ε over the run's own length; done = terminated or truncated (the envpool loop).
        assert_eq!(
            (q.pqn.schedule_steps, q.pqn.bootstrap_truncated),
            (0, false)
        );
        assert_eq!(q.pqn.optimizer.kind, OptimizerKind::Radam);
        assert_eq!(q.reg_coef, 1.0, "the paper's PQN λ");

        let p = resolve(
            ConfigSource::Preset("ppo-minatar-paper"),
            &Overrides::default(),
        )
        .unwrap();
        assert_eq!(p.agent, AgentKind::Ppo);
        let ppo_rows: [(&str, f64, f64); 12] = [
            ("Learning rate", p.ppo.lr, 2.5e-4),
            ("Num envs", p.ppo.num_envs as f64, 8.0),
            ("Num steps", p.ppo.num_steps as f64, 128.0),
            ("Gamma", p.ppo.gamma, 0.99),
            ("Gae lambda", p.ppo.gae_lambda, 0.95),
            ("Num minibatches", p.ppo.num_minibatches as f64, 4.0),
            ("Update epochs", p.ppo.update_epochs as f64, 4.0),
            ("Clip coef", p.ppo.clip_coef, 0.1),
            ("Ent coef", p.ppo.ent_coef, 0.01),
            ("Vf coef", p.ppo.vf_coef, 0.5),
            ("Max grad norm", p.ppo.max_grad_norm, 0.5),
            ("RAdam eps (ppo.py line 290)", p.ppo.optimizer.eps, 1e-5),
        ];
        for (row, got, want) in ppo_rows {
            assert_eq!(got, want, "PPO table row '{row}'");
        }
        assert!(p.ppo.anneal_lr, "PPO table row 'Anneal lr: True'");
        assert!(p.ppo.norm_adv, "PPO table row 'Norm adv: True'");
        assert!(p.ppo.clip_vloss, "PPO table row 'Clip vloss: True'");
        assert!(!p.network.layer_norm, "PPO table row 'Use ln: False'");
        assert!(!p.ppo.separate_critic, "PPO table row 'Shared cnn: True'");
        assert_eq!((p.ppo.target_kl, p.ppo.bootstrap_truncated), (0.0, false));
        assert_eq!(p.ppo.optimizer.kind, OptimizerKind::Radam);
        assert_eq!(p.reg_coef, 0.2, "the paper's PPO λ");

        for c in [&q, &p] {
            // The "medium" network: 8 Linear layers of 512 on the MinAtar conv (VALID).
            assert_eq!(
                (
                    c.network.encoder,
                    c.network.padding,
                    c.network.conv_channels
                ),
                (EncoderKind::Minatar, GridPadding::Valid, 16)
            );
            assert_eq!((c.network.layers, c.network.width), (8, 512), "{}", c.name);
            assert!(c.network.trunk.is_mlp());
            assert_eq!(c.total_steps, 1_000_000);
            // tab:sigreg_hyperparameters: 16 projections, 8 frequencies, t_max 5.
            match &c.regularizer {
                Regularizer::SigReg(s) => {
                    assert_eq!((s.slices, s.points, s.t_max), (16, 8, 5.0), "{}", c.name)
                }
                other => panic!("{}: {other:?}", c.name),
            }
        }
        // IsoGaussian-DRL utils/args.py: total_timesteps 10M agent steps (40M frames).
        let a = resolve(ConfigSource::Preset("pqn-atari"), &Overrides::default()).unwrap();
        assert_eq!(
            (a.total_steps, a.pqn.bootstrap_truncated),
            (10_000_000, false)
        );
        let a = resolve(ConfigSource::Preset("ppo-atari"), &Overrides::default()).unwrap();
        assert_eq!(
            (a.total_steps, a.ppo.bootstrap_truncated),
            (10_000_000, false)
        );
    }

    #[test]
    fn overrides_apply_in_order() {
        let o = Overrides {
            env: Some("Acrobot-v1".into()),
            seed: Some(7),
            steps: Some(1000),
            sigreg: Some(0.0),
            set: vec![
                "pqn.lr=3e-4".into(),
                "log.points=5".into(),
                "regularizer.slices=64".into(),
            ],
        };
        let c = resolve(ConfigSource::Preset("pqn-cartpole"), &o).unwrap();
        assert_eq!(
            (c.env.as_str(), c.seed, c.total_steps, c.reg_coef),
            ("Acrobot-v1", 7, 1000, 0.0)
        );
        assert_eq!((c.pqn.lr, c.log.points), (3e-4, 5));
        match c.regularizer {
            Regularizer::SigReg(s) => assert_eq!(s.slices, 64),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn an_unknown_key_names_itself_and_the_allowed_ones() {
        let o = Overrides {
            set: vec!["pqn.lrr=1e-3".into()],
            ..Default::default()
        };
        let err = resolve(ConfigSource::Preset("pqn-cartpole"), &o).unwrap_err();
        assert!(
            err.contains("unknown field `lrr`") && err.contains("`lr`") && err.contains("num_envs"),
            "{err}"
        );
        let o = Overrides {
            set: vec!["colour=blue".into()],
            ..Default::default()
        };
        let err = resolve(ConfigSource::Preset("pqn-cartpole"), &o).unwrap_err();
        assert!(
            err.contains("unknown field `colour`") && err.contains("total_steps"),
            "{err}"
        );
    }

    #[test]
    fn a_value_of_the_wrong_type_names_the_key() {
        let o = Overrides {
            set: vec!["pqn.num_envs=many".into()],
            ..Default::default()
        };
        let err = resolve(ConfigSource::Preset("pqn-cartpole"), &o).unwrap_err();
        assert!(err.contains("num_envs") && err.contains("many"), "{err}");
        let o = Overrides {
            set: vec!["pqn.num_minibatches=7".into()],
            ..Default::default()
        };
        let err = resolve(ConfigSource::Preset("pqn-cartpole"), &o).unwrap_err();
        assert!(err.contains("pqn.num_minibatches"), "{err}");
    }

    #[test]
    fn an_unknown_preset_lists_the_presets() {
        let err = resolve(ConfigSource::Preset("pqn-cartpol"), &Overrides::default()).unwrap_err();
        assert!(
            err.contains("pqn-cartpole") && err.contains("pqn-minatar"),
            "{err}"
        );
    }
}
