//! What a worker does when its environment loses its connection: the episode discarded, a
//! backoff, a replay, and the run stopped after `max_env_failures` in a row.
//!
//! An environment call that fails with [`EnvError::Connection`] (a remote server died; any
//! environment may return it) breaks out of the episode's block (`env_call!`); the learner
//! drops its batch in progress; [`Failures::after`] reports an [`EnvFailure`] and waits
//! [`env_backoff`]; the worker replays the same episode index from a fresh `reset`, which
//! reconnects. Every other error ends the worker at once.

use super::ledger::Ledger;
use super::{Event, TrainState};
use crate::config::TrainConfig;
use crate::env::EnvError;
use anyhow::Result;
use std::time::Duration;

/// A worker's environment lost its connection (a remote environment's server died, a robot
/// rig went away). The worker's batch in progress is dropped unlearned and its episode is not
/// booked: no record, no steps, no moving average. The worker waits `backoff`, then replays the
/// same episode index (the same random streams) from a fresh `reset`, which reconnects.
#[derive(Clone, Debug, PartialEq)]
pub struct EnvFailure {
    pub worker: usize,
    pub episode: usize,
    /// Steps of the discarded episode (counted nowhere).
    pub steps_discarded: usize,
    /// This worker's failures in a row, this one included (a finished episode resets it).
    pub consecutive: usize,
    /// `max_env_failures`: the run stops at this many in a row.
    pub max: usize,
    pub backoff: Duration,
    /// The environment's error, e.g. `environment connection failed: dm-env-rpc://…: …`.
    pub error: String,
}

impl EnvFailure {
    /// The one-line warning the run prints.
    pub fn warning(&self) -> String {
        format!(
            "warning: worker {}: {}; episode {} discarded ({} steps), reconnecting in {:.1} s (failure {} of {} in a row)",
            self.worker,
            self.error,
            self.episode,
            self.steps_discarded,
            self.backoff.as_secs_f64(),
            self.consecutive,
            self.max
        )
    }
}

/// The wait before reconnecting after the `consecutive`-th failure in a row: 100 ms, doubling,
/// capped at [`MAX_ENV_BACKOFF`].
pub fn env_backoff(consecutive: usize) -> Duration {
    let doublings = consecutive.saturating_sub(1).min(16) as u32;
    (Duration::from_millis(100) * 2u32.pow(doublings)).min(MAX_ENV_BACKOFF)
}

/// The longest wait between reconnection attempts of a worker.
pub const MAX_ENV_BACKOFF: Duration = Duration::from_secs(5);

/// Training stopped because a worker's environment failed `max_env_failures` times in a row.
/// It carries the state to save (at the watermark, like any checkpoint), so the run directory
/// keeps everything learned and `--resume` continues once the environment is back.
#[derive(Debug)]
pub struct EnvGaveUp {
    pub state: Box<TrainState>,
    pub env: String,
    pub worker: usize,
    pub failures: usize,
    /// The last failure's error.
    pub error: String,
}

impl std::fmt::Display for EnvGaveUp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "environment {} failed {} times in a row (worker {}; last: {}): training stopped at episode {}",
            self.env, self.failures, self.worker, self.error, self.state.next_episode
        )
    }
}

impl std::error::Error for EnvGaveUp {}

/// The value of an environment call, or, when the environment lost its connection
/// (`EnvError::Connection`), the error's text: `env_call!('label, call)` breaks out of the
/// episode's block `'label` with `Err(text)`, `env_call!(return, call)` returns
/// `Ok(Err(text))` from a function returning `Result<Result<_, String>>`. Every other error
/// ends the worker (is returned).
macro_rules! env_call {
    (return, $call:expr) => {
        match $call {
            Ok(v) => v,
            Err(e) => {
                let e: anyhow::Error = e.into();
                match $crate::algo::failure::connection_error(&e) {
                    Some(text) => return Ok(Err(text)),
                    None => return Err(e),
                }
            }
        }
    };
    ($label:lifetime, $call:expr) => {
        match $call {
            Ok(v) => v,
            Err(e) => {
                let e: anyhow::Error = e.into();
                match $crate::algo::failure::connection_error(&e) {
                    Some(text) => break $label Err(text),
                    None => return Err(e),
                }
            }
        }
    };
}
pub(super) use env_call;

/// The text of a lost connection, or None for any other error.
pub(super) fn connection_error(e: &anyhow::Error) -> Option<String> {
    match e.downcast_ref::<EnvError>() {
        Some(c @ EnvError::Connection(_)) => Some(c.to_string()),
        _ => None,
    }
}

/// A worker that gave up on its environment (`max_env_failures` in a row).
#[derive(Debug)]
pub(super) struct WorkerGaveUp {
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

impl WorkerGaveUp {
    /// The run's error: this give-up with the state to save.
    pub fn with_state(self, state: TrainState, env: &str) -> anyhow::Error {
        EnvGaveUp {
            state: Box::new(state),
            env: env.to_string(),
            worker: self.worker,
            failures: self.failures,
            error: self.error,
        }
        .into()
    }
}

/// The workers' outcome: the first error that is not a give-up (a worker's own error comes
/// first), else the first worker that gave up on its environment, if any.
pub(super) fn gave_up(results: Vec<Result<()>>) -> Result<Option<WorkerGaveUp>> {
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
    Ok(gave_up)
}

/// A worker's environment failures in a row.
pub(super) struct Failures {
    worker: usize,
    max: usize,
    in_a_row: usize,
}

impl Failures {
    pub fn new(worker: usize, cfg: &TrainConfig) -> Self {
        Failures {
            worker,
            max: cfg.max_env_failures,
            in_a_row: 0,
        }
    }

    /// An episode finished: the count starts again.
    pub fn reset(&mut self) {
        self.in_a_row = 0;
    }

    /// One more failure, once the worker has discarded its episodes in play (`episode`, with
    /// `steps_discarded`, is the one whose call failed): at `max_env_failures` in a row the
    /// worker gives up ([`WorkerGaveUp`]); else the failure is reported (after the episodes
    /// booked before it) and the worker waits the backoff. False: asked to stop (or another
    /// worker failed) while waiting, so the episodes stay unfinished and the watermark, and
    /// any checkpoint, stays below them.
    pub fn after(
        &mut self,
        ledger: &Ledger<'_>,
        episode: usize,
        steps_discarded: usize,
        error: String,
    ) -> Result<bool> {
        self.in_a_row += 1;
        if self.in_a_row >= self.max {
            return Err(WorkerGaveUp {
                worker: self.worker,
                failures: self.in_a_row,
                error,
            }
            .into());
        }
        let backoff = env_backoff(self.in_a_row);
        ledger.report(Event::EnvFailure(EnvFailure {
            worker: self.worker,
            episode,
            steps_discarded,
            consecutive: self.in_a_row,
            max: self.max,
            backoff,
            error,
        }));
        Ok(ledger.wait(backoff))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_doubles_and_is_capped() {
        let ms = |n| env_backoff(n).as_millis();
        assert_eq!([ms(1), ms(2), ms(3), ms(4)], [100, 200, 400, 800]);
        assert_eq!(env_backoff(7), MAX_ENV_BACKOFF);
        assert_eq!(env_backoff(1000), MAX_ENV_BACKOFF);
    }
}
