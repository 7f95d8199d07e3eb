//! A training run on disk: the run directory, progress output, checkpoints, resume.
//!
//! Run directory:
//! - `config.toml`: the resolved configuration (seed included), headed by the ara3c version;
//! - `progress.csv`: one row per finished episode;
//! - `checkpoint.safetensors`: written atomically every `checkpoint_every` episodes, on Ctrl-C /
//!   SIGTERM and at the end; `--resume DIR` continues from it;
//! - `policy.safetensors`: the trained protagonist and adversary;
//! - `summary.json`: what the run achieved.

pub mod config;
pub mod policy;

use crate::algo::ar_a3c::{self, AgentNets, EpisodeRecord, Event, TrainState};
use crate::env::registry;
use crate::run::config::{check_resume_compatible, TrainConfig};
use crate::run::policy::{write_atomic, CHECKPOINT_FILE, POLICY_FILE};
use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::mpsc;
use std::time::Instant;

pub const CONFIG_FILE: &str = "config.toml";
pub const PROGRESS_FILE: &str = "progress.csv";
pub const SUMMARY_FILE: &str = "summary.json";
const PROGRESS_HEADER: &str =
    "episode,global_step,wall_seconds,worker,protagonist_return,adversary_return,moving_average,difficulty";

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
    pub global_steps: u64,
    pub wall_seconds: f64,
    /// Environment steps per second of this session's training.
    pub steps_per_second: f64,
    pub final_moving_average: Option<f64>,
    /// Mean protagonist return (stochastic, as trained) over the last 100 episodes.
    pub last_100_mean_return: Option<f64>,
    pub interrupted: bool,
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

fn csv_row(r: &EpisodeRecord) -> String {
    format!(
        "{},{},{:.3},{},{:?},{},{:?},{:?}\n",
        r.episode,
        r.global_steps,
        r.wall_seconds,
        r.worker,
        r.protagonist_return,
        r.adversary_return
            .map_or(String::new(), |a| format!("{a:?}")),
        r.moving_average,
        r.difficulty
    )
}

/// Keeps the progress rows of finished episodes (`episode < next_episode`) when resuming, so
/// episodes re-run after the checkpoint are not counted twice.
fn truncate_progress(path: &Path, next_episode: usize) -> Result<()> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let mut kept = String::from(PROGRESS_HEADER);
    kept.push('\n');
    for line in text.lines().skip(1) {
        let episode: Option<usize> = line.split(',').next().and_then(|e| e.parse().ok());
        if episode.is_some_and(|e| e < next_episode) {
            kept.push_str(line);
            kept.push('\n');
        }
    }
    write_atomic(path, kept.as_bytes())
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
    let dir = &opts.out;
    let spec = registry::spec(&cfg.env, &cfg.physics)?;
    let (cfg, state) = if opts.resume {
        let saved = read_run_config(dir)?;
        check_resume_compatible(&saved, &cfg)?;
        let ckpt = dir.join(CHECKPOINT_FILE);
        if !ckpt.exists() {
            bail!("{} has no {CHECKPOINT_FILE} to resume from", dir.display());
        }
        let fresh = TrainState::new(&cfg, &spec);
        let state = policy::load_checkpoint(&ckpt, &cfg, &fresh)?;
        truncate_progress(&dir.join(PROGRESS_FILE), state.next_episode)?;
        (cfg, state)
    } else {
        cfg.validate()?;
        if dir.join(CONFIG_FILE).exists() || dir.join(CHECKPOINT_FILE).exists() {
            bail!(
                "{} already holds a run: continue it with `ara3c train --resume {}` or choose another --out",
                dir.display(),
                dir.display()
            );
        }
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        write_atomic(
            &dir.join(PROGRESS_FILE),
            format!("{PROGRESS_HEADER}\n").as_bytes(),
        )?;
        let state = initial.unwrap_or_else(|| TrainState::new(&cfg, &spec));
        (cfg, state)
    };
    write_atomic(&dir.join(CONFIG_FILE), config_text(&cfg).as_bytes())?;
    let mut progress = std::fs::OpenOptions::new()
        .append(true)
        .open(dir.join(PROGRESS_FILE))
        .with_context(|| format!("cannot open {}", dir.join(PROGRESS_FILE).display()))?;

    let bar = if opts.quiet {
        ProgressBar::hidden()
    } else {
        let bar = ProgressBar::with_draw_target(
            Some(cfg.episodes as u64),
            ProgressDrawTarget::stderr_with_hz(5),
        );
        bar.set_style(
            ProgressStyle::with_template("{bar:30} {pos}/{len} episodes | {msg} | ETA {eta}")
                .expect("valid template"),
        );
        bar.set_position(state.next_episode as u64);
        bar
    };
    let start_steps = state.global_steps;
    let started = Instant::now();
    let (tx, rx) = mpsc::channel::<Event>();
    let mut recent: std::collections::VecDeque<f64> = Default::default();

    let result = std::thread::scope(|scope| -> Result<TrainState> {
        let cfg_ref = &cfg;
        let trainer = scope.spawn(move || ar_a3c::train(cfg_ref, state, stop, tx));
        let mut io_error: Option<anyhow::Error> = None;
        for event in rx {
            let outcome = (|| -> Result<()> {
                match event {
                    Event::Episode(r) => {
                        progress.write_all(csv_row(&r).as_bytes())?;
                        if opts.log_json {
                            println!(
                                "{}",
                                serde_json::json!({
                                    "episode": r.episode, "global_step": r.global_steps,
                                    "wall_seconds": r.wall_seconds, "worker": r.worker,
                                    "protagonist_return": r.protagonist_return,
                                    "adversary_return": r.adversary_return,
                                    "moving_average": r.moving_average, "difficulty": r.difficulty,
                                })
                            );
                        }
                        recent.push_back(r.protagonist_return);
                        if recent.len() > 100 {
                            recent.pop_front();
                        }
                        let secs = started.elapsed().as_secs_f64().max(1e-9);
                        let rate = (r.global_steps - start_steps) as f64 / secs;
                        bar.inc(1);
                        bar.set_message(format!(
                            "avg return {:>8.1} | {}",
                            r.moving_average,
                            human_rate(rate)
                        ));
                    }
                    Event::Checkpoint(snap) => {
                        progress.flush()?;
                        policy::save_checkpoint(&dir.join(CHECKPOINT_FILE), &snap, cfg_ref)?;
                    }
                }
                Ok(())
            })();
            if let Err(e) = outcome {
                // Keep draining so the workers never block; report the first I/O error.
                stop.store(true, std::sync::atomic::Ordering::Relaxed);
                io_error.get_or_insert(e);
            }
        }
        let state = trainer
            .join()
            .map_err(|_| anyhow::anyhow!("the trainer thread panicked"))??;
        if let Some(e) = io_error {
            return Err(e);
        }
        Ok(state)
    });
    bar.finish_and_clear();
    let state = result?;
    progress.flush()?;
    policy::save_checkpoint(&dir.join(CHECKPOINT_FILE), &state, &cfg)?;
    let nets_p = AgentNets::protagonist(&cfg, &spec);
    let nets_a = AgentNets::adversary(&cfg, &spec);
    policy::save_policy(
        &dir.join(POLICY_FILE),
        (&nets_p, &state.protagonist.params),
        state.adversary.as_ref().map(|a| (&nets_a, &a.params)),
        &cfg,
    )?;
    let secs = started.elapsed().as_secs_f64();
    let summary = Summary {
        ara3c_version: env!("CARGO_PKG_VERSION").to_string(),
        algo: cfg.algo.to_string(),
        env: cfg.env.clone(),
        seed: cfg.seed,
        workers: cfg.workers,
        episodes_finished: state.next_episode,
        episodes_planned: cfg.episodes,
        global_steps: state.global_steps,
        wall_seconds: state.wall_seconds,
        steps_per_second: (state.global_steps - start_steps) as f64 / secs.max(1e-9),
        final_moving_average: state.moving_average,
        last_100_mean_return: (!recent.is_empty())
            .then(|| recent.iter().sum::<f64>() / recent.len() as f64),
        interrupted: state.next_episode < cfg.episodes,
    };
    write_atomic(
        &dir.join(SUMMARY_FILE),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    Ok(summary)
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
