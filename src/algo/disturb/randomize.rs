//! The world a worker's episode is played in: domain randomisation and the observation history.
//!
//! - **Domain randomisation** (`[randomize]`; see [`crate::env::randomize`]): [`TrainingEnv`]
//!   rebuilds the episode's environment from freshly drawn parameters.
//! - **Observation history** (`obs_history = k`; [`crate::env::wrappers::ObsHistory`]): the
//!   agents read the last k observations; [`training_spec`] is the spec they see.

use crate::config::TrainConfig;
use crate::env::params::EnvParams;
use crate::env::wrappers::{stacked_spec, ObsHistory};
use crate::env::{Env, EnvError, EnvSpec};
use crate::world;
use anyhow::Result;
use rand_chacha::ChaCha8Rng;

/// The spec the agents see: the environment's, with `obs_history` observations stacked.
pub fn training_spec(cfg: &TrainConfig, spec: &EnvSpec) -> EnvSpec {
    if cfg.obs_history > 1 {
        stacked_spec(spec, cfg.obs_history)
    } else {
        spec.clone()
    }
}

/// How a worker builds its environment from parameters: in training [`registry_env`]; a test
/// passes an environment of its own (one that fails on chosen steps, say).
pub type MakeEnv<'a> = dyn Fn(&EnvParams) -> Result<Box<dyn Env>, EnvError> + Sync + 'a;

/// Environment `cfg.env` with `params` and the run's perturbations, from the registry.
pub fn registry_env(cfg: &TrainConfig, params: &EnvParams) -> Result<Box<dyn Env>, EnvError> {
    world::make(&cfg.env, params, &cfg.perturb, 0.0)
}

/// Builds the environment with `params`, wrapped in the observation history when
/// `obs_history > 1`.
fn build(cfg: &TrainConfig, params: &EnvParams, make: &MakeEnv) -> Result<Box<dyn Env>> {
    let env = make(params)?;
    Ok(if cfg.obs_history > 1 {
        Box::new(ObsHistory::new(env, cfg.obs_history))
    } else {
        env
    })
}

/// A worker's environment: built once, or, under domain randomisation, rebuilt for every
/// episode from parameters drawn over `[physics]`. Drawing and building a pendulum (a table
/// parse and a few allocations) measured 5 µs per episode (release build, loaded 2-core
/// machine), about 1 % of an episode's training (200 steps at ~2 µs), so it is not cached.
pub struct TrainingEnv<'a> {
    env: Box<dyn Env>,
    params: EnvParams,
    make: &'a MakeEnv<'a>,
}

impl<'a> TrainingEnv<'a> {
    pub fn new(cfg: &TrainConfig, make: &'a MakeEnv<'a>) -> Result<Self> {
        Ok(TrainingEnv {
            env: build(cfg, &cfg.physics, make)?,
            params: cfg.physics.clone(),
            make,
        })
    }

    /// The environment of the next episode: the same one, or under `[randomize]` a new one
    /// with parameters drawn from `rng` (the episode stream). With `randomize` false (a planned
    /// episode) it is the nominal world, `[physics]`, and nothing is drawn.
    pub fn for_episode(
        &mut self,
        cfg: &TrainConfig,
        rng: &mut ChaCha8Rng,
        randomize: bool,
    ) -> Result<&mut dyn Env> {
        if !cfg.randomize.is_empty() {
            if randomize {
                cfg.randomize.draw(&cfg.physics, rng, &mut self.params);
                self.env = build(cfg, &self.params, self.make)?;
            } else if self.params != cfg.physics {
                self.params = cfg.physics.clone();
                self.env = build(cfg, &self.params, self.make)?;
            }
        }
        Ok(self.env.as_mut())
    }

    /// The environment of the episode in progress (the last [`TrainingEnv::for_episode`]).
    pub fn current(&mut self) -> &mut dyn Env {
        self.env.as_mut()
    }
}
