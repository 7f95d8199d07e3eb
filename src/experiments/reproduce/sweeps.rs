//! Stages 3–5: the clean task, figure 2b (an adversary of growing strength) and figure 5 (added
//! end mass), each a sweep over every run with the same evaluation seeds.

use super::claims::difference;
use super::*;

/// The means of each algorithm's runs at each swept value.
fn sweep_stage(
    s: &ReproduceSettings,
    name: &str,
    spec: &SweepSpec,
    opponent_of: &dyn Fn(usize) -> Result<Opponent>,
    base: &TrainConfig,
) -> Result<Vec<sweep::Point>> {
    let path = s.out.join(format!("{name}.json"));
    let opponents = (0..s.seeds)
        .map(|seed| opponent_of(seed).map(|o| o.describe()))
        .collect::<Result<Vec<_>>>()?;
    let key = serde_json::json!({
        "sweep": spec.to_string(),
        "eval_episodes": s.eval_episodes,
        "eval_seed": EVAL_SEED,
        "env": base.env,
        "physics": base.physics,
        "perturb": base.perturb,
        "opponents": opponents,
        "policies": all_fingerprints(s)?,
    });
    let points: Vec<sweep::Point> = cached(s, &path, key, || {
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
        sweep::run(&mut entries, spec, |_, _| {}).map_err(|e| {
            match e.downcast::<sweep::Partial>() {
                // A partial sweep is never cached: the next run measures it whole.
                Ok(p) => crate::interrupt::Interrupted {
                    saved: format!("{p}; run the same command again to continue"),
                }
                .into(),
                Err(e) => e,
            }
        })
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
    let ci = if groups
        .iter()
        .all(|g| g.policies >= super::claims::MIN_SEEDS)
    {
        " [95% CI]"
    } else {
        ""
    };
    let _ = writeln!(
        report,
        "| {param} | A3C mean{ci} | AR-A3C mean{ci} |\n|---|---|---|"
    );
    for v in unique_in_order(groups.iter().map(|g| g.value)) {
        let cell = |algo: &str| {
            groups
                .iter()
                .find(|g| g.group == algo && g.value == v)
                .map_or("-".to_string(), |g| {
                    if g.policies >= super::claims::MIN_SEEDS {
                        format!("{:.1} [{:.1}, {:.1}]", g.mean, g.ci95_low, g.ci95_high)
                    } else {
                        format!("{:.1} (1 seed)", g.mean)
                    }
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

/// Stage 3: the clean task (no adversary).
pub(super) fn clean(c: &mut Ctx<'_>) -> Result<()> {
    let (s, base) = (c.s, &c.base);
    let report = &mut c.report;
    say(s, &format!("[3/{STAGES}] clean task"));
    let clean = sweep_stage(
        s,
        "clean",
        &"difficulty=0:0:1".parse().expect("valid"),
        &|_| Ok(Opponent::None),
        base,
    )?;
    let (ca, cr) = (
        group_means(&clean, Algo::A3c, 0.0),
        group_means(&clean, Algo::ArA3c, 0.0),
    );
    let d_clean = difference(&cr, &ca);
    let verdict = match d_clean.ci95 {
        None => format!(
            "No verdict: fewer than {} seeds per algorithm",
            super::claims::MIN_SEEDS
        ),
        Some((lo, _)) if lo > -20.0 => {
            "Held (the interval excludes a loss of more than 20 return points)".to_string()
        }
        Some((_, hi)) if hi < 0.0 => "Did not hold: AR-A3C is worse on the clean task".to_string(),
        Some(_) => {
            "Not established: the interval allows a loss of more than 20 return points".to_string()
        }
    };
    let _ = writeln!(
        report,
        "## Clean task (no adversary)\n\nA3C {:.1}, AR-A3C {:.1}; AR-A3C − A3C = {}.\n\n\
         **Claim: AR-A3C is as good as A3C on the unperturbed task.** {verdict}.\n",
        d_clean.b,
        d_clean.a,
        d_clean.describe(1),
    );
    Ok(())
}

/// Stage 4, figure 2b: return as the adversary grows, against two adversaries.
pub(super) fn growing_adversary(c: &mut Ctx<'_>) -> Result<()> {
    let (s, base) = (c.s, &c.base);
    let report = &mut c.report;
    let claims = &mut c.claims;
    let spec_d: SweepSpec = "difficulty=0:1:11".parse().expect("valid");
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
            &format!("[4/{STAGES}] figure 2b: difficulty sweep against {label}"),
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
        let points = sweep_stage(s, name, &spec_d, &opponent_of, base)?;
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
        sweep_table(report, "D", &groups);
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
        let _ = writeln!(
            report,
            "Mean over D > 0: A3C {:.1}, AR-A3C {:.1}; difference {}.\n",
            d.b,
            d.a,
            d.describe(1)
        );
        claims.push(Claim::new(
            format!("AR-A3C keeps a higher return than A3C under {label} (mean over D = 0.1 … 1)"),
            d,
            true,
        ));
    }
    Ok(())
}

/// Stage 5, figure 5: return as mass is added at the rod's end.
pub(super) fn end_mass(c: &mut Ctx<'_>) -> Result<()> {
    let (s, base) = (c.s, &c.base);
    let report = &mut c.report;
    let claims = &mut c.claims;
    say(s, &format!("[5/{STAGES}] figure 5: added end mass"));
    let has_end_mass = world::parameters(&base.env)?
        .iter()
        .any(|f| f.name == "end_mass");
    if !has_end_mass {
        skipped(
            report,
            "Figure 5: added mass at the rod's end",
            &format!("`{}` has no `end_mass` parameter", base.env),
        );
        return Ok(());
    }
    let spec_m: SweepSpec = "end_mass=0:0.08:5".parse().expect("valid");
    let points = sweep_stage(s, "fig5-mass", &spec_m, &|_| Ok(Opponent::None), base)?;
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
    sweep_table(report, "end mass (kg)", &groups);
    let heavy = |algo: Algo| group_means(&points, algo, 0.08);
    let d = difference(&heavy(Algo::ArA3c), &heavy(Algo::A3c));
    claims.push(Claim::new(
        "AR-A3C keeps a higher return than A3C with 80 g at the rod's end",
        d,
        true,
    ));
    Ok(())
}
