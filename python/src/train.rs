//! Training from Python: `train` (with a per-episode callback and a user's Gymnasium
//! environment), and the configs it would train with or did.

use crate::blocking::interruptible;
use crate::convert::{dict_to_toml, to_py};
use crate::errors::py_err;
use crate::gym_env;
use ara3c::algo::EpisodeRecord;
use ara3c::interrupt;
use ara3c::run::observer::RunObserver;
use ara3c::run::{self, presets, RunOptions, Summary};
use pyo3::exceptions::PyKeyboardInterrupt;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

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
pub(crate) fn train<'py>(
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
            "interrupted after {}; checkpoint saved. Continue with: ara3c.train({}resume={dir_text:?})",
            summary.progress().replace(" of its ", " of "),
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
pub(crate) fn read_run_config<'py>(py: Python<'py>, dir: PathBuf) -> PyResult<Bound<'py, PyAny>> {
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
pub(crate) fn resolve_config<'py>(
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
