//! Library errors as Python sees them: `ara3c.Error` with the CLI's one-line message, an
//! interrupted work as KeyboardInterrupt.

use ara3c::interrupt;
use pyo3::create_exception;
use pyo3::exceptions::{PyException, PyKeyboardInterrupt};
use pyo3::prelude::*;

create_exception!(
    ara3c,
    Error,
    PyException,
    "An ara3c error: bad input, a missing or corrupt run, an environment that refused a step. The message is the CLI's one line."
);

/// The library's error as a Python exception: an interrupted work as KeyboardInterrupt, any
/// other as `ara3c.Error` with the CLI's one-line message.
pub(crate) fn py_err(e: anyhow::Error) -> PyErr {
    if e.downcast_ref::<interrupt::Interrupted>().is_some() {
        PyKeyboardInterrupt::new_err(format!("{e:#}"))
    } else {
        Error::new_err(format!("{e:#}"))
    }
}
