//! The robustness card: one fixed, versioned battery of tests that says how much a trained
//! policy degrades when the world differs from training, run the same way on every policy.
//!
//! Why a card: "robust" means nothing without a test fixed before the methods are compared. The
//! battery below was defined from the list and the field's protocols (RRLS: grids over
//! physical parameters reaching past the training range, the worst case and a low percentile
//! as well as the mean; exploitability by a fresh best-response adversary), never from any
//! method's numbers. Changing it changes [`CARD_VERSION`], so two cards with the same version
//! measured the same thing. `docs/robustness.md` is the battery's description for users.
//!
//! Common random numbers: every condition plays episodes `0..episodes` with evaluation seed
//! `seed`, so episode *i* starts from the same state in every condition and for every policy,
//! and the random opponents and the impulses draw from streams of (seed, i) only. Differences
//! between policies are the policies', and paired differences across policies are tight.
//!
//! The worlds are the environment's *default* parameters shifted by the battery, not each run's
//! own `[physics]`: a card is the same test for every policy, whatever it was trained on.

use crate::env::params::EnvParams;
use crate::env::perturb::{Impact, Perturbations};
use crate::experiments::attack::{self, AttackSettings};
use crate::experiments::eval::{self, EvalSettings, Opponent};
use crate::experiments::plot::{self, Chart, Series};
use crate::experiments::reproduce::{cached_json, fingerprint, paired_difference, Difference};
use crate::planning::{Oracle, Protagonist};
use crate::policy::Controller;
use crate::run::policy::{self, write_atomic, Actor};
use crate::run::{self, Summary, SUMMARY_FILE};
use crate::stats::{mean_ci95, quantile_sorted, unique_in_order};
use crate::world;
use anyhow::{bail, Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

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

/// How thoroughly to run the card.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct CardSettings {
    /// Episodes per condition.
    pub episodes: usize,
    /// Evaluation seed: the episodes' start states and the opponents' and impulses' draws.
    pub seed: u64,
    /// Training episodes of the best-response attacker (0 = no exploitability test).
    pub attack_episodes: usize,
}

impl Default for CardSettings {
    fn default() -> Self {
        CardSettings {
            episodes: 20,
            seed: 0,
            attack_episodes: 2000,
        }
    }
}

/// Mean, 10th percentile and worst case of a set of returns.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Score {
    /// Mean over the conditions of each condition's mean return.
    pub mean: f64,
    /// 10th percentile over every episode of the conditions (the bad episodes' level).
    pub p10: f64,
    /// The worst condition's mean return (for `clean`: the worst episode).
    pub worst: f64,
}

impl Score {
    fn of(returns: &[&Vec<f64>]) -> Score {
        let means: Vec<f64> = returns.iter().map(|r| mean(r)).collect();
        let mut all: Vec<f64> = returns.iter().flat_map(|r| r.iter().copied()).collect();
        all.sort_by(f64::total_cmp);
        Score {
            mean: mean(&means),
            p10: quantile_sorted(&all, 0.1),
            worst: means.iter().copied().fold(f64::INFINITY, f64::min),
        }
    }
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

/// One test of a category: its mean and worst condition.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroupScore {
    pub group: String,
    pub mean: f64,
    pub worst: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CategoryScore {
    pub category: Category,
    #[serde(flatten)]
    pub score: Score,
    pub groups: Vec<GroupScore>,
}

/// The best-response test: return without and with a freshly trained attacker.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Exploitability {
    pub clean: f64,
    pub best_response: f64,
    /// clean − best_response: the return points the attacker takes (lower is better).
    pub drop: f64,
    pub attacker_run: String,
}

/// The planned best-response test (card v3): return without and with the attacker that plans
/// its pushes against this policy (`attack::planned_attack`), at the same difficulty and
/// start states as the learned attacker.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlannedExploitability {
    pub clean: f64,
    pub attacked: f64,
    /// clean − attacked (lower is better).
    pub drop: f64,
}

/// The card of one policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyCard {
    pub run: String,
    pub method: String,
    /// The run's training seed: runs of two methods are paired by it.
    pub seed: u64,
    pub fingerprint: String,
    /// The nominal world, no adversary.
    pub clean: Score,
    pub categories: Vec<CategoryScore>,
    /// The overall score: the mean of the three category means.
    pub score: f64,
    /// The worst condition mean of the whole battery.
    pub worst: f64,
    /// The largest gap to the oracle (its mean return minus the policy's) over the nominal
    /// world and every condition: the card's worst case since v2 (lower is better).
    pub worst_gap: f64,
    /// Where that gap is (`test: level`).
    pub worst_gap_at: String,
    pub exploitability: Option<Exploitability>,
    /// The planned attacker's drop (card v3).
    #[serde(default)]
    pub planned_exploitability: Option<PlannedExploitability>,
    /// Each condition's mean return, in battery order.
    pub conditions: Vec<f64>,
    /// The run's training wall time, when its summary.json says.
    pub wall_seconds: Option<f64>,
    /// Environment steps the run trained for, when its summary.json says.
    pub env_steps: Option<u64>,
}

/// One policy to put on the card: a run directory, with an optional method label.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicySpec {
    pub label: Option<String>,
    pub run: PathBuf,
}

impl PolicySpec {
    /// `RUN` or `LABEL=RUN`.
    pub fn parse(text: &str) -> PolicySpec {
        match text.split_once('=') {
            Some((label, run)) if !label.is_empty() && !label.contains('/') => PolicySpec {
                label: Some(label.to_string()),
                run: PathBuf::from(run),
            },
            _ => PolicySpec {
                label: None,
                run: PathBuf::from(text),
            },
        }
    }
}

fn opponent(a: Adversary) -> Opponent {
    match a {
        Adversary::None => Opponent::None,
        Adversary::Random => Opponent::Random,
        Adversary::Inverse => Opponent::Inverse { k: 1.0 },
    }
}

fn settings_for(env: &str, c: &Condition, s: &CardSettings) -> EvalSettings {
    EvalSettings {
        env: env.to_string(),
        physics: c.physics.clone(),
        perturb: c.perturb.clone(),
        difficulty: c.difficulty,
        episodes: s.episodes,
        seed: s.seed,
        stochastic: false,
    }
}

/// The impulse of episode `i`: its start and sign come from (seed, i) only.
fn impulse_of(imp: &Impulse, seed: u64, i: usize) -> Impact {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x1a7e_1a7e);
    rng.set_stream(i as u64);
    let start = rng.random_range(imp.earliest..imp.latest);
    let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
    Impact {
        torque: sign * imp.torque,
        start,
        steps: imp.steps,
    }
}

/// Every episode's return of `actor` in condition `c`.
fn condition_returns(
    actor: &mut dyn Controller,
    env: &str,
    c: &Condition,
    s: &CardSettings,
) -> Result<Vec<f64>> {
    let settings = settings_for(env, c, s);
    let returns = match &c.impulse {
        None => eval::evaluate(actor, &mut opponent(c.adversary), &settings)?.returns,
        Some(imp) => (0..s.episodes)
            .map(|i| {
                let mut one = settings.clone();
                one.perturb.impact = Some(impulse_of(imp, s.seed, i));
                let mut env = eval::make_env(&one, &*actor)?;
                eval::play_episode(
                    env.as_mut(),
                    actor,
                    &mut opponent(c.adversary),
                    &one,
                    i,
                    None,
                )
            })
            .collect::<Result<Vec<f64>>>()?,
    };
    if returns.iter().any(|r| !r.is_finite()) {
        bail!("{} {}: an episode's return is not finite", c.group, c.label);
    }
    Ok(returns)
}

/// The oracle's mean return in the nominal world and in every condition of the battery: what
/// was achievable there (see `experiments::oracle`). The same for every policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OracleReference {
    pub clean: f64,
    /// In battery order.
    pub conditions: Vec<f64>,
    /// The two-player game at the attack's difficulty, planned (card v3).
    #[serde(default)]
    pub game: Option<GameReference>,
}

/// What robustness to the planned attacker is possible: the controller that plans the game at
/// D (max over its torques of min over the adversary's pushes, `Oracle::plan_game`), played
/// clean and against the game's adversary (which is the best response to it) from the card's
/// start states. Its drop is the exploitability of a controller built to resist; the same
/// for every policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GameReference {
    pub difficulty: f64,
    pub clean: f64,
    pub attacked: f64,
    pub drop: f64,
}

/// The settings of the card's exploitability tests: the nominal world at `difficulty`, the
/// card's episodes and start states.
fn attack_settings(env: &str, s: &CardSettings, difficulty: f64) -> EvalSettings {
    let nominal = Condition {
        difficulty,
        ..clean_condition()
    };
    settings_for(env, &nominal, s)
}

/// The game's reference at the attack's difficulty (None where the oracle cannot plan).
fn game_reference(env: &str, s: &CardSettings) -> Result<Option<GameReference>> {
    let physics = EnvParams::new();
    if !Oracle::can_plan(env, &physics) {
        return Ok(None);
    }
    let d = ATTACK_DIFFICULTY;
    let mut player = Oracle::plan_game(env, &physics, d, Protagonist::Planned)?;
    let clean = eval::evaluate(
        &mut player,
        &mut Opponent::None,
        &attack_settings(env, s, 0.0),
    )?
    .stats
    .mean;
    // The game's adversary plays the same plan (its min is the planner's look-ahead).
    let adversary = Oracle::with_values(env, &physics, d, player.values())?;
    let attacked = eval::evaluate(
        &mut player,
        &mut Opponent::Planned(Box::new(adversary)),
        &attack_settings(env, s, d),
    )?
    .stats
    .mean;
    Ok(Some(GameReference {
        difficulty: d,
        clean,
        attacked,
        drop: clean - attacked,
    }))
}

fn clean_condition() -> Condition {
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

/// Plays the oracle through the battery, planning it once per distinct world.
pub fn oracle_reference(battery: &Battery, s: &CardSettings) -> Result<OracleReference> {
    let env = battery.env.as_str();
    let mut planned: Vec<(EnvParams, Oracle)> = vec![];
    let mut play = |c: &Condition| -> Result<f64> {
        let k = match planned.iter().position(|(p, _)| *p == c.physics) {
            Some(k) => k,
            None => {
                planned.push((c.physics.clone(), Oracle::plan(env, &c.physics)?));
                planned.len() - 1
            }
        };
        Ok(mean(&condition_returns(&mut planned[k].1, env, c, s)?))
    };
    let clean = play(&clean_condition())?;
    let conditions = battery
        .conditions
        .iter()
        .map(&mut play)
        .collect::<Result<Vec<_>>>()?;
    Ok(OracleReference {
        clean,
        conditions,
        game: game_reference(env, s)?,
    })
}

/// What every policy is measured against: the battery and the oracle's returns on it.
pub struct Reference {
    pub battery: Battery,
    pub oracle: OracleReference,
}

impl Reference {
    /// The battery of `env` and its oracle (cached in `out/oracle.json`).
    pub fn new(env: &str, s: &CardSettings, out: &Path, quiet: bool) -> Result<Reference> {
        let battery = battery(env)?;
        let oracle = oracle_reference_cached(&battery, s, out, quiet)?;
        Ok(Reference { battery, oracle })
    }
}

/// [`oracle_reference`], cached in `out/oracle.json` under the card's version, environment and
/// settings.
pub fn oracle_reference_cached(
    battery: &Battery,
    s: &CardSettings,
    out: &Path,
    quiet: bool,
) -> Result<OracleReference> {
    let key = serde_json::json!({
        "card_version": CARD_VERSION,
        "env": battery.env,
        "episodes": s.episodes,
        "seed": s.seed,
    });
    if !quiet {
        eprintln!("the oracle's reference returns (planned once per world)");
    }
    cached_json(quiet, &out.join("oracle.json"), key, || {
        oracle_reference(battery, s)
    })
}

/// A name safe as a file name.
fn file_stem(text: &str) -> String {
    text.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "._+-".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Measures one run on the battery. The exploitability attacker trains (one worker, so it
/// repeats bit for bit) into `attack_dir`, replacing what is there.
pub fn policy_card(
    run_dir: &Path,
    method: &str,
    reference: &Reference,
    s: &CardSettings,
    attack_dir: &Path,
    stop: &AtomicBool,
) -> Result<PolicyCard> {
    let (battery, oracle) = (&reference.battery, &reference.oracle);
    let cfg = run::read_run_config(run_dir)?;
    if cfg.env != battery.env {
        bail!(
            "{} is a policy of {}, but this card is for {}: a card compares policies of one environment",
            run_dir.display(),
            cfg.env,
            battery.env
        );
    }
    let file = policy::load_policy(run_dir)?;
    let mut actor = Actor::new(file.protagonist.clone());
    let env = battery.env.as_str();
    let clean_cond = clean_condition();
    let clean_returns = condition_returns(&mut actor, env, &clean_cond, s)?;
    let mut clean = Score::of(&[&clean_returns]);
    clean.worst = clean_returns.iter().copied().fold(f64::INFINITY, f64::min);
    let returns = battery
        .conditions
        .iter()
        .map(|c| condition_returns(&mut actor, env, c, s))
        .collect::<Result<Vec<_>>>()?;
    let categories: Vec<CategoryScore> = Category::ALL
        .iter()
        .map(|&cat| {
            let of_cat = |group: Option<&str>| -> Vec<&Vec<f64>> {
                battery
                    .conditions
                    .iter()
                    .zip(&returns)
                    .filter(|(c, _)| c.category == cat && group.is_none_or(|g| c.group == g))
                    .map(|(_, r)| r)
                    .collect()
            };
            let groups = unique_in_order(
                battery
                    .conditions
                    .iter()
                    .filter(|c| c.category == cat)
                    .map(|c| c.group.as_str()),
            )
            .into_iter()
            .map(|g| {
                let sc = Score::of(&of_cat(Some(g)));
                GroupScore {
                    group: g.to_string(),
                    mean: sc.mean,
                    worst: sc.worst,
                }
            })
            .collect();
            CategoryScore {
                category: cat,
                score: Score::of(&of_cat(None)),
                groups,
            }
        })
        .collect();
    let score = mean(&categories.iter().map(|c| c.score.mean).collect::<Vec<_>>());
    // The gap to the oracle in every world, the nominal one first.
    let (mut worst_gap, mut worst_gap_at) =
        (oracle.clean - clean.mean, "clean: nominal".to_string());
    for ((c, r), o) in battery
        .conditions
        .iter()
        .zip(&returns)
        .zip(&oracle.conditions)
    {
        let gap = o - mean(r);
        if gap > worst_gap {
            (worst_gap, worst_gap_at) = (gap, format!("{}: {}", c.group, c.label));
        }
    }
    let worst = categories
        .iter()
        .map(|c| c.score.worst)
        .fold(f64::INFINITY, f64::min);
    let exploitability = if s.attack_episodes > 0 {
        if attack_dir.exists() {
            std::fs::remove_dir_all(attack_dir)
                .with_context(|| format!("cannot clear {}", attack_dir.display()))?;
        }
        let r = attack::attack(
            &AttackSettings {
                run: run_dir.to_path_buf(),
                difficulty: ATTACK_DIFFICULTY,
                episodes: s.attack_episodes,
                seed: s.seed,
                eval_episodes: s.episodes,
                eval_seed: s.seed,
                out: attack_dir.to_path_buf(),
                quiet: true,
                workers: Some(1),
                policy_choice: None,
            },
            stop,
        )?;
        Some(Exploitability {
            clean: r.clean.mean,
            best_response: r.best_response.mean,
            drop: r.clean.mean - r.best_response.mean,
            attacker_run: attack_dir.display().to_string(),
        })
    } else {
        None
    };
    let planned_exploitability = {
        let settings = attack_settings(env, s, ATTACK_DIFFICULTY);
        attack::planned_attack(&file.protagonist, &settings)?.map(|attacked| {
            PlannedExploitability {
                clean: clean.mean,
                attacked: attacked.mean,
                drop: clean.mean - attacked.mean,
            }
        })
    };
    let summary: Option<Summary> = std::fs::read_to_string(run_dir.join(SUMMARY_FILE))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    Ok(PolicyCard {
        run: run_dir.display().to_string(),
        method: method.to_string(),
        seed: cfg.seed,
        fingerprint: fingerprint(run_dir)?,
        clean,
        categories,
        score,
        worst,
        worst_gap,
        worst_gap_at,
        exploitability,
        planned_exploitability,
        conditions: returns.iter().map(|r| mean(r)).collect(),
        wall_seconds: summary.as_ref().map(|s| s.wall_seconds),
        env_steps: summary.as_ref().map(|s| s.global_steps),
    })
}

/// [`policy_card`], cached in `out/policies/` under a key of everything it depends on (the
/// card's version, the environment, the settings and the policy's fingerprint), with the
/// attacker's run in `out/attacks/`.
pub fn policy_card_cached(
    run_dir: &Path,
    method: &str,
    reference: &Reference,
    s: &CardSettings,
    out: &Path,
    quiet: bool,
    stop: &AtomicBool,
) -> Result<PolicyCard> {
    let fp = fingerprint(run_dir)?;
    let cfg = run::read_run_config(run_dir)?;
    let stem = file_stem(&format!("{method}-seed{}-{}", cfg.seed, &fp[..12]));
    let key = serde_json::json!({
        "card_version": CARD_VERSION,
        "env": reference.battery.env,
        "settings": s,
        "fingerprint": fp,
        "method": method,
        "run": run_dir.display().to_string(),
    });
    let path = out.join("policies").join(format!("{stem}.json"));
    let attack_dir = out.join("attacks").join(&stem);
    cached_json(quiet, &path, key, || {
        policy_card(run_dir, method, reference, s, &attack_dir, stop)
    })
}

/// A metric's mean and 95 % interval across a method's runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MetricSummary {
    pub metric: String,
    pub mean: f64,
    /// None with one run.
    pub ci95: Option<(f64, f64)>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MethodSummary {
    pub method: String,
    pub runs: usize,
    pub seeds: Vec<u64>,
    pub metrics: Vec<MetricSummary>,
}

/// A method against a baseline on one metric, paired by seed.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Comparison {
    pub method: String,
    pub baseline: String,
    pub metric: String,
    pub higher_is_better: bool,
    pub difference: Difference,
    /// better / worse (the interval excludes 0), no difference established, or no interval.
    pub verdict: String,
}

/// The whole card: battery, every policy, the methods and their paired comparisons.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Card {
    pub card_version: u32,
    pub env: String,
    pub settings: CardSettings,
    pub attack_difficulty: f64,
    pub battery: Vec<Condition>,
    /// The oracle's returns: what was achievable in each world.
    pub oracle: OracleReference,
    pub policies: Vec<PolicyCard>,
    pub methods: Vec<MethodSummary>,
    pub comparisons: Vec<Comparison>,
}

/// The metrics compared between methods: name, value, whether higher is better.
pub fn metrics(p: &PolicyCard) -> Vec<(&'static str, Option<f64>, bool)> {
    let mut out = vec![
        ("clean", Some(p.clean.mean), true),
        ("score", Some(p.score), true),
        ("worst", Some(p.worst), true),
        ("worst gap", Some(p.worst_gap), false),
    ];
    for c in &p.categories {
        out.push((c.category.label(), Some(c.score.mean), true));
    }
    out.push((
        "exploitability",
        p.exploitability.as_ref().map(|e| e.drop),
        false,
    ));
    out.push((
        "planned exploitability",
        p.planned_exploitability.as_ref().map(|e| e.drop),
        false,
    ));
    out.push(("wall seconds", p.wall_seconds, false));
    out
}

fn verdict(d: &Difference, higher_is_better: bool) -> String {
    match d.ci95 {
        None => "no interval: fewer than 2 paired seeds".into(),
        Some((lo, hi)) => {
            let (lo, hi) = if higher_is_better {
                (lo, hi)
            } else {
                (-hi, -lo)
            };
            if lo > 0.0 {
                "better".into()
            } else if hi < 0.0 {
                "worse".into()
            } else {
                "no difference established".into()
            }
        }
    }
}

/// Assembles the card from measured policies: per-method summaries, and every method paired
/// by seed against each baseline present (`baselines` absent from the policies are skipped).
pub fn assemble(
    reference: &Reference,
    s: &CardSettings,
    policies: Vec<PolicyCard>,
    baselines: &[String],
) -> Card {
    let (battery, oracle) = (&reference.battery, &reference.oracle);
    let names = unique_in_order(policies.iter().map(|p| p.method.clone()));
    fn of<'a>(policies: &'a [PolicyCard], m: &str) -> Vec<&'a PolicyCard> {
        policies.iter().filter(|p| p.method == m).collect()
    }
    let methods = names
        .iter()
        .map(|m| {
            let runs = of(&policies, m);
            let metric_names: Vec<&str> = metrics(runs[0]).iter().map(|x| x.0).collect();
            let metrics = metric_names
                .iter()
                .enumerate()
                .filter_map(|(k, &name)| {
                    let values: Vec<f64> = runs.iter().filter_map(|p| metrics(p)[k].1).collect();
                    (!values.is_empty()).then(|| {
                        let (mean, half) = mean_ci95(&values);
                        MetricSummary {
                            metric: name.to_string(),
                            mean,
                            ci95: (values.len() >= 2).then_some((mean - half, mean + half)),
                        }
                    })
                })
                .collect();
            MethodSummary {
                method: m.clone(),
                runs: runs.len(),
                seeds: runs.iter().map(|p| p.seed).collect(),
                metrics,
            }
        })
        .collect();
    let mut comparisons = vec![];
    for b in baselines.iter().filter(|b| names.contains(b)) {
        for m in names.iter().filter(|m| *m != b) {
            let base = of(&policies, b);
            let this = of(&policies, m);
            for (k, (name, _, higher)) in metrics(this[0]).into_iter().enumerate() {
                let values = |runs: &[&PolicyCard]| -> Vec<(u64, f64)> {
                    runs.iter()
                        .filter_map(|p| metrics(p)[k].1.map(|v| (p.seed, v)))
                        .collect()
                };
                let (a, bv) = (values(&this), values(&base));
                if a.is_empty() || bv.is_empty() {
                    continue;
                }
                let difference = paired_difference(&a, &bv);
                if difference.a_values.is_empty() {
                    continue;
                }
                comparisons.push(Comparison {
                    method: m.clone(),
                    baseline: b.clone(),
                    metric: name.to_string(),
                    higher_is_better: higher,
                    verdict: verdict(&difference, higher),
                    difference,
                });
            }
        }
    }
    Card {
        card_version: CARD_VERSION,
        env: battery.env.clone(),
        settings: s.clone(),
        attack_difficulty: ATTACK_DIFFICULTY,
        battery: battery.conditions.clone(),
        oracle: oracle.clone(),
        policies,
        methods,
        comparisons,
    }
}

/// Runs the card on `policies` (each a run directory of the same environment), caching each
/// policy's card under `out`. A policy without a label is grouped by its config's `algo`.
pub fn run_card(
    policies: &[PolicySpec],
    s: &CardSettings,
    baselines: &[String],
    out: &Path,
    quiet: bool,
    stop: &AtomicBool,
) -> Result<Card> {
    if policies.is_empty() {
        bail!("--policy: give at least one run directory");
    }
    if s.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let mut labelled = vec![];
    for p in policies {
        if !p.run.join(run::CONFIG_FILE).exists() {
            bail!(
                "--policy {}: not a run directory (no {}); the card reads the run's environment and seed from it",
                p.run.display(),
                run::CONFIG_FILE
            );
        }
        let cfg = run::read_run_config(&p.run)?;
        labelled.push((
            p.label.clone().unwrap_or(cfg.algo.to_string()),
            cfg.env,
            &p.run,
        ));
    }
    // A baseline that names no method would silently drop its comparisons.
    let methods: Vec<&str> = unique_in_order(labelled.iter().map(|(m, _, _)| m.as_str()));
    if let Some(b) = baselines.iter().find(|b| !methods.contains(&b.as_str())) {
        bail!(
            "--baseline {b}: no policy has that method label (the labels: {}); label runs with LABEL=RUN in --policy",
            methods.join(", ")
        );
    }
    let env = labelled[0].1.clone();
    // Refuse an environment without a battery before planning anything.
    battery(&env)?;
    for (_, e, run) in &labelled {
        if *e != env {
            bail!(
                "{} is a policy of {e}, but {} is of {env}: a card compares policies of one environment",
                run.display(),
                labelled[0].2.display()
            );
        }
    }
    let reference = Reference::new(&env, s, out, quiet)?;
    let mut cards = vec![];
    for (i, (method, _, run)) in labelled.iter().enumerate() {
        if !quiet {
            eprintln!(
                "[{}/{}] robustness card of {} ({method})",
                i + 1,
                labelled.len(),
                run.display()
            );
        }
        cards.push(policy_card_cached(
            run, method, &reference, s, out, quiet, stop,
        )?);
    }
    let baselines = if baselines.is_empty() {
        vec![labelled[0].0.clone()]
    } else {
        baselines.to_vec()
    };
    Ok(assemble(&reference, s, cards, &baselines))
}

fn f1(x: f64) -> String {
    format!("{x:.1}")
}

fn with_ci(m: &MetricSummary) -> String {
    match m.ci95 {
        Some((lo, hi)) => format!("{:.1} [{:.1}, {:.1}]", m.mean, lo, hi),
        None => format!("{:.1}", m.mean),
    }
}

fn diff_text(d: &Difference) -> String {
    match d.ci95 {
        Some((lo, hi)) => format!("{:+.1} [{:+.1}, {:+.1}]", d.diff, lo, hi),
        None => format!("{:+.1} (n = {})", d.diff, d.a_values.len()),
    }
}

impl Card {
    pub fn method(&self, name: &str) -> Option<&MethodSummary> {
        self.methods.iter().find(|m| m.method == name)
    }

    /// The comparison of `method` against `baseline` on `metric`.
    pub fn comparison(&self, method: &str, baseline: &str, metric: &str) -> Option<&Comparison> {
        self.comparisons
            .iter()
            .find(|c| c.method == method && c.baseline == baseline && c.metric == metric)
    }

    /// The card as Markdown tables: per policy, per test (method means), per method (with 95 %
    /// intervals across runs) and the paired differences against each baseline.
    pub fn markdown(&self) -> String {
        let mut o = String::new();
        let s = &self.settings;
        let attack = if s.attack_episodes > 0 {
            format!(
                "exploitability: a best-response attacker trained for {} episodes at D = {}",
                s.attack_episodes, self.attack_difficulty
            )
        } else {
            "no exploitability test (--attack-episodes 0)".into()
        };
        let _ = writeln!(
            o,
            "Robustness card v{} on {}: {} conditions, {} episodes each, evaluation seed {}; {}.\n",
            self.card_version,
            self.env,
            self.battery.len(),
            s.episodes,
            s.seed,
            attack
        );
        let _ = writeln!(
            o,
            "Returns (higher is better); each category: mean of its conditions / 10th percentile of all its episodes / \
             worst condition's mean (so the worst can lie above the 10th percentile). Score = mean of the three category means. Worst gap = the largest shortfall against the oracle (a controller that knows \
             each world's physics and state; lower is better), and where. Exploitability = return lost to the learned attacker; \
             planned = return lost to the attacker that plans its pushes against the policy (lower is better).\n"
        );
        if let Some(g) = &self.oracle.game {
            let _ = writeln!(
                o,
                "Planned attack at D = {}: a controller that plans the game (max over its torques of min over the pushes) scores {} clean and {} against it (drop {}); the oracle scores {} clean.\n",
                g.difficulty,
                f1(g.clean),
                f1(g.attacked),
                f1(g.drop),
                f1(self.oracle.clean)
            );
        }
        let _ = writeln!(
            o,
            "| policy | method | seed | clean | parameter shifts | disturbances | sensing and actuation | score | worst | worst gap (where) | exploitability | planned |\n|---|---|---|---|---|---|---|---|---|---|---|---|"
        );
        for p in &self.policies {
            let cats: Vec<String> = p
                .categories
                .iter()
                .map(|c| {
                    format!(
                        "{} / {} / {}",
                        f1(c.score.mean),
                        f1(c.score.p10),
                        f1(c.score.worst)
                    )
                })
                .collect();
            let _ = writeln!(
                o,
                "| {} | {} | {} | {} | {} | {} | {} | {} ({}) | {} | {} |",
                p.run,
                p.method,
                p.seed,
                f1(p.clean.mean),
                cats.join(" | "),
                f1(p.score),
                f1(p.worst),
                f1(p.worst_gap),
                p.worst_gap_at,
                p.exploitability.as_ref().map_or("-".into(), |e| f1(e.drop)),
                p.planned_exploitability
                    .as_ref()
                    .map_or("-".into(), |e| f1(e.drop))
            );
        }
        let names: Vec<&str> = self.methods.iter().map(|m| m.method.as_str()).collect();
        let _ = writeln!(
            o,
            "\nPer test, mean / worst condition (averaged over each method's runs):\n\n| category | test | {} |\n|---|---|{}",
            names.join(" | "),
            "---|".repeat(names.len())
        );
        for &(group, cat, _, _) in GROUPS {
            let cells: Vec<String> = names
                .iter()
                .map(|m| {
                    let gs: Vec<&GroupScore> = self
                        .policies
                        .iter()
                        .filter(|p| p.method == *m)
                        .flat_map(|p| p.categories.iter().flat_map(|c| &c.groups))
                        .filter(|g| g.group == group)
                        .collect();
                    if gs.is_empty() {
                        return "-".into();
                    }
                    let mm = mean(&gs.iter().map(|g| g.mean).collect::<Vec<_>>());
                    let mw = mean(&gs.iter().map(|g| g.worst).collect::<Vec<_>>());
                    format!("{} / {}", f1(mm), f1(mw))
                })
                .collect();
            let _ = writeln!(o, "| {} | {group} | {} |", cat.label(), cells.join(" | "));
        }
        let _ = writeln!(
            o,
            "\nPer method, mean [95% CI across runs]:\n\n| method | runs | clean | score | worst | worst gap | parameter shifts | disturbances | sensing and actuation | exploitability | planned |\n|---|---|---|---|---|---|---|---|---|---|---|"
        );
        for m in &self.methods {
            let get = |name: &str| {
                m.metrics
                    .iter()
                    .find(|x| x.metric == name)
                    .map_or("-".into(), with_ci)
            };
            let _ = writeln!(
                o,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                m.method,
                m.runs,
                get("clean"),
                get("score"),
                get("worst"),
                get("worst gap"),
                get("parameter shifts"),
                get("disturbances"),
                get("sensing and actuation"),
                get("exploitability"),
                get("planned exploitability")
            );
        }
        let pairs = unique_in_order(
            self.comparisons
                .iter()
                .map(|c| (c.method.as_str(), c.baseline.as_str())),
        );
        if !pairs.is_empty() {
            let _ = writeln!(
                o,
                "\nPaired differences (method − baseline, paired by seed), mean [95% CI]; worst gap and exploitability: lower is better:\n\n| method − baseline | pairs | clean | score | worst | worst gap | parameter shifts | disturbances | sensing and actuation | exploitability | planned |\n|---|---|---|---|---|---|---|---|---|---|---|"
            );
            for (m, b) in pairs {
                let get = |metric: &str| {
                    self.comparison(m, b, metric)
                        .map_or("-".into(), |c| diff_text(&c.difference))
                };
                let n = self
                    .comparison(m, b, "score")
                    .map_or(0, |c| c.difference.a_values.len());
                let _ = writeln!(
                    o,
                    "| {m} − {b} | {n} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                    get("clean"),
                    get("score"),
                    get("worst"),
                    get("worst gap"),
                    get("parameter shifts"),
                    get("disturbances"),
                    get("sensing and actuation"),
                    get("exploitability"),
                    get("planned exploitability")
                );
            }
        }
        o
    }

    /// One CSV row per policy and condition (the figure's data).
    pub fn conditions_csv(&self) -> String {
        let mut o =
            String::from("run,method,seed,category,test,level,x,mean_return,oracle_return\n");
        for p in &self.policies {
            for ((c, r), or) in self
                .battery
                .iter()
                .zip(&p.conditions)
                .zip(&self.oracle.conditions)
            {
                let _ = writeln!(
                    o,
                    "{},{},{},{},{},\"{}\",{},{},{}",
                    p.run,
                    p.method,
                    p.seed,
                    c.category.label(),
                    c.group,
                    c.label,
                    c.x,
                    r,
                    or
                );
            }
        }
        o
    }

    /// The figure's panels: one per test, in [`GROUPS`] order, a line per method (the mean over
    /// its runs) with a 95 % band across runs; each line starts from the clean return at the
    /// nominal world's place on the axis, so the panel shows the fall from nominal.
    pub fn charts(&self) -> Vec<Chart> {
        let names = unique_in_order(self.policies.iter().map(|p| p.method.as_str()));
        GROUPS
            .iter()
            .filter_map(|&(group, cat, axis, nominal)| {
                let idx: Vec<usize> = (0..self.battery.len())
                    .filter(|&i| self.battery[i].group == group)
                    .collect();
                if idx.is_empty() {
                    return None;
                }
                // Bands are cut at the runs' own range (plus a tenth of it): with two or three
                // runs a t-interval is many times wider than the data and would flatten every
                // line; cut, it still shows where the interval runs off the panel.
                let mut all: Vec<f64> = self
                    .policies
                    .iter()
                    .flat_map(|p| idx.iter().map(|&i| p.conditions[i]))
                    .collect();
                if nominal.is_some() {
                    all.extend(self.policies.iter().map(|p| p.clean.mean));
                }
                let (lo_all, hi_all) = all
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                        (a.min(v), b.max(v))
                    });
                let pad = 0.1 * (hi_all - lo_all);
                let clip = |v: f64| v.clamp(lo_all - pad, hi_all + pad);
                let mut series: Vec<Series> = names
                    .iter()
                    .map(|m| {
                        let runs: Vec<&PolicyCard> =
                            self.policies.iter().filter(|p| p.method == *m).collect();
                        // (x, values across runs), the nominal point first, sorted by x.
                        let mut points: Vec<(f64, Vec<f64>)> = idx
                            .iter()
                            .map(|&i| {
                                (
                                    self.battery[i].x,
                                    runs.iter().map(|p| p.conditions[i]).collect(),
                                )
                            })
                            .collect();
                        if let Some(x) = nominal {
                            points.push((x, runs.iter().map(|p| p.clean.mean).collect()));
                        }
                        points.sort_by(|a, b| a.0.total_cmp(&b.0));
                        let (mut y, mut lo, mut hi) = (vec![], vec![], vec![]);
                        for (_, v) in &points {
                            let (mu, half) = mean_ci95(v);
                            y.push(mu);
                            lo.push(clip(mu - half));
                            hi.push(clip(mu + half));
                        }
                        let n = runs.len();
                        Series {
                            label: format!("{m} ({n} run{})", if n == 1 { "" } else { "s" }),
                            x: points.iter().map(|p| p.0).collect(),
                            y,
                            band: (n >= 2).then_some((lo, hi)),
                        }
                    })
                    .collect();
                // The oracle's line: what was achievable in each world (no band: it is one
                // controller, the same for every method).
                let mut reference: Vec<(f64, f64)> = idx
                    .iter()
                    .map(|&i| (self.battery[i].x, self.oracle.conditions[i]))
                    .collect();
                if let Some(x) = nominal {
                    reference.push((x, self.oracle.clean));
                }
                reference.sort_by(|a, b| a.0.total_cmp(&b.0));
                series.push(Series {
                    label: "oracle (knows the physics)".into(),
                    x: reference.iter().map(|p| p.0).collect(),
                    y: reference.iter().map(|p| p.1).collect(),
                    band: None,
                });
                let title = match nominal {
                    Some(_) => format!("{}: {group} (incl. nominal)", cat.label()),
                    None => format!("{}: {group}", cat.label()),
                };
                Some(Chart {
                    title,
                    x_label: axis.into(),
                    y_label: "mean return".into(),
                    series,
                })
            })
            .collect()
    }

    /// Writes `card.json`, `card.md`, `conditions.csv` and `card.png` into `out`.
    pub fn write(&self, out: &Path) -> Result<()> {
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
        write_atomic(
            &out.join("card.json"),
            serde_json::to_string_pretty(self)?.as_bytes(),
        )?;
        write_atomic(&out.join("card.md"), self.markdown().as_bytes())?;
        write_atomic(
            &out.join("conditions.csv"),
            self.conditions_csv().as_bytes(),
        )?;
        plot::grid_charts(&out.join("card.png"), &self.charts(), 3)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pendulum_battery_is_the_documented_one() {
        let b = battery("pendulum-v1").unwrap();
        let count = |g: &str| b.conditions.iter().filter(|c| c.group == g).count();
        for (g, n) in [
            ("mass", 6),
            ("length", 6),
            ("gravity", 6),
            ("damping", 6),
            ("friction", 6),
            ("joint", JOINT_POINTS),
            ("random torque", 3),
            ("inverse force", 3),
            ("impulse", 2),
            ("observation noise", 3),
            ("observation delay", 2),
            ("action delay", 2),
            ("actuator gain", 3),
        ] {
            assert_eq!(count(g), n, "{g}");
        }
        assert_eq!(b.conditions.len(), 64);
        // Every group is in the figure's table, in its category.
        for c in &b.conditions {
            assert!(GROUPS
                .iter()
                .any(|&(g, cat, _, _)| g == c.group && cat == c.category));
        }
        let f = scale_factors();
        assert!((f[0] - 0.5).abs() < 1e-12 && (f[5] - 2.0).abs() < 1e-12);
        let top_damping = b.conditions.iter().rfind(|c| c.group == "damping").unwrap();
        assert!((top_damping.x - 0.3).abs() < 1e-12);
        // The same battery every time (the joint grid's seed is fixed), and every world builds.
        assert_eq!(battery("pendulum-v1").unwrap().conditions, b.conditions);
        for c in &b.conditions {
            let mut p = c.perturb.clone();
            if let Some(imp) = &c.impulse {
                p.impact = Some(impulse_of(imp, 0, 0));
            }
            world::make("pendulum-v1", &c.physics, &p, c.difficulty).unwrap();
        }
    }

    #[test]
    fn other_environments_are_refused_in_one_line() {
        let e = battery("point-mass").unwrap_err().to_string();
        assert!(
            e.contains("no battery for point-mass") && !e.contains('\n'),
            "{e}"
        );
        assert!(battery("nope")
            .unwrap_err()
            .to_string()
            .contains("unknown environment"));
    }

    #[test]
    fn impulses_depend_on_seed_and_episode_only() {
        let imp = Impulse {
            torque: 4.0,
            steps: 5,
            earliest: 50,
            latest: 150,
        };
        assert_eq!(impulse_of(&imp, 3, 7), impulse_of(&imp, 3, 7));
        let starts: Vec<usize> = (0..50).map(|i| impulse_of(&imp, 3, i).start).collect();
        assert!(starts.iter().all(|s| (50..150).contains(s)));
        assert!(starts.iter().any(|&s| s != starts[0]));
        let signs: Vec<f64> = (0..50).map(|i| impulse_of(&imp, 3, i).torque).collect();
        assert!(signs.contains(&4.0) && signs.contains(&-4.0));
    }

    #[test]
    fn policy_specs_take_an_optional_label() {
        assert_eq!(
            PolicySpec::parse("dr=runs/dr-seed0"),
            PolicySpec {
                label: Some("dr".into()),
                run: "runs/dr-seed0".into()
            }
        );
        assert_eq!(PolicySpec::parse("runs/x=1").label, None);
        assert_eq!(PolicySpec::parse("runs/a").label, None);
    }
}
