//! Scoring one policy: its returns on the battery, the category and test scores, the gap to the
//! oracle, and its exploitability by the learned and the planned attacker; cached per policy.

use super::battery::{clean_condition, Battery, Category, ATTACK_DIFFICULTY, CARD_VERSION};
use super::play::{attack_settings, condition_returns, mean, CardSettings};
use super::reference::{OracleReference, Reference};
use crate::experiments::attack::{self, AttackSettings};
use crate::experiments::reproduce::{cached_json, fingerprint};
use crate::run::policy::{self, Actor};
use crate::run::{self, Summary, SUMMARY_FILE};
use crate::stats::{quantile_sorted, unique_in_order};
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::atomic::AtomicBool;

/// Mean, 10th percentile and worst case of a set of returns.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Score {
    /// Mean over the conditions of each condition's mean return.
    pub mean: f64,
    /// 10th percentile over every episode of the conditions (the bad episodes' level).
    pub p10: f64,
    /// The worst condition's mean return (for `clean`: the worst episode).
    pub worst: f64,
}

impl Score {
    fn of(returns: &[&Vec<f64>]) -> Score {
        let means: Vec<f64> = returns.iter().map(|r| mean(r)).collect();
        let mut all: Vec<f64> = returns.iter().flat_map(|r| r.iter().copied()).collect();
        all.sort_by(f64::total_cmp);
        Score {
            mean: mean(&means),
            p10: quantile_sorted(&all, 0.1),
            worst: means.iter().copied().fold(f64::INFINITY, f64::min),
        }
    }
}

/// One test of a category: its mean and worst condition.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroupScore {
    pub group: String,
    pub mean: f64,
    pub worst: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CategoryScore {
    pub category: Category,
    #[serde(flatten)]
    pub score: Score,
    pub groups: Vec<GroupScore>,
}

/// The best-response test: return without and with a freshly trained attacker.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Exploitability {
    pub clean: f64,
    pub best_response: f64,
    /// clean − best_response: the return points the attacker takes (lower is better).
    pub drop: f64,
    pub attacker_run: String,
}

/// The planned best-response test (card v3): return without and with the attacker that plans
/// its pushes against this policy (`attack::planned_attack`), at the same difficulty and
/// start states as the learned attacker.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlannedExploitability {
    pub clean: f64,
    pub attacked: f64,
    /// clean − attacked (lower is better).
    pub drop: f64,
}

/// The card of one policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyCard {
    pub run: String,
    pub method: String,
    /// The run's training seed: runs of two methods are paired by it.
    pub seed: u64,
    pub fingerprint: String,
    /// The nominal world, no adversary.
    pub clean: Score,
    pub categories: Vec<CategoryScore>,
    /// The overall score: the mean of the three category means.
    pub score: f64,
    /// The worst condition mean of the whole battery.
    pub worst: f64,
    /// The largest gap to the oracle (its mean return minus the policy's) over the nominal
    /// world and every condition: the card's worst case since v2 (lower is better). None on a
    /// task the oracle cannot plan.
    #[serde(default)]
    pub worst_gap: Option<f64>,
    /// Where that gap is (`test: level`; empty without an oracle).
    #[serde(default)]
    pub worst_gap_at: String,
    pub exploitability: Option<Exploitability>,
    /// The planned attacker's drop (card v3).
    #[serde(default)]
    pub planned_exploitability: Option<PlannedExploitability>,
    /// Each condition's mean return, in battery order.
    pub conditions: Vec<f64>,
    /// The run's training wall time, when its summary.json says.
    pub wall_seconds: Option<f64>,
    /// Environment steps the run trained for, when its summary.json says.
    pub env_steps: Option<u64>,
}

/// A name safe as a file name.
fn file_stem(text: &str) -> String {
    text.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "._+-".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Measures one run on the battery. The exploitability attacker trains (one worker, so it
/// repeats bit for bit) into `attack_dir`, replacing what is there.
pub fn policy_card(
    run_dir: &Path,
    method: &str,
    reference: &Reference,
    s: &CardSettings,
    attack_dir: &Path,
    stop: &AtomicBool,
) -> Result<PolicyCard> {
    let (battery, oracle) = (&reference.battery, &reference.oracle);
    let cfg = run::read_run_config(run_dir)?;
    if cfg.env != battery.env {
        bail!(
            "{} is a policy of {}, but this card is for {}: a card compares policies of one environment",
            run_dir.display(),
            cfg.env,
            battery.env
        );
    }
    let file = policy::load_policy(run_dir)?;
    let mut actor = Actor::new(file.protagonist.clone());
    let env = battery.env.as_str();
    let clean_cond = clean_condition();
    let clean_returns = condition_returns(&mut actor, env, &clean_cond, s)?;
    let mut clean = Score::of(&[&clean_returns]);
    clean.worst = clean_returns.iter().copied().fold(f64::INFINITY, f64::min);
    let returns = battery
        .conditions
        .iter()
        .map(|c| condition_returns(&mut actor, env, c, s))
        .collect::<Result<Vec<_>>>()?;
    let categories = category_scores(battery, &returns);
    let score = mean(&categories.iter().map(|c| c.score.mean).collect::<Vec<_>>());
    let (worst_gap, worst_gap_at) = worst_gap(battery, oracle.as_ref(), clean.mean, &returns);
    let worst = categories
        .iter()
        .map(|c| c.score.worst)
        .fold(f64::INFINITY, f64::min);
    let exploitability = learned_exploitability(run_dir, s, attack_dir, stop)?;
    let planned_exploitability = {
        let settings = attack_settings(env, s, ATTACK_DIFFICULTY);
        attack::planned_attack(&file.protagonist, &settings)?.map(|attacked| {
            PlannedExploitability {
                clean: clean.mean,
                attacked: attacked.mean,
                drop: clean.mean - attacked.mean,
            }
        })
    };
    let summary: Option<Summary> = std::fs::read_to_string(run_dir.join(SUMMARY_FILE))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    Ok(PolicyCard {
        run: run_dir.display().to_string(),
        method: method.to_string(),
        seed: cfg.seed,
        fingerprint: fingerprint(run_dir)?,
        clean,
        categories,
        score,
        worst,
        worst_gap,
        worst_gap_at,
        exploitability,
        planned_exploitability,
        conditions: returns.iter().map(|r| mean(r)).collect(),
        wall_seconds: summary.as_ref().map(|s| s.wall_seconds),
        env_steps: summary.as_ref().map(|s| s.global_steps),
    })
}

/// Each category's score and its tests' (groups') means and worst conditions.
fn category_scores(battery: &Battery, returns: &[Vec<f64>]) -> Vec<CategoryScore> {
    Category::ALL
        .iter()
        .map(|&cat| {
            let of_cat = |group: Option<&str>| -> Vec<&Vec<f64>> {
                battery
                    .conditions
                    .iter()
                    .zip(returns)
                    .filter(|(c, _)| c.category == cat && group.is_none_or(|g| c.group == g))
                    .map(|(_, r)| r)
                    .collect()
            };
            let groups = unique_in_order(
                battery
                    .conditions
                    .iter()
                    .filter(|c| c.category == cat)
                    .map(|c| c.group.as_str()),
            )
            .into_iter()
            .map(|g| {
                let sc = Score::of(&of_cat(Some(g)));
                GroupScore {
                    group: g.to_string(),
                    mean: sc.mean,
                    worst: sc.worst,
                }
            })
            .collect();
            CategoryScore {
                category: cat,
                score: Score::of(&of_cat(None)),
                groups,
            }
        })
        .collect()
}

/// The largest gap to the oracle over the nominal world (first) and every condition, and
/// where it is; none without an oracle.
fn worst_gap(
    battery: &Battery,
    oracle: Option<&OracleReference>,
    clean: f64,
    returns: &[Vec<f64>],
) -> (Option<f64>, String) {
    let Some(oracle) = oracle else {
        return (None, String::new());
    };
    let (mut worst_gap, mut worst_gap_at) = (oracle.clean - clean, "clean: nominal".to_string());
    for ((c, r), o) in battery
        .conditions
        .iter()
        .zip(returns)
        .zip(&oracle.conditions)
    {
        let gap = o - mean(r);
        if gap > worst_gap {
            (worst_gap, worst_gap_at) = (gap, format!("{}: {}", c.group, c.label));
        }
    }
    (Some(worst_gap), worst_gap_at)
}

/// The learned attacker's drop (one worker, so it repeats bit for bit), trained into
/// `attack_dir` (replacing what is there); none with `attack_episodes = 0`.
fn learned_exploitability(
    run_dir: &Path,
    s: &CardSettings,
    attack_dir: &Path,
    stop: &AtomicBool,
) -> Result<Option<Exploitability>> {
    if s.attack_episodes == 0 {
        return Ok(None);
    }
    if attack_dir.exists() {
        std::fs::remove_dir_all(attack_dir)
            .with_context(|| format!("cannot clear {}", attack_dir.display()))?;
    }
    let r = attack::attack(
        &AttackSettings {
            run: run_dir.to_path_buf(),
            difficulty: ATTACK_DIFFICULTY,
            episodes: s.attack_episodes,
            seed: s.seed,
            eval_episodes: s.episodes,
            eval_seed: s.seed,
            out: attack_dir.to_path_buf(),
            quiet: true,
            workers: Some(1),
            policy_choice: None,
        },
        stop,
    )?;
    Ok(Some(Exploitability {
        clean: r.clean.mean,
        best_response: r.best_response.mean,
        drop: r.clean.mean - r.best_response.mean,
        attacker_run: attack_dir.display().to_string(),
    }))
}

/// [`policy_card`], cached in `out/policies/` under a key of everything it depends on (the
/// card's version, the environment, the settings and the policy's fingerprint), with the
/// attacker's run in `out/attacks/`.
pub fn policy_card_cached(
    run_dir: &Path,
    method: &str,
    reference: &Reference,
    s: &CardSettings,
    out: &Path,
    quiet: bool,
    stop: &AtomicBool,
) -> Result<PolicyCard> {
    let fp = fingerprint(run_dir)?;
    let cfg = run::read_run_config(run_dir)?;
    let stem = file_stem(&format!("{method}-seed{}-{}", cfg.seed, &fp[..12]));
    let key = serde_json::json!({
        "card_version": CARD_VERSION,
        "env": reference.battery.env,
        "settings": s,
        "fingerprint": fp,
        "method": method,
        "run": run_dir.display().to_string(),
    });
    let path = out.join("policies").join(format!("{stem}.json"));
    let attack_dir = out.join("attacks").join(&stem);
    cached_json(quiet, &path, key, || {
        policy_card(run_dir, method, reference, s, &attack_dir, stop)
    })
}
