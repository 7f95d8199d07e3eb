//! An environment's parameters as the generic layers carry them: a TOML table whose fields only
//! the environment knows.
//!
//! Why a table and not a struct: the config, evaluation settings, sweeps, the command line and
//! the policy metadata must pass any environment's parameters through without knowing them (a
//! new environment brings its own). Each environment deserialises its own struct from the table
//! with [`EnvParams::parse`], which checks the keys against the environment's field table, so a
//! typo is an error that names the key and the environment, as `deny_unknown_fields` would.
//! Keys not given take the environment's defaults, so an empty table means "the defaults".

use super::EnvError;
use crate::fields::Field;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

/// An environment's parameters (`[physics]` in a config file), by name.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct EnvParams(pub toml::Table);

impl EnvParams {
    /// No parameters given: every one takes the environment's default.
    pub fn new() -> Self {
        Self::default()
    }

    /// The parameters a serialisable struct holds (e.g. a `PendulumConfig` built in code).
    pub fn of<T: Serialize>(value: &T) -> Self {
        // A parameter struct is plain data (numbers, strings, arrays): it always fits a table.
        EnvParams(toml::Table::try_from(value).unwrap_or_default())
    }

    pub fn get(&self, key: &str) -> Option<&toml::Value> {
        self.0.get(key)
    }

    /// Sets one parameter (a sweep moves one this way).
    pub fn set(&mut self, key: &str, value: impl Into<toml::Value>) {
        self.0.insert(key.to_string(), value.into());
    }

    /// Merges `overrides` over these parameters: keys it sets replace ours.
    pub fn merge(&mut self, overrides: toml::Table) {
        crate::fields::merge(&mut self.0, overrides);
    }

    /// Deserialises environment `env`'s parameter struct `T` (which must be
    /// `#[serde(default)]`). A key that is neither in `fields` nor one of `aliases` is an error
    /// naming it and the environment; so is a value of the wrong type.
    pub fn parse<T: DeserializeOwned>(
        &self,
        env: &str,
        fields: &[Field],
        aliases: &[&str],
    ) -> Result<T, EnvError> {
        for (key, value) in &self.0 {
            if !fields.iter().any(|f| f.name == key) && !aliases.contains(&key.as_str()) {
                let known: Vec<&str> = fields.iter().map(|f| f.name).collect();
                let known = if known.is_empty() {
                    "it takes none".to_string()
                } else {
                    format!("known: {}", known.join(", "))
                };
                return Err(EnvError::InvalidParameter {
                    name: key.clone(),
                    reason: format!("{env} has no such parameter ({known})"),
                });
            }
            // One key at a time, so that a type error names its key (serde's does not).
            let single = toml::Table::from_iter([(key.clone(), value.clone())]);
            if let Err(e) = toml::Value::Table(single).try_into::<T>() {
                return Err(EnvError::InvalidParameter {
                    name: key.clone(),
                    reason: format!("{env}: {}", e.message().trim()),
                });
            }
        }
        toml::Value::Table(self.0.clone())
            .try_into::<T>()
            .map_err(|e| EnvError::InvalidParameter {
                name: "physics".into(),
                reason: format!("{env}: {}", e.message().trim()),
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fields::Kind;

    #[derive(Debug, Default, PartialEq, Deserialize, Serialize)]
    #[serde(default, deny_unknown_fields)]
    struct P {
        #[serde(alias = "l")]
        length: f64,
        n: u32,
    }

    fn fields() -> Vec<Field> {
        vec![
            Field::new("length", Kind::Float, 1.0, "m"),
            Field::new("n", Kind::Int, 0, "count"),
        ]
    }

    #[test]
    fn parses_known_keys_and_names_bad_ones() {
        let mut p = EnvParams::new();
        p.set("l", 2.0);
        assert_eq!(
            p.parse::<P>("toy", &fields(), &["l"]).unwrap(),
            P { length: 2.0, n: 0 }
        );
        p.set("mass", 1.0);
        let err = p
            .parse::<P>("toy", &fields(), &["l"])
            .unwrap_err()
            .to_string();
        assert!(err.contains("`mass`") && err.contains("toy"), "{err}");
        let mut p = EnvParams::new();
        p.set("n", "many");
        let err = p.parse::<P>("toy", &fields(), &[]).unwrap_err().to_string();
        assert!(err.contains("`n`") && err.contains("toy"), "{err}");
    }

    #[test]
    fn round_trips_a_struct() {
        let p = EnvParams::of(&P { length: 3.0, n: 2 });
        assert_eq!(
            p.parse::<P>("toy", &fields(), &[]).unwrap(),
            P { length: 3.0, n: 2 }
        );
    }
}
