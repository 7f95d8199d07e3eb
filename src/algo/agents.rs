//! The agents an algorithm trains and the one place actions are drawn.
//!
//! Why apart from any algorithm: the policy loader, evaluation and every training method share
//! these types. An algorithm decides how many agents there are and what they learn from; the
//! run directory, the checkpoint and the policy file only see named [`Agent`]s.

use crate::env::EnvSpec;
use crate::nn::optim::{OptimizerState, RmsProp};
use crate::nn::{Critic, GaussianActor};
use crate::run::config::{ActionRobust, TrainConfig};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// The name of the agent that controls the system (the one a policy file is played by).
pub const PROTAGONIST: &str = "protagonist";
/// The name of the agent that disturbs it (the first of a population: the others are
/// `adversary1`, `adversary2`, …, see [`super::methods::adversary_name`]).
pub const ADVERSARY: &str = "adversary";

/// The two networks of one agent (protagonist or adversary). Architecture only; weights live in
/// [`AgentParams`].
#[derive(Clone, Debug, PartialEq)]
pub struct AgentNets {
    pub actor: GaussianActor,
    pub critic: Critic,
}

impl AgentNets {
    /// The protagonist's networks for `spec`: actions bounded by the actuator's limit.
    pub fn protagonist(cfg: &TrainConfig, spec: &EnvSpec) -> Self {
        Self::with_bound(cfg, spec.obs_dim, spec.action_dim, spec.action_bound)
    }

    /// The adversary's networks: normalised actions in [−1, 1], scaled by D·max_torque; under
    /// action-robust training (`action_robust = pr | nr`) actions in the protagonist's space,
    /// bounded by its bound (the max torque), which the worker mixes into the applied action.
    pub fn adversary(cfg: &TrainConfig, spec: &EnvSpec) -> Self {
        if cfg.action_robust == ActionRobust::None {
            Self::with_bound(cfg, spec.obs_dim, spec.adversary_dim, 1.0)
        } else {
            Self::with_bound(cfg, spec.obs_dim, spec.action_dim, spec.action_bound)
        }
    }

    fn with_bound(cfg: &TrainConfig, obs_dim: usize, action_dim: usize, bound: f64) -> Self {
        AgentNets {
            actor: GaussianActor::new(
                obs_dim,
                action_dim,
                &cfg.actor_hidden,
                cfg.activation,
                bound,
            ),
            critic: Critic::new(obs_dim, &cfg.critic_hidden, cfg.activation),
        }
    }
}

/// One agent's weights, flat, in the layout of [`crate::nn::Mlp`].
#[derive(Clone, Debug, PartialEq)]
pub struct AgentParams {
    pub actor: Vec<f32>,
    pub critic: Vec<f32>,
}

/// One agent of the global network: weights and the shared RMSProp state. The original code
/// shares one optimiser (its accumulators) across workers; so do we.
#[derive(Clone, Debug, PartialEq)]
pub struct GlobalAgent {
    pub params: AgentParams,
    pub actor_opt: RmsProp<f32>,
    pub critic_opt: RmsProp<f32>,
}

impl GlobalAgent {
    /// Fresh weights N(0, init_std) (biases 0) from `rng`, actor first, and fresh optimisers.
    pub fn new(nets: &AgentNets, cfg: &TrainConfig, rng: &mut ChaCha8Rng) -> Self {
        let actor = nets.actor.mlp.init_params(rng, cfg.init_std);
        let critic = nets.critic.mlp.init_params(rng, cfg.init_std);
        GlobalAgent {
            actor_opt: RmsProp::new(
                actor.len(),
                cfg.actor_lr,
                cfg.rmsprop_decay,
                cfg.rmsprop_eps,
            ),
            critic_opt: RmsProp::new(
                critic.len(),
                cfg.critic_lr,
                cfg.rmsprop_decay,
                cfg.rmsprop_eps,
            ),
            params: AgentParams { actor, critic },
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

/// a = μ + σ·z, z ~ N(0, 1), clipped to ±bound; or μ itself when `rng` is None. Appends to `out`.
/// The one place where actions are drawn, for training and evaluation alike.
pub fn sample_actions(
    mu: &[f32],
    sigma: &[f32],
    bound: f32,
    rng: Option<&mut ChaCha8Rng>,
    out: &mut Vec<f32>,
) {
    match rng {
        None => out.extend_from_slice(mu),
        Some(rng) => out.extend(mu.iter().zip(sigma).map(|(&m, &s)| {
            let z: f32 = rng.sample(StandardNormal);
            (m + s * z).clamp(-bound, bound)
        })),
    }
}

/// Appends `src` to `dst` as f32: the environment speaks f64, the networks f32.
pub fn f32_into(src: &[f64], dst: &mut Vec<f32>) {
    dst.extend(src.iter().map(|&x| x as f32));
}
