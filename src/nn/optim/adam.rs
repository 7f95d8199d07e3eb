//! Adam (Kingma & Ba 2015) with bias correction, as PyTorch's `torch.optim.Adam` computes it.

use super::interface::{Optimizer, OptimizerState};
use crate::nn::scalar::Scalar;

/// Default Adam β₁ (the paper's and PyTorch's).
pub const ADAM_BETA1: f64 = 0.9;
/// Default Adam β₂ (the paper's and PyTorch's).
pub const ADAM_BETA2: f64 = 0.999;
/// Default Adam ε (the paper's and PyTorch's).
pub const ADAM_EPS: f64 = 1e-8;

/// The step count's two parts in the state tensor `step`: `[t / 2²⁴, t mod 2²⁴]`, each an
/// integer an `f32` holds exactly (so counts below 2⁴⁸ round-trip through a checkpoint).
const STEP_PART: u64 = 1 << 24;

/// Adam with bias correction, in PyTorch's formula: at step t (from 1),
///
/// m ← β₁·m + (1−β₁)·g;  v ← β₂·v + (1−β₂)·g²;
/// θ ← θ − (lr / (1−β₁ᵗ))·m / (√v / √(1−β₂ᵗ) + ε),
///
/// which is θ − lr·m̂ / (√v̂ + ε) with m̂ = m / (1−β₁ᵗ), v̂ = v / (1−β₂ᵗ). The bias corrections
/// are computed in `f64` once per step; the update per parameter in `T`. The moments start at
/// zero. One plain loop, the same at every kernel level (no fused multiply-add).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Adam<T> {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// First moment (the mean of the gradients).
    pub m: Vec<T>,
    /// Second moment (the mean of their squares).
    pub v: Vec<T>,
    /// Steps taken.
    t: u64,
    /// `t` as the state tensor `step` ([`STEP_PART`]).
    step_tensor: [f32; 2],
}

impl<T: Scalar> Adam<T> {
    /// A fresh optimiser for `n_params` parameters (moments zero, no step taken).
    pub fn new(n_params: usize, lr: f64, beta1: f64, beta2: f64, eps: f64) -> Self {
        Adam {
            lr,
            beta1,
            beta2,
            eps,
            m: vec![T::zero(); n_params],
            v: vec![T::zero(); n_params],
            t: 0,
            step_tensor: [0.0; 2],
        }
    }

    /// [`Adam::new`] with β₁ 0.9, β₂ 0.999 and ε 1e-8.
    pub fn with_defaults(n_params: usize, lr: f64) -> Self {
        Self::new(n_params, lr, ADAM_BETA1, ADAM_BETA2, ADAM_EPS)
    }

    /// Steps taken since the start (or the last [`Adam::reset`]).
    pub fn steps(&self) -> u64 {
        self.t
    }

    /// Zeroes the moments and the step count.
    pub fn reset(&mut self) {
        self.m.fill(T::zero());
        self.v.fill(T::zero());
        self.set_steps(0);
    }

    /// One update of `params` from `grads` (both of length `m.len()`).
    pub fn step(&mut self, params: &mut [T], grads: &[T]) {
        assert_eq!(params.len(), self.m.len(), "parameter count");
        assert_eq!(grads.len(), self.m.len(), "gradient count");
        let k = self.next_step();
        for (((p, &g), m), v) in params
            .iter_mut()
            .zip(grads)
            .zip(self.m.iter_mut())
            .zip(self.v.iter_mut())
        {
            *p = k.update(*p, g, m, v);
        }
    }

    /// [`Adam::step`], also copying the new parameters into `copy` in the same pass.
    pub fn step_into(&mut self, params: &mut [T], grads: &[T], copy: &mut [T]) {
        assert_eq!(params.len(), self.m.len(), "parameter count");
        assert_eq!(grads.len(), self.m.len(), "gradient count");
        assert_eq!(copy.len(), self.m.len(), "copy length");
        let k = self.next_step();
        for ((((p, &g), m), v), c) in params
            .iter_mut()
            .zip(grads)
            .zip(self.m.iter_mut())
            .zip(self.v.iter_mut())
            .zip(copy.iter_mut())
        {
            *p = k.update(*p, g, m, v);
            *c = *p;
        }
    }

    /// Counts a step and returns its coefficients.
    fn next_step(&mut self) -> AdamStep<T> {
        self.set_steps(self.t + 1);
        let t = self.t as f64;
        let bias1 = 1.0 - self.beta1.powf(t);
        let bias2 = 1.0 - self.beta2.powf(t);
        AdamStep {
            beta1: T::from_f64(self.beta1),
            one_minus_beta1: T::from_f64(1.0 - self.beta1),
            beta2: T::from_f64(self.beta2),
            one_minus_beta2: T::from_f64(1.0 - self.beta2),
            step_size: T::from_f64(self.lr / bias1),
            bias2_sqrt: T::from_f64(bias2.sqrt()),
            eps: T::from_f64(self.eps),
        }
    }

    fn set_steps(&mut self, t: u64) {
        self.t = t;
        self.step_tensor = [(t / STEP_PART) as f32, (t % STEP_PART) as f32];
    }
}

/// One step's coefficients, in the parameters' type.
struct AdamStep<T> {
    beta1: T,
    one_minus_beta1: T,
    beta2: T,
    one_minus_beta2: T,
    step_size: T,
    bias2_sqrt: T,
    eps: T,
}

impl<T: Scalar> AdamStep<T> {
    /// One parameter's update.
    #[inline(always)]
    fn update(&self, p: T, g: T, m: &mut T, v: &mut T) -> T {
        *m = self.beta1 * *m + self.one_minus_beta1 * g;
        *v = self.beta2 * *v + self.one_minus_beta2 * g * g;
        let denom = v.sqrt() / self.bias2_sqrt + self.eps;
        p - self.step_size * *m / denom
    }
}

impl OptimizerState for Adam<f32> {
    fn state(&self) -> Vec<(&'static str, &[f32])> {
        vec![("m", &self.m), ("v", &self.v), ("step", &self.step_tensor)]
    }

    fn load_state(&mut self, name: &str, values: &[f32]) -> Result<(), String> {
        let expected = match name {
            "m" | "v" => self.m.len(),
            "step" => 2,
            _ => return Err(format!("Adam has no state tensor `{name}`")),
        };
        if values.len() != expected {
            return Err(format!(
                "Adam state `{name}` holds {} values, expected {expected}",
                values.len()
            ));
        }
        match name {
            "m" => self.m.copy_from_slice(values),
            "v" => self.v.copy_from_slice(values),
            _ => {
                let part = |x: f32| {
                    (x >= 0.0 && x < STEP_PART as f32 && x.fract() == 0.0).then_some(x as u64)
                };
                match (part(values[0]), part(values[1])) {
                    (Some(hi), Some(lo)) => self.set_steps(hi * STEP_PART + lo),
                    _ => return Err(format!("Adam state `step` is not a step count: {values:?}")),
                }
            }
        }
        Ok(())
    }
}

impl Optimizer for Adam<f32> {
    fn name(&self) -> &'static str {
        "adam"
    }

    fn step(&mut self, params: &mut [f32], grads: &[f32]) {
        Adam::step(self, params, grads);
    }

    fn step_into(&mut self, params: &mut [f32], grads: &[f32], copy: &mut [f32]) {
        Adam::step_into(self, params, grads, copy);
    }

    fn lr(&self) -> f64 {
        self.lr
    }

    fn set_lr(&mut self, lr: f64) {
        self.lr = lr;
    }

    fn reset(&mut self) {
        Adam::reset(self);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Gradients of mixed signs and magnitudes (1e-3 to 10), a different set each step.
    fn grads(n: usize, step: usize) -> Vec<f64> {
        (0..n)
            .map(|i| {
                let sign = if (i + step).is_multiple_of(3) {
                    -1.0
                } else {
                    1.0
                };
                let magnitude = 10f64.powi((i % 5) as i32 - 3) * (1.0 + 0.37 * step as f64);
                sign * magnitude * (1.0 + 0.1 * i as f64)
            })
            .collect()
    }

    /// The paper's algorithm in `f64`, written from its formula (not from the code above):
    /// m̂ = m / (1 − β₁ᵗ), v̂ = v / (1 − β₂ᵗ), θ −= lr·m̂ / (√v̂ + ε).
    fn reference(theta0: &[f64], steps: usize, lr: f64, b1: f64, b2: f64, eps: f64) -> Vec<f64> {
        let n = theta0.len();
        let (mut theta, mut m, mut v) = (theta0.to_vec(), vec![0.0; n], vec![0.0; n]);
        for t in 1..=steps {
            let g = grads(n, t - 1);
            for i in 0..n {
                m[i] = b1 * m[i] + (1.0 - b1) * g[i];
                v[i] = b2 * v[i] + (1.0 - b2) * g[i] * g[i];
                let m_hat = m[i] / (1.0 - b1.powi(t as i32));
                let v_hat = v[i] / (1.0 - b2.powi(t as i32));
                theta[i] -= lr * m_hat / (v_hat.sqrt() + eps);
            }
        }
        theta
    }

    fn theta0(n: usize) -> Vec<f64> {
        (0..n).map(|i| 0.5 - 0.13 * i as f64).collect()
    }

    #[test]
    fn adam_follows_the_reference_formula_over_several_steps() {
        let (n, steps) = (23, 12);
        for (lr, b1, b2, eps) in [(1e-3, 0.9, 0.999, 1e-8), (5e-2, 0.8, 0.99, 1e-6)] {
            let want = reference(&theta0(n), steps, lr, b1, b2, eps);
            // f64: the same arithmetic up to rounding.
            let mut p64 = theta0(n);
            let mut a64 = Adam::<f64>::new(n, lr, b1, b2, eps);
            // f32: within f32 rounding of the parameters.
            let mut p32: Vec<f32> = theta0(n).iter().map(|&x| x as f32).collect();
            let mut a32 = Adam::<f32>::new(n, lr, b1, b2, eps);
            for t in 0..steps {
                let g = grads(n, t);
                a64.step(&mut p64, &g);
                let g32: Vec<f32> = g.iter().map(|&x| x as f32).collect();
                a32.step(&mut p32, &g32);
            }
            assert_eq!(a64.steps(), steps as u64);
            for i in 0..n {
                assert!(
                    (p64[i] - want[i]).abs() <= 1e-12 * want[i].abs().max(1.0),
                    "f64 parameter {i}: {} vs {}",
                    p64[i],
                    want[i]
                );
                assert!(
                    (p32[i] as f64 - want[i]).abs() <= 1e-6 * want[i].abs().max(1.0),
                    "f32 parameter {i}: {} vs {}",
                    p32[i],
                    want[i]
                );
            }
        }
    }

    #[test]
    fn the_first_step_is_lr_times_the_sign_of_the_gradient() {
        // At t = 1 the bias corrections give m̂ = g, v̂ = g²: a step of lr·g / (|g| + ε).
        let g = [3.0f64, -0.02, 4e-3, -250.0, 0.5];
        let lr = 1e-3;
        let mut p = vec![1.0f64; g.len()];
        let mut adam = Adam::<f64>::with_defaults(g.len(), lr);
        adam.step(&mut p, &g);
        for (i, (&pi, &gi)) in p.iter().zip(&g).enumerate() {
            let moved = 1.0 - pi;
            assert!(
                (moved - lr * gi.signum()).abs() <= 1e-5 * lr,
                "parameter {i}: moved {moved}, gradient {gi}"
            );
        }
    }

    #[test]
    fn step_into_equals_step_then_copy_bit_for_bit() {
        let n = 19;
        let mut a = Adam::<f32>::with_defaults(n, 1e-2);
        let mut b = a.clone();
        let mut pa: Vec<f32> = theta0(n).iter().map(|&x| x as f32).collect();
        let mut pb = pa.clone();
        let mut copy = vec![0.0f32; n];
        for t in 0..5 {
            let g: Vec<f32> = grads(n, t).iter().map(|&x| x as f32).collect();
            a.step(&mut pa, &g);
            b.step_into(&mut pb, &g, &mut copy);
            assert_eq!(pa, pb);
            assert_eq!(pa, copy);
        }
        assert_eq!(a, b);
    }

    #[test]
    fn adam_through_the_trait_equals_adam_directly() {
        let n = 11;
        let mut direct = Adam::<f32>::with_defaults(n, 1e-2);
        let mut boxed: Box<dyn Optimizer> = Box::new(direct.clone());
        let mut pd: Vec<f32> = theta0(n).iter().map(|&x| x as f32).collect();
        let mut pt = pd.clone();
        for t in 0..4 {
            let g: Vec<f32> = grads(n, t).iter().map(|&x| x as f32).collect();
            if t == 2 {
                direct.lr = 2e-3;
                boxed.set_lr(2e-3);
            }
            direct.step(&mut pd, &g);
            boxed.step(&mut pt, &g);
            let (bd, bt): (Vec<u32>, Vec<u32>) = (
                pd.iter().map(|x| x.to_bits()).collect(),
                pt.iter().map(|x| x.to_bits()).collect(),
            );
            assert_eq!(bd, bt, "step {t}");
        }
        assert_eq!(boxed.name(), "adam");
        assert_eq!(boxed.lr(), 2e-3);
        boxed.reset();
        let state = boxed.state();
        let names: Vec<&str> = state.iter().map(|s| s.0).collect();
        assert_eq!(names, ["m", "v", "step"]);
        assert!(state.iter().all(|(_, v)| v.iter().all(|&x| x == 0.0)));
    }

    #[test]
    fn a_resumed_adam_continues_bit_for_bit() {
        let n = 7;
        let g = |t: usize| -> Vec<f32> { grads(n, t).iter().map(|&x| x as f32).collect() };
        let mut a = Adam::<f32>::with_defaults(n, 1e-2);
        let mut pa: Vec<f32> = theta0(n).iter().map(|&x| x as f32).collect();
        for t in 0..3 {
            a.step(&mut pa, &g(t));
        }
        // Through the state tensors, as a checkpoint stores them.
        let mut b = Adam::<f32>::with_defaults(n, 1e-2);
        let saved: Vec<(&str, Vec<f32>)> = a
            .state()
            .into_iter()
            .map(|(k, v)| (k, v.to_vec()))
            .collect();
        for (name, values) in &saved {
            b.load_state(name, values).unwrap();
        }
        assert_eq!(b.steps(), 3);
        let mut pb = pa.clone();
        for t in 3..6 {
            a.step(&mut pa, &g(t));
            b.step(&mut pb, &g(t));
        }
        assert_eq!(a, b);
        assert_eq!(pa, pb);
    }

    #[test]
    fn the_step_count_round_trips_past_what_one_f32_holds() {
        let mut a = Adam::<f32>::with_defaults(1, 1e-3);
        let t = (1u64 << 30) + 12_345;
        a.set_steps(t);
        let step = a.state()[2].1.to_vec();
        let mut b = Adam::<f32>::with_defaults(1, 1e-3);
        b.load_state("step", &step).unwrap();
        assert_eq!(b.steps(), t);
    }

    #[test]
    fn a_wrong_state_tensor_is_refused() {
        let mut a = Adam::<f32>::with_defaults(3, 1e-3);
        assert!(a.load_state("m", &[0.0; 2]).is_err());
        assert!(a.load_state("v", &[0.0; 4]).is_err());
        assert!(a.load_state("ms", &[0.0; 3]).is_err());
        assert!(a.load_state("step", &[0.0]).is_err());
        assert!(a.load_state("step", &[0.0, 1.5]).is_err());
        assert!(a.load_state("step", &[-1.0, 0.0]).is_err());
        assert!(a.load_state("step", &[0.0, 16_777_216.0]).is_err());
        assert!(a.load_state("step", &[2.0, 5.0]).is_ok());
        assert_eq!(a.steps(), 2 * (1 << 24) + 5);
    }
}
