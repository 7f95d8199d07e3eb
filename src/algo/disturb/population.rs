//! The population of adversaries: their names and the per-episode draw of the one that plays.
//!
//! `adversaries = n` (Vinitsky et al. 2020, "Robust Reinforcement Learning using Adversarial
//! Populations", RAP): n adversaries with their own weights and optimisers, named
//! [`adversary_name`]`(i)`; each episode draws one uniformly from the episode's random stream
//! ([`draw_adversary`]); it plays and learns from that episode only. A single adversary's
//! protagonist is exploitable by a new adversary; a population is harder to overfit to.

use crate::config::TrainConfig;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// The largest population of adversaries.
pub use crate::config::MAX_ADVERSARIES;

const ADVERSARY_NAMES: [&str; MAX_ADVERSARIES] = [
    "adversary",
    "adversary1",
    "adversary2",
    "adversary3",
    "adversary4",
    "adversary5",
    "adversary6",
    "adversary7",
    "adversary8",
    "adversary9",
    "adversary10",
    "adversary11",
    "adversary12",
    "adversary13",
    "adversary14",
    "adversary15",
];

/// The name of adversary `i` of the population: `adversary`, `adversary1`, `adversary2`, …
/// (the first keeps the name the policy format knows). `i < MAX_ADVERSARIES`.
pub fn adversary_name(i: usize) -> &'static str {
    ADVERSARY_NAMES[i]
}

/// How many adversaries the run trains: `cfg.adversaries` with an adversary, else none.
pub fn population(cfg: &TrainConfig) -> usize {
    if cfg.has_adversary() {
        cfg.adversaries
    } else {
        0
    }
}

/// The population member that plays this episode: uniform over `0..n`, one draw of the
/// episode stream; no draw at all for a single adversary.
pub fn draw_adversary(cfg: &TrainConfig, rng: &mut ChaCha8Rng) -> usize {
    match population(cfg) {
        0 | 1 => 0,
        n => rng.random_range(0..n),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn population_names_and_draws() {
        assert_eq!(adversary_name(0), "adversary");
        assert_eq!(adversary_name(2), "adversary2");
        let cfg = TrainConfig {
            adversaries: 3,
            ..Default::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut seen = [0; 3];
        for _ in 0..300 {
            seen[draw_adversary(&cfg, &mut rng)] += 1;
        }
        assert!(seen.iter().all(|&c| c > 50), "{seen:?}");
        let one = TrainConfig::default();
        let before = rng.clone();
        assert_eq!(draw_adversary(&one, &mut rng), 0);
        assert_eq!(rng, before, "a single adversary draws nothing");
    }
}
