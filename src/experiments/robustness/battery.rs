//! The battery: the card's definition. Every condition, its level and its category is made here
//! (`battery`), with the constants that set the levels; adding a condition is a change to this
//! file alone (and to [`CARD_VERSION`]).

use crate::env::params::EnvParams;
use crate::env::perturb::Perturbations;
use crate::world;
use anyhow::{Context, Result};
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

/// The environments the card has a battery for (both pendulums share the parameter table).
pub const CARD_ENVIRONMENTS: &[&str] = &["pendulum-v1", "pendulum-v0"];

/// Multipliers of mass, length and gravity: 2^(k/3) for k = −3 … 3 without 1, symmetric on a
/// log scale from half to twice nominal (a training range is rarely wider than ±50 %).
pub fn scale_factors() -> Vec<f64> {
    [-3, -2, -1, 1, 2, 3]
        .iter()
        .map(|&k| 2f64.powf(k as f64 / 3.0))
        .collect()
}

/// Viscous damping levels as the damping torque at the speed limit, in units of the actuator
/// limit: at 1.2 the damping at full speed exceeds what the motor can give.
pub const DAMPING_AT_MAX_SPEED: [f64; 6] = [0.2, 0.4, 0.6, 0.8, 1.0, 1.2];
/// Coulomb friction levels as fractions of the actuator limit (up to 30 % of the motor lost to
/// friction whenever the pendulum moves).
pub const FRICTION_OF_MAX_TORQUE: [f64; 6] = [0.05, 0.1, 0.15, 0.2, 0.25, 0.3];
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

/// An external torque of `torque` (sign drawn per episode) for `steps` steps, starting at a
/// step drawn per episode from `earliest .. latest`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Impulse {
    pub torque: f64,
    pub steps: usize,
    pub earliest: usize,
    pub latest: usize,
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

/// The tests in figure order: name, category, axis label, and where the nominal world (the
/// clean return) sits on that axis (none for the joint grid, whose axis is a count).
pub const GROUPS: &[(&str, Category, &str, Option<f64>)] = &[
    ("mass", Category::ParameterShifts, "m / nominal", Some(1.0)),
    (
        "length",
        Category::ParameterShifts,
        "length / nominal",
        Some(1.0),
    ),
    (
        "gravity",
        Category::ParameterShifts,
        "g / nominal",
        Some(1.0),
    ),
    (
        "damping",
        Category::ParameterShifts,
        "damping (N m s/rad)",
        Some(0.0),
    ),
    (
        "friction",
        Category::ParameterShifts,
        "friction (N m)",
        Some(0.0),
    ),
    ("joint", Category::ParameterShifts, "combination", None),
    ("random torque", Category::Disturbances, "D", Some(0.0)),
    ("inverse force", Category::Disturbances, "D", Some(0.0)),
    ("impulse", Category::Disturbances, "torque (N m)", Some(0.0)),
    (
        "observation noise",
        Category::SensingActuation,
        "std",
        Some(0.0),
    ),
    (
        "observation delay",
        Category::SensingActuation,
        "steps",
        Some(0.0),
    ),
    (
        "action delay",
        Category::SensingActuation,
        "steps",
        Some(0.0),
    ),
    (
        "actuator gain",
        Category::SensingActuation,
        "gain",
        Some(1.0),
    ),
];

/// The battery of one environment.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Battery {
    pub env: String,
    pub conditions: Vec<Condition>,
}

/// The default of float parameter `name` in `env`'s table.
fn nominal(env: &str, name: &str) -> Result<f64> {
    let fields = world::parameters(env)?;
    let field = fields
        .iter()
        .find(|f| f.name == name)
        .with_context(|| format!("the robustness card needs parameter `{name}` of {env}"))?;
    field
        .default
        .parse()
        .with_context(|| format!("parameter `{name}` of {env} has no numeric default"))
}

fn refuse_env(env: &str) -> anyhow::Error {
    anyhow::anyhow!(
        "the robustness card has no battery for {env} (it has one for {})",
        CARD_ENVIRONMENTS.join(", ")
    )
}

/// The battery for `env`; an environment without one is refused in one line.
pub fn battery(env: &str) -> Result<Battery> {
    if !CARD_ENVIRONMENTS.contains(&env) {
        world::check_name(env)?;
        return Err(refuse_env(env));
    }
    let (m, length, g) = (
        nominal(env, "m")?,
        nominal(env, "length")?,
        nominal(env, "g")?,
    );
    let (max_torque, max_speed) = (nominal(env, "max_torque")?, nominal(env, "max_speed")?);
    let time_limit = nominal(env, "time_limit")? as usize;
    let mut out = vec![];
    let base = |category, group: &str, label: String, x: f64| Condition {
        category,
        group: group.into(),
        label,
        x,
        physics: EnvParams::new(),
        perturb: Perturbations::default(),
        adversary: Adversary::None,
        difficulty: 0.0,
        impulse: None,
    };
    let shifts = Category::ParameterShifts;
    for (group, key, value) in [
        ("mass", "m", m),
        ("length", "length", length),
        ("gravity", "g", g),
    ] {
        for f in scale_factors() {
            let mut c = base(shifts, group, format!("×{f:.2}"), f);
            c.physics.set(key, value * f);
            out.push(c);
        }
    }
    let damping_unit = max_torque / max_speed;
    for f in DAMPING_AT_MAX_SPEED {
        let b = f * damping_unit;
        let mut c = base(shifts, "damping", format!("{b:.3}"), b);
        c.physics.set("damping", b);
        out.push(c);
    }
    for f in FRICTION_OF_MAX_TORQUE {
        let mu = f * max_torque;
        let mut c = base(shifts, "friction", format!("{mu:.2}"), mu);
        c.physics.set("friction", mu);
        out.push(c);
    }
    // The joint grid: every parameter moved at once, drawn in the per-parameter ranges (log-
    // uniform for the scales, uniform for damping and friction) from a fixed seed.
    let mut rng = ChaCha8Rng::seed_from_u64(JOINT_SEED);
    let top_damping = DAMPING_AT_MAX_SPEED[DAMPING_AT_MAX_SPEED.len() - 1] * damping_unit;
    let top_friction = FRICTION_OF_MAX_TORQUE[FRICTION_OF_MAX_TORQUE.len() - 1] * max_torque;
    for k in 0..JOINT_POINTS {
        let mut scale = || 2f64.powf(rng.random_range(-1.0..=1.0));
        let (fm, fl, fg) = (scale(), scale(), scale());
        let b = rng.random_range(0.0..=top_damping);
        let mu = rng.random_range(0.0..=top_friction);
        let label = format!("m×{fm:.2} l×{fl:.2} g×{fg:.2} b={b:.3} μ={mu:.2}");
        let mut c = base(shifts, "joint", label, (k + 1) as f64);
        c.physics.set("m", m * fm);
        c.physics.set("length", length * fl);
        c.physics.set("g", g * fg);
        c.physics.set("damping", b);
        c.physics.set("friction", mu);
        out.push(c);
    }
    let dist = Category::Disturbances;
    for d in RANDOM_TORQUE_D {
        let mut c = base(dist, "random torque", format!("D = {d}"), d);
        (c.adversary, c.difficulty) = (Adversary::Random, d);
        out.push(c);
    }
    for d in INVERSE_D {
        let mut c = base(dist, "inverse force", format!("D = {d}"), d);
        (c.adversary, c.difficulty) = (Adversary::Inverse, d);
        out.push(c);
    }
    for f in IMPULSE_OF_MAX_TORQUE {
        let torque = f * max_torque;
        let mut c = base(dist, "impulse", format!("±{torque} N m"), torque);
        c.impulse = Some(Impulse {
            torque,
            steps: IMPULSE_STEPS,
            earliest: time_limit / 4,
            latest: (3 * time_limit / 4).max(time_limit / 4 + 1),
        });
        out.push(c);
    }
    let sense = Category::SensingActuation;
    for s in OBS_NOISE {
        let mut c = base(sense, "observation noise", format!("σ = {s}"), s);
        c.perturb.obs_noise = s;
        out.push(c);
    }
    for k in DELAYS {
        let mut c = base(sense, "observation delay", format!("{k} steps"), k as f64);
        c.perturb.obs_delay = k;
        out.push(c);
    }
    for k in DELAYS {
        let mut c = base(sense, "action delay", format!("{k} steps"), k as f64);
        c.perturb.action_delay = k;
        out.push(c);
    }
    for gain in ACTUATOR_GAIN {
        let mut c = base(
            sense,
            "actuator gain",
            format!("{:.0} %", gain * 100.0),
            gain,
        );
        c.perturb.actuator_gain = gain;
        out.push(c);
    }
    Ok(Battery {
        env: env.to_string(),
        conditions: out,
    })
}

pub(super) fn clean_condition() -> Condition {
    Condition {
        category: Category::ParameterShifts,
        group: "clean".into(),
        label: "nominal".into(),
        x: 0.0,
        physics: EnvParams::new(),
        perturb: Perturbations::default(),
        adversary: Adversary::None,
        difficulty: 0.0,
        impulse: None,
    }
}
