//! `ara3c attack …`

use anyhow::Result;
use ara3c::experiments::attack::{self, AttackSettings};
use ara3c::run::policy::PolicyChoice;
use ara3c::stats::Stats;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;

#[derive(Args)]
pub struct AttackCmd {
    /// The run whose protagonist is attacked (RUN, or a policy file in it such as RUN/best.safetensors).
    #[arg(long)]
    policy: PathBuf,
    /// Which policy of a run directory: final (policy.safetensors) or best (best.safetensors, the best evaluation during training) [default: final].
    #[arg(long, value_name = "final|best")]
    policy_choice: Option<PolicyChoice>,
    /// Difficulty D bounding the attacker.
    #[arg(long, default_value_t = 0.2, allow_negative_numbers = true)]
    difficulty: f64,
    /// Training episodes of the attacker.
    #[arg(long, default_value_t = 3000, value_parser = super::options::at_least_one)]
    episodes: usize,
    /// Seed of the attacker's training.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Evaluation episodes of each comparison.
    #[arg(long, default_value_t = 100, value_parser = super::options::at_least_one)]
    eval_episodes: usize,
    /// Seed of the evaluation episodes' initial states (as `ara3c eval --seed`).
    #[arg(long, default_value_t = 0)]
    eval_seed: u64,
    /// The attacker's run directory (default RUN/attack-d<D>-seed<S>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// No progress output.
    #[arg(long)]
    quiet: bool,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

fn line(name: &str, s: &Stats) {
    println!(
        "  {name:<22} mean {:>8.1}  95% CI [{:>8.1}, {:>8.1}]  min {:>8.1}  5% {:>8.1}  median {:>8.1}",
        s.mean, s.ci95_low, s.ci95_high, s.min, s.q05, s.median
    );
}

pub fn run(cmd: AttackCmd, stop: &AtomicBool) -> Result<ExitCode> {
    if cmd.difficulty > 1.0 {
        super::options::warn(format!("--difficulty {} is above 1: the attacker may push harder than the protagonist's actuator (its bound is D × max torque)", cmd.difficulty));
    }
    let out = cmd.out.clone().unwrap_or_else(|| {
        attack::default_out(&cmd.policy, cmd.policy_choice, cmd.difficulty, cmd.seed)
    });
    let settings = AttackSettings {
        run: cmd.policy.clone(),
        policy_choice: cmd.policy_choice,
        difficulty: cmd.difficulty,
        episodes: cmd.episodes,
        seed: cmd.seed,
        eval_episodes: cmd.eval_episodes,
        eval_seed: cmd.eval_seed,
        out: out.clone(),
        quiet: cmd.quiet || cmd.json,
        workers: None,
    };
    let r = attack::attack_announced(&settings, stop, || {
        super::options::warn_if_unfinished(&cmd.policy);
        if !settings.quiet {
            eprintln!(
                "training a best-response adversary (D = {}) against {} for {} episodes into {}",
                cmd.difficulty,
                cmd.policy.display(),
                cmd.episodes,
                out.display()
            );
        }
    })?;
    if cmd.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "protagonist of {} (deterministic), D = {}, {} episodes each:",
        r.run, r.difficulty, r.clean.n
    );
    line("no adversary", &r.clean);
    if let Some(own) = &r.own_adversary {
        line("its own adversary", own);
    }
    line("best-response attacker", &r.best_response);
    if let Some(planned) = &r.planned {
        line("planned attacker", planned);
    }
    println!(
        "attacker's training curve: {}/attack-curve.png and progress.csv (drop in return under attack: {:.1})",
        r.attacker_run,
        r.clean.mean - r.best_response.mean
    );
    if let Some(planned) = &r.planned {
        println!(
            "the planned attacker (it plans its pushes against this policy on the pendulum's state grid, no training) takes {:.1}",
            r.clean.mean - planned.mean
        );
    }
    Ok(ExitCode::SUCCESS)
}
