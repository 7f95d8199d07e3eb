//! Stages 7 and 8: recovery after an impact (figure 7) and one episode against the trained
//! adversary (figure 8).

use super::claims::difference;
use super::*;

/// Stage 7, figure 7: reward after an impact and the time to recover.
pub(super) fn recovery(c: &mut Ctx<'_>) -> Result<()> {
    let (s, base) = (c.s, &c.base);
    let report = &mut c.report;
    let claims = &mut c.claims;
    say(
        s,
        &format!("[7/{STAGES}] figure 7: recovery after an impact"),
    );
    let base_spec = world::spec(&base.env, &base.physics)?;
    if base_spec.state_index("theta").is_none() {
        skipped(
            report,
            "Figure 7: recovery after an impact",
            &format!("`{}` has no angle `theta` to recover", base.env),
        );
        return Ok(());
    }
    let mut rec_rows = vec![];
    let mut rec_series = vec![];
    for algo in ALGOS {
        let mut per_step: Vec<Vec<f64>> = vec![];
        let mut times = vec![];
        for seed in 0..s.seeds {
            let file = load(&run_dir(s, algo, seed))?;
            let mut actor = Actor::new(file.protagonist);
            let settings = settings_for(base, s.eval_episodes.min(20), 0.0);
            let r = recover::recover(&mut actor, &mut Opponent::None, &settings, IMPACT, 1000)?;
            // A recovery cut short by a signal is partial: never a figure's data.
            if r.interrupted {
                return Err(crate::interrupt::Interrupted {
                    saved: "the reproduction stopped during figure 7 (recovery); run the same command again to continue".into(),
                }
                .into());
            }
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
        // Episodes that end early (a task that terminates) make the seeds' curves differ in
        // length: the mean at each step is over the seeds still running there.
        let longest = per_step.iter().map(Vec::len).max().unwrap_or(0);
        let x: Vec<f64> = (0..longest).map(|i| i as f64).collect();
        let y: Vec<f64> = (0..longest)
            .map(|i| {
                let at: Vec<f64> = per_step.iter().filter_map(|p| p.get(i).copied()).collect();
                at.iter().sum::<f64>() / at.len() as f64
            })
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
            title: format!("figure 7: reward after an impact of {} N m at step {} for {} steps (mean over seeds)", IMPACT.force, IMPACT.start, IMPACT.steps),
            x_label: "step".into(),
            y_label: "reward".into(),
            series: rec_series,
        },
    )?;
    let _ = writeln!(report, "## Figure 7: recovery after an impact ({IMPACT})\n\n![fig7](fig7-impact.png)\n\n| algorithm | time to recover, s (mean across seeds{}) |\n|---|---|", if s.seeds >= super::claims::MIN_SEEDS { " [95% CI]" } else { "" });
    for (algo, t) in &rec_rows {
        if let Some(st) = Stats::of(t) {
            let _ = writeln!(report, "| {algo} | {} |", mean_with_ci(&st, 2));
        }
    }
    report.push('\n');
    let d = difference(&rec_rows[1].1, &rec_rows[0].1);
    claims.push(Claim::new(
        "AR-A3C recovers faster than A3C after an external impact",
        d,
        false,
    ));
    Ok(())
}

/// Stage 8, figure 8: what the adversary does in one episode.
pub(super) fn trace(c: &mut Ctx<'_>) -> Result<()> {
    let (s, base) = (c.s, &c.base);
    let report = &mut c.report;
    say(
        s,
        &format!("[8/{STAGES}] figure 8: an episode against the trained adversary"),
    );
    let file = load(&run_dir(s, Algo::ArA3c, 0))?;
    let mut actor = Actor::new(file.protagonist);
    let mut opp = Opponent::Trained(Box::new(Actor::new(
        file.adversary.context("AR-A3C run without adversary")?,
    )));
    let settings = settings_for(base, 1, DIFFICULTY);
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
    let base_spec = world::spec(&base.env, &base.physics)?;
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
    let phase_image = if phase.is_some() {
        "![phase](fig8-phase.png)\n"
    } else {
        ""
    };
    let _ = writeln!(
        report,
        "## Figure 8: an episode against the trained adversary\n\n![fig8](fig8-trace.png)\n{phase_image}\n\
         The adversary pushed *with* the protagonist (first action dimension) on {with} of {} steps (the paper saw it do so to overshoot the top).\n",
        trace.len()
    );
    Ok(())
}
