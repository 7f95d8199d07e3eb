//! An impact: an external force over a range of an episode's steps (`TORQUE@STEP:STEPS`), its
//! text form and its serde form in `[perturb]`. Apart from [`super::perturb`] so that the
//! wrapper that applies it ([`super::wrappers::ImpactForce`]) and the perturbation table that
//! names it both depend on it, and not on each other.

use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::fmt;
use std::str::FromStr;

/// An external force of `torque` (N·m on the pendulum) applied on steps `start .. start + steps`
/// of an episode (steps counted from 0), bypassing the actuator: it is not clipped and not in
/// the action cost. Written `TORQUE@STEP:STEPS`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Impact {
    pub torque: f64,
    pub start: usize,
    pub steps: usize,
}

impl Impact {
    /// Whether the impact pushes on step `step` of the episode.
    pub fn active(&self, step: usize) -> bool {
        step >= self.start && step - self.start < self.steps
    }
}

impl FromStr for Impact {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("invalid impact `{s}`: expected TORQUE@STEP:STEPS, e.g. 6@100:5");
        let (torque, rest) = s.split_once('@').ok_or_else(bad)?;
        let (start, steps) = rest.split_once(':').ok_or_else(bad)?;
        let torque: f64 = torque.trim().parse().map_err(|_| bad())?;
        if !torque.is_finite() {
            return Err(bad());
        }
        Ok(Impact {
            torque,
            start: start.trim().parse().map_err(|_| bad())?,
            steps: steps.trim().parse().map_err(|_| bad())?,
        })
    }
}

impl fmt::Display for Impact {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}@{}:{}", self.torque, self.start, self.steps)
    }
}

impl Serialize for Impact {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_string())
    }
}

/// What an impact value must look like, for error messages (one syntax everywhere: flags,
/// TOML and `ara3c env list`).
const IMPACT_EXPECTED: &str = "an impact \"TORQUE@STEP:STEPS\" such as \"6@100:5\", or \"none\"";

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
        Ok(Some(Impact {
            torque: t.torque,
            start: t.start,
            steps: t.steps,
        }))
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
