//! Who acts: the [`Controller`] interface every player of an episode implements (a trained
//! policy, the planner's oracle), and [`Actor`], a loaded agent ready to act.

use super::agents::{f32_into, sample_actions};
use super::file::StoredAgent;
use crate::env::Env;
use crate::nn::{ActorHead, Workspace};
use rand_chacha::ChaCha8Rng;

/// A protagonist (or adversary) ready to act.
pub struct Actor {
    pub agent: StoredAgent,
    ws: Workspace<f32>,
    critic_ws: Workspace<f32>,
    obs: Vec<f32>,
    mu: Vec<f32>,
    sigma: Vec<f32>,
    actions: Vec<f32>,
    /// The rescaled action when the agent acts on an asymmetric box.
    env_action: Vec<f64>,
    scratch: Vec<f64>,
}

impl Actor {
    pub fn new(agent: StoredAgent) -> Self {
        let dim = agent.nets.actor.action_dim;
        Actor {
            ws: Workspace::new(&agent.nets.actor.mlp),
            critic_ws: Workspace::new(&agent.nets.critic.mlp),
            obs: Vec::new(),
            mu: vec![0.0; dim],
            sigma: vec![0.0; dim],
            actions: Vec::with_capacity(dim),
            env_action: Vec::with_capacity(dim),
            scratch: Vec::with_capacity(dim),
            agent,
        }
    }

    pub fn obs_dim(&self) -> usize {
        self.agent.nets.actor.mlp.input_dim()
    }

    pub fn action_dim(&self) -> usize {
        self.agent.nets.actor.action_dim
    }

    /// μ(s) (deterministic, `rng` = None) or a sample of π(·|s) clipped to the bound, in the
    /// environment's units (rescaled onto the action box when the agent has one).
    pub fn act(&mut self, obs: &[f64], rng: Option<&mut ChaCha8Rng>, out: &mut [f64]) {
        self.read(obs);
        let actor = &self.agent.nets.actor;
        actor.act(
            &self.agent.params.actor,
            &self.obs,
            &mut self.ws,
            &mut self.mu,
            &mut self.sigma,
        );
        self.actions.clear();
        sample_actions(
            &self.mu,
            &self.sigma,
            actor.bound as f32,
            rng,
            &mut self.actions,
        );
        if actor.head == ActorHead::Linear {
            // A linear head's mean is unbounded: played clipped, as Gymnasium's `ClipAction`.
            let b = actor.bound as f32;
            self.actions.iter_mut().for_each(|a| *a = a.clamp(-b, b));
        }
        match &self.agent.action {
            None => {
                for (o, &a) in out.iter_mut().zip(&self.actions) {
                    *o = a as f64;
                }
            }
            Some(b) => {
                self.scratch.clear();
                self.scratch.extend(self.actions.iter().map(|&a| a as f64));
                let env = b.to_env(&self.scratch, &mut self.env_action);
                out.iter_mut().zip(env).for_each(|(o, &a)| *o = a);
            }
        }
    }

    /// The networks' input for `obs`: the observation, through the agent's normaliser if it
    /// has one.
    fn read(&mut self, obs: &[f64]) {
        self.obs.clear();
        match &self.agent.params.obs_norm {
            None => f32_into(obs, &mut self.obs),
            Some(n) => n.normalize_into(obs, &mut self.obs),
        }
    }

    /// V(s) of the agent's critic.
    pub fn value(&mut self, obs: &[f64]) -> f64 {
        self.read(obs);
        self.agent
            .nets
            .critic
            .value(&self.agent.params.critic, &self.obs, &mut self.critic_ws) as f64
    }
}

/// Who plays the protagonist during evaluation: a trained policy ([`Actor`]) or a reference
/// controller such as the card's oracle (`crate::planning`), which may read the
/// environment's true state where a policy only sees its observation.
pub trait Controller {
    /// Called before every episode's first action.
    fn begin_episode(&mut self) {}
    /// Writes the action for `obs` into `out`; `env` is the world being played (after the
    /// previous step), for controllers that are privileged to read its state.
    fn act(&mut self, obs: &[f64], env: &dyn Env, rng: Option<&mut ChaCha8Rng>, out: &mut [f64]);
    /// How many observations it reads stacked (1 = just the current one).
    fn obs_history(&self) -> usize {
        1
    }
    /// The observation and action sizes it was built for.
    fn dims(&self) -> (usize, usize);
}

impl Controller for Actor {
    fn act(&mut self, obs: &[f64], _env: &dyn Env, rng: Option<&mut ChaCha8Rng>, out: &mut [f64]) {
        Actor::act(self, obs, rng, out)
    }
    fn obs_history(&self) -> usize {
        self.agent.obs_history
    }
    fn dims(&self) -> (usize, usize) {
        (self.obs_dim(), self.action_dim())
    }
}
