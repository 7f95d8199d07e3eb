//! The card's layout: the Markdown tables (also printed), `conditions.csv`, the figure's panels,
//! and the files `Card::write` puts in the output folder (`card.json` is the card serialised).

use super::pairing::{Card, Comparison, MethodSummary, MetricSummary};
use super::play::mean;
use super::score::{GroupScore, PolicyCard};
use crate::experiments::plot::{self, Chart, Series};
use crate::experiments::reproduce::Difference;
use crate::run::policy::write_atomic;
use crate::stats::{mean_ci95, unique_in_order};
use anyhow::{Context, Result};
use std::fmt::Write as _;
use std::path::Path;

fn f1(x: f64) -> String {
    format!("{x:.1}")
}

fn with_ci(m: &MetricSummary) -> String {
    match m.ci95 {
        Some((lo, hi)) => format!("{:.1} [{:.1}, {:.1}]", m.mean, lo, hi),
        None => format!("{:.1}", m.mean),
    }
}

fn diff_text(d: &Difference) -> String {
    match d.ci95 {
        Some((lo, hi)) => format!("{:+.1} [{:+.1}, {:+.1}]", d.diff, lo, hi),
        None => format!("{:+.1} (n = {})", d.diff, d.a_values.len()),
    }
}

impl Card {
    pub fn method(&self, name: &str) -> Option<&MethodSummary> {
        self.methods.iter().find(|m| m.method == name)
    }

    /// The comparison of `method` against `baseline` on `metric`.
    pub fn comparison(&self, method: &str, baseline: &str, metric: &str) -> Option<&Comparison> {
        self.comparisons
            .iter()
            .find(|c| c.method == method && c.baseline == baseline && c.metric == metric)
    }

    /// The card as Markdown tables: per policy, per test (method means), per method (with 95 %
    /// intervals across runs) and the paired differences against each baseline.
    pub fn markdown(&self) -> String {
        let mut o = String::new();
        let s = &self.settings;
        let attack = if s.attack_episodes > 0 {
            format!(
                "exploitability: a best-response attacker trained for {} episodes at D = {}",
                s.attack_episodes, self.attack_difficulty
            )
        } else {
            "no exploitability test (--attack-episodes 0)".into()
        };
        let _ = writeln!(
            o,
            "Robustness card v{} on {}: {} conditions, {} episodes each, evaluation seed {}; {}.\n",
            self.card_version,
            self.env,
            self.battery.len(),
            s.episodes,
            s.seed,
            attack
        );
        let _ = writeln!(
            o,
            "Returns (higher is better); each category: mean of its conditions / 10th percentile of all its episodes / \
             worst condition's mean (so the worst can lie above the 10th percentile). Score = mean of the three category means. Worst gap = the largest shortfall against the oracle (a controller that knows \
             each world's physics and state; lower is better), and where. Exploitability = return lost to the learned attacker; \
             planned = return lost to the attacker that plans its pushes against the policy (lower is better).\n"
        );
        if self.oracle.is_none() {
            let _ = writeln!(
                o,
                "No oracle plans {}: the worst gap and the oracle's line are left out.\n",
                self.env
            );
        }
        if let Some((g, oracle)) = self
            .oracle
            .as_ref()
            .and_then(|r| r.game.as_ref().map(|g| (g, r)))
        {
            let _ = writeln!(
                o,
                "Planned attack at D = {}: a controller that plans the game (max over its torques of min over the pushes) scores {} clean and {} against it (drop {}); the oracle scores {} clean.\n",
                g.difficulty,
                f1(g.clean),
                f1(g.attacked),
                f1(g.drop),
                f1(oracle.clean)
            );
        }
        let _ = writeln!(
            o,
            "| policy | method | seed | clean | parameter shifts | disturbances | sensing and actuation | score | worst | worst gap (where) | exploitability | planned |\n|---|---|---|---|---|---|---|---|---|---|---|---|"
        );
        for p in &self.policies {
            let cats: Vec<String> = p
                .categories
                .iter()
                .map(|c| {
                    format!(
                        "{} / {} / {}",
                        f1(c.score.mean),
                        f1(c.score.p10),
                        f1(c.score.worst)
                    )
                })
                .collect();
            let _ = writeln!(
                o,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                p.run,
                p.method,
                p.seed,
                f1(p.clean.mean),
                cats.join(" | "),
                f1(p.score),
                f1(p.worst),
                p.worst_gap
                    .map_or("-".into(), |g| format!("{} ({})", f1(g), p.worst_gap_at)),
                p.exploitability.as_ref().map_or("-".into(), |e| f1(e.drop)),
                p.planned_exploitability
                    .as_ref()
                    .map_or("-".into(), |e| f1(e.drop))
            );
        }
        let names: Vec<&str> = self.methods.iter().map(|m| m.method.as_str()).collect();
        let _ = writeln!(
            o,
            "\nPer test, mean / worst condition (averaged over each method's runs):\n\n| category | test | {} |\n|---|---|{}",
            names.join(" | "),
            "---|".repeat(names.len())
        );
        for g in &self.groups {
            let (group, cat) = (g.name.as_str(), g.category);
            let cells: Vec<String> = names
                .iter()
                .map(|m| {
                    let gs: Vec<&GroupScore> = self
                        .policies
                        .iter()
                        .filter(|p| p.method == *m)
                        .flat_map(|p| p.categories.iter().flat_map(|c| &c.groups))
                        .filter(|g| g.group == group)
                        .collect();
                    if gs.is_empty() {
                        return "-".into();
                    }
                    let mm = mean(&gs.iter().map(|g| g.mean).collect::<Vec<_>>());
                    let mw = mean(&gs.iter().map(|g| g.worst).collect::<Vec<_>>());
                    format!("{} / {}", f1(mm), f1(mw))
                })
                .collect();
            let _ = writeln!(o, "| {} | {group} | {} |", cat.label(), cells.join(" | "));
        }
        let _ = writeln!(
            o,
            "\nPer method, mean [95% CI across runs]:\n\n| method | runs | clean | score | worst | worst gap | parameter shifts | disturbances | sensing and actuation | exploitability | planned |\n|---|---|---|---|---|---|---|---|---|---|---|"
        );
        for m in &self.methods {
            let get = |name: &str| {
                m.metrics
                    .iter()
                    .find(|x| x.metric == name)
                    .map_or("-".into(), with_ci)
            };
            let _ = writeln!(
                o,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                m.method,
                m.runs,
                get("clean"),
                get("score"),
                get("worst"),
                get("worst gap"),
                get("parameter shifts"),
                get("disturbances"),
                get("sensing and actuation"),
                get("exploitability"),
                get("planned exploitability")
            );
        }
        let pairs = unique_in_order(
            self.comparisons
                .iter()
                .map(|c| (c.method.as_str(), c.baseline.as_str())),
        );
        if !pairs.is_empty() {
            let _ = writeln!(
                o,
                "\nPaired differences (method − baseline, paired by seed), mean [95% CI]; worst gap and exploitability: lower is better:\n\n| method − baseline | pairs | clean | score | worst | worst gap | parameter shifts | disturbances | sensing and actuation | exploitability | planned |\n|---|---|---|---|---|---|---|---|---|---|---|"
            );
            for (m, b) in pairs {
                let get = |metric: &str| {
                    self.comparison(m, b, metric)
                        .map_or("-".into(), |c| diff_text(&c.difference))
                };
                let n = self
                    .comparison(m, b, "score")
                    .map_or(0, |c| c.difference.a_values.len());
                let _ = writeln!(
                    o,
                    "| {m} − {b} | {n} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                    get("clean"),
                    get("score"),
                    get("worst"),
                    get("worst gap"),
                    get("parameter shifts"),
                    get("disturbances"),
                    get("sensing and actuation"),
                    get("exploitability"),
                    get("planned exploitability")
                );
            }
        }
        o
    }

    /// One CSV row per policy and condition (the figure's data).
    pub fn conditions_csv(&self) -> String {
        let mut o =
            String::from("run,method,seed,category,test,level,x,mean_return,oracle_return\n");
        for p in &self.policies {
            let oracle = |i: usize| {
                self.oracle
                    .as_ref()
                    .map_or(String::new(), |o| o.conditions[i].to_string())
            };
            for (i, (c, r)) in self.battery.iter().zip(&p.conditions).enumerate() {
                let or = oracle(i);
                let _ = writeln!(
                    o,
                    "{},{},{},{},{},\"{}\",{},{},{}",
                    p.run,
                    p.method,
                    p.seed,
                    c.category.label(),
                    c.group,
                    c.label,
                    c.x,
                    r,
                    or
                );
            }
        }
        o
    }

    /// The figure's panels: one per test, in the battery's order, a line per method (the mean over
    /// its runs) with a 95 % band across runs; each line starts from the clean return at the
    /// nominal world's place on the axis, so the panel shows the fall from nominal.
    pub fn charts(&self) -> Vec<Chart> {
        let names = unique_in_order(self.policies.iter().map(|p| p.method.as_str()));
        self.groups
            .iter()
            .filter_map(|g| {
                let (group, cat, axis, nominal) =
                    (g.name.as_str(), g.category, g.axis.as_str(), g.nominal);
                let idx: Vec<usize> = (0..self.battery.len())
                    .filter(|&i| self.battery[i].group == group)
                    .collect();
                if idx.is_empty() {
                    return None;
                }
                // Bands are cut at the runs' own range (plus a tenth of it): with two or three
                // runs a t-interval is many times wider than the data and would flatten every
                // line; cut, it still shows where the interval runs off the panel.
                let mut all: Vec<f64> = self
                    .policies
                    .iter()
                    .flat_map(|p| idx.iter().map(|&i| p.conditions[i]))
                    .collect();
                if nominal.is_some() {
                    all.extend(self.policies.iter().map(|p| p.clean.mean));
                }
                let (lo_all, hi_all) = all
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                        (a.min(v), b.max(v))
                    });
                let pad = 0.1 * (hi_all - lo_all);
                let clip = |v: f64| v.clamp(lo_all - pad, hi_all + pad);
                let mut series: Vec<Series> = names
                    .iter()
                    .map(|m| {
                        let runs: Vec<&PolicyCard> =
                            self.policies.iter().filter(|p| p.method == *m).collect();
                        // (x, values across runs), the nominal point first, sorted by x.
                        let mut points: Vec<(f64, Vec<f64>)> = idx
                            .iter()
                            .map(|&i| {
                                (
                                    self.battery[i].x,
                                    runs.iter().map(|p| p.conditions[i]).collect(),
                                )
                            })
                            .collect();
                        if let Some(x) = nominal {
                            points.push((x, runs.iter().map(|p| p.clean.mean).collect()));
                        }
                        points.sort_by(|a, b| a.0.total_cmp(&b.0));
                        let (mut y, mut lo, mut hi) = (vec![], vec![], vec![]);
                        for (_, v) in &points {
                            let (mu, half) = mean_ci95(v);
                            y.push(mu);
                            lo.push(clip(mu - half));
                            hi.push(clip(mu + half));
                        }
                        let n = runs.len();
                        Series {
                            label: format!("{m} ({n} run{})", if n == 1 { "" } else { "s" }),
                            x: points.iter().map(|p| p.0).collect(),
                            y,
                            band: (n >= 2).then_some((lo, hi)),
                        }
                    })
                    .collect();
                // The oracle's line: what was achievable in each world (no band: it is one
                // controller, the same for every method).
                if let Some(oracle) = &self.oracle {
                    let mut reference: Vec<(f64, f64)> = idx
                        .iter()
                        .map(|&i| (self.battery[i].x, oracle.conditions[i]))
                        .collect();
                    if let Some(x) = nominal {
                        reference.push((x, oracle.clean));
                    }
                    reference.sort_by(|a, b| a.0.total_cmp(&b.0));
                    series.push(Series {
                        label: "oracle (knows the physics)".into(),
                        x: reference.iter().map(|p| p.0).collect(),
                        y: reference.iter().map(|p| p.1).collect(),
                        band: None,
                    });
                }
                let title = match nominal {
                    Some(_) => format!("{}: {group} (incl. nominal)", cat.label()),
                    None => format!("{}: {group}", cat.label()),
                };
                Some(Chart {
                    title,
                    x_label: axis.into(),
                    y_label: "mean return".into(),
                    series,
                })
            })
            .collect()
    }

    /// Writes `card.json`, `card.md`, `conditions.csv` and `card.png` into `out`.
    pub fn write(&self, out: &Path) -> Result<()> {
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
        write_atomic(
            &out.join("card.json"),
            serde_json::to_string_pretty(self)?.as_bytes(),
        )?;
        write_atomic(&out.join("card.md"), self.markdown().as_bytes())?;
        write_atomic(
            &out.join("conditions.csv"),
            self.conditions_csv().as_bytes(),
        )?;
        plot::grid_charts(&out.join("card.png"), &self.charts(), 3)
    }
}
