//! A training run on disk: the run directory, progress output, checkpoints, resume.
//!
//! Run directory:
//! - `config.toml`: the resolved configuration (seed included), headed by the ara3c version;
//! - `progress.csv`: one row per finished episode;
//! - `checkpoint.safetensors`: written atomically every `checkpoint_every` episodes, on Ctrl-C /
//!   SIGTERM and at the end; `--resume DIR` continues from it;
//! - `policy.safetensors`: the trained protagonist and adversary;
//! - with `eval_every`: `evals.csv` (one row per evaluation during training) and
//!   `best.safetensors` (the policy of the best evaluation so far, see [`evaluation`]);
//! - `summary.json`: what the run achieved.
//!
//! With `tensorboard = DIR` the same curves (and the losses) also go to TensorBoard event files
//! in DIR ([`tensorboard`]).

pub mod evaluation;
pub mod finetune;
pub mod observer;
pub mod onnx;
pub mod policy;
pub mod presets;
pub mod tensorboard;

use crate::algo::{self, joined, EpisodeRecord, Event, TrainState};
use crate::config::{check_resume_compatible, TrainConfig};
use crate::run::evaluation::{Evaluator, EVALS_FILE};
use crate::run::observer::{
    EvalsCsv, JsonLines, ProgressBarView, ProgressCsv, RunObserver, Warnings,
};
use crate::run::policy::{write_atomic, CHECKPOINT_FILE, POLICY_FILE};
use crate::run::tensorboard::TensorBoard;
use crate::world;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::Instant;

pub const CONFIG_FILE: &str = "config.toml";
pub const PROGRESS_FILE: &str = "progress.csv";
pub const SUMMARY_FILE: &str = "summary.json";

/// How to run: where, and what to show.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    pub out: PathBuf,
    /// Continue the run in `out` from its checkpoint.
    pub resume: bool,
    /// No progress bar.
    pub quiet: bool,
    /// One JSON object per finished episode on standard output.
    pub log_json: bool,
}

impl Summary {
    /// "812 of its 20000 episodes" or "40960 of its 100000 steps".
    pub fn progress(&self) -> String {
        match self.steps_planned {
            Some(s) => format!("{} of its {s} steps", self.global_steps),
            None => format!(
                "{} of its {} episodes",
                self.episodes_finished, self.episodes_planned
            ),
        }
    }
}

/// `summary.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub ara3c_version: String,
    pub algo: String,
    pub env: String,
    pub seed: u64,
    pub workers: usize,
    pub episodes_finished: usize,
    pub episodes_planned: usize,
    /// The steps budget when the run trains by steps (PPO; `--steps`), else None.
    #[serde(default)]
    pub steps_planned: Option<u64>,
    pub global_steps: u64,
    pub wall_seconds: f64,
    /// Environment steps per second of this session's training.
    pub steps_per_second: f64,
    pub final_moving_average: Option<f64>,
    /// Mean protagonist return (stochastic, as trained) over the last 100 episodes.
    pub last_100_mean_return: Option<f64>,
    pub interrupted: bool,
    /// The run was already finished (a resume with no episodes left): nothing was trained and
    /// no file was rewritten.
    #[serde(skip)]
    pub nothing_to_do: bool,
    /// The episode (watermark) of the best evaluation during training, whose policy is
    /// `best.safetensors`; none without `eval_every`.
    #[serde(default)]
    pub best_episode: Option<usize>,
    /// Its score: the mean return of the `select_on` evaluation.
    #[serde(default)]
    pub best_score: Option<f64>,
    /// Episodes of this session discarded because the environment failed (a lost connection):
    /// none of them is in `episodes_finished`, `global_steps` or the returns.
    #[serde(default)]
    pub discarded_episodes: usize,
}

/// Reads the resolved config of a run directory.
pub fn read_run_config(dir: &Path) -> Result<TrainConfig> {
    let path = dir.join(CONFIG_FILE);
    if !path.exists() {
        bail!(
            "{} is not a run directory (no {CONFIG_FILE})",
            dir.display()
        );
    }
    let cfg = TrainConfig::from_toml_file(&path)?;
    cfg.validate()
        .with_context(|| format!("config {}", path.display()))?;
    Ok(cfg)
}

fn config_text(cfg: &TrainConfig) -> String {
    format!(
        "# ara3c {} - resolved configuration of this run (seed = {})\n{}",
        env!("CARGO_PKG_VERSION"),
        cfg.seed,
        cfg.to_toml()
    )
}

/// Trains as `cfg` says into `opts.out` (or resumes it), until done or `stop` is set.
pub fn train_run(cfg: TrainConfig, opts: &RunOptions, stop: &AtomicBool) -> Result<Summary> {
    train_run_from(cfg, opts, stop, None)
}

/// [`train_run`] starting a new run from a given state instead of fresh weights (the attack
/// starts from a trained protagonist). Ignored when resuming.
pub fn train_run_from(
    cfg: TrainConfig,
    opts: &RunOptions,
    stop: &AtomicBool,
    initial: Option<TrainState>,
) -> Result<Summary> {
    train_run_with(cfg, opts, stop, initial, Vec::new())
}

/// [`train_run_from`] with more observers, told after the run's own (`progress.csv`, then the
/// progress bar unless quiet, then `--log-json`).
pub fn train_run_with(
    cfg: TrainConfig,
    opts: &RunOptions,
    stop: &AtomicBool,
    initial: Option<TrainState>,
    extra: Vec<Box<dyn RunObserver>>,
) -> Result<Summary> {
    train_run_announced(cfg, opts, stop, initial, extra, |_| {})
}

/// [`train_run_with`] that calls `announce` once the run directory is open and training is
/// about to start: after every refusal (a directory that holds another run, a resume with
/// changed settings, a corrupt checkpoint), and not at all when a finished run has nothing to
/// do. `ara3c train` prints its start line there, so a refused command prints only its error.
pub fn train_run_announced(
    cfg: TrainConfig,
    opts: &RunOptions,
    stop: &AtomicBool,
    initial: Option<TrainState>,
    extra: Vec<Box<dyn RunObserver>>,
    announce: impl FnOnce(&TrainConfig),
) -> Result<Summary> {
    let (mut run, state, csv, evals) = open(cfg, opts, initial)?;
    if opts.resume && run.cfg.finished(state.next_episode, state.global_steps) {
        // Finished: if its policy and summary were written, a resume is a no-op that says so
        // (rewriting them would report 0 steps/s); if the run died while finalising, finish it.
        let summary = std::fs::read_to_string(run.dir.join(SUMMARY_FILE))
            .ok()
            .and_then(|t| serde_json::from_str::<Summary>(&t).ok());
        if let (Some(mut s), true) = (summary, run.dir.join(POLICY_FILE).exists()) {
            s.nothing_to_do = true;
            return Ok(s);
        }
        // An unfinished run whose checkpoint is already past the episodes asked for: finishing
        // it there would report a run of fewer episodes than it trained.
        if run.cfg.steps_budget().is_none() && state.next_episode > run.cfg.episodes {
            anyhow::bail!(
                "{}'s checkpoint is at episode {}, past --episodes {}: resume with --episodes {} \
                 or more (or without --episodes, to finish the run as configured)",
                run.dir.display(),
                state.next_episode,
                run.cfg.episodes,
                state.next_episode
            );
        }
    }
    announce(&run.cfg);
    let mut observers: Vec<Box<dyn RunObserver>> = vec![Box::new(csv)];
    if let Some(evals) = evals {
        observers.push(Box::new(evals));
    }
    if opts.quiet {
        observers.push(Box::new(Warnings));
    } else {
        observers.push(Box::new(ProgressBarView::new()));
    }
    if opts.log_json {
        observers.push(Box::new(JsonLines));
    }
    if !run.cfg.tensorboard.is_empty() {
        observers.push(Box::new(TensorBoard::new(&run.cfg.tensorboard)));
    }
    observers.extend(extra);
    let started = Instant::now();
    let start_steps = state.global_steps;
    let driven = drive(&mut run, state, stop, &mut observers)?;
    let summary = finalise(&run, &driven, started, start_steps, &mut observers)?;
    match driven.gave_up {
        // Everything learned is saved; the run is an error all the same.
        Some(e) => bail!(
            "{e}; the run is saved: continue it with `ara3c train --resume {}` once the environment is back",
            run.dir.display()
        ),
        None => Ok(summary),
    }
}

/// An open run directory and the config it trains.
struct OpenRun {
    cfg: TrainConfig,
    dir: PathBuf,
    /// Held for the whole run: a second ara3c training into the same directory is refused.
    _lock: RunLock,
    /// Plays the evaluation snapshots (with `eval_every`).
    evaluator: Option<Evaluator>,
}

/// An exclusive OS lock on `DIR/.ara3c.lock`, released when the process exits or crashes
/// (no stale lock file to clean up: the lock is the kernel's, the file only names the holder).
struct RunLock(#[allow(dead_code)] std::fs::File);

const LOCK_FILE: &str = ".ara3c.lock";

impl RunLock {
    fn acquire(dir: &Path) -> Result<Self> {
        use std::io::{Read, Seek, Write};
        let path = dir.join(LOCK_FILE);
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .with_context(|| format!("cannot open {}", path.display()))?;
        // A lock just released can still be held for a moment by a child process that another
        // thread of this process is starting: the child inherits every descriptor until its
        // `exec` closes it (close-on-exec), and an OS file lock lasts while any descriptor of it
        // is open. Seen in the test suite (a run resumed right after the run before it, while a
        // parallel test spawned `ara3c`). So a busy lock is retried for up to half a second
        // before it counts as another ara3c's.
        let mut tries = 0;
        let locked = loop {
            match file.try_lock() {
                Err(std::fs::TryLockError::WouldBlock) if tries < 25 => {
                    tries += 1;
                    std::thread::sleep(std::time::Duration::from_millis(20));
                }
                r => break r,
            }
        };
        match locked {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                let holder = holder.trim();
                bail!(
                    "{} is in use by another ara3c ({}): wait for it to finish or choose another --out",
                    dir.display(),
                    if holder.is_empty() { "process unknown" } else { holder }
                );
            }
            Err(std::fs::TryLockError::Error(e)) => {
                bail!("cannot lock {}: {e}", path.display())
            }
        }
        // Name the holder for whoever is refused next.
        let _ = file.set_len(0);
        let _ = file.rewind();
        let _ = write!(file, "pid {}", std::process::id());
        let _ = file.flush();
        Ok(RunLock(file))
    }
}

impl OpenRun {
    fn checkpoint(&self, state: &TrainState, observers: &mut [Box<dyn RunObserver>]) -> Result<()> {
        for o in observers.iter_mut() {
            o.on_checkpoint(state)?;
        }
        policy::save_checkpoint(&self.dir.join(CHECKPOINT_FILE), state, &self.cfg)
    }
}

/// Creates the run directory, or checks and reloads it on resume: the state to train from and
/// the progress files to continue.
fn open(
    cfg: TrainConfig,
    opts: &RunOptions,
    initial: Option<TrainState>,
) -> Result<(OpenRun, TrainState, ProgressCsv, Option<EvalsCsv>)> {
    let dir = &opts.out;
    // The run directory records every value the run uses, defaults included.
    let cfg = cfg.resolved()?;
    if opts.resume {
        if !dir.join(CONFIG_FILE).exists() {
            bail!(
                "{} is not a run directory (no {CONFIG_FILE}): nothing to resume",
                dir.display()
            );
        }
        // Before the config is checked: a changed setting is refused for the change itself,
        // not for what it breaks (`envs_per_worker` 2 on a run with the planned adversary
        // would read as a planned adversary that cannot play).
        check_resume_compatible(&read_run_config(dir)?, &cfg)?;
    }
    let spec = world::spec(&cfg.env, &cfg.physics)?;
    cfg.validate()?;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let lock = RunLock::acquire(dir)?;
    let ckpt = dir.join(CHECKPOINT_FILE);
    let (state, csv) = if opts.resume && ckpt.exists() {
        let state = policy::load_checkpoint(&ckpt, &cfg, algo::initial_state(&cfg, &spec))?;
        let progress = dir.join(PROGRESS_FILE);
        if !progress.exists() && state.next_episode > 0 {
            eprintln!(
                "warning: {} is missing: the resumed run's {PROGRESS_FILE} starts at episode {} (the {} episodes before are not in it)",
                progress.display(),
                state.next_episode,
                state.next_episode
            );
        }
        let csv = ProgressCsv::resume(&progress, state.next_episode)?;
        (state, csv)
    } else {
        // A run that trained (its policy or summary written) but lost its checkpoint would be
        // trained again from scratch over them: refused, saying what is missing.
        let trained = [policy::POLICY_FILE, SUMMARY_FILE]
            .iter()
            .find(|f| dir.join(f).exists());
        if let (true, Some(found)) = (opts.resume, trained) {
            bail!(
                "{} has no {CHECKPOINT_FILE} but holds {found}: resuming would train it again from scratch over its results; restore the checkpoint, or train into another --out",
                dir.display()
            );
        }
        if opts.resume {
            // Killed before its first checkpoint: nothing learned is lost by starting again.
            if !opts.quiet {
                eprintln!(
                    "{} has no checkpoint yet (it stopped before its first): starting it again from its config.toml",
                    dir.display()
                );
            }
        } else if dir.join(CONFIG_FILE).exists() || ckpt.exists() {
            bail!(
                "{} already holds a run: continue it with `ara3c train --resume {}` (add --episodes N to train past its end) or choose another --out",
                dir.display(),
                dir.display()
            );
        }
        let csv = ProgressCsv::create(&dir.join(PROGRESS_FILE))?;
        let state = match initial {
            Some(state) => state,
            None if !cfg.init_from.is_empty() => {
                let (state, origin) = finetune::initial_state(&cfg, &spec)?;
                let json = serde_json::to_string_pretty(&origin)?;
                write_atomic(&dir.join(finetune::ORIGIN_FILE), json.as_bytes())?;
                state
            }
            None => algo::initial_state(&cfg, &spec),
        };
        (state, csv)
    };
    let (evaluator, evals) = if cfg.eval_every > 0 {
        let path = dir.join(EVALS_FILE);
        let evals = if opts.resume {
            EvalsCsv::resume(&path, state.next_episode)?
        } else {
            EvalsCsv::create(&path)?
        };
        (Some(Evaluator::new(&cfg, dir, opts.resume)?), Some(evals))
    } else {
        (None, None)
    };
    write_atomic(&dir.join(CONFIG_FILE), config_text(&cfg).as_bytes())?;
    let run = OpenRun {
        cfg,
        dir: dir.clone(),
        _lock: lock,
        evaluator,
    };
    Ok((run, state, csv, evals))
}

/// The protagonist's returns of the last 100 episodes.
#[derive(Default)]
struct Recent(VecDeque<f64>);

impl Recent {
    fn push(&mut self, r: &EpisodeRecord) {
        self.0.push_back(r.protagonist_return);
        if self.0.len() > 100 {
            self.0.pop_front();
        }
    }

    fn mean(&self) -> Option<f64> {
        (!self.0.is_empty()).then(|| self.0.iter().sum::<f64>() / self.0.len() as f64)
    }
}

/// What [`drive`] ends with.
struct Driven {
    state: TrainState,
    recent: Recent,
    /// Episodes discarded because the environment failed.
    discarded: usize,
    /// Why the environment was given up (`max_env_failures` in a row); `state` is the one
    /// to save.
    gave_up: Option<String>,
}

/// Trains on a scoped thread while this thread tells the observers and writes the checkpoints
/// the workers send; returns the final state once the trainer has stopped.
fn drive(
    run: &mut OpenRun,
    state: TrainState,
    stop: &AtomicBool,
    observers: &mut [Box<dyn RunObserver>],
) -> Result<Driven> {
    for o in observers.iter_mut() {
        o.on_start(&run.cfg, &state)?;
    }
    let (tx, rx) = mpsc::channel::<Event>();
    let mut recent = Recent::default();
    let mut discarded = 0;
    let trained = std::thread::scope(|scope| -> Result<Result<TrainState>> {
        let cfg = run.cfg.clone();
        let trainer = scope.spawn(move || algo::train(&cfg, state, stop, tx));
        let mut io_error: Option<anyhow::Error> = None;
        for event in rx {
            let outcome = match &event {
                Event::Episode(r) => {
                    recent.push(r);
                    observers.iter_mut().try_for_each(|o| o.on_episode(r))
                }
                Event::Checkpoint(snap) => run.checkpoint(snap, observers),
                // On this thread, not a worker's: the workers keep training meanwhile.
                Event::Eval(snap) => match run.evaluator.as_mut() {
                    Some(evaluator) => evaluator.evaluate(snap).and_then(|record| {
                        observers.iter_mut().try_for_each(|o| o.on_eval(&record))
                    }),
                    None => Ok(()),
                },
                Event::EnvFailure(f) => {
                    discarded += 1;
                    observers.iter_mut().try_for_each(|o| o.on_env_failure(f))
                }
            };
            if let Err(e) = outcome {
                // Keep draining so the workers never block; report the first I/O error.
                stop.store(true, Ordering::Relaxed);
                io_error.get_or_insert(e);
            }
        }
        let trained = joined(trainer.join(), "the trainer")?;
        match io_error {
            Some(e) => Err(e),
            None => Ok(trained),
        }
    })?;
    let (state, gave_up) = match trained {
        Ok(state) => (state, None),
        Err(e) => match e.downcast::<algo::EnvGaveUp>() {
            Ok(g) => {
                // Its last failure discarded an episode too.
                discarded += 1;
                let message = g.to_string();
                (*g.state, Some(message))
            }
            Err(e) => return Err(e),
        },
    };
    Ok(Driven {
        state,
        recent,
        discarded,
        gave_up,
    })
}

/// Writes the final checkpoint, the policy file and `summary.json`, and tells the observers.
fn finalise(
    run: &OpenRun,
    driven: &Driven,
    started: Instant,
    start_steps: u64,
    observers: &mut [Box<dyn RunObserver>],
) -> Result<Summary> {
    let (cfg, dir) = (&run.cfg, &run.dir);
    let (state, recent) = (&driven.state, &driven.recent);
    run.checkpoint(state, observers)?;
    let agents: Vec<_> = state
        .agents
        .iter()
        .map(|a| (a.name, &a.nets, &a.global.params))
        .collect();
    policy::save_policy(&dir.join(POLICY_FILE), &agents, cfg)?;
    let secs = started.elapsed().as_secs_f64();
    let summary = Summary {
        ara3c_version: env!("CARGO_PKG_VERSION").to_string(),
        algo: cfg.algo.to_string(),
        env: cfg.env.clone(),
        seed: cfg.seed,
        workers: cfg.workers,
        episodes_finished: state.next_episode,
        episodes_planned: cfg.episodes,
        steps_planned: cfg.steps_budget(),
        global_steps: state.global_steps,
        wall_seconds: state.wall_seconds,
        steps_per_second: (state.global_steps - start_steps) as f64 / secs.max(1e-9),
        final_moving_average: state.moving_average,
        last_100_mean_return: recent.mean(),
        interrupted: !cfg.finished(state.next_episode, state.global_steps),
        nothing_to_do: false,
        best_episode: run
            .evaluator
            .as_ref()
            .and_then(|e| e.best)
            .map(|b| b.episode),
        best_score: run.evaluator.as_ref().and_then(|e| e.best).map(|b| b.score),
        discarded_episodes: driven.discarded,
    };
    write_atomic(
        &dir.join(SUMMARY_FILE),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    for o in observers.iter_mut() {
        o.on_finish(&summary)?;
    }
    Ok(summary)
}

/// The run directory of a run given no `--out`: `runs/<algo>-<env>-seed<seed>`.
pub fn default_out(cfg: &TrainConfig) -> PathBuf {
    PathBuf::from(format!("runs/{}-{}-seed{}", cfg.algo, cfg.env, cfg.seed))
}

/// "1.23M steps/s".
pub fn human_rate(rate: f64) -> String {
    if rate >= 1e6 {
        format!("{:.2}M steps/s", rate / 1e6)
    } else if rate >= 1e3 {
        format!("{:.1}k steps/s", rate / 1e3)
    } else {
        format!("{rate:.0} steps/s")
    }
}
