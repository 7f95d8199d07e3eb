//! A point mass on a plane, pushed by both players: the protagonist steers it to the origin, the
//! adversary pushes it away. Observation `[x, y, vx, vy]`; each player applies a 2-D force, the
//! protagonist's clipped to ±`max_force` per axis, the adversary's to ±D·`max_force`; reward
//! `−(x² + y²) − action_cost·|F|²`; truncated after `time_limit` steps.
//!
//! Why it exists: it is the test that the environment boundary holds. It was added the
//! documented way (this file, its `mod` line and one registry line), has more than one action
//! dimension and no angle, and takes no external force, so every generic layer (training,
//! evaluation, sweeps, traces, recovery) must handle it through the spec alone.

use super::params::EnvParams;
use super::EnvEntry;
use super::{check_difficulty, check_step, names, ActionBox, Env, EnvError, EnvSpec, Step};
use crate::checks;
use crate::fields::{Field, Kind};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

const NAME: &str = "point-mass";

/// The point mass's parameters (`[physics]` when `env = "point-mass"`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PointMassConfig {
    /// Mass (kg).
    pub mass: f64,
    /// Integration step (s).
    pub dt: f64,
    /// Per-axis force limit of the protagonist (N); the adversary's is D times it.
    pub max_force: f64,
    /// Weight of the protagonist's squared force in the cost.
    pub action_cost: f64,
    /// Episode length before truncation.
    pub time_limit: usize,
    /// Initial x and y drawn uniformly from ±this (m).
    pub init_position: f64,
}

impl Default for PointMassConfig {
    fn default() -> Self {
        PointMassConfig {
            mass: 1.0,
            dt: 0.05,
            max_force: 1.0,
            action_cost: 0.01,
            time_limit: 200,
            init_position: 1.0,
        }
    }
}

impl PointMassConfig {
    pub fn fields() -> Vec<Field> {
        let d = PointMassConfig::default();
        vec![
            Field::new("mass", Kind::Float, d.mass, "mass of the point (kg)"),
            Field::new("dt", Kind::Float, d.dt, "integration step (s)"),
            Field::new(
                "max_force",
                Kind::Float,
                d.max_force,
                "per-axis force limit of the protagonist (N)",
            ),
            Field::new(
                "action_cost",
                Kind::Float,
                d.action_cost,
                "weight of the squared force in the cost",
            ),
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
                "initial x, y uniform in +-this (m)",
            ),
        ]
    }

    pub fn from_params(p: &EnvParams) -> Result<Self, EnvError> {
        let cfg: PointMassConfig = p.parse(NAME, &Self::fields(), &[])?;
        let invalid = |(name, reason): (&str, String)| EnvError::InvalidParameter {
            name: name.into(),
            reason,
        };
        if let Some(e) = checks::first_not_positive(&[
            ("mass", cfg.mass),
            ("dt", cfg.dt),
            ("max_force", cfg.max_force),
        ]) {
            return Err(invalid(e));
        }
        if let Some(e) = checks::first_negative(&[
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
            obs_dim: 4,
            action_dim: 2,
            adversary_dim: 2,
            action: ActionBox::symmetric(self.max_force, 2),
            adversary_bound: 0.0,
            time_limit: self.time_limit,
            seconds_per_step: Some(self.dt),
            state_names: names(&["x", "y", "vx", "vy"]),
            action_names: names(&["force_x", "force_y"]),
            adversary_names: names(&["force_x", "force_y"]),
        }
    }
}

pub struct PointMass {
    cfg: PointMassConfig,
    spec: EnvSpec,
    state: [f64; 4],
    steps: usize,
    started: bool,
    done: bool,
    rng: ChaCha8Rng,
    applied_p: [f64; 2],
    applied_a: [f64; 2],
}

impl PointMass {
    pub fn new(cfg: PointMassConfig) -> Self {
        PointMass {
            spec: cfg.spec(),
            cfg,
            state: [0.0; 4],
            steps: 0,
            started: false,
            done: false,
            rng: ChaCha8Rng::seed_from_u64(0),
            applied_p: [0.0; 2],
            applied_a: [0.0; 2],
        }
    }

    fn start(&mut self) -> &[f64] {
        self.steps = 0;
        self.started = true;
        self.done = false;
        &self.state
    }
}

impl Env for PointMass {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<&[f64], EnvError> {
        if let Some(seed) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(seed);
        }
        let r = self.cfg.init_position;
        for i in 0..2 {
            let u: f64 = self.rng.random();
            self.state[i] = r * (2.0 * u - 1.0);
        }
        self.state[2] = 0.0;
        self.state[3] = 0.0;
        Ok(self.start())
    }

    fn step(&mut self, protagonist: &[f64], adversary: &[f64]) -> Result<Step<'_>, EnvError> {
        check_step(&self.spec, protagonist, adversary, self.started, self.done)?;
        let (bp, ba) = (self.cfg.max_force, self.spec.adversary_bound);
        for (i, p) in protagonist.iter().enumerate() {
            self.applied_p[i] = p.clamp(-bp, bp);
            self.applied_a[i] = adversary.get(i).map_or(0.0, |a| a.clamp(-ba, ba));
        }
        let [x, y, vx, vy] = self.state;
        let cost = x * x
            + y * y
            + self.cfg.action_cost
                * (self.applied_p[0] * self.applied_p[0] + self.applied_p[1] * self.applied_p[1]);
        let dt = self.cfg.dt;
        let ax = (self.applied_p[0] + self.applied_a[0]) / self.cfg.mass;
        let ay = (self.applied_p[1] + self.applied_a[1]) / self.cfg.mass;
        // Semi-implicit Euler: the velocity first, then the position with the new velocity.
        let (vx, vy) = (vx + ax * dt, vy + ay * dt);
        self.state = [x + vx * dt, y + vy * dt, vx, vy];
        self.steps += 1;
        let truncated = self.steps >= self.cfg.time_limit;
        self.done = truncated;
        Ok(Step {
            obs: &self.state,
            reward: -cost,
            terminated: false,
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
            [_, _, _, _] if state.iter().all(|v| v.is_finite()) => {
                self.state.copy_from_slice(state);
                Ok(self.start())
            }
            _ => Err(EnvError::InvalidState(format!(
                "the point mass's state is [x, y, vx, vy] (four finite numbers), got {state:?}"
            ))),
        }
    }

    fn set_difficulty(&mut self, difficulty: f64) -> Result<(), EnvError> {
        check_difficulty(difficulty)?;
        self.spec.adversary_bound = difficulty * self.cfg.max_force;
        Ok(())
    }
}

/// The point mass in the registry.
pub const ENTRY: EnvEntry = EnvEntry {
    name: NAME,
    description: "2-D point mass pushed to the origin, the adversary pushing it away (a test of the environment boundary)",
    parameters: PointMassConfig::fields,
    spec: |p| PointMassConfig::from_params(p).map(|c| c.spec()),
    make: |p| Ok(Box::new(PointMass::new(PointMassConfig::from_params(p)?))),
    resolve: |p| PointMassConfig::from_params(p).map(|c| EnvParams::of(&c)),
    card: None,
    learning: None,
};
