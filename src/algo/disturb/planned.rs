//! The planned adversary: a dynamic-programming best response to the protagonist, re-planned
//! every `plan_every` episodes and shared by the workers.
//!
//! `planned_adversary = p`, `plan_every` (pendulums): with probability p an episode's pushes
//! come from [`PlannedAdversary`], the robustness card's planned attacker — a
//! dynamic-programming best response to the protagonist's weights of the last re-plan (every
//! `plan_every` episodes), at its own D (`planned_difficulty`) — instead of the learned
//! adversary, which then does not learn from the episode. Adversarial training against the
//! strongest attack there is (Madry et al. 2018 train on their strongest attack too); the
//! learned attacker never came close to it (docs/robustness.md, card v3). Its episodes stay out
//! of the moving average and the adaptive curriculum, and are played in the nominal world, not
//! a randomised one, since the plan is made for it.

use crate::algo::agents::{AgentNets, AgentParams};
use crate::algo::global::SharedAgent;
use crate::config::TrainConfig;
use crate::planning::{Oracle, PlanValues};
use crate::policy::StoredAgent;
use anyhow::{bail, Result};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::sync::{Arc, Mutex};

/// The workers' latest plan of the planned adversary: its index (`episode / plan_every`), its
/// values, and the protagonist's weights it was planned against (what a checkpoint keeps).
/// One worker plans, under this lock, and the others play the same plan.
pub(in crate::algo) type PlanCache = Mutex<Option<CachedPlan>>;

/// One entry of the [`PlanCache`].
pub(in crate::algo) struct CachedPlan {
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
        // The planner plays pendulums, whose box is symmetric.
        action: None,
    };
    Oracle::plan_against(&cfg.env, &cfg.physics, cfg.planned_difficulty, agent)
}

/// The plan cache of a run that starts from `state`: empty, or on a resume the plan the
/// checkpoint names, planned again from the weights it was planned against (the same values:
/// planning is deterministic), so the rest of its block plays the same pushes.
pub(in crate::algo) fn restored_plans(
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

/// The current plan's block and the weights it was planned against, for a checkpoint. A
/// snapshot is taken under the ledger's lock, so it must not wait for a worker that is
/// planning (tens of ms, with every other worker then stuck at the ledger): a plan being made
/// is left out, and a resume plans its block anew. That happens only with several workers,
/// whose resumes are not exact anyway; one worker takes its own snapshots between episodes,
/// never while it plans.
pub(in crate::algo) fn checkpointed(plans: &PlanCache) -> Result<Option<(usize, AgentParams)>> {
    match plans.try_lock() {
        Ok(cache) => Ok(cache.as_ref().map(|c| (c.index, c.against.clone()))),
        Err(std::sync::TryLockError::WouldBlock) => Ok(None),
        Err(std::sync::TryLockError::Poisoned(_)) => {
            bail!("another worker failed while planning")
        }
    }
}

/// A worker's planned adversary (`planned_adversary > 0`): its player of the latest plan
/// against the protagonist.
#[derive(Default)]
pub(in crate::algo) struct PlannedAdversary {
    /// The plan's index and this worker's player of it.
    plan: Option<(usize, Oracle)>,
}

impl PlannedAdversary {
    /// Whether `episode` is played against the planned adversary: a coin of probability
    /// `planned_adversary` from the episode's stream (nothing is drawn when it is 0). A planned
    /// episode whose plan is stale refreshes it first ([`PlannedAdversary::refresh`]); the
    /// plan's clock restarts.
    pub(in crate::algo) fn begin(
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
    pub(in crate::algo) fn push(&mut self, state: &[f64], torque: f64) -> Result<f64> {
        match self.plan.as_mut() {
            Some((_, plan)) => plan.worst_push(state, torque),
            None => anyhow::bail!("the planned adversary pushed before it planned"),
        }
    }
}
