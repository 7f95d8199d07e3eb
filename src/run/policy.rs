//! Policy files and checkpoints (safetensors), and a loaded protagonist that acts.
//!
//! Policy file (`policy.safetensors`, spelled out in `docs/policy-format.md`): one f32 tensor per
//! layer, `{agent}.{net}.{layer}.weight` of shape [out, in] and `.bias` of shape [out], agent ∈
//! {protagonist, adversary}, net ∈ {actor, critic}, layers `hidden0`, `hidden1`, … then `mu`,
//! `sigma` (actor) or `value` (critic). Metadata gives the format version, the activation and the
//! action bounds, so that a reader needs nothing else.
//!
//! Checkpoint (`checkpoint.safetensors`, format version 2): for every agent of the training state
//! and each of its networks, the flat parameters `{agent}.{net}.params` and every tensor of the
//! network's optimiser state `{agent}.{net}.opt.{name}` (RMSProp: `ms`); the metadata lists the
//! agents and holds the run's counters. Random streams are derived from (seed, episode), so the
//! counters are the complete random state. Written and read through the agents' names and the
//! optimisers' named state only, so a new algorithm (other agents, another optimiser) needs no
//! code here. Version 1 (fixed protagonist/adversary RMSProp tensors) is refused.

use crate::algo::agents::{f32_into, sample_actions, AgentNets, AgentParams, ADVERSARY};
use crate::algo::TrainState;
use crate::env::params::EnvParams;
use crate::env::perturb::Perturbations;
use crate::nn::{Activation, Critic, GaussianActor, Mlp, Workspace};
use crate::run::config::{ActionRobust, TrainConfig};
use anyhow::{anyhow, bail, Context, Result};
use rand_chacha::ChaCha8Rng;
use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;
use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

pub const POLICY_FORMAT: &str = "ara3c-policy";
pub const CHECKPOINT_FORMAT: &str = "ara3c-checkpoint";
/// Version of the policy format (`docs/policy-format.md`).
pub const FORMAT_VERSION: &str = "1";
/// Version of the checkpoint format; checkpoints of other versions are refused.
pub const CHECKPOINT_VERSION: &str = "2";
pub const POLICY_FILE: &str = "policy.safetensors";
pub const CHECKPOINT_FILE: &str = "checkpoint.safetensors";
/// The policy of the best evaluation during training (`eval_every`), in the policy format.
pub const BEST_FILE: &str = "best.safetensors";

/// Which policy of a run directory a command plays.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum PolicyChoice {
    /// `policy.safetensors`: the policy at the end of training.
    #[default]
    Final,
    /// `best.safetensors`: the best evaluation during training.
    Best,
}

kebab_enum_text!(PolicyChoice { Final = "final", Best = "best" });

/// The run directory of a policy path: the directory itself, or the folder holding the file
/// (where a run's `config.toml` sits beside `policy.safetensors` and `best.safetensors`).
pub fn run_dir_of(path: &Path) -> std::path::PathBuf {
    if path.is_dir() {
        return path.to_path_buf();
    }
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    }
}

/// The policy file a path names: a file as it is, or in a run directory the file `choice`
/// picks. A choice given with a file is an error (it would be silently ignored), as is a run
/// without the file asked for.
pub fn policy_file(path: &Path, choice: Option<PolicyChoice>) -> Result<std::path::PathBuf> {
    if !path.is_dir() {
        if choice.is_some() {
            bail!(
                "--policy-choice applies to a run directory, but {} is a file",
                path.display()
            );
        }
        return Ok(path.to_path_buf());
    }
    Ok(match choice.unwrap_or_default() {
        PolicyChoice::Final => path.join(POLICY_FILE),
        PolicyChoice::Best => {
            let best = path.join(BEST_FILE);
            if !best.exists() {
                bail!(
                    "{} has no {BEST_FILE} (train with --eval-every N to keep the best policy)",
                    path.display()
                );
            }
            best
        }
    })
}

/// Writes `bytes` to `path` atomically: a temporary file in the same folder, flushed to disk, then
/// renamed over the target. A crash leaves either the old file or the new one, never half of one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .ok_or_else(|| anyhow!("{} is not a file path", path.display()))?;
    let tmp = dir.join(format!(
        ".{}.{}.tmp",
        name.to_string_lossy(),
        std::process::id()
    ));
    let write = || -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)?;
        if let Ok(d) = std::fs::File::open(dir) {
            let _ = d.sync_all();
        }
        Ok(())
    };
    write().map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        anyhow!("cannot write {}: {e}", path.display())
    })
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn f32_from_view(view: &TensorView<'_>, name: &str) -> Result<Vec<f32>> {
    if view.dtype() != Dtype::F32 {
        bail!("tensor `{name}` is {:?}, expected F32", view.dtype());
    }
    Ok(view
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect())
}

/// The tensors of one network in the policy format, named `{prefix}.{layer}.weight|bias`.
fn network_tensors(
    prefix: &str,
    mlp: &Mlp,
    params: &[f32],
    out: &mut Vec<(String, Vec<usize>, Vec<u8>)>,
) {
    for layer in mlp.layers() {
        let w = layer.weight_out_in(params);
        out.push((
            format!("{prefix}.{}.weight", layer.name),
            vec![layer.out_dim, layer.in_dim],
            f32_bytes(&w),
        ));
        let b = &params[layer.bias_offset..layer.bias_offset + layer.out_dim];
        out.push((
            format!("{prefix}.{}.bias", layer.name),
            vec![layer.out_dim],
            f32_bytes(b),
        ));
    }
}

fn serialize(
    tensors: &[(String, Vec<usize>, Vec<u8>)],
    metadata: HashMap<String, String>,
) -> Result<Vec<u8>> {
    let views: Vec<(String, TensorView<'_>)> = tensors
        .iter()
        .map(|(n, shape, data)| Ok((n.clone(), TensorView::new(Dtype::F32, shape.clone(), data)?)))
        .collect::<Result<_, safetensors::SafeTensorError>>()?;
    let mut bytes = safetensors::serialize(views, Some(metadata))?;
    canonicalise_header(&mut bytes)?;
    Ok(bytes)
}

/// Rewrites the JSON header with its keys sorted. `safetensors::serialize` takes the metadata as
/// a `HashMap`, whose order changes from process to process; the same weights must give the
/// same file byte for byte (reproducibility), so the header is put in one order here. The
/// content and so the length are unchanged (serde_json's maps are sorted).
fn canonicalise_header(bytes: &mut [u8]) -> Result<()> {
    let n = u64::from_le_bytes(bytes[..8].try_into()?) as usize;
    let header = &bytes[8..8 + n];
    let value: serde_json::Value = serde_json::from_slice(header)?;
    let text = serde_json::to_string(&value)?;
    if text.len() > n {
        bail!("internal error: canonical header is longer than the original");
    }
    let slot = &mut bytes[8..8 + n];
    slot[..text.len()].copy_from_slice(text.as_bytes());
    slot[text.len()..].fill(b' ');
    Ok(())
}

/// One agent as stored: its networks and weights.
#[derive(Clone, Debug, PartialEq)]
pub struct StoredAgent {
    pub nets: AgentNets,
    pub params: AgentParams,
    /// Observations the networks read stacked (metadata `obs_history`, 1 when absent): the
    /// environment must be wrapped in `ObsHistory` with this many (evaluation does so).
    pub obs_history: usize,
}

/// A policy file's contents.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyFile {
    pub protagonist: StoredAgent,
    pub adversary: Option<StoredAgent>,
    pub metadata: HashMap<String, String>,
}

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
        // know the environment's parameters.
        (
            "max_torque".to_string(),
            crate::env::registry::spec(&cfg.env, &cfg.physics)
                .map(|s| s.action_bound.to_string())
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
    write_atomic(path, &serialize(&tensors, metadata)?)
}

impl PolicyFile {
    /// The world the policy was trained on, from its metadata: environment parameters and
    /// perturbations (None for files written before ara3c recorded them, or by other tools).
    pub fn trained_world(&self) -> Result<Option<(EnvParams, Perturbations)>> {
        let (Some(physics), Some(perturb)) =
            (self.metadata.get("physics"), self.metadata.get("perturb"))
        else {
            return Ok(None);
        };
        let physics: EnvParams = toml::from_str(physics)
            .map_err(|e| anyhow!("metadata `physics` is not a TOML table ({})", e.message()))?;
        let perturb: Perturbations = toml::from_str(perturb)
            .map_err(|e| anyhow!("metadata `perturb` is not valid ({})", e.message()))?;
        Ok(Some((physics, perturb)))
    }
}

/// Metadata key of the policy file's checksum (see [`tensors_digest`]).
pub const CHECKSUM_KEY: &str = "tensors_sha256";

/// SHA-256 over every tensor, in name order: for each, its name, a 0 byte, its shape as
/// little-endian u64s, and its data. A flipped byte anywhere in the weights changes it, so
/// corruption is detected rather than guessed (NaN checks catch only some of it).
pub fn tensors_digest<'a>(
    tensors: impl IntoIterator<Item = (&'a str, &'a [usize], &'a [u8])>,
) -> String {
    use sha2::{Digest, Sha256};
    let mut sorted: Vec<_> = tensors.into_iter().collect();
    sorted.sort_by(|a, b| a.0.cmp(b.0));
    let mut h = Sha256::new();
    for (name, shape, data) in sorted {
        h.update(name.as_bytes());
        h.update([0u8]);
        for d in shape {
            h.update((*d as u64).to_le_bytes());
        }
        h.update(data);
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// A value as TOML text (for metadata, which holds strings).
fn toml_text<T: serde::Serialize>(value: &T) -> Result<String> {
    Ok(toml::to_string(value)?)
}

/// Reads one network's layers `{prefix}.hidden0…` and the heads, checking every shape.
/// One network as read from a policy file.
struct ReadNetwork {
    input: usize,
    hidden: Vec<usize>,
    head_dims: Vec<usize>,
    /// (layer name, weight [out, in], bias) in file order.
    layers: Vec<(String, Vec<f32>, Vec<f32>)>,
}

/// The widest layer a policy file may hold (the config allows the same).
const MAX_LAYER: usize = 65536;

fn read_network(st: &SafeTensors<'_>, prefix: &str, heads: &[&str]) -> Result<ReadNetwork> {
    let get = |name: &str| -> Result<(Vec<usize>, Vec<f32>)> {
        let view = st
            .tensor(name)
            .map_err(|_| anyhow!("missing tensor `{name}`"))?;
        Ok((view.shape().to_vec(), f32_from_view(&view, name)?))
    };
    let mut layers = Vec::new();
    let mut hidden = Vec::new();
    let mut input = None;
    let mut prev: Option<usize> = None;
    let mut names: Vec<String> = (0..)
        .map(|i| format!("hidden{i}"))
        .take_while(|n| st.tensor(&format!("{prefix}.{n}.weight")).is_ok())
        .collect();
    let n_hidden = names.len();
    names.extend(heads.iter().map(|h| h.to_string()));
    let mut head_dims = Vec::new();
    for (i, layer) in names.iter().enumerate() {
        let (wshape, w) = get(&format!("{prefix}.{layer}.weight"))?;
        let (bshape, b) = get(&format!("{prefix}.{layer}.bias"))?;
        let [out, inp] = wshape[..] else {
            bail!("tensor `{prefix}.{layer}.weight` has shape {wshape:?}, expected [out, in]");
        };
        if out == 0 || inp == 0 || out > MAX_LAYER || inp > MAX_LAYER {
            bail!(
                "tensor `{prefix}.{layer}.weight` has shape [{out}, {inp}]: every layer needs 1..={MAX_LAYER} units"
            );
        }
        for (name, values) in [("weight", &w), ("bias", &b)] {
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                bail!(
                    "tensor `{prefix}.{layer}.{name}` holds a non-finite value ({}) at index {i}: the file is corrupt",
                    values[i]
                );
            }
        }
        if bshape != [out] {
            bail!("tensor `{prefix}.{layer}.bias` has shape {bshape:?}, expected [{out}]");
        }
        let expected_in = if i < n_hidden {
            prev
        } else {
            hidden.last().copied().or(input)
        };
        match expected_in {
            Some(e) if e != inp => bail!(
                "tensor `{prefix}.{layer}.weight` reads {inp} inputs but the layer before has {e}"
            ),
            None => input = Some(inp),
            _ => {}
        }
        if i < n_hidden {
            hidden.push(out);
            prev = Some(out);
        } else {
            head_dims.push(out);
        }
        layers.push((layer.clone(), w, b));
    }
    let input = input.ok_or_else(|| anyhow!("network `{prefix}` has no layers"))?;
    let expected = 2 * layers.len();
    let present = st
        .names()
        .iter()
        .filter(|n| n.starts_with(&format!("{prefix}.")))
        .count();
    if present != expected {
        bail!("network `{prefix}` has {present} tensors but its layers account for {expected}: unexpected or missing hidden layers");
    }
    Ok(ReadNetwork {
        input,
        hidden,
        head_dims,
        layers,
    })
}

fn fill_params(mlp: &Mlp, layers: &[(String, Vec<f32>, Vec<f32>)]) -> Vec<f32> {
    let mut params = vec![0.0f32; mlp.param_count()];
    for (info, (_, w, b)) in mlp.layers().iter().zip(layers) {
        info.set_weight_out_in(&mut params, w);
        params[info.bias_offset..info.bias_offset + info.out_dim].copy_from_slice(b);
    }
    params
}

fn read_agent(
    st: &SafeTensors<'_>,
    agent: &str,
    meta: &HashMap<String, String>,
    activation: Activation,
) -> Result<StoredAgent> {
    let ReadNetwork {
        input: obs_dim,
        hidden: a_hidden,
        head_dims: a_heads,
        layers: a_layers,
    } = read_network(st, &format!("{agent}.actor"), &["mu", "sigma"])?;
    let ReadNetwork {
        input: c_obs,
        hidden: c_hidden,
        head_dims: c_heads,
        layers: c_layers,
    } = read_network(st, &format!("{agent}.critic"), &["value"])?;
    if a_heads[0] != a_heads[1] || c_heads[0] != 1 || c_obs != obs_dim {
        bail!("the {agent}'s tensors do not form an actor-critic (mu/sigma sizes {a_heads:?}, value size {}, inputs {obs_dim} vs {c_obs})", c_heads[0]);
    }
    let bound: f64 = meta
        .get(&format!("{agent}.action_bound"))
        .and_then(|b| b.parse().ok())
        .filter(|b: &f64| b.is_finite() && *b > 0.0)
        .ok_or_else(|| {
            anyhow!("metadata `{agent}.action_bound` is missing or not a positive number")
        })?;
    let obs_history: usize = match meta.get("obs_history") {
        None => 1,
        Some(k) => k
            .parse()
            .ok()
            .filter(|&k| k >= 1 && obs_dim % k == 0)
            .ok_or_else(|| {
                anyhow!(
                    "metadata `obs_history` is {k:?}, not a count dividing the {obs_dim} inputs"
                )
            })?,
    };
    let actor = GaussianActor::new(obs_dim, a_heads[0], &a_hidden, activation, bound);
    let critic = Critic::new(obs_dim, &c_hidden, activation);
    let params = AgentParams {
        actor: fill_params(&actor.mlp, &a_layers),
        critic: fill_params(&critic.mlp, &c_layers),
    };
    Ok(StoredAgent {
        nets: AgentNets { actor, critic },
        params,
        obs_history,
    })
}

/// Reads a policy file, or `DIR/policy.safetensors` when given a run directory.
pub fn load_policy(path: &Path) -> Result<PolicyFile> {
    load_policy_choice(path, None)
}

/// Reads a policy file, or the policy of a run directory that `choice` picks (default final):
/// see [`policy_file`].
pub fn load_policy_choice(path: &Path, choice: Option<PolicyChoice>) -> Result<PolicyFile> {
    let file = policy_file(path, choice)?;
    let bytes =
        std::fs::read(&file).with_context(|| format!("cannot read policy {}", file.display()))?;
    parse_policy(&bytes).with_context(|| format!("{} is not a valid ara3c policy", file.display()))
}

fn parse_policy(bytes: &[u8]) -> Result<PolicyFile> {
    let (_, header) =
        SafeTensors::read_metadata(bytes).map_err(|e| anyhow!("corrupt safetensors file ({e})"))?;
    let meta = header.metadata().clone().unwrap_or_default();
    if meta.get("format").map(String::as_str) != Some(POLICY_FORMAT) {
        bail!("metadata `format` is not `{POLICY_FORMAT}` (is this a checkpoint or another tool's file?)");
    }
    if meta.get("format_version").map(String::as_str) != Some(FORMAT_VERSION) {
        bail!(
            "format version {} is not supported (this ara3c reads version {FORMAT_VERSION})",
            meta.get("format_version")
                .map_or("(missing)".to_string(), |v| format!("`{v}`"))
        );
    }
    let activation: Activation = meta
        .get("activation")
        .ok_or_else(|| anyhow!("metadata `activation` is missing"))?
        .parse()
        .map_err(|e: String| anyhow!(e))?;
    let st =
        SafeTensors::deserialize(bytes).map_err(|e| anyhow!("corrupt safetensors file ({e})"))?;
    if let Some(expected) = meta.get(CHECKSUM_KEY) {
        let views: Vec<(String, TensorView<'_>)> = st.tensors();
        let digest = tensors_digest(views.iter().map(|(n, v)| (n.as_str(), v.shape(), v.data())));
        if &digest != expected {
            bail!("its tensors do not match their checksum (metadata `{CHECKSUM_KEY}`): the file is corrupt");
        }
    }
    let protagonist = read_agent(&st, "protagonist", &meta, activation)?;
    let adversary = if st.tensor("adversary.actor.mu.weight").is_ok() {
        Some(read_agent(&st, "adversary", &meta, activation)?)
    } else {
        None
    };
    Ok(PolicyFile {
        protagonist,
        adversary,
        metadata: meta,
    })
}

/// The planned adversary's current plan in a checkpoint: the block of episodes it is for
/// (metadata) and the protagonist's weights it was planned against (two tensors).
const PLAN_BLOCK: &str = "plan_block";
const PLAN_ACTOR: &str = "planned_adversary.against.actor";
const PLAN_CRITIC: &str = "planned_adversary.against.critic";

fn param_name(agent: &str, net: &str) -> String {
    format!("{agent}.{net}.params")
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
    for agent in &state.agents {
        for (net, params, opt) in agent.global.networks() {
            push(param_name(agent.name, net), params);
            for (name, values) in opt.state() {
                push(opt_name(agent.name, net, name), values);
            }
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
        crate::run::config::check_resume_compatible(&trained, cfg).map_err(|e| {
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
        };
        state.plan = Some((block, against));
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

/// A protagonist (or adversary) ready to act.
pub struct Actor {
    pub agent: StoredAgent,
    ws: Workspace<f32>,
    critic_ws: Workspace<f32>,
    obs: Vec<f32>,
    mu: Vec<f32>,
    sigma: Vec<f32>,
    actions: Vec<f32>,
}

impl Actor {
    pub fn new(agent: StoredAgent) -> Self {
        let dim = agent.nets.actor.action_dim;
        Actor {
            ws: Workspace::new(&agent.nets.actor.mlp),
            critic_ws: Workspace::new(&agent.nets.critic.mlp),
            obs: Vec::new(),
            mu: vec![0.0; dim],
            sigma: vec![0.0; dim],
            actions: Vec::with_capacity(dim),
            agent,
        }
    }

    pub fn obs_dim(&self) -> usize {
        self.agent.nets.actor.mlp.input_dim()
    }

    pub fn action_dim(&self) -> usize {
        self.agent.nets.actor.action_dim
    }

    /// μ(s) (deterministic, `rng` = None) or a sample of π(·|s) clipped to the bound.
    pub fn act(&mut self, obs: &[f64], rng: Option<&mut ChaCha8Rng>, out: &mut [f64]) {
        self.obs.clear();
        f32_into(obs, &mut self.obs);
        let actor = &self.agent.nets.actor;
        actor.act(
            &self.agent.params.actor,
            &self.obs,
            &mut self.ws,
            &mut self.mu,
            &mut self.sigma,
        );
        self.actions.clear();
        sample_actions(
            &self.mu,
            &self.sigma,
            actor.bound as f32,
            rng,
            &mut self.actions,
        );
        for (o, &a) in out.iter_mut().zip(&self.actions) {
            *o = a as f64;
        }
    }

    /// V(s) of the agent's critic.
    pub fn value(&mut self, obs: &[f64]) -> f64 {
        self.obs.clear();
        f32_into(obs, &mut self.obs);
        self.agent
            .nets
            .critic
            .value(&self.agent.params.critic, &self.obs, &mut self.critic_ws) as f64
    }
}

/// The SHA-256 digest of `bytes` as lowercase hex: policies' checksums and the fingerprints that
/// key cached results.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::{Digest, Sha256};
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}
