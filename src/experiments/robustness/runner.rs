//! Running a card: the policies named on the command line (`LABEL=RUN`), checked and grouped
//! into methods, each measured (or read from its cache) and the card assembled.

use super::battery::battery;
use super::pairing::{assemble, Card};
use super::play::CardSettings;
use super::reference::Reference;
use super::score::policy_card_cached;
use crate::run;
use crate::stats::unique_in_order;
use anyhow::{bail, Result};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

/// One policy to put on the card: a run directory, with an optional method label.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicySpec {
    pub label: Option<String>,
    pub run: PathBuf,
}

impl PolicySpec {
    /// `RUN` or `LABEL=RUN`.
    pub fn parse(text: &str) -> PolicySpec {
        match text.split_once('=') {
            Some((label, run)) if !label.is_empty() && !label.contains('/') => PolicySpec {
                label: Some(label.to_string()),
                run: PathBuf::from(run),
            },
            _ => PolicySpec {
                label: None,
                run: PathBuf::from(text),
            },
        }
    }
}

/// Runs the card on `policies` (each a run directory of the same environment), caching each
/// policy's card under `out`. A policy without a label is grouped by its config's `algo`.
pub fn run_card(
    policies: &[PolicySpec],
    s: &CardSettings,
    baselines: &[String],
    out: &Path,
    quiet: bool,
    stop: &AtomicBool,
) -> Result<Card> {
    if policies.is_empty() {
        bail!("--policy: give at least one run directory");
    }
    if s.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let mut labelled = vec![];
    for p in policies {
        if !p.run.join(run::CONFIG_FILE).exists() {
            bail!(
                "--policy {}: not a run directory (no {}); the card reads the run's environment and seed from it",
                p.run.display(),
                run::CONFIG_FILE
            );
        }
        let cfg = run::read_run_config(&p.run)?;
        labelled.push((
            p.label.clone().unwrap_or(cfg.algo.to_string()),
            cfg.env,
            &p.run,
        ));
    }
    // A baseline that names no method would silently drop its comparisons.
    let methods: Vec<&str> = unique_in_order(labelled.iter().map(|(m, _, _)| m.as_str()));
    if let Some(b) = baselines.iter().find(|b| !methods.contains(&b.as_str())) {
        bail!(
            "--baseline {b}: no policy has that method label (the labels: {}); label runs with LABEL=RUN in --policy",
            methods.join(", ")
        );
    }
    let env = labelled[0].1.clone();
    // Refuse an environment without a battery before planning anything.
    battery(&env)?;
    for (_, e, run) in &labelled {
        if *e != env {
            bail!(
                "{} is a policy of {e}, but {} is of {env}: a card compares policies of one environment",
                run.display(),
                labelled[0].2.display()
            );
        }
    }
    let reference = Reference::new(&env, s, out, quiet)?;
    let mut cards = vec![];
    for (i, (method, _, run)) in labelled.iter().enumerate() {
        if !quiet {
            eprintln!(
                "[{}/{}] robustness card of {} ({method})",
                i + 1,
                labelled.len(),
                run.display()
            );
        }
        cards.push(policy_card_cached(
            run, method, &reference, s, out, quiet, stop,
        )?);
    }
    let baselines = if baselines.is_empty() {
        vec![labelled[0].0.clone()]
    } else {
        baselines.to_vec()
    };
    Ok(assemble(&reference, s, cards, &baselines))
}
