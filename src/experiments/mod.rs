//! What is done with trained policies: evaluation, attacks, sweeps, recovery, figures, the
//! statistics behind every claim, and the paper's reproduction.

pub mod attack;
pub mod bench;
pub mod eval;
pub mod figures;
pub mod oracle;
pub mod plot;
pub mod recover;
pub mod reproduce;
pub mod robustness;
pub mod stats;
pub mod sweep;
