//! One world: its environment, its specs as dm_env_rpc states them, and its sequence (a step's
//! actions checked before they reach the environment).

use super::fail::{fail, Fail, FAILED_PRECONDITION, INVALID_ARGUMENT};
use crate::env::params::EnvParams;
use crate::env::perturb::Perturbations;
use crate::env::{registry, Env, EnvSpec};
use crate::remote::proto::tensor::{Int64Array, Payload as TPayload};
use crate::remote::proto::tensor_spec::{value, Value};
use crate::remote::proto::*;
use crate::remote::{names, tensors, uid};
use std::collections::HashMap;
use std::sync::atomic::AtomicU64;
use std::sync::{Arc, Mutex};

/// Where a world's current sequence is.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(super) enum Sequence {
    /// The next step starts a sequence (after JoinWorld, Reset or the end of one); its actions
    /// are ignored, as dm_env_rpc specifies.
    Pending,
    Running,
    /// ResetWorld interrupted the sequence: the next step answers INTERRUPTED.
    Interrupted,
}

/// One world: an environment and the last step's values, which requested observations read.
pub(super) struct World {
    pub(super) env: Box<dyn Env>,
    pub(super) physics: EnvParams,
    pub(super) perturb: Perturbations,
    /// The observation bounds of this world's environment (see [`observation_bounds`]).
    pub(super) obs_bounds: Option<(Vec<f64>, Vec<f64>)>,
    pub(super) difficulty: f64,
    /// Seed for the next sequence's reset (Gymnasium's `reset(seed)`; `None` continues).
    pub(super) seed: Option<u64>,
    pub(super) joined: bool,
    pub(super) sequence: Sequence,
    pub(super) obs: Vec<f64>,
    pub(super) reward: f64,
    pub(super) discount: f64,
    pub(super) applied_p: Vec<f64>,
    pub(super) applied_a: Vec<f64>,
    /// Scratch for decoded actions.
    pub(super) act_p: Vec<f64>,
    pub(super) act_a: Vec<f64>,
}

/// The worlds of one server, shared by its sessions.
#[derive(Default)]
pub(super) struct Worlds {
    pub(super) map: Mutex<HashMap<String, Arc<Mutex<World>>>>,
    pub(super) next: AtomicU64,
}

/// The largest `f32` at or above `x` (a true upper bound on float32 values up to `x`).
fn f32_up(x: f64) -> f64 {
    let f = x as f32;
    if (f as f64) < x {
        f32::from_bits(f.to_bits() + 1) as f64
    } else {
        f as f64
    }
}

/// The observation bounds of a served environment, where they are known to hold (None: the
/// spec claims none). Why here: `EnvSpec` carries no observation bounds, and the dm_env_rpc
/// spec should state the true ones. Any observation noise makes them unbounded; delays only
/// repeat observations, and an impact's push is clipped to `max_speed` like any other torque.
pub(super) fn observation_bounds(
    env: &str,
    spec: &EnvSpec,
    physics: &EnvParams,
    perturb: &Perturbations,
) -> Option<(Vec<f64>, Vec<f64>)> {
    if perturb.obs_noise != 0.0 {
        return None;
    }
    let is = |names: &[&str]| {
        spec.state_names
            .iter()
            .map(String::as_str)
            .eq(names.iter().copied())
    };
    if spec.obs_dim == 3 && is(&["theta", "thetadot"]) && env.starts_with("pendulum-") {
        // [cos θ, sin θ, θ̇]: θ̇ is clipped to max_speed after a step but starts anywhere in
        // init_thetadot. The values come from the resolved parameters (every default filled in).
        let p = registry::resolve(env, physics).ok()?;
        let num = |v: &toml::Value| v.as_float().or_else(|| v.as_integer().map(|i| i as f64));
        let max_speed = num(p.get("max_speed")?)?;
        let init = p.get("init_thetadot")?.as_array()?;
        let mut s = max_speed;
        for v in init {
            s = s.max(num(v)?.abs());
        }
        // v1 observations are float32: round the bound up to one (still true for v0).
        let s = f32_up(s);
        return Some((vec![-1.0, -1.0, -s], vec![1.0, 1.0, s]));
    }
    if env == "bandit" && spec.obs_dim == 1 {
        return Some((vec![1.0], vec![1.0]));
    }
    None
}

fn int64_spec(name: &str, v: i64) -> TensorSpec {
    let val = || Value {
        payload: Some(value::Payload::Int64s(Int64Array { array: vec![v] })),
    };
    TensorSpec {
        name: name.to_string(),
        shape: vec![],
        dtype: DataType::Int64 as i32,
        min: Some(val()),
        max: Some(val()),
    }
}

fn bound(b: f64, n: usize) -> Option<(Vec<f64>, Vec<f64>)> {
    Some((vec![-b; n], vec![b; n]))
}

impl World {
    pub(super) fn specs(&self) -> ActionObservationSpecs {
        let s = self.env.spec();
        let (np, na, no) = (s.action_dim, s.adversary_dim, s.obs_dim);
        let dim = |n: usize| [n as i32];
        let actions = HashMap::from([
            // No bounds on the protagonist's request: the environment clips it (to the bound
            // `applied_protagonist` states), and in the single-actuator model the sum with the
            // adversary's torque is clipped, so a request past the bound is meaningful and
            // clipping it first would change the physics.
            (
                uid::PROTAGONIST,
                tensors::double_spec(names::PROTAGONIST, &dim(np), None),
            ),
            (
                uid::ADVERSARY,
                tensors::double_spec(names::ADVERSARY, &dim(na), bound(s.adversary_bound, na)),
            ),
        ]);
        let observations = HashMap::from([
            (
                uid::OBSERVATION,
                tensors::double_spec(names::OBSERVATION, &dim(no), self.obs_bounds.clone()),
            ),
            (uid::REWARD, tensors::double_spec(names::REWARD, &[], None)),
            (
                uid::DISCOUNT,
                tensors::double_spec(names::DISCOUNT, &[], Some((vec![0.0], vec![1.0]))),
            ),
            (
                uid::APPLIED_PROTAGONIST,
                tensors::double_spec(
                    names::APPLIED_PROTAGONIST,
                    &dim(np),
                    Some((s.action.low.clone(), s.action.high.clone())),
                ),
            ),
            // Bounded by D·max_torque in exact arithmetic, but v1's float32 rounding can pass it
            // by an ulp, so the spec claims no bound rather than a false one.
            (
                uid::APPLIED_ADVERSARY,
                tensors::double_spec(names::APPLIED_ADVERSARY, &dim(na), None),
            ),
            (
                uid::TIME_LIMIT,
                int64_spec(
                    names::TIME_LIMIT,
                    s.time_limit.min(i64::MAX as usize) as i64,
                ),
            ),
        ]);
        ActionObservationSpecs {
            actions,
            observations,
        }
    }

    pub(super) fn observation(&self, uid: u64) -> Tensor {
        match uid {
            uid::OBSERVATION => tensors::doubles(&self.obs),
            uid::REWARD => tensors::scalar(self.reward),
            uid::DISCOUNT => tensors::scalar(self.discount),
            uid::APPLIED_PROTAGONIST => tensors::doubles(&self.applied_p),
            uid::APPLIED_ADVERSARY => tensors::doubles(&self.applied_a),
            _ => Tensor {
                shape: vec![],
                payload: Some(TPayload::Int64s(Int64Array {
                    array: vec![self.env.spec().time_limit.min(i64::MAX as usize) as i64],
                })),
            },
        }
    }

    /// Starts a sequence: resets the environment with the pending seed.
    pub(super) fn start(&mut self) -> Result<(), Fail> {
        let seed = self.seed.take();
        let obs = self
            .env
            .reset(seed)
            .map_err(|e| Fail(FAILED_PRECONDITION, format!("reset failed: {e}")))?;
        self.obs.clear();
        self.obs.extend_from_slice(obs);
        self.reward = 0.0;
        self.discount = 1.0;
        let s = self.env.spec();
        self.applied_p = vec![0.0; s.action_dim];
        self.applied_a = vec![0.0; s.adversary_dim];
        self.sequence = Sequence::Running;
        Ok(())
    }

    /// Decodes and checks the actions, then steps. On error nothing has changed.
    pub(super) fn step(
        &mut self,
        actions: &HashMap<u64, Tensor>,
    ) -> Result<EnvironmentStateType, Fail> {
        let s = self.env.spec().clone();
        let mut have_p = false;
        let mut have_a = false;
        let mut uids: Vec<&u64> = actions.keys().collect();
        uids.sort();
        for &u in uids {
            let (what, n, b, out) = match u {
                uid::PROTAGONIST => {
                    have_p = true;
                    (
                        "action `protagonist`",
                        s.action_dim,
                        f64::INFINITY,
                        &mut self.act_p,
                    )
                }
                uid::ADVERSARY => {
                    have_a = true;
                    (
                        "action `adversary`",
                        s.adversary_dim,
                        s.adversary_bound,
                        &mut self.act_a,
                    )
                }
                other => return fail(INVALID_ARGUMENT, format!("unknown action uid {other}")),
            };
            let (lo, hi) = (vec![-b; n], vec![b; n]);
            tensors::read_doubles(&actions[&u], what, &[n], Some((&lo, &hi)), out)
                .map_err(|e| Fail(INVALID_ARGUMENT, e))?;
        }
        if !have_p {
            return fail(
                INVALID_ARGUMENT,
                format!(
                    "action `protagonist` (uid {}) is required",
                    uid::PROTAGONIST
                ),
            );
        }
        let adversary: &[f64] = if have_a { &self.act_a } else { &[] };
        let step = self
            .env
            .step(&self.act_p, adversary)
            .map_err(|e| Fail(INVALID_ARGUMENT, e.to_string()))?;
        self.obs.clear();
        self.obs.extend_from_slice(step.obs);
        self.reward = step.reward;
        self.discount = if step.terminated { 0.0 } else { 1.0 };
        self.applied_p.clear();
        self.applied_p.extend_from_slice(step.applied_protagonist);
        self.applied_a.clear();
        self.applied_a.extend_from_slice(step.applied_adversary);
        if step.terminated || step.truncated {
            self.sequence = Sequence::Pending;
            Ok(EnvironmentStateType::Terminated)
        } else {
            Ok(EnvironmentStateType::Running)
        }
    }
}

/// A poisoned world lock means a step panicked, which the checks are there to prevent; the
/// world's data is still consistent (a step changes nothing before it succeeds), so use it.
pub(super) fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn observation_bounds_hold_for_the_pendulums_start_states() {
        let mut p = EnvParams::new();
        p.set("max_speed", 8.1);
        let spec = registry::spec("pendulum-v1", &p).unwrap();
        let clean = Perturbations::default();
        let (_, hi) = observation_bounds("pendulum-v1", &spec, &p, &clean).unwrap();
        assert!(hi[2] >= 8.1 && (hi[2] as f32) as f64 == hi[2]);
        let mut wide = p.clone();
        wide.set(
            "init_thetadot",
            toml::Value::Array(vec![(-9.5).into(), 1.0.into()]),
        );
        let spec = registry::spec("pendulum-v1", &wide).unwrap();
        let (lo, _) = observation_bounds("pendulum-v1", &spec, &wide, &clean).unwrap();
        assert_eq!(lo, vec![-1.0, -1.0, -9.5]);
        let noisy = Perturbations {
            obs_noise: 0.1,
            ..Perturbations::default()
        };
        assert!(observation_bounds("pendulum-v1", &spec, &p, &noisy).is_none());
        let bandit = registry::spec("bandit", &EnvParams::new()).unwrap();
        assert!(observation_bounds("bandit", &bandit, &EnvParams::new(), &clean).is_some());
        assert!(observation_bounds("bandit", &bandit, &EnvParams::new(), &noisy).is_none());
    }
}
