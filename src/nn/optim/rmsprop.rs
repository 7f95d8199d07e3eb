//! RMSProp exactly as TensorFlow 1 runs it (the A3C paper's optimiser), at every kernel level.

use super::interface::{Optimizer, OptimizerState};
use crate::nn::dispatch::kernel_dispatch;
use crate::nn::scalar::Scalar;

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

impl Optimizer for RmsProp<f32> {
    fn name(&self) -> &'static str {
        "rmsprop"
    }

    fn step(&mut self, params: &mut [f32], grads: &[f32]) {
        RmsProp::step(self, params, grads);
    }

    fn step_into(&mut self, params: &mut [f32], grads: &[f32], copy: &mut [f32]) {
        RmsProp::step_into(self, params, grads, copy);
    }

    fn lr(&self) -> f64 {
        self.lr
    }

    fn set_lr(&mut self, lr: f64) {
        self.lr = lr;
    }

    fn reset(&mut self) {
        RmsProp::reset(self);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::dispatch::{with_kernels, Kernels};

    fn values(n: usize, seed: u32) -> Vec<f32> {
        (0..n)
            .map(|i| (((i as u32).wrapping_mul(2_654_435_761) ^ seed) % 2001) as f32 / 1000.0 - 1.0)
            .collect()
    }

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn rmsprop_through_the_trait_equals_rmsprop_directly_bit_for_bit() {
        // 37 parameters: the vector loops' remainders run too.
        let n = 37;
        for level in Kernels::available_levels() {
            with_kernels(level, || {
                let mut direct = RmsProp::<f32>::with_defaults(n, 7e-4);
                let mut boxed: Box<dyn Optimizer> = Box::new(direct.clone());
                let (mut p_direct, mut p_trait) = (values(n, 1), values(n, 1));
                let (mut c_direct, mut c_trait) = (vec![0.0; n], vec![0.0; n]);
                for s in 0..6u32 {
                    let g = values(n, 100 + s);
                    if s % 2 == 0 {
                        direct.step(&mut p_direct, &g);
                        boxed.step(&mut p_trait, &g);
                    } else {
                        direct.step_into(&mut p_direct, &g, &mut c_direct);
                        boxed.step_into(&mut p_trait, &g, &mut c_trait);
                        assert_eq!(bits(&c_direct), bits(&c_trait), "copy, {level}, step {s}");
                    }
                    if s == 3 {
                        direct.lr = 3e-4;
                        boxed.set_lr(3e-4);
                    }
                    assert_eq!(bits(&p_direct), bits(&p_trait), "params, {level}, step {s}");
                }
                assert_eq!(boxed.lr(), 3e-4);
                assert_eq!(boxed.name(), "rmsprop");
                let state = boxed.state();
                assert_eq!(state.len(), 1);
                assert_eq!(state[0].0, "ms");
                assert_eq!(bits(state[0].1), bits(&direct.ms), "state, {level}");
                boxed.reset();
                assert!(boxed.state()[0].1.iter().all(|&m| m == 1.0));
            });
        }
    }

    #[test]
    fn rmsprop_state_round_trips_and_refuses_a_wrong_tensor() {
        let mut a = RmsProp::<f32>::with_defaults(4, 1e-3);
        let mut p = values(4, 3);
        a.step(&mut p, &values(4, 4));
        let mut b = RmsProp::<f32>::with_defaults(4, 1e-3);
        for (name, v) in a.state() {
            b.load_state(name, v).unwrap();
        }
        assert_eq!(a, b);
        assert!(b.load_state("ms", &[1.0; 3]).is_err());
        assert!(b.load_state("m", &[1.0; 4]).is_err());
    }
}
