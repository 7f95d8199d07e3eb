//! `ara3c reproduce`: the paper's experiments in one command, with several seeds and confidence
//! intervals — training curves (figure 2a), return under a growing adversary (2b), under added
//! end mass (5), recovery after an impact (7), an episode trace (8), plus the best-response
//! attack the paper could not run — written as PNG figures, CSV data and `REPORT.md`.
//!
//! Every stage's output is a file; a stage whose file exists is skipped, and unfinished training
//! runs resume from their checkpoints, so an interrupted reproduction continues where it stopped.

use crate::env::perturb::Impact;
use crate::env::registry;
use crate::experiments::attack::{self, AttackReport, AttackSettings};
use crate::experiments::eval::{self, EvalSettings, Opponent};
use crate::experiments::figures;
use crate::experiments::plot::{self, Chart};
use crate::experiments::recover;
use crate::experiments::stats::{t975, Stats};
use crate::experiments::sweep::{self, Entry, GroupPoint, SweepSpec};
use crate::run::config::{Algo, TrainConfig};
use crate::run::policy::{self, write_atomic, Actor};
use crate::run::{self, RunOptions, Summary, SUMMARY_FILE};
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

/// What to reproduce and how thoroughly.
#[derive(Clone, Debug)]
pub struct ReproduceSettings {
    pub out: PathBuf,
    pub seeds: usize,
    /// Training episodes per run.
    pub episodes: usize,
    /// Evaluation episodes per point.
    pub eval_episodes: usize,
    /// Training episodes of each best-response attacker.
    pub attack_episodes: usize,
    /// Training settings shared by both algorithms (`algo`, `seed` and `episodes` are set per
    /// run); [`paper_config`] by default.
    pub training: TrainConfig,
    pub quiet: bool,
}

impl ReproduceSettings {
    /// The full reproduction.
    pub fn full(out: PathBuf, seeds: usize) -> Self {
        ReproduceSettings {
            out,
            seeds,
            episodes: TrainConfig::default().episodes,
            eval_episodes: 100,
            attack_episodes: 3000,
            training: paper_config(Algo::ArA3c, 0, TrainConfig::default().episodes),
            quiet: false,
        }
    }

    /// A reduced run for CI: same stages, fewer episodes.
    pub fn quick(out: PathBuf, seeds: usize) -> Self {
        ReproduceSettings {
            episodes: 3000,
            eval_episodes: 30,
            attack_episodes: 1000,
            ..Self::full(out, seeds)
        }
    }
}

const ALGOS: [Algo; 2] = [Algo::A3c, Algo::ArA3c];
/// Difficulty of the adversary during AR-A3C training and of the attacks [code: last D 0.2].
const DIFFICULTY: f64 = 0.2;
/// The impact of figure 7: twice the actuator's limit for half a second, once balanced.
const IMPACT: Impact = Impact {
    torque: 4.0,
    start: 300,
    steps: 10,
};

/// The paper's simulation settings: gym's Pendulum-v0, the original code's hyperparameters.
pub fn paper_config(algo: Algo, seed: u64, episodes: usize) -> TrainConfig {
    TrainConfig {
        algo,
        seed,
        episodes,
        env: "pendulum-v0".into(),
        difficulty: DIFFICULTY,
        ..TrainConfig::default()
    }
}

fn say(s: &ReproduceSettings, msg: &str) {
    if !s.quiet {
        eprintln!("{msg}");
    }
}

/// The config of one training run of the reproduction.
fn run_config(s: &ReproduceSettings, algo: Algo, seed: usize) -> TrainConfig {
    TrainConfig {
        algo,
        seed: seed as u64,
        episodes: s.episodes,
        ..s.training.clone()
    }
}

fn run_dir(s: &ReproduceSettings, algo: Algo, seed: usize) -> PathBuf {
    s.out.join("runs").join(format!("{algo}-seed{seed}"))
}

/// Trains one run, reusing it when finished and resuming it when interrupted.
fn ensure_trained(
    s: &ReproduceSettings,
    cfg: TrainConfig,
    dir: &Path,
    stop: &AtomicBool,
) -> Result<Summary> {
    if dir.join(run::CONFIG_FILE).exists() {
        let saved = run::read_run_config(dir)?;
        crate::run::config::check_resume_compatible(&saved, &cfg).with_context(|| {
            format!(
                "{} was trained with other settings: choose another --out",
                dir.display()
            )
        })?;
    }
    if let Ok(text) = std::fs::read_to_string(dir.join(SUMMARY_FILE)) {
        if let Ok(summary) = serde_json::from_str::<Summary>(&text) {
            if !summary.interrupted && summary.episodes_finished >= cfg.episodes {
                return Ok(summary);
            }
        }
    }
    let resume = dir.join(run::CONFIG_FILE).exists() && dir.join(policy::CHECKPOINT_FILE).exists();
    if dir.exists() && !resume {
        // A run that died before its first checkpoint: start it again.
        std::fs::remove_dir_all(dir).with_context(|| format!("cannot clear {}", dir.display()))?;
    }
    let opts = RunOptions {
        out: dir.to_path_buf(),
        resume,
        quiet: s.quiet,
        log_json: false,
    };
    let summary = run::train_run(cfg, &opts, stop)?;
    if summary.interrupted {
        bail!("interrupted; run the same command again to continue");
    }
    Ok(summary)
}

/// Reads a cached JSON result or computes and stores it.
fn cached<T: Serialize + for<'de> Deserialize<'de>>(
    path: &Path,
    compute: impl FnOnce() -> Result<T>,
) -> Result<T> {
    if let Ok(text) = std::fs::read_to_string(path) {
        if let Ok(v) = serde_json::from_str(&text) {
            return Ok(v);
        }
    }
    let v = compute()?;
    write_atomic(path, serde_json::to_string_pretty(&v)?.as_bytes())?;
    Ok(v)
}

fn settings_for(cfg: &TrainConfig, episodes: usize, difficulty: f64) -> EvalSettings {
    EvalSettings {
        env: cfg.env.clone(),
        physics: cfg.physics.clone(),
        perturb: cfg.perturb.clone(),
        difficulty,
        episodes,
        seed: 1_000,
        stochastic: false,
    }
}

fn load(dir: &Path) -> Result<policy::PolicyFile> {
    policy::load_policy(dir)
}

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

fn verdict(d: &Difference, higher_is_better: bool) -> &'static str {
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

/// The means of each algorithm's runs at each swept value.
fn sweep_stage(
    s: &ReproduceSettings,
    name: &str,
    spec: &SweepSpec,
    opponent_of: &dyn Fn(usize) -> Result<Opponent>,
    base: &TrainConfig,
) -> Result<Vec<sweep::Point>> {
    let path = s.out.join(format!("{name}.json"));
    let points: Vec<sweep::Point> = cached(&path, || {
        let mut entries = vec![];
        for algo in ALGOS {
            for seed in 0..s.seeds {
                let file = load(&run_dir(s, algo, seed))?;
                entries.push(Entry {
                    label: format!("{algo}-seed{seed}"),
                    group: algo.to_string(),
                    actor: Actor::new(file.protagonist),
                    settings: settings_for(base, s.eval_episodes, 0.0),
                    opponent: opponent_of(seed)?,
                });
            }
        }
        sweep::run(&mut entries, spec, |_, _| {})
    })?;
    let groups = sweep::aggregate(&points);
    std::fs::write(
        s.out.join(format!("{name}.csv")),
        sweep::points_csv(&spec.param, &points),
    )?;
    std::fs::write(
        s.out.join(format!("{name}-groups.csv")),
        sweep::groups_csv(&spec.param, &groups),
    )?;
    Ok(points)
}

fn group_means(points: &[sweep::Point], algo: Algo, value: f64) -> Vec<f64> {
    points
        .iter()
        .filter(|p| p.group == algo.to_string() && p.value == value)
        .map(|p| p.stats.mean)
        .collect()
}

fn sweep_table(report: &mut String, param: &str, groups: &[GroupPoint]) {
    let _ = writeln!(
        report,
        "| {param} | A3C mean [95% CI] | AR-A3C mean [95% CI] |\n|---|---|---|"
    );
    let mut values: Vec<f64> = groups.iter().map(|g| g.value).collect();
    values.dedup();
    let mut seen = vec![];
    values.retain(|v| {
        let new = !seen.contains(v);
        seen.push(*v);
        new
    });
    for v in values {
        let cell = |algo: &str| {
            groups
                .iter()
                .find(|g| g.group == algo && g.value == v)
                .map_or("-".to_string(), |g| {
                    format!("{:.1} [{:.1}, {:.1}]", g.mean, g.ci95_low, g.ci95_high)
                })
        };
        let _ = writeln!(report, "| {v:.3} | {} | {} |", cell("a3c"), cell("ar-a3c"));
    }
    report.push('\n');
}

fn chart_of(title: &str, x_label: &str, groups: &[GroupPoint]) -> Chart {
    Chart {
        title: title.into(),
        x_label: x_label.into(),
        y_label: "episode return".into(),
        series: sweep::group_series(groups),
    }
}

/// Runs the whole reproduction into `s.out`; returns the report's path.
pub fn reproduce(s: &ReproduceSettings, stop: &AtomicBool) -> Result<PathBuf> {
    if s.seeds == 0 {
        bail!("--seeds must be at least 1");
    }
    std::fs::create_dir_all(&s.out)
        .with_context(|| format!("cannot create {}", s.out.display()))?;
    let stages = 8;
    let mut report = String::new();
    let base = run_config(s, Algo::ArA3c, 0);
    let base_spec = registry::spec(&base.env, &base.physics)?;
    let _ = writeln!(
        report,
        "# AR-A3C reproduction\n\nara3c {}; {} seeds per algorithm; {} training episodes per run on `{}` \
         with γ = {}, actor lr {}, critic lr {}, t_max = {}, β = {}, {} workers; AR-A3C trained at D = {} \
         ({} schedule, {} curriculum from {}), actuator {}; {} evaluation episodes per point, \
         deterministic protagonist. Attacks and traces use D = {DIFFICULTY}. Intervals are 95% t-intervals \
         across seeds (the seeds' means). Each run's full config is in runs/*/config.toml.\n",
        env!("CARGO_PKG_VERSION"),
        s.seeds,
        s.episodes,
        base.env,
        base.gamma,
        base.actor_lr,
        base.critic_lr,
        base.t_max,
        base.entropy_beta,
        base.workers,
        base.difficulty,
        base.schedule,
        base.curriculum,
        base.difficulty_start,
        base.physics
            .get("actuator")
            .and_then(|v| v.as_str())
            .unwrap_or("single-actuator"),
        s.eval_episodes
    );

    // 1. Training.
    let mut summaries = vec![];
    for algo in ALGOS {
        for seed in 0..s.seeds {
            if stop.load(Ordering::Relaxed) {
                bail!("interrupted; run the same command again to continue");
            }
            say(
                s,
                &format!("[1/{stages}] training {algo} seed {seed} of {}", s.seeds),
            );
            let dir = run_dir(s, algo, seed);
            summaries.push((
                algo,
                ensure_trained(s, run_config(s, algo, seed), &dir, stop)?,
            ));
        }
    }
    let _ = writeln!(report, "## Training\n\n| algorithm | seed | wall s | env steps/s | final moving average |\n|---|---|---|---|---|");
    for (i, (algo, sm)) in summaries.iter().enumerate() {
        let _ = writeln!(
            report,
            "| {algo} | {} | {:.2} | {:.0} | {:.1} |",
            i % s.seeds,
            sm.wall_seconds,
            sm.steps_per_second,
            sm.final_moving_average.unwrap_or(f64::NAN)
        );
    }
    report.push('\n');

    // 2. Figure 2a: training curves.
    say(s, &format!("[2/{stages}] figure 2a: training curves"));
    let runs: Vec<PathBuf> = ALGOS
        .iter()
        .flat_map(|&a| (0..s.seeds).map(move |i| (a, i)))
        .map(|(a, i)| run_dir(s, a, i))
        .collect();
    let (series, csv) = figures::training_curves(&runs, (s.episodes / 300).max(1))?;
    std::fs::write(s.out.join("fig2a-training.csv"), csv)?;
    plot::line_chart(
        &s.out.join("fig2a-training.png"),
        &Chart {
            title: "figure 2a: training (moving average of the return, band = 95% CI across seeds)"
                .into(),
            x_label: "episode".into(),
            y_label: "moving average return".into(),
            series,
        },
    )?;
    let _ = writeln!(report, "![training curves](fig2a-training.png)\n");

    // 3. Clean task.
    say(s, &format!("[3/{stages}] clean task"));
    let clean = sweep_stage(
        s,
        "clean",
        &"difficulty=0:0:1".parse().expect("valid"),
        &|_| Ok(Opponent::None),
        &base,
    )?;
    let (ca, cr) = (
        group_means(&clean, Algo::A3c, 0.0),
        group_means(&clean, Algo::ArA3c, 0.0),
    );
    let d_clean = difference(&cr, &ca);
    let _ = writeln!(
        report,
        "## Clean task (no adversary)\n\nA3C {:.1}, AR-A3C {:.1}; AR-A3C − A3C = {:.1} [95% CI {:.1}, {:.1}].\n\n\
         **Claim: AR-A3C is as good as A3C on the unperturbed task.** {}.\n",
        d_clean.b,
        d_clean.a,
        d_clean.diff,
        d_clean.ci95_low,
        d_clean.ci95_high,
        if d_clean.ci95_low > -20.0 {
            "Held (the interval excludes a loss of more than 20 return points)"
        } else if d_clean.ci95_high < 0.0 {
            "Did not hold: AR-A3C is worse on the clean task"
        } else {
            "Not established: the interval allows a loss of more than 20 return points"
        }
    );

    // 4. Figure 2b: growing adversary, two adversaries.
    let spec_d: SweepSpec = "difficulty=0:1:11".parse().expect("valid");
    let mut claims = vec![];
    for (name, label) in [
        (
            "fig2b-inverse",
            "the inverse-force baseline (−protagonist torque)",
        ),
        (
            "fig2b-trained",
            "the adversary trained by the AR-A3C run of the same seed",
        ),
    ] {
        say(
            s,
            &format!("[4/{stages}] figure 2b: difficulty sweep against {label}"),
        );
        let opponent_of = |seed: usize| -> Result<Opponent> {
            if name == "fig2b-inverse" {
                return Ok(Opponent::Inverse { k: 1.0 });
            }
            let adv = load(&run_dir(s, Algo::ArA3c, seed))?
                .adversary
                .context("AR-A3C run without adversary")?;
            Ok(Opponent::Trained(Box::new(Actor::new(adv))))
        };
        let points = sweep_stage(s, name, &spec_d, &opponent_of, &base)?;
        let groups = sweep::aggregate(&points);
        plot::line_chart(
            &s.out.join(format!("{name}.png")),
            &chart_of(
                &format!("figure 2b: return vs difficulty, adversary = {label}"),
                "difficulty D",
                &groups,
            ),
        )?;
        let _ = writeln!(
            report,
            "## Figure 2b: adversary of growing strength ({label})\n\n![{name}]({name}.png)\n"
        );
        sweep_table(&mut report, "D", &groups);
        // Claim over D > 0: the mean over D of each seed's returns.
        let per_seed = |algo: Algo| -> Vec<f64> {
            (0..s.seeds)
                .map(|i| {
                    let label = format!("{algo}-seed{i}");
                    let v: Vec<f64> = points
                        .iter()
                        .filter(|p| p.label == label && p.value > 0.0)
                        .map(|p| p.stats.mean)
                        .collect();
                    v.iter().sum::<f64>() / v.len() as f64
                })
                .collect()
        };
        let d = difference(&per_seed(Algo::ArA3c), &per_seed(Algo::A3c));
        claims.push((
            format!("AR-A3C keeps a higher return than A3C under {label} (mean over D = 0.1 … 1)"),
            d,
            verdict(&d, true),
        ));
        let _ = writeln!(
            report,
            "Mean over D > 0: A3C {:.1}, AR-A3C {:.1}; difference {:.1} [95% CI {:.1}, {:.1}].\n",
            d.b, d.a, d.diff, d.ci95_low, d.ci95_high
        );
    }

    // 5. Figure 5: end mass.
    say(s, &format!("[5/{stages}] figure 5: added end mass"));
    let spec_m: SweepSpec = "end_mass=0:0.08:5".parse().expect("valid");
    let points = sweep_stage(s, "fig5-mass", &spec_m, &|_| Ok(Opponent::None), &base)?;
    let groups = sweep::aggregate(&points);
    plot::line_chart(
        &s.out.join("fig5-mass.png"),
        &chart_of(
            "figure 5: return vs end mass (0-80 g)",
            "end mass (kg)",
            &groups,
        ),
    )?;
    let _ = writeln!(
        report,
        "## Figure 5: added mass at the rod's end (20/40/60/80 g)\n\n![fig5](fig5-mass.png)\n"
    );
    sweep_table(&mut report, "end mass (kg)", &groups);
    let heavy = |algo: Algo| group_means(&points, algo, 0.08);
    let d = difference(&heavy(Algo::ArA3c), &heavy(Algo::A3c));
    claims.push((
        "AR-A3C keeps a higher return than A3C with 80 g at the rod's end".to_string(),
        d,
        verdict(&d, true),
    ));

    // 6. Best-response attack.
    let mut attacks: Vec<(Algo, AttackReport)> = vec![];
    for algo in ALGOS {
        for seed in 0..s.seeds {
            say(
                s,
                &format!("[6/{stages}] best-response attack on {algo} seed {seed}"),
            );
            let dir = run_dir(s, algo, seed);
            let out = dir.join(format!("attack-d{DIFFICULTY}"));
            let report_path = s.out.join(format!("attack-{algo}-seed{seed}.json"));
            let r: AttackReport = cached(&report_path, || {
                if out.exists() {
                    std::fs::remove_dir_all(&out)?;
                }
                attack::attack(
                    &AttackSettings {
                        run: dir.clone(),
                        difficulty: DIFFICULTY,
                        episodes: s.attack_episodes,
                        seed: seed as u64,
                        eval_episodes: s.eval_episodes,
                        out: out.clone(),
                        quiet: true,
                    },
                    stop,
                )
            })?;
            attacks.push((algo, r));
        }
    }
    let loss = |algo: Algo| -> Vec<f64> {
        attacks
            .iter()
            .filter(|a| a.0 == algo)
            .map(|a| a.1.best_response.mean)
            .collect()
    };
    let clean_of = |algo: Algo| -> Vec<f64> {
        attacks
            .iter()
            .filter(|a| a.0 == algo)
            .map(|a| a.1.clean.mean)
            .collect()
    };
    let _ = writeln!(report, "## Best-response attack (D = {DIFFICULTY}, {} attacker episodes per run)\n\n| algorithm | clean | under best response | drop |\n|---|---|---|---|", s.attack_episodes);
    for algo in ALGOS {
        let (c, b) = (Stats::of(&clean_of(algo)), Stats::of(&loss(algo)));
        if let (Some(c), Some(b)) = (c, b) {
            let _ = writeln!(
                report,
                "| {algo} | {:.1} [{:.1}, {:.1}] | {:.1} [{:.1}, {:.1}] | {:.1} |",
                c.mean,
                c.ci95_low,
                c.ci95_high,
                b.mean,
                b.ci95_low,
                b.ci95_high,
                c.mean - b.mean
            );
        }
    }
    report.push('\n');
    let d = difference(&loss(Algo::ArA3c), &loss(Algo::A3c));
    claims.push((format!("AR-A3C keeps a higher return than A3C against a freshly trained best-response attacker (D = {DIFFICULTY})"), d, verdict(&d, true)));

    // 7. Figure 7: recovery after an impact.
    say(
        s,
        &format!("[7/{stages}] figure 7: recovery after an impact"),
    );
    let mut rec_rows = vec![];
    let mut rec_series = vec![];
    for algo in ALGOS {
        let mut per_step: Vec<Vec<f64>> = vec![];
        let mut times = vec![];
        for seed in 0..s.seeds {
            let file = load(&run_dir(s, algo, seed))?;
            let mut actor = Actor::new(file.protagonist);
            let settings = settings_for(&base, s.eval_episodes.min(20), 0.0);
            let r = recover::recover(&mut actor, &mut Opponent::None, &settings, IMPACT, 1000)?;
            per_step.push(r.per_step.iter().map(|p| p.mean_reward).collect());
            // An episode that never recovers counts as the rest of the episode.
            let horizon = (1000 - IMPACT.start - IMPACT.steps) as f64 * base_spec.time_step();
            let t: Vec<f64> = r
                .recovery_seconds
                .iter()
                .map(|t| t.unwrap_or(horizon))
                .collect();
            times.push(t.iter().sum::<f64>() / t.len() as f64);
        }
        let n = per_step.len() as f64;
        let x: Vec<f64> = (0..per_step[0].len()).map(|i| i as f64).collect();
        let y: Vec<f64> = x
            .iter()
            .map(|&i| per_step.iter().map(|p| p[i as usize]).sum::<f64>() / n)
            .collect();
        rec_series.push(plot::Series {
            label: algo.to_string(),
            x,
            y,
            band: None,
        });
        rec_rows.push((algo, times));
    }
    plot::line_chart(
        &s.out.join("fig7-impact.png"),
        &Chart {
            title: format!("figure 7: reward after an impact of {} N m at step {} for {} steps (mean over seeds)", IMPACT.torque, IMPACT.start, IMPACT.steps),
            x_label: "step".into(),
            y_label: "reward".into(),
            series: rec_series,
        },
    )?;
    let _ = writeln!(report, "## Figure 7: recovery after an impact ({IMPACT})\n\n![fig7](fig7-impact.png)\n\n| algorithm | time to recover, s (mean [95% CI] across seeds) |\n|---|---|");
    for (algo, t) in &rec_rows {
        if let Some(st) = Stats::of(t) {
            let _ = writeln!(
                report,
                "| {algo} | {:.2} [{:.2}, {:.2}] |",
                st.mean, st.ci95_low, st.ci95_high
            );
        }
    }
    report.push('\n');
    let d = difference(&rec_rows[1].1, &rec_rows[0].1);
    claims.push((
        "AR-A3C recovers faster than A3C after an external impact".to_string(),
        d,
        verdict(&d, false),
    ));

    // 8. Figure 8: what the adversary does.
    say(
        s,
        &format!("[8/{stages}] figure 8: an episode against the trained adversary"),
    );
    let file = load(&run_dir(s, Algo::ArA3c, 0))?;
    let mut actor = Actor::new(file.protagonist);
    let mut opp = Opponent::Trained(Box::new(Actor::new(
        file.adversary.context("AR-A3C run without adversary")?,
    )));
    let settings = settings_for(&base, 1, DIFFICULTY);
    let mut env = eval::make_env(&settings, &actor)?;
    let mut trace = vec![];
    eval::play_episode(
        env.as_mut(),
        &mut actor,
        &mut opp,
        &settings,
        0,
        Some(&mut trace),
    )?;
    let (panels, phase) =
        figures::trace_charts(&trace, &base_spec, "AR-A3C seed 0 vs its adversary");
    plot::stacked_charts(&s.out.join("fig8-trace.png"), &panels)?;
    if let Some(phase) = &phase {
        plot::line_chart(&s.out.join("fig8-phase.png"), phase)?;
    }
    std::fs::write(
        s.out.join("fig8-trace.csv"),
        figures::trace_csv(&trace, &base_spec),
    )?;
    let with = trace
        .iter()
        .filter(|t| t.adversary[0] * t.protagonist[0] > 0.0)
        .count();
    let _ = writeln!(
        report,
        "## Figure 8: an episode against the trained adversary\n\n![fig8](fig8-trace.png)\n![phase](fig8-phase.png)\n\n\
         The adversary pushed *with* the protagonist on {with} of {} steps (the paper saw it do so to overshoot the top).\n",
        trace.len()
    );

    // Claims.
    let _ = writeln!(report, "## The paper's claims, here\n");
    for (claim, d, v) in &claims {
        let _ = writeln!(report, "- **{claim}**: {v} (AR-A3C {:.2} vs A3C {:.2}; difference {:.2} [95% CI {:.2}, {:.2}]).", d.a, d.b, d.diff, d.ci95_low, d.ci95_high);
    }
    let path = s.out.join("REPORT.md");
    write_atomic(&path, report.as_bytes())?;
    Ok(path)
}
