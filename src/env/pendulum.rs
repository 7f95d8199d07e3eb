//! The pendulum swing-up task as a two-player game, exactly as Gymnasium's `Pendulum-v1` and gym's
//! 2017 `Pendulum-v0` (the AR-A3C paper's), plus the physical variations robustness tests need.
//!
//! # Exactness
//! With default physics (no end mass, damping, friction or external force, no adversary) a step
//! reproduces the reference implementations bit for bit (`../shared/golden/`):
//! - `v1`: Gymnasium receives a float32 action and NumPy 2 treats Python-float scalars as "weak",
//!   so the torque term `3/(m l²)·u` and the action cost `0.001·u²` are float32, the rest float64.
//!   The observation is float32 (stored here as the exactly representable f64). One exception:
//!   NumPy computes the float32 `u**2` with a pow routine that is one ulp off the correctly
//!   rounded square for some u (one step in the golden data), so a v1 reward can differ by about
//!   1e-11; states and observations are bit-exact. We keep the correctly rounded `u*u`.
//! - `v0`: all float64, gravity written `-3g/(2l)·sin(θ + π)`, and the angle is integrated with
//!   the velocity *before* the velocity is clipped.
//!
//! Each extra term is added only when it is non-zero so that the default path is the reference
//! formula written the reference's way.
//!
//! # Generalised physics
//! A point mass `m_c` at the rod's end (the paper's clog) gives inertia about the pivot
//! `I = m l²/3 + m_c l²` and gravity torque `(m/2 + m_c) g l sin θ`; with `m_c = 0` these reduce
//! to gym's `3g/(2l)` and `3/(m l²)` (and then gym's own expressions are used). Viscous damping
//! `−b θ̇` and Coulomb friction `−μ sign θ̇` are torques; an external torque
//! ([`Env::set_external_force`], driven by the impact wrapper) bypasses the actuator (it is not
//! clipped and not in the action cost). Noise, delays and impacts are perturbations, not physics:
//! they are wrappers ([`super::wrappers`]) over any environment.
//!
//! # Parameters
//! [`PendulumConfig`] is read from the generic [`EnvParams`] (`[physics]` of a config file) and
//! declared once in [`PendulumConfig::fields`], from which the flags, `ara3c env list` and the
//! sweepable names are derived.
//!
//! # The two players
//! The adversary's torque is clipped to ±D·max_torque (D = difficulty). How the torques reach the
//! system is [`ActuatorModel`]: the default is `single-actuator` because the paper's simulation
//! results were produced that way (its code sent the sum to gym, which clipped it to ±2);
//! `two-motors` models the dual-motor rig of section 4.4.

use super::invalid_parameter as invalid;
use super::params::EnvParams;
use super::profile::{CardProfile, ImpulseProfile, Levels, Shift};
use super::EnvEntry;
use super::{
    check_action, check_difficulty, check_step, names, ActionBox, Env, EnvError, EnvSpec, Step,
};
use crate::checks;
use crate::fields::{Field, Kind};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Which reference the dynamics reproduce.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Version {
    /// gym 2017 `Pendulum-v0`: integrate θ with the unclipped θ̇', then clip θ̇'; all float64.
    V0,
    /// Gymnasium `Pendulum-v1`: clip θ̇' first; float32 action terms.
    V1,
}

/// How the protagonist's and adversary's torques reach the pendulum.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ActuatorModel {
    /// The paper's simulation code: the sum goes to one actuator, clipped to ±max_torque; the
    /// action cost uses the applied total.
    #[default]
    SingleActuator,
    /// The rig: each motor is clipped on its own and the torques add; the action cost uses the
    /// protagonist's torque only.
    TwoMotors,
}

kebab_enum_text!(ActuatorModel { SingleActuator = "single-actuator", TwoMotors = "two-motors" });

/// Physical and game parameters of the pendulum. Defaults are Gymnasium's / gym's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PendulumConfig {
    /// Gravity (m/s²). Gymnasium default 10.
    pub g: f64,
    /// Rod mass (kg).
    pub m: f64,
    /// Rod length (m). Earlier versions called it `l`, which is still read.
    #[serde(alias = "l")]
    pub length: f64,
    /// Integration step (s).
    pub dt: f64,
    /// Angular speed limit (rad/s).
    pub max_speed: f64,
    /// Actuator limit (N·m); the protagonist's action bound.
    pub max_torque: f64,
    /// Episode length before truncation.
    pub time_limit: usize,
    /// Initial θ drawn uniformly from this range at reset (θ = 0 is upright).
    pub init_theta: [f64; 2],
    /// Initial θ̇ drawn uniformly from this range at reset.
    pub init_thetadot: [f64; 2],
    pub actuator: ActuatorModel,
    /// Point mass at the rod's end (kg), the paper's clog.
    pub end_mass: f64,
    /// Viscous damping coefficient (N·m·s/rad).
    pub damping: f64,
    /// Coulomb friction torque (N·m).
    pub friction: f64,
}

impl Default for PendulumConfig {
    fn default() -> Self {
        PendulumConfig {
            g: 10.0,
            m: 1.0,
            length: 1.0,
            dt: 0.05,
            max_speed: 8.0,
            max_torque: 2.0,
            time_limit: 200,
            init_theta: [-PI, PI],
            init_thetadot: [-1.0, 1.0],
            actuator: ActuatorModel::SingleActuator,
            end_mass: 0.0,
            damping: 0.0,
            friction: 0.0,
        }
    }
}

impl PendulumConfig {
    /// Checks every parameter; the error names the first invalid one.
    pub fn validate(&self) -> Result<(), EnvError> {
        let positive = [
            ("m", self.m),
            ("length", self.length),
            ("dt", self.dt),
            ("max_speed", self.max_speed),
            ("max_torque", self.max_torque),
        ];
        if let Some((name, why)) = checks::first_not_positive(&positive) {
            return Err(invalid(name, why));
        }
        let non_negative = [
            ("end_mass", self.end_mass),
            ("damping", self.damping),
            ("friction", self.friction),
        ];
        if let Some((name, why)) = checks::first_negative(&non_negative) {
            return Err(invalid(name, why));
        }
        if !self.g.is_finite() {
            return Err(invalid(
                "g",
                format!("must be a finite number, got {}", self.g),
            ));
        }
        if self.time_limit == 0 {
            return Err(invalid("time_limit", "must be at least 1 step"));
        }
        for (name, [lo, hi]) in [
            ("init_theta", self.init_theta),
            ("init_thetadot", self.init_thetadot),
        ] {
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(invalid(
                    name,
                    format!(
                        "must be a finite range [low, high] with low <= high, got [{lo}, {hi}]"
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The parameter table: one line per field of this struct.
    pub fn fields() -> Vec<Field> {
        let d = PendulumConfig::default();
        let range = |[lo, hi]: [f64; 2]| format!("{lo},{hi}");
        vec![
            Field::new("g", Kind::Float, d.g, "gravity (m/s^2)"),
            Field::new("m", Kind::Float, d.m, "rod mass (kg)"),
            Field::new("length", Kind::Float, d.length, "rod length (m)"),
            Field::new("dt", Kind::Float, d.dt, "integration step (s)"),
            Field::new("max_speed", Kind::Float, d.max_speed, "speed limit (rad/s)"),
            Field::new(
                "max_torque",
                Kind::Float,
                d.max_torque,
                "actuator limit = protagonist bound (N m)",
            ),
            Field::new(
                "time_limit",
                Kind::Int,
                d.time_limit,
                "steps before truncation",
            ),
            Field::new(
                "init_theta",
                Kind::Range,
                range(d.init_theta),
                "reset range of theta, LOW,HIGH (0 = upright)",
            ),
            Field::new(
                "init_thetadot",
                Kind::Range,
                range(d.init_thetadot),
                "reset range of theta-dot, LOW,HIGH",
            ),
            Field::new(
                "actuator",
                Kind::Text,
                d.actuator,
                "single-actuator (paper's simulation) | two-motors (rig)",
            ),
            Field::new(
                "end_mass",
                Kind::Float,
                d.end_mass,
                "point mass at the rod's end (kg), the paper's clog",
            ),
            Field::new(
                "damping",
                Kind::Float,
                d.damping,
                "viscous damping (N m s/rad)",
            ),
            Field::new(
                "friction",
                Kind::Float,
                d.friction,
                "Coulomb friction torque (N m)",
            ),
        ]
    }

    /// Reads and validates the pendulum's parameters from the generic table; `env` names the
    /// environment in errors. Keys that were physics before they became perturbations get an
    /// error that says where they went.
    pub fn from_params(params: &EnvParams, env: &str) -> Result<Self, EnvError> {
        for moved in ["obs_noise", "actuator_noise", "impact"] {
            if params.get(moved).is_some() {
                return Err(invalid(
                    moved,
                    "is a perturbation now, not physics: set it in [perturb] (or by its flag)",
                ));
            }
        }
        let cfg: PendulumConfig = params.parse(env, &Self::fields(), &["l"])?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The spec of a pendulum with these parameters.
    fn spec(&self, name: &str) -> EnvSpec {
        EnvSpec {
            name: name.to_string(),
            obs_dim: 3,
            action_dim: 1,
            adversary_dim: 1,
            action: ActionBox::symmetric(self.max_torque, 1),
            adversary_bound: 0.0,
            time_limit: self.time_limit,
            seconds_per_step: Some(self.dt),
            state_names: names(&["theta", "thetadot"]),
            action_names: names(&["torque"]),
            adversary_names: names(&["torque"]),
        }
    }

    /// Whether the physics are exactly the reference's (then gym's own formula is used).
    fn is_reference_body(&self) -> bool {
        self.end_mass == 0.0
    }
}

/// Python's float `%` (floor modulo: the result takes the divisor's sign), as NumPy's
/// `remainder`; `angle_normalize` depends on it to the last bit.
fn py_mod(a: f64, b: f64) -> f64 {
    let m = a % b; // C fmod
    if m != 0.0 {
        if (b < 0.0) != (m < 0.0) {
            m + b
        } else {
            m
        }
    } else {
        0.0f64.copysign(b)
    }
}

/// Gym's `angle_normalize`: `((x + π) % 2π) − π`.
#[inline]
pub fn angle_normalize(x: f64) -> f64 {
    let y = x + PI;
    // fmod returns its argument unchanged when 0 <= y < 2π: skip the division there.
    if (0.0..2.0 * PI).contains(&y) {
        y - PI
    } else {
        py_mod(y, 2.0 * PI) - PI
    }
}

/// The two-player pendulum. It starts at difficulty 0 (the plain task); the game's difficulty is
/// set with [`Env::set_difficulty`] because it is a setting of the game, not of the physics, and
/// schedules change it during training.
pub struct Pendulum {
    version: Version,
    cfg: PendulumConfig,
    spec: EnvSpec,
    theta: f64,
    thetadot: f64,
    /// sin θ of the current state, cached from the last observation (same value, same bits).
    sin_theta: f64,
    steps: usize,
    started: bool,
    done: bool,
    rng: ChaCha8Rng,
    /// Gravity coefficient: θ̈ gets `grav · sin θ` (v1) or `grav · sin(θ + π)` (v0).
    grav: f64,
    /// Torque to angular acceleration: 1/I.
    torque_coef: f64,
    obs: [f64; 3],
    applied_p: [f64; 1],
    applied_a: [f64; 1],
    /// External torque on the following steps ([`Env::set_external_force`]); 0 = none.
    external_torque: f64,
}

impl Pendulum {
    pub fn new(version: Version, cfg: PendulumConfig, name: &str) -> Result<Self, EnvError> {
        cfg.validate()?;
        let (g, m, l, mc) = (cfg.g, cfg.m, cfg.length, cfg.end_mass);
        let (grav, torque_coef) = if cfg.is_reference_body() {
            let torque_coef = 3.0 / (m * (l * l));
            match version {
                Version::V1 => (3.0 * g / (2.0 * l), torque_coef),
                Version::V0 => (-3.0 * g / (2.0 * l), torque_coef),
            }
        } else {
            let inertia = m * l * l / 3.0 + mc * l * l;
            let grav = (m / 2.0 + mc) * g * l / inertia;
            match version {
                Version::V1 => (grav, 1.0 / inertia),
                Version::V0 => (-grav, 1.0 / inertia),
            }
        };
        let spec = cfg.spec(name);
        Ok(Pendulum {
            version,
            cfg,
            spec,
            theta: 0.0,
            thetadot: 0.0,
            sin_theta: 0.0,
            steps: 0,
            started: false,
            done: false,
            rng: ChaCha8Rng::seed_from_u64(0),
            grav,
            torque_coef,
            obs: [0.0; 3],
            applied_p: [0.0],
            applied_a: [0.0],
            external_torque: 0.0,
        })
    }

    pub fn config(&self) -> &PendulumConfig {
        &self.cfg
    }

    pub fn version(&self) -> Version {
        self.version
    }

    /// Steps taken in the current episode.
    pub fn elapsed_steps(&self) -> usize {
        self.steps
    }

    /// Writes the observation of the current state, caching sin θ for the next step.
    fn observe(&mut self) {
        let (s, c) = self.theta.sin_cos();
        self.sin_theta = s;
        let mut obs = [c, s, self.thetadot];
        if self.version == Version::V1 {
            // Gymnasium returns float32 observations.
            for o in &mut obs {
                *o = *o as f32 as f64;
            }
        }
        self.obs = obs;
    }

    fn start_episode(&mut self) -> &[f64] {
        self.steps = 0;
        self.started = true;
        self.done = false;
        self.external_torque = 0.0;
        self.observe();
        &self.obs
    }
}

impl Env for Pendulum {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<&[f64], EnvError> {
        if let Some(seed) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(seed);
        }
        let [tl, th] = self.cfg.init_theta;
        let [dl, dh] = self.cfg.init_thetadot;
        let u1: f64 = self.rng.random();
        let u2: f64 = self.rng.random();
        self.theta = tl + (th - tl) * u1;
        self.thetadot = dl + (dh - dl) * u2;
        Ok(self.start_episode())
    }

    fn step(&mut self, protagonist: &[f64], adversary: &[f64]) -> Result<Step<'_>, EnvError> {
        check_step(&self.spec, protagonist, adversary, self.started, self.done)?;
        let max_t = self.cfg.max_torque;
        let a_p = protagonist[0];
        let adv_bound = self.spec.adversary_bound;
        let a_a = adversary
            .first()
            .map_or(0.0, |a| a.clamp(-adv_bound, adv_bound));
        let v1 = self.version == Version::V1;
        // Round to what Gymnasium would receive (a float32 action) in v1.
        let round = |x: f64| if v1 { x as f32 as f64 } else { x };
        let (total, cost_u, applied_p) = match self.cfg.actuator {
            ActuatorModel::SingleActuator => {
                let total = if a_a == 0.0 {
                    round(a_p).clamp(-max_t, max_t)
                } else {
                    round(a_p + a_a).clamp(-max_t, max_t)
                };
                (total, total, round(a_p).clamp(-max_t, max_t))
            }
            ActuatorModel::TwoMotors => {
                let p = round(a_p).clamp(-max_t, max_t);
                (if a_a == 0.0 { p } else { round(p + a_a) }, p, p)
            }
        };
        self.applied_p = [applied_p];
        self.applied_a = [total - applied_p];

        let (th, thdot) = (self.theta, self.thetadot);
        let (action_cost, torque_term) = if v1 {
            let u = total as f32;
            let cost_u = cost_u as f32;
            (
                (0.001f32 * (cost_u * cost_u)) as f64,
                ((self.torque_coef as f32) * u) as f64,
            )
        } else {
            (0.001 * (cost_u * cost_u), self.torque_coef * total)
        };
        let costs = angle_normalize(th).powi(2) + 0.1 * (thdot * thdot) + action_cost;

        let gravity_term = match self.version {
            Version::V1 => self.grav * self.sin_theta,
            Version::V0 => self.grav * (th + PI).sin(),
        };
        // Zero unless an impact pushes; then exactly the old `0.0 + torque`.
        let mut external = self.external_torque;
        if self.cfg.damping != 0.0 {
            external -= self.cfg.damping * thdot;
        }
        if self.cfg.friction != 0.0 && thdot != 0.0 {
            external -= self.cfg.friction * thdot.signum();
        }
        let acc = if external == 0.0 {
            gravity_term + torque_term
        } else {
            gravity_term + torque_term + self.torque_coef * external
        };
        let max_s = self.cfg.max_speed;
        let newthdot = thdot + acc * self.cfg.dt;
        let (newth, newthdot) = match self.version {
            Version::V1 => {
                let v = newthdot.clamp(-max_s, max_s);
                (th + v * self.cfg.dt, v)
            }
            Version::V0 => (th + newthdot * self.cfg.dt, newthdot.clamp(-max_s, max_s)),
        };
        self.theta = newth;
        self.thetadot = newthdot;
        self.steps += 1;
        self.observe();
        let truncated = self.steps >= self.cfg.time_limit;
        self.done = truncated;
        Ok(Step {
            obs: &self.obs,
            reward: -costs,
            terminated: false,
            truncated,
            applied_protagonist: &self.applied_p,
            applied_adversary: &self.applied_a,
        })
    }

    fn state(&self) -> Vec<f64> {
        vec![self.theta, self.thetadot]
    }

    fn set_state(&mut self, state: &[f64]) -> Result<&[f64], EnvError> {
        match state {
            [th, thdot] if th.is_finite() && thdot.is_finite() => {
                self.theta = *th;
                self.thetadot = *thdot;
                Ok(self.start_episode())
            }
            _ => Err(EnvError::InvalidState(format!(
                "the pendulum's state is [theta, thetadot] (two finite numbers), got {state:?}"
            ))),
        }
    }

    fn set_difficulty(&mut self, difficulty: f64) -> Result<(), EnvError> {
        check_difficulty(difficulty)?;
        self.spec.adversary_bound = difficulty * self.cfg.max_torque;
        Ok(())
    }

    fn set_external_force(&mut self, force: &[f64]) -> Result<(), EnvError> {
        check_action("external force", force, 1)?;
        self.external_torque = force[0];
        Ok(())
    }
}

fn spec_v1(p: &EnvParams) -> Result<EnvSpec, EnvError> {
    Ok(PendulumConfig::from_params(p, "pendulum-v1")?.spec("pendulum-v1"))
}

fn make_v1(p: &EnvParams) -> Result<Box<dyn Env>, EnvError> {
    let cfg = PendulumConfig::from_params(p, "pendulum-v1")?;
    Ok(Box::new(Pendulum::new(Version::V1, cfg, "pendulum-v1")?))
}

fn spec_v0(p: &EnvParams) -> Result<EnvSpec, EnvError> {
    Ok(PendulumConfig::from_params(p, "pendulum-v0")?.spec("pendulum-v0"))
}

fn make_v0(p: &EnvParams) -> Result<Box<dyn Env>, EnvError> {
    let cfg = PendulumConfig::from_params(p, "pendulum-v0")?;
    Ok(Box::new(Pendulum::new(Version::V0, cfg, "pendulum-v0")?))
}

/// Gymnasium's `Pendulum-v1` in the registry.
pub const V1: EnvEntry = EnvEntry {
    name: "pendulum-v1",
    description: "Gymnasium Pendulum-v1 swing-up as a two-player game (clips the speed before integrating the angle)",
    parameters: PendulumConfig::fields,
    spec: spec_v1,
    make: make_v1,
    resolve: |p| PendulumConfig::from_params(p, "pendulum-v1").map(|c| EnvParams::of(&c)),
    card: Some(card),
    learning: None,
};

/// Viscous damping levels of the card as the damping torque at the speed limit, in units of the
/// actuator limit: at 1.2 the damping at full speed exceeds what the motor can give.
pub const DAMPING_AT_MAX_SPEED: [f64; 6] = [0.2, 0.4, 0.6, 0.8, 1.0, 1.2];
/// Coulomb friction levels of the card as fractions of the actuator limit (up to 30 % of the
/// motor lost to friction whenever the pendulum moves).
pub const FRICTION_OF_MAX_TORQUE: [f64; 6] = [0.05, 0.1, 0.15, 0.2, 0.25, 0.3];

/// The pendulums' card profile: mass, length and gravity scaled, damping and friction in units
/// of the actuator, impulses of the actuator's size on the rod.
fn card() -> CardProfile {
    let d = PendulumConfig::default();
    let damping_unit = d.max_torque / d.max_speed;
    let shift = |group, parameter, symbol, axis, levels| Shift {
        group,
        parameter,
        symbol,
        axis,
        levels,
    };
    CardProfile {
        shifts: vec![
            shift("mass", "m", "m", "m / nominal", Levels::Scale),
            shift("length", "length", "l", "length / nominal", Levels::Scale),
            shift("gravity", "g", "g", "g / nominal", Levels::Scale),
            shift(
                "damping",
                "damping",
                "b",
                "damping (N m s/rad)",
                Levels::Values {
                    values: DAMPING_AT_MAX_SPEED.map(|f| f * damping_unit).to_vec(),
                    decimals: 3,
                },
            ),
            shift(
                "friction",
                "friction",
                "μ",
                "friction (N m)",
                Levels::Values {
                    values: FRICTION_OF_MAX_TORQUE.map(|f| f * d.max_torque).to_vec(),
                    decimals: 2,
                },
            ),
        ],
        impulse: Some(ImpulseProfile {
            unit: d.max_torque,
            direction: vec![1.0],
            axis: "torque (N m)",
            unit_label: "N m",
        }),
    }
}

/// gym's 2017 `Pendulum-v0` (the paper's) in the registry.
pub const V0: EnvEntry = EnvEntry {
    name: "pendulum-v0",
    description: "gym's 2017 Pendulum-v0, the AR-A3C paper's (integrates the angle before clipping the speed)",
    parameters: PendulumConfig::fields,
    spec: spec_v0,
    make: make_v0,
    resolve: |p| PendulumConfig::from_params(p, "pendulum-v0").map(|c| EnvParams::of(&c)),
    card: Some(card),
    learning: None,
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn py_mod_matches_python_floor_modulo() {
        // Values from CPython: -1.0 % 6.283185307179586, 7.0 % 6.283185307179586, -0.0 % 2.0
        assert_eq!(py_mod(-1.0, 2.0 * PI), 5.283185307179586);
        assert_eq!(py_mod(7.0, 2.0 * PI), 0.7168146928204138);
        assert!(py_mod(-0.0, 2.0).is_sign_positive());
        assert_eq!(py_mod(-2.0 * PI, 2.0 * PI), 0.0);
    }

    #[test]
    fn angle_normalize_wraps_into_range() {
        for k in -20..20 {
            let x = k as f64 * 0.77;
            let y = angle_normalize(x);
            assert!((-PI..PI).contains(&y), "{x} -> {y}");
            let turns = (x - y) / (2.0 * PI);
            assert!((turns - turns.round()).abs() < 1e-9);
        }
    }
}
