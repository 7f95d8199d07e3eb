//! Argument definitions (clap) and dispatch to the library.

mod args;
mod attack_cmd;
mod env_cmd;
mod eval_cmd;
mod experiment_cmd;
mod export_cmd;
#[allow(dead_code)]
pub(crate) mod fields;
mod options;
mod reproduce_cmd;
mod rig_cmd;
mod robustness_cmd;
mod serve_cmd;
mod train_cmd;

use anyhow::Result;
use clap::{CommandFactory, FromArgMatches, Subcommand};
use std::process::ExitCode;

#[derive(clap::Parser)]
#[command(
    name = "ara3c",
    version,
    about = "Train control policies that stay robust when the world pushes back (AR-A3C)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Environments: list them, replay golden trajectories.
    Env(env_cmd::EnvArgs),
    /// Train AR-A3C (or A3C) into a run directory.
    #[command(
        after_help = "The defaults listed are the plain config's. With no --preset, --config or --algo a3c the robust preset applies over them (20 000 episodes, the adaptive curriculum, the planned adversary, constant learning rates, damping, gravity and speed limit drawn per episode); --print-config shows every value a command would train with."
    )]
    Train(Box<train_cmd::TrainCmd>),
    /// Fine-tune a trained run on another environment: `train --init-from RUN` (rig-v0 and the original code's rig settings unless told otherwise).
    Finetune(Box<train_cmd::FinetuneCmd>),
    /// Evaluate a trained protagonist, under any perturbation and adversary.
    Eval(Box<eval_cmd::EvalCmd>),
    /// Train a best-response adversary against a frozen protagonist and report its return.
    Attack(attack_cmd::AttackCmd),
    /// Return of one or several policies as a parameter of the world changes (CSV + PNG).
    Sweep(Box<experiment_cmd::SweepCmd>),
    /// Reward after an external impact and the time to recover (CSV + PNG).
    Recover(Box<experiment_cmd::RecoverCmd>),
    /// Training curves across seeds, or an episode trace with a phase portrait (PNG + CSV).
    Plot(Box<experiment_cmd::PlotCmd>),
    /// The robustness card: one fixed battery of shifted worlds, disturbances and sensing faults.
    Robustness(Box<robustness_cmd::RobustnessCmd>),
    /// Regenerate the paper's figures with several seeds: PNGs, CSVs and REPORT.md.
    Reproduce(reproduce_cmd::ReproduceCmd),
    /// Measure training throughput (environment steps per second).
    Bench(reproduce_cmd::BenchCmd),
    /// The dual-pendulum rig: calibrate the rig model from a log, write a synthetic log, serve a model as a rig over rosbridge (docs/rig.md).
    Rig(rig_cmd::RigArgs),
    /// Serve an environment over the network (dm_env_rpc v1 gRPC), one world per client.
    Serve(Box<serve_cmd::ServeCmd>),
    /// Export a trained protagonist for deployment (ONNX; see docs/deploy.md).
    Export(export_cmd::ExportCmd),
}

/// Parses the command line. A value that the field tables' flags refuse (checked after clap's
/// own parsing, as a raw error) is reported with the usage of the subcommand it was given to,
/// as clap's own errors are, not the top level's `ara3c <COMMAND>`.
fn parse() -> Cli {
    let mut cmd = Cli::command();
    let matches = cmd.get_matches_mut();
    Cli::from_arg_matches(&matches).unwrap_or_else(|e| {
        let mut path = vec![];
        let mut m = &matches;
        while let Some((name, next)) = m.subcommand() {
            path.push(name.to_string());
            m = next;
        }
        let mut sub = &mut cmd;
        for name in &path {
            if sub.find_subcommand(name).is_none() {
                break;
            }
            sub = sub.find_subcommand_mut(name).expect("found just above");
        }
        e.format(sub).exit()
    })
}

pub fn run() -> Result<ExitCode> {
    let cli = parse();
    // Ctrl-C / SIGTERM ask long work to stop at a safe point with its partial result saved.
    ara3c::interrupt::install_handler();
    let stop = ara3c::interrupt::flag();
    // A bad ARA3C_KERNELS is one error line here, not a warning in the middle of training.
    ara3c::nn::check_kernels_env().map_err(anyhow::Error::msg)?;
    match cli.command {
        Command::Env(args) => env_cmd::run(args),
        Command::Train(cmd) => train_cmd::run(*cmd, stop),
        Command::Finetune(cmd) => train_cmd::run_finetune(*cmd, stop),
        Command::Eval(cmd) => eval_cmd::run(*cmd),
        Command::Attack(cmd) => attack_cmd::run(cmd, stop),
        Command::Sweep(cmd) => experiment_cmd::run_sweep(*cmd),
        Command::Recover(cmd) => experiment_cmd::run_recover(*cmd),
        Command::Plot(cmd) => experiment_cmd::run_plot(*cmd),
        Command::Robustness(cmd) => robustness_cmd::run(*cmd, stop),
        Command::Reproduce(cmd) => reproduce_cmd::run_reproduce(cmd, stop),
        Command::Bench(cmd) => reproduce_cmd::run_bench(cmd),
        Command::Serve(cmd) => serve_cmd::run(*cmd, stop),
        Command::Export(cmd) => export_cmd::run(cmd),
        Command::Rig(args) => rig_cmd::run(args, stop),
    }
}

#[cfg(test)]
mod tests {
    use super::Cli;
    use clap::CommandFactory;

    /// The flags of `cmd` and its subcommands that lack help text, or take a value, are
    /// optional and do not say what they default to.
    fn undocumented(cmd: &clap::Command, path: &str, out: &mut Vec<String>) {
        for a in cmd.get_arguments().filter(|a| !a.is_hide_set()) {
            let name = format!("{path} --{}", a.get_long().unwrap_or(a.get_id().as_str()));
            let help = a.get_help().map(|h| h.to_string()).unwrap_or_default();
            if help.trim().is_empty() {
                out.push(format!("{name}: no help text"));
            } else if a.get_action().takes_values()
                && !a.is_required_set()
                && a.get_default_values().is_empty()
                && !help.to_lowercase().contains("default")
            {
                out.push(format!("{name}: no default shown"));
            }
        }
        for sub in cmd.get_subcommands() {
            undocumented(sub, &format!("{path} {}", sub.get_name()), out);
        }
    }

    #[test]
    fn every_flag_has_help_text_and_a_shown_default() {
        let mut missing = vec![];
        undocumented(&Cli::command(), "ara3c", &mut missing);
        assert!(missing.is_empty(), "{}", missing.join("\n"));
    }
}
