//! One MuJoCo task as data ([`Task`]) and the environment that plays it ([`Mujoco`]).

use super::ffi::{self, Sim};
use super::{Body, Kind, MassParam, Push};
use crate::env::params::EnvParams;
use crate::env::profile::{CardProfile, ImpulseProfile, Levels, Shift};
use crate::env::{
    check_difficulty, check_step, invalid_parameter, ActionBox, Env, EnvError, EnvSpec, Step,
};
use crate::fields::{Field, Kind as FieldKind};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// Every v5 task is truncated at 1000 steps (`max_episode_steps`).
const TIME_LIMIT: usize = 1000;
/// The adversary's full strength per axis (N) at difficulty 1: RARL's `adv_max_force`
/// (lerrel/gym-adv), which its experiments scaled down per task; D scales it here.
const MAX_FORCE: f64 = 5.0;

/// A MuJoCo task: Gymnasium's definition plus what the two-player game and the card add.
#[derive(Debug)]
pub struct Task {
    /// Gymnasium's id, e.g. `Hopper-v5`.
    pub name: &'static str,
    pub description: &'static str,
    /// The model file in Gymnasium's `envs/mujoco/assets/`.
    pub xml: &'static str,
    pub frame_skip: usize,
    pub kind: Kind,
    /// Gymnasium's `reset_noise_scale`.
    pub reset_noise: f64,
    /// Bodies whose masses are parameters (the first is the card's mass shift).
    pub masses: &'static [MassParam],
    /// The floor's sliding friction in the model (`geom_friction[0, 0]`, as RRLS sets it);
    /// `None` where nothing touches the floor (InvertedPendulum).
    pub friction: Option<f64>,
    /// The bodies the adversary pushes, two axes each.
    pub pushes: &'static [Push],
    /// The learners' defaults in this task's return units.
    pub learning: crate::env::LearningDefaults,
    /// RRLS's uncertainty set: (parameter, low, high).
    pub uncertainty: &'static [(&'static str, f64, f64)],
}

/// Sizes of each task's model (checked against the loaded model when one is made).
struct Shape {
    nq: usize,
    nv: usize,
    nu: usize,
    obs: usize,
    ctrl: f64,
    /// The model's `opt.timestep` (checked against the loaded model).
    timestep: f64,
}

/// The generic parameters, after the masses.
const GENERIC: [&str; 5] = [
    "damping_scale",
    "gear_scale",
    "g",
    "max_push",
    "reset_noise_scale",
];

impl Task {
    fn shape(&self) -> Shape {
        let s = |nq, nv, nu, obs, ctrl, timestep| Shape {
            nq,
            nv,
            nu,
            obs,
            ctrl,
            timestep,
        };
        match self.kind {
            Kind::InvertedPendulum => s(2, 2, 1, 4, 3.0, 0.02),
            Kind::HalfCheetah => s(9, 9, 6, 17, 1.0, 0.01),
            Kind::Hopper => s(6, 6, 3, 11, 1.0, 0.002),
            Kind::Walker2d => s(9, 9, 6, 17, 1.0, 0.002),
            Kind::Ant => s(15, 14, 8, 105, 1.0, 0.01),
        }
    }

    /// The parameter table (`[physics]`): the masses, then the generic ones, then the
    /// episode length.
    pub fn fields(&self) -> Vec<Field> {
        let mut f: Vec<Field> = self
            .masses
            .iter()
            .map(|m| {
                Field::new(
                    m.param,
                    FieldKind::Float,
                    m.nominal,
                    "mass of this body (kg)",
                )
            })
            .collect();
        if let Some(friction) = self.friction {
            f.push(Field::new(
                "floor_friction",
                FieldKind::Float,
                friction,
                "the floor's sliding friction (geom_friction[0, 0], as RRLS sets it; a contact takes the larger of its two geoms' frictions)",
            ));
            f.push(Field::new(
                "friction_scale",
                FieldKind::Float,
                1.0,
                "every geom's sliding friction times this (after `friction`)",
            ));
        }
        let generic: [(f64, &'static str); 5] = [
            (1.0, "every joint's damping times this"),
            (1.0, "every actuator's gear times this (motor strength)"),
            (9.81, "gravitational acceleration (m/s^2), along -z"),
            (
                MAX_FORCE,
                "the adversary's full push per axis (N); its bound is D times this",
            ),
            (
                self.reset_noise,
                "the reset noise scale (Gymnasium's reset_noise_scale)",
            ),
        ];
        for (name, (default, help)) in GENERIC.iter().zip(generic) {
            f.push(Field::new(name, FieldKind::Float, default, help));
        }
        f.push(Field::new(
            "time_limit",
            FieldKind::Int,
            TIME_LIMIT,
            "steps before truncation",
        ));
        f
    }

    /// The parameters' values in [`Task::fields`] order, checked.
    fn values(&self, p: &EnvParams) -> Result<Vec<f64>, EnvError> {
        let fields = self.fields();
        p.parse::<toml::Table>(self.name, &fields, &[])?;
        let mut out = vec![];
        for f in &fields {
            let v = match p.get(f.name) {
                None => f.default.parse::<f64>().unwrap_or(0.0),
                Some(toml::Value::Float(v)) => *v,
                Some(toml::Value::Integer(v)) => *v as f64,
                Some(other) => {
                    return Err(invalid_parameter(
                        f.name,
                        format!("{}: must be a number, got {other}", self.name),
                    ))
                }
            };
            out.push(v);
        }
        let n = self.masses.len();
        for (i, &v) in out.iter().enumerate() {
            let name = fields[i].name;
            if name == "time_limit" {
                continue;
            }
            let positive = i < n || name == "gear_scale";
            if !(v.is_finite() && if positive { v > 0.0 } else { v >= 0.0 }) {
                let need = if positive {
                    "a finite number > 0"
                } else {
                    "a finite number >= 0"
                };
                return Err(invalid_parameter(
                    name,
                    format!("{}: must be {need}, got {}", self.name, short(v)),
                ));
            }
        }
        let limit = out[out.len() - 1];
        if !(1.0..=1e9).contains(&limit) || limit.fract() != 0.0 {
            return Err(invalid_parameter(
                "time_limit",
                format!(
                    "must be a whole number of steps from 1 to 1e9, got {}",
                    short(limit)
                ),
            ));
        }
        Ok(out)
    }

    fn spec_of(&self, time_limit: usize) -> EnvSpec {
        let sh = self.shape();
        let mut state_names: Vec<String> = (0..sh.nq).map(|i| format!("qpos{i}")).collect();
        state_names.extend((0..sh.nv).map(|i| format!("qvel{i}")));
        let axis = ["x", "y", "z"];
        let adversary_names = self
            .pushes
            .iter()
            .flat_map(|p| {
                p.axes
                    .iter()
                    .map(move |&a| format!("{}_{}", p.label, axis[a]))
            })
            .collect();
        EnvSpec {
            name: self.name.into(),
            obs_dim: sh.obs,
            action_dim: sh.nu,
            adversary_dim: 2 * self.pushes.len(),
            action: ActionBox::symmetric(sh.ctrl, sh.nu),
            adversary_bound: 0.0,
            time_limit,
            // Gymnasium's `dt`: the physics step times the frame skip.
            seconds_per_step: Some(sh.timestep * self.frame_skip as f64),
            state_names,
            action_names: (0..sh.nu).map(|i| format!("motor{i}")).collect(),
            adversary_names,
        }
    }

    /// The spec; also checks that MuJoCo and the model file are there, so that a run
    /// without them stops before it starts.
    pub fn spec(&self, p: &EnvParams) -> Result<EnvSpec, EnvError> {
        let v = self.values(p)?;
        ffi::check_model(&ffi::assets_dir().join(self.xml))?;
        Ok(self.spec_of(v[v.len() - 1] as usize))
    }

    pub fn resolve(&self, p: &EnvParams) -> Result<EnvParams, EnvError> {
        let v = self.values(p)?;
        let mut out = EnvParams::new();
        for (f, x) in self.fields().iter().zip(&v) {
            if f.name == "time_limit" {
                out.set(f.name, *x as i64);
            } else {
                out.set(f.name, *x);
            }
        }
        Ok(out)
    }

    /// The card's profile: the first mass, every geom's friction (or, with no contacts, the second
    /// mass) and gravity scaled (half to twice); pushes on the first pushed body along its first axis, 2 and 4 × the
    /// adversary's full strength.
    pub fn card(&self) -> CardProfile {
        let scale = |group, parameter, symbol, axis| Shift {
            group,
            parameter,
            symbol,
            axis,
            levels: Levels::Scale,
        };
        let mut direction = vec![0.0; 2 * self.pushes.len()];
        direction[0] = 1.0;
        CardProfile {
            shifts: vec![
                scale("mass", self.masses[0].param, "m", "mass / nominal"),
                match self.friction {
                    Some(_) => scale("friction", "friction_scale", "mu", "friction / nominal"),
                    None => scale("mass 2", self.masses[1].param, "m2", "mass / nominal"),
                },
                scale("gravity", "g", "g", "g / nominal"),
            ],
            impulse: Some(ImpulseProfile {
                unit: MAX_FORCE,
                direction,
                axis: "push (N)",
                unit_label: "N",
            }),
        }
    }
}

/// A number as an error shows it: `1e308`, not 309 digits.
fn short(v: f64) -> String {
    if v.abs() >= 1e9 {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// A MuJoCo task being played.
pub struct Mujoco {
    task: &'static Task,
    spec: EnvSpec,
    sim: Sim,
    /// Body ids of the pushes and of the mass parameters.
    push_bodies: Vec<usize>,
    max_push: f64,
    reset_noise: f64,
    obs: Vec<f64>,
    rng: ChaCha8Rng,
    steps: usize,
    started: bool,
    done: bool,
    applied_p: Vec<f64>,
    applied_a: Vec<f64>,
    external: Vec<f64>,
}

fn body_id(sim: &Sim, task: &Task, body: Body) -> Result<usize, EnvError> {
    match body {
        Body::Named(name) => sim
            .body_id(name)
            .ok_or_else(|| EnvError::Mujoco(format!("{}'s model has no body `{name}`", task.name))),
        Body::Index(i) if i < sim.sizes.nbody => Ok(i),
        Body::Index(i) => Err(EnvError::Mujoco(format!(
            "{}'s model has no body {i}",
            task.name
        ))),
    }
}

impl Mujoco {
    pub fn new(task: &'static Task, p: &EnvParams) -> Result<Self, EnvError> {
        let v = task.values(p)?;
        let mut sim = Sim::load(&ffi::assets_dir().join(task.xml))?;
        let sh = task.shape();
        let z = sim.sizes;
        if (z.nq, z.nv, z.nu) != (sh.nq, sh.nv, sh.nu) || sim.timestep() != sh.timestep {
            return Err(EnvError::Mujoco(format!(
                "{} is not the model {} expects: nq, nv, nu, timestep = {}, {}, {}, {} (expected \
                 {}, {}, {}, {})",
                task.xml,
                task.name,
                z.nq,
                z.nv,
                z.nu,
                sim.timestep(),
                sh.nq,
                sh.nv,
                sh.nu,
                sh.timestep
            )));
        }
        let n = task.masses.len();
        for (m, &mass) in task.masses.iter().zip(&v) {
            let id = body_id(&sim, task, m.body)?;
            sim.body_mass_mut()[id] = mass;
        }
        let mut g = &v[n..];
        if task.friction.is_some() {
            let (floor, scale) = (g[0], g[1]);
            let friction = sim.geom_friction_mut();
            friction[0] = floor;
            for sliding in friction.iter_mut().step_by(3) {
                *sliding *= scale;
            }
            g = &g[2..];
        }
        let (damping, gear, gravity, max_push, noise) = (g[0], g[1], g[2], g[3], g[4]);
        for d in sim.dof_damping_mut() {
            *d *= damping;
        }
        for x in sim.actuator_gear_mut() {
            *x *= gear;
        }
        sim.gravity_mut()[2] = -gravity;
        if v[..n].iter().zip(task.masses).any(|(v, m)| *v != m.nominal) {
            // Masses enter quantities MuJoCo precomputes at compile time.
            sim.set_const();
        }
        let push_bodies = task
            .pushes
            .iter()
            .map(|p| body_id(&sim, task, p.body))
            .collect::<Result<_, _>>()?;
        let spec = task.spec_of(v[v.len() - 1] as usize);
        Ok(Mujoco {
            obs: vec![0.0; spec.obs_dim],
            applied_p: vec![0.0; spec.action_dim],
            applied_a: vec![0.0; spec.adversary_dim],
            external: vec![0.0; spec.adversary_dim],
            task,
            spec,
            sim,
            push_bodies,
            max_push,
            reset_noise: noise,
            rng: ChaCha8Rng::seed_from_u64(0),
            steps: 0,
            started: false,
            done: false,
        })
    }

    /// MuJoCo warned while stepping: an unstable simulation (which MuJoCo resets to the
    /// model's start, so the episode would go on from a pose it never reached), or a full
    /// contact buffer. Gymnasium carries on silently; here it is an error naming the step, so a
    /// diverged world never scores as a healthy one.
    fn unstable(&mut self) -> EnvError {
        let text = ffi::take_warnings()
            .into_iter()
            .next()
            .unwrap_or_else(|| "a warning".into());
        self.done = true;
        EnvError::Mujoco(format!(
            "{} became unstable at step {}: {} (check the physics parameters, forces and \
             actions)",
            self.task.name,
            self.steps + 1,
            text.replace('\n', " ").trim_end_matches('.')
        ))
    }

    /// The observation of the current state (Gymnasium's `_get_obs`).
    fn observe(&mut self) {
        let (qpos, qvel) = (self.sim.qpos(), self.sim.qvel());
        let o = &mut self.obs;
        o.clear();
        match self.task.kind {
            Kind::InvertedPendulum => {
                o.extend_from_slice(qpos);
                o.extend_from_slice(qvel);
            }
            Kind::HalfCheetah => {
                o.extend_from_slice(&qpos[1..]);
                o.extend_from_slice(qvel);
            }
            Kind::Hopper | Kind::Walker2d => {
                o.extend_from_slice(&qpos[1..]);
                o.extend(qvel.iter().map(|v| v.clamp(-10.0, 10.0)));
            }
            Kind::Ant => {
                o.extend_from_slice(&qpos[2..]);
                o.extend_from_slice(qvel);
                o.extend(self.sim.cfrc_ext()[6..].iter().map(|f| f.clamp(-1.0, 1.0)));
            }
        }
    }

    /// Gymnasium's `is_healthy` for the tasks that have one.
    fn healthy(&self) -> bool {
        let (qpos, qvel) = (self.sim.qpos(), self.sim.qvel());
        match self.task.kind {
            Kind::Hopper => {
                let state = qpos.iter().chain(qvel).skip(2);
                let (z, angle) = (qpos[1], qpos[2]);
                let mut state = state;
                state.all(|&s| -100.0 < s && s < 100.0)
                    && 0.7 < z
                    && z < f64::INFINITY
                    && -0.2 < angle
                    && angle < 0.2
            }
            Kind::Walker2d => {
                let (z, angle) = (qpos[1], qpos[2]);
                0.8 < z && z < 2.0 && -1.0 < angle && angle < 1.0
            }
            Kind::Ant => {
                qpos.iter().chain(qvel).all(|s| s.is_finite()) && 0.2 <= qpos[2] && qpos[2] <= 1.0
            }
            Kind::InvertedPendulum | Kind::HalfCheetah => true,
        }
    }

    /// The forward position the reward differentiates: `qpos[0]`, or Ant's torso `xpos[:2]`.
    fn position(&self) -> [f64; 2] {
        match self.task.kind {
            Kind::Ant => {
                let x = self.sim.xpos();
                [x[3], x[4]]
            }
            _ => [self.sim.qpos()[0], 0.0],
        }
    }

    fn start(&mut self) -> &[f64] {
        self.sim.forward();
        self.observe();
        self.steps = 0;
        self.started = true;
        self.done = false;
        &self.obs
    }

    /// Sets `qpos`, `qvel` after `mj_resetData` (Gymnasium's `reset` then `set_state`).
    fn place(&mut self, qpos: &[f64], qvel: &[f64]) -> &[f64] {
        self.sim.reset();
        self.sim.qpos_mut().copy_from_slice(qpos);
        self.sim.qvel_mut().copy_from_slice(qvel);
        self.start()
    }
}

impl Env for Mujoco {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<&[f64], EnvError> {
        if let Some(seed) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(seed);
        }
        let s = self.reset_noise;
        let mut qpos = self.sim.qpos0().to_vec();
        for q in &mut qpos {
            *q += s * (2.0 * self.rng.random::<f64>() - 1.0);
        }
        let normal = matches!(self.task.kind, Kind::HalfCheetah | Kind::Ant);
        let qvel: Vec<f64> = (0..self.sim.sizes.nv)
            .map(|_| {
                if normal {
                    s * self.rng.sample::<f64, _>(StandardNormal)
                } else {
                    s * (2.0 * self.rng.random::<f64>() - 1.0)
                }
            })
            .collect();
        Ok(self.place(&qpos, &qvel))
    }

    fn step(&mut self, protagonist: &[f64], adversary: &[f64]) -> Result<Step<'_>, EnvError> {
        check_step(&self.spec, protagonist, adversary, self.started, self.done)?;
        let b = self.spec.adversary_bound;
        let bound = self.spec.action.high[0];
        for (i, &a) in protagonist.iter().enumerate() {
            self.applied_p[i] = a.clamp(-bound, bound);
        }
        // The motors get the action as given (MuJoCo's ctrlrange clamps it), as in Gymnasium.
        self.sim.ctrl_mut().copy_from_slice(protagonist);
        let xfrc = self.sim.xfrc_applied_mut();
        for (k, (push, &body)) in self.task.pushes.iter().zip(&self.push_bodies).enumerate() {
            for (j, &axis) in push.axes.iter().enumerate() {
                let i = 2 * k + j;
                self.applied_a[i] = adversary.get(i).map_or(0.0, |a| a.clamp(-b, b));
                xfrc[6 * body + axis] = self.applied_a[i] + self.external[i];
            }
        }
        let before = self.position();
        let warned = self.sim.warning_count();
        self.sim.step(self.task.frame_skip);
        if self.sim.warning_count() > warned {
            return Err(self.unstable());
        }
        let after = self.position();
        let dt = self.sim.timestep() * self.task.frame_skip as f64;
        let velocity = (after[0] - before[0]) / dt;
        self.observe();
        let ctrl = protagonist.iter().map(|a| a * a).sum::<f64>();
        let healthy = self.healthy();
        let (reward, terminated) = match self.task.kind {
            Kind::InvertedPendulum => {
                let t = !self.obs.iter().all(|v| v.is_finite()) || self.obs[1].abs() > 0.2;
                (if t { 0.0 } else { 1.0 }, t)
            }
            Kind::HalfCheetah => (velocity - 0.1 * ctrl, false),
            Kind::Hopper | Kind::Walker2d => (
                velocity + if healthy { 1.0 } else { 0.0 } - 1e-3 * ctrl,
                !healthy,
            ),
            Kind::Ant => {
                let contact = self
                    .sim
                    .cfrc_ext()
                    .iter()
                    .map(|f| f.clamp(-1.0, 1.0).powi(2))
                    .sum::<f64>();
                let rewards = velocity + if healthy { 1.0 } else { 0.0 };
                (rewards - (0.5 * ctrl + 5e-4 * contact), !healthy)
            }
        };
        self.steps += 1;
        if let Err(e) = crate::env::check_outcome(self.task.name, &self.obs, reward, self.steps) {
            self.done = true;
            let text = match e {
                EnvError::InvalidState(text) => text,
                other => other.to_string(),
            };
            return Err(EnvError::Mujoco(format!(
                "{text} (check the physics parameters, forces and actions)"
            )));
        }
        let truncated = !terminated && self.steps >= self.spec.time_limit;
        self.done = terminated || truncated;
        Ok(Step {
            obs: &self.obs,
            reward,
            terminated,
            truncated,
            applied_protagonist: &self.applied_p,
            applied_adversary: &self.applied_a,
        })
    }

    fn state(&self) -> Vec<f64> {
        self.sim
            .qpos()
            .iter()
            .chain(self.sim.qvel())
            .copied()
            .collect()
    }

    fn set_state(&mut self, state: &[f64]) -> Result<&[f64], EnvError> {
        let (nq, nv) = (self.sim.sizes.nq, self.sim.sizes.nv);
        if state.len() != nq + nv || !state.iter().all(|v| v.is_finite()) {
            return Err(EnvError::InvalidState(format!(
                "{}'s state is qpos ({nq}) then qvel ({nv}): {} finite numbers, got {}",
                self.task.name,
                nq + nv,
                state.len()
            )));
        }
        let (qpos, qvel) = state.split_at(nq);
        Ok(self.place(qpos, qvel))
    }

    fn set_difficulty(&mut self, difficulty: f64) -> Result<(), EnvError> {
        check_difficulty(difficulty)?;
        self.spec.adversary_bound = difficulty * self.max_push;
        Ok(())
    }

    fn set_external_force(&mut self, force: &[f64]) -> Result<(), EnvError> {
        crate::env::check_action("external force", force, self.spec.adversary_dim)?;
        self.external.copy_from_slice(force);
        Ok(())
    }
}

/// MuJoCo's own rate for `task`'s model on this thread, as the reference measures it:
/// physics only (`ctrl` random in the box, `mj_step` × frame skip, no resets, no observation),
/// env steps per second over `steps` env steps.
pub fn physics_rate(task: &'static Task, steps: usize, seed: u64) -> Result<f64, EnvError> {
    let mut sim = Sim::load(&ffi::assets_dir().join(task.xml))?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let bound = task.shape().ctrl;
    sim.reset();
    let started = std::time::Instant::now();
    for _ in 0..steps {
        for c in sim.ctrl_mut() {
            *c = bound * (2.0 * rng.random::<f64>() - 1.0);
        }
        for _ in 0..task.frame_skip {
            sim.step_once();
        }
    }
    Ok(steps as f64 / started.elapsed().as_secs_f64())
}
