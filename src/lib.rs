//! ara3c: adversary-robust A3C (AR-A3C) for robust reinforcement learning.
//!
//! The library holds everything; the `ara3c` binary only parses the command line and calls it.
//! See `ARCHITECTURE.md` for the map.

pub mod ar_a3c;
pub mod attack;
pub mod config;
pub mod env;
pub mod eval;
pub mod figures;
pub mod golden;
pub mod nn;
pub mod optim;
pub mod options;
pub mod plot;
pub mod policy;
pub mod recover;
pub mod reproduce;
pub mod run;
pub mod stats;
pub mod sweep;
