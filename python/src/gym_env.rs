//! A user's Gymnasium environment as an [`ara3c::env::Env`], so the Rust learners train on it
//! (`ara3c.train(env=make_env)`): each worker owns one instance and takes the GIL only for
//! `reset` and `step` (and to make and close it). `python/ara3c/_external.py` has checked the
//! spaces (1-D Box, symmetric action bounds, a time limit) and describes them here.
//!
//! Invariants:
//! - an exception raised by the user's environment never crashes anything: it becomes
//!   `EnvError::Raised` (with its message) for the library, which stops the run, and the
//!   original exception is kept in the shared [`Raised`] slot for `ara3c.train` to raise;
//! - the environment is protagonist-only: its spec has no adversary input (`adversary_dim` 0),
//!   so the library refuses AR-A3C on it (config validation) and a non-empty adversary action
//!   is an error (`check_step`).

use ara3c::env::external::{self, Factory, Registration};
use ara3c::env::{
    check_difficulty, check_outcome, check_step, names, ActionBox, Env, EnvError, EnvSpec, Step,
};
use numpy::{PyArray1, PyReadonlyArray1};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use std::sync::{Arc, Mutex};

/// The first exception the user's environment (or its factory) raised in this training.
pub type Raised = Arc<Mutex<Option<PyErr>>>;

/// What `_external.describe` found.
pub struct Description {
    pub name: String,
    pub obs_dim: usize,
    pub action_dim: usize,
    /// The action space's box (`action_low`, `action_high`).
    pub action: ActionBox,
    pub time_limit: usize,
    pub action_float32: bool,
}

impl Description {
    pub fn from_dict(name: String, d: &Bound<'_, PyDict>) -> PyResult<Self> {
        let get = |k: &str| -> PyResult<Bound<'_, PyAny>> {
            d.get_item(k)?.ok_or_else(|| {
                pyo3::exceptions::PyKeyError::new_err(format!("environment description: {k}"))
            })
        };
        Ok(Description {
            name,
            obs_dim: get("obs_dim")?.extract()?,
            action_dim: get("action_dim")?.extract()?,
            action: ActionBox::new(
                get("action_low")?.extract()?,
                get("action_high")?.extract()?,
            )
            .map_err(|e| pyo3::exceptions::PyValueError::new_err(format!("env: {e}")))?,
            time_limit: get("time_limit")?.extract()?,
            action_float32: get("action_float32")?.extract()?,
        })
    }

    fn spec(&self) -> EnvSpec {
        let numbered = |prefix: &str, n: usize| (0..n).map(|i| format!("{prefix}{i}")).collect();
        EnvSpec {
            name: self.name.clone(),
            obs_dim: self.obs_dim,
            action_dim: self.action_dim,
            adversary_dim: 0,
            action: self.action.clone(),
            adversary_bound: 0.0,
            time_limit: self.time_limit,
            seconds_per_step: None,
            // A Gymnasium environment exposes no state: the last observation stands for it.
            state_names: numbered("obs", self.obs_dim),
            action_names: numbered("action", self.action_dim),
            adversary_names: names(&[]),
        }
    }
}

/// Registers the environment `maker()` makes under `desc.name` for as long as the returned
/// guard lives.
pub fn register(desc: &Description, maker: Py<PyAny>, raised: Raised) -> PyResult<Registration> {
    let spec = desc.spec();
    let action_float32 = desc.action_float32;
    let maker = Arc::new(maker);
    let factory_spec = spec.clone();
    let factory: Factory = Arc::new(move || {
        Python::attach(|py| match maker.call0(py) {
            Ok(env) => Ok(Box::new(GymEnv {
                env: Some(env),
                spec: factory_spec.clone(),
                obs: Vec::with_capacity(factory_spec.obs_dim),
                action: vec![0.0; factory_spec.action_dim],
                action_float32,
                started: false,
                done: false,
                steps: 0,
                raised: raised.clone(),
            }) as Box<dyn Env>),
            Err(e) => Err(keep(py, &raised, e, "make_env()")),
        })
    });
    external::register(spec, factory).map_err(|e| crate::errors::Error::new_err(e.to_string()))
}

/// Keeps the first exception for `ara3c.train` to raise; the library gets its message.
fn keep(py: Python<'_>, raised: &Raised, e: PyErr, during: &str) -> EnvError {
    let text = format!("{} in {during}: {}", type_name(py, &e), e.value(py));
    raised
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .get_or_insert(e);
    EnvError::Raised(text)
}

fn type_name(py: Python<'_>, e: &PyErr) -> String {
    e.get_type(py)
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "an exception".into())
}

/// One worker's instance of the user's environment.
struct GymEnv {
    /// `None` only while being dropped.
    env: Option<Py<PyAny>>,
    spec: EnvSpec,
    obs: Vec<f64>,
    /// The clipped action sent to Python.
    action: Vec<f64>,
    action_float32: bool,
    started: bool,
    done: bool,
    /// Steps of the episode in play (for the errors that name one).
    steps: usize,
    raised: Raised,
}

impl GymEnv {
    /// Copies a Python observation into `self.obs` (float32 or float64 arrays directly, any
    /// other sequence through numpy), checking its length.
    fn read_obs(&mut self, obs: &Bound<'_, PyAny>) -> PyResult<()> {
        self.obs.clear();
        if let Ok(a) = obs.extract::<PyReadonlyArray1<'_, f32>>() {
            self.obs.extend(a.as_array().iter().map(|&x| x as f64));
        } else if let Ok(a) = obs.extract::<PyReadonlyArray1<'_, f64>>() {
            self.obs.extend(a.as_array().iter().copied());
        } else {
            let np = obs.py().import("numpy")?;
            let a = np.call_method1("asarray", (obs, "float64"))?;
            let a = a.call_method0("ravel")?;
            let a: PyReadonlyArray1<'_, f64> = a.extract()?;
            self.obs.extend(a.as_array().iter().copied());
        }
        if self.obs.len() != self.spec.obs_dim {
            return Err(crate::errors::Error::new_err(format!(
                "the environment returned an observation of {} values, but its observation space has {}",
                self.obs.len(),
                self.spec.obs_dim
            )));
        }
        Ok(())
    }
}

impl Env for GymEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<&[f64], EnvError> {
        let outcome = Python::attach(|py| -> PyResult<()> {
            let env = self.env.as_ref().expect("not dropped").clone_ref(py);
            let kwargs = PyDict::new(py);
            kwargs.set_item("seed", seed)?;
            let out = env.bind(py).call_method("reset", (), Some(&kwargs))?;
            let out = out.cast::<PyTuple>().map_err(|_| {
                crate::errors::Error::new_err("reset() must return (observation, info)")
            })?;
            self.read_obs(&out.get_item(0)?)
        });
        if let Err(e) = outcome {
            return Err(Python::attach(|py| keep(py, &self.raised, e, "reset()")));
        }
        check_outcome(&self.spec.name, &self.obs, 0.0, 0)?;
        self.started = true;
        self.done = false;
        self.steps = 0;
        Ok(&self.obs)
    }

    fn step(&mut self, protagonist: &[f64], adversary: &[f64]) -> Result<Step<'_>, EnvError> {
        check_step(&self.spec, protagonist, adversary, self.started, self.done)?;
        let b = &self.spec.action;
        for (i, (a, &p)) in self.action.iter_mut().zip(protagonist).enumerate() {
            *a = p.clamp(b.low[i], b.high[i]);
        }
        let outcome = Python::attach(|py| -> PyResult<(f64, bool, bool)> {
            let env = self.env.as_ref().expect("not dropped").clone_ref(py);
            let action = if self.action_float32 {
                let v: Vec<f32> = self.action.iter().map(|&a| a as f32).collect();
                PyArray1::from_vec(py, v).into_any()
            } else {
                PyArray1::from_slice(py, &self.action).into_any()
            };
            let out = env.bind(py).call_method1("step", (action,))?;
            let out = out.cast::<PyTuple>().map_err(|_| {
                crate::errors::Error::new_err(
                    "step() must return (observation, reward, terminated, truncated, info)",
                )
            })?;
            if out.len() != 5 {
                return Err(crate::errors::Error::new_err(format!(
                    "step() must return 5 values (observation, reward, terminated, truncated, info), got {}",
                    out.len()
                )));
            }
            self.read_obs(&out.get_item(0)?)?;
            let reward: f64 = out.get_item(1)?.extract()?;
            Ok((
                reward,
                out.get_item(2)?.is_truthy()?,
                out.get_item(3)?.is_truthy()?,
            ))
        });
        let (reward, terminated, truncated) = match outcome {
            Ok(v) => v,
            Err(e) => return Err(Python::attach(|py| keep(py, &self.raised, e, "step()"))),
        };
        self.steps += 1;
        check_outcome(&self.spec.name, &self.obs, reward, self.steps)?;
        self.done = terminated || truncated;
        Ok(Step {
            obs: &self.obs,
            reward,
            terminated,
            truncated,
            applied_protagonist: &self.action,
            applied_adversary: &[],
        })
    }

    fn state(&self) -> Vec<f64> {
        self.obs.clone()
    }

    fn set_state(&mut self, _state: &[f64]) -> Result<&[f64], EnvError> {
        Err(EnvError::InvalidState(format!(
            "{} is a Gymnasium environment: its state cannot be set",
            self.spec.name
        )))
    }

    fn set_difficulty(&mut self, difficulty: f64) -> Result<(), EnvError> {
        // No adversary input: the difficulty bounds nothing here.
        check_difficulty(difficulty)
    }
}

impl Drop for GymEnv {
    fn drop(&mut self) {
        if let Some(env) = self.env.take() {
            Python::attach(|py| {
                if let Ok(close) = env.bind(py).getattr("close") {
                    // A failing close() must not hide the run's outcome.
                    let _ = close.call0();
                }
            });
        }
    }
}
