//! Sweeps: the return of one or several policies as one parameter of the world changes — the
//! adversary's difficulty (figure 2b), the end mass (figure 5), length, friction, noise …
//! Each point is an evaluation with the same seeds, so the curves differ by the policies only.
//!
//! What can be swept is not a list kept here: it is `difficulty`, every float field of the
//! environment's parameter table and every float field of the perturbation table, so a new
//! environment's parameters are sweepable as soon as it is registered.

use crate::env::perturb::Perturbations;
use crate::experiments::eval::{self, EvalSettings, Opponent};
use crate::fields::Kind;
use crate::run::policy::Actor;
use crate::stats::{mean_ci95, unique_in_order, Stats};
use crate::world;
use anyhow::{bail, Result};
use serde::Serialize;
use std::fmt;
use std::str::FromStr;

/// The parameters a sweep can move on environment `env`: `difficulty`, then the float fields
/// of its parameter table, then those of the perturbations.
pub fn parameters(env: &str) -> Result<Vec<&'static str>> {
    let mut out = vec!["difficulty"];
    let fields = world::parameters(env)?
        .into_iter()
        .chain(Perturbations::fields());
    out.extend(fields.filter(|f| f.kind == Kind::Float).map(|f| f.name));
    Ok(out)
}

/// `NAME=FROM:TO:POINTS`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SweepSpec {
    pub param: String,
    pub from: f64,
    pub to: f64,
    pub points: usize,
}

impl FromStr for SweepSpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad =
            || format!("invalid sweep `{s}`: expected NAME=FROM:TO:POINTS, e.g. difficulty=0:1:11");
        let (name, range) = s.split_once('=').ok_or_else(bad)?;
        let parts: Vec<&str> = range.split(':').collect();
        let [from, to, points] = parts[..] else {
            return Err(bad());
        };
        let name = name.trim().to_string();
        if name.is_empty() {
            return Err(bad());
        }
        let spec = SweepSpec {
            param: name,
            from: from.trim().parse().map_err(|_| bad())?,
            to: to.trim().parse().map_err(|_| bad())?,
            points: points.trim().parse().map_err(|_| bad())?,
        };
        if spec.points == 0 || !spec.from.is_finite() || !spec.to.is_finite() {
            return Err(bad());
        }
        Ok(spec)
    }
}

impl fmt::Display for SweepSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}={}:{}:{}",
            self.param, self.from, self.to, self.points
        )
    }
}

impl SweepSpec {
    pub fn values(&self) -> Vec<f64> {
        if self.points == 1 {
            return vec![self.from];
        }
        (0..self.points)
            .map(|i| self.from + (self.to - self.from) * i as f64 / (self.points - 1) as f64)
            .collect()
    }

    /// Checks that environment `env` has the parameter; the error lists the ones it has.
    pub fn check(&self, env: &str) -> Result<()> {
        let names = parameters(env)?;
        let physical = world::parameters(env)
            .map(|f| f.iter().any(|f| f.name == self.param))
            .unwrap_or(false);
        if physical && crate::rig::is_rig(env) {
            // A sweep of it would measure one world, labelled as several.
            bail!(
                "cannot sweep {}",
                crate::rig::physics_note(env, &self.param)
            );
        }
        if !names.contains(&self.param.as_str()) {
            bail!(
                "cannot sweep `{}` on {env}: choose one of {}",
                self.param,
                names.join(", ")
            );
        }
        Ok(())
    }

    /// Settings with the parameter set to `value`.
    pub fn apply(&self, base: &EvalSettings, value: f64) -> Result<EvalSettings> {
        self.check(&base.env)?;
        let mut s = base.clone();
        let name = self.param.as_str();
        if name == "difficulty" {
            s.difficulty = value;
        } else if world::parameters(&s.env)?.iter().any(|f| f.name == name) {
            s.physics.set(name, value);
        } else {
            s.perturb.set_float(name, value)?;
        }
        Ok(s)
    }
}

/// One policy to sweep: a label (the run), a group (its algorithm), and how to evaluate it.
pub struct Entry {
    pub label: String,
    pub group: String,
    pub actor: Actor,
    pub settings: EvalSettings,
    pub opponent: Opponent,
}

/// One point of one policy's curve.
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct Point {
    pub label: String,
    pub group: String,
    pub value: f64,
    pub stats: Stats,
}

/// A sweep stopped by Ctrl-C / SIGTERM: the points finished before the stop, for the caller to
/// save (a partial result is never cached as if it were whole).
#[derive(Debug, thiserror::Error)]
#[error("sweep stopped after {} of {total} points", points.len())]
pub struct Partial {
    pub points: Vec<Point>,
    pub total: usize,
}

/// Evaluates every entry at every value; `progress` is called after each point. A stop request
/// ends it with a [`Partial`] error holding the finished points.
pub fn run(
    entries: &mut [Entry],
    spec: &SweepSpec,
    mut progress: impl FnMut(usize, usize),
) -> Result<Vec<Point>> {
    for e in entries.iter() {
        spec.check(&e.settings.env)?;
    }
    let values = spec.values();
    let total = values.len() * entries.len();
    let mut out = Vec::with_capacity(total);
    for e in entries.iter_mut() {
        for &v in &values {
            let settings = spec.apply(&e.settings, v)?;
            let report = match eval::evaluate(&mut e.actor, &mut e.opponent, &settings) {
                Ok(r) => r,
                Err(err)
                    if err
                        .downcast_ref::<crate::interrupt::Interrupted>()
                        .is_some() =>
                {
                    return Err(Partial { points: out, total }.into());
                }
                Err(err) => return Err(err),
            };
            out.push(Point {
                label: e.label.clone(),
                group: e.group.clone(),
                value: v,
                stats: report.stats,
            });
            progress(out.len(), total);
        }
    }
    Ok(out)
}

/// A group's curve across seeds: at each value the mean of the policies' means, with a 95 %
/// t-interval across policies (seeds), which is what a claim about an algorithm needs. With one
/// policy the interval is that policy's own (across episodes).
#[derive(Clone, Debug, Serialize)]
pub struct GroupPoint {
    pub group: String,
    pub value: f64,
    pub policies: usize,
    pub mean: f64,
    pub ci95_low: f64,
    pub ci95_high: f64,
}

pub fn aggregate(points: &[Point]) -> Vec<GroupPoint> {
    let mut out = vec![];
    for g in unique_in_order(points.iter().map(|p| &p.group)) {
        let values = unique_in_order(points.iter().filter(|p| &p.group == g).map(|p| p.value));
        for v in values {
            let pts: Vec<&Point> = points
                .iter()
                .filter(|p| &p.group == g && p.value == v)
                .collect();
            let means: Vec<f64> = pts.iter().map(|p| p.stats.mean).collect();
            let n = means.len();
            let (mean, half) = mean_ci95(&means);
            let (lo, hi) = if n > 1 {
                (mean - half, mean + half)
            } else {
                (pts[0].stats.ci95_low, pts[0].stats.ci95_high)
            };
            out.push(GroupPoint {
                group: g.clone(),
                value: v,
                policies: n,
                mean,
                ci95_low: lo,
                ci95_high: hi,
            });
        }
    }
    out
}

/// CSV of the points, one row per policy and value.
pub fn points_csv(param: &str, points: &[Point]) -> String {
    let mut s = format!("policy,group,{param},n,mean,std,ci95_low,ci95_high,min,q05,median,max\n");
    for p in points {
        let t = &p.stats;
        s.push_str(&format!(
            "{},{},{},{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4}\n",
            p.label,
            p.group,
            p.value,
            t.n,
            t.mean,
            t.std,
            t.ci95_low,
            t.ci95_high,
            t.min,
            t.q05,
            t.median,
            t.max
        ));
    }
    s
}

/// CSV of the group curves.
pub fn groups_csv(param: &str, groups: &[GroupPoint]) -> String {
    let mut s = format!("group,{param},policies,mean,ci95_low,ci95_high\n");
    for g in groups {
        s.push_str(&format!(
            "{},{},{},{:.4},{:.4},{:.4}\n",
            g.group, g.value, g.policies, g.mean, g.ci95_low, g.ci95_high
        ));
    }
    s
}

/// Chart series: one per group (mean with its CI band).
pub fn group_series(groups: &[GroupPoint]) -> Vec<crate::experiments::plot::Series> {
    let mut names: Vec<String> = vec![];
    for g in groups {
        if !names.contains(&g.group) {
            names.push(g.group.clone());
        }
    }
    names
        .into_iter()
        .map(|name| {
            let pts: Vec<&GroupPoint> = groups.iter().filter(|g| g.group == name).collect();
            crate::experiments::plot::Series {
                label: name,
                x: pts.iter().map(|p| p.value).collect(),
                y: pts.iter().map(|p| p.mean).collect(),
                band: Some((
                    pts.iter().map(|p| p.ci95_low).collect(),
                    pts.iter().map(|p| p.ci95_high).collect(),
                )),
            }
        })
        .collect()
}

pub fn check_points(spec: &SweepSpec) -> Result<()> {
    if spec.points > 1000 {
        bail!(
            "{} points is too many for one sweep (at most 1000)",
            spec.points
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(label: &str, group: &str, value: f64, mean: f64) -> Point {
        Point {
            label: label.into(),
            group: group.into(),
            value,
            stats: Stats::of(&[mean]).unwrap(),
        }
    }

    #[test]
    fn groups_of_several_policies_list_each_value_once_in_order() {
        let mut points = vec![];
        for (label, group) in [("a0", "a3c"), ("a1", "a3c"), ("r0", "ar"), ("r1", "ar")] {
            for (i, v) in [0.0, 0.5, 1.0].into_iter().enumerate() {
                points.push(point(
                    label,
                    group,
                    v,
                    -100.0 - i as f64 - label.len() as f64,
                ));
            }
        }
        let groups = aggregate(&points);
        assert_eq!(groups.len(), 6);
        assert!(groups.iter().all(|g| g.policies == 2));
        let series = group_series(&groups);
        assert_eq!(series.len(), 2);
        for s in &series {
            assert!(
                s.x.windows(2).all(|w| w[0] < w[1]),
                "{}: {:?}",
                s.label,
                s.x
            );
            assert_eq!(s.x.len(), 3);
        }
    }
}
