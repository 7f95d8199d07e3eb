//! The agents' types as a policy file stores them, and the one place actions are drawn.
//!
//! Why apart from any algorithm: the policy loader, evaluation and every training method share
//! these types. An algorithm decides how many agents there are and what they learn from; the
//! run directory, the checkpoint and the policy file only see named agents.

use crate::nn::norm::ObsNorm;
use crate::nn::{Activation, Critic, GaussianActor};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// The name of the agent that controls the system (the one a policy file is played by).
pub const PROTAGONIST: &str = "protagonist";
/// The name of the agent that disturbs it (the first of a population: the others are
/// `adversary1`, `adversary2`, …, see `algo`'s population).
pub const ADVERSARY: &str = "adversary";

/// The two networks of one agent (protagonist or adversary). Architecture only; weights live in
/// [`AgentParams`].
#[derive(Clone, Debug, PartialEq)]
pub struct AgentNets {
    pub actor: GaussianActor,
    pub critic: Critic,
}

impl AgentNets {
    /// An actor with actions bounded by ±`bound` and a critic, both reading `obs_dim` values
    /// through the hidden layers given.
    pub fn new(
        obs_dim: usize,
        action_dim: usize,
        actor_hidden: &[usize],
        critic_hidden: &[usize],
        activation: Activation,
        bound: f64,
    ) -> Self {
        AgentNets {
            actor: GaussianActor::new(obs_dim, action_dim, actor_hidden, activation, bound),
            critic: Critic::new(obs_dim, critic_hidden, activation),
        }
    }
}

/// One agent's weights, flat, in the layout of [`crate::nn::Mlp`].
#[derive(Clone, Debug, PartialEq)]
pub struct AgentParams {
    pub actor: Vec<f32>,
    pub critic: Vec<f32>,
    /// The observation normaliser both networks read through (PPO's running statistics,
    /// frozen in a policy), or None: the networks read the raw observation.
    pub obs_norm: Option<ObsNorm>,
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
