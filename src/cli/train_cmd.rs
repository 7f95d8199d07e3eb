//! `ara3c train …`

use super::args::TrainFlags;
use super::options::PhysicsArgs;
use anyhow::Result;
use ara3c::run::presets;
use ara3c::run::{self, RunOptions};
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;

#[derive(Args)]
pub struct TrainCmd {
    /// TOML file setting any config field (flags override it) [default: none: the preset's values].
    #[arg(long)]
    config: Option<PathBuf>,
    /// Run directory (default runs/<algo>-<env>-seed<seed>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Start from a named preset: robust (the default when no --config, --algo a3c or --algo ppo is given: AR-A3C with adaptive difficulty, the planned adversary in a quarter of the episodes, damping, gravity and speed limit drawn in the others, 20 000 episodes: the robustness study's winner; `--print-config` shows it all), paper (the paper's settings, as `reproduce` uses them) or rig-finetune (the original code's rig fine-tuning); --config and flags override it.
    #[arg(long, value_name = "NAME")]
    preset: Option<String>,
    /// Continue the run in DIR from its last checkpoint (only --episodes, --steps, --tensorboard and --max-env-failures may change) [default: none: a new run].
    #[arg(long, value_name = "DIR", conflicts_with_all = ["config", "out", "preset"])]
    resume: Option<PathBuf>,
    /// Print the resolved configuration as TOML and exit.
    #[arg(long)]
    print_config: bool,
    /// No progress output: no start line, progress bar or closing summary (warnings and errors still print).
    #[arg(long)]
    quiet: bool,
    /// Write one JSON object per finished episode (and per evaluation, `"type": "eval"`) to standard output.
    #[arg(long)]
    log_json: bool,
    #[command(flatten)]
    physics: PhysicsArgs,
    #[command(flatten)]
    fields: TrainFlags,
}

/// `ara3c finetune RUN …`: `ara3c train --init-from RUN …`, said the way users ask for it.
#[derive(Args)]
pub struct FinetuneCmd {
    /// The trained run to start from (its checkpoint: protagonist, adversary and critics).
    #[arg(value_name = "RUN")]
    run: PathBuf,
    #[command(flatten)]
    train: TrainCmd,
}

pub fn run_finetune(cmd: FinetuneCmd, stop: &AtomicBool) -> Result<ExitCode> {
    let mut train = cmd.train;
    if train.fields.0.contains_key("init_from") {
        anyhow::bail!(
            "give the run to fine-tune once: `ara3c finetune RUN` or `ara3c train --init-from RUN`"
        );
    }
    train
        .fields
        .0
        .insert("init_from".into(), cmd.run.display().to_string().into());
    run(train, stop)
}

pub fn run(cmd: TrainCmd, stop: &AtomicBool) -> Result<ExitCode> {
    let (cfg, left_out) = config(&cmd)?;
    let warnings = warnings(&cmd, &cfg);
    if cmd.print_config {
        for w in &warnings {
            super::options::warn(w);
        }
        print!("{}", cfg.resolved()?.to_toml());
        return Ok(ExitCode::SUCCESS);
    }
    let out = match (&cmd.resume, &cmd.out) {
        (Some(dir), _) => dir.clone(),
        (None, Some(out)) => out.clone(),
        (None, None) => run::default_out(&cfg),
    };
    let opts = RunOptions {
        out: out.clone(),
        resume: cmd.resume.is_some(),
        quiet: cmd.quiet,
        log_json: cmd.log_json,
    };
    let quiet = cmd.quiet || cmd.log_json;
    let start_lines = if quiet {
        Vec::new()
    } else {
        start_lines(&cfg, &left_out, &out, opts.resume)
    };
    // Printed once the run is open: a refused command prints only its error.
    let announce = |_: &ara3c::config::TrainConfig| {
        for w in &warnings {
            super::options::warn(w);
        }
        for line in &start_lines {
            eprintln!("{line}");
        }
    };
    let s = run::train_run_announced(cfg, &opts, stop, None, Vec::new(), announce)?;
    Ok(report(&s, &out, quiet))
}

/// The run's config: the preset (or file, or the run's own on resume) with the flags merged
/// over it, validated; and the parts of the preset left out here.
fn config(cmd: &TrainCmd) -> Result<(ara3c::config::TrainConfig, Vec<String>)> {
    let source = presets::ConfigSource {
        preset: cmd.preset.as_deref(),
        config: cmd.config.as_deref(),
        resume: cmd.resume.as_deref(),
    };
    // The physics flags go in with the fields, so that the preset knows which parameters
    // the user set (a damping given is not drawn by the preset's randomisation).
    let mut fields = cmd.fields.0.clone();
    if let Some(physics) = cmd.physics.0.get("physics").and_then(|p| p.as_table()) {
        let physics = toml::Table::from_iter([("physics".to_string(), physics.clone().into())]);
        ara3c::fields::merge(&mut fields, physics);
    }
    let presets::Resolved { mut cfg, left_out } = presets::resolve(source, fields)?;
    cmd.physics.apply(&mut cfg.physics, &mut cfg.perturb);
    // A resumed run is checked by `run::open`, which first refuses a changed setting for the
    // change itself.
    if cmd.resume.is_none() || cmd.print_config {
        cfg.validate()?;
    }
    Ok((cfg, left_out))
}

/// Warnings about the run itself, printed once it is open (a refused command prints only its
/// error): settings that are probably a mistake but may be meant.
fn warnings(cmd: &TrainCmd, cfg: &ara3c::config::TrainConfig) -> Vec<String> {
    let mut warnings: Vec<String> = Vec::new();
    if !cfg.init_from.is_empty() && cmd.resume.is_none() {
        warnings.extend(super::options::unfinished(std::path::Path::new(
            &cfg.init_from,
        )));
    }
    if cfg.has_adversary() && cfg.adversary_start >= cfg.episodes {
        warnings.push(format!(
            "adversary_start = {} is not below episodes = {}: the adversary never acts in this run",
            cfg.adversary_start, cfg.episodes
        ));
    }
    if cfg.has_adversary() && cfg.difficulty > 1.0 {
        warnings.push(format!("difficulty {} is above 1: the adversary may push harder than the protagonist's actuator (its bound is D × max torque)", cfg.difficulty));
    }
    // A difficulty set on the command line that no disturber reads.
    let difficulty_given = cmd.fields.0.contains_key("difficulty");
    if difficulty_given && !cfg.has_adversary() && cfg.difficulty > 0.0 {
        let why = match cfg.adversary {
            ara3c::config::AdversaryChoice::None => {
                "--adversary none: no learned adversary plays (drop it, or use --adversary learned)"
                    .to_string()
            }
            _ => format!(
                "{} trains no learned adversary (add --adversary learned, or use --algo ar-a3c)",
                cfg.algo
            ),
        };
        warnings.push(format!(
            "--difficulty {} is read by nothing: {why}",
            cfg.difficulty
        ));
    }
    warnings
}

/// What the run is, in a line or three: the algorithm, the task, the disturbers and what of
/// the preset was left out, the workers, the seed and where it goes.
fn start_lines(
    cfg: &ara3c::config::TrainConfig,
    left_out: &[String],
    out: &std::path::Path,
    resume: bool,
) -> Vec<String> {
    let mut start_lines = Vec::new();
    let adversary = if !cfg.has_adversary() {
        if cfg.planned_adversary > 0.0 {
            "no learned adversary".to_string()
        } else {
            "no adversary".to_string()
        }
    } else {
        let d = match cfg.curriculum {
            ara3c::config::Curriculum::Constant => format!("D = {}", cfg.difficulty),
            c => format!("D {c} from {} to {}", cfg.difficulty_start, cfg.difficulty),
        };
        let from = if cfg.adversary_start > 0 {
            format!(" from episode {}", cfg.adversary_start)
        } else {
            String::new()
        };
        let frozen = if cfg.freeze_adversary {
            ", adversary frozen"
        } else {
            ""
        };
        format!("{d}{from}{frozen}")
    };
    // The robust methods layered on top, so a user sees what the default trains.
    let mut extras = Vec::new();
    if cfg.planned_adversary > 0.0 {
        extras.push(format!(
            ", planned adversary in {}% of episodes (D = {})",
            100.0 * cfg.planned_adversary,
            cfg.planned_difficulty
        ));
    }
    // What of the preset could not apply here, and why.
    extras.extend(left_out.iter().map(|part| format!(", {part}")));
    for (name, range) in &cfg.randomize.0 {
        if let [lo, hi] = range[..] {
            extras.push(format!(", {name} drawn from [{lo}, {hi}]"));
        }
    }
    let adversary = adversary + &extras.concat();
    let workers = match (cfg.workers, cfg.envs_per_worker) {
        (1, 1) => "worker".to_string(),
        (_, 1) => "workers".to_string(),
        (1, k) => format!("worker × {k} environments"),
        (_, k) => format!("workers × {k} environments"),
    };
    if !cfg.init_from.is_empty() && !resume {
        start_lines.push(format!("fine-tuning the agents of {}", cfg.init_from));
    }
    // PPO steps its environments on one thread: what counts is how many.
    let players = match (cfg.algo, cfg.workers * cfg.envs_per_worker) {
        (ara3c::config::Algo::Ppo, 1) => "1 environment".to_string(),
        (ara3c::config::Algo::Ppo, n) => format!("{n} environments"),
        _ => format!("{} {workers}", cfg.workers),
    };
    start_lines.push(format!(
        "training {} on {} ({}, {players}, {adversary}, seed {}) into {}",
        cfg.algo,
        cfg.env,
        match cfg.steps_budget() {
            Some(s) => format!("{s} steps"),
            None => format!("{} episodes", cfg.episodes),
        },
        cfg.seed,
        out.display()
    ));
    if !cfg.tensorboard.is_empty() {
        start_lines.push(format!(
            "TensorBoard event files into {0} (watch with: tensorboard --logdir {0})",
            cfg.tensorboard
        ));
    }
    start_lines
}

/// How the run ended, for the user: nothing to do, interrupted (exit 130, how to continue) or
/// done (the numbers and where the policies are).
fn report(s: &run::Summary, out: &std::path::Path, quiet: bool) -> ExitCode {
    if s.nothing_to_do {
        eprintln!(
            "nothing to do: {} already finished {} (ask for more with {}); its files are unchanged",
            out.display(),
            match s.steps_planned {
                Some(_) => format!("{} steps", s.global_steps),
                None => format!("{} episodes", s.episodes_finished),
            },
            if s.steps_planned.is_some() {
                "--steps N"
            } else {
                "--episodes N"
            },
        );
        return ExitCode::SUCCESS;
    }
    if s.interrupted {
        eprintln!(
            "interrupted after {}; checkpoint saved. Continue with: ara3c train --resume {}",
            s.progress().replace(" of its ", " of "),
            out.display()
        );
        return ExitCode::from(130);
    }
    if !quiet {
        // No moving average yet (every episode so far against the planned adversary, which
        // stays out of it): said, not printed as NaN.
        let number = |v: Option<f64>| v.map_or("none yet".to_string(), |v| format!("{v:.1}"));
        eprintln!(
            "done: {} episodes, {} steps in {:.2} s ({}), moving average return {}, last-100 mean {}",
            s.episodes_finished,
            s.global_steps,
            s.wall_seconds,
            run::human_rate(s.steps_per_second),
            number(s.final_moving_average),
            number(s.last_100_mean_return),
        );
        eprintln!(
            "policy: {}/policy.safetensors — evaluate with: ara3c eval --policy {}",
            out.display(),
            out.display()
        );
        if let (Some(episode), Some(score)) = (s.best_episode, s.best_score) {
            eprintln!(
                "best evaluation: {score:.1} at episode {episode}: {}/best.safetensors — evaluate with: ara3c eval --policy {} --policy-choice best",
                out.display(),
                out.display()
            );
        }
    }
    ExitCode::SUCCESS
}
