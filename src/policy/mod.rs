//! Policies: the agents' stored form, the policy file, and who acts in an episode.
//!
//! Below training and evaluation alike: training writes these types, evaluation, the planner,
//! the card and the Python package read and play them. Nothing here knows a config or an
//! algorithm; a run's policy, written with its config's metadata, and its checkpoints are
//! [`crate::run::policy`].

pub mod actor;
pub mod agents;
pub mod file;

pub use actor::{Actor, Controller};
pub use agents::{AgentNets, AgentParams, ADVERSARY, PROTAGONIST};
pub use file::*;
