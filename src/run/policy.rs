//! A run's policy and checkpoint files: the policy written with the run's metadata (its
//! config's environment, world and method), and checkpoints (`checkpoint.safetensors`, format
//! version 2): for every agent of the training state and each of its networks, the flat
//! parameters `{agent}.{net}.params` and every tensor of the network's optimiser state
//! `{agent}.{net}.opt.{name}` (RMSProp: `ms`); the metadata lists the agents and holds the
//! run's counters. Random streams are derived from (seed, episode), so the counters are the
//! complete random state. Written and read through the agents' names and the optimisers' named
//! state only, so a new algorithm (other agents, another optimiser) needs no code here.
//! Version 1 (fixed protagonist/adversary RMSProp tensors) is refused.
//!
//! Everything about the policy format itself (reading, acting) is [`crate::policy`], re-exported
//! here so that `run::policy::…` names every file of a run.

pub use crate::policy::*;

use crate::algo::TrainState;
use crate::config::{ActionRobust, TrainConfig};
use crate::env::ActionBox;
use crate::nn::norm::RunningMeanStd;
use crate::policy::file::{
    agent_extras, f32_bytes, f32_from_view, network_tensors, serialize, toml_text,
};
use anyhow::{anyhow, bail, Context, Result};
use safetensors::SafeTensors;
use std::collections::HashMap;
use std::path::Path;

/// Saves the agents of a run as a policy file: each `(name, networks, weights)`, by its name
/// (the format knows `protagonist` and `adversary`).
pub fn save_policy(
    path: &Path,
    agents: &[(&str, &AgentNets, &AgentParams)],
    cfg: &TrainConfig,
) -> Result<()> {
    save_policy_with(path, agents, cfg, &[])
}

/// [`save_policy`] with more metadata entries (`best.safetensors` records the evaluation that
/// chose it, so that a resumed run compares against it).
pub fn save_policy_with(
    path: &Path,
    agents: &[(&str, &AgentNets, &AgentParams)],
    cfg: &TrainConfig,
    extra: &[(String, String)],
) -> Result<()> {
    let Some((_, first, _)) = agents.first() else {
        bail!("a policy file needs at least one agent");
    };
    let mut tensors = Vec::new();
    let spec = crate::world::spec(&cfg.env, &cfg.physics).ok();
    let mut metadata = HashMap::from([
        ("format".to_string(), POLICY_FORMAT.to_string()),
        ("format_version".to_string(), FORMAT_VERSION.to_string()),
        (
            "activation".to_string(),
            first.actor.mlp.activation().name().to_string(),
        ),
        ("sigma_floor".to_string(), "1e-4".to_string()),
        ("env".to_string(), cfg.env.clone()),
        ("algo".to_string(), cfg.algo.to_string()),
        (
            "ara3c_version".to_string(),
            env!("CARGO_PKG_VERSION").to_string(),
        ),
        // The protagonist's bound (the pendulum's max torque), from the spec: the file does not
        // know the environment's parameters. Its action box follows.
        (
            "max_torque".to_string(),
            spec.as_ref()
                .map(|s| s.action_bound().to_string())
                .unwrap_or_default(),
        ),
        ("difficulty".to_string(), cfg.difficulty.to_string()),
    ]);
    for &(agent, nets, params) in agents {
        network_tensors(
            &format!("{agent}.actor"),
            &nets.actor.mlp,
            &params.actor,
            &mut tensors,
        );
        network_tensors(
            &format!("{agent}.critic"),
            &nets.critic.mlp,
            &params.critic,
            &mut tensors,
        );
        metadata.insert(
            format!("{agent}.action_bound"),
            nets.actor.bound.to_string(),
        );
        agent_extras(agent, nets, params, &mut tensors, &mut metadata);
    }
    if let Some(s) = &spec {
        metadata.insert("action_low".to_string(), ActionBox::join(&s.action.low));
        metadata.insert("action_high".to_string(), ActionBox::join(&s.action.high));
    }
    metadata.extend(extra.iter().cloned());
    if agents.iter().any(|(name, _, _)| *name == ADVERSARY) {
        let scale = match cfg.action_robust {
            ActionRobust::None => {
                "the adversary's action in [-1, 1] is multiplied by difficulty * max_torque"
                    .to_string()
            }
            ActionRobust::Pr => format!(
                "action-robust (pr): the adversary acts in the protagonist's action space; with probability alpha = {} its action replaces the protagonist's",
                cfg.alpha
            ),
            ActionRobust::Nr => format!(
                "action-robust (nr): the adversary acts in the protagonist's action space; the applied action is (1 - alpha) * a + alpha * adversary, alpha = {}",
                cfg.alpha
            ),
        };
        metadata.insert("adversary.action_scale".to_string(), scale);
    }
    // The robust-training options, only when set: a default run's file is unchanged.
    let adversaries = agents
        .iter()
        .filter(|(name, _, _)| name.starts_with(ADVERSARY))
        .count();
    if adversaries > 1 {
        metadata.insert("adversaries".to_string(), adversaries.to_string());
    }
    if cfg.action_robust != ActionRobust::None {
        metadata.insert("action_robust".to_string(), cfg.action_robust.to_string());
        metadata.insert("alpha".to_string(), cfg.alpha.to_string());
    }
    if cfg.obs_history > 1 {
        metadata.insert("obs_history".to_string(), cfg.obs_history.to_string());
    }
    // What the policy was trained on, so a file copied out of its run still evaluates on the
    // right world (`eval` uses these when no config.toml is beside the file).
    let resolved = cfg.resolved()?;
    metadata.insert("physics".to_string(), toml_text(&resolved.physics)?);
    metadata.insert("perturb".to_string(), toml_text(&resolved.perturb)?);
    let views: Vec<(&str, &[usize], &[u8])> = tensors
        .iter()
        .map(|(n, shape, data)| (n.as_str(), shape.as_slice(), data.as_slice()))
        .collect();
    metadata.insert(CHECKSUM_KEY.to_string(), tensors_digest(views));
    let digest = metadata_digest(&metadata);
    metadata.insert(METADATA_CHECKSUM_KEY.to_string(), digest);
    write_atomic(path, &serialize(&tensors, metadata)?)
}

/// The planned adversary's current plan in a checkpoint: the block of episodes it is for
/// (metadata) and the protagonist's weights it was planned against (two tensors).
const PLAN_BLOCK: &str = "plan_block";
const PLAN_ACTOR: &str = "planned_adversary.against.actor";
const PLAN_CRITIC: &str = "planned_adversary.against.critic";

fn param_name(agent: &str, net: &str) -> String {
    format!("{agent}.{net}.params")
}

/// PPO's reward scaler in a checkpoint: the return's mean and variance (tensors) and count.
const REWARD_MEAN: &str = "reward_stats.mean";
const REWARD_VAR: &str = "reward_stats.var";
const REWARD_COUNT: &str = "reward_stats.count";

fn norm_name(agent: &str, part: &str) -> String {
    format!("{agent}.obs_norm.{part}")
}

fn opt_name(agent: &str, net: &str, state: &str) -> String {
    format!("{agent}.{net}.opt.{state}")
}

/// Saves a checkpoint of the training state: every agent's networks and optimiser state.
pub fn save_checkpoint(path: &Path, state: &TrainState, cfg: &TrainConfig) -> Result<()> {
    let mut tensors = Vec::new();
    let mut push = |name: String, values: &[f32]| {
        tensors.push((name, vec![values.len()], f32_bytes(values)));
    };
    let mut norm_counts = Vec::new();
    for agent in &state.agents {
        for (net, params, opt) in agent.global.networks() {
            push(param_name(agent.name, net), params);
            for (name, values) in opt.state() {
                push(opt_name(agent.name, net, name), values);
            }
        }
        // PPO's observation statistics: part of the training state.
        if let Some(n) = &agent.global.params.obs_norm {
            let f32s = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
            push(norm_name(agent.name, "mean"), &f32s(&n.stats.mean));
            push(norm_name(agent.name, "var"), &f32s(&n.stats.var));
            norm_counts.push((
                norm_name(agent.name, "count"),
                format!("{:?}", n.stats.count),
            ));
        }
    }
    if let Some((_, against)) = &state.plan {
        push(PLAN_ACTOR.to_string(), &against.actor);
        push(PLAN_CRITIC.to_string(), &against.critic);
    }
    let metadata = HashMap::from([
        ("format".to_string(), CHECKPOINT_FORMAT.to_string()),
        ("format_version".to_string(), CHECKPOINT_VERSION.to_string()),
        ("algo".to_string(), cfg.algo.to_string()),
        ("agents".to_string(), state.agent_names()),
        ("next_episode".to_string(), state.next_episode.to_string()),
        ("global_steps".to_string(), state.global_steps.to_string()),
        (
            "moving_average".to_string(),
            state
                .moving_average
                .map_or("none".to_string(), |m| format!("{m:?}")),
        ),
        (
            "wall_seconds".to_string(),
            format!("{:?}", state.wall_seconds),
        ),
        ("seed".to_string(), cfg.seed.to_string()),
        (
            "ara3c_version".to_string(),
            env!("CARGO_PKG_VERSION").to_string(),
        ),
        (
            "config".to_string(),
            cfg.resolved()
                .map(|c| c.to_toml())
                .unwrap_or_else(|_| cfg.to_toml()),
        ),
    ]);
    let mut metadata = metadata;
    metadata.extend(norm_counts);
    if let Some(r) = &state.reward_stats {
        push(REWARD_MEAN.to_string(), &[r.mean[0] as f32]);
        push(REWARD_VAR.to_string(), &[r.var[0] as f32]);
        metadata.insert(REWARD_COUNT.to_string(), format!("{:?}", r.count));
    }
    if let Some((block, _)) = &state.plan {
        metadata.insert(PLAN_BLOCK.to_string(), block.to_string());
    }
    if let Some(d) = state.difficulty {
        // The adaptive curriculum's current D: part of the run's state.
        metadata.insert("difficulty".to_string(), format!("{d:?}"));
    }
    write_atomic(path, &serialize(&tensors, metadata)?)
}

/// Reads a checkpoint into `fresh`, the config's initial state (its agents, network sizes and
/// optimisers say what the file must hold), checking the seed too.
pub fn load_checkpoint(path: &Path, cfg: &TrainConfig, fresh: TrainState) -> Result<TrainState> {
    let bytes = std::fs::read(path)
        .with_context(|| format!("cannot read checkpoint {}", path.display()))?;
    parse_checkpoint(&bytes, cfg, fresh)
        .with_context(|| format!("checkpoint {} is unusable", path.display()))
}

fn parse_checkpoint(bytes: &[u8], cfg: &TrainConfig, mut state: TrainState) -> Result<TrainState> {
    let (_, header) =
        SafeTensors::read_metadata(bytes).map_err(|e| anyhow!("corrupt safetensors file ({e})"))?;
    let meta = header.metadata().clone().unwrap_or_default();
    if meta.get("format").map(String::as_str) != Some(CHECKPOINT_FORMAT) {
        bail!("metadata `format` is not `{CHECKPOINT_FORMAT}`");
    }
    let field = |k: &str| {
        meta.get(k)
            .ok_or_else(|| anyhow!("metadata `{k}` is missing"))
    };
    let version = field("format_version")?;
    if version != CHECKPOINT_VERSION {
        bail!(
            "it is checkpoint format version {version}, but this ara3c reads version {CHECKPOINT_VERSION}: \
             finish the run with the ara3c that started it, or start it again"
        );
    }
    if field("seed")? != &cfg.seed.to_string() {
        bail!(
            "it was written with seed {} but the config says {}",
            field("seed")?,
            cfg.seed
        );
    }
    // The config the checkpoint was trained with: a config.toml edited since is refused.
    if let Some(text) = meta.get("config") {
        let trained = TrainConfig::from_toml_str(text)
            .map_err(|e| anyhow!("metadata `config` is not a training config ({e})"))?;
        crate::config::check_resume_compatible(&trained, cfg).map_err(|e| {
            anyhow!(
                "{e:#} (config.toml no longer matches the config this checkpoint was trained with)"
            )
        })?;
    }
    if field("agents")? != &state.agent_names() {
        bail!(
            "it holds the agents {} but algo = {} trains {}",
            field("agents")?,
            cfg.algo,
            state.agent_names()
        );
    }
    let st =
        SafeTensors::deserialize(bytes).map_err(|e| anyhow!("corrupt safetensors file ({e})"))?;
    let read = |name: &str, len: usize| -> Result<Vec<f32>> {
        let view = st
            .tensor(name)
            .map_err(|_| anyhow!("missing tensor `{name}`"))?;
        let v = f32_from_view(&view, name)?;
        if v.len() != len {
            bail!(
                "tensor `{name}` holds {} values but the config's network needs {len}",
                v.len()
            );
        }
        if v.iter().any(|x| !x.is_finite()) {
            bail!("tensor `{name}` holds non-finite values");
        }
        Ok(v)
    };
    let mut expected = 0;
    for agent in &mut state.agents {
        for (net, params, opt) in agent.global.networks_mut() {
            *params = read(&param_name(agent.name, net), params.len())?;
            let layout: Vec<(&str, usize)> =
                opt.state().iter().map(|(n, v)| (*n, v.len())).collect();
            for (name, len) in layout {
                let tensor = opt_name(agent.name, net, name);
                let values = read(&tensor, len)?;
                opt.load_state(name, &values)
                    .map_err(|e| anyhow!("tensor `{tensor}`: {e}"))?;
                expected += 1;
            }
            expected += 1;
        }
        if let Some(n) = agent.global.params.obs_norm.as_mut() {
            let dim = n.dim();
            let f64s = |v: Vec<f32>| v.into_iter().map(f64::from).collect();
            n.stats.mean = f64s(read(&norm_name(agent.name, "mean"), dim)?);
            n.stats.var = f64s(read(&norm_name(agent.name, "var"), dim)?);
            let key = norm_name(agent.name, "count");
            n.stats.count = field(&key)?
                .parse()
                .map_err(|_| anyhow!("metadata `{key}` is not a number"))?;
            n.check(dim).map_err(|e| anyhow!("{}: {e}", agent.name))?;
            expected += 2;
        }
    }
    if meta.contains_key(PLAN_BLOCK) {
        let block = field(PLAN_BLOCK)?
            .parse()
            .map_err(|_| anyhow!("metadata `{PLAN_BLOCK}` is not a count"))?;
        let p = &state.agents[0].global;
        let (actor_len, critic_len) = (p.params.actor.len(), p.params.critic.len());
        let against = AgentParams {
            actor: read(PLAN_ACTOR, actor_len)?,
            critic: read(PLAN_CRITIC, critic_len)?,
            obs_norm: None,
        };
        state.plan = Some((block, against));
        expected += 2;
    }
    if meta.contains_key(REWARD_COUNT) {
        let count: f64 = field(REWARD_COUNT)?
            .parse()
            .map_err(|_| anyhow!("metadata `{REWARD_COUNT}` is not a number"))?;
        state.reward_stats = Some(RunningMeanStd {
            mean: vec![read(REWARD_MEAN, 1)?[0] as f64],
            var: vec![read(REWARD_VAR, 1)?[0] as f64],
            count,
        });
        expected += 2;
    }
    if st.len() != expected {
        bail!(
            "it holds {} tensors but the config's agents account for {expected}",
            st.len()
        );
    }
    let parse_num = |k: &str| -> Result<f64> {
        field(k)?
            .parse::<f64>()
            .map_err(|_| anyhow!("metadata `{k}` is not a number"))
    };
    state.next_episode = field("next_episode")?
        .parse()
        .map_err(|_| anyhow!("metadata `next_episode` is not a count"))?;
    state.global_steps = field("global_steps")?
        .parse()
        .map_err(|_| anyhow!("metadata `global_steps` is not a count"))?;
    state.moving_average = match field("moving_average")?.as_str() {
        "none" => None,
        _ => Some(parse_num("moving_average")?),
    };
    state.wall_seconds = parse_num("wall_seconds")?;
    if meta.contains_key("difficulty") {
        state.difficulty = Some(parse_num("difficulty")?);
    } else if state.difficulty.is_some() {
        bail!("metadata `difficulty` (the adaptive curriculum's D) is missing");
    }
    Ok(state)
}
