//! Policy files (safetensors, spelled out in `docs/policy-format.md`): one f32 tensor per
//! layer, `{agent}.{net}.{layer}.weight` of shape [out, in] and `.bias` of shape [out], agent ∈
//! {protagonist, adversary}, net ∈ {actor, critic}, layers `hidden0`, `hidden1`, … then `mu`,
//! `sigma` (actor) or `value` (critic). Metadata gives the format version, the activation and the
//! action bounds, so that a reader needs nothing else. Reading a file, the tensor primitives
//! that checkpoints share, and atomic writes. Writing a run's policy (its metadata comes from
//! the run's config) is [`crate::run::policy::save_policy`].

use super::agents::{AgentNets, AgentParams};
use crate::env::params::EnvParams;
use crate::env::perturb::Perturbations;
use crate::env::ActionBox;
use crate::nn::norm::{ObsNorm, RunningMeanStd};
use crate::nn::{Activation, Critic, GaussianActor, Mlp};
use anyhow::{anyhow, bail, Context, Result};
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

pub(crate) fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

pub(crate) fn f32_from_view(view: &TensorView<'_>, name: &str) -> Result<Vec<f32>> {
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
pub(crate) fn network_tensors(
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

pub(crate) fn serialize(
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
pub(crate) fn canonicalise_header(bytes: &mut [u8]) -> Result<()> {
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
    /// The environment's action box when the agent acts in [-1, 1] and its actions are
    /// rescaled onto the box ([`ActionBox::to_env`]); `None` when it acts in the environment's
    /// units (a symmetric box, every adversary, every file written before boxes).
    pub action: Option<ActionBox>,
}

/// A policy file's contents.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyFile {
    pub protagonist: StoredAgent,
    pub adversary: Option<StoredAgent>,
    pub metadata: HashMap<String, String>,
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
/// Metadata key of the checksum of the metadata itself (see [`metadata_digest`]).
pub const METADATA_CHECKSUM_KEY: &str = "metadata_sha256";

/// SHA-256 over every metadata entry but [`METADATA_CHECKSUM_KEY`], in key order: for each, its
/// key, a 0 byte, its value, a 0 byte. An edit of any value (the activation, the box, the
/// bound) changes it, so a hand-edited file is refused rather than played differently; files
/// without the key (written before it, or by other tools) are read as before.
pub fn metadata_digest(meta: &HashMap<String, String>) -> String {
    use sha2::{Digest, Sha256};
    let mut keys: Vec<&String> = meta
        .keys()
        .filter(|k| *k != METADATA_CHECKSUM_KEY)
        .collect();
    keys.sort();
    let mut h = Sha256::new();
    for k in keys {
        h.update(k.as_bytes());
        h.update([0u8]);
        h.update(meta[k].as_bytes());
        h.update([0u8]);
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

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
pub(crate) fn toml_text<T: serde::Serialize>(value: &T) -> Result<String> {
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
    // A linear head's actor (PPO's) stores its free log σ beside the network.
    let log_std_name = format!("{agent}.{LOG_STD}");
    let linear = st.tensor(&log_std_name).is_ok();
    let ReadNetwork {
        input: obs_dim,
        hidden: a_hidden,
        head_dims: a_heads,
        layers: a_layers,
    } = read_network(
        st,
        &format!("{agent}.actor"),
        if linear { &["mu"] } else { &["mu", "sigma"] },
    )?;
    let ReadNetwork {
        input: c_obs,
        hidden: c_hidden,
        head_dims: c_heads,
        layers: c_layers,
    } = read_network(st, &format!("{agent}.critic"), &["value"])?;
    if (!linear && a_heads[0] != a_heads[1]) || c_heads[0] != 1 || c_obs != obs_dim {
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
    let (actor, actor_params) = if linear {
        let actor = GaussianActor::linear(obs_dim, a_heads[0], &a_hidden, activation, bound);
        let mut params = fill_params(&actor.mlp, &a_layers);
        params.extend(read_vector(st, &log_std_name, a_heads[0])?);
        (actor, params)
    } else {
        let actor = GaussianActor::new(obs_dim, a_heads[0], &a_hidden, activation, bound);
        let params = fill_params(&actor.mlp, &a_layers);
        (actor, params)
    };
    let critic = Critic::new(obs_dim, &c_hidden, activation);
    let params = AgentParams {
        actor: actor_params,
        critic: fill_params(&critic.mlp, &c_layers),
        obs_norm: read_obs_norm(st, agent, meta, obs_dim)?,
    };
    let action = if agent == "protagonist" {
        action_box(meta, bound, a_heads[0])?
    } else {
        None
    };
    Ok(StoredAgent {
        nets: AgentNets { actor, critic },
        params,
        obs_history,
        action,
    })
}

/// The tensor name of a linear head's log σ, after the agent's name.
pub(crate) const LOG_STD: &str = "log_std";

/// The f32 vector tensor `name`, of `len` finite values.
fn read_vector(st: &SafeTensors<'_>, name: &str, len: usize) -> Result<Vec<f32>> {
    let view = st
        .tensor(name)
        .map_err(|_| anyhow!("missing tensor `{name}`"))?;
    let v = f32_from_view(&view, name)?;
    if v.len() != len {
        bail!("tensor `{name}` holds {} values, expected {len}", v.len());
    }
    if v.iter().any(|x| !x.is_finite()) {
        bail!("tensor `{name}` holds a non-finite value: the file is corrupt");
    }
    Ok(v)
}

/// The agent's observation normaliser (tensors `{agent}.obs_norm.mean` / `.var`, metadata
/// `{agent}.obs_norm.clip`), None when the file has none.
fn read_obs_norm(
    st: &SafeTensors<'_>,
    agent: &str,
    meta: &HashMap<String, String>,
    obs_dim: usize,
) -> Result<Option<ObsNorm>> {
    let mean = format!("{agent}.obs_norm.mean");
    if st.tensor(&mean).is_err() {
        return Ok(None);
    }
    let number = |name: &str| {
        let key = format!("{agent}.obs_norm.{name}");
        meta.get(&key)
            .and_then(|c| c.parse::<f64>().ok())
            .ok_or_else(|| anyhow!("metadata `{key}` is missing or not a number"))
    };
    let f64s = |v: Vec<f32>| v.into_iter().map(f64::from).collect();
    let norm = ObsNorm {
        stats: RunningMeanStd {
            mean: f64s(read_vector(st, &mean, obs_dim)?),
            var: f64s(read_vector(st, &format!("{agent}.obs_norm.var"), obs_dim)?),
            count: number("count")?,
        },
        clip: number("clip")?,
    };
    norm.check(obs_dim).map_err(|e| anyhow!("{agent}: {e}"))?;
    Ok(Some(norm))
}

/// The tensors and metadata of an agent beyond its two networks: a linear head's log σ and
/// the observation normaliser. What [`read_agent`] reads back.
pub(crate) fn agent_extras(
    agent: &str,
    nets: &AgentNets,
    params: &AgentParams,
    tensors: &mut Vec<(String, Vec<usize>, Vec<u8>)>,
    metadata: &mut HashMap<String, String>,
) {
    let log_std = nets.actor.log_std(&params.actor);
    if !log_std.is_empty() {
        tensors.push((
            format!("{agent}.{LOG_STD}"),
            vec![log_std.len()],
            f32_bytes(log_std),
        ));
    }
    if let Some(n) = &params.obs_norm {
        let f32s = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
        for (name, v) in [("mean", &n.stats.mean), ("var", &n.stats.var)] {
            tensors.push((
                format!("{agent}.obs_norm.{name}"),
                vec![v.len()],
                f32_bytes(&f32s(v)),
            ));
        }
        metadata.insert(format!("{agent}.obs_norm.clip"), n.clip.to_string());
        metadata.insert(format!("{agent}.obs_norm.count"), n.stats.count.to_string());
    }
}

/// The protagonist's action box from metadata `action_low` / `action_high` (comma-separated,
/// in the environment's units): `Some` when it rescales, which needs `action_bound = 1`. Files
/// without them (written before boxes) act in the environment's units, as they always did.
fn action_box(
    meta: &HashMap<String, String>,
    bound: f64,
    action_dim: usize,
) -> Result<Option<ActionBox>> {
    let (low, high) = match (meta.get("action_low"), meta.get("action_high")) {
        (None, None) => return Ok(None),
        (Some(low), Some(high)) => (low, high),
        (Some(_), None) => bail!("metadata `action_low` is there but `action_high` is missing"),
        (None, Some(_)) => bail!("metadata `action_high` is there but `action_low` is missing"),
    };
    let parse = |key: &str, text: &str| {
        ActionBox::split(text)
            .ok_or_else(|| anyhow!("metadata `{key}` is {text:?}, not comma-separated numbers"))
    };
    let b = ActionBox::new(parse("action_low", low)?, parse("action_high", high)?)
        .map_err(|e| anyhow!("metadata `action_low` / `action_high`: {e}"))?;
    if b.dim() != action_dim {
        bail!(
            "metadata `action_low` / `action_high` have {} value(s), but the protagonist writes {action_dim} action(s)",
            b.dim()
        );
    }
    match b.symmetric_bound() {
        Some(s) if s == bound => Ok(None),
        Some(s) => bail!("metadata `action_low` / `action_high` bound ±{s} but `protagonist.action_bound` is {bound}"),
        None if bound == 1.0 => Ok(Some(b)),
        None => bail!("metadata `action_low` / `action_high` are an asymmetric box, which a policy plays in [-1, 1], but `protagonist.action_bound` is {bound}"),
    }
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
    if let Some(expected) = meta.get(METADATA_CHECKSUM_KEY) {
        if metadata_digest(&meta) != *expected {
            bail!("its metadata does not match its checksum (metadata `{METADATA_CHECKSUM_KEY}`): it was changed after ara3c wrote it");
        }
    }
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

/// The SHA-256 digest of `bytes` as lowercase hex: policies' checksums and the fingerprints that
/// key cached results.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::{Digest, Sha256};
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}
