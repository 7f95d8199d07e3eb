//! The yardstick every policy is measured against: the oracle's return in each world of the
//! battery, and the planned game's reference for the attack (both the same for every policy).

use super::battery::{
    battery, clean_condition, Battery, Condition, ATTACK_DIFFICULTY, CARD_VERSION,
};
use super::play::{attack_settings, condition_returns, mean, CardSettings};
use crate::env::params::EnvParams;
use crate::experiments::eval::{self, Opponent};
use crate::experiments::reproduce::cached_json;
use crate::planning::{Oracle, Protagonist};
use anyhow::Result;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The oracle's mean return in the nominal world and in every condition of the battery: what
/// was achievable there (see `planning`). The same for every policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OracleReference {
    pub clean: f64,
    /// In battery order.
    pub conditions: Vec<f64>,
    /// The two-player game at the attack's difficulty, planned (card v3).
    #[serde(default)]
    pub game: Option<GameReference>,
}

/// What robustness to the planned attacker is possible: the controller that plans the game at
/// D (max over its torques of min over the adversary's pushes, `Oracle::plan_game`), played
/// clean and against the game's adversary (which is the best response to it) from the card's
/// start states. Its drop is the exploitability of a controller built to resist; the same
/// for every policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GameReference {
    pub difficulty: f64,
    pub clean: f64,
    pub attacked: f64,
    pub drop: f64,
}

/// The game's reference at the attack's difficulty (None where the oracle cannot plan).
fn game_reference(env: &str, s: &CardSettings) -> Result<Option<GameReference>> {
    let physics = EnvParams::new();
    if !Oracle::can_plan(env, &physics) {
        return Ok(None);
    }
    let d = ATTACK_DIFFICULTY;
    let mut player = Oracle::plan_game(env, &physics, d, Protagonist::Planned)?;
    let clean = eval::evaluate(
        &mut player,
        &mut Opponent::None,
        &attack_settings(env, s, 0.0),
    )?
    .stats
    .mean;
    // The game's adversary plays the same plan (its min is the planner's look-ahead).
    let adversary = Oracle::with_values(env, &physics, d, player.values())?;
    let attacked = eval::evaluate(
        &mut player,
        &mut Opponent::Planned(Box::new(adversary)),
        &attack_settings(env, s, d),
    )?
    .stats
    .mean;
    Ok(Some(GameReference {
        difficulty: d,
        clean,
        attacked,
        drop: clean - attacked,
    }))
}

/// Plays the oracle through the battery, planning it once per distinct world.
pub fn oracle_reference(battery: &Battery, s: &CardSettings) -> Result<OracleReference> {
    let env = battery.env.as_str();
    let mut planned: Vec<(EnvParams, Oracle)> = vec![];
    let mut play = |c: &Condition| -> Result<f64> {
        let k = match planned.iter().position(|(p, _)| *p == c.physics) {
            Some(k) => k,
            None => {
                planned.push((c.physics.clone(), Oracle::plan(env, &c.physics)?));
                planned.len() - 1
            }
        };
        Ok(mean(&condition_returns(&mut planned[k].1, env, c, s)?))
    };
    let clean = play(&clean_condition())?;
    let conditions = battery
        .conditions
        .iter()
        .map(&mut play)
        .collect::<Result<Vec<_>>>()?;
    Ok(OracleReference {
        clean,
        conditions,
        game: game_reference(env, s)?,
    })
}

/// What every policy is measured against: the battery and, where the oracle can plan the task
/// (`planning::Oracle::can_plan`: the pendulums), the oracle's returns on it.
pub struct Reference {
    pub battery: Battery,
    pub oracle: Option<OracleReference>,
}

impl Reference {
    /// The battery of `env` and its oracle (cached in `out/oracle.json`).
    pub fn new(env: &str, s: &CardSettings, out: &Path, quiet: bool) -> Result<Reference> {
        let battery = battery(env)?;
        let oracle = if Oracle::can_plan(env, &EnvParams::new()) {
            Some(oracle_reference_cached(&battery, s, out, quiet)?)
        } else {
            None
        };
        Ok(Reference { battery, oracle })
    }
}

/// [`oracle_reference`], cached in `out/oracle.json` under the card's version, environment and
/// settings.
pub fn oracle_reference_cached(
    battery: &Battery,
    s: &CardSettings,
    out: &Path,
    quiet: bool,
) -> Result<OracleReference> {
    let key = serde_json::json!({
        "card_version": CARD_VERSION,
        "env": battery.env,
        "episodes": s.episodes,
        "seed": s.seed,
    });
    if !quiet {
        eprintln!("the oracle's reference returns (planned once per world)");
    }
    cached_json(quiet, &out.join("oracle.json"), key, || {
        oracle_reference(battery, s)
    })
}
