//! Small, explicit multilayer perceptrons with hand-derived backward passes.
//!
//! # Why hand-written
//!
//! The networks used by AR-A3C are tiny: the actor maps a 3-dimensional
//! observation through one hidden layer of 200 units to two heads (μ and σ),
//! the critic maps it through 100 hidden units to one value. At this size a
//! general tensor library spends almost all of its time in dispatch,
//! allocation and graph bookkeeping. Measured with candle: 5.2 µs per acting
//! forward pass and 121 µs per forward + backward + RMSProp step on 10
//! samples; a plain hand-written version takes 0.17 µs and 8 µs. So this
//! module implements a small MLP directly on flat parameter vectors, with
//! the gradients derived by hand (checked against finite differences in
//! `tests/gradients.rs`).
//!
//! # Layout
//!
//! All parameters of a network live in one flat slice (`&[T]`, length
//! [`Mlp::param_count`]); [`LayerInfo`] records where each linear layer's
//! weight and bias live. Weights are stored *transposed*: `in_dim` rows of
//! `out_dim` contiguous values, so element `W[o][i]` of the usual `[out, in]`
//! matrix is at `weight_offset + i * out_dim + o`. With that layout the
//! forward pass of a wide layer is a sequence of axpy operations over
//! `out_dim` contiguous values, which the compiler vectorises. Each layer's
//! bias directly follows its weight.
//!
//! Forward and backward passes use a reusable [`Workspace`] that caches the
//! pre-activations and activations of a batch; after the first call with a
//! given batch size nothing is allocated.

pub mod fast;
mod fused;
mod heads;
pub mod optim;

pub use heads::{ActorStats, Critic, GaussianActor};

use std::fmt;
use std::str::FromStr;

use rand::Rng;
use rand_distr::StandardNormal;

/// Which build of the kernels runs. Chosen once per process (see [`kernels`]), or per thread
/// with [`with_kernels`] (the tests' way of running every level in one process).
///
/// Determinism holds per level and CPU feature set: the same level on the same CPU gives the same
/// numbers every time. The two *exact* levels give the same numbers as each other, bit for bit
/// (the policy file of a run does not depend on which of them trained it); `fma` does not, which
/// is why it is a level of its own and not a silent upgrade of `avx2`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Kernels {
    /// The kernels as written, compiled for the build's baseline target (SSE2 on x86-64).
    Portable,
    /// The same code compiled a second time with AVX2 enabled: wider vectors, no FMA, the same
    /// reduction order, so bit-identical to `Portable`.
    Avx2,
    /// AVX2 + fused multiply-add, more accumulators in the dot products and polynomial
    /// tanh / exp / softplus ([`fast`]). Deterministic with itself; differs from the exact
    /// levels in the last bits, which training does not notice (tested by convergence).
    Fma,
}

impl Kernels {
    /// Every level, exact ones first.
    pub const ALL: [Kernels; 3] = [Kernels::Portable, Kernels::Avx2, Kernels::Fma];

    /// The name `ARA3C_KERNELS` takes.
    pub fn name(self) -> &'static str {
        match self {
            Kernels::Portable => "portable",
            Kernels::Avx2 => "avx2",
            Kernels::Fma => "fma",
        }
    }

    /// Whether this CPU can run the level.
    pub fn available(self) -> bool {
        match self {
            Kernels::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Kernels::Avx2 => std::arch::is_x86_feature_detected!("avx2"),
            #[cfg(target_arch = "x86_64")]
            Kernels::Fma => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// Whether the level gives the portable kernels' numbers bit for bit.
    pub fn exact(self) -> bool {
        !matches!(self, Kernels::Fma)
    }

    /// The levels this CPU can run.
    pub fn available_levels() -> Vec<Kernels> {
        Kernels::ALL.into_iter().filter(|k| k.available()).collect()
    }

    /// The level used when nothing is asked for: the fastest this CPU runs (measured:
    /// docs/performance.md).
    pub fn default_level() -> Kernels {
        [Kernels::Fma, Kernels::Avx2]
            .into_iter()
            .find(|k| k.available())
            .unwrap_or(Kernels::Portable)
    }

    /// The level from the environment: `ARA3C_KERNELS=portable|avx2|fma`, else
    /// `ARA3C_NO_SIMD` (set: portable; the older switch), else [`Kernels::default_level`].
    /// A name this CPU cannot run, or an unknown one, is an error.
    pub fn from_env() -> Result<Kernels, String> {
        if let Some(v) = std::env::var_os("ARA3C_KERNELS") {
            let v = v.to_string_lossy();
            let k: Kernels = v.parse()?;
            return if k.available() {
                Ok(k)
            } else {
                Err(format!(
                    "ARA3C_KERNELS={v}: this CPU cannot run the {v} kernels"
                ))
            };
        }
        if std::env::var_os("ARA3C_NO_SIMD").is_some() {
            return Ok(Kernels::Portable);
        }
        Ok(Kernels::default_level())
    }
}

impl fmt::Display for Kernels {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Kernels {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim();
        Kernels::ALL
            .into_iter()
            .find(|k| k.name().eq_ignore_ascii_case(t))
            .ok_or_else(|| format!("unknown kernels '{s}': valid choices are portable, avx2, fma"))
    }
}

thread_local! {
    static KERNELS_OVERRIDE: std::cell::Cell<Option<Kernels>> = const { std::cell::Cell::new(None) };
}

/// The level the kernels run at on this thread: a [`with_kernels`] override, else the process's
/// level, read from the environment once ([`Kernels::from_env`]). A bad `ARA3C_KERNELS` is
/// reported once on standard error and the default level runs: the kernels cannot return an
/// error, and `ara3c` checks the variable up front ([`check_kernels_env`]) so that it never gets here.
#[inline]
pub fn kernels() -> Kernels {
    if let Some(k) = KERNELS_OVERRIDE.with(|o| o.get()) {
        return k;
    }
    static LEVEL: std::sync::OnceLock<Kernels> = std::sync::OnceLock::new();
    *LEVEL.get_or_init(|| {
        Kernels::from_env().unwrap_or_else(|e| {
            eprintln!(
                "warning: {e}; using the {} kernels",
                Kernels::default_level()
            );
            Kernels::default_level()
        })
    })
}

/// Checks `ARA3C_KERNELS` / `ARA3C_NO_SIMD`, so that a command can refuse a bad value in one line
/// before it trains.
pub fn check_kernels_env() -> Result<Kernels, String> {
    Kernels::from_env()
}

/// Runs `f` with the kernels of this thread at `level` (threads it spawns are not affected).
/// Panics if the CPU cannot run `level`.
pub fn with_kernels<R>(level: Kernels, f: impl FnOnce() -> R) -> R {
    assert!(level.available(), "this CPU cannot run the {level} kernels");
    struct Restore(Option<Kernels>);
    impl Drop for Restore {
        fn drop(&mut self) {
            KERNELS_OVERRIDE.with(|o| o.set(self.0));
        }
    }
    let _restore = Restore(KERNELS_OVERRIDE.with(|o| o.replace(Some(level))));
    f()
}

/// Whether the AVX2 builds of the kernels run (the `avx2` or `fma` level).
#[inline]
pub fn use_avx2() -> bool {
    kernels() != Kernels::Portable
}

/// Defines a method `$name` that runs `$imp` at the level [`kernels`] says: `$imp::<false>` as
/// written (portable), compiled for AVX2 (`$avx`, the same numbers: no FMA is enabled and every
/// reduction has a fixed order), or `$imp::<true>` compiled for AVX2 + FMA (`$fma`). The const
/// parameter tells the kernels whether to fuse ([`madd`]).
macro_rules! kernel_dispatch {
    ($(#[$doc:meta])* $vis:vis fn $name:ident / $avx:ident / $fma:ident / $imp:ident
        $(<$T:ident: $bound:path>)? (&mut $s:ident $(, $arg:ident: $ty:ty)* $(,)?) $(-> $ret:ty)?) => {
        kernel_dispatch!(@emit [$(#[$doc])*] [$vis] $name $avx $fma $imp [$($T: $bound)?] [$($T)?]
            [&mut $s] $s [$($arg: $ty),*] [$($ret)?]);
    };
    ($(#[$doc:meta])* $vis:vis fn $name:ident / $avx:ident / $fma:ident / $imp:ident
        $(<$T:ident: $bound:path>)? (&$s:ident $(, $arg:ident: $ty:ty)* $(,)?) $(-> $ret:ty)?) => {
        kernel_dispatch!(@emit [$(#[$doc])*] [$vis] $name $avx $fma $imp [$($T: $bound)?] [$($T)?]
            [&$s] $s [$($arg: $ty),*] [$($ret)?]);
    };
    (@emit [$($doc:tt)*] [$($vis:tt)*] $name:ident $avx:ident $fma:ident $imp:ident
        [$($gen:tt)*] [$($garg:ident)?] [$($recv:tt)*] $s:ident [$($arg:ident: $ty:ty),*]
        [$($ret:ty)?]) => {
        $($doc)*
        $($vis)* fn $name <$($gen)*> ($($recv)* $(, $arg: $ty)*) $(-> $ret)? {
            match $crate::nn::kernels() {
                #[cfg(target_arch = "x86_64")]
                // SAFETY: the level is only ever one the CPU runs (`Kernels::available`, checked
                // by `Kernels::from_env` and `with_kernels`), and Avx2 needs AVX2.
                $crate::nn::Kernels::Avx2 => unsafe { $s.$avx($($arg),*) },
                #[cfg(target_arch = "x86_64")]
                // SAFETY: as above; Fma needs AVX2 and FMA.
                $crate::nn::Kernels::Fma => unsafe { $s.$fma($($arg),*) },
                _ => $s.$imp::<$($garg,)? false>($($arg),*),
            }
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        unsafe fn $avx <$($gen)*> ($($recv)* $(, $arg: $ty)*) $(-> $ret)? {
            $s.$imp::<$($garg,)? false>($($arg),*)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        unsafe fn $fma <$($gen)*> ($($recv)* $(, $arg: $ty)*) $(-> $ret)? {
            $s.$imp::<$($garg,)? true>($($arg),*)
        }
    };
}
pub(crate) use kernel_dispatch;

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
fn c<T: Scalar>(x: f64) -> T {
    T::from_f64(x)
}

/// ln(2π) / 2.
const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

/// Lower bound added to the softplus of the σ head (as in the original code).
pub const SIGMA_FLOOR: f64 = 1e-4;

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
    fn apply_slice<T: Scalar, const F: bool>(self, z: &[T], a: &mut [T]) {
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
    fn mul_derivative_slice<T: Scalar>(self, z: &[T], a: &[T], delta: &mut [T]) {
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
fn relu<T: Scalar>(z: T) -> T {
    if z > T::zero() {
        z
    } else {
        T::zero()
    }
}

#[inline(always)]
fn relu6<T: Scalar>(z: T) -> T {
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

/// One linear layer's place in the flat parameter vector.
#[derive(Clone, Debug, PartialEq)]
pub struct LayerInfo {
    pub name: String,
    pub in_dim: usize,
    pub out_dim: usize,
    pub weight_offset: usize,
    pub bias_offset: usize,
}

impl LayerInfo {
    /// Number of weight entries (`in_dim * out_dim`).
    pub fn weight_len(&self) -> usize {
        self.in_dim * self.out_dim
    }

    /// The stored (transposed, `[in][out]`) weight slice.
    pub fn weight<'a, T>(&self, params: &'a [T]) -> &'a [T] {
        &params[self.weight_offset..self.weight_offset + self.weight_len()]
    }

    /// The bias slice (`out_dim` values).
    pub fn bias<'a, T>(&self, params: &'a [T]) -> &'a [T] {
        &params[self.bias_offset..self.bias_offset + self.out_dim]
    }

    /// Mutable stored weight (`[in][out]`) and bias slices.
    pub fn weight_bias_mut<'a, T>(&self, params: &'a mut [T]) -> (&'a mut [T], &'a mut [T]) {
        debug_assert_eq!(self.bias_offset, self.weight_offset + self.weight_len());
        params[self.weight_offset..self.bias_offset + self.out_dim].split_at_mut(self.weight_len())
    }

    /// The weight in the usual row-major `[out, in]` order.
    pub fn weight_out_in<T: Scalar>(&self, params: &[T]) -> Vec<T> {
        let w = self.weight(params);
        let mut res = vec![T::zero(); self.weight_len()];
        for (o, row) in res.chunks_exact_mut(self.in_dim).enumerate() {
            for (i, r) in row.iter_mut().enumerate() {
                *r = w[i * self.out_dim + o];
            }
        }
        res
    }

    /// Inverse of [`LayerInfo::weight_out_in`]: writes a row-major `[out, in]`
    /// weight into the (transposed) parameter storage.
    pub fn set_weight_out_in<T: Copy>(&self, params: &mut [T], w_out_in: &[T]) {
        assert_eq!(
            w_out_in.len(),
            self.weight_len(),
            "weight of layer {}",
            self.name
        );
        let (w, _) = self.weight_bias_mut(params);
        for (o, row) in w_out_in.chunks_exact(self.in_dim).enumerate() {
            for (i, &v) in row.iter().enumerate() {
                w[i * self.out_dim + o] = v;
            }
        }
    }
}

/// A multilayer perceptron: hidden trunk layers named "hidden0", "hidden1",
/// … each followed by the activation, then one or more linear heads (no
/// activation) reading the last hidden layer (or the input if there is no
/// hidden layer).
///
/// Parameters are ordered layer by layer (hidden layers, then heads in the
/// given order), each as weight (transposed) followed by bias.
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp {
    input: usize,
    hidden: Vec<usize>,
    activation: Activation,
    heads: Vec<(String, usize)>,
    layers: Vec<LayerInfo>,
    param_count: usize,
}

impl Mlp {
    /// Builds the layer table. Panics on a zero size or when `heads` is empty.
    pub fn new(
        input: usize,
        hidden: &[usize],
        activation: Activation,
        heads: &[(&str, usize)],
    ) -> Mlp {
        assert!(input > 0, "input dimension must be positive");
        assert!(
            hidden.iter().all(|&h| h > 0),
            "hidden sizes must be positive"
        );
        assert!(!heads.is_empty(), "an Mlp needs at least one head");
        assert!(
            heads.iter().all(|&(_, d)| d > 0),
            "head sizes must be positive"
        );
        let mut layers = Vec::with_capacity(hidden.len() + heads.len());
        let mut offset = 0;
        let mut push = |name: String, in_dim: usize, out_dim: usize| {
            let weight_offset = offset;
            let bias_offset = weight_offset + in_dim * out_dim;
            offset = bias_offset + out_dim;
            layers.push(LayerInfo {
                name,
                in_dim,
                out_dim,
                weight_offset,
                bias_offset,
            });
        };
        let mut prev = input;
        for (l, &h) in hidden.iter().enumerate() {
            push(format!("hidden{l}"), prev, h);
            prev = h;
        }
        for &(name, d) in heads {
            push(name.to_string(), prev, d);
        }
        Mlp {
            input,
            hidden: hidden.to_vec(),
            activation,
            heads: heads.iter().map(|&(n, d)| (n.to_string(), d)).collect(),
            layers,
            param_count: offset,
        }
    }

    /// All linear layers: hidden layers first, then heads.
    pub fn layers(&self) -> &[LayerInfo] {
        &self.layers
    }

    /// The layer with the given name.
    pub fn layer(&self, name: &str) -> Option<&LayerInfo> {
        self.layers.iter().find(|l| l.name == name)
    }

    /// The layer of head `head`.
    pub fn head_layer(&self, head: usize) -> &LayerInfo {
        &self.layers[self.hidden.len() + head]
    }

    /// Total number of parameters.
    pub fn param_count(&self) -> usize {
        self.param_count
    }

    pub fn input_dim(&self) -> usize {
        self.input
    }

    pub fn hidden(&self) -> &[usize] {
        &self.hidden
    }

    pub fn activation(&self) -> Activation {
        self.activation
    }

    /// Head names and output sizes.
    pub fn heads(&self) -> &[(String, usize)] {
        &self.heads
    }

    /// Weights N(0, std²) (the original code uses TF `random_normal_initializer(0, 0.1)`),
    /// biases zero (the `tf.layers.dense` default).
    pub fn init_params<T: Scalar, R: Rng + ?Sized>(&self, rng: &mut R, std: f64) -> Vec<T> {
        let mut params = vec![T::zero(); self.param_count];
        for layer in &self.layers {
            let (w, _) = layer.weight_bias_mut(&mut params);
            for v in w {
                let z: f64 = rng.sample(StandardNormal);
                *v = c(z * std);
            }
        }
        params
    }

    kernel_dispatch! {
        /// Forward a batch of `n` inputs (row-major `[n][input]`); outputs are read
        /// with [`Mlp::head_output`], and cached for [`Mlp::backward`].
        pub fn forward / forward_avx2 / forward_fma / forward_impl <T: Scalar>
            (&self, params: &[T], inputs: &[T], n: usize, ws: &mut Workspace<T>)
    }

    kernel_dispatch! {
        /// Forwards one input into row `row` of a workspace sized by [`Workspace::set_batch`];
        /// the other rows are left as they are. Row for row the same numbers as [`Mlp::forward`].
        pub fn forward_row / forward_row_avx2 / forward_row_fma / forward_row_impl <T: Scalar>
            (&self, params: &[T], input: &[T], row: usize, ws: &mut Workspace<T>)
    }

    kernel_dispatch! {
        /// Forwards `m` inputs (row-major `[m][input]`) into rows `first..first + m` of a
        /// workspace sized by [`Workspace::set_batch`]; the other rows are left as they are.
        /// The acting pass of a worker with several environments: one small matrix product per
        /// layer instead of `m` vector products. Row for row the same numbers as
        /// [`Mlp::forward`] and [`Mlp::forward_row`] (each output's terms in the same order).
        pub fn forward_rows / forward_rows_avx2 / forward_rows_fma / forward_rows_impl <T: Scalar>
            (&self, params: &[T], inputs: &[T], first: usize, m: usize, ws: &mut Workspace<T>)
    }

    #[inline(always)]
    fn forward_row_impl<T: Scalar, const F: bool>(
        &self,
        params: &[T],
        input: &[T],
        row: usize,
        ws: &mut Workspace<T>,
    ) {
        self.forward_rows_impl::<T, F>(params, input, row, 1, ws);
    }

    #[inline(always)]
    fn forward_rows_impl<T: Scalar, const F: bool>(
        &self,
        params: &[T],
        inputs: &[T],
        first: usize,
        m: usize,
        ws: &mut Workspace<T>,
    ) {
        assert_eq!(params.len(), self.param_count, "parameter count");
        assert_eq!(
            inputs.len(),
            m * self.input,
            "inputs must be [m][input_dim]"
        );
        ws.check(self);
        assert!(
            first + m <= ws.n,
            "rows {first}..{} of a workspace of {} rows",
            first + m,
            ws.n
        );
        let rows = |d: usize| first * d..(first + m) * d;
        let ni = self.input;
        ws.input[rows(ni)].copy_from_slice(inputs);
        let nh = self.hidden.len();
        let Workspace {
            input: inp,
            z,
            a,
            out,
            ..
        } = ws;
        // The fma level fuses the last hidden layer with one-output heads (`fused_heads`).
        let fused = if F { self.fused_heads() } else { 0 };
        let plain = if fused > 0 { nh - 1 } else { nh };
        for l in 0..plain {
            let li = &self.layers[l];
            let (prev, rest) = a.split_at_mut(l);
            let x: &[T] = if l == 0 {
                &inp[rows(ni)]
            } else {
                &prev[l - 1][rows(li.in_dim)]
            };
            let zr = &mut z[l][rows(li.out_dim)];
            linear_forward::<T, F>(
                li.weight(params),
                li.bias(params),
                x,
                zr,
                li.in_dim,
                li.out_dim,
            );
            self.activation
                .apply_slice::<T, F>(zr, &mut rest[0][rows(li.out_dim)]);
        }
        if fused > 0 {
            let l = nh - 1;
            let li = &self.layers[l];
            let (prev, rest) = a.split_at_mut(l);
            let x: &[T] = if l == 0 {
                &inp[rows(ni)]
            } else {
                &prev[l - 1][rows(li.in_dim)]
            };
            let (w, b) = (li.weight(params), li.bias(params));
            let (zl, al) = (&mut z[l][rows(li.out_dim)], &mut rest[0][rows(li.out_dim)]);
            let head = |k: usize| {
                let h = &self.layers[nh + k];
                (h.weight(params), h.bias(params)[0])
            };
            match (fused, self.activation) {
                (1, act) => {
                    let (w0, b0) = head(0);
                    let y0 = &mut out[0][first..first + m];
                    fused_rows::<T, 1>(w, b, x, li.in_dim, m, zl, al, [w0], act, |r, d| {
                        y0[r] = b0 + d[0];
                    });
                }
                (_, act) => {
                    let ((w0, b0), (w1, b1)) = (head(0), head(1));
                    let (o0, o1) = out.split_at_mut(1);
                    let (y0, y1) = (&mut o0[0][first..first + m], &mut o1[0][first..first + m]);
                    fused_rows::<T, 2>(w, b, x, li.in_dim, m, zl, al, [w0, w1], act, |r, d| {
                        y0[r] = b0 + d[0];
                        y1[r] = b1 + d[1];
                    });
                }
            }
            return;
        }
        let x: &[T] = if nh == 0 {
            &inp[rows(ni)]
        } else {
            &a[nh - 1][rows(self.hidden[nh - 1])]
        };
        for (k, y) in out.iter_mut().enumerate() {
            let li = &self.layers[nh + k];
            linear_forward::<T, F>(
                li.weight(params),
                li.bias(params),
                x,
                &mut y[rows(li.out_dim)],
                li.in_dim,
                li.out_dim,
            );
        }
    }

    /// The number of heads the fused kernels of the `fma` level serve, 0 if they do not apply:
    /// at least one hidden layer and one or two heads of one output each (the pendulum's actor,
    /// μ and σ, and critic, V).
    #[inline(always)]
    fn fused_heads(&self) -> usize {
        let k = self.heads.len();
        if !self.hidden.is_empty() && k <= 2 && self.heads.iter().all(|h| h.1 == 1) {
            k
        } else {
            0
        }
    }

    #[inline(always)]
    fn forward_impl<T: Scalar, const F: bool>(
        &self,
        params: &[T],
        inputs: &[T],
        n: usize,
        ws: &mut Workspace<T>,
    ) {
        assert_eq!(
            inputs.len(),
            n * self.input,
            "inputs must be [n][input_dim]"
        );
        ws.check(self);
        ws.prepare(n);
        // The batch is rows 0..n: row for row the same code, so the same numbers, as acting.
        self.forward_rows_impl::<T, F>(params, inputs, 0, n, ws);
    }

    /// Output of head `head` from the last forward pass, `[n][head_dim]`.
    pub fn head_output<'a, T: Scalar>(&self, ws: &'a Workspace<T>, head: usize) -> &'a [T] {
        &ws.out[head]
    }

    kernel_dispatch! {
        /// Backward from d(loss)/d(head outputs) (one slice per head, each
        /// `[n][head_dim]`); ACCUMULATES (`+=`) into `grads` (length
        /// `param_count`). Uses the cache from the last forward pass.
        pub fn backward / backward_avx2 / backward_fma / backward_impl <T: Scalar>
            (&self, params: &[T], ws: &mut Workspace<T>, d_heads: &[&[T]], grads: &mut [T])
    }

    #[inline(always)]
    fn backward_impl<T: Scalar, const F: bool>(
        &self,
        params: &[T],
        ws: &mut Workspace<T>,
        d_heads: &[&[T]],
        grads: &mut [T],
    ) {
        assert_eq!(params.len(), self.param_count, "parameter count");
        assert_eq!(grads.len(), self.param_count, "gradient length");
        assert_eq!(
            d_heads.len(),
            self.heads.len(),
            "one gradient slice per head"
        );
        ws.check(self);
        let n = ws.n;
        let nh = self.hidden.len();
        let Workspace {
            input, z, a, delta, ..
        } = ws;
        // The fma level fuses the heads' backward pass with the last hidden layer's delta.
        let fused = if F { self.fused_heads() } else { 0 };
        if fused > 0 {
            let l = nh - 1;
            let h = self.hidden[l];
            for (k, d) in d_heads.iter().enumerate() {
                assert_eq!(d.len(), n, "gradient of head {}", self.layers[nh + k].name);
            }
            let hw = |k: usize| self.layers[nh + k].weight(params);
            let act = self.activation;
            // One hidden layer (the pendulum's networks): the whole pass in one kernel.
            if nh == 1 {
                let (g_hidden, g_heads) = grads.split_at_mut(self.layers[nh].weight_offset);
                if fused_backward_one_layer(
                    self.input, h, fused, g_hidden, g_heads, hw, d_heads, input, &z[0], &a[0], act,
                ) {
                    return;
                }
            }
            // Head k's weight and bias are `h + 1` values, the heads one after the other.
            let g_heads = &mut grads[self.layers[nh].weight_offset..];
            if fused == 1 {
                let (gw0, gb0) = g_heads[..h + 1].split_at_mut(h);
                gb0[0] = gb0[0] + sum_in_order(d_heads[0]);
                fused_backward_heads::<T, 1>(
                    [gw0],
                    [hw(0)],
                    [d_heads[0]],
                    &a[l],
                    &z[l],
                    &mut delta[l],
                    act,
                );
            } else {
                let (g0, g1) = g_heads[..2 * (h + 1)].split_at_mut(h + 1);
                let (gw0, gb0) = g0.split_at_mut(h);
                let (gw1, gb1) = g1.split_at_mut(h);
                gb0[0] = gb0[0] + sum_in_order(d_heads[0]);
                gb1[0] = gb1[0] + sum_in_order(d_heads[1]);
                fused_backward_heads::<T, 2>(
                    [gw0, gw1],
                    [hw(0), hw(1)],
                    [d_heads[0], d_heads[1]],
                    &a[l],
                    &z[l],
                    &mut delta[l],
                    act,
                );
            }
        } else {
            if nh > 0 {
                delta[nh - 1].fill(T::zero());
            }
            for (k, &d) in d_heads.iter().enumerate() {
                let li = &self.layers[nh + k];
                assert_eq!(d.len(), n * li.out_dim, "gradient of head {}", li.name);
                let x: &[T] = if nh == 0 { input } else { &a[nh - 1] };
                let (gw, gb) = li.weight_bias_mut(grads);
                linear_backward_params::<T, F>(gw, gb, x, d, li.in_dim, li.out_dim);
                if nh > 0 {
                    linear_backward_input::<T, F>(
                        li.weight(params),
                        d,
                        &mut delta[nh - 1],
                        li.in_dim,
                        li.out_dim,
                    );
                }
            }
        }
        for l in (0..nh).rev() {
            let li = &self.layers[l];
            let (lo, hi) = delta.split_at_mut(l);
            let d = &mut hi[0];
            if !(fused > 0 && l == nh - 1) {
                self.activation.mul_derivative_slice(&z[l], &a[l], d);
            }
            let x: &[T] = if l == 0 { input } else { &a[l - 1] };
            let (gw, gb) = li.weight_bias_mut(grads);
            linear_backward_params::<T, F>(gw, gb, x, d, li.in_dim, li.out_dim);
            if l > 0 {
                let dx = &mut lo[l - 1];
                dx.fill(T::zero());
                linear_backward_input::<T, F>(li.weight(params), d, dx, li.in_dim, li.out_dim);
            }
        }
    }
}

/// Per-batch cache of a forward pass (pre-activations, activations, head
/// outputs) plus scratch space for the backward pass. Buffers grow on the
/// first call with a larger batch and are then reused.
#[derive(Clone, Debug, Default)]
pub struct Workspace<T> {
    n: usize,
    input_dim: usize,
    hidden: Vec<usize>,
    head_dims: Vec<usize>,
    input: Vec<T>,
    z: Vec<Vec<T>>,
    a: Vec<Vec<T>>,
    delta: Vec<Vec<T>>,
    out: Vec<Vec<T>>,
    dhead: Vec<Vec<T>>,
}

impl<T: Scalar> Workspace<T> {
    pub fn new(mlp: &Mlp) -> Self {
        let nh = mlp.hidden.len();
        let nk = mlp.heads.len();
        Workspace {
            n: 0,
            input_dim: mlp.input,
            hidden: mlp.hidden.clone(),
            head_dims: mlp.heads.iter().map(|h| h.1).collect(),
            input: Vec::new(),
            z: vec![Vec::new(); nh],
            a: vec![Vec::new(); nh],
            delta: vec![Vec::new(); nh],
            out: vec![Vec::new(); nk],
            dhead: vec![Vec::new(); nk],
        }
    }

    /// Sizes the workspace for a batch of `n` rows to be filled by [`Mlp::forward_row`].
    /// Growing zero-fills the new space; keeping the size costs nothing.
    pub fn set_batch(&mut self, mlp: &Mlp, n: usize) {
        self.check(mlp);
        self.prepare(n);
    }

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

    fn check(&self, mlp: &Mlp) {
        debug_assert!(
            self.input_dim == mlp.input
                && self.hidden == mlp.hidden
                && self.head_dims.len() == mlp.heads.len()
                && self
                    .head_dims
                    .iter()
                    .zip(&mlp.heads)
                    .all(|(a, b)| *a == b.1),
            "workspace built for a different network"
        );
    }

    fn prepare(&mut self, n: usize) {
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

// ---------------------------------------------------------------------------
// Kernels. Each is generic over `F`: fuse multiply-adds (`madd`), or not. `mul_add` is only
// written behind `F`, which only the AVX2 + FMA build sets: elsewhere it would be a libm call.
//
// The loops are register-blocked: a block of `B` outputs is kept in an array that the compiler
// holds in vector registers while every input is added into it, and stored once. Each output
// still sees its terms in the same order as the plain loops (bias, then input 0, 1, …, or sample
// 0, 1, …), so the blocking changes no number; it removes the loads and stores of the output
// between the terms, which bounded the old axpy loops.

/// acc + a·b, fused (one rounding) when `F`.
#[inline(always)]
fn madd<T: Scalar, const F: bool>(acc: T, a: T, b: T) -> T {
    if F {
        a.mul_add(b, acc)
    } else {
        acc + a * b
    }
}

/// Outputs per register block: 32 `f32` are four AVX2 registers.
const BLOCK: usize = 32;
/// The block size for what is left after the 32-blocks (one AVX2 register of `f32`).
const SMALL_BLOCK: usize = 8;

/// Σ a[i]·b[i] with 8 independent accumulators, in a fixed order (vectorises for f32/f64).
/// Tried and dropped for the `fma` level: 32 accumulators (four registers in flight); LLVM
/// vectorised them with shuffles and spills, +30 % instructions in the acting pass (callgrind).
#[inline(always)]
fn dot<T: Scalar, const F: bool>(a: &[T], b: &[T]) -> T {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [T::zero(); 8];
    let ca = a.chunks_exact(8);
    let cb = b.chunks_exact(8);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for j in 0..8 {
            acc[j] = madd::<T, F>(acc[j], x[j], y[j]);
        }
    }
    let mut tail = T::zero();
    for (&x, &y) in ra.iter().zip(rb) {
        tail = madd::<T, F>(tail, x, y);
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// y += alpha·x.
#[inline(always)]
fn axpy<T: Scalar, const F: bool>(alpha: T, x: &[T], y: &mut [T]) {
    for (y, &x) in y.iter_mut().zip(x) {
        *y = madd::<T, F>(*y, alpha, x);
    }
}

/// Columns `o0..o0+B` of y = b + Σ_i x[i]·W[i][·] for one sample (W stored `[in][out]`).
#[inline(always)]
fn forward_block<T: Scalar, const F: bool, const B: usize>(
    w: &[T],
    b: &[T],
    x: &[T],
    y: &mut [T],
    o0: usize,
    out_dim: usize,
) {
    let mut acc = [T::zero(); B];
    acc.copy_from_slice(&b[o0..o0 + B]);
    for (&xi, wr) in x.iter().zip(w.chunks_exact(out_dim)) {
        let wr = &wr[o0..o0 + B];
        for j in 0..B {
            acc[j] = madd::<T, F>(acc[j], xi, wr[j]);
        }
    }
    y[o0..o0 + B].copy_from_slice(&acc);
}

/// y[s][o] = b[o] + Σ_i x[s][i]·W[o][i] for all samples s (W stored `[in][out]`).
#[inline(always)]
fn linear_forward<T: Scalar, const F: bool>(
    w: &[T],
    b: &[T],
    x: &[T],
    y: &mut [T],
    in_dim: usize,
    out_dim: usize,
) {
    if out_dim == 1 {
        let b0 = b[0];
        for (xr, yv) in x.chunks_exact(in_dim).zip(y.iter_mut()) {
            *yv = b0 + dot::<T, F>(xr, w);
        }
        return;
    }
    for (xr, yr) in x.chunks_exact(in_dim).zip(y.chunks_exact_mut(out_dim)) {
        let mut o = 0;
        while o + BLOCK <= out_dim {
            forward_block::<T, F, BLOCK>(w, b, xr, yr, o, out_dim);
            o += BLOCK;
        }
        while o + SMALL_BLOCK <= out_dim {
            forward_block::<T, F, SMALL_BLOCK>(w, b, xr, yr, o, out_dim);
            o += SMALL_BLOCK;
        }
        while o < out_dim {
            forward_block::<T, F, 1>(w, b, xr, yr, o, out_dim);
            o += 1;
        }
    }
}

/// Columns `o0..o0+B` of gW[i][·] += Σ_s x[s][i]·d[s][·] (all i) and gb[·] += Σ_s d[s][·].
#[inline(always)]
fn backward_params_block<T: Scalar, const F: bool, const B: usize>(
    gw: &mut [T],
    gb: &mut [T],
    x: &[T],
    d: &[T],
    in_dim: usize,
    o0: usize,
    out_dim: usize,
) {
    let mut acc = [T::zero(); B];
    acc.copy_from_slice(&gb[o0..o0 + B]);
    for dr in d.chunks_exact(out_dim) {
        let dr = &dr[o0..o0 + B];
        for j in 0..B {
            // One times d: exact whether fused or not, as the old `axpy(1, d, gb)` was.
            acc[j] = acc[j] + dr[j];
        }
    }
    gb[o0..o0 + B].copy_from_slice(&acc);
    for (i, gwr) in gw.chunks_exact_mut(out_dim).enumerate() {
        let gwr = &mut gwr[o0..o0 + B];
        acc.copy_from_slice(gwr);
        for (xr, dr) in x.chunks_exact(in_dim).zip(d.chunks_exact(out_dim)) {
            let xi = xr[i];
            let dr = &dr[o0..o0 + B];
            for j in 0..B {
                acc[j] = madd::<T, F>(acc[j], xi, dr[j]);
            }
        }
        gwr.copy_from_slice(&acc);
    }
}

/// Entries `i0..i0+B` of gw[·] += Σ_s d[s]·x[s][·]: the weight gradient of a one-output layer.
#[inline(always)]
fn backward_params_column_block<T: Scalar, const F: bool, const B: usize>(
    gw: &mut [T],
    x: &[T],
    d: &[T],
    in_dim: usize,
    i0: usize,
) {
    let mut acc = [T::zero(); B];
    acc.copy_from_slice(&gw[i0..i0 + B]);
    for (xr, &dv) in x.chunks_exact(in_dim).zip(d) {
        let xr = &xr[i0..i0 + B];
        for j in 0..B {
            acc[j] = madd::<T, F>(acc[j], dv, xr[j]);
        }
    }
    gw[i0..i0 + B].copy_from_slice(&acc);
}

/// gW[i][o] += Σ_s x[s][i]·d[s][o]; gb[o] += Σ_s d[s][o] (sums over s in sample order).
#[inline(always)]
fn linear_backward_params<T: Scalar, const F: bool>(
    gw: &mut [T],
    gb: &mut [T],
    x: &[T],
    d: &[T],
    in_dim: usize,
    out_dim: usize,
) {
    if out_dim == 1 {
        let mut sb = T::zero();
        for &dv in d {
            sb = sb + dv;
        }
        gb[0] = gb[0] + sb;
        let mut i = 0;
        while i + BLOCK <= in_dim {
            backward_params_column_block::<T, F, BLOCK>(gw, x, d, in_dim, i);
            i += BLOCK;
        }
        while i + SMALL_BLOCK <= in_dim {
            backward_params_column_block::<T, F, SMALL_BLOCK>(gw, x, d, in_dim, i);
            i += SMALL_BLOCK;
        }
        while i < in_dim {
            backward_params_column_block::<T, F, 1>(gw, x, d, in_dim, i);
            i += 1;
        }
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if F {
        if let (Some(gw), Some(gb), Some(x), Some(d)) = (
            T::as_f32_mut(gw),
            T::as_f32_mut(gb),
            T::as_f32(x),
            T::as_f32(d),
        ) {
            // SAFETY: `F` is set at the `fma` level only, on a CPU with AVX2 + FMA.
            unsafe { fused::backward_params(gw, gb, x, d, in_dim, out_dim) };
            return;
        }
    }
    let mut o = 0;
    while o + BLOCK <= out_dim {
        backward_params_block::<T, F, BLOCK>(gw, gb, x, d, in_dim, o, out_dim);
        o += BLOCK;
    }
    while o + SMALL_BLOCK <= out_dim {
        backward_params_block::<T, F, SMALL_BLOCK>(gw, gb, x, d, in_dim, o, out_dim);
        o += SMALL_BLOCK;
    }
    while o < out_dim {
        backward_params_block::<T, F, 1>(gw, gb, x, d, in_dim, o, out_dim);
        o += 1;
    }
}

/// dx[s][i] += Σ_o W[o][i]·d[s][o].
///
/// Tried: letting the first head assign instead of zero-filling `dx` and adding. It changed
/// the bytes of a two-hidden-layer run (the exact levels must not), so it was dropped.
#[inline(always)]
fn linear_backward_input<T: Scalar, const F: bool>(
    w: &[T],
    d: &[T],
    dx: &mut [T],
    in_dim: usize,
    out_dim: usize,
) {
    if out_dim == 1 {
        for (dxr, &dv) in dx.chunks_exact_mut(in_dim).zip(d) {
            axpy::<T, F>(dv, w, dxr);
        }
    } else {
        for (dxr, dr) in dx.chunks_exact_mut(in_dim).zip(d.chunks_exact(out_dim)) {
            for (dxi, wr) in dxr.iter_mut().zip(w.chunks_exact(out_dim)) {
                *dxi = *dxi + dot::<T, F>(wr, dr);
            }
        }
    }
}

// ---------------------------------------------------------------------------
// Fused kernels of the `fma` level, for the shape of the pendulum's networks: the last hidden
// layer followed by one or two heads of one output each (`Mlp::fused_heads`). Each output sees
// its terms in the same order as the unfused kernels above (so the numbers are the `fma` level's
// as before); what changes is that a block of hidden units is used while it is in registers.

/// The activations the fused intrinsics cover (tanh runs the generic code).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn fused_relu(act: Activation) -> Option<fused::Relu> {
    match act {
        Activation::Relu6 => Some(fused::Relu::Six),
        Activation::Relu => Some(fused::Relu::Plain),
        Activation::Tanh => None,
    }
}

/// Lanes of a head accumulator: one AVX2 register of `f32` (the order of `dot`'s 8 sums).
const LANES: usize = 8;

/// Σ v in order from zero (a head's bias gradient, as `linear_backward_params` sums it).
#[inline(always)]
fn sum_in_order<T: Scalar>(v: &[T]) -> T {
    let mut s = T::zero();
    for &x in v {
        s = s + x;
    }
    s
}

/// Rows of x (`[m][in]`) through the last hidden layer (W `[in][h]`, b), writing z and
/// a = f(z) (`[m][h]`), and the K one-output heads' dot products Σ_o a[o]·hw[k][o] per row,
/// handed to `store(row, dots)` (the caller adds the biases).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn fused_rows<T: Scalar, const K: usize>(
    w: &[T],
    b: &[T],
    x: &[T],
    in_dim: usize,
    m: usize,
    z: &mut [T],
    a: &mut [T],
    hw: [&[T]; K],
    act: Activation,
    mut store: impl FnMut(usize, [T; K]),
) {
    // Sizes from the row count, not from divisions: an integer division (and `chunks_exact`
    // zipped, which divides for its length) costs tens of cycles on the acting path.
    let h = b.len();
    assert!(x.len() == m * in_dim && z.len() == m * h && a.len() == m * h);
    #[cfg(target_arch = "x86_64")]
    if let (Some(r), Some(w), Some(b), Some(x), Some(z), Some(a)) = (
        fused_relu(act),
        T::as_f32(w),
        T::as_f32(b),
        T::as_f32(x),
        T::as_f32_mut(z),
        T::as_f32_mut(a),
    ) {
        let hw: [&[f32]; K] = std::array::from_fn(|k| T::as_f32(hw[k]).expect("f32"));
        // Several rows (a worker's environments, a batch): blocks of rows share each block of
        // units' loads, and their head sums are independent chains (same numbers row for row).
        let mut row = 0;
        macro_rules! row_blocks {
            ($ni:literal, $r:expr) => {
                while row + $r <= m {
                    let (xr, zr, ar) = (
                        &x[row * $ni..(row + $r) * $ni],
                        &mut z[row * h..(row + $r) * h],
                        &mut a[row * h..(row + $r) * h],
                    );
                    // SAFETY: the fused kernels run at the `fma` level only (AVX2 + FMA).
                    let dots = unsafe {
                        match r {
                            fused::Relu::Six => {
                                fused::forward_rows::<K, $ni, $r, true>(w, b, xr, zr, ar, &hw)
                            }
                            fused::Relu::Plain => {
                                fused::forward_rows::<K, $ni, $r, false>(w, b, xr, zr, ar, &hw)
                            }
                        }
                    };
                    for (j, d) in dots.into_iter().enumerate() {
                        store(row + j, d.map(|v| T::from_f64(v as f64)));
                    }
                    row += $r;
                }
            };
        }
        if m > 1 {
            // Rows per block: enough chains in flight, few enough registers (the critic's one
            // head: 4 rows; the actor's two: 2).
            match (in_dim, K) {
                (3, 1) => row_blocks!(3, 4),
                (3, _) => row_blocks!(3, 4),
                (1, 1) => row_blocks!(1, 4),
                (1, _) => row_blocks!(1, 2),
                (2, 1) => row_blocks!(2, 4),
                (2, _) => row_blocks!(2, 2),
                (4, 1) => row_blocks!(4, 4),
                (4, _) => row_blocks!(4, 2),
                _ => {}
            }
        }
        for row in row..m {
            let xr = &x[row * in_dim..(row + 1) * in_dim];
            let zr = &mut z[row * h..(row + 1) * h];
            let ar = &mut a[row * h..(row + 1) * h];
            // SAFETY: the fused kernels run at the `fma` level only, on a CPU with AVX2 + FMA.
            let dots = unsafe {
                match in_dim {
                    3 => fused::forward_row::<K, 3>(w, b, xr, zr, ar, &hw, r),
                    1 => fused::forward_row::<K, 1>(w, b, xr, zr, ar, &hw, r),
                    2 => fused::forward_row::<K, 2>(w, b, xr, zr, ar, &hw, r),
                    4 => fused::forward_row::<K, 4>(w, b, xr, zr, ar, &hw, r),
                    _ => fused::forward_row::<K, 0>(w, b, xr, zr, ar, &hw, r),
                }
            };
            store(row, dots.map(|v| T::from_f64(v as f64)));
        }
        return;
    }
    let rows = x
        .chunks_exact(in_dim)
        .zip(z.chunks_exact_mut(h))
        .zip(a.chunks_exact_mut(h));
    for (r, ((xr, zr), ar)) in rows.enumerate() {
        let dots = match act {
            Activation::Relu6 => fused_row::<T, K>(w, b, xr, zr, ar, &hw, relu6),
            Activation::Relu => fused_row::<T, K>(w, b, xr, zr, ar, &hw, relu),
            Activation::Tanh => fused_row::<T, K>(w, b, xr, zr, ar, &hw, T::tanh_fast),
        };
        store(r, dots);
    }
}

/// One row of [`fused_rows`]: units by blocks of `BLOCK`, then `LANES`, then one.
#[inline(always)]
fn fused_row<T: Scalar, const K: usize>(
    w: &[T],
    b: &[T],
    x: &[T],
    z: &mut [T],
    a: &mut [T],
    hw: &[&[T]; K],
    f: impl Fn(T) -> T + Copy,
) -> [T; K] {
    let h = b.len();
    let mut acc = [[T::zero(); LANES]; K];
    let mut o = 0;
    while o + BLOCK <= h {
        fused_block::<T, K, BLOCK>(w, b, x, z, a, hw, f, o, &mut acc);
        o += BLOCK;
    }
    while o + LANES <= h {
        fused_block::<T, K, LANES>(w, b, x, z, a, hw, f, o, &mut acc);
        o += LANES;
    }
    let mut tail = [T::zero(); K];
    while o < h {
        let mut zv = b[o];
        for (&xi, wr) in x.iter().zip(w.chunks_exact(h)) {
            zv = madd::<T, true>(zv, xi, wr[o]);
        }
        z[o] = zv;
        let av = f(zv);
        a[o] = av;
        for k in 0..K {
            tail[k] = madd::<T, true>(tail[k], av, hw[k][o]);
        }
        o += 1;
    }
    let mut dots = [T::zero(); K];
    for k in 0..K {
        let s = &acc[k];
        dots[k] = ((s[0] + s[4]) + (s[1] + s[5])) + ((s[2] + s[6]) + (s[3] + s[7])) + tail[k];
    }
    dots
}

/// Units `o..o + B` (B a multiple of `LANES`) of [`fused_row`].
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn fused_block<T: Scalar, const K: usize, const B: usize>(
    w: &[T],
    b: &[T],
    x: &[T],
    z: &mut [T],
    a: &mut [T],
    hw: &[&[T]; K],
    f: impl Fn(T) -> T,
    o: usize,
    acc: &mut [[T; LANES]; K],
) {
    let h = b.len();
    let mut zb = [T::zero(); B];
    zb.copy_from_slice(&b[o..o + B]);
    for (&xi, wr) in x.iter().zip(w.chunks_exact(h)) {
        let wr = &wr[o..o + B];
        for j in 0..B {
            zb[j] = madd::<T, true>(zb[j], xi, wr[j]);
        }
    }
    z[o..o + B].copy_from_slice(&zb);
    let mut ab = [T::zero(); B];
    for j in 0..B {
        ab[j] = f(zb[j]);
    }
    a[o..o + B].copy_from_slice(&ab);
    for k in 0..K {
        let wk = &hw[k][o..o + B];
        for c in 0..B / LANES {
            for j in 0..LANES {
                acc[k][j] = madd::<T, true>(acc[k][j], ab[c * LANES + j], wk[c * LANES + j]);
            }
        }
    }
}

/// The backward pass of K one-output heads on the last hidden layer (a, z `[n][h]`), fused:
/// gw[k][o] += Σ_s d[k][s]·a[s][o] (the heads' weight gradients), and the layer's delta
/// delta[s][o] = (Σ_k d[k][s]·hw[k][o])·f'(z[s][o]), *assigned* (no zero-fill first).
#[inline(always)]
fn fused_backward_heads<T: Scalar, const K: usize>(
    mut gw: [&mut [T]; K],
    hw: [&[T]; K],
    d: [&[T]; K],
    a: &[T],
    z: &[T],
    delta: &mut [T],
    act: Activation,
) {
    let h = hw[0].len();
    #[cfg(target_arch = "x86_64")]
    if let (Some(r), Some(a), Some(z), Some(delta)) = (
        fused_relu(act),
        T::as_f32(a),
        T::as_f32(z),
        T::as_f32_mut(delta),
    ) {
        let mut gw: [&mut [f32]; K] = gw.map(|g| T::as_f32_mut(g).expect("f32"));
        let hw: [&[f32]; K] = hw.map(|v| T::as_f32(v).expect("f32"));
        let d: [&[f32]; K] = d.map(|v| T::as_f32(v).expect("f32"));
        // SAFETY: the fused kernels run at the `fma` level only, on a CPU with AVX2 + FMA.
        unsafe { fused::backward_heads::<K>(&mut gw, &hw, &d, a, z, delta, r) };
        return;
    }
    let mut o = 0;
    while o + BACK_BLOCK <= h {
        fused_backward_block::<T, K, BACK_BLOCK>(&mut gw, &hw, &d, a, z, delta, act, o, h);
        o += BACK_BLOCK;
    }
    while o + LANES <= h {
        fused_backward_block::<T, K, LANES>(&mut gw, &hw, &d, a, z, delta, act, o, h);
        o += LANES;
    }
    while o < h {
        fused_backward_block::<T, K, 1>(&mut gw, &hw, &d, a, z, delta, act, o, h);
        o += 1;
    }
}

/// The backward pass of a one-hidden-layer network (input `[n][in_dim]` → `h` units → `heads`
/// one-output heads) as one intrinsics kernel ([`fused::backward_one_layer`]): the heads' and
/// the hidden layer's gradients, added into `g_hidden` (the layer's weight then bias) and
/// `g_heads` (each head's weight then bias), without storing the hidden delta. The same numbers
/// as [`fused_backward_heads`] then `linear_backward_params`. Returns false, doing nothing,
/// where it does not apply: not `f32`, tanh, one hidden unit, or more than 4 inputs.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn fused_backward_one_layer<'p, T: Scalar>(
    in_dim: usize,
    h: usize,
    heads: usize,
    g_hidden: &mut [T],
    g_heads: &mut [T],
    hw: impl Fn(usize) -> &'p [T],
    d: &[&[T]],
    x: &[T],
    z: &[T],
    a: &[T],
    act: Activation,
) -> bool {
    #[cfg(target_arch = "x86_64")]
    if let (Some(r), Some(gh), Some(gx), Some(x), Some(z), Some(a), true) = (
        fused_relu(act),
        T::as_f32_mut(g_hidden),
        T::as_f32_mut(g_heads),
        T::as_f32(x),
        T::as_f32(z),
        T::as_f32(a),
        h > 1 && (1..=4).contains(&in_dim),
    ) {
        let (gw, gb) = gh[..(in_dim + 1) * h].split_at_mut(in_dim * h);
        let hwf = |k: usize| T::as_f32(hw(k)).expect("f32");
        let df = |k: usize| T::as_f32(d[k]).expect("f32");
        macro_rules! run {
            ($k:literal, $gwh:expr, $hw:expr, $d:expr) => {
                // SAFETY: the fused kernels run at the `fma` level only (AVX2 + FMA).
                unsafe {
                    use fused::{backward_one_layer as one, Relu::Six};
                    let (g, w, d) = ($gwh, $hw, $d);
                    match (in_dim, r == Six) {
                        (3, true) => one::<$k, 3, true>(g, w, d, x, z, a, gw, gb),
                        (3, false) => one::<$k, 3, false>(g, w, d, x, z, a, gw, gb),
                        (1, true) => one::<$k, 1, true>(g, w, d, x, z, a, gw, gb),
                        (1, false) => one::<$k, 1, false>(g, w, d, x, z, a, gw, gb),
                        (2, true) => one::<$k, 2, true>(g, w, d, x, z, a, gw, gb),
                        (2, false) => one::<$k, 2, false>(g, w, d, x, z, a, gw, gb),
                        (_, true) => one::<$k, 4, true>(g, w, d, x, z, a, gw, gb),
                        (_, false) => one::<$k, 4, false>(g, w, d, x, z, a, gw, gb),
                    }
                }
            };
        }
        // Head k's weight and bias are `h + 1` values, the heads one after the other.
        if heads == 1 {
            let (gw0, gb0) = gx[..h + 1].split_at_mut(h);
            gb0[0] += sum_in_order(df(0));
            run!(1, &mut [gw0], &[hwf(0)], &[df(0)]);
        } else {
            let (g0, g1) = gx[..2 * (h + 1)].split_at_mut(h + 1);
            let (gw0, gb0) = g0.split_at_mut(h);
            let (gw1, gb1) = g1.split_at_mut(h);
            gb0[0] += sum_in_order(df(0));
            gb1[0] += sum_in_order(df(1));
            run!(2, &mut [gw0, gw1], &[hwf(0), hwf(1)], &[df(0), df(1)]);
        }
        return true;
    }
    false
}

/// Units of the fused backward pass per block: two AVX2 registers of `f32`.
const BACK_BLOCK: usize = 16;

/// Units `o..o + B` of [`fused_backward_heads`].
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn fused_backward_block<T: Scalar, const K: usize, const B: usize>(
    gw: &mut [&mut [T]; K],
    hw: &[&[T]; K],
    d: &[&[T]; K],
    a: &[T],
    z: &[T],
    delta: &mut [T],
    act: Activation,
    o: usize,
    h: usize,
) {
    for k in 0..K {
        let mut acc = [T::zero(); B];
        acc.copy_from_slice(&gw[k][o..o + B]);
        for (ar, &dv) in a.chunks_exact(h).zip(d[k]) {
            let ar = &ar[o..o + B];
            for j in 0..B {
                acc[j] = madd::<T, true>(acc[j], dv, ar[j]);
            }
        }
        gw[k][o..o + B].copy_from_slice(&acc);
    }
    let mut wk = [[T::zero(); B]; K];
    for k in 0..K {
        wk[k].copy_from_slice(&hw[k][o..o + B]);
    }
    let rows = delta
        .chunks_exact_mut(h)
        .zip(z.chunks_exact(h))
        .zip(a.chunks_exact(h));
    for (s, ((dr, zr), ar)) in rows.enumerate() {
        let mut dl = [T::zero(); B];
        for k in 0..K {
            let dv = d[k][s];
            for j in 0..B {
                dl[j] = madd::<T, true>(dl[j], dv, wk[k][j]);
            }
        }
        let (zr, ar) = (&zr[o..o + B], &ar[o..o + B]);
        let dr = &mut dr[o..o + B];
        match act {
            Activation::Relu6 => {
                let six: T = c(6.0);
                for j in 0..B {
                    dr[j] = dl[j].keep_or_zero(zr[j] > T::zero() && zr[j] < six);
                }
            }
            Activation::Relu => {
                for j in 0..B {
                    dr[j] = dl[j].keep_or_zero(zr[j] > T::zero());
                }
            }
            Activation::Tanh => {
                for j in 0..B {
                    dr[j] = dl[j] * (T::one() - ar[j] * ar[j]);
                }
            }
        }
    }
}
