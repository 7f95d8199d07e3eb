//! Summary statistics of episode returns, with a 95 % confidence interval of the mean.
//!
//! Written by hand: it is a dozen lines of arithmetic, and the one non-trivial piece, Student's t
//! quantile, needs no more than a 30-row table and the Cornish-Fisher expansion beyond it, where
//! a statistics crate would pull in far more than it gives here.

use serde::{Deserialize, Serialize};

/// Mean, spread and quantiles of a sample.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    pub n: usize,
    pub mean: f64,
    /// Sample standard deviation (n − 1).
    pub std: f64,
    pub min: f64,
    /// 5 % quantile.
    pub q05: f64,
    pub median: f64,
    pub max: f64,
    /// 95 % confidence interval of the mean (Student's t).
    pub ci95_low: f64,
    pub ci95_high: f64,
}

/// Quantile `q` ∈ [0, 1] of sorted data, linear interpolation (NumPy's default).
pub fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    assert!(!sorted.is_empty(), "quantile of no data");
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// Two-sided 97.5 % quantile of Student's t with `df` degrees of freedom: a table up to 30
/// (scipy.stats.t.ppf(0.975, df)), the Cornish-Fisher expansion beyond (error < 1e-4 there).
pub fn t975(df: usize) -> f64 {
    const TABLE: [f64; 30] = [
        12.706204736,
        4.302652730,
        3.182446305,
        2.776445105,
        2.570581836,
        2.446911851,
        2.364624252,
        2.306004135,
        2.262157163,
        2.228138852,
        2.200985160,
        2.178812830,
        2.160368656,
        2.144786688,
        2.131449546,
        2.119905299,
        2.109815578,
        2.100922040,
        2.093024054,
        2.085963447,
        2.079613845,
        2.073873068,
        2.068657610,
        2.063898562,
        2.059538553,
        2.055529439,
        2.051830516,
        2.048407142,
        2.045229642,
        2.042272456,
    ];
    if df == 0 {
        return f64::INFINITY;
    }
    if df <= TABLE.len() {
        return TABLE[df - 1];
    }
    let z: f64 = 1.959963984540054;
    let d = df as f64;
    let (z3, z5, z7) = (z.powi(3), z.powi(5), z.powi(7));
    z + (z3 + z) / (4.0 * d)
        + (5.0 * z5 + 16.0 * z3 + 3.0 * z) / (96.0 * d * d)
        + (3.0 * z7 + 19.0 * z5 + 17.0 * z3 - 15.0 * z) / (384.0 * d * d * d)
}

/// The mean of `xs` and the half-width of its 95 % t-interval (0 for fewer than two values).
/// The one place a "mean ± CI" is computed: evaluation statistics, group curves across seeds
/// and training-curve bands all use it.
pub fn mean_ci95(xs: &[f64]) -> (f64, f64) {
    let n = xs.len();
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let mean = xs.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return (mean, 0.0);
    }
    (mean, t975(n - 1) * sample_std(xs, mean) / (n as f64).sqrt())
}

/// Sample standard deviation (n − 1) around `mean`; 0 for fewer than two values.
fn sample_std(xs: &[f64], mean: f64) -> f64 {
    let n = xs.len();
    if n < 2 {
        return 0.0;
    }
    (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
}

/// Each distinct item once, in the order of first appearance (unlike `Vec::dedup`, which only
/// removes adjacent repeats: a sweep lists its values once per policy).
pub fn unique_in_order<T: PartialEq>(items: impl IntoIterator<Item = T>) -> Vec<T> {
    let mut out: Vec<T> = Vec::new();
    for item in items {
        if !out.contains(&item) {
            out.push(item);
        }
    }
    out
}

impl Stats {
    /// Statistics of `xs`; None when `xs` is empty or holds a non-finite value.
    pub fn of(xs: &[f64]) -> Option<Stats> {
        if xs.is_empty() || xs.iter().any(|x| !x.is_finite()) {
            return None;
        }
        let n = xs.len();
        let (mean, half) = mean_ci95(xs);
        let std = sample_std(xs, mean);
        let mut sorted = xs.to_vec();
        sorted.sort_by(f64::total_cmp);
        Some(Stats {
            n,
            mean,
            std,
            min: sorted[0],
            q05: quantile_sorted(&sorted, 0.05),
            median: quantile_sorted(&sorted, 0.5),
            max: sorted[n - 1],
            ci95_low: mean - half,
            ci95_high: mean + half,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_sample() {
        let s = Stats::of(&[1.0, 2.0, 3.0, 4.0, 5.0]).unwrap();
        assert_eq!((s.mean, s.min, s.median, s.max), (3.0, 1.0, 3.0, 5.0));
        assert!((s.std - 2.5f64.sqrt()).abs() < 1e-12);
        assert!((s.q05 - 1.2).abs() < 1e-12);
        // scipy.stats.t.ppf(0.975, 4) = 2.7764451
        let half = 2.7764451 * s.std / 5f64.sqrt();
        assert!((s.ci95_high - 3.0 - half).abs() < 1e-3, "{s:?}");
    }

    #[test]
    fn t_quantile_matches_tables() {
        // scipy.stats.t.ppf(0.975, df)
        for (df, t) in [
            (1, 12.7062047),
            (4, 2.7764451),
            (9, 2.2621572),
            (29, 2.0452296),
            (99, 1.9842169),
        ] {
            assert!((t975(df) - t).abs() < 1e-4, "df {df}: {} vs {t}", t975(df));
        }
    }

    #[test]
    fn unique_in_order_keeps_first_appearances() {
        assert_eq!(
            unique_in_order([0.0, 0.5, 1.0, 0.0, 0.5, 1.0]),
            vec![0.0, 0.5, 1.0]
        );
        assert_eq!(unique_in_order(["b", "a", "b"]), vec!["b", "a"]);
        let (m, h) = mean_ci95(&[1.0, 2.0, 3.0, 4.0, 5.0]);
        assert_eq!(m, 3.0);
        assert!((h - 2.7764451 * 2.5f64.sqrt() / 5f64.sqrt()).abs() < 1e-6);
        assert_eq!(mean_ci95(&[2.0]), (2.0, 0.0));
    }

    #[test]
    fn empty_or_nan_has_no_stats() {
        assert!(Stats::of(&[]).is_none());
        assert!(Stats::of(&[1.0, f64::NAN]).is_none());
        let one = Stats::of(&[-3.0]).unwrap();
        assert_eq!((one.ci95_low, one.ci95_high), (-3.0, -3.0));
    }
}
