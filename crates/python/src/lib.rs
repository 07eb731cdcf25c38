//! `isorl._isorl`: the native half of the Python package (python/isorl). It holds the Rust
//! environments — one environment (`Env`) or a vector of them stepped together (`VecEnv`), with
//! the GIL released while they step —, SIGReg with the collapse diagnostics on NumPy arrays, and
//! the command line itself (`cli`, `evaluate_json`: `python -m isorl`, `isorl.train`).
//! The Gymnasium classes, registration and argument checks are Python (python/isorl/_envs.py);
//! this module keeps to plain values and arrays.
//!
//! Errors reach Python as exceptions with the command line's messages: `ValueError` for a bad
//! id, option, action or array. A panic in Rust becomes pyo3's `PanicException`, never an
//! abort of the interpreter.

use std::str::FromStr;
use std::sync::Mutex;

use isorl_envs::{Action, Actions, Space};
use isorl_geometry::{Diagnostics, Embeddings, Flavour, Parts, SigReg, SigRegConfig, Target};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArrayDyn, PyArrayMethods, PyReadonlyArray1,
    PyReadonlyArray2, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// The ids of the environments this build has: the registry (MinAtar, classic control), then
/// the MuJoCo tasks where the `mujoco` feature is on.
#[pyfunction]
fn env_ids() -> Vec<String> {
    let mut ids: Vec<String> = isorl_envs::REGISTRY
        .iter()
        .map(|s| s.id.to_string())
        .collect();
    if cfg!(feature = "mujoco") {
        ids.extend(isorl_envs::mujoco::TASKS.iter().map(|t| t.id.to_string()));
    }
    ids
}

/// A space as a dict: `{"kind": "discrete", "n": n}` or `{"kind": "box", "shape": [...],
/// "low": [...], "high": [...]}` (bounds flat, row-major).
fn space_dict<'py>(py: Python<'py>, space: &Space) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    match space {
        Space::Discrete(n) => {
            d.set_item("kind", "discrete")?;
            d.set_item("n", *n)?;
        }
        Space::Box { shape, low, high } => {
            d.set_item("kind", "box")?;
            d.set_item("shape", shape.clone())?;
            d.set_item("low", low.clone())?;
            d.set_item("high", high.clone())?;
        }
    }
    Ok(d)
}

fn observation_shape(space: &Space) -> Vec<usize> {
    match space {
        Space::Discrete(_) => vec![1],
        Space::Box { shape, .. } => shape.clone(),
    }
}

/// `data` as an array of `shape`.
fn shaped<'py>(
    py: Python<'py>,
    data: Vec<f32>,
    shape: Vec<usize>,
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    data.into_pyarray(py).reshape(shape)
}

/// (observation, reward, terminated, truncated, info) of one step.
type EnvStep<'py> = (
    Bound<'py, PyArrayDyn<f32>>,
    f64,
    bool,
    bool,
    Bound<'py, PyDict>,
);

/// One Rust environment: Gymnasium's `reset` / `step` on plain values.
#[pyclass(module = "isorl._isorl", name = "Env")]
struct PyEnv {
    env: Mutex<Box<dyn isorl_envs::Env>>,
    shape: Vec<usize>,
    obs_len: usize,
}

impl PyEnv {
    fn lock(&self) -> PyResult<std::sync::MutexGuard<'_, Box<dyn isorl_envs::Env>>> {
        self.env
            .lock()
            .map_err(|_| PyRuntimeError::new_err("the environment was poisoned by a panic"))
    }
}

#[pymethods]
impl PyEnv {
    #[new]
    fn new(env_id: &str) -> PyResult<Self> {
        let env = isorl_envs::make(env_id).map_err(value_error)?;
        let space = env.observation_space();
        Ok(Self {
            shape: observation_shape(&space),
            obs_len: space.flat_size(),
            env: Mutex::new(env),
        })
    }

    /// The id it was made under.
    #[getter]
    fn id(&self) -> PyResult<String> {
        Ok(self.lock()?.id().to_string())
    }

    fn observation_space<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        space_dict(py, &self.lock()?.observation_space())
    }

    fn action_space<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        space_dict(py, &self.lock()?.action_space())
    }

    /// Starts an episode (`seed` re-seeds the environment; `None` goes on with its generator)
    /// and returns the first observation.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(
        &self,
        py: Python<'py>,
        seed: Option<u64>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let mut obs = vec![0f32; self.obs_len];
        self.lock()?.reset(seed, &mut obs);
        shaped(py, obs, self.shape.clone())
    }

    /// One step with a discrete action: (observation, reward, terminated, truncated, info).
    fn step_discrete<'py>(&self, py: Python<'py>, action: usize) -> PyResult<EnvStep<'py>> {
        self.step_with(py, |env, obs| env.step(Action::Discrete(action), obs))
    }

    /// One step with a continuous action (a float32 vector).
    fn step_continuous<'py>(
        &self,
        py: Python<'py>,
        action: PyReadonlyArray1<'py, f32>,
    ) -> PyResult<EnvStep<'py>> {
        let a = action.as_slice().map_err(value_error)?.to_vec();
        self.step_with(py, move |env, obs| env.step(Action::Continuous(&a), obs))
    }

    /// The environment's own picture (Atari, MuJoCo) as an `(height, width, 3)` uint8 array, or
    /// `None` where it draws none.
    fn render<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyArrayDyn<u8>>>> {
        let Some(frame) = self.lock()?.render() else {
            return Ok(None);
        };
        Ok(Some(frame.rgb.into_pyarray(py).reshape(vec![
            frame.height,
            frame.width,
            3,
        ])?))
    }
}

impl PyEnv {
    fn step_with<'py>(
        &self,
        py: Python<'py>,
        step: impl FnOnce(
                &mut Box<dyn isorl_envs::Env>,
                &mut [f32],
            ) -> Result<isorl_envs::Step, isorl_envs::EnvError>
            + Send,
    ) -> PyResult<EnvStep<'py>> {
        let mut obs = vec![0f32; self.obs_len];
        let mut env = self.lock()?;
        let s = step(&mut env, &mut obs).map_err(value_error)?;
        let info = PyDict::new(py);
        for (k, v) in env.step_info() {
            info.set_item(k, v)?;
        }
        drop(env);
        Ok((
            shaped(py, obs, self.shape.clone())?,
            s.reward,
            s.terminated,
            s.truncated,
            info,
        ))
    }
}

/// Many Rust environments stepped together (same-step autoreset: where an episode ended, the
/// observation returned is the next episode's first and the final one comes beside it).
#[pyclass(module = "isorl._isorl", name = "VecEnv")]
struct PyVecEnv {
    env: Mutex<Box<dyn isorl_envs::VecEnv>>,
    num_envs: usize,
    shape: Vec<usize>,
}

type StepResult<'py> = (
    Bound<'py, PyArrayDyn<f32>>,
    Bound<'py, PyArray1<f32>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArrayDyn<f32>>,
);

impl PyVecEnv {
    fn lock(&self) -> PyResult<std::sync::MutexGuard<'_, Box<dyn isorl_envs::VecEnv>>> {
        self.env
            .lock()
            .map_err(|_| PyRuntimeError::new_err("the environments were poisoned by a panic"))
    }

    fn batch_shape(&self) -> Vec<usize> {
        let mut s = vec![self.num_envs];
        s.extend(&self.shape);
        s
    }

    /// One step with the GIL released, then its results.
    fn step<'py>(&self, py: Python<'py>, actions: Actions<'_>) -> PyResult<StepResult<'py>> {
        let mut env = self.lock()?;
        let e: &mut Box<dyn isorl_envs::VecEnv> = &mut env;
        py.detach(|| e.step(actions)).map_err(value_error)?;
        self.results(py, env.as_ref())
    }

    /// Everything the last step left, as arrays; the final observations only of the
    /// environments whose episode ended, in index order (`(k, *shape)`).
    fn results<'py>(
        &self,
        py: Python<'py>,
        env: &dyn isorl_envs::VecEnv,
    ) -> PyResult<StepResult<'py>> {
        let n = self.num_envs;
        let mut final_obs = Vec::new();
        let mut has_final = vec![false; n];
        for (i, flag) in has_final.iter_mut().enumerate() {
            if let Some(f) = env.final_observation(i) {
                final_obs.extend_from_slice(f);
                *flag = true;
            }
        }
        let mut final_shape = self.batch_shape();
        final_shape[0] = has_final.iter().filter(|&&f| f).count();
        Ok((
            shaped(py, env.observations().to_vec(), self.batch_shape())?,
            PyArray1::from_slice(py, env.rewards()),
            PyArray1::from_slice(py, env.terminated()),
            PyArray1::from_slice(py, env.truncated()),
            PyArray1::from_vec(py, has_final),
            shaped(py, final_obs, final_shape)?,
        ))
    }
}

#[pymethods]
impl PyVecEnv {
    #[new]
    fn new(env_id: &str, num_envs: usize) -> PyResult<Self> {
        let options = isorl_envs::atari::AtariOptions::default();
        let env = isorl_envs::make_vec(env_id, num_envs, &options).map_err(value_error)?;
        let shape = observation_shape(&env.observation_space());
        Ok(Self {
            env: Mutex::new(env),
            num_envs,
            shape,
        })
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.num_envs
    }

    /// The Rust vector env's autoreset mode: `"same_step"`.
    #[getter]
    fn autoreset_mode(&self) -> PyResult<&'static str> {
        Ok(match self.lock()?.autoreset_mode() {
            isorl_envs::AutoresetMode::SameStep => "same_step",
        })
    }

    fn single_observation_space<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        space_dict(py, &self.lock()?.observation_space())
    }

    fn single_action_space<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        space_dict(py, &self.lock()?.action_space())
    }

    /// Resets every environment, environment `i` with `seed + i`; returns the observations.
    fn reset<'py>(&self, py: Python<'py>, seed: u64) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let mut env = self.lock()?;
        let e: &mut Box<dyn isorl_envs::VecEnv> = &mut env;
        py.detach(|| e.reset(seed));
        shaped(py, env.observations().to_vec(), self.batch_shape())
    }

    /// Steps with one discrete action per environment (uint32): (observations, rewards,
    /// terminated, truncated, has_final, the final observations of the environments with
    /// has_final, in index order).
    fn step_discrete<'py>(
        &self,
        py: Python<'py>,
        actions: PyReadonlyArray1<'py, u32>,
    ) -> PyResult<StepResult<'py>> {
        let a = actions.as_slice().map_err(value_error)?;
        self.step(py, Actions::Discrete(a))
    }

    /// Steps with one float32 action vector per environment, `(num_envs, action_dim)`.
    fn step_continuous<'py>(
        &self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<StepResult<'py>> {
        let a = actions.as_slice().map_err(value_error)?;
        self.step(py, Actions::Continuous(a))
    }

    /// The episodes finished since the last call: (env_index, return, length) each.
    fn drain_episodes(&self) -> PyResult<Vec<(usize, f64, usize)>> {
        Ok(self
            .lock()?
            .drain_episodes()
            .into_iter()
            .map(|e| (e.env_index, e.episode_return, e.length))
            .collect())
    }
}

/// SIGReg built from the command line's options (`isorl diagnose`).
#[allow(clippy::too_many_arguments)]
fn build_sigreg(
    slices: usize,
    points: usize,
    t_max: f64,
    target: &str,
    parts: &str,
    flavour: &str,
    seed: u64,
) -> PyResult<SigReg> {
    let config = SigRegConfig {
        slices,
        points,
        t_max,
        target: Target::from_str(target).map_err(value_error)?,
        parts: Parts::from_str(parts).map_err(value_error)?,
        flavour: Flavour::from_str(flavour).map_err(value_error)?,
    };
    config.build(seed).map_err(value_error)
}

fn embeddings(z: &PyReadonlyArray2<'_, f64>) -> PyResult<Embeddings> {
    let (rows, cols) = (z.shape()[0], z.shape()[1]);
    let data = z.as_array().iter().copied().collect();
    Embeddings::new(rows, cols, data).map_err(value_error)
}

/// SIGReg of `z` (n × d) and its gradient with respect to `z`, with the directions of step 0
/// of `seed`, as `isorl diagnose` computes it.
#[pyfunction]
#[pyo3(signature = (z, slices, points, t_max, target, parts, flavour, seed))]
#[allow(clippy::too_many_arguments)]
fn sigreg_grad<'py>(
    py: Python<'py>,
    z: PyReadonlyArray2<'py, f64>,
    slices: usize,
    points: usize,
    t_max: f64,
    target: &str,
    parts: &str,
    flavour: &str,
    seed: u64,
) -> PyResult<(f64, Bound<'py, PyArray2<f64>>)> {
    let sigreg = build_sigreg(slices, points, t_max, target, parts, flavour, seed)?;
    let phi = embeddings(&z)?;
    let (rows, cols) = (phi.rows(), phi.cols());
    let out = py.detach(|| {
        let directions = sigreg.directions(cols, 0);
        sigreg.evaluate_host(phi.data(), rows, &directions)
    });
    if !out.total.is_finite() {
        return Err(value_error(
            "SIGReg is not a finite number for these values; rescale the embeddings",
        ));
    }
    Ok((out.total, out.grad.into_pyarray(py).reshape([rows, cols])?))
}

/// Every diagnostic of `isorl diagnose --json` for `z`, as that JSON text.
#[pyfunction]
#[pyo3(signature = (z, slices, points, t_max, target, parts, flavour, seed))]
#[allow(clippy::too_many_arguments)]
fn diagnose_json(
    py: Python<'_>,
    z: PyReadonlyArray2<'_, f64>,
    slices: usize,
    points: usize,
    t_max: f64,
    target: &str,
    parts: &str,
    flavour: &str,
    seed: u64,
) -> PyResult<String> {
    let sigreg = build_sigreg(slices, points, t_max, target, parts, flavour, seed)?;
    let phi = embeddings(&z)?;
    let d = py
        .detach(|| Diagnostics::compute(&phi, &sigreg, 0))
        .map_err(value_error)?;
    if !d.sigreg.is_finite() {
        return Err(value_error(
            "SIGReg is not a finite number for these values; rescale the embeddings",
        ));
    }
    serde_json::to_string(&d).map_err(value_error)
}

/// `isorl <args>` parsed as the command line parses it; `Err((kind, text))` where clap stops
/// (`help` for --help / --version, `usage` for bad arguments).
fn parse(args: Vec<String>) -> Result<isorl::Cli, (&'static str, String)> {
    use clap::error::ErrorKind;
    use clap::Parser;
    isorl::Cli::try_parse_from(std::iter::once("isorl".to_string()).chain(args)).map_err(|e| {
        let kind = match e.kind() {
            ErrorKind::DisplayHelp
            | ErrorKind::DisplayVersion
            | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => "help",
            _ => "usage",
        };
        (kind, e.render().to_string())
    })
}

/// What kind of failure a command's error is, for the Python exception it becomes:
/// `not_found` (a missing file or folder), `diverged` (training stopped on a non-finite loss
/// or gradient), else `error`.
fn classify(e: &anyhow::Error) -> &'static str {
    let text = format!("{e:#}");
    let missing = e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::NotFound)
    });
    if missing || text.contains("(os error 2)") || text.contains(" is not a folder") {
        "not_found"
    } else if text.contains("training diverged") {
        "diverged"
    } else {
        "error"
    }
}

/// Runs `isorl <args>` in this process with the GIL released: `(kind, run_dir, text)`, kind
/// `ok` (run_dir: the folder a `train` wrote), `help` (text: what to print), `usage`,
/// `not_found`, `diverged` or `error` (text: the message the command line prints).
#[pyfunction]
fn cli(py: Python<'_>, args: Vec<String>) -> (&'static str, Option<String>, String) {
    let parsed = match parse(args) {
        Ok(parsed) => parsed,
        Err((kind, text)) => return (kind, None, text),
    };
    match py.detach(|| isorl::execute(parsed)) {
        Ok(dir) => ("ok", dir.map(|d| d.display().to_string()), String::new()),
        Err(e) => (classify(&e), None, format!("{e:#}")),
    }
}

/// `isorl eval <args>`'s `--json` object as text: `(kind, json, message)` as [`cli`].
#[pyfunction]
fn evaluate_json(py: Python<'_>, args: Vec<String>) -> (&'static str, Option<String>, String) {
    let parsed = match parse(std::iter::once("eval".to_string()).chain(args).collect()) {
        Ok(parsed) => parsed,
        Err((kind, text)) => return (kind, None, text),
    };
    let isorl::Command::Eval(eval) = parsed.command else {
        unreachable!("parsed as `isorl eval`")
    };
    match py.detach(|| isorl::in_pool(parsed.threads, || isorl::train::evaluate(&eval))) {
        Ok(json) => ("ok", Some(json.to_string()), String::new()),
        Err(e) => (classify(&e), None, format!("{e:#}")),
    }
}

/// A TOML document (a run's config.toml) as JSON text, for Pythons without `tomllib`.
#[pyfunction]
fn toml_to_json(text: &str) -> PyResult<String> {
    let value: toml::Value = toml::from_str(text).map_err(value_error)?;
    serde_json::to_string(&value).map_err(value_error)
}

/// Panics on purpose, so the tests can see a Rust panic arrive as a Python exception.
#[pyfunction]
fn _panic_for_tests() {
    panic!("a panic provoked by isorl._isorl._panic_for_tests");
}

#[pymodule]
fn _isorl(m: &Bound<'_, PyModule>) -> PyResult<()> {
    // As the command line: the diagnostics' faer decompositions sequential, so their numbers
    // are the binary's to the bit.
    faer::set_global_parallelism(faer::Par::Seq);
    m.add_function(wrap_pyfunction!(cli, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate_json, m)?)?;
    m.add_function(wrap_pyfunction!(toml_to_json, m)?)?;
    m.add_function(wrap_pyfunction!(env_ids, m)?)?;
    m.add_function(wrap_pyfunction!(sigreg_grad, m)?)?;
    m.add_function(wrap_pyfunction!(diagnose_json, m)?)?;
    m.add_function(wrap_pyfunction!(_panic_for_tests, m)?)?;
    m.add_class::<PyEnv>()?;
    m.add_class::<PyVecEnv>()?;
    Ok(())
}
