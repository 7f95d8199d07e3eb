//! The protagonist's action space: a box `[low, high]` per dimension, in the environment's
//! units, and how a policy's action maps onto it.
//!
//! A policy acts within ±`policy_bound` on every dimension. When the box is symmetric and the
//! same on every dimension (the pendulum's ±2 N·m), the policy acts in the environment's units
//! directly and [`ActionBox::to_env`] is the identity: no arithmetic, so such runs are what they
//! were before boxes existed, bit for bit. Otherwise (a lift in `[0, 20]`, thrusters of
//! different strengths) the policy acts in `[-1, 1]` and `to_env` maps it affinely onto the box,
//! `low + (a + 1) / 2 · (high − low)`, as Stable-Baselines3 rescales actions. Training (through
//! [`ActionBox::rescale_into`], the body of `to_env`) and [`crate::policy::Actor`] use this one
//! mapping, so what a policy was trained on is what it plays.

use serde::{Deserialize, Serialize};

/// Per-dimension bounds of an action, `low[i] < high[i]`, all finite.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionBox {
    pub low: Vec<f64>,
    pub high: Vec<f64>,
}

impl ActionBox {
    /// `[-bound, bound]` on each of `dim` dimensions.
    pub fn symmetric(bound: f64, dim: usize) -> Self {
        ActionBox {
            low: vec![-bound; dim],
            high: vec![bound; dim],
        }
    }

    /// The box `[low, high]`, checked: the same length, finite, `low < high` everywhere.
    pub fn new(low: Vec<f64>, high: Vec<f64>) -> Result<Self, String> {
        if low.len() != high.len() || low.is_empty() {
            return Err(format!(
                "an action box needs as many lows as highs (at least one): got {} and {}",
                low.len(),
                high.len()
            ));
        }
        if let Some(i) = (0..low.len()).find(|&i| {
            // The range too must be finite: the rescaling multiplies by it.
            !(low[i].is_finite()
                && high[i].is_finite()
                && low[i] < high[i]
                && (high[i] - low[i]).is_finite())
        }) {
            return Err(format!(
                "action dimension {i}: low {} must be finite and below high {}, a finite range apart",
                low[i], high[i]
            ));
        }
        Ok(ActionBox { low, high })
    }

    pub fn dim(&self) -> usize {
        self.low.len()
    }

    /// `Some(b)` when every dimension is `[-b, b]`: then a policy acts in these units.
    pub fn symmetric_bound(&self) -> Option<f64> {
        let b = *self.high.first()?;
        let same = self.high.iter().all(|&h| h == b) && self.low.iter().all(|&l| l == -b);
        same.then_some(b)
    }

    /// The bound a policy acts within on every dimension: the common bound of a symmetric
    /// box, else 1 (and [`ActionBox::to_env`] rescales).
    pub fn policy_bound(&self) -> f64 {
        self.symmetric_bound().unwrap_or(1.0)
    }

    /// Whether [`ActionBox::to_env`] changes anything.
    pub fn rescales(&self) -> bool {
        self.symmetric_bound().is_none()
    }

    /// The box itself when it rescales, what [`crate::policy::StoredAgent::action`] holds.
    pub fn rescaling(&self) -> Option<ActionBox> {
        self.rescales().then(|| self.clone())
    }

    /// A policy's action `a` (within ±[`ActionBox::policy_bound`]) in the environment's units:
    /// `a` itself for a symmetric box, else `buf` filled with the affine image of `a` clipped
    /// to `[-1, 1]`.
    #[inline]
    pub fn to_env<'a>(&self, a: &'a [f64], buf: &'a mut Vec<f64>) -> &'a [f64] {
        if !self.rescales() {
            return a;
        }
        self.rescale_into(a, buf)
    }

    /// The affine image of `a` clipped to `[-1, 1]`, into `buf` (what [`ActionBox::to_env`]
    /// does for a box that rescales; a hot loop that knows it does calls this).
    #[inline]
    pub fn rescale_into<'a>(&self, a: &[f64], buf: &'a mut Vec<f64>) -> &'a [f64] {
        buf.clear();
        buf.extend(
            a.iter()
                .zip(self.low.iter().zip(&self.high))
                .map(|(&x, (&lo, &hi))| lo + (x.clamp(-1.0, 1.0) + 1.0) * 0.5 * (hi - lo)),
        );
        buf
    }

    /// The box's values as metadata: `"-2,-2"`.
    pub fn join(values: &[f64]) -> String {
        values
            .iter()
            .map(|v| v.to_string())
            .collect::<Vec<_>>()
            .join(",")
    }

    /// The inverse of [`ActionBox::join`].
    pub fn split(text: &str) -> Option<Vec<f64>> {
        text.split(',').map(|v| v.trim().parse().ok()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_symmetric_box_is_played_in_its_own_units() {
        let b = ActionBox::symmetric(2.0, 3);
        assert_eq!(b.symmetric_bound(), Some(2.0));
        assert_eq!(b.policy_bound(), 2.0);
        let mut buf = Vec::new();
        let a = [1.5, -2.0, 0.25];
        assert_eq!(b.to_env(&a, &mut buf), &a);
        assert!(buf.is_empty());
    }

    #[test]
    fn an_asymmetric_box_maps_the_unit_cube_onto_itself() {
        let b = ActionBox::new(vec![-4.0, 0.0, -1.0], vec![4.0, 20.0, 3.0]).unwrap();
        assert_eq!(b.symmetric_bound(), None);
        assert_eq!(b.policy_bound(), 1.0);
        let mut buf = Vec::new();
        assert_eq!(b.to_env(&[-1.0, -1.0, -1.0], &mut buf), &[-4.0, 0.0, -1.0]);
        assert_eq!(b.to_env(&[1.0, 1.0, 1.0], &mut buf), &[4.0, 20.0, 3.0]);
        assert_eq!(b.to_env(&[0.0, 0.0, 0.0], &mut buf), &[0.0, 10.0, 1.0]);
        // Out of [-1, 1] is clipped, never outside the box.
        assert_eq!(b.to_env(&[7.0, -3.0, 0.5], &mut buf), &[4.0, 0.0, 2.0]);
    }

    #[test]
    fn bad_boxes_are_named() {
        assert!(ActionBox::new(vec![1.0], vec![1.0])
            .unwrap_err()
            .contains("dimension 0"));
        assert!(ActionBox::new(vec![0.0, f64::NAN], vec![1.0, 1.0])
            .unwrap_err()
            .contains("dimension 1"));
        assert!(ActionBox::new(vec![0.0], vec![1.0, 2.0]).is_err());
        assert_eq!(ActionBox::split("-2,0.5"), Some(vec![-2.0, 0.5]));
        assert_eq!(ActionBox::split("x"), None);
        assert_eq!(ActionBox::join(&[-2.0, 0.5]), "-2,0.5");
    }
}
