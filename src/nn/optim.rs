//! Optimisers and gradient utilities over flat parameter vectors.

use crate::nn::{kernel_dispatch, Scalar};

/// Default RMSProp decay (TF1 `RMSPropOptimizer`).
pub const DEFAULT_DECAY: f64 = 0.9;
/// Default RMSProp epsilon (TF1 `RMSPropOptimizer`).
pub const DEFAULT_EPS: f64 = 1e-10;

/// RMSProp exactly as TensorFlow 1's `RMSPropOptimizer` with momentum 0 (the
/// original A3C code's optimizer):
///
/// ms ← decay·ms + (1−decay)·g²;  θ ← θ − lr·g / sqrt(ms + ε).
///
/// `ms` starts at ONE (TF1 initialises the accumulator to ones). Defaults:
/// decay 0.9, ε 1e-10.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RmsProp<T> {
    pub lr: f64,
    pub decay: f64,
    pub eps: f64,
    pub ms: Vec<T>,
}

impl<T: Scalar> RmsProp<T> {
    /// A fresh optimiser for `n_params` parameters (accumulator = 1).
    pub fn new(n_params: usize, lr: f64, decay: f64, eps: f64) -> Self {
        RmsProp {
            lr,
            decay,
            eps,
            ms: vec![T::one(); n_params],
        }
    }

    /// [`RmsProp::new`] with decay 0.9 and ε 1e-10.
    pub fn with_defaults(n_params: usize, lr: f64) -> Self {
        Self::new(n_params, lr, DEFAULT_DECAY, DEFAULT_EPS)
    }

    /// Resets the accumulator to ones.
    pub fn reset(&mut self) {
        self.ms.fill(T::one());
    }

    kernel_dispatch! {
        /// One update of `params` from `grads` (both of length `ms.len()`).
        pub fn step / step_avx2 / step_fma / step_impl (&mut self, params: &mut [T], grads: &[T])
    }

    kernel_dispatch! {
        /// [`RmsProp::step`], also copying the new parameters into `copy` (a worker's local
        /// network) in the same pass over memory.
        pub fn step_into / step_into_avx2 / step_into_fma / step_into_impl
            (&mut self, params: &mut [T], grads: &[T], copy: &mut [T])
    }

    #[inline(always)]
    fn step_into_impl<const F: bool>(&mut self, params: &mut [T], grads: &[T], copy: &mut [T]) {
        assert_eq!(params.len(), self.ms.len(), "parameter count");
        assert_eq!(grads.len(), self.ms.len(), "gradient count");
        assert_eq!(copy.len(), self.ms.len(), "copy length");
        let lr = T::from_f64(self.lr);
        let decay = T::from_f64(self.decay);
        let one_minus = T::from_f64(1.0 - self.decay);
        let eps = T::from_f64(self.eps);
        for (((p, &g), m), c) in params
            .iter_mut()
            .zip(grads)
            .zip(self.ms.iter_mut())
            .zip(copy.iter_mut())
        {
            *p = rms_update::<T, F>(*p, g, m, lr, decay, one_minus, eps);
            *c = *p;
        }
    }

    #[inline(always)]
    fn step_impl<const F: bool>(&mut self, params: &mut [T], grads: &[T]) {
        assert_eq!(params.len(), self.ms.len(), "parameter count");
        assert_eq!(grads.len(), self.ms.len(), "gradient count");
        let lr = T::from_f64(self.lr);
        let decay = T::from_f64(self.decay);
        let one_minus = T::from_f64(1.0 - self.decay);
        let eps = T::from_f64(self.eps);
        for ((p, &g), m) in params.iter_mut().zip(grads).zip(self.ms.iter_mut()) {
            *p = rms_update::<T, F>(*p, g, m, lr, decay, one_minus, eps);
        }
    }
}

/// One parameter's RMSProp update; `F` fuses the accumulator's multiply-add (the `fma` level).
#[inline(always)]
fn rms_update<T: Scalar, const F: bool>(
    p: T,
    g: T,
    m: &mut T,
    lr: T,
    decay: T,
    one_minus: T,
    eps: T,
) -> T {
    let ms = if F {
        (one_minus * g).mul_add(g, decay * *m)
    } else {
        decay * *m + one_minus * g * g
    };
    *m = ms;
    p - lr * g / (ms + eps).sqrt()
}

/// Scales `grads` in place so that their L2 norm is at most `max_norm`;
/// returns the norm before clipping. Gradients with a non-finite norm are
/// left unchanged.
pub fn clip_grad_norm<T: Scalar>(grads: &mut [T], max_norm: f64) -> f64 {
    let norm = grads
        .iter()
        .map(|&g| {
            let g = Scalar::to_f64(g);
            g * g
        })
        .sum::<f64>()
        .sqrt();
    if norm.is_finite() && norm > max_norm {
        let scale = T::from_f64(max_norm / norm);
        for g in grads.iter_mut() {
            *g = *g * scale;
        }
    }
    norm
}

/// An optimiser's state as named tensors, so that a checkpoint stores and restores any
/// optimiser without knowing it. Hyperparameters (learning rate, decay…) are not state: they
/// come from the run's config.
pub trait OptimizerState {
    /// Every state tensor, by a name unique within this optimiser, in a fixed order.
    fn state(&self) -> Vec<(&'static str, &[f32])>;
    /// Replaces the state tensor `name` with `values` (same length as now).
    fn load_state(&mut self, name: &str, values: &[f32]) -> Result<(), String>;
}

impl OptimizerState for RmsProp<f32> {
    fn state(&self) -> Vec<(&'static str, &[f32])> {
        vec![("ms", &self.ms)]
    }

    fn load_state(&mut self, name: &str, values: &[f32]) -> Result<(), String> {
        match name {
            "ms" if values.len() == self.ms.len() => {
                self.ms.copy_from_slice(values);
                Ok(())
            }
            "ms" => Err(format!(
                "RMSProp state `ms` holds {} values, expected {}",
                values.len(),
                self.ms.len()
            )),
            _ => Err(format!("RMSProp has no state tensor `{name}`")),
        }
    }
}
