//! Learning algorithms: the agents they train and the loop that trains them.
//!
//! This module is the one place that decides which algorithm trains: [`initial_state`] and
//! [`train`] dispatch on `cfg.algo`. Everything above it (the run directory, `attack`, `bench`)
//! calls only these, and sees an algorithm only through what it produces: [`Event`]s while it
//! trains, and a [`TrainState`] of named agents, which the checkpoint and the policy file store
//! without knowing the algorithm.
//!
//! Adding an algorithm: a `config::Algo` variant, one module here that provides
//! `initial_state(cfg, spec) -> TrainState` and `train(cfg, state, stop, events)`, and one arm in
//! each match below. What does not depend on the learner is there to reuse: the ledger
//! (`ledger`), the episode slots and their setup (`slots`), the disturbers (`disturb`), the
//! failure handling (`failure`) and the shared global network (`global`). A3C is not an
//! algorithm of its own: it is AR-A3C with the adversary absent; `a3c` is the learner (the
//! n-step actor-critic update) both use.

mod a3c;
pub mod agents;
pub mod ar_a3c;
pub mod disturb;
mod failure;
mod global;
mod ledger;
pub mod ppo;
pub mod schedule;
mod slots;

pub use failure::{env_backoff, EnvFailure, EnvGaveUp, MAX_ENV_BACKOFF};

use crate::config::{Algo, TrainConfig};
use crate::env::EnvSpec;
use crate::nn::norm::RunningMeanStd;
use crate::world;
use agents::{Agent, AgentNets, AgentParams};
use anyhow::{anyhow, Result};
use std::sync::atomic::AtomicBool;
use std::sync::mpsc::Sender;
use std::sync::{Mutex, MutexGuard};
use std::time::Instant;

/// Everything needed to continue training: the agents' global networks and the run's counters.
/// This is what a checkpoint holds; random streams need no state because they are derived from
/// (seed, episode).
#[derive(Clone, Debug, PartialEq)]
pub struct TrainState {
    /// The agents being trained, in the algorithm's fixed order, each name once.
    pub agents: Vec<Agent>,
    /// Every episode below this index is finished.
    pub next_episode: usize,
    /// Environment steps of the finished episodes.
    pub global_steps: u64,
    /// Moving average of the protagonist's return, as the original code kept it
    /// (0.9·previous + 0.1·return).
    pub moving_average: Option<f64>,
    /// The adaptive curriculum's current D (the next episode's), `None` under any other
    /// curriculum (where D is a function of the episode).
    pub difficulty: Option<f64>,
    /// Wall seconds spent training, over all sessions of the run.
    pub wall_seconds: f64,
    /// The planned adversary's current plan, as the block of episodes it was made for and the
    /// protagonist's weights it was planned against (`None`: no plan yet, or no planned
    /// adversary). A plan is a pure function of those weights, so a resume re-plans from them
    /// and plays the same pushes as the run that never stopped.
    pub plan: Option<(usize, AgentParams)>,
    /// PPO's reward scaler: the running statistics of the discounted return (`None`: no
    /// reward normalisation). Each environment's running return restarts at 0 on a resume.
    pub reward_stats: Option<RunningMeanStd>,
}

impl TrainState {
    /// The agent called `name`, if this state has one.
    pub fn agent(&self, name: &str) -> Option<&Agent> {
        self.agents.iter().find(|a| a.name == name)
    }

    pub fn agent_mut(&mut self, name: &str) -> Option<&mut Agent> {
        self.agents.iter_mut().find(|a| a.name == name)
    }

    /// The agents' names, comma-separated (how a checkpoint records them).
    pub fn agent_names(&self) -> String {
        let names: Vec<&str> = self.agents.iter().map(|a| a.name).collect();
        names.join(",")
    }
}

/// What one finished episode reports.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeRecord {
    pub episode: usize,
    /// Environment steps of all finished episodes, this one included.
    pub global_steps: u64,
    pub wall_seconds: f64,
    pub worker: usize,
    pub steps: usize,
    /// Sum of the environment's raw rewards.
    pub protagonist_return: f64,
    /// Sum of the adversary's raw rewards (−r), when an adversary plays.
    pub adversary_return: Option<f64>,
    pub moving_average: f64,
    pub difficulty: f64,
    /// What the protagonist's updates of this episode measured (None when it did not learn:
    /// frozen, or not its turn on the alternating schedule).
    pub protagonist_learning: Option<LearnStats>,
    /// The same for the adversary that played (the drawn member of a population).
    pub adversary_learning: Option<LearnStats>,
}

/// Means over one agent's updates (batches of up to `t_max` steps) in one episode: what
/// TensorBoard shows as the losses and the entropy. Measuring them changes nothing in training:
/// they are the values the update computes anyway.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LearnStats {
    /// The actor's loss −(log π(a|s)·A + β·H), mean over the batch's samples.
    pub actor_loss: f64,
    /// The critic's squared error (R − V(s))², in the learning reward's units (scaled by
    /// `reward_offset` / `reward_scale`).
    pub critic_loss: f64,
    /// The policy's entropy, summed over action dimensions.
    pub entropy: f64,
    /// Updates the means are over.
    pub updates: usize,
}

impl LearnStats {
    /// Adds one update's values (as sums; [`LearnStats::mean`] divides).
    pub fn add(&mut self, actor_loss: f64, critic_loss: f64, entropy: f64) {
        self.actor_loss += actor_loss;
        self.critic_loss += critic_loss;
        self.entropy += entropy;
        self.updates += 1;
    }

    /// The means of the sums added, or None when nothing was.
    pub fn mean(self) -> Option<LearnStats> {
        let n = self.updates as f64;
        (self.updates > 0).then(|| LearnStats {
            actor_loss: self.actor_loss / n,
            critic_loss: self.critic_loss / n,
            entropy: self.entropy / n,
            updates: self.updates,
        })
    }
}

/// A fresh run's state: the protagonist and the config's adversaries (`adversary`,
/// `adversary1`, …), in that order, each agent's global network made by `global`; the counters
/// at zero. What every algorithm's `initial_state` shares.
pub(crate) fn fresh_state(
    cfg: &TrainConfig,
    spec: &EnvSpec,
    mut global: impl FnMut(&AgentNets) -> agents::GlobalAgent,
    reward_stats: Option<RunningMeanStd>,
) -> TrainState {
    let mut agent = |name, nets: AgentNets| Agent {
        name,
        global: global(&nets),
        nets,
    };
    let mut agents = vec![agent(
        agents::PROTAGONIST,
        AgentNets::protagonist(cfg, spec),
    )];
    for i in 0..disturb::population(cfg) {
        agents.push(agent(
            disturb::adversary_name(i),
            AgentNets::adversary(cfg, spec),
        ));
    }
    TrainState {
        agents,
        next_episode: 0,
        global_steps: 0,
        moving_average: None,
        difficulty: schedule::is_adaptive(cfg).then_some(cfg.difficulty_start),
        wall_seconds: 0.0,
        plan: None,
        reward_stats,
    }
}

/// The agents' weights at one moment of training, without optimiser state: what an evaluation
/// during training plays. Taken at the watermark like a checkpoint, so that the worker goes
/// straight back to training and the evaluation runs elsewhere (the run loop's thread).
#[derive(Clone, Debug, PartialEq)]
pub struct PolicySnapshot {
    /// Every episode below this index was finished when the snapshot was taken.
    pub episode: usize,
    /// Environment steps of those episodes.
    pub global_steps: u64,
    pub wall_seconds: f64,
    /// Every agent of the state, in its order: (name, networks, weights).
    pub agents: Vec<(&'static str, AgentNets, AgentParams)>,
}

/// Messages from the workers to whoever runs the training (the run directory, the progress bar).
#[derive(Debug)]
pub enum Event {
    Episode(EpisodeRecord),
    /// A consistent snapshot to write as a checkpoint.
    Checkpoint(Box<TrainState>),
    /// The policy to evaluate, every `eval_every` episodes (sent before a checkpoint due at
    /// the same watermark).
    Eval(Box<PolicySnapshot>),
    /// A worker's environment failed with [`crate::env::EnvError::Connection`]; its episode was discarded
    /// and the worker reconnects after a backoff.
    EnvFailure(EnvFailure),
}

/// A fresh run of `cfg.algo`: the agents it trains, with their initial weights.
pub fn initial_state(cfg: &TrainConfig, spec: &EnvSpec) -> TrainState {
    match cfg.algo {
        Algo::ArA3c | Algo::A3c => ar_a3c::initial_state(cfg, spec),
        Algo::Ppo => ppo::initial_state(cfg, spec),
    }
}

/// Trains `cfg.algo` from `state` until `cfg.episodes` episodes are finished or `stop` is set.
/// Episode records and checkpoint snapshots go to `events` as they happen; the returned state is
/// the one to save once training has stopped.
pub fn train(
    cfg: &TrainConfig,
    state: TrainState,
    stop: &AtomicBool,
    events: Sender<Event>,
) -> Result<TrainState> {
    match cfg.algo {
        Algo::ArA3c | Algo::A3c => ar_a3c::train(cfg, state, stop, events),
        Algo::Ppo => ppo::train(cfg, state, stop, events),
    }
}

/// The algorithm's own values of shared config fields, applied where a run does not set them
/// (`run::presets`): empty for A3C, whose values are the config's defaults.
pub fn algorithm_defaults(algo: Algo) -> toml::Table {
    match algo {
        Algo::ArA3c | Algo::A3c => toml::Table::new(),
        Algo::Ppo => ppo::DEFAULTS.parse().expect("PPO's defaults are TOML"),
    }
}

/// Throughput of one training run without any run-directory I/O: (environment steps,
/// seconds). What `ara3c bench` repeats.
pub fn measure_throughput(cfg: &TrainConfig) -> Result<(u64, f64)> {
    cfg.validate()?;
    let spec = world::spec(&cfg.env, &cfg.physics)?;
    let (tx, rx) = std::sync::mpsc::channel();
    // Drain the events as the run directory's writer would, so the workers never block.
    let drain = std::thread::spawn(move || rx.into_iter().count());
    let start = Instant::now();
    let state = train(cfg, initial_state(cfg, &spec), &AtomicBool::new(false), tx)?;
    let secs = start.elapsed().as_secs_f64();
    joined(drain.join(), "the event drain")?;
    Ok((state.global_steps, secs))
}

/// The error of a thread that panicked. A panicking worker poisons the locks it held and fails
/// its join; every place that notices says so in these words, and the run stops with an error
/// instead of a second panic.
pub(crate) fn panicked(who: &str) -> anyhow::Error {
    anyhow!("{who} thread panicked")
}

/// Locks a mutex the workers share; a poisoned one means a worker panicked.
#[inline]
pub(crate) fn lock<T>(m: &Mutex<T>) -> Result<MutexGuard<'_, T>> {
    m.lock().map_err(|_| panicked("a worker"))
}

/// The value of a joined thread, or the error that it panicked.
pub(crate) fn joined<T>(r: std::thread::Result<T>, who: &str) -> Result<T> {
    r.map_err(|_| panicked(who))
}
