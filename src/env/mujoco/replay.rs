//! Replay of MuJoCo trajectories (`ara3c env replay`): a state right after reset and a list of
//! actions in, what this library's task returns out, one JSON line per trajectory.
//!
//! Input: `name`, `env` (a task, e.g. `Hopper-v5`), `qpos`, `qvel`, `actions` (lists of floats,
//! any values: the env does not clip, MuJoCo's ctrlrange clamps). Output: the same plus
//! `mujoco` (the library's version), `obs0` (the observation of that state), and per step `obs`,
//! `rewards`, `terminated`, stopping at termination. A case that also holds outputs (recorded
//! from Gymnasium) is compared with [`compare`].

use super::{ffi, task, Mujoco};
use crate::env::params::EnvParams;
use crate::env::{Env, EnvError};
use serde::{Deserialize, Serialize};

/// Observations and rewards must agree this closely with the reference (both are float64).
pub const TOLERANCE: f64 = 1e-9;

/// One MuJoCo trajectory: inputs, and outputs when recorded.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MjCase {
    pub name: String,
    pub env: String,
    pub qpos: Vec<f64>,
    pub qvel: Vec<f64>,
    pub actions: Vec<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mujoco: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obs0: Option<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub obs: Vec<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub rewards: Vec<f64>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub terminated: Vec<bool>,
}

/// Plays `case` on this library's task and returns it with this library's outputs.
pub fn replay(case: &MjCase) -> Result<MjCase, EnvError> {
    let t = task(&case.env).ok_or_else(|| {
        let known: Vec<&str> = super::TASKS.iter().map(|t| t.name).collect();
        EnvError::Mujoco(format!(
            "unknown task `{}` (the MuJoCo tasks: {})",
            case.env,
            known.join(", ")
        ))
    })?;
    let mut params = EnvParams::new();
    // The case decides the length, not the 1000-step limit.
    params.set("time_limit", case.actions.len().max(1) as i64);
    let mut env = Mujoco::new(t, &params)?;
    let mut state = case.qpos.clone();
    state.extend_from_slice(&case.qvel);
    let obs0 = env.set_state(&state)?.to_vec();
    let mut out = MjCase {
        mujoco: Some(ffi::version()?.to_string()),
        obs0: Some(obs0),
        obs: vec![],
        rewards: vec![],
        terminated: vec![],
        ..case.clone()
    };
    for a in &case.actions {
        let step = env.step(a, &[])?;
        out.obs.push(step.obs.to_vec());
        out.rewards.push(step.reward);
        out.terminated.push(step.terminated);
        if step.terminated {
            break;
        }
    }
    Ok(out)
}

/// The largest differences between a recorded case and its replay: (observations, rewards),
/// or why they cannot be compared (a different number of steps, a termination flag that
/// differs).
pub fn compare(recorded: &MjCase, replayed: &MjCase) -> Result<(f64, f64), String> {
    let Some(obs0) = &recorded.obs0 else {
        return Err(format!(
            "case `{}` has no recorded obs0 to compare",
            recorded.name
        ));
    };
    if recorded.obs.len() != replayed.obs.len() || recorded.rewards.len() != replayed.rewards.len()
    {
        return Err(format!(
            "case `{}`: recorded {} step(s), replayed {} (termination differs)",
            recorded.name,
            recorded.obs.len(),
            replayed.obs.len()
        ));
    }
    if let (Some(theirs), Some(ours)) = (&recorded.mujoco, &replayed.mujoco) {
        if theirs != ours {
            return Err(format!(
                "case `{}` was recorded with MuJoCo {theirs}, this is {ours}: trajectories \
                 differ between versions, compare at the same one",
                recorded.name
            ));
        }
    }
    if let Some((t, row)) = recorded
        .obs
        .iter()
        .zip(&replayed.obs)
        .enumerate()
        .find(|(_, (a, b))| a.len() != b.len())
    {
        return Err(format!(
            "case `{}`: recorded observation {t} has {} values, the task's has {}",
            recorded.name,
            row.0.len(),
            row.1.len()
        ));
    }
    if recorded.terminated != replayed.terminated {
        return Err(format!(
            "case `{}`: the termination flags differ",
            recorded.name
        ));
    }
    // Rows of different lengths cannot agree (golden's comparison pairs values only).
    let diff = |a: &[f64], b: &[f64]| -> f64 {
        if a.len() != b.len() {
            return f64::INFINITY;
        }
        crate::env::golden::max_abs_diff(a.iter(), b.iter())
    };
    let mut obs = diff(obs0, replayed.obs0.as_deref().unwrap_or(&[]));
    for (a, b) in recorded.obs.iter().zip(&replayed.obs) {
        obs = obs.max(diff(a, b));
    }
    Ok((obs, diff(&recorded.rewards, &replayed.rewards)))
}
