//! `ara3c._ara3c`: the Rust half of the Python package (PyO3). It is a thin layer over the
//! library's own entry points (`run::train_run_with`, `experiments::eval::prepare`/`evaluate`,
//! `experiments::attack::attack`, `experiments::robustness::run_card`, `world::make`),
//! so the CLI and Python run the same code and fail with the same one-line messages. The
//! Pythonic surface (`ara3c.train`, `Run`, `Policy`, the Gymnasium and PettingZoo
//! environments) is the pure-Python package in `python/ara3c/`, which calls these functions.
//!
//! Invariants:
//! - long work runs with the GIL released, on a helper thread, while the calling thread polls
//!   Python's signal handlers: Ctrl-C (KeyboardInterrupt) sets the library's process-wide stop
//!   flag, the work stops at its next safe point with everything saved, and only then is
//!   KeyboardInterrupt raised;
//! - every library error becomes `ara3c.Error` with the CLI's message (`{:#}`: the context
//!   chain on one line); a panic becomes a Python exception, never an abort.

use anyhow::Context;
use ara3c::algo::EpisodeRecord;
use ara3c::env::perturb::Perturbations;
use ara3c::env::{params::EnvParams, Env, EnvSpec};
use ara3c::world;
use ara3c::experiments::attack::{self as attack_lib, AttackSettings};
use ara3c::experiments::eval::{self, EvalRequest};
use ara3c::experiments::reproduce::study::{self as study_lib, StudySettings};
use ara3c::experiments::robustness::{self as card_lib, CardSettings, PolicySpec};
use ara3c::interrupt;
use ara3c::run::observer::RunObserver;
use ara3c::run::policy::{self, Actor, PolicyChoice, StoredAgent};
use ara3c::run::{self, presets, RunOptions, Summary};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::create_exception;
use pyo3::exceptions::{PyException, PyKeyboardInterrupt, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

mod gym_env;

create_exception!(
    ara3c,
    Error,
    PyException,
    "An ara3c error: bad input, a missing or corrupt run, an environment that refused a step. The message is the CLI's one line."
);

/// The library's error as a Python exception: an interrupted work as KeyboardInterrupt, any
/// other as `ara3c.Error` with the CLI's one-line message.
fn py_err(e: anyhow::Error) -> PyErr {
    if e.downcast_ref::<interrupt::Interrupted>().is_some() {
        PyKeyboardInterrupt::new_err(format!("{e:#}"))
    } else {
        Error::new_err(format!("{e:#}"))
    }
}

/// Runs `work` with the GIL released on a helper thread; meanwhile this thread runs Python's
/// signal handlers every 50 ms. A KeyboardInterrupt (or any exception a handler raises) asks
/// the library to stop (the process-wide flag of `ara3c::interrupt`, which every long loop
/// checks at its safe points), waits until the work has stopped and saved, and is returned
/// beside the work's result. The flag is cleared afterwards, so the next call starts afresh.
fn interruptible<T: Send>(
    py: Python<'_>,
    work: impl FnOnce() -> T + Send,
) -> PyResult<(T, Option<PyErr>)> {
    let done = AtomicBool::new(false);
    let caller = std::thread::current();
    let result = std::thread::scope(|scope| {
        let handle = scope.spawn(|| {
            let out = work();
            done.store(true, Ordering::SeqCst);
            caller.unpark();
            out
        });
        let mut signal = None;
        while !done.load(Ordering::SeqCst) {
            py.detach(|| std::thread::park_timeout(Duration::from_millis(50)));
            if signal.is_none() && !done.load(Ordering::SeqCst) {
                if let Err(e) = py.check_signals() {
                    interrupt::request();
                    signal = Some(e);
                }
            }
        }
        let out = py.detach(|| handle.join());
        (out, signal)
    });
    interrupt::clear();
    match result {
        (Ok(out), signal) => Ok((out, signal)),
        (Err(panic), _) => {
            let why = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "unknown cause".into());
            Err(PyRuntimeError::new_err(format!(
                "internal error in ara3c (please report it): {why}"
            )))
        }
    }
}

/// [`interruptible`] for work that returns the library's `Result`: a signal wins over the
/// work's own outcome (which is then the stop it asked for).
fn run_blocking<T: Send>(
    py: Python<'_>,
    work: impl FnOnce() -> anyhow::Result<T> + Send,
) -> PyResult<T> {
    let (out, signal) = interruptible(py, work)?;
    if let Some(e) = signal {
        return Err(match out {
            Err(lib) if lib.downcast_ref::<interrupt::Interrupted>().is_some() => {
                PyKeyboardInterrupt::new_err(format!("{lib:#}"))
            }
            _ => e,
        });
    }
    out.map_err(py_err)
}

/// A Python value as TOML: bool, int, float, str, list/tuple, dict; anything else (a path, a
/// numpy scalar) by `float()` or `str()` where that is what it is.
fn to_toml(v: &Bound<'_, PyAny>, key: &str) -> PyResult<toml::Value> {
    if v.is_instance_of::<PyBool>() {
        return Ok(toml::Value::Boolean(v.extract()?));
    }
    if v.is_instance_of::<PyInt>() {
        return Ok(toml::Value::Integer(v.extract().map_err(|_| {
            PyValueError::new_err(format!("`{key}`: the integer is too large"))
        })?));
    }
    if v.is_instance_of::<PyFloat>() {
        return Ok(toml::Value::Float(v.extract()?));
    }
    if v.is_instance_of::<PyString>() {
        return Ok(toml::Value::String(v.extract()?));
    }
    if let Ok(d) = v.cast::<PyDict>() {
        return Ok(toml::Value::Table(dict_to_toml(d)?));
    }
    if v.is_instance_of::<PyList>() || v.is_instance_of::<PyTuple>() {
        let items: PyResult<Vec<_>> = v.try_iter()?.map(|i| to_toml(&i?, key)).collect();
        return Ok(toml::Value::Array(items?));
    }
    if v.hasattr("__fspath__")? {
        return Ok(toml::Value::String(v.str()?.extract()?));
    }
    // numpy scalars and other numbers.
    if v.hasattr("__index__")? {
        return Ok(toml::Value::Integer(
            v.call_method0("__index__")?.extract()?,
        ));
    }
    if v.hasattr("__float__")? {
        return Ok(toml::Value::Float(v.call_method0("__float__")?.extract()?));
    }
    Err(PyValueError::new_err(format!(
        "`{key}`: a {} cannot be a setting (use a number, string, bool, list or dict)",
        v.get_type().name()?
    )))
}

fn dict_to_toml(d: &Bound<'_, PyDict>) -> PyResult<toml::Table> {
    let mut out = toml::Table::new();
    for (k, v) in d.iter() {
        let key: String = k
            .extract()
            .map_err(|_| PyValueError::new_err("setting names must be strings"))?;
        if v.is_none() {
            continue;
        }
        let value = to_toml(&v, &key)?;
        out.insert(key, value);
    }
    Ok(out)
}

fn opt_table(d: Option<&Bound<'_, PyDict>>) -> PyResult<toml::Table> {
    d.map(dict_to_toml)
        .transpose()
        .map(Option::unwrap_or_default)
}

/// Serialisable data as plain Python objects (through JSON, which is what the CLI's `--json`
/// prints, so the two agree key for key).
fn to_py<'py>(py: Python<'py>, value: &impl serde::Serialize) -> PyResult<Bound<'py, PyAny>> {
    let text = serde_json::to_string(value)
        .map_err(|e| PyRuntimeError::new_err(format!("cannot convert a result: {e}")))?;
    py.import("json")?.call_method1("loads", (text,))
}

fn choice(text: Option<&str>) -> PyResult<Option<PolicyChoice>> {
    text.map(|t| {
        t.parse::<PolicyChoice>()
            .map_err(|e| Error::new_err(e.to_string()))
    })
    .transpose()
}

// ---------------------------------------------------------------------------------------------
// Training

/// Tells a Python callable about every finished episode (on the run loop's thread, taking the
/// GIL only for the call). A callback that returns `False` asks training to stop (cleanly, as
/// Ctrl-C does); one that raises stops it too, and its exception is raised once the checkpoint
/// is written.
struct EpisodeCallback {
    callback: Py<PyAny>,
    error: Arc<Mutex<Option<PyErr>>>,
    stopped_by_callback: Arc<AtomicBool>,
}

impl RunObserver for EpisodeCallback {
    fn on_episode(&mut self, r: &EpisodeRecord) -> anyhow::Result<()> {
        if interrupt::requested() {
            return Ok(());
        }
        Python::attach(|py| {
            let outcome = (|| -> PyResult<bool> {
                let d = PyDict::new(py);
                d.set_item("episode", r.episode)?;
                d.set_item("global_step", r.global_steps)?;
                d.set_item("wall_seconds", r.wall_seconds)?;
                d.set_item("worker", r.worker)?;
                d.set_item("steps", r.steps)?;
                d.set_item("protagonist_return", r.protagonist_return)?;
                d.set_item("adversary_return", r.adversary_return)?;
                d.set_item("moving_average", r.moving_average)?;
                d.set_item("difficulty", r.difficulty)?;
                let out = self.callback.call1(py, (d,))?;
                // Only an explicit False stops (None, the usual return, continues).
                Ok(!out.bind(py).is(PyBool::new(py, false).as_any()))
            })();
            match outcome {
                Ok(true) => {}
                Ok(false) => {
                    self.stopped_by_callback.store(true, Ordering::SeqCst);
                    interrupt::request();
                }
                Err(e) => {
                    self.error
                        .lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .get_or_insert(e);
                    interrupt::request();
                }
            }
        });
        Ok(())
    }
}

/// Trains a run; returns `(run directory, summary as a dict)`. See `ara3c.train`.
#[pyfunction]
///
/// `external = (name, description, maker)` trains on a user's Gymnasium environment
/// (`python/ara3c/_external.py` made the description and the maker): it is registered under
/// `name` for the length of this call, and an exception it raises is raised here.
#[pyo3(signature = (overrides, *, preset=None, config=None, resume=None, out=None, quiet=false, callback=None, external=None))]
#[allow(clippy::too_many_arguments)]
fn train<'py>(
    py: Python<'py>,
    overrides: &Bound<'py, PyDict>,
    preset: Option<String>,
    config: Option<PathBuf>,
    resume: Option<PathBuf>,
    out: Option<PathBuf>,
    quiet: bool,
    callback: Option<Py<PyAny>>,
    external: Option<(String, Bound<'py, PyDict>, Py<PyAny>)>,
) -> PyResult<(String, Bound<'py, PyAny>)> {
    let overrides = dict_to_toml(overrides)?;
    let raised: gym_env::Raised = Arc::new(Mutex::new(None));
    // Unregistered when this call returns, however it returns.
    let _registration = match external {
        Some((name, description, maker)) => {
            let desc = gym_env::Description::from_dict(name, &description)?;
            Some(gym_env::register(&desc, maker, raised.clone())?)
        }
        None => None,
    };
    let source = presets::ConfigSource {
        preset: preset.as_deref(),
        config: config.as_deref(),
        resume: resume.as_deref(),
    };
    let cfg = presets::train_config(source, overrides)
        .and_then(|c| c.validate().map(|()| c))
        .map_err(py_err)?;
    // An external environment's name (`py:Pendulum-v1`) is no file name on every system.
    let dir = resume.clone().or(out).unwrap_or_else(|| {
        let d = run::default_out(&cfg);
        match _registration {
            Some(_) => PathBuf::from(d.to_string_lossy().replace(':', "-")),
            None => d,
        }
    });
    let opts = RunOptions {
        out: dir.clone(),
        resume: resume.is_some(),
        quiet,
        log_json: false,
    };
    let error = Arc::new(Mutex::new(None));
    let by_callback = Arc::new(AtomicBool::new(false));
    let observer = callback.map(|cb| EpisodeCallback {
        callback: cb,
        error: error.clone(),
        stopped_by_callback: by_callback.clone(),
    });
    let (result, signal) = interruptible(py, move || {
        let extra: Vec<Box<dyn RunObserver>> = match observer {
            Some(o) => vec![Box::new(o)],
            None => vec![],
        };
        run::train_run_with(cfg, &opts, interrupt::flag(), None, extra)
    })?;
    // The user's environment's own exception first: it is the cause of whatever followed.
    if let Some(e) = raised.lock().unwrap_or_else(|p| p.into_inner()).take() {
        return Err(e);
    }
    let summary: Summary = result.map_err(py_err)?;
    if let Some(e) = error.lock().unwrap_or_else(|p| p.into_inner()).take() {
        return Err(e);
    }
    let dir_text = dir.display().to_string();
    if signal.is_some() || (summary.interrupted && !by_callback.load(Ordering::SeqCst)) {
        return Err(PyKeyboardInterrupt::new_err(format!(
            "interrupted after {} of {} episodes; checkpoint saved. Continue with: ara3c.train({}resume={dir_text:?})",
            summary.episodes_finished,
            summary.episodes_planned,
            if _registration.is_some() {
                "env=make_env, "
            } else {
                ""
            }
        )));
    }
    Ok((dir_text, to_py(py, &summary)?))
}

/// The resolved config of a run directory, as a dict (config.toml's contents).
#[pyfunction]
fn read_run_config<'py>(py: Python<'py>, dir: PathBuf) -> PyResult<Bound<'py, PyAny>> {
    use ara3c::env::external;
    // A run trained on a Python environment names one that is registered only while its
    // training runs, so the config's check would refuse it: its config is read as the file
    // says it (what needs the environment says how to supply it again).
    let path = dir.join(run::CONFIG_FILE);
    if let Ok(text) = std::fs::read_to_string(&path) {
        if let Ok(table) = toml::from_str::<toml::Table>(&text) {
            let env = table.get("env").and_then(|e| e.as_str()).unwrap_or("");
            if env.starts_with(external::PYTHON_PREFIX) && !external::is_external(env) {
                return to_py(py, &table);
            }
        }
    }
    to_py(py, &run::read_run_config(&dir).map_err(py_err)?)
}

/// The config `train` would train with these arguments, without training (`--print-config`).
#[pyfunction]
#[pyo3(signature = (overrides, *, preset=None, config=None))]
fn resolve_config<'py>(
    py: Python<'py>,
    overrides: &Bound<'py, PyDict>,
    preset: Option<String>,
    config: Option<PathBuf>,
) -> PyResult<Bound<'py, PyAny>> {
    let source = presets::ConfigSource {
        preset: preset.as_deref(),
        config: config.as_deref(),
        resume: None,
    };
    let cfg = presets::train_config(source, dict_to_toml(overrides)?)
        .and_then(|c| {
            c.validate()?;
            c.resolved()
        })
        .map_err(py_err)?;
    to_py(py, &cfg)
}

// ---------------------------------------------------------------------------------------------
// Policies

/// One trained agent (the protagonist or an adversary) ready to act: the library's own forward
/// pass (`run::policy::Actor`), so its actions are `ara3c eval`'s.
#[pyclass(module = "ara3c._ara3c")]
struct Agent {
    actor: Mutex<Actor>,
    rng: Mutex<ChaCha8Rng>,
    #[pyo3(get)]
    obs_dim: usize,
    #[pyo3(get)]
    action_dim: usize,
    /// Actions of μ lie in ±bound.
    #[pyo3(get)]
    bound: f64,
    /// Observations the network reads stacked (it then reads `obs_dim` = k × the env's).
    #[pyo3(get)]
    obs_history: usize,
}

impl Agent {
    fn new(agent: StoredAgent) -> Self {
        let actor = Actor::new(agent);
        Agent {
            obs_dim: actor.obs_dim(),
            action_dim: actor.action_dim(),
            bound: actor.agent.nets.actor.bound,
            obs_history: actor.agent.obs_history,
            actor: Mutex::new(actor),
            rng: Mutex::new(ChaCha8Rng::from_os_rng()),
        }
    }

    fn check_obs(&self, n: usize) -> PyResult<()> {
        if n != self.obs_dim {
            return Err(PyValueError::new_err(format!(
                "the policy reads {} observation values, got {n}",
                self.obs_dim
            )));
        }
        Ok(())
    }
}

#[pymethods]
impl Agent {
    /// Actions for a batch of observations (`obs` of shape `(n, obs_dim)`, float64): μ(s), or a
    /// sample of π(·|s) clipped to the bound when `stochastic` (from `seed`'s stream when
    /// given, else this agent's own).
    #[pyo3(signature = (obs, stochastic=false, seed=None))]
    fn act<'py>(
        &self,
        py: Python<'py>,
        obs: PyReadonlyArray2<'py, f64>,
        stochastic: bool,
        seed: Option<u64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let obs = obs.as_array();
        self.check_obs(obs.ncols())?;
        // A NaN or infinite reading (a failed sensor) would come out as a plausible torque.
        if let Some(((r, c), v)) = obs.indexed_iter().find(|(_, v)| !v.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "observation {r}, value {c} is {v}: observations must be finite numbers"
            )));
        }
        let n = obs.nrows();
        let mut out = vec![0.0; n * self.action_dim];
        let mut actor = self.actor.lock().unwrap_or_else(|p| p.into_inner());
        let mut own = self.rng.lock().unwrap_or_else(|p| p.into_inner());
        let mut seeded = seed.map(ChaCha8Rng::seed_from_u64);
        let mut row = Vec::with_capacity(self.obs_dim);
        for (i, o) in obs.rows().into_iter().enumerate() {
            row.clear();
            row.extend(o.iter().copied());
            let rng = match (stochastic, seeded.as_mut()) {
                (false, _) => None,
                (true, Some(r)) => Some(r),
                (true, None) => Some(&mut *own),
            };
            actor.act(
                &row,
                rng,
                &mut out[i * self.action_dim..(i + 1) * self.action_dim],
            );
        }
        let arr = Array2::from_shape_vec((n, self.action_dim), out)
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        Ok(arr.into_pyarray(py))
    }

    /// V(s) of the agent's critic for a batch of observations, shape `(n,)`.
    fn value<'py>(
        &self,
        py: Python<'py>,
        obs: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let obs = obs.as_array();
        self.check_obs(obs.ncols())?;
        let mut actor = self.actor.lock().unwrap_or_else(|p| p.into_inner());
        let mut row = Vec::with_capacity(self.obs_dim);
        let values: Vec<f64> = obs
            .rows()
            .into_iter()
            .map(|o| {
                row.clear();
                row.extend(o.iter().copied());
                actor.value(&row)
            })
            .collect();
        Ok(PyArray1::from_vec(py, values))
    }
}

/// Loads a policy: `(file, metadata, protagonist, adversary or None, tensors)`, the tensors a
/// dict of float32 arrays under the names of docs/policy-format.md, read from the file itself.
#[pyfunction]
#[pyo3(signature = (path, policy_choice=None))]
#[allow(clippy::type_complexity)]
fn load_policy<'py>(
    py: Python<'py>,
    path: PathBuf,
    policy_choice: Option<String>,
) -> PyResult<(
    String,
    Bound<'py, PyDict>,
    Agent,
    Option<Agent>,
    Bound<'py, PyDict>,
)> {
    let choice = choice(policy_choice.as_deref())?;
    let file_path = policy::policy_file(&path, choice).map_err(py_err)?;
    let file = policy::load_policy(&file_path).map_err(py_err)?;
    let metadata = PyDict::new(py);
    for (k, v) in &file.metadata {
        metadata.set_item(k, v)?;
    }
    let tensors = PyDict::new(py);
    let bytes = std::fs::read(&file_path)
        .with_context(|| format!("cannot read {}", file_path.display()))
        .map_err(py_err)?;
    let st = safetensors::SafeTensors::deserialize(&bytes)
        .map_err(|e| Error::new_err(format!("{}: {e}", file_path.display())))?;
    for (name, view) in st.tensors() {
        // The format stores F32 only (load_policy has checked it).
        let values: Vec<f32> = view
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        let arr = PyArray1::from_vec(py, values).reshape(view.shape().to_vec())?;
        tensors.set_item(name, arr)?;
    }
    Ok((
        file_path.display().to_string(),
        metadata,
        Agent::new(file.protagonist),
        file.adversary.map(Agent::new),
        tensors,
    ))
}

// ---------------------------------------------------------------------------------------------
// Evaluation, attack, robustness card

/// `ara3c eval --json` as a dict. See `ara3c.evaluate`.
#[pyfunction]
#[pyo3(signature = (policy, *, episodes=100, seed=0, env=None, difficulty=None, adversary="none".to_string(), inverse_k=1.0, stochastic=false, policy_choice=None, physics=None, perturb=None))]
#[allow(clippy::too_many_arguments)]
fn evaluate<'py>(
    py: Python<'py>,
    policy: PathBuf,
    episodes: usize,
    seed: u64,
    env: Option<String>,
    difficulty: Option<f64>,
    adversary: String,
    inverse_k: f64,
    stochastic: bool,
    policy_choice: Option<String>,
    physics: Option<&Bound<'py, PyDict>>,
    perturb: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let mut world = toml::Table::new();
    world.insert("physics".into(), toml::Value::Table(opt_table(physics)?));
    world.insert("perturb".into(), toml::Value::Table(opt_table(perturb)?));
    let request = EvalRequest {
        episodes,
        seed,
        env,
        difficulty,
        adversary,
        inverse_k,
        stochastic,
        policy_choice: choice(policy_choice.as_deref())?,
        world,
    };
    let out = run_blocking(py, || {
        let (mut actor, settings, mut opponent) = eval::prepare(&policy, &request)?;
        let report = eval::evaluate(&mut actor, &mut opponent, &settings)?;
        Ok(serde_json::json!({
            "policy": policy.display().to_string(),
            "env": settings.env,
            "episodes": settings.episodes,
            "seed": settings.seed,
            "stochastic": settings.stochastic,
            "adversary": opponent.describe(),
            "difficulty": settings.difficulty,
            "physics": settings.physics,
            "perturb": settings.perturb,
            "stats": report.stats,
            "returns": report.returns,
        }))
    })?;
    to_py(py, &out)
}

/// `ara3c attack --json` as a dict. See `ara3c.attack`.
#[pyfunction]
#[pyo3(signature = (policy, *, difficulty=0.2, episodes=3000, seed=0, eval_episodes=100, eval_seed=0, out=None, policy_choice=None, workers=None, quiet=true))]
#[allow(clippy::too_many_arguments)]
fn attack<'py>(
    py: Python<'py>,
    policy: PathBuf,
    difficulty: f64,
    episodes: usize,
    seed: u64,
    eval_episodes: usize,
    eval_seed: u64,
    out: Option<PathBuf>,
    policy_choice: Option<String>,
    workers: Option<usize>,
    quiet: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let policy_choice = choice(policy_choice.as_deref())?;
    let out =
        out.unwrap_or_else(|| attack_lib::default_out(&policy, policy_choice, difficulty, seed));
    let settings = AttackSettings {
        run: policy,
        policy_choice,
        difficulty,
        episodes,
        seed,
        eval_episodes,
        eval_seed,
        out,
        quiet,
        workers,
    };
    let report = run_blocking(py, || attack_lib::attack(&settings, interrupt::flag()))?;
    to_py(py, &report)
}

/// `ara3c robustness --json` as a dict (the card is also written to `out`). See
/// `ara3c.robustness`.
#[pyfunction]
#[pyo3(signature = (policies, *, out=PathBuf::from("card"), episodes=None, seed=0, attack_episodes=None, baseline=Vec::new(), quiet=true))]
#[allow(clippy::too_many_arguments)]
fn robustness<'py>(
    py: Python<'py>,
    policies: Vec<String>,
    out: PathBuf,
    episodes: Option<usize>,
    seed: u64,
    attack_episodes: Option<usize>,
    baseline: Vec<String>,
    quiet: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let specs: Vec<PolicySpec> = policies.iter().map(|p| PolicySpec::parse(p)).collect();
    let defaults = CardSettings::default();
    let settings = CardSettings {
        episodes: episodes.unwrap_or(defaults.episodes),
        seed,
        attack_episodes: attack_episodes.unwrap_or(defaults.attack_episodes),
    };
    let card = run_blocking(py, || {
        let card =
            card_lib::run_card(&specs, &settings, &baseline, &out, quiet, interrupt::flag())?;
        card.write(&out)?;
        Ok(card)
    })?;
    to_py(py, &card)
}

// ---------------------------------------------------------------------------------------------
// The robustness study, job by job (for ara3c.ray)

#[allow(clippy::too_many_arguments)]
fn study_settings(
    out: PathBuf,
    seeds: usize,
    quick: bool,
    episodes: Option<usize>,
    config: Option<PathBuf>,
    quiet: bool,
) -> PyResult<StudySettings> {
    study_lib::settings(out, seeds, quick, episodes, config.as_deref(), quiet).map_err(py_err)
}

/// The study's jobs `(method, seed)`, in the order `ara3c reproduce --study robustness` runs
/// them.
#[pyfunction]
#[pyo3(signature = (out, *, seeds=8, quick=false, episodes=None, config=None, quiet=true))]
fn study_jobs(
    out: PathBuf,
    seeds: usize,
    quick: bool,
    episodes: Option<usize>,
    config: Option<PathBuf>,
    quiet: bool,
) -> PyResult<Vec<(String, usize)>> {
    let s = study_settings(out, seeds, quick, episodes, config, quiet)?;
    Ok(study_lib::jobs(&s)
        .into_iter()
        .map(|(m, k)| (m.to_string(), k))
        .collect())
}

/// What one study step does: `prepare` (the folder and the oracle, once), `train` (one run,
/// reused when finished), `card` (its card, cached) or `report` (assembles everything into
/// REPORT.md, the card and the figures; returns the report's path).
#[pyfunction]
#[pyo3(signature = (step, out, *, seeds=8, quick=false, episodes=None, config=None, quiet=true, method=None, seed=0))]
#[allow(clippy::too_many_arguments)]
fn study_step(
    py: Python<'_>,
    step: &str,
    out: PathBuf,
    seeds: usize,
    quick: bool,
    episodes: Option<usize>,
    config: Option<PathBuf>,
    quiet: bool,
    method: Option<String>,
    seed: usize,
) -> PyResult<String> {
    let s = study_settings(out, seeds, quick, episodes, config, quiet)?;
    let method = || {
        method
            .clone()
            .ok_or_else(|| PyValueError::new_err(format!("study step `{step}` needs a method")))
    };
    match step {
        "prepare" => run_blocking(py, || study_lib::prepare(&s)).map(|()| String::new()),
        "train" => {
            let m = method()?;
            run_blocking(py, || study_lib::train_job(&s, &m, seed, interrupt::flag()))
                .map(|d| d.display().to_string())
        }
        "card" => {
            let m = method()?;
            run_blocking(py, || study_lib::card_job(&s, &m, seed, interrupt::flag()))
                .map(|()| String::new())
        }
        "report" => run_blocking(py, || study_lib::study(&s, interrupt::flag()))
            .map(|p| p.display().to_string()),
        other => Err(PyValueError::new_err(format!(
            "unknown study step `{other}` (prepare, train, card, report)"
        ))),
    }
}

// ---------------------------------------------------------------------------------------------
// Environments

/// A registered environment (`ara3c env list`) with its perturbation wrappers, stepped from
/// Python: the core of `ara3c.gym` and `ara3c.pettingzoo`. With a frozen adversary policy,
/// `step` without an adversary action lets that adversary act (its mean, scaled by
/// D × max torque, as `ara3c eval --adversary RUN` plays it).
#[pyclass(module = "ara3c._ara3c")]
struct RustEnv {
    env: Mutex<Box<dyn Env>>,
    spec: EnvSpec,
    adversary: Option<Mutex<Actor>>,
    last_obs: Mutex<Vec<f64>>,
}

fn spec_dict<'py>(py: Python<'py>, s: &EnvSpec) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("name", &s.name)?;
    d.set_item("obs_dim", s.obs_dim)?;
    d.set_item("action_dim", s.action_dim)?;
    d.set_item("adversary_dim", s.adversary_dim)?;
    d.set_item("action_bound", s.action_bound)?;
    d.set_item("adversary_bound", s.adversary_bound)?;
    d.set_item("time_limit", s.time_limit)?;
    d.set_item("seconds_per_step", s.seconds_per_step)?;
    d.set_item("state_names", &s.state_names)?;
    d.set_item("action_names", &s.action_names)?;
    d.set_item("adversary_names", &s.adversary_names)?;
    Ok(d)
}

#[pymethods]
impl RustEnv {
    #[new]
    #[pyo3(signature = (name, *, physics=None, perturb=None, difficulty=0.0, adversary=None))]
    fn new(
        name: &str,
        physics: Option<&Bound<'_, PyDict>>,
        perturb: Option<&Bound<'_, PyDict>>,
        difficulty: f64,
        adversary: Option<PathBuf>,
    ) -> PyResult<Self> {
        let mut params = EnvParams::new();
        params.merge(opt_table(physics)?);
        let perturb = Perturbations::default()
            .merged(&opt_table(perturb)?)
            .map_err(|e| Error::new_err(e.to_string()))?;
        let env = world::make(name, &params, &perturb, difficulty)
            .map_err(|e| Error::new_err(e.to_string()))?;
        let spec = env.spec().clone();
        let adversary = match adversary {
            None => None,
            Some(path) => {
                let file = policy::load_policy(&path).map_err(py_err)?;
                let adv = file.adversary.ok_or_else(|| {
                    Error::new_err(format!(
                        "adversary {}: that run has no adversary (trained with --algo a3c)",
                        path.display()
                    ))
                })?;
                let actor = Actor::new(adv);
                if actor.obs_dim() != spec.obs_dim || actor.action_dim() != spec.adversary_dim {
                    return Err(Error::new_err(format!(
                        "the adversary reads {} observations and writes {} actions, but {} gives {} and takes {} (was it trained on another environment?)",
                        actor.obs_dim(), actor.action_dim(), spec.name, spec.obs_dim, spec.adversary_dim
                    )));
                }
                Some(Mutex::new(actor))
            }
        };
        Ok(RustEnv {
            env: Mutex::new(env),
            spec,
            adversary,
            last_obs: Mutex::new(Vec::new()),
        })
    }

    /// The environment's sizes, bounds and names.
    #[getter]
    fn spec<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        spec_dict(py, &self.spec)
    }

    /// Whether a frozen adversary plays when `step` gets no adversary action.
    #[getter]
    fn has_adversary(&self) -> bool {
        self.adversary.is_some()
    }

    /// Starts an episode (`seed` reseeds the environment's stream); the first observation.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(
        &self,
        py: Python<'py>,
        seed: Option<u64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let mut env = self.env.lock().unwrap_or_else(|p| p.into_inner());
        let obs = env
            .reset(seed)
            .map_err(|e| Error::new_err(e.to_string()))?
            .to_vec();
        self.last_obs
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone_from(&obs);
        Ok(PyArray1::from_vec(py, obs))
    }

    /// One step: `(obs, reward, terminated, truncated, applied_protagonist, applied_adversary)`.
    /// `adversary` is the adversary's torque (clipped to ±D × max torque); None lets the
    /// frozen adversary act, or no adversary when there is none.
    #[pyo3(signature = (action, adversary=None))]
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &self,
        py: Python<'py>,
        action: PyReadonlyArray1<'py, f64>,
        adversary: Option<PyReadonlyArray1<'py, f64>>,
    ) -> PyResult<(
        Bound<'py, PyArray1<f64>>,
        f64,
        bool,
        bool,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<f64>>,
    )> {
        let action = action.as_slice()?;
        let mut last = self.last_obs.lock().unwrap_or_else(|p| p.into_inner());
        let adv: Vec<f64> = match (&adversary, &self.adversary) {
            (Some(a), _) => a.as_slice()?.to_vec(),
            (None, Some(actor)) if !last.is_empty() => {
                let mut a = vec![0.0; self.spec.adversary_dim];
                actor
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .act(&last, None, &mut a);
                a.iter_mut().for_each(|x| *x *= self.spec.adversary_bound);
                a
            }
            (None, _) => Vec::new(),
        };
        let mut env = self.env.lock().unwrap_or_else(|p| p.into_inner());
        let step = env
            .step(action, &adv)
            .map_err(|e| Error::new_err(e.to_string()))?;
        last.clear();
        last.extend_from_slice(step.obs);
        Ok((
            PyArray1::from_slice(py, step.obs),
            step.reward,
            step.terminated,
            step.truncated,
            PyArray1::from_slice(py, step.applied_protagonist),
            PyArray1::from_slice(py, step.applied_adversary),
        ))
    }

    /// The internal state (for the pendulum `[theta, thetadot]`).
    fn state<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        let env = self.env.lock().unwrap_or_else(|p| p.into_inner());
        PyArray1::from_vec(py, env.state())
    }

    /// Sets the internal state exactly; the matching observation.
    fn set_state<'py>(
        &self,
        py: Python<'py>,
        state: Vec<f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let mut env = self.env.lock().unwrap_or_else(|p| p.into_inner());
        let obs = env
            .set_state(&state)
            .map_err(|e| Error::new_err(e.to_string()))?
            .to_vec();
        self.last_obs
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone_from(&obs);
        Ok(PyArray1::from_vec(py, obs))
    }
}

/// The registered environments' names.
#[pyfunction]
fn env_names() -> Vec<String> {
    world::ENVIRONMENTS
        .iter()
        .map(|e| e.name.to_string())
        .collect()
}

/// Environment `name`'s parameters with `physics` over the defaults, every one filled in.
#[pyfunction]
#[pyo3(signature = (name, physics=None))]
fn env_parameters<'py>(
    py: Python<'py>,
    name: &str,
    physics: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let mut params = EnvParams::new();
    params.merge(opt_table(physics)?);
    let resolved = world::resolve(name, &params).map_err(|e| Error::new_err(e.to_string()))?;
    to_py(py, &resolved)
}

/// The run directory a policy path belongs to (`RUN`, `RUN/policy.safetensors` → `RUN`).
#[pyfunction]
fn run_dir_of(path: PathBuf) -> String {
    policy::run_dir_of(&path).display().to_string()
}

#[pymodule]
fn _ara3c(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("Error", m.py().get_type::<Error>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(train, m)?)?;
    m.add_function(wrap_pyfunction!(read_run_config, m)?)?;
    m.add_function(wrap_pyfunction!(resolve_config, m)?)?;
    m.add_function(wrap_pyfunction!(load_policy, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(attack, m)?)?;
    m.add_function(wrap_pyfunction!(robustness, m)?)?;
    m.add_function(wrap_pyfunction!(env_names, m)?)?;
    m.add_function(wrap_pyfunction!(env_parameters, m)?)?;
    m.add_function(wrap_pyfunction!(run_dir_of, m)?)?;
    m.add_function(wrap_pyfunction!(study_jobs, m)?)?;
    m.add_function(wrap_pyfunction!(study_step, m)?)?;
    m.add_class::<Agent>()?;
    m.add_class::<RustEnv>()?;
    Ok(())
}
