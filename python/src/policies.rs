//! Trained policies from Python: `Agent` (the library's own forward pass), `load_policy` and
//! `run_dir_of`.

use crate::convert::choice;
use crate::errors::{py_err, Error};
use anyhow::Context;
use ara3c::run::policy::{self, Actor, StoredAgent};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;
use std::sync::Mutex;

/// One trained agent (the protagonist or an adversary) ready to act: the library's own forward
/// pass (`run::policy::Actor`), so its actions are `ara3c eval`'s.
#[pyclass(module = "ara3c._ara3c")]
pub(crate) struct Agent {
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
pub(crate) fn load_policy<'py>(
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

/// The run directory a policy path belongs to (`RUN`, `RUN/policy.safetensors` → `RUN`).
#[pyfunction]
pub(crate) fn run_dir_of(path: PathBuf) -> String {
    policy::run_dir_of(&path).display().to_string()
}
