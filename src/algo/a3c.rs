//! The A3C learner: a worker's local copy of one agent, acting on a batch of rows and learning
//! from it by the n-step actor-critic update.
//!
//! Every `t_max` steps or at an episode's end the worker gives it the batch: it computes
//! n-step returns bootstrapped with V(s') (none after termination), advantages A = R − V(s),
//! the actor loss −log π(a|s)·A − β·H and the critic's squared error, applies the gradients to
//! the global agent with RMSProp and copies the global weights back. The adversary learns the
//! same way from −r. No lock is held while it computes: the global agent is locked only to
//! apply a finished gradient and copy the weights back (a few microseconds).

use super::agents::{sample_actions, AgentNets, AgentParams};
use super::global::{Scratch, SharedAgent};
use super::slots::LocalAgent;
use super::LearnStats;
use crate::config::TrainConfig;
use crate::nn::optim::clip_grad_norm;
use crate::nn::Workspace;
use anyhow::{bail, Result};
use rand_chacha::ChaCha8Rng;

/// A worker's local copy of one agent and its scratch, allocated once.
pub(super) struct Learner {
    nets: AgentNets,
    local: AgentParams,
    /// The batch's rows: filled while acting, reused by the update (same weights).
    actor_ws: Workspace<f32>,
    critic_ws: Workspace<f32>,
    /// V(s') of the bootstraps, one row per environment (kept apart so the batch workspace
    /// never resizes).
    bootstrap_ws: Workspace<f32>,
    /// The observations s' of the environments whose returns are bootstrapped, `[j][obs_dim]`.
    bootstrap_obs: Vec<f32>,
    /// Rows of the current batch.
    rows: usize,
    /// Rows of a full batch: t_max steps of each of the worker's environments.
    full: usize,
    actor_grads: Vec<f32>,
    critic_grads: Vec<f32>,
    returns: Vec<f32>,
    values: Vec<f32>,
    advantages: Vec<f32>,
    /// Actions taken in the current batch (normalised for the adversary).
    actions: Vec<f32>,
    /// μ and σ of the last acting pass, `[environments][action_dim]`.
    mu: Vec<f32>,
    sigma: Vec<f32>,
    /// Bound of the sampled action (±bound); the adversary samples in [−1, 1].
    bound: f32,
    /// Sums of the losses and entropy of this episode's updates ([`Learner::take_stats`]).
    stats: LearnStats,
    /// The optimisers' scratch of a Hogwild update (None under the lock).
    scratch: Option<Scratch>,
}

impl Learner {
    pub fn new(nets: AgentNets, shared: &SharedAgent, cfg: &TrainConfig) -> Result<Self> {
        let global = &shared.get()?;
        let dim = nets.actor.action_dim;
        let (k, full) = (cfg.envs_per_worker, cfg.t_max * cfg.envs_per_worker);
        Ok(Learner {
            actor_ws: {
                let mut ws = Workspace::new(&nets.actor.mlp);
                ws.set_batch(&nets.actor.mlp, full);
                ws
            },
            critic_ws: Workspace::new(&nets.critic.mlp),
            bootstrap_ws: Workspace::new(&nets.critic.mlp),
            bootstrap_obs: Vec::with_capacity(k * nets.critic.mlp.input_dim()),
            rows: 0,
            full,
            actor_grads: vec![0.0; global.params.actor.len()],
            critic_grads: vec![0.0; global.params.critic.len()],
            returns: Vec::with_capacity(full),
            values: Vec::with_capacity(full),
            advantages: Vec::with_capacity(full),
            actions: Vec::with_capacity(full * dim),
            mu: vec![0.0; k * dim],
            sigma: vec![0.0; k * dim],
            bound: nets.actor.bound as f32,
            stats: LearnStats::default(),
            scratch: shared.scratch(),
            local: global.params.clone(),
            nets,
        })
    }

    /// The acting pass on `m` observations (`[m][obs_dim]`, one per environment): μ and σ of
    /// each, their rows appended to the batch. With one environment this is the vector
    /// product of the paper's worker; with several, one small matrix product per layer.
    pub fn forward(&mut self, obs: &[f32], m: usize) {
        if self.rows + m > self.actor_ws.batch_size() {
            // Only after a short last batch shrank the workspace.
            self.actor_ws
                .set_batch(&self.nets.actor.mlp, self.full.max(self.rows + m));
        }
        self.nets.actor.act_rows(
            &self.local.actor,
            obs,
            self.rows,
            m,
            &mut self.actor_ws,
            &mut self.mu,
            &mut self.sigma,
        );
        self.rows += m;
    }

    /// Samples the action of environment `i` of the last [`Learner::forward`], a ~ N(μ, σ),
    /// clipped to the bound (as the original code did), or plays μ when `rng` is None; appends
    /// it to the batch and writes it to `out` (in the agent's units). Call it for the
    /// environments in order.
    pub fn sample(&mut self, i: usize, rng: Option<&mut ChaCha8Rng>, out: &mut [f64]) {
        let d = self.nets.actor.action_dim;
        let first = self.actions.len();
        sample_actions(
            &self.mu[i * d..(i + 1) * d],
            &self.sigma[i * d..(i + 1) * d],
            self.bound,
            rng,
            &mut self.actions,
        );
        for (o, &a) in out.iter_mut().zip(&self.actions[first..]) {
            *o = a as f64;
        }
    }

    /// Forgets the batch without learning from it (an agent whose turn it is not).
    pub fn skip_batch(&mut self) {
        self.actions.clear();
        self.rows = 0;
    }

    /// One A3C update from the batch acted on: n-step returns, advantages, gradients of both
    /// losses, RMSProp on the global agent, then the global weights copied back.
    ///
    /// The batch holds `m` environments' steps, row `t·m + i` being step t of environment i
    /// (`obs`, `rewards`); environment i's return is bootstrapped with V(`next_obs[i]`) when
    /// `bootstrap[i]`, else from 0. `lr_scale` (the learning-rate schedule's factor for this
    /// batch) sets the shared optimisers' rates under the lock; None leaves them as configured.
    pub fn update(
        &mut self,
        batch: &Batch<'_>,
        cfg: &TrainConfig,
        lr_scale: Option<f64>,
        global: &SharedAgent,
    ) -> Result<()> {
        self.learn(batch, None, cfg, lr_scale, global)
    }

    /// [`Learner::update`] from the environments `keep` of the batch only (the others' episodes
    /// are not this agent's turn to learn): their rows are copied out and forwarded again.
    pub fn update_some(
        &mut self,
        batch: &Batch<'_>,
        keep: &[bool],
        scratch: &mut Subset,
        cfg: &TrainConfig,
        lr_scale: Option<f64>,
        global: &SharedAgent,
    ) -> Result<()> {
        let (m, obs_dim) = (batch.m, batch.obs.len() / batch.rewards.len());
        let d = self.nets.actor.action_dim;
        scratch.clear();
        let kept = keep.iter().filter(|&&k| k).count();
        for (row, &r) in batch.rewards.iter().enumerate() {
            if keep[row % m] {
                scratch
                    .obs
                    .extend_from_slice(&batch.obs[row * obs_dim..(row + 1) * obs_dim]);
                scratch.rewards.push(r);
                scratch
                    .actions
                    .extend_from_slice(&self.actions[row * d..(row + 1) * d]);
            }
        }
        for (i, &k) in keep.iter().enumerate() {
            if k {
                scratch
                    .next_obs
                    .extend_from_slice(&batch.next_obs[i * obs_dim..(i + 1) * obs_dim]);
                scratch.bootstrap.push(batch.bootstrap[i]);
            }
        }
        let sub = Batch {
            obs: &scratch.obs,
            rewards: &scratch.rewards,
            next_obs: &scratch.next_obs,
            bootstrap: &scratch.bootstrap,
            m: kept,
        };
        let actions = std::mem::take(&mut scratch.actions);
        let r = self.learn(&sub, Some(&actions), cfg, lr_scale, global);
        scratch.actions = actions;
        r
    }

    /// The update on `batch`: with `actions` None from the rows cached while acting, else
    /// from a fresh forward pass of `batch.obs` with those actions.
    fn learn(
        &mut self,
        batch: &Batch<'_>,
        actions: Option<&[f32]>,
        cfg: &TrainConfig,
        lr_scale: Option<f64>,
        global: &SharedAgent,
    ) -> Result<()> {
        let (obs, rewards, m) = (batch.obs, batch.rewards, batch.m);
        let n = rewards.len();
        let obs_dim = obs.len() / n;
        let gamma = cfg.gamma as f32;
        self.returns.clear();
        self.returns.resize(n, 0.0);
        // V(s') of every bootstrapped environment in one forward pass (row for row the numbers
        // of one pass each).
        self.bootstrap_obs.clear();
        for i in (0..m).filter(|&i| batch.bootstrap[i]) {
            self.bootstrap_obs
                .extend_from_slice(&batch.next_obs[i * obs_dim..(i + 1) * obs_dim]);
        }
        let n_boot = self.bootstrap_obs.len() / obs_dim;
        let boot_values = if n_boot > 0 {
            self.nets.critic.values(
                &self.local.critic,
                &self.bootstrap_obs,
                n_boot,
                &mut self.bootstrap_ws,
            )
        } else {
            &[]
        };
        let mut next_boot = 0;
        for i in 0..m {
            let mut ret = if batch.bootstrap[i] {
                next_boot += 1;
                boot_values[next_boot - 1]
            } else {
                0.0
            };
            for row in (i..n).step_by(m).rev() {
                ret = rewards[row] + gamma * ret;
                self.returns[row] = ret;
            }
        }
        self.critic_grads.fill(0.0);
        self.values.clear();
        self.values.resize(n, 0.0);
        let critic_loss = self.nets.critic.loss_and_grad(
            &self.local.critic,
            obs,
            &self.returns,
            n,
            &mut self.critic_ws,
            &mut self.critic_grads,
            &mut self.values,
        );
        self.advantages.clear();
        self.advantages
            .extend(self.returns.iter().zip(&self.values).map(|(r, v)| r - v));
        self.actor_grads.fill(0.0);
        let stats = match actions {
            None => {
                if self.actor_ws.batch_size() != n {
                    // A short last batch: keep its rows, drop the unused ones.
                    self.actor_ws.set_batch(&self.nets.actor.mlp, n);
                }
                self.nets.actor.loss_and_grad_cached(
                    &self.local.actor,
                    &self.actions,
                    &self.advantages,
                    n,
                    cfg.entropy_beta as f32,
                    &mut self.actor_ws,
                    &mut self.actor_grads,
                )
            }
            Some(actions) => self.nets.actor.loss_and_grad(
                &self.local.actor,
                obs,
                actions,
                &self.advantages,
                n,
                cfg.entropy_beta as f32,
                &mut self.actor_ws,
                &mut self.actor_grads,
            ),
        };
        self.skip_batch();
        if !(critic_loss.is_finite() && stats.loss.is_finite()) {
            bail!(
                "training diverged (actor loss {}, critic loss {critic_loss}): lower actor_lr / critic_lr or set max_grad_norm",
                stats.loss
            );
        }
        self.stats
            .add(stats.loss as f64, critic_loss as f64, stats.entropy as f64);
        if cfg.max_grad_norm > 0.0 {
            clip_grad_norm(&mut self.actor_grads, cfg.max_grad_norm);
            clip_grad_norm(&mut self.critic_grads, cfg.max_grad_norm);
        }
        global.apply(
            lr_scale.map(|f| (cfg.actor_lr * f, cfg.critic_lr * f)),
            &self.actor_grads,
            &self.critic_grads,
            &mut self.local,
            self.scratch.as_mut(),
        )
    }

    /// The means of the updates since the last call (None if there were none), and a fresh
    /// start for the next episode.
    pub fn take_stats(&mut self) -> Option<LearnStats> {
        std::mem::take(&mut self.stats).mean()
    }

    /// [`Learner::update`] when every environment of the batch is this agent's to learn from
    /// (`keep` all true), else [`Learner::update_some`].
    pub fn update_from(
        &mut self,
        batch: &Batch<'_>,
        keep: &[bool],
        scratch: &mut Subset,
        cfg: &TrainConfig,
        lr_scale: Option<f64>,
        global: &SharedAgent,
    ) -> Result<()> {
        if keep.iter().all(|&k| k) {
            self.update(batch, cfg, lr_scale, global)
        } else {
            self.update_some(batch, keep, scratch, cfg, lr_scale, global)
        }
    }
}

impl LocalAgent for Learner {
    fn pull(&mut self, global: &SharedAgent) -> Result<()> {
        global.pull(&mut self.local)
    }
}

/// One batch of a worker's steps, as [`Learner::update`] reads it.
pub(super) struct Batch<'a> {
    /// `[t·m + i][obs_dim]`: the observation acted on at step t in environment i.
    pub obs: &'a [f32],
    /// The learning rewards, in the same rows.
    pub rewards: &'a [f32],
    /// `[m][obs_dim]`: each environment's observation after the batch's last step.
    pub next_obs: &'a [f32],
    /// Whether environment i's return is bootstrapped with V(next_obs[i]).
    pub bootstrap: &'a [bool],
    /// Environments in the batch.
    pub m: usize,
}

/// The rows of some of a batch's environments, copied out ([`Learner::update_some`]).
#[derive(Default)]
pub(super) struct Subset {
    obs: Vec<f32>,
    rewards: Vec<f32>,
    actions: Vec<f32>,
    next_obs: Vec<f32>,
    bootstrap: Vec<bool>,
}

impl Subset {
    fn clear(&mut self) {
        self.obs.clear();
        self.rewards.clear();
        self.actions.clear();
        self.next_obs.clear();
        self.bootstrap.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::agents::GlobalAgent;
    use crate::world;
    use rand::{Rng, SeedableRng};

    /// At a turn of the alternating schedule an agent learns from some of a batch's
    /// environments only: that update equals, bit for bit, one from a batch of those
    /// environments alone.
    #[test]
    fn an_update_from_some_environments_equals_one_from_them_alone() {
        let cfg = TrainConfig {
            envs_per_worker: 3,
            t_max: 4,
            ..TrainConfig::default()
        };
        let spec = world::spec(&cfg.env, &cfg.physics).unwrap();
        let nets = AgentNets::protagonist(&cfg, &spec);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let global = GlobalAgent::new(&nets, &cfg, &mut rng);
        let (ticks, od) = (4, spec.obs_dim);
        let obs: Vec<f32> = (0..ticks * 3 * od)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let rewards: Vec<f32> = (0..ticks * 3)
            .map(|_| rng.random_range(-1.0..0.0))
            .collect();
        let next: Vec<f32> = (0..3 * od).map(|_| rng.random_range(-1.0..1.0)).collect();
        let bootstrap = [true, false, true];
        // Acting on every row (stochastic, so that the actions are not μ).
        let act = |learner: &mut Learner, envs: &[usize], rng: &mut ChaCha8Rng| {
            let mut out = vec![0.0; 1];
            for t in 0..ticks {
                let rows: Vec<f32> = envs
                    .iter()
                    .flat_map(|&i| obs[(t * 3 + i) * od..(t * 3 + i + 1) * od].to_vec())
                    .collect();
                learner.forward(&rows, envs.len());
                for j in 0..envs.len() {
                    learner.sample(j, Some(rng), &mut out);
                }
            }
        };
        // All three environments, learning from 0 and 2.
        let some = SharedAgent::new(global.clone(), &cfg);
        let mut learner = Learner::new(nets.clone(), &some, &cfg).unwrap();
        // The actions of environment 1 come from a stream of their own, as in a worker.
        let mut rng_a = ChaCha8Rng::seed_from_u64(8);
        act(&mut learner, &[0, 1, 2], &mut rng_a);
        let kept_actions: Vec<f32> = learner
            .actions
            .iter()
            .enumerate()
            .filter(|(row, _)| row % 3 != 1)
            .map(|(_, &a)| a)
            .collect();
        let batch = Batch {
            obs: &obs,
            rewards: &rewards,
            next_obs: &next,
            bootstrap: &bootstrap,
            m: 3,
        };
        let mut subset = Subset::default();
        learner
            .update_some(&batch, &[true, false, true], &mut subset, &cfg, None, &some)
            .unwrap();
        // Environments 0 and 2 alone, with the same actions.
        let alone = SharedAgent::new(global.clone(), &cfg);
        let mut learner = Learner::new(nets, &alone, &cfg).unwrap();
        act(&mut learner, &[0, 2], &mut ChaCha8Rng::seed_from_u64(1));
        learner.actions = kept_actions;
        let pick = |v: &[f32], w: usize| -> Vec<f32> {
            v.chunks(w)
                .enumerate()
                .filter(|(row, _)| row % 3 != 1)
                .flat_map(|(_, c)| c.to_vec())
                .collect()
        };
        let (obs2, rewards2) = (pick(&obs, od), pick(&rewards, 1));
        let next2: Vec<f32> = [&next[..od], &next[2 * od..]].concat();
        let batch = Batch {
            obs: &obs2,
            rewards: &rewards2,
            next_obs: &next2,
            bootstrap: &[true, true],
            m: 2,
        };
        learner.update(&batch, &cfg, None, &alone).unwrap();
        let (a, b) = (some.get().unwrap(), alone.get().unwrap());
        assert_eq!(a, b);
        assert_ne!(a, global, "the update changed the weights");
    }
}
