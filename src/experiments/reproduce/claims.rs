//! The statistics behind the report's verdicts: differences of group means across seeds.

use super::Claim;
use crate::experiments::stats::t975;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// Difference of two groups' means (a − b) with a Welch-style 95 % interval across seeds.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct Difference {
    pub a: f64,
    pub b: f64,
    pub diff: f64,
    pub ci95_low: f64,
    pub ci95_high: f64,
}

pub fn difference(a: &[f64], b: &[f64]) -> Difference {
    let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
    let var = |x: &[f64], m: f64| {
        if x.len() > 1 {
            x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (x.len() - 1) as f64
        } else {
            0.0
        }
    };
    let (ma, mb) = (mean(a), mean(b));
    let se = (var(a, ma) / a.len() as f64 + var(b, mb) / b.len() as f64).sqrt();
    let half = t975((a.len() + b.len()).saturating_sub(2).max(1)) * se;
    Difference {
        a: ma,
        b: mb,
        diff: ma - mb,
        ci95_low: ma - mb - half,
        ci95_high: ma - mb + half,
    }
}

pub(super) fn verdict(d: &Difference, higher_is_better: bool) -> &'static str {
    let (lo, hi) = if higher_is_better {
        (d.ci95_low, d.ci95_high)
    } else {
        (-d.ci95_high, -d.ci95_low)
    };
    if lo > 0.0 {
        "held"
    } else if hi < 0.0 {
        "did not hold: the opposite held"
    } else if (if higher_is_better { d.diff } else { -d.diff }) > 0.0 {
        "not established: AR-A3C was better on average but the 95% interval includes no difference"
    } else {
        "did not hold: AR-A3C was not better on average (the interval includes no difference)"
    }
}

/// The closing list of the paper's claims and their verdicts.
pub(super) fn write_claims(report: &mut String, claims: &[Claim]) {
    // Claims.
    let _ = writeln!(report, "## The paper's claims, here\n");
    for (claim, d, v) in claims {
        let _ = writeln!(report, "- **{claim}**: {v} (AR-A3C {:.2} vs A3C {:.2}; difference {:.2} [95% CI {:.2}, {:.2}]).", d.a, d.b, d.diff, d.ci95_low, d.ci95_high);
    }
}
