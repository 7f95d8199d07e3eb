//! `ara3c reproduce`: the paper's experiments in one command, with several seeds and confidence
//! intervals — training curves (figure 2a), return under a growing adversary (2b), under added
//! end mass (5), recovery after an impact (7), an episode trace (8), plus the best-response
//! attack the paper could not run — written as PNG figures, CSV data and `REPORT.md`.
//!
//! Every stage's output is a file; a stage whose file exists is skipped, and unfinished training
//! runs resume from their checkpoints, so an interrupted reproduction continues where it stopped.
//!
//! Stages, in order, each in its own file: `training` (runs, figure 2a), `sweeps` (clean task,
//! figures 2b and 5), `attacks` (best response), `impact` (figures 7 and 8); `claims` holds the
//! statistics of the verdicts. `reproduce --rig` is its own stage (`rig`): the sim-to-real
//! experiment on the rig model. They share a [`Ctx`]: the settings, the base config, the report
//! being written and the claims collected.

mod attacks;
mod claims;
mod impact;
pub mod rig;
pub mod study;
mod sweeps;
mod training;

pub use rig::{rig_stage, RigMethod, RigSettings, RIG_METHODS};
pub use study::{study, Method, StudySettings, METHODS};

pub use claims::{difference, paired_difference, Difference};

use crate::config::{Algo, TrainConfig};
use crate::env::perturb::Impact;
use crate::experiments::attack::{self, AttackReport, AttackSettings};
use crate::experiments::eval::{self, EvalSettings, Opponent};
use crate::experiments::figures;
use crate::experiments::plot::{self, Chart};
use crate::experiments::recover;
use crate::experiments::sweep::{self, Entry, GroupPoint, SweepSpec};
use crate::run::policy::{self, write_atomic, Actor};
use crate::run::{self, RunOptions, Summary, SUMMARY_FILE};
use crate::stats::{unique_in_order, Stats};
use crate::world;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
/// What to reproduce and how thoroughly.
#[derive(Clone, Debug)]
pub struct ReproduceSettings {
    pub out: PathBuf,
    pub seeds: usize,
    /// Training episodes per run.
    pub episodes: usize,
    /// Evaluation episodes per point.
    pub eval_episodes: usize,
    /// Training episodes of each best-response attacker.
    pub attack_episodes: usize,
    /// Training settings shared by both algorithms (`algo`, `seed` and `episodes` are set per
    /// run); [`paper_config`] by default.
    pub training: TrainConfig,
    pub quiet: bool,
}

impl ReproduceSettings {
    /// The full reproduction.
    pub fn full(out: PathBuf, seeds: usize) -> Self {
        ReproduceSettings {
            out,
            seeds,
            episodes: TrainConfig::default().episodes,
            eval_episodes: 100,
            attack_episodes: 3000,
            training: paper_config(Algo::ArA3c, 0, TrainConfig::default().episodes),
            quiet: false,
        }
    }

    /// A reduced run for CI: same stages, fewer episodes.
    pub fn quick(out: PathBuf, seeds: usize) -> Self {
        ReproduceSettings {
            episodes: 3000,
            eval_episodes: 30,
            attack_episodes: 1000,
            ..Self::full(out, seeds)
        }
    }
}

const ALGOS: [Algo; 2] = [Algo::A3c, Algo::ArA3c];
/// Difficulty of the adversary during AR-A3C training and of the attacks [code: last D 0.2].
const DIFFICULTY: f64 = 0.2;
/// The impact of figure 7: twice the actuator's limit for half a second, once balanced.
const IMPACT: Impact = Impact::torque(4.0, 300, 10);

/// The paper's simulation settings: gym's Pendulum-v0, the original code's hyperparameters.
pub fn paper_config(algo: Algo, seed: u64, episodes: usize) -> TrainConfig {
    TrainConfig {
        algo,
        seed,
        episodes,
        env: "pendulum-v0".into(),
        difficulty: DIFFICULTY,
        // The original code's constant learning rates.
        lr_schedule: crate::config::LrSchedule::Constant,
        ..TrainConfig::default()
    }
}

fn say(s: &ReproduceSettings, msg: &str) {
    if !s.quiet {
        eprintln!("{msg}");
    }
}

/// The config of one training run of the reproduction.
fn run_config(s: &ReproduceSettings, algo: Algo, seed: usize) -> TrainConfig {
    TrainConfig {
        algo,
        seed: seed as u64,
        episodes: s.episodes,
        ..s.training.clone()
    }
}

fn run_dir(s: &ReproduceSettings, algo: Algo, seed: usize) -> PathBuf {
    s.out.join("runs").join(format!("{algo}-seed{seed}"))
}

/// A cached result with everything it was computed from.
#[derive(Serialize, Deserialize)]
struct CacheEntry<T> {
    key: serde_json::Value,
    value: T,
}

/// Reads a cached JSON result computed from `key`, or computes and stores it. A result computed
/// from anything else (other evaluation episodes or seeds, other attacker episodes, retrained
/// policies, other settings) is recomputed: `key` must hold everything the result depends on.
fn cached<T: Serialize + for<'de> Deserialize<'de>>(
    s: &ReproduceSettings,
    path: &Path,
    key: serde_json::Value,
    compute: impl FnOnce() -> Result<T>,
) -> Result<T> {
    cached_json(s.quiet, path, key, compute)
}

/// [`cached`] for any caller (the robustness card and study): `quiet` silences the note that
/// a stale result is recomputed.
pub(crate) fn cached_json<T: Serialize + for<'de> Deserialize<'de>>(
    quiet: bool,
    path: &Path,
    key: serde_json::Value,
    compute: impl FnOnce() -> Result<T>,
) -> Result<T> {
    if let Ok(text) = std::fs::read_to_string(path) {
        match serde_json::from_str::<CacheEntry<T>>(&text) {
            Ok(entry) if entry.key == key => return Ok(entry.value),
            _ if !quiet => eprintln!(
                "  {} was computed with other settings or policies: recomputing",
                path.display()
            ),
            _ => {}
        }
    }
    let value = compute()?;
    let entry = CacheEntry { key, value };
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    write_atomic(path, serde_json::to_string_pretty(&entry)?.as_bytes())?;
    Ok(entry.value)
}

/// A digest of a run's policy file: cached results name the exact policies they measured.
pub(crate) fn fingerprint(dir: &Path) -> Result<String> {
    let path = dir.join(policy::POLICY_FILE);
    let bytes = std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(policy::sha256_hex(&bytes))
}

/// The fingerprints of every run of the reproduction, in order.
fn all_fingerprints(s: &ReproduceSettings) -> Result<Vec<String>> {
    let mut out = vec![];
    for algo in ALGOS {
        for seed in 0..s.seeds {
            out.push(fingerprint(&run_dir(s, algo, seed))?);
        }
    }
    Ok(out)
}

/// Seed of every evaluation in the report (clean, sweeps, attacks, recovery): the same initial
/// states everywhere, so the sections' numbers agree with each other.
const EVAL_SEED: u64 = 1_000;

fn settings_for(cfg: &TrainConfig, episodes: usize, difficulty: f64) -> EvalSettings {
    EvalSettings {
        env: cfg.env.clone(),
        physics: cfg.physics.clone(),
        perturb: cfg.perturb.clone(),
        difficulty,
        episodes,
        seed: EVAL_SEED,
        stochastic: false,
    }
}

/// A section the environment cannot support, said in the report instead of failing the rest.
fn skipped(report: &mut String, title: &str, why: &str) {
    let _ = writeln!(report, "## {title}\n\nSkipped: {why}.\n");
}

/// `mean [lo, hi]` across seeds, or the mean alone when one seed gives no interval.
fn mean_with_ci(st: &Stats, digits: usize) -> String {
    if st.n >= claims::MIN_SEEDS {
        format!(
            "{:.d$} [{:.d$}, {:.d$}]",
            st.mean,
            st.ci95_low,
            st.ci95_high,
            d = digits
        )
    } else {
        format!("{:.d$} (1 seed: no interval)", st.mean, d = digits)
    }
}

fn load(dir: &Path) -> Result<policy::PolicyFile> {
    policy::load_policy(dir)
}

/// One claim of the paper: what it says, the measured difference, the verdict.
struct Claim {
    text: String,
    diff: Difference,
    verdict: String,
    higher_is_better: bool,
}

impl Claim {
    fn new(text: impl Into<String>, diff: Difference, higher_is_better: bool) -> Self {
        Claim {
            text: text.into(),
            verdict: claims::verdict(&diff, higher_is_better),
            diff,
            higher_is_better,
        }
    }
}

/// What the stages share.
struct Ctx<'a> {
    s: &'a ReproduceSettings,
    /// The AR-A3C config of seed 0: the settings every run shares.
    base: TrainConfig,
    stop: &'a AtomicBool,
    report: String,
    claims: Vec<Claim>,
}

const STAGES: usize = 8;

/// Runs the whole reproduction into `s.out`; returns the report's path.
pub fn reproduce(s: &ReproduceSettings, stop: &AtomicBool) -> Result<PathBuf> {
    if s.seeds == 0 {
        bail!("--seeds must be at least 1");
    }
    std::fs::create_dir_all(&s.out)
        .with_context(|| format!("cannot create {}", s.out.display()))?;
    let base = run_config(s, Algo::ArA3c, 0);
    let mut c = Ctx {
        s,
        stop,
        report: header(s, &base),
        base,
        claims: vec![],
    };
    training::training(&mut c)?;
    training::curves(&mut c)?;
    sweeps::clean(&mut c)?;
    sweeps::growing_adversary(&mut c)?;
    sweeps::end_mass(&mut c)?;
    attacks::best_response(&mut c)?;
    impact::recovery(&mut c)?;
    impact::trace(&mut c)?;
    claims::write_claims(&mut c.report, &c.claims);
    let path = s.out.join("REPORT.md");
    write_atomic(&path, c.report.as_bytes())?;
    Ok(path)
}

/// The report's opening paragraph: every setting the numbers depend on.
fn header(s: &ReproduceSettings, base: &TrainConfig) -> String {
    let mut report = String::new();
    let intervals = if s.seeds >= claims::MIN_SEEDS {
        "Intervals are 95% t-intervals across seeds (the seeds' means)."
    } else {
        "With one seed per algorithm there are no intervals across seeds and no verdicts: \
         an algorithm cannot be told from its seed."
    };
    let _ = writeln!(
        report,
        "# AR-A3C reproduction\n\nara3c {}; {} seeds per algorithm; {} training episodes per run on `{}` \
         with γ = {}, actor lr {}, critic lr {}, t_max = {}, β = {}, {} workers; AR-A3C trained at D = {} \
         ({} schedule, {} curriculum from {}), actuator {}; {} evaluation episodes per point, \
         deterministic protagonist. Attacks and traces use D = {DIFFICULTY}. {intervals} \
         Each run's full config is in runs/*/config.toml.\n",
        env!("CARGO_PKG_VERSION"),
        s.seeds,
        s.episodes,
        base.env,
        base.gamma,
        base.actor_lr,
        base.critic_lr,
        base.t_max,
        base.entropy_beta,
        base.workers,
        base.difficulty,
        base.schedule,
        base.curriculum,
        base.difficulty_start,
        base.physics
            .get("actuator")
            .and_then(|v| v.as_str())
            .unwrap_or("single-actuator"),
        s.eval_episodes
    );
    report
}
