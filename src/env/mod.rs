//! Two-player environments: a protagonist and an adversary act on the same system.
//!
//! The interface follows Gymnasium's semantics (`reset(seed)`, `step` → observation, reward,
//! `terminated`, `truncated`) with two action slots instead of one, and it reports the torques
//! that actually reached the system (after clipping and noise) so that evaluation and plots show
//! what happened, not what was asked for.
//!
//! Why this shape: everything an environment returns is borrowed from buffers the environment
//! owns ([`Step`]), so a step allocates nothing (the simulated pendulum does tens of millions of
//! steps a second), and an environment served over the network fills the same buffers from a
//! message. Errors are values ([`EnvError`]), never panics: a NaN action or a dropped connection
//! must reach the user as one clear line.
//!
//! A new environment is one new file implementing [`Env`] and exporting its
//! [`EnvEntry`] (name, parameter table, spec, constructor), plus its `mod` line here
//! and one line in [`registry::ENVIRONMENTS`]. Perturbations (noise, delays, impacts) are
//! wrappers ([`wrappers`]) that every environment gets for free. An environment made outside
//! the library (a user's Python Gymnasium environment) joins the registry at run time through
//! [`external`].

pub mod bandit;
pub mod calibrate;
pub mod external;
pub mod golden;
pub mod hover;
pub mod impact;
pub mod mujoco;
pub mod params;
pub mod pendulum;
pub mod perturb;
pub mod point_mass;
pub mod profile;
pub mod randomize;
pub mod registry;
pub mod rig;
pub mod space;
pub mod wrappers;

use crate::fields::Field;
use params::EnvParams;
pub use space::ActionBox;
use thiserror::Error;

/// The prefix of the names the Python package registers (`py:Pendulum-v1`): a run directory
/// whose `env` has it was trained on a Python environment, which only Python can supply again.
pub const PYTHON_PREFIX: &str = "py:";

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
    /// Its robustness profile from its nominal (resolved default) parameters: what the card
    /// shifts and how hard it pushes. `None`: the task has no card.
    pub card: Option<fn() -> profile::CardProfile>,
    /// What the learners' defaults are for this task, where the config's own (the pendulum's
    /// units) do not fit; `None`: the config's defaults.
    pub learning: Option<LearningDefaults>,
}

/// A task's defaults for what the config states in return units: the learning reward's
/// offset and scale and the adaptive curriculum's band. A run that does not set one of them
/// (in its file or by a flag) takes the task's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LearningDefaults {
    pub reward_offset: f64,
    pub reward_scale: f64,
    pub adaptive_band: [f64; 2],
}

/// The error for environment parameter `name` set to a value it cannot take.
pub(crate) fn invalid_parameter(name: &str, reason: impl Into<String>) -> EnvError {
    EnvError::InvalidParameter {
        name: name.to_string(),
        reason: reason.into(),
    }
}

/// What can go wrong in an environment. Every variant names the problem in one line.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum EnvError {
    #[error("invalid {who} action: expected {expected} value(s), got {got}")]
    ActionLength {
        who: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("invalid {who} action: value {index} is {value} (actions must be finite numbers)")]
    NonFiniteAction {
        who: &'static str,
        index: usize,
        value: f64,
    },
    #[error("invalid environment parameter `{name}`: {reason}")]
    InvalidParameter { name: String, reason: String },
    /// A perturbation (a wrapper over any environment) set to a value it cannot take.
    #[error("invalid perturbation `{name}`: {reason}")]
    InvalidPerturbation { name: String, reason: String },
    #[error("step called before reset: call reset first")]
    NotReset,
    #[error("step called after the episode ended (terminated or truncated): call reset first")]
    EpisodeOver,
    #[error("invalid state: {0}")]
    InvalidState(String),
    #[error("unknown environment `{0}` (run `ara3c env list` to see the environments)")]
    Unknown(String),
    /// An external environment ([`external`]) that is not registered now: the run was trained
    /// by a program (the Python package) that supplied the environment itself.
    #[error("`{0}` is an environment a program supplied at training time (a Python env: ara3c.train(env=make_env)) and is not registered here: resume the run from Python with ara3c.train(env=make_env, resume=DIR), or play its policy on a registered environment (--env NAME)")]
    NotRegistered(String),
    /// A remote environment lost its connection. No environment produces it yet, but a step
    /// may return it at any time: callers must treat every step as fallible.
    #[error("environment connection failed: {0}")]
    Connection(String),
    /// A remote environment answered but refused a request (bad settings, a protocol
    /// mismatch): unlike a lost connection, trying again cannot help.
    #[error("environment refused the request: {0}")]
    Refused(String),
    /// An environment implemented outside the library (a user's Python environment) raised
    /// an error of its own; the text is its message. Training stops: retrying cannot help.
    #[error("the environment raised {0}")]
    Raised(String),
    /// The MuJoCo library or a model file is missing or refused (src/env/mujoco/).
    #[error("MuJoCo: {0}")]
    Mujoco(String),
    #[error("{0} takes no external force, so it cannot apply an impact")]
    NoExternalForce(String),
}

/// Sizes and bounds of an environment, fixed for its lifetime.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvSpec {
    /// Registered name, e.g. `pendulum-v1`.
    pub name: String,
    pub obs_dim: usize,
    /// Protagonist action dimension.
    pub action_dim: usize,
    /// Adversary action dimension (may differ from the protagonist's, as in RARL's 2-D forces).
    pub adversary_dim: usize,
    /// The protagonist's action box in the environment's units: actions are clipped to it.
    /// A policy acts within ±[`EnvSpec::action_bound`] and [`ActionBox::to_env`] maps that
    /// onto the box (the identity for a symmetric box such as the pendulum's).
    pub action: ActionBox,
    /// Adversary actions are clipped to ±`adversary_bound` on every dimension (= difficulty ×
    /// the task's full strength); a task whose disturbance axes differ in strength scales them
    /// itself.
    pub adversary_bound: f64,
    /// Steps after which an episode is truncated (`truncated = true`, not a termination).
    pub time_limit: usize,
    /// Simulated seconds per step, for time axes and settling times; `None` when the task has
    /// no clock (then plots count steps).
    pub seconds_per_step: Option<f64>,
    /// Names of the values of [`Env::state`], e.g. `["theta", "thetadot"]`: traces record the
    /// state under these names, and an experiment that needs an angle asks for `theta` here.
    pub state_names: Vec<String>,
    /// Names of the protagonist's action values (`action_dim` of them).
    pub action_names: Vec<String>,
    /// Names of the adversary's action values (`adversary_dim` of them).
    pub adversary_names: Vec<String>,
}

impl EnvSpec {
    /// The bound a protagonist's policy acts within on every dimension (see [`ActionBox`]).
    pub fn action_bound(&self) -> f64 {
        self.action.policy_bound()
    }

    /// The index of the state value called `name`, if the environment has one.
    pub fn state_index(&self, name: &str) -> Option<usize> {
        self.state_names.iter().position(|n| n == name)
    }

    /// Seconds per step, or 1 when the task has no clock (so time axes count steps).
    pub fn time_step(&self) -> f64 {
        self.seconds_per_step.unwrap_or(1.0)
    }

    /// The label of a time axis in the units of [`EnvSpec::time_step`].
    pub fn time_label(&self) -> &'static str {
        if self.seconds_per_step.is_some() {
            "time (s)"
        } else {
            "step"
        }
    }
}

/// Owned names from string literals, for building specs.
pub fn names(list: &[&str]) -> Vec<String> {
    list.iter().map(|s| s.to_string()).collect()
}

/// The result of one step. Slices borrow the environment's own buffers.
#[derive(Debug, Clone, PartialEq)]
pub struct Step<'a> {
    pub obs: &'a [f64],
    pub reward: f64,
    /// The episode ended for a reason inside the task (never for the pendulum).
    pub terminated: bool,
    /// The episode was cut by the time limit; the state is not terminal (bootstrap from it).
    pub truncated: bool,
    /// Protagonist torque that reached the system (after clipping and actuator noise).
    pub applied_protagonist: &'a [f64],
    /// Adversary torque that reached the system (after clipping).
    pub applied_adversary: &'a [f64],
}

/// A two-player environment.
pub trait Env: Send {
    fn spec(&self) -> &EnvSpec;

    /// Starts an episode. `Some(seed)` reseeds the environment's random stream (initial state,
    /// noise) as Gymnasium does; `None` continues it. Returns the first observation.
    fn reset(&mut self, seed: Option<u64>) -> Result<&[f64], EnvError>;

    /// Advances one step with both players' actions. An empty adversary slice means "no
    /// adversary" (zero torque). Actions outside the bounds are clipped; non-finite actions and
    /// wrong lengths are errors and leave the state unchanged.
    fn step(&mut self, protagonist: &[f64], adversary: &[f64]) -> Result<Step<'_>, EnvError>;

    /// The internal state (for the pendulum `[theta, thetadot]`, theta not wrapped).
    fn state(&self) -> Vec<f64>;

    /// Sets the internal state exactly and returns the matching observation, as after a reset
    /// (the step counter restarts).
    fn set_state(&mut self, state: &[f64]) -> Result<&[f64], EnvError>;

    /// The state as the system's sensors report it, in `state`'s layout: what a rig publishes.
    /// For most environments the state itself; the rig model measures through its encoder
    /// (the angle in whole counts, the velocity differenced from them).
    fn measured_state(&self) -> Vec<f64> {
        self.state()
    }

    /// Sets the state from a measurement (`measured_state`'s layout) and returns the
    /// observation of it. For most environments `set_state`; the rig model takes the velocity
    /// as its velocity estimate instead of reading 0 as after a reset. `RigEnv` observes what a
    /// rig reports through this.
    fn set_measured_state(&mut self, state: &[f64]) -> Result<&[f64], EnvError> {
        self.set_state(state)
    }

    /// Changes the adversary's bound (difficulty × max torque) between episodes, for schedules.
    fn set_difficulty(&mut self, difficulty: f64) -> Result<(), EnvError>;

    /// Sets an external force (for the pendulum a torque in N·m, one value) that acts on every
    /// following step until it is set again; reset and `set_state` clear it. It bypasses the
    /// actuator: it is not clipped and not in the action cost. The impact wrapper drives it.
    /// Environments that take no external force keep this default, which refuses clearly.
    fn set_external_force(&mut self, _force: &[f64]) -> Result<(), EnvError> {
        Err(EnvError::NoExternalForce(self.spec().name.clone()))
    }
}

/// The check of what an environment from outside the library returned (a dm_env_rpc server, a
/// user's Python environment): every observation value and the reward finite. A NaN would
/// otherwise be learned from silently and end as a policy of NaNs. `step` 0 is the reset.
pub fn check_outcome(name: &str, obs: &[f64], reward: f64, step: usize) -> Result<(), EnvError> {
    let at = match step {
        0 => "on reset".to_string(),
        n => format!("at step {n}"),
    };
    if let Some((i, v)) = obs.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(EnvError::InvalidState(format!(
            "{name} returned a non-finite observation {at}: value {i} is {v}"
        )));
    }
    if !reward.is_finite() {
        return Err(EnvError::InvalidState(format!(
            "{name} returned a reward of {reward} {at}"
        )));
    }
    Ok(())
}

/// Checks an action slice: length and finiteness. Shared by every environment so that the
/// error messages are the same everywhere.
#[inline]
pub fn check_action(who: &'static str, action: &[f64], expected: usize) -> Result<(), EnvError> {
    if action.len() != expected {
        return Err(EnvError::ActionLength {
            who,
            expected,
            got: action.len(),
        });
    }
    if let Some((index, &value)) = action.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(EnvError::NonFiniteAction { who, index, value });
    }
    Ok(())
}

#[inline]
/// The checks every `step` starts with: both actions' lengths and finiteness (an empty
/// adversary action means "no adversary"), then that an episode is running.
pub fn check_step(
    spec: &EnvSpec,
    protagonist: &[f64],
    adversary: &[f64],
    started: bool,
    done: bool,
) -> Result<(), EnvError> {
    check_action("protagonist", protagonist, spec.action_dim)?;
    if !adversary.is_empty() {
        check_action("adversary", adversary, spec.adversary_dim)?;
    }
    if !started {
        return Err(EnvError::NotReset);
    }
    if done {
        return Err(EnvError::EpisodeOver);
    }
    Ok(())
}

/// The check every `set_difficulty` starts with: D must be a finite number ≥ 0.
pub fn check_difficulty(difficulty: f64) -> Result<(), EnvError> {
    match crate::checks::first_negative(&[("difficulty", difficulty)]) {
        Some((name, reason)) => Err(EnvError::InvalidParameter {
            name: name.into(),
            reason,
        }),
        None => Ok(()),
    }
}

#[cfg(test)]
mod outcome_tests {
    use super::check_outcome;

    #[test]
    fn a_non_finite_observation_or_reward_is_named_with_its_step() {
        assert!(check_outcome("env", &[0.0, 1.0], -1.0, 3).is_ok());
        let e = check_outcome("py:Mine-v0", &[0.0, f64::NAN], -1.0, 5)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("py:Mine-v0")
                && e.contains("non-finite observation at step 5")
                && e.contains("value 1 is NaN"),
            "{e}"
        );
        let e = check_outcome("env", &[f64::INFINITY], 0.0, 0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("on reset"), "{e}");
        let e = check_outcome("env", &[0.0], f64::NEG_INFINITY, 2)
            .unwrap_err()
            .to_string();
        assert!(e.contains("reward of -inf at step 2"), "{e}");
    }
}
