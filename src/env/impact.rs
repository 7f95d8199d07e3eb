//! An impact: an external force over a range of an episode's steps (`FORCE@STEP:STEPS`), its
//! text form and its serde form in `[perturb]`. Apart from [`super::perturb`] so that the
//! wrapper that applies it ([`super::wrappers::ImpactForce`]) and the perturbation table that
//! names it both depend on it, and not on each other.
//!
//! The force has the dimension the task's [`super::Env::set_external_force`] declares: one
//! value for the pendulum (a torque, `6@100:5`), three for the hovering mass (`0,0,-20@50:5`).

use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::fmt;
use std::str::FromStr;

/// The most values an external force has.
pub const MAX_FORCE_DIM: usize = 6;

/// An external force's values (1 to [`MAX_FORCE_DIM`] of them). A fixed array, so that an
/// impact stays `Copy` and applying it allocates nothing.
#[derive(Clone, Copy, PartialEq)]
pub struct Force {
    values: [f64; MAX_FORCE_DIM],
    len: usize,
}

impl Force {
    /// One value: the pendulum's torque.
    pub const fn scalar(v: f64) -> Self {
        let mut values = [0.0; MAX_FORCE_DIM];
        values[0] = v;
        Force { values, len: 1 }
    }

    /// These values; `None` when there are none or more than [`MAX_FORCE_DIM`].
    pub fn new(v: &[f64]) -> Option<Self> {
        if v.is_empty() || v.len() > MAX_FORCE_DIM {
            return None;
        }
        let mut values = [0.0; MAX_FORCE_DIM];
        values[..v.len()].copy_from_slice(v);
        Some(Force {
            values,
            len: v.len(),
        })
    }

    pub fn as_slice(&self) -> &[f64] {
        &self.values[..self.len]
    }

    /// Zeros of the same dimension.
    pub fn zero(&self) -> Self {
        Force {
            values: [0.0; MAX_FORCE_DIM],
            len: self.len,
        }
    }

    /// Every value times `k`.
    pub fn scaled(&self, k: f64) -> Self {
        let mut f = *self;
        f.values[..f.len].iter_mut().for_each(|v| *v *= k);
        f
    }

    pub fn is_finite(&self) -> bool {
        self.as_slice().iter().all(|v| v.is_finite())
    }
}

impl fmt::Display for Force {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let text: Vec<String> = self.as_slice().iter().map(|v| v.to_string()).collect();
        f.write_str(&text.join(","))
    }
}

impl fmt::Debug for Force {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.as_slice())
    }
}

/// An external force `force` (a torque in N·m on the pendulum) applied on steps
/// `start .. start + steps` of an episode (steps counted from 0), bypassing the actuator: it is
/// not clipped and not in the action cost. Written `FORCE@STEP:STEPS`, the force's values
/// comma-separated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Impact {
    pub force: Force,
    pub start: usize,
    pub steps: usize,
}

impl Impact {
    /// A one-value impact (the pendulum's torque).
    pub const fn torque(torque: f64, start: usize, steps: usize) -> Self {
        Impact {
            force: Force::scalar(torque),
            start,
            steps,
        }
    }

    /// Whether the impact pushes on step `step` of the episode.
    pub fn active(&self, step: usize) -> bool {
        step >= self.start && step - self.start < self.steps
    }
}

impl FromStr for Impact {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || {
            format!("invalid impact `{s}`: expected FORCE@STEP:STEPS, e.g. 6@100:5 (a 3-D force: 0,0,-20@100:5)")
        };
        let (force, rest) = s.split_once('@').ok_or_else(bad)?;
        let (start, steps) = rest.split_once(':').ok_or_else(bad)?;
        let values: Vec<f64> = force
            .split(',')
            .map(|v| v.trim().parse().map_err(|_| bad()))
            .collect::<Result<_, _>>()?;
        if values.len() > MAX_FORCE_DIM {
            return Err(format!(
                "invalid impact `{s}`: a force has at most {MAX_FORCE_DIM} values, got {}",
                values.len()
            ));
        }
        let force = Force::new(&values).ok_or_else(bad)?;
        if !force.is_finite() {
            return Err(format!(
                "invalid impact `{s}`: every value of the force must be a finite number"
            ));
        }
        let steps: usize = steps.trim().parse().map_err(|_| bad())?;
        if steps == 0 {
            return Err(format!(
                "invalid impact `{s}`: 0 steps push nothing (STEPS must be at least 1)"
            ));
        }
        Ok(Impact {
            force,
            start: start.trim().parse().map_err(|_| bad())?,
            steps,
        })
    }
}

impl fmt::Display for Impact {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}@{}:{}", self.force, self.start, self.steps)
    }
}

impl Serialize for Impact {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_string())
    }
}

/// What an impact value must look like, for error messages (one syntax everywhere: flags,
/// TOML and `ara3c env list`).
const IMPACT_EXPECTED: &str =
    "an impact \"FORCE@STEP:STEPS\" such as \"6@100:5\" (a 3-D force: \"0,0,-20@100:5\"), or \"none\"";

/// Reads an impact (`none` allowed when `optional`) from a string, or from the table form
/// `{ torque, start, steps }` of earlier versions' config files. A visitor rather than an
/// untagged enum, so that a wrong value is named with the syntax it should have, not serde's
/// "did not match any variant".
struct ImpactVisitor {
    optional: bool,
}

impl<'de> serde::de::Visitor<'de> for ImpactVisitor {
    type Value = Option<Impact>;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(IMPACT_EXPECTED)
    }

    fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Self::Value, E> {
        if self.optional && v.trim() == "none" {
            return Ok(None);
        }
        v.parse().map(Some).map_err(E::custom)
    }

    fn visit_map<A: serde::de::MapAccess<'de>>(self, map: A) -> Result<Self::Value, A::Error> {
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields)]
        struct Table {
            torque: f64,
            start: usize,
            steps: usize,
        }
        let t = Table::deserialize(serde::de::value::MapAccessDeserializer::new(map))?;
        Ok(Some(Impact::torque(t.torque, t.start, t.steps)))
    }
}

/// An impact is written `"6@300:5"`; the table form `{ torque, start, steps }` of earlier
/// versions' config files is read too.
impl<'de> Deserialize<'de> for Impact {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(ImpactVisitor { optional: false })?
            .ok_or_else(|| serde::de::Error::custom(format!("expected {IMPACT_EXPECTED}")))
    }
}

/// `impact = "none"` (what the flag's default says) is no impact.
pub(super) mod optional_impact {
    use super::{Impact, ImpactVisitor};
    use serde::{Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &Option<Impact>, s: S) -> Result<S::Ok, S::Error> {
        match v {
            Some(i) => s.serialize_str(&i.to_string()),
            None => s.serialize_str("none"),
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Impact>, D::Error> {
        d.deserialize_any(ImpactVisitor { optional: true })
    }
}
