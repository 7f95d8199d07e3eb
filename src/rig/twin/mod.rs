//! `ara3c rig twin`: a registered environment served as a rig behind the rosbridge contract.
//!
//! One rig, many connections: the trainer, a monitor, an emergency-stop panel. The rig is one
//! task that owns the environment and the [`Safety`] layer; connection tasks parse and check
//! every message and hand the rig only well-formed events. Everything the rig says goes out on
//! one broadcast stream in order (joint states, status changes, service responses addressed to
//! one connection), so a client sees the joint state of a reset before the reset's response
//! and a status change before the joint state of the step that caused it.
//!
//! Pacing: in real time the rig steps every control period (the environment's
//! `seconds_per_step`: 30 Hz for the rig) with whatever the safety layer lets through; in
//! lock-step each protagonist command is one step (for tests and CI: fast and deterministic).
//!
//! The rig side never trusts the trainer ([`Safety`]): a motor whose last command is older than
//! two control periods gets zero current (the watchdog), currents are clamped to ±3000 mA,
//! a speed over the limit turns both motors off and ends the episode until a reset, NaN or
//! malformed commands are refused with a rosbridge `status` error and never applied, and an
//! emergency stop latches until an explicit `clear_estop` (the trainer's routine reset cannot
//! clear it).

mod config;
mod connection;
mod handle;
mod rig_task;
mod safety;
mod serve;

pub use config::{check_model, Pacing, TwinConfig};
pub use handle::TwinHandle;
pub use safety::{Limits, Safety, ADVERSARY, PROTAGONIST};
pub use serve::serve;
