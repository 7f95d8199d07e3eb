//! What `ara3c serve` serves: the environment, its parameters and perturbations, and the
//! server's limits.

use crate::env::params::EnvParams;
use crate::env::perturb::Perturbations;
use crate::env::registry;

/// More worlds than this at once are refused (each is an environment in memory).
pub const MAX_WORLDS: usize = 1024;
/// The largest request the server decodes; an action is a few bytes.
pub const MAX_MESSAGE_BYTES: usize = 1 << 20;

/// What is served: the environment name, the parameters and perturbations every world starts
/// from, and the difficulty when CreateWorld gives none.
#[derive(Clone, Debug)]
pub struct ServeConfig {
    pub env: String,
    /// The environment's parameters (`[physics]`); world settings are merged over them.
    pub physics: EnvParams,
    /// The perturbation wrappers every world is built with; world settings may change them.
    pub perturb: Perturbations,
    pub difficulty: f64,
    /// When set, every stream must carry `authorization: Bearer <token>`.
    pub token: Option<String>,
}

impl ServeConfig {
    /// Checks that the served environment can be built (name, parameters, perturbations,
    /// difficulty).
    pub fn validate(&self) -> Result<(), crate::env::EnvError> {
        registry::check_name(&self.env)?;
        registry::make(&self.env, &self.physics, &self.perturb, self.difficulty).map(|_| ())
    }
}
