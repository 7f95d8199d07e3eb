//! The optimisers' common interface: `Optimizer` (an update step, the learning rate) and
//! `OptimizerState` (the state as named tensors, what a checkpoint stores).

/// An optimiser's state as named tensors, so that a checkpoint stores and restores any
/// optimiser without knowing it. Hyperparameters (learning rate, decay…) are not state: they
/// come from the run's config.
pub trait OptimizerState {
    /// Every state tensor, by a name unique within this optimiser, in a fixed order.
    fn state(&self) -> Vec<(&'static str, &[f32])>;
    /// Replaces the state tensor `name` with `values` (same length as now).
    fn load_state(&mut self, name: &str, values: &[f32]) -> Result<(), String>;
}

/// An optimiser of a flat `f32` parameter vector, as a caller that need not know which one sees
/// it. Its state goes through the supertrait [`OptimizerState`]; hyperparameters other than the
/// learning rate (which a schedule may change during training) are fixed when it is built.
pub trait Optimizer: OptimizerState {
    /// A short lowercase name ("rmsprop", "adam").
    fn name(&self) -> &'static str;

    /// One update of `params` from `grads` (both of the optimiser's parameter count).
    fn step(&mut self, params: &mut [f32], grads: &[f32]);

    /// [`Optimizer::step`], also copying the new parameters into `copy` (a worker's local
    /// network). By default a step then a copy; an optimiser may do both in one pass.
    fn step_into(&mut self, params: &mut [f32], grads: &[f32], copy: &mut [f32]) {
        self.step(params, grads);
        copy.copy_from_slice(params);
    }

    /// The learning rate of the next step.
    fn lr(&self) -> f64;

    /// Sets the learning rate of the next steps.
    fn set_lr(&mut self, lr: f64);

    /// Returns the state to that of a fresh optimiser (the hyperparameters stay).
    fn reset(&mut self);
}
