//! AR-A3C (Gu, Jia, Choset 2018, Algorithm 1) and, with the adversary switched off, A3C (Mnih et
//! al. 2016). Reads top to bottom: the initial state, the global network, one worker's loop, the
//! update, and `train`, which runs the workers on OS threads. The agent types and action sampling
//! are in [`super::agents`], the curriculum and the learning schedule in [`super::schedule`].
//!
//! - Each worker holds local copies of a protagonist and an adversary actor-critic. Both act on
//!   every step on the same observation; the environment gets both torques (the adversary's
//!   bounded by the difficulty D).
//! - Every `t_max` steps or at the episode's end the worker computes n-step returns bootstrapped
//!   with V(s') (none after termination), advantages A = R − V(s), the actor loss
//!   −log π(a|s)·A − β·H and the critic's squared error, applies the gradients to the global
//!   network with RMSProp and copies the global weights back. The adversary learns the same way
//!   from −r.
//! - No lock is held while a worker computes: a global agent is locked only to apply a finished
//!   gradient and copy the weights back (a few microseconds).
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

use super::agents::{
    f32_into, sample_actions, Agent, AgentNets, AgentParams, GlobalAgent, PROTAGONIST,
};
use super::global::{Scratch, SharedAgent};
use super::methods::{
    adversary_name, draw_adversary, population, registry_env, robust_action, training_spec,
    MakeEnv, PlanCache, PlannedAdversary, TrainingEnv, EPISODE_STREAM,
};
use super::schedule::{adapt, difficulty_at, is_adaptive, learners_at, lr_scale_at};
use super::{
    env_backoff, joined, lock, EnvFailure, EnvGaveUp, EpisodeRecord, Event, LearnStats,
    PolicySnapshot, TrainState,
};
use crate::config::{ActionRobust, TrainConfig, Truncation};
use crate::env::{EnvError, EnvSpec};
use crate::nn::optim::clip_grad_norm;
use crate::nn::Workspace;
use crate::world;
use anyhow::{anyhow, bail, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Sender;
use std::sync::Mutex;
use std::time::Instant;

/// Random stream `stream` of episode `episode` (streams 0..4 are the episode's; weights use
/// the top of the range).
fn episode_rng(seed: u64, episode: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(episode.wrapping_mul(4).wrapping_add(stream));
    rng
}

/// A fresh run: weights N(0, init_std), biases 0, RMSProp accumulators 1; the protagonist and,
/// for AR-A3C, the adversary (or the population `adversary`, `adversary1`, …), drawn in that
/// order from one stream of the seed.
pub fn initial_state(cfg: &TrainConfig, spec: &EnvSpec) -> TrainState {
    let spec = &training_spec(cfg, spec);
    let mut rng = episode_rng(cfg.seed, u64::MAX / 4, 0);
    let mut agent = |name, nets: AgentNets| {
        let global = GlobalAgent::new(&nets, cfg, &mut rng);
        Agent { name, nets, global }
    };
    let mut agents = vec![agent(PROTAGONIST, AgentNets::protagonist(cfg, spec))];
    for i in 0..population(cfg) {
        agents.push(agent(adversary_name(i), AgentNets::adversary(cfg, spec)));
    }
    TrainState {
        agents,
        next_episode: 0,
        global_steps: 0,
        moving_average: None,
        difficulty: is_adaptive(cfg).then_some(cfg.difficulty_start),
        wall_seconds: 0.0,
        plan: None,
    }
}

/// Shared bookkeeping, touched once per episode.
struct Ledger {
    next_to_assign: usize,
    /// The episodes finished above the watermark, with their steps.
    finished_above_watermark: BTreeMap<usize, u64>,
    watermark: usize,
    /// Steps of every finished episode (what the records report).
    global_steps: u64,
    /// The part of `global_steps` above the watermark: a snapshot at the watermark leaves it
    /// out, since a resume from there plays those episodes again.
    steps_above_watermark: u64,
    moving_average: Option<f64>,
    /// The adaptive curriculum's D for the next episode claimed (unused otherwise).
    difficulty: f64,
    since_checkpoint: usize,
    /// The watermark at which the next evaluation snapshot is due (`usize::MAX`: never).
    next_eval: usize,
    /// Records booked but not yet sent ([`Shared::finish_episode`]), in booking order.
    pending: Vec<EpisodeRecord>,
    /// When `pending` was last sent.
    last_sent: Instant,
}

impl Ledger {
    /// Steps of the episodes below the watermark: what a snapshot taken there counts.
    fn steps_below_watermark(&self) -> u64 {
        self.global_steps - self.steps_above_watermark
    }
}

/// Episode records are sent in bursts, at most this long after they were booked: each send
/// to a sleeping receiver is a futex wake (a system call, and a context switch on the run
/// loop's side), and one per episode was ~7 % of a one-worker run's profile. A burst wakes
/// the receiver once. The progress output lags by at most this much.
const SEND_RECORDS_EVERY: std::time::Duration = std::time::Duration::from_millis(20);
/// ... or when this many are waiting, whichever comes first. Small, because an observer that
/// stops the run (a Python callback returning False, a divergence check) sees an episode only
/// when its burst arrives: the run stops within about this many episodes of the one that
/// asked. 16 keeps the wakes 16 times fewer than one per episode.
const MAX_PENDING_RECORDS: usize = 16;

/// The first multiple of `eval_every` above `episode` (`usize::MAX` when evaluation is off).
fn next_eval_after(cfg: &TrainConfig, episode: usize) -> usize {
    match cfg.eval_every {
        0 => usize::MAX,
        e => (episode / e + 1).saturating_mul(e),
    }
}

/// The global network as the workers share it, one lock per agent (or none: `hogwild`).
struct Global {
    protagonist: SharedAgent,
    /// The adversaries (none for A3C, one for AR-A3C, n for a population).
    adversaries: Vec<SharedAgent>,
    /// The agents' architectures, for the snapshots.
    protagonist_nets: AgentNets,
    adversary_nets: Option<AgentNets>,
}

/// Per-agent scratch of a worker, allocated once.
struct Learner {
    nets: AgentNets,
    local: AgentParams,
    /// The batch's rows: filled while acting, reused by the update (same weights).
    actor_ws: Workspace<f32>,
    critic_ws: Workspace<f32>,
    /// V(s') of the bootstraps, one row per environment (kept apart so the batch workspace
    /// never resizes).
    bootstrap_ws: Workspace<f32>,
    /// The observations s' of the environments whose returns are bootstrapped, `[j][obs_dim]`.
    bootstrap_obs: Vec<f32>,
    /// Rows of the current batch.
    rows: usize,
    /// Rows of a full batch: t_max steps of each of the worker's environments.
    full: usize,
    actor_grads: Vec<f32>,
    critic_grads: Vec<f32>,
    returns: Vec<f32>,
    values: Vec<f32>,
    advantages: Vec<f32>,
    /// Actions taken in the current batch (normalised for the adversary).
    actions: Vec<f32>,
    /// μ and σ of the last acting pass, `[environments][action_dim]`.
    mu: Vec<f32>,
    sigma: Vec<f32>,
    /// Bound of the sampled action (±bound); the adversary samples in [−1, 1].
    bound: f32,
    /// Sums of the losses and entropy of this episode's updates ([`Learner::take_stats`]).
    stats: LearnStats,
    /// The optimisers' scratch of a Hogwild update (None under the lock).
    scratch: Option<Scratch>,
}

impl Learner {
    fn new(nets: AgentNets, shared: &SharedAgent, cfg: &TrainConfig) -> Result<Self> {
        let global = &shared.get()?;
        let dim = nets.actor.action_dim;
        let (k, full) = (cfg.envs_per_worker, cfg.t_max * cfg.envs_per_worker);
        Ok(Learner {
            actor_ws: {
                let mut ws = Workspace::new(&nets.actor.mlp);
                ws.set_batch(&nets.actor.mlp, full);
                ws
            },
            critic_ws: Workspace::new(&nets.critic.mlp),
            bootstrap_ws: Workspace::new(&nets.critic.mlp),
            bootstrap_obs: Vec::with_capacity(k * nets.critic.mlp.input_dim()),
            rows: 0,
            full,
            actor_grads: vec![0.0; global.params.actor.len()],
            critic_grads: vec![0.0; global.params.critic.len()],
            returns: Vec::with_capacity(full),
            values: Vec::with_capacity(full),
            advantages: Vec::with_capacity(full),
            actions: Vec::with_capacity(full * dim),
            mu: vec![0.0; k * dim],
            sigma: vec![0.0; k * dim],
            bound: nets.actor.bound as f32,
            stats: LearnStats::default(),
            scratch: shared.scratch(),
            local: global.params.clone(),
            nets,
        })
    }

    /// The acting pass on `m` observations (`[m][obs_dim]`, one per environment): μ and σ of
    /// each, their rows appended to the batch. With one environment this is the vector
    /// product of the paper's worker; with several, one small matrix product per layer.
    fn forward(&mut self, obs: &[f32], m: usize) {
        if self.rows + m > self.actor_ws.batch_size() {
            // Only after a short last batch shrank the workspace.
            self.actor_ws
                .set_batch(&self.nets.actor.mlp, self.full.max(self.rows + m));
        }
        self.nets.actor.act_rows(
            &self.local.actor,
            obs,
            self.rows,
            m,
            &mut self.actor_ws,
            &mut self.mu,
            &mut self.sigma,
        );
        self.rows += m;
    }

    /// Samples the action of environment `i` of the last [`Learner::forward`], a ~ N(μ, σ),
    /// clipped to the bound (as the original code did), or plays μ when `rng` is None; appends
    /// it to the batch and writes it to `out` (in the agent's units). Call it for the
    /// environments in order.
    fn sample(&mut self, i: usize, rng: Option<&mut ChaCha8Rng>, out: &mut [f64]) {
        let d = self.nets.actor.action_dim;
        let first = self.actions.len();
        sample_actions(
            &self.mu[i * d..(i + 1) * d],
            &self.sigma[i * d..(i + 1) * d],
            self.bound,
            rng,
            &mut self.actions,
        );
        for (o, &a) in out.iter_mut().zip(&self.actions[first..]) {
            *o = a as f64;
        }
    }

    /// Forgets the batch without learning from it (an agent whose turn it is not).
    fn skip_batch(&mut self) {
        self.actions.clear();
        self.rows = 0;
    }

    /// One A3C update from the batch acted on: n-step returns, advantages, gradients of both
    /// losses, RMSProp on the global agent, then the global weights copied back.
    ///
    /// The batch holds `m` environments' steps, row `t·m + i` being step t of environment i
    /// (`obs`, `rewards`); environment i's return is bootstrapped with V(`next_obs[i]`) when
    /// `bootstrap[i]`, else from 0. `lr_scale` (the learning-rate schedule's factor for this
    /// batch) sets the shared optimisers' rates under the lock; None leaves them as configured.
    fn update(
        &mut self,
        batch: &Batch<'_>,
        cfg: &TrainConfig,
        lr_scale: Option<f64>,
        global: &SharedAgent,
    ) -> Result<()> {
        self.learn(batch, None, cfg, lr_scale, global)
    }

    /// [`Learner::update`] from the environments `keep` of the batch only (the others' episodes
    /// are not this agent's turn to learn): their rows are copied out and forwarded again.
    fn update_some(
        &mut self,
        batch: &Batch<'_>,
        keep: &[bool],
        scratch: &mut Subset,
        cfg: &TrainConfig,
        lr_scale: Option<f64>,
        global: &SharedAgent,
    ) -> Result<()> {
        let (m, obs_dim) = (batch.m, batch.obs.len() / batch.rewards.len());
        let d = self.nets.actor.action_dim;
        scratch.clear();
        let kept = keep.iter().filter(|&&k| k).count();
        for (row, &r) in batch.rewards.iter().enumerate() {
            if keep[row % m] {
                scratch
                    .obs
                    .extend_from_slice(&batch.obs[row * obs_dim..(row + 1) * obs_dim]);
                scratch.rewards.push(r);
                scratch
                    .actions
                    .extend_from_slice(&self.actions[row * d..(row + 1) * d]);
            }
        }
        for (i, &k) in keep.iter().enumerate() {
            if k {
                scratch
                    .next_obs
                    .extend_from_slice(&batch.next_obs[i * obs_dim..(i + 1) * obs_dim]);
                scratch.bootstrap.push(batch.bootstrap[i]);
            }
        }
        let sub = Batch {
            obs: &scratch.obs,
            rewards: &scratch.rewards,
            next_obs: &scratch.next_obs,
            bootstrap: &scratch.bootstrap,
            m: kept,
        };
        let actions = std::mem::take(&mut scratch.actions);
        let r = self.learn(&sub, Some(&actions), cfg, lr_scale, global);
        scratch.actions = actions;
        r
    }

    /// The update on `batch`: with `actions` None from the rows cached while acting, else
    /// from a fresh forward pass of `batch.obs` with those actions.
    fn learn(
        &mut self,
        batch: &Batch<'_>,
        actions: Option<&[f32]>,
        cfg: &TrainConfig,
        lr_scale: Option<f64>,
        global: &SharedAgent,
    ) -> Result<()> {
        let (obs, rewards, m) = (batch.obs, batch.rewards, batch.m);
        let n = rewards.len();
        let obs_dim = obs.len() / n;
        let gamma = cfg.gamma as f32;
        self.returns.clear();
        self.returns.resize(n, 0.0);
        // V(s') of every bootstrapped environment in one forward pass (row for row the numbers
        // of one pass each).
        self.bootstrap_obs.clear();
        for i in (0..m).filter(|&i| batch.bootstrap[i]) {
            self.bootstrap_obs
                .extend_from_slice(&batch.next_obs[i * obs_dim..(i + 1) * obs_dim]);
        }
        let n_boot = self.bootstrap_obs.len() / obs_dim;
        let boot_values = if n_boot > 0 {
            self.nets.critic.values(
                &self.local.critic,
                &self.bootstrap_obs,
                n_boot,
                &mut self.bootstrap_ws,
            )
        } else {
            &[]
        };
        let mut next_boot = 0;
        for i in 0..m {
            let mut ret = if batch.bootstrap[i] {
                next_boot += 1;
                boot_values[next_boot - 1]
            } else {
                0.0
            };
            for row in (i..n).step_by(m).rev() {
                ret = rewards[row] + gamma * ret;
                self.returns[row] = ret;
            }
        }
        self.critic_grads.fill(0.0);
        self.values.clear();
        self.values.resize(n, 0.0);
        let critic_loss = self.nets.critic.loss_and_grad(
            &self.local.critic,
            obs,
            &self.returns,
            n,
            &mut self.critic_ws,
            &mut self.critic_grads,
            &mut self.values,
        );
        self.advantages.clear();
        self.advantages
            .extend(self.returns.iter().zip(&self.values).map(|(r, v)| r - v));
        self.actor_grads.fill(0.0);
        let stats = match actions {
            None => {
                if self.actor_ws.batch_size() != n {
                    // A short last batch: keep its rows, drop the unused ones.
                    self.actor_ws.set_batch(&self.nets.actor.mlp, n);
                }
                self.nets.actor.loss_and_grad_cached(
                    &self.local.actor,
                    &self.actions,
                    &self.advantages,
                    n,
                    cfg.entropy_beta as f32,
                    &mut self.actor_ws,
                    &mut self.actor_grads,
                )
            }
            Some(actions) => self.nets.actor.loss_and_grad(
                &self.local.actor,
                obs,
                actions,
                &self.advantages,
                n,
                cfg.entropy_beta as f32,
                &mut self.actor_ws,
                &mut self.actor_grads,
            ),
        };
        self.skip_batch();
        if !(critic_loss.is_finite() && stats.loss.is_finite()) {
            bail!(
                "training diverged (actor loss {}, critic loss {critic_loss}): lower actor_lr / critic_lr or set max_grad_norm",
                stats.loss
            );
        }
        self.stats
            .add(stats.loss as f64, critic_loss as f64, stats.entropy as f64);
        if cfg.max_grad_norm > 0.0 {
            clip_grad_norm(&mut self.actor_grads, cfg.max_grad_norm);
            clip_grad_norm(&mut self.critic_grads, cfg.max_grad_norm);
        }
        global.apply(
            lr_scale.map(|f| (cfg.actor_lr * f, cfg.critic_lr * f)),
            &self.actor_grads,
            &self.critic_grads,
            &mut self.local,
            self.scratch.as_mut(),
        )
    }

    /// The means of the updates since the last call (None if there were none), and a fresh
    /// start for the next episode.
    fn take_stats(&mut self) -> Option<LearnStats> {
        std::mem::take(&mut self.stats).mean()
    }

    fn pull(&mut self, global: &SharedAgent) -> Result<()> {
        global.pull(&mut self.local)
    }
}

/// Shared context of the workers.
struct Shared<'a> {
    cfg: &'a TrainConfig,
    global: Global,
    ledger: Mutex<Ledger>,
    stop: &'a AtomicBool,
    failed: AtomicBool,
    events: Sender<Event>,
    started: Instant,
    wall_before: f64,
    /// The planned adversary's latest plan, shared by the workers (planned_adversary > 0).
    plans: PlanCache,
}

impl Shared<'_> {
    fn snapshot(
        &self,
        next_episode: usize,
        global_steps: u64,
        moving_average: Option<f64>,
        difficulty: f64,
    ) -> Result<TrainState> {
        let g = &self.global;
        let mut agents = vec![Agent {
            name: PROTAGONIST,
            nets: g.protagonist_nets.clone(),
            global: g.protagonist.get()?,
        }];
        if let Some(nets) = &g.adversary_nets {
            for (i, adv) in g.adversaries.iter().enumerate() {
                agents.push(Agent {
                    name: adversary_name(i),
                    nets: nets.clone(),
                    global: adv.get()?,
                });
            }
        }
        Ok(TrainState {
            agents,
            next_episode,
            global_steps,
            moving_average,
            difficulty: is_adaptive(self.cfg).then_some(difficulty),
            wall_seconds: self.wall_before + self.started.elapsed().as_secs_f64(),
            plan: self.plan_source()?,
        })
    }

    /// The current plan's block and the weights it was planned against, for a checkpoint. The
    /// snapshot is taken under the ledger's lock, so it must not wait for a worker that is
    /// planning (tens of ms, with every other worker then stuck at the ledger): a plan being
    /// made is left out, and a resume plans its block anew. That happens only with several
    /// workers, whose resumes are not exact anyway; one worker takes its own snapshots
    /// between episodes, never while it plans.
    fn plan_source(&self) -> Result<Option<(usize, AgentParams)>> {
        match self.plans.try_lock() {
            Ok(cache) => Ok(cache.as_ref().map(|c| (c.index, c.against.clone()))),
            Err(std::sync::TryLockError::WouldBlock) => Ok(None),
            Err(std::sync::TryLockError::Poisoned(_)) => {
                bail!("another worker failed while planning")
            }
        }
    }

    /// The agents' current weights, for an evaluation.
    fn policy_snapshot(&self, episode: usize, global_steps: u64) -> Result<PolicySnapshot> {
        let g = &self.global;
        let mut agents = vec![(
            PROTAGONIST,
            g.protagonist_nets.clone(),
            g.protagonist.params()?,
        )];
        if let Some(nets) = &g.adversary_nets {
            for (i, adv) in g.adversaries.iter().enumerate() {
                agents.push((adversary_name(i), nets.clone(), adv.params()?));
            }
        }
        Ok(PolicySnapshot {
            episode,
            global_steps,
            wall_seconds: self.wall_before + self.started.elapsed().as_secs_f64(),
            agents,
        })
    }

    /// Sleeps for `d`, waking early when the run is asked to stop or another worker failed;
    /// returns whether to go on.
    fn wait(&self, d: std::time::Duration) -> bool {
        let until = Instant::now() + d;
        loop {
            if self.stop.load(Ordering::Relaxed) || self.failed.load(Ordering::Relaxed) {
                return false;
            }
            let now = Instant::now();
            if now >= until {
                return true;
            }
            std::thread::sleep((until - now).min(std::time::Duration::from_millis(20)));
        }
    }

    /// Takes the next episode index and the ledger's D (the adaptive curriculum's), or None
    /// when the run is complete or asked to stop.
    fn claim_episode(&self) -> Option<(usize, f64)> {
        if self.stop.load(Ordering::Relaxed) || self.failed.load(Ordering::Relaxed) {
            return None;
        }
        let mut l = self.ledger.lock().ok()?;
        if l.next_to_assign >= self.cfg.episodes {
            return None;
        }
        l.next_to_assign += 1;
        Some((l.next_to_assign - 1, l.difficulty))
    }

    /// Sends the records booked and not yet sent, in booking order.
    fn send_records(&self, l: &mut Ledger) {
        for r in l.pending.drain(..) {
            // A send fails only when the receiver is gone, i.e. the run is being torn down.
            let _ = self.events.send(Event::Episode(r));
        }
        l.last_sent = Instant::now();
    }

    /// [`Shared::send_records`] from outside the ledger's lock (a failure's report, the end of
    /// training). A poisoned ledger (a worker panicked) still sends what it holds.
    fn flush_records(&self) {
        let mut l = self.ledger.lock().unwrap_or_else(|e| e.into_inner());
        self.send_records(&mut l);
    }

    /// Books a finished episode; queues its record (sent in bursts: [`SEND_RECORDS_EVERY`])
    /// and, when due, sends an evaluation or checkpoint snapshot. An episode against the
    /// planned adversary (`planned`) stays out of the moving average, and so out of the
    /// adaptive curriculum's signal: it measures another opponent than the learned adversary
    /// whose D the curriculum steers.
    fn finish_episode(&self, mut record: EpisodeRecord, planned: bool) -> Result<()> {
        let mut l = lock(&self.ledger)?;
        l.global_steps += record.steps as u64;
        let ma = match (l.moving_average, planned) {
            (None, _) => record.protagonist_return,
            (Some(prev), true) => prev,
            (Some(prev), false) => 0.9 * prev + 0.1 * record.protagonist_return,
        };
        if !planned {
            l.moving_average = Some(ma);
            if is_adaptive(self.cfg) {
                l.difficulty = adapt(self.cfg, l.difficulty, ma);
            }
        }
        if record.episode == l.watermark {
            // The usual case (always so with one worker): no set node to allocate and free.
            l.watermark += 1;
        } else {
            l.finished_above_watermark
                .insert(record.episode, record.steps as u64);
            l.steps_above_watermark += record.steps as u64;
        }
        loop {
            let w = l.watermark;
            let Some(steps) = l.finished_above_watermark.remove(&w) else {
                break;
            };
            l.steps_above_watermark -= steps;
            l.watermark += 1;
        }
        l.since_checkpoint += 1;
        record.moving_average = ma;
        record.global_steps = l.global_steps;
        record.wall_seconds = self.wall_before + self.started.elapsed().as_secs_f64();
        l.pending.push(record);
        let eval_due = l.watermark >= l.next_eval;
        let checkpoint_due =
            l.since_checkpoint >= self.cfg.checkpoint_every && l.watermark < self.cfg.episodes;
        // A snapshot goes after the records it covers, as when each record was sent at once.
        if eval_due
            || checkpoint_due
            || l.pending.len() >= MAX_PENDING_RECORDS
            || l.last_sent.elapsed() >= SEND_RECORDS_EVERY
        {
            self.send_records(&mut l);
        }
        if eval_due {
            // The watermark may pass several multiples at once with many workers: one
            // evaluation, labelled with the watermark it was taken at.
            l.next_eval = next_eval_after(self.cfg, l.watermark);
            let snap = self.policy_snapshot(l.watermark, l.steps_below_watermark())?;
            let _ = self.events.send(Event::Eval(Box::new(snap)));
        }
        if checkpoint_due {
            l.since_checkpoint = 0;
            let steps = l.steps_below_watermark();
            let snap = self.snapshot(l.watermark, steps, l.moving_average, l.difficulty)?;
            let _ = self.events.send(Event::Checkpoint(Box::new(snap)));
        }
        Ok(())
    }
}

/// The value of an environment call, or, when the environment lost its connection
/// (`EnvError::Connection`), a `break` out of the episode's block `$label` with the error's
/// text. Every other error ends the worker.
macro_rules! env_call {
    ($label:lifetime, $call:expr) => {
        match $call {
            Ok(v) => v,
            Err(e) => {
                let e: anyhow::Error = e.into();
                match connection_error(&e) {
                    Some(text) => break $label Err(text),
                    None => return Err(e),
                }
            }
        }
    };
}

/// The text of a lost connection, or None for any other error.
fn connection_error(e: &anyhow::Error) -> Option<String> {
    match e.downcast_ref::<EnvError>() {
        Some(c @ EnvError::Connection(_)) => Some(c.to_string()),
        _ => None,
    }
}

/// A worker that gave up on its environment (`max_env_failures` in a row).
#[derive(Debug)]
struct WorkerGaveUp {
    worker: usize,
    failures: usize,
    error: String,
}

impl std::fmt::Display for WorkerGaveUp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "worker {} gave up after {} environment failures in a row: {}",
            self.worker, self.failures, self.error
        )
    }
}

impl std::error::Error for WorkerGaveUp {}

/// One batch of a worker's steps, as [`Learner::update`] reads it.
struct Batch<'a> {
    /// `[t·m + i][obs_dim]`: the observation acted on at step t in environment i.
    obs: &'a [f32],
    /// The learning rewards, in the same rows.
    rewards: &'a [f32],
    /// `[m][obs_dim]`: each environment's observation after the batch's last step.
    next_obs: &'a [f32],
    /// Whether environment i's return is bootstrapped with V(next_obs[i]).
    bootstrap: &'a [bool],
    /// Environments in the batch.
    m: usize,
}

/// The rows of some of a batch's environments, copied out ([`Learner::update_some`]).
#[derive(Default)]
struct Subset {
    obs: Vec<f32>,
    rewards: Vec<f32>,
    actions: Vec<f32>,
    next_obs: Vec<f32>,
    bootstrap: Vec<bool>,
}

impl Subset {
    fn clear(&mut self) {
        self.obs.clear();
        self.rewards.clear();
        self.actions.clear();
        self.next_obs.clear();
        self.bootstrap.clear();
    }
}

/// One of a worker's `envs_per_worker` environments and the episode it plays: that episode's
/// own random streams, difficulty and schedule, exactly as a worker with one environment has
/// them.
struct Slot<'e> {
    env: Option<TrainingEnv<'e>>,
    /// The episode claimed (its index and the ledger's D at the claim), None when idle.
    episode: Option<(usize, f64)>,
    /// Whether the episode has been reset and is being played (false: to start or replay).
    playing: bool,
    difficulty: f64,
    member: usize,
    p_learns: bool,
    a_learns: bool,
    /// The episode's pushes come from the planned adversary.
    planned: bool,
    lr_scale: Option<f64>,
    adv_scale: f64,
    ep_rng: ChaCha8Rng,
    p_rng: ChaCha8Rng,
    a_rng: ChaCha8Rng,
    ret: f64,
    steps: usize,
    obs: Vec<f32>,
    done: bool,
    terminated: bool,
}

impl Slot<'_> {
    fn idle(obs_dim: usize) -> Self {
        let rng = || ChaCha8Rng::seed_from_u64(0);
        Slot {
            env: None,
            episode: None,
            playing: false,
            difficulty: 0.0,
            member: 0,
            p_learns: false,
            a_learns: false,
            planned: false,
            lr_scale: None,
            adv_scale: 0.0,
            ep_rng: rng(),
            p_rng: rng(),
            a_rng: rng(),
            ret: 0.0,
            steps: 0,
            obs: Vec::with_capacity(obs_dim),
            done: false,
            terminated: false,
        }
    }
}

/// One worker: claims episodes until the run is done, acting and learning.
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
    let cfg = shared.cfg;
    let global = &shared.global;
    let mut protagonist = Learner::new(global.protagonist_nets.clone(), &global.protagonist, cfg)?;
    // One adversary learner whatever the population: a population member's weights are
    // pulled into it when the member is drawn (one environment per worker only: validated).
    let mut adversary = match (global.adversaries.first(), &global.adversary_nets) {
        (Some(a), Some(nets)) => Some(Learner::new(nets.clone(), a, cfg)?),
        _ => None,
    };
    let robust = cfg.action_robust;
    let adaptive = is_adaptive(cfg);
    let k = cfg.envs_per_worker;
    let (obs_dim, p_dim) = (spec.obs_dim, spec.action_dim);
    let adv_dim = global
        .adversary_nets
        .as_ref()
        .map_or(spec.adversary_dim, |n| n.actor.action_dim);
    let mut slots: Vec<Slot> = (0..k).map(|_| Slot::idle(obs_dim)).collect();
    // The environments in play this batch (indices into `slots`), and per batch row buffers.
    let mut active: Vec<usize> = Vec::with_capacity(k);
    let mut act_obs: Vec<f32> = Vec::with_capacity(k * obs_dim);
    let mut batch_obs: Vec<f32> = Vec::with_capacity(cfg.t_max * k * obs_dim);
    let mut rewards: Vec<f32> = Vec::with_capacity(cfg.t_max * k);
    let mut next_obs: Vec<f32> = Vec::with_capacity(k * obs_dim);
    let mut bootstrap: Vec<bool> = Vec::with_capacity(k);
    let mut keep: Vec<bool> = Vec::with_capacity(k);
    let mut subset = Subset::default();
    let mut a_p = vec![0.0f64; k * p_dim];
    let mut a_a = vec![0.0f64; k * adv_dim];
    let mut a_env = vec![0.0f64; spec.adversary_dim];
    // The applied action under action-robust training.
    let mut a_mix = vec![0.0f64; p_dim];
    let mut planned = PlannedAdversary::default();
    let mut claiming = true;
    // This worker's failures in a row.
    let mut failures = 0usize;

    loop {
        // The environment whose call failed, for the failure's report.
        let mut at = 0usize;
        let played: Result<(), String> = 'batch: {
            // Every idle environment claims an episode; every episode not yet played starts.
            for (i, slot) in slots.iter_mut().enumerate() {
                if slot.episode.is_none() && claiming {
                    slot.episode = shared.claim_episode();
                    claiming = slot.episode.is_some();
                    slot.playing = false;
                }
                let Some((episode, ledger_d)) = slot.episode else {
                    continue;
                };
                if slot.playing {
                    continue;
                }
                at = i;
                slot.difficulty = if adaptive && episode >= cfg.adversary_start {
                    ledger_d
                } else {
                    difficulty_at(cfg, episode)
                };
                slot.ep_rng = episode_rng(cfg.seed, episode as u64, EPISODE_STREAM);
                slot.member = draw_adversary(cfg, &mut slot.ep_rng);
                let adv_global = global.adversaries.get(slot.member);
                if let (Some(adv), Some(g), true) =
                    (adversary.as_mut(), adv_global, population(cfg) > 1)
                {
                    adv.pull(g)?;
                }
                (slot.p_learns, slot.a_learns) = learners_at(cfg, episode);
                (slot.ret, slot.steps) = (0.0, 0);
                (slot.done, slot.terminated) = (false, false);
                let envs = match slot.env.as_mut() {
                    Some(e) => e,
                    None => slot
                        .env
                        .insert(env_call!('batch, TrainingEnv::new(cfg, make))),
                };
                slot.planned = planned.begin(
                    cfg,
                    episode,
                    &mut slot.ep_rng,
                    &global.protagonist,
                    &global.protagonist_nets,
                    &shared.plans,
                )?;
                // A plan is made for the nominal world, so a planned episode is played there:
                // the same pushes in a randomised world would be no best response.
                let env = env_call!(
                    'batch,
                    envs.for_episode(cfg, &mut slot.ep_rng, !slot.planned)
                );
                if slot.planned {
                    // It pushes at its own D; the learned adversary sits the episode out.
                    slot.difficulty = cfg.planned_difficulty;
                    slot.a_learns = false;
                }
                env_call!('batch, env.set_difficulty(slot.difficulty));
                slot.adv_scale = env.spec().adversary_bound;
                slot.lr_scale = lr_scale_at(cfg, episode);
                let mut reset_rng = episode_rng(cfg.seed, episode as u64, 0);
                slot.p_rng = episode_rng(cfg.seed, episode as u64, 1);
                slot.a_rng = episode_rng(cfg.seed, episode as u64, 2);
                slot.obs.clear();
                f32_into(
                    env_call!('batch, env.reset(Some(reset_rng.random()))),
                    &mut slot.obs,
                );
                slot.playing = true;
            }
            active.clear();
            active.extend((0..k).filter(|&i| slots[i].playing));
            if active.is_empty() {
                break 'batch Ok(());
            }
            let m = active.len();
            // Step every environment until an update is due.
            let mut ticks = 0;
            loop {
                act_obs.clear();
                for &i in &active {
                    act_obs.extend_from_slice(&slots[i].obs);
                }
                protagonist.forward(&act_obs, m);
                for (j, &i) in active.iter().enumerate() {
                    let rng = (!cfg.freeze_protagonist).then_some(&mut slots[i].p_rng);
                    protagonist.sample(j, rng, &mut a_p[j * p_dim..(j + 1) * p_dim]);
                }
                // In planned episodes the pushes are the plan's: the learned adversary's actions
                // would be thrown away, and it does not learn from them (its batch is skipped).
                let planned_only = active.iter().all(|&i| slots[i].planned);
                if let (Some(adv), false) = (adversary.as_mut(), planned_only) {
                    adv.forward(&act_obs, m);
                    for (j, &i) in active.iter().enumerate() {
                        let out = &mut a_a[j * adv_dim..(j + 1) * adv_dim];
                        adv.sample(j, Some(&mut slots[i].a_rng), out);
                    }
                }
                next_obs.clear();
                for (j, &i) in active.iter().enumerate() {
                    at = i;
                    let slot = &mut slots[i];
                    let a_p = &a_p[j * p_dim..(j + 1) * p_dim];
                    let a_a = &a_a[j * adv_dim..(j + 1) * adv_dim];
                    let (applied, adv_action): (&[f64], &[f64]) = match adversary {
                        _ if slot.planned => {
                            let env = slot
                                .env
                                .as_mut()
                                .expect("a playing slot has its environment");
                            a_env[0] = planned.push(&env.current().state(), a_p[0])?;
                            (a_p, &a_env)
                        }
                        Some(_) if robust == ActionRobust::None => {
                            for (e, &a) in a_env.iter_mut().zip(a_a) {
                                *e = a * slot.adv_scale;
                            }
                            (a_p, &a_env)
                        }
                        Some(_) => {
                            let (alpha, rng) = (cfg.alpha, &mut slot.ep_rng);
                            robust_action(robust, alpha, a_p, a_a, rng, &mut a_mix);
                            (&a_mix, &[])
                        }
                        None => (a_p, &[]),
                    };
                    let env = slot
                        .env
                        .as_mut()
                        .expect("a playing slot has its environment");
                    let step = env_call!('batch, env.current().step(applied, adv_action));
                    slot.done = step.terminated || step.truncated;
                    slot.terminated = step.terminated;
                    slot.ret += step.reward;
                    slot.steps += 1;
                    rewards.push(cfg.scale_reward(step.reward) as f32);
                    f32_into(step.obs, &mut next_obs);
                }
                batch_obs.extend_from_slice(&act_obs);
                ticks += 1;
                if ticks >= cfg.t_max || active.iter().any(|&i| slots[i].done) {
                    break;
                }
                for (j, &i) in active.iter().enumerate() {
                    let o = &mut slots[i].obs;
                    o.clear();
                    o.extend_from_slice(&next_obs[j * obs_dim..(j + 1) * obs_dim]);
                }
            }
            Ok(())
        };
        if let Err(error) = played {
            // Discard the episodes in play: the batch in progress is never learned from, and
            // the local copies restart from the global network.
            protagonist.skip_batch();
            batch_obs.clear();
            rewards.clear();
            protagonist.pull(&shared.global.protagonist)?;
            if let (Some(adv), Some(global)) =
                (adversary.as_mut(), global.adversaries.get(slots[at].member))
            {
                adv.skip_batch();
                adv.pull(global)?;
            }
            failures += 1;
            if failures >= cfg.max_env_failures {
                return Err(WorkerGaveUp {
                    worker: id,
                    failures,
                    error,
                }
                .into());
            }
            let backoff = env_backoff(failures);
            // The episodes booked before the failure are reported before it.
            shared.flush_records();
            let _ = shared.events.send(Event::EnvFailure(EnvFailure {
                worker: id,
                episode: slots[at].episode.map_or(0, |e| e.0),
                steps_discarded: slots[at].steps,
                consecutive: failures,
                max: cfg.max_env_failures,
                backoff,
                error,
            }));
            if !shared.wait(backoff) {
                // Asked to stop (or another worker failed) while waiting: the episodes stay
                // unfinished, so the watermark, and any checkpoint, stays below them.
                break;
            }
            for slot in &mut slots {
                slot.playing = false;
            }
            continue;
        }
        if active.is_empty() {
            break;
        }
        // The update: each agent once, from the environments whose episode lets it learn.
        let m = active.len();
        bootstrap.clear();
        bootstrap.extend(active.iter().map(|&i| {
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
        keep.clear();
        keep.extend(active.iter().map(|&i| slots[i].p_learns));
        if let Some(f) = first_episode(&|s| s.p_learns) {
            let batch = Batch {
                obs: &batch_obs,
                rewards: &rewards,
                next_obs: &next_obs,
                bootstrap: &bootstrap,
                m,
            };
            let (lr, g) = (slots[f].lr_scale, &shared.global.protagonist);
            if keep.iter().all(|&k| k) {
                protagonist.update(&batch, cfg, lr, g)?;
            } else {
                protagonist.update_some(&batch, &keep, &mut subset, cfg, lr, g)?;
            }
        } else {
            protagonist.skip_batch();
        }
        let adv_global = global.adversaries.get(slots[active[0]].member);
        if let (Some(adv), Some(g)) = (adversary.as_mut(), adv_global) {
            keep.clear();
            keep.extend(active.iter().map(|&i| slots[i].a_learns));
            if let Some(f) = first_episode(&|s| s.a_learns) {
                for r in &mut rewards {
                    *r = -*r;
                }
                let batch = Batch {
                    obs: &batch_obs,
                    rewards: &rewards,
                    next_obs: &next_obs,
                    bootstrap: &bootstrap,
                    m,
                };
                let lr = slots[f].lr_scale;
                if keep.iter().all(|&k| k) {
                    adv.update(&batch, cfg, lr, g)?;
                } else {
                    adv.update_some(&batch, &keep, &mut subset, cfg, lr, g)?;
                }
            } else {
                adv.skip_batch();
            }
        }
        batch_obs.clear();
        rewards.clear();
        // Book the episodes that ended; the others go on from their next observation.
        let mut stats: Option<(Option<LearnStats>, Option<LearnStats>)> = None;
        for (j, &i) in active.iter().enumerate() {
            let slot = &mut slots[i];
            if !slot.done {
                slot.obs.clear();
                slot.obs
                    .extend_from_slice(&next_obs[j * obs_dim..(j + 1) * obs_dim]);
                continue;
            }
            failures = 0;
            let (episode, _) = slot.episode.take().expect("a playing slot has an episode");
            slot.playing = false;
            // The agent that did not learn in this episode may have been updated by other
            // workers.
            if !slot.p_learns {
                protagonist.pull(&shared.global.protagonist)?;
            }
            let adv_global = global.adversaries.get(slot.member);
            if let (Some(adv), Some(global), false) =
                (adversary.as_mut(), adv_global, slot.a_learns)
            {
                adv.pull(global)?;
            }
            // Episodes that end together share the updates since the last one ended.
            let (p_stats, a_stats) = *stats.get_or_insert_with(|| {
                (
                    protagonist.take_stats(),
                    adversary.as_mut().and_then(Learner::take_stats),
                )
            });
            shared.finish_episode(
                EpisodeRecord {
                    episode,
                    global_steps: 0,
                    wall_seconds: 0.0,
                    worker: id,
                    steps: slot.steps,
                    protagonist_return: slot.ret,
                    adversary_return: adversary.as_ref().map(|_| -slot.ret),
                    moving_average: 0.0,
                    difficulty: slot.difficulty,
                    protagonist_learning: p_stats,
                    adversary_learning: a_stats,
                },
                slot.planned,
            )?;
        }
    }
    Ok(())
}

/// The config's agents out of a state: the protagonist, then the adversaries when they play
/// (`adversary`, `adversary1`, …), each with the networks the config describes.
fn split_agents(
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
/// other workers finish their episodes and the error is an [`EnvGaveUp`] holding the state to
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
    state: TrainState,
    stop: &AtomicBool,
    events: Sender<Event>,
    make: &MakeEnv,
) -> Result<TrainState> {
    cfg.validate()?;
    let spec = training_spec(cfg, &world::spec(&cfg.env, &cfg.physics)?);
    let (protagonist, adversaries) = split_agents(cfg, &spec, state.agents)?;
    let plans = super::methods::restored_plans(cfg, &protagonist.nets, state.plan.as_ref())?;
    let shared = Shared {
        cfg,
        global: Global {
            protagonist: SharedAgent::new(protagonist.global, cfg),
            protagonist_nets: protagonist.nets,
            adversary_nets: adversaries.first().map(|a| a.nets.clone()),
            adversaries: adversaries
                .into_iter()
                .map(|a| SharedAgent::new(a.global, cfg))
                .collect(),
        },
        ledger: Mutex::new(Ledger {
            next_to_assign: state.next_episode,
            finished_above_watermark: BTreeMap::new(),
            steps_above_watermark: 0,
            watermark: state.next_episode,
            global_steps: state.global_steps,
            moving_average: state.moving_average,
            difficulty: state.difficulty.unwrap_or(cfg.difficulty_start),
            since_checkpoint: 0,
            next_eval: next_eval_after(cfg, state.next_episode),
            pending: Vec::with_capacity(MAX_PENDING_RECORDS),
            last_sent: Instant::now(),
        }),
        stop,
        failed: AtomicBool::new(false),
        events,
        started: Instant::now(),
        wall_before: state.wall_seconds,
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
                            shared.failed.store(true, Ordering::Relaxed);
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
    shared.flush_records();
    // A worker's own error comes first; a worker that gave up on its environment is reported
    // with the state to save.
    let mut gave_up = None;
    for r in results {
        if let Err(e) = r {
            match e.downcast::<WorkerGaveUp>() {
                Ok(g) => {
                    gave_up.get_or_insert(g);
                }
                Err(e) => return Err(e),
            }
        }
    }
    let l = lock(&shared.ledger)?;
    let (watermark, steps, ma, d) = (
        l.watermark,
        l.steps_below_watermark(),
        l.moving_average,
        l.difficulty,
    );
    drop(l);
    let state = shared.snapshot(watermark, steps, ma, d)?;
    match gave_up {
        None => Ok(state),
        Some(g) => Err(EnvGaveUp {
            state: Box::new(state),
            env: cfg.env.clone(),
            worker: g.worker,
            failures: g.failures,
            error: g.error,
        }
        .into()),
    }
}

#[cfg(test)]
mod tests {
    //! Fault tolerance with an in-test environment that loses its "connection" on chosen
    //! calls: any environment returning `EnvError::Connection` gets the same treatment.
    use super::*;
    use crate::algo::MAX_ENV_BACKOFF;
    use crate::config::Algo;
    use crate::env::params::EnvParams;
    use crate::env::perturb::Perturbations;
    use crate::env::{Env, Step};
    use std::sync::mpsc;
    use std::time::Duration;

    /// pendulum-v1 that fails the way a remote environment does: on reset call `r` (0-based,
    /// counting failed calls too) of a plan entry `(r, s)`, the reset itself fails (`s = 0`) or
    /// the `s`-th step after it does. `from` fails every reset from that call on.
    struct Flaky {
        inner: Box<dyn Env>,
        plan: Vec<(usize, usize)>,
        from: Option<usize>,
        resets: usize,
        steps: usize,
        fail_at_step: Option<usize>,
    }

    fn lost(what: &str) -> EnvError {
        EnvError::Connection(format!("flaky://test: {what}"))
    }

    impl Env for Flaky {
        fn spec(&self) -> &EnvSpec {
            self.inner.spec()
        }

        fn reset(&mut self, seed: Option<u64>) -> Result<&[f64], EnvError> {
            let call = self.resets;
            self.resets += 1;
            self.steps = 0;
            self.fail_at_step = None;
            if self.from.is_some_and(|f| call >= f) {
                return Err(lost("gone for good"));
            }
            match self.plan.iter().find(|(r, _)| *r == call) {
                Some((_, 0)) => return Err(lost("reset failed")),
                Some(&(_, s)) => self.fail_at_step = Some(s),
                None => {}
            }
            self.inner.reset(seed)
        }

        fn step(&mut self, p: &[f64], a: &[f64]) -> Result<Step<'_>, EnvError> {
            self.steps += 1;
            if self.fail_at_step == Some(self.steps) {
                return Err(lost("the connection dropped"));
            }
            self.inner.step(p, a)
        }

        fn state(&self) -> Vec<f64> {
            self.inner.state()
        }

        fn set_state(&mut self, state: &[f64]) -> Result<&[f64], EnvError> {
            self.inner.set_state(state)
        }

        fn set_difficulty(&mut self, d: f64) -> Result<(), EnvError> {
            self.inner.set_difficulty(d)
        }
    }

    fn config(workers: usize, max_env_failures: usize) -> TrainConfig {
        let mut physics = EnvParams::new();
        physics.set("time_limit", 20);
        TrainConfig {
            algo: Algo::A3c,
            env: "pendulum-v1".into(),
            physics,
            episodes: 12,
            workers,
            t_max: 5,
            seed: 3,
            max_env_failures,
            ..TrainConfig::default()
        }
    }

    /// Trains `cfg` on flaky pendulums (each worker's its own, with the same plan); returns
    /// the result, the episode records (by episode) and the failure events.
    fn run(
        cfg: &TrainConfig,
        plan: &[(usize, usize)],
        from: Option<usize>,
    ) -> (Result<TrainState>, Vec<EpisodeRecord>, Vec<EnvFailure>) {
        let make = |p: &EnvParams| -> Result<Box<dyn Env>, EnvError> {
            Ok(Box::new(Flaky {
                inner: world::make(&cfg.env, p, &Perturbations::default(), 0.0)?,
                plan: plan.to_vec(),
                from,
                resets: 0,
                steps: 0,
                fail_at_step: None,
            }))
        };
        let spec = world::spec(&cfg.env, &cfg.physics).unwrap();
        let (tx, rx) = mpsc::channel();
        let stop = AtomicBool::new(false);
        let result = train_with(
            cfg,
            super::super::initial_state(cfg, &spec),
            &stop,
            tx,
            &make,
        );
        let (mut records, mut failures) = (vec![], vec![]);
        for e in rx {
            match e {
                Event::Episode(r) => records.push(r),
                Event::EnvFailure(f) => failures.push(f),
                _ => {}
            }
        }
        records.sort_by_key(|r| r.episode);
        (result, records, failures)
    }

    fn without_wall(mut records: Vec<EpisodeRecord>) -> Vec<EpisodeRecord> {
        for r in &mut records {
            r.wall_seconds = 0.0;
        }
        records
    }

    /// At a turn of the alternating schedule an agent learns from some of a batch's
    /// environments only: that update equals, bit for bit, one from a batch of those
    /// environments alone.
    #[test]
    fn an_update_from_some_environments_equals_one_from_them_alone() {
        let cfg = TrainConfig {
            envs_per_worker: 3,
            t_max: 4,
            ..TrainConfig::default()
        };
        let spec = world::spec(&cfg.env, &cfg.physics).unwrap();
        let nets = AgentNets::protagonist(&cfg, &spec);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let global = GlobalAgent::new(&nets, &cfg, &mut rng);
        let (ticks, od) = (4, spec.obs_dim);
        let obs: Vec<f32> = (0..ticks * 3 * od)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let rewards: Vec<f32> = (0..ticks * 3)
            .map(|_| rng.random_range(-1.0..0.0))
            .collect();
        let next: Vec<f32> = (0..3 * od).map(|_| rng.random_range(-1.0..1.0)).collect();
        let bootstrap = [true, false, true];
        // Acting on every row (stochastic, so that the actions are not μ).
        let act = |learner: &mut Learner, envs: &[usize], rng: &mut ChaCha8Rng| {
            let mut out = vec![0.0; 1];
            for t in 0..ticks {
                let rows: Vec<f32> = envs
                    .iter()
                    .flat_map(|&i| obs[(t * 3 + i) * od..(t * 3 + i + 1) * od].to_vec())
                    .collect();
                learner.forward(&rows, envs.len());
                for j in 0..envs.len() {
                    learner.sample(j, Some(rng), &mut out);
                }
            }
        };
        // All three environments, learning from 0 and 2.
        let some = SharedAgent::new(global.clone(), &cfg);
        let mut learner = Learner::new(nets.clone(), &some, &cfg).unwrap();
        // The actions of environment 1 come from a stream of their own, as in a worker.
        let mut rng_a = ChaCha8Rng::seed_from_u64(8);
        act(&mut learner, &[0, 1, 2], &mut rng_a);
        let kept_actions: Vec<f32> = learner
            .actions
            .iter()
            .enumerate()
            .filter(|(row, _)| row % 3 != 1)
            .map(|(_, &a)| a)
            .collect();
        let batch = Batch {
            obs: &obs,
            rewards: &rewards,
            next_obs: &next,
            bootstrap: &bootstrap,
            m: 3,
        };
        let mut subset = Subset::default();
        learner
            .update_some(&batch, &[true, false, true], &mut subset, &cfg, None, &some)
            .unwrap();
        // Environments 0 and 2 alone, with the same actions.
        let alone = SharedAgent::new(global.clone(), &cfg);
        let mut learner = Learner::new(nets, &alone, &cfg).unwrap();
        act(&mut learner, &[0, 2], &mut ChaCha8Rng::seed_from_u64(1));
        learner.actions = kept_actions;
        let pick = |v: &[f32], w: usize| -> Vec<f32> {
            v.chunks(w)
                .enumerate()
                .filter(|(row, _)| row % 3 != 1)
                .flat_map(|(_, c)| c.to_vec())
                .collect()
        };
        let (obs2, rewards2) = (pick(&obs, od), pick(&rewards, 1));
        let next2: Vec<f32> = [&next[..od], &next[2 * od..]].concat();
        let batch = Batch {
            obs: &obs2,
            rewards: &rewards2,
            next_obs: &next2,
            bootstrap: &[true, true],
            m: 2,
        };
        learner.update(&batch, &cfg, None, &alone).unwrap();
        let (a, b) = (some.get().unwrap(), alone.get().unwrap());
        assert_eq!(a, b);
        assert_ne!(a, global, "the update changed the weights");
    }

    #[test]
    fn backoff_doubles_and_is_capped() {
        let ms = |n| env_backoff(n).as_millis();
        assert_eq!([ms(1), ms(2), ms(3), ms(4)], [100, 200, 400, 800]);
        assert_eq!(env_backoff(7), MAX_ENV_BACKOFF);
        assert_eq!(env_backoff(1000), MAX_ENV_BACKOFF);
    }

    #[test]
    fn a_failure_before_an_episodes_first_update_leaves_the_run_bit_for_bit() {
        // One worker: a failing reset (episode 4) and a step failing inside the first batch
        // (episode 7, step 3 of t_max 5). Had the partial batch been learned from, or the
        // episode not been replayed from its own random streams, the weights would differ.
        let cfg = config(1, 10);
        let (clean, clean_records, none) = run(&cfg, &[], None);
        assert!(none.is_empty());
        let (flaky, flaky_records, failures) = run(&cfg, &[(4, 0), (8, 3)], None);
        let (clean, flaky) = (clean.unwrap(), flaky.unwrap());
        let mut flaky_cmp = flaky.clone();
        flaky_cmp.wall_seconds = clean.wall_seconds;
        assert_eq!(flaky_cmp, clean, "the failures changed what was learned");
        assert_eq!(without_wall(flaky_records), without_wall(clean_records));
        let seen: Vec<_> = failures
            .iter()
            .map(|f| (f.episode, f.steps_discarded, f.consecutive, f.backoff))
            .collect();
        let b = Duration::from_millis(100);
        assert_eq!(seen, [(4, 0, 1, b), (7, 2, 1, b)]);
        assert!(failures[1]
            .error
            .contains("flaky://test: the connection dropped"));
        assert!(failures[1]
            .warning()
            .contains("episode 7 discarded (2 steps)"));
    }

    #[test]
    fn discarded_episodes_are_not_counted_and_training_completes() {
        // A step failing after three updates of episode 3, then a failing reset for episode 4:
        // two failures, never two in a row, so max_env_failures = 2 is not reached.
        for workers in [1, 2] {
            let cfg = config(workers, 2);
            let (clean, ..) = run(&cfg, &[], None);
            let (state, records, failures) = run(&cfg, &[(3, 17), (5, 0)], None);
            let state = state.unwrap();
            // Each worker has its own flaky environment; with two, one of them may finish
            // before it reaches its failing calls.
            assert!(!failures.is_empty() && failures.len() <= 2 * workers);
            assert!(failures.iter().all(|f| f.consecutive == 1));
            if workers == 1 {
                let discarded: Vec<_> = failures.iter().map(|f| f.steps_discarded).collect();
                assert_eq!(discarded, [16, 0]);
            }
            // Every episode booked once, complete; the discarded steps counted nowhere.
            let episodes: Vec<usize> = records.iter().map(|r| r.episode).collect();
            assert_eq!(episodes, (0..12).collect::<Vec<_>>());
            assert!(records.iter().all(|r| r.steps == 20));
            assert_eq!(state.next_episode, 12);
            assert_eq!(state.global_steps, 12 * 20);
            assert_eq!(records.iter().map(|r| r.global_steps).max(), Some(240));
            if workers == 1 {
                // The batches applied before the failure stay applied (documented).
                assert_ne!(state.agents, clean.unwrap().agents);
            }
        }
    }

    #[test]
    fn with_several_envs_per_worker_a_failure_replays_the_episodes_in_play() {
        // Each of the 2 environments has its own flaky copy: a step failing inside episode
        // play and a failing reset. Every episode is still booked once and complete.
        for workers in [1, 2] {
            let cfg = TrainConfig {
                envs_per_worker: 2,
                ..config(workers, 3)
            };
            let (state, records, failures) = run(&cfg, &[(3, 17), (5, 0)], None);
            let state = state.unwrap();
            // With two workers (four environments, about three episodes each) an environment
            // may finish before it reaches its failing calls; with one, both reach them.
            assert!(workers == 2 || failures.len() >= 2, "{}", failures.len());
            let episodes: Vec<usize> = records.iter().map(|r| r.episode).collect();
            assert_eq!(episodes, (0..12).collect::<Vec<_>>());
            assert!(records.iter().all(|r| r.steps == 20));
            assert_eq!((state.next_episode, state.global_steps), (12, 12 * 20));
        }
    }

    #[test]
    fn too_many_failures_in_a_row_stop_with_the_state_to_save() {
        let cfg = config(1, 3);
        let (result, records, failures) = run(&cfg, &[], Some(5));
        let e = result.unwrap_err();
        let text = e.to_string();
        let gave_up = e.downcast::<EnvGaveUp>().unwrap();
        assert_eq!((gave_up.failures, gave_up.worker), (3, 0));
        assert_eq!(gave_up.state.next_episode, 5);
        assert_eq!(gave_up.state.global_steps, 5 * 20);
        assert_eq!(records.len(), 5);
        // Two warnings, then the third failure stops the run.
        let backoffs: Vec<_> = failures.iter().map(|f| f.backoff.as_millis()).collect();
        assert_eq!(backoffs, [100, 200]);
        assert!(
            text.contains("pendulum-v1")
                && text.contains("3 times in a row")
                && text.contains("gone for good")
                && !text.contains('\n'),
            "{text}"
        );
    }

    #[test]
    fn other_environment_errors_still_stop_the_run_at_once() {
        let cfg = config(1, 10);
        let make = |_: &EnvParams| -> Result<Box<dyn Env>, EnvError> {
            Err(EnvError::InvalidState("broken".into()))
        };
        let spec = world::spec(&cfg.env, &cfg.physics).unwrap();
        let (tx, _rx) = mpsc::channel();
        let stop = AtomicBool::new(false);
        let state = super::super::initial_state(&cfg, &spec);
        let e = train_with(&cfg, state, &stop, tx, &make).unwrap_err();
        assert!(e.to_string().contains("broken"), "{e}");
        assert!(e.downcast_ref::<EnvGaveUp>().is_none());
    }
}
