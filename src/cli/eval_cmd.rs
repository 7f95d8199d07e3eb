//! `ara3c eval …`

use super::options::{physics_changes, prepare, EvalArgs};
use anyhow::Result;
use ara3c::experiments::eval;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct EvalCmd {
    /// Run directory or policy file.
    #[arg(long)]
    policy: PathBuf,
    #[command(flatten)]
    eval: EvalArgs,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(cmd: EvalCmd) -> Result<ExitCode> {
    cmd.eval.check()?;
    let (mut actor, settings, mut opponent) = prepare(&cmd.policy, &cmd.eval)?;
    super::options::warn_if_unfinished(&cmd.policy);
    let report = eval::evaluate(&mut actor, &mut opponent, &settings)?;
    let s = report.stats;
    let time_limit = ara3c::world::spec(&settings.env, &settings.physics)
        .ok()
        .map(|s| s.time_limit);
    if let Some(w) = time_limit.and_then(|t| report.early_termination_warning(t)) {
        super::options::warn(w);
    }
    if cmd.json {
        let out = eval::report_json(&cmd.policy, &settings, &opponent, &report);
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!(
            "policy {} ({}) on {}, {} episodes, seed {}",
            cmd.policy.display(),
            if settings.stochastic {
                "stochastic"
            } else {
                "deterministic"
            },
            settings.env,
            settings.episodes,
            settings.seed
        );
        println!(
            "adversary: {}, D = {}; physics: {}",
            opponent.describe(),
            settings.difficulty,
            physics_changes(&settings.env, &settings.physics, &settings.perturb)
        );
        println!(
            "return: mean {:.1} (95% CI [{:.1}, {:.1}]), std {:.1}, min {:.1}, 5% {:.1}, median {:.1}, max {:.1}",
            s.mean, s.ci95_low, s.ci95_high, s.std, s.min, s.q05, s.median, s.max
        );
        let (lo, hi) = (
            report.lengths.iter().min().copied().unwrap_or(0),
            report.lengths.iter().max().copied().unwrap_or(0),
        );
        let mean = report.lengths.iter().sum::<usize>() as f64 / report.lengths.len().max(1) as f64;
        println!(
            "episode length: mean {mean:.1} (min {lo}, max {hi}); {} of {} terminated early",
            report.terminated,
            report.lengths.len()
        );
    }
    Ok(ExitCode::SUCCESS)
}
