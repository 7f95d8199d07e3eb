//! Domain randomisation: an environment's float parameters drawn per episode from ranges.
//!
//! How it works: the config's `[randomize]` table maps a float parameter of the environment's
//! table (`world::parameters`, e.g. the pendulum's `m`, `length`, `damping`) to a range
//! `[low, high]`. Before each training episode the learner draws every named parameter
//! uniformly from its range, in name order, from the episode's own random stream, sets it over
//! the run's `[physics]` and builds the episode's environment from the result. So one seed and
//! one worker give the same draws, and a resumed run the same draws as an uninterrupted one.
//!
//! Source: dynamics randomisation (Peng et al. 2018, "Sim-to-Real Transfer of Robotic Control
//! with Dynamics Randomization"; Tobin et al. 2017), the standard baseline of robust RL.
//! Policies that see a short history of observations (`obs_history`) can infer the dynamics
//! they are in.

use super::invalid_parameter as invalid;
use super::params::EnvParams;
use super::{EnvError, EnvSpec};
use crate::fields::Field;
use crate::fields::Kind;
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The `[randomize]` table: parameter name → `[low, high]`. Empty: no randomisation.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Randomize(pub BTreeMap<String, Vec<f64>>);

impl Randomize {
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Checks every range against environment `env` with `base` parameters: each name must be
    /// a float parameter of the environment, each range two finite numbers with low < high, and
    /// the environment must accept both ends (and keep its shapes there). The error names the
    /// parameter. `fields` is the environment's parameter table and `spec` its spec at given
    /// parameters (the world resolver's, so that any name the run can train on is checked the
    /// same way).
    pub fn validate(
        &self,
        env: &str,
        base: &EnvParams,
        fields: &[Field],
        spec: &dyn Fn(&EnvParams) -> Result<EnvSpec, EnvError>,
    ) -> Result<(), EnvError> {
        if self.is_empty() {
            return Ok(());
        }
        let floats: Vec<&str> = fields
            .iter()
            .filter(|f| f.kind == Kind::Float)
            .map(|f| f.name)
            .collect();
        let base_spec = spec(base)?;
        for (name, range) in &self.0 {
            match fields.iter().find(|f| f.name == name) {
                None => {
                    return Err(invalid(
                        name,
                        format!(
                            "{env} has no such parameter (float parameters: {})",
                            floats.join(", ")
                        ),
                    ))
                }
                Some(f) if f.kind != Kind::Float => {
                    return Err(invalid(
                        name,
                        format!(
                            "not a float parameter of {env}, so it cannot be randomised (float parameters: {})",
                            floats.join(", ")
                        ),
                    ))
                }
                Some(_) => {}
            }
            let &[low, high] = &range[..] else {
                return Err(invalid(
                    name,
                    format!("a range is [low, high], got {} value(s)", range.len()),
                ));
            };
            if !(low.is_finite() && high.is_finite()) {
                return Err(invalid(
                    name,
                    format!("the range's ends must be finite numbers, got [{low}, {high}]"),
                ));
            }
            if low > high {
                return Err(invalid(
                    name,
                    format!("the range [{low}, {high}] is inverted (low > high)"),
                ));
            }
            if low == high {
                return Err(invalid(
                    name,
                    format!("the range [{low}, {high}] is empty; set a fixed value in [physics]"),
                ));
            }
            for (end, v) in [("low", low), ("high", high)] {
                let mut p = base.clone();
                p.set(name, v);
                let spec = spec(&p).map_err(|e| {
                    // The environment's own reason, without its repeated parameter name.
                    let reason = match &e {
                        EnvError::InvalidParameter { name: n, reason } if n == name => {
                            reason.clone()
                        }
                        _ => e.to_string(),
                    };
                    invalid(
                        name,
                        format!("the range's {end} end {v} is not allowed: {reason}"),
                    )
                })?;
                let shapes = |s: &EnvSpec| (s.obs_dim, s.action_dim, s.adversary_dim);
                if shapes(&spec) != shapes(&base_spec) {
                    return Err(invalid(
                        name,
                        "it changes the environment's observation or action sizes",
                    ));
                }
            }
        }
        Ok(())
    }

    /// Draws every randomised parameter uniformly from its range (in name order, one `f64` of
    /// `rng` each) and writes `base` with them set into `out`. Assumes [`Randomize::validate`]
    /// passed.
    pub fn draw(&self, base: &EnvParams, rng: &mut impl Rng, out: &mut EnvParams) {
        out.clone_from(base);
        for (name, range) in &self.0 {
            let (low, high) = (range[0], range[1]);
            let u: f64 = rng.random();
            out.set(name, low + (high - low) * u);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::registry;
    use rand::SeedableRng;

    fn ranges(toml: &str) -> Randomize {
        toml::from_str(toml).unwrap()
    }

    /// `validate` against a registered environment's own table and spec.
    fn validate(r: &Randomize, env: &str, base: &EnvParams) -> Result<(), EnvError> {
        r.validate(env, base, &registry::parameters(env)?, &|p| {
            registry::spec(env, p)
        })
    }

    #[test]
    fn bad_ranges_name_the_parameter() {
        for (toml, name, words) in [
            ("mass = [1.0, 2.0]", "mass", "no such parameter"),
            ("time_limit = [100.0, 200.0]", "time_limit", "not a float"),
            ("m = [2.0, 1.0]", "m", "inverted"),
            ("m = [1.0, 1.0]", "m", "empty"),
            ("m = [1.0]", "m", "got 1 value"),
            ("m = []", "m", "got 0 value"),
            ("m = [0.0, 1.0]", "m", "low end"),
            ("length = [1.0, inf]", "length", "finite"),
        ] {
            let err = validate(&ranges(toml), "pendulum-v1", &EnvParams::new())
                .unwrap_err()
                .to_string();
            assert!(
                err.contains(&format!("`{name}`")) && err.contains(words) && !err.contains('\n'),
                "{toml}: {err}"
            );
        }
        validate(
            &ranges("m = [0.5, 2]\nlength = [0.7, 1.3]"),
            "pendulum-v1",
            &EnvParams::new(),
        )
        .unwrap();
    }

    #[test]
    fn draws_lie_in_their_ranges_and_repeat_with_the_stream() {
        let r = ranges("m = [0.5, 2.0]\nlength = [0.7, 1.3]");
        let base = EnvParams::new();
        let (mut a, mut b) = (EnvParams::new(), EnvParams::new());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut seen = vec![];
        for _ in 0..100 {
            r.draw(&base, &mut rng, &mut a);
            let m = a.get("m").unwrap().as_float().unwrap();
            let l = a.get("length").unwrap().as_float().unwrap();
            assert!((0.5..2.0).contains(&m) && (0.7..1.3).contains(&l));
            registry::spec("pendulum-v1", &a).unwrap();
            seen.push((m, l));
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        r.draw(&base, &mut rng, &mut b);
        assert_eq!(
            b.get("m").unwrap().as_float().unwrap(),
            seen[0].0,
            "same stream, same draw"
        );
    }
}
