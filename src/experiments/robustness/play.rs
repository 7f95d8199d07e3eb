//! Playing a condition: the card's settings, the evaluation settings of a world, the opponents
//! and impulses of the disturbances, and every episode's return of a controller there.

use super::battery::{clean_condition, Adversary, Condition, Impulse};
use crate::env::impact::Force;
use crate::env::perturb::Impact;
use crate::experiments::eval::{self, EvalSettings, Opponent};
use crate::policy::Controller;
use anyhow::{bail, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// How thoroughly to run the card.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct CardSettings {
    /// Episodes per condition.
    pub episodes: usize,
    /// Evaluation seed: the episodes' start states and the opponents' and impulses' draws.
    pub seed: u64,
    /// Training episodes of the best-response attacker (0 = no exploitability test).
    pub attack_episodes: usize,
}

impl Default for CardSettings {
    fn default() -> Self {
        CardSettings {
            episodes: 20,
            seed: 0,
            attack_episodes: 2000,
        }
    }
}

pub(super) fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

fn opponent(a: Adversary) -> Opponent {
    match a {
        Adversary::None => Opponent::None,
        Adversary::Random => Opponent::Random,
        Adversary::Inverse => Opponent::Inverse { k: 1.0 },
    }
}

fn settings_for(env: &str, c: &Condition, s: &CardSettings) -> EvalSettings {
    EvalSettings {
        env: env.to_string(),
        physics: c.physics.clone(),
        perturb: c.perturb.clone(),
        difficulty: c.difficulty,
        episodes: s.episodes,
        seed: s.seed,
        stochastic: false,
    }
}

/// The impulse of episode `i`: its start and sign come from (seed, i) only.
pub(super) fn impulse_of(imp: &Impulse, seed: u64, i: usize) -> Impact {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x1a7e_1a7e);
    rng.set_stream(i as u64);
    let start = rng.random_range(imp.earliest..imp.latest);
    let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
    let force: Vec<f64> = imp
        .direction
        .iter()
        .map(|d| sign * imp.torque * d)
        .collect();
    Impact {
        // `battery` checks that the direction has 1 to MAX_FORCE_DIM values.
        force: Force::new(&force).unwrap_or(Force::scalar(sign * imp.torque)),
        start,
        steps: imp.steps,
    }
}

/// Every episode's return of `actor` in condition `c`.
pub(super) fn condition_returns(
    actor: &mut dyn Controller,
    env: &str,
    c: &Condition,
    s: &CardSettings,
) -> Result<Vec<f64>> {
    let settings = settings_for(env, c, s);
    let returns = match &c.impulse {
        None => eval::evaluate(actor, &mut opponent(c.adversary), &settings)?.returns,
        Some(imp) => (0..s.episodes)
            .map(|i| {
                let mut one = settings.clone();
                one.perturb.impact = Some(impulse_of(imp, s.seed, i));
                let mut env = eval::make_env(&one, &*actor)?;
                eval::play_episode(
                    env.as_mut(),
                    actor,
                    &mut opponent(c.adversary),
                    &one,
                    i,
                    None,
                )
            })
            .collect::<Result<Vec<f64>>>()?,
    };
    if returns.iter().any(|r| !r.is_finite()) {
        bail!("{} {}: an episode's return is not finite", c.group, c.label);
    }
    Ok(returns)
}

/// The settings of the card's exploitability tests: the nominal world at `difficulty`, the
/// card's episodes and start states.
pub(super) fn attack_settings(env: &str, s: &CardSettings, difficulty: f64) -> EvalSettings {
    let nominal = Condition {
        difficulty,
        ..clean_condition()
    };
    settings_for(env, &nominal, s)
}
