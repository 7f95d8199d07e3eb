//! Polynomial `exp`, `expm1`, `tanh` and `ln(1 + x)` for `f32`, for the `fma` kernel level.
//!
//! # Why
//!
//! The actor's head needs tanh (μ), e^(−|z|) and ln(1 + e^(−|z|)) (σ = softplus) for every
//! acting step and every sample of an update: libm's `tanhf`, `expf` and `log1pf`, about 7 % of
//! training (docs/performance.md). These versions are branch-free straight-line code (a range
//! reduction and a polynomial), so they inline, vectorise where they sit in a loop, and avoid a
//! call each.
//!
//! # Accuracy
//!
//! Measured against the `f64` functions on dense grids (`tests/gradients.rs`,
//! `fast_functions_are_within_their_bound`): relative error at most [`MAX_REL_ERROR`] (2⁻²²,
//! about 2 ulp of `f32`) for `exp` on [−87, 88], `tanh` on [−50, 50] and `ln_1p_unit` on [0, 1]; the
//! softplus built from them is within 2 × that. libm's `f32` functions are within about 1 ulp.
//!
//! # Determinism
//!
//! Only plain `*`, `+`, `-`, `/` (Rust never contracts them into FMAs), so each function gives
//! the same bits wherever it is inlined, whatever the target features. Inputs beyond the ranges
//! above are clamped into them (exp saturates at e^±87.3…88; NaN stays NaN).

/// The bound on the relative error of [`exp`], [`tanh`] and [`ln_1p_unit`]: 2⁻²², 2 ulp of `f32` near the top of a binade (measured: at most 1.7e-7).
pub const MAX_REL_ERROR: f64 = 1.0 / (1u64 << 22) as f64;

const LOG2E: f32 = std::f32::consts::LOG2_E;
/// ln 2 split in two (Cody–Waite): `LN2_HI` has few bits, so k·LN2_HI is exact for |k| ≤ 128.
const LN2_HI: f32 = 0.693_359_4;
const LN2_LO: f32 = -2.121_944_4e-4;
/// 1.5·2²³: adding and subtracting it rounds a float of magnitude below 2²² to an integer.
const ROUND: f32 = 12_582_912.0;

/// e^x = 2^k·(1 + q), with q = e^r − 1 for the reduced r = x − k·ln 2, |r| ≤ ln2/2.
#[inline(always)]
fn reduce(x: f32) -> (f32, f32) {
    let x = if x < -87.0 { -87.0 } else { x };
    let x = if x > 88.0 { 88.0 } else { x };
    let k = (x * LOG2E + ROUND) - ROUND;
    let r = (x - k * LN2_HI) - k * LN2_LO;
    // Taylor to r⁷: the next term is below r⁸/8! ≤ 5.3e-9 at |r| = ln2/2.
    let p = 1.0 / 5040.0;
    let p = p * r + 1.0 / 720.0;
    let p = p * r + 1.0 / 120.0;
    let p = p * r + 1.0 / 24.0;
    let p = p * r + 1.0 / 6.0;
    let p = p * r + 0.5;
    let q = (p * r) * r + r;
    // 2^k from its bits: k is an integer in [−126, 127], a normal exponent.
    let two_k = f32::from_bits(((k as i32 + 127) as u32) << 23);
    (two_k, q)
}

/// e^x, within [`MAX_REL_ERROR`].
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    let (two_k, q) = reduce(x);
    two_k + two_k * q
}

/// e^x − 1, accurate near 0 (where k = 0 and the result is q itself).
#[inline(always)]
pub fn expm1(x: f32) -> f32 {
    let (two_k, q) = reduce(x);
    (two_k - 1.0) + two_k * q
}

/// tanh x = −m / (2 + m) with m = e^(−2|x|) − 1, the sign of x restored. Through `expm1` there
/// is no cancellation near 0.
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    let m = expm1(-2.0 * x.abs());
    (-m / (2.0 + m)).copysign(x)
}

/// ln(1 + x) for x in [0, 1] (what softplus needs: x = e^(−|z|)), as 2·atanh(s) with
/// s = x / (2 + x) ≤ 1/3: no rounding of 1 + x, so tiny x keep their relative accuracy.
#[inline(always)]
pub fn ln_1p_unit(x: f32) -> f32 {
    let s = x / (2.0 + x);
    let s2 = s * s;
    // Σ s^(2j)/(2j + 1) to j = 7: the next term is below (1/9)⁸/17 ≈ 1.4e-9.
    let p = 1.0 / 15.0;
    let p = p * s2 + 1.0 / 13.0;
    let p = p * s2 + 1.0 / 11.0;
    let p = p * s2 + 1.0 / 9.0;
    let p = p * s2 + 1.0 / 7.0;
    let p = p * s2 + 1.0 / 5.0;
    let p = p * s2 + 1.0 / 3.0;
    let p = p * s2;
    2.0 * s + (2.0 * s) * p
}

/// softplus(z) = max(z, 0) + ln(1 + e^(−|z|)), from the functions above.
#[inline(always)]
pub fn softplus(z: f32) -> f32 {
    z.max(0.0) + ln_1p_unit(exp(-z.abs()))
}
