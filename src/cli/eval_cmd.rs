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
    if cmd.json {
        let out = serde_json::json!({
            "policy": cmd.policy.display().to_string(),
            "env": settings.env,
            "episodes": settings.episodes,
            "seed": settings.seed,
            "stochastic": settings.stochastic,
            "adversary": opponent.describe(),
            "difficulty": settings.difficulty,
            "physics": settings.physics,
            "perturb": settings.perturb,
            "stats": s,
            "returns": report.returns,
        });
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
    }
    Ok(ExitCode::SUCCESS)
}
