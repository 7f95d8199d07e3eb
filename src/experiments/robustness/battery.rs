//! The battery: the card's definition. Every condition, its level and its category is made here
//! (`battery`), with the constants that set the levels; adding a condition is a change to this
//! file alone (and to [`CARD_VERSION`]).

use crate::env::params::EnvParams;
use crate::env::perturb::Perturbations;
use crate::env::profile::{CardProfile, Levels};
use crate::env::EnvSpec;
use crate::world;
use anyhow::{bail, Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The battery's version: raised whenever a condition, a level, an aggregate or the attack's
/// settings change, so that cards of one version are comparable. v3 added the planned
/// exploitability (the attacker that plans against the policy) and the game's reference. v4:
/// the best-response attacker is one recipe on every run: it learns from all its episodes, at a
/// constant rate, with the defaults' hyperparameters (v3 kept a run's planned adversary in a
/// quarter of the attacker's episodes, so the attack on a planned method learned from fewer,
/// and took a run's γ, learning rates and schedule).
pub const CARD_VERSION: u32 = 4;

/// Multipliers of mass, length and gravity: 2^(k/3) for k = −3 … 3 without 1, symmetric on a
/// log scale from half to twice nominal (a training range is rarely wider than ±50 %).
pub fn scale_factors() -> Vec<f64> {
    [-3, -2, -1, 1, 2, 3]
        .iter()
        .map(|&k| 2f64.powf(k as f64 / 3.0))
        .collect()
}

/// The pendulum's damping and friction levels (its card profile, `env::pendulum`).
pub use crate::env::pendulum::{DAMPING_AT_MAX_SPEED, FRICTION_OF_MAX_TORQUE};
/// Random parameter combinations of the joint grid (fixed seed [`JOINT_SEED`]).
pub const JOINT_POINTS: usize = 16;
pub const JOINT_SEED: u64 = 0xca4d_0001;
/// Random torque opponent: uniform in ±D·max_torque each step. Random torque averages out, so
/// it is tested up to the actuator's own size.
pub const RANDOM_TORQUE_D: [f64; 3] = [0.2, 0.5, 1.0];
/// Inverse-force opponent (−1 × the protagonist's torque, clipped to ±D·max_torque): it
/// cancels the command, so its levels are the fraction of the actuator it can remove.
pub const INVERSE_D: [f64; 3] = [0.1, 0.2, 0.4];
/// Impulses: this many times the actuator limit, for [`IMPULSE_STEPS`] steps, starting at a
/// random step of the middle half of the episode, random sign.
pub const IMPULSE_OF_MAX_TORQUE: [f64; 2] = [2.0, 4.0];
pub const IMPULSE_STEPS: usize = 5;
/// Gaussian observation noise (std, in observation units: cos θ, sin θ ∈ [−1, 1], θ̇ in rad/s).
pub const OBS_NOISE: [f64; 3] = [0.05, 0.1, 0.2];
/// Observation and action delays (steps).
pub const DELAYS: [usize; 2] = [1, 2];
/// Actuator gain: the motor delivers this fraction of the command.
pub const ACTUATOR_GAIN: [f64; 3] = [0.9, 0.8, 0.7];
/// Difficulty of the best-response attacker (the paper's training level: ±20 % of the motor).
pub const ATTACK_DIFFICULTY: f64 = 0.2;

/// The three categories whose means make the overall score.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Category {
    ParameterShifts,
    Disturbances,
    SensingActuation,
}

impl Category {
    pub const ALL: [Category; 3] = [
        Category::ParameterShifts,
        Category::Disturbances,
        Category::SensingActuation,
    ];

    pub fn label(self) -> &'static str {
        match self {
            Category::ParameterShifts => "parameter shifts",
            Category::Disturbances => "disturbances",
            Category::SensingActuation => "sensing and actuation",
        }
    }
}

/// Who pushes back in a condition.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Adversary {
    None,
    Random,
    Inverse,
}

/// An external force of `torque` × `direction` (sign drawn per episode) for `steps` steps,
/// starting at a step drawn per episode from `earliest .. latest`. `torque` is the force's size
/// in the task's units (N·m on the pendulum, whose direction is `[1]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Impulse {
    pub torque: f64,
    pub steps: usize,
    pub earliest: usize,
    pub latest: usize,
    /// One value per dimension of the task's external force.
    #[serde(default = "scalar_direction")]
    pub direction: Vec<f64>,
}

fn scalar_direction() -> Vec<f64> {
    vec![1.0]
}

/// One world of the battery.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Condition {
    pub category: Category,
    /// The test it belongs to (`mass`, `inverse force`, …): a panel of the figure.
    pub group: String,
    /// Its level, as shown (`×0.50`, `D = 0.2`).
    pub label: String,
    /// Its level on the group's axis (the combination's number for the joint grid).
    pub x: f64,
    /// Changes to the environment's default parameters.
    pub physics: EnvParams,
    pub perturb: Perturbations,
    pub adversary: Adversary,
    pub difficulty: f64,
    pub impulse: Option<Impulse>,
}

/// One test of the battery (a panel of the figure): its name, category, axis label, and where
/// the nominal world (the clean return) sits on that axis (none for the joint grid, whose axis
/// is a count).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Group {
    pub name: String,
    pub category: Category,
    pub axis: String,
    pub nominal: Option<f64>,
}

impl Group {
    fn new(name: &str, category: Category, axis: &str, nominal: Option<f64>) -> Self {
        Group {
            name: name.into(),
            category,
            axis: axis.into(),
            nominal,
        }
    }
}

/// The battery of one environment.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Battery {
    pub env: String,
    pub conditions: Vec<Condition>,
    /// Its tests in figure order.
    pub groups: Vec<Group>,
}

/// The battery for `env`, from its card profile ([`crate::env::profile::CardProfile`]); a task
/// without one is refused in one line.
pub fn battery(env: &str) -> Result<Battery> {
    let profile = profile(env)?;
    let spec = world::spec(env, &EnvParams::new())?;
    let nominal = world::resolve(env, &EnvParams::new())?;
    let nominal_of = |name: &str| -> Result<f64> {
        nominal
            .get(name)
            .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
            .with_context(|| format!("the card profile of {env} names parameter `{name}`, which has no numeric default"))
    };
    let mut b = Builder::default();
    parameter_shifts(&mut b, &profile, &nominal_of)?;
    disturbances(&mut b, env, &profile, &spec)?;
    sensing_and_actuation(&mut b);
    Ok(Battery {
        env: env.to_string(),
        conditions: b.conditions,
        groups: b.groups,
    })
}

/// The task's card profile, or a one-line refusal naming the tasks that have one.
fn profile(env: &str) -> Result<CardProfile> {
    match world::entry(env)?.card {
        Some(card) => Ok(card()),
        None => {
            let with: Vec<&str> = world::ENVIRONMENTS
                .iter()
                .filter(|e| e.card.is_some())
                .map(|e| e.name)
                .collect();
            bail!(
                "the robustness card has no battery for {env} (its task has no card profile; {} have one)",
                with.join(", ")
            );
        }
    }
}

/// The conditions and tests as they are made, in figure order.
#[derive(Default)]
struct Builder {
    conditions: Vec<Condition>,
    groups: Vec<Group>,
}

impl Builder {
    fn group(&mut self, name: &str, category: Category, axis: &str, nominal: Option<f64>) {
        self.groups.push(Group::new(name, category, axis, nominal));
    }

    /// A condition of the nominal world, to be changed by the caller.
    fn base(category: Category, group: &str, label: String, x: f64) -> Condition {
        Condition {
            category,
            group: group.into(),
            label,
            x,
            physics: EnvParams::new(),
            perturb: Perturbations::default(),
            adversary: Adversary::None,
            difficulty: 0.0,
            impulse: None,
        }
    }
}

/// Each shifted parameter at its levels, then the joint grid: every parameter moved at once,
/// drawn in the per-parameter ranges (log-uniform for the scales, uniform for the values) from
/// a fixed seed, in the profile's order.
fn parameter_shifts(
    b: &mut Builder,
    profile: &CardProfile,
    nominal_of: &dyn Fn(&str) -> Result<f64>,
) -> Result<()> {
    let shifts = Category::ParameterShifts;
    for shift in &profile.shifts {
        match &shift.levels {
            Levels::Scale => {
                let value = nominal_of(shift.parameter)?;
                b.group(shift.group, shifts, shift.axis, Some(1.0));
                for f in scale_factors() {
                    let mut c = Builder::base(shifts, shift.group, format!("×{f:.2}"), f);
                    c.physics.set(shift.parameter, value * f);
                    b.conditions.push(c);
                }
            }
            Levels::Values { values, decimals } => {
                b.group(shift.group, shifts, shift.axis, Some(0.0));
                for &v in values {
                    let mut c = Builder::base(shifts, shift.group, format!("{v:.decimals$}"), v);
                    c.physics.set(shift.parameter, v);
                    b.conditions.push(c);
                }
            }
        }
    }
    if profile.shifts.is_empty() {
        return Ok(());
    }
    b.group("joint", shifts, "combination", None);
    let mut rng = ChaCha8Rng::seed_from_u64(JOINT_SEED);
    for k in 0..JOINT_POINTS {
        let mut c = Builder::base(shifts, "joint", String::new(), (k + 1) as f64);
        let mut label = vec![];
        for shift in &profile.shifts {
            match &shift.levels {
                Levels::Scale => {
                    let f = 2f64.powf(rng.random_range(-1.0..=1.0));
                    label.push(format!("{}×{f:.2}", shift.symbol));
                    c.physics
                        .set(shift.parameter, nominal_of(shift.parameter)? * f);
                }
                Levels::Values { values, decimals } => {
                    let top = values.iter().copied().fold(0.0, f64::max);
                    let v = rng.random_range(0.0..=top);
                    label.push(format!("{}={v:.decimals$}", shift.symbol));
                    c.physics.set(shift.parameter, v);
                }
            }
        }
        c.label = label.join(" ");
        b.conditions.push(c);
    }
    Ok(())
}

/// The opponents (they need an adversary input; the inverse one, one per protagonist action)
/// and the task's impulses.
fn disturbances(b: &mut Builder, env: &str, profile: &CardProfile, spec: &EnvSpec) -> Result<()> {
    let dist = Category::Disturbances;
    if spec.adversary_dim > 0 {
        b.group("random torque", dist, "D", Some(0.0));
        for d in RANDOM_TORQUE_D {
            let mut c = Builder::base(dist, "random torque", format!("D = {d}"), d);
            (c.adversary, c.difficulty) = (Adversary::Random, d);
            b.conditions.push(c);
        }
    }
    if spec.adversary_dim > 0 && spec.adversary_dim == spec.action_dim {
        b.group("inverse force", dist, "D", Some(0.0));
        for d in INVERSE_D {
            let mut c = Builder::base(dist, "inverse force", format!("D = {d}"), d);
            (c.adversary, c.difficulty) = (Adversary::Inverse, d);
            b.conditions.push(c);
        }
    }
    let Some(imp) = &profile.impulse else {
        return Ok(());
    };
    if imp.direction.is_empty() || imp.direction.len() > crate::env::impact::MAX_FORCE_DIM {
        bail!(
            "the card profile of {env} gives its impulses a direction of {} values (1 to {})",
            imp.direction.len(),
            crate::env::impact::MAX_FORCE_DIM
        );
    }
    b.group("impulse", dist, imp.axis, Some(0.0));
    let time_limit = spec.time_limit;
    for f in IMPULSE_OF_MAX_TORQUE {
        let torque = f * imp.unit;
        let label = format!("±{torque} {}", imp.unit_label);
        let mut c = Builder::base(dist, "impulse", label, torque);
        c.impulse = Some(Impulse {
            torque,
            steps: IMPULSE_STEPS,
            earliest: time_limit / 4,
            latest: (3 * time_limit / 4).max(time_limit / 4 + 1),
            direction: imp.direction.clone(),
        });
        b.conditions.push(c);
    }
    Ok(())
}

/// Observation noise, observation and action delays, actuator gain: the same for every task.
fn sensing_and_actuation(b: &mut Builder) {
    let sense = Category::SensingActuation;
    b.group("observation noise", sense, "std", Some(0.0));
    for s in OBS_NOISE {
        let mut c = Builder::base(sense, "observation noise", format!("σ = {s}"), s);
        c.perturb.obs_noise = s;
        b.conditions.push(c);
    }
    b.group("observation delay", sense, "steps", Some(0.0));
    for k in DELAYS {
        let mut c = Builder::base(sense, "observation delay", format!("{k} steps"), k as f64);
        c.perturb.obs_delay = k;
        b.conditions.push(c);
    }
    b.group("action delay", sense, "steps", Some(0.0));
    for k in DELAYS {
        let mut c = Builder::base(sense, "action delay", format!("{k} steps"), k as f64);
        c.perturb.action_delay = k;
        b.conditions.push(c);
    }
    b.group("actuator gain", sense, "gain", Some(1.0));
    for gain in ACTUATOR_GAIN {
        let label = format!("{:.0} %", gain * 100.0);
        let mut c = Builder::base(sense, "actuator gain", label, gain);
        c.perturb.actuator_gain = gain;
        b.conditions.push(c);
    }
}

pub(super) fn clean_condition() -> Condition {
    Builder::base(Category::ParameterShifts, "clean", "nominal".into(), 0.0)
}
