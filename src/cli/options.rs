//! Options shared by the commands: environment parameters and perturbations (flags derived from
//! the registry's and the perturbations' field tables) and evaluation settings.

use super::fields::{field_flags, Group};
use anyhow::{bail, Result};
use ara3c::env::params::EnvParams;
use ara3c::env::perturb::{Impact, Perturbations};
use ara3c::experiments::eval::{self, EvalRequest, EvalSettings, Opponent};
use ara3c::run::policy::{Actor, PolicyChoice};
use ara3c::world;
use clap::Args;
use std::path::Path;

/// The flag groups of every command that builds an environment: the parameters of every
/// registered environment (each name once; an environment refuses the ones it does not have)
/// and the perturbations.
fn environment_groups() -> Vec<Group> {
    vec![
        Group {
            table: Some("physics"),
            heading: "Environment parameters (see `ara3c env list`)",
            fields: world::all_parameters(),
        },
        Group {
            table: Some("perturb"),
            heading: "Perturbations",
            fields: Perturbations::fields(),
        },
    ]
}

/// Vets the perturbation flags while parsing (they are the same for every environment).
fn check_perturb(table: &toml::Table) -> Result<(), String> {
    match table.get("perturb").and_then(|v| v.as_table()) {
        Some(p) => Perturbations::default()
            .merged(p)
            .map(|_| ())
            .map_err(|e| e.to_string()),
        None => Ok(()),
    }
}

field_flags!(
    /// Environment parameters and perturbations given as flags, derived from the environments'
    /// and the perturbations' field tables: a TOML table with `physics` and `perturb`
    /// sub-tables, merged over a config's or a run's.
    PhysicsArgs,
    environment_groups(),
    check = check_perturb
);

impl PhysicsArgs {
    fn sub(&self, name: &str) -> Option<&toml::Table> {
        self.0.get(name).and_then(|v| v.as_table())
    }

    /// Merges the flags given over `physics` and `perturb`.
    pub fn apply(&self, physics: &mut EnvParams, perturb: &mut Perturbations) {
        if let Some(p) = self.sub("physics") {
            physics.merge(p.clone());
        }
        if let Some(p) = self.sub("perturb") {
            // Vetted when the flags were parsed (each key alone fits any Perturbations).
            if let Ok(merged) = perturb.merged(p) {
                *perturb = merged;
            }
        }
    }

    /// Whether the flags set `name`, an environment parameter or a perturbation.
    pub fn sets(&self, name: &str) -> bool {
        ["physics", "perturb"]
            .iter()
            .any(|t| self.sub(t).is_some_and(|t| t.contains_key(name)))
    }

    /// The impact `--impact` asked for, if given.
    pub fn impact(&self) -> Option<Impact> {
        let p = self.sub("perturb")?;
        p.contains_key("impact")
            .then(|| Perturbations::default().merged(p).ok()?.impact)
            .flatten()
    }
}

/// Where to evaluate and against whom: shared by eval, sweep, recover.
#[derive(Args, Clone, Debug)]
pub struct EvalArgs {
    /// Episodes to play [default: 100].
    #[arg(long, value_parser = at_least_one)]
    pub episodes: Option<usize>,
    /// Seed of the initial states and noise (same seed = same initial states for every policy).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Environment (default: the run's).
    #[arg(long)]
    pub env: Option<String>,
    /// Difficulty D bounding the adversary (default: the run's when an adversary plays, else 0).
    #[arg(long, allow_negative_numbers = true)]
    pub difficulty: Option<f64>,
    /// The adversary: `none`, `random`, `inverse` (−k × protagonist torque), `own` (the
    /// policy's own co-trained adversary), or a run directory / policy file with an adversary.
    #[arg(long, default_value = "none")]
    pub adversary: String,
    /// k of the inverse adversary.
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    pub inverse_k: f64,
    /// Sample actions from the policy instead of playing its mean.
    #[arg(long)]
    pub stochastic: bool,
    /// Which policy of a run directory: final (policy.safetensors) or best (best.safetensors, the best evaluation during training) [default: final].
    #[arg(long, value_name = "final|best")]
    pub policy_choice: Option<PolicyChoice>,
    #[command(flatten)]
    pub physics: PhysicsArgs,
}

/// Evaluation episodes when `--episodes` is not given.
pub const DEFAULT_EPISODES: usize = 100;

/// A count that must be at least 1 (episodes, steps, repetitions, a stride): 0 is refused while
/// the command line is parsed, before any work starts.
pub fn at_least_one(text: &str) -> Result<usize, String> {
    match text.trim().parse::<usize>() {
        Ok(0) => Err("must be at least 1".to_string()),
        Ok(n) => Ok(n),
        Err(_) => Err(format!("`{text}` is not a whole number")),
    }
}

/// Refuses a run listed twice in `flag` (it would count as two seeds in every mean and
/// interval); `run`, `./run` and `run/` are one run.
pub fn refuse_duplicate_runs(flag: &str, runs: &[std::path::PathBuf]) -> Result<()> {
    let same = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
    for (i, r) in runs.iter().enumerate() {
        if let Some(earlier) = runs[..i].iter().find(|e| same(e) == same(r)) {
            let also = if earlier == r {
                String::new()
            } else {
                format!(" (also as {})", earlier.display())
            };
            bail!(
                "{flag} names {} twice{also}: list each run once",
                r.display()
            );
        }
    }
    Ok(())
}

/// Prints `warning: …` on standard error: for input that is accepted but probably not meant.
pub fn warn(what: impl std::fmt::Display) {
    eprintln!("warning: {what}");
}

/// Warns when the run a policy comes from stopped before the end of its training (a signal):
/// its policy is the one of the episode it reached, easy to mistake for the finished run's.
/// (A run without a summary, or with an unreadable one, is not warned about: nothing says.)
pub fn warn_if_unfinished(policy: &Path) {
    if let Some(w) = unfinished(policy) {
        warn(w);
    }
}

/// What [`warn_if_unfinished`] says, if anything.
pub fn unfinished(policy: &Path) -> Option<String> {
    let dir = ara3c::run::policy::run_dir_of(policy);
    let summary = std::fs::read_to_string(dir.join(ara3c::run::SUMMARY_FILE))
        .ok()
        .and_then(|t| serde_json::from_str::<ara3c::run::Summary>(&t).ok())?;
    summary.interrupted.then(|| {
        format!(
            "{} stopped after {}: this is its policy of then (`ara3c train --resume {}` finishes it)",
            dir.display(),
            summary.progress(),
            dir.display()
        )
    })
}

impl EvalArgs {
    /// Checks the evaluation flags before any work, and warns of values that do nothing or are
    /// probably mistakes. Called once per command (not per policy).
    pub fn check(&self) -> Result<()> {
        if let Some(env) = self.env.as_deref().filter(|e| ara3c::rig::is_rig(e)) {
            let physics = self.physics.0.get("physics").and_then(|p| p.as_table());
            for key in physics.into_iter().flat_map(|t| t.keys()) {
                warn(ara3c::rig::physics_note(env, key));
            }
        }
        if let Some(d) = self.difficulty {
            if !(d.is_finite() && d >= 0.0) {
                bail!("--difficulty must be a number ≥ 0, got {d}");
            }
            if self.adversary == "none" {
                warn(format!("--difficulty {d} has no effect with --adversary none: the difficulty bounds an adversary's force (choose --adversary own, random, inverse or a run)"));
            } else if d > 1.0 {
                warn(format!("--difficulty {d} is above 1: the adversary may push harder than the protagonist's actuator (its bound is D × max torque)"));
            }
        }
        Ok(())
    }
}

impl EvalArgs {
    /// The library's request for these flags.
    pub fn request(&self) -> EvalRequest {
        EvalRequest {
            episodes: self.episodes.unwrap_or(DEFAULT_EPISODES),
            seed: self.seed,
            env: self.env.clone(),
            difficulty: self.difficulty,
            adversary: self.adversary.clone(),
            inverse_k: self.inverse_k,
            stochastic: self.stochastic,
            policy_choice: self.policy_choice,
            world: self.physics.0.clone(),
        }
    }
}

/// Loads a protagonist and works out the evaluation settings and opponent from the flags
/// ([`eval::prepare`]).
pub fn prepare(policy_path: &Path, args: &EvalArgs) -> Result<(Actor, EvalSettings, Opponent)> {
    eval::prepare(policy_path, &args.request())
}

pub use eval::physics_changes;
