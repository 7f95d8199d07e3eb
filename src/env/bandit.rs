//! A one-step game with a known optimum, to prove the learner converges: the observation is
//! `[1]`, the protagonist's action a ∈ [−2, 2] and the adversary's b ∈ ±D·2 earn
//! r = −(a + b − target)², and the episode ends after one step (terminated). Without an adversary
//! the best action is `target`; with one, the adversary's best reply to μ is to push away from
//! the target by its whole bound, and the protagonist's best action is still `target`.

use super::params::EnvParams;
use super::EnvEntry;
use super::{check_difficulty, check_step, names, ActionBox, Env, EnvError, EnvSpec, Step};
use crate::fields::Field;

/// The best action; far enough inside ±2 that clipping the sampled actions biases nothing.
pub const TARGET: f64 = 0.5;

pub struct Bandit {
    spec: EnvSpec,
    obs: [f64; 1],
    applied_p: [f64; 1],
    applied_a: [f64; 1],
    started: bool,
    done: bool,
}

/// The bandit has no parameters: its table is empty, so any `[physics]` key is an error.
pub fn fields() -> Vec<Field> {
    vec![]
}

fn spec(name: &str) -> EnvSpec {
    EnvSpec {
        name: name.to_string(),
        obs_dim: 1,
        action_dim: 1,
        adversary_dim: 1,
        action: ActionBox::symmetric(2.0, 1),
        adversary_bound: 0.0,
        time_limit: 1,
        seconds_per_step: None,
        state_names: vec![],
        action_names: names(&["a"]),
        adversary_names: names(&["b"]),
    }
}

/// Refuses any parameter (the bandit has none), naming it.
fn check_params(p: &EnvParams) -> Result<(), EnvError> {
    p.parse::<serde::de::IgnoredAny>("bandit", &fields(), &[])
        .map(|_| ())
}

/// The bandit in the registry.
pub const ENTRY: EnvEntry = EnvEntry {
    name: "bandit",
    description:
        "one-step game with a known optimum (best action 0.5), for testing learners; no parameters",
    parameters: fields,
    spec: |p| check_params(p).map(|_| spec("bandit")),
    make: |p| {
        check_params(p)?;
        Ok(Box::new(Bandit::new("bandit")))
    },
    resolve: |p| check_params(p).map(|_| EnvParams::new()),
    card: None,
    learning: None,
};

impl Bandit {
    pub fn new(name: &str) -> Self {
        Bandit {
            spec: spec(name),
            obs: [1.0],
            applied_p: [0.0],
            applied_a: [0.0],
            started: false,
            done: false,
        }
    }
}

impl Env for Bandit {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, _seed: Option<u64>) -> Result<&[f64], EnvError> {
        self.started = true;
        self.done = false;
        Ok(&self.obs)
    }

    fn step(&mut self, protagonist: &[f64], adversary: &[f64]) -> Result<Step<'_>, EnvError> {
        check_step(&self.spec, protagonist, adversary, self.started, self.done)?;
        let a = protagonist[0].clamp(-2.0, 2.0);
        let bound = self.spec.adversary_bound;
        let b = adversary.first().map_or(0.0, |b| b.clamp(-bound, bound));
        self.applied_p = [a];
        self.applied_a = [b];
        self.done = true;
        Ok(Step {
            obs: &self.obs,
            reward: -(a + b - TARGET).powi(2),
            terminated: true,
            truncated: false,
            applied_protagonist: &self.applied_p,
            applied_adversary: &self.applied_a,
        })
    }

    fn state(&self) -> Vec<f64> {
        vec![]
    }

    fn set_state(&mut self, state: &[f64]) -> Result<&[f64], EnvError> {
        if !state.is_empty() {
            return Err(EnvError::InvalidState(
                "the bandit has no state: pass []".into(),
            ));
        }
        self.reset(None)
    }

    fn set_difficulty(&mut self, difficulty: f64) -> Result<(), EnvError> {
        check_difficulty(difficulty)?;
        self.spec.adversary_bound = difficulty * 2.0;
        Ok(())
    }
}
