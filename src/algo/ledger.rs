//! The run's ledger, shared by a learner's workers and touched once per episode: which episodes
//! are claimed and finished, what they report, and when a snapshot is due.
//!
//! - Episodes are claimed in order ([`Ledger::claim`]) and booked when they finish
//!   ([`Ledger::finish`]), in any order; the *watermark* is the lowest unfinished episode, and
//!   every snapshot is taken there: it counts the steps of the episodes below it only, since a
//!   resume from it plays those above it again.
//! - It keeps the moving average of the protagonist's return and, under the adaptive
//!   curriculum, the D it steers ([`super::schedule::adapt`]).
//! - Records are queued and sent in bursts ([`SEND_RECORDS_EVERY`], [`MAX_PENDING_RECORDS`]),
//!   always before a snapshot that covers them and before a failure's report.
//! - Evaluation and checkpoint snapshots are sent when due; what goes into them comes from the
//!   learner through [`Snapshots`], so the ledger knows no algorithm.

use super::agents::{Agent, AgentNets, AgentParams};
use super::schedule::{adapt, is_adaptive};
use super::{lock, EpisodeRecord, Event, PolicySnapshot, TrainState};
use crate::config::TrainConfig;
use crate::nn::norm::RunningMeanStd;
use anyhow::Result;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Sender;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// What the ledger needs from the learner for its snapshots. They are taken under the
/// ledger's lock, so none of these may wait for a worker.
pub(super) trait Snapshots {
    /// Every agent now, weights and optimisers, in the state's order (a checkpoint).
    fn agents(&self) -> Result<Vec<Agent>>;
    /// Every agent's weights now, without optimiser state (an evaluation).
    fn weights(&self) -> Result<Vec<(&'static str, AgentNets, AgentParams)>>;
    /// The planned adversary's plan to keep in a checkpoint ([`TrainState::plan`]).
    fn plan(&self) -> Result<Option<(usize, AgentParams)>>;
    /// The reward scaler's statistics to keep in a checkpoint (PPO's; none by default).
    fn reward_stats(&self) -> Result<Option<RunningMeanStd>> {
        Ok(None)
    }
}

/// Episode records are sent in bursts, at most this long after they were booked: each send
/// to a sleeping receiver is a futex wake (a system call, and a context switch on the run
/// loop's side), and one per episode was ~7 % of a one-worker run's profile. A burst wakes
/// the receiver once. The progress output lags by at most this much.
const SEND_RECORDS_EVERY: Duration = Duration::from_millis(20);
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

/// The ledger's books, behind its lock.
struct Book {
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
    /// Records booked but not yet sent ([`Ledger::finish`]), in booking order.
    pending: Vec<EpisodeRecord>,
    /// When `pending` was last sent.
    last_sent: Instant,
}

impl Book {
    /// Steps of the episodes below the watermark: what a snapshot taken there counts.
    fn steps_below_watermark(&self) -> u64 {
        self.global_steps - self.steps_above_watermark
    }

    /// The counters at the watermark.
    fn watermark(&self) -> Watermark {
        Watermark {
            episode: self.watermark,
            steps: self.steps_below_watermark(),
            moving_average: self.moving_average,
            difficulty: self.difficulty,
        }
    }
}

/// The counters a snapshot at the watermark holds.
#[derive(Clone, Copy)]
struct Watermark {
    /// The watermark: every episode below it is finished.
    episode: usize,
    /// Steps of those episodes.
    steps: u64,
    moving_average: Option<f64>,
    difficulty: f64,
}

/// The ledger of a run, and the run's channel to whoever drives it (the run loop).
pub(super) struct Ledger<'a> {
    cfg: &'a TrainConfig,
    book: Mutex<Book>,
    stop: &'a AtomicBool,
    failed: AtomicBool,
    events: Sender<Event>,
    started: Instant,
    wall_before: f64,
}

impl<'a> Ledger<'a> {
    /// The ledger of a run that continues from `state` (a fresh one, or a checkpoint's).
    pub fn new(
        cfg: &'a TrainConfig,
        state: &TrainState,
        stop: &'a AtomicBool,
        events: Sender<Event>,
    ) -> Self {
        Ledger {
            cfg,
            book: Mutex::new(Book {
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
        }
    }

    /// Wall seconds of the run, over all its sessions.
    fn wall_seconds(&self) -> f64 {
        self.wall_before + self.started.elapsed().as_secs_f64()
    }

    /// Whether the run is asked to stop or a worker failed.
    pub fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed) || self.failed.load(Ordering::Relaxed)
    }

    /// A worker failed: the others claim no more episodes and stop waiting.
    pub fn worker_failed(&self) {
        self.failed.store(true, Ordering::Relaxed);
    }

    /// Takes the next episode index and the ledger's D (the adaptive curriculum's), or None
    /// when the run is complete or asked to stop.
    pub fn claim(&self) -> Option<(usize, f64)> {
        if self.stopping() {
            return None;
        }
        let mut l = self.book.lock().ok()?;
        if !self.budget_left(&l) {
            return None;
        }
        l.next_to_assign += 1;
        Some((l.next_to_assign - 1, l.difficulty))
    }

    /// Whether the run's budget allows another episode: episodes below `episodes`, or, with a
    /// steps budget (`steps > 0`; PPO always), steps of the finished episodes below `steps`
    /// (PPO stops itself when its rollouts have collected them).
    fn budget_left(&self, l: &Book) -> bool {
        match self.cfg.steps_budget() {
            None => l.next_to_assign < self.cfg.episodes,
            Some(steps) => l.global_steps < steps,
        }
    }

    /// Sleeps for `d`, waking early when the run is asked to stop or another worker failed;
    /// returns whether to go on.
    pub fn wait(&self, d: Duration) -> bool {
        let until = Instant::now() + d;
        loop {
            if self.stopping() {
                return false;
            }
            let now = Instant::now();
            if now >= until {
                return true;
            }
            std::thread::sleep((until - now).min(Duration::from_millis(20)));
        }
    }

    /// Sends `event` after the records booked before it.
    pub fn report(&self, event: Event) {
        self.flush();
        // A send fails only when the receiver is gone, i.e. the run is being torn down.
        let _ = self.events.send(event);
    }

    /// Sends the records booked and not yet sent, in booking order.
    fn send_records(&self, l: &mut Book) {
        for r in l.pending.drain(..) {
            let _ = self.events.send(Event::Episode(r));
        }
        l.last_sent = Instant::now();
    }

    /// [`Ledger::send_records`] from outside the lock (a failure's report, the end of
    /// training). A poisoned ledger (a worker panicked) still sends what it holds.
    pub fn flush(&self) {
        let mut l = self.book.lock().unwrap_or_else(|e| e.into_inner());
        self.send_records(&mut l);
    }

    /// Books a finished episode; queues its record (sent in bursts: [`SEND_RECORDS_EVERY`])
    /// and, when due, sends an evaluation or checkpoint snapshot of `agents`. An episode that
    /// is not `counted` (one against the planned adversary) stays out of the moving average,
    /// and so out of the adaptive curriculum's signal: it measures another opponent than the
    /// learned adversary whose D the curriculum steers.
    pub fn finish(
        &self,
        mut record: EpisodeRecord,
        counted: bool,
        agents: &impl Snapshots,
    ) -> Result<()> {
        let mut l = lock(&self.book)?;
        l.global_steps += record.steps as u64;
        let ma = match (l.moving_average, counted) {
            (None, _) => record.protagonist_return,
            (Some(prev), false) => prev,
            (Some(prev), true) => 0.9 * prev + 0.1 * record.protagonist_return,
        };
        if counted {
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
        record.wall_seconds = self.wall_seconds();
        l.pending.push(record);
        let eval_due = l.watermark >= l.next_eval;
        let checkpoint_due = l.since_checkpoint >= self.cfg.checkpoint_every
            && !self.cfg.finished(l.watermark, l.global_steps);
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
            let snap = PolicySnapshot {
                episode: l.watermark,
                global_steps: l.steps_below_watermark(),
                agents: agents.weights()?,
                wall_seconds: self.wall_seconds(),
            };
            let _ = self.events.send(Event::Eval(Box::new(snap)));
        }
        if checkpoint_due {
            l.since_checkpoint = 0;
            let snap = self.snapshot(l.watermark(), agents)?;
            let _ = self.events.send(Event::Checkpoint(Box::new(snap)));
        }
        Ok(())
    }

    /// The state at the watermark `c`: `agents` now, with the counters of the episodes below it.
    fn snapshot(&self, c: Watermark, agents: &impl Snapshots) -> Result<TrainState> {
        Ok(TrainState {
            agents: agents.agents()?,
            next_episode: c.episode,
            global_steps: c.steps,
            moving_average: c.moving_average,
            difficulty: is_adaptive(self.cfg).then_some(c.difficulty),
            wall_seconds: self.wall_seconds(),
            plan: agents.plan()?,
            reward_stats: agents.reward_stats()?,
        })
    }

    /// The state to return once the workers have stopped: the snapshot at the watermark,
    /// taken outside the lock.
    pub fn state(&self, agents: &impl Snapshots) -> Result<TrainState> {
        let at = lock(&self.book)?.watermark();
        self.snapshot(at, agents)
    }
}
