//! The statistics behind the report's verdicts: differences of group means across seeds, how
//! many seeds a claim holds for, and how many seeds a stable verdict would need.
//!
//! Why so careful: with asynchronous workers two identical reproductions differ, and at the
//! paper's settings the effects are a few return points against a seed-to-seed spread of the same
//! size. A verdict from one seed, or from too few seeds for the effect measured, flips from run
//! to run; the report says so instead of printing a confident word.

use super::Claim;
use crate::stats::t975;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// Fewer seeds than this per algorithm give no interval and no verdict.
pub const MIN_SEEDS: usize = 2;

/// Difference of two groups' means (a − b, a = AR-A3C, b = A3C) with a Welch-style 95 % interval
/// across seeds; no interval when either group has fewer than [`MIN_SEEDS`] seeds.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Difference {
    pub a: f64,
    pub b: f64,
    pub diff: f64,
    pub ci95: Option<(f64, f64)>,
    /// Each seed's value, in seed order.
    pub a_values: Vec<f64>,
    pub b_values: Vec<f64>,
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

fn var(x: &[f64]) -> f64 {
    let m = mean(x);
    if x.len() > 1 {
        x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (x.len() - 1) as f64
    } else {
        0.0
    }
}

pub fn difference(a: &[f64], b: &[f64]) -> Difference {
    let (ma, mb) = (mean(a), mean(b));
    let ci95 = (a.len() >= MIN_SEEDS && b.len() >= MIN_SEEDS).then(|| {
        let se = (var(a) / a.len() as f64 + var(b) / b.len() as f64).sqrt();
        let half = t975(a.len() + b.len() - 2) * se;
        (ma - mb - half, ma - mb + half)
    });
    Difference {
        a: ma,
        b: mb,
        diff: ma - mb,
        ci95,
        a_values: a.to_vec(),
        b_values: b.to_vec(),
    }
}

/// Paired difference of `a` and `b` (a − b), each a value per seed: pairs are the seeds both
/// have, the difference is the mean of the per-seed differences and its 95 % interval is the
/// paired t-interval. Why paired: both values of a seed were measured on the same evaluation
/// start states (and for training methods, from the same seed), so the seed's own luck cancels
/// and the interval is narrower than [`difference`]'s for the same data. No interval with
/// fewer than [`MIN_SEEDS`] pairs.
pub fn paired_difference(a: &[(u64, f64)], b: &[(u64, f64)]) -> Difference {
    let pairs: Vec<(f64, f64)> = a
        .iter()
        .filter_map(|&(seed, x)| b.iter().find(|(s, _)| *s == seed).map(|&(_, y)| (x, y)))
        .collect();
    let a_values: Vec<f64> = pairs.iter().map(|p| p.0).collect();
    let b_values: Vec<f64> = pairs.iter().map(|p| p.1).collect();
    let diffs: Vec<f64> = pairs.iter().map(|(x, y)| x - y).collect();
    let (diff, half) = crate::stats::mean_ci95(&diffs);
    Difference {
        a: mean(&a_values),
        b: mean(&b_values),
        diff,
        ci95: (diffs.len() >= MIN_SEEDS).then_some((diff - half, diff + half)),
        a_values,
        b_values,
    }
}

impl Difference {
    /// Seeds i for which AR-A3C's value beats A3C's of the same seed, out of the seeds both have.
    pub fn seeds_better(&self, higher_is_better: bool) -> (usize, usize) {
        let pairs = self.a_values.iter().zip(&self.b_values);
        let n = pairs.len();
        let better = pairs
            .filter(|(a, b)| if higher_is_better { a > b } else { a < b })
            .count();
        (better, n)
    }

    /// Seeds per algorithm with which a two-sample test of this size would find the measured
    /// difference at the 5 % level in 80 % of repetitions, from the measured spread:
    /// n ≈ (z₀.₉₇₅ + z₀.₈)² (s_a² + s_b²) / Δ². None without a spread or an effect.
    pub fn seeds_for_stable_verdict(&self) -> Option<usize> {
        if self.ci95.is_none() || self.diff == 0.0 || !self.diff.is_finite() {
            return None;
        }
        let z = 1.959964 + 0.841621;
        let n = z * z * (var(&self.a_values) + var(&self.b_values)) / (self.diff * self.diff);
        Some((n.ceil() as usize).max(MIN_SEEDS))
    }

    /// `diff [95% CI lo, hi]`, or the difference alone with the reason there is no interval.
    pub fn describe(&self, digits: usize) -> String {
        match self.ci95 {
            Some((lo, hi)) => format!(
                "{:.d$} [95% CI {:.d$}, {:.d$}]",
                self.diff,
                lo,
                hi,
                d = digits
            ),
            None => format!(
                "{:.d$} (no interval: fewer than {MIN_SEEDS} seeds per algorithm)",
                self.diff,
                d = digits
            ),
        }
    }
}

/// The verdict on "AR-A3C is better" (higher or lower values better).
pub(super) fn verdict(d: &Difference, higher_is_better: bool) -> String {
    let Some((lo, hi)) = d.ci95 else {
        return format!(
            "no verdict: fewer than {MIN_SEEDS} seeds per algorithm cannot tell the algorithm from the seed (run with --seeds 5 or more)"
        );
    };
    let (lo, hi) = if higher_is_better {
        (lo, hi)
    } else {
        (-hi, -lo)
    };
    let word = if lo > 0.0 {
        "held"
    } else if hi < 0.0 {
        "did not hold: the opposite held"
    } else if (if higher_is_better { d.diff } else { -d.diff }) > 0.0 {
        "not established: AR-A3C was better on average but the 95% interval includes no difference"
    } else {
        "did not hold: AR-A3C was not better on average (the interval includes no difference)"
    };
    word.to_string()
}

/// How far to trust a verdict: the seeds it holds for, and a warning when the run has fewer
/// seeds than the measured effect and spread need for a verdict that repeats.
fn stability(d: &Difference, higher_is_better: bool) -> String {
    let (better, n) = d.seeds_better(higher_is_better);
    let mut s = format!("AR-A3C better in {better} of {n} seeds");
    match d.seeds_for_stable_verdict() {
        Some(need) if need > n => {
            let _ = write!(
                s,
                "; **unstable**: this effect and spread need about {need} seeds per algorithm for a verdict that repeats (80% power), this run has {n}"
            );
        }
        Some(need) => {
            let _ = write!(s, "; stable at this seed count (about {need} needed)");
        }
        None => {}
    }
    s
}

/// The closing list of the paper's claims and their verdicts.
pub(super) fn write_claims(report: &mut String, claims: &[Claim]) {
    let _ = writeln!(report, "## The paper's claims, here\n");
    let _ = writeln!(
        report,
        "Runs with several workers are asynchronous, so two reproductions with the same seeds differ; \
         each verdict says for how many seeds it holds and whether the seed count suffices for it to repeat.\n"
    );
    for c in claims {
        let d = &c.diff;
        let _ = writeln!(
            report,
            "- **{}**: {} (AR-A3C {:.2} vs A3C {:.2}; difference {}; {}).",
            c.text,
            c.verdict,
            d.a,
            d.b,
            d.describe(2),
            stability(d, c.higher_is_better)
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paired_difference_pairs_by_seed_and_cancels_the_seed() {
        // Seed effects of ±100 that both groups share cancel: the interval is tight.
        let a = [(0, 110.0), (1, -90.0), (2, 10.0), (3, 50.0)];
        let b = [(3, 40.0), (1, -100.0), (0, 100.0), (2, 1.0), (7, 5.0)];
        let d = paired_difference(&a, &b);
        assert_eq!(d.a_values, vec![110.0, -90.0, 10.0, 50.0]);
        assert_eq!(d.b_values, vec![100.0, -100.0, 1.0, 40.0]);
        assert!((d.diff - 9.75).abs() < 1e-12);
        let (lo, hi) = d.ci95.unwrap();
        assert!(lo > 8.0 && hi < 11.5, "{lo} {hi}");
        assert_eq!(verdict(&d, true), "held");
        let same = paired_difference(&a, &a);
        assert_eq!((same.diff, same.ci95), (0.0, Some((0.0, 0.0))));
        assert!(paired_difference(&a[..1], &b).ci95.is_none());
    }

    #[test]
    fn one_seed_gives_no_interval_and_no_verdict() {
        let d = difference(&[17.58], &[10.0]);
        assert!(d.ci95.is_none());
        assert!(verdict(&d, true).starts_with("no verdict"));
        assert!(d.describe(2).contains("no interval"));
        assert_eq!(d.seeds_for_stable_verdict(), None);
    }

    #[test]
    fn clear_effects_hold_and_noisy_ones_ask_for_more_seeds() {
        let d = difference(&[10.0, 11.0, 12.0, 10.5, 11.5], &[0.0, 1.0, 2.0, 0.5, 1.5]);
        assert_eq!(verdict(&d, true), "held");
        assert_eq!(d.seeds_better(true), (5, 5));
        assert!(d.seeds_for_stable_verdict().unwrap() <= 5);
        let noisy = difference(&[1.0, -20.0, 25.0], &[0.0, 10.0, -12.0]);
        assert!(verdict(&noisy, true).starts_with("not established"));
        assert!(noisy.seeds_for_stable_verdict().unwrap() > 3);
        assert!(stability(&noisy, true).contains("unstable"));
        // Lower is better (recovery time).
        let faster = difference(&[1.0, 1.1, 0.9], &[3.0, 3.2, 2.8]);
        assert_eq!(verdict(&faster, false), "held");
        assert_eq!(faster.seeds_better(false), (3, 3));
    }
}
