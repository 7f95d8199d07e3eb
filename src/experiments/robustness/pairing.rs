//! Methods and baselines: the whole card assembled from measured policies, each method's metrics
//! with 95 % intervals across its runs, and every method paired by seed against each baseline.

use super::battery::{Condition, Group, ATTACK_DIFFICULTY, CARD_VERSION};
use super::play::CardSettings;
use super::reference::{OracleReference, Reference};
use super::score::PolicyCard;
use crate::experiments::reproduce::{paired_difference, Difference};
use crate::stats::{mean_ci95, unique_in_order};
use serde::{Deserialize, Serialize};

/// A metric's mean and 95 % interval across a method's runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MetricSummary {
    pub metric: String,
    pub mean: f64,
    /// None with one run.
    pub ci95: Option<(f64, f64)>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MethodSummary {
    pub method: String,
    pub runs: usize,
    pub seeds: Vec<u64>,
    pub metrics: Vec<MetricSummary>,
}

/// A method against a baseline on one metric, paired by seed.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Comparison {
    pub method: String,
    pub baseline: String,
    pub metric: String,
    pub higher_is_better: bool,
    pub difference: Difference,
    /// better / worse (the interval excludes 0), no difference established, or no interval.
    pub verdict: String,
}

/// The whole card: battery, every policy, the methods and their paired comparisons.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Card {
    pub card_version: u32,
    pub env: String,
    pub settings: CardSettings,
    pub attack_difficulty: f64,
    pub battery: Vec<Condition>,
    /// Its tests in figure order.
    #[serde(default)]
    pub groups: Vec<Group>,
    /// The oracle's returns: what was achievable in each world (tasks it can plan).
    pub oracle: Option<OracleReference>,
    pub policies: Vec<PolicyCard>,
    pub methods: Vec<MethodSummary>,
    pub comparisons: Vec<Comparison>,
}

/// The metrics compared between methods: name, value, whether higher is better.
pub fn metrics(p: &PolicyCard) -> Vec<(&'static str, Option<f64>, bool)> {
    let mut out = vec![
        ("clean", Some(p.clean.mean), true),
        ("score", Some(p.score), true),
        ("worst", Some(p.worst), true),
        ("worst gap", p.worst_gap, false),
    ];
    for c in &p.categories {
        out.push((c.category.label(), Some(c.score.mean), true));
    }
    out.push((
        "exploitability",
        p.exploitability.as_ref().map(|e| e.drop),
        false,
    ));
    out.push((
        "planned exploitability",
        p.planned_exploitability.as_ref().map(|e| e.drop),
        false,
    ));
    out.push(("wall seconds", p.wall_seconds, false));
    out
}

fn verdict(d: &Difference, higher_is_better: bool) -> String {
    match d.ci95 {
        None => "no interval: fewer than 2 paired seeds".into(),
        Some((lo, hi)) => {
            let (lo, hi) = if higher_is_better {
                (lo, hi)
            } else {
                (-hi, -lo)
            };
            if lo > 0.0 {
                "better".into()
            } else if hi < 0.0 {
                "worse".into()
            } else {
                "no difference established".into()
            }
        }
    }
}

/// Assembles the card from measured policies: per-method summaries, and every method paired
/// by seed against each baseline present (`baselines` absent from the policies are skipped).
pub fn assemble(
    reference: &Reference,
    s: &CardSettings,
    policies: Vec<PolicyCard>,
    baselines: &[String],
) -> Card {
    let (battery, oracle) = (&reference.battery, &reference.oracle);
    let names = unique_in_order(policies.iter().map(|p| p.method.clone()));
    fn of<'a>(policies: &'a [PolicyCard], m: &str) -> Vec<&'a PolicyCard> {
        policies.iter().filter(|p| p.method == m).collect()
    }
    let methods = names
        .iter()
        .map(|m| {
            let runs = of(&policies, m);
            let metric_names: Vec<&str> = metrics(runs[0]).iter().map(|x| x.0).collect();
            let metrics = metric_names
                .iter()
                .enumerate()
                .filter_map(|(k, &name)| {
                    let values: Vec<f64> = runs.iter().filter_map(|p| metrics(p)[k].1).collect();
                    (!values.is_empty()).then(|| {
                        let (mean, half) = mean_ci95(&values);
                        MetricSummary {
                            metric: name.to_string(),
                            mean,
                            ci95: (values.len() >= 2).then_some((mean - half, mean + half)),
                        }
                    })
                })
                .collect();
            MethodSummary {
                method: m.clone(),
                runs: runs.len(),
                seeds: runs.iter().map(|p| p.seed).collect(),
                metrics,
            }
        })
        .collect();
    let mut comparisons = vec![];
    for b in baselines.iter().filter(|b| names.contains(b)) {
        for m in names.iter().filter(|m| *m != b) {
            let base = of(&policies, b);
            let this = of(&policies, m);
            for (k, (name, _, higher)) in metrics(this[0]).into_iter().enumerate() {
                let values = |runs: &[&PolicyCard]| -> Vec<(u64, f64)> {
                    runs.iter()
                        .filter_map(|p| metrics(p)[k].1.map(|v| (p.seed, v)))
                        .collect()
                };
                let (a, bv) = (values(&this), values(&base));
                if a.is_empty() || bv.is_empty() {
                    continue;
                }
                let difference = paired_difference(&a, &bv);
                if difference.a_values.is_empty() {
                    continue;
                }
                comparisons.push(Comparison {
                    method: m.clone(),
                    baseline: b.clone(),
                    metric: name.to_string(),
                    higher_is_better: higher,
                    verdict: verdict(&difference, higher),
                    difference,
                });
            }
        }
    }
    Card {
        card_version: CARD_VERSION,
        env: battery.env.clone(),
        settings: s.clone(),
        attack_difficulty: ATTACK_DIFFICULTY,
        battery: battery.conditions.clone(),
        groups: battery.groups.clone(),
        oracle: oracle.clone(),
        policies,
        methods,
        comparisons,
    }
}
