//! Options shared by the commands and by the experiment drivers (sweep, recover, reproduce):
//! physics overrides and evaluation settings. They derive clap's `Args` so that the command line
//! uses them as they are and a sweep or the reproduction builds them in code the same way.

use anyhow::{bail, Context, Result};
use ara3c::env::pendulum::{ActuatorModel, Impact, PendulumConfig};
use ara3c::experiments::eval::{EvalSettings, Opponent};
use ara3c::run;
use ara3c::run::config::TrainConfig;
use ara3c::run::policy::{self, Actor};
use clap::Args;
use std::path::Path;

/// Sets `target.field` from every flag that was given.
macro_rules! apply_flags {
    ($src:expr, $dst:expr; $($f:ident),+ $(,)?) => {
        $( if let Some(v) = &$src.$f { $dst.$f = v.clone(); } )+
    };
}

/// Physical variations of the environment (each overrides the config / the run's value).
#[derive(Args, Clone, Debug, Default)]
pub struct PhysicsArgs {
    /// Gravity (m/s^2).
    #[arg(long, help_heading = "Physics", allow_negative_numbers = true)]
    pub g: Option<f64>,
    /// Rod mass (kg).
    #[arg(long, help_heading = "Physics", allow_negative_numbers = true)]
    pub m: Option<f64>,
    /// Rod length (m).
    #[arg(
        long = "length",
        help_heading = "Physics",
        allow_negative_numbers = true
    )]
    pub l: Option<f64>,
    /// Integration step (s).
    #[arg(long, help_heading = "Physics", allow_negative_numbers = true)]
    pub dt: Option<f64>,
    /// Speed limit (rad/s).
    #[arg(long, help_heading = "Physics", allow_negative_numbers = true)]
    pub max_speed: Option<f64>,
    /// Actuator limit (N m).
    #[arg(long, help_heading = "Physics", allow_negative_numbers = true)]
    pub max_torque: Option<f64>,
    /// Episode length (steps).
    #[arg(long, help_heading = "Physics", allow_negative_numbers = true)]
    pub time_limit: Option<usize>,
    /// single-actuator | two-motors.
    #[arg(long, help_heading = "Physics", allow_negative_numbers = true)]
    pub actuator: Option<ActuatorModel>,
    /// Point mass at the rod's end (kg).
    #[arg(long, help_heading = "Physics", allow_negative_numbers = true)]
    pub end_mass: Option<f64>,
    /// Viscous damping (N m s/rad).
    #[arg(long, help_heading = "Physics", allow_negative_numbers = true)]
    pub damping: Option<f64>,
    /// Coulomb friction torque (N m).
    #[arg(long, help_heading = "Physics", allow_negative_numbers = true)]
    pub friction: Option<f64>,
    /// Std of Gaussian noise on the protagonist's torque.
    #[arg(long, help_heading = "Physics", allow_negative_numbers = true)]
    pub actuator_noise: Option<f64>,
    /// Std of Gaussian noise on each observation value.
    #[arg(long, help_heading = "Physics", allow_negative_numbers = true)]
    pub obs_noise: Option<f64>,
    /// External torque TORQUE@STEP:STEPS, e.g. 6@100:5.
    #[arg(long, help_heading = "Physics", allow_hyphen_values = true)]
    pub impact: Option<Impact>,
    /// Reset range of θ, LOW,HIGH (0 = upright), e.g. -0.1,0.1 to start near the top.
    #[arg(long, help_heading = "Physics", allow_hyphen_values = true, value_parser = parse_range)]
    pub init_theta: Option<[f64; 2]>,
    /// Reset range of θ̇, LOW,HIGH.
    #[arg(long, help_heading = "Physics", allow_hyphen_values = true, value_parser = parse_range)]
    pub init_thetadot: Option<[f64; 2]>,
}

/// `LOW,HIGH` as two numbers (the physics validation checks their order).
fn parse_range(s: &str) -> Result<[f64; 2], String> {
    let bad = || format!("`{s}` is not a range LOW,HIGH, e.g. -0.1,0.1");
    let (lo, hi) = s.split_once(',').ok_or_else(bad)?;
    Ok([
        lo.trim().parse().map_err(|_| bad())?,
        hi.trim().parse().map_err(|_| bad())?,
    ])
}

impl PhysicsArgs {
    pub fn apply(&self, p: &mut PendulumConfig) {
        apply_flags!(self, p; g, m, l, dt, max_speed, max_torque, time_limit, actuator, end_mass,
            damping, friction, actuator_noise, obs_noise, init_theta, init_thetadot);
        if let Some(i) = self.impact {
            p.impact = Some(i);
        }
    }
}

/// Where to evaluate and against whom: shared by eval, sweep, recover.
#[derive(Args, Clone, Debug)]
pub struct EvalArgs {
    /// Episodes to play.
    #[arg(long, default_value_t = 100)]
    pub episodes: usize,
    /// Seed of the initial states and noise (same seed = same initial states for every policy).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Environment (default: the run's).
    #[arg(long)]
    pub env: Option<String>,
    /// Difficulty D bounding the adversary (default: the run's when an adversary plays, else 0).
    #[arg(long, allow_negative_numbers = true)]
    pub difficulty: Option<f64>,
    /// The adversary: `none`, `random`, `inverse` (−k × protagonist torque), `own` (the
    /// policy's own co-trained adversary), or a run directory / policy file with an adversary.
    #[arg(long, default_value = "none")]
    pub adversary: String,
    /// k of the inverse adversary.
    #[arg(long, default_value_t = 1.0)]
    pub inverse_k: f64,
    /// Sample actions from the policy instead of playing its mean.
    #[arg(long)]
    pub stochastic: bool,
    #[command(flatten)]
    pub physics: PhysicsArgs,
}

/// The run config next to a policy, when there is one.
fn run_config_of(policy: &Path) -> Option<TrainConfig> {
    let dir = if policy.is_dir() {
        policy.to_path_buf()
    } else {
        policy.parent()?.to_path_buf()
    };
    dir.join(run::CONFIG_FILE)
        .exists()
        .then(|| run::read_run_config(&dir).ok())
        .flatten()
}

/// Loads a protagonist and works out the evaluation settings and opponent from the flags.
pub fn prepare(policy_path: &Path, args: &EvalArgs) -> Result<(Actor, EvalSettings, Opponent)> {
    let file = policy::load_policy(policy_path)?;
    let run_cfg = run_config_of(policy_path);
    let env = args
        .env
        .clone()
        .or_else(|| run_cfg.as_ref().map(|c| c.env.clone()))
        .or_else(|| file.metadata.get("env").cloned())
        .unwrap_or_else(|| "pendulum-v1".to_string());
    let mut physics = run_cfg
        .as_ref()
        .map(|c| c.physics.clone())
        .unwrap_or_default();
    args.physics.apply(&mut physics);
    let opponent = match args.adversary.as_str() {
        "none" => Opponent::None,
        "random" => Opponent::Random,
        "inverse" => {
            if !args.inverse_k.is_finite() {
                bail!("--inverse-k must be a finite number");
            }
            Opponent::Inverse { k: args.inverse_k }
        }
        "own" => {
            let adv = file.adversary.clone().ok_or_else(|| {
                anyhow::anyhow!(
                    "--adversary own: {} has no adversary (trained with --algo a3c)",
                    policy_path.display()
                )
            })?;
            Opponent::Trained(Box::new(Actor::new(adv)))
        }
        path => {
            let adv_file = policy::load_policy(Path::new(path))
                .with_context(|| format!("--adversary {path} (expected none, random, inverse, own, or a run with an adversary)"))?;
            let adv = adv_file.adversary.ok_or_else(|| {
                anyhow::anyhow!(
                    "--adversary {path}: that run has no adversary (trained with --algo a3c)"
                )
            })?;
            Opponent::Trained(Box::new(Actor::new(adv)))
        }
    };
    let default_d = match opponent {
        Opponent::None => 0.0,
        _ => run_cfg
            .as_ref()
            .map_or(TrainConfig::default().difficulty, |c| c.difficulty),
    };
    let settings = EvalSettings {
        env,
        physics,
        difficulty: args.difficulty.unwrap_or(default_d),
        episodes: args.episodes,
        seed: args.seed,
        stochastic: args.stochastic,
    };
    Ok((Actor::new(file.protagonist), settings, opponent))
}

/// The non-default physics, as `name=value` pairs.
pub fn physics_changes(p: &PendulumConfig) -> String {
    let d = serde_json::to_value(PendulumConfig::default()).unwrap_or_default();
    let v = serde_json::to_value(p).unwrap_or_default();
    let mut out = vec![];
    if let (Some(d), Some(v)) = (d.as_object(), v.as_object()) {
        for (k, val) in v {
            if d.get(k) != Some(val) {
                out.push(format!("{k}={val}"));
            }
        }
    }
    if out.is_empty() {
        "default".to_string()
    } else {
        out.join(" ")
    }
}
