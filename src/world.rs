//! The world resolver: what an environment *name* means, for every layer above the
//! environments. A name is a registered task (`pendulum-v1`), an environment registered at run
//! time by an embedding program ([`crate::env::external`], e.g. `py:Pendulum-v1`), a
//! `dm-env-rpc://HOST:PORT?…` server ([`crate::remote`]) or a `rig://ws://HOST:PORT?…` rig over
//! rosbridge ([`crate::rig`]).
//!
//! Why apart from [`crate::env::registry`]: the registry is the plain table of the tasks this
//! library implements and knows nothing of networks; the URL schemes are built on top of it
//! (a served world and a rig's model are registered tasks). Routing names here keeps every
//! arrow pointing down: `env` ← `remote`, `rig` ← `world` ← config, training, experiments.

use crate::env::params::EnvParams;
use crate::env::perturb::Perturbations;
use crate::env::randomize::Randomize;
use crate::env::{external, registry, Env, EnvError, EnvSpec};
use crate::fields::Field;

pub use crate::env::registry::{all_parameters, entry, ENVIRONMENTS};

/// Whether `name` is a world this library can resolve: a registered environment, an external
/// one, or a well-formed `dm-env-rpc://` or `rig://` URL.
pub fn check_name(name: &str) -> Result<(), EnvError> {
    if crate::remote::is_remote(name) {
        return crate::remote::RemoteUrl::parse(name).map(|_| ());
    }
    if crate::rig::is_rig(name) {
        return crate::rig::RigUrl::parse(name).map(|_| ());
    }
    if external::is_external(name) {
        return Ok(());
    }
    registry::check_name(name)
}

/// The spec of world `name` with `params`, without building it. A remote environment's
/// spec is the server's (this connects, joins and leaves; its world settings are the URL's).
pub fn spec(name: &str, params: &EnvParams) -> Result<EnvSpec, EnvError> {
    if crate::remote::is_remote(name) {
        return crate::remote::remote_spec(name);
    }
    if crate::rig::is_rig(name) {
        return crate::rig::rig_spec(name, params);
    }
    if let Some(spec) = external::spec(name, params) {
        return spec;
    }
    registry::spec(name, params)
}

/// The parameters of world `name` with every default filled in. A remote environment's
/// parameters are the server's (a rig's are its URL's and the rig's), so they are returned as
/// given.
pub fn resolve(name: &str, params: &EnvParams) -> Result<EnvParams, EnvError> {
    if crate::remote::is_remote(name) || crate::rig::is_rig(name) {
        return Ok(params.clone());
    }
    if let Some(spec) = external::spec(name, params) {
        return spec.map(|_| params.clone());
    }
    registry::resolve(name, params)
}

/// The parameter table of world `name` (a remote environment declares none here: its world
/// settings go in the URL; an external one is configured where it is made).
/// The learners' defaults of task `name` where they differ from the config's (pendulum
/// units): registered tasks only.
pub fn learning_defaults(name: &str) -> Option<crate::env::LearningDefaults> {
    registry::entry(name).ok().and_then(|e| e.learning)
}

pub fn parameters(name: &str) -> Result<Vec<Field>, EnvError> {
    if crate::remote::is_remote(name) {
        return Ok(vec![]);
    }
    if crate::rig::is_rig(name) {
        // The trainer-side model's: its physics flags shape observations and rewards.
        return crate::rig::rig_parameters(name);
    }
    if external::is_external(name) {
        return Ok(vec![]);
    }
    registry::parameters(name)
}

/// Builds world `name` with `params`, wrapped in the active `perturb`ations (none: not wrapped
/// at all), its adversary bounded by `difficulty`. A `dm-env-rpc://` name connects to that
/// server: the world's physics come from the URL's settings. A `rig://` name connects to a rig
/// through rosbridge, one connection per call. An external environment is built by its
/// registered factory.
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
    } else if let Some(env) = external::make(name, params) {
        env?
    } else {
        return registry::make(name, params, perturb, difficulty);
    };
    registry::finish(env, perturb, difficulty)
}

/// Checks the `[randomize]` ranges `r` against world `name` with parameters `base`
/// ([`Randomize::validate`] with this world's parameter table and spec).
pub fn check_randomize(r: &Randomize, name: &str, base: &EnvParams) -> Result<(), EnvError> {
    if r.is_empty() {
        return Ok(());
    }
    r.validate(name, base, &parameters(name)?, &|p| spec(name, p))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::external::{register, Factory};
    use crate::env::registry as local;
    use crate::world as registry;
    use std::sync::Arc;

    /// pendulum-v1 under another name: the world resolver serves it while registered, and not after.
    #[test]
    fn registered_environments_resolve_by_name_until_dropped() {
        let mut spec = registry::spec("pendulum-v1", &EnvParams::new()).unwrap();
        spec.name = "test-external-pendulum".into();
        let make: Factory = Arc::new(|| {
            local::make(
                "pendulum-v1",
                &EnvParams::new(),
                &Perturbations::default(),
                0.0,
            )
        });
        let reg = register(spec.clone(), make.clone()).unwrap();
        assert_eq!(
            registry::spec("test-external-pendulum", &EnvParams::new()).unwrap(),
            spec
        );
        let mut env = registry::make(
            "test-external-pendulum",
            &EnvParams::new(),
            &Perturbations::default(),
            0.0,
        )
        .unwrap();
        assert_eq!(env.reset(Some(1)).unwrap().len(), 3);
        assert!(registry::check_name("test-external-pendulum").is_ok());
        // One name, one registration; built-in names are refused.
        assert!(register(spec.clone(), make.clone()).is_err());
        let mut builtin = spec.clone();
        builtin.name = "pendulum-v1".into();
        assert!(register(builtin, make.clone()).is_err());
        // No [physics] for an external environment.
        let mut params = EnvParams::new();
        params.set("m", 1.0);
        let e = registry::spec("test-external-pendulum", &params).unwrap_err();
        assert!(e.to_string().contains("no [physics]"), "{e}");
        drop(reg);
        assert!(registry::check_name("test-external-pendulum").is_err());
    }
}
