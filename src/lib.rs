//! ara3c: adversary-robust A3C (AR-A3C) for robust reinforcement learning.
//!
//! The library holds everything; the `ara3c` binary only parses the command line and calls it.
//! See `ARCHITECTURE.md` for the map.
//!
//! A two-player step on the pendulum: the adversary's torque is bounded by the difficulty.
//!
//! ```
//! use ara3c::env::{params::EnvParams, perturb::Perturbations, registry};
//!
//! // Default parameters, no perturbation, difficulty 0.2.
//! let mut env = registry::make("pendulum-v1", &EnvParams::new(), &Perturbations::default(), 0.2)?;
//! env.reset(Some(0))?;
//! let step = env.step(&[1.5], &[3.0])?;
//! assert!(step.reward <= 0.0);
//! // The adversary asked for 3 N m but D = 0.2 bounds it to 0.2 × 2 N m, and the single
//! // actuator clips the sum to 2 N m.
//! assert!(step.applied_adversary[0] <= 0.4 + 1e-12);
//! assert!(step.applied_protagonist[0] + step.applied_adversary[0] <= 2.0);
//! // NaN actions are errors, not panics.
//! assert!(env.step(&[f64::NAN], &[]).is_err());
//! # Ok::<(), ara3c::env::EnvError>(())
//! ```

/// `FromStr` and `Display` for an enum written as kebab-case words (`"ar-a3c"`), with one error
/// for every such enum: "`x` is not one of: a, b". Defined before the modules so that all of
/// them can use it (a `macro_rules!` is visible in the text after it).
macro_rules! kebab_enum_text {
    ($t:ty { $($v:ident = $s:literal),+ $(,)? }) => {
        impl std::str::FromStr for $t {
            type Err = String;
            fn from_str(s: &str) -> Result<Self, String> {
                match s {
                    $($s => Ok(<$t>::$v),)+
                    _ => Err(format!("`{s}` is not one of: {}", [$($s),+].join(", "))),
                }
            }
        }
        impl std::fmt::Display for $t {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(match self { $(<$t>::$v => $s,)+ })
            }
        }
    };
}

pub mod algo;
pub mod background;
pub mod checks;
pub mod config;
pub mod env;
pub mod experiments;
pub mod fields;
pub mod interrupt;
pub mod nn;
pub mod planning;
pub mod policy;
pub mod remote;
pub mod rig;
pub mod rollout;
pub mod run;
pub mod stats;
pub mod world;
