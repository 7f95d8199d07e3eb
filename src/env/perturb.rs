//! Perturbations that are not an environment's physics: sensor and actuator noise, an external
//! impact, and observation / action delays. `[perturb]` in a config file, the same flags on every
//! command, and the same sweepable names on every environment.
//!
//! Why apart from the physics: they describe what happens *between* the agent and the system
//! (or a push from outside), so they apply to any environment, and they are implemented once as
//! wrappers ([`super::wrappers`]) instead of once per environment. With every perturbation off,
//! [`Perturbations::wrap`] returns the environment as it is, so the reference dynamics run
//! unwrapped (the golden checks stay bit for bit).

use super::impact::optional_impact;
pub use super::impact::Impact;
use super::wrappers::{ActionDelay, ActuatorGain, ActuatorNoise, ImpactForce, ObsDelay, ObsNoise};
use super::{Env, EnvError};
use crate::checks;
use crate::fields::{Field, Kind};
use serde::{Deserialize, Serialize};

/// The perturbations of an episode; all off by default.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Perturbations {
    /// Std of Gaussian noise added to each observation value (sensor noise).
    pub obs_noise: f64,
    /// Std of Gaussian noise added to each protagonist action value before the actuator (the
    /// paper's "system inherent noise").
    pub actuator_noise: f64,
    /// The motor delivers this fraction of the protagonist's command (1 = a healthy motor;
    /// 0.8 = gain loss to 80 %). The robustness card's actuator test.
    pub actuator_gain: f64,
    /// An external force over a step range.
    #[serde(with = "optional_impact")]
    pub impact: Option<Impact>,
    /// The agent sees the observation of this many steps ago.
    pub obs_delay: usize,
    /// The protagonist's action reaches the system this many steps late.
    pub action_delay: usize,
}

impl Default for Perturbations {
    fn default() -> Self {
        Perturbations {
            obs_noise: 0.0,
            actuator_noise: 0.0,
            actuator_gain: 1.0,
            impact: None,
            obs_delay: 0,
            action_delay: 0,
        }
    }
}

fn invalid(name: &str, reason: impl Into<String>) -> EnvError {
    EnvError::InvalidPerturbation {
        name: name.to_string(),
        reason: reason.into(),
    }
}

/// Delays longer than this are surely a typo (and would hold large buffers).
pub const MAX_DELAY: usize = 10_000;

impl Perturbations {
    /// The field table: flags, `ara3c env list` and sweeps are derived from it.
    pub fn fields() -> Vec<Field> {
        vec![
            Field::new(
                "obs_noise",
                Kind::Float,
                0,
                "std of Gaussian noise on each observation value",
            ),
            Field::new(
                "actuator_noise",
                Kind::Float,
                0,
                "std of Gaussian noise on each protagonist action value",
            ),
            Field::new(
                "actuator_gain",
                Kind::Float,
                1,
                "fraction of the protagonist's command the motor delivers (1 = healthy)",
            ),
            Field::new(
                "impact",
                Kind::Parsed,
                "none",
                "external force FORCE@STEP:STEPS, e.g. 6@100:5 (bypasses the actuator)",
            ),
            Field::new(
                "obs_delay",
                Kind::Int,
                0,
                "steps by which observations arrive late",
            ),
            Field::new(
                "action_delay",
                Kind::Int,
                0,
                "steps by which the protagonist's actions arrive late",
            ),
        ]
    }

    /// Checks every value; the error names the first invalid one.
    pub fn validate(&self) -> Result<(), EnvError> {
        let non_negative = [
            ("obs_noise", self.obs_noise),
            ("actuator_noise", self.actuator_noise),
            ("actuator_gain", self.actuator_gain),
        ];
        if let Some((name, why)) = checks::first_negative(&non_negative) {
            return Err(invalid(name, why));
        }
        if let Some(i) = &self.impact {
            if !i.force.is_finite() {
                return Err(invalid("impact", "the force must be finite numbers"));
            }
            if i.steps == 0 {
                return Err(invalid("impact", "0 steps push nothing (at least 1)"));
            }
        }
        for (name, k) in [
            ("obs_delay", self.obs_delay),
            ("action_delay", self.action_delay),
        ] {
            if k > MAX_DELAY {
                return Err(invalid(name, format!("at most {MAX_DELAY} steps, got {k}")));
            }
        }
        Ok(())
    }

    /// Whether every perturbation is off (then nothing wraps the environment).
    pub fn is_none(&self) -> bool {
        *self == Perturbations::default()
    }

    /// Sets float field `name` to `value` (what a sweep does); the error lists the float fields.
    pub fn set_float(&mut self, name: &str, value: f64) -> Result<(), EnvError> {
        // By the field table, not a list kept here: a new float perturbation is sweepable as
        // soon as its field is declared.
        let fields = Self::fields();
        match fields.iter().find(|f| f.name == name) {
            Some(f) if f.kind == crate::fields::Kind::Float => {
                let table = toml::Table::from_iter([(name.to_string(), toml::Value::Float(value))]);
                *self = self.merged(&table)?;
                Ok(())
            }
            _ => {
                let floats: Vec<&str> = fields
                    .iter()
                    .filter(|f| f.kind == crate::fields::Kind::Float)
                    .map(|f| f.name)
                    .collect();
                Err(invalid(
                    name,
                    format!("not a numeric perturbation ({})", floats.join(", ")),
                ))
            }
        }
    }

    /// Merges `overrides` (a `[perturb]` table, e.g. from flags) over these perturbations.
    pub fn merged(&self, overrides: &toml::Table) -> Result<Perturbations, EnvError> {
        let mut table = toml::Table::try_from(self).unwrap_or_default();
        for (key, value) in overrides {
            table.insert(key.clone(), value.clone());
            // One key at a time, so that the error names the key.
            toml::Value::Table(table.clone())
                .try_into::<Perturbations>()
                .map_err(|e| invalid(key, e.message().trim().to_string()))?;
        }
        toml::Value::Table(table)
            .try_into()
            .map_err(|e| invalid("perturb", e.message().trim().to_string()))
    }

    /// Wraps `env` in the active perturbations, innermost first: the impact (a force on the
    /// system), the actuator's gain (the motor's strength), actuator noise (at the motor), observation noise (at the sensor), then the
    /// delays (in transit between agent and system). With none active `env` is returned as is.
    pub fn wrap(&self, env: Box<dyn Env>) -> Result<Box<dyn Env>, EnvError> {
        self.validate()?;
        let mut env = env;
        if let Some(impact) = self.impact {
            env = Box::new(ImpactForce::new(env, impact)?);
        }
        if self.actuator_gain != 1.0 {
            env = Box::new(ActuatorGain::new(env, self.actuator_gain)?);
        }
        if self.actuator_noise > 0.0 {
            env = Box::new(ActuatorNoise::new(env, self.actuator_noise)?);
        }
        if self.obs_noise > 0.0 {
            env = Box::new(ObsNoise::new(env, self.obs_noise)?);
        }
        if self.action_delay > 0 {
            env = Box::new(ActionDelay::new(env, self.action_delay));
        }
        if self.obs_delay > 0 {
            env = Box::new(ObsDelay::new(env, self.obs_delay));
        }
        Ok(env)
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn every_float_field_is_settable_by_name_and_others_are_refused() {
        let mut p = Perturbations::default();
        for f in Perturbations::fields() {
            if f.kind == crate::fields::Kind::Float {
                p.set_float(f.name, 0.5).unwrap();
            } else {
                let err = p.set_float(f.name, 1.0).unwrap_err().to_string();
                assert!(err.contains("not a numeric perturbation"), "{err}");
            }
        }
        assert_eq!((p.obs_noise, p.actuator_gain), (0.5, 0.5));
        // Setting does not judge the value; validation (before any wrapping) does.
        p.set_float("obs_noise", -1.0).unwrap();
        assert!(p.validate().is_err());
    }

    use super::*;

    #[test]
    fn impact_parses_and_rejects() {
        let i: Impact = "6.5@100:5".parse().unwrap();
        assert_eq!((i.force.as_slice(), i.start, i.steps), (&[6.5][..], 100, 5));
        // A 3-D force; an impact of no steps is refused, not a silent no-op.
        let j: Impact = "0,0,-20@50:5".parse().unwrap();
        assert_eq!(j.force.as_slice(), &[0.0, 0.0, -20.0]);
        assert_eq!(j.to_string(), "0,0,-20@50:5");
        let e = "6@100:0".parse::<Impact>().unwrap_err();
        assert!(e.contains("0 steps"), "{e}");
        assert!("1,2,3,4,5,6,7@0:1".parse::<Impact>().is_err());
        assert!("1,,2@0:1".parse::<Impact>().is_err());
        assert!(i.active(100) && i.active(104) && !i.active(105) && !i.active(99));
        for bad in ["6", "6@1", "x@1:2", "6@-1:2", "nan@1:1"] {
            assert!(bad.parse::<Impact>().is_err(), "{bad}");
        }
    }

    #[test]
    fn toml_round_trip_and_old_table_form() {
        let p = Perturbations {
            impact: Some("6@300:5".parse().unwrap()),
            obs_delay: 2,
            ..Default::default()
        };
        let text = toml::to_string(&p).unwrap();
        assert_eq!(toml::from_str::<Perturbations>(&text).unwrap(), p);
        let old: Perturbations =
            toml::from_str("impact = { torque = 6.0, start = 300, steps = 5 }").unwrap();
        assert_eq!(old.impact, p.impact);
        let none: Perturbations = toml::from_str("impact = \"none\"").unwrap();
        assert_eq!(none.impact, None);
        assert!(toml::from_str::<Perturbations>("impact = \"3@x\"").is_err());
        assert!(toml::from_str::<Perturbations>("bogus = 1").is_err());
    }

    #[test]
    fn a_wrong_impact_is_named_with_its_syntax_not_serdes_debug_text() {
        for bad in [
            "impact = 5",
            "impact = \"x@\"",
            "impact = \"6@100\"",
            "impact = { torque = 1.0 }",
            "impact = true",
        ] {
            let err = toml::from_str::<Perturbations>(bad)
                .unwrap_err()
                .to_string();
            assert!(
                !err.contains("untagged") && !err.contains("variant"),
                "{bad}: {err}"
            );
            assert!(
                err.contains("FORCE@STEP:STEPS") || err.contains("torque"),
                "{bad}: {err}"
            );
        }
        // The same text whether a flag, a TOML string or the one field set alone.
        let over: toml::Table = toml::from_str("impact = \"foo\"").unwrap();
        let err = Perturbations::default()
            .merged(&over)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("expected FORCE@STEP:STEPS, e.g. 6@100:5"),
            "{err}"
        );
    }

    #[test]
    fn merged_names_the_bad_key() {
        let over: toml::Table = toml::from_str("impact = \"3@x\"").unwrap();
        let err = Perturbations::default()
            .merged(&over)
            .unwrap_err()
            .to_string();
        assert!(err.contains("`impact`"), "{err}");
        let over: toml::Table = toml::from_str("obs_delay = 3").unwrap();
        assert_eq!(Perturbations::default().merged(&over).unwrap().obs_delay, 3);
    }
}
