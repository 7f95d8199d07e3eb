//! Evaluation during training (`eval_every`) and the best policy so far (`best.safetensors`).
//!
//! Why: A3C passes through good policies and leaves them; which one a run ends on depends on
//! thread timing. Stable-Baselines3 users keep the best evaluation (`EvalCallback`'s
//! `best_model`); so does a run here.
//!
//! - The workers send a [`PolicySnapshot`] (weights only, taken at the watermark like a
//!   checkpoint) every `eval_every` episodes and go straight back to training. The run loop's
//!   thread, which only writes files otherwise, plays it: the workers never wait for it, since
//!   they send into an unbounded channel.
//! - Evaluations are deterministic (the mean action) and use their own seed stream
//!   ([`eval_seed`]): never a training episode's stream, nor an `ara3c eval --seed S`'s for
//!   S < 2^48, so the states that select the best policy are not those it is tested on. Every
//!   evaluation starts from the same initial states, so they compare snapshots, not draws. They
//!   touch no training randomness, so one-worker training is bit for bit the same with them on.
//! - `select_on` says which evaluation picks the best: the clean return, or the return under a
//!   named disturbance (the run's own adversary, or random torques, at the run's D). The clean
//!   evaluation is recorded beside it either way.
//! - `best.safetensors` records in its metadata the episode and score that chose it; a resumed
//!   run reads them back and only replaces it with a strictly better evaluation.

use crate::algo::agents::{ADVERSARY, PROTAGONIST};
use crate::algo::PolicySnapshot;
use crate::config::{SelectOn, TrainConfig};
use crate::rollout::{evaluate, EvalSettings, Opponent};
use crate::run::policy::{self, Actor, StoredAgent, BEST_FILE};
use anyhow::{anyhow, Context, Result};
use serde::Serialize;
use std::path::{Path, PathBuf};

pub const EVALS_FILE: &str = "evals.csv";

/// Mixed into the run's seed for the evaluations' initial states: the high bits keep them apart
/// from the training episodes' streams (another key) and from `ara3c eval --seed S`, S < 2^48.
const EVAL_SEED_SALT: u64 = 0xE7A1_0000_0000_0000;

/// The seed of the evaluations during a run of `cfg` (as `EvalSettings::seed`).
pub fn eval_seed(cfg: &TrainConfig) -> u64 {
    cfg.seed ^ EVAL_SEED_SALT
}

/// What one evaluation during training found.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EvalRecord {
    /// Episodes finished when the snapshot was taken (the watermark).
    pub episode: usize,
    pub global_steps: u64,
    pub wall_seconds: f64,
    /// The evaluation that selects (`clean`, `adversary`, `random`) and its D.
    pub select_on: String,
    pub difficulty: f64,
    /// Mean and standard deviation of the selecting evaluation's returns; the mean is the score.
    pub mean: f64,
    pub std: f64,
    /// The clean evaluation (equal to `mean`, `std` when selecting on it).
    pub clean_mean: f64,
    pub clean_std: f64,
    /// This evaluation is the best so far: `best.safetensors` now holds its policy.
    pub is_best: bool,
    /// The best so far, this one included.
    pub best_episode: usize,
    pub best_score: f64,
}

/// The best evaluation so far.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Best {
    pub episode: usize,
    pub score: f64,
}

/// Plays the snapshots and keeps the best one on disk.
pub struct Evaluator {
    cfg: TrainConfig,
    best_path: PathBuf,
    pub best: Option<Best>,
}

fn settings(cfg: &TrainConfig, difficulty: f64) -> EvalSettings {
    EvalSettings {
        env: cfg.env.clone(),
        physics: cfg.physics.clone(),
        perturb: cfg.perturb.clone(),
        difficulty,
        episodes: cfg.eval_episodes,
        seed: eval_seed(cfg),
        stochastic: false,
    }
}

/// The agent `name` of a snapshot, ready to act on `cfg`'s task (the protagonist on its
/// action box).
fn actor_of(snap: &PolicySnapshot, name: &str, cfg: &TrainConfig) -> Result<Actor> {
    let (_, nets, params) = snap
        .agents
        .iter()
        .find(|(n, _, _)| *n == name)
        .ok_or_else(|| anyhow!("the training state has no {name} to evaluate"))?;
    Ok(Actor::new(StoredAgent {
        nets: nets.clone(),
        params: params.clone(),
        // The evaluation environment stacks observations as training did.
        obs_history: cfg.obs_history,
        action: match name {
            PROTAGONIST => crate::world::spec(&cfg.env, &cfg.physics)?
                .action
                .rescaling(),
            _ => None,
        },
    }))
}

impl Evaluator {
    /// The evaluator of a run in `dir`; on resume it reads the best so far from
    /// `best.safetensors`, so that the resumed run compares against it.
    pub fn new(cfg: &TrainConfig, dir: &Path, resume: bool) -> Result<Self> {
        let best_path = dir.join(BEST_FILE);
        let best = if resume && best_path.exists() {
            Some(read_best(&best_path)?)
        } else {
            None
        };
        Ok(Evaluator {
            cfg: cfg.clone(),
            best_path,
            best,
        })
    }

    /// Evaluates `snap`; writes `best.safetensors` (atomically) when it beats the best so far.
    pub fn evaluate(&mut self, snap: &PolicySnapshot) -> Result<EvalRecord> {
        let cfg = &self.cfg;
        let mut protagonist = actor_of(snap, PROTAGONIST, cfg)?;
        let clean = evaluate(&mut protagonist, &mut Opponent::None, &settings(cfg, 0.0))?.stats;
        let (selected, difficulty) = match cfg.select_on {
            SelectOn::Clean => (clean, 0.0),
            SelectOn::Adversary => {
                let mut opp = Opponent::Trained(Box::new(actor_of(snap, ADVERSARY, cfg)?));
                let s = settings(cfg, cfg.difficulty);
                (
                    evaluate(&mut protagonist, &mut opp, &s)?.stats,
                    cfg.difficulty,
                )
            }
            SelectOn::Random => {
                let s = settings(cfg, cfg.difficulty);
                let stats = evaluate(&mut protagonist, &mut Opponent::Random, &s)?.stats;
                (stats, cfg.difficulty)
            }
        };
        let score = selected.mean;
        let is_best = match self.best {
            Some(b) => score > b.score,
            None => true,
        };
        if is_best {
            let best = Best {
                episode: snap.episode,
                score,
            };
            let agents: Vec<_> = snap.agents.iter().map(|(n, a, p)| (*n, a, p)).collect();
            let meta = [
                ("best_episode", best.episode.to_string()),
                ("best_score", format!("{score:?}")),
                ("select_on", cfg.select_on.to_string()),
                ("eval_episodes", cfg.eval_episodes.to_string()),
                ("eval_seed", eval_seed(cfg).to_string()),
            ]
            .map(|(k, v)| (k.to_string(), v));
            policy::save_policy_with(&self.best_path, &agents, cfg, &meta)?;
            self.best = Some(best);
        }
        let best = self.best.expect("set above when none");
        Ok(EvalRecord {
            episode: snap.episode,
            global_steps: snap.global_steps,
            wall_seconds: snap.wall_seconds,
            select_on: cfg.select_on.to_string(),
            difficulty,
            mean: selected.mean,
            std: selected.std,
            clean_mean: clean.mean,
            clean_std: clean.std,
            is_best,
            best_episode: best.episode,
            best_score: best.score,
        })
    }
}

/// The episode and score recorded in a `best.safetensors`.
pub fn read_best(path: &Path) -> Result<Best> {
    let file = policy::load_policy(path)?;
    let get = |k: &str| {
        file.metadata
            .get(k)
            .ok_or_else(|| anyhow!("metadata `{k}` is missing"))
    };
    let parse = || -> Result<Best> {
        Ok(Best {
            episode: get("best_episode")?
                .parse()
                .map_err(|_| anyhow!("metadata `best_episode` is not a count"))?,
            score: get("best_score")?
                .parse::<f64>()
                .ok()
                .filter(|s| s.is_finite())
                .ok_or_else(|| anyhow!("metadata `best_score` is not a finite number"))?,
        })
    };
    parse().with_context(|| format!("{} does not say which evaluation chose it", path.display()))
}
