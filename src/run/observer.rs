//! Observers of a training run, in the spirit of Stable-Baselines3's callbacks: the run loop
//! reports what happens (start, every finished episode, every checkpoint, the end) and each
//! observer does one thing with it. The progress bar, `--log-json` and `progress.csv` are
//! observers; a caller of the library can add its own (`run::train_run_with`) without touching
//! the loop.
//!
//! Observers run on the run loop's thread, never on a worker's, so a slow one delays the
//! writing of events but never the training's hot loop (the workers send into a channel).

use crate::algo::{EnvFailure, EpisodeRecord, TrainState};
use crate::config::TrainConfig;
use crate::run::evaluation::EvalRecord;
use crate::run::policy::write_atomic;
use crate::run::{human_rate, Summary};
use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::Write;
use std::path::Path;
use std::time::Instant;

/// What a training run reports. Every method has a default that does nothing. An error stops
/// the run (after the workers have finished their episodes) and is the run's error.
pub trait RunObserver {
    /// Training is about to start (or continue) from `state`.
    fn on_start(&mut self, _cfg: &TrainConfig, _state: &TrainState) -> Result<()> {
        Ok(())
    }

    /// An episode finished.
    fn on_episode(&mut self, _record: &EpisodeRecord) -> Result<()> {
        Ok(())
    }

    /// An evaluation during training (`eval_every`) finished; `best.safetensors` is written
    /// already when it is the best so far.
    fn on_eval(&mut self, _record: &EvalRecord) -> Result<()> {
        Ok(())
    }

    /// A checkpoint of `state` is about to be written (also the final one). Whatever an
    /// observer records must be on disk by now, so that a resume from this checkpoint finds
    /// it.
    fn on_checkpoint(&mut self, _state: &TrainState) -> Result<()> {
        Ok(())
    }

    /// A worker's environment failed: its episode was discarded and it reconnects.
    fn on_env_failure(&mut self, _failure: &EnvFailure) -> Result<()> {
        Ok(())
    }

    /// The run ended: its policy and `summary.json` are written.
    fn on_finish(&mut self, _summary: &Summary) -> Result<()> {
        Ok(())
    }
}

pub const PROGRESS_HEADER: &str =
    "episode,global_step,wall_seconds,worker,protagonist_return,adversary_return,moving_average,difficulty";

/// `progress.csv`: one row per finished episode, appended as it finishes (unbuffered, so that
/// the file can be followed while the run trains), flushed at every checkpoint.
pub struct ProgressCsv {
    file: std::fs::File,
}

impl ProgressCsv {
    /// A new file holding only the header.
    pub fn create(path: &Path) -> Result<Self> {
        write_atomic(path, format!("{PROGRESS_HEADER}\n").as_bytes())?;
        Self::append(path)
    }

    /// Continues `path`, keeping only the rows of finished episodes (`episode < next_episode`),
    /// so that episodes re-run after the checkpoint are not counted twice.
    pub fn resume(path: &Path, next_episode: usize) -> Result<Self> {
        keep_rows(path, PROGRESS_HEADER, |e| e < next_episode)?;
        Self::append(path)
    }

    fn append(path: &Path) -> Result<Self> {
        Ok(ProgressCsv {
            file: open_append(path)?,
        })
    }

    fn row(r: &EpisodeRecord) -> String {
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
}

impl RunObserver for ProgressCsv {
    fn on_episode(&mut self, r: &EpisodeRecord) -> Result<()> {
        self.file.write_all(Self::row(r).as_bytes())?;
        Ok(())
    }

    fn on_checkpoint(&mut self, _state: &TrainState) -> Result<()> {
        self.file.flush()?;
        Ok(())
    }
}

/// Rewrites the CSV `path` with `header` and only the rows whose first column (an episode)
/// `keep` accepts (a missing file becomes the header alone). A row cut short (the process was
/// killed while writing it: no newline, or fewer columns than the header) is dropped, with a
/// warning: a cut row such as `5` from `59,…` would otherwise pass for episode 5. (An episode
/// after the checkpoint is trained again and gets its row back.)
fn keep_rows(path: &Path, header: &str, keep: impl Fn(usize) -> bool) -> Result<()> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    // Rows as wide as the file's own header (a file of an older version keeps its rows).
    let columns = text.lines().next().unwrap_or(header).split(',').count();
    let mut kept = format!("{header}\n");
    let mut cut = 0;
    // Only the last piece can lack its newline.
    for row in text.split_inclusive('\n').skip(1) {
        let line = row.trim_end_matches(['\n', '\r']);
        if line.is_empty() {
            continue;
        }
        if !row.ends_with('\n') || line.split(',').count() != columns {
            cut += 1;
            continue;
        }
        let episode: Option<usize> = line.split(',').next().and_then(|e| e.parse().ok());
        if episode.is_some_and(&keep) {
            kept.push_str(line);
            kept.push('\n');
        }
    }
    if cut > 0 {
        eprintln!(
            "warning: {}: dropped {cut} incomplete row(s) (the run was stopped while writing)",
            path.display()
        );
    }
    write_atomic(path, kept.as_bytes())
}

fn open_append(path: &Path) -> Result<std::fs::File> {
    std::fs::OpenOptions::new()
        .append(true)
        .open(path)
        .with_context(|| format!("cannot open {}", path.display()))
}

pub const EVALS_HEADER: &str =
    "episode,global_step,wall_seconds,select_on,difficulty,mean,std,clean_mean,clean_std,is_best";

/// `evals.csv`: one row per evaluation during training, appended as it finishes.
pub struct EvalsCsv {
    file: std::fs::File,
}

impl EvalsCsv {
    pub fn create(path: &Path) -> Result<Self> {
        write_atomic(path, format!("{EVALS_HEADER}\n").as_bytes())?;
        Ok(EvalsCsv {
            file: open_append(path)?,
        })
    }

    /// Continues `path`, keeping the evaluations taken at or below the checkpoint's watermark:
    /// the resumed run evaluates again only above it.
    pub fn resume(path: &Path, next_episode: usize) -> Result<Self> {
        keep_rows(path, EVALS_HEADER, |e| e <= next_episode)?;
        Ok(EvalsCsv {
            file: open_append(path)?,
        })
    }

    fn row(r: &EvalRecord) -> String {
        format!(
            "{},{},{:.3},{},{:?},{:?},{:?},{:?},{:?},{}\n",
            r.episode,
            r.global_steps,
            r.wall_seconds,
            r.select_on,
            r.difficulty,
            r.mean,
            r.std,
            r.clean_mean,
            r.clean_std,
            r.is_best
        )
    }
}

impl RunObserver for EvalsCsv {
    fn on_eval(&mut self, r: &EvalRecord) -> Result<()> {
        self.file.write_all(Self::row(r).as_bytes())?;
        Ok(())
    }

    fn on_checkpoint(&mut self, _state: &TrainState) -> Result<()> {
        self.file.flush()?;
        Ok(())
    }
}

/// `--log-json`: one JSON object per finished episode on standard output, and one per
/// evaluation during training, told apart by `"type": "episode"` / `"type": "eval"`.
pub struct JsonLines;

impl RunObserver for JsonLines {
    fn on_episode(&mut self, r: &EpisodeRecord) -> Result<()> {
        let line = serde_json::json!({
            "type": "episode",
            "episode": r.episode, "global_step": r.global_steps,
            "wall_seconds": r.wall_seconds, "worker": r.worker,
            "protagonist_return": r.protagonist_return,
            "adversary_return": r.adversary_return,
            "moving_average": r.moving_average, "difficulty": r.difficulty,
        });
        writeln!(std::io::stdout().lock(), "{line}")?;
        Ok(())
    }

    fn on_eval(&mut self, r: &EvalRecord) -> Result<()> {
        let mut line = serde_json::to_value(r)?;
        line["type"] = "eval".into();
        writeln!(std::io::stdout().lock(), "{line}")?;
        Ok(())
    }

    fn on_env_failure(&mut self, f: &EnvFailure) -> Result<()> {
        let line = serde_json::json!({
            "type": "env_failure",
            "worker": f.worker, "episode": f.episode, "steps_discarded": f.steps_discarded,
            "consecutive": f.consecutive, "max": f.max,
            "backoff_seconds": f.backoff.as_secs_f64(), "error": f.error,
        });
        writeln!(std::io::stdout().lock(), "{line}")?;
        Ok(())
    }
}

/// The one-line warning of each environment failure on standard error, for a run without a
/// progress bar (the bar prints them itself, above it).
pub struct Warnings;

impl RunObserver for Warnings {
    fn on_env_failure(&mut self, f: &EnvFailure) -> Result<()> {
        eprintln!("{}", f.warning());
        Ok(())
    }
}

/// The progress bar on standard error: episodes, moving average, this session's throughput.
pub struct ProgressBarView {
    bar: ProgressBar,
    started: Instant,
    start_steps: u64,
    /// "| eval … (best … @ episode)" once an evaluation has run.
    eval_text: String,
    /// The bar counts environment steps (a steps budget) rather than episodes.
    by_steps: bool,
}

impl ProgressBarView {
    pub fn new() -> Self {
        let bar = ProgressBar::with_draw_target(None, ProgressDrawTarget::stderr_with_hz(5));
        bar.set_style(
            ProgressStyle::with_template("{bar:30} {pos}/{len} episodes | {msg} | ETA {eta}")
                .expect("valid template"),
        );
        ProgressBarView {
            bar,
            started: Instant::now(),
            start_steps: 0,
            eval_text: String::new(),
            by_steps: false,
        }
    }
}

impl Default for ProgressBarView {
    fn default() -> Self {
        Self::new()
    }
}

impl RunObserver for ProgressBarView {
    fn on_start(&mut self, cfg: &TrainConfig, state: &TrainState) -> Result<()> {
        match cfg.steps_budget() {
            Some(steps) => {
                self.by_steps = true;
                self.bar.set_style(
                    ProgressStyle::with_template("{bar:30} {pos}/{len} steps | {msg} | ETA {eta}")
                        .expect("valid template"),
                );
                self.bar.set_length(steps);
                self.bar.set_position(state.global_steps);
            }
            None => {
                self.bar.set_length(cfg.episodes as u64);
                self.bar.set_position(state.next_episode as u64);
            }
        }
        self.started = Instant::now();
        self.start_steps = state.global_steps;
        Ok(())
    }

    fn on_episode(&mut self, r: &EpisodeRecord) -> Result<()> {
        let secs = self.started.elapsed().as_secs_f64().max(1e-9);
        let rate = (r.global_steps - self.start_steps) as f64 / secs;
        if self.by_steps {
            self.bar.set_position(r.global_steps);
        } else {
            self.bar.inc(1);
        }
        self.bar.set_message(format!(
            "avg return {:>8.1}{} | {}",
            r.moving_average,
            self.eval_text,
            human_rate(rate)
        ));
        Ok(())
    }

    fn on_env_failure(&mut self, f: &EnvFailure) -> Result<()> {
        // `suspend`, not `println`: a hidden bar (no terminal) would swallow the line.
        self.bar.suspend(|| eprintln!("{}", f.warning()));
        Ok(())
    }

    fn on_eval(&mut self, r: &EvalRecord) -> Result<()> {
        self.eval_text = format!(
            " | eval {:.1} (best {:.1} @ {})",
            r.mean, r.best_score, r.best_episode
        );
        Ok(())
    }

    fn on_finish(&mut self, _summary: &Summary) -> Result<()> {
        self.bar.finish_and_clear();
        Ok(())
    }
}

impl Drop for ProgressBarView {
    /// A run that failed ends without `on_finish`: the bar still goes, so the error line is not
    /// printed after a half-drawn bar.
    fn drop(&mut self) {
        self.bar.finish_and_clear();
    }
}
