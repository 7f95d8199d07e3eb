//! The global network as the workers share it ([`Global`]: every agent), each agent behind a
//! lock (the default), or, with `hogwild = true`, lock-free as in the original A3C paper (Mnih et al. 2016, §4: "we
//! perform updates asynchronously without locking", after Recht et al. 2011, Hogwild!).
//!
//! Why atomics and not an unsafe racy cell: two workers writing the same `f32`s without
//! synchronisation is a data race, which Rust (like C++) makes undefined behaviour that the
//! optimiser may exploit. Each weight and each RMSProp accumulator is an `AtomicU32` holding
//! the `f32`'s bits, read and written with `Ordering::Relaxed`: on x86-64 and AArch64 that is a
//! plain load or store, with no fence and no locked instruction, so the races Hogwild accepts
//! (an update built on weights another worker is changing; one of two simultaneous writes of
//! a weight lost) are defined behaviour. The price is that LLVM does not vectorise atomic
//! accesses: an update copies the weights and accumulators into the worker's buffers with
//! scalar loads, runs the same RMSProp kernel as the locked path on them, and stores them
//! back with scalar stores.
//!
//! With one worker nothing races, and the Hogwild update is the locked one bit for bit: the
//! same kernel (`RmsProp::step` and `step_into` share one per-weight function) on the same
//! numbers (`tests/train.rs`: `hogwild_with_one_worker_is_the_locked_run_bit_for_bit`).

use super::agents::{Agent, AgentNets, AgentOptimizer, AgentParams, GlobalAgent, PROTAGONIST};
use super::lock;
use crate::config::TrainConfig;
use crate::nn::norm::ObsNorm;
use crate::nn::optim::RmsProp;
use anyhow::Result;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::sync::Mutex;

/// The global network as the workers share it, one lock per agent (or none: `hogwild`).
pub(super) struct Global {
    pub protagonist: SharedAgent,
    /// The adversaries (none for A3C, one for AR-A3C, n for a population).
    pub adversaries: Vec<SharedAgent>,
    /// The agents' architectures and names, for the snapshots.
    pub protagonist_nets: AgentNets,
    pub adversary_nets: Option<AgentNets>,
    adversary_names: Vec<&'static str>,
}

impl Global {
    /// The protagonist and the adversaries of a state, shared as `cfg` says (see
    /// [`SharedAgent::new`]). The adversaries share one architecture.
    pub fn new(protagonist: Agent, adversaries: Vec<Agent>, cfg: &TrainConfig) -> Self {
        Global {
            protagonist: SharedAgent::new(protagonist.global, cfg),
            protagonist_nets: protagonist.nets,
            adversary_nets: adversaries.first().map(|a| a.nets.clone()),
            adversary_names: adversaries.iter().map(|a| a.name).collect(),
            adversaries: adversaries
                .into_iter()
                .map(|a| SharedAgent::new(a.global, cfg))
                .collect(),
        }
    }

    /// Every agent now, weights and optimisers, protagonist first: what a checkpoint holds.
    pub fn agents(&self) -> Result<Vec<Agent>> {
        let mut agents = vec![Agent {
            name: PROTAGONIST,
            nets: self.protagonist_nets.clone(),
            global: self.protagonist.get()?,
        }];
        if let Some(nets) = &self.adversary_nets {
            for (name, adv) in self.adversary_names.iter().copied().zip(&self.adversaries) {
                agents.push(Agent {
                    name,
                    nets: nets.clone(),
                    global: adv.get()?,
                });
            }
        }
        Ok(agents)
    }

    /// Every agent's weights now, without optimiser state: what an evaluation plays.
    pub fn weights(&self) -> Result<Vec<(&'static str, AgentNets, AgentParams)>> {
        let mut agents = vec![(
            PROTAGONIST,
            self.protagonist_nets.clone(),
            self.protagonist.params()?,
        )];
        if let Some(nets) = &self.adversary_nets {
            for (name, adv) in self.adversary_names.iter().copied().zip(&self.adversaries) {
                agents.push((name, nets.clone(), adv.params()?));
            }
        }
        Ok(agents)
    }
}

/// The RMSProp state of a network Hogwild shares (validation keeps Hogwild to RMSProp).
fn rmsprop(opt: &AgentOptimizer) -> &RmsProp<f32> {
    opt.rmsprop()
        .expect("hogwild = true trains with RMSProp (validated)")
}

/// One agent of the global network, shared by the workers.
pub(super) enum SharedAgent {
    /// Behind one lock: an update (RMSProp and the copy-back) is atomic.
    Locked(Box<Mutex<GlobalAgent>>),
    /// Per-weight atomics, no lock: updates may interleave (Hogwild).
    Hogwild(Box<HogwildAgent>),
}

/// A flat `f32` vector that workers read and write without a lock.
struct Floats(Vec<AtomicU32>);

impl Floats {
    fn new(v: &[f32]) -> Self {
        Floats(v.iter().map(|x| AtomicU32::new(x.to_bits())).collect())
    }

    fn load_into(&self, out: &mut [f32]) {
        assert_eq!(out.len(), self.0.len(), "parameter count");
        for (o, a) in out.iter_mut().zip(&self.0) {
            *o = f32::from_bits(a.load(Ordering::Relaxed));
        }
    }

    fn store(&self, v: &[f32]) {
        assert_eq!(v.len(), self.0.len(), "parameter count");
        for (a, x) in self.0.iter().zip(v) {
            a.store(x.to_bits(), Ordering::Relaxed);
        }
    }

    fn to_vec(&self) -> Vec<f32> {
        let mut v = vec![0.0; self.0.len()];
        self.load_into(&mut v);
        v
    }
}

/// A network's weights and its RMSProp accumulator, in atomics.
struct HogwildNet {
    params: Floats,
    ms: Floats,
    /// The optimiser's learning rate as last set (`f64` bits), as a locked optimiser keeps it.
    lr: AtomicU64,
    decay: f64,
    eps: f64,
}

impl HogwildNet {
    fn new(params: &[f32], opt: &RmsProp<f32>) -> Self {
        HogwildNet {
            params: Floats::new(params),
            ms: Floats::new(&opt.ms),
            lr: AtomicU64::new(opt.lr.to_bits()),
            decay: opt.decay,
            eps: opt.eps,
        }
    }

    fn optimizer(&self) -> RmsProp<f32> {
        RmsProp {
            lr: f64::from_bits(self.lr.load(Ordering::Relaxed)),
            decay: self.decay,
            eps: self.eps,
            ms: self.ms.to_vec(),
        }
    }

    /// One RMSProp step from `grads` on the shared weights, without a lock; `local` ends with
    /// the weights written. `opt` is the worker's scratch optimiser (its `ms` is overwritten).
    fn step(&self, lr: Option<f64>, grads: &[f32], opt: &mut RmsProp<f32>, local: &mut [f32]) {
        if let Some(lr) = lr {
            self.lr.store(lr.to_bits(), Ordering::Relaxed);
        }
        opt.lr = f64::from_bits(self.lr.load(Ordering::Relaxed));
        self.params.load_into(local);
        self.ms.load_into(&mut opt.ms);
        opt.step(local, grads);
        self.params.store(local);
        self.ms.store(&opt.ms);
    }
}

/// An agent's two networks in atomics ([`SharedAgent::Hogwild`]).
pub(super) struct HogwildAgent {
    actor: HogwildNet,
    critic: HogwildNet,
}

/// A worker's scratch optimisers for Hogwild updates (the accumulators are copied in and out).
pub(super) struct Scratch {
    actor: RmsProp<f32>,
    critic: RmsProp<f32>,
}

impl SharedAgent {
    /// `agent` shared behind a lock, or in atomics when `cfg.hogwild`.
    pub fn new(agent: GlobalAgent, cfg: &TrainConfig) -> Self {
        if cfg.hogwild {
            SharedAgent::Hogwild(Box::new(HogwildAgent {
                actor: HogwildNet::new(&agent.params.actor, rmsprop(&agent.actor_opt)),
                critic: HogwildNet::new(&agent.params.critic, rmsprop(&agent.critic_opt)),
            }))
        } else {
            SharedAgent::Locked(Box::new(Mutex::new(agent)))
        }
    }

    /// The agent now: weights and optimisers. Under Hogwild it may hold part of an update
    /// another worker is writing (as any worker's read of the weights may).
    pub fn get(&self) -> Result<GlobalAgent> {
        Ok(match self {
            SharedAgent::Locked(m) => lock(m)?.clone(),
            SharedAgent::Hogwild(h) => GlobalAgent {
                params: AgentParams {
                    actor: h.actor.params.to_vec(),
                    critic: h.critic.params.to_vec(),
                    obs_norm: None,
                },
                actor_opt: AgentOptimizer::RmsProp(h.actor.optimizer()),
                critic_opt: AgentOptimizer::RmsProp(h.critic.optimizer()),
            },
        })
    }

    /// The weights now (see [`SharedAgent::get`]).
    pub fn params(&self) -> Result<AgentParams> {
        Ok(match self {
            SharedAgent::Locked(m) => lock(m)?.params.clone(),
            SharedAgent::Hogwild(h) => AgentParams {
                actor: h.actor.params.to_vec(),
                critic: h.critic.params.to_vec(),
                obs_norm: None,
            },
        })
    }

    /// Copies the weights into a worker's local networks.
    pub fn pull(&self, local: &mut AgentParams) -> Result<()> {
        match self {
            SharedAgent::Locked(m) => {
                let g = lock(m)?;
                local.actor.copy_from_slice(&g.params.actor);
                local.critic.copy_from_slice(&g.params.critic);
            }
            SharedAgent::Hogwild(h) => {
                h.actor.params.load_into(&mut local.actor);
                h.critic.params.load_into(&mut local.critic);
            }
        }
        Ok(())
    }

    /// Sets the observation normaliser the agent's weights are read through (PPO, locked).
    pub fn set_obs_norm(&self, norm: Option<&ObsNorm>) -> Result<()> {
        if let SharedAgent::Locked(m) = self {
            lock(m)?.params.obs_norm = norm.cloned();
        }
        Ok(())
    }

    /// A worker's scratch for [`SharedAgent::apply`] (None when locked: nothing to copy).
    pub fn scratch(&self) -> Option<Scratch> {
        match self {
            SharedAgent::Locked(_) => None,
            SharedAgent::Hogwild(h) => Some(Scratch {
                actor: h.actor.optimizer(),
                critic: h.critic.optimizer(),
            }),
        }
    }

    /// One RMSProp step of both networks from a worker's gradients, the new weights copied
    /// into `local`. `lr` = (actor, critic) rates to set first (the learning-rate schedule's);
    /// None leaves them as they are. `scratch` is [`SharedAgent::scratch`]'s.
    pub fn apply(
        &self,
        lr: Option<(f64, f64)>,
        actor_grads: &[f32],
        critic_grads: &[f32],
        local: &mut AgentParams,
        scratch: Option<&mut Scratch>,
    ) -> Result<()> {
        match self {
            SharedAgent::Locked(m) => {
                let mut g = lock(m)?;
                let GlobalAgent {
                    params,
                    actor_opt,
                    critic_opt,
                } = &mut *g;
                if let Some((a, c)) = lr {
                    actor_opt.set_lr(a);
                    critic_opt.set_lr(c);
                }
                actor_opt.step_into(&mut params.actor, actor_grads, &mut local.actor);
                critic_opt.step_into(&mut params.critic, critic_grads, &mut local.critic);
            }
            SharedAgent::Hogwild(h) => {
                let mut own = None;
                let s = match scratch {
                    Some(s) => s,
                    None => own.insert(self.scratch().expect("a Hogwild agent has scratch")),
                };
                let (a, c) = (lr.map(|l| l.0), lr.map(|l| l.1));
                h.actor.step(a, actor_grads, &mut s.actor, &mut local.actor);
                h.critic
                    .step(c, critic_grads, &mut s.critic, &mut local.critic);
            }
        }
        Ok(())
    }
}
