//! The robustness card's reference: a privileged controller that knows each world's true
//! physics and reads its true state, planned by finite-horizon dynamic programming over a grid
//! of the pendulum's (θ, θ̇). Its return in a condition says what is achievable there.
//!
//! Why an oracle: a policy's worst return over a battery is dominated by the worlds nobody can
//! solve (twice the gravity with the same motor: every policy, trained or not, hangs near the
//! bottom at about −1260), so "worst case" then measures the battery, not the policy. The gap
//! to the oracle — its return minus the policy's, condition by condition — measures how much
//! of what was achievable the policy lost, and its largest value is the card's worst case
//! (card v2). The oracle does not depend on any method, so it is the same yardstick for all.
//!
//! What it knows and what it doesn't: the condition's physical parameters (mass, length,
//! gravity, damping, friction) and the exact state; not the perturbations between its command
//! and the world (actuator gain, action delay, disturbances, impulses), which act on it as on
//! any policy. With noise or delay on the observation it still reads the true state, so there
//! its gap includes what the policy lost to sensing.
//!
//! The plan: the environment itself is the model (`set_state` + `step`, so every physical
//! detail of the registered environment is the oracle's too, with nothing re-implemented);
//! values are interpolated bilinearly between grid points, θ periodic, θ̇ clamped to the
//! speed limit; at play time it looks one step ahead with the exact model over the action grid.
//! Written by hand: a 2-D grid value iteration is a few dozen lines, and no crate does
//! "DP over a simulator with interpolation" for this job.

use crate::env::params::EnvParams;
use crate::env::perturb::Perturbations;
use crate::env::Env;
use crate::policy::{Actor, Controller, StoredAgent};
use crate::world;
use anyhow::{bail, Context, Result};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;
use std::sync::Arc;

/// Grid points of θ over one turn (periodic).
pub const THETA_POINTS: usize = 121;
/// Grid points of θ̇ over [−max speed, max speed].
pub const SPEED_POINTS: usize = 101;
/// Torques tried per step, evenly over [−max torque, max torque].
pub const TORQUE_POINTS: usize = 11;
/// Adversary torques tried per step in the game, evenly over [−D·max torque, D·max torque].
pub const PUSH_POINTS: usize = 5;

/// A plan: `values[k]` is the planned return with k steps to go at each grid point. Shared
/// (read-only) between the players of one plan.
pub type PlanValues = Arc<Vec<Vec<f32>>>;

/// A one-step transition from a grid point under one torque.
#[derive(Clone, Copy)]
struct Transition {
    reward: f32,
    /// Flat indices of the four neighbours of the next state and their weights.
    corners: [u32; 4],
    weights: [f32; 4],
}

/// Who chooses the protagonist's torque in a plan.
pub enum Protagonist<'a> {
    /// The planner: the best torque of [`TORQUE_POINTS`] (the oracle).
    Planned,
    /// A trained policy (deterministic: its mean action), read at every grid point: the plan
    /// is then the adversary's best response to it. A policy that reads stacked observations
    /// is read with the grid point's observation repeated (as if it had been there a while);
    /// that approximates only the plan, the attack it drives plays the policy as it is.
    Fixed(&'a mut Actor),
}

/// The planned oracle of one world: one player (no adversary), or the two-player game at a
/// difficulty D, where the protagonist maximises and the adversary's torque in ±D·max_torque
/// minimises the return.
///
/// In the game the adversary moves second each step: it knows the protagonist's torque. For
/// a deterministic policy that is no extra power (its torque is a function of the state the
/// adversary sees), so the game's max-min value is the best return any controller can
/// guarantee against the worst push, and [`Oracle::worst_push`] is the exact best response
/// (up to the grid) a learned attacker can only approach.
pub struct Oracle {
    model: Box<dyn Env>,
    max_speed: f64,
    torques: Vec<f64>,
    /// The adversary's torques; `[0.0]` without an adversary.
    pushes: Vec<f64>,
    /// `values[k]`: the best return with k steps to go, on the grid.
    values: PlanValues,
    step: usize,
}

fn wrap(theta: f64) -> f64 {
    (theta + PI).rem_euclid(2.0 * PI) - PI
}

impl Oracle {
    /// Whether the oracle can plan `env`: a local, registered pendulum (state `[θ, θ̇]`, one
    /// torque, a speed limit). Remote and external environments are never built here.
    pub fn can_plan(env: &str, physics: &EnvParams) -> bool {
        if world::entry(env).is_err() {
            return false;
        }
        let has_speed = world::resolve(env, physics)
            .ok()
            .and_then(|p| p.get("max_speed").and_then(|v| v.as_float()))
            .is_some();
        has_speed
            && world::make(env, physics, &Perturbations::default(), 0.0)
                .is_ok_and(|m| m.state().len() == 2 && m.spec().action_dim == 1)
    }

    /// Plans the oracle of `env` with parameters `physics` (changes to its defaults) for
    /// episodes of the environment's time limit. Environments whose state is not a pendulum's
    /// `[θ, θ̇]` are refused.
    pub fn plan(env: &str, physics: &EnvParams) -> Result<Oracle> {
        Self::plan_game(env, physics, 0.0, Protagonist::Planned)
    }

    /// Plans the game of `env` at difficulty `difficulty` (0: no adversary, the one-player
    /// oracle). With [`Protagonist::Planned`] the values are the game's max-min; with
    /// [`Protagonist::Fixed`] they are the fixed controller's returns under the adversary's
    /// best response (the controller must read a pendulum's own observation, no history).
    pub fn plan_game(
        env: &str,
        physics: &EnvParams,
        difficulty: f64,
        mut protagonist: Protagonist<'_>,
    ) -> Result<Oracle> {
        let mut oracle = Self::unplanned(env, physics, difficulty)?;
        if let Protagonist::Fixed(policy) = &protagonist {
            let spec = oracle.model.spec();
            let history = policy.agent.obs_history.max(1);
            if policy.obs_dim() != spec.obs_dim * history || policy.action_dim() != spec.action_dim
            {
                bail!(
                    "the policy reads {} observations and writes {} actions, but {env} has {} (× {history} stacked) and {}",
                    policy.obs_dim(),
                    policy.action_dim(),
                    spec.obs_dim,
                    spec.action_dim
                );
            }
        }
        let horizon = oracle.model.spec().time_limit;
        let (per_state, table) = oracle.transitions(&mut protagonist)?;
        let n_push = oracle.pushes.len();
        let states = THETA_POINTS * SPEED_POINTS;
        let mut plan: Vec<Vec<f32>> = Vec::with_capacity(horizon + 1);
        plan.push(vec![0.0; states]);
        for _ in 0..horizon {
            let next = plan.last().expect("at least the terminal values");
            let values: Vec<f32> = table
                .chunks_exact(per_state * n_push)
                .map(|per_torque| {
                    per_torque
                        .chunks_exact(n_push)
                        .map(|per_push| {
                            per_push
                                .iter()
                                .map(|t| t.reward + interpolate(next, &t.corners, &t.weights))
                                .fold(f32::INFINITY, f32::min)
                        })
                        .fold(f32::NEG_INFINITY, f32::max)
                })
                .collect();
            plan.push(values);
        }
        oracle.values = Arc::new(plan);
        Ok(oracle)
    }

    /// The planned best response to the trained policy `agent` at `difficulty`: the
    /// adversary's plan against the policy's mean action ([`Protagonist::Fixed`]).
    pub fn plan_against(
        env: &str,
        physics: &EnvParams,
        difficulty: f64,
        agent: StoredAgent,
    ) -> Result<Oracle> {
        let mut policy = Actor::new(agent);
        Self::plan_game(env, physics, difficulty, Protagonist::Fixed(&mut policy))
    }

    /// Another player of the plan `values` (from [`Oracle::values`] of a plan of the same
    /// `env`, `physics` and `difficulty`), with its own model and clock: one plan, shared by
    /// the workers that play it.
    pub fn with_values(
        env: &str,
        physics: &EnvParams,
        difficulty: f64,
        values: PlanValues,
    ) -> Result<Oracle> {
        let mut oracle = Self::unplanned(env, physics, difficulty)?;
        let horizon = oracle.model.spec().time_limit;
        if values.len() != horizon + 1 || values[0].len() != THETA_POINTS * SPEED_POINTS {
            bail!("a plan of another environment or horizon than {env}'s");
        }
        oracle.values = values;
        Ok(oracle)
    }

    /// The plan's values, to share with [`Oracle::with_values`].
    pub fn values(&self) -> PlanValues {
        Arc::clone(&self.values)
    }

    /// The oracle of `env` before planning: its model, grids and no values yet.
    fn unplanned(env: &str, physics: &EnvParams, difficulty: f64) -> Result<Oracle> {
        let model = world::make(env, physics, &Perturbations::default(), difficulty)?;
        let resolved = world::resolve(env, physics)?;
        let max_speed = resolved
            .get("max_speed")
            .and_then(|v| v.as_float())
            .with_context(|| format!("the oracle plans pendulums; {env} has no max_speed"))?;
        let spec = model.spec().clone();
        if model.state().len() != 2 || spec.action_dim != 1 {
            bail!("the oracle plans pendulums (state [θ, θ̇], one torque); {env} is not one");
        }
        let torques: Vec<f64> = (0..TORQUE_POINTS)
            .map(|k| spec.action_bound() * (2.0 * k as f64 / (TORQUE_POINTS - 1) as f64 - 1.0))
            .collect();
        let pushes: Vec<f64> = if spec.adversary_bound > 0.0 {
            (0..PUSH_POINTS)
                .map(|k| spec.adversary_bound * (2.0 * k as f64 / (PUSH_POINTS - 1) as f64 - 1.0))
                .collect()
        } else {
            vec![0.0]
        };
        Ok(Oracle {
            model,
            max_speed,
            torques,
            pushes,
            values: Arc::new(vec![]),
            step: 0,
        })
    }

    fn grid_state(i: usize, j: usize, max_speed: f64) -> [f64; 2] {
        [
            -PI + 2.0 * PI * i as f64 / THETA_POINTS as f64,
            -max_speed + 2.0 * max_speed * j as f64 / (SPEED_POINTS - 1) as f64,
        ]
    }

    /// The neighbours of state `s` on the grid and their bilinear weights.
    fn corners(&self, s: &[f64]) -> ([u32; 4], [f32; 4]) {
        let ti = (wrap(s[0]) + PI) / (2.0 * PI) * THETA_POINTS as f64;
        let t0 = ti.floor();
        let tf = ti - t0;
        let t0 = (t0 as usize) % THETA_POINTS;
        let t1 = (t0 + 1) % THETA_POINTS;
        let vi = (s[1].clamp(-self.max_speed, self.max_speed) + self.max_speed)
            / (2.0 * self.max_speed)
            * (SPEED_POINTS - 1) as f64;
        let v0 = (vi.floor() as usize).min(SPEED_POINTS - 2);
        let vf = vi - v0 as f64;
        let at = |t: usize, v: usize| (t * SPEED_POINTS + v) as u32;
        (
            [at(t0, v0), at(t0, v0 + 1), at(t1, v0), at(t1, v0 + 1)],
            [
                ((1.0 - tf) * (1.0 - vf)) as f32,
                ((1.0 - tf) * vf) as f32,
                (tf * (1.0 - vf)) as f32,
                (tf * vf) as f32,
            ],
        )
    }

    /// One exact step of the model from `state` under `torque` and the adversary's `push`:
    /// (reward, next state).
    fn simulate(&mut self, state: &[f64], torque: f64, push: f64) -> Result<(f64, Vec<f64>)> {
        self.model.set_state(state)?;
        // No push is no adversary: the one-player oracle steps exactly as it always did.
        let adversary: &[f64] = if push == 0.0 { &[] } else { &[push] };
        let reward = self.model.step(&[torque], adversary)?.reward;
        Ok((reward, self.model.state()))
    }

    /// The value of playing `torque` then `push` from `state` with `to_go` steps left after.
    fn q(&mut self, state: &[f64], torque: f64, push: f64, to_go: usize) -> Result<f64> {
        let (reward, next) = self.simulate(state, torque, push)?;
        let (c, w) = self.corners(&next);
        Ok(reward + interpolate(&self.values[to_go], &c, &w) as f64)
    }

    /// Every grid point's transition under every (torque, push), grid point-major, and the
    /// number of protagonist torques per grid point (the planner's grid, or one: the fixed
    /// controller's own torque there).
    fn transitions(
        &mut self,
        protagonist: &mut Protagonist<'_>,
    ) -> Result<(usize, Vec<Transition>)> {
        let per_state = match protagonist {
            Protagonist::Planned => self.torques.len(),
            Protagonist::Fixed(_) => 1,
        };
        let pushes = self.pushes.clone();
        let mut table = Vec::with_capacity(THETA_POINTS * SPEED_POINTS * per_state * pushes.len());
        let mut own = [0.0];
        for i in 0..THETA_POINTS {
            for j in 0..SPEED_POINTS {
                let s = Self::grid_state(i, j, self.max_speed);
                let torques: &[f64] = match protagonist {
                    Protagonist::Planned => &self.torques,
                    Protagonist::Fixed(policy) => {
                        let obs = self.model.set_state(&s)?.to_vec();
                        let stacked = obs.repeat(policy.agent.obs_history.max(1));
                        policy.act(&stacked, None, &mut own);
                        &own
                    }
                };
                let torques = torques.to_vec();
                for &torque in &torques {
                    for &push in &pushes {
                        let (reward, next) = self.simulate(&s, torque, push)?;
                        let (corners, weights) = self.corners(&next);
                        table.push(Transition {
                            reward: reward as f32,
                            corners,
                            weights,
                        });
                    }
                }
            }
        }
        Ok((per_state, table))
    }

    fn to_go(&self) -> usize {
        let horizon = self.values.len() - 1;
        horizon.saturating_sub(self.step + 1)
    }

    /// The torque that maximises reward now plus the planned value of where it leads, against
    /// the worst push (none without an adversary).
    fn best_torque(&mut self, state: &[f64]) -> Result<f64> {
        let to_go = self.to_go();
        let mut best = (f64::NEG_INFINITY, 0.0);
        for k in 0..self.torques.len() {
            let torque = self.torques[k];
            let mut worst = f64::INFINITY;
            for p in 0..self.pushes.len() {
                worst = worst.min(self.q(state, torque, self.pushes[p], to_go)?);
            }
            if worst > best.0 {
                best = (worst, torque);
            }
        }
        Ok(best.1)
    }

    /// The adversary's best push from `state` once the protagonist has chosen `torque` (the
    /// planned best response), with one step of look-ahead on the exact model. Advances the
    /// plan's clock, as [`Controller::act`] does for the protagonist.
    pub fn worst_push(&mut self, state: &[f64], torque: f64) -> Result<f64> {
        let to_go = self.to_go();
        let mut worst = (f64::INFINITY, 0.0);
        for p in 0..self.pushes.len() {
            let push = self.pushes[p];
            let q = self.q(state, torque, push, to_go)?;
            if q < worst.0 {
                worst = (q, push);
            }
        }
        self.step += 1;
        Ok(worst.1)
    }

    /// Starts an episode's clock (the adversary's side; the protagonist's is
    /// [`Controller::begin_episode`]).
    pub fn restart(&mut self) {
        self.step = 0;
    }
}

#[inline]
fn interpolate(values: &[f32], corners: &[u32; 4], weights: &[f32; 4]) -> f32 {
    corners
        .iter()
        .zip(weights)
        .map(|(&c, &w)| values[c as usize] * w)
        .sum()
}

impl Controller for Oracle {
    fn begin_episode(&mut self) {
        self.step = 0;
    }

    fn act(&mut self, _obs: &[f64], env: &dyn Env, _rng: Option<&mut ChaCha8Rng>, out: &mut [f64]) {
        let state = env.state();
        // The model is the same environment as the world, so a step it refuses here the world
        // would refuse too; fall back to no torque rather than abort the episode.
        out[0] = self.best_torque(&state).unwrap_or(0.0);
        self.step += 1;
    }

    fn dims(&self) -> (usize, usize) {
        let spec = self.model.spec();
        (spec.obs_dim, spec.action_dim)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rollout::{self as eval, EvalSettings, Opponent};

    fn settings(physics: EnvParams) -> EvalSettings {
        EvalSettings {
            env: "pendulum-v1".into(),
            physics,
            perturb: Perturbations::default(),
            difficulty: 0.0,
            episodes: 5,
            seed: 0,
            stochastic: false,
        }
    }

    fn oracle_return(physics: EnvParams) -> f64 {
        let mut o = Oracle::plan("pendulum-v1", &physics).unwrap();
        eval::evaluate(&mut o, &mut Opponent::None, &settings(physics))
            .unwrap()
            .stats
            .mean
    }

    #[test]
    fn the_oracle_swings_up_and_holds_the_nominal_pendulum() {
        // Pendulum-v1's best known policies score about −140 to −150; a controller that never
        // swings up scores below −1000 from these starts.
        let r = oracle_return(EnvParams::new());
        assert!(r > -200.0, "oracle return {r}");
    }

    #[test]
    fn twice_the_gravity_is_unsolvable_even_for_the_oracle() {
        let mut p = EnvParams::new();
        p.set("g", 20.0);
        let r = oracle_return(p);
        assert!(r < -800.0, "oracle return {r} at g = 20");
    }

    #[test]
    fn heavy_damping_is_solvable_for_the_oracle() {
        // Damping 0.3 N m s/rad: learned pendulum policies fall to about −1000 here, yet the
        // motor can still swing the pendulum up.
        let mut p = EnvParams::new();
        p.set("damping", 0.3);
        let r = oracle_return(p);
        assert!(r > -450.0, "oracle return {r} at damping 0.3");
    }

    #[test]
    fn planning_for_the_worst_push_pays_under_it() {
        // Against the game's adversary (the best response to the game's planner), the planner
        // that expects the push keeps more return than the oracle that plans for none.
        let p = EnvParams::new();
        let mut s = settings(p.clone());
        s.difficulty = 0.2;
        let attacked = |player: &mut Oracle| {
            let adv = Oracle::plan_game("pendulum-v1", &p, 0.2, Protagonist::Planned).unwrap();
            eval::evaluate(player, &mut Opponent::Planned(Box::new(adv)), &s)
                .unwrap()
                .stats
                .mean
        };
        let mut game = Oracle::plan_game("pendulum-v1", &p, 0.2, Protagonist::Planned).unwrap();
        let mut clean = Oracle::plan("pendulum-v1", &p).unwrap();
        let (g, c) = (attacked(&mut game), attacked(&mut clean));
        assert!(g > c + 5.0, "game planner {g}, clean oracle {c}");
        // And the pushes hurt both: the adversary minimises.
        let free = oracle_return(p.clone());
        assert!(c < free - 5.0, "clean oracle {free} clean, {c} attacked");
    }

    #[test]
    fn only_local_pendulums_are_planned() {
        let p = EnvParams::new();
        assert!(Oracle::can_plan("pendulum-v1", &p));
        assert!(Oracle::can_plan("pendulum-v0", &p));
        for env in [
            "bandit",
            "point-mass",
            "no-such-env",
            "dm-env-rpc://127.0.0.1:1",
        ] {
            assert!(!Oracle::can_plan(env, &p), "{env}");
        }
    }

    #[test]
    fn environments_that_are_not_pendulums_are_refused() {
        let e = Oracle::plan("bandit", &EnvParams::new())
            .err()
            .expect("refused");
        assert!(e.to_string().contains("oracle plans pendulums"), "{e}");
    }
}
