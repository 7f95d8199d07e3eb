//! Gradient clipping by global L2 norm.

use crate::nn::scalar::Scalar;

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
