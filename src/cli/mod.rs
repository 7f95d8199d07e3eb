//! Argument definitions (clap) and dispatch to the library.

mod env_cmd;

use anyhow::Result;
use clap::{Parser, Subcommand};
use std::process::ExitCode;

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
}

pub fn run() -> Result<ExitCode> {
    let cli = Cli::parse();
    match cli.command {
        Command::Env(args) => env_cmd::run(args),
    }
}
