//! What is done with trained policies: evaluation, attacks, sweeps, recovery, figures and the
//! paper's reproduction.

pub mod attack;
pub mod bench;
pub mod env_bench;
pub mod eval;
pub mod figures;
pub mod plot;
pub mod recover;
pub mod reproduce;
pub mod robustness;
pub mod sweep;
