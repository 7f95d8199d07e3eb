//! `ara3c export …`

use anyhow::Result;
use ara3c::run::onnx::{self, Heads};
use ara3c::run::policy::{self, PolicyChoice};
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct ExportCmd {
    /// Run directory or policy file.
    #[arg(long)]
    policy: PathBuf,
    /// Which policy of a run directory: final (policy.safetensors) or best (best.safetensors) [default: final].
    #[arg(long, value_name = "final|best")]
    policy_choice: Option<PolicyChoice>,
    /// Write the protagonist as an ONNX model to FILE (.onnx): input `obs`, output `action` (see docs/deploy.md).
    #[arg(long, value_name = "FILE")]
    onnx: PathBuf,
    /// Export the stochastic head: outputs `mu` and `sigma` instead of `action`.
    #[arg(long)]
    stochastic: bool,
}

pub fn run(cmd: ExportCmd) -> Result<ExitCode> {
    let policy = policy::load_policy_choice(&cmd.policy, cmd.policy_choice)?;
    let heads = if cmd.stochastic {
        Heads::Stochastic
    } else {
        Heads::Deterministic
    };
    onnx::export_protagonist(&policy, heads, &cmd.onnx)?;
    let actor = &policy.protagonist.nets.actor;
    let (obs, act, bound) = (actor.mlp.input_dim(), actor.action_dim, actor.bound);
    let range = match &policy.protagonist.action {
        None => format!("in [-{bound}, {bound}]"),
        Some(b) => format!(
            "on the box [{}] to [{}]",
            ara3c::env::ActionBox::join(&b.low),
            ara3c::env::ActionBox::join(&b.high)
        ),
    };
    let outputs = match heads {
        Heads::Deterministic => format!("`{}` [batch, {act}] {range}", onnx::ACTION),
        Heads::Stochastic => format!("`{}`, `{}` [batch, {act}]", onnx::MU, onnx::SIGMA),
    };
    println!(
        "wrote {} (ONNX opset {}): input `{}` [batch, {obs}] -> {outputs}",
        cmd.onnx.display(),
        onnx::OPSET,
        onnx::INPUT
    );
    Ok(ExitCode::SUCCESS)
}
