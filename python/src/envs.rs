//! Registered environments from Python: `RustEnv` (stepped, optionally against a frozen
//! adversary), their names and their parameters.

use crate::convert::{opt_table, to_py};
use crate::errors::{py_err, Error};
use ara3c::env::perturb::Perturbations;
use ara3c::env::{params::EnvParams, Env, EnvSpec};
use ara3c::run::policy::{self, Actor};
use ara3c::world;
use numpy::{PyArray1, PyReadonlyArray1};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;
use std::sync::Mutex;

/// A registered environment (`ara3c env list`) with its perturbation wrappers, stepped from
/// Python: the core of `ara3c.gym` and `ara3c.pettingzoo`. With a frozen adversary policy,
/// `step` without an adversary action lets that adversary act (its mean, scaled by
/// D × max torque, as `ara3c eval --adversary RUN` plays it).
#[pyclass(module = "ara3c._ara3c")]
pub(crate) struct RustEnv {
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
    // The policy's bound (±this on every value) and the environment's box it maps onto.
    d.set_item("action_bound", s.action_bound())?;
    d.set_item("action_low", &s.action.low)?;
    d.set_item("action_high", &s.action.high)?;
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
pub(crate) fn env_names() -> Vec<String> {
    world::ENVIRONMENTS
        .iter()
        .map(|e| e.name.to_string())
        .collect()
}

/// Environment `name`'s parameters with `physics` over the defaults, every one filled in.
#[pyfunction]
#[pyo3(signature = (name, physics=None))]
pub(crate) fn env_parameters<'py>(
    py: Python<'py>,
    name: &str,
    physics: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let mut params = EnvParams::new();
    params.merge(opt_table(physics)?);
    let resolved = world::resolve(name, &params).map_err(|e| Error::new_err(e.to_string()))?;
    to_py(py, &resolved)
}
