//! Optimisers over flat parameter vectors behind one interface, and gradient utilities.
//!
//! - `interface.rs`: [`Optimizer`] and [`OptimizerState`] (what a checkpoint stores);
//! - `rmsprop.rs`: [`RmsProp`], TF1-exact (the A3C paper's optimiser, at every kernel level);
//! - `adam.rs`: [`Adam`] (Kingma & Ba 2015, with bias correction, PyTorch's formula);
//! - `clip.rs`: [`clip_grad_norm`].

mod adam;
mod clip;
mod interface;
mod rmsprop;

pub use adam::{Adam, ADAM_BETA1, ADAM_BETA2, ADAM_EPS};
pub use clip::clip_grad_norm;
pub use interface::{Optimizer, OptimizerState};
pub use rmsprop::{RmsProp, DEFAULT_DECAY, DEFAULT_EPS};
