//! Evaluation as a user asks for it: a policy path plus flags ([`EvalRequest`]) resolved against
//! the run the policy came from into what to play ([`prepare`]). The rollouts themselves are
//! [`crate::rollout`], re-exported here.

use crate::config::TrainConfig;
use crate::env::params::EnvParams;
use crate::env::perturb::Perturbations;
use crate::run;
use crate::run::policy::{self, Actor, PolicyChoice};
use crate::world;
use anyhow::{bail, Context, Result};
use std::path::Path;

pub use crate::rollout::{
    evaluate, make_env, play_episode, EvalReport, EvalSettings, Opponent, TraceStep,
};

/// The run config next to a policy (`RUN`, `RUN/policy.safetensors`, `RUN/best.safetensors`),
/// when there is one.
fn run_config_of(policy: &Path) -> Result<Option<TrainConfig>> {
    let dir = policy::run_dir_of(policy);
    if !dir.join(run::CONFIG_FILE).exists() {
        return Ok(None);
    }
    // A config.toml that is there but unreadable is an error, never a silent fall back to
    // default physics: the evaluation would measure another world than the one trained on.
    run::read_run_config(&dir)
        .map(Some)
        .with_context(|| format!("the run beside {}", policy.display()))
}

/// What to evaluate a policy on and against, as the user said it (`ara3c eval`'s flags, the
/// Python package's `ara3c.evaluate` arguments); [`prepare`] fills in the rest from the run.
#[derive(Clone, Debug)]
pub struct EvalRequest {
    pub episodes: usize,
    pub seed: u64,
    /// Environment (default: the run's).
    pub env: Option<String>,
    /// Difficulty D (default: the run's when an adversary plays, else 0).
    pub difficulty: Option<f64>,
    /// `none`, `random`, `inverse`, `own`, or a run directory / policy file with an adversary.
    pub adversary: String,
    /// k of the inverse adversary.
    pub inverse_k: f64,
    pub stochastic: bool,
    pub policy_choice: Option<PolicyChoice>,
    /// Changes to the world trained on: a table with `physics` and `perturb` sub-tables.
    pub world: toml::Table,
}

impl Default for EvalRequest {
    fn default() -> Self {
        EvalRequest {
            episodes: 100,
            seed: 0,
            env: None,
            difficulty: None,
            adversary: "none".into(),
            inverse_k: 1.0,
            stochastic: false,
            policy_choice: None,
            world: toml::Table::new(),
        }
    }
}

/// Merges `world`'s `physics` and `perturb` sub-tables over `physics` and `perturb`; any other
/// key is an error naming it.
pub fn apply_world(
    world: &toml::Table,
    physics: &mut EnvParams,
    perturb: &mut Perturbations,
) -> Result<()> {
    for (key, value) in world {
        let table = value
            .as_table()
            .ok_or_else(|| anyhow::anyhow!("`{key}` must be a table of settings"))?;
        match key.as_str() {
            "physics" => physics.merge(table.clone()),
            "perturb" => *perturb = perturb.merged(table)?,
            other => bail!("unknown setting group `{other}` (expected physics or perturb)"),
        }
    }
    Ok(())
}

/// Loads a protagonist and works out the evaluation settings and opponent from a request.
pub fn prepare(policy_path: &Path, args: &EvalRequest) -> Result<(Actor, EvalSettings, Opponent)> {
    let file = policy::load_policy_choice(policy_path, args.policy_choice)?;
    let run_cfg = run_config_of(policy_path)?;
    let recorded = file.metadata.get("env").cloned();
    if let (None, None, Some(name)) = (&args.env, &run_cfg, &recorded) {
        if world::check_name(name).is_err() {
            bail!(
                "{} was trained on `{name}` (its metadata), which this build does not know: give --env NAME to evaluate it on a known environment (see `ara3c env list`)",
                policy_path.display()
            );
        }
    }
    let env = args
        .env
        .clone()
        .or_else(|| run_cfg.as_ref().map(|c| c.env.clone()))
        .or(recorded)
        .unwrap_or_else(|| "pendulum-v1".to_string());
    // The world trained on: the run's config, else what the policy file recorded.
    let (mut physics, mut perturb) = match (&run_cfg, file.trained_world()?) {
        (Some(c), _) => (c.physics.clone(), c.perturb.clone()),
        (None, Some(world)) => world,
        (None, None) => Default::default(),
    };
    // An environment with other parameters than the one trained on (a pendulum-v0 policy on
    // rig-v0, say) starts from its own defaults, not from the trained world's table; one with the
    // same parameters (pendulum-v0 and -v1) keeps the trained world.
    let trained_env = run_cfg
        .as_ref()
        .map(|c| c.env.clone())
        .or_else(|| file.metadata.get("env").cloned());
    if let Some(trained) = trained_env.filter(|t| *t != env) {
        let names = |e: &str| {
            world::parameters(e)
                .map(|f| f.iter().map(|f| f.name).collect::<Vec<_>>())
                .ok()
        };
        if names(&trained) != names(&env) {
            physics = EnvParams::new();
        }
    }
    apply_world(&args.world, &mut physics, &mut perturb)?;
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
            if let Some(mode) = file.metadata.get("action_robust") {
                bail!(
                    "--adversary own: {} was trained action-robust ({mode}): its adversary mixes into the protagonist's action and cannot push through the environment; use random, inverse or an ar-a3c run's adversary",
                    policy_path.display()
                );
            }
            let adv = file.adversary.clone().ok_or_else(|| {
                anyhow::anyhow!(
                    "--adversary own: {} has no adversary (trained without one: --algo a3c, or ppo without --adversary learned)",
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
                    "--adversary {path}: that run has no adversary (trained without one: --algo a3c, or ppo without --adversary learned)"
                )
            })?;
            Opponent::Trained(Box::new(Actor::new(adv)))
        }
    };
    let trained_d = run_cfg
        .as_ref()
        .map(|c| c.difficulty)
        .or_else(|| file.metadata.get("difficulty").and_then(|d| d.parse().ok()));
    let default_d = match opponent {
        Opponent::None => 0.0,
        _ => trained_d.unwrap_or(TrainConfig::default().difficulty),
    };
    let settings = EvalSettings {
        env,
        physics,
        perturb,
        difficulty: args.difficulty.unwrap_or(default_d),
        episodes: args.episodes,
        seed: args.seed,
        stochastic: args.stochastic,
    };
    Ok((Actor::new(file.protagonist), settings, opponent))
}

/// The parameters and perturbations that differ from the defaults, as `name=value` pairs.
pub fn physics_changes(env: &str, physics: &EnvParams, perturb: &Perturbations) -> String {
    let defaults = world::resolve(env, &EnvParams::new()).unwrap_or_default();
    let mut out: Vec<String> = physics
        .0
        .iter()
        .filter(|(k, v)| defaults.get(k) != Some(v))
        .map(|(k, v)| format!("{k}={v}"))
        .collect();
    let d = toml::Table::try_from(Perturbations::default()).unwrap_or_default();
    let p = toml::Table::try_from(perturb).unwrap_or_default();
    for (k, v) in &p {
        if d.get(k) != Some(v) {
            out.push(format!("{k}={v}"));
        }
    }
    if out.is_empty() {
        "default".to_string()
    } else {
        out.join(" ")
    }
}

/// `ara3c eval --json` (and Python's `ara3c.evaluate`, the same dict): the settings, the
/// statistics, every return and episode length, and how many episodes terminated early.
pub fn report_json(
    policy: &Path,
    settings: &EvalSettings,
    opponent: &Opponent,
    report: &EvalReport,
) -> serde_json::Value {
    serde_json::json!({
        "policy": policy.display().to_string(),
        "env": settings.env,
        "episodes": settings.episodes,
        "seed": settings.seed,
        "stochastic": settings.stochastic,
        "adversary": opponent.describe(),
        "difficulty": settings.difficulty,
        "physics": settings.physics,
        "perturb": settings.perturb,
        "stats": report.stats,
        "returns": report.returns,
        "lengths": report.lengths,
        "terminated_early": report.terminated,
    })
}
