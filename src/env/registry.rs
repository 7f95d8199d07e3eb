//! Environment names → constructors. Adding an environment is one entry here.

use super::bandit::Bandit;
use super::pendulum::{Pendulum, PendulumConfig, Version};
use super::{Env, EnvError};

/// A registered environment.
pub struct EnvEntry {
    pub name: &'static str,
    pub description: &'static str,
}

/// Every environment `make` knows, in the order `ara3c env list` shows them.
pub const ENVIRONMENTS: &[EnvEntry] = &[
    EnvEntry {
        name: "pendulum-v1",
        description: "Gymnasium Pendulum-v1 swing-up as a two-player game (clips the speed before integrating the angle)",
    },
    EnvEntry {
        name: "pendulum-v0",
        description: "gym's 2017 Pendulum-v0, the AR-A3C paper's (integrates the angle before clipping the speed)",
    },
    EnvEntry {
        name: "bandit",
        description: "one-step game with a known optimum (best action 0.5), for testing learners; ignores the physics",
    },
];

/// The pendulum dynamics a registered name stands for.
pub fn pendulum_version(name: &str) -> Result<Version, EnvError> {
    match name {
        "pendulum-v1" => Ok(Version::V1),
        "pendulum-v0" => Ok(Version::V0),
        _ => Err(EnvError::Unknown(name.to_string())),
    }
}

/// Builds environment `name` with the given physics, its adversary bounded by `difficulty`.
pub fn make(
    name: &str,
    physics: &PendulumConfig,
    difficulty: f64,
) -> Result<Box<dyn Env>, EnvError> {
    // Remote environments (src/remote/): the world's physics come from the URL's settings.
    if crate::remote::is_remote(name) {
        return crate::remote::make_remote(name, difficulty);
    }
    let mut env: Box<dyn Env> = match name {
        "bandit" => Box::new(Bandit::new(name)),
        _ => Box::new(Pendulum::new(
            pendulum_version(name)?,
            physics.clone(),
            name,
        )?),
    };
    env.set_difficulty(difficulty)?;
    Ok(env)
}

/// Whether `name` is a registered environment.
pub fn check_name(name: &str) -> Result<(), EnvError> {
    if crate::remote::is_remote(name) {
        return crate::remote::RemoteUrl::parse(name).map(|_| ());
    }
    if ENVIRONMENTS.iter().any(|e| e.name == name) {
        Ok(())
    } else {
        Err(EnvError::Unknown(name.to_string()))
    }
}

/// One parameter row for `ara3c env list`: name, default value, meaning.
pub fn parameter_table() -> Vec<(&'static str, String, &'static str)> {
    let d = PendulumConfig::default();
    vec![
        ("g", d.g.to_string(), "gravity (m/s^2)"),
        ("m", d.m.to_string(), "rod mass (kg)"),
        ("l", d.l.to_string(), "rod length (m)"),
        ("dt", d.dt.to_string(), "integration step (s)"),
        ("max_speed", d.max_speed.to_string(), "speed limit (rad/s)"),
        (
            "max_torque",
            d.max_torque.to_string(),
            "actuator limit = protagonist bound (N m)",
        ),
        (
            "time_limit",
            d.time_limit.to_string(),
            "steps before truncation",
        ),
        (
            "init_theta",
            format!("{:?}", d.init_theta),
            "reset range of theta (0 = upright)",
        ),
        (
            "init_thetadot",
            format!("{:?}", d.init_thetadot),
            "reset range of theta-dot",
        ),
        (
            "actuator",
            d.actuator.to_string(),
            "single-actuator (paper's simulation) | two-motors (rig)",
        ),
        (
            "end_mass",
            d.end_mass.to_string(),
            "point mass at the rod's end (kg), the paper's clog",
        ),
        (
            "damping",
            d.damping.to_string(),
            "viscous damping (N m s/rad)",
        ),
        (
            "friction",
            d.friction.to_string(),
            "Coulomb friction torque (N m)",
        ),
        (
            "actuator_noise",
            d.actuator_noise.to_string(),
            "std of Gaussian noise on the protagonist torque",
        ),
        (
            "obs_noise",
            d.obs_noise.to_string(),
            "std of Gaussian noise on each observation value",
        ),
        (
            "impact",
            "none".to_string(),
            "external torque TORQUE@STEP:STEPS",
        ),
    ]
}
