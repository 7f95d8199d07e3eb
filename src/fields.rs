//! Named settings, declared once: a field's name, meaning, kind and default.
//!
//! Why: the training config, every environment's parameters and the perturbation wrappers are
//! each a serde struct read from TOML. Their command-line flags, `ara3c env list` and sweeps are
//! derived from a `&[Field]` table that sits beside the struct, so adding a field is one line
//! there and one in the table, never a third list in the command line. A flag's text becomes a
//! [`toml::Value`] (by the field's [`Kind`]) and is merged over the TOML like any other key, so
//! serde stays the one place that decides whether a value fits the struct.

use std::fmt;

/// How a field's text on the command line becomes a TOML value.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// A number (may be negative).
    Float,
    /// A whole number ≥ 0.
    Int,
    /// A switch: given means true.
    Bool,
    /// Free text (enum values, names).
    Text,
    /// A directory path (`--tensorboard DIR`); empty = none.
    Dir,
    /// `LOW,HIGH`: two numbers.
    Range,
    /// A comma-separated list of whole numbers; `none` or empty = no entries.
    IntList,
    /// A value with its own syntax that the struct parses from a string (e.g. an impact
    /// `FORCE@STEP:STEPS`, or `none`): passed on as text.
    Parsed,
}

/// One named setting.
#[derive(Clone, Debug, PartialEq)]
pub struct Field {
    /// The TOML key (snake_case); the flag is its kebab-case form.
    pub name: &'static str,
    /// One line: what it means, with units.
    pub help: &'static str,
    pub kind: Kind,
    /// The default as it would be written on the command line (`none` for an absent value).
    pub default: String,
}

impl Field {
    pub fn new(
        name: &'static str,
        kind: Kind,
        default: impl fmt::Display,
        help: &'static str,
    ) -> Self {
        Field {
            name,
            help,
            kind,
            default: default.to_string(),
        }
    }

    /// `--end-mass` for `end_mass`.
    pub fn flag(&self) -> String {
        self.name.replace('_', "-")
    }

    /// The value a flag's text stands for; the error says what was expected.
    pub fn to_value(&self, text: &str) -> Result<toml::Value, String> {
        to_value(self.kind, text).map_err(|why| format!("--{}: {why}", self.flag()))
    }
}

/// Converts command-line text to the TOML value of a field of kind `kind`.
pub fn to_value(kind: Kind, text: &str) -> Result<toml::Value, String> {
    let t = text.trim();
    let number = |s: &str| -> Result<f64, String> {
        s.trim()
            .parse::<f64>()
            .map_err(|_| format!("`{s}` is not a number"))
    };
    Ok(match kind {
        Kind::Float => toml::Value::Float(number(t)?),
        Kind::Int => toml::Value::Integer(
            t.parse::<u64>()
                .ok()
                .and_then(|n| i64::try_from(n).ok())
                .ok_or_else(|| format!("`{t}` is not a whole number in 0..={}", i64::MAX))?,
        ),
        Kind::Bool => toml::Value::Boolean(match t {
            "" | "true" => true,
            "false" => false,
            _ => return Err(format!("`{t}` is not true or false")),
        }),
        Kind::Range => {
            let bad = || format!("`{t}` is not a range LOW,HIGH, e.g. -0.1,0.1");
            let (lo, hi) = t.split_once(',').ok_or_else(bad)?;
            let (lo, hi) = (
                number(lo).map_err(|_| bad())?,
                number(hi).map_err(|_| bad())?,
            );
            toml::Value::Array(vec![toml::Value::Float(lo), toml::Value::Float(hi)])
        }
        Kind::IntList => {
            if t.is_empty() || t == "none" {
                toml::Value::Array(vec![])
            } else {
                let items = t
                    .split(',')
                    .map(|x| x.trim().parse::<u32>().map(|n| toml::Value::Integer(n.into())))
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(|_| {
                        format!("`{t}` is not a comma-separated list of whole numbers, e.g. 200 or 64,64")
                    })?;
                toml::Value::Array(items)
            }
        }
        Kind::Text | Kind::Dir | Kind::Parsed => toml::Value::String(t.to_string()),
    })
}

/// Merges `from` into `into`: keys `from` sets replace `into`'s, tables merge key by key.
pub fn merge(into: &mut toml::Table, from: toml::Table) {
    for (k, v) in from {
        match (into.get_mut(&k), v) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
            (_, v) => {
                into.insert(k, v);
            }
        }
    }
}

/// The field called `name`, or an error listing the known ones (`what` names the table).
pub fn find<'a>(fields: &'a [Field], name: &str, what: &str) -> Result<&'a Field, String> {
    fields.iter().find(|f| f.name == name).ok_or_else(|| {
        let names: Vec<&str> = fields.iter().map(|f| f.name).collect();
        format!("{what} has no field `{name}` (known: {})", names.join(", "))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_becomes_typed_values() {
        assert_eq!(
            to_value(Kind::Float, "-0.5").unwrap(),
            toml::Value::Float(-0.5)
        );
        assert_eq!(to_value(Kind::Int, "7").unwrap(), toml::Value::Integer(7));
        assert!(to_value(Kind::Int, "-7").is_err());
        assert_eq!(
            to_value(Kind::Range, "-0.1, 0.1").unwrap(),
            toml::Value::Array(vec![toml::Value::Float(-0.1), toml::Value::Float(0.1)])
        );
        assert_eq!(
            to_value(Kind::IntList, "none").unwrap(),
            toml::Value::Array(vec![])
        );
        assert!(to_value(Kind::IntList, "64,x").is_err());
        assert_eq!(
            to_value(Kind::Parsed, "none").unwrap(),
            toml::Value::String("none".into())
        );
        let f = Field::new("end_mass", Kind::Float, 0.0, "kg");
        assert_eq!(f.flag(), "end-mass");
        assert!(f.to_value("heavy").unwrap_err().contains("--end-mass"));
    }

    #[test]
    fn merge_replaces_keys_and_merges_tables() {
        let mut a: toml::Table = toml::from_str("x = 1\n[t]\ny = 2\nz = 3").unwrap();
        let b: toml::Table = toml::from_str("x = 5\n[t]\nz = 4").unwrap();
        merge(&mut a, b);
        let want: toml::Table = toml::from_str("x = 5\n[t]\ny = 2\nz = 4").unwrap();
        assert_eq!(a, want);
    }
}
