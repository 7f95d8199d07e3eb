//! Fine-tuning: a run that starts from another run's trained agents (`init_from`), usually on
//! another environment — the paper's sim-to-real step (1500 episodes in simulation, then 300 on
//! the rig, §4.4).
//!
//! Why here and not in the algorithm: the algorithm trains whatever [`TrainState`] it is given;
//! which weights a run starts from is the run directory's business, like resuming. The origin's
//! *checkpoint* is read (not its policy file), because it holds the critics too: a fine-tuning
//! that starts with a trained critic does not waste its first episodes relearning the values.
//! The optimisers start fresh (an assumption: the original code's rig fine-tuning is silent on
//! it, and the accumulators of another task's gradients would scale the first steps arbitrarily).

use crate::algo::{self, TrainState};
use crate::config::TrainConfig;
use crate::env::{ActionBox, EnvSpec};
use crate::run::policy::{self, sha256_hex, CHECKPOINT_FILE};
use crate::run::read_run_config;
use crate::world;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The file a fine-tuning run writes to say where it started.
pub const ORIGIN_FILE: &str = "origin.json";

/// What a fine-tuning run records of its origin.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Origin {
    /// The origin run directory, as the config names it.
    pub run: String,
    /// The environment it was trained on.
    pub env: String,
    /// Episodes it had finished when its checkpoint was taken.
    pub episodes: usize,
    /// SHA-256 of the checkpoint file the weights came from.
    pub checkpoint_sha256: String,
    /// The agents whose weights were taken (the others start fresh).
    pub agents: Vec<String>,
}

/// The state a run with `init_from` starts from: `cfg`'s fresh state with every agent the
/// origin also has replaced by the origin's trained weights. The shapes must match: an
/// environment with other observation or action sizes, or other network sizes, is refused in
/// one line that says which.
pub fn initial_state(cfg: &TrainConfig, spec: &EnvSpec) -> Result<(TrainState, Origin)> {
    let dir = Path::new(&cfg.init_from);
    let origin_cfg =
        read_run_config(dir).with_context(|| format!("init_from {}", dir.display()))?;
    let origin_spec = world::spec(&origin_cfg.env, &origin_cfg.physics)
        .with_context(|| format!("init_from {}: its environment", dir.display()))?;
    for (what, theirs, ours) in [
        ("observation size", origin_spec.obs_dim, spec.obs_dim),
        ("action size", origin_spec.action_dim, spec.action_dim),
        (
            "adversary action size",
            origin_spec.adversary_dim,
            spec.adversary_dim,
        ),
        (
            "observation history",
            origin_cfg.obs_history,
            cfg.obs_history,
        ),
    ] {
        if theirs != ours {
            bail!(
                "cannot fine-tune {} ({}) on {}: its {what} is {theirs}, {}'s is {ours}",
                dir.display(),
                origin_cfg.env,
                cfg.env,
                cfg.env
            );
        }
    }
    if origin_spec.action != spec.action {
        bail!(
            "cannot fine-tune {} ({}) on {}: its protagonist acts in [{}] to [{}], {} expects [{}] to [{}]",
            dir.display(),
            origin_cfg.env,
            cfg.env,
            ActionBox::join(&origin_spec.action.low),
            ActionBox::join(&origin_spec.action.high),
            cfg.env,
            ActionBox::join(&spec.action.low),
            ActionBox::join(&spec.action.high),
        );
    }
    let ckpt = dir.join(CHECKPOINT_FILE);
    if !ckpt.exists() {
        bail!(
            "{} has no {CHECKPOINT_FILE}: fine-tuning starts from a run's checkpoint (its critics as well as its policy)",
            dir.display()
        );
    }
    let bytes = std::fs::read(&ckpt).with_context(|| format!("cannot read {}", ckpt.display()))?;
    let trained = policy::load_checkpoint(
        &ckpt,
        &origin_cfg,
        algo::initial_state(&origin_cfg, &origin_spec),
    )?;
    let mut state = algo::initial_state(cfg, spec);
    let mut taken = vec![];
    for agent in &mut state.agents {
        let Some(from) = trained.agent(agent.name) else {
            continue;
        };
        if from.nets != agent.nets {
            bail!(
                "cannot fine-tune {}: its {} networks (hidden layers: actor {:?}, critic {:?}) differ from this run's (actor {:?}, critic {:?}) or their activation does; keep actor_hidden, critic_hidden and activation as the origin had them",
                dir.display(),
                agent.name,
                from.nets.actor.mlp.hidden(),
                from.nets.critic.mlp.hidden(),
                agent.nets.actor.mlp.hidden(),
                agent.nets.critic.mlp.hidden(),
            );
        }
        agent.global.params = from.global.params.clone();
        taken.push(agent.name.to_string());
    }
    if !taken.iter().any(|n| n == crate::algo::agents::PROTAGONIST) {
        bail!("{} holds no protagonist to fine-tune", dir.display());
    }
    let origin = Origin {
        run: cfg.init_from.clone(),
        env: origin_cfg.env.clone(),
        episodes: trained.next_episode,
        checkpoint_sha256: sha256_hex(&bytes),
        agents: taken,
    };
    Ok((state, origin))
}
