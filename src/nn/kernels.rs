//! The generic linear-layer kernels (forward, weight and input gradients), register-blocked
//! and generic over fusing multiply-adds, in a fixed order of operations.
//!
//! Each kernel is generic over `F`: fuse multiply-adds (`madd`), or not. `mul_add` is only
//! written behind `F`, which only the AVX2 + FMA build sets: elsewhere it would be a libm call.
//!
//! The loops are register-blocked: a block of `B` outputs is kept in an array that the compiler
//! holds in vector registers while every input is added into it, and stored once. Each output
//! still sees its terms in the same order as the plain loops (bias, then input 0, 1, …, or sample
//! 0, 1, …), so the blocking changes no number; it removes the loads and stores of the output
//! between the terms, which bounded the old axpy loops.

#[cfg(target_arch = "x86_64")]
use super::fused;
use super::scalar::Scalar;

/// acc + a·b, fused (one rounding) when `F`.
#[inline(always)]
pub(super) fn madd<T: Scalar, const F: bool>(acc: T, a: T, b: T) -> T {
    if F {
        a.mul_add(b, acc)
    } else {
        acc + a * b
    }
}

/// Outputs per register block: 32 `f32` are four AVX2 registers.
pub(super) const BLOCK: usize = 32;
/// The block size for what is left after the 32-blocks (one AVX2 register of `f32`).
const SMALL_BLOCK: usize = 8;

/// Σ a[i]·b[i] with 8 independent accumulators, in a fixed order (vectorises for f32/f64).
/// Tried and dropped for the `fma` level: 32 accumulators (four registers in flight); LLVM
/// vectorised them with shuffles and spills, +30 % instructions in the acting pass (callgrind).
#[inline(always)]
pub(super) fn dot<T: Scalar, const F: bool>(a: &[T], b: &[T]) -> T {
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
pub(super) fn linear_forward<T: Scalar, const F: bool>(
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
pub(super) fn linear_backward_params<T: Scalar, const F: bool>(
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
pub(super) fn linear_backward_input<T: Scalar, const F: bool>(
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
