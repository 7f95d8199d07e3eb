//! `ara3c env …`

use anyhow::Result;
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
    /// Run trajectory cases (golden JSON-lines format) through the environments.
    Replay {
        /// Cases to run (uses name, version, g, m, l, init, actions).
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
