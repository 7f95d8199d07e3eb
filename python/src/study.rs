//! The robustness study job by job, for `ara3c.ray`: its jobs, and one step of it.

use crate::blocking::run_blocking;
use crate::errors::py_err;
use ara3c::experiments::reproduce::study::{self as study_lib, StudySettings};
use ara3c::interrupt;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use std::path::PathBuf;

#[allow(clippy::too_many_arguments)]
fn study_settings(
    out: PathBuf,
    seeds: usize,
    quick: bool,
    episodes: Option<usize>,
    config: Option<PathBuf>,
    quiet: bool,
) -> PyResult<StudySettings> {
    study_lib::settings(out, seeds, quick, episodes, config.as_deref(), quiet).map_err(py_err)
}

/// The study's jobs `(method, seed)`, in the order `ara3c reproduce --study robustness` runs
/// them.
#[pyfunction]
#[pyo3(signature = (out, *, seeds=8, quick=false, episodes=None, config=None, quiet=true))]
pub(crate) fn study_jobs(
    out: PathBuf,
    seeds: usize,
    quick: bool,
    episodes: Option<usize>,
    config: Option<PathBuf>,
    quiet: bool,
) -> PyResult<Vec<(String, usize)>> {
    let s = study_settings(out, seeds, quick, episodes, config, quiet)?;
    Ok(study_lib::jobs(&s)
        .into_iter()
        .map(|(m, k)| (m.to_string(), k))
        .collect())
}

/// What one study step does: `prepare` (the folder and the oracle, once), `train` (one run,
/// reused when finished), `card` (its card, cached) or `report` (assembles everything into
/// REPORT.md, the card and the figures; returns the report's path).
#[pyfunction]
#[pyo3(signature = (step, out, *, seeds=8, quick=false, episodes=None, config=None, quiet=true, method=None, seed=0))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn study_step(
    py: Python<'_>,
    step: &str,
    out: PathBuf,
    seeds: usize,
    quick: bool,
    episodes: Option<usize>,
    config: Option<PathBuf>,
    quiet: bool,
    method: Option<String>,
    seed: usize,
) -> PyResult<String> {
    let s = study_settings(out, seeds, quick, episodes, config, quiet)?;
    let method = || {
        method
            .clone()
            .ok_or_else(|| PyValueError::new_err(format!("study step `{step}` needs a method")))
    };
    match step {
        "prepare" => run_blocking(py, || study_lib::prepare(&s)).map(|()| String::new()),
        "train" => {
            let m = method()?;
            run_blocking(py, || study_lib::train_job(&s, &m, seed, interrupt::flag()))
                .map(|d| d.display().to_string())
        }
        "card" => {
            let m = method()?;
            run_blocking(py, || study_lib::card_job(&s, &m, seed, interrupt::flag()))
                .map(|()| String::new())
        }
        "report" => run_blocking(py, || study_lib::study(&s, interrupt::flag()))
            .map(|p| p.display().to_string()),
        other => Err(PyValueError::new_err(format!(
            "unknown study step `{other}` (prepare, train, card, report)"
        ))),
    }
}
