//! Long work from Python: run on a helper thread with the GIL released, stopped cleanly by
//! Ctrl-C, a panic turned into a Python exception.

use crate::errors::py_err;
use ara3c::interrupt;
use pyo3::exceptions::{PyKeyboardInterrupt, PyRuntimeError};
use pyo3::prelude::*;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Runs `work` with the GIL released on a helper thread; meanwhile this thread runs Python's
/// signal handlers every 50 ms. A KeyboardInterrupt (or any exception a handler raises) asks
/// the library to stop (the process-wide flag of `ara3c::interrupt`, which every long loop
/// checks at its safe points), waits until the work has stopped and saved, and is returned
/// beside the work's result. The flag is cleared afterwards, so the next call starts afresh.
pub(crate) fn interruptible<T: Send>(
    py: Python<'_>,
    work: impl FnOnce() -> T + Send,
) -> PyResult<(T, Option<PyErr>)> {
    let done = AtomicBool::new(false);
    let caller = std::thread::current();
    let result = std::thread::scope(|scope| {
        let handle = scope.spawn(|| {
            let out = work();
            done.store(true, Ordering::SeqCst);
            caller.unpark();
            out
        });
        let mut signal = None;
        while !done.load(Ordering::SeqCst) {
            py.detach(|| std::thread::park_timeout(Duration::from_millis(50)));
            if signal.is_none() && !done.load(Ordering::SeqCst) {
                if let Err(e) = py.check_signals() {
                    interrupt::request();
                    signal = Some(e);
                }
            }
        }
        let out = py.detach(|| handle.join());
        (out, signal)
    });
    interrupt::clear();
    match result {
        (Ok(out), signal) => Ok((out, signal)),
        (Err(panic), _) => {
            let why = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "unknown cause".into());
            Err(PyRuntimeError::new_err(format!(
                "internal error in ara3c (please report it): {why}"
            )))
        }
    }
}

/// [`interruptible`] for work that returns the library's `Result`: a signal wins over the
/// work's own outcome (which is then the stop it asked for).
pub(crate) fn run_blocking<T: Send>(
    py: Python<'_>,
    work: impl FnOnce() -> anyhow::Result<T> + Send,
) -> PyResult<T> {
    let (out, signal) = interruptible(py, work)?;
    if let Some(e) = signal {
        return Err(match out {
            Err(lib) if lib.downcast_ref::<interrupt::Interrupted>().is_some() => {
                PyKeyboardInterrupt::new_err(format!("{lib:#}"))
            }
            _ => e,
        });
    }
    out.map_err(py_err)
}
