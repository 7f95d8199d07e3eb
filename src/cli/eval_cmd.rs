//! `ara3c eval …`

use super::args::PhysicsArgs;
use anyhow::{bail, Context, Result};
use ara3c::config::TrainConfig;
use ara3c::env::pendulum::PendulumConfig;
use ara3c::eval::{self, EvalSettings, Opponent};
use ara3c::policy::{self, Actor};
use ara3c::run;
use clap::Args;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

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
    #[arg(long)]
    pub difficulty: Option<f64>,
    /// The adversary: a run directory or policy file with a trained adversary, `random`,
    /// `inverse` (−k × protagonist torque) or `none`.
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

#[derive(Args)]
pub struct EvalCmd {
    /// Run directory or policy file.
    #[arg(long)]
    policy: PathBuf,
    #[command(flatten)]
    eval: EvalArgs,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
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
        path => {
            let adv_file = policy::load_policy(Path::new(path))
                .with_context(|| format!("--adversary {path} (expected none, random, inverse, or a run with an adversary)"))?;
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

pub fn run(cmd: EvalCmd) -> Result<ExitCode> {
    let (mut actor, settings, mut opponent) = prepare(&cmd.policy, &cmd.eval)?;
    let report = eval::evaluate(&mut actor, &mut opponent, &settings)?;
    let s = report.stats;
    if cmd.json {
        let out = serde_json::json!({
            "policy": cmd.policy.display().to_string(),
            "env": settings.env,
            "episodes": settings.episodes,
            "seed": settings.seed,
            "stochastic": settings.stochastic,
            "adversary": opponent.describe(),
            "difficulty": settings.difficulty,
            "physics": settings.physics,
            "stats": s,
            "returns": report.returns,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!(
            "policy {} ({}) on {}, {} episodes, seed {}",
            cmd.policy.display(),
            if settings.stochastic {
                "stochastic"
            } else {
                "deterministic"
            },
            settings.env,
            settings.episodes,
            settings.seed
        );
        println!(
            "adversary: {}, D = {}; physics: {}",
            opponent.describe(),
            settings.difficulty,
            physics_changes(&settings.physics)
        );
        println!(
            "return: mean {:.1} (95% CI [{:.1}, {:.1}]), std {:.1}, min {:.1}, 5% {:.1}, median {:.1}, max {:.1}",
            s.mean, s.ci95_low, s.ci95_high, s.std, s.min, s.q05, s.median, s.max
        );
    }
    Ok(ExitCode::SUCCESS)
}
