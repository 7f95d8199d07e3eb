//! AR-A3C (Gu, Jia, Choset 2018, Algorithm 1) and, with the adversary switched off, A3C (Mnih et
//! al. 2016). Reads top to bottom: the initial state, one worker's loop, and `train`, which runs
//! the workers on OS threads. It is composed of pieces that know nothing of it: the learner
//! ([`super::a3c`]), the ledger ([`super::ledger`]), the episode slots ([`super::slots`]), the
//! disturbers ([`super::disturb`]), the failure handling ([`super::failure`]); the agent types
//! are in [`super::agents`], the curriculum and the learning schedule in [`super::schedule`].
//!
//! - Each worker holds local copies of a protagonist and an adversary actor-critic. Both act on
//!   every step on the same observation; the environment gets both torques (the adversary's
//!   bounded by the difficulty D), or what the episode's disturbers make of them.
//! - Every `t_max` steps or at the episode's end both agents learn from the batch by the n-step
//!   update, the adversary from −r.
//! - With `envs_per_worker = k` a worker plays k episodes side by side and updates from all of
//!   their steps at once (see `worker`); k = 1, the default, is the paper's worker.
//!
//! Reproducibility: every random stream of an episode (the reset, both agents' sampling noise) is
//! derived from (seed, episode index), and weights from the seed. So one worker with one seed is
//! the same run bit for bit, and a run resumed at an episode boundary continues exactly.
//!
//! The adversary acts in normalised units: its policy's bound is 1 and its action is scaled by
//! D·max_torque. Under a difficulty curriculum the adversary's policy keeps its meaning ("push
//! fully left") while its strength grows; at constant D this is the original code's policy up to
//! a fixed rescaling.

use super::a3c::{Batch, Learner, Subset};
use super::agents::{f32_into, Agent, AgentNets, AgentParams, GlobalAgent, PROTAGONIST};
use super::disturb::planned::{checkpointed, restored_plans, PlanCache};
use super::disturb::{
    adversary_name, population, registry_env, training_spec, Disturbers, MakeEnv,
};
use super::failure::{env_call, gave_up, Failures};
use super::global::Global;
use super::ledger::{Ledger, Snapshots};
use super::slots::{episode_rng, start_episodes, LocalAgent, Setup, Slot};
use super::{joined, EpisodeRecord, Event, LearnStats, TrainState};
use crate::config::{TrainConfig, Truncation};
use crate::env::{ActionBox, EnvSpec};
use crate::world;
use anyhow::{anyhow, Result};
use std::sync::atomic::AtomicBool;
use std::sync::mpsc::Sender;

/// A fresh run: weights N(0, init_std), biases 0, RMSProp accumulators 1; the protagonist and,
/// for AR-A3C, the adversary (or the population `adversary`, `adversary1`, …), drawn in that
/// order from one stream of the seed.
pub fn initial_state(cfg: &TrainConfig, spec: &EnvSpec) -> TrainState {
    let spec = &training_spec(cfg, spec);
    let mut rng = episode_rng(cfg.seed, u64::MAX / 4, 0);
    super::fresh_state(
        cfg,
        spec,
        |nets| GlobalAgent::new(nets, cfg, &mut rng),
        None,
    )
}

/// Shared context of the workers.
struct Shared<'a> {
    cfg: &'a TrainConfig,
    ledger: Ledger<'a>,
    global: Global,
    /// The planned adversary's latest plan, shared by the workers (planned_adversary > 0).
    plans: PlanCache,
}

impl Snapshots for Shared<'_> {
    fn agents(&self) -> Result<Vec<Agent>> {
        self.global.agents()
    }

    fn weights(&self) -> Result<Vec<(&'static str, AgentNets, AgentParams)>> {
        self.global.weights()
    }

    fn plan(&self) -> Result<Option<(usize, AgentParams)>> {
        checkpointed(&self.plans)
    }
}

/// One worker: claims episodes until the run is done, each round collecting a batch and
/// learning from it.
///
/// With `envs_per_worker = k` the worker plays k episodes at once, one per environment, each
/// with its own claimed index, random streams, difficulty and schedule. Every step it acts on
/// the k observations in one pass per agent ([`Learner::forward`]); every `t_max` steps, or
/// when any of its episodes ends, it updates each agent once from all the environments' steps
/// since the last update (up to k·t_max samples, each environment's n-step return
/// bootstrapped on its own). The batch's learning-rate factor is that of its earliest
/// episode; an agent learns from the environments whose episode is its turn to learn (all of
/// them, or, at a turn of the alternating schedule, some: then their rows alone). An episode
/// that ends is booked as one episode and its environment claims the next. With k = 1 this
/// is the paper's worker, bit for bit.
///
/// Fault tolerance: an episode whose environment loses its connection is discarded (the batch
/// in progress is never learned from, the episode is never booked), and after a backoff the
/// worker replays the same episode index from a fresh reset, which reconnects; with k
/// environments, all k episodes in progress are replayed. Batches of those episodes already
/// applied before the failure stay applied: they were real transitions of the policy, and the
/// global network has moved on with other workers' updates since.
fn worker(id: usize, shared: &Shared<'_>, spec: &EnvSpec, make: &MakeEnv) -> Result<()> {
    let mut w = Worker::new(id, shared, spec, make)?;
    loop {
        if let Err(error) = w.collect()? {
            if !w.discard(error)? {
                break;
            }
            continue;
        }
        if w.active.is_empty() {
            break;
        }
        w.learn()?;
        w.book()?;
    }
    Ok(())
}

/// A worker's agents, episode slots and batch buffers.
struct Worker<'w> {
    id: usize,
    cfg: &'w TrainConfig,
    shared: &'w Shared<'w>,
    setup: Setup<'w>,
    protagonist: Learner,
    /// One adversary learner whatever the population: a population member's weights are
    /// pulled into it when the member is drawn (one environment per worker only: validated).
    adversary: Option<Learner>,
    obs_dim: usize,
    p_dim: usize,
    adv_dim: usize,
    slots: Vec<Slot<'w>>,
    /// The environments in play this batch (indices into `slots`), and per batch row buffers.
    active: Vec<usize>,
    act_obs: Vec<f32>,
    batch_obs: Vec<f32>,
    rewards: Vec<f32>,
    next_obs: Vec<f32>,
    bootstrap: Vec<bool>,
    keep: Vec<bool>,
    subset: Subset,
    a_p: Vec<f64>,
    a_a: Vec<f64>,
    disturbers: Disturbers,
    /// An asymmetric action box: the protagonist acts in [-1, 1], the environment gets the box.
    rescale: Option<ActionBox>,
    env_action: Vec<f64>,
    claiming: bool,
    failures: Failures,
    /// The environment whose call failed, for the failure's report.
    at: usize,
}

impl<'w> Worker<'w> {
    fn new(
        id: usize,
        shared: &'w Shared<'w>,
        spec: &EnvSpec,
        make: &'w MakeEnv<'w>,
    ) -> Result<Self> {
        let cfg = shared.cfg;
        let global = &shared.global;
        let protagonist = Learner::new(global.protagonist_nets.clone(), &global.protagonist, cfg)?;
        let adversary = match (global.adversaries.first(), &global.adversary_nets) {
            (Some(a), Some(nets)) => Some(Learner::new(nets.clone(), a, cfg)?),
            _ => None,
        };
        let k = cfg.envs_per_worker;
        let (obs_dim, p_dim) = (spec.obs_dim, spec.action_dim);
        let adv_dim = global
            .adversary_nets
            .as_ref()
            .map_or(spec.adversary_dim, |n| n.actor.action_dim);
        Ok(Worker {
            id,
            cfg,
            shared,
            setup: Setup {
                cfg,
                ledger: &shared.ledger,
                global,
                plans: &shared.plans,
                make,
            },
            disturbers: Disturbers::new(cfg, spec, adversary.is_some()),
            protagonist,
            adversary,
            obs_dim,
            p_dim,
            adv_dim,
            slots: (0..k).map(|_| Slot::idle(obs_dim)).collect(),
            active: Vec::with_capacity(k),
            act_obs: Vec::with_capacity(k * obs_dim),
            batch_obs: Vec::with_capacity(cfg.t_max * k * obs_dim),
            rewards: Vec::with_capacity(cfg.t_max * k),
            next_obs: Vec::with_capacity(k * obs_dim),
            bootstrap: Vec::with_capacity(k),
            keep: Vec::with_capacity(k),
            subset: Subset::default(),
            a_p: vec![0.0f64; k * p_dim],
            a_a: vec![0.0f64; k * adv_dim],
            rescale: spec.action.rescaling(),
            env_action: Vec::with_capacity(p_dim),
            claiming: true,
            failures: Failures::new(id, cfg),
            at: 0,
        })
    }

    /// Collects a batch: every idle environment claims an episode and every episode not yet
    /// played starts; then every environment steps until an update is due (`t_max` steps, or
    /// an episode's end). `Ok(Err(text))`: an environment lost its connection (`self.at`).
    fn collect(&mut self) -> Result<Result<(), String>> {
        let cfg = self.cfg;
        self.at = 0;
        let (adv, planned) = (self.adversary.as_mut(), &mut self.disturbers.planned);
        let started = start_episodes(
            &mut self.slots,
            &mut self.claiming,
            &self.setup,
            adv,
            planned,
        )?;
        if let Err((i, error)) = started {
            self.at = i;
            return Ok(Err(error));
        }
        let slots = &mut self.slots;
        self.active.clear();
        self.active
            .extend((0..slots.len()).filter(|&i| slots[i].playing));
        if self.active.is_empty() {
            return Ok(Ok(()));
        }
        let (m, obs_dim, p_dim, adv_dim) =
            (self.active.len(), self.obs_dim, self.p_dim, self.adv_dim);
        let mut ticks = 0;
        loop {
            self.act_obs.clear();
            for &i in &self.active {
                self.act_obs.extend_from_slice(&slots[i].obs);
            }
            self.protagonist.forward(&self.act_obs, m);
            for (j, &i) in self.active.iter().enumerate() {
                let rng = (!cfg.freeze_protagonist).then_some(&mut slots[i].p_rng);
                self.protagonist
                    .sample(j, rng, &mut self.a_p[j * p_dim..(j + 1) * p_dim]);
            }
            // The learned adversary acts unless the plan pushes in every episode; it does
            // not learn from an episode it sat out (its batch is skipped).
            let acts = self
                .active
                .iter()
                .any(|&i| slots[i].disturb.learned_adversary_acts());
            if let (Some(adv), true) = (self.adversary.as_mut(), acts) {
                adv.forward(&self.act_obs, m);
                for (j, &i) in self.active.iter().enumerate() {
                    let out = &mut self.a_a[j * adv_dim..(j + 1) * adv_dim];
                    adv.sample(j, Some(&mut slots[i].a_rng), out);
                }
            }
            self.next_obs.clear();
            for (j, &i) in self.active.iter().enumerate() {
                self.at = i;
                let slot = &mut slots[i];
                let a_p = &self.a_p[j * p_dim..(j + 1) * p_dim];
                let a_a = &self.a_a[j * adv_dim..(j + 1) * adv_dim];
                let env = slot
                    .env
                    .as_mut()
                    .expect("a playing slot has its environment");
                let (applied, adv_action) =
                    self.disturbers
                        .actions(&mut slot.disturb, env.current(), a_p, a_a)?;
                let applied = match &self.rescale {
                    None => applied,
                    Some(b) => b.rescale_into(applied, &mut self.env_action),
                };
                let step = env_call!(return, env.current().step(applied, adv_action));
                slot.done = step.terminated || step.truncated;
                slot.terminated = step.terminated;
                slot.ret += step.reward;
                slot.steps += 1;
                self.rewards.push(cfg.scale_reward(step.reward) as f32);
                f32_into(step.obs, &mut self.next_obs);
            }
            self.batch_obs.extend_from_slice(&self.act_obs);
            ticks += 1;
            if ticks >= cfg.t_max || self.active.iter().any(|&i| slots[i].done) {
                return Ok(Ok(()));
            }
            for (j, &i) in self.active.iter().enumerate() {
                let o = &mut slots[i].obs;
                o.clear();
                o.extend_from_slice(&self.next_obs[j * obs_dim..(j + 1) * obs_dim]);
            }
        }
    }

    /// Discards the episodes in play after a lost connection: the batch in progress is never
    /// learned from, and the local copies restart from the global network. `false`: the run
    /// stops (too many failures in a row).
    fn discard(&mut self, error: String) -> Result<bool> {
        let global = &self.shared.global;
        self.protagonist.skip_batch();
        self.batch_obs.clear();
        self.rewards.clear();
        self.protagonist.pull(&global.protagonist)?;
        let at = &self.slots[self.at];
        let member = global.adversaries.get(at.disturb.member);
        if let (Some(adv), Some(g)) = (self.adversary.as_mut(), member) {
            adv.skip_batch();
            adv.pull(g)?;
        }
        let (episode, steps) = (at.episode.map_or(0, |e| e.0), at.steps);
        if !self
            .failures
            .after(&self.shared.ledger, episode, steps, error)?
        {
            return Ok(false);
        }
        for slot in &mut self.slots {
            slot.playing = false;
        }
        Ok(true)
    }

    /// The update: each agent once, from the environments whose episode lets it learn (the
    /// adversary from −r).
    fn learn(&mut self) -> Result<()> {
        let (cfg, global) = (self.cfg, &self.shared.global);
        let (slots, active) = (&self.slots, &self.active);
        let m = active.len();
        self.bootstrap.clear();
        self.bootstrap.extend(active.iter().map(|&i| {
            let s = &slots[i];
            !(s.terminated || (s.done && cfg.truncation == Truncation::Terminal))
        }));
        let first_episode = |learns: &dyn Fn(&Slot) -> bool| {
            active
                .iter()
                .filter(|&&i| learns(&slots[i]))
                .min_by_key(|&&i| slots[i].episode.map(|e| e.0))
                .copied()
        };
        self.keep.clear();
        self.keep.extend(active.iter().map(|&i| slots[i].p_learns));
        if let Some(f) = first_episode(&|s| s.p_learns) {
            let batch = Batch {
                obs: &self.batch_obs,
                rewards: &self.rewards,
                next_obs: &self.next_obs,
                bootstrap: &self.bootstrap,
                m,
            };
            let (lr, g) = (slots[f].lr_scale, &global.protagonist);
            self.protagonist
                .update_from(&batch, &self.keep, &mut self.subset, cfg, lr, g)?;
        } else {
            self.protagonist.skip_batch();
        }
        let member = global.adversaries.get(slots[active[0]].disturb.member);
        if let (Some(adv), Some(g)) = (self.adversary.as_mut(), member) {
            self.keep.clear();
            self.keep.extend(active.iter().map(|&i| slots[i].a_learns));
            if let Some(f) = first_episode(&|s| s.a_learns) {
                for r in &mut self.rewards {
                    *r = -*r;
                }
                let batch = Batch {
                    obs: &self.batch_obs,
                    rewards: &self.rewards,
                    next_obs: &self.next_obs,
                    bootstrap: &self.bootstrap,
                    m,
                };
                let lr = slots[f].lr_scale;
                adv.update_from(&batch, &self.keep, &mut self.subset, cfg, lr, g)?;
            } else {
                adv.skip_batch();
            }
        }
        self.batch_obs.clear();
        self.rewards.clear();
        Ok(())
    }

    /// Books the episodes that ended; the others go on from their next observation.
    fn book(&mut self) -> Result<()> {
        let (shared, obs_dim) = (self.shared, self.obs_dim);
        let global = &shared.global;
        let mut stats: Option<(Option<LearnStats>, Option<LearnStats>)> = None;
        for (j, &i) in self.active.iter().enumerate() {
            let slot = &mut self.slots[i];
            if !slot.done {
                slot.obs.clear();
                slot.obs
                    .extend_from_slice(&self.next_obs[j * obs_dim..(j + 1) * obs_dim]);
                continue;
            }
            self.failures.reset();
            let (episode, _) = slot.episode.take().expect("a playing slot has an episode");
            slot.playing = false;
            // The agent that did not learn in this episode may have been updated by other
            // workers.
            if !slot.p_learns {
                self.protagonist.pull(&global.protagonist)?;
            }
            let member = global.adversaries.get(slot.disturb.member);
            if let (Some(adv), Some(g), false) = (self.adversary.as_mut(), member, slot.a_learns) {
                adv.pull(g)?;
            }
            // Episodes that end together share the updates since the last one ended.
            let (protagonist, adversary) = (&mut self.protagonist, &mut self.adversary);
            let (p_stats, a_stats) = *stats.get_or_insert_with(|| {
                (
                    protagonist.take_stats(),
                    adversary.as_mut().and_then(Learner::take_stats),
                )
            });
            let record = EpisodeRecord {
                episode,
                global_steps: 0,
                wall_seconds: 0.0,
                worker: self.id,
                steps: slot.steps,
                protagonist_return: slot.ret,
                adversary_return: self.adversary.as_ref().map(|_| -slot.ret),
                moving_average: 0.0,
                difficulty: slot.difficulty,
                protagonist_learning: p_stats,
                adversary_learning: a_stats,
            };
            // An episode against the planned adversary stays out of the moving average.
            shared
                .ledger
                .finish(record, !slot.disturb.planned, shared)?;
        }
        Ok(())
    }
}

/// The config's agents out of a state: the protagonist, then the adversaries when they play
/// (`adversary`, `adversary1`, …), each with the networks the config describes.
pub(super) fn split_agents(
    cfg: &TrainConfig,
    spec: &EnvSpec,
    agents: Vec<Agent>,
) -> Result<(Agent, Vec<Agent>)> {
    let mismatch = || {
        anyhow!(
            "the training state's agents do not match algo = {} and the config's networks",
            cfg.algo
        )
    };
    let mut agents = agents.into_iter();
    let protagonist = agents
        .next()
        .filter(|p| p.name == PROTAGONIST && p.nets == AgentNets::protagonist(cfg, spec))
        .ok_or_else(mismatch)?;
    let adversaries: Vec<Agent> = agents.collect();
    // The adversary's networks only when there is one: an environment without an adversary
    // input (adversary_dim 0, an external one) has no adversary network to describe.
    let fits = adversaries.len() == population(cfg)
        && (adversaries.is_empty() || {
            let nets = AgentNets::adversary(cfg, spec);
            adversaries
                .iter()
                .enumerate()
                .all(|(i, a)| a.name == adversary_name(i) && a.nets == nets)
        });
    if !fits {
        return Err(mismatch());
    }
    Ok((protagonist, adversaries))
}

/// Trains from `state` until `cfg.episodes` episodes are finished or `stop` is set, on
/// `cfg.workers` OS threads. Episode records and checkpoint snapshots go to `events` as they
/// happen; the returned state is the global network once every worker has stopped.
///
/// A worker whose environment fails `max_env_failures` times in a row stops the run: the
/// other workers finish their episodes and the error is an [`super::EnvGaveUp`] holding the state to
/// save.
pub fn train(
    cfg: &TrainConfig,
    state: TrainState,
    stop: &AtomicBool,
    events: Sender<Event>,
) -> Result<TrainState> {
    train_with(cfg, state, stop, events, &|p| registry_env(cfg, p))
}

/// [`train`] with the workers' environments built by `make` (a test's own environment).
fn train_with(
    cfg: &TrainConfig,
    mut state: TrainState,
    stop: &AtomicBool,
    events: Sender<Event>,
    make: &MakeEnv,
) -> Result<TrainState> {
    cfg.validate()?;
    let spec = training_spec(cfg, &world::spec(&cfg.env, &cfg.physics)?);
    let (protagonist, adversaries) = split_agents(cfg, &spec, std::mem::take(&mut state.agents))?;
    let plans = restored_plans(cfg, &protagonist.nets, state.plan.as_ref())?;
    let shared = Shared {
        cfg,
        global: Global::new(protagonist, adversaries, cfg),
        ledger: Ledger::new(cfg, &state, stop, events),
        plans,
    };
    let results: Vec<Result<()>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..cfg.workers)
            .map(|id| {
                let (shared, spec) = (&shared, &spec);
                std::thread::Builder::new()
                    .name(format!("worker-{id}"))
                    .spawn_scoped(scope, move || {
                        let r = worker(id, shared, spec, make);
                        if r.is_err() {
                            shared.ledger.worker_failed();
                        }
                        r
                    })
                    .expect("spawning a worker thread")
            })
            .collect();
        handles
            .into_iter()
            .map(|h| joined(h.join(), "a worker").and_then(|r| r))
            .collect()
    });
    // Whatever the workers' outcome, every booked episode is reported.
    shared.ledger.flush();
    // A worker's own error comes first; a worker that gave up on its environment is reported
    // with the state to save.
    let gave_up = gave_up(results)?;
    let state = shared.ledger.state(&shared)?;
    match gave_up {
        None => Ok(state),
        Some(g) => Err(g.with_state(state, &cfg.env)),
    }
}

#[cfg(test)]
#[path = "ar_a3c_tests.rs"]
mod tests;
