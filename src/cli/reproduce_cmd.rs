//! `ara3c reproduce …` and `ara3c bench`.

use anyhow::Result;
use ara3c::algo;
use ara3c::experiments::reproduce::{self, ReproduceSettings, StudySettings};
use ara3c::run::config::{Algo, TrainConfig};
use ara3c::run::human_rate;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

/// Which study `reproduce` runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Study {
    /// The paper's figures and claims (AR-A3C vs A3C).
    Paper,
    /// Every training method at equal environment steps, measured by the robustness card.
    Robustness,
}

#[derive(Args)]
pub struct ReproduceCmd {
    /// paper: the paper's figures; robustness: every method on the robustness card.
    #[arg(long, value_enum, default_value = "paper")]
    study: Study,
    /// Output folder: figures (PNG), their data (CSV), REPORT.md, and the runs (default
    /// `paper`, or `robustness` for the robustness study).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Seeds per algorithm (default 5, or 8 for the robustness study).
    #[arg(long)]
    seeds: Option<usize>,
    /// Reduced episodes everywhere (for CI: a few minutes on 2 cores).
    #[arg(long)]
    quick: bool,
    /// Training episodes per run (default 10000, or 3000 with --quick; 1000 for the quick
    /// robustness study).
    #[arg(long)]
    episodes: Option<usize>,
    /// TOML changes to the paper's training settings, for both algorithms (algo, seed and
    /// episodes are set per run), e.g. `difficulty = 0.4` or `schedule = "alternating"`; with
    /// `--study robustness`, changes to the training defaults under every method's own.
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long)]
    quiet: bool,
}

pub fn run_reproduce(cmd: ReproduceCmd, stop: &AtomicBool) -> Result<ExitCode> {
    if cmd.study == Study::Robustness {
        return run_study(cmd, stop);
    }
    let out = cmd.out.clone().unwrap_or_else(|| PathBuf::from("paper"));
    let seeds = cmd.seeds.unwrap_or(5);
    let mut s = if cmd.quick {
        ReproduceSettings::quick(out, seeds)
    } else {
        ReproduceSettings::full(out, seeds)
    };
    if let Some(e) = cmd.episodes {
        s.episodes = e;
    }
    if let Some(path) = &cmd.config {
        s.training = TrainConfig::from_toml_file_over(&s.training, path)?;
        s.training.validate()?;
    }
    s.quiet = cmd.quiet;
    let started = Instant::now();
    let path = reproduce::reproduce(&s, stop)?;
    println!(
        "wrote {} in {:.1} s",
        path.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}

fn run_study(cmd: ReproduceCmd, stop: &AtomicBool) -> Result<ExitCode> {
    let out = cmd
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("robustness"));
    let seeds = cmd.seeds.unwrap_or(8);
    let mut s = if cmd.quick {
        StudySettings::quick(out, seeds)
    } else {
        StudySettings::full(out, seeds)
    };
    if let Some(e) = cmd.episodes {
        s.episodes = e;
    }
    if let Some(path) = &cmd.config {
        s.base = TrainConfig::from_toml_file_over(&s.base, path)?;
        s.base.validate()?;
    }
    s.quiet = cmd.quiet;
    let started = Instant::now();
    let path = reproduce::study(&s, stop)?;
    println!(
        "wrote {} in {:.1} s",
        path.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}

#[derive(Args)]
pub struct BenchCmd {
    /// ar-a3c (both agents learning) or a3c.
    #[arg(long, default_value = "ar-a3c")]
    algo: Algo,
    #[arg(long, default_value_t = 2)]
    workers: usize,
    #[arg(long, default_value_t = 5000)]
    episodes: usize,
    /// Repetitions; the best and the median are printed.
    #[arg(long, default_value_t = 3)]
    repeat: usize,
}

/// Training throughput without the run directory's I/O: environment steps per second.
pub fn run_bench(cmd: BenchCmd) -> Result<ExitCode> {
    let cfg = TrainConfig {
        algo: cmd.algo,
        workers: cmd.workers,
        episodes: cmd.episodes,
        ..TrainConfig::default()
    };
    let mut rates = vec![];
    for i in 0..cmd.repeat.max(1) {
        let (steps, secs) = algo::measure_throughput(&cfg)?;
        let rate = steps as f64 / secs;
        println!(
            "run {}: {} steps in {:.3} s = {}",
            i + 1,
            steps,
            secs,
            human_rate(rate)
        );
        rates.push(rate);
    }
    rates.sort_by(f64::total_cmp);
    println!(
        "{} with {} workers on {}: best {}, median {}",
        cfg.algo,
        cfg.workers,
        cfg.env,
        human_rate(rates[rates.len() - 1]),
        human_rate(rates[rates.len() / 2])
    );
    Ok(ExitCode::SUCCESS)
}
