//! Evaluation, attack and the robustness card from Python: the CLI's `--json` as dicts.

use crate::blocking::run_blocking;
use crate::convert::{choice, opt_table, to_py};
use ara3c::experiments::attack::{self as attack_lib, AttackSettings};
use ara3c::experiments::eval::{self, EvalRequest};
use ara3c::experiments::robustness::{self as card_lib, CardSettings, PolicySpec};
use ara3c::interrupt;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;

/// `ara3c eval --json` as a dict. See `ara3c.evaluate`.
#[pyfunction]
#[pyo3(signature = (policy, *, episodes=100, seed=0, env=None, difficulty=None, adversary="none".to_string(), inverse_k=1.0, stochastic=false, policy_choice=None, physics=None, perturb=None))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn evaluate<'py>(
    py: Python<'py>,
    policy: PathBuf,
    episodes: usize,
    seed: u64,
    env: Option<String>,
    difficulty: Option<f64>,
    adversary: String,
    inverse_k: f64,
    stochastic: bool,
    policy_choice: Option<String>,
    physics: Option<&Bound<'py, PyDict>>,
    perturb: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let mut world = toml::Table::new();
    world.insert("physics".into(), toml::Value::Table(opt_table(physics)?));
    world.insert("perturb".into(), toml::Value::Table(opt_table(perturb)?));
    let request = EvalRequest {
        episodes,
        seed,
        env,
        difficulty,
        adversary,
        inverse_k,
        stochastic,
        policy_choice: choice(policy_choice.as_deref())?,
        world,
    };
    let out = run_blocking(py, || {
        let (mut actor, settings, mut opponent) = eval::prepare(&policy, &request)?;
        let report = eval::evaluate(&mut actor, &mut opponent, &settings)?;
        Ok(eval::report_json(&policy, &settings, &opponent, &report))
    })?;
    to_py(py, &out)
}

/// `ara3c attack --json` as a dict. See `ara3c.attack`.
#[pyfunction]
#[pyo3(signature = (policy, *, difficulty=0.2, episodes=3000, seed=0, eval_episodes=100, eval_seed=0, out=None, policy_choice=None, workers=None, quiet=true))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn attack<'py>(
    py: Python<'py>,
    policy: PathBuf,
    difficulty: f64,
    episodes: usize,
    seed: u64,
    eval_episodes: usize,
    eval_seed: u64,
    out: Option<PathBuf>,
    policy_choice: Option<String>,
    workers: Option<usize>,
    quiet: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let policy_choice = choice(policy_choice.as_deref())?;
    let out =
        out.unwrap_or_else(|| attack_lib::default_out(&policy, policy_choice, difficulty, seed));
    let settings = AttackSettings {
        run: policy,
        policy_choice,
        difficulty,
        episodes,
        seed,
        eval_episodes,
        eval_seed,
        out,
        quiet,
        workers,
    };
    let report = run_blocking(py, || attack_lib::attack(&settings, interrupt::flag()))?;
    to_py(py, &report)
}

/// `ara3c robustness --json` as a dict (the card is also written to `out`). See
/// `ara3c.robustness`.
#[pyfunction]
#[pyo3(signature = (policies, *, out=PathBuf::from("card"), episodes=None, seed=0, attack_episodes=None, baseline=Vec::new(), quiet=true))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn robustness<'py>(
    py: Python<'py>,
    policies: Vec<String>,
    out: PathBuf,
    episodes: Option<usize>,
    seed: u64,
    attack_episodes: Option<usize>,
    baseline: Vec<String>,
    quiet: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let specs: Vec<PolicySpec> = policies.iter().map(|p| PolicySpec::parse(p)).collect();
    let defaults = CardSettings::default();
    let settings = CardSettings {
        episodes: episodes.unwrap_or(defaults.episodes),
        seed,
        attack_episodes: attack_episodes.unwrap_or(defaults.attack_episodes),
    };
    let card = run_blocking(py, || {
        let card =
            card_lib::run_card(&specs, &settings, &baseline, &out, quiet, interrupt::flag())?;
        card.write(&out)?;
        Ok(card)
    })?;
    to_py(py, &card)
}
