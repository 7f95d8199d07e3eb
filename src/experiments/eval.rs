//! Evaluation: play a protagonist for a number of episodes, under any perturbation the
//! environment offers and against any adversary, and summarise the returns.
//!
//! Episode `i` starts from a reset seeded by (seed, i), so two policies evaluated with the same
//! seed face the same initial states (common random numbers): differences between them are the
//! policies', not the draws'.

use crate::env::params::EnvParams;
use crate::env::perturb::Perturbations;
use crate::env::wrappers::ObsHistory;
use crate::env::{registry, Env};
use crate::experiments::oracle::Oracle;
use crate::experiments::stats::Stats;
use crate::run;
use crate::run::config::TrainConfig;
use crate::run::policy::{self, Actor, PolicyChoice};
use anyhow::{bail, Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::path::Path;

/// Who plays the protagonist during evaluation: a trained policy ([`Actor`]) or a reference
/// controller such as the card's oracle (`experiments::oracle`), which may read the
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

/// Who plays the adversary during evaluation.
pub enum Opponent {
    /// No adversary.
    None,
    /// Uniform random torque in ±D·max_torque every step.
    Random,
    /// The "inverse force" baseline: −k × the protagonist's torque (clipped to ±D·max_torque).
    Inverse { k: f64 },
    /// A trained adversary (normalised actions, scaled by D·max_torque), acting on its mean
    /// unless evaluation is stochastic.
    Trained(Box<Actor>),
    /// The planned best response (pendulums): the adversary of an [`Oracle`] game plan, which
    /// reads the true state and the protagonist's torque and pushes to minimise the planned
    /// return (see `experiments::oracle`).
    Planned(Box<Oracle>),
}

impl Opponent {
    pub fn describe(&self) -> String {
        match self {
            Opponent::None => "none".into(),
            Opponent::Random => "random".into(),
            Opponent::Inverse { k } => format!("inverse (k = {k})"),
            Opponent::Trained(_) => "trained".into(),
            Opponent::Planned(_) => "planned best response".into(),
        }
    }
}

/// What to evaluate on.
#[derive(Clone, Debug)]
pub struct EvalSettings {
    pub env: String,
    /// The environment's own parameters, passed through unread.
    pub physics: EnvParams,
    /// Noise, delays, an impact: wrappers over the environment.
    pub perturb: Perturbations,
    pub difficulty: f64,
    pub episodes: usize,
    pub seed: u64,
    /// Sample actions from π instead of playing μ.
    pub stochastic: bool,
}

/// One step of a recorded episode (for traces and recovery curves): the environment's own state
/// after the step and every value of both players' applied actions, named by the spec
/// (`state_names`, `action_names`, `adversary_names`), so any environment's trace is whole.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TraceStep {
    pub step: usize,
    pub state: Vec<f64>,
    /// The protagonist's action as it reached the system (after clipping, noise, delay).
    pub protagonist: Vec<f64>,
    /// The adversary's action as it reached the system (after clipping).
    pub adversary: Vec<f64>,
    pub reward: f64,
}

/// The returns of every episode and their statistics.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    pub returns: Vec<f64>,
    pub stats: Stats,
}

fn eval_rng(seed: u64, episode: usize, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_e7a1);
    rng.set_stream((episode as u64).wrapping_mul(4).wrapping_add(stream));
    rng
}

/// Plays one episode; `trace` receives every step when given.
pub fn play_episode(
    env: &mut dyn Env,
    protagonist: &mut dyn Controller,
    opponent: &mut Opponent,
    settings: &EvalSettings,
    episode: usize,
    mut trace: Option<&mut Vec<TraceStep>>,
) -> Result<f64> {
    let mut reset_rng = eval_rng(settings.seed, episode, 0);
    let mut p_rng = eval_rng(settings.seed, episode, 1);
    let mut a_rng = eval_rng(settings.seed, episode, 2);
    let spec = env.spec();
    if let Opponent::Trained(adv) = opponent {
        // An adversary trained on another environment (other sizes) is refused, not run.
        if adv.obs_dim() != spec.obs_dim || adv.action_dim() != spec.adversary_dim {
            bail!(
                "the adversary reads {} observations and writes {} actions, but {} gives {} and takes {} (was it trained on another environment?)",
                adv.obs_dim(),
                adv.action_dim(),
                spec.name,
                spec.obs_dim,
                spec.adversary_dim
            );
        }
    }
    let (bound, action_dim, adversary_dim) =
        (spec.adversary_bound, spec.action_dim, spec.adversary_dim);
    let mut obs = env.reset(Some(reset_rng.random()))?.to_vec();
    protagonist.begin_episode();
    if let Opponent::Planned(oracle) = opponent {
        oracle.restart();
    }
    let mut a_p = vec![0.0; action_dim];
    let mut a_a = vec![0.0; adversary_dim];
    let mut total = 0.0;
    for t in 0.. {
        protagonist.act(
            &obs,
            &*env,
            settings.stochastic.then_some(&mut p_rng),
            &mut a_p,
        );
        let adversary: &[f64] = match opponent {
            Opponent::None => &[],
            Opponent::Random => {
                for a in &mut a_a {
                    *a = a_rng.random_range(-1.0..=1.0) * bound;
                }
                &a_a
            }
            Opponent::Inverse { k } => {
                for (a, p) in a_a.iter_mut().zip(&a_p) {
                    *a = -*k * p;
                }
                &a_a
            }
            Opponent::Trained(actor) => {
                actor.act(&obs, settings.stochastic.then_some(&mut a_rng), &mut a_a);
                for a in &mut a_a {
                    *a *= bound;
                }
                &a_a
            }
            Opponent::Planned(oracle) => {
                a_a[0] = oracle.worst_push(&env.state(), a_p[0])?;
                &a_a
            }
        };
        let step = env.step(&a_p, adversary)?;
        total += step.reward;
        let done = step.terminated || step.truncated;
        obs.clear();
        obs.extend_from_slice(step.obs);
        if let Some(trace) = trace.as_deref_mut() {
            let (protagonist, adversary, reward) = (
                step.applied_protagonist.to_vec(),
                step.applied_adversary.to_vec(),
                step.reward,
            );
            trace.push(TraceStep {
                step: t,
                state: env.state(),
                protagonist,
                adversary,
                reward,
            });
        }
        if done {
            break;
        }
    }
    Ok(total)
}

/// Builds the evaluation environment and checks the policy fits it.
pub fn make_env(settings: &EvalSettings, protagonist: &dyn Controller) -> Result<Box<dyn Env>> {
    let mut env = registry::make(
        &settings.env,
        &settings.physics,
        &settings.perturb,
        settings.difficulty,
    )?;
    // A policy trained on stacked observations (`obs_history`) reads them here too.
    if protagonist.obs_history() > 1 {
        env = Box::new(ObsHistory::new(env, protagonist.obs_history()));
    }
    let spec = env.spec();
    let (obs_dim, action_dim) = protagonist.dims();
    if obs_dim != spec.obs_dim || action_dim != spec.action_dim {
        bail!(
            "the policy reads {} observations and writes {} actions, but {} has {} and {}",
            obs_dim,
            action_dim,
            spec.name,
            spec.obs_dim,
            spec.action_dim
        );
    }
    Ok(env)
}

/// Evaluates `protagonist` for `settings.episodes` episodes.
pub fn evaluate(
    protagonist: &mut dyn Controller,
    opponent: &mut Opponent,
    settings: &EvalSettings,
) -> Result<EvalReport> {
    if settings.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let mut env = make_env(settings, protagonist)?;
    let mut returns = Vec::with_capacity(settings.episodes);
    for i in 0..settings.episodes {
        // Ctrl-C / SIGTERM: stop between episodes, saying what was measured so far.
        crate::interrupt::check(|| match Stats::of(&returns) {
            Some(st) => format!(
                "evaluation stopped after {i} of {} episodes (mean return so far {:.1})",
                settings.episodes, st.mean
            ),
            None => "evaluation stopped before its first episode ended".to_string(),
        })?;
        returns.push(play_episode(
            env.as_mut(),
            protagonist,
            opponent,
            settings,
            i,
            None,
        )?);
    }
    let stats =
        Stats::of(&returns).ok_or_else(|| anyhow::anyhow!("an episode's return is not finite"))?;
    Ok(EvalReport { returns, stats })
}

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
        if registry::check_name(name).is_err() {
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
            registry::parameters(e)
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
    let defaults = registry::resolve(env, &EnvParams::new()).unwrap_or_default();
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
