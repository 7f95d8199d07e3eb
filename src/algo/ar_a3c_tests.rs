//! The worker's fault tolerance, with an in-test environment that loses its "connection" on chosen
//! calls: any environment returning `EnvError::Connection` gets the same treatment.
use super::*;
use crate::algo::{EnvFailure, EnvGaveUp};
use crate::config::Algo;
use crate::env::params::EnvParams;
use crate::env::perturb::Perturbations;
use crate::env::EnvError;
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
