//! Recovery after an external impact (the paper's figure 7): the per-step reward around an
//! impact, and how long the pendulum takes to settle upright again.
//!
//! It needs three things of an environment, all asked through the registry and the spec rather
//! than assumed: a state value named `theta` (an angle, 0 = upright), a `time_limit` parameter
//! (episodes here are longer than the task's), and an external force for the impact. An
//! environment without them gets an error that says which is missing.

use crate::env::pendulum::angle_normalize;
use crate::env::perturb::Impact;
use crate::experiments::eval::{self, EvalSettings, Opponent, TraceStep};
use crate::run::policy::Actor;
use crate::stats::Stats;
use crate::world;
use anyhow::{bail, Result};
use serde::Serialize;

/// Upright means |θ| below this (rad) ...
pub const UPRIGHT_TOLERANCE: f64 = 0.1;
/// ... for this long (s).
pub const SETTLE_SECONDS: f64 = 1.0;

#[derive(Clone, Debug, Serialize)]
pub struct StepStats {
    pub step: usize,
    pub mean_reward: f64,
    pub ci95_low: f64,
    pub ci95_high: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct RecoverReport {
    pub impact: Impact,
    /// Episodes played: fewer than asked when `interrupted`.
    pub episodes: usize,
    /// Stopped early by Ctrl-C / SIGTERM; the statistics are those of the episodes played.
    pub interrupted: bool,
    pub steps: usize,
    pub per_step: Vec<StepStats>,
    /// Seconds from the impact's end to the first step from which the pendulum stays upright
    /// for `SETTLE_SECONDS`, per episode; None when it never did.
    pub recovery_seconds: Vec<Option<f64>>,
    pub recovered: usize,
    /// Statistics of the recovery time over the episodes that recovered.
    pub recovery: Option<Stats>,
    /// Episode returns.
    pub returns: Stats,
}

/// First step ≥ `from` from which |θ| < tolerance for `window` steps in a row; θ is state value
/// `theta` of each step.
pub fn settle_step(trace: &[TraceStep], theta: usize, from: usize, window: usize) -> Option<usize> {
    let upright: Vec<bool> = trace
        .iter()
        .map(|t| {
            t.state
                .get(theta)
                .is_some_and(|&th| angle_normalize(th).abs() < UPRIGHT_TOLERANCE)
        })
        .collect();
    let mut run = 0;
    for (i, &u) in upright.iter().enumerate().skip(from) {
        run = if u { run + 1 } else { 0 };
        if run >= window {
            return Some(i + 1 - window);
        }
    }
    None
}

/// The longest episode `recover` plays (a traced episode is held in memory).
pub const MAX_STEPS: usize = 1_000_000;
/// The most rewards (steps × episodes) `recover` keeps for its per-step curve.
pub const MAX_REWARDS: usize = 50_000_000;

/// Plays `settings.episodes` episodes of `steps` steps with `impact`, and measures recovery.
pub fn recover(
    actor: &mut Actor,
    opponent: &mut Opponent,
    settings: &EvalSettings,
    impact: Impact,
    steps: usize,
) -> Result<RecoverReport> {
    if steps == 0 || settings.episodes == 0 {
        bail!("--steps and --episodes must be at least 1");
    }
    // Every step's reward of every episode is kept (for the per-step curve), and one episode's
    // trace: refused before allocating rather than aborting when memory runs out.
    if steps > MAX_STEPS {
        bail!("--steps {steps} is more than the {MAX_STEPS} steps an episode of recover may last");
    }
    if steps.saturating_mul(settings.episodes) > MAX_REWARDS {
        bail!(
            "--steps {steps} × --episodes {} would keep {} rewards in memory: at most {MAX_REWARDS}, use fewer episodes or steps",
            settings.episodes,
            steps as u128 * settings.episodes as u128
        );
    }
    if impact.start >= steps {
        bail!(
            "the impact starts at step {} but episodes last {steps} steps",
            impact.start
        );
    }
    let spec = world::spec(&settings.env, &settings.physics)?;
    let theta = spec.state_index("theta").ok_or_else(|| {
        anyhow::anyhow!(
            "recover measures the time to settle upright, but {} has no angle `theta` in its state [{}]",
            spec.name,
            spec.state_names.join(", ")
        )
    })?;
    if !world::parameters(&settings.env)?
        .iter()
        .any(|f| f.name == "time_limit")
    {
        bail!(
            "recover plays {steps}-step episodes, but {} has no `time_limit` parameter",
            spec.name
        );
    }
    let mut s = settings.clone();
    s.physics.set("time_limit", steps as i64);
    s.perturb.impact = Some(impact);
    let dt = spec.time_step();
    let window = ((SETTLE_SECONDS / dt).round() as usize).max(1);
    let mut env = eval::make_env(&s, actor)?;
    let mut rewards = vec![Vec::with_capacity(s.episodes); steps];
    let mut recovery_seconds = vec![];
    let mut returns = vec![];
    let mut interrupted = false;
    for ep in 0..s.episodes {
        // Stopped by a signal: the episodes played so far are the (partial) result.
        if ep > 0 && crate::interrupt::requested() {
            interrupted = true;
            break;
        }
        crate::interrupt::check(|| "recovery measurement stopped before its first episode".into())?;
        let mut trace = Vec::with_capacity(steps);
        returns.push(eval::play_episode(
            env.as_mut(),
            actor,
            opponent,
            &s,
            ep,
            Some(&mut trace),
        )?);
        for (r, t) in rewards.iter_mut().zip(&trace) {
            r.push(t.reward);
        }
        let end = impact.start + impact.steps;
        recovery_seconds
            .push(settle_step(&trace, theta, end, window).map(|k| (k - end.min(k)) as f64 * dt));
    }
    let per_step = rewards
        .iter()
        .enumerate()
        .filter_map(|(step, r)| {
            Stats::of(r).map(|st| StepStats {
                step,
                mean_reward: st.mean,
                ci95_low: st.ci95_low,
                ci95_high: st.ci95_high,
            })
        })
        .collect();
    let times: Vec<f64> = recovery_seconds.iter().flatten().copied().collect();
    Ok(RecoverReport {
        impact,
        episodes: returns.len(),
        interrupted,
        steps,
        per_step,
        recovered: times.len(),
        recovery: Stats::of(&times),
        recovery_seconds,
        returns: Stats::of(&returns)
            .ok_or_else(|| anyhow::anyhow!("an episode's return is not finite"))?,
    })
}

impl RecoverReport {
    /// `recover.csv`: the mean reward of each step with its 95 % interval.
    pub fn per_step_csv(&self) -> String {
        let mut csv = String::from("step,mean_reward,ci95_low,ci95_high\n");
        for s in &self.per_step {
            csv.push_str(&format!(
                "{},{:.6},{:.6},{:.6}\n",
                s.step, s.mean_reward, s.ci95_low, s.ci95_high
            ));
        }
        csv
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trace(thetas: &[f64]) -> Vec<TraceStep> {
        thetas
            .iter()
            .enumerate()
            .map(|(step, &theta)| TraceStep {
                step,
                state: vec![theta, 0.0],
                protagonist: vec![0.0],
                adversary: vec![0.0],
                reward: 0.0,
            })
            .collect()
    }

    #[test]
    fn settles_at_the_first_long_enough_upright_run() {
        let t = trace(&[
            0.0,
            0.5,
            0.05,
            0.05,
            0.3,
            0.01,
            0.02,
            2.0 * std::f64::consts::PI,
            0.0,
        ]);
        assert_eq!(
            settle_step(&t, 0, 0, 3),
            Some(5),
            "a full turn is upright again"
        );
        assert_eq!(settle_step(&t, 0, 0, 2), Some(2));
        assert_eq!(settle_step(&t, 0, 0, 5), None);
        assert_eq!(settle_step(&t, 0, 6, 2), Some(6));
    }
}
