//! `Workspace`: the reusable buffers of a batch's forward and backward passes.

use super::scalar::Scalar;

/// Per-batch cache of a forward pass (pre-activations, activations, head
/// outputs) plus scratch space for the backward pass. Buffers grow on the
/// first call with a larger batch and are then reused.
///
/// Built for one network by [`Workspace::new`] (with [`Workspace::set_batch`] and the shape
/// check, in `mlp.rs`: they read the `Mlp`'s layer sizes).
#[derive(Clone, Debug, Default)]
pub struct Workspace<T> {
    pub(super) n: usize,
    pub(super) input_dim: usize,
    pub(super) hidden: Vec<usize>,
    pub(super) head_dims: Vec<usize>,
    pub(super) input: Vec<T>,
    pub(super) z: Vec<Vec<T>>,
    pub(super) a: Vec<Vec<T>>,
    pub(super) delta: Vec<Vec<T>>,
    pub(super) out: Vec<Vec<T>>,
    pub(super) dhead: Vec<Vec<T>>,
}

impl<T: Scalar> Workspace<T> {
    /// Batch size of the last forward pass.
    pub fn batch_size(&self) -> usize {
        self.n
    }

    /// Pre-activations of hidden layer `layer` from the last forward pass, `[n][hidden]`.
    pub fn pre_activation(&self, layer: usize) -> &[T] {
        &self.z[layer]
    }

    /// Activations of hidden layer `layer` from the last forward pass, `[n][hidden]`.
    pub fn activation_output(&self, layer: usize) -> &[T] {
        &self.a[layer]
    }

    /// Head `head`'s output from the last forward pass, `[n][head_dim]`.
    pub fn head(&self, head: usize) -> &[T] {
        &self.out[head]
    }

    /// Sizes the buffers for `n` rows (growing zero-fills; the same size costs nothing).
    pub(super) fn prepare(&mut self, n: usize) {
        if self.n == n && !self.input.is_empty() {
            return;
        }
        self.n = n;
        self.input.resize(n * self.input_dim, T::zero());
        for (l, &h) in self.hidden.iter().enumerate() {
            self.z[l].resize(n * h, T::zero());
            self.a[l].resize(n * h, T::zero());
            self.delta[l].resize(n * h, T::zero());
        }
        for (k, &d) in self.head_dims.iter().enumerate() {
            self.out[k].resize(n * d, T::zero());
            self.dhead[k].resize(n * d, T::zero());
        }
    }
}
