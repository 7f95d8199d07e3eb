//! The disturbers: what acts against the protagonist in training, one file each, and the
//! per-step composition of them into what the environment gets.
//!
//! Each is switched by a config option and off by default (then the worker does exactly what
//! plain AR-A3C / A3C does, bit for bit):
//!
//! - **Population of adversaries** (`adversaries = n`): [`population`].
//! - **Action-robust MDPs** (`action_robust = "pr" | "nr"`, `alpha`): [`action_robust`].
//! - **Domain randomisation** (`[randomize]`) and the **observation history**
//!   (`obs_history = k`): [`randomize`].
//! - **Planned adversary** (`planned_adversary = p`, `plan_every`; pendulums): [`planned`].
//! - **Adaptive difficulty** (`curriculum = "adaptive"`): in [`super::schedule::adapt`].
//!
//! A learner does not branch on them: an episode's [`Disturbance`] is drawn when it starts
//! (`super::slots`), and every step [`Disturbers::actions`] says what the environment gets
//! from the protagonist's and the learned adversary's actions.
//!
//! Random streams: stream 3 of an episode (the episode stream) is drawn in a fixed order: the
//! adversary's index (when n > 1), then the randomised parameters (in name order), then the
//! planned adversary's coin (when p > 0), then one coin per step under PR. Streams 0–2 (reset,
//! protagonist, adversary) are untouched, so with every option at its default a run is the same
//! as before these options existed.

pub mod action_robust;
pub mod planned;
pub mod population;
pub mod randomize;

pub use action_robust::robust_action;
pub use population::{adversary_name, draw_adversary, population, MAX_ADVERSARIES};
pub use randomize::{registry_env, training_spec, MakeEnv, TrainingEnv};

use crate::config::{ActionRobust, TrainConfig};
use crate::env::{Env, EnvSpec};
use anyhow::Result;
use planned::PlannedAdversary;
use rand_chacha::ChaCha8Rng;

/// The episode's random stream that the disturbers draw from (0–2 are reset and actions).
pub const EPISODE_STREAM: u64 = 3;

/// How one episode is disturbed: drawn when it starts, read at every step.
pub(in crate::algo) struct Disturbance {
    /// The episode stream ([`EPISODE_STREAM`]), in the order the module's doc gives.
    pub rng: ChaCha8Rng,
    /// The population member that plays (0 without a population).
    pub member: usize,
    /// The episode's pushes come from the planned adversary.
    pub planned: bool,
    /// D·max_torque (`env.spec().adversary_bound`): the learned adversary's normalised action
    /// to the environment's units.
    pub adv_scale: f64,
}

impl Disturbance {
    /// Whether the learned adversary's actions are used in this episode (not when the plan
    /// pushes: then they would be thrown away, and it does not learn from them).
    pub fn learned_adversary_acts(&self) -> bool {
        !self.planned
    }
}

/// A worker's disturbers: its player of the planned adversary and the buffers of what the
/// environment gets.
pub(in crate::algo) struct Disturbers {
    /// Whether a learned adversary plays (AR-A3C; not A3C).
    learned: bool,
    robust: ActionRobust,
    alpha: f64,
    pub planned: PlannedAdversary,
    /// The environment's adversary input.
    a_env: Vec<f64>,
    /// The applied action under action-robust training.
    a_mix: Vec<f64>,
}

impl Disturbers {
    /// The disturbers of a worker whose agents see `spec`; `learned`: it has a learned
    /// adversary.
    pub fn new(cfg: &TrainConfig, spec: &EnvSpec, learned: bool) -> Self {
        Disturbers {
            learned,
            robust: cfg.action_robust,
            alpha: cfg.alpha,
            planned: PlannedAdversary::default(),
            a_env: vec![0.0; spec.adversary_dim],
            a_mix: vec![0.0; spec.action_dim],
        }
    }

    /// What the environment `env` gets this step of episode `d`, as (protagonist's input,
    /// adversary's input), from the protagonist's action `a_p` and the learned adversary's
    /// `a_a` (in its units, unused when the plan pushes or no adversary plays): the planned
    /// push against `a_p`; the learned adversary's action times D·max_torque; under
    /// action-robust training the mixed action alone (one coin of the episode stream under
    /// PR); or `a_p` alone (A3C).
    #[inline]
    pub fn actions<'s>(
        &'s mut self,
        d: &mut Disturbance,
        env: &dyn Env,
        a_p: &'s [f64],
        a_a: &[f64],
    ) -> Result<(&'s [f64], &'s [f64])> {
        Ok(if d.planned {
            self.a_env[0] = self.planned.push(&env.state(), a_p[0])?;
            (a_p, &self.a_env)
        } else if !self.learned {
            (a_p, &[])
        } else if self.robust == ActionRobust::None {
            for (e, &a) in self.a_env.iter_mut().zip(a_a) {
                *e = a * d.adv_scale;
            }
            (a_p, &self.a_env)
        } else {
            robust_action(
                self.robust,
                self.alpha,
                a_p,
                a_a,
                &mut d.rng,
                &mut self.a_mix,
            );
            (&self.a_mix, &[])
        })
    }
}
