//! dm_env_rpc tensors ↔ Rust values, with every check a message from the network needs.
//!
//! Why by hand: the reference implementation's `tensor_utils` is Python/NumPy; no Rust crate
//! implements dm_env_rpc's tensor rules (row-major payload, one `-1` dimension inferred from the
//! payload, a one-element payload broadcast to the shape). These functions are the only place
//! that reads a tensor, so a NaN, a wrong dtype or a wrong shape is refused here, once, with a
//! message that names the tensor.

use super::proto::tensor::{self, Payload};
use super::proto::tensor_spec::{value, Value};
use super::proto::{DataType, Tensor, TensorSpec};

/// The largest tensor we accept (elements): far above any action or setting we use, far below
/// what could exhaust memory when a one-element payload is broadcast to a claimed shape.
pub const MAX_ELEMENTS: usize = 1 << 16;

/// A 1-D double tensor of `values` (shape `[n]`).
pub fn doubles(values: &[f64]) -> Tensor {
    Tensor {
        shape: vec![values.len() as i32],
        payload: Some(Payload::Doubles(tensor::DoubleArray {
            array: values.to_vec(),
        })),
    }
}

/// A scalar double tensor (shape `[]`).
pub fn scalar(value: f64) -> Tensor {
    Tensor {
        shape: vec![],
        payload: Some(Payload::Doubles(tensor::DoubleArray { array: vec![value] })),
    }
}

/// A scalar uint64 tensor (seeds).
pub fn scalar_u64(value: u64) -> Tensor {
    Tensor {
        shape: vec![],
        payload: Some(Payload::Uint64s(tensor::Uint64Array { array: vec![value] })),
    }
}

/// A scalar string tensor.
pub fn string(value: &str) -> Tensor {
    Tensor {
        shape: vec![],
        payload: Some(Payload::Strings(tensor::StringArray {
            array: vec![value.to_string()],
        })),
    }
}

/// A spec for a double tensor of shape `shape` with optional per-element bounds.
pub fn double_spec(name: &str, shape: &[i32], bounds: Option<(Vec<f64>, Vec<f64>)>) -> TensorSpec {
    let (min, max) = match bounds {
        Some((lo, hi)) => (Some(double_value(lo)), Some(double_value(hi))),
        None => (None, None),
    };
    TensorSpec {
        name: name.to_string(),
        shape: shape.to_vec(),
        dtype: DataType::Double as i32,
        min,
        max,
    }
}

fn double_value(v: Vec<f64>) -> Value {
    Value {
        payload: Some(value::Payload::Doubles(tensor::DoubleArray { array: v })),
    }
}

/// The bounds of a double spec, one value per element (a one-value bound is broadcast).
pub fn spec_bounds(spec: &TensorSpec, elements: usize) -> Option<(Vec<f64>, Vec<f64>)> {
    let get = |v: &Option<Value>| match v.as_ref()?.payload.as_ref()? {
        value::Payload::Doubles(d) => Some(d.array.clone()),
        value::Payload::Floats(f) => Some(f.array.iter().map(|&x| x as f64).collect()),
        value::Payload::Int64s(i) => Some(i.array.iter().map(|&x| x as f64).collect()),
        _ => None,
    };
    let widen = |v: Vec<f64>| match v.len() {
        1 => Some(vec![v[0]; elements]),
        n if n == elements => Some(v),
        _ => None,
    };
    Some((widen(get(&spec.min)?)?, widen(get(&spec.max)?)?))
}

/// The name of a payload's element type, for messages.
pub fn payload_name(p: &Option<Payload>) -> &'static str {
    match p {
        None => "no payload",
        Some(Payload::Floats(_)) => "float",
        Some(Payload::Doubles(_)) => "double",
        Some(Payload::Int8s(_)) => "int8",
        Some(Payload::Int32s(_)) => "int32",
        Some(Payload::Int64s(_)) => "int64",
        Some(Payload::Uint8s(_)) => "uint8",
        Some(Payload::Uint32s(_)) => "uint32",
        Some(Payload::Uint64s(_)) => "uint64",
        Some(Payload::Bools(_)) => "bool",
        Some(Payload::Strings(_)) => "string",
        Some(Payload::Protos(_)) => "proto",
    }
}

/// Number of elements in a payload.
fn payload_len(p: &Payload) -> usize {
    match p {
        Payload::Floats(a) => a.array.len(),
        Payload::Doubles(a) => a.array.len(),
        Payload::Int8s(a) => a.array.len(),
        Payload::Int32s(a) => a.array.len(),
        Payload::Int64s(a) => a.array.len(),
        Payload::Uint8s(a) => a.array.len(),
        Payload::Uint32s(a) => a.array.len(),
        Payload::Uint64s(a) => a.array.len(),
        Payload::Bools(a) => a.array.len(),
        Payload::Strings(a) => a.array.len(),
        Payload::Protos(a) => a.array.len(),
    }
}

/// The tensor's shape with its `-1` dimension (if any) resolved, and whether the payload is one
/// element to broadcast. Errors name `what`.
pub fn resolve_shape(t: &Tensor, what: &str) -> Result<(Vec<usize>, bool), String> {
    let p = t
        .payload
        .as_ref()
        .ok_or_else(|| format!("{what}: the tensor has no payload"))?;
    let len = payload_len(p);
    let negative = t.shape.iter().filter(|&&d| d < 0).count();
    if negative > 1 {
        return Err(format!(
            "{what}: shape {:?} has more than one negative (inferred) dimension",
            t.shape
        ));
    }
    let known: usize = t
        .shape
        .iter()
        .filter(|&&d| d >= 0)
        .try_fold(1usize, |acc, &d| acc.checked_mul(d as usize))
        .filter(|&n| n <= MAX_ELEMENTS)
        .ok_or_else(|| format!("{what}: shape {:?} is too large", t.shape))?;
    let mut shape: Vec<usize> = t.shape.iter().map(|&d| d.max(0) as usize).collect();
    if negative == 1 {
        // The inferred dimension takes what the payload holds beyond the known dimensions.
        let inferred = if known == 0 || !len.is_multiple_of(known) {
            return Err(format!(
                "{what}: {len} element(s) do not fill shape {:?}",
                t.shape
            ));
        } else {
            len / known
        };
        let i = t.shape.iter().position(|&d| d < 0).unwrap_or(0);
        shape[i] = inferred;
        return Ok((shape, false));
    }
    if len == known {
        Ok((shape, false))
    } else if len == 1 {
        Ok((shape, true))
    } else {
        Err(format!(
            "{what}: {len} element(s) do not match shape {:?} ({known} element(s))",
            t.shape
        ))
    }
}

/// Reads a double tensor that must have exactly `spec_shape`, finite values, inside `bounds`
/// (inclusive, per element), into `out` (resized to the element count).
pub fn read_doubles(
    t: &Tensor,
    what: &str,
    spec_shape: &[usize],
    bounds: Option<(&[f64], &[f64])>,
    out: &mut Vec<f64>,
) -> Result<(), String> {
    let values = match &t.payload {
        Some(Payload::Doubles(d)) => &d.array,
        other => {
            return Err(format!(
                "{what}: expected a double tensor, got {}",
                payload_name(other)
            ))
        }
    };
    let (shape, broadcast) = resolve_shape(t, what)?;
    if shape != spec_shape {
        return Err(format!(
            "{what}: shape {:?} does not match the spec's {:?}",
            t.shape, spec_shape
        ));
    }
    let n: usize = spec_shape.iter().product();
    out.clear();
    if broadcast {
        out.resize(n, values[0]);
    } else {
        out.extend_from_slice(values);
    }
    for (i, &v) in out.iter().enumerate() {
        if !v.is_finite() {
            return Err(format!(
                "{what}: value {i} is {v} (must be a finite number)"
            ));
        }
        if let Some((lo, hi)) = bounds {
            if v < lo[i] || v > hi[i] {
                return Err(format!(
                    "{what}: value {i} is {v}, outside the spec's bounds [{}, {}]",
                    lo[i], hi[i]
                ));
            }
        }
    }
    Ok(())
}

/// A world or reset setting as a TOML value, so that the environment's serde config decides
/// whether it fits (scalars as numbers, strings or booleans; 1-D numeric tensors as arrays).
pub fn setting_value(t: &Tensor, name: &str) -> Result<toml::Value, String> {
    let what = format!("setting `{name}`");
    let (shape, broadcast) = resolve_shape(t, &what)?;
    let n: usize = shape.iter().product();
    if shape.len() > 1 {
        return Err(format!(
            "{what}: expected a scalar or a 1-D tensor, got shape {:?}",
            t.shape
        ));
    }
    let float = |x: f64| {
        if x.is_finite() {
            Ok(toml::Value::Float(x))
        } else {
            Err(format!("{what}: {x} is not a finite number"))
        }
    };
    let int = |x: i128| {
        i64::try_from(x)
            .map(toml::Value::Integer)
            .map_err(|_| format!("{what}: {x} is too large"))
    };
    let items: Vec<toml::Value> = match &t.payload {
        Some(Payload::Doubles(a)) => a
            .array
            .iter()
            .map(|&x| float(x))
            .collect::<Result<_, _>>()?,
        Some(Payload::Floats(a)) => a
            .array
            .iter()
            .map(|&x| float(x as f64))
            .collect::<Result<_, _>>()?,
        Some(Payload::Int32s(a)) => a
            .array
            .iter()
            .map(|&x| int(x.into()))
            .collect::<Result<_, _>>()?,
        Some(Payload::Int64s(a)) => a
            .array
            .iter()
            .map(|&x| int(x.into()))
            .collect::<Result<_, _>>()?,
        Some(Payload::Uint32s(a)) => a
            .array
            .iter()
            .map(|&x| int(x.into()))
            .collect::<Result<_, _>>()?,
        Some(Payload::Uint64s(a)) => a
            .array
            .iter()
            .map(|&x| int(x.into()))
            .collect::<Result<_, _>>()?,
        Some(Payload::Int8s(a)) => a
            .array
            .iter()
            .map(|&x| int((x as i8).into()))
            .collect::<Result<_, _>>()?,
        Some(Payload::Uint8s(a)) => a
            .array
            .iter()
            .map(|&x| int(x.into()))
            .collect::<Result<_, _>>()?,
        Some(Payload::Bools(a)) => a.array.iter().map(|&x| toml::Value::Boolean(x)).collect(),
        Some(Payload::Strings(a)) => a
            .array
            .iter()
            .map(|x| toml::Value::String(x.clone()))
            .collect(),
        other => {
            return Err(format!(
                "{what}: {} tensors are not settings",
                payload_name(other)
            ))
        }
    };
    if shape.is_empty() {
        return items
            .into_iter()
            .next()
            .ok_or_else(|| format!("{what}: the tensor is empty"));
    }
    Ok(toml::Value::Array(if broadcast {
        vec![items[0].clone(); n]
    } else {
        items
    }))
}

/// Reads `n` numbers (any numeric dtype; float32 and integers convert exactly to f64) from a
/// tensor of shape `[n]`, or `[]` when `n` is 1, into `out`. For observations, whose dtype the
/// server chooses (Gymnasium's are float32).
pub fn read_numbers(t: &Tensor, what: &str, n: usize, out: &mut Vec<f64>) -> Result<(), String> {
    let (shape, broadcast) = resolve_shape(t, what)?;
    if !(shape == [n] || (shape.is_empty() && n == 1)) {
        return Err(format!("{what}: shape {:?}, expected [{n}]", t.shape));
    }
    out.clear();
    match &t.payload {
        Some(Payload::Doubles(a)) => out.extend_from_slice(&a.array),
        Some(Payload::Floats(a)) => out.extend(a.array.iter().map(|&x| x as f64)),
        Some(Payload::Int32s(a)) => out.extend(a.array.iter().map(|&x| x as f64)),
        Some(Payload::Int64s(a)) => out.extend(a.array.iter().map(|&x| x as f64)),
        Some(Payload::Uint32s(a)) => out.extend(a.array.iter().map(|&x| x as f64)),
        Some(Payload::Uint64s(a)) => out.extend(a.array.iter().map(|&x| x as f64)),
        Some(Payload::Int8s(a)) => out.extend(a.array.iter().map(|&x| x as i8 as f64)),
        Some(Payload::Uint8s(a)) => out.extend(a.array.iter().map(|&x| x as f64)),
        other => {
            return Err(format!(
                "{what}: expected numbers, got {}",
                payload_name(other)
            ))
        }
    }
    if broadcast {
        let v = out[0];
        out.resize(n, v);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(shape: Vec<i32>, v: Vec<f64>) -> Tensor {
        Tensor {
            shape,
            payload: Some(Payload::Doubles(tensor::DoubleArray { array: v })),
        }
    }

    #[test]
    fn shapes_follow_dm_env_rpc_rules() {
        let mut out = vec![];
        let b = [-2.0, -2.0];
        let h = [2.0, 2.0];
        let read = |x: &Tensor, out: &mut Vec<f64>| read_doubles(x, "a", &[2], Some((&b, &h)), out);
        read(&t(vec![2], vec![1.0, -1.0]), &mut out).unwrap();
        assert_eq!(out, [1.0, -1.0]);
        // One element broadcasts; -1 is inferred.
        read(&t(vec![2], vec![0.5]), &mut out).unwrap();
        assert_eq!(out, [0.5, 0.5]);
        read(&t(vec![-1], vec![0.5, 0.25]), &mut out).unwrap();
        for (bad, needle) in [
            (t(vec![2, 1], vec![1.0, 1.0]), "shape"),
            (t(vec![], vec![1.0]), "shape"),
            (t(vec![3], vec![1.0, 1.0]), "do not match"),
            (t(vec![-1, -1], vec![1.0, 1.0]), "more than one negative"),
            (t(vec![2], vec![f64::NAN, 0.0]), "finite"),
            (t(vec![2], vec![0.0, 2.5]), "bounds"),
            (t(vec![i32::MAX, i32::MAX], vec![1.0]), "too large"),
        ] {
            let e = read(&bad, &mut out).unwrap_err();
            assert!(e.contains(needle), "{e}");
        }
        let f = Tensor {
            shape: vec![2],
            payload: Some(Payload::Floats(tensor::FloatArray {
                array: vec![0.0, 0.0],
            })),
        };
        assert!(read(&f, &mut out).unwrap_err().contains("double"));
    }
}
