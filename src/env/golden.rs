//! Replay of trajectory cases in the golden format (`../shared/golden/README.md`): run each case's
//! actions through the project's environment and record, or compare with, what it returns.
//!
//! This is how the environments are proved exact against Gymnasium and gym, and how a user can
//! check the environment against trajectories recorded from any other implementation.

use crate::env::params::EnvParams;
use crate::env::pendulum::PendulumConfig;
use crate::env::perturb::Perturbations;
use crate::env::registry;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::io::{BufRead, Write};

/// One trajectory: the inputs (`name` … `actions`) and, when recorded, the outputs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Case {
    pub name: String,
    /// `v0` or `v1`.
    pub version: String,
    pub g: f64,
    pub m: f64,
    pub l: f64,
    /// `[theta, thetadot]` before the first step.
    pub init: [f64; 2],
    pub actions: Vec<f64>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub obs: Vec<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub rewards: Vec<f64>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub states: Vec<[f64; 2]>,
}

/// Tolerances of `env replay --check`: observations are float32 in v1, hence the looser bound.
pub const OBS_TOLERANCE: f64 = 1e-6;
pub const REWARD_TOLERANCE: f64 = 1e-9;
pub const STATE_TOLERANCE: f64 = 1e-9;

/// Reads a JSON-lines file of cases; the error names the line that is wrong.
pub fn read_cases(path: &std::path::Path) -> Result<Vec<Case>> {
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut cases = Vec::new();
    for (i, line) in std::io::BufReader::new(file).lines().enumerate() {
        let line = line.with_context(|| format!("cannot read {}", path.display()))?;
        if line.trim().is_empty() {
            continue;
        }
        let case: Case = serde_json::from_str(&line)
            .with_context(|| format!("{}:{}: not a valid case", path.display(), i + 1))?;
        cases.push(case);
    }
    if cases.is_empty() {
        bail!("{} holds no cases", path.display());
    }
    Ok(cases)
}

/// Writes cases as JSON lines.
pub fn write_cases(path: &std::path::Path, cases: &[Case]) -> Result<()> {
    let mut out = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?,
    );
    for case in cases {
        serde_json::to_writer(&mut out, case)?;
        out.write_all(b"\n")?;
    }
    out.flush()?;
    Ok(())
}

/// Runs a case's actions through the project's environment and returns the case with the
/// project's `obs`, `rewards` and `states`.
pub fn replay(case: &Case) -> Result<Case> {
    let name = match case.version.as_str() {
        "v0" => "pendulum-v0",
        "v1" => "pendulum-v1",
        other => bail!(
            "case `{}`: unknown version `{other}` (expected v0 or v1)",
            case.name
        ),
    };
    let physics = PendulumConfig {
        g: case.g,
        m: case.m,
        length: case.l,
        // The case decides the length, not the default time limit.
        time_limit: case.actions.len().max(1),
        ..PendulumConfig::default()
    };
    // No perturbation: the environment runs unwrapped, exactly the reference formulas.
    let mut env = registry::make(
        name,
        &EnvParams::of(&physics),
        &Perturbations::default(),
        0.0,
    )
    .with_context(|| format!("case `{}`", case.name))?;
    env.set_state(&case.init)
        .with_context(|| format!("case `{}`", case.name))?;
    let mut out = Case {
        obs: Vec::with_capacity(case.actions.len()),
        rewards: Vec::with_capacity(case.actions.len()),
        states: Vec::with_capacity(case.actions.len()),
        ..case.clone()
    };
    for (t, &a) in case.actions.iter().enumerate() {
        let step = env
            .step(&[a], &[])
            .with_context(|| format!("case `{}`, step {t}", case.name))?;
        out.obs.push([step.obs[0], step.obs[1], step.obs[2]]);
        out.rewards.push(step.reward);
        let s = env.state();
        out.states.push([s[0], s[1]]);
    }
    Ok(out)
}

/// Largest absolute differences between a replay and the recorded case, per field.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MaxErrors {
    pub obs: f64,
    pub rewards: f64,
    pub states: f64,
}

impl MaxErrors {
    pub fn within_tolerance(&self) -> bool {
        self.obs <= OBS_TOLERANCE
            && self.rewards <= REWARD_TOLERANCE
            && self.states <= STATE_TOLERANCE
    }

    pub fn max(self, other: MaxErrors) -> MaxErrors {
        MaxErrors {
            obs: self.obs.max(other.obs),
            rewards: self.rewards.max(other.rewards),
            states: self.states.max(other.states),
        }
    }
}

/// The largest |a − b| over paired values; a NaN difference counts as infinite.
pub(crate) fn max_abs_diff<'a>(
    a: impl Iterator<Item = &'a f64>,
    b: impl Iterator<Item = &'a f64>,
) -> f64 {
    a.zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, |m, d| {
        if d.is_nan() {
            f64::INFINITY
        } else {
            m.max(d)
        }
    })
}

/// Compares a replay with the recorded outputs. Missing or extra steps are an error.
pub fn compare(recorded: &Case, replayed: &Case) -> Result<MaxErrors> {
    let n = recorded.actions.len();
    if recorded.obs.len() != n || recorded.rewards.len() != n || recorded.states.len() != n {
        bail!(
            "case `{}` has {n} actions but {} obs, {} rewards, {} states: --check needs all of them",
            recorded.name,
            recorded.obs.len(),
            recorded.rewards.len(),
            recorded.states.len()
        );
    }
    Ok(MaxErrors {
        obs: max_abs_diff(recorded.obs.iter().flatten(), replayed.obs.iter().flatten()),
        rewards: max_abs_diff(recorded.rewards.iter(), replayed.rewards.iter()),
        states: max_abs_diff(
            recorded.states.iter().flatten(),
            replayed.states.iter().flatten(),
        ),
    })
}
