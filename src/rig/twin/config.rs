//! The twin's configuration: what `ara3c rig twin` serves, how it paces time, and which models
//! fit the rig.

use super::safety::Limits;
use crate::env::params::EnvParams;
use crate::env::{registry, EnvSpec};
use crate::rig::Contract;
use anyhow::Result;

/// How the twin advances time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pacing {
    /// One step every control period, in wall-clock time, commands or not.
    Realtime,
    /// One step per protagonist command (time stands still in between).
    Lockstep,
}

/// What `ara3c rig twin` serves.
#[derive(Clone, Debug)]
pub struct TwinConfig {
    /// A registered environment whose state has `theta` and `thetadot`.
    pub env: String,
    pub physics: EnvParams,
    /// Perturbations of the model (e.g. actuator noise, an impact): a less ideal rig.
    pub perturb: crate::env::perturb::Perturbations,
    pub contract: Contract,
    pub pacing: Pacing,
    pub limits: Limits,
    /// The angle the reset brings the rod to rest at (the bottom: π in the pendulum's frame).
    pub rest_angle: f64,
}

impl TwinConfig {
    /// The pendulum model (until `rig-v0`), lock-step, default contract and limits.
    pub fn new(env: &str) -> TwinConfig {
        TwinConfig {
            env: env.to_string(),
            physics: EnvParams::new(),
            perturb: Default::default(),
            contract: Contract::default(),
            pacing: Pacing::Lockstep,
            limits: Limits::default(),
            rest_angle: std::f64::consts::PI,
        }
    }

    /// Checks everything a twin needs and returns the model's spec.
    pub fn validate(&self) -> Result<EnvSpec> {
        if crate::remote::is_remote(&self.env) || crate::rig::is_rig(&self.env) {
            anyhow::bail!(
                "the twin serves a registered environment, not `{}`",
                self.env
            );
        }
        let spec = registry::spec(&self.env, &self.physics)?;
        check_model(&spec).map_err(anyhow::Error::msg)?;
        // Checked here too (the model checks them when it is built, after the bind), so that
        // a bad one fails before the twin says it is listening.
        self.perturb.validate()?;
        self.contract.validate().map_err(anyhow::Error::msg)?;
        let l = &self.limits;
        for (name, v) in [
            ("max current", l.max_current_ma),
            ("max speed", l.max_speed),
            ("watchdog periods", l.watchdog_periods),
        ] {
            if !(v.is_finite() && v > 0.0) {
                anyhow::bail!("the twin's {name} must be a positive number, got {v}");
            }
        }
        if !self.rest_angle.is_finite() {
            anyhow::bail!("the rest angle must be finite");
        }
        if self.pacing == Pacing::Realtime && spec.seconds_per_step.is_none() {
            anyhow::bail!(
                "{} has no clock (seconds per step), so it cannot run in real time: use --lockstep",
                self.env
            );
        }
        Ok(spec)
    }
}

/// Whether a model fits the rig contract: a rod (`theta`, `thetadot` in its state) with one
/// protagonist and one adversary motor.
pub fn check_model(spec: &EnvSpec) -> Result<(), String> {
    if spec.state_index("theta").is_none() || spec.state_index("thetadot").is_none() {
        return Err(format!(
            "{} is not a rig model: its state has no `theta` and `thetadot` (state: {:?})",
            spec.name, spec.state_names
        ));
    }
    if spec.action_dim != 1 || spec.adversary_dim != 1 {
        return Err(format!(
            "{} is not a rig model: the rig has one protagonist and one adversary motor \
             (it has {} and {} action values)",
            spec.name, spec.action_dim, spec.adversary_dim
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn models_without_a_rod_are_refused() {
        let spec = registry::spec("bandit", &EnvParams::new()).unwrap();
        assert!(check_model(&spec).unwrap_err().contains("theta"));
        let spec = registry::spec("pendulum-v0", &EnvParams::new()).unwrap();
        check_model(&spec).unwrap();
    }
}
