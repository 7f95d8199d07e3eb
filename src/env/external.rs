//! Environments supplied from outside the registry at run time: a program that embeds the
//! library (the Python package's `ara3c.train(env=make_env)`, a Rust user's own simulator)
//! registers a name with a spec and a factory, and from then on every part of the library that
//! resolves `cfg.env` (config validation, the trainer's workers, evaluation during training,
//! the policy file's metadata) finds it by that name, exactly as it finds `pendulum-v1`.
//!
//! Why a process-wide table rather than a factory passed down to the trainer: the environment
//! is named in a dozen places (validation, specs, the evaluator, policy metadata, resume
//! checks), all through [`crate::world`]; one lookup there reaches them all, and the run
//! directory still records a plain name. The registration lives as long as its
//! [`Registration`] guard, so a finished `train` call leaves nothing behind.
//!
//! An external environment has no `[physics]` parameters (its factory configures it) and, as
//! [`EnvSpec`] says, may have no adversary channel (`adversary_dim = 0`): then only
//! protagonist-only training (`algo = a3c`) runs on it.

use super::{Env, EnvError, EnvSpec};
use std::sync::{Arc, Mutex};

pub use super::PYTHON_PREFIX;

/// Builds one instance of an external environment (one per worker, one per evaluation).
pub type Factory = Arc<dyn Fn() -> Result<Box<dyn Env>, EnvError> + Send + Sync>;

#[derive(Clone)]
struct Entry {
    name: String,
    spec: EnvSpec,
    make: Factory,
}

static EXTERNAL: Mutex<Vec<Entry>> = Mutex::new(Vec::new());

fn table() -> std::sync::MutexGuard<'static, Vec<Entry>> {
    EXTERNAL.lock().unwrap_or_else(|p| p.into_inner())
}

/// Keeps an external environment registered; dropping it removes the name.
#[must_use = "the environment is unregistered when the Registration is dropped"]
pub struct Registration {
    name: String,
}

impl Registration {
    pub fn name(&self) -> &str {
        &self.name
    }
}

impl Drop for Registration {
    fn drop(&mut self) {
        table().retain(|e| e.name != self.name);
    }
}

/// Registers `make` under `spec.name`. The name must not be a registered environment, a URL
/// (a name with a scheme), or an external environment registered already (two trainings
/// at once must use two names).
pub fn register(spec: EnvSpec, make: Factory) -> Result<Registration, EnvError> {
    let name = spec.name.clone();
    // A name with a scheme (`dm-env-rpc://`, `rig://`) is a URL the world resolver routes.
    let taken = super::registry::entry(&name).is_ok() || name.contains("://");
    if name.is_empty() || taken {
        return Err(EnvError::InvalidParameter {
            name: "env".into(),
            reason: format!(
                "`{name}` cannot name an external environment (empty, or a registered environment's name)"
            ),
        });
    }
    let mut t = table();
    if t.iter().any(|e| e.name == name) {
        return Err(EnvError::InvalidParameter {
            name: "env".into(),
            reason: format!("an environment called `{name}` is already registered (by a training still running?): give this one another name"),
        });
    }
    t.push(Entry {
        name: name.clone(),
        spec,
        make,
    });
    Ok(Registration { name })
}

/// Whether `name` is a registered external environment.
pub fn is_external(name: &str) -> bool {
    table().iter().any(|e| e.name == name)
}

fn no_parameters(name: &str, params: &super::params::EnvParams) -> Result<(), EnvError> {
    match params.0.iter().next() {
        None => Ok(()),
        Some((key, _)) => Err(EnvError::InvalidParameter {
            name: key.to_string(),
            reason: format!("{name} is an external environment: it takes no [physics] parameters (configure it where it is made)"),
        }),
    }
}

/// The spec of external environment `name`, if there is one (parameters must be empty).
pub(crate) fn spec(
    name: &str,
    params: &super::params::EnvParams,
) -> Option<Result<EnvSpec, EnvError>> {
    let spec = table().iter().find(|e| e.name == name)?.spec.clone();
    Some(no_parameters(name, params).map(|()| spec))
}

/// A new instance of external environment `name`, if there is one.
pub(crate) fn make(
    name: &str,
    params: &super::params::EnvParams,
) -> Option<Result<Box<dyn Env>, EnvError>> {
    // The factory runs outside the table's lock: it may be slow (a Python constructor).
    let make = table().iter().find(|e| e.name == name)?.make.clone();
    Some(no_parameters(name, params).and_then(|()| make()))
}
