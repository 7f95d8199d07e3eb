//! PPO (Schulman et al. 2017) as CleanRL's `ppo_continuous_action.py` runs it, and, with a
//! learned adversary, AR-PPO: the adversary learns by PPO from −r on the same rollouts. Reads
//! top to bottom: the defaults, the initial state, the rollout, the advantages, the update and
//! `train`.
//!
//! - Every update collects `ppo_rollout` steps over the workers × envs_per_worker environments,
//!   which are the episode slots of every learner ([`super::slots`]): each episode has its own
//!   random streams, difficulty, population member and randomised world, and the disturbers
//!   ([`super::disturb`]) turn the agents' actions into what the environment gets, exactly as
//!   for A3C. Episodes are booked in the [`super::ledger`], which sends the records, the
//!   checkpoints and the evaluation snapshots.
//! - Observations are normalised by running statistics (Gymnasium's `NormalizeObservation`),
//!   which become part of the policy ([`crate::nn::norm::ObsNorm`] in `AgentParams`); rewards
//!   are scaled by the running return's standard deviation (`NormalizeReward`).
//! - Advantages by GAE(λ); a time limit bootstraps from V of the final observation unless
//!   `truncation = terminal` (CleanRL treats it as terminal).
//! - Each agent then learns for `ppo_epochs` passes over its rows in `ppo_minibatches` shuffled
//!   minibatches: clipped surrogate, clipped value loss, entropy, one gradient-norm clip over
//!   actor and critic together, Adam with the learning rate annealed linearly to 0.
//!
//! Reproducibility: the environments are stepped in order on one thread, episodes are claimed in
//! slot order, the noise comes from each episode's streams and the minibatch order from a stream
//! of (seed, update); so the same seed and the same environment count give the same run, bit
//! for bit. A resume continues from the checkpoint's weights, optimiser and normaliser state at
//! an episode boundary; the rollout in progress is collected again, so it is not bit-exact.

use super::agents::{f32_into, Agent, AgentNets, AgentOptimizer, AgentParams, GlobalAgent};
use super::ar_a3c::split_agents;
use super::disturb::planned::{restored_plans, PlanCache};
use super::disturb::{registry_env, training_spec, Disturbers, MakeEnv};
use super::global::{Global, SharedAgent};
use super::ledger::{Ledger, Snapshots};
use super::slots::{episode_rng, start_episodes, LocalAgent, Setup, Slot};
use super::{EpisodeRecord, Event, LearnStats, TrainState};
use crate::config::{LrSchedule, TrainConfig, Truncation};
use crate::env::{ActionBox, EnvSpec};
use crate::nn::norm::{ObsNorm, RewardScaler, RunningMeanStd};
use crate::nn::optim::Adam;
use crate::nn::ppo_loss::{
    log_prob, orthogonal_params, surrogate_loss_and_grad, value_loss_and_grad, SurrogateStats,
};
use crate::nn::Workspace;
use crate::world;
use anyhow::{bail, Result};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use std::sync::atomic::AtomicBool;
use std::sync::mpsc::Sender;

/// PPO's settings of the shared fields, applied where a run does not set them (the config's
/// own defaults are the pendulum A3C's). Each from CleanRL's `ppo_continuous_action.py`.
pub const DEFAULTS: &str = r#"
gamma = 0.99              # CleanRL: gamma
actor_lr = 3e-4           # CleanRL: learning_rate (one Adam over both networks)
critic_lr = 3e-4          # CleanRL: learning_rate
entropy_beta = 0.0        # CleanRL: ent_coef
max_grad_norm = 0.5       # CleanRL: max_grad_norm
actor_hidden = [64, 64]   # CleanRL: Agent.actor_mean, two hidden layers of 64
critic_hidden = [64, 64]  # CleanRL: Agent.critic
activation = "tanh"       # CleanRL: nn.Tanh
reward_offset = 0.0       # the reward is scaled by NormalizeReward instead
reward_scale = 1.0
workers = 1               # CleanRL: num_envs 1
steps = 1000000           # CleanRL: total_timesteps
"#;

/// A fresh run: orthogonal weights (√2 hidden, 0.01 the actor's mean, 1 the critic), log σ 0,
/// biases 0, fresh Adam optimisers and observation statistics; the protagonist and the
/// adversaries in that order, from one stream of the seed.
pub fn initial_state(cfg: &TrainConfig, spec: &EnvSpec) -> TrainState {
    let spec = &training_spec(cfg, spec);
    let mut rng = episode_rng(cfg.seed, u64::MAX / 4, 0);
    let obs_norm = cfg
        .normalize_obs
        .then(|| ObsNorm::new(spec.obs_dim, cfg.norm_clip));
    let global = |nets: &AgentNets| {
        let mut actor = orthogonal_params(&nets.actor.mlp, 0.01, &mut rng);
        actor.extend(std::iter::repeat_n(0.0, nets.actor.action_dim));
        let critic = orthogonal_params(&nets.critic.mlp, 1.0, &mut rng);
        let adam = |n: usize, lr: f64| {
            let (b1, b2) = (crate::nn::optim::ADAM_BETA1, crate::nn::optim::ADAM_BETA2);
            AgentOptimizer::Adam(Adam::new(n, lr, b1, b2, cfg.adam_eps))
        };
        GlobalAgent {
            actor_opt: adam(actor.len(), cfg.actor_lr),
            critic_opt: adam(critic.len(), cfg.critic_lr),
            params: AgentParams {
                actor,
                critic,
                obs_norm: obs_norm.clone(),
            },
        }
    };
    let reward_stats = cfg.normalize_reward.then(|| RunningMeanStd::new(1));
    super::fresh_state(cfg, spec, global, reward_stats)
}

/// What the ledger's snapshots read: the global agents, and the reward scaler's statistics as
/// of the last update.
struct Shared {
    global: Global,
    reward_stats: std::sync::Mutex<Option<RunningMeanStd>>,
}

impl Snapshots for Shared {
    fn agents(&self) -> Result<Vec<Agent>> {
        self.global.agents()
    }
    fn weights(&self) -> Result<Vec<(&'static str, AgentNets, AgentParams)>> {
        self.global.weights()
    }
    fn plan(&self) -> Result<Option<(usize, AgentParams)>> {
        Ok(None)
    }
    fn reward_stats(&self) -> Result<Option<RunningMeanStd>> {
        Ok(super::lock(&self.reward_stats)?.clone())
    }
}

/// The episode setup pulls nothing into a PPO agent: each adversary of a population keeps its
/// own local copy here.
struct NoPull;
impl LocalAgent for NoPull {
    fn pull(&mut self, _: &crate::algo::global::SharedAgent) -> Result<()> {
        Ok(())
    }
}

/// One agent's rollout columns, `[step][env]` row-major (row = t·envs + i).
struct Columns {
    actions: Vec<f32>,
    log_probs: Vec<f32>,
    values: Vec<f32>,
    rewards: Vec<f32>,
    /// V of the final observation where an episode was truncated (0 elsewhere).
    bootstrap: Vec<f32>,
    /// Whether this agent learns from the row (its turn to learn in the row's episode).
    learns: Vec<bool>,
    /// The population member that played the row (adversaries; 0 otherwise).
    members: Vec<usize>,
    advantages: Vec<f32>,
    returns: Vec<f32>,
}

impl Columns {
    fn new(rows: usize, dim: usize) -> Self {
        Columns {
            actions: Vec::with_capacity(rows * dim),
            log_probs: Vec::with_capacity(rows),
            values: Vec::with_capacity(rows),
            rewards: Vec::with_capacity(rows),
            bootstrap: Vec::with_capacity(rows),
            learns: Vec::with_capacity(rows),
            members: Vec::with_capacity(rows),
            advantages: vec![0.0; rows],
            returns: vec![0.0; rows],
        }
    }

    fn clear(&mut self) {
        self.actions.clear();
        self.log_probs.clear();
        self.values.clear();
        self.rewards.clear();
        self.bootstrap.clear();
        self.learns.clear();
        self.members.clear();
    }
}

/// One agent's local networks, workspaces and gradients.
struct PpoAgent {
    nets: AgentNets,
    local: AgentParams,
    actor_ws: Workspace<f32>,
    critic_ws: Workspace<f32>,
    actor_grads: Vec<f32>,
    critic_grads: Vec<f32>,
}

impl PpoAgent {
    fn new(nets: AgentNets, shared: &SharedAgent) -> Result<Self> {
        let local = shared.params()?;
        Ok(PpoAgent {
            actor_ws: Workspace::new(&nets.actor.mlp),
            critic_ws: Workspace::new(&nets.critic.mlp),
            actor_grads: vec![0.0; local.actor.len()],
            critic_grads: vec![0.0; local.critic.len()],
            local,
            nets,
        })
    }

    /// μ and V of `m` rows of normalised observations; μ into `mu` (`[m][dim]`), V appended
    /// to `values`.
    fn act(&mut self, obs: &[f32], m: usize, mu: &mut Vec<f32>, values: &mut Vec<f32>) {
        let net = self.nets.actor.mlp.param_count();
        self.nets
            .actor
            .mlp
            .forward(&self.local.actor[..net], obs, m, &mut self.actor_ws);
        mu.clear();
        mu.extend_from_slice(&self.actor_ws.head(0)[..m * self.nets.actor.action_dim]);
        values.extend_from_slice(self.nets.critic.values(
            &self.local.critic,
            obs,
            m,
            &mut self.critic_ws,
        ));
    }

    fn value(&mut self, obs: &[f32]) -> f32 {
        self.nets
            .critic
            .value(&self.local.critic, obs, &mut self.critic_ws)
    }
}

/// Samples a ~ N(μ, σ) with log σ the actor's (`rng` None: a = μ), appends it to `actions` and
/// its log-probability to `log_probs`; writes it clipped to ±bound into `out` (what is played).
fn sample(
    agent: &PpoAgent,
    mu: &[f32],
    rng: Option<&mut ChaCha8Rng>,
    col: &mut Columns,
    out: &mut [f64],
) {
    let log_std = agent.nets.actor.log_std(&agent.local.actor);
    let first = col.actions.len();
    match rng {
        None => col.actions.extend_from_slice(mu),
        Some(rng) => col.actions.extend(mu.iter().zip(log_std).map(|(&m, &l)| {
            let z: f32 = rng.sample(StandardNormal);
            m + l.exp() * z
        })),
    }
    let a = &col.actions[first..];
    col.log_probs.push(log_prob(mu, log_std, a) as f32);
    let bound = agent.nets.actor.bound;
    for (o, &a) in out.iter_mut().zip(a) {
        *o = (a as f64).clamp(-bound, bound);
    }
}

/// GAE(λ) over `[steps][envs]` rows: δ_t = r_t + γ·V_{t+1} − V_t, with V_{t+1} the bootstrap
/// (V of the final observation, or 0 after termination) where the episode ended at t, and
/// `last` (V of each environment's next observation) after the rollout's last step.
fn gae(col: &mut Columns, done: &[bool], last: &[f32], envs: usize, gamma: f64, lambda: f64) {
    let steps = col.rewards.len() / envs;
    for (i, &last) in last.iter().enumerate().take(envs) {
        let mut acc = 0.0f64;
        for t in (0..steps).rev() {
            let row = t * envs + i;
            let next = if done[row] {
                col.bootstrap[row] as f64
            } else if t + 1 == steps {
                last as f64
            } else {
                col.values[row + envs] as f64
            };
            let delta = col.rewards[row] as f64 + gamma * next - col.values[row] as f64;
            let keep = if done[row] { 0.0 } else { 1.0 };
            acc = delta + gamma * lambda * keep * acc;
            col.advantages[row] = acc as f32;
            col.returns[row] = (acc + col.values[row] as f64) as f32;
        }
    }
}

/// Means of one agent's minibatch updates.
#[derive(Default)]
struct UpdateStats {
    actor: SurrogateStats,
    value_loss: f64,
    updates: usize,
}

impl UpdateStats {
    fn learn_stats(&self) -> Option<LearnStats> {
        let n = self.updates as f64;
        (self.updates > 0).then(|| LearnStats {
            actor_loss: self.actor.loss / n,
            critic_loss: self.value_loss / n,
            entropy: self.actor.entropy / n,
            updates: self.updates,
        })
    }
}

/// Scratch of a minibatch, gathered from the rollout's rows.
#[derive(Default)]
struct Minibatch {
    obs: Vec<f32>,
    actions: Vec<f32>,
    log_probs: Vec<f32>,
    advantages: Vec<f32>,
    returns: Vec<f32>,
    values: Vec<f32>,
}

/// PPO's update of one agent from its rows of the rollout: `ppo_epochs` passes, each over a
/// fresh shuffle in `ppo_minibatches` minibatches; every minibatch one Adam step of actor and
/// critic on the global agent (rates × `lr_factor`), copied back into the local networks.
#[allow(clippy::too_many_arguments)]
fn update(
    cfg: &TrainConfig,
    agent: &mut PpoAgent,
    global: &SharedAgent,
    obs: &[f32],
    col: &Columns,
    lr_factor: f64,
    rng: &mut ChaCha8Rng,
    mb: &mut Minibatch,
) -> Result<UpdateStats> {
    let mut rows: Vec<usize> = (0..col.learns.len()).filter(|&r| col.learns[r]).collect();
    let mut stats = UpdateStats::default();
    if rows.is_empty() {
        return Ok(stats);
    }
    let (obs_dim, d) = (
        agent.nets.actor.mlp.input_dim(),
        agent.nets.actor.action_dim,
    );
    let size = (rows.len() / cfg.ppo_minibatches).max(1);
    let lr = Some((cfg.actor_lr * lr_factor, cfg.critic_lr * lr_factor));
    for _ in 0..cfg.ppo_epochs {
        rows.shuffle(rng);
        for chunk in rows.chunks(size) {
            if chunk.len() < size {
                // CleanRL's minibatches partition the batch exactly; a remainder is dropped.
                break;
            }
            mb.gather(chunk, obs, obs_dim, d, col);
            if cfg.normalize_advantages {
                normalize(&mut mb.advantages);
            }
            agent.actor_grads.fill(0.0);
            agent.critic_grads.fill(0.0);
            let n = chunk.len();
            let s = surrogate_loss_and_grad(
                &agent.nets.actor,
                &agent.local.actor,
                &mb.obs,
                &mb.actions,
                &mb.log_probs,
                &mb.advantages,
                n,
                cfg.ppo_clip,
                cfg.entropy_beta,
                &mut agent.actor_ws,
                &mut agent.actor_grads,
            );
            let v = value_loss_and_grad(
                &agent.nets.critic,
                &agent.local.critic,
                &mb.obs,
                &mb.returns,
                &mb.values,
                n,
                cfg.ppo_clip_value.then_some(cfg.ppo_clip),
                cfg.value_coef,
                &mut agent.critic_ws,
                &mut agent.critic_grads,
            );
            if !(s.loss.is_finite() && v.is_finite()) {
                bail!("PPO's loss is not finite (actor {}, value {v}): the environment's rewards or observations hold NaN or huge values", s.loss);
            }
            clip_joint(
                &mut agent.actor_grads,
                &mut agent.critic_grads,
                cfg.max_grad_norm,
            );
            global.apply(
                lr,
                &agent.actor_grads,
                &agent.critic_grads,
                &mut agent.local,
                None,
            )?;
            stats.actor.loss += s.loss;
            stats.actor.entropy += s.entropy;
            stats.actor.approx_kl += s.approx_kl;
            stats.actor.clip_fraction += s.clip_fraction;
            stats.value_loss += v;
            stats.updates += 1;
        }
    }
    Ok(stats)
}

impl Minibatch {
    fn gather(&mut self, rows: &[usize], obs: &[f32], obs_dim: usize, d: usize, col: &Columns) {
        self.obs.clear();
        self.actions.clear();
        self.log_probs.clear();
        self.advantages.clear();
        self.returns.clear();
        self.values.clear();
        for &r in rows {
            self.obs
                .extend_from_slice(&obs[r * obs_dim..(r + 1) * obs_dim]);
            self.actions
                .extend_from_slice(&col.actions[r * d..(r + 1) * d]);
            self.log_probs.push(col.log_probs[r]);
            self.advantages.push(col.advantages[r]);
            self.returns.push(col.returns[r]);
            self.values.push(col.values[r]);
        }
    }
}

/// (x − mean) / (std + 1e-8), std with Bessel's correction (PyTorch's `Tensor.std`).
fn normalize(x: &mut [f32]) {
    let n = x.len() as f64;
    let mean = x.iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = x.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    let std = var.sqrt() + 1e-8;
    x.iter_mut()
        .for_each(|v| *v = ((*v as f64 - mean) / std) as f32);
}

/// PyTorch's `clip_grad_norm_` over the actor's and the critic's gradients together: scaled by
/// max / (‖g‖ + 1e-6) when that is below 1 (0 = off).
fn clip_joint(a: &mut [f32], c: &mut [f32], max: f64) {
    if max <= 0.0 {
        return;
    }
    let norm = a
        .iter()
        .chain(c.iter())
        .map(|&g| (g as f64) * (g as f64))
        .sum::<f64>()
        .sqrt();
    let coef = max / (norm + 1e-6);
    if coef < 1.0 {
        a.iter_mut()
            .chain(c.iter_mut())
            .for_each(|g| *g = (*g as f64 * coef) as f32);
    }
}

/// The random stream of update `update`'s minibatch order (apart from the episodes' streams).
fn update_rng(seed: u64, update: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5050_4f5f_4d42_0001);
    rng.set_stream(update);
    rng
}

/// Trains from `state` until the steps budget is collected or `stop` is set.
pub fn train(
    cfg: &TrainConfig,
    state: TrainState,
    stop: &AtomicBool,
    events: Sender<Event>,
) -> Result<TrainState> {
    train_with(cfg, state, stop, events, &|p| registry_env(cfg, p))
}

/// The run's rollout buffers and its environments.
struct Run<'w> {
    cfg: &'w TrainConfig,
    envs: usize,
    slots: Vec<Slot<'w>>,
    /// Each environment's current observation, normalised (what the agents read next).
    current: Vec<Vec<f32>>,
    /// `[step][env][obs_dim]`, the observations acted on.
    obs: Vec<f32>,
    done: Vec<bool>,
    protagonist: Columns,
    adversary: Columns,
    norm: Option<ObsNorm>,
    rewards: Option<RewardScaler>,
    disturbers: Disturbers,
    rescale: Option<ActionBox>,
    claiming: bool,
    raw: Vec<f64>,
    mu: Vec<f32>,
    a_p: Vec<f64>,
    a_a: Vec<f64>,
    env_action: Vec<f64>,
    /// Stats of the last update, reported with the episodes that end in the next rollout.
    last_stats: (Option<LearnStats>, Option<LearnStats>),
}

impl Run<'_> {
    /// The agents' input for `obs`: normalised (updating the statistics) or as it is.
    fn read(&mut self, obs: &[f64], out: &mut Vec<f32>) {
        out.clear();
        match self.norm.as_mut() {
            // A frozen protagonist (the attack) reads through its statistics unchanged.
            Some(n) if self.cfg.freeze_protagonist => n.normalize_into(obs, out),
            Some(n) => n.update_and_normalize(obs, out),
            None => f32_into(obs, out),
        }
    }
}

/// [`train`] with the environments built by `make`.
fn train_with(
    cfg: &TrainConfig,
    mut state: TrainState,
    stop: &AtomicBool,
    events: Sender<Event>,
    make: &MakeEnv,
) -> Result<TrainState> {
    cfg.validate()?;
    let spec = training_spec(cfg, &world::spec(&cfg.env, &cfg.physics)?);
    let (protagonist, adversaries) = split_agents(cfg, &spec, std::mem::take(&mut state.agents))?;
    let norm = protagonist.global.params.obs_norm.clone();
    let plans: PlanCache = restored_plans(cfg, &protagonist.nets, None)?;
    let shared = Shared {
        global: Global::new(protagonist, adversaries, cfg),
        reward_stats: std::sync::Mutex::new(state.reward_stats.clone()),
    };
    let global = &shared.global;
    let ledger = Ledger::new(cfg, &state, stop, events);
    let setup = Setup {
        cfg,
        ledger: &ledger,
        global,
        plans: &plans,
        make,
    };
    let mut p = PpoAgent::new(global.protagonist_nets.clone(), &global.protagonist)?;
    let mut advs: Vec<PpoAgent> = match &global.adversary_nets {
        Some(nets) => global
            .adversaries
            .iter()
            .map(|g| PpoAgent::new(nets.clone(), g))
            .collect::<Result<_>>()?,
        None => Vec::new(),
    };
    let envs = cfg.workers * cfg.envs_per_worker;
    let per_env = cfg.ppo_rollout / envs;
    let rows = per_env * envs;
    let (obs_dim, p_dim) = (spec.obs_dim, spec.action_dim);
    let adv_dim = global
        .adversary_nets
        .as_ref()
        .map_or(0, |n| n.actor.action_dim);
    let mut run = Run {
        cfg,
        envs,
        slots: (0..envs).map(|_| Slot::idle(obs_dim)).collect(),
        current: vec![Vec::with_capacity(obs_dim); envs],
        obs: Vec::with_capacity(rows * obs_dim),
        done: Vec::with_capacity(rows),
        protagonist: Columns::new(rows, p_dim),
        adversary: Columns::new(rows, adv_dim.max(1)),
        norm,
        rewards: cfg.normalize_reward.then(|| {
            let mut s = RewardScaler::new(envs, cfg.gamma, cfg.norm_clip);
            if let Some(stats) = &state.reward_stats {
                // Restored from a checkpoint.
                s.returns = stats.clone();
            }
            s
        }),
        disturbers: Disturbers::new(cfg, &spec, !advs.is_empty()),
        rescale: spec.action.rescaling(),
        claiming: true,
        raw: Vec::with_capacity(obs_dim),
        mu: Vec::with_capacity(envs * p_dim.max(adv_dim)),
        a_p: vec![0.0; envs * p_dim],
        a_a: vec![0.0; envs * adv_dim],
        env_action: Vec::with_capacity(p_dim),
        last_stats: (None, None),
    };
    let total = cfg.steps_budget().unwrap_or(1_000_000);
    let iterations = total.div_ceil(rows as u64);
    let mut collected = state.global_steps;
    let mut iteration = collected / rows as u64;
    let mut mb = Minibatch::default();
    let mut stopped = false;
    while iteration < iterations {
        if !collect(&mut run, &setup, &shared, &mut p, &mut advs, per_env)? {
            stopped = true;
            break;
        }
        collected += rows as u64;
        let frac = match cfg.lr_schedule {
            LrSchedule::Linear => 1.0 - iteration as f64 / iterations as f64,
            LrSchedule::Constant => 1.0,
        };
        let mut rng = update_rng(cfg.seed, iteration);
        // Bootstrap values of each environment's next observation, per agent.
        let mut last = Vec::with_capacity(envs);
        for i in 0..envs {
            last.push(p.value(&run.current[i]));
        }
        gae(
            &mut run.protagonist,
            &run.done,
            &last,
            envs,
            cfg.gamma,
            cfg.gae_lambda,
        );
        let p_stats = if cfg.freeze_protagonist {
            UpdateStats::default()
        } else {
            update(
                cfg,
                &mut p,
                &global.protagonist,
                &run.obs,
                &run.protagonist,
                frac,
                &mut rng,
                &mut mb,
            )?
        };
        let mut a_stats = UpdateStats::default();
        if !advs.is_empty() {
            // One GAE pass: an episode is one member's, and its end cuts the chain; the
            // rollout's last observation is valued by the member playing it.
            last.clear();
            for i in 0..envs {
                last.push(advs[run.slots[i].disturb.member].value(&run.current[i]));
            }
            gae(
                &mut run.adversary,
                &run.done,
                &last,
                envs,
                cfg.gamma,
                cfg.gae_lambda,
            );
            let own = run.adversary.learns.clone();
            for (k, adv) in advs.iter_mut().enumerate() {
                // Each member from its own rows.
                for (l, (&o, &m)) in run
                    .adversary
                    .learns
                    .iter_mut()
                    .zip(own.iter().zip(&run.adversary.members))
                {
                    *l = o && m == k;
                }
                let g = &global.adversaries[k];
                let s = update(
                    cfg,
                    adv,
                    g,
                    &run.obs,
                    &run.adversary,
                    frac,
                    &mut rng,
                    &mut mb,
                )?;
                if s.updates > 0 {
                    a_stats = s;
                }
            }
            run.adversary.learns = own;
        }
        run.last_stats = (p_stats.learn_stats(), a_stats.learn_stats());
        for g in std::iter::once(&global.protagonist).chain(&global.adversaries) {
            g.set_obs_norm(run.norm.as_ref())?;
        }
        for a in std::iter::once(&mut p).chain(advs.iter_mut()) {
            a.local.obs_norm = run.norm.clone();
        }
        *super::lock(&shared.reward_stats)? = run.rewards.as_ref().map(|r| r.returns.clone());
        iteration += 1;
    }
    ledger.flush();
    let mut state = ledger.state(&shared)?;
    if !stopped {
        // Every step of the budget was collected and learned from: the run is complete.
        state.global_steps = state.global_steps.max(collected);
    }
    Ok(state)
}

/// One rollout: `per_env` steps of every environment. Idle slots claim and start episodes
/// (their first observation normalised); each step the protagonist and, where it plays, the
/// adversary act, the disturbers compose the actions, the environment steps and the episodes
/// that end are booked. `false`: the run is asked to stop (or has no episodes left).
fn collect<'w>(
    run: &mut Run<'w>,
    setup: &Setup<'w>,
    shared: &Shared,
    p: &mut PpoAgent,
    advs: &mut [PpoAgent],
    per_env: usize,
) -> Result<bool> {
    let cfg = run.cfg;
    let envs = run.envs;
    run.obs.clear();
    run.done.clear();
    run.protagonist.clear();
    run.adversary.clear();
    let obs_dim = p.nets.actor.mlp.input_dim();
    let p_dim = p.nets.actor.action_dim;
    let adv_dim = advs.first().map_or(0, |a| a.nets.actor.action_dim);
    let mut act_obs: Vec<f32> = Vec::with_capacity(envs * obs_dim);
    let mut row_obs: Vec<f32> = Vec::with_capacity(obs_dim);
    for _ in 0..per_env {
        // A stop is honoured at once, not at the next episode's end (episodes may be long).
        if setup.ledger.stopping() {
            return Ok(false);
        }
        // Start the episodes of idle slots.
        let idle: Vec<bool> = run.slots.iter().map(|s| !s.playing).collect();
        let started = start_episodes(
            &mut run.slots,
            &mut run.claiming,
            setup,
            None::<&mut NoPull>,
            &mut run.disturbers.planned,
        )?;
        if let Err((i, e)) = started {
            bail!("environment {i} failed at its reset: {e}");
        }
        if run.slots.iter().any(|s| !s.playing) {
            return Ok(false);
        }
        for (i, &was_idle) in idle.iter().enumerate() {
            if was_idle {
                run.raw.clear();
                run.raw.extend(run.slots[i].obs.iter().map(|&x| x as f64));
                let raw = std::mem::take(&mut run.raw);
                let mut cur = std::mem::take(&mut run.current[i]);
                run.read(&raw, &mut cur);
                run.current[i] = cur;
                run.raw = raw;
            }
        }
        act_obs.clear();
        for c in &run.current {
            act_obs.extend_from_slice(c);
        }
        run.obs.extend_from_slice(&act_obs);
        // The protagonist acts on every environment at once.
        p.act(&act_obs, envs, &mut run.mu, &mut run.protagonist.values);
        for i in 0..envs {
            let slot = &mut run.slots[i];
            let rng = (!cfg.freeze_protagonist).then_some(&mut slot.p_rng);
            let mu = run.mu[i * p_dim..(i + 1) * p_dim].to_vec();
            sample(
                p,
                &mu,
                rng,
                &mut run.protagonist,
                &mut run.a_p[i * p_dim..(i + 1) * p_dim],
            );
            run.protagonist.learns.push(slot.p_learns);
        }
        // Each environment's adversary (its episode's member) acts on its observation.
        if !advs.is_empty() {
            for i in 0..envs {
                let slot = &mut run.slots[i];
                let adv = &mut advs[slot.disturb.member];
                let mut mu = Vec::with_capacity(adv_dim);
                adv.act(&run.current[i], 1, &mut mu, &mut run.adversary.values);
                let out = &mut run.a_a[i * adv_dim..(i + 1) * adv_dim];
                sample(adv, &mu, Some(&mut slot.a_rng), &mut run.adversary, out);
                run.adversary.learns.push(slot.a_learns);
                run.adversary.members.push(slot.disturb.member);
            }
        }
        for i in 0..envs {
            let slot = &mut run.slots[i];
            let env = slot
                .env
                .as_mut()
                .expect("a playing slot has its environment");
            let a_p = &run.a_p[i * p_dim..(i + 1) * p_dim];
            let a_a = &run.a_a[i * adv_dim..(i + 1) * adv_dim];
            let (applied, adv_action) =
                run.disturbers
                    .actions(&mut slot.disturb, env.current(), a_p, a_a)?;
            let applied = match &run.rescale {
                None => applied,
                Some(b) => b.rescale_into(applied, &mut run.env_action),
            };
            let step = env.current().step(applied, adv_action)?;
            let (reward, terminated, truncated) = (step.reward, step.terminated, step.truncated);
            run.raw.clear();
            run.raw.extend_from_slice(step.obs);
            slot.ret += reward;
            slot.steps += 1;
            let r = match run.rewards.as_mut() {
                Some(s) => s.scale(i, reward, terminated),
                None => cfg.scale_reward(reward),
            } as f32;
            run.protagonist.rewards.push(r);
            run.adversary.rewards.push(-r);
            let done = terminated || truncated;
            run.done.push(done);
            let raw = std::mem::take(&mut run.raw);
            let mut cur = std::mem::take(&mut run.current[i]);
            run.read(&raw, &mut cur);
            run.raw = raw;
            // A time limit is not a terminal state: bootstrap from V(s_final).
            let boot = truncated && !terminated && cfg.truncation == Truncation::Bootstrap;
            row_obs.clear();
            row_obs.extend_from_slice(&cur);
            run.current[i] = cur;
            run.protagonist
                .bootstrap
                .push(if boot { p.value(&row_obs) } else { 0.0 });
            if !advs.is_empty() {
                let adv = &mut advs[run.slots[i].disturb.member];
                run.adversary
                    .bootstrap
                    .push(if boot { adv.value(&row_obs) } else { 0.0 });
            }
            if done {
                book(run, i, setup.ledger, shared, !advs.is_empty())?;
            }
        }
    }
    Ok(true)
}

/// Books slot `i`'s finished episode; the slot then claims the next one.
fn book(
    run: &mut Run<'_>,
    i: usize,
    ledger: &Ledger<'_>,
    shared: &Shared,
    adversary: bool,
) -> Result<()> {
    let slot = &mut run.slots[i];
    let (episode, _) = slot.episode.take().expect("a playing slot has an episode");
    slot.playing = false;
    let record = EpisodeRecord {
        episode,
        global_steps: 0,
        wall_seconds: 0.0,
        worker: 0,
        steps: slot.steps,
        protagonist_return: slot.ret,
        adversary_return: adversary.then_some(-slot.ret),
        moving_average: 0.0,
        difficulty: slot.difficulty,
        protagonist_learning: run.last_stats.0,
        adversary_learning: run.last_stats.1,
    };
    ledger.finish(record, true, shared)
}
