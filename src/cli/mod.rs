//! Argument definitions (clap) and dispatch to the library.

mod args;
mod attack_cmd;
mod env_cmd;
mod eval_cmd;
mod experiment_cmd;
#[allow(dead_code)]
pub(crate) mod fields;
mod options;
mod reproduce_cmd;
mod serve_cmd;
mod train_cmd;

use anyhow::Result;
use clap::{Parser, Subcommand};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

#[derive(Parser)]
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
    Train(Box<train_cmd::TrainCmd>),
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
    /// Regenerate the paper's figures with several seeds: PNGs, CSVs and REPORT.md.
    Reproduce(reproduce_cmd::ReproduceCmd),
    /// Measure training throughput (environment steps per second).
    Bench(reproduce_cmd::BenchCmd),
    /// Serve an environment over the network (dm_env_rpc v1 gRPC), one world per client.
    Serve(Box<serve_cmd::ServeCmd>),
}

/// Set by Ctrl-C / SIGTERM: training stops at the next episode boundary and saves a checkpoint.
static STOP: AtomicBool = AtomicBool::new(false);

pub fn run() -> Result<ExitCode> {
    let cli = Cli::parse();
    // A second signal while stopping exits at once (the last checkpoint is still intact).
    ctrlc::set_handler(|| {
        if STOP.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
    })
    .ok();
    match cli.command {
        Command::Env(args) => env_cmd::run(args),
        Command::Train(cmd) => train_cmd::run(*cmd, &STOP),
        Command::Eval(cmd) => eval_cmd::run(*cmd),
        Command::Attack(cmd) => attack_cmd::run(cmd, &STOP),
        Command::Sweep(cmd) => experiment_cmd::run_sweep(*cmd),
        Command::Recover(cmd) => experiment_cmd::run_recover(*cmd),
        Command::Plot(cmd) => experiment_cmd::run_plot(*cmd),
        Command::Reproduce(cmd) => reproduce_cmd::run_reproduce(cmd, &STOP),
        Command::Bench(cmd) => reproduce_cmd::run_bench(cmd),
        Command::Serve(cmd) => serve_cmd::run(*cmd, &STOP),
    }
}
