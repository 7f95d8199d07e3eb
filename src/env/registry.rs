//! The one table of environments: each entry gives a name, its parameter table, its spec and its
//! constructor. Adding an environment is one file that exports an [`EnvEntry`] plus one line in
//! [`ENVIRONMENTS`].
//!
//! Why the spec is its own function: the learner, the policy file and the run directory need the
//! spaces and bounds before (or without) stepping, and an environment served over the network may
//! be slow to build or absent; the spec comes from the parameters alone.

use super::params::EnvParams;
use super::perturb::Perturbations;
use super::{Env, EnvError, EnvSpec};
use crate::fields::Field;

/// A registered environment.
pub struct EnvEntry {
    pub name: &'static str,
    pub description: &'static str,
    /// Its parameters (`[physics]`): names, kinds, defaults, meanings.
    pub parameters: fn() -> Vec<Field>,
    /// Its spec from the parameters, without building it (validates the parameters).
    pub spec: fn(&EnvParams) -> Result<EnvSpec, EnvError>,
    /// Builds it at difficulty 0, unwrapped.
    pub make: fn(&EnvParams) -> Result<Box<dyn Env>, EnvError>,
    /// The parameters with every default filled in (aliases under their own names): what a
    /// run directory records, so that its `config.toml` says every value the run used.
    pub resolve: fn(&EnvParams) -> Result<EnvParams, EnvError>,
}

/// Every environment, in the order `ara3c env list` shows them.
// Full paths, so that adding an environment is this one line (and its `mod` line).
pub const ENVIRONMENTS: &[EnvEntry] = &[
    super::pendulum::V1,
    super::pendulum::V0,
    super::bandit::ENTRY,
    super::point_mass::ENTRY,
    super::rig::ENTRY,
];

/// The entry called `name`.
pub fn entry(name: &str) -> Result<&'static EnvEntry, EnvError> {
    ENVIRONMENTS.iter().find(|e| e.name == name).ok_or_else(|| {
        // The Python package names the environments it registers `py:<id>`.
        if name.starts_with(super::external::PYTHON_PREFIX) {
            EnvError::NotRegistered(name.to_string())
        } else {
            EnvError::Unknown(name.to_string())
        }
    })
}

/// Whether `name` is a registered environment (or a well-formed `dm-env-rpc://` or `rig://`
/// URL).
pub fn check_name(name: &str) -> Result<(), EnvError> {
    if crate::remote::is_remote(name) {
        return crate::remote::RemoteUrl::parse(name).map(|_| ());
    }
    if crate::rig::is_rig(name) {
        return crate::rig::RigUrl::parse(name).map(|_| ());
    }
    if super::external::is_external(name) {
        return Ok(());
    }
    entry(name).map(|_| ())
}

/// The spec of environment `name` with `params`, without building it. A remote environment's
/// spec is the server's (this connects, joins and leaves; its world settings are the URL's).
pub fn spec(name: &str, params: &EnvParams) -> Result<EnvSpec, EnvError> {
    if crate::remote::is_remote(name) {
        return crate::remote::remote_spec(name);
    }
    if crate::rig::is_rig(name) {
        return crate::rig::rig_spec(name, params);
    }
    if let Some(spec) = super::external::spec(name, params) {
        return spec;
    }
    (entry(name)?.spec)(params)
}

/// The parameters of environment `name` with every default filled in. A remote environment's
/// parameters are the server's (a rig's are its URL's and the rig's), so they are returned as
/// given.
pub fn resolve(name: &str, params: &EnvParams) -> Result<EnvParams, EnvError> {
    if crate::remote::is_remote(name) || crate::rig::is_rig(name) {
        return Ok(params.clone());
    }
    if let Some(spec) = super::external::spec(name, params) {
        return spec.map(|_| params.clone());
    }
    (entry(name)?.resolve)(params)
}

/// The parameter table of environment `name` (a remote environment declares none here: its
/// world settings go in the URL).
pub fn parameters(name: &str) -> Result<Vec<Field>, EnvError> {
    if crate::remote::is_remote(name) {
        return Ok(vec![]);
    }
    if crate::rig::is_rig(name) {
        // The trainer-side model's: its physics flags shape observations and rewards.
        return crate::rig::rig_parameters(name);
    }
    if super::external::is_external(name) {
        return Ok(vec![]);
    }
    Ok((entry(name)?.parameters)())
}

/// Builds environment `name` with `params`, wrapped in the active `perturb`ations (none: not
/// wrapped at all), its adversary bounded by `difficulty`. A `dm-env-rpc://` name connects to
/// that server (src/remote/): the world's physics come from the URL's settings. A `rig://`
/// name connects to a rig through rosbridge (src/rig/), one connection per call. An external
/// environment ([`super::external`]) is built by its registered factory.
pub fn make(
    name: &str,
    params: &EnvParams,
    perturb: &Perturbations,
    difficulty: f64,
) -> Result<Box<dyn Env>, EnvError> {
    let env = if crate::remote::is_remote(name) {
        crate::remote::make_remote(name, 0.0)?
    } else if crate::rig::is_rig(name) {
        crate::rig::make_rig(name, params)?
    } else if let Some(env) = super::external::make(name, params) {
        env?
    } else {
        (entry(name)?.make)(params)?
    };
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
