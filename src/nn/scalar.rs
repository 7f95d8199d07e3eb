//! The element type of parameters and activations (`Scalar`: `f32` or `f64`).

use std::fmt;

use super::fast;

/// Floating-point element type of parameters and activations (`f32` or `f64`).
///
/// Note: `num_traits::ToPrimitive` (a supertrait of `Float`) also has a method
/// named `to_f64`, so in generic code call `Scalar::to_f64(x)`.
pub trait Scalar:
    num_traits::Float + Default + Copy + Send + Sync + fmt::Debug + std::iter::Sum + 'static
{
    /// Converts from `f64` (rounding for `f32`).
    fn from_f64(x: f64) -> Self;
    /// Converts to `f64`.
    fn to_f64(self) -> f64;
    /// `self` if `keep`, else zero, as a product with 1 or 0. `if keep { x } else { 0 }` (and
    /// even a bit mask) on a slice in place becomes a slow masked store (`vmaskmovps`); a
    /// product is stored unconditionally. It differs from the select only in the sign of a
    /// zero (−x·0 = −0), which no sum or update can turn into a different non-zero number.
    fn keep_or_zero(self, keep: bool) -> Self;
    /// tanh for the `fma` level: [`fast::tanh`] for `f32`; `f64` (the gradient checks' type)
    /// keeps the libm function.
    fn tanh_fast(self) -> Self;
    /// eˣ for the `fma` level ([`fast::exp`] for `f32`).
    fn exp_fast(self) -> Self;
    /// ln(1 + x) for x in [0, 1], for the `fma` level ([`fast::ln_1p_unit`] for `f32`).
    fn ln_1p_unit_fast(self) -> Self;
    /// The slice as `f32`, when `Self` is `f32`: the fused kernels' intrinsics are written for
    /// `f32` (`f64`, the gradient checks' type, runs their generic code).
    fn as_f32(s: &[Self]) -> Option<&[f32]>;
    /// [`Scalar::as_f32`] for a mutable slice.
    fn as_f32_mut(s: &mut [Self]) -> Option<&mut [f32]>;
}

impl Scalar for f32 {
    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        x as f32
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self as f64
    }
    #[inline(always)]
    fn keep_or_zero(self, keep: bool) -> Self {
        self * (keep as u8 as f32)
    }
    #[inline(always)]
    fn tanh_fast(self) -> Self {
        fast::tanh(self)
    }
    #[inline(always)]
    fn exp_fast(self) -> Self {
        fast::exp(self)
    }
    #[inline(always)]
    fn ln_1p_unit_fast(self) -> Self {
        fast::ln_1p_unit(self)
    }
    #[inline(always)]
    fn as_f32(s: &[Self]) -> Option<&[f32]> {
        Some(s)
    }
    #[inline(always)]
    fn as_f32_mut(s: &mut [Self]) -> Option<&mut [f32]> {
        Some(s)
    }
}

impl Scalar for f64 {
    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        x
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn keep_or_zero(self, keep: bool) -> Self {
        self * (keep as u8 as f64)
    }
    #[inline(always)]
    fn tanh_fast(self) -> Self {
        self.tanh()
    }
    #[inline(always)]
    fn exp_fast(self) -> Self {
        self.exp()
    }
    #[inline(always)]
    fn ln_1p_unit_fast(self) -> Self {
        self.ln_1p()
    }
    #[inline(always)]
    fn as_f32(_: &[Self]) -> Option<&[f32]> {
        None
    }
    #[inline(always)]
    fn as_f32_mut(_: &mut [Self]) -> Option<&mut [f32]> {
        None
    }
}

#[inline(always)]
pub(super) fn c<T: Scalar>(x: f64) -> T {
    T::from_f64(x)
}
