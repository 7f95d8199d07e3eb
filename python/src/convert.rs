//! Conversions between Python values and the library's: settings dicts as TOML, results as
//! plain Python objects, policy choices.

use crate::errors::Error;
use ara3c::run::policy::PolicyChoice;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};

/// A Python value as TOML: bool, int, float, str, list/tuple, dict; anything else (a path, a
/// numpy scalar) by `float()` or `str()` where that is what it is.
fn to_toml(v: &Bound<'_, PyAny>, key: &str) -> PyResult<toml::Value> {
    if v.is_instance_of::<PyBool>() {
        return Ok(toml::Value::Boolean(v.extract()?));
    }
    if v.is_instance_of::<PyInt>() {
        return Ok(toml::Value::Integer(v.extract().map_err(|_| {
            PyValueError::new_err(format!("`{key}`: the integer is too large"))
        })?));
    }
    if v.is_instance_of::<PyFloat>() {
        return Ok(toml::Value::Float(v.extract()?));
    }
    if v.is_instance_of::<PyString>() {
        return Ok(toml::Value::String(v.extract()?));
    }
    if let Ok(d) = v.cast::<PyDict>() {
        return Ok(toml::Value::Table(dict_to_toml(d)?));
    }
    if v.is_instance_of::<PyList>() || v.is_instance_of::<PyTuple>() {
        let items: PyResult<Vec<_>> = v.try_iter()?.map(|i| to_toml(&i?, key)).collect();
        return Ok(toml::Value::Array(items?));
    }
    if v.hasattr("__fspath__")? {
        return Ok(toml::Value::String(v.str()?.extract()?));
    }
    // numpy scalars and other numbers.
    if v.hasattr("__index__")? {
        return Ok(toml::Value::Integer(
            v.call_method0("__index__")?.extract()?,
        ));
    }
    if v.hasattr("__float__")? {
        return Ok(toml::Value::Float(v.call_method0("__float__")?.extract()?));
    }
    Err(PyValueError::new_err(format!(
        "`{key}`: a {} cannot be a setting (use a number, string, bool, list or dict)",
        v.get_type().name()?
    )))
}

pub(crate) fn dict_to_toml(d: &Bound<'_, PyDict>) -> PyResult<toml::Table> {
    let mut out = toml::Table::new();
    for (k, v) in d.iter() {
        let key: String = k
            .extract()
            .map_err(|_| PyValueError::new_err("setting names must be strings"))?;
        if v.is_none() {
            continue;
        }
        let value = to_toml(&v, &key)?;
        out.insert(key, value);
    }
    Ok(out)
}

pub(crate) fn opt_table(d: Option<&Bound<'_, PyDict>>) -> PyResult<toml::Table> {
    d.map(dict_to_toml)
        .transpose()
        .map(Option::unwrap_or_default)
}

/// Serialisable data as plain Python objects (through JSON, which is what the CLI's `--json`
/// prints, so the two agree key for key).
pub(crate) fn to_py<'py>(
    py: Python<'py>,
    value: &impl serde::Serialize,
) -> PyResult<Bound<'py, PyAny>> {
    let text = serde_json::to_string(value)
        .map_err(|e| PyRuntimeError::new_err(format!("cannot convert a result: {e}")))?;
    py.import("json")?.call_method1("loads", (text,))
}

pub(crate) fn choice(text: Option<&str>) -> PyResult<Option<PolicyChoice>> {
    text.map(|t| {
        t.parse::<PolicyChoice>()
            .map_err(|e| Error::new_err(e.to_string()))
    })
    .transpose()
}
