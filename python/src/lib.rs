//! `ara3c._ara3c`: the Rust half of the Python package (PyO3). It is a thin layer over the
//! library's own entry points (`run::train_run_with`, `experiments::eval::prepare`/`evaluate`,
//! `experiments::attack::attack`, `experiments::robustness::run_card`, `world::make`),
//! so the CLI and Python run the same code and fail with the same one-line messages. The
//! Pythonic surface (`ara3c.train`, `Run`, `Policy`, the Gymnasium and PettingZoo
//! environments) is the pure-Python package in `python/ara3c/`, which calls these functions.
//!
//! Invariants:
//! - long work runs with the GIL released, on a helper thread, while the calling thread polls
//!   Python's signal handlers: Ctrl-C (KeyboardInterrupt) sets the library's process-wide stop
//!   flag, the work stops at its next safe point with everything saved, and only then is
//!   KeyboardInterrupt raised;
//! - every library error becomes `ara3c.Error` with the CLI's message (`{:#}`: the context
//!   chain on one line); a panic becomes a Python exception, never an abort.

mod blocking;
mod convert;
mod envs;
mod errors;
mod evaluation;
mod gym_env;
mod policies;
mod study;
mod train;

use pyo3::prelude::*;

#[pymodule]
fn _ara3c(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("Error", m.py().get_type::<errors::Error>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(train::train, m)?)?;
    m.add_function(wrap_pyfunction!(train::read_run_config, m)?)?;
    m.add_function(wrap_pyfunction!(train::resolve_config, m)?)?;
    m.add_function(wrap_pyfunction!(policies::load_policy, m)?)?;
    m.add_function(wrap_pyfunction!(evaluation::evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(evaluation::attack, m)?)?;
    m.add_function(wrap_pyfunction!(evaluation::robustness, m)?)?;
    m.add_function(wrap_pyfunction!(envs::env_names, m)?)?;
    m.add_function(wrap_pyfunction!(envs::env_parameters, m)?)?;
    m.add_function(wrap_pyfunction!(policies::run_dir_of, m)?)?;
    m.add_function(wrap_pyfunction!(study::study_jobs, m)?)?;
    m.add_function(wrap_pyfunction!(study::study_step, m)?)?;
    m.add_class::<policies::Agent>()?;
    m.add_class::<envs::RustEnv>()?;
    Ok(())
}
