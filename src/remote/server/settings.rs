//! World settings: checked and split (seed, difficulty, perturbations, parameters), then merged
//! over the served parameters and checked by building the environment.

use super::fail::{fail, Fail, INVALID_ARGUMENT};
use crate::env::params::EnvParams;
use crate::env::perturb::Perturbations;
use crate::env::{registry, Env};
use crate::remote::proto::Tensor;
use crate::remote::tensors;
use std::collections::HashMap;

/// World settings: the world-level ones (`seed`, `difficulty`), perturbation overrides (a
/// name of the `Perturbations` table) and parameter overrides (every other name: the
/// environment judges them when the world is built).
pub(super) struct Settings {
    pub(super) seed: Option<u64>,
    pub(super) difficulty: Option<f64>,
    pub(super) physics: toml::Table,
    pub(super) perturb: toml::Table,
}

/// Splits settings into seed, difficulty, perturbations and physics. `allow_physics = false`
/// refuses the last two (Reset carries only per-sequence settings).
pub(super) fn parse_settings(
    raw: &HashMap<String, Tensor>,
    allow_physics: bool,
) -> Result<Settings, Fail> {
    let mut s = Settings {
        seed: None,
        difficulty: None,
        physics: toml::Table::new(),
        perturb: toml::Table::new(),
    };
    let perturb_fields = Perturbations::fields();
    let mut keys: Vec<&String> = raw.keys().collect();
    keys.sort();
    for name in keys {
        // A seed is a u64 (the trainer's are drawn over the whole range); TOML integers stop
        // at i64::MAX, so a uint64 seed is taken as it is.
        if let (
            "seed",
            Some(crate::remote::proto::tensor::Payload::Uint64s(
                crate::remote::proto::tensor::Uint64Array { array },
            )),
        ) = (name.as_str(), &raw[name].payload)
        {
            if let ([seed], true) = (array.as_slice(), raw[name].shape.iter().all(|&d| d == 1)) {
                s.seed = Some(*seed);
                continue;
            }
        }
        let v = tensors::setting_value(&raw[name], name).map_err(|e| Fail(INVALID_ARGUMENT, e))?;
        match (name.as_str(), v) {
            ("seed", toml::Value::Integer(i)) if i >= 0 => s.seed = Some(i as u64),
            ("seed", v) => {
                return fail(
                    INVALID_ARGUMENT,
                    format!("setting `seed`: expected a whole number >= 0, got {v}"),
                )
            }
            ("difficulty", toml::Value::Float(d)) => s.difficulty = Some(d),
            ("difficulty", toml::Value::Integer(d)) => s.difficulty = Some(d as f64),
            ("difficulty", v) => {
                return fail(
                    INVALID_ARGUMENT,
                    format!("setting `difficulty`: expected a number, got {v}"),
                )
            }
            (other, _) if !allow_physics => {
                return fail(
                    INVALID_ARGUMENT,
                    format!("unknown setting `{other}` (this request takes seed and difficulty)"),
                )
            }
            (name, v) if perturb_fields.iter().any(|f| f.name == name) => {
                s.perturb.insert(name.to_string(), v);
            }
            (name, v) => {
                s.physics.insert(name.to_string(), v);
            }
        }
    }
    Ok(s)
}

/// Builds a world's environment: `base` parameters with the setting overrides merged over them
/// (the environment names an unknown key or a bad value when it is built), `perturb` with its
/// overrides, at `difficulty`. Returns what was built and the merged settings; on error nothing
/// has changed.
pub(super) fn build(
    env: &str,
    base: (&EnvParams, &Perturbations),
    overrides: (toml::Table, toml::Table),
    difficulty: f64,
) -> Result<(Box<dyn Env>, EnvParams, Perturbations), Fail> {
    let invalid =
        |e: crate::env::EnvError| Fail(INVALID_ARGUMENT, format!("invalid world setting: {e}"));
    let mut physics = base.0.clone();
    physics.merge(overrides.0);
    let perturb = base.1.merged(&overrides.1).map_err(invalid)?;
    let built = registry::make(env, &physics, &perturb, difficulty).map_err(invalid)?;
    Ok((built, physics, perturb))
}
