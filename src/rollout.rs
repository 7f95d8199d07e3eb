//! Rollouts: play a controller for an episode or for a number of them, under any
//! perturbation the environment offers and against any opponent, and summarise the returns.
//! What evaluation during training, `ara3c eval`, the card, sweeps and attacks all play.
//!
//! Episode `i` starts from a reset seeded by (seed, i), so two policies evaluated with the same
//! seed face the same initial states (common random numbers): differences between them are the
//! policies', not the draws'.

use crate::env::params::EnvParams;
use crate::env::perturb::Perturbations;
use crate::env::wrappers::ObsHistory;
use crate::env::Env;
use crate::planning::Oracle;
use crate::policy::{Actor, Controller};
use crate::stats::Stats;
use crate::world;
use anyhow::{bail, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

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
/// The most episodes one evaluation plays (their returns are kept: 800 MB at this count).
pub const MAX_EVAL_EPISODES: usize = 100_000_000;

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
    /// Each episode's steps.
    pub lengths: Vec<usize>,
    /// Episodes that ended by termination (the task's own end, e.g. a speed limit or leaving
    /// the bounds), not by the time limit.
    pub terminated: usize,
    pub stats: Stats,
}

fn eval_rng(seed: u64, episode: usize, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_e7a1);
    rng.set_stream((episode as u64).wrapping_mul(4).wrapping_add(stream));
    rng
}

/// Plays one episode; `trace` receives every step when given. Its return.
pub fn play_episode(
    env: &mut dyn Env,
    protagonist: &mut dyn Controller,
    opponent: &mut Opponent,
    settings: &EvalSettings,
    episode: usize,
    trace: Option<&mut Vec<TraceStep>>,
) -> Result<f64> {
    play(env, protagonist, opponent, settings, episode, trace).map(|o| o.ret)
}

/// How one episode went: its return, its steps and whether it terminated (not truncated).
struct Outcome {
    ret: f64,
    steps: usize,
    terminated: bool,
}

fn play(
    env: &mut dyn Env,
    protagonist: &mut dyn Controller,
    opponent: &mut Opponent,
    settings: &EvalSettings,
    episode: usize,
    mut trace: Option<&mut Vec<TraceStep>>,
) -> Result<Outcome> {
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
    if matches!(opponent, Opponent::Inverse { .. }) && spec.adversary_dim != spec.action_dim {
        // The inverse opponent pushes against each of the protagonist's values: it needs one
        // adversary value per protagonist value, not a silent zip of the shorter.
        bail!(
            "the inverse opponent needs an adversary input per protagonist action, but {} takes {} adversary values for {} actions",
            spec.name,
            spec.adversary_dim,
            spec.action_dim
        );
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
    let mut t = 0;
    loop {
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
        let (done, terminated) = (step.terminated || step.truncated, step.terminated);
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
        t += 1;
        if done {
            return Ok(Outcome {
                ret: total,
                steps: t,
                terminated,
            });
        }
    }
}

/// Builds the evaluation environment and checks the policy fits it.
pub fn make_env(settings: &EvalSettings, protagonist: &dyn Controller) -> Result<Box<dyn Env>> {
    let mut env = world::make(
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
    if settings.episodes > MAX_EVAL_EPISODES {
        // Every return is kept (for the statistics): more than this cannot be held.
        bail!(
            "--episodes {} is more than an evaluation keeps the returns of (at most {MAX_EVAL_EPISODES})",
            settings.episodes
        );
    }
    let mut env = make_env(settings, protagonist)?;
    let mut returns = Vec::with_capacity(settings.episodes.min(1 << 16));
    let (mut lengths, mut terminated) = (Vec::with_capacity(returns.capacity()), 0);
    for i in 0..settings.episodes {
        // Ctrl-C / SIGTERM: stop between episodes, saying what was measured so far.
        crate::interrupt::check(|| match Stats::of(&returns) {
            Some(st) => format!(
                "evaluation stopped after {i} of {} episodes (mean return so far {:.1})",
                settings.episodes, st.mean
            ),
            None => "evaluation stopped before its first episode ended".to_string(),
        })?;
        let o = play(env.as_mut(), protagonist, opponent, settings, i, None)?;
        returns.push(o.ret);
        lengths.push(o.steps);
        terminated += o.terminated as usize;
    }
    let stats =
        Stats::of(&returns).ok_or_else(|| anyhow::anyhow!("an episode's return is not finite"))?;
    Ok(EvalReport {
        returns,
        lengths,
        terminated,
        stats,
    })
}

impl EvalReport {
    /// A warning when episodes ended early and the rewards are negative: every step cut off
    /// is a cost not paid, so the return flatters the policy (a rod that hits the speed limit
    /// at step 110 scores better than one that swings for 200 steps).
    pub fn early_termination_warning(&self, time_limit: usize) -> Option<String> {
        if self.terminated == 0 || self.stats.mean >= 0.0 {
            return None;
        }
        let mean = self.lengths.iter().sum::<usize>() as f64 / self.lengths.len() as f64;
        Some(format!(
            "{} of {} episodes terminated early (mean length {mean:.0} of {time_limit} steps): with negative rewards a shorter episode pays less cost, so the mean return {:.1} flatters the policy",
            self.terminated,
            self.lengths.len(),
            self.stats.mean
        ))
    }
}
