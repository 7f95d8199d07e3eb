//! Stage 1, the training runs (reused when finished, resumed when interrupted), and stage 2,
//! figure 2a's training curves.

use super::*;

/// Trains one run, reusing it when finished and resuming it when interrupted.
pub(super) fn ensure_trained(
    quiet: bool,
    cfg: TrainConfig,
    dir: &Path,
    stop: &AtomicBool,
) -> Result<Summary> {
    // `tensorboard = DIR` in a reproduction's config: each run's curves go to DIR/<run name>
    // (`ar-a3c-seed0`, ...), which TensorBoard lists as runs side by side, instead of every
    // run writing into one directory.
    let cfg = match dir.file_name() {
        Some(name) if !cfg.tensorboard.is_empty() => TrainConfig {
            tensorboard: Path::new(&cfg.tensorboard).join(name).display().to_string(),
            ..cfg
        },
        _ => cfg,
    };
    if dir.join(run::CONFIG_FILE).exists() {
        let saved = run::read_run_config(dir)?;
        crate::config::check_resume_compatible(&saved, &cfg).with_context(|| {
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
        quiet,
        log_json: false,
    };
    let summary = run::train_run(cfg, &opts, stop)?;
    if summary.interrupted {
        return Err(crate::interrupt::Interrupted {
            saved: "run the same command again to continue".into(),
        }
        .into());
    }
    Ok(summary)
}

/// Stage 1: trains every algorithm and seed.
pub(super) fn training(c: &mut Ctx<'_>) -> Result<()> {
    let (s, stop) = (c.s, c.stop);
    let report = &mut c.report;
    let mut summaries = vec![];
    for algo in ALGOS {
        for seed in 0..s.seeds {
            if stop.load(Ordering::Relaxed) {
                return Err(crate::interrupt::Interrupted {
                    saved: "run the same command again to continue".into(),
                }
                .into());
            }
            say(
                s,
                &format!("[1/{STAGES}] training {algo} seed {seed} of {}", s.seeds),
            );
            let dir = run_dir(s, algo, seed);
            summaries.push((
                algo,
                ensure_trained(s.quiet, run_config(s, algo, seed), &dir, stop)?,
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
    Ok(())
}

/// Stage 2, figure 2a: training curves across seeds.
pub(super) fn curves(c: &mut Ctx<'_>) -> Result<()> {
    let s = c.s;
    let report = &mut c.report;
    say(s, &format!("[2/{STAGES}] figure 2a: training curves"));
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
    Ok(())
}
