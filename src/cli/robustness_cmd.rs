//! `ara3c robustness …`: the robustness card of one or several runs.

use anyhow::Result;
use ara3c::experiments::robustness::{self, CardSettings, PolicySpec};
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;

#[derive(Args)]
pub struct RobustnessCmd {
    /// Run directories, comma-separated; `LABEL=RUN` groups a run under a method label (default:
    /// the run's `algo`). Runs of one method are paired with another's by their training seed.
    #[arg(long, value_delimiter = ',', required = true)]
    policy: Vec<String>,
    /// Output folder: card.json, card.md, card.png, conditions.csv, each run's card and attacker.
    #[arg(long, default_value = "card")]
    out: PathBuf,
    /// Episodes per condition (the same start states in every condition and for every run).
    #[arg(long, default_value_t = CardSettings::default().episodes)]
    episodes: usize,
    /// Evaluation seed: the start states, random opponents and impulses.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Training episodes of the best-response attacker per run (0 = skip exploitability).
    #[arg(long, default_value_t = CardSettings::default().attack_episodes)]
    attack_episodes: usize,
    /// Method labels to compare every other method against (default: the first run's).
    #[arg(long, value_delimiter = ',')]
    baseline: Vec<String>,
    /// Print the card as JSON instead of tables.
    #[arg(long)]
    json: bool,
    /// No progress output.
    #[arg(long)]
    quiet: bool,
}

pub fn run(cmd: RobustnessCmd, stop: &AtomicBool) -> Result<ExitCode> {
    let policies: Vec<PolicySpec> = cmd.policy.iter().map(|p| PolicySpec::parse(p)).collect();
    // A run twice under one label would count as two seeds of that method; under two labels
    // it is a deliberate comparison (every difference zero).
    for label in policies.iter().map(|p| &p.label) {
        let runs: Vec<_> = policies
            .iter()
            .filter(|p| &p.label == label)
            .map(|p| p.run.clone())
            .collect();
        super::options::refuse_duplicate_runs("--policy", &runs)?;
    }
    for p in &policies {
        if p.run.exists() {
            super::options::warn_if_unfinished(&p.run);
        }
    }
    let settings = CardSettings {
        episodes: cmd.episodes,
        seed: cmd.seed,
        attack_episodes: cmd.attack_episodes,
    };
    let quiet = cmd.quiet || cmd.json;
    let card = robustness::run_card(&policies, &settings, &cmd.baseline, &cmd.out, quiet, stop)?;
    card.write(&cmd.out)?;
    if cmd.json {
        println!("{}", serde_json::to_string_pretty(&card)?);
    } else {
        print!("{}", card.markdown());
        println!("\nwrote {}/card.{{json,md,png}}", cmd.out.display());
    }
    Ok(ExitCode::SUCCESS)
}
