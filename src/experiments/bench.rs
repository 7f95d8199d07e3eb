//! The measurement behind `ara3c bench`: training throughput (environment steps per second,
//! without the run directory's I/O) and time-to-solve of one training run, and the best /
//! median summary of several. The CLI only wires it (flags, child processes for `--compare`).

use crate::algo::{self, agents::PROTAGONIST};
use crate::config::{Algo, TrainConfig};
use crate::experiments::eval::{self, EvalSettings, Opponent};
use crate::run::human_rate;
use crate::run::policy::{Actor, StoredAgent};
use crate::run::presets;
use crate::world;
use anyhow::{anyhow, Result};
use std::fmt;
use std::str::FromStr;
use std::time::Instant;

/// Evaluation episodes of a snapshot, and the mean return that counts as solved.
pub const SOLVE_EPISODES: usize = 10;
pub const SOLVED_RETURN: f64 = -200.0;

/// What is trained: plain A3C, AR-A3C at the defaults (constant D), or the robust default
/// preset (`ara3c train`'s default: AR-A3C with the adaptive difficulty and the planned
/// adversary).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BenchCase {
    A3c,
    ArA3c,
    Robust,
}

impl BenchCase {
    pub const ALL: [BenchCase; 3] = [BenchCase::A3c, BenchCase::ArA3c, BenchCase::Robust];

    pub fn name(self) -> &'static str {
        match self {
            BenchCase::A3c => "a3c",
            BenchCase::ArA3c => "ar-a3c",
            BenchCase::Robust => "robust",
        }
    }
}

impl fmt::Display for BenchCase {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for BenchCase {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        BenchCase::ALL
            .into_iter()
            .find(|c| c.name() == s)
            .ok_or_else(|| format!("`{s}` is not a3c, ar-a3c or robust"))
    }
}

/// The settings every run of a benchmark shares.
#[derive(Clone, Debug)]
pub struct BenchSettings {
    pub workers: usize,
    pub envs_per_worker: usize,
    pub episodes: usize,
    /// Episodes between the snapshots that time-to-solve evaluates.
    pub snapshot_every: usize,
}

/// The training config of `case` under `s`.
pub fn bench_config(case: BenchCase, s: &BenchSettings) -> Result<TrainConfig> {
    let base = match case {
        BenchCase::A3c => TrainConfig {
            algo: Algo::A3c,
            ..TrainConfig::default()
        },
        BenchCase::ArA3c => TrainConfig::default(),
        BenchCase::Robust => presets::preset(presets::DEFAULT_PRESET)?,
    };
    let mut cfg = TrainConfig {
        workers: s.workers,
        envs_per_worker: s.envs_per_worker,
        episodes: s.episodes,
        checkpoint_every: s.snapshot_every,
        ..base
    };
    // As `ara3c train` does with the preset: its planned adversary is left out where it
    // cannot play (several environments per worker).
    if case == BenchCase::Robust && cfg.planned_adversary_unavailable().is_some() {
        cfg.planned_adversary = 0.0;
    }
    cfg.validate()?;
    Ok(cfg)
}

/// One measured run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BenchRun {
    pub steps: u64,
    pub secs: f64,
    /// Training seconds (and episodes) at the first snapshot that evaluates ≥ −200.
    pub solved: Option<(f64, usize)>,
}

impl BenchRun {
    pub fn rate(&self) -> f64 {
        self.steps as f64 / self.secs
    }

    /// The one line a run prints; `parse` reads it back (also from another build's output).
    pub fn line(&self, i: usize) -> String {
        let solved = match self.solved {
            Some((t, ep)) => format!(", solved at {t:.3} s (episode {ep})"),
            None => ", not solved".to_string(),
        };
        format!(
            "run {i}: {} steps in {:.3} s = {}{solved}",
            self.steps,
            self.secs,
            human_rate(self.rate())
        )
    }

    /// Reads a `run …:` line, as this build and older builds print it (older ones have no
    /// time-to-solve: `solved` is then None and the flag false).
    pub fn parse(line: &str) -> Option<(BenchRun, bool)> {
        // "run 1: …" (older builds) or "a3c run 1: …" (this one).
        let rest = &line[line.find("run ")? + 4..];
        let (_, rest) = rest.split_once(": ")?;
        let (steps, rest) = rest.split_once(" steps in ")?;
        let (secs, rest) = rest.split_once(" s")?;
        let solved = rest.split_once("solved at ").and_then(|(_, r)| {
            let (t, r) = r.split_once(" s (episode ")?;
            let ep = r.trim_end_matches(')');
            Some((t.parse().ok()?, ep.parse().ok()?))
        });
        let knows = rest.contains("solved");
        Some((
            BenchRun {
                steps: steps.parse().ok()?,
                secs: secs.parse().ok()?,
                solved,
            },
            knows,
        ))
    }
}

/// One training run without the run directory's I/O. The workers send a snapshot of the global
/// networks every `checkpoint_every` episodes (as for a checkpoint, stamped with its training
/// seconds); they are evaluated after the run, so evaluation takes none of the measured time.
/// Time-to-solve is the training time of the first snapshot whose deterministic evaluation (μ
/// actions, [`SOLVE_EPISODES`] episodes of the clean environment, seed 0) averages ≥ −200: it
/// is as fine as the snapshot spacing. Ctrl-C / SIGTERM stop the measurement (a partial run
/// measures nothing).
pub fn bench_once(cfg: &TrainConfig) -> Result<BenchRun> {
    cfg.validate()?;
    let spec = world::spec(&cfg.env, &cfg.physics)?;
    let (tx, rx) = std::sync::mpsc::channel();
    let collect = std::thread::spawn(move || {
        rx.into_iter()
            .filter_map(|e| match e {
                algo::Event::Checkpoint(s) => Some(s),
                _ => None,
            })
            .collect::<Vec<_>>()
    });
    let start = Instant::now();
    let state = algo::train(
        cfg,
        algo::initial_state(cfg, &spec),
        crate::interrupt::flag(),
        tx,
    )?;
    crate::interrupt::check(|| "the benchmark stopped before its run finished".to_string())?;
    let secs = start.elapsed().as_secs_f64();
    let mut snapshots = collect
        .join()
        .map_err(|_| anyhow!("the snapshot collector panicked"))?;
    snapshots.push(Box::new(state.clone()));
    let settings = EvalSettings {
        env: cfg.env.clone(),
        physics: cfg.physics.clone(),
        perturb: Default::default(),
        difficulty: 0.0,
        episodes: SOLVE_EPISODES,
        seed: 0,
        stochastic: false,
    };
    let mut solved = None;
    for snap in &snapshots {
        let Some(agent) = snap.agent(PROTAGONIST) else {
            continue;
        };
        let mut actor = Actor::new(StoredAgent {
            nets: agent.nets.clone(),
            params: agent.global.params.clone(),
            obs_history: cfg.obs_history,
            action: crate::world::spec(&cfg.env, &cfg.physics)?
                .action
                .rescaling(),
        });
        let report = eval::evaluate(&mut actor, &mut Opponent::None, &settings)?;
        if report.stats.mean >= SOLVED_RETURN {
            solved = Some((snap.wall_seconds, snap.next_episode));
            break;
        }
    }
    Ok(BenchRun {
        steps: state.global_steps,
        secs,
        solved,
    })
}

/// The median steps/s of `runs` (the upper median of an even count); `runs` is not empty.
pub fn median_rate(runs: &[BenchRun]) -> f64 {
    let mut r: Vec<f64> = runs.iter().map(BenchRun::rate).collect();
    r.sort_by(f64::total_cmp);
    r[r.len() / 2]
}

/// "best X, median Y" of steps/s, and of time-to-solve over the runs that solved (`knows_solve`
/// false: the build did not report it). `runs` is not empty.
pub fn summary(runs: &[BenchRun], knows_solve: bool) -> (String, String) {
    let mut rates: Vec<f64> = runs.iter().map(BenchRun::rate).collect();
    rates.sort_by(f64::total_cmp);
    let rate = format!(
        "best {}, median {}",
        human_rate(rates[rates.len() - 1]),
        human_rate(median_rate(runs))
    );
    let mut solve: Vec<f64> = runs.iter().filter_map(|r| r.solved.map(|s| s.0)).collect();
    solve.sort_by(f64::total_cmp);
    let solve = if !knows_solve {
        "not reported by that build".to_string()
    } else if solve.is_empty() {
        match runs.len() {
            1 => "not solved".to_string(),
            n => format!("not solved in {n} runs"),
        }
    } else {
        format!(
            "best {:.2} s, median {:.2} s ({} of {} solved)",
            solve[0],
            solve[solve.len() / 2],
            solve.len(),
            runs.len()
        )
    };
    (rate, solve)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_lines_read_back_from_this_and_older_builds() {
        let r = BenchRun {
            steps: 2_000_000,
            secs: 1.5,
            solved: Some((0.75, 4300)),
        };
        let (back, knows) = BenchRun::parse(&r.line(1)).unwrap();
        assert!(knows);
        assert_eq!(
            (back.steps, back.secs, back.solved),
            (2_000_000, 1.5, Some((0.75, 4300)))
        );
        let (old, knows) =
            BenchRun::parse("run 1: 1000000 steps in 0.812 s = 1.23M steps/s").unwrap();
        assert!(!knows);
        assert_eq!((old.steps, old.secs, old.solved), (1_000_000, 0.812, None));
        let (ns, knows) =
            BenchRun::parse("run 2: 10 steps in 1.000 s = 10 steps/s, not solved").unwrap();
        assert!(knows && ns.solved.is_none());
        assert!(BenchRun::parse("ar-a3c: steps/s best 1M").is_none());
        let (tagged, _) = BenchRun::parse("a3c run 3: 5 steps in 2.000 s = 2 steps/s").unwrap();
        assert_eq!(tagged.steps, 5);
    }

    #[test]
    fn cases_are_the_three_algorithms_and_the_settings_apply() {
        let s = BenchSettings {
            workers: 2,
            envs_per_worker: 4,
            episodes: 100,
            snapshot_every: 10,
        };
        let a3c = bench_config(BenchCase::A3c, &s).unwrap();
        assert_eq!(a3c.algo, Algo::A3c);
        let robust = bench_config(BenchCase::Robust, &s).unwrap();
        assert_eq!(robust, {
            let mut p = presets::preset("robust").unwrap();
            (p.workers, p.envs_per_worker, p.episodes, p.checkpoint_every) = (2, 4, 100, 10);
            // Four environments per worker: the planned adversary cannot play.
            p.planned_adversary = 0.0;
            p
        });
        assert_eq!(
            bench_config(BenchCase::ArA3c, &s).unwrap().algo,
            Algo::ArA3c
        );
        assert_eq!("robust".parse::<BenchCase>(), Ok(BenchCase::Robust));
        assert!("ppo".parse::<BenchCase>().unwrap_err().contains("ppo"));
        let zero = BenchSettings {
            envs_per_worker: 0,
            ..s
        };
        let err = bench_config(BenchCase::A3c, &zero).unwrap_err().to_string();
        assert!(err.contains("envs_per_worker"), "{err}");
    }
}
