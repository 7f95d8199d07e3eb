//! The data behind the paper's figures, shaped for [`crate::experiments::plot`]: training curves across
//! seeds (figure 2a) and an episode's trace (figure 8). Sweeps (figures 2b, 5) live in
//! [`crate::experiments::sweep`], recovery (figure 7) in [`crate::experiments::recover`].

use crate::experiments::eval::TraceStep;
use crate::experiments::plot::{Chart, Series};
use crate::experiments::stats::mean_ci95;
use crate::run::{self, PROGRESS_FILE};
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
            label: format!("{algo} ({} runs)", curves.len()),
            x,
            y,
            band,
        });
    }
    Ok((series, csv))
}

/// Figure 8: protagonist torque, adversary torque and angular velocity against time, and the
/// phase portrait θ–θ̇ (θ wrapped to [−π, π)).
pub fn trace_charts(trace: &[TraceStep], dt: f64, title: &str) -> (Vec<Chart>, Chart) {
    let t: Vec<f64> = trace.iter().map(|s| s.step as f64 * dt).collect();
    let series = |label: &str, y: Vec<f64>| Series {
        label: label.into(),
        x: t.clone(),
        y,
        band: None,
    };
    let panel = |name: &str, unit: &str, y: Vec<f64>| Chart {
        title: format!("{title}: {name}"),
        x_label: "time (s)".into(),
        y_label: unit.into(),
        series: vec![series(name, y)],
    };
    let panels = vec![
        panel(
            "protagonist torque",
            "N m",
            trace.iter().map(|s| s.protagonist_torque).collect(),
        ),
        panel(
            "adversary torque",
            "N m",
            trace.iter().map(|s| s.adversary_torque).collect(),
        ),
        panel(
            "angular velocity",
            "rad/s",
            trace.iter().map(|s| s.thetadot).collect(),
        ),
    ];
    let phase = Chart {
        title: format!("{title}: phase portrait"),
        x_label: "theta (rad, 0 = upright)".into(),
        y_label: "dtheta/dt (rad/s)".into(),
        series: vec![Series {
            label: "trajectory".into(),
            x: trace
                .iter()
                .map(|s| crate::env::pendulum::angle_normalize(s.theta))
                .collect(),
            y: trace.iter().map(|s| s.thetadot).collect(),
            band: None,
        }],
    };
    (panels, phase)
}

/// CSV of a trace.
pub fn trace_csv(trace: &[TraceStep], dt: f64) -> String {
    let mut s =
        String::from("step,time,theta,thetadot,protagonist_torque,adversary_torque,reward\n");
    for r in trace {
        s.push_str(&format!(
            "{},{:.4},{:?},{:?},{:?},{:?},{:?}\n",
            r.step,
            r.step as f64 * dt,
            r.theta,
            r.thetadot,
            r.protagonist_torque,
            r.adversary_torque,
            r.reward
        ));
    }
    s
}
