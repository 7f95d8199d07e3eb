//! The robustness card: one fixed, versioned battery of tests that says how much a trained
//! policy degrades when the world differs from training, run the same way on every policy.
//!
//! Why a card: "robust" means nothing without a test fixed before the methods are compared. The
//! battery below was defined from the list and the field's protocols (RRLS: grids over
//! physical parameters reaching past the training range, the worst case and a low percentile
//! as well as the mean; exploitability by a fresh best-response adversary), never from any
//! method's numbers. Changing it changes [`CARD_VERSION`], so two cards with the same version
//! measured the same thing. `docs/robustness.md` is the battery's description for users.
//!
//! Common random numbers: every condition plays episodes `0..episodes` with evaluation seed
//! `seed`, so episode *i* starts from the same state in every condition and for every policy,
//! and the random opponents and the impulses draw from streams of (seed, i) only. Differences
//! between policies are the policies', and paired differences across policies are tight.
//!
//! The worlds are the environment's *default* parameters shifted by the battery, not each run's
//! own `[physics]`: a card is the same test for every policy, whatever it was trained on.
//!
//! The files, each importing only from those above it:
//! - `battery`: the card's definition, every condition and level ([`battery()`], [`CARD_VERSION`]);
//! - `play`: the card's settings and one condition played by a controller;
//! - `reference`: the oracle's returns on the battery and the planned game's reference;
//! - `score`: one policy's card ([`policy_card`], cached by [`policy_card_cached`]);
//! - `pairing`: the whole [`Card`], per-method summaries and paired comparisons ([`assemble`]);
//! - `runner`: the policies to card and [`run_card`];
//! - `report`: the Markdown, CSV and figure of a card, and the files it writes.

mod battery;
mod pairing;
mod play;
mod reference;
mod report;
mod runner;
mod score;
#[cfg(test)]
mod tests;

pub use battery::{
    battery, scale_factors, Adversary, Battery, Category, Condition, Group, Impulse, ACTUATOR_GAIN,
    ATTACK_DIFFICULTY, CARD_VERSION, DAMPING_AT_MAX_SPEED, DELAYS, FRICTION_OF_MAX_TORQUE,
    IMPULSE_OF_MAX_TORQUE, IMPULSE_STEPS, INVERSE_D, JOINT_POINTS, JOINT_SEED, OBS_NOISE,
    RANDOM_TORQUE_D,
};
pub use pairing::{assemble, metrics, Card, Comparison, MethodSummary, MetricSummary};
pub use play::CardSettings;
pub use reference::{
    oracle_reference, oracle_reference_cached, GameReference, OracleReference, Reference,
};
pub use runner::{run_card, PolicySpec};
pub use score::{
    policy_card, policy_card_cached, CategoryScore, Exploitability, GroupScore,
    PlannedExploitability, PolicyCard, Score,
};
