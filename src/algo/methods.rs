//! The robust-training methods layered on AR-A3C's worker, each switched by a config option and
//! off by default (then the worker does exactly what plain AR-A3C / A3C does, bit for bit):
//!
//! - **Population of adversaries** (`adversaries = n`; Vinitsky et al. 2020, "Robust
//!   Reinforcement Learning using Adversarial Populations", RAP): n adversaries with their own
//!   weights and optimisers, named [`adversary_name`]`(i)`; each episode draws one uniformly from
//!   the episode's random stream ([`draw_adversary`]); it plays and learns from that episode
//!   only. A single adversary's protagonist is exploitable by a new adversary; a population is
//!   harder to overfit to.
//! - **Action-robust MDPs** (`action_robust = "pr" | "nr"`, `alpha`; Tessler, Efroni, Mannor
//!   2019, "Action Robust Reinforcement Learning and Applications in Continuous Control"): the
//!   adversary acts in the protagonist's action space and [`robust_action`] mixes the two
//!   actions before the environment's step. PR: with probability α the adversary's action is
//!   applied instead of the protagonist's; NR: (1 − α)·a + α·ā is applied. The environment's
//!   adversary channel stays empty and D is not used (progress records D = 0). Both agents learn
//!   by policy gradient from their own sampled actions (the protagonist from r, the adversary
//!   from −r); on a PR step where an agent's action was not applied its score-function term has
//!   zero mean, so the gradient stays unbiased (Tessler et al. train DDPG-style instead).
//! - **Domain randomisation** (`[randomize]`; see [`crate::env::randomize`]): [`TrainingEnv`]
//!   rebuilds the episode's environment from freshly drawn parameters.
//! - **Observation history** (`obs_history = k`; [`crate::env::wrappers::ObsHistory`]): the
//!   agents read the last k observations; [`training_spec`] is the spec they see.
//! - **Adaptive difficulty** (`curriculum = "adaptive"`): in [`super::schedule::adapt`].
//! - **Planned adversary** (`planned_adversary = p`, `plan_every`; pendulums): with probability
//!   p an episode's pushes come from [`PlannedAdversary`], the robustness card's planned
//!   attacker — a dynamic-programming best response to the protagonist's weights of the last
//!   re-plan (every `plan_every` episodes), at its own D (`planned_difficulty`) — instead of the learned
//!   adversary, which then does not learn from the episode. Adversarial training against the
//!   strongest attack there is (Madry et al. 2018 train on their strongest attack too); the
//!   learned attacker never came close to it (docs/robustness.md, card v3).
//!
//! Random streams: stream 3 of an episode (the episode stream) is drawn in a fixed order: the
//! adversary's index (when n > 1), then the randomised parameters (in name order), then the
//! planned adversary's coin (when p > 0), then one coin per step under PR. Streams 0–2 (reset, protagonist, adversary) are untouched, so with
//! every option at its default a run is the same as before these options existed.

use super::agents::{AgentNets, AgentParams};
use super::global::SharedAgent;
use crate::config::{ActionRobust, TrainConfig};
use crate::env::params::EnvParams;
use crate::env::wrappers::{stacked_spec, ObsHistory};
use crate::env::{Env, EnvError, EnvSpec};
use crate::planning::{Oracle, PlanValues};
use crate::policy::StoredAgent;
use crate::world;
use anyhow::Result;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::sync::{Arc, Mutex};

/// The episode's random stream that the methods draw from (0–2 are reset and actions).
pub const EPISODE_STREAM: u64 = 3;

pub use crate::config::MAX_ADVERSARIES;

const ADVERSARY_NAMES: [&str; MAX_ADVERSARIES] = [
    "adversary",
    "adversary1",
    "adversary2",
    "adversary3",
    "adversary4",
    "adversary5",
    "adversary6",
    "adversary7",
    "adversary8",
    "adversary9",
    "adversary10",
    "adversary11",
    "adversary12",
    "adversary13",
    "adversary14",
    "adversary15",
];

/// The name of adversary `i` of the population: `adversary`, `adversary1`, `adversary2`, …
/// (the first keeps the name the policy format knows). `i < MAX_ADVERSARIES`.
pub fn adversary_name(i: usize) -> &'static str {
    ADVERSARY_NAMES[i]
}

/// How many adversaries the run trains: `cfg.adversaries` with an adversary, else none.
pub fn population(cfg: &TrainConfig) -> usize {
    if cfg.has_adversary() {
        cfg.adversaries
    } else {
        0
    }
}

/// The population member that plays this episode: uniform over `0..n`, one draw of the
/// episode stream; no draw at all for a single adversary.
pub fn draw_adversary(cfg: &TrainConfig, rng: &mut ChaCha8Rng) -> usize {
    match population(cfg) {
        0 | 1 => 0,
        n => rng.random_range(0..n),
    }
}

/// The spec the agents see: the environment's, with `obs_history` observations stacked.
pub fn training_spec(cfg: &TrainConfig, spec: &EnvSpec) -> EnvSpec {
    if cfg.obs_history > 1 {
        stacked_spec(spec, cfg.obs_history)
    } else {
        spec.clone()
    }
}

/// How a worker builds its environment from parameters: in training [`registry_env`]; a test
/// passes an environment of its own (one that fails on chosen steps, say).
pub type MakeEnv<'a> = dyn Fn(&EnvParams) -> Result<Box<dyn Env>, EnvError> + Sync + 'a;

/// Environment `cfg.env` with `params` and the run's perturbations, from the registry.
pub fn registry_env(cfg: &TrainConfig, params: &EnvParams) -> Result<Box<dyn Env>, EnvError> {
    world::make(&cfg.env, params, &cfg.perturb, 0.0)
}

/// Builds the environment with `params`, wrapped in the observation history when
/// `obs_history > 1`.
fn build(cfg: &TrainConfig, params: &EnvParams, make: &MakeEnv) -> Result<Box<dyn Env>> {
    let env = make(params)?;
    Ok(if cfg.obs_history > 1 {
        Box::new(ObsHistory::new(env, cfg.obs_history))
    } else {
        env
    })
}

/// A worker's environment: built once, or, under domain randomisation, rebuilt for every
/// episode from parameters drawn over `[physics]`. Drawing and building a pendulum (a table
/// parse and a few allocations) measured 5 µs per episode (release build, loaded 2-core
/// machine), about 1 % of an episode's training (200 steps at ~2 µs), so it is not cached.
pub struct TrainingEnv<'a> {
    env: Box<dyn Env>,
    params: EnvParams,
    make: &'a MakeEnv<'a>,
}

impl<'a> TrainingEnv<'a> {
    pub fn new(cfg: &TrainConfig, make: &'a MakeEnv<'a>) -> Result<Self> {
        Ok(TrainingEnv {
            env: build(cfg, &cfg.physics, make)?,
            params: cfg.physics.clone(),
            make,
        })
    }

    /// The environment of the next episode: the same one, or under `[randomize]` a new one
    /// with parameters drawn from `rng` (the episode stream). With `randomize` false (a planned
    /// episode) it is the nominal world, `[physics]`, and nothing is drawn.
    pub fn for_episode(
        &mut self,
        cfg: &TrainConfig,
        rng: &mut ChaCha8Rng,
        randomize: bool,
    ) -> Result<&mut dyn Env> {
        if !cfg.randomize.is_empty() {
            if randomize {
                cfg.randomize.draw(&cfg.physics, rng, &mut self.params);
                self.env = build(cfg, &self.params, self.make)?;
            } else if self.params != cfg.physics {
                self.params = cfg.physics.clone();
                self.env = build(cfg, &self.params, self.make)?;
            }
        }
        Ok(self.env.as_mut())
    }

    /// The environment of the episode in progress (the last [`TrainingEnv::for_episode`]).
    pub fn current(&mut self) -> &mut dyn Env {
        self.env.as_mut()
    }
}

/// The action applied under action-robust training, written to `out`: PR — the adversary's
/// `a_a` with probability `alpha` (one coin from `rng`), else the protagonist's `a_p`; NR —
/// `(1 − alpha)·a_p + alpha·a_a`. With `ActionRobust::None` it copies `a_p` (the worker does
/// not call it then).
#[inline]
pub fn robust_action(
    mode: ActionRobust,
    alpha: f64,
    a_p: &[f64],
    a_a: &[f64],
    rng: &mut ChaCha8Rng,
    out: &mut [f64],
) {
    match mode {
        ActionRobust::None => out.copy_from_slice(a_p),
        ActionRobust::Pr => {
            let replaced = rng.random::<f64>() < alpha;
            out.copy_from_slice(if replaced { a_a } else { a_p });
        }
        ActionRobust::Nr => {
            for ((o, &p), &a) in out.iter_mut().zip(a_p).zip(a_a) {
                *o = (1.0 - alpha) * p + alpha * a;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn pr_replaces_with_probability_alpha_and_nr_blends() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut out = [0.0];
        let mut replaced = 0;
        for _ in 0..10_000 {
            robust_action(ActionRobust::Pr, 0.1, &[1.0], &[-2.0], &mut rng, &mut out);
            assert!(out[0] == 1.0 || out[0] == -2.0);
            replaced += (out[0] == -2.0) as usize;
        }
        assert!((800..1200).contains(&replaced), "{replaced} of 10000");
        robust_action(ActionRobust::Pr, 0.0, &[1.0], &[-2.0], &mut rng, &mut out);
        assert_eq!(out, [1.0]);
        robust_action(ActionRobust::Pr, 1.0, &[1.0], &[-2.0], &mut rng, &mut out);
        assert_eq!(out, [-2.0]);
        robust_action(ActionRobust::Nr, 0.25, &[1.0], &[-2.0], &mut rng, &mut out);
        assert_eq!(out, [0.75 * 1.0 + 0.25 * -2.0]);
    }

    #[test]
    fn population_names_and_draws() {
        assert_eq!(adversary_name(0), "adversary");
        assert_eq!(adversary_name(2), "adversary2");
        let cfg = TrainConfig {
            adversaries: 3,
            ..Default::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut seen = [0; 3];
        for _ in 0..300 {
            seen[draw_adversary(&cfg, &mut rng)] += 1;
        }
        assert!(seen.iter().all(|&c| c > 50), "{seen:?}");
        let one = TrainConfig::default();
        let before = rng.clone();
        assert_eq!(draw_adversary(&one, &mut rng), 0);
        assert_eq!(rng, before, "a single adversary draws nothing");
    }
}

/// The workers' latest plan of the planned adversary: its index (`episode / plan_every`), its
/// values, and the protagonist's weights it was planned against (what a checkpoint keeps).
/// One worker plans, under this lock, and the others play the same plan.
pub(super) type PlanCache = Mutex<Option<CachedPlan>>;

/// One entry of the [`PlanCache`].
pub(super) struct CachedPlan {
    pub index: usize,
    pub values: PlanValues,
    pub against: AgentParams,
}

/// The planned attacker of `cfg` against the protagonist with weights `against`.
fn plan_against(cfg: &TrainConfig, nets: &AgentNets, against: &AgentParams) -> Result<Oracle> {
    let agent = StoredAgent {
        nets: nets.clone(),
        params: against.clone(),
        obs_history: cfg.obs_history,
    };
    Oracle::plan_against(&cfg.env, &cfg.physics, cfg.planned_difficulty, agent)
}

/// The plan cache of a run that starts from `state`: empty, or on a resume the plan the
/// checkpoint names, planned again from the weights it was planned against (the same values:
/// planning is deterministic), so the rest of its block plays the same pushes.
pub(super) fn restored_plans(
    cfg: &TrainConfig,
    nets: &AgentNets,
    plan: Option<&(usize, AgentParams)>,
) -> Result<PlanCache> {
    let cached = match plan {
        Some((index, against)) if cfg.planned_adversary > 0.0 => {
            let plan = plan_against(cfg, nets, against)?;
            Some(CachedPlan {
                index: *index,
                values: plan.values(),
                against: against.clone(),
            })
        }
        _ => None,
    };
    Ok(Mutex::new(cached))
}

/// A worker's planned adversary (`planned_adversary > 0`): its player of the latest plan
/// against the protagonist.
#[derive(Default)]
pub(super) struct PlannedAdversary {
    /// The plan's index and this worker's player of it.
    plan: Option<(usize, Oracle)>,
}

impl PlannedAdversary {
    /// Whether `episode` is played against the planned adversary: a coin of probability
    /// `planned_adversary` from the episode's stream (nothing is drawn when it is 0). A planned
    /// episode whose plan is stale refreshes it first ([`PlannedAdversary::refresh`]); the
    /// plan's clock restarts.
    pub(super) fn begin(
        &mut self,
        cfg: &TrainConfig,
        episode: usize,
        rng: &mut ChaCha8Rng,
        protagonist: &SharedAgent,
        nets: &AgentNets,
        plans: &PlanCache,
    ) -> Result<bool> {
        if cfg.planned_adversary <= 0.0 || !rng.random_bool(cfg.planned_adversary) {
            return Ok(false);
        }
        let index = episode / cfg.plan_every;
        if self.plan.as_ref().is_none_or(|(i, _)| *i < index) {
            self.refresh(cfg, index, protagonist, nets, plans)?;
        }
        if let Some((_, plan)) = self.plan.as_mut() {
            plan.restart();
        }
        Ok(true)
    }

    /// Brings this worker's plan up to `index`: the workers' plan in `plans` when it is as
    /// new, or else a new plan against the global protagonist's weights now, left in `plans`
    /// for every worker. While another worker is planning, this one keeps the plan it has (one
    /// block older) rather than wait; with one worker nothing contends, so the run stays the
    /// same bit for bit.
    fn refresh(
        &mut self,
        cfg: &TrainConfig,
        index: usize,
        protagonist: &SharedAgent,
        nets: &AgentNets,
        plans: &PlanCache,
    ) -> Result<()> {
        let mut cache = match plans.try_lock() {
            Ok(cache) => cache,
            Err(std::sync::TryLockError::WouldBlock) if self.plan.is_some() => return Ok(()),
            Err(_) => plans
                .lock()
                .map_err(|_| anyhow::anyhow!("another worker failed while planning"))?,
        };
        let (env, physics, d) = (&cfg.env, &cfg.physics, cfg.planned_difficulty);
        self.plan = Some(match cache.as_ref() {
            Some(c) if c.index >= index => (
                c.index,
                Oracle::with_values(env, physics, d, Arc::clone(&c.values))?,
            ),
            _ => {
                let against = protagonist.params()?;
                let plan = plan_against(cfg, nets, &against)?;
                *cache = Some(CachedPlan {
                    index,
                    values: plan.values(),
                    against,
                });
                (index, plan)
            }
        });
        Ok(())
    }

    /// The push against the protagonist's `torque` from the environment's true `state`.
    pub(super) fn push(&mut self, state: &[f64], torque: f64) -> Result<f64> {
        match self.plan.as_mut() {
            Some((_, plan)) => plan.worst_push(state, torque),
            None => anyhow::bail!("the planned adversary pushed before it planned"),
        }
    }
}
