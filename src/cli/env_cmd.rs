//! `ara3c env …`

use anyhow::{bail, Context, Result};
use ara3c::env::golden;
use ara3c::env::perturb::Perturbations;
use ara3c::fields::Field;
use ara3c::world;
use clap::{Args, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct EnvArgs {
    #[command(subcommand)]
    command: EnvCommand,
}

#[derive(Subcommand)]
enum EnvCommand {
    /// List the environments and their parameters with defaults.
    List,
    /// Run trajectory cases (JSON lines) through the environments: the pendulum's golden
    /// format, or MuJoCo trajectories (lines with `env`, `qpos`, `qvel`, `actions`).
    Replay {
        /// Cases to run (pendulum: name, version, g, m, l, init, actions; MuJoCo: name, env,
        /// qpos, qvel, actions).
        #[arg(long)]
        input: PathBuf,
        /// Write the cases with this project's obs, rewards and states (required without
        /// --check; no default).
        #[arg(long, required_unless_present = "check")]
        output: Option<PathBuf>,
        /// Compare with the file's own obs, rewards and states; exit 1 past the tolerances.
        #[arg(long)]
        check: bool,
    },
}

pub fn run(args: EnvArgs) -> Result<ExitCode> {
    match args.command {
        EnvCommand::List => {
            println!("environments:");
            for e in world::ENVIRONMENTS {
                println!("  {:<13} {}", e.name, e.description);
            }
            // Environments that share a table (the two pendulums) are listed together.
            let mut tables: Vec<(Vec<&str>, Vec<Field>)> = vec![];
            for e in world::ENVIRONMENTS {
                let fields = (e.parameters)();
                match tables.iter_mut().find(|(_, f)| *f == fields) {
                    Some((names, _)) => names.push(e.name),
                    None => tables.push((vec![e.name], fields)),
                }
            }
            for (names, fields) in &tables {
                println!(
                    "\nparameters of {} (set in [physics] of a config file or by flags):",
                    names.join(", ")
                );
                print_fields(fields);
            }
            println!(
                "\nRRLS's uncertainty sets of the MuJoCo tasks (domain randomisation over one: \
                 put its ranges in a config's [randomize] table):"
            );
            for t in ara3c::env::mujoco::TASKS {
                let ranges: Vec<String> = t
                    .uncertainty
                    .iter()
                    .map(|(name, lo, hi)| format!("{name} = [{lo}, {hi}]"))
                    .collect();
                println!("  {:<20} {}", t.name, ranges.join(", "));
            }
            println!("\nperturbations (all environments; set in [perturb] or by flags):");
            print_fields(&Perturbations::fields());
            Ok(ExitCode::SUCCESS)
        }
        EnvCommand::Replay {
            input,
            output,
            check,
        } => replay(&input, output.as_deref(), check),
    }
}

fn print_fields(fields: &[Field]) {
    if fields.is_empty() {
        println!("  (none)");
    }
    for f in fields {
        println!("  {:<15} {:<40} {}", f.name, f.default, f.help);
    }
}

fn replay(
    input: &std::path::Path,
    output: Option<&std::path::Path>,
    check: bool,
) -> Result<ExitCode> {
    let text = std::fs::read_to_string(input)
        .with_context(|| format!("cannot read {}", input.display()))?;
    if is_mujoco(input, &text)? {
        return replay_mujoco(input, &text, output, check);
    }
    let cases = golden::read_cases(input)?;
    let replayed: Vec<golden::Case> = cases.iter().map(golden::replay).collect::<Result<_>>()?;
    if let Some(out) = output {
        golden::write_cases(out, &replayed)?;
        println!("wrote {} case(s) to {}", replayed.len(), out.display());
    }
    if !check {
        return Ok(ExitCode::SUCCESS);
    }
    let mut worst = golden::MaxErrors::default();
    println!(
        "{:<20} {:>12} {:>12} {:>12}",
        "case", "obs", "rewards", "states"
    );
    for (rec, rep) in cases.iter().zip(&replayed) {
        let e = golden::compare(rec, rep)?;
        println!(
            "{:<20} {:>12.3e} {:>12.3e} {:>12.3e}",
            rec.name, e.obs, e.rewards, e.states
        );
        worst = worst.max(e);
    }
    println!(
        "{:<20} {:>12.3e} {:>12.3e} {:>12.3e}",
        "largest", worst.obs, worst.rewards, worst.states
    );
    println!(
        "tolerances: obs {:e}, rewards {:e}, states {:e}",
        golden::OBS_TOLERANCE,
        golden::REWARD_TOLERANCE,
        golden::STATE_TOLERANCE
    );
    if worst.within_tolerance() {
        println!("all {} case(s) within tolerance", cases.len());
        Ok(ExitCode::SUCCESS)
    } else {
        eprintln!(
            "error: replay differs from {} past the tolerances",
            input.display()
        );
        Ok(ExitCode::FAILURE)
    }
}

/// Whether the first case of `text` (read from `input`) is a MuJoCo trajectory (it names an
/// `env`).
fn is_mujoco(input: &std::path::Path, text: &str) -> Result<bool> {
    let Some(first) = text.lines().find(|l| !l.trim().is_empty()) else {
        bail!("{} holds no cases", input.display());
    };
    match serde_json::from_str::<serde_json::Value>(first) {
        Ok(v) => Ok(v.get("env").is_some()),
        // Not JSON at all (NaN is not JSON): said here, not as a pendulum case's type error.
        Err(e) => bail!(
            "{}: the first case is not valid JSON ({e}; NaN and Infinity are not JSON numbers)",
            input.display()
        ),
    }
}

fn replay_mujoco(
    input: &std::path::Path,
    text: &str,
    output: Option<&std::path::Path>,
    check: bool,
) -> Result<ExitCode> {
    use ara3c::env::mujoco::replay::{self, MjCase};
    let mut cases = vec![];
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let case: MjCase = serde_json::from_str(line)
            .with_context(|| format!("{}:{}: not a valid MuJoCo case", input.display(), i + 1))?;
        cases.push(case);
    }
    let mut replayed = vec![];
    for case in &cases {
        replayed.push(replay::replay(case).with_context(|| format!("case `{}`", case.name))?);
    }
    if let Some(out) = output {
        let mut text = String::new();
        for case in &replayed {
            text.push_str(&serde_json::to_string(case)?);
            text.push('\n');
        }
        std::fs::write(out, text).with_context(|| format!("cannot write {}", out.display()))?;
        println!("wrote {} case(s) to {}", replayed.len(), out.display());
    }
    if !check {
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "{:<28} {:>6} {:>12} {:>12}",
        "case", "steps", "obs", "rewards"
    );
    let (mut obs, mut rewards) = (0.0f64, 0.0f64);
    for (rec, rep) in cases.iter().zip(&replayed) {
        let (o, r) = replay::compare(rec, rep).map_err(anyhow::Error::msg)?;
        println!(
            "{:<28} {:>6} {:>12.3e} {:>12.3e}",
            rec.name,
            rep.obs.len(),
            o,
            r
        );
        obs = obs.max(o);
        rewards = rewards.max(r);
    }
    println!(
        "{:<28} {:>6} {:>12.3e} {:>12.3e}",
        "largest", "", obs, rewards
    );
    if obs <= replay::TOLERANCE && rewards <= replay::TOLERANCE {
        println!("all {} case(s) within {:e}", cases.len(), replay::TOLERANCE);
        Ok(ExitCode::SUCCESS)
    } else {
        eprintln!(
            "error: replay differs from {} by more than {:e}",
            input.display(),
            replay::TOLERANCE
        );
        Ok(ExitCode::FAILURE)
    }
}
