//! A point mass hovering in 3-D under gravity, pushed by a wind: the protagonist's thrusters
//! hold it at the origin, the adversary's wind pushes it away. Observation `[x, y, z, vx, vy,
//! vz]`; the protagonist's thrust is `[fx, fy, fz]` with `fx, fy` in ±`max_side` and the lift
//! `fz` in `[0, max_lift]` (a rotor pushes, it cannot pull: the action space is asymmetric);
//! the adversary's wind is a 3-D force in ±D·`max_wind` per axis. Reward
//! `−|p|² − action_cost·|f − f_hover|²` (f_hover = [0, 0, m·g]); terminated when the mass leaves
//! the ball of radius `bounds`, truncated after `time_limit` steps. Leaving ends the costs, so a
//! policy that falls out early can score better than one that hovers badly: `eval` reports how
//! many episodes terminated early and warns when that flatters the return. (A penalty of
//! `bounds²` per step left was tried: one reward of about −5000 destabilised A3C's critic under
//! the learned adversary, −1324 instead of −7 after 800 episodes.)
//!
//! Why it exists: it is the test that every generic layer holds for a task that is not a
//! pendulum: three action dimensions with low ≠ −high, an adversary of its own dimension,
//! gravity and drag as parameters the card and randomisation shift, and early termination.
//! It was added the documented way: this file, its `mod` line and one registry line.

use super::params::EnvParams;
use super::profile::{CardProfile, ImpulseProfile, Levels, Shift};
use super::{
    check_difficulty, check_step, names, ActionBox, Env, EnvEntry, EnvError, EnvSpec, Step,
};
use crate::checks;
use crate::fields::{Field, Kind};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

const NAME: &str = "hover-3d";

/// The hovering mass's parameters (`[physics]` when `env = "hover-3d"`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HoverConfig {
    /// Mass (kg).
    pub mass: f64,
    /// Gravitational acceleration (m/s²), along −z.
    pub g: f64,
    /// Linear drag coefficient (N·s/m).
    pub drag: f64,
    /// Sideways thrust limit per axis (N): fx, fy in ±this.
    pub max_side: f64,
    /// Lift limit (N): fz in [0, this]. The default is twice the default weight.
    pub max_lift: f64,
    /// Full strength of the wind per axis (N); the adversary's is D times it.
    pub max_wind: f64,
    /// Weight of the squared thrust away from hover in the cost.
    pub action_cost: f64,
    /// Integration step (s).
    pub dt: f64,
    /// Episode length before truncation.
    pub time_limit: usize,
    /// Initial position drawn uniformly from ±this per axis (m).
    pub init_position: f64,
    /// The episode terminates when the mass is farther than this from the origin (m).
    pub bounds: f64,
}

impl Default for HoverConfig {
    fn default() -> Self {
        HoverConfig {
            mass: 1.0,
            g: 9.81,
            drag: 0.5,
            max_side: 4.0,
            max_lift: 19.62,
            max_wind: 4.0,
            action_cost: 0.001,
            dt: 0.05,
            time_limit: 200,
            init_position: 1.0,
            bounds: 5.0,
        }
    }
}

impl HoverConfig {
    pub fn fields() -> Vec<Field> {
        let d = HoverConfig::default();
        vec![
            Field::new("mass", Kind::Float, d.mass, "mass (kg)"),
            Field::new("g", Kind::Float, d.g, "gravitational acceleration (m/s^2)"),
            Field::new("drag", Kind::Float, d.drag, "linear drag (N s/m)"),
            Field::new(
                "max_side",
                Kind::Float,
                d.max_side,
                "sideways thrust limit per axis (N)",
            ),
            Field::new("max_lift", Kind::Float, d.max_lift, "lift limit (N)"),
            Field::new(
                "max_wind",
                Kind::Float,
                d.max_wind,
                "the wind's full strength per axis (N); the adversary's is D times it",
            ),
            Field::new(
                "action_cost",
                Kind::Float,
                d.action_cost,
                "weight of the squared thrust away from hover",
            ),
            Field::new("dt", Kind::Float, d.dt, "integration step (s)"),
            Field::new(
                "time_limit",
                Kind::Int,
                d.time_limit,
                "steps before truncation",
            ),
            Field::new(
                "init_position",
                Kind::Float,
                d.init_position,
                "initial position uniform in +-this per axis (m)",
            ),
            Field::new(
                "bounds",
                Kind::Float,
                d.bounds,
                "terminated beyond this distance from the origin (m)",
            ),
        ]
    }

    pub fn from_params(p: &EnvParams) -> Result<Self, EnvError> {
        let cfg: HoverConfig = p.parse(NAME, &Self::fields(), &[])?;
        let invalid = |(name, reason): (&str, String)| EnvError::InvalidParameter {
            name: name.into(),
            reason,
        };
        if let Some(e) = checks::first_not_positive(&[
            ("mass", cfg.mass),
            ("dt", cfg.dt),
            ("max_side", cfg.max_side),
            ("max_lift", cfg.max_lift),
            ("bounds", cfg.bounds),
        ]) {
            return Err(invalid(e));
        }
        if let Some(e) = checks::first_negative(&[
            ("g", cfg.g),
            ("drag", cfg.drag),
            ("max_wind", cfg.max_wind),
            ("action_cost", cfg.action_cost),
            ("init_position", cfg.init_position),
        ]) {
            return Err(invalid(e));
        }
        if cfg.time_limit == 0 {
            return Err(invalid(("time_limit", "must be at least 1 step".into())));
        }
        Ok(cfg)
    }

    fn spec(&self) -> EnvSpec {
        EnvSpec {
            name: NAME.into(),
            obs_dim: 6,
            action_dim: 3,
            adversary_dim: 3,
            action: ActionBox {
                low: vec![-self.max_side, -self.max_side, 0.0],
                high: vec![self.max_side, self.max_side, self.max_lift],
            },
            adversary_bound: 0.0,
            time_limit: self.time_limit,
            seconds_per_step: Some(self.dt),
            state_names: names(&["x", "y", "z", "vx", "vy", "vz"]),
            action_names: names(&["thrust_x", "thrust_y", "lift"]),
            adversary_names: names(&["wind_x", "wind_y", "wind_z"]),
        }
    }
}

pub struct Hover {
    cfg: HoverConfig,
    spec: EnvSpec,
    state: [f64; 6],
    steps: usize,
    started: bool,
    done: bool,
    rng: ChaCha8Rng,
    applied_p: [f64; 3],
    applied_a: [f64; 3],
    /// An external force (an impact), added to the wind.
    external: [f64; 3],
}

impl Hover {
    pub fn new(cfg: HoverConfig) -> Self {
        Hover {
            spec: cfg.spec(),
            cfg,
            state: [0.0; 6],
            steps: 0,
            started: false,
            done: false,
            rng: ChaCha8Rng::seed_from_u64(0),
            applied_p: [0.0; 3],
            applied_a: [0.0; 3],
            external: [0.0; 3],
        }
    }

    fn start(&mut self) -> &[f64] {
        self.steps = 0;
        self.started = true;
        self.done = false;
        &self.state
    }
}

impl Env for Hover {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<&[f64], EnvError> {
        if let Some(seed) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(seed);
        }
        let r = self.cfg.init_position;
        for i in 0..3 {
            let u: f64 = self.rng.random();
            self.state[i] = r * (2.0 * u - 1.0);
        }
        self.state[3..].fill(0.0);
        Ok(self.start())
    }

    fn step(&mut self, protagonist: &[f64], adversary: &[f64]) -> Result<Step<'_>, EnvError> {
        check_step(&self.spec, protagonist, adversary, self.started, self.done)?;
        let spec = &self.spec;
        let b = spec.adversary_bound;
        for (i, &p) in protagonist.iter().enumerate() {
            self.applied_p[i] = p.clamp(spec.action.low[i], spec.action.high[i]);
            self.applied_a[i] = adversary.get(i).map_or(0.0, |a| a.clamp(-b, b));
        }
        let c = &self.cfg;
        let hover = [0.0, 0.0, c.mass * c.g];
        let mut cost = 0.0;
        for (i, h) in hover.iter().enumerate() {
            let off = self.applied_p[i] - h;
            cost += self.state[i] * self.state[i] + c.action_cost * off * off;
        }
        // Semi-implicit Euler: the velocity first, then the position with the new velocity.
        for i in 0..3 {
            let gravity = if i == 2 { -c.mass * c.g } else { 0.0 };
            let force = self.applied_p[i] + self.applied_a[i] + self.external[i] + gravity
                - c.drag * self.state[3 + i];
            self.state[3 + i] += force / c.mass * c.dt;
            self.state[i] += self.state[3 + i] * c.dt;
        }
        self.steps += 1;
        let distance = self.state[..3].iter().map(|x| x * x).sum::<f64>().sqrt();
        let terminated = distance > c.bounds;
        let truncated = !terminated && self.steps >= c.time_limit;
        self.done = terminated || truncated;
        Ok(Step {
            obs: &self.state,
            reward: -cost,
            terminated,
            truncated,
            applied_protagonist: &self.applied_p,
            applied_adversary: &self.applied_a,
        })
    }

    fn state(&self) -> Vec<f64> {
        self.state.to_vec()
    }

    fn set_state(&mut self, state: &[f64]) -> Result<&[f64], EnvError> {
        match state {
            [_, _, _, _, _, _] if state.iter().all(|v| v.is_finite()) => {
                self.state.copy_from_slice(state);
                Ok(self.start())
            }
            _ => Err(EnvError::InvalidState(format!(
                "the hovering mass's state is [x, y, z, vx, vy, vz] (six finite numbers), got {state:?}"
            ))),
        }
    }

    fn set_difficulty(&mut self, difficulty: f64) -> Result<(), EnvError> {
        check_difficulty(difficulty)?;
        self.spec.adversary_bound = difficulty * self.cfg.max_wind;
        Ok(())
    }

    fn set_external_force(&mut self, force: &[f64]) -> Result<(), EnvError> {
        super::check_action("external force", force, 3)?;
        self.external.copy_from_slice(force);
        Ok(())
    }
}

/// The hovering mass in the registry.
pub const ENTRY: EnvEntry = EnvEntry {
    name: NAME,
    description: "3-D point mass held at the origin by asymmetric thrusters (lift only upwards) against a 3-D wind",
    parameters: HoverConfig::fields,
    spec: |p| HoverConfig::from_params(p).map(|c| c.spec()),
    make: |p| Ok(Box::new(Hover::new(HoverConfig::from_params(p)?))),
    resolve: |p| HoverConfig::from_params(p).map(|c| EnvParams::of(&c)),
    card: Some(card),
    learning: None,
};

/// The hovering mass's card profile: mass, gravity and drag scaled; impulses sideways (along
/// x) of 2 and 4 × the side thrusters' limit.
fn card() -> CardProfile {
    let d = HoverConfig::default();
    let scale = |group, parameter, symbol, axis| Shift {
        group,
        parameter,
        symbol,
        axis,
        levels: Levels::Scale,
    };
    CardProfile {
        shifts: vec![
            scale("mass", "mass", "m", "m / nominal"),
            scale("gravity", "g", "g", "g / nominal"),
            scale("drag", "drag", "c", "drag / nominal"),
        ],
        impulse: Some(ImpulseProfile {
            unit: d.max_side,
            direction: vec![1.0, 0.0, 0.0],
            axis: "sideways force (N)",
            unit_label: "N",
        }),
    }
}
