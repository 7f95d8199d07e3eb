//! `ara3c export --onnx`: a policy's protagonist as an ONNX model, for running it where ara3c
//! is not installed (a robot's computer, with onnxruntime or any other ONNX runtime).
//!
//! # Why hand-written
//!
//! The graph is a handful of standard operators over the policy file's own tensors, and ONNX's
//! `ModelProto` is a protobuf message: ONNX's `onnx.proto` is vendored (`proto/onnx/`, Apache-2.0)
//! and compiled by `build.rs` with prost, like the other protocols. The Rust ONNX crates are
//! runtimes (tract, ort) or wrap the `protobuf` crate; none builds a model more simply.
//!
//! # The graph (opset [`OPSET`], IR version [`IR_VERSION`])
//!
//! Input `obs`: float32 `[batch, obs_dim]`, the observation exactly as ara3c's networks read it
//! (with `obs_history` k > 1: the last k observations stacked, newest first). Each hidden layer
//! is `Gemm` (weight `[out, in]`, `transB = 1`) then the activation (`Relu`, `Clip(0, 6)` for
//! relu6, or `Tanh`). Then:
//!
//! - deterministic (the default): output `action` = bound · tanh(Gemm_μ(h)), float32
//!   `[batch, action_dim]`: what `ara3c eval` plays (μ, no clipping needed: |tanh| ≤ 1);
//! - `stochastic`: outputs `mu` (the same) and `sigma` = Softplus(Gemm_σ(h)) + 1e-4, from which
//!   ara3c samples a ~ N(μ, σ²) per dimension and clips it to ±bound.
//!
//! The model's `metadata_props` repeat what a deployment needs (environment, bounds, history,
//! ara3c version); `docs/deploy.md` shows how to run it.

use crate::env::ActionBox;
use crate::nn::norm::NORM_EPS;
use crate::nn::{Activation, ActorHead, Mlp, SIGMA_FLOOR};
use crate::run::policy::{write_atomic, PolicyFile};
use anyhow::{bail, Result};
use prost::Message;
use std::path::Path;

/// ONNX's messages as generated from `proto/onnx/onnx.proto` (see `build.rs`).
#[allow(clippy::all, clippy::pedantic, missing_docs, rustdoc::all)]
pub mod proto {
    include!(concat!(env!("OUT_DIR"), "/onnx.rs"));
}

use proto::{
    tensor_proto::DataType, tensor_shape_proto::dimension, tensor_shape_proto::Dimension,
    type_proto, AttributeProto, GraphProto, ModelProto, NodeProto, OperatorSetIdProto,
    StringStringEntryProto, TensorProto, TensorShapeProto, TypeProto, ValueInfoProto,
};

/// The default-domain operator set the graph uses: 13 has every operator here in its current
/// form (`Clip` with min/max inputs, `Gemm` with an optional bias), and every maintained runtime
/// (onnxruntime ≥ 1.6, TensorRT, OpenVINO, OpenCV's dnn, tract) reads it.
pub const OPSET: i64 = 13;
/// The ONNX IR version that goes with opset 13.
pub const IR_VERSION: i64 = 7;
/// The input's name.
pub const INPUT: &str = "obs";
/// The deterministic model's output: μ.
pub const ACTION: &str = "action";
/// The stochastic model's outputs.
pub const MU: &str = "mu";
pub const SIGMA: &str = "sigma";

/// What the exported model holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Heads {
    /// `action` = μ.
    Deterministic,
    /// `mu` and `sigma`.
    Stochastic,
}

fn attr_int(name: &str, v: i64) -> AttributeProto {
    AttributeProto {
        name: Some(name.into()),
        r#type: Some(proto::attribute_proto::AttributeType::Int as i32),
        i: Some(v),
        ..Default::default()
    }
}

fn node(op: &str, name: &str, inputs: &[&str], output: &str) -> NodeProto {
    NodeProto {
        op_type: Some(op.into()),
        name: Some(name.into()),
        input: inputs.iter().map(|s| s.to_string()).collect(),
        output: vec![output.to_string()],
        ..Default::default()
    }
}

fn tensor(name: &str, dims: &[usize], values: &[f32]) -> TensorProto {
    TensorProto {
        name: Some(name.into()),
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: Some(DataType::Float as i32),
        raw_data: Some(values.iter().flat_map(|v| v.to_le_bytes()).collect()),
        ..Default::default()
    }
}

/// A float32 `[batch, width]` value.
fn batch_value(name: &str, width: usize, doc: String) -> ValueInfoProto {
    let dim = |v| Dimension {
        value: Some(v),
        ..Default::default()
    };
    ValueInfoProto {
        name: Some(name.into()),
        doc_string: Some(doc),
        r#type: Some(TypeProto {
            value: Some(type_proto::Value::TensorType(type_proto::Tensor {
                elem_type: Some(DataType::Float as i32),
                shape: Some(TensorShapeProto {
                    dim: vec![
                        dim(dimension::Value::DimParam("batch".into())),
                        dim(dimension::Value::DimValue(width as i64)),
                    ],
                }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

/// Nodes and initializers being built.
#[derive(Default)]
struct Builder {
    nodes: Vec<NodeProto>,
    init: Vec<TensorProto>,
}

impl Builder {
    /// `Gemm(x, W, b)` for layer `layer` of `mlp` (W stored `[out, in]`, as in the policy file).
    fn linear(&mut self, mlp: &Mlp, params: &[f32], layer: &str, x: &str) -> String {
        let info = mlp.layer(layer).expect("the layer exists");
        let (w, b) = (format!("{layer}.weight"), format!("{layer}.bias"));
        self.init.push(tensor(
            &w,
            &[info.out_dim, info.in_dim],
            &info.weight_out_in(params),
        ));
        self.init
            .push(tensor(&b, &[info.out_dim], info.bias(params)));
        let out = format!("{layer}.linear");
        let mut n = node("Gemm", &out, &[x, &w, &b], &out);
        n.attribute.push(attr_int("transB", 1));
        self.nodes.push(n);
        out
    }

    fn op(&mut self, op: &str, inputs: &[&str], out: &str) -> String {
        self.nodes.push(node(op, out, inputs, out));
        out.to_string()
    }

    fn constant(&mut self, name: &str, dims: &[usize], values: &[f32]) -> String {
        if !self.init.iter().any(|t| t.name.as_deref() == Some(name)) {
            self.init.push(tensor(name, dims, values));
        }
        name.to_string()
    }
}

/// The ONNX model of `policy`'s protagonist, serialised.
pub fn protagonist_model(policy: &PolicyFile, heads: Heads) -> Result<Vec<u8>> {
    let agent = &policy.protagonist;
    let actor = &agent.nets.actor;
    let mlp = &actor.mlp;
    let params = &agent.params.actor;
    let mut b = Builder::default();
    let mut h = INPUT.to_string();
    if let Some(n) = &agent.params.obs_norm {
        // The policy's observation normaliser, so the model reads the raw observation.
        let d = n.dim();
        let mean: Vec<f32> = n.stats.mean.iter().map(|&m| m as f32).collect();
        let inv: Vec<f32> = n
            .stats
            .var
            .iter()
            .map(|&v| (1.0 / (v + NORM_EPS).sqrt()) as f32)
            .collect();
        let mean = b.constant("obs_norm.mean", &[d], &mean);
        let inv = b.constant("obs_norm.inv_std", &[d], &inv);
        let lo = b.constant("obs_norm.min", &[], &[-n.clip as f32]);
        let hi = b.constant("obs_norm.max", &[], &[n.clip as f32]);
        let centred = b.op("Sub", &[&h, &mean], "obs_norm.centred");
        let scaled = b.op("Mul", &[&centred, &inv], "obs_norm.scaled");
        h = b.op("Clip", &[&scaled, &lo, &hi], "obs_norm.out");
    }
    if actor.head == ActorHead::Linear {
        return linear_model(policy, heads, b, h);
    }
    let h = hidden_layers(mlp, params, &mut b, h);
    let bound = actor.bound as f32;
    let mu_out = match heads {
        Heads::Deterministic => ACTION,
        Heads::Stochastic => MU,
    };
    let z_mu = b.linear(mlp, params, "mu", &h);
    let t = b.op("Tanh", &[&z_mu], "mu.tanh");
    let bound_c = b.constant("action_bound", &[], &[bound]);
    let dim = actor.action_dim;
    let mu_doc = match &agent.action {
        None => {
            b.op("Mul", &[&t, &bound_c], mu_out);
            format!("mean action mu = {bound} * tanh(.), in [-{bound}, {bound}]")
        }
        // An asymmetric box: the policy's mean in [-1, 1] mapped onto it, as ara3c plays it
        // (ActionBox::to_env; tanh keeps it inside [-1, 1], so no clip is needed).
        Some(boxed) => {
            let m = b.op("Mul", &[&t, &bound_c], "mu.policy");
            onto_box(&mut b, &m, boxed, mu_out);
            format!(
                "mean action: low + (tanh(.) + 1) / 2 * (high - low), on the box [{}] to [{}]",
                ActionBox::join(&boxed.low),
                ActionBox::join(&boxed.high)
            )
        }
    };
    let mut outputs = vec![batch_value(mu_out, dim, mu_doc)];
    if heads == Heads::Stochastic {
        let z_sig = b.linear(mlp, params, "sigma", &h);
        let sp = b.op("Softplus", &[&z_sig], "sigma.softplus");
        let floor = b.constant("sigma_floor", &[], &[SIGMA_FLOOR as f32]);
        b.op("Add", &[&sp, &floor], SIGMA);
        outputs.push(batch_value(
            SIGMA,
            dim,
            match &agent.action {
                None => format!("standard deviation sigma = softplus(.) + {SIGMA_FLOOR}; ara3c samples N(mu, sigma^2) and clips to [-{bound}, {bound}]"),
                Some(_) => format!("standard deviation sigma = softplus(.) + {SIGMA_FLOOR} in the policy's units [-1, 1]: ara3c samples there, clips to [-1, 1] and maps onto the box (sigma times (high - low) / 2 in the box's units)"),
            },
        ));
    }
    finish_model(policy, heads, b, outputs)
}

/// `low + (m + 1) / 2 · (high − low)`: the policy's action `m` in [-1, 1] onto the asymmetric
/// box, as `ActionBox::to_env` plays it, into the node `out`.
fn onto_box(b: &mut Builder, m: &str, boxed: &ActionBox, out: &str) {
    let dim = boxed.dim();
    let one = b.constant("box.one", &[], &[1.0]);
    let half: Vec<f32> = (0..dim)
        .map(|i| (0.5 * (boxed.high[i] - boxed.low[i])) as f32)
        .collect();
    let low: Vec<f32> = boxed.low.iter().map(|&v| v as f32).collect();
    let half = b.constant("box.half_range", &[dim], &half);
    let low_c = b.constant("box.low", &[dim], &low);
    let shifted = b.op("Add", &[m, &one], "mu.shifted");
    let scaled = b.op("Mul", &[&shifted, &half], "mu.scaled");
    b.op("Add", &[&scaled, &low_c], out);
}

/// The hidden layers of `policy`'s protagonist actor from the node `h`; returns the last.
fn hidden_layers(mlp: &crate::nn::Mlp, params: &[f32], b: &mut Builder, mut h: String) -> String {
    for i in 0..mlp.hidden().len() {
        let layer = format!("hidden{i}");
        let z = b.linear(mlp, params, &layer, &h);
        let a = format!("{layer}.{}", mlp.activation().name());
        h = match mlp.activation() {
            Activation::Relu => b.op("Relu", &[&z], &a),
            Activation::Tanh => b.op("Tanh", &[&z], &a),
            Activation::Relu6 => {
                let lo = b.constant("relu6.min", &[], &[0.0]);
                let hi = b.constant("relu6.max", &[], &[6.0]);
                b.op("Clip", &[&z, &lo, &hi], &a)
            }
        };
    }
    h
}

/// A linear-head actor (PPO's): mean μ = z_μ, played clipped to the bound (then mapped onto an
/// asymmetric box); the stochastic model's σ = exp(log σ), the same in every state.
fn linear_model(policy: &PolicyFile, heads: Heads, mut b: Builder, h: String) -> Result<Vec<u8>> {
    let agent = &policy.protagonist;
    let actor = &agent.nets.actor;
    let (mlp, params) = (&actor.mlp, &agent.params.actor);
    let h = hidden_layers(mlp, params, &mut b, h);
    let (bound, dim) = (actor.bound as f32, actor.action_dim);
    let z_mu = b.linear(mlp, params, "mu", &h);
    let mut outputs = Vec::new();
    match heads {
        Heads::Deterministic => {
            let lo = b.constant("action.min", &[], &[-bound]);
            let hi = b.constant("action.max", &[], &[bound]);
            let doc = match &agent.action {
                None => {
                    b.op("Clip", &[&z_mu, &lo, &hi], ACTION);
                    format!("mean action mu, clipped to [-{bound}, {bound}]")
                }
                Some(boxed) => {
                    let m = b.op("Clip", &[&z_mu, &lo, &hi], "mu.policy");
                    onto_box(&mut b, &m, boxed, ACTION);
                    format!(
                        "mean action clipped to [-1, 1] and mapped onto the box [{}] to [{}]",
                        ActionBox::join(&boxed.low),
                        ActionBox::join(&boxed.high)
                    )
                }
            };
            outputs.push(batch_value(ACTION, dim, doc));
        }
        Heads::Stochastic => {
            b.op("Identity", &[&z_mu], MU);
            let sigma: Vec<f32> = actor.log_std(params).iter().map(|l| l.exp()).collect();
            let sigma = b.constant("sigma.values", &[dim], &sigma);
            let zero = b.constant("sigma.zero", &[], &[0.0]);
            let zeros = b.op("Mul", &[&z_mu, &zero], "sigma.zeros");
            b.op("Add", &[&zeros, &sigma], SIGMA);
            outputs.push(batch_value(
                MU,
                dim,
                format!("mean mu (unbounded; ara3c clips actions to [-{bound}, {bound}])"),
            ));
            outputs.push(batch_value(
                SIGMA,
                dim,
                "standard deviation sigma = exp(log_std), the same in every state".to_string(),
            ));
        }
    }
    finish_model(policy, heads, b, outputs)
}

/// The graph around the nodes built, its inputs and `outputs`, and the model's metadata.
fn finish_model(
    policy: &PolicyFile,
    heads: Heads,
    b: Builder,
    outputs: Vec<ValueInfoProto>,
) -> Result<Vec<u8>> {
    let agent = &policy.protagonist;
    let actor = &agent.nets.actor;
    let mlp = &actor.mlp;
    let dim = actor.action_dim;
    let obs_dim = mlp.input_dim();
    let history = agent.obs_history;
    let env = policy.metadata.get("env").cloned().unwrap_or_default();
    let input_doc = if history > 1 {
        format!(
            "the last {history} observations of {env} ({} values each), newest first",
            obs_dim / history
        )
    } else {
        format!("one observation of {env}, as ara3c's networks read it")
    };
    let graph = GraphProto {
        name: Some("ara3c_protagonist".into()),
        node: b.nodes,
        initializer: b.init,
        input: vec![batch_value(INPUT, obs_dim, input_doc)],
        output: outputs,
        doc_string: Some(format!(
            "ara3c protagonist actor: {} hidden {:?} ({}), {} head",
            env,
            mlp.hidden(),
            mlp.activation().name(),
            match heads {
                Heads::Deterministic => "deterministic",
                Heads::Stochastic => "stochastic",
            }
        )),
        ..Default::default()
    };
    let mut meta: Vec<(String, String)> = vec![
        ("ara3c_version".into(), env!("CARGO_PKG_VERSION").into()),
        ("env".into(), env),
        ("obs_dim".into(), obs_dim.to_string()),
        ("obs_history".into(), history.to_string()),
        ("action_dim".into(), dim.to_string()),
        ("action_bound".into(), actor.bound.to_string()),
        (
            "heads".into(),
            match heads {
                Heads::Deterministic => "deterministic",
                Heads::Stochastic => "stochastic",
            }
            .into(),
        ),
    ];
    // What the file knows (the action box: not in files written before boxes).
    let keys = [
        "algo",
        "physics",
        "perturb",
        "tensors_sha256",
        "action_low",
        "action_high",
    ];
    for key in keys {
        if let Some(v) = policy.metadata.get(key) {
            let name = if key == "tensors_sha256" {
                "policy_tensors_sha256"
            } else {
                key
            };
            meta.push((name.into(), v.clone()));
        }
    }
    let model = ModelProto {
        ir_version: Some(IR_VERSION),
        opset_import: vec![OperatorSetIdProto {
            domain: Some(String::new()),
            version: Some(OPSET),
        }],
        producer_name: Some("ara3c".into()),
        producer_version: Some(env!("CARGO_PKG_VERSION").into()),
        doc_string: Some(
            "Protagonist policy exported by `ara3c export`; see docs/deploy.md".into(),
        ),
        graph: Some(graph),
        metadata_props: meta
            .into_iter()
            .map(|(key, value)| StringStringEntryProto {
                key: Some(key),
                value: Some(value),
            })
            .collect(),
        ..Default::default()
    };
    Ok(model.encode_to_vec())
}

/// Writes the ONNX model of `policy`'s protagonist to `path` (atomically). The path must end in
/// `.onnx`, so that a slip such as `--onnx runs/x` does not leave a file no tool recognises.
pub fn export_protagonist(policy: &PolicyFile, heads: Heads, path: &Path) -> Result<()> {
    if path.extension().and_then(|e| e.to_str()) != Some("onnx") {
        bail!("--onnx {}: the file name must end in .onnx", path.display());
    }
    if path.is_dir() {
        bail!("--onnx {}: it is a directory", path.display());
    }
    write_atomic(path, &protagonist_model(policy, heads)?)
}
