//! The hidden layers' activation functions (relu6, relu, tanh), by value and by slice.

use std::fmt;
use std::str::FromStr;

use super::scalar::{c, Scalar};

/// Hidden-layer activation function. Read through `FromStr` (case-insensitive, as the
/// `--activation` flag always was), written by its lowercase name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case", try_from = "String")]
pub enum Activation {
    /// min(max(x, 0), 6) (TF `relu6`, the original code's choice).
    Relu6,
    /// max(x, 0).
    Relu,
    /// tanh(x).
    Tanh,
}

impl Activation {
    /// All activations, in declaration order.
    pub const ALL: [Activation; 3] = [Activation::Relu6, Activation::Relu, Activation::Tanh];

    /// The lowercase name ("relu6", "relu", "tanh"), as accepted by `FromStr`.
    pub fn name(&self) -> &'static str {
        match self {
            Activation::Relu6 => "relu6",
            Activation::Relu => "relu",
            Activation::Tanh => "tanh",
        }
    }

    /// Applies the activation to one value.
    #[inline(always)]
    pub fn apply<T: Scalar>(self, z: T) -> T {
        match self {
            Activation::Relu6 => relu6(z),
            Activation::Relu => relu(z),
            Activation::Tanh => z.tanh(),
        }
    }

    /// Derivative at pre-activation `z` (with `a = apply(z)`). For relu6 it
    /// is 1 for 0 < z < 6 and 0 elsewhere; for relu 1 for z > 0 (like TF).
    #[inline(always)]
    pub fn derivative<T: Scalar>(self, z: T, a: T) -> T {
        match self {
            Activation::Relu6 => {
                if z > T::zero() && z < c(6.0) {
                    T::one()
                } else {
                    T::zero()
                }
            }
            Activation::Relu => {
                if z > T::zero() {
                    T::one()
                } else {
                    T::zero()
                }
            }
            Activation::Tanh => T::one() - a * a,
        }
    }

    /// a[i] = f(z[i]). Always inlined: called from a kernel of one level, it must be compiled
    /// with that level's target features (measured: not inlined into the `fma` build, it ran
    /// as baseline SSE2 code).
    #[inline(always)]
    pub(super) fn apply_slice<T: Scalar, const F: bool>(self, z: &[T], a: &mut [T]) {
        match self {
            Activation::Relu6 => a.iter_mut().zip(z).for_each(|(a, &z)| *a = relu6(z)),
            Activation::Relu => a.iter_mut().zip(z).for_each(|(a, &z)| *a = relu(z)),
            Activation::Tanh if F => a.iter_mut().zip(z).for_each(|(a, &z)| *a = z.tanh_fast()),
            Activation::Tanh => a.iter_mut().zip(z).for_each(|(a, &z)| *a = z.tanh()),
        }
    }

    /// delta[i] *= f'(z[i]).
    ///
    /// The relu masks use [`Scalar::keep_or_zero`]: written as `if keep { *d } else { 0 }`,
    /// LLVM emits a masked store (`vmaskmovps`), which took half of the backward pass's time
    /// (measured with perf).
    #[inline(always)]
    pub(super) fn mul_derivative_slice<T: Scalar>(self, z: &[T], a: &[T], delta: &mut [T]) {
        let zero = T::zero();
        let six: T = c(6.0);
        match self {
            Activation::Relu6 => delta
                .iter_mut()
                .zip(z)
                .for_each(|(d, &z)| *d = d.keep_or_zero(z > zero && z < six)),
            Activation::Relu => delta
                .iter_mut()
                .zip(z)
                .for_each(|(d, &z)| *d = d.keep_or_zero(z > zero)),
            Activation::Tanh => delta
                .iter_mut()
                .zip(a)
                .for_each(|(d, &a)| *d = *d * (T::one() - a * a)),
        }
    }
}

#[inline(always)]
pub(super) fn relu<T: Scalar>(z: T) -> T {
    if z > T::zero() {
        z
    } else {
        T::zero()
    }
}

#[inline(always)]
pub(super) fn relu6<T: Scalar>(z: T) -> T {
    let six: T = c(6.0);
    let z = if z > T::zero() { z } else { T::zero() };
    if z < six {
        z
    } else {
        six
    }
}

impl fmt::Display for Activation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Activation {
    type Err = String;

    /// Parses "relu6", "relu" or "tanh" (case-insensitive).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim();
        Activation::ALL
            .into_iter()
            .find(|a| a.name().eq_ignore_ascii_case(t))
            .ok_or_else(|| format!("unknown activation '{s}': valid choices are relu6, relu, tanh"))
    }
}

impl TryFrom<String> for Activation {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        s.parse()
    }
}
