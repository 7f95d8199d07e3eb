//! The agents an algorithm trains: each named agent's networks with its global weights and
//! optimiser state, and the networks a config describes.
//!
//! The agents' stored form and action sampling are [`crate::policy::agents`] (below this
//! layer, shared with evaluation); they are re-exported here.

pub use crate::policy::agents::{
    f32_into, sample_actions, AgentNets, AgentParams, ADVERSARY, PROTAGONIST,
};

use crate::config::{ActionRobust, Algo, TrainConfig};
use crate::env::EnvSpec;
use crate::nn::optim::{Adam, Optimizer, OptimizerState, RmsProp};
use crate::nn::{Critic, GaussianActor};
use rand_chacha::ChaCha8Rng;

/// The networks a config describes for `spec`.
impl AgentNets {
    /// The protagonist's networks for `spec`: actions bounded by the actuator's limit.
    pub fn protagonist(cfg: &TrainConfig, spec: &EnvSpec) -> Self {
        Self::with_bound(cfg, spec.obs_dim, spec.action_dim, spec.action_bound())
    }

    /// The adversary's networks: normalised actions in [−1, 1], scaled by D·max_torque; under
    /// action-robust training (`action_robust = pr | nr`) actions in the protagonist's space,
    /// bounded by its bound (the max torque), which the worker mixes into the applied action.
    pub fn adversary(cfg: &TrainConfig, spec: &EnvSpec) -> Self {
        if cfg.action_robust == ActionRobust::None {
            Self::with_bound(cfg, spec.obs_dim, spec.adversary_dim, 1.0)
        } else {
            Self::with_bound(cfg, spec.obs_dim, spec.action_dim, spec.action_bound())
        }
    }

    fn with_bound(cfg: &TrainConfig, obs_dim: usize, action_dim: usize, bound: f64) -> Self {
        if cfg.algo == Algo::Ppo {
            // PPO's actor: a linear mean and a free log σ (CleanRL's `Agent`).
            return AgentNets {
                actor: GaussianActor::linear(
                    obs_dim,
                    action_dim,
                    &cfg.actor_hidden,
                    cfg.activation,
                    bound,
                ),
                critic: Critic::new(obs_dim, &cfg.critic_hidden, cfg.activation),
            };
        }
        AgentNets::new(
            obs_dim,
            action_dim,
            &cfg.actor_hidden,
            &cfg.critic_hidden,
            cfg.activation,
            bound,
        )
    }
}

/// The optimiser of one network of an agent: RMSProp (A3C, TF1-exact) or Adam (PPO). An enum,
/// not a trait object: the A3C update calls RMSProp's kernels directly (`rmsprop`), and a
/// checkpoint sees either through [`OptimizerState`].
#[derive(Clone, Debug, PartialEq)]
pub enum AgentOptimizer {
    RmsProp(RmsProp<f32>),
    Adam(Adam<f32>),
}

impl AgentOptimizer {
    fn inner(&self) -> &dyn Optimizer {
        match self {
            AgentOptimizer::RmsProp(o) => o,
            AgentOptimizer::Adam(o) => o,
        }
    }

    fn inner_mut(&mut self) -> &mut dyn Optimizer {
        match self {
            AgentOptimizer::RmsProp(o) => o,
            AgentOptimizer::Adam(o) => o,
        }
    }

    /// The RMSProp state, which a Hogwild agent keeps in atomics (None: Adam).
    pub fn rmsprop(&self) -> Option<&RmsProp<f32>> {
        match self {
            AgentOptimizer::RmsProp(o) => Some(o),
            AgentOptimizer::Adam(_) => None,
        }
    }

    /// One step of `params` from `grads`, the new values copied into `copy`.
    #[inline]
    pub fn step_into(&mut self, params: &mut [f32], grads: &[f32], copy: &mut [f32]) {
        match self {
            AgentOptimizer::RmsProp(o) => o.step_into(params, grads, copy),
            AgentOptimizer::Adam(o) => o.step_into(params, grads, copy),
        }
    }

    pub fn set_lr(&mut self, lr: f64) {
        self.inner_mut().set_lr(lr);
    }

    pub fn lr(&self) -> f64 {
        self.inner().lr()
    }
}

impl OptimizerState for AgentOptimizer {
    fn state(&self) -> Vec<(&'static str, &[f32])> {
        self.inner().state()
    }

    fn load_state(&mut self, name: &str, values: &[f32]) -> Result<(), String> {
        self.inner_mut().load_state(name, values)
    }
}

/// One agent of the global network: weights and the shared optimiser state. The original code
/// shares one optimiser (its accumulators) across workers; so do we.
#[derive(Clone, Debug, PartialEq)]
pub struct GlobalAgent {
    pub params: AgentParams,
    pub actor_opt: AgentOptimizer,
    pub critic_opt: AgentOptimizer,
}

impl GlobalAgent {
    /// Fresh weights N(0, init_std) (biases 0) from `rng`, actor first, and fresh optimisers.
    pub fn new(nets: &AgentNets, cfg: &TrainConfig, rng: &mut ChaCha8Rng) -> Self {
        let actor = nets.actor.mlp.init_params(rng, cfg.init_std);
        let critic = nets.critic.mlp.init_params(rng, cfg.init_std);
        GlobalAgent {
            actor_opt: AgentOptimizer::RmsProp(RmsProp::new(
                actor.len(),
                cfg.actor_lr,
                cfg.rmsprop_decay,
                cfg.rmsprop_eps,
            )),
            critic_opt: AgentOptimizer::RmsProp(RmsProp::new(
                critic.len(),
                cfg.critic_lr,
                cfg.rmsprop_decay,
                cfg.rmsprop_eps,
            )),
            params: AgentParams {
                actor,
                critic,
                obs_norm: None,
            },
        }
    }

    /// Each trained network by name, with its weights and its optimiser: what a checkpoint
    /// stores, so that it needs to know neither the networks nor the optimiser.
    pub fn networks(&self) -> [(&'static str, &[f32], &dyn OptimizerState); 2] {
        [
            ("actor", &self.params.actor, &self.actor_opt),
            ("critic", &self.params.critic, &self.critic_opt),
        ]
    }

    /// [`GlobalAgent::networks`], to restore them.
    pub fn networks_mut(&mut self) -> [(&'static str, &mut Vec<f32>, &mut dyn OptimizerState); 2] {
        [
            ("actor", &mut self.params.actor, &mut self.actor_opt),
            ("critic", &mut self.params.critic, &mut self.critic_opt),
        ]
    }
}

/// One named agent of a training state: its architecture and its global network.
#[derive(Clone, Debug, PartialEq)]
pub struct Agent {
    /// `protagonist`, `adversary` (the names a policy file knows) or, in a population,
    /// `adversary1`, `adversary2`, ….
    pub name: &'static str,
    pub nets: AgentNets,
    pub global: GlobalAgent,
}
