//! The data behind the paper's figures, shaped for [`crate::experiments::plot`]: training curves across
//! seeds (figure 2a) and an episode's trace (figure 8). Sweeps (figures 2b, 5) live in
//! [`crate::experiments::sweep`], recovery (figure 7) in [`crate::experiments::recover`].

use crate::env::pendulum::angle_normalize;
use crate::env::EnvSpec;
use crate::experiments::eval::TraceStep;
use crate::experiments::plot::{Chart, Series};
use crate::run::{self, PROGRESS_FILE};
use crate::stats::mean_ci95;
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

/// (episode, moving-average return) rows of one run, sorted by episode.
pub type Curve = Vec<(usize, f64)>;

/// One run's moving-average return by episode.
pub fn read_curve(run_dir: &Path) -> Result<Curve> {
    let path = run_dir.join(PROGRESS_FILE);
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let mut rows = vec![];
    for (i, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let parsed = (f.len() == 8)
            .then(|| Some((f[0].parse::<usize>().ok()?, f[6].parse::<f64>().ok()?)))
            .flatten();
        let (episode, ma) =
            parsed.with_context(|| format!("{}:{}: not a progress row", path.display(), i + 1))?;
        rows.push((episode, ma));
    }
    if rows.is_empty() {
        bail!("{} has no episodes yet", path.display());
    }
    rows.sort_by_key(|r| r.0);
    Ok(rows)
}

/// Training curves: one series per algorithm (from each run's config), the mean over its runs'
/// moving averages with a 95 % band across runs (seeds); a single run is drawn without a band.
/// Also returns the CSV of the plotted data.
pub fn training_curves(runs: &[PathBuf], stride: usize) -> Result<(Vec<Series>, String)> {
    let mut groups: Vec<(String, Vec<Curve>)> = vec![];
    for r in runs {
        let algo = run::read_run_config(r)?.algo.to_string();
        let curve = read_curve(r)?;
        match groups.iter_mut().find(|g| g.0 == algo) {
            Some(g) => g.1.push(curve),
            None => groups.push((algo, vec![curve])),
        }
    }
    let stride = stride.max(1);
    let mut csv = String::from("algorithm,episode,runs,mean_moving_average,band_low,band_high\n");
    let mut series = vec![];
    for (algo, curves) in groups {
        let len = curves.iter().map(|c| c.len()).min().unwrap_or(0);
        let (mut x, mut y, mut lo, mut hi) = (vec![], vec![], vec![], vec![]);
        for i in (0..len).step_by(stride) {
            let vals: Vec<f64> = curves.iter().map(|c| c[i].1).collect();
            let n = vals.len();
            let (mean, half) = mean_ci95(&vals);
            x.push(curves[0][i].0 as f64);
            y.push(mean);
            lo.push(mean - half);
            hi.push(mean + half);
            csv.push_str(&format!(
                "{algo},{},{n},{mean:.4},{:.4},{:.4}\n",
                curves[0][i].0,
                mean - half,
                mean + half
            ));
        }
        let band = (curves.len() > 1).then_some((lo, hi));
        series.push(Series {
            label: match curves.len() {
                1 => format!("{algo} (1 run)"),
                n => format!("{algo} ({n} runs)"),
            },
            x,
            y,
            band,
        });
    }
    Ok((series, csv))
}

/// Which values of a trace step a group of columns reads.
type Values = fn(&TraceStep) -> &Vec<f64>;

/// Every named series of a trace, in order: the state values, then the protagonist's and the
/// adversary's action values, as (name, values per step). Names come from the spec; a trace
/// value the spec has no name for is called by its index.
fn trace_columns(trace: &[TraceStep], spec: &EnvSpec) -> Vec<(String, Vec<f64>)> {
    let width =
        |f: fn(&TraceStep) -> &Vec<f64>| trace.iter().map(|s| f(s).len()).max().unwrap_or(0);
    let name = |names: &[String], prefix: &str, i: usize| match names.get(i) {
        Some(n) => format!("{prefix}{n}"),
        None => format!("{prefix}{i}"),
    };
    let mut out = vec![];
    let groups: [(&[String], &str, Values); 3] = [
        (&spec.state_names, "", |s| &s.state),
        (&spec.action_names, "protagonist ", |s| &s.protagonist),
        (&spec.adversary_names, "adversary ", |s| &s.adversary),
    ];
    for (names, prefix, get) in groups {
        for i in 0..width(get) {
            let values = trace
                .iter()
                .map(|s| get(s).get(i).copied().unwrap_or(f64::NAN))
                .collect();
            out.push((name(names, prefix, i), values));
        }
    }
    out
}

/// A wrapped angle with a NaN inserted where it jumps across ±π, so a line chart breaks there
/// instead of drawing a line across the whole plot. The NaN replaces the point after the jump's
/// predecessor, keeping the length (one point per step).
fn break_at_wraps(theta: &[f64]) -> Vec<f64> {
    let mut out = theta.to_vec();
    for i in 1..theta.len() {
        if (theta[i] - theta[i - 1]).abs() > std::f64::consts::PI {
            out[i - 1] = f64::NAN;
        }
    }
    out
}

/// Figure 8 for any environment: one panel per state value and per action value of both
/// players against time, and, where the state has an angle `theta` and its rate `thetadot`,
/// the phase portrait θ–θ̇ (θ wrapped to [−π, π)). Other environments get no phase portrait.
pub fn trace_charts(
    trace: &[TraceStep],
    spec: &EnvSpec,
    title: &str,
) -> (Vec<Chart>, Option<Chart>) {
    let dt = spec.time_step();
    let t: Vec<f64> = trace.iter().map(|s| s.step as f64 * dt).collect();
    let panels = trace_columns(trace, spec)
        .into_iter()
        .map(|(name, y)| {
            // An angle is drawn wrapped to [−π, π) (0 = upright), broken where it wraps, so
            // the panel shows where the pendulum is rather than how many turns it made.
            let y = if name == "theta" {
                break_at_wraps(&y.iter().map(|&v| angle_normalize(v)).collect::<Vec<_>>())
            } else {
                y
            };
            (name, y)
        })
        .map(|(name, y)| Chart {
            title: format!("{title}: {name}"),
            x_label: spec.time_label().into(),
            y_label: name.clone(),
            series: vec![Series {
                label: name,
                x: t.clone(),
                y,
                band: None,
            }],
        })
        .collect();
    let phase = match (spec.state_index("theta"), spec.state_index("thetadot")) {
        (Some(th), Some(thd)) => {
            let theta: Vec<f64> = trace
                .iter()
                .map(|s| s.state.get(th).map_or(f64::NAN, |&v| angle_normalize(v)))
                .collect();
            let x = break_at_wraps(&theta);
            // The rate is broken at the same points, so each piece is one line.
            let y = trace
                .iter()
                .zip(&x)
                .map(|(s, xi)| {
                    if xi.is_nan() {
                        f64::NAN
                    } else {
                        s.state.get(thd).copied().unwrap_or(f64::NAN)
                    }
                })
                .collect();
            Some(Chart {
                title: format!("{title}: phase portrait"),
                x_label: "theta (rad, 0 = upright)".into(),
                y_label: "dtheta/dt (rad/s)".into(),
                series: vec![Series {
                    label: "trajectory".into(),
                    x,
                    y,
                    band: None,
                }],
            })
        }
        _ => None,
    };
    (panels, phase)
}

/// CSV of a trace: step, time, every state and action value under its spec name, reward.
pub fn trace_csv(trace: &[TraceStep], spec: &EnvSpec) -> String {
    let columns = trace_columns(trace, spec);
    let header: Vec<String> = columns.iter().map(|(n, _)| n.replace(' ', "_")).collect();
    let mut s = format!(
        "step,time,{}reward\n",
        header.iter().map(|h| format!("{h},")).collect::<String>()
    );
    let dt = spec.time_step();
    for (row, r) in trace.iter().enumerate() {
        s.push_str(&format!("{},{:.4},", r.step, r.step as f64 * dt));
        for (_, values) in &columns {
            s.push_str(&format!("{:?},", values[row]));
        }
        s.push_str(&format!("{:?}\n", r.reward));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrapped_angles_break_where_they_cross_pi() {
        let theta = [3.0, 3.1, -3.1, -3.0, 0.0];
        let out = break_at_wraps(&theta);
        assert!(out[1].is_nan(), "{out:?}");
        assert_eq!(out.iter().filter(|v| v.is_nan()).count(), 1);
        assert_eq!((out[0], out[2], out[3]), (3.0, -3.1, -3.0));
    }
}
