//! Small, explicit multilayer perceptrons with hand-derived backward passes.
//!
//! # Why hand-written
//!
//! The networks used by AR-A3C are tiny: the actor maps a 3-dimensional
//! observation through one hidden layer of 200 units to two heads (μ and σ),
//! the critic maps it through 100 hidden units to one value. At this size a
//! general tensor library spends almost all of its time in dispatch,
//! allocation and graph bookkeeping. Measured with candle: 5.2 µs per acting
//! forward pass and 121 µs per forward + backward + RMSProp step on 10
//! samples; a plain hand-written version takes 0.17 µs and 8 µs. So this
//! module implements a small MLP directly on flat parameter vectors, with
//! the gradients derived by hand (checked against finite differences in
//! `tests/gradients.rs`).
//!
//! # Layout
//!
//! All parameters of a network live in one flat slice (`&[T]`, length
//! [`Mlp::param_count`]); [`LayerInfo`] records where each linear layer's
//! weight and bias live. Weights are stored *transposed*: `in_dim` rows of
//! `out_dim` contiguous values, so element `W[o][i]` of the usual `[out, in]`
//! matrix is at `weight_offset + i * out_dim + o`. With that layout the
//! forward pass of a wide layer is a sequence of axpy operations over
//! `out_dim` contiguous values, which the compiler vectorises. Each layer's
//! bias directly follows its weight.
//!
//! Forward and backward passes use a reusable [`Workspace`] that caches the
//! pre-activations and activations of a batch; after the first call with a
//! given batch size nothing is allocated.
//!
//! # Files
//!
//! One job each, the dependencies one way (each file uses only those above it):
//! - `fast.rs`: polynomial tanh / eˣ / ln(1 + x) of the `fma` level;
//! - `dispatch.rs`: the kernel levels ([`Kernels`]) and `kernel_dispatch!`;
//! - `scalar.rs`: the element type ([`Scalar`]);
//! - `activation.rs`: the hidden layers' [`Activation`];
//! - `math.rs`: softplus, sigmoid and the Gaussian's log-density and entropy;
//! - `fused.rs`: the `fma` level's AVX2 + FMA intrinsics (tests in `fused/tests.rs`);
//! - `kernels.rs`: the generic linear-layer kernels;
//! - `fused_heads.rs`: the fused last-hidden-layer-and-heads kernels' generic code;
//! - `workspace.rs`: the batch buffers ([`Workspace`]);
//! - `mlp.rs`: the layer table ([`LayerInfo`]) and the [`Mlp`]'s passes;
//! - `heads.rs`: [`GaussianActor`] and [`Critic`];
//! - `optim/`: the optimisers ([`optim::RmsProp`], [`optim::Adam`]) and their interface.

mod activation;
mod dispatch;
pub mod fast;
mod fused;
mod fused_heads;
mod heads;
mod kernels;
mod math;
mod mlp;
pub mod norm;
pub mod optim;
pub mod ppo_loss;
mod scalar;
mod workspace;

pub use activation::Activation;
pub use dispatch::{check_kernels_env, kernels, use_avx2, with_kernels, Kernels};
pub use heads::{ActorHead, ActorStats, Critic, GaussianActor};
pub use math::{
    entropy_gaussian, log_prob_gaussian, sigmoid, softplus, softplus_given_exp, SIGMA_FLOOR,
};
pub use mlp::{LayerInfo, Mlp};
pub use scalar::Scalar;
pub use workspace::Workspace;
