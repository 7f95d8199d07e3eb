//! The one table of environments: each entry gives a name, its parameter table, its spec and its
//! constructor. Adding an environment is one file that exports an [`EnvEntry`] plus one line in
//! [`ENVIRONMENTS`].
//!
//! Why the spec is its own function: the learner, the policy file and the run directory need the
//! spaces and bounds before (or without) stepping; the spec comes from the parameters alone.
//!
//! Only the tasks this library implements are here. Names that mean more (an environment
//! registered at run time, a `dm-env-rpc://` server, a `rig://` rig) are resolved one layer up,
//! in [`crate::world`], which every layer above the environments calls.

use super::params::EnvParams;
use super::perturb::Perturbations;
use super::EnvSpec;
use super::{Env, EnvEntry, EnvError};
use crate::fields::Field;

/// Every environment, in the order `ara3c env list` shows them.
// Full paths, so that adding an environment is this one line (and its `mod` line).
pub const ENVIRONMENTS: &[EnvEntry] = &[
    super::pendulum::V1,
    super::pendulum::V0,
    super::bandit::ENTRY,
    super::point_mass::ENTRY,
    super::hover::ENTRY,
    super::rig::ENTRY,
    super::mujoco::INVERTED_PENDULUM_ENTRY,
    super::mujoco::HALF_CHEETAH_ENTRY,
    super::mujoco::HOPPER_ENTRY,
    super::mujoco::WALKER2D_ENTRY,
    super::mujoco::ANT_ENTRY,
];

/// The entry called `name`.
pub fn entry(name: &str) -> Result<&'static EnvEntry, EnvError> {
    ENVIRONMENTS.iter().find(|e| e.name == name).ok_or_else(|| {
        // The Python package names the environments it registers `py:<id>`.
        if name.starts_with(super::PYTHON_PREFIX) {
            EnvError::NotRegistered(name.to_string())
        } else {
            EnvError::Unknown(name.to_string())
        }
    })
}

/// Whether `name` is a registered environment.
pub fn check_name(name: &str) -> Result<(), EnvError> {
    entry(name).map(|_| ())
}

/// The spec of registered environment `name` with `params`, without building it.
pub fn spec(name: &str, params: &EnvParams) -> Result<EnvSpec, EnvError> {
    (entry(name)?.spec)(params)
}

/// The parameters of registered environment `name` with every default filled in.
pub fn resolve(name: &str, params: &EnvParams) -> Result<EnvParams, EnvError> {
    (entry(name)?.resolve)(params)
}

/// The parameter table of registered environment `name`.
pub fn parameters(name: &str) -> Result<Vec<Field>, EnvError> {
    Ok((entry(name)?.parameters)())
}

/// Builds registered environment `name` with `params`, wrapped in the active `perturb`ations
/// (none: not wrapped at all), its adversary bounded by `difficulty`.
pub fn make(
    name: &str,
    params: &EnvParams,
    perturb: &Perturbations,
    difficulty: f64,
) -> Result<Box<dyn Env>, EnvError> {
    finish((entry(name)?.make)(params)?, perturb, difficulty)
}

/// An environment as every constructor hands it out: wrapped in the active `perturb`ations,
/// its adversary bounded by `difficulty`.
pub fn finish(
    env: Box<dyn Env>,
    perturb: &Perturbations,
    difficulty: f64,
) -> Result<Box<dyn Env>, EnvError> {
    let mut env = perturb.wrap(env)?;
    env.set_difficulty(difficulty)?;
    Ok(env)
}

/// Every environment's parameters, each name once (the first environment's default and help
/// win): what the command line offers as flags.
pub fn all_parameters() -> Vec<Field> {
    let mut out: Vec<Field> = vec![];
    for e in ENVIRONMENTS {
        for f in (e.parameters)() {
            if !out.iter().any(|o| o.name == f.name) {
                out.push(f);
            }
        }
    }
    out
}
