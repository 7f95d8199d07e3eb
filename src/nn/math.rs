//! Scalar functions of the Gaussian policy: softplus, sigmoid, log-density and entropy.

use super::scalar::Scalar;

/// ln(2π) / 2.
pub(super) const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

/// Lower bound added to the softplus of the σ head (as in the original code).
pub const SIGMA_FLOOR: f64 = 1e-4;

/// Numerically stable softplus ln(1 + eᶻ) = max(z, 0) + ln(1 + e^(−|z|)).
#[inline(always)]
pub fn softplus<T: Scalar>(z: T) -> T {
    softplus_given_exp(z, (-z.abs()).exp())
}

/// [`softplus`] when e^(−|z|) is already known (its derivative needs it too).
#[inline(always)]
pub fn softplus_given_exp<T: Scalar>(z: T, exp_neg_abs: T) -> T {
    z.max(T::zero()) + exp_neg_abs.ln_1p()
}

/// Numerically stable logistic sigmoid 1 / (1 + e^(−z)) (the derivative of softplus).
#[inline(always)]
pub fn sigmoid<T: Scalar>(z: T) -> T {
    if z >= T::zero() {
        T::one() / (T::one() + (-z).exp())
    } else {
        let e = z.exp();
        e / (T::one() + e)
    }
}

/// log N(a | μ, σ²) of a one-dimensional Gaussian.
pub fn log_prob_gaussian(a: f64, mu: f64, sigma: f64) -> f64 {
    let u = (a - mu) / sigma;
    -0.5 * u * u - sigma.ln() - HALF_LN_2PI
}

/// Differential entropy of a one-dimensional Gaussian: ½ + ½ ln 2π + ln σ.
pub fn entropy_gaussian(sigma: f64) -> f64 {
    0.5 + HALF_LN_2PI + sigma.ln()
}
