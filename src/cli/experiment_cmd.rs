//! `ara3c sweep`, `ara3c recover`, `ara3c plot`: the robustness experiments one at a time.

use super::options::{at_least_one, prepare, EvalArgs};
use anyhow::{bail, Context, Result};
use ara3c::env::perturb::Impact;
use ara3c::experiments::eval;
use ara3c::experiments::figures;
use ara3c::experiments::plot::{self, Chart, Series};
use ara3c::experiments::recover;
use ara3c::experiments::sweep::{self, SweepSpec};
use ara3c::run;
use ara3c::run::policy::write_atomic;
use ara3c::world;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// The runs of a comma-separated list: at least one, none twice (a run listed twice would count
/// as two seeds in every mean and interval).
fn split_runs(list: &str, flag: &str) -> Result<Vec<PathBuf>> {
    let runs: Vec<PathBuf> = list
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(PathBuf::from)
        .collect();
    if runs.is_empty() {
        bail!("{flag} names no run");
    }
    super::options::refuse_duplicate_runs(flag, &runs)?;
    Ok(runs)
}

fn write(path: &Path, text: &str) -> Result<()> {
    if let Some(dir) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    write_atomic(path, text.as_bytes())
}

#[derive(Args)]
pub struct SweepCmd {
    /// Run directories (or policy files), comma-separated.
    #[arg(long)]
    policy: String,
    /// NAME=FROM:TO:POINTS, e.g. difficulty=0:1:11 or end_mass=0:0.08:5.
    #[arg(long)]
    param: SweepSpec,
    /// One line per algorithm (mean over its runs, 95% CI across runs) instead of per run.
    #[arg(long)]
    by_algo: bool,
    /// Output folder for sweep.csv, sweep-groups.csv and sweep.png.
    #[arg(long, default_value = "sweep")]
    out: PathBuf,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    #[command(flatten)]
    eval: EvalArgs,
}

/// A run's short name: its folder's name, or `folder/stem` for a policy file inside a run.
fn short_name(path: &std::path::Path) -> String {
    let name = |p: &std::path::Path| {
        p.file_name().map_or_else(
            || p.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        )
    };
    if path.is_dir() {
        return name(path);
    }
    let stem = path
        .file_stem()
        .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
    match path.parent().filter(|p| !p.as_os_str().is_empty()) {
        Some(dir) if stem == "policy" => name(dir),
        Some(dir) => format!("{}/{stem}", name(dir)),
        None => stem,
    }
}

/// Prepares sweep entries for a list of runs.
fn entries(runs: &[PathBuf], args: &EvalArgs, by_algo: bool) -> Result<Vec<sweep::Entry>> {
    // Legends name a run by its folder (`ar-a3c-seed0`, `run/best` for a file in it) rather
    // than its whole path; if two runs share a short name, the paths are used.
    let short: Vec<String> = runs.iter().map(|r| short_name(r)).collect();
    let unique = ara3c::stats::unique_in_order(short.iter()).len() == short.len();
    runs.iter()
        .zip(short)
        .map(|(r, short)| {
            let (actor, settings, opponent) = prepare(r, args)?;
            let label = if unique {
                short
            } else {
                r.display().to_string()
            };
            let group = if by_algo {
                run::read_run_config(&run::policy::run_dir_of(r))
                    .map(|c| c.algo.to_string())
                    .unwrap_or_else(|_| label.clone())
            } else {
                label.clone()
            };
            Ok(sweep::Entry {
                label,
                group,
                actor,
                settings,
                opponent,
            })
        })
        .collect()
}

pub fn run_sweep(cmd: SweepCmd) -> Result<ExitCode> {
    sweep::check_points(&cmd.param)?;
    cmd.eval.check()?;
    let runs = split_runs(&cmd.policy, "--policy")?;
    // A flag fixing the swept parameter would be overridden at every point without a word.
    let name = &cmd.param.param;
    if name == "difficulty" && cmd.eval.difficulty.is_some() {
        bail!("--difficulty and --param difficulty=… both set the difficulty: drop --difficulty");
    }
    if cmd.eval.physics.sets(name) {
        bail!(
            "--{} sets {name}, which --param {name}=… sweeps: drop --{}",
            name.replace('_', "-"),
            name.replace('_', "-")
        );
    }
    if cmd.param.param == "difficulty" && cmd.eval.adversary == "none" {
        bail!("sweeping difficulty with --adversary none changes nothing: choose --adversary own, random, inverse or a run");
    }
    let mut entries = entries(&runs, &cmd.eval, cmd.by_algo)?;
    let bar = if cmd.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(0)
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} evaluations | ETA {eta}")
            .expect("template"),
    );
    let result = sweep::run(&mut entries, &cmd.param, |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    });
    bar.finish_and_clear();
    let (points, partial) = match result {
        Ok(points) => (points, None),
        Err(e) => match e.downcast::<sweep::Partial>() {
            Ok(p) => {
                let what = p.to_string();
                (p.points, Some(what))
            }
            Err(e) => return Err(e),
        },
    };
    if let Some(what) = partial {
        // Interrupted: keep what was measured, then exit 130.
        std::fs::create_dir_all(&cmd.out)
            .with_context(|| format!("cannot create {}", cmd.out.display()))?;
        write(
            &cmd.out.join("sweep.csv"),
            &sweep::points_csv(&cmd.param.param, &points),
        )?;
        return Err(ara3c::interrupt::Interrupted {
            saved: format!(
                "{what}; the finished points are in {}",
                cmd.out.join("sweep.csv").display()
            ),
        }
        .into());
    }
    let groups = sweep::aggregate(&points);
    let name = &cmd.param.param;
    write(
        &cmd.out.join("sweep.csv"),
        &sweep::points_csv(name, &points),
    )?;
    write(
        &cmd.out.join("sweep-groups.csv"),
        &sweep::groups_csv(name, &groups),
    )?;
    let chart = Chart {
        title: format!("return vs {name} (adversary: {})", cmd.eval.adversary),
        x_label: name.clone(),
        y_label: "episode return".into(),
        series: sweep::group_series(&groups),
    };
    plot::line_chart(&cmd.out.join("sweep.png"), &chart)?;
    println!(
        "{:<40} {:>10} {:>10} {:>22}",
        "group", name, "mean", "95% CI"
    );
    for g in &groups {
        println!(
            "{:<40} {:>10.4} {:>10.1} [{:>9.1}, {:>9.1}]",
            g.group, g.value, g.mean, g.ci95_low, g.ci95_high
        );
    }
    println!(
        "wrote {}/sweep.csv, sweep-groups.csv, sweep.png",
        cmd.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

#[derive(Args)]
pub struct RecoverCmd {
    /// Run directory or policy file.
    #[arg(long)]
    policy: PathBuf,
    /// Steps per episode.
    #[arg(long, default_value_t = 1000, value_parser = at_least_one)]
    steps: usize,
    /// Output folder for recover.csv and recover.png.
    #[arg(long, default_value = "recover")]
    out: PathBuf,
    /// Print the report as JSON instead of text.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    eval: EvalArgs,
}

/// The impact of `ara3c recover` when `--impact` is not given.
const DEFAULT_IMPACT: Impact = Impact::torque(6.0, 300, 5);

pub fn run_recover(cmd: RecoverCmd) -> Result<ExitCode> {
    cmd.eval.check()?;
    let (mut actor, settings, mut opponent) = prepare(&cmd.policy, &cmd.eval)?;
    // `--impact FORCE@STEP:STEPS` (a perturbation flag) says which impact; default 6@300:5.
    let impact = cmd.eval.physics.impact().unwrap_or(DEFAULT_IMPACT);
    let r = recover::recover(&mut actor, &mut opponent, &settings, impact, cmd.steps)?;
    let csv = r.per_step_csv();
    write(&cmd.out.join("recover.csv"), &csv)?;
    let chart = Chart {
        title: format!(
            "reward after an external force of {} at step {}",
            r.impact.force, r.impact.start
        ),
        x_label: "step".into(),
        y_label: "reward".into(),
        series: vec![Series {
            label: short_name(&cmd.policy),
            x: r.per_step.iter().map(|s| s.step as f64).collect(),
            y: r.per_step.iter().map(|s| s.mean_reward).collect(),
            band: Some((
                r.per_step.iter().map(|s| s.ci95_low).collect(),
                r.per_step.iter().map(|s| s.ci95_high).collect(),
            )),
        }],
    };
    // A marker where the impact acts: a vertical line at its first and its last step.
    let finite = r
        .per_step
        .iter()
        .flat_map(|s| [s.ci95_low, s.ci95_high, s.mean_reward])
        .filter(|v| v.is_finite());
    let (lo, hi) = finite.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    let mut chart = chart;
    if lo.is_finite() && hi.is_finite() {
        let (a, b) = (
            r.impact.start as f64,
            (r.impact.start + r.impact.steps.max(1) - 1) as f64,
        );
        chart.series.push(Series {
            label: format!("impact {}", r.impact),
            x: vec![a, a, f64::NAN, b, b],
            y: vec![lo, hi, f64::NAN, hi, lo],
            band: None,
        });
    }
    plot::line_chart(&cmd.out.join("recover.png"), &chart)?;
    // Stopped by a signal: the files hold the episodes played; say so and exit 130.
    let stopped = || -> Result<ExitCode> {
        Err(ara3c::interrupt::Interrupted {
            saved: format!(
                "recovery measurement stopped after {} of {} episodes; their result is in {}/recover.csv and recover.png",
                r.episodes,
                settings.episodes,
                cmd.out.display()
            ),
        }
        .into())
    };
    if cmd.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return if r.interrupted {
            stopped()
        } else {
            Ok(ExitCode::SUCCESS)
        };
    }
    println!(
        "impact {} over {} episodes of {} steps: recovered in {} of {}",
        r.impact, r.episodes, r.steps, r.recovered, r.episodes
    );
    if let Some(t) = &r.recovery {
        println!(
            "time to recover (|theta| < {} rad for {} s after the impact ends): mean {:.2} s (95% CI [{:.2}, {:.2}]), median {:.2} s, max {:.2} s",
            recover::UPRIGHT_TOLERANCE, recover::SETTLE_SECONDS, t.mean, t.ci95_low, t.ci95_high, t.median, t.max
        );
    }
    println!(
        "return: mean {:.1} (95% CI [{:.1}, {:.1}])",
        r.returns.mean, r.returns.ci95_low, r.returns.ci95_high
    );
    println!("wrote {}/recover.csv, recover.png", cmd.out.display());
    if r.interrupted {
        return stopped();
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Args)]
pub struct PlotCmd {
    /// Training curves of these runs (comma-separated): one line per algorithm, band across seeds (give this or --trace; no default).
    #[arg(long, conflicts_with = "trace")]
    runs: Option<String>,
    /// An episode trace of this run: torques and angular velocity against time, and a phase portrait (give this or --runs; no default).
    #[arg(long)]
    trace: Option<PathBuf>,
    /// Output PNG (a CSV of the data is written beside it).
    #[arg(long, default_value = "plot.png")]
    out: PathBuf,
    /// Plot every Nth episode of long training curves.
    #[arg(long, default_value_t = 10, value_parser = at_least_one)]
    stride: usize,
    #[command(flatten)]
    eval: EvalArgs,
}

pub fn run_plot(cmd: PlotCmd) -> Result<ExitCode> {
    if cmd.eval.episodes.is_some() {
        bail!("--episodes does not apply to plot: training curves show every episode of the runs (thin them with --stride) and --trace plays one episode");
    }
    cmd.eval.check()?;
    let csv_path = cmd.out.with_extension("csv");
    if let Some(dir) = cmd.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    match (&cmd.runs, &cmd.trace) {
        (Some(list), None) => {
            let runs = split_runs(list, "--runs")?;
            let (series, csv) = figures::training_curves(&runs, cmd.stride)?;
            let chart = Chart {
                title: "training: moving average of the return".into(),
                x_label: "episode".into(),
                y_label: "moving average return".into(),
                series,
            };
            plot::line_chart(&cmd.out, &chart)?;
            write(&csv_path, &csv)?;
            println!("wrote {} and {}", cmd.out.display(), csv_path.display());
        }
        (None, Some(run_dir)) => {
            let (mut actor, mut settings, mut opponent) = prepare(run_dir, &cmd.eval)?;
            settings.episodes = 1;
            let mut env = eval::make_env(&settings, &actor)?;
            let mut trace = vec![];
            eval::play_episode(
                env.as_mut(),
                &mut actor,
                &mut opponent,
                &settings,
                0,
                Some(&mut trace),
            )?;
            let spec = world::spec(&settings.env, &settings.physics)?;
            let title = format!(
                "{} vs {} (D = {})",
                run_dir.display(),
                opponent.describe(),
                settings.difficulty
            );
            let (panels, phase) = figures::trace_charts(&trace, &spec, &title);
            plot::stacked_charts(&cmd.out, &panels)?;
            let mut wrote = vec![cmd.out.display().to_string()];
            // A phase portrait only where the state has an angle and its rate.
            if let Some(phase) = &phase {
                let phase_path = cmd.out.with_file_name(format!(
                    "{}-phase.png",
                    cmd.out
                        .file_stem()
                        .map(|s| s.to_string_lossy().into_owned())
                        .unwrap_or_else(|| "plot".into())
                ));
                plot::line_chart(&phase_path, phase)?;
                wrote.push(phase_path.display().to_string());
            }
            write(&csv_path, &figures::trace_csv(&trace, &spec))?;
            wrote.push(csv_path.display().to_string());
            println!("wrote {}", wrote.join(", "));
        }
        _ => bail!(
            "give --runs RUN[,RUN...] for training curves or --trace RUN for an episode trace"
        ),
    }
    Ok(ExitCode::SUCCESS)
}
